"""predict(): posterior predictive → candidates → NMS → trajectories; to_world vs FrameTransform."""

from __future__ import annotations

import math

import numpy as np
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from gneva_data.sample import FrameTransform
from gneva_model.evaluation.predict import PredictSettings, last_valid_future, predict, to_world
from gneva_model.nn.distributions import posterior_predictive, predictive_params
from gneva_model.nn.model import SpatialOutput

F64 = torch.float64


class FakeModel:
    """Two well separated components per sample; trajectory = straight line to the goal."""

    def __init__(self, t: int = 5) -> None:
        self.training = True
        self.t = t
        self.modes: list[bool] = []

    def train(self, mode: bool = True) -> FakeModel:
        self.training = mode
        self.modes.append(mode)
        return self

    def __call__(self, batch: dict) -> SpatialOutput:
        b = batch["origin_xy"].shape[0]
        eta = torch.tensor([[20.0, 0.0], [10.0, 8.0]], dtype=F64).expand(b, 2, 2).clone()
        eta[:, :, 0] += torch.arange(b, dtype=F64)[:, None]
        tril = torch.eye(2, dtype=F64).expand(b, 2, 2, 2) * 2.0
        return SpatialOutput(
            eta=eta,
            beta=torch.full((b, 2), 4.0, dtype=F64),
            V_tril=tril.clone(),
            nu=torch.full((b, 2), 6.0, dtype=F64),
            z_logits=torch.tensor([[1.0, 0.0]], dtype=F64).expand(b, 2).clone(),
            context=torch.zeros(b, 3, dtype=F64),
        )

    def trajectory(self, context: torch.Tensor, goals: torch.Tensor) -> torch.Tensor:
        frac = torch.arange(1, self.t + 1, dtype=goals.dtype) / self.t
        return goals[:, :, None, :] * frac[None, None, :, None]


def fake_batch(b: int = 2, t: int = 5) -> dict:
    fut = torch.zeros(b, t, 2, dtype=torch.float32)
    fut[:, :, 0] = torch.linspace(4, 20, t)
    valid = torch.ones(b, t, dtype=torch.bool)
    valid[0, -2:] = False  # sample 0: last valid step is t − 3
    return {
        "origin_xy": torch.tensor([[100.0, -50.0]] * b, dtype=F64),
        "heading_rad": torch.tensor([0.3] * b, dtype=F64),
        "target_future_xy": fut,
        "target_future_valid": valid,
        "has_future": torch.ones(b, dtype=torch.bool),
    }


def test_predict_with_fake_model() -> None:
    model = FakeModel()
    batch = fake_batch()
    pred = predict(model, batch, PredictSettings(k=6, nms_grid=((2.0, 0.0),)))  # the paper's NMS
    assert model.modes[0] is False and model.training is True  # eval inside, restored after
    assert pred.goals.shape == (2, 6, 2) and pred.trajectories.shape == (2, 6, 5, 2)
    assert pred.goal_valid.all()
    assert torch.allclose(pred.goal_confidence.sum(-1), torch.ones(2, dtype=F64))
    assert bool((pred.goal_confidence[:, 1:] <= pred.goal_confidence[:, :-1] + 1e-12).all())
    # goals ≥ 2r apart (γ = 0)
    d = torch.cdist(pred.goals, pred.goals) + torch.eye(6, dtype=F64) * 1e9
    assert float(d.min()) >= 4.0 - 1e-9
    # the first goal is the higher-weight component's mode (its location, a candidate)
    out = model(batch)
    assert torch.allclose(pred.goals[:, 0], out.eta[:, 0])
    # trajectories end at the goals
    assert torch.allclose(pred.trajectories[:, :, -1], pred.goals)
    # confidences = density of the goals normalised over the K
    lp = pred.mixture.log_prob(pred.goals)
    assert torch.allclose(pred.goal_confidence, torch.softmax(lp, -1))
    # goal NLL at the last valid step (sample 0: step 2, sample 1: step 4)
    assert pred.goal_nll is not None
    gt = torch.stack([batch["target_future_xy"][0, 2], batch["target_future_xy"][1, 4]]).to(F64)
    ref = -pred.mixture.log_prob(gt[:, None])[:, 0]
    assert torch.allclose(pred.goal_nll, ref)


def test_predict_goal_nll_none_or_nan_without_future() -> None:
    batch = fake_batch()
    batch["has_future"] = torch.tensor([True, False])
    pred = predict(FakeModel(), batch)
    assert pred.goal_nll is not None
    assert math.isfinite(float(pred.goal_nll[0])) and math.isnan(float(pred.goal_nll[1]))
    batch["has_future"] = torch.tensor([False, False])
    assert predict(FakeModel(), batch).goal_nll is None
    del batch["target_future_xy"]
    assert predict(FakeModel(), batch).goal_nll is None


def test_last_valid_future() -> None:
    batch = fake_batch(3)
    batch["target_future_valid"][2] = False
    goal, idx, has = last_valid_future(batch)
    assert idx.tolist() == [2, 4, 0] and has.tolist() == [True, True, False]
    assert torch.equal(goal[2], torch.zeros(2))
    assert torch.equal(goal[0], batch["target_future_xy"][0, 2])


def test_predictive_scale_formula() -> None:
    out = FakeModel()(fake_batch(1))
    _, scale_tril, dof = predictive_params(out.eta, out.beta, out.V_tril, out.nu)
    # V = 4 I, β = 4, ν = 6: Σ = (1 + 4) / (4 · 5) · I / 4 = I / 16
    cov = scale_tril @ scale_tril.transpose(-1, -2)
    assert torch.allclose(cov, torch.eye(2, dtype=F64) / 16)
    assert torch.all(dof == 5.0)
    mix = posterior_predictive(out)
    assert torch.allclose(mix.log_weights.exp().sum(-1), torch.ones(1, dtype=F64))


@settings(max_examples=40, deadline=None)
@given(
    heading=st.floats(-math.pi, math.pi),
    ox=st.floats(-1e4, 1e4),
    oy=st.floats(-1e4, 1e4),
    seed=st.integers(0, 1000),
)
def test_to_world_matches_frame_transform(heading: float, ox: float, oy: float, seed: int) -> None:
    rng = np.random.default_rng(seed)
    pts = rng.normal(size=(1, 3, 4, 2)) * 30
    batch = {
        "origin_xy": torch.tensor([[ox, oy]], dtype=F64),
        "heading_rad": torch.tensor([heading], dtype=F64),
    }
    ft = FrameTransform(np.array([ox, oy]), heading)
    world = to_world(torch.tensor(pts, dtype=torch.float32), batch)
    assert world.dtype == F64
    ref = ft.points_to_world(pts.astype(np.float32)[0])
    np.testing.assert_allclose(world[0].numpy(), ref, atol=1e-9)
    # round trip back to the target frame
    np.testing.assert_allclose(ft.points_to_target(world[0].numpy()), pts[0], atol=1e-3)


def test_to_world_batched_per_sample() -> None:
    batch = {
        "origin_xy": torch.tensor([[1.0, 2.0], [0.0, 0.0]], dtype=F64),
        "heading_rad": torch.tensor([math.pi / 2, 0.0], dtype=F64),
    }
    pts = torch.tensor([[[1.0, 0.0]], [[3.0, 4.0]]])
    w = to_world(pts, batch)
    # heading 90°: target +x points along world +y
    assert torch.allclose(w, torch.tensor([[[1.0, 3.0]], [[3.0, 4.0]]], dtype=F64), atol=1e-12)


def test_predict_with_real_gneva_model() -> None:
    from gneva_data.dataset import collate
    from gneva_data.testing import random_sample
    from gneva_model.config import GnevaConfig
    from gneva_model.nn.model import GNeVA

    rng = np.random.default_rng(0)
    batch = collate([random_sample(rng, history_steps=10, future_steps=30) for _ in range(3)])
    torch.manual_seed(0)
    model = GNeVA(GnevaConfig(hidden_size=32, history_steps=10, future_steps=30))
    pred = predict(model, batch)
    assert pred.trajectories.shape == (3, 6, 30, 2)
    assert torch.isfinite(pred.goal_confidence).all() and pred.goal_nll is not None
    assert torch.allclose(pred.goal_confidence.sum(-1), torch.ones(3))


def test_the_nms_grid_gives_what_predict_gives_per_setting() -> None:
    from gneva_data.dataset import collate
    from gneva_data.testing import random_sample
    from gneva_model.config import GnevaConfig
    from gneva_model.evaluation.predict import predict_nms_grid
    from gneva_model.nn.model import GNeVA

    rng = np.random.default_rng(1)
    batch = collate([random_sample(rng, history_steps=10, future_steps=30) for _ in range(4)])
    torch.manual_seed(0)
    model = GNeVA(GnevaConfig(hidden_size=32, history_steps=10, future_steps=30))
    grid = ((1.0, 0.0), (2.0, 0.25), (0.5, 0.5))
    for eps in (1.0, 0.1):
        preds = predict_nms_grid(model, batch, PredictSettings(nms_grid=grid, road_weight=eps))
        assert len(preds) == len(grid)
        for (r, g), p in zip(grid, preds):
            want = predict(model, batch, PredictSettings(nms_grid=((r, g),), road_weight=eps))
            for name in ("goals", "goal_confidence", "goal_valid", "trajectories", "goal_nll"):
                assert torch.equal(getattr(p, name), getattr(want, name)), (eps, r, g, name)
        # the settings differ in their goals (else the grid would test nothing)
        assert not torch.equal(preds[0].goals, preds[1].goals)
