"""An MCAP writer whose per-message cost is one ``struct.pack`` and a list append.

The recorder writes about 200 messages per second of rig time; through the mcap library's
writer each costs around 18 us of Python bookkeeping (measured), more than all the simulation
of a step. This writer keeps the hot path minimal: a message becomes its record bytes
appended to the open chunk, and the chunk's message index is a list of (log time, offset)
pairs. The chunk and message index records are packed here, laid out byte for byte as the
mcap library's record classes lay them out (``tests/capture/test_recorder.py`` compares them), so a
chunk's compressed bytes are written as they are, never copied into a record; everything
else (summary, footer) is written through those classes. The file layout is the library's:
a data section of header, schemas, channels, metadata, chunks each followed by its message
indexes, data end with the data-section CRC; then a summary of schemas, channels,
statistics, chunk and metadata indexes, summary offsets and a footer with the summary CRC.
"""

from __future__ import annotations

import struct
import zlib
from typing import BinaryIO

import numpy as np
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

from ..schemas.mcap_layout import MAGIC, OP_MESSAGE

_MESSAGE = struct.Struct("<BQHIQQ")  # opcode, length, channel, sequence, log time, publish time
_MESSAGE_FIXED = 2 + 4 + 8 + 8
_INDEX_HEAD = struct.Struct("<BQHI")  # opcode, length, channel, byte length of the entries
# opcode, length, start and end time, uncompressed size and CRC, "zstd", records' length
_CHUNK_HEAD = struct.Struct("<BQQQQII4sQ")
_CHUNK_FIXED = _CHUNK_HEAD.size - 9


def _chunk_head(t0: int, t1: int, raw: bytes, compressed_size: int) -> bytes:
    """The head of a zstd Chunk record, laid out as ``mcap.records.Chunk.write`` lays it
    out, its records (``compressed_size`` bytes) to follow (``tests/capture/test_recorder.py``)."""
    return _CHUNK_HEAD.pack(
        Opcode.CHUNK, _CHUNK_FIXED + compressed_size, t0, t1, len(raw), zlib.crc32(raw), 4,
        b"zstd", compressed_size,
    )  # fmt: skip


def _message_index(channel_id: int, flat: list[int]) -> bytes:
    """A MessageIndex record, laid out as ``mcap.records.MessageIndex.write`` lays it out,
    from the flat (log time, offset, ...) list in one pack (``tests/capture/test_recorder.py``)."""
    n = len(flat) * 8
    head = _INDEX_HEAD.pack(Opcode.MESSAGE_INDEX, 2 + 4 + n, channel_id, n)
    return head + struct.pack(f"<{len(flat)}Q", *flat)


class ChunkWriter:
    """Writes one MCAP file to ``stream``; chunks are closed by :meth:`flush` only."""

    def __init__(self, stream: BinaryIO, zstd_level: int = 1) -> None:
        self._out = stream
        self._pos = 0
        self._crc = 0
        self._zstd = zstandard.ZstdCompressor(level=zstd_level)
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._chunk_indexes: list[ChunkIndex] = []
        self._parts: list[bytes] = []
        self._chunk_size = 0
        self._index: dict[int, list[int]] = {}  # channel -> log time, offset, ...
        self._counts: dict[int, int] = {}
        self._n_messages = 0
        self._t_start = 0
        self._t_end = 0
        self._finished = False

    # -- the data section -------------------------------------------------------------------
    def _write(self, data: bytes) -> None:
        self._out.write(data)
        self._crc = zlib.crc32(data, self._crc)
        self._pos += len(data)

    def _record(self, record: object) -> int:
        """Write one mcap record object; returns its offset."""
        b = RecordBuilder()
        record.write(b)  # type: ignore[attr-defined]
        data = b.end()
        at = self._pos
        self._write(data)
        return at

    def start(self, profile: str, library: str) -> None:
        self._write(MAGIC)
        self._record(Header(profile=profile, library=library))

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        schema = Schema(id=len(self._schemas) + 1, name=name, encoding=encoding, data=data)
        self._schemas.append(schema)
        self._record(schema)
        return schema.id

    def register_channel(
        self, topic: str, message_encoding: str, schema_id: int, metadata: dict | None = None
    ) -> int:
        channel = Channel(
            id=len(self._channels) + 1,
            topic=topic,
            message_encoding=message_encoding,
            schema_id=schema_id,
            metadata=dict(metadata or {}),
        )
        self._channels.append(channel)
        self._counts[channel.id] = 0
        self._record(channel)
        return channel.id

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        self.flush()  # metadata lives between chunks, never inside one
        b = RecordBuilder()
        Metadata(name=name, metadata=dict(data)).write(b)
        rec = b.end()
        self._metadata_indexes.append(MetadataIndex(offset=self._pos, length=len(rec), name=name))
        self._write(rec)

    def add_message(
        self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int
    ) -> None:
        """The hot path: pack the record header, keep the bytes, note the index entry."""
        idx = self._index.get(channel_id)
        if idx is None:
            idx = self._index[channel_id] = []
        n = len(data)
        idx.append(log_time)
        idx.append(self._chunk_size)
        parts = self._parts
        parts.append(
            _MESSAGE.pack(
                OP_MESSAGE, _MESSAGE_FIXED + n, channel_id, sequence, log_time, publish_time
            )
        )
        parts.append(data)
        self._chunk_size += _MESSAGE.size + n
        if self._n_messages == 0 or log_time < self._t_start:
            self._t_start = log_time
        if log_time > self._t_end:
            self._t_end = log_time
        self._counts[channel_id] += 1
        self._n_messages += 1

    def add_encoded(
        self,
        channel_ids: tuple[int, ...],
        data: bytes,
        log_times: np.ndarray,
        offsets: np.ndarray,
    ) -> None:
        """Message records already encoded (``capture.step_records``): ``data`` holds rows
        of one record per channel in ``channel_ids``; ``log_times`` (n,) is each row's log
        time and ``offsets`` (n, channels) each record's offset in ``data``. The same chunk
        content and index entries as :meth:`add_message` of each record in turn."""
        n = len(log_times)
        if n == 0:
            return
        t = log_times.tolist()
        lo, hi = min(t), max(t)
        if self._n_messages == 0 or lo < self._t_start:
            self._t_start = lo
        if hi > self._t_end:
            self._t_end = hi
        entries = np.empty((n, 2), dtype=np.int64)
        entries[:, 0] = log_times
        for k, cid in enumerate(channel_ids):
            entries[:, 1] = offsets[:, k] + self._chunk_size
            idx = self._index.get(cid)
            if idx is None:
                idx = self._index[cid] = []
            idx += entries.ravel().tolist()
            self._counts[cid] += n
        self._parts.append(data)
        self._chunk_size += len(data)
        self._n_messages += n * len(channel_ids)

    def flush(self) -> None:
        """Close the open chunk (if it holds messages) and write its message indexes."""
        if not self._parts:
            return
        raw = b"".join(self._parts)
        # each channel's index is a flat list: log time, offset, log time, offset, ...
        t0 = min(min(idx[0::2]) for idx in self._index.values())
        t1 = max(max(idx[0::2]) for idx in self._index.values())
        compressed = self._zstd.compress(raw)
        chunk_at = self._pos
        # the chunk's head, its compressed records as they are (no copy into a record) and
        # its message indexes, handed to the file in one write
        head = _chunk_head(t0, t1, raw, len(compressed))
        out = [head, compressed]
        chunk_length = len(head) + len(compressed)
        offsets: dict[int, int] = {}
        index_at = at = chunk_at + chunk_length
        for cid in sorted(self._index):
            offsets[cid] = at
            out.append(_message_index(cid, self._index[cid]))
            at += len(out[-1])
        self._write(b"".join(out))
        self._chunk_indexes.append(
            ChunkIndex(
                message_start_time=t0,
                message_end_time=t1,
                chunk_start_offset=chunk_at,
                chunk_length=chunk_length,
                message_index_offsets=offsets,
                message_index_length=self._pos - index_at,
                compression="zstd",
                compressed_size=len(compressed),
                uncompressed_size=len(raw),
            )
        )
        self._parts = []
        self._chunk_size = 0
        self._index = {}

    def finish(self) -> None:
        """Close the last chunk, end the data section, write the summary and the footer."""
        if self._finished:
            return
        self.flush()
        self._record(DataEnd(data_section_crc=self._crc))
        summary_start = self._pos
        b = RecordBuilder()
        offsets: list[SummaryOffset] = []

        def group(opcode: int, records: list) -> None:
            if not records:
                return
            start = b.count
            for r in records:
                r.write(b)
            offsets.append(
                SummaryOffset(
                    group_opcode=opcode,
                    group_start=summary_start + start,
                    group_length=b.count - start,
                )
            )

        group(Opcode.SCHEMA, self._schemas)
        group(Opcode.CHANNEL, self._channels)
        group(
            Opcode.STATISTICS,
            [
                Statistics(
                    message_count=self._n_messages,
                    schema_count=len(self._schemas),
                    channel_count=len(self._channels),
                    attachment_count=0,
                    metadata_count=len(self._metadata_indexes),
                    chunk_count=len(self._chunk_indexes),
                    message_start_time=self._t_start,
                    message_end_time=self._t_end,
                    channel_message_counts=dict(self._counts),
                )
            ],
        )
        group(Opcode.CHUNK_INDEX, self._chunk_indexes)
        group(Opcode.METADATA_INDEX, self._metadata_indexes)
        summary_offset_start = summary_start + b.count
        for o in offsets:
            o.write(b)
        summary = b.end()
        footer_head = struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, summary_offset_start)
        crc = zlib.crc32(footer_head, zlib.crc32(summary))
        self._out.write(summary)
        fb = RecordBuilder()
        Footer(
            summary_start=summary_start,
            summary_offset_start=summary_offset_start,
            summary_crc=crc,
        ).write(fb)
        self._out.write(fb.end())
        self._out.write(MAGIC)
        self._finished = True
