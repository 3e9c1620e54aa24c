"""VectorMap / MapIndex / alignment_report on seeded synthetic maps (brute-force references)."""

from __future__ import annotations

import itertools
from dataclasses import replace

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from gneva_data.maps.vector_map import MapIndex, VectorMap, alignment_report
from gneva_data.types import MAP_ATTR_NAMES, MapElementType


def _random_map(seed: int, n_lanes: int = 60, n_lines: int = 20) -> VectorMap:
    """Random lanes (buffered polylines, 1 or 2 polylines each) and stand-alone line elements."""
    rng = np.random.default_rng(seed)
    pts, offsets, elem_of_poly, poly_ids, geoms, types = [], [0], [], [], [], []
    e = 0
    for k in range(n_lanes + n_lines):
        is_lane = k < n_lanes
        start = rng.uniform(-200, 200, 2)
        steps = rng.normal(0, 3, (int(rng.integers(2, 12)), 2)) + rng.normal(0, 2, 2)
        line = start + np.cumsum(steps, axis=0)
        polys = [line, line + np.array([0.0, 3.0])] if is_lane and rng.random() < 0.5 else [line]
        for p in polys:
            pts.append(p)
            offsets.append(offsets[-1] + len(p))
            elem_of_poly.append(e)
            poly_ids.append(1000 + e)
            types.append(
                MapElementType.LANE_CENTERLINE.code if is_lane else MapElementType.STOP_LINE.code
            )
        g = shapely.LineString(line)
        geoms.append(g.buffer(1.9, cap_style="flat") if is_lane else g)
        e += 1
    p = len(types)
    attrs = np.zeros((p, len(MAP_ATTR_NAMES)), np.float32)
    attrs[:, MAP_ATTR_NAMES.index("is_lane")] = np.array(types) == 0
    lane_mask = np.arange(e) < n_lanes
    return VectorMap(
        name=f"rand{seed}",
        points_xy=np.concatenate(pts),
        offsets=np.array(offsets, np.int64),
        types=np.array(types, np.uint8),
        attrs=attrs,
        element_of_polyline=np.array(elem_of_poly, np.int64),
        polyline_ids=np.array(poly_ids, np.int64),
        element_ids=np.arange(e, dtype=np.int64) + 1000,
        element_is_lane=lane_mask,
        element_geoms=np.array(geoms, dtype=object),
    )


MAPS = {seed: _random_map(seed) for seed in (0, 1, 2)}
INDEXES = {seed: MapIndex(m) for seed, m in MAPS.items()}


def test_vector_map_shapes() -> None:
    m = MAPS[0]
    assert m.num_polylines == len(m.types)
    assert m.num_elements == len(m.element_ids)
    assert m.polyline(0).shape[1] == 2
    with pytest.raises(AssertionError):
        replace(m, name="bad", types=m.types[:-1])  # one type fewer than polylines


@settings(max_examples=80, deadline=None)
@given(
    seed=st.sampled_from(sorted(MAPS)),
    cx=st.floats(-250, 250),
    cy=st.floats(-250, 250),
    radius=st.floats(0.5, 120.0),
)
def test_crop_matches_brute_force(seed: int, cx: float, cy: float, radius: float) -> None:
    m, index = MAPS[seed], INDEXES[seed]
    center = np.array([cx, cy])
    disc = shapely.Point(cx, cy).buffer(radius, quad_segs=16)  # same disc as the index
    hit = np.flatnonzero(shapely.intersects(m.element_geoms, disc))
    np.testing.assert_array_equal(index.elements_within(center, radius), hit)
    crop = index.crop(center, radius)
    polys = np.flatnonzero(np.isin(m.element_of_polyline, hit))  # map order
    np.testing.assert_array_equal(crop.polyline_ids, m.polyline_ids[polys])
    np.testing.assert_array_equal(crop.types, m.types[polys])
    np.testing.assert_array_equal(crop.attrs, m.attrs[polys])
    expected_pts = (
        np.concatenate([m.polyline(int(p)) for p in polys]) if polys.size else np.zeros((0, 2))
    )
    np.testing.assert_array_equal(crop.points_xy, expected_pts)
    assert crop.offsets.dtype == np.int32
    assert crop.offsets[0] == 0 and crop.offsets[-1] == len(crop.points_xy)
    np.testing.assert_array_equal(np.diff(crop.offsets), np.diff(m.offsets)[polys])


@settings(max_examples=40, deadline=None)
@given(
    seed=st.sampled_from(sorted(MAPS)),
    cx=st.floats(-200, 200),
    cy=st.floats(-200, 200),
    radii=st.lists(st.floats(0.0, 150.0), min_size=2, max_size=6),
)
def test_crop_nested_in_radius(seed: int, cx: float, cy: float, radii: list[float]) -> None:
    index = INDEXES[seed]
    sets = [set(index.crop(np.array([cx, cy]), r).polyline_ids.tolist()) for r in sorted(radii)]
    for small, big in itertools.pairwise(sets):
        assert small <= big


def test_crop_radius_zero_empty() -> None:
    crop = INDEXES[0].crop(np.zeros(2), 0.0)
    assert crop.points_xy.shape == (0, 2)
    assert crop.offsets.tolist() == [0]
    assert crop.types.shape == (0,) and crop.attrs.shape == (0, len(MAP_ATTR_NAMES))


def test_crop_keeps_elements_whole() -> None:
    """A lane with two polylines is kept with both, even if only one is near."""
    m, index = MAPS[1], INDEXES[1]
    two = np.flatnonzero(np.bincount(m.element_of_polyline) == 2)
    assert two.size
    e = int(two[0])
    center = m.polyline(int(np.flatnonzero(m.element_of_polyline == e)[0]))[0]
    crop = index.crop(center, 0.5)
    assert np.isin(m.polyline_ids[m.element_of_polyline == e], crop.polyline_ids).all()


def test_lane_distance_and_alignment() -> None:
    """Points on lane centrelines are inside; points far from everything are not."""
    m, index = MAPS[2], INDEXES[2]
    lane_poly = np.flatnonzero(m.element_is_lane[m.element_of_polyline])
    # midpoints of the first segment of lane centrelines (the centreline of element e is its
    # first polyline): strictly inside the buffered polygon
    first = [int(np.flatnonzero(m.element_of_polyline == e)[0]) for e in range(10)]
    on = np.array([m.polyline(p)[:2].mean(axis=0) for p in first])
    assert set(first) <= set(lane_poly.tolist())
    far = np.array([[5000.0, 5000.0], [-4000.0, 3000.0]])
    d = index.lane_distance_m(np.concatenate([on, far]))
    assert (d[: len(on)] == 0).all()
    lane_geoms = m.element_geoms[m.element_is_lane]
    expected_far = shapely.distance(lane_geoms[:, None], shapely.points(far)[None]).min(axis=0)
    np.testing.assert_allclose(d[len(on) :], expected_far, rtol=1e-9)

    rep = alignment_report(index, np.concatenate([on, far]))
    assert rep.map_name == "rand2" and rep.num_points == len(on) + 2
    assert rep.share_inside == pytest.approx(len(on) / (len(on) + 2))
    assert rep.share_within_1m == pytest.approx(len(on) / (len(on) + 2))
    assert rep.median_distance_m == 0.0
    assert rep.ok(0.5) and not alignment_report(index, far).ok()


def test_alignment_empty_input_and_no_lanes() -> None:
    rep = alignment_report(INDEXES[0], np.zeros((0, 2)))
    assert rep.num_points == 0 and np.isnan(rep.share_inside)
    no_lanes = _random_map(5, n_lanes=0, n_lines=5)
    d = MapIndex(no_lanes).lane_distance_m(np.zeros((3, 2)))
    assert np.isinf(d).all()


def _fields(crop: object) -> list[np.ndarray]:
    return [getattr(crop, f) for f in ("points_xy", "offsets", "types", "attrs", "polyline_ids")]


def test_crop_discs_are_the_point_buffers_bit_for_bit() -> None:
    index = MapIndex(_random_map(3))
    rng = np.random.default_rng(0)
    centers = rng.uniform(-5e5, 5e5, (200, 2))  # large world coordinates, like UTM
    centers[:3] = [(0.0, 0.0), (3.0, 4.0), (1e-3, 0.0)]
    for radius in (5e-324, 1e-30, 1e-9, 1e-4, 0.5, 10.0, 50.0):
        discs = index._circles(centers, radius)
        for c, disc in zip(centers, discs):
            try:
                ref = shapely.Point(float(c[0]), float(c[1])).buffer(radius, quad_segs=16)
            except shapely.errors.GEOSException:  # a denormal radius at the origin
                ref = shapely.Polygon()
            assert disc.is_empty == ref.is_empty, (radius, c)
            if not ref.is_empty:
                got, want = np.asarray(disc.exterior.coords), np.asarray(ref.exterior.coords)
                assert np.array_equal(got, want), (radius, c)


def test_prefetch_and_crop_cache_change_nothing() -> None:
    vm = _random_map(5)
    rng = np.random.default_rng(1)
    centers = np.concatenate([rng.uniform(-150, 150, (60, 2)), np.zeros((3, 2))])  # repeats
    for radius in (5.0, 30.0):
        plain = [MapIndex(vm).crop(c, radius) for c in centers]  # fresh index: no cache hits
        shared = MapIndex(vm)
        shared.prefetch(centers, radius)
        assert len(shared._prefetched) == len(np.unique(centers, axis=0))
        for c, want in zip(centers, plain):
            got = shared.crop(c, radius)
            assert all(
                a.dtype == b.dtype and np.array_equal(a, b)
                for a, b in zip(_fields(got), _fields(want))
            )
            got.points_xy[:] = np.nan  # the caller's own arrays: the cache is not touched
        again = [shared.crop(c, radius) for c in centers[::7]]
        assert all(np.isfinite(g.points_xy).all() for g in again)
        # a centre that was not prefetched is computed, not looked up
        other = np.array([11.0, -7.0])
        assert np.array_equal(
            shared.elements_within(other, radius), MapIndex(vm).elements_within(other, radius)
        )
