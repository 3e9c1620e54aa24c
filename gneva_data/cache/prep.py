"""``gneva prep``: raw dataset files → cache (shards + index.parquet + manifest.json).

Orchestration only; reading is done by the dataset adapters, sample building by
:func:`gneva_data.scenario.build_samples`, storage by :mod:`gneva_data.cache.shards` /
:mod:`gneva_data.cache.layout`.

How it works:

* :func:`prep` runs with a :class:`PrepOptions` (keyword overrides allowed); what
  determines the content is recorded as a :class:`~gneva_data.cache.records.RecordedOptions`
  (``prep_units/options.json``, the manifest's ``options``), whose fingerprint names the units.
  Every JSON file prep and merge write is a record of :mod:`gneva_data.cache.records`.
* The adapter discovers the input items (files) under the raw root, sorted by key.
  ``limit`` keeps the first N. The sorted items are grouped into *work units*
  (:func:`plan_units`): as many items per unit as the adapter registry says
  (``gneva_data.sources.ADAPTERS``: 500 Argoverse CSVs / scenarios), one INTERACTION case file / recording per unit. A unit's name is a stable hash of its item
  keys and the prep options, so a re-run maps every item to the same unit and shard name.
* ``shard=(I, N)`` processes the units with ``unit_index % N == I`` (one of N machines).
* Units run in a ``multiprocessing`` pool (spawn; fork deadlocks polars) of ``workers`` processes; each worker
  builds its adapter once (so each city / location map index is built once per worker)
  and sends back only a small summary. ``workers=1`` runs in-process.
* Crash safety: a unit writes its shard to a temporary name and renames it, then writes
  its *sidecar* (``CACHE/prep_units/<unit>.json``: index rows, input entries, rejected
  scenarios, shard size + sha256), also via a temporary name. A unit is complete iff its
  sidecar exists and its shard has the recorded size; complete units are skipped on a
  re-run, stray temporary files of the units to run are deleted.
* :func:`merge` turns all sidecars into ``index.parquet`` (sorted by ``sample_id``) and
  ``manifest.json``, both written atomically. The result does not depend on completion
  order, worker count, sharding or interruptions.
"""

from __future__ import annotations

import contextlib
import hashlib
import itertools
import json
import multiprocessing as mp
import os
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from gneva_data._io import commit_tmp, file_digest, write_json_atomic, write_text_atomic
from gneva_data.cache.coverage import Coverage, merge_coverage, uncovered_reason
from gneva_data.cache.guard import (
    check_out_folder,
    check_raw_folder,
    prep_lock,
    validate_prep_options,
)
from gneva_data.cache.inputs_scan import SKIPPED_FILE, duplicate_inputs, skipped_entries
from gneva_data.cache.layout import CacheLayout, index_row, is_tmp_path, write_index
from gneva_data.cache.manifest import build_manifest, write_manifest
from gneva_data.cache.records import (
    SIDECAR_VERSION,
    InputEntry,
    InputStatus,
    KeyReason,
    RecordedOptions,
    ShardEntry,
    SourceEntry,
    UnitSidecar,
    rejections,
)
from gneva_data.cache.rerun import (
    read_plan,
    remove_stale_units,
    seal_sidecar,
    seals_required,
    sidecar_seal_problem,
    source_entry,
    stale_reason,
    write_plan,
)
from gneva_data.cache.shards import ShardFormat, ShardWriter, open_shard_writer
from gneva_data.errors import CacheError, ConfigError, InputError, SampleError, os_error_naming
from gneva_data.progress import Counter, Reporter, as_reporter
from gneva_data.sample import Sample
from gneva_data.scenario import build_samples
from gneva_data.sources import adapter_keywords, canonical_dataset, get_adapter
from gneva_data.sources import items_per_unit as default_items_per_unit
from gneva_data.sources.base import InputItem, Rejected, SourceAdapter
from gneva_data.sources.options import OptionValue

#: Folder (inside the cache) holding one sidecar JSON per completed unit.
UNITS_DIRNAME = "prep_units"


@dataclass(frozen=True)
class WorkUnit:
    """A group of input items processed together into one shard.

    Attributes:
        index: Position of the unit in the sorted plan (0-based); ``--shard I/N`` takes
            ``index % N == I``.
        name: Stable name (``u{index:05d}-{hash}``), also the shard's base name.
        items: The input items, sorted by key.
    """

    index: int
    name: str
    items: tuple[InputItem, ...]


@dataclass
class PrepReport:
    """What a prep (or merge) run did.

    Attributes:
        cache: The cache folder.
        samples_written: Samples in the cache (for prep: including units done earlier).
        inputs_written, inputs_rejected: Input files written / rejected as a whole.
        scenarios_rejected: Scenarios rejected inside otherwise readable inputs.
        seconds: Wall time of this run.
        samples_per_s: Samples produced by this run per second (0 when nothing ran).
        rejections: ``(key, reason)`` of every rejected input and scenario.
        units_total, units_run, units_skipped: Work units planned (for this shard), run, resumed.
        merged: Whether index.parquet + manifest.json were written by this run.
        redone: ``(unit, why)`` of every unit done before whose inputs (sha256) or outputs
            changed since, so this run did it again.
        warnings: e.g. the same input (sha256) under two splits (also in the manifest).
        skipped: ``(key, reason)`` of the entries of the split folders that prep does not
            read (also in the manifest).
    """

    cache: Path
    samples_written: int = 0
    inputs_written: int = 0
    inputs_rejected: int = 0
    scenarios_rejected: int = 0
    seconds: float = 0.0
    samples_per_s: float = 0.0
    rejections: list[tuple[str, str]] = field(default_factory=list)
    units_total: int = 0
    units_run: int = 0
    units_skipped: int = 0
    merged: bool = False
    redone: list[tuple[str, str]] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    skipped: list[tuple[str, str]] = field(default_factory=list)

    @property
    def anything_rejected(self) -> bool:
        """Whether any input file or scenario was rejected."""
        return self.inputs_rejected > 0 or self.scenarios_rejected > 0

    def exit_code(self, strict: bool = False) -> int:
        """CLI exit policy: 1 when nothing was written, or anything was rejected and ``strict``."""
        if self.samples_written == 0:
            return 1
        if strict and self.anything_rejected:
            return 1
        return 0


# --------------------------------------------------------------------------- planning


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def _stable_hash(obj: Any, n: int = 12) -> str:
    blob = json.dumps(obj, sort_keys=True, default=_json_default).encode()
    return hashlib.sha256(blob).hexdigest()[:n]


@dataclass(frozen=True)
class PrepOptions:
    """How :func:`prep` runs (everything but the dataset, the raw root and the cache folder).

    Attributes:
        splits: Splits to read.
        map_radius_m: Map crop radius r in metres (0 keeps no map).
        fmt: Shard format.
        workers: Worker processes (default ``os.cpu_count()``); 1 runs in-process.
        shard: ``(I, N)``: process only the units with ``unit_index % N == I`` (0-based).
        limit: Use only the first ``limit`` input items (sorted by key), for quick runs.
        progress: How progress is shown: a :class:`gneva_data.progress.Reporter`, True
            (a bar on a terminal, a plain line every interval otherwise) or False (quiet).
        adapter_options: Extra keyword arguments for the adapter.
        merge_after: Merge sidecars into index + manifest when done (only when not sharded,
            or ``N == 1``).
        items_per_unit: Override the number of input items per work unit.
        adapter_values: Adapter-specific option values by option name (the registry's
            :class:`~gneva_data.sources.options.AdapterOption`, e.g. ``{"val_list": path}``),
            as the CLI gives them; :meth:`checked` turns them into ``adapter_options``.
    """

    splits: Sequence[str] = ("train", "val", "test")
    map_radius_m: float = 50.0
    fmt: ShardFormat | str = ShardFormat.MCAP
    workers: int | None = None
    shard: tuple[int, int] | None = None
    limit: int | None = None
    progress: bool | Reporter = True
    adapter_options: Mapping[str, Any] | None = None
    merge_after: bool = True
    items_per_unit: int | None = None
    adapter_values: Mapping[str, OptionValue] | None = None

    def checked(self, dataset: str, raw: Path) -> PrepOptions:
        """These options validated for ``dataset`` over the raw root ``raw`` (the one check).

        Returns:
            The options with ``adapter_values`` turned into ``adapter_options`` (added to
            those given) and ``adapter_values`` cleared.

        Raises:
            ConfigError: a bad value (naming the option), ``raw`` not a folder.
            OptionUsageError: options that do not go together (an option of another dataset,
                two that exclude each other) or ``shard`` out of range.
        """
        validate_prep_options(self)
        check_raw_folder(Path(raw))
        if self.adapter_values is None:
            return self
        keywords = adapter_keywords(dataset, self.adapter_values)
        merged = {**(self.adapter_options or {}), **keywords}
        return replace(self, adapter_options=merged, adapter_values=None)

    def recorded(
        self, dataset: str, raw: Path, recording_splits: dict[str, Any] | None = None
    ) -> RecordedOptions:
        """The options recorded in the prep state and the manifest (they make the fingerprint).

        ``recording_splits`` is the adapter's ``split_report()`` (INTERACTION: which policy
        gave the raw recordings their splits, the validation list's sha256, what in the list
        does not match the disk); recorded only when the adapter has one.
        """
        options = {
            "dataset": canonical_dataset(dataset),
            "raw_root": str(Path(raw).resolve()),
            "splits": list(self.splits),
            "map_radius_m": float(self.map_radius_m),
            "format": ShardFormat(self.fmt).value,
            "limit": self.limit,
            "adapter_options": dict(sorted((self.adapter_options or {}).items())),
            "items_per_unit": self.items_per_unit,
            "sidecar_version": SIDECAR_VERSION,
        }
        if recording_splits is not None:
            options["recording_splits"] = recording_splits
        # plain JSON values only (Paths → str), so the recorded options equal what a resume reads
        return RecordedOptions.from_json(json.loads(json.dumps(options, default=_json_default)))


def options_fingerprint(options: RecordedOptions) -> str:
    """Hash of the options that determine the cache content (the raw root's path excluded)."""
    return _stable_hash({k: v for k, v in options.to_json().items() if k != "raw_root"}, 16)


def _items_per_unit(item: InputItem, override: int | None) -> int:
    if override is not None:
        return max(1, int(override))
    # one-scenario files (Argoverse 1 CSVs, Argoverse 2 scenarios) are grouped: the registry
    return default_items_per_unit(item.kind)


def plan_units(
    items: Sequence[InputItem], fingerprint: str, items_per_unit: int | None = None
) -> list[WorkUnit]:
    """Group sorted ``items`` into work units (deterministic; never mixes splits or kinds).

    Args:
        items: Input items sorted by key.
        fingerprint: :func:`options_fingerprint`, mixed into every unit name.
        items_per_unit: Items per unit; default ``ARGOVERSE_ITEMS_PER_UNIT`` for Argoverse
            CSVs and 1 for everything else.
    """
    groups: list[list[InputItem]] = []
    for item in items:
        last = groups[-1] if groups else None
        if (
            last is not None
            and last[0].split == item.split
            and last[0].kind == item.kind
            and len(last) < _items_per_unit(item, items_per_unit)
        ):
            last.append(item)
        else:
            groups.append([item])
    units = []
    for i, group in enumerate(groups):
        digest = _stable_hash({"keys": [it.key for it in group], "fp": fingerprint})
        units.append(WorkUnit(index=i, name=f"u{i:05d}-{digest}", items=tuple(group)))
    return units


# --------------------------------------------------------------------------- unit work


def units_dir(out: Path) -> Path:
    """Folder of the per-unit sidecars in cache ``out`` (``CACHE/prep_units``)."""
    return Path(out) / UNITS_DIRNAME


def sidecar_path(out: Path, unit_name: str) -> Path:
    """Sidecar JSON of work unit ``unit_name`` in cache ``out`` (``prep_units/<unit>.json``)."""
    return units_dir(out) / f"{unit_name}.json"


def _shard_file_name(unit: WorkUnit, fmt: ShardFormat) -> str:
    return f"{unit.name}.{ShardFormat(fmt).value}"


def _remove(path: Path) -> None:
    with contextlib.suppress(FileNotFoundError):
        path.unlink()


@dataclass(frozen=True)
class _UnitContext:
    """Everything a worker needs besides the unit itself (picklable)."""

    out: Path
    dataset: str
    raw: Path
    adapter_options: dict[str, Any]
    map_radius_m: float
    fmt: ShardFormat
    fingerprint: str
    units_total: int


def _read_item(
    adapter: SourceAdapter, item: InputItem, radius_m: float
) -> Iterator[tuple[str, Any]]:
    """Yield the samples, rejections and map-coverage counts of one item.

    As ``("sample", Sample)``, ``("rejected", KeyReason)``, ``("coverage", (location,
    uncovered))``.
    """
    for obj in adapter.read(item):
        if isinstance(obj, Rejected):
            yield "rejected", KeyReason(obj.key, obj.reason)
            continue
        try:
            index = adapter.map_index(obj.location) if radius_m > 0 else None
            if index is not None:
                # one vectorised map query for all targets of the scenario (same crops)
                index.prefetch(obj.xy[obj.target_rows, obj.history_steps - 1], radius_m)
            samples = build_samples(obj, index, radius_m)
            for s in samples:
                s.validate()
        except SampleError as exc:
            yield "rejected", KeyReason(f"{item.key}#{obj.scenario_id}", str(exc))
            continue
        uncovered = uncovered_reason(index, obj.location, samples, radius_m)
        yield "coverage", (obj.location, uncovered is not None)
        if uncovered is not None:
            yield "rejected", KeyReason(f"{item.key}#{obj.scenario_id}", uncovered)
            continue
        for s in samples:
            yield "sample", s


def _run_unit_once(
    adapter: SourceAdapter, unit: WorkUnit, ctx: _UnitContext, skip: dict[str, str]
) -> tuple[UnitSidecar | None, dict[str, str]]:
    """Write the unit's shard (tmp → final) and return its sidecar.

    Returns ``(sidecar, {})``, or ``(None, newly_failed)``: when an input fails with
    :class:`InputError` after some of its samples were already written, the shard is
    discarded and the caller re-runs the unit with that input in ``skip`` (so no orphan
    sample is ever left in a shard).
    """
    out = _UnitOutput.open(unit, ctx)
    inputs: list[InputEntry] = []
    sources: list[SourceEntry] = []
    closed = False
    announce = getattr(adapter, "prefetch_inputs", None)
    if callable(announce):  # lets the adapter parse many small files at once
        with contextlib.suppress(OSError, InputError):  # the one-file readers decide
            announce([it for it in unit.items if it.key not in skip])
    try:
        for item in unit.items:
            source = SourceEntry.from_json(source_entry(item.key, item.path))
            sources.append(source)
            if source.error and item.key not in skip:
                skip[item.key] = f"{item.path}: cannot be read: {source.error}"
            entry, failed = _write_item(adapter, item, ctx, out, skip.get(item.key))
            if failed is not None:  # samples of this input are in the shard: start over
                out.writer.close()
                closed = True
                _remove(out.tmp)
                return None, {item.key: failed}
            inputs.append(entry)
        try:
            out.writer.close()
        except BaseException as exc:
            raise _WriteFailed(os_error_naming(exc, out.tmp)) from exc
        closed = True
    except _WriteFailed as failed:
        raise failed.error from failed.__cause__
    finally:
        if not closed:
            with contextlib.suppress(Exception):
                out.writer.close()
            _remove(out.tmp)
    sidecar = UnitSidecar(
        sidecar_version=SIDECAR_VERSION,
        fingerprint=ctx.fingerprint,
        dataset=ctx.dataset,
        unit=unit.name,
        unit_index=unit.index,
        units_total=ctx.units_total,
        items=tuple(it.key for it in unit.items),
        shard=out.commit(ctx.fmt),
        index_rows=tuple(out.rows),
        inputs=tuple(inputs),
        sources=tuple(sources),
        map_coverage=out.coverage.to_json(),
    )
    return sidecar, {}


@dataclass
class _UnitOutput:
    """The shard a unit is writing (under its temporary name), its index rows and coverage.

    Attributes:
        shard_name: The shard's file name (``<unit>.<format>``).
        final, tmp: Its final path and the temporary path it is written to.
        writer: The open shard writer (on ``tmp``).
        rows: Index rows of the samples written so far.
        coverage: Map coverage counts of the scenarios read so far.
    """

    shard_name: str
    final: Path
    tmp: Path
    writer: ShardWriter
    rows: list[dict[str, Any]] = field(default_factory=list)
    coverage: Coverage = field(default_factory=Coverage)

    @classmethod
    def open(cls, unit: WorkUnit, ctx: _UnitContext) -> _UnitOutput:
        """A new, empty shard for ``unit`` at its temporary path (a stale one is replaced)."""
        layout = CacheLayout(ctx.out)
        shard_name = _shard_file_name(unit, ctx.fmt)
        final = layout.shard_path(shard_name)
        final.parent.mkdir(parents=True, exist_ok=True)
        tmp = layout.tmp_path_for(final)
        _remove(tmp)
        return cls(shard_name, final, tmp, open_shard_writer(tmp, ctx.fmt))

    def add(self, item: InputItem, sample: Sample) -> None:
        """Write ``sample`` (read from ``item``) and record its index row.

        Raises:
            _WriteFailed: the writer failed (e.g. a full disk), naming the shard.
        """
        try:
            pos = self.writer.write(sample)
        except BaseException as exc:
            raise _WriteFailed(os_error_naming(exc, self.tmp)) from exc
        group = item.group_id(sample.dataset, sample.location, sample.scenario_id)
        self.rows.append(
            index_row(
                sample,
                self.shard_name,
                pos,
                payload_bytes=self.writer.last_payload_bytes,
                group_id=group,
            )
        )

    def commit(self, fmt: ShardFormat) -> ShardEntry | None:
        """Rename the closed shard to its final name; None (and no file) when it is empty."""
        if not self.rows:
            _remove(self.tmp)
            _remove(self.final)
            return None
        nbytes, sha = file_digest(self.tmp)
        commit_tmp(self.tmp, self.final)
        return ShardEntry(
            name=self.shard_name,
            format=ShardFormat(fmt).value,
            samples=len(self.rows),
            bytes=nbytes,
            sha256=sha,
        )


def _write_item(
    adapter: SourceAdapter,
    item: InputItem,
    ctx: _UnitContext,
    out: _UnitOutput,
    skip_reason: str | None,
) -> tuple[InputEntry, str | None]:
    """Read one input item into ``out``; its input entry, and why the unit must start over.

    ``skip_reason``: the item is not read, its entry is rejected with that reason. When the
    input fails (:class:`InputError`, :class:`OSError`) after some of its samples were
    written, the second value is the reason (the caller discards the shard and re-runs the
    unit without the input); before any, the entry is rejected.
    """
    entry = InputEntry(
        key=item.key,
        split=item.split,
        status=InputStatus.WRITTEN,
        samples=0,
        reason="",
        rejected_scenarios=(),
        split_policy=str(item.split_policy),
    )
    if skip_reason is not None:
        return replace(entry, status=InputStatus.REJECTED, reason=skip_reason), None
    n_before = len(out.rows)
    rejected: list[KeyReason] = []
    try:
        for kind, obj in _read_item(adapter, item, ctx.map_radius_m):
            if kind == "sample":
                out.add(item, obj)
            elif kind == "rejected":
                rejected.append(obj)
            else:
                out.coverage.add(*obj)
    except (InputError, OSError) as exc:
        reason = str(exc)
        if isinstance(exc, OSError):  # unreadable after all (a vanished map, ...)
            where = exc.filename if exc.filename is not None else item.path
            reason = f"{where}: cannot be read: {exc.strerror or exc}"
        if len(out.rows) > n_before:
            return entry, reason
        return replace(entry, status=InputStatus.REJECTED, reason=reason), None
    samples = len(out.rows) - n_before
    entry = replace(entry, samples=samples, rejected_scenarios=tuple(rejected))
    if samples == 0:
        entry = replace(
            entry,
            status=InputStatus.REJECTED,
            reason=f"no usable scenario in this input ({len(rejected)} rejected)",
        )
    return entry, None


class _WriteFailed(Exception):
    """Carries an error of the shard writer past the handlers of read errors."""

    def __init__(self, error: BaseException) -> None:
        super().__init__(str(error))
        self.error = error


@dataclass(frozen=True)
class UnitSummary:
    """What a worker sends back for one unit it did (small, picklable).

    Attributes:
        unit: The unit's name.
        items: Input items in the unit.
        samples: Samples written.
        rejections: ``(key, reason)`` of every rejected input and scenario.
    """

    unit: str
    items: int
    samples: int
    rejections: tuple[tuple[str, str], ...]

    @classmethod
    def of(cls, sidecar: UnitSidecar) -> UnitSummary:
        """The summary of a unit's sidecar."""
        return cls(
            unit=sidecar.unit,
            items=len(sidecar.items),
            samples=len(sidecar.index_rows),
            rejections=tuple(sidecar.rejections()),
        )


def run_unit(adapter: SourceAdapter, unit: WorkUnit, ctx: _UnitContext) -> UnitSummary:
    """Process one unit completely (shard, then sidecar) and return a small summary."""
    skip: dict[str, str] = {}
    sidecar, failed = _run_unit_once(adapter, unit, ctx, skip)
    while sidecar is None:
        skip.update(failed)
        sidecar, failed = _run_unit_once(adapter, unit, ctx, skip)
    # JSON round trip before writing so the in-memory summary equals what a resume reads.
    # Compact JSON (C encoder; an indented dump goes through the pure-Python encoder and
    # costs ~5 % of prep time), written as it was serialised.
    path = sidecar_path(ctx.out, unit.name)
    blob = json.dumps(sidecar.to_json(), sort_keys=True, default=_json_default, allow_nan=True)
    sealed_json = seal_sidecar(json.loads(blob))  # its own sha256: a changed sidecar is redone
    sealed = UnitSidecar.from_json(sealed_json, source=path)  # what a resume reads
    # the sealed JSON itself (records' to_json() gives back exactly the JSON they were read
    # from, docs/cache_format.md, so this is the text of sealed.to_json())
    write_text_atomic(json.dumps(sealed_json, sort_keys=True, allow_nan=True) + "\n", path)
    return UnitSummary.of(sealed)


# Per-process state of a pool worker: the adapter built once by the pool initializer.
# Only ever set inside worker processes (never in the parent).
_WORKER_STATE: dict[str, Any] = {}


def _worker_init(ctx: _UnitContext) -> None:
    _WORKER_STATE["ctx"] = ctx
    _WORKER_STATE["adapter"] = get_adapter(ctx.dataset, ctx.raw, **ctx.adapter_options)


def _worker_run(unit: WorkUnit) -> UnitSummary:
    return run_unit(_WORKER_STATE["adapter"], unit, _WORKER_STATE["ctx"])


def _read_json(path: Path) -> Any:
    """The JSON value in ``path``, or None when it is missing or not JSON."""
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def _read_sidecar(path: Path) -> UnitSidecar:
    """The sidecar at ``path``.

    Raises:
        CacheError: Not readable JSON, or not a sidecar (naming the key).
    """
    data = _read_json(path)
    if data is None:
        raise CacheError(f"{path}: unit sidecar is not readable JSON")
    return UnitSidecar.from_json(data, source=path)


def _load_sidecar(path: Path) -> UnitSidecar | None:
    """The sidecar at ``path``, or None when it is not readable or not a sidecar."""
    try:
        return _read_sidecar(path)
    except CacheError:
        return None


def _unit_state(out: Path, unit: WorkUnit, fingerprint: str) -> tuple[bool, str | None]:
    """Whether an earlier run completed ``unit``, and why it must be redone (None: current).

    Complete: its sidecar (of these options and this unit) exists and its shard has the
    recorded size; :func:`~gneva_data.cache.rerun.stale_reason` says whether it is current.
    """
    path = sidecar_path(out, unit.name)
    data = _read_json(path)
    if not isinstance(data, dict) or data.get("fingerprint") != fingerprint:
        return False, None
    if data.get("unit") != unit.name:
        return False, None
    try:
        sidecar = UnitSidecar.from_json(data, source=path)
    except CacheError:
        return True, "its sidecar was modified or damaged"
    if sidecar.shard is not None:
        shard = CacheLayout(out).shard_path(sidecar.shard.name)
        if not shard.is_file() or shard.stat().st_size != sidecar.shard.bytes:
            return False, None
    return True, stale_reason(out, unit.items, sidecar.to_json())


def _clean_unit(out: Path, unit: WorkUnit, fmt: ShardFormat, keep_results: bool = False) -> None:
    """Delete what an interrupted run of ``unit`` left behind: tmp files, an unconfirmed shard.

    With ``keep_results`` (a complete unit) only its stray temporary files are deleted.
    """
    layout = CacheLayout(out)
    final = layout.shard_path(_shard_file_name(unit, fmt))
    side = sidecar_path(out, unit.name)
    if not keep_results:
        _remove(final)
        _remove(side)
    for folder, name in ((final.parent, final.name), (side.parent, side.name)):
        if folder.is_dir():
            for stray in folder.glob(f"{name}.tmp-*"):
                if is_tmp_path(stray):
                    _remove(stray)


#: Recorded option -> the ``gneva prep`` option that sets it (for the refusal's message).
_OPTION_FLAGS = {
    "dataset": "--dataset",
    "splits": "--splits",
    "map_radius_m": "--map-radius-m",
    "format": "--format",
    "limit": "--limit",
    "items_per_unit": "--items-per-unit",
    "adapter_options": "adapter options (--val-list, --recordings, --targets, ...)",
    "recording_splits": "the recordings' splits (--val-list and its content, the raw files)",
    "sidecar_version": "the prep state's version (another gneva)",
}


def options_differences(recorded: Mapping[str, Any], requested: RecordedOptions) -> list[str]:
    """``option (recorded X, requested Y)`` for every content option that differs.

    ``raw_root`` is not compared (a moved raw root is the same cache).
    """
    now = requested.to_json()
    out: list[str] = []
    for key in sorted(set(recorded) | set(now)):
        if key == "raw_root" or recorded.get(key) == now.get(key):
            continue
        flag = _OPTION_FLAGS.get(key, key)
        out.append(
            f"{flag} (recorded {_short(recorded.get(key))}, requested {_short(now.get(key))})"
        )
    return out


def _short(value: Any, limit: int = 120) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 1] + "…"


def _check_existing(out: Path, options: RecordedOptions) -> None:
    """Refuse to mix two option sets in one cache folder (naming each option that differs)."""
    fingerprint = options_fingerprint(options)
    folder = units_dir(out)
    if not folder.is_dir():
        return
    recorded = _read_json(folder / "options.json")
    differs: list[str] = []
    if recorded is not None:
        try:
            other: str | None = options_fingerprint(RecordedOptions.from_json(recorded))
        except CacheError:  # not options this gneva writes: other options
            other = None
        if isinstance(recorded, dict):
            differs = options_differences(recorded, options)
    else:
        first = next(iter(sorted(folder.glob("u*.json"))), None)
        sc = _load_sidecar(first) if first is not None else None
        if sc is None:
            return
        other = sc.fingerprint
    if other != fingerprint:
        what = "; ".join(differs) if differs else "options.json is missing or not readable"
        raise ConfigError(
            f"{out} already holds a cache prepared with other options ({folder / 'options.json'}):"
            f" {what}; use a new --out folder, repeat the recorded options, or delete this "
            "folder to start over"
        )


def prep(
    dataset: str,
    raw: Path,
    out: Path,
    options: PrepOptions | None = None,
    **overrides: Any,
) -> PrepReport:
    """Prepare (or resume preparing) a cache from raw dataset files.

    Args:
        dataset: ``interaction``, ``argoverse`` or ``argoverse1``.
        raw: Raw root folder, laid out as the adapter expects (see datasets.md).
        out: Cache folder (created if needed).
        options: How to prepare (default :class:`PrepOptions`).
        **overrides: :class:`PrepOptions` fields that replace those of ``options``
            (``prep(d, raw, out, splits=("train",), limit=10)``).

    Returns:
        The :class:`PrepReport`; counts cover the whole cache when merged, else this run.

    Raises:
        ConfigError: bad option (:meth:`PrepOptions.checked`), ``out`` not a folder for a
            cache, or ``out`` holds a cache made with other options.
        OptionUsageError: options that do not go together.
        InputError: the raw root does not have the layout the adapter expects.
    """
    check_out_folder(Path(out))
    opts = replace(options or PrepOptions(), **overrides).checked(dataset, Path(raw))
    with prep_lock(Path(out), opts.shard):
        return _prep_locked(dataset, Path(raw), Path(out), opts)


def _prep_locked(dataset: str, raw: Path, out: Path, opts: PrepOptions) -> PrepReport:
    """:func:`prep` under the cache folder's lock."""
    t0 = time.perf_counter()
    fmt = ShardFormat(opts.fmt)
    splits, limit, shard = opts.splits, opts.limit, opts.shard  # checked by prep()
    n_workers = opts.workers if opts.workers is not None else (os.cpu_count() or 1)
    canonical = canonical_dataset(dataset)
    adapter_options = dict(opts.adapter_options or {})
    adapter = get_adapter(canonical, raw, **adapter_options)
    items = sorted(adapter.discover(tuple(splits)), key=lambda it: it.key)
    skipped = skipped_entries(raw, canonical, splits, items)
    if limit is not None:
        items = items[:limit]
    split_report = getattr(adapter, "split_report", None)
    options = opts.recorded(
        canonical, raw, recording_splits=split_report() if callable(split_report) else None
    )
    fp = options_fingerprint(options)
    out.mkdir(parents=True, exist_ok=True)
    _check_existing(out, options)
    CacheLayout(out).shards_dir.mkdir(parents=True, exist_ok=True)
    units_dir(out).mkdir(parents=True, exist_ok=True)
    write_json_atomic(options.to_json(), units_dir(out) / "options.json")
    write_json_atomic([e.to_json() for e in skipped], units_dir(out) / SKIPPED_FILE)

    units = plan_units(items, fp, opts.items_per_unit)
    remove_stale_units(out, units, shard)  # units of inputs that are gone or regrouped
    write_plan(out, [u.name for u in units])
    mine = [u for u in units if shard is None or u.index % shard[1] == shard[0]]
    todo: list[WorkUnit] = []
    report = PrepReport(
        cache=out, units_total=len(mine), skipped=[(e.key, e.reason) for e in skipped]
    )
    for unit in mine:
        done, why = _unit_state(out, unit, fp)
        if done and why is None:
            report.units_skipped += 1
            _clean_unit(out, unit, fmt, keep_results=True)
        else:
            if why is not None:
                report.redone.append((unit.name, why))
            _clean_unit(out, unit, fmt)
            todo.append(unit)
    report.units_run = len(todo)

    ctx = _UnitContext(
        out=out,
        dataset=canonical,
        raw=raw,
        adapter_options=adapter_options,
        map_radius_m=float(opts.map_radius_m),
        fmt=fmt,
        fingerprint=fp,
        units_total=len(units),
    )
    new_samples = 0
    bar = _progress_bar(sum(len(u.items) for u in todo), opts.progress)
    t_run = time.perf_counter()
    try:
        for summary in _run_units(todo, ctx, adapter, n_workers):
            new_samples += summary.samples
            report.rejections.extend(summary.rejections)
            if bar is not None:
                rate = new_samples / max(time.perf_counter() - t_run, 1e-9)
                bar.update(summary.items, samples=new_samples, samples_per_s=round(rate))
    finally:
        if bar is not None:
            bar.close()
    run_s = time.perf_counter() - t_run

    do_merge = opts.merge_after and (shard is None or shard[1] == 1)
    if do_merge:
        merged = _merge_locked(out, time.perf_counter())  # prep() holds the lock already
        report.samples_written = merged.samples_written
        report.inputs_written = merged.inputs_written
        report.inputs_rejected = merged.inputs_rejected
        report.scenarios_rejected = merged.scenarios_rejected
        report.rejections = merged.rejections
        report.warnings = merged.warnings
        report.skipped = merged.skipped
        report.merged = True
    else:
        _fill_counts_from_sidecars(report, out, [u.name for u in mine])
    report.seconds = time.perf_counter() - t0
    report.samples_per_s = new_samples / run_s if new_samples and run_s > 0 else 0.0
    return report


def _progress_bar(total: int, progress: bool | Reporter) -> Counter | None:
    reporter = as_reporter(progress)
    if reporter.quiet or total == 0:
        return None
    return reporter.counter(total, "gneva prep", "input")


def _run_units(
    todo: list[WorkUnit], ctx: _UnitContext, adapter: SourceAdapter, n_workers: int
) -> Iterator[UnitSummary]:
    if not todo:
        return
    if n_workers == 1 or len(todo) == 1:
        for unit in todo:
            yield run_unit(adapter, unit, ctx)
        return
    # spawn, not fork: polars (used by the adapters) deadlocks in a forked child once its
    # thread pool has started in the parent
    pool_ctx = mp.get_context("spawn")
    with pool_ctx.Pool(
        processes=min(n_workers, len(todo)), initializer=_worker_init, initargs=(ctx,)
    ) as pool:
        yield from pool.imap_unordered(_worker_run, todo, chunksize=1)


def _fill_counts_from_sidecars(report: PrepReport, out: Path, names: list[str]) -> None:
    report.rejections = []
    for name in names:
        sc = _load_sidecar(sidecar_path(out, name))
        if sc is None:
            continue
        report.samples_written += len(sc.index_rows)
        report.rejections.extend(sc.rejections())
        for entry in sc.inputs:
            if entry.status == InputStatus.WRITTEN:
                report.inputs_written += 1
            else:
                report.inputs_rejected += 1
            report.scenarios_rejected += len(entry.rejected_scenarios)


# --------------------------------------------------------------------------- merge


def merge(out: Path) -> PrepReport:
    """Merge the per-unit sidecars of ``out`` into ``index.parquet`` and ``manifest.json``.

    Raises:
        CacheError: no sidecars, sidecars of different option sets, missing units (a
            ``--shard`` job did not finish), a shard missing or of the wrong size, or a
            sample id present twice.
    """
    t0 = time.perf_counter()
    out = Path(out)
    check_out_folder(out)
    if not out.is_dir():
        raise CacheError(
            f"--out {out}: no prep state found (folder missing); run `gneva prep` first"
        )
    with prep_lock(out):
        return _merge_locked(out, t0)


def _merge_locked(out: Path, t0: float) -> PrepReport:
    """:func:`merge` under the cache folder's lock, which the caller holds (``t0``: its start)."""
    layout = CacheLayout(out)
    opts_path = units_dir(out) / "options.json"
    data = _read_json(opts_path)
    if data is None:
        raise CacheError(
            f"{out}: no prep state found ({opts_path} missing); run `gneva prep` first"
        )
    options = RecordedOptions.from_json(data, source=opts_path)
    sidecars, total = _merge_sidecars(out, opts_path, options_fingerprint(options))
    rows, inputs, sources, shards = _merged_parts(layout, sidecars)
    skipped_path = units_dir(out) / SKIPPED_FILE
    skipped = _read_json(skipped_path)
    manifest = replace(
        build_manifest(
            dataset=options.dataset,
            options=options.manifest_json(),
            sources=sources,
            inputs=inputs,
            shards=shards,
        ),
        map_coverage=merge_coverage(sidecars[i].map_coverage for i in sidecars),
        skipped=tuple(
            KeyReason.from_json(e, source=skipped_path, where=f"skipped[{i}]")
            for i, e in enumerate(skipped if isinstance(skipped, list) else [])
        ),
        warnings=tuple(duplicate_inputs(sources, inputs)),
    )
    write_index(rows, layout.index_path)  # tmp + rename inside
    write_manifest(manifest, layout.manifest_path)

    report = PrepReport(
        cache=out,
        units_total=total,
        merged=True,
        warnings=list(manifest.warnings or ()),
        skipped=[(e.key, e.reason) for e in manifest.skipped or ()],
    )
    counts = manifest.counts
    report.samples_written = counts.samples
    report.inputs_written = counts.inputs_written
    report.inputs_rejected = counts.inputs_rejected
    report.scenarios_rejected = counts.scenarios_rejected or 0
    report.rejections = rejections(manifest.inputs)
    report.seconds = time.perf_counter() - t0
    return report


def _merge_sidecars(
    out: Path, opts_path: Path, fingerprint: str
) -> tuple[dict[int, UnitSidecar], int]:
    """The sidecars of the current plan by unit index, and the number of units planned.

    Raises:
        CacheError: a sidecar edited or of other options, none at all, or units missing.
    """
    sidecars: dict[int, UnitSidecar] = {}
    total: int | None = None
    plan = read_plan(out)
    paths = sorted(units_dir(out).glob("u*.json"))
    if plan is not None:  # only the current plan's units (stale ones are never merged)
        wanted = set(plan)
        paths = [p for p in paths if p.stem in wanted]
    required = seals_required(out)
    for path in paths:
        sc = _read_sidecar(path)
        problem = sidecar_seal_problem(sc.to_json(), required=required)
        if problem is not None:  # an edited sidecar never becomes index rows
            raise CacheError(
                f"{path}: unit sidecar {problem}; re-run the same `gneva prep` command "
                "(it redoes that unit), then merge"
            )
        if sc.fingerprint != fingerprint:
            raise CacheError(
                f"{path}: unit was prepared with other options than {opts_path}; "
                "prepare into a fresh folder"
            )
        sidecars[sc.unit_index] = sc
        total = sc.units_total
    if total is None:
        raise CacheError(f"{out}: no completed prep units to merge (no input was found?)")
    missing = sorted(set(range(total)) - set(sidecars))
    if missing:
        shown = ", ".join(str(m) for m in missing[:20])
        raise CacheError(
            f"{out}: {len(missing)} of {total} prep units are not complete (units {shown}"
            f"{' …' if len(missing) > 20 else ''}); run the missing `gneva prep --shard` jobs "
            "(they resume) before merging"
        )
    return sidecars, total


def _merged_parts(
    layout: CacheLayout, sidecars: dict[int, UnitSidecar]
) -> tuple[list[dict[str, Any]], list[InputEntry], list[SourceEntry], list[ShardEntry]]:
    """Index rows (sorted by sample id), inputs, sources and shards of all units, in unit order.

    Raises:
        CacheError: a shard missing or of the wrong size, a sample id present twice.
    """
    rows: list[dict[str, Any]] = []
    inputs: list[InputEntry] = []
    sources: list[SourceEntry] = []
    shards: list[ShardEntry] = []
    for idx in sorted(sidecars):
        sc = sidecars[idx]
        rows.extend(sc.index_rows)
        inputs.extend(sc.inputs)
        sources.extend(sc.sources)
        if sc.shard is not None:
            shard = sc.shard
            path = layout.shard_path(shard.name)
            if not path.is_file() or path.stat().st_size != shard.bytes:
                found = path.stat().st_size if path.is_file() else "missing"
                raise CacheError(
                    f"shard {shard.name}: expected {shard.bytes} bytes, found {found}; "
                    "re-run `gneva prep` (it redoes that unit)"
                )
            shards.append(shard)
    rows.sort(key=lambda r: r["sample_id"])
    for a, b in itertools.pairwise(rows):
        if a["sample_id"] == b["sample_id"]:
            raise CacheError(
                f"sample id {a['sample_id']} appears twice (shards {a.get('shard')} and "
                f"{b.get('shard')}); two inputs describe the same scenario"
            )
    return rows, inputs, sources, shards
