"""``bag_recorder``: record ROS 2 topics into a rosbag2 (Jazzy, MCAP) bag with our own writer.

Usage::

    bag_recorder --ros-args -p output_dir:=runs/bag1 \\
        -p "topics:=['/odom:nav_msgs/msg/Odometry', 'vehicle/imu']"

(The quotes are needed: inside a YAML flow list ``/a:pkg/msg/T`` must be a quoted string.)

Parameters (all declared with descriptors):

* ``output_dir`` (string): bag directory; default ``rosbag2_<YYYY_MM_DD-HH_MM_SS>``.  If it already
  exists and is not empty, a warning is logged and ``<output_dir>.1`` (``.2`` ...) is used instead.
* ``topics`` (string array): ``"name:pkg/msg/Type"`` or just ``"name"`` (type discovered).  A
  relative name is resolved like any subscription of the node (its namespace and remaps, as
  ``ros2 bag record`` does): ``vehicle/imu`` is recorded as ``/vehicle/imu``, or ``/car1/vehicle/imu``
  with ``-r __ns:=/car1``; the bag holds the resolved names.  Empty: record every (non-hidden) topic
  seen by ``get_topic_names_and_types()``.
* ``discovery_period`` (double, 0.5 s): how often the graph is polled for new topics/publishers.
* ``compression`` (``zstd`` | ``lz4`` | ``none``), ``chunk_size`` (bytes), ``queue_depth`` (int,
  subscription history depth, large so a slow Python callback does not lose reliable samples),
  ``include_hidden`` (bool).
* ``max_cache_duration`` (double, 1.0 s): a chunk is written out once its first message is this
  old (0: only when full).  ``fault_write_error_after_bytes`` (int, 0 = off): fault tests only.

Behaviour (mirrors ``ros2 bag record``):

* A topic is subscribed once it has at least one publisher, with ``raw=True`` so the CDR bytes are
  stored untouched.  The requested QoS is adapted to the offers (``get_publishers_info_by_topic``)
  like ``Rosbag2QoS::adapt_request_to_offers``: reliable if all publishers are reliable, else
  best effort; transient_local if all publishers are transient_local (so a latched message is
  received), else volatile.  The publishers' offered profiles go into the bag (metadata.yaml and
  MCAP channel metadata).  Publishers appearing later do not change the subscription.
* Log time (MCAP ``log_time``, rosbag2 ``recv_timestamp``) = receive time on the node clock, i.e. sim
  time with ``use_sim_time:=true``.  While a sim clock still reads 0 (no ``/clock`` yet) we use the
  message's ``header.stamp`` if its first field is a ``std_msgs/Header`` with a non-zero stamp,
  else sim time 0 (with ``use_sim_time``) or wall time (without).
  Publish time = the DDS source timestamp from the message info (falls back to the log time).
* /diagnostics at 1 Hz: the message and topic counts; ERROR for topics it cannot record and write
  errors.
* Chunks go to disk when full (``chunk_size``) or when their first message is
  ``max_cache_duration`` wall seconds old (default 1 s; a steady timer checks it when messages
  stop), so a SIGKILL loses at most that.
* SIGINT and SIGTERM (our handlers, rclpy's are disabled) stop spinning, drain already received
  messages, close the bag (summary + metadata.yaml), then exit 0; so does the launcher's death
  (its pid in ``PTMPC_PARENT_PID``: :func:`~path_tracking_mpc.ros.node.parent_watch`).  Bad topic
  specs, unknown types and type mismatches are logged and skipped; the node keeps running.
* A write error (``OSError``: disk full, I/O error) stops the recording at once: the bag is closed
  as far as it got (recoverable with ``ptmpc bag recover``), the last log line is
  ``recording stopped: write failed: <reason>`` and the exit code
  :data:`~path_tracking_mpc.ros.interface.RECORDER_WRITE_FAILED_EXIT`, so the launcher ends the
  run naming it.  ``fault_write_error_after_bytes`` (fault tests only) makes the MCAP file run out
  of space after that many bytes.
"""

from __future__ import annotations

import signal
import struct
import sys
import time
from datetime import datetime
from pathlib import Path
from typing import Any

import rclpy
from rcl_interfaces.msg import ParameterDescriptor, ParameterType
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rclpy.topic_or_service_is_hidden import topic_or_service_is_hidden

from ..bag.reader import get_message_class
from ..bag.schema import normalize_type
from ..bag.writer import MAX_CACHE_DURATION, BagWriter
from ..ros import interface as iface
from ..ros.diagnostics import NodeDiagnostics
from ..ros.node import (PDEATHSIG_REPARENT_S, Once, exit_after_timeout, guard_launcher,
                        make_executor, parent_watch, start_reaper, steady_clock)

__all__ = ["BagRecorder", "main", "parse_topic_spec", "unique_output_dir"]


def parse_topic_spec(spec: str) -> tuple[str, str | None]:
    """``"/a:pkg/msg/T"`` / ``"/a pkg/msg/T"`` / ``"/a"`` -> (name, type or None); a relative name
    stays relative (the node resolves it)."""
    spec = spec.strip()
    if not spec:
        raise ValueError("empty topic spec")
    if ":" in spec:
        name, _, msg_type = spec.partition(":")
    else:
        name, _, msg_type = spec.partition(" ")
    name, msg_type = name.strip(), msg_type.strip()
    if not name:
        raise ValueError(f"no topic name in {spec!r}")
    if msg_type:
        pkg, ns, tname = normalize_type(msg_type)
        msg_type = f"{pkg}/{ns}/{tname}"
    return name, msg_type or None


def unique_output_dir(path: Path) -> Path:
    if not path.exists() or (path.is_dir() and not any(path.iterdir())):
        return path
    i = 1
    while True:
        candidate = path.with_name(f"{path.name}.{i}")
        if not candidate.exists():
            return candidate
        i += 1


def _header_stamp_ns(cdr: bytes) -> int:
    """``header.stamp`` of a CDR message whose first field is std_msgs/Header (0 if unknown)."""
    if len(cdr) < 12:
        return 0
    endian = "<" if cdr[1] & 1 else ">"
    sec, nsec = struct.unpack_from(endian + "iI", cdr, 4)
    return max(0, sec * 1_000_000_000 + nsec)


class BagRecorder(Node):
    """Records topics to a rosbag2 MCAP bag; call :meth:`close` when done."""

    def __init__(self, **kwargs: Any):
        super().__init__("bag_recorder", **kwargs)

        def desc(text: str, ptype: int) -> ParameterDescriptor:
            return ParameterDescriptor(description=text, type=ptype)

        self.declare_parameter("output_dir", "", desc(
            "bag directory (default rosbag2_<timestamp>)", ParameterType.PARAMETER_STRING))
        self.declare_parameter("topics", Parameter.Type.STRING_ARRAY, desc(
            "'name:pkg/msg/Type' or 'name'; empty = all topics", ParameterType.PARAMETER_STRING_ARRAY))
        self.declare_parameter("discovery_period", 0.5, desc(
            "graph polling period [s]", ParameterType.PARAMETER_DOUBLE))
        self.declare_parameter("compression", "zstd", desc(
            "MCAP chunk compression: zstd, lz4 or none", ParameterType.PARAMETER_STRING))
        self.declare_parameter("chunk_size", 1024 * 1024, desc(
            "MCAP chunk size [bytes]", ParameterType.PARAMETER_INTEGER))
        self.declare_parameter("queue_depth", 1000, desc(
            "subscription history depth", ParameterType.PARAMETER_INTEGER))
        self.declare_parameter("include_hidden", False, desc(
            "also record hidden topics when recording all", ParameterType.PARAMETER_BOOL))
        self.declare_parameter("max_cache_duration", MAX_CACHE_DURATION, desc(
            "write a chunk out once its first message is this many wall seconds old (0: only when "
            "full); a SIGKILL loses at most this", ParameterType.PARAMETER_DOUBLE))
        self.declare_parameter("fault_write_error_after_bytes", 0, desc(
            "fault test: the bag file runs out of space (ENOSPC) after this many bytes; 0: off",
            ParameterType.PARAMETER_INTEGER))

        try:
            specs = list(self.get_parameter("topics").value or [])
        except Exception:  # noqa: BLE001 - uninitialised (e.g. topics:=[])
            specs = []
        self._wanted: dict[str, str | None] = {}
        for spec in specs:
            try:
                name, msg_type = parse_topic_spec(str(spec))
                name = self.resolve_topic_name(name)  # the namespace and remaps, like a subscription
            except (ValueError, RuntimeError) as exc:  # RuntimeError: rcl's RCLError (an invalid name)
                self.get_logger().error(f"ignoring bad topic spec {spec!r}: {exc}")
                continue
            self._wanted[name] = msg_type
        self._record_all = not specs
        if specs and not self._wanted:
            self.get_logger().error("no valid topic in 'topics'; nothing will be recorded")

        out = str(self.get_parameter("output_dir").value or "").strip()
        if not out:
            out = datetime.now().strftime("rosbag2_%Y_%m_%d-%H_%M_%S")
        requested = Path(out).expanduser()
        path = unique_output_dir(requested)
        if path != requested:
            self.get_logger().warning(f"{requested} exists and is not empty; recording to {path}")
        compression = str(self.get_parameter("compression").value or "zstd")
        chunk_size = int(self.get_parameter("chunk_size").value)
        cache_s = float(self.get_parameter("max_cache_duration").value)
        room = int(self.get_parameter("fault_write_error_after_bytes").value)
        fault = {"fail_after_bytes": room} if room > 0 else {}
        if fault:
            self.get_logger().warning(f"fault test: the bag runs out of space after {room} bytes")
        try:
            self.writer = BagWriter(path, compression=compression, chunk_size=chunk_size,
                                    max_cache_duration=cache_s, **fault)
        except ValueError as exc:
            self.get_logger().error(f"{exc}; using zstd / 1 MiB chunks / {MAX_CACHE_DURATION:g} s")
            self.writer = BagWriter(path, **fault)
        self.bag_path = path
        self._depth = max(1, int(self.get_parameter("queue_depth").value))
        self._include_hidden = bool(self.get_parameter("include_hidden").value)
        self._subs: dict[str, Any] = {}
        self._failed: set[str] = set()
        self._has_header: dict[str, bool] = {}
        self._errors = 0
        #: the write error that stopped the recording (main() ends the process on it)
        self.write_failure: OSError | None = None
        if self.writer.max_cache_duration > 0:
            # messages that stop coming must not hold a chunk in memory past the bound either
            self._flush_timer = self.create_timer(max(0.05, self.writer.max_cache_duration / 4),
                                                  self._flush_due, clock=steady_clock())

        period = float(self.get_parameter("discovery_period").value)
        # Steady clock: with use_sim_time a sim-time timer would wait for /clock, which the
        # plant only publishes once everybody (the recorder too) is subscribed.
        self._timer = self.create_timer(period if period > 0 else 0.5, self._discover,
                                        clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.diagnostics = NodeDiagnostics(self, self._summary)
        what = "all topics" if self._record_all else ", ".join(sorted(self._wanted))
        self.get_logger().info(f"recording {what} to {path}")
        self._discover()

    def _summary(self):
        if self._failed:
            self.diagnostics.error("cannot record " + ", ".join(sorted(self._failed)))
        return (f"recording {len(self._subs)} topics to {self.bag_path}",
                {"messages": self.writer.message_count, "topics": len(self._subs),
                 "write errors": self._errors})

    # ------------------------------------------------------------------ discovery
    def _discover(self) -> None:
        if self.writer.closed:
            return
        try:
            graph = dict(self.get_topic_names_and_types())
        except Exception as exc:  # noqa: BLE001
            self.get_logger().warning(f"graph query failed: {exc}")
            return
        if self._record_all:
            names = [n for n in graph if self._include_hidden or not topic_or_service_is_hidden(n)]
        else:
            names = list(self._wanted)
        for name in names:
            if name in self._subs or name in self._failed:
                continue
            try:
                self._try_subscribe(name, graph.get(name, []))
            except Exception as exc:  # noqa: BLE001
                self._failed.add(name)
                self.get_logger().error(f"cannot record {name}: {exc}")

    def _try_subscribe(self, name: str, graph_types: list[str]) -> None:
        infos = self.get_publishers_info_by_topic(name)
        if not infos:
            return  # wait for a publisher (its QoS decides ours)
        wanted_type = self._wanted.get(name)
        offered_types = sorted({i.topic_type for i in infos} | set(graph_types))
        if wanted_type is None:
            if len(offered_types) != 1:
                self.get_logger().error(f"{name} has several types {offered_types}; skipped")
                self._failed.add(name)
                return
            msg_type = offered_types[0]
        else:
            msg_type = wanted_type
            if msg_type not in offered_types:
                self.get_logger().error(
                    f"{name}: requested type {msg_type} but publishers offer {offered_types}; "
                    "skipped")
                self._failed.add(name)
                return
        cls = get_message_class(msg_type)
        offered = [i.qos_profile for i in infos]
        reliable = all(q.reliability == ReliabilityPolicy.RELIABLE for q in offered)
        latched = all(q.durability == DurabilityPolicy.TRANSIENT_LOCAL for q in offered)
        request = QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=self._depth,
            reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
            durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
        )
        hashes = {str(i.topic_type_hash) for i in infos if i.topic_type == msg_type}
        type_hash = hashes.pop() if len(hashes) == 1 else None
        if type_hash is not None and not type_hash.startswith("RIHS"):
            type_hash = None
        self.writer.add_topic(name, msg_type, offered, type_hash=type_hash)
        fields = list(cls.get_fields_and_field_types().values())
        self._has_header[name] = bool(fields) and fields[0] == "std_msgs/Header"

        # One argument: Jazzy's EventsExecutor fails ("null argument to internal routine") on a
        # callback that asks for the MessageInfo, so publish_time is the log time (see _on_message).
        def callback(data: bytes) -> None:
            self._on_message(name, data)

        self._subs[name] = self.create_subscription(cls, name, callback, request, raw=True)
        self.get_logger().info(
            f"subscribed {name} [{msg_type}] reliability="
            f"{'reliable' if reliable else 'best_effort'} "
            f"durability={'transient_local' if latched else 'volatile'}")

    # ------------------------------------------------------------------ messages
    def _log_time(self, name: str, data: bytes) -> int:
        now = self.get_clock().now().nanoseconds
        if now > 0:
            return now
        if self._has_header.get(name):
            stamp = _header_stamp_ns(data)
            if stamp > 0:
                return stamp
        # A sim clock that has not started yet: the message belongs to sim time 0, not to the
        # wall clock (which would put it decades after the run and wreck the bag's duration).
        return 0 if self._use_sim_time() else time.time_ns()

    def _use_sim_time(self) -> bool:
        try:
            return bool(self.get_parameter("use_sim_time").value)
        except Exception:  # noqa: BLE001 - parameter missing: a wall-clock recorder
            return False

    def _flush_due(self) -> None:
        if self.write_failure is not None:
            return
        try:
            self.writer.flush_if_due()
        except OSError as exc:
            self._write_failed(exc)

    def _write_failed(self, exc: OSError) -> None:
        """A write error: the recording stops (main() sees :attr:`write_failure`)."""
        if self.write_failure is None:
            self.write_failure = exc
            self.diagnostics.error(f"write failed: {exc.strerror or exc}")
            self.diagnostics.publish()

    def _on_message(self, name: str, data: bytes) -> None:
        if self.writer.closed or self.write_failure is not None:
            return
        try:
            # publish_time = log_time: both on the recorder's (sim) clock, so a bag's two times
            # never mix the sim clock with the publisher's wall-clock source timestamp
            self.writer.write(name, data, self._log_time(name, data))
        except OSError as exc:  # disk full, I/O error: the bag cannot go on
            self._write_failed(exc)
        except Exception as exc:  # noqa: BLE001
            self._errors += 1
            self.diagnostics.error("failed to write a message")
            if self._errors <= 10 or self._errors % 1000 == 0:
                self.get_logger().error(f"failed to write a message on {name}: {exc}")

    @property
    def message_count(self) -> int:
        return self.writer.message_count

    def close(self) -> None:
        """Close the bag (idempotent)."""
        if not self.writer.closed:
            self.writer.close()
            if self.write_failure is not None:
                self.get_logger().error(
                    f"closed {self.bag_path} where the write failed: {self.writer.message_count} "
                    f"messages taken; `ptmpc bag recover {self.bag_path}` keeps every complete chunk")
                return
            self.get_logger().info(
                f"closed {self.bag_path}: {self.writer.message_count} messages on "
                f"{len(self.writer.topics)} topics")


def main(args: list[str] | None = None) -> int:
    stop = {"flag": False, "signals": []}

    def handler(signum: int, _frame: Any) -> None:
        stop["flag"] = True
        stop["signals"].append(signum)

    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    node: BagRecorder | None = None
    executor = make_executor()
    rc = 0
    parent_gone = parent_watch()
    say_gone = Once(lambda: rclpy.logging.get_logger("bag_recorder").warning(
        "closing the bag: the launcher is gone"))

    def on_launcher_gone() -> None:
        # the drain and close below are bounded (2 s, one chunk); a hang is not, and no launcher
        # is left to SIGKILL us: these bounds and the reaper do, and `ptmpc bag recover` takes
        # an unclosed bag
        exit_after_timeout()   # the bound first: logging publishes on /rosout, which can block
        stop["flag"] = True
        say_gone()

    start_reaper()
    guard_launcher(parent_gone, on_launcher_gone)
    try:
        node = BagRecorder()
        executor.add_node(node)
        while not stop["flag"] and rclpy.ok() and node.write_failure is None:
            executor.spin_once(timeout_sec=0.1)
            if parent_gone():
                break
        # Drain what DDS already delivered (bounded so a flood cannot block shutdown).
        deadline = time.monotonic() + 2.0
        quiet_since = time.monotonic()
        while rclpy.ok() and time.monotonic() < deadline and time.monotonic() - quiet_since < 0.3 \
                and node.write_failure is None:
            before = node.message_count
            executor.spin_once(timeout_sec=0.05)
            if node.message_count != before:
                quiet_since = time.monotonic()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception as exc:  # noqa: BLE001
        print(f"bag_recorder: fatal error: {exc!r}", file=sys.stderr)
        rc = 1
    finally:
        if node is not None:
            node.close()
            # by the watch, or by the launcher's PR_SET_PDEATHSIG (ros.node.PDEATHSIG_REPARENT_S)
            sigterm = signal.SIGTERM in stop["signals"]
            if parent_gone(fresh=True, wait_s=PDEATHSIG_REPARENT_S if sigterm else 0.0):
                say_gone()
            if node.write_failure is not None:
                exc = node.write_failure
                # the launcher reads the reason from this line (the last one of the log)
                print(f"bag_recorder: {iface.RECORDER_WRITE_FAILED}{exc.strerror or exc}", file=sys.stderr,
                      flush=True)
                rc = iface.RECORDER_WRITE_FAILED_EXIT
            executor.remove_node(node)
            node.destroy_node()
        executor.shutdown()
        rclpy.try_shutdown()
        for s, h in old.items():
            signal.signal(s, h)
    return rc


if __name__ == "__main__":
    sys.exit(main(sys.argv))
