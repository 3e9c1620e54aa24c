"""Sample.validate() and FrameTransform: contract checks and geometry properties."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gneva_data.errors import SampleError
from gneva_data.sample import FrameTransform, Sample, wrap_angle
from gneva_data.testing import random_sample
from gneva_data.types import AgentType, DatasetName, MapElementType

finite = st.floats(-1e4, 1e4, allow_nan=False, allow_infinity=False)
angles = st.floats(-20.0, 20.0, allow_nan=False)


def _sample(seed: int = 0, **kw: object) -> Sample:
    return random_sample(np.random.default_rng(seed), **kw)  # type: ignore[arg-type]


@pytest.mark.parametrize("seed", [pytest.param(s, id=f"seed{s}") for s in range(20)])
def test_random_samples_are_valid(seed: int) -> None:
    s = _sample(seed)
    assert s.validate() is s
    assert s.num_agents == s.agent_xy.shape[0]
    assert s.num_polylines == s.map_type.shape[0]
    total = sum(s.polyline(p).shape[0] for p in range(s.num_polylines))
    assert total == s.map_points.shape[0]
    assert len(s.agent_types()) == s.num_agents
    assert all(isinstance(t, AgentType) for t in s.agent_types())
    assert all(isinstance(t, MapElementType) for t in s.map_types())


def test_test_split_sample_is_valid() -> None:
    s = _sample(3, future_steps=None)
    s.validate()
    assert not s.has_future and s.future_steps == 0
    assert s.timestamps_s.shape == (s.history_steps,)


def _set(name: str, value: Callable[[Sample], Any]) -> Callable[[Sample], Sample]:
    def f(s: Sample) -> Sample:
        changes: dict[str, Any] = {name: value(s)}
        return dataclasses.replace(s, **changes)

    return f


def _invalid_nonzero(s: Sample) -> Sample:
    s.agent_valid[1, 0] = False
    s.agent_xy[1, 0] = (1.0, 1.0)
    return s


def _target_not_valid(s: Sample) -> Sample:
    s.agent_valid[0, -1] = False
    s.agent_xy[0, -1] = 0
    s.agent_vel[0, -1] = 0
    s.agent_heading[0, -1] = 0
    return s


def _at_valid(name: str, *values: float) -> Callable[[Sample], Sample]:
    """Put ``values`` into the first observed cells (not the target at H) of field ``name``."""

    def breaker(s: Sample) -> Sample:
        arr = getattr(s, name)
        cells = np.argwhere(s.agent_valid)
        cells = cells[~((cells[:, 0] == 0) & (cells[:, 1] == s.history_steps - 1))]
        for (a, t), v in zip(cells, values, strict=False):
            arr[a, t] = v
        return s

    return breaker


def _at_future(name: str, value: float) -> Callable[[Sample], Sample]:
    def breaker(s: Sample) -> Sample:
        getattr(s, name)[0] = value
        return s

    return breaker


def _empty_polyline(s: Sample) -> Sample:
    s.map_offsets[2] = s.map_offsets[1]
    return s


BROKEN = [
    pytest.param(_set("agent_xy", lambda s: s.agent_xy.astype(np.float64)), "agent_xy", id="dtype"),
    pytest.param(_set("agent_vel", lambda s: s.agent_vel[:, :-1]), "agent_vel", id="shape"),
    pytest.param(
        _set("agent_heading", lambda s: np.where(s.agent_valid, np.nan, 0).astype(np.float32)),
        "agent_heading",
        id="nan_heading",
    ),
    pytest.param(_invalid_nonzero, "agent_xy", id="invalid_entries_nonzero"),
    pytest.param(_target_not_valid, "agent_valid", id="target_not_observed_at_H"),
    pytest.param(
        _set("agent_xy", lambda s: s.agent_xy + np.float32(1.0)), "agent_xy", id="target_off_origin"
    ),
    pytest.param(_set("target_future_vel", lambda s: None), "target_future", id="partial_future"),
    pytest.param(
        _set("map_offsets", lambda s: (s.map_offsets + 1).astype(np.int32)),
        "map_offsets",
        id="offsets_start",
    ),
    pytest.param(
        _set("map_type", lambda s: np.full_like(s.map_type, len(MapElementType))),
        "map_type",
        id="unknown_map_type",
    ),
    pytest.param(
        _set("agent_type", lambda s: np.full_like(s.agent_type, 200)), "agent_type", id="bad_type"
    ),
    pytest.param(
        _set("timestamps_s", lambda s: s.timestamps_s[:-1]), "timestamps_s", id="timestamps"
    ),
    pytest.param(_set("map_radius_m", lambda s: -1.0), "map_radius_m", id="negative_radius"),
    pytest.param(
        _set("origin_xy", lambda s: np.array([np.nan, 0.0])), "origin_xy", id="nan_origin"
    ),
    pytest.param(_set("scenario_label", lambda s: "urban"), "scenario_label", id="label_str"),
    pytest.param(_set("dataset", lambda s: "nuscenes"), "dataset", id="unknown_dataset"),
    pytest.param(_set("split", lambda s: "dev"), "split", id="unknown_split"),
    pytest.param(_set("split", lambda s: "val"), "split", id="split_str"),
    pytest.param(
        _set("map_points", lambda s: np.full_like(s.map_points, np.inf)), "map_points", id="inf_pts"
    ),
    pytest.param(
        _set("target_future_xy", lambda s: s.target_future_xy.astype(np.float64)),
        "target_future_xy",
        id="future_dtype",
    ),
    pytest.param(
        _set("target_future_heading", lambda s: np.full_like(s.target_future_heading, np.nan)),
        "target_future_heading",
        id="future_nan",
    ),
    pytest.param(_set("map_attrs", lambda s: s.map_attrs[:, :-1]), "map_attrs", id="attrs_columns"),
    pytest.param(
        _set("map_element_id", lambda s: s.map_element_id.astype(np.int32)),
        "map_element_id",
        id="element_id_dtype",
    ),
    pytest.param(
        _set("agent_track_id", lambda s: s.agent_track_id[:-1]), "agent_track_id", id="track_ids"
    ),
    pytest.param(_set("heading_rad", lambda s: float("nan")), "heading_rad", id="nan_heading_rad"),
    pytest.param(_empty_polyline, "map_offsets", id="empty_polyline"),
    # one bad value among valid ones (the fast pass checks finiteness on sums)
    pytest.param(_at_valid("agent_xy", np.nan), "agent_xy", id="one_nan_xy"),
    pytest.param(_at_valid("agent_vel", np.inf, -np.inf), "agent_vel", id="inf_and_minus_inf_vel"),
    pytest.param(_at_valid("agent_heading", -np.inf), "agent_heading", id="one_minus_inf_heading"),
    pytest.param(_at_future("target_future_xy", np.inf), "target_future_xy", id="one_inf_future"),
    pytest.param(_at_future("target_future_vel", np.nan), "target_future_vel", id="nan_future_vel"),
    pytest.param(_set("agent_xy", lambda s: s.agent_xy[0]), "agent_xy", id="agent_xy_2d"),
]


@pytest.mark.parametrize(("breaker", "field_name"), BROKEN)
def test_validate_names_the_field(breaker: Callable[[Sample], Sample], field_name: str) -> None:
    s = breaker(_sample(7, num_agents=4, num_polylines=5))
    with pytest.raises(SampleError) as info:
        s.validate()
    assert field_name in str(info.value)
    assert s.sample_id in str(info.value)


@pytest.mark.parametrize(("breaker", "field_name"), BROKEN)
def test_fast_validation_refuses_what_the_field_checks_refuse(
    breaker: Callable[[Sample], Sample], field_name: str
) -> None:
    good = _sample(7, num_agents=4, num_polylines=5)
    assert good._valid_fast()  # valid samples take the fast path
    broken = breaker(good)
    try:
        fast = broken._valid_fast()
    except (AttributeError, TypeError, ValueError, IndexError):
        fast = False
    assert not fast, field_name


def test_unknown_dataset_message_lists_the_known_ones() -> None:
    s = dataclasses.replace(_sample(7), dataset="nuscenes")
    with pytest.raises(SampleError, match="expected a DatasetName") as info:
        s.validate()
    assert all(m.value in str(info.value) for m in DatasetName)


def test_equals() -> None:
    a, b = _sample(1), _sample(1)
    assert a.equals(b)
    b.agent_xy[0, 0, 0] += 1e-4
    assert not a.equals(b)
    assert a.equals(b, atol=1e-3)
    assert not a.equals(_sample(2))


@settings(max_examples=200, deadline=None)
@given(
    ox=finite,
    oy=finite,
    heading=angles,
    pts=st.lists(st.tuples(finite, finite), min_size=1, max_size=16),
)
def test_points_round_trip(ox: float, oy: float, heading: float, pts: list) -> None:
    tf = FrameTransform(np.array([ox, oy]), heading)
    xy = np.array(pts)
    assert np.abs(tf.points_to_world(tf.points_to_target(xy)) - xy).max() < 1e-6
    assert np.abs(tf.points_to_target(tf.points_to_world(xy)) - xy).max() < 1e-6


@settings(max_examples=200, deadline=None)
@given(heading=angles, speed=st.floats(0.1, 50.0), yaw=angles)
def test_heading_direction_maps_to_plus_x(heading: float, speed: float, yaw: float) -> None:
    """A vector along the frame's heading becomes +x; yaws shift by the heading."""
    tf = FrameTransform(np.zeros(2), heading)
    v = speed * np.array([math.cos(heading), math.sin(heading)])
    local = tf.vectors_to_target(v)
    assert local[0] == pytest.approx(speed, rel=1e-9)
    assert local[1] == pytest.approx(0.0, abs=1e-9 * speed)
    assert float(tf.heading_to_target(np.array(heading))) == pytest.approx(0.0, abs=1e-9)
    back = float(tf.heading_to_world(tf.heading_to_target(np.array(yaw))))
    assert math.cos(back - yaw) == pytest.approx(1.0, abs=1e-12)
    # rotating a vector and rotating its yaw agree
    u = np.array([math.cos(yaw), math.sin(yaw)])
    lu = tf.vectors_to_target(u)
    assert (
        math.atan2(lu[1], lu[0])
        == pytest.approx(float(tf.heading_to_target(np.array(yaw))), abs=1e-9)
        or abs(abs(math.atan2(lu[1], lu[0])) - math.pi) < 1e-9
    )


@settings(max_examples=100, deadline=None)
@given(a=st.floats(-100.0, 100.0))
def test_wrap_angle_range(a: float) -> None:
    w = float(wrap_angle(a))
    assert -math.pi <= w < math.pi
    assert math.cos(w) == pytest.approx(math.cos(a), abs=1e-9)
    assert math.sin(w) == pytest.approx(math.sin(a), abs=1e-9)


def test_sample_transform_property_matches_fields() -> None:
    s = _sample(5)
    tf = s.transform
    np.testing.assert_array_equal(tf.origin_xy, s.origin_xy)
    assert tf.heading_rad == s.heading_rad
    # the target frame origin is the world origin_xy
    np.testing.assert_allclose(tf.points_to_world(np.zeros(2)), s.origin_xy)
