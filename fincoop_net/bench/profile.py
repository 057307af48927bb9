"""The cost of one robot-tick (``fincoop bench --profile``), in two measurements.

1. **In process, without Zenoh** (``tick_profile``): the real role classes -- each robot's
   ``_RobotLoop`` and the world's ``_World`` -- wired to one in-process bus that hands every
   published payload to the subscribers of its key, as the router would, but in one thread
   and with no transport. A realtime run's ticks are driven through them: the clock's tick
   reaches the world, the world publishes the poses, each robot's loop drains its queue and
   acts, its command and state reach the world and its neighbours. cProfile attributes the
   CPU time of the steady-state ticks to decoding/encoding, validation, the law, the robot
   rows, sensing, the plant and the loops' own Python; the bus counts the messages and
   their bytes. Deterministic up to timer noise: this is the pure-Python hot path.
2. **Live** (``live_profile``): one ``fincoop run --mode realtime`` (or lockstep), every
   process's user+sys CPU time read from ``/proc/<pid>/stat`` over the ticks only (the
   start-up and the summary are outside the window). CPU per robot-tick per role: the
   robots' (their mean), and the world's, the monitor's, the clock's and the router's share
   per robot-tick. What the live robot costs beyond the in-process figure is Zenoh (its
   threads, the callbacks, the socket writes) and the wake-ups.

The in-process bus is a measuring instrument, not a transport: nothing of the runtime uses it.
"""

from __future__ import annotations

import cProfile
import functools
import json
import logging
import operator
import os
import pstats
import queue
import subprocess
import time
from collections import Counter, defaultdict, deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

import zenoh

# ---------------------------------------------------------------------------------------------
# The in-process bus


class _Payload:
    __slots__ = ("_b",)

    def __init__(self, b: bytes) -> None:
        self._b = b

    def to_bytes(self) -> bytes:
        return self._b


class _Sample:
    """What a subscriber's handler gets: the key, the payload, PUT."""

    __slots__ = ("key_expr", "payload", "kind")

    def __init__(self, key: str, payload: bytes) -> None:
        self.key_expr = key
        self.payload = _Payload(payload)
        self.kind = zenoh.SampleKind.PUT


class _Ring:
    """A RingChannel subscriber: the newest ``size`` samples, taken by ``try_recv``."""

    def __init__(self, size: int) -> None:
        self.q: deque = deque(maxlen=size)

    def push(self, s: _Sample) -> None:
        self.q.append(s)

    def try_recv(self):
        return self.q.popleft() if self.q else None


class _Sub:
    def __init__(self, bus: Bus, key: str, deliver: Callable[[_Sample], None], ring: _Ring | None) -> None:
        self.bus, self.key, self.deliver, self.ring = bus, key, deliver, ring

    def try_recv(self):
        return self.ring.try_recv() if self.ring is not None else None

    def undeclare(self) -> None:
        subs = self.bus.subs.get(self.key, [])
        if self in subs:
            subs.remove(self)


class _Pub:
    def __init__(self, bus: Bus, key: str) -> None:
        self.bus, self.key = bus, key

    def put(self, payload: bytes) -> None:
        self.bus.put(self.key, payload)

    def undeclare(self) -> None:
        pass


class _Token:
    def undeclare(self) -> None:
        pass


class _Liveliness:
    def declare_subscriber(self, *a, **kw) -> _Token:
        return _Token()  # nobody joins or leaves during a profile

    def declare_token(self, *a, **kw) -> _Token:
        return _Token()


def _kind(key: str) -> str:
    """The message kind of a key, for the counts: clock, state, pose, cmd, frame, other."""
    leaf = key.rsplit("/", 1)[-1]
    return leaf if leaf in ("clock", "state", "pose", "cmd", "frame") else "other"


class Bus:
    """Exact-key delivery (every key the profiled roles use in their loops is exact, except
    the world's ``robot/*/cmd``, matched by its leaf), counting messages and bytes by kind.
    ``session()`` is what a role is given in place of a Zenoh session."""

    def __init__(self) -> None:
        self.subs: dict[str, list[_Sub]] = defaultdict(list)
        self.leaf_subs: dict[str, list[_Sub]] = defaultdict(list)  # "robot/*/<leaf>" patterns
        self.count: Counter = Counter()
        self.bytes: Counter = Counter()
        self.counting = False
        self._live = _Liveliness()

    def session(self) -> Bus:
        return self

    def liveliness(self) -> _Liveliness:
        return self._live

    def declare_publisher(self, key: str, **_kw) -> _Pub:
        return _Pub(self, key)

    def declare_subscriber(self, key: str, handler, **_kw) -> _Sub:
        ring = None
        if isinstance(handler, zenoh.handlers.RingChannel):
            ring = _Ring(4096)
            deliver = ring.push
        elif isinstance(handler, zenoh.handlers.Callback):
            deliver = handler.callback
        else:
            deliver = handler
        sub = _Sub(self, key, deliver, ring)
        if "*" in key:
            self.leaf_subs[key.rsplit("/", 1)[-1]].append(sub)
        else:
            self.subs[key].append(sub)
        return sub

    def put(self, key: str, payload: bytes, **_kw) -> None:
        if self.counting:
            k = _kind(key)
            self.count[k] += 1
            self.bytes[k] += len(payload)
        for sub in self.subs.get(key, ()):
            sub.deliver(_Sample(key, payload))
        for sub in self.leaf_subs.get(key.rsplit("/", 1)[-1], ()):
            sub.deliver(_Sample(key, payload))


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
# Live: process CPU over the ticks of one `fincoop run`

_CLK_TCK = os.sysconf("SC_CLK_TCK")


def _task_stats(pid: int) -> dict[str, tuple[float, int, int]]:
    """Per thread of a process, by its name: (user + sys CPU seconds, voluntary, involuntary
    context switches), summed over threads of one name (``/proc/<pid>/task/*``)."""
    out: dict[str, tuple[float, int, int]] = {}
    try:
        tids = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return out
    for tid in tids:
        base = f"/proc/{pid}/task/{tid}"
        try:
            stat = Path(f"{base}/stat").read_text()
            status = Path(f"{base}/status").read_text()
        except OSError:
            continue
        name = stat[stat.index("(") + 1 : stat.rindex(")")]
        f = stat[stat.rindex(")") + 2 :].split()  # from the 3rd field (state) on
        cpu = (int(f[11]) + int(f[12])) / _CLK_TCK
        vol = invol = 0
        for line in status.splitlines():
            if line.startswith("voluntary_ctxt_switches"):
                vol = int(line.split()[1])
            elif line.startswith("nonvoluntary_ctxt_switches"):
                invol = int(line.split()[1])
        old = out.get(name, (0.0, 0, 0))
        out[name] = (old[0] + cpu, old[1] + vol, old[2] + invol)
    return out


def _thread_kind(role: str, name: str) -> str:
    """A thread's part: the role's own Python thread ("python"), or Zenoh's (its runtime
    threads: app, rx, tx, acc, net)."""
    if name.startswith(("app-", "rx-", "tx-", "acc-", "net-")):
        return "zenoh"
    return "python"


def _role_of(cmdline: str) -> str | None:
    words = f" {cmdline} "
    for role in ("robot", "world", "monitor", "clock"):
        if f" {role} " in words:
            return role
    return None


def _snapshot(launcher: int, roles: dict[int, str | None]) -> dict[int, dict[str, tuple[float, int, int]]]:
    """Every role process's thread statistics now (``roles`` learns the new ones)."""
    from fincoop_net.bench.runtime import _descendants

    snap = {}
    for pid in [launcher, *_descendants(launcher)]:
        if pid not in roles or roles[pid] is None:
            try:
                c = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            except OSError:
                continue
            roles[pid] = "launcher" if pid == launcher else _role_of(c)
        if roles.get(pid):
            st = _task_stats(pid)
            if st:
                snap[pid] = st
    return snap


def live_profile(
    scenario: str,
    robots: int,
    rate: float,
    duration: float,
    out_dir: Path,
    mode: str = "realtime",
    extra: tuple[str, ...] = (),
    timeout_s: float | None = None,
) -> dict[str, Any]:
    """One ``fincoop run`` of ``scenario`` with ``robots`` robots at ``rate`` Hz, every role
    process's threads read from ``/proc`` at two instants inside the ticks: 1 s after the
    clock starts and 0.5 s before its last tick (lockstep: the last reading, once a second,
    before the first process exits). Per robot-tick and per role (the robots' sum, so their
    mean, and the world's, monitor's, clock's and launcher's -- it holds the router -- share):
    CPU µs of its Python thread and of its Zenoh threads, and thread wake-ups (voluntary
    context switches: each is a sleep, so a wake-up) and preemptions. A robot-tick is one
    robot's tick of the clock: in realtime the clock's rate times the window, in lockstep
    the ticks the run made over it (from the monitor's records)."""
    from fincoop_net.bench.runtime import _fincoop_cmd

    cmd = [
        *_fincoop_cmd(),
        "run",
        scenario,
        "--robots",
        str(robots),
        "--mode",
        mode,
        "--set",
        f"rate={rate:g}",
    ]
    cmd += ["--duration", f"{duration:g}", "--out", str(out_dir), "--no-progress", "--no-plot", *extra]
    row: dict[str, Any] = {"scenario": scenario, "robots": robots, "rate_hz": rate, "mode": mode,
                           "duration_s": duration, "load_before": os.getloadavg()[0]}  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    roles: dict[int, str | None] = {}
    clock_log = Path(out_dir) / "processes" / "clock.log"
    t_end = time.monotonic() + (timeout_s if timeout_s is not None else 120 + 4 * duration + robots)
    started: float | None = None
    first = last = None  # (time, snapshot)
    try:
        while proc.poll() is None and time.monotonic() < t_end:
            now = time.monotonic()
            if started is None:
                try:
                    if "; starting" in clock_log.read_text(errors="replace"):
                        started = now
                except OSError:
                    pass
                time.sleep(0.05)
                continue
            if first is None and now >= started + 1.0:
                first = (now, _snapshot(proc.pid, roles))
            elif first is not None and mode == "realtime" and now >= started + duration - 0.5:
                last = (now, _snapshot(proc.pid, roles))
                break
            elif first is not None and mode == "lockstep":
                snap = _snapshot(proc.pid, roles)
                if last is not None and len(snap) < len(last[1]):
                    break  # a process has exited: the run is ending
                last = (now, snap)
                time.sleep(1.0)
                continue
            time.sleep(0.02)
        stdout, stderr = proc.communicate(timeout=120 + robots)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    row["load_after"] = os.getloadavg()[0]
    summ = Path(out_dir) / "summary.json"
    if proc.returncode != 0 or not summ.exists():
        tail = (stderr or stdout or "").strip().splitlines()[-1:] or [""]
        row["error"] = f"exit {proc.returncode}: {tail[0][:200]}"
        return row
    if first is None or last is None or last[0] <= first[0]:
        row["error"] = "no two readings inside the ticks: a longer --duration"
        return row
    s = json.loads(summ.read_text())
    window = last[0] - first[0]
    if mode == "realtime":
        ticks = rate * window
    else:  # the run's own pace: its ticks over the time from the start to the last reading
        ticks = s["ticks"] * window / max(1e-9, (time.monotonic() - started))
    robot_ticks = robots * ticks
    per: dict[str, dict[str, float]] = defaultdict(lambda: defaultdict(float))
    counts: Counter = Counter()
    for pid, threads in last[1].items():
        before = first[1].get(pid)
        role = roles.get(pid)
        if before is None or not role:
            continue
        counts[role] += 1
        for name, (cpu, vol, invol) in threads.items():
            b = before.get(name, (0.0, 0, 0))
            kind = _thread_kind(role, name)
            per[role][f"{kind}_us"] += (cpu - b[0]) / robot_ticks * 1e6
            per[role][f"{kind}_wakeups"] += (vol - b[1]) / robot_ticks
            per[role]["preempted"] += (invol - b[2]) / robot_ticks
    by_role = {}
    for role, d in per.items():
        d = dict(d)
        d["cpu_us"] = d.get("python_us", 0.0) + d.get("zenoh_us", 0.0)
        if role == "robot":  # one robot's, not the sum over the robots
            d = {k: v * robots / max(1, counts[role]) for k, v in d.items()}
        by_role[role] = d
    # the robots' figure is one robot's per robot-tick; the others' their share per robot-tick
    total = sum(d["cpu_us"] for d in by_role.values())
    lat = s.get("latency_ms") or {}
    rtt = s.get("zenoh_rtt_ms") or {}
    # On a loaded host robots skip ticks (realtime catches up to the newest): the CPU of the
    # ticks a robot did act on, from its own stats (tick 0 to the stop), is the robust figure
    acted = [
        st["cpu_s"] / (s["ticks"] - st.get("skipped_ticks", 0))
        for st in (s.get("robot_stats") or {}).values()
        if st.get("cpu_s") and s.get("ticks", 0) > st.get("skipped_ticks", 0)
    ]
    row["robot_cpu_us_per_acted_tick"] = sum(acted) / len(acted) * 1e6 if acted else None
    row.update(
        {
            "window_s": window,
            "processes": dict(counts),
            "per_robot_tick": by_role,
            "cpu_us_per_robot_tick": total,
            "missed_ticks": s.get("missed_ticks"),
            "robot_ticks_run": robots * s.get("ticks", 0),
            "latency_p50_ms": lat.get("p50"),
            "latency_p99_ms": lat.get("p99"),
            "rtt_p50_ms": rtt.get("p50"),
            "rtt_p99_ms": rtt.get("p99"),
            "world_stopped": (s.get("world") or {}).get("stopped"),
            "world_held": (s.get("world") or {}).get("held"),
        }
    )
    return row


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
