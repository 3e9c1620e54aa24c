"""Argoverse 1 adapter: the 49 real scenarios with both city maps, layouts, bad input."""

from __future__ import annotations

import csv
import itertools
import math
import pickle
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from gneva_data.errors import GnevaError, InputError, MapError, SchemaError
from gneva_data.maps.vector_map import alignment_report
from gneva_data.sample import FrameTransform
from gneva_data.scenario import Scenario, build_samples, complete_kinematics
from gneva_data.sources import get_adapter
from gneva_data.sources.argoverse1 import Argoverse1Adapter, read_forecasting_csv
from gneva_data.sources.base import InputItem, Rejected
from gneva_data.types import AgentType, ScenarioLabel

CITIES = ("PIT", "MIA")
RADII_M = (0.0, 5.0, 10.0, 20.0, 50.0)


# ------------------------------------------------------------------ fixtures
@pytest.fixture(scope="module")
def sample_root(argoverse1_root: Path) -> Path:
    root = argoverse1_root / "forecasting_sample"
    if not (root / "data").is_dir():
        pytest.skip(f"Argoverse forecasting sample not found in {root}")
    return root


@pytest.fixture(scope="module")
def adapter(sample_root: Path) -> Argoverse1Adapter:
    ad = Argoverse1Adapter(sample_root)
    for c in CITIES:
        ad.map_index(c)
    return ad


@pytest.fixture(scope="module")
def scenarios(adapter: Argoverse1Adapter) -> list[Scenario]:
    out: list[Scenario] = []
    for item in adapter.discover(("train",)):
        for sc in adapter.read(item):
            assert isinstance(sc, Scenario), sc
            out.append(sc)
    return out


def _raw_rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


# ------------------------------------------------------------------ the 49 real scenarios
def test_discover_flat_sample_folder(adapter: Argoverse1Adapter, sample_root: Path) -> None:
    items = adapter.discover(("train", "val", "test"))
    files = sorted((sample_root / "data").glob("*.csv"))
    assert len(items) == len(files) == 49
    assert [it.key for it in items] == sorted(f"data/{f.name}" for f in files)
    assert {it.split for it in items} == {"train"}
    assert all(it.path.is_file() for it in items)
    # the flat folder belongs to the default split only
    with pytest.raises(InputError, match="no Argoverse 1 CSV"):
        adapter.discover(("val",))


def test_all_scenarios_match_raw_rows(scenarios: list[Scenario], sample_root: Path) -> None:
    """Every CSV row lands in the (A, S) arrays, checked against the csv module's reading."""
    assert len(scenarios) == 49
    for sc in scenarios:
        rows = _raw_rows(sample_root / "data" / f"{sc.scenario_id}.csv")
        ts = sorted({float(r["TIMESTAMP"]) for r in rows})
        assert sc.num_steps == 50 and sc.history_steps == 20 and sc.future_steps == 30
        np.testing.assert_array_equal(sc.timestamps_s, ts)
        assert int(sc.valid.sum()) == len(rows)
        row_of = {t: i for i, t in enumerate(sc.track_ids.tolist())}
        step_of = {t: i for i, t in enumerate(ts)}
        for r in rows[:: max(1, len(rows) // 40)]:
            a, s = row_of[r["TRACK_ID"]], step_of[float(r["TIMESTAMP"])]
            assert sc.valid[a, s]
            assert sc.xy[a, s].tolist() == [float(r["X"]), float(r["Y"])]
        agent = {r["TRACK_ID"] for r in rows if r["OBJECT_TYPE"] == "AGENT"}
        assert sc.track_ids[sc.target_rows].tolist() == sorted(agent)
        assert sc.location == rows[0]["CITY_NAME"]
        assert sc.scenario_label == ScenarioLabel.URBAN
        assert (sc.agent_type == AgentType.VEHICLE.code).all()
        assert np.isnan(sc.vel).all() and np.isnan(sc.heading).all() and np.isnan(sc.size).all()
        assert sc.dataset == "argoverse1" and sc.split == "train"
    assert {sc.location for sc in scenarios} == set(CITIES)


@pytest.mark.parametrize("stem", [pytest.param(s, id=f"{s}.csv") for s in ("7", "10")])
def test_irregular_time_steps(stem: str, sample_root: Path) -> None:
    """Files with irregular step lengths still give 50 steps ordered by time."""
    sc = read_forecasting_csv(sample_root / "data" / f"{stem}.csv", split="train")
    dt = np.diff(sc.timestamps_s)
    assert sc.num_steps == 50
    assert (dt > 0).all()
    assert dt.max() / dt.min() > 1.5  # really irregular
    complete_kinematics(sc)
    assert np.isfinite(sc.vel).all()


def test_samples_with_own_city_map(
    adapter: Argoverse1Adapter, scenarios: list[Scenario], sample_root: Path
) -> None:
    for sc in scenarios:
        index = adapter.map_index(sc.location)
        (s,) = build_samples(sc, index, 50.0)
        s.validate()
        assert s.location == sc.location
        assert s.sample_id == f"argoverse1/train/{sc.location}/{sc.scenario_id}/{sc.track_ids[0]}"
        assert s.history_steps == 20 and s.future_steps == 30
        assert s.num_polylines > 0
        # the kept map ids are lanes of the scenario's own city
        assert np.isin(s.map_element_id, index.map.element_ids).all()
        # AGENT heading at H is +x; the last history step's motion points along +x
        assert s.agent_heading[0, -1] == pytest.approx(0.0, abs=1e-6)
        step = s.agent_xy[0, -1] - s.agent_xy[0, -2]
        dt = sc.timestamps_s[19] - sc.timestamps_s[18]
        if np.hypot(*step) / dt > 0.5:
            assert step[0] > 0
            assert abs(math.atan2(step[1], step[0])) < 1e-3
        disp = s.agent_xy[0, -1] - s.agent_xy[0, -6]
        if np.hypot(*disp) > 2.0:
            assert disp[0] > 0 and abs(math.atan2(disp[1], disp[0])) < 0.35
        # the frame maps the sample back onto the raw AGENT positions
        tf = s.transform
        world = tf.points_to_world(s.agent_xy[0].astype(np.float64))
        np.testing.assert_allclose(world, sc.xy[0, :20], atol=1e-3)
        fut = tf.points_to_world(s.target_future_xy.astype(np.float64))  # type: ignore[union-attr]
        np.testing.assert_allclose(fut, sc.xy[0, 20:], atol=1e-3)


def test_frame_round_trip_on_real_points(scenarios: list[Scenario]) -> None:
    for sc in scenarios:
        complete_kinematics(sc)
        tf = FrameTransform(sc.xy[0, 19].copy(), float(sc.heading[0, 19]))
        pts = sc.xy[sc.valid]
        back = tf.points_to_world(tf.points_to_target(pts))
        assert np.abs(back - pts).max() < 1e-6


@settings(max_examples=200, deadline=None)
@given(
    ox=st.floats(-5e3, 5e3),
    oy=st.floats(-5e3, 5e3),
    heading=st.floats(-10.0, 10.0),
    pts=st.lists(st.tuples(st.floats(-5e3, 5e3), st.floats(-5e3, 5e3)), min_size=1, max_size=20),
)
def test_frame_round_trip_property(ox: float, oy: float, heading: float, pts: list) -> None:
    tf = FrameTransform(np.array([ox, oy]), heading)
    xy = np.array(pts, dtype=np.float64)
    local = tf.points_to_target(xy)
    assert np.abs(tf.points_to_world(local) - xy).max() < 1e-6
    # distances are preserved and the origin maps to 0
    np.testing.assert_allclose(
        np.hypot(*local.T), np.hypot(xy[:, 0] - ox, xy[:, 1] - oy), atol=1e-6
    )
    assert np.abs(tf.points_to_target(np.array([ox, oy]))).max() < 1e-9


def test_crop_radii_nested(adapter: Argoverse1Adapter, scenarios: list[Scenario]) -> None:
    for sc in scenarios:
        index = adapter.map_index(sc.location)
        ids = [set(build_samples(sc, index, r)[0].map_element_id.tolist()) for r in RADII_M]
        assert ids[0] == set()
        for small, big in itertools.pairwise(ids):
            assert small <= big
        assert len(ids[-1]) > len(ids[1]) > 0  # the AGENT is on a lane


def test_crop_matches_brute_force(adapter: Argoverse1Adapter, scenarios: list[Scenario]) -> None:
    """Lanes kept at r = 20 m are exactly those whose polygon meets the disc (no index)."""
    for sc in scenarios[::5]:
        index = adapter.map_index(sc.location)
        (s,) = build_samples(sc, index, 20.0)
        disc = shapely.Point(*s.origin_xy).buffer(20.0, quad_segs=64)
        hit = shapely.intersects(index.map.element_geoms, disc)
        expected = set(index.map.element_ids[hit].tolist())
        got = set(s.map_element_id.tolist())
        # polygonal disc approximations differ by < 2 cm at the rim; allow those lanes only
        for lane in got ^ expected:
            k = int(np.flatnonzero(index.map.element_ids == lane)[0])
            d = shapely.distance(index.map.element_geoms[k], shapely.Point(*s.origin_xy))
            assert abs(d - 20.0) < 0.05


def test_alignment_own_city_vs_other(
    adapter: Argoverse1Adapter, scenarios: list[Scenario], capsys: pytest.CaptureFixture[str]
) -> None:
    for city in CITIES:
        other = "MIA" if city == "PIT" else "PIT"
        pts = np.concatenate([sc.xy[0][sc.valid[0]] for sc in scenarios if sc.location == city])
        own = alignment_report(adapter.map_index(city), pts)
        wrong = alignment_report(adapter.map_index(other), pts)
        with capsys.disabled():
            print(
                f"\nalignment AGENT {city}: own map within 1 m {own.share_within_1m:.3f} "
                f"(inside {own.share_inside:.3f}); {other} map within 1 m "
                f"{wrong.share_within_1m:.3f} (median distance {wrong.median_distance_m:.0f} m)"
            )
        assert own.share_within_1m >= 0.95 and own.ok()
        assert wrong.share_within_1m <= own.share_within_1m - 0.5
        assert not wrong.ok()


def test_map_index_cached_and_pickle(adapter: Argoverse1Adapter, sample_root: Path) -> None:
    assert adapter.map_index("PIT") is adapter.map_index("PIT")
    assert adapter.map_dir == sample_root.parent / "map_files"
    clone = pickle.loads(pickle.dumps(adapter))
    assert clone._indexes == {}
    assert clone.raw_root == adapter.raw_root
    with pytest.raises(MapError, match="no vector map for city 'XYZ'"):
        adapter.map_index("XYZ")


def test_get_adapter_registry(sample_root: Path) -> None:
    ad = get_adapter("argoverse", sample_root, lane_width_m=3.0)
    assert isinstance(ad, Argoverse1Adapter)
    assert ad.lane_width_m == 3.0 and ad.history_steps == 20 and ad.future_steps == 30


# ------------------------------------------------------------------ layouts
def _split_tree(tmp_path: Path, sample_root: Path) -> Path:
    root = tmp_path / "argoverse1"
    src = sorted((sample_root / "data").glob("*.csv"))
    for split, files in (("train", src[:3]), ("val", src[3:5])):
        (root / split / "data").mkdir(parents=True)
        for f in files:
            shutil.copy(f, root / split / "data" / f.name)
    (root / "test_obs" / "data").mkdir(parents=True)
    _write_first_steps(src[5], root / "test_obs" / "data" / src[5].name, 20)
    (root / "map_files").symlink_to(sample_root.parent / "map_files")
    return root


def _write_first_steps(src: Path, dst: Path, steps: int) -> None:
    rows = _raw_rows(src)
    keep = set(sorted({float(r["TIMESTAMP"]) for r in rows})[:steps])
    with dst.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]), lineterminator="\n")
        w.writeheader()
        w.writerows(r for r in rows if float(r["TIMESTAMP"]) in keep)


def test_split_layout_and_test_split(tmp_path: Path, sample_root: Path) -> None:
    root = _split_tree(tmp_path, sample_root)
    ad = Argoverse1Adapter(root)
    items = ad.discover(("train", "val", "test"))
    assert [it.split for it in items].count("train") == 3
    assert [it.split for it in items].count("val") == 2
    (test_item,) = [it for it in items if it.split == "test"]
    assert test_item.key.startswith("test_obs/data/")
    assert [it.key for it in items] == sorted(it.key for it in items)
    assert ad.map_dir == root / "map_files"
    (sc,) = list(ad.read(test_item))
    assert isinstance(sc, Scenario)
    assert sc.num_steps == 20 and sc.future_steps == 0
    (s,) = build_samples(sc, ad.map_index(sc.location), 10.0)
    s.validate()
    assert not s.has_future and s.timestamps_s.shape == (20,)
    # 50 steps in test_obs is wrong
    train_item = next(it for it in items if it.split == "train")
    shutil.copy(train_item.path, root / "test_obs" / "data" / "999.csv")
    bad = InputItem("test_obs/data/999.csv", root / "test_obs" / "data" / "999.csv", "test")
    with pytest.raises(InputError, match="distinct timestamps") as info:
        list(ad.read(bad))
    assert info.value.expected == 20 and info.value.found == 50


def test_flat_folder_default_split(tmp_path: Path, sample_root: Path) -> None:
    for f in sorted((sample_root / "data").glob("*.csv"))[:2]:
        shutil.copy(f, tmp_path / f.name)
    ad = Argoverse1Adapter(tmp_path, default_split="val", map_dir=sample_root.parent / "map_files")
    items = ad.discover(("val",))
    assert len(items) == 2 and {it.split for it in items} == {"val"}
    assert all("/" not in it.key for it in items)
    assert ad.discover(("train", "val")) == items


def test_discover_errors(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="does not exist"):
        Argoverse1Adapter(tmp_path / "missing").discover(("train",))
    with pytest.raises(InputError, match="unknown split"):
        Argoverse1Adapter(tmp_path).discover(("training",))
    with pytest.raises(InputError, match="no Argoverse 1 CSV"):
        Argoverse1Adapter(tmp_path).discover(("train",))
    with pytest.raises(InputError, match="default_split"):
        Argoverse1Adapter(tmp_path, default_split="dev")
    with pytest.raises(MapError, match="map folder not found"):
        _ = Argoverse1Adapter(tmp_path / "a" / "b" / "c").map_dir


# ------------------------------------------------------------------ bad input
def _lines(src: Path) -> list[str]:
    return src.read_text().splitlines()


def _replace_field(lines: list[str], line_no: int, col: str, value: str) -> list[str]:
    header = lines[0].split(",")
    fields = lines[line_no - 1].split(",")
    fields[header.index(col)] = value
    out = list(lines)
    out[line_no - 1] = ",".join(fields)
    return out


def _drop_column(lines: list[str], col: str) -> list[str]:
    j = lines[0].split(",").index(col)
    return [",".join(f for i, f in enumerate(line.split(",")) if i != j) for line in lines]


def _set_agent_type(lines: list[str], new: str) -> list[str]:
    return [line.replace(",AGENT,", f",{new},") for line in lines]


def _second_agent(lines: list[str]) -> list[str]:
    other = next(line.split(",")[1] for line in lines[1:] if ",OTHERS," in line)
    return [
        line.replace(",OTHERS,", ",AGENT,") if line.split(",")[1] == other else line
        for line in lines
    ]


def _drop_timestamp(lines: list[str]) -> list[str]:
    last_ts = max(line.split(",")[0] for line in lines[1:])
    return [lines[0]] + [line for line in lines[1:] if line.split(",")[0] != last_ts]


def _drop_agent_at_step_20(lines: list[str]) -> list[str]:
    ts = sorted({line.split(",")[0] for line in lines[1:]}, key=float)
    t20 = ts[19]
    return [line for line in lines if not (line.startswith(t20 + ",") and ",AGENT," in line)]


Mutation = Callable[[list[str]], list[str]]

BAD_INPUT = [
    pytest.param(lambda ls: _drop_column(ls, "Y"), SchemaError, "Y", id="missing_column"),
    pytest.param(
        lambda ls: [ls[0].replace(",X,", ",POS_X,"), *ls[1:]], SchemaError, "X", id="renamed_column"
    ),
    pytest.param(lambda ls: ls[1:], SchemaError, None, id="wrong_header"),
    pytest.param(
        lambda ls: [ls[0].replace("TIMESTAMP", "TIME"), *ls[1:]],
        SchemaError,
        "TIMESTAMP",
        id="wrong_header_name",
    ),
    pytest.param(lambda ls: _replace_field(ls, 5, "X", "abc"), SchemaError, "X", id="non_numeric"),
    pytest.param(
        lambda ls: _replace_field(ls, 7, "TIMESTAMP", "12:00"),
        SchemaError,
        "TIMESTAMP",
        id="non_numeric_timestamp",
    ),
    pytest.param(
        lambda ls: _replace_field(ls, 4, "Y", "nan"), InputError, "Y", id="nan_coordinate"
    ),
    pytest.param(lambda ls: _replace_field(ls, 4, "X", ""), SchemaError, "X", id="missing_value"),
    pytest.param(lambda ls: [], SchemaError, None, id="empty_file"),
    pytest.param(lambda ls: ls[:1], SchemaError, None, id="header_only"),
    pytest.param(
        lambda ls: _set_agent_type(ls, "OTHERS"), InputError, "OBJECT_TYPE", id="no_agent"
    ),
    pytest.param(_second_agent, InputError, "OBJECT_TYPE", id="two_agents"),
    pytest.param(
        lambda ls: _set_agent_type(ls, "CAR"), SchemaError, "OBJECT_TYPE", id="unknown_object_type"
    ),
    pytest.param(
        lambda ls: _replace_field(ls, 3, "CITY_NAME", "MIA"),
        InputError,
        "CITY_NAME",
        id="two_cities",
    ),
    pytest.param(_drop_timestamp, InputError, "TIMESTAMP", id="49_timestamps"),
    pytest.param(lambda ls: [*ls, ls[1]], SchemaError, "TIMESTAMP", id="duplicate_row"),
    pytest.param(lambda ls: [*ls[:3], ls[3] + ",1,2", *ls[4:]], SchemaError, None, id="ragged_row"),
]


@pytest.fixture(scope="module")
def pit_csv(sample_root: Path) -> Path:
    """A PIT scenario (1.csv in the sample)."""
    p = sample_root / "data" / "1.csv"
    assert _raw_rows(p)[0]["CITY_NAME"] == "PIT"
    return p


@pytest.mark.parametrize(("mutate", "error", "column"), BAD_INPUT)
def test_bad_input(
    tmp_path: Path, pit_csv: Path, mutate: Mutation, error: type[GnevaError], column: str | None
) -> None:
    lines = mutate(_lines(pit_csv))
    path = tmp_path / "bad.csv"
    path.write_text("\n".join(lines) + ("\n" if lines else ""))
    ad = Argoverse1Adapter(tmp_path, map_dir=pit_csv.parents[2] / "map_files")
    with pytest.raises(error) as info:
        list(ad.read(InputItem("bad.csv", path, "train")))
    assert isinstance(info.value, GnevaError)
    msg = str(info.value)
    assert str(path) in msg
    if column is not None:
        assert isinstance(info.value, InputError)
        assert info.value.column is not None and column in info.value.column
        assert repr(info.value.column) in msg or column in msg


@pytest.mark.parametrize(
    ("line_no", "column", "value"),
    [
        pytest.param(5, "X", "abc", id="x_line5"),
        pytest.param(100, "Y", "1.2.3", id="y_line100"),
        pytest.param(2, "TIMESTAMP", "t0", id="ts_line2"),
    ],
)
def test_bad_value_names_line(
    tmp_path: Path, pit_csv: Path, line_no: int, column: str, value: str
) -> None:
    path = tmp_path / "bad.csv"
    path.write_text("\n".join(_replace_field(_lines(pit_csv), line_no, column, value)) + "\n")
    with pytest.raises(SchemaError) as info:
        read_forecasting_csv(path, split="train")
    assert info.value.line == line_no and info.value.column == column
    assert f"line {line_no}" in str(info.value) and value in str(info.value)


GOOD_VARIANTS = [
    pytest.param(lambda text: text.replace("\n", "\r\n"), id="crlf"),
    pytest.param(
        lambda text: (
            "\n".join(
                line + (",EXTRA" if i == 0 else ",x") for i, line in enumerate(text.splitlines())
            )
            + "\n"
        ),
        id="extra_column_last",
    ),
    pytest.param(
        lambda text: (
            "\n".join(
                ("NOTE," if i == 0 else "7,") + line for i, line in enumerate(text.splitlines())
            )
            + "\n"
        ),
        id="extra_column_first",
    ),
    pytest.param(lambda text: text.rstrip("\n"), id="no_final_newline"),
]


@pytest.mark.parametrize("mutate", GOOD_VARIANTS)
def test_accepted_variants(
    tmp_path: Path, pit_csv: Path, mutate: Callable[[str], str], adapter: Argoverse1Adapter
) -> None:
    path = tmp_path / "1.csv"
    path.write_bytes(mutate(pit_csv.read_text()).encode())
    (sc,) = list(adapter.read(InputItem("1.csv", path, "train")))
    ref = read_forecasting_csv(pit_csv, split="train")
    assert isinstance(sc, Scenario)
    assert sc.location == "PIT"
    np.testing.assert_array_equal(sc.xy, ref.xy)
    np.testing.assert_array_equal(sc.track_ids, ref.track_ids)
    np.testing.assert_array_equal(sc.timestamps_s, ref.timestamps_s)
    build_samples(sc, adapter.map_index("PIT"), 20.0)[0].validate()


def test_agent_missing_at_step_20_is_rejected(
    tmp_path: Path, pit_csv: Path, adapter: Argoverse1Adapter
) -> None:
    path = tmp_path / "1.csv"
    path.write_text("\n".join(_drop_agent_at_step_20(_lines(pit_csv))) + "\n")
    (out,) = list(adapter.read(InputItem("x/1.csv", path, "train")))
    assert isinstance(out, Rejected)
    assert out.key == "x/1.csv#1"
    assert str(path) in out.reason and "not observed" in out.reason


def test_ragged_row_and_wrong_header_messages(tmp_path: Path, pit_csv: Path) -> None:
    lines = _lines(pit_csv)
    ragged = tmp_path / "ragged.csv"
    ragged.write_text("\n".join([*lines[:9], lines[9] + ",1", *lines[10:]]) + "\n")
    with pytest.raises(SchemaError, match="wrong number of fields") as info:
        read_forecasting_csv(ragged, split="train")
    assert info.value.line == 10 and info.value.found == 7
    no_header = tmp_path / "no_header.csv"
    no_header.write_text("\n".join(lines[1:]) + "\n")
    with pytest.raises(SchemaError, match="wrong header") as info:
        read_forecasting_csv(no_header, split="train")
    assert info.value.line == 1


@pytest.mark.parametrize(
    ("folder", "split"),
    [
        pytest.param("forecasting_train_v1.1/data", "train", id="train_v1.1_name"),
        pytest.param("forecasting_val_v1.1", "val", id="val_v1.1_no_data"),
        pytest.param("test/data", "test", id="test_alias"),
        pytest.param("val", "val", id="val_no_data_subfolder"),
    ],
)
def test_split_folder_aliases(tmp_path: Path, pit_csv: Path, folder: str, split: str) -> None:
    (tmp_path / folder).mkdir(parents=True)
    if split == "test":
        _write_first_steps(pit_csv, tmp_path / folder / "1.csv", 20)
    else:
        shutil.copy(pit_csv, tmp_path / folder / "1.csv")
    ad = Argoverse1Adapter(tmp_path, map_dir=pit_csv.parents[2] / "map_files")
    (item,) = ad.discover(("train", "val", "test"))
    assert item.split == split and item.key == f"{folder}/1.csv"
    (sc,) = list(ad.read(item))
    assert isinstance(sc, Scenario) and sc.split == split
