"""Parameters: one schema, read from ROS 2 parameter files by nodes and experiments alike.

The files in ``config/`` are ROS 2 parameter files (``/**: ros__parameters: {...}``). Nested
mappings flatten to dotted names (``vehicle.mass``), exactly the names the rclpy nodes declare.
Every parameter must be present in the files: the code carries no defaults, so the YAML is the
one source of truth. Unknown names, wrong types and out-of-range values raise
:class:`ConfigError` naming the parameter and the file.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Iterable, Mapping

import yaml

PACKAGE_NAME = "path_tracking_mpc"


class ConfigError(ValueError):
    """A parameter file or value is invalid; the message names the key and the file."""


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


def _specs(*specs: ParamSpec) -> dict[str, ParamSpec]:
    return {s.name: s for s in specs}


F, N, B, S, L = "float", "int", "bool", "str", "float_list"
BIG = 1.0e9

SCHEMA: dict[str, ParamSpec] = _specs(
    # --- vehicle: the controller's model (Table 2) ---------------------------------------
    ParamSpec("vehicle.mass", F, "Vehicle mass m (kg), Table 2", 1.0, BIG),
    ParamSpec("vehicle.yaw_inertia", F, "Yaw inertia Izz (kg m^2), Table 2", 1.0, BIG),
    ParamSpec("vehicle.cg_to_front_axle", F, "a: CG to front axle (m), Table 2", 0.05, 10.0),
    ParamSpec("vehicle.cg_to_rear_axle", F, "b: CG to rear axle (m), Table 2", 0.05, 10.0),
    ParamSpec("vehicle.front_cornering_stiffness", F, "C_alpha_f (N/rad), Table 2", 1.0, BIG),
    ParamSpec("vehicle.rear_cornering_stiffness", F, "C_alpha_r (N/rad), Table 2", 1.0, BIG),
    ParamSpec("vehicle.friction_coefficient", F, "Tire-road friction mu, Table 2", 0.05, 3.0),
    ParamSpec("vehicle.gravity", F, "Gravity g (m/s^2)", 1.0, 20.0),
    ParamSpec("vehicle.cornering_stiffness_convention", S,
              "Whether Table 2 stiffness is per tire or per axle", choices=("per_tire", "per_axle")),
    # --- plant: simulator only ------------------------------------------------------------
    ParamSpec("plant.model", S, "Plant model", choices=("double_track", "bicycle")),
    ParamSpec("plant.integration_step", F, "RK4 step (s)", 1e-5, 0.02),
    ParamSpec("plant.cg_height", F, "CG height (m)", 0.0, 3.0),
    ParamSpec("plant.track_width_front", F, "Front track width (m)", 0.3, 5.0),
    ParamSpec("plant.track_width_rear", F, "Rear track width (m)", 0.3, 5.0),
    ParamSpec("plant.roll_stiffness_front_share", F, "Front share of roll stiffness", 0.0, 1.0),
    ParamSpec("plant.load_transfer_time_constant", F, "Lag of the load transfer (s)", 1e-3, 5.0),
    ParamSpec("plant.stiffness_load_peak", F, "Fz/Fz_static where cornering stiffness peaks", 1.0, 10.0),
    ParamSpec("plant.steering_time_constant", F, "Steering actuator lag (s)", 0.0, 2.0),
    ParamSpec("plant.steering_rate_limit", F, "Steering rate limit (rad/s)", 1e-3, 100.0),
    ParamSpec("plant.steering_angle_limit", F, "Steering angle limit (rad)", 1e-3, 1.5),
    ParamSpec("plant.steering_dead_time", F, "Steering dead time (s)", 0.0, 1.0),
    ParamSpec("plant.drive_time_constant", F, "Drive/brake force lag (s)", 0.0, 5.0),
    ParamSpec("plant.max_drive_power", F, "Max drive power (W)", 1.0, BIG),
    ParamSpec("plant.max_brake_deceleration", F, "Brake capability (m/s^2)", 0.1, 50.0),
    ParamSpec("plant.drive_front_share", F, "Front share of drive force", 0.0, 1.0),
    ParamSpec("plant.brake_front_share", F, "Front share of brake force", 0.0, 1.0),
    ParamSpec("plant.drag_area", F, "Cd*A (m^2)", 0.0, 20.0),
    ParamSpec("plant.air_density", F, "Air density (kg/m^3)", 0.0, 5.0),
    ParamSpec("plant.rolling_resistance", F, "Rolling resistance coefficient", 0.0, 0.5),
    ParamSpec("plant.wheel_radius", F, "Wheel radius (m)", 0.05, 3.0),
    ParamSpec("plant.noise_enabled", B, "Enable seeded Gaussian sensor noise"),
    ParamSpec("plant.noise_seed", N, "Seed of the sensor noise", 0, 2**31 - 1),
    ParamSpec("plant.noise_position_std", F, "Position noise std (m)", 0.0, 10.0),
    ParamSpec("plant.noise_yaw_std", F, "Yaw noise std (rad)", 0.0, 1.0),
    ParamSpec("plant.noise_velocity_std", F, "Velocity noise std (m/s)", 0.0, 10.0),
    ParamSpec("plant.noise_yaw_rate_std", F, "Yaw rate noise std (rad/s)", 0.0, 1.0),
    ParamSpec("plant.noise_acceleration_std", F, "Acceleration noise std (m/s^2)", 0.0, 10.0),
    # --- mpc --------------------------------------------------------------------------------
    ParamSpec("mpc.mode", S, "Tracking error", choices=("original", "beta", "beta_ss", "switched")),
    ParamSpec("mpc.sample_time", F, "Ts (s), (31)", 1e-3, 1.0),
    ParamSpec("mpc.control_horizon", N, "Nc, (31)", 1, 200),
    ParamSpec("mpc.prediction_horizon", N, "Np, (31)", 1, 500),
    ParamSpec("mpc.weight_heading", F, "Q[0,0], (31)", 0.0, BIG),
    ParamSpec("mpc.weight_lateral", F, "Q[1,1], (31)", 0.0, BIG),
    ParamSpec("mpc.weight_force_rate", F, "R, (31)", 1e-9, BIG),
    ParamSpec("mpc.weight_slack", L, "W, (31)", 0.0, BIG, length=4),
    ParamSpec("mpc.force_unit", F, "N per QP force unit", 1e-3, 1e6),
    ParamSpec("mpc.steering_rate_limit", F, "Planned steering rate limit (rad/s)", 1e-3, 100.0),
    ParamSpec("mpc.front_force_limit_factor", F, "F_yf,max as a share of mu Fz_f", 0.05, 2.0),
    ParamSpec("mpc.envelope_enabled", B, "Use the stability envelope (26)"),
    ParamSpec("mpc.envelope_horizon", N, "Steps constrained by (26)", 1, 500),
    ParamSpec("mpc.slack_quadratic_weight", F, "Quadratic slack weight", 0.0, BIG),
    ParamSpec("mpc.linearization_slip_epsilon", F, "Tangent fallback of (8) (rad)", 1e-12, 0.1),
    ParamSpec("mpc.beta_ss_source", S, "Reading of beta_ss in (13) for y3 (see mpc.BETA_SS_SOURCES)",
              choices=("step", "curvature_preview", "profile_preview", "measured_lateral_acceleration")),
    ParamSpec("mpc.input_delay", F, "Actuator delay compensated by state prediction (s)", 0.0, 1.0),
    ParamSpec("mpc.min_speed", F, "Lowest Ux used in (16) (m/s)", 0.1, 50.0),
    ParamSpec("mpc.qp_solver", S, "QP backend (see qp_solvers.QP_SOLVERS)", choices=("daqp", "osqp")),
    ParamSpec("mpc.daqp_max_iter", N, "DAQP iter_limit (active-set changes)", 1, 10**6),
    ParamSpec("mpc.daqp_primal_tol", F, "DAQP primal_tol", 1e-15, 1.0),
    ParamSpec("mpc.daqp_dual_tol", F, "DAQP dual_tol", 1e-15, 1.0),
    ParamSpec("mpc.osqp_eps_abs", F, "OSQP eps_abs", 1e-12, 1.0),
    ParamSpec("mpc.osqp_eps_rel", F, "OSQP eps_rel", 1e-12, 1.0),
    ParamSpec("mpc.osqp_max_iter", N, "OSQP max_iter", 10, 10**7),
    # --- classifier ---------------------------------------------------------------------------
    ParamSpec("classifier.buffer_time", F, "Tb (s): alpha update period", 1e-3, 60.0),
    ParamSpec("classifier.rms_window", F, "RMS window (s)", 1e-3, 60.0),
    ParamSpec("classifier.yaw_acceleration_limits", L, "L1, L2 (rad/s^2), Table 1", 0.0, BIG, length=2),
    ParamSpec("classifier.lateral_jerk_limits", L, "L1, L2 (m/s^3), Table 1", 0.0, BIG, length=2),
    ParamSpec("classifier.velocity_heading_error_limits", L, "L1, L2 (rad), Table 1", 0.0, BIG, length=2),
    ParamSpec("classifier.velocity_heading_error_rate_limits", L, "L1, L2 (rad/s), Table 1", 0.0, BIG,
              length=2),
    ParamSpec("classifier.weights", L, "Weights, Table 1", 0.0, BIG, length=4),
    ParamSpec("classifier.transient_threshold", F, "alpha threshold", 0.0, 1.0),
    ParamSpec("classifier.measurement_filter_time_constant", F,
              "Low-pass of r, a_y, dphi before differencing (s); 0: raw, as the paper", 0.0, 10.0),
    # --- speed controller -----------------------------------------------------------------------
    ParamSpec("speed_controller.kp", F, "Proportional gain (1/s)", 0.0, 1e3),
    ParamSpec("speed_controller.ki", F, "Integral gain (1/s^2)", 0.0, 1e3),
    ParamSpec("speed_controller.kd", F, "Derivative gain (-)", 0.0, 1e3),
    ParamSpec("speed_controller.integral_limit", F, "Anti-windup clamp (m/s)", 0.0, 1e3),
    ParamSpec("speed_controller.acceleration_limits", L, "Command limits (m/s^2)", -100.0, 100.0, length=2),
    ParamSpec("speed_controller.feedforward", B, "Add a_ref(s)"),
    # --- scenario -------------------------------------------------------------------------------
    ParamSpec("scenario.name", S, "Scenario name"),
    ParamSpec("scenario.track_file", S, "Clothoid table (relative to the config dir or absolute)"),
    ParamSpec("scenario.window", L, "s window [start, end] of the table (end < 0: to the end)",
              -BIG, BIG, length=2),
    ParamSpec("scenario.track_sample_spacing", F, "Sample spacing of the integrated path (m)", 0.01, 10.0),
    ParamSpec("scenario.combined_acceleration_limit", F, "a_c of (34) (m/s^2)", 0.1, 30.0),
    ParamSpec("scenario.longitudinal_acceleration_limit", F, "Drive accel limit (m/s^2)", 0.01, 30.0),
    ParamSpec("scenario.longitudinal_deceleration_limit", F, "Brake decel limit (m/s^2)", 0.01, 30.0),
    ParamSpec("scenario.jerk_limit", F, "Longitudinal jerk limit (m/s^3)", 0.01, 1000.0),
    ParamSpec("scenario.max_speed", F, "v_max (m/s)", 0.5, 150.0),
    ParamSpec("scenario.initial_speed", F, "Initial speed (m/s), < 0: profile", -1.0, 150.0),
    ParamSpec("scenario.constant_speed", B, "Hold initial_speed instead of the profile"),
    ParamSpec("scenario.initial_lateral_offset", F, "e0 (m)", -20.0, 20.0),
    ParamSpec("scenario.initial_heading_offset", F, "dpsi0 (rad)", -1.0, 1.0),
    ParamSpec("scenario.duration", F, "Duration (s), 0: to the end of the track", 0.0, 1e5),
    ParamSpec("scenario.abort_lateral_deviation", F, "Abort beyond this |e| (m)", 0.01, 1e3),
)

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
        from ament_index_python.packages import get_package_share_directory

        return Path(get_package_share_directory(PACKAGE_NAME)) / "config"
    except Exception:  # noqa: BLE001 - fall through to the error below
        pass
    share = Path(os.sys.prefix) / "share" / PACKAGE_NAME / "config"
    if share.is_dir():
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


def read_param_file(path: Path | str) -> dict[str, Any]:
    """Flattened ``ros__parameters`` of every node section of a ROS 2 parameter file."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(f"cannot read parameter file {path}: {exc.strerror}") from exc
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = f" line {mark.line + 1}" if mark is not None else ""
        raise ConfigError(f"{path}{line}: invalid YAML: {exc}") from exc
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
        _flatten("", params, out, str(path))
    return out


def validate_params(raw: Mapping[str, Any], source: str = "", require_all: bool = True,
                    prefixes: Iterable[str] | None = None) -> dict[str, Any]:
    """Check names, types and ranges against :data:`SCHEMA`; return validated values."""
    out: dict[str, Any] = {}
    for name, value in raw.items():
        spec = SCHEMA.get(name)
        if spec is None:
            raise ConfigError(f"unknown parameter '{name}'" + (f" (in {source})" if source else ""))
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
    for key in ("yaw_acceleration_limits", "lateral_jerk_limits", "velocity_heading_error_limits",
                "velocity_heading_error_rate_limits"):
        name = f"classifier.{key}"
        if name in p:
            need(p[name][0] < p[name][1], f"parameter '{name}' needs L1 < L2, got {p[name]}")
    if "classifier.weights" in p:
        need(sum(p["classifier.weights"]) > 0.0, "parameter 'classifier.weights' must not sum to 0")
    if "speed_controller.acceleration_limits" in p:
        lo, hi = p["speed_controller.acceleration_limits"]
        need(lo < 0.0 < hi, "parameter 'speed_controller.acceleration_limits' needs lo < 0 < hi")


def load_params(files: Iterable[Path | str], overrides: Mapping[str, Any] | None = None,
                require_all: bool = True) -> dict[str, Any]:
    """Merge parameter files (later wins), apply overrides, validate. Adds ``_config_dir``."""
    files = [Path(f) for f in files]
    merged: dict[str, Any] = {}
    for f in files:
        raw = read_param_file(f)
        merged.update(validate_params(raw, str(f), require_all=False))
    if overrides:
        merged.update(validate_params(dict(overrides), "overrides", require_all=False))
    out = validate_params(merged, ", ".join(str(f) for f in files), require_all=require_all)
    out["_config_dir"] = str(files[0].parent) if files else str(default_config_dir())
    return out


def load_scenario_params(scenario: str = "normal", overrides: Mapping[str, Any] | None = None,
                         config_dir: Path | None = None) -> dict[str, Any]:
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
    """Absolute path of ``scenario.track_file`` (relative paths are to the config dir)."""
    p = Path(params["scenario.track_file"])
    if not p.is_absolute():
        p = Path(params.get("_config_dir", default_config_dir())) / p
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


def _from_section(cls, params: Mapping[str, Any], prefix: str):
    sec = section(params, prefix)
    names = [f.name for f in fields(cls)]
    return cls(**{n: sec[n] for n in names if n in sec})


@dataclass(frozen=True)
class VehicleParams:
    """Table 2 plus g; stiffness given per tire after the convention is applied."""

    mass: float
    yaw_inertia: float
    cg_to_front_axle: float
    cg_to_rear_axle: float
    front_cornering_stiffness: float
    rear_cornering_stiffness: float
    friction_coefficient: float
    gravity: float
    cornering_stiffness_convention: str = "per_tire"

    @classmethod
    def from_params(cls, params: Mapping[str, Any]) -> "VehicleParams":
        return _from_section(cls, params, "vehicle")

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
class PlantParams:
    model: str
    integration_step: float
    cg_height: float
    track_width_front: float
    track_width_rear: float
    roll_stiffness_front_share: float
    load_transfer_time_constant: float
    stiffness_load_peak: float
    steering_time_constant: float
    steering_rate_limit: float
    steering_angle_limit: float
    steering_dead_time: float
    drive_time_constant: float
    max_drive_power: float
    max_brake_deceleration: float
    drive_front_share: float
    brake_front_share: float
    drag_area: float
    air_density: float
    rolling_resistance: float
    wheel_radius: float
    noise_enabled: bool
    noise_seed: int
    noise_position_std: float
    noise_yaw_std: float
    noise_velocity_std: float
    noise_yaw_rate_std: float
    noise_acceleration_std: float

    @classmethod
    def from_params(cls, params: Mapping[str, Any]) -> "PlantParams":
        return _from_section(cls, params, "plant")


@dataclass(frozen=True)
class MpcParams:
    mode: str
    sample_time: float
    control_horizon: int
    prediction_horizon: int
    weight_heading: float
    weight_lateral: float
    weight_force_rate: float
    weight_slack: tuple
    force_unit: float
    steering_rate_limit: float
    front_force_limit_factor: float
    envelope_enabled: bool
    envelope_horizon: int
    slack_quadratic_weight: float
    linearization_slip_epsilon: float
    beta_ss_source: str
    input_delay: float
    min_speed: float
    qp_solver: str
    daqp_max_iter: int
    daqp_primal_tol: float
    daqp_dual_tol: float
    osqp_eps_abs: float
    osqp_eps_rel: float
    osqp_max_iter: int

    @classmethod
    def from_params(cls, params: Mapping[str, Any]) -> "MpcParams":
        p = _from_section(cls, params, "mpc")
        return _replace(p, weight_slack=tuple(p.weight_slack))


@dataclass(frozen=True)
class ClassifierParams:
    buffer_time: float
    rms_window: float
    yaw_acceleration_limits: tuple
    lateral_jerk_limits: tuple
    velocity_heading_error_limits: tuple
    velocity_heading_error_rate_limits: tuple
    weights: tuple
    transient_threshold: float
    measurement_filter_time_constant: float

    @classmethod
    def from_params(cls, params: Mapping[str, Any]) -> "ClassifierParams":
        p = _from_section(cls, params, "classifier")
        return _replace(p, **{f.name: tuple(getattr(p, f.name)) for f in fields(cls)
                              if isinstance(getattr(p, f.name), list)})


@dataclass(frozen=True)
class SpeedControllerParams:
    kp: float
    ki: float
    kd: float
    integral_limit: float
    acceleration_limits: tuple
    feedforward: bool

    @classmethod
    def from_params(cls, params: Mapping[str, Any]) -> "SpeedControllerParams":
        p = _from_section(cls, params, "speed_controller")
        return _replace(p, acceleration_limits=tuple(p.acceleration_limits))


@dataclass(frozen=True)
class ScenarioParams:
    name: str
    track_file: str
    window: tuple
    track_sample_spacing: float
    combined_acceleration_limit: float
    longitudinal_acceleration_limit: float
    longitudinal_deceleration_limit: float
    jerk_limit: float
    max_speed: float
    initial_speed: float
    constant_speed: bool
    initial_lateral_offset: float
    initial_heading_offset: float
    duration: float
    abort_lateral_deviation: float

    @classmethod
    def from_params(cls, params: Mapping[str, Any]) -> "ScenarioParams":
        p = _from_section(cls, params, "scenario")
        return _replace(p, window=tuple(p.window), track_file=str(resolve_track_file(params)))


def _replace(obj, **changes):
    from dataclasses import replace

    return replace(obj, **changes)
