"""Message conversions of the stack (the types and labels are in :mod:`~path_tracking_mpc.ros.interface`).

Every ``*_to_msg`` has its ``*_from_msg``; readers check the layout and raise ValueError naming
what is wrong. The message packages are imported where they are used, so analysing a bag needs
no ROS graph (and no rclpy).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

from ..classifier import PAPER_VARIABLES, VARIABLES, Condition, condition_indicator
from ..measurement import Measurement, ns_to_stamp, quaternion_from_yaw, stamp_to_ns, yaw_from_quaternion
from ..speed_profile import SpeedProfile
from ..track import Track
from .cdr import CdrTemplate, joint_state_size, read_joint_state, read_joint_trajectory, read_matrix
from .interface import (
    BASE_FRAME,
    COMMAND_JOINTS,
    COMMAND_LABEL,
    COMMAND_NAMES,
    CONDITION_LABEL,
    CONDITION_LABEL_V1,
    CONDITION_LABEL_V2,
    CONDITION_NAMES,
    CONDITION_NAMES_V1,
    FALLBACK_CODE_OFFSET,
    LEGACY_DIAGNOSTIC_NAME,
    MAP_FRAME,
    MPC_STEP_LABEL,
    MPC_STEP_LABEL_BEFORE_WEIGHT,
    PROFILE_LABEL,
    QP_STATUS_CODES,
    STEERING_JOINT,
    TIMING_LABEL,
    TIMING_LABEL_V1,
    TRACK_LABEL,
    TRACKING_ERROR_CODES,
    UNKNOWN_QP_STATUS,
    UTILIZATION_LABEL,
)

_QP_STATUS_NAMES = {v: k for k, v in QP_STATUS_CODES.items()}
_TRACKING_ERROR_NAMES = {v: k for k, v in TRACKING_ERROR_CODES.items()}

# --- stamps ---------------------------------------------------------------------------------

def to_time_msg(stamp_ns: int):
    # ROS on use: bags and their analysis load this module without rclpy
    from builtin_interfaces.msg import Time

    sec, nsec = ns_to_stamp(stamp_ns)
    return Time(sec=sec, nanosec=nsec)


def header_stamp_ns(msg) -> int:
    st = msg.header.stamp
    return stamp_to_ns(st.sec, st.nanosec)


def message_stamp_ns(msg) -> int:
    """The measurement stamp a message of the stack carries: ``header.stamp``, or the
    ``stamp_ns`` column of a one-row Float64MultiArray (mpc_step, tire_utilization, old bags)."""
    if hasattr(msg, "header"):
        return header_stamp_ns(msg)
    dims = list(msg.layout.dim)
    keys = dims[1].label.split(",") if len(dims) == 2 else []
    if "stamp_ns" not in keys or len(msg.data) < len(keys):
        raise ValueError(f"message has neither a header nor a stamp_ns column: {type(msg).__name__}")
    return int(msg.data[int(msg.layout.data_offset) + keys.index("stamp_ns")])


def _header(stamp_ns: int, frame_id: str):
    from std_msgs.msg import Header  # ROS on use: bags and their analysis load this module without rclpy

    return Header(stamp=to_time_msg(stamp_ns), frame_id=frame_id)


# --- measurement <-> Odometry + Imu + JointState ---------------------------------------------

def clock_msg(stamp_ns: int):
    from rosgraph_msgs.msg import Clock  # ROS on use: bags and their analysis load this module without rclpy

    return Clock(clock=to_time_msg(stamp_ns))


def measurement_to_msgs(m: Measurement, steering_rate: float = 0.0):
    """``(Odometry, Imu, JointState)`` of a plant measurement (yaw as a quaternion). JointState:
    position = the road-wheel angle, velocity = ``steering_rate`` (rad/s; the plant publishes
    :class:`SteeringRate`'s), effort empty (no steering torque is modelled). velocity is never
    empty: Fast-CDR pads an empty float64 sequence and rosbags cannot decode it then."""
    from nav_msgs.msg import Odometry  # ROS on use: bags and their analysis load this module without rclpy

    # ROS on use: bags and their analysis load this module without rclpy
    from sensor_msgs.msg import Imu, JointState

    qx, qy, qz, qw = quaternion_from_yaw(m.yaw)
    odom = Odometry()
    odom.header = _header(m.stamp_ns, MAP_FRAME)
    odom.child_frame_id = BASE_FRAME
    p = odom.pose.pose
    p.position.x, p.position.y, p.position.z = float(m.x), float(m.y), 0.0
    p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w = qx, qy, qz, qw
    tw = odom.twist.twist
    tw.linear.x, tw.linear.y = float(m.vx), float(m.vy)
    tw.angular.z = float(m.yaw_rate)

    imu = Imu()
    imu.header = _header(m.stamp_ns, BASE_FRAME)
    imu.orientation_covariance[0] = -1.0  # orientation not provided
    imu.angular_velocity.z = float(m.yaw_rate)
    imu.linear_acceleration.x = float(m.ax)
    imu.linear_acceleration.y = float(m.ay)

    steer = JointState()
    steer.header = _header(m.stamp_ns, BASE_FRAME)
    steer.name = [STEERING_JOINT]
    steer.position = [float(m.steering_angle)]
    steer.velocity = [float(steering_rate)]
    return odom, imu, steer


class SteeringRate:
    """/vehicle/steering's velocity: the mean road-wheel angle rate over the last control period,
    (delta_k - delta_{k-1}) / (t_k - t_{k-1}) of the published angles (rad/s); 0 at the first
    measurement and after the stamp goes back (a reset holds the steering still); the same stamp
    again (a resend) keeps its rate."""

    def __init__(self):
        self._last: tuple[int, float] | None = None
        self.rate = 0.0

    def update(self, stamp_ns: int, angle: float) -> float:
        last = self._last
        if last is None or stamp_ns < last[0]:
            self.rate = 0.0
        elif stamp_ns > last[0]:
            self.rate = (float(angle) - last[1]) / ((stamp_ns - last[0]) / 1e9)
        self._last = (int(stamp_ns), float(angle))
        return self.rate


def measurement_from_msgs(odom, imu, steer) -> Measurement:
    """The :class:`Measurement` a subscriber sees (the same floats as ``as_transmitted``)."""
    p, q = odom.pose.pose.position, odom.pose.pose.orientation
    tw, a = odom.twist.twist, imu.linear_acceleration
    steering = float(steer.position[0]) if len(steer.position) else float("nan")
    return measurement_from_fields(header_stamp_ns(odom), (p.x, p.y, p.z, q.x, q.y, q.z, q.w),
                                   (tw.linear.x, tw.linear.y, tw.linear.z, tw.angular.x, tw.angular.y,
                                    tw.angular.z), (a.x, a.y, a.z), steering)


def measurement_from_fields(stamp_ns: int, pose, twist, linear_acceleration, steering: float) -> Measurement:
    """The :class:`Measurement` of odometry ``pose`` (x y z qx qy qz qw) and ``twist`` (vx vy vz
    wx wy wz), imu ``linear_acceleration`` and the steering angle: one mapping for the message
    objects and for the raw bytes :mod:`~path_tracking_mpc.ros.cdr` reads."""
    qx, qy, qz, qw = (float(v) for v in pose[3:7])
    return Measurement(stamp_ns=stamp_ns, x=float(pose[0]), y=float(pose[1]),
                       yaw=yaw_from_quaternion(qx, qy, qz, qw), vx=float(twist[0]), vy=float(twist[1]),
                       yaw_rate=float(twist[5]), ax=float(linear_acceleration[0]),
                       ay=float(linear_acceleration[1]), steering_angle=float(steering))


# --- track and speed profile <-> Float64MultiArray ----------------------------------------

def matrix_msg(columns: Mapping[str, np.ndarray], keys: Iterable[str], min_rows: int = 2):
    """Float64MultiArray ``(n, len(keys))`` row-major; dim[0] 'samples', dim[1] the column list."""
    # ROS on use: bags and their analysis load this module without rclpy
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension, MultiArrayLayout

    keys = list(keys)
    a = np.column_stack([np.asarray(columns[k], dtype=np.float64) for k in keys])
    n, c = a.shape
    layout = MultiArrayLayout(dim=[MultiArrayDimension(label="samples", size=n, stride=n * c),
                                   MultiArrayDimension(label=",".join(keys), size=c, stride=c)],
                              data_offset=0)
    return Float64MultiArray(layout=layout, data=a.reshape(-1).tolist())


def row_msg(label: str, values: Iterable[float]):
    """One-row :func:`matrix_msg` of ``label`` (``values`` in label order): the per-step topics."""
    keys = label.split(",")
    return matrix_msg({k: [float(v)] for k, v in zip(keys, values, strict=True)}, keys, min_rows=1)


def matrix_from_msg(msg, label: str, min_rows: int = 2) -> dict[str, np.ndarray]:
    """Inverse of :func:`matrix_msg`; checks the layout (ValueError naming what is wrong).
    ``msg`` is a Float64MultiArray or its serialized bytes (a raw subscription)."""
    if isinstance(msg, (bytes, bytearray, memoryview)):
        dims, off, data = read_matrix(bytes(msg))
    else:
        dims = [(d.label, d.size, d.stride) for d in msg.layout.dim]
        off, data = msg.layout.data_offset, np.asarray(msg.data, dtype=np.float64)
    return _matrix_columns(dims, int(off), data, label, min_rows)


def _matrix_columns(dims, off: int, data: np.ndarray, label: str, min_rows: int) -> dict[str, np.ndarray]:
    if len(dims) != 2 or dims[0][0] != "samples" or dims[1][0] != label:
        raise ValueError(f"expected a (samples, {label}) layout, got "
                         f"{[(d[0], d[1]) for d in dims]}")
    n, c = int(dims[0][1]), int(dims[1][1])
    keys = label.split(",")
    if c != len(keys) or n < min_rows or data.size < off + n * c:
        raise ValueError(f"layout ({n}, {c}) does not fit {data.size} values (need >= {min_rows} samples)")
    a = data[off:off + n * c].reshape(n, c)
    return {k: np.ascontiguousarray(a[:, i]) for i, k in enumerate(keys)}


def track_to_msg(track):
    return matrix_msg(track.to_samples(), TRACK_LABEL.split(","))


#: bounds of a usable track / profile message (a bad one never replaces a good one)
MAX_TRACK_CURVATURE = 1.0          # 1/m
MAX_PROFILE_SPEED = 150.0          # m/s
MAX_PROFILE_ACCELERATION = 50.0    # m/s^2
MAX_TRACK_LENGTH = 1e7             # m: the station of a profile point


def track_from_msg(msg):
    cols = matrix_from_msg(msg, TRACK_LABEL)
    k = np.abs(cols["curvature"])
    if np.any(k > MAX_TRACK_CURVATURE):
        i = int(np.argmax(k))
        raise ValueError(f"track sample {i}: curvature {float(cols['curvature'][i])!r} 1/m beyond "
                         f"{MAX_TRACK_CURVATURE} 1/m (a 1 m radius)")
    track = Track.from_samples(**cols)
    why = track.consistency_error()
    if why is not None:
        raise ValueError(why)
    return track


def utilization_row(stamp_ns: int, front: float, rear: float) -> list[float]:
    """The values of :data:`UTILIZATION_LABEL` (the stamp as float64: exact below 2^53 ns)."""
    return [float(stamp_ns), float(front), float(rear)]


def utilization_to_msg(stamp_ns: int, front: float, rear: float):
    """One row ``stamp_ns, front, rear`` (:class:`RowEncoder` writes the same as bytes)."""
    return row_msg(UTILIZATION_LABEL, utilization_row(stamp_ns, front, rear))


def utilization_from_msg(msg) -> tuple[int, float, float]:
    cols = matrix_from_msg(msg, UTILIZATION_LABEL, min_rows=1)
    return int(cols["stamp_ns"][0]), float(cols["front"][0]), float(cols["rear"][0])


def timing_to_msg(summary: Mapping[str, float]):
    """One row of the loop's deadline counts (:mod:`~path_tracking_mpc.loop_timing`)."""
    return row_msg(TIMING_LABEL, (summary[k] for k in TIMING_LABEL.split(",")))


def timing_from_msg(msg) -> dict[str, float]:
    try:
        cols = matrix_from_msg(msg, TIMING_LABEL, min_rows=1)
    except ValueError:
        cols = matrix_from_msg(msg, TIMING_LABEL_V1, min_rows=1)  # a bag of an older version
    floats = ("max_latency_ms", "max_publish_lateness_ms", "sim_time", "station")
    return {k: (float(v[0]) if k in floats else int(v[0])) for k, v in cols.items()}


def profile_to_msg(profile):
    return matrix_msg(profile.to_arrays(), PROFILE_LABEL.split(","))


def profile_from_msg(msg):
    cols = matrix_from_msg(msg, PROFILE_LABEL)
    for name, limit in (("s", MAX_TRACK_LENGTH), ("speed", MAX_PROFILE_SPEED),
                        ("acceleration", MAX_PROFILE_ACCELERATION)):
        a = np.abs(cols[name])
        if np.any(a > limit):
            i = int(np.argmax(a))
            raise ValueError(f"speed profile point {i}: {name} {float(cols[name][i])!r} beyond {limit}")
    return SpeedProfile.from_arrays(**cols)


def _pose(x: float, y: float, yaw: float, stamp_ns: int, frame: str):
    # ROS on use: bags and their analysis load this module without rclpy
    from geometry_msgs.msg import PoseStamped

    ps = PoseStamped()
    ps.header = _header(stamp_ns, frame)
    ps.pose.position.x, ps.pose.position.y = float(x), float(y)
    _, _, qz, qw = quaternion_from_yaw(float(yaw))
    ps.pose.orientation.z, ps.pose.orientation.w = qz, qw
    return ps


def path_msg(xs, ys, yaws, stamp_ns: int = 0, frame: str = MAP_FRAME):
    from nav_msgs.msg import Path  # ROS on use: bags and their analysis load this module without rclpy

    msg = Path()
    msg.header = _header(stamp_ns, frame)
    msg.poses = [_pose(x, y, h, stamp_ns, frame) for x, y, h in zip(xs, ys, yaws)]
    return msg


def track_path_msg(track, frame: str = MAP_FRAME):
    """The track samples as a nav_msgs/Path (for RViz)."""
    smp = track.to_samples()
    return path_msg(smp["x"], smp["y"], smp["heading"], 0, frame)


def predicted_path_msg(track, station: float, ux: float, ts: float, states, stamp_ns: int):
    """x_1..x_Np of the MPC as a nav_msgs/Path (poses of :func:`predicted_poses`)."""
    return path_msg(*predicted_poses(track, station, ux, ts, states), stamp_ns)


def predicted_poses(track, station: float, ux: float, ts: float, states):
    """x_1..x_Np of the MPC (``states`` rows [beta, r, dpsi, e]) as map-frame poses (x, y, yaw):
    station ``s + Ux Ts i``, offset ``e_i`` along the left normal, heading ``psi_r + dpsi_i``."""
    states = np.asarray(states, dtype=np.float64)
    i = np.arange(1, states.shape[0])
    s = station + ux * ts * i
    xy = np.asarray(track.position(s)).reshape(-1, 2)
    h = np.asarray(track.heading(s), dtype=np.float64).reshape(-1)
    e, dpsi = states[1:, 3], states[1:, 2]
    xs = xy[:, 0] - e * np.sin(h)
    ys = xy[:, 1] + e * np.cos(h)
    return xs, ys, h + dpsi


# --- condition <-> JointState, command <-> JointTrajectory (old bags: one-row matrices) ------

def condition_values(c: Condition) -> list[float]:
    """The values of :data:`CONDITION_NAMES`: alpha, the flags, Table 1's four variables' RMS and
    values, then the candidates' (the V1 layout extended)."""
    n = len(PAPER_VARIABLES)
    return [float(c.alpha), float(c.switch_flag), float(c.updated),
            *map(float, c.rms[:n]), *map(float, c.raw[:n]), *map(float, c.rms[n:]), *map(float, c.raw[n:])]


def condition_to_msg(c: Condition):
    """sensor_msgs/JointState stamped with the measurement's stamp: ``name`` =
    :data:`CONDITION_NAMES`, ``position`` = their values, ``velocity`` NaN (no rates; never empty:
    Fast-CDR pads an empty float64 sequence), ``effort`` empty. :class:`ConditionEncoder` writes
    the same as bytes."""
    # ROS on use: bags and their analysis load this module without rclpy
    from sensor_msgs.msg import JointState

    return JointState(header=_header(c.stamp_ns, ""), name=list(CONDITION_NAMES),
                      position=condition_values(c), velocity=[math.nan] * len(CONDITION_NAMES))


def _condition_values_by_name(names, values) -> dict[str, float]:
    names = list(names)
    unknown = [n for n in names if n not in CONDITION_NAMES]
    if unknown or len(set(names)) != len(names) or len(values) != len(names) \
            or not set(CONDITION_NAMES_V1) <= set(names):
        raise ValueError(f"condition message needs names {list(CONDITION_NAMES_V1)} (then candidates of "
                         f"{list(CONDITION_NAMES)}) with one value each; got {names}, {len(values)} values")
    return dict(zip(names, (float(x) for x in values)))


def condition_from_msg(msg, classifier_params=None) -> Condition:
    """Rebuild a :class:`Condition` from the JointState (or its serialized bytes: a raw
    subscription), its values read by name (memberships recomputed when ``classifier_params`` is
    given, else NaN: they are not transmitted). Reads the one-row matrices of older bags
    (:data:`CONDITION_LABEL`, before the plan's grip use :data:`CONDITION_LABEL_V2`, before the
    candidates :data:`CONDITION_LABEL_V1`) and the oldest JointState (Table 1's four) too; what a
    layout lacks is NaN."""
    if isinstance(msg, (bytes, bytearray, memoryview)):
        stamp, _, names, position = read_joint_state(bytes(msg))
        v = _condition_values_by_name(names, position)
    elif hasattr(msg, "name"):  # sensor_msgs/JointState
        stamp, v = header_stamp_ns(msg), _condition_values_by_name(msg.name, msg.position)
    elif hasattr(msg, "layout"):  # bags of the one-row matrices
        cols, errors = None, []
        for label in (CONDITION_LABEL, CONDITION_LABEL_V2, CONDITION_LABEL_V1):  # newest first
            try:
                cols = matrix_from_msg(msg, label, min_rows=1)
                break
            except ValueError as exc:
                errors.append(exc)
        if cols is None:
            raise errors[0]  # what the newest layout lacks
        stamp, v = int(cols["stamp_ns"][0]), {k: float(c[0]) for k, c in cols.items()}
    else:
        raise ValueError(f"not a condition message: {type(msg).__name__}")
    rms = tuple(v.get(f"rms_{name}", math.nan) for name in VARIABLES)  # NaN: not in an old layout
    raw = tuple(v.get(name, math.nan) for name in VARIABLES)
    if classifier_params is not None:
        mem = condition_indicator(rms, classifier_params)[1]
    else:
        mem = (math.nan,) * len(VARIABLES)
    return Condition(stamp, v["alpha"], v["switch_flag"] >= 0.5, rms, tuple(mem), raw, v["updated"] >= 0.5)


def command_to_msg(stamp_ns: int, steering_angle: float, acceleration: float, front_force: float):
    """trajectory_msgs/JointTrajectory of :data:`COMMAND_JOINTS` (interface.COMMAND_FIELDS): one point,
    the steering joint's position and effort, the longitudinal joint's acceleration, the rest NaN
    (not commanded; never an empty sequence: Fast-CDR pads one). :class:`CommandEncoder` writes
    the same as bytes."""
    # ROS on use: bags and their analysis load this module without rclpy
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    nan = math.nan
    point = JointTrajectoryPoint(positions=[float(steering_angle), nan], velocities=[nan, nan],
                                 accelerations=[nan, float(acceleration)], effort=[float(front_force), nan])
    return JointTrajectory(header=_header(stamp_ns, BASE_FRAME), joint_names=list(COMMAND_JOINTS),
                           points=[point])


def _command_of(stamp_ns: int, names, points) -> tuple[int, float, float, float]:
    """The command of a JointTrajectory's joint names and points (positions, velocities,
    accelerations, effort)."""
    if list(names) != list(COMMAND_JOINTS):
        raise ValueError(f"command message needs joint_names {list(COMMAND_JOINTS)}, got {list(names)}")
    if not points:
        raise ValueError("command message has no trajectory point")
    positions, _, accelerations, effort = points[0]
    n = len(COMMAND_JOINTS)
    for what, values in (("positions", positions), ("accelerations", accelerations), ("effort", effort)):
        if len(values) != n:
            raise ValueError(f"command point needs {n} {what}, got {len(values)}")
    return stamp_ns, float(positions[0]), float(accelerations[1]), float(effort[0])


def command_from_msg(msg) -> tuple[int, float, float, float]:
    """``(stamp_ns, steering_angle, acceleration, front_force)`` of a JointTrajectory (or its
    serialized bytes: a raw subscription); ValueError on a bad layout. Reads the one-row matrix
    (:data:`COMMAND_LABEL`) and the JointState of older bags too."""
    if isinstance(msg, (bytes, bytearray, memoryview)):
        stamp, _, names, points = read_joint_trajectory(bytes(msg))
        return _command_of(stamp, names, points)
    if hasattr(msg, "joint_names"):
        return _command_of(header_stamp_ns(msg), msg.joint_names,
                           [(p.positions, p.velocities, p.accelerations, p.effort) for p in msg.points])
    if hasattr(msg, "name"):  # sensor_msgs/JointState, bags before the matrix
        names = list(msg.name)
        pos = [float(x) for x in msg.position]
        if len(pos) != len(names) or any(n not in names for n in COMMAND_NAMES[:2]):
            raise ValueError(f"command message needs names {list(COMMAND_NAMES)}, got {names}")
        d = dict(zip(names, pos))
        return header_stamp_ns(msg), d["steering_angle"], d["acceleration"], d.get("front_lateral_force", 0.0)
    if not hasattr(msg, "layout"):
        raise ValueError(f"not a command message: {type(msg).__name__}")
    cols = matrix_from_msg(msg, COMMAND_LABEL, min_rows=1)  # bags before the JointTrajectory
    return (int(cols["stamp_ns"][0]), float(cols["steering_angle"][0]), float(cols["acceleration"][0]),
            float(cols["front_lateral_force"][0]))


def qp_status_code(status: str) -> int:
    """The ``qp_status`` code of a status string (:data:`QP_STATUS_CODES`)."""
    offset = 0
    fallback = "fallback: "
    if status.startswith(fallback):
        offset, status = FALLBACK_CODE_OFFSET, status[len(fallback):]
    return offset + QP_STATUS_CODES.get(status, UNKNOWN_QP_STATUS)


def qp_status_name(code: int) -> str:
    """Inverse of :func:`qp_status_code` (``"unknown"`` for a status outside the table)."""
    code = int(code)
    if code >= FALLBACK_CODE_OFFSET:
        return "fallback: " + qp_status_name(code - FALLBACK_CODE_OFFSET)
    return _QP_STATUS_NAMES.get(code, "unknown")


def mpc_step_to_msg(cmd, stamp_ns: int):
    """One row of :data:`MPC_STEP_LABEL` for a ControlCommand: what the MPC did at this stamp
    (:class:`RowEncoder` writes the same as bytes)."""
    return row_msg(MPC_STEP_LABEL, mpc_step_row(cmd, stamp_ns))


def mpc_step_row(cmd, stamp_ns: int) -> list[float]:
    """The values of :data:`MPC_STEP_LABEL` for a ControlCommand."""
    sol = cmd.solution
    row = {"stamp_ns": float(stamp_ns), "qp_status": float(qp_status_code(sol.status)),
           "solve_time_ms": 1e3 * sol.solve_time, "iterations": float(sol.iterations),
           "tracking_error": float(TRACKING_ERROR_CODES[cmd.tracking_error]), "alpha": float(cmd.alpha),
           "front_lateral_force": float(cmd.front_force), "station": float(cmd.station),
           "lateral_error": float(cmd.lateral_error), "heading_error": float(cmd.heading_error),
           "speed_reference": float(cmd.speed_reference), "steering_angle": float(cmd.steering_angle),
           "acceleration": float(cmd.acceleration), "beta_ss_weight": float(cmd.beta_ss_weight)}
    return [row[k] for k in MPC_STEP_LABEL.split(",")]


def mpc_step_from_msg(msg) -> dict[str, Any]:
    """The row of :func:`mpc_step_to_msg` as a dict: ``stamp_ns`` and ``iterations`` as int,
    ``qp_status`` and ``tracking_error`` decoded to their strings, the rest float. A row of a bag
    before ``beta_ss_weight`` (:data:`MPC_STEP_LABEL_BEFORE_WEIGHT`) has it NaN."""
    try:
        cols = matrix_from_msg(msg, MPC_STEP_LABEL, min_rows=1)
    except ValueError as current:
        try:
            cols = matrix_from_msg(msg, MPC_STEP_LABEL_BEFORE_WEIGHT, min_rows=1)
        except ValueError:
            raise current from None
        cols["beta_ss_weight"] = np.array([math.nan])
    out: dict[str, Any] = {k: float(v[0]) for k, v in cols.items()}
    out["stamp_ns"] = int(out["stamp_ns"])
    out["iterations"] = int(out["iterations"])
    out["qp_status"] = qp_status_name(int(out["qp_status"]))
    out["tracking_error"] = _TRACKING_ERROR_NAMES.get(int(out["tracking_error"]), "unknown")
    return out


def legacy_diagnostics_values(msg) -> dict[str, Any] | None:
    """The per-step values of an old bag's /control/diagnostics (``repr`` strings in the
    ``mpc_controller`` status), parsed like :func:`mpc_step_from_msg` (None if absent)."""
    for st in msg.status:
        if st.name == LEGACY_DIAGNOSTIC_NAME:
            raw = {kv.key: kv.value for kv in st.values}
            out: dict[str, Any] = {"stamp_ns": header_stamp_ns(msg)}
            for k, v in raw.items():
                if k in ("qp_status", "tracking_error"):
                    out[k] = v
                else:
                    try:
                        out[k] = int(v) if k == "iterations" else float(v)
                    except ValueError:
                        out[k] = math.nan
            return out
    return None


class PathEncoder:
    """nav_msgs/Path of ``n`` poses in ``frame_id``: x, y and the yaw quaternion of each pose,
    every pose stamped like the path (z, qx, qy stay 0)."""

    def __init__(self, n: int, frame_id: str):
        # ROS on use: bags and their analysis load this module without rclpy
        from geometry_msgs.msg import PoseStamped
        from nav_msgs.msg import Path  # ROS on use: bags and their analysis load this module without rclpy

        if n < 0:
            raise ValueError(f"a path has at least 0 poses, got {n}")
        self.n = n
        proto = Path()
        proto.header.frame_id = frame_id
        for _ in range(n):
            ps = PoseStamped()
            ps.header.frame_id = frame_id
            proto.poses.append(ps)
        fields = [f"poses[{i}].pose.{f}" for i in range(n)
                  for f in ("position.x", "position.y", "orientation.z", "orientation.w")]
        stamps = ["header.stamp", *(f"poses[{i}].header.stamp" for i in range(n))]
        self._template = CdrTemplate(proto, fields, stamps)

    def encode(self, xs, ys, yaws, stamp_ns: int) -> bytes:
        half = 0.5 * np.asarray(yaws, dtype=np.float64)
        values = np.column_stack((xs, ys, np.sin(half), np.cos(half))).reshape(-1)
        return self._template.encode(values, stamp_ns)


class RowEncoder:
    """One-row std_msgs/Float64MultiArray of ``label`` (:func:`~path_tracking_mpc.ros.codecs.matrix_msg`
    layout): :meth:`encode` takes the row's values in label order."""

    def __init__(self, label: str):
        n = len(label.split(","))
        self.label = label
        self._template = CdrTemplate(row_msg(label, [0.0] * n), [f"data[{i}]" for i in range(n)])

    def encode(self, values) -> bytes:
        return self._template.encode(values)


class CommandEncoder:
    """/control/command as bytes: :func:`command_to_msg`'s message with the stamp, the steering
    angle, the acceleration and the front lateral force patched in."""

    def __init__(self):
        self._template = CdrTemplate(command_to_msg(0, 0.0, 0.0, 0.0),
                                     ["points[0].positions[0]", "points[0].accelerations[1]",
                                      "points[0].effort[0]"], ["header.stamp"])

    def encode(self, stamp_ns: int, steering_angle: float, acceleration: float, front_force: float) -> bytes:
        return self._template.encode((steering_angle, acceleration, front_force), stamp_ns)


class ConditionEncoder:
    """/classifier/condition as bytes: :func:`condition_to_msg`'s message with the stamp and the
    values patched in, cut at its standard end (:func:`~path_tracking_mpc.ros.cdr.joint_state_size`:
    rclpy pads the empty effort)."""

    def __init__(self):
        n, zeros = len(CONDITION_NAMES), (0.0,) * len(VARIABLES)
        proto = condition_to_msg(Condition(0, 0.0, False, zeros, (math.nan,) * len(VARIABLES), zeros, False))
        self._template = CdrTemplate(proto, [f"position[{i}]" for i in range(n)], ["header.stamp"],
                                     joint_state_size)

    def encode(self, c: Condition) -> bytes:
        return self._template.encode(condition_values(c), c.stamp_ns)


class MeasurementEncoder:
    """/clock, /vehicle/odometry, /vehicle/imu and /vehicle/steering of a plant measurement, the
    same messages as :func:`~path_tracking_mpc.ros.codecs.clock_msg` and
    :func:`~path_tracking_mpc.ros.codecs.measurement_to_msgs`, as bytes; the steering's velocity
    is the :class:`SteeringRate` of the measurements encoded so far (one encoder per plant)."""

    def __init__(self):
        proto = Measurement(stamp_ns=0, x=0.0, y=0.0, yaw=0.0, vx=0.0, vy=0.0, yaw_rate=0.0, ax=0.0, ay=0.0,
                            steering_angle=0.0)
        odom, imu, steer = measurement_to_msgs(proto)
        self._clock = CdrTemplate(clock_msg(0), [], ["clock"])
        pose, twist = "pose.pose.", "twist.twist."
        self._odom = CdrTemplate(odom, [pose + "position.x", pose + "position.y", pose + "orientation.z",
                                        pose + "orientation.w", twist + "linear.x", twist + "linear.y",
                                        twist + "angular.z"], ["header.stamp"])
        self._imu = CdrTemplate(imu, ["angular_velocity.z", "linear_acceleration.x", "linear_acceleration.y"],
                                ["header.stamp"])
        # cut at the standard end: rclpy pads the empty effort (cdr.joint_state_size)
        self._steer = CdrTemplate(steer, ["position[0]", "velocity[0]"], ["header.stamp"], joint_state_size)
        self.steering_rate = SteeringRate()

    def encode(self, m) -> tuple[bytes, bytes, bytes, bytes]:
        _, _, qz, qw = quaternion_from_yaw(m.yaw)
        t = m.stamp_ns
        return (self._clock.encode((), t),
                self._odom.encode((m.x, m.y, qz, qw, m.vx, m.vy, m.yaw_rate), t),
                self._imu.encode((m.yaw_rate, m.ax, m.ay), t),
                self._steer.encode((m.steering_angle, self.steering_rate.update(t, m.steering_angle)), t))
