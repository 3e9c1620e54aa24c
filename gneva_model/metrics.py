"""Multi-modal trajectory metrics (docs/design.md "Metrics"), per sample, numpy float64.

Inputs: predictions ``pred`` (B, K, T, 2), ground truth ``gt`` (B, T, 2), both target frame
(metres; any common frame works, the metrics are rigid-motion invariant), optional
``valid`` (B, T) bool = ``target_future_valid``. Torch tensors are accepted too.

Validity: ADE averages the L2 error over the valid future steps only; FDE and both miss rates
use the *last valid* future step as "T". A sample with no valid future step gets NaN in every
metric (excluded: aggregate with :func:`summarize`, which uses nan-means and reports the count).
Optional ``mode_valid`` (B, K) bool marks real modes (e.g. NMS returned fewer than K): invalid
modes can never be the best mode.

Non-finite predictions: a mode with a NaN or infinite point is treated like an invalid mode (it
never hits and is never the best mode), so a sample whose every mode is non-finite is a miss with
infinite minADE / minFDE (the worst case), never a hit and never dropped from a mean.
:func:`nonfinite_samples` finds such samples (``gneva_model.evaluation.evaluate`` counts and refuses them).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from numpy.typing import ArrayLike

#: The headline metric's name template (in METRIC_TEMPLATES): the cross-scenario matrix's
#: default cell.
HEADLINE_METRIC = "minFDE{k}"
#: The metrics table: name templates ("{k}" = the number of modes K), in column order, and
#: the named column sets each belongs to. Every metric name in gneva comes from here.
METRIC_TEMPLATES: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("minADE{k}", ("interaction", "all", "protocol", "accuracy")),
    ("ADE_of_minFDE{k}", ("argoverse", "all")),
    (HEADLINE_METRIC, ("interaction", "argoverse", "density", "all", "protocol", "accuracy")),
    ("MR{k}_argoverse", ("argoverse", "all", "protocol", "accuracy")),
    ("MR{k}_interaction", ("interaction", "all", "protocol", "accuracy")),
    ("brier-minFDE{k}", ("interaction", "argoverse", "all", "protocol", "accuracy")),
    ("goalNLL", ("interaction", "argoverse", "all", "density")),
    # the density columns (gneva_model/evaluation/density_metrics.py; docs/design.md "Density metrics")
    ("cov50", ("density", "all", "protocol")),
    ("cov80", ("density", "all", "protocol")),
    ("cov95", ("density", "all", "protocol")),
    ("calErr", ("density", "all", "protocol")),
    ("gtLevel", ("density", "all")),
    ("area80_med", ("density", "all", "protocol")),
    ("area80_mean", ("density", "all", "protocol")),
    ("roadMass", ("density", "all", "protocol")),
    ("roadGoals{k}", ("density", "all", "protocol")),
    ("roadGT", ("density", "all", "protocol")),
    ("modes2", ("density", "all", "protocol")),
    ("options2", ("density", "all", "protocol")),
)
#: Names of the column sets offered by ``gneva eval --metrics``.
METRIC_SET_NAMES = ("interaction", "argoverse", "density", "all")
#: The column set of the ``gneva protocol`` result tables (not a ``--metrics`` choice).
PROTOCOL_SET = "protocol"
#: The protocol's columns without the density ones (cheaper: no Monte-Carlo draws, no road
#: test); used for tuning and by ``gneva protocol --no-density`` (not a ``--metrics`` choice).
ACCURACY_SET = "accuracy"


def metric_names(k: int = 6, column_set: str = "all") -> tuple[str, ...]:
    """Metric names for K modes in table order, e.g. ``minADE3`` for ``k = 3``."""
    known = (*METRIC_SET_NAMES, PROTOCOL_SET, ACCURACY_SET)
    if column_set not in known:
        raise ValueError(f"unknown metric set {column_set!r} (expected one of {known})")
    return tuple(t.format(k=k) for t, sets in METRIC_TEMPLATES if column_set in sets)


#: The K = 6 names (the paper's and the benchmarks' K).
METRIC_NAMES = metric_names(6)
#: Default cell metric of the cross-scenario matrix (the headline metric at K = 6: minFDE6).
MATRIX_METRIC = HEADLINE_METRIC.format(k=6)

ARGOVERSE_MISS_THRESHOLD_M = 2.0
INTERACTION_LATERAL_THRESHOLD_M = 1.0


def _np(x: ArrayLike, dtype: type = np.float64) -> np.ndarray:
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.asarray(x, dtype=dtype)


def _prepare(
    pred: ArrayLike, gt: ArrayLike, valid: ArrayLike | None, mode_valid: ArrayLike | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Errors (B, K, T), valid (B, T), last valid step (B,), has (B,), mode_valid (B, K)."""
    p, g = _np(pred), _np(gt)
    if p.ndim != 4 or g.ndim != 3 or p.shape[0] != g.shape[0] or p.shape[2:] != g.shape[1:]:
        raise ValueError(f"expected pred (B, K, T, 2) and gt (B, T, 2), found {p.shape}, {g.shape}")
    b, k, t, _ = p.shape
    v = np.ones((b, t), bool) if valid is None else _np(valid, bool)
    mv = np.ones((b, k), bool) if mode_valid is None else _np(mode_valid, bool)
    finite = np.isfinite(p).all(axis=(2, 3))  # (B, K): a NaN / inf mode never hits
    mv = mv & finite
    p = np.where(finite[..., None, None], p, 0.0)  # its error is replaced by inf below
    err = np.linalg.norm(p - g[:, None], axis=-1)  # (B, K, T)
    has = np.asarray(v.any(1), bool)
    last = np.where(has, t - 1 - np.argmax(v[:, ::-1], axis=1), 0)
    return err, v, last, has, mv


def _fde_per_mode(err: np.ndarray, last: np.ndarray, mv: np.ndarray) -> np.ndarray:
    fde = np.take_along_axis(err, last[:, None, None], axis=2)[..., 0]  # (B, K)
    return np.where(mv, fde, np.inf)


def _ade_per_mode(err: np.ndarray, v: np.ndarray, mv: np.ndarray) -> np.ndarray:
    n = np.maximum(v.sum(1), 1)[:, None]
    ade = (err * v[:, None]).sum(-1) / n
    return np.where(mv, ade, np.inf)


def _nan_where(x: np.ndarray, has: np.ndarray) -> np.ndarray:
    return np.where(has, x, np.nan)


def min_ade(
    pred: ArrayLike,
    gt: ArrayLike,
    valid: ArrayLike | None = None,
    mode_valid: ArrayLike | None = None,
) -> np.ndarray:
    """(B,) min over modes of the time-averaged L2 error (INTERACTION minADE)."""
    err, v, _, has, mv = _prepare(pred, gt, valid, mode_valid)
    return _nan_where(_ade_per_mode(err, v, mv).min(1), has)


def min_fde(
    pred: ArrayLike,
    gt: ArrayLike,
    valid: ArrayLike | None = None,
    mode_valid: ArrayLike | None = None,
) -> np.ndarray:
    """(B,) min over modes of the L2 error at the last valid step."""
    err, _, last, has, mv = _prepare(pred, gt, valid, mode_valid)
    return _nan_where(_fde_per_mode(err, last, mv).min(1), has)


def argoverse_min_ade(
    pred: ArrayLike,
    gt: ArrayLike,
    valid: ArrayLike | None = None,
    mode_valid: ArrayLike | None = None,
) -> np.ndarray:
    """(B,) ADE of the min-FDE mode (Argoverse's official minADE; first mode on ties)."""
    err, v, last, has, mv = _prepare(pred, gt, valid, mode_valid)
    best = _fde_per_mode(err, last, mv).argmin(1)
    ade = _ade_per_mode(err, v, mv)
    return _nan_where(ade[np.arange(len(best)), best], has)


def miss_rate_argoverse(
    pred: ArrayLike,
    gt: ArrayLike,
    valid: ArrayLike | None = None,
    mode_valid: ArrayLike | None = None,
    threshold_m: float = ARGOVERSE_MISS_THRESHOLD_M,
) -> np.ndarray:
    """(B,) 1.0 where minFDE > ``threshold_m`` (2 m), else 0.0 (NaN: no valid future)."""
    fde = min_fde(pred, gt, valid, mode_valid)
    return np.where(np.isnan(fde), np.nan, (fde > threshold_m).astype(np.float64))


def interaction_longitudinal_threshold(speed_mps: np.ndarray) -> np.ndarray:
    """INTERACTION (ICCV21) longitudinal threshold: 1 m below 1.4 m/s, 2 m above 11 m/s, linear between."""
    v = np.asarray(speed_mps, np.float64)
    return np.clip(1.0 + (v - 1.4) / (11.0 - 1.4), 1.0, 2.0)


def miss_rate_interaction(
    pred: ArrayLike,
    gt: ArrayLike,
    gt_heading: ArrayLike,
    gt_vel: ArrayLike,
    valid: ArrayLike | None = None,
    mode_valid: ArrayLike | None = None,
) -> np.ndarray:
    """(B,) INTERACTION ICCV21 miss: 1.0 when every mode misses, else 0.0 (NaN: no valid future).

    At the last valid step the error of each mode is rotated into the ground-truth yaw
    (``gt_heading`` (B, T), same frame as the points): a mode misses if |lateral| > 1 m or
    |longitudinal| > thr(v), v = ‖``gt_vel``‖ (B, T, 2) at that step.
    """
    p, g = _np(pred), _np(gt)
    _, _, last, has, mv = _prepare(p, g, valid, mode_valid)
    p = np.where(np.isfinite(p), p, 0.0)  # non-finite modes are ~mv: misses
    rows = np.arange(p.shape[0])
    d = p[rows, :, last] - g[rows, last][:, None]  # (B, K, 2)
    yaw = _np(gt_heading)[rows, last]
    speed = np.linalg.norm(_np(gt_vel)[rows, last], axis=-1)
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    lon = d[..., 0] * c + d[..., 1] * s
    lat = -d[..., 0] * s + d[..., 1] * c
    thr = interaction_longitudinal_threshold(speed)[:, None]
    mode_miss = (np.abs(lat) > INTERACTION_LATERAL_THRESHOLD_M) | (np.abs(lon) > thr) | ~mv
    return np.where(has, mode_miss.all(1).astype(np.float64), np.nan)


def brier_min_fde(
    pred: ArrayLike,
    conf: ArrayLike,
    gt: ArrayLike,
    valid: ArrayLike | None = None,
    mode_valid: ArrayLike | None = None,
) -> np.ndarray:
    """(B,) minFDE + (1 − p)², p = confidence of the min-FDE mode renormalised over the K modes."""
    err, _, last, has, mv = _prepare(pred, gt, valid, mode_valid)
    fde = _fde_per_mode(err, last, mv)
    best = fde.argmin(1)
    conf_np = _np(conf)
    c = np.where(mv & np.isfinite(conf_np), conf_np, 0.0)
    total = c.sum(1)
    p = c[np.arange(len(best)), best] / np.where(total > 0, total, 1.0)
    return _nan_where(fde.min(1) + (1.0 - p) ** 2, has)


def nonfinite_samples(
    pred: ArrayLike,
    conf: ArrayLike | None = None,
    mode_valid: ArrayLike | None = None,
    goal_nll: ArrayLike | None = None,
) -> np.ndarray:
    """(B,) bool: samples with a NaN or infinite value in a real mode's prediction.

    Args:
        pred: (B, K, T, 2) predictions.
        conf: Optional (B, K) confidences (a non-finite confidence of a real mode counts).
        mode_valid: Optional (B, K) bool real modes (the values of other modes do not count).
        goal_nll: Optional (B,) −ln p(g_gt); a non-finite value counts only where it is
            not NaN-by-design, so pass it only for samples with a ground-truth future.
    """
    p = _np(pred)
    b, k = p.shape[:2]
    mv = np.ones((b, k), bool) if mode_valid is None else _np(mode_valid, bool)
    bad = (~np.isfinite(p).all(axis=(2, 3)) & mv).any(1)
    if conf is not None:
        bad |= (~np.isfinite(_np(conf)) & mv).any(1)
    if goal_nll is not None:
        bad |= ~np.isfinite(_np(goal_nll).reshape(b))
    return np.asarray(bad, bool)


def compute_metrics(
    pred_xy: ArrayLike,
    conf: ArrayLike,
    batch: Mapping[str, ArrayLike],
    *,
    goal_nll: ArrayLike | None = None,
    mode_valid: ArrayLike | None = None,
    k: int = 6,
) -> dict[str, np.ndarray]:
    """All metrics per sample: ``{name: (B,) float64}`` for every name of :func:`metric_names`.

    Args:
        pred_xy: (B, K, T, 2) target frame predictions.
        conf: (B, K) confidences (any non-negative scale; renormalised).
        batch: collate batch with target_future_{xy,valid,heading,vel} and has_future.
        goal_nll: optional (B,) −ln p(g_gt); "goalNLL" is NaN without it.
        mode_valid: optional (B, K) bool real modes.
        k: The K in the metric names (a model may give fewer modes, e.g. the single-mode
            baseline).

    NaN marks samples without a valid future (or without goalNLL).
    """
    gt = batch["target_future_xy"]
    valid = _np(batch["target_future_valid"], bool)
    if "has_future" in batch:
        valid = valid & _np(batch["has_future"], bool)[:, None]
    b = valid.shape[0]
    values = {
        "minADE{k}": min_ade(pred_xy, gt, valid, mode_valid),
        "minFDE{k}": min_fde(pred_xy, gt, valid, mode_valid),
        "MR{k}_argoverse": miss_rate_argoverse(pred_xy, gt, valid, mode_valid),
        "MR{k}_interaction": miss_rate_interaction(
            pred_xy,
            gt,
            batch["target_future_heading"],
            batch["target_future_vel"],
            valid,
            mode_valid,
        ),
        "brier-minFDE{k}": brier_min_fde(pred_xy, conf, gt, valid, mode_valid),
        "ADE_of_minFDE{k}": argoverse_min_ade(pred_xy, gt, valid, mode_valid),
        "goalNLL": np.full(b, np.nan) if goal_nll is None else _np(goal_nll).reshape(b),
    }
    # the density columns come from gneva_model.evaluation.density_metrics (NaN here)
    out = {t.format(k=k): values.get(t, np.full(b, np.nan)) for t, _ in METRIC_TEMPLATES}
    return out


def summarize(per_sample: Mapping[str, np.ndarray]) -> dict[str, float]:
    """Nan-mean of each metric plus ``count`` (samples with a finite minFDE{K} when present)."""
    res: dict[str, float] = {}
    for name, vals in per_sample.items():
        v = np.asarray(vals, np.float64)
        finite = v[np.isfinite(v)]
        res[name] = float(finite.mean()) if finite.size else float("nan")
    ref = next(
        (v for n, v in per_sample.items() if n.startswith("minFDE") and n[6:].isdigit()), None
    )
    if ref is not None:
        res["count"] = float(np.isfinite(np.asarray(ref, np.float64)).sum())
    return res
