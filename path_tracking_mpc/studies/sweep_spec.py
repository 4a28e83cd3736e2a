"""What a robustness sweep is: its axes (each a parameter and how a value applies to it), the
failure classes, ``config/sweep.yaml`` (:class:`SweepConfig`) and a :class:`Sweep` (a scenario,
controllers and the values of each axis).
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np
from ..baselines import BASELINES
from ..config import (
    ConfigError,
    default_config_dir,
    default_param_files,
    load_scenario_params,
    resolve_track_file,
)
from ..controller import MODES
from ..file_guard import load_yaml, read_bytes, read_text
from ..track_files import MAX_TRACK_FILE_BYTES

#: a sweep config larger than this is refused before it is read (the shipped one is ~3 kB)
MAX_SWEEP_CONFIG_BYTES = 1024 * 1024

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
        # a regular file under the limit, no YAML alias expanded (path_tracking_mpc.file_guard)
        doc = load_yaml(read_text(path, "sweep config", MAX_SWEEP_CONFIG_BYTES), str(path))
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


def digested_sources() -> list[Path]:
    """Every module a row's run can reach: the ROS-free core, the plants, the in-process closed
    loop and the sweep's own run and axes."""
    here = Path(__file__).resolve().parent
    package = here.parent
    return [*sorted(package.glob("*.py")), *sorted((package.parent / "sim_plant").glob("*.py")),
            *(here / f"{m}.py" for m in ("runner", "sweep", "sweep_spec"))]


def source_digest() -> str:
    """SHA-256 (16 hex digits) of :func:`digested_sources`."""
    h = hashlib.sha256()
    for f in digested_sources():
        h.update(f.name.encode() + b"\0" + f.read_bytes())
    return h.hexdigest()[:16]


def run_basis(scenario: str, overrides: Mapping[str, Any]) -> dict[str, str]:
    """What a row's result depends on beyond the sweep's own inputs: ``code`` (:func:`source_digest`),
    ``params`` (a digest of the scenario's resolved parameters: the shipped files as they are now,
    with the sweep's overrides) and ``track`` (a digest of the track file's bytes)."""
    params = load_scenario_params(scenario, dict(overrides))
    track = resolve_track_file(params)
    # the track by its bytes, not its path: the same sweep in another checkout reuses its rows
    values = {k: (track.name if k == "scenario.track_file" else params[k]) for k in params}
    return {"code": source_digest(),
            "params": hashlib.sha256(_canonical(values).encode()).hexdigest()[:16],
            "track": hashlib.sha256(read_bytes(track, "track file", MAX_TRACK_FILE_BYTES)).hexdigest()[:16]
            if track.is_file() else "none"}


def overlay_id(overrides: Mapping[str, Any]) -> str:
    return hashlib.sha256(_canonical(dict(overrides)).encode()).hexdigest()[:8] if overrides else ""
