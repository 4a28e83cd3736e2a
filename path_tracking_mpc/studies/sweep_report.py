"""What a sweep found: ``sweep.md`` (per axis and controller, where each one first fails, and
how: the failure boundary against the nominal value) and the heatmaps of two axes at a time.
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from ..analysis import plots
from ..config import (
    ConfigError,
    load_scenario_params,
)
from .sweep_spec import AXES, FAILURE_LABEL, FAILURE_LETTER, FAILURES, Sweep, axis_values


def _fmt(v: float) -> str:
    return f"{v:g}"


def _groups(rows: Sequence[dict], axis: str, sweep: Sweep) -> list[tuple[str, float, float, list[dict]]]:
    """(label, lo, hi, rows) per value of ``axis`` (grid), or per bin of it (random draws)."""
    vals = sorted({r[axis] for r in rows})
    if sweep.samples is None or len(vals) <= 6:
        return [(_fmt(v), v, v, [r for r in rows if r[axis] == v]) for v in vals]
    lo, hi = vals[0], vals[-1]
    edges = np.linspace(lo, hi, 6)
    out = []
    for i in range(5):
        a, b = edges[i], edges[i + 1]
        sel = [r for r in rows if (a <= r[axis] < b) or (i == 4 and r[axis] == b)]
        out.append((f"{a:.3g}-{b:.3g}", float(a), float(b), sel))
    return out


def _worst(rows: Iterable[dict]) -> str:
    return max((r["failure"] for r in rows), key=FAILURES.index, default="ok")


def _cell(rows: Sequence[dict]) -> str:
    bad = [r for r in rows if r["failure"] != "ok"]
    if not rows:
        return "-"
    if not bad:
        return f"ok {len(rows)}/{len(rows)}" if len(rows) > 1 else "ok"
    counts = {f: sum(r["failure"] == f for r in bad) for f in FAILURES[1:]}
    letters = " ".join(f"{FAILURE_LETTER[f]}{n}" if len(rows) > 1 else FAILURE_LETTER[f]
                       for f, n in counts.items() if n)
    return f"{letters} of {len(rows)}" if len(rows) > 1 else letters


def _class_counts(rows: Sequence[dict]) -> str:
    bad = [r for r in rows if r["failure"] != "ok"]
    counts = {f: sum(r["failure"] == f for r in bad) for f in FAILURES[1:]}
    return ", ".join(f"{FAILURE_LABEL[f]} {n}/{len(rows)}" for f, n in counts.items() if n)


def boundary(groups: Sequence[tuple[str, float, float, list[dict]]], nominal: float) -> tuple[str, str, str]:
    """(clean range around the nominal value, first failure below it, first failure above it) of
    one controller's rows grouped by an axis' values (:func:`_groups`)."""
    groups = [g for g in groups if g[3]]
    if not groups:
        return "-", "-", "-"
    mid = [0.5 * (g[1] + g[2]) for g in groups]
    i0 = int(np.argmin([abs(m - nominal) for m in mid]))
    ok = [all(r["failure"] == "ok" for r in g[3]) for g in groups]
    if not ok[i0]:
        return f"none (fails at {groups[i0][0]}: {_class_counts(groups[i0][3])})", "-", "-"
    lo = hi = i0
    while lo > 0 and ok[lo - 1]:
        lo -= 1
    while hi < len(groups) - 1 and ok[hi + 1]:
        hi += 1
    if lo == hi:
        clean = groups[lo][0]
    elif groups[lo][1] == groups[lo][2]:  # grid values
        clean = f"{groups[lo][0]} .. {groups[hi][0]}"
    else:  # bins of random draws
        clean = f"{groups[lo][1]:.3g}-{groups[hi][2]:.3g}"
    below = f"{groups[lo - 1][0]}: {_class_counts(groups[lo - 1][3])}" if lo > 0 else "none in the sweep"
    above = f"{groups[hi + 1][0]}: {_class_counts(groups[hi + 1][3])}" if hi < len(groups) - 1 \
        else "none in the sweep"
    return clean, below, above


def _nearest(values: Sequence[float], target: float) -> float:
    if not values:
        return math.nan
    if math.isnan(target):
        return values[0]
    return min(values, key=lambda v: (abs(v - target), v))


def _nominal(sweep: Sweep) -> dict[str, float]:
    try:
        return axis_values(load_scenario_params(sweep.scenario, sweep.overrides), sweep.config.noise_base)
    except ConfigError:
        return {a: math.nan for a in AXES}


def format_summary(rows: Sequence[dict], sweep: Sweep) -> str:
    """sweep.md: failures per controller, the failure boundary per axis, the grid as text."""
    nominal = _nominal(sweep)
    lines = [f"# Sweep: {sweep.scenario}, {len(rows)} runs", ""]
    dur = "the whole lap" if not sweep.duration else f"{sweep.duration:g} s"
    mode = (f"{sweep.samples} seeded random draws (seed {sweep.seed})" if sweep.samples is not None
            else "grid")
    lines.append(f"Scenario `{sweep.scenario}` ({dur}), {mode}, controllers {', '.join(sweep.controllers)}.")
    if sweep.overrides:
        shown = ", ".join(f"{k}={v}" for k, v in sorted(sweep.overrides.items()))
        lines.append(f"Parameter overlay: {shown}.")
    lines.append("")
    lines.append("| axis | what it sets | values | nominal |")
    lines.append("|---|---|---|---|")
    for a in AXES:
        if a in sweep.axes:
            vals = sweep.axes[a]
            shown = (", ".join(_fmt(v) for v in vals) if sweep.samples is None or len(set(vals)) == 1
                     else f"uniform in [{_fmt(min(vals))}, {_fmt(max(vals))}]")
            lines.append(f"| {a} ({AXES[a][0]}) | {AXES[a][1]} | {shown} | {_fmt(nominal[a])} |")
    f = sweep.config.failure
    lines += ["", "Failure classes, most severe first (thresholds in `config/sweep.yaml`; checked where "
              f"Ux > {_fmt(f['check_min_speed'])} m/s): "
              f"**S** spin-out (|beta| > {_fmt(f['spin_sideslip'])} rad or |dpsi| > "
              f"{_fmt(f['spin_heading_error'])} rad); **L** lap not completed (the end rule: deviation "
              f"or timeout); **E** envelope violation (the true car's envelope (20)-(22) exceeded by more "
              f"than {_fmt(100 * f['envelope_tolerance'])} % for {_fmt(f['envelope_min_time'])} s in a row); "
              "**err** the run raised.", ""]
    lines.append("| controller | runs | ok | spin-out | lap not completed | envelope violation | error "
                 "| median RMS e of ok runs (m) |")
    lines.append("|---|---|---|---|---|---|---|---|")
    for c in sweep.controllers:
        rc = [r for r in rows if r["controller"] == c]
        n = {k: sum(r["failure"] == k for r in rc) for k in FAILURES}
        ok_rms = [r["rms_dev_m"] for r in rc if r["failure"] == "ok"]
        med = f"{float(np.median(ok_rms)):.3f}" if ok_rms else "-"
        lines.append(f"| {c} | {len(rc)} | {n['ok']} | {n['spin_out']} | {n['lap_not_completed']} | "
                     f"{n['envelope_violation']} | {n['error']} | {med} |")
    for a in sweep.swept:
        lines += ["", f"## Failure boundary in {a} ({AXES[a][1]}; nominal {_fmt(nominal[a])})", ""]
        groups = _groups(rows, a, sweep)
        others = [b for b in sweep.swept if b != a]
        # the boundary through the nominal car: the other swept axes at their grid value nearest
        # the nominal one (random draws: over all draws, binned)
        held = {b: _nearest(sorted({r[b] for r in rows}), nominal[b]) for b in others} \
            if sweep.samples is None else {}
        if held:
            at = ", ".join(f"{b} = {_fmt(v)}" for b, v in held.items())
            lines.append(f"Clean range and first failures with {at} (nearest the nominal); "
                         f"the cells: the failures at that {a} over every "
                         + ", ".join(others) + " value.")
        else:
            lines.append(f"Clean range, first failures and cells: the failures among the runs at that {a}"
                         + (f" over all {', '.join(others)} values." if others else "."))
        lines.append("")
        lines.append("| controller | clean range | first failure below | first failure above | "
                     + " | ".join(g[0] for g in groups) + " |")
        lines.append("|---|---|---|---|" + "---|" * len(groups))
        for c in sweep.controllers:
            mine = [(g[0], g[1], g[2], [r for r in g[3] if r["controller"] == c]) for g in groups]
            through = [(g[0], g[1], g[2], [r for r in g[3] if all(r[b] == v for b, v in held.items())])
                       for g in mine]
            clean, below, above = boundary(through, nominal[a])
            cells = [_cell(g[3]) for g in mine]
            lines.append(f"| {c} | {clean} | {below} | {above} | " + " | ".join(cells) + " |")
    if sweep.samples is None and len(sweep.swept) >= 2:
        a, b = sweep.swept[:2]
        rest = sweep.swept[2:]
        lines += ["", f"## {a} x {b}: failure class and max |e| (m)"
                  + (f", worst over {', '.join(rest)}" if rest else ""), ""]
        bv = sorted({r[b] for r in rows})
        for c in sweep.controllers:
            rc = [r for r in rows if r["controller"] == c]
            lines += [f"**{c}** (rows {a}, columns {b})", "",
                      f"| {a} \\ {b} | " + " | ".join(_fmt(v) for v in bv) + " |", "|---|" + "---|" * len(bv)]
            for va in sorted({r[a] for r in rc}):
                cells = []
                for vb in bv:
                    sel = [r for r in rc if r[a] == va and r[b] == vb]
                    if not sel:
                        cells.append("-")
                        continue
                    w = _worst(sel)
                    dev = max((r["max_dev_m"] for r in sel if r["status"] == "ok"), default=math.nan)
                    cells.append(("ok" if w == "ok" else FAILURE_LETTER[w])
                                 + ("" if math.isnan(dev) else f" {dev:.2f}"))
                lines.append(f"| {_fmt(va)} | " + " | ".join(cells) + " |")
            lines.append("")
    errs = [r for r in rows if r["status"] != "ok"]
    if errs:
        lines += ["", f"## Runs that raised ({len(errs)})", ""]
        for r in errs[:20]:
            at = ", ".join(f"{a}={_fmt(r[a])}" for a in sweep.axes)
            lines.append(f"- `{r['key']}` {r['controller']} {at}: {r['status']}: {r['error']}")
        if len(errs) > 20:
            lines.append(f"- ... {len(errs) - 20} more in sweep.csv")
    return "\n".join(lines).rstrip() + "\n"


FAILURE_COLORS = {"ok": "#4daf4a", "envelope_violation": "#ffd92f", "lap_not_completed": "#ff7f00",
                  "spin_out": "#e41a1c", "error": "#999999"}


def heatmaps(rows: Sequence[dict], sweep: Sweep, out: Path, max_figures: int = 6) -> list[Path]:
    """heatmap_<a>_<b>.png per pair of swept axes (a strip for one axis): one panel per
    controller, colour the worst failure class over the other axes, text the max |e| (m). Random
    draws are drawn as scattered points instead."""
    # matplotlib on use: ~1.5 s to import, paid only when a figure is drawn
    from matplotlib.colors import ListedColormap

    # matplotlib on use: ~1.5 s to import, paid only when a figure is drawn
    from matplotlib.patches import Patch


    plt = plots.plt
    swept = sweep.swept
    if not swept or not rows:
        return []
    pairs = list(itertools.combinations(swept, 2))[:max_figures] if len(swept) > 1 else [(swept[0], None)]
    cmap = ListedColormap([FAILURE_COLORS[f] for f in FAILURES])
    paths = []
    n = len(sweep.controllers)
    ncol = min(n, 4)
    nrow = math.ceil(n / ncol)
    for a, b in pairs:
        fig, axes = plt.subplots(nrow, ncol, figsize=(3.4 * ncol, 3.0 * nrow + 0.6), squeeze=False)
        for idx, c in enumerate(sweep.controllers):
            ax = axes[idx // ncol][idx % ncol]
            rc = [r for r in rows if r["controller"] == c]
            ax.set_title(c, fontsize=10, color=plots.COLORS.get(c, "k"))
            if sweep.samples is not None:
                for f in FAILURES:
                    sel = [r for r in rc if r["failure"] == f]
                    if sel:
                        ax.scatter([r[a] for r in sel], [r[b] for r in sel] if b else [0.0] * len(sel),
                                   c=FAILURE_COLORS[f], s=18, edgecolors="k", linewidths=0.3)
                ax.set_xlabel(f"{a} ({AXES[a][0]})", fontsize=8)
                if b:
                    ax.set_ylabel(f"{b} ({AXES[b][0]})", fontsize=8)
                continue
            av = sorted({r[a] for r in rows})
            bv = sorted({r[b] for r in rows}) if b else [None]
            grid = np.full((len(bv), len(av)), np.nan)
            text = [["" for _ in av] for _ in bv]
            for i, vb in enumerate(bv):
                for j, va in enumerate(av):
                    sel = [r for r in rc if r[a] == va and (b is None or r[b] == vb)]
                    if not sel:
                        continue
                    grid[i, j] = FAILURES.index(_worst(sel))
                    dev = max((r["max_dev_m"] for r in sel if r["status"] == "ok"), default=math.nan)
                    text[i][j] = "err" if math.isnan(dev) else f"{dev:.2f}"
            ax.imshow(np.ma.masked_invalid(grid), cmap=cmap, vmin=-0.5, vmax=len(FAILURES) - 0.5,
                      origin="lower", aspect="auto")
            for i in range(len(bv)):
                for j in range(len(av)):
                    ax.text(j, i, text[i][j], ha="center", va="center", fontsize=7)
            ax.set_xticks(range(len(av)), [_fmt(v) for v in av], fontsize=7)
            ax.set_xlabel(f"{a} ({AXES[a][0]})", fontsize=8)
            if b:
                ax.set_yticks(range(len(bv)), [_fmt(v) for v in bv], fontsize=7)
                ax.set_ylabel(f"{b} ({AXES[b][0]})", fontsize=8)
            else:
                ax.set_yticks([])
        for idx in range(n, nrow * ncol):
            axes[idx // ncol][idx % ncol].axis("off")
        fig.legend(handles=[Patch(color=FAILURE_COLORS[f], label=FAILURE_LABEL[f]) for f in FAILURES],
                   loc="lower center", ncol=len(FAILURES), fontsize=8, frameon=False)
        rest = [x for x in swept if x not in (a, b)]
        if sweep.samples is not None:
            title = f"{sweep.scenario}: failure class of each draw"
        else:
            title = (f"{sweep.scenario}: worst failure class" + (f" over {', '.join(rest)}" if rest else "")
                     + "; text: max |e| (m)")
        fig.suptitle(title, fontsize=10)
        fig.tight_layout(rect=(0, 0.06, 1, 1))
        path = out / (f"heatmap_{a}_{b}.png" if b else f"heatmap_{a}.png")
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    return paths
