"""Reading every record of an MCAP file in file order, surviving truncation and damage.

A finished recording is read whole. A recording cut short (a crash, a full disk) is read up to
its last whole record; a chunk whose CRC or compression fails is skipped and reported. What was
lost is counted, so no caller can mistake a damaged file for a whole one.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

from mcap.exceptions import McapError
from mcap.records import Channel, Chunk, DataEnd, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk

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
    problems: list[str] = field(default_factory=list)

    @property
    def damaged(self) -> bool:
        return not self.complete or self.bad_chunks > 0

    def topic_of(self, channel_id: int) -> str:
        ch = self.channels.get(channel_id)
        return ch.topic if ch is not None else ""


class _CountingFile:
    """A file wrapper that knows how far the reader got."""

    def __init__(self, f) -> None:  # noqa: ANN001
        self._f = f

    def read(self, n: int = -1) -> bytes:
        return self._f.read(n)

    def tell(self) -> int:
        return self._f.tell()

    def readable(self) -> bool:
        return True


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
    """Read all records of ``path``. Raises ReadError when it is not an MCAP file at all."""
    p = check_path(path)
    size = p.stat().st_size
    res = ScanResult(path=p, size=size)
    with open(p, "rb") as f:
        head = f.read(len(MAGIC))
        if len(head) == 0:
            raise ReadError(f"{p}: empty file, not an MCAP recording")
        if head != MAGIC:
            raise ReadError(f"{p}: not an MCAP file (bad magic bytes)")
        f.seek(0)
        cf = _CountingFile(f)
        reader = StreamReader(cf, emit_chunks=True, validate_crcs=False, record_size_limit=size)
        last_good = len(MAGIC)
        try:
            for record in reader.records:
                last_good = cf.tell()
                if isinstance(record, Chunk):
                    res.chunks += 1
                    _read_chunk(record, res)
                elif isinstance(record, Message):
                    _add_message(record, res)
                elif isinstance(record, Schema):
                    res.schemas[record.id] = record
                elif isinstance(record, Channel):
                    res.channels[record.id] = record
                elif isinstance(record, Metadata):
                    res.metadata[record.name] = dict(record.metadata)
                elif isinstance(record, Header):
                    res.header = record
                elif isinstance(record, DataEnd):
                    res.data_end = True
                elif isinstance(record, Footer):
                    res.complete = True
        except (McapError, EOFError, ValueError, KeyError, IndexError, OverflowError) as e:
            res.truncated_at = last_good
            res.problems.append(f"reading stopped at byte {last_good} of {size}: {_why(e)}")
        except Exception as e:  # noqa: BLE001 - any decoding failure of a damaged file
            res.truncated_at = last_good
            res.problems.append(f"reading stopped at byte {last_good} of {size}: {_why(e)}")
    if not res.complete and res.truncated_at is None:
        res.truncated_at = size
        res.problems.append("the file ends without a footer")
    return res


def _why(e: BaseException) -> str:
    name = type(e).__name__
    text = str(e).splitlines()[0] if str(e) else ""
    if name in ("EndOfFile", "EOFError") or "end of file" in text.lower():
        return "the file ends inside a record"
    return f"{name}: {text}"[:160]


def _read_chunk(chunk: Chunk, res: ScanResult) -> None:
    try:
        records = breakup_chunk(chunk, validate_crc=True)
    except Exception as e:  # noqa: BLE001 - zstd, CRC or record errors inside one chunk
        res.bad_chunks += 1
        res.problems.append(
            f"skipped a damaged chunk ({chunk.message_start_time}..{chunk.message_end_time} ns): "
            f"{_why(e)}"
        )
        return
    for r in records:
        if isinstance(r, Message):
            _add_message(r, res)
        elif isinstance(r, Schema):
            res.schemas[r.id] = r
        elif isinstance(r, Channel):
            res.channels[r.id] = r


def _add_message(m: Message, res: ScanResult) -> None:
    res.messages.append(RawMessage(m.channel_id, m.log_time, m.publish_time, m.sequence, m.data))
