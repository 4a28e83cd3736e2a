"""The paper's experiments in-process: Fig. 4 (constant curvature) and Table 3 (two laps).

Each run is :func:`path_tracking_mpc.runner.run_closed_loop`; runs are independent and go to a
process pool (2 workers on the 2-core target machine).
"""

from __future__ import annotations

import functools
import json
import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from . import plots
from .config import ClassifierParams, load_scenario_params
from .baselines import BASELINES
from .controller import MODES
from .metrics import RunTrace

# Table 3 of the paper (max |e| m, RMS e m, std yaw rate rad/s), for comparison only.
PAPER_TABLE3 = {
    "normal": {"original": (0.27, 0.12, 0.10), "beta": (0.22, 0.06, 0.10),
               "beta_ss": (0.23, 0.07, 0.09), "switched": (0.21, 0.06, 0.09)},
    "aggressive": {"original": (2.76, 0.68, 0.16), "beta": (0.78, 0.17, 0.15),
                   "beta_ss": (0.49, 0.13, 0.13), "switched": (0.49, 0.11, 0.13)},
}
TABLE3_SCENARIOS = ("normal", "aggressive")

#: a run is on the paper's road when its path has the shipped window's length and curvature
#: (anywhere in the plane: the road, not its placement), within these tolerances
PAPER_ROAD_LENGTH_TOL_M = 0.5
PAPER_ROAD_CURVATURE_TOL = 1e-3   # 1/m, at every 1 m station


@functools.lru_cache(maxsize=1)
def _paper_road_curvature():
    """(length, curvature at 1 m stations) of the paper's 1.5 km road: the shipped ``normal``
    scenario's track and window (config/scenarios/normal.yaml)."""
    from .track import Track

    sc = load_scenario_params("normal").scenario
    track = Track.from_file(sc.track_file, window=sc.window, sample_spacing=sc.track_sample_spacing,
                            smoothing=sc.point_track_smoothing)
    return track.length, np.asarray(track.curvature(np.arange(0.0, track.length, 1.0)))


def on_paper_road(track) -> bool:
    """Whether ``track`` is the paper's road (the shipped window of the racing line), whatever
    its file, window or placement: same length and curvature along it."""
    length, kappa = _paper_road_curvature()
    if abs(track.length - length) > PAPER_ROAD_LENGTH_TOL_M:
        return False
    st = np.arange(0.0, min(track.length, length), 1.0)
    return bool(np.max(np.abs(np.asarray(track.curvature(st)) - kappa[:st.size])) <= PAPER_ROAD_CURVATURE_TOL)


def paper_figures(scenario_name: str, mode: str, scenario_params, track):
    """The paper's Table 3 figures (max, RMS, std yaw rate) for a run, or None: only for one of
    its two laps driven on its road (:func:`on_paper_road`) at the shipped scenario's a_c, with
    one of its four controllers."""
    if scenario_name not in PAPER_TABLE3 or mode not in PAPER_TABLE3[scenario_name]:
        return None
    if not on_paper_road(track):
        return None
    shipped = load_scenario_params(scenario_name).scenario.combined_acceleration_limit
    if abs(scenario_params.combined_acceleration_limit - shipped) > 1e-9:
        return None
    return PAPER_TABLE3[scenario_name][mode]



@dataclass
class RunSummary:
    """What one run hands back to the experiment (picklable, no solver objects)."""

    scenario: str
    mode: str
    trace: RunTrace
    switched: dict          # station, alpha, switch_flag, rms (N, 4)
    qp_status_counts: dict
    wall_time: float
    solve_time_mean: float
    solve_time_max: float


def summarize(result) -> RunSummary:
    n = len(result.conditions)
    st = np.array([c.station for c in result.commands]) if n else np.zeros(0)
    series = {
        "station": st,
        "alpha": np.array([c.alpha for c in result.conditions]),
        "switch_flag": np.array([c.switch_flag for c in result.conditions]),
        "rms": np.array([c.rms for c in result.conditions]).reshape(-1, 4),
        "updated": np.array([c.updated for c in result.conditions], dtype=bool),  # alpha recomputed
        "tracking_error": [c.tracking_error for c in result.commands],
    }
    times = np.array(result.solve_times) if result.solve_times else np.zeros(1)
    return RunSummary(result.scenario, result.mode, result.trace, series, result.qp_status_counts,
                      result.wall_time, float(times.mean()), float(times.max()))


def _run_job(job: tuple) -> RunSummary:
    from .runner import run_closed_loop

    scenario, mode, overrides, plant = job
    params = load_scenario_params(scenario, overrides)
    return summarize(run_closed_loop(params, mode=mode, plant_model=plant))


def run_jobs(jobs: list[tuple], workers: int = 2, progress: Callable[[RunSummary], None] | None = None):
    out = []
    if workers <= 1:
        for j in jobs:
            r = _run_job(j)
            out.append(r)
            if progress:
                progress(r)
        return out
    # One BLAS thread per worker: the matrices are tiny and extra threads only contend for 2 cores.
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    with ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn")) as ex:
        futs = [ex.submit(_run_job, j) for j in jobs]
        for f in futs:
            r = f.result()
            out.append(r)
            if progress:
                progress(r)
    return out


def track_overrides(track: str | None, window: tuple[float, float] | None, laps: int | None = None) -> dict:
    """``--track FILE [--window S0 S1] [--laps N]`` as parameters: a track without a window is
    driven whole; ``laps`` makes it a closed circuit driven N times (scenario.closed/laps)."""
    o: dict[str, Any] = {}
    if laps is not None:
        o["scenario.closed"] = True
        o["scenario.laps"] = int(laps)
        o["scenario.window"] = [0.0, -1.0]
    if track is not None:
        o["scenario.track_file"] = str(Path(track).resolve())
        if window is None:
            o["scenario.window"] = [0.0, -1.0]
    if window is not None:
        o["scenario.window"] = [float(window[0]), float(window[1])]
    return o


def run_fig4(out: Path, plant: str | None = None, overrides: Mapping | None = None, workers: int = 2,
             progress=None) -> dict:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    jobs = [("circle", mode, dict(overrides or {}), plant) for mode in MODES]
    runs = {r.mode: r for r in run_jobs(jobs, workers, progress)}
    from .metrics import fig4_metrics

    metrics = {m: fig4_metrics(runs[m].trace, qp_status_counts=runs[m].qp_status_counts) for m in MODES}
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2))
    plots.fig4({m: runs[m].trace for m in MODES}, out / "fig4.png")
    return metrics


def run_table3(out: Path, plant: str | None = None, overrides: Mapping | None = None, workers: int = 2,
               progress=None, baselines: bool = False) -> dict:
    """Both laps with the paper's four controllers (and with ``baselines`` the three baseline
    steering laws of :mod:`.baselines`, the same speed loop): metrics.json, table3.md, figures."""
    from .metrics import table3_metrics
    from .scenario import Scenario

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    modes = MODES + (BASELINES if baselines else ())
    jobs = [(sc, mode, dict(overrides or {}), plant) for sc in TABLE3_SCENARIOS for mode in modes]
    results = run_jobs(jobs, workers, progress)
    metrics: dict = {sc: {} for sc in TABLE3_SCENARIOS}
    by = {(r.scenario, r.mode): r for r in results}
    for sc in TABLE3_SCENARIOS:
        params = load_scenario_params(sc, overrides)
        scen = Scenario.from_params(params)
        runs = {m: by[(sc, m)] for m in modes}
        for m in modes:
            metrics[sc][m] = table3_metrics(runs[m].trace, runs[m].qp_status_counts)
            metrics[sc][m]["solve_time_mean_ms"] = 1e3 * runs[m].solve_time_mean
            metrics[sc][m]["solve_time_max_ms"] = 1e3 * runs[m].solve_time_max
            # the paper's columns belong beside this row only on its road at its a_c
            metrics[sc][m]["paper_road"] = paper_figures(sc, "beta", scen.params, scen.track) is not None
        metrics[sc]["switched"]["classifier"] = classifier_summary(runs["switched"].switched,
                                                                   ClassifierParams.from_params(params))
        write_scenario_figures(out, sc, scen, {m: runs[m].trace for m in modes}, runs["switched"].switched,
                               ClassifierParams.from_params(params))
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2))
    (out / "table3.md").write_text(format_table3(metrics) + "\n" + format_classifier_summary(metrics))
    return metrics


def classifier_summary(switched: Mapping, cp: ClassifierParams) -> dict:
    """How close the switched run came to switching: peak alpha, the share of steps transient,
    and each variable's peak RMS beside Table 1's L1/L2 (the question of Fig. 13)."""
    from .classifier import VARIABLES

    rms = np.asarray(switched["rms"]).reshape(-1, 4)
    alpha = np.asarray(switched["alpha"], dtype=float)
    flags = np.asarray(switched["switch_flag"], dtype=float)
    station = np.asarray(switched["station"], dtype=float)
    limits = (cp.yaw_acceleration_limits, cp.lateral_jerk_limits, cp.velocity_heading_error_limits,
              cp.velocity_heading_error_rate_limits)
    out = {"max_alpha": float(alpha.max()) if alpha.size else float("nan"),
           "station_of_max_alpha_m": float(station[int(np.argmax(alpha))]) if alpha.size else float("nan"),
           "transient_share": float(flags.mean()) if flags.size else 0.0,
           "threshold": cp.transient_threshold, "variables": {}}
    for i, name in enumerate(VARIABLES):
        col = rms[:, i] if rms.size else np.zeros(1)
        out["variables"][name] = {"max_rms": float(col.max()), "L1": limits[i][0], "L2": limits[i][1],
                                  "share_above_L1": float(np.mean(col > limits[i][0])),
                                  "weight": cp.weights[i]}
    return out


def format_classifier_summary(metrics: Mapping) -> str:
    """Markdown: per lap, each variable's peak RMS against L1/L2, peak alpha, transient share."""
    rows = [(sc, metrics[sc]["switched"]["classifier"]) for sc in TABLE3_SCENARIOS
            if metrics.get(sc, {}).get("switched", {}).get("classifier")]
    return format_classifier_rows(rows, "lap")


def format_classifier_rows(rows: Sequence[tuple[str, Mapping]], first_column: str) -> str:
    """Markdown of :func:`classifier_summary` results, one block of rows per (label, summary)."""
    lines = [f"| {first_column} | variable | peak RMS | L1 | L2 | share of steps above L1 | weight |",
             "|---|---|---|---|---|---|---|"]
    for lab, c in rows:
        for name, v in c["variables"].items():
            lines.append(f"| {lab} | {name} | {v['max_rms']:.4g} | {v['L1']:.4g} | {v['L2']:.4g} | "
                         f"{v['share_above_L1']:.3f} | {v['weight']:.1f} |")
        lines.append(f"| {lab} | **alpha** | {c['max_alpha']:.3f} "
                     f"(s = {c['station_of_max_alpha_m']:.0f} m) | | "
                     f"{c['threshold']:.2f} | {c['transient_share']:.3f} (transient) | |")
    return "\n".join(lines) + "\n"


def run_y3_readings(out: Path, plant: str | None = None, overrides: Mapping | None = None, workers: int = 2,
                    progress=None) -> dict:
    """The y3 question (README, "Reading beta_ss of (13)"): every reading of
    ``mpc.beta_ss_source`` on both laps (beta_ss and switched) and on Fig. 4 (beta_ss), beside the
    reading-independent beta controller."""
    from .metrics import fig4_metrics, table3_metrics
    from .mpc import BETA_SS_SOURCES

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    base = dict(overrides or {})
    jobs = [(sc, "beta", base, plant) for sc in ("circle", *TABLE3_SCENARIOS)]
    for src in BETA_SS_SOURCES:
        o = {**base, "mpc.beta_ss_source": src}
        jobs += [("circle", "beta_ss", o, plant)]
        jobs += [(sc, m, o, plant) for sc in TABLE3_SCENARIOS for m in ("beta_ss", "switched")]
    results = run_jobs(jobs, workers, progress)
    metrics: dict = {"beta": {}}
    for (sc, mode, o, _), r in zip(jobs, results):
        key = "beta" if mode == "beta" else o["mpc.beta_ss_source"]
        row = (fig4_metrics(r.trace, qp_status_counts=r.qp_status_counts) if sc == "circle"
               else table3_metrics(r.trace, r.qp_status_counts))
        if mode == "switched":
            flags = r.switched["switch_flag"]
            row["transient_share"] = float(np.mean(flags)) if len(flags) else 0.0
        metrics.setdefault(key, {}).setdefault(sc, {})[mode] = row
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2))
    (out / "y3_readings.md").write_text(format_y3_readings(metrics))
    return metrics


def format_y3_readings(metrics: Mapping) -> str:
    """One row per reading: Fig. 4 of beta_ss, both laps' RMS/max of beta_ss and switched."""
    lines = ["| reading of (13) | Fig. 4 overshoot (m) | Fig. 4 static error (m) | Fig. 4 yaw-rate overshoot "
             "(rad/s) | normal beta_ss RMS / max (m) | normal switched RMS / max (m) "
             "| aggressive beta_ss RMS / max (m) | aggressive switched RMS / max (m) "
             "| aggressive transient share |",
             "|---|---|---|---|---|---|---|---|---|"]

    def lap(r):
        return f"{r['rms_dev_m']:.3f} / {r['max_dev_m']:.3f}" + ("" if r["completed"] else " (NO)")

    for key, rows in metrics.items():
        mode = "beta" if key == "beta" else "beta_ss"
        c = rows["circle"][mode]
        fig = (f"{c['overshoot_m']:.4f} | {c['steady_state_error_m']:.4f} | "
               f"{c['yaw_rate_overshoot_radps']:.4f}")
        if key == "beta":
            lines.append(f"| (beta, y2: no beta_ss) | {fig} | {lap(rows['normal']['beta'])} | - "
                         f"| {lap(rows['aggressive']['beta'])} | - | - |")
            continue
        lines.append(f"| `{key}` | {fig} | {lap(rows['normal']['beta_ss'])} "
                     f"| {lap(rows['normal']['switched'])} "
                     f"| {lap(rows['aggressive']['beta_ss'])} | {lap(rows['aggressive']['switched'])} "
                     f"| {rows['aggressive']['switched']['transient_share']:.3f} |")
    return "\n".join(lines) + "\n"


def write_scenario_figures(out: Path, name: str, scen, traces: Mapping[str, RunTrace], switched: dict,
                           cp: ClassifierParams) -> list[Path]:
    limits = (cp.yaw_acceleration_limits, cp.lateral_jerk_limits, cp.velocity_heading_error_limits,
              cp.velocity_heading_error_rate_limits)
    return [
        plots.track_figure(scen.track, scen.profile, traces, out / f"{name}_track.png",
                           f"{name}: path, curvature and speed (Fig. 10-11)"),
        plots.deviation_figure(traces, switched, out / f"{name}_deviation.png",
                               f"{name}: lateral deviation, alpha and switch flag (Fig. 12)"),
        plots.classifier_figure(switched, limits, out / f"{name}_classifier.png",
                                f"{name}: classification variables, RMS (Fig. 13)"),
    ]


def format_table3(metrics: Mapping) -> str:
    lines = ["| scenario | controller | max dev (m) | RMS dev (m) | std yaw rate (rad/s) | completed "
             "| paper max | paper RMS | paper std yr | max speed err (m/s) | max front / rear tire use |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for sc in TABLE3_SCENARIOS:
        if sc not in metrics:
            continue
        for m in MODES + BASELINES:
            if m not in metrics[sc]:
                continue
            r = metrics[sc][m]
            # None for a baseline (not in the paper) and for a run off the paper's road or a_c
            pm = PAPER_TABLE3[sc].get(m) if r.get("paper_road", True) else None
            paper = " | ".join(f"{x:.2f}" for x in pm) if pm else "n/a | n/a | n/a"
            nan = float("nan")
            lines.append(f"| {sc} | {m} | {r['max_dev_m']:.3f} | {r['rms_dev_m']:.3f} | "
                         f"{r['std_yaw_rate_radps']:.3f} | {'yes' if r['completed'] else 'NO'} | "
                         f"{paper} | "
                         f"{r.get('max_speed_error_mps', nan):.3f} | "
                         f"{r.get('max_front_utilization', nan):.3f} / "
                         f"{r.get('max_rear_utilization', nan):.3f} |")
    return "\n".join(lines) + "\n"


def format_fig4(metrics: Mapping, labels: Sequence[str] | None = None) -> str:
    """Fig. 4's figures per controller (``metrics`` keyed by mode), or per run (``labels``)."""
    lines = [f"| {'run' if labels is not None else 'controller'} | overshoot (m) | peak past the path (m) "
             "| steady-state error (m) | yaw-rate overshoot (rad/s) | completed |",
             "|---|---|---|---|---|---|"]
    for m in (labels if labels is not None else MODES):
        if m not in metrics:
            continue
        r = metrics[m]
        lines.append(f"| {m} | {r['overshoot_m']:.4f} | {r.get('peak_past_path_m', float('nan')):.3f} | "
                     f"{r['steady_state_error_m']:.4f} | "
                     f"{r['yaw_rate_overshoot_radps']:.4f} | {'yes' if r['completed'] else 'NO'} |")
    return "\n".join(lines) + "\n"


__all__ = ["run_fig4", "run_table3", "run_y3_readings", "format_table3", "format_fig4",
           "format_y3_readings", "PAPER_TABLE3"]
