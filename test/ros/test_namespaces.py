"""Relative names over real DDS (issue 21, item 1): a stack in a namespace, N cars in one domain
(``ptmpc launch --cars N``) recorded in one bag and scored car by car, and a remapped topic.

The identity: in lockstep every car's metrics equal the one-car run of the same scenario and
controller (``circle_beta_run``, test/conftest.py) exactly - only the solve times (wall clock)
differ.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import pytest

pytest.importorskip("rclpy")

from conftest import launch_run  # noqa: E402

from path_tracking_mpc.ros import interface as iface  # noqa: E402


def _same_run(metrics: dict) -> dict:
    """The metrics that say what the car did (solve times are wall clock)."""
    return {k: v for k, v in metrics.items() if not k.startswith("solve_time")}


def _ptmpc(*args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    return subprocess.run([sys.executable, "-m", "path_tracking_mpc.cli", *args], capture_output=True,
                          text=True, timeout=600, env=env)


@pytest.fixture(scope="module")
def two_cars_run(tmp_path_factory):
    """Two cars, each the circle_beta_run lap, in one domain and one bag."""
    return launch_run(tmp_path_factory.mktemp("two_cars") / "run", "--scenario", "circle", "--controller",
                      "beta", "--duration", "2", "--cars", "2")


def test_two_cars_in_one_domain_each_complete_the_single_car_run(two_cars_run, circle_beta_run):
    from path_tracking_mpc.bag.reader import BagReader

    single = json.loads((circle_beta_run.out / "metrics.json").read_text())
    run = json.loads((two_cars_run.out / "run.json").read_text())
    assert set(run["cars"]) == {"car1", "car2"}
    for label, car in run["cars"].items():
        assert car["status"] == "finished:completed" and car["messages_lost"] == {}, car
        got = json.loads((two_cars_run.out / label / "metrics.json").read_text())
        assert _same_run(got) == _same_run(single), label  # bit for bit: == on floats
    # one bag, each car's topics under its namespace, its own clock; nothing left in /
    topics = set(BagReader(two_cars_run.out / "bag").topics())
    for label in ("car1", "car2"):
        assert {iface.resolve(t, f"/{label}") for t in (iface.TOPIC_ODOMETRY, iface.TOPIC_COMMAND)} <= topics
        assert f"/{label}/clock" in topics
    assert iface.resolve(iface.TOPIC_ODOMETRY) not in topics and iface.TOPIC_CLOCK not in topics
    # /diagnostics is shared: each status carries the node's fully qualified name
    names = {st.name for _, _, _, a in BagReader(two_cars_run.out / "bag").messages([iface.TOPIC_DIAGNOSTICS])
             for st in a.status}
    assert {"/car1/mpc_controller", "/car2/mpc_controller", "/car2/plant_simulator", "/bag_recorder"} <= names


def test_analyze_scores_each_car_of_a_bag(two_cars_run, tmp_path):
    res = _ptmpc("analyze", str(two_cars_run.out), "--out", str(tmp_path))
    assert res.returncode == 0, res.stderr
    for label in ("car1", "car2"):
        launched = json.loads((two_cars_run.out / label / "metrics.json").read_text())
        assert json.loads((tmp_path / label / "metrics.json").read_text()) == launched
        assert f"| /{label} | circle | beta |" in res.stdout
    assert not (tmp_path / "metrics.json").exists()


def test_a_namespaced_stack_runs_and_records_under_its_namespace(circle_beta_run, tmp_path):
    from path_tracking_mpc.analysis.from_bag import car_namespaces

    out = tmp_path / "run"
    launch_run(out, "--scenario", "circle", "--controller", "beta", "--duration", "2",
               "--namespace", "fleet/car7")
    single = json.loads((circle_beta_run.out / "metrics.json").read_text())
    assert _same_run(json.loads((out / "metrics.json").read_text())) == _same_run(single)
    run = json.loads((out / "run.json").read_text())
    assert run["namespace"] == "/fleet/car7"
    counts = run["topic_counts"]
    assert counts["/fleet/car7/vehicle/odometry"] > 0 and counts["/fleet/car7/plant/status"] > 0
    # the ROS-wide topics stay global
    assert counts[iface.TOPIC_CLOCK] > 0 and counts[iface.TOPIC_DIAGNOSTICS] > 0
    assert car_namespaces(out / "bag") == ["/fleet/car7"]


def test_a_remapped_command_topic_closes_the_loop(tmp_path):
    """``-r control/command:=control/cmd_x`` on the controller and the plant (nodes started as
    ``ros2 run`` would, the plant on autostart): the lap completes over /control/cmd_x, and
    nothing is published on /control/command."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import String

    from path_tracking_mpc.stack.node_table import NODES, ros2_launch_nodes
    from path_tracking_mpc.stack.processes import child_env, node_command, pick_domain_id

    remap = f"{iface.TOPIC_COMMAND}:=control/cmd_x"
    wanted = ("path_publisher", "mpc_controller", "plant_simulator")
    # no recorder: the controller's predicted path and step rows have no reader (the plant waits for it)
    alone = {"mpc_controller": ["min_subscribers:=0"], "plant_simulator": ["min_subscribers:=1"]}
    nodes = ros2_launch_nodes("circle", "beta", out=tmp_path, duration=1.0, only=wanted, extra=alone)
    modules = dict(NODES)
    lease = pick_domain_id()
    env = child_env(lease.domain_id)
    procs = []
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=lease.domain_id)
    try:
        for n in nodes:
            items = [f"{k}:={json.dumps(v) if isinstance(v, bool) else v}" for k, v in n.parameters.items()
                     if k != "use_sim_time"]
            remaps = [remap] if n.name != "path_publisher" else []
            procs.append(subprocess.Popen(node_command(modules[n.name], n.name, n.params_file, items, remaps),
                                          env=env, stdout=open(tmp_path / f"{n.name}.log", "wb"),
                                          stderr=subprocess.STDOUT))
        node = rclpy.create_node("remap_probe", context=ctx)
        status: list[str] = []
        node.create_subscription(String, iface.TOPIC_STATUS, lambda m: status.append(m.data),
                                 iface.latched_qos())
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        deadline = time.monotonic() + 180
        while time.monotonic() < deadline and not any(s.startswith(iface.STATUS_FINISHED) for s in status):
            ex.spin_once(timeout_sec=0.1)
            assert all(p.poll() is None for p in procs), [p.poll() for p in procs]
        assert "finished:completed" in status, status
        # the latched status can be discovered before the controller's endpoints (a loaded host)
        seen = time.monotonic() + 20
        while time.monotonic() < seen and node.count_publishers("/control/cmd_x") == 0:
            ex.spin_once(timeout_sec=0.1)
        assert node.count_publishers("/control/cmd_x") == 1
        assert node.count_publishers(iface.resolve(iface.TOPIC_COMMAND)) == 0
        ex.shutdown()
        node.destroy_node()
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
        rclpy.try_shutdown(context=ctx)
        lease.release()


def test_car_args_give_one_car_its_own_controller(tmp_path):
    """``--cars 2 --car-args '2:--controller kapania --duration 1'``: car 2's parameter file says
    so, car 1 keeps the run's; the one recorder records both cars' topics (nothing started)."""
    from path_tracking_mpc.stack.launcher import LaunchOptions, plan_cars, plan_stack
    from path_tracking_mpc.studies.stack_run import car_options

    opts = LaunchOptions(scenario="circle", controller="beta", out=tmp_path, cars=2,
                         overrides={"scenario.duration": 2.0},
                         car_options=car_options(["2:--controller kapania --duration 1"]))
    cars = plan_cars(opts, tmp_path)
    assert [(c.label, c.namespace, c.mode, c.params["scenario.duration"]) for c in cars] == [
        ("car1", "/car1", "beta", 2.0), ("car2", "/car2", "kapania", 1.0)]
    assert all(c.params_file == tmp_path / c.label / "params.yaml" and c.params_file.is_file() for c in cars)
    children = {c.name: c.cmd for c in plan_stack(opts, cars, tmp_path / "bag", tmp_path)}
    recorder = " ".join(children["bag_recorder"])
    assert "/car1/vehicle/odometry" in recorder and "/car2/clock" in recorder
    plant = children["car2/plant_simulator"]
    assert "__ns:=/car2" in plant and "/clock:=/car2/clock" in plant
    assert str(tmp_path / "car2" / "params.yaml") in plant
