"""Inference settings chosen on a tuning split, never on scored rows (docs/design.md "Protocols").

Every model gets its knobs tried on the tuning rows of its own training set (recordings carved
out of the training recordings: never trained on, never scored):

* GNeVA: first the road prior's off-road weight ε over
  :data:`gneva_model.evaluation.road_prior.ROAD_WEIGHT_GRID` (``fit_road``; by goalNLL, closed
  form, :func:`gneva_model.evaluation.road_prior.fit_road_weight` on at most
  :data:`DENSITY_TUNING_SAMPLES` rows; ε re-weights the goal density and so moves the goals),
  then the NMS goal sampling (radius r, IoU threshold γ) over :data:`NMS_GRID` with that ε,
  chosen by minFDE6, then a confidence temperature over :data:`TEMPERATURE_GRID`, chosen by
  brier-minFDE6 (the knob only re-weights the K goals).
* The point-estimate comparator has no goal-sampling knob; it gets the confidence temperature
  with as many tries as GNeVA gets in total (:data:`COMPARATOR_TEMPERATURE_GRID`: the NMS, ε and
  temperature grids together).
* GNeVA's density (``fit_density=True``): the scale temperature τ of the posterior predictive,
  chosen by the calibration error
  (:func:`gneva_model.evaluation.density_metrics.fit_density_temperature` on at most
  :data:`DENSITY_TUNING_SAMPLES` of the tuning rows, without the road prior). It changes the
  reported density (the density columns), never the goals.

The temperature ``t`` re-weights the K confidences ``c_k`` as ``c_k^{1/t} / Σ_j c_j^{1/t}``
(``softmax(log c / t)``: the same as dividing the logits by ``t``); slots with confidence 0 stay 0.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence, Sized
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from gneva_data.batch import BatchLike
from gneva_data.sample import Sample
from gneva_model.config import DEFAULT_SAMPLING, GoalSampling
from gneva_model.evaluation.batches import (
    ModelOutput,
    Predictor,
    SampleSource,
    as_numpy,
    default_collate,
)
from gneva_model.evaluation.road_prior import ROAD_WEIGHT_GRID, fit_road_weight
from gneva_model.metrics import ACCURACY_SET, MATRIX_METRIC

#: GNeVA's NMS settings tried on the tuning split: (radius m, IoU γ).
NMS_GRID: tuple[tuple[float, float], ...] = tuple(
    (r, g) for r in (1.0, 1.5, 2.0) for g in (0.0, 0.25, 0.5)
)
#: Confidence temperatures tried for GNeVA (after the NMS choice).
TEMPERATURE_GRID: tuple[float, ...] = (0.1, 0.15, 0.25, 0.35, 0.5, 0.7, 1.0, 1.5, 2.0)


def comparator_temperature_grid(road_prior: bool = True) -> tuple[float, ...]:
    """The comparator's confidence temperatures: as many as GNeVA's tries with / without ε."""
    n = len(NMS_GRID) + len(TEMPERATURE_GRID) + (len(ROAD_WEIGHT_GRID) if road_prior else 0)
    return tuple(float(np.round(v, 3)) for v in np.geomspace(0.05, 5.0, n))


#: The comparator's grid with the road prior (GNeVA's NMS, temperature and ε grids together).
COMPARATOR_TEMPERATURE_GRID: tuple[float, ...] = comparator_temperature_grid(True)
#: Metric that chooses the goal-sampling knob (lower is better).
GOAL_CRITERION = MATRIX_METRIC
#: Metric that chooses the confidence temperature (lower is better).
CONFIDENCE_CRITERION = "brier-minFDE6"
#: Tuning rows evaluated per try at most (an evenly spaced subset of the sorted sample ids).
DEFAULT_MAX_TUNING_SAMPLES = 1000
#: Tuning rows used to fit the density temperature τ (Monte Carlo: the costliest try).
DENSITY_TUNING_SAMPLES = 500


@dataclass(frozen=True)
class InferenceSettings:
    """How one run predicts (chosen by :func:`tune` or given).

    Attributes:
        nms_radius_m: GNeVA's NMS circle radius (m); None for a model without a density.
        nms_iou: GNeVA's NMS IoU threshold γ; None for a model without a density.
        confidence_temperature: Temperature of the K confidences (1: as the model gives them).
        density_temperature: Scale temperature τ of the reported density (1: the model's own;
            docs/design.md "Density calibration").
        road_weight: The road prior's off-road weight ε (1: off;
            :mod:`gneva_model.evaluation.road_prior`).
    """

    nms_radius_m: float | None
    nms_iou: float | None
    confidence_temperature: float = 1.0
    density_temperature: float = 1.0
    road_weight: float = 1.0

    def sampling(self, k: int = DEFAULT_SAMPLING.k) -> GoalSampling:
        """The goal sampling of these settings (the defaults where a head has no density)."""
        return GoalSampling(
            k=k,
            radius_m=DEFAULT_SAMPLING.radius_m if self.nms_radius_m is None else self.nms_radius_m,
            iou=DEFAULT_SAMPLING.iou if self.nms_iou is None else self.nms_iou,
        )

    def to_json(self) -> dict[str, Any]:
        """Plain dict."""
        return dataclasses.asdict(self)

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> InferenceSettings:
        """Inverse of :meth:`to_json`."""
        return cls(**data)


@dataclass
class TuningResult:
    """The choice and every try.

    Attributes:
        settings: The chosen settings.
        tries: One dict per try: the knob values and the criterion's value.
        num_samples: Tuning rows evaluated per try.
        split: The tuning split's name.
    """

    settings: InferenceSettings
    tries: list[dict[str, Any]] = field(default_factory=list)
    num_samples: int = 0
    split: str = ""

    def to_json(self) -> dict[str, Any]:
        """Plain dict."""
        return {
            "settings": self.settings.to_json(),
            "tries": self.tries,
            "num_samples": self.num_samples,
            "split": self.split,
        }

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> TuningResult:
        """Inverse of :meth:`to_json`."""
        return cls(
            settings=InferenceSettings.from_json(data["settings"]),
            tries=list(data["tries"]),
            num_samples=int(data["num_samples"]),
            split=str(data["split"]),
        )


def temper_confidence(conf: np.ndarray, temperature: float) -> np.ndarray:
    """``softmax(log conf / t)`` over the last axis; zero confidences stay zero.

    Args:
        conf: (..., K) confidences (rows sum to 1; zeros allowed).
        temperature: t > 0.

    Raises:
        ValueError: t is not a positive finite number.
    """
    if not (math.isfinite(temperature) and temperature > 0):
        raise ValueError(f"temperature must be > 0, found {temperature}")
    conf = np.asarray(conf, np.float64)
    with np.errstate(divide="ignore"):
        logc = np.where(conf > 0, np.log(np.maximum(conf, 1e-300)), -np.inf) / temperature
    top = np.max(np.where(np.isfinite(logc), logc, -np.inf), axis=-1, keepdims=True)
    top = np.where(np.isfinite(top), top, 0.0)
    w = np.where(np.isfinite(logc), np.exp(logc - top), 0.0)
    s = w.sum(-1, keepdims=True)
    return np.where(s > 0, w / np.where(s > 0, s, 1.0), conf)


_numpy = as_numpy


def tempered(predictor: Predictor, temperature: float) -> Predictor:
    """A predictor whose confidences are :func:`temper_confidence` of ``predictor``'s.

    Everything else of the output is kept (a :class:`~gneva_model.evaluation.predict.Prediction`
    keeps its goals, their validity and its density, so the density columns are still scored).

    Raises:
        TypeError: The output is not a dataclass (its other fields could not be kept).
    """
    if temperature == 1.0:
        return predictor

    def run(batch: BatchLike) -> ModelOutput:
        out = predictor(batch)
        if not dataclasses.is_dataclass(out) or isinstance(out, type):
            raise TypeError(
                f"tempered: the predictor must return a dataclass output, found {type(out).__name__}"
            )
        conf = out.goal_confidence
        new = temper_confidence(_numpy(conf), temperature)
        if isinstance(conf, torch.Tensor):
            return dataclasses.replace(
                out, goal_confidence=torch.as_tensor(new, dtype=conf.dtype, device=conf.device)
            )
        return dataclasses.replace(out, goal_confidence=new)

    return run


def _replay(outputs: list[ModelOutput]) -> Predictor:
    """A predictor that returns ``outputs`` in order (the batches are replayed in order)."""
    it = iter(outputs)
    return lambda _batch: next(it)


class _Rows(list[Sample]):
    """Samples with the collate function of the dataset they came from."""

    collate_fn: Callable[[list[Sample]], BatchLike]


def tuning_subset(dataset: Sized, max_samples: int) -> list[int]:
    """Evenly spaced positions of at most ``max_samples`` rows of ``dataset``."""
    n = len(dataset)
    if n <= max_samples:
        return list(range(n))
    return np.linspace(0, n - 1, max_samples).round().astype(int).tolist()


@dataclass(frozen=True)
class TuneOptions:
    """What :func:`tune` tries (one options value).

    Attributes:
        has_density: The model has a goal density (GNeVA): tune its NMS too.
        k: Number of goals.
        batch_size: Samples per batch.
        max_samples: At most this many tuning rows (an evenly spaced subset).
        split: The tuning split's name (recorded).
        nms_grid: (radius m, γ) pairs tried for GNeVA.
        temperature_grid: Temperatures tried; default :data:`TEMPERATURE_GRID` for GNeVA,
            :data:`COMPARATOR_TEMPERATURE_GRID` for the comparator.
        fit_density: Also fit GNeVA's density temperature τ (needs ``has_density``).
        fit_road: Fit GNeVA's road prior ε first (else ε = 1, the model's own density).
    """

    has_density: bool
    k: int = 6
    batch_size: int = 64
    max_samples: int = DEFAULT_MAX_TUNING_SAMPLES
    split: str = ""
    nms_grid: Sequence[tuple[float, float]] = NMS_GRID
    temperature_grid: Sequence[float] | None = None
    fit_density: bool = False
    fit_road: bool = True


@dataclass
class _Scorer:
    """Scores a predictor on the tuning batches (``evaluate`` with the accuracy columns)."""

    batches: list[BatchLike]
    num_samples: int
    options: TuneOptions

    def __len__(self) -> int:
        return self.num_samples

    def __call__(self, pred: Predictor, metric: str) -> float:
        from gneva_model.evaluation.evaluate import EvalSettings, evaluate

        o = self.options
        settings = EvalSettings(
            batch_size=o.batch_size,
            metrics=ACCURACY_SET,
            sampling=GoalSampling(k=o.k),
            name="tuned",
        )
        res = evaluate(
            None, self, settings, predictor=pred, baselines={}, batches=self.batches, progress=False
        )
        return float(res.models["tuned"]["all"][metric])


def _tune_nms(
    model: torch.nn.Module, score: _Scorer, road_weight: float, tries: list[dict[str, Any]]
) -> tuple[float | None, float | None, list[ModelOutput]]:
    """(radius, γ, the best setting's outputs) over the NMS grid; each try appended to ``tries``."""
    from gneva_data.batch import batch_to
    from gneva_model.evaluation.predict import PredictSettings, predict_nms_grid

    o = score.options
    # one forward pass and one candidate scoring per batch for the whole grid
    per_try: list[list[ModelOutput]] = [[] for _ in o.nms_grid]
    device = next(model.parameters()).device
    each = PredictSettings(
        k=o.k, nms_grid=tuple((float(r), float(g)) for r, g in o.nms_grid), road_weight=road_weight
    )
    with torch.no_grad():
        for b in score.batches:
            preds = predict_nms_grid(model, batch_to(b, device), each)  # type: ignore[arg-type]
            for i, p in enumerate(preds):
                per_try[i].append(p)
    best = math.inf
    radius: float | None = None
    iou: float | None = None
    outputs: list[ModelOutput] = []
    for (r, g), outs in zip(o.nms_grid, per_try):
        v = score(_replay(outs), GOAL_CRITERION)
        tries.append({"nms_radius_m": r, "nms_iou": g, GOAL_CRITERION: v})
        if v < best:
            best, radius, iou, outputs = v, r, g, outs
    return radius, iou, outputs


def _tune_confidence(
    outputs: list[ModelOutput], score: _Scorer, tries: list[dict[str, Any]]
) -> float:
    """The confidence temperature of the best brier-minFDE; each try appended to ``tries``."""
    o = score.options
    grid = o.temperature_grid or (
        TEMPERATURE_GRID if o.has_density else comparator_temperature_grid(o.fit_road)
    )
    best_t, best_v = 1.0, math.inf
    for t in grid:
        v = score(tempered(_replay(outputs), t), CONFIDENCE_CRITERION)
        tries.append({"confidence_temperature": t, CONFIDENCE_CRITERION: v})
        if v < best_v:
            best_t, best_v = t, v
    return best_t


def tune(
    model: torch.nn.Module,
    dataset: SampleSource,
    options: TuneOptions,
    *,
    collate_fn: Callable[[list[Sample]], BatchLike] | None = None,
) -> TuningResult:
    """Choose a run's inference settings on tuning rows (see the module docstring).

    Args:
        model: The trained model (GNeVA or the comparator).
        dataset: The tuning rows (a ``GnevaDataset``); never rows that are scored later.
        options: What is tried (:class:`TuneOptions`).
        collate_fn: Batches the rows (default: the dataset's own).

    Returns:
        The chosen settings and every try.
    """
    from gneva_model.evaluation.evaluate import gneva_predictor

    o = options
    model.eval()
    positions = tuning_subset(dataset, o.max_samples)
    collate = collate_fn or default_collate(dataset)
    batches = [
        collate([dataset[i] for i in positions[s : s + o.batch_size]])
        for s in range(0, len(positions), o.batch_size)
    ]
    score = _Scorer(batches, len(positions), o)
    tries: list[dict[str, Any]] = []
    radius: float | None = None
    iou: float | None = None
    eps = 1.0
    rows = _Rows()
    if o.has_density:
        step = max(1, math.ceil(len(positions) / DENSITY_TUNING_SAMPLES))
        rows.extend(dataset[i] for i in positions[::step])
        rows.collate_fn = collate
        if o.fit_road:
            eps, eps_tries = fit_road_weight(model, rows, batch_size=o.batch_size)
            tries.extend(t._asdict() for t in eps_tries)
        radius, iou, outputs = _tune_nms(model, score, eps, tries)
    else:
        base = gneva_predictor(model, InferenceSettings(radius, iou).sampling(o.k))
        with torch.no_grad():
            outputs = [base(b) for b in batches]
    best_t = _tune_confidence(outputs, score, tries)
    tau = 1.0
    if o.fit_density and o.has_density:
        from gneva_model.evaluation.density_metrics import fit_density_temperature

        tau, tau_tries = fit_density_temperature(
            model, rows, batch_size=o.batch_size, max_samples=None
        )
        tries.extend({"density_temperature": t.temperature, **t._asdict()} for t in tau_tries)
    return TuningResult(
        settings=InferenceSettings(radius, iou, best_t, tau, eps),
        tries=tries,
        num_samples=len(positions),
        split=o.split,
    )
