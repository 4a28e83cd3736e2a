"""``ptmpc calibrate``: the condition classifier from data, the paper's Fig. 7 procedure automated.

The paper (IV-A) runs the controller with beta (y2) and the one with beta_ss (y3) over a path
with a wide range of curvature at a_y = 5, 6, 7, 8, 9 m/s^2, divides [0, max] of each
classification variable's RMS into 10 equal segments, compares the two controllers' lateral
deviation "at the same position of the desired path" and counts, per segment, where each one
tracks better (Fig. 7). It reads L1 and L2 off that figure by hand: "when the RMS value for yaw
acceleration is lower than dv1, the majority points (more than 70%) are conducted by controller
with beta, indicating a steady-state condition; beyond 4 dv1 the majority points are conducted by
controller with beta_ss ... The limits ... for other variables can be obtained using the same
criterion."

Here, step by step (every tunable is a ``ptmpc calibrate`` argument, defaults in its help):

1. **Paths** (:func:`generate_path_table`): ``--paths`` seeded random clothoid tables (seed
   ``[--seed, path index]``), written to ``DIR/paths/``: a straight lead-in, then corners whose
   curvature magnitude is log-uniform in ``--kappa-range`` (random sign, so S-bends and compound
   corners occur), reached by a clothoid of curvature rate uniform in ``--rate-range``, held for an
   arc length uniform in ``--arc-range``, and with probability ``--straight-probability`` left to a
   straight of ``--straight-range``; a straight lead-out. The largest curvature must be one the car
   can turn (:func:`~path_tracking_mpc.scenario.check_turnable` of the loaded car).
2. **Runs**: for each a_y level (``--ay``) and path, ``beta`` and ``beta_ss`` on the same path with
   the same speed profile: the ``--scenario`` file with ``combined_acceleration_limit`` = a_y
   and ``longitudinal_deceleration_limit`` = a_y (the paper: peak deceleration = a_c). A level above
   what the car can hold at any speed (:func:`grip_limit`) runs at that limit instead (levels that
   coincide then run once); the profile itself keeps every corner within the car's grip
   (:mod:`~path_tracking_mpc.drive_limits`), so the realized peak a_y is reported per level.
3. **Points** (:func:`window_points`): one point per ``--window-updates`` classifier updates of the
   **beta run**. The RMS values are the classifier's own (``Condition.rms`` at its updates, over
   ``classifier.rms_window``; a group of updates takes the root mean square of theirs): it is the y2
   run the classifier watches when it has to call a transient, since the switched controller runs
   y2 whenever it is steady. The tracking of each controller in the point is the RMS of its lateral
   deviation e over the stations the point's RMS windows cover (beta: its own samples; beta_ss:
   its e interpolated at those stations, "at the same position of the desired path"). The better
   controller is the one with the lower RMS e; a difference below ``--tie-tolerance`` is a tie,
   counted but left out of the win rates. Points where either run had already ended are dropped.
4. **Segments** (:func:`segment_win_rates`): [0, upper] of each variable over all points in
   ``--segments`` equal segments (the paper: 10, upper = the max); per segment the share of decided
   points y3 wins. upper is the ``--range-quantile`` quantile (0.99), the points above it count in
   the last segment: on random paths driven to the grip limit a few windows reach 5-10x the typical
   RMS, and 10 segments of [0, max] left about 90 % of the points in the first one (the shipped
   car, 15 000 points).
5. **Criterion** (:func:`derive_limits`, the paper's own reading of Fig. 7, stated): L1 is the upper
   edge of the lowest run of segments where y2 wins at least ``--steady-share`` (70 %) of the
   points; L2 is the lower edge of the segment from which on y3 wins more than
   ``--transient-share`` (50 %) in every segment up to the top. Segments with fewer than
   ``--min-points`` decided points are skipped. Where L2 would equal L1 (no intermediate segment)
   L2 is the upper edge of that first y3 segment. A variable without both (y3 never holds the
   majority at the top, or y2 does not win the lowest segment) shows no usable trend: its limits
   stay the shipped ones, and the report says so.

6. **The whole classifier** (issue 20; :mod:`.classifier_fit`): the same segments for every
   variable of :data:`~path_tracking_mpc.classifier.VARIABLES` (Table 1's four and the candidates),
   in both directions (a high value meaning y3, or y2) and with both readings of Fig. 7
   (:data:`~.classifier_fit.READINGS`: the paper's 70 % / majority, and 50 % / 90 %); each trend
   found is a term. The terms alone and in pairs, at hysteresis 0 and 0.2, are ranked by an
   open-loop score (each lap stitched window by window from the two runs as the flag picks, over
   min(beta, beta_ss)); the ``--candidates`` best, the paper's Table 1 classifier and Table 1 with
   the limits of step 5, the blends of :data:`~.classifier_fit.BLEND_RAMPS`, each also with y3's
   share raised in curvature transitions (:func:`~.classifier_fit.with_transition`), and each blend gated
   by up to ``--gates`` gates of the plan's grip use with each law of ``--gate-laws``
   (``classifier.gate_law``: and closes the blend to y2 on a lap planned near the grip limit, or
   opens it to y3 on one planned far below it) are then each run as ``switched`` on every training
   and held-out lap, the tracking error stepping between y2 and y3 (``mpc.switch_weight_rate``
   0, IV-B). Then the :data:`RATE_STAGE_CANDIDATES` best on the training roads run again with
   the y3 weight ramped at each nonzero rate of ``--switch-weight-rates`` (:func:`rate_stage`;
   :class:`~path_tracking_mpc.controller.SwitchWeight`). The
   one with the lowest mean ratio of switched RMS e to min(beta, beta_ss) **on the training
   roads** is chosen (a lap switched loses where a fixed mode completes counts
   :data:`LOST_LAP_RATIO`); a tie keeps the paper's.
7. **Held-out roads**: ``--validation-paths`` more random paths of seed ``--seed`` +
   :data:`VALIDATION_SEED_OFFSET`, driven by beta, beta_ss and every candidate, never used to
   choose: their figures (the issue's targets: within 1.02 x and below 0.95 x of min(beta, beta_ss),
   lost laps, max deviation beyond the worse fixed mode, switches per lap) say how the choice
   carries over to roads it did not see.

Outputs: ``DIR/classifier.yaml`` (the chosen classifier as a ``--params`` overlay of every
``classifier.*`` limit, weight and direction, the threshold, the hysteresis and ``mpc.*``'s
switch law, blend scale and weight rate),
``DIR/table1_limits.yaml`` (step 5's four limits alone), ``DIR/calibrate.md``, ``DIR/calibrate.json``,
``DIR/points.csv`` and ``DIR/fig7.png`` (Fig. 7 redrawn), plus Table 3 with every controller as
shipped and the switched one with the chosen classifier.
"""

from __future__ import annotations

import csv
import math
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Callable, Mapping, Sequence

import numpy as np

from .. import json_out
from ..analysis.paper import PAPER_TABLE3, TABLE3_SCENARIOS, paper_classifier_overrides
from ..classifier import PAPER_VARIABLES, VARIABLES, planned_lap_peak, rms_window_steps
from ..config import GATE_LAWS, ConfigError, load_scenario_params
from ..controller import MODES
from ..drive_limits import DriveLimits
from ..metrics import table3_metrics
from ..scenario import Scenario, check_turnable
from ..track import Track
from ..track_files import TABLE_COLUMNS
from . import classifier_fit as fit
from .classifier_fit import derive_limits, segment_win_rates  # noqa: F401 - calibrate's steps 4, 5
from .calibrate_report import format_report, plot_fig7, write_classifier, write_overlay, write_points_csv
from .experiments import run_jobs

#: Table 1 of the paper (L1, L2), for comparison only (the shipped values are config/controller.yaml)
PAPER_TABLE1 = {"yaw_acceleration": (0.25, 1.0), "lateral_jerk": (3.33, 10.0),
                "velocity_heading_error": (0.013, 0.04), "velocity_heading_error_rate": (0.03, 0.08)}
CONTROLLERS = ("beta", "beta_ss")   # y2, y3


#: draws of one random path before calibrate gives up (see calibrate(), step 1)
MAX_PATH_ATTEMPTS = 20


#: the variable calibrate tries as the gate of its blends (classifier.gate_variable)
GATE_VARIABLE = "planned_grip_utilization"


def limit_key(variable: str) -> str:
    return f"classifier.{variable}_limits"


@dataclass(frozen=True)
class CalibrateOptions:
    """Everything ``ptmpc calibrate`` varies (the defaults are the CLI's, see :func:`add_arguments`)."""

    paths: int
    path_length: float
    kappa_range: tuple[float, float]
    rate_range: tuple[float, float]
    arc_range: tuple[float, float]
    straight_range: tuple[float, float]
    straight_probability: float
    lead_length: float
    ay_levels: tuple[float, ...]
    scenario: str
    segments: int
    range_quantile: float
    min_points: int
    steady_share: float
    transient_share: float
    tie_tolerance: float
    window_updates: int
    seed: int
    table3: bool
    validation_paths: int = 3
    candidates: int = 3
    gates: int = 1
    gate_laws: tuple[str, ...] = GATE_LAWS   # classifier.gate_law of each gated blend
    #: mpc.switch_weight_rate (1/s) of the second stage: the best RATE_STAGE_CANDIDATES classifiers
    #: of the first (every one at rate 0, the paper's step) checked again at each nonzero rate
    switch_weight_rates: tuple[float, ...] = (0.0,)

    def check(self) -> None:
        def need(cond: bool, msg: str) -> None:
            if not cond:
                raise ConfigError(f"calibrate: {msg}")

        need(self.paths >= 1, f"--paths must be >= 1, got {self.paths}")
        need(self.path_length > 0, f"--path-length must be positive, got {self.path_length}")
        for name, (lo, hi) in (("kappa-range", self.kappa_range), ("rate-range", self.rate_range),
                               ("arc-range", self.arc_range), ("straight-range", self.straight_range)):
            need(0 < lo <= hi and math.isfinite(hi), f"--{name} needs 0 < LO <= HI, got {lo} {hi}")
        need(0.0 <= self.straight_probability <= 1.0, "--straight-probability must be in [0, 1]")
        need(self.lead_length > 0, "--lead-length must be positive")
        need(len(self.ay_levels) >= 1 and all(a > 0 for a in self.ay_levels), "--ay needs positive levels")
        need(self.segments >= 2, f"--segments must be >= 2, got {self.segments}")
        need(0.5 <= self.range_quantile <= 1.0,
             f"--range-quantile must be in [0.5, 1], got {self.range_quantile}")
        need(self.min_points >= 1, "--min-points must be >= 1")
        need(0.5 <= self.steady_share < 1.0, "--steady-share must be in [0.5, 1)")
        need(0.0 < self.transient_share < 1.0, "--transient-share must be in (0, 1)")
        need(1.0 - self.steady_share < self.transient_share,
             "--transient-share must exceed 1 - --steady-share (a segment cannot be both)")
        need(self.tie_tolerance >= 0.0, "--tie-tolerance must be >= 0")
        need(self.window_updates >= 1, "--window-updates must be >= 1")
        need(self.validation_paths >= 1, f"--validation-paths must be >= 1, got {self.validation_paths}")
        need(self.candidates >= 1, f"--candidates must be >= 1, got {self.candidates}")
        need(self.gates >= 0, f"--gates must be >= 0, got {self.gates}")
        need(len(self.gate_laws) >= 1 and set(self.gate_laws) <= set(GATE_LAWS)
             and len(set(self.gate_laws)) == len(self.gate_laws),
             f"--gate-laws needs distinct laws of {list(GATE_LAWS)}, got {list(self.gate_laws)}")
        need(len(self.switch_weight_rates) >= 1 and all(math.isfinite(r) and 0.0 <= r <= 1000.0
                                                         for r in self.switch_weight_rates)
             and len(set(self.switch_weight_rates)) == len(self.switch_weight_rates),
             "--switch-weight-rates needs distinct rates in [0, 1000] 1/s, "
             f"got {list(self.switch_weight_rates)}")


# --- 1. paths ------------------------------------------------------------------------------------


def generate_path_table(seed: int | Sequence[int], length: float, kappa_range: tuple[float, float],
                        rate_range: tuple[float, float], arc_range: tuple[float, float],
                        straight_range: tuple[float, float], straight_probability: float,
                        lead_length: float) -> np.ndarray:
    """A random clothoid table (``(n, 5)``, :data:`~path_tracking_mpc.track_files.TABLE_COLUMNS`), the
    same for the same arguments; curvature continuous (every transition is a clothoid), corner
    curvature magnitudes log-uniform in ``kappa_range``, transition rates |dkappa/ds| at most
    ``rate_range[1]``. About ``length`` m long (the corner that crosses it is finished, then a
    lead-out of ``lead_length``)."""
    rng = np.random.default_rng(seed)
    k_lo, k_hi = (float(v) for v in kappa_range)
    rows: list[tuple[float, float, float]] = []

    def add(seg_len: float, k0: float, k1: float) -> None:
        rows.append((float(seg_len), float(k0), float(k1)))

    def transition(k0: float, k1: float) -> None:
        rate = rng.uniform(*rate_range)
        add(max(abs(k1 - k0) / rate, 1.0), k0, k1)

    add(lead_length, 0.0, 0.0)
    k = 0.0
    while sum(r[0] for r in rows) < length:
        magnitude = float(np.exp(rng.uniform(math.log(k_lo), math.log(k_hi))))
        target = magnitude if rng.random() < 0.5 else -magnitude
        transition(k, target)
        k = target
        add(rng.uniform(*arc_range), k, k)
        if rng.random() < straight_probability:
            transition(k, 0.0)
            k = 0.0
            add(rng.uniform(*straight_range), 0.0, 0.0)
    if k != 0.0:
        transition(k, 0.0)
    add(lead_length, 0.0, 0.0)
    lengths = np.array([r[0] for r in rows])
    starts = np.concatenate(([0.0], np.cumsum(lengths)[:-1]))
    return np.array([(i, r[0], s, r[1], r[2]) for i, (r, s) in enumerate(zip(rows, starts))], dtype=float)


def draw_roads(opts: "CalibrateOptions", out_dir: Path, sample_spacing: float) -> list[tuple[Path, Track]]:
    """``opts.paths`` seeded random paths as clothoid tables in ``out_dir``, each a usable road.
    A random path that runs back over itself (``Track.doubling_back``: about 1 in 7 of them) is
    no road: it is drawn again from the next sub-seed ``[seed, i, attempt]``, so any seed gives
    ``opts.paths`` roads (the first draw keeps ``[seed, i]``)."""
    roads = []
    for i in range(opts.paths):
        for attempt in range(MAX_PATH_ATTEMPTS):
            table = generate_path_table([opts.seed, i] + ([attempt] if attempt else []), opts.path_length,
                                        opts.kappa_range, opts.rate_range, opts.arc_range,
                                        opts.straight_range, opts.straight_probability, opts.lead_length)
            f = write_clothoid_table(Path(out_dir) / f"path_{i:02d}.csv", table)
            track = Track.from_clothoid_table(f, sample_spacing=sample_spacing)
            if track.doubling_back() is None:
                break
        else:
            raise ConfigError(f"path {i}: {MAX_PATH_ATTEMPTS} random paths in a row ran back over "
                              "themselves; widen --kappa-range or shorten --path-length")
        roads.append((f, track))
    return roads


def write_clothoid_table(path: Path, table: np.ndarray) -> Path:
    """The table as the shipped CSV format (``segment,length_m,start_s_m,kappa_start_per_m,...``)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(TABLE_COLUMNS)
        for row in table:
            w.writerow([int(row[0])] + [repr(float(v)) for v in row[1:]])
    return path


# --- 2. runs -------------------------------------------------------------------------------------


def grip_limit(params) -> float:
    """The largest a_y (m/s^2) the car holds at any speed up to the scenario's max_speed: the
    drive model's :meth:`~path_tracking_mpc.drive_limits.DriveLimits.max_lateral_acceleration_holding_speed`
    at full capability when the profile uses it, else mu g."""
    v = params.vehicle
    if not params.speed_profile.drive_limits_enabled:
        return v.friction_coefficient * v.gravity
    speeds = np.linspace(2.0, max(params.scenario.max_speed, 2.0), 60)
    full = DriveLimits.from_params(params).full_capability
    return float(np.max(full.max_lateral_acceleration_holding_speed(speeds)))


def run_levels(asked: Sequence[float], limit: float) -> list[dict]:
    """Each asked a_y level and the one it runs at: itself, or the car's limit (floored to 0.05
    m/s^2) above it; a level that then coincides with an earlier one is not run again."""
    out, seen = [], set()
    cap = math.floor(limit / 0.05) * 0.05
    for a in asked:
        run = float(a) if a <= cap else round(cap, 2)
        out.append({"asked": float(a), "run": run, "capped": run != float(a), "duplicate": run in seen})
        seen.add(run)
    return out


def level_overrides(a_y: float) -> dict:
    """The scenario at lateral acceleration a_y: a_c of (34) and the peak deceleration = a_y."""
    return {"scenario.combined_acceleration_limit": float(a_y),
            "scenario.longitudinal_deceleration_limit": float(a_y)}


# --- 3. points -----------------------------------------------------------------------------------


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


def window_points(beta, beta_ss, window_steps: int, window_updates: int) -> dict[str, np.ndarray]:
    """Points of one (beta, beta_ss) pair of runs
    (:class:`~path_tracking_mpc.studies.experiments.RunSummary`):
    ``rms`` (n, len(VARIABLES)), the classifier's RMS of the beta run (every variable of
    :data:`~path_tracking_mpc.classifier.VARIABLES`), ``e_beta`` and ``e_beta_ss`` (n,), each
    controller's RMS lateral deviation over the same stations, ``station`` (n,), the end of each
    point, and ``rows``, each point's rows of the beta run's trace. See the module docstring
    (step 3)."""
    sw = beta.switched
    rms = np.asarray(sw["rms"], dtype=float).reshape(-1, len(VARIABLES))
    updates = np.flatnonzero(np.asarray(sw["updated"], dtype=bool))
    updates = updates[updates >= window_steps - 1]           # a full RMS window behind it
    st_b = np.asarray(beta.trace.station, dtype=float)
    e_b = np.asarray(beta.trace.lateral_error, dtype=float)
    st_s = np.maximum.accumulate(np.asarray(beta_ss.trace.station, dtype=float))
    e_s = np.asarray(beta_ss.trace.lateral_error, dtype=float)
    out: dict[str, list] = {"rms": [], "e_beta": [], "e_beta_ss": [], "station": [], "rows": []}
    for g in range(0, len(updates) - window_updates + 1, window_updates):
        group = updates[g:g + window_updates]
        rows = np.unique(np.concatenate([np.arange(u - window_steps + 1, u + 1) for u in group]))
        s = st_b[rows]
        if s.max() > st_s[-1]:       # beta_ss ended (or stopped) before this point
            break
        out["rms"].append(np.sqrt(np.mean(rms[group] ** 2, axis=0)))
        out["e_beta"].append(_rms(e_b[rows]))
        out["e_beta_ss"].append(_rms(np.interp(s, st_s, e_s)))
        out["station"].append(float(s.max()))
        out["rows"].append(rows)
    return {"rows": out["rows"], "rms": np.array(out["rms"], dtype=float).reshape(-1, len(VARIABLES)),
            "e_beta": np.array(out["e_beta"], dtype=float),
            "e_beta_ss": np.array(out["e_beta_ss"], dtype=float),
            "station": np.array(out["station"], dtype=float)}


# --- the whole procedure ---------------------------------------------------------------------------

#: the held-out roads' seed is ``--seed`` + this (calibrate never trains on them)
VALIDATION_SEED_OFFSET = 10_000
#: a lap the switched controller loses where a fixed mode completes it counts as this ratio
LOST_LAP_RATIO = 10.0
#: issue 20's targets: switched RMS e within TARGET_WITHIN x and below TARGET_BELOW x min(beta, beta_ss)
TARGET_WITHIN, TARGET_BELOW = 1.02, 0.95


def _job_overrides(base: Mapping, track_file: Path, a_y: float) -> dict:
    return {**base, "scenario.track_file": str(track_file.resolve()), "scenario.window": [0.0, -1.0],
            **level_overrides(a_y)}


def lap_ratio(switched: Mapping, beta: Mapping, beta_ss: Mapping) -> dict:
    """One lap of the closed-loop check: the switched RMS e over min(beta, beta_ss) of the fixed
    modes that completed, the max deviations, and whether switched lost a lap a fixed mode
    completed (then the ratio is :data:`LOST_LAP_RATIO`). Each argument: ``completed``, ``rms``,
    ``max`` of a run."""
    fixed = [r for r in (beta, beta_ss) if r["completed"]]
    out = {"switched_rms": switched["rms"] if switched["completed"] else None,
           "best_fixed_rms": min(r["rms"] for r in fixed) if fixed else None,
           "worse_fixed_max": max(r["max"] for r in fixed) if fixed else None,
           "switched_max": switched["max"] if switched["completed"] else None,
           "lost": bool(fixed) and not switched["completed"]}
    if not fixed:
        out["ratio"] = None
    elif not switched["completed"]:
        out["ratio"] = LOST_LAP_RATIO
    else:
        out["ratio"] = switched["rms"] / out["best_fixed_rms"] if out["best_fixed_rms"] > 0 else 1.0
    return out


def _completed_rms(r) -> float | None:
    """A fixed mode's RMS e on a lap, None if it left the road (the lap-level gate's reading)."""
    row = _run_row(r)
    return row["rms"] if row["completed"] else None


def _run_row(r) -> dict:
    m = table3_metrics(r.trace)
    flags = np.asarray(r.switched["switch_flag"], dtype=int)
    return {"completed": m["completed"], "end_reason": m["end_reason"], "rms": m["rms_dev_m"],
            "max": m["max_dev_m"], "switches": int(np.count_nonzero(np.diff(flags))) if flags.size > 1 else 0}


def calibrate(out: Path, opts: CalibrateOptions, overrides: Mapping | None = None, plant: str | None = None,
              workers: int = 2, progress: Callable | None = None) -> dict:
    """Run the procedure (module docstring) and write every output file into ``out``; returns the
    content of ``calibrate.json``."""
    t0 = time.perf_counter()
    opts.check()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    base = dict(overrides or {})
    params = load_scenario_params(opts.scenario, base)
    cp = params.classifier
    shipped = {v: tuple(float(x) for x in params[limit_key(v)]) for v in VARIABLES}

    # 1. paths: the training roads, and the held-out roads of another seed
    spacing = params.scenario.track_sample_spacing
    path_files, held_out = [], []
    for dest, o, sub in ((path_files, opts, "paths"),
                         (held_out, replace(opts, seed=opts.seed + VALIDATION_SEED_OFFSET,
                                            paths=opts.validation_paths), "validation_paths")):
        for f, track in draw_roads(o, out / sub, spacing):
            check_turnable(track, params.vehicle.wheelbase, params.vehicle.steering_angle_limit, str(f))
            dest.append((f, track))

    # 2. runs: beta and beta_ss on every road and level
    limit = grip_limit(params)
    levels = run_levels(opts.ay_levels, limit)
    run_ay = sorted({lv["run"] for lv in levels})
    laps = [(kind, a_y, i) for kind, roads in (("train", path_files), ("held_out", held_out))
            for a_y in run_ay for i in range(len(roads))]
    road_of = {"train": path_files, "held_out": held_out}
    jobs = [(opts.scenario, mode, _job_overrides(base, road_of[k][i][0], a_y), plant)
            for k, a_y, i in laps for mode in CONTROLLERS]
    results = run_jobs(jobs, workers, progress)
    runs = {(lap, mode): r for lap, (mode, r) in zip([lp for lp in laps for _ in CONTROLLERS],
                                                     zip(CONTROLLERS * len(laps), results))}

    # 3. points (training roads only)
    window_steps = rms_window_steps(cp, params.mpc.sample_time)
    cols: dict[str, list] = {"a_y": [], "path": [], "station": [], "rms": [], "e_beta": [], "e_beta_ss": [],
                             "lap": []}
    run_rows = []
    peak_ay: dict[float, float] = {}
    lap_plans = []  # the training laps' planned peak grip use and who won them, for the lap-level gate
    grip_acceleration = params.vehicle.friction_coefficient * params.vehicle.gravity
    for n_lap, lap in enumerate(laps):
        kind, a_y, i = lap
        rb, rs = runs[(lap, "beta")], runs[(lap, "beta_ss")]
        track = road_of[kind][i][1]
        if kind == "train":
            pts = window_points(rb, rs, window_steps, opts.window_updates)
            n = len(pts["e_beta"])
            cols["a_y"] += [a_y] * n
            cols["path"] += [i] * n
            cols["lap"] += [n_lap] * n
            for k in ("station", "e_beta", "e_beta_ss"):
                cols[k] += pts[k].tolist()
            cols["rms"] += pts["rms"].tolist()
        else:
            n = None
        # the lap's planned peak as the classifier reads it (the profile's whole grid), not from the
        # run's trace, which covers only what was driven of a lost lap
        plan = Scenario.from_params(load_scenario_params(opts.scenario,
                                                         _job_overrides(base, road_of[kind][i][0], a_y)))
        lap_peak = planned_lap_peak(plan.track, plan.profile, grip_acceleration)
        peak_ay[a_y] = max(peak_ay.get(a_y, 0.0), lap_peak * grip_acceleration)
        if kind == "train":
            lap_plans.append({"level": a_y, "peak": lap_peak,
                              "beta": _completed_rms(rb), "beta_ss": _completed_rms(rs)})
        for mode, r in (("beta", rb), ("beta_ss", rs)):
            run_rows.append({"roads": kind, "a_y": a_y, "path": i, "mode": mode,
                             "end_reason": r.trace.end_reason,
                             "rms_dev_m": _rms(r.trace.lateral_error),
                             "max_dev_m": float(np.max(np.abs(r.trace.lateral_error))),
                             "length_m": float(track.length), "points": n})
    rms = np.array(cols["rms"], dtype=float).reshape(-1, len(VARIABLES))
    e_b = np.array(cols["e_beta"], dtype=float)
    e_s = np.array(cols["e_beta_ss"], dtype=float)
    lap_ids = np.array(cols["lap"], dtype=int)
    if rms.shape[0] == 0:
        raise ConfigError("calibrate: no points (every run ended before its first classifier window)")

    # 4./5. segments and Table 1's limits (the paper's procedure for its four variables)
    variables = {}
    for v in PAPER_VARIABLES:
        j = VARIABLES.index(v)
        seg = segment_win_rates(rms[:, j], e_b, e_s, opts.segments, opts.tie_tolerance, opts.range_quantile)
        decided = [a + b for a, b in zip(seg["y2_wins"], seg["y3_wins"])]
        lim = derive_limits(seg["edges"], seg["y3_win_rate"], decided, opts.min_points, opts.steady_share,
                            opts.transient_share)
        used = (lim["L1"], lim["L2"]) if lim["status"] == "calibrated" else shipped[v]
        variables[v] = {"segments": seg, **lim, "shipped": list(shipped[v]), "paper": list(PAPER_TABLE1[v]),
                        "limits": [float(used[0]), float(used[1])], "max_rms": float(rms[:, j].max())}
    table1_overlay = {limit_key(v): variables[v]["limits"] for v in PAPER_VARIABLES}
    write_overlay(out / "table1_limits.yaml", table1_overlay, variables)

    # 6. the whole classifier: terms, the open-loop search, then every candidate in closed loop
    terms, term_table = fit.derive_terms(rms, e_b, e_s, segments=opts.segments,
                                         tie_tolerance=opts.tie_tolerance, range_quantile=opts.range_quantile,
                                         min_points=opts.min_points)
    terms += fit.split_terms(rms, lap_ids, e_b, e_s)
    found = fit.search(terms, rms, lap_ids, e_b, e_s, top=opts.candidates)
    paper = paper_classifier_overrides()
    candidates = [("paper Table 1", paper, None),
                  ("Table 1, derived limits", {**paper, **table1_overlay}, None)]
    candidates += [(c.label, c.overlay(shipped), c) for c in found]
    # blends (mpc.switch_law blend): the weight of y3 ramps down with the grip used. From the
    # physics, not the fit: y3's offset beta_ss is the model's (13), whose error grows toward the
    # grip limit, while y2's measured beta lags (docs/paper_notes.md, "The switch that pays")
    blends = []
    for q_lo, q_hi, scale in fit.BLEND_RAMPS:
        t = fit.span_term(rms, "grip_utilization", -1, (q_lo, q_hi))
        if t is not None:
            blends.append(fit.Candidate(((t, 1.0),), switch_law="blend", blend_scale=scale))
    blends = fit.with_transition(blends, rms)   # ... and each with y3's share raised in curvature transitions
    # ... and each blend gated (classifier.gate_variable) by the plan's grip use, falling, with the
    # limits its terms got from the fit, by each law of --gate-laws (classifier.gate_law): and, the
    # switch closed where the lap is planned near the grip limit, before the corner; or, opened to
    # y3 where the lap is planned far below it (classifier.py, "The gate")
    lap_gate = fit.lap_level_gate(lap_plans, GATE_VARIABLE)
    gates = ([lap_gate] if lap_gate is not None else []) + fit.gate_terms(terms, GATE_VARIABLE, opts.gates)
    gates = gates[:opts.gates]
    for c in fit.gated_blends(blends, gates, opts.gate_laws):
        candidates.append((c.label, c.overlay(shipped), c))
    # every candidate at rate 0 (the paper's step of the tracking error), stated in its overlay
    candidates = [(label, {**ov, RATE_KEY: 0.0}, cand) for label, ov, cand in candidates]

    def closed_loop(cands) -> list[dict]:
        sw_jobs = [(opts.scenario, "switched", {**_job_overrides(base, road_of[k][i][0], a_y), **ov}, plant)
                   for _, ov, _ in cands for k, a_y, i in laps]
        sw_results = run_jobs(sw_jobs, workers, progress)
        rows = []
        for c_i, (label, ov, cand) in enumerate(cands):
            per_lap = []
            for l_i, lap in enumerate(laps):
                sw = _run_row(sw_results[c_i * len(laps) + l_i])
                row = lap_ratio(sw, _run_row(runs[(lap, "beta")]), _run_row(runs[(lap, "beta_ss")]))
                per_lap.append({"roads": lap[0], "a_y": lap[1], "path": lap[2], **row,
                                "switches": sw["switches"], "end_reason": sw["end_reason"]})
            rows.append({"label": label, "overlay": ov,
                         "open_loop": dict(cand.details) if cand is not None and cand.details else None,
                         "train": _ratio_stats([r for r in per_lap if r["roads"] == "train"]),
                         "held_out": _ratio_stats([r for r in per_lap if r["roads"] == "held_out"]),
                         "laps": per_lap})
        return rows

    cand_rows = closed_loop(candidates)
    # 7. the weight's rate (mpc.switch_weight_rate): a step of the tracking error from y2 to y3 is
    # a step of beta - beta_ss in the error the MPC weighs most; the best classifiers on the
    # training roads, checked again with w ramped at each nonzero rate of --switch-weight-rates
    cand_rows += closed_loop(rate_stage(cand_rows, candidates, opts.switch_weight_rates))
    chosen = choose(cand_rows)
    overlay = cand_rows[chosen]["overlay"]
    write_classifier(out / "classifier.yaml", overlay, cand_rows[chosen], opts)

    decided_all = np.abs(e_b - e_s) > opts.tie_tolerance
    summary = {
        "options": asdict(opts), "plant": plant or params["plant.model"],
        "car": {"mass": params.vehicle.mass, "friction_coefficient": params.vehicle.friction_coefficient,
                "wheelbase": params.vehicle.wheelbase},
        "params_files_overrides": sorted(base),
        "classifier": {"rms_window_s": cp.rms_window, "buffer_time_s": cp.buffer_time,
                       "window_steps": window_steps},
        "grip_limit_mps2": limit,
        "levels": [{**lv, "profile_peak_ay_mps2": peak_ay.get(lv["run"])} for lv in levels],
        "lap_plans": lap_plans,
        "runs": run_rows,
        "points": int(rms.shape[0]), "decided_points": int(decided_all.sum()),
        "y3_win_share": float(np.mean(e_s[decided_all] < e_b[decided_all])) if decided_all.any() else None,
        "y3_win_share_by_level": _share_by_level(np.array(cols["a_y"]), e_b, e_s, decided_all),
        "variables": variables, "table1_overlay": table1_overlay,
        "terms": term_table, "candidates": cand_rows, "chosen": cand_rows[chosen]["label"],
        "overlay": overlay,
    }
    write_points_csv(out / "points.csv", cols)
    plot_fig7(out / "fig7.png", variables, opts)

    # Table 3: every controller as shipped, and switched with the derived classifier
    if opts.table3:
        jobs_t3, keys_t3 = _table3_jobs(base, plant, None)
        jobs_cal, keys_cal = _table3_jobs(base, plant, overlay)
        res = run_jobs(jobs_t3 + jobs_cal, workers, progress)
        summary["table3"] = table3_rows(dict(zip(keys_t3, res[:len(jobs_t3)])),
                                        dict(zip(keys_cal, res[len(jobs_t3):])))
    summary["wall_time_s"] = time.perf_counter() - t0
    (out / "calibrate.json").write_text(json_out.dumps(summary, indent=2))
    (out / "calibrate.md").write_text(format_report(summary))
    return summary


def _ratio_stats(rows: Sequence[Mapping]) -> dict:
    """The targets of issue 20 over some laps: mean ratio (the selection's measure), laps within
    1.02 x and below 0.95 x min(beta, beta_ss), lost laps, max deviation beyond the worse fixed mode."""
    r = [x for x in rows if x["ratio"] is not None]
    ratios = [x["ratio"] for x in r]
    return {"laps": len(r), "mean_ratio": float(np.mean(ratios)) if ratios else float("inf"),
            "within_1_02": sum(x <= TARGET_WITHIN for x in ratios),
            "below_0_95": sum(x <= TARGET_BELOW for x in ratios),
            "lost": sum(x["lost"] for x in r),
            "max_dev_beyond_worse_fixed": sum(1 for x in r if x["switched_max"] is not None
                                              and x["switched_max"] > x["worse_fixed_max"]),
            "switches_per_lap": float(np.mean([x["switches"] for x in r])) if r else None}


def _share_by_level(a_y: np.ndarray, e_b: np.ndarray, e_s: np.ndarray, decided: np.ndarray) -> dict:
    """a_y -> share of the decided points y3 (beta_ss) tracks better in."""
    out = {}
    for a in np.unique(a_y):
        m = (a_y == a) & decided
        out[f"{a:g}"] = float(np.mean(e_s[m] < e_b[m])) if m.any() else None
    return out


def _table3_jobs(base: Mapping, plant: str | None, overlay: Mapping | None):
    """Table 3's runs: every controller with the shipped limits (``overlay`` None), or only the
    switched one with the ``overlay`` (the others do not read ``classifier.*``)."""
    modes = MODES if overlay is None else ("switched",)
    o = dict(base) if overlay is None else {**base, **overlay}
    keys = [(sc, m) for sc in TABLE3_SCENARIOS for m in modes]
    return [(sc, m, o, plant) for sc, m in keys], keys


def table3_rows(shipped: Mapping, calibrated: Mapping) -> list[dict]:
    """Rows of the Table 3 comparison: each controller with the shipped limits, then the switched
    one with the calibrated limits, with the paper's figures beside."""
    rows = []
    for sc in TABLE3_SCENARIOS:
        for m, limits, r in [(m, "shipped", shipped[(sc, m)]) for m in MODES] + [
                ("switched", "calibrated", calibrated[(sc, "switched")])]:
            met = table3_metrics(r.trace, r.qp_status_counts)
            flags = np.asarray(r.switched["switch_flag"], dtype=float)
            alpha = np.asarray(r.switched["alpha"], dtype=float)
            rows.append({"scenario": sc, "controller": m, "limits": limits if m == "switched" else "-",
                         "max_dev_m": met["max_dev_m"], "rms_dev_m": met["rms_dev_m"],
                         "std_yaw_rate_radps": met["std_yaw_rate_radps"], "completed": met["completed"],
                         "transient_share": float(flags.mean()) if m == "switched" and flags.size else None,
                         "max_alpha": float(alpha.max()) if m == "switched" and alpha.size else None,
                         "paper": list(PAPER_TABLE3[sc][m])})
    return rows


# --- outputs ---------------------------------------------------------------------------------------


# --- CLI ---------------------------------------------------------------------------------------------


def add_arguments(p) -> None:
    """``ptmpc calibrate`` arguments; every default is stated in the help."""
    d = "(default %(default)s)"
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--params", nargs="+", metavar="FILE",
                   help="ROS parameter files applied over the shipped ones (another car, other tuning)")
    p.add_argument("--plant", choices=["bicycle", "double_track"], help="plant model (default: plant.model)")
    p.add_argument("--workers", type=int, default=2, help=f"runs at a time {d}")
    p.add_argument("--seed", type=int, default=1, help=f"seed of the random paths {d}")
    p.add_argument("--paths", type=int, default=4, help=f"number of random training paths {d}")
    p.add_argument("--path-length", type=float, default=1200.0, help=f"length of each path (m) {d}")
    p.add_argument("--kappa-range", type=float, nargs=2, default=[0.003, 0.05], metavar=("LO", "HI"),
                   help=f"corner curvature magnitudes, log-uniform (1/m) {d}")
    p.add_argument("--rate-range", type=float, nargs=2, default=[0.0003, 0.006], metavar=("LO", "HI"),
                   help=f"clothoid curvature rates |dkappa/ds|, uniform (1/m^2) {d}")
    p.add_argument("--arc-range", type=float, nargs=2, default=[10.0, 120.0], metavar=("LO", "HI"),
                   help=f"constant-curvature arc lengths (m) {d}")
    p.add_argument("--straight-range", type=float, nargs=2, default=[20.0, 150.0], metavar=("LO", "HI"),
                   help=f"straight lengths between corners (m) {d}")
    p.add_argument("--straight-probability", type=float, default=0.4,
                   help=f"chance of a straight after a corner (else the next corner follows) {d}")
    p.add_argument("--lead-length", type=float, default=60.0, help=f"straight lead-in and lead-out (m) {d}")
    p.add_argument("--ay", type=float, nargs="+", default=[5.0, 6.5, 8.0], metavar="A",
                   help=f"lateral acceleration levels (m/s^2), a_c of the profile (paper: 5 6 7 8 9) {d}")
    p.add_argument("--scenario", default="aggressive",
                   help=f"scenario file for the profile's other limits (jerk, drive, max speed) {d}")
    p.add_argument("--segments", type=int, default=10, help=f"equal segments of [0, max RMS] (paper: 10) {d}")
    p.add_argument("--range-quantile", type=float, default=0.99,
                   help="the segments span [0, this quantile of the variable's RMS]; points above count in "
                        f"the last segment (paper: 1 = [0, max]) {d}")
    p.add_argument("--min-points", type=int, default=20,
                   help=f"segments with fewer decided points are skipped by the criterion {d}")
    p.add_argument("--steady-share", type=float, default=0.7,
                   help=f"L1: y2 wins at least this share of the lowest segments (paper: 70 %%) {d}")
    p.add_argument("--transient-share", type=float, default=0.5,
                   help=f"L2: y3 wins more than this share from there to the top (paper: majority) {d}")
    p.add_argument("--tie-tolerance", type=float, default=0.001,
                   help=f"RMS e difference (m) below which a point is a tie {d}")
    p.add_argument("--window-updates", type=int, default=1,
                   help=f"classifier updates per point (1: one update, classifier.buffer_time) {d}")
    p.add_argument("--validation-paths", type=int, default=3,
                   help=f"held-out random paths (seed --seed + {VALIDATION_SEED_OFFSET}), never trained "
                        f"on {d}")
    p.add_argument("--candidates", type=int, default=2,
                   help=f"best open-loop classifiers checked in closed loop, beside Table 1's {d}")
    p.add_argument("--gates", type=int, default=1,
                   help=f"gates of the blends from the fit's terms of {GATE_VARIABLE} (0: no gated blend)")
    p.add_argument("--gate-laws", nargs="+", choices=GATE_LAWS, default=list(GATE_LAWS), metavar="LAW",
                   help=f"classifier.gate_law of each gated blend, each scored: {' / '.join(GATE_LAWS)} {d}")
    p.add_argument("--switch-weight-rates", nargs="+", type=float, default=[0.0, 1.0, 2.0], metavar="R",
                   help=f"mpc.switch_weight_rate (1/s) of the second stage: the best "
                        f"{RATE_STAGE_CANDIDATES} classifiers checked again at each nonzero R {d}")
    p.add_argument("--no-table3", action="store_true", help="skip the Table 3 rerun")


#: the overlay key of the switch weight's rate, and how many first-stage classifiers get each rate
RATE_KEY = "mpc.switch_weight_rate"
RATE_STAGE_CANDIDATES = 3


def rate_stage(cand_rows: Sequence[Mapping], candidates: Sequence[tuple],
               rates: Sequence[float]) -> list[tuple]:
    """The second stage's candidates: the best :data:`RATE_STAGE_CANDIDATES` first-stage ones by
    the training roads' mean ratio (never the held-out roads), each at every nonzero rate."""
    best = sorted(range(len(cand_rows)), key=lambda k: cand_rows[k]["train"]["mean_ratio"])
    out = []
    for k in best[:RATE_STAGE_CANDIDATES]:
        label, ov, cand = candidates[k]
        out += [(f"{label}, w rate {r:g} 1/s", {**ov, RATE_KEY: float(r)}, cand) for r in rates if r > 0.0]
    return out


def choose(cand_rows: Sequence[Mapping]) -> int:
    """The candidate calibrate ships: the lowest mean ratio on the training roads alone (never the
    held-out ones); a tie keeps the earlier (the paper's classifier first, the and law before or)."""
    return min(range(len(cand_rows)), key=lambda k: cand_rows[k]["train"]["mean_ratio"])


def options_from_args(args) -> CalibrateOptions:
    return CalibrateOptions(
        paths=args.paths, path_length=args.path_length, kappa_range=tuple(args.kappa_range),
        rate_range=tuple(args.rate_range), arc_range=tuple(args.arc_range),
        straight_range=tuple(args.straight_range), straight_probability=args.straight_probability,
        lead_length=args.lead_length, ay_levels=tuple(args.ay), scenario=args.scenario,
        segments=args.segments, range_quantile=args.range_quantile, min_points=args.min_points,
        steady_share=args.steady_share,
        transient_share=args.transient_share, tie_tolerance=args.tie_tolerance,
        window_updates=args.window_updates, seed=args.seed, table3=not args.no_table3,
        validation_paths=args.validation_paths, candidates=args.candidates, gates=args.gates,
        gate_laws=tuple(args.gate_laws), switch_weight_rates=tuple(args.switch_weight_rates))


def run_count(opts: CalibrateOptions, params) -> int:
    """Runs the procedure will make (for a progress bar)."""
    levels = {lv["run"] for lv in run_levels(opts.ay_levels, grip_limit(params))}
    laps = (opts.paths + opts.validation_paths) * len(levels)
    blends = 2 * len(fit.BLEND_RAMPS) * (1 + opts.gates * len(opts.gate_laws))  # at most: a gate the fit
    # cannot derive is left out
    rated = RATE_STAGE_CANDIDATES * sum(1 for r in opts.switch_weight_rates if r > 0.0)
    return 2 * laps + (2 + opts.candidates + blends + rated) * laps + (10 if opts.table3 else 0)
