"""Replay a rosbag2 MCAP bag on DDS (a small ``ros2 bag play --clock``).

``replay(bag_dir, rate=1.0, topics=None, loop=False, clock=True, node=None)`` republishes the
recorded CDR bytes untouched (``Publisher.publish(bytes)``) on their recorded topics and types.
The recorded names are published relative (``/vehicle/odometry`` as ``vehicle/odometry``; but
``/clock``, ``/diagnostics``, ``/parameter_events`` absolute:
:func:`~path_tracking_mpc.ros.interface.relative`), so a bag of the root namespace replays as
recorded and ``--ros-args -r __ns:=/car3`` (or a remap) moves it like any node's topics.

* QoS: from the recorded ``offered_qos_profiles`` (first profile), like rosbag2's
  ``adapt_offer_to_recorded_offers``: same reliability and durability (so a latched
  transient_local topic is replayed transient_local), keep_last with the recorded depth (10 if
  unknown), finite deadline/lifespan/liveliness copied.  No recorded profile -> reliable/volatile.
* Timing: message *i* is published at ``start + (log_time_i - log_time_0) / rate`` on the monotonic
  clock, in log-time order.
* ``/clock`` (``rosgraph_msgs/msg/Clock``, QoS best_effort keep_last 1 like rclcpp's ClockQoS): the
  bag time (log time) is published right before every message and at ``clock_hz`` while waiting, so
  ``use_sim_time`` nodes follow the recording.  If the bag itself contains a replayed ``/clock`` topic
  it is republished as recorded and no clock is generated.  With ``loop`` the clock jumps back at
  each pass, as with ``ros2 bag play --loop``.
* ``wait_subscribers``: wait up to that many seconds until every publisher has a subscriber before
  starting (volatile messages published before discovery completes are lost otherwise).

* Verified first: :func:`main` checks the whole bag (:func:`~path_tracking_mpc.bag.verify.checked_bags`)
  before DDS starts; a damaged bag (a chunk failing its CRC, a cut file) is refused with exit code
  2 naming the file, chunk and byte offset, unless ``--force`` (the damaged chunks are skipped,
  stderr says what is dropped). A bag (or topic selection) without a message is refused: exit 2.

CLI: ``python -m path_tracking_mpc.nodes.replay BAG [--rate R] [--topics T ...] [--loop]
[--no-clock] [--delay S] [--wait-subscribers S] [--force]``; installed as the executable ``replay``
(``ros2 run path_tracking_mpc replay BAG``; ``ptmpc replay`` calls :func:`main` too). Ctrl-C ends
it with exit code 0.
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from collections.abc import Iterable, Sequence
from typing import Any

import rclpy
from rclpy.duration import Duration
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rclpy.utilities import remove_ros_args
from rosgraph_msgs.msg import Clock

from ..bag.errors import NoMessagesError
from ..bag.qos import qos_to_profile
from ..bag.reader import BagReader
from ..bag.verify import checked_bags
from ..ros.interface import relative

__all__ = ["main", "replay"]


def _sleep_until(target: float, tick: Any, clock_period: float) -> None:
    while True:
        now = time.monotonic()
        if now >= target:
            return
        time.sleep(min(target - now, clock_period))
        tick()


def replay(
    bag_dir: str,
    rate: float = 1.0,
    topics: Iterable[str] | None = None,
    loop: bool = False,
    clock: bool = True,
    node: Any = None,
    *,
    delay: float = 0.0,
    wait_subscribers: float = 0.0,
    clock_hz: float = 40.0,
    max_loops: int | None = None,
) -> int:
    """Publish the bag; returns the number of messages published (blocks until done).

    ``node``: an rclpy node to create publishers on (else a temporary ``bag_replay`` node; rclpy
    is initialised and shut down here if it was not already).  ``max_loops`` bounds ``loop``.
    """

    if not rate > 0:
        raise ValueError("rate must be > 0")
    reader = BagReader(bag_dir)
    infos = reader.topics()
    selected = set(infos) if topics is None else {t for t in topics if t in infos}
    if topics is not None and not selected:
        raise ValueError(f"none of {list(topics)} is in the bag (topics: {sorted(infos)})")
    if not any(infos[t].count for t in selected):
        raise NoMessagesError(f"{bag_dir}: no message to replay"
                              + (f" on {sorted(selected)}" if topics is not None else " (the bag is empty)"))

    own_init = node is None and not rclpy.ok()
    if own_init:
        rclpy.init()
    own_node = node is None
    if own_node:
        node = rclpy.create_node("bag_replay")
    publishers: dict[str, Any] = {}
    count = 0
    try:
        for name in sorted(selected):
            info = infos[name]
            cls = reader.message_class(info.type)
            publishers[name] = node.create_publisher(cls, relative(name), qos_to_profile(info.qos))
        clock_pub = None
        if clock and "/clock" not in selected:
            clock_qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                                   reliability=ReliabilityPolicy.BEST_EFFORT,
                                   durability=DurabilityPolicy.VOLATILE)
            clock_pub = node.create_publisher(Clock, "/clock", clock_qos)

        if wait_subscribers > 0:
            deadline = time.monotonic() + wait_subscribers
            while time.monotonic() < deadline and not all(
                    p.get_subscription_count() > 0 for p in publishers.values()):
                time.sleep(0.05)
        if delay > 0:
            time.sleep(delay)

        period = 1.0 / clock_hz if clock_hz > 0 else 0.1
        state: dict[str, Any] = {"t0_bag": None, "t0_wall": 0.0, "next": 0, "last": -1}

        def publish_clock(stamp_ns: int) -> None:
            # monotonic within a pass, never ahead of the next message's log time
            stamp_ns = min(stamp_ns, state["next"])
            if clock_pub is None or stamp_ns <= state["last"]:
                return
            state["last"] = stamp_ns
            msg = Clock()
            msg.clock.sec, msg.clock.nanosec = divmod(max(0, stamp_ns), 1_000_000_000)
            clock_pub.publish(msg)

        def tick() -> None:
            if state["t0_bag"] is not None:
                elapsed = time.monotonic() - state["t0_wall"]
                publish_clock(int(state["t0_bag"] + elapsed * rate * 1e9))

        passes = 0
        while True:
            state["t0_bag"], state["last"] = None, -1
            for raw in reader.raw_messages(selected):
                state["next"] = raw.log_time_ns
                if state["t0_bag"] is None:
                    state["t0_bag"], state["t0_wall"] = raw.log_time_ns, time.monotonic()
                target = state["t0_wall"] + (raw.log_time_ns - state["t0_bag"]) / 1e9 / rate
                _sleep_until(target, tick, period)
                publish_clock(raw.log_time_ns)
                publishers[raw.topic].publish(raw.data)
                count += 1
            passes += 1
            if not loop or (max_loops is not None and passes >= max_loops):
                break
    finally:

        for pub in publishers.values():
            try:
                # the last messages reach every reader before the writer goes (a reliable writer
                # that is destroyed first takes its unacknowledged samples with it: seen as the
                # bag's last 4 conditions missing from a replay into a classifier)
                pub.wait_for_all_acked(Duration(seconds=2.0))
                node.destroy_publisher(pub)
            except Exception:  # noqa: BLE001, S110 - context may already be shut down
                pass
        if own_node:
            node.destroy_node()
        if own_init:
            rclpy.try_shutdown()
    return count


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="ptmpc replay", description="Replay a rosbag2 MCAP bag.")
    p.add_argument("bag", help="bag directory (or .mcap file)")
    p.add_argument("--rate", "-r", type=float, default=1.0, help="playback rate factor")
    p.add_argument("--topics", nargs="+", default=None, help="only these topics")
    p.add_argument("--loop", "-l", action="store_true", help="replay until interrupted")
    p.add_argument("--no-clock", dest="clock", action="store_false", help="do not publish /clock")
    p.add_argument("--clock-hz", type=float, default=40.0, help="/clock rate while waiting")
    p.add_argument("--delay", type=float, default=0.0, help="seconds to wait before playing")
    p.add_argument("--wait-subscribers", type=float, default=2.0,
                   help="wait up to S seconds for subscribers on every topic")
    p.add_argument("--force", action="store_true",
                   help="replay a damaged bag anyway, skipping the chunks that fail their CRC (stderr says "
                        "what is dropped); without it a damaged bag is refused with exit code 2")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """``replay BAG ...`` (``ros2 run path_tracking_mpc replay``, ``ptmpc replay``): 0 when the bag
    was replayed or Ctrl-C (SIGINT) ended it - the way to stop ``--loop``, as with ``ros2 bag
    play`` -, 143 on SIGTERM, 2 on a bad or damaged bag."""
    argv = list(sys.argv[1:] if argv is None else argv)
    terminated = []

    def on_term(_signum: int, _frame: Any) -> None:
        terminated.append(True)
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGTERM, on_term)
    try:
        args = _parser().parse_args(remove_ros_args(["replay", *argv])[1:])
        try:  # the whole bag checked before DDS starts: a damaged one is refused, never republished
            reading = checked_bags([args.bag], args.force, "replay")
        except (OSError, ValueError) as exc:
            print(f"replay: {exc}", file=sys.stderr)
            return 2
        rclpy.init(args=["replay", *argv], signal_handler_options=SignalHandlerOptions.NO)
        try:
            with reading:
                n = replay(args.bag, rate=args.rate, topics=args.topics, loop=args.loop,
                           clock=args.clock, delay=args.delay, wait_subscribers=args.wait_subscribers,
                           clock_hz=args.clock_hz)
            print(f"replayed {n} messages from {args.bag}", flush=True)
            return 0
        except (OSError, ValueError) as exc:
            print(f"replay: {exc}", file=sys.stderr)
            return 2
        finally:
            rclpy.try_shutdown()
    except KeyboardInterrupt:
        print(f"replay: stopped ({'SIGTERM' if terminated else 'Ctrl-C'})", file=sys.stderr, flush=True)
        return 143 if terminated else 0
    finally:
        signal.signal(signal.SIGTERM, old)


if __name__ == "__main__":
    sys.exit(main())
