"""The plain-text log of a training run: the plan, one line per interval, each epoch, a summary.

:class:`TrainLog` turns the records :mod:`gneva_model.training.train` writes to ``metrics.jsonl`` (and
its ``stage_start`` records, which are shown only) into lines for a
:class:`gneva_data.progress.Reporter`:

* ``plan:`` the budget plan (``--max-minutes``: measured step times, steps per stage) and at
  the start of each stage its steps, epochs, batch, warm-up and peak learning rate;
* in ``lines`` mode, a ``step`` line at most every ``interval_s`` seconds (and the stage's
  first step): stage, epoch, step / planned, every loss term, lr, samples/s, the stage's ETA;
* one line per epoch (train loss, validation loss), one per stage end and a ``summary:`` line
  (steps of each stage, wall time, last losses, the run folder).

In ``bars`` mode the step lines are left to the progress bars; in ``quiet`` mode nothing is
written.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gneva_data.progress import ProgressMode, Reporter, format_duration, format_value

#: Record keys that are not loss terms (everything else numeric in a step record is one).
_NOT_TERMS = frozenset(
    {"event", "stage", "epoch", "stage_step", "global_step", "lr", "time_s", "planned_steps"}
)


@dataclass
class _StageState:
    planned: int
    epochs: int
    samples_per_step: int
    start_step: int
    start_time_s: float
    last_terms: dict[str, float] = field(default_factory=dict)
    last_epoch_loss: float | None = None
    steps_done: int = 0
    wall_s: float = 0.0


@dataclass
class TrainLog:
    """Writes a training run's human-readable log (see the module docstring).

    Attributes:
        reporter: Where lines go and in which mode.
        run: The run folder (named in the summary).
    """

    reporter: Reporter
    run: Path
    stages: dict[str, _StageState] = field(default_factory=dict)
    _last_line_s: float | None = None

    def __call__(self, record: dict[str, Any]) -> None:
        """Show one record (a ``metrics.jsonl`` record, or ``stage_start``)."""
        if self.reporter.quiet:
            return
        handler = getattr(self, f"_on_{record.get('event')}", None)
        if handler is not None:
            handler(record)

    # ------------------------------------------------------------------ events
    def _on_budget(self, r: dict[str, Any]) -> None:
        self.reporter.line(
            f"plan: budget {format_value(r['minutes'])} min; measured "
            f"{r['spatial_step_s']:.3f} s per stage-1 step, {r['trajectory_step_s']:.3f} s per "
            f"stage-2 step (probe {r['probe_s']:.1f} s); stage 1: {r['spatial_steps']} steps "
            f"until {format_duration(r['spatial_deadline_s'])}, stage 2: "
            f"{r['trajectory_steps']} steps until {format_duration(r['trajectory_deadline_s'])}"
        )

    def _on_budget_stage2(self, r: dict[str, Any]) -> None:
        self.reporter.line(
            f"plan: stage 2 re-fitted to the time left: {r['trajectory_steps']} steps"
        )

    def _on_stage_start(self, r: dict[str, Any]) -> None:
        spe = max(int(r["steps_per_epoch"]), 1)
        self.stages[r["stage"]] = _StageState(
            planned=int(r["planned_steps"]),
            epochs=int(r["epochs"]),
            samples_per_step=int(r["batch_size"]) * int(r.get("world_size", 1)),
            start_step=int(r["stage_step"]),
            start_time_s=float(r["time_s"]),
        )
        resumed = f", resumed at step {r['stage_step']}" if r["stage_step"] else ""
        self.reporter.line(
            f"plan: {r['stage']}: {r['planned_steps']} steps ({r['epochs']} epochs of {spe} "
            f"steps, batch {r['batch_size']} x {r.get('world_size', 1)} processes), warm-up "
            f"{r['warmup_steps']} steps, peak lr {format_value(r['lr'])}{resumed}"
        )

    def _on_step(self, r: dict[str, Any]) -> None:
        st = self.stages.get(r["stage"])
        terms = {
            k: float(v)
            for k, v in r.items()
            if k not in _NOT_TERMS and isinstance(v, (int, float)) and not isinstance(v, bool)
        }
        if st is not None:
            st.last_terms = terms
        if self.reporter.mode is not ProgressMode.LINES:
            return
        now = float(r["time_s"])
        first = st is not None and int(r["stage_step"]) == st.start_step + 1
        if (
            not first
            and self._last_line_s is not None
            and now - self._last_line_s < self.reporter.interval_s
        ):
            return
        self._last_line_s = now
        parts = [f"{r['stage']}"]
        rate_text, eta_text = "", ""
        if st is not None:
            parts.append(f"epoch {int(r['epoch']) + 1}/{st.epochs}")
            parts.append(f"step {r['stage_step']}/{st.planned}")
            done = int(r["stage_step"]) - st.start_step
            dt = now - st.start_time_s
            if done > 0 and dt > 0:
                rate_text = f"{done * st.samples_per_step / dt:.1f} samples/s"
                eta_text = f"ETA {format_duration((st.planned - int(r['stage_step'])) * dt / done)}"
        else:
            parts.append(f"step {r['stage_step']}")
        parts.extend(f"{k} {format_value(v)}" for k, v in terms.items())
        parts.append(f"lr {float(r['lr']):.3g}")
        parts.extend(p for p in (rate_text, eta_text) if p)
        self.reporter.line("step: " + ", ".join(parts))

    def _on_epoch(self, r: dict[str, Any]) -> None:
        st = self.stages.get(r["stage"])
        if st is not None:
            st.last_epoch_loss = float(r["train_loss"])
        of = f"/{st.epochs}" if st is not None else ""
        text = f"epoch: {r['stage']} {int(r['epoch']) + 1}{of}, train_loss {r['train_loss']:.4g}"
        if "val_loss" in r:
            text += f", val_loss {r['val_loss']:.4g}"
        if "partial_batches" in r:
            text += f" (partial: {r['partial_batches']} batches)"
        self.reporter.line(text + f", elapsed {format_duration(float(r['time_s']))}")

    def _on_deadline(self, r: dict[str, Any]) -> None:
        self.reporter.line(
            f"deadline: {r['stage']} stopped at its deadline after {r['stage_step']} of "
            f"{r['planned_steps']} planned steps"
        )

    def _on_stage_end(self, r: dict[str, Any]) -> None:
        st = self.stages.get(r["stage"])
        wall = ""
        if st is not None:
            st.steps_done = int(r["stage_step"])
            st.wall_s = float(r["time_s"]) - st.start_time_s
            wall = f" in {format_duration(st.wall_s)}"
        self.reporter.line(
            f"stage: {r['stage']} done: {r['stage_step']} of {r['planned_steps']} planned "
            f"steps{wall}"
        )

    def _on_stopped(self, r: dict[str, Any]) -> None:
        self.reporter.line(
            f"stopped: max_steps reached at global step {r['global_step']} ({r['stage']}); "
            f"continue with gneva train --resume --out {self.run}"
        )

    def _on_finished(self, r: dict[str, Any]) -> None:
        parts = []
        for name, st in self.stages.items():
            loss = st.last_epoch_loss
            loss_text = "" if loss is None else f", last epoch loss {loss:.4g}"
            parts.append(f"{name} {st.steps_done} steps in {format_duration(st.wall_s)}{loss_text}")
        self.reporter.line(
            f"summary: {r['global_step']} steps in {format_duration(float(r['time_s']))}"
            + (f" ({'; '.join(parts)})" if parts else "")
            + f"; run: {self.run}"
        )
