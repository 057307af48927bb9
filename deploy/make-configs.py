#!/usr/bin/env python3
"""Write the Zenoh configs of a secured fincoop swarm: TLS with mutual authentication,
user/password authentication and an access-control list (docs/deploy.md).

    deploy/make-configs.py --robots 5 --swarm paper-ring5 --router alpha --out site/

writes into OUT:

    router.json5      the site router: listens on tls/[::]:PORT, demands a client certificate
                      signed by the CA (mTLS) and a user/password from users.txt, and enforces
                      the ACL (robot i may put only fincoop/<swarm>/robot/i/state and .../cmd)
    users.txt         the router's user:password dictionary (fresh random passwords;
                      not with --auth mtls)
    robot<i>.json5    robot i: a client of the router, cert robot<i>, user robot<i>
    clock.json5       the clock (user clock), monitor.json5 the monitor (user monitor),
    world.json5       the world, the plant that moves the robots (user world)
    injector.json5    a fault injector: the only role that may put fault records (user injector)
    acl.json5         the access_control block alone, for review

Certificates come from deploy/make-test-ca.sh (or your own CA: CN = robot<i>, clock,
monitor, world, injector, router). ``--certs`` is the directory where they will be on every host.
``--auth usrpwd`` uses plain TCP and passwords only, ``--auth mtls`` TLS certificates only
(the ACL subjects then match the user name or the certificate CN alone).
``--acl-only`` prints the ACL block and writes nothing. Standard library only: it runs on
any machine with Python 3.
"""

from __future__ import annotations

import argparse
import json
import re
import secrets
import sys
from pathlib import Path

SWARM_RE = re.compile(r"^[A-Za-z0-9_.\-]{1,64}$")
ALL_MESSAGES = [
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "declare_queryable",
    "reply",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
]


AUTH_MODES = ("mtls+usrpwd", "usrpwd", "mtls")


def _subject(name: str, auth: str) -> dict:
    """A subject for role ``name``: its user name and/or certificate CN. Zenoh matches a
    subject only when every field given matches (checked with 1.10.2), so with both a stolen
    password alone or a stolen certificate alone is not enough."""
    sub: dict = {"id": name}
    if "usrpwd" in auth:
        sub["usernames"] = [name]
    if "mtls" in auth:
        sub["cert_common_names"] = [name]
    return sub


def acl_block(swarm: str, n: int, peer_routers: bool = False, auth: str = "mtls+usrpwd") -> dict:
    """The ``access_control`` config of a site router for robots 0..n-1 of ``swarm``.

    Deny by default. The clock and the monitor may subscribe to all the swarm's keys and
    receive them (egress); the world to the robots' commands, the clock and liveliness; robot
    i to the clock, the states, liveliness and its **own** pose only. Ingress puts and
    liveliness tokens are allowed per role on its own keys only: robot i its state and its
    command, the world the poses (``robot/*/pose``: it is the plant of every robot), its
    frames (every pose of a tick, for the monitor) and its stats; the clock alone the clock
    key (ticks and the stop), the injector alone the fault key (the records the monitor
    logs), and the probe's two legs: the monitor its ping, the clock its pong. A robot may
    query its own state key (rejoining after a restart) and only the monitor may answer
    (declare the queryable, reply) on the state keys, so no robot can feed another a forged
    last state. Subjects match the user name (usrpwd) and/or the certificate CN (mTLS)."""
    ks = f"fincoop/{swarm}"
    sub_messages = ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"]
    rules = [
        {
            "id": "subscribe",
            "messages": sub_messages,
            "flows": ["ingress"],
            "permission": "allow",
            "key_exprs": [f"{ks}/**"],
        },
        {
            "id": "deliver",
            "messages": ALL_MESSAGES,
            "flows": ["egress"],
            "permission": "allow",
            "key_exprs": [f"{ks}/**"],
        },
        {
            "id": "world-subscribe",
            "messages": sub_messages,
            "flows": ["ingress"],
            "permission": "allow",
            "key_exprs": [f"{ks}/robot/*/cmd", f"{ks}/clock", f"{ks}/alive/**"],
        },
        {
            "id": "world-deliver",
            "messages": ALL_MESSAGES,
            "flows": ["egress"],
            "permission": "allow",
            "key_exprs": [f"{ks}/robot/*/cmd", f"{ks}/clock", f"{ks}/alive/**"],
        },
        {
            # A publisher puts only while it knows of a matching subscriber (zenoh's write-side
            # filtering), and a declaration passes an egress rule only when its key expression
            # is included in the rule's (robot/*/cmd is not in robot/1/cmd): the world and the
            # robots are told of every subscriber of the swarm. Declarations only, no data.
            "id": "matching",
            "messages": ["declare_subscriber"],
            "flows": ["egress"],
            "permission": "allow",
            "key_exprs": [f"{ks}/**"],
        },
        {
            "id": "world-publish",
            "messages": ["put", "liveliness_token"],
            "flows": ["ingress"],
            "permission": "allow",
            "key_exprs": [
                f"{ks}/robot/*/pose",
                f"{ks}/world/frame",
                f"{ks}/world/stats",
                f"{ks}/alive/world/*",
            ],
        },
        {
            "id": "clock-publish",
            "messages": ["put"],
            "flows": ["ingress"],
            "permission": "allow",
            "key_exprs": [f"{ks}/clock"],
        },
        {
            "id": "clock-alive",
            "messages": ["liveliness_token"],
            "flows": ["ingress"],
            "permission": "allow",
            "key_exprs": [f"{ks}/alive/clock/*"],
        },
        {
            "id": "monitor-alive",
            "messages": ["liveliness_token"],
            "flows": ["ingress"],
            "permission": "allow",
            "key_exprs": [f"{ks}/alive/monitor/*"],
        },
        {
            "id": "monitor-answer",
            "messages": ["declare_queryable", "reply"],
            "flows": ["ingress"],
            "permission": "allow",
            "key_exprs": [f"{ks}/robot/*/state"],
        },
        {
            # the round-trip probe (zenoh_rtt_ms): the monitor pings, the clock echoes
            "id": "monitor-ping",
            "messages": ["put"],
            "flows": ["ingress"],
            "permission": "allow",
            "key_exprs": [f"{ks}/probe/ping"],
        },
        {
            "id": "clock-pong",
            "messages": ["put"],
            "flows": ["ingress"],
            "permission": "allow",
            "key_exprs": [f"{ks}/probe/pong"],
        },
        {
            # the fault records the monitor logs: written by a fault injector alone
            "id": "injector-publish",
            "messages": ["put"],
            "flows": ["ingress"],
            "permission": "allow",
            "key_exprs": [f"{ks}/fault"],
        },
    ]
    subjects = [_subject(name, auth) for name in ("clock", "monitor", "world", "injector")]
    policies = [
        {
            "id": "clock",
            "rules": ["subscribe", "deliver", "clock-publish", "clock-alive", "clock-pong"],
            "subjects": ["clock"],
        },
        {
            "id": "monitor",
            "rules": ["subscribe", "deliver", "monitor-alive", "monitor-answer", "monitor-ping"],
            "subjects": ["monitor"],
        },
        {
            # told of the monitor's subscription (``matching``): a publisher puts only then
            "id": "injector",
            "rules": ["matching", "injector-publish"],
            "subjects": ["injector"],
        },
        {
            "id": "world",
            "rules": ["world-subscribe", "world-deliver", "matching", "world-publish"],
            "subjects": ["world"],
        },
    ]
    robot_keys = [f"{ks}/clock", f"{ks}/robot/*/state", f"{ks}/alive/**"]
    for i in range(n):
        hears = [*robot_keys, f"{ks}/robot/{i}/pose"]  # its own pose, not another robot's
        rules.append(
            {
                "id": f"robot{i}-subscribe",
                "messages": sub_messages,
                "flows": ["ingress"],
                "permission": "allow",
                "key_exprs": hears,
            }
        )
        rules.append(
            {
                "id": f"robot{i}-deliver",
                "messages": ALL_MESSAGES,
                "flows": ["egress"],
                "permission": "allow",
                "key_exprs": hears,
            }
        )
        rules.append(
            {
                "id": f"robot{i}-own",
                "messages": ["put", "liveliness_token"],
                "flows": ["ingress"],
                "permission": "allow",
                "key_exprs": [f"{ks}/robot/{i}/state", f"{ks}/robot/{i}/cmd", f"{ks}/alive/robot/{i}"],
            }
        )
        rules.append(
            {
                "id": f"robot{i}-rejoin",
                "messages": ["query"],
                "flows": ["ingress"],
                "permission": "allow",
                "key_exprs": [f"{ks}/robot/{i}/state"],
            }
        )
        subjects.append(_subject(f"robot{i}", auth))
        policies.append(
            {
                "id": f"robot{i}",
                "rules": [
                    f"robot{i}-subscribe",
                    f"robot{i}-deliver",
                    "matching",
                    f"robot{i}-own",
                    f"robot{i}-rejoin",
                ],
                "subjects": [f"robot{i}"],
            }
        )
    if peer_routers:
        # The routers of other sites relay their robots' keys: trust them on the swarm's keys
        # (the per-robot check is made by each robot's own site router).
        rules.append(
            {
                "id": "site-router",
                "messages": ALL_MESSAGES,
                "flows": ["ingress", "egress"],
                "permission": "allow",
                "key_exprs": [f"{ks}/**"],
            }
        )
        # By certificate only: usrpwd authenticates just the side that connects, so the
        # router that accepted the link knows no user name for its peer (checked, 1.10.2).
        subjects.append(_subject("router", "mtls"))
        policies.append({"id": "router", "rules": ["site-router"], "subjects": ["router"]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def _dump(v, indent: int = 0) -> str:
    """JSON (valid JSON5) with lists of plain values on one line, for readable configs."""
    pad, inner = "  " * indent, "  " * (indent + 1)
    if isinstance(v, dict):
        if not v:
            return "{}"
        items = [f"{inner}{json.dumps(k)}: {_dump(x, indent + 1)}" for k, x in v.items()]
        return "{\n" + ",\n".join(items) + f"\n{pad}}}"
    if isinstance(v, list):
        if all(not isinstance(x, dict | list) for x in v):
            return "[" + ", ".join(json.dumps(x) for x in v) + "]"
        return "[\n" + ",\n".join(inner + _dump(x, indent + 1) for x in v) + f"\n{pad}]"
    return json.dumps(v)


def _json5(header: str, body: dict) -> str:
    """A JSON5 file: comment header, then the object."""
    lines = [f"// {line}".rstrip() for line in header.strip().splitlines()]
    return "\n".join(lines) + "\n" + _dump(body) + "\n"


def _tls(certs: str, name: str, server: bool) -> dict:
    tls = {"root_ca_certificate": f"{certs}/ca.crt"}
    if server:
        tls.update(listen_certificate=f"{certs}/{name}.crt", listen_private_key=f"{certs}/{name}.key")
    tls.update(
        connect_certificate=f"{certs}/{name}.crt",
        connect_private_key=f"{certs}/{name}.key",
        enable_mtls=True,
        verify_name_on_connect=True,
    )
    return tls


def _proto(auth: str) -> str:
    return "tls" if "mtls" in auth else "tcp"


def router_config(args, password: str | None) -> dict:
    # a lost host is declared gone after ~2 s; 16 batches of data queued per link, not 2:
    # bursts (N poses, a tick's fan-out) must not hold a link under congestion control BLOCK
    link: dict = {"tx": {"lease": 2000, "keep_alive": 4, "queue": {"size": {"data": 16}}}}
    transport: dict = {"link": link}
    if "mtls" in args.auth:
        link["tls"] = _tls(args.certs, "router", server=True)
    if "usrpwd" in args.auth:
        usrpwd = {"dictionary_file": args.users}
        if args.peer_router:  # this router's own credentials towards the other sites' routers
            usrpwd.update(user="router", password=password)
        transport["auth"] = {"usrpwd": usrpwd}
    return {
        "mode": "router",
        "listen": {"endpoints": [f"{_proto(args.auth)}/[::]:{args.port}"]},
        "connect": {"endpoints": list(args.peer_router)},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": transport,
        "access_control": acl_block(args.swarm, args.robots, bool(args.peer_router), args.auth),
    }


def client_config(args, name: str, password: str) -> dict:
    link: dict = {"tx": {"lease": 2000, "keep_alive": 4, "queue": {"size": {"data": 16}}}}
    transport: dict = {"link": link}
    if "mtls" in args.auth:
        link["tls"] = _tls(args.certs, name, server=False)
    if "usrpwd" in args.auth:
        transport["auth"] = {"usrpwd": {"user": name, "password": password}}
    return {
        "mode": "client",
        "connect": {"endpoints": [f"{_proto(args.auth)}/{args.router}:{args.port}"]},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": transport,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter
    )
    p.add_argument("--robots", "-n", type=int, required=True, help="number of robots (ids 0..N-1)")
    p.add_argument("--swarm", default="paper-ring5", help="swarm name in the keys (default: paper-ring5)")
    p.add_argument("--router", default="localhost", help="host name or address the clients connect to")
    p.add_argument("--port", type=int, default=7443, help="port of the router (default 7443)")
    p.add_argument(
        "--auth",
        choices=AUTH_MODES,
        default="mtls+usrpwd",
        help="how roles prove who they are: mutual TLS and a password (default), or one of them",
    )
    p.add_argument("--certs", default="/etc/fincoop/certs", help="certificate directory on the hosts")
    p.add_argument("--users", default="/etc/fincoop/users.txt", help="path of users.txt on the router host")
    p.add_argument(
        "--peer-router",
        action="append",
        default=[],
        help="tls/HOST:PORT of another site's router (repeatable)",
    )
    p.add_argument(
        "--users-from",
        type=Path,
        help="reuse the passwords of another site's users.txt (several sites, one set of credentials)",
    )
    p.add_argument("--out", type=Path, help="output directory (required unless --acl-only)")
    p.add_argument("--acl-only", action="store_true", help="print the access_control block only")
    args = p.parse_args(argv)

    def fail(msg: str) -> int:
        print(f"make-configs.py: error: {msg}", file=sys.stderr)
        return 2

    if not 1 <= args.robots <= 100000:
        return fail(f"--robots must be 1..100000, got {args.robots}")
    if not SWARM_RE.match(args.swarm):
        return fail(f"--swarm {args.swarm!r}: 1-64 letters, digits, '_', '.', '-'")
    if not 1 <= args.port <= 65535:
        return fail(f"--port must be 1..65535, got {args.port}")
    if not re.fullmatch(r"[A-Za-z0-9.\-:\[\]]+", args.router):
        return fail(f"--router {args.router!r} is not a host name or address")
    for ep in args.peer_router:
        if not re.fullmatch(r"(tls|tcp)/[A-Za-z0-9.\-:\[\]]+:\d+", ep):
            return fail(f"--peer-router {ep!r} is not an endpoint like tls/beta:7443")
    if args.peer_router and "mtls" not in args.auth:
        return fail(
            "--peer-router needs certificates (--auth mtls+usrpwd or mtls): routers prove who they are by TLS"
        )
    if args.acl_only:
        header = f"access_control block for swarm {args.swarm!r}, robots 0..{args.robots - 1}\n"
        header += f"written by: deploy/make-configs.py --acl-only --robots {args.robots} --swarm {args.swarm}"
        header += f" --auth {args.auth}"
        block = acl_block(args.swarm, args.robots, bool(args.peer_router), args.auth)
        sys.stdout.write(_json5(header, {"access_control": block}))
        return 0
    if args.out is None:
        return fail("--out DIR is required (or --acl-only)")
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    names = ["clock", "monitor", "world", "injector"] + [f"robot{i}" for i in range(args.robots)]
    if args.peer_router:
        names.append("router")
    known: dict[str, str] = {}
    if args.users_from is not None:
        try:
            lines = args.users_from.read_text().split()
            known = dict(line.split(":", 1) for line in lines)
        except (OSError, ValueError) as e:
            return fail(f"--users-from {str(args.users_from)!r}: not a user:password file ({e})")
    passwords = {name: known.get(name) or secrets.token_urlsafe(18) for name in names}
    written = ["router.json5", "acl.json5"]
    if "usrpwd" in args.auth:
        users = out / "users.txt"
        users.write_text("".join(f"{u}:{pw}\n" for u, pw in passwords.items()))
        users.chmod(0o600)
        written.append("users.txt")
    router = router_config(args, passwords.get("router"))
    ep = f"{_proto(args.auth)}/{args.router}:{args.port}"
    what = f"swarm {args.swarm!r}, robots 0..{args.robots - 1}, clients connect to {ep}, auth {args.auth}"
    run = "Run: deploy/fincoop-router.py -c router.json5"
    (out / "router.json5").write_text(_json5(f"fincoop site router: {what}\n{run}", router))
    acl = {"access_control": router["access_control"]}
    (out / "acl.json5").write_text(_json5(f"ACL of router.json5 ({what})", acl))
    for name in names:
        if name == "router":
            continue
        path = out / f"{name}.json5"
        path.write_text(_json5(f"fincoop {name}: {what}", client_config(args, name, passwords[name])))
        path.chmod(0o600)  # holds a password
    (out / "router.json5").chmod(0o600 if args.peer_router else 0o644)
    clients = len([n for n in names if n != "router"])
    print(f"wrote {', '.join(written)} and {clients} client configs to {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
