"""A bag whose writer was SIGKILLed: ``ptmpc bag recover`` rebuilds it for third-party readers."""

from __future__ import annotations

import json
import signal
import subprocess
import sys

import pytest

pytest.importorskip("rclpy")


WRITER = r"""
import os, signal, sys
from std_msgs.msg import String
from path_tracking_mpc.bag.writer import BagWriter
w = BagWriter(sys.argv[1], chunk_size=4096)
w.add_topic("/t/a", "std_msgs/msg/String", {"durability": "transient_local", "depth": 1})
for i in range(2000):
    w.write("/t/a", String(data=f"message {i:05d} " + "x" * 40), 1_000_000_000 + i * 1_000_000)
sys.stdout.write("written\n"); sys.stdout.flush()
os.kill(os.getpid(), signal.SIGKILL)  # no close(): no summary, no footer
"""


def test_recover_a_killed_writers_bag(tmp_path):
    from mcap.reader import make_reader
    from rosbags.rosbag2 import Reader

    bag = tmp_path / "bag"
    r = subprocess.run([sys.executable, "-c", WRITER, str(bag)], capture_output=True, text=True, timeout=120)
    assert r.returncode == -signal.SIGKILL and "written" in r.stdout, r.stderr
    mcap_file = next(bag.glob("*.mcap"))
    with pytest.raises(Exception):
        with Reader(bag) as reader:  # the third-party reader refuses it as it is
            list(reader.messages())
    res = subprocess.run([sys.executable, "-m", "path_tracking_mpc.cli", "bag", "recover", str(bag)],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    info = json.loads(res.stdout[:res.stdout.rindex("}") + 1])
    assert info["recovered"] and 1500 <= info["messages"] < 2000  # at most the open chunk lost
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    with Reader(bag) as reader:
        texts = [store.deserialize_cdr(raw, c.msgtype).data for c, _, raw in reader.messages()]
        qos = reader.connections[0].ext.offered_qos_profiles
    assert len(texts) == info["messages"]
    assert texts == [f"message {i:05d} " + "x" * 40 for i in range(len(texts))]  # in order, intact
    assert qos[0].durability.name == "TRANSIENT_LOCAL"
    with open(mcap_file, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary.statistics.message_count == info["messages"]
    assert (bag / (mcap_file.name + ".damaged")).is_file()
    again = subprocess.run([sys.executable, "-m", "path_tracking_mpc.cli", "bag", "recover", str(bag)],
                           capture_output=True, text=True, timeout=120)
    assert again.returncode == 0 and "nothing to recover" in again.stdout
