"""The ROS 2 interface of the stack: topic names, types, QoS, labels and code tables.

Only standard interfaces are used, so ``ros2 topic echo``, RViz, Foxglove and ``ros2 bag`` work
as usual. The messages are built and read by :mod:`path_tracking_mpc.ros_codecs`; the lockstep
protocol is :class:`path_tracking_mpc.ros_lockstep.LockstepGate`.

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
  /classifier/condition    std_msgs/Float64MultiArray     DATA              (1, 12): CONDITION_LABEL, the
                                                                           classifier's state at stamp_ns
  /control/command         std_msgs/Float64MultiArray     DATA              (1, 4): COMMAND_LABEL: stamp_ns,
                                                                           steering_angle rad (road wheel),
                                                                           acceleration m/s^2,
                                                                           front_lateral_force N
  /control/predicted_path  nav_msgs/Path                  DATA              map; m
  /control/mpc_step        std_msgs/Float64MultiArray     DATA              (1, 13): MPC_STEP_LABEL, one
                                                                           row per answered stamp
  /diagnostics             diagnostic_msgs/DiagnosticArray diagnostics      1 Hz health of every node
  /parameter_events        rcl_interfaces/ParameterEvent  (rclpy's)         live tuning (recorded)
  /plant/status            std_msgs/String                LATCHED           running | finished:<reason>
  /plant/timing            std_msgs/Float64MultiArray     LATCHED           (1, 7): published, answered,
                                                                           deadline_misses, max_latency_ms,
                                                                           dropped, sim_time s, station m
                                                                           (1 Hz and at the end: the
                                                                           launcher's progress)
  /plant/tire_utilization  std_msgs/Float64MultiArray     DATA              (1, 3): stamp_ns, front, rear;
                                                                           |F| / (mu Fz) of each axle's
                                                                           most used wheel (plant truth)
  /plant/start (service)   std_srvs/Trigger                                 starts the plant

``DATA`` is RELIABLE + VOLATILE + KEEP_LAST(:data:`DATA_DEPTH`) (a lockstep run must never drop
a sample: a reader that falls behind - the recorder, briefly starved of CPU - loses what its
shared-memory port discards unless the writer still holds it for the repair),
``LATCHED`` is RELIABLE + TRANSIENT_LOCAL + KEEP_LAST(1), /clock uses the profile rclpy's
TimeSource subscribes with (best effort, depth 1); /diagnostics is reliable, volatile, depth 10
(as diagnostic_updater). Every message that answers a measurement carries that measurement's
stamp (sim time) - ``header.stamp``, or the ``stamp_ns`` column of a one-row matrix - which is
the key that pairs messages.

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
   (then the predicted path and the /control/mpc_step row).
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

Importing this module does not import rclpy (the QoS helpers do, when called): the bag analysis
uses the names.
"""

from __future__ import annotations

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
TOPIC_MPC_STEP = "/control/mpc_step"
TOPIC_DIAGNOSTICS = "/diagnostics"
TOPIC_PARAMETER_EVENTS = "/parameter_events"
#: the per-step DiagnosticArray of bags recorded before /control/mpc_step (read by analyze only)
LEGACY_TOPIC_CONTROL_DIAGNOSTICS = "/control/diagnostics"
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
    TOPIC_CONDITION: "std_msgs/msg/Float64MultiArray",
    TOPIC_COMMAND: "std_msgs/msg/Float64MultiArray",
    TOPIC_PREDICTED_PATH: "nav_msgs/msg/Path",
    TOPIC_MPC_STEP: "std_msgs/msg/Float64MultiArray",
    TOPIC_DIAGNOSTICS: "diagnostic_msgs/msg/DiagnosticArray",
    TOPIC_PARAMETER_EVENTS: "rcl_interfaces/msg/ParameterEvent",
    TOPIC_STATUS: "std_msgs/msg/String",
    TOPIC_TIRE_UTILIZATION: "std_msgs/msg/Float64MultiArray",
    TOPIC_TIMING: "std_msgs/msg/Float64MultiArray",
}

CONDITION_NAMES = ("alpha", "switch_flag", "updated", "rms_yaw_acceleration", "rms_lateral_jerk",
                   "rms_velocity_heading_error", "rms_velocity_heading_error_rate", "yaw_acceleration",
                   "lateral_jerk", "velocity_heading_error", "velocity_heading_error_rate")
COMMAND_NAMES = ("steering_angle", "acceleration", "front_lateral_force")
#: the one-row layouts of /classifier/condition and /control/command (bags recorded before these
#: carried the same values as sensor_msgs/JointState ``name``/``position``: still decoded)
CONDITION_LABEL = ",".join(("stamp_ns", *CONDITION_NAMES))
COMMAND_LABEL = ",".join(("stamp_ns", *COMMAND_NAMES))
TRACK_LABEL = "s,x,y,heading,curvature"
PROFILE_LABEL = "s,speed,acceleration"
UTILIZATION_LABEL = "stamp_ns,front,rear"
TIMING_LABEL = ("published,answered,deadline_misses,max_latency_ms,dropped,"
                "max_publish_lateness_ms,misses_after_late_publish,sim_time,station")
#: the layout before max_publish_lateness_ms / misses_after_late_publish (old bags still decode)
TIMING_LABEL_V1 = "published,answered,deadline_misses,max_latency_ms,dropped,sim_time,station"
MPC_STEP_LABEL = ("stamp_ns,qp_status,solve_time_ms,iterations,tracking_error,alpha,front_lateral_force,"
                  "station,lateral_error,heading_error,speed_reference,steering_angle,acceleration")
#: the status name of the legacy per-step DiagnosticArray (old bags)
LEGACY_DIAGNOSTIC_NAME = "mpc_controller"

#: ``qp_status`` column of /control/mpc_step: the code of every QP status string the solvers
#: return (DAQP and OSQP); a step that fell back (``"fallback: <reason>"``, the shifted last plan
#: applied) has ``FALLBACK_CODE_OFFSET + code(reason)``. A string outside the table has code
#: ``UNKNOWN_QP_STATUS`` (decoded as ``"unknown"``; the node's /diagnostics names the string).
QP_STATUS_CODES: dict[str, int] = {
    "solved": 0, "solved inaccurate": 1, "solved soft": 2, "low_speed": 3,
    "primal infeasible": 10, "primal infeasible inaccurate": 11, "dual infeasible": 12,
    "dual infeasible inaccurate": 13, "unbounded": 14, "nonconvex": 15, "problem non convex": 16,
    "cycling": 20, "iteration limit": 21, "maximum iterations reached": 22, "run time limit reached": 23,
    "initial active set overdetermined": 24, "interrupted": 30, "interrupted by user": 31, "unsolved": 32,
    "forced failure": 33, "kapania": 40, "pure_pursuit": 41, "stanley": 42, "excitation": 43,
}
FALLBACK_CODE_OFFSET = 100
UNKNOWN_QP_STATUS = 99
#: ``tracking_error`` column: the output of (31) used at the step
TRACKING_ERROR_CODES = {"original": 0, "beta": 1, "beta_ss": 2,
                        "kapania": 10, "pure_pursuit": 11, "stanley": 12,  # baselines: no tracking error
                        "excitation": 13}  # ptmpc excite's manoeuvre

STATUS_RUNNING = "running"
STATUS_FINISHED = "finished"
#: /plant/status while the watchdog brakes (no valid command), then once the car stands still
STATUS_WATCHDOG = "running:watchdog"
STATUS_WATCHDOG_STOPPED = "running:watchdog_stopped"
#: below this speed (m/s) a car braked by the watchdog counts as standing still
STANDSTILL_SPEED = 0.1


# --- QoS ------------------------------------------------------------------------------------

#: history of the DATA topics: 2 s of a 10x lockstep loop. Measured: with 100 (0.2 s at 10x) a
#: recorder that stalled for a moment lost blocks of 26-110 consecutive samples on a demo lap.
DATA_DEPTH = 1000


def data_qos():
    """Measurements, conditions, commands, predictions, diagnostics: never drop in lockstep."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=DATA_DEPTH,
                      reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)


def latched_qos():
    """Planning topics and the plant status: late joiners get the last message."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


def clock_qos():
    """What rclpy's TimeSource subscribes /clock with (best effort, depth 1)."""
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    return QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
