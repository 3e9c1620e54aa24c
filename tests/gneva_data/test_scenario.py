"""Scenario → Sample: kinematics completion, frame, agent selection, future, map crop."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from gneva_data.errors import SampleError
from gneva_data.maps.vector_map import MapIndex, VectorMap
from gneva_data.scenario import (
    MIN_SPEED_FOR_HEADING_MPS,
    Scenario,
    build_sample,
    build_samples,
    complete_kinematics,
)
from gneva_data.types import MAP_ATTR_NAMES, AgentType, MapElementType, ScenarioLabel

DT = 0.1


def _scenario(xy: np.ndarray, valid: np.ndarray, h: int, targets=(0,)) -> Scenario:
    a, s = valid.shape
    return Scenario(
        dataset="synth",
        split="train" if s > h else "test",
        location="L",
        scenario_id="42",
        scenario_label=ScenarioLabel.UNKNOWN,
        track_ids=np.array([f"t{i}" for i in range(a)]),
        agent_type=np.full(a, AgentType.VEHICLE.code, np.uint8),
        xy=np.where(valid[..., None], xy, 0.0),
        vel=np.full((a, s, 2), np.nan),
        heading=np.full((a, s), np.nan),
        valid=valid,
        size=np.full((a, 2), np.nan, np.float32),
        timestamps_s=np.arange(s) * DT,
        history_steps=h,
        target_rows=np.array(targets, np.int64),
        source="synthetic",
    )


def _line(start: tuple[float, float], v: tuple[float, float], s: int) -> np.ndarray:
    t = np.arange(s)[:, None] * DT
    return np.asarray(start) + t * np.asarray(v)


def _one_lane_map() -> VectorMap:
    """Three straight lanes along y = 0, y = 50 and y = 200 (x from -100 to 100)."""
    pts = []
    for y in (0.0, 50.0, 200.0):
        pts.append(np.stack([np.linspace(-100, 100, 21), np.full(21, y)], axis=1))
    points = np.concatenate(pts)
    offsets = np.array([0, 21, 42, 63])
    geoms = np.array(
        [shapely.LineString(p).buffer(1.9, cap_style="flat") for p in pts], dtype=object
    )
    return VectorMap(
        name="L",
        points_xy=points,
        offsets=offsets,
        types=np.full(3, MapElementType.LANE_CENTERLINE.code, np.uint8),
        attrs=np.zeros((3, len(MAP_ATTR_NAMES)), np.float32),
        element_of_polyline=np.arange(3),
        polyline_ids=np.array([10, 20, 30]),
        element_ids=np.array([10, 20, 30]),
        element_is_lane=np.ones(3, bool),
        element_geoms=geoms,
    )


# ------------------------------------------------------------------ complete_kinematics
@settings(max_examples=100, deadline=None)
@given(
    vx=st.floats(-30, 30),
    vy=st.floats(-30, 30),
    x0=st.floats(-1e3, 1e3),
    y0=st.floats(-1e3, 1e3),
)
def test_constant_velocity_kinematics(vx: float, vy: float, x0: float, y0: float) -> None:
    s = 15
    sc = _scenario(_line((x0, y0), (vx, vy), s)[None], np.ones((1, s), bool), 10)
    complete_kinematics(sc)
    np.testing.assert_allclose(sc.vel[0], np.tile([vx, vy], (s, 1)), atol=1e-6)
    if math.hypot(vx, vy) > MIN_SPEED_FOR_HEADING_MPS + 1e-3:
        assert np.allclose(np.cos(sc.heading[0] - math.atan2(vy, vx)), 1.0, atol=1e-9)


def test_kinematics_with_gaps_and_stops() -> None:
    s = 10
    xy = np.zeros((2, s, 2))
    xy[0] = _line((0, 0), (5.0, 0.0), s)  # moves along +x, then stops
    xy[0, 6:] = xy[0, 5]
    xy[1] = _line((0, 0), (0.0, 2.0), s)  # moves along +y with a gap
    valid = np.ones((2, s), bool)
    valid[1, 4] = False
    sc = _scenario(xy, valid, 8)
    complete_kinematics(sc)
    # after the stop the heading is held (+x), velocity 0
    np.testing.assert_allclose(sc.vel[0, 7:], 0.0, atol=1e-9)
    np.testing.assert_allclose(sc.heading[0], 0.0, atol=1e-9)
    # gap: step 5 has no predecessor → forward difference; invalid step stays 0
    np.testing.assert_allclose(sc.vel[1, 5], [0.0, 2.0], atol=1e-9)
    assert (sc.vel[1, 4] == 0).all() and sc.heading[1, 4] == 0
    np.testing.assert_allclose(sc.heading[1, valid[1]], math.pi / 2, atol=1e-9)
    assert np.isfinite(sc.vel).all() and np.isfinite(sc.heading).all()


def test_kinematics_keeps_given_values() -> None:
    s = 6
    sc = _scenario(_line((0, 0), (1.0, 0.0), s)[None], np.ones((1, s), bool), 3)
    sc.vel = np.full((1, s, 2), 7.0)
    sc.heading = np.full((1, s), 0.3)
    complete_kinematics(sc)
    assert (sc.vel == 7.0).all() and (sc.heading == 0.3).all()


# ------------------------------------------------------------------ build_sample
@settings(max_examples=60, deadline=None)
@given(
    yaw=st.floats(-math.pi, math.pi),
    speed=st.floats(1.0, 30.0),
    x0=st.floats(-5e3, 5e3),
    y0=st.floats(-5e3, 5e3),
)
def test_target_frame_heading_is_plus_x(yaw: float, speed: float, x0: float, y0: float) -> None:
    s, h = 20, 8
    v = (speed * math.cos(yaw), speed * math.sin(yaw))
    xy = np.stack([_line((x0, y0), v, s), _line((x0 + 5, y0 - 3), (0.0, 1.0), s)])
    sc = _scenario(xy, np.ones((2, s), bool), h)
    (smp,) = build_samples(sc, None, 0.0)
    smp.validate()
    assert (
        smp.heading_rad == pytest.approx(yaw, abs=1e-6)
        or abs(abs(smp.heading_rad - yaw) - 2 * math.pi) < 1e-6
    )
    np.testing.assert_allclose(smp.origin_xy, xy[0, h - 1])
    # the target moves along +x at its speed, both in history and future
    tol = 1e-3 * max(1.0, abs(x0) + abs(y0)) / 1e3 + 1e-4
    np.testing.assert_allclose(smp.agent_xy[0, :, 1], 0.0, atol=tol)
    np.testing.assert_allclose(smp.agent_vel[0], np.tile([speed, 0.0], (h, 1)), atol=1e-3)
    np.testing.assert_allclose(np.cos(smp.agent_heading[0]), 1.0, atol=1e-6)
    assert smp.target_future_xy is not None
    expected_future_x = speed * DT * np.arange(1, s - h + 1)
    np.testing.assert_allclose(smp.target_future_xy[:, 0], expected_future_x, atol=tol + 1e-4)
    # back to world frame
    np.testing.assert_allclose(
        smp.transform.points_to_world(smp.agent_xy[1].astype(np.float64)), xy[1, :h], atol=1e-2
    )


def test_agent_selection_and_order() -> None:
    s, h = 12, 6
    xy = np.stack([_line((i * 10.0, 0), (1.0, 0.0), s) for i in range(4)])
    valid = np.ones((4, s), bool)
    valid[2, :h] = False  # agent 2 only appears in the future → dropped
    valid[3, : h - 2] = False  # agent 3 appears late in history → kept
    sc = _scenario(xy, valid, h, targets=(1,))
    (smp,) = build_samples(sc, None, 0.0)
    smp.validate()
    assert smp.agent_track_id.tolist() == ["t1", "t0", "t3"]
    assert smp.agent_valid[2].tolist() == [False] * (h - 2) + [True] * 2
    assert smp.sample_id == "synth/train/L/42/t1"
    assert (smp.agent_xy[2, : h - 2] == 0).all()


def test_target_not_observed_at_h_raises() -> None:
    s, h = 10, 5
    valid = np.ones((1, s), bool)
    valid[0, h - 1] = False
    sc = _scenario(_line((0, 0), (1, 0), s)[None], valid, h)
    complete_kinematics(sc)
    with pytest.raises(SampleError, match="not observed"):
        build_sample(sc, 0, None, 10.0)


def test_history_only_scenario_has_no_future() -> None:
    s = h = 7
    sc = _scenario(_line((0, 0), (1, 0), s)[None], np.ones((1, s), bool), h)
    (smp,) = build_samples(sc, None, 0.0)
    smp.validate()
    assert smp.target_future_xy is None and smp.future_steps == 0


def test_future_invalid_steps_are_zero() -> None:
    s, h = 10, 4
    valid = np.ones((1, s), bool)
    valid[0, 7] = False
    sc = _scenario(_line((3, 3), (2, 0), s)[None], valid, h)
    (smp,) = build_samples(sc, None, 0.0)
    assert smp.target_future_valid is not None and smp.target_future_xy is not None
    assert smp.target_future_valid.tolist() == [True, True, True, False, True, True]
    assert (smp.target_future_xy[3] == 0).all()


@pytest.mark.parametrize(
    ("y", "radius", "expected"),
    [
        pytest.param(0.0, 0.0, [], id="r0_empty"),
        pytest.param(0.0, 5.0, [10], id="on_lane"),
        pytest.param(25.0, 20.0, [], id="between_lanes"),
        pytest.param(25.0, 23.2, [10, 20], id="both_near_lanes"),
        pytest.param(0.0, 300.0, [10, 20, 30], id="all"),
    ],
)
def test_map_crop_in_sample(y: float, radius: float, expected: list[int]) -> None:
    """Lane polygons are 1.9 m either side of y = 0, 50, 200: expectations from geometry."""
    s, h = 10, 5
    xy = _line((0.0, y), (1.0, 0.0), s)[None]
    xy[0, :, 0] -= xy[0, h - 1, 0]  # target at x = 0 at step H
    sc = _scenario(xy, np.ones((1, s), bool), h)
    (smp,) = build_samples(sc, MapIndex(_one_lane_map()), radius)
    smp.validate()
    assert smp.map_element_id.tolist() == expected
    assert smp.map_radius_m == radius
    if expected:
        # whole polylines, in the target frame: lane 10 is at y = -y (target at (0, y), heading +x)
        assert smp.num_polylines == len(expected)
        assert smp.polyline(0).shape == (21, 2)
        np.testing.assert_allclose(smp.polyline(0)[:, 1], 0.0 - y, atol=1e-4)


# ------------------------------------------------------------------ build_samples = build_sample
def _per_target(sc: Scenario, index: MapIndex | None, radius: float) -> list:
    """What build_samples must equal: complete_kinematics, then build_sample per target."""
    complete_kinematics(sc, future_rows=sc.target_rows)
    return [build_sample(sc, int(r), index, radius) for r in sc.target_rows]


def _assert_same_samples(batched: list, single: list) -> None:
    from gneva_data.cache.codec import encode_sample

    assert len(batched) == len(single)
    for b, s in zip(batched, single, strict=True):
        assert b.equals(s), b.sample_id
        assert encode_sample(b) == encode_sample(s), b.sample_id  # bit for bit, dtypes too


def test_build_samples_equals_build_sample_on_a_real_case_file(interaction_root) -> None:
    """Every target of the first 25 cases of a real case file, map crops at r = 50 m."""
    import copy
    import itertools

    from gneva_data.sources import get_adapter

    adapter = get_adapter("interaction", interaction_root)
    item = next(it for it in adapter.discover(("train",)) if it.kind == "case_file")
    n = 0
    read = (sc for sc in adapter.read(item) if isinstance(sc, Scenario))  # not Rejected
    for sc in itertools.islice(read, 25):
        index = adapter.map_index(sc.location)
        twin = copy.deepcopy(sc)
        _assert_same_samples(build_samples(sc, index, 50.0), _per_target(twin, index, 50.0))
        n += len(sc.target_rows)
    assert n > 25  # several targets per case: the batched path was exercised


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), history_only=st.booleans())
def test_build_samples_equals_build_sample_random(seed: int, history_only: bool) -> None:
    """Random scenes: gaps, agents seen only in the future, several targets in any order."""
    rng = np.random.default_rng(seed)
    a, h = int(rng.integers(1, 7)), int(rng.integers(2, 6))
    s = h if history_only else h + int(rng.integers(1, 6))
    xy = rng.normal(0.0, 30.0, (a, s, 2)) + rng.normal(0.0, 1e3, (1, 1, 2))
    valid = rng.random((a, s)) < 0.8
    seen = np.flatnonzero(valid[:, h - 1])
    if seen.size == 0:
        valid[0, h - 1], seen = True, np.array([0])
    targets = rng.permutation(seen)[: int(rng.integers(1, seen.size + 1))]
    sc = _scenario(xy, valid, h, targets=tuple(int(t) for t in targets))
    sc.heading = np.where(rng.random((a, s)) < 0.5, rng.uniform(-4, 4, (a, s)), np.nan)
    index = MapIndex(_one_lane_map())
    radius = float(rng.choice([0.0, 30.0, 120.0]))
    twin = Scenario(**{k: getattr(sc, k) for k in sc.__dataclass_fields__})
    twin.vel, twin.heading = sc.vel.copy(), sc.heading.copy()
    _assert_same_samples(build_samples(sc, index, radius), _per_target(twin, index, radius))


def test_build_samples_rejects_the_first_unobserved_target() -> None:
    s, h = 10, 5
    valid = np.ones((3, s), bool)
    valid[2, h - 1] = False
    sc = _scenario(np.stack([_line((i, 0), (1, 0), s) for i in range(3)]), valid, h, (0, 2, 1))
    with pytest.raises(SampleError, match="target t2 is not observed"):
        build_samples(sc, None, 0.0)
