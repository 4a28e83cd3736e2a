"""Regenerate the README's results block from the experiment commands' own output.

    .venv/bin/python tools/update_readme_results.py [--out docs/results]

Runs ``ptmpc experiment fig4`` and ``ptmpc experiment table3``, copies their Markdown tables and
one figure into ``docs/``, and rewrites the text between the results markers of README.md.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BEGIN, END = "<!-- results:begin -->", "<!-- results:end -->"


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=str(ROOT / "docs" / "results"))
    args = ap.parse_args()
    out = Path(args.out)
    ptmpc = [sys.executable, "-m", "path_tracking_mpc.cli"]
    subprocess.run(ptmpc + ["experiment", "fig4", "--out", str(out / "fig4")], check=False)
    subprocess.run(ptmpc + ["experiment", "table3", "--out", str(out / "table3")], check=False)
    from path_tracking_mpc.experiments import format_fig4

    fig4 = format_fig4(json.loads((out / "fig4" / "metrics.json").read_text()))
    table3 = (out / "table3" / "table3.md").read_text()
    figs = ROOT / "docs" / "figures"
    figs.mkdir(parents=True, exist_ok=True)
    for src, dst in [(out / "fig4" / "fig4.png", "fig4.png"),
                     (out / "table3" / "aggressive_deviation.png", "aggressive_deviation.png"),
                     (out / "table3" / "aggressive_classifier.png", "aggressive_classifier.png")]:
        shutil.copy(src, figs / dst)
    block = "\n".join([
        BEGIN,
        "Produced by `tools/update_readme_results.py` (runs `ptmpc experiment fig4` and",
        "`ptmpc experiment table3` on the default `double_track` plant); not typed by hand.",
        "",
        "**Fig. 4 (constant curvature 0.02 1/m, a_y = 6 m/s^2, e0 = 0.5 m):**",
        "",
        fig4,
        "**Table 3 (ours beside the paper's):**",
        "",
        table3,
        "![Fig. 4](docs/figures/fig4.png)",
        "",
        "![aggressive lap, Fig. 12](docs/figures/aggressive_deviation.png)",
        "",
        "![aggressive lap, Fig. 13](docs/figures/aggressive_classifier.png)",
        END,
    ])
    readme = ROOT / "README.md"
    text = readme.read_text()
    i, j = text.index(BEGIN), text.index(END) + len(END)
    readme.write_text(text[:i] + block + text[j:])
    print(block)
    return 0


if __name__ == "__main__":
    sys.exit(main())
