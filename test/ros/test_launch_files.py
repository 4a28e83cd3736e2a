"""``launch/stack.launch.py`` and ``launch/plant.launch.py`` (issue 21, item 7a) loaded with a small
stand-in of the ``launch``/``launch_ros`` API (the PyPI wheels ship neither): the stack's launch
file starts the executables ``ptmpc launch`` starts, with the same parameter file and the same
node-local parameters, and importing it imports no rclpy.

The stand-in: ``LaunchDescription(entities)``, ``DeclareLaunchArgument(name, default_value=,
description=)``, ``OpaqueFunction(function=)``, ``LaunchConfiguration(name).perform(context)``
(the context's ``launch_configurations``, as in ``launch``) and ``launch_ros.actions.Node(**kwargs)``
keeping its keyword arguments.
"""

from __future__ import annotations

import subprocess
import sys
import types
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

FAKE_LAUNCH = '''
import sys, types


class LaunchDescription:
    def __init__(self, entities=()):
        self.entities = list(entities)


class DeclareLaunchArgument:
    def __init__(self, name, default_value=None, description=""):
        self.name, self.default_value, self.description = name, default_value, description


class OpaqueFunction:
    def __init__(self, function, args=None, kwargs=None):
        self.function, self.args, self.kwargs = function, args or [], kwargs or {}

    def execute(self, context):
        return self.function(context, *self.args, **self.kwargs)


class LaunchConfiguration:
    def __init__(self, name, default=None):
        self.name = name

    def perform(self, context):
        return context.launch_configurations[self.name]


class LaunchContext:
    def __init__(self, launch_configurations):
        self.launch_configurations = dict(launch_configurations)


class Node:
    def __init__(self, **kwargs):
        self.kwargs = kwargs


def install():
    mods = {name: types.ModuleType(name) for name in
            ("launch", "launch.actions", "launch.substitutions", "launch_ros", "launch_ros.actions")}
    mods["launch"].LaunchDescription = LaunchDescription
    mods["launch"].LaunchContext = LaunchContext
    mods["launch.actions"].DeclareLaunchArgument = DeclareLaunchArgument
    mods["launch.actions"].OpaqueFunction = OpaqueFunction
    mods["launch.substitutions"].LaunchConfiguration = LaunchConfiguration
    mods["launch_ros.actions"].Node = Node
    mods["launch"].actions = mods["launch.actions"]
    mods["launch"].substitutions = mods["launch.substitutions"]
    mods["launch_ros"].actions = mods["launch_ros.actions"]
    sys.modules.update(mods)


def run(path, arguments):
    """The Nodes the launch file at ``path`` starts with these launch arguments (the defaults else)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("launch_file", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    description = module.generate_launch_description()
    declared = {e.name: e.default_value for e in description.entities if isinstance(e, DeclareLaunchArgument)}
    unknown = set(arguments) - set(declared)
    assert not unknown, f"no such launch arguments: {unknown}"
    context = LaunchContext({**declared, **arguments})
    nodes = []
    for e in description.entities:
        if isinstance(e, OpaqueFunction):
            nodes += e.execute(context)
    return declared, nodes
'''


@pytest.fixture()
def fake_launch(monkeypatch):
    """The stand-in's module (its ``run``), with the fake ``launch``/``launch_ros`` in sys.modules."""
    module = types.ModuleType("fake_launch")
    exec(compile(FAKE_LAUNCH, "fake_launch", "exec"), module.__dict__)  # noqa: S102 - the test's own text
    saved = {k: sys.modules.get(k) for k in ("launch", "launch.actions", "launch.substitutions", "launch_ros",
                                             "launch_ros.actions")}
    module.install()
    yield module
    for k, v in saved.items():
        if v is None:
            sys.modules.pop(k, None)
        else:
            sys.modules[k] = v


def _ptmpc_commands(tmp_path: Path, scenario: str, controller: str, realtime: bool,
                    namespace: str = "/") -> tuple[Path, dict]:
    """What ``ptmpc launch --scenario S --controller C [--realtime] [--namespace NS] --out DIR``
    would start: {node name: command}, built by the launcher itself (nothing started)."""
    from path_tracking_mpc.config import new_run_id
    from path_tracking_mpc.stack.launcher import LaunchOptions, plan_stack, plan_cars

    out = (tmp_path / "ptmpc").resolve()
    opts = LaunchOptions(scenario=scenario, controller=controller, realtime=realtime, out=out,
                         namespace=namespace)
    children = plan_stack(opts, plan_cars(opts, out), out / "bag", out, run_id=new_run_id())
    return out, {c.name: c.cmd for c in children}


def _parse(cmd: list[str]) -> tuple[str, list[str], str, dict, str]:
    """``python -m MODULE --ros-args --params-file F ... -p A:=V ... -r __node:=NAME [-r __ns:=NS]``
    -> (module, [F, ...], NAME, {A: V typed as rcl reads -p}, NS or "")."""
    from path_tracking_mpc.stack.node_table import param_value

    assert cmd[1:2] == ["-m"] and cmd[3] == "--ros-args", cmd
    files, params, name, namespace = [], {}, None, ""
    args = cmd[4:]
    for flag, value in zip(args[::2], args[1::2]):
        if flag == "--params-file":
            files.append(value)
        elif flag == "-p":
            params.update([param_value(value)])
        elif flag == "-r" and value.startswith("__node:="):
            name = value.split(":=", 1)[1]
        elif flag == "-r" and value.startswith("__ns:="):
            namespace = value.split(":=", 1)[1]
        else:
            raise AssertionError(f"unexpected {flag} {value} in {cmd}")
    return cmd[2], files, name, params, namespace


@pytest.mark.parametrize("scenario, controller, realtime, namespace", [("circle", "beta", False, ""),
                                                                       ("aggressive", "switched", True, ""),
                                                                       ("circle", "beta", False, "car1")])
def test_stack_launch_file_starts_what_ptmpc_launch_starts(fake_launch, tmp_path, scenario, controller,
                                                          realtime, namespace):
    from path_tracking_mpc.stack.node_table import PACKAGE, executable

    out, commands = _ptmpc_commands(tmp_path, scenario, controller, realtime, namespace or "/")
    ros_out = (tmp_path / "ros2").resolve()
    declared, nodes = fake_launch.run(ROOT / "launch" / "stack.launch.py",
                                      {"scenario": scenario, "controller": controller,
                                       "realtime": str(realtime).lower(), "out": str(ros_out),
                                       "namespace": namespace})
    assert declared["autostart"] == "true"
    assert [n.kwargs["name"] for n in nodes] == list(commands)  # the same nodes, in start order
    for node in nodes:
        kw = node.kwargs
        module, files, name, params, ns = _parse(commands[kw["name"]])
        assert (kw["package"], kw["executable"], name) == (PACKAGE, executable(module), kw["name"])
        # the same namespace: launch_ros's Node(namespace=) is ptmpc launch's -r __ns:=
        assert kw.get("namespace", "") == ns == (f"/{namespace}" if namespace else "")
        ros_file, ros_params = kw["parameters"]
        # the same parameter file: same place in the run directory, same text
        assert [Path(f).relative_to(out) for f in files] == [Path(ros_file).relative_to(ros_out)]
        assert Path(ros_file).read_text() == Path(files[0]).read_text()
        # the same node-local parameters; the documented differences: the run directory, and the
        # plant starting itself (ptmpc launch calls /plant/start once the graph is connected)
        if "output_dir" in params:
            assert Path(params.pop("output_dir")).relative_to(out) == \
                Path(ros_params.pop("output_dir")).relative_to(ros_out)
        if name == "plant_simulator":
            assert (params.pop("autostart"), ros_params.pop("autostart")) == (False, True)
        # each launch its own run id, on the same nodes
        ids = (params.pop("run_id", None), ros_params.pop("run_id", None))
        assert (ids[0] is None) == (ids[1] is None) and ids[0] != ids[1] or ids == (None, None), name
        assert (ids[0] is not None) == (name in ("path_publisher", "plant_simulator", "condition_classifier",
                                                  "mpc_controller")), name
        assert ros_params == params, name


def test_stack_launch_file_executables_are_console_scripts(fake_launch, tmp_path):
    import configparser

    cfg = configparser.ConfigParser()
    cfg.read(ROOT / "setup.cfg")
    lines = cfg["options.entry_points"]["console_scripts"].splitlines()
    scripts = {line.split("=")[0].strip() for line in lines if line.strip()}
    _, nodes = fake_launch.run(ROOT / "launch" / "stack.launch.py", {"out": str(tmp_path)})
    assert {n.kwargs["executable"] for n in nodes} <= scripts


def test_plant_launch_file_starts_the_plant_alone(fake_launch, tmp_path):
    declared, nodes = fake_launch.run(ROOT / "launch" / "plant.launch.py",
                                      {"scenario": "normal", "realtime": "true", "out": str(tmp_path)})
    assert [(n.kwargs["executable"], n.kwargs["name"]) for n in nodes] == [("plant_simulator",) * 2]
    params_file, params = nodes[0].kwargs["parameters"]
    assert Path(params_file) == tmp_path.resolve() / "params.yaml" and Path(params_file).is_file()
    assert params["min_subscribers"] == 0 and params["autostart"] is True and params["lockstep"] is False
    assert params["use_sim_time"] is False


def test_loading_the_launch_files_imports_no_rclpy(tmp_path):
    """A launch file is loaded before any node runs: the node table imports no rclpy and no
    message package (a fresh interpreter, the stand-in installed)."""
    script = FAKE_LAUNCH + f'''
install()
for f in ("stack.launch.py", "plant.launch.py"):
    run({str(ROOT / "launch")!r} + "/" + f, {{"out": {str(tmp_path)!r}}})
ros = sorted(m for m in sys.modules if m.split(".")[0] in ("rclpy", "std_msgs", "sensor_msgs", "nav_msgs"))
print("ROS:", ros)
'''
    r = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True, timeout=120,
                       env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
    assert r.returncode == 0, r.stderr
    assert "ROS: []" in r.stdout, r.stdout

