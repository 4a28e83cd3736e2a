"""package.xml, setup.py and setup.cfg agree with the code (issue 21, item 7c): every ROS package
the code imports is an ``<exec_depend>``, every third-party import has its rosdep key (or, where
rosdep has none, is named in a package.xml comment with how to install it), the executables of
``ros2 run path_tracking_mpc NAME`` are the same in setup.py and setup.cfg, and the ament_python
layout (install_scripts, resource marker, data_files) is what colcon needs.

Imports are read from the source (ast): ``path_tracking_mpc/``, ``sim_plant/`` and ``launch/`` for
the package, ``test/`` for the tests; the standard library and the project's own modules do not
count.

Which imports are ROS packages: :data:`ROS_PACKAGES`, checked against the ROS wheels where they
are installed (a wheel ``ros-<name>`` provides the module: how the PyPI ROS 2 wheels are named),
plus :data:`ROS_NOT_IN_WHEELS`, ROS packages the wheels do not ship.

Third-party imports and their rosdep keys (rosdistro's ``rosdep/python.yaml``; None: no key, pip):
:data:`ROSDEP_KEYS`. A new import fails here until it is classified.
"""

from __future__ import annotations

import ast
import configparser
import importlib.metadata
import re
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
CODE_DIRS = ("path_tracking_mpc", "sim_plant", "launch")
TEST_DIRS = ("test",)
OWN = {"path_tracking_mpc", "sim_plant", "conftest", "test"}

#: ROS packages the code or the tests import (the wheels of requirements-ros.txt provide them)
ROS_PACKAGES = {"rclpy", "rcl_interfaces", "builtin_interfaces", "std_msgs", "std_srvs", "geometry_msgs",
                "nav_msgs", "sensor_msgs", "diagnostic_msgs", "rosgraph_msgs", "ament_index_python",
                "trajectory_msgs", "visualization_msgs"}
#: ROS packages of a full ROS install that the PyPI wheels do not ship: the bag reader's optional
#: rosidl_runtime_py (it falls back to importing the message module), the launch files' launch API
ROS_NOT_IN_WHEELS = {"rosidl_runtime_py", "launch", "launch_ros"}
#: exec_depends no import shows: `ros2 launch` itself, for the launch files
ROS_EXEC_ONLY = {"ros2launch"}

#: third-party import name -> rosdep key (None: rosdep has no key; pip, named in a package.xml comment)
ROSDEP_KEYS = {
    "numpy": "python3-numpy",
    "scipy": "python3-scipy",
    "yaml": "python3-yaml",
    "matplotlib": "python3-matplotlib",
    "pytest": "python3-pytest",
    "setuptools": "python3-setuptools",   # setup.py (a test loads it): the <buildtool_depend>
    "osqp": None,
    "daqp": None,
    "mcap": None,
    "numba": None,
    "tqdm": None,
    "zstandard": None,
    "lz4": None,
    "foxglove": None,
    "distributed": None,
    "cvxpy": None,
    "rosbags": None,
}


def imports(dirs) -> dict[str, set[str]]:
    """Top-level module -> the files importing it (every import statement, at any depth)."""
    out: dict[str, set[str]] = {}
    for d in dirs:
        for f in sorted((ROOT / d).rglob("*.py")):
            for node in ast.walk(ast.parse(f.read_text(), str(f))):
                if isinstance(node, ast.Import):
                    names = [a.name for a in node.names]
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    names = [node.module]
                else:
                    continue
                for name in names:
                    top = name.split(".")[0]
                    if top not in sys.stdlib_module_names and top not in OWN:
                        out.setdefault(top, set()).add(str(f.relative_to(ROOT)))
    return out


def package_xml() -> tuple[dict[str, set[str]], str]:
    """({tag: {keys}}, the text of every comment)."""
    text = (ROOT / "package.xml").read_text()
    deps: dict[str, set[str]] = {}
    for el in ET.parse(ROOT / "package.xml").getroot():
        if el.tag.endswith("depend"):
            deps.setdefault(el.tag, set()).add(el.text.strip())
    return deps, " ".join(re.findall(r"<!--(.*?)-->", text, flags=re.S))


def _is_ros(name: str) -> bool:
    return name in ROS_PACKAGES or name in ROS_NOT_IN_WHEELS


def test_every_import_is_classified():
    unknown = {name: sorted(files)[:3] for name, files in {**imports(CODE_DIRS), **imports(TEST_DIRS)}.items()
               if not _is_ros(name) and name not in ROSDEP_KEYS}
    assert unknown == {}, "a ROS package (ROS_PACKAGES) or third-party, with its rosdep key (ROSDEP_KEYS)?"


def test_the_ros_set_is_what_the_wheels_provide():
    try:
        provided = importlib.metadata.packages_distributions()
        importlib.metadata.distribution("ros-rclpy")
    except importlib.metadata.PackageNotFoundError:
        pytest.skip("the ROS wheels are not installed (requirements-ros.txt)")

    def from_wheel(name: str) -> bool:
        return f"ros-{name.replace('_', '-')}" in {d.lower() for d in provided.get(name, ())}

    seen = set(imports(CODE_DIRS)) | set(imports(TEST_DIRS))
    assert {n for n in seen if from_wheel(n)} <= ROS_PACKAGES
    assert {n for n in ROS_PACKAGES if not from_wheel(n)} == set()
    assert not {n for n in ROS_NOT_IN_WHEELS if from_wheel(n)}


def test_every_ros_import_of_the_code_is_an_exec_depend():
    deps, _ = package_xml()
    code = {n for n in imports(CODE_DIRS) if _is_ros(n)}
    assert {"rcl_interfaces", "rclpy", "launch_ros"} <= code  # the scan sees them
    assert code - deps.get("exec_depend", set()) == set()
    # and nothing else is declared: no ROS package the code does not import
    assert deps["exec_depend"] - code - ROS_EXEC_ONLY - {k for k in ROSDEP_KEYS.values() if k} == set()


def test_every_third_party_import_of_the_code_is_declared():
    deps, comments = package_xml()
    for name in sorted(n for n in imports(CODE_DIRS) if not _is_ros(n)):
        key = ROSDEP_KEYS[name]
        if key is None:
            assert name in comments, f"{name}: no rosdep key; say so in a package.xml comment"
        else:
            assert key in deps["exec_depend"], f"{name}: <exec_depend>{key}</exec_depend>"


def test_every_test_import_is_a_test_depend():
    deps, comments = package_xml()
    run = deps.get("exec_depend", set()) | deps.get("buildtool_depend", set())
    for name in sorted(imports(TEST_DIRS)):
        key = name if _is_ros(name) else ROSDEP_KEYS[name]
        if key is None:
            assert name in comments, f"{name}: no rosdep key; say so in a package.xml comment"
        else:
            assert key in run | deps.get("test_depend", set()), f"{name}: <test_depend>{key}</test_depend>"
    # REP 149: a test_depend does not repeat an exec_depend
    assert deps.get("test_depend", set()) & run == set()


def test_the_lint_is_ruff_not_ament_flake8():
    deps, comments = package_xml()
    lint = (ROOT / "test" / "lint" / "test_lint.py").read_text()
    assert "ruff" in lint and "ament_flake8" not in lint
    assert not {d for keys in deps.values() for d in keys if d.startswith("ament_flake8")}
    assert "ruff" in comments


# --- setup.py, setup.cfg: the ament_python layout ------------------------------------------------

#: ``ros2 run path_tracking_mpc NAME``: the executables (names are an interface: never renamed)
EXECUTABLES = {"ptmpc", "plant_simulator", "path_publisher", "condition_classifier", "mpc_controller",
               "bag_recorder", "foxglove_live", "link_relay", "loop_container", "replay"}


def setup_kwargs(monkeypatch) -> dict:
    """The keyword arguments setup.py passes to ``setuptools.setup`` (setup not run)."""
    import setuptools

    got: dict = {}
    monkeypatch.setattr(setuptools, "setup", lambda **kw: got.update(kw))
    monkeypatch.chdir(ROOT)  # data_files are paths relative to the package root, as colcon runs it
    code = compile((ROOT / "setup.py").read_text(), "setup.py", "exec")
    exec(code, {"__name__": "__main__", "__file__": str(ROOT / "setup.py")})  # noqa: S102 - our setup.py
    return got


def setup_cfg() -> configparser.ConfigParser:
    cfg = configparser.ConfigParser()
    cfg.read(ROOT / "setup.cfg")
    return cfg


def _scripts(lines) -> dict[str, str]:
    return dict(tuple(s.strip() for s in line.split("=", 1)) for line in lines if line.strip())


def test_console_scripts_are_the_same_in_setup_py_and_setup_cfg(monkeypatch):
    py = _scripts(setup_kwargs(monkeypatch)["entry_points"]["console_scripts"])
    cfg = _scripts(setup_cfg()["options.entry_points"]["console_scripts"].splitlines())
    assert py == cfg
    assert set(py) == EXECUTABLES
    assert py["replay"] == "path_tracking_mpc.nodes.replay:main"
    for name, target in py.items():  # each names a main() of a module of the package
        module, func = target.split(":")
        path = ROOT / (module.replace(".", "/") + ".py")
        assert f"def {func}(" in path.read_text(), target


def test_scripts_install_where_ros2_run_looks():
    cfg = setup_cfg()
    assert cfg["develop"]["script_dir"] == "$base/lib/path_tracking_mpc"
    assert cfg["install"]["install_scripts"] == "$base/lib/path_tracking_mpc"


def test_data_files_hold_the_marker_package_xml_config_and_launch_files(monkeypatch):
    kw = setup_kwargs(monkeypatch)
    assert kw["name"] == ET.parse(ROOT / "package.xml").getroot().findtext("name") == "path_tracking_mpc"
    assert kw["version"] == ET.parse(ROOT / "package.xml").getroot().findtext("version")
    files = {(dst, src) for dst, srcs in kw["data_files"] for src in srcs}
    for src in (ROOT / "resource").iterdir():
        assert src.name == "path_tracking_mpc" and \
            ("share/ament_index/resource_index/packages", "resource/path_tracking_mpc") in files
    assert ("share/path_tracking_mpc", "package.xml") in files
    assert ("share/path_tracking_mpc/config", "config/vehicle.yaml") in files
    for f in ("stack.launch.py", "plant.launch.py"):
        assert ("share/path_tracking_mpc/launch", f"launch/{f}") in files
    # every data file exists (a relative path: colcon runs setup.py in the package root)
    assert all((ROOT / src).is_file() for _, src in files)
    assert "launch" not in kw["packages"]
