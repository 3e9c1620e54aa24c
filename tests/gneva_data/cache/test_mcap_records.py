"""gneva_data.cache.mcap_records: the hand-written chunk reader agrees with the mcap library.

For MCAP files written by gneva's shard writer (several chunk sizes) and by
``mcap.writer.Writer`` (zstd and uncompressed chunks), every message that
:func:`read_chunk_messages` returns is compared with what ``mcap.reader.make_reader``
(a ``SeekingReader``) and the file's own chunk and message indexes say: its chunk and that
chunk's file offset, its channel, its log time, its offset in the decompressed chunk and its
bytes.
"""

from __future__ import annotations

import io
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Chunk, MessageIndex
from mcap.writer import CompressionType, IndexType, Writer

from gneva_data.cache import shards
from gneva_data.cache.codec import (
    MESSAGE_ENCODING,
    SCHEMA_ENCODING,
    SCHEMA_NAME,
    SCHEMA_VERSION,
    encode_sample,
    schema_json,
)
from gneva_data.cache.mcap_records import (
    ChunkTable,
    chunk_messages,
    read_chunk_messages,
    read_summary,
)
from gneva_data.errors import CorruptShardError
from gneva_data.testing import random_sample

#: Bytes before a message's data in its record: opcode (1) + length (8) + channel (2) +
#: sequence (4) + log_time (8) + publish_time (8).
MESSAGE_DATA_OFFSET = 31


def _payloads(n: int) -> list[bytes]:
    rng = np.random.default_rng(7)
    return [
        encode_sample(random_sample(rng, sample_id=f"interaction/train/DR_T/{i}/1"))
        for i in range(n)
    ]


def _gneva_shard(path: Path, n: int, chunk_bytes: int) -> Path:
    rng = np.random.default_rng(7)
    with shards.McapShardWriter(path, chunk_bytes=chunk_bytes) as w:
        for i in range(n):
            w.write(random_sample(rng, sample_id=f"interaction/train/DR_T/{i}/1"))
    return path


def _library_file(path: Path, n: int, chunk_bytes: int, compression: CompressionType) -> Path:
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=chunk_bytes, compression=compression, index_types=IndexType.ALL)
        w.start(profile="", library="test")
        sid = w.register_schema(SCHEMA_NAME, SCHEMA_ENCODING, schema_json())
        ch = w.register_channel(
            shards.TOPIC, MESSAGE_ENCODING, sid, metadata={"schema_version": str(SCHEMA_VERSION)}
        )
        for t, p in enumerate(_payloads(n)):
            w.add_message(ch, log_time=t, data=p, publish_time=t, sequence=t)
        w.finish()
    return path


FILES = [
    pytest.param(lambda p: _gneva_shard(p, 0, shards.MCAP_CHUNK_BYTES), id="gneva-empty"),
    pytest.param(lambda p: _gneva_shard(p, 1, shards.MCAP_CHUNK_BYTES), id="gneva-one"),
    pytest.param(lambda p: _gneva_shard(p, 30, 100), id="gneva-chunk-per-message"),
    pytest.param(lambda p: _gneva_shard(p, 120, shards.MCAP_CHUNK_BYTES), id="gneva-default"),
    pytest.param(lambda p: _gneva_shard(p, 60, 1 << 20), id="gneva-one-chunk"),
    pytest.param(lambda p: _gneva_shard(p, 60, 16 * 1024), id="gneva-16KiB"),
    pytest.param(lambda p: _library_file(p, 50, 20_000, CompressionType.ZSTD), id="library-zstd"),
    pytest.param(
        lambda p: _library_file(p, 50, 40_000, CompressionType.NONE), id="library-uncompressed"
    ),
]


def _data_offset(view: memoryview) -> int:
    """Offset of ``view`` in the buffer it is a view of."""
    base = np.frombuffer(view.obj, np.uint8).ctypes.data  # type: ignore[arg-type]
    return int(np.frombuffer(view, np.uint8).ctypes.data - base)


def _records_at(blob: bytes, offset: int, length: int) -> list[object]:
    """The chunk / message index records in ``blob[offset : offset + length]`` (mcap's parsers)."""
    readers = {Opcode.CHUNK: Chunk.read, Opcode.MESSAGE_INDEX: MessageIndex.read}
    out: list[object] = []
    stream = ReadDataStream(io.BytesIO(blob[offset : offset + length]))
    while stream.count < length:
        opcode, size = stream.read1(), stream.read8()
        body = ReadDataStream(io.BytesIO(stream.read(size)))
        out.append(readers[opcode](body) if opcode in readers else opcode)
    return out


def _decompressed(chunk: Chunk) -> bytes:
    if chunk.compression == "zstd":
        return zstandard.decompress(chunk.data, chunk.uncompressed_size)
    assert chunk.compression == ""
    return bytes(chunk.data)


@pytest.mark.parametrize("make", FILES)
def test_every_message_matches_the_seeking_reader(tmp_path: Path, make: object) -> None:
    path = make(tmp_path / "f.mcap")  # type: ignore[operator]
    blob = path.read_bytes()
    with open(path, "rb") as f:
        summary, summary_start = read_summary(f, str(path))
        table = ChunkTable.from_summary(summary, summary_start, str(path))
        dctx = zstandard.ZstdDecompressor()
        ours = {
            k: read_chunk_messages(f, table, k, dctx, str(path)) for k in range(len(table.start))
        }
        f.seek(0)
        theirs = [(c.id, c.topic, m) for _, c, m in make_reader(f).iter_messages()]
    assert table.count == len(theirs) == sum(len(m) for m in ours.values())
    assert [m.log_time for _, _, m in theirs] == list(range(table.count))

    # the file's chunk indexes, in log-time order, are the table's chunks
    cis = sorted(summary.chunk_indexes, key=lambda c: c.message_start_time)
    assert [c.chunk_start_offset for c in cis] == table.offset.tolist()
    assert [c.chunk_length for c in cis] == table.length.tolist()

    found = 0
    for k, ci in enumerate(cis):
        (chunk,) = _records_at(blob, ci.chunk_start_offset, ci.chunk_length)
        assert isinstance(chunk, Chunk)
        data = _decompressed(chunk)
        for channel_id, index_offset in ci.message_index_offsets.items():
            length = ci.message_index_length
            (index,) = [
                r
                for r in _records_at(blob, index_offset, length)
                if isinstance(r, MessageIndex) and r.channel_id == channel_id
            ]
            for log_time, offset in index.records:
                got = ours[k][log_time]  # in chunk k, under its log time
                assert table.chunk_of(log_time) == k
                assert _data_offset(got) == offset + MESSAGE_DATA_OFFSET
                assert got.obj == data  # a view of the decompressed chunk
                cid, topic, msg = theirs[log_time]
                assert (cid, topic) == (channel_id, shards.TOPIC)
                assert (msg.log_time, msg.publish_time, msg.sequence) == (log_time,) * 3
                assert bytes(got) == msg.data
                found += 1
    assert found == table.count


@pytest.mark.parametrize("make", FILES[3:4])
def test_shard_reader_returns_the_library_messages(tmp_path: Path, make: object) -> None:
    path = make(tmp_path / "f.mcap")  # type: ignore[operator]
    with open(path, "rb") as f:
        theirs = [m.data for _, _, m in make_reader(f).iter_messages()]
    with shards.ShardReader(path) as r:
        order = np.random.default_rng(0).permutation(len(r))
        assert {int(p): r.read_payload(int(p)) for p in order} == dict(enumerate(theirs))


def test_unsupported_chunk_compression_is_a_corrupt_shard(tmp_path: Path) -> None:
    pytest.importorskip("lz4")
    path = _library_file(tmp_path / "lz4.mcap", 5, 1 << 20, CompressionType.LZ4)
    with open(path, "rb") as f:
        summary, start = read_summary(f, "lz4.mcap")
        table = ChunkTable.from_summary(summary, start, "lz4.mcap")
        with pytest.raises(CorruptShardError, match="unsupported compression lz4"):
            read_chunk_messages(f, table, 0, zstandard.ZstdDecompressor(), "lz4.mcap")


def test_a_damaged_chunk_is_a_corrupt_shard(tmp_path: Path) -> None:
    path = _gneva_shard(tmp_path / "d.mcap", 3, 1 << 20)
    with open(path, "rb") as f:
        summary, start = read_summary(f, "d.mcap")
        table = ChunkTable.from_summary(summary, start, "d.mcap")
    blob = bytearray(path.read_bytes())
    blob[int(table.offset[0]) + int(table.length[0]) - 5] ^= 0xFF  # inside the zstd frame
    path.write_bytes(bytes(blob))
    with open(path, "rb") as f, pytest.raises(CorruptShardError, match="chunk 0 at byte"):
        read_chunk_messages(f, table, 0, zstandard.ZstdDecompressor(), "d.mcap")


def _flip_every_bit(path: Path, name: str, first: int, end: int, *, zero_crc: bool) -> Counter:
    """Flip every bit of bytes ``first:end`` of chunk 0: the same messages or a corrupt shard."""
    with open(path, "rb") as f:
        summary, start = read_summary(f, name)
        table = ChunkTable.from_summary(summary, start, name)
        good = read_chunk_messages(f, table, 0, zstandard.ZstdDecompressor(), name)
    expected = {t: bytes(v) for t, v in good.items()}
    offset, length = int(table.offset[0]), int(table.length[0])
    chunk = bytearray(path.read_bytes()[offset : offset + length])
    if zero_crc:  # the CRC is optional: with 0 nothing checks the records
        chunk[33:37] = bytes(4)
    outcomes: Counter = Counter()
    for pos in range(first, min(end, length)):
        for bit in range(8):
            raw = bytearray(chunk)
            raw[pos] ^= 1 << bit
            try:
                got = chunk_messages(bytes(raw), table, 0, zstandard.ZstdDecompressor(), name)
            except CorruptShardError:
                outcomes["corrupt"] += 1
                continue
            outcomes["same" if {t: bytes(v) for t, v in got.items()} == expected else "other"] += 1
    return outcomes


@pytest.mark.parametrize(
    ("make", "zero_crc"),
    [
        pytest.param(lambda p: _gneva_shard(p, 3, 1 << 20), False, id="gneva-zstd"),
        pytest.param(
            lambda p: _library_file(p, 3, 1 << 20, CompressionType.NONE), True, id="none-no-crc"
        ),
    ],
)
def test_every_bit_flip_of_a_chunk_header_is_reported(
    tmp_path: Path, make: object, zero_crc: bool
) -> None:
    """Lengths that overrun the chunk (compression name, records, a message) are a corrupt
    shard, not a ``struct.error``; the header's times change nothing that is returned."""
    path = make(tmp_path / "c.mcap")  # type: ignore[operator]
    # opcode, length, times, sizes, CRC, compression name, records length, first records
    outcomes = _flip_every_bit(path, "c.mcap", 0, 120, zero_crc=zero_crc)
    assert outcomes["corrupt"] > 0 and outcomes["same"] > 0, outcomes
    if not zero_crc:  # zstd + CRC: no flip returns other messages
        assert outcomes["other"] == 0, outcomes
