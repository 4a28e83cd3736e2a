"""Declare the :data:`~path_tracking_mpc.config.SCHEMA` parameters on an rclpy node.

Every parameter a node needs (by prefix, see :data:`NODE_PREFIXES`) is declared with a
``ParameterDescriptor`` (description, ``FloatingPointRange``/``IntegerRange`` from the schema's
min/max, ``read_only``). The code carries no defaults: a node starts with the package's shipped
parameter files (:func:`shipped_param_files`: ``config/vehicle.yaml``, ``controller.yaml`` and
``scenarios/normal.yaml``, found through the ament index in an install), so
``ros2 run path_tracking_mpc <node>`` with no arguments just starts; ``--ros-args --params-file
FILE`` (several allowed, later wins; ``/**`` and the node's own section) and ``-p name:=value``
override them. The values are built here from the command line with public rclpy API only
(``declare_parameter(..., ignore_override=True)`` with the validated value). At start a node
refuses, with one message naming the parameter(s) and exit code 2:

* unknown names under our prefixes (``vehicle.``, ``plant.``, ``mpc.``, ``classifier.``,
  ``speed_controller.``, ``speed_profile.``, ``scenario.``) that are not in the schema (rclpy would
  silently ignore an override nobody declares);
* wrong types, non-finite or out-of-range values (checked with the schema's own rules, which also
  accept an integer for a floating-point parameter: ``mass: 1500`` is coerced to 1500.0);
* missing values (a shipped file edited down; :func:`~path_tracking_mpc.config.validate_params`
  with ``require_all``).

Live tuning: the parameters of :data:`TUNABLE` (the MPC weights Q, R, W, the classifier's limits,
weights, directions and threshold, the speed loop's gains) are declared writable; a node owning a
:class:`LiveTuning` takes ``ros2 param set`` for them, checks the value with the schema's range
and the cross-checks (:func:`~path_tracking_mpc.config.validate_params`), refuses with the reason
otherwise, logs the change and hands the new :class:`~path_tracking_mpc.config.Params` to the next
control step. An integer for a floating-point parameter is taken as a float
(``ros2 param set /mpc_controller mpc.weight_lateral 10``). Everything else (horizons, Ts, the
solver, the vehicle, ...) shapes the QP, the timing or the set-up and stays read-only: rclpy
refuses it ("Trying to set a read-only parameter"), and its descriptor says so.

``scenario.track_file`` relative paths resolve against the node parameter ``config_dir``
(default: :func:`~path_tracking_mpc.config.default_config_dir`); absolute paths are used as-is.
"""

from __future__ import annotations

import sys
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from ..config import (
    MOVED,
    SCHEMA,
    ConfigError,
    Params,
    ParamSpec,
    default_config_dir,
    default_param_files,
    read_param_file,
    validate_params,
)
from ..file_guard import load_yaml

OUR_PREFIXES = ("vehicle", "plant", "mpc", "classifier", "speed_controller", "speed_profile", "scenario")

#: the parameters that can be set while a node runs (applied at the next control step)
TUNABLE = frozenset({
    "mpc.weight_heading", "mpc.weight_lateral", "mpc.weight_force_rate", "mpc.weight_slack",
    "classifier.yaw_acceleration_limits", "classifier.lateral_jerk_limits",
    "classifier.velocity_heading_error_limits", "classifier.velocity_heading_error_rate_limits",
    "classifier.weights", "classifier.transient_threshold", "classifier.directions", "classifier.hysteresis",
    # the candidate variables' limits, weights and directions (config.ClassifierParams)
    *(n for n in SCHEMA if n.startswith("classifier.") and n.endswith(("_limits", "_weight", "_direction"))),
    "speed_controller.kp", "speed_controller.ki", "speed_controller.kd",
})
READ_ONLY_NOTE = "read-only while running (shapes the QP, the timing or the set-up): set it at start"

#: what each node may change while running (:class:`LiveTuning`)
NODE_TUNABLE: dict[str, frozenset[str]] = {
    "plant_simulator": frozenset(),
    "path_publisher": frozenset(),
    "condition_classifier": frozenset(n for n in TUNABLE if n.startswith("classifier.")),
    "mpc_controller": TUNABLE,
}

#: prefixes each node declares, plus single extra names
NODE_PREFIXES: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "plant_simulator": (("vehicle", "plant", "scenario", "speed_profile"), ("mpc.sample_time",)),
    "path_publisher": (("scenario", "vehicle", "speed_profile"), ()),
    # mu g of the car for classifier variable grip_utilization
    "condition_classifier": (("classifier", "mpc"), ("vehicle.friction_coefficient", "vehicle.gravity")),
    "mpc_controller": (("vehicle", "mpc", "speed_controller", "classifier", "speed_profile"), ()),
}


def _ptype(spec: ParamSpec):
    # ROS on use: bags and their analysis load this module without rclpy
    from rclpy.parameter import Parameter

    return {"float": Parameter.Type.DOUBLE, "int": Parameter.Type.INTEGER, "bool": Parameter.Type.BOOL,
            "str": Parameter.Type.STRING, "float_list": Parameter.Type.DOUBLE_ARRAY}[spec.kind]




def descriptor_for(spec: ParamSpec, tunable: bool = False):
    """ParameterDescriptor of a schema entry (with its range; read-only unless ``tunable``)."""
    # ROS on use: bags and their analysis load this module without rclpy
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

    d = ParameterDescriptor(description=spec.description, read_only=not tunable)
    d.type = _ptype(spec).value
    if spec.kind == "float" and spec.min is not None and spec.max is not None:
        d.floating_point_range = [FloatingPointRange(from_value=float(spec.min), to_value=float(spec.max),
                                                     step=0.0)]
    elif spec.kind == "int" and spec.min is not None and spec.max is not None:
        d.integer_range = [IntegerRange(from_value=int(spec.min), to_value=int(spec.max), step=1)]
    constraints = []
    if spec.choices:
        constraints.append("one of: " + ", ".join(spec.choices))
    if spec.kind == "float_list":
        if spec.length:
            constraints.append(f"{spec.length} numbers")
        if spec.min is not None:
            constraints.append(f"each in [{spec.min:g}, {spec.max:g}]")
    constraints.append("settable while running, applied at the next control step" if tunable
                       else READ_ONLY_NOTE)
    d.additional_constraints = "; ".join(constraints)
    return d


class LiveTuning:
    """``ros2 param set`` for the :data:`TUNABLE` parameters of a node (module docstring).

    ``params`` is the node's validated :class:`~path_tracking_mpc.config.Params`. An accepted
    change is logged and kept; :meth:`take` returns the new Params once (None when nothing
    changed), for the node to apply at its next step. ``params`` is always the latest accepted set.
    """

    def __init__(self, node, params: Params, names: Iterable[str]):
        self.node = node
        self.params = params
        self.names = frozenset(n for n in names if n in TUNABLE and n in params)
        self.changes = 0
        self._pending: dict[str, Any] = {}
        node.add_pre_set_parameters_callback(self._coerce)
        node.add_on_set_parameters_callback(self._check)

    def _coerce(self, parameters):
        """An integer (or integer list) for a floating-point parameter becomes a float."""
        # ROS on use: bags and their analysis load this module without rclpy
        from rclpy.parameter import Parameter

        out = []
        for p in parameters:
            spec = SCHEMA.get(p.name)
            if spec is not None and p.name in self.names:
                if spec.kind == "float" and p.type_ == Parameter.Type.INTEGER:
                    p = Parameter(p.name, Parameter.Type.DOUBLE, float(p.value))
                elif spec.kind == "float_list" and p.type_ == Parameter.Type.INTEGER_ARRAY:
                    p = Parameter(p.name, Parameter.Type.DOUBLE_ARRAY, [float(v) for v in p.value])
            out.append(p)
        return out

    def _check(self, parameters):
        # ROS on use: bags and their analysis load this module without rclpy
        from rcl_interfaces.msg import SetParametersResult

        ours = {p.name: _plain(p.value) for p in parameters if p.name in SCHEMA}
        if not ours:
            return SetParametersResult(successful=True)
        refused = sorted(n for n in ours if n not in self.names)
        if refused:  # read-only ones never get here (rclpy refuses them first)
            return SetParametersResult(successful=False, reason=", ".join(refused) + f": {READ_ONLY_NOTE}")
        try:
            new = self.params.with_overrides(ours)
        except ConfigError as exc:
            reason = str(exc).replace(" (in overrides)", "")
            self.node.get_logger().warning(f"refused live tuning: {reason}")
            return SetParametersResult(successful=False, reason=reason)
        for name, value in ours.items():
            self.node.get_logger().info(f"live tuning: {name} {self.params[name]!r} -> {new[name]!r} "
                                        "(applies at the next control step)")
        self.params = new
        self._pending.update(ours)
        self.changes += len(ours)
        return SetParametersResult(successful=True)

    def take(self) -> Params | None:
        """The latest accepted Params if something changed since the last call, else None."""
        if not self._pending:
            return None
        self._pending = {}
        return self.params


# --- the node's parameter values, built from its command line (public rclpy API only) ---------

_PROCESS_ARGS: list[str] | None = None


def set_process_args(args: list[str] | None) -> None:
    """The argv ``run_node`` gave ``rclpy.init`` (None: ``sys.argv``); read by the nodes."""
    global _PROCESS_ARGS
    _PROCESS_ARGS = list(args) if args is not None else None


def ros_parameter_args(argv: Iterable[str]) -> tuple[list[Path], list[tuple[str | None, str, Any]]]:
    """``--params-file FILE`` and ``-p [node:]name:=value`` of every ``--ros-args`` block of argv,
    in order. Values are YAML, as ROS parses them (``1500`` an integer, ``[1, 2]`` a list)."""
    files: list[Path] = []
    assigns: list[tuple[str | None, str, Any]] = []
    tokens = list(argv)
    i, in_ros = 0, False
    while i < len(tokens):
        t = tokens[i]
        if t == "--ros-args":
            in_ros = True
        elif t == "--":
            in_ros = False
        elif in_ros and t == "--params-file" and i + 1 < len(tokens):
            files.append(Path(tokens[i + 1]))
            i += 1
        elif in_ros and t in ("-p", "--param") and i + 1 < len(tokens):
            item = tokens[i + 1]
            i += 1
            if ":=" not in item:
                raise ConfigError(f"bad parameter argument '{item}' (expected name:=value)")
            key, text = item.split(":=", 1)
            node, _, name = key.rpartition(":")
            try:  # no YAML alias expanded (rcl refuses them in values too)
                value = load_yaml(text, f"parameter '{name}'") if text != "" else ""
            except ConfigError as exc:
                raise ConfigError(f"parameter '{name}': cannot parse value {text!r}: {exc}") from exc
            assigns.append((node or None, name, value))
        i += 1
    return files, assigns


def shipped_param_files() -> list[Path]:
    """The package's own configuration, the values a node starts with when nothing overrides
    them: ``vehicle.yaml``, ``controller.yaml`` and ``scenarios/normal.yaml`` of
    :func:`~path_tracking_mpc.config.default_config_dir` (the source tree in a venv, the ament
    share directory ``share/path_tracking_mpc/config`` in a colcon install)."""
    return default_param_files("normal")


def node_parameter_values(node_name: str, argv: Iterable[str] | None = None) -> dict[str, Any]:
    """Every parameter value of node ``node_name``: the shipped files, then each ``--params-file``
    (its ``/**`` and ``node_name`` sections), then each ``-p`` (later wins). Raw, not validated."""
    files, assigns = ros_parameter_args(sys.argv if argv is None else argv)
    values: dict[str, Any] = {}
    for f in [*shipped_param_files(), *files]:
        values.update(read_param_file(f, node_name))
    for node, name, value in assigns:
        if node is None or node.lstrip("/") == node_name:
            values[name] = value
    return values


def _process_values(node) -> dict[str, Any]:
    return node_parameter_values(node.get_name(), _PROCESS_ARGS)


def unknown_parameters(names: Iterable[str]) -> list[str]:
    """Names under our prefixes that the schema does not know."""
    return sorted(n for n in names if n.split(".")[0] in OUR_PREFIXES and n not in SCHEMA)


def _plain(value: Any) -> Any:
    if isinstance(value, (str, bool, int, float)) or value is None:
        return value
    return list(value)  # array.array / list


def declare_core_parameters(node, prefixes: Iterable[str], extra: Iterable[str] = (),
                            tunable: Iterable[str] = ()) -> Params:
    """Declare the schema parameters of ``prefixes`` (+ ``extra`` names) on ``node``, check them and
    return them as one :class:`~path_tracking_mpc.config.Params` (with its ``config_dir``).
    The ``tunable`` names (a subset of :data:`TUNABLE`, for a :class:`LiveTuning`) are declared
    writable, every other one read-only. Raises :class:`ConfigError`."""
    tunable = frozenset(tunable) & TUNABLE
    prefixes = tuple(prefixes)
    extra = tuple(extra)
    source = f"ROS parameters of node '{node.get_name()}'"
    given = _process_values(node)
    unknown = unknown_parameters(given)
    if unknown:
        moved = [f"'{n}' is now '{MOVED[n]}'" for n in unknown if n in MOVED]
        raise ConfigError("unknown parameter(s) " + ", ".join(f"'{n}'" for n in unknown)
                          + f" ({source}; not in path_tracking_mpc.config.SCHEMA"
                          + ("; " + ", ".join(moved) if moved else "") + ")")
    names = [n for n in SCHEMA if n.split(".")[0] in prefixes or n in extra]
    values = {n: given[n] for n in names if n in given}
    # type / range / finite with the schema's wording; integers for doubles become floats
    values = validate_params(values, source, require_all=False)
    for name in names:
        if name not in values:
            continue
        try:
            # our validated value, not rclpy's raw override (an int for a double would fail)
            node.declare_parameter(name, values[name], descriptor_for(SCHEMA[name], name in tunable),
                                   ignore_override=True)
        except Exception as exc:
            raise ConfigError(f"parameter '{name}' ({source}): {exc}") from exc
    out = validate_params(values, source, require_all=True, prefixes=prefixes)
    missing = [n for n in extra if n not in out]
    if missing:
        raise ConfigError("missing parameter(s): " + ", ".join(missing) + f" ({source})")
    if "scenario" in prefixes:
        try:
            default_dir = str(default_config_dir())
        except ConfigError:
            default_dir = ""
        node.declare_parameter("config_dir", default_dir, _local_descriptor(
            "Directory relative scenario.track_file paths resolve against", read_only=True))
        cfg = str(node.get_parameter("config_dir").value or default_dir)
        if not cfg:
            raise ConfigError("parameter 'config_dir' is empty and no default config directory exists")
        return Params(out, cfg)
    return Params(out)


def _local_descriptor(description: str, read_only: bool = False, lo=None, hi=None):
    # ROS on use: bags and their analysis load this module without rclpy
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

    d = ParameterDescriptor(description=description, read_only=read_only)
    if isinstance(lo, float) or isinstance(hi, float):
        d.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(hi), step=0.0)]
    elif isinstance(lo, int) and isinstance(hi, int):
        d.integer_range = [IntegerRange(from_value=lo, to_value=hi, step=1)]
    return d


def declare_local(node, name: str, default: Any, description: str, lo=None, hi=None,
                  read_only: bool = True) -> Any:
    """Declare a node-local parameter with a default (lockstep, autostart, ...) and return its value.
    Bad types or ranges raise :class:`ConfigError` naming the parameter."""
    value = _process_values(node).get(name, default)
    if isinstance(default, float) and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    try:
        node.declare_parameter(name, value, _local_descriptor(description, read_only, lo, hi),
                               ignore_override=True)
        return node.get_parameter(name).value
    except Exception as exc:
        raise ConfigError(f"parameter '{name}' of node '{node.get_name()}': {exc}") from exc
