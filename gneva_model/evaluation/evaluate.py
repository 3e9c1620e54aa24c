"""Evaluation of GNeVA and the constant-velocity baselines on a cached dataset.

:func:`evaluate` runs every model over a :class:`~gneva_data.dataset.GnevaDataset`, computes
per-sample metrics with :func:`gneva_model.metrics.compute_metrics` and aggregates them per
group (``"all"`` plus each scenario label or location). :class:`EvalResult` renders the tables
as JSON and markdown. :func:`cross_scenario_matrix` builds the paper's Table 3 (train sets ×
validation scenario labels).

Model outputs are read duck-typed from a *predictor*: a callable ``batch -> output`` where the
output has ``trajectories`` (B, K, T, 2) target frame, ``goal_confidence`` (B, K) and optionally
``goal_nll`` (B,) (``None`` when not available) — :class:`gneva_model.evaluation.predict.Prediction` fits.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Iterable, Mapping, Sequence, Sized
from collections.abc import Set as AbstractSet
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np
import polars as pl
import torch

from gneva_data.batch import Batch, BatchLike, batch_to
from gneva_data.errors import GnevaError
from gneva_data.progress import Reporter, as_reporter
from gneva_data.types import ScenarioLabel
from gneva_model.config import DEFAULT_SAMPLING, GROUP_BY, GoalSampling
from gneva_model.evaluation.batches import ModelOutput as ModelOutput  # re-exported
from gneva_model.evaluation.batches import Predictor as Predictor  # re-exported
from gneva_model.evaluation.batches import as_numpy as _np
from gneva_model.evaluation.batches import default_collate as default_collate  # re-exported
from gneva_model.evaluation.density_metrics import (
    DEFAULT_DENSITY_DRAWS,
    density_per_sample,
    group_statistic,
    scene_columns,
    wants_density,
)
from gneva_model.evaluation.road_prior import RoadWeightedMixture
from gneva_model.evaluation.roads import RoadRegion, road_regions
from gneva_model.heads import head_of
from gneva_model.metrics import ACCURACY_SET, MATRIX_METRIC, METRIC_SET_NAMES, metric_names

if TYPE_CHECKING:
    from torch.utils.data import Dataset

    from gneva_data.dataset import GnevaDataset
    from gneva_data.sample import Sample
    from gneva_model.evaluation.predict import Prediction

#: Table names of the metrics (K = 6) in the order of the table columns.
ALL_METRICS: tuple[str, ...] = metric_names(6)
#: Named column sets (K = 6); :func:`gneva_model.metrics.metric_names` gives them for any K.
METRIC_SETS: dict[str, tuple[str, ...]] = {
    n: metric_names(6, n) for n in (*METRIC_SET_NAMES, ACCURACY_SET)
}
GNEVA = "gneva"
#: Table name of a model with the regression (point-estimate) head.
REGRESSION = "regression"
CV = "constant_velocity"
CV_K = "constant_velocity_k6"


def cv_k_name(k: int) -> str:
    """Table name of the K-mode constant-velocity baseline, e.g. ``constant_velocity_k6``."""
    return f"constant_velocity_k{k}"


def model_name(model: object) -> str:
    """Table name of a trained model: its head's name (``gneva`` or ``regression``)."""
    return head_of(model).name


def caption(k: int = 6) -> str:
    """The note attached to every markdown table (for K modes)."""
    return (
        f"`{CV}` predicts a single mode (confidence 1): its minK metrics degenerate to that "
        f"mode's ADE/FDE/miss and brier-minFDE{k} equals its FDE. `{cv_k_name(k)}` varies "
        f"heading and speed (K = {k} modes). `{REGRESSION}` is the point-estimate comparator "
        "(same encoders, K regressed goals). goalNLL (nats, −ln p(g_gt) under the posterior "
        "predictive) exists only for gneva. Means over samples with a ground-truth future."
    )


#: Caption attached to every markdown table (K = 6).
CAPTION = caption(6)


@dataclass
class SimpleOutput:
    """A plain model output (used for the baselines).

    Attributes:
        trajectories: (B, K, T, 2) target frame, metres.
        goal_confidence: (B, K), rows sum to 1.
        goal_nll: (B,) or None.
    """

    trajectories: np.ndarray
    goal_confidence: np.ndarray
    goal_nll: np.ndarray | None = None


def gneva_predictor(
    model: torch.nn.Module,
    sampling: GoalSampling = DEFAULT_SAMPLING,
    *,
    density_temperature: float = 1.0,
    density_dof: float | None = None,
    road_weight: float = 1.0,
) -> Callable[[BatchLike], Prediction]:
    """Predictor that runs :func:`gneva_model.evaluation.predict.predict` on the model's device.

    ``sampling``: K, r and γ of the goal sampling (:class:`gneva_model.config.GoalSampling`;
    one default, :data:`DEFAULT_SAMPLING`). ``density_temperature`` / ``density_dof``: the
    post-hoc density calibration (τ = 1, None: the paper's posterior predictive;
    docs/design.md "Density calibration"). ``road_weight``: the road prior's off-road weight ε
    (1: off; :mod:`gneva_model.evaluation.road_prior`).
    """
    from gneva_model.evaluation.predict import PredictSettings, predict

    device = next(model.parameters()).device
    settings = PredictSettings.of(
        sampling,
        density_temperature=density_temperature,
        density_dof=density_dof,
        road_weight=road_weight,
    )

    def run(batch: BatchLike) -> Prediction:
        return predict(model, batch_to(batch, device), settings)  # type: ignore[arg-type]

    return run


def baseline_predictors(k: int = 6, future_steps: int | None = None) -> dict[str, Predictor]:
    """The constant-velocity baselines: single mode and K heading/speed variants.

    Args:
        k: Modes of the K-variant baseline.
        future_steps: T; None takes the batch's ``target_future_xy`` length.
    """
    from gneva_model.evaluation import baselines

    def steps(batch: BatchLike) -> int:
        return int(batch["target_future_xy"].shape[1]) if future_steps is None else future_steps

    def cv(batch: BatchLike) -> SimpleOutput:
        traj = _np(baselines.constant_velocity(batch, steps(batch)))
        return SimpleOutput(traj, np.ones(traj.shape[:2], dtype=np.float32))

    def cv_k(batch: BatchLike) -> SimpleOutput:
        traj, conf = baselines.constant_velocity_k(batch, steps(batch), k=k)
        return SimpleOutput(_np(traj), _np(conf))

    return {CV: cv, cv_k_name(k): cv_k}


@dataclass
class EvalResult:
    """Aggregated metrics.

    Attributes:
        models: model name → group → metric name → mean value; each group also has ``count``.
        by: Grouping (``"label"``, ``"location"``) or None (only ``"all"``).
        split: Split name the dataset was opened with (free text).
        num_samples: Samples in the dataset.
        num_without_future: Samples skipped because they have no ground-truth future.
        metric_names: Metric columns in table order.
        per_sample: model name → metric name → (N_eval,) values (in dataset order).
        sample_ids: (N_eval,) ids of the evaluated samples.
        num_seen_in_training: Scored samples that are in the run's training selection (None:
            not checked).
        num_units_in_training: Scored samples whose recording / case / sequence
            (:func:`gneva_data.splits.unit_key`) is also in the training selection, whatever
            split each side gave it (None: not checked).
        num_nonfinite: model name → scored samples whose prediction held a NaN / inf value
            (non-zero only with ``allow_nonfinite``: they are scored as misses with infinite
            errors, the worst case, never as hits).
        group_keys: (N_eval,) the group (``by``) of each evaluated sample.
    """

    models: dict[str, dict[str, dict[str, float]]]
    by: str | None
    split: str | None
    num_samples: int
    num_without_future: int
    metric_names: tuple[str, ...]
    per_sample: dict[str, dict[str, np.ndarray]] = field(default_factory=dict, repr=False)
    sample_ids: list[str] = field(default_factory=list, repr=False)
    num_seen_in_training: int | None = None
    num_units_in_training: int | None = None
    num_nonfinite: dict[str, int] = field(default_factory=dict)
    group_keys: list[str] = field(default_factory=list, repr=False)

    @property
    def k(self) -> int:
        """K of the metric names (``minFDE3`` → 3; 6 when no such column is shown)."""
        for name in self.metric_names:
            if name.startswith("minFDE") and name[6:].isdigit():
                return int(name[6:])
        return 6

    @property
    def warnings(self) -> list[str]:
        """Problems with what was scored (e.g. samples the run was trained on)."""
        out = []
        if self.num_seen_in_training:
            out.append(
                f"{self.num_seen_in_training} of the {len(self.sample_ids)} scored samples are "
                "in the run's training selection: these figures are not held-out results"
            )
        if self.num_units_in_training:
            out.append(
                f"{self.num_units_in_training} of the {len(self.sample_ids)} scored samples come "
                "from a recording / case / sequence that the run's training selection also holds "
                "(under another split): these figures are not held-out results"
            )
        for model, n in self.num_nonfinite.items():
            if n:
                out.append(
                    f"{model}: {n} of the {len(self.sample_ids)} scored samples have non-finite "
                    "(NaN / inf) predictions, scored as misses with infinite errors"
                )
        return out

    def to_json(self) -> dict[str, Any]:
        """JSON-serialisable dict (NaN → None)."""

        def clean(v: float) -> float | int | None:
            if isinstance(v, int):
                return v
            return None if not math.isfinite(v) else float(v)

        return {
            "models": {
                m: {g: {k: clean(v) for k, v in d.items()} for g, d in groups.items()}
                for m, groups in self.models.items()
            },
            "by": self.by,
            "split": self.split,
            "num_samples": self.num_samples,
            "num_without_future": self.num_without_future,
            "metrics": list(self.metric_names),
            "num_seen_in_training": self.num_seen_in_training,
            "num_units_in_training": self.num_units_in_training,
            "num_nonfinite": {m: self.num_nonfinite.get(m, 0) for m in self.models},
            "warnings": self.warnings,
        }

    def groups(self) -> list[str]:
        """Group names: ``all`` first, then sorted."""
        names: set[str] = set()
        for groups in self.models.values():
            names.update(groups)
        return ["all", *sorted(names - {"all"})]

    def to_markdown(self) -> str:
        """One markdown table per group; rows = models, columns = metrics."""
        out: list[str] = []
        for g in self.groups():
            count = next(
                (int(gr[g]["count"]) for gr in self.models.values() if g in gr),
                0,
            )
            title = "all samples" if g == "all" else f"{self.by} = {g}"
            split = f", split {self.split}" if self.split else ""
            out.append(f"### {title} (n = {count}{split})\n")
            out.append("| model | " + " | ".join(self.metric_names) + " |")
            out.append("|---|" + "---:|" * len(self.metric_names))
            for m, groups in self.models.items():
                row = groups.get(g)
                if row is None:
                    continue
                cells = [_fmt(row.get(name, float("nan"))) for name in self.metric_names]
                out.append(f"| {m} | " + " | ".join(cells) + " |")
            out.append("")
        out.extend(f"**Warning:** {w}\n" for w in self.warnings)
        out.append(caption(self.k))
        return "\n".join(out) + "\n"


def _fmt(v: float) -> str:
    if v is not None and math.isinf(v):
        return "inf"  # a non-finite prediction scored as the worst case (allow_nonfinite)
    return "—" if v is None or not math.isfinite(v) else f"{v:.3f}"


def _group_keys(batch: BatchLike, by: str | None) -> list[str]:
    n = len(batch["sample_id"])
    if by is None:
        return ["all"] * n
    if by == "label":
        codes = _np(batch["scenario_label"]).astype(np.int64)
        return [ScenarioLabel.from_code(int(c)).value for c in codes]
    return [str(loc) for loc in batch["location"]]


class NonFinitePredictionError(GnevaError):
    """A model predicted NaN / inf for scored samples (``evaluate(allow_nonfinite=False)``)."""


class FutureStepsMismatchError(GnevaError):
    """The predictions' T is not the ground truth's T (e.g. a T = 30 run on T = 60 data)."""


#: The batch keys of the ground-truth future (time on axis 1).
FUTURE_KEYS = (
    "target_future_xy",
    "target_future_valid",
    "target_future_heading",
    "target_future_vel",
)


def cut_future_batch(batch: BatchLike, future_steps: int) -> BatchLike:
    """The batch with its ground-truth future cut to the first ``future_steps`` steps.

    Raises:
        FutureStepsMismatchError: The batch's future is shorter than ``future_steps``.
    """
    t = int(batch["target_future_xy"].shape[1])
    if t < future_steps:
        raise FutureStepsMismatchError(
            f"evaluate: the samples have T = {t} future steps, fewer than future_steps = "
            f"{future_steps}"
        )
    if t == future_steps:
        return batch
    cut = {key: batch[key][:, :future_steps] for key in FUTURE_KEYS if key in batch}
    if isinstance(batch, Batch):
        return dataclasses.replace(batch, **cut)
    return {**batch, **cut}


def _check_shapes(name: str, traj: np.ndarray, batch: BatchLike) -> None:
    """Refuse predictions whose (B, K, T, 2) does not fit the batch's (B, T, 2) ground truth."""
    gt_shape = tuple(batch["target_future_xy"].shape)
    if traj.ndim != 4 or traj.shape[0] != gt_shape[0] or traj.shape[3] != 2:
        raise GnevaError(
            f"evaluate: {name} predicted shape {traj.shape}, expected (B, K, T, 2) with "
            f"B = {gt_shape[0]}"
        )
    if traj.shape[2] != gt_shape[1]:
        raise FutureStepsMismatchError(
            f"evaluate: {name} predicts T = {traj.shape[2]} future steps, the samples have "
            f"T = {gt_shape[1]}: evaluate with future_steps={traj.shape[2]} (gneva eval "
            f"--future-steps {traj.shape[2]}) to score the first {traj.shape[2]} steps"
        )


def _check_options(by: str | None, metrics: str, k: int = 6) -> tuple[str, ...]:
    if by is not None and by not in GROUP_BY:
        raise GnevaError(f"evaluate: unknown grouping by={by!r} (expected one of {GROUP_BY})")
    if metrics not in METRIC_SETS:
        raise GnevaError(
            f"evaluate: unknown metric set {metrics!r} (expected one of {tuple(METRIC_SETS)})"
        )
    return metric_names(k, metrics)


@dataclass(frozen=True)
class EvalSettings:
    """How :func:`evaluate` scores (what ``gneva eval``'s options set; one value, passed whole).

    Attributes:
        batch_size: Samples per batch.
        by: ``"label"`` (scenario label), ``"location"`` or None (only the ``all`` group).
        metrics: ``"interaction"``, ``"argoverse"``, ``"accuracy"`` or ``"all"`` (the column set).
        sampling: GNeVA's goal sampling (K, NMS radius r, IoU γ); its K is also the K-mode
            baseline's and the K of the metric names.
        split: Split name recorded in the result.
        name: Table name of the model (default: ``gneva`` / ``regression`` from its head).
        trained_ids: Sample ids the model was trained on (``gneva_model.training.train.read_selection``):
            the result counts the scored samples among them (``num_seen_in_training``) and,
            for a cached dataset, the scored samples whose unit (recording / case / sequence,
            :func:`gneva_data.splits.unit_key`) a trained sample of the same cache shares
            (``num_units_in_training``).
        allow_nonfinite: Score samples whose prediction holds a NaN / inf value (a real mode's
            point or confidence, or goalNLL) as misses with infinite errors and count them
            per model (``num_nonfinite``); without it such predictions raise.
        future_steps: Score the first N future steps: longer ground truth and predictions
            are cut to N (e.g. a T = 30 run on Argoverse 2's T = 60 samples); None: every
            model must predict the samples' T.
        density_temperature: Post-hoc density calibration τ of the model (1: the paper's).
        density_dof: Post-hoc dof override of the model's density (None: the paper's).
        density_draws: Monte-Carlo draws per sample of the density columns
            (:mod:`gneva_model.evaluation.density_metrics`).
        road_weight: The road prior's off-road weight ε of the model (1: off).
    """

    batch_size: int = 64
    by: str | None = None
    metrics: str = "all"
    sampling: GoalSampling = DEFAULT_SAMPLING
    split: str | None = None
    name: str | None = None
    trained_ids: AbstractSet[str] | None = None
    allow_nonfinite: bool = False
    future_steps: int | None = None
    density_temperature: float = 1.0
    density_dof: float | None = None
    density_draws: int = DEFAULT_DENSITY_DRAWS
    road_weight: float = 1.0

    @property
    def k(self) -> int:
        """Goals K (of the sampling, the K-mode baseline and the metric names)."""
        return self.sampling.k


def _predictors(
    model_or_none: torch.nn.Module | None,
    settings: EvalSettings,
    predictor: Predictor | None,
    baselines: Mapping[str, Predictor] | None,
) -> dict[str, Predictor]:
    """Table name → predictor: the model (or ``predictor``) first, then the baselines."""
    s = settings
    models: dict[str, Predictor] = {}
    if predictor is not None:
        models[s.name or GNEVA] = predictor
    elif model_or_none is not None:
        model_or_none.eval()
        models[s.name or model_name(model_or_none)] = gneva_predictor(
            model_or_none,
            s.sampling,
            density_temperature=s.density_temperature,
            density_dof=s.density_dof,
            road_weight=s.road_weight,
        )
    models.update(baseline_predictors(s.k) if baselines is None else dict(baselines))
    return models


def _model_metrics(
    name: str, out: ModelOutput, batch: BatchLike, has_future: np.ndarray, s: EvalSettings
) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """(metric → (B,) values, (B,) non-finite flags) of one model's output on one batch."""
    from gneva_model.metrics import compute_metrics, nonfinite_samples

    traj = _np(out.trajectories).astype(np.float64)
    if s.future_steps is not None and traj.ndim == 4:
        traj = traj[:, :, : s.future_steps]
    conf = _np(out.goal_confidence).astype(np.float64)
    nll = getattr(out, "goal_nll", None)
    mode_valid = getattr(out, "goal_valid", None)
    nll_np = None if nll is None else _np(nll).astype(np.float64)
    mv_np = None if mode_valid is None else _np(mode_valid).astype(bool)
    _check_shapes(name, traj, batch)
    bad = nonfinite_samples(
        traj, conf, mv_np, None if nll_np is None else np.where(has_future, nll_np, 0.0)
    )
    per = compute_metrics(traj, conf, batch, goal_nll=nll_np, mode_valid=mv_np, k=s.k)
    if nll is None:
        per.pop("goalNLL", None)
    elif bad.any():  # the worst case, never dropped from the mean by nanmean
        per["goalNLL"] = np.where(np.isfinite(per["goalNLL"]) | ~has_future, per["goalNLL"], np.inf)
    return per, bad


def _batch_roads(batch: BatchLike, outs: Iterable[ModelOutput]) -> list[RoadRegion]:
    """The batch's road regions: those a model's road prior already built, else new ones.

    Regions depend on the batch's map alone, and a region caches its prepared union, so
    sharing them saves building and preparing every region twice.
    """
    b = len(batch["sample_id"])
    for out in outs:
        mixture = getattr(out, "mixture", None)
        if isinstance(mixture, RoadWeightedMixture) and len(mixture.roads) == b:
            return list(mixture.roads)
    return road_regions(batch)


@dataclass
class _Scores:
    """What :func:`evaluate` collects over the batches (per-sample values, ids, groups)."""

    models: Mapping[str, Predictor]
    names: tuple[str, ...]
    values: dict[str, dict[str, list[np.ndarray]]] = field(default_factory=dict)
    nonfinite: dict[str, list[str]] = field(default_factory=dict)
    keys: list[str] = field(default_factory=list)
    ids: list[str] = field(default_factory=list)
    skipped: int = 0

    def __post_init__(self) -> None:
        self.values = {m: {} for m in self.models}
        self.nonfinite = {m: [] for m in self.models}

    def add(self, bi: int, batch: BatchLike, s: EvalSettings) -> None:
        """Score every model on batch number ``bi`` (samples without a future are skipped)."""
        if s.future_steps is not None:
            batch = cut_future_batch(batch, s.future_steps)
        has_future = _np(batch["has_future"]).astype(bool)
        self.skipped += int((~has_future).sum())
        if not has_future.any():
            return
        outs = {name: pred_fn(batch) for name, pred_fn in self.models.items()}
        roads = _batch_roads(batch, outs.values()) if wants_density(self.names) else None
        scene = scene_columns(batch, roads) if roads is not None else None
        self.keys.extend(k_ for k_, h in zip(_group_keys(batch, s.by), has_future) if h)
        self.ids.extend(i for i, h in zip(batch["sample_id"], has_future) if h)
        for name, out in outs.items():
            per, bad = _model_metrics(name, out, batch, has_future, s)
            self.nonfinite[name].extend(
                i for i, b in zip(batch["sample_id"], bad & has_future) if b
            )
            if roads is not None:
                per.update(
                    density_per_sample(
                        out,
                        batch,
                        roads,
                        k=s.k,
                        num_draws=s.density_draws,
                        seed=2 * bi,
                        scene=scene,
                    )
                )
            for metric, arr in per.items():
                if metric in self.names:
                    self.values[name].setdefault(metric, []).append(
                        np.asarray(arr, np.float64)[has_future]
                    )

    def check_finite(self) -> None:
        """Raise :class:`NonFinitePredictionError` when a model predicted NaN / inf."""
        if not any(self.nonfinite.values()):
            return
        raise NonFinitePredictionError(
            "evaluate: non-finite (NaN / inf) predictions for "
            + ", ".join(
                f"{m}: {len(ids_)} of {len(self.ids)} scored samples (first {ids_[0]})"
                for m, ids_ in self.nonfinite.items()
                if ids_
            )
            + "; pass --allow-nonfinite (allow_nonfinite=True) to score them as misses"
        )

    def result(self, dataset: Sized, s: EvalSettings) -> EvalResult:
        """The aggregated :class:`EvalResult`."""
        per_sample = {
            m: {metric: np.concatenate(chunks) for metric, chunks in d.items()}
            for m, d in self.values.items()
        }
        ids, trained = self.ids, s.trained_ids
        return EvalResult(
            models={m: aggregate(per_sample[m], self.keys, self.names) for m in self.models},
            by=s.by,
            split=s.split,
            num_samples=len(dataset),
            num_without_future=self.skipped,
            metric_names=self.names,
            per_sample=per_sample,
            sample_ids=ids,
            group_keys=self.keys,
            num_seen_in_training=None if trained is None else sum(1 for i in ids if i in trained),
            num_units_in_training=None
            if trained is None
            else count_shared_units(dataset, ids, trained),
            num_nonfinite={m: len(v) for m, v in self.nonfinite.items()},
        )


def evaluate(
    model_or_none: torch.nn.Module | None,
    dataset: Sized,
    settings: EvalSettings = EvalSettings(),
    *,
    predictor: Predictor | None = None,
    baselines: Mapping[str, Predictor] | None = None,
    collate_fn: Callable[[list[Sample]], BatchLike] | None = None,
    batches: Iterable[BatchLike] | None = None,
    progress: bool | Reporter = True,
) -> EvalResult:
    """Evaluate GNeVA (if given) and the constant-velocity baselines.

    Args:
        model_or_none: A GNeVA model, or None for baselines only.
        dataset: A ``GnevaDataset`` (``__len__``/``__getitem__``); batched with ``collate_fn``.
        settings: How to score (batch size, grouping, metric set, goal sampling, density
            options, future cut, training selection: :class:`EvalSettings`).
        predictor: Overrides the GNeVA predictor (``batch -> output``), e.g. a fake in tests;
            used even when ``model_or_none`` is None.
        baselines: name → predictor; default :func:`baseline_predictors`.
        collate_fn: Defaults to :func:`gneva_data.dataset.collate`.
        batches: Pre-made batches (then ``dataset`` is only used for its length).
        progress: Progress over batches (:func:`gneva_data.progress.as_reporter`: a bar on a
            terminal, a plain line every interval otherwise; False: quiet).

    Returns:
        The aggregated :class:`EvalResult`.

    Raises:
        NonFinitePredictionError: A model predicted NaN / inf for a scored sample and
            ``allow_nonfinite`` is False (every model and sample is counted first).
        FutureStepsMismatchError: A model's T differs from the samples' T (after the cut to
            ``future_steps``), or the samples are shorter than ``future_steps``.
    """
    s = settings
    names = _check_options(s.by, s.metrics, s.k)
    scores = _Scores(_predictors(model_or_none, s, predictor, baselines), names)
    num_samples = len(dataset)
    if num_samples == 0:
        raise GnevaError("evaluate: the dataset is empty (check the split / scenario filter)")
    if batches is None:
        loader: Iterable[BatchLike] = torch.utils.data.DataLoader(
            cast("Dataset[Sample]", dataset),
            batch_size=s.batch_size,
            shuffle=False,
            collate_fn=collate_fn or default_collate(dataset),
        )
    else:
        loader = batches
    if s.future_steps is not None and s.future_steps < 1:
        raise GnevaError(f"evaluate: future_steps must be >= 1, found {s.future_steps}")
    total = math.ceil(num_samples / s.batch_size)
    for bi, batch in enumerate(as_reporter(progress).iterate(loader, total, "eval", "batch")):
        scores.add(bi, batch, s)
    if not s.allow_nonfinite:
        scores.check_finite()
    result = scores.result(dataset, s)
    if not scores.keys:
        raise GnevaError(
            f"evaluate: none of the {num_samples} samples has a ground-truth future "
            "(test split?); use --submission to write predictions instead"
        )
    return result


def count_shared_units(
    dataset: object, ids: Iterable[str], trained_ids: AbstractSet[str]
) -> int | None:
    """How many of ``ids`` (samples of ``dataset``) share a unit with a trained sample.

    The units (:func:`gneva_data.splits.unit_key`: a recording, case or sequence without its
    split) of the trained ids are looked up in the index of ``dataset``'s cache; trained ids
    that cache lacks count for nothing. None when ``dataset`` is not a cached
    ``GnevaDataset`` (no ``index`` / ``layout``).
    """
    index, layout = getattr(dataset, "index", None), getattr(dataset, "layout", None)
    if index is None or layout is None or "group_id" not in getattr(index, "columns", ()):
        return None
    from gneva_data.cache.layout import read_index
    from gneva_data.splits import unit_key, unit_keys

    trained = unit_keys(read_index(layout.root), trained_ids)
    unit_of = {
        s: unit_key(g)
        for s, g in zip(index["sample_id"].to_list(), index["group_id"].to_list(), strict=True)
    }
    return sum(1 for i in ids if unit_of.get(i) in trained)


def aggregate(
    per_sample: Mapping[str, np.ndarray], keys: list[str], names: Iterable[str]
) -> dict[str, dict[str, float]]:
    """Mean of each metric over ``all`` and over each group key.

    Args:
        per_sample: metric name → (N,) per-sample values (NaN values are ignored in means).
        keys: (N,) group key per sample.
        names: Metric names to report (missing ones are NaN).

    Returns:
        group → metric → mean, plus ``count`` (samples in the group).
    """
    keys_arr = np.asarray(keys, dtype=object)
    groups: dict[str, np.ndarray] = {"all": np.ones(len(keys_arr), dtype=bool)}
    for g in sorted(set(keys) - {"all"}):
        groups[g] = keys_arr == g
    out: dict[str, dict[str, float]] = {}
    for g, mask in groups.items():
        row: dict[str, float] = {}
        for name in names:
            arr = per_sample.get(name)
            stat = group_statistic(name, per_sample, mask)  # calErr, area80_med
            if stat is not None:
                row[name] = stat
            elif arr is None or not np.isfinite(arr[mask]).any():
                row[name] = float("nan")
            else:
                row[name] = float(np.nanmean(arr[mask]))
        row["count"] = int(mask.sum())
        out[g] = row
    return out


@dataclass(frozen=True)
class MatrixHooks:
    """What :func:`cross_scenario_matrix` does by default, replaceable (tests give fakes).

    Attributes:
        load: run dir → model; default :func:`gneva_model.training.checkpoint.load_run`.
        open_split: (cache, split) → dataset; default :func:`open_dataset` (histories cut to
            the matrix's ``history_steps``).
        make_predictor: model → predictor; default :func:`gneva_predictor` with the
            settings' goal sampling.
        collate_fn: Defaults to :func:`gneva_data.dataset.collate`.
    """

    load: Callable[[Path], object] | None = None
    open_split: Callable[[Path, str], Sized] | None = None
    make_predictor: Callable[[object], Predictor] | None = None
    collate_fn: Callable[[list[Sample]], BatchLike] | None = None


def _load_model(run_dir: Path) -> object:
    from gneva_model.training.checkpoint import load_run

    return load_run(run_dir)[0]


def _matrix_predictor(model: object, hooks: MatrixHooks, sampling: GoalSampling) -> Predictor:
    if hooks.make_predictor is not None:
        return hooks.make_predictor(model)
    if not isinstance(model, torch.nn.Module):
        raise GnevaError(f"cross_scenario_matrix: a run loaded as {type(model).__name__}")
    model.eval()
    return gneva_predictor(model, sampling)


def _matrix_markdown(
    metric: str, cols: list[str], table: dict[str, dict[str, float]], warnings: list[str]
) -> str:
    lines = [
        f"| train \\ val ({metric}) | " + " | ".join(cols) + " |",
        "|---|" + "---:|" * len(cols),
    ]
    for run_name, row in table.items():
        lines.append(f"| {run_name} | " + " | ".join(_fmt(row[c]) for c in cols) + " |")
    lines.extend(f"\n**Warning:** {w}" for w in warnings)
    return "\n".join(lines) + "\n"


def cross_scenario_matrix(
    runs: Mapping[str, Path],
    cache: Path,
    val_splits: Mapping[str, str],
    metric: str = MATRIX_METRIC,
    *,
    settings: EvalSettings = EvalSettings(),
    history_steps: int | None = None,
    progress: bool | Reporter = False,
    hooks: MatrixHooks = MatrixHooks(),
) -> tuple[str, dict[str, dict[str, float]], list[str]]:
    """Paper Table 3: each trained run (rows) evaluated on each validation split (columns).

    Every cell scores the run like ``gneva eval`` does: the same goal sampling (K, r, γ) and
    the same check of the scored samples against the run's training selection
    (``RUN/train_selection.parquet``: samples, and samples sharing a recording / case /
    sequence); its warnings are returned and listed under the table.

    Args:
        runs: training-set name → run dir.
        cache: Cache dir.
        val_splits: column name (e.g. scenario label) → split name or split file in the cache.
        metric: Metric shown in the cells (a name of ``metric_names(settings.sampling.k)``).
        settings: The batch size and GNeVA's goal sampling (K, NMS radius and IoU; the K-metric
            columns use its K); the split, name and training selection are each cell's own.
        history_steps: Cut histories (cross-dataset).
        progress: Progress bars.
        hooks: Replacements of loading, opening, predicting and collating (:class:`MatrixHooks`).

    Returns:
        (markdown table, {run name: {column: value}}, warnings as ``run, column: text``).
    """
    from gneva_model.training.selection import read_selection

    allowed = metric_names(settings.k)
    if metric not in allowed:
        raise GnevaError(
            f"unknown metric {metric!r} for K = {settings.k} (expected one of {allowed})"
        )
    load = hooks.load or _load_model

    def open_default(c: Path, s: str) -> Sized:
        return open_dataset(c, s, history_steps=history_steps)

    open_split = hooks.open_split or open_default
    datasets = {col: open_split(Path(cache), s) for col, s in val_splits.items()}
    table: dict[str, dict[str, float]] = {}
    warnings: list[str] = []
    for run_name, run_dir in runs.items():
        model = load(Path(run_dir))
        pred_fn = _matrix_predictor(model, hooks, settings.sampling)
        name = model_name(model)
        cell = dataclasses.replace(
            settings, by=None, metrics="all", name=name, trained_ids=read_selection(Path(run_dir))
        )
        table[run_name] = {}
        for col, ds in datasets.items():
            res = evaluate(
                None,
                ds,
                dataclasses.replace(cell, split=col),
                predictor=pred_fn,
                baselines={},
                collate_fn=hooks.collate_fn,
                progress=progress,
            )
            table[run_name][col] = res.models[name]["all"][metric]
            warnings.extend(f"{run_name}, {col}: {w}" for w in res.warnings)
    return _matrix_markdown(metric, list(val_splits), table, warnings), table, warnings


def scenario_ids(index: pl.DataFrame, scenario: str, *, where: str) -> list[str]:
    """The ids of ``index``'s samples with scenario label ``scenario``, in the index's order.

    The selection (and its errors: an unknown label, none in the split) is
    :func:`gneva_data.splits.select_samples`'s; ``where`` names the split in them.
    """
    from gneva_data.splits import select_samples

    chosen = select_samples(index, scenario=scenario, where=where)["sample_id"].to_list()
    return index.filter(pl.col("sample_id").is_in(chosen))["sample_id"].to_list()


def open_dataset(
    cache: Path,
    split: str | None = None,
    *,
    scenario: str | None = None,
    sample_ids: Sequence[str] | None = None,
    history_steps: int | None = None,
    future_steps: int | None = None,
) -> GnevaDataset:
    """Open a ``GnevaDataset`` on a split, optionally keeping one scenario label.

    Args:
        cache: Cache folder.
        split: A named split (``CACHE/splits/<split>.parquet``) or train / val / test.
        scenario: Keep only samples with this :class:`ScenarioLabel` value
            (:func:`scenario_ids`); the split is then read once more, uncut, for its index.
        sample_ids: Keep only these samples of the split (in this order), e.g. the
            :func:`scenario_ids` a caller already took from the split's index.
        history_steps: Cut histories to the last N steps.
        future_steps: Cut ground-truth futures to the first N steps.

    Raises:
        ConfigError: Unknown scenario label, nothing left after the filter, or cuts the
            selection cannot take.
    """
    from gneva_data.dataset import GnevaDataset

    if scenario is not None and sample_ids is None:
        where = f"split {split!r} of {cache}"
        sample_ids = scenario_ids(GnevaDataset(cache, split).index, scenario, where=where)
    return GnevaDataset(
        cache, split, sample_ids=sample_ids, history_steps=history_steps, future_steps=future_steps
    )
