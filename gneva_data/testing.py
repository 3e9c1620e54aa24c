"""Seeded random Samples for tests and benchmarks (not real data; shapes and invariants only)."""

from __future__ import annotations

import numpy as np

from gneva_data.sample import Sample
from gneva_data.types import (
    MAP_ATTR_NAMES,
    AgentType,
    DatasetName,
    MapElementType,
    ScenarioLabel,
    Split,
)


def random_sample(
    rng: np.random.Generator,
    *,
    num_agents: int | None = None,
    num_polylines: int | None = None,
    history_steps: int = 10,
    future_steps: int | None = 30,
    sample_id: str | None = None,
) -> Sample:
    """A valid random :class:`Sample` (``future_steps=None`` gives a test-split sample)."""
    a = int(num_agents if num_agents is not None else rng.integers(1, 12))
    p = int(num_polylines if num_polylines is not None else rng.integers(0, 30))
    h = history_steps
    valid = rng.random((a, h)) > 0.2
    valid[0] = True
    xy = (rng.normal(size=(a, h, 2)) * 10).astype(np.float32)
    xy[0] = np.linspace(-10, 0, h)[:, None] * np.array([1, 0])
    xy[~valid] = 0
    vel = rng.normal(size=(a, h, 2)).astype(np.float32)
    vel[~valid] = 0
    heading = rng.uniform(-np.pi, np.pi, size=(a, h)).astype(np.float32)
    heading[~valid] = 0
    lengths = rng.integers(2, 40, size=p)
    offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int32)
    fut = None if future_steps is None else future_steps
    sid = sample_id or f"interaction/train/DR_Test/{rng.integers(10**9)}/1"
    return Sample(
        sample_id=sid,
        dataset=DatasetName.INTERACTION,
        split=Split.TRAIN if fut else Split.TEST,
        location="DR_Test",
        scenario_id=sid.split("/")[3],
        scenario_label=ScenarioLabel.from_code(int(rng.integers(len(ScenarioLabel)))),
        agent_xy=xy,
        agent_vel=vel,
        agent_heading=heading,
        agent_valid=valid,
        agent_type=rng.integers(0, len(AgentType), size=a).astype(np.uint8),
        agent_size=np.where(rng.random((a, 2)) > 0.1, rng.uniform(1, 5, (a, 2)), np.nan).astype(
            np.float32
        ),
        agent_track_id=np.array([str(i + 1) for i in range(a)]),
        target_future_xy=None if fut is None else rng.normal(size=(fut, 2)).astype(np.float32) * 5,
        target_future_vel=None if fut is None else rng.normal(size=(fut, 2)).astype(np.float32),
        target_future_heading=None if fut is None else rng.normal(size=fut).astype(np.float32),
        target_future_valid=None if fut is None else rng.random(fut) > 0.05,
        map_points=(rng.normal(size=(int(offsets[-1]), 2)) * 20).astype(np.float32),
        map_offsets=offsets,
        map_type=rng.integers(0, len(MapElementType), size=p).astype(np.uint8),
        map_attrs=rng.integers(0, 2, size=(p, len(MAP_ATTR_NAMES))).astype(np.float32),
        map_element_id=rng.integers(0, 10**6, size=p).astype(np.int64),
        origin_xy=rng.normal(size=2) * 1000,
        heading_rad=float(rng.uniform(-np.pi, np.pi)),
        map_radius_m=50.0,
        timestamps_s=np.arange(h + (fut or 0), dtype=np.float64) * 0.1,
    )
