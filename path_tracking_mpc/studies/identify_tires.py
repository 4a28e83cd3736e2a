"""The tires, yaw inertia and friction of ``ptmpc identify``.

**Tires and yaw inertia** (:func:`fit_tires`). The single-track equations (1)-(2) of the paper in
force form, with m, a, b and the static loads Fz of ``vehicle.*`` taken as known::

    m a_y          = 2 F_f(alpha_f) cos(delta) + 2 F_r(alpha_r)          (lateral)
    I_zz dr/dt     = 2 a F_f(alpha_f) cos(delta) - 2 b F_r(alpha_r)       (yaw)
    alpha_f = atan((vy + a r) / vx) - delta,   alpha_r = atan((vy - b r) / vx)

F the per-tire Fiala force (3). dr/dt is the central difference of the measured r (every signal
optionally through one zero-phase low-pass, ``identify.signal_filter_time_constant``, for noisy
sensors: noise in dr/dt biases I_zz low). The samples: vx >= ``identify.min_speed`` and
|a_x| <= ``identify.max_longitudinal_acceleration`` (braking and driving in a corner shift load
along the car and take friction for F_x, which the single-track model has not: on the variant's
aggressive lap the front stiffness came out 11 % low from every sample, 6 % with the car holding
its speed). The unknowns C_f, C_r (per tire), I_zz and mu are fitted together by nonlinear least
squares (Levenberg-Marquardt) on both equations, the yaw residual divided by the wheelbase so
both are in N. Fitting mu along matters: the Fiala curve bends with mu, and with mu fixed at a
wrong value the stiffness absorbs the bend (synthetic single-track data with mu 0.5, fitted with
0.95: C 13 % low at 0.66 mu g; with mu fitted: exact). When the run shows no bend (mu's
uncertainty too large: the tires stayed linear) mu of ``vehicle.*`` is used and only the samples
with |a_y| <= ``identify.linear_region_share`` mu g. I_zz is identifiable when dr/dt was excited
enough for its uncertainty to be small; otherwise the fit is redone with I_zz of ``vehicle.*``.

**Model check** (:func:`check_tire_model`). A tire that is not Fiala still gives a tight fit: the
curve's stiffness and mu trade against each other until the wrong shape fits on average (magic-
formula tires fitted as Fiala at 0.9 mu g: C 20 % high with a standard error of 1 %). So each
axle's force (from the two equations with the fitted I_zz) is also fitted, on the samples with
|F| <= ``identify.linear_region_share`` mu Fz, by F = -(c1 t + c2 |t| t + c3 t^3), t = tan(alpha):
exactly Fiala below saturation, and to third order any tire curve, so c1 is the stiffness at
zero slip whatever the tire. |C - c1| + 2 se(c1) is the stiffness's model-error term. Whether
the tire is Fiala at all, two tests: a lack-of-fit F test on every fitted sample (the best Fiala
curve (C, mu) against a piecewise-linear curve of no assumed shape, :func:`shape_free_basis`,
their residual sums of squares against the free curve's, its samples discounted for their
autocorrelation), and |C - c1| against its standard error (a lap's samples, mostly at few slips,
leave the free curve coarse there). The report warns when either rejects at
``identify.model_misfit_significance``. The residuals decide, not a share of C: a 3 % misfit of
a noiseless run is far beyond its noise, the same misfit under 20 N of sensor noise may not be.

**Model error of I_zz and mu** (:func:`shape_free_fit`). The two equations again, each axle's force
now that free curve: linear in its knot values and I_zz. Its I_zz against the Fiala fit's is the
tire shape's share of I_zz's error; its I_zz with dr/dt over twice the step is that of the
central difference (x4 for a smooth r: on the 20 ms grid +0.3 % at 1.1 Hz, which no other term
sees); its peak |F| / Fz against the Fiala mu is how much of mu the run's data hold and how much
(3)'s shape adds. Each with the free curve's own resolution (every other knot) and 2 s.e.: the
model-error terms of :class:`ShapeFreeFit`.

The mass is not identifiable from lateral data: every force scales with it, so the stiffness
found is the one relative to ``vehicle.mass``. Friction counts as identified only if an axle
used ``identify.friction_min_utilization`` of the fitted mu Fz (the run reached it); otherwise the
fitted mu is only the bend of the curve, which the double-track plant's load transfer and
degressive stiffness also bend (it came out 0.83 for a true 0.95 on the excitation), and the
report gives the largest |F_axle| / Fz_axle the run used, a lower bound.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from .. import tire
from ..config import (
    IdentifyParams,
    VehicleParams,
)
from .identify_data import (
    Estimate,
    Record,
    _uncertainty,
    autocorrelation_factor,
    block_masks,
    standard_errors,
)


def zero_phase_lowpass(x: np.ndarray, dt: float, time_constant: float) -> np.ndarray:
    """First-order low-pass run forward and backward (no phase lag); time_constant 0: ``x``."""
    if time_constant <= 0.0:
        return np.asarray(x, dtype=float)
    a = dt / (time_constant + dt)

    def run(v):
        out = np.empty_like(v)
        acc = v[0]
        for i, s in enumerate(v):
            acc += a * (s - acc)
            out[i] = acc
        return out

    return run(run(np.asarray(x, dtype=float))[::-1])[::-1]


@dataclass
class TireData:
    """Per-sample quantities of the tire fit (every record concatenated)."""

    time: np.ndarray
    ay: np.ndarray
    yaw_acc: np.ndarray      # dr/dt (rad/s^2), central difference over +-1 sample ...
    yaw_acc_coarse: np.ndarray   # ... and over +-2 samples (its error, x4 for a smooth r: see ShapeFreeFit)
    alpha_f: np.ndarray      # rad
    alpha_r: np.ndarray
    delta: np.ndarray
    valid: np.ndarray        # vx >= min_speed, |ax| <= max_longitudinal_acceleration (not a record's ends)


def tire_data(records: Sequence[Record], v: VehicleParams, p: IdentifyParams) -> TireData:
    parts = []
    for rec in records:
        # every signal of the regression through the same zero-phase filter, so that they stay
        # consistent with each other (a filtered r against a raw vy would bias the slip angles)
        vx, vy, r, ay, delta = (zero_phase_lowpass(x, rec.sample_time, p.signal_filter_time_constant)
                                for x in (rec.vx, rec.vy, rec.yaw_rate, rec.ay, rec.steering))
        rdot = np.gradient(r, rec.time)
        rdot_coarse = np.zeros_like(r)
        rdot_coarse[2:-2] = (r[4:] - r[:-4]) / (rec.time[4:] - rec.time[:-4])
        ux = np.maximum(vx, 1e-3)
        af = np.arctan((vy + v.cg_to_front_axle * r) / ux) - delta
        ar = np.arctan((vy - v.cg_to_rear_axle * r) / ux)
        valid = (rec.vx >= p.min_speed) & (np.abs(rec.ax) <= p.max_longitudinal_acceleration)
        valid[[0, 1, -2, -1]] = False  # central differences (the coarse one over +-2 samples)
        parts.append((rec.time, ay, rdot, rdot_coarse, af, ar, delta, valid))
    cols = [np.concatenate([x[i] for x in parts]) for i in range(8)]
    return TireData(*cols)


def single_track_forces(v: VehicleParams, ay, yaw_acc, yaw_inertia: float):
    """(front, rear) lateral force per tire from m a_y = F_f,axle + F_r,axle and
    I_zz dr/dt = a F_f,axle - b F_r,axle (the measured forces of the regression)."""
    m, a, b, wb = v.mass, v.cg_to_front_axle, v.cg_to_rear_axle, v.wheelbase
    ff = (b * m * ay + yaw_inertia * yaw_acc) / wb / 2.0
    fr = (a * m * ay - yaw_inertia * yaw_acc) / wb / 2.0
    return ff, fr


#: knots per axle of the curves of no assumed shape (:func:`shape_free_basis`), at quantiles of the
#: run's |tan(alpha)|: enough that a saturating curve is piecewise straight within the residual,
#: few enough for a few hundred samples
SHAPE_FREE_KNOTS = 12


def shape_free_basis(alpha: np.ndarray, knot_count: int) -> np.ndarray:
    """Columns of a tire curve of no assumed shape, F(alpha) = -sgn(alpha) f(|tan(alpha)|) with f
    piecewise linear, 0 at 0 and with its value at ``knot_count`` knots (quantiles of |tan(alpha)|)
    as the coefficients: column j is 1 at knot j, 0 at its neighbours."""
    t = np.tan(alpha)
    q = np.quantile(np.abs(t), np.linspace(0.0, 1.0, knot_count + 1)[1:])
    knots = np.unique(np.concatenate([[0.0], q[q > 0.0]]))
    eye = np.eye(knots.size)
    hat = np.column_stack([np.interp(np.abs(t), knots, eye[j]) for j in range(1, knots.size)])
    return -np.sign(t)[:, None] * hat


@dataclass
class TireModelCheck:
    """One axle's Fiala curve against curves of no assumed shape (see the module docstring): the
    stiffness against the zero-slip slope c1 of the small-slip general curve (per tire, N/rad; NaN
    where the run had too few small-slip samples), and the lack-of-fit test of the best Fiala curve
    against a piecewise-linear one on every fitted sample."""

    axle: str
    fiala_stiffness: float
    fiala_std_error: float
    small_slip_stiffness: float
    small_slip_std_error: float
    samples: int                 # small-slip samples (c1)
    curve_samples: int           # every fitted sample (the lack-of-fit test) ...
    fiala_rms: float             # ... N per tire, the best Fiala curve (C, mu) on them ...
    shape_free_rms: float        # ... and the piecewise-linear curve ...
    shape_free_parameters: int   # ... of this many knot values
    effective_samples: float     # curve_samples / autocorrelation factor of the piecewise-linear residual
    significance: float          # identify.model_misfit_significance
    tolerance: float             # identify.max_relative_uncertainty

    @property
    def gap(self) -> float:
        return abs(self.fiala_stiffness - self.small_slip_stiffness)

    @property
    def checked(self) -> bool:
        """The small-slip samples determine c1: 2 se(c1) within the tolerance of the stiffness
        (a steady run, all at one slip, does not)."""
        se = self.small_slip_std_error
        return math.isfinite(se) and 2.0 * se <= self.tolerance * abs(self.fiala_stiffness)

    @property
    def model_error(self) -> float:
        """The stiffness's model-error term: |C - c1| + 2 se(c1); NaN when unchecked."""
        return self.gap + 2.0 * self.small_slip_std_error if self.checked else math.nan

    @property
    def misfit_p_value(self) -> float:
        """Lack-of-fit F test: F = ((SSE_Fiala - SSE_free) / (k - 2)) / (SSE_free / (n - k)) / g,
        k the knot values, 2 the Fiala curve's (C, mu), g = n / n_eff the autocorrelation factor
        of the free curve's residual (a smooth residual is few independent samples), against
        F(k - 2, n_eff - k). The free curve also bends by the knots' spacing, so a true Fiala tire
        without noise gives SSE_free >= SSE_Fiala (p = 1). NaN when untestable (too few effective
        samples, or no residual)."""
        n, k = self.curve_samples, self.shape_free_parameters
        dof = self.effective_samples - k
        sse_f, sse_g = n * self.fiala_rms ** 2, n * self.shape_free_rms ** 2
        if not (k > 2 and dof >= 1.0 and sse_g > 0.0 and math.isfinite(sse_f)):
            return math.nan
        # scipy on use: its import takes ~0.8 s, which a node that never calls this should not pay
        from scipy.stats import f as f_dist

        stat = max(sse_f - sse_g, 0.0) / (k - 2) / (sse_g / (n - k)) / (n / self.effective_samples)
        return float(f_dist.sf(stat, k - 2, dof))

    @property
    def gap_p_value(self) -> float:
        """Two-sided p of |C - c1| against its noise, hypot(se(C), se(c1)) (normal): the slope test,
        which sees a curve's start where few knots of the free curve lie (a lap, mostly at one
        slip). NaN when unchecked."""
        noise = math.hypot(self.fiala_std_error, self.small_slip_std_error)
        if not (self.checked and noise > 0.0):
            return math.nan
        return math.erfc(self.gap / noise / math.sqrt(2.0))

    @property
    def fits(self) -> bool:
        """False when the lack-of-fit test or the slope test rejects the Fiala curve at
        ``significance`` (a misfit beyond the noise of the residuals); untestable: True."""
        return not any(math.isfinite(p) and p < self.significance
                       for p in (self.misfit_p_value, self.gap_p_value))

    def as_dict(self) -> dict:
        return {"fiala_stiffness": self.fiala_stiffness, "fiala_std_error": self.fiala_std_error,
                "small_slip_stiffness": self.small_slip_stiffness,
                "small_slip_std_error": self.small_slip_std_error, "samples": self.samples,
                "curve_samples": self.curve_samples, "fiala_rms_n": self.fiala_rms,
                "shape_free_rms_n": self.shape_free_rms, "shape_free_parameters": self.shape_free_parameters,
                "effective_samples": self.effective_samples, "misfit_p_value": self.misfit_p_value,
                "gap_p_value": self.gap_p_value, "checked": self.checked, "fits": self.fits}

    def warning(self) -> str:
        gap = self.gap / abs(self.fiala_stiffness)
        return (f"the {self.axle} tires do not fit the Fiala model (a test's p < {self.significance:g}): on "
                f"{self.curve_samples} samples the best Fiala curve leaves an RMS residual of "
                f"{self.fiala_rms:.1f} N per tire against {self.shape_free_rms:.1f} N of a curve of no "
                f"assumed shape (lack-of-fit F test p = {self.misfit_p_value:.2g}); the fit's stiffness "
                f"{self.fiala_stiffness:.0f} N/rad, the small-slip slope {self.small_slip_stiffness:.0f} +- "
                f"{self.small_slip_std_error:.0f} ({gap:.1%} apart, p = {self.gap_p_value:.2g}): the "
                "uncertainties of the stiffness, mu and I_zz include their model error")


def check_tire_model(d: TireData, sel, v: VehicleParams, p: IdentifyParams, fit: _Fit,
                     mu: float) -> tuple[TireModelCheck, TireModelCheck]:
    """(front, rear) :class:`TireModelCheck` of ``fit`` (on the samples ``sel``, with mu ``mu``)."""
    iz = fit.x.get("iz", v.yaw_inertia)
    ff, fr = single_track_forces(v, d.ay, d.yaw_acc, iz)
    out = []
    for axle, key, alpha, force, fz in (("front", "cf", d.alpha_f, ff / np.cos(d.delta), v.front_tire_load),
                                        ("rear", "cr", d.alpha_r, fr, v.rear_tire_load)):
        c, c_se = fit.x[key], fit.se[key]
        # the lack-of-fit test on every fitted sample
        n_all = int(sel.sum())
        free_x = shape_free_basis(alpha[sel], SHAPE_FREE_KNOTS)
        k = free_x.shape[1]
        if n_all >= 4 * k and np.linalg.matrix_rank(free_x) == k:
            free = force[sel] - free_x @ np.linalg.lstsq(free_x, force[sel], rcond=None)[0]
            fiala = _best_fiala_residual(alpha[sel], force[sel], c, mu, fz)
            curve = (n_all, float(np.sqrt(np.mean(fiala ** 2))), float(np.sqrt(np.mean(free ** 2))), k,
                     n_all / autocorrelation_factor(free))
        else:
            curve = (n_all, math.nan, math.nan, k, math.nan)
        # c1 on the small-slip samples
        small = sel & (np.abs(force) <= p.linear_region_share * mu * fz)
        n = int(small.sum())
        t = np.tan(alpha[small])
        x = -np.column_stack([t, np.abs(t) * t, t ** 3])
        if n < 10 or np.linalg.matrix_rank(x) < 3:
            c1, c1_se = math.nan, math.nan
        else:
            coef = np.linalg.lstsq(x, force[small], rcond=None)[0]
            c1, c1_se = float(coef[0]), float(standard_errors(x, force[small] - x @ coef)[0])
        out.append(TireModelCheck(axle, c, c_se, c1, c1_se, n, *curve, p.model_misfit_significance,
                                  p.max_relative_uncertainty))
    return out[0], out[1]


def _best_fiala_residual(alpha, force, c: float, mu: float, fz: float) -> np.ndarray:
    """Residual of the Fiala curve (3) with C and mu fitted to (alpha, force), from (c, mu): the
    nested model of the lack-of-fit test (:attr:`TireModelCheck.misfit_p_value`)."""
    # scipy on use: its import takes ~0.8 s, which a node that never calls this should not pay
    from scipy.optimize import least_squares

    def residual(z):
        return force - tire.lateral_force(alpha, z[0] * c, z[1] * mu, fz)

    return least_squares(residual, [1.0, 1.0], method="lm").fun


@dataclass
class ShapeFreeFit:
    """The single-track equations with each axle's force a curve of no assumed shape
    (:func:`shape_free_fit`): what I_zz and mu are without the Fiala curve (3)."""

    yaw_inertia: float
    yaw_inertia_std_error: float
    yaw_inertia_coarse: float    # the same fit with dr/dt over +-2 samples ...
    yaw_inertia_half_knots: float    # ... and with every other knot
    peak_friction: float         # the larger axle's peak |F| / Fz of the curve ...
    peak_friction_std_error: float
    peak_friction_half_knots: float  # ... and with every other knot

    def yaw_inertia_model_error(self, fiala: float) -> float:
        """|I_zz,Fiala - I_zz,free| (the tire shape) + |I_zz,coarse - I_zz,free| / 3 (the central
        difference of r: its error grows with the step squared, so the coarse one's is four times
        as large) + |I_zz,half knots - I_zz,free| (the free curve's resolution) + 2 se(I_zz,free)."""
        return (abs(fiala - self.yaw_inertia) + abs(self.yaw_inertia_coarse - self.yaw_inertia) / 3.0
                + abs(self.yaw_inertia_half_knots - self.yaw_inertia) + 2.0 * self.yaw_inertia_std_error)

    def friction_model_error(self, fiala: float) -> float:
        """|mu_Fiala - peak of the free curve| + |peak, half knots - peak| (the curve's resolution:
        a knot can miss the top) + 2 se(peak): how far the Fiala curve puts mu from the largest force
        the run's data hold (a curve that bends otherwise, or one the run did not take to its peak,
        sets mu by (3)'s shape alone)."""
        return (abs(fiala - self.peak_friction) + abs(self.peak_friction_half_knots - self.peak_friction)
                + 2.0 * self.peak_friction_std_error)


def shape_free_fit(d: TireData, sel, v: VehicleParams) -> ShapeFreeFit | None:
    """Equations (1)-(2) in force form as in :func:`fit_tires`, each axle's force per tire
    F(alpha) = -sgn(alpha) f(|tan(alpha)|), f piecewise linear on :data:`SHAPE_FREE_KNOTS` knots:
    linear in f's knot values and I_zz, so one linear least squares. I_zz is determined because the
    forces the two equations give must each be a function of its axle's slip alone. Fitted three
    times (the knots, dr/dt over +-2 samples, every other knot: see :class:`ShapeFreeFit`). None
    when the samples cannot determine it."""
    fine = _shape_free_lstsq(d, sel, v, d.yaw_acc, SHAPE_FREE_KNOTS)
    coarse = _shape_free_lstsq(d, sel, v, d.yaw_acc_coarse, SHAPE_FREE_KNOTS)
    half = _shape_free_lstsq(d, sel, v, d.yaw_acc, SHAPE_FREE_KNOTS // 2)
    if fine is None or coarse is None or half is None:
        return None
    return ShapeFreeFit(fine[0], fine[1], coarse[0], half[0], fine[2], fine[3], half[2])


def _shape_free_lstsq(d: TireData, sel, v: VehicleParams, yaw_acc, knot_count: int):
    """(I_zz, se, peak |F| / Fz, its se) of one shape-free fit (:func:`shape_free_fit`); None when
    the samples cannot determine it."""
    m, a, b, wb = v.mass, v.cg_to_front_axle, v.cg_to_rear_axle, v.wheelbase
    cos_d = np.cos(d.delta[sel])
    hf, hr = (shape_free_basis(alpha, knot_count) for alpha in (d.alpha_f[sel], d.alpha_r[sel]))
    n, kf, kr = int(sel.sum()), hf.shape[1], hr.shape[1]
    if n < 4 * (kf + kr + 1):
        return None
    # rows: 2 F_f cos(delta) + 2 F_r = m a_y, and (2 a F_f cos(delta) - 2 b F_r - I_zz dr/dt) / wb = 0
    # (the yaw equation in N, as in _tire_residual)
    x = np.vstack([np.hstack([2.0 * cos_d[:, None] * hf, 2.0 * hr, np.zeros((n, 1))]),
                   np.hstack([2.0 * a / wb * cos_d[:, None] * hf, -2.0 * b / wb * hr,
                              -yaw_acc[sel][:, None] / wb])])
    rhs = np.concatenate([m * d.ay[sel], np.zeros(n)])
    if np.linalg.matrix_rank(x) < x.shape[1]:
        return None
    coef = np.linalg.lstsq(x, rhs, rcond=None)[0]
    r = rhs - x @ coef
    se = standard_errors(x, r, max(autocorrelation_factor(r[:n]), autocorrelation_factor(r[n:])))
    peaks = []
    for lo, hi, fz in ((0, kf, v.front_tire_load), (kf, kf + kr, v.rear_tire_load)):
        j = lo + int(np.argmax(coef[lo:hi]))
        peaks.append((float(coef[j] / fz), float(se[j] / fz)))
    peak, peak_se = max(peaks)
    return float(coef[-1]), float(se[-1]), peak, peak_se


@dataclass
class TireFit:
    front_stiffness: Estimate   # per tire, N/rad
    rear_stiffness: Estimate
    yaw_inertia: Estimate
    friction: Estimate
    mass: Estimate
    samples: int                # samples in the stiffness fit
    rms_residual: float         # N, lateral + yaw residual
    data: TireData | None = None
    linear: np.ndarray | None = None
    max_utilization: float = math.nan  # largest |F_axle| / Fz_axle the run used
    fit_friction: float = math.nan     # mu of the fitted curves (fitted along, or vehicle.*'s)
    model_checks: tuple[TireModelCheck, ...] = ()   # (front, rear); () when nothing was fitted
    shape_free: ShapeFreeFit | None = None          # None when nothing was fitted or it was not determined

    def estimates(self) -> list[Estimate]:
        return [self.front_stiffness, self.rear_stiffness, self.yaw_inertia, self.friction, self.mass]

    def warnings(self) -> list[str]:
        out = [c.warning() for c in self.model_checks if not c.fits]
        for c in self.model_checks:
            if not c.checked:
                why = (f"{c.samples} samples at small slip" if not math.isfinite(c.small_slip_std_error) else
                       f"the small-slip samples leave its slope at {c.small_slip_stiffness:.0f} +- "
                       f"{c.small_slip_std_error:.0f} N/rad")
                out.append(f"the {c.axle} tires' fit to the Fiala model is unchecked ({why}: the run held "
                           "too little of the curve's start): the stiffness uncertainty has no model-error "
                           "term")
        return out


def _tire_residual(x, d: TireData, sel, v: VehicleParams, names: Sequence[str], fixed: Mapping[str, float]):
    vals = dict(fixed)
    vals.update(zip(names, x))
    cf, cr, iz, mu = (vals["cf"], vals["cr"], vals["iz"], vals["mu"])
    m, a, b, wb = v.mass, v.cg_to_front_axle, v.cg_to_rear_axle, v.wheelbase
    ff = tire.lateral_force(d.alpha_f[sel], cf, mu, v.front_tire_load) * np.cos(d.delta[sel])
    fr = tire.lateral_force(d.alpha_r[sel], cr, mu, v.rear_tire_load)
    lat = m * d.ay[sel] - 2.0 * (ff + fr)
    yaw = (iz * d.yaw_acc[sel] - 2.0 * (a * ff - b * fr)) / wb
    return np.concatenate([lat, yaw])


def _least_squares(d, sel, v, names, x0, fixed):
    # scipy on use: its import takes ~0.8 s, which a node that never calls this should not pay
    from scipy.optimize import least_squares

    x0 = np.asarray(x0, dtype=float)
    scale = np.abs(x0)
    res = least_squares(lambda z: _tire_residual(z * scale, d, sel, v, names, fixed), np.ones_like(x0),
                        method="lm", x_scale=1.0)
    x = res.x * scale
    r = res.fun
    n = r.size // 2
    factor = max(autocorrelation_factor(r[:n]), autocorrelation_factor(r[n:]))
    se = standard_errors(res.jac / scale[None, :], r, factor)
    return x, se, r


@dataclass
class _Fit:
    x: dict          # name -> value
    se: dict         # name -> standard error
    split: dict      # name -> (even blocks, odd blocks)
    residual: np.ndarray

    def uncertainty(self, name: str) -> float:
        return _uncertainty(self.se[name], self.split[name])

    def relative(self, name: str) -> float:
        return self.uncertainty(name) / abs(self.x[name]) if self.x[name] else math.inf


def _fit(d: TireData, sel, v: VehicleParams, p: IdentifyParams, names: Sequence[str],
         fixed: Mapping[str, float]) -> _Fit:
    """Least squares of the two force equations over ``sel`` in ``names``, the others ``fixed``;
    with the split-half estimates."""
    x, se, r = _least_squares(d, sel, v, names, [fixed[k] for k in names], fixed)
    even, odd = block_masks(d.time, p.split_block_time)
    # a half too short to fit (a run shorter than two blocks) gives NaN: no split-half check, so
    # the figure's uncertainty is unknown (identify_data._terms)
    halves = [_least_squares(d, sel & h, v, names, x, fixed)[0] if int((sel & h).sum()) >= 2 * len(names)
              else np.full(len(names), np.nan) for h in (even, odd)]
    return _Fit(dict(zip(names, map(float, x))), dict(zip(names, map(float, se))),
                {k: (float(halves[0][i]), float(halves[1][i])) for i, k in enumerate(names)}, r)


def fit_tires(records: Sequence[Record], v: VehicleParams, p: IdentifyParams) -> TireFit:
    """Cornering stiffness per tire (front, rear), yaw inertia and friction of the single-track
    model from a_y, r, beta, delta (see the module docstring)."""
    d = tire_data(records, v, p)
    tol = p.max_relative_uncertainty
    mu0 = v.friction_coefficient
    nominal = {"cf": v.front_tire_stiffness, "cr": v.rear_tire_stiffness, "iz": v.yaw_inertia, "mu": mu0}
    mass = Estimate("mass", v.mass, "kg", math.nan, False,
                    "not identifiable from lateral data (every force scales with it): vehicle.mass taken as "
                    "known; the stiffness is relative to it")
    n_valid = int(d.valid.sum())
    if n_valid < 10:
        why = (f"{n_valid} samples at vx >= {p.min_speed:g} m/s and |a_x| <= "
               f"{p.max_longitudinal_acceleration:g} m/s^2: the run has nothing to fit")
        nan_est = [Estimate(n, math.nan, u, identifiable=False, reason=why) for n, u in
                   (("front_cornering_stiffness", "N/rad"), ("rear_cornering_stiffness", "N/rad"),
                    ("yaw_inertia", "kg m^2"), ("friction_coefficient", "-"))]
        return TireFit(*nan_est, mass, n_valid, math.nan, d, d.valid)
    # C_f, C_r, I_zz and mu together on every valid sample: mu is the bend of the Fiala curve
    names = ["cf", "cr", "iz", "mu"]
    sel = d.valid
    fit = _fit(d, sel, v, p, names, nominal)
    joint = fit.x["mu"] > 0.0 and fit.relative("mu") <= tol
    mu_bend = fit.x["mu"] if joint else math.nan
    if not joint:
        # no bend to see (the run stayed in the tires' linear range): mu of vehicle.*, the linear range
        names = ["cf", "cr", "iz"]
        sel = d.valid & (np.abs(d.ay) <= p.linear_region_share * mu0 * v.gravity)
        if int(sel.sum()) < 10:
            sel = d.valid
        fit = _fit(d, sel, v, p, names, nominal)
    free = shape_free_fit(d, sel, v)
    iz_split, iz_se = fit.split["iz"], fit.se["iz"]
    iz_model = free.yaw_inertia_model_error(fit.x["iz"]) if free else math.nan
    iz_u = _uncertainty(iz_se, iz_split, iz_model)
    iz_ok = iz_u <= tol * abs(fit.x["iz"])
    if iz_ok:
        iz_why = f"dr/dt excited enough: uncertainty {iz_u:.3g} <= {tol:g} x value"
    elif math.isfinite(iz_model) and iz_u == iz_model:
        iz_why = (f"uncertainty {iz_u:.3g} kg m^2 > {tol:g} x value (model error): without the Fiala "
                  "shape the run does not determine I_zz (with tire curves of no assumed shape "
                  f"{free.yaw_inertia:.0f}, {free.yaw_inertia_half_knots:.0f} with half the knots, s.e. "
                  f"{free.yaw_inertia_std_error:.0f}); the stiffness is fitted with vehicle.yaw_inertia "
                  f"{v.yaw_inertia:g}")
    else:
        iz_why = (f"uncertainty {iz_u:.3g} kg m^2 > {tol:g} x value: dr/dt not excited enough; the "
                  f"stiffness is fitted with vehicle.yaw_inertia {v.yaw_inertia:g}")
    yaw = Estimate("yaw_inertia", fit.x["iz"], "kg m^2", iz_u, iz_ok, iz_why, iz_se, iz_split,
                   model_error=iz_model)
    if not iz_ok:
        names.remove("iz")
        fit = _fit(d, sel, v, p, names, nominal)
        if "mu" in names:
            mu_bend = fit.x["mu"]
    n_fit = int(sel.sum())
    how = (f"{n_fit} samples, mu fitted along ({mu_bend:.3g})" if "mu" in names else
           f"{n_fit} samples of the linear range (|a_y| <= {p.linear_region_share:g} mu g), mu of vehicle.* "
           f"{mu0:g}: the run showed no bend of the tire curve")

    checks = check_tire_model(d, sel, v, p, fit, fit.x.get("mu", mu0))

    def stiff(name, key, check):
        model = check.model_error
        u = _uncertainty(fit.se[key], fit.split[key], model)
        ok = u <= tol * abs(fit.x[key])
        if ok:
            why = how
        elif not all(map(math.isfinite, fit.split[key])):
            why = (f"no split-half check: the fit's samples do not fill an even and an odd "
                   f"{p.split_block_time:g} s block (identify.split_block_time): the uncertainty is "
                   "unknown")
        elif math.isfinite(model) and u == model:
            why = (f"uncertainty {u:.3g} N/rad > {tol:g} x value: the tires do not fit the Fiala model "
                   f"(its stiffness and the small-slip slope {check.small_slip_stiffness:.0f} differ)")
        else:
            why = (f"uncertainty {u:.3g} N/rad > {tol:g} x value: the run did not corner enough, "
                   "or the front and rear slip stayed in a fixed ratio (steady cornering only)")
        return Estimate(name, fit.x[key], "N/rad", u, ok, why, fit.se[key], fit.split[key], model_error=model)

    front = stiff("front_cornering_stiffness", "cf", checks[0])
    rear = stiff("rear_cornering_stiffness", "cr", checks[1])
    # friction: identified only where the run reached it (an axle at friction_min_utilization of mu Fz)
    iz = fit.x.get("iz", v.yaw_inertia)
    ff, fr = single_track_forces(v, d.ay, d.yaw_acc, iz)
    use = np.maximum(np.abs(ff[d.valid]) / v.front_tire_load, np.abs(fr[d.valid]) / v.rear_tire_load)
    max_use = float(use.max())
    reached = max_use / mu_bend if math.isfinite(mu_bend) and mu_bend > 0 else 0.0
    if "mu" in names and reached >= p.friction_min_utilization:
        mu_model = free.friction_model_error(mu_bend) if free else math.nan
        u = _uncertainty(fit.se["mu"], fit.split["mu"], mu_model)
        mu_ok = u <= tol * mu_bend
        why = f"an axle used {reached:.0%} of the fitted mu Fz"
        if not mu_ok:
            why += (f", but uncertainty {u:.3g} > {tol:g} x value (model error): the peak of a tire curve "
                    f"of no assumed shape is {free.peak_friction:.3g} Fz "
                    f"({free.peak_friction_half_knots:.3g} with half the knots)"
                    if math.isfinite(mu_model) and u == mu_model
                    else f", but uncertainty {u:.3g} > {tol:g} x value")
        friction = Estimate("friction_coefficient", mu_bend, "-", u, mu_ok, why, fit.se["mu"],
                            fit.split["mu"], model_error=mu_model)
    else:
        bend = f"the curve's bend says mu ~ {mu_bend:.2f}, " if math.isfinite(mu_bend) else ""
        friction = Estimate("friction_coefficient", max_use, "-", math.nan, False,
                            f"not reached: the run used at most {max_use:.2f} of Fz at an axle ({bend}"
                            f"{reached:.0%} of it < {p.friction_min_utilization:g}); mu is at least that",
                            lower_bound=True)
    rms = float(np.sqrt(np.mean(fit.residual ** 2)))
    return TireFit(front, rear, yaw, friction, mass, n_fit, rms, d, sel, max_use, fit.x.get("mu", mu0),
                   checks, free)
