"""What ``ptmpc calibrate`` writes: ``classifier.yaml`` (the derived L1/L2 as a parameter overlay),
the points CSV, Fig. 7 (y3's win rate per RMS segment of each variable) and ``calibrate.md``.
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from ..analysis.plots import COLORS
from ..classifier import PAPER_VARIABLES, VARIABLE_UNITS, VARIABLES
from ..config import to_param_file_text


def write_overlay(path: Path, overlay: Mapping[str, Sequence[float]], variables: Mapping) -> Path:
    """``classifier.yaml``: a ROS parameter file of the four limits (``--params`` overlay)."""
    head = ["# ptmpc calibrate: classifier limits [L1, L2] from the Fig. 7 procedure (calibrate.md).",
            "#   ptmpc experiment table3 --out DIR --params <this file>"]
    for v in PAPER_VARIABLES:
        d = variables[v]
        head.append(f"# {v}: " + ("derived" if d["status"] == "calibrated"
                                  else f"shipped kept ({d['status']}: {d['reason']})"))
    body = to_param_file_text({k: [float(x) for x in val] for k, val in overlay.items()})
    path.write_text("\n".join(head) + "\n" + body)
    return path


def write_classifier(path: Path, overlay: Mapping, chosen: Mapping, opts) -> Path:
    """``classifier.yaml``: the whole derived classifier (every ``classifier.*`` limit, weight and
    direction, the threshold and the hysteresis) as a ROS parameter file (``--params`` overlay)."""
    tr, ho = chosen["train"], chosen["held_out"]
    head = ["# ptmpc calibrate: the condition classifier derived from data (calibrate.md).",
            f"# chosen: {chosen['label']}",
            f"# training roads (seed {opts.seed}, {opts.paths} paths): mean switched / min(beta, beta_ss) "
            f"RMS {tr['mean_ratio']:.3f}, within 1.02 x on {tr['within_1_02']} of {tr['laps']} laps",
            f"# held-out roads ({opts.validation_paths} paths, never trained on): mean "
            f"{ho['mean_ratio']:.3f}, within 1.02 x on {ho['within_1_02']} of {ho['laps']} laps, "
            f"below 0.95 x on {ho['below_0_95']}",
            "#   ptmpc experiment table3 --out DIR --params <this file>"]
    body = to_param_file_text({k: (list(v) if isinstance(v, (list, tuple)) else v)
                               for k, v in overlay.items()})
    path.write_text("\n".join(head) + "\n" + body)
    return path


def write_points_csv(path: Path, cols: Mapping[str, list]) -> Path:
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["a_y_mps2", "path", "lap", "station_m", *(f"rms_{v}" for v in VARIABLES),
                    "rms_e_beta_m", "rms_e_beta_ss_m"])
        for k in range(len(cols["e_beta"])):
            w.writerow([cols["a_y"][k], cols["path"][k], cols["lap"][k], f"{cols['station'][k]:.3f}",
                        *(f"{x:.6g}" for x in cols["rms"][k]),
                        f"{cols['e_beta'][k]:.6g}", f"{cols['e_beta_ss'][k]:.6g}"])
    return path


def plot_fig7(path: Path, variables: Mapping, opts) -> Path:
    """Fig. 7 redrawn: per variable and segment, the share of points each controller tracks better
    in (stacked to 100 %), the decided points per segment, and L1/L2 derived (red) and shipped
    (black, dashed)."""
    import matplotlib  # matplotlib on use: ~1.5 s to import, paid only when a figure is drawn

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # matplotlib on use: ~1.5 s to import, paid only when a figure is drawn


    fig, axes = plt.subplots(2, 2, figsize=(12, 8))
    for ax, v in zip(axes.ravel(), PAPER_VARIABLES):
        d = variables[v]
        seg = d["segments"]
        edges = np.array(seg["edges"])
        y2, y3 = np.array(seg["y2_wins"], dtype=float), np.array(seg["y3_wins"], dtype=float)
        n = y2 + y3
        share3 = np.where(n > 0, y3 / np.maximum(n, 1), 0.0)
        share2 = np.where(n > 0, 1.0 - share3, 0.0)
        centers, width = 0.5 * (edges[:-1] + edges[1:]), 0.9 * np.diff(edges)
        sparse = n < opts.min_points
        ax.bar(centers, 100 * share2, width, color=COLORS["beta"], label="with beta (y2) better")
        ax.bar(centers, 100 * share3, width, bottom=100 * share2, color=COLORS["beta_ss"],
               label="with beta_ss (y3) better")
        for c, k, sp in zip(centers, n, sparse):
            ax.text(c, 101, f"{int(k)}", ha="center", va="bottom", fontsize=7, color="0.5" if sp else "k")
        ax.axhline(50.0, color="k", lw=0.5)
        ax.axhline(100 * opts.steady_share, color="0.6", lw=0.5, ls=":")
        for lim, style, label in ((d["limits"] if d["status"] == "calibrated" else None, "-", "derived"),
                                  (d["shipped"], "--", "shipped")):
            if lim is None:
                continue
            for x, name in zip(lim, ("L1", "L2")):
                ax.axvline(x, color="tab:red" if style == "-" else "k", ls=style, lw=1.2)
                ax.text(x, 3, f" {label} {name}", rotation=90, fontsize=7, va="bottom")
        ax.set_xlim(0.0, max(edges[-1], d["shipped"][1] * 1.05))
        ax.set_ylim(0.0, 112.0)
        ax.set_xlabel(f"RMS {v} ({VARIABLE_UNITS[v]})")
        ax.set_ylabel("share of points (%)")
        ax.set_title(f"{v}: {d['status']}", fontsize=10)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=2, fontsize=8)
    fig.suptitle("Fig. 7 redrawn: better-tracking points per RMS segment (numbers: decided points; "
                 f"grey: fewer than {opts.min_points})", fontsize=10)
    fig.tight_layout(rect=(0.0, 0.04, 1.0, 1.0))
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _fmt(x: float | None) -> str:
    return "-" if x is None else f"{x:.4g}"


def format_limits(summary: Mapping) -> str:
    lines = ["| variable | unit | Table 1 L1 / L2 | shipped L1 / L2 | derived L1 / L2 | status "
             "| max RMS seen |",
             "|---|---|---|---|---|---|---|"]
    for v in PAPER_VARIABLES:
        d = summary["variables"][v]
        derived = f"{_fmt(d['L1'])} / {_fmt(d['L2'])}" if d["status"] == "calibrated" else "- (shipped kept)"
        status = d["status"] + (f": {d['reason']}" if d["reason"] else "")
        lines.append(f"| {v} | {VARIABLE_UNITS[v]} | {_fmt(d['paper'][0])} / {_fmt(d['paper'][1])} | "
                     f"{_fmt(d['shipped'][0])} / {_fmt(d['shipped'][1])} | {derived} | {status} | "
                     f"{_fmt(d['max_rms'])} |")
    return "\n".join(lines) + "\n"


def format_table3_rows(rows: Sequence[Mapping]) -> str:
    lines = ["| scenario | controller | limits | max dev (m) | RMS dev (m) | std yaw rate (rad/s) "
             "| completed | transient share | max alpha | paper max / RMS / std yr |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['scenario']} | {r['controller']} | {r['limits']} | {r['max_dev_m']:.3f} | "
                     f"{r['rms_dev_m']:.3f} | {r['std_yaw_rate_radps']:.3f} | "
                     f"{'yes' if r['completed'] else 'NO'} | "
                     f"{'-' if r['transient_share'] is None else format(r['transient_share'], '.3f')} | "
                     f"{'-' if r['max_alpha'] is None else format(r['max_alpha'], '.3f')} | "
                     + " / ".join(f"{x:.2f}" for x in r["paper"]) + " |")
    return "\n".join(lines) + "\n"


def format_candidates(summary: Mapping) -> str:
    """The closed-loop check: each candidate on the training and the held-out roads."""
    lines = ["| classifier | open-loop ratio | train: mean ratio | within 1.02 x | below 0.95 x | lost "
             "| held out: mean ratio | within 1.02 x | below 0.95 x | lost | max dev > worse fixed "
             "| switches / lap |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for c in summary["candidates"]:
        tr, ho = c["train"], c["held_out"]
        ol = "-" if c["open_loop"] is None else f"{c['open_loop']['mean_ratio']:.3f}"
        mark = " **(chosen)**" if c["label"] == summary["chosen"] else ""
        lines.append(f"| {c['label']}{mark} | {ol} | {tr['mean_ratio']:.3f} | "
                     f"{tr['within_1_02']} / {tr['laps']} | {tr['below_0_95']} | {tr['lost']} | "
                     f"{ho['mean_ratio']:.3f} | "
                     f"{ho['within_1_02']} / {ho['laps']} | {ho['below_0_95']} | {ho['lost']} | "
                     f"{tr['max_dev_beyond_worse_fixed'] + ho['max_dev_beyond_worse_fixed']} | "
                     f"{_fmt(ho['switches_per_lap'])} |")
    return "\n".join(lines) + "\n"


def format_terms(summary: Mapping) -> str:
    """Per variable, direction and reading of Fig. 7: the limits, or why none."""
    keys = [k for k in next(iter(summary["terms"].values())) if k != "segments"]
    lines = ["| variable | " + " | ".join(keys) + " |", "|---|" + "---|" * len(keys)]
    for v, row in summary["terms"].items():
        cells = []
        for k in keys:
            t = row[k]
            cells.append(f"{_fmt(t['limits'][0])} / {_fmt(t['limits'][1])}" if t["limits"] else "-")
        lines.append(f"| {v} ({VARIABLE_UNITS[v]}) | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def format_segments(summary: Mapping) -> str:
    out = []
    for v in PAPER_VARIABLES:
        seg = summary["variables"][v]["segments"]
        e = seg["edges"]
        out += [f"**{v}** ({VARIABLE_UNITS[v]})", "",
                "| segment | RMS range | decided points | ties | y2 (beta) better | y3 (beta_ss) better |",
                "|---|---|---|---|---|---|"]
        for j in range(len(e) - 1):
            n = seg["y2_wins"][j] + seg["y3_wins"][j]
            r = seg["y3_win_rate"][j]
            y2 = "-" if r is None else f"{100 * (1 - r):.0f} %"
            y3 = "-" if r is None else f"{100 * r:.0f} %"
            top = f"{e[j + 1]:.4g}" if j < len(e) - 2 or seg["max"] <= e[-1] else f"{seg['max']:.4g} (max)"
            out.append(f"| {j + 1} | {e[j]:.4g} - {top} | {n} | {seg['ties'][j]} | {y2} | {y3} |")
        out.append("")
    return "\n".join(out)


def format_report(summary: Mapping) -> str:
    o = summary["options"]
    def level(x: Mapping) -> str:
        text = f"{x['asked']:g}"
        if x["capped"]:
            text += f" (runs at {x['run']:g}" + (", as another level" if x["duplicate"] else "") + ")"
        if x["profile_peak_ay_mps2"]:
            text += f" -> profile peak {x['profile_peak_ay_mps2']:.2f}"
        return text

    lv = ", ".join(level(x) for x in summary["levels"])
    incomplete = [r for r in summary["runs"] if r["end_reason"] != "completed"]
    lines = [
        "# The condition classifier from data (`ptmpc calibrate`)", "",
        f"- car: mass {summary['car']['mass']:g} kg, mu {summary['car']['friction_coefficient']:g}, "
        f"wheelbase {summary['car']['wheelbase']:g} m; plant `{summary['plant']}`; "
        f"scenario file `{o['scenario']}` for the speed profile's other limits",
        f"- a_y levels (m/s^2): {lv}; the car holds at most {summary['grip_limit_mps2']:.2f} m/s^2",
        f"- {o['paths']} seeded paths (seed {o['seed']}) of about {o['path_length']:g} m, |kappa| "
        f"{o['kappa_range'][0]:g} - {o['kappa_range'][1]:g} 1/m, |dkappa/ds| up to "
        f"{o['rate_range'][1]:g} 1/m^2 (`paths/`)",
        f"- {len(summary['runs'])} runs; "
        + (f"{len(incomplete)} did not complete: "
           + ", ".join(f"a_y {r['a_y']:g} path {r['path']} {r['mode']} ({r['end_reason']})"
                       for r in incomplete)
           if incomplete else "all completed"),
        f"- points: {summary['points']} (one per {o['window_updates']} classifier update(s) of the beta run, "
        f"RMS window {summary['classifier']['rms_window_s']:g} s), {summary['decided_points']} decided "
        f"(|RMS e difference| > {o['tie_tolerance']:g} m); y3 better in "
        + ("-" if summary["y3_win_share"] is None else f"{100 * summary['y3_win_share']:.1f} %")
        + " of the decided points (per a_y: "
        + ", ".join(f"{a}: {'-' if x is None else format(100 * x, '.0f') + ' %'}"
                    for a, x in summary["y3_win_share_by_level"].items()) + ")",
        "",
        f"Criterion (the paper's reading of Fig. 7): [0, the {o['range_quantile']:g} quantile of the RMS] of "
        f"each variable in {o['segments']} equal segments (points above it in the last one); **L1** = the "
        "upper edge of the lowest run of segments where y2 "
        f"(beta) tracks better in at least {100 * o['steady_share']:.0f} % of the points, **L2** = the lower "
        f"edge of the segment from which on y3 (beta_ss) is better in more than "
        f"{100 * o['transient_share']:.0f} % of the points in every segment to the top; segments with fewer "
        f"than {o['min_points']} decided points are skipped. A variable without both keeps its shipped "
        "limits.", "",
        "## Limits", "", format_limits(summary),
        "`table1_limits.yaml` holds these limits (derived, or shipped where kept).", "",
    ]
    lines += [
        "## The whole classifier", "",
        "Every variable (Table 1's four and the candidates), in both directions (+: a high value means "
        "transient, y3, as Fig. 8; -: it means steady, y2) and with both readings of Fig. 7 (paper_70: "
        "the criterion above; even_90: L1 where y2 stops holding half the points, L2 from where y3 "
        "wins 90 %), on the same segments. `-`: no trend in that reading.", "", format_terms(summary),
        "Each term alone, then the best with a second one, at hysteresis 0 and 0.2, ranked by the "
        "open-loop ratio (each lap's RMS e stitched window by window from the beta and the beta_ss run "
        "as the classifier's flag picks, over the lap's min(beta, beta_ss)); the best go to the closed "
        "loop beside the paper's Table 1 classifier, Table 1 with the derived limits, and blends "
        "(`mpc.switch_law: blend`) whose y3 weight ramps down with grip use between two quantiles "
        "of its RMS (`span_<lo>_<hi>`). Ratio: the "
        "switched run's RMS e over min(beta, beta_ss) on the same lap (a lap switched loses and a "
        f"fixed mode completes counts {10:g}). Chosen: the lowest mean ratio on the training roads; "
        "the held-out roads (another seed) are reported, never used to choose.", "",
        format_candidates(summary),
        f"`classifier.yaml` holds the chosen classifier ({summary['chosen']}); `table1_limits.yaml` Table "
        "1's four limits alone.", ""]
    if "table3" in summary:
        lines += ["## Table 3 with the shipped and the derived classifier", "",
                  "original, beta and beta_ss do not read `classifier.*`: one run each; the switched "
                  "controller once as shipped, once with `classifier.yaml`.",
                  "", format_table3_rows(summary["table3"])]
    lines += ["## Win rates per segment (Fig. 7, `fig7.png`)", "", format_segments(summary),
              f"Wall time {summary.get('wall_time_s', float('nan')):.0f} s."]
    return "\n".join(lines) + "\n"

