"""Constant-velocity baselines."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from gneva_model.evaluation import baselines
from gneva_model.metrics import min_ade, min_fde


def straight_line_batch(vel_xy: np.ndarray, t: int = 30, h: int = 10, dt: float = 0.1) -> dict:
    """Targets moving at constant velocity (B, 2) through the origin at the last history step."""
    b = vel_xy.shape[0]
    steps_hist = np.arange(-h + 1, 1) * dt  # (H,) ending at 0
    steps_fut = np.arange(1, t + 1) * dt
    hist = steps_hist[None, :, None] * vel_xy[:, None]
    fut = steps_fut[None, :, None] * vel_xy[:, None]
    return {
        "agent_xy": torch.tensor(hist[:, None], dtype=torch.float32),  # (B, 1, H, 2)
        "agent_vel": torch.tensor(np.repeat(vel_xy[:, None, None], h, 2), dtype=torch.float32),
        "target_future_xy": torch.tensor(fut, dtype=torch.float32),
        "target_future_valid": torch.ones(b, t, dtype=torch.bool),
    }


@pytest.mark.parametrize(
    "vel",
    [
        pytest.param([[8.0, 0.0]], id="along_x"),
        pytest.param([[3.0, -4.0], [0.0, 0.0], [-1.5, 2.5]], id="mixed_batch"),
    ],
)
def test_constant_velocity_straight_line_is_exact(vel: list[list[float]]) -> None:
    batch = straight_line_batch(np.array(vel))
    pred = baselines.constant_velocity(batch, 30)
    assert pred.shape == (len(vel), 1, 30, 2)
    assert np.nanmax(min_ade(pred, batch["target_future_xy"])) < 1e-5
    assert np.nanmax(min_fde(pred, batch["target_future_xy"])) < 1e-5


def test_constant_velocity_uses_last_history_step() -> None:
    batch = straight_line_batch(np.array([[1.0, 0.0]]))
    batch["agent_xy"][0, 0, -1] = torch.tensor([5.0, 1.0])
    batch["agent_vel"][0, 0, -1] = torch.tensor([0.0, 2.0])
    pred = baselines.constant_velocity(batch, 3)
    expected = [[5.0, 1.2], [5.0, 1.4], [5.0, 1.6]]  # 2 m/s * 0.1 s per step along +y
    assert torch.allclose(pred[0, 0], torch.tensor(expected))
    pred20 = baselines.constant_velocity(batch, 2, dt_s=0.5)
    assert torch.allclose(pred20[0, 0], torch.tensor([[5.0, 2.0], [5.0, 3.0]]))


def test_constant_velocity_k_variants() -> None:
    batch = straight_line_batch(np.array([[10.0, 0.0], [0.0, -5.0]]))
    traj, conf = baselines.constant_velocity_k(batch, 30, k=6)
    assert traj.shape == (2, 6, 30, 2) and conf.shape == (2, 6)
    assert torch.allclose(conf, torch.full((2, 6), 1 / 6))
    # mode 0 is plain CV → exact on straight lines
    assert torch.allclose(traj[:, 0], baselines.constant_velocity(batch, 30)[:, 0])
    # final points: speed 10 m/s × 3 s = 30 m rotated / scaled per variant
    end = traj[0, :, -1]
    for j, (deg, fac) in enumerate(baselines.CV_VARIANTS[:6]):
        a = math.radians(deg)
        want = torch.tensor([30 * fac * math.cos(a), 30 * fac * math.sin(a)])
        assert torch.allclose(end[j], want, atol=1e-4), (j, end[j], want)
    # symmetric heading variants mirror each other across the heading direction
    assert torch.allclose(end[1, 1], -end[2, 1]) and torch.allclose(end[1, 0], end[2, 0])
    with pytest.raises(ValueError, match="k must be"):
        baselines.constant_velocity_k(batch, 30, k=0)
