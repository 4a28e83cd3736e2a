"""``path_publisher``: the scenario's track and speed profile, published once and latched.

Run: ``path_publisher --ros-args --params-file params.yaml`` (or ``python -m
path_tracking_mpc.nodes.path_publisher ...``). Parameters: every ``scenario.*`` entry of the
schema (see :mod:`path_tracking_mpc.ros_params`) and ``config_dir`` (where relative
``scenario.track_file`` paths resolve).

Publishes (RELIABLE + TRANSIENT_LOCAL, depth 1, so late subscribers get them):

* ``/planning/path`` (nav_msgs/Path, frame ``map``): the track samples, for RViz;
* ``/planning/track`` (std_msgs/Float64MultiArray): ``Track.to_samples()`` as an ``(n, 5)``
  row-major matrix, dim[0] ``samples``, dim[1] ``s,x,y,heading,curvature`` (m, m, m, rad, 1/m);
  :func:`path_tracking_mpc.ros_codecs.track_from_msg` rebuilds a bit-identical Track;
* ``/planning/speed_profile`` (std_msgs/Float64MultiArray): ``(n, 3)``, dim[1]
  ``s,speed,acceleration`` (m, m/s, m/s^2); :func:`path_tracking_mpc.ros_codecs.profile_from_msg`;

and /diagnostics at 1 Hz (OK, naming the scenario and the sizes).
"""

from __future__ import annotations

import sys

from nav_msgs.msg import Path
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray

from .. import ros_codecs as codecs
from .. import ros_interface as iface
from ..config import ConfigError
from ..ros_diagnostics import NodeDiagnostics
from ..ros_node import spin
from ..ros_params import NODE_PREFIXES, declare_core_parameters
from ..scenario import Scenario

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
        track, profile = self.scenario.track, self.scenario.profile
        self.pub_track.publish(codecs.track_to_msg(track))
        self.pub_profile.publish(codecs.profile_to_msg(profile))
        self.pub_path.publish(codecs.track_path_msg(track))
        self.diagnostics = NodeDiagnostics(self, self._summary)
        self.get_logger().info(
            f"published '{self.scenario.params.name}': {track.num_samples} track samples over "
            f"{track.length:.1f} m, speed profile of {len(profile.s)} points "
            f"({float(profile.speed.min()):.2f}..{float(profile.speed.max()):.2f} m/s)")

    def _summary(self):
        track, profile = self.scenario.track, self.scenario.profile
        return (f"published '{self.scenario.params.name}'",
                {"track samples": track.num_samples, "track length m": f"{track.length:.3f}",
                 "profile points": len(profile.s)})


def main(args=None) -> int:
    return spin(PathPublisher, NODE_NAME, args)


if __name__ == "__main__":
    sys.exit(main())
