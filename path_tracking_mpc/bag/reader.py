"""Read rosbag2 MCAP bag directories (ours, ``ros2 bag record -s mcap``, rosbags-written).

Two layers:

* :func:`read_raw` / :meth:`BagReader.raw_messages`: CDR bytes plus times, no rclpy needed (for the
  analysis path; decode with ``rosbags`` or ``rclpy`` as you like).
* :meth:`BagReader.messages`: ``(topic, msg_type, log_time_ns, message)`` deserialised with
  ``rclpy.serialization.deserialize_message``; the class comes from
  ``rosidl_runtime_py.utilities.get_message`` when available, otherwise from importing
  ``<pkg>.msg`` and taking ``<Type>`` (the PyPI wheels ship no rosidl_runtime_py).

The MCAP file(s) are the source of truth: files come from ``metadata.yaml``'s
``relative_file_paths`` (or every ``*.mcap`` in the directory when metadata.yaml is missing);
topics, types, QoS (channel metadata ``offered_qos_profiles``) and counts (Statistics record) come
from the MCAP summary.  Messages are returned in log-time order per file via the chunk index.
When a file has no summary (writer killed before ``close()``), the file is scanned linearly and
everything up to the last complete record is returned in file order (recovery mode;
``BagReader.recovered`` is True).
"""

from __future__ import annotations

import importlib
import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import yaml
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader

from .qos import parse_qos_list

__all__ = ["BagReader", "RawMessage", "TopicInfo", "get_message_class", "read_metadata",
           "read_raw"]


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


def read_metadata(bag_dir: str | os.PathLike) -> dict | None:
    """The ``rosbag2_bagfile_information`` mapping of ``metadata.yaml``, or None if absent."""

    path = Path(bag_dir) / "metadata.yaml"
    if not path.is_file():
        return None
    with open(path, encoding="utf-8") as f:
        data = yaml.safe_load(f) or {}
    return data.get("rosbag2_bagfile_information")


def _mcap_files(bag_dir: Path, meta: dict | None) -> list[Path]:
    if bag_dir.is_file() and bag_dir.suffix == ".mcap":
        return [bag_dir]
    if meta and meta.get("relative_file_paths"):
        files = [bag_dir / Path(p).name for p in meta["relative_file_paths"]]
        existing = [p for p in files if p.is_file()]
        if existing:
            return existing
    files = sorted(bag_dir.glob("*.mcap"))
    if not files:
        raise FileNotFoundError(f"no .mcap file in {bag_dir}")
    return files


def _scan(path: Path) -> Iterator[Schema | Channel | Message]:
    """Linear scan yielding records until EOF or the first truncated/corrupt record."""
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f, skip_magic=False).records:
                if isinstance(record, (Schema, Channel, Message)):
                    yield record
        except (EOFError, McapError, ValueError, OSError, Exception):  # noqa: BLE001
            return  # truncated tail: keep what was complete


class _File:
    """One MCAP file: channels/schemas/counts, summary-based or scanned."""

    def __init__(self, path: Path):
        self.path = path
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.counts: dict[int, int] = {}
        self.indexed = False
        self.profile = ""
        self.library = ""
        summary = None
        with open(path, "rb") as f:
            try:
                reader = make_reader(f)
                header = reader.get_header()
                self.profile, self.library = header.profile, header.library
                summary = reader.get_summary()
            except Exception:  # noqa: BLE001, S110 - no footer / truncated: killed writer
                pass
        if summary is not None and summary.chunk_indexes and summary.statistics is not None:
            self.indexed = True
            self.schemas = dict(summary.schemas)
            self.channels = dict(summary.channels)
            self.counts = dict(summary.statistics.channel_message_counts)
        else:
            for rec in _scan(path):
                if isinstance(rec, Schema):
                    self.schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    self.channels[rec.id] = rec
                else:
                    self.counts[rec.channel_id] = self.counts.get(rec.channel_id, 0) + 1

    def type_of(self, channel: Channel) -> str:
        schema = self.schemas.get(channel.schema_id)
        return schema.name if schema is not None else ""

    def messages(self, topics: set[str] | None) -> Iterator[RawMessage]:
        if self.indexed:
            with open(self.path, "rb") as f:
                reader = make_reader(f)
                for schema, channel, msg in reader.iter_messages(
                        topics=sorted(topics) if topics is not None else None,
                        log_time_order=True):
                    yield RawMessage(channel.topic, schema.name if schema else "", msg.log_time,
                                     msg.publish_time, msg.sequence, bytes(msg.data))
            return
        channels: dict[int, Channel] = {}
        schemas: dict[int, Schema] = {}
        for rec in _scan(self.path):
            if isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                channels[rec.id] = rec
            else:
                channel = channels.get(rec.channel_id)
                if channel is None or (topics is not None and channel.topic not in topics):
                    continue
                schema = schemas.get(channel.schema_id)
                yield RawMessage(channel.topic, schema.name if schema else "", rec.log_time,
                                 rec.publish_time, rec.sequence, bytes(rec.data))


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
    """Iterate a rosbag2 MCAP bag: ``for topic, msg_type, t_ns, msg in BagReader(path): ...``."""

    def __init__(self, bag_dir: str | os.PathLike):
        self.path = Path(bag_dir)
        if not self.path.exists():
            raise FileNotFoundError(self.path)
        self.metadata = read_metadata(self.path) if self.path.is_dir() else None
        self._files = [_File(p) for p in _mcap_files(self.path, self.metadata)]
        self.recovered = any(not f.indexed for f in self._files)
        self._topics = self._collect_topics()
        self._classes: dict[str, type] = {}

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


def read_raw(bag_dir: str | os.PathLike, topics: Iterable[str] | None = None
             ) -> Iterator[RawMessage]:
    """CDR bytes of every message (no rclpy import)."""
    yield from BagReader(bag_dir).raw_messages(topics)
