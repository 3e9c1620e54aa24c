"""Seed aggregation and paired, grouped bootstrap intervals (docs/design.md "Protocols").

Scenes of one recording are not independent (INTERACTION's 40-frame blocks overlap and a block
has several targets), so the bootstrap resamples *groups* — the recording (or case, or sequence)
a scene comes from — with replacement, and every statistic is a ratio of group sums:
``mean = Σ_g w_g s_g / Σ_g w_g n_g`` with ``w`` the multinomial resampling counts, ``s_g`` the
sum of the per-scene values of group g and ``n_g`` its scene count. Comparisons are *paired*:
both models are scored on the same scenes and the same resampled groups.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

#: Bootstrap resamples.
DEFAULT_RESAMPLES = 2000
#: Two-sided level of the intervals.
DEFAULT_LEVEL = 0.95


@dataclass(frozen=True)
class Interval:
    """A point estimate with its bootstrap interval.

    Attributes:
        estimate: The statistic on the scenes as they are.
        low, high: The percentile interval's ends.
        groups: Number of groups resampled.
        level: Two-sided level (e.g. 0.95).
    """

    estimate: float
    low: float
    high: float
    groups: int
    level: float = DEFAULT_LEVEL

    @property
    def excludes_zero(self) -> bool:
        """Whether 0 lies outside the interval."""
        return bool(self.low > 0 or self.high < 0)

    def to_json(self) -> dict[str, float | int | bool]:
        """Plain dict."""
        return {
            "estimate": self.estimate,
            "low": self.low,
            "high": self.high,
            "groups": self.groups,
            "level": self.level,
            "excludes_zero": self.excludes_zero,
        }


def group_sums(
    values: Mapping[str, np.ndarray], groups: Sequence[str]
) -> tuple[dict[str, np.ndarray], np.ndarray, list[str]]:
    """Per-group sums of each named (N,) array and the per-group counts.

    Args:
        values: name → (N,) per-scene values (no NaN).
        groups: (N,) group key of each scene.

    Returns:
        name → (G,) sums, (G,) counts, the G group keys (sorted).

    Raises:
        ValueError: lengths differ or a value is not finite.
    """
    keys, inverse = np.unique(np.asarray(groups, dtype=str), return_inverse=True)
    n = len(groups)
    sums: dict[str, np.ndarray] = {}
    for name, arr in values.items():
        a = np.asarray(arr, np.float64)
        if a.shape != (n,):
            raise ValueError(f"{name}: expected shape ({n},), found {a.shape}")
        if not np.isfinite(a).all():
            raise ValueError(f"{name}: {int((~np.isfinite(a)).sum())} non-finite values")
        sums[name] = np.bincount(inverse, weights=a, minlength=len(keys))
    counts = np.bincount(inverse, minlength=len(keys)).astype(np.float64)
    return sums, counts, keys.tolist()


def grouped_bootstrap(
    values: Mapping[str, np.ndarray],
    groups: Sequence[str],
    statistic: Callable[[Mapping[str, np.ndarray]], np.ndarray],
    *,
    resamples: int = DEFAULT_RESAMPLES,
    level: float = DEFAULT_LEVEL,
    seed: int = 0,
) -> Interval:
    """Percentile interval of ``statistic`` over group resamples.

    Args:
        values: name → (N,) per-scene values, all on the same scenes (paired).
        groups: (N,) group (recording) of each scene.
        statistic: Maps name → (R,) resampled *means* to an (R,) statistic; it is called
            once with R = 1 on the data as they are, and once with all resamples.
        resamples: Number of resamples R.
        level: Two-sided level.
        seed: Seed of the resampling.

    Returns:
        The :class:`Interval`.
    """
    sums, counts, keys = group_sums(values, groups)
    g = len(keys)
    rng = np.random.default_rng(seed)
    weights = rng.multinomial(g, np.full(g, 1.0 / g), size=resamples).astype(np.float64)
    denom = weights @ counts
    ok = denom > 0
    means = {name: (weights @ s)[ok] / denom[ok] for name, s in sums.items()}
    point = {name: np.array([s.sum() / counts.sum()]) for name, s in sums.items()}
    est = float(statistic(point)[0])
    stats = np.asarray(statistic(means), np.float64)
    stats = stats[np.isfinite(stats)]
    alpha = (1.0 - level) / 2.0
    low, high = np.quantile(stats, [alpha, 1.0 - alpha]) if stats.size else (np.nan, np.nan)
    return Interval(est, float(low), float(high), g, level)


def paired_difference(
    a: np.ndarray, b: np.ndarray, groups: Sequence[str], **kwargs: float | int
) -> Interval:
    """Interval of ``mean(a) − mean(b)`` over the same scenes (grouped, paired)."""
    return grouped_bootstrap(
        {"a": a, "b": b},
        groups,
        lambda m: m["a"] - m["b"],
        **kwargs,  # type: ignore[arg-type]
    )


def relative_drop_difference(
    ood_a: np.ndarray,
    id_a: np.ndarray,
    ood_b: np.ndarray,
    id_b: np.ndarray,
    groups: Sequence[str],
    **kwargs: float | int,
) -> tuple[Interval, Interval, Interval]:
    """Intervals of model a's and b's relative OOD drop and of their difference.

    The drop of a model on one evaluation set is ``(mean(ood) − mean(id)) / mean(id)``: ``id``
    from the run trained on that set's own scenario, ``ood`` from the run trained on the other;
    all four arrays are per-scene values on the same scenes.

    Returns:
        (drop of a, drop of b, drop of a − drop of b).
    """
    values = {"oa": ood_a, "ia": id_a, "ob": ood_b, "ib": id_b}

    def drop(m: Mapping[str, np.ndarray], o: str, i: str) -> np.ndarray:
        return (m[o] - m[i]) / m[i]

    ia = grouped_bootstrap(values, groups, lambda m: drop(m, "oa", "ia"), **kwargs)  # type: ignore[arg-type]
    ib = grouped_bootstrap(values, groups, lambda m: drop(m, "ob", "ib"), **kwargs)  # type: ignore[arg-type]
    diff = grouped_bootstrap(
        values,
        groups,
        lambda m: drop(m, "oa", "ia") - drop(m, "ob", "ib"),
        **kwargs,  # type: ignore[arg-type]
    )
    return ia, ib, diff


def mean_std(values: Sequence[float]) -> tuple[float, float]:
    """Mean and sample standard deviation (ddof 1; 0 for one value) of finite values."""
    a = np.asarray([v for v in values if v is not None and np.isfinite(v)], np.float64)
    if a.size == 0:
        return float("nan"), float("nan")
    return float(a.mean()), float(a.std(ddof=1)) if a.size > 1 else 0.0
