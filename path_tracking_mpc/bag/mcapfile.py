"""One MCAP file read with every check the format allows (the layer under :mod:`.reader`).

The ``mcap`` package's readers check no CRC by default and stop silently at the first damaged
record; here every damaged place becomes a :class:`~.errors.Problem` naming the file, the chunk and
the byte offset:

* **chunks**: a chunk is used only when its record is where its index says, its header agrees
  with the index, it decompresses (zstd, lz4 or none) to the size its header gives, its
  uncompressed CRC (when nonzero) matches and every record inside parses. A damaged chunk's lost
  messages are counted from its MessageIndex records (and its log-time range taken from the
  CRC-checked chunk index) when those are readable.
* **summary**: the Footer's ``summary_crc`` (when nonzero) over the summary section and the
  footer's first fields; a summary that fails it is not trusted and the data section is scanned.
* **data section**: DataEnd's ``data_section_crc`` (when nonzero) over the file up to DataEnd
  (:meth:`McapFile.check_data_crc`, run by the full check only: it reads the whole file).
* **cut files** (no footer: a killed writer, a cut copy): the data section is scanned record by
  record; the first incomplete record is a ``cut`` problem (everything before it is read).

A file that is not MCAP at all (shorter than the magic, wrong magic) raises
:class:`~.errors.BagError` when opened.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from io import BytesIO
from pathlib import Path
from typing import BinaryIO

try:  # what the mcap package itself decompresses with (both are its dependencies)
    import lz4.frame as lz4_frame
except ImportError:  # pragma: no cover
    lz4_frame = None
try:
    import zstandard
except ImportError:  # pragma: no cover
    zstandard = None
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, ChunkIndex, Message, MessageIndex, Schema, Statistics

from .errors import BagError, Problem

__all__ = ["MAGIC", "ChunkDamage", "McapFile"]

MAGIC = b"\x89MCAP0\r\n"
_REC = struct.Struct("<BQ")                 # opcode, record length
_FOOTER = struct.Struct("<BQQQI")           # opcode, length 20, summary_start, offset_start, crc
_DATA_END = struct.Struct("<BQI")           # opcode, length 4, data_section_crc
_CHUNK_HEAD = struct.Struct("<QQQII")       # start, end, uncompressed size, crc, compression len


class ChunkDamage(Exception):
    """A chunk that cannot be used (``detail`` says why)."""

    def __init__(self, detail: str, start_ns: int | None = None, end_ns: int | None = None):
        super().__init__(detail)
        self.detail, self.start_ns, self.end_ns = detail, start_ns, end_ns


@dataclass
class Summary:
    schemas: dict[int, Schema]
    channels: dict[int, Channel]
    chunk_indexes: list[ChunkIndex]
    statistics: Statistics | None


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    if compression == "":
        return data
    if compression in ("zstd", "lz4") and (zstandard if compression == "zstd" else lz4_frame) is None:
        raise ChunkDamage(f"cannot decompress {compression}: its Python package is not installed")
    if compression == "zstd":
        try:
            return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
        except Exception as exc:  # noqa: BLE001 - zstandard.ZstdError and friends
            raise ChunkDamage(f"zstd decompression failed ({exc})") from exc
    if compression == "lz4":
        try:
            return lz4_frame.decompress(data)
        except Exception as exc:  # noqa: BLE001 - lz4's RuntimeError and friends
            raise ChunkDamage(f"lz4 decompression failed ({exc})") from exc
    raise ChunkDamage(f"unknown chunk compression {compression!r}")


def _parse_records(data: bytes, where: str) -> list[Schema | Channel | Message]:
    """The Schema, Channel and Message records of a chunk's uncompressed bytes."""
    out: list[Schema | Channel | Message] = []
    pos = 0
    while pos < len(data):
        if pos + _REC.size > len(data):
            raise ChunkDamage(f"{where} ends inside a record header at its byte {pos}")
        opcode, length = _REC.unpack_from(data, pos)
        end = pos + _REC.size + length
        if end > len(data):
            raise ChunkDamage(f"{where}: record at its byte {pos} is longer than the {where}")
        body = ReadDataStream(BytesIO(data[pos + _REC.size:end]))
        try:
            if opcode == Opcode.SCHEMA:
                out.append(Schema.read(body))
            elif opcode == Opcode.CHANNEL:
                out.append(Channel.read(body))
            elif opcode == Opcode.MESSAGE:
                out.append(Message.read(body, length))
        except Exception as exc:  # noqa: BLE001 - struct/unicode errors of a bad record
            raise ChunkDamage(f"{where}: record at its byte {pos} does not parse ({exc})") from exc
        pos = end
    return out


def decode_chunk(body: bytes, index: ChunkIndex | None = None) -> list[Schema | Channel | Message]:
    """The records of one Chunk record (``body``: the bytes after opcode and length), checked
    against ``index`` when given; raises :class:`ChunkDamage`."""
    t0 = index.message_start_time if index is not None else None
    t1 = index.message_end_time if index is not None else None
    try:
        start, end, usize, crc, clen = _CHUNK_HEAD.unpack_from(body, 0)
        pos = _CHUNK_HEAD.size
        compression = body[pos:pos + clen].decode("utf-8")
        pos += clen
        (dlen,) = struct.unpack_from("<Q", body, pos)
        pos += 8
    except (struct.error, UnicodeDecodeError) as exc:
        raise ChunkDamage("chunk header does not parse", t0, t1) from exc
    if index is None:
        t0, t1 = start, end
    if pos + dlen != len(body):
        raise ChunkDamage(f"chunk sizes do not add up (data {dlen} bytes in a {len(body)}-byte record)",
                          t0, t1)
    if index is not None:
        got = (start, end, compression, dlen, usize)
        want = (index.message_start_time, index.message_end_time, index.compression,
                index.compressed_size, index.uncompressed_size)
        if got != want:
            raise ChunkDamage("chunk header differs from its chunk index", t0, t1)
    try:
        data = _decompress(compression, body[pos:], usize)
    except ChunkDamage as exc:
        raise ChunkDamage(exc.detail, t0, t1) from exc
    if len(data) != usize:
        raise ChunkDamage(f"decompressed to {len(data)} bytes, its header says {usize}", t0, t1)
    if crc != 0:
        actual = zlib.crc32(data)
        if actual != crc:
            raise ChunkDamage(f"CRC mismatch (stored 0x{crc:08x}, computed 0x{actual:08x})", t0, t1)
    try:
        return _parse_records(data, "chunk")
    except ChunkDamage as exc:
        raise ChunkDamage(exc.detail, t0, t1) from exc


def _count_indexed(f: BinaryIO, offset: int, limit: int | None, size: int) -> tuple[int | None, int | None,
                                                                                   int | None]:
    """(messages, first, last log time) from the MessageIndex records at ``offset`` (those that
    follow a chunk), at most ``limit`` bytes of them; (None, None, None) when unreadable."""
    n, times, pos = 0, [], offset
    end = size if limit is None else min(size, offset + limit)
    try:
        while pos + _REC.size <= end:
            f.seek(pos)
            opcode, length = _REC.unpack(f.read(_REC.size))
            if opcode != Opcode.MESSAGE_INDEX or pos + _REC.size + length > end:
                break
            rec = MessageIndex.read(ReadDataStream(BytesIO(f.read(length))))
            n += len(rec.records)
            times += [t for t, _ in rec.records]
            pos += _REC.size + length
    except Exception:  # noqa: BLE001 - a damaged index: the count is unknown
        return None, None, None
    if limit is not None and pos != offset + limit:
        return None, None, None
    if pos == offset:  # no index records: unknown
        return None, None, None
    return n, (min(times) if times else None), (max(times) if times else None)


class McapFile:
    """One MCAP file: header, footer and summary (checked), chunks read one at a time."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        try:
            self.size = self.path.stat().st_size
        except OSError as exc:
            raise BagError(f"{self.path}: {exc.strerror or exc}") from exc
        self.profile = ""
        self.library = ""
        #: file-level problems (a bad summary, no DataEnd); a cut is found by :meth:`scan`
        self.problems: list[Problem] = []
        self.summary: Summary | None = None
        self.has_footer = False
        self.data_end: int | None = None   # offset of the DataEnd record
        self.data_crc = 0
        with open(self.path, "rb") as f:
            head = f.read(len(MAGIC))
            if len(head) < len(MAGIC):
                what = "empty (0 bytes)" if not head else f"cut to {len(head)} bytes"
                raise BagError(f"{self.path}: {what}: not even the MCAP magic is there")
            if head != MAGIC:
                raise BagError(f"{self.path}: not an MCAP file (no MCAP magic at byte 0)")
            self._read_header(f)
            self._read_footer(f)

    # ------------------------------------------------------------------ open
    def _read_header(self, f: BinaryIO) -> None:
        rec = f.read(_REC.size)
        if len(rec) < _REC.size:
            return
        opcode, length = _REC.unpack(rec)
        if opcode != Opcode.HEADER or len(MAGIC) + _REC.size + length > self.size:
            return
        body = ReadDataStream(BytesIO(f.read(length)))
        try:
            self.profile, self.library = body.read_prefixed_string(), body.read_prefixed_string()
        except Exception:  # noqa: BLE001, S110 - a damaged header: the scan reports the file
            pass

    def _read_footer(self, f: BinaryIO) -> None:
        footer_at = self.size - len(MAGIC) - _FOOTER.size
        if footer_at < len(MAGIC) + _DATA_END.size:
            return
        f.seek(footer_at)
        raw = f.read(_FOOTER.size + len(MAGIC))
        if raw[_FOOTER.size:] != MAGIC:
            return
        opcode, length, summary_start, _offset_start, summary_crc = _FOOTER.unpack(raw[:_FOOTER.size])
        if opcode != Opcode.FOOTER or length != _FOOTER.size - _REC.size:
            return
        self.has_footer = True
        start = summary_start or footer_at
        if not len(MAGIC) + _DATA_END.size <= start <= footer_at:
            self.problems.append(Problem(self.path, "summary", footer_at,
                                         f"footer points to byte {summary_start}, outside the file"))
            return
        f.seek(start)
        summary_bytes = f.read(footer_at - start)
        if summary_crc != 0:
            actual = zlib.crc32(raw[:_FOOTER.size - 4], zlib.crc32(summary_bytes))
            if actual != summary_crc:
                self.problems.append(Problem(
                    self.path, "summary", start,
                    f"summary section CRC mismatch (stored 0x{summary_crc:08x}, computed 0x{actual:08x})"))
                return
        f.seek(start - _DATA_END.size)
        de = f.read(_DATA_END.size)
        opcode, length, crc = _DATA_END.unpack(de)
        if opcode != Opcode.DATA_END or length != 4:
            self.problems.append(Problem(self.path, "data_section", start - _DATA_END.size,
                                         "no DataEnd record before the summary"))
        else:
            self.data_end, self.data_crc = start - _DATA_END.size, crc
        if summary_start == 0:
            return
        try:
            self.summary = self._parse_summary(summary_bytes)
        except Exception as exc:  # noqa: BLE001 - only an unprotected (CRC 0) summary gets here
            self.problems.append(Problem(self.path, "summary", start, f"summary does not parse ({exc})"))

    @staticmethod
    def _parse_summary(data: bytes) -> Summary:
        s = Summary({}, {}, [], None)
        pos = 0
        while pos < len(data):
            opcode, length = _REC.unpack_from(data, pos)
            end = pos + _REC.size + length
            if end > len(data):
                raise ValueError(f"record at summary byte {pos} runs past the summary")
            body = ReadDataStream(BytesIO(data[pos + _REC.size:end]))
            if opcode == Opcode.SCHEMA:
                rec = Schema.read(body)
                s.schemas[rec.id] = rec
            elif opcode == Opcode.CHANNEL:
                rec = Channel.read(body)
                s.channels[rec.id] = rec
            elif opcode == Opcode.CHUNK_INDEX:
                s.chunk_indexes.append(ChunkIndex.read(body))
            elif opcode == Opcode.STATISTICS:
                s.statistics = Statistics.read(body)
            pos = end
        s.chunk_indexes.sort(key=lambda c: c.chunk_start_offset)
        return s

    @property
    def indexed(self) -> bool:
        """Whether messages are read through the (checked) summary's chunk index."""
        return self.summary is not None and bool(self.summary.chunk_indexes) and \
            self.summary.statistics is not None

    # ------------------------------------------------------------------ chunks
    def read_indexed_chunk(self, f: BinaryIO, number: int) -> list[Schema | Channel | Message]:
        """The records of chunk ``number`` of the summary's index; raises :class:`ChunkDamage`."""
        ci = self.summary.chunk_indexes[number]
        t0, t1 = ci.message_start_time, ci.message_end_time
        limit = self.data_end if self.data_end is not None else self.size
        if ci.chunk_start_offset + ci.chunk_length > limit or ci.chunk_length < _REC.size:
            raise ChunkDamage(f"its index says {ci.chunk_length} bytes, past the data section", t0, t1)
        f.seek(ci.chunk_start_offset)
        raw = f.read(ci.chunk_length)
        opcode, length = _REC.unpack_from(raw, 0)
        if opcode != Opcode.CHUNK or length != ci.chunk_length - _REC.size:
            raise ChunkDamage("no chunk record where its index says", t0, t1)
        return decode_chunk(raw[_REC.size:], ci)

    def chunk_problem(self, f: BinaryIO, number: int, damage: ChunkDamage) -> Problem:
        """The :class:`Problem` of a damaged indexed chunk, its lost messages counted."""
        ci = self.summary.chunk_indexes[number]
        n, first, last = _count_indexed(f, ci.chunk_start_offset + ci.chunk_length,
                                        ci.message_index_length, self.size)
        return Problem(self.path, "chunk", ci.chunk_start_offset, damage.detail, chunk=number, messages=n,
                       start_ns=first if first is not None else ci.message_start_time,
                       end_ns=last if last is not None else ci.message_end_time)

    def check_data_crc(self) -> Problem | None:
        """DataEnd's data section CRC (when the file has one and it is nonzero)."""
        if self.data_end is None or self.data_crc == 0:
            return None
        crc = 0
        with open(self.path, "rb") as f:
            left = self.data_end
            while left > 0:
                block = f.read(min(left, 1 << 20))
                if not block:
                    break
                crc = zlib.crc32(block, crc)
                left -= len(block)
        if crc == self.data_crc:
            return None
        return Problem(self.path, "data_section", self.data_end,
                       f"data section CRC mismatch (stored 0x{self.data_crc:08x}, computed 0x{crc:08x}); "
                       "every chunk passes its own checks, so no message is affected")

    # ------------------------------------------------------------------ scan
    def scan(self) -> Iterator[Schema | Channel | Message | Problem]:
        """The data section record by record, in file order: Schema, Channel and Message records
        (those of chunks that pass every check) and a :class:`Problem` for each damaged place; a
        ``cut`` problem last when the file ends inside a record or before its summary."""
        chunk = 0
        with open(self.path, "rb") as f:
            pos = len(MAGIC)
            while True:
                if pos == self.size:
                    yield Problem(self.path, "cut", pos,
                                  f"the file ends at byte {pos} without DataEnd, summary or footer "
                                  "(its writer was killed, or it was cut)", messages=0)
                    return
                f.seek(pos)
                head = f.read(_REC.size)
                if len(head) < _REC.size:
                    yield Problem(self.path, "cut", pos, f"the file ends at byte {self.size} inside a "
                                  "record header", messages=0 if pos > len(MAGIC) else None)
                    return
                opcode, length = _REC.unpack(head)
                end = pos + _REC.size + length
                if end > self.size:
                    yield self._cut_record(f, pos, opcode, length, chunk)
                    return
                if opcode == Opcode.DATA_END:
                    if not self.has_footer:
                        yield Problem(self.path, "cut", end, f"the file is cut at byte {self.size}, "
                                      "after its data section (summary or footer missing)", messages=0)
                    return
                if opcode == Opcode.CHUNK:
                    try:
                        yield from decode_chunk(f.read(length))
                    except ChunkDamage as exc:
                        n, first, last = _count_indexed(f, end, None, self.size)
                        yield Problem(self.path, "chunk", pos, exc.detail, chunk=chunk, messages=n,
                                      start_ns=first if first is not None else exc.start_ns,
                                      end_ns=last if last is not None else exc.end_ns)
                    chunk += 1
                elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE):
                    try:
                        yield from _parse_records(head + f.read(length), "record")
                    except ChunkDamage as exc:
                        yield Problem(self.path, "record", pos, exc.detail,
                                      messages=1 if opcode == Opcode.MESSAGE else 0)
                elif opcode == Opcode.FOOTER:
                    return
                pos = end

    def _cut_record(self, f: BinaryIO, pos: int, opcode: int, length: int, chunk: int) -> Problem:
        inside = f"{self.size - pos} bytes into this {_REC.size + length}-byte"
        if opcode != Opcode.CHUNK:
            return Problem(self.path, "cut", pos, f"the file ends at byte {self.size}, {inside} record "
                           f"(opcode 0x{opcode:02x})")
        f.seek(pos + _REC.size)
        t0 = t1 = None
        raw = f.read(16)
        if len(raw) == 16:
            t0, t1 = struct.unpack("<QQ", raw)
        return Problem(self.path, "cut", pos, f"the file ends at byte {self.size}, {inside} chunk",
                       chunk=chunk, start_ns=t0, end_ns=t1)
