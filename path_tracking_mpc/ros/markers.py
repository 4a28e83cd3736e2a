"""visualization_msgs/MarkerArray of the road and the car, so RViz or Foxglove draws them without TF.

The geometry (:func:`road_lines`, :func:`body_box`) is plain numpy; the message builders import
visualization_msgs where they are used (like :mod:`~path_tracking_mpc.ros.codecs`), so this module
loads without rclpy. Everything is in ``map`` (:data:`~path_tracking_mpc.ros.interface.MAP_FRAME`).

* ``planning/road_markers`` (:func:`road_markers`): LINE_STRIPs of the centre line and the two
  road edges at +-:data:`ROAD_HALF_WIDTH` along the left normal of the track's samples. No
  parameter of the stack gives a road width (``vehicle.track_width_*`` is the car's wheel track,
  ``scenario.abort_lateral_deviation`` an abort rule), so the half width is this constant.
* ``control/markers`` (:func:`car_markers`): the car body as a CUBE at the measured pose and the
  predicted path (the poses of :func:`~path_tracking_mpc.ros.codecs.predicted_poses`) as a
  LINE_STRIP. The body is centred on the wheelbase (``vehicle.cg_to_front_axle +
  vehicle.cg_to_rear_axle``) plus :data:`BODY_OVERHANG` at each end, as wide as the wider wheel
  track (``vehicle.track_width_front/rear``) plus :data:`BODY_SIDE_MARGIN` each side,
  :data:`BODY_HEIGHT` high, standing on z = 0.
"""

from __future__ import annotations

import numpy as np

from ..measurement import ns_to_stamp, quaternion_from_yaw
from .interface import MAP_FRAME

#: m, half the drawn road width (no parameter of the stack gives one)
ROAD_HALF_WIDTH = 5.0
#: m, body length beyond each axle (no vehicle parameter gives the body's size)
BODY_OVERHANG = 0.9
#: m, body width beyond the wider wheel track, each side
BODY_SIDE_MARGIN = 0.2
#: m, body height (drawn standing on z = 0)
BODY_HEIGHT = 1.4
#: line width of the LINE_STRIPs (m)
LINE_WIDTH = 0.15

ROAD_NS, CAR_NS, PREDICTED_NS = "road", "car_body", "predicted_path"
#: marker ids in the ``road`` namespace
CENTRE_ID, LEFT_EDGE_ID, RIGHT_EDGE_ID = 0, 1, 2

# rgba
_CENTRE_COLOR = (1.0, 1.0, 0.0, 0.8)
_EDGE_COLOR = (0.9, 0.9, 0.9, 1.0)
_CAR_COLOR = (0.1, 0.4, 1.0, 0.8)
_PREDICTED_COLOR = (0.0, 1.0, 0.2, 1.0)


# --- geometry (ROS-free) ---------------------------------------------------------------------

def road_lines(track, half_width: float = ROAD_HALF_WIDTH) -> dict[str, np.ndarray]:
    """The centre line and the edges at +-``half_width`` along the left normal
    (-sin psi, cos psi) of ``track.to_samples()``: ``(n, 2)`` arrays ``centre``, ``left``, ``right``."""
    smp = track.to_samples()
    centre = np.column_stack((smp["x"], smp["y"])).astype(np.float64)
    h = np.asarray(smp["heading"], dtype=np.float64)
    normal = np.column_stack((-np.sin(h), np.cos(h)))
    return {"centre": centre, "left": centre + half_width * normal, "right": centre - half_width * normal}


def body_box(x: float, y: float, yaw: float, cg_to_front: float, cg_to_rear: float,
             track_width: float) -> tuple[tuple[float, float, float], tuple[float, float, float, float],
                                          tuple[float, float, float]]:
    """The body CUBE of a car whose CG is at (x, y), heading ``yaw``: (centre x, y, z), the
    orientation quaternion (x, y, z, w) of ``yaw``, and the size (length, width, height). The
    centre is the wheelbase's midpoint, ``(a - b) / 2`` ahead of the CG."""
    ahead = 0.5 * (cg_to_front - cg_to_rear)
    centre = (float(x + ahead * np.cos(yaw)), float(y + ahead * np.sin(yaw)), 0.5 * BODY_HEIGHT)
    size = (cg_to_front + cg_to_rear + 2 * BODY_OVERHANG, track_width + 2 * BODY_SIDE_MARGIN, BODY_HEIGHT)
    return centre, quaternion_from_yaw(float(yaw)), size


# --- messages --------------------------------------------------------------------------------

def _marker(kind: str, ns: str, marker_id: int, stamp_ns: int, color, frame: str):
    from visualization_msgs.msg import Marker  # ROS on use: this module loads without rclpy

    m = Marker()
    m.header.frame_id = frame
    m.header.stamp.sec, m.header.stamp.nanosec = ns_to_stamp(stamp_ns)
    m.ns, m.id, m.type, m.action = ns, marker_id, getattr(Marker, kind), Marker.ADD
    m.pose.orientation.w = 1.0
    m.color.r, m.color.g, m.color.b, m.color.a = color
    return m


def _line_strip(ns: str, marker_id: int, xy, stamp_ns: int, color, frame: str):
    from geometry_msgs.msg import Point  # ROS on use

    m = _marker("LINE_STRIP", ns, marker_id, stamp_ns, color, frame)
    m.scale.x = LINE_WIDTH
    m.points = [Point(x=float(px), y=float(py), z=0.0) for px, py in xy]
    return m


def road_markers(track, half_width: float = ROAD_HALF_WIDTH, frame: str = MAP_FRAME):
    """MarkerArray of the centre line (id :data:`CENTRE_ID`) and the left and right edges
    (:func:`road_lines`), namespace :data:`ROAD_NS`, stamp 0 (latched, like /planning/path)."""
    from visualization_msgs.msg import MarkerArray  # ROS on use

    lines = road_lines(track, half_width)
    return MarkerArray(markers=[
        _line_strip(ROAD_NS, CENTRE_ID, lines["centre"], 0, _CENTRE_COLOR, frame),
        _line_strip(ROAD_NS, LEFT_EDGE_ID, lines["left"], 0, _EDGE_COLOR, frame),
        _line_strip(ROAD_NS, RIGHT_EDGE_ID, lines["right"], 0, _EDGE_COLOR, frame)])


def car_markers(x: float, y: float, yaw: float, predicted_xs, predicted_ys, stamp_ns: int,
                cg_to_front: float, cg_to_rear: float, track_width: float, frame: str = MAP_FRAME):
    """MarkerArray of the body CUBE (:func:`body_box`, namespace :data:`CAR_NS`) at the measured
    CG pose and the predicted path's points as a LINE_STRIP (:data:`PREDICTED_NS`), stamped
    ``stamp_ns`` (the measurement's)."""
    from visualization_msgs.msg import MarkerArray  # ROS on use

    centre, quat, size = body_box(x, y, yaw, cg_to_front, cg_to_rear, track_width)
    body = _marker("CUBE", CAR_NS, 0, stamp_ns, _CAR_COLOR, frame)
    body.pose.position.x, body.pose.position.y, body.pose.position.z = centre
    o = body.pose.orientation
    o.x, o.y, o.z, o.w = quat
    body.scale.x, body.scale.y, body.scale.z = size
    path = _line_strip(PREDICTED_NS, 0, zip(predicted_xs, predicted_ys), stamp_ns, _PREDICTED_COLOR, frame)
    return MarkerArray(markers=[body, path])
