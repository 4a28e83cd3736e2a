"""``plant_simulator``: the simulated car as a ROS 2 node (publishes /clock and the sensors).

Run: ``plant_simulator --ros-args --params-file params.yaml -p use_sim_time:=true`` (or
``python -m path_tracking_mpc.nodes.plant_simulator ...``). Parameters: every ``vehicle.*``, ``plant.*`` and
``scenario.*`` entry of the schema plus ``mpc.sample_time`` (see
:mod:`path_tracking_mpc.ros.params`), and node-local ones:

* ``lockstep`` (bool, true): wait for the command of measurement k before stepping to k + 1;
  false: real time, a wall-clock timer every Ts applies the latest command (zero if none).
* ``autostart`` (bool, true): start by itself once the odometry publisher has
  ``min_subscribers`` matched readers; false: wait for the ``/plant/start`` service
  (std_srvs/Trigger). Either way the first measurement waits until odometry, imu and steering
  all have ``min_subscribers`` matched readers.
* ``min_subscribers`` (int, 1), ``resend_period`` (s of wall time, 1.0): republish measurement k
  when its command has not come within this time (lockstep).
* ``config_dir``: where relative ``scenario.track_file`` paths resolve.

It publishes its ``run/identity`` (:mod:`path_tracking_mpc.ros.identity`) and does not start or
step while its shared parameters (the scenario, the car, the track's content) differ from the path
publisher's: ``/plant/status`` then says ``refused:parameter '...' differs: ...``.

Publishes /clock (rosgraph_msgs/Clock), /vehicle/odometry (nav_msgs/Odometry, map -> base_link),
/vehicle/imu (sensor_msgs/Imu), /vehicle/steering (sensor_msgs/JointState) and /plant/status
(std_msgs/String, latched: ``running``, then ``finished:<end_reason>``; in real time
``running:watchdog`` while the watchdog brakes, ``running:watchdog_stopped`` once the car stands
still, ``running`` again if valid commands come back; a command answering a measurement more than
``plant.max_command_age`` before the one the plant waits on is ignored: a stalled controller's
backlog neither steers the car nor releases the watchdog) and
/plant/tire_utilization (std_msgs/Float64MultiArray, where the plant models it); subscribes
/control/command (trajectory_msgs/JointTrajectory,
:data:`~path_tracking_mpc.ros.interface.COMMAND_FIELDS`). /diagnostics at 1 Hz: WARN on lockstep
resends, missed control deadlines (real time), too old commands and while waiting to start,
ERROR on rejected (bad or non-finite) commands. The topic table and the lockstep protocol are in
:mod:`path_tracking_mpc.ros.interface`.

The start state and the end rule come from :class:`~path_tracking_mpc.scenario.Scenario`; the end
rule is applied to every published measurement through the same
:class:`~path_tracking_mpc.scenario.RunMonitor` as :func:`path_tracking_mpc.studies.runner.run_closed_loop`.
After the end rule fires the node stops stepping and keeps spinning until it is shut down.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import replace

from nav_msgs.msg import Odometry
from rclpy.duration import Duration
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Float64MultiArray, String
from trajectory_msgs.msg import JointTrajectory
from std_srvs.srv import Trigger

from sim_plant import make_plant_for

from ..config import ConfigError
from ..lockstep import SUPERSEDED, TOO_OLD, UNPUBLISHED, command_verdict
from ..loop_timing import CommandTiming
from ..measurement import as_transmitted, implausible_command_field
from ..ros import codecs
from ..ros import interface as iface
from ..ros.codecs import MeasurementEncoder, RowEncoder
from ..ros.diagnostics import NodeDiagnostics
from ..ros.identity import RunIdentity
from ..ros.node import WallTimer, spin, steady_clock, wait_acked
from ..ros.params import NODE_PREFIXES, declare_core_parameters, declare_local
from ..scenario import Scenario

NODE_NAME = "plant_simulator"

WAITING, STARTING, RUNNING, FINISHED = "waiting", "starting", "running", "finished"
#: its shared parameters differ from the path publisher's (ros.identity): no step until they agree
REFUSED = "refused"


class PlantNode(Node):
    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self.state = WAITING
        self.published = 0        # measurement publications (resends included)
        self.resends = 0
        prefixes, extra = NODE_PREFIXES[NODE_NAME]
        params = declare_core_parameters(self, prefixes, extra)
        self.lockstep = bool(declare_local(self, "lockstep", True, "Wait for each command (lockstep)"))
        self.autostart = bool(declare_local(self, "autostart", True,
                                            "Start once min_subscribers readers are matched"))
        self.min_subscribers = int(declare_local(self, "min_subscribers", 1,
                                                 "Matched readers needed on each sensor topic", 0, 1000))
        self.resend_period = float(declare_local(self, "resend_period", 1.0,
                                                 "Republish measurement k after this wall time (s)",
                                                 0.01, 3600.0))
        # fault injection (``ptmpc faults``): the measurement at this sim time goes out with a NaN
        # speed, once (the car itself is untouched); negative: never
        self.fault_nan_at = float(declare_local(self, "fault_nan_measurement_at", -1.0,
                                                "Fault test: publish a NaN measurement at this sim time (s)",
                                                -1.0, 1e6))
        try:
            self.scenario = Scenario.from_params(params)
            self.plant = make_plant_for(params)
        except (OSError, ValueError) as exc:
            raise ConfigError(str(exc)) from exc
        self.ts = float(params["mpc.sample_time"])
        self.command_timeout = params.plant.command_timeout
        self.max_command_age_ns = round(params.plant.max_command_age * 1e9)
        self.watchdog_deceleration = params.plant.watchdog_deceleration
        self._new_lap()
        self.rejected_commands = 0
        self.stale_commands = 0          # ignored: older than plant.max_command_age
        self.watchdog_engagements = 0
        self._last_pub = WallTimer()
        self._reported_misses = 0

        qos, latched = iface.data_qos(), iface.latched_qos()
        self.pub_clock = self.create_publisher(Clock, iface.TOPIC_CLOCK, iface.clock_qos())
        self.pub_odom = self.create_publisher(Odometry, iface.TOPIC_ODOMETRY, qos)
        self.pub_imu = self.create_publisher(Imu, iface.TOPIC_IMU, qos)
        self.pub_steer = self.create_publisher(JointState, iface.TOPIC_STEERING, qos)
        self.pub_status = self.create_publisher(String, iface.TOPIC_STATUS, latched)
        self.pub_utilization = self.create_publisher(Float64MultiArray, iface.TOPIC_TIRE_UTILIZATION, qos)
        # per-step messages as serialized bytes (ros.codecs encoders: the same messages, without rclpy's
        # per-field conversion on every publish)
        self._encode_measurement = MeasurementEncoder()
        self._encode_utilization = RowEncoder(iface.UTILIZATION_LABEL)
        self.pub_timing = self.create_publisher(Float64MultiArray, iface.TOPIC_TIMING, latched)
        self._last_timing_pub = time.monotonic()
        # stamped with the sim time of the last measurement: the plant is the clock and does not
        # subscribe to its own /clock (launcher.OWN_TIME_NODES)
        self.diagnostics = NodeDiagnostics(self, self._summary, stamp_ns=lambda: self.plant.stamp_ns)
        self.create_subscription(JointTrajectory, iface.TOPIC_COMMAND, self._on_command, qos, raw=True)
        self.create_service(Trigger, iface.SERVICE_START, self._on_start)
        self.create_service(Trigger, iface.SERVICE_RESET, self._on_reset)
        self._state_before_refusal = WAITING
        self.identity = RunIdentity(self, NODE_NAME, params, self.diagnostics, on_change=self._on_identity)
        clock = steady_clock()
        self._poll = self.create_timer(0.02, self._on_poll, clock=clock)
        self._rt_timer = None
        self._t_begin: float | None = None
        if not self.lockstep:
            self._rt_timer = self.create_timer(self.ts, self._on_realtime_tick, clock=clock, autostart=False)
        sc = self.scenario.params
        until = f"duration {sc.duration:.2f} s" if sc.duration > 0 else "to the end"
        self.get_logger().info(
            f"scenario '{sc.name}' ({self.scenario.track.length:.1f} m, {until}), plant "
            f"{self.plant.__class__.__name__} ({'compiled' if self.plant.compiled else 'pure Python'} RK4), "
            f"Ts={self.ts} s, "
            f"{'lockstep' if self.lockstep else 'real time'}; "
            + ("autostart" if self.autostart else f"waiting for {iface.SERVICE_START}"))

    # --- health --------------------------------------------------------------------------------

    def _summary(self):
        summary = self.timing.summary()
        misses = int(summary["deadline_misses"])
        if not self.lockstep and misses > self._reported_misses:
            self.diagnostics.warn(f"{misses - self._reported_misses} control deadline(s) missed")
        self._reported_misses = misses
        if self.state == WAITING:
            self.diagnostics.warn("waiting for " + ("subscribers" if self.autostart else iface.SERVICE_START))
        values = {"state": self.state, "lockstep": self.lockstep, "steps": self.steps,
                  "measurement publications": self.published, "resends": self.resends}
        values.update({f"timing {k}": v for k, v in summary.items()})
        values["watchdog engagements"] = self.watchdog_engagements
        values["rejected commands"] = self.rejected_commands
        values["commands too old"] = self.stale_commands
        t = "" if self._pending_stamp is None else f" at t={self._pending_stamp / 1e9:.3f} s"
        return f"{self.state}{t}", values

    # --- start ---------------------------------------------------------------------------------

    def _new_lap(self) -> None:
        """The car back at the scenario's start, time at 0, no command taken (start and ``~/reset``)."""
        self.steps = 0
        self.plant.reset(**self.scenario.initial_state())
        self._monitor = self.scenario.monitor()
        self.timing = CommandTiming(self.ts)
        self._station = 0.0  # m, of the last measurement (/plant/timing)
        self._last_msgs = None
        self._pending_stamp = None
        self._latest_cmd = (0.0, 0.0)
        self._last_cmd_stamp = -1        # newest command stamp taken
        self._held_cmd = (0.0, 0.0)
        self._last_valid_cmd_ns = 0      # plant time of the last valid command (watchdog)
        self.watchdog_active = False
        self.watchdog_stopped = False    # the car stands still under the watchdog
        self._speed = 0.0                # m/s, of the last measurement
        self._fault_done = False
        self._reported_misses = 0

    def _on_reset(self, request, response):
        """A new lap from t = 0 (the other nodes see the time jump back and start over too)."""
        if self.state == REFUSED:
            response.success, response.message = False, f"refused: {self.identity.refused}"
            return response
        if self._rt_timer is not None:
            self._rt_timer.cancel()
        was = self.state
        self._new_lap()
        self.get_logger().warning(f"reset on request ({was}): a new lap from t=0")
        self.diagnostics.warn("reset on request")
        self.state = STARTING if was != WAITING else WAITING
        response.success, response.message = True, "a new lap from t=0"
        self._on_poll()
        return response

    def _on_identity(self, refused: str | None) -> None:
        """Stop stepping while the shared parameters differ from the path publisher's; go on
        from where it stood once they agree."""
        if refused is not None and self.state not in (REFUSED, FINISHED):
            self._state_before_refusal, self.state = self.state, REFUSED
            self.pub_status.publish(String(data=f"{iface.STATUS_REFUSED}:{refused}"))
        elif refused is None and self.state == REFUSED:
            self.state = self._state_before_refusal
            if self.state == RUNNING:
                self.pub_status.publish(String(data=iface.STATUS_RUNNING))

    def _on_start(self, request, response):
        if self.state == WAITING:
            self.state = STARTING
            response.success = True
            response.message = "starting"
            self._on_poll()
        else:
            response.success = self.state in (STARTING, RUNNING)
            response.message = f"already {self.state}" if self.state != REFUSED else \
                f"refused: {self.identity.refused}"
        return response

    def _subscribers_ready(self) -> bool:
        n = self.min_subscribers
        return all(p.get_subscription_count() >= n for p in (self.pub_odom, self.pub_imu, self.pub_steer))

    def _on_poll(self) -> None:
        if self.state == RUNNING and time.monotonic() - self._last_timing_pub >= 1.0:
            self._last_timing_pub = time.monotonic()
            self._publish_timing()
        if self.state == WAITING and self.autostart and self.pub_odom.get_subscription_count() >= \
                self.min_subscribers:
            self.state = STARTING
        if self.state == STARTING and self._subscribers_ready():
            self._begin()
        elif self.state == RUNNING and self.lockstep and self._last_pub.elapsed() > self.resend_period:
            self.resends += 1
            self.get_logger().warning(
                f"no command for t={self._pending_stamp / 1e9:.3f} s within {self.resend_period} s; "
                f"resending the measurement ({self.resends} resends)", throttle_duration_sec=5.0)
            self.diagnostics.warn(f"lockstep resend: no command within {self.resend_period} s")
            self._publish(*self._last_msgs)

    def _begin(self) -> None:
        self.state = RUNNING
        self.pub_status.publish(String(data=iface.STATUS_RUNNING))
        self.get_logger().info("running")
        self._measure_and_publish()
        if self._rt_timer is not None and self.state == RUNNING:
            self._rt_timer.reset()
            self._t_begin = time.monotonic()  # real time: tick k is due at _t_begin + k Ts

    # --- loop ----------------------------------------------------------------------------------

    def _publish(self, clock, odom, imu, steer) -> None:
        now = time.monotonic()
        scheduled = None if self.lockstep or self._t_begin is None else self._t_begin + self.steps * self.ts
        self.timing.on_published(self._pending_stamp, now, scheduled)
        self.pub_odom.publish(odom)
        self.pub_imu.publish(imu)
        self.pub_steer.publish(steer)
        # /clock after the sensors: no node of the control loop reads it (launcher.OWN_TIME_NODES),
        # so it stays off the loop's path (~0.1 ms of the ~2 ms lockstep step)
        self.pub_clock.publish(clock)
        self.published += 1
        self._last_pub.reset()

    def _publish_timing(self) -> None:
        """/plant/timing: the deadline counts and where the run is (sim time, station)."""
        row = {**self.timing.summary(), "sim_time": self._pending_stamp / 1e9, "station": self._station}
        self.pub_timing.publish(codecs.timing_to_msg(row))

    def _measure_and_publish(self) -> None:
        raw = self.plant.measure()
        if 0.0 <= self.fault_nan_at <= raw.stamp_ns / 1e9 and self.steps and not self._fault_done:
            self._fault_done = True
            self.get_logger().warning(f"fault injection: the measurement at t={raw.stamp_ns / 1e9:.3f} s "
                                      "goes out with a NaN speed")
            raw = replace(raw, vx=float("nan"))
        msgs = self._encode_measurement.encode(raw)  # serialized clock, odometry, imu, steering
        self._last_msgs = msgs
        self._pending_stamp = raw.stamp_ns
        self._publish(*msgs)
        use = self.plant.tire_utilization()
        if use is not None:  # plant truth for the metrics, once per stamp (not resent)
            row = codecs.utilization_row(raw.stamp_ns, *use)
            self.pub_utilization.publish(self._encode_utilization.encode(row))
        m = as_transmitted(raw)  # what every subscriber rebuilds, as runner.py sees it
        proj, reason = self._monitor.check(m.stamp_ns, m.x, m.y)
        self._station = proj.s
        self._speed = math.hypot(m.vx, m.vy)  # not just vx: a sliding car still moves
        if reason is not None:
            self._finish(reason, m.time, proj.s)

    def _finish(self, reason: str, t: float, s: float) -> None:
        self.state = FINISHED
        if self._rt_timer is not None:
            self._rt_timer.cancel()
        self.timing.finish(self._pending_stamp)
        # every reader (the recorder) has the run's last samples before anybody hears "finished"
        for pub in (self.pub_odom, self.pub_imu, self.pub_steer, self.pub_utilization):
            pub.wait_for_all_acked(Duration(seconds=1.0))
        self._publish_timing()
        self.pub_status.publish(String(data=f"{iface.STATUS_FINISHED}:{reason}"))
        self.get_logger().info(f"finished: {reason} at t={t:.3f} s, s={s:.2f} m after {self.steps} steps "
                               f"({self.published} measurement publications, {self.resends} resends)")

    def _step(self, steering: float, acceleration: float) -> None:
        misses = self.timing.deadline_misses
        self.timing.on_step_past(self._pending_stamp)
        if self.timing.deadline_misses > misses:
            self.get_logger().warning(
                f"no command for t={self._pending_stamp / 1e9:.3f} s within its period "
                f"({self.timing.deadline_misses} deadlines missed); applying the last one",
                throttle_duration_sec=1.0)
        self.plant.step(steering, acceleration, self.ts)
        self.steps += 1
        self._measure_and_publish()

    def _on_command(self, msg) -> None:
        try:
            stamp, steering, accel, _ = codecs.command_from_msg(msg)
        except ValueError as exc:
            self.get_logger().error(f"bad command message: {exc}", throttle_duration_sec=2.0)
            self.diagnostics.error("rejected a bad command message")
            self.rejected_commands += 1
            return
        verdict = command_verdict(stamp, self._pending_stamp, self._last_cmd_stamp, self.max_command_age_ns)
        if verdict == UNPUBLISHED:
            # it answers no measurement this plant has published: junk, or another plant's loop
            self.get_logger().error(f"rejected a command for t={stamp / 1e9:.3f} s: no such measurement "
                                    "was published yet", throttle_duration_sec=2.0)
            self.diagnostics.error("rejected a command for a measurement not published")
            self.rejected_commands += 1
            return
        if verdict == SUPERSEDED:
            return  # older than a command already taken (a late repeat)
        if verdict == TOO_OLD:
            # a backlog (the controller stalled): about a car that has moved on; it neither
            # steers nor releases the watchdog
            self.stale_commands += 1
            self.get_logger().warning(
                f"ignored a command for t={stamp / 1e9:.3f} s at t={self._pending_stamp / 1e9:.3f} s: older "
                f"than plant.max_command_age ({self.stale_commands} so far)", throttle_duration_sec=2.0)
            self.diagnostics.warn("ignored a command older than plant.max_command_age")
            return
        self._last_cmd_stamp = stamp
        bad = implausible_command_field(steering, accel)
        if bad is not None:
            self.get_logger().error(f"non-finite or implausible command at t={stamp / 1e9:.3f} s "
                                    f"({bad}: {steering}, {accel}); holding the last one",
                                    throttle_duration_sec=2.0)
            self.diagnostics.error("rejected a non-finite or implausible command (held the last one)")
            self.rejected_commands += 1
            steering, accel = self._held_cmd
        else:
            self._last_valid_cmd_ns = self.plant.stamp_ns
        self.timing.on_command(stamp, time.monotonic())
        self._latest_cmd = (steering, accel)
        if self.state != RUNNING or not self.lockstep or stamp != self._pending_stamp:
            return
        self._held_cmd = (steering, accel)
        self._step(steering, accel)

    def _on_realtime_tick(self) -> None:
        if self.state != RUNNING:
            return
        silent = (self.plant.stamp_ns - self._last_valid_cmd_ns) / 1e9
        if silent > self.command_timeout:
            # watchdog: no valid command for too long; hold the steering where it is and brake
            if not self.watchdog_active:
                self.watchdog_active = True
                self.watchdog_engagements += 1
                self.pub_status.publish(String(data=iface.STATUS_WATCHDOG))
                self.get_logger().error(f"no valid command for {silent:.3f} s (sim): holding the steering "
                                        f"and braking at {self.watchdog_deceleration} m/s^2")
            self.diagnostics.error("watchdog: no valid command, braking to a stop")
            self._step(self.plant.steering_angle, -self.watchdog_deceleration)
            if not self.watchdog_stopped and abs(self._speed) < iface.STANDSTILL_SPEED:
                self.watchdog_stopped = True
                self.pub_status.publish(String(data=iface.STATUS_WATCHDOG_STOPPED))
                t = self.plant.stamp_ns / 1e9
                self.get_logger().error(
                    f"the watchdog stopped the car at t={t:.3f} s, s={self._station:.2f} m")
            return
        if self.watchdog_active:
            self.watchdog_active = False
            self.watchdog_stopped = False
            self.pub_status.publish(String(data=iface.STATUS_RUNNING))
            self.get_logger().info("commands are back: the watchdog released the car")
        self._held_cmd = self._latest_cmd
        self._step(*self._latest_cmd)


    def destroy_node(self):
        # the run's own count, for a person reading the log after a crash elsewhere
        self.get_logger().info(f"stopped: {self.steps} steps, {self.published} measurement "
                               f"publications, last stamp t={(self._pending_stamp or 0) / 1e9:.3f} s")
        # stopped mid-run (real time: the plant publishes until SIGTERM; a finished run waited in
        # _finish): the recorder gets every topic of the last measurement, and the final
        # /plant/timing (its count of applied commands, which the launcher checks the bag against)
        if self.state != FINISHED and self._pending_stamp is not None:
            try:
                self._publish_timing()
            except Exception:  # noqa: BLE001 - the context may already be down: nothing to publish
                pass
            wait_acked((self.pub_timing, self.pub_odom, self.pub_imu, self.pub_steer, self.pub_utilization))
        return super().destroy_node()


def main(args=None) -> int:
    return spin(PlantNode, NODE_NAME, args)


if __name__ == "__main__":
    sys.exit(main())
