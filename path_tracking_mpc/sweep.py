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
import hashlib
import itertools
import json
import math
import multiprocessing
import os
import time
import traceback
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np
import yaml

from .config import ConfigError, default_config_dir

#: the axes, in the order of the CSV columns: name -> (unit, description)
AXES: dict[str, tuple[str, str]] = {
    "friction": ("-", "road's true mu (plant.friction_scale = mu / vehicle.friction_coefficient)"),
    "mass_scale": ("-", "plant.mass_scale, yaw inertia scaled alike"),
    "dead_time": ("s", "plant.steering_dead_time"),
    "steering_lag": ("s", "plant.steering_time_constant"),
    "steering_rate": ("rad/s", "plant.steering_rate_limit"),
    "noise": ("-", "sensor noise, x the base stds of config/sweep.yaml"),
    "ac": ("m/s^2", "scenario.combined_acceleration_limit, a_c of (34)"),
    "speed_scale": ("-", "scenario.speed_scale, the planned speed times this"),
}
NOISE_KEYS = ("position", "yaw", "velocity", "yaw_rate", "acceleration")
#: failure classes from mild to severe (the heatmaps' colour order)
FAILURES = ("ok", "envelope_violation", "lap_not_completed", "spin_out", "error")
FAILURE_LETTER = {"ok": "ok", "envelope_violation": "E", "lap_not_completed": "L", "spin_out": "S",
                  "error": "err"}
FAILURE_LABEL = {"ok": "ok", "envelope_violation": "envelope violation",
                 "lap_not_completed": "lap not completed", "spin_out": "spin-out", "error": "error"}
FAILURE_KEYS = ("check_min_speed", "spin_sideslip", "spin_heading_error", "envelope_tolerance",
                "envelope_min_time")

#: sweep.csv: column -> type ("str", "float", "bool", "int")
COLUMNS: dict[str, str] = {
    "key": "str", "status": "str", "failure": "str", "scenario": "str", "controller": "str",
    "duration": "float", **{a: "float" for a in AXES},
    "completed": "bool", "end_reason": "str", "spin_out": "bool", "lap_not_completed": "bool",
    "envelope_violation": "bool",
    "max_dev_m": "float", "rms_dev_m": "float", "std_yaw_rate_radps": "float", "max_sideslip_rad": "float",
    "max_heading_error_rad": "float", "max_envelope_ratio": "float", "envelope_time_s": "float",
    "max_speed_error_mps": "float", "rms_speed_error_mps": "float", "max_front_utilization": "float",
    "max_rear_utilization": "float", "sim_time_s": "float", "station_m": "float", "qp_fallbacks": "int",
    "error": "str", "wall_time_s": "float", "overlay": "str",
}
CSV_NAME = "sweep.csv"
MD_NAME = "sweep.md"


# --------------------------------------------------------------------------- configuration


@dataclass(frozen=True)
class SweepConfig:
    """``config/sweep.yaml``: defaults, random ranges, the noise base set, the failure rules."""

    scenario: str
    controllers: tuple[str, ...]
    default_grid: dict[str, tuple[float, ...]]
    random_ranges: dict[str, tuple[float, float]]
    random_decimals: int
    noise_base: dict[str, float]
    failure: dict[str, float]
    source: str = ""

    @classmethod
    def load(cls, path: Path | str | None = None) -> "SweepConfig":
        path = Path(path) if path else default_config_dir() / "sweep.yaml"
        try:
            doc = yaml.safe_load(path.read_text())
        except OSError as exc:
            raise ConfigError(f"cannot read sweep config {path}: {exc.strerror}") from exc
        except yaml.YAMLError as exc:
            raise ConfigError(f"{path}: invalid YAML: {exc}") from exc
        where = f" (in {path})"
        if not isinstance(doc, Mapping):
            raise ConfigError(f"{path}: expected a mapping")
        need = ("scenario", "controllers", "default_grid", "random_ranges", "random_decimals", "noise_base",
                "failure")
        missing = [k for k in need if k not in doc]
        unknown = [k for k in doc if k not in need]
        if missing or unknown:
            raise ConfigError(f"sweep config{where}: " + "; ".join(
                ([f"missing {', '.join(missing)}"] if missing else [])
                + ([f"unknown {', '.join(map(str, unknown))}"] if unknown else [])))
        grid = {str(k): _floats(v, f"default_grid.{k}{where}")
                for k, v in (doc["default_grid"] or {}).items()}
        ranges = {}
        for k, v in (doc["random_ranges"] or {}).items():
            r = _floats(v, f"random_ranges.{k}{where}")
            if len(r) != 2 or not r[0] <= r[1]:
                raise ConfigError(f"sweep config random_ranges.{k}{where}: expected [lo, hi], got {v!r}")
            ranges[str(k)] = (r[0], r[1])
        for name in list(grid) + list(ranges):
            _check_axis(name, where)
        noise = {k: float(v) for k, v in (doc["noise_base"] or {}).items()}
        failure = {k: float(v) for k, v in (doc["failure"] or {}).items()}
        for label, got, keys in (("noise_base", noise, NOISE_KEYS), ("failure", failure, FAILURE_KEYS)):
            if set(got) != set(keys):
                raise ConfigError(f"sweep config {label}{where}: expected the keys {', '.join(keys)}, "
                                  f"got {', '.join(got)}")
        return cls(str(doc["scenario"]), tuple(str(c) for c in doc["controllers"]), grid, ranges,
                   int(doc["random_decimals"]), noise, failure, str(path))


def _floats(v: Any, what: str) -> tuple[float, ...]:
    if not isinstance(v, (list, tuple)) or not v:
        raise ConfigError(f"{what}: expected a non-empty list of numbers, got {v!r}")
    out = []
    for x in v:
        if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
            raise ConfigError(f"{what}: expected finite numbers, got {x!r}")
        out.append(float(x))
    return tuple(out)


def _check_axis(name: str, where: str = "") -> None:
    if name not in AXES:
        raise ConfigError(f"unknown sweep axis '{name}'{where}; known: {', '.join(AXES)}")


def parse_values(text: str, what: str) -> tuple[float, ...]:
    """``"0.5,0.7,0.9"`` -> (0.5, 0.7, 0.9); ConfigError naming ``what`` otherwise."""
    try:
        vals = tuple(float(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise ConfigError(f"{what}: expected comma-separated numbers, got {text!r}") from None
    if not vals or not all(math.isfinite(v) for v in vals):
        raise ConfigError(f"{what}: expected comma-separated finite numbers, got {text!r}")
    return vals


# --------------------------------------------------------------------------- the sweep


@dataclass
class Sweep:
    """Axes -> run specs. ``axes`` maps an axis to its grid values, or with ``samples`` to the
    values whose [min, max] each draw comes from (one value: held)."""

    scenario: str
    controllers: tuple[str, ...]
    axes: dict[str, tuple[float, ...]]
    config: SweepConfig
    duration: float | None = None            # scenario.duration; None: the scenario's own
    samples: int | None = None
    seed: int = 0
    overrides: dict[str, Any] = field(default_factory=dict)   # --params, --plant

    def __post_init__(self) -> None:
        from .baselines import BASELINES
        from .config import default_param_files
        from .controller import MODES

        default_param_files(self.scenario)  # ConfigError naming the known ones
        known = MODES + BASELINES
        bad = [c for c in self.controllers if c not in known]
        if bad or not self.controllers:
            raise ConfigError(f"unknown controller(s) {bad}; known: {', '.join(known)}")
        for a, vals in self.axes.items():
            _check_axis(a)
            if not vals:
                raise ConfigError(f"sweep axis '{a}' has no values")
        if self.samples is not None and self.samples < 1:
            raise ConfigError(f"--samples must be at least 1, got {self.samples}")
        if self.duration is not None and not self.duration >= 0.0:
            raise ConfigError(f"--duration must be >= 0, got {self.duration}")

    @property
    def swept(self) -> list[str]:
        """The axes that vary, in :data:`AXES` order."""
        return [a for a in AXES if a in self.axes and len(set(self.axes[a])) > 1]

    def points(self) -> list[dict[str, float]]:
        """The axis values of each point: the grid (last axis fastest), or seeded draws."""
        names = [a for a in AXES if a in self.axes]
        if self.samples is None:
            return [dict(zip(names, combo)) for combo in itertools.product(*(self.axes[a] for a in names))]
        rng = np.random.default_rng(self.seed)
        dec = self.config.random_decimals
        out = []
        for _ in range(self.samples):
            point = {}
            for a in names:  # one draw per axis and sample, in a fixed order: reproducible
                lo, hi = min(self.axes[a]), max(self.axes[a])
                point[a] = round(float(rng.uniform(lo, hi)), dec) if hi > lo else lo
            out.append(point)
        return out

    def specs(self) -> list[dict]:
        """One plain dict per (point, controller): everything a worker needs, nothing else."""
        out = []
        basis = run_basis(self.scenario, self.overrides)
        for point in self.points():
            for c in self.controllers:
                spec = {"scenario": self.scenario, "controller": c, "duration": self.duration,
                        "inputs": dict(point), "overrides": dict(self.overrides),
                        "noise_base": dict(self.config.noise_base), "failure": dict(self.config.failure),
                        "basis": basis}
                spec["key"] = row_key(spec)
                out.append(spec)
        return out


def _canonical(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), default=str)


def row_key(spec: Mapping[str, Any]) -> str:
    """A hash of everything that defines a run: the sweep's own inputs and its ``basis``
    (:func:`run_basis`: the code, the resolved parameters and the track), so a rerun after an
    edit of the controller, the plant or a shipped parameter file runs the rows again instead of
    mixing old results with new ones."""
    body = {k: spec[k] for k in ("scenario", "controller", "duration", "inputs", "overrides", "noise_base",
                                 "failure", "basis")}
    return hashlib.sha256(_canonical(body).encode()).hexdigest()[:16]


def source_digest() -> str:
    """SHA-256 (16 hex digits) of the source of the ROS-free core and the plants, every module
    a run can reach."""
    h = hashlib.sha256()
    root = Path(__file__).resolve().parent
    for d in (root, root.parent / "sim_plant"):
        for f in sorted(d.glob("*.py")):
            h.update(f.name.encode() + b"\0" + f.read_bytes())
    return h.hexdigest()[:16]


def run_basis(scenario: str, overrides: Mapping[str, Any]) -> dict[str, str]:
    """What a row's result depends on beyond the sweep's own inputs: ``code`` (:func:`source_digest`),
    ``params`` (a digest of the scenario's resolved parameters: the shipped files as they are now,
    with the sweep's overrides) and ``track`` (a digest of the track file's bytes)."""
    from .config import load_scenario_params, resolve_track_file

    params = load_scenario_params(scenario, dict(overrides))
    track = resolve_track_file(params)
    # the track by its bytes, not its path: the same sweep in another checkout reuses its rows
    values = {k: (track.name if k == "scenario.track_file" else params[k]) for k in params}
    return {"code": source_digest(),
            "params": hashlib.sha256(_canonical(values).encode()).hexdigest()[:16],
            "track": hashlib.sha256(track.read_bytes()).hexdigest()[:16] if track.is_file() else "none"}


def overlay_id(overrides: Mapping[str, Any]) -> str:
    return hashlib.sha256(_canonical(dict(overrides)).encode()).hexdigest()[:8] if overrides else ""


def axis_overrides(inputs: Mapping[str, float], base, noise_base: Mapping[str, float]) -> dict[str, Any]:
    """The parameters a point sets, given the base :class:`~path_tracking_mpc.config.Params`."""
    o: dict[str, Any] = {}
    for a, v in inputs.items():
        if a == "friction":
            o["plant.friction_scale"] = v / base.vehicle.friction_coefficient
        elif a == "mass_scale":
            o["plant.mass_scale"] = v
            o["plant.yaw_inertia_scale"] = base.plant.yaw_inertia_scale * v
        elif a == "dead_time":
            o["plant.steering_dead_time"] = v
        elif a == "steering_lag":
            o["plant.steering_time_constant"] = v
        elif a == "steering_rate":
            o["plant.steering_rate_limit"] = v
        elif a == "noise":
            o["plant.noise_enabled"] = v > 0.0
            for k in NOISE_KEYS:
                o[f"plant.noise_{k}_std"] = v * noise_base[k]
        elif a == "ac":
            o["scenario.combined_acceleration_limit"] = v
        elif a == "speed_scale":
            o["scenario.speed_scale"] = v
        else:  # pragma: no cover - AXES and this function disagree
            raise AssertionError(a)
    return o


def axis_values(params, noise_base: Mapping[str, float]) -> dict[str, float]:
    """Every axis' value in a run's parameters (for the axes a sweep holds at their nominal)."""
    p = params.plant
    if not p.noise_enabled:
        noise = 0.0
    else:
        noise = p.noise_yaw_rate_std / noise_base["yaw_rate"] if noise_base["yaw_rate"] > 0 else math.nan
    return {"friction": params.vehicle.friction_coefficient * p.friction_scale, "mass_scale": p.mass_scale,
            "dead_time": p.steering_dead_time, "steering_lag": p.steering_time_constant,
            "steering_rate": p.steering_rate_limit, "noise": noise,
            "ac": params.scenario.combined_acceleration_limit, "speed_scale": params.scenario.speed_scale}


# --------------------------------------------------------------------------- one run


def failure_metrics(trace, params, rules: Mapping[str, float]) -> dict[str, Any]:
    """Spin-out, envelope and lap flags of one run's trace against the true car (the plant's)."""
    from . import tire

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
        from .config import load_scenario_params
        from .metrics import table3_metrics
        from .runner import run_closed_loop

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
    if not path.is_file():
        return []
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
        from distributed import Client, as_completed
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
    from .config import load_scenario_params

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
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch

    from . import plots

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
    from .config import overrides_from_files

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
