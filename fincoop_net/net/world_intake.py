"""The world's command intake: each robot's command taken in (checked, deduplicated,
conflicts refused) and the commands its body moves with on a tick -- realtime with a hold or
a stop, or planned ahead with a command lead (docs/plant.md). ``WorldIntake`` works on the
world loop's own state (``_World`` in net/world.py derives from it).
"""

from __future__ import annotations

import numpy as np

from fincoop_net.net import messages as m
from fincoop_net.plant import take_planned


class WorldIntake:
    """What the world does with the robots' commands."""

    def _sent(self, i: int, c: m.CmdMsg) -> tuple[float, float]:
        """What robot i's command ``c`` asks of its body: nothing when another command came
        for the same tick (the body stops: which of the two is genuine is not known)."""
        return (0.0, 0.0) if c.k in self.conflicted[i] else (c.a, c.b)

    def _realtime_cmds(self, kk: int) -> np.ndarray:
        """The commands applied over [t_kk, t_kk+1]: each robot's of tick kk, else a hold of
        the previous one while its pose is at most ``max_age`` ticks old, else zero."""
        out = np.zeros((self.n, 2))
        if self.lead:
            return self._planned_cmds(kk, out)
        for i in range(self.n):
            c = self.cmds.get(i)
            if c is not None and c.k == kk:
                self.applied[i] = c
            else:
                # the newest command there is (a late one, or the one applied last)
                old = self.applied.get(i)
                if c is None or (old is not None and old.k > c.k):
                    c = old
                if c is None:
                    continue  # never commanded: the body stays where it is
                if kk - c.k > self.max_age:
                    self.stopped += 1
                    continue
                self.applied[i] = c
                self.held += 1
            out[i] = self._sent(i, c)
        return out

    def _planned_cmds(self, kk: int, out: np.ndarray) -> np.ndarray:
        """With a lead: each robot's command planned for tick kk, if the body is where it was
        planned for; else zero (a late command, a failed prediction)."""
        poses = self.plant.poses().tolist()
        for i in range(self.n):
            c, ok = take_planned(self.ahead[i], kk, tuple(poses[i]), self.body)
            if not ok:
                # counted once the robot commands at all (not before its first command)
                self.stopped += c is not None or self.cmds.get(i) is not None
                self.mispredicted += c is not None
                continue
            self.applied[i] = c
            out[i] = self._sent(i, c)
        return out

    def _on_cmd(self, key: str, payload: bytes, came: float) -> None:
        rid = self.cmd_ids.get(key)
        if rid is None:
            rid = m.parse_robot_key(key, self.swarm, "cmd")  # raises: not one of ours
        if rid >= self.n:
            raise m.BadMessage(f"robot id {rid} outside 0..{self.n - 1}")
        try:
            cmd = m.decode_cmd(payload, rid, self.swarm)
        except m.BadMessage as e:  # on one of our robots' keys: a command refused
            self.counts.refuse(rid, "non_finite" if "not finite" in e.reason else "malformed")
            raise
        if cmd.k > self.k + self.lead or cmd.k > self.K:
            self.counts.refuse(rid, "outside_window")
            raise m.BadMessage(f"command for tick {cmd.k}, but the poses are of tick {self.k}")
        old = self.cmds.get(rid)
        if old is not None and cmd.k <= old.k:
            self._not_newest(rid, cmd, old)
            return
        self.cmds[rid] = cmd
        if self.lead:
            self.ahead[rid][cmd.k] = cmd
        # every robot's newest command is of tick >= cmd.k once the robots counted at the
        # ticks >= cmd.k are all N: counted per tick, not by a scan of N a command
        if old is not None:
            self.cmds_in[old.k] -= 1
            if not self.cmds_in[old.k]:
                del self.cmds_in[old.k]
        self.cmds_in[cmd.k] = self.cmds_in.get(cmd.k, 0) + 1
        at = self.tick_at.get(cmd.k - self.lead)  # the tick of the pose it was computed from
        if at is not None and sum(c for kk, c in self.cmds_in.items() if kk >= cmd.k) == self.n:
            self.all_in_ms.append((came - at) * 1e3)
            del self.tick_at[cmd.k - self.lead]

    def _not_newest(self, rid: int, cmd: m.CmdMsg, old: m.CmdMsg) -> None:
        """A command of robot ``rid`` for a tick it has commanded already (``old``: its newest).
        The same message again is a repeat. A different one for that tick is a conflict --
        a robot sends one command a tick: anyone else on its key is forging, and the body
        stops for the tick, both refused. One for an older tick comes too late."""
        if cmd.k < old.k:
            self.counts.refuse(rid, "outside_window")
            return
        if cmd == old:
            return
        seen = self.conflicted[rid]
        self.counts.refuse(rid, "conflict", 1 if cmd.k in seen else 2)  # first: both commands
        seen.add(cmd.k)
        for kk in [kk for kk in seen if kk < self.k - 2 * self.lead - 8]:
            seen.discard(kk)  # applied long ago: bounded

    def _take_cmds(self) -> None:
        """Realtime: handle the commands queued since the loop last woke (in arrival order)."""
        cq = self.cq
        if cq is self.q:
            return  # lockstep: the commands came through the loop's own queue
        while not cq.empty():
            self._handle(cq.get_nowait())
