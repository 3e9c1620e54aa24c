"""The one interface every dataset adapter implements."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path
from typing import Protocol

from gneva_data.errors import InputError
from gneva_data.maps.vector_map import MapIndex
from gneva_data.scenario import Scenario


class SplitPolicy(StrEnum):
    """What gave an input its split (recorded per input in the manifest).

    * ``folder``: the folder the file lies in (``train/``, ``val/``, ``test*/``), or the
      adapter's default split for a flat folder.
    * ``val_list``: the dataset's official list of validation recordings (INTERACTION
      ``validation-set-list*.txt``): listed recordings are ``val``, all others ``train``.
    * ``recording_split``: no list; every raw recording gets the adapter's ``recording_split``.
    """

    FOLDER = "folder"
    VAL_LIST = "val_list"
    RECORDING_SPLIT = "recording_split"


class GroupUnit(StrEnum):
    """The independent unit of an input, which hash-based held-out divisions group by.

    * ``scenario``: every scenario is independent (a case of a case file, an Argoverse
      sequence); group id ``{dataset}/{split}/{location}/{scenario_id}``.
    * ``input``: all scenarios of the input share one group (a raw INTERACTION recording, whose
      40-frame blocks overlap by 20 frames); group id ``{dataset}/{split}/{location}/{file stem}``.
    """

    SCENARIO = "scenario"
    INPUT = "input"


def check_option(option: str, value: str, allowed: Sequence[str], problem: str) -> None:
    """Raise :class:`InputError` (no file) when an adapter option is not one of ``allowed``.

    Args:
        option: The option's name (the error's ``column``), e.g. ``default_split``.
        value: The value given.
        allowed: The accepted values, in the order the error lists them.
        problem: What the error says, e.g. ``unknown default_split``.
    """
    if value not in allowed:
        raise InputError(None, problem, column=option, expected=list(allowed), found=value)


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
        split_policy: What gave the item its split.
        group_unit: The independent unit for held-out divisions (see :class:`GroupUnit`).
    """

    key: str
    path: Path
    split: str
    location: str = ""
    kind: str = ""
    split_policy: SplitPolicy = SplitPolicy.FOLDER
    group_unit: GroupUnit = GroupUnit.SCENARIO

    def group_id(self, dataset: str, location: str, scenario_id: str) -> str:
        """The held-out-division group of a scenario of this item (see :class:`GroupUnit`)."""
        if self.group_unit == GroupUnit.INPUT:
            stem = self.key.rsplit("/", 1)[-1].rsplit(".", 1)[0]  # Path(key).stem, cheaper
            return f"{dataset}/{self.split}/{location}/{stem}"
        return f"{dataset}/{self.split}/{location}/{scenario_id}"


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
