"""GnevaDataset (lazy reads, selections, history cut) and collate (batch layout)."""

from __future__ import annotations

import math
import pickle
from dataclasses import replace
from pathlib import Path

import numpy as np
import polars as pl
import pytest
import torch
from torch.utils.data import DataLoader

from gneva_data.batch import AGENT_KEYS, FRAME_KEYS, FUTURE_KEYS, MAP_KEYS, STRING_KEYS
from gneva_data.cache.layout import CacheLayout, index_row, write_index
from gneva_data.cache.shards import ShardFormat, write_shard
from gneva_data.dataset import GnevaDataset, collate, cut_history
from gneva_data.errors import ConfigError, CorruptShardError, SampleError
from gneva_data.sample import Sample
from gneva_data.testing import random_sample
from gneva_data.types import MAP_ATTR_NAMES

N = 60


def _samples() -> list[Sample]:
    rng = np.random.default_rng(11)
    out = []
    for i in range(N):
        split = "val" if i % 5 == 0 else ("test" if i % 7 == 0 else "train")
        s = random_sample(
            rng,
            future_steps=None if split == "test" else 30,
            num_polylines=0 if i % 9 == 0 else None,
            sample_id=f"interaction/{split}/DR_T/{i}/1",
        )
        out.append(replace(s, split=split))
    return out


@pytest.fixture(scope="module")
def cache(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[Sample]]:
    root = tmp_path_factory.mktemp("cache")
    layout = CacheLayout(root)
    layout.shards_dir.mkdir()
    samples = _samples()
    rows = []
    for name, part, fmt in (
        ("p0.mcap", samples[:35], ShardFormat.MCAP),
        ("p1.parquet", samples[35:], ShardFormat.PARQUET),
    ):
        sizes = write_shard(layout.shard_path(name), part, fmt)
        rows += [
            index_row(s, name, p, payload_bytes=n) for p, (s, n) in enumerate(zip(part, sizes))
        ]
    write_index(rows, layout.index_path)
    return root, samples


def test_items_equal_written_samples(cache: tuple[Path, list[Sample]]) -> None:
    root, samples = cache
    ds = GnevaDataset(root)
    assert len(ds) == N
    for i in np.random.default_rng(0).permutation(N):
        assert ds[int(i)].equals(samples[i])
    assert ds[-1].sample_id == samples[-1].sample_id
    with pytest.raises(IndexError):
        ds[N]


def test_dataloader_workers_shapes_and_masks(cache: tuple[Path, list[Sample]]) -> None:
    root, samples = cache
    ds = GnevaDataset(root)
    loader = DataLoader(
        ds,
        batch_size=8,
        shuffle=True,
        num_workers=2,
        collate_fn=ds.collate_fn,
        generator=torch.Generator().manual_seed(0),
    )
    seen = []
    for batch in loader:
        assert set(batch) == {*AGENT_KEYS, *MAP_KEYS, *FUTURE_KEYS, *FRAME_KEYS, *STRING_KEYS}
        b, a, h, _ = batch["agent_xy"].shape
        p, lp = batch["map_points"].shape[1:3]
        t = batch["target_future_xy"].shape[1]
        expect = {
            "agent_xy": ((b, a, h, 2), torch.float32),
            "agent_vel": ((b, a, h, 2), torch.float32),
            "agent_heading": ((b, a, h), torch.float32),
            "agent_valid": ((b, a, h), torch.bool),
            "agent_type": ((b, a), torch.int64),
            "agent_size": ((b, a, 2), torch.float32),
            "agent_mask": ((b, a), torch.bool),
            "map_points": ((b, p, lp, 2), torch.float32),
            "map_point_valid": ((b, p, lp), torch.bool),
            "map_type": ((b, p), torch.int64),
            "map_attrs": ((b, p, len(MAP_ATTR_NAMES)), torch.float32),
            "map_mask": ((b, p), torch.bool),
            "target_future_xy": ((b, t, 2), torch.float32),
            "target_future_vel": ((b, t, 2), torch.float32),
            "target_future_heading": ((b, t), torch.float32),
            "target_future_valid": ((b, t), torch.bool),
            "has_future": ((b,), torch.bool),
            "origin_xy": ((b, 2), torch.float64),
            "heading_rad": ((b,), torch.float64),
            "scenario_label": ((b,), torch.int64),
            "index": ((b,), torch.int64),
        }
        for key, (shape, dtype) in expect.items():
            assert tuple(batch[key].shape) == shape and batch[key].dtype == dtype, key
        assert h == 10 and lp == 20 and b <= 8
        for j, i in enumerate(batch["index"].tolist()):
            s = samples[i]
            assert batch["sample_id"][j] == s.sample_id
            assert batch["agent_mask"][j].sum() == s.num_agents
            assert not batch["agent_valid"][j, s.num_agents :].any()
            assert (batch["agent_xy"][j, s.num_agents :] == 0).all()
            np.testing.assert_array_equal(batch["agent_xy"][j, : s.num_agents].numpy(), s.agent_xy)
            np.testing.assert_array_equal(
                batch["agent_size"][j, : s.num_agents].numpy(), np.nan_to_num(s.agent_size)
            )
            assert batch["has_future"][j] == s.has_future
            assert bool(batch["target_future_valid"][j].any()) == bool(
                s.has_future and s.target_future_valid.any()
            )
            assert batch["scenario_label"][j] == s.scenario_label.code
            assert not batch["map_point_valid"][j][~batch["map_mask"][j]].any()
            assert int(batch["map_point_valid"][j].sum()) >= s.map_points.shape[0]
        assert torch.isfinite(batch["agent_size"]).all()
        seen += batch["index"].tolist()
    assert sorted(seen) == list(range(N))


@pytest.mark.parametrize("max_points", [2, 3, 5, 20], ids=lambda m: f"L{m}")
def test_polyline_cutting_preserves_points(max_points: int) -> None:
    rng = np.random.default_rng(max_points)
    samples = [random_sample(rng, num_polylines=int(rng.integers(0, 12))) for _ in range(6)]
    batch = collate(samples, max_points)
    for j, s in enumerate(samples):
        mask, valid = batch["map_mask"][j].numpy(), batch["map_point_valid"][j].numpy()
        pts, types = batch["map_points"][j].numpy(), batch["map_type"][j].numpy()
        assert (pts[~valid] == 0).all()
        row = 0
        for p in range(s.num_polylines):
            line = s.polyline(p)
            n = line.shape[0]
            pieces = 1 if n <= max_points else math.ceil((n - 1) / (max_points - 1))
            rebuilt: list[np.ndarray] = []
            for k in range(pieces):
                assert mask[row] and types[row] == s.map_type[p]
                np.testing.assert_array_equal(batch["map_attrs"][j, row].numpy(), s.map_attrs[p])
                piece = pts[row][valid[row]]
                assert 1 <= piece.shape[0] <= max_points
                assert n == 1 or piece.shape[0] >= 2
                if rebuilt:
                    np.testing.assert_array_equal(piece[0], rebuilt[-1][-1])  # shared end point
                rebuilt.append(piece if k == 0 else piece[1:])
                row += 1
            np.testing.assert_array_equal(np.concatenate(rebuilt), line)
        assert not mask[row:].any()


def test_collate_without_map_and_future() -> None:
    rng = np.random.default_rng(2)
    samples = [
        random_sample(rng, num_polylines=0, future_steps=None, num_agents=1) for _ in range(3)
    ]
    batch = collate(samples, 7)
    assert tuple(batch["map_points"].shape) == (3, 1, 7, 2)
    assert not batch["map_mask"].any() and not batch["map_point_valid"].any()
    assert tuple(batch["agent_xy"].shape[:2]) == (3, 1)
    assert batch["target_future_xy"].shape[1] >= 1 and not batch["target_future_valid"].any()
    assert not batch["has_future"].any()
    assert (batch["index"] == -1).all()
    assert collate(samples, index=[4, 5, 6])["index"].tolist() == [4, 5, 6]


def test_collate_errors() -> None:
    rng = np.random.default_rng(3)
    a, b = random_sample(rng, history_steps=10), random_sample(rng, history_steps=20)
    with pytest.raises(SampleError, match="history lengths"):
        collate([a, b])
    with pytest.raises(ConfigError):
        collate([])
    with pytest.raises(ConfigError):
        collate([a], max_polyline_points=1)
    with pytest.raises(ConfigError):
        collate([a], index=[1, 2])


def test_history_cut(cache: tuple[Path, list[Sample]]) -> None:
    root, samples = cache
    ds = GnevaDataset(root, history_steps=4)
    s, full = ds[3], samples[3]
    np.testing.assert_array_equal(s.agent_xy, full.agent_xy[:, -4:])
    np.testing.assert_array_equal(s.agent_valid, full.agent_valid[:, -4:])
    np.testing.assert_array_equal(s.timestamps_s, full.timestamps_s[6:])
    assert s.num_agents == full.num_agents
    s.validate()
    batch = ds.collate_fn([ds[0], ds[1]])
    assert batch["agent_xy"].shape[2] == 4 and batch["index"].tolist() == [0, 1]
    with pytest.raises(ConfigError, match="history_steps"):
        GnevaDataset(root, history_steps=11)
    with pytest.raises(ConfigError):
        cut_history(full, 0)


def test_split_selections(cache: tuple[Path, list[Sample]]) -> None:
    root, samples = cache
    val = GnevaDataset(root, "val")
    assert [val.sample_id(i) for i in range(len(val))] == [
        s.sample_id for s in samples if s.split == "val"
    ]
    layout = CacheLayout(root)
    layout.splits_dir.mkdir(exist_ok=True)
    chosen = [samples[i].sample_id for i in (17, 3, 40)]
    pl.DataFrame({"sample_id": chosen}).write_parquet(layout.split_path("mine"))
    named = GnevaDataset(root, "mine")
    assert [named.sample_id(i) for i in range(len(named))] == chosen
    assert named[1].equals(samples[3])
    by_file = GnevaDataset(root, split_file=layout.split_path("mine"))
    assert len(by_file) == 3
    by_ids = GnevaDataset(root, sample_ids=chosen[::-1])
    assert by_ids.index_of([chosen[0]]).tolist() == [2]
    assert by_ids.collate_fn([by_ids[2], by_ids[0]])["index"].tolist() == [2, 0]
    with pytest.raises(KeyError):
        by_ids.index_of([samples[0].sample_id])
    with pytest.raises(ConfigError, match="unknown split"):
        GnevaDataset(root, "nosuch")
    with pytest.raises(ConfigError, match="not in the cache"):
        GnevaDataset(root, sample_ids=["interaction/train/DR_T/x/1"])
    with pytest.raises(ConfigError, match="duplicate"):
        GnevaDataset(root, sample_ids=[chosen[0], chosen[0]])


def test_pickle_drops_readers(cache: tuple[Path, list[Sample]]) -> None:
    root, samples = cache
    ds = GnevaDataset(root)
    ds[0]
    clone = pickle.loads(pickle.dumps(ds))
    assert clone._readers == {} and clone[5].equals(samples[5])
    ds._pid = -1  # as after a fork: readers are reopened, not shared
    old = dict(ds._readers)
    ds[0]
    assert all(ds._readers[k] is not old.get(k) for k in ds._readers)
    ds.close()


@pytest.mark.parametrize("damage", ["flip", "truncate"])
@pytest.mark.parametrize("fmt", ["mcap", "parquet"])
def test_corrupt_shard_names_shard_and_sample(tmp_path: Path, fmt: str, damage: str) -> None:
    layout = CacheLayout(tmp_path)
    layout.shards_dir.mkdir()
    rng = np.random.default_rng(5)
    samples = [random_sample(rng, sample_id=f"interaction/train/DR_T/{i}/1") for i in range(30)]
    name = f"bad.{fmt}"
    write_shard(layout.shard_path(name), samples, ShardFormat(fmt))
    write_index([index_row(s, name, p) for p, s in enumerate(samples)], layout.index_path)
    path = layout.shard_path(name)
    data = bytearray(path.read_bytes())
    if damage == "flip":
        data[len(data) // 3] ^= 0xFF
    else:
        data = data[:-5]
    path.write_bytes(bytes(data))
    ds = GnevaDataset(tmp_path)
    with pytest.raises(CorruptShardError) as e:
        for i in range(len(ds)):
            ds[i]
    assert e.value.shard == str(path)
    assert e.value.sample_id == ds.sample_id(i) and ds.sample_id(i) in str(e.value)


def test_empty_selection(cache: tuple[Path, list[Sample]]) -> None:
    root, _ = cache
    ds = GnevaDataset(root, sample_ids=[])
    assert len(ds) == 0 and ds.index_of([]).shape == (0,)
    with pytest.raises(IndexError):
        ds[0]
