"""What the car can drive: the longitudinal acceleration its powertrain and driven wheels allow.

Not in the paper. The paper's speed profile bounds only a_c of (34); a real car also has a power
limit and, at the driven wheels, a friction ellipse shared between drive force and cornering.
The speed planner (:mod:`~path_tracking_mpc.speed_profile`) bounds its a_x by this model and the
speed loop (:mod:`~path_tracking_mpc.speed_controller`) keeps its command inside the same budget,
so the profile never asks for more than the car can give (the ideas of the Stanford profile
generators: Subosits & Gerdes; Kapania et al.'s three-pass profile).

What the model knows of the car is in ``vehicle.*`` (a data sheet: mass, geometry, CG height,
track widths, roll-stiffness share, drive split, power, drag, rolling resistance); how much of it
the planner may use is ``speed_profile.friction_utilization`` and ``power_utilization``. It never
reads ``plant.*``: the simulator's tire load sensitivity, lags and brake system are unknown to it.

Model, steady state at speed v with lateral acceleration a_y and longitudinal acceleration a_x:

* resistance ``R = 0.5 rho CdA v^2 + Crr m g + D``, with the cornering drag
  ``D = F_yf tan|alpha_f| + F_yr tan|alpha_r|`` (the lateral forces' component against the
  motion; axle forces of the steady state below, slip angles from the inverse Fiala tire (3) of
  Table 2 at the static loads, the controller's own tire). Near the limit D is large: it is
  what makes the car's steady lateral limit lower than mu g for a driven axle. The drive force
  is ``F_d = m a_x + R``;
* wheel loads: static, longitudinal transfer ``-/+ m a_x h / L / 2`` per wheel (front/rear),
  lateral transfer ``zeta m |a_y| h / t`` per wheel (zeta the front roll-stiffness share at the
  front, 1 - zeta at the rear), the inner wheel unloaded;
* lateral force of an axle ``m a_y b / L`` (front) and ``m a_y a / L`` (rear), shared by its two
  wheels in proportion to their loads (the same share of grip on both);
* drive force split ``drive_front_share`` front/rear and equally left/right (open differential),
  so the INNER driven wheel binds: ``(F_d s / 2)^2 + F_y,in^2 <= (u mu F_z,in)^2`` with s the
  axle's drive share and u the friction utilization;
* power: ``F_d v <= u_P P_max``.

``max_drive_force`` is the largest F_d both allow (the fixed point in a_x through the
longitudinal load transfer, which for a front-driven car takes load off the driven axle), and
``max_acceleration = (max_drive_force - R) / m``. A negative value means the car cannot even hold
its speed at that a_y; :meth:`DriveLimits.max_lateral_acceleration_holding_speed` gives the
largest a_y where it still can.

Braking (:meth:`DriveLimits.max_brake_force`): the brake force is split ``brake_front_share``
front/rear and within an axle in proportion to the wheel loads (ABS/EBD), so each AXLE binds:
``(F_b s)^2 + F_y,axle^2 <= (u mu F_z,axle)^2`` with the longitudinal load
transfer of the deceleration onto the front (a fixed point again); the resistance helps.

The BUDGET (:meth:`DriveLimits.drive_force_budget`) is what the planner may ask and the speed loop
may command: the drive force within the utilizations, but never less than what holds the speed
where the car at its full capability can hold it. Near the limit (the aggressive lap's a_y = 8
at 96 % of this car's grip) the profile may then hold speed, not accelerate.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from . import tire
from .config import Params, VehicleParams

_FIXED_POINT_ITERATIONS = 12  # a_x <-> load transfer; a contraction (|slope| ~ 0.2) on any car
_BISECTION_ITERATIONS = 50


@dataclass(frozen=True)
class DriveLimits:
    """The powertrain and driven-wheel friction limits of one car (see the module docstring)."""

    vehicle: VehicleParams
    friction_utilization: float = 1.0
    power_utilization: float = 1.0

    @classmethod
    def from_params(cls, p: Params) -> "DriveLimits":
        return cls(p.vehicle, p.speed_profile.friction_utilization, p.speed_profile.power_utilization)

    def resistance(self, speed, lateral_acceleration=0.0):
        """Drag, rolling resistance and cornering drag (N) at ``speed`` (m/s) and a_y (m/s^2)."""
        v = self.vehicle
        speed = np.asarray(speed, dtype=float)
        ay = np.abs(np.asarray(lateral_acceleration, dtype=float))
        fyf = v.mass * ay * v.cg_to_rear_axle / v.wheelbase
        fyr = v.mass * ay * v.cg_to_front_axle / v.wheelbase
        mu = v.friction_coefficient
        alpha_f = np.abs(tire.slip_angle(0.5 * fyf, v.front_tire_stiffness, mu, v.front_tire_load))
        alpha_r = np.abs(tire.slip_angle(0.5 * fyr, v.rear_tire_stiffness, mu, v.rear_tire_load))
        cornering = fyf * np.tan(alpha_f) + fyr * np.tan(alpha_r)
        return (0.5 * v.air_density * v.drag_area * speed * speed + v.rolling_resistance * v.mass * v.gravity
                + cornering)

    def _friction_drive_force(self, lateral_acceleration, longitudinal_acceleration):
        """Largest F_d (N) the inner driven wheel(s) allow at a_y and a_x (for the loads)."""
        v = self.vehicle
        m, h, L = v.mass, v.cg_height, v.wheelbase
        ay = np.abs(np.asarray(lateral_acceleration, dtype=float))
        ax = np.asarray(longitudinal_acceleration, dtype=float)
        mu = self.friction_utilization * v.friction_coefficient
        long = m * ax * h / L / 2.0
        best = np.full(np.broadcast(ay, ax).shape, np.inf)
        lateral_ok = np.ones(best.shape, dtype=bool)
        axles = ((v.drive_front_share, v.front_tire_load, -1.0, v.roll_stiffness_front_share,
                  v.track_width_front, v.cg_to_rear_axle),
                 (1.0 - v.drive_front_share, v.rear_tire_load, 1.0, 1.0 - v.roll_stiffness_front_share,
                  v.track_width_rear, v.cg_to_front_axle))
        for share, fz0, sign, zeta, width, lever in axles:
            fz_axle = np.maximum(2.0 * (fz0 + sign * long), 0.0)
            # every axle must carry its lateral force, driven or not
            lateral_ok &= m * ay * lever / L <= mu * fz_axle
            if share <= 0.0:
                continue
            fz_in = np.maximum(fz0 + sign * long - zeta * m * ay * h / width, 0.0)
            fy_axle = m * ay * lever / L
            with np.errstate(divide="ignore", invalid="ignore"):
                fy_in = np.where(fz_axle > 0.0, fy_axle * fz_in / fz_axle, 0.0)
            room = (mu * fz_in) ** 2 - fy_in**2
            # no room left: the wheel cannot even carry its lateral force (negative drive budget)
            fx_in = np.where(room >= 0.0, np.sqrt(np.maximum(room, 0.0)), -np.sqrt(np.maximum(-room, 0.0)))
            best = np.minimum(best, 2.0 * fx_in / share)
        return np.where(lateral_ok, best, -np.inf)

    def max_drive_force(self, speed, lateral_acceleration):
        """Largest drive force F_d (N) at ``speed`` and ``lateral_acceleration`` (arrays broadcast)."""
        v = self.vehicle
        speed = np.asarray(speed, dtype=float)
        power = self.power_utilization * v.max_drive_power / np.maximum(speed, 1.0)
        resist = self.resistance(speed, lateral_acceleration)
        ax = np.zeros(np.broadcast(speed, np.asarray(lateral_acceleration)).shape)
        force = power
        for _ in range(_FIXED_POINT_ITERATIONS):
            force = np.minimum(power, self._friction_drive_force(lateral_acceleration, ax))
            ax = np.maximum((force - resist) / v.mass, -2.0 * v.gravity)
        return force

    @property
    def full_capability(self) -> "DriveLimits":
        """The same car at utilizations 1 (its physical limits in this model)."""
        return replace(self, friction_utilization=1.0, power_utilization=1.0)

    def drive_force_budget(self, speed, lateral_acceleration):
        """Drive force (N) the planner may ask and the speed loop may command at (v, a_y):
        ``max(F_d,max within the utilizations, min(R, F_d,max at full capability))``."""
        full = self.full_capability
        hold = np.minimum(self.resistance(speed, lateral_acceleration),
                          full.max_drive_force(speed, lateral_acceleration))
        return np.maximum(self.max_drive_force(speed, lateral_acceleration), hold)

    def acceleration_budget(self, speed, lateral_acceleration):
        """a_x (m/s^2) of :meth:`drive_force_budget`: (budget - R) / m; >= 0 wherever the car
        can hold its speed, -inf where an axle cannot carry the lateral force."""
        return ((self.drive_force_budget(speed, lateral_acceleration)
                 - self.resistance(speed, lateral_acceleration)) / self.vehicle.mass)

    def table(self, max_speed: float, max_lateral_acceleration: float, points: int = 96) -> "BudgetTable":
        """:meth:`drive_force_budget` and :meth:`resistance` tabulated over (v, a_y) for scalar
        lookups in loops (the speed loop's 20 ms step, the planner's forward pass)."""
        v_axis = np.linspace(0.0, max(float(max_speed), 1e-3), points)
        ay_axis = np.linspace(0.0, max(float(max_lateral_acceleration), 1e-3), points)
        vv, aa = v_axis[:, None], ay_axis[None, :]
        m = self.vehicle.mass
        budget = self.drive_force_budget(vv, aa) / m
        resist = np.broadcast_to(self.resistance(vv, aa) / m, budget.shape)
        # where an axle cannot carry a_y: a large negative budget (brake), finite for interpolation
        budget = np.where(np.isfinite(budget), budget, resist - 10.0 * self.vehicle.gravity)
        brake = np.broadcast_to(self.max_brake_force(vv, aa) / m, budget.shape)
        return BudgetTable(v_axis, ay_axis, budget, np.array(resist), np.array(brake))

    def max_brake_force(self, speed, lateral_acceleration):
        """Largest brake force F_b >= 0 (N) the axles allow at (v, a_y) within the friction
        utilization: each axle's share of F_b and its lateral force inside u mu Fz of the axle,
        with the load transfer of the resulting deceleration. The rear's room shrinks as the
        deceleration grows, so the largest feasible deceleration is found by bisection (the
        capacity falls and the need rises with it: one crossing)."""
        v = self.vehicle
        m, h, L = v.mass, v.cg_height, v.wheelbase
        ay = np.abs(np.asarray(lateral_acceleration, dtype=float))
        mu = self.friction_utilization * v.friction_coefficient
        resist = self.resistance(speed, lateral_acceleration)
        shape = np.broadcast(np.asarray(speed, dtype=float), ay).shape
        axles = [(share, fz0, sign, lever) for share, fz0, sign, lever in (
            (v.brake_front_share, v.front_tire_load, 1.0, v.cg_to_rear_axle),
            (1.0 - v.brake_front_share, v.rear_tire_load, -1.0, v.cg_to_front_axle)) if share > 0.0]

        def capacity(decel):
            best = np.full(shape, np.inf)
            for share, fz0, sign, lever in axles:
                fz_axle = np.maximum(2.0 * fz0 + sign * m * decel * h / L, 0.0)
                room = np.sqrt(np.maximum((mu * fz_axle) ** 2 - (m * ay * lever / L) ** 2, 0.0))
                best = np.minimum(best, room / share)
            return best

        lo = np.zeros(shape)
        hi = np.full(shape, 3.0 * v.friction_coefficient * v.gravity)
        for _ in range(_BISECTION_ITERATIONS):
            mid = 0.5 * (lo + hi)
            ok = capacity(mid) >= np.maximum(m * mid - resist, 0.0)
            lo = np.where(ok, mid, lo)
            hi = np.where(ok, hi, mid)
        return np.maximum(m * lo - resist, 0.0)

    def braking_budget(self, speed, lateral_acceleration):
        """Largest deceleration (m/s^2, >= 0) the planner may ask and the speed loop command at
        (v, a_y): (max brake force + resistance) / m."""
        force = self.max_brake_force(speed, lateral_acceleration)
        return (force + self.resistance(speed, lateral_acceleration)) / self.vehicle.mass

    def max_acceleration(self, speed, lateral_acceleration):
        """Largest a_x (m/s^2) the car can drive: (max drive force - resistance) / m; -inf where an
        axle cannot carry its share of ``lateral_acceleration``."""
        force = self.max_drive_force(speed, lateral_acceleration)
        return (force - self.resistance(speed, lateral_acceleration)) / self.vehicle.mass

    def max_lateral_acceleration_holding_speed(self, speed):
        """Largest a_y (m/s^2) at which the car still holds ``speed`` (max_acceleration >= 0)."""
        speed = np.asarray(speed, dtype=float)
        lo = np.zeros(speed.shape)
        hi = np.full(speed.shape, 2.0 * self.vehicle.friction_coefficient * self.vehicle.gravity)
        for _ in range(_BISECTION_ITERATIONS):
            mid = 0.5 * (lo + hi)
            ok = self.max_acceleration(speed, mid) >= 0.0
            lo = np.where(ok, mid, lo)
            hi = np.where(ok, hi, mid)
        return lo

    def top_speed(self, upper: float = 150.0) -> float:
        """Highest speed (m/s) the car holds on a straight (max_acceleration = 0), <= ``upper``."""
        lo, hi = 0.0, float(upper)
        if self.max_acceleration(hi, 0.0) >= 0.0:
            return hi
        for _ in range(_BISECTION_ITERATIONS):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if self.max_acceleration(mid, 0.0) >= 0.0 else (lo, mid)
        return lo


class BudgetTable:
    """Bilinear lookup of :meth:`DriveLimits.drive_force_budget` / m and resistance / m over a
    (v, a_y) grid; arguments beyond the grid are clipped to its edge."""

    def __init__(self, v_axis, ay_axis, drive_per_mass, resistance_per_mass, brake_per_mass):
        self.v_axis, self.ay_axis = v_axis, ay_axis
        self._drive = drive_per_mass.tolist()
        self._resist = resistance_per_mass.tolist()
        self._brake = brake_per_mass.tolist()
        self._dv = float(v_axis[1] - v_axis[0])
        self._da = float(ay_axis[1] - ay_axis[0])
        self._nv, self._na = len(v_axis) - 1, len(ay_axis) - 1

    def _lookup(self, rows, speed: float, lateral_acceleration: float) -> float:
        fv = min(max(speed, 0.0) / self._dv, float(self._nv))
        fa = min(abs(lateral_acceleration) / self._da, float(self._na))
        iv, ia = min(int(fv), self._nv - 1), min(int(fa), self._na - 1)
        tv, ta = fv - iv, fa - ia
        r0, r1 = rows[iv], rows[iv + 1]
        return ((1.0 - tv) * ((1.0 - ta) * r0[ia] + ta * r0[ia + 1])
                + tv * ((1.0 - ta) * r1[ia] + ta * r1[ia + 1]))

    def drive_acceleration(self, speed: float, lateral_acceleration: float) -> float:
        """Drive force budget / m (m/s^2): the largest command of a force-request powertrain."""
        return self._lookup(self._drive, speed, lateral_acceleration)

    def resistance_acceleration(self, speed: float, lateral_acceleration: float) -> float:
        """Resistance / m (m/s^2): drag, rolling and cornering drag."""
        return self._lookup(self._resist, speed, lateral_acceleration)

    def brake_deceleration(self, speed: float, lateral_acceleration: float) -> float:
        """Brake force budget / m (m/s^2, >= 0): the largest braking command."""
        return self._lookup(self._brake, speed, lateral_acceleration)

    def deceleration(self, speed: float, lateral_acceleration: float) -> float:
        """Braking budget (m/s^2, >= 0): brake budget plus resistance, over m."""
        return (self.brake_deceleration(speed, lateral_acceleration)
                + self.resistance_acceleration(speed, lateral_acceleration))

    def acceleration(self, speed: float, lateral_acceleration: float) -> float:
        """Acceleration budget (m/s^2): drive budget minus resistance, over m."""
        return (self.drive_acceleration(speed, lateral_acceleration)
                - self.resistance_acceleration(speed, lateral_acceleration))
