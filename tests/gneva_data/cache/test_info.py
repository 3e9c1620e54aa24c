"""cache_info / format_info on a small cache built with the shard writers."""

from __future__ import annotations

import json
from collections import Counter
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from gneva_data.cache.info import cache_info, format_info
from gneva_data.cache.layout import CacheLayout, file_sha256, index_row, write_index
from gneva_data.cache.shards import ShardFormat, write_shard
from gneva_data.errors import CacheError
from gneva_data.sample import Sample
from gneva_data.testing import random_sample
from gneva_data.types import ScenarioLabel

LOCATIONS = ("DR_USA_Roundabout_FT", "DR_CHN_Merging_ZS", "DR_USA_Intersection_MA")


def _samples(n: int, seed: int) -> list[Sample]:
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        loc = LOCATIONS[i % 3]
        split = ("train", "val", "test")[i % 4 % 3]
        s = random_sample(
            rng,
            future_steps=None if split == "test" else 30,
            sample_id=f"interaction/{split}/{loc}/{i}/1",
        )
        out.append(
            replace(s, location=loc, split=split, scenario_label=ScenarioLabel.from_code(i % 2))
        )
    return out


@pytest.fixture
def cache(tmp_path: Path) -> tuple[Path, list[Sample]]:
    layout = CacheLayout(tmp_path)
    layout.shards_dir.mkdir(parents=True)
    samples = _samples(40, 0)
    parts = {
        "part-0.mcap": (samples[:25], ShardFormat.MCAP),
        "part-1.parquet": (samples[25:], ShardFormat.PARQUET),
    }
    rows, entries = [], []
    for name, (ss, fmt) in parts.items():
        sizes = write_shard(layout.shard_path(name), ss, fmt)
        rows += [index_row(s, name, p, payload_bytes=n) for p, (s, n) in enumerate(zip(ss, sizes))]
        entries.append(
            {
                "name": name,
                "format": str(fmt),
                "samples": len(ss),
                "bytes": layout.shard_path(name).stat().st_size,
                "sha256": file_sha256(layout.shard_path(name)),
            }
        )
    write_index(rows, layout.index_path)
    manifest = {
        "format_version": 1,
        "gneva_version": "0.1.0",
        "created_utc": "2026-01-01T00:00:00Z",
        "dataset": "interaction",
        "options": {"map_radius_m": 50.0, "shard_samples": 25},
        "sources": [],
        "inputs": [
            {
                "key": "a.csv",
                "split": "train",
                "status": "written",
                "samples": 40,
                "reason": None,
                "rejected_scenarios": [
                    {"key": "7", "reason": "target too short"},
                    {"key": "9", "reason": "target too short"},
                ],
            },
            {
                "key": "b.csv",
                "split": "val",
                "status": "rejected",
                "samples": 0,
                "reason": "bad header",
                "rejected_scenarios": [],
            },
        ],
        "shards": entries,
        "counts": {
            "inputs": 2,
            "inputs_written": 1,
            "inputs_rejected": 1,
            "samples": 40,
            "scenarios_rejected": 2,
        },
    }
    layout.manifest_path.write_text(json.dumps(manifest))
    return tmp_path, samples


def test_counts_match_samples(cache: tuple[Path, list[Sample]]) -> None:
    root, samples = cache
    info = cache_info(root)
    assert info["samples"] == len(samples)
    for col in ("dataset", "split", "location", "scenario_label"):
        expected = Counter(str(getattr(s, col)) for s in samples)
        got = {r["value"]: r["samples"] for r in info["counts_by"][col]}
        assert got == dict(expected), col
    assert info["has_future"] == sum(s.has_future for s in samples)
    assert info["history_steps"] == {"10": 40}


def test_shard_sizes_and_rejections(cache: tuple[Path, list[Sample]]) -> None:
    root, samples = cache
    info = cache_info(root)
    shard_dir = CacheLayout(root).shards_dir
    sizes = {p.suffix.lstrip("."): p.stat().st_size for p in shard_dir.iterdir()}
    assert info["shards"]["count"] == 2
    assert info["shards"]["by_format"]["mcap"]["bytes_per_sample"] == pytest.approx(
        sizes["mcap"] / 25
    )
    assert info["shards"]["by_format"]["parquet"]["samples"] == 15
    assert info["bytes_per_sample"] == pytest.approx(sum(sizes.values()) / 40)
    assert info["mean_agents"] == pytest.approx(np.mean([s.num_agents for s in samples]))
    assert info["rejected"] == {
        "inputs": 1,
        "scenarios": 2,
        "reasons": {"target too short": 2, "bad header": 1},
    }
    assert info["options"]["shard_samples"] == 25
    json.dumps(info)  # JSON-able


def test_format_info_mentions_everything(cache: tuple[Path, list[Sample]]) -> None:
    root, _ = cache
    text = format_info(cache_info(root))
    for word in (
        *LOCATIONS,
        "intersection",
        "roundabout",
        "mcap",
        "parquet",
        "bad header",
        "map_radius_m",
        "40 samples",
    ):
        assert word in text, word


def test_missing_cache_raises(tmp_path: Path) -> None:
    with pytest.raises(CacheError, match="manifest"):
        cache_info(tmp_path)
