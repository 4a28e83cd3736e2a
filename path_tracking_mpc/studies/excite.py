"""``ptmpc excite``: the excitation script (:mod:`path_tracking_mpc.excitation`) driven on the
DDS stack, for system identification from its bag (``ptmpc identify``).
"""

from __future__ import annotations

import sys
from pathlib import Path

from ..config import as_params, load_scenario_params, overrides_from_files
from ..excitation import ExcitationScript
from ..stack.launcher import LaunchError, LaunchOptions
from .stack_run import launch_scored


def excite_overrides(params) -> dict:
    """What ``ptmpc excite`` sets on the ``excite`` scenario: the start at the first speed and a
    duration of the script's length."""
    p = as_params(params)
    script = ExcitationScript(p.vehicle, p.mpc)
    return {"scenario.initial_speed": script.initial_speed, "scenario.duration": round(script.duration, 6)}


def add_arguments(p) -> None:
    p.add_argument("--out", required=True, help="run directory (params.yaml, logs/, bag/, metrics.json)")
    p.add_argument("--params", nargs="+", metavar="FILE",
                   help="ROS parameter files over the shipped ones (the car to excite, e.g. a variant)")
    p.add_argument("--speeds", nargs="+", type=float, metavar="V",
                   help="override mpc.excitation_speeds (m/s)")
    p.add_argument("--plant", choices=["bicycle", "double_track"])
    p.add_argument("--realtime", action="store_true", help="real-time plant instead of lockstep")
    p.add_argument("--timeout", type=float, help="wall seconds for the run (default 120 + 20 x duration)")
    p.add_argument("--domain-id", type=int, help="ROS_DOMAIN_ID to use (default: a free one)")
    p.add_argument("--no-progress", action="store_true")


def run_cli(args) -> int:
    """``ptmpc excite``: ``ptmpc launch --scenario excite --controller excitation`` with the start
    speed and the duration of the script; the bag is an ordinary bag for ``ptmpc identify``."""


    overrides = overrides_from_files(args.params or [])
    if args.speeds:
        overrides["mpc.excitation_speeds"] = [float(v) for v in args.speeds]
    overrides["mpc.mode"] = "excitation"
    overrides.update(excite_overrides(load_scenario_params("excite", overrides)))
    out = Path(args.out)
    opts = LaunchOptions(scenario="excite", controller="excitation", plant=args.plant, realtime=args.realtime,
                         out=out, timeout=args.timeout, overrides=overrides, domain_id=args.domain_id,
                         progress=not args.no_progress)
    try:
        res = launch_scored(opts)
    except LaunchError as exc:
        print(f"ptmpc excite: error: {exc}", file=sys.stderr)
        return 1
    if res.failed_node is not None:
        print(f"ptmpc excite: error: {res.status}; see {out}/logs/{res.failed_node}.log", file=sys.stderr)
        return 1
    if res.exit_code == 130:
        return 130
    m = res.metrics or {}
    speeds = ", ".join(f"{v:g}" for v in load_scenario_params("excite", overrides).mpc.excitation_speeds)
    print(f"status: {res.status}; {overrides['scenario.duration']:.1f} s of excitation at {speeds} m/s, "
          f"max |e| {m.get('max_dev_m', float('nan')):.2f} m")
    print(f"wrote bag {out}/bag; next: ptmpc identify {out}/bag --out {out}/identify")
    return res.exit_code
