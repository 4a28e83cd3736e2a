"""The reference docs, generated from the code: ``docs/ros_interface.md`` and ``docs/parameters.md``.

Why: the topic table, the matrix layouts and the parameter list used to be written by hand in
docstrings and the README, and drifted (a docstring gave /plant/timing 7 columns while the plant
published 9). Here they are rendered from the one source of each fact - the records of
:mod:`path_tracking_mpc.ros.interface` (:data:`~path_tracking_mpc.ros.interface.TOPICS`, ...) and
:data:`~path_tracking_mpc.config.SCHEMA` (the ``param(...)`` metadata of the ``Params`` sections)
with the values of the shipped ``config/`` - and ``test/test_generated_docs.py`` fails when the
checked-in files differ. ``tools/generate_docs.py`` rewrites them (``--check``: only compare).

Deliberately ROS-free (no rclpy, no nodes, stack or studies): it must run wherever the tests do.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

from .. import config
from ..ros import interface as iface
from ..ros import params as ros_params

REGENERATE = ".venv/bin/python tools/generate_docs.py"


def _banner(source: str) -> str:
    return (f"<!-- Generated from {source} by tools/generate_docs.py: do not edit, change the code "
            f"and run `{REGENERATE}` (test/test_generated_docs.py fails while this file is stale). -->")


# --- Markdown helpers -------------------------------------------------------------------------

def _cell(text: Any) -> str:
    """One table cell, one line: pipes, asterisks (``Cd*A`` is no emphasis) and ``<`` (``<reason>``
    is no HTML tag) escaped."""
    return str(text).replace("|", "\\|").replace("*", "\\*").replace("<", "&lt;").replace("\n", " ")


def _code(text: Any) -> str:
    return f"`{text}`" if str(text) else ""


def _codes(names: Iterable[str]) -> str:
    """Node names as code (:data:`~path_tracking_mpc.ros.interface.EVERY_NODE` is no name)."""
    return ", ".join(n if n == iface.EVERY_NODE else _code(n) for n in names) or "-"


def _table(header: Sequence[str], rows: Iterable[Sequence[str]]) -> list[str]:
    """A GitHub table; cells are taken as Markdown (escape with :func:`_cell` first)."""
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return lines


# --- docs/ros_interface.md --------------------------------------------------------------------

def _qos_cell(q: iface.QosSpec) -> str:
    return f"{q.name} ({q.depth}, {q.reliability}, {q.durability})"


def _shape(t: iface.Topic) -> str:
    return f"({t.rows}, {len(t.columns)})"


def ros_interface_markdown() -> str:
    """The topic, service, QoS, matrix-column and code tables of :mod:`~path_tracking_mpc.ros.interface`."""
    out = ["# ROS 2 interface", "", _banner("path_tracking_mpc/ros/interface.py"), "",
           "Every topic and service of the stack, from the records of `path_tracking_mpc/ros/interface.py` "
           "(`TOPICS`, `SERVICES`, `QOS_SPECS`). Only standard interfaces are used. Every message that "
           "answers a measurement carries that measurement's stamp (sim time): `header.stamp`, or the "
           f"`stamp_ns` column of a one-row matrix. {_codes(iface.ALL_TOPICS_READERS)} subscribe every "
           "topic below as well (they record and forward them); the subscriber column leaves them out.",
           "", "## QoS profiles", "",
           "QoS is written `PROFILE (depth, reliability, durability)`; the history is always keep_last.", ""]
    out += _table(["profile", "depth", "reliability", "durability", "why"],
                  ([_code(q.name), str(q.depth), q.reliability, q.durability, _cell(q.why)]
                   for q in iface.QOS_SPECS))
    out += ["", "## Topics", ""]
    out += _table(["topic", "type", "QoS", "published by", "subscribed by", "frame", "meaning"],
                  ([_code(t.name), _code(t.type), _cell(_qos_cell(t.qos)), _codes(t.publishers),
                    _codes(t.subscribers), _cell(t.frame) or "-",
                    _cell(t.meaning + (f"; {_shape(t)} matrix, columns below" if t.columns else "")
                          + ("; fields below" if t.fields else ""))]
                   for t in iface.TOPICS))
    out += ["", "## Services", ""]
    out += _table(["service", "type", "QoS", "server", "clients", "meaning"],
                  ([_code(s.name), _code(s.type), _cell(_qos_cell(s.qos)), _codes(s.servers),
                    _codes(s.clients), _cell(s.meaning)] for s in iface.SERVICES))
    out += ["", "## Matrix topics", "",
            "std_msgs/msg/Float64MultiArray, row-major: `layout.dim[0]` is `samples` (the row count), "
            "`layout.dim[1].label` the column names joined by commas, which every reader checks "
            "(`ros.codecs.matrix_msg`). `n` rows: one per sample; `1`: one row per message.", ""]
    for t in iface.TOPICS:
        if not t.columns:
            continue
        out += [f"### `{t.name}` {_shape(t)}", "", f"`dim[1].label`: `{t.label}`", ""]
        out += _table(["#", "column", "unit", "meaning"],
                      ([str(i), _code(c.name), _cell(c.unit), _cell(c.meaning)]
                       for i, c in enumerate(t.columns)))
        out.append("")
    out += ["## Typed per-step topics", "",
            "Standard messages whose fields a ROS tool plots by name (the mapping and why: docs/ros.md).", ""]
    for t in iface.TOPICS:
        if t.fields:
            out += [f"### `{t.name}` ({_code(t.type)})", ""]
            out += _table(["field", "unit", "meaning"],
                          ([_code(c.name), _cell(c.unit), _cell(c.meaning)] for c in t.fields))
            out.append("")
    out += ["## Code tables", "", "### `qp_status` of `/control/mpc_step` (`QP_STATUS_CODES`)", "",
            f"A step that fell back (`fallback: <status>`, the shifted last plan applied) has "
            f"{iface.FALLBACK_CODE_OFFSET} + the code of its status; a status outside the table has "
            f"{iface.UNKNOWN_QP_STATUS} (decoded as `unknown`).", ""]
    out += _table(["code", "status"], ([str(c), _code(s)] for s, c in iface.QP_STATUS_CODES.items()))
    out += ["", "### `tracking_error` of `/control/mpc_step` (`TRACKING_ERROR_CODES`)", ""]
    out += _table(["code", "tracking error / law"],
                  ([str(c), _code(s)] for s, c in iface.TRACKING_ERROR_CODES.items()))
    out += ["", "## Older bags", "",
            f"- `{iface.LEGACY_TOPIC_CONTROL_DIAGNOSTICS}`: the per-step diagnostic_msgs/msg/DiagnosticArray "
            f"(status `{iface.LEGACY_DIAGNOSTIC_NAME}`) of bags recorded before `{iface.TOPIC_MPC_STEP}`; "
            "read by `ptmpc analyze` only.",
            f"- `{iface.TOPIC_TIMING}` of the older layout `{iface.TIMING_LABEL_V1}` still decodes.",
            f"- `{iface.TOPIC_COMMAND}` as the one-row matrix `{iface.COMMAND_LABEL}` still decodes.",
            f"- `{iface.TOPIC_CONDITION}` and `{iface.TOPIC_COMMAND}` as sensor_msgs/msg/JointState "
            "(`name`/`position`, the same values) still decode.", ""]
    return "\n".join(out)


# --- docs/parameters.md -----------------------------------------------------------------------

def default_scenario() -> str:
    """The scenario :func:`~path_tracking_mpc.config.load_scenario_params` loads by default."""
    return inspect.signature(config.load_scenario_params).parameters["scenario"].default


def _number(v: float | int) -> str:
    if isinstance(v, float) and float(f"{v:g}") == v:
        return f"{v:g}"  # 1e+09 rather than 1000000000.0
    return repr(v)


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    return repr(v) if isinstance(v, float) else str(v)


def _type(spec: config.ParamSpec) -> str:
    if spec.kind == "float_list":
        return f"float[{spec.length or ''}]"
    return spec.kind


def _range(spec: config.ParamSpec) -> str:
    if spec.choices:
        return " \\| ".join(_code(c) for c in spec.choices)
    if spec.min is None and spec.max is None:
        return "-"
    lo = "-inf" if spec.min is None else _number(spec.min)
    hi = "inf" if spec.max is None else _number(spec.max)
    return ("each in " if spec.kind == "float_list" else "") + f"[{lo}, {hi}]"


def _shown(name: str, value: Any, config_dir: Path) -> Any:
    """What the parameter file says: Params makes ``scenario.track_file`` absolute; show it relative."""
    if name == "scenario.track_file":
        try:
            return Path(value).relative_to(config_dir).as_posix()
        except ValueError:
            return value
    return value


def _own_doc(cls: type) -> str:
    """A section class's own docstring (not the signature dataclass writes when it has none)."""
    doc = cls.__dict__.get("__doc__") or ""
    return "" if doc.startswith(cls.__name__ + "(") else inspect.cleandoc(doc)


def _readers(prefix: str) -> str:
    nodes = [n for n, (prefixes, _) in ros_params.NODE_PREFIXES.items() if prefix in prefixes]
    extras = []
    for n, (_, names) in ros_params.NODE_PREFIXES.items():
        own = [f"`{x}`" for x in names if x.split(".")[0] == prefix]
        if own and n not in nodes:
            extras.append(f"`{n}` ({', '.join(own)} only)")
    return ", ".join([_code(n) for n in nodes] + extras) or "no node (offline tools only)"


def parameters_markdown(config_dir: Path | None = None) -> str:
    """Every :data:`~path_tracking_mpc.config.SCHEMA` entry by section, with the value
    :func:`~path_tracking_mpc.config.load_scenario_params` resolves for the default scenario."""
    cfg = Path(config_dir) if config_dir else config.default_config_dir()
    scenario = default_scenario()
    files = config.default_param_files(scenario, cfg)
    defaults = config.load_scenario_params(scenario, config_dir=cfg)
    set_in: dict[str, str] = {}
    for f in files:  # later files win, as in load_params
        set_in.update({n: f.relative_to(cfg).as_posix() for n in config.read_param_file(f)})
    others = {p.stem: config.load_scenario_params(p.stem, config_dir=cfg)
              for p in sorted((cfg / "scenarios").glob("*.yaml")) if p.stem != scenario}
    out = ["# Parameters", "", _banner("path_tracking_mpc/config.py and config/*.yaml"), "",
           "Every parameter of `SCHEMA` (`path_tracking_mpc/config.py`: the `param(...)` metadata of the "
           "`Params` section dataclasses), grouped by section. The code carries no defaults: every "
           "parameter must be set in the parameter files. *Default* is the value `load_scenario_params()` "
           f"resolves for its default scenario `{scenario}` from the shipped files "
           f"({', '.join(_code('config/' + f.relative_to(cfg).as_posix()) for f in files)}), *set in* the "
           "file that sets it; *other scenarios* lists the shipped scenarios that set another value. "
           f"Ranges are inclusive; {_number(config.BIG)} is `config.BIG` (unbounded). *Live*: settable "
           "while a node runs (`ros2 param set`, `ros.params.TUNABLE`); every other parameter is "
           "read-only once the node started.", ""]
    for prefix, cls in config.SECTIONS.items():
        names = [n for n in config.SCHEMA if n.split(".")[0] == prefix]
        out += [f"## `{prefix}.*` ({cls.__name__})", ""]
        doc = _own_doc(cls)
        if doc:
            out += [_cell(doc.split("\n\n")[0]), ""]
        out += [f"Read by: {_readers(prefix)}.", ""]
        rows, header = [], ["parameter", "type", "default", "range / choices", "set in", "other scenarios",
                            "live", "description"]
        for name in names:
            spec = config.SCHEMA[name]
            default = _shown(name, defaults[name], cfg)
            differ = [f"{s}: {_code(_value(_shown(name, p[name], cfg)))}" for s, p in others.items()
                      if _shown(name, p[name], cfg) != default]
            rows.append([_code(name), _type(spec),
                         _code(_value(default)), _range(spec), _code(set_in.get(name, "")),
                         "; ".join(differ) or "-", "yes" if name in ros_params.TUNABLE else "",
                         _cell(spec.description)])
        if all(row[5] == "-" for row in rows):  # the column only where a scenario differs
            header, rows = header[:5] + header[6:], [row[:5] + row[6:] for row in rows]
        out += _table(header, rows)
        out.append("")
    return "\n".join(out)


# --- the files --------------------------------------------------------------------------------

#: file name under docs/ -> its generator
REFERENCE_DOCS: dict[str, Callable[[], str]] = {
    "ros_interface.md": ros_interface_markdown,
    "parameters.md": parameters_markdown,
}


def reference_docs() -> dict[str, str]:
    """File name -> the text the code generates now."""
    return {name: make() for name, make in REFERENCE_DOCS.items()}


def stale_reference_docs(docs_dir: Path | str) -> list[Path]:
    """The files under ``docs_dir`` that are missing or differ from what the code generates."""
    d = Path(docs_dir)
    return [d / name for name, text in reference_docs().items()
            if not (d / name).is_file() or (d / name).read_text(encoding="utf-8") != text]


def write_reference_docs(docs_dir: Path | str) -> list[Path]:
    """(Re)write every reference doc under ``docs_dir``; returns the files whose text changed."""
    d = Path(docs_dir)
    d.mkdir(parents=True, exist_ok=True)
    changed = []
    for name, text in reference_docs().items():
        path = d / name
        if not path.is_file() or path.read_text(encoding="utf-8") != text:
            path.write_text(text, encoding="utf-8")
            changed.append(path)
    return changed
