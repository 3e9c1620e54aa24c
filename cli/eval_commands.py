"""``gneva eval`` (metrics tables, submission CSVs, cross-scenario matrix) and ``gneva viz``."""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click
from gneva_cli.errors import reports_errors
from gneva_cli.horizons import FUTURE_STEPS_HELP, echo_notices, horizons
from gneva_cli.options import BATCH_SIZE, CACHE, NO_PROGRESS, K, as_value, options, shown

from gneva_data.errors import GnevaError
from gneva_data.types import ScenarioLabel
from gneva_model.config import (
    DEFAULT_NMS_IOU,
    DEFAULT_NMS_RADIUS_M,
    GROUP_BY,
    PAPER_NMS_IOU,
    PAPER_NMS_RADIUS_M,
    EvalOptions,
    GoalSampling,
)
from gneva_model.metrics import MATRIX_METRIC, METRIC_SET_NAMES

if TYPE_CHECKING:
    from gneva_data.dataset import GnevaDataset
    from gneva_model.export.viz import RenderOptions
    from gneva_model.training.run_config import RunConfig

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


def _write_text(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)


#: The options of ``gneva eval``, in ``--help`` order (parsed by :func:`_eval_options`).
_EVAL_OPTIONS = options(
    click.option(
        "--run", "run", type=click.Path(path_type=Path), help="Run directory (gneva train)."
    ),
    CACHE,
    shown(
        "--split",
        default="val",
        help="train / val / test, or a split file name under CACHE/splits.",
    ),
    click.option(
        "--scenario",
        type=click.Choice([m.value for m in ScenarioLabel]),
        help="Keep only samples with this scenario label.",
    ),
    click.option("--by", type=click.Choice(list(GROUP_BY)), help="Extra tables per group."),
    shown(
        "--metrics",
        default="all",
        help="Metric columns.",
        type=click.Choice(list(METRIC_SET_NAMES)),
    ),
    click.option("--out", type=click.Path(path_type=Path), help="Write the metrics as JSON."),
    click.option("--markdown", type=click.Path(path_type=Path), help="Write the markdown tables."),
    click.option(
        "--submission",
        type=click.Path(path_type=Path),
        help="Also write INTERACTION submission CSVs (<LOCATION>_sub.csv) to this folder.",
    ),
    BATCH_SIZE,
    click.option(
        "--history-steps",
        type=click.IntRange(min=1),
        help="Cut histories to N steps [default: the run's training history].",
    ),
    click.option("--future-steps", type=click.IntRange(min=1), help=FUTURE_STEPS_HELP),
    click.option(
        "--allow-nonfinite",
        is_flag=True,
        help="Score NaN / inf predictions as misses with infinite errors (counted in the "
        "output) instead of failing.",
    ),
    K,
    shown(
        "--nms-radius-m",
        default=DEFAULT_NMS_RADIUS_M,
        help=f"NMS goal sampling: circle radius r (paper: {PAPER_NMS_RADIUS_M} m).",
        type=click.FloatRange(min=0.0, min_open=True),
    ),
    shown(
        "--nms-iou",
        default=DEFAULT_NMS_IOU,
        help=f"NMS goal sampling: IoU threshold γ (paper: {PAPER_NMS_IOU}).",
        type=click.FloatRange(0.0, 1.0, max_open=True),
    ),
    shown("--device", default="cpu", help="torch device of the model."),
    click.option(
        "--density-temperature",
        type=click.FloatRange(min=0.0, min_open=True),
        default=1.0,
        show_default=True,
        help="Post-hoc density calibration: Student-t scale × τ (1 = the paper's predictive).",
    ),
    click.option(
        "--density-dof",
        type=click.FloatRange(min=0.0, min_open=True),
        help="Post-hoc density calibration: replace every Student-t dof [default: the paper's].",
    ),
    click.option(
        "--road-weight",
        type=click.FloatRange(min=0.0, max=1.0, min_open=True),
        default=1.0,
        show_default=True,
        help="Road prior: weight ε of the density off the scene's lanes (goals and density; "
        "1 = off, the model's own density).",
    ),
    click.option(
        "--plots",
        type=click.Path(path_type=Path),
        help="Write the reliability diagram and the sharpness histogram (PNGs) here.",
    ),
    click.option("--baselines-only", is_flag=True, help="Only the constant-velocity baselines."),
    NO_PROGRESS,
    click.option(
        "--runs", help="Cross-scenario matrix: name=RUN,... (rows; use with --matrix-splits)."
    ),
    click.option(
        "--matrix-splits",
        help="Cross-scenario matrix columns: name=SPLIT,... (e.g. roundabout=val_roundabout).",
    ),
    shown("--metric", default=MATRIX_METRIC, help="Matrix cell metric."),
)


def _eval_options(params: dict[str, Any]) -> EvalOptions:
    """The :class:`EvalOptions` of ``gneva eval``'s click parameters (``--runs`` etc. parsed)."""
    runs, matrix_splits = params.pop("runs"), params.pop("matrix_splits")
    if runs is not None or matrix_splits is not None:
        if runs is None or matrix_splits is None:
            raise click.UsageError("--runs and --matrix-splits go together")
        runs = {n: Path(p) for n, p in _pairs(runs, "--runs").items()}
        matrix_splits = _pairs(matrix_splits, "--matrix-splits")
    return EvalOptions(**params, runs=runs, matrix_splits=matrix_splits)


@click.command("eval")
@_EVAL_OPTIONS
@reports_errors
@as_value(_eval_options)
def eval_cmd(opts: EvalOptions) -> None:
    """Evaluate a run (and the CV baselines) on a cache split; print markdown tables."""
    if opts.is_matrix:
        _eval_matrix(opts)
        return
    model, config, trained_ids = _load_model(opts)
    dataset, opts = _eval_dataset(opts, config)
    with_future = int(dataset.index["has_future"].sum())
    if with_future == 0 and opts.submission is None:
        raise GnevaError(
            f"split {opts.split!r} of {opts.cache} has no ground-truth futures (a test split?): "
            "nothing to evaluate; use --submission DIR to write predictions"
        )
    if with_future > 0:
        _eval_tables(opts, model, dataset, trained_ids)
    if opts.submission is not None:
        _eval_submission(opts, model, dataset, opts.submission)


def _eval_dataset(opts: EvalOptions, config: RunConfig | None) -> tuple[GnevaDataset, EvalOptions]:
    """The split (and scenario) cut to the run's horizons, and ``opts`` with the future cut.

    The split is opened once for its index; a second time only when it must be cut or
    filtered (``--scenario``, a history or future cut).
    """
    import polars as pl

    from gneva_model.evaluation import evaluate as ev

    whole = ev.open_dataset(opts.cache, opts.split)
    ids = None
    rows = whole.index
    if opts.scenario is not None:
        where = f"split {opts.split!r} of {opts.cache}"
        ids = ev.scenario_ids(whole.index, opts.scenario, where=where)
        rows = whole.index.filter(pl.col("sample_id").is_in(ids))
    h = horizons(
        rows,
        config,
        history_option=opts.history_steps,
        future_option=opts.future_steps,
        cache=opts.cache,
    )
    echo_notices(h)
    dataset = whole
    if ids is not None or h.history_steps is not None or h.future_steps is not None:
        dataset = ev.open_dataset(
            opts.cache,
            opts.split,
            sample_ids=ids,
            history_steps=h.history_steps,
            future_steps=h.future_steps,
        )
    return dataset, dataclasses.replace(opts, future_steps=h.future_steps)


def _eval_matrix(opts: EvalOptions) -> None:
    """``gneva eval --runs ... --matrix-splits ...``: print (and write) the matrix."""
    from gneva_model.evaluation import evaluate as ev

    assert opts.runs is not None and opts.matrix_splits is not None
    md, table, warnings = ev.cross_scenario_matrix(
        opts.runs,
        opts.cache,
        opts.matrix_splits,
        metric=opts.metric,
        settings=ev.EvalSettings(batch_size=opts.batch_size, sampling=opts.sampling),
        history_steps=opts.history_steps,
        progress=opts.progress,
    )
    for warning in warnings:
        click.echo(f"warning: {warning}", err=True)
    sampling = dataclasses.asdict(opts.sampling)

    def to_json() -> str:
        js = {"metric": opts.metric, "sampling": sampling, "matrix": table, "warnings": warnings}
        return json.dumps(js, indent=2)

    _emit(opts, md, to_json)


def _load_model(opts: EvalOptions) -> tuple[Any, RunConfig | None, set[str] | None]:
    """(model, its run config, the sample ids it was trained on); all None with --baselines-only."""
    if opts.baselines_only:
        return None, None, None
    if opts.run is None:
        raise click.UsageError("--run is required unless --baselines-only is given")
    from gneva_model.training.checkpoint import load_run
    from gneva_model.training.selection import read_selection

    model, config = load_run(opts.run, map_location=opts.device)
    return model, config, read_selection(opts.run)


def _eval_tables(opts: EvalOptions, model: Any, dataset: Any, trained_ids: set[str] | None) -> None:
    """Evaluate the model and the baselines; print the tables, write --out / --markdown."""
    from gneva_model.evaluation import evaluate as ev

    settings = ev.EvalSettings(
        batch_size=opts.batch_size,
        by=opts.by,
        metrics=opts.metrics,
        sampling=opts.sampling,
        split=opts.split_label,
        trained_ids=trained_ids,
        allow_nonfinite=opts.allow_nonfinite,
        future_steps=opts.future_steps,
        density_temperature=opts.density_temperature,
        density_dof=opts.density_dof,
        road_weight=opts.road_weight,
    )
    result = ev.evaluate(model, dataset, settings, progress=opts.progress)
    if opts.plots is not None:
        from gneva_model.export.density_plots import write_density_plots

        for path in write_density_plots(result, opts.plots):
            click.echo(f"wrote {path}", err=True)
    for warning in result.warnings:
        click.echo(f"warning: {opts.run}: {warning}", err=True)

    def to_json() -> str:
        js = result.to_json()
        js.update(run=None if opts.run is None else str(opts.run), cache=str(opts.cache))
        return json.dumps(js, indent=2, allow_nan=False)

    _emit(opts, result.to_markdown(), to_json)


def _emit(opts: EvalOptions, md: str, to_json: Callable[[], str]) -> None:
    """Print the markdown ``md``; write it to --markdown and the JSON text to --out."""
    click.echo(md)
    if opts.out is not None:
        _write_text(opts.out, to_json() + "\n")
    if opts.markdown is not None:
        _write_text(opts.markdown, md)


def _eval_submission(opts: EvalOptions, model: Any, dataset: Any, folder: Path) -> None:
    """Write the INTERACTION submission CSVs of the model (else CV-K) into ``folder``."""
    from gneva_model.evaluation import evaluate as ev
    from gneva_model.export.submission import iter_predictions, write_submission

    predictor: ev.Predictor
    if model is not None:
        predictor = ev.gneva_predictor(
            model,
            opts.sampling,
            density_temperature=opts.density_temperature,
            density_dof=opts.density_dof,
            road_weight=opts.road_weight,
        )
    else:
        predictor = ev.baseline_predictors(opts.k, SUBMISSION_FUTURE_STEPS)[ev.cv_k_name(opts.k)]
    paths = write_submission(
        iter_predictions(predictor, dataset, batch_size=opts.batch_size, progress=opts.progress),
        folder,
    )
    for p in paths:
        click.echo(f"wrote {p}")


@dataclass(frozen=True)
class VizCall:
    """One ``gneva viz`` call, parsed (its options; the drawing options as one value).

    Attributes:
        run: Run directory.
        cache: Cache folder.
        sample_id: The sample drawn.
        out: Output image or folder.
        history_steps: ``--history-steps`` (None: the run's training history).
        future_steps: ``--future-steps`` (None: the run's T when the samples are longer).
        render: The drawing options (panels, goal sampling, density options).
    """

    run: Path
    cache: Path
    sample_id: str
    out: str
    history_steps: int | None
    future_steps: int | None
    render: RenderOptions


def _viz_options(params: dict[str, Any]) -> VizCall:
    """The :class:`VizCall` of ``gneva viz``'s click parameters."""
    from gneva_model.export.viz import RenderOptions

    p = params
    radii = None if p["radius_panel"] is None else _floats(p["radius_panel"], "--radius-panel")
    render = RenderOptions(
        radius_panel=radii,
        sampling=GoalSampling(k=p["k"], radius_m=p["nms_radius_m"], iou=p["nms_iou"]),
        density_temperature=p["density_temperature"],
        road_weight=p["road_weight"],
    )
    return VizCall(
        p["run"],
        p["cache"],
        p["sample_id"],
        p["out"],
        p["history_steps"],
        p["future_steps"],
        render,
    )


@click.command("viz")
@click.option("--run", "run", type=click.Path(path_type=Path), required=True, help="Run dir.")
@CACHE
@click.option("--sample", "sample_id", required=True, help="Sample id (gneva ls CACHE lists them).")
@click.option(
    "--out",
    type=click.Path(),
    required=True,
    help="Output image (.png when the name has no extension), or a folder (an existing one, "
    "or a name ending in /): <sample id>.png inside.",
)
@click.option(
    "--radius-panel",
    help="Comma-separated map radii in metres (e.g. 0,5,10,20): one panel per radius.",
)
@click.option(
    "--history-steps",
    type=click.IntRange(min=1),
    help="Cut histories to N steps [default: the run's training history].",
)
@click.option("--future-steps", type=click.IntRange(min=1), help=FUTURE_STEPS_HELP)
@K
@click.option(
    "--density-temperature",
    type=click.FloatRange(min=0.0, min_open=True),
    default=1.0,
    show_default=True,
    help="Post-hoc density calibration: Student-t scale × τ (1 = the paper's predictive).",
)
@click.option(
    "--road-weight",
    type=click.FloatRange(min=0.0, max=1.0, min_open=True),
    default=1.0,
    show_default=True,
    help="Road prior: weight ε of the density off the scene's lanes (1 = off).",
)
@click.option(
    "--nms-radius-m",
    type=click.FloatRange(min=0.0, min_open=True),
    default=DEFAULT_NMS_RADIUS_M,
    show_default=True,
    help="NMS goal sampling: circle radius r (m).",
)
@click.option(
    "--nms-iou",
    type=click.FloatRange(0.0, 1.0, max_open=True),
    default=DEFAULT_NMS_IOU,
    show_default=True,
    help="NMS goal sampling: IoU threshold γ.",
)
@reports_errors
@as_value(_viz_options)
def viz(call: VizCall) -> None:
    """Draw one sample: map, agents, ground truth, goal density, goals and trajectories."""
    import polars as pl

    from gneva_data.dataset import GnevaDataset
    from gneva_model.export.viz import png_path, render_sample
    from gneva_model.training.checkpoint import load_run

    png_path(call.out, call.sample_id)  # a bad extension fails before the model is loaded
    model, config = load_run(call.run)
    whole = GnevaDataset(call.cache)
    rows = whole.index.filter(pl.col("sample_id") == call.sample_id)
    h = horizons(
        rows if rows.height else whole.index,
        config,
        history_option=call.history_steps,
        future_option=call.future_steps,
        cache=call.cache,
    )
    echo_notices(h)
    dataset = GnevaDataset(call.cache, history_steps=h.history_steps, future_steps=h.future_steps)
    render = dataclasses.replace(call.render, future_steps=h.future_steps)
    path = render_sample(model, dataset, call.sample_id, call.out, render)
    click.echo(f"wrote {path}")


COMMANDS: list[click.Command] = [eval_cmd, viz]
