"""``ptmpc identify``: a car's steering actuator and tires from its own recorded run.

ROS-free: every estimator works on numpy arrays (a :class:`Record` per run: the measurement
stamps, the commanded and the measured road-wheel angle, vx, vy, r, a_y), so the same code reads
a bag (:func:`record_from_bag`) or an in-process run (:func:`record_from_run`). Every figure is
an :class:`Estimate`: a value, an uncertainty, an ``identifiable`` flag and the reason.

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

The mass is not identifiable from lateral data: every force scales with it, so the stiffness
found is the one relative to ``vehicle.mass``. Friction counts as identified only if an axle
used ``identify.friction_min_utilization`` of the fitted mu Fz (the run reached it); otherwise the
fitted mu is only the bend of the curve, which the double-track plant's load transfer and
degressive stiffness also bend (it came out 0.83 for a true 0.95 on the excitation), and the
report gives the largest |F_axle| / Fz_axle the run used, a lower bound.

**Uncertainty.** For each figure the larger of (a) the standard error of the least-squares fit,
sigma^2 (J^T J)^-1, inflated by (1 + rho) / (1 - rho) for the lag-1 autocorrelation rho of the
residuals (a time series is not independent samples), and (b) half the difference between the
estimates of two disjoint halves of the data (even and odd blocks of ``identify.split_block_time``
seconds): model error that the standard error does not see shows up as disagreement. A figure is
identifiable (and written to the overlay) only if this uncertainty is at most
``identify.max_relative_uncertainty`` of its value (dead time, lag and their sum: of the sum, or
of one control period if the sum is shorter, so that a 0 s dead time can be identified as 0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from . import json_out, tire
from .config import ConfigError, IdentifyParams, VehicleParams, as_params, to_param_file_text, validate_params

#: refinement grids have this many points per axis (around the best point, half the spacing each)
REFINE_POINTS = 5

_KERNEL: list = []   # the compiled actuator loop once built ([None]: numba is not importable)


def compiled_kernel():
    """The numba-compiled actuator loop (the package's "fast" extra), built on first use (so that
    importing this module, as every ``ptmpc`` command does, stays cheap); None without numba."""
    if not _KERNEL:
        try:
            from numba import njit
        except ImportError:  # pragma: no cover - depends on the environment
            _KERNEL.append(None)
        else:
            _KERNEL.append(njit(cache=True, nogil=True)(_simulate_compiled_py))
    return _KERNEL[0]


# --- data ---------------------------------------------------------------------------------------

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
    """A Record of an in-process run (:class:`~path_tracking_mpc.runner.RunResult`'s
    measurements and commands, matched by stamp)."""
    by_stamp = {c.stamp_ns: c.steering_angle for c in commands}
    return Record(time=np.array([m.time for m in measurements]),
                  command=np.array([by_stamp.get(m.stamp_ns, np.nan) for m in measurements]),
                  steering=np.array([m.steering_angle for m in measurements]),
                  vx=np.array([m.vx for m in measurements]), vy=np.array([m.vy for m in measurements]),
                  yaw_rate=np.array([m.yaw_rate for m in measurements]),
                  ay=np.array([m.ay for m in measurements]), ax=np.array([m.ax for m in measurements]),
                  name=name)


def commands_from_bag(bag_dir) -> dict[int, float]:
    """stamp -> commanded road-wheel angle, from /control/command (the first message per stamp;
    rows that do not decode are skipped)."""
    from . import ros_io
    from .analysis import first_per_stamp

    def decode(msg):
        try:
            stamp, steer, _, _ = ros_io.command_from_msg(msg)
        except ValueError:
            return None
        return (stamp, steer) if math.isfinite(steer) else None

    return first_per_stamp(bag_dir, ros_io.TOPIC_COMMAND, decode)


def record_from_bag(bag_dir, params=None) -> Record:
    """The Record of a bag: the measurements (:func:`~path_tracking_mpc.analysis.measurements_from_bag`)
    and the commanded steering per stamp."""
    from .analysis import measurements_from_bag, params_from_bag

    bag_dir = _bag_dir(bag_dir)
    params = params if params is not None else params_from_bag(bag_dir)
    ms = measurements_from_bag(bag_dir, params["mpc.sample_time"])
    if not ms:
        raise ConfigError(f"{bag_dir}: no complete measurement (odometry + imu + steering) in the bag")
    cmd = commands_from_bag(bag_dir)
    if not cmd:
        raise ConfigError(f"{bag_dir}: no /control/command in the bag: the actuator fit needs the "
                          "commanded angle")
    return Record(time=np.array([m.time for m in ms]),
                  command=np.array([cmd.get(m.stamp_ns, np.nan) for m in ms]),
                  steering=np.array([m.steering_angle for m in ms]), vx=np.array([m.vx for m in ms]),
                  vy=np.array([m.vy for m in ms]), yaw_rate=np.array([m.yaw_rate for m in ms]),
                  ay=np.array([m.ay for m in ms]), ax=np.array([m.ax for m in ms]), name=str(bag_dir))


def _bag_dir(path) -> Path:
    """A bag directory, or a launcher run directory holding ``bag/``."""
    p = Path(path)
    if not (p / "metadata.yaml").is_file() and (p / "bag").is_dir():
        return p / "bag"
    return p


def block_masks(time: np.ndarray, block: float) -> tuple[np.ndarray, np.ndarray]:
    """(even, odd) masks: samples in even and in odd blocks of ``block`` seconds from the start."""
    k = np.floor((time - time[0]) / block).astype(int)
    return k % 2 == 0, k % 2 == 1


# --- estimates ----------------------------------------------------------------------------------

@dataclass
class Estimate:
    """One identified figure. ``uncertainty`` is max(std error, |split A - split B| / 2) (NaN
    where not computed); ``identifiable`` says whether it may be used, ``reason`` why (not).
    ``lower_bound``: not identifiable, and ``value`` is only what the run showed it to be at least."""

    name: str
    value: float
    unit: str
    uncertainty: float = math.nan
    identifiable: bool = False
    reason: str = ""
    std_error: float = math.nan
    split: tuple[float, float] | None = None
    lower_bound: bool = False

    def __post_init__(self):
        self.identifiable = bool(self.identifiable)
        self.value = float(self.value)

    @property
    def relative_uncertainty(self) -> float:
        return abs(self.uncertainty / self.value) if self.value else math.inf

    def as_dict(self) -> dict:
        return {"value": self.value, "unit": self.unit, "uncertainty": self.uncertainty,
                "relative_uncertainty": self.relative_uncertainty, "identifiable": self.identifiable,
                "reason": self.reason, "std_error": self.std_error,
                "split": list(self.split) if self.split is not None else None,
                "lower_bound": self.lower_bound}


def _uncertainty(std_error: float, split: tuple[float, float] | None) -> float:
    half = abs(split[0] - split[1]) / 2.0 if split is not None else 0.0
    return max(std_error, half) if math.isfinite(std_error) else std_error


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


# --- actuator -----------------------------------------------------------------------------------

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


# --- tires --------------------------------------------------------------------------------------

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

    def estimates(self) -> list[Estimate]:
        return [self.front_stiffness, self.rear_stiffness, self.yaw_inertia, self.friction, self.mass]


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
    halves = [_least_squares(d, sel & h, v, names, x, fixed)[0] for h in (even, odd)]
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

    def stiff(name, key):
        u = fit.uncertainty(key)
        ok = u <= tol * abs(fit.x[key])
        why = how if ok else (f"uncertainty {u:.3g} N/rad > {tol:g} x value: the run did not corner enough, "
                              "or the front and rear slip stayed in a fixed ratio (steady cornering only)")
        return Estimate(name, fit.x[key], "N/rad", u, ok, why, fit.se[key], fit.split[key])

    front, rear = stiff("front_cornering_stiffness", "cf"), stiff("rear_cornering_stiffness", "cr")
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
    return TireFit(front, rear, yaw, friction, mass, n_fit, rms, d, sel, max_use, fit.x.get("mu", mu0))


# --- the whole identification -------------------------------------------------------------------

@dataclass
class Identification:
    actuator: ActuatorFit
    tires: TireFit
    params: Any                  # the run's parameters (Params)
    records: list = field(default_factory=list)
    truth: dict | None = None    # the simulated plant's car, when the runs came from the simulator

    def estimates(self) -> list[Estimate]:
        return self.actuator.estimates() + self.tires.estimates()

    def as_dict(self) -> dict:
        def row(e):
            d = e.as_dict()
            if self.truth is not None:
                d["truth"] = self.truth.get(e.name)
            return d

        return {"estimates": {e.name: row(e) for e in self.estimates()},
                "actuator_rms_error_rad": self.actuator.rms_error,
                "rate_limited_time_s": self.actuator.rate_limited_time,
                "tire_fit_samples": self.tires.samples, "tire_rms_residual_n": self.tires.rms_residual,
                "overlay": overlay(self)}


def plant_truth(params) -> dict:
    """What the simulator's car really is (``plant.*``, and ``vehicle.*`` x the truth scales), under
    the names of the estimates (stiffness per tire)."""
    p = as_params(params)
    true = p.plant.true_vehicle(p.vehicle)
    return {"steering_dead_time": p.plant.steering_dead_time,
            "steering_time_constant": p.plant.steering_time_constant,
            "steering_rate_limit": p.plant.steering_rate_limit,
            "input_delay": p.plant.steering_dead_time + p.plant.steering_time_constant,
            "front_cornering_stiffness": true.front_tire_stiffness,
            "rear_cornering_stiffness": true.rear_tire_stiffness,
            "yaw_inertia": true.yaw_inertia, "friction_coefficient": true.friction_coefficient,
            "mass": true.mass}


def identify(records: Sequence[Record], params, truth: bool = False) -> Identification:
    """Actuator and tire fits of ``records`` with the run's ``params`` (``vehicle.*`` and
    ``identify.*``); ``truth``: attach :func:`plant_truth` (the runs came from the simulator)."""
    p = as_params(params)
    records = list(records)
    act = fit_actuator(records, p.identify)
    tires = fit_tires(records, p.vehicle, p.identify)
    return Identification(act, tires, p, records, plant_truth(p) if truth else None)


def _per_convention(v: VehicleParams, per_tire: float) -> float:
    return 2.0 * per_tire if v.cornering_stiffness_convention == "per_axle" else per_tire


def overlay(ident: Identification) -> dict[str, Any]:
    """The ``--params`` overlay: the identifiable figures as parameters, the stiffness in the
    convention of the run's parameters (written along: ``vehicle.cornering_stiffness_convention``)."""
    v = ident.params.vehicle
    act, t = ident.actuator, ident.tires
    out: dict[str, Any] = {}
    if act.input_delay.identifiable:
        out["mpc.input_delay"] = round(act.input_delay.value, 4)
    if act.rate_limit.identifiable:
        out["mpc.steering_rate_limit"] = round(act.rate_limit.value, 4)
    if t.front_stiffness.identifiable and t.rear_stiffness.identifiable:
        out["vehicle.cornering_stiffness_convention"] = v.cornering_stiffness_convention
        out["vehicle.front_cornering_stiffness"] = round(_per_convention(v, t.front_stiffness.value), 1)
        out["vehicle.rear_cornering_stiffness"] = round(_per_convention(v, t.rear_stiffness.value), 1)
    if t.yaw_inertia.identifiable:
        out["vehicle.yaw_inertia"] = round(t.yaw_inertia.value, 1)
    if t.friction.identifiable:
        out["vehicle.friction_coefficient"] = round(t.friction.value, 3)
    return validate_params(out, "identified overlay", require_all=False)


#: overlay key -> the plant truth scale that multiplies it in the simulator
TRUTH_SCALES = {"vehicle.front_cornering_stiffness": "plant.front_stiffness_scale",
                "vehicle.rear_cornering_stiffness": "plant.rear_stiffness_scale",
                "vehicle.yaw_inertia": "plant.yaw_inertia_scale",
                "vehicle.friction_coefficient": "plant.friction_scale"}


def same_plant_overlay(params, ov: Mapping[str, Any]) -> dict[str, Any]:
    """``ov`` plus the truth scales that keep the SIMULATED car of ``params`` what it is. The plant
    simulates ``vehicle.* x plant.*_scale``, so an overlay that tells the controller other
    vehicle.* values would change the simulated car too; here each changed value's scale becomes
    ``old value x old scale / new value``. (A real car has no plant: use the overlay itself.)"""
    p = as_params(params)
    if ov.get("vehicle.cornering_stiffness_convention", p["vehicle.cornering_stiffness_convention"]) \
            != p["vehicle.cornering_stiffness_convention"]:
        raise ConfigError("same-plant overlay: the overlay's stiffness convention differs from the run's")
    out = dict(ov)
    for key, scale_key in TRUTH_SCALES.items():
        if key in ov:
            out[scale_key] = p[key] * p[scale_key] / ov[key]
    return validate_params(out, "same-plant overlay", require_all=False)


def same_plant_overrides(variant: Mapping[str, Any], identified: Mapping[str, Any], scenario: str) -> dict:
    """The overrides of ``scenario`` on the simulated car ``variant`` (overrides of the shipped
    files, e.g. the truth scales) with the controller told the ``identified`` overlay."""
    from .config import load_scenario_params

    return {**dict(variant), **same_plant_overlay(load_scenario_params(scenario, variant), identified)}


# --- report -------------------------------------------------------------------------------------

def _fmt(x, unit: str) -> str:
    if x is None or not math.isfinite(x):
        return "-"
    if unit in ("N/rad", "kg m^2", "kg"):
        return f"{x:.0f}"
    return f"{x:.4g}"


def format_table(ident: Identification) -> str:
    """Markdown: each figure, its uncertainty, identifiable or not and why; with the simulator's
    truth and the error where the runs came from the simulator."""
    truth = ident.truth
    cols = (["figure", "identified", "+-", "identifiable"] + (["simulator's truth", "error"] if truth else [])
            + ["note"])
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for e in ident.estimates():
        rel = f" ({e.relative_uncertainty:.1%})" if math.isfinite(e.uncertainty) and e.value else ""
        value = (">= " if e.lower_bound else "") + _fmt(e.value, e.unit)
        row = [f"{e.name} ({e.unit})", value, _fmt(e.uncertainty, e.unit) + rel,
               "yes" if e.identifiable else "no"]
        if truth:
            tv = truth.get(e.name)
            known = tv and math.isfinite(e.value) and not e.lower_bound
            err = f"{(e.value - tv) / tv:+.1%}" if known else "-"
            row += [_fmt(tv, e.unit), err]
        lines.append("| " + " | ".join(row + [e.reason]) + " |")
    return "\n".join(lines) + "\n"


def write_outputs(ident: Identification, out, sources: Sequence[str] = ()) -> dict[str, Path]:
    """``identified.yaml`` (the overlay), ``identify.md`` (table + fit figures), ``identify.json``,
    and, for runs of the simulator, ``identified_same_plant.yaml`` (:func:`same_plant_overlay`)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ov = overlay(ident)
    left = [e.name for e in ident.estimates() if not e.identifiable and e.name != "mass"]
    header = ["# Identified by `ptmpc identify` from " + (", ".join(map(str, sources)) or "a run") + ".",
              "# A --params overlay over the run's parameters: ptmpc launch/experiment ... --params THIS",
              "# The figures with their uncertainty, and why any is missing: identify.md beside this file."]
    if left:
        header.append("# Not identifiable from this run, so not written: " + ", ".join(left) + ".")
    files = {"overlay": out / "identified.yaml"}
    files["overlay"].write_text("\n".join(header) + "\n" + to_param_file_text(ov))
    if ident.truth is not None:
        files["same_plant"] = out / "identified_same_plant.yaml"
        files["same_plant"].write_text(
            "# identified.yaml for re-running the SIMULATED car of the run: the plant simulates\n"
            "# vehicle.* x plant.*_scale, so these scales keep it the same car while the controller is\n"
            "# told the identified vehicle.*. After the variant's own file: --params VARIANT.yaml THIS\n"
            + to_param_file_text(same_plant_overlay(ident.params, ov)))
    figs = plot_fits(ident, out)
    (out / "identify.json").write_text(json_out.dumps(ident.as_dict(), indent=2))
    act, t = ident.actuator, ident.tires
    md = ["# ptmpc identify", "", "Runs: " + (", ".join(f"`{s}`" for s in sources) or "-"), "",
          format_table(ident), "",
          f"Actuator model against the measured angle: RMS {act.rms_error * 1e3:.3f} mrad; the fitted "
          f"actuator was at its rate limit for {act.rate_limited_time:.2f} s. Tire fit: {t.samples} samples, "
          f"RMS residual {t.rms_residual:.0f} N.", "",
          "Uncertainty: the larger of the fit's standard error (inflated for correlated residuals) and half "
          "the difference between the estimates of the even and the odd "
          f"{ident.params.identify.split_block_time:g} s blocks. A figure is identifiable when this is at "
          f"most {ident.params.identify.max_relative_uncertainty:g} of its value (dead time and lag: of "
          "their sum).", "",
          "## identified.yaml", "", "```yaml", to_param_file_text(ov).rstrip(), "```", ""]
    for title, f in figs.items():
        md += [f"## {title}", "", f"![{title}]({f.name})", ""]
    files["report"] = out / "identify.md"
    files["report"].write_text("\n".join(md))
    files.update(figs)
    return files


def plot_fits(ident: Identification, out: Path) -> dict[str, Path]:
    """The fits as figures: the actuator (whole run and its largest step), the tire curves, and
    the two force equations over time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figs: dict[str, Path] = {}
    act = ident.actuator
    if ident.records:
        rec, mdl = ident.records[0], act.model[0]
        fig, ax = plt.subplots(2, 1, figsize=(10, 6))
        ax[0].plot(rec.time, rec.command, lw=0.8, label="commanded")
        ax[0].plot(rec.time, rec.steering, lw=0.8, label="measured")
        ax[0].plot(rec.time, mdl, "--", lw=0.8, label="model")
        j = int(np.argmax(np.abs(np.diff(rec.command))))
        win = (rec.time > rec.time[j] - 0.5) & (rec.time < rec.time[j] + 1.5)
        ax[1].plot(rec.time[win], rec.command[win], ".-", label="commanded")
        ax[1].plot(rec.time[win], rec.steering[win], "o", ms=3, label="measured")
        ax[1].plot(rec.time[win], mdl[win], "--", label="model")
        for a in ax:
            a.set_ylabel("road-wheel angle (rad)")
            a.legend(loc="upper right")
        ax[1].set_xlabel("time (s)")
        ax[0].set_title(f"actuator: dead time {act.dead_time.value * 1e3:.1f} ms, lag "
                        f"{act.time_constant.value * 1e3:.1f} ms, rate {act.rate_limit.value:.3f} rad/s; "
                        "below: the largest commanded step")
        fig.tight_layout()
        figs["Actuator"] = out / "identify_actuator.png"
        fig.savefig(figs["Actuator"], dpi=100)
        plt.close(fig)
    t, v = ident.tires, ident.params.vehicle
    if t.data is None or t.linear is None or not t.linear.any():
        return figs
    d = t.data
    iz = t.yaw_inertia.value if t.yaw_inertia.identifiable else v.yaw_inertia
    ff, fr = single_track_forces(v, d.ay, d.yaw_acc, iz)
    mu = t.fit_friction if math.isfinite(t.fit_friction) else v.friction_coefficient
    fig, ax = plt.subplots(1, 2, figsize=(11, 4.5))
    for k, (alpha, force, est, c0, fz) in enumerate(
            ((d.alpha_f, ff / np.cos(d.delta), t.front_stiffness, v.front_tire_stiffness, v.front_tire_load),
             (d.alpha_r, fr, t.rear_stiffness, v.rear_tire_stiffness, v.rear_tire_load))):
        out_sel = d.valid & ~t.linear
        ax[k].plot(alpha[out_sel], force[out_sel], ".", ms=2, color="0.7", label="outside the stiffness fit")
        ax[k].plot(alpha[t.linear], force[t.linear], ".", ms=2, label="fitted samples")
        span = max(float(np.max(np.abs(alpha[d.valid]))), 1e-3)
        a = np.linspace(-span, span, 200)
        if math.isfinite(est.value):
            ax[k].plot(a, tire.lateral_force(a, est.value, mu, fz), "r",
                       label=f"fit: C = {est.value:.0f} N/rad, mu {mu:.3g}")
        ax[k].plot(a, tire.lateral_force(a, c0, v.friction_coefficient, fz), "k--", lw=0.8,
                   label=f"vehicle.*: C = {c0:.0f} N/rad, mu {v.friction_coefficient:g}")
        ax[k].set_xlabel("slip angle (rad)")
        ax[k].set_ylabel("lateral force per tire (N), from m a_y and I_zz dr/dt")
        ax[k].set_title(("front" if k == 0 else "rear") + " tire (per tire)")
        ax[k].legend(fontsize=8)
    fig.tight_layout()
    figs["Tires"] = out / "identify_tires.png"
    fig.savefig(figs["Tires"], dpi=100)
    plt.close(fig)
    if math.isfinite(t.front_stiffness.value) and math.isfinite(t.rear_stiffness.value):
        model_f = (tire.lateral_force(d.alpha_f, t.front_stiffness.value, mu, v.front_tire_load)
                   * np.cos(d.delta))
        model_r = tire.lateral_force(d.alpha_r, t.rear_stiffness.value, mu, v.rear_tire_load)
        fig, ax = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
        idx = np.arange(d.time.size)
        ax[0].plot(idx, v.mass * d.ay, lw=0.8, label="m a_y (measured)")
        ax[0].plot(idx, 2.0 * (model_f + model_r), "--", lw=0.8, label="2 F_f cos(delta) + 2 F_r (fit)")
        ax[0].set_ylabel("lateral force (N)")
        ax[1].plot(idx, iz * d.yaw_acc, lw=0.8, label="I_zz dr/dt (measured)")
        ax[1].plot(idx, 2.0 * (v.cg_to_front_axle * model_f - v.cg_to_rear_axle * model_r), "--", lw=0.8,
                   label="2 a F_f cos(delta) - 2 b F_r (fit)")
        ax[1].set_ylabel("yaw moment (N m)")
        ax[1].set_xlabel("sample (every run, end to end)")
        for a in ax:
            a.legend(loc="upper right", fontsize=8)
        fig.tight_layout()
        figs["Single-track equations"] = out / "identify_equations.png"
        fig.savefig(figs["Single-track equations"], dpi=100)
        plt.close(fig)
    return figs


def identify_bags(bags: Sequence, out,
                  overrides: Mapping[str, Any] | None = None) -> tuple[Identification, dict]:
    """``ptmpc identify``: read the bags (or launcher run directories), fit, write the outputs.
    The bags must be of one car (the same ``vehicle.*``); ``overrides`` (e.g. ``identify.*`` of
    ``--params`` files) apply over the first bag's parameters. The simulator's truth is reported
    when every bag came from it (it has /plant/timing)."""
    from . import ros_io
    from .analysis import params_from_bag, topic_counts

    bags = [_bag_dir(b) for b in bags]
    for b in bags:
        if not (b / "metadata.yaml").is_file():
            raise ConfigError(f"{b}: not a bag directory (no metadata.yaml)")
    params = [params_from_bag(b) for b in bags]
    first = as_params(params[0])
    for b, pb in zip(bags[1:], params[1:]):
        diff = [k for k in first if k.startswith("vehicle.") and pb.get(k) != first[k]]
        if diff:
            raise ConfigError(f"{b} is of another car than {bags[0]} ({', '.join(diff)} differ): "
                              "identify one car at a time")
    p = first.with_overrides(dict(overrides)) if overrides else first
    records = [record_from_bag(b, p) for b in bags]
    simulated = all(ros_io.TOPIC_TIMING in topic_counts(b) for b in bags)
    ident = identify(records, p, truth=simulated)
    files = write_outputs(ident, out, [str(b) for b in bags])
    return ident, files


# --- ptmpc identify ------------------------------------------------------------------------------

def add_arguments(p) -> None:
    p.add_argument("bags", nargs="+",
                   help="bag directories (or launcher run directories holding bag/), all of one car")
    p.add_argument("--out", required=True, help="output directory (identified.yaml, identify.md, figures)")
    p.add_argument("--params", nargs="+", metavar="FILE",
                   help="parameter files over the bag's parameters (identify.*, or vehicle.* known better)")


def run_cli(args) -> int:
    """``ptmpc identify``: exit 0 when the overlay holds at least one figure, 1 when nothing was
    identifiable, 2 on bad input."""
    from .config import overrides_from_files

    overrides = overrides_from_files(args.params or [])
    try:
        ident, files = identify_bags(args.bags, args.out, overrides)
    except (OSError, ValueError) as exc:
        if isinstance(exc, ConfigError):
            raise
        raise ConfigError(str(exc)) from exc
    print(format_table(ident))
    ov = overlay(ident)
    print(to_param_file_text(ov).rstrip())
    print("wrote " + ", ".join(str(f) for k, f in files.items() if k in ("overlay", "same_plant", "report")))
    return 0 if ov else 1
