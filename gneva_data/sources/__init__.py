"""Dataset adapters, one per dataset, behind :class:`~gneva_data.sources.base.SourceAdapter`."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from gneva_data.errors import ConfigError
from gneva_data.sources.base import InputItem, Rejected, SourceAdapter

#: CLI / user-facing dataset names → canonical dataset name.
DATASET_ALIASES = {
    "interaction": "interaction",
    "argoverse": "argoverse1",
    "argoverse1": "argoverse1",
    "argoverse2": "argoverse2",
    "av2": "argoverse2",
}


def canonical_dataset(name: str) -> str:
    try:
        return DATASET_ALIASES[name.lower()]
    except KeyError:
        raise ConfigError(
            f"unknown dataset {name!r}; expected one of {sorted(DATASET_ALIASES)}"
        ) from None


def get_adapter(name: str, raw_root: str | Path, **options: Any) -> SourceAdapter:
    """Construct the adapter for dataset ``name`` over ``raw_root``."""
    canonical = canonical_dataset(name)
    if canonical == "argoverse1":
        from gneva_data.sources.argoverse1 import Argoverse1Adapter

        return Argoverse1Adapter(Path(raw_root), **options)
    if canonical == "argoverse2":
        from gneva_data.sources.argoverse2 import Argoverse2Adapter

        return Argoverse2Adapter(Path(raw_root), **options)
    from gneva_data.sources.interaction import InteractionAdapter

    return InteractionAdapter(Path(raw_root), **options)


__all__ = [
    "DATASET_ALIASES",
    "InputItem",
    "Rejected",
    "SourceAdapter",
    "canonical_dataset",
    "get_adapter",
]
