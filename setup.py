"""ament_python package: colcon build installs nodes under lib/path_tracking_mpc for ros2 run."""

import os

from setuptools import find_packages, setup

package_name = "path_tracking_mpc"


def tree(src, dst_root):
    """data_files entries that mirror the directory ``src`` under ``dst_root``."""
    out = []
    for dirpath, _, filenames in os.walk(src):
        files = [os.path.join(dirpath, f) for f in filenames]
        if files:
            out.append((os.path.join(dst_root, dirpath), files))
    return out


setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml", "README.md"]),
        *tree("config", "share/" + package_name),
        *tree("launch", "share/" + package_name),  # ros2 launch path_tracking_mpc stack.launch.py
    ],
    # ROS wheels stay out of install_requires: a system ROS 2 Jazzy provides rclpy and messages.
    install_requires=["setuptools", "numpy", "scipy", "osqp", "daqp", "pyyaml", "matplotlib", "mcap"],
    # "fast": numba compiles the plants' RK4 loops (plant.compiled); without it they run in pure
    # Python (same results, ~15x slower) after a warning. "bench": benchmark-only packages
    # (`pip install .[bench]`); ptmpc bench runs without them. "sweep": Dask distributed for
    # `ptmpc sweep --scheduler ADDRESS` and its tqdm progress bar (the local pool needs neither).
    extras_require={"fast": ["numba"], "bench": ["cvxpy"], "live": ["foxglove-sdk"],
                    "sweep": ["dask[distributed]", "tqdm"]},
    zip_safe=True,
    maintainer="path_tracking_mpc developers",
    maintainer_email="dev@path-tracking-mpc.invalid",
    description="Switched-tracking-error MPC path tracking for ROS 2 Jazzy",
    license="Apache-2.0",
    tests_require=["pytest"],
    # the same list as setup.cfg [options.entry_points] (test/lint/test_package_files.py checks it):
    # each is an executable of `ros2 run path_tracking_mpc NAME` (install_scripts in setup.cfg)
    entry_points={
        "console_scripts": [
            "ptmpc = path_tracking_mpc.cli:main",
            "plant_simulator = path_tracking_mpc.nodes.plant_simulator:main",
            "path_publisher = path_tracking_mpc.nodes.path_publisher:main",
            "condition_classifier = path_tracking_mpc.nodes.condition_classifier:main",
            "mpc_controller = path_tracking_mpc.nodes.mpc_controller:main",
            "bag_recorder = path_tracking_mpc.nodes.bag_recorder:main",
            "foxglove_live = path_tracking_mpc.nodes.foxglove_live:main",
            "link_relay = path_tracking_mpc.nodes.link_relay:main",
            "loop_container = path_tracking_mpc.nodes.loop_container:main",
            "replay = path_tracking_mpc.nodes.replay:main",
        ],
    },
)
