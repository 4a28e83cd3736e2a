"""Recover a bag whose recorder was killed: rebuild the MCAP summary, footer and metadata.yaml.

The recorder flushes every completed chunk to the OS as it fills (:mod:`.writer`), so a SIGKILLed
recorder loses at most the chunk it had open; what it leaves is an MCAP without summary or
footer, which third-party readers (rosbags, mcap's indexed reader) refuse. :func:`recover` scans
the file linearly (:class:`~.reader.BagReader` does), writes every complete message again
through :class:`~.writer.BagWriter` (same topics, types, QoS, message definitions, stamps and
order), and swaps the new file in; the damaged one stays beside it as ``<name>.mcap.damaged``.
``ptmpc bag recover BAG`` runs it; ``ptmpc launch`` runs it by itself when the recorder did not
finish its bag.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

from .reader import BagReader, _File, _mcap_files, read_metadata
from .writer import BagWriter


def damaged_files(bag_dir: str | os.PathLike) -> list[Path]:
    """The bag's MCAP files that have no summary (a killed writer)."""
    bag_dir = Path(bag_dir)
    return [f for f in _mcap_files(bag_dir, read_metadata(bag_dir)) if not _File(f).indexed]


def recover(bag_dir: str | os.PathLike) -> dict:
    """Rebuild ``bag_dir`` (one MCAP file) if its MCAP has no summary; returns what was done:
    ``{"recovered": bool, "messages": n, "topics": {name: count}, "damaged_file": path}``."""
    bag_dir = Path(bag_dir)
    bad = damaged_files(bag_dir)
    if not bad:
        return {"recovered": False, "messages": BagReader(bag_dir).message_count, "topics": {},
                "damaged_file": None}
    if len(bad) != 1 or len(_mcap_files(bag_dir, read_metadata(bag_dir))) != 1:
        raise ValueError(f"{bag_dir}: recovery handles a bag of one MCAP file")
    damaged = bad[0]
    reader = BagReader(bag_dir)
    topics = reader.topics()
    custom = dict((read_metadata(bag_dir) or {}).get("custom_data") or {})
    work = bag_dir.parent / f".{bag_dir.name}.recovering"
    if work.exists():
        shutil.rmtree(work)
    tmp = work / bag_dir.name  # BagWriter names the file after its directory: the same name
    counts: dict[str, int] = {}
    with BagWriter(tmp, custom_data=custom) as w:
        for name, info in topics.items():
            w.add_topic(name, info.type, info.qos or None, type_hash=info.type_hash or None,
                        msgdef=info.msgdef or None)
        for raw in reader.raw_messages():
            w.write(raw.topic, raw.data, raw.log_time_ns, raw.publish_time_ns)
            counts[raw.topic] = counts.get(raw.topic, 0) + 1
    new_file = tmp / w.file_name
    kept = damaged.with_name(damaged.name + ".damaged")
    os.replace(damaged, kept)
    os.replace(new_file, bag_dir / w.file_name)
    os.replace(tmp / "metadata.yaml", bag_dir / "metadata.yaml")
    shutil.rmtree(work)
    return {"recovered": True, "messages": sum(counts.values()), "topics": counts,
            "damaged_file": str(kept)}
