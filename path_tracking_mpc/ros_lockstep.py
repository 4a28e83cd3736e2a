"""The lockstep side of a node: pairing the sensor messages by stamp and answering each stamp once.

:class:`MeasurementAssembler` pairs odometry, imu and steering by ``header.stamp``;
:func:`subscribe_measurements` subscribes the three topics and calls back with complete
measurements; :class:`LockstepGate` is the gate each answering node (classifier, controller)
owns in front of its state: a new, finite stamp goes through, a repeat is answered from the
cache without touching any state, an older stamp is dropped (protocol in
:mod:`path_tracking_mpc.ros_interface`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from nav_msgs.msg import Odometry
from sensor_msgs.msg import Imu, JointState

from .measurement import Measurement
from .ros_codecs import header_stamp_ns, measurement_from_msgs
from .ros_interface import TOPIC_IMU, TOPIC_ODOMETRY, TOPIC_STEERING, data_qos


class MeasurementAssembler:
    """Pairs odometry, imu and steering messages by ``header.stamp``.

    :meth:`add` returns the complete :class:`Measurement` when the third part of a stamp arrives
    (a repeated stamp completes again: callers decide what a repeat means). At most ``capacity``
    incomplete stamps are kept (the oldest are dropped)."""

    PARTS = ("odometry", "imu", "steering")

    def __init__(self, capacity: int = 200):
        self.capacity = capacity
        self._parts: dict[int, dict[str, Any]] = {}

    def add(self, part: str, msg) -> Measurement | None:
        stamp = header_stamp_ns(msg)
        entry = self._parts.setdefault(stamp, {})
        entry[part] = msg
        if len(entry) == len(self.PARTS):
            del self._parts[stamp]
            return measurement_from_msgs(entry["odometry"], entry["imu"], entry["steering"])
        while len(self._parts) > self.capacity:
            del self._parts[min(self._parts)]
        return None

    def __len__(self) -> int:
        return len(self._parts)


def subscribe_measurements(node, on_measurement: Callable[[Measurement], None]) -> MeasurementAssembler:
    """Subscribe odometry, imu and steering (DATA QoS) and call ``on_measurement`` with each
    complete :class:`Measurement` (a repeated stamp is delivered again)."""
    assembler = MeasurementAssembler()

    def make(part: str):
        def callback(msg) -> None:
            m = assembler.add(part, msg)
            if m is not None:
                on_measurement(m)
        return callback

    qos = data_qos()
    node.create_subscription(Odometry, TOPIC_ODOMETRY, make("odometry"), qos)
    node.create_subscription(Imu, TOPIC_IMU, make("imu"), qos)
    node.create_subscription(JointState, TOPIC_STEERING, make("steering"), qos)
    return assembler


class LockstepGate:
    """Answers every measurement stamp exactly once, in stamp order.

    :meth:`admit` says what to do with a measurement: :data:`NEW` (a new, finite stamp: compute
    the answer, then :meth:`answered`), :data:`REPEAT` (the last answered stamp again, a plant
    resend: the cached answer has been republished through ``publish``), :data:`STALE` (older
    than the last answer: dropped) or :data:`NON_FINITE` (rejected). The counters feed the
    node's /diagnostics.
    """

    NEW, REPEAT, STALE, NON_FINITE = "new", "repeat", "stale", "non-finite"

    def __init__(self, publish: Callable[[Any], None]):
        self.publish = publish
        self.last_stamp: int | None = None
        self.cached: Any = None
        self.answers = 0
        self.repeats = 0
        self.stale = 0
        self.rejected = 0

    def is_answered(self, stamp_ns: int) -> bool:
        """True for a stamp at or before the last answered one."""
        return self.last_stamp is not None and stamp_ns <= self.last_stamp

    def admit(self, m: Measurement) -> str:
        if m.implausible_field() is not None:  # non-finite or absurd: never acted upon
            self.rejected += 1
            return self.NON_FINITE
        if not self.is_answered(m.stamp_ns):
            return self.NEW
        if m.stamp_ns == self.last_stamp:
            self.repeats += 1
            if self.cached is not None:
                self.publish(self.cached)
            return self.REPEAT
        self.stale += 1
        return self.STALE

    def answered(self, stamp_ns: int, msg: Any) -> None:
        """Record (and publish) the answer to ``stamp_ns``."""
        self.last_stamp = stamp_ns
        self.cached = msg
        self.answers += 1
        self.publish(msg)
