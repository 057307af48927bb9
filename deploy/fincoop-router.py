#!/usr/bin/env python3
"""A Zenoh router in Python (no zenohd needed): ``fincoop-router.py -c router.json5 [-l EP] [-e EP]``.

Opens one session in router mode from the config file (``-l`` replaces its listen endpoints,
``-e`` its connect endpoints: the routers of other hosts this one peers with) and
holds it until SIGTERM or SIGINT. Needs only the ``eclipse-zenoh`` package. Exit status 0
on a signal, 2 on a bad config, 1 when the session cannot open (port in use, bad cert).
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="Run a Zenoh router for a fincoop site.")
    p.add_argument("-c", "--config", required=True, help="Zenoh JSON5 config (mode router)")
    p.add_argument(
        "-l",
        "--listen",
        action="append",
        default=[],
        help="listen endpoint, replaces the config's (repeatable)",
    )
    p.add_argument(
        "-e",
        "--connect",
        action="append",
        default=[],
        help="another router to connect to, replaces the config's (repeatable)",
    )
    args = p.parse_args(argv)
    import zenoh

    try:
        conf = zenoh.Config.from_file(args.config)
        if args.listen:
            conf.insert_json5("listen/endpoints", json.dumps(args.listen))
        if args.connect:
            conf.insert_json5("connect/endpoints", json.dumps(args.connect))
        conf.insert_json5("mode", '"router"')
    except Exception as e:  # noqa: BLE001 -- zenoh raises its own error types
        print(f"fincoop-router: bad config {args.config!r}: {str(e).split(' at /')[0]}", file=sys.stderr)
        return 2
    stop = threading.Event()
    for s in (signal.SIGTERM, signal.SIGINT):
        signal.signal(s, lambda *_: stop.set())
    try:
        session = zenoh.open(conf)
    except Exception as e:  # noqa: BLE001
        print(f"fincoop-router: cannot start: {str(e).split(' at /')[0]}", file=sys.stderr)
        return 1
    with session:
        endpoints = json.loads(conf.get_json("listen/endpoints"))
        print(f"fincoop-router: up, zid {session.zid()}, listening on {endpoints}", flush=True)
        while not stop.wait(1.0):
            pass
    print("fincoop-router: stopped", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
