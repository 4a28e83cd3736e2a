"""Longitudinal PID speed loop (section V), decoupled from the lateral MPC.

Beyond the paper's "PID longitudinal controller", two things a real powertrain needs
(README, "A speed demand the car can drive"):

* the command stays inside the drive and brake budgets the profile assumed
  (:meth:`~path_tracking_mpc.drive_limits.DriveLimits.drive_force_budget` and
  :meth:`~path_tracking_mpc.drive_limits.DriveLimits.max_brake_force` at the measured speed and
  a_y), and the integral only integrates while the command is not held at a limit
  (conditional integration), so the loop cannot wind up against the car's power or friction
  limit, not only against its own ``acceleration_limits``;
* the profile's acceleration is fed forward from ``feedforward_preview_time`` ahead
  (``a_ref(s + v T)``): the powertrain's force build-up lags, and without the preview the car
  falls behind every acceleration ramp. ``resistance_feedforward`` adds the model's drag,
  rolling and cornering resistance, so the integral only corrects model error.
"""

from __future__ import annotations

from .config import SpeedControllerParams


class SpeedController:
    """a_cmd = a_ff + kp (v_ref - v) + ki int(v_ref - v) + kd d/dt(v_ref - v), saturated.

    ``a_ff`` is a_ref (previewed) plus, optionally, resistance / m. The command is clamped to
    ``acceleration_limits`` and, with a ``budget`` table, to the drive budget; the integral is
    clamped to ``integral_limit`` and frozen while the command is held at either limit.
    """

    def __init__(self, params: SpeedControllerParams, sample_time: float, budget=None):
        self.p = params
        self.ts = sample_time
        self.budget = budget  # drive_limits.BudgetTable or None
        self.reset()

    def reset(self) -> None:
        self._integral = 0.0
        self._prev_error = None
        self.limited = False  # the last command was held at a limit

    def update(self, speed_reference: float, speed: float, acceleration_reference: float = 0.0,
               lateral_acceleration: float = 0.0) -> float:
        p = self.p
        err = speed_reference - speed
        deriv = 0.0 if self._prev_error is None else (err - self._prev_error) / self.ts
        self._prev_error = err
        ff = acceleration_reference if p.feedforward else 0.0
        lo, hi = p.acceleration_limits
        if self.budget is not None:
            if p.resistance_feedforward:
                ff += self.budget.resistance_acceleration(speed, lateral_acceleration)
            hi = min(hi, self.budget.drive_acceleration(speed, lateral_acceleration))
            lo = max(lo, -self.budget.brake_deceleration(speed, lateral_acceleration))
            hi = max(hi, lo)
        trial = self._integral + err * self.ts
        trial = min(max(trial, -p.integral_limit), p.integral_limit)
        cmd = ff + p.kp * err + p.ki * trial + p.kd * deriv
        if lo <= cmd <= hi:
            self._integral = trial
            self.limited = False
            return cmd
        cmd = ff + p.kp * err + p.ki * self._integral + p.kd * deriv
        self.limited = True
        return min(max(cmd, lo), hi)
