"""A Foxglove WebSocket client for the live view (fincoop view): the protocol by hand with the
``websockets`` package (advertise / subscribe / binary message data), messages decoded with
Google's protobuf runtime from the schema the server advertises, not with foxglove-sdk.
tests/test_view.py and scripts/bench_foxglove.py read the view through it."""

from __future__ import annotations

import base64
import json
import socket
import struct
import time

from websockets.sync.client import connect

# foxglove-sdk 0.30 speaks foxglove.sdk.v1 (the successor of foxglove.websocket.v1, same messages);
# a client offers both, as Foxglove's app does
SUBPROTOCOLS = ["foxglove.websocket.v1", "foxglove.sdk.v1"]


def _decoder(channel: dict):
    """A protobuf message class from an advertised channel's schema (a FileDescriptorSet)."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(channel["schema"]))
    pool = descriptor_pool.DescriptorPool()
    pending = list(fds.file)
    while pending:  # add each file once its dependencies are in
        added = [fd for fd in pending if all(_has(pool, d) for d in fd.dependency)]
        assert added, "schema files with unresolved dependencies"
        for fd in added:
            pool.Add(fd)
            pending.remove(fd)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(channel["schemaName"]))


def _has(pool, name: str) -> bool:
    try:
        pool.FindFileByName(name)
        return True
    except KeyError:
        return False


class FoxgloveClient:
    """The client side of the protocol: channels from ``advertise``, ``subscribe``, and the binary
    message-data frames (opcode 1, uint32 subscription id, uint64 log time, payload)."""

    def __init__(self, url: str, sock: socket.socket | None = None, max_queue: int | None = 64) -> None:
        self.ws = connect(url, subprotocols=SUBPROTOCOLS, sock=sock, max_queue=max_queue, open_timeout=10)
        self.channels: dict[str, dict] = {}
        self.subs: dict[int, str] = {}
        deadline = time.monotonic() + 10
        while not self.channels and time.monotonic() < deadline:
            msg = self.ws.recv(timeout=10)
            if isinstance(msg, str):
                d = json.loads(msg)
                if d.get("op") == "advertise":
                    self.channels = {c["topic"]: c for c in d["channels"]}
        assert self.channels, "no advertise message"
        self.classes = {t: _decoder(c) for t, c in self.channels.items()}

    def subscribe(self, *topics: str) -> None:
        subs = []
        for j, topic in enumerate(topics, start=len(self.subs) + 1):
            self.subs[j] = topic
            subs.append({"id": j, "channelId": self.channels[topic]["id"]})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def messages(self, timeout: float):
        """(topic, log_time, decoded) until the server closes the connection or ``timeout`` s."""
        from websockets.exceptions import ConnectionClosed

        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                msg = self.ws.recv(timeout=max(0.01, deadline - time.monotonic()))
            except (TimeoutError, ConnectionClosed):
                return
            if isinstance(msg, bytes) and msg[0] == 1:
                _, sid, log_time = struct.unpack_from("<BIQ", msg)
                topic = self.subs[sid]
                yield topic, log_time, self.classes[topic].FromString(msg[13:])

    def close(self) -> None:
        self.ws.close()
