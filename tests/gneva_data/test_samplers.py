"""ChunkOrderSampler: every item once per epoch, chunk by chunk, seeded (issue 21)."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest
from torch.utils.data import DataLoader

from gneva_data.cache.layout import CacheLayout, index_row, write_index
from gneva_data.cache.shards import McapShardWriter, ShardFormat, write_shard
from gneva_data.dataset import GnevaDataset
from gneva_data.errors import ConfigError
from gneva_data.sample import Sample
from gneva_data.samplers import ChunkOrderSampler, chunk_blocks
from gneva_data.testing import random_sample


def _ids(i: int) -> str:
    return f"interaction/train/DR_T/{i}/1"


@pytest.fixture(scope="module")
def cache(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[Sample]]:
    """Three shards: MCAP with several samples per chunk, MCAP one per chunk, Parquet."""
    root = tmp_path_factory.mktemp("sampler_cache")
    layout = CacheLayout(root)
    layout.shards_dir.mkdir()
    rng = np.random.default_rng(3)
    samples = [random_sample(rng, sample_id=_ids(i)) for i in range(70)]
    rows = []
    with McapShardWriter(layout.shard_path("a.mcap"), chunk_bytes=40_000) as w:
        for p, s in enumerate(samples[:30]):
            w.write(s)
            rows.append(index_row(s, "a.mcap", p))
    for name, part, fmt in (
        ("b.mcap", samples[30:50], ShardFormat.MCAP),
        ("c.parquet", samples[50:], ShardFormat.PARQUET),
    ):
        write_shard(layout.shard_path(name), part, fmt)
        rows += [index_row(s, name, p) for p, s in enumerate(part)]
    order = np.random.default_rng(0).permutation(len(rows))  # index rows not in storage order
    write_index([rows[i] for i in order], layout.index_path)
    return root, samples


def _storage(ds: GnevaDataset) -> list[tuple[str, int]]:
    return list(zip(ds.index["shard"].to_list(), ds.index["position"].to_list()))


@pytest.mark.parametrize(
    "block_samples, shuffle_within",
    [
        pytest.param(1, False, id="chunk"),
        pytest.param(8, False, id="blocks-of-8"),
        pytest.param(1, True, id="chunk-shuffled-within"),
    ],
)
def test_every_item_exactly_once_per_epoch_chunk_by_chunk(
    cache: tuple[Path, list[Sample]], block_samples: int, shuffle_within: bool
) -> None:
    root, _ = cache
    ds = GnevaDataset(root)
    sampler = ChunkOrderSampler(
        ds, seed=7, block_samples=block_samples, shuffle_within=shuffle_within
    )
    chunk = ds.chunk_ids()
    where = _storage(ds)
    assert 20 < len(np.unique(chunk)) < len(ds)  # several chunks, some holding several items
    epochs = [list(sampler) for _ in range(3)]
    assert sampler.epoch == 3
    for order in epochs:
        assert sorted(order) == list(range(len(ds)))  # a permutation: each item once
        seq = chunk[order]
        # each chunk's items are visited in one run (the chunk is read once per epoch)
        runs = seq[np.r_[True, seq[1:] != seq[:-1]]]
        assert len(runs) == len(np.unique(seq))
        if not shuffle_within:  # and in shard-position order inside the chunk
            for a, b in itertools.pairwise(order):
                if chunk[a] == chunk[b]:
                    assert where[a][0] == where[b][0] and where[a][1] < where[b][1]
    assert epochs[0] != epochs[1] != epochs[2]  # a new order every epoch
    again = ChunkOrderSampler(
        ds, seed=7, block_samples=block_samples, shuffle_within=shuffle_within
    )
    assert [list(again) for _ in range(3)] == epochs  # seeded: same seed, same orders
    again.set_epoch(1)
    assert list(again) == epochs[1]
    other = ChunkOrderSampler(ds, seed=8, block_samples=block_samples)
    assert list(other) != epochs[0]


def test_blocks_hold_whole_chunks_of_at_least_block_samples() -> None:
    chunk = np.array([5, 5, 0, 1, 1, 1, 2, 3, 4, 4], np.int64)
    position = np.array([1, 0, 0, 1, 2, 3, 4, 5, 6, 7], np.int64)
    blocks = chunk_blocks(chunk, position, 3)
    assert [chunk[b].tolist() for b in blocks] == [[0, 1, 1, 1], [2, 3, 4, 4], [5, 5]]
    assert [position[b].tolist() for b in blocks][2] == [0, 1]
    assert sorted(np.concatenate(blocks).tolist()) == list(range(10))
    assert len(chunk_blocks(chunk, position, 1)) == 6
    assert chunk_blocks(chunk[:0], position[:0], 1) == []


def test_a_selection_and_a_dataloader(cache: tuple[Path, list[Sample]]) -> None:
    root, samples = cache
    ids = [_ids(i) for i in range(0, 70, 3)]
    ds = GnevaDataset(root, sample_ids=ids)
    sampler = ChunkOrderSampler(ds, seed=1)
    loader = DataLoader(ds, batch_size=5, sampler=sampler, collate_fn=ds.collate_fn)
    seen = [sid for batch in loader for sid in batch.sample_id]
    assert sorted(seen) == sorted(ids)
    assert ds[0].equals(samples[0])
    with pytest.raises(ConfigError, match="block_samples"):
        ChunkOrderSampler(ds, block_samples=0)
    empty = ChunkOrderSampler(GnevaDataset(root, sample_ids=[]))
    assert list(empty) == [] and len(empty) == 0


def test_chunk_order_reads_each_chunk_once(cache: tuple[Path, list[Sample]]) -> None:
    root, _ = cache
    ds = GnevaDataset(root, sample_ids=[_ids(i) for i in range(30)])  # the 40 KB-chunk shard
    sampler = ChunkOrderSampler(ds, seed=2)
    for i in sampler:
        ds[i]
    cache_ = ds._chunk_cache
    assert cache_.misses == sampler.num_blocks < 30 and cache_.hits == 30 - cache_.misses
