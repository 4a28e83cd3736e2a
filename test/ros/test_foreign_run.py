"""One run per domain while the run runs (issue 22, item 2): a publisher that is not the run's,
appearing mid-run, ends it as ``failed: foreign publisher ...`` (exit 1); the nodes of another
run (another ``run_id``) are refused by this run's nodes, which stop the lap."""

from __future__ import annotations

import time

import pytest

from path_tracking_mpc.config import RUN_ID_KEY, identity_difference, new_run_id
from path_tracking_mpc.stack.node_table import NODES, node_parameters

pytestmark = [pytest.mark.ros]


def test_the_run_id_is_compared_first_and_named():
    mine = {"scenario.name": "normal", RUN_ID_KEY: "run-aaaa"}
    other = {"scenario.name": "aggressive", RUN_ID_KEY: "run-bbbb"}
    said = identity_difference("plant_simulator", mine, "path_publisher", other)
    assert said == "another run in this domain: plant_simulator is of run-aaaa, path_publisher of run-bbbb"
    # no id on one side (a node started by hand): compared on the rest only
    assert identity_difference("a", {"scenario.name": "normal"}, "b", mine) is None
    assert new_run_id() != new_run_id() and new_run_id().startswith("run-")


def test_every_identity_node_gets_the_launch_run_id():
    items = node_parameters("switched", "/tmp/bag", run_id="run-0123456789ab")
    with_id = {name for name, _ in NODES if f"{RUN_ID_KEY}:=run-0123456789ab" in items[name]}
    assert with_id == {"path_publisher", "plant_simulator", "condition_classifier", "mpc_controller"}
    assert not any(RUN_ID_KEY in i for v in node_parameters("switched", "/tmp/bag").values() for i in v)


def _start(tmp_path, *extra: str):
    from path_tracking_mpc.stack.processes import pick_domain_id
    from path_tracking_mpc.studies.faults import LaunchedRun

    lease = pick_domain_id()
    lease.release()  # the launcher claims it (--domain-id)
    run = LaunchedRun(tmp_path / "run", ["--scenario", "circle", "--controller", "beta", "--duration", "120",
                                         *extra], lease.domain_id)
    assert run.wait_running(), run.log()
    return run


def _intruder(domain_id: int, monkeypatch):
    rclpy = pytest.importorskip("rclpy")
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")  # as the launcher's nodes
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    return rclpy, ctx


def _end(run, each=lambda: None, within: float = 60.0) -> int:
    """Call ``each`` every 0.05 s while the launch runs (at most ``within`` s), then its exit code;
    no process of it may be left."""
    t_end = time.monotonic() + within
    while run.proc.poll() is None and time.monotonic() < t_end:
        each()
        time.sleep(0.05)
    rc = run.wait(120.0)
    assert not run.orphans()
    return rc


def test_a_publisher_that_appears_mid_run_ends_it_naming_it(tmp_path, monkeypatch):
    from nav_msgs.msg import Odometry

    from path_tracking_mpc.ros import interface as iface

    run = _start(tmp_path)
    rclpy, ctx = _intruder(run.domain_id, monkeypatch)
    try:
        node = rclpy.create_node("intruder_odometry", context=ctx)
        pub = node.create_publisher(Odometry, iface.TOPIC_ODOMETRY, 10)
        rc = _end(run, lambda: pub.publish(Odometry()))
    finally:
        rclpy.try_shutdown(context=ctx)
    info = run.run_json()
    assert rc == 1, run.log()
    assert info["status"].startswith(f"failed: foreign publisher in ROS domain {run.domain_id}: ")
    assert "/intruder_odometry (publishing /vehicle/odometry)" in info["status"]
    assert info["completed"] is False and "Traceback" not in run.log()


def test_the_nodes_refuse_another_runs_graph(tmp_path, monkeypatch):
    """A node of another run (here a path publisher with another run id, admitted by name so that
    the intruder watch lets it be): the identity check ends the run naming both run ids."""
    from diagnostic_msgs.msg import DiagnosticArray

    from path_tracking_mpc.ros import interface as iface
    from path_tracking_mpc.ros.identity import identity_msg

    run = _start(tmp_path, "--allow-publisher", "path_publisher")
    rclpy, ctx = _intruder(run.domain_id, monkeypatch)
    try:
        node = rclpy.create_node("path_publisher", context=ctx)
        pub = node.create_publisher(DiagnosticArray, iface.TOPIC_RUN_IDENTITY, iface.latched_qos())
        pub.publish(identity_msg(node, "path_publisher", {RUN_ID_KEY: "run-foreign00000"}))
        rc = _end(run)
    finally:
        rclpy.try_shutdown(context=ctx)
    info = run.run_json()
    assert rc == 1, run.log()
    ours = info["run_id"]
    assert info["status"].startswith("failed: another run in this domain: ")
    assert "run-foreign00000" in info["status"] and info["completed"] is False
    assert f" is of {ours}, path_publisher of run-foreign00000" in info["status"]
    # the nodes' own refusal races the launcher's verdict here (which of them reads the foreign
    # identity first): test_nodes_ros tests it without a launcher
