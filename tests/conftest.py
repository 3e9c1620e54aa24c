"""Shared fixtures: the real sample data in ../shared/data (tests skip when it is absent)."""

from __future__ import annotations

from pathlib import Path

import pytest

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
#: The official INTERACTION validation list, beside the recordings of the corpus.
VAL_LIST = "validation-set-list_INTERACTION-dataset_v1.txt"


def require(path: Path, what: str = "real sample data") -> Path:
    """``path``, or skip the test (``what`` not found) when it does not exist."""
    if not path.exists():
        pytest.skip(f"{what} not found at {path} (expected ../shared/data beside the repo)")
    return path


@pytest.fixture(scope="session")
def shared_data() -> Path:
    return require(SHARED_DATA)


@pytest.fixture(scope="session")
def interaction_root(shared_data: Path) -> Path:
    return require(shared_data / "interaction")


@pytest.fixture(scope="session")
def argoverse1_root(shared_data: Path) -> Path:
    return require(shared_data / "argoverse1")


@pytest.fixture(scope="session")
def argoverse2_root(shared_data: Path) -> Path:
    return require(shared_data / "argoverse2", "Argoverse 2 sample scenarios")


@pytest.fixture(scope="session")
def recordings_corpus(shared_data: Path) -> Path:
    """The INTERACTION raw-recording corpus (``interaction_recordings``) with its val list."""
    root = shared_data / "interaction_recordings"
    require(root / "recorded_trackfiles" / VAL_LIST, "real recordings corpus")
    return root


def pytest_configure(config: pytest.Config) -> None:
    """One torch / BLAS thread per pytest-xdist worker (``pytest -n 2`` on two cores).

    Without it every worker's torch uses all cores and the workers oversubscribe the machine
    (torch runs several times slower); subprocesses started by tests inherit the setting.
    """
    import os

    if os.environ.get("PYTEST_XDIST_WORKER") is None:
        return
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("MKL_NUM_THREADS", "1")
    try:
        import torch
    except ImportError:  # torch is a dependency; without it the model tests fail anyway
        return
    torch.set_num_threads(1)


#: The recording that :func:`leaked_cache` puts in both splits.
LEAKED_RECORDING = "DR_USA_Intersection_EP0/vehicle_tracks_000"


@pytest.fixture(scope="session")
def leaked_cache(interaction_root: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A cache of one real raw recording whose later blocks were given ``val``: a leak.

    The real ``DR_USA_Intersection_EP0/vehicle_tracks_000.csv`` is prepared (every recording
    ``train`` without a validation list); then the index copy gives the second half of its
    scenarios the split ``val`` (``split`` and ``group_id``; sample ids untouched), as if the
    recording had been prepared into both splits, and the manifest's index checksum is updated.
    Every sample id and group id still differs across the two sides; only the unit key
    (:func:`gneva_data.splits.unit_key`) is shared.
    """
    import json

    import polars as pl

    from gneva_data._io import sha256_file
    from gneva_data.cache.layout import CacheLayout, read_index, write_index
    from gneva_data.cache.prep import prep

    raw = tmp_path_factory.mktemp("leak_raw")
    (raw / "maps").symlink_to(interaction_root / "maps")
    location, stem = LEAKED_RECORDING.split("/")
    (raw / "recorded_trackfiles" / location).mkdir(parents=True)
    (raw / "recorded_trackfiles" / location / f"{stem}.csv").symlink_to(
        interaction_root / "recorded_trackfiles" / location / f"{stem}.csv"
    )
    out = tmp_path_factory.mktemp("leak_cache")
    prep("interaction", raw, out, splits=("train",), workers=1, progress=False)
    layout = CacheLayout(out)
    index = read_index(out)
    scenarios = sorted(set(index["scenario_id"].to_list()))
    later = pl.col("scenario_id").is_in(scenarios[len(scenarios) // 2 :])
    index = index.with_columns(
        pl.when(later).then(pl.lit("val")).otherwise(pl.col("split")).alias("split"),
        pl.when(later)
        .then(pl.col("group_id").str.replace("/train/", "/val/", literal=True))
        .otherwise(pl.col("group_id"))
        .alias("group_id"),
    )
    write_index(index, layout.index_path)
    manifest = json.loads(layout.manifest_path.read_text())
    entry = manifest["files"]["index.parquet"]
    entry.update(bytes=layout.index_path.stat().st_size, sha256=sha256_file(layout.index_path))
    layout.manifest_path.write_text(json.dumps(manifest, indent=2))
    return out
