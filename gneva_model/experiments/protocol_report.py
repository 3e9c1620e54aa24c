"""A protocol's results as text: the OOD drops, the machine, the ``results.md`` tables."""

from __future__ import annotations

import os
import platform
from collections.abc import Sequence
from typing import Any

from gneva_model.experiments.protocol_plan import TABLE_METRICS, ProtocolPlan
from gneva_model.metrics import MATRIX_METRIC


def ood_drops(
    plan: ProtocolPlan, results: dict[str, dict[str, dict[str, Any]]], heads: Sequence[str]
) -> dict[str, dict[str, float]]:
    """Relative minFDE6 drop ``(OOD − ID) / ID`` per head and eval set (cross-scenario)."""
    if plan.protocol != "cross-scenario":
        return {}
    drops: dict[str, dict[str, float]] = {}
    for head in heads:
        for es in plan.eval_sets:
            own = next((t for t in plan.train_sets if t.in_distribution == es.name), None)
            others = [t for t in plan.train_sets if t is not own]
            if own is None or not others:
                continue
            row = results.get(es.name, {})
            idv = row.get(f"{own.name}__{head}", {}).get(MATRIX_METRIC)
            for other in others:
                oodv = row.get(f"{other.name}__{head}", {}).get(MATRIX_METRIC)
                if idv and oodv is not None:
                    drops.setdefault(head, {})[f"{other.name}→{es.name}"] = (oodv - idv) / idv
    return drops


def machine_description() -> str:
    """A one-line description of this machine (CPU count, torch, Python)."""
    import torch

    return (
        f"{platform.system()} {platform.machine()}, {os.cpu_count()} CPU cores, "
        f"torch {torch.__version__}, Python {platform.python_version()}, "
        f"{'CUDA ' + str(torch.cuda.get_device_name(0)) if torch.cuda.is_available() else 'no GPU'}"
    )


def _f(v: Any) -> str:
    return "—" if v is None or v != v else f"{v:.3f}"


def _pm(mean: Any, std: Any) -> str:
    if std is None or std != std:
        return _f(mean)
    return f"{_f(mean)} ± {std:.3f}"


def _ci(iv: dict[str, Any], pct: bool = False) -> str:
    fmt = (lambda v: f"{v:+.1%}") if pct else (lambda v: f"{v:+.3f}")
    mark = " *" if iv["excludes_zero"] else ""
    return f"{fmt(iv['estimate'])} [{fmt(iv['low'])}, {fmt(iv['high'])}]{mark}"


def _budget_text(s: dict[str, Any]) -> str:
    if s.get("spatial_steps") is not None:
        return f"equal steps: {s['spatial_steps']} + {s['trajectory_steps']} (stage 1 + stage 2)"
    return f"`--max-minutes {s.get('max_minutes')}`"


def results_markdown(payload: dict[str, Any]) -> str:
    """The protocol's results as markdown tables (one per eval set), plus runs and commands."""
    s = payload["settings"]
    seeds = s.get("seeds", [s.get("seed", 0)])
    lines = [
        f"## Protocol `{payload['protocol']}`",
        "",
        f"Machine: {payload['machine']}. Cache: `{payload['cache']}`. Every run: "
        f"{_budget_text(s)}, hidden {s['hidden_size']}, batch {s['batch_size']}, seeds "
        f"{', '.join(map(str, seeds))}, one torch thread, {s['parallel']} runs at a time. "
        f"Inference: {s.get('inference', '')}. Total wall time "
        f"{payload['total_wall_s'] / 60:.1f} min. Model rows are means ± standard deviation "
        "over seeds.",
        "",
    ]
    std = payload.get("results_std", {})
    for es in payload["eval_sets"]:
        rows = payload["results"].get(es["name"], {})
        if not rows:
            continue
        cv_fde = rows.get("constant_velocity_k6", {}).get(MATRIX_METRIC)
        lines += [
            f"### {es['name']} (n = {es['n']})",
            "",
            "| model | " + " | ".join(TABLE_METRICS) + f" | {MATRIX_METRIC} / CV-K6 |",
            "|---|" + "---:|" * (len(TABLE_METRICS) + 1),
        ]
        for name, m in rows.items():
            ratio = m.get(MATRIX_METRIC) / cv_fde if cv_fde else None
            sd = std.get(es["name"], {}).get(name, {})
            cells = [_pm(m.get(k), sd.get(k)) for k in TABLE_METRICS]
            lines.append(f"| {name} | " + " | ".join(cells) + f" | {_f(ratio)} |")
        lines.append("")
    if payload.get("comparisons"):
        lines += [
            "### GNeVA − comparator (seed-averaged per scene; paired bootstrap 95 % interval "
            "over scenes grouped by recording; * = excludes 0)",
            "",
            "| trained on | evaluated on | metric | GNeVA − comparator [95 % CI] | recordings |",
            "|---|---|---|---:|---:|",
        ]
        for c in payload["comparisons"]:
            lines.append(
                f"| {c['train_set']} | {c['eval_set']} | {c['metric']} | {_ci(c)} | {c['groups']} |"
            )
        lines.append("")
    if payload.get("ood_drop"):
        lines += [f"### Relative OOD drop of {MATRIX_METRIC}, (OOD − ID) / ID", ""]
        lines += ["| model | " + " | ".join(next(iter(payload["ood_drop"].values()))) + " |"]
        lines += ["|---|" + "---:|" * len(next(iter(payload["ood_drop"].values())))]
        for head, d in payload["ood_drop"].items():
            lines.append(f"| {head} | " + " | ".join(f"{v:+.1%}" for v in d.values()) + " |")
        lines.append("")
    if payload.get("ood_drop_intervals"):
        lines += [
            "| direction | GNeVA drop | comparator drop | GNeVA − comparator [95 % CI] |",
            "|---|---:|---:|---:|",
        ]
        for d in payload["ood_drop_intervals"]:
            lines.append(
                f"| {d['direction']} | {_ci(d['gneva'], True)} | {_ci(d['regression'], True)} | "
                f"{_ci(d['gneva_minus_regression'], True)} |"
            )
        lines.append("")
    lines += [
        "### Runs",
        "",
        "| run | train n | stage-1 steps | stage-2 steps | wall s | inference (tuned) | command |",
        "|---|---:|---:|---:|---:|---|---|",
    ]
    for r in payload["runs"]:
        inf = r.get("inference") or {}
        inf_text = ", ".join(f"{k} {v}" for k, v in inf.items() if v is not None)
        lines.append(
            f"| {r['name']} | {r['num_train']} | {r['steps'].get('spatial', 0)} | "
            f"{r['steps'].get('trajectory', 0)} | {r['wall_s']:.0f} | {inf_text} | "
            f"`{r['command']}` |"
        )
    lines.append("")
    return "\n".join(lines)
