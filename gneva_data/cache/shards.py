"""Shard files: many encoded samples in one MCAP or Parquet file, with random access.

MCAP shards (the default): schema ``gneva.Sample`` (data = :func:`codec.schema_json`), one
channel ``/gneva/sample`` with message encoding ``gneva-ndarray-v2`` (``gneva-ndarray-v1`` in
caches of format version 1 / 2: both are read), one message per sample
with ``log_time = publish_time = sequence = position`` (0, 1, 2, ...), zstd-compressed chunks
of about :data:`MCAP_CHUNK_BYTES` uncompressed bytes, and a summary with chunk + message
indexes. The reader finds the chunk covering ``log_time = position`` from the summary's chunk
indexes, reads only that chunk record (one ``pread``), decompresses it and checks its CRC,
and keeps the verified chunk in a small LRU (:class:`ChunkCache`, shared by the readers of
one dataset) that is consulted only while the file is unchanged since the chunk was
verified. The MCAP records are written and parsed in :mod:`gneva_data.cache.mcap_records`.

Parquet shards: one row per sample, columns ``sample_id`` (string) and ``payload`` (binary,
the same bytes), zstd, row groups of :data:`PARQUET_ROW_GROUP_ROWS` rows, page checksums on;
file key-value metadata holds the schema name / version / encoding and the schema JSON.

Writers write exactly the path they are given; callers write to a temporary name and
rename it when complete (:func:`write_shard`, :mod:`gneva_data._io`).
"""

from __future__ import annotations

import io
import os
from collections import OrderedDict
from collections.abc import Iterable, Iterator
from enum import StrEnum
from pathlib import Path
from types import TracebackType
from typing import Any, Self

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import zstandard

from gneva_data._io import atomic_path
from gneva_data.cache.codec import (
    MESSAGE_ENCODING,
    READABLE_MESSAGE_ENCODINGS,
    SCHEMA_ENCODING,
    SCHEMA_NAME,
    SCHEMA_VERSION,
    SampleDecodeError,
    decode_sample,
    encode_sample,
    peek_sample_id,
    schema_json,
)
from gneva_data.cache.mcap_records import (
    ChunkTable,
    McapFileWriter,
    chunk_messages,
    read_summary,
)
from gneva_data.errors import CacheError, CorruptShardError
from gneva_data.sample import Sample

TOPIC = "/gneva/sample"
#: Uncompressed chunk size target of MCAP shards: a chunk is closed once its records exceed
#: it, so 0 gives one sample per chunk. One sample per chunk makes a random read decompress
#: and CRC-check that sample only; the trade-off (chunk size -> random / sequential reads per
#: s, bytes per sample) is measured by bench/bench_random_access.py --chunk-sweep and
#: tabulated in docs/cache_format.md ("Chunking and random access").
MCAP_CHUNK_BYTES = 0
#: zstd level of MCAP shard chunks. 2, not the ``mcap`` writer's 3: on one-sample chunks of
#: the shared case files it compresses ~1.5x faster for ~1 % more bytes (8,475 vs 8,394
#: compressed payload bytes per sample; docs/cache_format.md). Any level reads the same.
MCAP_ZSTD_LEVEL = 2
#: Write buffer of an MCAP shard file (bytes).
_WRITE_BUFFER_BYTES = 1 << 20
#: Rows per Parquet row group (16: 1.2k random reads/s, 64: 0.5k; MCAP is the fast format).
PARQUET_ROW_GROUP_ROWS = 16
#: Decompressed Parquet row groups kept per reader.
CACHE_CHUNKS = 4
#: Verified MCAP chunks kept by a :class:`ChunkCache` (per dataset / reader), and its byte cap.
CHUNK_CACHE_CHUNKS = 16
CHUNK_CACHE_BYTES = 8 << 20


class ShardFormat(StrEnum):
    """On-disk shard format; the value is also the file suffix (``.mcap``, ``.parquet``)."""

    MCAP = "mcap"
    PARQUET = "parquet"


def format_from_path(path: Path) -> ShardFormat:
    """Shard format from the file suffix (``.mcap`` / ``.parquet``)."""
    suffix = Path(path).suffix.lstrip(".")
    try:
        return ShardFormat(suffix)
    except ValueError:
        raise CacheError(
            f"{path}: unknown shard suffix {suffix!r} (expected .mcap or .parquet; "
            "temporary files are never read as shards)"
        ) from None


# ---------------------------------------------------------------------------- writers
class ShardWriter:
    """Appends samples to one shard; ``write`` returns the sample's position (0, 1, ...).

    Attributes:
        path: The file being written.
        samples: Number of samples written so far.
        last_payload_bytes: Encoded size of the last written sample.
    """

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.samples = 0
        self.last_payload_bytes = 0
        self._closed = False

    def write(self, sample: Sample) -> int:
        """Encode and append ``sample``; return its position in the shard (0, 1, ...).

        Raises:
            CacheError: the writer is closed.
        """
        if self._closed:
            raise CacheError(f"{self.path}: shard writer is closed")
        payload = encode_sample(sample)
        self._write_payload(sample.sample_id, payload)
        self.last_payload_bytes = len(payload)
        self.samples += 1
        return self.samples - 1

    def close(self) -> None:
        """Finish the file (footer / summary) and close it; further calls do nothing."""
        if not self._closed:
            self._closed = True
            self._finish()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def _write_payload(self, sample_id: str, payload: bytes) -> None:
        raise NotImplementedError

    def _finish(self) -> None:
        raise NotImplementedError


class McapShardWriter(ShardWriter):
    """Writes an MCAP shard: one message per sample, zstd chunks, chunk + message indexes.

    Args:
        path: The file to write (created or truncated).
        chunk_bytes: Uncompressed size at which a chunk is closed.
    """

    def __init__(self, path: Path, chunk_bytes: int = MCAP_CHUNK_BYTES) -> None:
        super().__init__(path)
        # one sample per chunk gives ~8 KiB records: a large buffer writes them in few syscalls
        self._file = open(self.path, "wb", buffering=_WRITE_BUFFER_BYTES)
        try:
            self._writer = McapFileWriter(
                self._file,
                chunk_bytes=chunk_bytes,
                library="gneva",
                schema=(SCHEMA_NAME, SCHEMA_ENCODING, schema_json()),
                channel=(
                    TOPIC,
                    MESSAGE_ENCODING,
                    {"schema_version": str(SCHEMA_VERSION)},
                ),
                level=MCAP_ZSTD_LEVEL,
            )
        except BaseException:
            self._file.close()
            raise

    def _write_payload(self, sample_id: str, payload: bytes) -> None:
        self._writer.add(self.samples, payload)

    def _finish(self) -> None:
        try:
            self._writer.finish()
        finally:
            self._file.close()


_PARQUET_SCHEMA = pa.schema(
    [("sample_id", pa.string()), ("payload", pa.binary())],
    metadata={
        "gneva.schema_name": SCHEMA_NAME,
        "gneva.schema_version": str(SCHEMA_VERSION),
        "gneva.message_encoding": MESSAGE_ENCODING,
        "gneva.schema_json": schema_json().decode(),
    },
)


class ParquetShardWriter(ShardWriter):
    """Writes a Parquet shard: one ``(sample_id, payload)`` row per sample, zstd, page checksums.

    Args:
        path: The file to write (created or truncated).
        row_group_rows: Rows per row group (samples are buffered until a group is full).
    """

    def __init__(self, path: Path, row_group_rows: int = PARQUET_ROW_GROUP_ROWS) -> None:
        super().__init__(path)
        self._rows = row_group_rows
        self._ids: list[str] = []
        self._payloads: list[bytes] = []
        self._writer = pq.ParquetWriter(
            str(self.path), _PARQUET_SCHEMA, compression="zstd", write_page_checksum=True
        )

    def _write_payload(self, sample_id: str, payload: bytes) -> None:
        self._ids.append(sample_id)
        self._payloads.append(payload)
        if len(self._ids) >= self._rows:
            self._flush()

    def _flush(self) -> None:
        if self._ids:
            table = pa.table([self._ids, self._payloads], schema=_PARQUET_SCHEMA)
            self._writer.write_table(table, row_group_size=self._rows)
            self._ids, self._payloads = [], []

    def _finish(self) -> None:
        try:
            self._flush()
        finally:
            self._writer.close()


def open_shard_writer(path: Path, fmt: ShardFormat) -> ShardWriter:
    """A writer for a new shard at ``path`` (overwritten if it exists)."""
    if ShardFormat(fmt) is ShardFormat.MCAP:
        return McapShardWriter(Path(path))
    return ParquetShardWriter(Path(path))


# ---------------------------------------------------------------------------- readers
#: What identifies the content of an open file: (size, mtime ns, ctime ns) from ``fstat``.
FileStamp = tuple[int, int, int]


def file_stamp(fd: int) -> FileStamp:
    """Size, mtime and ctime (ns) of the open file ``fd``: any write to the file changes it."""
    st = os.fstat(fd)
    return (st.st_size, st.st_mtime_ns, st.st_ctime_ns)


class ChunkCache:
    """A small LRU of decompressed, CRC-verified MCAP chunks (one per dataset instance).

    Keys are ``(st_dev, st_ino, chunk offset)`` of the shard file, so the readers of one
    dataset share it and two files never share an entry. Only chunks that passed their size
    and CRC check are stored (:func:`mcap_records.chunk_messages` verifies before it
    returns), together with the :func:`file_stamp` the file had before the chunk was read; a
    lookup hands an entry back only if the caller's current stamp is the same (the file was
    not written since), otherwise the entry is dropped and the chunk is read and verified
    again. The stored bytes are immutable (``bytes`` and read-only views of them) and
    :func:`codec.decode_sample` copies a payload before making arrays of it, so no caller
    can change a cached chunk.

    Args:
        max_chunks: Most chunks kept (0 keeps none).
        max_bytes: Most decompressed bytes kept (the newest chunk is kept even if larger).

    Attributes:
        hits: Lookups answered from the cache.
        misses: Lookups that were not (absent or stale).
    """

    def __init__(
        self, max_chunks: int = CHUNK_CACHE_CHUNKS, max_bytes: int = CHUNK_CACHE_BYTES
    ) -> None:
        if max_chunks < 0 or max_bytes < 0:
            raise CacheError(f"chunk cache limits must be >= 0, found {max_chunks}, {max_bytes}")
        self.max_chunks = int(max_chunks)
        self.max_bytes = int(max_bytes)
        self.hits = 0
        self.misses = 0
        self._bytes = 0
        self._entries: OrderedDict[tuple[int, int, int], tuple[FileStamp, Any, int]] = OrderedDict()

    def __len__(self) -> int:
        return len(self._entries)

    @property
    def nbytes(self) -> int:
        """Decompressed bytes held."""
        return self._bytes

    def get(self, key: tuple[int, int, int], stamp: FileStamp) -> Any:
        """The messages stored under ``key`` if stored with ``stamp``, else None."""
        entry = self._entries.get(key)
        if entry is not None:
            if entry[0] == stamp:
                self._entries.move_to_end(key)
                self.hits += 1
                return entry[1]
            self._drop(key)  # the file was written since this chunk was verified
        self.misses += 1
        return None

    def put(self, key: tuple[int, int, int], stamp: FileStamp, messages: Any, nbytes: int) -> None:
        """Store verified ``messages`` (``nbytes`` decompressed) read while the file had ``stamp``."""
        if self.max_chunks == 0:
            return
        if key in self._entries:
            self._drop(key)
        self._entries[key] = (stamp, messages, nbytes)
        self._bytes += nbytes
        while len(self._entries) > 1 and (
            len(self._entries) > self.max_chunks or self._bytes > self.max_bytes
        ):
            self._drop(next(iter(self._entries)))

    def discard_file(self, dev: int, ino: int) -> None:
        """Drop the entries of the file ``(st_dev, st_ino)`` (its reader is closing)."""
        for key in [k for k in self._entries if k[0] == dev and k[1] == ino]:
            self._drop(key)

    def clear(self) -> None:
        """Drop every entry."""
        self._entries.clear()
        self._bytes = 0

    def _drop(self, key: tuple[int, int, int]) -> None:
        self._bytes -= self._entries.pop(key)[2]


def _mcap_chunk_table(f: io.BufferedReader, name: str) -> ChunkTable:
    """The chunk table of a gneva MCAP shard, from its summary (validated).

    Raises:
        CorruptShardError: The file is damaged (:func:`mcap_records.read_summary`,
            :meth:`ChunkTable.from_summary`).
        CacheError: The file is an MCAP file but not a gneva shard.
    """
    summary, summary_start = read_summary(f, name)
    schemas = [s for s in summary.schemas.values() if s.name == SCHEMA_NAME]
    channels = [c for c in summary.channels.values() if c.topic == TOPIC]
    if (
        not schemas
        or not channels
        or channels[0].message_encoding not in READABLE_MESSAGE_ENCODINGS
    ):
        raise CacheError(
            f"shard {name}: not a gneva shard (expected schema {SCHEMA_NAME}, topic {TOPIC}, "
            f"encoding one of {', '.join(READABLE_MESSAGE_ENCODINGS)})"
        )
    return ChunkTable.from_summary(summary, summary_start, name)


class ShardReader:
    """Random access to the samples of one shard.

    Args:
        path: The shard file.
        fmt: Its format; from the suffix when None (temporary names are refused).
        chunk_cache: Where verified MCAP chunks are kept (shared by the readers of a
            dataset); a reader of its own (:data:`CHUNK_CACHE_CHUNKS`) when None.

    Raises:
        CorruptShardError: Truncated or corrupt file (on open or on read), naming the shard
            and, on read, the sample.
    """

    def __init__(
        self, path: Path, fmt: ShardFormat | None = None, *, chunk_cache: ChunkCache | None = None
    ) -> None:
        self.path = Path(path)
        self.format = format_from_path(self.path) if fmt is None else ShardFormat(fmt)
        self._name = str(self.path)
        self._lru: OrderedDict[int, Any] = OrderedDict()
        try:
            self._file = open(self.path, "rb")
        except OSError as e:
            raise CacheError(f"shard {self.path}: cannot open: {e.strerror}") from e
        try:
            if self.format is ShardFormat.MCAP:
                self._mcap = _mcap_chunk_table(self._file, self._name)
                self._len = self._mcap.count
                self._dctx = zstandard.ZstdDecompressor()
                self._fd = self._file.fileno()
                st = os.fstat(self._fd)
                self._dev, self._ino = st.st_dev, st.st_ino
                self._chunk_cache = ChunkCache() if chunk_cache is None else chunk_cache
                # chunk of every position (ChunkTable.chunk_of, at once), chunk offsets and
                # lengths
                self._chunk_at: np.ndarray = (
                    np.searchsorted(self._mcap.start, np.arange(self._len), side="right") - 1
                ).astype(np.int32)
                self._chunk_offset: list[int] = self._mcap.offset.tolist()
                self._chunk_length: list[int] = self._mcap.length.tolist()
            else:
                self._open_parquet()
        except BaseException:
            self._file.close()
            raise

    # ------------------------------------------------------------------ public
    def __len__(self) -> int:
        return self._len

    @property
    def num_chunks(self) -> int:
        """Number of MCAP chunks (Parquet row groups)."""
        if self.format is ShardFormat.MCAP:
            return len(self._chunk_offset)
        return int(self._rg_start.shape[0])

    def chunk_numbers(self, positions: np.ndarray) -> np.ndarray:
        """(N,) int64 number of the MCAP chunk (Parquet row group) holding each position.

        Raises:
            IndexError: A position outside the shard.
        """
        pos = np.asarray(positions, np.int64)
        if pos.size and (pos.min() < 0 or pos.max() >= self._len):
            raise IndexError(f"shard {self.path}: positions outside [0, {self._len})")
        if self.format is ShardFormat.MCAP:
            return self._chunk_at[pos].astype(np.int64)
        return np.searchsorted(self._rg_start, pos, side="right").astype(np.int64) - 1

    def read(self, position: int, sample_id: str | None = None) -> Sample:
        """The sample at ``position``; if ``sample_id`` is given it must match."""
        position = int(position)
        if not 0 <= position < self._len:
            raise IndexError(
                f"shard {self.path}: position {position} out of range [0, {self._len})"
            )
        return self._decode(self._payload(position, sample_id), position, sample_id)

    def read_payload(self, position: int) -> bytes:
        """The encoded bytes of the sample at ``position``."""
        if not 0 <= position < self._len:
            raise IndexError(
                f"shard {self.path}: position {position} out of range [0, {self._len})"
            )
        return bytes(self._payload(position, None))

    def iter_samples(self) -> Iterator[Sample]:
        """All samples in position order."""
        for p in range(self._len):
            yield self._decode(self._payload(p, None), p, None)

    def close(self) -> None:
        """Drop the cached chunks / row groups of this file and close it."""
        self._lru.clear()
        if self.format is ShardFormat.MCAP and not self._file.closed:
            self._chunk_cache.discard_file(self._dev, self._ino)
        self._file.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ----------------------------------------------------------------- helpers
    def _decode(self, payload: Any, position: int, sample_id: str | None) -> Sample:
        try:
            s = decode_sample(payload)
        except SampleDecodeError as e:
            raise self._decode_error(e, payload, position, sample_id) from e
        if sample_id is not None and s.sample_id != sample_id:
            raise CorruptShardError(
                self._name, f"position {position} holds sample {s.sample_id!r}", str(sample_id)
            )
        return s

    def _decode_error(
        self, e: SampleDecodeError, payload: Any, position: int, sample_id: str | None
    ) -> CorruptShardError:
        sid = None if sample_id is None else str(sample_id)
        if sid is None:
            try:
                sid = peek_sample_id(payload)
            except SampleDecodeError:
                sid = f"<position {position}>"
        return CorruptShardError(self._name, f"position {position}: {e}", sid)

    def _cached(self, key: int, load: Any) -> Any:
        hit = self._lru.get(key)
        if hit is not None:
            self._lru.move_to_end(key)
            return hit
        value = load(key)
        self._lru[key] = value
        if len(self._lru) > CACHE_CHUNKS:
            self._lru.popitem(last=False)
        return value

    def _payload(self, position: int, sample_id: str | None) -> Any:
        """The payload at ``position`` (a view of verified bytes; MCAP chunk or row group)."""
        try:
            if self.format is ShardFormat.MCAP:
                return self._mcap_messages(int(self._chunk_at[position]))[position]
            k = int(np.searchsorted(self._rg_start, position, side="right")) - 1
            payloads = self._cached(k, self._load_row_group)
            return payloads[position - int(self._rg_start[k])]
        except CorruptShardError as e:
            if sample_id is None:
                raise
            problem = str(e).split(": ", 1)[-1]
            raise CorruptShardError(self._name, problem, str(sample_id)) from e
        except (KeyError, IndexError) as e:
            raise CorruptShardError(
                self._name,
                f"position {position} not found in its chunk / row group",
                None if sample_id is None else str(sample_id),
            ) from e

    def _mcap_messages(self, k: int) -> dict[int, memoryview]:
        """The verified messages of chunk ``k``: from the chunk cache or read and checked.

        The file's stamp is taken before the chunk is read, so a write during the read leaves
        an entry that no later lookup accepts.
        """
        key = (self._dev, self._ino, self._chunk_offset[k])
        stamp = file_stamp(self._fd)
        messages = self._chunk_cache.get(key, stamp)
        if messages is None:
            raw = os.pread(self._fd, self._chunk_length[k], self._chunk_offset[k])
            messages = chunk_messages(raw, self._mcap, k, self._dctx, self._name)
            self._chunk_cache.put(key, stamp, messages, sum(len(m) for m in messages.values()))
        return messages  # type: ignore[no-any-return]

    def _open_parquet(self) -> None:
        try:
            self._pq = pq.ParquetFile(self._file, page_checksum_verification=True)
            meta = self._pq.metadata
            kv = self._pq.schema_arrow.metadata or {}
        except Exception as e:  # pyarrow raises more than ArrowException (UnicodeDecodeError ...)
            raise CorruptShardError(
                self._name, f"unreadable Parquet file ({type(e).__name__}: {e})"
            ) from e
        if (
            kv.get(b"gneva.schema_name") != SCHEMA_NAME.encode()
            or kv.get(b"gneva.message_encoding", b"").decode("utf-8", "replace")
            not in READABLE_MESSAGE_ENCODINGS
        ):
            raise CacheError(
                f"shard {self.path}: not a gneva Parquet shard (schema metadata missing)"
            )
        rows = np.array([meta.row_group(i).num_rows for i in range(meta.num_row_groups)], np.int64)
        self._rg_start = np.concatenate([[0], np.cumsum(rows)])[:-1]
        self._len = int(rows.sum())

    def _load_row_group(self, k: int) -> list[bytes]:
        try:
            table = self._pq.read_row_group(k, columns=["payload"])
            return table.column("payload").to_pylist()  # type: ignore[no-any-return]
        except Exception as e:  # as in _open_parquet: not only ArrowException
            raise CorruptShardError(
                self._name, f"row group {k} unreadable ({type(e).__name__}: {e})"
            ) from e


def write_shard(path: Path, samples: Iterable[Sample], fmt: ShardFormat) -> list[int]:
    """Write ``samples`` to a new shard at ``path`` atomically (:func:`gneva_data._io.atomic_path`).

    Returns:
        The encoded size of each sample (``payload_bytes`` of its index row), in order.
    """
    sizes: list[int] = []
    with atomic_path(path) as tmp, open_shard_writer(tmp, fmt) as w:
        for s in samples:
            w.write(s)
            sizes.append(w.last_payload_bytes)
    return sizes
