"""Circle IoU, candidate goals and greedy NMS (paper Algorithm 1)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from gneva_model.evaluation.sampling import candidate_goals, circle_iou, nms_select
from gneva_model.nn.distributions import StudentTMixture

F64 = torch.float64


def lens_iou_reference(d: float, r: float) -> float:
    """IoU of two radius-r circles d apart, via numeric integration of the overlap area."""
    if d >= 2 * r:
        return 0.0
    # overlap = 2 ∫_{d/2}^{r} 2 sqrt(r² − x²) dx  (two symmetric caps)
    xs = np.linspace(d / 2, r, 200_001)
    cap = np.trapezoid(2 * np.sqrt(np.clip(r * r - xs * xs, 0, None)), xs)
    inter = 2 * cap
    return inter / (2 * math.pi * r * r - inter)


@pytest.mark.parametrize("r", [pytest.param(r, id=f"r{r}") for r in (0.5, 2.0, 3.5)])
def test_circle_iou_endpoints_and_reference(r: float) -> None:
    assert float(circle_iou(torch.tensor(0.0, dtype=F64), r)) == pytest.approx(1.0, abs=1e-12)
    far = circle_iou(torch.tensor([2 * r, 2 * r + 1e-3, 10 * r], dtype=F64), r)
    assert torch.all(far == 0)
    for frac in (0.1, 0.5, 1.0, 1.7):
        d = frac * r
        got = float(circle_iou(torch.tensor(d, dtype=F64), r))
        assert got == pytest.approx(lens_iou_reference(d, r), abs=1e-6)


@settings(max_examples=50, deadline=None)
@given(
    r=st.floats(0.1, 5.0),
    d1=st.floats(0.0, 12.0),
    d2=st.floats(0.0, 12.0),
)
def test_circle_iou_monotone_non_increasing(r: float, d1: float, d2: float) -> None:
    lo, hi = sorted((d1, d2))
    iou = circle_iou(torch.tensor([lo, hi], dtype=F64), r)
    assert float(iou[0]) >= float(iou[1]) - 1e-12
    assert 0.0 <= float(iou[1]) <= float(iou[0]) <= 1.0 + 1e-12


def reference_nms(cands: np.ndarray, lp: np.ndarray, k: int, r: float, gamma: float) -> list[int]:
    """Plain-Python greedy NMS (one sample) for comparison."""
    order = [int(i) for i in np.argsort(-lp, kind="stable") if np.isfinite(lp[i])]
    chosen: list[int] = []
    for i in order:
        if len(chosen) == k:
            break
        ok = True
        for j in chosen:
            d = float(np.linalg.norm(cands[i] - cands[j]))
            if float(circle_iou(torch.tensor(d, dtype=F64), r)) > gamma:
                ok = False
                break
        if ok:
            chosen.append(i)
    return chosen


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    n=st.integers(1, 60),
    k=st.integers(1, 8),
    r=st.floats(0.3, 3.0),
    b=st.integers(1, 3),
)
def test_nms_gamma_zero_properties(seed: int, n: int, k: int, r: float, b: int) -> None:
    rng = np.random.default_rng(seed)
    cands = torch.tensor(rng.uniform(-10, 10, size=(b, n, 2)), dtype=F64)
    lp = torch.tensor(rng.normal(size=(b, n)), dtype=F64)
    goals, glp, valid = nms_select(cands, lp, k=k, radius_m=r, iou_threshold=0.0)
    assert goals.shape == (b, k, 2) and glp.shape == (b, k) and valid.shape == (b, k)
    for i in range(b):
        m = int(valid[i].sum())
        assert 1 <= m <= min(k, n)
        assert bool(valid[i, :m].all()) and not bool(valid[i, m:].any())  # valid slots first
        g = goals[i, :m]
        # the maximum is picked first
        assert torch.equal(g[0], cands[i, int(lp[i].argmax())])
        # no two kept goals closer than 2r
        if m > 1:
            dmat = torch.cdist(g, g) + torch.eye(m, dtype=F64) * 1e9
            assert float(dmat.min()) >= 2 * r - 1e-9
        # scores decrease, invalid slots are −inf at (0, 0)
        assert bool((glp[i, 1:m] <= glp[i, : m - 1]).all())
        assert bool(torch.isneginf(glp[i, m:]).all()) and bool((goals[i, m:] == 0).all())
        # fewer than k only when every candidate lies within 2r of a kept goal
        if m < k:
            assert float(torch.cdist(cands[i], g).min(1).values.max()) < 2 * r
        # same as the plain greedy loop
        ref = reference_nms(cands[i].numpy(), lp[i].numpy(), k, r, 0.0)
        assert torch.equal(g, cands[i, ref])


@pytest.mark.parametrize("gamma", [pytest.param(g, id=f"gamma{g}") for g in (0.1, 0.3, 0.6)])
def test_nms_positive_gamma_matches_reference(gamma: float) -> None:
    rng = np.random.default_rng(3)
    cands = torch.tensor(rng.uniform(-6, 6, size=(2, 80, 2)), dtype=F64)
    lp = torch.tensor(rng.normal(size=(2, 80)), dtype=F64)
    goals, _, valid = nms_select(cands, lp, k=10, radius_m=2.0, iou_threshold=gamma)
    for i in range(2):
        ref = reference_nms(cands[i].numpy(), lp[i].numpy(), 10, 2.0, gamma)
        assert torch.equal(goals[i, valid[i]], cands[i, ref])
        iou = circle_iou(torch.cdist(goals[i, valid[i]], goals[i, valid[i]]), 2.0)
        iou = iou - torch.eye(len(ref), dtype=F64)
        assert float(iou.max()) <= gamma + 1e-12


def test_nms_respects_k_and_handles_few_candidates() -> None:
    # three candidates, far apart: k = 6 gives 3 valid goals in score order
    cands = torch.tensor([[[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]]], dtype=F64)
    lp = torch.tensor([[0.5, 2.0, 1.0]], dtype=F64)
    goals, glp, valid = nms_select(cands, lp, k=6, radius_m=2.0)
    assert valid.tolist() == [[True, True, True, False, False, False]]
    assert goals[0, :3].tolist() == [[10.0, 0.0], [0.0, 10.0], [0.0, 0.0]]
    assert glp[0, :3].tolist() == [2.0, 1.0, 0.5]
    # k = 2 keeps only the best two
    goals2, _, valid2 = nms_select(cands, lp, k=2, radius_m=2.0)
    assert valid2.all() and goals2[0].tolist() == [[10.0, 0.0], [0.0, 10.0]]
    # non-finite scores are never chosen
    lp_nan = torch.tensor([[float("nan"), -math.inf, 1.0]], dtype=F64)
    _, _, valid3 = nms_select(cands, lp_nan, k=3)
    assert valid3.tolist() == [[True, False, False]]
    # empty candidate set
    g4, l4, v4 = nms_select(torch.zeros(2, 0, 2), torch.zeros(2, 0), k=3)
    assert g4.shape == (2, 3, 2) and not v4.any() and torch.isneginf(l4).all()


def test_nms_is_batched_per_sample() -> None:
    rng = np.random.default_rng(0)
    cands = torch.tensor(rng.uniform(-8, 8, size=(5, 40, 2)), dtype=F64)
    lp = torch.tensor(rng.normal(size=(5, 40)), dtype=F64)
    goals, glp, valid = nms_select(cands, lp, k=6)
    for i in range(5):
        g1, l1, v1 = nms_select(cands[i : i + 1], lp[i : i + 1], k=6)
        assert torch.equal(goals[i], g1[0]) and torch.equal(valid[i], v1[0])
        assert torch.equal(glp[i], l1[0])


def test_candidate_goals_layout() -> None:
    loc = torch.tensor([[[1.0, 2.0], [20.0, -3.0]]], dtype=F64)
    tril = torch.tensor([[[0.5, 0.0], [0.1, 0.2]]], dtype=F64).expand(1, 2, 2, 2).clone()
    mix = StudentTMixture(
        log_weights=torch.log(torch.tensor([[0.5, 0.5]], dtype=F64)),
        loc=loc,
        scale_tril=tril,
        dof=torch.full((1, 2), 4.0, dtype=F64),
    )
    cands = candidate_goals(mix, grid_points=7, grid_sigma=2.5, global_grid_points=16)
    assert cands.shape == (1, 2 + 2 * 49 + 256, 2)
    assert torch.equal(cands[0, :2], loc[0])
    # the local grid of component 0 lies in loc + S u with |u|∞ ≤ 2.5 and contains loc itself
    local0 = cands[0, 2 : 2 + 49]
    u = torch.linalg.solve_triangular(tril[0, 0], (local0 - loc[0, 0]).T, upper=False).T
    assert float(u.abs().max()) == pytest.approx(2.5)
    assert float(torch.linalg.vector_norm(local0 - loc[0, 0], dim=-1).min()) < 1e-12
    # the global grid covers both components
    glob = cands[0, -256:]
    assert float(glob[:, 0].min()) < 1.0 and float(glob[:, 0].max()) > 20.0
    # a very peaked mixture still gets a global grid of at least ±8 m
    peaked = StudentTMixture(mix.log_weights, loc * 0, tril * 1e-3, mix.dof)
    glob2 = candidate_goals(peaked)[0, -256:]
    assert float(glob2.max() - glob2.min()) >= 16.0 - 1e-9
