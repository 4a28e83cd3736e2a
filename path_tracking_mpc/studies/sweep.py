"""Robustness sweep (``ptmpc sweep``): where each controller fails.

A :class:`Sweep` is a scenario, a set of controllers and axes (``config/sweep.yaml`` names
them and what each sets: the plant's true friction, mass, steering dead time, lag and rate,
sensor noise, the a_c of (34) and a speed-profile scale). Its points are the grid of the axes'
values, or ``samples`` seeded uniform draws; every point runs with every controller, the same
car for each. A run is a :func:`run_spec` of a plain dict (picklable: the parameters only), so
it goes to a local process pool or, with ``scheduler``, to a Dask distributed cluster whose
workers have this package installed; back comes one flat result row (inputs, metrics, end
reason, failure class, error, wall time).

Rows are appended to ``DIR/sweep.csv`` as they finish. Each has a key, a hash of everything
that defines the run, so rerunning the same sweep skips the rows already there. A run that
raises is a row with ``status: error`` and its message (skipped on a rerun too: it is
deterministic); a run whose worker or cluster failed is ``status: lost`` and is run again by
the next rerun. ``DIR/sweep.md`` summarises each controller's failure boundary per axis and
``DIR/heatmap_*.png`` draw it.

Failure classes (thresholds in ``config/sweep.yaml``, ``failure:``), most severe first:
``spin_out`` (|beta| or the heading error beyond a bound), ``lap_not_completed`` (the
scenario's end rule: deviation or timeout), ``envelope_violation`` (the stability envelope
(20)-(22) of the true car exceeded for a while), else ``ok``. ``error`` and ``lost`` rows have
no metrics.
"""

from __future__ import annotations

import csv
import math
import multiprocessing
import os
import time
import traceback
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from .. import tire
from ..config import ConfigError, load_scenario_params, overrides_from_files
from ..file_guard import check_regular_file
from ..metrics import table3_metrics
from .runner import run_closed_loop
from .sweep_report import format_summary, heatmaps
from .sweep_spec import (
    AXES,
    COLUMNS,
    FAILURES,
    Sweep,
    SweepConfig,
    axis_overrides,
    axis_values,
    overlay_id,
    parse_values,
    row_key,
)

CSV_NAME = "sweep.csv"
MD_NAME = "sweep.md"
#: a sweep.csv larger than this is refused (a row is ~0.5 kB: 500 000 runs)
MAX_SWEEP_CSV_BYTES = 256 * 1024 * 1024


# --------------------------------------------------------------------------- configuration


# --------------------------------------------------------------------------- the sweep


# --------------------------------------------------------------------------- one run


def failure_metrics(trace, params, rules: Mapping[str, float]) -> dict[str, Any]:
    """Spin-out, envelope and lap flags of one run's trace against the true car (the plant's)."""
    tv = params.plant.true_vehicle(params.vehicle)
    fast = trace.speed > rules["check_min_speed"]
    beta, r, ux = trace.sideslip[fast], trace.yaw_rate[fast], trace.speed[fast]
    dpsi = trace.heading_error[fast]
    max_beta = float(np.max(np.abs(beta))) if beta.size else 0.0
    max_dpsi = float(np.max(np.abs(dpsi))) if dpsi.size else 0.0
    alpha_sat = float(tire.saturation_slip(tv.rear_tire_stiffness, tv.friction_coefficient,
                                           tv.rear_tire_load))
    if ux.size:
        ratio = np.maximum(np.abs(r) * ux / (tv.gravity * tv.friction_coefficient),
                           np.abs(beta - tv.cg_to_rear_axle * r / ux) / alpha_sat)
    else:
        ratio = np.zeros(0)
    # the longest time in a row beyond the tolerance, on the control period's grid
    ts = float(np.median(np.diff(trace.time))) if trace.time.size > 1 else 0.0
    out_mask = np.zeros(trace.speed.size, dtype=bool)
    out_mask[fast] = ratio > 1.0 + rules["envelope_tolerance"]
    longest = run = 0
    for flag in out_mask:
        run = run + 1 if flag else 0
        longest = max(longest, run)
    envelope_time = longest * ts
    needed = max(1, math.ceil(rules["envelope_min_time"] / ts - 1e-6)) if ts > 0 else 1  # steps in a row
    completed = trace.end_reason == "completed"
    return {
        "spin_out": bool(max_beta > rules["spin_sideslip"] or max_dpsi > rules["spin_heading_error"]),
        "lap_not_completed": not completed,
        "envelope_violation": bool(longest > 0 and longest >= needed),
        "max_heading_error_rad": float(np.max(np.abs(trace.heading_error))) if trace.time.size else math.nan,
        "max_envelope_ratio": float(np.max(ratio)) if ratio.size else math.nan,
        "envelope_time_s": envelope_time,
    }


def classify(row: Mapping[str, Any]) -> str:
    """The most severe failure class of a row."""
    if row.get("status") != "ok":
        return "error"
    for name in ("spin_out", "lap_not_completed", "envelope_violation"):
        if row.get(name):
            return name
    return "ok"


def _empty_row(spec: Mapping[str, Any]) -> dict[str, Any]:
    blank = {"float": math.nan, "str": "", "bool": False, "int": 0}
    row: dict[str, Any] = {c: blank[t] for c, t in COLUMNS.items()}
    row.update(key=spec["key"], scenario=spec["scenario"], controller=spec["controller"],
               duration=math.nan if spec["duration"] is None else float(spec["duration"]),
               overlay=overlay_id(spec["overrides"]))
    row.update({a: float(v) for a, v in spec["inputs"].items()})
    return row


def run_spec(spec: Mapping[str, Any]) -> dict[str, Any]:
    """One run of a sweep: a result row. Never raises: an exception becomes ``status: error``."""
    t0 = time.perf_counter()
    row = _empty_row(spec)
    try:
        base = load_scenario_params(spec["scenario"], spec["overrides"])
        o = dict(spec["overrides"])
        o.update(axis_overrides(spec["inputs"], base, spec["noise_base"]))
        if spec["duration"] is not None:
            o["scenario.duration"] = float(spec["duration"])
        params = load_scenario_params(spec["scenario"], o)
        nominal = axis_values(params, spec["noise_base"])
        row.update({a: v for a, v in nominal.items() if a not in spec["inputs"]})
        result = run_closed_loop(params, mode=spec["controller"])
        trace = result.trace
        m = table3_metrics(trace, result.qp_status_counts)
        row.update({k: m[k] for k in ("completed", "end_reason", "max_dev_m", "rms_dev_m",
                                      "std_yaw_rate_radps", "max_sideslip_rad", "max_speed_error_mps",
                                      "rms_speed_error_mps")})
        for k in ("max_front_utilization", "max_rear_utilization"):
            row[k] = m.get(k, math.nan)
        row.update(failure_metrics(trace, params, spec["failure"]))
        row["sim_time_s"] = float(trace.time[-1]) if trace.time.size else 0.0
        row["station_m"] = float(trace.station[-1]) if trace.station.size else 0.0
        row["qp_fallbacks"] = int(sum(v for k, v in result.qp_status_counts.items()
                                      if k.startswith("fallback")))
        row["status"] = "ok"
    except Exception as exc:  # noqa: BLE001 - a failing run is a row, never a crashed sweep
        row["status"] = "error"
        row["error"] = _error_text(exc)
    row["failure"] = classify(row)
    row["wall_time_s"] = time.perf_counter() - t0
    return row


def _error_text(exc: BaseException) -> str:
    tb = traceback.extract_tb(exc.__traceback__)
    where = f" at {Path(tb[-1].filename).name}:{tb[-1].lineno}" if tb else ""
    return f"{type(exc).__name__}: {exc}{where}".replace("\n", " ")[:500]


def lost_row(spec: Mapping[str, Any], exc: BaseException) -> dict[str, Any]:
    """A run whose worker or cluster failed (not the run itself): run again on the next rerun."""
    row = _empty_row(spec)
    row.update(status="lost", error=_error_text(exc), failure="error")
    return row


# --------------------------------------------------------------------------- sweep.csv


def _format(value: Any, kind: str) -> str:
    if kind == "float":
        return repr(float(value))
    if kind == "bool":
        return "true" if value else "false"
    return str(value)


def _parse(text: str, kind: str) -> Any:
    if kind == "float":
        return float(text) if text != "" else math.nan
    if kind == "bool":
        return text == "true"
    if kind == "int":
        return int(text) if text != "" else 0
    return text


def read_rows(path: Path | str) -> list[dict[str, Any]]:
    """The rows of a sweep.csv (typed); a torn last line (a killed sweep) is ignored."""
    path = Path(path)
    if not os.path.lexists(path):
        return []
    # a regular file only (a FIFO would block the read here and the append after)
    check_regular_file(path, "sweep table", MAX_SWEEP_CSV_BYTES)
    with path.open(newline="") as f:
        reader = csv.reader(f)
        header = next(reader, None)
        if header is None:
            return []
        if header != list(COLUMNS):
            raise ConfigError(f"{path}: not a sweep table of this version (its columns differ); "
                              "use another --out")
        rows = []
        for rec in reader:
            if len(rec) != len(header):
                continue
            try:
                rows.append({c: _parse(v, COLUMNS[c]) for c, v in zip(header, rec)})
            except ValueError:
                continue
    return rows


class _CsvAppender:
    def __init__(self, path: Path):
        self.path = path
        fresh = not path.is_file() or path.stat().st_size == 0
        if not fresh:
            data = path.read_bytes()
            if not data.endswith(b"\n"):  # a torn last line: drop it before appending
                path.write_bytes(data[: data.rfind(b"\n") + 1])
        self.f = path.open("a", newline="")
        self.w = csv.writer(self.f)
        if fresh:
            self.w.writerow(list(COLUMNS))
            self.f.flush()

    def write(self, row: Mapping[str, Any]) -> None:
        self.w.writerow([_format(row.get(c, ""), t) for c, t in COLUMNS.items()])
        self.f.flush()

    def close(self) -> None:
        self.f.close()


# --------------------------------------------------------------------------- running


@dataclass
class SweepResult:
    rows: list[dict[str, Any]]      # this sweep's rows (finished before and now), in spec order
    executed: int                   # runs done by this call
    skipped: int                    # rows already in sweep.csv
    out: Path
    figures: list[Path] = field(default_factory=list)

    @property
    def errors(self) -> int:
        return sum(r["status"] != "ok" for r in self.rows)


def run_sweep(sweep: Sweep, out: Path | str, workers: int = 2, scheduler: str | None = None,
              progress: Callable[[dict], None] | None = None, retry_errors: bool = False,
              on_plan: Callable[[int, int], None] | None = None, report: bool = True) -> SweepResult:
    """Run what ``DIR/sweep.csv`` lacks of ``sweep``; then (``report``) sweep.md and heatmaps.

    ``on_plan(to_run, skipped)`` is called once before the runs, ``progress(row)`` after each."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    csv_path = out / CSV_NAME
    specs = sweep.specs()
    done = {}
    for r in read_rows(csv_path):
        if r["status"] == "lost" or (retry_errors and r["status"] == "error"):
            continue
        done[r["key"]] = r
    todo = [s for s in specs if s["key"] not in done]
    todo = list({s["key"]: s for s in todo}.values())  # a point given twice runs once
    if on_plan:
        on_plan(len(todo), len(specs) - len(todo))
    appender = _CsvAppender(csv_path)
    new: dict[str, dict] = {}

    def finished(row: dict) -> None:
        appender.write(row)
        new[row["key"]] = row
        if progress:
            progress(row)

    try:
        if todo:
            if scheduler:
                _run_dask(todo, scheduler, finished)
            else:
                _run_local(todo, workers, finished)
    finally:
        appender.close()
    merged = {**done, **new}
    rows = [merged[s["key"]] for s in specs if s["key"] in merged]
    result = SweepResult(rows, len(new), len(specs) - len(todo), out)
    if report:
        (out / MD_NAME).write_text(format_summary(rows, sweep))
        result.figures = heatmaps(rows, sweep, out)
    return result


def _run_local(todo: Sequence[dict], workers: int, finished: Callable[[dict], None]) -> None:
    if workers <= 1:  # in this process
        for s in todo:
            try:
                row = run_spec(s)
            except Exception as exc:  # noqa: BLE001 - run_spec does not raise; its machinery might
                row = lost_row(s, exc)
            finished(row)
        return
    # One BLAS thread per worker: the matrices are tiny and extra threads only contend.
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    ex = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"))
    try:
        pending = {ex.submit(run_spec, s): s for s in todo}
        while pending:
            ready, _ = wait(pending, return_when=FIRST_COMPLETED)
            for fut in ready:
                spec = pending.pop(fut)
                try:
                    row = fut.result()
                except Exception as exc:  # noqa: BLE001 - a dead worker process (BrokenProcessPool)
                    row = lost_row(spec, exc)
                finished(row)
    finally:
        ex.shutdown(wait=True, cancel_futures=True)


def _run_dask(todo: Sequence[dict], scheduler: str, finished: Callable[[dict], None]) -> None:
    try:
        from distributed import Client, as_completed  # optional (extra "sweep"): only for --scheduler
    except ImportError:
        raise ConfigError("--scheduler needs dask distributed: pip install 'path_tracking_mpc[sweep]' "
                          "(or pip install 'dask[distributed]')") from None
    try:
        client = Client(scheduler, timeout="30s")
    except (OSError, TimeoutError) as exc:
        raise ConfigError(f"cannot reach the Dask scheduler {scheduler}: {exc}") from exc
    try:
        futs = {}
        for s in todo:  # only the parameters travel; each worker imports this package
            f = client.submit(run_spec, s, key=f"ptmpc-sweep-{s['key']}", pure=False, retries=1)
            futs[f.key] = (f, s)
        for fut in as_completed([f for f, _ in futs.values()]):
            spec = futs[fut.key][1]
            try:
                row = fut.result()
            except Exception as exc:  # noqa: BLE001 - a lost worker, a dead cluster
                row = lost_row(spec, exc)
            finished(row)
            fut.release()
    finally:
        client.close()


# --------------------------------------------------------------------------- the report


__all__ = ["AXES", "FAILURES", "Sweep", "SweepConfig", "SweepResult", "run_sweep", "run_spec", "row_key",
           "read_rows", "format_summary", "heatmaps", "parse_values"]


# --------------------------------------------------------------------------- the command line

#: axis -> its ptmpc sweep option
AXIS_OPTIONS = {"friction": "--friction", "mass_scale": "--mass-scale", "dead_time": "--dead-time",
                "steering_lag": "--steering-lag", "steering_rate": "--steering-rate", "noise": "--noise",
                "ac": "--ac", "speed_scale": "--speed-scale"}


def add_arguments(p) -> None:
    """The options of ``ptmpc sweep`` on an argparse parser."""
    p.add_argument("--out", required=True, help="DIR: sweep.csv (resumable), sweep.md, heatmap_*.png")
    p.add_argument("--scenario", default=None, help="scenario (default: config/sweep.yaml's, aggressive)")
    p.add_argument("--controllers", default=None,
                   help="comma-separated: original,beta,beta_ss,switched and the baselines kapania,"
                        "pure_pursuit,stanley (default: config/sweep.yaml's, all seven)")
    for axis, opt in AXIS_OPTIONS.items():
        p.add_argument(opt, dest=f"axis_{axis}", default=None, metavar="V,...",
                       help=f"{axis} ({AXES[axis][0]}): {AXES[axis][1]}")
    p.add_argument("--duration", type=float, default=None,
                   help="scenario.duration (s) of each run (default: the scenario's, the whole lap)")
    p.add_argument("--samples", type=int, default=None,
                   help="N seeded random draws instead of the grid: each axis given is drawn between its "
                        "smallest and largest value; none given: every axis of config/sweep.yaml's ranges")
    p.add_argument("--seed", type=int, default=0, help="seed of --samples (default 0)")
    p.add_argument("--workers", type=int, default=2, help="local process pool size (default 2)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run on a Dask distributed cluster (e.g. tcp://HOST:8786) instead of the pool")
    p.add_argument("--retry-errors", action="store_true", help="rerun the rows whose run raised")
    p.add_argument("--plant", choices=["bicycle", "double_track"], default=None)
    p.add_argument("--params", nargs="+", metavar="FILE",
                   help="ROS parameter files applied over the shipped ones (e.g. another car)")
    p.add_argument("--sweep-config", default=None, metavar="FILE",
                   help="another sweep.yaml (defaults, random ranges, noise base, failure thresholds)")


def sweep_from_args(args) -> Sweep:
    cfg = SweepConfig.load(args.sweep_config)
    axes = {a: parse_values(getattr(args, f"axis_{a}"), AXIS_OPTIONS[a]) for a in AXES
            if getattr(args, f"axis_{a}", None) is not None}
    if not axes:
        axes = dict(cfg.random_ranges) if args.samples is not None else dict(cfg.default_grid)
    controllers = (tuple(c.strip() for c in args.controllers.split(",") if c.strip()) if args.controllers
                   else cfg.controllers)
    overrides = overrides_from_files(args.params or [])
    if args.plant:
        overrides["plant.model"] = args.plant
    if args.workers < 1:
        raise ConfigError(f"--workers must be at least 1, got {args.workers}")
    return Sweep(args.scenario or cfg.scenario, controllers, axes, cfg, args.duration, args.samples,
                 args.seed, overrides)
