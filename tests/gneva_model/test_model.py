"""Tests of the GNeVA network on random batches: shapes, constraints, empty maps, single
agents, padding / permutation invariance, gradient flow per training stage."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from gneva_data.batch import AGENT_KEYS, MAP_KEYS
from gneva_data.dataset import collate
from gneva_data.testing import random_sample
from gneva_model.config import GnevaConfig
from gneva_model.nn.distributions import spatial_loss
from gneva_model.nn.model import GNeVA, SpatialOutput, cholesky_2x2
from gneva_model.training.train import goal_from_future, trajectory_loss

SMALL = GnevaConfig(hidden_size=32, num_heads=4, future_steps=30)


def _model(config: GnevaConfig = SMALL, seed: int = 0) -> GNeVA:
    torch.manual_seed(seed)
    return GNeVA(config).eval()


def _batch(seed: int, n: int, **kwargs: int) -> dict:
    rng = np.random.default_rng(seed)
    return collate([random_sample(rng, **kwargs) for _ in range(n)])


def _check_output(out: SpatialOutput, b: int, c: int, f: int) -> None:
    assert out.eta.shape == (b, c, 2)
    assert out.beta.shape == (b, c) and out.nu.shape == (b, c) and out.z_logits.shape == (b, c)
    assert out.V_tril.shape == (b, c, 2, 2) and out.context.shape == (b, f)
    for t in (out.eta, out.beta, out.V_tril, out.nu, out.z_logits, out.context):
        assert torch.isfinite(t).all()
    assert (out.beta > 0).all()
    assert (out.nu > 1).all()  # ν > D − 1 with D = 2
    assert torch.all(out.V_tril[..., 0, 1] == 0)
    assert (torch.diagonal(out.V_tril, dim1=-2, dim2=-1) > 0).all()


@pytest.mark.parametrize(
    "kwargs",
    [
        pytest.param({}, id="random"),
        pytest.param({"num_polylines": 0}, id="empty-map"),
        pytest.param({"num_agents": 1}, id="single-agent"),
        pytest.param({"num_agents": 1, "num_polylines": 0}, id="target-only"),
    ],
)
def test_forward_shapes_and_constraints(kwargs: dict) -> None:
    batch = _batch(3, 5, **kwargs)
    model = _model()
    _check_output(model(batch), 5, SMALL.num_components, SMALL.hidden_size)


def test_default_config_forward() -> None:
    model = _model(GnevaConfig())
    _check_output(model(_batch(0, 2)), 2, 6, 128)
    assert model.num_parameters() == sum(p.numel() for p in model.parameters())


def test_num_parameters_trainable_only() -> None:
    model = _model()
    traj = sum(p.numel() for p in model.trajectory_parameters())
    for p in model.spatial_parameters():
        p.requires_grad_(False)
    assert model.num_parameters(trainable_only=True) == traj
    assert 0 < traj < model.num_parameters()


def _rows(out: SpatialOutput, i: int) -> list[torch.Tensor]:
    return [out.eta[i], out.beta[i], out.V_tril[i], out.nu[i], out.z_logits[i], out.context[i]]


def test_padding_invariance_alone_vs_batched() -> None:
    """A sample's output does not depend on the other samples padding A and P."""
    rng = np.random.default_rng(7)
    small = random_sample(rng, num_agents=2, num_polylines=3)
    big = [random_sample(rng, num_agents=12, num_polylines=30) for _ in range(2)]
    model = _model()
    alone = model(collate([small]))
    batched = model(collate([big[0], small, big[1]]))
    for a, b in zip(_rows(alone, 0), _rows(batched, 1)):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)


def test_permutation_invariance_of_others_and_map() -> None:
    rng = np.random.default_rng(11)
    s = random_sample(rng, num_agents=6, num_polylines=8)
    batch = collate([s])
    perm_a = torch.tensor([0, 3, 5, 1, 4, 2])  # target stays row 0
    perm_p = torch.randperm(batch["map_mask"].shape[1], generator=torch.Generator().manual_seed(0))
    permuted = dict(batch)
    for key in AGENT_KEYS:
        permuted[key] = batch[key][:, perm_a]
    for key in MAP_KEYS:
        permuted[key] = batch[key][:, perm_p]
    model = _model()
    for a, b in zip(_rows(model(batch), 0), _rows(model(permuted), 0)):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)


def test_masked_map_equals_no_map() -> None:
    rng = np.random.default_rng(5)
    s = random_sample(rng, num_agents=4, num_polylines=6)
    batch = collate([s])
    masked = dict(batch)
    masked["map_mask"] = torch.zeros_like(batch["map_mask"])
    masked["map_points"] = torch.randn_like(batch["map_points"]) * 100
    nomap = collate([random_sample(np.random.default_rng(5), num_agents=4, num_polylines=0)])
    nomap["agent_type"] = batch["agent_type"]  # drawn after the map: the rng streams differ
    model = _model()
    out_masked = model(masked)
    for key in ("agent_xy", "agent_vel", "agent_heading"):
        assert torch.equal(nomap[key], batch[key])
    for a, b in zip(_rows(out_masked, 0), _rows(model(nomap), 0)):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)


def test_map_changes_the_output() -> None:
    """Sanity: the invariance tests are not vacuous (the map is actually used)."""
    batch = _batch(2, 1, num_polylines=5)
    moved = dict(batch)
    moved["map_points"] = batch["map_points"] + 3.0
    model = _model()
    assert not torch.allclose(model(batch).eta, model(moved).eta)


def test_interaction_branch_uses_only_agents_seen_at_last_step() -> None:
    batch = _batch(4, 1, num_agents=3, num_polylines=0)
    batch["agent_valid"][0, 1, -1] = False  # agent 1 not observed at H: invisible to interaction
    model = _model()
    base = model(batch)
    moved = dict(batch)
    moved["agent_xy"] = batch["agent_xy"].clone()
    moved["agent_xy"][0, 1, :-1] += 5.0
    out = model(moved)
    # V, ν come from the interaction branch only; η from the context branch, which sees agent 1.
    torch.testing.assert_close(out.V_tril, base.V_tril)
    torch.testing.assert_close(out.nu, base.nu)
    assert not torch.allclose(out.eta, base.eta)


def test_trajectory_shape_and_goal_endpoint() -> None:
    model = _model()
    context = torch.randn(3, SMALL.hidden_size)
    goals = torch.randn(3, 6, 2) * 20
    traj = model.trajectory(context, goals)
    assert traj.shape == (3, 6, SMALL.future_steps, 2)
    torch.testing.assert_close(traj[:, :, -1], goals)
    assert not torch.allclose(traj[:, :, 0], goals)


def test_cholesky_2x2_positive_diagonal() -> None:
    raw = torch.tensor([[-30.0, 0.0], [5.0, 2.0]])
    off = torch.tensor([1.5, -2.0])
    tril = cholesky_2x2(raw, off, 1e-4)
    assert (torch.diagonal(tril, dim1=-2, dim2=-1) >= 1e-4).all()
    torch.testing.assert_close(tril[:, 1, 0], off)
    assert torch.all(tril[:, 0, 1] == 0)


def _grads(model: GNeVA) -> dict[str, torch.Tensor | None]:
    return {n: p.grad for n, p in model.named_parameters()}


def _spatial_backward(model: GNeVA, batch: dict) -> None:
    """Backpropagate the stage-1 loss of ``batch`` with the trajectory network frozen."""
    for p in model.trajectory_parameters():
        p.requires_grad_(False)
    goal, has = goal_from_future(batch)
    loss, _ = spatial_loss(goal, model(batch), model.prior, has)
    loss.backward()


def test_stage1_gradients_reach_all_spatial_parameters() -> None:
    model = _model()
    model.train()
    _spatial_backward(model, _batch(1, 8))
    for name, grad in _grads(model).items():
        if name.startswith("trajectory_net."):
            assert grad is None, name
        else:
            assert grad is not None and torch.isfinite(grad).all(), name
            assert grad.abs().sum() > 0, name


def test_stage2_gradients_reach_only_the_trajectory_network() -> None:
    model = _model()
    for p in model.spatial_parameters():
        p.requires_grad_(False)
    batch = _batch(1, 8)
    goal, _ = goal_from_future(batch)
    with torch.no_grad():
        context = model(batch).context
    traj = model.trajectory(context, goal.unsqueeze(1))[:, 0]
    loss, logs = trajectory_loss(traj, batch, 1.0)
    loss.backward()
    assert logs["ade_m"] > 0
    for name, grad in _grads(model).items():
        if name.startswith("trajectory_net."):
            assert grad is not None and grad.abs().sum() > 0, name
        else:
            assert grad is None, name


def test_every_spatial_parameter_is_in_the_graph_without_a_map() -> None:
    """DistributedDataParallel needs every trainable parameter in each step's graph, also for
    a batch with no map: unused map parameters get zero (not missing) gradients."""
    model = _model()
    _spatial_backward(model, _batch(2, 3, num_polylines=0))
    for name, p in model.named_parameters():
        if name.startswith("trajectory_net."):
            continue
        assert p.grad is not None, name
        if name.startswith("map_encoder."):
            assert torch.all(p.grad == 0), name


# ------------------------------------------------------------------ causal structure
def test_V_and_nu_do_not_depend_on_the_map_eta_does() -> None:
    """docs/design.md: η, β come from the context branch (map + agents); V, ν from the
    interaction branch (agents at step H only), so moving the map changes η but not V, ν."""
    batch = _batch(7, 3, num_agents=5, num_polylines=8)
    moved = dict(batch)
    moved["map_points"] = batch["map_points"] * 1.5 + 4.0
    moved["map_type"] = torch.flip(batch["map_type"], dims=[1])
    model = _model()
    a, b = model(batch), model(moved)
    assert torch.equal(a.V_tril, b.V_tril) and torch.equal(a.nu, b.nu)
    assert not torch.allclose(a.eta, b.eta)


@pytest.mark.parametrize("head", ["gneva", "regression"])
def test_no_output_sees_the_future(head: str) -> None:
    """Every output (η, β, V, ν, the z-proxy logits, the context; the regression goals) is
    unchanged when only the batch's future fields change."""
    from gneva_model.nn.model import build_model

    batch = _batch(8, 4, num_agents=4, num_polylines=5)
    future = dict(batch)
    for key in ("target_future_xy", "target_future_vel", "target_future_heading"):
        future[key] = torch.randn_like(batch[key]) * 50
    future["target_future_valid"] = ~batch["target_future_valid"]
    torch.manual_seed(0)
    model = build_model(GnevaConfig(hidden_size=32, num_heads=4, head=head)).eval()
    a, b = model(batch), model(future)
    fields = ("eta", "beta", "V_tril", "nu", "z_logits", "context")
    if head == "regression":
        fields = ("goals", "logits", "context")
    for name in fields:
        assert torch.equal(getattr(a, name), getattr(b, name)), name


# ------------------------------------------------------------------ regression comparator
def test_regression_head_shapes_and_wta_loss() -> None:
    from gneva_model.nn.model import GoalRegressor, build_model, regression_loss

    torch.manual_seed(0)
    model = build_model(GnevaConfig(hidden_size=32, num_heads=4, head="regression"))
    assert isinstance(model, GoalRegressor) and model.head_name == "regression"
    batch = _batch(9, 5)
    out = model(batch)
    assert out.goals.shape == (5, 6, 2) and out.logits.shape == (5, 6)
    goal, has = goal_from_future(batch)
    loss, logs = regression_loss(goal, out, has)
    # winner-takes-all: only the closest goal of each sample gets a regression gradient
    loss.backward()
    assert torch.isfinite(loss) and logs["min_fde_m"] >= 0
    best = (out.goals - goal[:, None]).norm(dim=-1).argmin(-1)
    goals = out.goals.detach().requires_grad_(True)
    out2 = type(out)(goals=goals, logits=out.logits.detach(), context=out.context.detach())
    (grad,) = torch.autograd.grad(regression_loss(goal, out2, has)[0], goals)
    nonzero = grad.abs().sum(-1) > 0  # (B, K)
    assert torch.equal(nonzero.float().argmax(-1), best) and (nonzero.sum(-1) <= 1).all()


def test_regression_loss_reaches_zero_at_the_truth() -> None:
    from gneva_model.nn.model import RegressionOutput, regression_loss

    goal = torch.tensor([[3.0, -1.0], [10.0, 2.0]])
    goals = torch.zeros(2, 6, 2)
    goals[0, 2], goals[1, 5] = goal[0], goal[1]
    logits = torch.full((2, 6), -30.0)
    logits[0, 2] = logits[1, 5] = 30.0
    loss, logs = regression_loss(goal, RegressionOutput(goals, logits, torch.zeros(2, 4)))
    assert loss.item() == pytest.approx(0.0, abs=1e-6) and logs["min_fde_m"] == 0.0


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("kl_weight", -0.1, "kl_weight must be >= 0"),
        ("assignment", "closest", "assignment must be one of"),
    ],
    ids=["negative-kl-weight", "unknown-assignment"],
)
def test_density_options_are_validated(field: str, value: object, message: str) -> None:
    from gneva_model.config import ConfigError

    with pytest.raises(ConfigError, match=message):
        GnevaConfig(**{field: value}).validate()


def test_training_uses_the_configured_density_options() -> None:
    from gneva_model.nn.model import build_model
    from gneva_model.training.train import spatial_objective

    cfg = GnevaConfig.from_dict({**SMALL.to_dict(), "kl_weight": 0.3, "assignment": "nearest"})
    torch.manual_seed(0)
    model = build_model(cfg)
    batch = _batch(1, 8)
    goal, has = goal_from_future(batch)
    loss, _ = spatial_objective(model, batch, goal, has)
    expected, _ = spatial_loss(
        goal, model(batch), model.prior, has, kl_weight=0.3, assignment="nearest"
    )
    paper, _ = spatial_loss(goal, model(batch), model.prior, has)
    assert torch.isclose(loss, expected)
    assert not torch.isclose(loss, paper)


# ------------------------------------------------------------------ lane-anchored means
LANES = GnevaConfig(
    hidden_size=32, num_heads=4, future_steps=30, goal_means="lanes", goal_anchor="origin"
)


def _segments(*lanes: tuple[tuple[float, float], tuple[float, float]], n: int = 5) -> tuple:
    """(1, S, 2) start / end points of straight lanes, each cut into n segments."""
    starts, ends = [], []
    for (x0, y0), (x1, y1) in lanes:
        xs, ys = torch.linspace(x0, x1, n + 1), torch.linspace(y0, y1, n + 1)
        pts = torch.stack([xs, ys], dim=-1)
        starts.append(pts[:-1])
        ends.append(pts[1:])
    return torch.cat(starts)[None], torch.cat(ends)[None]


@pytest.mark.parametrize(
    ("mu", "expected", "lane_ok"),
    [
        pytest.param((20.0, 3.0), (20.0, 0.0), (True, True), id="nearer-the-first-lane"),
        pytest.param((20.0, 7.0), (20.0, 10.0), (True, True), id="nearer-the-second-lane"),
        pytest.param((60.0, -1.0), (50.0, 0.0), (True, True), id="past-the-end"),
        pytest.param((20.0, 3.0), (20.0, 10.0), (False, True), id="first-lane-masked"),
        pytest.param((20.0, 3.0), (0.0, 0.0), (False, False), id="no-lane"),
    ],
)
def test_snap_to_lanes_projects_onto_the_nearest_valid_lane(
    mu: tuple, expected: tuple, lane_ok: tuple
) -> None:
    """docs/design.md "Density options": the anchor is the soft projection onto the nearest
    valid segment (a lane along y = 0 and one along y = 10, x from 0 to 50 m)."""
    from gneva_model.nn.model import snap_to_lanes

    start, end = _segments(((0.0, 0.0), (50.0, 0.0)), ((0.0, 10.0), (50.0, 10.0)))
    valid = torch.tensor([lane_ok[0]] * 5 + [lane_ok[1]] * 5)[None]
    anchors, weights = snap_to_lanes(torch.tensor([[mu]]), start, end, valid, torch.tensor(1.0))
    assert torch.allclose(anchors[0, 0], torch.tensor(expected), atol=1e-3)
    assert torch.all(weights[~valid.unsqueeze(1).expand_as(weights)] == 0)
    assert float(weights.sum()) == pytest.approx(float(any(lane_ok)), abs=1e-5)


def test_snap_slides_along_a_lane_and_not_across_it() -> None:
    """d anchor / d μ is the lane direction's projector: 1 along the lane, 0 across it."""
    from gneva_model.nn.model import snap_to_lanes

    start, end = _segments(((0.0, 0.0), (30.0, 30.0)))  # a diagonal lane
    mu = torch.tensor([[[10.0, 14.0]]], requires_grad=True)
    jac = torch.stack(
        [
            torch.autograd.grad(
                snap_to_lanes(
                    mu, start, end, torch.ones(1, 5, dtype=torch.bool), torch.tensor(1.0)
                )[0][0, 0, i],
                mu,
            )[0][0, 0]
            for i in range(2)
        ]
    )
    along, across = torch.tensor([1.0, 1.0]) / 2**0.5, torch.tensor([1.0, -1.0]) / 2**0.5
    assert torch.allclose(jac @ along, along, atol=1e-4)
    assert torch.allclose(jac @ across, torch.zeros(2), atol=1e-4)


@given(
    mu=st.lists(st.floats(-80, 80), min_size=2, max_size=2),
    seed=st.integers(0, 10**6),
    scale=st.floats(0.2, 20.0),
)
@settings(max_examples=60, deadline=None)
def test_snapped_points_lie_in_the_lanes_bounding_box(mu: list, seed: int, scale: float) -> None:
    from gneva_model.nn.model import snap_to_lanes

    g = torch.Generator().manual_seed(seed)
    start = torch.randn(1, 7, 2, generator=g) * 20
    end = start + torch.randn(1, 7, 2, generator=g) * 5
    valid = torch.rand(1, 7, generator=g) > 0.3
    valid[0, 0] = True
    a, _ = snap_to_lanes(torch.tensor([[mu]]), start, end, valid, torch.tensor(scale))
    pts = torch.cat([start[valid], end[valid]])
    assert torch.all(a[0, 0] >= pts.min(0).values - 1e-4)
    assert torch.all(a[0, 0] <= pts.max(0).values + 1e-4)


@pytest.mark.parametrize(
    "kwargs",
    [
        pytest.param({}, id="random"),
        pytest.param({"num_polylines": 0}, id="empty-map"),
        pytest.param({"num_agents": 1, "num_polylines": 3}, id="few-pieces"),
    ],
)
def test_lane_means_forward_shapes_and_constraints(kwargs: dict) -> None:
    batch = _batch(3, 5, **kwargs)
    _check_output(_model(LANES)(batch), 5, LANES.num_components, LANES.hidden_size)


def test_lane_means_sit_on_the_centerlines_plus_a_bounded_offset() -> None:
    """η_c = snap(μ_c) + 2 m · tanh(·): the snapped point lies among the scene's centerline
    points (all its map points when it has none; 0 without a map), η within 2 m of it."""
    from gneva_model.nn.model import (
        _ANCHOR_MAP_CODES,
        ANCHOR_OFFSET_SCALE_M,
        ANCHOR_SNAP_SCALE_M,
        snap_to_lanes,
    )

    batch = _batch(11, 12, num_polylines=6)
    batch["map_mask"][-1] = False  # a scene without a map
    model = _model(LANES)
    ctx, _ = model.encode(batch)
    mu = LANES.goal_scale_m * model.eta_head(ctx).view(12, LANES.num_components, 2)
    assert model.lane_anchors is not None
    eta, anchors = model.lane_anchors(mu, ctx, batch)
    assert torch.allclose(model(batch).eta, eta)
    assert torch.all((eta - anchors).abs() <= ANCHOR_OFFSET_SCALE_M)
    valid = batch["map_point_valid"] & batch["map_mask"].unsqueeze(-1)
    seg = valid[..., :-1] & valid[..., 1:]
    lane = seg & torch.isin(batch["map_type"], torch.tensor(_ANCHOR_MAP_CODES)).unsqueeze(-1)
    branches = set()
    for i in range(12):
        if not bool(seg[i].any()):
            assert torch.all(anchors[i] == 0)
            branches.add("none")
            continue
        use = lane[i] if bool(lane[i].any()) else seg[i]
        branches.add("lane" if bool(lane[i].any()) else "fallback")
        start, end = batch["map_points"][i][:, :-1][use], batch["map_points"][i][:, 1:][use]
        pts = torch.cat([start, end])
        assert torch.all(anchors[i] >= pts.min(0).values - 1e-4)
        assert torch.all(anchors[i] <= pts.max(0).values + 1e-4)
        # exactly the snap onto those segments (and no others)
        want, _ = snap_to_lanes(
            mu[i : i + 1],
            start[None],
            end[None],
            torch.ones(1, len(start), dtype=torch.bool),
            torch.tensor(ANCHOR_SNAP_SCALE_M),
        )
        assert torch.allclose(anchors[i], want[0], atol=1e-4)
    assert branches == {"none", "lane", "fallback"}  # every branch was exercised
    # the paper's head is untouched by the option
    assert _model(SMALL).lane_anchors is None


def test_the_snap_is_straight_through() -> None:
    """Value on the lanes, gradient of the paper's head: d η / d μ = I (docs/design.md)."""
    batch = _batch(2, 3, num_polylines=6)
    batch["map_type"][:] = 0
    model = _model(LANES)
    assert model.lane_anchors is not None
    mu = (torch.randn(3, LANES.num_components, 2) * 10).requires_grad_(True)
    ctx = torch.randn(3, LANES.hidden_size)
    for axis in range(2):
        eta, anchors = model.lane_anchors(mu, ctx, batch)
        (grad,) = torch.autograd.grad(eta[..., axis].sum(), mu)
        expected = torch.zeros_like(mu)
        expected[..., axis] = 1.0
        assert torch.allclose(grad, expected)
    assert not torch.allclose(anchors, mu)  # and the value did move onto the lanes


@pytest.mark.parametrize("num_polylines", [8, 0], ids=["map", "no-map"])
def test_lane_means_gradients_reach_every_spatial_parameter(num_polylines: int) -> None:
    model = _model(LANES)
    model.train()
    _spatial_backward(model, _batch(1, 8, num_polylines=num_polylines))
    for name, p in model.named_parameters():
        if name.startswith("trajectory_net."):
            continue
        assert p.grad is not None and torch.isfinite(p.grad).all(), name
        if name.startswith(("lane_anchors.", "eta_head.")):
            assert p.grad.abs().sum() > 0, name


def test_lane_means_learn_to_reach_the_goals() -> None:
    """A few optimiser steps on one batch bring the nearest lane-anchored mean onto goals that
    lie on a lane (a map point of each scene; the random samples' own goals are off the map)."""
    torch.manual_seed(0)
    model = GNeVA(LANES)
    batch = _batch(4, 6, num_polylines=12)
    batch["map_type"][:] = 0  # every piece a lane centerline
    goal, has = goal_from_future(batch)
    for i in range(6):
        pts = batch["map_points"][i][batch["map_point_valid"][i] & batch["map_mask"][i, :, None]]
        goal[i] = pts[len(pts) // 2]
    opt = torch.optim.Adam(model.spatial_parameters(), lr=1e-2)

    def err() -> float:
        with torch.no_grad():
            eta = model(batch).eta
        return float((eta - goal.unsqueeze(1)).norm(dim=-1).min(1).values[has].mean())

    before = err()
    for _ in range(40):
        opt.zero_grad()
        loss, _ = spatial_loss(goal, model(batch), model.prior, has)
        loss.backward()
        opt.step()
    assert err() < 0.4 * before  # measured: 14.6 m → 4.9 m (the paper's head: → 4.9 m)


def test_unknown_goal_means_is_refused() -> None:
    from gneva_model.config import ConfigError

    with pytest.raises(ConfigError, match="goal_means must be one of"):
        GnevaConfig(goal_means="lane").validate()


# ------------------------------------------------------------------ constant-velocity anchor
VELOCITY = GnevaConfig(hidden_size=32, num_heads=4, future_steps=30, goal_anchor="velocity")


def _cv_goal(batch: dict, future_steps: int = 30) -> torch.Tensor:
    """x_H + v_H · T · 0.1 s of the target, computed here independently of the model."""
    xy, vel = batch["agent_xy"][:, 0, -1], batch["agent_vel"][:, 0, -1]
    vel = vel * batch["agent_valid"][:, 0, -1:].to(vel.dtype)
    return xy + vel * (0.1 * future_steps)


def _ca_goal(batch: dict, future_steps: int = 30) -> torch.Tensor:
    """The ``acceleration`` anchor, one target at a time in plain Python (docs/design.md)."""
    out = []
    t = 0.1 * future_steps
    for valid, vel, xy in zip(
        batch["agent_valid"][:, 0], batch["agent_vel"][:, 0], batch["agent_xy"][:, 0, -1]
    ):
        steps = [h for h in range(len(valid)) if valid[h]]
        if not valid[-1]:
            out.append(xy.clone())
            continue
        s = float(vel[-1].norm())
        span = (len(valid) - 1 - steps[0]) * 0.1
        a = (s - float(vel[steps[0]].norm())) / span if span > 0 else 0.0
        a = max(-3.0, min(3.0, a))
        d = max(s * t + 0.5 * 0.5 * a * t * t, 0.0)
        out.append(xy + vel[-1] / max(s, 1e-6) * d)
    return torch.stack(out)


def _zero_goal_heads(model: torch.nn.Module) -> None:
    """Make the goal MLPs output 0 (their last layer zeroed): what is left is the anchor."""
    for name in ("eta_head", "goal_head"):
        head = getattr(model, name, None)
        if head is not None:
            last = [m for m in head.modules() if isinstance(m, torch.nn.Linear)][-1]
            torch.nn.init.zeros_(last.weight)
            torch.nn.init.zeros_(last.bias)


@pytest.mark.parametrize("head", ["gneva", "regression"])
@pytest.mark.parametrize("anchor", ["origin", "velocity", "acceleration"])
def test_goals_are_measured_from_the_anchor(head: str, anchor: str) -> None:
    from gneva_model.nn.model import build_model

    torch.manual_seed(0)
    model = build_model(
        GnevaConfig.from_dict({**SMALL.to_dict(), "head": head, "goal_anchor": anchor})
    )
    _zero_goal_heads(model)
    batch = _batch(3, 6)
    # a history whose velocities differ per step: the anchor must use the last one
    batch["agent_vel"][:, 0] = torch.randn_like(batch["agent_vel"][:, 0]) * 5.0
    batch["agent_valid"][1, 0, -1] = False  # unobserved last step: zero velocity
    # target 2 speeds up by 1 m/s² from its first observed step (the steps before are ignored)
    h = batch["agent_vel"].shape[2]
    ramp = 6.0 + 0.1 * torch.arange(h, dtype=torch.float32)
    batch["agent_vel"][2, 0] = torch.stack([ramp * 0.6, ramp * 0.8], dim=-1)
    batch["agent_vel"][2, 0, :3] = 20.0
    batch["agent_valid"][2, 0, :3] = False
    batch["agent_vel"][3, 0, -1] = batch["agent_vel"][3, 0, 0] * 0.2  # braking hard: clipped
    out = model(batch)
    goals = out.eta if head == "gneva" else out.goals
    want = {
        "origin": torch.zeros(6, 2),
        "velocity": _cv_goal(batch),
        "acceleration": _ca_goal(batch),
    }
    want = want[anchor]
    assert want.abs().max() > 1.0 or anchor == "origin"
    torch.testing.assert_close(goals, want.unsqueeze(1).expand_as(goals))


def test_the_anchored_prior_moves_with_the_anchor() -> None:
    """KL(q(η + a) ‖ NW(η0 + a)) = KL(q(η) ‖ NW(η0)): the anchor is a change of origin."""
    from dataclasses import replace

    from gneva_model.nn.distributions import elbo_terms

    torch.manual_seed(0)
    model = _model(VELOCITY)
    batch = _batch(4, 5)
    batch["agent_vel"][:, 0, -1] = torch.tensor([[8.0, 1.0]]).expand(5, 2)
    goal, _ = goal_from_future(batch)
    out = model(batch)
    assert out.anchor is not None and out.anchor.abs().max() > 10.0
    a = out.anchor.unsqueeze(1)
    shifted = elbo_terms(goal, out, model.prior)
    at_origin = elbo_terms(
        goal - out.anchor, replace(out, eta=out.eta - a, anchor=None), model.prior
    )
    torch.testing.assert_close(shifted.kl_nw, at_origin.kl_nw)
    torch.testing.assert_close(shifted.elbo, at_origin.elbo)


def test_the_anchor_reaches_fast_goals_from_initialisation() -> None:
    """At 12 m/s the untrained anchored head starts ~36 m closer to a constant-velocity goal."""
    batch = _batch(5, 8)
    batch["agent_vel"][:, 0, -1] = torch.tensor([[12.0, 0.0]]).expand(8, 2)
    goal = _cv_goal(batch)
    errs = {}
    for cfg in (replace(SMALL, goal_anchor="origin"), VELOCITY):
        with torch.no_grad():
            out = _model(cfg)(batch)
        errs[cfg.goal_anchor] = float((out.eta - goal[:, None]).norm(dim=-1).min(-1).values.mean())
    assert errs["velocity"] + 20.0 < errs["origin"]


def test_unknown_goal_anchor_is_refused() -> None:
    from gneva_model.config import ConfigError

    with pytest.raises(ConfigError, match="goal_anchor must be one of"):
        GnevaConfig(goal_anchor="cv").validate()


@settings(max_examples=40, deadline=None)
@given(
    speed=st.floats(0.5, 20.0),
    heading=st.floats(-3.14, 3.14),
    change=st.floats(-15.0, 15.0),
    first=st.integers(0, 8),
)
def test_the_acceleration_anchor_is_the_velocity_one_moved_along_the_heading(
    speed: float, heading: float, change: float, first: int
) -> None:
    """Without a change of speed it is the constant-velocity goal; otherwise it lies on the
    heading's ray, ahead of the constant-velocity goal exactly when the car sped up, and never
    further from it than the clip allows (½ · κ · 3 m/s² · t²)."""
    from gneva_model.nn.model import acceleration_anchor

    h, t = 10, 3.0
    u = torch.tensor([np.cos(heading), np.sin(heading)], dtype=torch.float32)
    speeds = torch.linspace(max(speed - change, 0.0), speed, h)
    vel = (speeds[:, None] * u)[None]
    xy = torch.zeros(1, h, 2)
    valid = torch.ones(1, h, dtype=torch.bool)
    valid[0, :first] = False
    flat = acceleration_anchor(xy, torch.ones(1, h, 1) * vel[:, -1:], valid, t)
    torch.testing.assert_close(flat[0], vel[0, -1] * t)
    got = acceleration_anchor(xy, vel, valid, t)[0]
    along = float(got @ u)
    assert float((got - along * u).norm()) < 1e-3  # on the heading's ray
    assert along >= -1e-4  # never backwards
    offset = along - speed * t
    assert abs(offset) <= 0.5 * 0.5 * 3.0 * t * t + 1e-3
    sped_up = float(speeds[-1] - speeds[first]) > 1e-3
    slowed = float(speeds[-1] - speeds[first]) < -1e-3
    if not (sped_up or slowed):
        torch.testing.assert_close(got, vel[0, -1] * t)
        return
    assert (offset > 1e-4) == sped_up and (offset < -1e-4 or along < 1e-4) == slowed
