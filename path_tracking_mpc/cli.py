"""``ptmpc``: experiments, the ROS launcher, bag analysis and replay.

Exit codes: 0 success, 1 a run failed or a node died, 2 bad input (config, track, arguments).

Each command imports its module when it runs, not at the top: measured, ``import
path_tracking_mpc.cli`` takes 0.25 s and 16 MB, importing every command's module 1.7 s and 117 MB
(matplotlib, scipy, dask), which ``ptmpc --help`` and every ``ptmpc launch`` would pay.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from .config import ConfigError


def _progress_bar(total: int, desc: str):
    try:
        from tqdm import tqdm

        return tqdm(total=total, desc=desc, unit="run", file=sys.stderr, disable=None)
    except ImportError:  # pragma: no cover
        class _Bar:
            def update(self, n=1):
                pass

            def close(self):
                pass

            def set_postfix_str(self, s):
                print(s, file=sys.stderr)

        return _Bar()


def _check_track(args) -> None:
    """Fail early, naming the file and line, on a bad --track."""
    if getattr(args, "track", None):
        from .track_files import load_track_file

        load_track_file(args.track)


def _check_paths(scenarios, overrides: dict) -> None:
    """Before any run starts: the driven path of each scenario with the --track, --laps and
    --params given (read, laid out, within track.MAX_PATH_SAMPLES: ``--laps 100`` is refused here
    in a second, not after a pool has started and a speed profile been planned)."""
    from .config import load_scenario_params
    from .scenario import scenario_track

    for name in scenarios:
        scenario_track(load_scenario_params(name, overrides))


def _file_overrides(args) -> dict:
    from .config import overrides_from_files

    return overrides_from_files(getattr(args, "params", None) or [])


def cmd_experiment(args) -> int:
    from .analysis import paper
    from .scenario import track_overrides
    from .studies import experiments

    if args.name == "switching":
        return cmd_switching(args)
    _check_track(args)
    overrides = _file_overrides(args)
    overrides.update(track_overrides(args.track, tuple(args.window) if args.window else None,
                                     getattr(args, "laps", None)))
    if args.track or getattr(args, "laps", None) is not None or getattr(args, "params", None):
        _check_paths({"fig4": ("circle",), "table3": paper.TABLE3_SCENARIOS,
                      "y3": ("circle", *paper.TABLE3_SCENARIOS)}[args.name], overrides)
    out = Path(args.out)
    n = {"fig4": 4, "table3": 14 if getattr(args, "baselines", False) else 8, "y3": 23}[args.name]
    bar = _progress_bar(n, f"{args.name}")

    def progress(r):
        bar.update(1)
        bar.set_postfix_str(f"{r.scenario}/{r.mode} {r.trace.end_reason} in {r.wall_time:.0f}s")

    t0 = time.perf_counter()
    try:
        if args.name == "fig4":
            metrics = experiments.run_fig4(out, args.plant, overrides, args.workers, progress)
            table = paper.format_fig4(metrics)
            ok = all(m["completed"] for m in metrics.values())
        elif args.name == "y3":
            metrics = experiments.run_y3_readings(out, args.plant, overrides, args.workers, progress)
            table = experiments.format_y3_readings(metrics)
            ok = all(r["completed"] for rows in metrics.values() for modes in rows.values()
                     for r in modes.values())
        else:
            metrics = experiments.run_table3(out, args.plant, overrides, args.workers, progress,
                                             baselines=getattr(args, "baselines", False))
            table = paper.format_table3(metrics) + "\n" + paper.format_classifier_summary(metrics)
            ok = all(m["completed"] for sc in metrics.values() for m in sc.values())
    finally:
        bar.close()
    print(table)
    print(f"wrote {out}/metrics.json and figures in {time.perf_counter() - t0:.1f} s")
    return 0 if ok else 1


def cmd_switching(args) -> int:
    """Exit 0 when every run ran (a lap that goes off the road is a result), 1 when one raised."""
    from .studies import switching, switching_report

    given = [f"--{n}" for n in ("track", "window", "laps", "plant") if getattr(args, n, None) is not None]
    if getattr(args, "baselines", False):
        given.append("--baselines")
    if given:
        raise ConfigError(f"experiment switching drives its own test set (roads, cars); {', '.join(given)} "
                          "do not apply (use --roads, --cars, --paths)")
    cars = switching.parse_names(args.cars, list(switching.CARS), "car(s)")
    roads = switching.parse_names(args.roads, switching.ROAD_GROUPS, "road(s)")
    paths = switching.DEFAULT_PATHS if args.paths is None else args.paths
    bar = _progress_bar(switching.run_count(cars, roads, paths), "switching")

    def progress(r):
        bar.update(1)
        bar.set_postfix_str(f"{r.scenario}/{r.mode} {r.status} in {r.wall_time:.0f}s")

    t0 = time.perf_counter()
    try:
        summary = switching.run_switching(Path(args.out), cars, roads, paths, args.seed,
                                          _file_overrides(args), args.workers, progress)
    finally:
        bar.close()
    print(switching_report.format_table(summary))
    print(switching_report.format_summary(summary))
    print(f"wrote {args.out}/switching.json, switching.md, switching_where.png, switching_windows.csv: "
          f"{summary['runs']} runs in {time.perf_counter() - t0:.1f} s")
    return 0 if summary["all_ran"] else 1


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["replay"]:
        from .nodes.replay import main as replay_main

        return replay_main(argv[1:])
    parser = argparse.ArgumentParser(prog="ptmpc", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    ex = sub.add_parser("experiment", help="in-process experiments of the paper")
    ex.add_argument("name", choices=["fig4", "table3", "y3", "switching"],
                    help="fig4, table3, y3 (every reading of beta_ss in (13), see the README), or switching "
                         "(beta, beta_ss, switched and the oracles of a perfect switch over a test set of "
                         "roads and cars, path_tracking_mpc/studies/switching.py)")
    ex.add_argument("--out", required=True)
    ex.add_argument("--track", help="clothoid table, x-y CSV, GPX or KML (default: the scenario's)")
    ex.add_argument("--window", nargs=2, type=float, metavar=("S0", "S1"))
    ex.add_argument("--laps", type=int, default=None, metavar="N",
                    help="the track is a closed circuit: drive it whole, N times (scenario.closed)")
    ex.add_argument("--plant", choices=["bicycle", "double_track"])
    ex.add_argument("--workers", type=int, default=2)
    ex.add_argument("--baselines", action="store_true",
                    help="table3: also the baseline steering laws kapania, pure_pursuit, stanley")
    ex.add_argument("--params", nargs="+", metavar="FILE",
                    help="ROS parameter files applied over the shipped ones (e.g. another car; switching: "
                         "under every car of the test set)")
    ex.add_argument("--cars", default=None, metavar="A,B",
                    help="switching: cars of the test set, of shipped,sports_car,slow_steering_soft_tires,"
                         "bicycle (default all)")
    ex.add_argument("--roads", default=None, metavar="A,B",
                    help="switching: roads of the test set, of thunderhill,synthetic_circuit,paper,random "
                         "(default all)")
    # the defaults are switching.DEFAULT_PATHS and DEFAULT_SEED (test_switching checks): the
    # parser does not import the study
    ex.add_argument("--paths", type=int, default=None, metavar="N",
                    help="switching: seeded random roads of ptmpc calibrate's generator (default 4: 20 is "
                         "the issue's full set)")
    ex.add_argument("--seed", type=int, default=500,
                    help="switching: seed of the random roads (default 500: not calibrate's seeds)")
    ex.set_defaults(func=cmd_experiment)

    demo = sub.add_parser("demo", help="the main job: Table 3 on the ROS 2 stack, report from the bags")
    demo.add_argument("--out", default=None, help="default runs/<timestamp>")
    demo.add_argument("--workers", type=int, default=2, help="runs at a time")
    demo.add_argument("--in-process", action="store_true", help="the in-process experiment instead")
    demo.add_argument("--baselines", action="store_true",
                      help="also the baseline steering laws kapania, pure_pursuit, stanley (14 runs)")
    demo.set_defaults(func=cmd_demo)

    la = sub.add_parser("launch", help="one scenario on the ROS 2 stack (one process per node), scored "
                                       "from its bag")
    from .stack.launcher import add_arguments as _launch_arguments

    _launch_arguments(la)
    la.set_defaults(func=cmd_launch)

    an = sub.add_parser("analyze", help="metrics.json and Fig. 10-13 figures of one bag (of each car: "
                                        "a bag of ptmpc launch --cars N gives OUT/car1/metrics.json, ...)")
    an.add_argument("bag", help="bag directory (or a launcher run directory holding bag/)")
    an.add_argument("--out", required=True)
    an.add_argument("--force", action="store_true", help=FORCE_HELP)
    an.set_defaults(func=cmd_analyze)

    cmp_ = sub.add_parser("compare", help="any set of runs side by side: metrics (with the paper's Table 3 "
                                          "where a run drove the paper's road), the parameters in which "
                                          "they differ, overlay plots")
    cmp_.add_argument("bags", nargs="+", help="bag directories (or launcher run directories holding bag/)")
    cmp_.add_argument("--out", required=True)
    cmp_.add_argument("--labels", default=None,
                      help="comma-separated run labels, one per bag (default: each run's directory name)")
    cmp_.add_argument("--force", action="store_true", help=FORCE_HELP)
    cmp_.set_defaults(func=cmd_compare)

    bag = sub.add_parser("bag", help="bag maintenance")
    bag_sub = bag.add_subparsers(dest="bag_command", required=True)
    rec = bag_sub.add_parser("recover", help="rebuild the summary, footer and metadata.yaml of a bag whose "
                                             "recorder was killed or whose file is damaged, dropping every "
                                             "chunk that fails its CRC (the damaged file stays as .damaged)")
    rec.add_argument("bag", help="bag directory")
    rec.set_defaults(func=cmd_bag_recover)

    # replay parses its own arguments (see path_tracking_mpc.nodes.replay)
    sub.add_parser("replay", help="republish a bag on DDS with its QoS and /clock, as ros2 bag play")

    bench = sub.add_parser("bench", help="speed figures of the core over one aggressive lap (table + JSON)")
    bench.add_argument("--out", default=None, help="write DIR/bench.json (and the Table 3 run under DIR)")
    bench.add_argument("--json", default=None, help="also write the figures as JSON to this file (new, "
                                                     "unless --overwrite; checked before the bench runs)")
    bench.add_argument("--no-table3", action="store_true", help="skip table3_wall_s (the 8 Table 3 laps)")
    bench.add_argument("--stack", action="store_true",
                       help="also the DDS stack: lockstep and real-time laps (fullstack_lap_rtf, startup_s, "
                            "realtime deadline misses and latency)")
    bench.set_defaults(func=cmd_bench)

    faults = sub.add_parser("faults", help="the fault matrix against the real stack: DIR/faults.json and "
                                           "faults.md (junk input, killed and stalled nodes, drop/delay, "
                                           "QP failure, recorder SIGKILL, launcher SIGINT)")
    faults.add_argument("--out", required=True)
    faults.add_argument("--cases", default=None,
                        help="comma-separated subset of the cases (default: all; see faults.CASES)")
    faults.add_argument("--scenario", default="normal")
    faults.add_argument("--duration", type=float, default=None,
                        help="scenario.duration of the lockstep runs (default: the whole lap)")
    faults.set_defaults(func=cmd_faults)

    sw = sub.add_parser("sweep", help="robustness sweep: where each controller fails over friction, mass, "
                                      "steering dead time/lag/rate, noise, a_c and speed scale "
                                      "(DIR/sweep.csv, resumable; sweep.md, heatmaps; --scheduler: Dask)")
    from .studies.sweep import add_arguments as _sweep_arguments

    _sweep_arguments(sw)
    sw.set_defaults(func=cmd_sweep)

    cal = sub.add_parser("calibrate", help="the condition classifier from data: the paper's Fig. 7 procedure "
                                           "on seeded random paths at several a_y, every variable and "
                                           "direction, candidates checked in closed loop, held-out roads "
                                           "(DIR/classifier.yaml, calibrate.md, fig7.png, calibrate.json)")
    from .studies.calibrate import add_arguments as _calibrate_arguments

    _calibrate_arguments(cal)
    cal.set_defaults(func=cmd_calibrate)

    exc = sub.add_parser("excite", help="the excitation manoeuvre for ptmpc identify on the ROS 2 stack "
                                        "(steering events at a few speeds on a straight): DIR/bag")
    from .studies.excite import add_arguments as _excite_arguments

    _excite_arguments(exc)
    exc.set_defaults(func=cmd_excite)

    ident = sub.add_parser("identify", help="the car's steering actuator and tires from its bags: "
                                            "DIR/identified.yaml (a --params overlay), identify.md")
    from .studies.identify import add_arguments as _identify_arguments

    _identify_arguments(ident)
    ident.set_defaults(func=cmd_identify)

    for p in (ex, demo, la, an, cmp_, bench, faults, sw, cal, exc, ident):
        p.add_argument("--overwrite", action="store_true", help=OVERWRITE_HELP)
    args = parser.parse_args(argv)
    try:
        _check_out(args)
        return args.func(args)
    except ConfigError as exc:
        print(f"ptmpc: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("ptmpc: interrupted", file=sys.stderr)
        return 130
    except OSError as exc:
        # a file or directory that cannot be made, read or written (a full disk, a path under
        # /proc, a read-only mount): the reason and the path, never a traceback
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"ptmpc: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2
    except ValueError as exc:
        from .bag.errors import BagError

        if not isinstance(exc, BagError):
            raise
        print(f"ptmpc: error: {exc}", file=sys.stderr)  # a bag that cannot be read as it is
        return 2


FORCE_HELP = ("read a damaged bag anyway: skip every chunk that fails its CRC or does not decompress "
              "(stderr says which, and how many messages of which log-time range are dropped); "
              "without it a damaged bag is refused with exit code 2")


OVERWRITE_HELP = ("write into an --out directory that is not empty, replacing the files this command writes "
                  "(without it --out must be new or empty; an --out that is or holds an input is refused "
                  "either way, and a recorded bag in it is never replaced)")

#: the arguments naming a command's input files or directories (never written: --out may not be
#: or hold one)
INPUT_ARGS = ("params", "track", "bag", "bags", "sweep_config")

#: commands that resume into their own --out: a directory holding this file is theirs
RESUMES = {"sweep": "sweep.csv"}


def _inputs(args) -> list[str]:
    out = []
    for name in INPUT_ARGS:
        v = getattr(args, name, None)
        out += [v] if isinstance(v, str) else list(v or [])
    return out


def _check_out(args, out=None) -> None:
    """Every command's --out, before any work (:func:`path_tracking_mpc.file_guard.check_out_dir`):
    a directory, new or empty unless --overwrite (``ptmpc sweep`` also resumes into one holding
    its sweep.csv), never one that is or holds an input of the command."""
    from .file_guard import check_out_dir

    out = out if out is not None else getattr(args, "out", None)
    if out:
        check_out_dir(out, _inputs(args), overwrite=getattr(args, "overwrite", False),
                      resume=RESUMES.get(getattr(args, "command", None)))


def _checked_bags(bags, force: bool, prog: str):
    """The bags' check (:func:`path_tracking_mpc.bag.verify.checked_bags`): a damaged one is refused
    (exit 2) unless --force; the returned context reads them."""
    from .bag.verify import checked_bags

    return checked_bags(bags, force, prog)


def cmd_demo(args) -> int:
    out = Path(args.out or f"runs/{time.strftime('%Y%m%d-%H%M%S')}")
    _check_out(args, out)  # the default: a fresh directory, refused if that second's is taken
    if args.in_process:
        ns = argparse.Namespace(name="table3", out=str(out), track=None, window=None, plant=None,
                                workers=args.workers, baselines=args.baselines)
        return cmd_experiment(ns)
    from .baselines import BASELINES
    from .controller import MODES
    from .studies.demo import run_demo

    return run_demo(out, parallel=args.workers, modes=MODES + (BASELINES if args.baselines else ()))


def cmd_calibrate(args) -> int:
    from .config import load_scenario_params
    from .studies.calibrate import calibrate, options_from_args, run_count
    from .studies.calibrate_report import format_candidates, format_limits, format_table3_rows

    opts = options_from_args(args)
    opts.check()
    overrides = _file_overrides(args)
    bar = _progress_bar(run_count(opts, load_scenario_params(opts.scenario, overrides)), "calibrate")

    def progress(r):
        bar.update(1)
        bar.set_postfix_str(f"{r.mode} {r.trace.end_reason} in {r.wall_time:.0f}s")

    t0 = time.perf_counter()
    try:
        summary = calibrate(Path(args.out), opts, overrides, args.plant, args.workers, progress)
    finally:
        bar.close()
    print(format_limits(summary))
    print(format_candidates(summary))
    print(f"chosen: {summary['chosen']}")
    if "table3" in summary:
        print(format_table3_rows(summary["table3"]))
    print(f"wrote {args.out}/classifier.yaml, table1_limits.yaml, calibrate.md, calibrate.json, points.csv, "
          f"fig7.png in {time.perf_counter() - t0:.0f} s")
    return 0


def cmd_sweep(args) -> int:
    """Exit 0 when every run ran (a controller's failure is a result), 1 when some raised or were lost."""
    from .studies.sweep import MD_NAME, run_sweep, sweep_from_args

    sweep = sweep_from_args(args)
    bar = None

    def plan(todo, skipped):
        nonlocal bar
        if skipped:
            print(f"{args.out}: {skipped} of {todo + skipped} runs already in sweep.csv, {todo} to run",
                  file=sys.stderr)
        bar = _progress_bar(todo, "sweep")

    def progress(row):
        bar.update(1)
        bar.set_postfix_str(f"{row['controller']} {row['failure']}")

    t0 = time.perf_counter()
    try:
        res = run_sweep(sweep, Path(args.out), args.workers, args.scheduler, progress,
                        retry_errors=args.retry_errors, on_plan=plan)
    finally:
        if bar is not None:
            bar.close()
    print((Path(args.out) / MD_NAME).read_text())
    print(f"{res.executed} runs in {time.perf_counter() - t0:.0f} s ({res.skipped} already done); wrote "
          f"{args.out}/sweep.csv, {MD_NAME}" + "".join(f", {p.name}" for p in res.figures))
    return 1 if res.errors else 0


def cmd_faults(args) -> int:
    from .studies.faults import CASES, format_table, run_faults

    cases = [c.strip() for c in args.cases.split(",")] if args.cases else list(CASES)
    unknown = [c for c in cases if c not in CASES]
    if unknown:
        raise ConfigError(f"unknown fault case(s) {unknown}; known: {', '.join(CASES)}")
    t0 = time.perf_counter()
    bar = _progress_bar(len(cases), "faults")

    def progress(case):
        bar.set_postfix_str(case)
        bar.update(1)

    try:
        rows = run_faults(Path(args.out), cases, args.scenario, args.duration, progress)
    finally:
        bar.close()
    print(format_table(rows))
    print(f"wrote {args.out}/faults.json and faults.md in {time.perf_counter() - t0:.0f} s")
    return 0 if all(r.passed for r in rows) else 1


def cmd_bench(args) -> int:
    from .file_guard import check_out_file
    from .studies.bench import main as bench_main

    if args.json:
        check_out_file(args.json, overwrite=args.overwrite, option="--json")

    return bench_main(args.json, args.out, table3=not args.no_table3, stack=args.stack)


def cmd_bag_recover(args) -> int:
    import json

    from .bag.recover import recover

    try:
        res = recover(args.bag)
    except (OSError, ValueError) as exc:
        raise ConfigError(str(exc)) from exc
    for p in res["dropped"]:
        print(f"ptmpc bag recover: dropped: {p['description']}", file=sys.stderr)
    print(json.dumps(res, indent=2))
    print(f"{args.bag}: " + (f"recovered {res['messages']} messages; lost: {res['dropped_messages']}"
                              if res["recovered"] else "complete, nothing to recover"))
    return 0


def cmd_analyze(args) -> int:
    import json

    from .analysis.report import analyze_cars, find_bag, format_runs_table

    bag = find_bag(args.bag)
    with _checked_bags([bag], args.force, "ptmpc analyze"):
        runs = analyze_cars(bag, args.out)
    if list(runs) == ["/"]:
        metrics = runs["/"].metrics
        print(json.dumps(metrics, indent=2))
        print(f"wrote {args.out}/metrics.json and figures")
        return 0 if metrics.get("completed") else 1
    # several cars (ptmpc launch --cars N): each car's metrics, then one row per car
    for ns, run in runs.items():
        print(f"{ns}:\n{json.dumps(run.metrics, indent=2)}")
    print(format_runs_table(list(runs.values()), list(runs)))
    written = ", ".join(str(Path(args.out) / ns.strip("/") / "metrics.json") for ns in runs)
    print(f"wrote {written} and figures")
    return 0 if all(run.metrics.get("completed") for run in runs.values()) else 1


def cmd_compare(args) -> int:
    from .analysis.report import compare, find_bag

    labels = [x.strip() for x in args.labels.split(",")] if args.labels else None
    bags = [find_bag(b) for b in args.bags]
    with _checked_bags(bags, args.force, "ptmpc compare"):
        table = compare(args.bags, args.out, labels)
    print(table)
    print(f"wrote {args.out}/table3.md, metrics.json, differences.json and overlay figures")
    return 0


def cmd_launch(args) -> int:
    from .studies.stack_run import run_cli

    return run_cli(args)


def cmd_excite(args) -> int:
    from .studies.excite import run_cli

    return run_cli(args)


def cmd_identify(args) -> int:
    from .studies.identify import run_cli

    return run_cli(args)


if __name__ == "__main__":
    sys.exit(main())
