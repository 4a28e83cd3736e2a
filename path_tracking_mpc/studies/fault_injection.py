"""What the fault matrix puts on a run's DDS graph: junk (a node that publishes malformed,
non-finite, out-of-range and wrongly stamped messages on one node's input topics, next to the
real publishers), and a witness (a node that notes when each measurement the plant published
arrived, to count what a killed recorder lost against what the plant published).
"""

from __future__ import annotations

import os
import random
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import rclpy
from rclpy.context import Context
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from ..bag.reader import get_message_class
from ..measurement import Measurement
from ..ros import codecs
from ..ros import interface as iface
from ..ros.cdr import read_stamp_ns
from ..ros.codecs import measurement_to_msgs
from ..ros.node import make_executor
from ..speed_profile import SpeedProfile

#: the junk injector's node name: the fault runs admit it (``ptmpc launch --allow-publisher``)
INJECTOR_NODE = "ptmpc_fault_injector"


class JunkInjector:
    """Publishes malformed, non-finite, absurd, backwards- and far-future-stamped messages on the
    given topics of a run's domain, from a thread, until stopped. Stamps are never on the plant's
    grid (odd nanoseconds), so what the junk may do to the loop is exactly nothing; the one
    plausible junk measurement (all three parts, consistent) is stamped far in the future."""

    def __init__(self, domain_id: int, topics: list[str], track, rate_hz: float = 300.0, seed: int = 1):
        self.domain_id = domain_id
        self.topics = topics
        self.track = track
        self.period = 1.0 / rate_hz
        self.rng = random.Random(seed)
        self.sent = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.error: str | None = None

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=10.0)

    def _far_future_stamp(self) -> int:
        """Odd ns, near the end of builtin_interfaces/Time (year 2038)."""
        return (2**31 - 2) * 10**9 + 2 * self.rng.randrange(0, 10**8) + 1

    def _stamp(self) -> int:
        """Odd ns: backwards (near 0), within the last second's reach, or centuries ahead."""
        kind = self.rng.randrange(3)
        if kind == 0:
            return 2 * self.rng.randrange(0, 10**6) + 1
        if kind == 1:
            return 2 * self.rng.randrange(0, 60 * 10**9 // 2) + 1
        return self._far_future_stamp()

    def _run(self) -> None:
        try:
            self._publish_loop()
        except Exception as exc:  # noqa: BLE001 - reported in the row
            self.error = repr(exc)

    def _publish_loop(self) -> None:


        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        ctx = Context()
        rclpy.init(context=ctx, domain_id=self.domain_id, signal_handler_options=SignalHandlerOptions.NO)
        node = rclpy.create_node(INJECTOR_NODE, context=ctx)
        try:
            makers = _junk_makers(self.track)
            pubs = {}
            for topic in self.topics:
                cls = get_message_class(iface.TOPIC_TYPES[topic])
                qos = iface.latched_qos() if topic in iface.LATCHED_TOPICS else iface.data_qos()
                pubs[topic] = node.create_publisher(cls, topic, qos)
            sensors = [t for t in (iface.TOPIC_ODOMETRY, iface.TOPIC_IMU, iface.TOPIC_STEERING) if t in pubs]
            while not self._stop.is_set():
                topic = self.rng.choice(self.topics)
                if topic in sensors and len(sensors) == 3 and self.rng.random() < 0.2:
                    # a whole measurement at one stamp: plausible but centuries ahead, or NaN
                    plausible = self.rng.random() < 0.5
                    stamp = self._far_future_stamp() if plausible else self._stamp()
                    for t, msg in zip(sensors, _measurement_msgs(stamp, plausible, self.rng)):
                        pubs[t].publish(msg)
                        self.sent += 1
                else:
                    pubs[topic].publish(makers[topic](self._stamp(), self.rng))
                    self.sent += 1
                time.sleep(self.period)
        finally:
            node.destroy_node()
            rclpy.try_shutdown(context=ctx)


_ODD_VALUES = (float("nan"), float("inf"), -float("inf"), 1e300, -1e300)


def _set_stamp(header, stamp_ns: int) -> None:
    header.stamp.sec = int(min(stamp_ns // 10**9, 2**31 - 1))
    header.stamp.nanosec = int(stamp_ns % 10**9)


def _measurement_msgs(stamp_ns: int, plausible: bool, rng: random.Random):
    m = Measurement(stamp_ns=0, x=rng.uniform(-100, 100), y=rng.uniform(-100, 100), yaw=0.3, vx=20.0, vy=0.1,
                    yaw_rate=0.1, ax=0.0, ay=2.0, steering_angle=0.01)
    if not plausible:
        field = rng.choice(["x", "vx", "yaw_rate", "ay", "steering_angle"])
        m = Measurement(**{**m.__dict__, field: rng.choice(_ODD_VALUES)})
    msgs = measurement_to_msgs(m)
    for msg in msgs:
        _set_stamp(msg.header, stamp_ns)
    return msgs


def _junk_makers(track) -> dict[str, Callable[[int, random.Random], Any]]:
    """topic -> f(stamp, rng) -> one junk message of the topic's type."""


    def sensor(topic):
        def make(stamp, rng):
            msgs = _measurement_msgs(stamp, False, rng)
            msg = msgs[(iface.TOPIC_ODOMETRY, iface.TOPIC_IMU, iface.TOPIC_STEERING).index(topic)]
            kind = rng.randrange(4)
            if kind == 1:
                msg.header.frame_id = rng.choice(["", "odom", "x" * 300])
            elif kind == 2 and topic == iface.TOPIC_STEERING:
                msg.name, msg.position = [], []           # empty sequences
            elif kind == 3 and topic == iface.TOPIC_STEERING:
                msg.name, msg.position = ["front_steering_angle"], [0.1, 0.2]
            return msg
        return make

    names = list(iface.CONDITION_NAMES)

    def condition(stamp, rng):
        msg = JointState(name=names, position=[rng.choice(_ODD_VALUES + (0.5,)) for _ in names],
                         velocity=[float("nan")] * len(names))
        _set_stamp(msg.header, stamp)
        kind = rng.randrange(5)
        if kind == 0:
            msg.name, msg.position, msg.velocity = [], [], []   # empty
        elif kind == 1:
            msg.name = ["stamp_ns", "wrong", "names"]
        elif kind == 2:
            msg.position = msg.position[:2]                 # fewer values than names
        elif kind == 3:
            msg.name = [*names[:3], *names[4:]]             # one of Table 1's values missing
        return msg                                          # NaN / inf / 1e300 values

    def command(stamp, rng):
        steering, accel = rng.choice(_ODD_VALUES + (0.05,)), rng.choice(_ODD_VALUES + (0.5,))
        msg = codecs.command_to_msg(0, steering, accel, 0.0)
        _set_stamp(msg.header, stamp)
        kind = rng.randrange(5)
        if kind == 0:
            msg.points = []                                 # no point
        elif kind == 1:
            msg.joint_names = ["front_steering_angle", "wrong"]
        elif kind == 2:
            msg.points[0].positions = [0.1]                 # shorter than its joints
        elif kind == 3:
            msg.joint_names, msg.points = [], []            # empty
        return msg                                          # NaN / inf / 1e300 values

    good_track = codecs.track_to_msg(track)
    n_cols = good_track.layout.dim[1].size

    def planning(good):
        def make(stamp, rng):
            msg = Float64MultiArray(layout=good.layout, data=list(good.data))
            kind = rng.randrange(5)
            if kind == 0:
                msg.data = []                               # empty
            elif kind == 1:
                msg.data = msg.data[:n_cols]                # one point
            elif kind == 2:
                i = rng.randrange(len(msg.data))
                msg.data[i] = rng.choice(_ODD_VALUES)       # NaN, inf, absurd
            elif kind == 3:
                msg.data[n_cols:2 * n_cols] = msg.data[:n_cols]  # a duplicate point
            else:
                msg.data = msg.data[:-3]                    # ragged
            return msg
        return make

    return {
        iface.TOPIC_ODOMETRY: sensor(iface.TOPIC_ODOMETRY),
        iface.TOPIC_IMU: sensor(iface.TOPIC_IMU),
        iface.TOPIC_STEERING: sensor(iface.TOPIC_STEERING),
        iface.TOPIC_CONDITION: condition,
        iface.TOPIC_COMMAND: command,
        iface.TOPIC_TRACK: planning(good_track),
        iface.TOPIC_SPEED_PROFILE: planning(codecs.profile_to_msg(_profile_of(track))),
    }


def _profile_of(track):


    s = np.linspace(0.0, track.length, 50)
    return SpeedProfile(s, np.full(50, 15.0), np.zeros(50))


class PublishedWitness:
    """Subscribes one of the plant's topics in a run's domain, from a thread, and notes for each
    message its stamp and the wall time it arrived (``time.monotonic``): what the plant published,
    seen by a reader independent of the recorder. ``received_before(t)``: the stamps that had
    arrived by wall time ``t``."""

    def __init__(self, domain_id: int, topic: str = iface.TOPIC_ODOMETRY):
        self.domain_id = domain_id
        self.topic = topic
        self.arrivals: list[tuple[float, int]] = []   # (monotonic s, stamp ns)
        self.error: str | None = None
        self._stop = threading.Event()
        self._ready = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self, timeout: float = 30.0) -> bool:
        """Start, and wait until the subscription exists (whether it does)."""
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        return self._ready.wait(timeout)

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=10.0)

    def received_before(self, t: float) -> set[int]:
        return {stamp for at, stamp in list(self.arrivals) if at <= t}

    def _run(self) -> None:
        try:
            self._listen()
        except Exception as exc:  # noqa: BLE001 - reported in the row
            self.error = repr(exc)
        finally:
            self._ready.set()

    def _listen(self) -> None:
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        ctx = Context()
        rclpy.init(context=ctx, domain_id=self.domain_id, signal_handler_options=SignalHandlerOptions.NO)
        node = rclpy.create_node("ptmpc_fault_witness", context=ctx)
        msg_type = iface.TOPIC_TYPES[self.topic]

        def on_message(data: bytes) -> None:
            try:
                self.arrivals.append((time.monotonic(), read_stamp_ns(data, msg_type)))
            except ValueError:
                pass

        executor = make_executor(context=ctx)
        executor.add_node(node)
        try:
            node.create_subscription(get_message_class(msg_type), self.topic, on_message, iface.data_qos(),
                                     raw=True)
            self._ready.set()
            while not self._stop.is_set():
                executor.spin_once(timeout_sec=0.05)
        finally:
            executor.shutdown()
            node.destroy_node()
            rclpy.try_shutdown(context=ctx)
