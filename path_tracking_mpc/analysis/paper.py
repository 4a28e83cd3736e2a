"""The paper's own numbers and road, and the tables and figures that set a run beside them.

Table 3 of the paper (:data:`PAPER_TABLE3`), the 1.5 km road of its section V
(:func:`on_paper_road`: the shipped window of the racing line), the Markdown of Table 3 and
Fig. 4 as the demo, ``ptmpc experiment`` and ``ptmpc compare`` print them, and the
classifier summary of Fig. 13 (peak RMS of each variable against its L1/L2).
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from ..baselines import BASELINES
from ..classifier import (
    PAPER_VARIABLES,
    VARIABLES,
    shown_variables,
    variable_directions,
    variable_limits,
    variable_weights,
)
from ..config import ClassifierParams, default_config_dir, load_scenario_params, overrides_from_files
from ..controller import MODES
from ..metrics import RunTrace
from ..track import Track
from . import plots

# Table 3 of the paper (max |e| m, RMS e m, std yaw rate rad/s), for comparison only.
PAPER_TABLE3 = {
    "normal": {"original": (0.27, 0.12, 0.10), "beta": (0.22, 0.06, 0.10),
               "beta_ss": (0.23, 0.07, 0.09), "switched": (0.21, 0.06, 0.09)},
    "aggressive": {"original": (2.76, 0.68, 0.16), "beta": (0.78, 0.17, 0.15),
                   "beta_ss": (0.49, 0.13, 0.13), "switched": (0.49, 0.11, 0.13)},
}


TABLE3_SCENARIOS = ("normal", "aggressive")

#: Table 3's row of the switched controller with the paper's own classifier and hard switch
#: (config/variants/paper_table1_classifier.yaml), beside ``switched`` as shipped (issue 20)
SWITCHED_TABLE1 = "switched_table1"
PAPER_CLASSIFIER_FILE = "variants/paper_table1_classifier.yaml"
for _lap in PAPER_TABLE3.values():
    _lap[SWITCHED_TABLE1] = _lap["switched"]


def paper_classifier_overrides() -> dict:
    """The paper's classifier and switch (:data:`PAPER_CLASSIFIER_FILE` of the config dir) as overrides."""
    return overrides_from_files([default_config_dir() / PAPER_CLASSIFIER_FILE])


#: a run is on the paper's road when its path has the shipped window's length and curvature
#: (anywhere in the plane: the road, not its placement), within these tolerances
PAPER_ROAD_LENGTH_TOL_M = 0.5


PAPER_ROAD_CURVATURE_TOL = 1e-3   # 1/m, at every 1 m station


@functools.lru_cache(maxsize=1)
def _paper_road_curvature():
    """(length, curvature at 1 m stations) of the paper's 1.5 km road: the shipped ``normal``
    scenario's track and window (config/scenarios/normal.yaml)."""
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


def classifier_summary(switched: Mapping, cp: ClassifierParams) -> dict:
    """How close the switched run came to switching: peak alpha, the share of steps transient,
    and each variable's peak RMS beside Table 1's L1/L2 (the question of Fig. 13)."""
    rms = np.asarray(switched["rms"]).reshape(-1, len(VARIABLES))
    alpha = np.asarray(switched["alpha"], dtype=float)
    flags = np.asarray(switched["switch_flag"], dtype=float)
    station = np.asarray(switched["station"], dtype=float)
    limits, weights = variable_limits(cp), variable_weights(cp)
    directions = variable_directions(cp)
    out = {"max_alpha": float(alpha.max()) if alpha.size else float("nan"),
           "station_of_max_alpha_m": float(station[int(np.argmax(alpha))]) if alpha.size else float("nan"),
           "transient_share": float(flags.mean()) if flags.size else 0.0,
           "threshold": cp.transient_threshold, "variables": {}}
    for name in shown_variables(cp):
        i = VARIABLES.index(name)
        col = rms[:, i] if rms.size else np.zeros(1)
        out["variables"][name] = {"max_rms": float(col.max()), "L1": limits[i][0], "L2": limits[i][1],
                                  "share_above_L1": float(np.mean(col > limits[i][0])),
                                  "weight": weights[i]}
        if name not in PAPER_VARIABLES:  # a candidate (Table 1's have no direction)
            out["variables"][name]["direction"] = directions[i]
        if name == cp.gate_variable:
            out["variables"][name]["gate"] = True
            out["variables"][name]["gate_law"] = cp.gate_law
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
            gate = "or gate" if v.get("gate_law") == "or" else "gate"  # and: the gate of old summaries
            notes = [n for n, on in ((gate, v.get("gate")), ("inverted", v.get("direction", 1) < 0)) if on]
            shown = name + (f" ({', '.join(notes)})" if notes else "")
            lines.append(f"| {lab} | {shown} | {v['max_rms']:.4g} | {v['L1']:.4g} | {v['L2']:.4g} | "
                         f"{v['share_above_L1']:.3f} | {v['weight']:.1f} |")
        lines.append(f"| {lab} | **alpha** | {c['max_alpha']:.3f} "
                     f"(s = {c['station_of_max_alpha_m']:.0f} m) | | "
                     f"{c['threshold']:.2f} | {c['transient_share']:.3f} (transient) | |")
    return "\n".join(lines) + "\n"


def write_scenario_figures(out: Path, name: str, scen, traces: Mapping[str, RunTrace], switched: dict | None,
                           cp: ClassifierParams | None) -> list[Path]:
    """Fig. 10-11 (path, curvature, speed) and Fig. 12 (deviation, alpha, switch flag) of
    ``traces``; Fig. 13 (the classifier's RMS against L1/L2) only with a switched run's series."""
    figures = [
        plots.track_figure(scen.track, scen.profile, traces, out / f"{name}_track.png",
                           f"{name}: path, curvature and speed (Fig. 10-11)"),
        plots.deviation_figure(traces, switched, out / f"{name}_deviation.png",
                               f"{name}: lateral deviation, alpha and switch flag (Fig. 12)"),
    ]
    if switched is not None:
        figures.append(plots.classifier_figure(switched, cp, out / f"{name}_classifier.png",
                                               f"{name}: classification variables, RMS (Fig. 13)"))
    return figures


def format_table3(metrics: Mapping) -> str:
    lines = ["| scenario | controller | max dev (m) | RMS dev (m) | std yaw rate (rad/s) | completed "
             "| paper max | paper RMS | paper std yr | max speed err (m/s) | max front / rear tire use |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for sc in TABLE3_SCENARIOS:
        if sc not in metrics:
            continue
        for m in MODES + (SWITCHED_TABLE1,) + BASELINES:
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
