"""Lanelet2 reader: projection, osm vs osm_xy, orientation, typing, broken maps."""

from __future__ import annotations

import re
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st
from pyproj import Geod

from gneva_data.errors import MapError
from gneva_data.maps.lanelet2 import (
    _orient,
    project_latlon,
    read_lanelet2_map,
    read_osm_nodes,
    resample_polyline,
    utm_zone_for,
    way_type,
)
from gneva_data.types import MapElementType

SHARED_MAPS = (
    Path(__file__).resolve().parents[3].parent / "shared" / "data" / "interaction" / "maps"
)
MAPS_WITH_BOTH = sorted(
    p.stem for p in SHARED_MAPS.glob("*.osm") if p.with_suffix(".osm_xy").exists()
)


@pytest.fixture(scope="module")
def maps_dir(interaction_root: Path) -> Path:
    return interaction_root / "maps"


@pytest.mark.parametrize("name", [pytest.param(n, id=n) for n in MAPS_WITH_BOTH])
def test_osm_and_osm_xy_give_same_nodes(maps_dir: Path, name: str) -> None:
    a = read_osm_nodes(maps_dir / f"{name}.osm")
    b = read_osm_nodes(maps_dir / f"{name}.osm_xy")
    order_a, order_b = np.argsort(a.ids), np.argsort(b.ids)
    np.testing.assert_array_equal(a.ids[order_a], b.ids[order_b])
    err = np.abs(a.xy[order_a] - b.xy[order_b]).max()
    assert err < 1e-3, f"{name}: max node difference {err} m"


def test_osm_and_osm_xy_give_same_vector_map(maps_dir: Path) -> None:
    a = read_lanelet2_map(maps_dir / "DR_USA_Intersection_EP0.osm")
    b = read_lanelet2_map(maps_dir / "DR_USA_Intersection_EP0.osm_xy")
    np.testing.assert_array_equal(a.offsets, b.offsets)
    np.testing.assert_array_equal(a.types, b.types)
    np.testing.assert_array_equal(a.element_ids, b.element_ids)
    assert np.abs(a.points_xy - b.points_xy).max() < 1e-3


def test_tc_bgr_loads_with_skipped_reasons(maps_dir: Path) -> None:
    vm = read_lanelet2_map(maps_dir / "TC_BGR_Intersection_VA.osm")
    assert vm.element_is_lane.sum() > 10
    lanelet_reasons = [s for s in vm.skipped if s.startswith("lanelet ")]
    assert lanelet_reasons and all("left" in s for s in lanelet_reasons)
    assert any(s.startswith("multipolygon ") for s in vm.skipped)
    print("TC_BGR_Intersection_VA skipped:", *vm.skipped, sep="\n  ")
    geoms = vm.element_geoms[vm.element_is_lane]
    assert all(g.is_valid and g.area > 0 for g in geoms)


def test_mapping_example_with_its_origin(shared_data: Path) -> None:
    path = shared_data / "lanelet2" / "mapping_example.osm"
    origin = (49.0, 8.4)
    assert utm_zone_for(origin) == 32
    vm = read_lanelet2_map(path, origin_latlon=origin)
    extent = vm.points_xy.max(axis=0) - vm.points_xy.min(axis=0)
    assert (extent > 100).all() and (extent < 10_000).all(), extent
    # 8.4 E, 49.0 N is west/south of the map: every point is to the north-east, within ~10 km
    assert (vm.points_xy > -1_000).all() and (vm.points_xy < 10_000).all()
    explicit = read_lanelet2_map(path, origin_latlon=origin, utm_zone=32)
    np.testing.assert_allclose(explicit.points_xy, vm.points_xy)
    assert vm.element_is_lane.sum() > 100


def test_node_at_origin_projects_to_zero(shared_data: Path) -> None:
    path = shared_data / "lanelet2" / "mapping_example.osm"
    raw = read_osm_nodes(path, origin_latlon=(49.0, 8.4))
    # use a node of the file itself as origin: it must land at (0, 0)
    text = path.read_text()
    first = text[text.index("<node") :].split("/>", 1)[0]
    lat = float(first.split("lat='")[1].split("'")[0])
    lon = float(first.split("lon='")[1].split("'")[0])
    nodes = read_osm_nodes(path, origin_latlon=(lat, lon))
    np.testing.assert_allclose(nodes.xy[0], 0.0, atol=1e-6)
    # a different origin only shifts the map (same zone)
    shift = raw.xy - nodes.xy
    assert np.abs(shift - shift[0]).max() < 1e-6


@settings(max_examples=40, deadline=None)
@given(
    lat=st.floats(-0.05, 0.05),
    lon=st.floats(-0.05, 0.05),
    dlat=st.floats(-0.002, 0.002),
    dlon=st.floats(-0.002, 0.002),
)
def test_projected_distance_matches_geodesic(
    lat: float, lon: float, dlat: float, dlon: float
) -> None:
    """UTM distances near the INTERACTION origin equal geodesic ones up to the scale factor."""
    lats, lons = np.array([lat, lat + dlat]), np.array([lon, lon + dlon])
    xy = project_latlon(lats, lons)
    _, _, geodesic = Geod(ellps="WGS84").inv(lons[0], lats[0], lons[1], lats[1])
    planar = float(np.hypot(*(xy[1] - xy[0])))
    if geodesic > 1.0:
        # zone 31 (central meridian 3 E): scale factor 0.9996 * (1 + ~0.0014) at lon 0
        assert 0.999 < planar / geodesic < 1.002
    assert np.allclose(project_latlon(np.zeros(1), np.zeros(1)), 0.0)


#: test id -> (way tags, the MapElementType it is read as)
WAY_TYPES: dict[str, tuple[dict[str, str], str]] = {
    "thin-solid": ({"type": "line_thin", "subtype": "solid"}, "LANE_BOUNDARY_SOLID"),
    "thick-solid-solid": ({"type": "line_thick", "subtype": "solid_solid"}, "LANE_BOUNDARY_SOLID"),
    "dashed": ({"type": "line_thin", "subtype": "dashed"}, "LANE_BOUNDARY_DASHED"),
    "dashed-solid": ({"type": "line_thin", "subtype": "dashed_solid"}, "LANE_BOUNDARY_DASHED"),
    "solid-dashed": ({"type": "line_thin", "subtype": "solid_dashed"}, "LANE_BOUNDARY_DASHED"),
    "virtual": ({"type": "virtual"}, "LANE_BOUNDARY_VIRTUAL"),
    "curb": ({"type": "curbstone", "subtype": "low"}, "CURB"),
    "stop-line": ({"type": "stop_line"}, "STOP_LINE"),
    "pedestrian-marking": ({"type": "pedestrian_marking"}, "CROSSWALK"),
    "zebra": ({"type": "zebra_marking"}, "CROSSWALK"),
    "guard-rail": ({"type": "guard_rail"}, "OTHER"),
    "thin-no-subtype": ({"type": "line_thin"}, "OTHER"),
}


@pytest.mark.parametrize(("tags", "expected"), list(WAY_TYPES.values()), ids=list(WAY_TYPES))
def test_way_type(tags: dict[str, str], expected: str) -> None:
    assert way_type(tags) is MapElementType[expected]


# ------------------------------------------------------------------ synthetic osm_xy maps
def _osm_xy(nodes: dict[int, tuple[float, float]], ways: str, relations: str) -> str:
    body = "".join(f'  <node id="{i}" x="{x}" y="{y}" />\n' for i, (x, y) in nodes.items())
    return f"<osm_xy>\n{body}{ways}{relations}</osm_xy>\n"


def _way(wid: int, refs: list[int], tags: dict[str, str]) -> str:
    nds = "".join(f'<nd ref="{r}" />' for r in refs)
    tg = "".join(f'<tag k="{k}" v="{v}" />' for k, v in tags.items())
    return f'  <way id="{wid}">{nds}{tg}</way>\n'


def _lanelet(rid: int, left: list[int], right: list[int]) -> str:
    members = "".join(f'<member type="way" ref="{w}" role="left" />' for w in left)
    members += "".join(f'<member type="way" ref="{w}" role="right" />' for w in right)
    return f'  <relation id="{rid}">{members}<tag k="type" v="lanelet" /></relation>\n'


# a 20 m x 4 m straight lane along +x: left border y = 4, right border y = 0 (run backwards)
_NODES = {1: (0.0, 4.0), 2: (10.0, 4.0), 3: (20.0, 4.0), 4: (20.0, 0.0), 5: (0.0, 0.0)}
_NODES |= {6: (5.0, -2.0), 7: (5.0, -5.0)}


def _straight_map(tmp_path: Path, right_refs: list[int]) -> Path:
    ways = _way(100, [1, 2, 3], {"type": "line_thin", "subtype": "dashed"})
    ways += _way(101, right_refs, {"type": "curbstone"})
    ways += _way(102, [6, 7], {"type": "stop_line"})
    p = tmp_path / "straight.osm_xy"
    p.write_text(_osm_xy(_NODES, ways, _lanelet(200, [100], [101])))
    return p


@pytest.mark.parametrize(
    "right_refs",
    [pytest.param([5, 4], id="same-direction"), pytest.param([4, 5], id="opposite-direction")],
)
def test_lanelet_polygon_and_centerline(tmp_path: Path, right_refs: list[int]) -> None:
    vm = read_lanelet2_map(_straight_map(tmp_path, right_refs))
    lane = np.flatnonzero(vm.element_is_lane)
    assert lane.tolist() == [0]
    geom = vm.element_geoms[0]
    assert geom.is_valid and geom.area == pytest.approx(80.0)
    center = vm.polyline(0)
    assert vm.types[0] == MapElementType.LANE_CENTERLINE.code
    np.testing.assert_allclose(center[:, 1], 2.0)
    np.testing.assert_allclose(center[[0, -1], 0], [0.0, 20.0])
    right = vm.polyline(2)  # oriented like the left border
    np.testing.assert_allclose(right[0], [0.0, 0.0])
    assert vm.types[1] == MapElementType.LANE_BOUNDARY_DASHED.code
    assert vm.types[2] == MapElementType.CURB.code
    # the stop line is a stand-alone, non-lane element with one polyline
    (stop,) = np.flatnonzero(vm.types == MapElementType.STOP_LINE.code)
    assert not vm.element_is_lane[vm.element_of_polyline[stop]]
    assert vm.polyline_ids[stop] == 102


def test_unoriented_border_gives_bowtie(tmp_path: Path) -> None:
    vm = read_lanelet2_map(_straight_map(tmp_path, [4, 5]), orient_borders=False)
    # the crossed ring, made valid, is two triangles: half of the lane area
    assert vm.element_geoms[0].area == pytest.approx(40.0)


def test_orient_helper() -> None:
    left = np.array([[0.0, 1.0], [10.0, 1.0]])
    right = np.array([[10.0, 0.0], [0.0, 0.0]])
    np.testing.assert_array_equal(_orient(left, right), right[::-1])
    np.testing.assert_array_equal(_orient(left, right[::-1]), right[::-1])


@settings(max_examples=50, deadline=None)
@given(st.lists(st.tuples(st.floats(-100, 100), st.floats(-100, 100)), min_size=2, max_size=10))
def test_resample_keeps_ends_and_spacing(pts: list[tuple[float, float]]) -> None:
    xy = np.array(pts)
    out = resample_polyline(xy, 7)
    assert out.shape == (7, 2)
    length = np.hypot(*np.diff(xy, axis=0).T).sum()
    if length > 1e-6:
        np.testing.assert_allclose(out[[0, -1]], xy[[0, -1]], atol=1e-9)
        # the resampled polyline lies on the original one
        line = shapely.LineString(xy)
        assert max(line.distance(shapely.Point(p)) for p in out) < 1e-6


@pytest.mark.parametrize(
    ("case", "content"),
    [
        pytest.param("two-left", "two_left", id="lanelet-two-left-ways"),
        pytest.param("missing-node", "missing_node", id="way-missing-node"),
        pytest.param("missing-way", "missing_way", id="lanelet-missing-way"),
    ],
)
def test_broken_elements_are_skipped(tmp_path: Path, case: str, content: str) -> None:
    ways = _way(100, [1, 2, 3], {"type": "line_thin", "subtype": "solid"})
    ways += _way(101, [5, 4], {"type": "line_thin", "subtype": "solid"})
    rels = _lanelet(200, [100], [101])
    if content == "two_left":
        rels += _lanelet(201, [100, 101], [101])
    elif content == "missing_node":
        ways += _way(103, [1, 999], {"type": "virtual"})
        rels += _lanelet(201, [103], [101])
    else:
        rels += _lanelet(201, [100], [555])
    p = tmp_path / f"{case}.osm_xy"
    p.write_text(_osm_xy(_NODES, ways, rels))
    vm = read_lanelet2_map(p)
    assert vm.element_ids[vm.element_is_lane].tolist() == [200]
    assert any("201" in s for s in vm.skipped), vm.skipped


#: test id -> (edit of a real map's text, a word the MapError must contain besides the path)
BAD_MAP_EDITS: dict[str, tuple[Callable[[str], str], str]] = {
    "truncated-xml": (lambda text: text[: len(text) // 2], "truncated"),
    "wrong-root": (lambda text: "<?xml version='1.0'?><gpx></gpx>", "Lanelet2"),
    "node-without-lat": (lambda text: text.replace('lat="', 'latitude="', 1), "lacks"),
    "node-non-numeric": (lambda text: text.replace('lon="', 'lon="abc', 1), "non-numeric"),
    # ways kept, every lanelet relation gone: only stand-alone ways would be left
    "no-lanelets": (
        lambda text: re.sub(r"<relation .*?</relation>", "", text, flags=re.S),
        "no usable lanelet",
    ),
    # lanelets whose borders are all missing: every lanelet is skipped
    "no-usable-lanelet": (
        lambda text: re.sub(r'role="(left|right)"', 'role="border"', text),
        "no usable lanelet",
    ),
}


@pytest.mark.parametrize(
    ("edit", "expected_word"), list(BAD_MAP_EDITS.values()), ids=list(BAD_MAP_EDITS)
)
def test_bad_map_files_raise_map_error(
    maps_dir: Path, tmp_path: Path, edit: Callable[[str], str], expected_word: str
) -> None:
    p = tmp_path / "bad.osm"
    p.write_text(edit((maps_dir / "DR_USA_Intersection_EP0.osm").read_text()))
    with pytest.raises(MapError) as err:
        read_lanelet2_map(p)
    assert str(p) in str(err.value) and expected_word in str(err.value)
