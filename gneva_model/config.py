"""Model and training configuration (typed dataclasses with validated dict round trips).

Also the inference defaults (NMS) and :class:`EvalOptions`, the options of ``gneva eval``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Self

from gneva_data.errors import ConfigError
from gneva_data.progress import Reporter
from gneva_data.types import MAP_ATTR_NAMES, AgentType, MapElementType
from gneva_model.heads import HEAD_NAMES
from gneva_model.metrics import MATRIX_METRIC


def _from_dict(cls: type, data: dict[str, Any], section: str) -> Any:
    """Build dataclass ``cls`` from ``data``, rejecting unknown keys and wrong types."""
    if not isinstance(data, dict):
        raise ConfigError(f"config section {section!r}: expected a JSON object, found {data!r}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(
            f"config section {section!r}: unknown key(s) {unknown} "
            f"(expected some of {sorted(fields)})"
        )
    defaults = cls()
    kwargs: dict[str, Any] = {}
    for name, value in data.items():
        default = getattr(defaults, name)
        if value is not None and default is not None:
            ok = isinstance(value, type(default)) or (
                isinstance(default, float) and isinstance(value, int)
            )
            if isinstance(value, bool) and not isinstance(default, bool):
                ok = False
            if not ok:
                raise ConfigError(
                    f"config section {section!r}, key {name!r}: expected "
                    f"{type(default).__name__}, found {value!r}"
                )
            if isinstance(default, float):
                value = float(value)
        elif value is not None and (isinstance(value, bool) or not isinstance(value, int | float)):
            raise ConfigError(
                f"config section {section!r}, key {name!r}: expected a number or null, "
                f"found {value!r}"
            )
        kwargs[name] = value
    obj = cls(**kwargs)
    obj.validate()
    return obj


@dataclass
class _ConfigSection:
    """The dict round trip of a config dataclass, one section (``SECTION``) of config.json."""

    #: The config.json section (``"model"`` / ``"train"``), also named in error messages.
    SECTION: ClassVar[str]

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-serialisable dict."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Self:
        """Inverse of :meth:`to_dict`; raises :class:`ConfigError` on unknown keys / bad values."""
        return _from_dict(cls, data, cls.SECTION)  # type: ignore[no-any-return]


#: The paper's NMS goal sampling: circle radius r (m) and IoU threshold γ (Algorithm 1).
PAPER_NMS_RADIUS_M = 2.0
PAPER_NMS_IOU = 0.0
#: gneva's inference defaults (``gneva eval``, ``predict``), chosen on the official INTERACTION
#: validation recordings (docs/results.md "Inference defaults": r = 1 m, γ = 0.25 gave minFDE6
#: 0.875 m and MR6_interaction 0.163 against 1.271 m and 0.500 with the paper's r = 2 m, γ = 0:
#: the paper's settings keep goals >= 4 m apart, too far for the 1 m lateral miss band); the
#: paper's stay available as options (``gneva eval --nms-radius-m 2 --nms-iou 0``).
DEFAULT_NMS_RADIUS_M = 1.0
DEFAULT_NMS_IOU = 0.25


@dataclass(frozen=True)
class GoalSampling:
    """How GNeVA's goal distribution becomes K goals at inference (NMS, paper Algorithm 1).

    One value serves every path that scores a run (``gneva eval``'s tables and submission, the
    cross-scenario matrix ``gneva eval --runs ... --matrix-splits ...``), so they cannot drift
    apart; the defaults are gneva's inference defaults (:data:`DEFAULT_NMS_RADIUS_M`,
    :data:`DEFAULT_NMS_IOU`, K = 6).

    Attributes:
        k: Goals (modes) K.
        radius_m: NMS circle radius r, metres.
        iou: NMS IoU threshold γ in [0, 1).
    """

    k: int = 6
    radius_m: float = DEFAULT_NMS_RADIUS_M
    iou: float = DEFAULT_NMS_IOU


#: The goal sampling of every scoring path unless told otherwise (gneva's inference defaults).
DEFAULT_SAMPLING = GoalSampling()


def fixed_sampling(
    radius_m: float | None, iou: float | None, k: int = GoalSampling.k
) -> GoalSampling | None:
    """The goal sampling of ``--nms-radius-m`` / ``--nms-iou``, or None when neither is given.

    The one not given takes its default; None leaves the choice to the caller (e.g. tuned per
    run by a protocol).
    """
    if radius_m is None and iou is None:
        return None
    return GoalSampling(
        k=k,
        radius_m=DEFAULT_NMS_RADIUS_M if radius_m is None else radius_m,
        iou=DEFAULT_NMS_IOU if iou is None else iou,
    )


#: The goal heads a model config can name (``GnevaConfig.head``; the registry in heads.py).
HEADS = HEAD_NAMES
#: How q(z) is chosen in GNeVA's training (:func:`gneva_model.nn.distributions.assignment_log_q`).
ASSIGNMENTS = ("elbo", "nearest")
#: Where GNeVA's component means η_c come from (``GnevaConfig.goal_means``; docs/design.md
#: "Density options"): ``context`` (the paper: an MLP of the context feature) or ``lanes``
#: (a soft pointer to a lane point of the scene's map crop plus a small offset).
GOAL_MEANS = ("context", "lanes")
#: Where the goal heads' outputs are measured from (``GnevaConfig.goal_anchor``; docs/design.md
#: "Density options"): ``origin`` (the paper: the target's position), ``velocity`` (the
#: constant-velocity goal x_H + v_H · T·dt, so the head predicts the deviation from it) or
#: ``acceleration`` (the same along v_H, with the observed change of speed carried on, damped).
GOAL_ANCHORS = ("origin", "velocity", "acceleration")


@dataclass
class GnevaConfig(_ConfigSection):
    """Sizes of the GNeVA network (paper defaults) and its density options.

    Two defaults are not the paper's: ``kl_weight = 0.1`` and ``goal_anchor = "velocity"``,
    chosen on a tuning split of training recordings by the rule of docs/results.md "Choosing
    the defaults" (the best goalNLL among the variants whose minFDE6 is within 2 % of the paper
    objective's); ``kl_weight=1.0, goal_anchor="origin"`` is the paper's model
    (:data:`LEGACY_MODEL_KEYS`, docs/configs/paper.json).

    Attributes:
        num_components: C, mixture components of the goal distribution.
        hidden_size: F, width of every encoder / attention layer.
        subgraph_layers: Polyline-subgraph layers (VectorNet) for map and agent encoders.
        context_layers: Lc, self-attention layers over [map; target; others].
        interaction_layers: Li, self-attention layers over [target; others at step H].
        num_heads: Attention heads (must divide ``hidden_size``).
        history_steps: H the model was trained with (taken from the data when None; the
            network itself accepts any H).
        future_steps: T, trajectory length predicted by the trajectory network.
        max_polyline_points: Cut length of map polylines used by collate.
        map_attr_dim: Number of map attribute columns (``len(MAP_ATTR_NAMES)``).
        num_agent_types: Size of the agent-type embedding table.
        num_map_types: Size of the map-type embedding table.
        type_embedding_dim: Width of the agent / map type embeddings.
        goal_scale_m: η_c = goal_scale_m · MLP(context): the head works in units of this
            many metres, so that goals tens of metres away are reachable from initialisation.
        prior_beta0_init: Initial β0 of the learned Normal-Wishart prior (small = weak prior on
            the means; see ``NormalWishartPrior``).
        eps: Added after softplus to keep β, ν − (D − 1) and Cholesky diagonals positive.
        head: The goal head: ``gneva`` (the variational Normal-Wishart mixture) or
            ``regression`` (the point-estimate comparator: ``num_components`` regressed goals
            with confidences, winner-takes-all; :class:`gneva_model.nn.model.GoalRegressor`).
        kl_weight: λ, weight of the Normal-Wishart KL in the stage-1 objective (GNeVA head only;
            1 = the paper's ELBO; docs/design.md "Goal heads", "Density options").
        assignment: q(z) in training: ``elbo`` (the paper's optimal responsibilities) or
            ``nearest`` (one-hot on the component mean closest to the goal; see
            :func:`gneva_model.nn.distributions.assignment_log_q`).
        goal_means: Where the component means η_c come from: ``context`` (the paper:
            η_c = goal_scale_m · MLP(context)) or ``lanes`` (η_c = a soft pointer into the lane
            centerline points of the map crop + a small offset; :class:`gneva_model.nn.model.LaneAnchors`).
        goal_anchor: What both goal heads' outputs are added to: ``origin`` (the paper: the
            target's last position, the frame's origin) or ``velocity`` (the constant-velocity
            goal x_H + v_H · T · 0.1 s of the target's last observed state; GNeVA's prior mean
            η0 moves with it) or ``acceleration`` (along v_H, the distance |v_H|·t + ½·κ·a·t²,
            t = T · 0.1 s, a the observed change of speed over the history, clipped; see
            :meth:`gneva_model.nn.model.GnevaModel.goal_anchor`). Without an anchor a goal tens
            of metres ahead must come out of the MLP, which extrapolates badly to speeds rare in
            training (docs/results.md).
    """

    num_components: int = 6
    hidden_size: int = 128
    subgraph_layers: int = 3
    context_layers: int = 3
    interaction_layers: int = 1
    num_heads: int = 4
    history_steps: int | None = None
    future_steps: int = 30
    max_polyline_points: int = 20
    map_attr_dim: int = len(MAP_ATTR_NAMES)
    num_agent_types: int = len(AgentType)
    num_map_types: int = len(MapElementType)
    type_embedding_dim: int = 16
    goal_scale_m: float = 10.0
    eps: float = 1e-4
    prior_beta0_init: float = 1e-3
    head: str = "gneva"
    kl_weight: float = 0.1
    assignment: str = "elbo"
    goal_means: str = "context"
    goal_anchor: str = "velocity"

    SECTION: ClassVar[str] = "model"

    def validate(self) -> Self:
        """Raise :class:`ConfigError` if a size is not usable."""
        for name in (
            "num_components",
            "hidden_size",
            "subgraph_layers",
            "num_heads",
            "future_steps",
            "max_polyline_points",
            "num_agent_types",
            "num_map_types",
            "type_embedding_dim",
        ):
            if getattr(self, name) < 1:
                raise ConfigError(f"model config: {name} must be >= 1, found {getattr(self, name)}")
        for name in ("context_layers", "interaction_layers", "map_attr_dim"):
            if getattr(self, name) < 0:
                raise ConfigError(f"model config: {name} must be >= 0, found {getattr(self, name)}")
        if self.hidden_size % 2 or self.hidden_size % self.num_heads:
            raise ConfigError(
                f"model config: hidden_size ({self.hidden_size}) must be even and divisible by "
                f"num_heads ({self.num_heads})"
            )
        if self.history_steps is not None and self.history_steps < 1:
            raise ConfigError(
                f"model config: history_steps must be >= 1, found {self.history_steps}"
            )
        if not self.prior_beta0_init > 0:
            raise ConfigError(
                f"model config: prior_beta0_init must be > 0, found {self.prior_beta0_init}"
            )
        if not self.goal_scale_m > 0:
            raise ConfigError(f"model config: goal_scale_m must be > 0, found {self.goal_scale_m}")
        if not self.eps > 0:
            raise ConfigError(f"model config: eps must be > 0, found {self.eps}")
        if self.head not in HEADS:
            raise ConfigError(f"model config: head must be one of {HEADS}, found {self.head!r}")
        if not self.kl_weight >= 0:
            raise ConfigError(f"model config: kl_weight must be >= 0, found {self.kl_weight}")
        if self.assignment not in ASSIGNMENTS:
            raise ConfigError(
                f"model config: assignment must be one of {ASSIGNMENTS}, found {self.assignment!r}"
            )
        if self.goal_means not in GOAL_MEANS:
            raise ConfigError(
                f"model config: goal_means must be one of {GOAL_MEANS}, found {self.goal_means!r}"
            )
        if self.goal_anchor not in GOAL_ANCHORS:
            raise ConfigError(
                f"model config: goal_anchor must be one of {GOAL_ANCHORS}, found "
                f"{self.goal_anchor!r}"
            )
        return self


#: What a run's saved ``model`` section means for a key it lacks: the value every run had before
#: the key existed (the paper's), whatever today's default is. Reading a run applies these
#: (:class:`gneva_model.training.run_config.RunConfig`), so a changed default never changes an
#: old run's model.
LEGACY_MODEL_KEYS: dict[str, Any] = {
    "kl_weight": 1.0,
    "assignment": "elbo",
    "goal_means": "context",
    "goal_anchor": "origin",
}


DEVICES = ("cpu", "cuda")
#: Groupings of the evaluation tables (besides "all").
GROUP_BY = ("label", "location")


@dataclass
class TrainConfig(_ConfigSection):
    """Training schedule of both stages (optimiser, learning rates, epochs, device).

    Paper: AdamW, wd 1e-3, batch 64, warm-up 1000 steps to 1e-3, cosine to 3e-7, 36 epochs.

    Attributes:
        epochs: Stage-1 (spatial model) epochs.
        trajectory_epochs: Stage-2 (trajectory network) epochs; ``None`` means ``epochs``.
        batch_size: Samples per optimiser step (per process under DDP).
        lr: Peak learning rate after warm-up.
        min_lr: Final learning rate of the cosine decay.
        warmup_steps: Linear warm-up steps; capped at 10 % of a stage's steps (see
            :func:`gneva_model.training.schedule.effective_warmup_steps`).
        weight_decay: AdamW weight decay.
        huber_delta_m: Huber transition of the stage-2 trajectory loss, metres.
        grad_clip_norm: Clip the global gradient norm to this value (``None``: no clipping).
        seed: Seed of torch / numpy / the sampler shuffles.
        num_workers: DataLoader workers.
        device: ``cpu`` or ``cuda``.
        log_every: Write a metrics line every this many optimiser steps.
        checkpoint_every: Also write the stage checkpoint every this many steps (0: only at
            epoch ends, at the end of a stage and when stopped by ``max_steps``).
        max_minutes: Wall-clock budget of the whole training (both stages) in minutes; the
            step counts (and so the schedules) are fitted to it and ``epochs`` /
            ``trajectory_epochs`` are ignored (:class:`gneva_model.training.train.BudgetPlan`).
            ``None``: epoch-based training.
        trajectory_share: Share of a ``max_minutes`` budget given to stage 2 (the trajectory
            network); stage 1 gets the rest.
        spatial_steps, trajectory_steps: Equal-steps mode: train each stage for exactly this
            many optimiser steps (the warm-up + cosine schedule spans them; ``epochs`` is
            ignored for that stage). Unlike ``max_minutes`` the result does not depend on the
            machine's load, so comparisons use it (docs/design.md "Training"). ``None``:
            epochs (or the budget) decide. Cannot be combined with ``max_minutes``.
    """

    epochs: int = 36
    trajectory_epochs: int | None = None
    batch_size: int = 64
    lr: float = 1e-3
    min_lr: float = 3e-7
    warmup_steps: int = 1000
    weight_decay: float = 1e-3
    huber_delta_m: float = 1.0
    grad_clip_norm: float | None = None
    seed: int = 0
    num_workers: int = 0
    device: str = "cpu"
    log_every: int = 10
    checkpoint_every: int = 0
    max_minutes: float | None = None
    trajectory_share: float = 0.15
    spatial_steps: int | None = None
    trajectory_steps: int | None = None

    SECTION: ClassVar[str] = "train"

    @property
    def stage2_epochs(self) -> int:
        """Trajectory-network epochs (``trajectory_epochs`` or ``epochs``)."""
        return self.epochs if self.trajectory_epochs is None else self.trajectory_epochs

    @property
    def trains_nothing(self) -> bool:
        """Whether neither stage has a step to take (0 epochs each, no steps, no budget)."""
        if self.max_minutes is not None:
            return False
        spatial = self.spatial_steps if self.spatial_steps is not None else self.epochs
        trajectory = (
            self.trajectory_steps if self.trajectory_steps is not None else self.stage2_epochs
        )
        return spatial == 0 and trajectory == 0

    def validate(self) -> Self:
        """Raise :class:`ConfigError` if a value is not usable."""
        if self.epochs < 0 or self.stage2_epochs < 0:
            raise ConfigError(
                f"train config: epochs must be >= 0, found epochs={self.epochs}, "
                f"trajectory_epochs={self.trajectory_epochs}"
            )
        if self.batch_size < 1:
            raise ConfigError(f"train config: batch_size must be >= 1, found {self.batch_size}")
        if not (self.lr > 0 and 0 <= self.min_lr <= self.lr):
            raise ConfigError(
                f"train config: need lr > 0 and 0 <= min_lr <= lr, found lr={self.lr}, "
                f"min_lr={self.min_lr}"
            )
        for name in ("warmup_steps", "num_workers", "checkpoint_every"):
            if getattr(self, name) < 0:
                raise ConfigError(f"train config: {name} must be >= 0, found {getattr(self, name)}")
        if self.log_every < 1:
            raise ConfigError(f"train config: log_every must be >= 1, found {self.log_every}")
        if self.weight_decay < 0 or self.huber_delta_m <= 0:
            raise ConfigError(
                "train config: need weight_decay >= 0 and huber_delta_m > 0, found "
                f"{self.weight_decay}, {self.huber_delta_m}"
            )
        if self.grad_clip_norm is not None and not self.grad_clip_norm > 0:
            raise ConfigError(
                f"train config: grad_clip_norm must be > 0, found {self.grad_clip_norm}"
            )
        if self.max_minutes is not None and not (
            math.isfinite(self.max_minutes) and self.max_minutes > 0
        ):
            raise ConfigError(f"train config: max_minutes must be > 0, found {self.max_minutes}")
        for name in ("spatial_steps", "trajectory_steps"):
            value = getattr(self, name)
            if value is not None and value < 1:
                raise ConfigError(f"train config: {name} must be >= 1, found {value}")
            if value is not None and self.max_minutes is not None:
                raise ConfigError(
                    f"train config: {name} and max_minutes cannot be combined (equal steps "
                    "or a wall-clock budget, not both)"
                )
        if not 0.0 < self.trajectory_share < 1.0:
            raise ConfigError(
                f"train config: trajectory_share must be in (0, 1), found {self.trajectory_share}"
            )
        if self.device not in DEVICES:
            raise ConfigError(
                f"train config: device must be one of {DEVICES}, found {self.device!r}"
            )
        return self


@dataclass(frozen=True)
class EvalOptions:
    """What one ``gneva eval`` call evaluates and writes (its command-line options, parsed).

    Attributes:
        cache: Cache folder.
        run: Run directory (``gneva train``); may be None with ``baselines_only`` or a matrix.
        split: train / val / test, or a split file name under ``CACHE/splits``.
        scenario: Keep only samples with this :class:`gneva_data.types.ScenarioLabel` value (None: all).
        by: Extra tables per group: one of :data:`GROUP_BY`, or None.
        metrics: The metric column set, one of :data:`gneva_model.metrics.METRIC_SET_NAMES`.
        out: Where the metrics (or the matrix) go as JSON; None: not written.
        markdown: Where the markdown tables go; None: not written.
        submission: Folder of the INTERACTION submission CSVs; None: not written.
        batch_size: Samples per batch.
        history_steps: Cut histories to N steps (None: the run's training history).
        k: Goals (modes) K.
        nms_radius_m: NMS goal sampling circle radius r, metres.
        nms_iou: NMS goal sampling IoU threshold γ in [0, 1).
        device: torch device of the model.
        density_temperature: Post-hoc density calibration τ (Student-t scale × τ; 1: the paper's).
        density_dof: Post-hoc Student-t dof override (None: the paper's ν + 1 − D).
        road_weight: The road prior's off-road weight ε in (0, 1] (1: off;
            :mod:`gneva_model.evaluation.road_prior`).
        plots: Folder of the reliability diagram and sharpness histogram; None: not drawn.
        baselines_only: Only the constant-velocity baselines (no run).
        progress: Progress (a :class:`gneva_data.progress.Reporter`, or True / False).
        runs: Cross-scenario matrix rows, name → run dir (None: no matrix; goes with
            ``matrix_splits``).
        matrix_splits: Cross-scenario matrix columns, name → split.
        metric: The matrix cell metric (a name of :data:`gneva_model.metrics.METRIC_NAMES`).
        future_steps: Score the first N future steps (None: the run's T when the samples are
            longer, e.g. a T = 30 run on Argoverse 2's T = 60 samples).
        allow_nonfinite: Score NaN / inf predictions as misses (counted in the output)
            instead of failing.
    """

    cache: Path
    run: Path | None = None
    split: str = "val"
    scenario: str | None = None
    by: str | None = None
    metrics: str = "all"
    out: Path | None = None
    markdown: Path | None = None
    submission: Path | None = None
    batch_size: int = 64
    history_steps: int | None = None
    k: int = 6
    nms_radius_m: float = DEFAULT_NMS_RADIUS_M
    nms_iou: float = DEFAULT_NMS_IOU
    device: str = "cpu"
    density_temperature: float = 1.0
    density_dof: float | None = None
    road_weight: float = 1.0
    plots: Path | None = None
    baselines_only: bool = False
    progress: bool | Reporter = True
    runs: Mapping[str, Path] | None = None
    matrix_splits: Mapping[str, str] | None = None
    metric: str = MATRIX_METRIC
    future_steps: int | None = None
    allow_nonfinite: bool = False

    @property
    def sampling(self) -> GoalSampling:
        """The goal sampling of every GNeVA prediction of this call (``--k``, ``--nms-*``)."""
        return GoalSampling(k=self.k, radius_m=self.nms_radius_m, iou=self.nms_iou)

    @property
    def is_matrix(self) -> bool:
        """Whether this call builds the cross-scenario matrix (``runs`` × ``matrix_splits``)."""
        return self.runs is not None

    @property
    def split_label(self) -> str:
        """The split as the tables name it: ``val``, or ``val (roundabout)`` with a scenario."""
        return self.split if self.scenario is None else f"{self.split} ({self.scenario})"
