"""``gneva ls``: the sample ids of a cache, of a split, of a location."""

from __future__ import annotations

from pathlib import Path

import polars as pl

from gneva_data.errors import ConfigError


def list_sample_ids(
    cache: Path, *, split: str | None = None, location: str | None = None
) -> list[str]:
    """The sample ids of ``cache`` (in the selection's order), optionally of a split / location.

    Args:
        cache: A cache folder (``gneva prep``).
        split: train / val / test or a named split (``CACHE/splits/NAME.parquet``), as for
            :class:`gneva_data.dataset.GnevaDataset`; None: every sample.
        location: Only samples of this location / city (the index's ``location`` column).

    Raises:
        CacheError: Missing or corrupt index or split file.
        ConfigError: Unknown split, or a location the selection does not hold (the error
            lists those it holds).
    """
    from gneva_data.dataset import GnevaDataset

    index = GnevaDataset(cache, split=split).index
    if location is not None:
        selected = index.filter(pl.col("location") == location)
        if selected.height == 0:
            where = f"split {split!r} of {cache}" if split is not None else str(cache)
            have = sorted(index["location"].unique().to_list())
            raise ConfigError(f"location {location!r}: no sample in {where} (locations: {have})")
        index = selected
    return [str(s) for s in index["sample_id"].to_list()]
