"""ROS 2 interface of the stack: topic names, QoS, message conversions, the lockstep protocol.

Only standard interfaces are used, so ``ros2 topic echo``, RViz and ``ros2 bag`` work as usual.

Topics (all absolute; rename with ``-r /old:=/new``)::

  topic                    type                           QoS               units / frame
  /clock                   rosgraph_msgs/Clock            best effort, 1    sim time (plant)
  /vehicle/odometry        nav_msgs/Odometry              DATA              map -> base_link; m, rad,
                                                                           twist in base_link m/s, rad/s
  /vehicle/imu             sensor_msgs/Imu                DATA              base_link; rad/s, m/s^2
                                                                           (gravity removed)
  /vehicle/steering        sensor_msgs/JointState         DATA              front_steering_angle, rad
  /planning/path           nav_msgs/Path                  LATCHED           map; m
  /planning/track          std_msgs/Float64MultiArray     LATCHED           (n, 5): s, x, y, heading,
                                                                           curvature; m, rad, 1/m
  /planning/speed_profile  std_msgs/Float64MultiArray     LATCHED           (n, 3): s, speed,
                                                                           acceleration; m, m/s, m/s^2
  /classifier/condition    sensor_msgs/JointState         DATA              CONDITION_NAMES in position
  /control/command         sensor_msgs/JointState         DATA              steering_angle rad,
                                                                           acceleration m/s^2,
                                                                           front_lateral_force N
  /control/predicted_path  nav_msgs/Path                  DATA              map; m
  /control/diagnostics     diagnostic_msgs/DiagnosticArray DATA             status "mpc_controller"
  /plant/status            std_msgs/String                LATCHED           running | finished:<reason>
  /plant/timing            std_msgs/Float64MultiArray     LATCHED           (1, 5): published, answered,
                                                                           deadline_misses, max_latency_ms,
                                                                           dropped (1 Hz and at the end)
  /plant/tire_utilization  std_msgs/Float64MultiArray     DATA              (1, 3): stamp_ns, front, rear;
                                                                           |F| / (mu Fz) of each axle's
                                                                           most used wheel (plant truth)
  /plant/start (service)   std_srvs/Trigger                                 starts the plant

``DATA`` is RELIABLE + VOLATILE + KEEP_LAST(100) (a lockstep run must never drop a sample),
``LATCHED`` is RELIABLE + TRANSIENT_LOCAL + KEEP_LAST(1), /clock uses the profile rclpy's
TimeSource subscribes with (best effort, depth 1). Every message that answers a measurement
carries that measurement's ``header.stamp`` (sim time), which is the key that pairs messages.

Lockstep protocol (plant parameter ``lockstep``, default true):

1. After ``/plant/start`` (or ``autostart``), once its sensor publishers have ``min_subscribers``
   matched readers, the plant publishes measurement k: /clock, /vehicle/odometry, /vehicle/imu,
   /vehicle/steering, all stamped ``t_k``. It then applies the scenario end rule to it; if the rule
   fires it publishes ``finished:<reason>`` on /plant/status and never steps again.
2. The classifier pairs odometry + imu + steering by stamp into the
   :class:`~path_tracking_mpc.measurement.Measurement` the in-process runner sees, updates once and
   publishes the condition stamped ``t_k``.
3. The controller pairs the same three messages (plus, in ``switched`` mode, the condition with
   stamp ``t_k``), steps the MPC + speed PID once and publishes the command stamped ``t_k``
   (then the predicted path and the diagnostics).
4. The plant takes the command whose stamp equals ``t_k`` (others are ignored), holds it for
   ``Ts = mpc.sample_time`` (plant.step) and publishes measurement k + 1.

If no command arrives within ``resend_period`` wall seconds the plant republishes measurement k
with the same stamp. A stamp a node has already answered is answered again from its cache (the
classifier republishes its condition, the controller its command) without touching any state;
older stamps are ignored. This makes the loop robust to discovery races (a sample published
before a reader matched) while every state update happens exactly once per stamp, in order, with
the same floats as :func:`path_tracking_mpc.runner.run_closed_loop`: yaw travels as the quaternion
of :func:`~path_tracking_mpc.measurement.quaternion_from_yaw` and comes back through
:func:`~path_tracking_mpc.measurement.yaw_from_quaternion`, i.e. exactly
:func:`~path_tracking_mpc.measurement.as_transmitted`; every other value is a float64 field.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable, Iterable, Mapping
from typing import Any

import numpy as np

from .classifier import Condition, condition_indicator
from .config import ConfigError
from .measurement import (
    Measurement,
    ns_to_stamp,
    quaternion_from_yaw,
    stamp_to_ns,
    yaw_from_quaternion,
)

# --- names ----------------------------------------------------------------------------------

TOPIC_CLOCK = "/clock"
TOPIC_ODOMETRY = "/vehicle/odometry"
TOPIC_IMU = "/vehicle/imu"
TOPIC_STEERING = "/vehicle/steering"
TOPIC_PATH = "/planning/path"
TOPIC_TRACK = "/planning/track"
TOPIC_SPEED_PROFILE = "/planning/speed_profile"
TOPIC_CONDITION = "/classifier/condition"
TOPIC_COMMAND = "/control/command"
TOPIC_PREDICTED_PATH = "/control/predicted_path"
TOPIC_DIAGNOSTICS = "/control/diagnostics"
TOPIC_STATUS = "/plant/status"
TOPIC_TIRE_UTILIZATION = "/plant/tire_utilization"
TOPIC_TIMING = "/plant/timing"
SERVICE_START = "/plant/start"

MAP_FRAME = "map"
BASE_FRAME = "base_link"
STEERING_JOINT = "front_steering_angle"

#: every topic of the stack with its type (what the launcher records)
TOPIC_TYPES: dict[str, str] = {
    TOPIC_CLOCK: "rosgraph_msgs/msg/Clock",
    TOPIC_ODOMETRY: "nav_msgs/msg/Odometry",
    TOPIC_IMU: "sensor_msgs/msg/Imu",
    TOPIC_STEERING: "sensor_msgs/msg/JointState",
    TOPIC_PATH: "nav_msgs/msg/Path",
    TOPIC_TRACK: "std_msgs/msg/Float64MultiArray",
    TOPIC_SPEED_PROFILE: "std_msgs/msg/Float64MultiArray",
    TOPIC_CONDITION: "sensor_msgs/msg/JointState",
    TOPIC_COMMAND: "sensor_msgs/msg/JointState",
    TOPIC_PREDICTED_PATH: "nav_msgs/msg/Path",
    TOPIC_DIAGNOSTICS: "diagnostic_msgs/msg/DiagnosticArray",
    TOPIC_STATUS: "std_msgs/msg/String",
    TOPIC_TIRE_UTILIZATION: "std_msgs/msg/Float64MultiArray",
    TOPIC_TIMING: "std_msgs/msg/Float64MultiArray",
}

CONDITION_NAMES = ("alpha", "switch_flag", "updated", "rms_yaw_acceleration", "rms_lateral_jerk",
                   "rms_velocity_heading_error", "rms_velocity_heading_error_rate", "yaw_acceleration",
                   "lateral_jerk", "velocity_heading_error", "velocity_heading_error_rate")
COMMAND_NAMES = ("steering_angle", "acceleration", "front_lateral_force")
TRACK_LABEL = "s,x,y,heading,curvature"
PROFILE_LABEL = "s,speed,acceleration"
UTILIZATION_LABEL = "stamp_ns,front,rear"
TIMING_LABEL = "published,answered,deadline_misses,max_latency_ms,dropped"
DIAGNOSTIC_NAME = "mpc_controller"
DIAGNOSTIC_KEYS = ("solve_time_ms", "qp_status", "iterations", "tracking_error", "alpha",
                   "front_lateral_force", "station", "lateral_error")

STATUS_RUNNING = "running"
STATUS_FINISHED = "finished"


# --- QoS ------------------------------------------------------------------------------------

def data_qos():
    """Measurements, conditions, commands, predictions, diagnostics: never drop in lockstep."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def latched_qos():
    """Planning topics and the plant status: late joiners get the last message."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


def clock_qos():
    """What rclpy's TimeSource subscribes /clock with (best effort, depth 1)."""
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    return QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)


# --- stamps ---------------------------------------------------------------------------------

def to_time_msg(stamp_ns: int):
    from builtin_interfaces.msg import Time

    sec, nsec = ns_to_stamp(stamp_ns)
    return Time(sec=sec, nanosec=nsec)


def header_stamp_ns(msg) -> int:
    st = msg.header.stamp
    return stamp_to_ns(st.sec, st.nanosec)


def _header(stamp_ns: int, frame_id: str):
    from std_msgs.msg import Header

    return Header(stamp=to_time_msg(stamp_ns), frame_id=frame_id)


# --- measurement <-> Odometry + Imu + JointState ---------------------------------------------

def clock_msg(stamp_ns: int):
    from rosgraph_msgs.msg import Clock

    return Clock(clock=to_time_msg(stamp_ns))


def measurement_to_msgs(m: Measurement):
    """``(Odometry, Imu, JointState)`` of a plant measurement (yaw as a quaternion)."""
    from nav_msgs.msg import Odometry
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
    return odom, imu, steer


def measurement_from_msgs(odom, imu, steer) -> Measurement:
    """The :class:`Measurement` a subscriber sees (the same floats as ``as_transmitted``)."""
    p = odom.pose.pose
    q = p.orientation
    tw = odom.twist.twist
    steering = float(steer.position[0]) if len(steer.position) else float("nan")
    return Measurement(stamp_ns=header_stamp_ns(odom), x=p.position.x, y=p.position.y,
                       yaw=yaw_from_quaternion(q.x, q.y, q.z, q.w), vx=tw.linear.x, vy=tw.linear.y,
                       yaw_rate=tw.angular.z, ax=imu.linear_acceleration.x, ay=imu.linear_acceleration.y,
                       steering_angle=steering)


class MeasurementAssembler:
    """Pairs odometry, imu and steering messages by ``header.stamp``.

    :meth:`add` returns the complete :class:`Measurement` when the third part of a stamp arrives
    (a repeated stamp completes again: callers decide what a repeat means). At most ``capacity``
    incomplete stamps are kept (the oldest are dropped)."""

    PARTS = ("odometry", "imu", "steering")

    def __init__(self, capacity: int = 200):
        self.capacity = capacity
        self._parts: dict[int, dict[str, Any]] = {}

    def add(self, part: str, msg) -> Measurement | None:
        stamp = header_stamp_ns(msg)
        entry = self._parts.setdefault(stamp, {})
        entry[part] = msg
        if len(entry) == len(self.PARTS):
            del self._parts[stamp]
            return measurement_from_msgs(entry["odometry"], entry["imu"], entry["steering"])
        while len(self._parts) > self.capacity:
            del self._parts[min(self._parts)]
        return None

    def __len__(self) -> int:
        return len(self._parts)


# --- track and speed profile <-> Float64MultiArray ----------------------------------------

def matrix_msg(columns: Mapping[str, np.ndarray], keys: Iterable[str], min_rows: int = 2):
    """Float64MultiArray ``(n, len(keys))`` row-major; dim[0] 'samples', dim[1] the column list."""
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension, MultiArrayLayout

    keys = list(keys)
    a = np.column_stack([np.asarray(columns[k], dtype=np.float64) for k in keys])
    n, c = a.shape
    layout = MultiArrayLayout(dim=[MultiArrayDimension(label="samples", size=n, stride=n * c),
                                   MultiArrayDimension(label=",".join(keys), size=c, stride=c)],
                              data_offset=0)
    return Float64MultiArray(layout=layout, data=a.reshape(-1).tolist())


def matrix_from_msg(msg, label: str, min_rows: int = 2) -> dict[str, np.ndarray]:
    """Inverse of :func:`matrix_msg`; checks the layout (ValueError naming what is wrong)."""
    dims = list(msg.layout.dim)
    if len(dims) != 2 or dims[0].label != "samples" or dims[1].label != label:
        raise ValueError(f"expected a (samples, {label}) layout, got "
                         f"{[(d.label, d.size) for d in dims]}")
    n, c = int(dims[0].size), int(dims[1].size)
    keys = label.split(",")
    data = np.asarray(msg.data, dtype=np.float64)
    off = int(msg.layout.data_offset)
    if c != len(keys) or n < min_rows or data.size < off + n * c:
        raise ValueError(f"layout ({n}, {c}) does not fit {data.size} values (need >= {min_rows} samples)")
    a = data[off:off + n * c].reshape(n, c)
    return {k: np.ascontiguousarray(a[:, i]) for i, k in enumerate(keys)}


def track_to_msg(track):
    return matrix_msg(track.to_samples(), TRACK_LABEL.split(","))


def track_from_msg(msg):
    from .track import Track

    cols = matrix_from_msg(msg, TRACK_LABEL)
    return Track.from_samples(**cols)


def utilization_to_msg(stamp_ns: int, front: float, rear: float):
    """One row ``stamp_ns, front, rear`` (the stamp as float64: exact below 2^53 ns, 104 days)."""
    return matrix_msg({"stamp_ns": [float(stamp_ns)], "front": [front], "rear": [rear]},
                      UTILIZATION_LABEL.split(","), min_rows=1)


def utilization_from_msg(msg) -> tuple[int, float, float]:
    cols = matrix_from_msg(msg, UTILIZATION_LABEL, min_rows=1)
    return int(cols["stamp_ns"][0]), float(cols["front"][0]), float(cols["rear"][0])


def timing_to_msg(summary: Mapping[str, float]):
    """One row of the loop's deadline counts (:mod:`~path_tracking_mpc.loop_timing`)."""
    keys = TIMING_LABEL.split(",")
    return matrix_msg({k: [float(summary[k])] for k in keys}, keys, min_rows=1)


def timing_from_msg(msg) -> dict[str, float]:
    cols = matrix_from_msg(msg, TIMING_LABEL, min_rows=1)
    return {k: (float(v[0]) if k == "max_latency_ms" else int(v[0])) for k, v in cols.items()}


def profile_to_msg(profile):
    return matrix_msg(profile.to_arrays(), PROFILE_LABEL.split(","))


def profile_from_msg(msg):
    from .speed_profile import SpeedProfile

    cols = matrix_from_msg(msg, PROFILE_LABEL)
    return SpeedProfile.from_arrays(**cols)


def _pose(x: float, y: float, yaw: float, stamp_ns: int, frame: str):
    from geometry_msgs.msg import PoseStamped

    ps = PoseStamped()
    ps.header = _header(stamp_ns, frame)
    ps.pose.position.x, ps.pose.position.y = float(x), float(y)
    _, _, qz, qw = quaternion_from_yaw(float(yaw))
    ps.pose.orientation.z, ps.pose.orientation.w = qz, qw
    return ps


def path_msg(xs, ys, yaws, stamp_ns: int = 0, frame: str = MAP_FRAME):
    from nav_msgs.msg import Path

    msg = Path()
    msg.header = _header(stamp_ns, frame)
    msg.poses = [_pose(x, y, h, stamp_ns, frame) for x, y, h in zip(xs, ys, yaws)]
    return msg


def track_path_msg(track, frame: str = MAP_FRAME):
    """The track samples as a nav_msgs/Path (for RViz)."""
    smp = track.to_samples()
    return path_msg(smp["x"], smp["y"], smp["heading"], 0, frame)


def predicted_path_msg(track, station: float, ux: float, ts: float, states, stamp_ns: int):
    """x_1..x_Np of the MPC (``states`` rows [beta, r, dpsi, e]) as map-frame poses: station
    ``s + Ux Ts i``, offset ``e_i`` along the left normal, heading ``psi_r + dpsi_i``."""
    states = np.asarray(states, dtype=np.float64)
    i = np.arange(1, states.shape[0])
    s = station + ux * ts * i
    xy = np.asarray(track.position(s)).reshape(-1, 2)
    h = np.asarray(track.heading(s), dtype=np.float64).reshape(-1)
    e, dpsi = states[1:, 3], states[1:, 2]
    xs = xy[:, 0] - e * np.sin(h)
    ys = xy[:, 1] + e * np.cos(h)
    return path_msg(xs, ys, h + dpsi, stamp_ns)


# --- condition and command <-> JointState ----------------------------------------------------

def condition_to_msg(c: Condition):
    from sensor_msgs.msg import JointState

    msg = JointState()
    msg.header = _header(c.stamp_ns, BASE_FRAME)
    msg.name = list(CONDITION_NAMES)
    msg.position = [float(c.alpha), float(c.switch_flag), float(c.updated), *map(float, c.rms),
                    *map(float, c.raw)]
    return msg


def condition_from_msg(msg, classifier_params=None) -> Condition:
    """Rebuild a :class:`Condition` (memberships recomputed when ``classifier_params`` is given,
    else NaN: they are not transmitted)."""
    names = list(msg.name)
    if names != list(CONDITION_NAMES) or len(msg.position) != len(CONDITION_NAMES):
        raise ValueError(f"condition message needs names {list(CONDITION_NAMES)}, got {names}")
    v = [float(x) for x in msg.position]
    rms = tuple(v[3:7])
    if classifier_params is not None:
        mem = condition_indicator(rms, classifier_params)[1]
    else:
        mem = (math.nan,) * 4
    return Condition(header_stamp_ns(msg), v[0], v[1] >= 0.5, rms, tuple(mem), tuple(v[7:11]), v[2] >= 0.5)


def command_to_msg(stamp_ns: int, steering_angle: float, acceleration: float, front_force: float):
    from sensor_msgs.msg import JointState

    msg = JointState()
    msg.header = _header(stamp_ns, BASE_FRAME)
    msg.name = list(COMMAND_NAMES)
    msg.position = [float(steering_angle), float(acceleration), float(front_force)]
    return msg


def command_from_msg(msg) -> tuple[int, float, float, float]:
    """``(stamp_ns, steering_angle, acceleration, front_force)``; ValueError on a bad layout."""
    names = list(msg.name)
    pos = [float(x) for x in msg.position]
    if len(pos) != len(names) or any(n not in names for n in COMMAND_NAMES[:2]):
        raise ValueError(f"command message needs names {list(COMMAND_NAMES)}, got {names}")
    d = dict(zip(names, pos))
    return header_stamp_ns(msg), d["steering_angle"], d["acceleration"], d.get("front_lateral_force", 0.0)


def diagnostics_msg(cmd, stamp_ns: int):
    """DiagnosticArray with one status ``mpc_controller`` for a ControlCommand."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

    sol = cmd.solution
    st = DiagnosticStatus()
    st.level = DiagnosticStatus.OK if sol.solved else DiagnosticStatus.WARN
    st.name = DIAGNOSTIC_NAME
    st.hardware_id = "path_tracking_mpc"
    st.message = f"{cmd.tracking_error}: {sol.status}"
    values = {"solve_time_ms": repr(1e3 * sol.solve_time), "qp_status": str(sol.status),
              "iterations": str(int(sol.iterations)), "tracking_error": cmd.tracking_error,
              "alpha": repr(float(cmd.alpha)), "front_lateral_force": repr(float(cmd.front_force)),
              "station": repr(float(cmd.station)), "lateral_error": repr(float(cmd.lateral_error))}
    st.values = [KeyValue(key=k, value=values[k]) for k in DIAGNOSTIC_KEYS]
    arr = DiagnosticArray()
    arr.header = _header(stamp_ns, BASE_FRAME)
    arr.status = [st]
    return arr


def diagnostics_values(msg) -> dict[str, str] | None:
    """key -> value of the ``mpc_controller`` status of a DiagnosticArray (None if absent)."""
    for st in msg.status:
        if st.name == DIAGNOSTIC_NAME:
            return {kv.key: kv.value for kv in st.values}
    return None


# --- running a node -----------------------------------------------------------------------------

def run_node(make_node: Callable[[], Any], args: list[str] | None = None) -> int:
    """``rclpy.init``, build the node (its ``setup()`` may raise :class:`ConfigError`), spin until
    SIGINT/SIGTERM, shut down. Returns the process exit code: 0, or 2 for a configuration error
    (logged once as FATAL, naming the parameter)."""
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    from .ros_params import set_process_args

    set_process_args(args)
    rclpy.init(args=args)
    node = None
    rc = 0
    try:
        node = make_node()
        try:
            node.setup()
        except ConfigError as exc:
            node.get_logger().fatal(f"invalid configuration: {exc}")
            return 2
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            try:
                node.destroy_node()
            except Exception as exc:  # noqa: BLE001 - shutting down anyway
                print(f"destroy_node failed: {exc!r}", file=sys.stderr)
        rclpy.try_shutdown()
    return rc


class WallTimer:
    """Monotonic stopwatch (resend periods)."""

    def __init__(self):
        self.t = time.monotonic()

    def reset(self) -> None:
        self.t = time.monotonic()

    def elapsed(self) -> float:
        return time.monotonic() - self.t


def steady_clock():
    from rclpy.clock import Clock, ClockType

    return Clock(clock_type=ClockType.STEADY_TIME)


def answered_before(node, stamp_ns: int, publish: Callable[[Any], None]) -> bool:
    """Lockstep bookkeeping shared by the classifier and controller nodes.

    False for a new stamp (the caller computes its answer and sets ``node.last_stamp`` and
    ``node.cached``). True when the stamp was already handled: a repeat (the plant's resend) is
    answered again from ``node.cached`` without touching any state; an older stamp is dropped.
    """
    last = node.last_stamp
    if last is None or stamp_ns > last:
        return False
    if stamp_ns == last:
        node.republished += 1
        publish(node.cached)
    return True


def accept_measurement(node, m: Measurement, publish: Callable[[Any], None], skipped: str) -> bool:
    """The lockstep gate in front of the classifier and the controller: True for a new, finite
    measurement. A non-finite one is logged (``skipped`` says what happens to it) and dropped; a
    repeated or older stamp goes to :func:`answered_before`."""
    if not m.is_finite():
        node.get_logger().error(f"non-finite measurement at t={m.time:.3f} s {skipped}",
                                throttle_duration_sec=2.0)
        return False
    return not answered_before(node, m.stamp_ns, publish)


def parse_or_log(node, msg, parse: Callable[[Any], Any], topic: str):
    """``parse(msg)``, or None after logging why a latched planning input (track, speed profile)
    was refused; the node keeps what it had and waits for a valid one."""
    try:
        return parse(msg)
    except ValueError as exc:
        node.get_logger().error(f"invalid {topic}: {exc}; waiting for a valid one")
        return None


def all_finite(values: Iterable[float]) -> bool:
    return all(math.isfinite(float(v)) for v in values)


def subscribe_measurements(node, on_measurement: Callable[[Measurement], None]) -> MeasurementAssembler:
    """Subscribe odometry, imu and steering (DATA QoS) and call ``on_measurement`` with each
    complete :class:`Measurement` (a repeated stamp is delivered again)."""
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import Imu, JointState

    assembler = MeasurementAssembler()

    def make(part: str):
        def callback(msg) -> None:
            m = assembler.add(part, msg)
            if m is not None:
                on_measurement(m)
        return callback

    qos = data_qos()
    node.create_subscription(Odometry, TOPIC_ODOMETRY, make("odometry"), qos)
    node.create_subscription(Imu, TOPIC_IMU, make("imu"), qos)
    node.create_subscription(JointState, TOPIC_STEERING, make("steering"), qos)
    return assembler


def same_arrays(a: Mapping[str, np.ndarray], b: Mapping[str, np.ndarray]) -> bool:
    return a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)
