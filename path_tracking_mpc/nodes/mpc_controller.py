"""``mpc_controller``: the path-tracking MPC (steering) and the PID speed loop as a ROS 2 node.

Run: ``mpc_controller --ros-args --params-file params.yaml -p use_sim_time:=true`` (override the
mode with ``-p mpc.mode:=beta``). Parameters: every ``vehicle.*``, ``mpc.*``,
``speed_controller.*`` and ``classifier.*`` entry of the schema (see
:mod:`path_tracking_mpc.ros.params`); node-local ``min_subscribers`` (int, 0): do not answer
before /control/command has that many matched readers and /control/mpc_step and
/control/predicted_path at least one (the launcher uses it so the recorder never misses a reply).

Both loops live here: :class:`~path_tracking_mpc.controller.PathTrackingController` runs the MPC
(mode ``mpc.mode``: original | beta | beta_ss | switched) and the speed PID tracking the profile.

Subscribes the latched /planning/track and /planning/speed_profile, then, once it has built its
controller from them (so that a reader of the measurements is one that can answer them),
/vehicle/odometry + /vehicle/imu + /vehicle/steering (paired by stamp), and in ``switched`` mode
/classifier/condition (a measurement is answered only once the condition with the same stamp is
there). Publishes, stamped
with the measurement's stamp:

* /control/command (trajectory_msgs/JointTrajectory,
  :data:`~path_tracking_mpc.ros.interface.COMMAND_FIELDS`): header.stamp, the steering angle (rad,
  road wheel), the acceleration (m/s^2) and the front lateral force (N, one tire);
* /control/predicted_path (nav_msgs/Path, map): the MPC's x_1..x_Np mapped along the track;
* /control/mpc_step (std_msgs/Float64MultiArray): one row of
  :data:`~path_tracking_mpc.ros.interface.MPC_STEP_LABEL` (QP status code, solve time, ...);
* /control/markers (visualization_msgs/MarkerArray, map): the car body as a CUBE at the measured
  pose and the predicted path's points as a LINE_STRIP (:func:`path_tracking_mpc.ros.markers.car_markers`),
  so RViz or Foxglove draws the car without TF; only every node-local ``marker_every_steps``-th
  answered stamp (int, default 5; 0: off), after its command, so the loop stays fast;

``run/identity`` (:mod:`path_tracking_mpc.ros.identity`: no answer while its shared parameters
differ from the path publisher's, ERROR naming the key), and /diagnostics at 1 Hz: WARN on QP
fallbacks, solve times over ``mpc.sample_time`` and
lockstep repeats, ERROR on rejected inputs (non-finite measurements, bad track, profile or
condition messages) and failed steps.

Live tuning (``ros2 param set /mpc_controller mpc.weight_lateral 10.0``): the MPC weights
``mpc.weight_*``, the speed loop's ``speed_controller.kp/ki/kd`` (and the ``classifier.*`` limits,
weights and threshold it uses to rebuild conditions) are checked like at start
(:class:`~path_tracking_mpc.ros.params.LiveTuning`), logged, and apply from the next answered
stamp on; every other parameter is read-only.

Each new stamp is answered once (the MPC warm start and the PID integrate exactly once per
stamp); a repeated stamp republishes the cached command; older stamps are ignored. If several
stamps are waiting (real-time mode, a slow solve), only the newest is answered (in ``switched``
mode the newest whose condition has come: a slow link delays conditions by several periods). A
non-finite measurement is logged (throttled), flagged ERROR on /diagnostics and answered with the
safe command (steering held at the last commanded angle, braking at ``mpc.safe_stop_deceleration``), so
a lockstep loop never stalls on it; the controller's own state is not touched.
"""

from __future__ import annotations

import sys

from nav_msgs.msg import Path
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import MarkerArray

from ..config import MpcParams, VehicleParams
from ..controller import PathTrackingController
from ..mpc import PathTrackingMPC
from ..ros import codecs
from ..ros import interface as iface
from ..ros import markers
from ..ros.codecs import CommandEncoder, PathEncoder, RowEncoder
from ..ros.diagnostics import NodeDiagnostics
from ..ros.identity import RunIdentity
from ..lockstep import ConditionPairing
from ..ros.lockstep import LockstepGate, MatchedReaders, subscribe_measurements
from ..ros.node import (
    freeze_heap,
    parse_or_log,
    path_pair_ready,
    same_arrays,
    spin,
    steady_clock,
    take_profile,
    wait_acked,
)
from ..ros.params import NODE_PREFIXES, NODE_TUNABLE, LiveTuning, declare_core_parameters, declare_local

NODE_NAME = "mpc_controller"


class MpcControllerNode(Node):
    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        prefixes, extra = NODE_PREFIXES[NODE_NAME]
        self.params = declare_core_parameters(self, prefixes, extra, NODE_TUNABLE[NODE_NAME])
        self.mode = self.params["mpc.mode"]
        self.mpc_params = MpcParams.from_params(self.params)
        # One MPC built now, while the path is on its way: numba compiles or loads its kernels
        # (mpc.compiled, ~0.6 s) here, not in the first step's 20 ms.
        self.compiled = PathTrackingMPC(VehicleParams.from_params(self.params), self.mpc_params).compiled
        self.min_subscribers = int(declare_local(self, "min_subscribers", 0,
                                                 "Matched readers needed before answering", 0, 1000))
        self.tuning = LiveTuning(self, self.params, NODE_TUNABLE[NODE_NAME])
        # fault injection (``ptmpc faults``): every QP from this sim time on fails; negative: never
        self.fault_qp_fail_from = float(declare_local(self, "fault_qp_fail_from", -1.0,
                                                      "Fault test: fail every QP from this sim time (s)",
                                                      -1.0, 1e6))
        self.marker_every_steps = int(declare_local(self, "marker_every_steps", 5,
                                                    "Publish control/markers every N answered steps (0: off)",
                                                    0, 100000))
        self._steps_since_markers = 0
        self.controller = None
        self.track = None
        self.profile = None
        self._solve_ms: list[float] = []
        qos, latched = iface.data_qos(), iface.latched_qos()
        self.pub_cmd = self.create_publisher(JointTrajectory, iface.TOPIC_COMMAND, qos)
        self.pub_pred = self.create_publisher(Path, iface.TOPIC_PREDICTED_PATH, qos)
        self.pub_step = self.create_publisher(Float64MultiArray, iface.TOPIC_MPC_STEP, qos)
        self.pub_markers = self.create_publisher(MarkerArray, iface.TOPIC_CONTROL_MARKERS, qos)
        self.gate = LockstepGate(self.pub_cmd.publish)
        # measurements and (switched) conditions by stamp until both halves are here
        self.pairing = ConditionPairing(self.gate, needs_condition=self.mode == "switched")
        n = self.min_subscribers
        self.outputs = MatchedReaders([(self.pub_cmd, n), (self.pub_step, min(n, 1)),
                                       (self.pub_pred, min(n, 1))])
        # per-step messages as serialized bytes (ros.codecs encoders: the same messages, without rclpy's
        # per-field conversion on every publish); x_1..x_Np is Np poses
        self._encode_command = CommandEncoder()
        self._encode_step = RowEncoder(iface.MPC_STEP_LABEL)
        self._encode_path = PathEncoder(self.mpc_params.prediction_horizon, iface.MAP_FRAME)
        self.last_steering = 0.0   # rad, the last commanded angle (held by the safe command)
        self.safe_answers = 0      # measurements answered with the safe command
        self._qp_fault_on = False
        self.diagnostics = NodeDiagnostics(self, self._summary, stamp_ns=lambda: self.gate.last_stamp or 0)
        # shared parameters other than the path publisher's: no answer at all (ros.identity)
        self.identity = RunIdentity(self, NODE_NAME, self.params, self.diagnostics)
        self.create_subscription(Float64MultiArray, iface.TOPIC_TRACK, self._on_track, latched)
        self.create_subscription(Float64MultiArray, iface.TOPIC_SPEED_PROFILE, self._on_profile, latched)
        if self.mode == "switched":
            self.create_subscription(JointState, iface.TOPIC_CONDITION, self._on_condition, qos,
                                     raw=True)  # bytes read by ros.cdr
        # the measurements are subscribed once the controller can answer them (_build): the launcher
        # and the plant's autostart wait for that reader, so a real-time lap's first tick is not
        # due while the path is still on its way
        self._measurement_reader = None
        self.create_service(Trigger, iface.SERVICE_RESET, self._on_reset)
        self.create_timer(0.05, self._process, clock=steady_clock())
        mp = self.mpc_params
        self.get_logger().info(f"mode {self.mode}, Ts={mp.sample_time} s, "
                               f"Nc={mp.control_horizon}, Np={mp.prediction_horizon}, "
                               f"{'compiled' if self.compiled else 'numpy'} MPC step; "
                               f"waiting for {iface.TOPIC_TRACK} and {iface.TOPIC_SPEED_PROFILE}")

    # --- health ----------------------------------------------------------------------------------

    def _summary(self):
        if self.controller is None:
            inputs = ((iface.TOPIC_TRACK, self.track), (iface.TOPIC_SPEED_PROFILE, self.profile))
            missing = [t for t, v in inputs if v is None]
            self.diagnostics.warn("waiting for " + " and ".join(missing))
        times, self._solve_ms = self._solve_ms, []
        values = {"mode": self.mode, "answered": self.gate.answers, "lockstep repeats": self.gate.repeats,
                  "rejected measurements": self.gate.rejected,
                  "future-stamped measurements": self.gate.future, "safe answers": self.safe_answers,
                  "live tuning changes": self.tuning.changes}
        if self.controller is not None:
            values["qp fallbacks"] = self.controller.mpc.fallbacks
            values["safe stops (QP)"] = self.controller.safe_stops
            values["steering at the limit"] = self.controller.steering_limited
            values["qp status counts"] = dict(sorted(self.controller.mpc.status_counts.items()))
        if times:
            values["solve time mean ms (last second)"] = f"{sum(times) / len(times):.3f}"
            values["solve time max ms (last second)"] = f"{max(times):.3f}"
        return f"{len(times)} steps in the last second", values

    # --- planning inputs -------------------------------------------------------------------------

    def _on_track(self, msg) -> None:
        track = parse_or_log(self, msg, codecs.track_from_msg, iface.TOPIC_TRACK, self.diagnostics)
        if track is None:
            return
        if self.track is not None and same_arrays(track.to_samples(), self.track.to_samples()):
            return
        self.track = track
        self.get_logger().info(f"track received: {track}")
        self._build()

    def _on_profile(self, msg) -> None:
        if take_profile(self, msg):
            self._build()

    def _build(self) -> None:
        # a new path on its way (the profile first, then the track): steering on the pair it has
        if not path_pair_ready(self):
            return
        if self.controller is not None:
            self.get_logger().warning("new track or speed profile: the controller restarts")
        self.tuning.take()
        self.params = self.tuning.params
        self.controller = PathTrackingController.from_params(self.params, self.track, self.profile)
        self._qp_fault_on = False
        if self._measurement_reader is None:
            self._measurement_reader = subscribe_measurements(self, self._on_measurement,
                                                              self._on_rejected_sensor)
        freeze_heap()  # the working state out of the 1 Hz collection's way
        self._process()

    # --- measurements ----------------------------------------------------------------------------

    def _on_condition(self, msg) -> None:
        try:
            cond = codecs.condition_from_msg(msg)  # alpha and the flag; memberships are unused here
        except ValueError as exc:
            self.get_logger().error(f"bad condition message: {exc}", throttle_duration_sec=2.0)
            self.diagnostics.error("rejected a bad condition message")
            return
        # kept even when it runs ahead of the measurements (a backlog after a stall): only an
        # answered stamp's condition is dropped, or the controller could never rejoin
        if self.pairing.add_condition(cond.stamp_ns, cond):
            self._process()

    def _on_rejected_sensor(self, topic: str, reason: str, stamp_ns: int | None) -> None:
        self.get_logger().error(f"dropped a {topic} message: {reason}", throttle_duration_sec=2.0)
        self.diagnostics.error(f"rejected a {topic} message (malformed or wrong frame)")
        if stamp_ns is not None and self.gate.is_next(stamp_ns):
            # a measurement in the wrong frame is never acted upon, but its stamp is answered
            # with the safe command, so a lockstep loop does not stall on it
            self._answer_safe(stamp_ns)

    def _answer_safe(self, stamp_ns: int) -> None:
        """Steering held, braking at ``mpc.safe_stop_deceleration``; no state is touched."""
        self.safe_answers += 1
        brake = -self.mpc_params.safe_stop_deceleration
        self.gate.answer_rejected(self._encode_command.encode(stamp_ns, self.last_steering, brake, 0.0))
        self.pairing.discard(stamp_ns)

    def _on_measurement(self, m) -> None:
        if self.identity.refused is not None:
            return  # another scenario or car than the path publisher's: the lap must not run
        verdict = self.gate.admit(m)
        if verdict == LockstepGate.NON_FINITE:
            # answered, so a lockstep loop never stalls: the steering held, braking (the safe
            # command); the controller's state is not touched
            brake = -self.mpc_params.safe_stop_deceleration
            self._answer_safe(m.stamp_ns)
            self.get_logger().error(f"non-finite or implausible measurement ({m.implausible_field()}) at "
                                    f"t={m.time:.3f} s: answered with the safe "
                                    f"command (steering held at {self.last_steering:.4f} rad, {brake} m/s^2)",
                                    throttle_duration_sec=2.0)
            self.diagnostics.error("non-finite measurement answered with the safe command")
        elif verdict == LockstepGate.REPEAT:
            self.diagnostics.warn("lockstep repeat answered from the cache")
        elif verdict == LockstepGate.FUTURE:
            self.gate.report_future(self, self.diagnostics, m)
        if verdict == LockstepGate.RESTART:
            old, new = self.gate.jumped_back
            self._reset(f"time jumped back from t={old / 1e9:.3f} s to t={new / 1e9:.3f} s", keep_upto=new)
        if verdict in (LockstepGate.NEW, LockstepGate.RESTART):
            self.pairing.add_measurement(m)
            if self.controller is not None and self.mode == "switched" and \
                    not self.pairing.has_condition(m.stamp_ns):
                # the condition-free part of the step, while the classifier works on the same
                # measurement (the step reuses it: same floats, less time on the loop's path)
                try:
                    self.controller.prepare(m)
                except ValueError:
                    pass  # the step itself reports it
            self._process()

    def _reset(self, reason: str, keep_upto: int | None = None) -> None:
        """Start over (a new run: the plant restarted, or ``~/reset``): the controller rebuilt on
        the track and profile it has, the pending measurements and the gate forgotten. The
        conditions up to ``keep_upto`` stay: the new run's first may have come before its
        measurement showed the jump."""
        self.get_logger().warning(f"reset: {reason}")
        self.diagnostics.warn(f"reset: {reason}")
        if keep_upto is None:
            self.gate.reset()
        self.pairing.pending.clear()
        self.pairing.conditions = {s: c for s, c in self.pairing.conditions.items()
                                   if keep_upto is not None and s <= keep_upto}
        self.last_steering = 0.0
        if self.controller is not None:
            self.controller = PathTrackingController.from_params(self.params, self.track, self.profile)
            self._qp_fault_on = False

    def _on_reset(self, request, response):
        self._reset("reset on request")
        response.success, response.message = True, "reset"
        return response

    def _process(self) -> None:
        if self.controller is None or self.pairing.ready() is None or not self.outputs.ready() \
                or self.identity.refused is not None:
            return
        # the newest measurement (switched: the newest whose condition is here: when conditions
        # lag more than a period behind, a slow link, waiting for the newest one's would starve
        # the loop); older ones are skipped
        m, cond = self.pairing.take()
        stamp = m.stamp_ns
        tuned = self.tuning.take()
        if tuned is not None:  # live tuning, from this step on
            self.params = tuned
            self.controller.retune(tuned)
            self.get_logger().info(f"live tuning applied from t={m.time:.3f} s")
        if 0.0 <= self.fault_qp_fail_from <= m.time and not self._qp_fault_on:
            self._qp_fault_on = True
            self.controller.mpc.fail_every_qp()
            self.get_logger().warning(f"fault injection: every QP fails from t={m.time:.3f} s on")
        limited = self.controller.steering_limited
        try:
            cmd = self.controller.step(m, cond)
        except ValueError as exc:
            self.get_logger().error(f"controller step failed at t={m.time:.3f} s: {exc}",
                                    throttle_duration_sec=2.0)
            self.diagnostics.error("controller step failed")
            return
        self.gate.answered(stamp, self._encode_command.encode(stamp, cmd.steering_angle, cmd.acceleration,
                                                              cmd.front_force))
        self.last_steering = cmd.steering_angle
        mp = self.mpc_params
        ux = max(m.vx, mp.min_speed)
        poses = codecs.predicted_poses(self.track, cmd.station, ux, mp.sample_time,
                                       cmd.solution.predicted_states)
        if self._encode_path.n != len(poses[0]):
            self._encode_path = PathEncoder(len(poses[0]), iface.MAP_FRAME)
        self.pub_pred.publish(self._encode_path.encode(*poses, stamp))
        self.pub_step.publish(self._encode_step.encode(codecs.mpc_step_row(cmd, stamp)))
        self._publish_markers(m, poses)
        if self.controller.steering_limited > limited:
            self.diagnostics.warn("steering command at vehicle.steering_angle_limit")
        sol = cmd.solution
        self._solve_ms.append(1e3 * sol.solve_time)
        if sol.solve_time > mp.sample_time:
            self.diagnostics.warn(f"solve time over the {1e3 * mp.sample_time:g} ms budget")
        if not sol.solved:
            self.diagnostics.warn(f"QP {sol.status}")
            self.get_logger().warning(f"QP not solved at t={m.time:.3f} s: {sol.status}",
                                      throttle_duration_sec=2.0)

    def _publish_markers(self, m, poses) -> None:
        """/control/markers every ``marker_every_steps``-th answered stamp (the first included),
        after the command: the body at the measured pose, the predicted path's points."""
        if self.marker_every_steps <= 0:
            return
        self._steps_since_markers -= 1
        if self._steps_since_markers > 0:
            return
        self._steps_since_markers = self.marker_every_steps
        p = self.params
        width = max(p["vehicle.track_width_front"], p["vehicle.track_width_rear"])
        self.pub_markers.publish(markers.car_markers(
            m.x, m.y, m.yaw, poses[0], poses[1], m.stamp_ns, p["vehicle.cg_to_front_axle"],
            p["vehicle.cg_to_rear_axle"], width))

    def destroy_node(self):
        # stopped with the stack (another node died, SIGINT): the recorder, stopped last, takes
        # every command published - the plant may have applied it
        wait_acked((self.pub_cmd, self.pub_step, self.pub_pred, self.pub_markers))
        return super().destroy_node()


def main(args=None) -> int:
    return spin(MpcControllerNode, NODE_NAME, args)


if __name__ == "__main__":
    sys.exit(main())
