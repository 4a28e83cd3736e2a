"""Declare the :data:`~path_tracking_mpc.config.SCHEMA` parameters on an rclpy node.

Every parameter a node needs (by prefix, see :data:`NODE_PREFIXES`) is declared with a
``ParameterDescriptor`` (description, ``FloatingPointRange``/``IntegerRange`` from the schema's
min/max, ``read_only``) and WITHOUT a default: values come from ``--ros-args --params-file FILE``
(several files allowed, later wins) or ``-p name:=value``. At start a node refuses, with one
message naming the parameter(s):

* unknown names under our prefixes (``vehicle.``, ``plant.``, ``mpc.``, ``classifier.``,
  ``speed_controller.``, ``speed_profile.``, ``scenario.``) that are not in the schema - rclpy
  silently ignores overrides nobody declares, so the node's parameter overrides are inspected;
* wrong types, non-finite or out-of-range values (checked with the schema's own rules, which also
  accept an integer for a floating-point parameter: ``mass: 1500`` is coerced to 1500.0);
* missing values (:func:`~path_tracking_mpc.config.validate_params` with ``require_all``).

``scenario.track_file`` relative paths resolve against the node parameter ``config_dir``
(default: :func:`~path_tracking_mpc.config.default_config_dir`); absolute paths are used as-is.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from .config import SCHEMA, ConfigError, ParamSpec, default_config_dir, validate_params

OUR_PREFIXES = ("vehicle", "plant", "mpc", "classifier", "speed_controller", "speed_profile", "scenario")

#: prefixes each node declares, plus single extra names
NODE_PREFIXES: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "plant_simulator": (("vehicle", "plant", "scenario", "speed_profile"), ("mpc.sample_time",)),
    "path_publisher": (("scenario", "vehicle", "speed_profile"), ()),
    "condition_classifier": (("classifier", "mpc"), ()),
    "mpc_controller": (("vehicle", "mpc", "speed_controller", "classifier", "speed_profile"), ()),
}


def _ptype(spec: ParamSpec):
    from rclpy.parameter import Parameter

    return {"float": Parameter.Type.DOUBLE, "int": Parameter.Type.INTEGER, "bool": Parameter.Type.BOOL,
            "str": Parameter.Type.STRING, "float_list": Parameter.Type.DOUBLE_ARRAY}[spec.kind]


def descriptor_for(spec: ParamSpec):
    """ParameterDescriptor of a schema entry (read-only, with its range)."""
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

    d = ParameterDescriptor(description=spec.description, read_only=True)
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
    d.additional_constraints = "; ".join(constraints)
    return d


def parameter_overrides(node) -> dict[str, Any]:
    """``name -> rclpy Parameter`` the node got from ``--params-file`` / ``-p`` (rclpy keeps them in
    ``Node._parameter_overrides``; there is no public accessor)."""
    return getattr(node, "_parameter_overrides", {}) or {}


def unknown_parameters(names: Iterable[str]) -> list[str]:
    """Names under our prefixes that the schema does not know."""
    return sorted(n for n in names if n.split(".")[0] in OUR_PREFIXES and n not in SCHEMA)


def _coerce_override(node, name: str, spec: ParamSpec, param) -> None:
    """Integer values for floating-point parameters become doubles (the YAML ``1500`` case)."""
    from rclpy.parameter import Parameter

    t = param.type_
    if spec.kind == "float" and t == Parameter.Type.INTEGER:
        node._parameter_overrides[name] = Parameter(name, Parameter.Type.DOUBLE, float(param.value))
    elif spec.kind == "float_list" and t == Parameter.Type.INTEGER_ARRAY:
        node._parameter_overrides[name] = Parameter(name, Parameter.Type.DOUBLE_ARRAY,
                                                    [float(v) for v in param.value])


def _plain(value: Any) -> Any:
    if isinstance(value, (str, bool, int, float)) or value is None:
        return value
    return list(value)  # array.array / list


def declare_core_parameters(node, prefixes: Iterable[str], extra: Iterable[str] = ()) -> dict[str, Any]:
    """Declare the schema parameters of ``prefixes`` (+ ``extra`` names) on ``node``, check them and
    return the validated flat dict (with ``_config_dir``). Raises :class:`ConfigError`."""
    from rclpy.exceptions import ParameterUninitializedException
    from rclpy.parameter import Parameter

    prefixes = tuple(prefixes)
    extra = tuple(extra)
    source = f"ROS parameters of node '{node.get_name()}'"
    overrides = parameter_overrides(node)
    unknown = unknown_parameters(overrides)
    if unknown:
        raise ConfigError("unknown parameter(s) " + ", ".join(f"'{n}'" for n in unknown)
                          + f" ({source}; not in path_tracking_mpc.config.SCHEMA)")
    names = [n for n in SCHEMA if n.split(".")[0] in prefixes or n in extra]
    for name in names:
        spec = SCHEMA[name]
        if name in overrides:
            p = overrides[name]
            if p.type_ == Parameter.Type.NOT_SET:
                raise ConfigError(f"parameter '{name}' ({source}): no value")
            spec.validate(_plain(p.value), source)  # type / range / finite, schema wording
            _coerce_override(node, name, spec, p)
    values: dict[str, Any] = {}
    for name in names:
        spec = SCHEMA[name]
        try:
            node.declare_parameter(name, _ptype(spec), descriptor_for(spec))
        except Exception as exc:
            raise ConfigError(f"parameter '{name}' ({source}): {exc}") from exc
        try:
            v = node.get_parameter(name).value
        except ParameterUninitializedException:
            continue
        if v is not None:
            values[name] = _plain(v)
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
        out["_config_dir"] = cfg
    return out


def _local_descriptor(description: str, read_only: bool = False, lo=None, hi=None):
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
    from rclpy.parameter import Parameter

    ov = parameter_overrides(node).get(name)
    if isinstance(default, float) and ov is not None and ov.type_ == Parameter.Type.INTEGER:
        node._parameter_overrides[name] = Parameter(name, Parameter.Type.DOUBLE, float(ov.value))
    try:
        node.declare_parameter(name, default, _local_descriptor(description, read_only, lo, hi))
        return node.get_parameter(name).value
    except Exception as exc:
        raise ConfigError(f"parameter '{name}' of node '{node.get_name()}': {exc}") from exc
