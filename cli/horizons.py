"""History and future lengths of ``gneva eval`` / ``gneva viz`` when run and cache differ.

A run predicts T future steps from H history steps (its ``config.json``). A cache of another
dataset may hold other lengths (Argoverse 1: H = 20; Argoverse 2: H = 50, T = 60). The commands
cut the samples to the run's lengths and say so on stderr (``notice: ...``), or take the lengths
given with ``--history-steps`` / ``--future-steps`` (README "Evaluate", docs/reliability.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import click
import polars as pl

from gneva_data.errors import ConfigError

if TYPE_CHECKING:
    from gneva_model.training.run_config import RunConfig

FUTURE_STEPS_HELP = (
    "Score (draw) the first N future steps [default: the run's T where the samples are "
    "longer, e.g. a T = 30 run on Argoverse 2's T = 60 samples]."
)


@dataclass(frozen=True)
class Horizons:
    """The history / future lengths a command opens the dataset with.

    Attributes:
        history_steps: Cut histories to this many steps (None: as stored).
        future_steps: Cut ground-truth futures to this many steps (None: as stored).
        notices: One line each, for stderr (what was cut and why).
    """

    history_steps: int | None
    future_steps: int | None
    notices: tuple[str, ...]


def _steps_range(index: pl.DataFrame, column: str, futures_only: bool) -> tuple[int, int] | None:
    """(shortest, longest) of an index column (over samples with a future when asked)."""
    if futures_only:
        index = index.filter(pl.col("has_future"))
    if index.height == 0 or column not in index.columns:
        return None
    return int(index[column].min()), int(index[column].max())  # type: ignore[arg-type]


def horizons(
    index: pl.DataFrame,
    config: RunConfig | None,
    *,
    history_option: int | None,
    future_option: int | None,
    cache: Path,
) -> Horizons:
    """Which lengths to open ``cache``'s samples (its ``index`` rows) with for a run.

    Histories: ``--history-steps``, else the run's H (a notice when the samples are longer).
    Futures: ``--future-steps``, else the run's T when the samples are longer (a notice);
    a run whose T is longer than the samples' is refused (it cannot be scored on them).

    Raises:
        ConfigError: The run's T exceeds the samples' without ``--future-steps``, or an
            option exceeds what the samples hold.
    """
    notices: list[str] = []
    history = history_option
    h_range = _steps_range(index, "history_steps", futures_only=False)
    run_h = None if config is None else config.history_steps
    if history is None and run_h is not None:
        history = run_h
        if h_range is not None and h_range[1] > run_h:
            notices.append(
                f"notice: histories cut to the run's {run_h} steps (the samples of {cache} have "
                f"up to {h_range[1]}); --history-steps N to choose"
            )
    if history is not None and h_range is not None and history > h_range[0]:
        raise ConfigError(
            f"{cache}: history_steps {history} is more than the shortest history of the "
            f"samples ({h_range[0]} steps); --history-steps N with N <= {h_range[0]}"
        )
    t_range = _steps_range(index, "future_steps", futures_only=True)
    run_t = None if config is None else config.future_steps
    future = future_option
    if future is not None:
        if t_range is not None and future > t_range[0]:
            raise ConfigError(
                f"--future-steps {future}: the samples of {cache} have only {t_range[0]} "
                "future steps"
            )
        if run_t is not None and future > run_t:
            raise ConfigError(
                f"--future-steps {future}: the run predicts only T = {run_t} future steps"
            )
        if t_range is not None and future < t_range[1]:
            notices.append(
                f"notice: futures cut to the first {future} of {t_range[1]} steps (--future-steps)"
            )
    elif run_t is not None and t_range is not None and t_range != (run_t, run_t):
        if t_range[0] < run_t:
            raise ConfigError(
                f"{cache}: the run predicts T = {run_t} future steps but samples have only "
                f"{t_range[0]}; pass --future-steps N (N <= {t_range[0]}) to score the first N"
            )
        future = run_t
        notices.append(
            f"notice: futures cut to the run's T = {run_t} steps (the samples of {cache} have "
            f"{t_range[1]}); --future-steps N to choose"
        )
    return Horizons(history, future, tuple(notices))


def echo_notices(h: Horizons) -> None:
    """Print the notices of ``h`` on stderr."""
    for line in h.notices:
        click.echo(line, err=True)
