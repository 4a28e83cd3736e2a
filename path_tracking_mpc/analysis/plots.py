"""Figures in the style of the paper's Fig. 4 and Fig. 10-13 (matplotlib, Agg backend).

Inputs are plain arrays (a :class:`~path_tracking_mpc.metrics.RunTrace` plus the classifier
series), so the same functions draw in-process results and bag replays.
"""

from __future__ import annotations

from pathlib import Path
from typing import Mapping

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..classifier import (  # noqa: E402
    VARIABLE_UNITS,
    VARIABLES,
    shown_variables,
    variable_directions,
    variable_limits,
)
from ..config import ClassifierParams  # noqa: E402

COLORS = {"original": "tab:gray", "beta": "tab:blue", "beta_ss": "tab:green", "switched": "tab:red",
          "kapania": "tab:purple", "pure_pursuit": "tab:orange", "stanley": "tab:brown"}
LABELS = {"original": "original (y1)", "beta": "with beta (y2)", "beta_ss": "with beta_ss (y3)",
          "switched": "switched"}


def fig4(runs: Mapping[str, object], path: Path) -> Path:
    """Lateral deviation and yaw rate against time for each controller (Fig. 4)."""
    fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for mode, tr in runs.items():
        ax[0].plot(tr.time, tr.lateral_error, color=COLORS.get(mode), label=LABELS.get(mode, mode))
        ax[1].plot(tr.time, tr.yaw_rate, color=COLORS.get(mode))
    ax[0].axhline(0.0, color="k", lw=0.5)
    ax[0].set_ylabel("lateral deviation e (m)")
    ax[1].set_ylabel("yaw rate r (rad/s)")
    ax[1].set_xlabel("time (s)")
    ax[0].legend()
    ax[0].set_title("Constant curvature 0.02 1/m, a_y = 6 m/s^2, e0 = 0.5 m")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def track_figure(track, profile, runs: Mapping[str, object], path: Path, title: str = "") -> Path:
    """Fig. 10/11: the path from above with driven trajectories, curvature and speed against s."""
    fig = plt.figure(figsize=(11, 7))
    gs = fig.add_gridspec(2, 2)
    a0 = fig.add_subplot(gs[:, 0])
    smp = track.to_samples()
    a0.plot(smp["x"], smp["y"], "k--", lw=1, label="path")
    for mode, tr in runs.items():
        a0.plot(tr.x, tr.y, color=COLORS.get(mode), lw=0.8, label=LABELS.get(mode, mode))
    a0.set_aspect("equal")
    a0.set_xlabel("x (m)")
    a0.set_ylabel("y (m)")
    a0.legend(fontsize=7)
    a1 = fig.add_subplot(gs[0, 1])
    a1.plot(smp["s"], smp["curvature"], "k")
    a1.set_ylabel("curvature (1/m)")
    a2 = fig.add_subplot(gs[1, 1], sharex=a1)
    s = np.asarray(profile.s)
    a2.plot(s, profile.speed, "k--", label="profile")
    for mode, tr in runs.items():
        a2.plot(tr.station, tr.speed, color=COLORS.get(mode), lw=0.8)
    a2.set_ylabel("speed (m/s)")
    a2.set_xlabel("s (m)")
    a2.legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def deviation_figure(runs: Mapping[str, object], switched: Mapping[str, np.ndarray] | None, path: Path,
                     title: str = "") -> Path:
    """Fig. 12: deviation against s for each controller, alpha and the switch flag."""
    fig, ax = plt.subplots(2, 1, figsize=(10, 6), sharex=True, gridspec_kw={"height_ratios": [2, 1]})
    for mode, tr in runs.items():
        ax[0].plot(tr.station, tr.lateral_error, color=COLORS.get(mode), lw=0.9, label=LABELS.get(mode, mode))
    ax[0].set_ylabel("lateral deviation e (m)")
    ax[0].legend(fontsize=8)
    if switched is not None:
        ax[1].plot(switched["station"], switched["alpha"], color="tab:purple", label="alpha")
        ax[1].step(switched["station"], switched["switch_flag"], color="tab:orange", where="post",
                   label="switch flag")
        ax[1].axhline(0.5, color="k", lw=0.5, ls=":")
        ax[1].legend(fontsize=8)
    ax[1].set_ylabel("alpha / flag")
    ax[1].set_xlabel("s (m)")
    ax[0].set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def classifier_figure(switched: Mapping[str, np.ndarray], cp: ClassifierParams, path: Path,
                      title: str = "") -> Path:
    """Fig. 13: the classification variables (RMS) with their L1/L2 lines: Table 1's four and the
    candidates that take part in alpha (``classifier.shown_variables``)."""
    shown = shown_variables(cp)
    limits = dict(zip(VARIABLES, variable_limits(cp)))
    inverted = {v for v, d in zip(VARIABLES, variable_directions(cp)) if d < 0}
    fig, ax = plt.subplots(len(shown), 1, figsize=(10, 2 * len(shown)), sharex=True)
    for i, name in enumerate(shown):
        ax[i].plot(switched["station"], switched["rms"][:, VARIABLES.index(name)], color="tab:blue")
        lo, hi = limits[name]
        ax[i].axhline(lo, color="tab:green", ls="--", lw=0.8, label="L1")
        ax[i].axhline(hi, color="tab:red", ls="--", lw=0.8, label="L2")
        note = ", inverted" if name in inverted else ""
        ax[i].set_ylabel(f"{name}\n({VARIABLE_UNITS[name]}{note})", fontsize=7)
    ax[0].legend(fontsize=7)
    ax[-1].set_xlabel("s (m)")
    ax[0].set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def win_share_figure(panels, path: Path, title: str = "") -> Path:
    """Where y3 wins (``ptmpc experiment switching``), one column per variable: top, y3's share of
    the decided windows per bin (one line per car, ``all`` in black, the decided windows as grey
    bars); bottom, each window's RMS e of y2 minus y3 (> 0: y3 better, symlog in mm) against the
    variable. ``panels``: dicts of ``label``, ``edges``, ``shares`` (group -> per-bin share or
    None), ``decided`` (per bin), ``points`` (car -> (x, delta e)), ``log_x``."""
    n = max(len(panels), 1)
    fig, ax = plt.subplots(2, n, figsize=(3.4 * n, 7), squeeze=False)
    palette = plt.get_cmap("tab10")
    rng = np.random.default_rng(0)
    cars = list(panels[0]["points"]) if panels else []
    for j, p in enumerate(panels):
        top, bottom = ax[0, j], ax[1, j]
        nb = len(p["edges"]) - 1
        labels = [f"{p['edges'][i]:g}" for i in range(nb)]
        counts = top.twinx()
        counts.bar(range(nb), p["decided"], color="0.85", width=0.8, zorder=0)
        counts.set_ylabel("decided windows", fontsize=7)
        counts.tick_params(labelsize=6)
        top.set_zorder(counts.get_zorder() + 1)
        top.patch.set_visible(False)
        for k, (group, share) in enumerate(p["shares"].items()):
            y = [np.nan if v is None else 100.0 * v for v in share]
            style = dict(color="k", lw=2.0) if group == "all" else dict(color=palette(cars.index(group) % 10),
                                                                         lw=1.0)
            top.plot(range(nb), y, marker="o", ms=3, label=group, **style)
        top.axhline(50.0, color="k", lw=0.5, ls=":")
        top.set_ylim(0, 100)
        top.set_xticks(range(nb))
        top.set_xticklabels(labels, rotation=60, fontsize=6)
        top.set_xlabel(f"{p['label']}, bin from", fontsize=7)
        if j == 0:
            top.set_ylabel("y3 wins (% of decided windows)")
            top.legend(fontsize=6)
        for car, (x, d) in p["points"].items():
            if len(x) > 4000:  # a readable cloud: a fixed random subset
                keep = rng.choice(len(x), 4000, replace=False)
                x, d = x[keep], d[keep]
            bottom.scatter(x, 1e3 * np.asarray(d), s=2, alpha=0.3, color=palette(cars.index(car) % 10),
                           label=car)
        bottom.set_yscale("symlog", linthresh=1.0)
        if p.get("log_x"):
            bottom.set_xscale("symlog", linthresh=max(p["edges"][1], 1e-6))
        bottom.axhline(0.0, color="k", lw=0.5)
        bottom.set_xlabel(p["label"], fontsize=7)
        bottom.tick_params(labelsize=6)
        if j == 0:
            bottom.set_ylabel("RMS e y2 - y3 per window (mm)\n> 0: y3 better")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
