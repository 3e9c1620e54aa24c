"""File safety: atomic writes (temporary sibling, fsync, rename, fsync of the folder) and hashing.

Every file gneva writes goes through :func:`atomic_path` (for writers that take a path:
polars, pyarrow, torch, the shard writers) or :func:`atomic_write` (for a file handle):

1. the content is written to ``<final name>.tmp-<pid>`` in the same folder
   (:func:`tmp_path_for`; :func:`is_tmp_path` recognises such names, so an interrupted
   write is never read as data and can be cleaned up, docs/cache_format.md);
2. the temporary file is flushed and fsynced, then renamed over the final name
   (:func:`os.replace`, atomic on POSIX), then the folder is fsynced (:func:`fsync_dir`) so
   the rename survives a power cut;
3. on any error the temporary file is removed and the error propagates; an
   :class:`OSError` without a file name gets the final path (:func:`os_error_naming`), so a
   full disk is reported as "<path>: No space left on device".

Readers see either the old file or the complete new one, never a half-written one.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import json
import os
import re
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any, Literal

from gneva_data.errors import os_error_naming

#: Names of temporary (incomplete) files: ``<final name>.tmp-<pid>``.
TMP_PATTERN = re.compile(r"\.tmp-\d+$")
#: Block size of :func:`sha256_file` reads (1 MiB).
HASH_BLOCK_BYTES = 1 << 20
#: ``errno`` values of a folder fsync that the platform / file system does not support.
_FSYNC_DIR_UNSUPPORTED = frozenset(
    {errno.EINVAL, errno.ENOTSUP, errno.EOPNOTSUPP, errno.EBADF, errno.EISDIR, errno.EACCES}
)


def tmp_path_for(final: str | Path) -> Path:
    """Temporary sibling of ``final`` for this process (``<name>.tmp-<pid>``, same folder)."""
    final = Path(final)
    return final.with_name(f"{final.name}.tmp-{os.getpid()}")


def is_tmp_path(path: str | Path) -> bool:
    """True for temporary (incomplete) files, ``*.tmp-<pid>`` (:data:`TMP_PATTERN`)."""
    return TMP_PATTERN.search(Path(path).name) is not None


def fsync_dir(folder: str | Path) -> None:
    """Flush a folder to disk (fsync), so that a rename inside it is durable.

    Platforms and file systems that cannot fsync a folder (``EINVAL``, ``ENOTSUP``, a
    folder that cannot be opened on Windows, ...) are tolerated: the step is skipped.

    Raises:
        OSError: any other error (an I/O error of the folder's file system).
    """
    flags = os.O_RDONLY | getattr(os, "O_DIRECTORY", 0)
    try:
        fd = os.open(folder, flags)
    except OSError as e:
        if e.errno in _FSYNC_DIR_UNSUPPORTED:
            return
        raise
    try:
        os.fsync(fd)
    except OSError as e:
        if e.errno not in _FSYNC_DIR_UNSUPPORTED:
            raise
    finally:
        os.close(fd)


def commit_tmp(tmp: str | Path, path: str | Path) -> None:
    """Make a complete temporary file the final one: fsync it, rename it, fsync the folder.

    For writers that must write the temporary file themselves, over many calls (the prep's
    shard writer); :func:`atomic_path` does this on the success of its block.

    Args:
        tmp: The complete temporary file (:func:`tmp_path_for` of ``path``).
        path: The final file (replaced if it exists).
    """
    fd = os.open(tmp, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
    os.replace(tmp, path)
    fsync_dir(Path(path).parent)


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path to write ``path``'s new content to; commit it on success.

    On a normal exit the temporary file is fsynced and renamed to ``path``, then the
    folder is fsynced. On an exception the temporary file is removed and the exception
    propagates (an :class:`OSError` without a file name gets ``path``). The parent folder
    is created if needed.

    Args:
        path: The final file.

    Yields:
        The temporary sibling (:func:`tmp_path_for`); the block must create it.
    """
    path = Path(path)
    tmp = tmp_path_for(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        yield tmp
        commit_tmp(tmp, path)
    except BaseException as exc:  # e.g. a full disk: never leave a half-written file
        with contextlib.suppress(OSError):
            tmp.unlink()
        named = os_error_naming(exc, path)
        if named is exc:
            raise
        raise named from exc


@contextlib.contextmanager
def atomic_write(
    path: str | Path, mode: Literal["wb", "w"] = "wb", *, encoding: str = "utf-8"
) -> Iterator[IO[Any]]:
    """Open a temporary sibling of ``path`` for writing; rename it to ``path`` on success.

    The handle is flushed and fsynced before the rename; see :func:`atomic_path` for the
    rest (folder fsync, clean-up and error naming).

    Args:
        path: The final file.
        mode: ``"wb"`` (bytes) or ``"w"`` (text).
        encoding: Text encoding (mode ``"w"`` only).

    Yields:
        The open file (closed when the block ends).
    """
    with atomic_path(path) as tmp:
        text = mode == "w"
        with open(tmp, mode, encoding=encoding if text else None) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())


def write_bytes_atomic(data: bytes, path: str | Path) -> None:
    """Write ``data`` to ``path`` atomically (:func:`atomic_write`)."""
    with atomic_write(path, "wb") as f:
        f.write(data)


def write_text_atomic(text: str, path: str | Path, *, encoding: str = "utf-8") -> None:
    """Write ``text`` to ``path`` atomically (:func:`atomic_write`, no newline translation)."""
    write_bytes_atomic(text.encode(encoding), path)


def write_json_atomic(obj: Any, path: str | Path, *, indent: int = 1) -> None:
    """Write ``obj`` as JSON to ``path`` atomically.

    The format: keys sorted, ``indent`` spaces per level, NaN / Infinity allowed, one
    trailing newline (cache files use ``indent=1``, run directories ``indent=2``).
    """
    text = json.dumps(obj, indent=indent, sort_keys=True, allow_nan=True) + "\n"
    write_text_atomic(text, path)


def file_digest(path: str | Path) -> tuple[int, str]:
    """``(size in bytes, hex sha256)`` of a file, read in blocks of :data:`HASH_BLOCK_BYTES`."""
    h = hashlib.sha256()
    size = 0
    with open(path, "rb") as f:
        while block := f.read(HASH_BLOCK_BYTES):
            h.update(block)
            size += len(block)
    return size, h.hexdigest()


def sha256_file(path: str | Path) -> str:
    """Hex sha256 of a file, read in blocks (:func:`file_digest`)."""
    return file_digest(path)[1]
