"""The excitation manoeuvre of ``ptmpc excite`` (``mpc.mode: excitation``): a bag for ``ptmpc identify``.

Not a path tracker. It drives a script, at each speed of ``mpc.excitation_speeds`` in turn:

1. ``excitation_settle_time`` seconds with no scripted steering, ramping to the segment's speed at
   ``excitation_speed_change_acceleration`` first (the ramp must fit in the settle time);
2. one "1-2-1" event per value of ``excitation_lateral_accelerations``: a scripted road-wheel
   angle of +A for T, -A for 2T, +A for T (T = ``excitation_hold_time``), then
   ``excitation_rest_time`` of zero, the sign alternating from event to event. The 1-2-1 shape
   returns the heading and the lateral offset to about zero by itself (the yaw rate integrates to
   zero over it, and so does the heading), so a straight road of a few metres' width is enough.

The amplitude is the steady-state steer of a single-track car for the event's lateral acceleration
at the segment's speed U: ``A = a_y (L + K U^2) / U^2`` with the understeer gradient
``K = m / L (b / C_f - a / C_r)`` (axle stiffness of ``vehicle.*``), at most
``excitation_max_steering``. Why this shape: the tire fit needs slip angles of both axles that are
not in a fixed ratio (transients, not only steady cornering) and the yaw equation needs dr/dt (the
steps give it), while the actuator fit needs steps large enough to run into the rate limit (the
jumps of 2A at the low speed) and small ones that do not (the high speed), to tell the rate from
the lag. The lateral accelerations stay below half of mu g: friction is not what this manoeuvre
identifies (a bag that drove the tires to their limit does that).

A gentle path-keeping feedback is added throughout, ``delta_fb = atan(L kappa) - k_psi dpsi -
atan(k e / (v + 1 m/s))`` (``excitation_heading_gain``, ``excitation_lateral_gain``), so drift
never builds up; gentle so that the script dominates the command. The speed reference is the
script's, tracked by the ordinary PID speed loop (with the ramp's acceleration as feedforward).

The script's clock starts at the first measurement the controller answers, so the same node runs
the manoeuvre on a real car (``mpc_controller`` with ``mpc.mode:=excitation``) as on the plant.
After the script it keeps the last speed and only path keeping.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .config import ConfigError, MpcParams, VehicleParams


def understeer_gradient(v: VehicleParams) -> float:
    """K of the single-track car (rad s^2/m): delta_ss = (L + K U^2) kappa, with axle stiffness
    2 C per tire."""
    cf, cr = 2.0 * v.front_tire_stiffness, 2.0 * v.rear_tire_stiffness
    return v.mass / v.wheelbase * (v.cg_to_rear_axle / cf - v.cg_to_front_axle / cr)


@dataclass(frozen=True)
class Event:
    """One 1-2-1 steering event: starts at ``start`` (s into the script), amplitude ``amplitude``
    (rad, signed)."""

    start: float
    amplitude: float


@dataclass(frozen=True)
class Segment:
    """One speed of the script: from ``start`` to ``start + duration`` (s), ramping from
    ``from_speed`` to ``speed`` (m/s) first."""

    start: float
    duration: float
    from_speed: float
    speed: float
    events: tuple[Event, ...]


class ExcitationScript:
    """The scripted steering and speed of the manoeuvre as functions of the script's time."""

    def __init__(self, vehicle: VehicleParams, p: MpcParams):
        if not p.excitation_speeds:
            raise ConfigError("parameter 'mpc.excitation_speeds' needs at least one speed")
        self.p = p
        self.hold = p.excitation_hold_time
        self.accel = p.excitation_speed_change_acceleration
        k_us = understeer_gradient(vehicle)
        wb = vehicle.wheelbase
        segments = []
        t = 0.0
        prev = p.excitation_speeds[0]
        event_len = 4.0 * self.hold + p.excitation_rest_time
        sign = 1.0
        for speed in p.excitation_speeds:
            ramp = abs(speed - prev) / self.accel
            if ramp > p.excitation_settle_time + 1e-9:
                raise ConfigError(
                    f"parameter 'mpc.excitation_settle_time' ({p.excitation_settle_time} s) is shorter than "
                    f"the ramp from {prev} to {speed} m/s at mpc.excitation_speed_change_acceleration "
                    f"{self.accel} m/s^2 ({ramp:.2f} s)")
            events = []
            te = t + p.excitation_settle_time
            for ay in p.excitation_lateral_accelerations:
                amp = min(ay * (wb + k_us * speed * speed) / (speed * speed), p.excitation_max_steering)
                events.append(Event(te, sign * amp))
                sign = -sign
                te += event_len
            segments.append(Segment(t, te - t, prev, speed, tuple(events)))
            t = te
            prev = speed
        self.segments = tuple(segments)
        self.duration = t

    @property
    def initial_speed(self) -> float:
        return float(self.p.excitation_speeds[0])

    def _segment(self, t: float) -> Segment:
        for seg in self.segments:
            if t < seg.start + seg.duration:
                return seg
        return self.segments[-1]

    def steering(self, t: float) -> float:
        """The scripted road-wheel angle (rad) at ``t`` s into the script (0 outside events)."""
        if t < 0.0 or t >= self.duration:
            return 0.0
        for ev in self._segment(t).events:
            x = (t - ev.start) / self.hold
            if 0.0 <= x < 1.0 or 3.0 <= x < 4.0:
                return ev.amplitude
            if 1.0 <= x < 3.0:
                return -ev.amplitude
        return 0.0

    def speed(self, t: float) -> tuple[float, float]:
        """(speed reference, its acceleration) at ``t`` s into the script; after it, the last speed."""
        seg = self._segment(max(t, 0.0))
        dv = seg.speed - seg.from_speed
        ramp = abs(dv) / self.accel
        tau = max(t, 0.0) - seg.start
        if tau < ramp:
            a = math.copysign(self.accel, dv)
            return seg.from_speed + a * tau, a
        return seg.speed, 0.0


def path_keeping_steering(v: VehicleParams, p: MpcParams, speed: float, curvature: float,
                          lateral_error: float, heading_error: float) -> float:
    """atan(L kappa) - k_psi dpsi - atan(k e / (v + 1 m/s)): the gentle feedback under the script."""
    return (math.atan(v.wheelbase * curvature) - p.excitation_heading_gain * heading_error
            - math.atan(p.excitation_lateral_gain * lateral_error / (max(speed, 0.0) + 1.0)))


# --- ptmpc excite --------------------------------------------------------------------------------


