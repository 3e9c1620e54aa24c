"""Argoverse 2 adapter: the 4 real scenarios (two Parquet schemas, one 50-step test scenario),
both cache formats, agreement with the ``av2`` package's own loaders, bad input."""

from __future__ import annotations

import json
import pickle
import shutil
from pathlib import Path

import numpy as np
import polars as pl
import pytest
import shapely

from gneva_data.cache.check import check_cache
from gneva_data.cache.layout import read_index
from gneva_data.cache.prep import plan_units, prep
from gneva_data.cache.shards import ShardFormat
from gneva_data.dataset import GnevaDataset, collate, cut_future
from gneva_data.errors import InputError, MapError, SchemaError
from gneva_data.maps.argoverse2_map import LANE_TYPE_CENTERLINE, boundary_type, read_av2_map_json
from gneva_data.sample import FrameTransform
from gneva_data.scenario import build_samples, complete_kinematics
from gneva_data.sources import canonical_dataset, get_adapter
from gneva_data.sources.argoverse2 import (
    HISTORY_STEPS,
    OBJECT_TYPES,
    Argoverse2Adapter,
    read_scenario_parquet,
)
from gneva_data.sources.base import Rejected
from gneva_data.splits import HISTORY_STEPS as SPLIT_HISTORY_STEPS
from gneva_data.splits import cross_dataset_protocol
from gneva_data.types import AgentType, MapElementType, ScenarioLabel

SCENARIOS = {  # split → scenario ids of ../shared/data/argoverse2
    "train": ["0a0a2bb7-c4f4-44cd-958a-9ee15cb34aca"],
    "val": ["00a0ec58-1fb9-4a2b-bfd7-f4e5da7a9eff", "0a1e6f0a-1817-4a98-b02e-db8c9327d151"],
    "test": ["0a0af725-fbc3-41de-b969-3be718f694e2"],
}
ALL_IDS = [(s, i) for s, ids in SCENARIOS.items() for i in ids]


@pytest.fixture(scope="module")
def adapter(argoverse2_root: Path) -> Argoverse2Adapter:
    ad = get_adapter("argoverse2", argoverse2_root)
    assert isinstance(ad, Argoverse2Adapter)
    return ad


def _files(root: Path, split: str, sid: str) -> tuple[Path, Path]:
    folder = root / split / sid
    return folder / f"scenario_{sid}.parquet", folder / f"log_map_archive_{sid}.json"


@pytest.fixture(scope="module")
def expected(adapter: Argoverse2Adapter) -> dict:
    """sample id → Sample, built directly from the adapter (r = 50 m)."""
    out = {}
    for item in adapter.discover(("train", "val", "test")):
        for sc in adapter.read(item):
            assert not isinstance(sc, Rejected)
            complete_kinematics(sc)
            for s in build_samples(sc, adapter.map_index(sc.location), 50.0):
                s.validate()
                out[s.sample_id] = s
    return out


# ------------------------------------------------------------------ discovery and reading
def test_registry_names() -> None:
    assert canonical_dataset("argoverse2") == canonical_dataset("AV2") == "argoverse2"
    assert SPLIT_HISTORY_STEPS["argoverse2"] == HISTORY_STEPS == 50


def test_discover_all_four_and_units(adapter: Argoverse2Adapter) -> None:
    items = adapter.discover(("train", "val", "test"))
    assert [(it.split, Path(it.key).parent.name) for it in items] == sorted(ALL_IDS)
    assert {it.kind for it in items} == {"av2_scenario"}
    assert [it.key for it in adapter.discover(("val",))] == [
        f"val/{i}/scenario_{i}.parquet" for i in SCENARIOS["val"]
    ]
    # prep groups many scenarios per work unit (one per split here), like Argoverse 1 CSVs
    units = plan_units(items, "fp")
    assert [len(u.items) for u in units] == [1, 1, 2]


def test_both_parquet_schemas_read(argoverse2_root: Path) -> None:
    schemas = set()
    for split, sid in ALL_IDS:
        pq, _ = _files(argoverse2_root, split, sid)
        df = pl.read_parquet(pq)
        schemas.add(tuple(df.columns))
        sc = read_scenario_parquet(pq, split=split)
        assert sc.scenario_id == sid and sc.dataset == "argoverse2"
        assert sc.scenario_label == ScenarioLabel.URBAN
        assert sc.location == df["city"][0]
        assert sc.track_ids[0] == df["focal_track_id"][0]
        assert sc.num_steps == (50 if split == "test" else 110)
        assert sc.history_steps == 50
        assert int(sc.valid.sum()) == df.height  # one valid cell per row
        assert np.allclose(np.diff(sc.timestamps_s), 0.1, atol=1e-6)  # 10 Hz
    assert len(schemas) == 2  # with and without map_id / slice_id


def test_every_sample_validates_and_test_is_history_only(expected: dict) -> None:
    assert len(expected) == 4  # one focal target per scenario
    by_split = {s.split: s for s in expected.values()}
    for s in expected.values():
        assert s.history_steps == 50
        assert s.map_points.shape[0] > 0 and s.num_agents > 1
        assert s.agent_xy[0, -1].tolist() == [0.0, 0.0]
    test = by_split["test"]
    assert test.future_steps == 0 and test.target_future_xy is None
    assert test.timestamps_s.shape == (50,)
    for split in ("train", "val"):
        s = by_split[split]
        assert s.future_steps == 60 and bool(s.target_future_valid.all())


def test_targets_scored_adds_scored_tracks(argoverse2_root: Path) -> None:
    ad = Argoverse2Adapter(argoverse2_root, targets="scored")
    n_focal = n_scored = 0
    for item in ad.discover(("train", "val")):
        for sc in ad.read(item):
            assert not isinstance(sc, Rejected)
            df = pl.read_parquet(item.path)
            scored = df.filter(pl.col("object_category") == 2)["track_id"].unique().to_list()
            observed = {t for t in scored if t in set(sc.track_ids[sc.valid[:, HISTORY_STEPS - 1]])}
            assert set(sc.track_ids[sc.target_rows[1:]]) == observed
            n_focal += 1
            n_scored += len(sc.target_rows) - 1
    assert n_focal == 3 and n_scored > 0
    with pytest.raises(InputError, match="target policy"):
        Argoverse2Adapter(argoverse2_root, targets="all")


def test_adapter_pickles_without_indexes(adapter: Argoverse2Adapter) -> None:
    item = adapter.discover(("train",))[0]
    list(adapter.read(item))
    clone = pickle.loads(pickle.dumps(adapter))
    assert clone._indexes == {} and clone.raw_root == adapter.raw_root


# ------------------------------------------------------------------ caches
@pytest.mark.parametrize("fmt", [ShardFormat.MCAP, ShardFormat.PARQUET], ids=["mcap", "parquet"])
def test_round_trip_through_cache(
    tmp_path: Path, argoverse2_root: Path, expected: dict, fmt: ShardFormat
) -> None:
    out = tmp_path / "cache"
    report = prep("argoverse2", argoverse2_root, out, fmt=fmt, workers=1, progress=False)
    assert report.merged and report.samples_written == 4 and not report.rejections
    index = read_index(out)
    assert sorted(index["sample_id"].to_list()) == sorted(expected)
    assert set(index["dataset"].to_list()) == {"argoverse2"}
    assert index.filter(pl.col("split") == "test")["has_future"].to_list() == [False]
    ds = GnevaDataset(out)
    got = {ds.sample_id(i): ds[i] for i in range(len(ds))}
    assert [k for k in expected if not got[k].equals(expected[k])] == []
    checked = check_cache(out, deep=True)
    assert checked.ok and checked.problems == [] and checked.samples_checked == 4


def test_history_and_future_cuts(tmp_path: Path, argoverse2_root: Path) -> None:
    out = tmp_path / "cache"
    prep("argoverse2", argoverse2_root, out, workers=1, progress=False, map_radius_m=10.0)
    full = GnevaDataset(out, "val")
    cut = GnevaDataset(out, "val", history_steps=10, future_steps=30)
    for i in range(len(full)):
        a, b = full[i], cut[i]
        assert b.history_steps == 10 and b.future_steps == 30
        assert np.array_equal(b.agent_xy, a.agent_xy[:, -10:])
        assert np.array_equal(b.target_future_xy, a.target_future_xy[:30])
        assert np.array_equal(b.timestamps_s, a.timestamps_s[40:80])
        b.validate()
    test = GnevaDataset(out, "test", future_steps=30)[0]
    assert test.future_steps == 0  # nothing to cut on a history-only sample
    first = full[0]
    assert cut_future(first, 60) is first
    with pytest.raises(Exception, match="future_steps"):
        GnevaDataset(out, "val", future_steps=61)


# ------------------------------------------------------------------ the av2 package as oracle
def test_tracks_agree_with_av2_loader(argoverse2_root: Path) -> None:
    ser = pytest.importorskip(
        "av2.datasets.motion_forecasting.scenario_serialization",
        reason="the av2 package (pip install av2) is the oracle",
    )
    n_states = 0
    for split, sid in ALL_IDS:
        pq, _ = _files(argoverse2_root, split, sid)
        ref = ser.load_argoverse_scenario_parquet(pq)
        sc = read_scenario_parquet(pq, split=split)
        assert ref.scenario_id == sc.scenario_id and ref.city_name == sc.location
        assert ref.focal_track_id == sc.track_ids[0]
        assert np.allclose(ref.timestamps_ns[: sc.num_steps] / 1e9, sc.timestamps_s)
        rows = {t: i for i, t in enumerate(sc.track_ids.tolist())}
        assert set(rows) == {t.track_id for t in ref.tracks}
        for track in ref.tracks:
            r = rows[track.track_id]
            assert sc.agent_type[r] == OBJECT_TYPES[track.object_type.value].code
            steps = np.array([s.timestep for s in track.object_states])
            assert np.array_equal(np.flatnonzero(sc.valid[r]), np.sort(steps))
            pos = np.array([s.position for s in track.object_states])
            vel = np.array([s.velocity for s in track.object_states])
            head = np.array([s.heading for s in track.object_states])
            assert np.array_equal(sc.xy[r, steps], pos)
            assert np.array_equal(sc.vel[r, steps], vel)
            assert np.array_equal(sc.heading[r, steps], head)
            observed = np.array([s.observed for s in track.object_states])
            assert np.array_equal(observed, steps < HISTORY_STEPS)
            n_states += len(steps)
    assert n_states > 5000


def test_lane_geometry_agrees_with_av2_map(argoverse2_root: Path) -> None:
    map_api = pytest.importorskip(
        "av2.map.map_api", reason="the av2 package (pip install av2) is the oracle"
    )
    worst_center = 0.0
    n_lanes = 0
    for split, sid in ALL_IDS:
        _, js = _files(argoverse2_root, split, sid)
        ref = map_api.ArgoverseStaticMap.from_json(js)
        vm = read_av2_map_json(js)
        lane_ids = set(ref.get_scenario_lane_segment_ids())
        polys_of: dict[int, list[int]] = {}
        for p, pid in enumerate(vm.polyline_ids.tolist()):
            polys_of.setdefault(pid, []).append(p)
        for lid in lane_ids:
            ls = ref.vector_lane_segments[lid]
            center, left, right = (vm.polyline(p) for p in polys_of[lid])
            assert np.array_equal(left, ls.left_lane_boundary.xyz[:, :2])
            assert np.array_equal(right, ls.right_lane_boundary.xyz[:, :2])
            t_center, t_left, t_right = (vm.types[p] for p in polys_of[lid])
            assert t_center == LANE_TYPE_CENTERLINE[ls.lane_type.value].code
            assert t_left == boundary_type(ls.left_mark_type.value).code
            assert t_right == boundary_type(ls.right_mark_type.value).code
            assert vm.attrs[polys_of[lid][0], 2] == float(ls.is_intersection)
            assert vm.lane_successors[lid] == list(ls.successors)
            assert vm.lane_predecessors[lid] == list(ls.predecessors)
            assert vm.lane_neighbors[lid] == (ls.left_neighbor_id, ls.right_neighbor_id)
            # the file's centreline vs the one av2 infers from the boundaries
            inferred = shapely.LineString(ref.get_lane_segment_centerline(lid)[:, :2])
            d = shapely.distance(shapely.points(center), inferred).max()
            worst_center = max(worst_center, float(d))
            n_lanes += 1
        for cid, pc in ref.vector_pedestrian_crossings.items():
            e1, e2 = (vm.polyline(p) for p in polys_of[cid])
            assert np.array_equal(e1, pc.edge1.xyz[:, :2])
            assert np.array_equal(e2, pc.edge2.xyz[:, :2])
        for did, da in ref.vector_drivable_areas.items():
            (ring,) = (vm.polyline(p) for p in polys_of[did])
            assert np.array_equal(ring[: len(da.xyz)], da.xyz[:, :2])
        assert vm.num_elements == len(lane_ids) + len(ref.vector_pedestrian_crossings) + len(
            ref.vector_drivable_areas
        )
    assert n_lanes == 321
    assert worst_center < 0.5, worst_center  # 0.36 m on the 4 real maps


def test_map_types_and_crop(expected: dict, argoverse2_root: Path) -> None:
    _, js = _files(argoverse2_root, "val", SCENARIOS["val"][1])
    vm = read_av2_map_json(js)
    kinds = set(MapElementType.decode(vm.types))
    assert {
        MapElementType.LANE_CENTERLINE,
        MapElementType.BIKE_LANE_CENTERLINE,
        MapElementType.LANE_BOUNDARY_SOLID,
        MapElementType.LANE_BOUNDARY_DASHED,
        MapElementType.LANE_BOUNDARY_VIRTUAL,
        MapElementType.CROSSWALK,
        MapElementType.DRIVABLE_AREA_BOUNDARY,
    } <= kinds
    assert boundary_type("DOUBLE_SOLID_YELLOW") == MapElementType.LANE_BOUNDARY_SOLID
    assert boundary_type("DASH_SOLID_WHITE") == MapElementType.LANE_BOUNDARY_DASHED
    assert boundary_type("NONE") == MapElementType.LANE_BOUNDARY_VIRTUAL
    # the crop of a sample: its points back in the world lie on polylines of the map
    s = next(v for v in expected.values() if SCENARIOS["val"][1] in v.sample_id)
    world = FrameTransform(s.origin_xy, s.heading_rad).points_to_world(s.map_points)
    all_pts = {tuple(np.round(p, 3)) for p in vm.points_xy.tolist()}
    assert all(tuple(np.round(p, 3)) in all_pts for p in world.tolist())
    assert set(AgentType.decode(s.agent_type)) <= set(OBJECT_TYPES.values())


# ------------------------------------------------------------------ bad input
def _copy_scenario(argoverse2_root: Path, tmp_path: Path, split: str = "val") -> tuple[Path, Path]:
    sid = SCENARIOS[split][0]
    dst = tmp_path / "raw" / split / sid
    shutil.copytree(argoverse2_root / split / sid, dst)
    for f in dst.iterdir():
        f.chmod(0o644)
    return _files(tmp_path / "raw", split, sid)


def test_bad_parquet_is_named(argoverse2_root: Path, tmp_path: Path) -> None:
    pq, _ = _copy_scenario(argoverse2_root, tmp_path)
    df = pl.read_parquet(pq)
    df.drop("heading").write_parquet(pq)
    with pytest.raises(SchemaError, match="missing columns"):
        read_scenario_parquet(pq, split="val")
    df.with_columns(pl.lit("spaceship").alias("object_type")).write_parquet(pq)
    with pytest.raises(SchemaError, match="object_type"):
        read_scenario_parquet(pq, split="val")
    pl.concat([df, df.head(1)]).write_parquet(pq)
    with pytest.raises(SchemaError, match="duplicate"):
        read_scenario_parquet(pq, split="val")
    df.with_columns(pl.col("timestep") + 5).write_parquet(pq)
    with pytest.raises(InputError, match="timestep out of range"):
        read_scenario_parquet(pq, split="val")


def test_missing_or_bad_map(argoverse2_root: Path, tmp_path: Path) -> None:
    pq, js = _copy_scenario(argoverse2_root, tmp_path)
    ad = Argoverse2Adapter(tmp_path / "raw")
    (item,) = ad.discover(("val",))
    data = json.loads(js.read_text())
    js.write_text(json.dumps({"drivable_areas": {}}))
    with pytest.raises(MapError, match="lane_segments"):
        list(ad.read(item))
    lane = next(iter(data["lane_segments"].values()))
    lane["lane_type"] = "HOVERCRAFT"
    js.write_text(json.dumps(data))
    with pytest.raises(MapError, match="lane_type"):
        list(ad.read(item))
    js.unlink()
    with pytest.raises(MapError, match="missing"):
        list(ad.read(item))
    # prep lists the input as rejected, with the reason, instead of failing
    report = prep("argoverse2", tmp_path / "raw", tmp_path / "c", workers=1, progress=False)
    assert report.samples_written == 0 and report.inputs_rejected == 1
    del pq


def test_focal_not_observed_at_h_is_rejected(argoverse2_root: Path, tmp_path: Path) -> None:
    pq, _ = _copy_scenario(argoverse2_root, tmp_path)
    df = pl.read_parquet(pq)
    focal = df["focal_track_id"][0]
    df.filter(~((pl.col("track_id") == focal) & (pl.col("timestep") == 49))).write_parquet(pq)
    ad = Argoverse2Adapter(tmp_path / "raw")
    (item,) = ad.discover(("val",))
    (out,) = list(ad.read(item))
    assert isinstance(out, Rejected) and "not observed at the last history step" in out.reason


def test_cross_dataset_protocol_with_argoverse1(
    tmp_path: Path, argoverse2_root: Path, argoverse1_root: Path
) -> None:
    av1_raw = argoverse1_root / "forecasting_sample"
    av1 = tmp_path / "av1"
    prep("argoverse", av1_raw, av1, workers=1, progress=False, limit=3, map_radius_m=10.0)
    av2 = tmp_path / "av2"
    prep("argoverse2", argoverse2_root, av2, workers=1, progress=False, map_radius_m=10.0)
    proto = cross_dataset_protocol(av1, av2, train_split="train", test_split="val")
    assert (proto.history_steps, proto.future_steps) == (20, 30)
    assert (proto.train_dataset, proto.test_dataset) == ("argoverse1", "argoverse2")
    cut = dict(history_steps=proto.history_steps, future_steps=proto.future_steps)
    train = GnevaDataset(av1, split_file=proto.train_split_file, **cut)
    test = GnevaDataset(av2, split_file=proto.test_split_file, **cut)
    assert len(train) == 3 and len(test) == 2
    batch = collate([train[0], test[0], test[1]])  # one batch: same H and T
    assert batch["agent_xy"].shape[2] == 20 and batch["target_future_xy"].shape[1] == 30


def test_current_schema_version_and_version_1_payloads_decode(expected: dict) -> None:
    from gneva_data.cache.codec import (
        SCHEMA_VERSION,
        decode_sample,
        encode_sample,
        encode_sample_v1,
    )

    # 2: AV2 added AgentType / MapElementType codes; 3: no extras; 4: binary header (v2)
    assert SCHEMA_VERSION == 4
    s = next(iter(expected.values()))
    assert int(s.map_type.max()) >= MapElementType.DRIVABLE_AREA_BOUNDARY.code  # a new code
    assert decode_sample(encode_sample(s)).equals(s)
    blob = bytes(encode_sample_v1(s))
    for old, new in ((b'"v": 3', b'"v": 1'), (b'"v":3', b'"v":1')):
        if old in blob:
            v1 = blob.replace(old, new, 1)
            break
    else:
        pytest.fail("no schema version in the header")
    assert decode_sample(blob).equals(s) and decode_sample(v1).equals(s)
    with pytest.raises(Exception, match="schema version"):
        decode_sample(v1.replace(b'"v": 1', b'"v": 9', 1).replace(b'"v":1', b'"v":9', 1))


def _other_track(df: pl.DataFrame) -> str:
    """A non-focal track with at least 3 rows."""
    focal = df["focal_track_id"][0]
    counts = df.filter(pl.col("track_id") != focal).group_by("track_id").len()
    return str(counts.filter(pl.col("len") >= 3).sort("track_id")["track_id"][0])


def _set_rows(
    df: pl.DataFrame, track: str, col: str, value: object, from_row: int = 1
) -> pl.DataFrame:
    """``col`` := ``value`` on the rows of ``track`` from its ``from_row``-th row on."""
    nth = pl.int_range(pl.len()).over("track_id")
    hit = (pl.col("track_id") == track) & (nth >= from_row)
    return df.with_columns(pl.when(hit).then(pl.lit(value)).otherwise(pl.col(col)).alias(col))


def _swap_two_rows(df: pl.DataFrame, track: str) -> pl.DataFrame:
    rows = df.with_row_index("_r").filter(pl.col("track_id") == track)["_r"].to_list()
    order = list(range(df.height))
    order[rows[0]], order[rows[1]] = order[rows[1]], order[rows[0]]
    return df[order]


#: name -> (edit of the scenario's rows given a non-focal track, error type, message parts)
TIME_AND_TYPE_EDITS = {
    "negative-start": (
        lambda df, t: df.with_columns(-pl.col("start_timestamp")),
        InputError,
        ("negative timestamp", "start_timestamp"),
    ),
    "end-before-start": (
        lambda df, t: df.with_columns(
            pl.col("start_timestamp").alias("end_timestamp"),
            pl.col("end_timestamp").alias("start_timestamp"),
        ),
        InputError,
        ("time runs backwards", "end_timestamp"),
    ),
    "rows-out-of-timestep-order": (
        _swap_two_rows,
        InputError,
        ("time runs backwards", "timestep", "row "),
    ),
    "object-type-changes": (
        lambda df, t: _set_rows(df, t, "object_type", "pedestrian"),
        SchemaError,
        ("changes object_type", "object_type", "row "),
    ),
    "object-category-changes": (
        lambda df, t: _set_rows(df, t, "object_category", 2).with_columns(
            pl.col("object_category").cast(pl.Int64)
        ),
        SchemaError,
        ("changes object_category", "object_category"),
    ),
    "infinite-position": (
        lambda df, t: _set_rows(df, t, "position_x", float("inf"), 2),
        InputError,
        ("non-finite value", "row ", "'position_x'", "inf"),
    ),
    "nan-heading": (
        lambda df, t: _set_rows(df, t, "heading", float("nan"), 2),
        InputError,
        ("non-finite value", "row ", "'heading'", "nan"),
    ),
}


@pytest.mark.parametrize("name", sorted(TIME_AND_TYPE_EDITS))
def test_time_and_track_checks(argoverse2_root: Path, tmp_path: Path, name: str) -> None:
    """Time running backwards, a track changing type / category, a non-finite value: each
    an error naming the file and where (row, track, timestep, column)."""
    edit, error, parts = TIME_AND_TYPE_EDITS[name]
    pq, _ = _copy_scenario(argoverse2_root, tmp_path)
    df = pl.read_parquet(pq)
    track = _other_track(df)
    read_scenario_parquet(pq, split="val")  # the unmodified copy reads
    edit(df, track).write_parquet(pq)
    with pytest.raises(error) as info:
        read_scenario_parquet(pq, split="val")
    message = str(info.value)
    assert str(pq) in message
    for part in parts:
        assert part in message, (part, message)
    if "track" in name or "changes" in name or "position" in name or "heading" in name:
        assert f"track {track}" in message, message
