"""Constant-velocity baselines (target frame, metres).

The batch carries no timestamps, so the step is assumed to be ``dt_s = 0.1`` s (both
INTERACTION and Argoverse 1 are sampled at 10 Hz); pass another ``dt_s`` for other data.

CV: extrapolate the target's last observed velocity ``agent_vel[:, 0, -1]`` from its last
observed position ``agent_xy[:, 0, -1]``: x_t = x_H + t · dt · v, t = 1..T.

CV-K: the same with the velocity rotated by a heading offset and scaled by a speed factor; the
variants are the first K of :data:`CV_VARIANTS` (for K = 6: straight at ×1.0, ±10° at ×1.0,
straight at ×0.8, ×1.2 and ×0.5 — a braking mode), with uniform confidences 1/K.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from gneva_data.batch import BatchLike

#: Ordered (heading offset in degrees, speed factor) variants of CV-K; K ≤ len(CV_VARIANTS).
CV_VARIANTS: tuple[tuple[float, float], ...] = (
    (0.0, 1.0),
    (10.0, 1.0),
    (-10.0, 1.0),
    (0.0, 0.8),
    (0.0, 1.2),
    (0.0, 0.5),
    (25.0, 1.0),
    (-25.0, 1.0),
    (10.0, 0.8),
    (-10.0, 0.8),
    (25.0, 0.8),
    (-25.0, 0.8),
)

DEFAULT_DT_S = 0.1


def _start(batch: BatchLike) -> tuple[Tensor, Tensor]:
    xy = batch["agent_xy"][:, 0, -1].to(torch.float32)  # (B, 2)
    vel = batch["agent_vel"][:, 0, -1].to(torch.float32)  # (B, 2)
    return xy, vel


def _extrapolate(xy: Tensor, vel: Tensor, future_steps: int, dt_s: float) -> Tensor:
    """Roll positions forward at constant velocity: xy (B, 2), vel (B, K, 2) → (B, K, T, 2)."""
    t = torch.arange(1, future_steps + 1, dtype=xy.dtype, device=xy.device) * dt_s
    return xy[:, None, None, :] + vel[:, :, None, :] * t[None, None, :, None]


def constant_velocity(batch: BatchLike, future_steps: int, *, dt_s: float = DEFAULT_DT_S) -> Tensor:
    """(B, 1, T, 2) constant-velocity extrapolation of the target, target frame, float32."""
    xy, vel = _start(batch)
    return _extrapolate(xy, vel.unsqueeze(1), future_steps, dt_s)


def constant_velocity_k(
    batch: BatchLike, future_steps: int, k: int = 6, *, dt_s: float = DEFAULT_DT_S
) -> tuple[Tensor, Tensor]:
    """K heading/speed variants of CV (see :data:`CV_VARIANTS`).

    Returns:
        trajectories (B, K, T, 2) target frame float32, confidences (B, K) uniform 1/K.
    """
    if not 1 <= k <= len(CV_VARIANTS):
        raise ValueError(f"k must be in 1..{len(CV_VARIANTS)}, found {k}")
    xy, vel = _start(batch)
    ang = torch.tensor([math.radians(a) for a, _ in CV_VARIANTS[:k]], dtype=vel.dtype)
    fac = torch.tensor([f for _, f in CV_VARIANTS[:k]], dtype=vel.dtype)
    c, s = torch.cos(ang), torch.sin(ang)  # (K,)
    vx, vy = vel[:, None, 0], vel[:, None, 1]  # (B, 1)
    rot = torch.stack([c * vx - s * vy, s * vx + c * vy], dim=-1) * fac[None, :, None]
    traj = _extrapolate(xy, rot, future_steps, dt_s)
    conf = torch.full((xy.shape[0], k), 1.0 / k, dtype=xy.dtype)
    return traj, conf
