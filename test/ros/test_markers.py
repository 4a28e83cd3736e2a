"""The MarkerArrays of the road and the car (ros.markers) against hand-checked values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from path_tracking_mpc.ros import interface as iface, markers
from path_tracking_mpc.track import Track


def _straight(heading: float) -> Track:
    """A straight track along ``heading`` from (1, 2), samples every 10 m over 30 m."""
    s = np.array([0.0, 10.0, 20.0, 30.0])
    return Track(s, 1.0 + s * math.cos(heading), 2.0 + s * math.sin(heading), np.full(4, heading),
                 np.zeros(4))


def test_road_edges_lie_half_a_width_along_the_normal_of_a_straight_track():
    # along +x: the left edge at y + w, the right at y - w
    lines = markers.road_lines(_straight(0.0), half_width=3.0)
    assert lines["centre"].tolist() == [[1.0, 2.0], [11.0, 2.0], [21.0, 2.0], [31.0, 2.0]]
    assert lines["left"].tolist() == [[1.0, 5.0], [11.0, 5.0], [21.0, 5.0], [31.0, 5.0]]
    assert lines["right"].tolist() == [[1.0, -1.0], [11.0, -1.0], [21.0, -1.0], [31.0, -1.0]]
    # along +y (heading 90 deg): the left normal is -x
    lines = markers.road_lines(_straight(math.pi / 2), half_width=3.0)
    np.testing.assert_allclose(lines["left"][0], [-2.0, 2.0], atol=1e-12)
    np.testing.assert_allclose(lines["right"][-1], [4.0, 32.0], atol=1e-12)


def test_road_markers_are_three_line_strips_in_map():
    pytest.importorskip("visualization_msgs")
    from visualization_msgs.msg import Marker

    msg = markers.road_markers(_straight(0.0))
    assert [(m.ns, m.id, m.type, m.action) for m in msg.markers] == [
        ("road", markers.CENTRE_ID, Marker.LINE_STRIP, Marker.ADD),
        ("road", markers.LEFT_EDGE_ID, Marker.LINE_STRIP, Marker.ADD),
        ("road", markers.RIGHT_EDGE_ID, Marker.LINE_STRIP, Marker.ADD)]
    w = markers.ROAD_HALF_WIDTH
    assert all(m.header.frame_id == iface.MAP_FRAME and m.scale.x > 0 and m.color.a > 0 for m in msg.markers)
    assert [(p.x, p.y) for p in msg.markers[1].points] == [(x, 2.0 + w) for x in (1.0, 11.0, 21.0, 31.0)]
    assert [(p.x, p.y) for p in msg.markers[2].points] == [(x, 2.0 - w) for x in (1.0, 11.0, 21.0, 31.0)]
    assert [(p.x, p.y) for p in msg.markers[0].points] == [(x, 2.0) for x in (1.0, 11.0, 21.0, 31.0)]


def test_body_box_is_centred_on_the_wheelbase_with_the_yaw_quaternion():
    # yaw 90 deg: the wheelbase midpoint (a - b) / 2 = -0.25 m ahead, i.e. 0.25 m towards -y
    centre, quat, size = markers.body_box(10.0, 20.0, math.pi / 2, 1.0, 1.5, 1.6)
    np.testing.assert_allclose(centre, (10.0, 19.75, markers.BODY_HEIGHT / 2), atol=1e-12)
    np.testing.assert_allclose(quat, (0.0, 0.0, math.sqrt(0.5), math.sqrt(0.5)), atol=1e-12)
    assert size == (2.5 + 2 * markers.BODY_OVERHANG, 1.6 + 2 * markers.BODY_SIDE_MARGIN, markers.BODY_HEIGHT)


def test_car_markers_body_cube_and_predicted_line_strip_carry_the_stamp():
    pytest.importorskip("visualization_msgs")
    from visualization_msgs.msg import Marker

    stamp = 12 * 10**9 + 345
    msg = markers.car_markers(3.0, 4.0, math.pi, [5.0, 6.0], [7.0, 8.0], stamp, 1.2, 1.2, 1.5)
    body, path = msg.markers
    assert (body.ns, body.type, path.ns, path.type) == ("car_body", Marker.CUBE, "predicted_path",
                                                        Marker.LINE_STRIP)
    for m in (body, path):
        assert m.header.frame_id == iface.MAP_FRAME
        assert (m.header.stamp.sec, m.header.stamp.nanosec) == (12, 345)
    p, o = body.pose.position, body.pose.orientation
    assert (p.x, p.y, p.z) == (3.0, 4.0, markers.BODY_HEIGHT / 2)  # a == b: the CG is the centre
    assert (o.x, o.y) == (0.0, 0.0) and o.z == pytest.approx(1.0) and o.w == pytest.approx(0.0, abs=1e-15)
    assert body.scale.x == pytest.approx(2.4 + 2 * markers.BODY_OVERHANG)
    assert [(q.x, q.y) for q in path.points] == [(5.0, 7.0), (6.0, 8.0)]
