"""Fuzzy condition classifier of section IV-A (Fig. 8, Fig. 9, Table 1).

Each control period the four classification variables are formed from the measurement:
yaw acceleration (finite difference of the measured yaw rate), lateral jerk (finite difference
of the IMU's a_y), velocity heading deviation (11) ``dphi = dpsi + beta`` and its rate. Their RMS
over ``rms_window`` goes through the trapezoidal memberships of Fig. 8 (0 below L1, 1 above L2,
linear between); the condition indicator alpha is the weighted mean of Fig. 9, and
``alpha >= 0.5`` means transient (switch flag 1).

Update timing. Step 1) of IV-B reads "if n < 10 (T_b/T_s) hold alpha, else update". Read
literally, with Tb = 0.2 s and Ts = 0.02 s, that is 100 steps = 2 s between updates, which
contradicts the stated purpose of Tb (0.2 s, resolving the ~7 Hz vehicle dynamics). We read it
as "n < 10 (= Tb/Ts)": alpha is recomputed every Tb = 0.2 s and held in between.
``classifier.buffer_time`` sets Tb; ``classifier.rms_window`` the RMS window (default Tb: one
buffer of samples, so each update sees exactly the samples since the previous one).

Sensor noise. The variables are finite differences, so measurement noise goes straight into
them (with 0.1 m/s^2 of a_y noise the lateral jerk alone reads ~7 m/s^3, above L1).
``classifier.measurement_filter_time_constant`` > 0 passes r, a_y and dphi through a first-order
low-pass before differencing; 0 (the default) is the paper's classifier on raw signals.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from .config import ClassifierParams
from .measurement import Measurement, wrap_angle
from .track import FrenetTracker

VARIABLES = ("yaw_acceleration", "lateral_jerk", "velocity_heading_error", "velocity_heading_error_rate")
#: the unit of each variable (and of its RMS and Table 1 limits), in :data:`VARIABLES` order
VARIABLE_UNITS = {"yaw_acceleration": "rad/s^2", "lateral_jerk": "m/s^3", "velocity_heading_error": "rad",
                  "velocity_heading_error_rate": "rad/s"}


def trapezoid_membership(value: float, lower: float, upper: float) -> float:
    """Fig. 8: 0 below L1, 1 beyond L2, linear in between."""
    if value <= lower:
        return 0.0
    if value >= upper:
        return 1.0
    return (value - lower) / (upper - lower)


def condition_indicator(rms_values, params: ClassifierParams) -> tuple[float, tuple[float, ...]]:
    """Fig. 9: alpha = sum w_i mu_i / sum w_i; returns (alpha, memberships)."""
    limits = (params.yaw_acceleration_limits, params.lateral_jerk_limits,
              params.velocity_heading_error_limits, params.velocity_heading_error_rate_limits)
    memberships = tuple(trapezoid_membership(v, lo, hi) for v, (lo, hi) in zip(rms_values, limits))
    w = params.weights
    return sum(wi * mi for wi, mi in zip(w, memberships)) / sum(w), memberships


@dataclass(frozen=True)
class Condition:
    """Classifier output at one control step (held between updates)."""

    stamp_ns: int
    alpha: float                       # condition indicator, 0..1
    transient: bool                    # alpha >= threshold: use y3 (beta_ss) in switched mode
    rms: tuple[float, float, float, float]          # RMS of VARIABLES at the last update
    memberships: tuple[float, float, float, float]
    raw: tuple[float, float, float, float]          # instantaneous VARIABLES at this step
    updated: bool                      # alpha recomputed at this step

    @property
    def switch_flag(self) -> int:
        return int(self.transient)


class ConditionClassifier:
    """Stateful classifier: call :meth:`update` once per control period, in order."""

    def __init__(self, params: ClassifierParams, sample_time: float, track):
        self.p = params
        self.ts = sample_time
        self.track = track
        self._frenet = FrenetTracker(track)
        tau = params.measurement_filter_time_constant
        self._gain = 1.0 if tau <= 0.0 else sample_time / (tau + sample_time)  # discrete 1st order
        self.update_steps = max(1, int(round(params.buffer_time / sample_time)))
        self.window_steps = max(1, int(round(params.rms_window / sample_time)))
        self.reset()

    def reset(self) -> None:
        self._buf = deque(maxlen=self.window_steps)
        self._prev = None  # (yaw_rate, ay, dphi), filtered
        self._n = 0
        self._frenet.reset()
        self._alpha = 0.0
        self._rms = (0.0, 0.0, 0.0, 0.0)
        self._mem = (0.0, 0.0, 0.0, 0.0)

    def variables(self, m: Measurement) -> tuple[float, float, float, float]:
        """Instantaneous yaw acceleration, lateral jerk, dphi (11) and its rate."""
        proj = self._frenet.project(m.x, m.y)
        dphi = self._frenet.heading_error(m.yaw, proj) + m.sideslip
        r, ay = m.yaw_rate, m.ay
        if self._prev is None:
            raw = (0.0, 0.0, dphi, 0.0)
        else:
            r0, ay0, dphi0 = self._prev
            if self._gain < 1.0:
                g = self._gain
                r, ay, dphi = r0 + g * (r - r0), ay0 + g * (ay - ay0), dphi0 + g * wrap_angle(dphi - dphi0)
            raw = ((r - r0) / self.ts, (ay - ay0) / self.ts, dphi, wrap_angle(dphi - dphi0) / self.ts)
        self._prev = (r, ay, dphi)
        return raw

    def update(self, m: Measurement) -> Condition:
        raw = self.variables(m)
        self._buf.append(raw)
        updated = self._n % self.update_steps == 0
        if updated:
            k = len(self._buf)
            self._rms = tuple(math.sqrt(sum(row[i] ** 2 for row in self._buf) / k) for i in range(4))
            self._alpha, self._mem = condition_indicator(self._rms, self.p)
        self._n += 1
        return Condition(m.stamp_ns, self._alpha, self._alpha >= self.p.transient_threshold,
                         self._rms, self._mem, raw, updated)
