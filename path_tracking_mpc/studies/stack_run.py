"""``ptmpc launch``: one run on the DDS stack (:func:`path_tracking_mpc.stack.launcher.launch`),
scored from its bag (:func:`path_tracking_mpc.analysis.from_bag.score_launched_run`).
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path

from ..analysis.from_bag import score_launched_run
from ..config import ConfigError, overrides_from_files
from ..stack.launcher import (
    LaunchError,
    LaunchOptions,
    LaunchResult,
    _node_params,
    car_arguments_parser,
    launch,
)
from ..track_files import load_track_file


def launch_scored(opts: LaunchOptions) -> LaunchResult:
    """One run on the stack, scored from its bag: metrics, ``DIR/metrics.json``, exit code 0 only
    for a completed lap of a finished plant."""
    return launch(opts, score=score_launched_run)


def _overrides(args) -> dict:
    """The parameter overrides of ``--params`` and ``--duration`` (of the run or one car)."""
    overrides = overrides_from_files(getattr(args, "params", None) or [])
    if getattr(args, "duration", None) is not None:
        overrides["scenario.duration"] = float(args.duration)
    if getattr(args, "track", None):
        load_track_file(args.track)
    return overrides


def car_options(items: list[str]) -> dict[int, dict]:
    """``--car-args I:OPTIONS`` items -> car number -> the LaunchOptions fields it sets."""
    parser = car_arguments_parser()
    out: dict[int, dict] = {}
    for item in items:
        number, sep, text = item.partition(":")
        if not sep or not number.strip().isdigit():
            raise ConfigError(f"--car-args {item!r}: expected I:OPTIONS, e.g. '2:--controller beta'")
        try:
            args, unknown = parser.parse_known_args(shlex.split(text))
        except (argparse.ArgumentError, ValueError) as exc:
            raise ConfigError(f"--car-args {item!r}: {exc}") from exc
        if unknown:
            raise ConfigError(f"--car-args {item!r}: not an option of one car: {' '.join(unknown)}")
        fields = {k: v for k, v in vars(args).items() if k not in ("params", "duration")}
        if "window" in fields:
            fields["window"] = tuple(fields["window"])
        fields["overrides"] = _overrides(args)
        out.setdefault(int(number), {}).update(fields)
    return out


def run_cli(args) -> int:
    overrides = _overrides(args)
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
                         compose=args.compose, namespace=args.namespace, cars=args.cars,
                         car_options=car_options(args.car_args),
                         allowed_publishers=tuple(args.allow_publisher))
    if args.car_args and not args.cars:
        raise ConfigError("--car-args needs --cars N")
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
    if "cars" in run:  # --cars N: each car's status and metrics
        for label, car in run["cars"].items():
            print(f"{label}: {car['status']} ({car['sim_time_s']:.2f} s simulated)")
            metrics = (res.metrics or {}).get(label)
            if metrics is not None:
                print(json.dumps(metrics, indent=2))
            else:
                print(f"ptmpc launch: {label}: no metrics: {car.get('analysis_error')}", file=sys.stderr)
        print(f"domain {run['domain_id']}, {run['run_wall_time_s']:.1f} s wall; wrote "
              f"{out}/carI/metrics.json, {out}/run.json, bag {out}/bag, logs {out}/logs")
        return res.exit_code
    print(f"status: {res.status} (domain {run['domain_id']}, {run['run_wall_time_s']:.1f} s wall for "
          f"{run['sim_time_s']:.2f} s simulated"
          + (f", {run['wall_s_per_sim_s']:.2f} wall s per sim s)" if run.get('wall_s_per_sim_s') else ")"))
    if res.metrics is not None:
        print(json.dumps(res.metrics, indent=2))
        print(f"wrote {out}/metrics.json, {out}/run.json, bag {out}/bag, logs {out}/logs")
    else:
        print(f"ptmpc launch: no metrics: {run.get('analysis_error')}", file=sys.stderr)
    return res.exit_code
