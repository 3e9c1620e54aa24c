"""MCAP / Parquet shard writers and random-access readers."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from mcap.writer import Writer

from gneva_data.cache import shards
from gneva_data.cache.codec import encode_sample
from gneva_data.cache.shards import (
    ShardFormat,
    ShardReader,
    format_from_path,
    open_shard_writer,
    write_shard,
)
from gneva_data.errors import CacheError, CorruptShardError
from gneva_data.sample import Sample
from gneva_data.testing import random_sample

FORMATS = [
    pytest.param(ShardFormat.MCAP, id="mcap"),
    pytest.param(ShardFormat.PARQUET, id="parquet"),
]


def _samples(n: int, seed: int = 0) -> list[Sample]:
    rng = np.random.default_rng(seed)
    return [
        random_sample(
            rng, sample_id=f"interaction/train/DR_T/{i}/1", future_steps=None if i % 7 == 3 else 30
        )
        for i in range(n)
    ]


@pytest.fixture(scope="module")
def samples() -> list[Sample]:
    # enough for many MCAP chunks and several Parquet row groups
    return _samples(150)


def _write(path: Path, samples: list[Sample], fmt: ShardFormat) -> Path:
    with open_shard_writer(path, fmt) as w:
        positions = [w.write(s) for s in samples]
    assert positions == list(range(len(samples)))
    return path


@pytest.mark.parametrize("fmt", FORMATS)
def test_write_read_all_equal(tmp_path: Path, samples: list[Sample], fmt: ShardFormat) -> None:
    path = _write(tmp_path / f"a.{fmt}", samples, fmt)
    with ShardReader(path) as r:
        assert r.format is fmt
        assert len(r) == len(samples)
        for p, s in enumerate(samples):
            assert r.read(p, s.sample_id).equals(s)
        got = list(r.iter_samples())
    assert len(got) == len(samples)
    assert all(a.equals(b) for a, b in zip(got, samples))


@pytest.mark.parametrize("fmt", FORMATS)
def test_random_access_order_independent(
    tmp_path: Path, samples: list[Sample], fmt: ShardFormat
) -> None:
    path = _write(tmp_path / f"a.{fmt}", samples, fmt)
    order = np.random.default_rng(9).permutation(len(samples))
    with ShardReader(path) as r:
        for p in np.concatenate([order, order[::-1]]):
            assert r.read(int(p)).sample_id == samples[p].sample_id
        assert r.read(int(order[0])).equals(samples[order[0]])


def test_mcap_has_several_chunks_and_is_self_describing(
    tmp_path: Path, samples: list[Sample]
) -> None:
    from mcap.reader import make_reader

    path = _write(tmp_path / "a.mcap", samples, ShardFormat.MCAP)
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and len(summary.chunk_indexes) > 5
    assert {c.compression for c in summary.chunk_indexes} == {"zstd"}
    (schema,) = summary.schemas.values()
    assert schema.name == "gneva.Sample" and b"agent_xy" in schema.data
    (channel,) = summary.channels.values()
    assert channel.topic == "/gneva/sample" and channel.message_encoding == "gneva-ndarray-v2"
    # the standard mcap reader sees one message per sample, log_time = position
    with open(path, "rb") as f:
        msgs = list(make_reader(f).iter_messages())
    assert [m.log_time for _, _, m in msgs] == list(range(len(samples)))
    assert msgs[5][2].data == encode_sample(samples[5])


@pytest.mark.parametrize("fmt", FORMATS)
def test_read_payload_and_out_of_range(
    tmp_path: Path, samples: list[Sample], fmt: ShardFormat
) -> None:
    path = _write(tmp_path / f"a.{fmt}", samples[:10], fmt)
    with ShardReader(path) as r:
        assert r.read_payload(4) == encode_sample(samples[4])
        with pytest.raises(IndexError):
            r.read(10)
        with pytest.raises(CorruptShardError, match="holds sample"):
            r.read(3, samples[4].sample_id)


@pytest.mark.parametrize("fmt", FORMATS)
@pytest.mark.parametrize("cut", [1, 5, 64], ids=lambda c: f"cut{c}")
def test_truncated_shard_raises_naming_shard(
    tmp_path: Path, samples: list[Sample], fmt: ShardFormat, cut: int
) -> None:
    path = _write(tmp_path / f"broken.{fmt}", samples[:40], fmt)
    data = path.read_bytes()
    path.write_bytes(data[:-cut])
    with pytest.raises(CorruptShardError, match="broken") as e:
        with ShardReader(path) as r:
            for p in range(len(r)):
                r.read(p)
    assert e.value.shard == str(path)


@pytest.mark.parametrize("fmt", FORMATS)
def test_truncated_to_half_raises(tmp_path: Path, samples: list[Sample], fmt: ShardFormat) -> None:
    path = _write(tmp_path / f"half.{fmt}", samples[:40], fmt)
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(CorruptShardError, match="half"):
        ShardReader(path)


@pytest.mark.parametrize("fmt", FORMATS)
def test_flipped_byte_in_data_detected_by_reader(
    tmp_path: Path, samples: list[Sample], fmt: ShardFormat
) -> None:
    path = _write(tmp_path / f"flip.{fmt}", samples[:40], fmt)
    data = bytearray(path.read_bytes())
    data[len(data) // 3] ^= 0xFF  # inside the compressed sample data
    path.write_bytes(bytes(data))
    with pytest.raises(CorruptShardError, match="flip") as e:
        with ShardReader(path) as r:
            for p, s in enumerate(samples[:40]):
                r.read(p, s.sample_id)
    assert e.value.sample_id is not None and e.value.sample_id.startswith("interaction/")


def test_mcap_bad_start_magic(tmp_path: Path, samples: list[Sample]) -> None:
    path = _write(tmp_path / "m.mcap", samples[:5], ShardFormat.MCAP)
    data = bytearray(path.read_bytes())
    data[1] = ord("X")
    path.write_bytes(bytes(data))
    with pytest.raises(CorruptShardError, match="magic"):
        ShardReader(path)


def test_mcap_summary_corruption_detected(tmp_path: Path, samples: list[Sample]) -> None:
    path = _write(tmp_path / "s.mcap", samples[:20], ShardFormat.MCAP)
    data = bytearray(path.read_bytes())
    data[-60] ^= 0x01  # inside the summary section (summary offsets / statistics)
    path.write_bytes(bytes(data))
    with pytest.raises(CorruptShardError, match="summary"):
        ShardReader(path)


def test_foreign_mcap_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "other.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("foo.Bar", "jsonschema", b"{}")
        ch = w.register_channel("/foo", "json", sid)
        w.add_message(ch, log_time=0, data=b"{}", publish_time=0)
        w.finish()
    with pytest.raises(CacheError, match="not a gneva shard"):
        ShardReader(path)


def test_missing_file_and_tmp_names(tmp_path: Path) -> None:
    with pytest.raises(CacheError, match="cannot open"):
        ShardReader(tmp_path / "nope.mcap")
    with pytest.raises(CacheError, match="temporary"):
        format_from_path(tmp_path / "a.mcap.tmp-123")
    assert format_from_path(Path("x/part-1.parquet")) is ShardFormat.PARQUET


@pytest.mark.parametrize("fmt", FORMATS)
def test_write_shard_renames_and_reports_sizes(
    tmp_path: Path, samples: list[Sample], fmt: ShardFormat
) -> None:
    path = tmp_path / f"w.{fmt}"
    sizes = write_shard(path, samples[:12], fmt)
    assert sizes == [len(encode_sample(s)) for s in samples[:12]]
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]
    with ShardReader(path) as r:
        assert len(r) == 12


@pytest.mark.parametrize("fmt", FORMATS)
def test_empty_shard(tmp_path: Path, fmt: ShardFormat) -> None:
    path = _write(tmp_path / f"e.{fmt}", [], fmt)
    with ShardReader(path) as r:
        assert len(r) == 0
        assert list(r.iter_samples()) == []


def test_writer_closed_refuses(tmp_path: Path, samples: list[Sample]) -> None:
    w = open_shard_writer(tmp_path / "c.mcap", ShardFormat.MCAP)
    w.close()
    with pytest.raises(CacheError, match="closed"):
        w.write(samples[0])


def test_unchunked_mcap_is_refused(tmp_path: Path, samples: list[Sample]) -> None:
    from gneva_data.cache.codec import MESSAGE_ENCODING, SCHEMA_ENCODING, SCHEMA_NAME, schema_json

    path = tmp_path / "flat.mcap"
    with open(path, "wb") as f:
        w = Writer(f, use_chunking=False)
        w.start()
        sid = w.register_schema(SCHEMA_NAME, SCHEMA_ENCODING, schema_json())
        ch = w.register_channel(shards.TOPIC, MESSAGE_ENCODING, sid)
        w.add_message(ch, log_time=0, data=encode_sample(samples[0]), publish_time=0)
        w.finish()
    with pytest.raises(CorruptShardError, match="chunk"):
        ShardReader(path)


@pytest.mark.parametrize(
    "n, chunk_bytes",
    [
        pytest.param(0, shards.MCAP_CHUNK_BYTES, id="empty"),
        pytest.param(1, shards.MCAP_CHUNK_BYTES, id="one"),
        pytest.param(40, 100, id="chunk-per-message"),
        pytest.param(40, 16 * 1024, id="16KiB"),
        pytest.param(150, shards.MCAP_CHUNK_BYTES, id="default"),
        pytest.param(150, 1 << 20, id="one-chunk"),
    ],
)
def test_fast_mcap_writer_writes_what_the_mcap_library_writes(
    samples: list[Sample], n: int, chunk_bytes: int
) -> None:
    """gneva's MCAP writer gives the bytes of ``mcap.writer.Writer`` with the same settings."""
    import io

    from mcap.reader import make_reader
    from mcap.writer import CompressionType, IndexType

    from gneva_data.cache.codec import (
        MESSAGE_ENCODING,
        SCHEMA_ENCODING,
        SCHEMA_NAME,
        SCHEMA_VERSION,
        schema_json,
    )

    payloads = [encode_sample(s) for s in samples[:n]]
    meta = {"schema_version": str(SCHEMA_VERSION)}
    ref = io.BytesIO()
    w = Writer(ref, chunk_size=chunk_bytes, compression=CompressionType.ZSTD,
               index_types=IndexType.ALL)  # fmt: skip
    w.start(profile="", library="gneva")
    schema_id = w.register_schema(SCHEMA_NAME, SCHEMA_ENCODING, schema_json())
    channel = w.register_channel(shards.TOPIC, MESSAGE_ENCODING, schema_id, metadata=meta)
    for i, p in enumerate(payloads):
        w.add_message(channel, log_time=i, data=p, publish_time=i, sequence=i)
    w.finish()
    ours = io.BytesIO()
    fast = shards.McapFileWriter(
        ours,
        chunk_bytes=chunk_bytes,
        library="gneva",
        schema=(SCHEMA_NAME, SCHEMA_ENCODING, schema_json()),
        channel=(shards.TOPIC, MESSAGE_ENCODING, meta),
    )
    for i, p in enumerate(payloads):
        fast.add(i, p)
    fast.finish()
    assert ours.getvalue() == ref.getvalue()
    # and the library reads it back, message for message
    ours.seek(0)
    got = [(m.log_time, m.data) for _, _, m in make_reader(ours).iter_messages()]
    assert got == list(enumerate(payloads))


def test_shard_chunks_use_the_shard_zstd_level(tmp_path: Path, samples: list[Sample]) -> None:
    """A shard is McapFileWriter's file at MCAP_ZSTD_LEVEL (not the library's 3), read the same."""
    import io

    from mcap.reader import make_reader

    from gneva_data.cache.codec import (
        MESSAGE_ENCODING,
        SCHEMA_ENCODING,
        SCHEMA_NAME,
        SCHEMA_VERSION,
        schema_json,
    )

    path = _write(tmp_path / "s.mcap", samples[:30], ShardFormat.MCAP)
    payloads = [encode_sample(s) for s in samples[:30]]
    files = {}
    for level in (shards.MCAP_ZSTD_LEVEL, 3):
        out = io.BytesIO()
        w = shards.McapFileWriter(
            out,
            chunk_bytes=shards.MCAP_CHUNK_BYTES,
            library="gneva",
            schema=(SCHEMA_NAME, SCHEMA_ENCODING, schema_json()),
            channel=(shards.TOPIC, MESSAGE_ENCODING, {"schema_version": str(SCHEMA_VERSION)}),
            level=level,
        )
        for i, payload in enumerate(payloads):
            w.add(i, payload)
        w.finish()
        files[level] = out.getvalue()
    assert path.read_bytes() == files[shards.MCAP_ZSTD_LEVEL]
    assert shards.MCAP_ZSTD_LEVEL == 3 or files[3] != files[shards.MCAP_ZSTD_LEVEL]
    with open(path, "rb") as f:
        got = [m.data for _, _, m in make_reader(f).iter_messages()]
    assert got == payloads


# ------------------------------------------------------------------ chunk cache (issue 21)
def _damage_chunk_in_place(path: Path, reader: ShardReader, k: int) -> None:
    """Flip a byte inside chunk ``k``'s zstd frame, writing the file in place (same inode)."""
    at = int(reader._mcap.offset[k]) + int(reader._mcap.length[k]) - 5
    with open(path, "r+b") as f:
        f.seek(at)
        byte = f.read(1)
        f.seek(at)
        f.write(bytes([byte[0] ^ 0xFF]))


def test_default_chunking_is_one_sample_per_chunk(tmp_path: Path, samples: list[Sample]) -> None:
    path = _write(tmp_path / "one.mcap", samples[:20], ShardFormat.MCAP)
    with ShardReader(path) as r:
        assert r.num_chunks == 20
        assert r.chunk_numbers(np.arange(20)).tolist() == list(range(20))


def test_chunk_cache_serves_verified_chunks_and_counts(
    tmp_path: Path, samples: list[Sample]
) -> None:
    path = tmp_path / "big.mcap"
    with shards.McapShardWriter(path, chunk_bytes=1 << 20) as w:  # one chunk for all
        for s in samples[:30]:
            w.write(s)
    cache = shards.ChunkCache(max_chunks=2)
    with ShardReader(path, chunk_cache=cache) as r:
        assert r.num_chunks == 1
        for p in range(30):
            assert r.read(p, samples[p].sample_id).equals(samples[p])
        assert (cache.misses, cache.hits, len(cache)) == (1, 29, 1)
        # a decoded sample is a private copy: writing to it leaves the cached chunk as it was
        got = r.read(3)
        got.agent_xy[:] = 1e6
        assert r.read(3).equals(samples[3])
    assert len(cache) == 0  # closing a reader drops its file's entries


def test_chunk_cache_limits(tmp_path: Path, samples: list[Sample]) -> None:
    path = _write(tmp_path / "lim.mcap", samples[:12], ShardFormat.MCAP)
    cache = shards.ChunkCache(max_chunks=3)
    with ShardReader(path, chunk_cache=cache) as r:
        for p in range(12):
            r.read(p)
        assert len(cache) == 3
        r.read(11)  # the newest entries are kept
        assert cache.hits == 1
        r.read(0)  # the oldest were dropped
        assert cache.hits == 1
    tiny = shards.ChunkCache(max_chunks=10, max_bytes=1)
    with ShardReader(path, chunk_cache=tiny) as r:
        r.read(0)
        r.read(1)
        assert len(tiny) == 1 and tiny.nbytes > 1  # the newest chunk is kept, even if larger
    off = shards.ChunkCache(max_chunks=0)
    with ShardReader(path, chunk_cache=off) as r:
        assert r.read(2).equals(samples[2]) and r.read(2).equals(samples[2])
        assert len(off) == 0
    with pytest.raises(CacheError, match=">= 0"):
        shards.ChunkCache(max_chunks=-1)


@pytest.mark.parametrize(
    "read",
    [
        pytest.param(lambda r, p: r.read(p), id="read"),
        pytest.param(lambda r, p: r.read(p, f"interaction/train/DR_T/{p}/1"), id="read-with-id"),
        pytest.param(lambda r, p: r.read_payload(p), id="read_payload"),
        pytest.param(lambda r, p: list(r.iter_samples()), id="iter_samples"),
    ],
)
def test_a_chunk_damaged_after_it_was_cached_is_detected_on_every_read_path(
    tmp_path: Path, samples: list[Sample], read: object
) -> None:
    """A cached chunk is served only while the file is unchanged: damage is seen at once."""
    path = _write(tmp_path / "late.mcap", samples[:10], ShardFormat.MCAP)
    cache = shards.ChunkCache(max_chunks=64)
    with ShardReader(path, chunk_cache=cache) as r:
        for p in range(10):
            r.read(p)  # every chunk verified and cached
        assert len(cache) == 10
        _damage_chunk_in_place(path, r, 4)
        with pytest.raises(CorruptShardError, match="chunk 4 at byte"):
            read(r, 4)  # type: ignore[operator]
        with pytest.raises(CorruptShardError, match="chunk 4 at byte"):
            read(r, 4)  # and again: a damaged chunk never enters the cache
        assert r.read(5).equals(samples[5])  # intact chunks still read (re-verified)


def test_a_damaged_chunk_never_enters_the_cache(tmp_path: Path, samples: list[Sample]) -> None:
    path = _write(tmp_path / "early.mcap", samples[:6], ShardFormat.MCAP)
    cache = shards.ChunkCache()
    with ShardReader(path, chunk_cache=cache) as r:
        _damage_chunk_in_place(path, r, 2)
        for _ in range(3):
            with pytest.raises(CorruptShardError, match=r"CRC|zstd"):
                r.read(2)
        assert len(cache) == 0 and cache.hits == 0


def test_a_replaced_shard_is_never_served_from_the_cache(
    tmp_path: Path, samples: list[Sample]
) -> None:
    """Readers of two files at the same path (one replaced by rename) share no entries."""
    path = _write(tmp_path / "same.mcap", samples[:5], ShardFormat.MCAP)
    cache = shards.ChunkCache()
    old = ShardReader(path, chunk_cache=cache)
    assert old.read(1).equals(samples[1])
    _write(tmp_path / "new.mcap", samples[5:10], ShardFormat.MCAP).rename(path)
    with ShardReader(path, chunk_cache=cache) as new:
        assert new.read(1).equals(samples[6])
    assert old.read(1).equals(samples[1])  # the open file is still the old one
    old.close()
