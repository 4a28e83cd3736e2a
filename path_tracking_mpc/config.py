"""Parameters: one schema, read from ROS 2 parameter files by nodes and experiments alike.

The files in ``config/`` are ROS 2 parameter files (``/**: ros__parameters: {...}``). Nested
mappings flatten to dotted names (``vehicle.mass``), exactly the names the rclpy nodes declare.
Every parameter must be present in the files: the code carries no defaults, so the YAML is the
one source of truth. Unknown names, wrong types and out-of-range values raise
:class:`ConfigError` naming the parameter and the file.
"""

from __future__ import annotations

import copy
import math
import os
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any, Iterable, Mapping

import yaml

from .errors import ConfigError
from .file_guard import check_regular_file, load_yaml, read_text

PACKAGE_NAME = "path_tracking_mpc"


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: its type, range and description (used for ROS descriptors too)."""

    name: str
    kind: str  # "float" | "int" | "bool" | "str" | "float_list"
    description: str
    min: float | None = None
    max: float | None = None
    choices: tuple[str, ...] | None = None
    length: int | None = None  # for float_list

    def validate(self, value: Any, source: str = "") -> Any:
        where = f" (in {source})" if source else ""
        bad = f"parameter '{self.name}'{where}: "
        if self.kind == "float":
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ConfigError(bad + f"expected a number, got {value!r}")
            value = float(value)
            if not math.isfinite(value):
                raise ConfigError(bad + f"must be finite, got {value!r}")
            self._check_range(value, bad)
        elif self.kind == "int":
            if isinstance(value, bool) or not isinstance(value, int):
                raise ConfigError(bad + f"expected an integer, got {value!r}")
            self._check_range(value, bad)
        elif self.kind == "bool":
            if not isinstance(value, bool):
                raise ConfigError(bad + f"expected true or false, got {value!r}")
        elif self.kind == "str":
            if not isinstance(value, str):
                raise ConfigError(bad + f"expected a string, got {value!r}")
            if self.choices is not None and value not in self.choices:
                raise ConfigError(bad + f"must be one of {list(self.choices)}, got {value!r}")
        elif self.kind == "float_list":
            if not isinstance(value, (list, tuple)) or any(
                isinstance(v, bool) or not isinstance(v, (int, float)) for v in value
            ):
                raise ConfigError(bad + f"expected a list of numbers, got {value!r}")
            value = [float(v) for v in value]
            if self.length is not None and len(value) != self.length:
                raise ConfigError(bad + f"expected {self.length} numbers, got {len(value)}")
            for v in value:
                if not math.isfinite(v):
                    raise ConfigError(bad + f"must be finite, got {value!r}")
                self._check_range(v, bad)
        else:  # pragma: no cover - schema bug
            raise AssertionError(self.kind)
        return value

    def _check_range(self, value: float, bad: str) -> None:
        if self.min is not None and value < self.min:
            raise ConfigError(bad + f"{value!r} is below the minimum {self.min}")
        if self.max is not None and value > self.max:
            raise ConfigError(bad + f"{value!r} is above the maximum {self.max}")


BIG = 1.0e9
_KINDS = {"float": "float", "int": "int", "bool": "bool", "str": "str", "tuple": "float_list"}


def param(description: str, min: float | None = None, max: float | None = None, *,  # noqa: A002
          choices: tuple[str, ...] | None = None, length: int | None = None):
    """A parameter field of a section dataclass: its schema entry lives in the field's metadata
    (the type comes from the annotation: float, int, bool, str, or tuple for a list of floats)."""
    return field(metadata={"description": description, "min": min, "max": max, "choices": choices,
                           "length": length})

# SCHEMA (every parameter's name, type, range and description) is derived from the section
# dataclasses below, after they are defined.

PACKAGE_ROOT = Path(__file__).resolve().parent


def default_config_dir() -> Path:
    """The shipped ``config/`` directory: the source tree, else the ament share directory."""
    env = os.environ.get("PTMPC_CONFIG_DIR")
    if env:
        return Path(env)
    source = PACKAGE_ROOT.parent / "config"
    if (source / "vehicle.yaml").is_file():
        return source
    try:  # installed with colcon: share/path_tracking_mpc/config
        # a ROS install's package index, where there is one
        from ament_index_python.packages import get_package_share_directory

        return Path(get_package_share_directory(PACKAGE_NAME)) / "config"
    except Exception:  # noqa: BLE001 - fall through to the error below
        pass
    # a colcon install run without sourcing it: <prefix>/lib/pythonX.Y/site-packages/<pkg>/config.py
    for prefix in (Path(os.sys.prefix), PACKAGE_ROOT.parents[3] if len(PACKAGE_ROOT.parents) > 3 else None):
        if prefix is None:
            continue
        share = prefix / "share" / PACKAGE_NAME / "config"
        if (share / "vehicle.yaml").is_file():
            return share
    raise ConfigError("cannot find the config directory; set PTMPC_CONFIG_DIR")


def default_param_files(scenario: str = "normal", config_dir: Path | None = None) -> list[Path]:
    """vehicle.yaml, controller.yaml and scenarios/<scenario>.yaml of a config directory."""
    d = Path(config_dir) if config_dir else default_config_dir()
    sc = d / "scenarios" / f"{scenario}.yaml"
    if not sc.is_file():
        known = sorted(p.stem for p in (d / "scenarios").glob("*.yaml"))
        raise ConfigError(f"unknown scenario '{scenario}' (known: {', '.join(known)})")
    return [d / "vehicle.yaml", d / "controller.yaml", sc]


def _flatten(prefix: str, tree: Mapping[str, Any], out: dict[str, Any], source: str) -> None:
    for key, value in tree.items():
        if not isinstance(key, str):
            raise ConfigError(f"non-string key {key!r} under '{prefix or '/'}' (in {source})")
        name = f"{prefix}.{key}" if prefix else key
        if isinstance(value, Mapping):
            _flatten(name, value, out, source)
        else:
            out[name] = value


def _section_applies(section: str, node_name: str | None) -> bool:
    """Whether a parameter-file section (``/**``, ``/*``, ``name``, ``/name``) is for the node."""
    if node_name is None:
        return True
    key = str(section).lstrip("/")
    return key in ("**", "*") or key == node_name.lstrip("/")


_YAML_CACHE: dict[tuple[str, int, int], Any] = {}


#: a parameter file larger than this is refused before it is parsed (the shipped ones are ~5 kB)
MAX_PARAM_FILE_BYTES = 4 * 1024 * 1024


def _parsed_yaml(path: Path) -> Any:
    """The YAML document of ``path``, parsed once per file version (path, mtime, size): a node
    reads the same shipped files once per parameter section, ~20 times at start-up. Only a
    regular file of at most :data:`MAX_PARAM_FILE_BYTES` is read, and no YAML alias is expanded
    (:mod:`path_tracking_mpc.file_guard`)."""
    st = check_regular_file(path, "parameter file", MAX_PARAM_FILE_BYTES)
    key = (str(path.resolve()), st.st_mtime_ns, st.st_size)
    if key in _YAML_CACHE:
        return _YAML_CACHE[key]
    doc = load_yaml(read_text(path, "parameter file", MAX_PARAM_FILE_BYTES), str(path))
    _YAML_CACHE[key] = doc
    return doc


def read_param_file(path: Path | str, node_name: str | None = None) -> dict[str, Any]:
    """Flattened ``ros__parameters`` of a ROS 2 parameter file: of every node section, or of the
    sections that apply to ``node_name`` (``/**``, ``/*`` and the node's own) as rclpy reads it."""
    path = Path(path)
    doc = copy.deepcopy(_parsed_yaml(path))
    if doc is None:
        return {}
    if not isinstance(doc, Mapping):
        raise ConfigError(f"{path}: expected a mapping of node names to 'ros__parameters'")
    out: dict[str, Any] = {}
    for node, section in doc.items():
        if not isinstance(section, Mapping) or "ros__parameters" not in section:
            raise ConfigError(f"{path}: section '{node}' has no 'ros__parameters' mapping")
        params = section["ros__parameters"]
        if not isinstance(params, Mapping):
            raise ConfigError(f"{path}: '{node}.ros__parameters' must be a mapping")
        if _section_applies(node, node_name):
            _flatten("", params, out, str(path))
    return out


#: parameters that moved out of ``plant.*``: the speed planner and the speed loop need them too
MOVED = {f"plant.{k}": f"vehicle.{k}" for k in (
    "cg_height", "track_width_front", "track_width_rear", "roll_stiffness_front_share",
    "max_drive_power", "drive_front_share", "brake_front_share", "drag_area", "air_density",
    "rolling_resistance", "steering_angle_limit")}

#: parameters added after bags were recorded, with the value every run before them had (the
#: behaviour they now make explicit): a bag's stored parameters lacking one get it, so old bags
#: stay readable. This is no default for a run: the YAML still has to set every parameter.
ADDED = {
    # 2026-12-15: the plant's car as it truly is; before, the plant was the described car
    "plant.mass_scale": 1.0, "plant.yaw_inertia_scale": 1.0, "plant.front_stiffness_scale": 1.0,
    "plant.rear_stiffness_scale": 1.0, "plant.friction_scale": 1.0,
    # 2026-12-15: the speed demand scaled (ptmpc sweep); before, the profile as planned
    "scenario.speed_scale": 1.0,
    # 2026-12-15: closed circuits; before, every path was driven once, open
    "scenario.closed": False, "scenario.laps": 1,
    # 2026-12-21: the MPC's per-step arithmetic compiled; before, numpy (the same QP to ~1e-13)
    "mpc.compiled": False,
    # (the classifier's candidate variables: added below, from the schema)
}

#: parameters no longer read, which bags recorded before may still store: dropped from them
#: (``migrate``), refused anywhere else
RETIRED = {
    # 2026-12-21: the tire-misfit warning is a test at identify.model_misfit_significance
    "identify.model_error_warning": "the tire-misfit warning is now a significance test: "
                                    "identify.model_misfit_significance",
}


def validate_params(raw: Mapping[str, Any], source: str = "", require_all: bool = True,
                    prefixes: Iterable[str] | None = None) -> dict[str, Any]:
    """Check names, types and ranges against :data:`SCHEMA`; return validated values."""
    out: dict[str, Any] = {}
    for name, value in raw.items():
        spec = SCHEMA.get(name)
        if spec is None:
            hint = (f"; it is now '{MOVED[name]}'" if name in MOVED
                    else f"; retired: {RETIRED[name]}" if name in RETIRED else "")
            raise ConfigError(f"unknown parameter '{name}'" + (f" (in {source})" if source else "") + hint)
        out[name] = spec.validate(value, source)
    if require_all:
        wanted = [n for n in SCHEMA if prefixes is None or n.split(".")[0] in set(prefixes)]
        missing = [n for n in wanted if n not in out]
        if missing:
            raise ConfigError("missing parameter(s): " + ", ".join(missing)
                              + (f" (in {source})" if source else ""))
    _check_cross(out)
    return out


def _check_cross(p: Mapping[str, Any]) -> None:
    def need(cond: bool, msg: str) -> None:
        if not cond:
            raise ConfigError(msg)

    if "mpc.control_horizon" in p and "mpc.prediction_horizon" in p:
        need(p["mpc.control_horizon"] <= p["mpc.prediction_horizon"],
             "parameter 'mpc.control_horizon' must not exceed 'mpc.prediction_horizon'")
    for name in _CLASSIFIER_LIMITS:
        if name in p:
            need(p[name][0] < p[name][1], f"parameter '{name}' needs L1 < L2, got {p[name]}")
    if "classifier.directions" in p:
        need(all(d in (-1.0, 1.0) for d in p["classifier.directions"]),
             f"parameter 'classifier.directions' must hold +1 or -1 each, got {p['classifier.directions']}")
    if "classifier.hysteresis" in p and "classifier.transient_threshold" in p:
        h, thr = p["classifier.hysteresis"], p["classifier.transient_threshold"]
        need(thr - h / 2 > 0.0 and thr + h / 2 <= 1.0,
             f"parameter 'classifier.hysteresis' {h} leaves no band inside (0, 1] around "
             f"'classifier.transient_threshold' {thr}")
    for name in _CLASSIFIER_DIRECTIONS:
        if name in p:
            need(p[name] in (-1, 1), f"parameter '{name}' must be +1 or -1, got {p[name]}")
    # alpha of Fig. 9 divides by the sum of every weight: decided once all of them are known
    if all(n in p for n in _CLASSIFIER_WEIGHTS):
        total = sum(p["classifier.weights"]) + sum(p[n] for n in _CLASSIFIER_WEIGHTS[1:])
        need(total > 0.0, "parameters 'classifier.weights' and 'classifier.*_weight' must not sum to 0")
    if "speed_controller.acceleration_limits" in p:
        lo, hi = p["speed_controller.acceleration_limits"]
        need(lo < 0.0 < hi, "parameter 'speed_controller.acceleration_limits' needs lo < 0 < hi")


def load_params(files: Iterable[Path | str], overrides: Mapping[str, Any] | None = None,
                require_all: bool = True, migrate: bool = False) -> Params:
    """Merge parameter files (later wins), apply overrides, validate: one :class:`Params`, whose
    ``config_dir`` is the first file's directory. ``migrate`` (the stored parameters of an older
    bag) renames parameters that moved (:data:`MOVED`) instead of refusing them, drops the
    retired ones (:data:`RETIRED`), and gives the parameters added since (:data:`ADDED`) the value
    the run had."""
    files = [Path(f) for f in files]
    merged: dict[str, Any] = dict(ADDED) if migrate else {}
    for f in files:
        raw = read_param_file(f)
        if migrate:
            raw = {MOVED.get(k, k): v for k, v in raw.items() if k not in RETIRED}
        merged.update(validate_params(raw, str(f), require_all=False))
    if overrides:
        merged.update(validate_params(dict(overrides), "overrides", require_all=False))
    out = validate_params(merged, ", ".join(str(f) for f in files), require_all=require_all)
    return Params(out, files[0].parent if files else default_config_dir())


def load_scenario_params(scenario: str = "normal", overrides: Mapping[str, Any] | None = None,
                         config_dir: Path | None = None) -> Params:
    """The shipped vehicle, controller and scenario files, merged and validated."""
    return load_params(default_param_files(scenario, config_dir), overrides)


def overrides_from_files(files: Iterable[Path | str]) -> dict[str, Any]:
    """Validated parameters of user parameter files (e.g. another car's ``vehicle.*``), for use
    as overrides on top of the shipped files. A relative ``scenario.track_file`` in such a file
    is taken relative to that file."""
    out: dict[str, Any] = {}
    for f in files:
        f = Path(f)
        vals = validate_params(read_param_file(f), str(f), require_all=False)
        if "scenario.track_file" in vals and not Path(vals["scenario.track_file"]).is_absolute():
            vals["scenario.track_file"] = str((f.parent / vals["scenario.track_file"]).resolve())
        out.update(vals)
    return out


def resolve_track_file(params: Mapping[str, Any]) -> Path:
    """Absolute path of ``scenario.track_file`` (relative paths are to the config dir: a
    :class:`Params`' own, else the shipped one)."""
    p = Path(params["scenario.track_file"])
    if not p.is_absolute():
        base = getattr(params, "config_dir", None) or params.get("_config_dir") or default_config_dir()
        p = Path(base) / p
    return p


def section(params: Mapping[str, Any], prefix: str) -> dict[str, Any]:
    """``{'mass': ..}`` from ``{'vehicle.mass': ..}`` for one prefix."""
    n = len(prefix) + 1
    return {k[n:]: v for k, v in params.items() if k.startswith(prefix + ".")}


def to_param_file_text(params: Mapping[str, Any], node: str = "/**") -> str:
    """Write flattened params back as one ROS 2 parameter file (nested form)."""
    tree: dict[str, Any] = {}
    for name, value in params.items():
        if name.startswith("_"):
            continue
        parts = name.split(".")
        d = tree
        for part in parts[:-1]:
            d = d.setdefault(part, {})
        d[parts[-1]] = value
    return yaml.safe_dump({node: {"ros__parameters": tree}}, sort_keys=False)


# --- typed views -----------------------------------------------------------------------------


def _typed_section(cls, params: Mapping[str, Any], prefix: str):
    """The typed section ``prefix`` of any parameter mapping (cached on a :class:`Params`)."""
    if isinstance(params, Params):
        return params._section(prefix)
    return cls._build(params)


def _from_section(cls, params: Mapping[str, Any], prefix: str):
    """The dataclass ``cls`` from the ``prefix.*`` values; lists become tuples where the field is
    a tuple (the ROS parameter files give lists)."""
    sec = section(params, prefix)
    out = {}
    for f in fields(cls):
        if f.name in sec:
            v = sec[f.name]
            out[f.name] = tuple(v) if str(f.type) == "tuple" and isinstance(v, list) else v
    return cls(**out)


class _Section:
    """A typed section of the parameters: ``PREFIX`` names it (``vehicle``, ``mpc``, ...)."""

    PREFIX = ""

    @classmethod
    def from_params(cls, params: Mapping[str, Any]):
        return _typed_section(cls, params, cls.PREFIX)

    @classmethod
    def _build(cls, values: Mapping[str, Any]):
        return _from_section(cls, values, cls.PREFIX)


@dataclass(frozen=True)
class VehicleParams(_Section):
    """Table 2 plus g; stiffness given per tire after the convention is applied."""

    PREFIX = "vehicle"

    steering_angle_limit: float = param('Road-wheel angle at full lock (rad), data sheet', 0.001, 1.5)
    mass: float = param('Vehicle mass m (kg), Table 2', 1.0, BIG)
    yaw_inertia: float = param('Yaw inertia Izz (kg m^2), Table 2', 1.0, BIG)
    cg_to_front_axle: float = param('a: CG to front axle (m), Table 2', 0.05, 10.0)
    cg_to_rear_axle: float = param('b: CG to rear axle (m), Table 2', 0.05, 10.0)
    front_cornering_stiffness: float = param('C_alpha_f (N/rad), Table 2', 1.0, BIG)
    rear_cornering_stiffness: float = param('C_alpha_r (N/rad), Table 2', 1.0, BIG)
    friction_coefficient: float = param('Tire-road friction mu, Table 2', 0.05, 3.0)
    gravity: float = param('Gravity g (m/s^2)', 1.0, 20.0)
    # Beyond Table 2: the car's geometry, drivetrain and resistances. The speed planner and the
    # speed loop use them (drive_limits.py); the double-track plant uses the same values.
    cg_height: float = param('CG height (m)', 0.0, 3.0)
    track_width_front: float = param('Front track width (m)', 0.3, 5.0)
    track_width_rear: float = param('Rear track width (m)', 0.3, 5.0)
    roll_stiffness_front_share: float = param('Front share of roll stiffness', 0.0, 1.0)
    max_drive_power: float = param('Max drive power (W)', 1.0, BIG)
    drive_front_share: float = param('Front share of drive force', 0.0, 1.0)
    brake_front_share: float = param('Front share of brake force', 0.0, 1.0)
    drag_area: float = param('Cd*A (m^2)', 0.0, 20.0)
    air_density: float = param('Air density (kg/m^3)', 0.0, 5.0)
    rolling_resistance: float = param('Rolling resistance coefficient', 0.0, 0.5)
    cornering_stiffness_convention: str = param(
        'Whether Table 2 stiffness is per tire or per axle', choices=('per_tire', 'per_axle'))

    @property
    def wheelbase(self) -> float:
        return self.cg_to_front_axle + self.cg_to_rear_axle

    @property
    def front_tire_stiffness(self) -> float:
        """C_alpha_f of one front tire (N/rad)."""
        c = self.front_cornering_stiffness
        return c / 2.0 if self.cornering_stiffness_convention == "per_axle" else c

    @property
    def rear_tire_stiffness(self) -> float:
        """C_alpha_r of one rear tire (N/rad)."""
        c = self.rear_cornering_stiffness
        return c / 2.0 if self.cornering_stiffness_convention == "per_axle" else c

    @property
    def front_tire_load(self) -> float:
        """Static Fz of one front tire: m g b / L / 2 (N)."""
        return self.mass * self.gravity * self.cg_to_rear_axle / self.wheelbase / 2.0

    @property
    def rear_tire_load(self) -> float:
        """Static Fz of one rear tire: m g a / L / 2 (N)."""
        return self.mass * self.gravity * self.cg_to_front_axle / self.wheelbase / 2.0


@dataclass(frozen=True)
class PlantParams(_Section):
    PREFIX = "plant"

    model: str = param('Plant model', choices=('double_track', 'bicycle'))
    integration_step: float = param('RK4 step (s)', 1e-05, 0.02)
    compiled: bool = param('Compile the RK4 with numba (else, or without numba: pure Python)')
    load_transfer_time_constant: float = param('Lag of the load transfer (s)', 0.001, 5.0)
    stiffness_load_peak: float = param('Fz/Fz_static where cornering stiffness peaks', 1.0, 10.0)
    steering_time_constant: float = param('Steering actuator lag (s)', 0.0, 2.0)
    steering_rate_limit: float = param('Steering rate limit (rad/s)', 0.001, 100.0)
    steering_dead_time: float = param('Steering dead time (s)', 0.0, 1.0)
    command_timeout: float = param('Real time: brake to a stop after this long without a valid command (s)',
                                   0.001, 60.0)
    watchdog_deceleration: float = param('Braking of the plant watchdog (m/s^2)', 0.1, 20.0)
    max_command_age: float = param('Ignore a command answering a measurement older than this (s)',
                                   0.001, 60.0)
    drive_time_constant: float = param('Drive/brake force lag (s)', 0.0, 5.0)
    max_brake_deceleration: float = param('Brake capability (m/s^2)', 0.1, 50.0)
    wheel_radius: float = param('Wheel radius (m)', 0.05, 3.0)
    noise_enabled: bool = param('Enable seeded Gaussian sensor noise')
    noise_seed: int = param('Seed of the sensor noise', 0, 2147483647)
    noise_position_std: float = param('Position noise std (m)', 0.0, 10.0)
    noise_yaw_std: float = param('Yaw noise std (rad)', 0.0, 1.0)
    noise_velocity_std: float = param('Velocity noise std (m/s)', 0.0, 10.0)
    noise_yaw_rate_std: float = param('Yaw rate noise std (rad/s)', 0.0, 1.0)
    noise_acceleration_std: float = param('Acceleration noise std (m/s^2)', 0.0, 10.0)
    # The plant's car as it really is, against the vehicle.* the controller is told (robustness
    # sweeps, identification tests): each multiplies the vehicle value in the plant only.
    mass_scale: float = param("Plant's true mass / vehicle.mass", 0.1, 10.0)
    yaw_inertia_scale: float = param("Plant's true yaw inertia / vehicle.yaw_inertia", 0.1, 10.0)
    front_stiffness_scale: float = param("Plant's true front cornering stiffness / vehicle's", 0.1, 10.0)
    rear_stiffness_scale: float = param("Plant's true rear cornering stiffness / vehicle's", 0.1, 10.0)
    friction_scale: float = param("Plant's true friction / vehicle.friction_coefficient", 0.1, 10.0)

    def true_vehicle(self, vehicle):
        """The car the plant simulates: ``vehicle`` with this section's truth scales applied."""
        if (self.mass_scale, self.yaw_inertia_scale, self.front_stiffness_scale, self.rear_stiffness_scale,
                self.friction_scale) == (1.0, 1.0, 1.0, 1.0, 1.0):
            return vehicle

        v = vehicle
        return replace(v, mass=v.mass * self.mass_scale, yaw_inertia=v.yaw_inertia * self.yaw_inertia_scale,
                       front_cornering_stiffness=v.front_cornering_stiffness * self.front_stiffness_scale,
                       rear_cornering_stiffness=v.rear_cornering_stiffness * self.rear_stiffness_scale,
                       friction_coefficient=v.friction_coefficient * self.friction_scale)


@dataclass(frozen=True)
class MpcParams(_Section):
    PREFIX = "mpc"

    mode: str = param('Tracking error of the MPC, or a baseline steering law',
                      choices=('original', 'beta', 'beta_ss', 'switched',
                               'kapania', 'pure_pursuit', 'stanley', 'excitation'))
    # not in the paper: how switched uses alpha. hard: y3 when transient, else y2 (IV-B);
    # blend: [dpsi + (1 - w) beta + w beta_ss, e] with w = blend_weight_scale x alpha (mpc.BLEND)
    switch_law: str = param('switched: hard (IV-B, y2 or y3 by the flag) or blend (y2, y3 mixed by alpha)',
                            choices=('hard', 'blend'))
    blend_weight_scale: float = param('blend: the beta_ss weight w = this x alpha (-)', 0.0, 1.0)
    # not in the paper: the beta_ss weight w moves at most this fast (bumpless transfer); 0: a step
    switch_weight_rate: float = param('switched: the largest rate of the beta_ss weight w '
                                      '(1/s; 0: unlimited)', 0.0, 1000.0)
    sample_time: float = param('Ts (s), (31)', 0.001, 1.0)
    control_horizon: int = param('Nc, (31)', 1, 200)
    prediction_horizon: int = param('Np, (31)', 1, 500)
    weight_heading: float = param('Q[0,0], (31)', 0.0, BIG)
    weight_lateral: float = param('Q[1,1], (31)', 0.0, BIG)
    weight_force_rate: float = param('R, (31)', 1e-09, BIG)
    weight_slack: tuple = param('W, (31)', 0.0, BIG, length=4)
    force_unit: float = param('N per QP force unit', 0.001, 1000000.0)
    steering_rate_limit: float = param('Planned steering rate limit (rad/s)', 0.001, 100.0)
    front_force_limit_factor: float = param('F_yf,max as a share of mu Fz_f', 0.05, 2.0)
    envelope_enabled: bool = param('Use the stability envelope (26)')
    envelope_horizon: int = param('Steps constrained by (26)', 1, 500)
    slack_quadratic_weight: float = param('Quadratic slack weight', 0.0, BIG)
    linearization_slip_epsilon: float = param('Tangent fallback of (8) (rad)', 1e-12, 0.1)
    beta_ss_source: str = param(
        'Reading of beta_ss in (13) for y3 (see mpc.BETA_SS_SOURCES)',
        choices=('step', 'curvature_preview', 'profile_preview', 'measured_lateral_acceleration'))
    input_delay: float = param('Actuator delay compensated by state prediction (s)', 0.0, 1.0)
    min_speed: float = param('Lowest Ux used in (16) (m/s)', 0.1, 50.0)
    low_speed_threshold: float = param('Below this speed (m/s) the low-speed law steers instead of the MPC',
                                       0.0, 50.0)
    low_speed_lateral_gain: float = param('k of the low-speed law atan(k e / (v + 1)) (1/s)', 0.0, 100.0)
    max_consecutive_fallbacks: int = param('Unsolved QPs in a row before the safe command', 1, 10**6)
    safe_stop_deceleration: float = param('Braking of the safe command (m/s^2)', 0.1, 20.0)
    kapania_gain: float = param('Baseline kapania: k_p (rad/m)', 0.0, 10.0)
    kapania_lookahead: float = param('Baseline kapania: x_la (m)', 0.0, 100.0)
    pure_pursuit_lookahead_time: float = param('Baseline pure_pursuit: Ld = k Ux, k (s)', 0.0, 10.0)
    pure_pursuit_min_lookahead: float = param('Baseline pure_pursuit: smallest Ld (m)', 0.1, 200.0)
    stanley_gain: float = param('Baseline stanley: k (1/s)', 0.0, 100.0)
    stanley_softening: float = param('Baseline stanley: k_soft (m/s)', 0.0, 100.0)
    # mpc.mode excitation (path_tracking_mpc/excitation.py): the scripted manoeuvre of ptmpc excite
    excitation_speeds: tuple = param('Excitation: the constant speeds, one segment each (m/s)', 1.0, 100.0)
    excitation_speed_change_acceleration: float = param(
        'Excitation: acceleration of the ramp to the next speed (m/s^2)', 0.1, 10.0)
    excitation_settle_time: float = param('Excitation: seconds at each speed before its steering events (s)',
                                          0.0, 600.0)
    excitation_lateral_accelerations: tuple = param(
        'Excitation: one 1-2-1 steering event per value, sized for this steady a_y (m/s^2)', 0.0, 30.0)
    excitation_max_steering: float = param('Excitation: largest scripted road-wheel angle (rad)', 0.0, 1.0)
    excitation_hold_time: float = param('Excitation: T of the +A (T), -A (2T), +A (T) event (s)', 0.02, 60.0)
    excitation_rest_time: float = param('Excitation: zero scripted steering after each event (s)', 0.0, 600.0)
    excitation_heading_gain: float = param('Excitation: path keeping, k_psi of -k_psi dpsi (-)', 0.0, 10.0)
    excitation_lateral_gain: float = param('Excitation: path keeping, k of atan(k e / (v + 1)) (1/s)',
                                           0.0, 100.0)
    qp_solver: str = param('QP backend (see qp_solvers.QP_SOLVERS)', choices=('daqp', 'osqp'))
    compiled: bool = param('Compile the per-step prediction and QP fill with numba (else, or without '
                           'numba: numpy, same QP to ~1e-13)')
    daqp_max_iter: int = param('DAQP iter_limit (active-set changes)', 1, 10**6)
    daqp_primal_tol: float = param('DAQP primal_tol', 1e-15, 1.0)
    daqp_dual_tol: float = param('DAQP dual_tol', 1e-15, 1.0)
    osqp_eps_abs: float = param('OSQP eps_abs', 1e-12, 1.0)
    osqp_eps_rel: float = param('OSQP eps_rel', 1e-12, 1.0)
    osqp_max_iter: int = param('OSQP max_iter', 10, 10000000)


#: ``classifier.gate_variable``: none (Fig. 9 as the paper) or a candidate (classifier.CANDIDATE_VARIABLES)
GATE_CHOICES = ("none", "planned_grip_utilization", "grip_utilization", "lateral_acceleration", "speed",
                "preview_curvature", "curvature_rate")
#: ``classifier.gate_law``: how the gate's membership g meets alpha (classifier.gated_alpha): ``and``
#: alpha g (the product t-norm), ``or`` alpha + g - alpha g (the probabilistic sum, a fuzzy OR)
GATE_LAWS = ("and", "or")
#: ``classifier.plan_window``: what planned_grip_utilization reads of the speed profile: ``preview``
#: its peak over s .. s + vx plan_preview_time, ``lap`` its peak over the whole profile (the lap's plan)
PLAN_WINDOWS = ("preview", "lap")


@dataclass(frozen=True)
class ClassifierParams(_Section):
    PREFIX = "classifier"

    buffer_time: float = param('Tb (s): alpha update period', 0.001, 60.0)
    rms_window: float = param('RMS window (s)', 0.001, 60.0)
    yaw_acceleration_limits: tuple = param('L1, L2 (rad/s^2), Table 1', 0.0, BIG, length=2)
    lateral_jerk_limits: tuple = param('L1, L2 (m/s^3), Table 1', 0.0, BIG, length=2)
    velocity_heading_error_limits: tuple = param('L1, L2 (rad), Table 1', 0.0, BIG, length=2)
    velocity_heading_error_rate_limits: tuple = param('L1, L2 (rad/s), Table 1', 0.0, BIG, length=2)
    weights: tuple = param('Weights, Table 1', 0.0, BIG, length=4)
    # Not in the paper: Fig. 8 rises toward transient for all four; -1 inverts one (1 - mu), as a
    # candidate's _direction does, for a classifier calibrated from data (ptmpc calibrate)
    directions: tuple = param('+1 (Fig. 8) or -1 (1 - mu) for each of Table 1\'s four', -1.0, 1.0, length=4)
    transient_threshold: float = param('alpha threshold', 0.0, 1.0)
    hysteresis: float = param(
        'Band around transient_threshold: to transient at >= thr + h/2, back at < thr - h/2; 0: the paper',
        0.0, 1.0)
    measurement_filter_time_constant: float = param(
        'Low-pass of r, a_y, dphi before differencing (s); 0: raw, as the paper', 0.0, 10.0)
    # Not in the paper: candidate variables (classifier.CANDIDATE_VARIABLES), each with L1, L2 as
    # Table 1's, a weight (0: no part in alpha, the paper's classifier exactly) and a direction.
    preview_time: float = param(
        'Preview of preview_curvature and curvature_rate: the path at s + vx * this (s)', 0.0, 10.0)
    lateral_acceleration_limits: tuple = param('L1, L2 of |a_y| (m/s^2); not in the paper', 0.0, BIG,
                                               length=2)
    lateral_acceleration_weight: float = param('Weight of lateral_acceleration in alpha (0: no part)', 0.0,
                                               BIG)
    lateral_acceleration_direction: int = param(
        'lateral_acceleration: +1 a high value -> transient (Fig. 8), -1 inverted (1 - mu)', -1, 1)
    grip_utilization_limits: tuple = param(
        'L1, L2 of sqrt(a_x^2 + a_y^2) / (mu g) (-), mu g of vehicle.*; not in the paper', 0.0, BIG, length=2)
    grip_utilization_weight: float = param('Weight of grip_utilization in alpha (0: no part)', 0.0, BIG)
    grip_utilization_direction: int = param(
        'grip_utilization: +1 a high value -> transient (Fig. 8), -1 inverted (1 - mu)', -1, 1)
    preview_curvature_limits: tuple = param(
        'L1, L2 of |kappa| at s + vx * preview_time (1/m); not in the paper', 0.0, BIG, length=2)
    preview_curvature_weight: float = param('Weight of preview_curvature in alpha (0: no part)', 0.0, BIG)
    preview_curvature_direction: int = param(
        'preview_curvature: +1 a high value -> transient (Fig. 8), -1 inverted (1 - mu)', -1, 1)
    curvature_rate_limits: tuple = param(
        'L1, L2 of |dkappa/ds| vx at s + vx * preview_time (1/(m s)); not in the paper', 0.0, BIG, length=2)
    curvature_rate_weight: float = param('Weight of curvature_rate in alpha (0: no part)', 0.0, BIG)
    curvature_rate_direction: int = param(
        'curvature_rate: +1 a high value -> transient (Fig. 8), -1 inverted (1 - mu)', -1, 1)
    speed_limits: tuple = param('L1, L2 of vx (m/s); not in the paper', 0.0, BIG, length=2)
    speed_weight: float = param('Weight of speed in alpha (0: no part)', 0.0, BIG)
    speed_direction: int = param(
        'speed: +1 a high value -> transient (Fig. 8), -1 inverted (1 - mu)', -1, 1)
    plan_preview_time: float = param(
        'Preview of planned_grip_utilization: the speed profile over s .. s + vx * this (s)', 0.0, 30.0)
    # Not in the paper: lap = one reading per lap, the level calibrate's lap-level gate was derived
    # at (classifier.py, "The gate"); preview = the stretch ahead
    plan_window: str = param('planned_grip_utilization over: preview (s .. s + vx plan_preview_time) or lap '
                             '(the whole speed profile)', choices=PLAN_WINDOWS)
    planned_grip_utilization_limits: tuple = param(
        'L1, L2 of the peak planned v^2 |kappa| / (mu g) ahead (-); not in the paper', 0.0, BIG, length=2)
    planned_grip_utilization_weight: float = param('Weight of planned_grip_utilization in alpha (0: no part)',
                                                   0.0, BIG)
    planned_grip_utilization_direction: int = param(
        'planned_grip_utilization: +1 a high value -> transient (Fig. 8), -1 inverted (1 - mu)', -1, 1)
    # Not in the paper: alpha of Fig. 9 times one variable's membership (a fuzzy AND), so that a
    # condition of the plan can close the switch whatever the weighted mean says (classifier.py)
    gate_variable: str = param('none, or the candidate whose membership meets alpha by gate_law',
                               choices=GATE_CHOICES)
    # Not in the paper: and (alpha x g, the gate can only close the switch) or or (alpha + g -
    # alpha g, the gate can only open it); g the gate's membership (classifier.gated_alpha)
    gate_law: str = param('How the gate membership g meets alpha: and (alpha g) or or (alpha + g - alpha g)',
                          choices=GATE_LAWS)


@dataclass(frozen=True)
class SpeedControllerParams(_Section):
    PREFIX = "speed_controller"

    kp: float = param('Proportional gain (1/s)', 0.0, 1000.0)
    ki: float = param('Integral gain (1/s^2)', 0.0, 1000.0)
    kd: float = param('Derivative gain (-)', 0.0, 1000.0)
    integral_limit: float = param('Anti-windup clamp (m/s)', 0.0, 1000.0)
    acceleration_limits: tuple = param('Command limits (m/s^2)', -100.0, 100.0, length=2)
    feedforward: bool = param('Add a_ref(s)')
    feedforward_preview_time: float = param(
        "Read a_ref at s + v T, T this preview (s): the powertrain's lag", 0.0, 5.0)
    resistance_feedforward: bool = param(
        "Add the drive model's resistance / m (needs speed_profile.drive_limits_enabled)")


@dataclass(frozen=True)
class SpeedProfileParams(_Section):
    PREFIX = "speed_profile"

    drive_limits_enabled: bool = param(
        "Bound the profile's a_x by the powertrain and the driven wheels' friction ellipse")
    friction_utilization: float = param(
        'Share of mu Fz the planner and the speed loop may use at a driven wheel', 0.05, 1.0)
    power_utilization: float = param(
        'Share of vehicle.max_drive_power the planner and the speed loop may use', 0.05, 1.0)


@dataclass(frozen=True)
class ScenarioParams(_Section):
    PREFIX = "scenario"

    name: str = param('Scenario name')
    track_file: str = param('Clothoid table (relative to the config dir or absolute)')
    window: tuple = param('s window [start, end] of the table (end < 0: to the end)', -BIG, BIG, length=2)
    track_sample_spacing: float = param('Sample spacing of the integrated path (m)', 0.01, 10.0)
    point_track_smoothing: float = param('RMS noise of an x-y point track, for its smoothing spline (m)',
                                         0.0, 10.0)
    combined_acceleration_limit: float = param('a_c of (34) (m/s^2)', 0.1, 30.0)
    longitudinal_acceleration_limit: float = param('Drive accel limit (m/s^2)', 0.01, 30.0)
    longitudinal_deceleration_limit: float = param('Brake decel limit (m/s^2)', 0.01, 30.0)
    jerk_limit: float = param('Longitudinal jerk limit (m/s^3)', 0.01, 1000.0)
    max_speed: float = param('v_max (m/s)', 0.5, 150.0)
    speed_scale: float = param('Multiplies the planned U_xd(s) (a_x by its square) and an explicit '
                               'initial_speed', 0.1, 3.0)
    closed: bool = param('The track is a closed circuit (its end meets its start), driven laps times')
    laps: int = param('Laps of a closed circuit (1 for an open path)', 1, 100)
    initial_speed: float = param('Initial speed (m/s), < 0: profile', -1.0, 150.0)
    constant_speed: bool = param('Hold initial_speed instead of the profile')
    initial_lateral_offset: float = param('e0 (m)', -20.0, 20.0)
    initial_heading_offset: float = param('dpsi0 (rad)', -1.0, 1.0)
    duration: float = param('Duration (s), 0: to the end of the track', 0.0, 100000.0)
    abort_lateral_deviation: float = param('Abort beyond this |e| (m)', 0.01, 1000.0)

    @classmethod
    def _build(cls, values: Mapping[str, Any]) -> "ScenarioParams":
        return _replace(_from_section(cls, values, cls.PREFIX), track_file=str(resolve_track_file(values)))


@dataclass(frozen=True)
class IdentifyParams(_Section):
    """``ptmpc identify`` (path_tracking_mpc/studies/identify.py): read by no node, only by the
    offline fit."""

    PREFIX = "identify"

    min_speed: float = param('Samples slower than this are left out of the tire fit (m/s)', 0.1, 100.0)
    linear_region_share: float = param('Stiffness fit without a bend: |a_y| <= this share of mu g', 0.05, 1.0)
    max_longitudinal_acceleration: float = param('Tire fit: samples with |a_x| <= this (m/s^2)', 0.0, 100.0)
    max_dead_time: float = param('Actuator fit: largest dead time searched (s)', 0.0, 2.0)
    max_time_constant: float = param('Actuator fit: largest lag searched (s)', 0.001, 5.0)
    rate_limit_bounds: tuple = param('Actuator fit: rate limits searched, [min, max] (rad/s)', 0.001, 100.0,
                                     length=2)
    grid_points: int = param('Actuator fit: points per axis of the first grid', 3, 100)
    refine_iterations: int = param('Actuator fit: zoomed grids after the first', 0, 50)
    min_rate_limited_time: float = param(
        'The rate limit counts as identified when the fitted actuator was at it this long (s)', 0.0, 600.0)
    max_relative_uncertainty: float = param(
        'A figure is written to the overlay only when its uncertainty / value is at most this', 0.0, 10.0)
    friction_min_utilization: float = param(
        'Friction counts as identified when an axle used this share of its fitted mu Fz', 0.1, 1.0)
    split_block_time: float = param('Split-half check: interleaved blocks of this length (s)', 0.02, 600.0)
    model_misfit_significance: float = param(
        'Warn that the tires are not Fiala when the lack-of-fit test rejects their curve at this level',
        0.0, 0.5)
    signal_filter_time_constant: float = param(
        'Tire fit: zero-phase low-pass of vx, vy, r, a_y, delta alike, before dr/dt (s); 0: raw', 0.0, 10.0)


def _replace(obj, **changes):
    return replace(obj, **changes)


#: prefix -> section dataclass; the schema and the typed parameter object are built from these
SECTIONS: dict[str, type] = {
    "vehicle": VehicleParams, "plant": PlantParams, "mpc": MpcParams, "classifier": ClassifierParams,
    "speed_controller": SpeedControllerParams, "speed_profile": SpeedProfileParams,
    "scenario": ScenarioParams, "identify": IdentifyParams,
}


def _schema() -> dict[str, ParamSpec]:
    out: dict[str, ParamSpec] = {}
    for prefix, cls in SECTIONS.items():
        for f in fields(cls):
            meta = f.metadata
            out[f"{prefix}.{f.name}"] = ParamSpec(
                f"{prefix}.{f.name}", _KINDS[str(f.type)], meta["description"], meta["min"], meta["max"],
                meta["choices"], meta["length"])
    return out


#: every parameter: name -> type, range, description (ROS descriptors too), from the dataclasses
SCHEMA: dict[str, ParamSpec] = _schema()
#: the classifier's [L1, L2] pairs, directions and weights (Table 1's list first), for the cross-checks
_CLASSIFIER_LIMITS = tuple(n for n in SCHEMA if n.startswith("classifier.") and n.endswith("_limits"))
_CLASSIFIER_DIRECTIONS = tuple(n for n in SCHEMA if n.startswith("classifier.") and n.endswith("_direction"))
_CLASSIFIER_WEIGHTS = ("classifier.weights",
                       *(n for n in SCHEMA if n.startswith("classifier.") and n.endswith("_weight")))
# issue 20: the classifier's candidate variables; before them, the paper's four alone: weight 0 (no
# part in alpha), direction +1. Their limits and classifier.preview_time then change nothing; an
# old bag gets them from the shipped config.
ADDED.update({**{n: 0.0 for n in _CLASSIFIER_WEIGHTS[1:]}, **{n: 1 for n in _CLASSIFIER_DIRECTIONS},
              "classifier.directions": [1.0, 1.0, 1.0, 1.0], "classifier.hysteresis": 0.0,
              # 2026-12-20: the plan's grip use and the gate; before, no gate (Fig. 9 as the paper)
              "classifier.gate_variable": "none",
              # 2026-12-21: the gate's law; before it, the gate was the product (a fuzzy AND)
              "classifier.gate_law": "and",
              # 2026-12-21: the plan's window; before it, the plan was read over the preview only
              "classifier.plan_window": "preview",
              # and the switch law: before it, switched switched hard (IV-B)
              "mpc.switch_law": "hard", "mpc.blend_weight_scale": 1.0,
              # 2026-12-21: the weight's rate limit; before it, w stepped (the paper's switch)
              "mpc.switch_weight_rate": 0.0})


class Params(Mapping):
    """One validated, frozen parameter set, built once: a mapping of the ROS parameter names
    (``vehicle.mass``, as the nodes declare them) and the typed sections as attributes
    (``params.vehicle.mass``). ``config_dir`` is where it was read from; a relative
    ``scenario.track_file`` is made absolute against it on construction. A node holds only its
    own prefixes: a section it lacks raises :class:`ConfigError` naming it."""

    __slots__ = ("_values", "_sections", "config_dir")

    def __init__(self, values: Mapping[str, Any], config_dir: Path | str | None = None):
        vals = dict(values)
        vals.pop("_config_dir", None)
        cfg = Path(config_dir) if config_dir else None
        if "scenario.track_file" in vals:
            t = Path(vals["scenario.track_file"])
            if not t.is_absolute():
                vals["scenario.track_file"] = str((cfg or default_config_dir()) / t)
        object.__setattr__(self, "_values", vals)
        object.__setattr__(self, "_sections", {})
        object.__setattr__(self, "config_dir", cfg)

    def __setattr__(self, name, value):
        raise AttributeError("Params is frozen; use with_overrides()")

    def __getitem__(self, name: str) -> Any:
        return self._values[name]

    def __iter__(self):
        return iter(self._values)

    def __len__(self) -> int:
        return len(self._values)

    def __repr__(self) -> str:
        return f"Params({len(self._values)} values, config_dir={str(self.config_dir)!r})"

    def with_overrides(self, overrides: Mapping[str, Any]) -> "Params":
        """A new parameter set with ``overrides`` (validated with the schema) applied."""
        merged = dict(self._values)
        merged.update(validate_params(dict(overrides), "overrides", require_all=False))
        _check_cross(merged)
        return Params(merged, self.config_dir)

    def _section(self, prefix: str):
        cached = self._sections.get(prefix)
        if cached is None:
            cls = SECTIONS[prefix]
            missing = [n for n in (f"{prefix}.{f.name}" for f in fields(cls)) if n not in self._values]
            if missing:
                raise ConfigError("missing parameter(s): " + ", ".join(missing))
            cached = self._sections[prefix] = cls._build(self._values)
        return cached

    vehicle = property(lambda self: self._section("vehicle"), doc="Table 2 and the car's data")
    plant = property(lambda self: self._section("plant"), doc="the simulator (PlantParams)")
    mpc = property(lambda self: self._section("mpc"), doc="the MPC (MpcParams)")
    classifier = property(lambda self: self._section("classifier"), doc="the classifier (ClassifierParams)")
    speed_controller = property(lambda self: self._section("speed_controller"), doc="SpeedControllerParams")
    speed_profile = property(lambda self: self._section("speed_profile"), doc="SpeedProfileParams")
    scenario = property(lambda self: self._section("scenario"), doc="ScenarioParams")
    identify = property(lambda self: self._section("identify"), doc="IdentifyParams (ptmpc identify)")


def as_params(params: Mapping[str, Any]) -> Params:
    """``params`` itself if it is a :class:`Params`, else a Params of the mapping (e.g. a dict
    made with ``{**params, ...}``; relative track files resolve against the shipped config)."""
    return params if isinstance(params, Params) else Params(params)


# --- run identity: what every node of one graph must agree on ------------------------------------

#: prefixes and single names whose values must agree across the nodes of one graph (one car):
#: the scenario, the car and the speed planner (what the path publisher planned with) and the
#: sample time. Node-local ones (plant.*, the controller's mpc.* and classifier.* tuning) may differ.
SHARED_PREFIXES = ("scenario", "vehicle", "speed_profile")
SHARED_NAMES = ("mpc.sample_time",)
#: the track file's content digest, compared instead of its path (two paths, one file agree)
TRACK_DIGEST_KEY = "scenario.track_file sha256"
#: the digest over every shared value a node holds
DIGEST_KEY = "digest"
#: the launch a node belongs to (the node parameter ``run_id``: ``ptmpc launch`` gives each launch a
#: fresh one, :func:`new_run_id`): not a shared parameter of the config (nor in the digest), but
#: compared like one, and first: two runs in one domain differ there whatever their configs
RUN_ID_KEY = "run_id"


def new_run_id() -> str:
    """A fresh run id, ``run-`` and 12 hex digits (text on a ``-p`` command line, never a number)."""
    # uuid only here: run ids are this function's concern alone
    import uuid

    return f"run-{uuid.uuid4().hex[:12]}"


def _identity_text(value: Any) -> str:
    # repr of floats round-trips exactly: two nodes agree on a value iff its text is equal
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_identity_text(v) for v in value) + "]"
    return repr(value) if isinstance(value, float) else str(value)


def run_identity(params: Mapping[str, Any]) -> dict[str, str]:
    """The shared values ``params`` holds (:data:`SHARED_PREFIXES`, :data:`SHARED_NAMES`) as text,
    with the track file replaced by its content digest (:data:`TRACK_DIGEST_KEY`), and
    :data:`DIGEST_KEY`, a sha256 over all of them. A node holds only its own prefixes, so two
    identities are compared on the keys both have (:func:`identity_difference`). Raises
    :class:`ConfigError` when the track file cannot be read."""
    # hashlib only here: the digest is this function's concern alone
    import hashlib

    out = {k: _identity_text(v) for k, v in sorted(params.items())
           if (k.split(".")[0] in SHARED_PREFIXES or k in SHARED_NAMES) and k != "scenario.track_file"}
    if "scenario.track_file" in params:
        path = resolve_track_file(params)
        try:
            out[TRACK_DIGEST_KEY] = hashlib.sha256(path.read_bytes()).hexdigest()
        except OSError as exc:
            raise ConfigError(f"scenario.track_file {str(path)!r}: {exc.strerror or exc}") from exc
    text = "\n".join(f"{k}={v}" for k, v in sorted(out.items()))
    out[DIGEST_KEY] = hashlib.sha256(text.encode()).hexdigest()
    return out


def identity_difference(node: str, identity: Mapping[str, str], ref_node: str,
                        ref_identity: Mapping[str, str]) -> str | None:
    """None when the two identities agree on every key both hold, else the first key (the run id,
    then the scenario name first) that differs, as ``parameter 'scenario.name' differs: plant_simulator
    'aggressive', path_publisher 'normal'``."""
    common = sorted(set(identity) & set(ref_identity) - {DIGEST_KEY},
                    key=lambda k: (k != RUN_ID_KEY, k != "scenario.name", k))
    for key in common:
        if identity[key] == ref_identity[key]:
            continue
        if key == RUN_ID_KEY:
            return (f"another run in this domain: {node} is of {identity[key]}, {ref_node} of "
                    f"{ref_identity[key]}")
        return (f"parameter '{key}' differs: {node} '{identity[key]}', "
                f"{ref_node} '{ref_identity[key]}'")
    return None
