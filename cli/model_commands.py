"""Model commands: ``gneva train`` (a thin shell over :func:`gneva_model.training.train.train`)."""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click
from gneva_cli.errors import reports_errors
from gneva_cli.options import BATCH_SIZE, NO_PROGRESS_BARS, as_value, options, shown, unset

from gneva_data.errors import ConfigError
from gneva_data.progress import Reporter
from gneva_model.config import GOAL_ANCHORS
from gneva_model.heads import DEFAULT_HEAD, HEAD_NAMES, heads_help

if TYPE_CHECKING:
    from gneva_model.config import GnevaConfig, TrainConfig
    from gneva_model.experiments.protocols import ProtocolOptions

CONFIG_SECTIONS = ("model", "train")
#: A config file section that is read and ignored: the meanings ``--print-config`` writes.
DOC_SECTION = "doc"


def read_config_file(path: Path) -> dict[str, dict[str, Any]]:
    """``{"model": {...}, "train": {...}}`` from a JSON file (both sections optional).

    A ``"doc"`` section (the meanings ``gneva train --print-config`` writes) is ignored.

    Raises:
        ConfigError: Unreadable file, invalid JSON, or unknown top-level keys.
    """
    try:
        data = json.loads(path.read_text())
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read config file ({exc.strerror})") from exc
    except json.JSONDecodeError as exc:
        raise ConfigError(
            f"{path}: invalid JSON at line {exc.lineno}, column {exc.colno}: {exc.msg}"
        ) from exc
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a JSON object with 'model' / 'train' sections")
    unknown = sorted(set(data) - {*CONFIG_SECTIONS, DOC_SECTION})
    if unknown:
        raise ConfigError(
            f"{path}: unknown section(s) {unknown} (expected some of {list(CONFIG_SECTIONS)})"
        )
    return {k: data.get(k, {}) for k in CONFIG_SECTIONS}


@dataclass(frozen=True)
class ConfigOverride:
    """A ``gneva train`` option that overrides one config field (not given: the config's value).

    Attributes:
        flag: The option flag, e.g. ``"--workers"``.
        section: The config section it overrides: ``"model"`` (GnevaConfig) or ``"train"``
            (TrainConfig).
        field: The config field, e.g. ``"num_workers"``.
        type: The click type.
        help: The help text, the library default in brackets.
    """

    flag: str
    section: str
    field: str
    type: Any
    help: str

    @property
    def param(self) -> str:
        """The click parameter name (``--trajectory-epochs`` → ``trajectory_epochs``)."""
        return self.flag.removeprefix("--").replace("-", "_")

    def option(self) -> Callable[[Any], Any]:
        """The click option (default ``None``)."""
        return unset(self.flag, self.type, self.help)


#: The ``gneva train`` options that override the config file's ``model`` / ``train`` fields.
CONFIG_OVERRIDES: tuple[ConfigOverride, ...] = (
    ConfigOverride(
        "--epochs", "train", "epochs", click.IntRange(min=0), "Stage-1 (spatial model) epochs [36]."
    ),
    ConfigOverride(
        "--trajectory-epochs",
        "train",
        "trajectory_epochs",
        click.IntRange(min=0),
        "Stage-2 (trajectory network) epochs [= --epochs].",
    ),
    ConfigOverride(
        "--batch-size",
        "train",
        "batch_size",
        click.IntRange(min=1),
        "Samples per step and process [64].",
    ),
    ConfigOverride("--lr", "train", "lr", float, "Peak learning rate [1e-3]."),
    ConfigOverride("--device", "train", "device", click.Choice(["cpu", "cuda"]), "Device [cpu]."),
    ConfigOverride("--seed", "train", "seed", int, "Random seed [0]."),
    ConfigOverride(
        "--workers", "train", "num_workers", click.IntRange(min=0), "DataLoader workers [0]."
    ),
    ConfigOverride(
        "--max-minutes",
        "train",
        "max_minutes",
        click.FloatRange(min=0, min_open=True),
        "Wall-clock budget of the whole training (both stages), minutes: step times are "
        "measured first and both stages' schedules fitted to the budget (epochs are ignored).",
    ),
    ConfigOverride(
        "--spatial-steps",
        "train",
        "spatial_steps",
        click.IntRange(min=1),
        "Equal-steps mode: exactly N stage-1 optimiser steps (the schedule spans them; not "
        "with --max-minutes). Use it for comparisons: machine load changes wall time only.",
    ),
    ConfigOverride(
        "--trajectory-steps",
        "train",
        "trajectory_steps",
        click.IntRange(min=1),
        "Equal-steps mode: exactly N stage-2 (trajectory network) optimiser steps.",
    ),
    ConfigOverride(
        "--head",
        "model",
        "head",
        click.Choice(list(HEAD_NAMES)),
        f"Goal head: {heads_help()} [{DEFAULT_HEAD}].",
    ),
    ConfigOverride(
        "--hidden-size", "model", "hidden_size", click.IntRange(min=2), "Model width F [128]."
    ),
    ConfigOverride(
        "--num-components",
        "model",
        "num_components",
        click.IntRange(min=1),
        "Mixture components C (GNeVA) / goals K regressed (comparator) [6].",
    ),
    ConfigOverride(
        "--kl-weight",
        "model",
        "kl_weight",
        click.FloatRange(min=0),
        "GNeVA density option: weight λ of the Normal-Wishart KL in the ELBO [0.1; the paper: 1].",
    ),
    ConfigOverride(
        "--assignment",
        "model",
        "assignment",
        click.Choice(["elbo", "nearest"]),
        "GNeVA density option: q(z) in training, elbo (the paper) or nearest (one-hot on the "
        "closest component mean) [elbo].",
    ),
    ConfigOverride(
        "--goal-means",
        "model",
        "goal_means",
        click.Choice(["context", "lanes"]),
        "GNeVA density option: component means from the context (the paper) or anchored on "
        "lane points of the map crop plus an offset [context].",
    ),
    ConfigOverride(
        "--goal-anchor",
        "model",
        "goal_anchor",
        click.Choice(list(GOAL_ANCHORS)),
        "Both heads: goals measured from the target's position (the paper), from its "
        "constant-velocity goal, or from that goal with the observed change of speed carried "
        "on [velocity].",
    ),
)
_OVERRIDES = {o.param: o for o in CONFIG_OVERRIDES}


def _override_options(*params: str) -> list[Callable[[Any], Any]]:
    """The click options of the named :data:`CONFIG_OVERRIDES` entries, in that order."""
    return [_OVERRIDES[p].option() for p in params]


def apply_overrides(
    sections: dict[str, dict[str, Any]], given: dict[str, Any]
) -> dict[str, dict[str, Any]]:
    """The config file's sections with the options that were given (not ``None``) on top.

    Args:
        sections: ``{"model": {...}, "train": {...}}`` (:func:`read_config_file`).
        given: Click parameter name → value of the :data:`CONFIG_OVERRIDES` options.
    """
    out = {name: {**values} for name, values in sections.items()}
    for param, value in given.items():
        o = _OVERRIDES[param]
        if value is not None:
            out[o.section][o.field] = value
    return out


def _print_config(ctx: click.Context, _param: click.Parameter, value: bool) -> None:
    """``--print-config``: the full default config (values and meanings) as JSON; exit."""
    if not value or ctx.resilient_parsing:
        return
    from gneva_model.config_doc import default_config

    click.echo(json.dumps(default_config(), indent=2, ensure_ascii=False))
    ctx.exit()


#: The options of ``gneva train``, in ``--help`` order (parsed by :func:`_train_options`).
_TRAIN_OPTIONS = options(
    click.option(
        "--print-config",
        is_flag=True,
        is_eager=True,
        expose_value=False,
        callback=_print_config,
        help='Print the full default config (every "model" / "train" key with its default, '
        'and its meaning under "doc") as JSON, a valid --config file, and exit.',
    ),
    click.option(
        "--cache",
        type=click.Path(path_type=Path, file_okay=False),
        required=True,
        help="Cache folder (from gneva prep).",
    ),
    shown("--split", default="train", help="Training split: train/val/test or a named split."),
    click.option(
        "--val-split", default=None, help="Split evaluated (loss) at the end of every epoch."
    ),
    click.option(
        "--out",
        type=click.Path(path_type=Path, dir_okay=True, file_okay=False),
        required=True,
        help="Run directory to create (or continue with --resume).",
    ),
    unset(
        "--config",
        click.Path(path_type=Path, dir_okay=False),
        'JSON file with "model" and "train" sections (GnevaConfig / TrainConfig fields).',
        "config_file",
    ),
    *_override_options(
        "epochs", "trajectory_epochs", "batch_size", "lr", "device", "seed", "workers"
    ),
    click.option(
        "--resume",
        is_flag=True,
        help="Continue the run in --out from its last checkpoint (its config.json wins).",
    ),
    unset(
        "--max-steps", click.IntRange(min=0), "Stop after N optimiser steps in total (resumable)."
    ),
    *_override_options(
        "max_minutes",
        "spatial_steps",
        "trajectory_steps",
        "head",
        "hidden_size",
        "num_components",
        "kl_weight",
        "assignment",
        "goal_means",
        "goal_anchor",
    ),
    click.option(
        "--allow-eval-rows",
        is_flag=True,
        help="Train even if the selection contains val / test rows (refused by default).",
    ),
    NO_PROGRESS_BARS,
)


@dataclass(frozen=True)
class TrainCall:
    """One ``gneva train`` call, parsed: the data, the run, the two configs, the controls."""

    cache: Path
    split: str
    val_split: str | None
    out: Path
    model_config: GnevaConfig
    train_config: TrainConfig
    resume: bool
    max_steps: int | None
    allow_eval_rows: bool
    progress: Reporter


def _train_options(params: dict[str, Any]) -> TrainCall:
    """The :class:`TrainCall` of ``gneva train``'s click parameters (config file + overrides).

    Raises:
        ConfigError: An unreadable or bad config file, a bad option value.
    """
    from gneva_model.config import GnevaConfig, TrainConfig

    p = dict(params)
    named = {n: p.pop(n) for n in ("cache", "split", "val_split", "out", "config_file")}
    named.update({n: p.pop(n) for n in ("resume", "max_steps", "allow_eval_rows", "progress")})
    config_file = named["config_file"]
    sections = apply_overrides(
        read_config_file(config_file) if config_file else {"model": {}, "train": {}}, p
    )
    return TrainCall(
        cache=named["cache"],
        split=named["split"],
        val_split=named["val_split"],
        out=named["out"],
        model_config=GnevaConfig.from_dict(sections["model"]),
        train_config=TrainConfig.from_dict(sections["train"]),
        resume=named["resume"],
        max_steps=named["max_steps"],
        allow_eval_rows=named["allow_eval_rows"],
        progress=named["progress"],
    )


@click.command("train")
@_TRAIN_OPTIONS
@reports_errors
@as_value(_train_options)
def train_cmd(call: TrainCall) -> None:
    """Train GNeVA (stage 1: spatial goal model; stage 2: trajectory network) on a cache split.

    Under torchrun (e.g. ``torchrun --standalone --nproc_per_node=2 -m gneva_cli.main train
    ...``) the processes train together with DistributedDataParallel; rank 0 writes the run.
    """
    from gneva_model.training.train import TrainOptions, dist_from_env, train

    cache, out, resume, train_config = call.cache, call.out, call.resume, call.train_config
    if not cache.is_dir():
        raise ConfigError(f"{cache}: cache folder not found")
    if resume and not (out / "config.json").is_file():
        raise ConfigError(
            f"--resume: {out} holds no run to resume (no config.json); drop --resume to start "
            "a new run there"
        )
    if not resume and train_config.trains_nothing:
        raise click.BadParameter(
            "0 trains nothing (the trajectory network takes --epochs too); set "
            "--trajectory-epochs N (or --trajectory-steps N) to train only the trajectory "
            "network",
            param_hint="--epochs",
        )
    options = TrainOptions(
        model_config=call.model_config,
        train_config=train_config,
        resume=resume,
        progress=call.progress,
        max_steps=call.max_steps,
    )
    run = train(
        cache,
        out,
        options,
        split=call.split,
        val_split=call.val_split,
        allow_eval_rows=call.allow_eval_rows,
    )
    if dist_from_env().is_main and not call.progress.quiet:
        click.echo(f"run: {run}")


#: The options of ``gneva protocol``, in ``--help`` order (parsed by :func:`_protocol_options`).
_PROTOCOL_OPTIONS = options(
    click.argument("name", type=click.Choice(["in-distribution", "cross-scenario", "lolo"])),
    click.option(
        "--cache",
        type=click.Path(path_type=Path, file_okay=False),
        required=True,
        help="Cache with train and val rows (e.g. the official INTERACTION validation recordings).",
    ),
    click.option(
        "--out",
        type=click.Path(path_type=Path, file_okay=False),
        required=True,
        help="Output folder: runs/, results.md, results.json (finished runs in it are reused).",
    ),
    shown(
        "--heads",
        default=",".join(HEAD_NAMES),
        help="Comma-separated goal heads to train per training set.",
    ),
    shown(
        "--max-minutes",
        default=12.0,
        help="Wall-clock budget of every training run (ignored with --steps).",
        type=click.FloatRange(min=0, min_open=True),
    ),
    unset(
        "--steps",
        str,
        "Equal-steps mode: S1,S2 optimiser steps of stage 1 and stage 2 for every run "
        "(machine load then changes wall time, not the result).",
    ),
    shown("--hidden-size", default=64, type=click.IntRange(min=2)),
    click.option(
        "--kl-weight",
        type=click.FloatRange(min=0),
        default=None,
        help="GNeVA runs: weight λ of the Normal-Wishart KL (gneva train --kl-weight) "
        "[default: the model's default].",
    ),
    click.option(
        "--assignment",
        type=click.Choice(["elbo", "nearest"]),
        default=None,
        help="GNeVA runs: q(z) in training (gneva train --assignment) [default: the model's].",
    ),
    click.option(
        "--goal-means",
        type=click.Choice(["context", "lanes"]),
        default=None,
        help="GNeVA runs: where the component means come from (gneva train --goal-means) "
        "[default: the model's].",
    ),
    click.option(
        "--goal-anchor",
        type=click.Choice(list(GOAL_ANCHORS)),
        default=None,
        help="Every head: goals measured from the target's position, its constant-velocity "
        "goal or its constant-acceleration goal (gneva train --goal-anchor) [default: the "
        "model's].",
    ),
    BATCH_SIZE,
    shown("--seeds", default="0", help="Comma-separated training seeds (one run per seed)."),
    shown(
        "--tuning-fraction",
        default=0.15,
        type=click.FloatRange(min=0, max=1, max_open=True),
        help="Share of each training set's recordings carved out as its tuning split (never "
        "trained on, never scored; inference settings are chosen there).",
    ),
    click.option("--train-only", is_flag=True, help="Train (or reuse) the runs, do not evaluate."),
    click.option(
        "--density/--no-density",
        default=True,
        show_default=True,
        help="Score the density columns too (about twice the evaluation time).",
    ),
    click.option(
        "--road-prior/--no-road-prior",
        default=True,
        show_default=True,
        help="Tune GNeVA's road prior ε per run on its tuning split (off: ε = 1, the model's "
        "own density).",
    ),
    click.option(
        "--rescore",
        is_flag=True,
        help="Recompute the cached per-scene scores in OUT/evals (e.g. after new metrics).",
    ),
    shown(
        "--parallel",
        default=2,
        help="Training runs at once (one CPU thread each).",
        type=click.IntRange(min=1),
    ),
    unset(
        "--nms-radius-m",
        float,
        "Fix GNeVA's NMS radius (m) for every run [default: chosen per run on its tuning split].",
    ),
    unset(
        "--nms-iou",
        float,
        "Fix GNeVA's NMS IoU threshold γ [default: chosen per run on its tuning split].",
    ),
    click.option("--only", default=None, help="Comma-separated training-set names to run."),
    NO_PROGRESS_BARS,
)


def _int_list(value: str) -> list[int]:
    try:
        return [int(x) for x in value.split(",") if x.strip()]
    except ValueError as exc:
        raise click.BadParameter(f"expected integers: {exc}") from None


@dataclass(frozen=True)
class ProtocolCall:
    """One ``gneva protocol`` call, parsed: which protocol, on what, how, and its progress."""

    name: str
    cache: Path
    out: Path
    options: ProtocolOptions
    progress: Reporter


def _protocol_options(params: dict[str, Any]) -> ProtocolCall:
    """The :class:`ProtocolCall` of ``gneva protocol``'s click parameters."""
    from gneva_model.config import GnevaConfig, fixed_sampling
    from gneva_model.experiments.protocols import ProtocolOptions, TrainingSettings

    p = params
    heads = [h.strip() for h in p["heads"].split(",") if h.strip()]
    bad = sorted(set(heads) - set(HEAD_NAMES))
    if bad or not heads:
        raise click.BadParameter(f"unknown head(s) {bad or p['heads']!r}", param_hint="--heads")
    seeds = _int_list(p["seeds"])
    steps = None if p["steps"] is None else _int_list(p["steps"])
    if not seeds:
        raise click.BadParameter("no seed given", param_hint="--seeds")
    if steps is not None and (len(steps) != 2 or min(steps) < 1):
        raise click.BadParameter(
            f"expected S1,S2 (two positive integers), found {p['steps']!r}", param_hint="--steps"
        )
    training = TrainingSettings(
        hidden_size=p["hidden_size"],
        batch_size=p["batch_size"],
        max_minutes=p["max_minutes"] if steps is None else None,
        spatial_steps=None if steps is None else steps[0],
        trajectory_steps=None if steps is None else steps[1],
        kl_weight=GnevaConfig.kl_weight if p["kl_weight"] is None else p["kl_weight"],
        assignment=GnevaConfig.assignment if p["assignment"] is None else p["assignment"],
        goal_means=GnevaConfig.goal_means if p["goal_means"] is None else p["goal_means"],
        goal_anchor=GnevaConfig.goal_anchor if p["goal_anchor"] is None else p["goal_anchor"],
    )
    progress: Reporter = p["progress"]
    options = ProtocolOptions(
        heads=heads,
        seeds=seeds,
        training=training,
        parallel=p["parallel"],
        sampling=fixed_sampling(p["nms_radius_m"], p["nms_iou"]),
        only=None if p["only"] is None else [o.strip() for o in p["only"].split(",")],
        tuning_fraction=p["tuning_fraction"],
        train_only=p["train_only"],
        rescore=p["rescore"],
        density=p["density"],
        road_prior=p["road_prior"],
        status_interval_s=max(progress.interval_s, 1.0) * 6,
    )
    return ProtocolCall(p["name"], p["cache"], p["out"], options, progress)


@click.command("protocol")
@_PROTOCOL_OPTIONS
@reports_errors
@as_value(_protocol_options)
def protocol_cmd(call: ProtocolCall) -> None:
    """Run one of the paper's protocols (train every run, evaluate, write results.md).

    NAME: in-distribution (train rows → val rows), cross-scenario (paper Table 3: each label's
    train rows → every label's val rows) or lolo (leave one location out).
    """
    from gneva_model.experiments.protocols import run_protocol

    run_protocol(call.name, call.cache, call.out, call.options, log=call.progress.line)
    if call.options.train_only or call.progress.quiet:
        return
    click.echo(f"results: {call.out / 'results.md'}")


@click.command("protocol-curves")
@click.argument("results", nargs=-1, required=True, type=click.Path(path_type=Path, exists=True))
@click.option(
    "--out", type=click.Path(path_type=Path, dir_okay=False), required=True, help="PNG to write."
)
@reports_errors
def protocol_curves_cmd(results: tuple[Path, ...], out: Path) -> None:
    """Learning curves (minFDE6, MR6_interaction vs steps) from protocol outputs.

    RESULTS: output folders (or results.json files) of the same protocol run with different
    ``--steps`` budgets.
    """
    from gneva_model.experiments.protocol_plots import plot_learning_curves, read_results

    path = plot_learning_curves([read_results(r) for r in results], out)
    click.echo(f"wrote {path}")


COMMANDS: list[click.Command] = [train_cmd, protocol_cmd, protocol_curves_cmd]
