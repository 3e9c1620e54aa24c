"""The post-hoc road prior (``gneva_model.evaluation.road_prior``): normalised, exact draws."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
import torch

from gneva_model.evaluation.density_metrics import RoadKind, RoadRegion
from gneva_model.evaluation.road_prior import RoadWeightedMixture, road_weighted
from gneva_model.nn.distributions import StudentTMixture

F64 = torch.float64


def _mixture(b: int = 2) -> StudentTMixture:
    loc = torch.tensor([[[0.0, 0.0], [6.0, 1.0]]], dtype=F64).expand(b, 2, 2).clone()
    tril = torch.diag_embed(torch.tensor([[2.0, 1.5], [1.0, 1.0]], dtype=F64)).expand(b, 2, 2, 2)
    return StudentTMixture(
        log_weights=torch.log(torch.tensor([[0.7, 0.3]], dtype=F64)).expand(b, 2).clone(),
        loc=loc,
        scale_tril=tril.clone(),
        dof=torch.full((b, 2), 4.0, dtype=F64),
    )


def _road(x0: float, x1: float, y0: float, y1: float) -> RoadRegion:
    geoms = np.empty(1, dtype=object)
    geoms[0] = shapely.box(x0, y0, x1, y1)
    return RoadRegion(geoms, RoadKind.LANE_POLYGONS)


ROADS = [_road(-30.0, 30.0, -1.75, 1.75), _road(-1.0, 1.0, -30.0, 30.0)]


@pytest.mark.parametrize("eps", [0.5, 0.1, 0.01], ids=["half", "tenth", "hundredth"])
def test_the_weighted_density_integrates_to_one(eps: float) -> None:
    mix = RoadWeightedMixture.build(_mixture(), ROADS, eps, num_draws=20_000, seed=1)
    step = 0.25
    g = torch.arange(-60.0, 60.0, step, dtype=F64) + step / 2  # cell centres
    xx, yy = torch.meshgrid(g, g, indexing="ij")
    grid = torch.stack([xx.flatten(), yy.flatten()], -1)
    mass = mix.log_prob(grid.unsqueeze(0).expand(2, -1, -1)).exp().sum(1) * step**2
    # the grid misses the Student-t tails beyond 60 m (< 1 %) and Z has Monte-Carlo error
    np.testing.assert_allclose(mass.numpy(), 1.0, atol=0.03)


def test_draws_are_on_the_road_as_often_as_the_density_says() -> None:
    base = _mixture()
    eps = 0.1
    mix = RoadWeightedMixture.build(base, ROADS, eps, num_draws=20_000, seed=2)
    torch.manual_seed(3)
    x = mix.sample(20_000)
    on = np.stack([r.contains(x[i].numpy()) for i, r in enumerate(ROADS)])
    m = (mix.log_z.exp() - eps) / (1 - eps)  # the base density's road mass, from Z
    want = (m / mix.log_z.exp()).numpy()  # P_road(road) = m / Z
    np.testing.assert_allclose(on.mean(1), want, atol=0.01)
    assert float(on.mean()) > float(m.mean()) + 0.1  # the prior moved mass onto the road


def test_weight_one_is_the_models_own_density_and_bad_weights_are_refused() -> None:
    base = _mixture()
    assert road_weighted(base, ROADS, 1.0) is base
    with pytest.raises(ValueError, match=r"off_road_weight must be in \(0, 1\]"):
        RoadWeightedMixture.build(base, ROADS, 0.0)
    with pytest.raises(ValueError, match="1 roads for a batch of 2"):
        RoadWeightedMixture.build(base, ROADS[:1], 0.5)


def test_off_road_points_lose_exactly_log_eps_against_on_road_points() -> None:
    base = _mixture(1)
    mix = RoadWeightedMixture.build(base, ROADS[:1], 0.2, seed=0)
    pts = torch.tensor([[[0.0, 0.0], [0.0, 5.0]]], dtype=F64)  # on, off the road
    diff = mix.log_prob(pts) - base.log_prob(pts)
    assert float(diff[0, 0] - diff[0, 1]) == pytest.approx(-np.log(0.2))


@pytest.mark.parametrize("eps", [0.3, 0.05])
def test_closed_form_nll_is_the_weighted_densitys(eps: float) -> None:
    from gneva_model.evaluation.road_prior import road_nll

    base = _mixture()
    mix = RoadWeightedMixture.build(base, ROADS, eps, seed=4)
    goals = torch.tensor([[[3.0, 0.5]], [[4.0, 6.0]]], dtype=F64)  # on road 0, off road 1
    on = np.array([ROADS[0].contains(goals[0].numpy())[0], ROADS[1].contains(goals[1].numpy())[0]])
    assert on.tolist() == [1.0, 0.0]
    m = ((mix.log_z.exp() - eps) / (1 - eps)).numpy()
    got = road_nll(base.log_prob(goals)[:, 0].numpy(), on, m, eps)
    np.testing.assert_allclose(got, -mix.log_prob(goals)[:, 0].numpy(), rtol=1e-12)
