"""Faults applied to a run: the shaped topology of a local run (``shaped_network``: one
``LinkShaper`` per faulted link in front of the router) and the executor the launcher polls
(``FaultInjector``); docs/faults.md, "Wiring".
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from fincoop_net.net.faults.plan import Action, Fault, FaultPlan, access_link, edge_link, parse_fault
from fincoop_net.net.faults.shaper import CLEAR, DOWN, UP, LinkShaper


@dataclass
class ShapedNetwork:
    """Where each robot connects when a run has link faults (docs/faults.md, "Wiring").

    ``robot_endpoint[i]``: robot i's main session (through ``access/i`` when shaped).
    ``via[i][j]``: the endpoint of robot i's extra session that subscribes to neighbour j's
    state (and liveliness) through ``edge/i-j``; absent for unshaped edges."""

    robot_endpoint: list[str]
    via: dict[int, dict[int, str]]
    shapers: dict[str, LinkShaper]

    def close(self) -> None:
        for s in self.shapers.values():
            s.close()

    def __enter__(self) -> ShapedNetwork:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def stats(self) -> dict[str, dict]:
        return {k: s.stats() for k, s in self.shapers.items()}


def shaped_network(
    plan: FaultPlan, router_port: int, host: str = "127.0.0.1", seed: int | None = None
) -> ShapedNetwork:
    """Start one ``LinkShaper`` per link of ``plan`` in front of the router at
    ``host:router_port``, set to the plan's shape and cut at t = 0.

    An access shaper shapes ``up`` (robot -> router: everything the robot sends reaches
    everyone ``delay`` later); an edge shaper shapes ``down`` (router -> the receiving robot's
    edge session: only the states crossing that edge). A cut blackholes both directions."""
    direct = f"tcp/{host}:{router_port}"
    shapers: dict[str, LinkShaper] = {}
    try:
        for k, link in enumerate(plan.links()):
            shape = plan.shape_at(link, 0.0)
            up, down = (shape, CLEAR) if link.startswith("access/") else (CLEAR, shape)
            sh = LinkShaper(
                (host, 0),
                (host, router_port),
                up=up,
                down=down,
                name=link,
                seed=None if seed is None else seed + k,
            )
            shapers[link] = sh
            cut = plan.cut_at(link, 0.0)
            if cut is not None:
                sh.cut(cut.mode)
    except BaseException:
        for s in shapers.values():
            s.close()
        raise
    robot_ep = [
        shapers[access_link(i)].endpoint if access_link(i) in shapers else direct for i in range(plan.n)
    ]
    via: dict[int, dict[int, str]] = {}
    for i, j in plan.shaped_edges():
        ep = shapers[edge_link((i, j))].endpoint
        via.setdefault(i, {})[j] = ep
        via.setdefault(j, {})[i] = ep
    return ShapedNetwork(robot_ep, via, shapers)


def shaped_endpoints(n: int, router_port: int, faults: Sequence[str] | Sequence[Fault]):
    """Brief-style shortcut: (endpoint per robot, list of shapers) for ``faults`` on ``n``
    robots; edge paths are in ``shaped_network(...).via``."""
    parsed = tuple(parse_fault(f) if isinstance(f, str) else f for f in faults)
    net = shaped_network(FaultPlan(parsed, n), router_port)
    return net.robot_endpoint, list(net.shapers.values())


# ====================================================================== the executor


class FaultInjector:
    """Runs a plan's schedule: link actions on the shapers, process actions through
    ``on_process(action)`` (the launcher owns the processes), every action reported to
    ``on_event(record)``. Call ``poll(t)`` with the run time (s since the first tick)
    from the supervision loop; it does what is due and returns it."""

    def __init__(
        self,
        plan: FaultPlan,
        net: ShapedNetwork,
        on_process: Callable[[Action], None],
        on_event: Callable[[dict], None] = lambda ev: None,
    ) -> None:
        self.net, self.on_process, self.on_event = net, on_process, on_event
        self.pending = deque(plan.schedule())
        self.done: list[Action] = []

    def poll(self, t: float) -> list[Action]:
        due = []
        while self.pending and self.pending[0].t <= t:
            a = self.pending.popleft()
            ev = a.event()
            ev["at"] = t
            ev["wall"] = time.time()  # when it was done (detection times are measured from here)
            try:
                ev.update(self._apply(a) or {})
            except Exception as e:  # noqa: BLE001 -- a failed fault is recorded, never fatal
                ev["error"] = str(e) or type(e).__name__
            self.on_event(ev)
            self.done.append(a)
            due.append(a)
        return due

    def _apply(self, a: Action) -> dict | None:
        """Do ``a``; a process action may return details for its log record (pids, ...)."""
        if a.target.startswith(("access/", "edge/")):
            sh = self.net.shapers[a.target]
            direction = UP if a.target.startswith("access/") else DOWN
            if a.kind == "shape":
                sh.set_shape(a.shape, direction)
            elif a.kind == "cut":
                sh.cut(a.mode or "hold")
            elif a.kind == "heal":
                sh.heal()
            elif a.kind == "reset":
                sh.reset()
            else:
                raise ValueError(f"unknown link action {a.kind!r}")
            return None
        extra = self.on_process(a)
        return extra if isinstance(extra, dict) else None
