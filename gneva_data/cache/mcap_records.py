"""MCAP records written and parsed by hand: a fast chunked writer and a chunk reader.

The MCAP format (https://mcap.dev/spec) is read with the ``mcap`` library where speed does
not matter (the header, the summary, the records of :class:`McapFileWriter` that are written
once per file). Two hot paths are written by hand, with :mod:`struct`:

* :class:`McapFileWriter`: message and chunk records (one reused zstd compressor); it
  writes the same bytes as ``mcap.writer.Writer`` (tests/gneva_data/cache/test_shards.py);
* :func:`read_chunk_messages`: one chunk record, read with one ``pread``
  (:func:`read_chunk_record`), decompressed and CRC-checked, split into its messages by
  ``log_time`` (:func:`chunk_messages`) (tests/gneva_data/cache/test_mcap_records.py checks every
  message's chunk, offset and bytes against ``mcap.reader.SeekingReader``).

:func:`read_summary` and :class:`ChunkTable` validate a file's footer and summary once, on
open. Damage is reported as :class:`CorruptShardError` naming the file.
"""

from __future__ import annotations

import io
import os
import struct
import zlib
from dataclasses import dataclass
from typing import Any

import numpy as np
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.records import Channel, DataEnd, Header, Schema, Statistics, SummaryOffset
from mcap.summary import Summary

from gneva_data.errors import CorruptShardError

MCAP_MAGIC = b"\x89MCAP0\r\n"
OP_SCHEMA = 0x03
OP_CHANNEL = 0x04
OP_MESSAGE = 0x05
OP_CHUNK = 0x06
OP_MESSAGE_INDEX = 0x07
OP_CHUNK_INDEX = 0x08
OP_ATTACHMENT_INDEX = 0x0A
OP_STATISTICS = 0x0B
OP_METADATA_INDEX = 0x0D
_FOOTER = struct.Struct("<BQQQI")  # opcode, record length, summary_start, summary_offset, crc
_U64 = struct.Struct("<Q")
_U32 = struct.Struct("<I")
_CHUNK_HEAD = struct.Struct("<BQQQQI")  # opcode, length, start, end, uncompressed size, crc
_MSG_HEAD = struct.Struct("<BQHIQQ")  # opcode, length, channel, sequence, log_time, publish
#: Bytes of a record's opcode + length, and of a message record's fixed fields after them.
_RECORD_HEAD_BYTES = 9
#: Largest uncompressed chunk read (bytes): a larger stated size is a damaged chunk header
#: (gneva writes chunks of a few MiB at most, the mcap library 1 MiB by default).
MAX_CHUNK_UNCOMPRESSED_BYTES = 1 << 30
_MSG_FIXED_BYTES = 22
#: A zstd chunk record up to its compressed bytes: opcode, length, start, end, uncompressed
#: size, crc, compression (u32-prefixed "zstd"), u64 length of the compressed records.
_CHUNK_RECORD_HEAD = struct.Struct("<BQQQQII4sQ")
_CHUNK_BODY_FIXED_BYTES = _CHUNK_RECORD_HEAD.size - _RECORD_HEAD_BYTES
#: The message index of a chunk with one message: opcode, length, channel, u32 bytes, pair.
_MSG_INDEX_ONE = struct.Struct("<BQHIQQ")
#: A chunk index record of one channel and a zstd chunk (opcode and length included): start,
#: end, chunk offset, chunk length, message index offsets (u32 bytes, channel, offset),
#: message index length, compression, compressed and uncompressed size.
_CHUNK_INDEX_RECORD = struct.Struct("<BQQQQQIHQQI4sQQ")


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
    zstd chunks (level 3 by default) closed when they exceed ``chunk_bytes``, a message index after each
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
        level: zstd level of the chunks (3, the default, is what the ``mcap`` writer uses;
            gneva's shards use :data:`gneva_data.cache.shards.MCAP_ZSTD_LEVEL`).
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
        level: int = 3,
    ) -> None:
        self._f = f
        self._chunk_bytes = int(chunk_bytes)
        self._cctx = zstandard.ZstdCompressor(level=level)  # 3: what zstandard.compress() uses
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
        head = MCAP_MAGIC + _rare_record(Header(profile="", library=library))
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
        head = _MSG_HEAD.pack(OP_MESSAGE, _MSG_FIXED_BYTES + len(data), self._CHANNEL_ID, t, t, t)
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
        start, end, size = self._chunk_start, self._chunk_end, len(data)
        length = _CHUNK_BODY_FIXED_BYTES + len(packed)
        chunk_head = _CHUNK_RECORD_HEAD.pack(
            OP_CHUNK, length, start, end, size, zlib.crc32(data), 4, b"zstd", len(packed)
        )
        n = len(self._index) // 2
        index_struct = _MSG_INDEX_ONE if n == 1 else struct.Struct(f"<BQHI{2 * n}Q")
        msg_index = index_struct.pack(
            OP_MESSAGE_INDEX, 6 + 16 * n, self._CHANNEL_ID, 16 * n, *self._index
        )
        self._f.write(b"".join((chunk_head, packed, msg_index)))
        chunk_offset = self._pos
        chunk_length = len(chunk_head) + len(packed)
        self._pos += chunk_length + len(msg_index)
        self._chunk_indexes.append(
            _CHUNK_INDEX_RECORD.pack(
                OP_CHUNK_INDEX,
                _CHUNK_INDEX_RECORD.size - _RECORD_HEAD_BYTES,
                start,
                end,
                chunk_offset,
                chunk_length,
                10,
                self._CHANNEL_ID,
                chunk_offset + chunk_length,
                len(msg_index),
                4,
                b"zstd",
                len(packed),
                size,
            )
        )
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
            (OP_SCHEMA, _rare_record(self._schema)),
            (OP_CHANNEL, _rare_record(self._channel)),
            (OP_STATISTICS, _rare_record(stats)),
            (OP_CHUNK_INDEX, b"".join(self._chunk_indexes)),
            (OP_ATTACHMENT_INDEX, b""),
            (OP_METADATA_INDEX, b""),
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
        self._f.write(bytes(summary) + footer_head + struct.pack("<I", crc) + MCAP_MAGIC)


def read_summary(f: io.BufferedIOBase, name: str) -> tuple[Summary, int]:
    """The summary of the MCAP file ``f`` and its start offset, after checking the footer.

    Checks the magic at both ends, that the footer points at a summary section, and the
    summary's CRC; the summary itself is parsed by ``mcap.reader.SeekingReader``.

    Args:
        f: The file, opened for binary reading (seekable).
        name: The file's name in error messages.

    Returns:
        ``(summary, summary_start)``; the summary has statistics.

    Raises:
        CorruptShardError: Truncated, not an MCAP file, or a missing / damaged summary.
    """

    def bad(problem: str) -> CorruptShardError:
        return CorruptShardError(name, problem)

    size = f.seek(0, io.SEEK_END)
    if size < 2 * len(MCAP_MAGIC) + _FOOTER.size:
        raise bad(f"truncated: {size} bytes is too short for an MCAP file")
    f.seek(0)
    if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
        raise bad("bad MCAP magic at start of file")
    f.seek(size - len(MCAP_MAGIC) - _FOOTER.size)
    tail = f.read(_FOOTER.size + len(MCAP_MAGIC))
    if tail[_FOOTER.size :] != MCAP_MAGIC:
        raise bad("truncated: MCAP magic missing at end of file (file not finished?)")
    op, _, summary_start, _, summary_crc = _FOOTER.unpack(tail[: _FOOTER.size])
    if op != 0x02 or summary_start == 0 or summary_start >= size:
        raise bad("footer has no summary section (chunk indexes missing)")
    if summary_crc:
        f.seek(summary_start)
        covered = f.read(size - len(MCAP_MAGIC) - 4 - summary_start)
        if zlib.crc32(covered) != summary_crc:
            raise bad("summary section CRC mismatch")
    try:
        f.seek(0)
        summary = SeekingReader(f).get_summary()  # type: ignore[arg-type]
    except (McapError, ValueError, struct.error, EOFError) as e:
        raise bad(f"unreadable summary: {e}") from e
    if summary is None or summary.statistics is None:
        raise bad("summary or statistics record missing")
    return summary, int(summary_start)


@dataclass(frozen=True)
class ChunkTable:
    """The chunks of a chunked MCAP file whose log times are ``0 .. count - 1``.

    Attributes:
        start: ``[C]`` int64, first log time of each chunk, ascending.
        end: ``[C]`` int64, last log time of each chunk.
        offset: ``[C]`` int64, byte offset of each chunk record in the file.
        length: ``[C]`` int64, byte length of each chunk record.
        count: Number of messages in the file (statistics).
    """

    start: np.ndarray
    end: np.ndarray
    offset: np.ndarray
    length: np.ndarray
    count: int

    @classmethod
    def from_summary(cls, summary: Summary, summary_start: int, name: str) -> ChunkTable:
        """The chunk table of a summary (:func:`read_summary`), checked.

        Raises:
            CorruptShardError: No chunk indexes, log times that are not ``0 .. count - 1``,
                or a chunk past the data section.
        """
        cis = sorted(summary.chunk_indexes, key=lambda c: c.message_start_time)
        stats = summary.statistics
        table = cls(
            start=np.array([c.message_start_time for c in cis], np.int64),
            end=np.array([c.message_end_time for c in cis], np.int64),
            offset=np.array([c.chunk_start_offset for c in cis], np.int64),
            length=np.array([c.chunk_length for c in cis], np.int64),
            count=0 if stats is None else int(stats.message_count),
        )
        n, last = table.count, int(table.end.max(initial=-1))
        if n and not cis:
            raise CorruptShardError(
                name, f"{n} messages but no chunk indexes (not a chunked shard)"
            )
        if n and (last + 1 != n or table.start[0] != 0):
            raise CorruptShardError(
                name,
                f"chunk indexes cover log times {table.start[:1]}..{last} "
                f"but the file has {n} messages",
            )
        if int((table.offset + table.length).max(initial=0)) > summary_start:
            raise CorruptShardError(name, "chunk index points past the data section")
        return table

    def chunk_of(self, log_time: int) -> int:
        """Number of the chunk whose log times cover ``log_time``."""
        return int(np.searchsorted(self.start, log_time, side="right")) - 1


def read_chunk_record(f: io.BufferedIOBase | int, table: ChunkTable, k: int) -> bytes:
    """The bytes of chunk record ``k`` (``table.length[k]`` of them, fewer if truncated).

    A file with a descriptor is read with one ``os.pread`` (no seek, no buffer copy); a file
    object without one (``io.BytesIO``) with seek + read.

    Args:
        f: The file, opened for binary reading (seekable), or its descriptor.
        table: Its chunk table.
        k: Chunk number (index into ``table``).
    """
    offset, length = int(table.offset[k]), int(table.length[k])
    if isinstance(f, int):
        return os.pread(f, length, offset)
    try:
        fd = f.fileno()
    except (OSError, AttributeError):  # io.UnsupportedOperation is an OSError
        f.seek(offset)
        return f.read(length)
    return os.pread(fd, length, offset)


def _where(table: ChunkTable, k: int) -> str:
    """Chunk ``k`` of ``table`` in error messages."""
    return f"chunk {k} at byte {int(table.offset[k])}"


def chunk_messages(
    raw: bytes, table: ChunkTable, k: int, dctx: zstandard.ZstdDecompressor, name: str
) -> dict[int, memoryview]:
    """The messages of chunk record ``raw`` (chunk ``k`` of ``table``): ``{log_time: data}``.

    Decompresses the chunk (zstd or uncompressed) and checks its size and CRC before
    anything is returned: the views are of verified bytes only. Message records of any
    channel are returned, other records are skipped.

    Raises:
        CorruptShardError: A truncated chunk, another record type, an unsupported
            compression, or data that does not decompress / match its size and CRC.
    """
    if len(raw) != table.length[k] or len(raw) < _CHUNK_HEAD.size + 4:
        raise CorruptShardError(name, f"truncated {_where(table, k)}")
    op, _, _, _, usize, crc = _CHUNK_HEAD.unpack_from(raw, 0)
    if op != OP_CHUNK:
        raise CorruptShardError(name, f"{_where(table, k)}: not a chunk record (opcode {op})")
    if usize > MAX_CHUNK_UNCOMPRESSED_BYTES:
        raise CorruptShardError(
            name,
            f"{_where(table, k)}: uncompressed size {usize} bytes "
            f"(expected at most {MAX_CHUNK_UNCOMPRESSED_BYTES})",
        )
    p = _CHUNK_HEAD.size
    (clen,) = _U32.unpack_from(raw, p)
    if p + 4 + clen + 8 > len(raw):
        raise CorruptShardError(
            name, f"{_where(table, k)}: compression name of {clen} bytes overruns the chunk"
        )
    compression = raw[p + 4 : p + 4 + clen]
    p += 4 + clen
    (dlen,) = _U64.unpack_from(raw, p)
    if p + 8 + dlen != len(raw):
        raise CorruptShardError(
            name,
            f"{_where(table, k)}: records of {dlen} bytes do not end where the chunk does "
            f"({len(raw) - p - 8} bytes left)",
        )
    data = memoryview(raw)[p + 8 :]
    try:
        if compression == b"zstd":
            declared = zstandard.frame_content_size(data)  # -1: not in the frame header
            if declared not in (-1, usize):  # checked first: zstd allocates what it says
                raise CorruptShardError(
                    name,
                    f"{_where(table, k)}: zstd frame of {declared} bytes, the chunk says {usize}",
                )
            out = dctx.decompress(data, max_output_size=usize)
        elif compression == b"":
            out = bytes(data)
        else:
            raise CorruptShardError(
                name,
                f"{_where(table, k)}: unsupported compression "
                f"{compression.decode('utf-8', 'replace')}",
            )
    except zstandard.ZstdError as e:
        raise CorruptShardError(name, f"{_where(table, k)}: zstd decompression failed: {e}") from e
    if len(out) != usize or (crc and zlib.crc32(out) != crc):
        raise CorruptShardError(name, f"{_where(table, k)}: CRC / size mismatch (corrupt data)")
    messages: dict[int, memoryview] = {}
    view = memoryview(out)
    i, n = 0, len(out)
    while i + _RECORD_HEAD_BYTES <= n:
        op = out[i]
        (length,) = _U64.unpack_from(out, i + 1)
        if i + _RECORD_HEAD_BYTES + length > n:
            break  # overruns: reported below
        if op == OP_MESSAGE:
            if length < _MSG_FIXED_BYTES:
                raise CorruptShardError(
                    name, f"{_where(table, k)}: message record of {length} bytes (too short)"
                )
            log_time = _MSG_HEAD.unpack_from(out, i)[4]
            body = i + _RECORD_HEAD_BYTES
            messages[log_time] = view[body + _MSG_FIXED_BYTES : body + length]
        i += _RECORD_HEAD_BYTES + length
    if i != n:
        raise CorruptShardError(name, f"{_where(table, k)}: records overrun the chunk")
    return messages


def read_chunk_messages(
    f: io.BufferedIOBase | int,
    table: ChunkTable,
    k: int,
    dctx: zstandard.ZstdDecompressor,
    name: str,
) -> dict[int, memoryview]:
    """The messages of chunk ``k``: ``{log_time: data}``, views into the decompressed chunk.

    Reads only the chunk record (:func:`read_chunk_record`), decompresses it and checks its
    size and CRC (:func:`chunk_messages`).

    Args:
        f: The file, opened for binary reading (seekable), or its descriptor.
        table: Its chunk table.
        k: Chunk number (index into ``table``).
        dctx: A zstd decompressor (reused across calls).
        name: The file's name in error messages.

    Raises:
        CorruptShardError: A truncated chunk, another record type, an unsupported
            compression, or data that does not decompress / match its size and CRC.
    """
    return chunk_messages(read_chunk_record(f, table, k), table, k, dctx, name)
