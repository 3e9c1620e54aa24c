"""`gneva demo`: the whole pipeline on generated data (synth → prep → split → train → eval → viz).

Also the interpretability check where the truth is known: on the synthetic intersection, the
probability mass that the posterior predictive puts on each manoeuvre (left / straight /
right) is compared with the generator's probabilities.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from gneva_data.errors import ConfigError
from gneva_data.progress import Reporter

if TYPE_CHECKING:
    from gneva_data.dataset import GnevaDataset
    from gneva_data.synth.geometry import SynthRoute as Route

#: Synthetic intersection location written by :func:`gneva_data.synth.write_interaction`.
INTERSECTION = "SY_SYN_Intersection_IX"
#: Map crop radius of the demo caches (m).
DEMO_MAP_RADIUS_M = 30.0
#: A goal counts as committed to a manoeuvre this far past the routes' decision point (m).
COMMIT_MARGIN_M = 3.0
#: ... and at most this far from the route's centreline (m).
ROUTE_TOLERANCE_M = 3.0


@dataclass
class ManoeuvreMass:
    """One row of the interpretability table (all approaches of the intersection pooled)."""

    manoeuvre: str
    generator_probability: float
    empirical_frequency: float
    predicted_mass: float


@dataclass
class ExitMassReport:
    """True vs predicted probability mass per manoeuvre at the synthetic intersection.

    Attributes:
        rows: One per manoeuvre.
        num_samples: Held-out samples used: the target is before the decision point at step H
            and its ground-truth goal is committed to a manoeuvre.
        mean_undecided_mass: Mean predicted mass that falls on no committed manoeuvre
            (before the decision point or off the routes).
        num_draws: Posterior-predictive draws per sample.
        sample_ids: The held-out samples used.
    """

    rows: list[ManoeuvreMass]
    num_samples: int
    mean_undecided_mass: float
    num_draws: int
    sample_ids: list[str] = field(default_factory=list)

    def to_markdown(self) -> str:
        """The table (generator probability, empirical frequency, predicted mass) and a note."""
        lines = [
            "| manoeuvre | generator P | empirical frequency (held-out targets) | predicted mass |",
            "|---|---|---|---|",
        ]
        for r in self.rows:
            lines.append(
                f"| {r.manoeuvre} | {r.generator_probability:.3f} | "
                f"{r.empirical_frequency:.3f} | {r.predicted_mass:.3f} |"
            )
        lines.append(
            f"\n{self.num_samples} held-out targets before the decision point at step H; "
            f"{self.num_draws} posterior-predictive draws each; predicted mass renormalised over "
            f"the three manoeuvres (mean mass on none of them: {self.mean_undecided_mass:.3f})."
        )
        return "\n".join(lines)


@dataclass
class DemoReport:
    """What `gneva demo` produced."""

    out_dir: Path
    raw: Path
    cache: Path
    run: Path
    figure: Path
    metrics_json: Path
    eval_markdown: str
    exit_mass: ExitMassReport | None
    stage_seconds: dict[str, float] = field(default_factory=dict)

    @property
    def wall_s(self) -> float:
        """Total wall time of the demo stages, seconds."""
        return float(sum(self.stage_seconds.values()))


def _route_points(location_scene: str = "intersection") -> list[Route]:
    from gneva_data.synth import INTERACTION_PLACEMENT, build_scene

    ox, oy, rot = INTERACTION_PLACEMENT[location_scene]
    return list(build_scene(location_scene, (ox, oy), rot).routes)


def classify_manoeuvre(
    routes: list[Route], approach: str, xy_world: np.ndarray, *, margin_m: float = COMMIT_MARGIN_M
) -> np.ndarray:
    """Manoeuvre of each world point (N, 2) coming from ``approach``.

    The nearest of the approach's routes if the point is past that route's decision point
    (plus ``margin_m``) and within ``ROUTE_TOLERANCE_M`` of it, else ``"undecided"``.
    """
    from gneva_data.synth import ROUTE_STEP_M

    cand = [r for r in routes if r.approach == approach]
    pts = np.asarray(xy_world, np.float64).reshape(-1, 2)
    best_d = np.full(len(pts), np.inf)
    best = np.full(len(pts), -1)
    best_s = np.zeros(len(pts))
    for j, r in enumerate(cand):
        poly = r.polyline_xy
        d2 = ((pts[:, None, :] - poly[None, :, :]) ** 2).sum(-1)  # (N, M)
        idx = d2.argmin(1)
        d = np.sqrt(d2[np.arange(len(pts)), idx])
        closer = d < best_d
        best_d = np.where(closer, d, best_d)
        best = np.where(closer, j, best)
        best_s = np.where(closer, idx * ROUTE_STEP_M, best_s)
    names = np.array([r.manoeuvre for r in cand] + ["undecided"])
    decision = np.array([r.decision_s_m for r in cand] + [np.inf])
    ok = (best >= 0) & (best_d <= ROUTE_TOLERANCE_M) & (best_s > decision[best] + margin_m)
    return np.where(ok, names[best], "undecided")


def exit_mass_report(
    model: torch.nn.Module,
    cache: Path,
    truth_path: Path,
    *,
    split: str | None = "val",
    num_draws: int = 2000,
    seed: int = 0,
) -> ExitMassReport:
    """Predicted vs generator probabilities per manoeuvre at the synthetic intersection.

    Uses the targets of ``split`` (``None``: every sample of the cache) that at step H are
    still before the point where the intersection's routes separate, and whose ground-truth
    goal (3 s later) is committed to a manoeuvre.
    """
    from gneva_data.dataset import GnevaDataset
    from gneva_data.synth import SynthManifest
    from gneva_model.evaluation.predict import to_world
    from gneva_model.nn.distributions import posterior_predictive

    truth = SynthManifest.read(truth_path).locations[INTERSECTION]
    routes = _route_points()
    ds = GnevaDataset(cache, split)
    index = ds.index
    rows = np.flatnonzero((index["location"] == INTERSECTION).to_numpy())
    chosen: list[int] = []
    approaches: list[str] = []
    manoeuvres: list[str] = []
    for i in rows:
        s = ds[int(i)]
        track = s.target_track_id
        approach = truth.track_approaches.get(track)
        if approach is None or s.target_future_xy is None or s.target_future_valid is None:
            continue
        if not s.target_future_valid[-1]:
            continue
        origin = np.asarray(s.origin_xy)[None]
        if classify_manoeuvre(routes, approach, origin, margin_m=-1.0)[0] != "undecided":
            continue  # already past the decision point at step H
        goal_world = s.transform.points_to_world(s.target_future_xy[-1:])
        m = classify_manoeuvre(routes, approach, goal_world)[0]
        if m == "undecided":
            continue
        chosen.append(int(i))
        approaches.append(approach)
        manoeuvres.append(str(m))
    names = ["left", "straight", "right"]
    if not chosen:
        raise ConfigError(f"no usable {INTERSECTION} targets in split {split!r} of {cache}")
    torch.manual_seed(seed)
    mass = np.zeros((len(chosen), len(names) + 1))
    model.eval()
    with torch.no_grad():
        for start in range(0, len(chosen), 64):
            idx = chosen[start : start + 64]
            batch = ds.collate_fn([ds[j] for j in idx])
            mix = posterior_predictive(model(batch))
            draws_world = to_world(mix.sample(num_draws), batch).numpy()
            for b, j in enumerate(range(start, start + len(idx))):
                m = classify_manoeuvre(routes, approaches[j], draws_world[b])
                for k, name in enumerate([*names, "undecided"]):
                    mass[j, k] = float(np.mean(m == name))
    committed = mass[:, :3].sum(1, keepdims=True)
    renorm = np.where(committed > 0, mass[:, :3] / np.maximum(committed, 1e-12), np.nan)
    gen = {  # generator probability per manoeuvre, averaged over the samples' approaches
        name: float(
            np.mean([truth.exit_probs[a][truth.manoeuvre_exits[a][name]] for a in approaches])
        )
        for name in names
    }
    emp = {name: float(np.mean(np.array(manoeuvres) == name)) for name in names}
    return ExitMassReport(
        rows=[
            ManoeuvreMass(name, gen[name], emp[name], float(np.nanmean(renorm[:, k])))
            for k, name in enumerate(names)
        ],
        num_samples=len(chosen),
        mean_undecided_mass=float(mass[:, 3].mean()),
        num_draws=num_draws,
        sample_ids=[str(ds.sample_id(i)) for i in chosen],
    )


def _prep_case_files(raw: Path, cache: Path, progress: bool | Reporter) -> Any:
    """Cache of a synthetic release's case files (its recordings hold the same cases)."""
    from gneva_data.cache.prep import prep

    return prep(
        "interaction",
        raw,
        cache,
        splits=("train", "val"),
        map_radius_m=DEMO_MAP_RADIUS_M,
        workers=1,
        progress=progress,
        adapter_options={"include_recordings": False},
    )


@dataclass(frozen=True)
class DemoOptions:
    """What the demo generates and trains (one options value).

    Attributes:
        minutes: Wall-time budget of the whole demo; training gets what the other steps leave.
        seed: Seed of the generator and of training.
        num_vehicles: Vehicles per synthetic location.
        hidden_size: Model width (the paper's 128 is slower to train on a CPU).
        batch_size: Training batch size.
        epochs: (spatial, trajectory) epochs instead of the time budget: a run whose result
            does not depend on how busy the machine is (tests).
    """

    minutes: float = 8.0
    seed: int = 0
    num_vehicles: int = 120
    hidden_size: int = 64
    batch_size: int = 64
    epochs: tuple[int, int] | None = None


def run_demo(
    out: Path,
    options: DemoOptions = DemoOptions(),
    *,
    progress: bool | Reporter = True,
    echo: Callable[[str], None] = print,
) -> DemoReport:
    """Generate data, then prep → split → train → eval → viz into ``out``.

    Args:
        out: Output folder (raw/, cache/, run/, eval.json, eval.md, figure.png, demo.json).
        options: Budget, seed, data size and model (:class:`DemoOptions`).
        progress: Show progress bars.
        echo: Where status lines go.
    """
    from gneva_data.dataset import GnevaDataset
    from gneva_data.synth import write_interaction
    from gneva_model.training.checkpoint import load_run

    o = options
    minutes, seed, num_vehicles = o.minutes, o.seed, o.num_vehicles

    if minutes <= 0:
        raise ConfigError(f"--minutes must be > 0, found {minutes}")
    clock = _StageClock(echo)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    raw, cache, run = out / "raw", out / "cache", out / "run"

    with clock.stage("generate synthetic INTERACTION-format data"):
        if not (raw / "synth_truth.json").exists():
            write_interaction(raw, num_vehicles=num_vehicles, seed=seed)
    with clock.stage("prep + split"):
        _prep_and_split(raw, cache, progress, echo)
    with clock.stage("train"):
        _train_run(cache, run, o, clock, progress)
    with clock.stage("eval"):
        model, _ = load_run(run)
        val_ds = GnevaDataset(cache, "val")
        metrics_json, markdown = _evaluate_run(model, val_ds, out, progress)
        exit_mass, fresh_cache = _held_out_exit_mass(model, out, num_vehicles, seed)
    with clock.stage("viz"):
        figure = out / "figure.png"
        sample_id = _render_figure(model, exit_mass, fresh_cache, val_ds, figure)

    demo = DemoReport(
        out_dir=out,
        raw=raw,
        cache=cache,
        run=run,
        figure=figure,
        metrics_json=metrics_json,
        eval_markdown=markdown,
        exit_mass=exit_mass,
        stage_seconds=clock.seconds,
    )
    _write_summary(demo, sample_id)
    return demo


class _StageClock:
    """Wall time of each demo stage (``seconds``), echoed as ``[demo] <stage>: <s> s``.

    Args:
        echo: Where the status lines go.
    """

    def __init__(self, echo: Callable[[str], None]) -> None:
        self.echo = echo
        self.seconds: dict[str, float] = {}
        self._start = time.perf_counter()

    @property
    def elapsed_s(self) -> float:
        """Seconds since the clock was made."""
        return time.perf_counter() - self._start

    @contextmanager
    def stage(self, name: str) -> Iterator[None]:
        """Time the body as stage ``name`` (not recorded when it raises)."""
        t0 = time.perf_counter()
        yield
        self.seconds[name] = time.perf_counter() - t0
        self.echo(f"[demo] {name}: {self.seconds[name]:.1f} s")


def _prep_and_split(
    raw: Path, cache: Path, progress: bool | Reporter, echo: Callable[[str], None]
) -> None:
    """The demo cache of ``raw`` and its ``{label}_val`` splits."""
    from gneva_data.splits import write_split

    report = _prep_case_files(raw, cache, progress)
    echo(
        f"[demo] cache {cache}: {report.samples_written} samples, "
        f"{report.inputs_rejected} inputs rejected"
    )
    for label in ("intersection", "roundabout", "merging"):
        write_split(cache, f"{label}_val", scenario=label, from_split="val")


def _train_run(
    cache: Path,
    run: Path,
    options: DemoOptions,
    clock: _StageClock,
    progress: bool | Reporter,
) -> None:
    """Train the demo model into ``run`` (``options.epochs``, else what the budget leaves).

    The budget: ``options.minutes`` less the time spent so far (``clock``) and a reserve for
    the later stages, at least 30 s. A finished run already in ``run`` is reused; an
    unfinished one is removed first.
    """
    minutes, hidden_size, batch_size = options.minutes, options.hidden_size, options.batch_size
    seed, epochs = options.seed, options.epochs
    from gneva_data.dataset import GnevaDataset
    from gneva_model.config import GnevaConfig, TrainConfig
    from gneva_model.training.train import TrainOptions, train

    train_ds = GnevaDataset(cache, "train")
    model_config = GnevaConfig(hidden_size=hidden_size)
    reserve_s = 75.0  # eval + exit analysis + figure
    budget_s = max(30.0, minutes * 60.0 - clock.elapsed_s - reserve_s)
    steps_per_epoch = math.ceil(len(train_ds) / batch_size)
    echo = clock.echo
    if epochs:
        echo(
            f"[demo] training: {len(train_ds)} samples, fixed epochs {epochs[0]} + {epochs[1]} "
            f"({(epochs[0] + epochs[1]) * steps_per_epoch} steps of batch {batch_size})"
        )
    else:
        echo(
            f"[demo] training: {len(train_ds)} samples, budget {budget_s:.0f} s "
            "(gneva train --max-minutes: step times measured, both stages fitted to the budget)"
        )
    train_config = TrainConfig(
        max_minutes=None if epochs else budget_s / 60.0,
        epochs=epochs[0] if epochs else 36,
        trajectory_epochs=epochs[1] if epochs else None,
        batch_size=batch_size,
        warmup_steps=min(1000, max(1, steps_per_epoch)),
        seed=seed,
    )
    if run.exists() and (run / "checkpoints" / "final.pt").exists():
        echo(f"[demo] reusing the trained run in {run}")
        return
    if run.exists():
        import shutil

        shutil.rmtree(run)
    train(
        cache,
        run,
        TrainOptions(model_config=model_config, train_config=train_config, progress=progress),
        split="train",
    )


def _evaluate_run(
    model: torch.nn.Module, val_ds: GnevaDataset, out: Path, progress: bool | Reporter
) -> tuple[Path, str]:
    """Metrics of the model on the val split per label: (out/eval.json, the markdown tables).

    The markdown also goes to out/eval.md.
    """
    from gneva_model.evaluation.evaluate import EvalSettings, evaluate

    settings = EvalSettings(by="label", metrics="interaction", split="val")
    result = evaluate(model, val_ds, settings, progress=progress)
    metrics_json = out / "eval.json"
    metrics_json.write_text(json.dumps(result.to_json(), indent=2))
    markdown = result.to_markdown()
    (out / "eval.md").write_text(markdown)
    return metrics_json, markdown


def _held_out_exit_mass(
    model: torch.nn.Module, out: Path, num_vehicles: int, seed: int
) -> tuple[ExitMassReport, Path]:
    """The interpretability check on fresh, held-out traffic: (its report, its cache).

    A new intersection recording drawn with another seed (every target of it is unseen).
    """
    from gneva_data.synth import write_interaction

    fresh_raw, fresh_cache = out / "raw_fresh_intersection", out / "cache_fresh_intersection"
    if not (fresh_raw / "synth_truth.json").exists():
        write_interaction(
            fresh_raw, scenes=("intersection",), num_vehicles=3 * num_vehicles, seed=seed + 1
        )
    _prep_case_files(fresh_raw, fresh_cache, progress=False)
    exit_mass = exit_mass_report(model, fresh_cache, fresh_raw / "synth_truth.json", split=None)
    return exit_mass, fresh_cache


def _render_figure(
    model: torch.nn.Module,
    exit_mass: ExitMassReport,
    fresh_cache: Path,
    val_ds: GnevaDataset,
    figure: Path,
) -> str:
    """Draw the demo figure; returns the sample drawn.

    A held-out intersection target before the decision point (the multi-modal case), else
    the first val sample.
    """
    from gneva_data.dataset import GnevaDataset
    from gneva_model.export.viz import render_sample

    if exit_mass.sample_ids:
        sample_id = exit_mass.sample_ids[len(exit_mass.sample_ids) // 2]
        render_sample(model, GnevaDataset(fresh_cache), sample_id, figure)
    else:
        sample_id = str(val_ds.sample_id(0))
        render_sample(model, val_ds, sample_id, figure)
    return sample_id


def _write_summary(demo: DemoReport, sample_id: str) -> None:
    """out/demo.json: stage times, wall time, the figure and its sample, the exit-mass table."""
    exit_mass = demo.exit_mass
    summary = {
        "stage_seconds": demo.stage_seconds,
        "wall_s": demo.wall_s,
        "figure": str(demo.figure),
        "sample_id": sample_id,
        "exit_mass": None if exit_mass is None else asdict(exit_mass),
    }
    (demo.out_dir / "demo.json").write_text(json.dumps(summary, indent=2))
