"""Shard files: many encoded samples in one MCAP or Parquet file, with random access.

MCAP shards (the default): schema ``gneva.Sample`` (data = :func:`codec.schema_json`), one
channel ``/gneva/sample`` with message encoding ``gneva-ndarray-v1``, one message per sample
with ``log_time = publish_time = sequence = position`` (0, 1, 2, ...), zstd-compressed chunks
of about :data:`MCAP_CHUNK_BYTES` uncompressed bytes, and a summary with chunk + message
indexes. The reader finds the chunk covering ``log_time = position`` from the summary's chunk
indexes, reads and decompresses only that chunk (checking its CRC) and keeps a small LRU of
decompressed chunks.

Parquet shards: one row per sample, columns ``sample_id`` (string) and ``payload`` (binary,
the same bytes), zstd, row groups of :data:`PARQUET_ROW_GROUP_ROWS` rows, page checksums on;
file key-value metadata holds the schema name / version / encoding and the schema JSON.

Writers write exactly the path they are given; callers write to a temporary name and
rename it when complete (:func:`write_shard`, :mod:`gneva_data._io`).
"""

from __future__ import annotations

import io
import struct
import zlib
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
from mcap.data_stream import RecordBuilder
from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.records import Channel, DataEnd, Header, Schema, Statistics, SummaryOffset

from gneva_data._io import atomic_path
from gneva_data.cache.codec import (
    MESSAGE_ENCODING,
    SCHEMA_ENCODING,
    SCHEMA_NAME,
    SCHEMA_VERSION,
    SampleDecodeError,
    decode_sample,
    encode_sample,
    peek_sample_id,
    schema_json,
)
from gneva_data.errors import CacheError, CorruptShardError
from gneva_data.sample import Sample

TOPIC = "/gneva/sample"
#: Uncompressed chunk size target of MCAP shards. Small chunks keep random access cheap:
#: on real INTERACTION samples (15.5 KB payload) 16 / 32 / 64 KiB gave 8.8 / 8.4 / 8.1 KB per
#: sample on disk and 10.4k / 8.7k / 6.7k random reads + decodes per s (loaded 2-core box).
MCAP_CHUNK_BYTES = 16 * 1024
#: Rows per Parquet row group (16: 1.2k random reads/s, 64: 0.5k; MCAP is the fast format).
PARQUET_ROW_GROUP_ROWS = 16
#: Decompressed chunks / row groups kept per reader.
CACHE_CHUNKS = 4

_MCAP_MAGIC = b"\x89MCAP0\r\n"
_OP_SCHEMA = 0x03
_OP_CHANNEL = 0x04
_OP_CHUNK = 0x06
_OP_MESSAGE = 0x05
_OP_MESSAGE_INDEX = 0x07
_OP_CHUNK_INDEX = 0x08
_OP_ATTACHMENT_INDEX = 0x0A
_OP_STATISTICS = 0x0B
_OP_METADATA_INDEX = 0x0D
_FOOTER = struct.Struct("<BQQQI")  # opcode, record length, summary_start, summary_offset, crc
_U64 = struct.Struct("<Q")
_CHUNK_HEAD = struct.Struct("<BQQQQI")  # opcode, length, start, end, uncompressed size, crc
_MSG_HEAD = struct.Struct("<BQHIQQ")  # opcode, length, channel, sequence, log_time, publish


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


def _record(opcode: int, body: bytes) -> bytes:
    """One MCAP record: opcode, u64 length, body."""
    return struct.pack("<BQ", opcode, len(body)) + body


def _prefixed(text: str) -> bytes:
    raw = text.encode()
    return struct.pack("<I", len(raw)) + raw


def _rare_record(record: Any) -> bytes:
    """Bytes of an ``mcap.records`` record (header, schema, channel, summary records)."""
    builder = RecordBuilder()
    record.write(builder)
    return bytes(builder.end())


class McapFileWriter:
    """A chunked MCAP writer for one schema and one channel, fast on many small messages.

    Writes the same bytes as ``mcap.writer.Writer(f, chunk_size=chunk_bytes,
    compression=ZSTD, index_types=IndexType.ALL)`` with ``start(profile="", library)``, one
    ``register_schema``, one ``register_channel`` and ``add_message(channel, log_time=t,
    publish_time=t, sequence=t)`` for ``t = 0, 1, ...`` (checked in
    tests/gneva_data/cache/test_shards.py): schema and channel records in the first chunk,
    zstd level 3 chunks closed when they exceed ``chunk_bytes``, a message index after each
    chunk, and a summary with the schema, channel, statistics, chunk indexes and summary
    offsets. It costs about a third of the library writer's time per message: one reused
    zstd compressor instead of one per chunk, records packed with ``struct`` instead of
    record objects.

    Args:
        f: Binary file opened for writing (positioned at 0).
        chunk_bytes: A chunk is closed when its uncompressed records exceed this.
        library: The header's library string.
        schema: ``(name, encoding, data)``.
        channel: ``(topic, message_encoding, metadata)``.
    """

    _CHANNEL_ID = 1
    _SCHEMA_ID = 1

    def __init__(
        self,
        f: Any,
        *,
        chunk_bytes: int,
        library: str,
        schema: tuple[str, str, bytes],
        channel: tuple[str, str, dict[str, str]],
    ) -> None:
        self._f = f
        self._chunk_bytes = int(chunk_bytes)
        self._cctx = zstandard.ZstdCompressor(level=3)  # what zstandard.compress() uses
        self._schema = Schema(
            id=self._SCHEMA_ID, name=schema[0], encoding=schema[1], data=schema[2]
        )
        self._channel = Channel(
            id=self._CHANNEL_ID,
            topic=channel[0],
            message_encoding=channel[1],
            schema_id=self._SCHEMA_ID,
            metadata=dict(channel[2]),
        )
        head = _MCAP_MAGIC + _rare_record(Header(profile="", library=library))
        f.write(head)
        self._pos = len(head)
        self._parts: list[bytes] = [_rare_record(self._schema), _rare_record(self._channel)]
        self._chunk_size = sum(len(b) for b in self._parts)
        self._index: list[int] = []  # (log_time, offset in chunk) pairs, flattened
        self._chunk_start = self._chunk_end = 0
        self._chunk_indexes: list[bytes] = []
        self._messages = 0
        self._chunks = 0
        self._t_min = self._t_max = 0

    def add(self, log_time: int, data: bytes) -> None:
        """Append a message with ``log_time = publish_time = sequence = log_time``."""
        t = int(log_time)
        if not self._index:
            self._chunk_start = t
        self._chunk_start = min(self._chunk_start, t)
        self._chunk_end = max(self._chunk_end, t)
        self._index += (t, self._chunk_size)
        head = _MSG_HEAD.pack(_OP_MESSAGE, 22 + len(data), self._CHANNEL_ID, t, t, t)
        self._parts += (head, data)
        self._chunk_size += len(head) + len(data)
        self._t_min = t if self._messages == 0 else min(self._t_min, t)
        self._t_max = max(self._t_max, t)
        self._messages += 1
        if self._chunk_size > self._chunk_bytes:
            self._close_chunk()

    def _close_chunk(self) -> None:
        if not self._index:
            return
        data = b"".join(self._parts)
        packed = self._cctx.compress(data)
        body_head = struct.pack(
            "<QQQI", self._chunk_start, self._chunk_end, len(data), zlib.crc32(data)
        )
        tail = _prefixed("zstd") + _U64.pack(len(packed))
        length = len(body_head) + len(tail) + len(packed)
        chunk_head = struct.pack("<BQ", _OP_CHUNK, length) + body_head + tail
        n = len(self._index) // 2
        msg_index = struct.pack(
            f"<BQHI{2 * n}Q", _OP_MESSAGE_INDEX, 6 + 16 * n, self._CHANNEL_ID, 16 * n, *self._index
        )
        self._f.write(chunk_head)
        self._f.write(packed)
        self._f.write(msg_index)
        chunk_offset = self._pos
        chunk_length = len(chunk_head) + len(packed)
        self._pos += chunk_length + len(msg_index)
        body = (
            struct.pack(
                "<QQQQIHQQ",
                self._chunk_start,
                self._chunk_end,
                chunk_offset,
                chunk_length,
                10,
                self._CHANNEL_ID,
                chunk_offset + chunk_length,
                len(msg_index),
            )
            + tail[:-8]
            + struct.pack("<QQ", len(packed), len(data))
        )
        self._chunk_indexes.append(_record(_OP_CHUNK_INDEX, body))
        self._chunks += 1
        self._parts, self._index, self._chunk_size = [], [], 0
        self._chunk_start = self._chunk_end = 0

    def finish(self) -> None:
        """Close the last chunk and write the data end, summary and footer (file left open)."""
        self._close_chunk()
        data_end = _rare_record(DataEnd(0))
        self._f.write(data_end)
        summary_start = self._pos + len(data_end)
        n = self._messages
        stats = Statistics(
            attachment_count=0,
            channel_count=1,
            channel_message_counts={self._CHANNEL_ID: n} if n else {},
            chunk_count=self._chunks,
            message_count=n,
            message_end_time=self._t_max,
            message_start_time=self._t_min,
            metadata_count=0,
            schema_count=1,
        )
        groups = [
            (_OP_SCHEMA, _rare_record(self._schema)),
            (_OP_CHANNEL, _rare_record(self._channel)),
            (_OP_STATISTICS, _rare_record(stats)),
            (_OP_CHUNK_INDEX, b"".join(self._chunk_indexes)),
            (_OP_ATTACHMENT_INDEX, b""),
            (_OP_METADATA_INDEX, b""),
        ]
        summary = bytearray()
        offsets = bytearray()
        for opcode, blob in groups:
            offsets += _rare_record(
                SummaryOffset(
                    group_opcode=opcode,
                    group_start=summary_start + len(summary),
                    group_length=len(blob),
                )
            )
            summary += blob
        offsets_start = summary_start + len(summary)
        summary += offsets
        footer_head = struct.pack("<BQQQ", 0x02, 20, summary_start, offsets_start)
        crc = zlib.crc32(footer_head, zlib.crc32(summary))
        self._f.write(bytes(summary) + footer_head + struct.pack("<I", crc) + _MCAP_MAGIC)


class McapShardWriter(ShardWriter):
    """Writes an MCAP shard: one message per sample, zstd chunks, chunk + message indexes.

    Args:
        path: The file to write (created or truncated).
        chunk_bytes: Uncompressed size at which a chunk is closed.
    """

    def __init__(self, path: Path, chunk_bytes: int = MCAP_CHUNK_BYTES) -> None:
        super().__init__(path)
        self._file = open(self.path, "wb")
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
class _McapIndex:
    """Chunk table of an MCAP shard, from its summary (validated)."""

    def __init__(self, f: io.BufferedReader, name: str) -> None:
        def bad(problem: str) -> CorruptShardError:
            return CorruptShardError(name, problem)

        size = f.seek(0, io.SEEK_END)
        if size < 2 * len(_MCAP_MAGIC) + _FOOTER.size:
            raise bad(f"truncated: {size} bytes is too short for an MCAP file")
        f.seek(0)
        if f.read(len(_MCAP_MAGIC)) != _MCAP_MAGIC:
            raise bad("bad MCAP magic at start of file")
        f.seek(size - len(_MCAP_MAGIC) - _FOOTER.size)
        tail = f.read(_FOOTER.size + len(_MCAP_MAGIC))
        if tail[_FOOTER.size :] != _MCAP_MAGIC:
            raise bad("truncated: MCAP magic missing at end of file (file not finished?)")
        op, _, summary_start, _, summary_crc = _FOOTER.unpack(tail[: _FOOTER.size])
        if op != 0x02 or summary_start == 0 or summary_start >= size:
            raise bad("footer has no summary section (chunk indexes missing)")
        if summary_crc:
            f.seek(summary_start)
            covered = f.read(size - len(_MCAP_MAGIC) - 4 - summary_start)
            if zlib.crc32(covered) != summary_crc:
                raise bad("summary section CRC mismatch")
        try:
            f.seek(0)
            summary = SeekingReader(f).get_summary()  # type: ignore[arg-type]
        except (McapError, ValueError, struct.error, EOFError) as e:
            raise bad(f"unreadable summary: {e}") from e
        if summary is None or summary.statistics is None:
            raise bad("summary or statistics record missing")
        schemas = [s for s in summary.schemas.values() if s.name == SCHEMA_NAME]
        channels = [c for c in summary.channels.values() if c.topic == TOPIC]
        if not schemas or not channels or channels[0].message_encoding != MESSAGE_ENCODING:
            raise CacheError(
                f"shard {name}: not a gneva shard (expected schema {SCHEMA_NAME}, topic {TOPIC}, "
                f"encoding {MESSAGE_ENCODING})"
            )
        cis = sorted(summary.chunk_indexes, key=lambda c: c.message_start_time)
        self.start = np.array([c.message_start_time for c in cis], np.int64)
        self.end = np.array([c.message_end_time for c in cis], np.int64)
        self.offset = np.array([c.chunk_start_offset for c in cis], np.int64)
        self.length = np.array([c.chunk_length for c in cis], np.int64)
        self.count = int(summary.statistics.message_count)
        if self.count and not cis:
            raise bad(f"{self.count} messages but no chunk indexes (not a chunked shard)")
        if self.count and (int(self.end.max(initial=-1)) + 1 != self.count or self.start[0] != 0):
            raise bad(
                f"chunk indexes cover log times {self.start[:1]}..{self.end.max(initial=-1)} "
                f"but the file has {self.count} messages"
            )
        if int((self.offset + self.length).max(initial=0)) > summary_start:
            raise bad("chunk index points past the data section")


class ShardReader:
    """Random access to the samples of one shard.

    Args:
        path: The shard file.
        fmt: Its format; from the suffix when None (temporary names are refused).

    Raises:
        CorruptShardError: Truncated or corrupt file (on open or on read), naming the shard
            and, on read, the sample.
    """

    def __init__(self, path: Path, fmt: ShardFormat | None = None) -> None:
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
                self._mcap = _McapIndex(self._file, self._name)
                self._len = self._mcap.count
                self._dctx = zstandard.ZstdDecompressor()
            else:
                self._open_parquet()
        except BaseException:
            self._file.close()
            raise

    # ------------------------------------------------------------------ public
    def __len__(self) -> int:
        return self._len

    def read(self, position: int, sample_id: str | None = None) -> Sample:
        """The sample at ``position``; if ``sample_id`` is given it must match."""
        position = int(position)
        if not 0 <= position < self._len:
            raise IndexError(
                f"shard {self.path}: position {position} out of range [0, {self._len})"
            )
        payload = self._payload(position, sample_id)
        return self._decode(payload, position, sample_id)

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
        """Drop the chunk cache and close the file."""
        self._lru.clear()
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
            sid = sample_id
            if sid is None:
                try:
                    sid = peek_sample_id(payload)
                except SampleDecodeError:
                    sid = f"<position {position}>"
            raise CorruptShardError(self._name, f"position {position}: {e}", sid) from e
        if sample_id is not None and s.sample_id != sample_id:
            raise CorruptShardError(
                self._name, f"position {position} holds sample {s.sample_id!r}", sample_id
            )
        return s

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
        try:
            if self.format is ShardFormat.MCAP:
                k = int(np.searchsorted(self._mcap.start, position, side="right")) - 1
                messages = self._cached(k, self._load_chunk)
                return messages[position]
            k = int(np.searchsorted(self._rg_start, position, side="right")) - 1
            payloads = self._cached(k, self._load_row_group)
            return payloads[position - int(self._rg_start[k])]
        except CorruptShardError as e:
            if sample_id is None:
                raise
            raise CorruptShardError(self._name, str(e).split(": ", 1)[-1], sample_id) from e
        except (KeyError, IndexError) as e:
            raise CorruptShardError(
                self._name, f"position {position} not found in its chunk / row group", sample_id
            ) from e

    def _load_chunk(self, k: int) -> dict[int, memoryview]:
        idx = self._mcap
        self._file.seek(int(idx.offset[k]))
        raw = self._file.read(int(idx.length[k]))
        where = f"chunk {k} at byte {int(idx.offset[k])}"
        if len(raw) != idx.length[k] or len(raw) < _CHUNK_HEAD.size + 4:
            raise CorruptShardError(self._name, f"truncated {where}")
        op, _, _, _, usize, crc = _CHUNK_HEAD.unpack_from(raw, 0)
        if op != _OP_CHUNK:
            raise CorruptShardError(self._name, f"{where}: not a chunk record (opcode {op})")
        p = _CHUNK_HEAD.size
        (clen,) = struct.unpack_from("<I", raw, p)
        compression = raw[p + 4 : p + 4 + clen].decode("utf-8", "replace")
        p += 4 + clen
        (dlen,) = _U64.unpack_from(raw, p)
        data = memoryview(raw)[p + 8 : p + 8 + dlen]
        try:
            if compression == "zstd":
                out = self._dctx.decompress(data, max_output_size=usize)
            elif compression == "":
                out = bytes(data)
            else:
                raise CorruptShardError(
                    self._name, f"{where}: unsupported compression {compression}"
                )
        except zstandard.ZstdError as e:
            raise CorruptShardError(self._name, f"{where}: zstd decompression failed: {e}") from e
        if len(out) != usize or (crc and zlib.crc32(out) != crc):
            raise CorruptShardError(self._name, f"{where}: CRC / size mismatch (corrupt data)")
        messages: dict[int, memoryview] = {}
        view = memoryview(out)
        i, n = 0, len(out)
        while i + 9 <= n:
            op = out[i]
            (length,) = _U64.unpack_from(out, i + 1)
            if op == _OP_MESSAGE:
                log_time = _MSG_HEAD.unpack_from(out, i)[4]
                messages[log_time] = view[i + 9 + 22 : i + 9 + length]
            i += 9 + length
        if i != n:
            raise CorruptShardError(self._name, f"{where}: records overrun the chunk")
        return messages

    def _open_parquet(self) -> None:
        try:
            self._pq = pq.ParquetFile(self._file, page_checksum_verification=True)
            meta = self._pq.metadata
            kv = self._pq.schema_arrow.metadata or {}
        except (pa.ArrowException, OSError) as e:
            raise CorruptShardError(self._name, f"unreadable Parquet file: {e}") from e
        if (
            kv.get(b"gneva.schema_name") != SCHEMA_NAME.encode()
            or kv.get(b"gneva.message_encoding") != MESSAGE_ENCODING.encode()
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
        except (pa.ArrowException, OSError) as e:
            raise CorruptShardError(self._name, f"row group {k} unreadable: {e}") from e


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
