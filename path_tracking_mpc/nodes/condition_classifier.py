"""``condition_classifier``: the fuzzy condition classifier of section IV-A as a ROS 2 node.

Run: ``condition_classifier --ros-args --params-file params.yaml -p use_sim_time:=true``.
Parameters: every ``classifier.*`` and ``mpc.*`` entry of the schema (``mpc.sample_time`` is
the finite-difference step) and ``vehicle.friction_coefficient`` and ``vehicle.gravity`` (mu g of
the ``grip_utilization`` variable), see :mod:`path_tracking_mpc.ros.params`; node-local
``min_subscribers`` (int, 0): do not publish a condition before /classifier/condition has that
many matched readers (the launcher sets it so the recorder never misses the first one).

Subscribes /vehicle/odometry + /vehicle/imu + /vehicle/steering (paired by ``header.stamp`` into
the :class:`~path_tracking_mpc.measurement.Measurement` the in-process runner sees) and the
latched /planning/track and /planning/speed_profile (the plan, for ``planned_grip_utilization``).
Publishes /classifier/condition (sensor_msgs/JointState stamped with the measurement's stamp,
the values named :data:`~path_tracking_mpc.ros.interface.CONDITION_NAMES`: alpha,
switch_flag, updated, the RMS values and the instantaneous values of Table 1's four variables, then
of the candidate variables, :data:`~path_tracking_mpc.classifier.VARIABLES`) and
``run/identity`` (:mod:`path_tracking_mpc.ros.identity`: no condition while its shared parameters
differ from the path publisher's) and /diagnostics at 1 Hz (WARN: waiting for the track, lockstep
repeats; ERROR: rejected inputs).

Live tuning: ``classifier.*_limits``, ``classifier.weights``, the candidates' ``classifier.*_weight``
and ``classifier.*_direction`` and ``classifier.transient_threshold`` can be set while running
(``ros2 param set /condition_classifier classifier.transient_threshold 0.4``); they are checked like
at start, logged, and apply from the next update on.

:meth:`~path_tracking_mpc.classifier.ConditionClassifier.update` runs exactly once per new stamp,
in stamp order. A repeated stamp (the plant's lockstep resend) republishes the cached condition;
older stamps are ignored; non-finite measurements are logged (throttled) and skipped.
Measurements that arrive before the track and profile are buffered and answered once both arrive.
"""

from __future__ import annotations

import sys

from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger

from ..classifier import ConditionClassifier
from ..ros import codecs
from ..ros import interface as iface
from ..ros.codecs import ConditionEncoder
from ..ros.diagnostics import NodeDiagnostics
from ..ros.identity import RunIdentity
from ..ros.lockstep import LockstepGate, MatchedReaders, subscribe_measurements
from ..ros.node import (freeze_heap, parse_or_log, path_pair_ready, same_arrays, spin, steady_clock,
                        take_profile)
from ..ros.params import NODE_PREFIXES, NODE_TUNABLE, LiveTuning, declare_core_parameters, declare_local

NODE_NAME = "condition_classifier"
MAX_PENDING = 1000


class ConditionClassifierNode(Node):
    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        prefixes, extra = NODE_PREFIXES[NODE_NAME]
        self.params = declare_core_parameters(self, prefixes, extra, NODE_TUNABLE[NODE_NAME])
        self.cparams = self.params.classifier
        self.ts = float(self.params["mpc.sample_time"])
        self.min_subscribers = int(declare_local(self, "min_subscribers", 0,
                                                 "Matched readers needed before publishing", 0, 1000))
        self.tuning = LiveTuning(self, self.params, NODE_TUNABLE[NODE_NAME])
        self.classifier = None
        self.track = self.profile = None
        self.track_samples = None
        self.pending: dict = {}
        self.pub = self.create_publisher(JointState, iface.TOPIC_CONDITION, iface.data_qos())
        self.gate = LockstepGate(self.pub.publish)
        self.outputs = MatchedReaders([(self.pub, self.min_subscribers)])
        self._encode_condition = ConditionEncoder()  # serialized (ros.codecs)
        self.last_condition = None
        self.diagnostics = NodeDiagnostics(self, self._summary, stamp_ns=lambda: self.gate.last_stamp or 0)
        # shared parameters other than the path publisher's: no condition at all (ros.identity)
        self.identity = RunIdentity(self, NODE_NAME, self.params, self.diagnostics)
        self.create_subscription(Float64MultiArray, iface.TOPIC_TRACK, self._on_track, iface.latched_qos())
        # the plan, for planned_grip_utilization (classifier.py): the same variables as in-process
        self.create_subscription(Float64MultiArray, iface.TOPIC_SPEED_PROFILE, self._on_profile,
                                 iface.latched_qos())
        subscribe_measurements(self, self._on_measurement, self._on_rejected_sensor)
        self.create_service(Trigger, iface.SERVICE_RESET, self._on_reset)
        self.create_timer(0.05, self._process, clock=steady_clock())
        self.get_logger().info(f"Ts={self.ts} s, Tb={self.cparams.buffer_time} s; waiting for "
                               f"{iface.TOPIC_TRACK}")

    def _summary(self):
        if self.classifier is None:
            self.diagnostics.warn(f"waiting for {iface.TOPIC_TRACK} and {iface.TOPIC_SPEED_PROFILE}")
        values = {"updates": self.gate.answers, "lockstep repeats": self.gate.repeats,
                  "rejected measurements": self.gate.rejected,
                  "future-stamped measurements": self.gate.future, "pending": len(self.pending),
                  "live tuning changes": self.tuning.changes}
        if self.last_condition is not None:
            values["alpha"] = repr(self.last_condition.alpha)
        return f"{self.gate.answers} updates", values

    def _on_track(self, msg) -> None:
        track = parse_or_log(self, msg, codecs.track_from_msg, iface.TOPIC_TRACK, self.diagnostics)
        if track is None:
            return
        samples = track.to_samples()
        if self.track_samples is not None and same_arrays(samples, self.track_samples):
            return
        self.track, self.track_samples = track, samples
        self.get_logger().info(f"track received: {track}")
        self._build()

    def _on_profile(self, msg) -> None:
        if take_profile(self, msg):
            self._build()

    def _build(self) -> None:
        if not path_pair_ready(self):
            return
        if self.classifier is not None:
            self.get_logger().warning("new track or speed profile: the classifier restarts")
        self.tuning.take()
        self.cparams = self.tuning.params.classifier
        self.classifier = self._new_classifier()
        freeze_heap()  # the working state out of the 1 Hz collection's way
        self._process()

    def _new_classifier(self) -> ConditionClassifier:
        return ConditionClassifier(self.cparams, self.ts, self.track, self.profile,
                                   friction_coefficient=self.params["vehicle.friction_coefficient"],
                                   gravity=self.params["vehicle.gravity"])

    def _reset(self, reason: str, gate: bool = False) -> None:
        """Start over (a new run, or ``~/reset``): the classifier rebuilt on the track it has, the
        pending measurements forgotten, and with ``gate`` the lockstep gate too."""
        self.get_logger().warning(f"reset: {reason}")
        self.diagnostics.warn(f"reset: {reason}")
        if gate:
            self.gate.reset()
        self.pending.clear()
        self.last_condition = None
        if self.classifier is not None:
            self.classifier = self._new_classifier()

    def _on_reset(self, request, response):
        self._reset("reset on request", gate=True)
        response.success, response.message = True, "reset"
        return response

    def _on_rejected_sensor(self, topic: str, reason: str, stamp_ns: int | None) -> None:
        self.get_logger().error(f"dropped a {topic} message: {reason}", throttle_duration_sec=2.0)
        self.diagnostics.error(f"rejected a {topic} message (malformed or wrong frame)")

    def _on_measurement(self, m) -> None:
        if self.identity.refused is not None:
            return  # another car or sample time than the path publisher's: the lap must not run
        verdict = self.gate.admit(m)
        if verdict == LockstepGate.NON_FINITE:
            self.get_logger().error(f"non-finite or implausible measurement ({m.implausible_field()}) at "
                                    f"t={m.time:.3f} s skipped",
                                    throttle_duration_sec=2.0)
            self.diagnostics.error("rejected a non-finite measurement")
            return
        if verdict == LockstepGate.REPEAT:
            self.diagnostics.warn("lockstep repeat answered from the cache")
        if verdict == LockstepGate.FUTURE:
            self.gate.report_future(self, self.diagnostics, m)
        if verdict == LockstepGate.RESTART:
            old, new = self.gate.jumped_back
            self._reset(f"time jumped back from t={old / 1e9:.3f} s to t={new / 1e9:.3f} s")
        elif verdict != LockstepGate.NEW:
            return
        self.pending[m.stamp_ns] = m
        while len(self.pending) > MAX_PENDING:
            del self.pending[min(self.pending)]
        self._process()

    def _process(self) -> None:
        if not self.pending or self.classifier is None or self.identity.refused is not None:
            return
        if not self.outputs.ready():
            return
        tuned = self.tuning.take()
        if tuned is not None:  # live tuning, from this update on
            self.cparams = self.classifier.p = tuned.classifier
            self.get_logger().info(f"live tuning applied from t={min(self.pending) / 1e9:.3f} s")
        for stamp in sorted(self.pending):
            m = self.pending.pop(stamp)
            cond = self.classifier.update(m)
            self.last_condition = cond
            self.gate.answered(stamp, self._encode_condition.encode(cond))


def main(args=None) -> int:
    return spin(ConditionClassifierNode, NODE_NAME, args)


if __name__ == "__main__":
    sys.exit(main())
