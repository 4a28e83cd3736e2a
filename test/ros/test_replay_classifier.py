"""Issue 4: replaying a recorded run into a fresh condition_classifier gives the recorded alpha.

A short switched run on the aggressive road (it switches) is launched on the DDS stack (once per
session, shared with test_launch: test/conftest.py); its bag's sensor and planning topics are then
republished by ``ptmpc replay`` (with /clock from the log times) into a new ``condition_classifier``
process in another domain. Every recorded stamp must come back with bit-identical alpha, switch
flag and RMS values.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest

pytest.importorskip("rclpy")


from path_tracking_mpc.ros import codecs, interface as iface  # noqa: E402



def _env(domain: int) -> dict:
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_DOMAIN_ID"] = str(domain)
    return env


def _recorded_conditions(bag) -> dict:
    from path_tracking_mpc.bag.reader import BagReader

    out: dict = {}
    for _, _, _, msg in BagReader(bag).messages([iface.resolve(iface.TOPIC_CONDITION)]):
        out.setdefault(codecs.message_stamp_ns(msg), tuple(msg.position))
    return out


def test_replay_into_fresh_classifier_reproduces_alpha(aggressive_switched_run, monkeypatch):
    # the session's shared launch (test/conftest.py): aggressive road 2750-2900 m, switched, exit 0
    run = aggressive_switched_run.out
    from path_tracking_mpc.bag.reader import read_metadata

    meta = read_metadata(run / "bag")
    # every message is on the sim-time base: the bag spans the run, not decades of wall clock
    assert meta["duration"]["nanoseconds"] < 60 * 10**9, meta["duration"]
    recorded = _recorded_conditions(run / "bag")
    assert len(recorded) > 100
    assert max(v[0] for v in recorded.values()) > 0.5  # the run does switch

    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import JointState

    from path_tracking_mpc.stack.processes import pick_domain_id

    lease = pick_domain_id()  # never a fixed id: parallel suites must not cross-talk
    env = _env(lease.domain_id)
    classifier = subprocess.Popen(
        [sys.executable, "-m", "path_tracking_mpc.nodes.condition_classifier", "--ros-args",
         "--params-file", str(run / "params.yaml"), "-p", "use_sim_time:=true",
         # hold answers until this test's reader is matched, so none is published into the void
         "-p", "min_subscribers:=1"],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    monkeypatch.setenv("ROS_DOMAIN_ID", str(lease.domain_id))  # not left behind for later tests
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=lease.domain_id)
    got: dict = {}
    try:
        node = rclpy.create_node("replay_probe", context=ctx)
        node.create_subscription(JointState, iface.resolve(iface.TOPIC_CONDITION),
                                 lambda m: got.setdefault(codecs.message_stamp_ns(m), tuple(m.position)),
                                 iface.data_qos())
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        # the track and the plan (planned_grip_utilization): what the classifier node reads
        topics = [iface.resolve(t) for t in (iface.TOPIC_ODOMETRY, iface.TOPIC_IMU, iface.TOPIC_STEERING,
                                             iface.TOPIC_TRACK, iface.TOPIC_SPEED_PROFILE)]
        replay = subprocess.Popen([sys.executable, "-m", "path_tracking_mpc.cli", "replay", str(run / "bag"),
                                   "--rate", "1.0", "--wait-subscribers", "60", "--delay", "1.0",
                                   "--topics", *topics], env=env, stdout=subprocess.PIPE,
                                  stderr=subprocess.STDOUT, text=True)
        deadline = time.monotonic() + 180
        while time.monotonic() < deadline and (replay.poll() is None or len(got) < len(recorded)):
            ex.spin_once(timeout_sec=0.1)
            if replay.poll() is not None and time.monotonic() > deadline - 170 and len(got) >= len(recorded):
                break
        t_end = time.monotonic() + 3
        while time.monotonic() < t_end and len(got) < len(recorded):
            ex.spin_once(timeout_sec=0.1)
        assert replay.wait(timeout=30) == 0, replay.stdout.read()
    finally:
        classifier.terminate()
        out, _ = classifier.communicate(timeout=30)
        rclpy.shutdown(context=ctx)
        lease.release()
    assert set(recorded) <= set(got), (len(recorded), len(got), out[-2000:])
    for stamp, values in recorded.items():
        assert got[stamp] == values, stamp  # alpha, switch flag, RMS: bit for bit
