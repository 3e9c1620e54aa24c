"""A post-hoc road prior on the goal density (docs/design.md "Density calibration").

The posterior predictive p(g) of GNeVA is a Student-t mixture that does not know where the road
is: its tails spill over kerbs and buildings. The road prior re-weights it by the scene's own map,

    p_road(g) = p(g) · w(g) / Z,   w(g) = 1 on the road, ε off it,   Z = E_p[w(X)] = m + ε (1 − m),

with m = P_p(road) (the road mass, Monte Carlo) and the road of
:func:`gneva_model.evaluation.roads.road_regions`. ε = 1 is the model's own density;
ε → 0 puts every bit of mass on the lanes. ε is an inference setting like the NMS radius: it is chosen on a
tuning split of *training* recordings by goalNLL (a proper scoring rule, so it cannot buy road
mass by giving up the truths that lie off the road), never on scored rows.

:class:`RoadWeightedMixture` has the interface of
:class:`gneva_model.nn.distributions.StudentTMixture` that prediction and the metrics use
(``log_prob``, ``sample`` and the component parameters for the NMS candidate set), so NMS, goalNLL,
the density metrics and the figures all see the re-weighted density.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch
from torch import Tensor

from gneva_model.evaluation.batches import SampleSource, default_collate, last_valid_future
from gneva_model.evaluation.roads import RoadRegion, road_regions
from gneva_model.nn.distributions import StudentTMixture, posterior_predictive

#: Draws per sample that estimate the road mass m (and so Z).
ROAD_PRIOR_DRAWS = 1000
#: Off-road weights ε tried on the tuning split (1 = the model's own density).
ROAD_WEIGHT_GRID: tuple[float, ...] = (1.0, 0.3, 0.1, 0.03, 0.01)


def _on_road(roads: Sequence[RoadRegion], x: Tensor) -> Tensor:
    """(B, N) 1.0 where the points x (B, N, 2) lie on their sample's road; NaN road → 1 (no map)."""
    pts = x.detach().cpu().numpy().astype(np.float64)
    out = np.ones(pts.shape[:2], np.float64)
    for b, road in enumerate(roads):
        hit = road.contains(pts[b])
        out[b] = np.where(np.isnan(hit), 1.0, hit)
    return torch.from_numpy(out).to(x.device)


@dataclass
class RoadWeightedMixture(StudentTMixture):
    """p(g) · w(g) / Z for a batch (module doc); target frame, metres.

    The inherited fields are the model's mixture p (so the NMS candidates are built around its
    components); ``log_prob`` and ``sample`` are those of the re-weighted density.

    Attributes:
        roads: The road of every sample (a crop without lanes gets w = 1 everywhere).
        off_road_weight: ε in (0, 1].
        log_z: (B,) ln Z, Z = m + ε (1 − m) from :data:`ROAD_PRIOR_DRAWS` draws of p.
    """

    roads: Sequence[RoadRegion] = ()
    off_road_weight: float = 1.0
    log_z: Tensor | None = None

    @classmethod
    def build(
        cls,
        base: StudentTMixture,
        roads: Sequence[RoadRegion],
        off_road_weight: float,
        *,
        num_draws: int = ROAD_PRIOR_DRAWS,
        seed: int = 0,
    ) -> RoadWeightedMixture:
        """Estimate Z by Monte Carlo (private seeded RNG) and wrap ``base``.

        Raises:
            ValueError: ε outside (0, 1] or a road list of another length than the batch.
        """
        if not 0.0 < off_road_weight <= 1.0:
            raise ValueError(
                f"road prior: off_road_weight must be in (0, 1], found {off_road_weight}"
            )
        if len(roads) != base.loc.shape[0]:
            raise ValueError(f"road prior: {len(roads)} roads for a batch of {base.loc.shape[0]}")
        with torch.random.fork_rng(devices=[base.loc.device] if base.loc.is_cuda else []):
            torch.manual_seed(seed)
            x = base.sample(num_draws)
        m = _on_road(roads, x).mean(1).to(base.loc.dtype)
        z = m + off_road_weight * (1.0 - m)
        return cls(
            base.log_weights, base.loc, base.scale_tril, base.dof, roads, off_road_weight, z.log()
        )

    def _log_w(self, x: Tensor) -> Tensor:
        on = _on_road(self.roads, x).to(x.dtype)
        return torch.log(on + self.off_road_weight * (1.0 - on))

    def log_prob(self, x: Tensor) -> Tensor:
        """Log density of points x (B, N, 2) → (B, N): ln p(x) + ln w(x) − ln Z."""
        if self.log_z is None:
            raise ValueError("road prior: build RoadWeightedMixture with .build (no ln Z)")
        return super().log_prob(x) + self._log_w(x) - self.log_z.to(x.dtype).unsqueeze(-1)

    def sample(self, num_samples: int) -> Tensor:
        """(B, num_samples, 2) exact draws by rejection.

        A draw of p is kept with probability w(x) (torch's global RNG; rounds of 2 N proposals
        until every sample has N).
        """
        b = self.loc.shape[0]
        kept: list[list[Tensor]] = [[] for _ in range(b)]
        have = np.zeros(b, np.int64)
        for _ in range(64):
            if (have >= num_samples).all():
                break
            x = super().sample(2 * num_samples)
            w = self._log_w(x).exp()
            accept = torch.rand(w.shape, dtype=w.dtype, device=w.device) < w
            for i in np.flatnonzero(have < num_samples):
                got = x[i][accept[i]]
                kept[i].append(got)
                have[i] += int(got.shape[0])
        if (have < num_samples).any():
            raise RuntimeError(
                f"road prior: rejection sampling kept only {int(have.min())} of {num_samples} "
                f"draws in 64 rounds (ε = {self.off_road_weight})"
            )
        return torch.stack([torch.cat(k)[:num_samples] for k in kept])


def road_weighted(
    mixture: StudentTMixture,
    roads: Sequence[RoadRegion],
    off_road_weight: float,
    *,
    seed: int = 0,
) -> StudentTMixture | RoadWeightedMixture:
    """``mixture`` itself for ε = 1, else its :class:`RoadWeightedMixture`."""
    if math.isclose(off_road_weight, 1.0):
        return mixture
    return RoadWeightedMixture.build(mixture, roads, off_road_weight, seed=seed)


def road_nll(
    log_p_gt: np.ndarray, on_road_gt: np.ndarray, road_mass: np.ndarray, off_road_weight: float
) -> np.ndarray:
    """−ln p_road(g) per sample from ln p(g), 1{g on the road} and the road mass m of p.

    −ln p_road(g) = −ln p(g) − ln w(g) + ln(m + ε (1 − m)) (module doc).
    """
    e = off_road_weight
    w = on_road_gt + e * (1.0 - on_road_gt)
    return -(log_p_gt + np.log(w) - np.log(road_mass + e * (1.0 - road_mass)))


class RoadWeightTry(NamedTuple):
    """One ε of :func:`fit_road_weight` (on the tuning split)."""

    road_weight: float
    goal_nll: float
    road_mass: float


@torch.no_grad()
def fit_road_weight(
    model: torch.nn.Module,
    dataset: SampleSource,
    grid: Sequence[float] = ROAD_WEIGHT_GRID,
    *,
    batch_size: int = 64,
    density_temperature: float = 1.0,
    num_draws: int = ROAD_PRIOR_DRAWS,
    seed: int = 0,
) -> tuple[float, list[RoadWeightTry]]:
    """Choose the off-road weight ε on a tuning split by the mean goalNLL (least wins).

    For every sample the road mass m of the (τ-tempered) density and whether the truth is on
    the road are measured once; then for every ε, −ln p_road(g) = −ln p(g) − ln w_ε(g) +
    ln(m + ε (1 − m)) in closed form. Use a split carved from *training* recordings, never
    scored rows.

    Args:
        model: A GNeVA model.
        dataset: Tuning rows (anything with ``__len__`` / ``__getitem__`` and ideally a
            ``collate_fn``).
        grid: ε values in (0, 1] (ties: the one closest to 1).
        batch_size: Samples per batch.
        density_temperature: τ of the density the prior re-weights.
        num_draws: Draws per sample that estimate m.
        seed: Seed of the draws.

    Returns:
        (best ε, one :class:`RoadWeightTry` per ε in grid order).
    """
    from gneva_data.batch import batch_to
    from gneva_data.errors import GnevaError

    if not grid or any(not 0.0 < e <= 1.0 for e in grid):
        raise GnevaError(f"fit_road_weight: the grid must hold ε in (0, 1], found {list(grid)}")
    device = next(model.parameters()).device
    collate = default_collate(dataset)
    lp_gt, on_gt, mass = [], [], []
    was_training = model.training
    model.train(False)
    try:
        for bi, start in enumerate(range(0, len(dataset), batch_size)):
            batch = collate(
                [dataset[i] for i in range(start, min(len(dataset), start + batch_size))]
            )
            batch = batch_to(batch, device)
            goal, _, has = last_valid_future(batch)
            if not bool(has.any()):
                continue
            mix = posterior_predictive(model(batch), scale_temperature=density_temperature)
            roads = road_regions(batch)
            with torch.random.fork_rng(devices=[device] if device.type == "cuda" else []):
                torch.manual_seed(seed + bi)
                x = mix.sample(num_draws)
            keep = has.cpu().numpy().astype(bool)
            g = goal.to(mix.loc.dtype).unsqueeze(1)
            lp_gt.append(mix.log_prob(g)[:, 0].cpu().numpy()[keep])
            on_gt.append(_on_road(roads, g)[:, 0].cpu().numpy()[keep])
            mass.append(_on_road(roads, x).mean(1).cpu().numpy()[keep])
    finally:
        model.train(was_training)
    if not lp_gt:
        raise GnevaError(f"fit_road_weight: none of the {len(dataset)} samples has a future")
    lp, on, m = (np.concatenate(a).astype(np.float64) for a in (lp_gt, on_gt, mass))
    tries = []
    for e in grid:
        nll = road_nll(lp, on, m, e)
        on_mass = m / (m + e * (1 - m))
        tries.append(RoadWeightTry(float(e), float(np.mean(nll)), float(np.mean(on_mass))))
    best = min(tries, key=lambda t: (t.goal_nll, abs(t.road_weight - 1.0)))
    return best.road_weight, tries
