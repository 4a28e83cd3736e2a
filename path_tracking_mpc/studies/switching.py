"""``ptmpc experiment switching``: how much room a switched tracking error has (issue 20, part 1).

The switched controller (IV-B) runs y2 (``beta``, (10)) while the classifier (IV-A, Fig. 9) reads
steady and y3 (``beta_ss``, (12)-(13)) while it reads transient. Before the classifier is changed,
this study measures what a perfect switch could gain: on every lap of the test set it runs
``beta``, ``beta_ss`` and ``switched`` (the in-process closed loop,
:func:`~path_tracking_mpc.studies.runner.run_closed_loop`, through
:func:`~path_tracking_mpc.studies.experiments.run_jobs`) and reports, per lap:

- each controller's RMS and max lateral deviation e (Table 3's figures), completed and end reason;
  a run that does not complete (off the road, ``deviation``; ``timeout``) is shown as such, with no
  RMS or max in the table (the JSON keeps what it drove under ``driven_part``); a run that raises
  is ``error`` and makes the command exit 1;
- the **per-lap oracle**: min(beta, beta_ss) RMS over the modes that completed the lap, and which
  (a tie goes to beta, the steady mode);
- the **per-window oracle**: the lap cut into windows of ``classifier.buffer_time`` (Tb = 0.2 s,
  the classifier's update period: a switch can only happen at a window's end) as ``ptmpc
  calibrate``'s points are (:func:`~path_tracking_mpc.studies.calibrate.window_points`: the beta
  run's rows between two classifier updates; beta_ss's e at the same stations, "at the same
  position of the desired path"); per window the better mode is the one with the lower RMS e, and
  the oracle is the lap's RMS if every window had its better mode,
  sqrt(mean_w min(RMS_beta,w^2, RMS_beta_ss,w^2)) (:func:`window_oracle_rms`). It is the hindsight
  best of the two runs, a bound on what a perfect classifier could reach, not a run: a real switch
  carries the state of one mode into the other. Only laps where beta and beta_ss both complete
  have one;
- the switched run's switch count (transitions of the switch flag, :func:`switch_count`), peak
  alpha and the share of steps it ran y3.

And where y3 wins: each window's (of the laps with both modes completed) conditions on the beta run
(the run the switched controller drives while steady, as calibrate's points): mean |a_y|, mean
front and rear tire utilization (the plant's |F| / (mu Fz) of each axle's most used wheel,
:class:`~path_tracking_mpc.metrics.RunTrace`), mean |kappa| of the path and of its rate
|dkappa/ds| and |dkappa/dt| = |dkappa/ds| U_x. The y3 win share (windows y3 tracks better in by
more than calibrate's 1 mm tie tolerance, among the decided ones) is binned by each
(:data:`WHERE_BINS`, fixed edges so cars and runs compare), pooled and per car.

Test set (:data:`ROADS`, :data:`CARS`, :data:`SCENARIOS`): every road with both shipped scenarios
(normal, a_c = 5 m/s^2; aggressive, a_c = 8 m/s^2) on every car:

- ``paper``: the paper's 1.5 km road, the shipped scenarios as they are (Table 3's laps);
- ``synthetic_circuit``: config/tracks/synthetic_circuit.csv (1916 m) whole, closed, one lap;
- ``thunderhill``: the full racing line config/tracks/thunderhill_race_clothoids.csv (4543 m),
  open, whole;
- ``random_NN``: ``--paths`` seeded random roads of ``ptmpc calibrate``'s generator with its
  default options (:func:`~path_tracking_mpc.studies.calibrate.draw_roads`, about 2000 m each),
  the same roads as ``ptmpc calibrate --paths N --seed S`` draws; written to DIR/paths/.

Cars: ``shipped`` (config/*.yaml), ``sports_car`` and ``slow_steering_soft_tires``
(config/variants/, parameter overlays) on the double-track plant, and ``bicycle`` (the shipped
car on the ``bicycle`` plant, the MPC's own model). Each drives ``switched`` with the classifier
``ptmpc calibrate`` derived for that car and plant (:attr:`Car.classifier_file`; the shipped car's
is config/controller.yaml's). ``--params`` files apply under every car.

Held out. Calibrate trains on random roads of seed 1 and reports on held-out ones of seed 10001;
this test set's random roads are seed :data:`DEFAULT_SEED` (500), and the fixed roads are never
in calibration: every lap here is held out. The **targets** of issue 20 (:func:`targets`) are
counted per car over every lap: switched within 1.02 x min(beta, beta_ss) of the fixed modes
that completed, below 0.95 x, max deviation beyond the worse fixed mode, laps switched loses that
both fixed modes complete, and the paper road's RMS against today's beta.

Budget. The issue asks for <= 10 min for the whole test set on the 2-core machine. Measured
there (session 8, 2 workers, roads of 2000 m): 20 random roads on four cars, 552 runs and
56 550 s simulated, took 36.5 min. Calibrate's roads are 1200 m now (``--path-length``), which the
random roads here follow; ``--paths 20`` is the issue's full set, :data:`DEFAULT_PATHS` the
default (the README quotes the measured time of both).

Limits. A window's winner is the mode whose run was nearer the path there, and that carries the
run's whole history before the window (as calibrate's points do); the per-window oracle stitches
two runs that never met, so it is a yardstick, not a trajectory a controller could drive.

Outputs: ``DIR/switching.json`` (strict JSON, :mod:`~path_tracking_mpc.json_out`),
``DIR/switching.md`` (a row per lap, then the summary and the binned win shares),
``DIR/switching_where.png`` (:func:`~path_tracking_mpc.analysis.plots.win_share_figure`) and
``DIR/switching_windows.csv`` (every window, for the physics that explains it).
"""

from __future__ import annotations

import argparse
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from .. import json_out
from ..analysis import plots
from ..analysis.paper import TABLE3_SCENARIOS
from ..classifier import ConditionClassifier
from ..config import ConfigError, default_config_dir, load_scenario_params, overrides_from_files
from ..metrics import table3_metrics
from ..scenario import Scenario, track_overrides
from . import calibrate as cal
from .experiments import RunSummary, run_jobs, summarize
from .runner import run_closed_loop
from .switching_report import MODES, WHERE_BINS, format_report, write_windows_csv

#: the two modes the oracles choose between
ORACLE_MODES = cal.CONTROLLERS
#: the shipped scenarios, each road is driven with both
SCENARIOS = TABLE3_SCENARIOS


@dataclass(frozen=True)
class Car:
    """A car of the test set: parameter overlays (config/ relative) and plain overrides, then the
    classifier ``ptmpc calibrate`` derived for it (``classifier_file``; None: the shipped default,
    calibrated for the shipped car). The README's calibration commands made each."""

    name: str
    files: tuple[str, ...] = ()
    overrides: Mapping[str, Any] = field(default_factory=dict)
    about: str = ""
    classifier_file: str | None = None

    def params_overrides(self) -> dict:
        files = list(self.files) + ([self.classifier_file] if self.classifier_file else [])
        out = overrides_from_files([default_config_dir() / f for f in files])
        out.update(self.overrides)
        return out


#: the cars (``--cars``), in table order
CARS = {c.name: c for c in (
    Car("shipped", about="config/vehicle.yaml and controller.yaml, double-track plant"),
    Car("sports_car", ("variants/sports_car.yaml",), about="1400 kg RWD coupe, grippy tires",
        classifier_file="variants/classifier_sports_car.yaml"),
    Car("slow_steering_soft_tires", ("variants/slow_steering_soft_tires.yaml",),
        about="plant: 0.4 rad/s steering, 30 % softer tires than the controller knows",
        classifier_file="variants/classifier_slow_steering_soft_tires.yaml"),
    Car("bicycle", overrides={"plant.model": "bicycle"}, about="the shipped car on the MPC's own model",
        classifier_file="variants/classifier_bicycle_plant.yaml"),
)}


@dataclass(frozen=True)
class Road:
    """A road of the test set: its track file (config/ relative; None: the scenario's own) and
    whether it is a closed circuit driven once."""

    name: str
    track_file: str | None
    closed: bool = False
    about: str = ""

    def params_overrides(self) -> dict:
        if self.track_file is None:
            return {}
        path = Path(self.track_file)
        path = path if path.is_absolute() else default_config_dir() / path
        return track_overrides(str(path), None, 1 if self.closed else None)


#: the fixed roads (``--roads`` picks among these and ``random``), longest first (pool balance)
ROADS = (
    Road("thunderhill", "tracks/thunderhill_race_clothoids.csv", about="the full racing line, 4543 m, open"),
    Road("synthetic_circuit", "tracks/synthetic_circuit.csv", closed=True,
         about="1916 m closed circuit, one lap"),
    Road("paper", None, about="the paper's 1.5 km road (Thunderhill 1990-3490 m), Table 3's laps"),
)
ROAD_GROUPS = tuple(r.name for r in ROADS) + ("random",)
DEFAULT_PATHS = 4   # random roads; --paths 20 is the full set (module docstring, Budget)
DEFAULT_SEED = 500   # not calibrate's training (--seed 1) or held-out (10001) roads: the test set is held out


# --- one run --------------------------------------------------------------------------------------


@dataclass
class ModeRun:
    """One controller's run of a lap (picklable): the summary of the experiments, the path's
    curvature and its rate dkappa/ds at each trace row, and the classifier's update period in steps."""

    scenario: str
    mode: str
    summary: RunSummary
    curvature: np.ndarray
    curvature_rate: np.ndarray
    window_steps: int
    sample_time: float

    @property
    def wall_time(self) -> float:
        return self.summary.wall_time

    @property
    def status(self) -> str:
        return self.summary.trace.end_reason


@dataclass
class RunError:
    """A run that raised: reported, never a number."""

    scenario: str
    mode: str
    error: str
    wall_time: float
    status: str = "error"


def run_mode(job: tuple) -> ModeRun | RunError:
    """One job of :func:`~path_tracking_mpc.studies.experiments.run_jobs` (scenario, mode,
    overrides, plant): the closed loop, plus the path's curvature along the run; an exception
    becomes a :class:`RunError`."""
    scenario, mode, overrides, plant = job
    t0 = time.perf_counter()
    try:
        params = load_scenario_params(scenario, overrides)
        scen = Scenario.from_params(params)
        summary = summarize(run_closed_loop(params, mode=mode, plant_model=plant, scenario=scen))
        samples = scen.track.to_samples()
        station = summary.trace.station
        rate = np.gradient(samples["curvature"], samples["s"])
        steps = ConditionClassifier.from_params(params, scen.track, scen.profile).update_steps
        return ModeRun(scenario, mode, summary, np.asarray(scen.track.curvature(station), dtype=float),
                       np.interp(station, samples["s"], rate), steps, params.mpc.sample_time)
    except Exception as exc:  # noqa: BLE001 - a run that raises is a row of the report, not a lost study
        tb = traceback.extract_tb(exc.__traceback__)
        where = f" at {Path(tb[-1].filename).name}:{tb[-1].lineno}" if tb else ""
        return RunError(scenario, mode, f"{type(exc).__name__}: {exc}{where}".replace("\n", " ")[:500],
                        time.perf_counter() - t0)


# --- the measures, on plain arrays ------------------------------------------------------------------


def switch_count(flags: Sequence[int]) -> int:
    """Transitions of the switch flag (0 -> 1 and 1 -> 0) over a run."""
    f = np.asarray(flags, dtype=int)
    return int(np.count_nonzero(np.diff(f))) if f.size > 1 else 0


def lap_oracle(rms: Mapping[str, float | None]) -> tuple[str | None, float | None]:
    """The per-lap oracle: the mode (of ``rms``' keys, a mode that did not complete is None) with
    the smaller lap RMS, and that RMS; a tie goes to the first (beta). (None, None) if none
    completed."""
    best = None
    for mode, value in rms.items():
        if value is not None and (best is None or value < best[1]):
            best = (mode, float(value))
    return best if best is not None else (None, None)


def window_oracle_rms(e_beta: np.ndarray, e_beta_ss: np.ndarray) -> float | None:
    """The per-window oracle of equal windows: sqrt(mean_w min(RMS_beta,w^2, RMS_beta_ss,w^2)),
    from each window's RMS e of either mode; None without windows."""
    b, s = np.asarray(e_beta, dtype=float), np.asarray(e_beta_ss, dtype=float)
    if b.size == 0:
        return None
    return float(np.sqrt(np.mean(np.minimum(b, s) ** 2)))


def _rms(x: np.ndarray) -> float | None:
    return float(np.sqrt(np.mean(np.square(x)))) if len(x) else None


def _mean_abs(x: np.ndarray) -> float:
    return float(np.mean(np.abs(x)))


def window_features(beta: ModeRun, pts: Mapping[str, Any]) -> dict[str, np.ndarray]:
    """Per window of :func:`~path_tracking_mpc.studies.calibrate.window_points`: the beta run's
    conditions (:data:`WHERE_BINS`' variables) and both modes' RMS e."""
    tr = beta.summary.trace
    rate_t = np.abs(beta.curvature_rate) * np.abs(tr.speed)
    cols: dict[str, list] = {k: [] for k in WHERE_BINS}
    for rows in pts["rows"]:
        cols["ay"].append(_mean_abs(tr.ay[rows]))
        cols["front_utilization"].append(float(np.mean(tr.front_utilization[rows])))
        cols["rear_utilization"].append(float(np.mean(tr.rear_utilization[rows])))
        cols["curvature"].append(_mean_abs(beta.curvature[rows]))
        cols["curvature_rate_s"].append(_mean_abs(beta.curvature_rate[rows]))
        cols["curvature_rate_t"].append(float(np.mean(rate_t[rows])))
    out = {k: np.asarray(v, dtype=float) for k, v in cols.items()}
    out.update(station=np.asarray(pts["station"], dtype=float), e_beta=np.asarray(pts["e_beta"], dtype=float),
               e_beta_ss=np.asarray(pts["e_beta_ss"], dtype=float))
    return out


def mode_metrics(run: ModeRun | RunError) -> dict:
    """A controller's lap: completed, end reason, RMS / max e (None unless completed; what it
    drove is under ``driven_part``), peak tire use."""
    if isinstance(run, RunError):
        return {"ran": False, "completed": False, "end_reason": "error", "error": run.error,
                "rms_dev_m": None, "max_dev_m": None, "wall_time_s": run.wall_time}
    tr = run.summary.trace
    m = table3_metrics(tr)
    out = {"ran": True, "completed": m["completed"], "end_reason": m["end_reason"],
           "rms_dev_m": m["rms_dev_m"] if m["completed"] else None,
           "max_dev_m": m["max_dev_m"] if m["completed"] else None,
           "std_yaw_rate_radps": m["std_yaw_rate_radps"], "duration_s": m["duration_s"],
           "max_front_utilization": m.get("max_front_utilization"),
           "max_rear_utilization": m.get("max_rear_utilization"),
           "end_station_m": float(tr.station[-1]) if tr.station.size else None,
           "wall_time_s": run.wall_time}
    if not m["completed"]:
        out["driven_part"] = {"rms_dev_m": m["rms_dev_m"], "max_dev_m": m["max_dev_m"],
                              "end_station_m": out["end_station_m"]}
    return out


def analyze_lap(runs: Mapping[str, ModeRun | RunError], tie_tolerance: float) -> tuple[dict, dict | None]:
    """One lap's row (the per-lap and per-window oracles, the switched run's switches) and its
    windows' features (None unless beta and beta_ss both completed)."""
    row: dict[str, Any] = {"runs": {m: mode_metrics(runs[m]) for m in MODES}}
    mode, rms = lap_oracle({m: row["runs"][m]["rms_dev_m"] for m in ORACLE_MODES})
    row["lap_oracle"] = {"mode": mode, "rms_dev_m": rms}
    sw = runs["switched"]
    if isinstance(sw, ModeRun):
        flags = np.asarray(sw.summary.switched["switch_flag"], dtype=float)
        alpha = np.asarray(sw.summary.switched["alpha"], dtype=float)
        row["switches"] = switch_count(flags)
        row["peak_alpha"] = float(alpha.max()) if alpha.size else None
        row["transient_share"] = float(flags.mean()) if flags.size else None
    else:
        row.update(switches=None, peak_alpha=None, transient_share=None)
    b, s = runs["beta"], runs["beta_ss"]
    if not (row["runs"]["beta"]["completed"] and row["runs"]["beta_ss"]["completed"]):
        row["window_oracle"] = {"rms_dev_m": None, "reason": "beta or beta_ss did not complete the lap"}
        return row, None
    pts = cal.window_points(b.summary, s.summary, b.window_steps, 1)
    e_b, e_s = pts["e_beta"], pts["e_beta_ss"]
    diff = e_b - e_s
    row["window_oracle"] = {
        "rms_dev_m": window_oracle_rms(e_b, e_s), "window_s": b.window_steps * b.sample_time,
        "windows": int(e_b.size), "y3_windows": int(np.sum(diff > tie_tolerance)),
        "y2_windows": int(np.sum(diff < -tie_tolerance)), "ties": int(np.sum(np.abs(diff) <= tie_tolerance)),
        "beta_rms_over_windows_m": _rms(e_b), "beta_ss_rms_over_windows_m": _rms(e_s)}
    return row, window_features(b, pts)


# --- the test set and the study ---------------------------------------------------------------------


@dataclass(frozen=True)
class Lap:
    """A lap of the test set: one car on one road in one scenario (three runs, :data:`MODES`)."""

    car: str
    road: str
    scenario: str


def parse_names(text: str | None, known: Sequence[str], what: str) -> list[str]:
    """A comma-separated subset of ``known`` (None: all), in ``known``'s order."""
    if text is None:
        return list(known)
    names = [n.strip() for n in text.split(",") if n.strip()]
    unknown = [n for n in names if n not in known]
    if unknown or not names:
        raise ConfigError(f"unknown {what} {unknown or text!r}; known: {', '.join(known)}")
    return [n for n in known if n in names]


def random_roads(out_dir: Path, paths: int, seed: int, sample_spacing: float) -> list[Road]:
    """``paths`` seeded random roads of ``ptmpc calibrate``'s generator with its default options."""
    ap = argparse.ArgumentParser()
    cal.add_arguments(ap)
    opts = cal.options_from_args(ap.parse_args(["--out", str(out_dir), "--paths", str(paths),
                                                "--seed", str(seed)]))
    opts.check()
    return [Road(f"random_{i:02d}", str(f.resolve()), about=f"calibrate's seed [{seed}, {i}]")
            for i, (f, _) in enumerate(cal.draw_roads(opts, out_dir, sample_spacing))]


def tie_tolerance_default() -> float:
    """Calibrate's tie tolerance (its ``--tie-tolerance`` default)."""
    ap = argparse.ArgumentParser()
    cal.add_arguments(ap)
    return float(ap.parse_args(["--out", "-"]).tie_tolerance)


def run_count(cars: Sequence[str], roads: Sequence[str], paths: int) -> int:
    fixed = sum(1 for r in roads if r != "random") + (paths if "random" in roads else 0)
    return len(cars) * fixed * len(SCENARIOS) * len(MODES)


def run_switching(out: Path, cars: Sequence[str] | None = None, roads: Sequence[str] | None = None,
                  paths: int = DEFAULT_PATHS, seed: int = DEFAULT_SEED, overrides: Mapping | None = None,
                  workers: int = 2, progress: Callable | None = None) -> dict:
    """Run the test set (module docstring) and write every output into ``out``; returns the content
    of ``switching.json``."""
    t0 = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cars = list(cars or CARS)
    groups = list(roads or ROAD_GROUPS)
    if "random" in groups and paths < 1:
        raise ConfigError(f"--paths must be >= 1 with random roads, got {paths}")
    base = dict(overrides or {})
    road_list = [r for r in ROADS if r.name in groups]
    if "random" in groups:
        spacing = load_scenario_params("normal", base).scenario.track_sample_spacing
        road_list += random_roads(out / "paths", paths, seed, spacing)
    laps, jobs = [], []
    for road in road_list:          # longest roads first: the pool's last jobs are short ones
        for car in cars:
            o = {**base, **CARS[car].params_overrides(), **road.params_overrides()}
            for sc in SCENARIOS:
                laps.append(Lap(car, road.name, sc))
                jobs += [(sc, mode, o, None) for mode in MODES]
    results = run_jobs(jobs, workers, progress, runner=run_mode)
    tie = tie_tolerance_default()
    rows, windows = [], []
    for i, lap in enumerate(laps):
        runs = dict(zip(MODES, results[3 * i:3 * i + 3]))
        row, win = analyze_lap(runs, tie)
        rows.append({"car": lap.car, "road": lap.road, "scenario": lap.scenario, **row})
        if win is not None:
            windows.append((lap, win))
    errors = [{"car": r["car"], "road": r["road"], "scenario": r["scenario"], "mode": m,
               "error": r["runs"][m]["error"]} for r in rows for m in MODES if not r["runs"][m]["ran"]]
    pooled = _pool_windows(windows)
    where = where_tables(pooled, cars, tie)
    summary = {
        "test_set": {"cars": {c: {"files": list(CARS[c].files), "overrides": dict(CARS[c].overrides),
                                  "about": CARS[c].about} for c in cars},
                     "roads": [{"name": r.name, "track_file": r.track_file, "closed": r.closed,
                                "about": r.about} for r in road_list],
                     "scenarios": list(SCENARIOS), "modes": list(MODES), "paths": paths if "random" in groups
                     else 0, "seed": seed, "params_overrides": sorted(base)},
        "tie_tolerance_m": tie,
        "laps": rows, "errors": errors, "all_ran": not errors,
        "summary": summarize_laps(rows, cars),
        "targets": targets(rows, cars),
        "where": where,
        "runs": len(jobs), "workers": workers,
        "simulated_s": float(sum(r["runs"][m].get("duration_s") or 0.0 for r in rows for m in MODES)),
    }
    write_windows_csv(out / "switching_windows.csv", pooled)
    plots.win_share_figure(where_panels(where, pooled, cars), out / "switching_where.png",
                           "Where y3 (beta_ss) tracks better than y2 (beta): windows of Tb = 0.2 s")
    summary["wall_time_s"] = time.perf_counter() - t0
    (out / "switching.json").write_text(json_out.dumps(summary, indent=2))
    (out / "switching.md").write_text(format_report(summary))
    return summary


def _pool_windows(windows: Sequence[tuple[Lap, dict]]) -> dict[str, np.ndarray]:
    keys = ("station", "e_beta", "e_beta_ss", *WHERE_BINS)
    pooled: dict[str, Any] = {k: np.concatenate([w[k] for _, w in windows]) if windows else np.zeros(0)
                              for k in keys}
    for name in ("car", "road", "scenario"):
        pooled[name] = np.array([getattr(lap, name) for lap, w in windows for _ in range(w["e_beta"].size)],
                                dtype=object)
    return pooled


def where_tables(pooled: Mapping[str, np.ndarray], cars: Sequence[str], tie: float) -> dict:
    """Per :data:`WHERE_BINS` variable: its edges and, for every car and all pooled, the windows
    each mode wins per bin and y3's win share (:func:`~path_tracking_mpc.studies.calibrate.segment_win_rates`
    on the fixed edges); windows where the plant reports no value are left out."""
    out = {}
    for var, (label, edges) in WHERE_BINS.items():
        groups = {}
        for group in ("all", *cars):
            m = np.isfinite(pooled[var]) & (np.ones(pooled[var].size, bool) if group == "all"
                                            else pooled["car"] == group)
            seg = cal.segment_win_rates(pooled[var][m], pooled["e_beta"][m], pooled["e_beta_ss"][m], 0, tie,
                                        edges=edges)
            groups[group] = {k: seg[k] for k in ("y2_wins", "y3_wins", "ties", "y3_win_rate")}
        out[var] = {"label": label, "edges": list(edges), "groups": groups}
    return out


def where_panels(where: Mapping, pooled: Mapping[str, np.ndarray], cars: Sequence[str]) -> list[dict]:
    """The figure's panels: per variable the binned y3 win share and the windows' RMS e of y2 minus
    y3 (> 0: y3 better) against the variable, per car."""
    panels = []
    d = pooled["e_beta"] - pooled["e_beta_ss"]
    for var, w in where.items():
        points = {}
        for car in cars:
            m = (pooled["car"] == car) & np.isfinite(pooled[var])
            points[car] = (pooled[var][m], d[m])
        panels.append({"label": w["label"], "edges": w["edges"],
                       "shares": {g: w["groups"][g]["y3_win_rate"] for g in w["groups"]},
                       "decided": [a + b for a, b in zip(w["groups"]["all"]["y2_wins"],
                                                         w["groups"]["all"]["y3_wins"])],
                       "points": points, "log_x": var.startswith("curvature")})
    return panels


#: issue 20's targets: switched <= WITHIN x min(beta, beta_ss) on SHARE_WITHIN of the laps, <= BELOW x
#: on SHARE_BELOW; on the paper road at most today's beta (Table 3: 0.041 normal, 0.088 aggressive)
WITHIN, SHARE_WITHIN, BELOW, SHARE_BELOW = cal.TARGET_WITHIN, 0.95, cal.TARGET_BELOW, 0.20
PAPER_ROAD_TARGETS_M = {"normal": 0.041, "aggressive": 0.088}


def lap_ratio_row(row: Mapping) -> dict:
    """One lap against the targets: switched RMS over min(beta, beta_ss) of the fixed modes that
    completed, and whether switched lost the lap or went further from the path than the worse
    fixed mode."""
    runs = {m: {"completed": r["completed"], "rms": r["rms_dev_m"], "max": r["max_dev_m"]}
            for m, r in row["runs"].items()}
    r = cal.lap_ratio(runs["switched"], *(runs[m] for m in ORACLE_MODES))   # calibrate's measure
    window = (row.get("window_oracle") or {}).get("rms_dev_m")
    best = r["best_fixed_rms"]
    return {"ratio": None if r["lost"] else r["ratio"], "lost": r["lost"],
            # the per-window oracle on the same scale: the hindsight ceiling of the below target
            "window_oracle_ratio": None if window is None or not best else window / best,
            "lost_where_both_complete": all(runs[m]["completed"] for m in ORACLE_MODES)
            and not runs["switched"]["completed"],
            "max_beyond_worse": r["switched_max"] is not None and r["switched_max"] > r["worse_fixed_max"]}


def targets(rows: Sequence[Mapping], cars: Sequence[str]) -> dict:
    """Issue 20's targets per car and pooled (every lap of the test set is held out: calibrate
    trains on other seeds and never on the fixed roads)."""
    def stats(sel: Sequence[Mapping]) -> dict:
        per = [lap_ratio_row(r) for r in sel]
        ratios = [p["ratio"] for p in per if p["ratio"] is not None]
        scored = [p for p in per if p["ratio"] is not None or p["lost"]]
        n = len(scored)
        within = sum(1 for p in scored if p["ratio"] is not None and p["ratio"] <= WITHIN)
        below = sum(1 for p in scored if p["ratio"] is not None and p["ratio"] <= BELOW)
        worse = sum(p["max_beyond_worse"] for p in per)
        lost = sum(p["lost_where_both_complete"] for p in per)
        # laps where even a hindsight pick of the better mode in every window is below BELOW x min
        ceiling = sum(1 for p in scored
                      if p["window_oracle_ratio"] is not None and p["window_oracle_ratio"] <= BELOW)
        return {"laps": n, "within": within, "below": below, "below_window_oracle": ceiling,
                "max_beyond_worse": worse,
                "lost_where_both_complete": lost,
                "median_ratio": float(np.median(ratios)) if ratios else None,
                "worst_ratio": float(np.max(ratios)) if ratios else None,
                "met": {"within": n > 0 and within >= SHARE_WITHIN * n,
                        "below": n > 0 and below >= SHARE_BELOW * n,
                        "max_dev": worse == 0, "lost": lost == 0}}

    paper = {}
    for r in rows:
        if r["road"] == "paper" and r["car"] == "shipped":
            sw = r["runs"]["switched"]
            goal = PAPER_ROAD_TARGETS_M[r["scenario"]]
            paper[r["scenario"]] = {"switched_rms_m": sw["rms_dev_m"], "target_m": goal,
                                    "met": sw["completed"] and sw["rms_dev_m"] <= goal}
    return {"all": stats(rows), "by_car": {c: stats([r for r in rows if r["car"] == c]) for c in cars},
            "paper_road": paper,
            "definition": {"within": WITHIN, "share_within": SHARE_WITHIN, "below": BELOW,
                           "share_below": SHARE_BELOW}}


def _mean(values: Sequence[float]) -> float | None:
    return float(np.mean(values)) if len(values) else None


def summarize_laps(rows: Sequence[Mapping], cars: Sequence[str]) -> dict:
    """On how many laps beta_ss beats beta; how far switched is from the per-lap and the per-window
    oracle; the room between the per-lap and the per-window oracle; pooled and per car."""
    def stats(sel: Sequence[Mapping]) -> dict:
        both = [r for r in sel if r["runs"]["beta"]["completed"] and r["runs"]["beta_ss"]["completed"]]
        ss_better = [r for r in both if r["runs"]["beta_ss"]["rms_dev_m"] < r["runs"]["beta"]["rms_dev_m"]]
        gap = [r["runs"]["switched"]["rms_dev_m"] - r["lap_oracle"]["rms_dev_m"] for r in sel
               if r["runs"]["switched"]["completed"] and r["lap_oracle"]["rms_dev_m"] is not None]
        win = [r for r in sel if r["window_oracle"]["rms_dev_m"] is not None]
        room = [r["lap_oracle"]["rms_dev_m"] - r["window_oracle"]["rms_dev_m"] for r in win]
        rel = [(r["lap_oracle"]["rms_dev_m"] - r["window_oracle"]["rms_dev_m"]) / r["lap_oracle"]["rms_dev_m"]
               for r in win if r["lap_oracle"]["rms_dev_m"] > 0]
        sw_win = [r["runs"]["switched"]["rms_dev_m"] - r["window_oracle"]["rms_dev_m"] for r in win
                  if r["runs"]["switched"]["completed"]]
        failed = [{"car": r["car"], "road": r["road"], "scenario": r["scenario"], "mode": m,
                   "end_reason": r["runs"][m]["end_reason"],
                   "end_station_m": r["runs"][m].get("end_station_m")}
                  for r in sel for m in MODES if not r["runs"][m]["completed"]]
        y3w = sum(r["window_oracle"]["y3_windows"] for r in win)
        y2w = sum(r["window_oracle"]["y2_windows"] for r in win)
        return {
            "laps": len(sel),
            "laps_all_completed": sum(all(r["runs"][m]["completed"] for m in MODES) for r in sel),
            "laps_both_modes_completed": len(both), "beta_ss_beats_beta": len(ss_better),
            "switched_minus_lap_oracle_m": {"laps": len(gap), "mean": _mean(gap),
                                            "median": float(np.median(gap)) if gap else None,
                                            "max": float(np.max(gap)) if gap else None,
                                            "within_1mm": sum(g <= 1e-3 for g in gap)},
            "switched_minus_window_oracle_m": {"laps": len(sw_win), "mean": _mean(sw_win)},
            "lap_minus_window_oracle_m": {"laps": len(room), "mean": _mean(room),
                                          "max": float(np.max(room)) if room else None,
                                          "mean_relative": _mean(rel)},
            "y3_window_share": y3w / (y3w + y2w) if y3w + y2w else None,
            "laps_that_switch": sum(1 for r in sel if r["switches"]),
            "switches": sum(r["switches"] or 0 for r in sel),
            "peak_alpha": max((r["peak_alpha"] for r in sel if r["peak_alpha"] is not None), default=None),
            "failed_runs": failed,
        }

    return {"all": stats(rows), "by_car": {c: stats([r for r in rows if r["car"] == c]) for c in cars}}


# --- report ---------------------------------------------------------------------------------------------


__all__ = ["CARS", "ROADS", "ROAD_GROUPS", "SCENARIOS", "MODES", "WHERE_BINS", "DEFAULT_PATHS",
           "run_switching", "run_mode", "switch_count", "lap_oracle", "window_oracle_rms", "analyze_lap",
           "run_count", "parse_names"]
