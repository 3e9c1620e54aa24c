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
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch

from gneva_data.batch import Batch, BatchLike, batch_to
from gneva_data.errors import GnevaError
from gneva_data.progress import Reporter, as_reporter
from gneva_data.types import ScenarioLabel
from gneva_model.config import DEFAULT_SAMPLING, GROUP_BY, GoalSampling
from gneva_model.evaluation.batches import as_numpy as _np
from gneva_model.evaluation.batches import default_collate as default_collate  # re-exported
from gneva_model.evaluation.density_metrics import (
    DEFAULT_DENSITY_DRAWS,
    density_per_sample,
    group_statistic,
    wants_density,
)
from gneva_model.evaluation.roads import road_regions
from gneva_model.heads import head_of
from gneva_model.metrics import ACCURACY_SET, MATRIX_METRIC, METRIC_SET_NAMES, metric_names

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


def model_name(model: Any) -> str:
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


class ModelOutput(Protocol):
    """What a predictor returns (``gneva_model.evaluation.predict.Prediction`` satisfies it)."""

    @property
    def trajectories(self) -> Any:
        """(B, K, T, 2) predicted trajectories, target frame, metres."""

    @property
    def goal_confidence(self) -> Any:
        """(B, K) confidence of each mode, rows sum to 1."""


Predictor = Callable[[BatchLike], Any]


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
) -> Predictor:
    """Predictor that runs :func:`gneva_model.evaluation.predict.predict` on the model's device.

    ``sampling``: K, r and γ of the goal sampling (:class:`gneva_model.config.GoalSampling`;
    one default, :data:`DEFAULT_SAMPLING`). ``density_temperature`` / ``density_dof``: the
    post-hoc density calibration (τ = 1, None: the paper's posterior predictive;
    docs/design.md "Density calibration"). ``road_weight``: the road prior's off-road weight ε
    (1: off; :mod:`gneva_model.evaluation.road_prior`).
    """
    from gneva_model.evaluation.predict import predict

    device = next(model.parameters()).device

    def run(batch: BatchLike) -> Any:
        return predict(
            model,  # type: ignore[arg-type]
            batch_to(batch, device),
            k=sampling.k,
            radius_m=sampling.radius_m,
            iou_threshold=sampling.iou,
            density_temperature=density_temperature,
            density_dof=density_dof,
            road_weight=road_weight,
        )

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


def evaluate(
    model_or_none: torch.nn.Module | None,
    dataset: Any,
    *,
    batch_size: int = 64,
    by: str | None = None,
    metrics: str = "all",
    k: int = DEFAULT_SAMPLING.k,
    radius_m: float = DEFAULT_SAMPLING.radius_m,
    iou_threshold: float = DEFAULT_SAMPLING.iou,
    progress: bool | Reporter = True,
    split: str | None = None,
    predictor: Predictor | None = None,
    baselines: Mapping[str, Predictor] | None = None,
    collate_fn: Callable[[list[Any]], BatchLike] | None = None,
    batches: Iterable[BatchLike] | None = None,
    name: str | None = None,
    trained_ids: set[str] | None = None,
    allow_nonfinite: bool = False,
    future_steps: int | None = None,
    density_temperature: float = 1.0,
    density_dof: float | None = None,
    density_draws: int = DEFAULT_DENSITY_DRAWS,
    road_weight: float = 1.0,
) -> EvalResult:
    """Evaluate GNeVA (if given) and the constant-velocity baselines.

    Args:
        model_or_none: A GNeVA model, or None for baselines only.
        dataset: A ``GnevaDataset`` (``__len__``/``__getitem__``); batched with ``collate_fn``.
        batch_size: Samples per batch.
        by: ``"label"`` (scenario label), ``"location"`` or None (only the ``all`` group).
        metrics: ``"interaction"``, ``"argoverse"`` or ``"all"`` (the column set).
        k: Number of goals (K) for GNeVA and the K-mode baseline.
        radius_m: NMS circle radius (m).
        iou_threshold: NMS IoU threshold γ.
        progress: Progress over batches (:func:`gneva_data.progress.as_reporter`: a bar on a
            terminal, a plain line every interval otherwise; False: quiet).
        split: Split name recorded in the result.
        predictor: Overrides the GNeVA predictor (``batch -> output``), e.g. a fake in tests;
            used even when ``model_or_none`` is None.
        baselines: name → predictor; default :func:`baseline_predictors`.
        collate_fn: Defaults to :func:`gneva_data.dataset.collate`.
        batches: Pre-made batches (then ``dataset`` is only used for its length).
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

    Returns:
        The aggregated :class:`EvalResult`.

    Raises:
        NonFinitePredictionError: A model predicted NaN / inf for a scored sample and
            ``allow_nonfinite`` is False (every model and sample is counted first).
        FutureStepsMismatchError: A model's T differs from the samples' T (after the cut to
            ``future_steps``), or the samples are shorter than ``future_steps``.
    """
    from gneva_model.metrics import compute_metrics, nonfinite_samples

    names = _check_options(by, metrics, k)
    models: dict[str, Predictor] = {}
    if predictor is not None:
        models[name or GNEVA] = predictor
    elif model_or_none is not None:
        model_or_none.eval()
        models[name or model_name(model_or_none)] = gneva_predictor(
            model_or_none,
            GoalSampling(k=k, radius_m=radius_m, iou=iou_threshold),
            density_temperature=density_temperature,
            density_dof=density_dof,
            road_weight=road_weight,
        )
    models.update(baseline_predictors(k) if baselines is None else dict(baselines))

    num_samples = len(dataset)
    if num_samples == 0:
        raise GnevaError("evaluate: the dataset is empty (check the split / scenario filter)")
    if batches is None:
        if collate_fn is None:
            collate_fn = default_collate(dataset)
        loader: Iterable[BatchLike] = torch.utils.data.DataLoader(
            dataset, batch_size=batch_size, shuffle=False, collate_fn=collate_fn
        )
    else:
        loader = batches

    values: dict[str, dict[str, list[np.ndarray]]] = {m: {} for m in models}
    nonfinite: dict[str, list[str]] = {m: [] for m in models}
    keys: list[str] = []
    ids: list[str] = []
    skipped = 0
    total = math.ceil(num_samples / batch_size)
    if future_steps is not None and future_steps < 1:
        raise GnevaError(f"evaluate: future_steps must be >= 1, found {future_steps}")
    with_density = wants_density(names)
    for bi, batch in enumerate(as_reporter(progress).iterate(loader, total, "eval", "batch")):
        if future_steps is not None:
            batch = cut_future_batch(batch, future_steps)
        has_future = _np(batch["has_future"]).astype(bool)
        skipped += int((~has_future).sum())
        if not has_future.any():
            continue
        roads = road_regions(batch) if with_density else None
        keys.extend(k_ for k_, h in zip(_group_keys(batch, by), has_future) if h)
        ids.extend(s for s, h in zip(batch["sample_id"], has_future) if h)
        for name, pred_fn in models.items():
            out = pred_fn(batch)
            traj = _np(out.trajectories).astype(np.float64)
            if future_steps is not None and traj.ndim == 4:
                traj = traj[:, :, :future_steps]
            conf = _np(out.goal_confidence).astype(np.float64)
            nll = getattr(out, "goal_nll", None)
            mode_valid = getattr(out, "goal_valid", None)
            nll_np = None if nll is None else _np(nll).astype(np.float64)
            mv_np = None if mode_valid is None else _np(mode_valid).astype(bool)
            _check_shapes(name, traj, batch)
            bad = nonfinite_samples(
                traj, conf, mv_np, None if nll_np is None else np.where(has_future, nll_np, 0.0)
            )
            nonfinite[name].extend(s for s, b in zip(batch["sample_id"], bad & has_future) if b)
            per = compute_metrics(traj, conf, batch, goal_nll=nll_np, mode_valid=mv_np, k=k)
            if nll is None:
                per.pop("goalNLL", None)
            elif bad.any():  # the worst case, never dropped from the mean by nanmean
                per["goalNLL"] = np.where(
                    np.isfinite(per["goalNLL"]) | ~has_future, per["goalNLL"], np.inf
                )
            if roads is not None:
                per.update(
                    density_per_sample(out, batch, roads, k=k, num_draws=density_draws, seed=2 * bi)
                )
            for metric, arr in per.items():
                if metric in names:
                    values[name].setdefault(metric, []).append(
                        np.asarray(arr, np.float64)[has_future]
                    )

    if not allow_nonfinite and any(nonfinite.values()):
        raise NonFinitePredictionError(
            "evaluate: non-finite (NaN / inf) predictions for "
            + ", ".join(
                f"{m}: {len(ids_)} of {len(ids)} scored samples (first {ids_[0]})"
                for m, ids_ in nonfinite.items()
                if ids_
            )
            + "; pass --allow-nonfinite (allow_nonfinite=True) to score them as misses"
        )
    per_sample = {
        m: {metric: np.concatenate(chunks) for metric, chunks in d.items()}
        for m, d in values.items()
    }
    result = EvalResult(
        models={m: aggregate(per_sample[m], keys, names) for m in models},
        by=by,
        split=split,
        num_samples=num_samples,
        num_without_future=skipped,
        metric_names=names,
        per_sample=per_sample,
        sample_ids=ids,
        group_keys=keys,
        num_seen_in_training=None
        if trained_ids is None
        else sum(1 for i in ids if i in trained_ids),
        num_units_in_training=None
        if trained_ids is None
        else count_shared_units(dataset, ids, trained_ids),
        num_nonfinite={m: len(v) for m, v in nonfinite.items()},
    )
    if not keys:
        raise GnevaError(
            f"evaluate: none of the {num_samples} samples has a ground-truth future "
            "(test split?); use --submission to write predictions instead"
        )
    return result


def count_shared_units(dataset: Any, ids: Iterable[str], trained_ids: set[str]) -> int | None:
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


def cross_scenario_matrix(
    runs: Mapping[str, Path],
    cache: Path,
    val_splits: Mapping[str, str],
    metric: str = MATRIX_METRIC,
    *,
    sampling: GoalSampling = DEFAULT_SAMPLING,
    batch_size: int = 64,
    history_steps: int | None = None,
    progress: bool | Reporter = False,
    load: Callable[[Path], Any] | None = None,
    open_split: Callable[[Path, str], Any] | None = None,
    make_predictor: Callable[[Any], Predictor] | None = None,
    collate_fn: Callable[[list[Any]], BatchLike] | None = None,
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
        metric: Metric shown in the cells (a name of ``metric_names(sampling.k)``).
        sampling: GNeVA's goal sampling (K, NMS radius and IoU); the K-metric columns use its K.
        batch_size: Samples per batch.
        history_steps: Cut histories (cross-dataset).
        progress: Progress bars.
        load: run dir → model; default :func:`gneva_model.training.checkpoint.load_run`.
        open_split: (cache, split) → dataset; default :func:`open_dataset`.
        make_predictor: model → predictor; default :func:`gneva_predictor` with ``sampling``.
        collate_fn: Defaults to :func:`gneva_data.dataset.collate`.

    Returns:
        (markdown table, {run name: {column: value}}, warnings as ``run, column: text``).
    """
    from gneva_model.training.train import read_selection

    allowed = metric_names(sampling.k)
    if metric not in allowed:
        raise GnevaError(
            f"unknown metric {metric!r} for K = {sampling.k} (expected one of {allowed})"
        )
    names: dict[str, str] = {}
    if load is None:
        from gneva_model.training.checkpoint import load_run

        def load(p: Path) -> Any:
            return load_run(p)[0]

    if open_split is None:

        def open_split(c: Path, s: str) -> Any:
            return open_dataset(c, s, history_steps=history_steps)

    datasets = {col: open_split(Path(cache), s) for col, s in val_splits.items()}
    table: dict[str, dict[str, float]] = {}
    warnings: list[str] = []
    for run_name, run_dir in runs.items():
        model = load(Path(run_dir))
        if make_predictor is None:
            model.eval()
            pred_fn = gneva_predictor(model, sampling)
        else:
            pred_fn = make_predictor(model)
        names[run_name] = model_name(model)
        trained_ids = read_selection(Path(run_dir))
        table[run_name] = {}
        for col, ds in datasets.items():
            res = evaluate(
                None,
                ds,
                batch_size=batch_size,
                k=sampling.k,
                predictor=pred_fn,
                baselines={},
                progress=progress,
                split=col,
                collate_fn=collate_fn,
                name=names[run_name],
                trained_ids=trained_ids,
            )
            table[run_name][col] = res.models[names[run_name]]["all"][metric]
            warnings.extend(f"{run_name}, {col}: {w}" for w in res.warnings)
    cols = list(val_splits)
    lines = [
        f"| train \\ val ({metric}) | " + " | ".join(cols) + " |",
        "|---|" + "---:|" * len(cols),
    ]
    for run_name, row in table.items():
        lines.append(f"| {run_name} | " + " | ".join(_fmt(row[c]) for c in cols) + " |")
    lines.extend(f"\n**Warning:** {w}" for w in warnings)
    return "\n".join(lines) + "\n", table, warnings


def open_dataset(
    cache: Path,
    split: str | None = None,
    *,
    scenario: str | None = None,
    history_steps: int | None = None,
    future_steps: int | None = None,
) -> Any:
    """Open a ``GnevaDataset`` on a split, optionally keeping one scenario label.

    Args:
        cache: Cache folder.
        split: A named split (``CACHE/splits/<split>.parquet``) or train / val / test.
        scenario: Keep only samples with this :class:`ScenarioLabel` value.
        history_steps: Cut histories to the last N steps.
        future_steps: Cut ground-truth futures to the first N steps.

    Raises:
        GnevaError: Unknown scenario label, or nothing left after the filter.
    """
    from gneva_data.dataset import GnevaDataset

    ds = GnevaDataset(cache, split, history_steps=history_steps, future_steps=future_steps)
    if scenario is None:
        return ds
    labels = [m.value for m in ScenarioLabel]
    if scenario not in labels:
        raise GnevaError(f"unknown scenario label {scenario!r} (expected one of {labels})")
    ids = ds.index.filter(ds.index["scenario_label"] == scenario)["sample_id"].to_list()
    if not ids:
        found = sorted(set(ds.index["scenario_label"].to_list()))
        raise GnevaError(
            f"split {split!r} of {cache} has no {scenario!r} samples (labels present: {found})"
        )
    return GnevaDataset(
        cache, split, sample_ids=ids, history_steps=history_steps, future_steps=future_steps
    )
