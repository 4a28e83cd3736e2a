"""``ptmpc demo`` (``make demo``): Table 3 on the full DDS stack, reported from the bags.

Ten runs (normal and aggressive lap x four controllers, and the switched controller once more
with the paper's Table 1 classifier and hard switch, ``switched_table1``), each ``ptmpc launch`` in
its own process group with its own DDS domain, two at a time on a 2-core machine; then
``ptmpc compare`` over the bags writes the report. Layout::

    runs/<timestamp>/<scenario>_<controller>/{params.yaml,bag/,logs/,metrics.json}
    runs/<timestamp>/report/{report.md,table3.md,metrics.json,*.png}
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

from ..analysis.paper import PAPER_CLASSIFIER_FILE, SWITCHED_TABLE1, TABLE3_SCENARIOS
from ..analysis.report import compare
from ..config import default_config_dir
from ..controller import MODES


def run_demo(root: Path, parallel: int = 2, scenarios=TABLE3_SCENARIOS, modes=MODES) -> int:
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    jobs = [(sc, m) for sc in scenarios for m in modes]
    if "switched" in modes:
        jobs += [(sc, SWITCHED_TABLE1) for sc in scenarios]
    pending = list(jobs)
    running: dict[tuple, tuple[subprocess.Popen, float]] = {}
    results: dict[tuple, int] = {}
    t_start = time.perf_counter()
    print(f"demo: {len(jobs)} runs on the ROS 2 stack, {parallel} at a time, into {root}", flush=True)
    try:
        while pending or running:
            while pending and len(running) < parallel:
                sc, m = pending.pop(0)
                out = root / f"{sc}_{m}"
                cmd = [sys.executable, "-m", "path_tracking_mpc.cli", "launch", "--scenario", sc,
                       "--controller", "switched" if m == SWITCHED_TABLE1 else m, "--out", str(out),
                       "--no-progress"]
                if m == SWITCHED_TABLE1:
                    cmd += ["--params", str(default_config_dir() / PAPER_CLASSIFIER_FILE)]
                log = open(root / f"{sc}_{m}.launch.log", "w")
                proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)
                running[(sc, m)] = (proc, time.perf_counter())
            time.sleep(0.5)
            for key, (proc, t0) in list(running.items()):
                rc = proc.poll()
                if rc is None:
                    continue
                del running[key]
                results[key] = rc
                log_name = f"{root}/{key[0]}_{key[1]}.launch.log"
                state = "completed" if rc == 0 else f"FAILED (exit {rc}, see {log_name})"
                print(f"  [{len(results)}/{len(jobs)}] {key[0]}/{key[1]}: {state} in "
                      f"{time.perf_counter() - t0:.0f} s", flush=True)
    finally:
        for proc, _ in running.values():
            proc.terminate()
    bags = [root / f"{sc}_{m}" / "bag" for sc, m in jobs if (root / f"{sc}_{m}" / "bag").is_dir()]
    report = root / "report"
    table = compare(bags, report) if bags else "(no bag)"
    lines = ["# path_tracking_mpc demo report", "",
             f"{len(jobs)} runs on the ROS 2 stack (lockstep, double_track plant; {SWITCHED_TABLE1}: "
             "switched with the paper's Table 1 classifier and hard switch), "
             f"{time.perf_counter() - t_start:.0f} s wall. Metrics computed from the bags.", "",
             table, ""]
    for sc in scenarios:
        for kind in ("track", "deviation", "classifier"):
            if (report / f"{sc}_{kind}.png").is_file():
                lines.append(f"![{sc} {kind}]({sc}_{kind}.png)")
    (report / "report.md").write_text("\n".join(lines) + "\n")
    print(table)
    print(f"demo: report in {report}/report.md ({time.perf_counter() - t_start:.0f} s)")
    return 0 if all(rc == 0 for rc in results.values()) and len(results) == len(jobs) else 1
