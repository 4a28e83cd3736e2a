"""bag_recorder over real DDS: subprocess recorder, in-process publishers, SIGINT/SIGTERM."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

rclpy = pytest.importorskip("rclpy")


from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from nav_msgs.msg import Odometry
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String

from path_tracking_mpc.bag.reader import BagReader

REPO = Path(__file__).resolve().parents[2]
N = 25


def _env(domain: int) -> dict[str, str]:
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["PYTHONUNBUFFERED"] = "1"
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")])
    return env


def _wait(pred, timeout: float, period: float = 0.05) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(period)
    return pred()


def _recorded_count(health: list) -> int | None:
    """The recorder's latest "messages" count from its /diagnostics (1 Hz), or None before any."""
    for arr in reversed(health):
        for st in arr.status:
            if st.name == "/bag_recorder":
                values = {kv.key: kv.value for kv in st.values}
                if "messages" in values:
                    return int(values["messages"])
    return None


def _run_recording(tmp_path: Path, domain: int, sig: int, monkeypatch) -> tuple[Path, str]:
    """Latched String published *before* the recorder starts, then N Odometry + N diagnostics.

    No fixed sleeps: the rest are published once the recorder's readers have acknowledged the first
    messages (so they have matched us; reliable), the last ones must be acknowledged too, and the
    signal goes out once the recorder's own /diagnostics count shows all 2 N + 1 messages written
    (each wait fails after a generous timeout, saying what it got to).
    """
    from rclpy.duration import Duration
    from rclpy.executors import SingleThreadedExecutor

    from path_tracking_mpc.ros.diagnostics import diagnostics_qos

    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain)
    node = rclpy.create_node("recorder_test_pub", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    out = tmp_path / f"bag_{domain}"
    proc = None
    try:
        health: list = []
        node.create_subscription(DiagnosticArray, "/diagnostics", health.append, diagnostics_qos())
        latched = node.create_publisher(
            String, "/test/latched",
            QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL))
        odom = node.create_publisher(Odometry, "/test/odom", 10)
        diag = node.create_publisher(
            DiagnosticArray, "/test/diag",
            QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE))
        latched.publish(String(data="map-v1"))
        topics = "['/test/latched:std_msgs/msg/String', '/test/odom:nav_msgs/msg/Odometry', " \
                 "'/test/diag']"
        proc = subprocess.Popen(
            [sys.executable, "-m", "path_tracking_mpc.nodes.bag_recorder", "--ros-args",
             "-p", f"output_dir:={out}", "-p", f"topics:={topics}",
             "-p", "discovery_period:=0.2"],
            env=_env(domain), cwd=str(tmp_path),
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        pubs = (latched, odom, diag)
        assert _wait(lambda: all(p.get_subscription_count() > 0 for p in pubs) or
                     proc.poll() is not None, 60.0), "recorder never subscribed"
        assert proc.poll() is None, proc.communicate()[0]
        for i in range(N):
            o = Odometry()
            o.header.frame_id = "odom"
            o.header.stamp.sec = 100 + i
            o.pose.pose.position.x = float(i)
            odom.publish(o)
            d = DiagnosticArray()
            d.status.append(DiagnosticStatus(name=f"s{i}", level=DiagnosticStatus.OK,
                                             message="ok"))
            diag.publish(d)
            if i == 0 or i == N - 1:
                # the first: the reader side has matched too (the rest cannot be published into a
                # reader that drops them); the last: all delivered, none overwritten
                for pub in (odom, diag):
                    assert pub.wait_for_all_acked(Duration(seconds=60.0)), f"message {i} never acknowledged"

        def written() -> bool:
            executor.spin_once(timeout_sec=0.1)
            return _recorded_count(health) == 2 * N + 1 or proc.poll() is not None

        done = _wait(written, 90.0, period=0.0)
        assert proc.poll() is None, proc.communicate()[0]
        assert done, f"recorder wrote {_recorded_count(health)} of {2 * N + 1} messages in 90 s"
        proc.send_signal(sig)
        log, _ = proc.communicate(timeout=60)
        assert proc.returncode == 0, log
        return out, log
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.communicate()
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=context)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_recorder_records_exactly_n(tmp_path, sig, monkeypatch):
    from path_tracking_mpc.stack.processes import pick_domain_id

    lease = pick_domain_id()  # never a fixed id: parallel suites must not cross-talk
    try:
        out, log = _run_recording(tmp_path, lease.domain_id, sig, monkeypatch)
    finally:
        lease.release()
    reader = BagReader(out)
    assert not reader.recovered, "bag was not closed cleanly"
    topics = reader.topics()
    assert topics["/test/odom"].count == N, log
    assert topics["/test/diag"].count == N, log
    assert topics["/test/latched"].count == 1, log
    assert topics["/test/diag"].type == "diagnostic_msgs/msg/DiagnosticArray"
    assert topics["/test/latched"].qos[0]["durability"] == "transient_local"
    assert topics["/test/odom"].qos[0]["reliability"] == "reliable"
    assert topics["/test/odom"].type_hash.startswith("RIHS01_")

    msgs = list(reader.messages(["/test/odom"]))
    assert [m[3].pose.pose.position.x for m in msgs] == [float(i) for i in range(N)]
    times = [m[2] for m in msgs]
    assert times == sorted(times) and times[0] > 0
    raw = list(reader.raw_messages(["/test/odom"]))
    assert [r.sequence for r in raw] == list(range(1, N + 1))
    # publish time = DDS source timestamp: set, and not after the receive time
    assert all(0 < r.publish_time_ns <= r.log_time_ns for r in raw)
    latched = list(reader.messages(["/test/latched"]))
    assert latched[0][3].data == "map-v1"

    import yaml

    meta = yaml.safe_load((out / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    counts = {t["topic_metadata"]["name"]: t["message_count"]
              for t in meta["topics_with_message_count"]}
    assert counts == {"/test/latched": 1, "/test/odom": N, "/test/diag": N}
    assert meta["message_count"] == 2 * N + 1


def test_a_write_error_stops_the_recorder_with_its_reason(tmp_path, monkeypatch):
    """A full disk (the recorder's ENOSPC hook): the recorder stops by itself, exit code
    RECORDER_WRITE_FAILED_EXIT, its last line names the reason, and the bag it leaves is recovered."""
    from path_tracking_mpc.bag.recover import recover
    from path_tracking_mpc.ros import interface as iface
    from path_tracking_mpc.stack.processes import pick_domain_id

    lease = pick_domain_id()
    domain = lease.domain_id
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain)
    node = rclpy.create_node("recorder_full_disk_pub", context=context)
    out = tmp_path / "bag"
    proc = None
    try:
        pub = node.create_publisher(String, "/test/text", QoSProfile(depth=50,
                                    reliability=ReliabilityPolicy.RELIABLE))
        proc = subprocess.Popen(
            [sys.executable, "-m", "path_tracking_mpc.nodes.bag_recorder", "--ros-args",
             "-p", f"output_dir:={out}", "-p", "topics:=['/test/text:std_msgs/msg/String']",
             "-p", "discovery_period:=0.2", "-p", "chunk_size:=2048",
             "-p", "fault_write_error_after_bytes:=20000"],
            env=_env(domain), cwd=str(tmp_path), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        assert _wait(lambda: pub.get_subscription_count() > 0 or proc.poll() is not None, 60.0)
        i = 0
        deadline = time.monotonic() + 30.0   # bounds the loop; the recorder stops long before
        while proc.poll() is None and time.monotonic() < deadline:
            pub.publish(String(data=f"message {i:06d} " + "x" * 200))
            i += 1
            time.sleep(0.002)
    finally:
        if proc is not None and proc.poll() is None:
            proc.send_signal(signal.SIGINT)  # still recording: the feature is missing
        node.destroy_node()
        rclpy.try_shutdown(context=context)
        lease.release()
    code = proc.wait(timeout=30.0)
    log = proc.stdout.read()
    assert code == iface.RECORDER_WRITE_FAILED_EXIT, log
    last = log.strip().splitlines()[-1]
    assert last == f"bag_recorder: {iface.RECORDER_WRITE_FAILED}No space left on device", log
    assert "Traceback" not in log
    res = recover(out)
    assert res["recovered"] and res["messages"] > 0
