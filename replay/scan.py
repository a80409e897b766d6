"""Reading every record of an MCAP file in file order, surviving truncation and damage.

A finished recording is read whole, and proven whole: the data section against the CRC in its
DataEnd record, the summary against the footer's CRC, every chunk against its own CRC and
against the summary's chunk index, the message indexes after each chunk against what the
chunk holds, and the summary's statistics (messages per channel, chunks, first and last log
time) against what was read. Any difference is damage, reported with the log times it cost.
A recording cut short (a crash, a full disk) is read up to its last whole record; a chunk
whose CRC or compression fails is skipped and reported. No caller can mistake a damaged file
for a whole one.

Only regular files are read (a device, a FIFO or a socket is refused before it is opened),
and no input may expand beyond what a recording could plausibly hold: a chunk claiming more
than :data:`MAX_CHUNK_RATIO` times its compressed size is damage, a file whose chunks expand
beyond :func:`max_content_bytes`, or hold more than :func:`max_messages` messages or
:func:`max_chunks` chunks, is refused.
"""

from __future__ import annotations

import os
import stat
import struct
import zlib
from array import array
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path

import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.records import Channel, ChunkIndex, Header, Metadata, Schema, Statistics

from ..inputs import check_regular, read_bytes
from ..schemas.errors import ReadError
from ..schemas.mcap_layout import (
    DATA_OPCODES,
    MAGIC,
    OP_CHANNEL,
    OP_CHUNK,
    OP_CHUNK_INDEX,
    OP_DATA_END,
    OP_FOOTER,
    OP_HEADER,
    OP_MESSAGE,
    OP_MESSAGE_INDEX,
    OP_METADATA,
    OP_SCHEMA,
    OP_STATISTICS,
)

MAX_LOG_TIME_NS = 2**63 - 1
"""Log times are nanoseconds on the rig's clock and are held as int64 everywhere after the
scanner: a message stamped later than this (the year 2262) is damage and is left out."""

MAX_CHUNK_RATIO = 64
"""Our chunks expand about 2.8x (zstd over protobuf); a chunk claiming more than this many
times its compressed size (plus :data:`CHUNK_SLACK`) is not a recording's chunk."""
CHUNK_SLACK = 1 << 16
MAX_CHUNK_BYTES = 256 << 20
"""No chunk of a recording holds more than this uncompressed (ours hold about 100 kB, one
second of rig time)."""

TOTAL_RATIO = 6
TOTAL_SLACK = 32 << 20
"""Our recordings expand about 2.4x as a whole (a 3000 s trial: 110 MB of file, 37 kB a
second of rig time); no file may expand beyond :data:`TOTAL_RATIO` times its size +
:data:`TOTAL_SLACK`. The bound follows the file's size alone, with no ceiling of its own, so
that the longest trial `record` accepts (86,400 s: about 3.2 GB of file, 8 GB of content)
is read, while a file claiming more content than its size could compress is refused before
anything of it is decompressed."""
MESSAGE_BYTES = 64
"""A recording's file holds about 190 bytes per message, a predictions file about 90; fewer
than this is implausible."""
MESSAGE_SLACK = 4096


CHUNK_BYTES = 512
"""A recording's chunk takes about 40 kB of its file (one second of rig time), 900 bytes if
it is closed at every step; more chunks than one per this many bytes are implausible (a
reader keeps about 600 bytes for each)."""
CHUNK_COUNT_SLACK = 4096


def max_chunks(size: int) -> int:
    """Most chunks a plausible recording of ``size`` bytes holds."""
    return size // CHUNK_BYTES + CHUNK_COUNT_SLACK


def max_content_bytes(size: int) -> int:
    """Most uncompressed chunk bytes a plausible recording of ``size`` bytes holds."""
    return TOTAL_RATIO * size + TOTAL_SLACK


def max_messages(size: int) -> int:
    """Most messages a plausible recording of ``size`` bytes holds."""
    return size // MESSAGE_BYTES + MESSAGE_SLACK


@dataclass(slots=True)
class RawMessage:
    channel_id: int
    log_time: int
    publish_time: int
    sequence: int
    data: bytes


class MessageIndex:
    """What a scan keeps of each message, in file order: channel, log time, sequence
    and payload size, as typed arrays (22 bytes a message) rather than an object each; the
    payloads stay in the file and are read and decoded again, source by source, by
    :func:`iter_payloads`. A source is a chunk or a lone message record; its length and CRC
    prove that what is read again is what was scanned."""

    __slots__ = (
        "channel",
        "log_time",
        "sequence",
        "size",
        "source_at",
        "source_length",
        "source_crc",
        "source_count",
    )

    def __init__(self) -> None:
        self.channel = array("H")
        self.log_time = array("Q")
        self.sequence = array("I")
        self.size = array("I")
        self.source_at = array("q")  # byte offset of each source record
        self.source_length = array("q")  # its length, header included
        self.source_crc = array("I")  # the CRC-32 of its bytes
        self.source_count = array("q")  # messages kept from it

    def __len__(self) -> int:
        return len(self.channel)


@dataclass
class ScanResult:
    """Everything readable in one file, and what could not be read."""

    path: Path
    size: int
    header: Header | None = None
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    chunks: int = 0
    bad_chunks: int = 0
    complete: bool = False  # the footer was reached
    data_end: bool = False
    truncated_at: int | None = None  # byte offset at which reading stopped early
    skipped_bytes: int = 0  # damaged bytes stepped over to reach a later chunk
    problems: list[str] = field(default_factory=list)
    lost_ns: list[tuple[int | None, int | None]] = field(default_factory=list)
    """Log-time ranges (first, last ns; None: unknown, open) whose messages may be lost."""
    index: MessageIndex = field(default_factory=lambda: MessageIndex())
    """The messages kept, as an index; :func:`iter_records` reads them again."""

    @property
    def damaged(self) -> bool:
        """True unless the file was proven whole (every check passed, nothing skipped)."""
        return bool(self.problems) or not self.complete or self.bad_chunks > 0

    def topic_of(self, channel_id: int) -> str:
        ch = self.channels.get(channel_id)
        return ch.topic if ch is not None else ""


def check_path(path: str | Path) -> Path:
    """Fail with a one-line reason unless ``path`` is a readable regular file (checked with
    ``stat`` before anything opens it, so a FIFO or a device never blocks or streams
    endlessly into a reader; see :mod:`dynswitch.inputs`)."""
    return check_regular(path, "a recording")


def read_regular(p: Path) -> bytes:
    """The bytes of regular file ``p``, opened without blocking and checked again once open
    (the path may have been replaced by a FIFO or a device since :func:`check_path`)."""
    return read_bytes(p, "a recording")


_OP_LEN = struct.Struct("<BQ")
_MSG_HEAD = struct.Struct("<HIQQ")
_CHUNK_HEAD = struct.Struct("<QQQI")
_FOOTER = struct.Struct("<QQI")
_FOOTER_RECORD = 9 + _FOOTER.size
_U16_U32 = struct.Struct("<HI")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")

_ERRORS = (ValueError, struct.error, UnicodeDecodeError, McapError, OverflowError, EOFError)


class _ChunkDamage(ValueError):
    """A chunk that cannot be trusted; its message-time range is known from its header."""


class _Implausible(Exception):  # noqa: N818 - internal, becomes a ReadError with the path
    """The file's chunks together expand beyond any plausible recording of its size."""


@dataclass(slots=True)
class _Chunk:
    offset: int
    length: int  # the whole record, header included
    t_start: int
    t_end: int
    counts: Counter | None  # messages per channel (None once the chunk is closed)
    indexed: Counter | None = field(default_factory=Counter)  # entries in its indexes


def scan(path: str | Path) -> ScanResult:
    """Read all records of ``path``. Raises ReadError when it is not an MCAP file at all or
    expands beyond any plausible recording; every lesser damage is in ``problems``.

    No object is kept per message but a :class:`MessageIndex` (22 bytes a message), from
    which :func:`iter_records` and :func:`iter_payloads` read the messages again, chunk by
    chunk, each chunk checked against what the scan proved.

    Records are walked with ``struct`` over the file's bytes rather than through the mcap
    library's stream reader: message and message-index records are the bulk of a recording
    and need no objects of their own (about 10x faster), and damage is found record by
    record. Schema, channel, metadata, header, statistics and chunk-index records are parsed
    by the mcap library.
    """
    p = check_path(path)
    buf = read_regular(p)
    n = len(buf)
    res = ScanResult(path=p, size=n)
    if n == 0:
        raise ReadError(f"{p}: empty file, not an MCAP recording")
    if buf[: len(MAGIC)] != MAGIC:
        raise ReadError(f"{p}: not an MCAP file (bad magic bytes)")
    _Walker(buf, res).run()
    return res


class _Walker:
    """One pass over the data section, then the summary, then the cross-checks."""

    def __init__(self, buf: bytes, res: ScanResult) -> None:
        self.buf = buf
        self.view = memoryview(buf)
        self.res = res
        self.n = len(buf)
        self.chunks: dict[int, _Chunk] = {}
        self.last: _Chunk | None = None  # the chunk the next message indexes belong to
        self.index_at: set[int] = set()  # offsets of message-index records read
        self.counts: Counter = Counter()  # messages read, per channel, all chunks
        self.t_min: int | None = None
        self.t_max: int | None = None
        self.content = 0  # uncompressed chunk bytes so far
        self.data_end_at: int | None = None
        self.data_crc: int | None = None
        self.ours = False  # the header says our recorder wrote the file
        self.after_bad_chunk = False
        self.kept = 0  # messages kept so far

    # -- the frame: footer, data section, summary ------------------------------------------
    def run(self) -> None:
        res, n = self.res, self.n
        footer = self._footer()
        if footer is None:
            limit = n
        else:
            fpos, summary_start, _, _ = footer
            limit = summary_start if len(MAGIC) <= summary_start <= fpos else fpos
        self._walk_data(limit)
        self._close_chunk()
        if self.data_end_at is not None and self.data_crc:
            if zlib.crc32(self.view[: self.data_end_at]) != self.data_crc:
                # schemas and channels are checked again by the summary's copies; metadata
                # has no copy, so what it says cannot be trusted
                names = ", ".join(sorted(res.metadata)) or "none"
                res.problems.append(
                    "the data section fails the CRC in its DataEnd record; the metadata "
                    f"records ({names}) cannot be verified"
                    + (", and the chunks passed their own CRCs" if not res.bad_chunks else "")
                )
        if footer is None:
            if res.truncated_at is None:
                res.truncated_at = n
                self._lost_after("the file ends without a footer")
            return
        res.complete = True
        summary = self._summary(footer)
        if summary is not None:
            self._check_summary(*summary)

    def _footer(self) -> tuple[int, int, int, int] | None:
        """(offset, summary start, summary offset start, summary CRC) of a well-placed footer,
        found from the end of the file, or None."""
        n, buf = self.n, self.buf
        fpos = n - len(MAGIC) - _FOOTER_RECORD
        if fpos < len(MAGIC) or buf[n - len(MAGIC) :] != MAGIC:
            return None
        opcode, length = _OP_LEN.unpack_from(buf, fpos)
        if opcode != OP_FOOTER or length != _FOOTER.size:
            return None
        return (fpos, *_FOOTER.unpack_from(buf, fpos + 9))

    def _walk_data(self, limit: int) -> None:
        res, buf, view = self.res, self.buf, self.view
        pos = len(MAGIC)
        while pos < limit:
            problem = None
            if pos + 9 > limit:
                problem = "the data section ends inside a record header"
            else:
                opcode, length = _OP_LEN.unpack_from(buf, pos)
                start = pos + 9
                end = start + length
                if end > limit:
                    problem = f"a record (opcode 0x{opcode:02x}) that runs past the data section"
                elif opcode == OP_HEADER and pos != len(MAGIC):
                    problem = "a second header record"
                elif opcode not in DATA_OPCODES and opcode not in (OP_HEADER, OP_DATA_END):
                    problem = f"a record with opcode 0x{opcode:02x}, not one of a data section"
            if problem is None:
                try:
                    if opcode == OP_DATA_END:
                        (self.data_crc,) = _U32.unpack_from(buf, start)
                        if length != 4:
                            raise ValueError("a DataEnd record of the wrong length")
                        self.data_end_at = pos
                        res.data_end = True
                        if end != limit:
                            res.problems.append(
                                f"{limit - end} bytes between the DataEnd record and the summary"
                            )
                        return
                    self._record(opcode, pos, view[start:end])
                except ReadError:
                    raise
                except _ChunkDamage as e:
                    self.last, self.after_bad_chunk = None, True
                    t0, t1 = e.args[1], e.args[2]
                    res.bad_chunks += 1
                    res.lost_ns.append((t0, t1))
                    res.problems.append(
                        f"skipped a damaged chunk at byte {pos} ({_span(t0, t1)}): {e.args[0]}"
                    )
                except _ERRORS as e:
                    problem = f"a damaged record with opcode 0x{opcode:02x} ({_why(e)})"
            if problem is None:
                pos = end
                continue
            # look for the next whole chunk: damage in one record need not lose the rest
            nxt = _next_chunk(buf, pos + 1, limit)
            if nxt is None:
                res.truncated_at = pos
                self._lost_after(f"reading stopped at byte {pos} of {self.n}: {problem}")
                return
            t_next = _CHUNK_HEAD.unpack_from(buf, nxt + 9)[0]
            res.skipped_bytes += nxt - pos
            res.lost_ns.append((self.t_max, t_next))
            res.problems.append(
                f"skipped {nxt - pos} damaged bytes at byte {pos} of {self.n} "
                f"({_span(self.t_max, t_next)} may be lost): {problem}"
            )
            pos = nxt
        if self.data_end_at is None:
            res.problems.append("the data section has no DataEnd record")

    def _lost_after(self, why: str) -> None:
        self.res.lost_ns.append((self.t_max, None))
        after = "" if self.t_max is None else f"; anything after {self.t_max} ns is lost"
        self.res.problems.append(why + after)

    # -- records of the data section -------------------------------------------------------
    def _record(self, opcode: int, pos: int, body: memoryview) -> None:
        res = self.res
        if opcode == OP_CHUNK:
            self._close_chunk()
            self.after_bad_chunk = False
            res.chunks += 1
            if res.chunks > max_chunks(res.size):
                raise ReadError(
                    f"{res.path}: refused: more than {max_chunks(res.size):,} chunks, more "
                    f"than a recording of {res.size:,} bytes could hold"
                )
            self._chunk(pos, body)
        elif opcode == OP_MESSAGE_INDEX:
            self._message_index(pos, body)
        elif opcode == OP_MESSAGE:
            cid, seq, log_t, pub_t = _MSG_HEAD.unpack_from(body, 0)
            if self.ours:
                res.lost_ns.append((log_t, log_t))
                res.problems.append(
                    f"left out a message record outside any chunk at byte {pos} "
                    f"(log time {log_t} ns): dynswitch writes none, so it cannot be validated"
                )
                return
            self._add_rows(pos, [(cid, log_t, seq, len(body) - _MSG_HEAD.size)])
        elif opcode in (OP_SCHEMA, OP_CHANNEL, OP_METADATA, OP_HEADER):
            _read_meta_record(opcode, bytes(body), res)
            if opcode == OP_HEADER:
                self.ours = res.header.library.startswith("dynswitch")

    def _chunk(self, pos: int, body: memoryview) -> None:
        res = self.res
        try:
            t0, t1, raw = _decode_chunk(body, res.size, self.content)
        except _Implausible:
            raise ReadError(
                f"{res.path}: refused: its chunks expand beyond "
                f"{max_content_bytes(res.size):,} bytes, more than a recording of "
                f"{res.size:,} bytes could hold (at most {TOTAL_RATIO}x its size "
                f"+ {TOTAL_SLACK >> 20} MiB)"
            ) from None
        self.content += len(raw)
        probe = ScanResult(path=res.path, size=res.size)
        self._chunk_messages(pos, body, t0, t1, raw, probe)

    def _chunk_messages(
        self, pos: int, body: memoryview, t0: int, t1: int, raw: bytes, probe: ScanResult
    ) -> None:
        """The messages of a chunk whose CRC and size were proven, into the index (at most as
        many as the file may still hold are kept while the chunk is walked, so that a chunk
        of tiny messages cannot exhaust memory before it is refused)."""
        res = self.res
        room = max_messages(res.size) - self.kept + 1
        cols = MessageIndex()
        counts: Counter = Counter()
        try:
            late, late_min = _chunk_records(memoryview(raw), probe, cols, counts, room)
        except _ERRORS as e:
            raise _ChunkDamage(_why(e), t0, t1) from None
        res.schemas.update(probe.schemas)
        res.channels.update(probe.channels)
        if late:
            res.problems.append(
                f"left out {late} messages of the chunk at byte {pos} stamped after "
                f"2^63 ns (the year 2262): not a rig clock"
            )
            res.lost_ns.append((late_min, None))
        self.last = self.chunks[pos] = _Chunk(pos, 9 + len(body), t0, t1, counts)
        self.counts.update(counts)
        kept = sum(counts.values()) - late
        if kept > len(cols):  # more than the file may hold: refused by _count below
            self._count(kept)
        self._add_columns(pos, cols)

    def _add_rows(self, pos: int, rows: list[tuple[int, int, int, int]]) -> None:
        cols = MessageIndex()
        for cid, log_t, seq, size in rows:
            cols.channel.append(cid)
            cols.log_time.append(log_t)
            cols.sequence.append(seq)
            cols.size.append(size)
        self._add_columns(pos, cols)

    def _add_columns(self, pos: int, cols: MessageIndex) -> None:
        if not len(cols):
            return
        index = self.res.index
        self._count(len(cols))
        index.channel.extend(cols.channel)
        index.log_time.extend(cols.log_time)
        index.sequence.extend(cols.sequence)
        index.size.extend(cols.size)
        length = 9 + _OP_LEN.unpack_from(self.buf, pos)[1]
        index.source_at.append(pos)
        index.source_length.append(length)
        index.source_crc.append(zlib.crc32(self.view[pos : pos + length]))
        index.source_count.append(len(cols))
        self._times(min(cols.log_time), max(cols.log_time))

    def _count(self, k: int) -> None:
        res = self.res
        self.kept += k
        if self.kept > max_messages(res.size):
            raise ReadError(
                f"{res.path}: refused: more than {max_messages(res.size):,} messages, more "
                f"than a recording of {res.size:,} bytes could hold"
            )

    def _times(self, lo: int, hi: int) -> None:
        self.t_min = lo if self.t_min is None else min(self.t_min, lo)
        self.t_max = hi if self.t_max is None else max(self.t_max, hi)

    def _message_index(self, pos: int, body: memoryview) -> None:
        cid, records_len = _U16_U32.unpack_from(body, 0)
        if _U16_U32.size + records_len != len(body) or records_len % 16:
            raise ValueError("a message index whose entries do not fill it")
        if self.last is None:
            if self.after_bad_chunk:
                return  # the indexes of a chunk already reported damaged
            raise ValueError("a message index before any chunk")
        self.index_at.add(pos)
        self.last.indexed[cid] += records_len // 16

    def _close_chunk(self) -> None:
        """Compare the message indexes read after the last chunk with what it holds."""
        c, self.last = self.last, None
        if c is None:
            return
        indexed, counts = c.indexed, c.counts
        c.indexed = c.counts = None  # only its place and times are needed from here on
        if indexed == counts:
            return
        self.res.problems.append(
            f"the message indexes of the chunk at byte {c.offset} ({_span(c.t_start, c.t_end)}) "
            f"list {sum(indexed.values())} messages, the chunk holds {sum(counts.values())}"
        )

    # -- the summary -----------------------------------------------------------------------
    def _summary(
        self, footer: tuple[int, int, int, int]
    ) -> tuple[Statistics | None, list[ChunkIndex]] | None:
        """The statistics and chunk indexes of a summary that passes its CRC, else None."""
        res, buf = self.res, self.buf
        fpos, summary_start, _, crc = footer
        if summary_start == 0:
            if self.ours:
                res.problems.append("the footer points to no summary")
            return None
        if not len(MAGIC) <= summary_start <= fpos:
            res.problems.append(f"the footer points outside the file ({summary_start})")
            return None
        if crc != 0 and zlib.crc32(self.view[summary_start : fpos + 9 + 16]) != crc:
            res.problems.append("the summary fails its CRC; its indexes were not used")
            return None
        stats = None
        chunk_indexes: list[ChunkIndex] = []
        pos = summary_start
        try:
            while pos < fpos:
                opcode, length = _OP_LEN.unpack_from(buf, pos)
                end = pos + 9 + length
                if end > fpos:
                    raise ValueError("a summary record runs into the footer")
                body = bytes(self.view[pos + 9 : end])
                if opcode in (OP_SCHEMA, OP_CHANNEL):
                    _read_meta_record(opcode, body, res)
                elif opcode == OP_STATISTICS:
                    stats = Statistics.read(ReadDataStream(BytesIO(body)))
                elif opcode == OP_CHUNK_INDEX:
                    chunk_indexes.append(ChunkIndex.read(ReadDataStream(BytesIO(body))))
                pos = end
        except _ERRORS as e:
            res.problems.append(f"a damaged summary record at byte {pos} ({_why(e)})")
            return None
        return stats, chunk_indexes

    def _check_summary(self, stats: Statistics | None, chunk_indexes: list[ChunkIndex]) -> None:
        res = self.res
        # a chunk is matched to its index by offset, or else by its length and time range
        # (bytes cut out before it move it without damaging it)
        unmatched = dict(self.chunks)
        by_shape = {(c.length, c.t_start, c.t_end): off for off, c in self.chunks.items()}
        for ci in sorted(chunk_indexes, key=lambda ci: ci.chunk_start_offset):
            off = ci.chunk_start_offset
            shape = (ci.chunk_length, ci.message_start_time, ci.message_end_time)
            span = _span(ci.message_start_time, ci.message_end_time)
            c = unmatched.get(off)
            if c is None or (c.length, c.t_start, c.t_end) != shape:
                at = by_shape.get(shape)
                if at is None or at not in unmatched:
                    res.lost_ns.append((ci.message_start_time, ci.message_end_time))
                    res.problems.append(
                        f"lost the chunk at byte {off} ({span}, {ci.uncompressed_size} bytes) "
                        "that the summary's index lists"
                    )
                    continue
                res.problems.append(f"the chunk of {span} is at byte {at}, its index says {off}")
                c = unmatched[at]
            elif any(o not in self.index_at for o in ci.message_index_offsets.values()):
                res.problems.append(
                    f"the message indexes of the chunk at byte {off} ({span}) "
                    "are not where the summary says"
                )
            del unmatched[c.offset]
        if unmatched and (chunk_indexes or self.ours):
            first = min(unmatched)
            res.problems.append(
                f"{len(unmatched)} chunks (first at byte {first}) are not in the summary's index"
            )
        if stats is None:
            if self.ours:
                res.problems.append("the summary holds no statistics")
            return
        counts = {cid: k for cid, k in self.counts.items() if k}
        want = {cid: k for cid, k in stats.channel_message_counts.items() if k}
        total = sum(self.counts.values())
        if stats.message_count != total or want != counts:
            lost = stats.message_count - total
            res.problems.append(
                f"the summary counts {stats.message_count} messages, the file holds {total}"
                + (f" ({lost} lost)" if lost > 0 else "")
                + "".join(
                    f"; {res.topic_of(cid) or f'channel {cid}'}: {want.get(cid, 0)} listed, "
                    f"{counts.get(cid, 0)} read"
                    for cid in sorted(set(want) | set(counts))
                    if want.get(cid, 0) != counts.get(cid, 0)
                )
            )
        if stats.chunk_count != res.chunks:
            res.problems.append(
                f"the summary counts {stats.chunk_count} chunks, the file holds {res.chunks}"
            )
        if total and (stats.message_start_time, stats.message_end_time) != (
            self.t_min,
            self.t_max,
        ):
            res.lost_ns.append((stats.message_start_time, stats.message_end_time))
            res.problems.append(
                f"the summary spans {_span(stats.message_start_time, stats.message_end_time)}, "
                f"the messages read {_span(self.t_min, self.t_max)}"
            )


def _span(t0: int | None, t1: int | None) -> str:
    a = "?" if t0 is None else str(t0)
    b = "?" if t1 is None else str(t1)
    return f"log time {a}..{b} ns"


def _why(e: BaseException) -> str:
    name = type(e).__name__
    text = str(e).splitlines()[0] if str(e) else ""
    return f"{name}: {text}"[:160]


def _read_meta_record(opcode: int, body: bytes, res: ScanResult) -> None:
    stream = ReadDataStream(BytesIO(body))
    if opcode == OP_SCHEMA:
        r = Schema.read(stream)
        res.schemas[r.id] = r
    elif opcode == OP_CHANNEL:
        c = Channel.read(stream)
        res.channels[c.id] = c
    elif opcode == OP_METADATA:
        m = Metadata.read(stream)
        res.metadata[m.name] = dict(m.metadata)
    elif opcode == OP_HEADER:
        res.header = Header.read(stream)


def _decode_chunk(body: memoryview, file_size: int, content: int) -> tuple[int, int, bytes]:
    """(message start, end time, uncompressed records) of a chunk record's body.

    Raises _ChunkDamage when the chunk fails its size, ratio or CRC checks: decompression is
    bounded by the size the chunk claims, and that claim by :data:`MAX_CHUNK_RATIO`, so no
    chunk can make a reader allocate more than a plausible recording holds."""
    t_start, t_end, usize, ucrc = _CHUNK_HEAD.unpack_from(body, 0)
    try:
        off = _CHUNK_HEAD.size
        (clen,) = _U32.unpack_from(body, off)
        if clen > 16:
            raise ValueError("a compression name longer than any")
        compression = bytes(body[off + 4 : off + 4 + clen]).decode()
        off += 4 + clen
        (rlen,) = _U64.unpack_from(body, off)
        off += 8
        if off + rlen > len(body):
            raise ValueError("a chunk's records run past the chunk")
        data = body[off : off + rlen]
        plausible = min(MAX_CHUNK_BYTES, MAX_CHUNK_RATIO * rlen + CHUNK_SLACK)
        if compression == "":
            plausible = rlen
        if usize > plausible:
            raise ValueError(
                f"it claims {usize:,} bytes uncompressed from {rlen:,}, beyond any recording's "
                f"chunk (at most {MAX_CHUNK_RATIO}x)"
            )
        if content + usize > max_content_bytes(file_size):
            raise _Implausible(content + usize)
        if t_end < t_start:
            raise ValueError("its message end time precedes its start time")
        raw = _decompress(compression, data, usize)
        if len(raw) != usize:
            raise ValueError("decompressed size differs from the chunk's record of it")
        if ucrc != 0 and zlib.crc32(raw) != ucrc:
            raise ValueError("CRC mismatch")
    except (_ChunkDamage, _Implausible):
        raise
    except (*_ERRORS, zstandard.ZstdError, RuntimeError, MemoryError) as e:
        raise _ChunkDamage(
            str(e) if isinstance(e, ValueError) and type(e) is ValueError else _why(e),
            t_start,
            t_end,
        ) from None
    return t_start, t_end, raw


def _decompress(compression: str, data: memoryview, usize: int) -> bytes:
    """At most ``usize + 1`` bytes of the decompressed ``data`` (one more tells a liar)."""
    if compression == "":
        return bytes(data)
    if compression == "zstd":
        reader = zstandard.ZstdDecompressor().stream_reader(BytesIO(data), read_across_frames=True)
        parts = []
        left = usize + 1
        while left > 0:
            part = reader.read(min(left, 1 << 20))
            if not part:
                break
            parts.append(part)
            left -= len(part)
        return b"".join(parts)
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.LZ4FrameDecompressor().decompress(bytes(data), max_length=usize + 1)
    raise ValueError(f"unsupported compression {compression!r}")


def _chunk_records(
    body: memoryview, res: ScanResult, cols: MessageIndex, counts: Counter, room: int
) -> tuple[int, int | None]:
    """The records of a chunk's uncompressed body: messages into ``cols`` (at most ``room``
    are kept, all are counted per channel in ``counts``, and those stamped after
    :data:`MAX_LOG_TIME_NS` are left out), schemas and channels into ``res``. Returns how
    many were left out and the earliest log time among them."""
    pos = 0
    n = len(body)
    late, late_min = 0, None
    unpack_head = _OP_LEN.unpack_from
    unpack_msg = _MSG_HEAD.unpack_from
    channel, log_time, sequence, size = cols.channel, cols.log_time, cols.sequence, cols.size
    while pos < n:
        opcode, length = unpack_head(body, pos)
        start = pos + 9
        end = start + length
        if end > n:
            raise ValueError("a record runs past the end of its chunk")
        if opcode == OP_MESSAGE:
            cid, seq, log_t, _ = unpack_msg(body, start)
            counts[cid] += 1
            if log_t > MAX_LOG_TIME_NS:
                late += 1
                late_min = log_t if late_min is None else min(late_min, log_t)
            elif len(channel) < room:
                channel.append(cid)
                log_time.append(log_t)
                sequence.append(seq)
                size.append(max(0, length - _MSG_HEAD.size))
        elif opcode in (OP_SCHEMA, OP_CHANNEL):
            _read_meta_record(opcode, bytes(body[start:end]), res)
        else:
            raise ValueError(f"a record with opcode 0x{opcode:02x} inside a chunk")
        pos = end
    return late, late_min


def read_messages(res: ScanResult) -> list[RawMessage]:
    """Every message the scan kept, whole, in the order of its index (file order). For checks
    and small files: it holds one object per message, which the readers never do."""
    return [RawMessage(c, t, p, q, bytes(d)) for c, q, t, p, d in iter_records(res)]


def iter_records(res: ScanResult) -> Iterator[tuple[int, int, int, int, memoryview]]:
    """(channel id, sequence, log time, publish time, payload) of every message of a
    scan, in the order of its index, one source at a time (see :func:`iter_payloads`)."""
    with Rereader(res) as again:
        for s in range(len(res.index.source_at)):
            yield from again.records(s)


def iter_payloads(res: ScanResult) -> Iterator[tuple[int, memoryview]]:
    """(channel id, payload) of every message of a scan, in the order of its index,
    read and decoded again one source at a time: at most one chunk is held."""
    with Rereader(res) as again:
        for s in range(len(res.index.source_at)):
            yield from again.payloads(s)


class Rereader:
    """The sources of a scan, read again from the file: each must be, byte for byte
    (length and CRC-32), what the scan proved, or the file changed while it was read."""

    def __init__(self, res: ScanResult) -> None:
        self.res = res
        self.fd = -1

    def __enter__(self) -> Rereader:
        p = self.res.path
        try:
            self.fd = os.open(p, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
        except OSError as e:
            raise ReadError(f"{p}: cannot be read again ({e.strerror})") from None
        st = os.fstat(self.fd)
        if not stat.S_ISREG(st.st_mode) or st.st_size != self.res.size:
            self.__exit__()
            raise self._changed("its size or kind")
        return self

    def __exit__(self, *_: object) -> None:
        if self.fd >= 0:
            os.close(self.fd)
            self.fd = -1

    def _changed(self, what: str) -> ReadError:
        return ReadError(f"{self.res.path}: changed while it was read ({what})")

    def payloads(self, s: int) -> Iterator[tuple[int, memoryview]]:
        """(channel id, payload) of the messages that source ``s`` kept."""
        for cid, _seq, _log_t, _pub_t, data in self.records(s):
            yield cid, data

    def records(self, s: int) -> Iterator[tuple[int, int, int, int, memoryview]]:
        """(channel id, sequence, log time, publish time, payload) of the messages that
        source ``s`` kept."""
        index = self.res.index
        pos, length = index.source_at[s], index.source_length[s]
        want = index.source_count[s]
        try:
            rec = os.pread(self.fd, length, pos)
        except OSError as e:
            raise ReadError(f"{self.res.path}: cannot be read again ({e.strerror})") from None
        if len(rec) != length or zlib.crc32(rec) != index.source_crc[s]:
            raise self._changed(f"the record at byte {pos}")
        opcode = rec[0]
        body = memoryview(rec)[9:]
        if opcode == OP_MESSAGE:
            yield (*_MSG_HEAD.unpack_from(body, 0), body[_MSG_HEAD.size :])
            return
        # the same bytes the scan proved: the same records come out
        raw = memoryview(_decode_chunk(body, self.res.size, 0)[2])
        del rec, body
        unpack_head = _OP_LEN.unpack_from
        unpack_msg = _MSG_HEAD.unpack_from
        p, n, got = 0, len(raw), 0
        while p < n and got < want:
            opcode, length = unpack_head(raw, p)
            start = p + 9
            p = start + length
            if opcode == OP_MESSAGE:
                cid, seq, log_t, pub_t = unpack_msg(raw, start)
                if log_t <= MAX_LOG_TIME_NS:
                    got += 1
                    yield cid, seq, log_t, pub_t, raw[start + _MSG_HEAD.size : p]


def _next_chunk(buf: bytes, pos: int, limit: int) -> int | None:
    """Offset of the next record in ``[pos, limit)`` that is a whole chunk with a good CRC."""
    view = memoryview(buf)
    while True:
        q = buf.find(b"\x06", pos, limit)
        if q < 0 or q + 9 + _CHUNK_HEAD.size + 12 > limit:
            return None
        pos = q + 1
        _, length = _OP_LEN.unpack_from(buf, q)
        if length < _CHUNK_HEAD.size + 12 or q + 9 + length > limit:
            continue
        body = view[q + 9 : q + 9 + length]
        t0, t1, usize, ucrc = _CHUNK_HEAD.unpack_from(body, 0)
        (clen,) = _U32.unpack_from(body, _CHUNK_HEAD.size)
        if t1 < t0 or clen > 8 or ucrc == 0:
            continue
        off = _CHUNK_HEAD.size + 4 + clen
        if off + 8 > length:
            continue
        (rlen,) = _U64.unpack_from(body, off)
        if off + 8 + rlen != length:
            continue
        try:
            _decode_chunk(body, len(buf), 0)
        except (_ChunkDamage, _Implausible):
            continue
        return q
