"""The launched stack's node table, without rclpy: which nodes run, from which module (``ptmpc
launch``: ``python -m MODULE``) or executable (``ros2 run path_tracking_mpc EXECUTABLE``), with
which parameter file and which node-local parameters.

One table for both launchers: :mod:`path_tracking_mpc.stack.launcher` (``ptmpc launch``) starts
each entry as a process; ``launch/stack.launch.py`` (``ros2 launch path_tracking_mpc
stack.launch.py``, for a full ROS install) makes a ``launch_ros`` Node of each. Importing this
module imports no rclpy and no message package (a launch file is loaded before any node runs).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from ..config import RUN_ID_KEY, load_scenario_params, new_run_id, to_param_file_text
from ..ros import interface as iface
from ..scenario import track_overrides
from .processes import OWN_TIME_NODES

#: the ROS package (package.xml, ``ros2 run``/``ros2 launch``)
PACKAGE = "path_tracking_mpc"

#: (node name, module) in start order; the recorder first so it is up early. Each module's last
#: component is its console script (setup.py/setup.cfg), so the executable ``ros2 run`` starts.
NODES = (
    ("bag_recorder", "path_tracking_mpc.nodes.bag_recorder"),
    ("path_publisher", "path_tracking_mpc.nodes.path_publisher"),
    ("condition_classifier", "path_tracking_mpc.nodes.condition_classifier"),
    ("mpc_controller", "path_tracking_mpc.nodes.mpc_controller"),
    ("plant_simulator", "path_tracking_mpc.nodes.plant_simulator"),
)


def executable(module: str) -> str:
    """The console script of a node module (``ros2 run path_tracking_mpc <executable>``)."""
    return module.rsplit(".", 1)[-1]


# --- parameters --------------------------------------------------------------------------------

def resolve_params(scenario: str, controller: str | None = None, plant: str | None = None,
                   track: str | None = None, window: tuple[float, float] | None = None,
                   overrides: Mapping[str, Any] | None = None, laps: int | None = None):
    """The merged, validated parameters of one run (a Params: track file absolute)."""
    o: dict[str, Any] = dict(track_overrides(track, window, laps))
    if controller is not None:
        o["mpc.mode"] = controller
    if plant is not None:
        o["plant.model"] = plant
    o.update(overrides or {})
    return load_scenario_params(scenario, o)


def write_params_file(params: Mapping[str, Any], path: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("# Merged parameters of one ptmpc launch run (every node reads this file).\n"
                    + to_param_file_text(params))
    return path


def car_clock(namespace: str) -> str:
    """The clock of the car in ``namespace`` when several cars run in one domain (``ptmpc launch
    --cars N``): each steps at its own pace in lockstep, so each has its own sim time,
    ``/car1/clock``; every node of the car runs with ``-r /clock:=/car1/clock``
    (:func:`clock_remap`), which rclpy applies to its TimeSource's subscription and the plant's
    publisher alike."""
    return iface.resolve(iface.TOPIC_CLOCK.lstrip("/"), namespace)


def clock_remap(namespace: str) -> str:
    """The ``-r`` rule giving a car its own clock (:func:`car_clock`)."""
    return f"{iface.TOPIC_CLOCK}:={car_clock(namespace)}"


def car_topics(namespace: str = "/", own_clock: bool = False) -> dict[str, str]:
    """Interface name -> the fully qualified name the nodes of a car in ``namespace`` use (no
    remaps but ``own_clock``: /clock as :func:`car_clock`)."""
    out = {name: iface.resolve(name, namespace) for name in iface.TOPIC_TYPES}
    if own_clock:
        out[iface.TOPIC_CLOCK] = car_clock(namespace)
    return out


def recorder_topics(namespaces: Sequence[str] | None = None) -> str:
    """The recorder's ``topics`` item, as ``name:type``: every topic of the interface by its
    (relative) name, which the recorder resolves in its own namespace; with ``namespaces``
    (several cars, the recorder in ``/``) every car's topics by their fully qualified names
    (each car its own clock), the global ones once."""
    if namespaces is None:
        topics = dict(iface.TOPIC_TYPES)
    else:
        topics = {car_topics(ns, own_clock=True)[name]: t for ns in namespaces
                  for name, t in iface.TOPIC_TYPES.items()}
    items = ", ".join(f"'{name}:{t}'" for name, t in topics.items())
    return f"topics:=[{items}]"


def node_parameters(mode: str, bag_dir: Path | str, realtime: bool = False,
                    autostart: bool = False, recorded: Sequence[str] | None = None,
                    run_id: str = "") -> dict[str, list[str]]:
    """The node-local ``NAME:=VALUE`` items (``-p`` on a command line) of every node of
    :data:`NODES`, beside the run's parameter file. ``autostart``: the plant starts by itself once
    its readers matched (``ros2 launch``: nobody calls /plant/start); ``ptmpc launch`` passes
    false and calls /plant/start once the whole graph is connected. The ``min_subscribers``
    make every publisher wait for its readers (the recorder among them) either way.
    ``recorded``: the namespaces of the cars one recorder records (:func:`recorder_topics`).
    ``run_id``: the launch's (:func:`~path_tracking_mpc.config.new_run_id`), for every node that
    publishes a run identity (:mod:`~path_tracking_mpc.ros.identity`)."""
    ident = [f"{RUN_ID_KEY}:={run_id}"] if run_id else []
    return {
        "bag_recorder": [f"output_dir:={bag_dir}", recorder_topics(recorded), "discovery_period:=0.1"],
        "path_publisher": [*ident],
        "condition_classifier": [f"min_subscribers:={2 if mode == 'switched' else 1}", *ident],
        "mpc_controller": ["min_subscribers:=2", *ident],
        "plant_simulator": [f"autostart:={'true' if autostart else 'false'}", "min_subscribers:=3",
                            f"lockstep:={'false' if realtime else 'true'}", *ident],
    }


def use_sim_time(name: str) -> bool:
    """use_sim_time of a node: false for :data:`~path_tracking_mpc.stack.processes.OWN_TIME_NODES`."""
    return name not in OWN_TIME_NODES


def param_value(item: str) -> tuple[str, Any]:
    """``NAME:=VALUE`` as (name, value), VALUE read as YAML like rcl reads ``-p``."""
    name, sep, text = item.partition(":=")
    if not sep or not name:
        raise ValueError(f"{item!r}: expected NAME:=VALUE")
    return name, yaml.safe_load(text)


@dataclass(frozen=True)
class LaunchedNode:
    """One node of ``ros2 launch``: launch_ros ``Node(package=PACKAGE, executable=..., name=...,
    parameters=[params_file, parameters])``."""

    name: str
    executable: str
    params_file: Path
    parameters: dict[str, Any]


def ros2_launch_nodes(scenario: str = "circle", controller: str | None = None, plant: str | None = None,
                      out: Path | str = "runs/ros2_launch", *, realtime: bool = False,
                      duration: float | None = None, autostart: bool = True,
                      only: Sequence[str] | None = None,
                      extra: Mapping[str, Sequence[str]] | None = None) -> list[LaunchedNode]:
    """The nodes ``launch/stack.launch.py`` starts: the parameters of ``ptmpc launch --scenario
    S --controller C [--plant P] [--duration D] [--realtime]`` merged into ``OUT/params.yaml`` (the
    same file ``ptmpc launch --out OUT`` writes), the same node-local parameters (the recorder's
    bag in ``OUT/bag``), ``autostart`` for the plant, a fresh run id for the whole stack.
    ``only``: these nodes of :data:`NODES` (without a run id: they join nodes started elsewhere);
    ``extra``: more ``NAME:=VALUE`` items per node (they win)."""
    out = Path(out).resolve()
    overrides = {} if duration is None else {"scenario.duration": float(duration)}
    params = resolve_params(scenario, controller, plant, overrides=overrides)
    params_file = write_params_file(params, out / "params.yaml")
    # the whole stack is one run; a part of one (``only``) joins nodes started elsewhere: no id
    local = node_parameters(params["mpc.mode"], out / "bag", realtime, autostart,
                            run_id=new_run_id() if only is None else "")
    nodes = []
    for name, module in NODES:
        if only is not None and name not in only:
            continue
        values = {"use_sim_time": use_sim_time(name)}
        values.update(param_value(item) for item in (*local[name], *(extra or {}).get(name, ())))
        nodes.append(LaunchedNode(name, executable(module), params_file, values))
    return nodes
