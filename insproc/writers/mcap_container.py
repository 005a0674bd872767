"""An MCAP file from whole channels (or from one time window of them after another): indexed,
chunked, compressed, time ordered.

The mcap library's ``Writer`` builds every message record in Python (tens of microseconds
each); here the messages of all channels are merged by log time with one sort, message
records of a chunk are assembled by a compiled kernel from the channels' payload buffers, and
the message index of a chunk is one numpy array per channel. The few other records (header,
schemas, channels, metadata, chunk, chunk index, statistics, summary offsets, footer) are
written with the mcap library's record classes.

Layout (MCAP v0): magic, header, metadata, schemas, channels, then chunks each followed by
the message index records of its channels, data end (with the data section CRC); summary:
schemas, channels, statistics, chunk indexes, metadata index; summary offsets; footer (with
the summary CRC); magic. Chunks carry the CRC of their uncompressed records.
"""

from __future__ import annotations

import struct
import zlib
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.writer import MCAP0_MAGIC
from numba import njit

#: opcode, record length, channel id, sequence, log time, publish time
_MESSAGE_HEADER = 1 + 8 + 2 + 4 + 8 + 8
#: channel id, length of the entries, after the opcode and record length
_MESSAGE_INDEX_HEADER = struct.Struct("<BQHI")
DEFAULT_CHUNK_SIZE = 1 << 20


@dataclass
class ChannelMessages:
    """All messages of one channel: payload ``i`` is ``data[offsets[i]:offsets[i + 1]]``,
    logged (and published) at ``log_time_ns[i]``; ``schema`` is (name, encoding, data)."""

    topic: str
    message_encoding: str
    schema: tuple[str, str, bytes]
    log_time_ns: np.ndarray
    data: np.ndarray
    offsets: np.ndarray
    metadata: dict[str, str] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.log_time_ns)


def _compressor(compression: str):
    if compression == "zstd":
        import zstandard
        # level 1: twice as fast as the default 3 and about as small for these messages
        return zstandard.ZstdCompressor(level=1).compress
    if compression == "lz4":
        import lz4.frame
        return lz4.frame.compress
    if compression == "":
        return bytes
    raise ValueError(f"MCAP compression must be 'zstd', 'lz4' or '', not {compression!r}")


@njit(cache=True, inline="always")
def _put_le(buf, pos, value, nbytes):
    for k in range(nbytes):
        buf[pos + k] = (value >> (8 * k)) & 0xFF
    return pos + nbytes


@njit(cache=True, nogil=True)
def _message_headers(order, channel, channel_ids, sequence, log_time, lengths):
    """Message records of the messages ``order`` (indices into the per-message arrays), one
    after the other, with their payloads left for :func:`_copy_payloads`; returns the bytes
    and each record's offset in them."""
    total = 0
    for i in order:
        total += _MESSAGE_HEADER + lengths[i]
    out = np.empty(total, dtype=np.uint8)
    record_offsets = np.empty(len(order), dtype=np.int64)
    pos = 0
    for j in range(len(order)):
        i = order[j]
        record_offsets[j] = pos
        out[pos] = 0x05  # Opcode.MESSAGE
        pos = _put_le(out, pos + 1, _MESSAGE_HEADER - 9 + lengths[i], 8)
        pos = _put_le(out, pos, channel_ids[channel[i]], 2)
        pos = _put_le(out, pos, sequence[i], 4)
        pos = _put_le(out, pos, log_time[i], 8)
        pos = _put_le(out, pos, log_time[i], 8)
        pos += lengths[i]
    return out, record_offsets


@njit(cache=True, nogil=True)
def _copy_payloads(out, at, starts, lengths, payload):
    """Payload bytes ``payload[starts[j]:starts[j] + lengths[j]]`` of one channel's messages
    into ``out`` at ``at[j]``."""
    for j in range(len(at)):
        out[at[j]:at[j] + lengths[j]] = payload[starts[j]:starts[j] + lengths[j]]


def _message_records(order, channel, channel_ids, sequence, log_time, starts, lengths,
                     payloads):
    """Message records of the messages ``order`` (indices into the per-message arrays), one
    after the other; returns the bytes and each record's offset in them. The payloads are
    copied one channel at a time: a list of the channels' buffers handed to one kernel would
    be a numba typed list, whose methods numba compiles afresh in every process (0.4-0.8 s
    of CPU per solve)."""
    out, record_offsets = _message_headers(order, channel, channel_ids, sequence, log_time,
                                           lengths)
    on_channel = channel[order]
    for c in np.unique(on_channel).tolist():
        j = np.flatnonzero(on_channel == c)
        msgs = order[j]
        _copy_payloads(out, record_offsets[j] + _MESSAGE_HEADER, starts[msgs], lengths[msgs],
                       payloads[c])
    return out, record_offsets


def _pack(records: np.ndarray, compress) -> tuple[bytes, int, int]:
    """Compressed chunk records, their uncompressed size and CRC."""
    view = memoryview(records)
    return compress(view), len(records), zlib.crc32(view)


class _File:
    """Output stream that knows its offset and the CRC of everything written."""

    def __init__(self, fh):
        self.fh, self.offset, self.crc = fh, 0, 0

    def write(self, data) -> int:
        """Write ``data``; return the offset it starts at."""
        start = self.offset
        self.fh.write(data)
        self.crc = zlib.crc32(data, self.crc)
        self.offset += len(data)
        return start

    def record(self, rec: McapRecord) -> tuple[int, int]:
        """Write one record; return its offset and length."""
        builder = RecordBuilder()
        rec.write(builder)
        data = builder.end()
        return self.write(data), len(data)


def _message_index_records(channel_ids: np.ndarray, log_time: np.ndarray,
                           record_offsets: np.ndarray) -> list[tuple[int, bytes]]:
    """(channel id, Message Index record) per channel of a chunk whose messages, in time order,
    are on ``channel_ids`` at ``log_time`` with records at ``record_offsets``."""
    by_channel = np.argsort(channel_ids, kind="stable")  # keeps time order per channel
    ids, first = np.unique(channel_ids[by_channel], return_index=True)
    out = []
    for cid, sel in zip(ids.tolist(), np.split(by_channel, first[1:])):
        entries = np.empty((len(sel), 2), dtype="<u8")
        entries[:, 0], entries[:, 1] = log_time[sel], record_offsets[sel]
        body = entries.tobytes()
        head = _MESSAGE_INDEX_HEADER.pack(Opcode.MESSAGE_INDEX, 2 + 4 + len(body), cid, len(body))
        out.append((cid, head + body))
    return out


def write_mcap(path: str | Path, channels: list[ChannelMessages], profile: str = "",
               library: str = "", metadata: dict[str, dict[str, str]] | None = None,
               compression: str = "zstd", chunk_size: int = DEFAULT_CHUNK_SIZE) -> None:
    """Write ``channels`` (ids 1, 2, ... in this order; schemas numbered as first used) and the
    named ``metadata`` records as an MCAP file with messages of all channels merged in log
    time order (ties in channel order) in chunks of about ``chunk_size`` uncompressed bytes.

    ``compression``: ``"zstd"``, ``"lz4"`` or ``""`` (none). Message sequence numbers count
    per channel from 0. (One window of :class:`McapStream`.)
    """
    with open(path, "wb") as fh:
        stream = McapStream(fh, profile, library, metadata, compression, chunk_size)
        stream.add(channels)
        stream.finish()


class McapStream:
    """An MCAP file written one time window after another (:meth:`add`, then :meth:`finish`),
    so that a long log's messages need not all be in memory at once: each window's messages
    are merged in log time order and chunked as :func:`write_mcap` does (windows in time
    order give a file in time order; chunk indexes carry each chunk's time range anyway).
    A channel is known by its topic; it is declared (its schema and channel records) before
    the first window that has it, and its sequence numbers go on from window to window. With
    one window the file is the one :func:`write_mcap` writes."""

    def __init__(self, fh, profile: str = "", library: str = "",
                 metadata: dict[str, dict[str, str]] | None = None, compression: str = "zstd",
                 chunk_size: int = DEFAULT_CHUNK_SIZE):
        self.metadata = metadata or {}
        self.compression, self.chunk_size = compression, chunk_size
        self.compress = _compressor(compression)
        self.out = _File(fh)
        self.schema_ids: dict[tuple, int] = {}
        self.schemas: list[Schema] = []
        self.channel_records: list[Channel] = []
        self.channel_ids: dict[str, int] = {}
        self.message_counts: dict[int, int] = {}
        self.chunk_indexes: list[ChunkIndex] = []
        self.time_range: tuple[int, int] | None = None
        self.out.write(MCAP0_MAGIC)
        self.out.record(Header(profile=profile, library=library))
        self.metadata_indexes = []
        for name, values in self.metadata.items():
            offset, length = self.out.record(Metadata(name=name, metadata=dict(values)))
            self.metadata_indexes.append(MetadataIndex(offset=offset, length=length, name=name))

    def _declare(self, channels: list[ChannelMessages]) -> None:
        """Schema and channel records of the channels not seen before (schemas first)."""
        new_schemas, new_channels = [], []
        for ch in channels:
            if ch.topic in self.channel_ids:
                continue
            if ch.schema not in self.schema_ids:
                self.schema_ids[ch.schema] = len(self.schema_ids) + 1
                name, encoding, data = ch.schema
                new_schemas.append(Schema(id=self.schema_ids[ch.schema], name=name,
                                          encoding=encoding, data=data))
            cid = self.channel_ids[ch.topic] = len(self.channel_ids) + 1
            self.message_counts[cid] = 0
            new_channels.append(Channel(id=cid, topic=ch.topic,
                                        message_encoding=ch.message_encoding,
                                        schema_id=self.schema_ids[ch.schema],
                                        metadata=dict(ch.metadata)))
        for rec in new_schemas + new_channels:
            self.out.record(rec)
        self.schemas += new_schemas
        self.channel_records += new_channels

    def add(self, channels: list[ChannelMessages]) -> None:
        """Write the messages of one time window (every one later than those written before)."""
        self._declare(channels)
        out, compression = self.out, self.compression
        counts = np.array([len(ch) for ch in channels], dtype=np.int64)
        channel = np.repeat(np.arange(len(channels)), counts)
        log_time = np.concatenate([np.asarray(ch.log_time_ns, dtype=np.int64)
                                   for ch in channels] + [np.zeros(0, np.int64)])
        if np.any(log_time < 0):
            raise ValueError("MCAP log times are unsigned: negative log_time_ns")
        channel_ids = np.array([self.channel_ids[ch.topic] for ch in channels], dtype=np.int64)
        sequence = np.concatenate([np.arange(n, dtype=np.int64) + self.message_counts[cid]
                                   for n, cid in zip(counts, channel_ids)]
                                  + [np.zeros(0, np.int64)])
        for n, cid in zip(counts.tolist(), channel_ids.tolist()):
            self.message_counts[cid] += n
        if len(log_time):
            lo, hi = int(log_time.min()), int(log_time.max())
            if self.time_range is not None:
                lo, hi = min(lo, self.time_range[0]), max(hi, self.time_range[1])
            self.time_range = (lo, hi)
        starts = np.concatenate([np.asarray(ch.offsets[:-1], dtype=np.int64) for ch in channels]
                                + [np.zeros(0, np.int64)])
        lengths = np.concatenate([np.diff(np.asarray(ch.offsets, dtype=np.int64))
                                  for ch in channels] + [np.zeros(0, np.int64)])
        payloads = [np.ascontiguousarray(ch.data, dtype=np.uint8) for ch in channels]

        order = np.argsort(log_time, kind="stable")
        record_end = np.cumsum(_MESSAGE_HEADER + lengths[order])
        window = (record_end - (_MESSAGE_HEADER + lengths[order])) // max(int(self.chunk_size), 1)
        bounds = np.flatnonzero(np.diff(window)) + 1

        def write_chunk(sel, record_offsets, packing):
            packed, size, crc = packing.result()
            t = log_time[sel]
            chunk = Chunk(compression=compression, data=packed,
                          message_start_time=int(t.min()), message_end_time=int(t.max()),
                          uncompressed_crc=crc, uncompressed_size=size)
            chunk_start, chunk_length = out.record(chunk)
            index_start = out.offset
            index_offsets = {}
            for cid, rec in _message_index_records(channel_ids[channel[sel]], t,
                                                   record_offsets):
                index_offsets[cid] = out.write(rec)
            self.chunk_indexes.append(ChunkIndex(
                message_start_time=chunk.message_start_time,
                message_end_time=chunk.message_end_time, chunk_start_offset=chunk_start,
                chunk_length=chunk_length, message_index_offsets=index_offsets,
                message_index_length=out.offset - index_start, compression=compression,
                compressed_size=len(packed), uncompressed_size=size))

        # a chunk is compressed (zstd and zlib release the GIL) while the next one is assembled
        with ThreadPoolExecutor(max_workers=1) as pool:
            pending = None
            for sel in np.split(order, bounds) if len(order) else []:
                records, record_offsets = _message_records(sel, channel, channel_ids, sequence,
                                                           log_time, starts, lengths, payloads)
                packing = pool.submit(_pack, records, self.compress)
                if pending is not None:
                    write_chunk(*pending)
                pending = (sel, record_offsets, packing)
            if pending is not None:
                write_chunk(*pending)

    def finish(self) -> None:
        """Data end, the summary section and the footer."""
        out = self.out
        out.record(DataEnd(data_section_crc=out.crc))
        summary_start = out.offset
        out.crc = 0  # the summary CRC covers the summary section on, through the footer fields
        first, last = self.time_range or (0, 0)
        statistics = Statistics(
            message_count=sum(self.message_counts.values()), schema_count=len(self.schemas),
            channel_count=len(self.channel_records), attachment_count=0,
            metadata_count=len(self.metadata), chunk_count=len(self.chunk_indexes),
            message_start_time=first, message_end_time=last,
            channel_message_counts={cid: n for cid, n in self.message_counts.items() if n})
        groups = [(Opcode.SCHEMA, self.schemas), (Opcode.CHANNEL, self.channel_records),
                  (Opcode.STATISTICS, [statistics]), (Opcode.CHUNK_INDEX, self.chunk_indexes),
                  (Opcode.METADATA_INDEX, self.metadata_indexes)]
        offsets = []
        for opcode, records in groups:
            if records:
                group_start = out.offset
                for rec in records:
                    out.record(rec)
                offsets.append(SummaryOffset(group_opcode=opcode, group_start=group_start,
                                             group_length=out.offset - group_start))
        summary_offset_start = out.offset
        for rec in offsets:
            out.record(rec)
        footer_fields = struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, summary_start,
                                    summary_offset_start)
        out.record(Footer(summary_start=summary_start, summary_offset_start=summary_offset_start,
                          summary_crc=zlib.crc32(footer_fields, out.crc)))
        out.write(MCAP0_MAGIC)
