"""Bag format: our writer read back by our reader, rosbags (+typesys from stored msgdef) and mcap."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from path_tracking_mpc.bag.qos import normalize_qos, parse_qos_list, qos_list_yaml
from path_tracking_mpc.bag.reader import BagReader, read_raw
from path_tracking_mpc.bag.schema import SEPARATOR, message_definition, msg_dependencies
from path_tracking_mpc.bag.writer import BagWriter

rclpy = pytest.importorskip("rclpy")


from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from nav_msgs.msg import Path as PathMsg
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import Imu, PointCloud2, PointField
from std_msgs.msg import Float64MultiArray, String

T0 = 1_700_000_000_000_000_000
LATCHED = {"history": "keep_last", "depth": 1, "reliability": "reliable",
           "durability": "transient_local"}


def _messages():
    """(topic, type, qos, [messages]) with several packages and a latched topic."""
    odoms = []
    for i in range(7):
        o = Odometry()
        o.header.frame_id = "odom"
        o.header.stamp.sec = 10 + i
        o.child_frame_id = "base_link"
        o.pose.pose.position.x = 0.5 * i
        o.pose.covariance[0] = 0.01 * i
        o.twist.twist.linear.x = 1.0 + i
        odoms.append(o)
    imus = []
    for i in range(5):
        m = Imu()
        m.header.frame_id = "imu"
        m.angular_velocity.z = 0.1 * i
        m.linear_acceleration.x = -9.81
        imus.append(m)
    diags = []
    for i in range(3):
        d = DiagnosticArray()
        d.status = [DiagnosticStatus(level=DiagnosticStatus.WARN, name=f"mpc{i}", message="slow",
                                     hardware_id="cpu",
                                     values=[KeyValue(key="solve_ms", value=str(3.5 + i))])]
        diags.append(d)
    path = PathMsg()
    path.header.frame_id = "map"
    for i in range(4):
        p = PoseStamped()
        p.pose.position.x = float(i)
        path.poses.append(p)
    cloud = PointCloud2()
    cloud.height, cloud.width = 1, 2
    cloud.fields = [PointField(name="x", offset=0, datatype=PointField.FLOAT32, count=1)]
    cloud.point_step, cloud.row_step = 4, 8
    cloud.data = [0, 0, 128, 63, 0, 0, 0, 64]
    arr = Float64MultiArray(data=[1.0, 2.5, -3.0])
    qos_be = QoSProfile(depth=5, reliability=ReliabilityPolicy.BEST_EFFORT,
                        durability=DurabilityPolicy.VOLATILE)
    return [
        ("/odom", "nav_msgs/msg/Odometry", None, odoms),
        ("/imu", "sensor_msgs/msg/Imu", qos_be, imus),
        ("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray", {"depth": 20}, diags),
        ("/path", "nav_msgs/msg/Path", LATCHED, [path]),
        ("/cloud", "sensor_msgs/msg/PointCloud2", None, [cloud, cloud]),
        ("/chatter", "std_msgs/msg/String", None, [String(data="héllo"), String(data="")]),
        ("/mpc/u", "std_msgs/msg/Float64MultiArray", None, [arr]),
    ]


RAW_TOPICS = {spec[0] for j, spec in enumerate(_messages()) if j % 2}


@pytest.fixture(params=["zstd", "lz4"])
def bag(tmp_path, request):
    """(bag dir, topic -> CDR bytes written, compression, topic -> message objects).

    Topics at even positions go to the writer as message objects, the others as CDR bytes.
    CDR alignment padding is uninitialised memory in rclpy's serialiser, so two serialisations
    of one message may differ in those bytes: compare bytes only where the writer got bytes.
    """
    out = tmp_path / "test_bag"
    written: dict[str, list[bytes]] = {}
    objects: dict[str, list] = {}
    with BagWriter(out, compression=request.param, chunk_size=2048) as w:
        specs = _messages()
        for topic, msg_type, qos, _ in specs:
            w.add_topic(topic, msg_type, qos)
        t = T0
        # interleave topics; raw bytes for some, message objects for others
        for k in range(max(len(m) for *_, m in specs)):
            for j, (topic, _, _, msgs) in enumerate(specs):
                if k < len(msgs):
                    t += 1_000_000
                    data = serialize_message(msgs[k])
                    w.write(topic, data if j % 2 else msgs[k], t, publish_time_ns=t - 500)
                    written.setdefault(topic, []).append(data)
                    objects.setdefault(topic, []).append(msgs[k])
    return out, written, request.param, objects


def test_layout_and_metadata_yaml(bag):
    out, written, _, _objects = bag
    assert sorted(p.name for p in out.iterdir()) == ["metadata.yaml", "test_bag_0.mcap"]
    meta = yaml.safe_load((out / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    total = sum(len(v) for v in written.values())
    assert meta["version"] == 9
    assert meta["storage_identifier"] == "mcap"
    assert meta["message_count"] == total
    assert meta["starting_time"]["nanoseconds_since_epoch"] == T0 + 1_000_000
    assert meta["duration"]["nanoseconds"] == (total - 1) * 1_000_000
    assert meta["compression_format"] == "" and meta["compression_mode"] == ""
    assert meta["relative_file_paths"] == ["test_bag_0.mcap"]
    assert meta["files"] == [{
        "path": "test_bag_0.mcap",
        "starting_time": {"nanoseconds_since_epoch": T0 + 1_000_000},
        "duration": {"nanoseconds": (total - 1) * 1_000_000},
        "message_count": total}]
    assert meta["custom_data"] is None
    assert meta["ros_distro"] == "jazzy"
    by_name = {t["topic_metadata"]["name"]: t for t in meta["topics_with_message_count"]}
    assert {k: v["message_count"] for k, v in by_name.items()} == {
        k: len(v) for k, v in written.items()}
    path_meta = by_name["/path"]["topic_metadata"]
    assert path_meta["type"] == "nav_msgs/msg/Path"
    assert path_meta["serialization_format"] == "cdr"
    assert path_meta["type_description_hash"].startswith("RIHS01_")
    qos = path_meta["offered_qos_profiles"]
    assert isinstance(qos, list) and len(qos) == 1  # v9: a YAML sequence, not a string
    assert qos[0] == normalize_qos(LATCHED)
    assert list(qos[0]) == ["history", "depth", "reliability", "durability", "deadline",
                            "lifespan", "liveliness", "liveliness_lease_duration",
                            "avoid_ros_namespace_conventions"]
    assert qos[0]["durability"] == "transient_local" and qos[0]["deadline"] == {"sec": 0,
                                                                                "nsec": 0}
    imu_qos = by_name["/imu"]["topic_metadata"]["offered_qos_profiles"][0]
    assert imu_qos["reliability"] == "best_effort" and imu_qos["depth"] == 5


def test_our_reader(bag):
    out, written, _, objects = bag
    reader = BagReader(out)
    assert not reader.recovered
    topics = reader.topics()
    assert {k: v.count for k, v in topics.items()} == {k: len(v) for k, v in written.items()}
    assert topics["/path"].qos[0]["durability"] == "transient_local"
    assert topics["/odom"].type == "nav_msgs/msg/Odometry"
    got: dict[str, list] = {}
    last = 0
    for topic, msg_type, t, msg in reader:
        assert t > last
        last = t
        assert msg_type == topics[topic].type
        got.setdefault(topic, []).append(msg)
    # (compare objects: CDR alignment padding bytes are not deterministic across serialisations)
    assert got == objects
    raw = list(read_raw(out, topics=["/odom"]))
    assert [deserialize_message(r.data, Odometry) for r in raw] == objects["/odom"]
    raw_imu = list(read_raw(out, topics=["/imu"]))  # written as bytes: stored verbatim
    assert [r.data for r in raw_imu] == written["/imu"]
    assert [r.sequence for r in raw] == list(range(1, 8))
    assert all(r.publish_time_ns == r.log_time_ns - 500 for r in raw)
    odom = list(reader.messages(["/odom"]))
    assert [m[3].twist.twist.linear.x for m in odom] == [1.0 + i for i in range(7)]
    diag = next(iter(reader.messages(["/diagnostics"])))[3]
    assert diag.status[0].values[0].key == "solve_ms"


def test_rosbags_reader_and_typesys_from_stored_msgdef(bag):
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    out, written, _, objects = bag
    store = get_typestore(Stores.EMPTY)  # only what the bag itself defines
    with Reader(out) as reader:
        assert {c.topic: c.msgcount for c in reader.connections} == {
            k: len(v) for k, v in written.items()}
        for conn in reader.connections:
            assert conn.msgdef.data == message_definition(conn.msgtype)
            store.register(get_types_from_msg(conn.msgdef.data, conn.msgtype))
        path_conn = next(c for c in reader.connections if c.topic == "/path")
        assert path_conn.ext.offered_qos_profiles[0].durability.name == "TRANSIENT_LOCAL"
        got: dict[str, list] = {}
        for conn, _, raw in reader.messages():
            if conn.topic in RAW_TOPICS:
                assert bytes(raw) in written[conn.topic]
            got.setdefault(conn.topic, []).append(store.deserialize_cdr(raw, conn.msgtype))
    assert [m.pose.pose.position.x for m in got["/odom"]] == [0.5 * i for i in range(7)]
    assert [m.header.stamp.sec for m in got["/odom"]] == list(range(10, 17))
    assert got["/diagnostics"][2].status[0].values[0].value == "5.5"
    assert got["/chatter"][0].data == "héllo"
    assert len(got["/path"][0].poses) == 4
    assert bytes(got["/cloud"][0].data) == bytes([0, 0, 128, 63, 0, 0, 0, 64])
    assert got["/diagnostics"] and got["/odom"]  # object-written topics were decoded too
    # rosbags-serialised CDR deserialises in rclpy to the original message
    again = store.serialize_cdr(got["/diagnostics"][1], "diagnostic_msgs/msg/DiagnosticArray")
    assert deserialize_message(bytes(again), DiagnosticArray) == objects["/diagnostics"][1]


def test_mcap_library_view(bag):
    from mcap.reader import make_reader

    out, written, compression, _ = bag
    with open(out / "test_bag_0.mcap", "rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        assert header.profile == "ros2"
        assert header.library.startswith("path_tracking_mpc.bag/")
        summary = reader.get_summary()
        assert summary is not None
        stats = summary.statistics
        assert stats is not None
        total = sum(len(v) for v in written.values())
        assert stats.message_count == total
        assert stats.channel_count == len(written)
        assert stats.schema_count == len({t for _, t, _, _ in _messages()})
        assert stats.chunk_count > 1  # chunk_size=2048 forces several chunks
        assert stats.message_start_time == T0 + 1_000_000
        assert {summary.channels[c].topic: n for c, n in stats.channel_message_counts.items()} == {
            k: len(v) for k, v in written.items()}
        assert summary.chunk_indexes
        assert all(ci.compression == compression for ci in summary.chunk_indexes)
        for schema in summary.schemas.values():
            assert schema.encoding == "ros2msg"
            assert schema.data.decode() == message_definition(schema.name)
        for channel in summary.channels.values():
            assert channel.message_encoding == "cdr"
            assert set(channel.metadata) == {"offered_qos_profiles", "topic_type_hash"}
            qos_text = channel.metadata["offered_qos_profiles"]
            assert isinstance(qos_text, str) and qos_text.startswith("- history: ")
            assert not qos_text.endswith("\n")
            assert parse_qos_list(qos_text)[0]["depth"] in (1, 5, 10, 20)
            assert channel.metadata["topic_type_hash"].startswith("RIHS01_")
        latched = next(c for c in summary.channels.values() if c.topic == "/path")
        assert yaml.safe_load(latched.metadata["offered_qos_profiles"])[0]["durability"] == \
            "transient_local"
        # the rosbag2 metadata record that the mcap storage plugin writes on close
        records = list(reader.iter_metadata())
        assert [r.name for r in records] == ["rosbag2"]
        inner = yaml.safe_load(records[0].metadata["serialized_metadata"])
        assert inner["version"] == 9 and inner["message_count"] == total
        seqs: dict[str, list[int]] = {}
        for _, channel, message in reader.iter_messages():
            seqs.setdefault(channel.topic, []).append(message.sequence)
        assert all(s == list(range(1, len(s) + 1)) for s in seqs.values())


def test_schema_text_format():
    text = message_definition("nav_msgs/msg/Odometry")
    blocks = text.split(f"\n{SEPARATOR}\n")
    names = [b.split("\n", 1)[0] for b in blocks[1:]]
    assert all(n.startswith("MSG: ") for n in names)
    names = [n[5:] for n in names]
    assert len(names) == len(set(names))
    assert names[0] == "geometry_msgs/PoseWithCovariance"  # sorted deps, depth first
    assert set(names) == {
        "geometry_msgs/PoseWithCovariance", "geometry_msgs/Pose", "geometry_msgs/Point",
        "geometry_msgs/Quaternion", "geometry_msgs/TwistWithCovariance", "geometry_msgs/Twist",
        "geometry_msgs/Vector3", "std_msgs/Header", "builtin_interfaces/Time"}
    assert blocks[0].startswith("# This represents an estimate of a position")
    assert message_definition("std_msgs/msg/String").count(SEPARATOR) == 0
    assert msg_dependencies("Header header\nPose p # c\nint32[<=3] a\nstring<=5 s\n"
                            "  geometry_msgs/msg/Point[] q\nuint8 K=1\n", "nav_msgs") == [
        "geometry_msgs/Point", "nav_msgs/Pose", "std_msgs/Header"]
    with pytest.raises(LookupError):
        message_definition("no_such_pkg/msg/Nope")


def test_qos_yaml_string_matches_yaml_cpp_dump():
    text = qos_list_yaml([normalize_qos(LATCHED)])
    assert text.splitlines() == [
        "- history: keep_last", "  depth: 1", "  reliability: reliable",
        "  durability: transient_local", "  deadline:", "    sec: 0", "    nsec: 0",
        "  lifespan:", "    sec: 0", "    nsec: 0", "  liveliness: system_default",
        "  liveliness_lease_duration:", "    sec: 0", "    nsec: 0",
        "  avoid_ros_namespace_conventions: false"]
    assert qos_list_yaml([]) == "[]"
    # v8 integer-enum strings are understood too
    assert parse_qos_list(json.dumps([{"history": 1, "depth": 3, "reliability": 2,
                                       "durability": 1, "liveliness": 1}]))[0]["reliability"] == \
        "best_effort"


def test_close_is_idempotent_and_exception_path_leaves_readable_bag(tmp_path):
    out = tmp_path / "crash"
    with pytest.raises(RuntimeError), BagWriter(out) as w:
        w.add_topic("/a", "std_msgs/msg/String")
        for i in range(10):
            w.write("/a", String(data=str(i)), T0 + i)
        raise RuntimeError("controller died")
    w.close()
    assert [m[3].data for m in BagReader(out)] == [str(i) for i in range(10)]
    with pytest.raises(ValueError):
        w.write("/a", String(), T0)
    with pytest.raises(FileExistsError):
        BagWriter(out)


def test_unknown_topic_and_type_mismatch(tmp_path):
    with BagWriter(tmp_path / "b") as w:
        with pytest.raises(KeyError):
            w.write("/raw", b"\x00\x01\x00\x00", T0)
        w.write("/auto", String(data="x"), T0)  # message objects auto-register
        assert w.topics == {"/auto": "std_msgs/msg/String"}
        with pytest.raises(TypeError):
            w.write("/auto", Imu(), T0)
        with pytest.raises(ValueError):
            w.add_topic("/auto", "sensor_msgs/msg/Imu")


def test_killed_writer_is_recovered_by_scan(tmp_path):
    """Simulate SIGKILL: copy the MCAP while open (no summary/footer) and read it back."""
    out = tmp_path / "live"
    w = BagWriter(out, chunk_size=256)
    w.add_topic("/a", "std_msgs/msg/String", LATCHED)
    for i in range(50):
        w.write("/a", String(data=f"m{i:02d}"), T0 + i)
    snap = tmp_path / "snap"
    snap.mkdir()
    (snap / "metadata.yaml").write_bytes((out / "metadata.yaml").read_bytes())
    data = (out / "live_0.mcap").read_bytes()
    (snap / "live_0.mcap").write_bytes(data[: len(data) - 7])  # also cut mid-record
    w.close()
    reader = BagReader(snap)
    assert reader.recovered
    got = [m[3].data for m in reader]
    assert 0 < len(got) <= 50 and got == [f"m{i:02d}" for i in range(len(got))]
    assert reader.topics()["/a"].qos[0]["durability"] == "transient_local"
    assert Path(snap / "live_0.mcap").exists()
