"""Read rosbag2 MCAP bag directories (ours, ``ros2 bag record -s mcap``, rosbags-written).

Two layers:

* :func:`read_raw` / :meth:`BagReader.raw_messages`: CDR bytes plus times, no rclpy needed (for the
  analysis path; decode with ``rosbags`` or ``rclpy`` as you like).
* :meth:`BagReader.messages`: ``(topic, msg_type, log_time_ns, message)`` deserialised with
  ``rclpy.serialization.deserialize_message``; the class comes from
  ``rosidl_runtime_py.utilities.get_message`` when available, otherwise from importing
  ``<pkg>.msg`` and taking ``<Type>`` (the PyPI wheels ship no rosidl_runtime_py).

The MCAP file(s) are the source of truth: files come from ``metadata.yaml``'s
``relative_file_paths`` (or the one ``*.mcap`` of a directory without metadata.yaml; several
``.mcap`` files without a metadata.yaml listing them, a listed file that is missing, or an
``.mcap`` the metadata does not list are refused: they may be two runs); topics, types, QoS
(channel metadata ``offered_qos_profiles``) and counts (Statistics record) come from the MCAP
summary.  Messages are returned in log-time order per file via the chunk index.  When a file has
no summary (writer killed before ``close()``), the file is scanned linearly and everything up to
the last complete record is returned in file order (recovery mode; ``BagReader.recovered`` is
True, the cut is in ``BagReader.problems``).

Verified on read (:mod:`.mcapfile`): every chunk's CRC, decompression and records, the summary
CRC; :meth:`BagReader.check` also the data section CRC and the counts. A damaged chunk raises
:class:`~.errors.BagCorruptError` naming the file, the chunk and its byte offset
(``on_corrupt="raise"``, the default) or is skipped and listed in ``BagReader.skipped``
(``on_corrupt="skip"``, or inside :func:`skipping_damaged_chunks`). :func:`check_bag` is the
whole check of a bag at once (what ``ptmpc analyze``/``compare``/``replay``/``identify`` run
before reading, and ``ptmpc bag recover`` to know what to drop).
"""

from __future__ import annotations

import heapq
import importlib
import os
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

from mcap.records import Channel, Message, Schema

from ..errors import ConfigError
from ..file_guard import load_yaml, read_bytes
from .errors import BagCorruptError, BagError, Problem
from .mcapfile import ChunkDamage, McapFile
from .qos import parse_qos_list

__all__ = ["BagCheck", "BagReader", "RawMessage", "TopicInfo", "check_bag", "get_message_class",
           "read_metadata", "read_raw", "skipping_damaged_chunks"]

#: a metadata.yaml larger than this is refused before it is read (ours are ~5 kB plus the run's
#: parameter file, ~10 kB)
MAX_METADATA_BYTES = 16 * 1024 * 1024

#: what a reader does with a damaged chunk when not told: "raise" or "skip"
_ON_CORRUPT: ContextVar[str] = ContextVar("path_tracking_mpc_bag_on_corrupt", default="raise")


@contextmanager
def skipping_damaged_chunks() -> Iterator[None]:
    """Every :class:`BagReader` opened inside skips damaged chunks (``--force`` of the commands)."""
    token = _ON_CORRUPT.set("skip")
    try:
        yield
    finally:
        _ON_CORRUPT.reset(token)


class RawMessage(NamedTuple):
    topic: str
    msg_type: str
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    data: bytes


@dataclass
class TopicInfo:
    name: str
    type: str
    count: int = 0
    qos: list[dict] = field(default_factory=list)
    type_hash: str = ""
    msgdef: str = ""
    msgdef_encoding: str = ""


_INFO_KEY = "rosbag2_bagfile_information"


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())


def read_metadata(bag_dir: str | os.PathLike) -> dict | None:
    """The ``rosbag2_bagfile_information`` mapping of ``metadata.yaml``, or None if absent.

    Raises :class:`~.errors.BagError` for a metadata.yaml that is not UTF-8 YAML, has no
    ``rosbag2_bagfile_information`` mapping, or whose ``relative_file_paths``,
    ``topics_with_message_count`` or ``custom_data`` have the wrong types."""

    path = Path(bag_dir) / "metadata.yaml"
    if not os.path.lexists(path):
        return None
    try:  # a regular file under the limit only, never a FIFO or a device; no YAML alias expanded
        data_bytes = read_bytes(path, "bag metadata", MAX_METADATA_BYTES)
    except ConfigError as exc:
        raise BagError(str(exc)) from exc
    try:
        text = data_bytes.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise BagError(f"{path}: not a YAML text file ({exc.reason} at byte {exc.start})") from exc
    try:
        data = load_yaml(text, str(path))
    except ConfigError as exc:
        if "invalid YAML" in str(exc):
            raise BagError(f"{path}: not valid YAML ({_one_line(exc.__cause__ or exc)})") from exc
        raise BagError(str(exc)) from exc
    info = data.get(_INFO_KEY) if isinstance(data, dict) else None
    if not isinstance(info, dict):
        raise BagError(f"{path}: no '{_INFO_KEY}' mapping (a rosbag2 metadata.yaml has one)")
    _check_types(path, info)
    return info


def _check_types(path: Path, info: dict) -> None:
    def bad(key: str, want: str) -> BagError:
        return BagError(f"{path}: {key} must be {want}, not {info.get(key)!r:.60}")

    files = info.get("relative_file_paths")
    if files is not None and not (isinstance(files, list) and all(isinstance(p, str) for p in files)):
        raise bad("relative_file_paths", "a list of file names")
    topics = info.get("topics_with_message_count")
    if topics is not None and not (isinstance(topics, list) and all(
            isinstance(t, dict) and isinstance(t.get("topic_metadata", {}), dict) for t in topics)):
        raise bad("topics_with_message_count", "a list of {topic_metadata: {...}, message_count: n}")
    custom = info.get("custom_data")
    if custom is not None and not (isinstance(custom, dict) and all(
            isinstance(k, str) and isinstance(v, str) for k, v in custom.items())):
        raise bad("custom_data", "a mapping of strings to strings")


def _names(paths: Iterable[Path]) -> str:
    return ", ".join(p.name for p in paths)


def _mcap_files(bag_dir: Path, meta: dict | None) -> list[Path]:
    if bag_dir.is_file():
        if bag_dir.suffix == ".mcap":
            return [bag_dir]
        raise BagError(f"{bag_dir}: not a bag (a directory or an .mcap file)")
    present = sorted(bag_dir.glob("*.mcap"))
    if meta and meta.get("relative_file_paths"):
        files = [bag_dir / Path(p).name for p in meta["relative_file_paths"]]
        missing = [p for p in files if not p.is_file()]
        if missing:
            raise BagError(f"{bag_dir}: metadata.yaml lists {_names(missing)}, which is not there"
                           + (f" (the directory holds {_names(present)}: another run's?)" if present else ""))
        extra = [p for p in present if p not in files]
        if extra:
            raise BagError(f"{bag_dir}: {_names(extra)} is not in metadata.yaml's relative_file_paths "
                           f"({_names(files)}): another run's file? Move it out of the bag")
        return files
    if not present:
        raise BagError(f"{bag_dir}: no .mcap file")
    if len(present) > 1:
        raise BagError(f"{bag_dir}: {len(present)} .mcap files ({_names(present)}) and no metadata.yaml "
                       "listing them: they may be different runs (restore metadata.yaml, or give one "
                       ".mcap file)")
    return present


class _File:
    """One MCAP file: channels/schemas/counts, summary-based or scanned."""

    def __init__(self, path: Path, on_corrupt: str = "raise"):
        self.path = path
        self.on_corrupt = on_corrupt
        self.mcap = McapFile(path)
        self.profile, self.library = self.mcap.profile, self.mcap.library
        #: damaged places found on open (a cut, a bad summary, damaged chunks of a scanned file)
        self.problems: list[Problem] = []
        #: damaged chunks skipped while reading messages (``on_corrupt="skip"``)
        self.skipped: list[Problem] = []
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.counts: dict[int, int] = {}
        for p in self.mcap.problems:
            self._damaged(p, self.problems)
        self.indexed = self.mcap.indexed
        if self.indexed:
            summary = self.mcap.summary
            self.schemas = dict(summary.schemas)
            self.channels = dict(summary.channels)
            self.counts = dict(summary.statistics.channel_message_counts)
        else:
            for rec in self.mcap.scan():
                if isinstance(rec, Problem):
                    self._damaged(rec, self.problems)
                elif isinstance(rec, Schema):
                    self.schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    self.channels[rec.id] = rec
                else:
                    self.counts[rec.channel_id] = self.counts.get(rec.channel_id, 0) + 1

    def _damaged(self, problem: Problem, into: list[Problem]) -> None:
        """Raise for a damaged place (a cut is recovery mode, never an error here), or note it."""
        if problem.kind != "cut" and self.on_corrupt != "skip":
            raise BagCorruptError(problem)
        if problem not in into:
            into.append(problem)

    def type_of(self, channel: Channel) -> str:
        schema = self.schemas.get(channel.schema_id)
        return schema.name if schema is not None else ""

    def _raw(self, channel: Channel, msg: Message) -> RawMessage:
        schema = self.schemas.get(channel.schema_id)
        return RawMessage(channel.topic, schema.name if schema else "", msg.log_time, msg.publish_time,
                          msg.sequence, bytes(msg.data))

    def messages(self, topics: set[str] | None) -> Iterator[RawMessage]:
        if self.indexed:
            yield from self._indexed_messages(topics)
            return
        channels: dict[int, Channel] = {}
        for rec in self.mcap.scan():
            if isinstance(rec, Problem):
                self._damaged(rec, self.problems)  # (raised on open already when not skipping)
            elif isinstance(rec, Channel):
                channels[rec.id] = rec
            elif isinstance(rec, Message):
                channel = channels.get(rec.channel_id)
                if channel is None or (topics is not None and channel.topic not in topics):
                    continue
                yield self._raw(channel, rec)

    def _indexed_messages(self, topics: set[str] | None) -> Iterator[RawMessage]:
        """Log-time order across chunks, ties by file position (as ``mcap``'s reader orders)."""
        summary = self.mcap.summary
        wanted = None if topics is None else {cid for cid, c in self.channels.items() if c.topic in topics}
        heap: list[tuple[int, int, int, Any]] = []
        for number, ci in enumerate(summary.chunk_indexes):
            if wanted is not None and ci.message_index_offsets and not wanted & set(ci.message_index_offsets):
                continue
            heap.append((ci.message_start_time, ci.chunk_start_offset, -1, number))
        heapq.heapify(heap)
        with open(self.path, "rb") as f:
            while heap:
                t, offset, index, item = heapq.heappop(heap)
                if index >= 0:
                    yield self._raw(self.channels[item.channel_id], item)
                    continue
                try:
                    records = self.mcap.read_indexed_chunk(f, item)
                except ChunkDamage as exc:
                    self._damaged(self.mcap.chunk_problem(f, item, exc), self.skipped)
                    continue
                for i, rec in enumerate(records):
                    if isinstance(rec, Message) and rec.channel_id in self.channels and (
                            wanted is None or rec.channel_id in wanted):
                        heapq.heappush(heap, (rec.log_time, offset, i, rec))

    def check(self) -> tuple[list[Problem], int]:
        """(every damaged place, messages readable): all chunks decoded, the data CRC, the counts."""
        problems = list(self.problems)
        if not self.indexed:
            return problems, sum(self.counts.values())
        n = 0
        bad_chunks = False
        with open(self.path, "rb") as f:
            for number in range(len(self.mcap.summary.chunk_indexes)):
                try:
                    records = self.mcap.read_indexed_chunk(f, number)
                except ChunkDamage as exc:
                    problems.append(self.mcap.chunk_problem(f, number, exc))
                    bad_chunks = True
                    continue
                n += sum(1 for r in records if isinstance(r, Message))
        if not bad_chunks:
            crc = self.mcap.check_data_crc()
            if crc is not None:
                problems.append(crc)
            stated = sum(self.counts.values())
            if crc is None and stated != n:
                problems.append(Problem(self.path, "summary", self.mcap.data_end or 0,
                                        f"the summary counts {stated} messages, the chunks hold {n}"))
        return problems, n


def get_message_class(msg_type: str) -> type:
    """Python class for ``pkg/msg/Type`` (rosidl_runtime_py if present, else import)."""
    try:
        # ROS on use: bags and their analysis load this module without rclpy
        from rosidl_runtime_py.utilities import get_message

        return get_message(msg_type)
    except ImportError:
        pass
    parts = msg_type.split("/")
    if len(parts) == 2:
        parts = [parts[0], "msg", parts[1]]
    if len(parts) != 3:
        raise ValueError(f"invalid message type {msg_type!r}")
    module = importlib.import_module(f"{parts[0]}.{parts[1]}")
    return getattr(module, parts[2])


class BagReader:
    """Iterate a rosbag2 MCAP bag: ``for topic, msg_type, t_ns, msg in BagReader(path): ...``.

    ``on_corrupt``: ``"raise"`` (:class:`~.errors.BagCorruptError` at the first damaged chunk or
    summary) or ``"skip"`` (damaged chunks are left out and listed in :attr:`skipped`); default
    ``"raise"``, or ``"skip"`` inside :func:`skipping_damaged_chunks`. A cut file is read up to its
    last complete record either way (:attr:`recovered`, the cut in :attr:`problems`).
    """

    def __init__(self, bag_dir: str | os.PathLike, *, on_corrupt: str | None = None):
        self.path = Path(bag_dir)
        on_corrupt = on_corrupt or _ON_CORRUPT.get()
        if on_corrupt not in ("raise", "skip"):
            raise ValueError(f"on_corrupt must be 'raise' or 'skip', not {on_corrupt!r}")
        if not self.path.exists():
            raise FileNotFoundError(f"{self.path}: no such bag")
        self.metadata = read_metadata(self.path) if self.path.is_dir() else None
        self._files = [_File(p, on_corrupt) for p in _mcap_files(self.path, self.metadata)]
        self.recovered = any(not f.indexed for f in self._files)
        self._topics = self._collect_topics()
        self._classes: dict[str, type] = {}

    @property
    def problems(self) -> list[Problem]:
        """Damaged places found on open: a cut (recovery mode), and with ``on_corrupt="skip"`` a
        bad summary or the damaged chunks of a scanned file."""
        return [p for f in self._files for p in f.problems]

    @property
    def skipped(self) -> list[Problem]:
        """Damaged chunks left out while reading messages (``on_corrupt="skip"``)."""
        return [p for f in self._files for p in f.skipped]

    def check(self) -> BagCheck:
        """Every chunk of every file decoded and checked, the data section CRC, the counts."""
        problems: list[Problem] = []
        n = 0
        for f in self._files:
            p, m = f.check()
            problems += p
            n += m
        return BagCheck(self.path, self.files, problems, n)

    @property
    def files(self) -> list[Path]:
        return [f.path for f in self._files]

    def _collect_topics(self) -> dict[str, TopicInfo]:
        yaml_qos: dict[str, Any] = {}
        for entry in (self.metadata or {}).get("topics_with_message_count", []) or []:
            tm = entry.get("topic_metadata", {})
            yaml_qos[tm.get("name")] = tm.get("offered_qos_profiles")
        topics: dict[str, TopicInfo] = {}
        for f in self._files:
            for cid, channel in f.channels.items():
                info = topics.get(channel.topic)
                if info is None:
                    schema = f.schemas.get(channel.schema_id)
                    qos_src = channel.metadata.get("offered_qos_profiles")
                    if qos_src is None:
                        qos_src = yaml_qos.get(channel.topic)
                    try:
                        qos = parse_qos_list(qos_src)
                    except Exception:  # noqa: BLE001 - foreign bag with odd QoS: ignore
                        qos = []
                    info = TopicInfo(
                        name=channel.topic,
                        type=f.type_of(channel),
                        qos=qos,
                        type_hash=channel.metadata.get("topic_type_hash", ""),
                        msgdef=schema.data.decode("utf-8", "replace") if schema else "",
                        msgdef_encoding=schema.encoding if schema else "",
                    )
                    topics[channel.topic] = info
                info.count += f.counts.get(cid, 0)
        return topics

    def topics(self) -> dict[str, TopicInfo]:
        """Topic name -> :class:`TopicInfo` (type, count, qos profiles, hash, msgdef)."""
        return dict(self._topics)

    @property
    def message_count(self) -> int:
        return sum(t.count for t in self._topics.values())

    def raw_messages(self, topics: Iterable[str] | None = None) -> Iterator[RawMessage]:
        wanted = set(topics) if topics is not None else None
        for f in self._files:
            yield from f.messages(wanted)

    def message_class(self, msg_type: str) -> type:
        cls = self._classes.get(msg_type)
        if cls is None:
            cls = self._classes[msg_type] = get_message_class(msg_type)
        return cls

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[tuple[str, str, int, Any]]:
        """``(topic, msg_type, log_time_ns, message)`` with rclpy message objects."""
        # ROS on use: bags and their analysis load this module without rclpy
        from rclpy.serialization import deserialize_message

        for raw in self.raw_messages(topics):
            yield (raw.topic, raw.msg_type, raw.log_time_ns,
                   deserialize_message(raw.data, self.message_class(raw.msg_type)))

    def __iter__(self) -> Iterator[tuple[str, str, int, Any]]:
        return self.messages()


@dataclass
class BagCheck:
    """What :func:`check_bag` found: ``problems`` (every damaged place, :class:`~.errors.Problem`)
    and ``messages`` (how many messages are readable, the damaged chunks left out)."""

    path: Path
    files: list[Path]
    problems: list[Problem]
    messages: int

    @property
    def ok(self) -> bool:
        return not self.problems

    def summary(self) -> str:
        """One line for an error message: the first problem, and how many more."""
        if not self.problems:
            return f"{self.path}: no damage found"
        more = len(self.problems) - 1
        return self.problems[0].describe() + (f" (and {more} more damaged place{'s' * (more > 1)})"
                                              if more else "")


def check_bag(bag_dir: str | os.PathLike) -> BagCheck:
    """The whole check of a bag (every chunk's CRC and decompression, the summary and data
    section CRCs, the counts, a cut tail); raises :class:`~.errors.BagError` only for what cannot be
    read at all (not a bag, not MCAP, ambiguous files, a bad metadata.yaml)."""
    return BagReader(bag_dir, on_corrupt="skip").check()


def read_raw(bag_dir: str | os.PathLike, topics: Iterable[str] | None = None
             ) -> Iterator[RawMessage]:
    """CDR bytes of every message (no rclpy import)."""
    yield from BagReader(bag_dir).raw_messages(topics)
