"""The one interface every dataset adapter implements."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

from gneva_data.maps.vector_map import MapIndex
from gneva_data.scenario import Scenario


@dataclass(frozen=True)
class InputItem:
    """One unit of raw input (a file, or a file's part) that prep processes independently.

    Attributes:
        key: Stable, unique id of the unit (used for sharding, resume and the manifest),
            e.g. ``argoverse1/train/1234.csv`` or ``interaction/train/DR_DEU_Roundabout_OF_train.csv``.
        path: The raw file.
        split: ``train`` / ``val`` / ``test``.
        location: Location or city if known before reading (else "").
        kind: Adapter-specific kind (``case_file``, ``recording``, ``forecasting_csv``).
    """

    key: str
    path: Path
    split: str
    location: str = ""
    kind: str = ""


class SourceAdapter(Protocol):
    """A dataset adapter: finds inputs under a raw root and reads them into Scenarios.

    Implementations keep one :class:`MapIndex` per location per process (built lazily, once).
    """

    name: str  # dataset name, e.g. "interaction"
    history_steps: int
    future_steps: int

    def discover(self, raw_root: Path, splits: tuple[str, ...]) -> list[InputItem]:
        """All input units under ``raw_root`` for ``splits``, sorted by key. Raises InputError if none."""
        ...

    def read(self, item: InputItem) -> Iterator[Scenario]:
        """Scenarios of one input unit. Raises an InputError subclass naming the file on bad input."""
        ...

    def map_index(self, location: str) -> MapIndex:
        """The (cached) map index of a location / city."""
        ...
