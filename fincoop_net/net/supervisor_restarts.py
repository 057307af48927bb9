"""``fincoop run --restart robots``: a robot that dies on its own is started again while the
run goes on, and its rejoin is timed (docs/runtime.md, "Restarts"). ``SupervisorRestarts``
works on the supervisor's state (``_Supervisor`` in net/supervisor.py derives from it).
"""

from __future__ import annotations

import contextlib
import os
import sys
import time

from fincoop_net.net import messages as m
from fincoop_net.net.children import Child, _spawn
from fincoop_net.net.session import PARENT_ENV

# --restart robots: a robot that dies is started again, at most this many times per robot
# (a robot that cannot live -- a bad host, a law that overflows -- fails the run as before)
MAX_RESTARTS = 20


class SupervisorRestarts:
    """The restarts of ``_Supervisor`` (its children, zygote and ``restarts`` records)."""

    def _may_restart(self, c: Child) -> bool:
        """A robot that died on its own is restarted while the run goes on (its clock is up)."""
        if c.role != "robot" or "robots" not in self.plan.restart or c.expected_exit:
            return False
        clock = self._child("clock")
        if clock.proc.poll() is not None or self.sig.signum is not None:
            return False  # the run is ending: its robots end too
        return sum(r["robot"] == c.ident for r in self.restarts) < MAX_RESTARTS

    def _start_again(self, c: Child, argv: list[str], inherit_stdout: bool = False) -> Child:
        """The next life of ``c`` running ``argv``: forked by the zygote (this process runs
        Zenoh threads and may not fork itself), or exec'd without one or if it fails (slower,
        but the run goes on). Its log is ``ROLE[-ID].LIFE.log``."""
        life = c.life + 1
        zygote = self.zygote
        if zygote is not None:
            name = c.role if c.ident is None else f"{c.role}-{c.ident}"
            log_path = self.plan.out_dir / "processes" / f"{name}.{life}.log"
            env = {**os.environ, PARENT_ENV: str(os.getpid()), "PYTHONUNBUFFERED": "1", **self.plan.extra_env}
            try:
                proc = zygote.spawn(argv, log_path, env, name, keep_stdout=inherit_stdout)
                return Child(c.role, c.ident, proc, log_path, life=life)
            except OSError as e:
                print(f"fincoop: warning: {e}; {c.name} exec'd instead", file=sys.stderr)
        return _spawn(self.plan, c.role, c.ident, argv, inherit_stdout, life=life)

    def _restart(self, c: Child, reason: str) -> None:
        """Start robot ``c.ident`` again (``_start_again``). It asks the swarm for its newest
        state and goes on from there (robot.py, ``rejoin.last_state_in_swarm``;
        docs/runtime.md, "Restarts"); the world holds its body still meanwhile (no command:
        stopped)."""
        now = time.monotonic()
        t_run = None if self.t_first is None else round(now - self.t_first, 3)
        rec = {"robot": c.ident, "old_pid": c.proc.pid, "died": reason, "at_s": t_run}
        old = self._rejoining.pop(c.ident, None)
        if old is not None:  # it died again before it rejoined
            old.close()
        new = self._start_again(c, self._robot_argv(c.ident))
        self.retired.append(c)
        self.children[self.children.index(c)] = new
        rec |= {"pid": new.proc.pid, "life": new.life, "rejoined_s": None, "rejoin_tick": None}
        self.restarts.append(rec)
        self._rejoining[c.ident] = _Rejoin(self.router, self.plan.swarm, c.ident, rec, now)
        print(f"fincoop: warning: {reason}; restarted it (pid {new.proc.pid})", file=sys.stderr)

    def _rejoined(self) -> None:
        for i, rj in list(self._rejoining.items()):
            if rj.acted_at is not None:
                rj.rec["rejoined_s"] = round(rj.acted_at - rj.died_at, 3)
                rj.rec["rejoin_tick"] = rj.acted_k
                rj.close()
                del self._rejoining[i]


class _Rejoin:
    """A restarted robot, until it acts again: its state key heard on the launcher's router
    (only for this long). Its first state is the one it resumed from; the first state of a
    later tick is the rejoin."""

    def __init__(self, router, swarm: str, i: int, rec: dict, died_at: float) -> None:
        self.rec, self.died_at = rec, died_at
        self.first_k: int | None = None
        self.acted_at: float | None = None
        self.acted_k: int | None = None
        self.swarm, self.i = swarm, i
        self.sub = router.declare_subscriber(m.state_key(swarm, i), self._on_state)

    def _on_state(self, sample) -> None:
        if self.acted_at is not None:
            return
        try:
            msg = m.decode_state(sample.payload.to_bytes(), self.i, self.swarm)
        except m.BadMessage:
            return
        if not isinstance(msg, m.StateMsg):
            return
        if self.first_k is None:
            self.first_k = msg.k
        elif msg.k > self.first_k:
            self.acted_k, self.acted_at = msg.k, time.monotonic()

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.sub.undeclare()
