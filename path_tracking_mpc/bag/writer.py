"""rosbag2 (Jazzy, bag format version 9, ``mcap`` storage) writer without rosbag2.

Layout, as ``ros2 bag record -s mcap -o <bag_dir>`` produces it::

    <bag_dir>/<basename(bag_dir)>_0.mcap
    <bag_dir>/metadata.yaml

MCAP file (what ``rosbag2_storage_mcap`` writes):

* header profile ``ros2``; library ``path_tracking_mpc.bag/<version> (mcap-python/<v>)``;
* one Schema per message type: name ``pkg/msg/Type``, encoding ``ros2msg``, data = the full
  ``.msg`` text with dependencies (:mod:`path_tracking_mpc.bag.schema`);
* one Channel per topic: message encoding ``cdr``, metadata ``{"offered_qos_profiles": <YAML
  string of the profile sequence>, "topic_type_hash": <RIHS01 hash or "">}``;
* Messages with log time = receive time, publish time = send time, per-channel sequence numbers
  starting at 1; chunked (``chunk_size`` bytes) and chunk-compressed with zstd or lz4 (MCAP-internal
  compression is what the mcap plugin does - ``compression_format``/``compression_mode`` of the bag
  stay empty, rosbag2's file/message compression is not used);
* a Metadata record ``rosbag2`` with ``serialized_metadata`` (the BagMetadata YAML, as the plugin's
  ``update_metadata`` writes on close, so rosbag2 can rebuild metadata from the MCAP alone);
* summary section: repeated schemas and channels, Statistics, chunk/metadata indexes, summary
  offsets, CRCs (all from the ``mcap`` package's Writer): each chunk's uncompressed CRC, the summary
  CRC in the Footer and the data section CRC in DataEnd (what :mod:`.mcapfile` checks on read).

``metadata.yaml`` (``rosbag2_bagfile_information``): version 9, storage_identifier ``mcap``, duration
/ starting_time of log times, message_count, ``topics_with_message_count`` (topic_metadata: name,
type, serialization_format ``cdr``, offered_qos_profiles as a YAML sequence (v9), type_description
_hash), compression_format/mode ``""``, relative_file_paths, files, custom_data, ros_distro
``jazzy``.  See :mod:`path_tracking_mpc.bag.qos` for the QoS mapping.

Robustness: every completed chunk is flushed to the OS right away, and a chunk is completed
early once its first message is ``max_cache_duration`` wall seconds old (default 1 s, like
rosbag2's cache, which a SIGKILL costs at most), by the next :meth:`BagWriter.write` or
:meth:`BagWriter.flush_if_due`; ``metadata.yaml`` is written (atomically, tmp + rename) when the
bag is opened, each time a topic is added, and on close. ``close()`` is idempotent, never raises
(errors are logged), always finishes the MCAP summary when possible and is also registered with
``atexit``.  If the process is killed hard, the MCAP lacks its summary; ``BagReader`` then scans
the file linearly and recovers every complete chunk.

A write error (``OSError``: a full disk, an I/O error) is raised once and ends the bag: the writer
is :attr:`~BagWriter.failed` from then on, writes nothing more (no summary: a partly written record
would sit in the middle of the file) and ``close()`` only closes the file, which is then a cut MCAP
that :mod:`.recover` rebuilds. ``fail_after_bytes`` (tests and ``ptmpc faults`` only) makes the
MCAP file run out of space after that many bytes, as a full disk does.
"""

from __future__ import annotations

import atexit
import errno
import io
import logging
import os
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from mcap.writer import CompressionType, Writer
from mcap.writer import __version__ as _MCAP_VERSION

from ..file_guard import write_text_atomic
from .qos import normalize_qos_list, qos_list_yaml
from .schema import message_definition, normalize_type, type_description_hash
from .yamlfmt import dump_yaml

__all__ = ["BAG_VERSION", "ROS_DISTRO", "BagWriter", "write_metadata_yaml"]

_LOG = logging.getLogger(__name__)

BAG_VERSION = 9
ROS_DISTRO = "jazzy"
LIBRARY = f"path_tracking_mpc.bag/0.1.0 (mcap-python/{_MCAP_VERSION})"

_COMPRESSION = {
    "zstd": CompressionType.ZSTD,
    "lz4": CompressionType.LZ4,
    "none": CompressionType.NONE,
    "": CompressionType.NONE,
}


def write_metadata_yaml(bag_dir: str | os.PathLike, info: dict[str, Any]) -> Path:
    """Atomically write ``{"rosbag2_bagfile_information": info}`` to ``bag_dir/metadata.yaml``."""
    path = Path(bag_dir) / "metadata.yaml"
    write_text_atomic(path, dump_yaml({"rosbag2_bagfile_information": info}))
    return path


#: rosbag2's default cache bound, in wall seconds: a chunk older than this is written out
MAX_CACHE_DURATION = 1.0


class _FullDisk(io.FileIO):
    """A file with room for ``room`` bytes: the write past them fails with ENOSPC, like a full disk
    (what ``fail_after_bytes`` injects; tests and ``ptmpc faults`` only)."""

    def __init__(self, path: Path, room: int):
        super().__init__(path, "wb")
        self.room = int(room)

    def write(self, data) -> int:
        n = min(len(data), self.room)
        if n == 0 and len(data):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        written = super().write(memoryview(data)[:n])
        self.room -= written
        return written


def _ros_type_of(message: Any) -> str:
    cls = type(message)
    pkg = cls.__module__.split(".")[0]
    return f"{pkg}/msg/{cls.__name__}"


class _Topic:
    __slots__ = ("channel_id", "count", "hash", "name", "qos", "seq", "type")

    def __init__(self, name: str, msg_type: str, qos: list[dict], type_hash: str, channel_id: int):
        self.name = name
        self.type = msg_type
        self.qos = qos
        self.hash = type_hash
        self.channel_id = channel_id
        self.count = 0
        self.seq = 0


class BagWriter:
    """Write a rosbag2 MCAP bag directory.

    ``BagWriter(bag_dir, compression="zstd", chunk_size=1 MiB, max_cache_duration=1 s)``;
    ``add_topic(name, type, qos)``, ``write(topic, data_or_msg, log_time_ns, publish_time_ns=None)``,
    ``flush_if_due()``, ``close()``.  Thread-safe.  ``bag_dir`` must not exist or be an empty
    directory (like rosbag2). ``max_cache_duration`` 0 (or None) turns the time bound off;
    ``clock`` (monotonic seconds) is what the bound is measured on.
    """

    def __init__(
        self,
        bag_dir: str | os.PathLike,
        compression: str | None = "zstd",
        chunk_size: int = 1024 * 1024,
        *,
        custom_data: dict[str, str] | None = None,
        ros_distro: str = ROS_DISTRO,
        max_cache_duration: float | None = MAX_CACHE_DURATION,
        clock: Callable[[], float] = time.monotonic,
        fail_after_bytes: int | None = None,
    ):
        comp = (compression or "none").lower()
        if comp not in _COMPRESSION:
            raise ValueError(f"compression must be 'zstd', 'lz4' or 'none', not {compression!r}")
        if int(chunk_size) <= 0:
            raise ValueError("chunk_size must be positive")
        if max_cache_duration is not None and not max_cache_duration >= 0:
            raise ValueError("max_cache_duration must be >= 0 seconds (0: no time bound)")
        self.path = Path(bag_dir)
        if self.path.exists() and (not self.path.is_dir() or any(self.path.iterdir())):
            raise FileExistsError(f"bag output {self.path} exists and is not an empty directory")
        self.path.mkdir(parents=True, exist_ok=True)
        self.file_name = f"{self.path.resolve().name}_0.mcap"
        self.mcap_path = self.path / self.file_name
        self.compression = comp
        self.custom_data = dict(custom_data or {})
        self.ros_distro = ros_distro
        self._lock = threading.RLock()
        self._topics: dict[str, _Topic] = {}
        self._schemas: dict[str, int] = {}
        self._count = 0
        self._t_min: int | None = None
        self._t_max: int | None = None
        self._closed = False
        self._flushed_pos = 0
        self.max_cache_duration = float(max_cache_duration or 0.0)
        self._clock = clock
        self._chunk_opened: float | None = None   # clock() at the open chunk's first message
        #: the write error that ended the bag (None while it is healthy)
        self.failed: OSError | None = None
        if fail_after_bytes is not None:
            self._file = io.BufferedWriter(_FullDisk(self.mcap_path, fail_after_bytes))
        else:
            self._file = open(self.mcap_path, "wb")  # noqa: SIM115 - closed in close()
        try:
            self._mcap = Writer(self._file, chunk_size=int(chunk_size),
                                compression=_COMPRESSION[comp], enable_data_crcs=True)
            self._mcap.start(profile="ros2", library=LIBRARY)
            self._file.flush()
        except BaseException:
            self._file.close()
            raise
        atexit.register(self.close)
        self._write_metadata_yaml()

    # ------------------------------------------------------------------ topics
    def add_topic(
        self,
        name: str,
        msg_type: str,
        qos: Any = None,
        *,
        type_hash: str | None = None,
        msgdef: str | None = None,
    ) -> None:
        """Register ``name`` with type ``pkg/msg/Type`` and offered QoS.

        ``qos``: a dict (rosbag2 keys, see :mod:`.qos`), an ``rclpy.qos.QoSProfile``, a list of
        them (one per publisher), or None (default profile).  Re-adding an existing topic with the
        same type is a no-op; a different type raises ``ValueError``.
        """
        pkg, ns, tname = normalize_type(msg_type)
        msg_type = f"{pkg}/{ns}/{tname}"
        profiles = normalize_qos_list(qos)
        with self._lock:
            self._check_open()
            known = self._topics.get(name)
            if known is not None:
                if known.type != msg_type:
                    raise ValueError(f"topic {name} already added with type {known.type}")
                return
            if type_hash is None:
                type_hash = type_description_hash(msg_type)
            schema_id = self._schemas.get(msg_type)
            if schema_id is None:
                text = msgdef if msgdef is not None else message_definition(msg_type)
                schema_id = self._mcap.register_schema(
                    name=msg_type, encoding="ros2msg", data=text.encode("utf-8"))
                self._schemas[msg_type] = schema_id
            channel_id = self._mcap.register_channel(
                topic=name,
                message_encoding="cdr",
                schema_id=schema_id,
                metadata={"offered_qos_profiles": qos_list_yaml(profiles),
                          "topic_type_hash": type_hash or ""},
            )
            self._topics[name] = _Topic(name, msg_type, profiles, type_hash or "", channel_id)
            self._write_metadata_yaml()

    def has_topic(self, name: str) -> bool:
        return name in self._topics

    @property
    def topics(self) -> dict[str, str]:
        """Topic name -> type."""
        return {t.name: t.type for t in self._topics.values()}

    @property
    def message_count(self) -> int:
        return self._count

    @property
    def closed(self) -> bool:
        return self._closed

    # ------------------------------------------------------------------ writing
    def write(self, topic: str, data: Any, log_time_ns: int, publish_time_ns: int | None = None,
              ) -> None:
        """Append one message: ``data`` is CDR bytes or an rclpy message object.

        Writing a message object to an unknown topic adds the topic with default QoS; raw bytes
        need a prior :meth:`add_topic`.
        """
        if isinstance(data, (bytes, bytearray, memoryview)):
            payload = bytes(data)
            msg_type = None
        else:
            # ROS on use: bags and their analysis load this module without rclpy
            from rclpy.serialization import serialize_message

            msg_type = _ros_type_of(data)
            payload = serialize_message(data)
        log_time_ns = int(log_time_ns)
        publish_time_ns = log_time_ns if publish_time_ns is None else int(publish_time_ns)
        if log_time_ns < 0 or publish_time_ns < 0:
            raise ValueError("timestamps must be non-negative nanoseconds")
        with self._lock:
            self._check_open()
            info = self._topics.get(topic)
            if info is None:
                if msg_type is None:
                    raise KeyError(f"unknown topic {topic!r}: call add_topic() first")
                self.add_topic(topic, msg_type)
                info = self._topics[topic]
            elif msg_type is not None and msg_type != info.type:
                raise TypeError(f"{msg_type} message written to {topic} of type {info.type}")
            try:
                self._mcap.add_message(channel_id=info.channel_id, log_time=log_time_ns,
                                       data=payload, publish_time=publish_time_ns,
                                       sequence=info.seq + 1)
                info.seq += 1
                info.count += 1
                if self._chunk_opened is None:
                    self._chunk_opened = self._clock()
                pos = self._file.tell()
                if pos != self._flushed_pos:  # a chunk was completed: push it to the OS so it
                    self._file.flush()        # survives a SIGKILL of this process
                    self._flushed_pos = pos
                    self._chunk_opened = None
                else:
                    self._flush_if_due()
            except OSError as exc:
                self._fail(exc)
                raise
            self._count += 1
            self._t_min = log_time_ns if self._t_min is None else min(self._t_min, log_time_ns)
            self._t_max = log_time_ns if self._t_max is None else max(self._t_max, log_time_ns)

    def flush_if_due(self) -> bool:
        """Write the open chunk out if its first message is ``max_cache_duration`` old (a writer
        whose messages stopped coming calls this from a timer); whether it did. Raises the
        ``OSError`` of a failed write (the bag is :attr:`failed` then)."""
        with self._lock:
            if self._closed or self.failed is not None:
                return False
            try:
                return self._flush_if_due()
            except OSError as exc:
                self._fail(exc)
                raise

    def _flush_if_due(self) -> bool:
        if not self.max_cache_duration or self._chunk_opened is None:
            return False
        if self._clock() - self._chunk_opened < self.max_cache_duration:
            return False
        self._mcap.flush()  # completes the chunk (with its message indexes), flushes the file
        self._flushed_pos = self._file.tell()
        self._chunk_opened = None
        return True

    def _fail(self, exc: OSError) -> None:
        if self.failed is None:
            self.failed = exc
            _LOG.error("bag %s: write failed (%s); the bag ends here, recoverable with "
                       "`ptmpc bag recover`", self.path, exc.strerror or exc)

    # ------------------------------------------------------------------ metadata
    def metadata(self) -> dict[str, Any]:
        """The ``rosbag2_bagfile_information`` mapping for the current state."""
        start = self._t_min or 0
        duration = (self._t_max - self._t_min) if self._count else 0
        return {
            "version": BAG_VERSION,
            "storage_identifier": "mcap",
            "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": self._count,
            "topics_with_message_count": [
                {
                    "topic_metadata": {
                        "name": t.name,
                        "type": t.type,
                        "serialization_format": "cdr",
                        "offered_qos_profiles": [dict(q) for q in t.qos],
                        "type_description_hash": t.hash,
                    },
                    "message_count": t.count,
                }
                for t in self._topics.values()
            ],
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [self.file_name],
            "files": [
                {
                    "path": self.file_name,
                    "starting_time": {"nanoseconds_since_epoch": start},
                    "duration": {"nanoseconds": duration},
                    "message_count": self._count,
                }
            ],
            "custom_data": dict(self.custom_data) or None,
            "ros_distro": self.ros_distro,
        }

    def _write_metadata_yaml(self) -> None:
        write_metadata_yaml(self.path, self.metadata())

    # ------------------------------------------------------------------ closing
    def _check_open(self) -> None:
        if self._closed:
            raise ValueError(f"bag {self.path} is closed")
        if self.failed is not None:
            raise OSError(self.failed.errno, f"bag {self.path} failed earlier: "
                          f"{self.failed.strerror or self.failed}")

    def close(self) -> None:
        """Finish the MCAP (summary, statistics, indexes) and write metadata.yaml.

        Idempotent; never raises, so it is safe in ``finally``/signal paths.
        """
        with self._lock:
            if self._closed:
                return
            self._closed = True
            atexit.unregister(self.close)
            if self.failed is not None:
                self._close_failed()
                return
            meta = self.metadata()
            try:
                self._mcap.add_metadata(
                    "rosbag2", {"serialized_metadata": dump_yaml(meta).rstrip("\n")})
            except Exception:  # noqa: BLE001
                _LOG.exception("bag %s: writing the rosbag2 metadata record failed", self.path)
            try:
                self._mcap.finish()
            except Exception as exc:  # noqa: BLE001
                if isinstance(exc, OSError):
                    self.failed = self.failed or exc
                _LOG.exception("bag %s: finishing the MCAP failed; readers will scan", self.path)
            try:
                self._file.flush()
                os.fsync(self._file.fileno())
            except OSError as exc:
                self.failed = self.failed or exc
            except ValueError:
                pass
            finally:
                try:
                    self._file.close()
                except OSError:
                    _LOG.exception("bag %s: closing the MCAP file failed", self.path)
            try:
                write_metadata_yaml(self.path, meta)
            except Exception:  # noqa: BLE001
                _LOG.exception("bag %s: writing metadata.yaml failed", self.path)

    def _close_failed(self) -> None:
        """After a write error: close the file, writing nothing more (what the OS took ends in the
        cut record; :mod:`.recover` keeps every complete chunk before it)."""
        try:
            self._file.close()  # its flush fails again on a full disk; the descriptor closes anyway
        except OSError:
            pass
        try:
            write_metadata_yaml(self.path, self.metadata())
        except OSError as exc:
            _LOG.error("bag %s: writing metadata.yaml failed: %s", self.path, exc.strerror or exc)

    def __enter__(self) -> BagWriter:  # noqa: PYI034
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
