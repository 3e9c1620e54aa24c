"""Tests of gneva_model.evaluation.density_metrics: HDR coverage, areas, road adherence, τ fitting."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest
import torch

from gneva_data.dataset import collate
from gneva_data.testing import random_sample
from gneva_data.types import MAP_ATTR_NAMES, MapElementType
from gneva_model.evaluation import density_metrics as dm
from gneva_model.nn.distributions import StudentTMixture, posterior_predictive

IS_LANE = MAP_ATTR_NAMES.index("is_lane")


def random_mixture(
    gen: torch.Generator, b: int, c: int = 3, dof: float | None = None
) -> StudentTMixture:
    """B random C-component Student-t mixtures (dof None: random in [2, 10]), float64."""
    loc = torch.randn(b, c, 2, generator=gen, dtype=torch.float64) * 5
    diag = torch.rand(b, c, 2, generator=gen, dtype=torch.float64) * 2 + 0.3
    off = torch.randn(b, c, generator=gen, dtype=torch.float64) * 0.5
    tril = torch.diag_embed(diag)
    tril[..., 1, 0] = off
    d = (
        torch.rand(b, c, generator=gen, dtype=torch.float64) * 8 + 2
        if dof is None
        else torch.full((b, c), dof, dtype=torch.float64)
    )
    logits = torch.randn(b, c, generator=gen, dtype=torch.float64)
    return StudentTMixture(torch.log_softmax(logits, -1), loc, tril, d)


def scaled(m: StudentTMixture, factor: float) -> StudentTMixture:
    return dataclasses.replace(m, scale_tril=m.scale_tril * factor)


def coverages(m: StudentTMixture, goals: torch.Tensor, draws: int = 400) -> np.ndarray:
    st = dm.density_stats(m, goals, num_draws=draws, seed=7)
    return st.covered.double().mean(0).numpy()


B_CAL = 1500
#: 3.5 binomial standard deviations at α = 0.5 for B_CAL samples (the thresholds' own MC
#: error averages out over the samples)
TOL_CAL = 0.045


@pytest.fixture(scope="module")
def calibrated() -> tuple[StudentTMixture, torch.Tensor]:
    gen = torch.Generator().manual_seed(0)
    m = random_mixture(gen, B_CAL)
    goals = dm.draw(m, 1, seed=123)[:, 0]  # the truth is drawn from the density itself
    return m, goals


def test_coverage_of_a_calibrated_mixture_equals_the_levels(
    calibrated: tuple[StudentTMixture, torch.Tensor],
) -> None:
    m, goals = calibrated
    cov = coverages(m, goals)
    np.testing.assert_allclose(cov, dm.HDR_LEVELS, atol=TOL_CAL)
    assert dm.calibration_error(cov.tolist()) < TOL_CAL
    st = dm.density_stats(m, goals, num_draws=400, seed=7)
    assert abs(float(st.gt_level.mean()) - 0.5) < 0.02  # uniform truth level


@pytest.mark.parametrize(
    "factor, sign",
    [pytest.param(2.0, +1, id="over-dispersed"), pytest.param(0.5, -1, id="under-dispersed")],
)
def test_miscalibrated_copies_show_the_error_with_the_right_sign(
    calibrated: tuple[StudentTMixture, torch.Tensor], factor: float, sign: int
) -> None:
    m, goals = calibrated
    cov = coverages(scaled(m, factor), goals)
    diff = cov - np.array(dm.HDR_LEVELS)
    assert np.all(sign * diff > 0.02), diff  # (the 95 % region can only gain 0.05)
    assert sign * diff.mean() > TOL_CAL
    assert dm.calibration_error(cov.tolist()) > 2 * TOL_CAL


@pytest.mark.parametrize("level", [pytest.param(a, id=f"alpha{a}") for a in (0.5, 0.8, 0.95)])
def test_hdr_area_of_a_gaussian_equals_the_analytic_area(level: float) -> None:
    gen = torch.Generator().manual_seed(1)
    m = random_mixture(gen, 32, c=1, dof=1e6)  # a Student-t with dof 1e6 is a Gaussian
    st = dm.density_stats(m, m.loc[:, 0], levels=(level,), num_draws=4000, seed=3)
    det = torch.linalg.det(m.scale_tril[:, 0] @ m.scale_tril[:, 0].transpose(-1, -2))
    analytic = -2.0 * math.log(1.0 - level) * math.pi * det.sqrt()
    ratio = (st.area[:, 0] / analytic).numpy()
    # per-sample relative sd ≈ 1.6 / sqrt(N) (docs/design.md): 2.5 % for N = 4000, so the
    # mean of 32 has sd 0.45 %
    assert abs(ratio.mean() - 1.0) < 0.025
    assert np.all(np.abs(ratio - 1.0) < 0.12)


def test_coverage_matches_the_analytic_student_t_region() -> None:
    """One Student-t: the truth at Mahalanobis δ is in R_α iff F_{2,ν}(δ²/2) ≤ α."""
    from scipy.stats import f as fisher

    gen = torch.Generator().manual_seed(2)
    m = random_mixture(gen, 200, c=1, dof=4.0)
    goals = dm.draw(m, 1, seed=9)[:, 0]
    st = dm.density_stats(m, goals, num_draws=4000, seed=5)
    y = torch.linalg.solve_triangular(
        m.scale_tril[:, 0], (goals - m.loc[:, 0]).unsqueeze(-1), upper=False
    )[..., 0]
    exact_level = fisher.cdf(y.pow(2).sum(-1).numpy() / 2, 2, 4.0)
    np.testing.assert_allclose(st.gt_level.numpy(), exact_level, atol=0.04)
    for j, a in enumerate(dm.HDR_LEVELS):
        clear = np.abs(exact_level - a) > 0.04  # away from the border: no MC ambiguity
        assert np.array_equal(st.covered[:, j].numpy()[clear], exact_level[clear] <= a)


# --------------------------------------------------------------------------- road
def lane_sample(*, with_borders: bool = True, is_lane: bool = True) -> Any:
    """A sample whose map is one straight lane along x ∈ [−20, 40], y ∈ [−1.75, 1.75].

    61-point polylines, so collate (L = 20) cuts each into 4 pieces.
    """
    x = np.linspace(-20.0, 40.0, 61)
    center = np.stack([x, np.zeros_like(x)], 1)
    lines = [(center, MapElementType.LANE_CENTERLINE)]
    if with_borders:
        lines += [
            (center + np.array([0.0, 1.75]), MapElementType.LANE_BOUNDARY_SOLID),
            (center - np.array([0.0, 1.75]), MapElementType.LANE_BOUNDARY_DASHED),
        ]
    lines.append((np.array([[-5.0, 30.0], [5.0, 30.0]]), MapElementType.CROSSWALK))
    s = random_sample(np.random.default_rng(0), num_polylines=0)
    attrs = np.zeros((len(lines), len(MAP_ATTR_NAMES)), np.float32)
    attrs[: len(lines) - 1, IS_LANE] = float(is_lane)
    offsets = np.concatenate([[0], np.cumsum([len(p) for p, _ in lines])]).astype(np.int32)
    return dataclasses.replace(
        s,
        map_points=np.concatenate([p for p, _ in lines]).astype(np.float32),
        map_offsets=offsets,
        map_type=np.array([t.code for _, t in lines], np.uint8),
        map_attrs=attrs,
        map_element_id=np.arange(len(lines), dtype=np.int64),
    )


@pytest.mark.parametrize(
    "with_borders, is_lane, kind, half_width",
    [
        pytest.param(True, True, dm.RoadKind.LANE_POLYGONS, 1.75, id="lanelet-polygon"),
        pytest.param(
            False, True, dm.RoadKind.CENTERLINE_BUFFER, dm.CENTERLINE_LANE_HALF_WIDTH_M, id="av1"
        ),
        pytest.param(
            False, False, dm.RoadKind.CENTERLINE_BUFFER, dm.CENTERLINE_ROAD_DISTANCE_M, id="other"
        ),
    ],
)
def test_road_region_from_collated_pieces(
    with_borders: bool, is_lane: bool, kind: dm.RoadKind, half_width: float
) -> None:
    batch = collate([lane_sample(with_borders=with_borders, is_lane=is_lane)])
    assert int(batch["map_mask"].sum()) > 3  # the polylines really were cut into pieces
    (road,) = dm.road_regions(batch)
    assert road.kind is kind
    pts = np.array(
        [
            [35.0, 0.0],  # in the last piece of each polyline
            [0.0, half_width - 0.05],
            [0.0, -(half_width - 0.05)],
            [0.0, half_width + 0.1],
            [0.0, 30.0],  # on the crosswalk: not a lane
            [45.0, 0.0],  # beyond the lane's end
        ]
    )
    inside = road.contains(pts)
    expect = [1.0, 1.0, 1.0, 0.0, 0.0, 0.0]
    if not with_borders:  # a buffered line also reaches a little beyond its ends
        pts_end = road.contains(np.array([[40.0 + half_width - 0.1, 0.0]]))
        assert pts_end[0] == 1.0
    np.testing.assert_array_equal(inside, expect)


def test_road_test_matches_each_polygons_own_predicate() -> None:
    """The union-based test answers what ``intersects`` of any polygon answers, for overlapping
    polygons (an intersection's lanelets), points on a boundary and on a shared edge, and NaN."""
    import shapely

    rng = np.random.default_rng(3)
    boxes = [shapely.box(x, y, x + w, y + h) for x, y, w, h in rng.uniform(0, 10, (12, 4))]
    geoms = np.empty(len(boxes) + 1, dtype=object)
    geoms[: len(boxes)] = boxes
    geoms[-1] = shapely.box(20.0, 0.0, 22.0, 5.0)  # shares its left edge with nothing else
    road = dm.RoadRegion(geoms, dm.RoadKind.LANE_POLYGONS)
    pts = np.concatenate(
        [
            rng.uniform(-2, 24, (3000, 2)),
            np.array([[20.0, 2.0], [22.0, 5.0], [21.0, 0.0]]),  # on the boundary
            shapely.get_coordinates(shapely.get_exterior_ring(boxes[0])),  # its corners
        ]
    )
    want = np.array(
        [any(shapely.intersects(g, shapely.Point(p)) for g in geoms) for p in pts], float
    )
    got = road.contains(pts)
    np.testing.assert_array_equal(got, want)
    assert 0.1 < want.mean() < 0.9 and got[3000:3003].tolist() == [1.0, 1.0, 1.0]
    with_nan = road.contains(np.array([[np.nan, 1.0], [21.0, 1.0]]))
    assert np.isnan(with_nan[0]) and with_nan[1] == 1.0
    np.testing.assert_array_equal(road.contains(pts), got)  # the cached union, second call


def test_no_lane_gives_nan() -> None:
    s = random_sample(np.random.default_rng(1), num_polylines=0)
    (road,) = dm.road_regions(collate([s]))
    assert road.kind is dm.RoadKind.NONE and np.isnan(road.contains(np.zeros((2, 2)))).all()


@dataclass
class _Out:
    mixture: StudentTMixture | None
    goals: torch.Tensor
    goal_valid: torch.Tensor
    trajectories: torch.Tensor


def _point_mixture(center: tuple[float, float], scale: float) -> StudentTMixture:
    loc = torch.tensor([[center]], dtype=torch.float64)
    tril = torch.eye(2, dtype=torch.float64)[None, None] * scale
    return StudentTMixture(
        torch.zeros(1, 1, dtype=torch.float64), loc, tril, torch.full((1, 1), 50.0)
    )


@pytest.mark.parametrize(
    "center, goals, expect_mass, expect_goals",
    [
        pytest.param((10.0, 0.0), [(5.0, 0.5), (20.0, -1.0)], 1.0, 1.0, id="on-road"),
        pytest.param((10.0, 15.0), [(5.0, 15.0), (20.0, -1.0)], 0.0, 0.5, id="off-road"),
    ],
)
def test_adherence_on_and_off_the_road(
    center: tuple[float, float],
    goals: list[tuple[float, float]],
    expect_mass: float,
    expect_goals: float,
) -> None:
    sample = lane_sample()
    fut = sample.target_future_xy.copy()
    fut[:] = [30.0, 0.5]  # the truth is on the lane
    batch = collate(
        [
            dataclasses.replace(
                sample, target_future_valid=np.ones(len(fut), bool), target_future_xy=fut
            )
        ]
    )
    roads = dm.road_regions(batch)
    g = torch.tensor([goals], dtype=torch.float64)
    out = _Out(
        _point_mixture(center, 0.3), g, torch.ones(1, 2, dtype=torch.bool), torch.zeros(1, 2, 3, 2)
    )
    res = dm.density_per_sample(out, batch, roads, k=6, num_draws=2000)
    # the scene's columns, computed once per batch for every model, are the same
    scene = dm.scene_columns(batch, roads)
    assert set(scene) == {dm.ROAD_GT, dm.OPTIONS2}
    shared = dm.density_per_sample(out, batch, roads, k=6, num_draws=2000, scene=scene)
    assert {n: v.tolist() for n, v in shared.items()} == {n: v.tolist() for n, v in res.items()}
    assert res[dm.ROAD_MASS][0] == pytest.approx(expect_mass, abs=0.01)
    assert res["roadGoals6"][0] == pytest.approx(expect_goals)
    assert res[dm.ROAD_GT][0] == 1.0
    # a model without a density: only the goal-level columns
    res = dm.density_per_sample(dataclasses.replace(out, mixture=None), batch, roads, k=6)
    assert np.isnan(res[dm.ROAD_MASS][0]) and np.isnan(res["cov80"][0])
    assert res["roadGoals6"][0] == pytest.approx(expect_goals)


def test_group_statistics() -> None:
    per = {
        "cov50": np.array([1.0, 0.0, 1.0, 1.0]),
        "cov80": np.array([1.0, 1.0, 1.0, 1.0]),
        "cov95": np.array([1.0, 1.0, 1.0, np.nan]),
        "area80_mean": np.array([1.0, 2.0, 10.0, 3.0]),
    }
    mask = np.ones(4, bool)
    want = (abs(0.75 - 0.5) + abs(1.0 - 0.8) + abs(1.0 - 0.95)) / 3
    assert dm.group_statistic(dm.CAL_ERR, per, mask) == pytest.approx(want)
    assert dm.group_statistic(dm.AREA_MEDIAN, per, mask) == pytest.approx(2.5)
    assert dm.group_statistic("minFDE6", per, mask) is None


# --------------------------------------------------------------------------- temperature
@dataclass
class _Spatial:
    eta: torch.Tensor
    beta: torch.Tensor
    V_tril: torch.Tensor
    nu: torch.Tensor
    z_logits: torch.Tensor


class _WideModel(torch.nn.Module):
    """A 'model' whose predictive is N(0, (2 s)² I) (β → ∞, dof → ∞): twice too wide."""

    def __init__(self, s: float) -> None:
        super().__init__()
        self.w = torch.nn.Parameter(torch.zeros(1))
        self.s = s

    def forward(self, batch: Any) -> _Spatial:
        b = batch["target_future_xy"].shape[0]
        nu = torch.full((b, 1), 1e6 + 1.0, dtype=torch.float64)
        v_tril = torch.eye(2, dtype=torch.float64).expand(b, 1, 2, 2) / (
            math.sqrt(1e6) * 2 * self.s
        )
        return _Spatial(
            eta=torch.zeros(b, 1, 2, dtype=torch.float64),
            beta=torch.full((b, 1), 1e9, dtype=torch.float64),
            V_tril=v_tril,
            nu=nu,
            z_logits=torch.zeros(b, 1, dtype=torch.float64),
        )


class _Items(list):  # type: ignore[type-arg]
    @staticmethod
    def collate_fn(items: list[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
        return {k: torch.stack([it[k] for it in items]) for k in items[0]}


def test_fit_density_temperature_finds_the_over_dispersion() -> None:
    s, t = 1.5, 4
    gen = torch.Generator().manual_seed(4)
    items = _Items(
        {
            "target_future_xy": (torch.randn(2, generator=gen) * s).expand(t, 2).clone(),
            "target_future_valid": torch.ones(t, dtype=torch.bool),
            "has_future": torch.tensor(True),
        }
        for _ in range(300)
    )
    model = _WideModel(s)
    check = posterior_predictive(model(_Items.collate_fn(items[:1])))
    assert float(check.scale_tril[0, 0, 0, 0]) == pytest.approx(2 * s, rel=1e-3)
    best, tries = dm.fit_density_temperature(
        model, items, batch_size=150, max_samples=None, num_draws=400
    )
    assert best == 0.5
    assert [r.temperature for r in tries] == list(dm.DEFAULT_TEMPERATURE_GRID)
    row = {r.temperature: r for r in tries}
    assert row[1.0].coverage50 > 0.6 and row[0.3].coverage95 < 0.9
    assert row[0.5].calibration_error < 0.05
    # the areas scale with τ²
    assert row[1.0].area80_median_m2 / row[0.5].area80_median_m2 == pytest.approx(4.0, rel=0.05)


def test_calibration_changes_the_reported_density_not_the_goals() -> None:
    """τ tightens the reported density; the K goals stay the paper's unless asked otherwise."""
    from gneva_model.config import GnevaConfig
    from gneva_model.evaluation.predict import PredictSettings, predict
    from gneva_model.nn.model import build_model
    from tests.gneva_model.test_evaluate import H, T, make_dataset, stack_collate

    torch.manual_seed(0)
    model = build_model(GnevaConfig(hidden_size=16, history_steps=H, future_steps=T))
    batch = stack_collate(make_dataset(4, 6))
    paper = predict(model, batch)
    tight = predict(model, batch, PredictSettings(density_temperature=0.5))
    moved = predict(model, batch, PredictSettings(density_temperature=0.5, calibrated_goals=True))
    torch.testing.assert_close(tight.goals, paper.goals)
    torch.testing.assert_close(tight.trajectories, paper.trajectories)
    assert not torch.allclose(tight.goal_nll, paper.goal_nll)  # the reported density changed
    assert not torch.allclose(moved.goals, paper.goals)


# --------------------------------------------------------------------------- modes and options
@pytest.mark.parametrize(
    ("weights", "means", "expected"),
    [
        ([0.5, 0.5], [(20.0, 5.0), (20.0, -5.0)], 2),  # two exits 10 m apart
        ([0.95, 0.05], [(20.0, 5.0), (20.0, -5.0)], 1),  # the second carries < 10 %
        ([0.5, 0.5], [(20.0, 1.0), (20.0, -1.0)], 1),  # 2 m apart: one mode
        ([0.06, 0.06, 0.88], [(0.0, 8.0), (0.0, 8.5), (20.0, 0.0)], 2),  # 6 % + 6 % = one mode
        ([0.3, 0.3, 0.4], [(10.0, 0.0), (0.0, 10.0), (-10.0, 0.0)], 3),
    ],
    ids=["two-exits", "light-second", "too-close", "merged-light", "three"],
)
def test_mixture_modes(
    weights: list[float], means: list[tuple[float, float]], expected: int
) -> None:
    got = dm.mixture_modes(np.array([weights]), np.array([means]))
    assert got.tolist() == [expected]


def _line(a: tuple[float, float], b: tuple[float, float], n: int = 30) -> np.ndarray:
    return np.linspace(a, b, n)


@pytest.mark.parametrize(
    ("lines", "goal", "expected"),
    [
        ([_line((0, 0), (40, 0))], (20.0, 0.0), 1),  # a straight road
        ([_line((0, 0), (40, 0)), _line((0, 0), (0, 40))], (20.0, 0.0), 1),  # side road: x = 0
        ([_line((0, 0), (30, 15)), _line((0, 0), (30, -15))], (20.0, 10.0), 2),  # a fork
        ([_line((40, 6), (0, 6)), _line((0, 0), (40, 0))], (20.0, 0.0), 1),  # oncoming lane
        ([_line((0, 0), (30, 15)), _line((0, 0), (30, -15))], (2.0, 0.0), 1),  # barely moves
    ],
    ids=["straight", "side-road-behind-the-line", "fork", "oncoming", "slow"],
)
def test_lane_options(lines: list[np.ndarray], goal: tuple[float, float], expected: int) -> None:
    assert dm.lane_options(lines, np.array(goal)) == expected


def test_evaluate_reuses_the_road_priors_regions_with_the_same_scores(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """With the road prior on, the density columns read the regions the prior built (one build
    per batch instead of two) and score exactly what freshly built regions score."""
    from gneva_model.config import GnevaConfig
    from gneva_model.evaluation import evaluate as ev
    from gneva_model.nn.model import GNeVA

    samples = []
    for i in range(4):
        s = lane_sample()
        fut = s.target_future_xy.copy()
        fut[:, 1] += 0.5 * i  # truths at several offsets across the lane
        samples.append(dataclasses.replace(s, target_future_xy=fut, sample_id=f"lane/{i}"))
    torch.manual_seed(0)
    model = GNeVA(GnevaConfig(hidden_size=16, history_steps=samples[0].agent_xy.shape[1]))
    settings = ev.EvalSettings(batch_size=4, road_weight=0.1, density_draws=256)
    built = []
    real = ev.road_regions
    monkeypatch.setattr(ev, "road_regions", lambda b: built.append(1) or real(b))
    shared = ev.evaluate(model, samples, settings, progress=False, baselines={})
    assert built == []  # the prior's regions were reused
    monkeypatch.setattr(ev, "_batch_roads", lambda batch, outs: real(batch))
    fresh = ev.evaluate(model, samples, settings, progress=False, baselines={})
    name = next(iter(shared.per_sample))
    assert {"roadMass", "roadGT", "cov80"} <= set(shared.per_sample[name])
    for metric, values in shared.per_sample[name].items():
        np.testing.assert_array_equal(values, fresh.per_sample[name][metric], err_msg=metric)
