"""Reading every record of an MCAP file in file order, surviving truncation and damage.

A finished recording is read whole. A recording cut short (a crash, a full disk) is read up to
its last whole record; a chunk whose CRC or compression fails is skipped and reported. What was
lost is counted, so no caller can mistake a damaged file for a whole one.
"""

from __future__ import annotations

import os
import struct
import zlib
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path

import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.records import Channel, Header, Metadata, Schema

from ..schemas.errors import ReadError

MAGIC = b"\x89MCAP0\r\n"


@dataclass
class RawMessage:
    channel_id: int
    log_time: int
    publish_time: int
    sequence: int
    data: bytes


@dataclass
class ScanResult:
    """Everything readable in one file, and what could not be read."""

    path: Path
    size: int
    header: Header | None = None
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    messages: list[RawMessage] = field(default_factory=list)
    chunks: int = 0
    bad_chunks: int = 0
    complete: bool = False  # the footer was reached
    data_end: bool = False
    truncated_at: int | None = None  # byte offset at which reading stopped early
    skipped_bytes: int = 0  # damaged bytes stepped over to reach a later chunk
    problems: list[str] = field(default_factory=list)

    @property
    def damaged(self) -> bool:
        return not self.complete or self.bad_chunks > 0 or self.skipped_bytes > 0

    def topic_of(self, channel_id: int) -> str:
        ch = self.channels.get(channel_id)
        return ch.topic if ch is not None else ""


def check_path(path: str | Path) -> Path:
    """Fail with a one-line reason unless ``path`` is a readable regular file."""
    p = Path(path)
    if not p.exists():
        raise ReadError(f"{p}: no such file")
    if p.is_dir():
        raise ReadError(f"{p}: is a directory, not a recording")
    if not os.access(p, os.R_OK):
        raise ReadError(f"{p}: permission denied")
    return p


def scan(path: str | Path) -> ScanResult:
    """Read all records of ``path``. Raises ReadError when it is not an MCAP file at all.

    Records are walked with ``struct`` over the file's bytes rather than through the mcap
    library's stream reader: message and message-index records are the bulk of a recording
    and need no objects of their own (about 10x faster), and damage is found record by
    record. Schema, channel, metadata and header records are parsed by the mcap library.
    """
    p = check_path(path)
    size = p.stat().st_size
    res = ScanResult(path=p, size=size)
    with open(p, "rb") as f:
        buf = f.read()
    if len(buf) == 0:
        raise ReadError(f"{p}: empty file, not an MCAP recording")
    if buf[: len(MAGIC)] != MAGIC:
        raise ReadError(f"{p}: not an MCAP file (bad magic bytes)")
    pos = len(MAGIC)
    n = len(buf)
    view = memoryview(buf)
    while pos < n:
        problem = None
        if pos + 9 > n:
            problem = "the file ends inside a record header"
        else:
            opcode, length = _OP_LEN.unpack_from(buf, pos)
            start = pos + 9
            end = start + length
            if opcode == 0 or opcode > 0x0F:
                problem = f"an unknown record opcode 0x{opcode:02x}"
            elif end > n:
                problem = f"a record (opcode 0x{opcode:02x}) that runs past the end of the file"
        if problem is None:
            body = view[start:end]
            try:
                if opcode == OP_CHUNK:
                    res.chunks += 1
                    _read_chunk(body, res)
                elif opcode == OP_MESSAGE:
                    _read_records(body, res, top_level_message=True)
                elif opcode in (OP_SCHEMA, OP_CHANNEL, OP_METADATA, OP_HEADER):
                    _read_meta_record(opcode, bytes(body), res)
                elif opcode == OP_DATA_END:
                    res.data_end = True
                elif opcode == OP_FOOTER:
                    res.complete = True
                    pos = end
                    break
            except (ValueError, struct.error, UnicodeDecodeError, McapError, OverflowError) as e:
                problem = f"a damaged record ({_why(e)})"
        if problem is None:
            pos = end
            continue
        # look for the next whole chunk: damage in one record need not lose the rest
        nxt = _next_chunk(buf, pos + 1)
        if nxt is None:
            res.truncated_at = pos
            res.problems.append(f"reading stopped at byte {pos} of {n}: {problem}")
            break
        res.skipped_bytes += nxt - pos
        res.problems.append(f"skipped {nxt - pos} damaged bytes at byte {pos} of {n}: {problem}")
        pos = nxt
    if res.complete and buf[pos : pos + len(MAGIC)] != MAGIC:
        res.problems.append("the footer is not followed by the closing magic bytes")
    if not res.complete and res.truncated_at is None:
        res.truncated_at = n
        res.problems.append("the file ends without a footer")
    return res


OP_HEADER = 0x01
OP_FOOTER = 0x02
OP_SCHEMA = 0x03
OP_CHANNEL = 0x04
OP_MESSAGE = 0x05
OP_CHUNK = 0x06
OP_METADATA = 0x0C
OP_DATA_END = 0x0F
_OP_LEN = struct.Struct("<BQ")
_MSG_HEAD = struct.Struct("<HIQQ")
_CHUNK_HEAD = struct.Struct("<QQQI")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")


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


def _read_chunk(body: memoryview, res: ScanResult) -> None:
    t_start, t_end, usize, ucrc = _CHUNK_HEAD.unpack_from(body, 0)
    off = _CHUNK_HEAD.size
    (clen,) = _U32.unpack_from(body, off)
    compression = bytes(body[off + 4 : off + 4 + clen]).decode()
    off += 4 + clen
    (rlen,) = _U64.unpack_from(body, off)
    off += 8
    if off + rlen > len(body):
        raise ValueError("a chunk's records run past the chunk")
    data = body[off : off + rlen]
    try:
        if compression == "zstd":
            raw = zstandard.ZstdDecompressor().decompress(bytes(data), max_output_size=usize)
        elif compression == "":
            raw = bytes(data)
        elif compression == "lz4":
            import lz4.frame

            raw = lz4.frame.decompress(bytes(data))
        else:
            raise ValueError(f"unsupported compression {compression!r}")
        if len(raw) != usize:
            raise ValueError("decompressed size differs from the chunk's record of it")
        if ucrc != 0 and zlib.crc32(raw) != ucrc:
            raise ValueError("CRC mismatch")
        before = len(res.messages)
        try:
            _read_records(memoryview(raw), res, top_level_message=False)
        except (ValueError, struct.error, UnicodeDecodeError, McapError):
            del res.messages[before:]
            raise
    except (ValueError, struct.error, UnicodeDecodeError, McapError, zstandard.ZstdError) as e:
        res.bad_chunks += 1
        res.problems.append(f"skipped a damaged chunk ({t_start}..{t_end} ns): {_why(e)}")


def _read_records(body: memoryview, res: ScanResult, top_level_message: bool) -> None:
    if top_level_message:
        cid, seq, log_t, pub_t = _MSG_HEAD.unpack_from(body, 0)
        res.messages.append(RawMessage(cid, log_t, pub_t, seq, bytes(body[_MSG_HEAD.size :])))
        return
    pos = 0
    n = len(body)
    add = res.messages.append
    unpack_head = _OP_LEN.unpack_from
    unpack_msg = _MSG_HEAD.unpack_from
    while pos < n:
        opcode, length = unpack_head(body, pos)
        start = pos + 9
        end = start + length
        if end > n:
            raise ValueError("a record runs past the end of its chunk")
        if opcode == OP_MESSAGE:
            cid, seq, log_t, pub_t = unpack_msg(body, start)
            add(RawMessage(cid, log_t, pub_t, seq, bytes(body[start + 22 : end])))
        elif opcode in (OP_SCHEMA, OP_CHANNEL):
            _read_meta_record(opcode, bytes(body[start:end]), res)
        pos = end


def _next_chunk(buf: bytes, pos: int) -> int | None:
    """Offset of the next record at or after ``pos`` that is a whole chunk with a good CRC."""
    n = len(buf)
    while True:
        q = buf.find(b"\x06", pos)
        if q < 0 or q + 9 + _CHUNK_HEAD.size + 12 > n:
            return None
        pos = q + 1
        _, length = _OP_LEN.unpack_from(buf, q)
        if length < _CHUNK_HEAD.size + 12 or q + 9 + length > n:
            continue
        body = memoryview(buf)[q + 9 : q + 9 + length]
        t0, t1, usize, ucrc = _CHUNK_HEAD.unpack_from(body, 0)
        (clen,) = _U32.unpack_from(body, _CHUNK_HEAD.size)
        if t1 < t0 or clen > 8:
            continue
        off = _CHUNK_HEAD.size + 4 + clen
        if off + 8 > length:
            continue
        (rlen,) = _U64.unpack_from(body, off)
        if off + 8 + rlen != length:
            continue
        probe = ScanResult(path=Path(), size=n)
        try:
            _read_chunk(body, probe)
        except (ValueError, struct.error, UnicodeDecodeError):
            continue  # bytes that only look like a chunk's head (a bad compression name)
        if probe.bad_chunks == 0:
            return q
