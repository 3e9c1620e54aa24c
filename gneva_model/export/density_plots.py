"""Calibration figures of ``gneva eval --plots DIR``: reliability diagram and sharpness histogram.

Both read the per-sample density columns of an :class:`~gneva_model.evaluation.evaluate.EvalResult`
(docs/design.md "Density metrics"): ``gtLevel`` (the HDR level of the truth; coverage at level α
= the fraction of samples with gtLevel ≤ α) and ``area80_mean`` (the 80 % HDR area per sample).
Only models with a density (finite gtLevel) are drawn; one panel per model, one line per group
(``all`` plus each scenario label / location of ``--by``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gneva_model.evaluation.density_metrics import AREA_MEAN, GT_LEVEL, HDR_LEVELS
from gneva_model.evaluation.evaluate import EvalResult

RELIABILITY_PNG = "reliability.png"
SHARPNESS_PNG = "sharpness.png"


def _groups(result: EvalResult) -> dict[str, np.ndarray]:
    keys = np.asarray(result.group_keys, dtype=object)
    n = len(result.sample_ids)
    out = {"all": np.ones(n, bool)}
    if len(keys) == n:
        for g in sorted(set(keys.tolist()) - {"all"}):
            out[str(g)] = keys == g
    return out


def _density_models(result: EvalResult) -> list[str]:
    return [
        m
        for m, cols in result.per_sample.items()
        if GT_LEVEL in cols and np.isfinite(cols[GT_LEVEL]).any()
    ]


def write_density_plots(result: EvalResult, folder: Path) -> list[Path]:
    """Write ``reliability.png`` and ``sharpness.png`` into ``folder``; returns the paths.

    Raises:
        GnevaError: No model of the result has the density columns (e.g. baselines only, or
            a metric set without them).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from gneva_data.errors import GnevaError

    models = _density_models(result)
    if not models:
        raise GnevaError(
            "--plots: no model with a goal density in the result (needs a GNeVA run and the "
            "'density' or 'all' metric set)"
        )
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    groups = _groups(result)
    alpha = np.linspace(0.0, 1.0, 101)
    n = len(models)

    fig, axes = plt.subplots(1, n, figsize=(4.2 * n, 4.0), squeeze=False)
    for ax, m in zip(axes[0], models):
        level = result.per_sample[m][GT_LEVEL]
        ax.plot([0, 1], [0, 1], color="0.6", ls="--", lw=1, label="calibrated")
        for g, mask in groups.items():
            v = level[mask & np.isfinite(level)]
            if not v.size:
                continue
            cov = (v[None, :] <= alpha[:, None]).mean(1)
            line = ax.plot(alpha, cov, lw=2 if g == "all" else 1, label=f"{g} (n={v.size})")
            pts = [(v <= a).mean() for a in HDR_LEVELS]
            ax.scatter(HDR_LEVELS, pts, color=line[0].get_color(), s=14, zorder=3)
        ax.set(
            xlim=(0, 1),
            ylim=(0, 1),
            xlabel="HDR level α",
            ylabel="coverage (truth inside the α region)",
            title=f"{m}: reliability",
        )
        ax.set_aspect("equal")
        ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    rel = folder / RELIABILITY_PNG
    fig.savefig(rel, dpi=110)
    plt.close(fig)

    fig, axes = plt.subplots(1, n, figsize=(4.6 * n, 3.6), squeeze=False)
    for ax, m in zip(axes[0], models):
        area = result.per_sample[m].get(AREA_MEAN)
        if area is None:
            continue
        ok = np.isfinite(area) & (area > 0)
        if not ok.any():
            continue
        bins = np.linspace(np.log10(area[ok].min()), np.log10(area[ok].max()) + 1e-9, 31)
        for g, mask in groups.items():
            v = area[mask & ok]
            if v.size:
                ax.hist(
                    np.log10(v),
                    bins=bins,
                    histtype="step",
                    lw=2 if g == "all" else 1,
                    label=f"{g} (median {np.median(v):.0f} m²)",
                )
        ax.set(xlabel="log10 area of the 80 % HDR (m²)", ylabel="samples", title=f"{m}: sharpness")
        ax.legend(fontsize=7)
    fig.tight_layout()
    sharp = folder / SHARPNESS_PNG
    fig.savefig(sharp, dpi=110)
    plt.close(fig)
    return [rel, sharp]
