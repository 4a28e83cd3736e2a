"""What ``ptmpc identify`` fits on: a :class:`Record` per run (numpy arrays of the measurement
stamps, the commanded and the measured road-wheel angle, vx, vy, r, a_y), from a bag or an
in-process run, and every figure as an :class:`Estimate` with its uncertainty.

**Uncertainty.** For each figure the largest of (a) the standard error of the least-squares fit,
sigma^2 (J^T J)^-1 with sigma^2 the actual residual variance, inflated by (1 + rho) / (1 - rho)
for the lag-1 autocorrelation rho of the residuals (a time series is not independent samples),
(b) half the difference between the estimates of two disjoint halves of the data (even and odd
blocks of ``identify.split_block_time`` seconds), and (c) the model error: how far the Fiala fit
is from fits of tire curves of no assumed shape. For the cornering stiffness, from the slope at
zero slip of a curve fitted to the small-slip samples, plus twice that slope's standard error
(:func:`~.identify_tires.check_tire_model`); for I_zz, from the I_zz of the single-track
equations with free curves, plus that fit's change with dr/dt over twice the step / 3 (the
central difference's own error); for mu, from the free curves' peak |F| / Fz (each also with the
free curve's change with half its knots and 2 s.e.: :class:`~.identify_tires.ShapeFreeFit`).
(a) and (b) see noise and excitation that differs over time; only (c) sees a tire that is not
Fiala (every block holds the same wrong curve).
Each estimate says which of the three it is (``uncertainty_kind``). A figure is
identifiable (and written to the overlay) only if this uncertainty is at most
``identify.max_relative_uncertainty`` of its value (dead time, lag and their sum: of the sum, or
of one control period if the sum is shorter, so that a 0 s dead time can be identified as 0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np


@dataclass
class Record:
    """One run's signals at the measurement stamps (uniform grid). ``command[j]`` is the angle
    commanded in answer to measurement j, held until the next one (NaN where a run has none: the
    previous command is held, as the plant does)."""

    time: np.ndarray          # s
    command: np.ndarray       # rad, commanded road-wheel angle
    steering: np.ndarray      # rad, measured road-wheel angle
    vx: np.ndarray            # m/s
    vy: np.ndarray            # m/s
    yaw_rate: np.ndarray      # rad/s
    ay: np.ndarray            # m/s^2
    ax: np.ndarray            # m/s^2
    name: str = ""

    def __post_init__(self):
        n = len(self.time)
        for f in ("command", "steering", "vx", "vy", "yaw_rate", "ay", "ax"):
            a = np.asarray(getattr(self, f), dtype=float)
            if a.shape != (n,):
                raise ValueError(f"record {self.name!r}: {f} has shape {a.shape}, time has {n} samples")
            setattr(self, f, a)
        self.time = np.asarray(self.time, dtype=float)
        if n < 3:
            raise ValueError(f"record {self.name!r}: {n} samples; identification needs a run")
        dt = np.diff(self.time)
        ts = float(np.median(dt))
        if ts <= 0.0 or np.max(np.abs(dt - ts)) > 0.05 * ts:
            raise ValueError(f"record {self.name!r}: the stamps are not on a uniform grid "
                             f"(median step {ts} s, extremes {dt.min()} .. {dt.max()} s)")
        self.command = _hold(self.command, self.steering[0])

    @property
    def sample_time(self) -> float:
        return float(np.median(np.diff(self.time)))


def _hold(command: np.ndarray, initial: float) -> np.ndarray:
    """NaN commands replaced by the previous one (the initial angle before the first)."""
    out = np.array(command, dtype=float)
    last = initial
    for i, c in enumerate(out):
        if math.isfinite(c):
            last = c
        else:
            out[i] = last
    return out


def record_from_run(measurements: Sequence, commands: Sequence, name: str = "") -> Record:
    """A Record of an in-process run (:class:`~path_tracking_mpc.studies.runner.RunResult`'s
    measurements and commands, matched by stamp)."""
    by_stamp = {c.stamp_ns: c.steering_angle for c in commands}
    return Record(time=np.array([m.time for m in measurements]),
                  command=np.array([by_stamp.get(m.stamp_ns, np.nan) for m in measurements]),
                  steering=np.array([m.steering_angle for m in measurements]),
                  vx=np.array([m.vx for m in measurements]), vy=np.array([m.vy for m in measurements]),
                  yaw_rate=np.array([m.yaw_rate for m in measurements]),
                  ay=np.array([m.ay for m in measurements]), ax=np.array([m.ax for m in measurements]),
                  name=name)


def block_masks(time: np.ndarray, block: float) -> tuple[np.ndarray, np.ndarray]:
    """(even, odd) masks: samples in even and in odd blocks of ``block`` seconds from the start."""
    k = np.floor((time - time[0]) / block).astype(int)
    return k % 2 == 0, k % 2 == 1


#: what an estimate's uncertainty is, by the term that set it (:func:`_uncertainty`)
UNCERTAINTY_KINDS = {"std_error": "standard error (residual-based, inflated for correlated residuals)",
                     "split": "split-half (even vs odd time blocks)",
                     "model_error": "model error (the Fiala fit vs tire curves of no assumed shape: "
                                    "C their small-slip slope, mu their peak, I_zz their fit)"}


@dataclass
class Estimate:
    """One identified figure. ``uncertainty`` is the largest of the std error, |split A - split B| / 2
    and the ``model_error`` bound (NaN where not computed); ``identifiable`` says whether it may be
    used, ``reason`` why (not). ``lower_bound``: not identifiable, and ``value`` is only what the
    run showed it to be at least."""

    name: str
    value: float
    unit: str
    uncertainty: float = math.nan
    identifiable: bool = False
    reason: str = ""
    std_error: float = math.nan
    split: tuple[float, float] | None = None
    lower_bound: bool = False
    model_error: float = math.nan

    def __post_init__(self):
        self.identifiable = bool(self.identifiable)
        self.value = float(self.value)

    @property
    def relative_uncertainty(self) -> float:
        return abs(self.uncertainty / self.value) if self.value else math.inf

    @property
    def uncertainty_kind(self) -> str:
        """Which term the uncertainty is (a key of :data:`UNCERTAINTY_KINDS`; "" when none)."""
        terms = _terms(self.std_error, self.split, self.model_error)
        return max(terms, key=terms.get) if terms and math.isfinite(self.uncertainty) else ""

    def as_dict(self) -> dict:
        return {"value": self.value, "unit": self.unit, "uncertainty": self.uncertainty,
                "relative_uncertainty": self.relative_uncertainty,
                "uncertainty_kind": UNCERTAINTY_KINDS.get(self.uncertainty_kind),
                "identifiable": self.identifiable, "reason": self.reason, "std_error": self.std_error,
                "split": list(self.split) if self.split is not None else None,
                "model_error": self.model_error, "lower_bound": self.lower_bound}


def _terms(std_error: float, split: tuple[float, float] | None, model_error: float = math.nan) -> dict:
    terms = {"std_error": std_error, "model_error": model_error}
    if split is not None:
        half = abs(split[0] - split[1]) / 2.0
        terms["split"] = half if math.isfinite(half) else math.inf   # a half that could not be fitted
    return {k: v for k, v in terms.items() if not math.isnan(v)}


def _uncertainty(std_error: float, split: tuple[float, float] | None, model_error: float = math.nan) -> float:
    """The largest of the terms (NaN or inf std error: that, the fit has no standard error)."""
    if not math.isfinite(std_error):
        return std_error
    return max(_terms(std_error, split, model_error).values())


def autocorrelation_factor(residual: np.ndarray) -> float:
    """(1 + rho) / (1 - rho), rho the lag-1 autocorrelation of ``residual`` clipped to [0, 0.98]:
    how many times the variance of a mean of correlated samples exceeds that of independent ones."""
    r = np.asarray(residual, dtype=float)
    r = r - r.mean()
    den = float(np.dot(r, r))
    rho = float(np.dot(r[1:], r[:-1]) / den) if den > 0.0 and r.size > 2 else 0.0
    rho = min(max(rho, 0.0), 0.98)
    return (1.0 + rho) / (1.0 - rho)


def standard_errors(jacobian: np.ndarray, residual: np.ndarray, factor: float | None = None) -> np.ndarray:
    """Standard errors of a least-squares fit: sqrt(diag(sigma^2 (J^T J)^-1) * factor),
    sigma^2 = SSE / (n - p); ``factor`` defaults to :func:`autocorrelation_factor` of the residual.
    A parameter the data cannot move (a zero column) gets inf."""
    j = np.asarray(jacobian, dtype=float)
    r = np.asarray(residual, dtype=float)
    n, p = j.shape
    if n <= p:
        return np.full(p, np.inf)
    sigma2 = float(np.dot(r, r)) / (n - p)
    factor = autocorrelation_factor(r) if factor is None else factor
    jtj = j.T @ j
    try:
        cov = np.linalg.inv(jtj)
    except np.linalg.LinAlgError:
        return np.full(p, np.inf)
    d = np.diag(cov)
    return np.where(d >= 0.0, np.sqrt(np.abs(d) * sigma2 * factor), np.inf)


def _covariance(jacobian, residual):
    j = np.asarray(jacobian, dtype=float)
    r = np.asarray(residual, dtype=float)
    n, p = j.shape
    sigma2 = float(np.dot(r, r)) / max(n - p, 1)
    try:
        return np.linalg.inv(j.T @ j) * sigma2 * autocorrelation_factor(r)
    except np.linalg.LinAlgError:
        return np.full((p, p), np.inf)
