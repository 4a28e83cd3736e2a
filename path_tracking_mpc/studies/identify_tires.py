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
zero slip whatever the tire. |C - c1| + 2 se(c1) is the stiffness's model-error term; when
|C - c1| is both beyond the noise (2 x their combined standard error) and more than
``identify.model_error_warning`` of C, the report warns that the tires do not fit the model.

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
    yaw_acc: np.ndarray      # dr/dt (rad/s^2)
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
        ux = np.maximum(vx, 1e-3)
        af = np.arctan((vy + v.cg_to_front_axle * r) / ux) - delta
        ar = np.arctan((vy - v.cg_to_rear_axle * r) / ux)
        valid = (rec.vx >= p.min_speed) & (np.abs(rec.ax) <= p.max_longitudinal_acceleration)
        valid[[0, -1]] = False  # central differences
        parts.append((rec.time, ay, rdot, af, ar, delta, valid))
    cols = [np.concatenate([x[i] for x in parts]) for i in range(7)]
    return TireData(*cols)


def single_track_forces(v: VehicleParams, ay, yaw_acc, yaw_inertia: float):
    """(front, rear) lateral force per tire from m a_y = F_f,axle + F_r,axle and
    I_zz dr/dt = a F_f,axle - b F_r,axle (the measured forces of the regression)."""
    m, a, b, wb = v.mass, v.cg_to_front_axle, v.cg_to_rear_axle, v.wheelbase
    ff = (b * m * ay + yaw_inertia * yaw_acc) / wb / 2.0
    fr = (a * m * ay - yaw_inertia * yaw_acc) / wb / 2.0
    return ff, fr


@dataclass
class TireModelCheck:
    """One axle's Fiala stiffness against the zero-slip slope c1 of a curve of no assumed shape
    (see the module docstring); per tire, N/rad. NaN where the run had too few small-slip samples."""

    axle: str
    fiala_stiffness: float
    fiala_std_error: float
    small_slip_stiffness: float
    small_slip_std_error: float
    samples: int
    fiala_rms: float             # N per tire, the Fiala curve on those samples ...
    general_rms: float           # ... and the general curve
    warning_share: float         # identify.model_error_warning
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
    def fits(self) -> bool:
        """False when the gap is beyond the noise and beyond ``warning_share`` of C (unchecked: True)."""
        noise = 2.0 * math.hypot(self.fiala_std_error, self.small_slip_std_error)
        material = self.gap > self.warning_share * abs(self.fiala_stiffness)
        return not (self.checked and self.gap > noise and material)

    def as_dict(self) -> dict:
        return {"fiala_stiffness": self.fiala_stiffness, "fiala_std_error": self.fiala_std_error,
                "small_slip_stiffness": self.small_slip_stiffness,
                "small_slip_std_error": self.small_slip_std_error, "samples": self.samples,
                "fiala_rms_n": self.fiala_rms, "general_rms_n": self.general_rms, "checked": self.checked,
                "fits": self.fits}

    def warning(self) -> str:
        gap = self.gap / abs(self.fiala_stiffness)
        return (f"the {self.axle} tires do not fit the Fiala model: the fit's stiffness "
                f"{self.fiala_stiffness:.0f} N/rad, the small-slip slope of a general curve "
                f"{self.small_slip_stiffness:.0f} +- {self.small_slip_std_error:.0f} ({gap:.0%} apart; RMS "
                f"{self.fiala_rms:.0f} N against {self.general_rms:.0f} N on {self.samples} samples): "
                "the stiffness uncertainty includes the gap; mu and I_zz rest on the Fiala curve too")


def check_tire_model(d: TireData, sel, v: VehicleParams, p: IdentifyParams, fit: _Fit,
                     mu: float) -> tuple[TireModelCheck, TireModelCheck]:
    """(front, rear) :class:`TireModelCheck` of ``fit`` (on the samples ``sel``, with mu ``mu``)."""
    iz = fit.x.get("iz", v.yaw_inertia)
    ff, fr = single_track_forces(v, d.ay, d.yaw_acc, iz)
    out = []
    for axle, key, alpha, force, fz in (("front", "cf", d.alpha_f, ff / np.cos(d.delta), v.front_tire_load),
                                        ("rear", "cr", d.alpha_r, fr, v.rear_tire_load)):
        c, c_se = fit.x[key], fit.se[key]
        small = sel & (np.abs(force) <= p.linear_region_share * mu * fz)
        n = int(small.sum())
        t = np.tan(alpha[small])
        x = -np.column_stack([t, np.abs(t) * t, t ** 3])
        if n < 10 or np.linalg.matrix_rank(x) < 3:
            out.append(TireModelCheck(axle, c, c_se, math.nan, math.nan, n, math.nan, math.nan,
                                      p.model_error_warning, p.max_relative_uncertainty))
            continue
        coef = np.linalg.lstsq(x, force[small], rcond=None)[0]
        general = force[small] - x @ coef
        fiala = force[small] - tire.lateral_force(alpha[small], c, mu, fz)
        out.append(TireModelCheck(axle, c, c_se, float(coef[0]), float(standard_errors(x, general)[0]), n,
                                  float(np.sqrt(np.mean(fiala ** 2))), float(np.sqrt(np.mean(general ** 2))),
                                  p.model_error_warning, p.max_relative_uncertainty))
    return out[0], out[1]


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
    iz_u, iz_split, iz_se = fit.uncertainty("iz"), fit.split["iz"], fit.se["iz"]
    iz_ok = fit.relative("iz") <= tol
    yaw = Estimate("yaw_inertia", fit.x["iz"], "kg m^2", iz_u, iz_ok,
                   f"dr/dt excited enough: uncertainty {iz_u:.3g} <= {tol:g} x value" if iz_ok else
                   f"uncertainty {iz_u:.3g} kg m^2 > {tol:g} x value: dr/dt not excited enough; the "
                   f"stiffness is fitted with vehicle.yaw_inertia {v.yaw_inertia:g}", iz_se, iz_split)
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
        u = fit.uncertainty("mu")
        friction = Estimate("friction_coefficient", mu_bend, "-", u, True,
                            f"an axle used {reached:.0%} of the fitted mu Fz", fit.se["mu"], fit.split["mu"])
    else:
        bend = f"the curve's bend says mu ~ {mu_bend:.2f}, " if math.isfinite(mu_bend) else ""
        friction = Estimate("friction_coefficient", max_use, "-", math.nan, False,
                            f"not reached: the run used at most {max_use:.2f} of Fz at an axle ({bend}"
                            f"{reached:.0%} of it < {p.friction_min_utilization:g}); mu is at least that",
                            lower_bound=True)
    rms = float(np.sqrt(np.mean(fit.residual ** 2)))
    return TireFit(front, rear, yaw, friction, mass, n_fit, rms, d, sel, max_use, fit.x.get("mu", mu0),
                   checks)
