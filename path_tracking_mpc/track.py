"""Reference path: a curvature profile integrated to x, y, heading (paper section II-C and V).

The paper's road is "parameterized as a curvature profile that varies with distance along the
path" (section V, Fig. 10). Here the profile is a table of clothoid segments (curvature linear in
s per segment, see ``config/tracks/README.md``), integrated exactly for the heading
(``psi(s) = psi0 + int kappa ds`` is piecewise quadratic) and with Gauss-Legendre quadrature for
``x = int cos(psi) ds``, ``y = int sin(psi) ds``.

A :class:`Track` is held as samples ``s, x, y, heading, curvature`` with curvature linear between
samples; every query is computed from those five arrays only, so a track rebuilt with
:meth:`Track.from_samples` (this is how it travels between ROS nodes, as float64 arrays) answers
every query with the same bits as the original. Between samples the curve is the clothoid piece
from the previous sample (never a chord); beyond the ends it continues as the circle/straight of
the end curvature, which is what the MPC sees when its preview runs past the end.

:meth:`Track.project` gives the foot point on the curve and the tracking errors of (10) and
(15): the heading deviation ``dpsi = psi - psi_r`` and the lateral deviation ``e``, positive when
the point is left of the path (REP 103: x forward, y left, heading counter-clockwise).
"""

from __future__ import annotations

import math
from bisect import bisect_left, bisect_right
from pathlib import Path
from typing import Any, Mapping, NamedTuple

import numpy as np

from .config import ConfigError
from .measurement import wrap_angle
from .track_files import load_clothoid_table, load_geo_points, load_xy_points, track_file_format

SAMPLE_KEYS = ("s", "x", "y", "heading", "curvature")

# Gauss-Legendre nodes on [0, 1] and weights summing to 1. With at most _MAX_TURN rad of heading
# change per quadrature piece the 5-point rule is exact to ~1e-16 relative.
_GL_X, _GL_W = np.polynomial.legendre.leggauss(5)
_GL_NODES = tuple(float(v) for v in 0.5 * (_GL_X + 1.0))
_GL_WEIGHTS = tuple(float(v) for v in 0.5 * _GL_W)
_GL = tuple(zip(_GL_NODES, _GL_WEIGHTS))
_MAX_TURN = 0.25  # rad of heading change per quadrature piece
_JUMP_RAMP = 1e-6  # m; a curvature jump in a table becomes a symmetric ramp this long
_KNOT_MERGE = 1e-9  # m; knots closer than this are merged
_SINC_SMALL = 1e-4


def frozen_columns(columns: Mapping[str, Any], what: str) -> list[np.ndarray]:
    """``columns`` as read-only float64 vectors of one length >= 2, every value finite: the
    samples a :class:`Track` or a speed profile is held as (they travel between nodes as these
    arrays, so a bad one is refused where it is built). ValueError names ``what`` and the column."""
    arrays = []
    for name, v in columns.items():
        a = np.array(v, dtype=np.float64, copy=True).reshape(-1)
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{what} '{name}' must be finite")
        a.flags.writeable = False
        arrays.append(a)
    n = len(arrays[0])
    if n < 2 or any(len(a) != n for a in arrays):
        raise ValueError(f"{what} need >= 2 entries and equal lengths, got "
                         + ", ".join(f"{k}={len(a)}" for k, a in zip(columns, arrays)))
    return arrays


class Projection(NamedTuple):
    """Foot point of a position on the path."""

    s: float              # m, arc length of the foot point
    lateral_error: float  # m, e: > 0 when the point is left of the path
    heading: float        # rad, path heading psi_r at s (unwrapped, continuous in s)
    curvature: float      # 1/m, kappa at s
    x: float              # m, foot point
    y: float              # m


# --- clothoid tables ---------------------------------------------------------------------------


# --- x-y point tracks ---------------------------------------------------------------------------

#: 1/m; a point track whose smoothed curvature exceeds this (a 2 m radius) is refused at load time
MAX_POINT_TRACK_CURVATURE = 0.5
#: 1/m^2; and where the curvature changes faster than this (a spike no car can follow)
MAX_POINT_TRACK_CURVATURE_RATE = 0.05


def _curvature_knots(table: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Knots (s, kappa) of the continuous piecewise-linear curvature of a table (table s)."""
    start, length, k0, k1 = table[:, 2], table[:, 1], table[:, 3], table[:, 4]
    n = len(table)
    ends = np.append(start[1:], start[-1] + length[-1])
    ks: list[float] = [float(start[0])]
    kk: list[float] = [float(k0[0])]
    for i in range(n):
        b = float(ends[i])
        left = float(k1[i])
        if i == n - 1:
            ks.append(b)
            kk.append(left)
            break
        right = float(k0[i + 1])
        if left == right:
            ks.append(b)
            kk.append(left)
        else:  # jump: symmetric ramp, same integral of kappa as the step
            w = min(_JUMP_RAMP, 0.25 * (b - float(start[i])), 0.25 * (float(ends[i + 1]) - b))
            ks += [b - 0.5 * w, b + 0.5 * w]
            kk += [left, right]
    return np.array(ks), np.array(kk)


def _integrate(ks: np.ndarray, kk: np.ndarray, spacing: float, psi0: float,
               origin: tuple[float, float]) -> dict[str, np.ndarray]:
    """Samples of the curve with piecewise-linear curvature knots (ks from 0, kk)."""
    lengths = np.diff(ks)
    counts = np.maximum(1, np.ceil(lengths / spacing - 1e-9).astype(np.int64))
    slopes = np.diff(kk) / lengths
    # heading at the knots: exact (trapezoid is exact for linear kappa)
    hk = psi0 + np.concatenate(([0.0], np.cumsum(lengths * 0.5 * (kk[:-1] + kk[1:]))))
    piece = np.repeat(np.arange(len(lengths)), counts)          # piece of each sample interval
    first = np.concatenate(([0], np.cumsum(counts)[:-1]))
    sub = np.arange(len(piece)) - np.repeat(first, counts)       # index within its piece
    t0 = lengths[piece] * sub / counts[piece]
    t1 = lengths[piece] * (sub + 1) / counts[piece]
    t1[np.cumsum(counts) - 1] = lengths                          # piece ends exactly
    kp, cp, hp = kk[piece], 0.5 * slopes[piece], hk[piece]
    turn = np.maximum(np.abs(kk[piece]), np.abs(kk[piece + 1])) * (t1 - t0)
    m = int(max(1, math.ceil(float(turn.max(initial=0.0)) / _MAX_TURN)))
    dx = np.zeros(len(piece))
    dy = np.zeros(len(piece))
    h = (t1 - t0) / m
    for p in range(m):
        for xi, w in _GL:
            t = t0 + h * (p + xi)
            psi = hp + t * (kp + cp * t)
            dx += w * np.cos(psi)
            dy += w * np.sin(psi)
    dx *= h
    dy *= h
    # cumulative sums in extended precision (x86 long double) keep the error ~1e-13 m per km
    x = np.concatenate(([0.0], np.cumsum(dx.astype(np.longdouble)).astype(np.float64))) + origin[0]
    y = np.concatenate(([0.0], np.cumsum(dy.astype(np.longdouble)).astype(np.float64))) + origin[1]
    s = np.concatenate((ks[piece] + t0, [ks[-1]]))
    heading = np.concatenate((hp + t0 * (kp + cp * t0), [hk[-1]]))
    curv = np.concatenate((kp + 2.0 * cp * t0, [kk[-1]]))
    knot_idx = np.concatenate((first, [len(piece)]))
    s[knot_idx] = ks
    heading[knot_idx] = hk
    curv[knot_idx] = kk
    return {"s": s, "x": x, "y": y, "heading": heading, "curvature": curv}


# --- track -------------------------------------------------------------------------------------

#: candidate pairs :func:`close_pair_blocks` examines at a time (~8 arrays of them: ~16 MB)
PAIR_BLOCK = 1 << 18

_NEIGHBOUR_CELLS = ((0, 0), (1, -1), (1, 0), (1, 1), (0, 1))


def close_pair_blocks(x: np.ndarray, y: np.ndarray, r: float):
    """:func:`_close_pairs` in blocks: ``(i, j)`` arrays of the pairs (i < j) closer than ``r``,
    at most :data:`PAIR_BLOCK` candidates examined per block (more only for one point whose
    neighbourhood holds more), in the order :func:`_close_pairs` returns them.

    Memory is linear in the number of points: the candidates are never all held at once. They
    are quadratic in the number of times a path passes one place: a circuit laid end to end N
    times (:meth:`Track.circuit`) has N points in every cell where one lap has one, so every
    point has N times the candidates, N**2 times those of one lap in all (Thunderhill: 77 thousand
    for one lap, 1.9 million for 5, 771 million for 100, of which the 350 million of one neighbour
    cell offset, held at once, were the MemoryError of issue 22)."""
    n = len(x)
    if n == 0:
        return
    cx = np.floor(x / r).astype(np.int64)
    cy = np.floor(y / r).astype(np.int64)
    span = int(cy.max() - cy.min()) + 3
    cy = cy - cy.min() + 1
    key = cx * span + cy
    order = np.argsort(key, kind="stable")
    skey = key[order]
    for dx, dy in _NEIGHBOUR_CELLS:
        nkey = (cx + dx) * span + (cy + dy)
        lo = np.searchsorted(skey, nkey, "left")
        counts = np.searchsorted(skey, nkey, "right") - lo
        ends = np.cumsum(counts)
        if int(ends[-1]) == 0:
            continue
        a = 0
        while a < n:
            done = int(ends[a - 1]) if a else 0
            b = min(n, max(a + 1, int(np.searchsorted(ends, done + PAIR_BLOCK, "right"))))
            c = counts[a:b]
            total = int(ends[b - 1]) - done
            if total:
                ii = np.repeat(np.arange(a, b), c)
                jj = order[np.repeat(lo[a:b], c) + np.arange(total) - np.repeat(np.cumsum(c) - c, c)]
                keep = (ii != jj) & (np.hypot(x[ii] - x[jj], y[ii] - y[jj]) < r)
                if dx == 0 and dy == 0:
                    keep &= ii < jj
                ii, jj = ii[keep], jj[keep]
                yield np.minimum(ii, jj), np.maximum(ii, jj)
            a = b


def _close_pairs(x: np.ndarray, y: np.ndarray, r: float) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (i < j) of points closer than ``r``: a grid of r-cells, each point against its
    own cell and four neighbours (numpy only: scipy.spatial's import alone costs ~0.5 s of a
    node's start-up). The blocks of :func:`close_pair_blocks` joined: what a caller keeps of
    them should be filtered block by block instead (:meth:`Track.doubling_back` does)."""
    blocks = list(close_pair_blocks(x, y, r))
    if not blocks:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    return np.concatenate([i for i, _ in blocks]), np.concatenate([j for _, j in blocks])


#: the most samples a path (the whole driven path: every lap of a circuit) may have: its speed
#: profile is one LP over every sample, measured at ~40 kB of memory per sample and superlinear
#: time (Thunderhill at 0.5 m: one lap 9129 samples, 0.46 GB and 7 s; two laps 0.84 GB and 20 s;
#: five laps, 45641, 1.7 GB and 100 s before a node started). 30 000 keep it near 1.2 GB and a
#: minute: 3 laps of Thunderhill, 15 km at the shipped 0.5 m spacing. Checked before a table is
#: integrated, a point track resampled, laps laid end to end.
MAX_PATH_SAMPLES = 30_000


def check_path_samples(n: int, source: str, what: str) -> None:
    """ConfigError naming ``source`` when a path would have more than :data:`MAX_PATH_SAMPLES`."""
    if n > MAX_PATH_SAMPLES:
        raise ConfigError(f"{source}: {what} would have {n} samples, more than the {MAX_PATH_SAMPLES} "
                          f"a driven path may have (its speed profile plans every sample in one LP, "
                          f"~40 kB each); a shorter window, fewer laps or a larger "
                          f"scenario.track_sample_spacing")


#: a point track of a circuit (``closed``) may end this many median point spacings from its start:
#: the missing closing segment, no longer than its neighbours would be (3: a GPS log's uneven gaps)
CLOSING_SEGMENT_FACTOR = 3.0

#: a closed circuit (Track.circuit) ends within these of its start
CIRCUIT_GAP_M = 1.0
CIRCUIT_HEADING_RAD = 0.02
CIRCUIT_CURVATURE_JUMP = 0.01     # 1/m
MAX_CIRCUIT_LAPS = 100

#: a path that comes back within this of itself running the other way (|heading difference| >
#: 180 - OVERLAP_ANGLE_DEG) is refused: a trace that doubles back, an out-and-back route on one
#: centre line. Which leg a position belongs to is then ambiguous, and a projection that picks
#: the other leg sees a heading error of pi. Crossings (an X), repeated laps running the same
#: way (the Fig. 4 circle) and a start that meets the end stay allowed.
MIN_SELF_SEPARATION_M = 2.0
OVERLAP_ANGLE_DEG = 30.0


def _sinc(a: float) -> float:
    return 1.0 - a * a / 6.0 if abs(a) < _SINC_SMALL else math.sin(a) / a


class Track:
    """Immutable reference path: samples (s, x, y, heading, curvature), curvature linear between
    samples, s strictly increasing from 0. ``heading`` is unwrapped (continuous in s)."""

    __slots__ = ("_c", "_cl", "_h", "_hl", "_k", "_kl", "_kappa_table", "_last_projection", "_m", "_ml", "_n",
                 "_s", "_sl", "_x", "_xl", "_y", "_yl")

    def __init__(self, s: Any, x: Any, y: Any, heading: Any, curvature: Any) -> None:
        arrays = frozen_columns(dict(zip(SAMPLE_KEYS, (s, x, y, heading, curvature))), "track samples")
        n = len(arrays[0])
        if arrays[0][0] != 0.0 or not np.all(np.diff(arrays[0]) > 0.0):
            raise ValueError("track samples 's' must start at 0 and increase strictly")
        sa, xa, ya, ha, ka = arrays
        c = 0.5 * (np.diff(ka) / np.diff(sa))  # half the curvature slope per interval
        turn = np.maximum(np.abs(ka[:-1]), np.abs(ka[1:])) * np.diff(sa)
        m = np.maximum(1, np.ceil(turn / _MAX_TURN)).astype(np.int64)
        c.flags.writeable = False
        m.flags.writeable = False
        setter = object.__setattr__
        for name, val in (("_s", sa), ("_x", xa), ("_y", ya), ("_h", ha), ("_k", ka), ("_c", c),
                          ("_m", m), ("_sl", sa.tolist()), ("_xl", xa.tolist()),
                          ("_yl", ya.tolist()), ("_hl", ha.tolist()), ("_kl", ka.tolist()),
                          ("_cl", c.tolist()), ("_ml", m.tolist()), ("_n", n)):
            setter(self, name, val)
        # (arguments, answer) of the last project(): a memo, not state (project is a pure function)
        setter(self, "_last_projection", None)
        # curvature(): base station, base kappa and twice the slope, indexed by searchsorted's
        # 0..n (0: before the start, n: past the end, both with slope 0): three gathers per query
        ends = np.zeros(1)
        table = (np.concatenate([sa[:1], sa, sa[-1:]]), np.concatenate([ka[:1], ka, ka[-1:]]),
                 np.concatenate([ends, 2.0 * c, ends]))
        for a in table:
            a.flags.writeable = False
        setter(self, "_kappa_table", table)

    def __setattr__(self, name: str, value: Any) -> None:
        raise AttributeError("Track is immutable")

    def consistency_error(self, position_tol: float = 1e-2, heading_tol: float = 1e-3) -> str | None:
        """None when the samples describe one curve, else why not, naming the first bad sample:
        the heading must be the integral of the (piecewise linear) curvature, and each sample
        must lie where the previous one's clothoid piece ends (the same 5-point Gauss-Legendre
        integration as :meth:`position`). Any track built from a table or a CSV passes by
        construction; a received one (a /planning/track message) is checked, so samples that are
        finite but inconsistent, e.g. one point moved 1e300 m away, never replace a good track.
        The tolerances (per sample: 1 cm, 1 mrad) are loose on purpose: a track from an x-y CSV
        (:meth:`from_points`) keeps the smoothing spline's own samples, which differ from the
        clothoid pieces by up to 2.5e-5 rad at the spline's knots (measured on noisy lines)."""
        s, x, y, h, k, c = self._s, self._x, self._y, self._h, self._k, self._c
        ds = np.diff(s)
        dh = h[1:] - (h[:-1] + ds * (k[:-1] + c * ds))
        tol_h = heading_tol + 1e-12 * np.abs(h[1:])
        bad = np.flatnonzero(~(np.abs(dh) <= tol_h))
        if bad.size:
            i = int(bad[0]) + 1
            return (f"track sample {i}: heading {float(h[i])!r} is not the integral of the curvature "
                    f"({float(dh[i - 1]):+.3g} rad off)")
        end_x, end_y = self._along_pieces(np.arange(len(ds)), ds)
        ex, ey = end_x - x[1:], end_y - y[1:]
        tol_p = position_tol + 1e-12 * (np.abs(x[1:]) + np.abs(y[1:]))
        bad = np.flatnonzero(~(np.hypot(ex, ey) <= tol_p))
        if bad.size:
            i = int(bad[0]) + 1
            return (f"track sample {i}: position ({float(x[i])!r}, {float(y[i])!r}) is not where the "
                    f"curve from sample {i - 1} ends ({float(np.hypot(ex[i - 1], ey[i - 1])):.3g} m off)")
        return None

    # --- construction / transport ---------------------------------------------------------

    @classmethod
    def from_samples(cls, s: Any, x: Any, y: Any, heading: Any, curvature: Any) -> Track:
        """Inverse of :meth:`to_samples` (bit-identical queries)."""
        return cls(s, x, y, heading, curvature)

    def to_samples(self) -> dict[str, np.ndarray]:
        """``{'s', 'x', 'y', 'heading', 'curvature'}`` float64 arrays (copies)."""
        return {k: np.array(a) for k, a in zip(SAMPLE_KEYS, (self._s, self._x, self._y, self._h,
                                                             self._k))}

    def to_array(self) -> np.ndarray:
        """The samples stacked as a ``(5, n)`` float64 array, rows in :data:`SAMPLE_KEYS` order."""
        return np.stack((self._s, self._x, self._y, self._h, self._k))

    @classmethod
    def from_array(cls, a: Any) -> Track:
        """Inverse of :meth:`to_array` (also accepts the flattened array)."""
        a = np.asarray(a, dtype=np.float64).reshape(5, -1)
        return cls(*a)

    @classmethod
    def from_clothoid_table(cls, path: str | Path, window: tuple[float, float] = (0.0, -1.0),
                            sample_spacing: float = 0.5, initial_heading: float = 0.0,
                            origin: tuple[float, float] = (0.0, 0.0)) -> Track:
        """Integrate a clothoid table (section V: "a curvature profile that varies with distance
        along the path") over ``window`` = (s0, s1) of table s; s1 < 0 means the table end. The
        track's s starts at 0 at s0, where the heading is ``initial_heading`` and the position
        ``origin``. Samples are at most ``sample_spacing`` apart and include every segment
        boundary, so the curvature is exactly linear between samples. A curvature jump between
        rows becomes a symmetric 1e-6 m ramp (same heading change as the step)."""
        table = load_clothoid_table(path)
        if not (sample_spacing > 0.0 and math.isfinite(sample_spacing)):
            raise ConfigError(f"{path}: sample_spacing must be positive, got {sample_spacing!r}")
        ks, kk = _curvature_knots(table)
        if not np.all(np.diff(ks) > 0.0):
            raise ConfigError(f"{path}: segment boundaries (start_s_m) must increase strictly")
        t_start, t_end = float(ks[0]), float(ks[-1])
        s0, s1 = float(window[0]), float(window[1])
        if s1 < 0.0:
            s1 = t_end
        tol = 1e-9 * max(1.0, abs(t_end))
        if not (t_start - tol <= s0 < s1 <= t_end + tol):
            raise ConfigError(f"{path}: window [{window[0]}, {window[1]}] is not inside the table "
                              f"s range [{t_start}, {t_end}] (or is empty)")
        s0, s1 = max(s0, t_start), min(s1, t_end)
        inner = (ks > s0 + _KNOT_MERGE) & (ks < s1 - _KNOT_MERGE)
        wks = np.concatenate(([s0], ks[inner], [s1]))
        wkk = np.interp(wks, ks, kk)
        wkk[1:-1] = kk[inner]
        pieces = np.maximum(1, np.ceil(np.diff(wks) / sample_spacing - 1e-9))
        check_path_samples(int(pieces.sum()) + 1, str(path), f"the window [{s0:g}, {s1:g}] m at "
                           f"{sample_spacing:g} m spacing")
        samples = _integrate(wks - s0, wkk, sample_spacing, float(initial_heading),
                             (float(origin[0]), float(origin[1])))
        samples["s"][0] = 0.0
        return cls(**samples)

    @classmethod
    def from_points(cls, path: str | Path, window: tuple[float, float] = (0.0, -1.0),
                    sample_spacing: float = 0.5, smoothing: float = 0.05, closed: bool = False) -> Track:
        """An x-y centre line (:func:`load_xy_points`, or a GPX/KML one, :func:`load_geo_points`)
        as a track: a cubic smoothing spline
        through the points (``smoothing`` = the points' RMS noise in m; 0 interpolates), resampled
        every ``sample_spacing`` m of arc length, with heading and curvature from the spline's
        derivatives. Refused, naming the nearest input point, where the curvature exceeds
        :data:`MAX_POINT_TRACK_CURVATURE` or changes faster than
        :data:`MAX_POINT_TRACK_CURVATURE_RATE` (a curvature the MPC cannot follow). ``window``
        cuts (s0, s1) of the path's own arc length (s1 < 0: its end). ``closed``: the points go
        round a circuit (:meth:`from_point_array`)."""
        pts = load_geo_points(path) if track_file_format(path) == "geo" else load_xy_points(path)
        return cls.from_point_array(pts, str(path), window, sample_spacing, smoothing, closed)

    @classmethod
    def from_point_array(cls, pts: np.ndarray, source: str, window: tuple[float, float] = (0.0, -1.0),
                         sample_spacing: float = 0.5, smoothing: float = 0.05, closed: bool = False) -> Track:
        """:meth:`from_points` of ``(n, 2)`` points already read (``source`` names them in errors:
        a file, or a nav_msgs/Path message relayed at run time).

        ``closed`` (``scenario.closed``): the points go round a circuit, and the spline is periodic
        (splprep ``per=1``), so position, heading and curvature meet at the joint as they do
        everywhere else, and :meth:`circuit` finds no gap. Why: a spline open at both ends has
        free end slopes; on noisy points of a 96 m x 60 m oval, the first point repeated, the
        headings at the joint missed by up to 0.03 rad (5 cm noise) and 0.2 rad (50 cm), beyond
        :data:`CIRCUIT_HEADING_RAD`. The
        last point may repeat the first (closer than half the median spacing: taken as the
        joint) or not (the joint is then the segment from the last point back to the first); a
        closing segment longer than :data:`CLOSING_SEGMENT_FACTOR` median spacings (and than
        :data:`CIRCUIT_GAP_M`) means the points do not go round, refused naming the gap."""
        # scipy on use: its import takes ~0.8 s, which a node that never calls this should not pay
        from scipy.interpolate import splev, splprep

        path = source
        pts = np.asarray(pts, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 4 or not np.all(np.isfinite(pts)):
            raise ConfigError(f"{source}: a point track needs at least 4 finite (x, y) points")
        steps = np.hypot(*np.diff(pts, axis=0).T)
        if np.any(steps < 1e-6):
            i = int(np.argmax(steps < 1e-6)) + 1
            raise ConfigError(f"{source}: point {i + 1} repeats the previous one")
        if not (sample_spacing > 0.0 and math.isfinite(sample_spacing)):
            raise ConfigError(f"{path}: sample_spacing must be positive, got {sample_spacing!r}")
        if closed:
            gap = math.hypot(*(pts[-1] - pts[0]))
            spacing = float(np.median(steps))
            if gap < 0.5 * spacing:
                pts = np.vstack([pts[:-1], pts[:1]])  # the last point is the first again: the joint
            elif gap <= max(CIRCUIT_GAP_M, CLOSING_SEGMENT_FACTOR * spacing):
                pts = np.vstack([pts, pts[:1]])
            else:
                raise ConfigError(f"{source}: not a closed circuit: its last point is {gap:.2f} m from its "
                                  f"first, more than {CLOSING_SEGMENT_FACTOR:g} times the median point "
                                  f"spacing ({spacing:.2f} m): the points do not go round")
        chord = np.concatenate(([0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))))
        n = len(pts)
        tck, _ = splprep([pts[:, 0], pts[:, 1]], u=chord, k=3, s=n * float(smoothing) ** 2,
                         per=1 if closed else 0)
        u_fine = np.linspace(0.0, chord[-1], max(4000, 40 * n))
        dx, dy = splev(u_fine, tck, der=1)
        speed = np.hypot(dx, dy)
        s_fine = np.concatenate(([0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * np.diff(u_fine))))
        total = float(s_fine[-1])
        s0, s1 = float(window[0]), float(window[1])
        if s1 < 0.0:
            s1 = total
        if not (0.0 <= s0 < s1 <= total + 1e-9):
            raise ConfigError(f"{path}: window [{window[0]}, {window[1]}] is not inside the path's "
                              f"length [0, {total:.3f}] m (or is empty)")
        m = max(2, math.ceil((s1 - s0) / sample_spacing - 1e-9) + 1)
        check_path_samples(m, str(path), f"the window [{s0:g}, {s1:g}] m at {sample_spacing:g} m spacing")
        s = np.linspace(s0, min(s1, total), m)
        u = np.interp(s, s_fine, u_fine)
        x, y = splev(u, tck)
        dx, dy = splev(u, tck, der=1)
        ddx, ddy = splev(u, tck, der=2)
        heading = np.unwrap(np.arctan2(dy, dx))
        curvature = (dx * ddy - dy * ddx) / np.hypot(dx, dy) ** 3
        rate = np.abs(np.diff(curvature)) / np.diff(s)

        def nearest_point(i: int) -> str:
            j = int(np.argmin(np.hypot(pts[:, 0] - x[i], pts[:, 1] - y[i])))
            return f"near point {j + 1} ({pts[j, 0]:.3f}, {pts[j, 1]:.3f}), s = {s[i]:.1f} m"

        if np.max(np.abs(curvature)) > MAX_POINT_TRACK_CURVATURE:
            i = int(np.argmax(np.abs(curvature)))
            raise ConfigError(f"{path}: curvature {curvature[i]:.3f} 1/m {nearest_point(i)} exceeds "
                              f"{MAX_POINT_TRACK_CURVATURE} 1/m (a {1 / MAX_POINT_TRACK_CURVATURE:.0f} m "
                              "radius); smooth the line or raise the smoothing")
        if len(rate) and np.max(rate) > MAX_POINT_TRACK_CURVATURE_RATE:
            i = int(np.argmax(rate))
            raise ConfigError(f"{path}: curvature changes by {rate[i]:.3f} 1/m per m {nearest_point(i)} "
                              f"(limit {MAX_POINT_TRACK_CURVATURE_RATE}): a spike the MPC cannot follow; "
                              "smooth the line or raise the smoothing")
        track = cls(s - s[0], np.asarray(x), np.asarray(y), heading, curvature)
        track.check_no_doubling_back(str(path), nearest_point)
        return track

    @classmethod
    def from_file(cls, path: str | Path, window: tuple[float, float] = (0.0, -1.0),
                  sample_spacing: float = 0.5, smoothing: float = 0.05, closed: bool = False) -> Track:
        """A clothoid table, an x-y point CSV (by its header) or a GPX/KML centre line (by its
        suffix; :func:`track_file_format`); points go through :meth:`from_points` (``closed``: a
        periodic fit); a table's own closing gap is :meth:`circuit`'s to spread."""
        if track_file_format(path) in ("points", "geo"):
            return cls.from_points(path, window, sample_spacing, smoothing, closed)
        return cls.from_clothoid_table(path, window=window, sample_spacing=sample_spacing)

    def doubling_back(self, min_separation: float = MIN_SELF_SEPARATION_M) -> tuple[int, int, float] | None:
        """(i, j, distance) of the first samples where the path runs back over itself (see
        :data:`MIN_SELF_SEPARATION_M`), None if it never does."""
        s, x, y, h = self._s, self._x, self._y, self._h
        length = float(s[-1])
        found_i, found_j = [], []
        # block by block, keeping only the pairs that run back (memory linear in the samples:
        # close_pair_blocks); neighbours along the path are near each other by construction; so
        # are the start and end of a closed path
        for i, j in close_pair_blocks(x, y, min_separation):
            far = (s[j] - s[i] > 4.0 * min_separation) & ~((s[i] < 10.0) & (s[j] > length - 10.0))
            dh = np.abs(np.angle(np.exp(1j * (h[j] - h[i]))))
            back = far & (dh > math.pi - math.radians(OVERLAP_ANGLE_DEG))
            found_i.append(i[back])
            found_j.append(j[back])
        i = np.concatenate(found_i) if found_i else np.zeros(0, np.int64)
        j = np.concatenate(found_j) if found_j else np.zeros(0, np.int64)
        if not len(i):
            return None
        first = int(np.lexsort((s[j], s[i]))[0])
        a, b = int(i[first]), int(j[first])
        return a, b, float(math.hypot(x[a] - x[b], y[a] - y[b]))

    def check_no_doubling_back(self, source: str, point_name=None) -> None:
        """ConfigError naming both places where the path runs back over itself."""
        found = self.doubling_back()
        if found is None:
            return
        a, b, d = found

        def where(k: int) -> str:
            return point_name(k) if point_name else (f"s = {self._sl[k]:.1f} m "
                                                     f"({self._xl[k]:.2f}, {self._yl[k]:.2f})")
        raise ConfigError(f"{source}: the path runs back over itself: {where(b)} is {d:.2f} m from "
                          f"{where(a)}, going the other way (closer than {MIN_SELF_SEPARATION_M} m "
                          "against its own direction: which leg the car is on would be ambiguous)")

    def circuit(self, laps: int = 1, source: str = "") -> Track:
        """This path as a closed circuit driven ``laps`` times from its start (``scenario.closed``).

        The path must end where it starts: within :data:`CIRCUIT_GAP_M` of its first point, its
        heading a whole number of turns from the first within :data:`CIRCUIT_HEADING_RAD` (zero
        turns too: a figure of eight, as Suzuka with its crossover, turns as much left as right),
        its curvature within :data:`CIRCUIT_CURVATURE_JUMP` (else a
        ConfigError says by how much it misses). The small closing gap is spread linearly over the
        lap (the full Thunderhill table closes to 0.16 m and 1e-4 rad over 4543 m: 4e-5 m per m),
        and the laps are laid end to end into one path whose station counts on across laps. So
        the projection (hinted by the previous station), the previews, the speed profile and the
        end rule work on a circuit unchanged, and a lap boundary is not a discontinuity."""
        if not 1 <= int(laps) <= MAX_CIRCUIT_LAPS:
            raise ConfigError(f"{source}: laps {laps}: a circuit is driven 1 to {MAX_CIRCUIT_LAPS} times")
        check_path_samples(int(laps) * (self._n - 1) + 1, source,
                           f"laps {laps} (--laps, scenario.laps) of {self._n} samples each")
        s, x, y, h, k = self._s, self._x, self._y, self._h, self._k
        length = float(s[-1])
        gap = math.hypot(float(x[-1] - x[0]), float(y[-1] - y[0]))
        turn = float(h[-1] - h[0])
        turns = round(turn / (2.0 * math.pi))
        heading_gap = turn - 2.0 * math.pi * turns
        kappa_jump = abs(float(k[-1] - k[0]))
        if gap > CIRCUIT_GAP_M or abs(heading_gap) > CIRCUIT_HEADING_RAD \
                or kappa_jump > CIRCUIT_CURVATURE_JUMP:
            raise ConfigError(
                f"{source}: not a closed circuit: its end is {gap:.2f} m from its start (limit "
                f"{CIRCUIT_GAP_M} m), its heading turns {turn:.4f} rad ({heading_gap:+.4f} rad from "
                f"{turns} whole turns, limit {CIRCUIT_HEADING_RAD}), its "
                f"curvature jumps {kappa_jump:.4f} 1/m at the joint (limit {CIRCUIT_CURVATURE_JUMP}); "
                "a point track read with scenario.closed is fitted periodic and closes by itself")
        f = s / length
        xc = x - f * float(x[-1] - x[0])
        yc = y - f * float(y[-1] - y[0])
        hc = h - f * heading_gap
        kc = k  # a curvature step at the joint stays (within the limit): spread, it would bend the lap
        full = 2.0 * math.pi * turns
        parts = [(s, xc, yc, hc, kc)]
        for lap in range(1, int(laps)):
            parts.append((s[1:] + lap * length, xc[1:], yc[1:], hc[1:] + lap * full, kc[1:]))
        return Track(*(np.concatenate([pt[i] for pt in parts]) for i in range(5)))

    # --- properties -------------------------------------------------------------------------

    @property
    def length(self) -> float:
        """Arc length of the sampled path (m)."""
        return self._sl[-1]

    @property
    def num_samples(self) -> int:
        return self._n

    @property
    def s_samples(self) -> np.ndarray:
        """Read-only view of the sample arc lengths."""
        return self._s

    def __repr__(self) -> str:
        return (f"Track(length={self.length:.3f} m, samples={self._n}, "
                f"curvature=[{self._k.min():.5g}, {self._k.max():.5g}] 1/m)")

    # --- scalar evaluation (pure Python; the hot path of project) ------------------------------

    def _interval(self, s: float) -> int:
        """-1 before the start, n-1 at/after the end, else the sample interval holding s."""
        return bisect_right(self._sl, s) - 1

    def _eval(self, j: int, s: float) -> tuple[float, float, float, float]:
        """(x, y, heading, curvature) at s, with j = :meth:`_interval` (s) or a neighbour."""
        n = self._n
        if j < 0 or j >= n - 1:  # extension: circle/straight of the end curvature
            b = 0 if j < 0 else n - 1
            u = s - self._sl[b]
            h0, k0 = self._hl[b], self._kl[b]
            half = 0.5 * k0 * u
            chord = u * _sinc(half)
            mid = h0 + half
            return (self._xl[b] + chord * math.cos(mid), self._yl[b] + chord * math.sin(mid),
                    h0 + u * k0, k0)
        u = s - self._sl[j]
        h0, k0, c = self._hl[j], self._kl[j], self._cl[j]
        m = self._ml[j]
        step = u / m
        sx = 0.0
        sy = 0.0
        for p in range(m):
            for xi, w in _GL:
                t = step * (p + xi)
                psi = h0 + t * (k0 + c * t)
                sx += w * math.cos(psi)
                sy += w * math.sin(psi)
        return (self._xl[j] + step * sx, self._yl[j] + step * sy, h0 + u * (k0 + c * u),
                k0 + 2.0 * c * u)

    # --- vectorized queries -----------------------------------------------------------------

    def _index(self, s: np.ndarray) -> np.ndarray:
        return np.searchsorted(self._s, s, side="right") - 1

    def curvature(self, s: Any) -> Any:
        """kappa(s): linear between samples, the end values beyond the ends."""
        if np.ndim(s) == 0:
            return self._eval_scalar(float(s))[3]
        s = np.asarray(s, dtype=np.float64)
        s0, k0, c2 = self._kappa_table
        i = self._s.searchsorted(s, side="right")  # sample interval + 1
        # k0 + (2 c) u with u from the interval's start (beyond the ends: the end's, slope 0)
        return k0[i] + c2[i] * (s - s0[i])

    def curvature_and_slope(self, s: float) -> tuple[float, float]:
        """(kappa(s), dkappa/ds(s)) at one station (1/m, 1/m^2), without the position's quadrature:
        kappa as :meth:`curvature` gives it, dkappa/ds the constant slope of the sample interval
        holding s (the interval starting at s on a sample), 0 beyond the ends."""
        s = float(s)
        j = self._interval(s)
        if j < 0 or j >= self._n - 1:  # extension: the end curvature, held
            return self._kl[0 if j < 0 else self._n - 1], 0.0
        c = self._cl[j]
        return self._kl[j] + 2.0 * c * (s - self._sl[j]), 2.0 * c

    def heading(self, s: Any) -> Any:
        """psi_r(s) (unwrapped): piecewise quadratic; linear in s beyond the ends."""
        if np.ndim(s) == 0:
            return self._eval_scalar(float(s))[2]
        s = np.asarray(s, dtype=np.float64)
        j, u, ext = self._split(s)
        c = np.where(ext, 0.0, self._c[np.minimum(j, self._n - 2)])
        return self._h[j] + u * (self._k[j] + c * u)

    def position(self, s: Any) -> Any:
        """(x, y) on the curve at s; arrays give an ``(..., 2)`` array. Between samples the
        clothoid piece from the previous sample is integrated (5-point Gauss-Legendre)."""
        if np.ndim(s) == 0:
            x, y, _, _ = self._eval_scalar(float(s))
            return np.array((x, y))
        s = np.asarray(s, dtype=np.float64)
        shape = s.shape
        s = s.reshape(-1)
        j, u, ext = self._split(s)
        x = np.empty_like(s)
        y = np.empty_like(s)
        if np.any(ext):
            je, ue = j[ext], u[ext]
            h0, k0 = self._h[je], self._k[je]
            half = 0.5 * k0 * ue
            small = np.abs(half) < _SINC_SMALL
            safe = np.where(small, 1.0, half)
            sinc = np.where(small, 1.0 - half * half / 6.0, np.sin(safe) / safe)
            chord = ue * sinc
            mid = h0 + half
            x[ext] = self._x[je] + chord * np.cos(mid)
            y[ext] = self._y[je] + chord * np.sin(mid)
        inside = ~ext
        if np.any(inside):
            x[inside], y[inside] = self._along_pieces(j[inside], u[inside])
        return np.stack((x, y), axis=-1).reshape(shape + (2,))

    def _along_pieces(self, j: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(x, y) at offset ``u`` along the clothoid piece of each sample ``j`` (5-point
        Gauss-Legendre over the piece's ``_m`` sub-steps): :meth:`position` between samples, and
        :meth:`consistency_error` at the end of every piece."""
        mi = self._m[j]
        x_out = np.empty_like(u)
        y_out = np.empty_like(u)
        for m in np.unique(mi).tolist():
            sel = mi == m
            jj, uu = j[sel], u[sel]
            h0, k0, c = self._h[jj], self._k[jj], self._c[jj]
            step = uu / m
            sx = np.zeros_like(uu)
            sy = np.zeros_like(uu)
            for p in range(m):
                for xi, w in _GL:
                    t = step * (p + xi)
                    psi = h0 + t * (k0 + c * t)
                    sx += w * np.cos(psi)
                    sy += w * np.sin(psi)
            x_out[sel] = self._x[jj] + step * sx
            y_out[sel] = self._y[jj] + step * sy
        return x_out, y_out

    def heading_error(self, yaw: Any, s: Any) -> Any:
        """dpsi = wrap(psi - psi_r(s)) of (10), in [-pi, pi)."""
        if np.ndim(yaw) == 0 and np.ndim(s) == 0:
            return wrap_angle(float(yaw) - self.heading(float(s)))
        d = np.asarray(yaw, dtype=np.float64) - self.heading(np.asarray(s, dtype=np.float64))
        return (d + math.pi) % (2.0 * math.pi) - math.pi

    def _eval_scalar(self, s: float) -> tuple[float, float, float, float]:
        return self._eval(self._interval(s), s)

    def _split(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Base sample index, offset from it, and whether s is on an end extension."""
        j = self._index(s)
        ext = (j < 0) | (j >= self._n - 1)
        j = np.clip(j, 0, self._n - 1)
        return j, s - self._s[j], ext

    # --- projection -------------------------------------------------------------------------

    def project(self, x: float, y: float, s_hint: float | None = None,
                search_radius: float = 50.0) -> Projection:
        """Foot point of (x, y) on the curve: the nearest sample (within ``s_hint`` +-
        ``search_radius`` if a hint is given, else the whole track), then safeguarded Newton on
        the tangency condition ``(p - c(s)) . t(s) = 0`` in the sample interval where it changes
        sign (golden-section search on the distance as the fallback). Before the start or after
        the end the foot point lies on the end extension (closed form). The result depends only
        on (x, y) and the chosen sample, so every process computes the same bits.

        The last answer is kept: in one control period the run's end rule, the classifier and the
        controller each project the same pose from the same hint (their trackers have seen the
        same poses), and the second and third get the first one's result instead of a recount."""
        x = float(x)
        y = float(y)
        key = (x, y, s_hint, search_radius)
        last = self._last_projection
        if last is not None and last[0] == key:
            return last[1]
        proj = self._project(x, y, s_hint, search_radius)
        object.__setattr__(self, "_last_projection", (key, proj))
        return proj

    def _project(self, x: float, y: float, s_hint: float | None, search_radius: float) -> Projection:
        sl = self._sl
        n = self._n
        if s_hint is None:
            lo, hi = 0, n
        else:
            lo = bisect_left(sl, s_hint - search_radius)
            hi = bisect_right(sl, s_hint + search_radius)
            if lo >= n:
                lo = n - 1
            if hi <= lo:
                hi = lo + 1
        dx = self._x[lo:hi] - x
        dy = self._y[lo:hi] - y
        i = lo + int((dx * dx + dy * dy).argmin())
        return self._project_from(i, x, y)

    def _tangency(self, x: float, y: float, i: int) -> float:
        h = self._hl[i]
        return (x - self._xl[i]) * math.cos(h) + (y - self._yl[i]) * math.sin(h)

    def _project_from(self, i: int, x: float, y: float) -> Projection:
        n = self._n
        sl = self._sl
        fi = self._tangency(x, y, i)
        if fi == 0.0:
            return self._result(i, sl[i], x, y)
        if fi > 0.0:
            if i == n - 1:
                return self._project_extension(n - 1, x, y)
            if self._tangency(x, y, i + 1) <= 0.0:
                return self._newton(i, sl[i], sl[i + 1], sl[i], x, y)
            return self._golden(sl[max(i - 1, 0)], sl[i + 1], x, y)
        if i == 0:
            return self._project_extension(0, x, y)
        if self._tangency(x, y, i - 1) >= 0.0:
            return self._newton(i - 1, sl[i - 1], sl[i], sl[i], x, y)
        return self._golden(sl[i - 1], sl[min(i + 1, n - 1)], x, y)

    def _result(self, j: int, s: float, x: float, y: float) -> Projection:
        cx, cy, h, k = self._eval(j, s)
        e = (y - cy) * math.cos(h) - (x - cx) * math.sin(h)
        return Projection(s, e, h, k, cx, cy)

    def _newton(self, j: int, a: float, b: float, s: float, x: float, y: float) -> Projection:
        """Root of f(s) = (p - c(s)).t(s) in [a, b] (f(a) > 0 > f(b)) inside interval j."""
        tol = 1e-12 * max(1.0, abs(s))
        for _ in range(100):
            cx, cy, h, k = self._eval(j, s)
            ct, st = math.cos(h), math.sin(h)
            px, py = x - cx, y - cy
            f = px * ct + py * st
            if f == 0.0:
                break
            if f > 0.0:
                a = s
            else:
                b = s
            fp = k * (py * ct - px * st) - 1.0
            s_new = s - f / fp if fp < 0.0 else a - 1.0
            if not (a <= s_new <= b):
                s_new = 0.5 * (a + b)
            if abs(s_new - s) <= tol or b - a <= tol:
                s = s_new
                break
            s = s_new
        return self._result(j, s, x, y)

    def _golden(self, a: float, b: float, x: float, y: float) -> Projection:
        """Fallback: local minimum of the distance on [a, b] (golden-section search)."""
        g = 0.5 * (math.sqrt(5.0) - 1.0)

        def d2(s: float) -> float:
            cx, cy, _, _ = self._eval_scalar(s)
            return (x - cx) ** 2 + (y - cy) ** 2

        c, d = b - g * (b - a), a + g * (b - a)
        fc, fd = d2(c), d2(d)
        while b - a > 1e-10 * max(1.0, abs(a)):
            if fc <= fd:
                b, d, fd = d, c, fc
                c = b - g * (b - a)
                fc = d2(c)
            else:
                a, c, fc = c, d, fd
                d = a + g * (b - a)
                fd = d2(d)
        s = 0.5 * (a + b)
        return self._result(self._interval(s), s, x, y)

    def _project_extension(self, b: int, x: float, y: float) -> Projection:
        """Foot point on the constant-curvature continuation past sample b (0 or n-1)."""
        h, k = self._hl[b], self._kl[b]
        px, py = x - self._xl[b], y - self._yl[b]
        along = px * math.cos(h) + py * math.sin(h)
        left = py * math.cos(h) - px * math.sin(h)
        u = along if k == 0.0 else math.atan2(along * k, 1.0 - left * k) / k
        s = self._sl[b] + u
        j = -1 if b == 0 else self._n - 1
        if b == 0 and s >= 0.0 or b != 0 and s <= self._sl[b]:
            s = self._sl[b]
            j = 0 if b == 0 else self._n - 1
        return self._result(j, s, x, y)


class FrenetTracker:
    """The Frenet frame of successive poses on one track: each projection starts its search from
    the previous foot point (``s_hint``), so a car is never projected onto a far-away part of a
    track that comes back near itself.

    The one projection every route uses: the in-process runner and the plant node (end rule),
    the metrics (from the measurements or a bag), the classifier (dphi) and the controller
    (s, e, dpsi). Each consumer owns one; fed the same poses in the same order, all of them
    compute the same bits, which is what makes the DDS stack equal the in-process run."""

    def __init__(self, track: Track):
        self.track = track
        self._hint: float | None = None

    def reset(self) -> None:
        self._hint = None

    def project(self, x: float, y: float) -> Projection:
        """Foot point of (x, y), searched around the last one; remembers it."""
        proj = self.track.project(x, y, s_hint=self._hint)
        self._hint = proj.s
        return proj

    def heading_error(self, yaw: float, proj: Projection) -> float:
        """dpsi of (10): vehicle heading minus path heading, wrapped to (-pi, pi]."""
        return wrap_angle(yaw - proj.heading)
