"""Two-stage GNeVA training (paper schedule), checkpoints, resume and DDP.

Stage 1 trains the spatial model (encoders, attention, Normal-Wishart heads, z-proxy, prior)
with :func:`gneva_model.nn.distributions.spatial_loss`; stage 2 freezes it and trains only the
trajectory network with a Huber loss against the ground-truth future, given the ground-truth
goal (the last valid future point). Each stage has its own AdamW optimiser and warm-up + cosine
schedule (:mod:`gneva_model.training.schedule`).

Determinism: with a fixed seed, ``num_workers=0`` and the CPU, a run is bit-for-bit
reproducible, and a run stopped by ``max_steps`` and resumed ends with the same weights as an
uninterrupted one (the shuffle order of every epoch is a function of (seed, stage, epoch), and
the model / optimiser / scheduler / RNG states are restored).

Multi-process: when started by ``torchrun`` (``RANK``, ``WORLD_SIZE``, ``LOCAL_RANK`` set) the
process group is initialised (gloo on CPU, nccl on CUDA), the trained module is wrapped in
:class:`~torch.nn.parallel.DistributedDataParallel`, every process reads its own
:class:`~torch.utils.data.DistributedSampler` share, and only rank 0 writes files.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
import math
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import polars as pl
import torch
import torch.distributed as dist
from torch import Tensor, nn
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import DataLoader, DistributedSampler
from tqdm import tqdm

from gneva_data._io import write_text_atomic
from gneva_data.batch import BatchLike, batch_to
from gneva_data.errors import ConfigError, GnevaError
from gneva_data.progress import ProgressMode, Reporter, as_reporter
from gneva_data.sample import Sample
from gneva_model.config import GnevaConfig, TrainConfig
from gneva_model.nn.model import GNeVA, GoalRegressor, SpatialLossFn, build_model
from gneva_model.training.checkpoint import (
    CHECKPOINT_FORMAT,
    CONFIG_NAME,
    FINAL,
    METRICS_NAME,
    SPATIAL_LAST,
    TRAJECTORY_LAST,
    checkpoint_path,
    load_checkpoint,
    read_run_config,
    rng_state,
    save_checkpoint,
    set_rng_state,
    write_json_atomic,
)
from gneva_model.training.distributed import DistInfo as DistInfo  # re-exported
from gneva_model.training.distributed import _main_flag, broadcast_from_main, resolve_device
from gneva_model.training.distributed import dist_from_env as dist_from_env  # re-exported
from gneva_model.training.losses import _default_spatial_loss as _default_spatial_loss
from gneva_model.training.losses import decay_param_groups as decay_param_groups
from gneva_model.training.losses import goal_from_future as goal_from_future
from gneva_model.training.losses import spatial_objective as spatial_objective
from gneva_model.training.losses import trajectory_loss as trajectory_loss
from gneva_model.training.schedule import Horizon, build_scheduler, effective_warmup_steps
from gneva_model.training.selection import EVAL_SPLIT_VALUES as EVAL_SPLIT_VALUES
from gneva_model.training.selection import RUN_FILE_NAMES as RUN_FILE_NAMES
from gneva_model.training.selection import SELECTION_NAME as SELECTION_NAME
from gneva_model.training.selection import check_new_run_dir as check_new_run_dir
from gneva_model.training.selection import read_selection as read_selection
from gneva_model.training.selection import write_selection as write_selection
from gneva_model.training.tensorboard import TensorBoardScalars  # no-op without the extra
from gneva_model.training.train_log import TrainLog


class MapDataset(Protocol):
    """What the training loop needs of a dataset: ``len`` and integer indexing."""

    def __len__(self) -> int: ...

    def __getitem__(self, i: int) -> Sample: ...


STAGE_SPATIAL = "spatial"
STAGE_TRAJECTORY = "trajectory"
#: Added to the seed of stage-2 shuffles so both stages do not see the same order.
_STAGE_SEED_OFFSET = {STAGE_SPATIAL: 0, STAGE_TRAJECTORY: 1_000_003}


# --------------------------------------------------------------------------- public entry
@dataclass(frozen=True)
class TrainOptions:
    """How a run trains: what :func:`train` and :func:`fit` share (one options value).

    Attributes:
        model_config: Network sizes (None: the defaults; ignored on resume: the run's
            config.json wins).
        train_config: Schedule (None: the defaults; ignored on resume).
        resume: Continue from the run's latest checkpoint.
        progress: How progress is shown (rank 0 only): a
            :class:`~gneva_data.progress.Reporter` (bars, plain lines: the plan, a line per
            interval, each epoch, a summary; or quiet), True (bars on a terminal, lines
            otherwise) or False (quiet); :mod:`gneva_model.training.train_log`.
        max_steps: Stop after this many optimiser steps in total (both stages), writing a
            resumable checkpoint; the schedule still spans the configured epochs.
    """

    model_config: GnevaConfig | None = None
    train_config: TrainConfig | None = None
    resume: bool = False
    progress: bool | Reporter = True
    max_steps: int | None = None


def train(
    cache: Path,
    out: Path,
    options: TrainOptions = TrainOptions(),
    *,
    split: str = "train",
    val_split: str | None = None,
    allow_eval_rows: bool = False,
) -> Path:
    """Train GNeVA on a cache split and return the run directory.

    Args:
        cache: Cache root written by ``gneva prep``.
        out: Run directory to create (or to continue with ``resume``).
        options: Configs, resume, progress, step limit (:class:`TrainOptions`).
        split: Split name of the training samples (``train`` or a ``gneva split`` name).
        val_split: Optional split evaluated at the end of every epoch (logged only).
        allow_eval_rows: Train even if the selection holds ``val`` / ``test`` rows (refused
            by default: a run trained on them cannot be judged on them). The selection's
            sample ids are written to ``RUN/train_selection.parquet`` (and their count and
            sha256 to config.json), so that ``gneva eval`` warns when it scores samples the run
            was trained on.

    Raises:
        ConfigError: Bad configuration, existing run without ``resume``, empty split, or
            evaluation rows in the training selection without ``allow_eval_rows``.
    """
    from gneva_data.dataset import GnevaDataset

    mc = options.model_config or GnevaConfig()
    # a run to continue; resume=True on a folder without one starts (and is checked) afresh
    resuming = options.resume and (Path(out) / CONFIG_NAME).is_file()
    if resuming:
        mc = GnevaConfig.from_dict(read_run_config(Path(out))["model"])
    else:
        check_new_run_dir(Path(out))
    data_kwargs: dict[str, Any] = {
        "history_steps": mc.history_steps,
        "max_polyline_points": mc.max_polyline_points,
    }
    dataset = GnevaDataset(cache, split=split, **data_kwargs)
    with_future = dataset.index.filter(pl.col("future_steps") > 0)
    if with_future.height:
        data_t = int(with_future["future_steps"].min())  # type: ignore[arg-type]
        if not resuming and data_t != mc.future_steps:
            # T comes from the data (INTERACTION / Argoverse 1: 30, Argoverse 2: 60)
            mc = dataclasses.replace(mc, future_steps=data_t)
            options = dataclasses.replace(options, model_config=mc)
        if int(with_future["future_steps"].max()) > mc.future_steps:  # type: ignore[arg-type]
            data_kwargs["future_steps"] = mc.future_steps  # one T per batch: cut the longer
            dataset = GnevaDataset(cache, split=split, **data_kwargs)
    eval_rows = {name: int((dataset.index["split"] == name).sum()) for name in EVAL_SPLIT_VALUES}
    if any(eval_rows.values()) and not allow_eval_rows and not resuming:
        found = ", ".join(f"{n} {name} rows" for name, n in eval_rows.items() if n)
        raise ConfigError(
            f"training split {split!r} of {cache} contains evaluation samples ({found}); "
            "train on train rows only, or pass --allow-eval-rows (allow_eval_rows=True) to "
            "train on them anyway"
        )
    val_dataset = GnevaDataset(cache, split=val_split, **data_kwargs) if val_split else None
    ids = np.sort(dataset.index["sample_id"].to_numpy().astype(str))
    selection = {
        "num_samples": int(ids.size),
        "sha256": hashlib.sha256("\n".join(ids.tolist()).encode()).hexdigest(),
        "file": SELECTION_NAME,
        "eval_rows": eval_rows,
    }
    if dist_from_env().is_main and not (Path(out) / CONFIG_NAME).is_file():
        write_selection(Path(out), ids)
    return fit(
        dataset,
        out,
        options,
        collate_fn=dataset.collate_fn,
        val_dataset=val_dataset,
        data_info={
            "cache": str(cache),
            "split": split,
            "val_split": val_split,
            "selection": selection,
        },
    )


def fit(
    dataset: MapDataset,
    out: Path,
    options: TrainOptions = TrainOptions(),
    *,
    collate_fn: Callable[[list[Sample]], BatchLike],
    val_dataset: MapDataset | None = None,
    data_info: dict[str, Any] | None = None,
    spatial_loss_fn: SpatialLossFn | None = None,
) -> Path:
    """The training loop of :func:`train` on any map-style dataset and collate function.

    Args:
        dataset: Training samples (``len`` and integer indexing; items go to ``collate_fn``).
        out: Run directory.
        options: Configs, resume, progress, step limit, as in :func:`train`
            (:class:`TrainOptions`).
        collate_fn: Samples → batch (:mod:`gneva_data.batch` layout).
        val_dataset: Optional validation samples.
        data_info: Stored under ``"data"`` in config.json.
        spatial_loss_fn: Stage-1 loss (default :func:`gneva_model.nn.distributions.spatial_loss`).
    """
    out = Path(out)
    info = dist_from_env()
    own_group = False
    if info.enabled and not dist.is_initialized():
        tc = options.train_config or TrainConfig()
        backend = "nccl" if tc.device == "cuda" and torch.cuda.is_available() else "gloo"
        dist.init_process_group(backend=backend, rank=info.rank, world_size=info.world_size)
        own_group = True
    det_before = torch.are_deterministic_algorithms_enabled()
    try:
        request = _FitRequest(
            info=info,
            collate_fn=collate_fn,
            val_dataset=val_dataset,
            data_info=data_info or {},
            model_config=options.model_config or GnevaConfig(),
            train_config=options.train_config or TrainConfig(),
            resume=options.resume,
            progress=options.progress,
            max_steps=options.max_steps,
            loss_fn=spatial_loss_fn,
        )
        return _fit(dataset, out, request)
    finally:
        torch.use_deterministic_algorithms(det_before)
        if own_group:
            dist.destroy_process_group()


# --------------------------------------------------------------------------- internals
class _Logger:
    """Appends JSON lines to RUN/metrics.jsonl (rank 0 only) and shows them (``echo``)."""

    def __init__(
        self, path: Path, enabled: bool, echo: Callable[[dict[str, Any]], None] | None = None
    ) -> None:
        self.path = path
        self.enabled = enabled
        self.start = time.monotonic()
        self.tensorboard = TensorBoardScalars(path.parent, enabled)
        self.echo = echo

    def log(self, record: dict[str, Any]) -> None:
        if not self.enabled:
            return
        record = {**record, "time_s": round(time.monotonic() - self.start, 3)}
        with self.path.open("a") as fh:
            fh.write(json.dumps(record) + "\n")
        self.tensorboard.log(record)
        if self.echo is not None:
            self.echo(record)

    def show(self, record: dict[str, Any]) -> None:
        """Show a record without writing it to metrics.jsonl (the stage plan)."""
        if self.enabled and self.echo is not None:
            self.echo({**record, "time_s": round(time.monotonic() - self.start, 3)})


def _trim_metrics(path: Path, global_step: int) -> None:
    """Keep the records of ``metrics.jsonl`` up to ``global_step`` (a resume redoes the rest).

    Records without a ``global_step`` (the budget plan) and torn last lines are handled too:
    the first are kept, the second dropped, so every step appears once after a resume.
    """
    if not path.is_file():
        return
    kept = []
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            record = json.loads(line)
        except ValueError:
            continue
        if not isinstance(record, dict) or int(record.get("global_step", 0)) <= global_step:
            kept.append(line)
    write_text_atomic("".join(f"{line}\n" for line in kept), path)


@dataclass
class _Context:
    model: GNeVA | GoalRegressor
    dataset: MapDataset
    val_dataset: MapDataset | None
    collate_fn: Callable[[list[Sample]], BatchLike]
    tc: TrainConfig
    info: DistInfo
    device: torch.device
    out: Path
    logger: _Logger
    progress: Reporter
    max_steps: int | None
    loss_fn: SpatialLossFn
    base_state: dict[str, Any]
    global_step: int = 0
    #: How the stage lengths were set: ``budget`` (max_minutes), ``steps`` or ``epochs``.
    mode: str = "epochs"
    #: stage → what it ran (:data:`SCHEDULE_NAME` entries; rank 0 measures, every rank has it)
    schedule: dict[str, dict[str, Any]] = dataclasses.field(default_factory=dict)

    @property
    def steps_per_epoch(self) -> int:
        per_rank = math.ceil(len(self.dataset) / self.info.world_size)
        return math.ceil(per_rank / self.tc.batch_size)


@dataclass(frozen=True)
class _FitRequest:
    """What :func:`fit` hands its loop (the arguments of :func:`fit`, defaults filled in)."""

    info: DistInfo
    collate_fn: Callable[[list[Sample]], BatchLike]
    val_dataset: MapDataset | None
    data_info: dict[str, Any]
    model_config: GnevaConfig
    train_config: TrainConfig
    resume: bool
    progress: bool | Reporter
    max_steps: int | None
    loss_fn: SpatialLossFn | None


def _configs(out: Path, req: _FitRequest) -> tuple[_FitRequest, bool]:
    """The request with the stored configs of a run to resume; whether it resumes.

    Raises:
        ConfigError: A run folder without ``resume``, a bad config, nothing to train.
    """
    config_file = out / CONFIG_NAME
    resuming = req.resume and config_file.is_file()
    if resuming:
        stored = read_run_config(out)
        req = dataclasses.replace(
            req,
            model_config=GnevaConfig.from_dict(stored["model"]),
            train_config=TrainConfig.from_dict(stored.get("train", {})),
            data_info=stored.get("data", req.data_info),
        )
    elif config_file.is_file():
        raise ConfigError(f"{out}: run directory already exists (use --resume or a new --out)")
    else:
        check_new_run_dir(out)
    if req.info.enabled:  # every rank has looked at the run dir before rank 0 writes into it
        dist.barrier()
    req.model_config.validate()
    tc = req.train_config.validate()
    if tc.trains_nothing and not resuming:
        raise ConfigError(
            "train config: nothing to train (epochs=0 and trajectory_epochs=0, no "
            "spatial_steps / trajectory_steps / max_minutes): set epochs, trajectory_epochs, "
            "the steps or max_minutes"
        )
    return dataclasses.replace(req, train_config=tc), resuming


def _context(dataset: MapDataset, out: Path, req: _FitRequest, resuming: bool) -> _Context:
    """Build the model (seeded) and the loop's context; write config.json of a new run."""
    info, tc, model_config = req.info, req.train_config, req.model_config
    device = resolve_device(tc.device, info)
    if len(dataset) == 0:
        raise ConfigError(f"training split {req.data_info.get('split')!r} has no samples")
    if device.type == "cpu":
        torch.use_deterministic_algorithms(True, warn_only=True)
    torch.manual_seed(tc.seed)
    if model_config.history_steps is None:
        first = req.collate_fn([dataset[0]])
        model_config = GnevaConfig.from_dict(
            {**model_config.to_dict(), "history_steps": int(first["agent_xy"].shape[2])}
        )
    model = build_model(model_config).to(device)
    reporter = as_reporter(req.progress) if info.is_main else Reporter(ProgressMode.QUIET)
    config = {
        "model": model_config.to_dict(),
        "train": tc.to_dict(),
        "data": {**req.data_info, "history_steps": model_config.history_steps},
    }
    if info.is_main:
        out.mkdir(parents=True, exist_ok=True)
        if not resuming:
            write_json_atomic(config, out / CONFIG_NAME)
    return _Context(
        model=model,
        dataset=dataset,
        val_dataset=req.val_dataset,
        collate_fn=req.collate_fn,
        tc=tc,
        info=info,
        device=device,
        out=out,
        logger=_Logger(out / METRICS_NAME, info.is_main, TrainLog(reporter, out)),
        progress=reporter,
        max_steps=req.max_steps,
        loss_fn=req.loss_fn or _default_spatial_loss(model),
        base_state={"format": CHECKPOINT_FORMAT, "config_json": json.dumps(config)},
    )


def _resume_states(ctx: _Context) -> tuple[dict[str, Any] | None, dict[str, Any] | None]:
    """(stage-1 state, stage-2 state) to continue from: the latest checkpoint of the run."""
    out, info = ctx.out, ctx.info
    spatial_state: dict[str, Any] | None = None
    traj_state: dict[str, Any] | None = None
    tpath, spath = checkpoint_path(out, TRAJECTORY_LAST), checkpoint_path(out, SPATIAL_LAST)
    if tpath.is_file():
        traj_state = load_checkpoint(tpath, map_location=ctx.device)
    elif spath.is_file():
        spatial_state = load_checkpoint(spath, map_location=ctx.device)
    if info.is_main:  # what was logged after the checkpoint is logged again: drop it
        state = traj_state or spatial_state
        _trim_metrics(out / METRICS_NAME, int(state["global_step"]) if state else 0)
    return spatial_state, traj_state


def _budget(ctx: _Context, resuming: bool, t_start: float) -> BudgetPlan | None:
    """The ``max_minutes`` plan: read back on resume, else probed and planned (rank 0)."""
    if ctx.tc.max_minutes is None:
        return None
    budget_file = ctx.out / BUDGET_NAME
    if resuming and budget_file.is_file():
        return BudgetPlan.from_json(json.loads(budget_file.read_text()))
    plan = plan_budget(ctx, t_start).to_json() if ctx.info.is_main else None
    budget = BudgetPlan.from_json(broadcast_from_main(ctx.info, plan))  # type: ignore[arg-type]
    ctx.logger.log({"event": "budget", **budget.to_json()})
    if ctx.info.is_main:
        write_json_atomic(budget.to_json(), budget_file)
    return budget


def _stage2_plan(
    ctx: _Context, budget: BudgetPlan | None, refit: bool, t_start: float
) -> tuple[int | None, float | None]:
    """(stage-2 steps, deadline): the schedule's, or the budget's re-fitted to the time left."""
    if budget is None:
        return ctx.tc.trajectory_steps, None
    if not refit:
        return budget.trajectory_steps, None
    # re-fit stage 2 to the time actually left, at the speed stage 1 really ran
    # (rank 0's clock and measurements; every rank gets the same steps)
    left = t_start + budget.trajectory_deadline_s - time.monotonic()
    fitted = refit_trajectory_steps(budget, ctx.schedule.get(STAGE_SPATIAL, {}), left, ctx)
    traj_steps = int(broadcast_from_main(ctx.info, fitted["trajectory_steps"]))
    budget = dataclasses.replace(budget, trajectory_steps=traj_steps)
    ctx.logger.log({"event": "budget_stage2", **fitted, "trajectory_steps": traj_steps})
    if ctx.info.is_main:
        write_json_atomic(budget.to_json(), ctx.out / BUDGET_NAME)
    return traj_steps, t_start + budget.trajectory_deadline_s


def _finish(ctx: _Context, done: bool) -> None:
    """Write the final checkpoint (rank 0) and check that every rank ran the same steps."""
    info = ctx.info
    if done and info.is_main:
        save_checkpoint(
            checkpoint_path(ctx.out, FINAL),
            {**ctx.base_state, "model": ctx.model.state_dict(), "global_step": ctx.global_step},
        )
        ctx.logger.log({"event": "finished", "global_step": ctx.global_step})
    if info.enabled:
        # every stop was rank 0's decision: the ranks must have run the same steps
        steps: list[int] = [0] * info.world_size
        dist.all_gather_object(steps, ctx.global_step)
        if len(set(steps)) > 1:
            raise GnevaError(f"ranks ended at different steps {steps} (a bug in gneva)")
        if info.is_main:
            ctx.logger.log({"event": "ranks_agree", "global_step": ctx.global_step, "ranks": steps})
        dist.barrier()


def _fit(dataset: MapDataset, out: Path, req: _FitRequest) -> Path:
    t_start = time.monotonic()
    if req.max_steps is not None and req.max_steps < 0:
        raise ConfigError(f"max_steps must be >= 0, found {req.max_steps}")
    req, resuming = _configs(out, req)
    ctx = _context(dataset, out, req, resuming)
    tc = ctx.tc
    spatial_state: dict[str, Any] | None = None
    traj_state: dict[str, Any] | None = None
    if resuming:
        if checkpoint_path(out, FINAL).is_file():
            return out
        spatial_state, traj_state = _resume_states(ctx)
    budget = _budget(ctx, resuming, t_start)
    resumed_plan = resuming and budget is not None
    ctx.schedule = _read_schedule(out) if resuming else {}
    ctx.mode = "budget" if budget is not None else "steps" if tc.spatial_steps else "epochs"
    if traj_state is None:
        done = _run_stage(
            ctx,
            STAGE_SPATIAL,
            tc.epochs,
            spatial_state,
            total_steps=tc.spatial_steps if budget is None else budget.spatial_steps,
            deadline=None
            if budget is None or resumed_plan
            else t_start + budget.spatial_deadline_s,
        )
        if not done:
            return out
    else:
        ctx.global_step = int(traj_state["global_step"])
    refit = not resumed_plan and traj_state is None
    traj_steps, traj_deadline = _stage2_plan(ctx, budget, refit, t_start)
    done = _run_stage(
        ctx, STAGE_TRAJECTORY, tc.stage2_epochs, traj_state, traj_steps, traj_deadline
    )
    _finish(ctx, done)
    return out


#: The run file that records a ``max_minutes`` plan (JSON, :class:`BudgetPlan`).
BUDGET_NAME = "budget.json"
#: Seconds kept free at the end of a budget run (final checkpoint, files).
BUDGET_RESERVE_S = 2.0
#: Steps are planned for this share of a stage's time (step times vary by a few per cent
#: between the probe and the run; the stage deadline is the hard limit).
BUDGET_SAFETY = 0.95
#: Budget runs re-fit a stage's remaining steps to the time left every this many steps.
REFIT_EVERY = 25


@dataclass(frozen=True)
class BudgetPlan:
    """How a ``--max-minutes`` run spends its wall-clock budget (docs/design.md "Training").

    The step times are measured first (:func:`probe_step_seconds`: one warm-up and three
    timed steps of each stage on random training batches, data loading included, on a copy of
    the model); the time left after the probe and a reserve (the estimated epoch-end
    validation passes and the final checkpoint) is split ``1 − trajectory_share`` :
    ``trajectory_share`` between stage 1 and stage 2, and each stage's warm-up + cosine
    schedule spans the steps that fit its share. Stage 2 is re-fitted to the time really left
    when it starts. Each stage also stops at its deadline (seconds from the start of training),
    a safeguard for a machine that slows down after the probe.

    Attributes:
        minutes: The budget.
        spatial_step_s, trajectory_step_s: Measured seconds per optimiser step.
        eval_batch_s: Measured seconds per no-grad validation batch (0 without a val split).
        probe_s: Seconds spent on setup and measuring.
        spatial_steps, trajectory_steps: Planned steps of each stage.
        spatial_deadline_s, trajectory_deadline_s: Stage deadlines from the start.
        trajectory_share: Share of the usable time given to stage 2.
    """

    minutes: float
    spatial_step_s: float
    trajectory_step_s: float
    eval_batch_s: float
    probe_s: float
    spatial_steps: int
    trajectory_steps: int
    spatial_deadline_s: float
    trajectory_deadline_s: float
    trajectory_share: float

    def to_json(self) -> dict[str, Any]:
        """Plain dict (rounded floats)."""
        return {
            k: round(v, 4) if isinstance(v, float) else v
            for k, v in dataclasses.asdict(self).items()
        }

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> BudgetPlan:
        """Inverse of :meth:`to_json`."""
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in data.items() if k in names})


def probe_step_seconds(ctx: _Context, stage: str, repeats: int = 3) -> tuple[float, float]:
    """Median seconds of one optimiser step of ``stage`` and of one no-grad forward batch.

    Runs on a deep copy of the model with a throwaway optimiser, on random training batches
    (data loading and collate included); the RNG state is restored, so a seeded run is the
    same with or without the probe.
    """
    saved = rng_state()
    model = copy.deepcopy(ctx.model)
    params = _set_trainable(model, stage)
    opt = torch.optim.AdamW(params, lr=1e-6)
    probe_ctx = dataclasses.replace(ctx, model=model)
    core: nn.Module = model if stage == STAGE_SPATIAL else model.trajectory_net
    gen = torch.Generator().manual_seed(ctx.tc.seed + 7919)
    n = len(ctx.dataset)
    bs = min(ctx.tc.batch_size, n)
    times, eval_times = [], []
    try:
        for i in range(repeats + 1):
            idx = torch.randint(0, n, (bs,), generator=gen).tolist()
            t0 = time.perf_counter()
            batch = batch_to(ctx.collate_fn([ctx.dataset[j] for j in idx]), ctx.device)
            loss, _ = _stage_loss(probe_ctx, stage, core, batch)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            t1 = time.perf_counter()
            with torch.no_grad():
                _stage_loss(probe_ctx, stage, core, batch)
            t2 = time.perf_counter()
            if i:  # the first step warms caches / allocators
                times.append(t1 - t0)
                eval_times.append(t2 - t1)
    finally:
        set_rng_state(saved)
    return statistics.median(times), statistics.median(eval_times)


def plan_budget(ctx: _Context, t_start: float) -> BudgetPlan:
    """Measure both stages' step times and fit the steps to ``ctx.tc.max_minutes``."""
    tc = ctx.tc
    assert tc.max_minutes is not None
    t1, e1 = probe_step_seconds(ctx, STAGE_SPATIAL)
    t2, e2 = probe_step_seconds(ctx, STAGE_TRAJECTORY)
    total_s = 60.0 * tc.max_minutes
    probe_s = time.monotonic() - t_start
    spe = ctx.steps_per_epoch
    val_batches = 0
    if ctx.val_dataset is not None and len(ctx.val_dataset) > 0:
        val_batches = math.ceil(len(ctx.val_dataset) / tc.batch_size)
    usable = max(0.0, total_s - probe_s - BUDGET_RESERVE_S)
    share = tc.trajectory_share
    s1_time, s2_time = (1.0 - share) * usable, share * usable
    # each epoch end runs a validation pass: take its time off the stage's share
    steps1 = max(1, int(s1_time / t1))
    for _ in range(3):
        evals = math.ceil(steps1 / spe) * val_batches * e1
        steps1 = max(1, int(BUDGET_SAFETY * max(0.0, s1_time - evals) / t1))
    steps2 = max(1, int(s2_time / t2))
    for _ in range(3):
        evals = math.ceil(steps2 / spe) * val_batches * e2
        steps2 = max(1, int(BUDGET_SAFETY * max(0.0, s2_time - evals) / t2))
    return BudgetPlan(
        minutes=float(tc.max_minutes),
        spatial_step_s=t1,
        trajectory_step_s=t2,
        eval_batch_s=e1 if val_batches else 0.0,
        probe_s=probe_s,
        spatial_steps=steps1,
        trajectory_steps=steps2,
        spatial_deadline_s=probe_s + s1_time,
        trajectory_deadline_s=total_s - BUDGET_RESERVE_S,
        trajectory_share=share,
    )


def refit_trajectory_steps(
    budget: BudgetPlan, spatial: dict[str, Any], left_s: float, ctx: _Context
) -> dict[str, Any]:
    """Stage-2 steps that fit ``left_s`` seconds, at the speed stage 1 really ran.

    The probe's stage-2 step time is scaled by how much slower (or faster) stage 1's steps
    were than the probe's stage-1 step time (``spatial``: stage 1's :data:`SCHEDULE_NAME`
    entry, ``train_s`` / ``session_steps``); the validation passes at the stage's epoch ends
    are taken off at the measured seconds per validation batch (the probe's without one).

    Returns:
        ``trajectory_steps``, ``speed_factor`` (measured / probed stage-1 step time) and
        ``trajectory_step_s`` (the step time used).
    """
    steps_run = int(spatial.get("session_steps", 0))
    factor = 1.0
    if steps_run > 0 and budget.spatial_step_s > 0:
        factor = (float(spatial["train_s"]) / steps_run) / budget.spatial_step_s
    step_s = max(budget.trajectory_step_s * factor, 1e-9)
    val_batches = 0
    if ctx.val_dataset is not None and len(ctx.val_dataset) > 0:
        val_batches = math.ceil(len(ctx.val_dataset) / ctx.tc.batch_size)
    done_val = int(spatial.get("val_batches", 0))
    val_batch_s = float(spatial["val_s"]) / done_val if done_val else budget.eval_batch_s
    spe, left = ctx.steps_per_epoch, max(0.0, left_s)
    steps = max(1, int(BUDGET_SAFETY * left / step_s))
    for _ in range(3):
        evals = math.ceil(steps / spe) * val_batches * val_batch_s
        steps = max(1, int(BUDGET_SAFETY * max(0.0, left - evals) / step_s))
    return {
        "trajectory_steps": steps,
        "speed_factor": round(factor, 4),
        "trajectory_step_s": round(step_s, 6),
    }


#: The run file that records what each stage ran (JSON): steps, warm-up, epochs, wall times.
SCHEDULE_NAME = "schedule.json"
#: Keys of each stage's entry copied into config.json's ``effective_schedule`` section.
EFFECTIVE_KEYS = ("mode", "planned_steps", "steps", "warmup_steps", "epochs", "epochs_started")


def _record_effective_schedule(out: Path, schedule: dict[str, dict[str, Any]]) -> None:
    """Write what each stage really ran into ``RUN/config.json`` (``effective_schedule``).

    The ``train`` section keeps the configured values (e.g. ``epochs: 36`` and
    ``warmup_steps: 1000`` also when ``max_minutes`` or equal steps replaced them); this
    section says what was trained: steps per stage, the warm-up actually used, epochs run.
    """
    path = out / CONFIG_NAME
    if not path.is_file():
        return
    config = json.loads(path.read_text())
    config["effective_schedule"] = {
        stage: {k: entry[k] for k in EFFECTIVE_KEYS if k in entry}
        for stage, entry in schedule.items()
    }
    write_json_atomic(config, path)


def _read_schedule(out: Path) -> dict[str, dict[str, Any]]:
    """The stages of ``out/SCHEDULE_NAME`` ({} when absent)."""
    path = out / SCHEDULE_NAME
    if not path.is_file():
        return {}
    return dict(json.loads(path.read_text(encoding="utf-8")).get("stages", {}))


def _set_trainable(model: GNeVA | GoalRegressor, stage: str) -> list[nn.Parameter]:
    traj = {id(p) for p in model.trajectory_parameters()}
    for p in model.parameters():
        p.requires_grad_((id(p) in traj) == (stage == STAGE_TRAJECTORY))
    return [p for p in model.parameters() if p.requires_grad]


def _epoch_indices(ctx: _Context, stage: str, epoch: int) -> list[int]:
    sampler: DistributedSampler[int] = DistributedSampler(
        range(len(ctx.dataset)),  # type: ignore[arg-type]
        num_replicas=ctx.info.world_size,
        rank=ctx.info.rank,
        shuffle=True,
        seed=ctx.tc.seed + _STAGE_SEED_OFFSET[stage],
        drop_last=False,
    )
    sampler.set_epoch(epoch)
    return list(sampler)


def _loader(ctx: _Context, dataset: MapDataset, indices: list[int], seed: int) -> DataLoader:
    # a dataset with its own collate (GnevaDataset fills ``index`` from its own ids) uses it:
    # the validation split must not go through the training split's collate
    own = getattr(dataset, "collate_fn", None)
    collate_fn = own if dataset is not ctx.dataset and callable(own) else ctx.collate_fn
    return DataLoader(
        dataset,  # type: ignore[arg-type]
        batch_size=ctx.tc.batch_size,
        sampler=indices,
        collate_fn=collate_fn,
        num_workers=ctx.tc.num_workers,
        generator=torch.Generator().manual_seed(seed),
        persistent_workers=False,
    )


def _stage_loss(
    ctx: _Context, stage: str, module: nn.Module, batch: BatchLike
) -> tuple[Tensor, dict[str, float]]:
    model = ctx.model
    goal, has = goal_from_future(batch)
    if stage == STAGE_SPATIAL:
        out = module(batch)
        return ctx.loss_fn(goal, out, getattr(model, "prior", None), has)
    with torch.no_grad():
        context = model(batch).context
    traj = module(context, goal.unsqueeze(1))[:, 0]
    loss, logs = trajectory_loss(traj, batch, ctx.tc.huber_delta_m)
    return loss, logs


def _run_stage(
    ctx: _Context,
    stage: str,
    epochs: int,
    state: dict[str, Any] | None,
    total_steps: int | None = None,
    deadline: float | None = None,
) -> bool:
    """Train one stage; True when it finished, False when stopped by ``max_steps``.

    Args:
        ctx: The run's shared state (model, configs, data, device, global step).
        stage: :data:`STAGE_SPATIAL` or :data:`STAGE_TRAJECTORY`.
        epochs: Stage length in epochs (used when ``total_steps`` is None).
        total_steps: Stage length in optimiser steps (the budget plan); the schedule spans
            exactly these steps; the last epoch may be partial.
        deadline: ``time.monotonic()`` after which the stage ends early (budget runs: a
            safeguard against a machine slower than the probe measured; logged).
        state: The stage's checkpoint to resume from, or None to start it fresh.
    """
    run = _StageRun(ctx, stage, epochs, state, total_steps, deadline)
    if state is not None and state.get("stage_done"):
        return True
    return run.train()


class _StageRun:
    """One stage's optimiser, schedule and position (epoch, batch, step); see :func:`_run_stage`."""

    def __init__(
        self,
        ctx: _Context,
        stage: str,
        epochs: int,
        state: dict[str, Any] | None,
        total_steps: int | None,
        deadline: float | None,
    ) -> None:
        self.ctx, self.stage, self.state, self.deadline = ctx, stage, state, deadline
        model, tc = ctx.model, ctx.tc
        self.params = _set_trainable(model, stage)
        self.optimizer = torch.optim.AdamW(
            decay_param_groups(model, self.params, tc.weight_decay),
            lr=tc.lr,
            weight_decay=tc.weight_decay,
        )
        spe = ctx.steps_per_epoch
        if state is not None and state.get("total_steps") is not None:
            total_steps = int(state["total_steps"])
        self.planned = epochs * spe if total_steps is None else total_steps
        self.epochs = math.ceil(self.planned / spe) if spe else 0
        self.horizon = Horizon(self.planned)
        self.scheduler = build_scheduler(
            self.optimizer,
            lr=tc.lr,
            min_lr=tc.min_lr,
            warmup_steps=tc.warmup_steps,
            total_steps=self.planned,
            horizon=self.horizon,
        )
        self.ckpt_name = SPATIAL_LAST if stage == STAGE_SPATIAL else TRAJECTORY_LAST
        self.epoch, self.batch_in_epoch, self.stage_step = 0, 0, 0
        if state is not None:
            model.load_state_dict(state["model"])
            if state.get("stage_done"):
                return
            self.optimizer.load_state_dict(state["optimizer"])
            self.scheduler.load_state_dict(state["scheduler"])
            self.epoch, self.batch_in_epoch = int(state["epoch"]), int(state["batch_in_epoch"])
            self.stage_step, ctx.global_step = int(state["stage_step"]), int(state["global_step"])
            set_rng_state(state["rng"])
        self.core: nn.Module = model if stage == STAGE_SPATIAL else model.trajectory_net
        self.module: nn.Module = self.core
        if ctx.info.enabled:
            ids = [ctx.device.index] if ctx.device.type == "cuda" else None
            self.module = DistributedDataParallel(self.core, device_ids=ids)
        self.t_stage, self.step_at_start = time.monotonic(), self.stage_step
        # this session's seconds in optimiser steps (data loading included) and validation
        self.train_s, self.val_s, self.val_batches = 0.0, 0.0, 0

    # ------------------------------------------------------------------ bookkeeping
    def save(self, done: bool) -> None:
        """Write the stage's checkpoint (rank 0 only)."""
        ctx = self.ctx
        if not ctx.info.is_main:
            return
        save_checkpoint(
            checkpoint_path(ctx.out, self.ckpt_name),
            {
                **ctx.base_state,
                "stage": self.stage,
                "stage_done": done,
                "model": ctx.model.state_dict(),
                "optimizer": self.optimizer.state_dict(),
                "scheduler": self.scheduler.state_dict(),
                "epoch": self.epoch,
                "batch_in_epoch": self.batch_in_epoch,
                "stage_step": self.stage_step,
                "total_steps": self.planned,
                "global_step": ctx.global_step,
                "rng": rng_state(),
            },
        )

    def record(self, stopped_by: str) -> None:
        """Put what the stage ran into ``ctx.schedule`` and write :data:`SCHEDULE_NAME`.

        Wall, step and validation seconds add up over resumed sessions (rank 0 measures).
        """
        ctx, spe = self.ctx, self.ctx.steps_per_epoch
        before = ctx.schedule.get(self.stage, {})
        prev = {k: float(before.get(k, 0.0)) for k in ("wall_s", "train_s", "val_s")}
        wall = time.monotonic() - self.t_stage
        entry = {
            "mode": ctx.mode,
            "planned_steps": self.planned,
            "steps": self.stage_step,
            "warmup_steps": effective_warmup_steps(ctx.tc.warmup_steps, self.planned),
            "steps_per_epoch": spe,
            "epochs": round(self.stage_step / spe, 4) if spe else 0.0,
            "epochs_started": self.epoch + (1 if 0 < self.batch_in_epoch < spe else 0),
            "stopped_by": stopped_by,
            "wall_s": round(prev["wall_s"] + wall, 3),
            "train_s": round(prev["train_s"] + self.train_s, 3),
            "val_s": round(prev["val_s"] + self.val_s, 3),
            "val_batches": int(before.get("val_batches", 0)) + self.val_batches,
            "session_steps": self.stage_step - self.step_at_start,
        }
        ctx.schedule = {**ctx.schedule, self.stage: entry}
        if ctx.info.is_main:
            write_json_atomic({"stages": ctx.schedule}, ctx.out / SCHEDULE_NAME)
            _record_effective_schedule(ctx.out, ctx.schedule)

    def _stopped(self) -> bool:
        """Save and log a ``max_steps`` stop; returns False (the stage did not finish)."""
        self.record("max_steps")
        self.save(done=False)
        self.ctx.logger.log(
            {"event": "stopped", "stage": self.stage, "global_step": self.ctx.global_step}
        )
        return False

    def past_deadline(self) -> bool:
        """Whether the stage's deadline has passed (this rank's clock)."""
        return self.deadline is not None and time.monotonic() >= self.deadline

    def deadline_stop(self) -> bool:
        """Whether the stage stops now: rank 0's :meth:`past_deadline`, sent to every rank."""
        if self.deadline is None:
            return False
        return _main_flag(self.ctx.info, self.ctx.device, self.past_deadline())

    def refit(self) -> None:
        """Budget runs: fit the remaining steps to the time left at the measured step time.

        The machine may be slower or faster than the probe said; the cosine follows.
        """
        done_here = self.stage_step - self.step_at_start
        if self.deadline is None or done_here < REFIT_EVERY:
            return
        step_s = (time.monotonic() - self.t_stage) / done_here
        left = max(0.0, self.deadline - time.monotonic())
        planned = max(self.stage_step + 1, self.stage_step + int(BUDGET_SAFETY * left / step_s))
        self.planned = int(broadcast_from_main(self.ctx.info, planned))  # rank 0's clock
        self.horizon.total = self.planned
        # the scheduler already set the next step's lr with the old horizon: redo it
        sched = self.scheduler
        for group, base, fn in zip(self.optimizer.param_groups, sched.base_lrs, sched.lr_lambdas):
            group["lr"] = base * fn(sched.last_epoch)

    # ------------------------------------------------------------------ training
    def train(self) -> bool:
        """Run the stage from its position to its end; False when stopped by ``max_steps``."""
        ctx = self.ctx
        ctx.model.train()
        ctx.logger.show(
            {
                "event": "stage_start",
                "stage": self.stage,
                "planned_steps": self.planned,
                "epochs": self.epochs,
                "steps_per_epoch": ctx.steps_per_epoch,
                "stage_step": self.stage_step,
                "batch_size": ctx.tc.batch_size,
                "world_size": ctx.info.world_size,
                "warmup_steps": effective_warmup_steps(ctx.tc.warmup_steps, self.planned),
                "lr": ctx.tc.lr,
            }
        )
        cut = False
        while self.stage_step < self.planned and not cut:
            if self.batch_in_epoch >= ctx.steps_per_epoch:
                self.epoch, self.batch_in_epoch = self.epoch + 1, 0
                continue
            if ctx.max_steps is not None and ctx.global_step >= ctx.max_steps:
                return self._stopped()
            outcome = self._run_epoch()
            if outcome == "max_steps":
                return self._stopped()
            cut = outcome == "deadline"
            self._end_epoch(cut)
        self.record("deadline" if cut else "plan")
        if self.planned == 0 or (self.state is not None and self.stage_step >= self.planned):
            self.save(done=True)
        ctx.logger.log(
            {
                "event": "stage_end",
                "stage": self.stage,
                "stage_step": self.stage_step,
                "planned_steps": self.planned,
            }
        )
        return True

    def _step(self, raw: BatchLike) -> dict[str, float]:
        """One optimiser step on one batch; returns the loss terms (logged every log_every)."""
        ctx, tc = self.ctx, self.ctx.tc
        batch = batch_to(raw, ctx.device)
        loss, logs = _stage_loss(ctx, self.stage, self.module, batch)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if tc.grad_clip_norm is not None:
            torch.nn.utils.clip_grad_norm_(self.params, tc.grad_clip_norm)
        lr_used = float(self.optimizer.param_groups[0]["lr"])
        self.optimizer.step()
        self.scheduler.step()
        self.stage_step += 1
        ctx.global_step += 1
        self.batch_in_epoch += 1
        if self.stage_step % tc.log_every == 0 or self.stage_step == 1:
            ctx.logger.log(
                {
                    "event": "step",
                    "stage": self.stage,
                    "epoch": self.epoch,
                    "stage_step": self.stage_step,
                    "global_step": ctx.global_step,
                    "lr": lr_used,
                    **logs,
                }
            )
        if tc.checkpoint_every and self.stage_step % tc.checkpoint_every == 0:
            self.save(done=False)
        if self.deadline is not None and self.stage_step % REFIT_EVERY == 0:
            self.refit()
        return logs

    def _run_epoch(self) -> str:
        """Train the rest of the current epoch (or up to the plan's end).

        Returns:
            ``"max_steps"`` when ``max_steps`` stopped it inside the epoch, ``"deadline"`` when
            the stage's deadline passed, else ``"done"``.
        """
        ctx, spe = self.ctx, self.ctx.steps_per_epoch
        start = self.batch_in_epoch
        indices = _epoch_indices(ctx, self.stage, self.epoch)[start * ctx.tc.batch_size :]
        loader = _loader(ctx, ctx.dataset, indices, ctx.tc.seed + self.epoch)
        in_epoch = min(spe, start + self.planned - self.stage_step)
        bar = tqdm(
            loader,
            total=in_epoch - start,
            desc=f"{self.stage} epoch {self.epoch + 1}/{self.epochs}",
            disable=not ctx.progress.bars,
            leave=False,
        )
        self.loss_sum, self.loss_n = 0.0, 0
        outcome = "done"
        t0 = time.monotonic()
        for raw in bar:
            logs = self._step(raw)
            self.loss_sum += logs["loss"]
            self.loss_n += 1
            bar.set_postfix(loss=f"{logs['loss']:.3f}")
            if ctx.max_steps is not None and ctx.global_step >= ctx.max_steps:
                if self.stage_step < self.planned and self.batch_in_epoch < spe:
                    outcome = "max_steps"
                break
            if self.stage_step >= self.planned:
                break
            if self.deadline_stop():
                outcome = "deadline"
                ctx.logger.log(
                    {
                        "event": "deadline",
                        "stage": self.stage,
                        "stage_step": self.stage_step,
                        "planned_steps": self.planned,
                        "global_step": ctx.global_step,
                    }
                )
                break
        bar.close()
        self.train_s += time.monotonic() - t0
        return outcome

    def _end_epoch(self, cut: bool) -> None:
        """Log the epoch record (with the validation loss) and checkpoint."""
        ctx, spe = self.ctx, self.ctx.steps_per_epoch
        record: dict[str, Any] = {
            "event": "epoch",
            "stage": self.stage,
            "epoch": self.epoch,
            "global_step": ctx.global_step,
            "train_loss": self.loss_sum / max(self.loss_n, 1),
        }
        if self.batch_in_epoch < spe:
            record["partial_batches"] = self.batch_in_epoch
        if ctx.val_dataset is not None and ctx.info.is_main and len(ctx.val_dataset) > 0:
            # validation counts against the budget: skipped past the deadline, else cut at it
            if self.past_deadline():
                record["val_skipped"] = "deadline"
            else:
                t0 = time.monotonic()
                loss, done, total = _evaluate(ctx, self.stage, self.core, self.deadline)
                self.val_s += time.monotonic() - t0
                self.val_batches += done
                if done:
                    record["val_loss"] = loss
                if done < total:
                    record["val_cut"] = {"batches": done, "of": total}
        ctx.logger.log(record)
        finished = self.stage_step >= self.planned or cut
        if self.batch_in_epoch >= spe:
            self.epoch, self.batch_in_epoch = self.epoch + 1, 0
        self.save(done=finished)


@torch.no_grad()
def _evaluate(
    ctx: _Context, stage: str, core: nn.Module, deadline: float | None = None
) -> tuple[float, int, int]:
    """Mean stage loss over the validation samples (rank 0, no shuffling).

    Args:
        ctx: The run's shared state (validation samples, device).
        stage: Whose loss (:data:`STAGE_SPATIAL` / :data:`STAGE_TRAJECTORY`).
        core: The stage's module (not DDP-wrapped).
        deadline: ``time.monotonic()`` at which the pass stops (budget runs; None: never).

    Returns:
        (mean loss over the batches done, batches done, batches in a full pass).
    """
    assert ctx.val_dataset is not None
    indices = list(range(len(ctx.val_dataset)))
    loader = _loader(ctx, ctx.val_dataset, indices, ctx.tc.seed)
    total, count, done = 0.0, 0, 0
    was_training = ctx.model.training
    ctx.model.eval()
    try:
        for raw in loader:
            if deadline is not None and time.monotonic() >= deadline:
                break
            done += 1
            batch = batch_to(raw, ctx.device)
            _, logs = _stage_loss(ctx, stage, core, batch)
            n = len(batch["sample_id"]) if "sample_id" in batch else 1
            total += logs["loss"] * n
            count += n
    finally:
        ctx.model.train(was_training)
    return total / max(count, 1), done, len(loader)
