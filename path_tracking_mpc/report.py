"""Analysis from bags: ``ptmpc analyze`` and ``ptmpc compare`` ("MCAP replay for analysis").

Everything comes from the bag: the measured odometry/IMU/steering (projected on the track the
run used, its parameters stored in the bag's metadata), the classifier's ``/classifier/condition``
and the controller's ``/control/mpc_step`` (``/control/diagnostics`` in old bags). Figures are the
paper's Fig. 10-13 (and Fig. 4 for the circle) drawn by :mod:`path_tracking_mpc.plots`, the same
functions the in-process experiments use.
"""

from __future__ import annotations

import math

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from . import plots
from .config import ClassifierParams, ConfigError


@dataclass
class BagRun:
    bag_dir: Path
    params: dict
    scenario: object     # Scenario
    mode: str
    trace: object        # RunTrace
    metrics: dict
    series: dict         # station, alpha, switch_flag, rms (N, 4): the classifier over the run

    @property
    def scenario_name(self) -> str:
        return self.scenario.params.name


def _conditions_by_stamp(bag_dir) -> dict[int, tuple]:
    from . import ros_io
    from .bag.reader import BagReader

    reader = BagReader(bag_dir)
    out: dict[int, tuple] = {}
    if ros_io.TOPIC_CONDITION not in reader.topics():
        return out
    for _, _, _, msg in reader.messages([ros_io.TOPIC_CONDITION]):
        try:
            c = ros_io.condition_from_msg(msg)  # the one-row matrix, or an old bag's JointState
        except ValueError:
            continue  # junk a fault test injected: the controller refused it too
        if math.isfinite(c.alpha):
            out.setdefault(c.stamp_ns, (c.alpha, float(c.switch_flag), tuple(c.rms)))
    return out


def find_bag(path) -> Path:
    """A bag directory: ``path`` itself, or ``path/bag`` of a launcher run directory."""
    p = Path(path)
    if (p / "metadata.yaml").is_file() or list(p.glob("*.mcap")):
        return p
    if (p / "bag" / "metadata.yaml").is_file() or list((p / "bag").glob("*.mcap")):
        return p / "bag"
    raise ConfigError(f"{path}: not a bag directory (no metadata.yaml or .mcap)")


def load_bag_run(path) -> BagRun:
    from .analysis import (
        measurements_from_bag,
        params_from_bag,
        run_metrics_from_bag,
        scenario_from_bag,
        utilization_from_bag,
    )
    from .metrics import trace_from_measurements

    bag = find_bag(path)
    params = params_from_bag(bag)
    scenario = scenario_from_bag(bag, params)
    metrics = run_metrics_from_bag(bag, params, scenario)
    ms = measurements_from_bag(bag)
    trace = trace_from_measurements(ms, scenario, utilization_from_bag(bag))
    conds = _conditions_by_stamp(bag)
    stamps = [m.stamp_ns for m in ms[:len(trace.time)]]
    keep = [i for i, s in enumerate(stamps) if s in conds]
    rows = [conds[stamps[i]] for i in keep]
    series = {
        "station": trace.station[keep] if keep else np.zeros(0),
        "alpha": np.array([r[0] for r in rows], dtype=float),
        "switch_flag": np.array([r[1] for r in rows], dtype=float),
        "rms": np.array([r[2] for r in rows], dtype=float).reshape(-1, 4),
    }
    return BagRun(bag, params, scenario, str(params["mpc.mode"]), trace, metrics, series)


def _limits(params) -> tuple:
    cp = ClassifierParams.from_params(params)
    return (cp.yaw_acceleration_limits, cp.lateral_jerk_limits, cp.velocity_heading_error_limits,
            cp.velocity_heading_error_rate_limits)


def analyze(path, out) -> dict:
    """metrics.json and Fig. 10-13 style figures of one bag."""
    run = load_bag_run(path)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "metrics.json").write_text(json.dumps(run.metrics, indent=2))
    name = f"{run.scenario_name}_{run.mode}"
    traces = {run.mode: run.trace}
    if run.scenario_name == "circle":
        plots.fig4(traces, out / f"{name}_fig4.png")
    plots.track_figure(run.scenario.track, run.scenario.profile, traces, out / f"{name}_track.png",
                       f"{name}: path, curvature and speed (Fig. 10-11)")
    series = run.series if run.series["alpha"].size else None
    plots.deviation_figure(traces, series, out / f"{name}_deviation.png",
                           f"{name}: lateral deviation, alpha and switch flag (Fig. 12)")
    if series is not None:
        plots.classifier_figure(series, _limits(run.params), out / f"{name}_classifier.png",
                                f"{name}: classification variables, RMS (Fig. 13)")
    return run.metrics


def compare(paths: Sequence, out) -> str:
    """Table 3 of several bags beside the paper's (Markdown) and overlay plots per scenario."""
    from .experiments import classifier_summary, format_classifier_summary, format_fig4, format_table3

    runs = [load_bag_run(p) for p in paths]
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    by_scenario: dict[str, dict[str, BagRun]] = {}
    for r in runs:
        if r.mode in by_scenario.setdefault(r.scenario_name, {}):
            raise ConfigError(f"two bags of {r.scenario_name}/{r.mode}: {r.bag_dir} and "
                              f"{by_scenario[r.scenario_name][r.mode].bag_dir}")
        by_scenario[r.scenario_name][r.mode] = r
    parts = []
    laps = {sc: {m: r.metrics for m, r in d.items()} for sc, d in by_scenario.items() if sc != "circle"}
    for sc, d in by_scenario.items():
        sw = d.get("switched")
        if sc != "circle" and sw is not None and sw.series["alpha"].size:
            sw.metrics["classifier"] = classifier_summary(sw.series, ClassifierParams.from_params(sw.params))
    if laps:
        parts.append(format_table3(laps))
        parts.append(format_classifier_summary(laps))
    if "circle" in by_scenario:
        circle = {m: r.metrics for m, r in by_scenario["circle"].items()}
        parts.append(format_fig4(circle))
        plots.fig4({m: r.trace for m, r in by_scenario["circle"].items()}, out / "circle_fig4.png")
    for sc, d in by_scenario.items():
        traces = {m: r.trace for m, r in d.items()}
        first = next(iter(d.values()))
        sw = d.get("switched")
        series = sw.series if sw is not None and sw.series["alpha"].size else None
        plots.track_figure(first.scenario.track, first.scenario.profile, traces, out / f"{sc}_track.png",
                           f"{sc}: path, curvature and speed (Fig. 10-11)")
        plots.deviation_figure(traces, series, out / f"{sc}_deviation.png",
                               f"{sc}: lateral deviation, alpha and switch flag (Fig. 12)")
        if series is not None:
            plots.classifier_figure(series, _limits(sw.params), out / f"{sc}_classifier.png",
                                    f"{sc}: classification variables, RMS (Fig. 13)")
    table = "\n".join(parts)
    (out / "table3.md").write_text(table)
    (out / "metrics.json").write_text(json.dumps(
        {sc: {m: r.metrics for m, r in d.items()} for sc, d in by_scenario.items()}, indent=2))
    return table
