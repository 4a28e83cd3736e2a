"""The steering actuator of ``ptmpc identify``: dead time, lag and rate limit.

**Actuator** (:func:`fit_actuator`). The model of the plant's actuator (and of a typical EPS
position loop): the commanded angle, held over each control period, delayed by a dead time T_d,
then a first-order lag tau whose rate is clipped to R::

    d delta / dt = clip((delta_c(t - T_d) - delta) / tau, -R, R)

With the target constant between two instants this has a closed form (at the rate limit until
``|target - delta| = R tau``, then exponential), so :func:`simulate_actuator` is exact and runs
thousands of candidate actuators at once, as numpy vectors. The fit minimizes the squared
difference between the simulated and the measured angle at the measurement stamps: a grid over
(T_d, tau, R) (``identify.grid_points`` per axis, R log-spaced), then ``identify.refine_iterations``
grids of 5 x 5 x 5 around the best point, each of half the spacing. The rate limit is
identifiable only if the fitted actuator spent ``identify.min_rate_limited_time`` at its rate
limit: otherwise the commands never asked for more than the actuator's rate, the cost is flat in
R, and the fit is redone without a rate limit (R at the top of its range) and reports the fastest
rate the steering moved at as a lower bound. ``mpc.input_delay`` is written as tau + T_d (the MPC
predicts its state over this delay).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from ..config import (
    IdentifyParams,
)
from .identify_data import Estimate, Record, _covariance, _uncertainty, block_masks

#: refinement grids have this many points per axis (around the best point, half the spacing each)
REFINE_POINTS = 5


_KERNEL: list = []   # the compiled actuator loop once built ([None]: numba is not importable)


def compiled_kernel():
    """The numba-compiled actuator loop (the package's "fast" extra), built on first use (so that
    importing this module, as every ``ptmpc`` command does, stays cheap); None without numba."""
    if not _KERNEL:
        try:
            from numba import njit  # optional (extra "fast"): without numba the plain-Python loop runs
        except ImportError:  # pragma: no cover - depends on the environment
            _KERNEL.append(None)
        else:
            _KERNEL.append(njit(cache=True, nogil=True)(_simulate_compiled_py))
    return _KERNEL[0]


def _lag_step(x, u, h, tau, rate):
    """Exact solution of d x/dt = clip((u - x) / tau, -rate, rate) over ``h`` with u constant:
    (x at the end, time spent at the rate limit). Broadcasts over candidates; tau = 0 is a pure
    rate limiter, h may be 0."""
    e = u - x
    ae = np.abs(e)
    t_limit = np.maximum(ae - rate * tau, 0.0) / rate       # time until |u - x| = rate tau
    dt_r = np.minimum(h, t_limit)
    x1 = x + np.sign(e) * rate * dt_r
    h2 = h - dt_r
    with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
        decay = np.where(tau > 0.0, np.exp(-h2 / np.where(tau > 0.0, tau, 1.0)), (h2 <= 0.0).astype(float))
    return u - (u - x1) * decay, dt_r


def simulate_actuator(record_or_time, command=None, initial: float | None = None, *, dead_time, time_constant,
                      rate_limit, sample_time: float | None = None,
                      compiled: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """The actuator model at the measurement stamps, for one or many candidates at once.

    ``command[j]`` is held from stamp j to stamp j + 1; the target is the command ``dead_time``
    earlier (the initial angle before the first command). ``dead_time``, ``time_constant`` and
    ``rate_limit`` broadcast to a vector of C candidates. Returns (angles of shape (C, N),
    seconds each candidate spent at its rate limit, shape (C,)); ``angles[:, 0] = initial``.
    ``compiled``: the numba loop where numba is importable (:func:`compiled_kernel`), else (or
    False) the numpy one; both are the same closed form and agree to rounding."""
    if isinstance(record_or_time, Record):
        rec = record_or_time
        time, command, initial, sample_time = rec.time, rec.command, rec.steering[0], rec.sample_time
    else:
        time = np.asarray(record_or_time, dtype=float)
    command = np.asarray(command, dtype=float)
    ts = float(sample_time) if sample_time is not None else float(np.median(np.diff(time)))
    td, tau, rate = np.broadcast_arrays(np.atleast_1d(np.asarray(dead_time, dtype=float)),
                                        np.atleast_1d(np.asarray(time_constant, dtype=float)),
                                        np.atleast_1d(np.asarray(rate_limit, dtype=float)))
    td, tau, rate = (np.array(a, dtype=float) for a in (td, tau, rate))
    n = time.size
    c = td.size
    m = np.floor(td / ts + 1e-9).astype(int)
    phi = np.clip(td - m * ts, 0.0, ts)
    pad = int(m.max()) + 2
    padded = np.concatenate([np.full(pad, float(initial)), command])
    idx0 = pad - m - 1          # index into padded of c[j - m - 1] at j = 0
    out = np.empty((c, n))
    limited = np.zeros(c)
    rest = ts - phi
    kernel = compiled_kernel() if compiled else None
    if kernel is not None:
        kernel(padded, idx0.astype(np.int64), phi, rest, tau, rate, float(initial), out, limited)
        return out, limited
    x = np.full(c, float(initial))
    out[:, 0] = x
    for j in range(n - 1):
        u1 = padded[idx0 + j]
        u2 = padded[idx0 + j + 1]
        x, d1 = _lag_step(x, u1, phi, tau, rate)
        x, d2 = _lag_step(x, u2, rest, tau, rate)
        limited += d1 + d2
        out[:, j + 1] = x
    return out, limited


def _simulate_compiled_py(padded, idx0, phi, rest, tau, rate, initial, out, limited):  # pragma: no cover
    """The closed form of :func:`_lag_step`, one candidate and one sub-interval at a time (compiled)."""
    n_cand, n = out.shape
    for c in range(n_cand):
        x = initial
        lim = 0.0
        out[c, 0] = x
        t = tau[c]
        r = rate[c]
        band = r * t
        for j in range(n - 1):
            for sub in range(2):
                if sub == 0:
                    u = padded[idx0[c] + j]
                    h = phi[c]
                else:
                    u = padded[idx0[c] + j + 1]
                    h = rest[c]
                if h <= 0.0:
                    continue
                e = u - x
                ae = abs(e)
                t_limit = (ae - band) / r if ae > band else 0.0
                if t_limit >= h:
                    x += math.copysign(r * h, e)
                    lim += h
                    continue
                if t_limit > 0.0:
                    x += math.copysign(r * t_limit, e)
                    lim += t_limit
                h2 = h - t_limit
                x = u - (u - x) * math.exp(-h2 / t) if t > 0.0 else u
            out[c, j + 1] = x
        limited[c] = lim


@dataclass
class ActuatorFit:
    dead_time: Estimate
    time_constant: Estimate
    rate_limit: Estimate
    input_delay: Estimate
    rms_error: float                 # rad, model vs measured angle
    rate_limited_time: float         # s the fitted actuator was at its rate limit
    max_measured_rate: float         # rad/s, fastest the measured angle moved between two samples
    model: list[np.ndarray] = field(default_factory=list)   # fitted angle per record

    def estimates(self) -> list[Estimate]:
        return [self.dead_time, self.time_constant, self.rate_limit, self.input_delay]


def _actuator_costs(records, masks, td, tau, rate):
    """SSE over the masked samples of every record, and the rate-limited time, per candidate."""
    sse = np.zeros(np.broadcast(np.atleast_1d(td), np.atleast_1d(tau), np.atleast_1d(rate)).size)
    limited = np.zeros_like(sse)
    for rec, mask in zip(records, masks):
        sim, lim = simulate_actuator(rec, dead_time=td, time_constant=tau, rate_limit=rate)
        err = (sim - rec.steering[None, :])[:, mask]
        sse += np.einsum("ij,ij->i", err, err)
        limited += lim
    return sse, limited


def _grid_search(records, masks, p: IdentifyParams, rate_free: bool, start=None):
    """(dead time, lag, rate) minimizing the SSE: a grid, then zoomed grids (log scale in R).
    ``start``: skip the first grid and zoom around this point with the first grid's spacing."""
    lo_r, hi_r = (math.log(v) for v in p.rate_limit_bounds)
    bounds = np.array([[0.0, p.max_dead_time], [0.0, p.max_time_constant], [lo_r, hi_r]])
    g = p.grid_points
    spacing = (bounds[:, 1] - bounds[:, 0]) / (g - 1)
    if not rate_free:
        bounds[2] = [hi_r, hi_r]
        spacing[2] = 0.0

    def evaluate(axes):
        mesh = np.meshgrid(*axes, indexing="ij")
        flat = [a.ravel() for a in mesh]
        sse, _ = _actuator_costs(records, masks, flat[0], flat[1], np.exp(flat[2]))
        i = int(np.argmin(sse))
        return np.array([flat[0][i], flat[1][i], flat[2][i]])

    if start is None:
        axes = [np.linspace(lo, hi, g) if hi > lo else np.array([lo]) for lo, hi in bounds]
        best = evaluate(axes)
    else:
        best = np.array([start[0], start[1], math.log(start[2]) if rate_free else hi_r])
    for _ in range(p.refine_iterations):
        axes = []
        for k in range(3):
            if spacing[k] == 0.0:
                axes.append(np.array([best[k]]))
                continue
            a = best[k] + spacing[k] * np.linspace(-1.0, 1.0, REFINE_POINTS)
            axes.append(np.unique(np.clip(a, bounds[k, 0], bounds[k, 1])))
        best = evaluate(axes)
        spacing = spacing / 2.0
    return float(best[0]), float(best[1]), float(math.exp(best[2]))


def _actuator_jacobian(records, masks, theta, rate_free: bool):
    """Residuals at theta = (T_d, tau, R) and their finite-difference Jacobian (central, all
    perturbed candidates simulated in one batch); columns of the free parameters only."""
    td, tau, rate = theta
    steps = [max(1e-4, 1e-3 * td), max(1e-4, 1e-3 * tau), 1e-3 * rate]
    npar = 3 if rate_free else 2
    cand = [list(theta)]
    for k in range(npar):
        for s in (+1.0, -1.0):
            c = list(theta)
            c[k] = c[k] + s * steps[k]
            if k < 2:
                c[k] = max(c[k], 0.0)
            cand.append(c)
    cand = np.array(cand)
    res = []
    for rec, mask in zip(records, masks):
        sim, _ = simulate_actuator(rec, dead_time=cand[:, 0], time_constant=cand[:, 1], rate_limit=cand[:, 2])
        res.append((sim - rec.steering[None, :])[:, mask])
    res = np.concatenate(res, axis=1)
    jac = np.empty((res.shape[1], npar))
    for k in range(npar):
        dp = cand[1 + 2 * k, k] - cand[2 + 2 * k, k]
        jac[:, k] = (res[1 + 2 * k] - res[2 + 2 * k]) / dp
    return res[0], jac


def fit_actuator(records: Sequence[Record], p: IdentifyParams) -> ActuatorFit:
    """Dead time, lag and rate limit of the steering from commanded vs measured angle (see the
    module docstring); each with its uncertainty and whether it is identifiable."""
    records = [r for r in records]
    full = [np.ones(r.time.size, dtype=bool) for r in records]
    for mask in full:
        mask[0] = False   # the initial angle is the model's start, not a datum
    theta = _grid_search(records, full, p, rate_free=True)
    _, limited = _actuator_costs(records, full, *theta)
    rate_free = float(limited[0]) >= p.min_rate_limited_time
    max_rate = max(float(np.max(np.abs(np.diff(r.steering)) / r.sample_time)) for r in records)
    if not rate_free:
        theta = _grid_search(records, full, p, rate_free=False)
    residual, jac = _actuator_jacobian(records, full, theta, rate_free)
    cov = _covariance(jac, residual)
    se = np.sqrt(np.clip(np.diag(cov), 0.0, np.inf))
    se_delay = math.sqrt(max(cov[0, 0] + cov[1, 1] + 2.0 * cov[0, 1], 0.0))
    # split halves: even and odd blocks, zoomed from the full fit
    splits = []
    for half in range(2):
        masks = [block_masks(r.time, p.split_block_time)[half] & f for r, f in zip(records, full)]
        splits.append(_grid_search(records, masks, p, rate_free, start=theta))
    td, tau, rate = theta
    delay = td + tau
    tol = p.max_relative_uncertainty
    # dead time and lag are judged against their sum (a 0 s dead time can be identified as 0),
    # and that against one control period at least (the resolution of mpc.input_delay)
    delay_scale = max(delay, min(r.sample_time for r in records))

    def est(name, value, k, unit, scale):
        split = (splits[0][k], splits[1][k])
        u = _uncertainty(float(se[k]), split)
        ok = u <= tol * scale
        why = (f"uncertainty {u:.3g} {unit} <= {tol:g} x {scale:.3g}" if ok
               else f"uncertainty {u:.3g} {unit} > {tol:g} x {scale:.3g}: not determined by this run")
        return Estimate(name, value, unit, u, ok, why, float(se[k]), split)

    dead = est("steering_dead_time", td, 0, "s", delay_scale)
    lag = est("steering_time_constant", tau, 1, "s", delay_scale)
    split_delay = (splits[0][0] + splits[0][1], splits[1][0] + splits[1][1])
    u_delay = _uncertainty(se_delay, split_delay)
    ok_delay = u_delay <= tol * delay_scale
    delay_est = Estimate("input_delay", delay, "s", u_delay, ok_delay,
                         "lag + dead time" + ("" if ok_delay else f": uncertainty {u_delay:.3g} s too large"),
                         se_delay, split_delay)
    if rate_free:
        rate_est = est("steering_rate_limit", rate, 2, "rad/s", rate)
        rate_est.reason = f"at the rate limit {float(limited[0]):.2f} s; " + rate_est.reason
    else:
        rate_est = Estimate("steering_rate_limit", max_rate, "rad/s", math.nan, False,
                            f"the fitted actuator was at a rate limit for {float(limited[0]):.2f} s "
                            f"(< {p.min_rate_limited_time:g} s): the commands never asked for more than the "
                            f"steering's rate; it moved at up to {max_rate:.3g} rad/s, so the limit is at "
                            "least that", lower_bound=True)
    models = [simulate_actuator(r, dead_time=td, time_constant=tau, rate_limit=rate)[0][0] for r in records]
    err = np.concatenate([(mdl - r.steering)[f] for mdl, r, f in zip(models, records, full)])
    return ActuatorFit(dead, lag, rate_est, delay_est, float(np.sqrt(np.mean(err * err))),
                       float(_actuator_costs(records, full, td, tau, rate)[1][0]), max_rate, models)
