"""Interpretable-density metrics: calibration, sharpness and map adherence (docs/design.md).

Definitions (docs/design.md "Density metrics"); p is a goal density (the posterior predictive
:class:`~gneva_model.nn.distributions.StudentTMixture`), everything in the target frame, metres:

- **HDR** (highest-density region) at level α: R_α = {x : p(x) ≥ t_α}, with t_α chosen so that
  P_p(R_α) = α. Monte Carlo: draw N points X_i ~ p, t_α = the (1 − α) quantile of ln p(X_i).
- **Coverage** at level α: 1{g_gt ∈ R_α} per sample (the mean over samples is the coverage);
  calibrated ⇔ coverage = α. **calErr** = mean over the levels of |coverage_α − α| (a group
  statistic, computed from the group's coverages, not a per-sample mean).
- **gtLevel**: the smallest α whose region holds g_gt, = P_p(p(X) ≥ p(g_gt)) (Monte Carlo: the
  fraction of draws at least as dense as the truth); uniform on [0, 1] for a calibrated density,
  so its mean is 0.5 and coverage_α = P(gtLevel ≤ α) (the reliability diagram).
- **HDR area** |R_α| (m²) by importance sampling with the density itself as proposal:
  |R_α| = E_p[1{p(X) ≥ t_α} / p(X)], from a second, independent set of N draws.
- **Road mass**: P_p(road) = E_p[1{X on the road}] from that second set; **roadGoalsK**: the
  fraction of a model's valid K goals on the road; **roadGT**: 1{g_gt on the road}.
- **modes2**: 1 if the mixture has at least two *separated modes* of at least
  :data:`MODE_MIN_MASS` each: components are grouped greedily by weight (a component joins the
  heaviest group whose first mean is within :data:`MODE_SEPARATION_M`, else starts a group) and a
  group's mass is its components' summed weight. **options2** (the reference, every model): 1 if
  the scene's lanes offer at least two separated places at the truth's distance d = ‖g_gt‖: the
  lane-centreline points (resampled every :data:`OPTION_STEP_M`) with | ‖p‖ − d | ≤
  max(:data:`OPTION_RING_MIN_M`, :data:`OPTION_RING_SHARE` · d), ahead of the car (x > 0) and on a
  lane that runs away from it (tangent · p > 0), linked into groups by
  :data:`MODE_SEPARATION_M`; only scenes with d ≥ :data:`OPTION_MIN_DISTANCE_M` can offer two.
The road region of a sample (:func:`road_regions`) is built in
:mod:`gneva_model.evaluation.roads`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple, cast

import numpy as np
import torch
from torch import Tensor

from gneva_data.batch import BatchLike
from gneva_data.sample import Sample
from gneva_model.evaluation.batches import (
    ModelOutput,
    SampleSource,
    default_collate,
    last_valid_future,
)
from gneva_model.evaluation.batches import as_numpy as _np
from gneva_model.evaluation.roads import (  # re-exported: the road columns' inputs
    CENTERLINE_LANE_HALF_WIDTH_M as CENTERLINE_LANE_HALF_WIDTH_M,
)
from gneva_model.evaluation.roads import (
    CENTERLINE_ROAD_DISTANCE_M as CENTERLINE_ROAD_DISTANCE_M,
)
from gneva_model.evaluation.roads import RoadKind as RoadKind
from gneva_model.evaluation.roads import RoadRegion
from gneva_model.evaluation.roads import road_region as road_region
from gneva_model.evaluation.roads import road_regions as road_regions
from gneva_model.heads import head_of
from gneva_model.nn.distributions import StudentTMixture, posterior_predictive

if TYPE_CHECKING:
    from torch.utils.data import Dataset

#: HDR levels α of the coverage columns.
HDR_LEVELS: tuple[float, ...] = (0.5, 0.8, 0.95)
#: Level of the sharpness (area) columns.
AREA_LEVEL = 0.8
#: Monte-Carlo draws per sample (each of the two sets) of :func:`density_per_sample`.
DEFAULT_DENSITY_DRAWS = 2000
#: modes2 / options2: two places are separate modes / options when at least this far apart (m).
MODE_SEPARATION_M = 4.0
#: modes2: a mode counts when its mixture weight is at least this.
MODE_MIN_MASS = 0.1
#: options2: resampling step of the lane centrelines (m).
OPTION_STEP_M = 1.0
#: options2: half-width of the ring at the truth's distance: max(min, share · d) (m).
OPTION_RING_MIN_M = 2.0
OPTION_RING_SHARE = 0.15
#: options2: a truth closer than this (m; a car that barely moves) offers one option.
OPTION_MIN_DISTANCE_M = 5.0


def coverage_name(level: float) -> str:
    """Column name of the coverage at ``level`` (0.8 → ``cov80``)."""
    return f"cov{round(100 * level)}"


#: Per-sample density columns (the ``density`` column set of METRIC_TEMPLATES).
COVERAGE_NAMES = tuple(coverage_name(a) for a in HDR_LEVELS)
CAL_ERR = "calErr"
GT_LEVEL = "gtLevel"
AREA_MEDIAN = "area80_med"
AREA_MEAN = "area80_mean"
ROAD_MASS = "roadMass"
ROAD_GOALS = "roadGoals{k}"
ROAD_GT = "roadGT"
MODES2 = "modes2"
OPTIONS2 = "options2"


# --------------------------------------------------------------------------- modes and options
def _link_groups(xy: np.ndarray, distance_m: float) -> int:
    """Number of single-linkage groups of the points (N, 2) at ``distance_m``."""
    n = len(xy)
    if n == 0:
        return 0
    near = np.linalg.norm(xy[:, None] - xy[None], axis=-1) <= distance_m
    label = np.arange(n)
    while True:  # propagate the smallest label through the links until nothing changes
        new = np.where(near, label[None], n).min(1)
        if np.array_equal(new, label):
            return len(np.unique(label))
        label = new


def _resample(xy: np.ndarray, step_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Points every ``step_m`` along a polyline (n, 2) and the unit tangent at each."""
    seg = np.diff(xy, axis=0)
    length = np.linalg.norm(seg, axis=1)
    keep = length > 1e-9
    if not keep.any():
        return np.empty((0, 2)), np.empty((0, 2))
    seg, length, start = seg[keep], length[keep], xy[:-1][keep]
    cum = np.concatenate([[0.0], np.cumsum(length)])
    s = np.arange(0.0, cum[-1], step_m)
    j = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1)
    frac = (s - cum[j]) / length[j]
    tangent = seg[j] / length[j, None]
    return start[j] + frac[:, None] * seg[j], tangent


def lane_options(centerlines: Sequence[np.ndarray], goal_xy: np.ndarray) -> int:
    """Separated lane places at the truth's distance (module doc, ``options2``); target frame."""
    d = float(np.linalg.norm(goal_xy))
    if not np.isfinite(d) or d < OPTION_MIN_DISTANCE_M:
        return 1
    ring = max(OPTION_RING_MIN_M, OPTION_RING_SHARE * d)
    kept = []
    for line in centerlines:
        pts, tangent = _resample(np.asarray(line, np.float64), OPTION_STEP_M)
        r = np.linalg.norm(pts, axis=1)
        ok = (np.abs(r - d) <= ring) & (pts[:, 0] > 0) & ((tangent * pts).sum(1) > 0)
        kept.append(pts[ok])
    pts = np.concatenate(kept) if kept else np.empty((0, 2))
    return _link_groups(pts, MODE_SEPARATION_M)


def mixture_modes(
    weights: np.ndarray,
    means: np.ndarray,
    separation_m: float = MODE_SEPARATION_M,
    min_mass: float = MODE_MIN_MASS,
) -> np.ndarray:
    """(B,) number of separated modes of mass ≥ ``min_mass`` (module doc, ``modes2``).

    Args:
        weights: (B, C) mixture weights.
        means: (B, C, 2) component means (target frame, m).
        separation_m: Components closer than this to a group's first mean join that group.
        min_mass: A group counts when its summed weight is at least this.
    """
    w = np.asarray(weights, np.float64)
    mu = np.asarray(means, np.float64)
    out = np.zeros(w.shape[0], np.int64)
    for b in range(w.shape[0]):
        heads: list[np.ndarray] = []
        mass: list[float] = []
        for c in np.argsort(-w[b], kind="stable"):
            for g, h in enumerate(heads):
                if np.linalg.norm(mu[b, c] - h) < separation_m:
                    mass[g] += w[b, c]
                    break
            else:
                heads.append(mu[b, c])
                mass.append(w[b, c])
        out[b] = int(np.sum(np.asarray(mass) >= min_mass))
    return out


# --------------------------------------------------------------------------- Monte Carlo
def draw(mixture: StudentTMixture, num: int, seed: int) -> Tensor:
    """(B, num, 2) draws from the mixture with a private seeded RNG (the global one is kept)."""
    dev = mixture.loc.device
    devices = [dev] if dev.type == "cuda" else []
    with torch.random.fork_rng(devices=devices):
        torch.manual_seed(seed)
        return mixture.sample(num)


def hdr_log_thresholds(log_p_draws: Tensor, levels: Sequence[float] = HDR_LEVELS) -> Tensor:
    """(B, L) ln t_α: the (1 − α) quantile of the draws' log densities ``log_p_draws`` (B, N)."""
    q = torch.tensor([1.0 - a for a in levels], dtype=log_p_draws.dtype, device=log_p_draws.device)
    return torch.quantile(log_p_draws, q, dim=1).transpose(0, 1)


def hdr_area(log_p_draws: Tensor, log_thresholds: Tensor) -> Tensor:
    """(B, L) HDR areas (m²): mean over draws X ~ p of 1{ln p(X) ≥ ln t} / p(X).

    Args:
        log_p_draws: (B, N) ln p of draws from p itself (independent of the thresholds' draws).
        log_thresholds: (B, L) ln t_α.
    """
    lp = log_p_draws.to(torch.float64).unsqueeze(-1)  # (B, N, 1)
    inside = lp >= log_thresholds.to(torch.float64).unsqueeze(1)
    return torch.where(inside, torch.exp(-lp), torch.zeros_like(lp)).mean(1)


@dataclass
class DensityStats:
    """Per-sample density statistics of one batch (torch, on the mixture's device).

    Attributes:
        covered: (B, L) bool, the truth inside R_α for each level of ``levels``.
        gt_level: (B,) fraction of draws at least as dense as the truth.
        area: (B, L) HDR areas |R_α| (m²).
        draws: (B, N, 2) the second (area / road) draw set.
        levels: The levels α.
    """

    covered: Tensor
    gt_level: Tensor
    area: Tensor
    draws: Tensor
    levels: tuple[float, ...]


def density_stats(
    mixture: StudentTMixture,
    goal_xy: Tensor,
    *,
    levels: Sequence[float] = HDR_LEVELS,
    num_draws: int = DEFAULT_DENSITY_DRAWS,
    seed: int = 0,
) -> DensityStats:
    """Coverage, truth level and HDR areas of a batch of densities (vectorised over B).

    Args:
        mixture: The densities (B components sets), target frame.
        goal_xy: (B, 2) ground-truth goals, target frame.
        levels: HDR levels α.
        num_draws: N, Monte-Carlo draws per sample in each of the two sets.
        seed: Seed of the draws (set 1: ``seed``, set 2: ``seed + 1``).
    """
    x1 = draw(mixture, num_draws, seed)
    lp1 = mixture.log_prob(x1)
    thr = hdr_log_thresholds(lp1, levels)
    lp_gt = mixture.log_prob(goal_xy.to(mixture.loc.dtype).unsqueeze(1))  # (B, 1)
    covered = lp_gt >= thr
    gt_level = (lp1 >= lp_gt).to(torch.float64).mean(1)
    x2 = draw(mixture, num_draws, seed + 1)
    area = hdr_area(mixture.log_prob(x2), thr)
    return DensityStats(covered, gt_level, area, x2, tuple(levels))


def _goal_points(out: ModelOutput) -> tuple[np.ndarray, np.ndarray]:
    """(B, K, 2) goals of a model output (``goals``, else the trajectories' last step), (B, K) valid."""
    goals = getattr(out, "goals", None)
    if goals is None:
        goals = _np(out.trajectories)[:, :, -1]
    g = _np(goals).astype(np.float64)
    valid = getattr(out, "goal_valid", None)
    v = np.ones(g.shape[:2], bool) if valid is None else _np(valid).astype(bool)
    return g, v


def scene_columns(batch: BatchLike, roads: Sequence[RoadRegion]) -> dict[str, np.ndarray]:
    """The columns that depend on the scene only, not on a model: roadGT and options2.

    ``{name: (B,) float64}`` (NaN: no ground-truth future); computed once per batch and shared
    by every model's :func:`density_per_sample`.
    """
    goal, _, has = last_valid_future(batch)
    has_np = _np(has).astype(bool)
    gt_road = np.array([r.contains(g[None])[0] for r, g in zip(roads, _np(goal))])
    goal_np = _np(goal).astype(np.float64)
    options = np.array(
        [lane_options(r.centerlines, g) >= 2 for r, g in zip(roads, goal_np)], np.float64
    )
    return {
        ROAD_GT: np.where(has_np, gt_road, np.nan),
        OPTIONS2: np.where(has_np, options, np.nan),
    }


def density_per_sample(
    out: ModelOutput,
    batch: BatchLike,
    roads: Sequence[RoadRegion],
    *,
    k: int = 6,
    num_draws: int = DEFAULT_DENSITY_DRAWS,
    seed: int = 0,
    scene: dict[str, np.ndarray] | None = None,
) -> dict[str, np.ndarray]:
    """Per-sample density columns of one model output: ``{name: (B,) float64}`` (NaN: undefined).

    The density columns (coverages, gtLevel, area80_mean, roadMass) need ``out.mixture``
    (GNeVA's :class:`~gneva_model.evaluation.predict.Prediction`); roadGoalsK and roadGT exist for every
    model. The group statistics calErr and area80_med are filled by :func:`group_statistic`.
    ``scene``: this batch's :func:`scene_columns` (computed here when None).
    """
    goal, _, has = last_valid_future(batch)
    has_np = _np(has).astype(bool)
    b = len(roads)
    nan = np.full(b, np.nan)
    goals, gvalid = _goal_points(out)
    road_goals = np.full(b, np.nan)
    for i, r in enumerate(roads):
        if gvalid[i].any():
            road_goals[i] = float(np.mean(r.contains(goals[i][gvalid[i]])))
    res: dict[str, np.ndarray] = {
        **(scene if scene is not None else scene_columns(batch, roads)),
        ROAD_GOALS.format(k=k): road_goals,
    }
    mixture = getattr(out, "mixture", None)
    if mixture is None:
        res.update(
            {n: nan.copy() for n in (*COVERAGE_NAMES, GT_LEVEL, AREA_MEAN, ROAD_MASS, MODES2)}
        )
        return res
    res[MODES2] = (mixture_modes(_np(mixture.log_weights.exp()), _np(mixture.loc)) >= 2).astype(
        np.float64
    )
    stats = density_stats(mixture, goal.to(mixture.loc.device), num_draws=num_draws, seed=seed)
    covered = _np(stats.covered).astype(np.float64)
    for j, name in enumerate(COVERAGE_NAMES):
        res[name] = np.where(has_np, covered[:, j], np.nan)
    res[GT_LEVEL] = np.where(has_np, _np(stats.gt_level), np.nan)
    res[AREA_MEAN] = _np(stats.area[:, HDR_LEVELS.index(AREA_LEVEL)]).astype(np.float64)
    draws = _np(stats.draws).astype(np.float64)
    res[ROAD_MASS] = np.array([np.mean(r.contains(d)) for r, d in zip(roads, draws)])
    return res


def calibration_error(coverages: Sequence[float], levels: Sequence[float] = HDR_LEVELS) -> float:
    """Mean absolute calibration error: mean over the levels of |coverage_α − α|."""
    return float(np.mean([abs(c - a) for c, a in zip(coverages, levels)]))


def group_statistic(
    name: str, per_sample: Mapping[str, np.ndarray], mask: np.ndarray
) -> float | None:
    """Value of a group-level column (calErr, area80_med) over ``mask``; None for other names."""
    if name == CAL_ERR:
        covs = []
        for c in COVERAGE_NAMES:
            arr = per_sample.get(c)
            if arr is None or not np.isfinite(arr[mask]).any():
                return float("nan")
            covs.append(float(np.nanmean(arr[mask])))
        return calibration_error(covs)
    if name == AREA_MEDIAN:
        arr = per_sample.get(AREA_MEAN)
        if arr is None or not np.isfinite(arr[mask]).any():
            return float("nan")
        return float(np.nanmedian(arr[mask]))
    return None


def wants_density(names: Sequence[str]) -> bool:
    """Whether any density column (incl. the road tests) is among the metric ``names``."""
    dens = {
        *COVERAGE_NAMES,
        CAL_ERR,
        GT_LEVEL,
        AREA_MEDIAN,
        AREA_MEAN,
        ROAD_MASS,
        ROAD_GT,
        MODES2,
        OPTIONS2,
    }
    return any(n in dens or n.startswith("roadGoals") for n in names)


# --------------------------------------------------------------------------- post-hoc calibration
#: Default grid of scale temperatures τ tried by :func:`fit_density_temperature`.
DEFAULT_TEMPERATURE_GRID: tuple[float, ...] = (0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 1.1, 1.2)


class TemperatureTry(NamedTuple):
    """One τ of :func:`fit_density_temperature` (on the tuning split)."""

    temperature: float
    calibration_error: float
    coverage50: float
    coverage80: float
    coverage95: float
    area80_median_m2: float


@torch.no_grad()
def fit_density_temperature(
    model: torch.nn.Module,
    dataset: SampleSource,
    grid: Sequence[float] = DEFAULT_TEMPERATURE_GRID,
    batch_size: int = 64,
    max_samples: int | None = 1000,
    *,
    dof_override: float | None = None,
    num_draws: int = DEFAULT_DENSITY_DRAWS,
    seed: int = 0,
) -> tuple[float, list[TemperatureTry]]:
    """Choose the scale temperature τ of the posterior predictive on a tuning split.

    For every τ of ``grid`` the coverages of the 50 / 80 / 95 % HDRs of the tempered density
    (:func:`gneva_model.nn.distributions.posterior_predictive`) are measured on the first
    ``max_samples`` samples with a future; the τ with the least mean absolute calibration error
    wins (ties: the one closest to 1). Use a split carved from *training* recordings, never the
    scored rows. The model runs once per batch; the τ's reuse its output.

    Args:
        model: A GNeVA model (a head with a density).
        dataset: The tuning dataset (``GnevaDataset`` or a list of samples with ``collate_fn``).
        grid: Temperatures τ > 0 to try.
        batch_size: Samples per batch.
        max_samples: At most this many samples (None: all).
        dof_override: Also replace the dof (as ``gneva eval --density-dof``).
        num_draws: Monte-Carlo draws per sample.
        seed: Seed of the draws.

    Returns:
        (best τ, one :class:`TemperatureTry` per τ in grid order).

    Raises:
        GnevaError: No sample with a future, an empty grid, or a model without a density.
    """
    from gneva_data.batch import batch_to
    from gneva_data.errors import GnevaError

    if not grid or any(not t > 0 for t in grid):
        raise GnevaError(f"fit_density_temperature: the grid must hold τ > 0, found {list(grid)}")
    device = next(model.parameters()).device
    n = len(dataset) if max_samples is None else min(len(dataset), max_samples)
    loader: torch.utils.data.DataLoader[Sample] = torch.utils.data.DataLoader(
        torch.utils.data.Subset(cast("Dataset[Sample]", dataset), range(n)),
        batch_size=batch_size,
        shuffle=False,
        collate_fn=default_collate(dataset),
    )
    covered: dict[float, list[np.ndarray]] = {t: [] for t in grid}
    areas: dict[float, list[np.ndarray]] = {t: [] for t in grid}
    was_training = model.training
    model.train(False)
    try:
        for bi, batch in enumerate(loader):
            batch = batch_to(batch, device)
            goal, _, has = last_valid_future(batch)
            if not bool(has.any()):
                continue
            out = model(batch)
            if not head_of(model).has_density:
                raise GnevaError("fit_density_temperature: the model has no goal density")
            keep = _np(has).astype(bool)
            for t in grid:
                mix = posterior_predictive(out, scale_temperature=t, dof_override=dof_override)
                st = density_stats(mix, goal, num_draws=num_draws, seed=seed + 2 * bi)
                covered[t].append(_np(st.covered)[keep])
                areas[t].append(_np(st.area[:, HDR_LEVELS.index(AREA_LEVEL)])[keep])
    finally:
        model.train(was_training)
    if not covered[grid[0]]:
        raise GnevaError(f"fit_density_temperature: none of the {n} samples has a future")
    tries = []
    for t in grid:
        cov = np.concatenate(covered[t]).astype(np.float64).mean(0)
        tries.append(
            TemperatureTry(
                temperature=float(t),
                calibration_error=calibration_error(cov.tolist()),
                coverage50=float(cov[0]),
                coverage80=float(cov[1]),
                coverage95=float(cov[2]),
                area80_median_m2=float(np.median(np.concatenate(areas[t]))),
            )
        )
    best = min(tries, key=lambda r: (r.calibration_error, abs(math.log(r.temperature))))
    return best.temperature, tries
