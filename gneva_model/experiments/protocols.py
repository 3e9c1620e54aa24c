"""The paper's evaluation protocols on a cache, one call each (``gneva protocol``).

* ``in-distribution``: train on the cache's ``train`` rows, evaluate on its ``val`` rows (for
  INTERACTION raw recordings: the official validation recordings).
* ``cross-scenario`` (paper Table 3): train on the ``train`` rows of each scenario label
  (intersection, roundabout, ...) separately; evaluate every run on every label's ``val`` rows.
  The relative OOD drop of a model on a val set is ``(OOD − ID) / ID`` of minFDE, ID being the
  run trained on that set's own label and OOD the run trained on the other label.
* ``lolo`` (leave one location out): for each location, train on the ``train`` rows of all other
  locations and evaluate on the left-out location's ``val`` rows.

Every run trains with a wall-clock budget (``gneva train --max-minutes``) in its own process
(``OMP_NUM_THREADS=1``), ``jobs`` at a time; evaluation sets are always ``val`` rows, so no
recording is in both training and evaluation (training selections contain ``train`` rows only,
and ``gneva train`` refuses ``val`` / ``test`` rows). Results go to ``OUT/results.md`` and
``OUT/results.json`` with the exact commands, machine, wall times and sample counts.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
import shlex
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import polars as pl

from gneva_data.errors import ConfigError, GnevaError
from gneva_model.config import LEGACY_MODEL_KEYS, GnevaConfig, GoalSampling
from gneva_model.evaluation.batches import SampleSource
from gneva_model.evaluation.tuning import InferenceSettings
from gneva_model.experiments.protocol_plan import PROTOCOLS as PROTOCOLS  # re-exported
from gneva_model.experiments.protocol_plan import SPLIT_PREFIX as SPLIT_PREFIX
from gneva_model.experiments.protocol_plan import TABLE_METRICS as TABLE_METRICS
from gneva_model.experiments.protocol_plan import TUNING_FRACTION, ProtocolPlan, TrainSet
from gneva_model.experiments.protocol_plan import EvalSet as EvalSet
from gneva_model.experiments.protocol_plan import plan_protocol as plan_protocol
from gneva_model.experiments.protocol_report import machine_description as machine_description
from gneva_model.experiments.protocol_report import ood_drops, results_markdown
from gneva_model.heads import HEAD_NAMES, get_head
from gneva_model.metrics import ACCURACY_SET, MATRIX_METRIC, metric_names
from gneva_model.nn.model import GoalEncoder

if TYPE_CHECKING:
    from gneva_data.dataset import GnevaDataset


@dataclass
class RunRecord:
    """One training run of a protocol."""

    name: str
    train_set: str
    head: str
    run_dir: str
    command: str
    wall_s: float = 0.0
    returncode: int | None = None
    num_train: int = 0
    budget: dict[str, Any] = field(default_factory=dict)
    steps: dict[str, int] = field(default_factory=dict)
    seed: int = 0
    inference: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class TrainingSettings:
    """What every training run of a protocol shares (a reused run must match it).

    Attributes:
        hidden_size: Network width F.
        batch_size: Training batch size.
        max_minutes: Wall-clock budget per run (``None`` in equal-steps mode).
        spatial_steps, trajectory_steps: Equal-steps mode: optimiser steps of each stage
            (``None``: the wall-clock budget decides). Comparisons use steps: machine load then
            changes wall time, not the result.
        kl_weight, assignment, goal_means: GNeVA's density options (``GnevaConfig``; GNeVA
            runs only).
        goal_anchor: Where both heads' goals are measured from (``GnevaConfig.goal_anchor``;
            every head, so the comparator gets the same option).
    """

    hidden_size: int = 64
    batch_size: int = 64
    max_minutes: float | None = 12.0
    spatial_steps: int | None = None
    trajectory_steps: int | None = None
    kl_weight: float = GnevaConfig.kl_weight
    assignment: str = GnevaConfig.assignment
    goal_means: str = GnevaConfig.goal_means
    goal_anchor: str = GnevaConfig.goal_anchor

    def expected(self, head: str, seed: int, split: str) -> dict[str, Any]:
        """``section.key → value`` that a run's config.json must hold."""
        want: dict[str, Any] = {
            "model.head": head,
            "model.hidden_size": self.hidden_size,
            "train.batch_size": self.batch_size,
            "train.seed": seed,
            "train.max_minutes": self.max_minutes,
            "train.spatial_steps": self.spatial_steps,
            "train.trajectory_steps": self.trajectory_steps,
            "data.split": split,
            "model.goal_anchor": self.goal_anchor,
        }
        if head == "gneva":
            want.update(
                {
                    "model.kl_weight": self.kl_weight,
                    "model.assignment": self.assignment,
                    "model.goal_means": self.goal_means,
                }
            )
        return want


#: Values of config keys that runs written before the key existed were trained with.
_LEGACY_CONFIG: dict[str, Any] = {f"model.{k}": v for k, v in LEGACY_MODEL_KEYS.items()}


def _train_command(
    cache: Path, split: str, run_dir: Path, head: str, seed: int, ts: TrainingSettings
) -> list[str]:
    budget = (
        ["--max-minutes", str(ts.max_minutes)]
        if ts.spatial_steps is None
        else [
            "--spatial-steps",
            str(ts.spatial_steps),
            "--trajectory-steps",
            str(ts.trajectory_steps),
        ]
    )
    return [
        sys.executable,
        "-m",
        "gneva_cli.main",
        "train",
        "--cache",
        str(cache),
        "--split",
        split,
        "--out",
        str(run_dir),
        "--head",
        head,
        "--hidden-size",
        str(ts.hidden_size),
        *budget,
        "--seed",
        str(seed),
        "--batch-size",
        str(ts.batch_size),
        *(
            [
                "--kl-weight",
                repr(ts.kl_weight),
                "--assignment",
                ts.assignment,
                "--goal-means",
                ts.goal_means,
            ]
            if head == "gneva"
            else []
        ),
        "--goal-anchor",
        ts.goal_anchor,
        "--no-progress",
    ]


def config_mismatches(run_dir: Path, expected: dict[str, Any]) -> list[str]:
    """``key: run has X, protocol wants Y`` for every expected config value the run lacks."""
    cfg = json.loads((Path(run_dir) / "config.json").read_text())
    out = []
    for key, want in expected.items():
        section, name = key.split(".", 1)
        have = cfg.get(section, {}).get(name, _LEGACY_CONFIG.get(key))
        if have != want:
            out.append(f"{key}: run has {have!r}, protocol wants {want!r}")
    return out


def check_no_overlap(train_ids: set[str] | None, eval_dataset: GnevaDataset, *, what: str) -> None:
    """Refuse to score ``eval_dataset`` when a training sample shares its independent unit.

    The unit is the recording / case / sequence *without its split*
    (:func:`gneva_data.splits.unit_key` of ``group_id``): ``sample_id`` and ``group_id`` both
    contain the split, so comparing them can never find a recording given ``train`` on one side
    and ``val`` on the other. The training ids are looked up in the index of
    ``eval_dataset``'s cache (ids of another cache share no unit with it).

    Args:
        train_ids: The run's training selection (``gneva_model.training.train.read_selection``); None
            (a run without the file) is refused too: its training data is unknown.
        eval_dataset: A cached ``GnevaDataset`` (``index`` with ``group_id``, ``layout``).
        what: Names the run and the evaluation set in the error.

    Raises:
        GnevaError: No training selection, or units on both sides (up to 5 named, with the
            number of evaluation samples they hold).
    """
    from gneva_data.cache.layout import read_index
    from gneva_data.splits import unit_key, unit_keys

    if train_ids is None:
        raise GnevaError(f"{what}: the run has no training selection: cannot check for leaks")
    trained = unit_keys(read_index(eval_dataset.layout.root), train_ids)
    units = [unit_key(g) for g in eval_dataset.index["group_id"].to_list()]
    shared = sorted(set(units) & trained)
    if shared:
        n = sum(1 for u in units if u in trained)
        raise GnevaError(
            f"{what}: {len(shared)} recording(s) / case(s) / sequence(s) are in both the "
            f"training selection and the evaluation set ({n} of its {len(units)} samples), "
            f"e.g. {shared[:5]}: these figures would not be held-out results"
        )


def _last_line(path: Path) -> str:
    """The last non-empty line of a text file ("" when there is none yet)."""
    try:
        with path.open("rb") as fh:
            fh.seek(max(0, fh.seek(0, os.SEEK_END) - 4096))
            tail = fh.read().decode("utf-8", errors="replace")
    except OSError:
        return ""
    lines = [ln.strip() for ln in tail.replace("\r", "\n").splitlines() if ln.strip()]
    return lines[-1] if lines else ""


def _run_trainings(
    jobs: list[tuple[RunRecord, list[str]]],
    parallel: int,
    log: Callable[[str], None],
    status_interval_s: float = 60.0,
) -> None:
    """Run the training commands, ``parallel`` at a time, one torch thread each.

    Every ``status_interval_s`` seconds ``log`` gets one line per running training: its name,
    its time so far and the last line of its log (``RUN.log``: the plain training log).
    """
    last_status = time.monotonic()
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    pending = list(jobs)
    running: list[tuple[RunRecord, subprocess.Popen[bytes], float, Any]] = []
    while pending or running:
        while pending and len(running) < parallel:
            rec, cmd = pending.pop(0)
            Path(rec.run_dir).parent.mkdir(parents=True, exist_ok=True)
            fh = open(f"{rec.run_dir}.log", "wb")
            log(f"train {rec.name}: {rec.command}")
            proc = subprocess.Popen(cmd, stdout=fh, stderr=fh, env=env)
            running.append((rec, proc, time.monotonic(), fh))
        time.sleep(1.0)
        still = []
        for rec, proc, t0, fh in running:
            if proc.poll() is None:
                still.append((rec, proc, t0, fh))
                continue
            fh.close()
            rec.wall_s = round(time.monotonic() - t0, 1)
            rec.returncode = proc.returncode
            log(f"train {rec.name}: exit {proc.returncode} after {rec.wall_s:.0f} s")
        running = still
        if running and time.monotonic() - last_status >= status_interval_s:
            last_status = time.monotonic()
            for rec, _, t0, _ in running:
                status = _last_line(Path(f"{rec.run_dir}.log"))
                log(f"train {rec.name}: {time.monotonic() - t0:.0f} s; {status}")


def _read_run_facts(rec: RunRecord) -> None:
    run = Path(rec.run_dir)
    budget = run / "budget.json"
    if budget.is_file():
        rec.budget = json.loads(budget.read_text())
    steps: dict[str, int] = {}
    metrics = run / "metrics.jsonl"
    if metrics.is_file():
        for line in metrics.read_text().splitlines():
            row = json.loads(line)
            if row.get("event") == "stage_end":
                steps[row["stage"]] = int(row["stage_step"])
            elif row.get("event") == "finished" and not rec.wall_s:
                rec.wall_s = float(row["time_s"])
    rec.steps = steps
    cfg = run / "config.json"
    if cfg.is_file():
        rec.num_train = int(json.loads(cfg.read_text())["data"]["selection"]["num_samples"])


@dataclass(frozen=True)
class ProtocolOptions:
    """How :func:`run_protocol` trains and scores (``gneva protocol``'s options, one value).

    Attributes:
        heads: Model heads to train per training set.
        seeds: Training seeds; every (training set, head) is trained once per seed.
        training: What every run shares (:class:`TrainingSettings`).
        parallel: Trainings at once (one CPU thread each).
        sampling: Fix GNeVA's NMS radius and IoU threshold γ (its ``radius_m``, ``iou``) for
            every run; ``None`` (default): both chosen per run on its training set's tuning
            split.
        eval_batch_size: Batch size of the evaluations.
        only: Restrict to these training-set names.
        tuning_fraction: Share of each training set's recordings carved out for tuning.
        train_only: Train (or reuse) the runs and stop before evaluating.
        rescore: Recompute the cached per-scene scores in ``OUT/evals`` (tuning choices are
            kept).
        density: Also score the density columns (docs/design.md "Density metrics"; about
            twice the evaluation time); False: the accuracy columns only.
        road_prior: Tune GNeVA's road prior ε per run (:mod:`gneva_model.evaluation.road_prior`);
            False: ε = 1.
        status_interval_s: Seconds between two status lines of the running trainings.
    """

    heads: Sequence[str] = HEAD_NAMES
    seeds: Sequence[int] = (0,)
    training: TrainingSettings = field(default_factory=TrainingSettings)
    parallel: int = 2
    sampling: GoalSampling | None = None
    eval_batch_size: int = 64
    only: Sequence[str] | None = None
    tuning_fraction: float = TUNING_FRACTION
    train_only: bool = False
    rescore: bool = False
    density: bool = True
    road_prior: bool = True
    status_interval_s: float = 60.0

    @property
    def fixed(self) -> InferenceSettings | None:
        """The fixed NMS settings of every run (None: tuned per run)."""
        s = self.sampling
        return None if s is None else InferenceSettings(s.radius_m, s.iou)


def _restrict(plan: ProtocolPlan, only: Sequence[str] | None, protocol: str) -> None:
    """Keep only the training sets named in ``only`` (all when None or empty)."""
    if not only:
        return
    unknown = sorted(set(only) - {t.name for t in plan.train_sets})
    if unknown:
        raise ConfigError(
            f"protocol {protocol}: unknown training set(s) {unknown} "
            f"(expected some of {[t.name for t in plan.train_sets]})"
        )
    plan.train_sets = [t for t in plan.train_sets if t.name in only]


def _write_plan_splits(cache: Path, plan: ProtocolPlan) -> None:
    """Write the named splits of the plan (training, tuning and eval sets) into the cache."""
    from gneva_data.splits import write_split

    for ts in plan.train_sets:
        if ts.split != "train":
            write_split(cache, ts.split, **ts.select)
        if ts.tune_split is not None:
            write_split(cache, ts.tune_split, **ts.tune_select)
    for es in plan.eval_sets:
        if es.split != "val":
            write_split(cache, es.split, **es.select)


def _plan_run(
    cache: Path, out: Path, ts: TrainSet, head: str, seed: int, options: ProtocolOptions
) -> tuple[RunRecord, list[str] | None]:
    """The record of one run and its training command (None: a finished run is reused).

    Raises:
        GnevaError: The run folder holds a run of other settings, or an unfinished one.
    """
    from gneva_model.training.checkpoint import FINAL, checkpoint_path

    name = f"{ts.name}__{head}__s{seed}"
    run_dir = out / "runs" / name
    cmd = _train_command(cache, ts.split, run_dir, head, seed, options.training)
    shown = ["OMP_NUM_THREADS=1", "gneva", *cmd[3:]]
    rec = RunRecord(
        name=name,
        train_set=ts.name,
        head=head,
        run_dir=str(run_dir),
        command=shlex.join(shown),
        seed=seed,
    )
    if (run_dir / "config.json").is_file():
        bad = config_mismatches(run_dir, options.training.expected(head, seed, ts.split))
        if bad:
            raise GnevaError(
                f"{run_dir}: this run was made with other settings than the "
                f"protocol's ({'; '.join(bad)}); remove it or use another --out"
            )
    if checkpoint_path(run_dir, FINAL).is_file():
        return rec, None
    if run_dir.exists():
        raise GnevaError(
            f"{run_dir}: an unfinished run is in the way (remove it, or finish it "
            f"with gneva train --resume --out {run_dir} ...)"
        )
    return rec, cmd


def _train_runs(
    plan: ProtocolPlan, cache: Path, out: Path, options: ProtocolOptions, log: Callable[[str], None]
) -> list[RunRecord]:
    """Train every (training set, head, seed) run not finished yet; their records."""
    records: list[RunRecord] = []
    jobs: list[tuple[RunRecord, list[str]]] = []
    for ts in plan.train_sets:
        for head in options.heads:
            for seed in options.seeds:
                rec, cmd = _plan_run(cache, out, ts, head, seed, options)
                records.append(rec)
                if cmd is None:
                    log(f"train {rec.name}: finished run found (config matches), reused")
                else:
                    jobs.append((rec, cmd))
    _run_trainings(jobs, options.parallel, log, options.status_interval_s)
    failed = [r for r in records if r.returncode not in (None, 0)]
    if failed:
        raise GnevaError(
            "training failed for " + ", ".join(f"{r.name} (see {r.run_dir}.log)" for r in failed)
        )
    for rec in records:
        _read_run_facts(rec)
    return records


def _payload(
    protocol: str,
    cache: Path,
    plan: ProtocolPlan,
    records: list[RunRecord],
    evaluation: ProtocolEvaluation,
    options: ProtocolOptions,
    total_s: float,
) -> dict[str, Any]:
    """The results dict of ``results.json``."""
    fixed = options.fixed
    return {
        "protocol": protocol,
        "cache": str(cache),
        "machine": machine_description(),
        "settings": {
            "heads": list(options.heads),
            "seeds": list(options.seeds),
            **dataclasses.asdict(options.training),
            "parallel": options.parallel,
            "tuning_fraction": options.tuning_fraction,
            "inference": "fixed" if fixed else "tuned on each training set's tuning split",
            **({"fixed_inference": fixed.to_json()} if fixed else {}),
        },
        "train_sets": [dataclasses.asdict(t) for t in plan.train_sets],
        "eval_sets": [
            {**dataclasses.asdict(e), "n": evaluation.counts[e.name]} for e in plan.eval_sets
        ],
        "runs": [dataclasses.asdict(r) for r in records],
        "results": evaluation.mean_rows,
        "results_std": evaluation.std_rows,
        "results_per_seed": evaluation.seed_rows,
        "comparisons": evaluation.comparisons,
        "ood_drop": ood_drops(plan, evaluation.mean_rows, options.heads),
        "ood_drop_intervals": evaluation.drop_intervals,
        "total_wall_s": round(total_s, 1),
    }


def run_protocol(
    protocol: str,
    cache: Path,
    out: Path,
    options: ProtocolOptions = ProtocolOptions(),
    *,
    log: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Run one protocol end to end and write ``OUT/results.{md,json}``.

    Args:
        protocol: One of :data:`PROTOCOLS`.
        cache: A cache with ``train`` and ``val`` rows.
        out: Output folder (runs under ``OUT/runs``); finished runs are reused when their
            config matches ``options.training`` / head / seed / split, refused otherwise.
        options: Heads, seeds, training, tuning and scoring (:class:`ProtocolOptions`).
        log: Receives one progress line per training / evaluation step, and the status
            lines of the running trainings.

    Returns:
        The results dict written to ``results.json`` (``{}`` with ``options.train_only``).
    """
    cache, out = Path(cache), Path(out)
    plan = plan_protocol(protocol, cache, options.tuning_fraction)
    _restrict(plan, options.only, protocol)
    t_start = time.monotonic()
    _write_plan_splits(cache, plan)
    records = _train_runs(plan, cache, out, options, log)
    if options.train_only:
        log(f"trained {len(records)} runs ({(time.monotonic() - t_start) / 60:.1f} min)")
        return {}
    evaluation = _evaluate_protocol(plan, cache, out, records, options, log)
    total_s = time.monotonic() - t_start
    payload = _payload(protocol, cache, plan, records, evaluation, options, total_s)
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(payload, indent=2, allow_nan=True) + "\n")
    (out / "results.md").write_text(results_markdown(payload))
    if protocol == "cross-scenario":
        from gneva_model.experiments.protocol_plots import plot_matrix

        plot_matrix(payload, out / "matrix.png")
    log(f"wrote {out / 'results.md'} ({total_s / 60:.1f} min)")
    return payload


#: Metrics compared with paired bootstrap intervals (GNeVA − comparator).
COMPARED_METRICS = (MATRIX_METRIC, "MR6_argoverse", "MR6_interaction")
#: The row names of the two heads' means over seeds: ``{train set}__{head}``.
EVAL_DIR = "evals"


@dataclass
class ProtocolEvaluation:
    """What :func:`_evaluate_protocol` computes.

    Attributes:
        counts: Eval set → scored scenes.
        mean_rows: Eval set → row (``{train set}__{head}`` or a baseline) → metric → mean over
            seeds (baselines: their value).
        std_rows: The same with the standard deviation over seeds.
        seed_rows: Eval set → run name → metric → value.
        comparisons: GNeVA − comparator intervals: one dict per (train set, eval set, metric).
        drop_intervals: Relative OOD drop intervals per eval set (cross-scenario).
        tuning: Run name → :class:`gneva_model.evaluation.tuning.TuningResult` JSON.
    """

    counts: dict[str, int]
    mean_rows: dict[str, dict[str, dict[str, Any]]]
    std_rows: dict[str, dict[str, dict[str, Any]]]
    seed_rows: dict[str, dict[str, dict[str, Any]]]
    comparisons: list[dict[str, Any]]
    drop_intervals: list[dict[str, Any]]
    tuning: dict[str, Any]


def _run_settings(
    rec: RunRecord,
    ts: TrainSet,
    cache: Path,
    out: Path,
    model: GoalEncoder,
    options: ProtocolOptions,
    log: Callable[[str], None],
) -> tuple[InferenceSettings, dict[str, Any] | None]:
    """The run's inference settings: fixed, or tuned on ``ts``'s tuning split (cached).

    With ``options.density`` GNeVA's density temperature τ is fitted there too (else τ = 1);
    with ``options.road_prior`` its road prior ε (else ε = 1).
    """
    fixed, batch_size = options.fixed, options.eval_batch_size
    density, road_prior = options.density, options.road_prior
    from gneva_model.evaluation.evaluate import open_dataset
    from gneva_model.evaluation.tuning import (
        TuneOptions,
        TuningResult,
        comparator_temperature_grid,
        tune,
    )

    has_density = get_head(rec.head).has_density
    if fixed is not None:
        return (fixed if has_density else InferenceSettings(None, None)), None
    if ts.tune_split is None:
        raise ConfigError(
            f"{ts.name}: no tuning split (tuning fraction 0): pass fixed NMS settings"
        )
    path = out / EVAL_DIR / f"{rec.name}__tuning.json"
    cached = TuningResult.from_json(json.loads(path.read_text())) if path.is_file() else None
    if cached is not None and has_density:
        # tuned without τ (--no-density) or with another road-prior choice: tune again
        has_tau = any("density_temperature" in t for t in cached.tries)
        has_eps = any("road_weight" in t for t in cached.tries)
        if (density and not has_tau) or has_eps != road_prior:
            cached = None
    elif cached is not None:  # the comparator: as many tries as GNeVA gets with this choice
        temps = [t["confidence_temperature"] for t in cached.tries]
        if tuple(temps) != comparator_temperature_grid(road_prior):
            cached = None
    if cached is not None:
        result = cached
    else:
        log(f"tune {rec.name} on {ts.tune_split}")
        tune_options = TuneOptions(
            has_density=has_density,
            batch_size=batch_size,
            split=ts.tune_split,
            fit_density=density,
            fit_road=road_prior,
        )
        result = tune(model, open_dataset(cache, ts.tune_split), tune_options)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(result.to_json(), indent=1) + "\n")
    return result.settings, result.to_json()


def _scores(
    out: Path,
    key: str,
    settings: dict[str, Any],
    compute: Callable[[], tuple[list[str], dict[str, np.ndarray]]],
    rescore: bool = False,
) -> pl.DataFrame:
    """Per-scene scores (``sample_id`` + metric columns), cached in ``OUT/evals/KEY.parquet``.

    The cache is used when its sidecar records the same ``settings`` (metric columns added to
    the code later are then missing: the tables show "—"; ``rescore`` recomputes).
    """
    names = sorted(metric_names(6))
    path, meta = out / EVAL_DIR / f"{key}.parquet", out / EVAL_DIR / f"{key}.json"
    want = {"settings": settings, "metrics": names}
    if not rescore and path.is_file() and meta.is_file():
        if json.loads(meta.read_text()).get("settings") == settings:
            return pl.read_parquet(path)
    ids, per = compute()
    frame = pl.DataFrame(
        {"sample_id": ids, **{m: np.asarray(v, np.float64) for m, v in per.items()}}
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.name}.tmp-{os.getpid()}")
    frame.write_parquet(tmp)
    os.replace(tmp, path)  # another protocol process (--only) may write the same key
    meta.write_text(json.dumps(want) + "\n")
    return frame


def _evaluate_protocol(
    plan: ProtocolPlan,
    cache: Path,
    out: Path,
    records: list[RunRecord],
    options: ProtocolOptions,
    log: Callable[[str], None],
) -> ProtocolEvaluation:
    """Tune, score every run on its eval sets, aggregate seeds, compute the intervals."""
    batch_size, density, rescore = options.eval_batch_size, options.density, options.rescore
    import torch

    from gneva_data.splits import unit_key
    from gneva_model.evaluation.evaluate import CV, EvalSettings, cv_k_name, evaluate, open_dataset
    from gneva_model.training.checkpoint import load_run
    from gneva_model.training.selection import read_selection

    torch.set_num_threads(1)
    datasets = {es.name: open_dataset(cache, es.split) for es in plan.eval_sets}
    counts = {name: len(ds) for name, ds in datasets.items()}
    units = {
        name: dict(
            zip(
                ds.index["sample_id"].to_list(),
                [unit_key(g) for g in ds.index["group_id"].cast(pl.Utf8).to_list()],
            )
        )
        for name, ds in datasets.items()
    }
    scores: dict[str, dict[str, pl.DataFrame]] = {}  # eval set -> row -> per-scene scores
    needed = sorted({n for ts in plan.train_sets for n in ts.eval_sets})
    for name in needed:

        def base(name: str = name) -> tuple[list[str], dict[str, np.ndarray]]:
            log(f"eval baselines on {name} (n = {counts[name]})")
            res = evaluate(
                None,
                datasets[name],
                EvalSettings(batch_size=batch_size, metrics="all" if density else ACCURACY_SET),
                progress=False,
            )
            return res.sample_ids, {
                f"{m}|{k}": v for m in (CV, cv_k_name(6)) for k, v in res.per_sample[m].items()
            }

        frame = _scores(out, f"baselines__{name}", {}, base, rescore)
        for m in (CV, cv_k_name(6)):
            cols = [c for c in frame.columns if c.startswith(f"{m}|")]
            scores.setdefault(name, {})[m] = frame.select(
                "sample_id", *[pl.col(c).alias(c.split("|", 1)[1]) for c in cols]
            )
    tuning: dict[str, Any] = {}
    seed_scores: dict[str, dict[str, pl.DataFrame]] = {}
    for rec in records:
        ts = next(t for t in plan.train_sets if t.name == rec.train_set)
        model, _ = load_run(rec.run_dir)
        settings, tried = _run_settings(rec, ts, cache, out, model, options, log)
        if tried is not None:
            tuning[rec.name] = tried
        rec.inference = settings.to_json()
        trained = read_selection(Path(rec.run_dir))
        for name in ts.eval_sets:
            check_no_overlap(trained, datasets[name], what=f"{rec.name} on {name}")
            compute = functools.partial(
                _score_run, rec, model, settings, trained, datasets[name], name, options, log
            )
            seed_scores.setdefault(name, {})[rec.name] = _scores(
                out, f"{rec.name}__{name}", settings.to_json(), compute, rescore
            )
    return _aggregate(plan, records, scores, seed_scores, units, counts, tuning)


def _score_run(
    rec: RunRecord,
    model: GoalEncoder,
    settings: InferenceSettings,
    trained: set[str] | None,
    dataset: SampleSource,
    name: str,
    options: ProtocolOptions,
    log: Callable[[str], None],
) -> tuple[list[str], dict[str, np.ndarray]]:
    """Per-scene scores of one run on one eval set with its inference settings."""
    from gneva_model.evaluation.evaluate import EvalSettings, evaluate, gneva_predictor
    from gneva_model.evaluation.tuning import tempered

    log(f"eval {rec.name} on {name} ({settings.to_json()})")
    pred = gneva_predictor(
        model,
        settings.sampling(),
        density_temperature=settings.density_temperature,
        road_weight=settings.road_weight,
    )
    res = evaluate(
        None,
        dataset,
        EvalSettings(
            batch_size=options.eval_batch_size,
            metrics="all" if options.density else ACCURACY_SET,
            name=rec.name,
            trained_ids=trained,
        ),
        predictor=tempered(pred, settings.confidence_temperature),
        progress=False,
        baselines={},
    )
    if res.num_seen_in_training:
        raise GnevaError(f"{rec.name}: {res.warnings[0]} ({name})")
    return res.sample_ids, res.per_sample[rec.name]


def _means(frame: pl.DataFrame) -> dict[str, float]:
    """Column means over the finite per-scene values of one run's scores.

    The group statistics (calErr, area80_med: NaN per scene) are computed over the scenes as
    ``gneva eval`` does (:func:`~gneva_model.evaluation.density_metrics.group_statistic`).
    """
    from gneva_model.evaluation.density_metrics import group_statistic

    per = {
        c: frame[c].cast(pl.Float64).fill_null(math.nan).to_numpy()
        for c in frame.columns
        if c != "sample_id"
    }
    everyone = np.ones(frame.height, bool)
    out = {}
    for c, arr in per.items():
        stat = group_statistic(c, per, everyone)
        if stat is not None:
            out[c] = stat
            continue
        v = arr[np.isfinite(arr)]
        out[c] = float(v.mean()) if v.size else math.nan
    return out


def _aggregate(
    plan: ProtocolPlan,
    records: list[RunRecord],
    scores: dict[str, dict[str, pl.DataFrame]],
    seed_scores: dict[str, dict[str, pl.DataFrame]],
    units: dict[str, dict[str, str]],
    counts: dict[str, int],
    tuning: dict[str, Any],
) -> ProtocolEvaluation:
    from gneva_model.evaluation.intervals import (
        mean_std,
        paired_difference,
        relative_drop_difference,
    )

    mean_rows: dict[str, dict[str, dict[str, Any]]] = {}
    std_rows: dict[str, dict[str, dict[str, Any]]] = {}
    seed_rows: dict[str, dict[str, dict[str, Any]]] = {}
    avg: dict[str, dict[str, pl.DataFrame]] = {}  # eval set -> row -> seed-averaged scores
    for name, rows in scores.items():
        for row, frame in rows.items():
            mean_rows.setdefault(name, {})[row] = {**_means(frame), "count": frame.height}
    for name, runs in seed_scores.items():
        groups: dict[str, list[str]] = {}
        for rec in records:
            if rec.name in runs:
                groups.setdefault(f"{rec.train_set}__{rec.head}", []).append(rec.name)
                seed_rows.setdefault(name, {})[rec.name] = _means(runs[rec.name])
        for row, names in groups.items():
            per_seed = [seed_rows[name][n] for n in names]
            metrics = per_seed[0].keys()
            stats = {m: mean_std([d[m] for d in per_seed]) for m in metrics}
            mean_rows[name][row] = {
                **{m: v[0] for m, v in stats.items()},
                "count": runs[names[0]].height,
                "seeds": len(names),
            }
            std_rows.setdefault(name, {})[row] = {m: v[1] for m, v in stats.items()}
            stacked = pl.concat([runs[n] for n in names]).group_by("sample_id").mean()
            avg.setdefault(name, {})[row] = stacked.sort("sample_id")
    comparisons: list[dict[str, Any]] = []
    for ts in plan.train_sets:
        for name in ts.eval_sets:
            a = avg.get(name, {}).get(f"{ts.name}__gneva")
            b = avg.get(name, {}).get(f"{ts.name}__regression")
            if a is None or b is None:
                continue
            joined = a.join(b, on="sample_id", suffix="__b")
            groups_ = [units[name][s] for s in joined["sample_id"].to_list()]
            for metric in COMPARED_METRICS:
                iv = paired_difference(
                    joined[metric].to_numpy(), joined[f"{metric}__b"].to_numpy(), groups_
                )
                comparisons.append(
                    {"train_set": ts.name, "eval_set": name, "metric": metric, **iv.to_json()}
                )
    drops: list[dict[str, Any]] = []
    if plan.protocol == "cross-scenario":
        for es in plan.eval_sets:
            own = next((t for t in plan.train_sets if t.in_distribution == es.name), None)
            rows = avg.get(es.name, {})
            for other in plan.train_sets:
                if own is None or other is own:
                    continue
                keys = [f"{t}__{h}" for t in (other.name, own.name) for h in HEAD_NAMES]
                if not all(k in rows for k in keys):
                    continue
                frames = [rows[k].select("sample_id", MATRIX_METRIC) for k in keys]
                j = frames[0]
                for i, f in enumerate(frames[1:], 1):
                    j = j.join(f, on="sample_id", suffix=f"__{i}")
                cols = [MATRIX_METRIC, *[f"{MATRIX_METRIC}__{i}" for i in (1, 2, 3)]]
                ood_g, ood_r, id_g, id_r = (j[c].to_numpy() for c in cols)
                groups_ = [units[es.name][s] for s in j["sample_id"].to_list()]
                dg, dr, diff = relative_drop_difference(ood_g, id_g, ood_r, id_r, groups_)
                drops.append(
                    {
                        "direction": f"{other.name}→{es.name}",
                        "gneva": dg.to_json(),
                        "regression": dr.to_json(),
                        "gneva_minus_regression": diff.to_json(),
                    }
                )
    return ProtocolEvaluation(counts, mean_rows, std_rows, seed_rows, comparisons, drops, tuning)
