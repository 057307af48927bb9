"""The in-process bus of the robot-tick profile (bench/profile.py ``tick_profile``): it hands
every published payload to the subscribers of its key, as the router would, but in one
thread and with no transport. A measuring instrument, not a transport: nothing of the
runtime uses it.
"""

from __future__ import annotations

from collections import Counter, defaultdict, deque
from collections.abc import Callable

import zenoh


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
