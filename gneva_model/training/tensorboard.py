"""TensorBoard scalars of a training run, beside ``metrics.jsonl`` (optional extra).

``gneva train`` forwards every record it appends to ``RUN/metrics.jsonl`` to
:class:`TensorBoardScalars`, which writes an event file into ``RUN/`` (``tensorboard --logdir
RUN`` or a folder of runs). Scalars, with the record's ``global_step`` as the step:

* ``"step"`` records: every numeric field (the loss terms, ``lr``) as ``{stage}/{field}``,
  e.g. ``spatial/loss``, ``spatial/lr``, ``trajectory/loss``;
* ``"epoch"`` records: ``train_loss`` / ``val_loss`` (and any other numeric field) as
  ``{stage}/epoch/{field}``, e.g. ``spatial/epoch/val_loss``.

The counters (:data:`COUNTER_FIELDS`) are the axes, not scalars. Other events (budget,
deadline, stage_end, …) stay in ``metrics.jsonl`` only. Without the ``tensorboard`` package
(``pip install gneva[tensorboard]``) the writer is a no-op.
"""

from __future__ import annotations

import atexit
import math
from pathlib import Path
from typing import Any

#: Record fields that index the scalars rather than being scalars themselves.
COUNTER_FIELDS: frozenset[str] = frozenset({"global_step", "stage_step", "epoch", "time_s"})
#: Record events that are written, and the tag prefix of each (after the stage).
EVENT_PREFIX: dict[str, str] = {"step": "", "epoch": "epoch/"}
#: Events after which the event file is flushed to disk.
FLUSH_EVENTS: frozenset[str] = frozenset({"epoch", "stage_end", "finished", "stopped"})


def tensorboard_available() -> bool:
    """True when the ``tensorboard`` package (the event-file writer) can be imported."""
    try:
        import tensorboard  # noqa: F401
        from torch.utils.tensorboard import SummaryWriter  # noqa: F401
    except ImportError:
        return False
    return True


def scalars_of(record: dict[str, Any]) -> dict[str, float]:
    """The TensorBoard scalars (tag → value) of one ``metrics.jsonl`` record."""
    prefix = EVENT_PREFIX.get(str(record.get("event")))
    if prefix is None:
        return {}
    stage = str(record.get("stage", "train"))
    out: dict[str, float] = {}
    for key, value in record.items():
        if key in COUNTER_FIELDS or isinstance(value, bool):
            continue
        if isinstance(value, int | float) and math.isfinite(value):
            out[f"{stage}/{prefix}{key}"] = float(value)
    return out


class TensorBoardScalars:
    """Writes the scalars of training records to a TensorBoard event file in ``logdir``.

    Args:
        logdir: The run folder (the event file goes beside ``metrics.jsonl``).
        enabled: False (e.g. on ranks other than 0) makes every call a no-op; so does a
            missing ``tensorboard`` package.
    """

    def __init__(self, logdir: str | Path, enabled: bool = True) -> None:
        self.logdir = Path(logdir)
        self._writer: Any = None
        if enabled and tensorboard_available():
            from torch.utils.tensorboard import SummaryWriter

            self._writer = SummaryWriter(log_dir=str(self.logdir))
            atexit.register(self.close)

    @property
    def active(self) -> bool:
        """Whether scalars are written (enabled and ``tensorboard`` installed)."""
        return self._writer is not None

    def log(self, record: dict[str, Any]) -> None:
        """Write the scalars of one record (see :func:`scalars_of`) at its ``global_step``."""
        if self._writer is None:
            return
        step = int(record.get("global_step", 0))
        for tag, value in scalars_of(record).items():
            self._writer.add_scalar(tag, value, step)
        if record.get("event") in FLUSH_EVENTS:
            self._writer.flush()

    def close(self) -> None:
        """Flush and close the event file; later calls do nothing."""
        if self._writer is not None:
            self._writer.close()
            self._writer = None
