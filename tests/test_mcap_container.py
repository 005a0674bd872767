"""write_mcap: the container read back by the mcap library's seeking and streaming readers,
record by record (chunks, message indexes, summary, summary offsets, CRCs)."""

import struct
import zlib
from io import BytesIO
from itertools import pairwise

import numpy as np
import pytest
import zstandard
from mcap.opcode import Opcode
from mcap.reader import NonSeekingReader, SeekingReader
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Message,
    MessageIndex,
    Metadata,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.stream_reader import StreamReader, breakup_chunk

from insproc.writers.mcap_container import ChannelMessages, write_mcap


def _channel(topic, schema, times_s, rng, min_len=5, max_len=200):
    """A channel with payloads of random bytes and random lengths."""
    lengths = rng.integers(min_len, max_len, len(times_s))
    offsets = np.concatenate([[0], np.cumsum(lengths)])
    data = rng.integers(0, 256, offsets[-1], dtype=np.uint8)
    return ChannelMessages(topic=topic, message_encoding="raw", schema=schema,
                           log_time_ns=np.round(np.asarray(times_s) * 1e9).astype(np.int64),
                           data=data, offsets=offsets, metadata={"kind": topic[1:]})


@pytest.fixture(scope="module")
def channels():
    rng = np.random.default_rng(7)
    schema_a = ("test.A", "jsonschema", b'{"type": "object"}')
    schema_b = ("test.B", "ros2msg", b"float64 x\n")
    return [
        _channel("/fast", schema_a, np.arange(0.0, 20.0, 0.05), rng),
        _channel("/slow", schema_b, np.arange(0.0, 20.0, 1.0), rng),  # ties with /fast
        _channel("/same_schema", schema_a, np.sort(rng.uniform(1.0, 19.0, 150)), rng),
        _channel("/big", schema_b, np.arange(0.5, 20.0, 2.5), rng, 3000, 9000),
    ]


def _expected(channels):
    """(topic, log_time, sequence, payload) in log time order, ties in channel order."""
    rows = []
    for ci, ch in enumerate(channels):
        for i, t in enumerate(ch.log_time_ns.tolist()):
            rows.append((t, ci, i, ch.topic, bytes(ch.data[ch.offsets[i]:ch.offsets[i + 1]])))
    rows.sort(key=lambda r: (r[0], r[1]))
    return [(topic, t, i, data) for t, _, i, topic, data in rows]


def _messages(reader, **kw):
    return [(c.topic, m.log_time, m.sequence, m.data)
            for _, c, m in reader.iter_messages(**kw)]


def _records(raw: bytes, offset: int):
    """The records of an MCAP file from ``offset`` on (chunks not opened)."""
    return StreamReader(BytesIO(raw[offset:]), skip_magic=True, emit_chunks=True).records


@pytest.fixture(scope="module")
def written(tmp_path_factory, channels):
    path = tmp_path_factory.mktemp("container") / "test.mcap"
    write_mcap(path, channels, profile="", library="test 1", chunk_size=4096,
               metadata={"origin": {"lat": "47.1", "lon": "8.5"}})
    return path


def test_both_readers_read_every_message_in_log_time_order(written, channels):
    want = _expected(channels)
    with open(written, "rb") as f:
        seeking = _messages(SeekingReader(f, validate_crcs=True))
    with open(written, "rb") as f:
        streaming = _messages(NonSeekingReader(f, validate_crcs=True))
    with open(written, "rb") as f:  # file order (no sorting by the reader)
        file_order = _messages(SeekingReader(f, validate_crcs=True), log_time_order=False)
    assert seeking == want
    assert streaming == want
    assert file_order == want
    for _, _, _, m in want:
        assert isinstance(m, bytes)
    with open(written, "rb") as f:
        assert all(m.publish_time == m.log_time for _, _, m in SeekingReader(f).iter_messages())


def test_indexed_reads_by_topic_and_time(written, channels):
    want = [r for r in _expected(channels)
            if r[0] in ("/slow", "/big") and 5e9 <= r[1] < 12e9]
    with open(written, "rb") as f:
        got = _messages(SeekingReader(f), topics=["/slow", "/big"], starting_at=5_000_000_000,
                        ending_before=12_000_000_000)
    assert got == want and got
    with open(written, "rb") as f:
        backwards = _messages(SeekingReader(f), reverse=True)
    assert backwards == _expected(channels)[::-1]


def test_summary_statistics_schemas_channels_metadata(written, channels):
    with open(written, "rb") as f:
        reader = SeekingReader(f)
        summary = reader.get_summary()
        header = reader.get_header()
        meta = list(reader.iter_metadata())
    assert header.library == "test 1" and header.profile == ""
    assert [(m.name, m.metadata) for m in meta] == [("origin", {"lat": "47.1", "lon": "8.5"})]
    stats = summary.statistics
    n = sum(len(ch) for ch in channels)
    assert stats.message_count == n
    assert stats.channel_message_counts == {i + 1: len(ch) for i, ch in enumerate(channels)}
    assert stats.schema_count == 2 and stats.channel_count == 4 and stats.metadata_count == 1
    assert stats.chunk_count == len(summary.chunk_indexes) > 10
    assert stats.message_start_time == 0
    assert stats.message_end_time == max(int(ch.log_time_ns.max()) for ch in channels)
    assert {c.topic: (c.schema_id, c.metadata) for c in summary.channels.values()} == {
        "/fast": (1, {"kind": "fast"}), "/slow": (2, {"kind": "slow"}),
        "/same_schema": (1, {"kind": "same_schema"}), "/big": (2, {"kind": "big"})}
    assert {s.id: (s.name, s.encoding, s.data) for s in summary.schemas.values()} == {
        1: ("test.A", "jsonschema", b'{"type": "object"}'),
        2: ("test.B", "ros2msg", b"float64 x\n")}
    # chunks cover disjoint, increasing time ranges
    ranges = [(ci.message_start_time, ci.message_end_time) for ci in summary.chunk_indexes]
    assert all(a[1] <= b[0] for a, b in pairwise(ranges))
    assert all(ci.compression == "zstd" for ci in summary.chunk_indexes)


def test_record_layout_chunks_message_indexes_and_crcs(written):
    raw = written.read_bytes()
    records = list(StreamReader(str(written), emit_chunks=True, validate_crcs=True).records)
    kinds = [type(r) for r in records]
    assert kinds[:2] == [Header, Metadata]
    data_end = kinds.index(DataEnd)
    first_chunk = kinds.index(Chunk)
    assert set(kinds[2:first_chunk]) == {Schema, Channel}
    assert set(kinds[first_chunk:data_end]) == {Chunk, MessageIndex}
    assert kinds[-1] == Footer
    footer = records[-1]
    # data section CRC: everything before the DataEnd record
    data_end_offset = footer.summary_start - (1 + 8 + 4)
    assert records[data_end].data_section_crc == zlib.crc32(raw[:data_end_offset])
    # summary CRC: summary start through the footer's summary_offset_start field
    footer_offset = len(raw) - 8 - (1 + 8 + 20)
    assert footer.summary_crc == zlib.crc32(raw[footer.summary_start:footer_offset + 1 + 8 + 16])

    summary = list(_records(raw, footer.summary_start))
    offsets = [r for r in summary if isinstance(r, SummaryOffset)]
    assert [o.group_opcode for o in offsets] == [Opcode.SCHEMA, Opcode.CHANNEL,
                                                 Opcode.STATISTICS, Opcode.CHUNK_INDEX,
                                                 Opcode.METADATA_INDEX]
    assert offsets[0].group_start == footer.summary_start
    assert raw[footer.summary_offset_start] == Opcode.SUMMARY_OFFSET
    for o in offsets:  # each group holds only records of its opcode, back to back
        pos = o.group_start
        while pos < o.group_start + o.group_length:
            assert raw[pos] == o.group_opcode
            pos += 9 + struct.unpack_from("<Q", raw, pos + 1)[0]
        assert pos == o.group_start + o.group_length
    assert sum(isinstance(r, Statistics) for r in summary) == 1

    # each chunk index points at its chunk and at message indexes whose entries point at
    # message records (in the uncompressed chunk) with that channel and log time
    for ci in [r for r in summary if isinstance(r, ChunkIndex)]:
        assert raw[ci.chunk_start_offset] == Opcode.CHUNK
        chunk = next(_records(raw, ci.chunk_start_offset))
        assert len(chunk.data) == ci.compressed_size
        inner = breakup_chunk(chunk, validate_crc=True)
        assert all(isinstance(m, Message) for m in inner)
        body = zstandard.decompress(chunk.data, max_output_size=chunk.uncompressed_size)
        assert len(body) == ci.uncompressed_size and zlib.crc32(body) == chunk.uncompressed_crc
        total = 0
        for cid, off in ci.message_index_offsets.items():
            assert raw[off] == Opcode.MESSAGE_INDEX
            index = next(_records(raw, off))
            assert index.channel_id == cid
            times = [t for t, _ in index.records]
            assert times == sorted(times)
            for t, rec_off in index.records:
                assert body[rec_off] == Opcode.MESSAGE
                ch, _, log_time = struct.unpack_from("<HIQ", body, rec_off + 9)
                assert (ch, log_time) == (cid, t)
            total += len(index.records)
        assert total == len(inner)
        end = max(ci.message_index_offsets.values())
        assert ci.message_index_length == end + 9 + struct.unpack_from("<Q", raw, end + 1)[0] \
            - (ci.chunk_start_offset + ci.chunk_length)


@pytest.mark.parametrize("compression", ["lz4", ""])
def test_other_compressions_read_back(tmp_path, channels, compression):
    path = tmp_path / "c.mcap"
    write_mcap(path, channels, compression=compression, chunk_size=50_000)
    with open(path, "rb") as f:
        reader = SeekingReader(f, validate_crcs=True)
        assert {ci.compression for ci in reader.get_summary().chunk_indexes} == {compression}
        assert _messages(reader) == _expected(channels)


def test_one_chunk_and_no_messages(tmp_path, channels):
    path = tmp_path / "one.mcap"
    write_mcap(path, channels)  # 1 MiB chunks: everything fits into one
    with open(path, "rb") as f:
        reader = SeekingReader(f, validate_crcs=True)
        assert len(reader.get_summary().chunk_indexes) == 1
        assert _messages(reader) == _expected(channels)
    empty = tmp_path / "empty.mcap"
    write_mcap(empty, [])
    for cls in (SeekingReader, NonSeekingReader):
        with open(empty, "rb") as f:
            assert list(cls(f, validate_crcs=True).iter_messages()) == []
    with open(empty, "rb") as f:
        assert SeekingReader(f).get_summary().statistics.message_count == 0


def test_negative_log_time_is_refused(tmp_path, channels):
    bad = ChannelMessages("/x", "raw", ("s", "", b""), np.array([-1]), np.zeros(1, np.uint8),
                          np.array([0, 1]))
    with pytest.raises(ValueError, match="unsigned"):
        write_mcap(tmp_path / "bad.mcap", [bad])
