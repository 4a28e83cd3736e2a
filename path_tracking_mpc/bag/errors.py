"""What can be wrong with a bag: :class:`Problem` (one damaged place of one file) and the errors.

Every error is a :class:`BagError`, a ``ValueError``: the commands turn it into one line on stderr
and exit code 2. This module imports nothing heavy (the CLI imports it to tell a bag's error from a
bug).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

__all__ = ["BagCorruptError", "BagError", "NoMessagesError", "Problem", "format_time_range"]


class BagError(ValueError):
    """A bag that cannot be read as it is (missing, corrupt, cut, ambiguous, bad metadata.yaml)."""


class NoMessagesError(BagError):
    """The bag (or the part asked for) holds no message."""


def format_time_range(start_ns: int | None, end_ns: int | None) -> str:
    """``log time 12.340-12.560 s`` (seconds of the bag's log time), or ``""`` when unknown."""
    if start_ns is None or end_ns is None:
        return ""
    return f"log time {start_ns / 1e9:.3f}-{end_ns / 1e9:.3f} s"


@dataclass(frozen=True)
class Problem:
    """One damaged place in one MCAP file.

    ``kind``: ``chunk`` (a chunk fails its CRC, does not decompress or does not parse: its
    messages are dropped), ``cut`` (the file ends inside a record, or has no summary: a killed
    writer or a cut copy; everything up to the last complete chunk is readable), ``summary``
    (the summary section fails its CRC or does not parse: the data section is scanned instead),
    ``data_section`` (the data section CRC of DataEnd does not match although every chunk passes
    its own: the damage is outside the chunks, in message indexes or metadata records), ``record``
    (a record outside any chunk that does not parse). ``chunk``: the chunk's number in the file
    (0 = first), ``offset``: its byte offset (for ``cut``: where the incomplete record starts).
    ``messages``: how many messages are lost (None: unknown), ``start_ns``/``end_ns``: their log
    time range when known.
    """

    file: Path
    kind: str
    offset: int
    detail: str
    chunk: int | None = None
    messages: int | None = None
    start_ns: int | None = None
    end_ns: int | None = None

    @property
    def where(self) -> str:
        if self.chunk is not None:
            return f"chunk {self.chunk} at byte {self.offset}"
        return f"byte {self.offset}"

    @property
    def lost(self) -> str:
        """``120 messages, log time 1.020-1.140 s`` / ``messages unknown``."""
        n = "messages unknown" if self.messages is None else (
            f"{self.messages} message{'s' if self.messages != 1 else ''}")
        span = format_time_range(self.start_ns, self.end_ns)
        return f"{n}, {span}" if span else n

    def describe(self) -> str:
        """One line: file, place, what is wrong, what it loses."""
        text = f"{self.file}: {self.where}: {self.detail}"
        if self.kind == "chunk" or (self.kind == "cut" and self.messages != 0):
            text += f" ({self.lost} lost)"
        return text

    def as_dict(self) -> dict:
        return {"file": str(self.file), "kind": self.kind, "chunk": self.chunk, "offset": self.offset,
                "detail": self.detail, "messages": self.messages, "start_ns": self.start_ns,
                "end_ns": self.end_ns, "description": self.describe()}


class BagCorruptError(BagError):
    """A damaged place met while reading (the reader's ``on_corrupt="raise"``)."""

    def __init__(self, problem: Problem):
        self.problem = problem
        super().__init__(problem.describe())
