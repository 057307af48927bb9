"""The monitor's receiving side: every message it hears, validated, into its recorder.

States, the clock's ticks and stop, liveliness, fault records, and the plant's side (poses,
commands, the world's frames, judgement and counters, docs/plant.md). A message that fails
a check is rejected, counted and logged, and changes nothing (a forged position is never
recorded). ``Receiver`` is the monitor's half that takes them: it works on the monitor's own
state (``_Monitor`` in net/monitor.py derives from it).
"""

from __future__ import annotations

import time

import msgpack

from fincoop_net.net import messages as m
from fincoop_net.net.faults import events as fl

_DATA, _ALIVE, _WAKE = "data", "alive", "wake"
OVERLAP_S = 2.0  # after the subscriptions' swap: how long a sample may still come twice
OVERLAP_KEPT = 4096  # accepted messages remembered meanwhile (bounded)


class Receiver:
    """``_handle`` takes one queued item (what Zenoh's callbacks put: data, liveliness)."""

    def _fault(self, ev: dict, t: float | None = None) -> None:
        """One fault record into the log, once (the launcher's seq numbers dedupe)."""
        if ev["seq"] in self.fault_seqs:
            return
        self.fault_seqs.add(ev["seq"])
        self.faults_heard += 1
        rec = {"kind": "event", "t": self.rec.t_now if t is None else t, "event": "fault", "detail": ev}
        rec["wall"] = ev.get("wall", time.time())
        self.writer.write(rec)
        self.log.info("fault: %s %s (%s)", ev["action"], ev["target"], ev["fault"])

    def _handle(self, item: tuple) -> None:
        kind = item[0]
        if kind == _WAKE:
            return
        if kind == _ALIVE:
            try:
                role, ident = m.parse_alive_key(item[1], self.swarm)
            except m.BadMessage:
                return
            up = item[2]
            if role == "robot" and ident.isdigit():
                i = int(ident)
                (self.alive.add if up else self.alive.discard)(i)
                if not up and self.stop is None and self.stop_guard.pending is None:
                    self.died.add(i)  # left before the end: no final stats will come
                if up:
                    self.died.discard(i)  # back (restarted, or its link healed)
            if role == "clock":
                self.clock_alive = up
                self.clock_seen = self.clock_seen or up
                self.clock_gone_at = None if up else time.monotonic()
                self.clock_gone_wall = None if up else item[3]
            if role != "monitor":
                self.rec.event("joined" if up else "left", wall=item[3], role=role, id=ident)
                self.log.info("%s %s %s", role, ident, "joined" if up else "left")
            return
        key, payload, at = item[1], item[2], item[3]
        # the N state keys, most of the traffic, by a lookup (no other check matches them)
        rid = self.state_ids.get(key)
        if rid is None and key.startswith(self.probe_prefix):
            return  # the round-trip probe, measured by its own subscriber
        self.received += 1
        # while ``_narrow`` swaps subscriptions one sample may come through both, on two
        # callback threads and so in either order: the second copy of an accepted message
        # is no junk (a tick would read as "went backwards")
        sig = None
        if self.overlap_until:
            if time.monotonic() < self.overlap_until:
                sig = (key, payload)
            else:  # the swap is long over: nothing is remembered any more
                self.overlap_until = 0.0
                self.overlap_seen.clear()
        failed = False
        try:
            if rid is None:
                if key == self.clock_key:
                    self._clock(m.decode_clock(payload, self.swarm))
                    return
                if key == self.fault_key:
                    try:
                        ev = fl.decode_fault_event(payload)
                        if ev["seq"] not in self.fault_seqs:  # a repeat is dropped by _fault
                            self.planned.take(ev)
                        self._fault(ev)
                    except ValueError as e:
                        raise m.BadMessage(str(e)) from None
                    return
                if key.endswith(("/pose", "/cmd")) or key in (self.world_key, self.frame_key, self.judge_key):
                    self._plant(key, payload)
                    return
                rid = m.parse_state_key(key, self.swarm)  # anything else under the swarm is junk
                if rid >= self.n:
                    raise m.BadMessage(f"robot id {rid} outside 0..{self.n - 1}")
            msg = m.decode_state(payload, rid, self.swarm)
            if isinstance(msg, m.StatsMsg):
                self.stats[rid] = msg
                self.pids[rid] = msg.pid
                return
            self.bounds.check(msg.pos)  # a forged position is never recorded
            if self.reach is not None:
                self.reach.check(rid, msg.k, msg.pos)
            if msg.k == self.order.newest.get(rid, -2) - 1:
                # a lockstep catch-up re-send for a neighbour (robot.py): not news, not junk
                if msg.k >= self.rec.next_k:
                    self.rec.states.setdefault(msg.k, {}).setdefault(rid, msg)
                return
            if not self.order.accept(rid, msg.k):
                return
        except m.BadMessage as e:
            failed = True
            if sig is not None and sig in self.overlap_seen:
                self.received -= 1
                return
            self.rejected += 1
            self.rejects.reject(key, e)
            return
        finally:
            if sig is not None and not failed:
                self.overlap_seen[sig] = None
                if len(self.overlap_seen) > OVERLAP_KEPT:
                    self.overlap_seen.popitem(last=False)
        if self.reach is not None:
            self.reach.accept(rid, msg.k, msg.pos)
        if msg.pid is not None:
            self.pids[rid] = msg.pid
        if msg.k == 0:
            self.have0.add(rid)
        self.seen.add(rid)
        self.latest[rid] = payload
        if msg.k >= self.rec.next_k:
            self.rec.states.setdefault(msg.k, {})[rid] = msg
        if msg.k >= self.rec.acct_k:  # an older tick's figures are final: a straggler is not kept
            self.rec.arrival[(rid, msg.k)] = at
        self.rec.newest_k = max(self.rec.newest_k, msg.k)

    def _plant(self, key: str, payload: bytes) -> None:
        """The world's poses (the truth the record keeps), the robots' commands, the world's
        final counters (docs/plant.md). Raises BadMessage for anything malformed."""
        if key == self.world_key:
            try:
                d = msgpack.unpackb(payload, raw=False)
            except Exception:  # noqa: BLE001 -- any msgpack failure is junk
                raise m.BadMessage("world stats: not msgpack") from None
            if not isinstance(d, dict) or d.get("type") != "world":
                raise m.BadMessage("world stats: not a world map")
            names = ("held", "stopped", "mispredicted", "rejected", "published", "received", "engine",
                     "engine_collisions", "all_commands_ms")  # fmt: skip
            self.world_stats = {k: d[k] for k in names if k in d}
            if "ros2" in d:  # the ROS 2 bridge's own counters (--plant ros2, net/ros2_plant.py)
                from fincoop_net.net.ros2_plant import checked_stats

                self.world_stats["ros2"] = checked_stats(d["ros2"])
            pid = d.get("pid")
            self.world_pid = pid if type(pid) is int and 0 < pid < 2**31 else None
            return
        if key == self.frame_key:
            self._frame(m.decode_frame(payload, self.swarm, self.n))
            return
        if key == self.judge_key:
            j = m.decode_judge(payload, self.swarm, self.n)
            if j.k > self.K:
                raise m.BadMessage(f"judgement of tick {j.k} outside the run 0..{self.K}")
            old = self.judge
            if old is None or (j.k, j.final) >= (old.k, old.final):
                self.judge = j  # the newest, the final one of a tick over a periodic one
            return
        if self.rec.framed:
            return  # the frames hold the same poses, and the commands as the world applied them
        if key.endswith("/pose"):
            rid = m.parse_robot_key(key, self.swarm, "pose")
            if rid >= self.n:
                raise m.BadMessage(f"robot id {rid} outside 0..{self.n - 1}")
            pose = m.decode_pose(payload, rid, self.swarm, self.n, sensed=False)
            self.bounds.check(pose.pose[:2])
            if pose.k > self.K:
                raise m.BadMessage(f"pose of tick {pose.k} outside the run 0..{self.K}")
            if self.pose_reach is not None:
                self.pose_reach.check(rid, pose.k, pose.pose[:2])
                self.pose_reach.accept(rid, pose.k, pose.pose[:2])
            self.rec.with_world = True
            if pose.k >= self.rec.next_k:
                self.rec.poses.setdefault(pose.k, {})[rid] = pose.pose
            return
        rid = m.parse_robot_key(key, self.swarm, "cmd")
        if rid >= self.n:
            raise m.BadMessage(f"robot id {rid} outside 0..{self.n - 1}")
        cmd = m.decode_cmd(payload, rid, self.swarm)
        if cmd.k > self.K:
            raise m.BadMessage(f"command of tick {cmd.k} outside the run 0..{self.K}")
        if cmd.k >= self.rec.next_k:
            self.rec.cmds.setdefault(cmd.k, {})[rid] = (cmd.a, cmd.b)

    def _frame(self, f: m.FrameMsg) -> None:
        """The world's frame of tick k: poses of tick k, the commands applied over [t_k-1, t_k]."""
        if f.k > self.K:
            raise m.BadMessage(f"frame of tick {f.k} outside the run 0..{self.K}")
        ids = range(f.i0, f.i0 + len(f.poses))
        xys = [p[:2] for p in f.poses]
        check = self.bounds.check
        for xy in xys:
            check(xy)  # a forged position is never recorded
        reach = self.pose_reach
        if reach is not None:  # every body within reach first: a bad frame records nothing
            for i, xy in zip(ids, xys, strict=True):
                reach.check(i, f.k, xy)
            for i, xy in zip(ids, xys, strict=True):
                reach.accept(i, f.k, xy)
        self.rec.with_world = True
        if not self.rec.framed:
            self._narrow()
        if f.k >= self.rec.next_k:
            self.rec.poses.setdefault(f.k, {}).update(zip(ids, f.poses, strict=True))
            if f.i0 + len(f.poses) == self.n:  # a tick's last part (the frames come in order)
                self.rec.framed_k = max(self.rec.framed_k, f.k)
        if f.applied is not None and f.k >= 1 and f.k - 1 >= self.rec.next_k:
            self.rec.cmds.setdefault(f.k - 1, {}).update(zip(ids, f.applied, strict=True))

    def _narrow(self) -> None:
        """The world sends frames: hear every key under the swarm except the per-robot pose and
        cmd streams (2N messages a tick this monitor would only have to take and drop; under
        congestion control BLOCK a slow taker holds the router's forwarding for everyone).
        Key expressions cannot exclude, so the rest is covered by chunk count: one, two, four
        or more chunks under the swarm, and of three the state and liveliness keys."""
        self.rec.framed = True
        self.overlap_until = time.monotonic() + OVERLAP_S
        p = f"{m.PREFIX}/{self.swarm}"
        keys = (f"{p}/*", f"{p}/*/*", f"{p}/robot/*/state", f"{p}/alive/*/*", f"{p}/*/*/*/*/**")
        wide = self.subs
        self.subs = [self.session.declare_subscriber(k, self.data) for k in keys]
        for s in wide:  # after: for a moment a sample may come twice, but none is missed
            s.undeclare()

    def _clock(self, msg: m.TickMsg | m.StopMsg) -> None:
        if not self._clock_msg(self.clock_key, msg):  # net/role.Follower: a stop, or no new tick
            return
        if msg.k >= self.rec.acct_k - 1:
            self.rec.sent[msg.k] = msg.sent
        if msg.k == 0:
            self.rec.sent0 = msg.sent
        self.rec.t_now = msg.t
