"""The robot's step on a tick: lockstep on every neighbour's state of the tick, realtime on
each neighbour's newest, a controller on its plant's pose (docs/runtime.md, "Protocol").
``RobotStep`` works on the robot loop's own state (``_RobotLoop`` in net/robot.py derives
from it); it publishes through the loop's ``_publish_state``.
"""

from __future__ import annotations

import math

from fincoop_net.core.agent import NonFiniteState, Tick
from fincoop_net.net import messages as m

MAX_CATCHUP = 100  # realtime: a backlog up to this many ticks is stepped through (steps are cheap)
# Realtime ignores a neighbour whose newest state is older than STALE_S (docs/faults.md: a
# dead or cut-off robot must not hold the others back; longer than any delay we test, 0.5 s).
STALE_S = 1.0


def _refuse_non_finite(k: int, i: int, what: str, values: tuple[float, float]) -> None:
    """A NaN or infinite command or state (an overflowing law) is never published: every
    receiver would reject it and the swarm would stall on the missing robot."""
    if not (math.isfinite(values[0]) and math.isfinite(values[1])):  # pairs, every tick: no generator
        raise NonFiniteState(f"tick {k}: robot {i}'s {what} is not finite ({', '.join(map(repr, values))})")


def ticks_skipped(k_next: int, k: int, lead: int) -> int:
    """The ticks a robot whose next tick is ``k_next`` skips by acting on tick ``k``. Before
    its first act none of ticks 0..L-1 can be had with a command lead L (its first command,
    from pose 0, is for tick L; the records hold the plant's poses there): only the ticks from
    L on count, whichever pose it first acts on."""
    first = lead if k_next == 0 else k_next
    return max(0, k - first)


class RobotStep:
    """How the robot acts on a tick (``_advance``: every step it can take now)."""

    def _act(
        self, tick: m.TickMsg | Tick, nbrs: dict[int, m.StateMsg], pose: m.PoseMsg | None = None
    ) -> None:
        a = self.agent
        x0 = self.x
        self.c.skipped += ticks_skipped(a.k, tick.k, self.ctrl.lead if self.ctrl is not None else 0)
        self._dt = tick.dt
        # A state message is a Neighbour as the law reads one (its k, t and z): no copy a tick
        tk = tick if type(tick) is Tick else Tick(tick.k, tick.t, tick.dt, tick.U, tick.dU, tick.U_next)
        cmd = None
        if pose is None:
            a.act(tk, nbrs)
        else:  # a controller: from the plant's pose, a command for the body
            cmd, _ = self.ctrl.command(tk, nbrs, pose.pose, pose.k, pose.sensed, pose.ks)
            _refuse_non_finite(tick.k, a.id, "command", (cmd.a, cmd.b))
        self.x, self.vel = a.x_tuple, a.v_tuple
        _refuse_non_finite(tick.k, a.id, "velocity", self.vel)
        _refuse_non_finite(tick.k + 1, a.id, "position", self.x)
        self.order.advance(a.k)
        if cmd is not None:  # first: the plant waits for it (it is checked finite with the state)
            self.cmd_pub.put(m.encode_cmd(m.CmdMsg(self.swarm, a.id, cmd.k, cmd.a, cmd.b, cmd.at)))
            self.c.published += 1
        self._publish_state()
        if self.ros is not None:  # after the swarm's own messages: ROS 2 never delays them
            at = pose.pose if pose is not None else (x0[0], x0[1], 0.0)
            self.ros.tick(tick.k, at, (cmd.a, cmd.b) if cmd is not None else self.vel)

    def _advance(self) -> None:
        a = self.agent
        if self.mode == "lockstep":
            while (
                a.k in self.ticks
                and all(a.k in self.buf[j] for j in self.nbr_ids)
                and (self.ctrl is None or a.k in self.poses)
            ):
                k = a.k
                tick = self.ticks.pop(k)
                self._act(tick, {j: self.buf[j][k] for j in self.nbr_ids}, self.poses.pop(k, None))
                self.poses = {kk: p for kk, p in self.poses.items() if kk > k}
                for j in self.nbr_ids:  # drop states no longer needed
                    self.buf[j] = {kk: s for kk, s in self.buf[j].items() if kk > k}
        elif self.ctrl is not None:
            self._advance_controller()
        else:
            pending = [t for t in self.rt_ticks if t.k >= a.k]
            self.rt_ticks = []
            if len(pending) > MAX_CATCHUP:  # too far behind: jump to the newest tick
                pending = pending[-1:]
            for tick in pending:  # a short backlog is caught up, so x stays x(t_{k+1})
                self._act(tick, self._newest_at(tick.k))

    def _advance_controller(self) -> None:
        """Realtime controller: the newest pose k (the plant publishes pose k on the clock's
        tick k) plans tick k + L, L the command lead (0: act on pose k at once; with L > 0
        the plant applies that command at its tick k + L, docs/model.md §10), with the
        clock's tick computed here from the scenario, as the clock computes it. A robot whose
        poses stop coming stops commanding; nothing is planned past tick K-1 (pose K, the
        plant's last, has no tick: the run is over)."""
        a, lead = self.agent, self.ctrl.lead
        if not self.started:
            return  # before the clock's first tick the poses are the plant's pose 0 re-sent
        last = (self.ticks_total if self.ticks_total is not None else 2**62) - 1
        ready = [k for k in self.poses if a.k <= k + lead <= last]
        if not ready:
            self.poses = {}  # each planned its tick already, or would plan one past the run
            return
        k = max(ready)
        self._act(self.ctrl.tick_at(k + lead), self._newest_at(k + lead), self.poses[k])
        self.poses = {kk: p for kk, p in self.poses.items() if kk > k}

    def _newest_at(self, k: int) -> dict[int, m.StateMsg]:
        """Realtime: each neighbour's newest state of a tick <= k. A state of a later tick
        (the neighbour is ahead of this robot) would compare z_j(t_k+1) with z_i(t_k): a
        bias that drags the swarm, so it waits in the buffer for its own tick."""
        out = {}
        for j in self.nbr_ids:
            b = self.buf[j]
            if not b:
                continue
            if len(b) == 1:  # the common case: one state, the one to use (nothing to drop)
                kk = next(iter(b))
            else:
                usable = [kk for kk in b if kk <= k]
                kk = max(usable) if usable else min(b)
                self.buf[j] = {q: v for q, v in b.items() if q >= kk}
            if (k - kk) * self._dt > STALE_S:
                continue  # dead, paused or cut off: do not follow where it was (STALE_S)
            out[j] = b[kk]
        return out
