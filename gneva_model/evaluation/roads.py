"""The drivable road of a sample's map crop, rebuilt from a batch (docs/design.md "Density metrics").

The road (:func:`road_regions`) is rebuilt from the batch's map polylines: the lane polygons
where the map has them (a lane centreline followed by its left and right borders, all with
``is_lane`` = 1: Lanelet2 lanelets and AV2 lane segments; the polygon between the borders, as
the map readers build it), a centreline with ``is_lane`` but no borders (Argoverse 1) buffered
by half the Argoverse lane width (its own lane polygon), and any other lane centreline buffered
by :data:`CENTERLINE_ROAD_DISTANCE_M`.

The density metrics (:mod:`gneva_model.evaluation.density_metrics`: roadMass, roadGoalsK,
roadGT) and the road prior (:mod:`gneva_model.evaluation.road_prior`) read it; it sits below
both (and below inference, which applies the prior).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

import numpy as np
import shapely

from gneva_data.batch import BatchLike
from gneva_data.maps.argoverse_xml import DEFAULT_LANE_WIDTH_M
from gneva_data.maps.lanelet2 import between, ring_polygon
from gneva_data.types import MAP_ATTR_NAMES, MapElementType
from gneva_model.evaluation.batches import as_numpy as _np

#: Road test for a lane centreline without polygon geometry: within this distance (m).
CENTERLINE_ROAD_DISTANCE_M = 2.0
#: Half-width (m) of a lane given only by its centreline (Argoverse 1's lane polygon).
CENTERLINE_LANE_HALF_WIDTH_M = DEFAULT_LANE_WIDTH_M / 2.0

_IS_LANE = MAP_ATTR_NAMES.index("is_lane")
_CENTERLINE_CODES = frozenset(
    t.code
    for t in (
        MapElementType.LANE_CENTERLINE,
        MapElementType.BIKE_LANE_CENTERLINE,
        MapElementType.BUS_LANE_CENTERLINE,
    )
)


class RoadKind(StrEnum):
    """Where a sample's road region comes from."""

    LANE_POLYGONS = "lane_polygons"
    CENTERLINE_BUFFER = "centerline_buffer"
    NONE = "none"


@dataclass
class RoadRegion:
    """The drivable road of one sample's map crop (target frame).

    Attributes:
        geoms: (G,) shapely polygons whose union is the road.
        kind: LANE_POLYGONS when any lane polygon was found, CENTERLINE_BUFFER when only
            buffered centrelines, NONE when the crop has no lane (the road tests give NaN).
        centerlines: The lane centrelines [(n, 2) in driving order] (for ``options2``).
    """

    geoms: np.ndarray
    kind: RoadKind
    centerlines: list[np.ndarray] = dataclasses.field(default_factory=list)

    def __post_init__(self) -> None:
        self._union: Any = None  # the prepared union of ``geoms``, built on the first test

    def contains(self, xy: np.ndarray) -> np.ndarray:
        """(N,) float64: 1.0 where the points (N, 2) lie on the road, 0.0 off it; NaN: no road.

        A point on a polygon's boundary is on the road ("intersects"). The test runs against
        the prepared union of the polygons (built once per region, on the first call):
        ~5× faster than an STRtree query of point geometries, with the same answers.
        """
        pts = np.asarray(xy, np.float64).reshape(-1, 2)
        if not len(self.geoms):
            return np.full(pts.shape[0], np.nan)
        if self._union is None:
            self._union = shapely.union_all(self.geoms)
            shapely.prepare(self._union)
        out = shapely.intersects_xy(self._union, pts[:, 0], pts[:, 1]).astype(np.float64)
        out[~np.isfinite(pts).all(1)] = np.nan
        return out


def _sample_polylines(
    points: np.ndarray,
    point_valid: np.ndarray,
    types: np.ndarray,
    attrs: np.ndarray,
    mask: np.ndarray,
) -> list[tuple[np.ndarray, int, bool]]:
    """Undo collate's cut: join consecutive pieces of one polyline → [(xy, type code, is_lane)].

    A piece continues the previous one when that one is full (all L points valid), has the
    same type and attributes, and ends at this piece's first point (collate's pieces share
    their end points).
    """
    out: list[tuple[np.ndarray, int, bool]] = []
    prev_attrs: np.ndarray | None = None
    prev_full = False
    for j in np.flatnonzero(mask):
        pts = points[j][point_valid[j]].astype(np.float64)
        if len(pts) == 0:
            prev_full = False
            continue
        t = int(types[j])
        joins = (
            prev_full
            and out
            and out[-1][1] == t
            and prev_attrs is not None
            and np.array_equal(prev_attrs, attrs[j])
            and np.array_equal(out[-1][0][-1], pts[0])
        )
        if joins:
            out[-1] = (np.concatenate([out[-1][0], pts[1:]]), t, out[-1][2])
        else:
            out.append((pts, t, bool(attrs[j, _IS_LANE] > 0.5)))
        prev_attrs = attrs[j]
        prev_full = bool(point_valid[j].all())
    return out


def road_region(polylines: Sequence[tuple[np.ndarray, int, bool]]) -> RoadRegion:
    """The road of one sample from its polylines [(xy (n, 2), type code, is_lane)] (module doc)."""
    geoms: list[Any] = []
    polygons = 0
    i, n = 0, len(polylines)
    centerlines = [xy for xy, t, _ in polylines if t in _CENTERLINE_CODES and len(xy) >= 2]
    while i < n:
        xy, t, lane = polylines[i]
        if t in _CENTERLINE_CODES:
            borders = polylines[i + 1 : i + 3]
            if (
                lane
                and len(borders) == 2
                and all(b[2] and b[1] not in _CENTERLINE_CODES for b in borders)
            ):
                poly = ring_polygon(between(borders[0][0], borders[1][0]))
                if poly is not None:
                    geoms.append(poly)
                    polygons += 1
                i += 3
                continue
            if len(xy) >= 2:
                width = CENTERLINE_LANE_HALF_WIDTH_M if lane else CENTERLINE_ROAD_DISTANCE_M
                geoms.append(shapely.buffer(shapely.LineString(xy), width))
        i += 1
    kind = (
        RoadKind.LANE_POLYGONS
        if polygons
        else (RoadKind.CENTERLINE_BUFFER if geoms else RoadKind.NONE)
    )
    arr = np.empty(len(geoms), dtype=object)
    for g_i, g in enumerate(geoms):
        arr[g_i] = g
    return RoadRegion(arr, kind, centerlines)


def road_regions(batch: BatchLike) -> list[RoadRegion]:
    """The road region of every sample of a batch (from ``map_*``, target frame)."""
    pts = _np(batch["map_points"])
    valid = _np(batch["map_point_valid"]).astype(bool)
    types = _np(batch["map_type"])
    attrs = _np(batch["map_attrs"])
    mask = _np(batch["map_mask"]).astype(bool)
    return [
        road_region(_sample_polylines(pts[b], valid[b], types[b], attrs[b], mask[b]))
        for b in range(pts.shape[0])
    ]
