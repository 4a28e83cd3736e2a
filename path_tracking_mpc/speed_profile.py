"""Desired speed profile U_xd(s) of the paper's section V (Fig. 11).

The paper sets a combined-acceleration limit ``a_c = sqrt(a_x^2 + a_y^2)`` of (34) per scenario
(5 m/s^2 normal, 8 m/s^2 aggressive) and generates the profile "based on the curvature of the
predefined path by the optimal method proposed in [48], which considers the jerk-limits and travel
time in the cost function". This module solves that problem as one linear program over
``b = v^2`` at the grid points (the standard convexification of minimum-time speed planning):

* lateral limit ``b |kappa| <= a_c`` and ``b <= v_max^2``;
* longitudinal acceleration ``a = (b_{i+1} - b_i) / (2 ds)`` (exact for constant acceleration
  over an interval), ``-a_dec <= a <= a_acc``;
* the friction circle (34) ``sqrt(a^2 + (b kappa)^2) <= a_c`` at both ends of every interval, as
  an inscribed polygon (16 chords per quadrant: never above a_c, at most 0.2 % inside it);
* longitudinal jerk ``|da/dt| = v |da/ds| <= J``, made linear by replacing v with an upper bound
  ``v_ub`` of every feasible profile (the jerk-free forward/backward-pass profile), which only
  tightens the constraint, so the solution meets the jerk limit with its own speed;
* objective: the first-order expansion of the travel time ``sum ds / sqrt(b)`` around ``v_ub``,
  i.e. maximise ``sum ds b / v_ub^3``.

The curvature used at a grid point is the largest |kappa| of the track within one grid step, so
the limits hold between grid points too when the profile is interpolated.

What the car can drive (not in the paper; ``speed_profile.drive_limits_enabled``): with a
:class:`~path_tracking_mpc.drive_limits.DriveLimits` the profile also keeps

* ``b |kappa|`` at or below the largest a_y at which the car can hold its speed, and ``v`` below
  its top speed (full capability);
* the acceleration of every interval at or below the car's acceleration budget
  (:meth:`~path_tracking_mpc.drive_limits.DriveLimits.acceleration_budget`: power, drag,
  rolling and cornering drag, and the inner driven wheel's friction ellipse under an open
  differential). The budget falls with v and a_y, so evaluating it at the jerk-free upper bound
  ``v_ub`` of every feasible profile (now a forward pass under the same budget) makes the linear
  constraint safe: the solution's own (v, a_y) is never higher, its budget never lower.
"""

from __future__ import annotations

import hashlib
import math
import os
import tempfile
from bisect import bisect_right
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .config import ConfigError, ScenarioParams
from .track import Track, frozen_columns

PROFILE_KEYS = ("s", "speed", "acceleration")
FRICTION_CHORDS = 16  # chords of the inscribed friction-circle polygon per quadrant
_V_FLOOR = 0.5  # m/s; floor of v_ub in the objective weights


def interp_scalar(x: float, xp: list, fp: list) -> float:
    """``np.interp(x, xp, fp)`` of one float, step for step as numpy computes it (the same bits,
    a tenth of the time): the end values outside, fp[j] on a grid point, else
    slope (x - xp[j]) + fp[j] (from the right end if that is nan)."""
    x = float(x)
    if x != x:
        return x
    if x < xp[0]:
        return float(fp[0])
    if x >= xp[-1]:
        return float(fp[-1])
    j = bisect_right(xp, x) - 1
    if xp[j] == x:
        return float(fp[j])
    slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j])
    y = slope * (x - xp[j]) + fp[j]
    if y != y:
        y = slope * (x - xp[j + 1]) + fp[j + 1]
        if y != y and fp[j] == fp[j + 1]:
            y = fp[j]
    return y


@dataclass(frozen=True, eq=False)
class SpeedProfile:
    """U_xd(s) and its longitudinal acceleration a_x(s) = v dv/ds at grid points ``s``.

    ``acceleration`` at a grid point is the mean of the constant accelerations of the two
    adjacent grid intervals (the single adjacent one at the ends)."""

    s: np.ndarray
    speed: np.ndarray
    acceleration: np.ndarray

    def __post_init__(self) -> None:
        arrays = frozen_columns({name: getattr(self, name) for name in PROFILE_KEYS}, "speed profile")
        if not np.all(np.diff(arrays[0]) > 0.0):
            raise ValueError("speed profile 's' must increase strictly")
        if np.any(arrays[1] < 0.0):
            raise ValueError("speed profile 'speed' must be >= 0")
        for name, a in zip(PROFILE_KEYS, arrays):
            object.__setattr__(self, name, a)
        # lists for the scalar lookups of the control loop (interp_scalar)
        object.__setattr__(self, "_lists", tuple(a.tolist() for a in arrays))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, SpeedProfile):
            return NotImplemented
        return all(np.array_equal(getattr(self, k), getattr(other, k)) for k in PROFILE_KEYS)

    __hash__ = None  # type: ignore[assignment]

    def speed_at(self, s: Any) -> Any:
        """U_xd(s), linear between grid points, the end values beyond the ends."""
        if isinstance(s, float):
            return interp_scalar(s, self._lists[0], self._lists[1])
        v = np.interp(s, self.s, self.speed)
        return float(v) if np.ndim(v) == 0 else v

    def acceleration_at(self, s: Any) -> Any:
        """a_x(s), linear between grid points, the end values beyond the ends."""
        if isinstance(s, float):
            return interp_scalar(s, self._lists[0], self._lists[2])
        a = np.interp(s, self.s, self.acceleration)
        return float(a) if np.ndim(a) == 0 else a

    def travel_time(self) -> float:
        """Time to drive the profile from its first to its last grid point (s); exact for the
        constant-acceleration intervals ``v^2`` linear in s. Infinite if it stops."""
        v = self.speed
        den = v[:-1] + v[1:]
        if np.any(den <= 0.0):
            return math.inf
        return float(np.sum(2.0 * np.diff(self.s) / den))

    def lap_time(self) -> float:
        """Same as :meth:`travel_time`: the time of one pass over the profile (s)."""
        return self.travel_time()

    def to_arrays(self) -> dict[str, np.ndarray]:
        """``{'s', 'speed', 'acceleration'}`` float64 arrays (copies)."""
        return {k: np.array(getattr(self, k)) for k in PROFILE_KEYS}

    @classmethod
    def from_arrays(cls, s: Any, speed: Any, acceleration: Any) -> SpeedProfile:
        """Inverse of :meth:`to_arrays` (bit-identical)."""
        return cls(s, speed, acceleration)

    def to_array(self) -> np.ndarray:
        """``(3, n)`` float64 array, rows in :data:`PROFILE_KEYS` order."""
        return np.stack([getattr(self, k) for k in PROFILE_KEYS])

    @classmethod
    def from_array(cls, a: Any) -> SpeedProfile:
        a = np.asarray(a, dtype=np.float64).reshape(3, -1)
        return cls(*a)


def _grid(track: Track, spacing: float | None) -> np.ndarray:
    length = track.length
    if spacing is None:
        spacing = float(np.median(np.diff(track.s_samples)))
    if not (spacing > 0.0 and math.isfinite(spacing)):
        raise ValueError(f"spacing must be positive, got {spacing!r}")
    n = max(1, math.ceil(length / spacing - 1e-9))
    return np.linspace(0.0, length, n + 1)


def _local_curvature(track: Track, grid: np.ndarray) -> np.ndarray:
    """max |kappa| of the track over [s_{j-1}, s_{j+1}] for every grid point j."""
    samples = track.to_samples()
    k_grid = np.abs(track.curvature(grid))
    k_int = np.maximum(k_grid[:-1], k_grid[1:])
    idx = np.clip(np.searchsorted(grid, samples["s"], side="right") - 1, 0, len(grid) - 2)
    np.maximum.at(k_int, idx, np.abs(samples["curvature"]))
    k_eff = np.empty_like(grid)
    k_eff[0], k_eff[-1] = k_int[0], k_int[-1]
    k_eff[1:-1] = np.maximum(k_int[:-1], k_int[1:])
    return k_eff


def _upper_bound(grid: np.ndarray, b_max: np.ndarray, a_acc: float, a_dec: float,
                 kappa: np.ndarray | None = None, limits=None) -> np.ndarray:
    """Largest v^2 reachable under the bounds and the pure acceleration limits (no jerk, no
    friction-circle coupling): an upper bound of every feasible profile. With ``limits`` the
    forward pass also obeys the car's acceleration budget at its own (v, a_y) and the backward
    pass its braking budget at its own a_y."""
    if limits is None:
        bwd = -2.0 * a_dec * grid + np.minimum.accumulate((b_max + 2.0 * a_dec * grid)[::-1])[::-1]
        cap = np.maximum(np.minimum(b_max, bwd), 0.0)
        fwd = 2.0 * a_acc * grid + np.minimum.accumulate(b_max - 2.0 * a_acc * grid)
        return np.maximum(np.minimum(cap, fwd), 0.0)
    cap = _backward_pass(grid, b_max, a_dec, kappa, limits)
    return _forward_pass(grid, cap, a_acc, kappa, limits)


class _BrakingBudget:
    """The planner's braking budget as a function of a_y alone (m/s^2): the car's deceleration
    budget without the aerodynamic drag's help (so it does not grow with v), made non-increasing
    in a_y and read at the next grid point up. Read at an upper bound of a_y it is therefore
    never above the budget at the profile's own (v, a_y)."""

    def __init__(self, limits, max_lateral_acceleration: float, points: int = 400):
        self.step = max(float(max_lateral_acceleration), 1e-3) / (points - 1)
        ay = np.arange(points) * self.step
        self.values = np.minimum.accumulate(limits.braking_budget(0.0, ay))

    def __call__(self, lateral_acceleration):
        idx = np.ceil(np.abs(np.asarray(lateral_acceleration, dtype=float)) / self.step - 1e-12)
        return self.values[np.clip(idx.astype(int), 0, len(self.values) - 1)]


def _backward_pass(grid, b_max, a_dec, kappa, limits) -> np.ndarray:
    """b_{i-1} = min(b_max_{i-1}, b_i + 2 ds min(a_dec, braking(kappa_i b_i))), sequential."""
    braking = _BrakingBudget(limits, float(np.max(kappa * b_max[np.isfinite(b_max)])) * 1.0001 + 1e-6)
    vals, step, last = braking.values.tolist(), braking.step, len(braking.values) - 1
    ds = np.diff(grid).tolist()
    k = kappa.tolist()
    c = b_max.tolist()
    out = [0.0] * len(c)
    b = out[-1] = c[-1]
    ceil = math.ceil
    for i in range(len(ds) - 1, -1, -1):
        idx = min(max(ceil(k[i + 1] * b / step - 1e-12), 0), last)
        b = min(c[i], b + 2.0 * ds[i] * min(a_dec, vals[idx]))
        out[i] = b
    return np.maximum(np.array(out), 0.0)


def _forward_pass(grid, cap, a_acc, kappa, limits) -> np.ndarray:
    """b_{i+1} = min(cap_{i+1}, b_i + 2 ds min(a_acc, budget(v_i, kappa_i b_i))), sequential.

    The budget comes from a table over (v, a_y) (one vectorized evaluation); an interpolation
    error only moves this bound, never the safety of the LP (see the module docstring)."""
    v_top = math.sqrt(max(float(np.max(cap)), 1e-12))
    table = limits.table(v_top * 1.0001 + 1e-6, float(np.max(kappa * cap)) * 1.0001 + 1e-6)
    ds = np.diff(grid).tolist()
    k = kappa.tolist()
    c = cap.tolist()
    out = [c[0]]
    b = c[0]
    budget, sqrt = table.acceleration, math.sqrt
    for i, d in enumerate(ds):
        b = min(c[i + 1], max(b + 2.0 * d * min(a_acc, budget(sqrt(b), k[i] * b)), 0.0))
        out.append(b)
    return np.array(out)


def compute_speed_profile(track: Track, combined_acceleration_limit: float,
                          longitudinal_acceleration_limit: float,
                          longitudinal_deceleration_limit: float, jerk_limit: float,
                          max_speed: float, spacing: float | None = None,
                          initial_speed: float | None = None, drive_limits=None) -> SpeedProfile:
    """Minimum-time speed profile with the a_c limit of (34), longitudinal acceleration and
    deceleration limits, a longitudinal jerk limit and ``max_speed`` (section V, Fig. 11).

    ``spacing`` is the grid step (m); None uses the track's median sample spacing. The start
    speed is free unless ``initial_speed`` caps it. Works for any track: closed tracks are
    treated as open (free start and end speed). ``drive_limits``
    (:class:`~path_tracking_mpc.drive_limits.DriveLimits`) adds what the car can drive."""
    a_c = float(combined_acceleration_limit)
    a_acc = min(float(longitudinal_acceleration_limit), a_c)
    a_dec = min(float(longitudinal_deceleration_limit), a_c)
    jerk = float(jerk_limit)
    v_max = float(max_speed)
    for name, v in (("combined_acceleration_limit", a_c), ("longitudinal_acceleration_limit", a_acc),
                    ("longitudinal_deceleration_limit", a_dec), ("jerk_limit", jerk),
                    ("max_speed", v_max)):
        if not (v > 0.0 and math.isfinite(v)):
            raise ValueError(f"{name} must be positive and finite, got {v!r}")

    grid = _grid(track, spacing)
    n = len(grid)
    ds = np.diff(grid)
    kappa = _local_curvature(track, grid)
    with np.errstate(divide="ignore"):
        b_max = np.minimum(v_max * v_max, np.where(kappa > 0.0, a_c / kappa, np.inf))
    if drive_limits is not None:
        full = drive_limits.full_capability
        b_max = np.minimum(b_max, full.top_speed(v_max) ** 2)
        # a_y the car can hold at speed: evaluated at the capped speed, which only lowers it
        for _ in range(2):
            ay_hold = full.max_lateral_acceleration_holding_speed(np.sqrt(b_max))
            with np.errstate(divide="ignore"):
                b_max = np.minimum(b_max, np.where(kappa > 0.0, ay_hold / kappa, np.inf))
    if initial_speed is not None and initial_speed >= 0.0:
        b_max[0] = min(b_max[0], float(initial_speed) ** 2)
    b_ub = _upper_bound(grid, b_max, a_acc, a_dec, kappa, drive_limits)
    v_ub = np.sqrt(b_ub)

    # imported here: the LP's scipy modules cost ~0.3 s of start-up to every node that only
    # reads a profile
    # scipy on use: its import takes ~0.8 s, which a node that never calls this should not pay
    import scipy.sparse as sp

    # scipy on use: its import takes ~0.8 s, which a node that never calls this should not pay
    from scipy.optimize import LinearConstraint, milp

    rows: list[sp.coo_matrix] = []
    lows: list[np.ndarray] = []
    highs: list[np.ndarray] = []
    iv = np.arange(n - 1)
    # acceleration: -2 a_dec ds <= b_{i+1} - b_i <= 2 a_acc ds
    rows.append(sp.coo_matrix((np.concatenate((-np.ones(n - 1), np.ones(n - 1))),
                               (np.concatenate((iv, iv)), np.concatenate((iv, iv + 1)))),
                              shape=(n - 1, n)))
    if drive_limits is None:
        lows.append(-2.0 * a_dec * ds)
    else:
        # the car's braking budget at the upper bound of a_y at either end of the interval
        braking = _BrakingBudget(drive_limits, float(np.max(kappa * b_ub)) * 1.0001 + 1e-6)
        bb = braking(kappa * b_ub)
        lows.append(-2.0 * np.minimum(a_dec, np.minimum(bb[:-1], bb[1:])) * ds)
    if drive_limits is None:
        highs.append(2.0 * a_acc * ds)
    else:
        # the car's budget at the upper bound of (v, a_y) at either end of the interval
        budget = drive_limits.acceleration_budget(v_ub, kappa * b_ub)
        budget = np.maximum(np.where(np.isfinite(budget), budget, 0.0), 0.0)
        highs.append(2.0 * np.minimum(a_acc, np.minimum(budget[:-1], budget[1:])) * ds)
    # The car enters the track cruising: no drive or brake force built up yet, so the first
    # interval is at constant speed and the jerk limit ramps what follows (a track that starts in a
    # braking zone would otherwise ask for full braking from the first metre).
    lows[0][0] = highs[0][0] = 0.0
    # jerk at interior points: |a_j - a_{j-1}| <= J ds_avg / v_ub_j
    if n > 2:
        j = np.arange(1, n - 1)
        g0, g1 = 0.5 / ds[:-1], 0.5 / ds[1:]
        r = np.arange(n - 2)
        rows.append(sp.coo_matrix((np.concatenate((g0, -(g0 + g1), g1)),
                                   (np.concatenate((r, r, r)), np.concatenate((j - 1, j, j + 1)))),
                                  shape=(n - 2, n)))
        lim = jerk * 0.5 * (ds[:-1] + ds[1:]) / np.maximum(v_ub[1:-1], 1e-6)
        lows.append(-lim)
        highs.append(lim)
    # friction circle (34): sigma cos(th) a_i + sin(th) |kappa_e| b_e <= a_c cos(dth/2), e = i, i+1
    dth = 0.5 * math.pi / FRICTION_CHORDS
    theta = (np.arange(FRICTION_CHORDS) + 0.5) * dth
    rhs = a_c * math.cos(0.5 * dth)
    y_ub = kappa * b_ub
    for end in (0, 1):
        for sign, a_lim in ((1.0, a_acc), (-1.0, a_dec)):
            ii, tt = np.meshgrid(iv, theta, indexing="ij")
            ee = ii + end
            keep = a_lim * np.cos(tt) + y_ub[ee] * np.sin(tt) > rhs
            ii, tt, ee = ii[keep], tt[keep], ee[keep]
            if len(ii) == 0:
                continue
            m = len(ii)
            r = np.arange(m)
            ca = sign * np.cos(tt) * 0.5 / ds[ii]
            vals = np.concatenate((-ca, ca, np.sin(tt) * kappa[ee]))
            cols = np.concatenate((ii, ii + 1, ee))
            rows.append(sp.coo_matrix((vals, (np.concatenate((r, r, r)), cols)), shape=(m, n)))
            lows.append(np.full(m, -np.inf))
            highs.append(np.full(m, rhs))
    weights = np.zeros(n)
    weights[:-1] += 0.5 * ds
    weights[1:] += 0.5 * ds
    weights /= np.maximum(v_ub, _V_FLOOR) ** 3
    weights /= weights.max()
    a_mat = sp.vstack(rows, format="csr")
    res = milp(-weights, constraints=LinearConstraint(a_mat, np.concatenate(lows), np.concatenate(highs)),
               bounds=(np.zeros(n), b_ub))
    if res.x is None:
        raise RuntimeError(f"speed profile LP failed: {res.message}")
    b = np.clip(res.x, 0.0, b_ub)
    accel_iv = np.diff(b) / (2.0 * ds)
    accel = np.empty(n)
    accel[0], accel[-1] = accel_iv[0], accel_iv[-1]
    accel[1:-1] = 0.5 * (accel_iv[:-1] + accel_iv[1:])
    return SpeedProfile(grid, np.sqrt(b), accel)


def constant_speed_profile(track: Track, speed: float, spacing: float | None = None) -> SpeedProfile:
    """U_xd = ``speed`` everywhere, zero acceleration (the constant-speed tests, Fig. 4)."""
    if not (speed >= 0.0 and math.isfinite(speed)):
        raise ValueError(f"constant speed must be >= 0, got {speed!r}")
    grid = _grid(track, spacing)
    return SpeedProfile(grid, np.full(len(grid), float(speed)), np.zeros(len(grid)))


def speed_profile_from_scenario(track: Track, scenario: ScenarioParams, drive_limits=None) -> SpeedProfile:
    """The scenario's profile on its grid ``track_sample_spacing``: constant ``initial_speed``
    when ``constant_speed`` is true, else :func:`compute_speed_profile` with the scenario limits
    (its start capped at ``initial_speed`` when that is >= 0) and the car's ``drive_limits``.

    Not in the paper: ``speed_scale`` (robustness sweeps) multiplies the result's speed by k and
    its acceleration a_x = v dv/ds by k^2, after planning: k > 1 asks for more than a_c, the jerk
    limit and the car's drive budget allow, which is the point of the sweep's axis."""
    spacing = scenario.track_sample_spacing
    k = scenario.speed_scale
    if scenario.constant_speed:
        if scenario.initial_speed < 0.0:
            raise ConfigError(f"scenario '{scenario.name}': constant_speed needs "
                              f"initial_speed >= 0, got {scenario.initial_speed}")
        return constant_speed_profile(track, scenario.initial_speed * k, spacing)
    kwargs = dict(
        combined_acceleration_limit=scenario.combined_acceleration_limit,
        longitudinal_acceleration_limit=scenario.longitudinal_acceleration_limit,
        longitudinal_deceleration_limit=scenario.longitudinal_deceleration_limit,
        jerk_limit=scenario.jerk_limit,
        max_speed=scenario.max_speed,
        spacing=spacing,
        initial_speed=scenario.initial_speed if scenario.initial_speed >= 0.0 else None,
        drive_limits=drive_limits,
    )
    planned = cached_profile(track, kwargs, lambda: compute_speed_profile(track, **kwargs))
    if k == 1.0:
        return planned
    return SpeedProfile(planned.s, planned.speed * k, planned.acceleration * (k * k))


#: where solved profiles are kept (``PTMPC_CACHE_DIR``; ``off`` disables the cache)
CACHE_ENV = "PTMPC_CACHE_DIR"
_CODE_MODULES = ("speed_profile", "drive_limits", "tire", "track", "config")


def _cache_dir() -> Path | None:
    value = os.environ.get(CACHE_ENV)
    if value == "off":
        return None
    if value:
        return Path(value)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "path_tracking_mpc" / "speed_profiles"


def cached_profile(track: Track, kwargs: dict, compute) -> SpeedProfile:
    """``compute()``, or the profile it returned before for the same inputs.

    Why: every process of the stack (launcher, path publisher, plant) needs the scenario's
    profile at start-up and the LP takes ~0.5 s each. The key is a SHA-256 of everything the
    profile depends on - the track samples bit for bit, every argument (``repr`` of floats is
    exact, ``drive_limits`` includes the whole car) and the source of the modules that compute
    it - so a changed input or a changed planner never reads an old profile. Files are written
    atomically; an unreadable or unwritable cache just means solving the LP."""
    d = _cache_dir()
    if d is None:
        return compute()
    h = hashlib.sha256()
    samples = track.to_samples()
    for k in sorted(samples):
        h.update(k.encode() + np.ascontiguousarray(samples[k], dtype=np.float64).tobytes())
    h.update(repr(sorted(kwargs.items())).encode())
    pkg = Path(__file__).resolve().parent
    for m in _CODE_MODULES:
        h.update((pkg / f"{m}.py").read_bytes())
    path = d / f"{h.hexdigest()}.npz"
    try:
        with np.load(path) as z:
            return SpeedProfile.from_arrays(*(np.array(z[k]) for k in PROFILE_KEYS))
    except (OSError, KeyError, ValueError):
        pass
    profile = compute()
    try:
        d.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=d, suffix=".npz.tmp")
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **dict(zip(PROFILE_KEYS, profile.to_array())))
        os.replace(tmp, path)
    except OSError:
        pass
    return profile
