"""Fault injection on the real links and processes of a run (docs/faults.md), one module each:

- ``shaper``: ``Shape`` and ``LinkShaper``, the user-space TCP proxy that delays, jitters,
  caps, cuts and resets a link;
- ``plan``: the ``--fault SPEC`` grammar (``parse_fault``) and the pure schedule of a run's
  faults (``FaultPlan``, its ``Action``s);
- ``inject``: the shaped topology of a local run (``shaped_network``) and the executor the
  launcher polls (``FaultInjector``);
- ``events``: the fault records on the wire (``fault_key``, ``encode_fault_event``,
  ``decode_fault_event``) and in ``faults.jsonl`` (``read_fault_file``);
- ``recovery``: ``recovery_report``, detection, rejoin and re-convergence times measured from
  a run log.
"""

# The package's public names, as docs/faults.md uses them; code in this repository imports
# each from the module that defines it.
from fincoop_net.net.faults.events import (
    FAULTS_FILE,
    decode_fault_event,
    encode_fault_event,
    fault_key,
    read_fault_file,
)
from fincoop_net.net.faults.inject import FaultInjector, ShapedNetwork, shaped_endpoints, shaped_network
from fincoop_net.net.faults.plan import (
    Action,
    Fault,
    FaultError,
    FaultPlan,
    LinkFault,
    ProcessFault,
    ShapeFault,
    access_link,
    edge_link,
    parse_fault,
    parse_rate,
    parse_time,
)
from fincoop_net.net.faults.recovery import recovery_report
from fincoop_net.net.faults.shaper import CLEAR, DOWN, UP, LinkShaper, Shape

__all__ = [
    "Action",
    "CLEAR",
    "DOWN",
    "FAULTS_FILE",
    "Fault",
    "FaultError",
    "FaultInjector",
    "FaultPlan",
    "LinkFault",
    "LinkShaper",
    "ProcessFault",
    "Shape",
    "ShapeFault",
    "ShapedNetwork",
    "UP",
    "access_link",
    "decode_fault_event",
    "edge_link",
    "encode_fault_event",
    "fault_key",
    "parse_fault",
    "parse_rate",
    "parse_time",
    "read_fault_file",
    "recovery_report",
    "shaped_endpoints",
    "shaped_network",
]
