"""replay(): republish a bag on DDS; a subscriber gets the same bytes, in order, with /clock."""

from __future__ import annotations

import threading
import time

import pytest

rclpy = pytest.importorskip("rclpy")


from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from std_msgs.msg import String

from path_tracking_mpc.bag.writer import BagWriter  # noqa: E402
from path_tracking_mpc.stack.processes import pick_domain_id  # noqa: E402
from path_tracking_mpc.nodes.replay import replay  # noqa: E402

T0 = 1_000_000_000_000  # 1000 s
DT = 20_000_000  # 20 ms
LATCHED = {"depth": 1, "durability": "transient_local"}


def _make_bag(path, with_clock=False):
    from rclpy.serialization import serialize_message

    sent = []
    with BagWriter(path) as w:
        w.add_topic("/r/chatter", "std_msgs/msg/String")
        w.add_topic("/r/latched", "std_msgs/msg/String", LATCHED)
        if with_clock:
            w.add_topic("/clock", "rosgraph_msgs/msg/Clock")
        w.write("/r/latched", String(data="map"), T0)
        sent.append(("/r/latched", serialize_message(String(data="map"))))
        for i in range(10):
            t = T0 + (i + 1) * DT
            if with_clock:
                c = Clock()
                c.clock.sec, c.clock.nanosec = divmod(t, 1_000_000_000)
                w.write("/clock", c, t)
            data = serialize_message(String(data=f"msg {i}"))
            w.write("/r/chatter", data, t)
            sent.append(("/r/chatter", data))
    return sent


class _Harness:
    def __init__(self, monkeypatch):
        self.lease = pick_domain_id()  # never a fixed id: parallel suites must not cross-talk
        domain = self.lease.domain_id
        monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        monkeypatch.setenv("ROS_DOMAIN_ID", str(domain))
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.sub_node = rclpy.create_node("replay_test_sub", context=self.context)
        self.pub_node = rclpy.create_node("replay_test_pub", context=self.context)
        self.received: list[tuple[str, bytes]] = []
        self.arrival: list[float] = []
        self.clock: list[int] = []
        self.lock = threading.Lock()
        rel = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        for topic, qos in (("/r/chatter", rel), ("/r/latched", latched)):
            self.sub_node.create_subscription(
                String, topic, lambda data, t=topic: self._on(t, data), qos, raw=True)
        self.sub_node.create_subscription(
            Clock, "/clock",
            lambda m: self.clock.append(m.clock.sec * 1_000_000_000 + m.clock.nanosec),
            QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT))
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.sub_node)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.running = True
        self.thread.start()

    def _on(self, topic, data):
        with self.lock:
            self.received.append((topic, bytes(data)))
            self.arrival.append(time.monotonic())

    def _spin(self):
        while self.running and self.context.ok():
            self.executor.spin_once(timeout_sec=0.05)

    def wait_for(self, n, timeout=30.0):
        """Wait until n messages arrived; fail saying how many did."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and len(self.received) < n:
            time.sleep(0.05)
        assert len(self.received) >= n, f"{len(self.received)} of {n} messages in {timeout} s"

    def wait_for_clock(self, stamp_ns, timeout=30.0):
        """Wait until /clock reached stamp_ns; fail with what came."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and stamp_ns not in self.clock:
            time.sleep(0.05)
        assert stamp_ns in self.clock, f"/clock never reached {stamp_ns}: {self.clock}"

    def close(self):
        self.running = False
        self.thread.join(timeout=10)
        self.executor.shutdown()
        self.sub_node.destroy_node()
        self.pub_node.destroy_node()
        rclpy.shutdown(context=self.context)
        self.lease.release()


def test_replay_same_bytes_in_order_with_clock(tmp_path, monkeypatch):
    sent = _make_bag(tmp_path / "bag")
    h = _Harness(monkeypatch)
    try:
        durability = {}

        def watch():
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline and not durability:
                for info in h.sub_node.get_publishers_info_by_topic("/r/latched"):
                    if info.node_name == "replay_test_pub":
                        durability["d"] = info.qos_profile.durability
                time.sleep(0.02)

        watcher = threading.Thread(target=watch, daemon=True)
        watcher.start()
        t_start = time.monotonic()
        n = replay(str(tmp_path / "bag"), rate=2.0, node=h.pub_node, wait_subscribers=60.0)
        elapsed = time.monotonic() - t_start
        assert n == len(sent)
        h.wait_for(len(sent))
        watcher.join(timeout=60)
        with h.lock:
            got = list(h.received)
            arrival = list(h.arrival)
        assert got == sent  # identical CDR bytes, recorded order
        # recorded timing scaled by the rate: the 10 chatter messages span 9 DT / 2 on arrival
        span = arrival[-1] - arrival[1]
        assert 0.8 * 9 * DT / 1e9 / 2.0 <= span <= 9 * DT / 1e9 / 2.0 + 0.5, span
        assert elapsed >= 0.9 * (10 * DT / 1e9) / 2.0
        assert durability.get("d") == DurabilityPolicy.TRANSIENT_LOCAL
        # /clock: the bag time right before every message (each of the 11 log times exactly once),
        # plus at most one generated tick in each 10 ms gap (shorter than the 25 ms clock period),
        # never outside the bag's span, never backwards or repeated
        h.wait_for_clock(T0 + 10 * DT)
        clock = list(h.clock)
        log_times = [T0 + i * DT for i in range(11)]
        assert set(log_times) <= set(clock), clock
        assert len(log_times) <= len(clock) <= 2 * len(log_times) - 1, clock
        assert all(T0 <= c <= T0 + 10 * DT for c in clock), clock
        assert all(a < b for a, b in zip(clock, clock[1:])), clock
    finally:
        h.close()


def test_replay_does_not_duplicate_recorded_clock(tmp_path, monkeypatch):
    _make_bag(tmp_path / "bag", with_clock=True)
    h = _Harness(monkeypatch)
    try:
        n = replay(str(tmp_path / "bag"), rate=5.0, node=h.pub_node, wait_subscribers=60.0,
                   topics=["/r/chatter", "/clock"])
        assert n == 20
        h.wait_for(10)
        deadline = time.monotonic() + 10.0
        while len(h.clock) < 10 and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.5)
        # exactly the 10 recorded Clock messages: none lost, no generated clock on top
        assert len(h.clock) == 10, h.clock
        assert h.clock == [T0 + (i + 1) * DT for i in range(10)]
        assert [t for t, _ in h.received] == ["/r/chatter"] * 10
    finally:
        h.close()


def test_replay_rejects_bad_arguments(tmp_path):
    _make_bag(tmp_path / "bag")
    with pytest.raises(ValueError):
        replay(str(tmp_path / "bag"), rate=0.0)
    with pytest.raises(ValueError):
        replay(str(tmp_path / "bag"), topics=["/nope"])


@pytest.mark.parametrize("sig, code", [("SIGINT", 0), ("SIGTERM", 143)])
def test_replay_executable_exits_0_on_ctrl_c(tmp_path, sig, code):
    """``ros2 run path_tracking_mpc replay BAG --loop`` (the console script of setup.cfg) ended by
    Ctrl-C exits 0, like ``ros2 bag play``; SIGTERM gives 143."""
    import configparser
    import os
    import signal
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    cfg = configparser.ConfigParser()
    cfg.read(root / "setup.cfg")
    scripts = dict(line.replace(" ", "").split("=") for line in
                   cfg["options.entry_points"]["console_scripts"].splitlines() if line.strip())
    module, func = scripts["replay"].split(":")
    _make_bag(tmp_path / "bag")
    lease = pick_domain_id()
    env = dict(os.environ, ROS_DOMAIN_ID=str(lease.domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    # what the installed executable runs: sys.exit(<entry point>()), ROS arguments as ros2 run adds them
    code_text = f"import sys; from {module} import {func}; sys.exit({func}())"
    try:
        proc = subprocess.Popen([sys.executable, "-c", code_text, str(tmp_path / "bag"), "--loop",
                                 "--wait-subscribers", "0", "--ros-args", "-r", "__node:=replay"],
                                env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        time.sleep(4.0)  # imports, the bag check, rclpy init: then looping over the 0.2 s bag
        assert proc.poll() is None, proc.communicate()
        proc.send_signal(getattr(signal, sig))
        out, err = proc.communicate(timeout=30)
    finally:
        lease.release()
    assert proc.returncode == code, out + err
    assert "Traceback" not in err and "stopped" in err, err
