"""The cost of one robot-tick (``fincoop bench --profile``), in two measurements
(docs/scaling.md says what each measures and how to read it).

1. **In process, without Zenoh** (``tick_profile``): the real ``_RobotLoop`` and ``_World``
   on the in-process bus of bench/bus.py, a realtime run's ticks driven through them, the
   CPU time split by cProfile; the pure-Python hot path.
2. **Live** (``live_profile``, bench/live.py): one ``fincoop run``, every process's CPU read
   from ``/proc`` over the ticks only.
"""

from __future__ import annotations

import cProfile
import functools
import json
import logging
import operator
import pstats
import queue
import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

from fincoop_net.bench.bus import Bus
from fincoop_net.bench.live import live_profile

# ---------------------------------------------------------------------------------------------
# Categories of a cProfile run

# (category, predicate on (file, function)); the first that matches takes a function's own time
_CODEC_FILES = ("wire.py", "plant_messages.py", "messages.py")
_CATEGORIES: list[tuple[str, Callable[[str, str], bool]]] = [
    ("bus (not in a run)", lambda f, fn: f.endswith("bench/profile.py")),
    ("sensing", lambda f, fn: f.endswith("plant.py") and fn == "sensed_by"),
    ("rows", lambda f, fn: fn in ("sensed_rows", "row_buffer", "snapshot_buffer", "with_robot_rows")),
    ("decode/encode", lambda f, fn: f.endswith(_CODEC_FILES) or "msgpack" in f),
    ("validation", lambda f, fn: f.endswith(("guards.py", "keys.py"))),
    ("law", lambda f, fn: "/core/" in f),
    ("plant", lambda f, fn: f.endswith(("plant.py", "bodies.py"))),
    ("robot loop", lambda f, fn: f.endswith("net/robot.py")),
    ("world loop", lambda f, fn: f.endswith("net/world.py")),
    ("logging", lambda f, fn: "logging" in f or "runlog" in f),
]


def _categorise(stats: pstats.Stats) -> dict[str, float]:
    """Own (tottime) seconds by category; built-ins (numpy, math, dict methods) go to the
    category of their caller where cProfile names one, else ``python``."""
    out: dict[str, float] = defaultdict(float)
    raw = stats.stats  # type: ignore[attr-defined]

    def cat(key) -> str:
        f, _, fn = key
        if f == "~":  # a built-in: the category of its heaviest caller
            return "builtin"
        for name, pred in _CATEGORIES:
            if pred(f, fn):
                return name
        return "python"

    for key, (_cc, _nc, tt, _ct, callers) in raw.items():
        c = cat(key)
        if c == "builtin":
            fn = key[2]
            if "msgpack" in fn or "Packer" in fn:
                out["decode/encode"] += tt
                continue
            # share it out among its callers by their time in it
            tot = sum(v[3] for v in callers.values()) or 1.0
            for ck, v in callers.items():
                cc = cat(ck)
                out["python" if cc == "builtin" else cc] += tt * v[3] / tot
            if not callers:
                out["python"] += tt
            continue
        out[c] += tt
    return dict(out)


# ---------------------------------------------------------------------------------------------
# Driving the real roles through the bus


def _quiet_logging() -> None:
    logging.getLogger("fincoop").setLevel(logging.ERROR)


def tick_profile(
    scn, ticks: int = 60, warm: int = 10, mode: str = "realtime", profile: bool = True
) -> dict[str, Any]:
    """The Python cost of ``ticks`` robot-ticks of ``scn`` (after ``warm`` ticks) through the
    real ``_RobotLoop`` and ``_World`` on an in-process bus (module docstring).

    Returns CPU µs per robot-tick (``robot``: one robot's, the mean; ``world``: the world's
    share, its time / N), the same split by category (cProfile, ``profile=True``), and the
    messages a robot-tick publishes, by kind, with their mean size in bytes."""
    from fincoop_net.core.agent import tick_of
    from fincoop_net.net import messages as m

    bus = Bus()
    world, wq, loops = _make_roles(scn, bus, mode)
    swarm, n = scn.name, scn.n
    clock_key = m.clock_key(swarm)
    prof_r = cProfile.Profile() if profile else None
    prof_w = cProfile.Profile() if profile else None
    spent = {"robot": 0.0, "world": 0.0}
    measuring = False

    def timed(side: str, prof, fn, *a) -> None:
        if not measuring:
            fn(*a)
            return
        t0 = time.thread_time()
        if prof is not None:
            prof.enable()
        fn(*a)
        if prof is not None:
            prof.disable()
        spent[side] += time.thread_time() - t0

    def world_turn() -> None:
        while True:
            try:
                item = wq.get_nowait()
            except queue.Empty:
                break
            world._handle_woken(item)
        world._take_cmds()
        if mode == "lockstep":
            world._lockstep()

    def robot_turn(loop) -> None:
        try:
            first = loop.q.get_nowait()
        except queue.Empty:
            first = None
        if loop._drain(first):
            loop._advance()
        if loop.quiet:
            loop._keep_listening()

    def robots_turn() -> None:
        # each robot's turn through functools.reduce and the world's through operator.call,
        # C functions nothing else on this path calls: under callgrind their inclusive
        # costs are the robots' and the world's instructions (``instruction_counts``)
        functools.reduce(lambda _, lp: timed("robot", prof_r, robot_turn, lp), loops, None)

    def tick(k: int) -> None:
        tk = tick_of(scn, k)
        bus.put(
            clock_key, m.encode_tick(m.TickMsg(swarm, k, tk.t, tk.dt, tk.U, tk.dU, time.time(), tk.U_next))
        )
        for _ in range(10):  # lockstep may need a few passes (states of robots later in the order)
            if measuring:
                operator.call(timed, "world", prof_w, world_turn)
                robots_turn()
                operator.call(timed, "world", prof_w, world._take_cmds)
            else:
                world_turn()
                for lp in loops:
                    robot_turn(lp)
                world._take_cmds()
            if all(lp.agent.k > k for lp in loops) and (mode == "realtime" or world.k > k):
                break
        else:
            raise RuntimeError(
                f"profile: tick {k} did not complete (robots at {[lp.agent.k for lp in loops][:5]}...)"
            )

    for loop in loops:
        loop.pose_gap_s = 1e9  # the profile's own ticks are slow: no robot may take it for a dead plant
    world._remember()
    world._publish()  # pose 0, as world.run does
    for loop in loops:
        loop._publish_state()
    for loop in loops:
        robot_turn(loop)  # pose 0 and the neighbours' states 0 in: ready
    last = min(scn.ticks - 2, warm + ticks)
    if last <= warm:
        raise ValueError(f"profile: {scn.name} has only {scn.ticks} ticks; want more than {warm + 2}")
    for k in range(warm):
        tick(k)
    bus.counting = measuring = True
    for k in range(warm, last):
        tick(k)
    bus.counting = measuring = False
    done = last - warm
    rt = n * done  # robot-ticks measured
    rejected = world.rejected + sum(lp.c.rejected for lp in loops)
    out: dict[str, Any] = {
        "scenario": scn.name,
        "robots": n,
        "mode": mode,
        "ticks": done,
        "rejected": rejected,
        "us_per_robot_tick": {
            "robot": spent["robot"] / rt * 1e6,
            "world": spent["world"] / rt * 1e6,
            "total": (spent["robot"] + spent["world"]) / rt * 1e6,
        },
        "messages": {
            k: {"per_robot_tick": bus.count[k] / rt, "mean_bytes": bus.bytes[k] / bus.count[k]}
            for k in sorted(bus.count)
        },
        "profiled": profile,
        "world_k": world.k,  # the plant's tick after the run, and its poses then (for tests)
        "poses": world.plant.poses().tolist(),
    }
    if profile:
        for side, prof in (("robot", prof_r), ("world", prof_w)):
            st = pstats.Stats(prof)
            cats = _categorise(st)
            out[f"{side}_categories_s"] = {c: v / rt for c, v in sorted(cats.items())}  # profiled seconds
            out[f"{side}_top"] = _top(st, rt)
    return out


def split_profile(scn, ticks: int = 30, warm: int = 10, mode: str = "realtime") -> dict[str, Any]:
    """``tick_profile`` twice: unprofiled for the totals, under cProfile for the split. The
    profiler's overhead grows with the calls a category makes, so its split is scaled to the
    unprofiled total (less the bus's own share, which a real run does not have): the split
    is a guide to where the time goes, the totals are the measurement."""
    res = tick_profile(scn, ticks, warm, mode, profile=False)
    prof = tick_profile(scn, ticks, warm, mode, profile=True)
    bus = "bus (not in a run)"
    for side in ("robot", "world"):
        cats = prof[f"{side}_categories_s"]
        total = sum(cats.values()) or 1.0
        # the bus's share of the profiled time, taken out of the unprofiled total too
        own = res["us_per_robot_tick"][side] * (1.0 - cats.get(bus, 0.0) / total)
        rest = total - cats.get(bus, 0.0) or 1.0
        res[f"{side}_categories_us"] = {c: own * v / rest for c, v in cats.items() if c != bus}
        res["us_per_robot_tick"][side] = own
        res[f"{side}_top"] = prof[f"{side}_top"]
    u = res["us_per_robot_tick"]
    u["total"] = u["robot"] + u["world"]
    res["profiled"] = True
    return res


def _top(st: pstats.Stats, rt: int, count: int = 40) -> list[tuple[str, float, float]]:
    """The functions of most cumulative time: (file:function, own µs, cumulative µs) per robot-tick."""
    rows = []
    for (f, line, fn), (_cc, _nc, tt, ct, _callers) in st.stats.items():  # type: ignore[attr-defined]
        rows.append((f"{Path(f).name}:{line}:{fn}" if f != "~" else fn, tt / rt * 1e6, ct / rt * 1e6))
    rows.sort(key=lambda r: -r[1])
    return rows[:count]


def _make_roles(scn, bus: Bus, mode: str = "realtime"):
    from fincoop_net.core.controller import Controller
    from fincoop_net.net import messages as m
    from fincoop_net.net import robot as rb
    from fincoop_net.net import world as wd

    _quiet_logging()
    swarm = scn.name
    wq: queue.SimpleQueue = queue.SimpleQueue()
    world = wd._World(bus, scn, swarm, mode, wq, logging.getLogger("fincoop.world"))
    loops = []
    for i in range(scn.n):
        hold = int(scn.max_command_age_ticks) if mode == "realtime" else 0
        lead = int(scn.command_lead_ticks) if mode == "realtime" else 0
        ctrl = Controller.from_scenario(scn, i, hold_ticks=hold, lead_ticks=lead)
        q: queue.SimpleQueue = queue.SimpleQueue()
        loop = rb._RobotLoop(
            bus, ctrl.agent, swarm, mode, q, logging.getLogger(f"fincoop.robot.{i}"), scn.dt, {}, 1.0,
            scn.ticks, ctrl, scn.n,
        )  # fmt: skip
        loop.bounds = m.StateBounds.for_scenario(scn)
        loop.reach = m.Reach.for_scenario(scn, realtime=mode == "realtime")
        loop.pose_reach = m.Reach.for_scenario(scn, pose=True)
        loops.append(loop)
    return world, wq, loops


# ---------------------------------------------------------------------------------------------
# fincoop bench --profile


def format_profile(res: dict[str, Any]) -> list[str]:
    """The two profiles as text lines (what ``fincoop bench --profile`` prints)."""
    lines = []
    tp = res.get("in_process")
    if tp:
        u = tp["us_per_robot_tick"]
        what = f"{tp['scenario']}, {tp['robots']} robots, {tp['mode']}, {tp['ticks']} ticks"
        lines.append(
            f"In process, no Zenoh ({what}): CPU per robot-tick {u['total']:.1f} us"
            f" = robot {u['robot']:.1f} + world's share {u['world']:.1f}"
        )
        for side in ("robot", "world"):
            cats = tp.get(f"{side}_categories_us")
            if cats:
                parts = ", ".join(f"{k} {v:.1f}" for k, v in sorted(cats.items(), key=lambda kv: -kv[1]))
                lines.append(f"  {side} (cProfile split, us): {parts}")
        lines.append("  messages published per robot-tick (mean bytes):")
        for kind, d in tp["messages"].items():
            lines.append(f"    {kind:6s} {d['per_robot_tick']:.3f}  ({d['mean_bytes']:.0f} B)")
    live = res.get("live")
    if live:
        if "error" in live:
            lines.append(f"Live run: {live['error']}")
        else:
            what = f"{live['scenario']}, {live['robots']} robots at {live['rate_hz']:g} Hz, {live['mode']}"
            load = f"load {live['load_before']:.1f} -> {live['load_after']:.1f}"
            lines.append(
                f"Live ({what}, {live['window_s']:.1f} s window, {load}): CPU per robot-tick"
                f" {live['cpu_us_per_robot_tick']:.0f} us; missed {live['missed_ticks']} of"
                f" {live['robot_ticks_run']} robot-ticks"
            )
            if acted := live.get("robot_cpu_us_per_acted_tick"):
                lines.append(f"  a robot's CPU per tick it acted on (its stats): {acted:.0f} us")
            lines.append(
                "  role      CPU us  python us  zenoh us  python wake-ups  zenoh wake-ups  preempted"
            )
            for role, d in live["per_robot_tick"].items():
                py, zn = d.get("python_us", 0), d.get("zenoh_us", 0)
                pw, zw, pre = d.get("python_wakeups", 0), d.get("zenoh_wakeups", 0), d.get("preempted", 0)
                lines.append(
                    f"  {role:8s} {d['cpu_us']:7.1f} {py:9.1f} {zn:9.1f} {pw:16.2f} {zw:15.2f} {pre:10.2f}"
                )
            lines.append(
                "  (robot: one robot's; the others: their share per robot-tick; per robot-tick, /proc)"
            )
    return lines


def profile_command(
    scenario: str = "lemniscate-ring8",
    robots: int = 100,
    rate: float = 20.0,
    duration: float = 10.0,
    mode: str = "realtime",
    live: bool = True,
    json_path: str | None = None,
) -> dict[str, Any]:
    """``fincoop bench --profile``: the in-process profile of ``scenario`` grown to ``robots``,
    then (``live``) one ``fincoop run`` of it at ``rate`` Hz for ``duration`` s."""
    import tempfile

    from fincoop_net.scenario import load, with_overrides

    scn = with_overrides(load(scenario), robots=robots)
    res: dict[str, Any] = {"in_process": split_profile(scn, ticks=30, warm=10, mode=mode)}
    if live:
        with tempfile.TemporaryDirectory(prefix="fincoop-profile-") as tmp:
            res["live"] = live_profile(scenario, robots, rate, duration, Path(tmp) / "run", mode=mode)
    if json_path:
        Path(json_path).write_text(json.dumps(res, indent=1, default=str))
    return res
