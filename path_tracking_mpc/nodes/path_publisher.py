"""``path_publisher``: the scenario's track and speed profile, published once and latched.

Run: ``path_publisher --ros-args --params-file params.yaml`` (or ``python -m
path_tracking_mpc.nodes.path_publisher ...``). Parameters: every ``scenario.*`` entry of the
schema (see :mod:`path_tracking_mpc.ros.params`) and ``config_dir`` (where relative
``scenario.track_file`` paths resolve).

Publishes (RELIABLE + TRANSIENT_LOCAL, depth 1, so late subscribers get them):

* ``/planning/path`` (nav_msgs/Path, frame ``map``): the track samples, for RViz;
* ``/planning/track`` (std_msgs/Float64MultiArray): ``Track.to_samples()`` as an ``(n, 5)``
  row-major matrix, dim[0] ``samples``, dim[1] ``s,x,y,heading,curvature`` (m, m, m, rad, 1/m);
  :func:`path_tracking_mpc.ros.codecs.track_from_msg` rebuilds a bit-identical Track;
* ``/planning/speed_profile`` (std_msgs/Float64MultiArray): ``(n, 3)``, dim[1]
  ``s,speed,acceleration`` (m, m/s, m/s^2); :func:`path_tracking_mpc.ros.codecs.profile_from_msg`;

and /diagnostics at 1 Hz (OK, naming the scenario and the sizes), and its ``run/identity``
(:mod:`path_tracking_mpc.ros.identity`): the reference the other nodes compare theirs with.

**A path at run time.** With the node-local ``input_topic`` (string, default empty: off) it also
subscribes a nav_msgs/Path there (frame ``map``, reliable), so another planner can drive the
stack. Each path is turned into a track the way an x-y CSV is (the smoothing spline of
:meth:`~path_tracking_mpc.track.Track.from_point_array`, ``scenario.point_track_smoothing`` and
``scenario.track_sample_spacing``; its first pose is s = 0), gets its speed profile from the same
planner as the scenario's (``speed_profile.*``, the car's drive limits), and replaces the
published profile, track and path, in that order. The controller and the classifier restart on
it (the controller once the profile that spans the new track is there). A path that cannot be
used (wrong frame, fewer than 4 points, NaN, a repeated point, a curvature spike) is refused with
an ERROR naming why, and the last good one stays. The plant's end rule stays on its own
scenario: drive a relayed path with ``scenario.duration``.
"""

from __future__ import annotations

import sys

import numpy as np
from nav_msgs.msg import Path
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from ..config import ConfigError
from ..drive_limits import DriveLimits
from ..ros import codecs
from ..ros import interface as iface
from ..ros import markers
from ..ros.diagnostics import NodeDiagnostics
from ..ros.identity import RunIdentity
from ..ros.node import spin
from ..ros.params import NODE_PREFIXES, declare_core_parameters, declare_local
from ..scenario import Scenario
from ..speed_profile import speed_profile_from_scenario
from ..track import Track

NODE_NAME = "path_publisher"


class PathPublisher(Node):
    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        prefixes, extra = NODE_PREFIXES[NODE_NAME]
        params = declare_core_parameters(self, prefixes, extra)
        try:
            self.scenario = Scenario.from_params(params)
        except (OSError, ValueError) as exc:
            raise ConfigError(str(exc)) from exc
        latched = iface.latched_qos()
        self.pub_path = self.create_publisher(Path, iface.TOPIC_PATH, latched)
        self.pub_track = self.create_publisher(Float64MultiArray, iface.TOPIC_TRACK, latched)
        self.pub_profile = self.create_publisher(Float64MultiArray, iface.TOPIC_SPEED_PROFILE, latched)
        self.pub_road = self.create_publisher(MarkerArray, iface.TOPIC_ROAD_MARKERS, latched)
        self.own_scenario = self.scenario
        self._publish_planning()
        track, profile = self.scenario.track, self.scenario.profile
        self.create_service(Trigger, iface.SERVICE_RESET, self._on_reset)
        self.diagnostics = NodeDiagnostics(self, self._summary)
        # the reference every other node of the graph compares its shared parameters with
        self.identity = RunIdentity(self, NODE_NAME, params, self.diagnostics, reference=True)
        self.params = params
        self.relayed = 0
        self.input_topic = str(declare_local(self, "input_topic", "",
                                             "nav_msgs/Path to relay as the track (empty: off)"))
        if self.input_topic:
            self.create_subscription(Path, self.input_topic, self._on_path, iface.data_qos())
            self.get_logger().info(f"relaying paths from {self.input_topic}")
        self.get_logger().info(
            f"published '{self.scenario.params.name}': {track.num_samples} track samples over "
            f"{track.length:.1f} m, speed profile of {len(profile.s)} points "
            f"({float(profile.speed.min()):.2f}..{float(profile.speed.max()):.2f} m/s)")

    def _publish_planning(self) -> None:
        # the profile first: the controller rebuilds once both match (see mpc_controller)
        track, profile = self.scenario.track, self.scenario.profile
        self.pub_profile.publish(codecs.profile_to_msg(profile))
        self.pub_track.publish(codecs.track_to_msg(track))
        self.pub_path.publish(codecs.track_path_msg(track))
        self.pub_road.publish(markers.road_markers(track))

    def _on_reset(self, request, response):
        """Back to the scenario's own track (a relayed path forgotten), republished."""
        self.scenario = self.own_scenario
        self._publish_planning()
        self.get_logger().warning("reset on request: the scenario's track and profile republished")
        self.diagnostics.warn("reset on request")
        response.success, response.message = True, "republished"
        return response

    def _on_path(self, msg) -> None:
        sc = self.scenario.params
        try:
            if msg.header.frame_id != iface.MAP_FRAME:
                raise ValueError(f"frame_id {msg.header.frame_id!r}, expected {iface.MAP_FRAME!r}")
            pts = np.array([(p.pose.position.x, p.pose.position.y) for p in msg.poses], dtype=float)
            if len(pts) > 1:  # a planner's consecutive repeats (< 1 mm) carry no shape
                pts = pts[np.concatenate(([True], np.hypot(*np.diff(pts, axis=0).T) >= 1e-3))]
            track = Track.from_point_array(pts, f"{self.input_topic} message",
                                           sample_spacing=sc.track_sample_spacing,
                                           smoothing=sc.point_track_smoothing)
            drive = self.params.speed_profile.drive_limits_enabled
            limits = DriveLimits.from_params(self.params) if drive else None
            profile = speed_profile_from_scenario(track, sc, limits)
        except ValueError as exc:
            self.get_logger().error(f"refused a path on {self.input_topic}: {exc}; keeping the last "
                                    "good one", throttle_duration_sec=2.0)
            self.diagnostics.error(f"rejected a path on {self.input_topic}")
            return
        self.scenario = Scenario.from_parts(sc, track, profile)
        self.relayed += 1
        self._publish_planning()
        self.get_logger().info(f"relayed a path from {self.input_topic}: {track.num_samples} samples "
                               f"over {track.length:.1f} m")

    def _summary(self):
        track, profile = self.scenario.track, self.scenario.profile
        return (f"published '{self.scenario.params.name}'",
                {"track samples": track.num_samples, "track length m": f"{track.length:.3f}",
                 "profile points": len(profile.s), "paths relayed": self.relayed})


def main(args=None) -> int:
    return spin(PathPublisher, NODE_NAME, args)


if __name__ == "__main__":
    sys.exit(main())
