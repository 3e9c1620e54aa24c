"""Tests of the synthetic data generator: formats read by the real adapters, known truth."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from gneva_data import synth
from gneva_data.errors import ConfigError
from gneva_data.maps.vector_map import alignment_report
from gneva_data.scenario import Scenario, build_samples

LOCS = synth.INTERACTION_LOCATIONS


def _adapters() -> tuple[type, type]:
    from gneva_data.sources.argoverse1 import Argoverse1Adapter
    from gneva_data.sources.interaction import InteractionAdapter

    return InteractionAdapter, Argoverse1Adapter


@pytest.fixture(scope="module")
def inter_root(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, synth.SynthManifest]:
    root = tmp_path_factory.mktemp("synth_inter")
    return root, synth.write_interaction(root, num_vehicles=60, seed=7)


@pytest.fixture(scope="module")
def argo_root(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, synth.SynthManifest]:
    root = tmp_path_factory.mktemp("synth_argo")
    return root, synth.write_argoverse1(root, num_scenarios=24, seed=7)


def _tree_bytes(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in root.rglob("*") if p.is_file()}


# ---------------------------------------------------------------------------- determinism
@pytest.mark.parametrize(
    "writer",
    [
        pytest.param(
            lambda root, seed: synth.write_interaction(
                root, scenes=("intersection",), num_vehicles=12, seed=seed
            ),
            id="interaction",
        ),
        pytest.param(
            lambda root, seed: synth.write_argoverse1(root, num_scenarios=8, seed=seed),
            id="argoverse1",
        ),
    ],
)
def test_same_seed_identical_bytes_different_seed_differs(writer, tmp_path: Path) -> None:
    writer(tmp_path / "a", 3)
    writer(tmp_path / "b", 3)
    writer(tmp_path / "c", 4)
    a, b, c = (_tree_bytes(tmp_path / k) for k in "abc")
    assert a == b
    assert a.keys() == c.keys()
    differing = [k for k in a if a[k] != c[k]]
    assert any(k.endswith(".csv") for k in differing)


# ---------------------------------------------------------------------------- INTERACTION
def test_interaction_layout_and_headers(inter_root) -> None:
    root, _ = inter_root
    for loc in LOCS.values():
        assert (root / "maps" / f"{loc}.osm").is_file()
        assert (root / "maps" / f"{loc}.osm_xy").is_file()
        rec = root / "recorded_trackfiles" / loc / "vehicle_tracks_000.csv"
        assert rec.read_text().splitlines()[0] == (
            "track_id,frame_id,timestamp_ms,agent_type,x,y,vx,vy,psi_rad,length,width"
        )
        case = (root / "train" / f"{loc}_train.csv").read_text().splitlines()
        assert case[0] == (
            "case_id,track_id,frame_id,timestamp_ms,agent_type,x,y,vx,vy,psi_rad,length,width"
        )
        assert case[1].startswith("1.0,")
    ped = root / "recorded_trackfiles" / LOCS["intersection"] / "pedestrian_tracks_000.csv"
    lines = ped.read_text().splitlines()
    assert lines[0] == "track_id,frame_id,timestamp_ms,agent_type,x,y,vx,vy"
    assert lines[1].startswith("P") and ",pedestrian/bicycle," in lines[1]


def test_case_files_follow_devkit_cut(inter_root) -> None:
    root, _ = inter_root
    loc = LOCS["roundabout"]
    rec = pl.read_csv(root / "recorded_trackfiles" / loc / "vehicle_tracks_000.csv")
    train = pl.read_csv(root / "train" / f"{loc}_train.csv")
    val = pl.read_csv(root / "val" / f"{loc}_val.csv")
    for df in (train, val):
        assert df["frame_id"].min() == 1 and df["frame_id"].max() == 40
        assert (df["timestamp_ms"] == df["frame_id"] * 100).all()
        per_case = df.group_by("case_id").agg(pl.col("frame_id").n_unique().alias("n"))
        assert (per_case["n"] == 40).all()
    # independent re-derivation of the number of kept blocks from the recording
    spans = rec.group_by("track_id").agg(
        pl.col("frame_id").min(), pl.col("frame_id").max().alias("f1")
    )
    last = int(rec["frame_id"].max())  # type: ignore[arg-type]
    kept_starts = [
        b
        for b in range(1, last - 39 + 1, 20)
        if ((spans["frame_id"] <= b) & (spans["f1"] >= b + 39)).any()
    ]
    kept = len(kept_starts)
    n_train = math.floor(0.8 * kept)
    assert train["case_id"].n_unique() == n_train
    assert val["case_id"].n_unique() == kept - n_train - 1
    # rows of case 1 = the recording's rows of the first kept block
    b0 = kept_starts[0]
    case1 = train.filter(pl.col("case_id") == 1.0).sort(["track_id", "frame_id"])
    rec1 = rec.filter(pl.col("frame_id").is_between(b0, b0 + 39)).sort(["track_id", "frame_id"])
    assert case1.height == rec1.height > 0
    assert np.allclose(case1["x"].to_numpy(), rec1["x"].to_numpy())
    assert (case1["frame_id"].to_numpy() == rec1["frame_id"].to_numpy() - b0 + 1).all()


def test_interaction_adapter_reads_cases_and_recordings(inter_root) -> None:
    interaction_adapter, _ = _adapters()
    root, _ = inter_root
    ad = interaction_adapter(root, include_recordings=True)
    items = ad.discover(("train", "val"))
    kinds = {(it.kind, it.location) for it in items}
    for loc in LOCS.values():
        assert ("case_file", loc) in kinds and ("recording", loc) in kinds
    n_samples = 0
    for it in items:
        out = list(ad.read(it))
        scenarios = [s for s in out if isinstance(s, Scenario)]
        assert len(scenarios) == len(out) and scenarios, it.key
        index = ad.map_index(it.location)
        assert not [s for s in index.map.skipped if "lanelet" in s]
        for sc in scenarios[:3]:
            for sample in build_samples(sc, index, 30.0):
                sample.validate()
                n_samples += 1
    assert n_samples > 0


@pytest.mark.parametrize("scene", [pytest.param(s, id=s) for s in synth.SCENES])
def test_osm_and_osm_xy_same_points(inter_root, scene: str) -> None:
    from gneva_data.maps import lanelet2

    root, _ = inter_root
    a = lanelet2.read_osm_nodes(root / "maps" / f"{LOCS[scene]}.osm")
    b = lanelet2.read_osm_nodes(root / "maps" / f"{LOCS[scene]}.osm_xy")
    assert np.array_equal(a.ids, b.ids)
    assert np.abs(a.xy - b.xy).max() < 1e-3
    assert 500 < a.xy.min() and a.xy.max() < 1500  # positive coordinates around 1000 m


def _target_positions(ad, location: str) -> np.ndarray:
    pts = []
    for it in ad.discover(("train", "val")):
        if it.location != location or it.kind != "case_file":
            continue
        for sc in ad.read(it):
            rows = sc.target_rows
            pts.append(sc.xy[rows][sc.valid[rows]])
    return np.concatenate(pts)


@pytest.mark.parametrize("scene", [pytest.param(s, id=s) for s in synth.SCENES])
def test_alignment_with_own_map_high_other_map_low(inter_root, scene: str) -> None:
    interaction_adapter, _ = _adapters()
    root, _ = inter_root
    ad = interaction_adapter(root)
    pts = _target_positions(ad, LOCS[scene])
    assert alignment_report(ad.map_index(LOCS[scene]), pts).share_within_1m > 0.95
    for other in synth.SCENES:
        if other != scene:
            rep = alignment_report(ad.map_index(LOCS[other]), pts)
            assert rep.share_within_1m < 0.3, (other, rep)


def test_final_positions_classified_as_recorded_exit(inter_root) -> None:
    root, manifest = inter_root
    for loc, truth in manifest.locations.items():
        rec = pl.read_csv(root / "recorded_trackfiles" / loc / "vehicle_tracks_000.csv")
        last = rec.sort(["track_id", "frame_id"]).group_by("track_id", maintain_order=True).last()
        got = manifest.classify_exit(loc, last.select("x", "y").to_numpy())
        want = [truth.track_exits[str(t)] for t in last["track_id"].to_list()]
        assert got.tolist() == want
        # every vehicle of the manifest is in the recording
        assert len(truth.track_exits) == last.height == 60


def test_classify_exit_none_far_from_exits(inter_root) -> None:
    _, manifest = inter_root
    loc = LOCS["intersection"]
    out = manifest.classify_exit(loc, np.array([[0.0, 0.0], [1000.0, 1000.0]]))
    assert out.tolist() == ["none", "none"]  # far away; centre of the intersection box
    with pytest.raises(ConfigError):
        manifest.classify_exit("nowhere", np.zeros((1, 2)))


def test_manifest_json_round_trip(inter_root) -> None:
    root, manifest = inter_root
    back = synth.SynthManifest.read(root / "synth_truth.json")
    assert back.seed == 7 and back.scenes == synth.SCENES
    for loc, t in manifest.locations.items():
        assert back.locations[loc].track_exits == t.track_exits
        assert back.locations[loc].exit_probs == t.exit_probs
    xy = np.array([[1040.0, 998.0], [960.0, 1001.0]])
    for loc in manifest.locations:
        assert (back.classify_exit(loc, xy) == manifest.classify_exit(loc, xy)).all()


def test_car_following_keeps_vehicles_of_one_route_apart(inter_root) -> None:
    """Vehicles on the same route (same approach and exit) never come closer than the 3 m
    (centre to centre) at which the following rule stops them."""
    root, manifest = inter_root
    for loc, t in manifest.locations.items():
        rec = pl.read_csv(
            root / "recorded_trackfiles" / loc / "vehicle_tracks_000.csv",
            schema_overrides={"track_id": pl.String},
        )
        rec = rec.with_columns(
            pl.col("track_id").replace_strict(t.track_approaches).alias("app"),
            pl.col("track_id").replace_strict(t.track_exits).alias("ex"),
        )
        pairs = rec.join(rec, on=["frame_id", "app", "ex"]).filter(
            pl.col("track_id") < pl.col("track_id_right")
        )
        assert pairs.height > 0
        dist = np.hypot(
            (pairs["x"] - pairs["x_right"]).to_numpy(), (pairs["y"] - pairs["y_right"]).to_numpy()
        )
        assert dist.min() > 3.0, loc


# ---------------------------------------------------------------------------- exit statistics
def _turn_of(rec: pl.DataFrame) -> dict[int, float]:
    """Net heading change (rad, wrapped) of each track from its first to its last 2 m."""
    out = {}
    for (tid,), g in rec.sort("frame_id").group_by(["track_id"]):
        xy = g.select("x", "y").to_numpy()
        h0 = np.arctan2(*(xy[10] - xy[0])[::-1])
        h1 = np.arctan2(*(xy[-1] - xy[-11])[::-1])
        out[int(tid)] = float(np.angle(np.exp(1j * (h1 - h0))))
    return out


@pytest.mark.parametrize(
    ("scene", "probs"),
    [
        pytest.param("intersection", (0.25, 0.5, 0.25), id="intersection-default"),
        pytest.param("intersection", (0.1, 0.3, 0.6), id="intersection-configured"),
        pytest.param("roundabout", (0.3, 0.45, 0.25), id="roundabout-default"),
    ],
)
def test_empirical_manoeuvres_match_probabilities(tmp_path: Path, scene: str, probs) -> None:
    """Left / straight / right (from the tracks' own heading change) vs configured probabilities,
    within 4 binomial standard deviations."""
    cfg = (
        synth.SynthConfig(intersection_turn_probs=probs)
        if scene == "intersection"
        else synth.SynthConfig(roundabout_exit_probs=probs)
    )
    n = 400
    manifest = synth.write_interaction(
        tmp_path, scenes=(scene,), num_vehicles=n, seed=11, config=cfg
    )
    loc = LOCS[scene]
    rec = pl.read_csv(tmp_path / "recorded_trackfiles" / loc / "vehicle_tracks_000.csv")
    turns = np.array(list(_turn_of(rec).values()))
    # left = +90 deg, straight = 0, right = -90 (right-hand traffic; roundabout exits 3 / 2 / 1)
    kind = np.where(turns > math.pi / 4, 0, np.where(turns < -math.pi / 4, 2, 1))
    assert np.all(np.abs(np.abs(turns) - np.where(kind == 1, 0, math.pi / 2)) < 0.35)
    for k, p in enumerate(probs):
        freq = float(np.mean(kind == k))
        assert abs(freq - p) <= 4 * math.sqrt(p * (1 - p) / n) + 1e-9, (k, freq, p)
    # manifest probabilities per approach match the configuration
    for approach, exits in manifest.locations[loc].exit_probs.items():
        assert sorted(exits.values()) == pytest.approx(sorted(probs)), approach


def test_merge_lane_choices_match_probabilities(tmp_path: Path) -> None:
    cfg = synth.SynthConfig(merge_change_probs=(0.2, 0.4))
    n = 450
    manifest = synth.write_interaction(
        tmp_path, scenes=("merge",), num_vehicles=n, seed=5, config=cfg
    )
    loc = LOCS["merge"]
    truth = manifest.locations[loc]
    rec = pl.read_csv(tmp_path / "recorded_trackfiles" / loc / "vehicle_tracks_000.csv")
    first = rec.sort(["track_id", "frame_id"]).group_by("track_id", maintain_order=True).first()
    last = rec.sort(["track_id", "frame_id"]).group_by("track_id", maintain_order=True).last()
    # lateral position (left of the road direction) at entry and at exit, from the geometry
    rot = synth.INTERACTION_PLACEMENT["merge"]
    ox, oy, a = rot

    def lat(df):
        return -(df["x"].to_numpy() - ox) * math.sin(a) + (df["y"].to_numpy() - oy) * math.cos(a)

    y0, y1 = lat(first), lat(last)
    start_left = np.abs(y0 - 1.75) < 1.0
    start_right = np.abs(y0 + 1.75) < 1.0
    ramp = y0 < -10
    assert (start_left | start_right | ramp).all()
    assert np.all(np.abs(y1[ramp] + 1.75) < 1.0)  # ramp vehicles end in the right lane
    for sel, p, end in ((start_left, 0.2, -1.75), (start_right, 0.4, 1.75)):
        m = int(sel.sum())
        freq = float(np.mean(np.abs(y1[sel] - end) < 1.0))
        assert abs(freq - p) <= 4 * math.sqrt(p * (1 - p) / m), (freq, p, m)
    assert truth.exit_probs["ramp"] == {"right_lane": 1.0}


def test_intersection_targets_at_approach_are_multimodal(inter_root) -> None:
    root, manifest = inter_root
    loc = LOCS["intersection"]
    truth = manifest.locations[loc]
    centre = np.array(synth.INTERACTION_PLACEMENT["intersection"][:2])
    df = pl.concat(
        [pl.read_csv(root / s / f"{loc}_{s}.csv", schema_overrides={"track_id": pl.String})
         for s in ("train", "val")]
    )  # fmt: skip
    veh = df.filter(~pl.col("track_id").str.starts_with("P"))
    full = veh.group_by(["case_id", "track_id"]).agg(pl.len().alias("n")).filter(pl.col("n") == 40)
    at_h = veh.filter(pl.col("frame_id") == 10).join(full, on=["case_id", "track_id"])
    xy = at_h.select("x", "y").to_numpy()
    on_approach = (np.hypot(*(xy - centre).T) > 14.0) & (manifest.classify_exit(loc, xy) == "none")
    exits_by_approach: dict[str, set[str]] = {}
    for tid in at_h.filter(pl.Series(on_approach))["track_id"].to_list():
        exits_by_approach.setdefault(truth.track_approaches[tid], set()).add(truth.track_exits[tid])
    assert max(len(v) for v in exits_by_approach.values()) >= 2, exits_by_approach


# ---------------------------------------------------------------------------- Argoverse 1
def test_argoverse_layout_and_format(argo_root) -> None:
    root, manifest = argo_root
    assert (root / "map_files" / "pruned_argoverse_SYN_10000_vector_map.xml").is_file()
    files = {p.name for p in root.glob("*/data/*.csv")}
    assert files == {f"{i}.csv" for i in range(1, 25)}
    for split, steps in (("train", 50), ("val", 50), ("test_obs", 20)):
        for p in (root / split / "data").glob("*.csv"):
            df = pl.read_csv(p)
            assert df.columns == ["TIMESTAMP", "TRACK_ID", "OBJECT_TYPE", "X", "Y", "CITY_NAME"]
            assert df["TIMESTAMP"].n_unique() == steps
            assert (df["OBJECT_TYPE"] == "AGENT").sum() == steps
            assert (df["OBJECT_TYPE"] == "AV").sum() == steps
            assert set(df["CITY_NAME"].unique()) == {"SYN"}
            dt = np.diff(np.unique(df["TIMESTAMP"].to_numpy()))
            assert np.allclose(dt, 0.1, atol=1e-6)
    assert len(manifest.scenarios) == 24


def test_argoverse_adapter_reads_with_map(argo_root) -> None:
    _, argoverse_adapter = _adapters()
    root, _manifest = argo_root
    ad = argoverse_adapter(root)
    items = ad.discover(("train", "val", "test"))
    assert len(items) == 24
    pts, n = [], 0
    for it in items:
        (sc,) = list(ad.read(it))
        assert isinstance(sc, Scenario) and sc.location == "SYN"
        index = ad.map_index(sc.location)
        for sample in build_samples(sc, index, 30.0):
            sample.validate()
            n += 1
        pts.append(sc.xy[sc.target_rows][sc.valid[sc.target_rows]])
    assert n == 24
    index = ad.map_index("SYN")
    assert alignment_report(index, np.concatenate(pts)).share_within_1m > 0.95
    # lane topology from the XML: every connector of the intersection has a successor
    succ = index.map.lane_successors
    assert succ is not None and sum(1 for v in succ.values() if v) > 20


def test_argoverse_truth_exit_matches_agent_route(argo_root) -> None:
    root, manifest = argo_root
    for rec in manifest.scenarios:
        if rec["split"] == "test":
            continue
        folder = "train" if rec["split"] == "train" else "val"
        df = pl.read_csv(root / folder / "data" / f"{rec['id']}.csv")
        agent = df.filter(pl.col("OBJECT_TYPE") == "AGENT").sort("TIMESTAMP")
        assert agent["TRACK_ID"][0] == rec["agent_track_id"]
        # the AGENT has not left its approach before the decision point at step H
        xy_h = agent.select("X", "Y").to_numpy()[19:20]
        assert manifest.classify_exit(rec["location"], xy_h)[0] in ("none", rec["exit"])


# ---------------------------------------------------------------------------- geometry
@pytest.mark.parametrize("scene", [pytest.param(s, id=s) for s in synth.SCENES])
def test_routes_run_on_lanes(scene: str) -> None:
    geom = synth.build_scene(scene, (1000.0, 1000.0), 0.3)
    lanes = np.concatenate([ln.centerline_xy for ln in geom.lanes])
    for r in geom.routes:
        d = np.min(np.hypot(*(r.polyline_xy[:, None, :] - lanes[None]).transpose(2, 0, 1)), axis=1)
        assert d.max() < synth.HALF_LANE_M + 0.5, (r.approach, r.manoeuvre, d.max())
        step = np.hypot(*np.diff(r.polyline_xy, axis=0).T)
        assert np.allclose(step, synth.ROUTE_STEP_M, atol=0.05)
    probs: dict[str, float] = {}
    for r in geom.routes:
        probs[r.approach] = probs.get(r.approach, 0.0) + r.probability
    assert all(v == pytest.approx(1.0) for v in probs.values())


def test_lanelet_borders_are_a_lane_width_apart() -> None:
    geom = synth.build_scene("roundabout", (0.0, 0.0))
    for ln in geom.lanes:
        left, right = synth.lane_borders(ln.centerline_xy)
        w = np.hypot(*(left - right).T)
        assert np.allclose(w, synth.LANE_WIDTH_M)


@pytest.mark.parametrize(
    "kwargs",
    [
        pytest.param({"intersection_turn_probs": (0.5, 0.5, 0.5)}, id="sum-not-1"),
        pytest.param({"roundabout_exit_probs": (1.2, -0.1, -0.1)}, id="negative"),
        pytest.param({"merge_change_probs": (1.5, 0.0)}, id="merge-over-1"),
    ],
)
def test_bad_config_raises(kwargs, tmp_path: Path) -> None:
    with pytest.raises(ConfigError):
        synth.write_interaction(
            tmp_path, num_vehicles=3, seed=0, config=synth.SynthConfig(**kwargs)
        )


def test_bad_scene_raises(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="scenes"):
        synth.write_argoverse1(tmp_path, num_scenarios=2, seed=0, scenes=("parking",))
