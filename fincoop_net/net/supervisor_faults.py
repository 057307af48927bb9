"""The supervisor's ``--fault`` wiring: the process faults (pause, resume, kill, restart) the
injector asks for, and the fault records (faults.jsonl, the fault key) (docs/faults.md,
"How `fincoop run` wires them"). ``SupervisorFaults`` works on the supervisor's state
(``_Supervisor`` in net/supervisor.py derives from it).
"""

from __future__ import annotations

import contextlib
import signal
import subprocess
import time
from collections import deque

from fincoop_net.net import messages as m
from fincoop_net.net.children import Child, _group_signal
from fincoop_net.net.faults.events import FAULTS_FILE, encode_fault_event
from fincoop_net.net.faults.plan import Action


class SupervisorFaults:
    """The fault wiring of ``_Supervisor`` (its plan, children, network and records)."""

    def _state_cb(self, i: int):
        ring = self.last_state.setdefault(i, deque(maxlen=4))

        def cb(sample) -> None:
            ring.append(sample.payload.to_bytes())

        return cb

    def _record(self, ev: dict) -> None:
        """One fault record: numbered, stamped, kept, written to faults.jsonl, published."""
        ev = {"wall": time.time(), **ev, "seq": len(self.events)}
        kind, _, rest = str(ev.get("target", "")).partition("/")
        if kind in ("robot", "access") and rest.isdigit():
            ev["robot"] = int(rest)  # replay labels the mark with it
        self.events.append(ev)
        try:
            payload = encode_fault_event(ev)
        except ValueError as e:
            keep = ("seq", "wall", "t", "at", "fault", "action", "target")
            ev = {k: ev[k] for k in keep} | {"error": str(e)}
            payload = encode_fault_event(ev)
        with contextlib.suppress(OSError), open(self.plan.out_dir / FAULTS_FILE, "ab") as f:
            f.write(payload + b"\n")
        with contextlib.suppress(Exception):  # noqa: BLE001 -- a lost record is in faults.jsonl
            self.fault_pub.put(payload)

    def on_process(self, a: Action) -> dict:
        """A process fault (called by the injector): returns details for its record."""
        c = self._child(a.target)
        if a.kind == "pause":
            _group_signal(c, signal.SIGSTOP)
            c.paused = True
            return {"pid": c.proc.pid}
        if a.kind == "resume":
            _group_signal(c, signal.SIGCONT)
            c.paused = False
            return {"pid": c.proc.pid}
        if a.kind == "kill":
            if c.proc.poll() is not None:
                raise RuntimeError(f"{c.name} is not running")
            self._kill(c)
            return {"pid": c.proc.pid}
        if a.kind != "restart":
            raise ValueError(f"unknown process action {a.kind!r}")
        old_pid = c.proc.pid
        if c.proc.poll() is None:
            self._kill(c)
        detail: dict = {"old_pid": old_pid}
        if c.role == "robot":
            # its last states may still be on their way through a shaper: let them arrive
            time.sleep(max(0.0, c.died_at + self.plan.faults.max_added_delay_s() + 0.1 - time.monotonic()))
            state = self._last_state(c.ident)
            kw = {}
            if state is not None:
                kw = {"start": f"{state.pos[0]!r},{state.pos[1]!r}", "start_tick": state.k}
                if self.plan.mode == "lockstep":  # the step's v_prev: lockstep goes on bit for bit
                    kw["start_vel"] = f"{state.vel[0]!r},{state.vel[1]!r}"
                detail |= {"start": list(state.pos), "start_tick": state.k}
            argv = self._robot_argv(c.ident, **kw)
            inherit = False
        elif c.role == "clock":
            tick = self._decode_tick(self.last_tick)
            first = self._decode_tick(self.first_tick)
            kw = {}
            if tick is not None:
                kw["resume_tick"] = tick.k
                detail["resume_after_tick"] = tick.k
            if first is not None:
                kw["t0_wall"] = first.sent
            argv = self._clock_argv(**kw)
            inherit = False
        else:
            argv = self._monitor_argv(resume=True)
            inherit = True
        new = self._start_again(c, argv, inherit)
        self.retired.append(c)
        self.children[self.children.index(c)] = new
        detail["pid"] = new.proc.pid
        return detail

    def _kill(self, c: Child) -> None:
        c.fault_killed = True
        c.expected_exit = True
        with contextlib.suppress(ProcessLookupError):
            c.proc.send_signal(signal.SIGKILL)
        with contextlib.suppress(subprocess.TimeoutExpired):
            c.proc.wait(timeout=5)
        c.died_at = time.monotonic()

    def _last_state(self, i: int) -> m.StateMsg | None:
        """Robot i's state of the highest tick among the last ones it sent."""
        best = None
        for payload in list(self.last_state.get(i, ())):
            try:
                msg = m.decode_state(payload, i, self.plan.swarm)
            except m.BadMessage:
                continue
            if isinstance(msg, m.StateMsg) and (best is None or msg.k > best.k):
                best = msg
        return best

    def _decode_tick(self, payload: bytes | None) -> m.TickMsg | None:
        if payload is None:
            return None
        try:
            msg = m.decode_clock(payload, self.plan.swarm)
        except m.BadMessage:
            return None
        return msg if isinstance(msg, m.TickMsg) else None
