"""``condition_classifier``: the fuzzy condition classifier of section IV-A as a ROS 2 node.

Run: ``condition_classifier --ros-args --params-file params.yaml -p use_sim_time:=true``.
Parameters: every ``classifier.*`` and ``mpc.*`` entry of the schema (``mpc.sample_time`` is
the finite-difference step), see :mod:`path_tracking_mpc.ros_params`; node-local
``min_subscribers`` (int, 0): do not publish a condition before /classifier/condition has that
many matched readers (the launcher sets it so the recorder never misses the first one).

Subscribes /vehicle/odometry + /vehicle/imu + /vehicle/steering (paired by ``header.stamp`` into
the :class:`~path_tracking_mpc.measurement.Measurement` the in-process runner sees) and the
latched /planning/track. Publishes /classifier/condition (sensor_msgs/JointState, stamped with the
measurement's stamp; ``position`` holds :data:`~path_tracking_mpc.ros_io.CONDITION_NAMES`:
alpha, switch_flag, updated, the four RMS values and the four instantaneous variables).

:meth:`~path_tracking_mpc.classifier.ConditionClassifier.update` runs exactly once per new stamp,
in stamp order. A repeated stamp (the plant's lockstep resend) republishes the cached condition;
older stamps are ignored; non-finite measurements are logged (throttled) and skipped.
Measurements that arrive before the track are buffered and answered once it arrives.
"""

from __future__ import annotations

import sys

from rclpy.node import Node

from .. import ros_io
from ..ros_params import NODE_PREFIXES, declare_core_parameters, declare_local

NODE_NAME = "condition_classifier"
MAX_PENDING = 1000


class ConditionClassifierNode(Node):
    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self.classifier = None
        self.track_samples = None
        self.pending: dict = {}
        self.last_stamp = None
        self.cached = None
        self.updates = 0
        self.republished = 0

    def setup(self) -> None:
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray

        from ..config import ClassifierParams

        prefixes, extra = NODE_PREFIXES[NODE_NAME]
        params = declare_core_parameters(self, prefixes, extra)
        self.cparams = ClassifierParams.from_params(params)
        self.ts = float(params["mpc.sample_time"])
        self.min_subscribers = int(declare_local(self, "min_subscribers", 0,
                                                 "Matched readers needed before publishing", 0, 1000))
        self.pub = self.create_publisher(JointState, ros_io.TOPIC_CONDITION, ros_io.data_qos())
        self.create_subscription(Float64MultiArray, ros_io.TOPIC_TRACK, self._on_track, ros_io.latched_qos())
        ros_io.subscribe_measurements(self, self._on_measurement)
        self.create_timer(0.05, self._process, clock=ros_io.steady_clock())
        self.get_logger().info(f"Ts={self.ts} s, Tb={self.cparams.buffer_time} s; waiting for "
                               f"{ros_io.TOPIC_TRACK}")

    def _on_track(self, msg) -> None:
        from ..classifier import ConditionClassifier

        track = ros_io.parse_or_log(self, msg, ros_io.track_from_msg, ros_io.TOPIC_TRACK)
        if track is None:
            return
        samples = track.to_samples()
        if self.track_samples is not None:
            if ros_io.same_arrays(samples, self.track_samples):
                return
            self.get_logger().warning("a different track arrived: the classifier restarts")
        self.track_samples = samples
        self.classifier = ConditionClassifier(self.cparams, self.ts, track)
        self.get_logger().info(f"track received: {track}")
        self._process()

    def _on_measurement(self, m) -> None:
        if not ros_io.accept_measurement(self, m, self.pub.publish, "skipped"):
            return
        self.pending[m.stamp_ns] = m
        while len(self.pending) > MAX_PENDING:
            del self.pending[min(self.pending)]
        self._process()

    def _process(self) -> None:
        if not self.pending or self.classifier is None:
            return
        if self.pub.get_subscription_count() < self.min_subscribers:
            return
        for stamp in sorted(self.pending):
            m = self.pending.pop(stamp)
            cond = self.classifier.update(m)
            self.updates += 1
            self.cached = ros_io.condition_to_msg(cond)
            self.last_stamp = stamp
            self.pub.publish(self.cached)


def main(args=None) -> int:
    return ros_io.run_node(ConditionClassifierNode, args)


if __name__ == "__main__":
    sys.exit(main())
