"""What a plant's sensors report each control period, and how it travels in messages.

The same :class:`Measurement` is produced by the simulator, carried by ``nav_msgs/Odometry``
plus ``sensor_msgs/Imu`` over DDS, and consumed by the classifier and the controller. Yaw
travels as a quaternion; :func:`as_transmitted` applies that round trip in-process too, so the
in-process runner and the DDS stack feed the core bit-identical numbers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

NS_PER_S = 1_000_000_000


@dataclass(frozen=True)
class Measurement:
    """Sensor outputs at one instant. Body frame: x forward, y left, z up (REP 103)."""

    stamp_ns: int          # sim time (ns)
    x: float               # m, CG position in map
    y: float               # m
    yaw: float             # rad, heading in map, wrapped to [-pi, pi]
    vx: float              # m/s, body longitudinal velocity at the CG
    vy: float              # m/s, body lateral velocity at the CG
    yaw_rate: float        # rad/s
    ax: float              # m/s^2, body longitudinal acceleration (IMU, gravity removed)
    ay: float              # m/s^2, body lateral acceleration (IMU)
    steering_angle: float  # rad, road-wheel angle actually at the wheels

    @property
    def time(self) -> float:
        return self.stamp_ns / NS_PER_S

    @property
    def sideslip(self) -> float:
        """beta = atan(vy / vx), the state beta of (1)."""
        return math.atan2(self.vy, self.vx)

    @property
    def speed(self) -> float:
        return math.hypot(self.vx, self.vy)

    def is_finite(self) -> bool:
        return all(math.isfinite(v) for v in (self.x, self.y, self.yaw, self.vx, self.vy,
                                               self.yaw_rate, self.ax, self.ay, self.steering_angle))

    def implausible_field(self) -> str | None:
        """The first field that is non-finite or beyond what any car measures
        (:data:`PLAUSIBLE_LIMITS`), or None when the measurement can be used."""
        values = (self.x, self.y, self.yaw, self.vx, self.vy, self.yaw_rate, self.ax, self.ay,
                  self.steering_angle)
        for name, v, limit in zip(_PLAUSIBLE_NAMES, values, _PLAUSIBLE_BOUNDS):
            if not abs(v) <= limit:  # False for nan too; inf is beyond every limit
                return name
        return None


#: |field| bounds of a usable measurement (SI units): a 1e300 speed is finite but no car's
PLAUSIBLE_LIMITS = {"x": 1e7, "y": 1e7, "yaw": 1e3, "vx": 150.0, "vy": 50.0, "yaw_rate": 10.0,
                    "ax": 100.0, "ay": 100.0, "steering_angle": 1.6}


_PLAUSIBLE_NAMES = ("x", "y", "yaw", "vx", "vy", "yaw_rate", "ax", "ay", "steering_angle")
_PLAUSIBLE_BOUNDS = tuple(PLAUSIBLE_LIMITS[k] for k in _PLAUSIBLE_NAMES)
assert tuple(PLAUSIBLE_LIMITS) == _PLAUSIBLE_NAMES  # implausible_field reports the first, in this order

#: |field| bounds of a usable command (rad road-wheel angle, m/s^2): what the plant accepts
PLAUSIBLE_COMMAND_LIMITS = {"steering_angle": 1.6, "acceleration": 100.0}


def implausible_command_field(steering_angle: float, acceleration: float) -> str | None:
    """The first command field that is non-finite or beyond :data:`PLAUSIBLE_COMMAND_LIMITS`."""
    for name, v in (("steering_angle", steering_angle), ("acceleration", acceleration)):
        if not (math.isfinite(v) and abs(v) <= PLAUSIBLE_COMMAND_LIMITS[name]):
            return name
    return None


def wrap_angle(a: float) -> float:
    """Wrap to [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def quaternion_from_yaw(yaw: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation about z."""
    return 0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw)


def yaw_from_quaternion(qx: float, qy: float, qz: float, qw: float) -> float:
    """Yaw of a quaternion (z-y-x convention), as tf2 computes it."""
    return math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


def as_transmitted(m: Measurement) -> Measurement:
    """The measurement as a subscriber reconstructs it from Odometry + Imu."""
    # the constructor, not dataclasses.replace (a third of the time, once per control step)
    return Measurement(m.stamp_ns, m.x, m.y, yaw_from_quaternion(*quaternion_from_yaw(m.yaw)), m.vx, m.vy,
                       m.yaw_rate, m.ax, m.ay, m.steering_angle)


def stamp_to_ns(sec: int, nanosec: int) -> int:
    return int(sec) * NS_PER_S + int(nanosec)


def ns_to_stamp(ns: int) -> tuple[int, int]:
    return int(ns // NS_PER_S), int(ns % NS_PER_S)
