"""Each ROS node in its own process, driven by a test node publishing inputs and checking outputs.

Every test leases its own ROS_DOMAIN_ID (processes.pick_domain_id) and uses
ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, so tests never see each other or other runs.
"""

from __future__ import annotations

import math
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")


from path_tracking_mpc.config import RUN_ID_KEY  # noqa: E402
from path_tracking_mpc.ros import codecs, interface as iface  # noqa: E402
from path_tracking_mpc.stack.processes import child_env, node_command, pick_domain_id
from path_tracking_mpc.stack.launcher import resolve_params  # noqa: E402
from path_tracking_mpc.stack.launcher import write_params_file  # noqa: E402
from path_tracking_mpc.studies.fault_checks import stopped_cleanly  # noqa: E402

WAIT = 60.0  # generous: a loaded 2-core machine starts a Python ROS node in a few seconds

MODULES = {
    "plant_simulator": "path_tracking_mpc.nodes.plant_simulator",
    "path_publisher": "path_tracking_mpc.nodes.path_publisher",
    "condition_classifier": "path_tracking_mpc.nodes.condition_classifier",
    "mpc_controller": "path_tracking_mpc.nodes.mpc_controller",
    "foxglove_live": "path_tracking_mpc.nodes.foxglove_live",
}


class Harness:
    """A test node in its own rclpy context plus the node processes under test."""

    def __init__(self, domain_id: int, tmp: Path):
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        self.domain_id = domain_id
        self.tmp = tmp
        self.ctx = Context()
        rclpy.init(context=self.ctx, domain_id=domain_id, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("test_harness", context=self.ctx)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self.procs: dict[str, subprocess.Popen] = {}
        self.logs: dict[str, Path] = {}

    def start(self, name: str, params_file: Path | None, *extra: str) -> subprocess.Popen:
        log = self.tmp / f"{name}.log"
        self.logs[name] = log
        with open(log, "wb") as f:
            p = subprocess.Popen(node_command(MODULES[name], name, params_file, list(extra)), stdout=f,
                                 stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                 env=child_env(self.domain_id), start_new_session=True)
        self.procs[name] = p
        return p

    def log(self, name: str) -> str:
        return self.logs[name].read_text(errors="replace")

    def spin_until(self, pred, timeout: float = WAIT, proc: str | None = None) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.02)
            if pred():
                return True
            if proc is not None and self.procs[proc].poll() is not None:
                raise AssertionError(f"{proc} died ({self.procs[proc].returncode}):\n{self.log(proc)}")
        return pred()

    def spin_for(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.02)

    def collect(self, msg_type, topic: str, qos=None) -> list:
        out: list = []
        self.node.create_subscription(msg_type, topic, out.append, qos or iface.data_qos())
        return out

    def stop(self, name: str, timeout: float = 20.0) -> int:
        p = self.procs[name]
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
            try:
                p.wait(timeout)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        return p.returncode

    def close(self) -> None:
        for name in list(self.procs):
            self.stop(name)
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


@pytest.fixture
def ros(tmp_path, monkeypatch):
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    lease = pick_domain_id()
    h = Harness(lease.domain_id, tmp_path)
    try:
        yield h
    finally:
        h.close()
        lease.release()


@pytest.fixture(scope="module")
def params():
    return resolve_params("circle", overrides={"scenario.duration": 2.0})


@pytest.fixture(scope="module")
def scenario(params):
    from path_tracking_mpc.scenario import Scenario

    return Scenario.from_params(params)


@pytest.fixture
def params_file(params, tmp_path):
    return write_params_file(params, tmp_path / "params.yaml")


@pytest.fixture(scope="module")
def measurements(params):
    """The first measurements of the in-process closed loop (as transmitted)."""
    from path_tracking_mpc.studies.runner import run_closed_loop

    return run_closed_loop(params, mode="beta").measurements[:12]


def received(m):
    """The Measurement a subscriber rebuilds from m's three messages."""
    return codecs.measurement_from_msgs(*codecs.measurement_to_msgs(m))


class SensorPublisher:
    def __init__(self, h: Harness):
        from nav_msgs.msg import Odometry
        from sensor_msgs.msg import Imu, JointState

        q = iface.data_qos()
        self.h = h
        self.pubs = [h.node.create_publisher(Odometry, iface.TOPIC_ODOMETRY, q),
                     h.node.create_publisher(Imu, iface.TOPIC_IMU, q),
                     h.node.create_publisher(JointState, iface.TOPIC_STEERING, q)]

    def wait_matched(self) -> None:
        assert self.h.spin_until(lambda: all(p.get_subscription_count() >= 1 for p in self.pubs))

    def publish(self, m) -> None:
        for pub, msg in zip(self.pubs, codecs.measurement_to_msgs(m)):
            pub.publish(msg)


def publish_planning(h: Harness, scenario, profile: bool = True):
    from std_msgs.msg import Float64MultiArray

    pubs = [h.node.create_publisher(Float64MultiArray, iface.TOPIC_TRACK, iface.latched_qos())]
    pubs[0].publish(codecs.track_to_msg(scenario.track))
    if profile:
        pubs.append(h.node.create_publisher(Float64MultiArray, iface.TOPIC_SPEED_PROFILE,
                                            iface.latched_qos()))
        pubs[1].publish(codecs.profile_to_msg(scenario.profile))
    return pubs


# --- (1) nodes driven by a test node ---------------------------------------------------------------

def test_path_publisher_relays_a_path_received_at_run_time(ros):
    """input_topic: a nav_msgs/Path from another planner replaces the latched profile and track
    (built like an x-y CSV); a bad one is refused with the reason and the last good one stays."""
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Path as PathMsg
    from std_msgs.msg import Float64MultiArray

    from path_tracking_mpc.config import default_param_files
    from path_tracking_mpc.track import Track

    tracks = ros.collect(Float64MultiArray, iface.TOPIC_TRACK, iface.latched_qos())
    profiles = ros.collect(Float64MultiArray, iface.TOPIC_SPEED_PROFILE, iface.latched_qos())
    health = ros.collect(DiagnosticArray, iface.TOPIC_DIAGNOSTICS)
    pub = ros.node.create_publisher(PathMsg, "/planner/path", iface.data_qos())
    ros.start("path_publisher", default_param_files("circle"), "input_topic:=/planner/path")
    assert ros.spin_until(lambda: tracks and profiles and pub.get_subscription_count() > 0,
                          proc="path_publisher")
    t = np.linspace(0.0, 1.5, 60)
    xs, ys = 100.0 * np.sin(t), 100.0 * (1.0 - np.cos(t))

    def path(points, frame="map"):
        msg = PathMsg()
        msg.header.frame_id = frame
        for x, y in points:
            ps = PoseStamped()
            ps.pose.position.x, ps.pose.position.y = float(x), float(y)
            msg.poses.append(ps)
        return msg

    pub.publish(path(zip(xs, ys)))
    assert ros.spin_until(lambda: len(tracks) >= 2 and len(profiles) >= 2, proc="path_publisher")
    track = codecs.track_from_msg(tracks[-1])
    ref = Track.from_point_array(np.column_stack([xs, ys]), "ref")
    assert track.length == pytest.approx(ref.length, abs=1e-9)
    assert track.length == pytest.approx(150.0, rel=2e-3)  # the smoothing spline of an arc
    profile = codecs.profile_from_msg(profiles[-1])
    assert profile.s[-1] == pytest.approx(track.length)
    n = len(tracks)
    pub.publish(path([(0.0, 0.0), (1.0, 0.0), (2.0, 0.0)]))          # too few points
    ros.spin_for(2.2)                                                  # past the log throttle
    pub.publish(path(zip(xs, ys), frame="odom"))                       # wrong frame
    assert ros.spin_until(lambda: any(st.name == "/path_publisher" and st.level == b"\x02" for a in health
                                      for st in a.status), timeout=10.0)
    ros.spin_for(0.5)
    assert len(tracks) == n  # the last good path stays
    log = ros.log("path_publisher")
    assert "at least 4" in log and "frame_id 'odom'" in log
    assert ros.stop("path_publisher") == 0


def test_path_publisher_latched_track_rebuilds_identically(ros, scenario):
    from nav_msgs.msg import Path as PathMsg
    from std_msgs.msg import Float64MultiArray

    from path_tracking_mpc.config import default_param_files

    tracks = ros.collect(Float64MultiArray, iface.TOPIC_TRACK, iface.latched_qos())
    profiles = ros.collect(Float64MultiArray, iface.TOPIC_SPEED_PROFILE, iface.latched_qos())
    paths = ros.collect(PathMsg, iface.TOPIC_PATH, iface.latched_qos())
    # the shipped files as they are (several --params-file, track_file relative to config_dir)
    ros.start("path_publisher", default_param_files("circle"))
    assert ros.spin_until(lambda: tracks and profiles and paths, proc="path_publisher")
    msg = tracks[0]
    assert [d.label for d in msg.layout.dim] == ["samples", "s,x,y,heading,curvature"]
    track = codecs.track_from_msg(msg)
    ref = scenario.track
    for k, v in ref.to_samples().items():
        assert np.array_equal(track.to_samples()[k], v), k
    for x, y in [(10.0, 1.0), (-5.0, 30.0), (40.0, 60.0)]:
        assert track.project(x, y) == ref.project(x, y)
    assert [d.label for d in profiles[0].layout.dim] == ["samples", "s,speed,acceleration"]
    assert codecs.profile_from_msg(profiles[0]) == scenario.profile
    assert len(paths[0].poses) == ref.num_samples and paths[0].header.frame_id == "map"
    assert ros.stop("path_publisher") == 0


def test_classifier_answers_each_stamp_once_and_repeats_idempotently(ros, params, params_file, scenario,
                                                                      measurements):
    from sensor_msgs.msg import JointState

    from path_tracking_mpc.classifier import ConditionClassifier

    conds = ros.collect(JointState, iface.TOPIC_CONDITION)
    sensors = SensorPublisher(ros)
    ros.start("condition_classifier", params_file)
    sensors.wait_matched()
    # a measurement before the track is buffered and answered once the track arrives
    sensors.publish(measurements[0])
    from std_msgs.msg import Float64MultiArray

    empty = ros.node.create_publisher(Float64MultiArray, iface.TOPIC_TRACK, iface.latched_qos())
    assert ros.spin_until(lambda: empty.get_subscription_count() >= 1)
    empty.publish(Float64MultiArray())  # an invalid track: logged, the node waits for a valid one
    assert ros.spin_until(lambda: "invalid /planning/track" in ros.log("condition_classifier"))
    assert conds == [] and ros.procs["condition_classifier"].poll() is None
    ros.node.destroy_publisher(empty)
    pubs = publish_planning(ros, scenario, profile=False)
    assert ros.spin_until(lambda: "track received" in ros.log("condition_classifier"))
    ros.spin_for(0.5)
    assert conds == []  # the track alone: it waits for the plan too (planned_grip_utilization)
    profile = ros.node.create_publisher(Float64MultiArray, iface.TOPIC_SPEED_PROFILE, iface.latched_qos())
    profile.publish(codecs.profile_to_msg(scenario.profile))
    pubs.append(profile)
    assert ros.spin_until(lambda: len(conds) == 1, proc="condition_classifier")
    for i, m in enumerate(measurements[1:], start=1):
        sensors.publish(m)
        assert ros.spin_until(lambda: len(conds) == i + 1, proc="condition_classifier")
    sensors.publish(measurements[5])      # a lockstep resend of an old stamp: ignored
    sensors.publish(measurements[-1])     # a resend of the last stamp: cached answer
    assert ros.spin_until(lambda: len(conds) == len(measurements) + 1)
    ros.spin_for(0.5)
    assert len(conds) == len(measurements) + 1
    ref = ConditionClassifier.from_params(params, scenario.track, scenario.profile)
    expected = [ref.update(received(m)) for m in measurements]
    got = [codecs.condition_from_msg(c) for c in conds]
    assert [c.stamp_ns for c in got] == [m.stamp_ns for m in measurements] + [measurements[-1].stamp_ns]
    for e, g in zip(expected, got):
        assert (g.alpha, g.transient, g.rms, g.raw) == (e.alpha, e.transient, e.rms, e.raw)
        assert g.updated == e.updated
    assert list(conds[-1].position) == list(conds[-2].position)
    assert list(conds[0].name) == list(iface.CONDITION_NAMES)
    assert ros.stop("condition_classifier") == 0


def test_controller_answers_valid_and_refuses_nan(ros, params, params_file, scenario, measurements):
    from dataclasses import replace

    from diagnostic_msgs.msg import DiagnosticArray
    from nav_msgs.msg import Path as PathMsg
    from std_msgs.msg import Float64MultiArray
    from trajectory_msgs.msg import JointTrajectory
    from visualization_msgs.msg import Marker, MarkerArray

    from path_tracking_mpc.controller import PathTrackingController

    cmds = ros.collect(JointTrajectory, iface.TOPIC_COMMAND)
    steps = ros.collect(Float64MultiArray, iface.TOPIC_MPC_STEP)
    preds = ros.collect(PathMsg, iface.TOPIC_PREDICTED_PATH)
    marks = ros.collect(MarkerArray, iface.TOPIC_CONTROL_MARKERS)
    health = ros.collect(DiagnosticArray, iface.TOPIC_DIAGNOSTICS)
    sensors = SensorPublisher(ros)
    ros.start("mpc_controller", params_file, "mpc.mode:=beta")
    publish_planning(ros, scenario)
    sensors.wait_matched()
    ref = PathTrackingController.from_params(params.with_overrides({"mpc.mode": "beta"}), scenario.track,
                                             scenario.profile)
    sensors.publish(measurements[0])
    assert ros.spin_until(lambda: cmds and steps and preds, proc="mpc_controller")
    e0 = ref.step(received(measurements[0]))
    stamp, steer, accel, force = codecs.command_from_msg(cmds[0])
    assert stamp == measurements[0].stamp_ns and math.isfinite(steer)
    assert (steer, accel, force) == (e0.steering_angle, e0.acceleration, e0.front_force)
    row = codecs.mpc_step_from_msg(steps[0])
    assert [d.label for d in steps[0].layout.dim] == ["samples", iface.MPC_STEP_LABEL]
    assert row["stamp_ns"] == stamp and row["qp_status"] == e0.solution.status
    assert row["tracking_error"] == "beta" and row["station"] == e0.station
    assert (row["lateral_error"], row["steering_angle"]) == (e0.lateral_error, e0.steering_angle)
    assert len(preds[0].poses) == params["mpc.prediction_horizon"]
    # the car's markers (the first answered stamp; then every 5th): body at the measured pose,
    # the predicted path's points, stamped with the measurement's stamp
    assert ros.spin_until(lambda: marks, timeout=10.0)
    body, line = marks[0].markers
    m0 = received(measurements[0])
    assert codecs.header_stamp_ns(body) == codecs.header_stamp_ns(line) == m0.stamp_ns
    assert body.header.frame_id == line.header.frame_id == iface.MAP_FRAME
    assert (body.type, line.type) == (Marker.CUBE, Marker.LINE_STRIP)
    a, b = params["vehicle.cg_to_front_axle"], params["vehicle.cg_to_rear_axle"]
    centre = (m0.x + 0.5 * (a - b) * math.cos(m0.yaw), m0.y + 0.5 * (a - b) * math.sin(m0.yaw))
    assert (body.pose.position.x, body.pose.position.y) == pytest.approx(centre, abs=1e-12)
    assert body.pose.orientation.z == pytest.approx(math.sin(m0.yaw / 2), abs=1e-12)
    assert [(p.x, p.y) for p in line.points] == [(p.pose.position.x, p.pose.position.y)
                                                 for p in preds[0].poses]
    # NaN odometry: logged and answered with the safe command (steering held, braking) so a lockstep
    # loop never stalls; the controller's state is untouched; /diagnostics says ERROR why
    bad = replace(measurements[1], x=float("nan"))
    sensors.publish(bad)

    def status_with(level: bytes, text: str):
        return next((st for a in health for st in a.status
                     if st.name == "/mpc_controller" and st.level == level and text in st.message), None)

    assert ros.spin_until(lambda: status_with(b"\x02", "non-finite"), timeout=10.0)
    assert ros.spin_until(lambda: len(cmds) == 2, proc="mpc_controller")
    safe = codecs.command_from_msg(cmds[1])
    assert safe == (bad.stamp_ns, e0.steering_angle, -params["mpc.safe_stop_deceleration"], 0.0)
    assert len(steps) == 1 and ros.procs["mpc_controller"].poll() is None  # no MPC step for it
    assert "safe command" in ros.log("mpc_controller")
    cmds.pop()
    sensors.publish(measurements[2])
    assert ros.spin_until(lambda: len(cmds) == 2, proc="mpc_controller")
    e1 = ref.step(received(measurements[2]))
    assert codecs.command_from_msg(cmds[1])[1:3] == (e1.steering_angle, e1.acceleration)
    sensors.publish(measurements[2])      # repeated stamp: the cached command, no second solve
    assert ros.spin_until(lambda: len(cmds) == 3)
    ros.spin_for(0.3)
    assert len(steps) == 2 and codecs.command_from_msg(cmds[2]) == codecs.command_from_msg(cmds[1])
    assert ros.spin_until(lambda: status_with(b"\x01", "lockstep repeat"), timeout=10.0)
    # odometry in the wrong frame: never used, but its stamp gets the safe command (no stall)
    odom, imu, steer = codecs.measurement_to_msgs(measurements[3])
    odom.header.frame_id = "odom"
    for pub, msg in zip(sensors.pubs, (odom, imu, steer)):
        pub.publish(msg)
    assert ros.spin_until(lambda: len(cmds) == 4, proc="mpc_controller")
    assert codecs.command_from_msg(cmds[3]) == (measurements[3].stamp_ns, e1.steering_angle,
                                                -params["mpc.safe_stop_deceleration"], 0.0)
    assert ros.spin_until(lambda: status_with(b"\x02", "wrong frame"), timeout=10.0)
    assert "frame_id 'odom'" in ros.log("mpc_controller")
    ros.spin_for(0.3)
    assert len(steps) == 2  # no MPC step for it
    n = len(health)
    assert ros.spin_until(lambda: len(health) >= n + 2, timeout=10.0)  # 1 Hz with nothing going on
    last = health[-1].status[0]
    assert last.level == b"\x00" and last.hardware_id == "path_tracking_mpc", last
    values = {kv.key: kv.value for kv in last.values}
    # MPC answers m0 and m2; safe answers the NaN one and the wrong-frame one
    assert values["answered"] == "2" and values["safe answers"] == "2", values
    assert values["lockstep repeats"] == "1", values
    # rejected input never moved the gate: the good copy of m3's stamp still gets its MPC step
    cmds.clear()
    sensors.publish(measurements[3])
    assert ros.spin_until(lambda: len(steps) == 3 and cmds, proc="mpc_controller")
    e3 = ref.step(received(measurements[3]))
    assert codecs.command_from_msg(cmds[-1])[1:3] == (e3.steering_angle, e3.acceleration)
    assert len(marks) == 1  # three MPC steps: markers on the first only (marker_every_steps 5)
    assert ros.stop("mpc_controller") == 0


def _call_set_parameters(ros, node_name: str, atomically: bool, values: dict):
    """Call /<node>/set_parameters (each parameter on its own) or set_parameters_atomically (all or
    none) with one request; returns the service's response."""
    from rcl_interfaces.srv import SetParameters, SetParametersAtomically
    from rclpy.parameter import Parameter

    srv, name = ((SetParametersAtomically, "set_parameters_atomically") if atomically
                 else (SetParameters, "set_parameters"))
    cli = ros.node.create_client(srv, f"/{node_name}/{name}")
    assert cli.wait_for_service(timeout_sec=20.0)
    msgs = [Parameter(k.replace("__", "."), value=v).to_parameter_msg() for k, v in values.items()]
    fut = cli.call_async(srv.Request(parameters=msgs))
    assert ros.spin_until(fut.done, timeout=20.0)
    ros.node.destroy_client(cli)
    return fut.result()


def _set_parameters(ros, node_name: str, **values):
    """/<node>/set_parameters; returns the SetParametersResult list."""
    return _call_set_parameters(ros, node_name, False, values).results


def _set_parameters_atomically(ros, node_name: str, **values):
    """/<node>/set_parameters_atomically; returns the one SetParametersResult."""
    return _call_set_parameters(ros, node_name, True, values).result


def test_controller_reads_the_measurements_only_once_it_can_answer_them(ros, params_file, scenario,
                                                                       measurements):
    """The launcher and the plant's autostart start the clock once the controller reads the
    measurements: that reader must come after the controller is built from the path, or a
    real-time lap's first ticks fall due while the path is still on its way."""
    from diagnostic_msgs.msg import DiagnosticArray
    from trajectory_msgs.msg import JointTrajectory

    health = ros.collect(DiagnosticArray, iface.TOPIC_DIAGNOSTICS)
    cmds = ros.collect(JointTrajectory, iface.TOPIC_COMMAND)
    sensors = SensorPublisher(ros)
    ros.start("mpc_controller", params_file, "mpc.mode:=beta")
    waiting = lambda: any(st.name == "/mpc_controller" and "waiting for" in st.message  # noqa: E731
                          for a in health for st in a.status)
    assert ros.spin_until(waiting, proc="mpc_controller")
    ros.spin_until(lambda: False, timeout=1.0)  # discovery has had its time
    assert [p.get_subscription_count() for p in sensors.pubs] == [0, 0, 0]
    publish_planning(ros, scenario)
    sensors.wait_matched()
    sensors.publish(measurements[0])
    assert ros.spin_until(lambda: cmds, proc="mpc_controller")
    assert codecs.command_from_msg(cmds[0])[0] == measurements[0].stamp_ns


def test_controller_live_tuning_applies_at_the_next_step(ros, params, params_file, scenario, measurements):
    """``ros2 param set`` over DDS: new weights and gains change the next command exactly as the
    in-process controller retuned the same way; invalid values and read-only names are refused."""
    from rcl_interfaces.msg import ParameterEvent
    from trajectory_msgs.msg import JointTrajectory

    from path_tracking_mpc.controller import PathTrackingController

    cmds = ros.collect(JointTrajectory, iface.TOPIC_COMMAND)
    events = ros.collect(ParameterEvent, "/parameter_events", rclpy.qos.qos_profile_parameter_events)
    sensors = SensorPublisher(ros)
    ros.start("mpc_controller", params_file, "mpc.mode:=beta")
    publish_planning(ros, scenario)
    sensors.wait_matched()
    base = params.with_overrides({"mpc.mode": "beta"})
    ref = PathTrackingController.from_params(base, scenario.track, scenario.profile)
    sensors.publish(measurements[0])
    assert ros.spin_until(lambda: cmds, proc="mpc_controller")
    assert codecs.command_from_msg(cmds[0])[1] == ref.step(received(measurements[0])).steering_angle
    # accepted: a double, an integer for a double (coerced), a gain, the slack weights
    results = _set_parameters(ros, "mpc_controller", mpc__weight_lateral=25.0, mpc__weight_heading=400,
                              speed_controller__kp=2.5, mpc__weight_slack=[1.0, 2.0, 3.0, 4.0])
    assert all(r.successful for r in results), [r.reason for r in results]
    # refused, with the reason: out of range, a cross-check, a parameter that shapes the QP
    refused = {name: _set_parameters(ros, "mpc_controller", **{name: v})[0] for name, v in [
        ("mpc__weight_lateral", -1.0),
        ("classifier__lateral_jerk_limits", [5.0, 1.0]), ("mpc__prediction_horizon", 5),
        ("mpc__weight_slack", [1.0, 2.0])]}
    assert not any(r.successful for r in refused.values()), refused
    assert "read-only" in refused["mpc__prediction_horizon"].reason
    # the shipped classifier weighs grip use and the curvature rate (Table 1's weights 0): without
    # both, set together, no weight is left
    atomic = _set_parameters_atomically(ros, "mpc_controller", classifier__grip_utilization_weight=0.0,
                                        classifier__curvature_rate_weight=0.0)
    assert not atomic.successful and "sum to 0" in atomic.reason
    assert "L1 < L2" in refused["classifier__lateral_jerk_limits"].reason
    assert "4 numbers" in refused["mpc__weight_slack"].reason
    tuned = base.with_overrides({"mpc.weight_lateral": 25.0, "mpc.weight_heading": 400.0,
                                 "speed_controller.kp": 2.5, "mpc.weight_slack": [1.0, 2.0, 3.0, 4.0]})
    ref.retune(tuned)
    sensors.publish(measurements[1])
    assert ros.spin_until(lambda: len(cmds) == 2, proc="mpc_controller")
    e1 = ref.step(received(measurements[1]))
    assert codecs.command_from_msg(cmds[1])[1:] == (e1.steering_angle, e1.acceleration, e1.front_force)
    untuned = PathTrackingController.from_params(base, scenario.track, scenario.profile)
    untuned.step(received(measurements[0]))
    assert untuned.step(received(measurements[1])).steering_angle != e1.steering_angle  # it did change
    log = ros.log("mpc_controller")
    assert "live tuning: mpc.weight_lateral 5.0 -> 25.0" in log and "live tuning applied" in log, log
    assert ros.spin_until(lambda: any(p.name == "mpc.weight_lateral" and p.value.double_value == 25.0
                                      for e in events for p in e.changed_parameters), timeout=10.0)
    assert ros.stop("mpc_controller") == 0


def test_controller_switched_waits_for_the_condition(ros, params, params_file, scenario, measurements):
    from sensor_msgs.msg import JointState
    from trajectory_msgs.msg import JointTrajectory

    from path_tracking_mpc.classifier import ConditionClassifier
    from path_tracking_mpc.controller import PathTrackingController

    cmds = ros.collect(JointTrajectory, iface.TOPIC_COMMAND)
    cond_pub = ros.node.create_publisher(JointState, iface.TOPIC_CONDITION, iface.data_qos())
    sensors = SensorPublisher(ros)
    ros.start("mpc_controller", params_file, "mpc.mode:=switched")
    publish_planning(ros, scenario)
    sensors.wait_matched()
    assert ros.spin_until(lambda: cond_pub.get_subscription_count() >= 1)
    m = received(measurements[0])
    sensors.publish(measurements[0])
    ros.spin_for(1.0)
    assert cmds == []
    cond = ConditionClassifier.from_params(params, scenario.track, scenario.profile).update(m)
    cond_pub.publish(codecs.condition_to_msg(cond))
    assert ros.spin_until(lambda: cmds, proc="mpc_controller")
    ref = PathTrackingController.from_params(params.with_overrides({"mpc.mode": "switched"}), scenario.track,
                                             scenario.profile)
    ref = ref.step(m, cond)
    assert codecs.command_from_msg(cmds[0])[1] == ref.steering_angle
    assert ros.stop("mpc_controller") == 0


def test_plant_publishes_initial_state_and_steps_once_per_command(ros, params, tmp_path):
    from nav_msgs.msg import Odometry
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import Imu, JointState
    from trajectory_msgs.msg import JointTrajectory
    from std_msgs.msg import String
    from std_srvs.srv import Trigger

    from path_tracking_mpc.measurement import as_transmitted
    from sim_plant import make_plant_for
    from path_tracking_mpc.scenario import Scenario

    short = params.with_overrides({"scenario.duration": 0.06})  # the end rule fires at measurement 3
    pfile = write_params_file(short, tmp_path / "short.yaml")
    odom = ros.collect(Odometry, iface.TOPIC_ODOMETRY)
    imu = ros.collect(Imu, iface.TOPIC_IMU)
    steer = ros.collect(JointState, iface.TOPIC_STEERING)
    clock = ros.collect(Clock, iface.TOPIC_CLOCK, iface.clock_qos())
    status = ros.collect(String, iface.TOPIC_STATUS, iface.latched_qos())
    cmd_pub = ros.node.create_publisher(JointTrajectory, iface.TOPIC_COMMAND, iface.data_qos())
    client = ros.node.create_client(Trigger, iface.SERVICE_START)
    ros.start("plant_simulator", pfile, "autostart:=false", "resend_period:=0.7")
    assert ros.spin_until(lambda: client.service_is_ready() and cmd_pub.get_subscription_count() >= 1,
                          proc="plant_simulator")
    ros.spin_for(0.5)
    assert odom == []  # not started yet
    fut = client.call_async(Trigger.Request())
    assert ros.spin_until(lambda: fut.done() and len(odom) and len(imu) and len(steer),
                          proc="plant_simulator")
    assert fut.result().success

    scen = Scenario.from_params(short)
    plant = make_plant_for(short)
    plant.reset(**scen.initial_state())

    def rx(i):
        return codecs.measurement_from_msgs(odom[i], imu[i], steer[i])

    assert rx(0) == as_transmitted(plant.measure())
    assert odom[0].header.frame_id == "map" and odom[0].child_frame_id == "base_link"
    assert codecs.header_stamp_ns(odom[0]) == 0
    assert ros.spin_until(lambda: status and status[-1].data == "running")
    # a command for another stamp does nothing; with no answer the plant resends measurement 0
    cmd_pub.publish(codecs.command_to_msg(12345, 0.01, 0.0, 0.0))
    assert ros.spin_until(lambda: min(len(odom), len(imu), len(steer)) >= 2, timeout=10.0)
    assert codecs.header_stamp_ns(odom[1]) == 0 and rx(1) == rx(0)
    def by_stamp(msgs, stamp):
        return next((x for x in msgs if codecs.header_stamp_ns(x) == stamp), None)

    ts_ns = round(short["mpc.sample_time"] * 1e9)
    for k, (d, a) in enumerate([(0.01, 0.5), (0.02, -0.5), (0.0, 0.0)]):
        cmd_pub.publish(codecs.command_to_msg(k * ts_ns, d, a, 0.0))
        plant.step(d, a, short["mpc.sample_time"])
        parts = (odom, imu, steer)
        assert ros.spin_until(lambda: all(by_stamp(p, (k + 1) * ts_ns) for p in parts))
        got = codecs.measurement_from_msgs(*(by_stamp(p, (k + 1) * ts_ns) for p in parts))
        assert got == as_transmitted(plant.measure())
    assert ros.spin_until(lambda: status and status[-1].data.startswith("finished"))
    assert status[-1].data == "finished:completed"
    assert codecs.header_stamp_ns(odom[-1]) == round(0.06 * 1e9)
    ros.spin_for(1.0)
    assert codecs.header_stamp_ns(odom[-1]) == round(0.06 * 1e9)  # no stepping after the end
    assert clock and clock[-1].clock.sec * 10**9 + clock[-1].clock.nanosec == round(0.06 * 1e9)
    assert ros.stop("plant_simulator") == 0


# --- (2) bad parameters: exit non-zero at start, naming the parameter ------------------------------

def _run_node(name: str, params_file, *extra: str, domain_id: int) -> subprocess.CompletedProcess:
    return subprocess.run(node_command(MODULES[name], name, params_file, list(extra)), capture_output=True,
                          text=True, env=child_env(domain_id), timeout=120)


@pytest.mark.parametrize("name, extra, needle", [
    ("condition_classifier", ["classifier.bogus_gain:=1.0"], "classifier.bogus_gain"),
    ("mpc_controller", ["mpc.prediction_horizon:=0"], "mpc.prediction_horizon"),
    ("plant_simulator", ["vehicle.mass:=-5.0"], "vehicle.mass"),
    ("path_publisher", ["scenario.track_file:=/nonexistent/track.csv"], "/nonexistent/track.csv"),
    ("mpc_controller", ["mpc.mode:=fancy"], "mpc.mode"),
])
def test_node_refuses_bad_parameter(name, extra, needle, params_file):
    with _lease() as domain:
        r = _run_node(name, params_file, *extra, domain_id=domain)
    assert r.returncode == 2, r.stdout + r.stderr
    assert needle in r.stdout + r.stderr


def test_node_refuses_an_old_plant_name_and_says_where_it_moved():
    with _lease() as domain:
        r = _run_node("plant_simulator", None, "plant.cg_height:=0.5", domain_id=domain)
    assert r.returncode == 2, r.stdout + r.stderr
    assert "plant.cg_height" in r.stdout + r.stderr and "vehicle.cg_height" in r.stdout + r.stderr


def test_node_reads_only_its_own_and_wildcard_sections(tmp_path):
    """A parameter file section for another node does not reach this one."""
    f = tmp_path / "other.yaml"
    f.write_text("mpc_controller:\n  ros__parameters:\n    classifier:\n      bogus: 1.0\n"
                 "/**:\n  ros__parameters:\n    classifier:\n      transient_threshold: 2.0\n")
    with _lease() as domain:
        r = _run_node("condition_classifier", f, domain_id=domain)
    out = r.stdout + r.stderr
    assert r.returncode == 2 and "classifier.transient_threshold" in out and "bogus" not in out, out


@pytest.mark.parametrize("name", sorted(MODULES))
def test_node_without_arguments_starts_with_the_shipped_config(ros, name, tmp_path):
    """``ros2 run path_tracking_mpc <node>`` with no arguments: the shipped parameter files,
    the node stays up and is in the graph; ``-p`` still overrides a value."""
    extra = ["mpc.weight_lateral:=7"] if name == "mpc_controller" else []
    log = tmp_path / f"{name}.log"
    with open(log, "w") as f:
        proc = subprocess.Popen([sys.executable, "-m", MODULES[name], "--ros-args",
                                 *sum((["-p", e] for e in extra), [])],
                                stdout=f, stderr=subprocess.STDOUT, env=child_env(ros.domain_id))
    try:
        assert ros.spin_until(lambda: name in ros.node.get_node_names() or proc.poll() is not None,
                              timeout=60.0)
        assert proc.poll() is None, log.read_text()
        assert name in ros.node.get_node_names()
        if name == "mpc_controller":
            # -p override (an integer, coerced) and the shipped value
            assert _double_params(ros, name, ["mpc.weight_lateral", "mpc.weight_heading"]) == [7.0, 1000.0]
    finally:
        _terminate(proc)


def _double_params(ros, node: str, names: list[str]) -> list[float]:
    """The values of ``names`` on ``node``, through its get_parameters service."""
    from rcl_interfaces.srv import GetParameters

    cli = ros.node.create_client(GetParameters, f"/{node}/get_parameters")
    assert cli.wait_for_service(timeout_sec=20.0)
    fut = cli.call_async(GetParameters.Request(names=names))
    assert ros.spin_until(fut.done, timeout=20.0)
    return [v.double_value for v in fut.result().values]


def _terminate(proc) -> None:
    proc.terminate()
    try:
        proc.wait(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()


def test_loop_container_without_arguments_composes_the_three_nodes(ros, tmp_path):
    """``ros2 run path_tracking_mpc loop_container``: the plant, the classifier and the controller
    in one process, each under its own name in the graph, with the shipped parameters; a
    ``-p NODE:NAME:=V`` reaches that node; a bad value of any of them exits 2 naming it."""
    module = "path_tracking_mpc.nodes.loop_container"
    names = {"plant_simulator", "condition_classifier", "mpc_controller"}
    log = tmp_path / "loop_container.log"
    with open(log, "w") as f:
        proc = subprocess.Popen([sys.executable, "-m", module, "--ros-args", "-p",
                                 "mpc_controller:mpc.weight_lateral:=7"],
                                stdout=f, stderr=subprocess.STDOUT, env=child_env(ros.domain_id))
    try:
        assert ros.spin_until(lambda: names <= set(ros.node.get_node_names()) or proc.poll() is not None,
                              timeout=60.0)
        assert proc.poll() is None, log.read_text()
        names = ["mpc.weight_lateral", "mpc.weight_heading"]
        assert _double_params(ros, "mpc_controller", names) == [7.0, 1000.0]
    finally:
        _terminate(proc)
    # exit 0, or a teardown hung in rclpy and cut by the node's own bound (docs/faults.md)
    assert stopped_cleanly(proc.returncode, log.read_text()), log.read_text()
    r = subprocess.run([sys.executable, "-m", module, "--ros-args", "-p", "classifier.buffer_time:=-1.0"],
                       env=child_env(ros.domain_id), capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "classifier.buffer_time" in r.stdout + r.stderr, r.stdout + r.stderr


class _lease:
    def __enter__(self) -> int:
        self.lease = pick_domain_id()
        return self.lease.domain_id

    def __exit__(self, *exc) -> None:
        self.lease.release()



def test_plant_refuses_commands_for_measurements_it_has_not_published(ros, params, tmp_path):
    """Real time: a well-formed command stamped ahead of the plant's newest measurement answers
    nothing this plant published (junk, or another loop's); it is refused and never applied, so
    the car on the straight keeps going straight and the watchdog brakes it."""
    from nav_msgs.msg import Odometry
    from trajectory_msgs.msg import JointTrajectory

    odom = ros.collect(Odometry, iface.TOPIC_ODOMETRY)
    pub = ros.node.create_publisher(JointTrajectory, iface.TOPIC_COMMAND, iface.data_qos())
    straight = params.with_overrides({"scenario.duration": 10.0,
                                      "scenario.track_file": "tracks/straight.csv"})
    ros.start("plant_simulator", write_params_file(straight, tmp_path / "s.yaml"), "lockstep:=false",
              "min_subscribers:=0")
    assert ros.spin_until(lambda: len(odom) > 5 and pub.get_subscription_count() > 0, proc="plant_simulator")
    for k in range(40):  # 0.3 rad of steering for stamps 1000 s ahead
        pub.publish(codecs.command_to_msg(int(1e12 + k * 2e7), 0.3, 0.0, 0.0))
        ros.spin_for(0.02)
    assert ros.spin_until(lambda: len(odom) > 100, proc="plant_simulator")
    assert max(abs(m.twist.twist.angular.z) for m in odom) < 1e-6  # never steered
    assert "no such measurement was published yet" in ros.log("plant_simulator")
    assert ros.stop("plant_simulator") == 0


def test_plant_watchdog_brakes_to_a_stop_without_commands(ros, params, tmp_path):
    """Real time, no controller (or a dead one): after plant.command_timeout without a valid
    command the plant holds the steering and brakes; it stands still within 3 s of sim time, with
    |e| growing less than 1 m, and says so on /plant/status and /diagnostics."""
    from diagnostic_msgs.msg import DiagnosticArray
    from nav_msgs.msg import Odometry
    from std_msgs.msg import String

    from path_tracking_mpc.scenario import Scenario

    odom = ros.collect(Odometry, iface.TOPIC_ODOMETRY)
    status = ros.collect(String, iface.TOPIC_STATUS, iface.latched_qos())
    health = ros.collect(DiagnosticArray, iface.TOPIC_DIAGNOSTICS)
    # on a straight: no command ever came, so the held steering is the start's 0 rad
    long = params.with_overrides({"scenario.duration": 10.0, "scenario.track_file": "tracks/straight.csv",
                                  "scenario.initial_lateral_offset": 0.2})
    ros.start("plant_simulator", write_params_file(long, tmp_path / "long.yaml"), "lockstep:=false",
              "min_subscribers:=0")
    # /plant/status is latched with depth 1: a reader matched late (a loaded machine: seen once,
    # discovery after the car had stopped) gets only the last state, already watchdog_stopped
    watchdog = (iface.STATUS_WATCHDOG, iface.STATUS_WATCHDOG_STOPPED)
    assert ros.spin_until(lambda: any(s.data in watchdog for s in status), proc="plant_simulator")
    timeout = params["plant.command_timeout"]

    def sim_t(msg):
        return codecs.header_stamp_ns(msg) / 1e9

    assert ros.spin_until(lambda: odom and sim_t(odom[-1]) > timeout + 3.0, proc="plant_simulator")
    scen = Scenario.from_params(long)
    e = [abs(scen.track.project(m.pose.pose.position.x, m.pose.pose.position.y).lateral_error) for m in odom]
    stopped = [m for m in odom if sim_t(m) >= timeout + 3.0]
    assert stopped and abs(stopped[0].twist.twist.linear.x) < 0.1, stopped[0].twist.twist.linear.x
    assert max(e) - e[0] < 1.0
    # the standstill is announced (the launcher waits for it before it takes a stack down)
    assert ros.spin_until(lambda: status and status[-1].data == iface.STATUS_WATCHDOG_STOPPED, timeout=5.0)
    assert ros.spin_until(lambda: any(st.name == "/plant_simulator" and st.level == b"\x02" and "watchdog" in
                                      st.message for a in health for st in a.status), timeout=10.0)
    assert ros.stop("plant_simulator") == 0


def test_nodes_with_other_shared_parameters_than_the_path_publisher_refuse_naming_the_key(ros, params,
                                                                                         tmp_path):
    """One graph, two scenario files: the plant started with another scenario name and the
    controller with another car than the path publisher refuse the lap, each naming the key, on
    its console, /plant/status and /diagnostics (ERROR)."""
    from diagnostic_msgs.msg import DiagnosticArray
    from std_msgs.msg import String

    status = ros.collect(String, iface.TOPIC_STATUS, iface.latched_qos())
    diags = ros.collect(DiagnosticArray, iface.TOPIC_DIAGNOSTICS, iface.DIAGNOSTICS_QOS.profile())
    other_scenario = write_params_file(params.with_overrides({"scenario.name": "aggressive"}),
                                       tmp_path / "aggressive.yaml")
    other_car = write_params_file(params.with_overrides({"vehicle.mass": params["vehicle.mass"] + 100.0}),
                                  tmp_path / "heavier.yaml")
    ros.start("path_publisher", write_params_file(params, tmp_path / "normal.yaml"))
    ros.start("plant_simulator", other_scenario, "min_subscribers:=0")
    ros.start("mpc_controller", other_car)
    want = "parameter 'scenario.name' differs: plant_simulator 'aggressive', path_publisher 'circle'"

    def plant_error() -> bool:
        return any(st.name == "/plant_simulator" and st.level == bytes([2]) and want in st.message
                   for a in diags for st in a.status)

    assert ros.spin_until(lambda: any(m.data == f"{iface.STATUS_REFUSED}:{want}" for m in status)
                          and plant_error(), proc="plant_simulator")
    heavier = "parameter 'vehicle.mass' differs: mpc_controller"
    assert ros.spin_until(lambda: heavier in ros.log("mpc_controller"), proc="mpc_controller")
    assert f"refusing to run the lap: {want}" in ros.log("plant_simulator")


def test_nodes_of_another_launch_are_refused_naming_both_run_ids(ros, params, tmp_path):
    """Issue 22, item 2: a plant of one launch (run id A) beside the path publisher of another
    (run id B, same scenario otherwise) refuses the lap naming both ids, first of all keys."""
    from std_msgs.msg import String

    status = ros.collect(String, iface.TOPIC_STATUS, iface.latched_qos())
    pfile = write_params_file(params, tmp_path / "same.yaml")
    ros.start("path_publisher", pfile, f"{RUN_ID_KEY}:=run-bbbbbbbbbbbb")
    ros.start("plant_simulator", pfile, "min_subscribers:=0", f"{RUN_ID_KEY}:=run-aaaaaaaaaaaa")
    want = ("another run in this domain: plant_simulator is of run-aaaaaaaaaaaa, "
            "path_publisher of run-bbbbbbbbbbbb")
    assert ros.spin_until(lambda: any(m.data == f"{iface.STATUS_REFUSED}:{want}" for m in status),
                          proc="plant_simulator")
    assert f"refusing to run the lap: {want}" in ros.log("plant_simulator")


def _call_reset(ros, node_name: str):
    from std_srvs.srv import Trigger

    client = ros.node.create_client(Trigger, f"/{node_name}/reset")
    assert ros.spin_until(client.service_is_ready), f"/{node_name}/reset not served"
    future = client.call_async(Trigger.Request())
    assert ros.spin_until(future.done)
    return future.result()


def test_a_plant_killed_and_restarted_mid_run_completes_the_next_lap_and_reset_restarts(ros, params,
                                                                                      tmp_path):
    """Lockstep, switched: the plant is killed mid-lap and a new one starts at t=0; the classifier
    and the controller notice the time jump back, start over (WARN on /diagnostics) and the new
    lap completes. Then ``~/reset`` on the plant runs another lap, and on the controller says
    'reset on request'."""
    from diagnostic_msgs.msg import DiagnosticArray
    from std_msgs.msg import Float64MultiArray, String

    lap = params.with_overrides({"scenario.duration": 15.0})
    pfile = write_params_file(lap, tmp_path / "lap.yaml")
    status = ros.collect(String, iface.TOPIC_STATUS, iface.latched_qos())
    timing = ros.collect(Float64MultiArray, iface.TOPIC_TIMING, iface.latched_qos())
    diags = ros.collect(DiagnosticArray, iface.TOPIC_DIAGNOSTICS, iface.DIAGNOSTICS_QOS.profile())
    for name in ("path_publisher", "condition_classifier", "mpc_controller"):
        ros.start(name, pfile)
    ros.start("plant_simulator", pfile, "min_subscribers:=2")
    # mid-lap: the plant's 1 Hz /plant/timing is past t = 1 s
    assert ros.spin_until(lambda: any(codecs.timing_from_msg(t)["sim_time"] > 1.0 for t in timing),
                          proc="plant_simulator")
    ros.procs["plant_simulator"].kill()
    ros.procs["plant_simulator"].wait()
    status.clear()
    ros.start("plant_simulator", pfile, "min_subscribers:=2")
    finished = f"{iface.STATUS_FINISHED}:completed"
    assert ros.spin_until(lambda: any(m.data == finished for m in status), proc="plant_simulator"), \
        ros.log("plant_simulator")[-2000:]
    for name in ("condition_classifier", "mpc_controller"):
        assert "reset: time jumped back from t=" in ros.log(name)

    def warned(node: str, text: str) -> bool:
        return any(st.name == f"/{node}" and st.level == bytes([1]) and text in st.message
                   for a in diags for st in a.status)

    assert ros.spin_until(lambda: warned("mpc_controller", "reset: time jumped back"))
    # ~/reset on the plant: a new lap from t=0, which the others follow again
    status.clear()
    assert _call_reset(ros, "plant_simulator").success
    assert ros.spin_until(lambda: any(m.data == finished for m in status), proc="plant_simulator")
    assert ros.log("mpc_controller").count("reset: time jumped back from t=") == 2
    result = _call_reset(ros, "mpc_controller")
    assert result.success
    assert ros.spin_until(lambda: warned("mpc_controller", "reset on request"))


# --- late joiners: every latched topic reaches a subscriber that joins at any time -------------------
def test_latched_topics_reach_a_subscriber_that_joins_late(ros, params_file, scenario):
    """Each latched topic's publishers are transient local (LATCHED_QOS keeps >= 1 message); a
    subscriber created seconds after the path publisher published gets the track, the path, the
    speed profile, the road markers and one run identity per node."""
    from diagnostic_msgs.msg import DiagnosticArray
    from nav_msgs.msg import Path as PathMsg
    from rclpy.qos import DurabilityPolicy
    from std_msgs.msg import Float64MultiArray
    from visualization_msgs.msg import MarkerArray

    from path_tracking_mpc.ros import markers
    from path_tracking_mpc.ros.identity import reader_qos

    assert iface.LATCHED_QOS.depth >= 1
    early = ros.collect(Float64MultiArray, iface.TOPIC_TRACK, iface.latched_qos())
    ros.start("path_publisher", params_file)
    ros.start("plant_simulator", params_file, "autostart:=false")
    assert ros.spin_until(lambda: early, proc="path_publisher")

    def publishers(topic):
        return ros.node.get_publishers_info_by_topic(iface.resolve(topic))

    assert ros.spin_until(lambda: all(publishers(t) for t in iface.LATCHED_TOPICS), proc="plant_simulator")
    for topic in iface.LATCHED_TOPICS:
        for info in publishers(topic):
            assert info.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL, (topic, info.node_name)
    ros.spin_for(5.0)  # long after the one publication
    late = {topic: ros.collect(cls, topic, iface.latched_qos()) for topic, cls in [
        (iface.TOPIC_TRACK, Float64MultiArray), (iface.TOPIC_PATH, PathMsg),
        (iface.TOPIC_SPEED_PROFILE, Float64MultiArray), (iface.TOPIC_ROAD_MARKERS, MarkerArray)]}
    # one message per publishing node: a depth-1 reader would keep only the last to arrive
    late[iface.TOPIC_RUN_IDENTITY] = ros.collect(DiagnosticArray, iface.TOPIC_RUN_IDENTITY, reader_qos())

    def nodes_identified():
        return {s.name for m in late[iface.TOPIC_RUN_IDENTITY] for s in m.status}

    assert ros.spin_until(lambda: all(late.values()) and len(nodes_identified()) >= 2), \
        {t: len(v) for t, v in late.items()}
    rebuilt, sent = (codecs.track_from_msg(m).to_samples() for m in (late[iface.TOPIC_TRACK][0], early[0]))
    assert all(np.array_equal(rebuilt[k], v) for k, v in sent.items())
    assert nodes_identified() == {"/path_publisher", "/plant_simulator"}
    # the road: centre line and edges at +-ROAD_HALF_WIDTH of the scenario's track, in map
    road = late[iface.TOPIC_ROAD_MARKERS][0].markers
    lines = markers.road_lines(scenario.track)
    assert [m.header.frame_id for m in road] == [iface.MAP_FRAME] * 3
    for m, key in zip(road, ("centre", "left", "right")):
        assert np.array_equal([(p.x, p.y) for p in m.points], lines[key]), key


def _foxglove_port(ros) -> int:
    import re

    found = []

    def port_logged() -> bool:
        found[:] = re.findall(r"ws://127\.0\.0\.1:(\d+)", ros.log("foxglove_live"))
        return bool(found)

    assert ros.spin_until(port_logged, proc="foxglove_live"), ros.log("foxglove_live")
    return int(found[0])


def test_foxglove_client_joining_late_gets_the_latched_road(ros, params_file, scenario):
    """The bridge alone, fed by the path publisher: a Foxglove client connecting ~10 s after the one
    publication is offered only channels that have data (no odometry without a plant) and, on
    subscribing, receives the track (rebuilt bit for bit), the path and the speed profile."""
    import asyncio
    import json
    import struct

    pytest.importorskip("foxglove")
    websockets = pytest.importorskip("websockets")
    from std_msgs.msg import Float64MultiArray
    from rclpy.serialization import deserialize_message

    tracks = ros.collect(Float64MultiArray, iface.TOPIC_TRACK, iface.latched_qos())
    ros.start("foxglove_live", None, "port:=0")
    port = _foxglove_port(ros)
    ros.start("path_publisher", params_file)
    assert ros.spin_until(lambda: tracks, proc="path_publisher")
    ros.spin_for(10.0)  # the client joins long after the path publisher published and the bridge forwarded
    wanted = [iface.resolve(t) for t in (iface.TOPIC_TRACK, iface.TOPIC_PATH, iface.TOPIC_SPEED_PROFILE)]

    async def client():
        async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"]) as ws:
            channels = {}
            while not all(t in channels for t in wanted):
                msg = json.loads(await asyncio.wait_for(ws.recv(), WAIT))
                if msg.get("op") == "advertise":
                    channels.update({c["topic"]: c for c in msg["channels"]})
            subscriptions = dict(enumerate(wanted, start=1))
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": sub_id, "channelId": channels[topic]["id"]}
                for sub_id, topic in subscriptions.items()]}))
            got = {}
            while len(got) < len(wanted):
                data = await asyncio.wait_for(ws.recv(), WAIT)
                # message data: op 1, subscription id, log time, the CDR bytes
                if isinstance(data, bytes) and data[0] == 1:
                    got.setdefault(subscriptions[struct.unpack_from("<I", data, 1)[0]], data[13:])
            return channels, got

    channels, got = asyncio.run(client())
    assert iface.resolve(iface.TOPIC_ODOMETRY) not in channels, sorted(channels)
    track = codecs.track_from_msg(deserialize_message(got[iface.resolve(iface.TOPIC_TRACK)],
                                                      Float64MultiArray))
    for k, v in scenario.track.to_samples().items():
        assert np.array_equal(track.to_samples()[k], v), k
    assert codecs.profile_from_msg(deserialize_message(got[iface.resolve(iface.TOPIC_SPEED_PROFILE)],
                                                       Float64MultiArray)) == scenario.profile


def test_foxglove_bridge_forgets_the_identity_of_a_node_that_is_gone(ros, params_file):
    """A dead node's run identity is not re-sent to clients that join later: the bridge drops it
    once the node no longer publishes it (and not while it does)."""
    pytest.importorskip("foxglove")
    ros.start("foxglove_live", None, "port:=0")
    _foxglove_port(ros)
    ros.start("path_publisher", params_file)
    forgotten = "/path_publisher no longer publishes /run/identity"
    ros.spin_for(4.0)  # the identity forwarded, and more than two of the bridge's 1 Hz looks
    assert forgotten not in ros.log("foxglove_live")
    ros.stop("path_publisher")
    assert ros.spin_until(lambda: forgotten in ros.log("foxglove_live"), timeout=15.0,
                          proc="foxglove_live"), ros.log("foxglove_live")
