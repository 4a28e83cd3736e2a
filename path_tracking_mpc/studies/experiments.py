"""The paper's experiments in-process: Fig. 4 (constant curvature) and Table 3 (two laps).

Each run is :func:`path_tracking_mpc.studies.runner.run_closed_loop`; runs are independent and go to a
process pool (2 workers on the 2-core target machine).
"""

from __future__ import annotations

import json
import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

from ..analysis import plots
from ..analysis.paper import (
    SWITCHED_TABLE1,
    TABLE3_SCENARIOS,
    classifier_summary,
    format_classifier_summary,
    format_table3,
    paper_classifier_overrides,
    paper_figures,
    write_scenario_figures,
)
from ..baselines import BASELINES
from ..classifier import VARIABLES
from ..config import ClassifierParams, load_scenario_params
from ..controller import MODES
from ..metrics import RunTrace, fig4_metrics, table3_metrics
from ..mpc import BETA_SS_SOURCES
from ..scenario import Scenario
from .runner import run_closed_loop


@dataclass
class RunSummary:
    """What one run hands back to the experiment (picklable, no solver objects)."""

    scenario: str
    mode: str
    trace: RunTrace
    switched: dict          # station, alpha, switch_flag, rms (N, len(classifier.VARIABLES))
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
        "rms": np.array([c.rms for c in result.conditions]).reshape(-1, len(VARIABLES)),
        "updated": np.array([c.updated for c in result.conditions], dtype=bool),  # alpha recomputed
        "tracking_error": [c.tracking_error for c in result.commands],
    }
    times = np.array(result.solve_times) if result.solve_times else np.zeros(1)
    return RunSummary(result.scenario, result.mode, result.trace, series, result.qp_status_counts,
                      result.wall_time, float(times.mean()), float(times.max()))


def _run_job(job: tuple) -> RunSummary:
    scenario, mode, overrides, plant = job
    params = load_scenario_params(scenario, overrides)
    return summarize(run_closed_loop(params, mode=mode, plant_model=plant))


def run_jobs(jobs: list[tuple], workers: int = 2, progress: Callable[[RunSummary], None] | None = None,
             runner: Callable[[tuple], Any] = _run_job):
    """Each job (scenario, mode, overrides, plant) through ``runner`` (a module-level function, so
    the pool can pickle it; default one closed-loop run and its :class:`RunSummary`), in job order."""
    out = []
    if workers <= 1:
        for j in jobs:
            r = runner(j)
            out.append(r)
            if progress:
                progress(r)
        return out
    # One BLAS thread per worker: the matrices are tiny and extra threads only contend for 2 cores.
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    with ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn")) as ex:
        futs = [ex.submit(runner, j) for j in jobs]
        for f in futs:
            r = f.result()
            out.append(r)
            if progress:
                progress(r)
    return out


def run_fig4(out: Path, plant: str | None = None, overrides: Mapping | None = None, workers: int = 2,
             progress=None) -> dict:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    jobs = [("circle", mode, dict(overrides or {}), plant) for mode in MODES]
    runs = {r.mode: r for r in run_jobs(jobs, workers, progress)}

    metrics = {m: fig4_metrics(runs[m].trace, qp_status_counts=runs[m].qp_status_counts) for m in MODES}
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2))
    plots.fig4({m: runs[m].trace for m in MODES}, out / "fig4.png")
    return metrics


def run_table3(out: Path, plant: str | None = None, overrides: Mapping | None = None, workers: int = 2,
               progress=None, baselines: bool = False) -> dict:
    """Both laps with the paper's four controllers (and with ``baselines`` the three baseline
    steering laws of :mod:`.baselines`, the same speed loop): metrics.json, table3.md, figures."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    modes = MODES + (BASELINES if baselines else ())
    jobs = [(sc, mode, dict(overrides or {}), plant) for sc in TABLE3_SCENARIOS for mode in modes]
    # switched once more with the paper's classifier and hard switch, beside the shipped one
    paper = paper_classifier_overrides()
    jobs += [(sc, "switched", {**dict(overrides or {}), **paper}, plant) for sc in TABLE3_SCENARIOS]
    results = run_jobs(jobs, workers, progress)
    metrics: dict = {sc: {} for sc in TABLE3_SCENARIOS}
    n = len(TABLE3_SCENARIOS) * len(modes)
    by = {(r.scenario, r.mode): r for r in results[:n]}
    by.update({(r.scenario, SWITCHED_TABLE1): r for r in results[n:]})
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
        t1 = by[(sc, SWITCHED_TABLE1)]
        cp1 = ClassifierParams.from_params(params.with_overrides(paper))
        metrics[sc][SWITCHED_TABLE1] = {**table3_metrics(t1.trace, t1.qp_status_counts),
                                        "paper_road": metrics[sc]["switched"]["paper_road"],
                                        "classifier": classifier_summary(t1.switched, cp1)}
        metrics[sc]["switched"]["classifier"] = classifier_summary(runs["switched"].switched,
                                                                   ClassifierParams.from_params(params))
        write_scenario_figures(out, sc, scen, {m: runs[m].trace for m in modes}, runs["switched"].switched,
                               ClassifierParams.from_params(params))
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2))
    (out / "table3.md").write_text(format_table3(metrics) + "\n" + format_classifier_summary(metrics))
    return metrics


def run_y3_readings(out: Path, plant: str | None = None, overrides: Mapping | None = None, workers: int = 2,
                    progress=None) -> dict:
    """The y3 question (README, "Reading beta_ss of (13)"): every reading of
    ``mpc.beta_ss_source`` on both laps (beta_ss and switched) and on Fig. 4 (beta_ss), beside the
    reading-independent beta controller."""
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


__all__ = ["run_fig4", "run_table3", "run_y3_readings",
           "format_y3_readings"]
