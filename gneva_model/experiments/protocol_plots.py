"""Figures of protocol results: the cross-scenario matrix with its intervals, learning curves.

Both read the ``results.json`` that :func:`gneva_model.experiments.protocols.run_protocol` writes.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from gneva_data.errors import ConfigError
from gneva_model.heads import HEAD_NAMES
from gneva_model.metrics import MATRIX_METRIC

if TYPE_CHECKING:
    from matplotlib.figure import Figure

#: Colours of the two heads (GNeVA, comparator) and the K-variant baseline.
COLOURS = {"gneva": "tab:blue", "regression": "tab:orange", "constant_velocity_k6": "tab:gray"}


def read_results(out: Path) -> dict[str, Any]:
    """``OUT/results.json`` of a protocol run.

    Raises:
        ConfigError: the file is missing or not JSON.
    """
    path = Path(out) / "results.json" if Path(out).is_dir() else Path(out)
    try:
        return dict(json.loads(path.read_text()))
    except (OSError, ValueError) as exc:
        raise ConfigError(f"{path}: not a protocol results file ({exc})") from None


def _row_head(row: str) -> str | None:
    for head in HEAD_NAMES:
        if row.endswith(f"__{head}"):
            return head
    return None


def _save(fig: Figure, path: str | Path) -> Path:
    """Write ``fig`` (tight layout, 120 dpi) to ``path`` and close it."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_matrix(payload: dict[str, Any], path: Path, metric: str = MATRIX_METRIC) -> Path:
    """Bars of ``metric`` per (training set, head) on every evaluation set, ± seed std.

    The GNeVA − comparator paired bootstrap interval is written above each pair of bars.

    Returns:
        The PNG's path.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    evals = [e["name"] for e in payload["eval_sets"] if payload["results"].get(e["name"])]
    fig, axes = plt.subplots(1, len(evals), figsize=(5.2 * len(evals), 4.2), squeeze=False)
    comps = {
        (c["train_set"], c["eval_set"]): c
        for c in payload.get("comparisons", [])
        if c["metric"] == metric
    }
    for ax, name in zip(axes[0], evals):
        rows = payload["results"][name]
        std = payload.get("results_std", {}).get(name, {})
        model_rows = [r for r in rows if _row_head(r)]
        train_sets = sorted({r.rsplit("__", 1)[0] for r in model_rows})
        x = 0.0
        ticks, labels = [], []
        for ts in train_sets:
            for i, head in enumerate(HEAD_NAMES):
                row = f"{ts}__{head}"
                if row not in rows:
                    continue
                v = rows[row].get(metric)
                err = std.get(row, {}).get(metric)
                ax.bar(
                    x + 0.4 * i,
                    v,
                    width=0.38,
                    color=COLOURS[head],
                    yerr=err,
                    capsize=3,
                    label=head if ts == train_sets[0] else None,
                )
            c = comps.get((ts, name))
            if c is not None:
                top = max(rows.get(f"{ts}__{h}", {}).get(metric, 0.0) for h in COLOURS) * 1.04
                ax.text(
                    x + 0.2,
                    top,
                    f"Δ {c['estimate']:+.3f}\n[{c['low']:+.3f}, {c['high']:+.3f}]",
                    ha="center",
                    va="bottom",
                    fontsize=7,
                )
            ticks.append(x + 0.2)
            labels.append(f"trained on\n{ts}")
            x += 1.2
        cv = rows.get("constant_velocity_k6", {}).get(metric)
        if cv is not None:
            ax.axhline(cv, color=COLOURS["constant_velocity_k6"], ls="--", lw=1, label="CV-K6")
        ax.set_xticks(ticks, labels, fontsize=8)
        ax.set_title(f"{name} (n = {rows[model_rows[0]]['count'] if model_rows else 0})")
        ax.set_ylabel(f"{metric} (m)" if "FDE" in metric else metric)
        ax.set_ylim(0, ax.get_ylim()[1] * 1.15)
        ax.legend(fontsize=7, loc="lower right")
    s = payload["settings"]
    fig.suptitle(
        f"{payload['protocol']}: mean ± sd over seeds {s.get('seeds')}; Δ = GNeVA − comparator, "
        "paired 95 % bootstrap interval (recordings)",
        fontsize=9,
    )
    return _save(fig, path)


def _steps(payload: dict[str, Any]) -> int:
    s = payload["settings"]
    if s.get("spatial_steps") is None:
        raise ConfigError(
            f"{payload.get('cache')}: a learning curve needs equal-steps protocol runs "
            "(gneva protocol ... --steps S1,S2)"
        )
    return int(s["spatial_steps"]) + int(s["trajectory_steps"])


def plot_learning_curves(
    payloads: Sequence[dict[str, Any]],
    path: Path,
    metrics: Sequence[str] = (MATRIX_METRIC, "MR6_interaction"),
) -> Path:
    """``metrics`` against the optimiser steps of each budget (learning curves).

    One line per (training set → evaluation set, head); the constant-velocity K-variant
    baseline as a dashed line.

    Args:
        payloads: ``results.json`` dicts of the same protocol at different ``--steps`` budgets.
        path: PNG to write.
        metrics: One panel per metric.

    Returns:
        The PNG's path.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not payloads:
        raise ConfigError("no protocol results given")
    ordered = sorted(payloads, key=_steps)
    fig, axes = plt.subplots(1, len(metrics), figsize=(5.5 * len(metrics), 4.2), squeeze=False)
    for ax, metric in zip(axes[0], metrics):
        lines: dict[tuple[str, str], list[tuple[int, float, float]]] = {}
        cv: dict[str, float] = {}
        for p in ordered:
            steps = _steps(p)
            for name, rows in p["results"].items():
                std = p.get("results_std", {}).get(name, {})
                for row, m in rows.items():
                    if row == "constant_velocity_k6":
                        cv[name] = m.get(metric, float("nan"))
                    elif _row_head(row) and metric in m:
                        sd = std.get(row, {}).get(metric, 0.0) or 0.0
                        lines.setdefault((f"{row.rsplit('__', 1)[0]}→{name}", row), []).append(
                            (steps, m[metric], sd)
                        )
        styles = ["-", "--", ":", "-."]
        cells = sorted({c for c, _ in lines})
        for (cell, row), pts in sorted(lines.items()):
            head = _row_head(row) or "gneva"
            xs, ys, es = zip(*pts)
            ax.errorbar(
                xs,
                ys,
                yerr=es,
                color=COLOURS[head],
                ls=styles[cells.index(cell) % len(styles)],
                marker="o",
                ms=3,
                capsize=2,
                label=f"{head}: {cell}",
            )
        for v in cv.values():
            ax.axhline(v, color=COLOURS["constant_velocity_k6"], lw=0.8, ls="--")
        ax.set_xscale("log")
        ax.set_xlabel("optimiser steps (stage 1 + stage 2)")
        ax.set_ylabel(metric)
        ax.legend(fontsize=6)
        ax.set_title(f"{metric} vs training steps (grey: CV-K6)")
    return _save(fig, path)
