"""Lanelet2 map reader (``.osm`` with lat/lon nodes, INTERACTION ``.osm_xy`` with x/y nodes).

Projection (``.osm``): like Lanelet2's ``UtmProjector`` — project (lon, lat) with the UTM
projection of the map's zone (WGS84) and subtract the projection of the origin::

    x, y = utm(lon, lat) - utm(origin_lon, origin_lat)

INTERACTION maps use origin (lat 0, lon 0), i.e. UTM zone 31 north. For another origin
(e.g. the Lanelet2 example map near 49.0 N, 8.4 E) the zone is taken from the origin's
longitude (``floor((lon + 180) / 6) + 1``; southern hemisphere when the origin's latitude is
negative) unless the caller passes ``utm_zone`` explicitly. All nodes are projected in one
vectorised pyproj call; the ``Transformer`` is built per call (no global cache).

Map elements (see :class:`~gneva_data.maps.vector_map.VectorMap`):

* every lanelet (relation ``type=lanelet`` with exactly one ``left`` and one ``right`` way) is a
  lane element; its geometry is the polygon between the *oriented* borders (the right way is
  reversed when it runs against the left one), repaired with ``shapely.make_valid`` if needed.
  Its polylines are the centreline (both borders resampled to the same number of points by
  arc length and averaged) and the two oriented borders, typed from the way tags. A border
  shared by two lanelets appears once per lanelet (not deduplicated), oriented like that
  lanelet, so every lane element carries its full outline.
* every other way with at least two nodes (stop lines, crosswalks, curbs, guard rails, ...)
  is a stand-alone element (its LineString) with one polyline. ``traffic_sign`` /
  ``traffic_light`` ways (sign positions, not road geometry) are not polylines; their count
  is recorded in ``VectorMap.skipped``.
* a map without a usable lanelet is a :class:`MapError` naming the file (its samples would
  keep only stand-alone ways, and every lane feature would be 0).
* anything unusable (a lanelet without exactly one left/right way, ways with missing nodes,
  broken multipolygons, degenerate polygons) is skipped, with its reason in
  ``VectorMap.skipped``. Multipolygon areas (keep-out, free space) are not turned into
  elements; their ways are stand-alone elements like any other way.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import shapely
from pyproj import Transformer

from gneva_data.errors import MapError
from gneva_data.maps.vector_map import VectorMap
from gneva_data.types import MAP_ATTR_NAMES, MapElementType

_IS_LANE_COL = MAP_ATTR_NAMES.index("is_lane")
_NOT_POLYLINE_TYPES = frozenset({"traffic_sign", "traffic_light"})


@dataclass
class OsmNodes:
    """Node ids and their projected coordinates.

    Attributes:
        ids: (N,) int64 node ids as in the file.
        xy: (N, 2) float64 map-frame metres.
    """

    ids: np.ndarray
    xy: np.ndarray


def utm_zone_for(origin_latlon: tuple[float, float]) -> int:
    """UTM zone of an origin: 31 for (0, 0) (INTERACTION), else from the origin's longitude."""
    lat, lon = origin_latlon
    if lat == 0.0 and lon == 0.0:
        return 31
    return math.floor((lon + 180.0) / 6.0) % 60 + 1


def project_latlon(
    lat: np.ndarray,
    lon: np.ndarray,
    origin_latlon: tuple[float, float] = (0.0, 0.0),
    utm_zone: int | None = None,
) -> np.ndarray:
    """(N,) lat/lon degrees → (N, 2) metres: UTM(lon, lat) minus UTM(origin), one pyproj call."""
    zone = utm_zone if utm_zone is not None else utm_zone_for(origin_latlon)
    south = " +south" if origin_latlon[0] < 0 else ""
    transformer = Transformer.from_crs(
        "EPSG:4326", f"+proj=utm +zone={zone}{south} +datum=WGS84 +units=m", always_xy=True
    )
    lons = np.concatenate([np.asarray(lon, np.float64), [origin_latlon[1]]])
    lats = np.concatenate([np.asarray(lat, np.float64), [origin_latlon[0]]])
    x, y = transformer.transform(lons, lats)
    xy = np.stack([np.asarray(x), np.asarray(y)], axis=1)
    return xy[:-1] - xy[-1]


def _parse(path: Path) -> ET.Element:
    try:
        return ET.parse(path).getroot()
    except ET.ParseError as exc:
        line = exc.position[0] if getattr(exc, "position", None) else None
        raise MapError(path, f"malformed or truncated XML: {exc}", line=line) from None
    except OSError as exc:
        raise MapError(path, f"cannot read map file: {exc}") from None


def _node_arrays(path: Path, root: ET.Element, fmt: str) -> tuple[np.ndarray, np.ndarray]:
    """(N,) ids and (N, 2) raw coordinates (lat, lon for osm; x, y for osm_xy)."""
    keys = ("lat", "lon") if fmt == "osm" else ("x", "y")
    nodes = root.findall("node")
    ids = np.empty(len(nodes), np.int64)
    vals = np.empty((len(nodes), 2), np.float64)
    for i, node in enumerate(nodes):
        a = node.attrib
        try:
            ids[i] = int(a["id"])
            vals[i, 0] = float(a[keys[0]])
            vals[i, 1] = float(a[keys[1]])
        except KeyError as exc:
            raise MapError(
                path,
                f"node {a.get('id', '?')} lacks attribute",
                column=str(exc.args[0]),
                expected=f"attributes id, {keys[0]}, {keys[1]}",
                found=sorted(a),
            ) from None
        except ValueError:
            raise MapError(
                path,
                f"node {a.get('id', '?')} has a non-numeric id or coordinate",
                expected="numbers",
                found={k: a.get(k) for k in ("id", *keys)},
            ) from None
    if not np.isfinite(vals).all():
        bad = ids[~np.isfinite(vals).all(axis=1)][:5].tolist()
        raise MapError(path, f"nodes with non-finite coordinates: {bad}")
    return ids, vals


def _detect_format(path: Path, root: ET.Element, map_format: str) -> str:
    if map_format not in ("auto", "osm", "osm_xy"):
        raise MapError(path, "unknown map format", expected="auto, osm or osm_xy", found=map_format)
    if root.tag not in ("osm", "osm_xy"):
        raise MapError(
            path, "not a Lanelet2 map", expected="root <osm> or <osm_xy>", found=root.tag
        )
    if map_format != "auto":
        return map_format
    if root.tag == "osm_xy":
        return "osm_xy"
    first = root.find("node")
    if first is not None and "x" in first.attrib and "lat" not in first.attrib:
        return "osm_xy"
    return "osm"


def read_osm_nodes(
    path: str | Path,
    *,
    origin_latlon: tuple[float, float] = (0.0, 0.0),
    utm_zone: int | None = None,
    map_format: str = "auto",
) -> OsmNodes:
    """Node ids and map-frame coordinates of a ``.osm`` / ``.osm_xy`` file (see module doc)."""
    path = Path(path)
    root = _parse(path)
    fmt = _detect_format(path, root, map_format)
    return _nodes(path, root, fmt, origin_latlon, utm_zone)


def _nodes(
    path: Path,
    root: ET.Element,
    fmt: str,
    origin_latlon: tuple[float, float],
    utm_zone: int | None,
) -> OsmNodes:
    ids, vals = _node_arrays(path, root, fmt)
    if fmt == "osm":
        xy = project_latlon(vals[:, 0], vals[:, 1], origin_latlon, utm_zone)
    else:
        xy = vals
    return OsmNodes(ids=ids, xy=xy)


def way_type(tags: dict[str, str]) -> MapElementType:
    """:class:`MapElementType` of a way from its ``type`` / ``subtype`` tags."""
    kind, sub = tags.get("type", ""), tags.get("subtype", "")
    if kind in ("line_thin", "line_thick"):
        if sub in ("solid", "solid_solid"):
            return MapElementType.LANE_BOUNDARY_SOLID
        if sub in ("dashed", "dashed_solid", "solid_dashed"):
            return MapElementType.LANE_BOUNDARY_DASHED
        return MapElementType.OTHER
    return {
        "virtual": MapElementType.LANE_BOUNDARY_VIRTUAL,
        "curbstone": MapElementType.CURB,
        "stop_line": MapElementType.STOP_LINE,
        "pedestrian_marking": MapElementType.CROSSWALK,
        "zebra_marking": MapElementType.CROSSWALK,
    }.get(kind, MapElementType.OTHER)


def _orient(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """The right border (n, 2) reversed if it runs against the left one."""
    same = np.hypot(*(left[0] - right[0])) + np.hypot(*(left[-1] - right[-1]))
    flipped = np.hypot(*(left[0] - right[-1])) + np.hypot(*(left[-1] - right[0]))
    return right[::-1].copy() if flipped < same else right


def resample_polyline(xy: np.ndarray, n: int) -> np.ndarray:
    """(m, 2) polyline → (n, 2) points equally spaced by arc length (ends kept)."""
    seg = np.hypot(*np.diff(xy, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 0:
        return np.repeat(xy[:1], n, axis=0)
    t = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(t, s, xy[:, 0]), np.interp(t, s, xy[:, 1])], axis=1)


def midline(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """Mid-line of two boundaries running the same way, resampled to max(len) points."""
    n = max(len(left), len(right), 2)
    return 0.5 * (resample_polyline(left, n) + resample_polyline(right, n))


def between(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """The closed ring (n + m, 2) between two polylines running the same way."""
    return np.concatenate([left, right[::-1]])


def ring_polygon(ring: np.ndarray) -> shapely.Geometry | None:
    """Polygon of a ring (n, 2), made valid; None when it has no area."""
    if len(ring) < 3:
        return None
    poly = shapely.Polygon(ring)
    if not poly.is_valid:
        parts = shapely.get_parts(shapely.make_valid(poly))
        polys = [p for p in parts if p.geom_type in ("Polygon", "MultiPolygon") and p.area > 0]
        if not polys:
            return None
        poly = shapely.union_all(polys)
    if poly.is_empty or poly.area <= 0:
        return None
    return poly


def read_lanelet2_map(
    path: str | Path,
    *,
    name: str | None = None,
    origin_latlon: tuple[float, float] = (0.0, 0.0),
    utm_zone: int | None = None,
    map_format: str = "auto",
    orient_borders: bool = True,
) -> VectorMap:
    """Read a Lanelet2 ``.osm`` / ``.osm_xy`` map into a :class:`VectorMap` (see module doc).

    Args:
        path: The map file.
        name: Map name (default: the file stem).
        origin_latlon: Projection origin (lat, lon) in degrees, ``.osm`` only.
        utm_zone: UTM zone; default from the origin (31 for (0, 0)).
        map_format: ``auto`` (from the root tag / node attributes), ``osm`` or ``osm_xy``.
        orient_borders: Orient right borders against left ones (only switched off in tests
            to show why it is needed).

    Raises:
        MapError: the file is not readable XML, not a Lanelet2 map, has bad nodes, or has no
            usable lanelet (stand-alone ways alone are no road map).
    """
    path = Path(path)
    root = _parse(path)
    fmt = _detect_format(path, root, map_format)
    nodes = _nodes(path, root, fmt, origin_latlon, utm_zone)
    skipped: list[str] = []
    ways = _ways(root, nodes, skipped)
    out = _Collected()
    for rel in root.iter("relation"):
        _add_relation(rel, ways, out, skipped, orient_borders)
    if not out.used_ways:  # only stand-alone ways: no lane would be a lane, the map is not usable
        raise _no_lanelet_error(path, root, len(ways), skipped)
    _add_stand_alone_ways(ways, out, skipped)
    return _assemble(name or path.stem, out.elements, out.polylines, out.poly_elem, skipped)


#: A way of the map: its points (n, 2) in metres and its tags.
_Way = tuple[np.ndarray, dict[str, str]]


def _tags(element: ET.Element) -> dict[str, str]:
    """The ``<tag k= v=>`` children of a way or relation."""
    return {t.get("k", ""): t.get("v", "") for t in element.iter("tag")}


def _ways(root: ET.Element, nodes: OsmNodes, skipped: list[str]) -> dict[int, _Way]:
    """Every way whose nodes all exist, by id (the others are listed in ``skipped``)."""
    node_index = {int(i): k for k, i in enumerate(nodes.ids.tolist())}
    ways: dict[int, _Way] = {}
    for way in root.iter("way"):
        wid = int(way.get("id", "0"))
        refs = [int(nd.get("ref", "0")) for nd in way.iter("nd")]
        missing = [r for r in refs if r not in node_index]
        if missing:
            skipped.append(f"way {wid}: references missing nodes {missing[:5]}")
            continue
        ways[wid] = (nodes.xy[[node_index[r] for r in refs]], _tags(way))
    return ways


@dataclass
class _Collected:
    """The elements and polylines read so far, in map order.

    Attributes:
        elements: ``(id, is_lane, geometry)`` of every element.
        polylines: ``(xy, type, id, is_lane)`` of every polyline.
        poly_elem: The element index of every polyline.
        used_ways: Ways that are the border of a lanelet.
    """

    elements: list[tuple[int, bool, shapely.Geometry]] = field(default_factory=list)
    polylines: list[tuple[np.ndarray, MapElementType, int, bool]] = field(default_factory=list)
    poly_elem: list[int] = field(default_factory=list)
    used_ways: set[int] = field(default_factory=set)

    def add_polyline(self, xy: np.ndarray, kind: MapElementType, pid: int, is_lane: bool) -> None:
        """A polyline of the element added last."""
        self.polylines.append((xy, kind, pid, is_lane))
        self.poly_elem.append(len(self.elements) - 1)


def _broken_multipolygon(rid: int, members: list[ET.Element], ways: dict[int, _Way]) -> str | None:
    """Why a multipolygon relation is broken (a member not an outer / inner way), or None."""
    bad = [
        m.get("ref")
        for m in members
        if m.get("type") != "way"
        or m.get("role") not in ("outer", "inner")
        or int(m.get("ref", "0")) not in ways
    ]
    if bad:
        return f"multipolygon {rid}: broken members {bad[:5]} (missing way or role)"
    return None


def _lanelet_borders(
    rid: int, members: list[ET.Element], ways: dict[int, _Way]
) -> tuple[int, int] | str:
    """The (left, right) border way ids of a lanelet relation, or why it is not usable."""
    lefts = [int(m.get("ref", "0")) for m in members if m.get("role") == "left"]
    rights = [int(m.get("ref", "0")) for m in members if m.get("role") == "right"]
    if len(lefts) != 1 or len(rights) != 1:
        return (
            f"lanelet {rid}: expected exactly one left and one right way, "
            f"found {len(lefts)} left, {len(rights)} right"
        )
    lw, rw = lefts[0], rights[0]
    absent = [w for w in (lw, rw) if w not in ways]
    if absent:
        return f"lanelet {rid}: border ways {absent} missing or unusable"
    if len(ways[lw][0]) < 2 or len(ways[rw][0]) < 2:
        return f"lanelet {rid}: a border way has fewer than 2 nodes"
    return lw, rw


def _add_relation(
    rel: ET.Element,
    ways: dict[int, _Way],
    out: _Collected,
    skipped: list[str],
    orient_borders: bool,
) -> None:
    """A lanelet relation as a lane (centreline and two borders); others are checked only."""
    rid = int(rel.get("id", "0"))
    tags = _tags(rel)
    members = rel.findall("member")
    if tags.get("type") == "multipolygon":
        problem = _broken_multipolygon(rid, members, ways)
        if problem is not None:
            skipped.append(problem)
        return
    if tags.get("type") != "lanelet":
        return
    borders = _lanelet_borders(rid, members, ways)
    if isinstance(borders, str):
        skipped.append(borders)
        return
    lw, rw = borders
    left, right = ways[lw][0], ways[rw][0]
    if orient_borders:
        right = _orient(left, right)
    geom = ring_polygon(between(left, right))
    if geom is None:
        skipped.append(f"lanelet {rid}: the polygon between its borders has no area")
        return
    out.elements.append((rid, True, geom))
    out.add_polyline(midline(left, right), MapElementType.LANE_CENTERLINE, rid, True)
    out.add_polyline(left, way_type(ways[lw][1]), lw, True)
    out.add_polyline(right, way_type(ways[rw][1]), rw, True)
    out.used_ways.update((lw, rw))


def _no_lanelet_error(path: Path, root: ET.Element, n_ways: int, skipped: list[str]) -> MapError:
    """The error of a map without a usable lanelet (how many ways and lanelets it has, why)."""
    n_lanelets = sum(
        1
        for rel in root.iter("relation")
        for t in rel.iter("tag")
        if t.get("k") == "type" and t.get("v") == "lanelet"
    )
    why = next((r for r in skipped if r.startswith("lanelet ")), None)
    return MapError(
        path,
        "no usable lanelet: a Lanelet2 map needs relations type=lanelet with a left and a "
        f"right way ({n_ways} ways, {n_lanelets} lanelet relation(s)"
        + (f", e.g. {why}" if why else "")
        + ")",
    )


def _add_stand_alone_ways(ways: dict[int, _Way], out: _Collected, skipped: list[str]) -> None:
    """The ways that border no lanelet, as elements of their own (signs and lights left out)."""
    n_signs = 0
    for wid, (xy, wtags) in ways.items():
        if wid in out.used_ways:
            continue
        if wtags.get("type") in _NOT_POLYLINE_TYPES:
            n_signs += 1
            continue
        if len(xy) < 2:
            skipped.append(f"way {wid}: fewer than 2 nodes")
            continue
        out.elements.append((wid, False, shapely.LineString(xy)))
        out.add_polyline(xy, way_type(wtags), wid, False)
    if n_signs:
        skipped.append(f"{n_signs} traffic_sign/traffic_light ways: not road geometry, not used")


def _assemble(
    name: str,
    elements: list[tuple[int, bool, shapely.Geometry]],
    polylines: list[tuple[np.ndarray, MapElementType, int, bool]],
    poly_elem: list[int],
    skipped: list[str],
) -> VectorMap:
    lengths = np.array([len(p[0]) for p in polylines], np.int64)
    offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
    points = (
        np.concatenate([p[0] for p in polylines]).astype(np.float64)
        if polylines
        else np.zeros((0, 2), np.float64)
    )
    attrs = np.zeros((len(polylines), len(MAP_ATTR_NAMES)), np.float32)
    attrs[:, _IS_LANE_COL] = [float(p[3]) for p in polylines]
    geoms = np.empty(len(elements), dtype=object)
    for i, e in enumerate(elements):
        geoms[i] = e[2]
    return VectorMap(
        name=name,
        points_xy=points,
        offsets=offsets,
        types=np.array([p[1].code for p in polylines], np.uint8),
        attrs=attrs,
        element_of_polyline=np.array(poly_elem, np.int64),
        polyline_ids=np.array([p[2] for p in polylines], np.int64),
        element_ids=np.array([e[0] for e in elements], np.int64),
        element_is_lane=np.array([e[1] for e in elements], bool),
        element_geoms=geoms,
        skipped=skipped,
    )
