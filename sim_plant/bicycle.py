"""Nonlinear single-track plant: the controller's own model, a sanity plant (``plant.model: bicycle``).

Equations of the paper used, without their small-angle and constant-speed assumptions:

* Lateral/yaw balance (1)-(2), written in body velocities: ``m (dvy/dt + r vx) = Fyf cos(delta)
  + Fyr`` and ``Izz dr/dt = a Fyf cos(delta) - b Fyr``. The ``cos(delta)`` projects the front
  tire force, which acts normal to the steered wheel, onto the body y axis (it is ~1 in (1)-(2)).
* Fiala brush tire (3) per axle: two tires, each with the PER-TIRE cornering stiffness of
  Table 2 (``VehicleParams.front_tire_stiffness``) and half the static axle load
  (``front_tire_load`` = m g b / L / 2), so ``Fyf = 2 f_tire(alpha_f)``, as the ``2 F_yf`` and
  ``2 C_r`` of (16) count them. No load transfer, no combined slip: the Fiala model of Section II.
* Slip angles (4)-(5) in their exact kinematic form ``alpha_f = atan((vy + a r) / vx) - delta``,
  ``alpha_r = atan((vy - b r) / vx)``; (4)-(5) are their small-angle approximations. The
  denominator is ``max(vx, 1 m/s)`` so a car at rest does not divide by zero.
* Longitudinal: ``dvx/dt = a_cmd + r vy``. The acceleration command is realised exactly in the
  body frame (an IMU at the CG reads ``ax = a_cmd``): no drag, no powertrain lag, and the
  longitudinal component of the front tire force is taken as compensated by the drive force.
* Steering: ideal, the road-wheel angle equals the command clamped to
  ``vehicle.steering_angle_limit`` (no lag, rate limit or dead time).
* Pose: ``dX/dt = vx cos psi - vy sin psi``, ``dY/dt = vx sin psi + vy cos psi``, ``dpsi/dt = r``.

Integration: classical RK4 with ``plant.integration_step`` (see :mod:`sim_plant.base`).
"""

from __future__ import annotations

import math

import numpy as np

from path_tracking_mpc.tire import lateral_force_scalar

from .base import Plant


class BicyclePlant(Plant):
    """Single-track Fiala model, states X, Y, psi, vx, vy, r; ideal steering and acceleration."""

    model_name = "bicycle"

    def _setup(self) -> None:
        v = self.vehicle
        self._deriv = self._make_derivative(
            m=v.mass, izz=v.yaw_inertia, a=v.cg_to_front_axle, b=v.cg_to_rear_axle,
            cf=v.front_tire_stiffness, cr=v.rear_tire_stiffness, mu=v.friction_coefficient,
            fzf=v.front_tire_load, fzr=v.rear_tire_load)
        if self.compiled:
            from . import _kernels  # optional numba (extra "fast"): without it the plain-Python RK4 runs

            self._k = np.array([1.0 / v.mass, 1.0 / v.yaw_inertia, v.cg_to_front_axle, v.cg_to_rear_axle,
                                v.front_tire_stiffness, v.rear_tire_stiffness, v.friction_coefficient,
                                v.front_tire_load, v.rear_tire_load], dtype=float)
            self._kderiv = _kernels.bi_deriv
            self._kintegrate = _kernels.bi_integrate
            # compile (or load from numba's cache) now, not inside the first step: zero steps
            self._kintegrate(self._k, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0, self.integration_step)

    @staticmethod
    def _make_derivative(m, izz, a, b, cf, cr, mu, fzf, fzr):
        inv_m = 1.0 / m
        inv_izz = 1.0 / izz
        tire = lateral_force_scalar
        cos, sin, atan = math.cos, math.sin, math.atan

        def deriv(psi, vx, vy, r, delta, accel):
            """(dX, dY, dpsi, dvx, dvy, dr, ay) of the single-track model; ay = body-frame IMU."""
            u = max(1.0, vx)
            alpha_f = atan((vy + a * r) / u) - delta
            alpha_r = atan((vy - b * r) / u)
            fyf = 2.0 * tire(alpha_f, cf, mu, fzf) * cos(delta)
            fyr = 2.0 * tire(alpha_r, cr, mu, fzr)
            ay = (fyf + fyr) * inv_m
            c, s = cos(psi), sin(psi)
            return (vx * c - vy * s, vx * s + vy * c, r, accel + r * vy, ay - r * vx,
                    (a * fyf - b * fyr) * inv_izz, ay)

        return deriv

    def _integrate(self, n_steps: int, steering_command: float, acceleration_command: float) -> None:
        if self.compiled:
            delta = self._clamp_steer(steering_command)
            self._X, self._Y, self._psi, self._vx, self._vy, self._r = self._kintegrate(
                self._k, self._X, self._Y, self._psi, self._vx, self._vy, self._r, delta,
                acceleration_command, n_steps, self.integration_step)
            self._delta = delta
        else:
            self._integrate_python(n_steps, steering_command, acceleration_command)

    def _integrate_python(self, n_steps: int, steering_command: float, acceleration_command: float) -> None:
        """The reference RK4 loop (``plant.compiled: false`` or numba missing)."""
        f = self._deriv
        h = self.integration_step
        hh = 0.5 * h
        h6 = h / 6.0
        delta = self._clamp_steer(steering_command)
        acc = acceleration_command
        X, Y, psi, vx, vy, r = self._X, self._Y, self._psi, self._vx, self._vy, self._r
        for _ in range(n_steps):
            x1, y1, p1, u1, v1, r1, _a = f(psi, vx, vy, r, delta, acc)
            x2, y2, p2, u2, v2, r2, _a = f(psi + hh * p1, vx + hh * u1, vy + hh * v1, r + hh * r1,
                                           delta, acc)
            x3, y3, p3, u3, v3, r3, _a = f(psi + hh * p2, vx + hh * u2, vy + hh * v2, r + hh * r2,
                                           delta, acc)
            x4, y4, p4, u4, v4, r4, _a = f(psi + h * p3, vx + h * u3, vy + h * v3, r + h * r3,
                                           delta, acc)
            # RK4 unrolled by hand in each plant: this loop runs 4000 times per simulated second
            X += h6 * (x1 + 2.0 * (x2 + x3) + x4)
            Y += h6 * (y1 + 2.0 * (y2 + y3) + y4)
            psi += h6 * (p1 + 2.0 * (p2 + p3) + p4)
            vx += h6 * (u1 + 2.0 * (u2 + u3) + u4)
            vy += h6 * (v1 + 2.0 * (v2 + v3) + v4)
            r += h6 * (r1 + 2.0 * (r2 + r3) + r4)
        self._X, self._Y, self._psi, self._vx, self._vy, self._r = X, Y, psi, vx, vy, r
        self._delta = delta

    def _body_accelerations(self) -> tuple[float, float]:
        # ax = dvx/dt - r vy = a_cmd exactly; ay = dvy/dt + r vx = sum of lateral forces / m
        args = (self._psi, self._vx, self._vy, self._r, self._delta, self._accel_cmd)
        ay = (self._kderiv(self._k, *args) if self.compiled else self._deriv(*args))[6]
        return self._accel_cmd, ay

    def axle_forces(self) -> dict:
        """Diagnostics at the current state: slip angles (rad) and axle lateral forces (N)."""
        v = self.vehicle
        u = max(self._vx, 1.0)
        alpha_f = math.atan((self._vy + v.cg_to_front_axle * self._r) / u) - self._delta
        alpha_r = math.atan((self._vy - v.cg_to_rear_axle * self._r) / u)
        mu = v.friction_coefficient
        return {
            "alpha_f": alpha_f, "alpha_r": alpha_r,
            "fyf": 2.0 * lateral_force_scalar(alpha_f, v.front_tire_stiffness, mu, v.front_tire_load),
            "fyr": 2.0 * lateral_force_scalar(alpha_r, v.rear_tire_stiffness, mu, v.rear_tire_load),
        }

    def tire_utilization(self) -> tuple[float, float]:
        """(front, rear) |F_y| / (mu F_z) of one tire (the bicycle has no longitudinal tire force)."""
        f = self.axle_forces()
        v = self.vehicle
        mu = v.friction_coefficient
        return (abs(f["fyf"]) / (2.0 * mu * v.front_tire_load), abs(f["fyr"]) / (2.0 * mu * v.rear_tire_load))
