"""The ROS 2 interface of the stack: topic names, types, QoS, labels and code tables.

Only standard interfaces are used, so ``ros2 topic echo``, RViz, Foxglove and ``ros2 bag`` work
as usual. The messages are built and read by :mod:`path_tracking_mpc.ros.codecs`; the lockstep
protocol is :class:`path_tracking_mpc.ros.lockstep.LockstepGate`.

Every fact of the topic table lives once, as data here: :data:`TOPICS` (one :class:`Topic` per
topic: type, :class:`QosSpec`, publishing and subscribing nodes, meaning, and for the
Float64MultiArray matrices the :class:`Column` list with units, for the typed per-step messages
(command, condition) their fields), :data:`SERVICES` and the QoS
specs :data:`DATA_QOS`, :data:`LATCHED_QOS`, ... The labels (:data:`TIMING_LABEL`, ...) and
:data:`TOPIC_TYPES` are derived from those records, and ``docs/ros_interface.md`` is generated
from them (``tools/generate_docs.py``; a test fails when it is stale), so the table is never
written by hand. Names are relative (``vehicle/odometry``), so ``-r __ns:=/car1`` moves a whole
stack to ``/car1/...`` and ``-r control/command:=control/cmd_x`` renames one topic, as in any ROS
package; only :data:`GLOBAL_TOPICS` (``/clock``, ``/diagnostics``, ``/parameter_events``) are
absolute (N cars in lockstep each remap ``-r /clock:=/carN/clock``). Every message that
answers a measurement carries that measurement's stamp (sim time) - ``header.stamp``, or the
``stamp_ns`` column of a one-row matrix - which is the key that pairs messages.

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
the same floats as :func:`path_tracking_mpc.studies.runner.run_closed_loop`: yaw travels as the quaternion
of :func:`~path_tracking_mpc.measurement.quaternion_from_yaw` and comes back through
:func:`~path_tracking_mpc.measurement.yaw_from_quaternion`, i.e. exactly
:func:`~path_tracking_mpc.measurement.as_transmitted`; every other value is a float64 field.

Importing this module does not import rclpy (:meth:`QosSpec.profile` does, when called): the bag
analysis and the docs generator use the names.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..classifier import CANDIDATE_VARIABLES, PAPER_VARIABLES, VARIABLE_MEANINGS, VARIABLE_UNITS
from ..loop_timing import TIMING_KEYS

# --- names ----------------------------------------------------------------------------------

#: the launcher's pid, set in its nodes' environment (:func:`~path_tracking_mpc.stack.processes.child_env`);
#: a node whose parent is no longer this pid shuts down (:func:`~path_tracking_mpc.ros.node.parent_watch`)
PARENT_PID_ENV = "PTMPC_PARENT_PID"

TOPIC_CLOCK = "/clock"
TOPIC_ODOMETRY = "vehicle/odometry"
TOPIC_IMU = "vehicle/imu"
TOPIC_STEERING = "vehicle/steering"
TOPIC_PATH = "planning/path"
TOPIC_ROAD_MARKERS = "planning/road_markers"
TOPIC_TRACK = "planning/track"
TOPIC_SPEED_PROFILE = "planning/speed_profile"
TOPIC_CONDITION = "classifier/condition"
TOPIC_COMMAND = "control/command"
TOPIC_PREDICTED_PATH = "control/predicted_path"
TOPIC_MPC_STEP = "control/mpc_step"
TOPIC_CONTROL_MARKERS = "control/markers"
TOPIC_DIAGNOSTICS = "/diagnostics"
TOPIC_PARAMETER_EVENTS = "/parameter_events"
#: the per-step DiagnosticArray of bags recorded before /control/mpc_step (read by analyze only)
LEGACY_TOPIC_CONTROL_DIAGNOSTICS = "control/diagnostics"
TOPIC_STATUS = "plant/status"
TOPIC_TIRE_UTILIZATION = "plant/tire_utilization"
TOPIC_TIMING = "plant/timing"
SERVICE_START = "plant/start"
#: which scenario, track and shared parameters each node runs (ros.identity)
TOPIC_RUN_IDENTITY = "run/identity"
#: every node's own reset service (private: /NS/<node>/reset)
SERVICE_RESET = "~/reset"
#: the names that stay absolute (ROS convention: one per graph); every other name is relative
GLOBAL_TOPICS = (TOPIC_CLOCK, TOPIC_DIAGNOSTICS, TOPIC_PARAMETER_EVENTS)


def resolve(name: str, namespace: str = "/") -> str:
    """The fully qualified name of an interface name for a node in ``namespace`` (no remaps):
    ``resolve(TOPIC_ODOMETRY, "/car1")`` is ``/car1/vehicle/odometry``; absolute names as they are."""
    if name.startswith("/"):
        return name
    return f"{namespace.rstrip('/')}/{name}"


def relative(name: str) -> str:
    """A recorded (fully qualified) name as a node publishes it, so ``__ns`` and remaps move it:
    ``/vehicle/odometry`` -> ``vehicle/odometry``; :data:`GLOBAL_TOPICS` stay absolute."""
    return name if name in GLOBAL_TOPICS else name.lstrip("/")


MAP_FRAME = "map"
BASE_FRAME = "base_link"
STEERING_JOINT = "front_steering_angle"
#: /control/command's second joint: a virtual prismatic joint along base_link x (the car's travel),
#: whose acceleration is the longitudinal acceleration request
LONGITUDINAL_JOINT = "base_longitudinal"
COMMAND_JOINTS = (STEERING_JOINT, LONGITUDINAL_JOINT)

STATUS_RUNNING = "running"
STATUS_FINISHED = "finished"
#: /plant/status (``refused:<why>``) while the plant's shared parameters differ from the path publisher's
STATUS_REFUSED = "refused"
#: /plant/status while the watchdog brakes (no valid command), then once the car stands still
STATUS_WATCHDOG = "running:watchdog"
STATUS_WATCHDOG_STOPPED = "running:watchdog_stopped"
#: below this speed (m/s) a car braked by the watchdog counts as standing still
STANDSTILL_SPEED = 0.1

#: the recorder's exit code when it stopped because its bag could not be written (a full disk, an
#: I/O error); its last log line then starts with :data:`RECORDER_WRITE_FAILED` and the reason
RECORDER_WRITE_FAILED_EXIT = 3
RECORDER_WRITE_FAILED = "recording stopped: write failed: "

# the nodes of the records below (each node module's NODE_NAME; a test checks them against the
# publishers and subscriptions the node modules create)
_PLANT, _PATH, _CLASSIFIER, _CONTROLLER = "plant_simulator", "path_publisher", "condition_classifier", \
    "mpc_controller"
_RECORDER, _RELAY, _FOXGLOVE = "bag_recorder", "link_relay", "foxglove_live"
#: the launcher's own rclpy node (path_tracking_mpc.stack.launcher): start, progress, the end
LAUNCHER_NODE = "ptmpc_launcher"
#: a publisher entry meaning every rclpy node of the stack (rclpy's own topics)
EVERY_NODE = "every node"
#: nodes that subscribe every topic of :data:`TOPIC_TYPES` (not repeated in each record):
#: the recorder (always) and the live view (``ptmpc launch --foxglove``)
ALL_TOPICS_READERS = (_RECORDER, _FOXGLOVE)


# --- records ----------------------------------------------------------------------------------

@dataclass(frozen=True)
class QosSpec:
    """One QoS profile of the stack, as data: KEEP_LAST(``depth``), ``reliability`` and
    ``durability`` spelled as rosbag2 stores them (``reliable`` | ``best_effort``,
    ``volatile`` | ``transient_local``); ``why`` it is this profile."""

    name: str
    depth: int
    reliability: str
    durability: str
    why: str

    def profile(self):
        """The rclpy QoSProfile (imports rclpy)."""
        # ROS on use: bags and their analysis load this module without rclpy
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

        return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=self.depth,
                          reliability=ReliabilityPolicy[self.reliability.upper()],
                          durability=DurabilityPolicy[self.durability.upper()])


@dataclass(frozen=True)
class Column:
    """One column of a Float64MultiArray matrix topic: its label, unit (``-`` dimensionless,
    ``count``, ``code`` for a code table, ``0/1`` for a flag) and meaning."""

    name: str
    unit: str
    meaning: str


@dataclass(frozen=True)
class Topic:
    """One topic of the stack: what the docs table and the recorder need to know about it.
    ``columns`` (Float64MultiArray only): ``layout.dim[1]`` in order, ``rows`` the ``dim[0]``
    (``samples``) count: ``"1"`` for the per-step rows, ``"n"`` for the planning matrices;
    ``fields`` (typed messages): the field paths a reader uses, with units."""

    name: str
    type: str
    qos: QosSpec
    publishers: tuple[str, ...]
    subscribers: tuple[str, ...]
    meaning: str
    frame: str = ""
    columns: tuple[Column, ...] = ()
    rows: str = "1"
    #: a typed per-step message (not a matrix): the fields a reader uses, with units
    fields: tuple[Column, ...] = ()

    @property
    def label(self) -> str:
        """``layout.dim[1].label``: the column names joined by commas (empty without columns)."""
        return ",".join(c.name for c in self.columns)


@dataclass(frozen=True)
class Service:
    name: str
    type: str
    qos: QosSpec
    servers: tuple[str, ...]
    clients: tuple[str, ...]
    meaning: str


# --- QoS ------------------------------------------------------------------------------------

#: history of the DATA topics: 2 s of a 10x lockstep loop. Measured: with 100 (0.2 s at 10x) a
#: recorder that stalled for a moment lost blocks of 26-110 consecutive samples on a demo lap.
DATA_DEPTH = 1000

DATA_QOS = QosSpec("DATA", DATA_DEPTH, "reliable", "volatile",
                   "a lockstep run must never drop a sample: a reader that falls behind (the recorder, "
                   "briefly starved of CPU) loses what its shared-memory port discards unless the writer "
                   "still holds it for the repair; the depth is 2 s of a 10x lockstep loop")
LATCHED_QOS = QosSpec("LATCHED", 1, "reliable", "transient_local", "late joiners get the last message")
CLOCK_QOS = QosSpec("CLOCK", 1, "best_effort", "volatile", "what rclpy's TimeSource subscribes /clock with")
DIAGNOSTICS_QOS = QosSpec("DIAGNOSTICS", 10, "reliable", "volatile",
                          "what diagnostic_updater publishes with (ros.diagnostics.diagnostics_qos)")
PARAMETER_EVENTS_QOS = QosSpec("PARAMETER_EVENTS", 1000, "reliable", "volatile",
                               "rclpy's own publisher (rclpy.qos.qos_profile_parameter_events)")
SERVICES_QOS = QosSpec("SERVICES", 10, "reliable", "volatile", "rclpy's qos_profile_services_default")
#: every profile, in the order the docs list them
QOS_SPECS = (DATA_QOS, LATCHED_QOS, CLOCK_QOS, DIAGNOSTICS_QOS, PARAMETER_EVENTS_QOS, SERVICES_QOS)


def data_qos():
    """Measurements, conditions, commands, predictions, diagnostics: never drop in lockstep."""
    return DATA_QOS.profile()


def latched_qos():
    """Planning topics and the plant status: late joiners get the last message."""
    return LATCHED_QOS.profile()


def clock_qos():
    """What rclpy's TimeSource subscribes /clock with (best effort, depth 1)."""
    return CLOCK_QOS.profile()


# --- matrix columns ---------------------------------------------------------------------------

_STAMP = Column("stamp_ns", "ns", "stamp of the measurement answered (as float64: exact below 2^53 ns)")

TRACK_COLUMNS = (
    Column("s", "m", "station along the path"),
    Column("x", "m", "position in map"),
    Column("y", "m", "position in map"),
    Column("heading", "rad", "path heading psi_r"),
    Column("curvature", "1/m", "path curvature kappa"),
)
PROFILE_COLUMNS = (
    Column("s", "m", "station along the path"),
    Column("speed", "m/s", "speed reference U_xd(s)"),
    Column("acceleration", "m/s^2", "acceleration reference a_ref(s)"),
)


def _variable_columns(variables) -> tuple[Column, ...]:
    """The RMS at the last update, then the value at this step, of each of ``variables``."""
    return (*(Column(f"rms_{v}", VARIABLE_UNITS[v],
                     f"RMS of {v} over classifier.rms_window, at the last update") for v in variables),
            *(Column(v, VARIABLE_UNITS[v], f"{VARIABLE_MEANINGS[v]}, at this step") for v in variables))


# the classifier's values (the one-row matrix of bags before the JointState: stamp_ns, then
# CONDITION_NAMES) and the variables (classifier.VARIABLES) with the units of their limits: Table 1's four
# in the first 12 columns (the layout of bags before the candidates, CONDITION_LABEL_V1), the
# candidates after them
CONDITION_COLUMNS = (
    _STAMP,
    Column("alpha", "-", "condition indicator, 0..1"),
    Column("switch_flag", "0/1",
           "1: transient (alpha >= classifier.transient_threshold): y3 in switched mode"),
    Column("updated", "0/1", "1: alpha was recomputed at this step (every classifier.buffer_time)"),
    *_variable_columns(PAPER_VARIABLES),
    *_variable_columns(CANDIDATE_VARIABLES),
)
#: the one-row matrix of /control/command in bags before the JointTrajectory (still decoded)
COMMAND_COLUMNS = (
    _STAMP,
    Column("steering_angle", "rad", "road-wheel angle request"),
    Column("acceleration", "m/s^2", "longitudinal acceleration request"),
    Column("front_lateral_force", "N", "F_yf* of (33), one front tire"),
)
MPC_STEP_COLUMNS = (
    _STAMP,
    Column("qp_status", "code",
           "QP_STATUS_CODES of the solver's status (+ FALLBACK_CODE_OFFSET on a fallback)"),
    Column("solve_time_ms", "ms", "QP build + solve"),
    Column("iterations", "count", "solver iterations"),
    Column("tracking_error", "code", "TRACKING_ERROR_CODES: the output of (31) used at the step"),
    Column("alpha", "-", "condition indicator used (NaN unless mpc.mode is switched)"),
    Column("front_lateral_force", "N", "F_yf* of (33), one front tire"),
    Column("station", "m", "s on the path"),
    Column("lateral_error", "m", "e, left positive"),
    Column("heading_error", "rad", "dpsi"),
    Column("speed_reference", "m/s", "U_xd at the station"),
    Column("steering_angle", "rad", "road-wheel angle commanded"),
    Column("acceleration", "m/s^2", "longitudinal acceleration commanded"),
    Column("beta_ss_weight", "-", "w of switched: 0 y2, 1 y3, between the blend of both (NaN unless "
                                  "mpc.mode is switched; mpc.switch_weight_rate ramps it)"),
)
_NOT_COMMANDED = "NaN (not commanded)"
#: /control/command (trajectory_msgs/JointTrajectory of :data:`COMMAND_JOINTS`, one point): what
#: each field carries; every other value of the point is NaN
COMMAND_FIELDS = (
    Column("header.stamp", "s", "stamp of the measurement answered (exact: the lockstep key)"),
    Column("header.frame_id", "-", BASE_FRAME),
    Column("joint_names", "-", ", ".join(COMMAND_JOINTS)),
    Column("points[0].positions", "rad, -", f"[steering_angle: road-wheel angle request, {_NOT_COMMANDED}]"),
    Column("points[0].velocities", "-", f"[{_NOT_COMMANDED}, {_NOT_COMMANDED}]"),
    Column("points[0].accelerations", "-, m/s^2",
           f"[{_NOT_COMMANDED}, acceleration: longitudinal acceleration request]"),
    Column("points[0].effort", "N, -",
           f"[front_lateral_force: F_yf* of (33), one front tire, {_NOT_COMMANDED}]"),
    Column("points[0].time_from_start", "s", "0: applied from the stamp, held for mpc.sample_time"),
)
UTILIZATION_COLUMNS = (
    _STAMP,
    Column("front", "-", "sqrt(Fx^2 + Fy^2) / (mu Fz) of the front axle's most used wheel (plant truth)"),
    Column("rear", "-", "the same for the rear axle"),
)
# /plant/timing is CommandTiming.summary() (loop_timing.TIMING_KEYS, in that order) plus where the
# run is: the keys come from loop_timing, so a key added there is published and documented here
# or the import fails naming it
_TIMING_DOCS = {
    "published": ("count", "measurements published (a resend not counted again)"),
    "answered": ("count", "measurements whose command arrived"),
    "deadline_misses": ("count", "commands later than one period after publication, or not in before "
                                 "the plant stepped on (real time: it applied the previous command)"),
    "max_latency_ms": ("ms", "worst time from publishing a measurement to receiving its command"),
    "dropped": ("count", "measurements never answered (the last one, which ends the run, excepted)"),
    "max_publish_lateness_ms": ("ms", "real time: how late the plant itself published a measurement "
                                      "against its tick schedule t_0 + k Ts"),
    "misses_after_late_publish": ("count", "misses whose command came within one period of publication: "
                                           "the plant's late tick, not the controller"),
    "sim_time": ("s", "sim time of the last measurement"),
    "station": ("m", "station of the last measurement"),
}
#: the columns the plant adds to CommandTiming.summary() (nodes.plant_simulator._publish_timing)
TIMING_RUN_KEYS = ("sim_time", "station")


def _documented_columns(keys, docs) -> tuple[Column, ...]:
    missing = [k for k in keys if k not in docs]
    if missing:
        raise KeyError(f"columns {missing} have no unit and meaning in ros.interface")
    return tuple(Column(k, *docs[k]) for k in keys)


TIMING_COLUMNS = _documented_columns((*TIMING_KEYS, *TIMING_RUN_KEYS), _TIMING_DOCS)

CONDITION_NAMES = tuple(c.name for c in CONDITION_COLUMNS[1:])
#: /classifier/condition (sensor_msgs/JointState): one named value per entry of CONDITION_NAMES
CONDITION_FIELDS = (
    Column("header.stamp", "s", "stamp of the measurement answered (exact: the lockstep key)"),
    Column("name", "-", "the value names below, in this order (readers look them up by name)"),
    Column("velocity", "-", "NaN, one per name (no rates)"),
    Column("effort", "-", "empty"),
    *(Column(f"position[{i}] ({c.name})", c.unit, c.meaning) for i, c in enumerate(CONDITION_COLUMNS[1:])),
)
#: the condition's columns before the candidate variables: Table 1's four only (old bags, also
#: as the JointState names of the oldest)
CONDITION_NAMES_V1 = CONDITION_NAMES[:3 + 2 * len(PAPER_VARIABLES)]
COMMAND_NAMES = tuple(c.name for c in COMMAND_COLUMNS[1:])
#: the one-row layouts of /classifier/condition and /control/command (bags recorded before these
#: carried the same values as sensor_msgs/JointState ``name``/``position``: still decoded)
CONDITION_LABEL = ",".join(c.name for c in CONDITION_COLUMNS)
CONDITION_LABEL_V1 = ",".join((_STAMP.name, *CONDITION_NAMES_V1))
#: the layout of bags from the candidates up to the plan's grip use (2026-12-20), still decoded
CONDITION_LABEL_V2 = ",".join(c.name for c in (
    *CONDITION_COLUMNS[:4], *_variable_columns(PAPER_VARIABLES),
    *_variable_columns(CANDIDATE_VARIABLES[:CANDIDATE_VARIABLES.index("planned_grip_utilization")])))
COMMAND_LABEL = ",".join(c.name for c in COMMAND_COLUMNS)
TRACK_LABEL = ",".join(c.name for c in TRACK_COLUMNS)
PROFILE_LABEL = ",".join(c.name for c in PROFILE_COLUMNS)
UTILIZATION_LABEL = ",".join(c.name for c in UTILIZATION_COLUMNS)
TIMING_LABEL = ",".join(c.name for c in TIMING_COLUMNS)
#: the layout before max_publish_lateness_ms / misses_after_late_publish (old bags still decode)
TIMING_LABEL_V1 = "published,answered,deadline_misses,max_latency_ms,dropped,sim_time,station"
MPC_STEP_LABEL = ",".join(c.name for c in MPC_STEP_COLUMNS)
#: the columns of /control/mpc_step in bags before beta_ss_weight (2026-12-21; still decoded, w NaN)
MPC_STEP_LABEL_BEFORE_WEIGHT = ",".join(c.name for c in MPC_STEP_COLUMNS[:-1])
#: the status name of the legacy per-step DiagnosticArray (old bags)
LEGACY_DIAGNOSTIC_NAME = "mpc_controller"


# --- code tables ------------------------------------------------------------------------------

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
TRACKING_ERROR_CODES = {"original": 0, "beta": 1, "beta_ss": 2, "blend": 3,  # blend: y2, y3 mixed by alpha
                        "kapania": 10, "pure_pursuit": 11, "stanley": 12,  # baselines: no tracking error
                        "excitation": 13}  # ptmpc excite's manoeuvre


# --- the topic table --------------------------------------------------------------------------

_SENSOR_READERS = (_CLASSIFIER, _CONTROLLER)
_PER_STEP = "per measurement, stamped t_k"

#: every topic of the stack, in the order the docs list them (and the recorder records them)
TOPICS: tuple[Topic, ...] = (
    Topic(TOPIC_CLOCK, "rosgraph_msgs/msg/Clock", CLOCK_QOS, (_PLANT,), (_PATH, _RELAY),
          "sim time t_k, per measurement (after the sensors); read by the nodes run with "
          "use_sim_time:=true, not by the loop's nodes (stack.processes.OWN_TIME_NODES)"),
    Topic(TOPIC_ODOMETRY, "nav_msgs/msg/Odometry", DATA_QOS, (_PLANT,), _SENSOR_READERS,
          "pose x, y (m), yaw as a quaternion; twist vx, vy (m/s), yaw rate (rad/s); " + _PER_STEP,
          f"{MAP_FRAME} -> {BASE_FRAME} (twist in {BASE_FRAME})"),
    Topic(TOPIC_IMU, "sensor_msgs/msg/Imu", DATA_QOS, (_PLANT,), _SENSOR_READERS,
          "angular_velocity.z (rad/s), linear_acceleration.x/y (m/s^2, gravity removed); no "
          "orientation (covariance[0] = -1); " + _PER_STEP, BASE_FRAME),
    Topic(TOPIC_STEERING, "sensor_msgs/msg/JointState", DATA_QOS, (_PLANT,), _SENSOR_READERS,
          f"joint {STEERING_JOINT}: position = road-wheel angle (rad), velocity = its mean rate over "
          "the last period (rad/s; 0 at the first), effort empty (not modelled); " + _PER_STEP, BASE_FRAME),
    Topic(TOPIC_PATH, "nav_msgs/msg/Path", LATCHED_QOS, (_PATH,), (),
          "the track samples as poses (m), for RViz; at start and on every relayed path", MAP_FRAME),
    Topic(TOPIC_ROAD_MARKERS, "visualization_msgs/msg/MarkerArray", LATCHED_QOS, (_PATH,), (),
          "the centre line and the road edges at +-ros.markers.ROAD_HALF_WIDTH (m) as LINE_STRIPs "
          "(ros.markers.road_markers), drawn without TF; with every /planning/path", MAP_FRAME),
    Topic(TOPIC_TRACK, "std_msgs/msg/Float64MultiArray", LATCHED_QOS, (_PATH,), (_CLASSIFIER, _CONTROLLER),
          "Track.to_samples(): rebuilds the track bit for bit (codecs.track_from_msg)", MAP_FRAME,
          TRACK_COLUMNS, "n"),
    Topic(TOPIC_SPEED_PROFILE, "std_msgs/msg/Float64MultiArray", LATCHED_QOS, (_PATH,),
          (_CLASSIFIER, _CONTROLLER), "the planned speed profile (codecs.profile_from_msg)", "",
          PROFILE_COLUMNS, "n"),
    Topic(TOPIC_CONDITION, "sensor_msgs/msg/JointState", DATA_QOS, (_CLASSIFIER,), (_CONTROLLER,),
          "the classifier's state (IV-A) at the stamp, as named values; the controller reads it in "
          "mpc.mode switched only; " + _PER_STEP, "", fields=CONDITION_FIELDS),
    Topic(TOPIC_COMMAND, "trajectory_msgs/msg/JointTrajectory", DATA_QOS, (_CONTROLLER,), (_PLANT,),
          "the answer to measurement t_k: the plant steps on the one whose header.stamp is t_k",
          BASE_FRAME, fields=COMMAND_FIELDS),
    Topic(TOPIC_PREDICTED_PATH, "nav_msgs/msg/Path", DATA_QOS, (_CONTROLLER,), (),
          "the MPC's x_1..x_Np placed along the track (codecs.predicted_poses); " + _PER_STEP, MAP_FRAME),
    Topic(TOPIC_CONTROL_MARKERS, "visualization_msgs/msg/MarkerArray", DATA_QOS, (_CONTROLLER,), (),
          "the car body (CUBE at the measured pose, ros.markers.body_box) and the predicted path "
          "(LINE_STRIP, the points of /control/predicted_path), drawn without TF; every "
          "marker_every_steps-th answered stamp, after its command, stamped t_k", MAP_FRAME),
    Topic(TOPIC_MPC_STEP, "std_msgs/msg/Float64MultiArray", DATA_QOS, (_CONTROLLER,), (),
          "what the MPC did, one row per answered stamp (codecs.mpc_step_from_msg)", "", MPC_STEP_COLUMNS),
    Topic(TOPIC_DIAGNOSTICS, "diagnostic_msgs/msg/DiagnosticArray", DIAGNOSTICS_QOS,
          (_PLANT, _PATH, _CLASSIFIER, _CONTROLLER, _RECORDER, _RELAY), (LAUNCHER_NODE,),
          "1 Hz (steady clock) health: one status named after the node, OK / WARN / ERROR with the "
          "reasons of the last second and the totals (ros.diagnostics.NodeDiagnostics); the classifier's "
          "and the controller's are stamped with the last stamp they answered: the launcher names an "
          "unresponsive node from them (loop_timing.AnswerWatch)"),
    Topic(TOPIC_PARAMETER_EVENTS, "rcl_interfaces/msg/ParameterEvent", PARAMETER_EVENTS_QOS,
          (EVERY_NODE,), (),
          "every parameter change (live tuning: ros.params.LiveTuning), recorded in the bag"),
    Topic(TOPIC_STATUS, "std_msgs/msg/String", LATCHED_QOS, (_PLANT,), (LAUNCHER_NODE,),
          f"{STATUS_RUNNING}, then {STATUS_FINISHED}:<reason> (Scenario.end_reason: completed, deviation, "
          f"timeout); in real time {STATUS_WATCHDOG} while the watchdog brakes and "
          f"{STATUS_WATCHDOG_STOPPED} once the car stands still; {STATUS_REFUSED}:<why> when its "
          f"shared parameters differ from path_publisher's ({TOPIC_RUN_IDENTITY})"),
    Topic(TOPIC_RUN_IDENTITY, "diagnostic_msgs/msg/DiagnosticArray", LATCHED_QOS,
          (_PLANT, _PATH, _CLASSIFIER, _CONTROLLER), (_PLANT, _CLASSIFIER, _CONTROLLER, LAUNCHER_NODE),
          "one message per node (each publisher keeps its last): a status named after the node with "
          "values node (its role), the shared parameters it holds (config.run_identity: scenario.*, "
          "vehicle.*, speed_profile.*, mpc.sample_time, the track file's sha256) and their digest, and "
          "under ptmpc launch the launch's run_id (the node parameter, not in the digest); a node whose "
          "run id or shared value differs from path_publisher's refuses the lap (ros.identity)"),
    Topic(TOPIC_TIRE_UTILIZATION, "std_msgs/msg/Float64MultiArray", DATA_QOS, (_PLANT,), (),
          "plant truth for the metrics, once per stamp (not resent), where the plant models it", "",
          UTILIZATION_COLUMNS),
    Topic(TOPIC_TIMING, "std_msgs/msg/Float64MultiArray", LATCHED_QOS, (_PLANT,), (LAUNCHER_NODE,),
          "the loop's deadline counts (loop_timing.CommandTiming.summary()) and where the run is; "
          "1 Hz while running and once at the end: run.json timing, the launcher's progress and its "
          "unresponsive check (answered not growing for --stall-timeout)", "", TIMING_COLUMNS),
)

SERVICES: tuple[Service, ...] = (
    Service(SERVICE_START, "std_srvs/srv/Trigger", SERVICES_QOS, (_PLANT,), (LAUNCHER_NODE,),
            "starts the plant (its autostart parameter false); ros2 service call works too"),
    Service(SERVICE_RESET, "std_srvs/srv/Trigger", SERVICES_QOS, (_PLANT, _PATH, _CLASSIFIER, _CONTROLLER),
            (), "WARN 'reset on request' on /diagnostics; the plant starts a new lap from t = 0, the path "
            "publisher republishes the scenario's track, the classifier and the controller forget the run "
            "(lockstep gate, pending measurements, their state). Without a call they do the same when a "
            "measurement stamp jumps back more than 1 s (a restarted plant): WARN 'reset: time jumped "
            "back from t=... to t=...'"),
)

#: every topic of the stack with its type (what the launcher records)
TOPIC_TYPES: dict[str, str] = {t.name: t.type for t in TOPICS}
#: topics whose publisher keeps the last message for late joiners (transient local)
LATCHED_TOPICS: frozenset[str] = frozenset(t.name for t in TOPICS if t.qos is LATCHED_QOS)
#: the node name DDS reports for an endpoint whose node it has not named yet (rmw's placeholder)
UNNAMED_NODE = "_NODE_NAME_UNKNOWN_"
