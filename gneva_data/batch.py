"""The batch layout produced by :func:`gneva_data.dataset.collate` (the contract with gneva_model).

A batch is a :class:`Batch` (a typed dataclass that is also a mapping of these keys to
``torch.Tensor | list[str]``). B samples, padded to the batch maxima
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

from collections.abc import Iterator, Mapping
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from torch import Tensor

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


#: What code that reads batches accepts: a :class:`Batch` or a plain mapping in its layout.
BatchLike = Mapping[str, Any]

#: Every key of a batch, in the order of the docstring's table.
BATCH_KEYS = (*AGENT_KEYS, *MAP_KEYS, *FUTURE_KEYS, *FRAME_KEYS, *STRING_KEYS)


@dataclass
class Batch(Mapping[str, Any]):
    """The typed batch: the fields of this module's docstring (shapes, dtypes, frames there).

    It is also a read-only-keyed mapping (``batch["agent_xy"]``, ``dict(batch)``, ``"key" in
    batch``) so code written against the plain-dict layout keeps working; assigning a known key
    (``batch["has_future"] = ...``) sets the field, unknown keys are refused.
    """

    agent_xy: Tensor
    agent_vel: Tensor
    agent_heading: Tensor
    agent_valid: Tensor
    agent_type: Tensor
    agent_size: Tensor
    agent_mask: Tensor
    map_points: Tensor
    map_point_valid: Tensor
    map_type: Tensor
    map_attrs: Tensor
    map_mask: Tensor
    target_future_xy: Tensor
    target_future_vel: Tensor
    target_future_heading: Tensor
    target_future_valid: Tensor
    has_future: Tensor
    origin_xy: Tensor
    heading_rad: Tensor
    scenario_label: Tensor
    index: Tensor
    sample_id: list[str]
    location: list[str]

    def __getitem__(self, key: str) -> Any:
        if key not in _KEY_SET:
            raise KeyError(key)
        return getattr(self, key)

    def __setitem__(self, key: str, value: Any) -> None:
        if key not in _KEY_SET:
            raise KeyError(f"{key!r} is not a batch field (fields: {', '.join(BATCH_KEYS)})")
        setattr(self, key, value)

    def __iter__(self) -> Iterator[str]:
        return iter(BATCH_KEYS)

    def __len__(self) -> int:
        return len(BATCH_KEYS)

    @property
    def size(self) -> int:
        """B, the number of samples."""
        return len(self.sample_id)

    def to(self, device: Any) -> Batch:
        """A copy with every tensor on ``device`` (the string lists are shared)."""
        return replace(self, **{k: getattr(self, k).to(device) for k in _TENSOR_KEYS})


_KEY_SET = frozenset(BATCH_KEYS)
_TENSOR_KEYS = tuple(k for k in BATCH_KEYS if k not in STRING_KEYS)


def batch_to(batch: Mapping[str, Any], device: Any) -> Mapping[str, Any]:
    """Return ``batch`` with its tensors on ``device``.

    :meth:`Batch.to` for a :class:`Batch`; a new dict for a plain mapping in the same layout
    (tests, custom collate functions).
    """
    if isinstance(batch, Batch):
        return batch.to(device)
    return {
        k: v.to(device) if hasattr(v, "to") and not isinstance(v, list) else v
        for k, v in batch.items()
    }
