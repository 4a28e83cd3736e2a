"""Regenerate the README's results block from the experiment commands' own output.

    .venv/bin/python tools/update_readme_results.py [--out docs/results]

Runs ``ptmpc experiment fig4`` and, unless ``--demo RUN_DIR`` names a finished ``make demo`` run
(whose bag-based report is then used), ``ptmpc experiment table3``; copies the Markdown tables and
figures into ``docs/`` and rewrites the text between the results markers of README.md (Fig. 4 and
Table 3) and of docs/results.md (Table 3 with variants, other roads and plants, every reading of
beta_ss, the figures).
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BEGIN, END = "<!-- results:begin -->", "<!-- results:end -->"  # README.md: Fig. 4 and Table 3
MORE_BEGIN, MORE_END = "<!-- results-more:begin -->", "<!-- results-more:end -->"  # docs/results.md


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=str(ROOT / "docs" / "results"))
    ap.add_argument("--demo", help="a finished `make demo` run directory (runs/<timestamp>)")
    args = ap.parse_args()
    out = Path(args.out)
    # --overwrite: each run rewrites its own results directory; check=True: a failed run stops
    # the update instead of leaving the last run's tables in the README
    ptmpc = [sys.executable, "-m", "path_tracking_mpc.cli"]

    def experiment(*args: str) -> None:
        subprocess.run(ptmpc + ["experiment", *args, "--overwrite"], check=True)

    experiment("fig4", "--out", str(out / "fig4"))
    if args.demo:
        t3 = Path(args.demo) / "report"
        source = (f"`make demo` (the ROS 2 stack, metrics from the bags; run `{Path(args.demo).name}`) "
                  "and `ptmpc experiment fig4`")
    else:
        t3 = out / "table3"
        experiment("table3", "--out", str(t3))
        source = "`ptmpc experiment fig4` and `ptmpc experiment table3` (in-process)"
    from path_tracking_mpc.analysis.paper import format_fig4

    fig4 = format_fig4(json.loads((out / "fig4" / "metrics.json").read_text()))
    table3 = (t3 / "table3.md").read_text()
    figs = ROOT / "docs" / "figures"
    figs.mkdir(parents=True, exist_ok=True)
    for src, dst in [(out / "fig4" / "fig4.png", "fig4.png"),
                     (t3 / "aggressive_deviation.png", "aggressive_deviation.png"),
                     (t3 / "aggressive_classifier.png", "aggressive_classifier.png")]:
        shutil.copy(src, figs / dst)
    experiment("y3", "--out", str(out / "y3"))
    y3 = (out / "y3" / "y3_readings.md").read_text()
    experiment("table3", "--window", "0", "-1", "--out", str(out / "full_line"))
    full_line = (out / "full_line" / "table3.md").read_text().split("\n\n")[0] + "\n"
    experiment("table3", "--plant", "bicycle", "--out", str(out / "bicycle"))
    bicycle = (out / "bicycle" / "table3.md").read_text().split("\n\n")[0] + "\n"
    variants = []
    for name, files, title in [
            ("paper_exact_controller", ["paper_exact_controller.yaml"],
             "the paper's controller exactly (`mpc.input_delay: 0`)"),
            ("sports_car", ["sports_car.yaml", "classifier_sports_car.yaml"],
             "another car (`config/variants/sports_car.yaml`: 1400 kg, stiff tires, mu 1.1, and the "
             "classifier calibrated for it)")]:
        vout = out / name
        experiment("table3", "--out", str(vout), "--params",
                   *[str(ROOT / "config" / "variants" / f) for f in files])
        shown = " ".join(f"config/variants/{f}" for f in files)
        variants += [f"**Table 3 with {title}** (`ptmpc experiment table3 --params {shown}`):", "",
                     (vout / "table3.md").read_text()]
    block = "\n".join([
        BEGIN,
        f"Produced by `tools/update_readme_results.py` from {source},",
        "on the default `double_track` plant; not typed by hand. The in-process experiment and the",
        "DDS stack give the same numbers bit for bit.",
        "",
        "**Fig. 4 (constant curvature 0.02 1/m, a_y = 6 m/s^2, e0 = 0.5 m):**",
        "",
        fig4,
        "**Table 3 (ours beside the paper's):**",
        "",
        table3,
        END,
    ])
    more = "\n".join([
        MORE_BEGIN,
        "Produced by `tools/update_readme_results.py` together with the README's results block,",
        "on the default `double_track` plant unless a table names another; not typed by hand.",
        "",
        *variants,
        "**The full shipped racing line (4.5 km, `ptmpc experiment table3 --window 0 -1`)**, the same",
        "scenarios on the whole Thunderhill line (the paper's columns do not apply to it):",
        "",
        full_line,
        "**Table 3 on the `bicycle` plant, the MPC's own model** "
        "(`ptmpc experiment table3 --plant bicycle`):",
        "",
        bicycle,
        "**Every reading of beta_ss in (13)** (`ptmpc experiment y3`; `mpc.beta_ss_source`, see",
        "[Reading beta_ss of (13)](paper_notes.md#reading-beta_ss-of-13-for-y3); Fig. 4 columns for "
        "the beta_ss controller, static error = steady-state error):",
        "",
        y3,
        "![Fig. 4](figures/fig4.png)",
        "",
        "![aggressive lap, Fig. 12](figures/aggressive_deviation.png)",
        "",
        "![aggressive lap, Fig. 13](figures/aggressive_classifier.png)",
        MORE_END,
    ])
    for page, begin, end, text_block in [(ROOT / "README.md", BEGIN, END, block),
                                         (ROOT / "docs" / "results.md", MORE_BEGIN, MORE_END, more)]:
        text = page.read_text()
        i, j = text.index(begin), text.index(end) + len(end)
        page.write_text(text[:i] + text_block + text[j:])
    print(block)
    print(more)
    return 0


if __name__ == "__main__":
    sys.exit(main())
