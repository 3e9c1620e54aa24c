"""The batch layout produced by :func:`gneva_data.dataset.collate` (the contract with gneva_model).

A batch is a ``dict[str, torch.Tensor | list[str]]``. B samples, padded to the batch maxima
A (agents), P (polyline pieces), with boolean masks; padded entries are 0 / False.

Agents (row 0 of every sample is the target):
    agent_xy        (B, A, H, 2) float32  target frame, metres
    agent_vel       (B, A, H, 2) float32  m/s
    agent_heading   (B, A, H)    float32  radians, target frame
    agent_valid     (B, A, H)    bool     observed at that step
    agent_type      (B, A)       int64    AgentType codes
    agent_size      (B, A, 2)    float32  length, width (0 where unknown)
    agent_mask      (B, A)       bool     real agent row (not padding)
Map (polylines longer than ``max_polyline_points`` are cut into consecutive pieces that
share their end points; each piece is one row):
    map_points      (B, P, L, 2) float32  target frame
    map_point_valid (B, P, L)    bool
    map_type        (B, P)       int64    MapElementType codes
    map_attrs       (B, P, k)    float32  columns MAP_ATTR_NAMES
    map_mask        (B, P)       bool     real polyline piece (P >= 1 even if no sample has a map)
Target future (zeros / False on test samples):
    target_future_xy      (B, T, 2) float32
    target_future_vel     (B, T, 2) float32
    target_future_heading (B, T)    float32
    target_future_valid   (B, T)    bool
    has_future            (B,)      bool
Frame and ids:
    origin_xy       (B, 2)       float64  world position of the target at step H
    heading_rad     (B,)         float64  world yaw of the target at step H
    scenario_label  (B,)         int64    ScenarioLabel codes
    index           (B,)         int64    dataset index of each sample
    sample_id       list[str]
    location        list[str]
"""

from __future__ import annotations

AGENT_KEYS = (
    "agent_xy",
    "agent_vel",
    "agent_heading",
    "agent_valid",
    "agent_type",
    "agent_size",
    "agent_mask",
)
MAP_KEYS = ("map_points", "map_point_valid", "map_type", "map_attrs", "map_mask")
FUTURE_KEYS = (
    "target_future_xy",
    "target_future_vel",
    "target_future_heading",
    "target_future_valid",
    "has_future",
)
FRAME_KEYS = ("origin_xy", "heading_rad", "scenario_label", "index")
STRING_KEYS = ("sample_id", "location")

#: Default cut length of map polylines in collate.
DEFAULT_MAX_POLYLINE_POINTS = 20
