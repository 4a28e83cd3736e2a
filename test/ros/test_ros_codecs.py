"""The codecs of the typed per-step topic (no ROS graph needed, the message packages only)."""

from __future__ import annotations

import math

import pytest

pytest.importorskip("std_msgs")

from path_tracking_mpc.ros import codecs, interface as iface  # noqa: E402


@pytest.mark.parametrize("status", ["solved", "solved inaccurate", "fallback: iteration limit",
                                    "fallback: maximum iterations reached", "fallback: primal infeasible"])
def test_qp_status_codes_round_trip(status):
    assert codecs.qp_status_name(codecs.qp_status_code(status)) == status


def test_unknown_qp_status_has_its_own_code():
    assert codecs.qp_status_code("daqp exit flag 7") == iface.UNKNOWN_QP_STATUS
    assert codecs.qp_status_name(codecs.qp_status_code("fallback: daqp exit flag 7")) == "fallback: unknown"
    codes = list(iface.QP_STATUS_CODES.values())
    assert len(set(codes)) == len(codes) and max(codes) < iface.FALLBACK_CODE_OFFSET


def test_every_daqp_and_osqp_status_is_in_the_table():
    from path_tracking_mpc.qp_solvers import DAQP_EXIT_FLAGS, OSQP_SOLVED_STATUSES

    for s in [*DAQP_EXIT_FLAGS.values(), *OSQP_SOLVED_STATUSES]:
        assert s in iface.QP_STATUS_CODES, s


def test_mpc_step_row_round_trips_a_command():
    from path_tracking_mpc.config import load_scenario_params
    from path_tracking_mpc.studies.runner import run_closed_loop

    res = run_closed_loop(load_scenario_params("circle").with_overrides({"scenario.duration": 0.1}),
                          mode="beta")
    cmd = res.commands[3]
    row = codecs.mpc_step_from_msg(codecs.mpc_step_to_msg(cmd, cmd.stamp_ns))
    assert row["stamp_ns"] == cmd.stamp_ns and row["qp_status"] == cmd.solution.status
    assert row["tracking_error"] == "beta" and math.isnan(row["alpha"])
    assert row["solve_time_ms"] == 1e3 * cmd.solution.solve_time
    assert (row["station"], row["lateral_error"], row["heading_error"]) == (
        cmd.station, cmd.lateral_error, cmd.heading_error)
    assert (row["steering_angle"], row["acceleration"], row["front_lateral_force"]) == (
        cmd.steering_angle, cmd.acceleration, cmd.front_force)
    assert math.isnan(row["beta_ss_weight"])     # a fixed mode has no y3 weight
    with pytest.raises(ValueError, match="layout"):
        codecs.mpc_step_from_msg(codecs.utilization_to_msg(0, 0.1, 0.2))


def test_mpc_step_carries_the_switched_weight_and_old_rows_still_decode():
    """beta_ss_weight: the w the switched controller used (0 y2, 1 y3, between on a ramp of
    mpc.switch_weight_rate, 2 1/s: 0.04 a step); a row of a bag before the column decodes, w NaN."""
    from dataclasses import replace

    from path_tracking_mpc.config import load_scenario_params
    from path_tracking_mpc.controller import PathTrackingController
    from path_tracking_mpc.scenario import Scenario
    from path_tracking_mpc.studies.runner import run_closed_loop

    params = load_scenario_params("normal").with_overrides(
        {"scenario.duration": 0.5, "mpc.switch_law": "hard", "mpc.switch_weight_rate": 2.0})
    ref = run_closed_loop(params, mode="switched")
    scen = Scenario.from_params(params)
    ctl = PathTrackingController.from_params(params, scen.track, scen.profile)
    cmds = [ctl.step(m, replace(c, transient=k >= 3, alpha=float(k >= 3)))
            for k, (m, c) in enumerate(zip(ref.measurements[:8], ref.conditions[:8]))]
    rows = [codecs.mpc_step_from_msg(codecs.mpc_step_to_msg(c, c.stamp_ns)) for c in cmds]
    assert [round(r["beta_ss_weight"], 12) for r in rows] == [0.0, 0.0, 0.0, 0.04, 0.08, 0.12, 0.16, 0.2]
    assert [r["tracking_error"] for r in rows] == ["beta"] * 3 + ["blend"] * 5
    before = iface.MPC_STEP_LABEL_BEFORE_WEIGHT
    assert before + ",beta_ss_weight" == iface.MPC_STEP_LABEL
    old = codecs.row_msg(before, codecs.mpc_step_row(cmds[4], cmds[4].stamp_ns)[:-1])
    row = codecs.mpc_step_from_msg(old)
    assert math.isnan(row["beta_ss_weight"]) and row["tracking_error"] == "blend"
    assert row["station"] == cmds[4].station


def test_old_per_step_diagnostics_strings_still_parse():
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

    arr = DiagnosticArray()
    arr.header.stamp.sec, arr.header.stamp.nanosec = 1, 20_000_000
    arr.status = [DiagnosticStatus(name="mpc_controller", values=[
        KeyValue(key="solve_time_ms", value="0.25"), KeyValue(key="qp_status", value="solved"),
        KeyValue(key="iterations", value="3"), KeyValue(key="station", value="12.5")])]
    v = codecs.legacy_diagnostics_values(arr)
    assert v == {"stamp_ns": 1_020_000_000, "solve_time_ms": 0.25, "qp_status": "solved", "iterations": 3,
                 "station": 12.5}


def test_implausible_inputs_are_refused_by_name():
    """A finite but absurd measurement is not used (the gate rejects it like NaN); an absurd
    track or profile message is refused naming the sample, so it never replaces a good one."""
    import numpy as np
    import pytest

    from path_tracking_mpc.ros import codecs
    from path_tracking_mpc.measurement import Measurement
    from path_tracking_mpc.ros.lockstep import LockstepGate
    from path_tracking_mpc.speed_profile import SpeedProfile
    from path_tracking_mpc.track import Track

    good = Measurement(stamp_ns=0, x=1.0, y=2.0, yaw=0.1, vx=20.0, vy=0.1, yaw_rate=0.2, ax=0.0, ay=4.0,
                       steering_angle=0.02)
    assert good.implausible_field() is None
    from dataclasses import replace

    for field, value in (("vx", 1e300), ("yaw_rate", -50.0), ("steering_angle", 3.0), ("x", float("inf"))):
        assert replace(good, **{field: value}).implausible_field() == field
        gate = LockstepGate(lambda msg: None)
        assert gate.admit(replace(good, **{field: value}, stamp_ns=1)) == LockstepGate.NON_FINITE
    s = np.linspace(0.0, 10.0, 11)
    track = Track.from_samples(s=s, x=s.copy(), y=np.zeros(11), heading=np.zeros(11),
                               curvature=np.where(s == 4.0, 5.0, 0.0))
    with pytest.raises(ValueError, match="track sample 4: curvature 5.0"):
        codecs.track_from_msg(codecs.track_to_msg(track))
    prof = SpeedProfile(s, np.where(s == 7.0, 1e6, 20.0), np.zeros(11))
    with pytest.raises(ValueError, match="speed profile point 7: speed"):
        codecs.profile_from_msg(codecs.profile_to_msg(prof))


def _track():
    from path_tracking_mpc.config import load_scenario_params
    from path_tracking_mpc.scenario import Scenario

    return Scenario.from_params(load_scenario_params("circle")).track


def _condition(stamp_ns=1_020_000_000):
    from path_tracking_mpc.classifier import Condition

    # every variable (classifier.VARIABLES): Table 1's four, then the candidates
    return Condition(stamp_ns, 0.625, True, (0.1, 0.2, 0.03, 0.04, 6.5, 0.71, 0.012, 0.004, 21.5, 0.83),
                     (math.nan,) * 10, (1.5, -2.5, 0.01, -0.02, 7.0, 0.8, 0.013, 0.005, 21.0, 0.86), True)


def _old_row(c) -> list[float]:
    """The condition as the one-row matrix of bags before the JointState (CONDITION_LABEL)."""
    return [float(c.stamp_ns), *codecs.condition_values(c)]


def test_condition_is_a_stamped_joint_state_of_named_values():
    from sensor_msgs.msg import JointState

    c = _condition()
    msg = codecs.condition_to_msg(c)
    assert isinstance(msg, JointState)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (1, 20_000_000)
    assert list(msg.name) == list(iface.CONDITION_NAMES)
    named = dict(zip(msg.name, msg.position))
    assert (named["alpha"], named["switch_flag"], named["updated"]) == (0.625, 1.0, 1.0)
    assert named["rms_yaw_acceleration"] == c.rms[0] and named["planned_grip_utilization"] == c.raw[-1]
    assert len(msg.velocity) == len(msg.name) and all(math.isnan(v) for v in msg.velocity)
    back = codecs.condition_from_msg(msg)
    assert (back.stamp_ns, back.alpha, back.transient, back.rms, back.raw, back.updated) == (
        c.stamp_ns, c.alpha, c.transient, c.rms, c.raw, c.updated)
    assert codecs.message_stamp_ns(msg) == c.stamp_ns
    # read by name: another order gives the same condition
    msg.name, msg.position = list(reversed(msg.name)), list(reversed(msg.position))
    assert codecs.condition_from_msg(msg).raw == c.raw
    with pytest.raises(ValueError, match="names"):
        codecs.condition_from_msg(JointState(name=["alpha", "x"], position=[0.1, 0.2]))
    with pytest.raises(ValueError, match="names"):   # one value short
        codecs.condition_from_msg(JointState(name=list(iface.CONDITION_NAMES), position=[0.0] * 3))
    with pytest.raises(ValueError, match="command"):
        codecs.command_from_msg(codecs.condition_to_msg(c))      # a condition is not a command
    with pytest.raises(ValueError, match="condition"):
        codecs.condition_from_msg(codecs.command_to_msg(3, 0.1, 0.2, 0.3))
    with pytest.raises(ValueError, match="stamp_ns"):
        codecs.message_stamp_ns(codecs.track_to_msg(_track()))


def test_condition_encoder_bytes_are_the_message_rclpy_would_serialize():
    """ConditionEncoder's bytes decode with rclpy to condition_to_msg's message and end at the
    standard CDR end (no trailing pad after the empty effort: rosbags reads them)."""
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import JointState

    from path_tracking_mpc.ros.cdr import joint_state_size

    enc = codecs.ConditionEncoder()
    for c in (_condition(), _condition(7_000_000_000_123)):
        raw = enc.encode(c)
        assert len(raw) == joint_state_size(serialize_message(codecs.condition_to_msg(c)))
        got = deserialize_message(raw, JointState)
        want = codecs.condition_to_msg(c)
        assert (got.header, list(got.name), list(got.position)) == (want.header, list(want.name),
                                                                   list(want.position))
        back = codecs.condition_from_msg(raw)
        assert (back.stamp_ns, back.alpha, back.rms, back.raw) == (c.stamp_ns, c.alpha, c.rms, c.raw)


def test_condition_of_a_bag_of_the_one_row_matrix_still_decodes():
    c = _condition()
    old = codecs.row_msg(iface.CONDITION_LABEL, _old_row(c))
    back = codecs.condition_from_msg(old)
    assert (back.stamp_ns, back.alpha, back.transient, back.rms, back.raw, back.updated) == (
        c.stamp_ns, c.alpha, c.transient, c.rms, c.raw, c.updated)
    with pytest.raises(ValueError, match="layout"):
        codecs.condition_from_msg(codecs.row_msg(iface.COMMAND_LABEL, [1.0, 2.0, 3.0, 4.0]))


def test_command_is_a_stamped_joint_trajectory_with_named_joints():
    from trajectory_msgs.msg import JointTrajectory

    cmd = codecs.command_to_msg(3_000_000_020, -0.031, 1.25, -2100.5)
    assert isinstance(cmd, JointTrajectory)
    assert (cmd.header.stamp.sec, cmd.header.stamp.nanosec) == (3, 20)
    assert cmd.header.frame_id == iface.BASE_FRAME
    assert list(cmd.joint_names) == [iface.STEERING_JOINT, iface.LONGITUDINAL_JOINT]
    (point,) = cmd.points
    assert point.positions[0] == -0.031 and point.accelerations[1] == 1.25 and point.effort[0] == -2100.5
    not_commanded = [point.positions[1], *point.velocities, point.accelerations[0], point.effort[1]]
    assert len(not_commanded) == 5 and all(math.isnan(v) for v in not_commanded)
    assert codecs.command_from_msg(cmd) == (3_000_000_020, -0.031, 1.25, -2100.5)
    assert codecs.message_stamp_ns(cmd) == 3_000_000_020
    cmd.joint_names = ["x", iface.LONGITUDINAL_JOINT]
    with pytest.raises(ValueError, match="joint_names"):
        codecs.command_from_msg(cmd)
    cmd = codecs.command_to_msg(1, 0.0, 0.0, 0.0)
    cmd.points = []
    with pytest.raises(ValueError, match="no trajectory point"):
        codecs.command_from_msg(cmd)
    cmd = codecs.command_to_msg(1, 0.0, 0.0, 0.0)
    cmd.points[0].accelerations = [0.5]
    with pytest.raises(ValueError, match="accelerations"):
        codecs.command_from_msg(cmd)


def test_command_of_older_bags_still_decodes():
    """The one-row matrix (COMMAND_LABEL) of bags before the JointTrajectory."""
    old = codecs.row_msg(iface.COMMAND_LABEL, [3_000_000_020, -0.031, 1.25, -2100.5])
    assert codecs.command_from_msg(old) == (3_000_000_020, -0.031, 1.25, -2100.5)
    with pytest.raises(ValueError, match="layout"):
        codecs.command_from_msg(codecs.row_msg("stamp_ns,steering_angle", [1.0, 2.0]))


def test_command_encoder_bytes_are_the_message_rclpy_would_serialize():
    from rclpy.serialization import deserialize_message, serialize_message
    from trajectory_msgs.msg import JointTrajectory

    enc = codecs.CommandEncoder()
    for stamp, steer, accel, force in ((7, 0.1, -2.0, 30.0), (1_234_567_891_011, -0.4, 3.5, -1e4)):
        raw = enc.encode(stamp, steer, accel, force)
        # equal but for alignment padding (rclpy leaves those bytes uninitialised)
        assert len(raw) == len(serialize_message(codecs.command_to_msg(stamp, steer, accel, force)))
        got = deserialize_message(raw, JointTrajectory)
        assert codecs.command_from_msg(got) == (stamp, steer, accel, force)
        assert (got.header.frame_id, list(got.joint_names)) == (iface.BASE_FRAME, list(iface.COMMAND_JOINTS))
        assert math.isnan(got.points[0].positions[1]) and math.isnan(got.points[0].effort[1])
        assert codecs.command_from_msg(raw) == (stamp, steer, accel, force)


def test_condition_columns_are_the_v1_layout_then_the_candidates():
    """The first 12 columns are the layout before the candidate variables, unchanged; the
    candidates' RMS and values follow, in classifier.CANDIDATE_VARIABLES order."""
    from path_tracking_mpc.classifier import CANDIDATE_VARIABLES

    c = _condition()
    row = _old_row(c)
    assert iface.CONDITION_LABEL.startswith(iface.CONDITION_LABEL_V1 + ",")
    assert len(iface.CONDITION_LABEL_V1.split(",")) == 12
    assert iface.CONDITION_LABEL.split(",")[12:] == [*(f"rms_{v}" for v in CANDIDATE_VARIABLES),
                                                     *CANDIDATE_VARIABLES]
    assert row == [1_020_000_000.0, 0.625, 1.0, 1.0, *c.rms[:4], *c.raw[:4], *c.rms[4:], *c.raw[4:]]


def test_condition_of_a_bag_before_the_candidates_still_decodes():
    """A V1 row (Table 1's four): the candidates come back NaN, memberships recomputed for all."""
    from path_tracking_mpc.classifier import membership
    from path_tracking_mpc.config import load_scenario_params

    c = _condition()
    v1 = codecs.row_msg(iface.CONDITION_LABEL_V1, _old_row(c)[:12])
    params = load_scenario_params("normal")
    back = codecs.condition_from_msg(v1, params.classifier)
    assert (back.stamp_ns, back.alpha, back.transient, back.updated) == (c.stamp_ns, c.alpha, True, True)
    assert back.rms[:4] == c.rms[:4] and back.raw[:4] == c.raw[:4]
    assert all(math.isnan(x) for x in (*back.rms[4:], *back.raw[4:], *back.memberships[4:]))
    assert back.memberships[0] == membership(0.1, 0.25, 1.0)
    with pytest.raises(ValueError, match="layout"):  # neither layout
        codecs.condition_from_msg(codecs.row_msg(iface.CONDITION_LABEL_V1 + ",x", [0.0] * 13))


def test_condition_of_a_bag_before_the_plan_still_decodes():
    """A V2 row (the candidates before planned_grip_utilization): that one comes back NaN, the rest
    as written."""
    from path_tracking_mpc.classifier import VARIABLES

    c = _condition()
    names = iface.CONDITION_LABEL_V2.split(",")
    assert "planned_grip_utilization" not in names and len(names) == len(iface.CONDITION_LABEL.split(",")) - 2
    values = dict(zip(iface.CONDITION_LABEL.split(","), _old_row(c)))
    back = codecs.condition_from_msg(codecs.row_msg(iface.CONDITION_LABEL_V2, [values[k] for k in names]))
    plan = VARIABLES.index("planned_grip_utilization")
    assert math.isnan(back.rms[plan]) and math.isnan(back.raw[plan])
    assert back.rms[:plan] == c.rms[:plan] and back.raw[:plan] == c.raw[:plan]


def test_joint_state_condition_and_command_of_old_bags_still_decode():
    from sensor_msgs.msg import JointState

    c = _condition()
    old = JointState(name=list(iface.CONDITION_NAMES_V1),
                     position=[c.alpha, 1.0, 1.0, *c.rms[:4], *c.raw[:4]])
    old.header.stamp.sec, old.header.stamp.nanosec = 1, 20_000_000
    back = codecs.condition_from_msg(old)
    assert (back.stamp_ns, back.alpha, back.transient, back.rms[:4], back.raw[:4]) == (
        c.stamp_ns, c.alpha, c.transient, c.rms[:4], c.raw[:4])
    assert all(math.isnan(x) for x in (*back.rms[4:], *back.raw[4:]))
    cmd = JointState(name=list(iface.COMMAND_NAMES), position=[0.02, -1.0, 350.0])
    cmd.header.stamp.sec = 4
    assert codecs.command_from_msg(cmd) == (4_000_000_000, 0.02, -1.0, 350.0)
    with pytest.raises(ValueError, match="names"):
        codecs.command_from_msg(JointState(name=["x"], position=[1.0]))


@pytest.mark.parametrize("n,frame", [(0, "map"), (1, "map"), (50, "map"), (7, "odom"), (3, "a"),
                                     (4, "base_link_front")])
def test_path_encoder_bytes_are_the_path_rclpy_would_serialize(n, frame):
    import numpy as np
    from nav_msgs.msg import Path
    from rclpy.serialization import deserialize_message

    from path_tracking_mpc.ros.codecs import PathEncoder

    rng = np.random.default_rng(n)
    xs, ys, yaws = rng.normal(size=(3, n)) * 50.0
    enc = PathEncoder(n, frame)
    for stamp in (0, 1_999_999_999, 86_400_123_456_789):
        got = deserialize_message(enc.encode(xs, ys, yaws, stamp), Path)
        assert got == codecs.path_msg(xs, ys, yaws, stamp, frame)


def test_predicted_path_message_and_encoder_agree():
    import numpy as np
    from nav_msgs.msg import Path
    from rclpy.serialization import deserialize_message

    from path_tracking_mpc.ros.codecs import PathEncoder

    track = _track()
    states = np.zeros((51, 4))
    states[:, 3] = np.linspace(0.0, 0.5, 51)
    states[:, 2] = np.linspace(0.0, 0.05, 51)
    poses = codecs.predicted_poses(track, 10.0, 15.0, 0.02, states)
    raw = PathEncoder(len(poses[0]), iface.MAP_FRAME).encode(*poses, 5)
    assert deserialize_message(raw, Path) == codecs.predicted_path_msg(track, 10.0, 15.0, 0.02, states, 5)


def test_measurement_encoder_bytes_are_the_messages_rclpy_would_serialize():
    import numpy as np
    from nav_msgs.msg import Odometry
    from rclpy.serialization import deserialize_message
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import Imu, JointState

    from path_tracking_mpc.measurement import Measurement
    from path_tracking_mpc.ros.codecs import MeasurementEncoder

    enc = MeasurementEncoder()
    rng = np.random.default_rng(3)
    for _ in range(50):
        m = Measurement(int(rng.integers(0, 10**13)), *(rng.normal(size=9) * 30.0))
        clock, odom, imu, steer = enc.encode(m)
        want_odom, want_imu, want_steer = codecs.measurement_to_msgs(m, enc.steering_rate.rate)
        assert deserialize_message(clock, Clock) == codecs.clock_msg(m.stamp_ns)
        assert deserialize_message(odom, Odometry) == want_odom
        assert deserialize_message(imu, Imu) == want_imu
        assert deserialize_message(steer, JointState) == want_steer
        # and the subscriber side rebuilds the same Measurement as from the message objects
        got = codecs.measurement_from_msgs(deserialize_message(odom, Odometry), deserialize_message(imu, Imu),
                                           deserialize_message(steer, JointState))
        assert got == codecs.measurement_from_msgs(want_odom, want_imu, want_steer)


@pytest.mark.parametrize("label", ["MPC_STEP_LABEL", "UTILIZATION_LABEL"])
def test_row_encoder_bytes_are_the_matrix_rclpy_would_serialize(label):
    import numpy as np
    from rclpy.serialization import deserialize_message
    from std_msgs.msg import Float64MultiArray

    from path_tracking_mpc.ros.codecs import RowEncoder

    text = getattr(iface, label)
    keys = text.split(",")
    enc = RowEncoder(text)
    values = np.random.default_rng(len(keys)).normal(size=len(keys))
    want = codecs.matrix_msg({k: [v] for k, v in zip(keys, values)}, keys, min_rows=1)
    assert deserialize_message(enc.encode(values), Float64MultiArray) == want
    with pytest.raises(ValueError, match="expected"):
        enc.encode(values[:-1])


def test_cdr_template_refuses_a_field_it_cannot_place():
    from std_msgs.msg import Float64MultiArray

    from path_tracking_mpc.ros.cdr import CdrTemplate

    with pytest.raises((RuntimeError, IndexError, AttributeError, ValueError)):
        CdrTemplate(Float64MultiArray(data=[0.0]), ["data[3]"])   # no such element
    with pytest.raises(ValueError, match="bad field path"):
        CdrTemplate(Float64MultiArray(data=[0.0]), ["data[0"])


def test_cdr_readers_read_what_rclpy_wrote_for_any_frame_ids():
    import numpy as np
    from rclpy.serialization import serialize_message

    from path_tracking_mpc.measurement import Measurement
    from path_tracking_mpc.ros.cdr import (
        read_imu, read_joint_state, read_joint_trajectory, read_matrix, read_odometry,
    )

    rng = np.random.default_rng(11)
    for frame, child in (("map", "base_link"), ("", "x"), ("odom_with_a_long_name", "")):
        m = Measurement(int(rng.integers(0, 10**13)), *(rng.normal(size=9) * 10.0))
        odom, imu, steer = codecs.measurement_to_msgs(m)
        odom.header.frame_id, odom.child_frame_id, imu.header.frame_id = frame, child, child
        odom.pose.covariance[7] = 3.5   # covariances are skipped, not read as data
        stamp, f, c, pose, twist = read_odometry(serialize_message(odom))
        p, q, t = odom.pose.pose.position, odom.pose.pose.orientation, odom.twist.twist
        assert (stamp, f, c) == (m.stamp_ns, frame, child)
        assert pose.tolist() == [p.x, p.y, p.z, q.x, q.y, q.z, q.w]
        assert twist.tolist() == [t.linear.x, t.linear.y, t.linear.z, t.angular.x, t.angular.y, t.angular.z]
        stamp, f, angular, linear = read_imu(serialize_message(imu))
        assert (stamp, f, linear.tolist()) == (m.stamp_ns, child, [m.ax, m.ay, 0.0])
        assert angular.tolist() == [0.0, 0.0, m.yaw_rate]
        steer.name, steer.position = ["other", "front_steering_angle"], [9.0, m.steering_angle]
        assert read_joint_state(serialize_message(steer))[2:][0] == ["other", "front_steering_angle"]
    old_command = codecs.row_msg(iface.COMMAND_LABEL, [7.0, 0.1, -2.0, 30.0])
    dims, off, data = read_matrix(serialize_message(old_command))
    assert dims[1][0] == iface.COMMAND_LABEL and off == 0 and data.tolist() == [7.0, 0.1, -2.0, 30.0]
    cmd = codecs.command_to_msg(7, 0.1, -2.0, 30.0)
    cmd.header.frame_id, cmd.points = "a_longer_frame", [*cmd.points, *cmd.points]
    stamp, f, names, points = read_joint_trajectory(serialize_message(cmd))
    assert (stamp, f, names, len(points)) == (7, "a_longer_frame", list(iface.COMMAND_JOINTS), 2)
    assert [points[1][0][0], points[1][2][1], points[1][3][0]] == [0.1, -2.0, 30.0]
    with pytest.raises(ValueError, match="ends at"):
        read_odometry(serialize_message(odom)[:100])


def test_measurement_parts_are_the_measurement_of_the_messages_and_frames_are_checked():
    import numpy as np
    from rclpy.serialization import serialize_message

    from path_tracking_mpc.measurement import Measurement
    from path_tracking_mpc.ros.lockstep import (
        _imu_part, _odometry_part, _steering_part, measurement_from_parts,
    )

    rng = np.random.default_rng(5)
    for _ in range(20):
        m = Measurement(int(rng.integers(0, 10**13)), *(rng.normal(size=9) * 20.0))
        odom, imu, steer = codecs.measurement_to_msgs(m)
        s, o = _odometry_part(serialize_message(odom))
        _, i = _imu_part(serialize_message(imu))
        _, st = _steering_part(serialize_message(steer))
        assert measurement_from_parts(s, o, i, st) == codecs.measurement_from_msgs(odom, imu, steer)
    odom.header.frame_id = "odom"
    with pytest.raises(ValueError, match="frame_id 'odom'"):
        _odometry_part(serialize_message(odom))
    imu.header.frame_id = "imu_link"
    with pytest.raises(ValueError, match="imu_link"):
        _imu_part(serialize_message(imu))
    steer.name = ["rear_steering_angle"]
    with pytest.raises(ValueError, match="front_steering_angle"):
        _steering_part(serialize_message(steer))


def test_condition_and_command_decode_from_raw_bytes():
    from rclpy.serialization import serialize_message

    c = _condition()
    back = codecs.condition_from_msg(serialize_message(codecs.condition_to_msg(c)))
    assert (back.stamp_ns, back.alpha, back.rms, back.raw) == (c.stamp_ns, c.alpha, c.rms, c.raw)
    raw = serialize_message(codecs.command_to_msg(3, 0.5, 1.5, -4.0))
    assert codecs.command_from_msg(raw) == (3, 0.5, 1.5, -4.0)
    with pytest.raises(ValueError):
        codecs.condition_from_msg(raw)
    with pytest.raises(ValueError):
        codecs.command_from_msg(serialize_message(codecs.condition_to_msg(c)))


def test_cdr_readers_refuse_garbage_with_value_error_only():
    """Raw subscriptions parse bytes from the network: truncated, bit-flipped or random input
    raises ValueError (the node drops and reports it), never anything else."""
    import numpy as np
    from rclpy.serialization import serialize_message

    from path_tracking_mpc.measurement import Measurement
    from path_tracking_mpc.ros.cdr import (
        read_imu, read_joint_state, read_joint_trajectory, read_matrix, read_odometry,
    )

    m = Measurement(5, 1.0, 2.0, 0.3, 20.0, 0.5, 0.1, -1.0, 2.0, 0.02)
    odom, imu, steer = codecs.measurement_to_msgs(m)
    cases = [(read_odometry, serialize_message(odom)), (read_imu, serialize_message(imu)),
             (read_joint_state, serialize_message(steer)),
             (read_matrix, serialize_message(codecs.row_msg(iface.COMMAND_LABEL, [5, 0.1, 0.2, 0.3]))),
             (read_joint_trajectory, serialize_message(codecs.command_to_msg(5, 0.1, 0.2, 0.3)))]
    rng = np.random.default_rng(0)
    for read, good in cases:
        for cut in range(0, len(good) - 1, 7):
            try:
                read(good[:cut])
            except ValueError:
                pass
        for _ in range(300):
            bad = bytearray(good)
            for i in rng.integers(0, len(bad), size=4):
                bad[i] = int(rng.integers(0, 256))
            try:
                read(bytes(bad))
            except ValueError:
                pass
        for n in (0, 3, 64):
            try:
                read(b"\x00\x01\x00\x00" + rng.bytes(n))
            except ValueError:
                pass


def test_matched_readers_waits_for_every_count_and_rechecks_after_its_period():
    from path_tracking_mpc.ros.lockstep import MatchedReaders

    class Pub:
        def __init__(self, n):
            self.n, self.asked = n, 0

        def get_subscription_count(self):
            self.asked += 1
            return self.n

    cmd, step = Pub(1), Pub(0)
    readers = MatchedReaders([(cmd, 2), (step, 1)], recheck_s=0.05)
    assert not readers.ready()
    cmd.n = 2
    assert not readers.ready()          # the second count is still short
    step.n = 1
    assert readers.ready()
    asked = cmd.asked
    assert readers.ready() and cmd.asked == asked   # kept within the period, rmw not asked
    cmd.n = 0                                        # a reader left
    import time
    time.sleep(0.06)
    assert not readers.ready()


def test_gate_rejected_input_never_moves_it_and_far_future_stamps_are_dropped():
    """A NaN or far-future measurement cannot make the plant's next stamps look stale (the loop
    would stall); a plant that really jumped ahead is followed after resync_count steps."""
    from dataclasses import replace

    from path_tracking_mpc.measurement import Measurement
    from path_tracking_mpc.ros.lockstep import LockstepGate

    sent = []
    gate = LockstepGate(sent.append, max_stamp_jump_ns=1_000_000_000, resync_count=3)
    ts = 20_000_000
    m = Measurement(stamp_ns=0, x=1.0, y=2.0, yaw=0.1, vx=20.0, vy=0.1, yaw_rate=0.2, ax=0.0, ay=4.0,
                    steering_angle=0.02)
    assert gate.admit(m) == gate.NEW
    gate.answered(0, "cmd0")
    nan_far = replace(m, stamp_ns=10**18 + 1, vx=float("nan"))
    assert gate.admit(nan_far) == gate.FUTURE and not gate.is_next(nan_far.stamp_ns)
    nan_next = replace(m, stamp_ns=ts, vx=float("nan"))
    assert gate.admit(nan_next) == gate.NON_FINITE and gate.is_next(ts)
    gate.answer_rejected("safe")
    assert gate.last_stamp == 0 and sent == ["cmd0", "safe"]
    far = replace(m, stamp_ns=10**18)
    assert gate.admit(far) == gate.FUTURE                  # one plausible far-future message
    assert gate.admit(replace(m, stamp_ns=ts)) == gate.NEW  # the plant's next stamp still goes
    gate.answered(ts, "cmd1")
    assert gate.admit(replace(m, stamp_ns=0)) == gate.STALE
    assert gate.admit(replace(m, stamp_ns=ts)) == gate.REPEAT and sent[-1] == "cmd1"
    # the plant moved on by 5 s (this node stalled): followed after 3 consistent measurements
    jumped = [ts + 5 * 10**9 + k * ts for k in range(3)]
    assert [gate.admit(replace(m, stamp_ns=s)) for s in jumped] == [gate.FUTURE, gate.FUTURE, gate.NEW]
    # inconsistent far-future stamps (an injector) never resync
    gate2 = LockstepGate(sent.append, resync_count=3)
    gate2.answered(0, "c")
    wild = [10**17, 10**18, 3 * 10**17, 10**16]
    assert all(gate2.admit(replace(m, stamp_ns=s)) == gate2.FUTURE for s in wild)
    assert gate2.future == 4


def test_timing_row_round_trip_and_the_older_layout():
    """/plant/timing: today's nine columns round-trip; a bag of the seven-column layout (before
    max_publish_lateness_ms / misses_after_late_publish) still decodes."""
    from path_tracking_mpc.ros import codecs as rc
    from path_tracking_mpc.ros.interface import TIMING_LABEL_V1

    row = {"published": 100, "answered": 99, "deadline_misses": 2, "max_latency_ms": 21.5, "dropped": 0,
           "max_publish_lateness_ms": 14.25, "misses_after_late_publish": 1, "sim_time": 2.0, "station": 30.5}
    assert rc.timing_from_msg(rc.timing_to_msg(row)) == row
    old = {k: row[k] for k in TIMING_LABEL_V1.split(",")}
    got = rc.timing_from_msg(rc.row_msg(TIMING_LABEL_V1, [old[k] for k in TIMING_LABEL_V1.split(",")]))
    assert got == old
    with pytest.raises(ValueError, match="layout"):
        rc.timing_from_msg(rc.row_msg("published,answered", [1, 2]))


def test_steering_rate_is_the_backward_difference_of_the_published_angles():
    rate = codecs.SteeringRate()
    assert rate.update(0, 0.01) == 0.0                      # the first measurement: at rest
    assert rate.update(20_000_000, 0.03) == pytest.approx(1.0)   # 0.02 rad in 20 ms
    assert rate.update(20_000_000, 0.03) == pytest.approx(1.0)   # a resend keeps its rate
    assert rate.update(40_000_000, 0.03) == 0.0
    assert rate.update(0, 0.2) == 0.0                       # the stamp went back: a reset


def test_steering_bytes_are_standard_cdr_and_old_ones_still_decode():
    """/vehicle/steering (issue 21, item 6): velocity filled, effort empty, the message cut at its
    standard end - rosbags, rclpy and our CDR reader read the bytes; the bags before it (velocity
    and effort empty, Fast-CDR's 92 bytes) still decode with rclpy and our reader."""
    from rclpy.serialization import deserialize_message, serialize_message
    from rosbags.typesys import Stores, get_typestore
    from sensor_msgs.msg import JointState

    from path_tracking_mpc.measurement import Measurement
    from path_tracking_mpc.ros.cdr import read_joint_state
    from path_tracking_mpc.ros.codecs import MeasurementEncoder

    store = get_typestore(Stores.ROS2_JAZZY)
    enc = MeasurementEncoder()
    for i, angle in enumerate((0.01, 0.03, -0.2)):
        m = Measurement(i * 20_000_000, 1.0, 2.0, 0.3, 10.0, 0.1, 0.2, 0.5, 1.5, angle)
        data = enc.encode(m)[3]
        ros = store.deserialize_cdr(data, "sensor_msgs/msg/JointState")
        assert (list(ros.name), ros.position.tolist(), ros.velocity.tolist(), ros.effort.tolist()) == \
            (["front_steering_angle"], [angle], [enc.steering_rate.rate], [])
        # rosbags' own encoding is as long (the padding bytes are rclpy's, never read)
        assert len(store.serialize_cdr(ros, "sensor_msgs/msg/JointState")) == len(data)
        msg = deserialize_message(data, JointState)
        assert list(msg.velocity) == [enc.steering_rate.rate] and list(msg.effort) == []
        assert read_joint_state(data)[3].tolist() == [angle]
    # the old layout: rclpy's own serialization with velocity and effort empty
    _, _, steer = codecs.measurement_to_msgs(m)
    steer.velocity = []
    old = bytes(serialize_message(steer))
    assert len(old) == 92
    with pytest.raises(Exception, match="size mismatch"):  # noqa: PT011 - rosbags' SerdeError
        store.deserialize_cdr(old, "sensor_msgs/msg/JointState")
    assert list(deserialize_message(old, JointState).position) == [-0.2]
    assert read_joint_state(old)[3].tolist() == [-0.2]
