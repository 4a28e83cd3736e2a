"""A path at run time (path_publisher input_topic): another planner's nav_msgs/Path, published
mid-run, becomes the track, and the controller switches to it cleanly (real-time stack)."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import numpy as np
import pytest

pytestmark = pytest.mark.slow  # and ros, as every test of test/ros


def test_the_controller_follows_a_path_relayed_mid_run(tmp_path):
    import rclpy
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Path as PathMsg
    from rclpy.context import Context

    from path_tracking_mpc.ros import interface as iface
    from path_tracking_mpc.analysis.from_bag import measurements_from_bag
    from path_tracking_mpc.config import load_scenario_params
    from path_tracking_mpc.stack.processes import pick_domain_id
    from path_tracking_mpc.scenario import Scenario

    lease = pick_domain_id()
    dom = lease.domain_id
    lease.release()  # the launcher takes it
    out = tmp_path / "run"
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    launch = subprocess.Popen(
        [sys.executable, "-m", "path_tracking_mpc.cli", "launch", "--scenario", "normal",
         "--controller", "beta", "--realtime", "--duration", "14", "--out", str(out), "--no-progress",
         "--domain-id", str(dom),
         "--node-param", "path_publisher:input_topic:=/planner/path"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    road = Scenario.from_params(load_scenario_params("normal")).track
    s = np.arange(0.0, road.length, 5.0)
    xy, h = np.asarray(road.position(s)), np.asarray(road.heading(s))
    xy = xy + 1.0 * np.column_stack([-np.sin(h), np.cos(h)])  # the same road, 1 m to the left
    ctx = Context()
    rclpy.init(context=ctx, domain_id=dom)
    try:
        node = rclpy.create_node("planner", context=ctx)
        pub = node.create_publisher(PathMsg, "/planner/path", iface.data_qos())
        deadline = time.monotonic() + 90
        plant_log = out / "logs" / "plant_simulator.log"
        while time.monotonic() < deadline and not plant_log.is_file():
            time.sleep(0.1)
        while time.monotonic() < deadline and "]: running" not in plant_log.read_text():
            time.sleep(0.05)
        time.sleep(4.0)  # ~4 s into the run
        msg = PathMsg()
        msg.header.frame_id = "map"
        for x, y in xy:
            ps = PoseStamped()
            ps.pose.position.x, ps.pose.position.y = float(x), float(y)
            msg.poses.append(ps)
        while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            time.sleep(0.05)
        pub.publish(msg)
        stdout, _ = launch.communicate(timeout=120)
    finally:
        rclpy.shutdown(context=ctx)
    assert launch.returncode == 0, stdout[-3000:]
    ctl = (out / "logs" / "mpc_controller.log").read_text()
    assert "the controller restarts" in ctl
    ms = measurements_from_bag(out / "bag", 0.02)
    e = np.array([road.project(m.x, m.y).lateral_error for m in ms])
    t = np.array([m.time for m in ms])
    assert np.max(np.abs(e[t < 3.5])) < 0.3            # on the shipped road before
    assert np.all(np.abs(e[t > 10.0] - 1.0) < 0.25)     # on the relayed one, 1 m to the left, after
    assert np.max(np.abs(np.diff(e))) < 0.05            # no jump on the way (20 ms steps)
