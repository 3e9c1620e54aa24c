"""Tests of the GNeVA network on random batches: shapes, constraints, empty maps, single
agents, padding / permutation invariance, gradient flow per training stage."""

from __future__ import annotations

import numpy as np
import pytest
import torch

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


def test_stage1_gradients_reach_all_spatial_parameters() -> None:
    model = _model()
    model.train()
    for p in model.trajectory_parameters():
        p.requires_grad_(False)
    batch = _batch(1, 8)
    goal, has = goal_from_future(batch)
    loss, _ = spatial_loss(goal, model(batch), model.prior, has)
    loss.backward()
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
    for p in model.trajectory_parameters():
        p.requires_grad_(False)
    batch = _batch(2, 3, num_polylines=0)
    goal, has = goal_from_future(batch)
    loss, _ = spatial_loss(goal, model(batch), model.prior, has)
    loss.backward()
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
LANES = GnevaConfig(hidden_size=32, num_heads=4, future_steps=30, goal_means="lanes")


def _lane_points(batch: dict, i: int, lanes_only: bool = True) -> torch.Tensor:
    """(N, 2) the candidate anchor points of scene i (centerlines; all points without any)."""
    from gneva_model.nn.model import _ANCHOR_MAP_CODES

    valid = batch["map_point_valid"][i] & batch["map_mask"][i].unsqueeze(-1)
    lane = valid & torch.isin(batch["map_type"][i], torch.tensor(_ANCHOR_MAP_CODES)).unsqueeze(-1)
    use = lane if (lanes_only and bool(lane.any())) else valid
    return batch["map_points"][i][use]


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


def test_lane_anchors_are_convex_combinations_of_the_centerline_points() -> None:
    """docs/design.md "Density options": a_c = Σ_n w_cn x_n over the scene's lane-centerline
    points (all its map points when it has none), w ≥ 0 summing to 1; 0 without a map."""
    from gneva_model.nn.model import _ANCHOR_MAP_CODES

    batch = _batch(11, 12, num_polylines=6)
    batch["map_mask"][-1] = False  # a scene without a map
    model = _model(LANES)
    ctx, inter, map_feat = model.encode_with_map(batch)
    assert model.lane_anchors is not None
    anchors, weights = model.lane_anchors(ctx + inter, map_feat, batch, LANES.goal_scale_m)
    flat_valid = (batch["map_point_valid"] & batch["map_mask"].unsqueeze(-1)).flatten(1)
    seen_lane_only = seen_fallback = 0
    for i in range(12):
        if not bool(flat_valid[i].any()):
            assert torch.all(anchors[i] == 0) and torch.all(weights[i] == 0)
            continue
        pts = _lane_points(batch, i)
        has_lane = pts.shape[0] < int(flat_valid[i].sum())
        seen_lane_only += has_lane
        seen_fallback += not has_lane
        assert torch.allclose(weights[i].sum(-1), torch.ones(LANES.num_components), atol=1e-5)
        # the weight mass sits on the candidate points only
        on = (weights[i] > 0).any(0)
        cand = torch.zeros_like(on)
        valid_i = batch["map_point_valid"][i] & batch["map_mask"][i].unsqueeze(-1)
        codes = torch.tensor(_ANCHOR_MAP_CODES)
        lane_i = valid_i & torch.isin(batch["map_type"][i], codes).unsqueeze(-1)
        cand[:] = (lane_i if has_lane else valid_i).flatten()
        assert not torch.any(on & ~cand)
        lo, hi = pts.min(0).values - 1e-4, pts.max(0).values + 1e-4
        assert torch.all(anchors[i] >= lo) and torch.all(anchors[i] <= hi)
    assert seen_lane_only and seen_fallback  # both branches were exercised


def test_lane_means_are_the_anchors_plus_a_bounded_offset() -> None:
    """With the offset head's last layer at zero η is exactly the anchor (no context term)."""
    batch = _batch(5, 4, num_polylines=8)
    model = _model(LANES)
    last = model.eta_head.net[-1]
    torch.nn.init.zeros_(last.weight)
    torch.nn.init.zeros_(last.bias)
    ctx, inter, map_feat = model.encode_with_map(batch)
    assert model.lane_anchors is not None
    anchors, _ = model.lane_anchors(ctx + inter, map_feat, batch, LANES.goal_scale_m)
    assert torch.allclose(model(batch).eta, anchors)
    # and the paper's head is untouched by the option
    assert _model(SMALL).lane_anchors is None


def test_lane_means_move_with_the_lanes() -> None:
    """Shifting every map point by a vector shifts the anchors towards it (they live on the map)."""
    batch = _batch(9, 4, num_polylines=10)
    moved = dict(batch)
    moved["map_points"] = batch["map_points"] + torch.tensor([300.0, -200.0])
    model = _model(LANES)
    a, b = model(batch).eta, model(moved).eta
    has_map = (batch["map_point_valid"] & batch["map_mask"].unsqueeze(-1)).flatten(1).any(1)
    shift = (b - a)[has_map].mean(dim=(0, 1))
    assert shift[0] > 250 and shift[1] < -150


@pytest.mark.parametrize("num_polylines", [8, 0], ids=["map", "no-map"])
def test_lane_means_gradients_reach_every_spatial_parameter(num_polylines: int) -> None:
    model = _model(LANES)
    model.train()
    for p in model.trajectory_parameters():
        p.requires_grad_(False)
    batch = _batch(1, 8, num_polylines=num_polylines)
    goal, has = goal_from_future(batch)
    loss, _ = spatial_loss(goal, model(batch), model.prior, has)
    loss.backward()
    for name, p in model.named_parameters():
        if name.startswith("trajectory_net."):
            continue
        assert p.grad is not None and torch.isfinite(p.grad).all(), name
        if num_polylines and name.startswith("lane_anchors."):
            assert p.grad.abs().sum() > 0, name


def test_lane_pointer_learns_to_point_at_the_goal() -> None:
    """A few optimiser steps on one batch bring the nearest lane-anchored mean onto the goals."""
    torch.manual_seed(0)
    model = GNeVA(LANES)
    batch = _batch(4, 6, num_polylines=12)
    goal, has = goal_from_future(batch)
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
    assert err() < 0.3 * before  # measured: 2.74 m → 0.29 m


def test_unknown_goal_means_is_refused() -> None:
    from gneva_model.config import ConfigError

    with pytest.raises(ConfigError, match="goal_means must be one of"):
        GnevaConfig(goal_means="lane").validate()
