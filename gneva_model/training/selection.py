"""The run directory's training selection and the check before a new run (selection files).

``RUN/train_selection.parquet`` lists the sample ids a run was trained on (written by
:func:`gneva_model.training.train.train`, read by ``gneva eval`` and the protocols to warn about
or refuse scored samples the run has seen); :func:`check_new_run_dir` refuses to start a run in
a folder of the user's files.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import polars as pl

from gneva_data._io import atomic_path, is_tmp_path
from gneva_data.cache.layout import read_parquet_safely, write_parquet_sealed
from gneva_data.errors import ConfigError
from gneva_model.training.checkpoint import CHECKPOINT_DIR, CONFIG_NAME, METRICS_NAME

#: Index ``split`` values that are evaluation data (refused in a training selection by default).
EVAL_SPLIT_VALUES = ("val", "test")
#: The run file listing the training selection's sample ids (Parquet, one ``sample_id`` column).
SELECTION_NAME = "train_selection.parquet"


def write_selection(run: Path, sample_ids: np.ndarray) -> Path:
    """Write the training selection's sample ids to ``run/SELECTION_NAME`` (atomically)."""
    path = run / SELECTION_NAME
    frame = pl.DataFrame({"sample_id": pl.Series(sample_ids, dtype=pl.String)})
    with atomic_path(path) as tmp:
        write_parquet_sealed(frame, tmp)  # checksummed: a damaged file is an error when read
    return path


#: What a run directory may hold before its config.json exists (an earlier attempt that
#: stopped early), besides TensorBoard's ``events.out.tfevents.*``: anything else makes
#: :func:`check_new_run_dir` refuse the folder. ("budget.json" is :data:`BUDGET_NAME`.)
RUN_FILE_NAMES = frozenset(
    {CONFIG_NAME, METRICS_NAME, CHECKPOINT_DIR, SELECTION_NAME, "budget.json", "schedule.json"}
)
_TENSORBOARD_PREFIX = "events.out.tfevents."


def check_new_run_dir(out: Path) -> None:
    """Refuse to start a run in a non-empty folder that is not a gneva run (the user's files).

    Raises:
        ConfigError: ``out`` is a file, or a folder with entries other than run files
            (:data:`RUN_FILE_NAMES`, temporary files of an interrupted write).
    """
    if not out.exists():
        return
    if not out.is_dir():
        raise ConfigError(f"{out}: --out is a file, not a run directory")
    foreign = sorted(
        p.name
        for p in out.iterdir()
        if p.name not in RUN_FILE_NAMES
        and not p.name.startswith(_TENSORBOARD_PREFIX)
        and not is_tmp_path(p)
    )
    if foreign:
        shown = ", ".join(foreign[:5]) + (
            f" and {len(foreign) - 5} more" if len(foreign) > 5 else ""
        )
        raise ConfigError(
            f"{out}: not empty and not a gneva run (it holds {shown}); train into a new or "
            "empty folder (--out)"
        )


def read_selection(run: Path) -> set[str] | None:
    """The sample ids a run was trained on, or None for a run without the file."""
    path = Path(run) / SELECTION_NAME
    if not path.is_file():
        return None
    return set(read_parquet_safely(path, columns=["sample_id"])["sample_id"].to_list())
