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
"""

from __future__ import annotations

import sys

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from ..bag.reader import get_message_class
from ..bag.schema import message_definition
from ..config import ConfigError
from ..ros import interface as iface
from ..ros.node import spin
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
        self.server = foxglove.start_server(name="path_tracking_mpc", host=host, port=port)
        self.forwarded = 0
        self._channels = {}
        for topic, type_name in iface.TOPIC_TYPES.items():
            schema = foxglove.Schema(name=type_name, encoding="ros2msg",
                                     data=message_definition(type_name).encode())
            channel = foxglove.Channel(self.resolve_topic_name(topic), schema=schema, message_encoding="cdr")
            self._channels[topic] = channel
            latched = topic in iface.LATCHED_TOPICS
            qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=(DurabilityPolicy.TRANSIENT_LOCAL if latched
                                         else DurabilityPolicy.VOLATILE))
            if topic == iface.TOPIC_CLOCK:
                qos = iface.clock_qos()
            self.create_subscription(get_message_class(type_name), topic, self._forwarder(channel), qos,
                                     raw=True)
        self.get_logger().info(f"Foxglove WebSocket server on ws://{host}:{self.server.port} "
                               f"({len(self._channels)} topics; subprotocol foxglove.sdk.v1)")

    def _forwarder(self, channel):
        def forward(data: bytes) -> None:
            channel.log(bytes(data))
            self.forwarded += 1
        return forward

    def destroy_node(self):
        if self.server is not None:
            self.server.stop()
        return super().destroy_node()


def main(args=None) -> int:
    return spin(FoxgloveLive, NODE_NAME, args)


if __name__ == "__main__":
    sys.exit(main())
