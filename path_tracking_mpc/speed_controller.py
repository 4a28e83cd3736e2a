"""Longitudinal PID speed loop (section V), decoupled from the lateral MPC."""

from __future__ import annotations

from .config import SpeedControllerParams


class SpeedController:
    """a_cmd = a_ref + kp (v_ref - v) + ki int(v_ref - v) + kd d/dt(v_ref - v), saturated.

    The integral is clamped (anti-windup) and frozen while the command saturates.
    """

    def __init__(self, params: SpeedControllerParams, sample_time: float):
        self.p = params
        self.ts = sample_time
        self.reset()

    def reset(self) -> None:
        self._integral = 0.0
        self._prev_error = None

    def update(self, speed_reference: float, speed: float, acceleration_reference: float = 0.0) -> float:
        p = self.p
        err = speed_reference - speed
        deriv = 0.0 if self._prev_error is None else (err - self._prev_error) / self.ts
        self._prev_error = err
        ff = acceleration_reference if p.feedforward else 0.0
        trial = self._integral + err * self.ts
        trial = min(max(trial, -p.integral_limit), p.integral_limit)
        lo, hi = p.acceleration_limits
        cmd = ff + p.kp * err + p.ki * trial + p.kd * deriv
        if lo <= cmd <= hi:
            self._integral = trial
        else:
            cmd = ff + p.kp * err + p.ki * self._integral + p.kd * deriv
        return min(max(cmd, lo), hi)
