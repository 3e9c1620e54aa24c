"""`gneva prep` orchestration: round trips on the real files, manifest, sharding, rejections."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import pytest

from gneva_data.cache import prep as prep_mod
from gneva_data.cache.check import check_cache
from gneva_data.cache.layout import CacheLayout, file_sha256, read_index, read_manifest
from gneva_data.cache.manifest import without_volatile
from gneva_data.cache.prep import merge, prep
from gneva_data.cache.shards import ShardFormat
from gneva_data.errors import CacheError, ConfigError, InputError
from gneva_data.sample import Sample
from gneva_data.scenario import Scenario, build_samples
from gneva_data.sources import canonical_dataset, get_adapter
from gneva_data.sources.base import InputItem, Rejected
from gneva_data.types import AgentType, ScenarioLabel
from tests.conftest import VAL_LIST
from tests.helpers import link_argoverse, link_recordings, read_back

RADIUS_M = 50.0
ALL_SPLITS = ("train", "val", "test")


# ----------------------------------------------------------------------------- helpers
#: Every real file: the INTERACTION raw recordings too, not only the case files cut from them.
ADAPTER_OPTIONS: dict[str, dict] = {"interaction": {"include_recordings": True}}


def expected_samples(dataset: str, raw: Path, radius_m: float = RADIUS_M) -> dict[str, Sample]:
    """All samples built in memory straight from the adapter (no cache involved)."""
    adapter = get_adapter(dataset, raw, **ADAPTER_OPTIONS.get(dataset, {}))
    out: dict[str, Sample] = {}
    for item in adapter.discover(ALL_SPLITS):
        for sc in adapter.read(item):
            if isinstance(sc, Rejected):
                continue
            for s in build_samples(sc, adapter.map_index(sc.location), radius_m):
                assert s.sample_id not in out
                out[s.sample_id] = s
    return out


def assert_same_cache(a: Path, b: Path) -> None:
    """Same index, same manifest (minus created_utc), same decoded samples."""
    assert read_index(a).equals(read_index(b))
    assert without_volatile(read_manifest(a)) == without_volatile(read_manifest(b))
    sa, sb = read_back(a), read_back(b)
    assert sorted(sa) == sorted(sb)
    assert all(sa[k].equals(sb[k]) for k in sa)


# ----------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def av_raw(tmp_path_factory: pytest.TempPathFactory, argoverse1_root: Path) -> Path:
    return link_argoverse(tmp_path_factory.mktemp("av") / "av_raw", argoverse1_root)


@pytest.fixture(scope="module")
def expected_interaction(interaction_root: Path) -> dict[str, Sample]:
    return expected_samples("interaction", interaction_root)


@pytest.fixture(scope="module")
def expected_argoverse(av_raw: Path) -> dict[str, Sample]:
    return expected_samples("argoverse1", av_raw)


# ----------------------------------------------------------------------------- round trips
@pytest.mark.realdata
@pytest.mark.parametrize(
    "dataset, fmt",
    [
        pytest.param("interaction", ShardFormat.MCAP, id="interaction-mcap"),
        pytest.param("interaction", ShardFormat.PARQUET, id="interaction-parquet"),
        pytest.param("argoverse", ShardFormat.MCAP, id="argoverse-mcap"),
        pytest.param("argoverse", ShardFormat.PARQUET, id="argoverse-parquet"),
    ],
)
def test_round_trip_every_real_file(
    request: pytest.FixtureRequest,
    tmp_path: Path,
    interaction_root: Path,
    av_raw: Path,
    dataset: str,
    fmt: ShardFormat,
) -> None:
    raw = interaction_root if dataset == "interaction" else av_raw
    expected = request.getfixturevalue(
        "expected_interaction" if dataset == "interaction" else "expected_argoverse"
    )
    out = tmp_path / "cache"
    options = ADAPTER_OPTIONS.get(canonical_dataset(dataset), {})
    report = prep(dataset, raw, out, fmt=fmt, workers=1, progress=False, adapter_options=options)
    assert report.merged and report.samples_written == len(expected) > 0
    got = read_back(out)
    assert sorted(got) == sorted(expected)
    different = [k for k in expected if not got[k].equals(expected[k])]
    assert different == []
    index = read_index(out)
    assert index["sample_id"].to_list() == sorted(expected)
    manifest = read_manifest(out).to_json()
    discovered = get_adapter(dataset, raw, **options).discover(ALL_SPLITS)
    assert [i["key"] for i in manifest["inputs"]] == sorted(it.key for it in discovered)
    for shard in manifest["shards"]:
        path = CacheLayout(out).shard_path(shard["name"])
        assert path.suffix == f".{fmt.value}"
        assert shard["bytes"] == path.stat().st_size and shard["sha256"] == file_sha256(path)
    check = check_cache(out)
    assert check.ok, check.problems
    assert CacheLayout(out).stray_tmp_files() == []


@pytest.mark.realdata
def test_manifest_lists_every_input_and_counts_add_up(
    tmp_path: Path, interaction_root: Path
) -> None:
    out = tmp_path / "cache"
    prep("interaction", interaction_root, out, workers=1, progress=False, map_radius_m=0.0)
    m = read_manifest(out).to_json()
    c = m["counts"]
    assert c["inputs"] == len(m["inputs"]) == c["inputs_written"] + c["inputs_rejected"]
    assert c["samples"] == sum(i["samples"] for i in m["inputs"]) == read_index(out).height
    assert c["samples"] == sum(s["samples"] for s in m["shards"])
    assert {s["key"] for s in m["sources"]} == {i["key"] for i in m["inputs"]}
    for src in m["sources"]:
        assert src["sha256"] == file_sha256(interaction_root / src["key"])
    assert m["options"]["map_radius_m"] == 0.0 and m["dataset"] == "interaction"
    assert read_index(out)["num_polylines"].max() == 0  # r = 0 keeps no map
    by_split = read_index(out).group_by("split").len()
    per_input = pl.DataFrame(m["inputs"]).group_by("split").agg(pl.col("samples").sum())
    assert dict(by_split.iter_rows()) == dict(per_input.iter_rows())


@pytest.mark.realdata
def test_sharded_prep_then_merge_equals_single_run(tmp_path: Path, av_raw: Path) -> None:
    single, sharded = tmp_path / "single", tmp_path / "sharded"
    opts: dict[str, Any] = dict(workers=1, progress=False, items_per_unit=7)
    prep("argoverse", av_raw, single, **opts)
    first = prep("argoverse", av_raw, sharded, shard=(0, 2), **opts)
    assert not first.merged and not (sharded / "index.parquet").exists()
    assert first.units_total == 4  # 49 files / 7 = 7 units; 0, 2, 4, 6
    with pytest.raises(CacheError, match="not complete"):
        merge(sharded)
    prep("argoverse", av_raw, sharded, shard=(1, 2), **opts)
    report = merge(sharded)
    assert report.samples_written == 49
    assert_same_cache(single, sharded)


@pytest.mark.realdata
def test_parallel_workers_equal_serial(tmp_path: Path, av_raw: Path) -> None:
    opts: dict[str, Any] = dict(progress=False, items_per_unit=5)
    prep("argoverse", av_raw, tmp_path / "w1", workers=1, **opts)
    prep("argoverse", av_raw, tmp_path / "w2", workers=2, **opts)
    assert_same_cache(tmp_path / "w1", tmp_path / "w2")


@pytest.mark.realdata
def test_limit_and_option_mismatch(tmp_path: Path, av_raw: Path) -> None:
    out = tmp_path / "cache"
    report = prep("argoverse", av_raw, out, workers=1, progress=False, limit=5)
    keys = sorted(p.name for p in (av_raw / "train" / "data").glob("*.csv"))[:5]
    assert [i["key"] for i in read_manifest(out).to_json()["inputs"]] == [
        f"train/data/{k}" for k in keys
    ]
    assert report.samples_written == 5
    with pytest.raises(ConfigError, match="other options"):
        prep("argoverse", av_raw, out, workers=1, progress=False, limit=5, map_radius_m=20.0)


def test_bad_options_refused(tmp_path: Path) -> None:
    for kwargs in ({"shard": (2, 2)}, {"workers": 0}, {"map_radius_m": -1.0}, {"limit": 0}):
        with pytest.raises(ConfigError):
            prep("interaction", tmp_path, tmp_path / "out", progress=False, **kwargs)
    with pytest.raises(CacheError, match="no prep state"):
        merge(tmp_path / "nothing")


# ----------------------------------------------------------------------------- rejections
class FakeAdapter:
    """A synthetic adapter: one scenario per "case" with behaviours chosen by the item key.

    Items named ``bad*`` raise InputError at once, ``late*`` after two scenarios, ``rej*``
    yield a Rejected, ``unobserved*`` a scenario whose target is missing at step H.
    """

    name = "interaction"
    history_steps = 10
    future_steps = 30

    def __init__(self, root: Path, names: list[str]) -> None:
        self.root = root
        self.names = names

    def discover(self, splits: tuple[str, ...]) -> list[InputItem]:
        items = []
        for n in self.names:
            p = self.root / f"{n}.csv"
            p.write_text(n)
            items.append(InputItem(key=f"train/{n}.csv", path=p, split="train", kind="case_file"))
        return sorted(items, key=lambda i: i.key)

    def _scenario(self, item: InputItem, case: int, observed: bool = True) -> Scenario:
        a, s = 3, 40
        rng = np.random.default_rng(case)
        xy = np.cumsum(rng.normal(size=(a, s, 2)), axis=1)
        valid = np.ones((a, s), bool)
        if not observed:
            valid[0, 9] = False
        return Scenario(
            dataset="interaction",
            split="train",
            location="DR_Fake_Intersection",
            scenario_id=f"{Path(item.key).stem}-{case}",
            scenario_label=ScenarioLabel.INTERSECTION,
            track_ids=np.array(["1", "2", "3"]),
            agent_type=np.full(a, AgentType.VEHICLE.code, np.uint8),
            xy=xy,
            vel=np.full((a, s, 2), np.nan),
            heading=np.full((a, s), np.nan),
            valid=valid,
            size=np.full((a, 2), np.nan, np.float32),
            timestamps_s=np.arange(s) * 0.1,
            history_steps=10,
            target_rows=np.array([0]),
            source=str(item.path),
        )

    def read(self, item: InputItem) -> Iterator[Scenario | Rejected]:
        stem = Path(item.key).stem
        if stem.startswith("bad"):
            raise InputError(item.path, "broken header", line=1, expected="case_id", found="x")
        for case in range(4):
            if stem.startswith("late") and case == 2:
                raise InputError(item.path, "garbage row", line=99)
            if stem.startswith("rej") and case == 1:
                yield Rejected(key=f"{item.key}#{case}", reason="target too short")
                continue
            yield self._scenario(item, case, observed=not (stem.startswith("unob") and case == 0))

    def map_index(self, location: str) -> Any:
        raise AssertionError("map_index must not be called with map_radius_m = 0")


@pytest.fixture
def fake(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> Any:
    def use(names: list[str]) -> None:
        src = tmp_path / "fake_raw"
        src.mkdir(exist_ok=True)
        monkeypatch.setattr(prep_mod, "get_adapter", lambda *a, **k: FakeAdapter(src, names))

    return use


def test_every_input_written_or_rejected_with_reason(fake: Any, tmp_path: Path) -> None:
    fake(["bad1", "good1", "late1", "rej1", "unob1"])
    out = tmp_path / "cache"
    report = prep("interaction", tmp_path, out, workers=1, progress=False, map_radius_m=0.0)
    m = read_manifest(out).to_json()
    inputs = {Path(i["key"]).stem: i for i in m["inputs"]}
    assert inputs["bad1"]["status"] == "rejected" and "broken header" in inputs["bad1"]["reason"]
    assert inputs["late1"]["status"] == "rejected" and "line 99" in inputs["late1"]["reason"]
    assert inputs["good1"] == {**inputs["good1"], "status": "written", "samples": 4}
    assert inputs["rej1"]["samples"] == 3 and inputs["rej1"]["rejected_scenarios"] == [
        {"key": "train/rej1.csv#1", "reason": "target too short"}
    ]
    (unob,) = inputs["unob1"]["rejected_scenarios"]
    assert unob["key"] == "train/unob1.csv#unob1-0" and "not observed" in unob["reason"]
    ids = read_index(out)["sample_id"].to_list()
    assert not any("late1" in i or "bad1" in i for i in ids)  # no orphan of a rejected file
    assert len(ids) == 4 + 3 + 3
    assert m["counts"] == {
        "inputs": 5,
        "inputs_written": 3,
        "inputs_rejected": 2,
        "samples": 10,
        "scenarios_rejected": 2,
    }
    assert check_cache(out).ok
    assert report.exit_code(strict=False) == 0 and report.exit_code(strict=True) == 1
    assert {k for k, _ in report.rejections} == {
        "train/bad1.csv",
        "train/late1.csv",
        "train/rej1.csv#1",
        "train/unob1.csv#unob1-0",
    }


def test_nothing_written_exits_nonzero(fake: Any, tmp_path: Path) -> None:
    fake(["bad1", "bad2"])
    report = prep(
        "interaction", tmp_path, tmp_path / "c", workers=1, progress=False, map_radius_m=0
    )
    assert report.samples_written == 0 and report.inputs_rejected == 2
    assert report.exit_code(strict=False) == 1
    m = json.loads((tmp_path / "c" / "manifest.json").read_text())
    assert m["shards"] == [] and m["counts"]["inputs_rejected"] == 2


def test_unit_names_are_stable_and_depend_on_options(fake: Any, tmp_path: Path) -> None:
    items = [InputItem(key=f"train/{i:03d}.csv", path=tmp_path, split="train") for i in range(9)]
    a = prep_mod.plan_units(items, "fp1", items_per_unit=4)
    assert [len(u.items) for u in a] == [4, 4, 1]
    assert [u.name for u in a] == [u.name for u in prep_mod.plan_units(items, "fp1", 4)]
    assert {u.name for u in a}.isdisjoint(u.name for u in prep_mod.plan_units(items, "fp2", 4))
    mixed = [*items[:2], InputItem(key="val/x.csv", path=tmp_path, split="val")]
    assert [len(u.items) for u in prep_mod.plan_units(mixed, "fp", 10)] == [2, 1]


# ----------------------------------------------------------------------------- official val list
@pytest.mark.realdata
def test_official_val_list_gives_recordings_their_split(
    tmp_path: Path, recordings_corpus: Path
) -> None:
    # EP0 000 is not listed (train), EP0 007 is (val)
    raw = link_recordings(
        tmp_path / "rec_raw",
        recordings_corpus,
        {"DR_USA_Intersection_EP0": ["vehicle_tracks_000", "vehicle_tracks_007"]},
    )
    out = tmp_path / "cache"
    prep("interaction", raw, out, workers=1, progress=False, map_radius_m=0.0)
    index = read_index(out)
    rec = index["scenario_id"].str.extract(r"^(\d+)-", 1)
    assert dict(zip(rec, index["split"], strict=True)) == {"000": "train", "007": "val"}
    assert (
        index.filter(pl.col("split") == "val")["sample_id"]
        .str.starts_with("interaction/val/DR_USA_Intersection_EP0/007-")
        .all()
    )
    m = read_manifest(out).to_json()
    assert {i["key"]: (i["split"], i["split_policy"]) for i in m["inputs"]} == {
        "recorded_trackfiles/DR_USA_Intersection_EP0/vehicle_tracks_000.csv": ("train", "val_list"),
        "recorded_trackfiles/DR_USA_Intersection_EP0/vehicle_tracks_007.csv": ("val", "val_list"),
    }
    rs = m["options"]["recording_splits"]
    assert rs["policy"] == "val_list" and rs["recordings"] == {"train": 1, "val": 1}
    assert rs["val_list"] == f"recorded_trackfiles/{VAL_LIST}"
    assert rs["val_list_sha256"] == file_sha256(
        recordings_corpus / "recorded_trackfiles" / VAL_LIST
    )
    # listed locations without recordings here, and listed recordings that are absent
    assert "DR_USA_Roundabout_FT" in rs["missing_locations"]
    assert "DR_USA_Intersection_MA" in rs["missing_locations"]
    assert rs["missing_recordings"] == ["DR_USA_Intersection_EP0/vehicle_tracks_005"]
    assert check_cache(out).ok
    # without the list (explicitly ignored) both recordings are train: other options, other cache
    with pytest.raises(ConfigError, match="other options"):
        prep(
            "interaction", raw, out, workers=1, progress=False, map_radius_m=0.0,
            adapter_options={"use_val_list": False},
        )  # fmt: skip
    off = tmp_path / "off"
    prep(
        "interaction", raw, off, workers=1, progress=False, map_radius_m=0.0,
        adapter_options={"use_val_list": False},
    )  # fmt: skip
    assert set(read_index(off)["split"]) == {"train"}
    assert {i["split_policy"] for i in read_manifest(off).to_json()["inputs"]} == {
        "recording_split"
    }
