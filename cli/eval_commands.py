"""``gneva eval`` (metrics tables, submission CSVs, cross-scenario matrix) and ``gneva viz``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import click
from gneva_cli.errors import reports_errors

from gneva_data.errors import GnevaError
from gneva_data.types import ScenarioLabel
from gneva_model.config import (
    DEFAULT_NMS_IOU,
    DEFAULT_NMS_RADIUS_M,
    PAPER_NMS_IOU,
    PAPER_NMS_RADIUS_M,
)

SUBMISSION_FUTURE_STEPS = 30  # INTERACTION / Argoverse 1: 3 s at 10 Hz


def _pairs(value: str, option: str) -> dict[str, str]:
    """``a=x,b=y`` → {"a": "x", "b": "y"} with a clean error naming the option."""
    out: dict[str, str] = {}
    for part in (p.strip() for p in value.split(",") if p.strip()):
        name, sep, target = part.partition("=")
        if not sep or not name or not target:
            raise click.BadParameter(
                f"expected name=value pairs, found {part!r}", param_hint=option
            )
        out[name] = target
    if not out:
        raise click.BadParameter("empty list", param_hint=option)
    return out


def _floats(value: str, option: str) -> list[float]:
    try:
        return [float(v) for v in value.split(",") if v.strip()]
    except ValueError as exc:
        raise click.BadParameter(
            f"expected comma-separated numbers, found {value!r}", param_hint=option
        ) from exc


def _history_steps(option: int | None, config: dict[str, Any] | None) -> int | None:
    """--history-steps, else the run's training history length (so the model's input fits)."""
    if option is not None or config is None:
        return option
    for section in ("data", "model"):
        h = (config.get(section) or {}).get("history_steps")
        if h is not None:
            return int(h)
    return None


def _write_text(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)


@click.command("eval")
@click.option("--run", "run", type=click.Path(path_type=Path), help="Run directory (gneva train).")
@click.option("--cache", type=click.Path(path_type=Path), required=True, help="Cache folder.")
@click.option(
    "--split",
    default="val",
    show_default=True,
    help="train / val / test, or a split file name under CACHE/splits.",
)
@click.option(
    "--scenario",
    type=click.Choice([m.value for m in ScenarioLabel]),
    help="Keep only samples with this scenario label.",
)
@click.option("--by", type=click.Choice(["label", "location"]), help="Extra tables per group.")
@click.option(
    "--metrics",
    type=click.Choice(["interaction", "argoverse", "all"]),
    default="all",
    show_default=True,
    help="Metric columns.",
)
@click.option("--out", type=click.Path(path_type=Path), help="Write the metrics as JSON.")
@click.option("--markdown", type=click.Path(path_type=Path), help="Write the markdown tables.")
@click.option(
    "--submission",
    type=click.Path(path_type=Path),
    help="Also write INTERACTION submission CSVs (<LOCATION>_sub.csv) to this folder.",
)
@click.option("--batch-size", type=click.IntRange(min=1), default=64, show_default=True)
@click.option(
    "--history-steps",
    type=click.IntRange(min=1),
    help="Cut histories to N steps [default: the run's training history].",
)
@click.option("--k", "k", type=click.IntRange(1, 6), default=6, show_default=True, help="Goals K.")
@click.option(
    "--nms-radius-m",
    type=click.FloatRange(min=0.0, min_open=True),
    default=DEFAULT_NMS_RADIUS_M,
    show_default=True,
    help=f"NMS goal sampling: circle radius r (paper: {PAPER_NMS_RADIUS_M} m).",
)
@click.option(
    "--nms-iou",
    type=click.FloatRange(0.0, 1.0, max_open=True),
    default=DEFAULT_NMS_IOU,
    show_default=True,
    help=f"NMS goal sampling: IoU threshold γ (paper: {PAPER_NMS_IOU}).",
)
@click.option("--device", default="cpu", show_default=True, help="torch device of the model.")
@click.option("--baselines-only", is_flag=True, help="Only the constant-velocity baselines.")
@click.option("--no-progress", is_flag=True, help="No progress bar.")
@click.option(
    "--runs",
    help="Cross-scenario matrix: name=RUN,... (rows; use with --matrix-splits).",
)
@click.option(
    "--matrix-splits",
    help="Cross-scenario matrix columns: name=SPLIT,... (e.g. roundabout=val_roundabout).",
)
@click.option("--metric", default="minFDE6", show_default=True, help="Matrix cell metric.")
@reports_errors
def eval_cmd(
    run: Path | None,
    cache: Path,
    split: str,
    scenario: str | None,
    by: str | None,
    metrics: str,
    out: Path | None,
    markdown: Path | None,
    submission: Path | None,
    batch_size: int,
    history_steps: int | None,
    k: int,
    nms_radius_m: float,
    nms_iou: float,
    device: str,
    baselines_only: bool,
    no_progress: bool,
    runs: str | None,
    matrix_splits: str | None,
    metric: str,
) -> None:
    """Evaluate a run (and the CV baselines) on a cache split; print markdown tables."""
    from gneva_model import evaluate as ev

    progress = not no_progress
    if runs is not None or matrix_splits is not None:
        if runs is None or matrix_splits is None:
            raise click.UsageError("--runs and --matrix-splits go together")
        md, table = ev.cross_scenario_matrix(
            {n: Path(p) for n, p in _pairs(runs, "--runs").items()},
            cache,
            _pairs(matrix_splits, "--matrix-splits"),
            metric=metric,
            batch_size=batch_size,
            history_steps=history_steps,
            progress=progress,
        )
        click.echo(md)
        if out is not None:
            _write_text(out, json.dumps({"metric": metric, "matrix": table}, indent=2) + "\n")
        if markdown is not None:
            _write_text(markdown, md)
        return

    model = None
    config: dict[str, Any] | None = None
    trained_ids: set[str] | None = None
    if not baselines_only:
        if run is None:
            raise click.UsageError("--run is required unless --baselines-only is given")
        from gneva_model.checkpoint import load_run
        from gneva_model.train import read_selection

        model, config = load_run(run, map_location=device)
        trained_ids = read_selection(run)
    dataset = ev.open_dataset(
        cache, split, scenario=scenario, history_steps=_history_steps(history_steps, config)
    )
    with_future = int(dataset.index["has_future"].sum())
    if with_future == 0 and submission is None:
        raise GnevaError(
            f"split {split!r} of {cache} has no ground-truth futures (a test split?): "
            "nothing to evaluate; use --submission DIR to write predictions"
        )
    if with_future > 0:
        result = ev.evaluate(
            model,
            dataset,
            batch_size=batch_size,
            by=by,
            metrics=metrics,
            k=k,
            radius_m=nms_radius_m,
            iou_threshold=nms_iou,
            progress=progress,
            split=split if scenario is None else f"{split} ({scenario})",
            trained_ids=trained_ids,
        )
        for warning in result.warnings:
            click.echo(f"warning: {run}: {warning}", err=True)
        md = result.to_markdown()
        click.echo(md)
        if out is not None:
            js = result.to_json()
            js.update(run=None if run is None else str(run), cache=str(cache))
            _write_text(out, json.dumps(js, indent=2, allow_nan=False) + "\n")
        if markdown is not None:
            _write_text(markdown, md)
    if submission is not None:
        from gneva_model.submission import iter_predictions, write_submission

        if model is not None:
            predictor = ev.gneva_predictor(model, k=k, radius_m=nms_radius_m, iou_threshold=nms_iou)
        else:
            predictor = ev.baseline_predictors(k, SUBMISSION_FUTURE_STEPS)[ev.cv_k_name(k)]
        paths = write_submission(
            iter_predictions(predictor, dataset, batch_size=batch_size, progress=progress),
            submission,
        )
        for p in paths:
            click.echo(f"wrote {p}")


@click.command("viz")
@click.option("--run", "run", type=click.Path(path_type=Path), required=True, help="Run dir.")
@click.option("--cache", type=click.Path(path_type=Path), required=True, help="Cache folder.")
@click.option("--sample", "sample_id", required=True, help="Sample id (see CACHE/index.parquet).")
@click.option("--out", type=click.Path(path_type=Path), required=True, help="Output PNG.")
@click.option(
    "--radius-panel",
    help="Comma-separated map radii in metres (e.g. 0,5,10,20): one panel per radius.",
)
@click.option("--history-steps", type=click.IntRange(min=1), help="Cut histories to N steps.")
@click.option("--k", "k", type=click.IntRange(1, 6), default=6, show_default=True, help="Goals K.")
@reports_errors
def viz(
    run: Path,
    cache: Path,
    sample_id: str,
    out: Path,
    radius_panel: str | None,
    history_steps: int | None,
    k: int,
) -> None:
    """Draw one sample: map, agents, ground truth, goal density, goals and trajectories."""
    from gneva_data.dataset import GnevaDataset
    from gneva_model.checkpoint import load_run
    from gneva_model.viz import render_sample

    model, config = load_run(run)
    dataset = GnevaDataset(cache, history_steps=_history_steps(history_steps, config))
    radii = None if radius_panel is None else _floats(radius_panel, "--radius-panel")
    path = render_sample(model, dataset, sample_id, out, radius_panel=radii, k=k)
    click.echo(f"wrote {path}")


COMMANDS: list[click.Command] = [eval_cmd, viz]
