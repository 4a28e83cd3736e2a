"""``link_relay``: a lossy, slow link between nodes, for fault tests (``ptmpc launch --link-drop``).

Run: ``link_relay --ros-args -p topics:="['vehicle/odometry:nav_msgs/msg/Odometry']" -p drop:=0.1
-p delay:=0.05``. Each listed topic is subscribed (raw CDR bytes, the data QoS of
:mod:`path_tracking_mpc.ros.interface`) and republished on ``prefix/topic`` (``link/...``,
relative like the topics: in the node's namespace), every message dropped with probability
``drop`` (seeded by ``seed``) and the rest held back by ``delay`` s of wall time, in order. The
launcher remaps the consumers of those topics onto the ``link/`` copies, so the plant ->
classifier -> controller -> plant hops go through it while the recorder still records what the
publishers sent.

Why a relay: Fast DDS delivers between processes of one machine through shared memory, where
``tc netem`` (which needs root anyway) has no effect; a node in the path is the one place a drop
or a delay can be put, and it is seeded, so a fault run is repeatable.

Node-local parameters: ``topics`` (string array ``name:type``), ``prefix`` (``link``),
``drop`` (0..1, 0), ``delay`` (s, 0), ``seed`` (int, 0). /diagnostics at 1 Hz: relayed and
dropped counts per topic.
"""

from __future__ import annotations

import collections
import random
import sys
import time

from rclpy.node import Node
from rclpy.parameter import Parameter

from ..bag.reader import get_message_class
from ..config import ConfigError
from ..ros import interface as iface
from ..ros.diagnostics import NodeDiagnostics
from ..ros.node import spin, steady_clock
from ..ros.params import declare_local

NODE_NAME = "link_relay"


class LinkRelayNode(Node):
    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        topics = self.declare_parameter("topics", Parameter.Type.STRING_ARRAY).value or []
        self.prefix = str(declare_local(self, "prefix", "link", "Prefix of the republished topics"))
        self.drop = float(declare_local(self, "drop", 0.0, "Probability of dropping a message", 0.0, 1.0))
        self.delay = float(declare_local(self, "delay", 0.0, "Wall seconds each message is held", 0.0, 10.0))
        seed = int(declare_local(self, "seed", 0, "Seed of the drop draws", 0, 2**31 - 1))
        if not topics:
            raise ConfigError("link_relay: parameter 'topics' is empty (name:type entries)")
        self.rng = random.Random(seed)
        self.queue: collections.deque = collections.deque()   # (due, publisher, bytes), in order
        self.relayed = collections.Counter()
        self.dropped = collections.Counter()
        qos = iface.data_qos()
        for spec in topics:
            name, _, type_name = spec.partition(":")
            try:
                cls = get_message_class(type_name)
            except (ValueError, ImportError, AttributeError) as exc:
                raise ConfigError(f"link_relay: bad topic spec {spec!r}: {exc}") from exc
            pub = self.create_publisher(cls, f"{self.prefix.rstrip('/')}/{name.lstrip('/')}", qos)
            self.create_subscription(cls, name, self._relay(name, pub), qos, raw=True)
        if self.delay > 0.0:
            self.create_timer(0.001, self._release, clock=steady_clock())
        self.diagnostics = NodeDiagnostics(self, self._summary)
        self.get_logger().info(f"relaying {len(topics)} topics onto {self.prefix}/...: drop {self.drop:g}, "
                               f"delay {self.delay:g} s, seed {seed}")

    def _relay(self, name: str, pub):
        def callback(data: bytes) -> None:
            if self.drop > 0.0 and self.rng.random() < self.drop:
                self.dropped[name] += 1
                return
            self.relayed[name] += 1
            if self.delay <= 0.0:
                pub.publish(data)
            else:
                self.queue.append((time.monotonic() + self.delay, pub, data))
        return callback

    def _release(self) -> None:
        now = time.monotonic()
        while self.queue and self.queue[0][0] <= now:
            _, pub, data = self.queue.popleft()
            pub.publish(data)

    def _summary(self):
        values = {f"relayed {k}": v for k, v in sorted(self.relayed.items())}
        values.update({f"dropped {k}": v for k, v in sorted(self.dropped.items())})
        values["queued"] = len(self.queue)
        return f"drop {self.drop:g}, delay {self.delay:g} s", values


def main(args=None) -> int:
    return spin(LinkRelayNode, NODE_NAME, args)


if __name__ == "__main__":
    sys.exit(main())
