"""Split files and the cross-scenario / cross-dataset protocols, on caches of the real files."""

from __future__ import annotations

import re
from pathlib import Path

import polars as pl
import pytest

from gneva_data.cache.layout import read_index
from gneva_data.dataset import GnevaDataset
from gneva_data.errors import ConfigError
from gneva_data.splits import (
    SPLIT_COLUMNS,
    cross_dataset_protocol,
    cross_scenario_protocol,
    read_split,
    select_samples,
    shared_units,
    unit_key,
    write_split,
)
from tests.helpers import prep_real


@pytest.fixture(scope="module")
def inter_cache(tmp_path_factory: pytest.TempPathFactory, interaction_root: Path) -> Path:
    return prep_real(tmp_path_factory, "inter", "interaction", interaction_root, map_radius_m=10.0)


@pytest.fixture(scope="module")
def av_cache(tmp_path_factory: pytest.TempPathFactory, argoverse1_root: Path) -> Path:
    raw = argoverse1_root / "forecasting_sample" / "data"  # flat folder → default_split train
    return prep_real(tmp_path_factory, "av", "argoverse", raw, map_radius_m=10.0, splits=("train",))


def _ids_where(cache: Path, part: int, value: str) -> list[str]:
    """Sample ids whose id field ``part`` ({dataset}/{split}/{location}/...) equals ``value``."""
    ids = read_index(cache)["sample_id"].to_list()
    return sorted(s for s in ids if s.split("/")[part] == value)


@pytest.mark.realdata
@pytest.mark.parametrize(
    "kwargs, part, value",
    [
        pytest.param({"scenario": "roundabout"}, 2, "DR_DEU_Roundabout_OF", id="roundabout"),
        pytest.param({"scenario": "intersection"}, 2, "DR_USA_Intersection_EP0", id="intersect"),
        pytest.param({"locations": ["DR_DEU_Roundabout_OF"]}, 2, "DR_DEU_Roundabout_OF", id="loc"),
        pytest.param(
            {"exclude_locations": "DR_DEU_Roundabout_OF"}, 2, "DR_USA_Intersection_EP0", id="excl"
        ),
        pytest.param({"from_split": "val"}, 1, "val", id="val"),
    ],
)
def test_selection_matches_ids(inter_cache: Path, kwargs: dict, part: int, value: str) -> None:
    path = write_split(inter_cache, "sel", **kwargs)
    df = read_split(path)
    assert tuple(df.columns) == SPLIT_COLUMNS
    assert df["sample_id"].to_list() == _ids_where(inter_cache, part, value)
    assert GnevaDataset(inter_cache, split_file=path).index["sample_id"].to_list() == sorted(
        df["sample_id"].to_list()
    )


@pytest.mark.realdata
def test_default_name_and_determinism(inter_cache: Path) -> None:
    a = write_split(inter_cache, scenario="roundabout", from_split="train")
    assert a.name == "roundabout_train.parquet" and a.parent.name == "splits"
    first = read_split(a)
    b = write_split(inter_cache, scenario="roundabout", from_split="train")
    assert read_split(b).equals(first)
    want = [s for s in _ids_where(inter_cache, 2, "DR_DEU_Roundabout_OF") if "/train/" in s]
    assert first["sample_id"].to_list() == want
    assert set(first["scenario_label"].unique()) == {"roundabout"}


@pytest.mark.realdata
@pytest.mark.parametrize(
    "kwargs, listed",
    [
        pytest.param({"scenario": "merging"}, "roundabout", id="label-absent"),
        pytest.param({"scenario": "spaceport"}, "lane_change", id="label-unknown"),
        pytest.param({"locations": "Atlantis"}, "DR_USA_Intersection_EP0", id="location"),
        pytest.param({"exclude_locations": "Atlantis"}, "DR_DEU_Roundabout_OF", id="exclude"),
        pytest.param({"from_split": "test"}, "train", id="split-absent"),
        pytest.param(
            {"scenario": "roundabout", "locations": "DR_USA_Intersection_EP0"},
            "DR_USA_Intersection_EP0",
            id="empty",
        ),
    ],
)
def test_bad_selection_lists_available(inter_cache: Path, kwargs: dict, listed: str) -> None:
    with pytest.raises(ConfigError, match=listed):
        write_split(inter_cache, "bad", **kwargs)


@pytest.mark.realdata
def test_cross_scenario_protocol(inter_cache: Path) -> None:
    paths = cross_scenario_protocol(inter_cache, "roundabout")
    assert set(paths) == {"train", "val_intersection", "val_roundabout"}
    train = read_split(paths["train"])
    assert set(train["split"]) == {"train"} and set(train["scenario_label"]) == {"roundabout"}
    val_ids = sorted(
        pl.concat([read_split(paths[k]) for k in ("val_intersection", "val_roundabout")])[
            "sample_id"
        ].to_list()
    )
    assert val_ids == _ids_where(inter_cache, 1, "val")
    with pytest.raises(ConfigError, match="roundabout"):
        cross_scenario_protocol(inter_cache, "merging")


@pytest.mark.realdata
def test_cross_dataset_protocol(inter_cache: Path, av_cache: Path) -> None:
    proto = cross_dataset_protocol(av_cache, inter_cache)
    assert proto.history_steps == 10 and proto.train_dataset == "argoverse1"
    assert read_split(proto.test_split_file)["sample_id"].to_list() == _ids_where(
        inter_cache, 1, "val"
    )
    assert read_split(proto.train_split_file).height == read_index(av_cache).height
    ds = GnevaDataset(av_cache, split_file=proto.train_split_file, history_steps=10)
    assert ds[0].history_steps == 10
    with pytest.raises(ConfigError, match="two different datasets"):
        cross_dataset_protocol(inter_cache, inter_cache)


def test_hash_ranges_partition_a_split(av_cache: Path) -> None:
    from gneva_data.splits import read_split, sample_fraction

    a = read_split(write_split(av_cache, "h_train", hash_range=(0.0, 0.8)))["sample_id"].to_list()
    b = read_split(write_split(av_cache, "h_rest", hash_range=(0.8, 1.0)))["sample_id"].to_list()
    index = read_index(av_cache)
    every = index["sample_id"].to_list()
    assert set(a).isdisjoint(b) and sorted(a + b) == sorted(every)
    group = dict(zip(index["sample_id"], index["group_id"], strict=True))
    assert all(sample_fraction(group[i]) < 0.8 for i in a)
    assert all(sample_fraction(group[i]) >= 0.8 for i in b)
    assert 0.5 < len(a) / len(every) < 0.95  # 49 ids: a fair share, not all or nothing
    with pytest.raises(ConfigError, match="hash range"):
        write_split(av_cache, "bad", hash_range=(0.9, 0.1))
    with pytest.raises(ConfigError, match="group_id"):
        select_samples(index.drop("group_id"), hash_range=(0.0, 0.5))


# ------------------------------------------------------------------ grouped (leak-free) hashing
_RECORDING_BLOCK = re.compile(r"^(\d+)-(\d+)$")  # scenario id NNN-<case> of a raw recording


@pytest.fixture(scope="module")
def rec_cache(tmp_path_factory: pytest.TempPathFactory, interaction_root: Path) -> Path:
    """Case files and the two raw recordings they were cut from (both read)."""
    return prep_real(
        tmp_path_factory,
        "rec",
        "interaction",
        interaction_root,
        map_radius_m=10.0,
        splits=("train", "val"),
        adapter_options={"include_recordings": True},
    )


def _cut_between_groups(index: pl.DataFrame) -> float:
    """A hash-range boundary with groups on both sides (the middle of the group fractions)."""
    from gneva_data.splits import sample_fraction

    fr = sorted(sample_fraction(g) for g in index["group_id"].unique().to_list())
    k = len(fr) // 2
    return (fr[k - 1] + fr[k]) / 2


def _sides(cache: Path, cut: float, name: str) -> tuple[pl.DataFrame, pl.DataFrame]:
    index = read_index(cache)
    a = set(read_split(write_split(cache, f"{name}_a", hash_range=(0.0, cut)))["sample_id"])
    b = set(read_split(write_split(cache, f"{name}_b", hash_range=(cut, 1.0)))["sample_id"])
    assert a and b and a.isdisjoint(b) and len(a) + len(b) == index.height
    return (
        index.filter(pl.col("sample_id").is_in(list(a))),
        index.filter(pl.col("sample_id").is_in(list(b))),
    )


def _recording_blocks(rows: pl.DataFrame) -> set[tuple[str, str, int]]:
    """(location, recording NNN, block k) of the rows cut from raw recordings."""
    out = set()
    for loc, sid in rows.select("location", "scenario_id").iter_rows():
        m = _RECORDING_BLOCK.match(sid)
        if m:
            out.add((loc, m.group(1), int(m.group(2))))
    return out


@pytest.mark.realdata
def test_grouped_hash_split_keeps_recordings_and_cases_whole(rec_cache: Path) -> None:
    index = read_index(rec_cache)
    blocks_all = _recording_blocks(index)
    assert {(loc, rec) for loc, rec, _ in blocks_all} == {
        ("DR_DEU_Roundabout_OF", "000"),
        ("DR_USA_Intersection_EP0", "000"),
    }
    rec_rows = index.filter(pl.col("scenario_id").str.contains("-"))
    assert set(rec_rows["group_id"]) == {
        "interaction/train/DR_DEU_Roundabout_OF/vehicle_tracks_000",
        "interaction/train/DR_USA_Intersection_EP0/vehicle_tracks_000",
    }
    a, b = _sides(rec_cache, _cut_between_groups(index), "rec")
    # no group, recording or case on both sides
    assert set(a["group_id"]).isdisjoint(b["group_id"])
    blocks_a, blocks_b = _recording_blocks(a), _recording_blocks(b)
    assert {x[:2] for x in blocks_a}.isdisjoint({x[:2] for x in blocks_b})
    # no block of one side next in time to (overlapping) a block of the other side
    for loc, rec, k in blocks_a:
        assert not {(loc, rec, k - 1), (loc, rec, k), (loc, rec, k + 1)} & blocks_b
    cases_a = {(r["split"], r["location"], r["scenario_id"]) for r in a.iter_rows(named=True)}
    cases_b = {(r["split"], r["location"], r["scenario_id"]) for r in b.iter_rows(named=True)}
    assert cases_a.isdisjoint(cases_b)


@pytest.mark.realdata
def test_hashing_sample_ids_would_leak_recordings(rec_cache: Path) -> None:
    """Why grouping is needed: per-sample hashing splits every recording across both sides."""
    from gneva_data.splits import sample_fraction

    index = read_index(rec_cache)
    cut = _cut_between_groups(index)
    frac = [sample_fraction(s) for s in index["sample_id"]]
    per_sample = index.with_columns(pl.Series("side", [f < cut for f in frac]))
    sides = (
        _recording_blocks(per_sample.filter("side")),
        _recording_blocks(per_sample.filter(~pl.col("side"))),
    )
    neighbours = {(loc, rec, k + 1) for loc, rec, k in sides[0]} & sides[1]
    assert neighbours, "per-sample hashing should put neighbouring blocks on both sides"


@pytest.mark.realdata
def test_grouped_hash_split_keeps_sequences_whole(av_cache: Path) -> None:
    index = read_index(av_cache)
    assert index["group_id"].n_unique() == index.height == 49  # one target per sequence
    a, b = _sides(av_cache, _cut_between_groups(index), "seq")
    assert set(a["scenario_id"]).isdisjoint(b["scenario_id"])
    assert set(a["group_id"]).isdisjoint(b["group_id"])


@pytest.mark.realdata
def test_version_1_index_gets_the_same_groups(rec_cache: Path, av_cache: Path) -> None:
    from gneva_data.cache.layout import derive_group_ids

    for cache in (rec_cache, av_cache):
        index = read_index(cache)
        assert derive_group_ids(index.drop("group_id")).to_list() == index["group_id"].to_list()


@pytest.mark.parametrize(
    ("group_id", "key"),
    [
        pytest.param(
            "interaction/train/DR_USA_Intersection_EP0/vehicle_tracks_007",
            "interaction/DR_USA_Intersection_EP0/vehicle_tracks_007",
            id="recording-train",
        ),
        pytest.param(
            "interaction/val/DR_USA_Intersection_EP0/vehicle_tracks_007",
            "interaction/DR_USA_Intersection_EP0/vehicle_tracks_007",
            id="recording-val-same-key",
        ),
        pytest.param(
            "interaction/train/DR_USA_Intersection_EP0/5",
            "interaction/DR_USA_Intersection_EP0/train:5",
            id="case-of-the-train-case-file",
        ),
        pytest.param(
            "interaction/val/DR_USA_Intersection_EP0/5",
            "interaction/DR_USA_Intersection_EP0/val:5",
            id="case-5-of-the-val-file-is-another-case",
        ),
        pytest.param("argoverse1/val/PIT/1234", "argoverse1/PIT/1234", id="argoverse-sequence"),
    ],
)
def test_unit_key_drops_the_split_of_recordings_and_sequences(group_id: str, key: str) -> None:
    assert unit_key(group_id) == key


def test_unit_key_rejects_a_malformed_group_id() -> None:
    with pytest.raises(ConfigError, match="dataset/split/location/unit"):
        unit_key("interaction/train/DR_USA_Intersection_EP0")


def test_shared_units_finds_a_recording_given_both_splits(leaked_cache: Path) -> None:
    from tests.conftest import LEAKED_RECORDING

    index = read_index(leaked_cache)
    train, val = (index.filter(pl.col("split") == s) for s in ("train", "val"))
    assert train.height and val.height
    # what the old checks compared: ids that contain the split never meet
    assert set(train["group_id"]).isdisjoint(val["group_id"])
    assert set(train["sample_id"]).isdisjoint(val["sample_id"])
    assert shared_units(train, val) == [f"interaction/{LEAKED_RECORDING}"]
    assert shared_units(train, train.head(0)) == []
