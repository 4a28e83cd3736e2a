"""What ``ptmpc experiment switching`` writes: ``switching.md`` (a row per lap: each mode's RMS and
max e, the per-lap and per-window oracles, the switch count and peak alpha; then the summary
and where y3 wins, binned) and ``switching_windows.csv`` (every window with its conditions).
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

#: the controllers of every lap: y2, y3 and the switched one (IV-B)
MODES = ("beta", "beta_ss", "switched")
#: where-y3-wins bins: variable -> (label, fixed edges; beyond the last edge counts in the last bin)
WHERE_BINS = {
    "ay": ("mean |a_y| (m/s^2)", [0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0]),
    "front_utilization": ("mean front tire utilization", [0.0, 0.2, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95]),
    "rear_utilization": ("mean rear tire utilization", [0.0, 0.2, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95]),
    "curvature": ("mean |kappa| (1/m)", [0.0, 0.001, 0.003, 0.005, 0.01, 0.015, 0.02, 0.03, 0.05]),
    "curvature_rate_s": ("mean |dkappa/ds| (1/m^2)", [0.0, 1e-5, 1e-4, 3e-4, 1e-3, 3e-3]),
    "curvature_rate_t": ("mean |dkappa/dt| (1/(m s))", [0.0, 1e-4, 1e-3, 3e-3, 0.01, 0.03, 0.1]),
}


def write_windows_csv(path: Path, pooled: Mapping[str, np.ndarray]) -> Path:
    """Every window of the laps with both modes completed: lap, end station, both RMS e, conditions."""
    keys = ("car", "road", "scenario", "station", "e_beta", "e_beta_ss", *WHERE_BINS)
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow([k if k not in ("station", "e_beta", "e_beta_ss") else
                    {"station": "station_m", "e_beta": "rms_e_beta_m", "e_beta_ss": "rms_e_beta_ss_m"}[k]
                    for k in keys])
        for i in range(pooled["e_beta"].size):
            w.writerow([pooled[k][i] if k in ("car", "road", "scenario") else f"{pooled[k][i]:.6g}"
                        for k in keys])
    return path


def _cell(run: Mapping) -> str:
    if run["completed"]:
        return f"{run['rms_dev_m']:.3f} / {run['max_dev_m']:.3f}"
    if not run["ran"]:
        return "ERROR"
    where = run.get("end_station_m")
    return f"NO: {run['end_reason']}" + (f" at s = {where:.0f} m" if where is not None else "")


def _num(value: float | None, fmt: str = ".3f") -> str:
    return "-" if value is None or not math.isfinite(value) else format(value, fmt)


def _yes(run: Mapping) -> str:
    return "yes" if run["completed"] else ("ERROR" if not run["ran"] else "NO")


def format_table(summary: Mapping) -> str:
    """The table, a row per lap."""
    lines = ["| car | road | scenario | beta RMS / max (m) | beta_ss RMS / max (m) | switched RMS / max (m) "
             "| per-lap oracle (m) | per-window oracle (m) | switches | peak alpha "
             "| completed beta / beta_ss / switched |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in summary["laps"]:
        runs = r["runs"]
        lo = r["lap_oracle"]
        oracle = "-" if lo["mode"] is None else f"{lo['rms_dev_m']:.3f} ({lo['mode']})"
        lines.append(f"| {r['car']} | {r['road']} | {r['scenario']} | {_cell(runs['beta'])} "
                     f"| {_cell(runs['beta_ss'])} | {_cell(runs['switched'])} | {oracle} "
                     f"| {_num(r['window_oracle']['rms_dev_m'])} "
                     f"| {'-' if r['switches'] is None else r['switches']} | {_num(r['peak_alpha'])} "
                     f"| {' / '.join(_yes(runs[m]) for m in MODES)} |")
    return "\n".join(lines) + "\n"


def _bin_labels(edges: Sequence[float]) -> list[str]:
    return [f"{edges[j]:g} - {edges[j + 1]:g}" for j in range(len(edges) - 2)] + [f">= {edges[-2]:g}"]


def format_where(where: Mapping) -> str:
    """Per variable: y3's win share per bin, pooled and per car, as ``share (decided windows)``."""
    parts = []
    for w in where.values():
        groups = list(w["groups"])
        lines = [f"### y3 win share by {w['label']}", "",
                 "| bin | " + " | ".join(groups) + " |", "|---|" + "---|" * len(groups)]
        for j, label in enumerate(_bin_labels(w["edges"])):
            cells = []
            for g in groups:
                x = w["groups"][g]
                n = x["y2_wins"][j] + x["y3_wins"][j]
                rate = x["y3_win_rate"][j]
                cells.append("-" if rate is None else f"{100 * rate:.0f} % ({n})")
            lines.append(f"| {label} | " + " | ".join(cells) + " |")
        parts.append("\n".join(lines) + "\n")
    return "\n".join(parts)


def _pct(share: float | None) -> str:
    return "-" if share is None else f"{100 * share:.0f} %"


def format_summary(summary: Mapping) -> str:
    """On how many laps beta_ss beats beta, how far switched is from the oracles, per car."""
    s = summary["summary"]
    a = s["all"]
    gap, room = a["switched_minus_lap_oracle_m"], a["lap_minus_window_oracle_m"]
    gap_w = a["switched_minus_window_oracle_m"]
    lines = ["## Summary", "",
             f"- Laps: {a['laps']} ({summary['runs']} runs); every run completed on "
             f"{a['laps_all_completed']}; runs that raised: {len(summary['errors'])}.",
             f"- beta_ss beats beta (lower lap RMS) on {a['beta_ss_beats_beta']} of the "
             f"{a['laps_both_modes_completed']} laps both complete.",
             f"- switched minus the per-lap oracle (laps switched completes): mean "
             f"{_num(gap['mean'], '.4f')} m, median {_num(gap['median'], '.4f')} m, max "
             f"{_num(gap['max'], '.4f')} m; within 1 mm on {gap['within_1mm']} of {gap['laps']}.",
             f"- switched minus the per-window oracle: mean {_num(gap_w['mean'], '.4f')} m over "
             f"{gap_w['laps']} laps.",
             f"- The room a perfect window-by-window switch has beyond the per-lap oracle: mean "
             f"{_num(room['mean'], '.4f')} m (max {_num(room['max'], '.4f')} m), "
             f"{_pct(room['mean_relative'])} of the per-lap oracle's RMS, over {room['laps']} laps.",
             f"- y3 tracks better in {_pct(a['y3_window_share'])} of the decided windows; the switched "
             f"run switches on {a['laps_that_switch']} laps ({a['switches']} switches), peak alpha "
             f"{_num(a['peak_alpha'])}.",
             ""]
    if a["failed_runs"]:
        lines += ["Runs that did not complete:", ""]
        lines += [f"- {f['car']} / {f['road']} / {f['scenario']} / {f['mode']}: {f['end_reason']}"
                  + ("" if f["end_station_m"] is None else f" at s = {f['end_station_m']:.0f} m")
                  for f in a["failed_runs"]]
        lines.append("")
    for e in summary["errors"]:
        lines.append(f"- ERROR {e['car']} / {e['road']} / {e['scenario']} / {e['mode']}: {e['error']}")
    if summary["errors"]:
        lines.append("")
    lines += ["| car | laps | all completed | beta_ss beats beta | switched - lap oracle, mean (m) "
              "| lap oracle - window oracle, mean (m) | y3 window share | laps that switch | peak alpha |",
              "|---|---|---|---|---|---|---|---|---|"]
    for car, c in s["by_car"].items():
        lines.append(f"| {car} | {c['laps']} | {c['laps_all_completed']} | {c['beta_ss_beats_beta']} / "
                     f"{c['laps_both_modes_completed']} "
                     f"| {_num(c['switched_minus_lap_oracle_m']['mean'], '.4f')} "
                     f"| {_num(c['lap_minus_window_oracle_m']['mean'], '.4f')} "
                     f"| {_pct(c['y3_window_share'])} | {c['laps_that_switch']} "
                     f"| {_num(c['peak_alpha'])} |")
    return "\n".join(lines) + "\n"


def format_targets(summary: Mapping) -> str:
    """Issue 20's targets, per car and pooled: met or not, with the counts."""
    t = summary["targets"]
    d = t["definition"]
    lines = [f"| car | laps | switched <= {d['within']:g} x min(beta, beta_ss) "
             f"(target {100 * d['share_within']:.0f} %) | <= {d['below']:g} x min "
             f"(target {100 * d['share_below']:.0f} %) | max dev beyond the worse fixed mode (target 0) "
             "| lost where both fixed complete (target 0) | median / worst ratio "
             f"| per-window oracle <= {d['below']:g} x min (the below target's hindsight ceiling) |",
             "|---|---|---|---|---|---|---|---|"]

    def ok(flag: bool) -> str:
        return "met" if flag else "**missed**"

    for name, s in [*t["by_car"].items(), ("all", t["all"])]:
        n = max(s["laps"], 1)
        lines.append(f"| {name} | {s['laps']} | {s['within']} ({100 * s['within'] / n:.0f} %, "
                     f"{ok(s['met']['within'])}) "
                     f"| {s['below']} ({100 * s['below'] / n:.0f} %, {ok(s['met']['below'])}) "
                     f"| {s['max_beyond_worse']} ({ok(s['met']['max_dev'])}) "
                     f"| {s['lost_where_both_complete']} ({ok(s['met']['lost'])}) "
                     f"| {_num(s['median_ratio'])} / {_num(s['worst_ratio'])} "
                     f"| {s['below_window_oracle']} ({100 * s['below_window_oracle'] / n:.0f} %) |")
    for sc, p in t["paper_road"].items():
        lines.append("")
        lines.append(f"- paper road, {sc}, shipped car: switched {_num(p['switched_rms_m'])} m RMS against "
                     f"the target {p['target_m']:.3f} m: {ok(p['met'])}")
    return "\n".join(lines) + "\n"


#: what the table's switches and peak alpha count, said under it
SWITCH_NOTE = ("switches: transitions of the switch flag (alpha >= classifier.transient_threshold, with its "
               "hysteresis). Under mpc.switch_law blend the tracking error is the blend of y2 and y3 by "
               "alpha's weight, so a switch there is that weight crossing the threshold, not a hard change "
               "of error.")


def format_report(summary: Mapping) -> str:
    return ("# Switching: the room a switched tracking error has\n\n" + format_table(summary) + "\n"
            + SWITCH_NOTE + "\n\n"
            + "## Targets (issue 20; every lap here is held out from calibration)\n\n"
            + format_targets(summary) + "\n"
            + format_summary(summary) + "\n## Where y3 wins (windows of the laps both modes complete)\n\n"
            + format_where(summary["where"])
            + f"\n{summary['runs']} runs, {summary['simulated_s']:.0f} s simulated, "
            f"{summary['wall_time_s']:.0f} s wall with {summary['workers']} workers.\n")
