"""Export a recorded run to MCAP (https://mcap.dev), the container Foxglove and ROS tools open.

JSON messages with JSON-Schema schemas (clock, target, each robot's state, metrics, events)
beside Foxglove's own protobuf types (scene, poses, /tf; built in fincoop_net/foxglove.py);
stamps are the header's ``started_unix`` plus t, in ns; the log header is the MCAP metadata
"fincoop.header". docs/replay.md, "MCAP export", lists every channel and field.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fincoop_net.rundata import ReplayError, RunData, error_series, load_run

__all__ = ["CHANNELS", "SCHEMAS", "ExportResult", "export_mcap", "log_time_ns", "run_headings"]

_NUM = {"type": "number"}
_NUM_OR_NULL = {"type": ["number", "null"]}
_INT = {"type": "integer"}


def _schema(title: str, props: dict[str, Any], required: list[str]) -> dict[str, Any]:
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": title,
        "type": "object",
        "properties": props,
        "required": required,
    }


SCHEMAS: dict[str, dict[str, Any]] = {
    "fincoop.Clock": _schema(
        "fincoop.Clock",
        {"k": {**_INT, "description": "tick number"}, "t": {**_NUM, "description": "s"}},
        ["k", "t"],
    ),
    "fincoop.Target": _schema(
        "fincoop.Target",
        {"k": _INT, "t": _NUM, "x": _NUM_OR_NULL, "y": _NUM_OR_NULL, "vx": _NUM_OR_NULL, "vy": _NUM_OR_NULL},
        ["k", "t", "x", "y", "vx", "vy"],
    ),
    "fincoop.RobotState": _schema(
        "fincoop.RobotState",
        {"robot": _INT, "k": _INT, "t": _NUM, "x": _NUM, "y": _NUM, "vx": _NUM_OR_NULL, "vy": _NUM_OR_NULL},
        ["robot", "k", "t", "x", "y", "vx", "vy"],
    ),
    "fincoop.Metrics": _schema(
        "fincoop.Metrics",
        {
            "k": _INT,
            "t": _NUM,
            "tracking_error": _NUM_OR_NULL,
            "consensus_error": _NUM_OR_NULL,
            "min_clearance": _NUM_OR_NULL,
            "min_separation": _NUM_OR_NULL,
        },
        ["k", "t", "tracking_error", "consensus_error", "min_clearance", "min_separation"],
    ),
    "fincoop.Event": _schema(
        "fincoop.Event",
        {"t": _NUM, "event": {"type": "string"}, "detail": {"type": "object"}},
        ["t", "event", "detail"],
    ),
}

CHANNELS = {
    "/fincoop/clock": "fincoop.Clock",
    "/fincoop/target": "fincoop.Target",
    "/fincoop/robot/{i}/state": "fincoop.RobotState",
    "/fincoop/metrics": "fincoop.Metrics",
    "/fincoop/events": "fincoop.Event",
}


@dataclass
class ExportResult:
    path: Path
    messages: int
    channels: int
    run: RunData


def log_time_ns(started_unix: float | None, t: float) -> int:
    """MCAP log time: wall-clock start of the run plus clock time t, in ns (never negative)."""
    ok = (
        isinstance(started_unix, int | float)
        and not isinstance(started_unix, bool)
        and math.isfinite(started_unix)
    )
    base = float(started_unix) if ok else 0.0
    # Whole seconds, fraction and t separately: (base + t) * 1e9 as one float is only good to
    # ~256 ns at today's epoch, and tick spacing must come out exact.
    whole = math.floor(base)
    return max(0, whole * 1_000_000_000 + round((base - whole) * 1e9) + round(t * 1e9))


def _f(x: float) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def _json_value(obj: Any) -> Any:
    """Event details are msgpack values: bytes become hex, anything odd its repr."""
    if isinstance(obj, dict):
        return {str(k): _json_value(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_json_value(v) for v in obj]
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if obj is None or isinstance(obj, bool | int | str):
        return obj
    if isinstance(obj, bytes):
        return obj.hex()
    return repr(obj)


def _dumps(obj: dict[str, Any]) -> bytes:
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()


def export_mcap(path: str | Path | RunData, out: str | Path | None = None) -> ExportResult:
    """Write the run at ``path`` (run dir, log, or RunData) as MCAP to ``out`` (default
    <run dir>/run.mcap). The file appears whole or not at all (written aside, then renamed)."""
    from mcap.writer import Writer

    run = path if isinstance(path, RunData) else load_run(path)
    if run.k_count == 0:
        raise ReplayError(f"{run.log_path}: no tick record survived, nothing to export")
    dest = Path(out) if out is not None else run.run_dir / "run.mcap"
    if dest.is_dir():
        raise ReplayError(f"{dest}: is a directory; give a file name for the MCAP export")
    start = run.header.get("started_unix")
    errs = error_series(run)
    tmp = dest.with_name(f".{dest.name}.tmp{os.getpid()}")
    count = 0
    try:
        with open(tmp, "wb") as fh:
            w = Writer(fh)
            w.start(profile="", library="fincoop-net")
            sid = {name: w.register_schema(name, "jsonschema", _dumps(s)) for name, s in SCHEMAS.items()}
            ch_clock = w.register_channel("/fincoop/clock", "json", sid["fincoop.Clock"])
            ch_target = w.register_channel("/fincoop/target", "json", sid["fincoop.Target"])
            ch_metrics = w.register_channel("/fincoop/metrics", "json", sid["fincoop.Metrics"])
            ch_events = w.register_channel("/fincoop/events", "json", sid["fincoop.Event"])
            ch_robot = [
                w.register_channel(f"/fincoop/robot/{i}/state", "json", sid["fincoop.RobotState"])
                for i in range(run.n)
            ]
            fox = _FoxgloveChannels(w, run)
            w.add_metadata(
                "fincoop.header",
                {str(k): json.dumps(_json_value(v)) for k, v in run.header.items() if k != "kind"},
            )

            def put(channel: int, t: float, msg: dict[str, Any], seq: int = 0) -> None:
                nonlocal count
                ns = log_time_ns(start, t)
                w.add_message(channel, log_time=ns, data=_dumps(msg), publish_time=ns, sequence=seq)
                count += 1

            # Events go in time order among the ticks, so readers that stream see them in place.
            ev = iter(run.events)
            pending = next(ev, None)
            reported = np.isfinite(run.positions).all(axis=2)
            count += fox.world(log_time_ns(start, float(run.times[0])))
            for row in range(run.k_count):
                k, t = int(run.ks[row]), float(run.times[row])
                while pending is not None and pending["t"] <= t:
                    put(ch_events, pending["t"], {k2: _json_value(v) for k2, v in pending.items()})
                    pending = next(ev, None)
                put(ch_clock, t, {"k": k, "t": t}, k)
                U, dU = run.targets[row], run.target_vel[row]
                put(
                    ch_target,
                    t,
                    {"k": k, "t": t, "x": _f(U[0]), "y": _f(U[1]), "vx": _f(dU[0]), "vy": _f(dU[1])},
                    k,
                )
                for i in np.flatnonzero(reported[row]):
                    p, v = run.positions[row, i], run.velocities[row, i]
                    msg = {"robot": int(i), "k": k, "t": t, "x": float(p[0]), "y": float(p[1])}
                    msg |= {"vx": _f(v[0]), "vy": _f(v[1])}
                    put(ch_robot[i], t, msg, k)
                count += fox.tick(row, log_time_ns(start, t), reported[row])
                put(
                    ch_metrics,
                    t,
                    {
                        "k": k,
                        "t": t,
                        "tracking_error": _f(errs.tracking[row]),
                        "consensus_error": _f(errs.consensus[row]),
                        "min_clearance": _f(errs.clearance[row]),
                        "min_separation": _f(errs.separation[row]),
                    },
                    k,
                )
            while pending is not None:
                put(ch_events, pending["t"], {k2: _json_value(v) for k2, v in pending.items()})
                pending = next(ev, None)
            w.finish()
        tmp.replace(dest)
    except OSError as e:
        tmp.unlink(missing_ok=True)
        raise ReplayError(f"{dest}: cannot write MCAP: {e.strerror or e}") from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return ExportResult(path=dest, messages=count, channels=4 + run.n + len(fox.channels), run=run)


def run_headings(run: RunData) -> np.ndarray | None:
    """Headings (K, N) in rad when the log carries them (NaN where unknown), else None."""
    h = run.headings
    if h is None:
        return None
    h = np.asarray(h, dtype=float)
    return h if h.shape == run.positions.shape[:2] and np.isfinite(h).any() else None


class _FoxgloveChannels:
    """The Foxglove-native channels of an export (fincoop_net/foxglove.py), on the same writer."""

    def __init__(self, w, run: RunData) -> None:
        from fincoop_net import foxglove as fx

        self.fx, self.w, self.run = fx, w, run
        schema_ids: dict[str, int] = {}
        self.channels: dict[str, int] = {}
        for topic, cls in fx.TOPICS.items():
            sch = cls.get_schema()
            if sch.name not in schema_ids:
                schema_ids[sch.name] = w.register_schema(sch.name, sch.encoding, sch.data)
            self.channels[topic] = w.register_channel(topic, "protobuf", schema_ids[sch.name])
        self.radius = fx.disk_radius(run.scenario)
        self.colors = fx.robot_colors(max(1, run.n))
        self.headings = run_headings(run)
        self.centres = run.centres  # the bodies: a unicycle's disk is l behind its control point

    def _put(self, topic: str, ns: int, msg, seq: int = 0) -> int:
        self.w.add_message(
            self.channels[topic], log_time=ns, data=msg.encode(), publish_time=ns, sequence=seq
        )
        return 1

    def world(self, ns: int) -> int:
        return self._put(
            self.fx.TOPIC_WORLD, ns, self.fx.world_update(self.run.scenario, self.run.targets, ns)
        )

    def tick(self, row: int, ns: int, reported: np.ndarray) -> int:
        fx, run = self.fx, self.run
        k, t = int(run.ks[row]), float(run.times[row])
        # a unicycle with no heading in this record has no known centre: not drawn
        ids = np.flatnonzero(reported & np.isfinite(self.centres[row]).all(axis=1))
        pos = self.centres[row, ids]
        head = None if self.headings is None else self.headings[row, ids]
        scene = fx.swarm_update(
            ns,
            ids.tolist(),
            pos,
            radius=self.radius,
            colors=self.colors,
            ks=[k] * len(ids),
            ts=[t] * len(ids),
            headings=head,
            target=run.targets[row],
        )
        self._put(fx.TOPIC_SCENE, ns, scene, k)
        self._put(fx.TOPIC_POSES, ns, fx.poses_msg(ns, pos, head), k)
        self._put(fx.TOPIC_TF, ns, fx.transforms_msg(ns, ids.tolist(), pos, head), k)
        return 3
