"""Hosts on one machine for multi-host tests and measurements: network namespaces on a bridge.

Each host is a namespace with one veth link to a bridge namespace; both veth ends are made
inside namespaces and every address is configured inside them only, so the root namespace is
never changed (docs/deploy.md "Testing a LAN on one machine"). Needs root and iproute2.
"""

from __future__ import annotations

import contextlib
import subprocess
from collections.abc import Iterator


class NetnsUnavailable(RuntimeError):
    """The first namespace could not be made: this machine refuses network namespaces."""


def ip(*args: str) -> None:
    """``ip ARGS``; RuntimeError with its stderr if it fails."""
    r = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=20)
    if r.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {r.stderr.strip()}")


@contextlib.contextmanager
def bridged_hosts(tag: str, octets: dict[str, int], net: str) -> Iterator[dict[str, tuple[str, str]]]:
    """Namespaces ``<tag>-<name>`` at ``net.<octet>``/24, linked through ``<tag>-br``'s bridge;
    yields {name: (namespace, address)}; deletes every namespace it made on the way out."""
    br = f"{tag}-br"
    made: list[str] = []
    try:
        try:
            ip("netns", "add", br)
        except RuntimeError as e:
            raise NetnsUnavailable(str(e)) from None
        made.append(br)
        ip("-n", br, "link", "add", "br0", "type", "bridge")
        ip("-n", br, "link", "set", "br0", "up")
        hosts = {}
        for name, octet in octets.items():
            ns = f"{tag}-{name}"
            ip("netns", "add", ns)
            made.append(ns)
            ip("-n", ns, "link", "add", "eth0", "type", "veth", "peer", "name", f"v{octet}", "netns", br)
            ip("-n", br, "link", "set", f"v{octet}", "master", "br0")
            ip("-n", br, "link", "set", f"v{octet}", "up")
            ip("-n", ns, "addr", "add", f"{net}.{octet}/24", "dev", "eth0")
            ip("-n", ns, "link", "set", "eth0", "up")
            ip("-n", ns, "link", "set", "lo", "up")
            hosts[name] = (ns, f"{net}.{octet}")
        yield hosts
    finally:
        for ns in reversed(made):
            with contextlib.suppress(Exception):
                subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=20)
