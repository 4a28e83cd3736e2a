"""Analysis from bags: ``ptmpc analyze`` and ``ptmpc compare`` ("MCAP replay for analysis").

Everything comes from the bag: the measured odometry/IMU/steering (projected on the track the
run used, its parameters stored in the bag's metadata), the classifier's ``/classifier/condition``
and the controller's ``/control/mpc_step`` (``/control/diagnostics`` in old bags). Figures are the
paper's Fig. 10-13 (and Fig. 4 for the circle) drawn by :mod:`path_tracking_mpc.analysis.plots`, the same
functions the in-process experiments use. A bag of several cars (``ptmpc launch --cars N``) is
scored car by car (:func:`analyze_cars`: the namespaces of its topics, one ``metrics.json`` each).
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from ..classifier import VARIABLES
from ..config import ClassifierParams, ConfigError
from ..file_guard import read_bytes
from ..metrics import trace_from_measurements
from ..ros import codecs
from ..ros import interface as iface
from . import plots
from .from_bag import (
    car_namespaces,
    first_per_stamp,
    measurements_from_bag,
    params_from_bag,
    run_metrics_from_bag,
    scenario_from_bag,
    utilization_from_bag,
)
from .paper import (
    classifier_summary,
    format_classifier_rows,
    format_fig4,
    on_paper_road,
    paper_figures,
    write_scenario_figures,
)


@dataclass
class BagRun:
    bag_dir: Path
    params: dict
    scenario: object     # Scenario
    mode: str
    trace: object        # RunTrace
    metrics: dict
    series: dict         # station, alpha, switch_flag, rms (N, 4): the classifier over the run
    namespace: str = "/"  # the car's, in a bag of several cars

    @property
    def scenario_name(self) -> str:
        return self.scenario.params.name

    @cached_property
    def paper_road(self) -> bool:
        """Whether the run drove the paper's road (:func:`.experiments.on_paper_road`)."""
        return on_paper_road(self.scenario.track)


def _conditions_by_stamp(bag_dir, namespace: str = "/") -> dict[int, tuple]:
    def decode(msg):
        try:
            c = codecs.condition_from_msg(msg)  # the one-row matrix, or an old bag's JointState
        except ValueError:
            return None  # junk a fault test injected: the controller refused it too
        return (c.stamp_ns, (c.alpha, float(c.switch_flag), tuple(c.rms))) if math.isfinite(c.alpha) else None

    return first_per_stamp(bag_dir, iface.TOPIC_CONDITION, decode, namespace)


def find_bag(path) -> Path:
    """A bag directory: ``path`` itself, or ``path/bag`` of a launcher run directory."""
    p = Path(path)
    if (p / "metadata.yaml").is_file() or list(p.glob("*.mcap")):
        return p
    if (p / "bag" / "metadata.yaml").is_file() or list((p / "bag").glob("*.mcap")):
        return p / "bag"
    raise ConfigError(f"{path}: not a bag directory (no metadata.yaml or .mcap)")


def load_bag_run(path, namespace: str = "/") -> BagRun:
    """One run of a bag: the car in ``namespace`` (``/``: a one-car bag)."""
    bag = find_bag(path)
    params = params_from_bag(bag, namespace=namespace)
    scenario = scenario_from_bag(bag, params, namespace)
    metrics = run_metrics_from_bag(bag, params, scenario, namespace)
    ms = measurements_from_bag(bag, namespace=namespace)
    trace = trace_from_measurements(ms, scenario, utilization_from_bag(bag, namespace))
    conds = _conditions_by_stamp(bag, namespace)
    stamps = [m.stamp_ns for m in ms[:len(trace.time)]]
    keep = [i for i, s in enumerate(stamps) if s in conds]
    rows = [conds[stamps[i]] for i in keep]
    series = {
        "station": trace.station[keep] if keep else np.zeros(0),
        "alpha": np.array([r[0] for r in rows], dtype=float),
        "switch_flag": np.array([r[1] for r in rows], dtype=float),
        "rms": np.array([r[2] for r in rows], dtype=float).reshape(-1, len(VARIABLES)),
    }
    return BagRun(bag, params, scenario, str(params["mpc.mode"]), trace, metrics, series, namespace)


def analyze(path, out, namespace: str = "/") -> dict:
    """metrics.json and Fig. 10-13 style figures of one bag (of its car in ``namespace``)."""
    return _write_analysis(load_bag_run(path, namespace), Path(out))


def _write_analysis(run: BagRun, out: Path) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    (out / "metrics.json").write_text(json.dumps(run.metrics, indent=2))
    name = f"{run.scenario_name}_{run.mode}"
    traces = {run.mode: run.trace}
    if run.scenario_name == "circle":
        plots.fig4(traces, out / f"{name}_fig4.png")
    series = run.series if run.series["alpha"].size else None
    write_scenario_figures(out, name, run.scenario, traces, series, ClassifierParams.from_params(run.params))
    return run.metrics


def analyze_cars(path, out) -> dict[str, BagRun]:
    """Every car of a bag (:func:`~.from_bag.car_namespaces`) analysed as :func:`analyze` does:
    namespace -> its run; a one-car bag writes ``out/metrics.json``, the car ``/car1`` of several
    ``out/car1/metrics.json`` (and its figures there)."""
    bag = find_bag(path)
    runs = {ns: load_bag_run(bag, ns) for ns in car_namespaces(bag)}
    for ns, run in runs.items():
        _write_analysis(run, Path(out) / ns.strip("/"))
    return runs


# --- compare ----------------------------------------------------------------------------------

def run_label(bag_dir: Path) -> str:
    """A run's default label: its launcher run directory (``RUN/bag`` -> ``RUN``), else the bag's."""
    bag_dir = Path(bag_dir).resolve()
    return bag_dir.parent.name if bag_dir.name == "bag" and bag_dir.parent.name else bag_dir.name


def unique_labels(labels: Sequence[str]) -> list[str]:
    """``a, a, b`` -> ``a, a (2), b``: every run keeps a label of its own."""
    seen: dict[str, int] = {}
    out = []
    for lab in labels:
        seen[lab] = seen.get(lab, 0) + 1
        out.append(lab if seen[lab] == 1 else f"{lab} ({seen[lab]})")
    return out


def road_description(run: BagRun) -> str:
    sc = run.scenario.params
    w = sc.window
    end = "end" if w[1] < 0 else f"{w[1]:g}"
    return f"{Path(str(sc.track_file)).name} [{w[0]:g}, {end}] m, {run.scenario.track.length:.0f} m"


#: parameters that say where a run was written or which process ran it, not how it ran
NOT_A_DIFFERENCE = ("scenario.track_file",)


def differing_params(runs: Sequence[BagRun]) -> dict[str, list]:
    """Every parameter whose value is not the same in all ``runs`` (missing: None), sorted by name.
    The track file is compared by its name (a path differs from machine to machine)."""
    keys = sorted(set().union(*(r.params.keys() for r in runs)))
    out: dict[str, list] = {}
    for k in keys:
        vals = [r.params.get(k) for r in runs]
        if k in NOT_A_DIFFERENCE:
            vals = [None if v is None else Path(str(v)).name for v in vals]
        norm = [json.dumps(v, sort_keys=True, default=str) for v in vals]
        if len(set(norm)) > 1:
            out[k] = vals
    return out


def _fmt_value(v) -> str:
    if v is None:
        return "(absent)"
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_fmt_value(x) for x in v) + "]"
    return str(v)


def format_runs_table(runs: Sequence[BagRun], labels: Sequence[str]) -> str:
    """One row per run. The paper's Table 3 columns only where the run drove the paper's road in
    one of its two laps (same road and a_c as the shipped normal/aggressive scenario) with one of
    its four controllers; elsewhere n/a, and the road column says which track and window."""
    lines = ["| run | scenario | controller | road | max dev (m) | RMS dev (m) | std yaw rate (rad/s) "
             "| completed | paper max | paper RMS | paper std yr | max speed err (m/s) "
             "| max front / rear tire use |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    nan = float("nan")
    for lab, r in zip(labels, runs):
        m = r.metrics
        paper = paper_row(r)
        pcols = " | ".join(f"{x:.2f}" for x in paper) if paper else "n/a | n/a | n/a"
        road = "paper's road" if r.paper_road else road_description(r)
        lines.append(f"| {lab} | {r.scenario_name} | {r.mode} | {road} | {m.get('max_dev_m', nan):.3f} | "
                     f"{m.get('rms_dev_m', nan):.3f} | {m.get('std_yaw_rate_radps', nan):.3f} | "
                     f"{'yes' if m.get('completed') else 'NO'} | {pcols} | "
                     f"{m.get('max_speed_error_mps', nan):.3f} | {m.get('max_front_utilization', nan):.3f} / "
                     f"{m.get('max_rear_utilization', nan):.3f} |")
    return "\n".join(lines) + "\n"


def paper_row(run: BagRun):
    """The paper's Table 3 figures for this run, or None (:func:`.experiments.paper_figures`)."""
    return paper_figures(run.scenario_name, run.mode, run.scenario.params, run.scenario.track)


def run_facts(bag_dir: Path) -> dict:
    """How the launcher ran a bag's run (its ``run.json`` beside the bag): lockstep or real time,
    one process per node or composed (``--compose``; runs from before it had one process per
    node); {} for a bag without one."""
    f = Path(bag_dir).resolve().parent / "run.json"
    if not f.is_file():
        return {}
    try:  # a regular file under 16 MB only (ours are ~3 kB)
        run = json.loads(read_bytes(f, "run.json", 16 * 1024 * 1024))
    except (ValueError, RecursionError):  # ConfigError too: unreadable, a FIFO, too large, not JSON
        return {}
    out = {}
    if "lockstep" in run:
        out["run.json: lockstep"] = bool(run["lockstep"])
        out["run.json: composed"] = bool(run.get("composed", False))
    return out


def format_differences(diff: Mapping[str, list], labels: Sequence[str]) -> str:
    if not diff:
        return "All runs have the same parameters.\n"
    lines = ["| parameter | " + " | ".join(labels) + " |", "|---|" + "---|" * len(labels)]
    for k, vals in diff.items():
        lines.append(f"| `{k}` | " + " | ".join(_fmt_value(v) for v in vals) + " |")
    return "\n".join(lines) + "\n"


def _slug(text: str) -> str:

    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text).strip("_") or "run"


def compare(paths: Sequence, out, labels: Sequence[str] | None = None) -> str:
    """Any set of runs side by side (``ptmpc compare``): each labelled by its run directory (or
    ``labels``); one row per run with the paper's Table 3 columns only where the run drove the
    paper's road; the parameters in which the runs differ, from each bag's stored parameters;
    overlay figures per road (the circle: Fig. 4)."""
    if not paths:
        raise ConfigError("compare: no bag given")
    if labels is not None and len(labels) != len(paths):
        raise ConfigError(f"--labels: {len(labels)} labels for {len(paths)} runs")
    runs = [load_bag_run(p) for p in paths]
    names = unique_labels(list(labels) if labels is not None else [run_label(r.bag_dir) for r in runs])
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    for r in runs:
        if r.mode == "switched" and r.scenario_name != "circle" and r.series["alpha"].size:
            r.metrics["classifier"] = classifier_summary(r.series, ClassifierParams.from_params(r.params))
    diff = differing_params(runs)
    facts = [run_facts(r.bag_dir) for r in runs]
    for key in sorted(set().union(*facts)):
        vals = [f.get(key) for f in facts]
        if len({json.dumps(v) for v in vals}) > 1:
            diff[key] = vals
    parts = ["**Runs**\n", format_runs_table(runs, names), "\n**Parameters that differ**\n",
             format_differences(diff, names)]
    # each switched run's classifier: its variables' peak RMS against L1/L2 (Table 1), alpha
    classified = [(lab, r.metrics["classifier"]) for lab, r in zip(names, runs) if "classifier" in r.metrics]
    if classified:
        parts += ["\n**Classifier (switched runs)**\n", format_classifier_rows(classified, "run")]
    circle = [(lab, r) for lab, r in zip(names, runs) if r.scenario_name == "circle"]
    if circle:
        parts += ["\n**Fig. 4 (circle runs)**\n", format_fig4({lab: r.metrics for lab, r in circle},
                                                            labels=[lab for lab, _ in circle])]
        plots.fig4({lab: r.trace for lab, r in circle}, out / "circle_fig4.png")
    # overlays: one set of figures per road (runs on the same path are drawn together)
    groups: dict[str, list[tuple[str, BagRun]]] = {}
    for lab, r in zip(names, runs):
        # a lap of the paper's road is named by its scenario (normal_track.png, ...), any other
        # road by its scenario, track file and length
        key = r.scenario_name if r.scenario_name == "circle" or r.paper_road else _slug(
            f"{r.scenario_name}_{Path(str(r.scenario.params.track_file)).stem}_{r.scenario.track.length:.0f}m")
        groups.setdefault(key, []).append((lab, r))
    for key, members in groups.items():
        traces = {lab: r.trace for lab, r in members}
        first = members[0][1]
        sw = next((r for _, r in members if r.mode == "switched" and r.series["alpha"].size), None)
        series, cp = (sw.series, ClassifierParams.from_params(sw.params)) if sw is not None else (None, None)
        write_scenario_figures(out, key, first.scenario, traces, series, cp)
    table = "\n".join(parts)
    (out / "table3.md").write_text(table)
    (out / "metrics.json").write_text(json.dumps(
        {lab: {"bag": str(r.bag_dir), "scenario": r.scenario_name, "controller": r.mode,
               "paper_road": r.paper_road, "paper": paper_row(r), **r.metrics}
         for lab, r in zip(names, runs)}, indent=2, default=str))
    (out / "differences.json").write_text(json.dumps(
        {"labels": names, "parameters": diff}, indent=2, default=str))
    return table
