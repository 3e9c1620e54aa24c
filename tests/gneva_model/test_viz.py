"""Tests of gneva_model.export.viz: map re-crop and rendered PNGs (fake mixture and untrained model)."""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from gneva_data.errors import GnevaError
from gneva_data.sample import Sample
from gneva_data.testing import random_sample
from gneva_data.types import MAP_ATTR_NAMES, MapElementType
from gneva_model.export.viz import (
    RenderOptions,
    crop_sample_map,
    find_sample_index,
    render_sample,
)

K = 6


def lane_sample(seed: int, sample_id: str = "interaction/val/DR_Test/1/1") -> Sample:
    """A random sample with a structured map: two lanes along +x, borders, curb, crosswalk."""
    rng = np.random.default_rng(seed)
    s = random_sample(rng, num_agents=4, num_polylines=0, sample_id=sample_id)
    x = np.linspace(-40, 60, 26)
    lines: list[tuple[np.ndarray, MapElementType]] = []
    for y, kind in (
        (0.0, MapElementType.LANE_CENTERLINE),
        (3.5, MapElementType.LANE_CENTERLINE),
        (-1.75, MapElementType.LANE_BOUNDARY_SOLID),
        (1.75, MapElementType.LANE_BOUNDARY_DASHED),
        (5.25, MapElementType.LANE_BOUNDARY_SOLID),
        (7.0, MapElementType.CURB),
        (-3.5, MapElementType.LANE_BOUNDARY_VIRTUAL),
    ):
        lines.append((np.stack([x, np.full_like(x, y)], axis=1), kind))
    lines.append((np.array([[25.0, -1.75], [25.0, 5.25]]), MapElementType.STOP_LINE))
    lines.append(
        (np.array([[28.0, -2.0], [28.0, 6.0], [31.0, 6.0], [31.0, -2.0]]), MapElementType.CROSSWALK)
    )
    pts = np.concatenate([p for p, _ in lines]).astype(np.float32)
    offsets = np.concatenate([[0], np.cumsum([len(p) for p, _ in lines])]).astype(np.int32)
    t = s.future_steps
    fut = np.stack([np.linspace(1, 30, t), 0.12 * np.linspace(1, 30, t) ** 1.2 * 0.3], 1)
    return replace(
        s,
        map_points=pts,
        map_offsets=offsets,
        map_type=np.array([k.code for _, k in lines], dtype=np.uint8),
        map_attrs=np.zeros((len(lines), len(MAP_ATTR_NAMES)), np.float32),
        map_element_id=np.arange(len(lines), dtype=np.int64),
        target_future_xy=fut.astype(np.float32),
        target_future_valid=np.ones(t, dtype=bool),
    ).validate()


@dataclass
class FakeMixture:
    """Isotropic Gaussian mixture: weights (B, K), loc (B, K, 2), scale_m."""

    log_weights: torch.Tensor
    loc: torch.Tensor
    scale_m: float = 1.5

    def log_prob(self, x: torch.Tensor) -> torch.Tensor:  # (B, N, 2) -> (B, N)
        d2 = ((x[:, :, None] - self.loc[:, None]) ** 2).sum(-1)  # (B, N, K)
        comp = -0.5 * d2 / self.scale_m**2 - np.log(2 * np.pi * self.scale_m**2)
        return torch.logsumexp(comp + self.log_weights[:, None], dim=-1)


@dataclass
class FakePrediction:
    goals: torch.Tensor
    goal_confidence: torch.Tensor
    trajectories: torch.Tensor
    mixture: FakeMixture
    goal_nll: torch.Tensor | None = None


def fake_predictor(batch: dict[str, Any]) -> FakePrediction:
    """Goals fanned around the true end point; straight paths from the origin to each goal."""
    gt_end = batch["target_future_xy"][:, -1]  # (B, 2)
    b, t = gt_end.shape[0], batch["target_future_xy"].shape[1]
    ang = torch.linspace(-0.5, 0.5, K)
    r = gt_end.norm(dim=-1, keepdim=True)  # (B, 1)
    goals = torch.stack([r * torch.cos(ang), r * torch.sin(ang)], dim=-1)  # (B, K, 2)
    frac = torch.linspace(1 / t, 1, t)[None, None, :, None]
    traj = goals[:, :, None] * frac
    conf = torch.softmax(-ang.abs()[None].repeat(b, 1) * 4, dim=1)
    return FakePrediction(goals, conf, traj, FakeMixture(conf.log(), goals))


def _image_checks(path: Path) -> np.ndarray:
    import matplotlib.image as mpimg

    assert path.stat().st_size > 10_000
    img = mpimg.imread(path)
    assert img.ndim == 3 and float(img[..., :3].var()) > 1e-3  # not a uniform image
    return img


def test_render_sample_with_fake_mixture(tmp_path: Path) -> None:
    ds = [
        lane_sample(0, "interaction/val/DR_Test/1/1"),
        lane_sample(1, "interaction/val/DR_Test/2/5"),
    ]
    out = render_sample(None, ds, ds[1].sample_id, tmp_path / "one.png", predictor=fake_predictor)
    img = _image_checks(out)
    assert img.shape[1] < 1000  # one panel


def test_radius_panel_has_one_subplot_per_radius(tmp_path: Path) -> None:
    ds = [lane_sample(2)]
    seen: list[int] = []

    def counting(batch: dict[str, Any]) -> FakePrediction:
        seen.append(int(batch["map_mask"].sum()))
        return fake_predictor(batch)

    out = render_sample(
        None,
        ds,
        ds[0].sample_id,
        tmp_path / "panel.png",
        RenderOptions(radius_panel=[0, 5, 10, 20]),
        predictor=counting,
    )
    img = _image_checks(out)
    single = _image_checks(
        render_sample(None, ds, ds[0].sample_id, tmp_path / "single.png", predictor=fake_predictor)
    )
    assert img.shape[1] > 3 * single.shape[1]
    assert len(seen) == 4 and seen[0] == 0  # r = 0 keeps no map
    assert seen == sorted(seen) and seen[-1] > seen[1]  # larger radius keeps more


def test_render_real_untrained_model(tmp_path: Path) -> None:
    from gneva_model.config import GnevaConfig
    from gneva_model.nn.model import GNeVA

    torch.manual_seed(0)
    model = GNeVA(GnevaConfig(hidden_size=32, history_steps=10))
    ds = [lane_sample(3)]
    out = render_sample(
        model, ds, ds[0].sample_id, tmp_path / "model.png", RenderOptions(radius_panel=[0, 20])
    )
    _image_checks(out)


def test_unknown_sample_id_is_a_gneva_error(tmp_path: Path) -> None:
    ds = [lane_sample(4)]
    with pytest.raises(GnevaError, match="gneva info"):
        find_sample_index(ds, "interaction/val/DR_Test/99/99")


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), radius=st.floats(0.0, 80.0))
def test_crop_keeps_exactly_the_polylines_with_a_point_within_radius(
    seed: int, radius: float
) -> None:
    s = random_sample(np.random.default_rng(seed))
    c = crop_sample_map(s, radius).validate()
    expected = [
        p
        for p in range(s.num_polylines)
        if radius > 0 and np.linalg.norm(s.polyline(p).astype(np.float64), axis=1).min() <= radius
    ]
    assert c.num_polylines == len(expected)
    for j, p in enumerate(expected):
        np.testing.assert_array_equal(c.polyline(j), s.polyline(p))
        assert c.map_type[j] == s.map_type[p]
        assert c.map_element_id[j] == s.map_element_id[p]
