"""Argoverse 2 static map (``log_map_archive_<id>.json``) → :class:`VectorMap`.

The Argoverse 2 motion-forecasting release ships one local map per scenario (the "log map
archive"): JSON with three dicts keyed by element id,

* ``lane_segments``: ``id``, ``lane_type`` (``VEHICLE`` / ``BIKE`` / ``BUS``),
  ``left_lane_boundary`` / ``right_lane_boundary`` (lists of ``{"x", "y", "z"}``, both running in
  the direction of travel), ``left_lane_mark_type`` / ``right_lane_mark_type``
  (``SOLID_WHITE``, ``DASHED_YELLOW``, ``DOUBLE_SOLID_YELLOW``, ``DASH_SOLID_WHITE``, ``NONE``, …),
  ``successors`` / ``predecessors`` (lane ids), ``left_neighbor_id`` / ``right_neighbor_id``
  (lane id or null), ``is_intersection`` and, in newer archives, ``centerline``;
* ``drivable_areas``: ``id``, ``area_boundary`` (a closed ring of points);
* ``pedestrian_crossings``: ``id``, ``edge1``, ``edge2`` (the two long edges of the crossing).

Mapping into the gneva enums (``gneva_data.types``; z is dropped):

| AV2 | polylines (MapElementType) | element geometry for the crop |
|---|---|---|
| lane segment | centreline (``lane_centerline``; ``bike_lane_centerline`` / ``bus_lane_centerline`` for BIKE / BUS lanes), left and right boundary (by mark type, below) | polygon between the boundaries (``is_lane``) |
| drivable area | its boundary ring, closed (``drivable_area_boundary``) | the area polygon |
| pedestrian crossing | ``edge1`` and ``edge2`` (``crosswalk``) | polygon between the edges |

Boundary mark types: ``SOLID_*`` / ``DOUBLE_SOLID_*`` → ``lane_boundary_solid``; ``DASHED_*`` /
``DOUBLE_DASH_*`` / ``DASH_SOLID_*`` / ``SOLID_DASH_*`` → ``lane_boundary_dashed`` (crossable
from one side, as the Lanelet2 reader maps ``dashed_solid``); ``NONE`` / ``UNKNOWN`` →
``lane_boundary_virtual``. Attributes: ``is_intersection`` from the file, ``is_lane`` 1 on the
three polylines of a lane; AV2 has no turn direction or traffic-control tags (0).

The centreline is the file's ``centerline`` when present, else the mid-line of the two
boundaries resampled to the longer boundary's point count (what ``av2``'s
``get_lane_segment_centerline`` infers, to within its interpolation).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import shapely

from gneva_data.errors import MapError
from gneva_data.maps.lanelet2 import between, midline, ring_polygon
from gneva_data.maps.vector_map import VectorMap
from gneva_data.types import MAP_ATTR_NAMES, MapElementType

_A = {n: i for i, n in enumerate(MAP_ATTR_NAMES)}

#: AV2 lane_type → centreline type.
LANE_TYPE_CENTERLINE: dict[str, MapElementType] = {
    "VEHICLE": MapElementType.LANE_CENTERLINE,
    "BIKE": MapElementType.BIKE_LANE_CENTERLINE,
    "BUS": MapElementType.BUS_LANE_CENTERLINE,
}


def boundary_type(mark_type: str) -> MapElementType:
    """:class:`MapElementType` of a lane boundary from its AV2 ``*_lane_mark_type``."""
    m = mark_type.upper()
    if m in ("NONE", "UNKNOWN", ""):
        return MapElementType.LANE_BOUNDARY_VIRTUAL
    if "DASH" in m:
        return MapElementType.LANE_BOUNDARY_DASHED
    if "SOLID" in m:
        return MapElementType.LANE_BOUNDARY_SOLID
    return MapElementType.OTHER


def _points(value: Any, *, path: Path, what: str) -> np.ndarray:
    """A list of ``{"x", "y"[, "z"]}`` → (n, 2) float64."""
    if not isinstance(value, list):
        raise MapError(path, f"{what}: expected a list of points", found=type(value).__name__)
    try:
        xy = np.array([(float(p["x"]), float(p["y"])) for p in value], dtype=np.float64)
    except (KeyError, TypeError, ValueError):
        raise MapError(path, f"{what}: a point without numeric x, y", found=value[:2]) from None
    xy = xy.reshape(-1, 2)
    if not np.isfinite(xy).all():
        raise MapError(path, f"{what}: non-finite coordinate")
    return xy


def _load_archive(path: Path) -> dict[str, Any]:
    """The archive's JSON object (it has a ``lane_segments`` object).

    Raises:
        MapError: unreadable file, malformed JSON, no ``lane_segments`` object.
    """
    try:
        data = json.loads(path.read_bytes())
    except OSError as exc:
        raise MapError(path, f"cannot read map file: {exc.strerror or exc}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise MapError(path, f"malformed JSON: {exc}") from None
    if not isinstance(data, dict) or not isinstance(data.get("lane_segments"), dict):
        raise MapError(path, "no 'lane_segments' object", expected="AV2 log map archive JSON")
    return data


def _sorted_by_id(objects: dict[str, Any]) -> list[Any]:
    """The values of an archive's element dict, sorted by their ``id`` (0 when absent)."""
    return sorted(objects.values(), key=lambda obj: int(obj.get("id", 0)))


#: One polyline before the arrays are built: (xy (n, 2), type, raw id, element index,
#: is_lane, is_intersection).
_Polyline = tuple[np.ndarray, MapElementType, int, int, bool, bool]


class _MapBuilder:
    """Collects the polylines, elements and lane topology of one archive, in reading order."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.polylines: list[_Polyline] = []
        self.elements: list[tuple[int, bool, shapely.Geometry]] = []  # (id, is_lane, geometry)
        self.skipped: list[str] = []
        self.successors: dict[int, list[int]] = {}
        self.predecessors: dict[int, list[int]] = {}
        self.neighbors: dict[int, tuple[int | None, int | None]] = {}
        self._seen: set[int] = set()

    def element_id(self, obj: dict[str, Any], what: str) -> int:
        """The integer ``id`` of an element (unique across the archive)."""
        try:
            i = int(obj["id"])
        except (KeyError, TypeError, ValueError):
            raise MapError(
                self.path, f"{what} without an integer id", found=obj.get("id")
            ) from None
        if i in self._seen:
            raise MapError(self.path, f"duplicate map element id {i}", column="id", found=i)
        self._seen.add(i)
        return i

    def _points(self, value: Any, what: str) -> np.ndarray:
        return _points(value, path=self.path, what=what)

    def _two_lines(
        self, obj: dict[str, Any], kind: str, keys: dict[str, str]
    ) -> tuple[int, str, tuple[np.ndarray, np.ndarray]]:
        """The id, the name (``"{kind} {id}"``) and the two point lists ``keys`` of an element.

        ``keys`` maps the two JSON keys to how errors name them (``"left boundary"``).
        """
        i = self.element_id(obj, kind)
        what = f"{kind} {i}"
        a, b = (self._points(obj.get(key), f"{what} {name}") for key, name in keys.items())
        return i, what, (a, b)

    def _element(self, raw_id: int, is_lane: bool, geom: shapely.Geometry) -> int:
        self.elements.append((raw_id, is_lane, geom))
        return len(self.elements) - 1

    def add_lane(self, ls: dict[str, Any]) -> None:
        """A lane segment: its centreline and two boundaries, its polygon, its topology."""
        lid, what, (left, right) = self._two_lines(
            ls, "lane segment", {"left_lane_boundary": "left boundary",
                                 "right_lane_boundary": "right boundary"},
        )  # fmt: skip
        if len(left) < 2 or len(right) < 2:
            raise MapError(self.path, f"{what}: a boundary has fewer than 2 points")
        lane_type = str(ls.get("lane_type", "")).upper()
        if lane_type not in LANE_TYPE_CENTERLINE:
            raise MapError(
                self.path,
                f"{what}: bad lane_type",
                column="lane_type",
                expected=sorted(LANE_TYPE_CENTERLINE),
                found=ls.get("lane_type"),
            )
        if ls.get("centerline"):
            center = self._points(ls["centerline"], f"{what} centerline")
        else:
            center = midline(left, right)
        geom = ring_polygon(between(left, right))
        if geom is None:
            self.skipped.append(
                f"{self.path}: {what}: the polygon between its boundaries has no area"
            )
            return
        inter = bool(ls.get("is_intersection", False))
        e = self._element(lid, True, geom)
        self.polylines.append((center, LANE_TYPE_CENTERLINE[lane_type], lid, e, True, inter))
        for side, xy in (("left", left), ("right", right)):
            kind = boundary_type(str(ls.get(f"{side}_lane_mark_type", "NONE")))
            self.polylines.append((xy, kind, lid, e, True, inter))
        self.successors[lid] = [int(v) for v in ls.get("successors") or []]
        self.predecessors[lid] = [int(v) for v in ls.get("predecessors") or []]
        ln, rn = ls.get("left_neighbor_id"), ls.get("right_neighbor_id")
        self.neighbors[lid] = (None if ln is None else int(ln), None if rn is None else int(rn))

    def add_crossing(self, pc: dict[str, Any]) -> None:
        """A pedestrian crossing: its two edges and the polygon between them."""
        cid, what, (e1, e2) = self._two_lines(
            pc, "pedestrian crossing", {"edge1": "edge1", "edge2": "edge2"}
        )
        if len(e1) < 2 or len(e2) < 2:
            self.skipped.append(f"{self.path}: {what}: an edge has fewer than 2 points")
            return
        same = np.hypot(*(e1[0] - e2[0])) + np.hypot(*(e1[-1] - e2[-1]))
        flipped = np.hypot(*(e1[0] - e2[-1])) + np.hypot(*(e1[-1] - e2[0]))
        e2o = e2[::-1] if flipped < same else e2
        geom = ring_polygon(between(e1, e2o))
        if geom is None:
            geom = shapely.LineString(e1)
        e = self._element(cid, False, geom)
        self.polylines.append((e1, MapElementType.CROSSWALK, cid, e, False, False))
        self.polylines.append((e2, MapElementType.CROSSWALK, cid, e, False, False))

    def add_area(self, da: dict[str, Any]) -> None:
        """A drivable area: its boundary ring (closed) and the area polygon."""
        did = self.element_id(da, "drivable area")
        ring = self._points(da.get("area_boundary"), f"drivable area {did} boundary")
        geom = ring_polygon(ring)
        if geom is None:
            self.skipped.append(f"{self.path}: drivable area {did}: its boundary has no area")
            return
        closed = ring if np.array_equal(ring[0], ring[-1]) else np.concatenate([ring, ring[:1]])
        e = self._element(did, False, geom)
        self.polylines.append((closed, MapElementType.DRIVABLE_AREA_BOUNDARY, did, e, False, False))

    def build(self, name: str) -> VectorMap:
        """The :class:`VectorMap` of what was added (at least one element)."""
        polylines, elements = self.polylines, self.elements
        if not elements:
            raise MapError(self.path, "no usable lane segment in the map", expected=">= 1", found=0)
        lengths = np.array([len(p[0]) for p in polylines], dtype=np.int64)
        offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
        attrs = np.zeros((len(polylines), len(MAP_ATTR_NAMES)), dtype=np.float32)
        attrs[:, _A["is_lane"]] = [p[4] for p in polylines]
        attrs[:, _A["is_intersection"]] = [p[5] for p in polylines]
        geoms = np.empty(len(elements), dtype=object)
        geoms[:] = [g for _, _, g in elements]
        return VectorMap(
            name=name,
            points_xy=np.concatenate([p[0] for p in polylines]).astype(np.float64),
            offsets=offsets,
            types=np.array([p[1].code for p in polylines], dtype=np.uint8),
            attrs=attrs,
            element_of_polyline=np.array([p[3] for p in polylines], dtype=np.int64),
            polyline_ids=np.array([p[2] for p in polylines], dtype=np.int64),
            element_ids=np.array([e[0] for e in elements], dtype=np.int64),
            element_is_lane=np.array([e[1] for e in elements], dtype=bool),
            element_geoms=geoms,
            skipped=self.skipped,
            lane_successors=self.successors,
            lane_predecessors=self.predecessors,
            lane_neighbors=self.neighbors,
        )


def read_av2_map_json(path: str | Path, *, name: str | None = None) -> VectorMap:
    """Read one AV2 ``log_map_archive_<id>.json`` into a :class:`VectorMap` (city frame, metres).

    Elements in the order lane segments, pedestrian crossings, drivable areas, each sorted by
    id. Lane topology (successors, predecessors, (left, right) neighbours) goes to the
    ``lane_*`` dicts.

    Raises:
        MapError: unreadable / malformed JSON, missing ``lane_segments``, a lane without two
            boundaries of >= 2 points, a bad lane type, duplicate ids.
    """
    path = Path(path)
    data = _load_archive(path)
    if name is None:
        name = path.stem.removeprefix("log_map_archive_")
    builder = _MapBuilder(path)
    for ls in _sorted_by_id(data["lane_segments"]):
        builder.add_lane(ls)
    for pc in _sorted_by_id(data.get("pedestrian_crossings") or {}):
        builder.add_crossing(pc)
    for da in _sorted_by_id(data.get("drivable_areas") or {}):
        builder.add_area(da)
    return builder.build(name)
