"""INTERACTION single-agent submission CSVs (INTERPRET challenge layout).

One file per location, ``<LOCATION>_sub.csv``, with the header of the official example
(``submission_example/DR_CHN_Merging_ZS0_sub.csv``)::

    case_id,track_id,frame_id,timestamp_ms,agent_type,track_to_predict,x1,y1,...,xK,yK

one row per future frame per target, world coordinates (metres, the map's x/y frame), modes
ordered by decreasing confidence (mode 1 = most confident). The example has no confidence
columns, so none are written. ``case_id`` and ``track_id`` come from the sample id
``{dataset}/{split}/{location}/{case_id}/{track_id}``; ``case_id`` is written as in the raw
case files (a float, ``1.0``). Frame ids continue after the last history frame: INTERACTION cases
have history frames 1..10, so the future is 11..40 and ``timestamp_ms = 100 × frame_id``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np
import polars as pl
import torch

from gneva_data._io import atomic_path
from gneva_data.batch import BatchLike
from gneva_data.errors import GnevaError
from gneva_data.progress import Reporter, as_reporter
from gneva_data.sample import Sample
from gneva_model.evaluation.batches import ModelOutput, Predictor, SampleSource, as_numpy

if TYPE_CHECKING:
    from torch.utils.data import Dataset
from gneva_data.types import AgentType

#: Fixed leading columns of the submission layout.
ID_COLUMNS = ("case_id", "track_id", "frame_id", "timestamp_ms", "agent_type", "track_to_predict")
#: Last history frame of an INTERACTION case (history frames 1..10).
INTERACTION_LAST_HISTORY_FRAME = 10
FRAME_DT_MS = 100
#: AgentType → the ``agent_type`` strings of the INTERACTION files.
AGENT_TYPE_NAMES = {
    AgentType.VEHICLE: "car",
    AgentType.PEDESTRIAN: "pedestrian/bicycle",
    AgentType.CYCLIST: "pedestrian/bicycle",
    AgentType.UNKNOWN: "car",
}


def submission_header(k: int) -> list[str]:
    """Column names for K modes: the id columns then ``x1, y1, ..., xK, yK``."""
    return [*ID_COLUMNS, *(f"{c}{i}" for i in range(1, k + 1) for c in ("x", "y"))]


@dataclass(frozen=True)
class SampleKey:
    """Ids parsed from a sample id ``{dataset}/{split}/{location}/{case_id}/{track_id}``."""

    location: str
    case_id: str
    track_id: str

    @classmethod
    def parse(cls, sample_id: str) -> SampleKey:
        """Split a sample id into its location, case and track ids.

        Raises:
            GnevaError: the id does not have five ``/``-separated parts.
        """
        parts = sample_id.split("/")
        if len(parts) != 5:
            raise GnevaError(
                f"submission: sample id {sample_id!r} does not have the form "
                "{dataset}/{split}/{location}/{case_id}/{track_id}"
            )
        return cls(location=parts[2], case_id=parts[3], track_id=parts[4])


_np = as_numpy


def _case_id_text(case_id: str) -> str:
    try:
        return f"{float(case_id):.1f}" if float(case_id).is_integer() else case_id
    except ValueError:
        return case_id


def prediction_frame(
    batch: BatchLike,
    prediction: ModelOutput,
    *,
    last_history_frame: int = INTERACTION_LAST_HISTORY_FRAME,
) -> pl.DataFrame:
    """Submission rows of one batch (all its targets), plus a ``location`` column.

    Args:
        batch: Batch (gneva_data/batch.py layout); uses sample_id, origin_xy, heading_rad,
            agent_type.
        prediction: Has ``trajectories`` (B, K, T, 2) target frame and ``goal_confidence``
            (B, K); modes are reordered by decreasing confidence.
        last_history_frame: Frame id of the last observed step (10 for INTERACTION cases).

    Returns:
        DataFrame with ``location`` then the :func:`submission_header` columns, B × T rows.
    """
    from gneva_model.evaluation.predict import to_world

    traj = prediction.trajectories
    traj_t = traj if isinstance(traj, torch.Tensor) else torch.as_tensor(np.asarray(traj))
    world = _np(to_world(traj_t, batch)).astype(np.float64)  # (B, K, T, 2)
    conf = _np(prediction.goal_confidence).astype(np.float64)  # (B, K)
    b, k, t, _ = world.shape
    order = np.argsort(-conf, axis=1, kind="stable")  # (B, K)
    world = np.take_along_axis(world, order[:, :, None, None], axis=1)
    keys = [SampleKey.parse(s) for s in batch["sample_id"]]
    target_type = _np(batch["agent_type"])[:, 0].astype(np.int64)
    type_names = [AGENT_TYPE_NAMES[AgentType.from_code(int(c))] for c in target_type]

    frames = last_history_frame + 1 + np.arange(t)  # (T,)
    cols: dict[str, Any] = {
        "location": np.repeat([key.location for key in keys], t),
        "case_id": np.repeat([_case_id_text(key.case_id) for key in keys], t),
        "track_id": np.repeat([key.track_id for key in keys], t),
        "frame_id": np.tile(frames, b).astype(np.int64),
        "timestamp_ms": (np.tile(frames, b) * FRAME_DT_MS).astype(np.int64),
        "agent_type": np.repeat(type_names, t),
        "track_to_predict": np.ones(b * t, dtype=np.int64),
    }
    # (B, K, T, 2) → (B, T, K, 2) → (B*T, K*2) giving x1, y1, x2, y2, ...
    xy = world.transpose(0, 2, 1, 3).reshape(b * t, k * 2)
    for j, name in enumerate(submission_header(k)[len(ID_COLUMNS) :]):
        cols[name] = xy[:, j]
    return pl.DataFrame(cols)


def write_submission(
    predictions: Iterable[tuple[BatchLike, ModelOutput]],
    out_dir: Path,
    *,
    last_history_frame: int = INTERACTION_LAST_HISTORY_FRAME,
) -> list[Path]:
    """Write ``<LOCATION>_sub.csv`` files from (batch, prediction) pairs over a dataset.

    Args:
        predictions: Pairs of a batch and the model output for it (see :func:`prediction_frame`).
        out_dir: Output folder (created).
        last_history_frame: Frame id of the last observed step.

    Returns:
        The written files, sorted by location.
    """
    parts = [prediction_frame(b, p, last_history_frame=last_history_frame) for b, p in predictions]
    if not parts:
        raise GnevaError("submission: no predictions to write (empty dataset?)")
    widths = {p.width for p in parts}
    if len(widths) != 1:
        raise GnevaError(f"submission: batches have different numbers of modes ({widths})")
    df = pl.concat(parts)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    for location in sorted(df["location"].unique().to_list()):
        path = out_dir / f"{location}_sub.csv"
        with atomic_path(path) as tmp:
            rows = df.filter(pl.col("location") == location).drop("location")
            rows.write_csv(tmp, float_precision=6)
        written.append(path)
    return written


def iter_predictions(
    predictor: Predictor,
    dataset: SampleSource,
    *,
    batch_size: int = 64,
    collate_fn: Callable[[list[Sample]], BatchLike] | None = None,
    progress: bool | Reporter = False,
) -> Iterator[tuple[BatchLike, ModelOutput]]:
    """(batch, predictor(batch)) over a dataset in order, for :func:`write_submission`."""
    from gneva_model.evaluation.evaluate import default_collate

    loader: torch.utils.data.DataLoader[Sample] = torch.utils.data.DataLoader(
        cast("Dataset[Sample]", dataset),
        batch_size=batch_size,
        shuffle=False,
        collate_fn=collate_fn if collate_fn is not None else default_collate(dataset),
    )
    total = math.ceil(len(dataset) / batch_size)
    for batch in as_reporter(progress).iterate(loader, total, "predict", "batch"):
        yield batch, predictor(batch)
