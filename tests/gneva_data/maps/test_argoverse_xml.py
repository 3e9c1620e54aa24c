"""Argoverse 1 vector-map XML reader: real city maps, a hand-written map, malformed files."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
import shapely

from gneva_data.errors import GnevaError, MapError
from gneva_data.maps.argoverse_xml import (
    city_of_map_file,
    lane_polygons,
    read_argoverse_vector_map,
)
from gneva_data.maps.vector_map import VectorMap
from gneva_data.types import MAP_ATTR_NAMES, MapElementType
from tests.conftest import require

CITY_FILES = {
    "PIT": "pruned_argoverse_PIT_10314_vector_map.xml",
    "MIA": "pruned_argoverse_MIA_10316_vector_map.xml",
}
ATTR = {n: i for i, n in enumerate(MAP_ATTR_NAMES)}


def _way(lane_id: int, refs: list[int], tags: dict[str, str], after: dict[str, str]) -> str:
    """A ``<way>`` of a vector-map XML: ``tags``, the node refs, then the ``after`` tags."""
    lines = [f'  <way lane_id="{lane_id}">']
    lines += [f'    <tag k="{k}" v="{v}" />' for k, v in tags.items()]
    lines += [f'    <nd ref="{r}" />' for r in refs]
    lines += [f'    <tag k="{k}" v="{v}" />' for k, v in after.items()]
    return "\n".join([*lines, "  </way>\n"])


def _lane_tags(control: str, turn: str, intersection: str, left: str) -> dict[str, str]:
    return {"has_traffic_control": control, "turn_direction": turn,
            "is_intersection": intersection, "l_neighbor_id": left, "r_neighbor_id": "None"}  # fmt: skip


_NODES = {
    1: (0.0, 0.0),
    2: (10.0, 0.0),
    3: (20.0, 0.0),
    4: (20.0, 10.0),
    5: (0.0, 3.8),
    6: (10.0, 3.8),
}
#: A hand-written map: lane 100 (straight, 10 m, traffic control) → lane 200 (left turn in an
#: intersection); lane 300 (right turn) to the left of 100.
SMALL_XML = (
    "<ArgoverseVectorMap>\n"
    + "".join(f'  <node id="{i}" x="{x}" y="{y}" />\n' for i, (x, y) in _NODES.items())
    + _way(100, [1, 2], _lane_tags("True", "NONE", "False", "300"), {"successor": "200"})
    + _way(200, [2, 3, 4], _lane_tags("False", "LEFT", "True", "None"), {"predecessor": "100"})
    + _way(300, [5, 6], {"turn_direction": "RIGHT", "r_neighbor_id": "100"}, {})
    + "</ArgoverseVectorMap>\n"
)


@pytest.fixture(scope="module")
def map_dir(argoverse1_root: Path) -> Path:
    return require(argoverse1_root / "map_files", "Argoverse map files")


@pytest.fixture(scope="module")
def city_maps(map_dir: Path) -> dict[str, VectorMap]:
    return {c: read_argoverse_vector_map(map_dir / f) for c, f in CITY_FILES.items()}


def _write(tmp_path: Path, text: str, name: str = "pruned_argoverse_TST_1_vector_map.xml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


# ------------------------------------------------------------------ hand-written map
def test_small_map_content(tmp_path: Path) -> None:
    vm = read_argoverse_vector_map(_write(tmp_path, SMALL_XML), lane_width_m=2.0)
    assert vm.name == "TST"
    assert vm.element_ids.tolist() == [100, 200, 300]
    assert vm.polyline_ids.tolist() == [100, 200, 300]
    assert vm.element_is_lane.all()
    assert (vm.types == MapElementType.LANE_CENTERLINE.code).all()
    np.testing.assert_array_equal(vm.polyline(1), [[10, 0], [20, 0], [20, 10]])
    assert vm.offsets.tolist() == [0, 2, 5, 7]
    a = vm.attrs
    assert a[:, ATTR["is_lane"]].tolist() == [1, 1, 1]
    assert a[:, ATTR["turn_left"]].tolist() == [0, 1, 0]
    assert a[:, ATTR["turn_right"]].tolist() == [0, 0, 1]
    assert a[:, ATTR["is_intersection"]].tolist() == [0, 1, 0]
    assert a[:, ATTR["has_traffic_control"]].tolist() == [1, 0, 0]
    assert vm.lane_successors == {100: [200], 200: [], 300: []}
    assert vm.lane_predecessors == {100: [], 200: [100], 300: []}
    assert vm.lane_neighbors == {100: (300, None), 200: (None, None), 300: (None, 100)}
    # straight 10 m lane, width 2 m, flat caps: a 10 x 2 rectangle
    assert vm.element_geoms[0].area == pytest.approx(20.0, rel=1e-9)
    assert vm.element_geoms[0].bounds == pytest.approx((0.0, -1.0, 10.0, 1.0))


@pytest.mark.parametrize("width", [pytest.param(w, id=f"w{w}") for w in (1.0, 3.8, 6.0)])
def test_lane_width_parameter(tmp_path: Path, width: float) -> None:
    vm = read_argoverse_vector_map(_write(tmp_path, SMALL_XML), lane_width_m=width)
    # lane 300 is straight, 10 m long
    assert vm.element_geoms[2].area == pytest.approx(10.0 * width, rel=1e-9)


def test_lane_polygons_single_point_and_degenerate() -> None:
    pts = np.array([[0.0, 0.0], [5.0, 5.0], [5.0, 5.0], [1.0, 1.0], [2.0, 1.0]])
    offsets = np.array([0, 1, 3, 5])
    geoms = lane_polygons(pts, offsets, 1.0)
    assert len(geoms) == 3
    assert not any(shapely.is_empty(geoms))
    assert geoms[0].contains(shapely.Point(0, 0))
    assert geoms[1].contains(shapely.Point(5, 5))  # zero-length line → disc
    assert geoms[2].area == pytest.approx(2.0)


def test_city_of_map_file() -> None:
    assert city_of_map_file(CITY_FILES["PIT"]) == "PIT"
    assert city_of_map_file("/x/" + CITY_FILES["MIA"]) == "MIA"
    assert city_of_map_file("other.xml") is None


# ------------------------------------------------------------------ malformed files
def _truncate(text: str) -> str:
    return text[: len(text) // 2]


BAD_CASES = [
    pytest.param(_truncate, "truncated", None, id="truncated_xml"),
    pytest.param(
        lambda t: t.replace('<nd ref="3" />', '<nd ref="99" />'),
        "lane 200 references missing node 99",
        None,
        id="missing_node",
    ),
    pytest.param(
        lambda t: t.replace('x="10.0" y="0.0"', 'x="ten" y="0.0"'),
        "non-numeric",
        "x",
        id="non_numeric_node",
    ),
    pytest.param(
        lambda t: t.replace('v="LEFT"', 'v="UP"'), "turn_direction", "turn_direction", id="bad_turn"
    ),
    pytest.param(
        lambda t: t.replace('v="True"', 'v="maybe"'),
        "bad boolean",
        "has_traffic_control",
        id="bad_bool",
    ),
    pytest.param(
        lambda t: t.replace('lane_id="300"', 'lane_id="100"'), "duplicate lane", None, id="dup_lane"
    ),
    pytest.param(
        lambda t: t.replace('<node id="6"', '<node id="5"'), "duplicate node", None, id="dup_node"
    ),
    pytest.param(lambda t: "", "malformed", None, id="empty_file"),
    pytest.param(
        lambda t: re.sub(r"<way.*</way>", "", t, flags=re.S), "no <way", None, id="no_lanes"
    ),
]


@pytest.mark.parametrize(("mutate", "needle", "column"), BAD_CASES)
def test_bad_xml(tmp_path: Path, mutate, needle: str, column: str | None) -> None:
    path = _write(tmp_path, mutate(SMALL_XML))
    with pytest.raises(MapError) as info:
        read_argoverse_vector_map(path)
    msg = str(info.value)
    assert str(path) in msg
    assert needle in msg
    if column is not None:
        assert info.value.column == column
    assert isinstance(info.value, GnevaError)


def test_missing_node_names_lane_node_and_line(tmp_path: Path) -> None:
    text = SMALL_XML.replace('<nd ref="3" />', '<nd ref="12345" />')
    path = _write(tmp_path, text)
    with pytest.raises(MapError) as info:
        read_argoverse_vector_map(path)
    way_line = 1 + text.splitlines().index('  <way lane_id="200">')
    assert info.value.line == way_line
    assert "12345" in str(info.value) and "200" in str(info.value)


def test_truncated_xml_reports_line(tmp_path: Path) -> None:
    lines = SMALL_XML.splitlines(keepends=True)
    path = _write(tmp_path, "".join(lines[:12]))
    with pytest.raises(MapError) as info:
        read_argoverse_vector_map(path)
    assert info.value.line is not None and info.value.line >= 12


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(MapError, match="cannot read"):
        read_argoverse_vector_map(tmp_path / "nope.xml")


# ------------------------------------------------------------------ real city maps
@pytest.mark.parametrize("city", [pytest.param(c, id=c) for c in CITY_FILES])
def test_real_map_counts_match_file_text(
    city: str, city_maps: dict[str, VectorMap], map_dir: Path
) -> None:
    """Counts derived independently from the raw text with regular expressions."""
    text = (map_dir / CITY_FILES[city]).read_text()
    vm = city_maps[city]
    lane_ids = [int(x) for x in re.findall(r'<way lane_id="(\d+)"', text)]
    assert vm.element_ids.tolist() == lane_ids
    assert vm.num_polylines == len(lane_ids)
    assert vm.points_xy.shape[0] == len(re.findall(r"<nd ref=", text))
    assert vm.name == city
    assert not vm.skipped
    n_left = len(re.findall(r'k="turn_direction" v="LEFT"', text))
    n_right = len(re.findall(r'k="turn_direction" v="RIGHT"', text))
    assert vm.attrs[:, ATTR["turn_left"]].sum() == n_left
    assert vm.attrs[:, ATTR["turn_right"]].sum() == n_right
    n_succ = len(re.findall(r'k="successor"', text))
    n_pred = len(re.findall(r'k="predecessor"', text))
    assert sum(len(v) for v in vm.lane_successors.values()) == n_succ
    assert sum(len(v) for v in vm.lane_predecessors.values()) == n_pred


@pytest.mark.parametrize("city", [pytest.param(c, id=c) for c in CITY_FILES])
def test_real_map_first_lane_geometry(
    city: str, city_maps: dict[str, VectorMap], map_dir: Path
) -> None:
    """The first lane's points equal its nodes, read from the text independently."""
    text = (map_dir / CITY_FILES[city]).read_text()
    nodes = {
        int(i): (float(x), float(y))
        for i, x, y in re.findall(r'<node id="(\d+)" x="([^"]+)" y="([^"]+)"', text)
    }
    way = re.search(r"<way .*?</way>", text, flags=re.S)
    assert way is not None
    refs = [int(r) for r in re.findall(r'<nd ref="(\d+)"', way.group(0))]
    vm = city_maps[city]
    np.testing.assert_array_equal(vm.polyline(0), np.array([nodes[r] for r in refs]))


@pytest.mark.parametrize("city", [pytest.param(c, id=c) for c in CITY_FILES])
def test_real_map_polygons_contain_centrelines(city: str, city_maps: dict[str, VectorMap]) -> None:
    vm = city_maps[city]
    geoms = vm.element_geoms
    assert shapely.is_valid(geoms).all()
    assert not shapely.is_empty(geoms).any()
    pts = shapely.points(vm.points_xy)
    owner = np.repeat(np.arange(vm.num_polylines), np.diff(vm.offsets))
    # every centreline point lies in (or on the border of) its own lane polygon
    d = shapely.distance(geoms[owner], pts)
    assert float(d.max()) < 1e-6
    # polygon area ≈ centreline length × lane width (less at the inside of bends)
    seg = np.diff(vm.points_xy, axis=0)
    seg_len = np.hypot(seg[:, 0], seg[:, 1])
    same_lane = owner[1:] == owner[:-1]
    lengths = np.bincount(owner[1:][same_lane], seg_len[same_lane], minlength=vm.num_polylines)
    lengths = lengths[:200]
    areas = shapely.area(geoms[:200])
    ratio = areas / np.maximum(lengths * 3.8, 1e-9)
    assert np.median(ratio) == pytest.approx(1.0, abs=0.05)


@pytest.mark.parametrize("city", [pytest.param(c, id=c) for c in CITY_FILES])
def test_real_map_topology_is_consistent(city: str, city_maps: dict[str, VectorMap]) -> None:
    """Successor lanes start where their predecessor ends (the files infer them from end points)."""
    vm = city_maps[city]
    row = {int(i): k for k, i in enumerate(vm.element_ids)}
    checked = 0
    for lane, succs in vm.lane_successors.items():
        for s in succs:
            if s not in row:
                continue
            end = vm.polyline(row[lane])[-1]
            start = vm.polyline(row[s])[0]
            assert np.hypot(*(end - start)) < 1.0
            checked += 1
    assert checked > 100
