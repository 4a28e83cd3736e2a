"""Every topic of a launched run's bag opens in rosbags (issue 21, item 6): rosbags' AnyReader
deserializes every message, and it counts what our reader counts, topic by topic.

rosbags is the independent reader here: its CDR decoder follows the OMG spec to the byte (a
message may end at most 3 bytes of alignment after its last field), so a message Fast-CDR pads
differently (an empty float64 sequence: sensor_msgs/JointState's ``velocity``/``effort`` before)
fails with ``CDR message size mismatch``.
"""

from __future__ import annotations

from collections import Counter

import pytest

pytest.importorskip("rclpy")
pytest.importorskip("rosbags")


@pytest.mark.parametrize("fixture", ["circle_beta_run", "aggressive_switched_run"])
def test_rosbags_decodes_every_message_of_every_topic(fixture, request):
    from rosbags.highlevel import AnyReader

    from path_tracking_mpc.bag.reader import BagReader

    bag = request.getfixturevalue(fixture).out / "bag"  # the session's shared run (test/conftest.py)
    ours = BagReader(bag)
    want = {name: info.count for name, info in ours.topics().items()}
    got: Counter = Counter()
    errors: dict[str, str] = {}
    with AnyReader([bag]) as reader:
        assert {c.topic for c in reader.connections} == set(want)
        for conn, _, data in reader.messages():
            try:
                reader.deserialize(data, conn.msgtype)
            except Exception as exc:  # noqa: BLE001 - every failure is the finding, per topic
                errors.setdefault(conn.topic, f"{type(exc).__name__}: {exc}")
                continue
            got[conn.topic] += 1
    assert errors == {}
    assert dict(got) == {t: n for t, n in want.items() if n}
    assert sum(want.values()) == ours.message_count > 0
    # the markers (issue 21 item 7) are recorded: the latched road once, the car every 5th step
    assert want["/planning/road_markers"] >= 1 and want["/control/markers"] >= 2, want


def test_rosbags_reads_the_steering_rate(circle_beta_run):
    """/vehicle/steering: velocity = the backward difference of position over the control period
    (0 at the first measurement), effort empty (the plant models no steering torque)."""
    from rosbags.highlevel import AnyReader

    rows = []
    with AnyReader([circle_beta_run.out / "bag"]) as reader:
        conns = [c for c in reader.connections if c.topic == "/vehicle/steering"]
        for conn, _, data in reader.messages(connections=conns):
            m = reader.deserialize(data, conn.msgtype)
            stamp = m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
            rows.append((stamp, list(m.name), m.position.tolist(), m.velocity.tolist(), m.effort.tolist()))
    rows = sorted(set((s, tuple(n), tuple(p), tuple(v), tuple(e)) for s, n, p, v, e in rows))
    assert len(rows) > 50
    assert all(n == ("front_steering_angle",) and len(p) == len(v) == 1 and e == () for _, n, p, v, e in rows)
    assert rows[0][3] == (0.0,)
    for (t0, _, (p0,), _, _), (t1, _, (p1,), (v1,), _) in zip(rows, rows[1:]):
        assert v1 == pytest.approx((p1 - p0) / ((t1 - t0) / 1e9), rel=1e-12, abs=1e-12)
    assert any(abs(v) > 1e-3 for _, _, _, (v,), _ in rows)
