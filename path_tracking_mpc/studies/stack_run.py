"""``ptmpc launch``: one run on the DDS stack (:func:`path_tracking_mpc.stack.launcher.launch`),
scored from its bag (:func:`path_tracking_mpc.analysis.from_bag.score_launched_run`).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from ..analysis.from_bag import score_launched_run
from ..config import ConfigError, overrides_from_files
from ..stack.launcher import LaunchError, LaunchOptions, LaunchResult, _node_params, launch
from ..track_files import load_track_file


def launch_scored(opts: LaunchOptions) -> LaunchResult:
    """One run on the stack, scored from its bag: metrics, ``DIR/metrics.json``, exit code 0 only
    for a completed lap of a finished plant."""
    return launch(opts, score=score_launched_run)


def run_cli(args) -> int:
    overrides = overrides_from_files(getattr(args, "params", None) or [])
    if getattr(args, "duration", None) is not None:
        overrides["scenario.duration"] = float(args.duration)
    if args.track:
        load_track_file(args.track)
    opts = LaunchOptions(scenario=args.scenario, controller=args.controller, plant=args.plant,
                         track=args.track,
                         window=tuple(args.window) if args.window else None, laps=args.laps,
                         realtime=args.realtime,
                         out=Path(args.out), timeout=args.timeout, overrides=overrides,
                         domain_id=args.domain_id, progress=not args.no_progress,
                         stall_timeout=args.stall_timeout, foxglove_port=args.foxglove,
                         foxglove_host=args.foxglove_host, link_drop=args.link_drop,
                         link_delay=args.link_delay, link_seed=args.link_seed,
                         node_params=_node_params(args.node_param), rt_priority=args.rt_priority,
                         compose=args.compose)
    if not (0.0 <= opts.link_drop < 1.0 and 0.0 <= opts.link_delay <= 10.0):
        raise ConfigError("--link-drop must be in [0, 1) and --link-delay in [0, 10] s")
    try:
        res = launch_scored(opts)
    except LaunchError as exc:
        print(f"ptmpc launch: error: {exc}", file=sys.stderr)
        return 1
    out = Path(args.out)
    if res.failed_node is not None:
        log = out / "logs" / f"{res.failed_node}.log"
        tail = "\n".join(log.read_text(errors="replace").rstrip().splitlines()[-15:]) if log.exists() else ""
        print(f"ptmpc launch: error: {res.status}; last lines of {log}:\n{tail}", file=sys.stderr)
        return 1
    run = res.run
    if res.exit_code == 130:
        print(f"ptmpc launch: {res.status}; bag {out}/bag, run.json {out}/run.json", file=sys.stderr)
        return 130
    print(f"status: {res.status} (domain {run['domain_id']}, {run['run_wall_time_s']:.1f} s wall for "
          f"{run['sim_time_s']:.2f} s simulated"
          + (f", {run['wall_s_per_sim_s']:.2f} wall s per sim s)" if run.get('wall_s_per_sim_s') else ")"))
    if res.metrics is not None:
        print(json.dumps(res.metrics, indent=2))
        print(f"wrote {out}/metrics.json, {out}/run.json, bag {out}/bag, logs {out}/logs")
    else:
        print(f"ptmpc launch: no metrics: {run.get('analysis_error')}", file=sys.stderr)
    return res.exit_code
