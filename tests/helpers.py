"""Helpers shared by test modules of several folders (raw roots and caches built in tmp_path).

The fixtures that find the real sample data are in tests/conftest.py; the bad-input suites
have their own helpers (tests/reliability/helpers.py).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from gneva_data.cache.layout import CacheLayout, index_row, write_index
from gneva_data.cache.prep import prep
from gneva_data.cache.shards import ShardFormat, open_shard_writer
from gneva_data.dataset import GnevaDataset
from gneva_data.sample import Sample
from gneva_data.testing import random_sample
from tests.conftest import VAL_LIST


def random_samples(n: int, *, seed: int = 0, max_polylines: int = 3, **kwargs: int) -> list[Sample]:
    """``n`` seeded :func:`random_sample` samples with 0 to ``max_polylines - 1`` polylines."""
    rng = np.random.default_rng(seed)
    return [
        random_sample(rng, num_polylines=int(rng.integers(0, max_polylines)), **kwargs)
        for _ in range(n)
    ]


def write_cache(root: Path, samples: Sequence[Sample], shard: str = "tiny.mcap") -> Path:
    """A cache at ``root`` (one MCAP shard + index) holding ``samples``, via the cache writers."""
    layout = CacheLayout(root)
    layout.shards_dir.mkdir(parents=True)
    rows = []
    with open_shard_writer(layout.shard_path(shard), ShardFormat.MCAP) as writer:
        for s in samples:
            pos = writer.write(s)
            rows.append(index_row(s, shard, pos, payload_bytes=writer.last_payload_bytes))
    write_index(rows, layout.index_path)
    return root


def link_recordings(
    raw: Path,
    corpus: Path,
    recordings: Mapping[str, Sequence[str]],
    *,
    val_list: bool = True,
) -> Path:
    """A raw root at ``raw`` of symlinks to recordings of the corpus (``../shared/data``).

    Args:
        raw: the raw root to create.
        corpus: the recordings corpus (``interaction_recordings``).
        recordings: location → recording stems (``vehicle_tracks_000``) to link.
        val_list: link the corpus' official validation list too.
    """
    for location, stems in recordings.items():
        folder = raw / "recorded_trackfiles" / location
        folder.mkdir(parents=True)
        for stem in stems:
            src = corpus / "recorded_trackfiles" / location / f"{stem}.csv"
            (folder / f"{stem}.csv").symlink_to(src)
    if val_list:
        (raw / "recorded_trackfiles" / VAL_LIST).symlink_to(
            corpus / "recorded_trackfiles" / VAL_LIST
        )
    (raw / "maps").symlink_to(corpus / "maps")
    return raw


def link_argoverse(raw: Path, argoverse1_root: Path, copies: int = 1) -> Path:
    """An Argoverse 1 raw root at ``raw`` in the official layout, of symlinks to the real files.

    ``train/data/*.csv`` links to the forecasting sample's CSVs (``copies`` times, renamed
    ``{k:03d}{stem}.csv`` when more than one) and ``map_files`` to the real maps.
    """
    data = raw / "train" / "data"
    data.mkdir(parents=True)
    (raw / "map_files").symlink_to(argoverse1_root / "map_files")
    for k in range(copies):
        for src in sorted((argoverse1_root / "forecasting_sample" / "data").glob("*.csv")):
            name = src.name if copies == 1 else f"{k:03d}{src.stem}.csv"
            (data / name).symlink_to(src)
    return raw


def read_back(cache: Path) -> dict[str, Sample]:
    """Every sample of a cache by sample id, read through the torch Dataset."""
    ds = GnevaDataset(cache)
    try:
        return {ds.sample_id(i): ds[i] for i in range(len(ds))}
    finally:
        ds.close()


def prep_real(
    tmp_path_factory: pytest.TempPathFactory, name: str, dataset: str, raw: Path, **options: Any
) -> Path:
    """A cache of the real files under ``raw``, prepared by one worker (no progress bar) into
    ``cache`` of a new temporary folder ``name``; ``options``: further prep options."""
    out = tmp_path_factory.mktemp(name) / "cache"
    prep(dataset, raw, out, workers=1, progress=False, **options)
    return out
