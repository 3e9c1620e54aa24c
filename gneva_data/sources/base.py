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
    """One unit of raw input (a file) that prep processes independently.

    Attributes:
        key: Stable, unique id of the unit, relative to the raw root (used for sharding,
            resume and the manifest), e.g. ``train/data/1234.csv``.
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


@dataclass(frozen=True)
class Rejected:
    """A scenario / case that could not be turned into samples, with the reason (never silent).

    Attributes:
        key: ``{item key}#{scenario id}`` or the item key itself.
        reason: What was wrong, as a sentence naming file / case / column.
    """

    key: str
    reason: str


class SourceAdapter(Protocol):
    """A dataset adapter: finds inputs under a raw root and reads them into Scenarios.

    Constructed as ``Adapter(raw_root, **options)``; must be cheap to construct and
    picklable (prep builds one per worker process). Keeps one :class:`MapIndex` per
    location per process, built lazily on first use.
    """

    name: str  # dataset name, e.g. "interaction"
    history_steps: int
    future_steps: int

    def discover(self, splits: tuple[str, ...]) -> list[InputItem]:
        """All input units under the raw root for ``splits``, sorted by key.

        Raises:
            InputError: the raw root does not have the expected layout (say what is missing).
        """
        ...

    def read(self, item: InputItem) -> Iterator[Scenario | Rejected]:
        """Scenarios of one input unit; unusable scenarios are yielded as :class:`Rejected`.

        Raises:
            InputError: (a subclass naming file, line, column) when the whole file is unusable.
        """
        ...

    def map_index(self, location: str) -> MapIndex:
        """The (cached) map index of a location / city."""
        ...
