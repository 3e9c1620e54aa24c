"""What every evaluation step does with a batch: collate it, find its goal, read it as numpy.

The lowest module of :mod:`gneva_model.evaluation` (it imports none of the others), so that
inference, the road prior, the density metrics, the evaluation loop and tuning all share it
without importing each other in a circle.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol, cast

import numpy as np
import torch
from torch import Tensor

from gneva_data.batch import BatchLike
from gneva_data.sample import Sample


class ModelOutput(Protocol):
    """What a predictor returns (``gneva_model.evaluation.predict.Prediction`` satisfies it)."""

    @property
    def trajectories(self) -> Tensor | np.ndarray:
        """(B, K, T, 2) predicted trajectories, target frame, metres."""

    @property
    def goal_confidence(self) -> Tensor | np.ndarray:
        """(B, K) confidence of each mode, rows sum to 1."""


class SampleSource(Protocol):
    """Samples by position (a ``GnevaDataset``, a list of samples): ``len`` and ``[i]``."""

    def __len__(self) -> int:
        """Number of samples."""

    def __getitem__(self, i: int) -> Sample:
        """Sample number ``i``."""


#: A model (or baseline) as the evaluation sees it: batch → :class:`ModelOutput`.
Predictor = Callable[[BatchLike], ModelOutput]


def as_numpy(x: object) -> np.ndarray:
    """A tensor (detached, on the CPU) or array-like as a numpy array."""
    if isinstance(x, torch.Tensor):
        return x.detach().cpu().numpy()
    return np.asarray(x)


def default_collate(dataset: object) -> Callable[[list[Sample]], BatchLike]:
    """The dataset's own ``collate_fn`` if it has one, else :func:`gneva_data.dataset.collate`."""
    fn = getattr(dataset, "collate_fn", None)
    if callable(fn):
        return cast("Callable[[list[Sample]], BatchLike]", fn)
    from gneva_data.dataset import collate

    return collate


def last_valid_future(batch: BatchLike) -> tuple[Tensor, Tensor, Tensor]:
    """Ground-truth goal = the last valid future step.

    Returns:
        goal_xy (B, 2) target frame (0 where none), step index (B,) int64 (0 where none),
        has_goal (B,) bool (has_future and at least one valid future step).
    """
    valid = batch["target_future_valid"].bool()  # (B, T)
    xy = batch["target_future_xy"]
    t = valid.shape[1]
    steps = torch.arange(t, device=valid.device).expand_as(valid)
    idx = torch.where(valid, steps, torch.full_like(steps, -1)).amax(1)
    has = idx >= 0
    if "has_future" in batch:
        has = has & batch["has_future"].bool()
    idx = idx.clamp_min(0)
    goal = xy[torch.arange(xy.shape[0], device=xy.device), idx]
    goal = torch.where(has.unsqueeze(-1), goal, torch.zeros_like(goal))
    return goal, idx, has
