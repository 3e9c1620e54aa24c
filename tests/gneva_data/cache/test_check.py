"""check_cache on good and broken caches (built here with the shard writers + write_index)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from gneva_data.cache.check import check_cache
from gneva_data.cache.layout import (
    INDEX_COLUMNS,
    CacheLayout,
    file_sha256,
    index_row,
    read_index,
    read_manifest,
    write_index,
)
from gneva_data.cache.manifest import write_manifest
from gneva_data.cache.records import ManifestRecord
from gneva_data.cache.shards import ShardFormat, write_shard
from gneva_data.errors import CacheError
from gneva_data.sample import Sample
from gneva_data.testing import random_sample


def build_cache(root: Path, shards: dict[str, list[Sample]], fmt: ShardFormat) -> dict:
    """A cache in the shape prep writes: shards, index, manifest (JSON written here)."""
    layout = CacheLayout(root)
    layout.shards_dir.mkdir(parents=True, exist_ok=True)
    rows, entries = [], []
    for name, samples in shards.items():
        path = layout.shard_path(name)
        sizes = write_shard(path, samples, fmt)
        rows += [
            index_row(s, name, p, payload_bytes=n) for p, (s, n) in enumerate(zip(samples, sizes))
        ]
        entries.append(
            {
                "name": name,
                "format": str(fmt),
                "samples": len(samples),
                "bytes": path.stat().st_size,
                "sha256": file_sha256(path),
            }
        )
    write_index(rows, layout.index_path)
    n = len(rows)
    manifest = {
        "format_version": 1,
        "gneva_version": "0.1.0",
        "created_utc": "2026-01-01T00:00:00Z",
        "dataset": "interaction",
        "options": {"map_radius_m": 50.0},
        "sources": [{"key": "a.csv", "bytes": 1, "sha256": "0" * 64}],
        "inputs": [
            {
                "key": "a.csv",
                "split": "train",
                "status": "written",
                "samples": n,
                "reason": None,
                "rejected_scenarios": [],
            }
        ],
        "shards": entries,
        "counts": {
            "inputs": 1,
            "inputs_written": 1,
            "inputs_rejected": 0,
            "samples": n,
            "scenarios_rejected": 0,
        },
    }
    write_manifest(ManifestRecord.from_json(manifest), layout.manifest_path)  # sealed
    return manifest


def make_samples(n: int, seed: int, prefix: str = "s") -> list[Sample]:
    rng = np.random.default_rng(seed)
    return [random_sample(rng, sample_id=f"interaction/train/DR_T/{prefix}{i}/1") for i in range(n)]


FORMATS = [
    pytest.param(ShardFormat.MCAP, id="mcap"),
    pytest.param(ShardFormat.PARQUET, id="parquet"),
]


@pytest.fixture(params=FORMATS)
def cache(tmp_path: Path, request: pytest.FixtureRequest) -> Path:
    fmt = request.param
    build_cache(
        tmp_path,
        {f"part-0.{fmt}": make_samples(30, 1, "a"), f"part-1.{fmt}": make_samples(25, 2, "b")},
        fmt,
    )
    return tmp_path


def _shard(cache: Path, i: int = 0) -> Path:
    return sorted(CacheLayout(cache).shards_dir.iterdir())[i]


def test_good_cache_is_ok(cache: Path) -> None:
    report = check_cache(cache)
    assert report.ok, report.problems
    assert report.problems == [] and report.warnings == []
    assert report.samples_checked == 55 and report.index_rows == 55 and report.shards_checked == 2
    assert check_cache(cache, deep=False, progress=True).ok


def test_flipped_byte_detected(cache: Path) -> None:
    shard = _shard(cache)
    data = bytearray(shard.read_bytes())
    data[len(data) // 3] ^= 0x10
    shard.write_bytes(bytes(data))
    shallow = check_cache(cache, deep=False)
    assert not shallow.ok
    assert any("sha256" in p and shard.name in p for p in shallow.problems)
    deep = check_cache(cache)
    # the reader itself also notices (chunk CRC / page checksum), naming shard and sample
    assert any(
        shard.name in p and "interaction/train/DR_T/a" in p and "sha256" not in p
        for p in deep.problems
    ), deep.problems


def test_truncated_shard_detected(cache: Path) -> None:
    shard = _shard(cache, 1)
    shard.write_bytes(shard.read_bytes()[:-7])
    report = check_cache(cache)
    assert not report.ok
    assert any("bytes, manifest says" in p and shard.name in p for p in report.problems)
    assert any("truncated" in p or "unreadable" in p for p in report.problems), report.problems


def test_missing_shard(cache: Path) -> None:
    shard = _shard(cache)
    shard.unlink()
    report = check_cache(cache)
    assert not report.ok
    assert any("file missing" in p and shard.name in p for p in report.problems)


def _rewrite_index(cache: Path, df: pl.DataFrame) -> None:
    write_index(df, CacheLayout(cache).index_path)


def test_index_problems(cache: Path) -> None:
    df = read_index(cache)
    ids = df["sample_id"].to_list()
    # swap two ids (decode mismatch), push one position past the end, duplicate one row
    df = df.with_columns(
        pl.when(pl.col("sample_id") == ids[0])
        .then(pl.lit(ids[1]))
        .when(pl.col("sample_id") == ids[1])
        .then(pl.lit(ids[0]))
        .otherwise(pl.col("sample_id"))
        .alias("sample_id"),
        pl.when(pl.col("sample_id") == ids[5])
        .then(999)
        .otherwise(pl.col("position"))
        .alias("position"),
    )
    df = pl.concat([df, df.slice(10, 1)])
    _rewrite_index(cache, df)
    report = check_cache(cache)
    assert not report.ok
    text = "\n".join(report.problems)
    assert f"sample {ids[10]}: appears 2 times" in text
    assert "position 999 outside the shard" in text and ids[5] in text
    assert "index has 56 rows but the manifest counts 55" in text
    assert f"holds sample {ids[0]!r}" in text


def test_stray_tmp_file_is_a_warning(cache: Path) -> None:
    layout = CacheLayout(cache)
    (layout.shards_dir / "part-9.mcap.tmp-4242").write_bytes(b"half")
    report = check_cache(cache)
    assert report.ok
    assert any("part-9.mcap.tmp-4242" in w for w in report.warnings)


def test_unlisted_shard_is_a_warning(cache: Path) -> None:
    (CacheLayout(cache).shards_dir / "extra.mcap").write_bytes(b"x")
    report = check_cache(cache)
    assert report.ok and any("extra.mcap" in w for w in report.warnings)


def test_missing_manifest_and_index(cache: Path) -> None:
    layout = CacheLayout(cache)
    layout.manifest_path.unlink()
    report = check_cache(cache)
    assert not report.ok and any("manifest not found" in p for p in report.problems)
    layout.index_path.unlink()
    report = check_cache(cache)
    assert any("index not found" in p for p in report.problems)


@pytest.mark.parametrize(
    "edit, match",
    [
        pytest.param(lambda m: m.pop("shards"), "lacks keys", id="missing-key"),
        pytest.param(lambda m: m.update(format_version=99), "format version 99", id="version"),
        pytest.param(lambda m: m["shards"][0].pop("sha256"), "shards\\[0\\]", id="shard-key"),
        pytest.param(lambda m: m["counts"].pop("samples"), "counts", id="counts-key"),
    ],
)
def test_read_manifest_validates(cache: Path, edit, match: str) -> None:
    path = CacheLayout(cache).manifest_path
    m = json.loads(path.read_text())
    assert read_manifest(cache).to_json() == m
    edit(m)
    path.write_text(json.dumps(m))
    with pytest.raises(CacheError, match=match):
        read_manifest(cache)
    path.write_text("{not json")
    with pytest.raises(CacheError, match="invalid manifest JSON"):
        read_manifest(cache)


def test_index_row_and_read_index(tmp_path: Path) -> None:
    s = make_samples(1, 3)[0]
    row = index_row(s, "part-0.mcap", 7)
    assert tuple(row) == INDEX_COLUMNS
    assert row["num_map_points"] == s.map_points.shape[0]
    assert row["origin_x"] == float(s.origin_xy[0]) and row["position"] == 7
    assert row["payload_bytes"] > 0 and row["scenario_label"] == s.scenario_label.value
    with pytest.raises(CacheError, match="index not found"):
        read_index(tmp_path)
    write_index([row], CacheLayout(tmp_path).index_path)
    df = read_index(tmp_path)
    assert df.columns == list(INDEX_COLUMNS) and df.row(0, named=True) == row
    assert row["group_id"] == f"{s.dataset}/{s.split}/{s.location}/{s.scenario_id}"
    # a version 1 index (no group_id) is read with the group derived from its columns
    df.drop("group_id").write_parquet(CacheLayout(tmp_path).index_path)
    assert read_index(tmp_path).row(0, named=True) == row
    with pytest.raises(CacheError, match="lack columns"):
        write_index([{"sample_id": "x"}], tmp_path / "bad.parquet")
    pl.DataFrame({"sample_id": ["x"]}).write_parquet(CacheLayout(tmp_path).index_path)
    with pytest.raises(CacheError, match="lacks columns"):
        read_index(tmp_path)


def test_tmp_path_pattern(tmp_path: Path) -> None:
    from gneva_data.cache.layout import is_tmp_path

    tmp = CacheLayout.tmp_path_for(tmp_path / "index.parquet")
    assert is_tmp_path(tmp) and tmp.parent == tmp_path and tmp.name.startswith("index.parquet")
    assert not is_tmp_path(tmp_path / "index.parquet")
