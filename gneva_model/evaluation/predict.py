"""Inference glue: posterior predictive → candidate goals → NMS → trajectories (+ goal NLL).

Frames: everything the model sees and returns is in the target frame (metres);
:func:`to_world` maps it back with the batch's ``origin_xy`` / ``heading_rad``, the same maths as
``gneva_data.sample.FrameTransform.points_to_world``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol, cast

import torch
from torch import Tensor

from gneva_data.batch import BatchLike
from gneva_data.errors import GnevaError
from gneva_model.config import DEFAULT_SAMPLING, GoalSampling
from gneva_model.evaluation.batches import last_valid_future as last_valid_future  # re-exported
from gneva_model.evaluation.road_prior import road_weighted
from gneva_model.evaluation.roads import road_regions
from gneva_model.evaluation.sampling import (
    DEFAULT_NMS_IOU,
    DEFAULT_NMS_RADIUS_M,
    CandidateGrid,
    nms_select,
)
from gneva_model.heads import head_of
from gneva_model.nn.distributions import SpatialParams, StudentTMixture, posterior_predictive
from gneva_model.nn.model import RegressionOutput


class SpatialWithContext(SpatialParams, Protocol):
    """Posterior parameters plus the context feature (``gneva_model.nn.model.SpatialOutput``)."""

    @property
    def context(self) -> Tensor:
        """(B, F) context feature that conditions the trajectory network."""


class GoalModel(Protocol):
    """What :func:`predict` needs of ``gneva_model.nn.model.GNeVA``."""

    training: bool

    def __call__(self, batch: BatchLike) -> object:
        """The head's output of a batch (GNeVA: a :class:`SpatialWithContext`)."""

    def trajectory(self, context: Tensor, goals: Tensor) -> Tensor:
        """Trajectories (B, K, T, 2) to goals (B, K, 2) given context (B, F); target frame, m."""

    def train(self, mode: bool = True) -> object:
        """Set training (``mode`` True) or evaluation mode, as ``nn.Module.train``."""


@dataclass
class Prediction:
    """K predicted goals and trajectories per sample (target frame, metres).

    Attributes:
        goals: (B, K, 2) NMS-selected goals.
        goal_confidence: (B, K) mixture density of each goal normalised over the K (0 for invalid
            slots, which only occur when fewer than K candidates survive NMS).
        goal_valid: (B, K) bool.
        trajectories: (B, K, T, 2) from ``model.trajectory(context, goals)``.
        goal_nll: (B,) −ln p(g_gt) (nats) at the last valid future step, NaN for samples without a
            valid future; None when the batch has no futures at all, or for a model without a
            goal density (the regression comparator).
        mixture: the posterior predictive (None for the regression comparator).
    """

    goals: Tensor
    goal_confidence: Tensor
    goal_valid: Tensor
    trajectories: Tensor
    goal_nll: Tensor | None
    mixture: StudentTMixture | None


@dataclass(frozen=True)
class PredictSettings:
    """What a head's inference needs besides the model output (:func:`predict_nms_grid`'s args).

    Attributes:
        k: Goals K.
        nms_grid: The (NMS circle radius r m, IoU threshold γ) settings, one
            :class:`Prediction` per entry (:func:`predict`: one entry).
        density_temperature: Post-hoc density calibration τ (1: the paper's predictive).
        density_dof: Replace every Student-t dof (None: the paper's).
        calibrated_goals: NMS samples the goals from the calibrated density.
        road_weight: The road prior's off-road weight ε (1: off;
            :mod:`gneva_model.evaluation.road_prior`).
        candidates: The dense candidate set NMS picks from
            (:class:`gneva_model.evaluation.sampling.CandidateGrid`).
    """

    k: int = 6
    nms_grid: tuple[tuple[float, float], ...] = ((DEFAULT_NMS_RADIUS_M, DEFAULT_NMS_IOU),)
    density_temperature: float = 1.0
    density_dof: float | None = None
    calibrated_goals: bool = False
    road_weight: float = 1.0
    candidates: CandidateGrid = field(default_factory=CandidateGrid)

    @classmethod
    def of(
        cls,
        sampling: GoalSampling = DEFAULT_SAMPLING,
        *,
        density_temperature: float = 1.0,
        density_dof: float | None = None,
        calibrated_goals: bool = False,
        road_weight: float = 1.0,
    ) -> PredictSettings:
        """The settings of one goal sampling (K, r, γ): one entry in ``nms_grid``."""
        return cls(
            k=sampling.k,
            nms_grid=((sampling.radius_m, sampling.iou),),
            density_temperature=density_temperature,
            density_dof=density_dof,
            calibrated_goals=calibrated_goals,
            road_weight=road_weight,
        )

    @property
    def sampling(self) -> GoalSampling:
        """The goal sampling of the first ``nms_grid`` entry (K, r, γ)."""
        radius_m, iou = self.nms_grid[0]
        return GoalSampling(k=self.k, radius_m=radius_m, iou=iou)


#: A head's inference (``HeadSpec.predict``): (model, its output, batch, settings) → K goals and
#: trajectories, one :class:`Prediction` per entry of ``settings.nms_grid``.
PredictFn = Callable[[Any, Any, Any, PredictSettings], list[Prediction]]


def predict_regression(
    model: GoalModel, out: RegressionOutput, batch: BatchLike, settings: PredictSettings
) -> list[Prediction]:
    """The comparator's inference (``HeadSpec.predict``): its K most confident regressed goals.

    The softmax confidences are renormalised over the K; no density (``goal_nll``, ``mixture``
    None). No NMS: every entry of ``settings.nms_grid`` gets the same K goals.
    """
    return [_regression_goals(model, out, settings.k) for _ in settings.nms_grid]


def _regression_goals(model: GoalModel, out: RegressionOutput, k: int) -> Prediction:
    conf = torch.softmax(out.logits, dim=-1)
    k = min(k, conf.shape[-1])
    top, order = conf.topk(k, dim=-1)
    goals = torch.gather(out.goals, 1, order.unsqueeze(-1).expand(-1, -1, 2))
    traj = model.trajectory(out.context, goals)
    return Prediction(
        goals=goals,
        goal_confidence=top / top.sum(-1, keepdim=True),
        goal_valid=torch.ones_like(top, dtype=torch.bool),
        trajectories=traj,
        goal_nll=None,
        mixture=None,
    )


def goal_nll(mixture: StudentTMixture, goal_xy: Tensor, has_goal: Tensor) -> Tensor:
    """−ln p(g_gt) (B,) under the mixture; NaN where ``has_goal`` is False."""
    nll = -mixture.log_prob(goal_xy.to(mixture.loc.dtype).unsqueeze(1))[:, 0]
    return torch.where(has_goal, nll, torch.full_like(nll, float("nan")))


@torch.no_grad()
def select_goals(
    mixture: StudentTMixture,
    *,
    k: int = 6,
    radius_m: float = DEFAULT_NMS_RADIUS_M,
    iou_threshold: float = DEFAULT_NMS_IOU,
    candidates: CandidateGrid = CandidateGrid(),  # noqa: B008 (frozen: one shared default)
) -> tuple[Tensor, Tensor, Tensor]:
    """Candidates → mixture log density → NMS → confidences.

    Returns:
        goals (B, K, 2), goal_confidence (B, K) (softmax of the chosen log densities, 0 for
        invalid slots), valid (B, K).
    """
    cands = candidates.candidates(mixture)
    lp = mixture.log_prob(cands)
    goals, glp, valid = nms_select(cands, lp, k=k, radius_m=radius_m, iou_threshold=iou_threshold)
    conf = torch.softmax(glp, dim=-1)  # invalid slots have −inf → weight 0
    return goals, conf, valid


@torch.no_grad()
def predict(
    model: GoalModel, batch: BatchLike, settings: PredictSettings = PredictSettings()
) -> Prediction:
    """Run the model in eval mode without gradients and pick K goals by NMS.

    ``settings`` (:class:`PredictSettings`; :meth:`PredictSettings.of` builds it from one
    :class:`~gneva_model.config.GoalSampling`) holds one (r, γ) entry. The model's
    train/eval mode is restored afterwards. ``density_temperature`` (τ) and ``density_dof``
    are the post-hoc calibration of the posterior predictive
    (:func:`gneva_model.nn.distributions.posterior_predictive`; τ = 1, None: the paper's): they
    change the reported density (``mixture``, goalNLL, the density metrics). NMS samples the
    K goals from the paper's density unless ``calibrated_goals`` (the goal-sampling settings
    are tuned for it; docs/design.md "Density calibration"), so a calibration leaves the goals,
    trajectories and the goal-level metrics unchanged. ``road_weight`` (ε < 1) applies the
    road prior of :mod:`gneva_model.evaluation.road_prior` to both the goal density and the
    reported one (the goals move onto the road; 1: off).

    Raises:
        GnevaError: ``settings.nms_grid`` holds more than one entry (use
            :func:`predict_nms_grid`).
    """
    if len(settings.nms_grid) != 1:
        raise GnevaError(
            f"predict: one (radius, IoU) entry expected, found {len(settings.nms_grid)}: "
            "use predict_nms_grid"
        )
    return predict_nms_grid(model, batch, settings)[0]


@torch.no_grad()
def predict_nms_grid(
    model: GoalModel, batch: BatchLike, settings: PredictSettings
) -> list[Prediction]:
    """:func:`predict` for every (radius m, IoU γ) of ``settings.nms_grid``, one per entry.

    The forward pass, the densities and the scored candidates are shared by the entries: only
    NMS and the trajectory network run per entry (what tuning the NMS needs).
    """
    was_training = model.training
    model.train(False)
    try:
        out = model(batch)
        predict_fn = cast(PredictFn, head_of(model).predictor())
        return predict_fn(model, out, batch, settings)
    finally:
        model.train(was_training)


def predict_mixture(
    model: GoalModel, out: SpatialWithContext, batch: BatchLike, settings: PredictSettings
) -> list[Prediction]:
    """GNeVA's inference (``HeadSpec.predict``): posterior predictive → NMS → trajectories.

    One :class:`Prediction` per entry of ``settings.nms_grid``; the densities and the scored
    candidates are shared by the entries. See :func:`predict` for the calibration settings and
    the road prior; goalNLL where the batch has futures.
    """
    s = settings
    mixture = posterior_predictive(
        out, scale_temperature=s.density_temperature, dof_override=s.density_dof
    )
    paper = s.density_temperature == 1.0 and s.density_dof is None
    goal_density = mixture if s.calibrated_goals or paper else posterior_predictive(out)
    if s.road_weight != 1.0:
        roads = road_regions(batch)
        mixture = road_weighted(mixture, roads, s.road_weight)
        goal_density = (
            mixture
            if s.calibrated_goals or paper
            else road_weighted(goal_density, roads, s.road_weight)
        )
    cands = s.candidates.candidates(goal_density)
    lp = goal_density.log_prob(cands)
    nll: Tensor | None = None
    if "target_future_xy" in batch and bool(batch.get("has_future", torch.ones(1)).any()):
        goal_xy, _, has = last_valid_future(batch)
        nll = goal_nll(mixture, goal_xy, has)
    preds = []
    for radius_m, iou_threshold in s.nms_grid:
        goals, glp, valid = nms_select(
            cands, lp, k=s.k, radius_m=radius_m, iou_threshold=iou_threshold
        )
        conf = torch.softmax(glp, dim=-1)  # invalid slots have −inf → weight 0
        traj = model.trajectory(out.context, goals.to(out.context.dtype))
        preds.append(
            Prediction(
                goals=goals,
                goal_confidence=conf,
                goal_valid=valid,
                trajectories=traj,
                goal_nll=nll,
                mixture=mixture,
            )
        )
    return preds


def to_world(xy_target: Tensor, batch: BatchLike) -> Tensor:
    """Target-frame points (B, ..., 2) → world/city frame (B, ..., 2) float64.

    world = p Rᵀ + origin, R = [[cos h, −sin h], [sin h, cos h]], h = ``heading_rad`` (B,),
    origin = ``origin_xy`` (B, 2) — ``FrameTransform.points_to_world`` batched.
    """
    p = xy_target.to(torch.float64)
    h = batch["heading_rad"].to(torch.float64)
    o = batch["origin_xy"].to(torch.float64)
    extra = p.dim() - 2
    shape = (p.shape[0],) + (1,) * extra
    c, s = torch.cos(h).reshape(shape), torch.sin(h).reshape(shape)
    x, y = p[..., 0], p[..., 1]
    wx = c * x - s * y + o[:, 0].reshape(shape)
    wy = s * x + c * y + o[:, 1].reshape(shape)
    return torch.stack([wx, wy], dim=-1)
