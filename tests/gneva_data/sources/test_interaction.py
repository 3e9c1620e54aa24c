"""INTERACTION adapter on the real case files and recordings, plus bad-input copies."""

from __future__ import annotations

import pickle
import shutil
from collections.abc import Callable
from functools import reduce
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from gneva_data.errors import ConfigError, GnevaError, InputError, MapError, SchemaError
from gneva_data.maps.lanelet2 import read_lanelet2_map
from gneva_data.maps.vector_map import MapIndex, alignment_report
from gneva_data.scenario import Scenario, build_samples
from gneva_data.sources.base import Rejected
from gneva_data.sources.interaction import InteractionAdapter, location_from_stem
from gneva_data.types import AgentType, ScenarioLabel

LOCATIONS = ("DR_DEU_Roundabout_OF", "DR_USA_Intersection_EP0")


def _read_all(adapter: InteractionAdapter, kind: str) -> dict[str, list[Scenario]]:
    out: dict[str, list[Scenario]] = {}
    for item in adapter.discover(("train", "val")):
        if item.kind != kind:
            continue
        for sc in adapter.read(item):
            assert not isinstance(sc, Rejected), sc.reason
            out.setdefault(f"{sc.location}/{item.split}", []).append(sc)
    return out


@pytest.fixture(scope="module")
def adapter(interaction_root: Path) -> InteractionAdapter:
    # both the case files and the recordings they were cut from (the default, "auto",
    # skips recordings of locations that have case files)
    return InteractionAdapter(interaction_root, include_recordings=True)


@pytest.fixture(scope="module")
def cases(adapter: InteractionAdapter) -> dict[str, list[Scenario]]:
    return _read_all(adapter, "case_file")


@pytest.fixture(scope="module")
def recordings(adapter: InteractionAdapter) -> dict[str, list[Scenario]]:
    return _read_all(adapter, "recording")


def test_discover(adapter: InteractionAdapter, interaction_root: Path) -> None:
    items = adapter.discover(("train", "val"))
    keys = [i.key for i in items]
    assert keys == sorted(keys)
    assert "train/DR_USA_Intersection_EP0_train.csv" in keys
    assert "recorded_trackfiles/DR_DEU_Roundabout_OF/vehicle_tracks_000.csv" in keys
    for i in items:
        assert (interaction_root / i.key) == i.path
        assert i.location in LOCATIONS
    assert {i.split for i in items if i.kind == "recording"} == {"train"}
    val_only = adapter.discover(("val",))
    assert {i.split for i in val_only} == {"val"}
    other = InteractionAdapter(interaction_root, recording_split="val", include_recordings=True)
    assert {i.split for i in other.discover(("val",)) if i.kind == "recording"} == {"val"}


def test_location_from_stem() -> None:
    assert location_from_stem("DR_USA_Intersection_EP0_train") == "DR_USA_Intersection_EP0"
    assert location_from_stem("DR_CHN_Merging_ZS0_obs") == "DR_CHN_Merging_ZS0"


def test_case_files_match_csv(interaction_root: Path, cases: dict[str, list[Scenario]]) -> None:
    """Independent check of the pivot: targets = vehicles with 40 rows in their case."""
    for loc in LOCATIONS:
        for split in ("train", "val"):
            df = pl.read_csv(
                interaction_root / split / f"{loc}_{split}.csv",
                schema_overrides={"track_id": pl.String},
            )
            full = (
                df.filter(pl.col("agent_type") == "car")
                .group_by("case_id", "track_id")
                .len()
                .filter(pl.col("len") == 40)
            )
            expected = {(str(int(c)), str(t)) for c, t in full.select("case_id", "track_id").rows()}
            got = {
                (sc.scenario_id, str(sc.track_ids[r]))
                for sc in cases[f"{loc}/{split}"]
                for r in sc.target_rows
            }
            assert got == expected
            assert len(cases[f"{loc}/{split}"]) == df["case_id"].n_unique()
            sc = cases[f"{loc}/{split}"][0]
            assert sc.scenario_label in (ScenarioLabel.ROUNDABOUT, ScenarioLabel.INTERSECTION)
            assert sc.xy.shape[1] == 40 and sc.history_steps == 10
            # a value from the CSV lands at its (track, step)
            row = df.filter(pl.col("case_id") == float(sc.scenario_id)).row(7, named=True)
            a = list(sc.track_ids).index(str(row["track_id"]))
            assert sc.xy[a, row["frame_id"] - 1].tolist() == [row["x"], row["y"]]
            is_ped = row["agent_type"] != "car"
            assert sc.agent_type[a] == (
                AgentType.PEDESTRIAN.code if is_ped else AgentType.VEHICLE.code
            )
            assert np.isnan(sc.heading[a, row["frame_id"] - 1]) == is_ped


def test_case_files_equal_recordings(
    cases: dict[str, list[Scenario]], recordings: dict[str, list[Scenario]]
) -> None:
    """Train cases are the first recording blocks, one block dropped, then the val cases."""
    for loc in LOCATIONS:
        train, val = cases[f"{loc}/train"], cases[f"{loc}/val"]
        rec = recordings[f"{loc}/train"]
        assert len(rec) == len(train) + 1 + len(val)
        pairs = list(zip(train, rec[: len(train)])) + list(zip(val, rec[len(train) + 1 :]))
        for case, block in pairs:
            assert block.scenario_id.split("-")[1] != ""
            assert sorted(case.track_ids) == sorted(block.track_ids)
            assert sorted(case.track_ids[case.target_rows]) == sorted(
                block.track_ids[block.target_rows]
            )
            order = [list(block.track_ids).index(t) for t in case.track_ids]
            np.testing.assert_array_equal(case.valid, block.valid[order])
            for field in ("xy", "vel"):
                np.testing.assert_allclose(
                    getattr(case, field), getattr(block, field)[order], rtol=0, atol=1e-9
                )
            np.testing.assert_allclose(case.heading, block.heading[order], atol=1e-9)
            np.testing.assert_array_equal(case.agent_type, block.agent_type[order])
            np.testing.assert_array_equal(case.timestamps_s, block.timestamps_s)


def test_build_samples_validate(
    adapter: InteractionAdapter, cases: dict[str, list[Scenario]]
) -> None:
    n = 0
    for scs in cases.values():
        for sc in scs:
            index = adapter.map_index(sc.location)
            for s in build_samples(sc, index, 50.0):
                s.validate()
                assert s.agent_heading[0, -1] == pytest.approx(0.0, abs=1e-6)
                np.testing.assert_allclose(s.agent_xy[0, -1], 0.0)
                assert s.future_steps == 30 and s.history_steps == 10
                assert s.num_polylines > 0
                n += 1
    assert n == sum(len(sc.target_rows) for scs in cases.values() for sc in scs)


def _target_points(scs: list[Scenario]) -> np.ndarray:
    return np.concatenate([sc.xy[sc.target_rows].reshape(-1, 2) for sc in scs])


@pytest.mark.parametrize(
    "source", [pytest.param("case_file", id="cases"), pytest.param("recording", id="recordings")]
)
def test_alignment_own_map_vs_mismatched(
    adapter: InteractionAdapter,
    cases: dict[str, list[Scenario]],
    recordings: dict[str, list[Scenario]],
    source: str,
) -> None:
    data = cases if source == "case_file" else recordings
    for loc in LOCATIONS:
        scs = [sc for k, v in data.items() if k.startswith(loc) for sc in v]
        xy = _target_points(scs)
        own = alignment_report(adapter.map_index(loc), xy)
        other_loc = next(o for o in LOCATIONS if o != loc)
        other = alignment_report(adapter.map_index(other_loc), xy)
        print(f"{source} {loc}: own map {own}, mismatched map {other}")
        assert own.share_within_1m > 0.9
        assert other.share_within_1m < 0.5
        assert own.num_points == 40 * sum(len(sc.target_rows) for sc in scs)


def test_unoriented_borders_lose_alignment(
    interaction_root: Path, cases: dict[str, list[Scenario]]
) -> None:
    for loc in LOCATIONS:
        xy = _target_points(cases[f"{loc}/train"] + cases[f"{loc}/val"])
        path = interaction_root / "maps" / f"{loc}.osm"
        oriented = alignment_report(MapIndex(read_lanelet2_map(path)), xy)
        raw = alignment_report(MapIndex(read_lanelet2_map(path, orient_borders=False)), xy)
        print(
            f"{loc}: inside oriented {oriented.share_inside:.3f}, unoriented {raw.share_inside:.3f}"
        )
        assert raw.share_inside < oriented.share_inside - 0.1


@pytest.mark.parametrize(
    "fmt", [pytest.param("osm", id="osm"), pytest.param("osm_xy", id="osm_xy")]
)
def test_map_formats_and_cache(interaction_root: Path, fmt: str) -> None:
    ad = InteractionAdapter(interaction_root, map_format=fmt)
    loc = LOCATIONS[1]
    assert ad.map_path(loc).suffix == f".{fmt}"
    index = ad.map_index(loc)
    assert ad.map_index(loc) is index
    clone = pickle.loads(pickle.dumps(ad))
    assert clone.map_path(loc) == ad.map_path(loc)
    with pytest.raises(MapError, match="DR_Nowhere"):
        ad.map_index("DR_Nowhere")
    with pytest.raises(ConfigError, match="map_format"):
        InteractionAdapter(interaction_root, map_format="geojson")


def test_map_dir_falls_back_to_parent(tmp_path: Path, interaction_root: Path) -> None:
    (tmp_path / "raw").mkdir()
    shutil.copytree(interaction_root / "maps", tmp_path / "maps")
    ad = InteractionAdapter(tmp_path / "raw")
    assert ad.map_path(LOCATIONS[0]) == tmp_path / "maps" / f"{LOCATIONS[0]}.osm_xy"


# ------------------------------------------------------------------ modified copies
def _first_cases(interaction_root: Path, n_cases: int = 3) -> str:
    """Header and the rows of the first ``n_cases`` cases of a real val file."""
    text = (interaction_root / "val" / "DR_USA_Intersection_EP0_val.csv").read_text()
    lines = text.splitlines()
    keep = [ln for ln in lines[1:] if float(ln.split(",")[0]) <= n_cases]
    return "\n".join([lines[0], *keep]) + "\n"


def _write(tmp_path: Path, text: str, folder: str = "val", name: str = "") -> InteractionAdapter:
    d = tmp_path / folder
    d.mkdir(parents=True, exist_ok=True)
    (d / (name or "DR_USA_Intersection_EP0_val.csv")).write_text(text, newline="")
    return InteractionAdapter(tmp_path, map_dir=SHARED_MAPS_PLACEHOLDER)


SHARED_MAPS_PLACEHOLDER = Path("/nonexistent")  # maps are not needed to read


def _drop_column(text: str, col: str) -> str:
    rows = [ln.split(",") for ln in text.splitlines()]
    i = rows[0].index(col)
    return "\n".join(",".join(r[:i] + r[i + 1 :]) for r in rows) + "\n"


def _set_cell(text: str, line: int, col: str, value: str) -> str:
    rows = [ln.split(",") for ln in text.splitlines()]
    rows[line - 1][rows[0].index(col)] = value
    return "\n".join(",".join(r) for r in rows) + "\n"


def _read(ad: InteractionAdapter) -> list[Scenario | Rejected]:
    return [x for item in ad.discover(("val", "test")) for x in ad.read(item)]


@pytest.mark.parametrize(
    ("case", "error", "words"),
    [
        pytest.param("missing-column", SchemaError, ["'vx'", "missing"], id="missing-column"),
        pytest.param("renamed-column", SchemaError, ["'x'", "x_m"], id="renamed-column"),
        pytest.param("no-header", SchemaError, ["missing", "line 1"], id="wrong-header"),
        pytest.param(
            "non-numeric", InputError, ["line 5", "'y'", "case 1", "abc"], id="non-numeric"
        ),
        pytest.param(
            "nan-coordinate", InputError, ["line 4", "'x'", "case 1"], id="nan-coordinate"
        ),
        pytest.param("empty-file", SchemaError, ["empty"], id="empty-file"),
        pytest.param("header-only", SchemaError, ["no data rows"], id="header-only"),
        pytest.param("bad-case-id", InputError, ["case_id", "line 3"], id="non-integer-case-id"),
    ],
)
def test_bad_case_files(
    tmp_path: Path, interaction_root: Path, case: str, error: type[GnevaError], words: list[str]
) -> None:
    text = _first_cases(interaction_root)
    header = text.splitlines()[0]
    if case == "missing-column":
        text = _drop_column(text, "vx")
    elif case == "renamed-column":
        text = text.replace(",x,", ",x_m,", 1)
    elif case == "no-header":
        text = "\n".join(text.splitlines()[1:]) + "\n"
    elif case == "non-numeric":
        text = _set_cell(text, 5, "y", "abc")
    elif case == "nan-coordinate":
        text = _set_cell(text, 4, "x", "")
    elif case == "empty-file":
        text = ""
    elif case == "header-only":
        text = header + "\n"
    else:
        text = _set_cell(text, 3, "case_id", "1.5")
    ad = _write(tmp_path, text)
    with pytest.raises(error) as err:
        _read(ad)
    msg = str(err.value)
    assert "DR_USA_Intersection_EP0_val.csv" in msg
    for w in words:
        assert w in msg, msg


def _extra_column(text: str) -> str:
    rows = text.splitlines()
    return "\n".join([rows[0] + ",comment"] + [r + ",hello" for r in rows[1:]]) + "\n"


#: test id -> (edit of the case file's text, whether it drops psi_rad / length / width)
ACCEPTED_VARIANTS: dict[str, tuple[Callable[[str], str], bool]] = {
    "crlf": (lambda text: text.replace("\n", "\r\n"), False),
    "extra-unknown-column": (_extra_column, False),
    "missing-agent-type": (lambda text: _drop_column(text, "agent_type"), False),
    "missing-psi-length-width": (
        lambda text: reduce(_drop_column, ("psi_rad", "length", "width"), text),
        True,
    ),
}


@pytest.mark.parametrize(
    ("edit", "no_psi_size"), list(ACCEPTED_VARIANTS.values()), ids=list(ACCEPTED_VARIANTS)
)
def test_accepted_variants(
    tmp_path: Path, interaction_root: Path, edit: Callable[[str], str], no_psi_size: bool
) -> None:
    text = _first_cases(interaction_root)
    reference = _read(_write(tmp_path / "ref", text))
    got = _read(_write(tmp_path / "mod", edit(text)))
    assert len(got) == len(reference) == 3
    for a, b in zip(got, reference):
        assert isinstance(a, Scenario) and isinstance(b, Scenario)
        np.testing.assert_array_equal(a.xy, b.xy)
        np.testing.assert_array_equal(a.track_ids, b.track_ids)
        np.testing.assert_array_equal(a.target_rows, b.target_rows)
        np.testing.assert_array_equal(a.agent_type, b.agent_type)
        if no_psi_size:
            assert np.isnan(a.heading[a.valid]).all() and np.isnan(a.size).all()
            samples = build_samples(a, None, 0.0)
            for s in samples:
                s.validate()
                assert s.agent_heading[0, -1] == pytest.approx(0.0, abs=1e-6)
        else:
            np.testing.assert_array_equal(a.heading, b.heading)


@pytest.mark.parametrize(
    ("case", "reason_words"),
    [
        pytest.param("duplicate", ["duplicate", "case 2"], id="duplicate-track-frame"),
        pytest.param("no-target", ["no vehicle", "case 2"], id="empty-target-set"),
        pytest.param("missing-frame", ["frame_id", "case 2"], id="case-with-39-frames"),
    ],
)
def test_rejected_cases(
    tmp_path: Path, interaction_root: Path, case: str, reason_words: list[str]
) -> None:
    text = _first_cases(interaction_root)
    lines = text.splitlines()
    case2 = [i for i, ln in enumerate(lines) if ln.startswith("2.0,")]
    if case == "duplicate":
        lines.insert(case2[0], lines[case2[0]])
    elif case == "no-target":
        for i in case2:
            lines[i] = lines[i].replace(",car,", ",pedestrian/bicycle,")
    else:
        lines = [ln for ln in lines if not (ln.startswith("2.0,") and ln.split(",")[2] == "40")]
    out = _read(_write(tmp_path, "\n".join(lines) + "\n"))
    assert [type(x).__name__ for x in out] == ["Scenario", "Rejected", "Scenario"]
    rejected = out[1]
    assert isinstance(rejected, Rejected)
    assert rejected.key.endswith("#2")
    assert "DR_USA_Intersection_EP0_val.csv" in rejected.reason
    for w in reason_words:
        assert w in rejected.reason, rejected.reason


def _test_file(text: str, with_interesting: bool) -> str:
    """A test-split file: first 10 frames, ``track_to_predict`` on the first vehicles."""
    df = pl.read_csv(text.encode(), infer_schema_length=0)
    df = df.filter(pl.col("frame_id").cast(int) <= 10)
    first_vehicles = (
        df.filter(pl.col("agent_type") == "car").group_by("case_id").agg(pl.col("track_id").min())
    )
    flagged = set(first_vehicles.select("case_id", "track_id").rows())
    flag = [int((c, t) in flagged) for c, t in df.select("case_id", "track_id").rows()]
    df = df.with_columns(pl.Series("track_to_predict", flag))
    if with_interesting:
        df = df.with_columns(pl.Series("interesting_agent", flag))
    return df.write_csv()


@pytest.mark.parametrize(
    "with_interesting",
    [pytest.param(False, id="track_to_predict"), pytest.param(True, id="interesting_agent")],
)
def test_test_split_files(tmp_path: Path, interaction_root: Path, with_interesting: bool) -> None:
    text = _test_file(_first_cases(interaction_root), with_interesting)
    ad = _write(tmp_path, text, folder="test_single-agent", name="DR_USA_Intersection_EP0_obs.csv")
    (item,) = ad.discover(("test",))
    assert item.split == "test" and item.location == "DR_USA_Intersection_EP0"
    scs = [x for x in ad.read(item)]
    assert len(scs) == 3
    df = pl.read_csv(text.encode(), schema_overrides={"track_id": pl.String})
    for sc in scs:
        assert isinstance(sc, Scenario)
        assert sc.num_steps == 10 and sc.future_steps == 0
        flagged = df.filter(
            (pl.col("case_id") == float(sc.scenario_id)) & (pl.col("track_to_predict") == 1)
        )["track_id"].unique()
        assert sorted(sc.track_ids[sc.target_rows]) == sorted(str(t) for t in flagged)
        for s in build_samples(sc, None, 0.0):
            s.validate()
            assert not s.has_future


def test_test_split_without_target_column(tmp_path: Path, interaction_root: Path) -> None:
    text = _first_cases(interaction_root)
    ad = _write(tmp_path, text, folder="test_single-agent", name="DR_USA_Intersection_EP0_obs.csv")
    with pytest.raises(SchemaError, match="track_to_predict"):
        _read(ad)


def test_recording_without_agent_type_and_bad_value(tmp_path: Path, interaction_root: Path) -> None:
    src = interaction_root / "recorded_trackfiles" / "DR_USA_Intersection_EP0"
    dst = tmp_path / "recorded_trackfiles" / "DR_USA_Intersection_EP0"
    dst.mkdir(parents=True)
    head = (src / "vehicle_tracks_000.csv").read_text().splitlines()[:2000]
    (dst / "vehicle_tracks_000.csv").write_text(_drop_column("\n".join(head) + "\n", "agent_type"))
    ped = (src / "pedestrian_tracks_000.csv").read_text()
    (dst / "pedestrian_tracks_000.csv").write_text(_set_cell(ped, 9, "vx", "fast"))
    ad = InteractionAdapter(tmp_path)
    (item,) = ad.discover(("train",))
    assert ad.pedestrian_files(item.path) == [dst / "pedestrian_tracks_000.csv"]
    with pytest.raises(InputError) as err:
        list(ad.read(item))
    assert "pedestrian_tracks_000.csv" in str(err.value) and "line 9" in str(err.value)
    (dst / "pedestrian_tracks_000.csv").write_text(ped)
    scs = [x for x in ad.read(item) if isinstance(x, Scenario)]
    assert scs
    for sc in scs:
        vehicles = ~np.char.startswith(sc.track_ids.astype(str), "P")
        assert (sc.agent_type[vehicles] == AgentType.VEHICLE.code).all()
        assert (sc.agent_type[~vehicles] == AgentType.PEDESTRIAN.code).all()


@pytest.mark.realdata
def test_recordings_of_locations_with_case_files_are_reported_not_read_twice(
    interaction_root: Path,
) -> None:
    from gneva_data.sources.base import Rejected
    from gneva_data.sources.interaction import RECORDING_WITH_CASES

    auto = InteractionAdapter(interaction_root)
    recs = [i for i in auto.discover(("train", "val")) if "recorded_trackfiles" in i.key]
    assert recs and all(i.kind == RECORDING_WITH_CASES for i in recs)
    out = list(auto.read(recs[0]))
    assert len(out) == 1 and isinstance(out[0], Rejected)
    assert "case files" in out[0].reason and str(recs[0].path) in out[0].reason
    forced = InteractionAdapter(interaction_root, include_recordings=True)
    kinds = {i.kind for i in forced.discover(("train",)) if "recorded_trackfiles" in i.key}
    assert kinds == {"recording"}
    off = InteractionAdapter(interaction_root, include_recordings=False)
    assert not [i for i in off.discover(("train",)) if "recorded_trackfiles" in i.key]


@pytest.mark.realdata
def test_typed_first_read_gives_the_string_read_columns(adapter: InteractionAdapter) -> None:
    """The fast typed CSV read and the careful string read agree on every real file."""
    from gneva_data.types import AgentType as T

    items = adapter.discover(("train", "val"))
    assert {i.kind for i in items} == {"case_file", "recording"}
    for item in items:
        # the real files take the typed read (no fallback to strings)
        assert adapter._load_csv(item.path, ("x",), typed=True)["x"].dtype == pl.Float64
        if item.kind == "case_file":
            fast = adapter._case_file_columns(item, typed=True)
            slow = adapter._case_file_columns(item, typed=False)
            assert np.array_equal(fast[1], slow[1]) and fast[2] is None and slow[2] is None
            pairs = [(fast[0], slow[0])]
        else:
            paths = [(item.path, T.VEHICLE)]
            paths += [(p, T.PEDESTRIAN) for p in adapter.pedestrian_files(item.path)]
            pairs = [
                (
                    adapter._recording_columns(p, k, typed=True),
                    adapter._recording_columns(p, k, typed=False),
                )
                for p, k in paths
            ]
        for a, b in pairs:
            assert sorted(a) == sorted(b)
            for name in a:
                assert a[name].dtype == b[name].dtype, (item.key, name)
                assert np.array_equal(a[name], b[name], equal_nan=a[name].dtype.kind == "f")
