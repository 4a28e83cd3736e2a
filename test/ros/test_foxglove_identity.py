"""The live bridge re-sends a node's run identity to late Foxglove clients only while that node
publishes it (as DDS keeps a transient-local sample only while its writer lives)."""

from __future__ import annotations

from path_tracking_mpc.nodes.foxglove_live import LiveChannels

TOPIC = "/run/identity"


class FakeChannel:
    def __init__(self, topic, schema=None, message_encoding=None):
        self.topic, self.logged = topic, []

    def log(self, data, log_time=None):
        self.logged.append(data)


class FakeFoxglove:
    Channel = FakeChannel

    @staticmethod
    def Schema(**kwargs):  # noqa: N802 - the SDK's name
        return kwargs


def resent(channels: LiveChannels) -> list:
    channel = channels._channels[TOPIC]
    channel.logged.clear()
    channels.on_subscribe(None, channel)
    return list(channel.logged)


def test_a_gone_nodes_identity_is_forgotten_after_two_looks_and_a_new_one_kept():
    channels = LiveChannels(FakeFoxglove)
    channels.forward(TOPIC, "diagnostic_msgs/msg/DiagnosticArray", b"plant", ("/plant_simulator",))
    channels.forward(TOPIC, "diagnostic_msgs/msg/DiagnosticArray", b"ctrl", ("/car1/mpc_controller",))
    assert resent(channels) == [b"plant", b"ctrl"]
    alive = {"/plant_simulator", "/car1/mpc_controller"}
    assert channels.forget_latched(TOPIC, alive) == []
    assert channels.forget_latched(TOPIC, {"/plant_simulator"}) == []       # gone once: kept
    assert channels.forget_latched(TOPIC, alive) == []                      # back: the count restarts
    assert channels.forget_latched(TOPIC, {"/plant_simulator"}) == []
    assert channels.forget_latched(TOPIC, {"/plant_simulator"}) == [("/car1/mpc_controller",)]
    assert resent(channels) == [b"plant"]
    # the node restarted: its new identity is kept and re-sent again
    channels.forward(TOPIC, "diagnostic_msgs/msg/DiagnosticArray", b"ctrl2", ("/car1/mpc_controller",))
    assert channels.forget_latched(TOPIC, alive) == []
    assert resent(channels) == [b"plant", b"ctrl2"]
    assert channels.forget_latched("/planning/track", alive) == []          # nothing kept there
