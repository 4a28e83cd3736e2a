"""``foxglove_live``: the stack's topics served live over the Foxglove WebSocket protocol.

Run: ``foxglove_live --ros-args -p port:=8765 [-p host:=127.0.0.1]`` (``ptmpc launch --foxglove``
starts it beside the other nodes). Needs the optional ``foxglove-sdk`` package (``pip install
.[live]``); without it the node says so and exits with code 2.

Every topic of :data:`~path_tracking_mpc.ros.interface.TOPIC_TYPES` is subscribed raw (the CDR bytes
as they travel on DDS, no deserialization) and forwarded on a Foxglove channel named after the
resolved topic (the node's namespace and remaps: ``/car1/vehicle/odometry`` under ``-r
__ns:=/car1``) with message encoding ``cdr`` and its ``ros2msg`` schema (the ``.msg`` text with its ``MSG:``
dependency blocks, as the bag recorder writes it), so the Foxglove app shows the path, the car's
odometry, the predicted horizon and every number in its plots while the run goes. The server binds
``127.0.0.1`` unless ``host`` says otherwise, like the stack's localhost-only discovery; clients
connect with the WebSocket subprotocol ``foxglove.sdk.v1``.

Late joiners: a channel is advertised only once its topic's first message arrived (a client never
sees a channel the bridge cannot serve yet), and the last message of every latched topic
(:data:`~path_tracking_mpc.ros.interface.LATCHED_TOPICS`; of the run identity one per node, as
each node's transient-local publisher keeps its own) is sent again, with its original log time,
when a client subscribes: a client that connects at any time gets the track, the path, the speed
profile, the status. A node's identity is forgotten once the node no longer publishes it (two
looks, 1 s apart), as DDS forgets a gone writer's transient-local sample. The SDK has no per-client send
(its ``sink_id`` is not the client's id), so the clients already subscribed get that message again.
"""

from __future__ import annotations

import sys
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message

from ..bag.reader import get_message_class
from ..bag.schema import message_definition
from ..config import ConfigError
from ..ros import interface as iface
from ..ros.node import spin, steady_clock
from ..ros.params import declare_local

NODE_NAME = "foxglove_live"


class FoxgloveLive(Node):
    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self.server = None
        try:
            import foxglove  # optional (extra "live")
        except ImportError as exc:
            raise ConfigError("the live view needs the optional package foxglove-sdk "
                              "(pip install foxglove-sdk, or the package's extra [live])") from exc
        host = str(declare_local(self, "host", "127.0.0.1", "Address the WebSocket server binds"))
        port = int(declare_local(self, "port", 8765, "WebSocket port (0: any free port)", 0, 65535))
        self.channels = LiveChannels(foxglove)
        self.server = foxglove.start_server(name="path_tracking_mpc", host=host, port=port,
                                            server_listener=self.channels)
        self.forwarded = 0
        for topic, type_name in iface.TOPIC_TYPES.items():
            latched = topic in iface.LATCHED_TOPICS
            qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=(DurabilityPolicy.TRANSIENT_LOCAL if latched
                                         else DurabilityPolicy.VOLATILE))
            if topic == iface.TOPIC_CLOCK:
                qos = iface.clock_qos()
            forward = self._forwarder(topic, self.resolve_topic_name(topic), type_name, latched)
            self.create_subscription(get_message_class(type_name), topic, forward, qos, raw=True)
        # a node's run identity is re-sent to late clients only while that node publishes it (wall
        # time: the bridge needs no /clock)
        self._identity_topic = self.resolve_topic_name(iface.TOPIC_RUN_IDENTITY)
        self.create_timer(1.0, self._forget_gone_identities, clock=steady_clock())
        self.get_logger().info(f"Foxglove WebSocket server on ws://{host}:{self.server.port} "
                               f"({len(iface.TOPIC_TYPES)} topics, each advertised at its first message; "
                               "subprotocol foxglove.sdk.v1)")

    def _forwarder(self, topic: str, name: str, type_name: str, latched: bool):
        def forward(data: bytes) -> None:
            data = bytes(data)
            self.channels.forward(name, type_name, data, _latched_key(topic, data) if latched else None)
            self.forwarded += 1
        return forward

    def _forget_gone_identities(self) -> None:
        """Drop the kept identity of a node that no longer publishes it, as DDS drops a gone
        writer's transient-local sample: a client joining later sees the nodes there are."""
        infos = self.get_publishers_info_by_topic(self._identity_topic)
        if any(i.node_name == iface.UNNAMED_NODE for i in infos):
            return  # a writer DDS has not named yet may be any node's: forget nothing this time
        alive = {f"{i.node_namespace.rstrip('/')}/{i.node_name}" for i in infos}
        for key in self.channels.forget_latched(self._identity_topic, alive):
            self.get_logger().info(f"{', '.join(key)} no longer publishes {self._identity_topic}: "
                                   "its identity is no longer re-sent to new clients")

    def destroy_node(self):
        if self.server is not None:
            self.server.stop()
        return super().destroy_node()


class LiveChannels:
    """The bridge's Foxglove channels, created (advertised) at each topic's first message, and the
    last message of each latched topic (per node for the run identity), logged again when a client
    subscribes. It is the server's listener (``foxglove.websocket.ServerListener``): the SDK calls
    it from its own thread, while :meth:`forward` runs in the node's executor."""

    def __init__(self, foxglove):
        self._foxglove = foxglove
        self._channels: dict[str, object] = {}  # resolved topic -> foxglove.Channel
        # resolved topic -> {latched key: (CDR bytes, log time ns)}, in arrival order
        self._latched: dict[str, dict[object, tuple[bytes, int]]] = {}
        # one lock around "remember, then log" and "log what is remembered": a subscriber never gets
        # an older latched message after a newer one
        self._lock = threading.Lock()
        self._absent: dict[str, set] = {}  # resolved topic -> kept keys whose nodes were gone last look

    @property
    def advertised(self) -> list[str]:
        return list(self._channels)

    def forward(self, name: str, type_name: str, data: bytes, latched_key=None) -> None:
        """Log one message on ``name``'s channel; ``latched_key`` set: a latched topic, the message
        kept for later subscribers until a newer one with the same key replaces it."""
        channel = self._channels.get(name)
        if channel is None:
            schema = self._foxglove.Schema(name=type_name, encoding="ros2msg",
                                           data=message_definition(type_name).encode())
            channel = self._foxglove.Channel(name, schema=schema, message_encoding="cdr")
            self._channels[name] = channel
        log_time = time.time_ns()
        with self._lock:
            if latched_key is not None:
                kept = self._latched.setdefault(name, {})
                kept.pop(latched_key, None)  # re-inserted last: the newest is re-sent last
                kept[latched_key] = (data, log_time)
            channel.log(data, log_time=log_time)

    def forget_latched(self, name: str, alive) -> list:
        """Drop ``name``'s kept messages whose key (the publishing nodes' names) has no name in
        ``alive`` on this call and on the one before (an identity may arrive before discovery
        lists its writer); returns the keys dropped."""
        with self._lock:
            kept = self._latched.get(name, {})
            absent = {key for key in kept if not set(key) & set(alive)}
            gone = [key for key in kept if key in absent and key in self._absent.get(name, set())]
            for key in gone:
                del kept[key]
            self._absent[name] = absent - set(gone)
        return gone

    def on_subscribe(self, client, channel) -> None:
        with self._lock:
            kept = list(self._latched.get(channel.topic, {}).values())
            target = self._channels.get(channel.topic)
            for data, log_time in kept:
                target.log(data, log_time=log_time)

    def on_unsubscribe(self, client, channel) -> None:
        """Nothing to do (the SDK calls it on every unsubscribe and disconnect)."""


def _latched_key(topic: str, data: bytes) -> object:
    """Which of a latched topic's messages a newer one replaces. rclpy's message info carries no
    publisher id here, so one message per topic, except the run identity: several nodes publish it,
    one message each, told apart by their statuses' names."""
    if topic != iface.TOPIC_RUN_IDENTITY:
        return ""
    return tuple(status.name for status in deserialize_message(data, DiagnosticArray).status)


def main(args=None) -> int:
    return spin(FoxgloveLive, NODE_NAME, args)


if __name__ == "__main__":
    sys.exit(main())
