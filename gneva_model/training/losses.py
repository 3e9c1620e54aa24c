"""The two stages' losses and the optimiser's parameter groups (docs/design.md "Training").

Stage 1: the head's own loss from the head registry (``HeadSpec.loss``); stage 2: a Huber loss
of the trajectory network against the ground-truth future, given the ground-truth goal (the
last valid future point, :func:`goal_from_future`).
"""

from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from gneva_data.batch import BatchLike
from gneva_model.config import GnevaConfig
from gneva_model.heads import head_of
from gneva_model.nn.model import GNeVA, GoalRegressor, SpatialLossFn, head_loss


def goal_from_future(batch: BatchLike) -> tuple[Tensor, Tensor]:
    """Ground-truth goal = last valid future point.

    Returns:
        goal (B, 2) target frame (0 where none), has_goal (B,) bool.
    """
    valid: Tensor = batch["target_future_valid"].bool()
    if "has_future" in batch:
        valid = valid & batch["has_future"].bool().unsqueeze(-1)
    t = valid.shape[1]
    steps = torch.arange(t, device=valid.device).expand_as(valid)
    last = torch.where(valid, steps, torch.full_like(steps, -1)).amax(dim=1)
    has = last >= 0
    xy: Tensor = batch["target_future_xy"]
    goal = xy[torch.arange(xy.shape[0], device=xy.device), last.clamp_min(0)]
    return torch.where(has.unsqueeze(-1), goal, torch.zeros_like(goal)), has


def trajectory_loss(
    pred_xy: Tensor, batch: BatchLike, delta_m: float
) -> tuple[Tensor, dict[str, float]]:
    """Huber loss (summed over x, y; mean over valid future steps) and ADE for logging.

    Args:
        pred_xy: (B, T, 2) predicted trajectory, target frame.
        batch: BatchLike with ``target_future_xy`` (B, T, 2) and ``target_future_valid`` (B, T).
        delta_m: Huber transition, metres.
    """
    gt: Tensor = batch["target_future_xy"]
    mask = batch["target_future_valid"].bool()
    if "has_future" in batch:
        mask = mask & batch["has_future"].bool().unsqueeze(-1)
    w = mask.to(pred_xy.dtype)
    n = w.sum().clamp_min(1.0)
    huber = F.huber_loss(pred_xy, gt, reduction="none", delta=delta_m).sum(-1)
    loss = (huber * w).sum() / n
    ade = ((pred_xy - gt).norm(dim=-1) * w).sum() / n
    return loss, {"loss": float(loss.detach()), "ade_m": float(ade.detach())}


def _default_spatial_loss(model: nn.Module | None = None) -> SpatialLossFn:
    """The stage-1 loss of ``model``'s head (``HeadSpec.loss`` of the head registry).

    GNeVA: ``spatial_loss`` (−ELBO + CE) with the model config's density options; the
    point-estimate comparator: :func:`gneva_model.nn.model.regression_loss`.
    """
    cfg = getattr(model, "config", None)
    return head_loss(head_of(model), cfg if isinstance(cfg, GnevaConfig) else GnevaConfig())


def spatial_objective(
    model: GNeVA | GoalRegressor, batch: BatchLike, goal: Tensor, has: Tensor
) -> tuple[Tensor, dict[str, float]]:
    """Stage-1 loss of ``model`` on ``batch`` (whichever head it has)."""
    loss_fn = _default_spatial_loss(model)
    return loss_fn(goal, model(batch), getattr(model, "prior", None), has)


def decay_param_groups(
    model: nn.Module, params: list[nn.Parameter], weight_decay: float
) -> list[dict[str, Any]]:
    """AdamW parameter groups: weight decay only on the weights of linear layers.

    Decayed: the ``weight`` of every ``nn.Linear`` and the attention input projections
    (``in_proj_weight`` of ``nn.MultiheadAttention``, a linear map stored as one matrix).
    Not decayed: biases, LayerNorm parameters, embeddings, the Normal-Wishart prior's
    parameters (η0, log β0, V0, ν0) and the mixture logits π — decaying those would pull the
    prior and the mixture weights towards arbitrary values, not regularise a mapping
    (docs/design.md "Training").

    Args:
        model: The whole model (to find which module owns each parameter).
        params: The parameters this stage trains.
        weight_decay: AdamW weight decay of the decayed group.
    """
    decayed: set[int] = set()
    for module in model.modules():
        if isinstance(module, nn.Linear):
            decayed.add(id(module.weight))
        elif isinstance(module, nn.MultiheadAttention) and module.in_proj_weight is not None:
            decayed.add(id(module.in_proj_weight))
    decay = [p for p in params if id(p) in decayed]
    no_decay = [p for p in params if id(p) not in decayed]
    return [
        {"params": decay, "weight_decay": weight_decay},
        {"params": no_decay, "weight_decay": 0.0},
    ]
