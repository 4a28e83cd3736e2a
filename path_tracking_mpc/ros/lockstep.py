"""The lockstep side of a node: pairing the sensor messages by stamp and answering each stamp once.

:class:`MeasurementAssembler` pairs odometry, imu and steering by ``header.stamp``, read
from the raw bytes (frame ids checked);
:func:`subscribe_measurements` subscribes the three topics and calls back with complete
measurements; :class:`LockstepGate` is the gate each answering node (classifier, controller)
owns in front of its state: a new, finite stamp goes through, a repeat is answered from the
cache without touching any state, an older stamp is dropped (the rules are ROS-free, in
:mod:`path_tracking_mpc.lockstep`; protocol in :mod:`path_tracking_mpc.ros.interface`).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

from nav_msgs.msg import Odometry
from sensor_msgs.msg import Imu, JointState

from ..lockstep import LockstepGate as _CoreGate
from ..measurement import Measurement
from .cdr import read_imu, read_joint_state, read_odometry
from .codecs import measurement_from_fields
from .interface import (
    BASE_FRAME,
    MAP_FRAME,
    STEERING_JOINT,
    TOPIC_IMU,
    TOPIC_ODOMETRY,
    TOPIC_STEERING,
    data_qos,
)


class MatchedReaders:
    """Whether each publisher has its number of matched readers (a node does not answer before
    the recorder listens). Once met, the answer is kept for ``recheck_s`` s of wall time: the
    counts change only when a node joins or leaves, and asking rmw for them on every control
    step cost ~1.5 % of the controller's CPU (py-spy)."""

    def __init__(self, requirements: Sequence[tuple[Any, int]], recheck_s: float = 1.0):
        self.requirements = list(requirements)
        self.recheck_s = recheck_s
        self._met_at: float | None = None

    def ready(self) -> bool:
        now = time.monotonic()
        if self._met_at is not None and now - self._met_at < self.recheck_s:
            return True
        met = all(pub.get_subscription_count() >= n for pub, n in self.requirements)
        self._met_at = now if met else None
        return met


class MeasurementAssembler:
    """Pairs odometry, imu and steering by stamp.

    :meth:`add` takes one part (the fields :mod:`~path_tracking_mpc.ros.cdr` read from its bytes)
    and returns the complete :class:`Measurement` when the third part of a stamp arrives (a
    repeated stamp completes again: callers decide what a repeat means). At most ``capacity``
    incomplete stamps are kept (the longest-waiting are dropped)."""

    PARTS = ("odometry", "imu", "steering")

    def __init__(self, capacity: int = 200):
        self.capacity = capacity
        self._parts: dict[int, dict[str, Any]] = {}

    def add(self, part: str, stamp: int, fields) -> Measurement | None:
        entry = self._parts.setdefault(stamp, {})
        entry[part] = fields
        if len(entry) == len(self.PARTS):
            del self._parts[stamp]
            return measurement_from_parts(stamp, entry["odometry"], entry["imu"], entry["steering"])
        while len(self._parts) > self.capacity:
            # the longest-waiting first (insertion order), not the smallest stamp: a flood of
            # far-future junk must not push out the real measurement that is being completed
            del self._parts[next(iter(self._parts))]
        return None

    def __len__(self) -> int:
        return len(self._parts)


class RejectedPart(ValueError):
    """A readable sensor message that must not be used (wrong frame, no steering joint): it
    carries its ``stamp_ns`` so the node can answer that stamp safely."""

    def __init__(self, reason: str, stamp_ns: int):
        super().__init__(reason)
        self.stamp_ns = stamp_ns


def _odometry_part(data: bytes):
    stamp, frame, child, pose, twist = read_odometry(data)
    if frame != MAP_FRAME or child != BASE_FRAME:
        raise RejectedPart(f"frame_id {frame!r} -> child_frame_id {child!r}, expected {MAP_FRAME!r} -> "
                           f"{BASE_FRAME!r}", stamp)
    return stamp, (pose, twist)


def _imu_part(data: bytes):
    stamp, frame, _, linear = read_imu(data)
    if frame != BASE_FRAME:
        raise RejectedPart(f"frame_id {frame!r}, expected {BASE_FRAME!r}", stamp)
    return stamp, linear


def _steering_part(data: bytes):
    stamp, _, names, positions = read_joint_state(data)
    if STEERING_JOINT not in names or len(positions) != len(names):
        raise RejectedPart(f"needs joint {STEERING_JOINT!r} with a position, got names {names} and "
                           f"{len(positions)} positions", stamp)
    return stamp, float(positions[names.index(STEERING_JOINT)])


#: topic -> (part name, reader of its raw bytes): what a node takes from each sensor topic
MEASUREMENT_PARTS = {TOPIC_ODOMETRY: ("odometry", _odometry_part), TOPIC_IMU: ("imu", _imu_part),
                     TOPIC_STEERING: ("steering", _steering_part)}


def read_measurement_part(topic: str, data: bytes):
    """``(part, stamp_ns, fields)`` of one serialized sensor message, read and checked as the
    nodes do (raises ValueError, :class:`RejectedPart` for a wrong frame or joint)."""
    part, read = MEASUREMENT_PARTS[topic]
    stamp, fields = read(data)
    return part, stamp, fields


def measurement_from_parts(stamp: int, odometry, imu, steering: float) -> Measurement:
    """The :class:`Measurement` of the three parts: the same floats as
    :func:`~path_tracking_mpc.ros.codecs.measurement_from_msgs` of the deserialized messages."""
    (pose, twist), linear = odometry, imu
    return measurement_from_fields(stamp, pose, twist, linear, steering)


def subscribe_measurements(node, on_measurement: Callable[[Measurement], None],
                           on_rejected: Callable[[str, str, int | None], None] | None = None
                           ) -> MeasurementAssembler:
    """Subscribe odometry, imu and steering (DATA QoS, raw bytes read by
    :mod:`~path_tracking_mpc.ros.cdr`, ~6 us instead of ~40 us of rclpy's message objects) and
    call ``on_measurement`` with each complete :class:`Measurement` (a repeated stamp is
    delivered again). A malformed message or one in the wrong frame (odometry ``map`` ->
    ``base_link``, imu ``base_link``, a ``front_steering_angle`` joint) is dropped and reported
    as ``on_rejected(topic, reason, stamp_ns)`` (``stamp_ns`` None when the bytes were not
    even readable); the node acts on nothing from it."""
    assembler = MeasurementAssembler()

    def make(part: str, topic: str, read):
        def callback(data: bytes) -> None:
            try:
                stamp, fields = read(data)
            except ValueError as exc:
                if on_rejected is not None:
                    on_rejected(topic, str(exc), getattr(exc, "stamp_ns", None))
                return
            m = assembler.add(part, stamp, fields)
            if m is not None:
                on_measurement(m)
        return callback

    qos = data_qos()
    node.create_subscription(Odometry, TOPIC_ODOMETRY, make("odometry", TOPIC_ODOMETRY, _odometry_part), qos,
                             raw=True)
    node.create_subscription(Imu, TOPIC_IMU, make("imu", TOPIC_IMU, _imu_part), qos, raw=True)
    node.create_subscription(JointState, TOPIC_STEERING, make("steering", TOPIC_STEERING, _steering_part),
                             qos, raw=True)
    return assembler


class LockstepGate(_CoreGate):
    """:class:`path_tracking_mpc.lockstep.LockstepGate` (the rules, ROS-free) with the node's
    report of a dropped far-future measurement."""

    def report_future(self, node, diagnostics, m: Measurement) -> None:
        """Log (throttled) and count a measurement :meth:`admit` called :data:`FUTURE`."""
        node.get_logger().error(f"dropped a measurement stamped t={m.time:.3f} s, more than "
                                f"{self.max_stamp_jump_ns / 1e9:g} s after the newest admitted one",
                                throttle_duration_sec=2.0)
        diagnostics.error("dropped a measurement with a far-future stamp")
