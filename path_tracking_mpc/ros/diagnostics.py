"""``/diagnostics`` of every node: one standard diagnostic_msgs/DiagnosticArray per second.

Like ``diagnostic_updater``: each node owns a :class:`NodeDiagnostics`, reports events as they
happen (:meth:`~NodeDiagnostics.ok`, :meth:`~NodeDiagnostics.warn`, :meth:`~NodeDiagnostics.error`
with a reason) and gives a ``summary`` callback for the values of its status. Once a second (a
steady-clock timer, so it runs before /clock starts and in lockstep) it publishes one
``DiagnosticStatus`` named after the node's fully qualified name (``/car1/mpc_controller``: one
``/diagnostics`` serves every namespace; ``hardware_id`` ``path_tracking_mpc``): the level is
the worst event of that second (OK when none), the message lists the reasons with their counts
in that second (or the summary's message when all is well), ``values`` holds the summary values
and the total count of every reason since the start. The per-step numbers are not here: they
are on typed topics (/control/mpc_step, ...).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.qos import QoSProfile

from ..measurement import ns_to_stamp
from .interface import DIAGNOSTICS_QOS, TOPIC_DIAGNOSTICS
from .node import steady_clock

OK, WARN, ERROR = 0, 1, 2
LEVEL_NAMES = {OK: "OK", WARN: "WARN", ERROR: "ERROR"}
HARDWARE_ID = "path_tracking_mpc"
PERIOD = 1.0


def diagnostics_qos() -> QoSProfile:
    """What diagnostic_updater publishes with (:data:`~.interface.DIAGNOSTICS_QOS`)."""
    return DIAGNOSTICS_QOS.profile()


Summary = Callable[[], tuple[str, Mapping[str, Any]]]


class NodeDiagnostics:
    """The 1 Hz health of one node (see the module docstring)."""

    def __init__(self, node, summary: Summary, period: float = PERIOD,
                 stamp_ns: Callable[[], int] | None = None):
        self.node = node
        self.summary = summary
        self.stamp_ns = stamp_ns  # the header stamp (default: the node's ROS clock)
        self.name = node.get_fully_qualified_name()  # /diagnostics is global: the namespace tells cars apart
        self._window: dict[str, list[int]] = {}   # reason -> [level, count] since the last report
        self.totals: dict[str, int] = {}
        self.pub = node.create_publisher(DiagnosticArray, TOPIC_DIAGNOSTICS, diagnostics_qos())
        self.timer = node.create_timer(period, self.publish, clock=steady_clock())

    def event(self, level: int, reason: str) -> None:
        entry = self._window.setdefault(reason, [level, 0])
        entry[0] = max(entry[0], level)
        entry[1] += 1
        self.totals[reason] = self.totals.get(reason, 0) + 1

    def warn(self, reason: str) -> None:
        self.event(WARN, reason)

    def error(self, reason: str) -> None:
        self.event(ERROR, reason)

    def status(self) -> DiagnosticStatus:
        """The status of the last second (and clears it)."""
        message, values = self.summary()
        window, self._window = self._window, {}
        level = max((lv for lv, _ in window.values()), default=OK)
        if window:
            message = "; ".join(f"{reason} (x{n})" if n > 1 else reason
                                for reason, (_, n) in sorted(window.items(), key=lambda kv: -kv[1][0]))
        kv = [KeyValue(key=str(k), value=str(v)) for k, v in values.items()]
        kv += [KeyValue(key=f"total: {reason}", value=str(n)) for reason, n in sorted(self.totals.items())]
        return DiagnosticStatus(level=bytes([level]), name=self.name, message=message,
                                hardware_id=HARDWARE_ID, values=kv)

    def publish(self) -> None:
        arr = DiagnosticArray()
        if self.stamp_ns is None:
            arr.header.stamp = self.node.get_clock().now().to_msg()
        else:
            arr.header.stamp.sec, arr.header.stamp.nanosec = ns_to_stamp(int(self.stamp_ns()))
        arr.status = [self.status()]
        self.pub.publish(arr)
