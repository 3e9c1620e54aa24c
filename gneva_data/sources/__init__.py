"""Dataset adapters, one per dataset, behind :class:`~gneva_data.sources.base.SourceAdapter`."""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gneva_data.errors import ConfigError, OptionUsageError
from gneva_data.sources.base import InputItem, Rejected, SourceAdapter
from gneva_data.sources.options import AdapterOption, OptionKind, OptionValue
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
        options: The adapter's own ``gneva prep`` options (:class:`AdapterOption`): the CLI
            shows them in ``--help`` and :func:`adapter_keywords` turns their values into the
            adapter's keyword arguments.
    """

    name: DatasetName
    aliases: tuple[str, ...]
    target: str
    items_per_unit: Mapping[str, int] = field(default_factory=dict)
    options: tuple[AdapterOption, ...] = ()

    def load(self) -> type:
        """The adapter class."""
        module, _, cls = self.target.partition(":")
        return getattr(importlib.import_module(module), cls)  # type: ignore[no-any-return]


#: Argoverse CSVs / scenarios per prep work unit (one file is one scenario).
ARGOVERSE_ITEMS_PER_UNIT = 500

#: The adapter registry: adding a dataset means adding its adapter module and one entry here
#: (docs/extending.md "A new dataset adapter").
#: The ``gneva prep`` options of the INTERACTION adapter (raw recordings and their splits).
INTERACTION_OPTIONS: tuple[AdapterOption, ...] = (
    AdapterOption(
        "--recordings",
        "include_recordings",
        OptionKind.CHOICE,
        "Raw recordings: auto = only for locations without case files.",
        choices=(("auto", None), ("include", True), ("exclude", False)),
        default="auto",
    ),
    AdapterOption(
        "--val-list",
        "val_list",
        OptionKind.FILE,
        "Official list of validation recordings "
        "[default: recorded_trackfiles/validation-set-list*.txt if present].",
        excludes=("--no-val-list",),
    ),
    AdapterOption(
        "--no-val-list",
        "use_val_list",
        OptionKind.FLAG,
        "Ignore any validation list (every recording goes to train).",
        flag_value=False,
        excludes=("--val-list",),
    ),
)

ADAPTERS: tuple[AdapterSpec, ...] = (
    AdapterSpec(
        DatasetName.INTERACTION,
        (),
        "gneva_data.sources.interaction:InteractionAdapter",
        options=INTERACTION_OPTIONS,
    ),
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


def adapter_options() -> dict[str, tuple[AdapterOption, tuple[str, ...]]]:
    """Every adapter option by name, with the canonical names of the datasets that have it.

    Registry order; an option several adapters declare (the same flag) is listed once, with
    the first declaration.
    """
    found: dict[str, tuple[AdapterOption, tuple[str, ...]]] = {}
    for spec in _BY_NAME.values():
        for option in spec.options:
            first, owners = found.get(option.name, (option, ()))
            found[option.name] = (first, (*owners, spec.name.value))
    return found


def adapter_keywords(dataset: str, values: Mapping[str, OptionValue]) -> dict[str, OptionValue]:
    """The adapter keyword arguments that adapter-specific option values set.

    Args:
        dataset: Dataset name or alias.
        values: Option values by :attr:`AdapterOption.name` (``val_list``), as the CLI gives
            them; a value that is not given (:meth:`AdapterOption.is_given`) sets nothing.

    Returns:
        ``{keyword: value}`` of the given options (e.g. ``{"use_val_list": False}``).

    Raises:
        OptionUsageError: an option of another dataset's adapter is given (naming the datasets
            it applies to), or two options that exclude each other.
        ConfigError: an unknown option name or choice.
    """
    spec = adapter_spec(dataset)
    known = adapter_options()
    unknown = sorted(set(values) - set(known))
    if unknown:
        raise ConfigError(
            f"unknown adapter option(s) {', '.join(unknown)}; expected some of {sorted(known)}"
        )
    given = [name for name, value in values.items() if known[name][0].is_given(value)]
    own = {option.name: option for option in spec.options}
    foreign = [name for name in given if name not in own]
    if foreign:
        flags = " / ".join(known[name][0].flag for name in foreign)
        owners = " / ".join(dict.fromkeys(o for name in foreign for o in known[name][1]))
        verb = "applies" if len(foreign) == 1 else "apply"
        raise OptionUsageError(f"{flags} {verb} to --dataset {owners}, not {spec.name.value}")
    flags_given = {own[name].flag for name in given}
    for name in given:
        for other in own[name].excludes:
            if other in flags_given:
                raise OptionUsageError(f"{own[name].flag} and {other} exclude each other")
    return {own[name].keyword: own[name].keyword_value(values[name]) for name in given}


def get_adapter(name: str, raw_root: str | Path, **options: Any) -> SourceAdapter:
    """Construct the adapter for dataset ``name`` over ``raw_root``."""
    cls = adapter_spec(name).load()
    adapter: SourceAdapter = cls(Path(raw_root), **options)
    return adapter


__all__ = [
    "ADAPTERS",
    "ARGOVERSE_ITEMS_PER_UNIT",
    "DATASET_ALIASES",
    "INTERACTION_OPTIONS",
    "AdapterOption",
    "AdapterSpec",
    "InputItem",
    "Rejected",
    "SourceAdapter",
    "adapter_keywords",
    "adapter_options",
    "adapter_spec",
    "canonical_dataset",
    "dataset_choices",
    "get_adapter",
    "items_per_unit",
]
