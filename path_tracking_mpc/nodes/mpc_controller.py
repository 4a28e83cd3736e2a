"""``mpc_controller``: the path-tracking MPC (steering) and the PID speed loop as a ROS 2 node.

Run: ``mpc_controller --ros-args --params-file params.yaml -p use_sim_time:=true`` (override the
mode with ``-p mpc.mode:=beta``). Parameters: every ``vehicle.*``, ``mpc.*``,
``speed_controller.*`` and ``classifier.*`` entry of the schema (see
:mod:`path_tracking_mpc.ros_params`); node-local ``min_subscribers`` (int, 0): do not answer
before /control/command and /control/diagnostics have that many matched readers and
/control/predicted_path at least one (the launcher uses it so the recorder never misses a reply).

Both loops live here: :class:`~path_tracking_mpc.controller.PathTrackingController` runs the MPC
(mode ``mpc.mode``: original | beta | beta_ss | switched) and the speed PID tracking the profile.

Subscribes /vehicle/odometry + /vehicle/imu + /vehicle/steering (paired by stamp), the latched
/planning/track and /planning/speed_profile, and in ``switched`` mode /classifier/condition (a
measurement is answered only once the condition with the same stamp is there). Publishes, stamped
with the measurement's stamp:

* /control/command (sensor_msgs/JointState): steering_angle (rad, road wheel), acceleration
  (m/s^2), front_lateral_force (N, one tire);
* /control/predicted_path (nav_msgs/Path, map): the MPC's x_1..x_Np mapped along the track;
* /control/diagnostics (diagnostic_msgs/DiagnosticArray): status ``mpc_controller`` with
  solve_time_ms, qp_status, iterations, tracking_error, alpha, front_lateral_force, station,
  lateral_error; level OK when the QP solved, else WARN.

Each new stamp is answered once (the MPC warm start and the PID integrate exactly once per
stamp); a repeated stamp republishes the cached command; older stamps are ignored. If several
stamps are waiting (real-time mode, a slow solve), only the newest is answered. Non-finite
measurements are logged (throttled) and not answered.
"""

from __future__ import annotations

import sys

from rclpy.node import Node

from .. import ros_io
from ..config import ConfigError
from ..ros_params import NODE_PREFIXES, declare_core_parameters, declare_local

NODE_NAME = "mpc_controller"


class MpcControllerNode(Node):
    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self.controller = None
        self.track = None
        self.profile = None
        self.pending: dict = {}
        self.conditions: dict = {}
        self.last_stamp = None
        self.cached = None
        self.answered = 0
        self.republished = 0

    def setup(self) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from nav_msgs.msg import Path
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray

        from ..config import ClassifierParams, MpcParams
        from ..controller import MODES

        prefixes, extra = NODE_PREFIXES[NODE_NAME]
        self.params = declare_core_parameters(self, prefixes, extra)
        self.mode = self.params["mpc.mode"]
        if self.mode not in MODES:  # pragma: no cover - the schema checks the choices
            raise ConfigError(f"parameter 'mpc.mode': unknown mode {self.mode!r}")
        self.mpc_params = MpcParams.from_params(self.params)
        self.cparams = ClassifierParams.from_params(self.params)
        self.min_subscribers = int(declare_local(self, "min_subscribers", 0,
                                                 "Matched readers needed before answering", 0, 1000))
        qos, latched = ros_io.data_qos(), ros_io.latched_qos()
        self.pub_cmd = self.create_publisher(JointState, ros_io.TOPIC_COMMAND, qos)
        self.pub_pred = self.create_publisher(Path, ros_io.TOPIC_PREDICTED_PATH, qos)
        self.pub_diag = self.create_publisher(DiagnosticArray, ros_io.TOPIC_DIAGNOSTICS, qos)
        self.create_subscription(Float64MultiArray, ros_io.TOPIC_TRACK, self._on_track, latched)
        self.create_subscription(Float64MultiArray, ros_io.TOPIC_SPEED_PROFILE, self._on_profile, latched)
        if self.mode == "switched":
            self.create_subscription(JointState, ros_io.TOPIC_CONDITION, self._on_condition, qos)
        ros_io.subscribe_measurements(self, self._on_measurement)
        self.create_timer(0.05, self._process, clock=ros_io.steady_clock())
        mp = self.mpc_params
        self.get_logger().info(f"mode {self.mode}, Ts={mp.sample_time} s, "
                               f"Nc={mp.control_horizon}, Np={mp.prediction_horizon}; "
                               f"waiting for {ros_io.TOPIC_TRACK} and {ros_io.TOPIC_SPEED_PROFILE}")

    # --- planning inputs -------------------------------------------------------------------------

    def _on_track(self, msg) -> None:
        track = ros_io.parse_or_log(self, msg, ros_io.track_from_msg, ros_io.TOPIC_TRACK)
        if track is None:
            return
        if self.track is not None and ros_io.same_arrays(track.to_samples(), self.track.to_samples()):
            return
        self.track = track
        self.get_logger().info(f"track received: {track}")
        self._build()

    def _on_profile(self, msg) -> None:
        profile = ros_io.parse_or_log(self, msg, ros_io.profile_from_msg, ros_io.TOPIC_SPEED_PROFILE)
        if profile is None:
            return
        if self.profile is not None and profile == self.profile:
            return
        self.profile = profile
        self.get_logger().info(f"speed profile received: {len(profile.s)} points")
        self._build()

    def _build(self) -> None:
        from ..controller import PathTrackingController

        if self.track is None or self.profile is None:
            return
        if self.controller is not None:
            self.get_logger().warning("new track or speed profile: the controller restarts")
        self.controller = PathTrackingController.from_params(self.params, self.track, self.profile)
        self._process()

    # --- measurements ----------------------------------------------------------------------------

    def _on_condition(self, msg) -> None:
        try:
            cond = ros_io.condition_from_msg(msg, self.cparams)
        except ValueError as exc:
            self.get_logger().error(f"bad condition message: {exc}", throttle_duration_sec=2.0)
            return
        if self.last_stamp is not None and cond.stamp_ns <= self.last_stamp:
            return
        self.conditions[cond.stamp_ns] = cond
        while len(self.conditions) > 1000:
            del self.conditions[min(self.conditions)]
        self._process()

    def _on_measurement(self, m) -> None:
        if not ros_io.accept_measurement(self, m, self.pub_cmd.publish, "not answered"):
            return
        self.pending[m.stamp_ns] = m
        self._process()

    def _outputs_ready(self) -> bool:
        n = self.min_subscribers
        return (self.pub_cmd.get_subscription_count() >= n and self.pub_diag.get_subscription_count() >= n
                and self.pub_pred.get_subscription_count() >= min(n, 1))

    def _process(self) -> None:
        if not self.pending or self.controller is None or not self._outputs_ready():
            return
        stamp = max(self.pending)
        cond = None
        if self.mode == "switched":
            cond = self.conditions.get(stamp)
            if cond is None:
                return
        m = self.pending[stamp]
        self.pending.clear()
        for s in [s for s in self.conditions if s <= stamp]:
            del self.conditions[s]
        try:
            cmd = self.controller.step(m, cond)
        except ValueError as exc:
            self.get_logger().error(f"controller step failed at t={m.time:.3f} s: {exc}",
                                    throttle_duration_sec=2.0)
            return
        self.last_stamp = stamp
        self.answered += 1
        self.cached = ros_io.command_to_msg(stamp, cmd.steering_angle, cmd.acceleration, cmd.front_force)
        self.pub_cmd.publish(self.cached)
        ux = max(m.vx, self.mpc_params.min_speed)
        self.pub_pred.publish(ros_io.predicted_path_msg(
            self.track, cmd.station, ux, self.mpc_params.sample_time, cmd.solution.predicted_states, stamp))
        self.pub_diag.publish(ros_io.diagnostics_msg(cmd, stamp))
        if not cmd.solution.solved:
            self.get_logger().warning(f"QP not solved at t={m.time:.3f} s: {cmd.solution.status}",
                                      throttle_duration_sec=2.0)


def main(args=None) -> int:
    return ros_io.run_node(MpcControllerNode, args)


if __name__ == "__main__":
    sys.exit(main())
