"""A vectorised map in world coordinates, its spatial index, the radius crop and alignment check.

Both map readers (Argoverse vector-map XML, Lanelet2 OSM) produce a :class:`VectorMap`:
polylines in CSR layout, each belonging to a *map element* (an Argoverse lane, a Lanelet2
lanelet, or a stand-alone way such as a stop line). Each element has a geometry used for
the crop: for lanes the lane polygon (Argoverse: centreline buffered by half a lane width;
Lanelet2: the polygon between the oriented left and right borders), for other elements
the polyline itself. :class:`MapIndex` builds one STRtree over those geometries, once.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np
import shapely
from shapely import STRtree

from gneva_data.types import MAP_ATTR_NAMES

#: Crops (by element set) a :class:`MapIndex` keeps.
CROP_CACHE_SIZE = 256


@dataclass
class VectorMap:
    """Polylines of one map in world coordinates.

    Attributes:
        name: Location / city name.
        points_xy: (Npts, 2) float64 world metres.
        offsets: (P + 1,) int64 CSR offsets into ``points_xy``.
        types: (P,) uint8 :class:`~gneva_data.types.MapElementType` codes.
        attrs: (P, len(MAP_ATTR_NAMES)) float32.
        element_of_polyline: (P,) int64 index into the element arrays below.
        polyline_ids: (P,) int64 raw id of the way/lane each polyline comes from.
        element_ids: (E,) int64 raw ids (lane id, lanelet id, way id).
        element_is_lane: (E,) bool: the element is a lane (polygon geometry).
        element_geoms: (E,) object array of shapely geometries (world frame) for the crop.
        skipped: Human-readable reasons for every map element that could not be built.
        lane_successors / lane_predecessors / lane_neighbors: lane id → ids (Argoverse topology;
            empty where the format has none).
    """

    name: str
    points_xy: np.ndarray
    offsets: np.ndarray
    types: np.ndarray
    attrs: np.ndarray
    element_of_polyline: np.ndarray
    polyline_ids: np.ndarray
    element_ids: np.ndarray
    element_is_lane: np.ndarray
    element_geoms: np.ndarray
    skipped: list[str] = field(default_factory=list)
    lane_successors: dict[int, list[int]] = field(default_factory=dict)
    lane_predecessors: dict[int, list[int]] = field(default_factory=dict)
    lane_neighbors: dict[int, tuple[int | None, int | None]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        p = self.offsets.shape[0] - 1
        assert self.types.shape == (p,), (self.types.shape, p)
        assert self.attrs.shape == (p, len(MAP_ATTR_NAMES))
        assert self.element_of_polyline.shape == (p,)
        assert self.polyline_ids.shape == (p,)
        e = self.element_ids.shape[0]
        assert self.element_is_lane.shape == (e,) and self.element_geoms.shape == (e,)

    @property
    def num_polylines(self) -> int:
        """P, the number of polylines."""
        return int(self.offsets.shape[0] - 1)

    @property
    def num_elements(self) -> int:
        """The number of map elements (lanes, lanelets, stand-alone ways)."""
        return int(self.element_ids.shape[0])

    def polyline(self, p: int) -> np.ndarray:
        """Points (n, 2) of polyline ``p``, world frame, metres."""
        return self.points_xy[self.offsets[p] : self.offsets[p + 1]]


@dataclass
class MapCrop:
    """Polylines of a :class:`VectorMap` selected by a crop (world frame)."""

    points_xy: np.ndarray  # (Npts, 2) float64
    offsets: np.ndarray  # (P + 1,) int32
    types: np.ndarray  # (P,) uint8
    attrs: np.ndarray  # (P, k) float32
    polyline_ids: np.ndarray  # (P,) int64


class MapIndex:
    """Spatial index over the elements of one :class:`VectorMap`. Build once per map per process."""

    def __init__(self, vector_map: VectorMap) -> None:
        self.map = vector_map
        self.tree = STRtree(vector_map.element_geoms)
        # polylines of each element, CSR over elements
        order = np.argsort(vector_map.element_of_polyline, kind="stable")
        counts = np.bincount(vector_map.element_of_polyline, minlength=vector_map.num_elements)
        self._poly_by_element = order
        self._elem_offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        lane_geoms = vector_map.element_geoms[vector_map.element_is_lane]
        self.lane_tree = STRtree(lane_geoms) if len(lane_geoms) else None
        # crops by element set (LRU): targets near each other select the same elements
        # (on the real INTERACTION recordings ~85 % of the crops at r = 50 m repeat one of
        # the last CROP_CACHE_SIZE element sets)
        self._crops: OrderedDict[bytes, MapCrop] = OrderedDict()
        # circle vertices around (0, 0) per radius, and element sets of prefetched centres
        self._unit_circles: dict[float, np.ndarray] = {}
        self._prefetched: dict[tuple[bytes, float], np.ndarray] = {}

    @property
    def name(self) -> str:
        """Name of the indexed map."""
        return self.map.name

    def _circles(self, centers_xy: np.ndarray, radius_m: float) -> np.ndarray:
        """The crop discs: ``Point(c).buffer(radius_m, quad_segs=16)`` for every centre (N,).

        Built from the buffer of the origin translated to each centre, which gives the same
        vertices bit for bit (checked in tests) at a fraction of the cost of one buffer each.
        A radius tiny next to the coordinates (below ``1e-6 * (1 + |x|, |y|)``; real crops
        are metres) is buffered per centre, as GEOS collapses such discs to empty ones; a
        disc GEOS cannot build at all (a denormal radius at the origin) is empty too.
        """
        centers = np.asarray(centers_xy, dtype=np.float64).reshape(-1, 2)
        tiny = radius_m < 1e-6 * (1.0 + np.abs(centers).max(axis=1))
        discs = np.empty(centers.shape[0], dtype=object)
        if not tiny.all():
            unit = self._unit_circles.get(radius_m)
            if unit is None:
                ring = shapely.Point(0.0, 0.0).buffer(radius_m, quad_segs=16).exterior.coords
                unit = self._unit_circles[radius_m] = np.asarray(ring, dtype=np.float64)
            discs[~tiny] = shapely.polygons(unit[None] + centers[~tiny, None, :])
        for i in np.flatnonzero(tiny).tolist():
            x, y = centers[i].tolist()
            try:
                discs[i] = shapely.Point(x, y).buffer(radius_m, quad_segs=16)
            except shapely.errors.GEOSException:
                discs[i] = shapely.Polygon()
        return discs

    @staticmethod
    def _center_key(center_xy: np.ndarray, radius_m: float) -> tuple[bytes, float]:
        c = np.asarray(center_xy, dtype=np.float64).reshape(2)
        return c.tobytes(), float(radius_m)

    def elements_within(self, center_xy: np.ndarray, radius_m: float) -> np.ndarray:
        """Sorted element indices whose geometry intersects the disc (center, radius).

        The disc is the 64-gon ``Point(center).buffer(radius_m, quad_segs=16)``.
        """
        if radius_m <= 0:
            return np.zeros(0, dtype=np.int64)
        hit = self._prefetched.get(self._center_key(center_xy, radius_m))
        if hit is not None:
            return hit
        hits = self.tree.query(self._circles(center_xy, radius_m)[0], predicate="intersects")
        return np.sort(hits.astype(np.int64))

    def prefetch(self, centers_xy: np.ndarray, radius_m: float) -> None:
        """Find the elements of many crops in one vectorised query (e.g. all targets of a case).

        Later :meth:`elements_within` / :meth:`crop` calls with exactly one of these centres
        (same float64 values) and radius use the result; any other call computes its own.
        Replaces what an earlier call prefetched. The results are the same either way.
        """
        self._prefetched = {}
        centers = np.asarray(centers_xy, dtype=np.float64).reshape(-1, 2)
        if radius_m <= 0 or centers.shape[0] == 0:
            return
        which, elem = self.tree.query(self._circles(centers, radius_m), predicate="intersects")
        order = np.lexsort((elem, which))
        which, elem = which[order], elem[order].astype(np.int64)
        bounds = np.searchsorted(which, np.arange(centers.shape[0] + 1))
        for i, c in enumerate(centers):
            self._prefetched[self._center_key(c, radius_m)] = elem[bounds[i] : bounds[i + 1]]

    def crop(self, center_xy: np.ndarray, radius_m: float) -> MapCrop:
        """Whole polylines of every element intersecting the disc of ``radius_m`` around ``center_xy``.

        ``radius_m == 0`` gives an empty crop. Polylines keep the map's order. The arrays
        are the caller's own (copies of a cached crop when the element set repeats).
        """
        elems = self.elements_within(center_xy, radius_m)
        key = elems.tobytes()
        hit = self._crops.get(key)
        if hit is None:
            polys, point_idx, offsets = self._selection(elems)
            m = self.map
            hit = MapCrop(
                points_xy=m.points_xy[point_idx],
                offsets=offsets,
                types=m.types[polys],
                attrs=m.attrs[polys],
                polyline_ids=m.polyline_ids[polys],
            )
            self._crops[key] = hit
            if len(self._crops) > CROP_CACHE_SIZE:
                self._crops.popitem(last=False)
        else:
            self._crops.move_to_end(key)
        return MapCrop(
            points_xy=hit.points_xy.copy(),
            offsets=hit.offsets.copy(),
            types=hit.types.copy(),
            attrs=hit.attrs.copy(),
            polyline_ids=hit.polyline_ids.copy(),
        )

    def _selection(self, elems: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(polylines (P,) sorted, point indices (Npts,), offsets (P + 1,) int32) of ``elems``."""
        m = self.map
        if elems.size:
            starts, ends = self._elem_offsets[elems], self._elem_offsets[elems + 1]
            counts = ends - starts
            first = np.repeat(starts - np.concatenate([[0], np.cumsum(counts)[:-1]]), counts)
            polys = np.sort(self._poly_by_element[first + np.arange(int(counts.sum()))])
        else:
            polys = np.zeros(0, dtype=np.int64)
        lengths = (m.offsets[polys + 1] - m.offsets[polys]).astype(np.int64)
        offsets = np.zeros(polys.size + 1, dtype=np.int32)
        np.cumsum(lengths, out=offsets[1:])
        # point indices of the selected polylines, without a Python loop over polylines
        point_idx = np.repeat(m.offsets[polys] - offsets[:-1], lengths) + np.arange(
            offsets[-1], dtype=np.int64
        )
        return polys, point_idx, offsets

    def lane_distance_m(self, xy_world: np.ndarray) -> np.ndarray:
        """(N,) distance of each world point to the nearest lane polygon (0 inside). inf if no lanes."""
        pts = shapely.points(np.asarray(xy_world, dtype=np.float64))
        if self.lane_tree is None:
            return np.full(len(pts), np.inf)
        idx, dist = self.lane_tree.query_nearest(pts, return_distance=True, all_matches=False)
        out = np.full(len(pts), np.inf)
        out[idx[0]] = dist
        return out


@dataclass
class AlignmentReport:
    """Share of target positions on the lanes of a map (see :func:`alignment_report`)."""

    map_name: str
    num_points: int
    share_inside: float
    share_within_1m: float
    median_distance_m: float

    def ok(self, min_share: float = 0.9) -> bool:
        """Whether at least ``min_share`` of the positions lie within the tolerance of a lane."""
        return self.share_within_1m >= min_share


def alignment_report(
    index: MapIndex, xy_world: np.ndarray, tolerance_m: float = 1.0
) -> AlignmentReport:
    """How well positions (N, 2) fit a map: share inside lane polygons and within ``tolerance_m``.

    A scenario read with the wrong map (or a wrong projection) shows a low share.
    """
    xy = np.asarray(xy_world, dtype=np.float64).reshape(-1, 2)
    d = index.lane_distance_m(xy)
    n = len(d)
    return AlignmentReport(
        map_name=index.name,
        num_points=n,
        share_inside=float(np.mean(d <= 0.0)) if n else float("nan"),
        share_within_1m=float(np.mean(d <= tolerance_m)) if n else float("nan"),
        median_distance_m=float(np.median(d)) if n else float("nan"),
    )
