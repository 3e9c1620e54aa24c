"""Dataset adapters, one per dataset, behind :class:`~gneva_data.sources.base.SourceAdapter`."""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gneva_data.errors import ConfigError
from gneva_data.sources.base import InputItem, Rejected, SourceAdapter
from gneva_data.types import DatasetName


@dataclass(frozen=True)
class AdapterSpec:
    """One dataset adapter in the registry.

    Attributes:
        name: Canonical dataset name (``Sample.dataset``, sample ids): a
            :class:`~gneva_data.types.DatasetName` member, so a new adapter adds its name there.
        aliases: Other names accepted by ``get_adapter`` and ``gneva prep --dataset``.
        target: ``module:Class`` of the :class:`SourceAdapter` (imported on first use).
        items_per_unit: Input items per prep work unit, by ``InputItem.kind`` (default 1): small
            one-scenario files are grouped so that a unit amortises its start-up.
    """

    name: DatasetName
    aliases: tuple[str, ...]
    target: str
    items_per_unit: Mapping[str, int] = field(default_factory=dict)

    def load(self) -> type:
        """The adapter class."""
        module, _, cls = self.target.partition(":")
        return getattr(importlib.import_module(module), cls)  # type: ignore[no-any-return]


#: Argoverse CSVs / scenarios per prep work unit (one file is one scenario).
ARGOVERSE_ITEMS_PER_UNIT = 500

#: The adapter registry: adding a dataset means adding its adapter module and one entry here
#: (docs/extending.md "A new dataset adapter").
ADAPTERS: tuple[AdapterSpec, ...] = (
    AdapterSpec(DatasetName.INTERACTION, (), "gneva_data.sources.interaction:InteractionAdapter"),
    AdapterSpec(
        DatasetName.ARGOVERSE1,
        ("argoverse",),
        "gneva_data.sources.argoverse1:Argoverse1Adapter",
        {"forecasting_csv": ARGOVERSE_ITEMS_PER_UNIT},
    ),
    AdapterSpec(
        DatasetName.ARGOVERSE2,
        ("av2",),
        "gneva_data.sources.argoverse2:Argoverse2Adapter",
        {"av2_scenario": ARGOVERSE_ITEMS_PER_UNIT},
    ),
)

#: CLI / user-facing dataset names → canonical dataset name.
DATASET_ALIASES: dict[str, str] = {
    alias: spec.name.value for spec in ADAPTERS for alias in (spec.name.value, *spec.aliases)
}
_BY_NAME = {spec.name.value: spec for spec in ADAPTERS}


def dataset_choices() -> list[str]:
    """Every name ``gneva prep --dataset`` accepts (canonical names and aliases)."""
    return sorted(DATASET_ALIASES)


def canonical_dataset(name: str) -> str:
    """The canonical name of a dataset name or alias (raises :class:`ConfigError`)."""
    try:
        return DATASET_ALIASES[name.lower()]
    except KeyError:
        raise ConfigError(
            f"unknown dataset {name!r}; expected one of {sorted(DATASET_ALIASES)}"
        ) from None


def adapter_spec(name: str) -> AdapterSpec:
    """The registry entry of a dataset name or alias."""
    return _BY_NAME[canonical_dataset(name)]


def items_per_unit(kind: str) -> int:
    """Default input items per prep work unit for an ``InputItem.kind`` (1 if not listed)."""
    for spec in ADAPTERS:
        if kind in spec.items_per_unit:
            return int(spec.items_per_unit[kind])
    return 1


def get_adapter(name: str, raw_root: str | Path, **options: Any) -> SourceAdapter:
    """Construct the adapter for dataset ``name`` over ``raw_root``."""
    cls = adapter_spec(name).load()
    adapter: SourceAdapter = cls(Path(raw_root), **options)
    return adapter


__all__ = [
    "ADAPTERS",
    "ARGOVERSE_ITEMS_PER_UNIT",
    "DATASET_ALIASES",
    "AdapterSpec",
    "InputItem",
    "Rejected",
    "SourceAdapter",
    "adapter_spec",
    "canonical_dataset",
    "dataset_choices",
    "get_adapter",
    "items_per_unit",
]
