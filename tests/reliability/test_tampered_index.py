"""A rewritten (valid) index whose rows no longer match their samples fails ``gneva check``.

Two ways: the manifest's checksum of ``index.parquet`` (any change), and, for a cache whose
manifest records no checksum (older gneva), the comparison of every index column that the
sample records with the decoded sample. Readers (Dataset, split, train) refuse a changed
index instead of using the wrong rows.
"""

from __future__ import annotations

import itertools
import json
from collections.abc import Sequence
from pathlib import Path

import polars as pl
import pytest

from gneva_data.cache.check import check_cache
from gneva_data.cache.layout import read_index
from gneva_data.dataset import GnevaDataset
from gneva_data.errors import CacheError
from tests.reliability.helpers import (
    assert_clean_failure,
    interaction_raw,
    prep_args,
    require_shared,
    run_cli,
)

pytestmark = pytest.mark.realdata

#: column -> a changed value for row 0 (computed from the old value).
EDITS = {
    "split": lambda v: "val" if v != "val" else "train",
    "scenario_label": lambda v: "merging",
    "target_track_id": lambda v: f"{v}9",
    "num_polylines": lambda v: v + 1,
    "future_steps": lambda v: v - 1,
    "position": lambda v: v + 1 if v == 0 else v - 1,
    "location": lambda v: "DR_CHN_Merging_ZS0",
    "num_agents": lambda v: v + 1,
    "history_steps": lambda v: v - 1,
    "origin_x": lambda v: v + 0.5,
    "heading_rad": lambda v: v + 0.1,
    "map_radius_m": lambda v: v * 2,
    "payload_bytes": lambda v: v + 8,
    "has_future": lambda v: not v,
}


@pytest.fixture(scope="module")
def cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    require_shared()
    tmp = tmp_path_factory.mktemp("tamper")
    out = tmp / "cache"
    result = run_cli(*prep_args(interaction_raw(tmp), out))
    assert result.code == 0, result.output
    return out


def _copy(cache: Path, dst: Path) -> Path:
    import shutil

    shutil.copytree(cache, dst)
    return dst


def _tamper(cache: Path, column: str) -> None:
    index = read_index(cache)
    row = index.row(0, named=True)
    new = EDITS[column](row[column])
    index = index.with_columns(
        pl.when(pl.int_range(pl.len()) == 0)
        .then(pl.lit(new, dtype=index.schema[column]))
        .otherwise(pl.col(column))
        .alias(column)
    )
    index.write_parquet(cache / "index.parquet", compression="zstd")


def _strip_checksums(cache: Path) -> None:
    m = json.loads((cache / "manifest.json").read_text())
    m.pop("files", None)
    m.pop("manifest_sha256", None)
    (cache / "manifest.json").write_text(json.dumps(m))


@pytest.mark.parametrize("column", sorted(EDITS))
def test_tampered_index_column_fails_check(cache: Path, tmp_path: Path, column: str) -> None:
    work = _copy(cache, tmp_path / "c")
    _tamper(work, column)
    report = check_cache(work)
    assert not report.ok and any("index.parquet" in p for p in report.problems), report.problems
    result = run_cli("check", work)
    assert_clean_failure(result, 1, "index.parquet")
    with pytest.raises(CacheError, match=r"index\.parquet"):
        GnevaDataset(work)
    result = run_cli("split", "--cache", work, "--scenario", "roundabout")
    assert_clean_failure(result, 1, "index.parquet")

    # without the manifest's checksums (an older cache): the column comparison finds it
    _strip_checksums(work)
    report = check_cache(work)
    assert not report.ok, report.problems
    assert any(repr(column) in p or "position" in p for p in report.problems), report.problems


def test_train_refuses_a_tampered_index(cache: Path, tmp_path: Path) -> None:
    work = _copy(cache, tmp_path / "c")
    _tamper(work, "split")
    result = run_cli("train", "--cache", work, "--out", tmp_path / "run", "--epochs", "1",
                     "--no-progress")  # fmt: skip
    assert_clean_failure(result, 1, "index.parquet")
    assert not (tmp_path / "run" / "checkpoints").exists()


#: The default test flips every n-th of the first :data:`FLIP_HEAD` bytes of ``index.parquet``
#: (the first data pages: sample ids, datasets, splits, strings where polars panicked), then
#: every :data:`FLIP_EVERY`-th byte of the rest; ``-m slow`` runs :data:`SLOW_CASES`.
FLIP_HEAD, FLIP_HEAD_EVERY, FLIP_EVERY = 600, 7, 61
#: Every n-th flip also runs ``gneva check`` through the CLI.
FLIP_CLI_EVERY = 40


def _flip_sweep(
    work: Path, cache: Path, positions: Sequence[int], masks: tuple[int, ...], *, deep: bool
) -> None:
    """Flip each byte at ``positions`` with each mask: check reports, never raises or panics.

    polars panics (``PanicException``, a ``BaseException``: the CLI's exit 70) on string data
    that is not UTF-8, which pyarrow hands on unless the table is validated in full.
    """
    work = _copy(cache, work)
    index = work / "index.parquet"
    data = (cache / "index.parquet").read_bytes()
    raised: list[str] = []
    passed: list[int] = []
    n = 0
    for mask in masks:
        for pos in positions:
            if pos >= len(data):
                break
            b = bytearray(data)
            b[pos] ^= mask
            index.write_bytes(bytes(b))
            try:
                report = check_cache(work, deep=deep)
            except BaseException as e:  # a panic, or any error: check must never raise
                raised.append(f"byte {pos} ^ {mask:#x}: {type(e).__name__}: {e}"[:200])
                continue
            if report.ok:
                passed.append(pos)
            if n % FLIP_CLI_EVERY == 0:
                result = run_cli("check", work)
                assert result.code != 70, (pos, mask, result.output[-2000:])
                assert_clean_failure(result, 1, "index.parquet")
            n += 1
    assert not raised, f"{len(raised)} flips made check raise: {raised[:5]}"
    assert not passed, f"check passed {len(passed)} damaged indexes, e.g. byte {passed[:5]}"
    assert n > 0


def test_flipped_index_bytes_never_crash_check(cache: Path, tmp_path: Path) -> None:
    """A dense sample of single-byte flips of a real index (quick check: the index is read
    and grouped as in deep mode; the slow test decodes the samples too)."""
    size = (cache / "index.parquet").stat().st_size
    _flip_sweep(tmp_path / "head", cache, range(4, FLIP_HEAD, FLIP_HEAD_EVERY), (0xFF,),
                deep=False)  # fmt: skip
    _flip_sweep(tmp_path / "rest", cache, range(FLIP_HEAD, size, FLIP_EVERY), (0xFF,), deep=False)


#: The slow sweep's cases: (mask, stride over the column chunks). Every byte gets ``0xFF``
#: (strings no longer UTF-8, lengths and offsets far off); the single-bit masks flip every
#: byte outside the column chunks (the Thrift metadata written after each chunk, the page
#: indexes, the footer: varint continuation bits, types, lengths, offsets) and every
#: :data:`CHUNK_STRIDE`-th byte inside them, whose other bytes the ``0xFF`` case flips.
CHUNK_STRIDE = 7
SLOW_CASES = {"all_bits": (0xFF, 1), "low_bit": (0x01, CHUNK_STRIDE),
              "high_bit": (0x80, CHUNK_STRIDE)}  # fmt: skip


def _column_chunks(path: Path) -> list[tuple[int, int]]:
    """(first byte, end) of every column chunk of a Parquet file, in file order."""
    import pyarrow.parquet as pq

    meta = pq.ParquetFile(path).metadata
    chunks = []
    for g in range(meta.num_row_groups):
        for c in range(meta.num_columns):
            col = meta.row_group(g).column(c)
            first = col.dictionary_page_offset if col.has_dictionary_page else col.data_page_offset
            chunks.append((first, first + col.total_compressed_size))
    return sorted(chunks)


def _sweep_positions(path: Path, stride: int) -> list[int]:
    """Every byte outside the column chunks, every ``stride``-th byte inside them."""
    size = path.stat().st_size
    inside = bytearray(size)
    for first, end in _column_chunks(path):
        inside[first:end] = b"\x01" * (end - first)
    return [p for p in range(size) if not inside[p] or p % stride == 0]


def test_sweep_positions_cover_the_metadata(cache: Path) -> None:
    path = cache / "index.parquet"
    data = path.read_bytes()
    chunks = _column_chunks(path)
    footer = len(data) - 8 - int.from_bytes(data[-8:-4], "little")
    assert chunks[0][0] == 4 and chunks[-1][1] <= footer  # after the magic, before the footer
    assert all(end <= nxt for (_, end), (nxt, _) in itertools.pairwise(chunks))
    positions = set(_sweep_positions(path, CHUNK_STRIDE))
    assert set(range(footer, len(data))) <= positions and {0, 1, 2, 3} <= positions
    inside = sum(end - first for first, end in chunks)
    assert len(positions) < len(data) - inside + inside / CHUNK_STRIDE + len(chunks)
    assert set(_sweep_positions(path, 1)) == set(range(len(data)))


@pytest.mark.slow
@pytest.mark.parametrize("case", list(SLOW_CASES))
def test_every_flipped_index_byte_never_crashes_check(
    cache: Path, tmp_path: Path, case: str
) -> None:
    """Deep check of the flips of :data:`SLOW_CASES` (``pytest -m slow``; one case each)."""
    mask, stride = SLOW_CASES[case]
    positions = _sweep_positions(cache / "index.parquet", stride)
    _flip_sweep(tmp_path / case, cache, positions, (mask,), deep=True)
