"""A restarted robot's rejoin: it asks the swarm for its own newest state (the monitor answers
queries on the state keys) and resumes from it, never from a reply past the clock's newest
tick (docs/faults.md, "Recovery"; docs/runtime.md, "Restarts").
"""

from __future__ import annotations

import contextlib
import logging
import queue
import time
from collections.abc import Callable

import zenoh

from fincoop_net.net import messages as m


def last_state_in_swarm(
    session: zenoh.Session,
    swarm: str,
    robot_id: int,
    timeout_s: float,
    log: logging.Logger,
    usable: Callable[[m.StateMsg], str | None] = lambda _: None,
) -> m.StateMsg | None:
    """The newest state of robot ``robot_id`` that anyone in the swarm answers for (a query on
    its state key; the monitor answers, docs/faults.md "Recovery"). Replies are validated like
    every message, and by ``usable`` (why a state cannot be resumed from, or None): a bad one
    is logged and ignored. None when no one answers in ``timeout_s``.

    A reply of a tick past the clock's newest (heard for up to ``timeout_s`` when any reply
    is past tick 0) is refused too: resuming from a forged far-future state would leave the
    robot waiting for ticks that never come."""
    best: m.StateMsg | None = None
    found: list[tuple[m.StateMsg, object]] = []
    try:
        replies = session.get(
            m.state_key(swarm, robot_id), timeout=timeout_s, consolidation=zenoh.ConsolidationMode.NONE
        )
        for reply in replies:
            sample = reply.ok
            if sample is None:
                continue
            try:
                msg = m.decode_state(sample.payload.to_bytes(), robot_id, swarm)
                if not isinstance(msg, m.StateMsg):
                    raise m.BadMessage("not a state")
                why = usable(msg)
                if why is not None:
                    raise m.BadMessage(why)
            except m.BadMessage as e:
                log.warning("ignored a bad reply to the rejoin query from %s: %s", reply.replier_id, e)
                continue
            found.append((msg, reply.replier_id))
    except zenoh.ZError as e:  # e.g. an ACL that denies the query: start as configured
        log.warning("rejoin query failed: %s", e)
    if any(msg.k > 0 for msg, _ in found):
        now = clock_tick_now(session, swarm, timeout_s)
        for msg, who in found:
            if now is not None and msg.k > now + 1:
                log.warning(
                    "ignored a reply to the rejoin query from %s: tick %d is past the clock's %d",
                    who,
                    msg.k,
                    now,
                )
                continue
            if best is None or msg.k > best.k:
                best = msg
    elif found:
        best = found[0][0]
    return best


def clock_tick_now(session: zenoh.Session, swarm: str, timeout_s: float) -> int | None:
    """The tick of the first valid tick message heard on the clock key within ``timeout_s``
    (a running clock ticks every dt, a blocked lockstep clock re-sends every RESEND_S)."""
    got: queue.SimpleQueue = queue.SimpleQueue()
    sub = session.declare_subscriber(m.clock_key(swarm), zenoh.handlers.Callback(got.put, indirect=False))
    try:
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            try:
                sample = got.get(timeout=left)
            except queue.Empty:
                break
            with contextlib.suppress(m.BadMessage):
                return m.decode_tick(sample.payload.to_bytes(), swarm).k
    finally:
        sub.undeclare()
    return None
