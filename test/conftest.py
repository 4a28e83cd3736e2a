import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
os.environ.setdefault("MPLBACKEND", "Agg")

#: markers every test of a folder carries (``make test-fast`` runs ``-m "not ros and not slow"``):
#: the folders by what they test - core/ (the ROS-free core), sim/ (plants), bag/ (MCAP bags,
#: CDR bytes from rclpy), ros/ (nodes over DDS, the launcher, colcon), studies/ (experiments and
#: studies; their full laps are marked slow test by test), lint/ (lint and import contracts)
FOLDER_MARKERS = {"bag": ("ros",), "ros": ("ros",)}


@pytest.hookimpl(tryfirst=True)  # before -m deselects by marker
def pytest_collection_modifyitems(config, items):
    for item in items:
        for name in FOLDER_MARKERS.get(Path(str(item.fspath)).parent.name, ()):
            item.add_marker(name)


@pytest.fixture(scope="session")
def params():
    from path_tracking_mpc.config import load_scenario_params

    return load_scenario_params("normal")


@pytest.fixture(scope="session")
def vehicle(params):
    from path_tracking_mpc.config import VehicleParams

    return VehicleParams.from_params(params)


# --- launched runs shared by the whole session ------------------------------------------------------
#
# ``ptmpc launch`` starts every node in its own process on DDS (~5-10 s each on a loaded 2-core box).
# Tests that only *read* a normal run (its metrics.json, run.json, logs and bag) share one launch per
# scenario/controller/options here instead of launching their own. Tests that need a special run
# (a killed or stopped node, a signal to the launcher, Foxglove, their own track) still launch their
# own. Nothing may write into a shared run's directory.

class LaunchedRun:
    """A finished ``ptmpc launch``: its output directory, wall time and output."""

    def __init__(self, out: Path, wall: float, stdout: str, stderr: str):
        self.out, self.wall, self.stdout, self.stderr = out, wall, stdout, stderr


def launch_run(out: Path, *args: str) -> LaunchedRun:
    """``ptmpc launch ARGS --out OUT`` in a subprocess (LOCALHOST discovery); it must exit 0."""
    import subprocess
    import time

    cmd = [sys.executable, "-m", "path_tracking_mpc.cli", "launch", *args, "--out", str(out),
           "--no-progress", "--timeout", "300"]
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    t0 = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)
    wall = time.perf_counter() - t0
    assert r.returncode == 0, f"{' '.join(cmd)} exited {r.returncode}:\n{r.stdout[-3000:]}{r.stderr[-3000:]}"
    return LaunchedRun(out, wall, r.stdout, r.stderr)


@pytest.fixture(scope="session")
def circle_beta_run(tmp_path_factory) -> LaunchedRun:
    """The Fig. 4 circle cut to 2 s, beta controller, lockstep (test_launch, test_analysis_cli)."""
    pytest.importorskip("rclpy")
    return launch_run(tmp_path_factory.mktemp("circle_beta") / "run",
                      "--scenario", "circle", "--controller", "beta", "--duration", "2")


#: what the aggressive switched runs below change of the shipped config: the gate reads the plan
#: over the 2 s preview, so that the blend's weight moves on this window (read over the lap, the
#: shipped way, the aggressive plan closes the gate and alpha is 0 throughout: no switch to test)
SWITCHING_OVERRIDES = {"classifier.plan_window": "preview"}


def _overrides_file(d: Path) -> Path:
    from path_tracking_mpc.config import to_param_file_text

    f = d / "switching.yaml"
    f.write_text(to_param_file_text(SWITCHING_OVERRIDES))
    return f


@pytest.fixture(scope="session")
def aggressive_switched_run(tmp_path_factory) -> LaunchedRun:
    """150 m of the aggressive road (stations 2750-2900, it switches with SWITCHING_OVERRIDES),
    switched controller, lockstep (test_launch, test_replay_classifier)."""
    pytest.importorskip("rclpy")
    d = tmp_path_factory.mktemp("aggressive_switched")
    return launch_run(d / "run", "--scenario", "aggressive", "--controller", "switched", "--window", "2750",
                      "2900", "--params", str(_overrides_file(d)))


@pytest.fixture(scope="session")
def aggressive_switched_composed_run(tmp_path_factory) -> LaunchedRun:
    """The same 150 m with the loop's three nodes composed in one process (``--compose``)."""
    pytest.importorskip("rclpy")
    d = tmp_path_factory.mktemp("aggressive_switched_composed")
    return launch_run(d / "run", "--scenario", "aggressive", "--controller", "switched", "--window", "2750",
                      "2900", "--params", str(_overrides_file(d)), "--compose")


@pytest.fixture(scope="session")
def fig4_bicycle(tmp_path_factory):
    """``ptmpc experiment fig4 --plant bicycle`` once: (output dir, completed process); test_cli."""
    import subprocess

    out = tmp_path_factory.mktemp("fig4_bicycle")
    res = subprocess.run([sys.executable, "-m", "path_tracking_mpc.cli", "experiment", "fig4",
                          "--out", str(out), "--plant", "bicycle"], capture_output=True, text=True,
                         timeout=600)
    return out, res
