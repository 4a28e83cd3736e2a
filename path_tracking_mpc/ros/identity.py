"""``run/identity``: which scenario, track and shared parameters each node of one graph runs.

Every node publishes one latched (transient-local) diagnostic_msgs/DiagnosticArray on the one
shared topic ``run/identity`` (relative: one per car namespace): a single ``DiagnosticStatus``
named after the node's fully qualified name whose ``values`` are ``node`` (the node's role, e.g.
``path_publisher``) and :func:`~path_tracking_mpc.config.run_identity` of its parameters (the
shared values, the track file's content digest and the ``digest`` over them). A late joiner
gets the last message of every node (each publisher keeps its own).

With ``ptmpc launch``, every node also carries the launch's run id (the node parameter
``run_id``, :data:`~path_tracking_mpc.config.RUN_ID_KEY`; not part of the digest), compared first:
the nodes of another run in the same domain (a second stack, a ``ptmpc replay`` of another run's
bag, which republishes its recorded identities) differ there, so this run's nodes reject that
graph's messages: they refuse as below, and the launcher ends the run naming both ids.

The path publisher's identity is the reference: a node that holds a shared key with a value
other than the path publisher's (:func:`~path_tracking_mpc.config.identity_difference`) is
*refused*: it logs the key once as ERROR, reports ``refused: parameter ... differs: ...`` as
ERROR on /diagnostics every second, and its owner stops the lap (the plant does not step, the
controller and the classifier do not answer) until the path publisher agrees again.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

from ..config import RUN_ID_KEY, identity_difference, run_identity
from . import interface as iface
from .diagnostics import HARDWARE_ID, PERIOD
from .node import steady_clock
from .params import declare_local

#: the node every other one compares itself with
REFERENCE_NODE = "path_publisher"
ROLE_KEY = "node"


def reader_qos():
    """LATCHED with a deeper reader history: one topic, several writers, and a keyless reader's
    KEEP_LAST(1) kept only the newest sample of any of them (the path publisher's was lost)."""
    qos = iface.latched_qos()
    qos.depth = READER_DEPTH
    return qos


RUN_ID_DESCRIPTION = ("The launch this node belongs to (ptmpc launch sets a fresh one; empty: none, by "
                      "hand): a graph whose path publisher holds another is refused (another run here)")

#: identities a reader keeps at once (the nodes of one car, with room for restarts)
READER_DEPTH = 50


def identity_msg(node, role: str, identity: Mapping[str, str]) -> DiagnosticArray:
    scenario = identity.get("scenario.name", "")
    status = DiagnosticStatus(level=bytes([0]), name=node.get_fully_qualified_name(),
                              message=f"scenario '{scenario}'" if scenario else role,
                              hardware_id=HARDWARE_ID,
                              values=[KeyValue(key=ROLE_KEY, value=role)]
                              + [KeyValue(key=k, value=v) for k, v in identity.items()])
    # header stamp 0: a configuration, not a sample of the run; the loop's nodes keep their own
    # (wall) clocks, whose stamp would put this message decades off the bag's sim-time base (the
    # recorder logs a zero stamp at its receive time)
    return DiagnosticArray(status=[status])


def identities_from_msg(msg) -> dict[str, dict[str, str]]:
    """``{role: identity}`` of one run/identity message (statuses without a role are skipped)."""
    out = {}
    for st in msg.status:
        values = {kv.key: kv.value for kv in st.values}
        role = values.pop(ROLE_KEY, "")
        if role:
            out[role] = values
    return out


class RunIdentity:
    """Publish this node's identity and (unless it is the reference) compare it with the path
    publisher's; :attr:`refused` is the difference (None: agreed or not heard yet). ``on_change``
    is called with the new :attr:`refused` whenever it changes."""

    def __init__(self, node, role: str, params, diagnostics, reference: bool = False,
                 on_change: Callable[[str | None], None] | None = None):
        self.node, self.role, self.diagnostics, self.on_change = node, role, diagnostics, on_change
        self.identity = run_identity(params)
        self.run_id = str(declare_local(node, RUN_ID_KEY, "", RUN_ID_DESCRIPTION))
        if self.run_id:
            self.identity[RUN_ID_KEY] = self.run_id
        self.refused: str | None = None
        latched = iface.latched_qos()
        self.pub = node.create_publisher(DiagnosticArray, iface.TOPIC_RUN_IDENTITY, latched)
        self.pub.publish(identity_msg(node, role, self.identity))
        if not reference:
            node.create_subscription(DiagnosticArray, iface.TOPIC_RUN_IDENTITY, self._on_identity,
                                     reader_qos())
            node.create_timer(PERIOD, self._report, clock=steady_clock())

    def _on_identity(self, msg) -> None:
        ref = identities_from_msg(msg).get(REFERENCE_NODE)
        if ref is None:
            return
        diff = identity_difference(self.role, self.identity, REFERENCE_NODE, ref)
        if diff == self.refused:
            return
        self.refused = diff
        if diff is not None:
            self.node.get_logger().error(f"refusing to run the lap: {diff}")
        else:
            self.node.get_logger().info(f"{REFERENCE_NODE} agrees now: running")
        if self.on_change is not None:
            self.on_change(diff)

    def _report(self) -> None:
        if self.refused is not None:
            self.diagnostics.error(f"refused: {self.refused}")
