"""Recover a bag whose recorder was killed: rebuild the MCAP summary, footer and metadata.yaml.

The recorder flushes every completed chunk to the OS as it fills (:mod:`.writer`), so a SIGKILLed
recorder loses at most the chunk it had open; what it leaves is an MCAP without summary or
footer, which third-party readers (rosbags, mcap's indexed reader) refuse. :func:`recover` scans
the file linearly (:class:`~.reader.BagReader` does), writes every complete message again
through :class:`~.writer.BagWriter` (same topics, types, QoS, message definitions, stamps and
order), and swaps the new file in; the damaged one stays beside it as ``<name>.mcap.damaged``.

Damaged data is never signed again: every chunk is checked (:func:`~.reader.check_bag`: CRC,
decompression, records) and a chunk that fails is dropped, not copied; the result says what was
dropped (``dropped``: file, chunk, byte offset, why, messages and log-time range) so the caller
can tell the user. A bag with a damaged chunk or summary but a complete footer is rebuilt the same
way. A bag with no message to keep raises :class:`~.errors.NoMessagesError`.
``ptmpc bag recover BAG`` runs it; ``ptmpc launch`` runs it by itself when the recorder did not
finish its bag.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

from .errors import BagError, NoMessagesError, Problem
from .reader import BagReader, _File, _mcap_files, check_bag, read_metadata
from .writer import BagWriter


def damaged_files(bag_dir: str | os.PathLike) -> list[Path]:
    """The bag's MCAP files that need rebuilding: no summary (a killed writer), or a damaged summary
    (what shows without reading every chunk; :func:`recover` checks them all)."""
    bag_dir = Path(bag_dir)
    out = []
    for path in _mcap_files(bag_dir, read_metadata(bag_dir)):
        f = _File(path, on_corrupt="skip")
        if not f.indexed or f.problems:
            out.append(path)
    return out


def lost_messages(problems: list[Problem]) -> str:
    """``120 messages`` / ``at least 120 messages`` (some counts unknown) / ``no message``."""
    known = sum(p.messages or 0 for p in problems)
    unknown = any(p.messages is None for p in problems)
    if unknown:
        return f"at least {known} message{'s' * (known != 1)}" if known else "an unknown number of messages"
    return f"{known} message{'s' * (known != 1)}" if known else "no message"


def recover(bag_dir: str | os.PathLike) -> dict:
    """Rebuild ``bag_dir`` (one MCAP file) if its MCAP has no summary or is damaged; returns what
    was done: ``{"recovered": bool, "messages": n, "topics": {name: count}, "damaged_file": path,
    "dropped": [problem dicts], "dropped_messages": text}``."""
    bag_dir = Path(bag_dir)
    files = _mcap_files(bag_dir, read_metadata(bag_dir))
    check = check_bag(bag_dir)
    if check.ok:
        if check.messages == 0:
            raise NoMessagesError(f"{bag_dir}: the bag holds no message: nothing to recover")
        return {"recovered": False, "messages": check.messages, "topics": {}, "damaged_file": None,
                "dropped": [], "dropped_messages": "no message"}
    if len(files) != 1:
        raise BagError(f"{bag_dir}: recovery handles a bag of one MCAP file ({check.summary()})")
    damaged = files[0]
    reader = BagReader(bag_dir, on_corrupt="skip")
    topics = reader.topics()
    custom = dict((read_metadata(bag_dir) or {}).get("custom_data") or {})
    work = bag_dir.parent / f".{bag_dir.name}.recovering"
    if work.exists():
        shutil.rmtree(work)
    tmp = work / bag_dir.name  # BagWriter names the file after its directory: the same name
    counts: dict[str, int] = {}
    kept = damaged.with_name(damaged.name + ".damaged")
    try:  # whatever fails (a full disk, a rename across file systems), no work directory is left
        with BagWriter(tmp, custom_data=custom) as w:
            for name, info in topics.items():
                w.add_topic(name, info.type, info.qos or None, type_hash=info.type_hash or None,
                            msgdef=info.msgdef or None)
            for raw in reader.raw_messages():
                w.write(raw.topic, raw.data, raw.log_time_ns, raw.publish_time_ns)
                counts[raw.topic] = counts.get(raw.topic, 0) + 1
        if w.failed is not None:
            raise w.failed
        if not counts:
            raise NoMessagesError(f"{bag_dir}: no complete message to recover ({check.summary()})")
        os.replace(damaged, kept)
        try:
            os.replace(tmp / w.file_name, bag_dir / w.file_name)
        except OSError:
            os.replace(kept, damaged)  # the bag as it was: still recoverable
            raise
        os.replace(tmp / "metadata.yaml", bag_dir / "metadata.yaml")
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return {"recovered": True, "messages": sum(counts.values()), "topics": counts,
            "damaged_file": str(kept), "dropped": [p.as_dict() for p in check.problems],
            "dropped_messages": lost_messages(check.problems)}
