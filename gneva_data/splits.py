"""Split files (named subsets of a cache) and the evaluation protocols of the paper.

A split file is ``CACHE/splits/<NAME>.parquet`` with one row per selected sample, sorted by
``sample_id``: columns ``sample_id`` (what :class:`~gneva_data.dataset.GnevaDataset` reads)
plus ``split``, ``location`` and ``scenario_label`` for readability. Selections are
deterministic: the same cache and arguments always give the same file. See docs/splits.md.

Protocols:

* cross-scenario (paper: train on one scenario label, validate on every label):
  :func:`cross_scenario_protocol`.
* cross-dataset (train on one dataset's cache, test on the other's validation split):
  :func:`cross_dataset_protocol`. INTERACTION has H = 10 history steps, Argoverse 1 H = 20;
  evaluate with ``history_steps`` = the smaller one (10), which the Dataset cuts to.
"""

from __future__ import annotations

import hashlib
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TypedDict, Unpack

import numpy as np
import polars as pl

from gneva_data._io import atomic_path
from gneva_data.cache.layout import (
    CacheLayout,
    read_index,
    read_parquet_safely,
    write_parquet_sealed,
)
from gneva_data.errors import ConfigError
from gneva_data.types import ScenarioLabel

#: History steps H of each dataset's samples (DESIGN: INTERACTION 10, Argoverse 1 20).
HISTORY_STEPS: dict[str, int] = {"interaction": 10, "argoverse1": 20, "argoverse2": 50}
#: Future steps T of each dataset's samples (Argoverse 2: 60; cut with GnevaDataset(future_steps=)).
FUTURE_STEPS: dict[str, int] = {"interaction": 30, "argoverse1": 30, "argoverse2": 60}

#: Columns written to a split file.
SPLIT_COLUMNS: tuple[str, ...] = ("sample_id", "split", "location", "scenario_label")


def _as_list(values: str | Iterable[str] | None) -> list[str] | None:
    if values is None:
        return None
    if isinstance(values, str):
        values = values.split(",")
    out = [v.strip() for v in values if v.strip()]
    return out or None


def _available(df: pl.DataFrame, column: str) -> list[str]:
    if column not in df.columns or df.height == 0:
        return []
    return sorted(str(v) for v in df.get_column(column).unique().to_list())


def _label_value(label: str | ScenarioLabel) -> str:
    return str(label.value if isinstance(label, ScenarioLabel) else label).strip().lower()


class SampleFilters(TypedDict, total=False):
    """The filters of :func:`select_samples`, as :func:`write_split` passes them on.

    Attributes:
        scenario: Scenario label to keep (``intersection``, ``roundabout``, ...).
        from_split: Keep only samples of this data split (``train``, ``val``, ``test``).
        locations: Keep only these locations / cities (list or comma-separated).
        exclude_locations: Drop these locations / cities.
        dataset: Keep only this dataset (``interaction``, ``argoverse1``).
        hash_range: Keep a deterministic fraction ``[a, b)`` of the selection.
    """

    scenario: str | ScenarioLabel | None
    from_split: str | None
    locations: str | Sequence[str] | None
    exclude_locations: str | Sequence[str] | None
    dataset: str | None
    hash_range: tuple[float, float] | None


def select_samples(
    index: pl.DataFrame,
    *,
    scenario: str | ScenarioLabel | None = None,
    from_split: str | None = None,
    locations: str | Sequence[str] | None = None,
    exclude_locations: str | Sequence[str] | None = None,
    dataset: str | None = None,
    hash_range: tuple[float, float] | None = None,
    where: str = "cache",
) -> pl.DataFrame:
    """Rows of ``index`` matching every given filter, sorted by ``sample_id`` (split columns).

    ``hash_range=(a, b)`` keeps the samples whose *group's* :func:`sample_fraction` lies in
    ``[a, b)``: a deterministic pseudo-random subset (e.g. ``(0, 0.8)`` and ``(0.8, 1)`` for a
    train / held-out division of one split) that does not depend on the cache's order or size.
    The group is the index column ``group_id``, the sample's independent unit: a raw
    INTERACTION recording (its 40-frame blocks overlap by 20 frames, and a block has several
    targets), a case of a case file, an Argoverse sequence. All samples of one group fall on
    the same side, so no recording, case or sequence is on both sides.

    Raises:
        ConfigError: an unknown label / split / location / dataset (the available ones are
            listed), or an empty selection.
    """
    df = index
    missing = [c for c in SPLIT_COLUMNS if c not in df.columns]
    if missing:
        raise ConfigError(f"{where}: index has no column(s) {missing}; found {df.columns}")

    def narrow(column: str, wanted: list[str], what: str) -> pl.DataFrame:
        available = _available(df, column)
        unknown = [w for w in wanted if w not in available]
        if unknown:
            raise ConfigError(
                f"{where}: unknown {what} {unknown if len(unknown) > 1 else unknown[0]!r}; "
                f"available: {', '.join(available) or 'none'}"
            )
        return df.filter(pl.col(column).cast(pl.Utf8).is_in(wanted))

    if dataset is not None:
        df = narrow("dataset", [dataset], "dataset")
    if from_split is not None:
        df = narrow("split", [from_split], "split")
    if scenario is not None:
        label = _label_value(scenario)
        valid_labels = [m.value for m in ScenarioLabel]
        if label not in valid_labels:
            raise ConfigError(
                f"unknown scenario label {label!r}; labels: {', '.join(valid_labels)} "
                f"(present in {where}: {', '.join(_available(index, 'scenario_label')) or 'none'})"
            )
        df = narrow("scenario_label", [label], "scenario label")
    locs = _as_list(locations)
    if locs is not None:
        df = narrow("location", locs, "location")
    excl = _as_list(exclude_locations)
    if excl is not None:
        available = _available(df, "location")
        unknown = [e for e in excl if e not in _available(index, "location")]
        if unknown:
            raise ConfigError(
                f"{where}: unknown location(s) to exclude {unknown}; "
                f"available: {', '.join(available) or 'none'}"
            )
        df = df.filter(~pl.col("location").cast(pl.Utf8).is_in(excl))
    if hash_range is not None:
        lo, hi = hash_range
        if not 0.0 <= lo < hi <= 1.0:
            raise ConfigError(f"hash range must satisfy 0 <= a < b <= 1, found {lo}:{hi}")
        if "group_id" not in df.columns:
            raise ConfigError(
                f"{where}: a hash range needs the index column 'group_id' (found {df.columns}); "
                "read the index with gneva_data.cache.layout.read_index"
            )
        groups = df["group_id"].cast(pl.Utf8).to_numpy().astype(str)
        uniq, inverse = np.unique(groups, return_inverse=True)
        frac = np.array([sample_fraction(g) for g in uniq.tolist()])[inverse]
        df = df.filter(pl.Series((frac >= lo) & (frac < hi)))
    if df.height == 0:
        raise ConfigError(
            f"{where}: the selection is empty (scenario={scenario}, from_split={from_split}, "
            f"locations={locs}, exclude_locations={excl}, dataset={dataset}, "
            f"hash_range={hash_range}); "
            f"labels in the cache: {', '.join(_available(index, 'scenario_label')) or 'none'}; "
            f"locations: {', '.join(_available(index, 'location')) or 'none'}"
        )
    return (
        df.select([pl.col(c).cast(pl.Utf8) for c in SPLIT_COLUMNS])
        .sort("sample_id")
        .unique(subset="sample_id", keep="first", maintain_order=True)
    )


def sample_fraction(key: str) -> float:
    """A stable number in [0, 1) from a group (or sample) id (first 8 bytes of its SHA-1)."""
    digest = hashlib.sha1(key.encode("utf-8")).digest()
    return int.from_bytes(digest[:8], "big") / 2.0**64


#: Stem of an INTERACTION raw recording's vehicle file (``vehicle_tracks_NNN``): the unit of a
#: recording's samples (``GroupUnit.INPUT``), named the same whatever split it was given.
_RECORDING_STEM = re.compile(r"vehicle_tracks_\d+")


def unit_key(group_id: str) -> str:
    """The independent unit of a sample, without the split it was given: ``group_id`` minus its split.

    ``group_id`` (index column) is ``{dataset}/{split}/{location}/{unit}`` (see
    ``gneva_data.sources.base.GroupUnit``): the split is the one the unit was *given*, so
    comparing ``group_id`` (or ``sample_id``, which also holds the split) across a train and an
    evaluation set can never find a shared unit. The unit key drops it: a raw INTERACTION
    recording ``interaction/train/LOC/vehicle_tracks_007`` and ``interaction/val/LOC/
    vehicle_tracks_007`` are the same recording, key ``interaction/LOC/vehicle_tracks_007``; an
    Argoverse sequence keeps its (file-name) sequence id, e.g. ``argoverse1/PIT/1234``.

    One exception: the cases of INTERACTION's official case files (``LOC_train.csv``,
    ``LOC_val.csv``) are numbered 1.. per *file*, and the file is per split: case 5 of the train
    file and case 5 of the val file are different cases, so their key keeps the split
    (``interaction/LOC/train:5``). (A case file carries no recording id: a recording behind cases
    of both files cannot be detected from ids.)

    Leak checks (:func:`shared_units`, ``gneva_model.experiments.protocols.check_no_overlap``, the
    training-row warning of ``gneva eval``) compare these keys.

    Raises:
        ConfigError: ``group_id`` does not have the four components.
    """
    parts = str(group_id).split("/", 3)
    if len(parts) != 4 or not all(parts):
        raise ConfigError(
            f"group id {group_id!r}: expected dataset/split/location/unit (index column group_id)"
        )
    dataset, split, location, unit = parts
    if dataset == "interaction" and _RECORDING_STEM.fullmatch(unit) is None:
        return f"{dataset}/{location}/{split}:{unit}"
    return f"{dataset}/{location}/{unit}"


def unit_keys(index: pl.DataFrame, sample_ids: Iterable[str] | None = None) -> set[str]:
    """The :func:`unit_key` of every row of ``index`` (or of its rows among ``sample_ids``).

    Raises:
        ConfigError: the index has no ``group_id`` column.
    """
    if "group_id" not in index.columns:
        raise ConfigError(
            f"a leak check needs the index column 'group_id' (found {index.columns}); "
            "read the index with gneva_data.cache.layout.read_index"
        )
    if sample_ids is not None:
        wanted = pl.DataFrame({"sample_id": list(sample_ids)}, schema={"sample_id": pl.String})
        index = index.join(wanted.unique(), on="sample_id", how="semi")
    return {unit_key(g) for g in index["group_id"].unique().to_list()}


def shared_units(a: pl.DataFrame, b: pl.DataFrame) -> list[str]:
    """Sorted unit keys (recordings / cases / sequences) that rows of both ``a`` and ``b`` hold.

    Both frames need ``group_id`` (index rows); an empty list means no unit is on both sides.
    """
    return sorted(unit_keys(a) & unit_keys(b))


def default_split_name(scenario: str | ScenarioLabel | None, from_split: str | None) -> str:
    """``{scenario}_{from_split or 'all'}`` (``all_{...}`` without a scenario)."""
    label = _label_value(scenario) if scenario is not None else "all"
    return f"{label}_{from_split or 'all'}"


#: Longest split name: ``splits/<name>.parquet.tmp-<pid>`` stays far below the usual 255-byte
#: limit of a file name.
MAX_SPLIT_NAME = 100
#: The rule for split names (the error message states it).
SPLIT_NAME_RULE = (
    f"1 to {MAX_SPLIT_NAME} characters, ASCII letters, digits, '_', '-' and '.', "
    "starting with a letter or digit"
)
_SPLIT_NAME = re.compile(rf"[A-Za-z0-9][A-Za-z0-9_.-]{{0,{MAX_SPLIT_NAME - 1}}}")


def _check_name(name: str) -> str:
    if not isinstance(name, str) or _SPLIT_NAME.fullmatch(name) is None:
        shown = name if not isinstance(name, str) or len(name) <= 60 else f"{name[:60]}…"
        raise ConfigError(f"--name: invalid split name {shown!r}: use {SPLIT_NAME_RULE}")
    return name


def write_split_frame(cache: Path, name: str, frame: pl.DataFrame) -> Path:
    """Write ``frame`` (split columns) as ``CACHE/splits/NAME.parquet`` atomically."""
    layout = CacheLayout(Path(cache))
    path = layout.splits_dir / f"{_check_name(name)}.parquet"
    with atomic_path(path) as tmp:
        # sealed (page checksums + content sha256): a damaged split file is an error when read,
        # never other sample ids
        write_parquet_sealed(frame, tmp)
    return path


def write_split(cache: Path, name: str | None = None, **filters: Unpack[SampleFilters]) -> Path:
    """Select samples of ``cache`` and write them as split ``name``.

    Args:
        cache: Cache folder (with index.parquet).
        name: Split name; default :func:`default_split_name` (e.g. ``roundabout_train``).
        **filters: The filters of :func:`select_samples` (:class:`SampleFilters`: ``scenario``,
            ``from_split``, ``locations``, ``exclude_locations``, ``dataset``, ``hash_range``).

    Returns:
        Path of the written ``CACHE/splits/NAME.parquet``.

    Raises:
        ConfigError: unknown label / location / split, or an empty selection.
    """
    cache = Path(cache)
    frame = select_samples(read_index(cache), where=str(cache), **filters)
    name = name or default_split_name(filters.get("scenario"), filters.get("from_split"))
    return write_split_frame(cache, name, frame)


def read_split(path: Path) -> pl.DataFrame:
    """A split file's rows (columns :data:`SPLIT_COLUMNS`).

    Raises:
        ConfigError: the file does not exist or has no ``sample_id`` column.
        CacheError: the file is damaged (read with pyarrow: it never panics).
    """
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"split file {path} not found")
    df = read_parquet_safely(path)
    if "sample_id" not in df.columns:
        raise ConfigError(f"split file {path} has no 'sample_id' column (found {df.columns})")
    return df


def cross_scenario_protocol(
    cache: Path,
    train_label: str | ScenarioLabel,
    *,
    train_split: str = "train",
    val_split: str = "val",
) -> dict[str, Path]:
    """Cross-scenario protocol: train on one scenario label, validate on each label.

    Writes ``{train_label}_{train_split}`` (the training set) and, for every label present
    in ``val_split``, ``{label}_{val_split}``.

    Returns:
        ``{"train": path, "val_<label>": path, ...}``.

    Raises:
        ConfigError: ``train_label`` is not present in ``train_split`` (available labels listed).
    """
    cache = Path(cache)
    index = read_index(cache)
    label = _label_value(train_label)
    out = {
        "train": write_split_frame(
            cache,
            default_split_name(label, train_split),
            select_samples(index, scenario=label, from_split=train_split, where=str(cache)),
        )
    }
    val = select_samples(index, from_split=val_split, where=str(cache))
    for present in _available(val, "scenario_label"):
        frame = val.filter(pl.col("scenario_label") == present)
        out[f"val_{present}"] = write_split_frame(
            cache, default_split_name(present, val_split), frame
        )
    return out


@dataclass(frozen=True)
class CrossDatasetProtocol:
    """Result of :func:`cross_dataset_protocol`.

    Attributes:
        train_split_file: Split file in the training cache.
        test_split_file: Split file in the test cache.
        history_steps: History length to evaluate with (the smaller H of the two datasets);
            pass it as ``GnevaDataset(..., history_steps=...)`` for training and testing.
        train_dataset, test_dataset: Dataset names of the two caches.
        future_steps: Future length to train and score with (the smaller T of the two
            datasets: 30 when Argoverse 2's 60 steps meet another dataset); pass it as
            ``GnevaDataset(..., future_steps=...)``.
    """

    train_split_file: Path
    test_split_file: Path
    history_steps: int
    train_dataset: str
    test_dataset: str
    future_steps: int = 30


def _only_dataset(index: pl.DataFrame, where: str) -> str:
    names = _available(index, "dataset")
    if len(names) != 1:
        raise ConfigError(f"{where}: expected a cache of one dataset, found {names or 'none'}")
    return names[0]


def cross_dataset_protocol(
    train_cache: Path,
    test_cache: Path,
    *,
    train_split: str = "train",
    test_split: str = "val",
    name: str = "cross_dataset",
) -> CrossDatasetProtocol:
    """Cross-dataset protocol: train on one cache's ``train_split``, test on the other's ``val``.

    Writes ``{name}_train`` into ``train_cache`` and ``{name}_test`` into ``test_cache``.
    INTERACTION samples have H = 10, Argoverse 1 H = 20, Argoverse 2 H = 50: both sides must
    use ``history_steps`` = min(H), returned in the result, and ``future_steps`` = min(T)
    (Argoverse 2 has T = 60, the others 30).

    Raises:
        ConfigError: a cache mixes datasets, both caches are the same dataset, or a split
            is missing / empty.
    """
    train_cache, test_cache = Path(train_cache), Path(test_cache)
    train_index, test_index = read_index(train_cache), read_index(test_cache)
    train_ds = _only_dataset(train_index, str(train_cache))
    test_ds = _only_dataset(test_index, str(test_cache))
    if train_ds == test_ds:
        raise ConfigError(
            f"cross-dataset protocol needs two different datasets, both caches hold {train_ds!r}"
        )
    train_frame = select_samples(train_index, from_split=train_split, where=str(train_cache))
    test_frame = select_samples(test_index, from_split=test_split, where=str(test_cache))
    try:
        h = min(HISTORY_STEPS[train_ds], HISTORY_STEPS[test_ds])
    except KeyError as exc:
        raise ConfigError(
            f"no known history length for dataset {exc.args[0]!r}; known: {sorted(HISTORY_STEPS)}"
        ) from None
    return CrossDatasetProtocol(
        train_split_file=write_split_frame(train_cache, f"{name}_train", train_frame),
        test_split_file=write_split_frame(test_cache, f"{name}_test", test_frame),
        history_steps=h,
        train_dataset=train_ds,
        test_dataset=test_ds,
        future_steps=min(FUTURE_STEPS.get(train_ds, 30), FUTURE_STEPS.get(test_ds, 30)),
    )
