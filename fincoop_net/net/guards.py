"""What a receiver accepts: tick order, plausible positions and stops, and reject counting."""

from __future__ import annotations

import logging
import math
import time

from fincoop_net.net.wire import BadMessage, StopMsg, check_stop


class TickOrder:
    """The 'tick never goes backwards, and never jumps out of the run' rule, per sender.

    ``accept`` returns False for an exact repeat of a sender's newest tick (robots re-send
    state 0 until the clock starts) and raises BadMessage, recording nothing, for a tick
    that is older, beyond the run's last tick ``last`` (K), or implausibly far ahead of
    ``front``: the newest tick this receiver knows of (its own, or any accepted message's).
    One forged tick from the far future would otherwise become a sender's "newest" and
    every genuine tick after it would be refused as going backwards.

    Plausible means (``slack`` None: any tick) at most ``slack`` ticks past ``front``, plus, with ``dt`` given
    (realtime: ticks follow the wall clock), twice the ticks that wall time since the front
    last moved allows. A longer jump is taken only when the same sender's next message
    continues from it (``slack`` ticks on): a receiver that was away (a restarted monitor, a
    robot rejoining from scratch) catches up with one message's delay, while a lone forged
    message is refused (two in a row from one sender are taken like genuine ones). Such a
    catch-up refusal, once corroborated, is counted in ``withdrawn`` (and its reason in
    ``withdrawn_reasons``): a receiver reports rejected messages net of these, as the message
    was genuine and only came first."""

    def __init__(
        self, last: int | None = None, *, front: int = 0, slack: int | None = None, dt: float | None = None
    ) -> None:
        self.newest: dict[object, int] = {}
        self.last = last
        self.front = front
        self.slack = slack
        self.dt = dt
        self._front_at = time.monotonic()
        self._held: dict[object, int] = {}  # sender -> a far tick awaiting its sender's next one
        self._held_why: dict[object, str] = {}  # sender -> the reason its far tick was refused with
        self.withdrawn = 0
        self.withdrawn_reasons: dict[str, int] = {}  # as Rejects.by_reason counts them

    def advance(self, k: int) -> None:
        """The receiver itself reached tick ``k`` (a robot acted, the clock ticked)."""
        if k > self.front:
            self.front = k
            self._front_at = time.monotonic()

    def limit(self) -> int:
        """The furthest tick accepted right now without corroboration."""
        if self.slack is None:
            return 2**62
        lim = self.front + self.slack
        if self.dt:
            lim += int(2 * (time.monotonic() - self._front_at) / self.dt)
        return lim

    def accept(self, sender: object, k: int) -> bool:
        if self.last is not None and k > self.last:
            raise BadMessage(f"tick {k} outside the run 0..{self.last}")
        last = self.newest.get(sender)
        if last is not None:
            if k < last:
                raise BadMessage(f"tick went backwards for {sender}: {k} after {last}")
            if k == last:
                return False
        if k > self.limit():
            held = self._held.get(sender)
            if held is None or not held <= k <= held + self.slack:
                why = f"tick {k} implausibly far ahead of tick {self.front}"
                if len(self._held) < 4096:  # bounded: senders are few, ids in keys are not
                    self._held[sender] = k
                    self._held_why[sender] = why
                raise BadMessage(why)
        held = self._held.pop(sender, None)
        why = self._held_why.pop(sender, None)
        if held is not None and why is not None and held <= k <= held + (self.slack or 0):
            # the sender's next message continues from the far tick: that was a catch-up
            self.withdrawn += 1
            short = why.split(":")[0][:40]
            self.withdrawn_reasons[short] = self.withdrawn_reasons.get(short, 0) + 1
        self.newest[sender] = k
        self.advance(k)
        return True


class Rejects:
    """Counts rejected messages and logs them at most once per ``every_s`` (one line with the
    count since the last line and the latest reason), so junk floods cannot flood the log."""

    def __init__(self, log: logging.Logger, every_s: float = 1.0) -> None:
        self.log = log
        self.every_s = every_s
        self.total = 0
        self.by_reason: dict[str, int] = {}
        self._unlogged = 0
        self._last_log = -math.inf

    def reject(self, key: str, err: BadMessage) -> None:
        self.total += 1
        self._unlogged += 1
        short = err.reason.split(":")[0][:40]
        self.by_reason[short] = self.by_reason.get(short, 0) + 1
        now = time.monotonic()
        if now - self._last_log >= self.every_s:
            self.log.warning(
                "rejected %d message(s) (total %d); latest on %s: %s",
                self._unlogged,
                self.total,
                key[:80],
                err.reason,
            )
            self._unlogged = 0
            self._last_log = now


class StateBounds:
    """Where a robot's published position can be, from the scenario: inside the workspace
    (give or take ``margin``: a control point ahead of its body, a small overshoot) and not
    deep inside an obstacle (the barrier keeps every robot outside; half the radius in is
    never reached). A state elsewhere -- (1e300, -1e300), an obstacle's centre -- is forged
    or broken: ``check`` raises BadMessage, and the receiver counts it as rejected."""

    def __init__(self, lo: tuple[float, float], hi: tuple[float, float], obstacles=(), margin: float = 0.0):
        self.lo = (float(lo[0]) - margin, float(lo[1]) - margin)
        self.hi = (float(hi[0]) + margin, float(hi[1]) + margin)
        self.margin = margin
        self.obstacles = tuple((float(x), float(y), float(r)) for x, y, r in obstacles)

    @classmethod
    def for_scenario(cls, scn) -> StateBounds:
        ws = scn.workspace
        diag = math.hypot(ws.max[0] - ws.min[0], ws.max[1] - ws.min[1])
        lead = scn.body_model.l
        margin = max(float(scn.radius) + lead, 0.05 * diag)
        obstacles = [(o.center[0], o.center[1], max(0.0, 0.5 * o.radius - lead)) for o in scn.obstacles]
        return cls(ws.min, ws.max, [ob for ob in obstacles if ob[2] > 0], margin)

    def check(self, pos: tuple[float, float]) -> None:
        x, y = pos
        if not (self.lo[0] <= x <= self.hi[0] and self.lo[1] <= y <= self.hi[1]):
            raise BadMessage(f"pos outside the workspace: ({x:.3g}, {y:.3g})")
        for ox, oy, deep in self.obstacles:
            if (x - ox) ** 2 + (y - oy) ** 2 < deep * deep:
                raise BadMessage(f"pos inside an obstacle: ({x:.3g}, {y:.3g}), centre ({ox:g}, {oy:g})")


class Reach:
    """How far a sender's position can get from its previous accepted one: at most
    ``speed`` x the ticks elapsed x ``dt``, plus ``slack`` (a control point ahead of its body
    swings by up to 2 l; a predicted pose misses by up to the body's margin; a measured
    plant's poses are each off by up to ``world.pose_noise``; rounding). A
    position farther away is forged or broken: ``check`` raises BadMessage, recording
    nothing. ``accept`` records a message the receiver took.

    In realtime a robot's state is a belief: its pose of the last tick, re-read from the
    plant, plus the step it commanded. A command the plant applied late, held or stopped
    moves that belief by up to two steps more than the body moved (``realtime=True``).

    A genuine jump (a robot restarted from its initial position, a replaced plant) is taken
    when the same sender's next message, of a later tick, is reachable from the jumped-to
    position: one lone forged position is refused, as ``TickOrder`` refuses one far tick."""

    REL = 1e-3  # laws saturate ||x'|| at max_speed exactly (finish()); this is rounding room

    def __init__(self, speed: float, dt: float, slack: float = 1e-6) -> None:
        self.step = float(speed) * float(dt) * (1.0 + self.REL)
        self.slack = float(slack)
        self.last: dict[object, tuple[int, float, float]] = {}
        self._held: dict[object, tuple[int, float, float]] = {}

    @classmethod
    def for_scenario(cls, scn, pose: bool = False, realtime: bool = False) -> Reach | None:
        """The bound for a robot's published state (``pose=False``: its control point) or
        the plant's pose of its body centre; None when the scenario has no speed limit."""
        vmax = scn.params.max_speed
        if vmax is None:
            return None
        body = scn.body_model
        slack = 1e-6 + (body.margin if pose else 2.0 * body.l + body.margin)
        # a measured plant's poses (world.pose_noise): each of the two may be off by that much
        slack += 2.0 * body.pose_noise
        ahead = scn.command_lead("realtime" if realtime else "lockstep")
        if not pose and ahead:
            # with a command lead a state is a plan from a predicted pose: two plans from
            # different poses may differ by what the body could do over both leads
            slack += 2.0 * ahead * float(vmax) * scn.dt
        if realtime and not pose:
            slack += 2.0 * float(vmax) * scn.dt
        return cls(vmax, scn.dt, slack)

    def _within(self, prev: tuple[int, float, float], k: int, pos: tuple[float, float]) -> bool:
        return math.hypot(pos[0] - prev[1], pos[1] - prev[2]) <= self.step * (k - prev[0]) + self.slack

    def check(self, sender: object, k: int, pos: tuple[float, float]) -> None:
        prev = self.last.get(sender)
        if prev is None or k <= prev[0]:
            return  # a sender's first message, or a tick the receiver's TickOrder judges
        if self._within(prev, k, pos):
            return
        held = self._held.get(sender)
        if held is not None and k > held[0] and self._within(held, k, pos):
            return  # it continues from the jump: a genuine one (see the class docstring)
        if len(self._held) < 4096 or sender in self._held:  # bounded, as TickOrder's
            self._held[sender] = (k, float(pos[0]), float(pos[1]))
        d = math.hypot(pos[0] - prev[1], pos[1] - prev[2])
        raise BadMessage(
            f"pos unreachable: {d:.3g} m from tick {prev[0]} to {k}, "
            f"at most {self.step * (k - prev[0]) + self.slack:.3g} m"
        )

    def accept(self, sender: object, k: int, pos: tuple[float, float]) -> None:
        prev = self.last.get(sender)
        if prev is None or k >= prev[0]:
            self.last[sender] = (k, float(pos[0]), float(pos[1]))
            self._held.pop(sender, None)


STOP_CONFIRM_S = 2.0  # a stop not known to be final is obeyed after this long with no tick after it


class StopGuard:
    """Which of the clock key's stop messages to obey, where anyone may publish on it (an
    open ``--listen`` endpoint: under the shipped ACL only the clock can, docs/deploy.md).

    Nothing on the wire says who sent a stop (Zenoh's ``source_info`` is whatever the
    publisher wrote), so its plausibility decides:

    - a stop outside the run (after tick K), or at a tick this receiver has a tick of the
      clock for already, is refused (``offer`` raises BadMessage): the clock's stop is of the
      tick after its last one;
    - "done" at K once this receiver has the clock's tick K-1 is final: obeyed at once;
    - any other stop is pending: obeyed ``grace_s`` after it came, unless a tick from the
      clock comes after it (``ticked``). The clock publishes every tick before its own stop
      and none after it (one publisher on one key: in order), so a tick after a stop means
      the clock is still running and that stop was not its: it is withdrawn (counted by the
      receiver as rejected, ``withdrawn`` here) and the receiver goes on.

    A realtime plant publishes pose k on the clock's tick k, and its last pose at the stop's
    tick: a receiver that hears its poses and not every tick (a realtime controller) takes
    them as the ticks' evidence (``offer``'s ``posed_k``, ``posed``): a stop is refused, or
    withdrawn, by a pose past its tick, and "done" at K is final once pose K-1 is in.

    The cost: a genuine early stop (a stall, a robot that left, a signal) is obeyed
    ``grace_s`` late. What stays open: a forger may end a run early if the clock's ticks
    reach this receiver more than ``grace_s`` apart, and a forged tick right after a genuine
    early stop withdraws it (the receiver then ends when the clock's token goes)."""

    def __init__(self, last: int | None, grace_s: float = STOP_CONFIRM_S) -> None:
        self.last = last
        self.grace_s = grace_s
        self.pending: StopMsg | None = None
        self.final = False
        self.withdrawn = 0
        self._at = 0.0
        self._held = 0  # stops pending since the clock's last tick (each is counted if withdrawn)

    def offer(self, msg: StopMsg, clock_k: int | None, posed_k: int | None = None) -> None:
        """A stop from the clock key; ``clock_k``: this receiver's newest tick of the clock;
        ``posed_k``: its newest pose of a realtime plant (None: not taken as evidence)."""
        check_stop(msg, self.last)
        if clock_k is not None and msg.k <= clock_k:
            raise BadMessage(f"stop at tick {msg.k}: the clock is at tick {clock_k} already")
        if posed_k is not None and msg.k < posed_k:
            raise BadMessage(f"stop at tick {msg.k}: the plant is at tick {posed_k} already")
        known = max(-1 if clock_k is None else clock_k, -1 if posed_k is None else posed_k)
        if self.final:
            return  # the clock's own final stop is in: a later one changes nothing
        if self.pending is None:
            self._at = time.monotonic()
        self.pending = msg
        self._held += 1
        self.final = msg.reason == "done" and (self.last is None or known >= self.last - 1)

    def ticked(self) -> int:
        """The clock's tick (new or an exact repeat) came: withdraw a pending stop that is not
        final. Returns how many stop messages that withdrew (0: none was pending)."""
        if self.pending is None or self.final:
            return 0
        n, self._held = self._held, 0
        self.pending = None
        self.withdrawn += n
        return n

    def posed(self, k: int) -> int:
        """A realtime plant's pose of tick k came: a pending "done" at K becomes final with
        pose K-1, and a pending stop that is not final is withdrawn by a pose past its tick
        (the clock ticked on). Returns how many stop messages that withdrew."""
        p = self.pending
        if p is None or self.final:
            return 0
        if p.reason == "done" and k <= p.k and (self.last is None or k >= self.last - 1):
            self.final = True
            return 0
        return self.ticked() if k > p.k else 0

    def due(self, clock_gone: bool = False) -> StopMsg | None:
        """The stop to obey now, if any (``clock_gone``: the clock's token went after it)."""
        if self.pending is None:
            return None
        if self.final or clock_gone or time.monotonic() - self._at >= self.grace_s:
            return self.pending
        return None

    def wait_s(self) -> float:
        """Seconds until a pending stop falls due (inf: none pending)."""
        if self.pending is None:
            return math.inf
        return 0.0 if self.final else max(0.0, self._at + self.grace_s - time.monotonic())
