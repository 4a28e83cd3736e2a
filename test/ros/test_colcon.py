"""``colcon build`` of a copy of the repository installs the ament_python package like ROS expects."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # and ros, as every test of test/ros

ROOT = Path(__file__).resolve().parents[2]
EXECUTABLES = ("plant_simulator", "path_publisher", "condition_classifier", "mpc_controller", "bag_recorder",
               "loop_container", "replay", "ptmpc")
IGNORE = shutil.ignore_patterns(".venv", ".git", "__pycache__", "*.egg-info", ".pytest_cache", ".ruff_cache",
                                "runs", "build", "install", "log", "*.mcap")


def _colcon() -> str | None:
    beside = Path(sys.executable).parent / "colcon"
    if beside.is_file():
        return str(beside)
    return shutil.which("colcon")


def test_colcon_build_installs_the_package(tmp_path):
    colcon = _colcon()
    if colcon is None:
        pytest.skip("colcon is not installed (pip install colcon-common-extensions)")
    src = tmp_path / "src" / "path_tracking_mpc"
    shutil.copytree(ROOT, src, ignore=IGNORE)
    env = dict(os.environ)
    env["PATH"] = str(Path(sys.executable).parent) + os.pathsep + env.get("PATH", "")
    r = subprocess.run([colcon, "build", "--base-paths", str(tmp_path / "src"), "--build-base",
                        str(tmp_path / "build"), "--install-base", str(tmp_path / "install")],
                       cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    pkg = tmp_path / "install" / "path_tracking_mpc"
    for exe in EXECUTABLES:
        assert (pkg / "lib" / "path_tracking_mpc" / exe).is_file(), exe
    assert (pkg / "share" / "ament_index" / "resource_index" / "packages" / "path_tracking_mpc").is_file()
    assert (pkg / "share" / "path_tracking_mpc" / "package.xml").is_file()
    assert (pkg / "share" / "path_tracking_mpc" / "config" / "vehicle.yaml").is_file()
    for launch_file in ("stack.launch.py", "plant.launch.py"):  # ros2 launch path_tracking_mpc FILE
        assert (pkg / "share" / "path_tracking_mpc" / "launch" / launch_file).is_file()
    # The installed executable runs like `ros2 run path_tracking_mpc condition_classifier`: with no
    # arguments it starts with the installed shipped config and stays up; a bad value exits 2.
    site = next(pkg.glob("lib/python3*/site-packages"))
    env["PYTHONPATH"] = str(site)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.pop("PTMPC_CONFIG_DIR", None)
    from path_tracking_mpc.stack.processes import pick_domain_id

    exe = str(pkg / "lib" / "path_tracking_mpc" / "condition_classifier")
    lease = pick_domain_id()
    env["ROS_DOMAIN_ID"] = str(lease.domain_id)
    log = tmp_path / "classifier.log"
    try:
        with open(log, "w") as f:
            proc = subprocess.Popen([exe, "--ros-args"], env=env, stdout=f, stderr=subprocess.STDOUT,
                                    cwd=tmp_path)
        try:
            proc.wait(timeout=8.0)
        except subprocess.TimeoutExpired:
            pass
        assert proc.poll() is None, log.read_text()
        proc.terminate()
        proc.wait(timeout=20)
        r = subprocess.run([exe, "--ros-args", "-p", "classifier.buffer_time:=-1.0"], env=env,
                           capture_output=True, text=True, timeout=120, cwd=tmp_path)
    finally:
        lease.release()
    assert r.returncode == 2 and "classifier.buffer_time" in r.stdout + r.stderr, r.stdout + r.stderr
    # The installed package finds its installed config through the ament index, not the source tree.
    env["AMENT_PREFIX_PATH"] = str(pkg)
    env.pop("PTMPC_CONFIG_DIR", None)
    probe = subprocess.run([sys.executable, "-c", "import path_tracking_mpc.config as c; "
                            "print(c.__file__); print(c.default_config_dir())"],
                           cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert probe.returncode == 0, probe.stderr
    module_file, config_dir = probe.stdout.split()
    assert module_file.startswith(str(pkg)) and config_dir.startswith(str(pkg)), probe.stdout
    out = tmp_path / "fig4"
    r = subprocess.run([str(pkg / "lib" / "path_tracking_mpc" / "ptmpc"), "experiment", "fig4", "--plant",
                        "bicycle", "--out", str(out), "--workers", "1"],
                       cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    assert (out / "metrics.json").is_file()
