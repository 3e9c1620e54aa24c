"""The adapter registry (``gneva_data.sources.ADAPTERS``; docs/extending.md "A new dataset adapter")."""

from __future__ import annotations

import pytest

from gneva_data.errors import ConfigError
from gneva_data.sources import (
    ADAPTERS,
    DATASET_ALIASES,
    adapter_spec,
    canonical_dataset,
    dataset_choices,
    items_per_unit,
)
from gneva_data.types import DatasetName


@pytest.mark.parametrize("spec", ADAPTERS, ids=[s.name.value for s in ADAPTERS])
def test_each_entry_names_a_dataset_and_loads_its_adapter(spec) -> None:
    assert isinstance(spec.name, DatasetName)
    cls = spec.load()
    for method in ("discover", "read", "map_index"):  # the SourceAdapter protocol
        assert callable(getattr(cls, method)), method
    assert cls.name == spec.name.value
    for name in (spec.name.value, *spec.aliases, spec.name.value.upper()):
        assert canonical_dataset(name) == spec.name.value
        assert adapter_spec(name) is spec
    for kind, n in spec.items_per_unit.items():
        assert items_per_unit(kind) == n >= 1


def test_names_and_aliases_are_unique_and_are_the_cli_choices() -> None:
    names = [n for s in ADAPTERS for n in (s.name.value, *s.aliases)]
    assert len(names) == len(set(names))
    assert dataset_choices() == sorted(names) == sorted(DATASET_ALIASES)


def test_cli_prep_offers_the_registry_names() -> None:
    from gneva_cli.data_commands import prep

    option = next(p for p in prep.params if p.name == "dataset")
    assert sorted(option.type.choices) == dataset_choices()  # type: ignore[attr-defined]


def test_unknown_dataset_names_the_choices() -> None:
    with pytest.raises(ConfigError, match=r"unknown dataset 'nuscenes'.*argoverse2"):
        canonical_dataset("nuscenes")
    assert items_per_unit("no_such_kind") == 1
