"""gneva_data._io: atomic writes (temporary sibling, fsync, rename) and file hashing."""

from __future__ import annotations

import errno
import hashlib
import json
import os
from pathlib import Path

import pytest

from gneva_data import _io
from gneva_data._io import (
    atomic_path,
    atomic_write,
    file_digest,
    fsync_dir,
    is_tmp_path,
    sha256_file,
    tmp_path_for,
    write_bytes_atomic,
    write_json_atomic,
    write_text_atomic,
)


def _leftovers(folder: Path) -> list[Path]:
    return [p for p in folder.iterdir() if is_tmp_path(p)]


def test_tmp_name_is_a_recognised_sibling(tmp_path: Path) -> None:
    tmp = tmp_path_for(tmp_path / "index.parquet")
    assert tmp.parent == tmp_path and tmp.name == f"index.parquet.tmp-{os.getpid()}"
    assert is_tmp_path(tmp) and is_tmp_path(str(tmp))
    assert not is_tmp_path(tmp_path / "index.parquet")
    assert not is_tmp_path(tmp_path / "x.tmp-")


@pytest.mark.parametrize("mode", ["wb", "w"])
def test_atomic_write_round_trip(tmp_path: Path, mode: str) -> None:
    path = tmp_path / "sub" / "f.bin"  # the folder is created
    data = "ä line\nnext\n"
    with atomic_write(path, mode) as f:  # type: ignore[arg-type]
        f.write(data.encode() if mode == "wb" else data)
        assert not path.exists()  # nothing at the final name until the block ends
        assert _leftovers(path.parent) == [tmp_path_for(path)]
    assert path.read_bytes() == data.encode()
    assert _leftovers(path.parent) == []


def test_an_error_in_the_block_keeps_the_old_file(tmp_path: Path) -> None:
    path = tmp_path / "f.json"
    path.write_text("old\n")
    with pytest.raises(ZeroDivisionError), atomic_write(path, "w") as f:
        f.write("half")
        raise ZeroDivisionError
    assert path.read_text() == "old\n"
    assert _leftovers(tmp_path) == []


def test_a_failed_rename_keeps_the_old_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "f.bin"
    path.write_bytes(b"old")

    def full(src: object, dst: object) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(_io.os, "replace", full)
    with pytest.raises(OSError, match="No space left") as info:
        write_bytes_atomic(b"new", path)
    assert info.value.filename == str(path)  # an unnamed OSError gets the final path
    assert info.value.errno == errno.ENOSPC
    assert path.read_bytes() == b"old"
    assert _leftovers(tmp_path) == []


def test_atomic_path_for_path_writers(tmp_path: Path) -> None:
    path = tmp_path / "f.txt"
    with atomic_path(path) as tmp:
        assert tmp == tmp_path_for(path)
        tmp.write_text("x")
    assert path.read_text() == "x" and _leftovers(tmp_path) == []
    with pytest.raises(RuntimeError), atomic_path(path) as tmp:
        tmp.write_text("half")
        raise RuntimeError
    assert path.read_text() == "x" and _leftovers(tmp_path) == []


def test_text_is_written_without_newline_translation(tmp_path: Path) -> None:
    write_text_atomic("a\nb\n", tmp_path / "t.txt")
    assert (tmp_path / "t.txt").read_bytes() == b"a\nb\n"


def test_json_format(tmp_path: Path) -> None:
    obj = {"b": [1, 2.5, float("nan")], "a": {"z": None, "y": "é"}}
    write_json_atomic(obj, tmp_path / "one.json")
    write_json_atomic(obj, tmp_path / "two.json", indent=2)
    one = (tmp_path / "one.json").read_text(encoding="utf-8")
    assert one == json.dumps(obj, indent=1, sort_keys=True) + "\n"
    assert one.startswith('{\n "a": {\n  "y": "\\u00e9",\n  "z": null\n },\n "b": [\n  1,')
    assert "NaN" in one
    two = (tmp_path / "two.json").read_text(encoding="utf-8")
    assert two == json.dumps(obj, indent=2, sort_keys=True) + "\n"
    assert _leftovers(tmp_path) == []


def test_json_that_cannot_be_serialised_writes_nothing(tmp_path: Path) -> None:
    with pytest.raises(TypeError):
        write_json_atomic({"x": object()}, tmp_path / "bad.json")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("size", [0, 1, (1 << 20) + 17])
def test_digest_equals_hashlib(tmp_path: Path, size: int) -> None:
    data = os.urandom(size)
    path = tmp_path / "blob"
    path.write_bytes(data)
    assert sha256_file(path) == hashlib.sha256(data).hexdigest()
    assert file_digest(path) == (size, hashlib.sha256(data).hexdigest())


def test_fsync_dir_tolerates_unsupported_file_systems(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    fsync_dir(tmp_path)  # supported here
    real = os.fsync

    def unsupported(fd: int) -> None:
        raise OSError(errno.EINVAL, "Invalid argument")

    monkeypatch.setattr(_io.os, "fsync", unsupported)
    fsync_dir(tmp_path)

    def broken(fd: int) -> None:
        raise OSError(errno.EIO, "Input/output error")

    monkeypatch.setattr(_io.os, "fsync", broken)
    with pytest.raises(OSError, match="Input/output"):
        fsync_dir(tmp_path)
    monkeypatch.setattr(_io.os, "fsync", real)
