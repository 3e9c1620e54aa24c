"""Goal sampling: dense candidate set, circle IoU and greedy NMS (paper Algorithm 1).

All coordinates are target frame, metres. Shapes: B batch, C components, N candidates, K goals.
Everything is vectorised over the batch and the candidates; only the K selection steps loop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from gneva_model.config import (
    DEFAULT_NMS_IOU,
    DEFAULT_NMS_RADIUS_M,
    PAPER_NMS_IOU,
    PAPER_NMS_RADIUS_M,
)
from gneva_model.nn.distributions import StudentTMixture

__all__ = [
    "DEFAULT_NMS_IOU",
    "DEFAULT_NMS_RADIUS_M",
    "PAPER_NMS_IOU",
    "PAPER_NMS_RADIUS_M",
    "CandidateGrid",
    "candidate_goals",
    "nms_select",
]


def circle_iou(d: Tensor, radius_m: float) -> Tensor:
    """IoU of two circles of equal radius r whose centres are d apart (elementwise, any shape).

    Intersection (lens) area 2 r² acos(d / 2r) − (d/2) √(4r² − d²) for d < 2r, else 0;
    union = 2 π r² − intersection. IoU(0) = 1, IoU(d ≥ 2r) = 0, decreasing in between.
    """
    r = float(radius_m)
    u = (d / (2.0 * r)).clamp(0.0, 1.0)
    inter = 2.0 * r * r * (torch.acos(u) - u * torch.sqrt((1.0 - u * u).clamp_min(0.0)))
    return inter / (2.0 * math.pi * r * r - inter)


def _unit_grid(points: int, half_width: float, like: Tensor) -> Tensor:
    """(points², 2) regular grid on [−half_width, half_width]²."""
    lin = torch.linspace(-half_width, half_width, points, dtype=like.dtype, device=like.device)
    gx, gy = torch.meshgrid(lin, lin, indexing="ij")
    return torch.stack([gx.reshape(-1), gy.reshape(-1)], dim=-1)


@dataclass(frozen=True)
class CandidateGrid:
    """The shape of the dense candidate set of :func:`candidate_goals` (its keyword arguments).

    Attributes:
        grid_points: Points per side of the grid around each component location.
        grid_sigma: Half-width of that grid in units of the component's scale.
        global_grid_points: Points per side of the coarse global grid.
        global_margin_m: Widening of the global grid's box beyond the component grids, metres.
        min_global_half_extent_m: Least half-width of the global grid, metres.
    """

    grid_points: int = 7
    grid_sigma: float = 2.5
    global_grid_points: int = 16
    global_margin_m: float = 2.0
    min_global_half_extent_m: float = 8.0

    def candidates(self, mixture: StudentTMixture) -> Tensor:
        """:func:`candidate_goals` of ``mixture`` with this grid."""
        return candidate_goals(
            mixture,
            grid_points=self.grid_points,
            grid_sigma=self.grid_sigma,
            global_grid_points=self.global_grid_points,
            global_margin_m=self.global_margin_m,
            min_global_half_extent_m=self.min_global_half_extent_m,
        )


def candidate_goals(
    mixture: StudentTMixture,
    *,
    grid_points: int = 7,
    grid_sigma: float = 2.5,
    global_grid_points: int = 16,
    global_margin_m: float = 2.0,
    min_global_half_extent_m: float = 8.0,
) -> Tensor:
    """Dense candidate goals for NMS (target frame, metres).

    The set is, per sample: the C component locations; a ``grid_points``² grid around each
    location within ±``grid_sigma`` in that component's own scale (``loc + S u``, S = chol Σ_c, so
    the grid follows each component's ellipse); and a coarse ``global_grid_points``² axis-aligned
    grid over the bounding box of all component grids, widened by ``global_margin_m`` and to at
    least ±``min_global_half_extent_m`` around the box centre (so K goals 2r apart fit even when the
    mixture is very peaked).

    Args:
        mixture: the posterior predictive, loc (B, C, 2), scale_tril (B, C, 2, 2).
        grid_points: Points per side of the grid around each component location.
        grid_sigma: Half-width of that grid in units of the component's scale.
        global_grid_points: Points per side of the coarse global grid.
        global_margin_m: Widening of the global grid's box beyond the component grids, metres.
        min_global_half_extent_m: Least half-width of the global grid, metres.

    Returns:
        (B, N, 2) candidates, N = C (1 + grid_points²) + global_grid_points².
    """
    loc, tril = mixture.loc, mixture.scale_tril
    b = loc.shape[0]
    unit = _unit_grid(grid_points, grid_sigma, loc)  # (G, 2)
    local = loc.unsqueeze(-2) + torch.einsum("bcij,gj->bcgi", tril, unit)  # (B, C, G, 2)
    local = local.reshape(b, -1, 2)
    lo = torch.minimum(local.amin(1), loc.amin(1)) - global_margin_m  # (B, 2)
    hi = torch.maximum(local.amax(1), loc.amax(1)) + global_margin_m
    centre = 0.5 * (lo + hi)
    half = (0.5 * (hi - lo)).clamp_min(min_global_half_extent_m)
    glob = centre.unsqueeze(1) + half.unsqueeze(1) * _unit_grid(global_grid_points, 1.0, loc)
    return torch.cat([loc, local, glob], dim=1)


def nms_select(
    candidates: Tensor,
    log_prob: Tensor,
    *,
    k: int = 6,
    radius_m: float = DEFAULT_NMS_RADIUS_M,
    iou_threshold: float = DEFAULT_NMS_IOU,
) -> tuple[Tensor, Tensor, Tensor]:
    """Greedy NMS of candidate goals, K goals per sample (paper Algorithm 1).

    Take the most probable candidate, drop those whose radius-r circle has IoU > γ with it,
    repeat K times.

    Candidates with a non-finite log probability are never chosen. When fewer than K survive, the
    remaining slots are invalid: goal (0, 0), log_prob −inf, valid False (the valid slots come
    first, in decreasing log probability).

    Args:
        candidates: (B, N, 2) target frame, metres.
        log_prob: (B, N) score of each candidate (e.g. the mixture log density).
        k: number of goals K.
        radius_m: circle radius r (γ = 0 means chosen goals are ≥ 2r apart).
        iou_threshold: γ in [0, 1).

    Returns:
        goals (B, K, 2), log_prob (B, K), valid (B, K) bool.
    """
    b, n, _ = candidates.shape
    if n == 0:
        return (
            candidates.new_zeros(b, k, 2),
            log_prob.new_full((b, k), -math.inf),
            torch.zeros(b, k, dtype=torch.bool, device=candidates.device),
        )
    alive = torch.isfinite(log_prob)
    neg_inf = torch.full_like(log_prob, -math.inf)
    rows = torch.arange(b, device=candidates.device)
    goals, scores, valids = [], [], []
    for _ in range(k):
        masked = torch.where(alive, log_prob, neg_inf)
        idx = masked.argmax(dim=1)  # (B,)
        ok = alive[rows, idx]
        goal = candidates[rows, idx]  # (B, 2)
        dist = torch.linalg.vector_norm(candidates - goal.unsqueeze(1), dim=-1)
        suppress = circle_iou(dist, radius_m) > iou_threshold
        suppress[rows, idx] = True
        alive = alive & ~(suppress & ok.unsqueeze(1))
        goals.append(torch.where(ok.unsqueeze(-1), goal, torch.zeros_like(goal)))
        scores.append(torch.where(ok, masked[rows, idx], neg_inf[:, 0]))
        valids.append(ok)
    return torch.stack(goals, 1), torch.stack(scores, 1), torch.stack(valids, 1)
