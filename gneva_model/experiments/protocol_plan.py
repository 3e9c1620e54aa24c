"""What a protocol trains and scores: its training sets, tuning splits and eval sets.

:func:`plan_protocol` reads the cache's index and names, per protocol, the training sets (each
with its tuning split carved from its own training recordings) and the evaluation sets
(always ``val`` rows); :mod:`gneva_model.experiments.protocols` writes them as named splits and
runs them.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gneva_data.errors import ConfigError
from gneva_model.metrics import PROTOCOL_SET, metric_names

PROTOCOLS = ("in-distribution", "cross-scenario", "lolo")
#: Metrics shown in the protocol tables (K = 6; the ``protocol`` set of METRIC_TEMPLATES).
TABLE_METRICS = metric_names(6, PROTOCOL_SET)
#: Prefix of the named splits the protocols write into the cache.
SPLIT_PREFIX = "proto_"
#: Share of each training set's recordings (groups: recording / case / sequence, chosen by
#: :func:`gneva_data.splits.sample_fraction` of the group id) carved out as its tuning split.
TUNING_FRACTION = 0.15


@dataclass(frozen=True)
class EvalSet:
    """A named evaluation split (``val`` rows only).

    Attributes:
        name: Column name in the tables (e.g. ``roundabout_val``).
        split: Split name in the cache.
        select: :func:`gneva_data.splits.write_split` keyword arguments.
    """

    name: str
    split: str
    select: dict[str, Any]


@dataclass(frozen=True)
class TrainSet:
    """A named training selection (``train`` rows only) and the eval sets its runs are scored on.

    Attributes:
        name: Row name (e.g. ``intersection``, ``minus_DR_USA_Roundabout_SR``).
        split: Split name in the cache.
        select: :func:`gneva_data.splits.write_split` keyword arguments.
        eval_sets: Names of the :class:`EvalSet` s its runs are evaluated on.
        in_distribution: Eval set that shares its data (for the OOD drop), if any.
        tune_split: Split of the *tuning* rows carved out of this set's training recordings
            (never trained on, never scored): every inference setting of every model is chosen
            there (:data:`TUNING_FRACTION`). ``None``: no tuning split (everything trains).
        tune_select: :func:`gneva_data.splits.write_split` keyword arguments of ``tune_split``.
    """

    name: str
    split: str
    select: dict[str, Any]
    eval_sets: tuple[str, ...]
    in_distribution: str | None = None
    tune_split: str | None = None
    tune_select: dict[str, Any] = field(default_factory=dict)


@dataclass
class ProtocolPlan:
    """Train and eval sets of one protocol on one cache."""

    protocol: str
    train_sets: list[TrainSet]
    eval_sets: list[EvalSet]


def _with_tuning(ts: TrainSet, fraction: float) -> TrainSet:
    """``ts`` trained on its groups' first ``1 - fraction`` and tuned on the rest."""
    if fraction <= 0:
        return ts
    cut = 1.0 - fraction
    stem = ts.split.removeprefix(SPLIT_PREFIX).removesuffix("_train")
    return dataclasses.replace(
        ts,
        split=f"{SPLIT_PREFIX}{stem}_fit",
        select={**ts.select, "from_split": "train", "hash_range": (0.0, cut)},
        tune_split=f"{SPLIT_PREFIX}{stem}_tune",
        tune_select={**ts.select, "from_split": "train", "hash_range": (cut, 1.0)},
    )


def plan_protocol(
    protocol: str, cache: Path, tuning_fraction: float = TUNING_FRACTION
) -> ProtocolPlan:
    """The train / eval sets of ``protocol`` for the locations and labels present in ``cache``.

    With ``tuning_fraction > 0`` every training set is split by recording (group) into the rows
    it trains on (``proto_*_fit``) and a tuning split (``proto_*_tune``) that is never trained
    on nor scored (:class:`TrainSet`).

    Raises:
        ConfigError: Unknown protocol, or the cache lacks what the protocol needs (``train`` /
            ``val`` rows, two labels, two locations).
    """
    if protocol not in PROTOCOLS:
        raise ConfigError(f"unknown protocol {protocol!r} (expected one of {PROTOCOLS})")
    if not 0.0 <= tuning_fraction < 1.0:
        raise ConfigError(f"tuning fraction must be in [0, 1), found {tuning_fraction}")
    plan = _plan(protocol, Path(cache))
    plan.train_sets = [_with_tuning(t, tuning_fraction) for t in plan.train_sets]
    return plan


def _plan(protocol: str, cache: Path) -> ProtocolPlan:
    from gneva_data.cache.layout import read_index

    index = read_index(Path(cache))
    splits = set(index["split"].unique().to_list())
    if not {"train", "val"} <= splits:
        raise ConfigError(
            f"{cache}: protocol {protocol!r} needs train and val rows, found splits "
            f"{sorted(splits)} (prep the official validation recordings: gneva prep --val-list)"
        )
    val = index.filter(index["split"] == "val")
    train = index.filter(index["split"] == "train")
    p = SPLIT_PREFIX
    if protocol == "in-distribution":
        ev = EvalSet("val", "val", {})
        ts = TrainSet("train", "train", {}, ("val",), in_distribution="val")
        return ProtocolPlan(protocol, [ts], [ev])
    if protocol == "cross-scenario":
        labels = sorted(set(train["scenario_label"].unique()) & set(val["scenario_label"].unique()))
        if len(labels) < 2:
            raise ConfigError(
                f"{cache}: cross-scenario needs two scenario labels with train and val rows, "
                f"found {labels}"
            )
        evs = [
            EvalSet(f"{lab}_val", f"{p}{lab}_val", {"scenario": lab, "from_split": "val"})
            for lab in labels
        ]
        names = tuple(e.name for e in evs)
        tss = [
            TrainSet(
                lab,
                f"{p}{lab}_train",
                {"scenario": lab, "from_split": "train"},
                names,
                in_distribution=f"{lab}_val",
            )
            for lab in labels
        ]
        return ProtocolPlan(protocol, tss, evs)
    locations = sorted(set(train["location"].unique()) & set(val["location"].unique()))
    if len(locations) < 2:
        raise ConfigError(
            f"{cache}: lolo needs two locations with train and val rows, found {locations}"
        )
    evs = [
        EvalSet(f"{loc}_val", f"{p}{loc}_val", {"locations": [loc], "from_split": "val"})
        for loc in locations
    ]
    tss = [
        TrainSet(
            f"minus_{loc}",
            f"{p}minus_{loc}_train",
            {"exclude_locations": [loc], "from_split": "train"},
            (f"{loc}_val",),
        )
        for loc in locations
    ]
    return ProtocolPlan(protocol, tss, evs)
