"""Typed records of the cache's JSON files: the manifest, the unit sidecars and their entries.

Every JSON document that prep, merge, check and info pass between them is one of these
frozen dataclasses (docs/cache_format.md describes the files):

* :class:`ManifestRecord`: ``CACHE/manifest.json``, with :class:`SourceEntry`,
  :class:`InputEntry` (and its :class:`KeyReason` rejected scenarios), :class:`ShardEntry`
  and :class:`Counts`;
* :class:`UnitSidecar`: ``CACHE/prep_units/<unit>.json``, what one work unit wrote;
* :class:`RecordedOptions`: ``CACHE/prep_units/options.json``, the options that determine the
  cache content (the manifest's ``options`` without ``sidecar_version``).

``to_json()`` gives exactly the JSON object that is written (same keys, in the same order,
same values), so existing caches read and re-write byte for byte and the checksums over
canonical JSON (``manifest_sha256``, ``sidecar_sha256``) stay valid. ``from_json(d,
source=path)`` validates: a missing key or a value of the wrong type is a
:class:`~gneva_data.errors.CacheError` naming the file, the key, what was expected and what
was found. Values are kept as read (an ``int`` stays an ``int``), never coerced.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path
from typing import Any, Self

from gneva_data.errors import CacheError

#: Cache format written (the manifest's ``format_version``). 2: the index has ``group_id``
#: (the independent unit of a sample: a raw recording, a case, a sequence; hash-based held-out
#: divisions group by it) and every manifest input has its ``split_policy``.
CACHE_FORMAT_VERSION = 2
#: Cache formats read. A version 1 index (no ``group_id``) gets it derived on reading
#: (``gneva_data.cache.layout.derive_group_ids``); version 1 inputs have no ``split_policy``.
READABLE_FORMAT_VERSIONS = (1, 2)
#: Version of the unit sidecar layout (part of the options, hence of the fingerprint).
SIDECAR_VERSION = 2


class InputStatus(StrEnum):
    """What became of an input file (``inputs[*].status``)."""

    WRITTEN = "written"
    REJECTED = "rejected"


def _type_name(typ: type | tuple[type, ...]) -> str:
    types = typ if isinstance(typ, tuple) else (typ,)
    names = {str: "a string", int: "an integer", list: "a list", dict: "an object"}
    names |= {float: "a number", bool: "a boolean", type(None): "null"}
    return " or ".join(names.get(t, t.__name__) for t in types)


class _Fields:
    """Checked access to the keys of one JSON object (errors name file, place and key).

    Args:
        data: The parsed JSON value that should be an object.
        source: The file it was read from (None: named ``<json>``).
        where: The place inside the file, e.g. ``manifest shards[0]``.
        required: Keys that must be present (all missing ones are listed together).
    """

    def __init__(
        self, data: Any, source: Path | None, where: str, required: Iterable[str] = ()
    ) -> None:
        self.source = "<json>" if source is None else str(source)
        self.where = where
        if not isinstance(data, dict):
            raise CacheError(
                f"{self.source}: {where} must be a JSON object, found {type(data).__name__}"
            )
        self.data: dict[str, Any] = data
        missing = [k for k in required if k not in data]
        if missing:
            raise CacheError(f"{self.source}: {where} lacks keys {missing}")

    def get(self, key: str, typ: type | tuple[type, ...], default: Any = None) -> Any:
        """``data[key]`` checked to be of type ``typ`` (``bool`` is never an ``int``)."""
        if key not in self.data:
            return default
        value = self.data[key]
        types = typ if isinstance(typ, tuple) else (typ,)
        if not isinstance(value, types) or (isinstance(value, bool) and bool not in types):
            raise CacheError(
                f"{self.source}: {self.where}.{key} must be {_type_name(typ)}, found {value!r}"
            )
        return value

    def items(self, key: str) -> list[Any]:
        """``data[key]``, checked to be a list."""
        return list(self.get(key, list, []))

    def place(self, key: str, i: int | None = None) -> str:
        """Where ``data[key]`` (or its ``i``-th element) is, for nested records' errors."""
        return f"{self.where} {key}" if i is None else f"{self.where} {key}[{i}]"


def _optional(out: dict[str, Any], key: str, value: Any) -> None:
    """Set ``out[key]`` unless ``value`` is None (a key older files lack, or written only then)."""
    if value is not None:
        out[key] = value


@dataclass(frozen=True)
class KeyReason:
    """A named thing and why it was rejected or skipped (``{"key", "reason"}``).

    Used for an input's rejected scenarios (``key`` = ``<input key>#<scenario id>``) and the
    manifest's ``skipped`` entries (``key`` relative to the raw root).
    """

    key: str
    reason: str

    def to_json(self) -> dict[str, Any]:
        """``{"key", "reason"}``."""
        return {"key": self.key, "reason": self.reason}

    @classmethod
    def from_json(cls, d: Any, *, source: Path | None = None, where: str = "entry") -> Self:
        """Validate and read one entry (see :class:`_Fields` for the errors)."""
        f = _Fields(d, source, where, ("key", "reason"))
        return cls(key=f.get("key", str), reason=f.get("reason", str))


@dataclass(frozen=True)
class SourceEntry:
    """An input file's size and sha256 (``sources[*]``), or why it could not be read.

    Attributes:
        key: The input's key (path relative to the raw root).
        bytes: Size in bytes; None when unreadable.
        sha256: Hex sha256 of the content; None when unreadable.
        error: Why the file could not be read (only then present).
    """

    key: str
    bytes: int | None
    sha256: str | None
    error: str | None = None

    def to_json(self) -> dict[str, Any]:
        """``{"key", "bytes", "sha256"}`` (+ ``"error"`` for an unreadable file)."""
        out: dict[str, Any] = {"key": self.key, "bytes": self.bytes, "sha256": self.sha256}
        _optional(out, "error", self.error)
        return out

    @classmethod
    def from_json(cls, d: Any, *, source: Path | None = None, where: str = "source") -> Self:
        """Validate and read one entry."""
        f = _Fields(d, source, where, ("key", "bytes", "sha256"))
        return cls(
            key=f.get("key", str),
            bytes=f.get("bytes", (int, type(None))),
            sha256=f.get("sha256", (str, type(None))),
            error=f.get("error", (str, type(None))),
        )


@dataclass(frozen=True)
class InputEntry:
    """What prep did with one input file (``inputs[*]``).

    Attributes:
        key: The input's key (path relative to the raw root).
        split: The split it was read as.
        status: Written or rejected as a whole.
        samples: Samples written from it.
        reason: Why it was rejected (``""`` when written; null in hand-made manifests).
        rejected_scenarios: Scenarios rejected inside it.
        split_policy: What gave it its split (``gneva_data.sources.base.SplitPolicy`` value);
            None in format version 1.
    """

    key: str
    split: str
    status: InputStatus
    samples: int
    reason: str | None
    rejected_scenarios: tuple[KeyReason, ...]
    split_policy: str | None = None

    def to_json(self) -> dict[str, Any]:
        """The entry as written (``split_policy`` absent when None)."""
        out: dict[str, Any] = {
            "key": self.key,
            "split": self.split,
            "status": str(self.status),
            "samples": self.samples,
            "reason": self.reason,
            "rejected_scenarios": [r.to_json() for r in self.rejected_scenarios],
        }
        _optional(out, "split_policy", self.split_policy)
        return out

    @classmethod
    def from_json(cls, d: Any, *, source: Path | None = None, where: str = "input") -> Self:
        """Validate and read one entry."""
        f = _Fields(
            d, source, where, ("key", "split", "status", "samples", "reason", "rejected_scenarios")
        )
        status = f.get("status", str)
        if status not in tuple(InputStatus):
            raise CacheError(
                f"{f.source}: {where}.status must be one of {[str(s) for s in InputStatus]}, "
                f"found {status!r}"
            )
        rejected = f.items("rejected_scenarios")
        return cls(
            key=f.get("key", str),
            split=f.get("split", str),
            status=InputStatus(status),
            samples=f.get("samples", int),
            reason=f.get("reason", (str, type(None))),
            rejected_scenarios=tuple(
                KeyReason.from_json(r, source=source, where=f.place("rejected_scenarios", i))
                for i, r in enumerate(rejected)
            ),
            split_policy=f.get("split_policy", str),
        )


@dataclass(frozen=True)
class ShardEntry:
    """One shard file (``shards[*]``, and a sidecar's ``shard``).

    Attributes:
        name: File name relative to ``CACHE/shards``.
        format: ``mcap`` or ``parquet`` (a ``ShardFormat`` value).
        samples: Samples in the shard.
        bytes: File size in bytes.
        sha256: Hex sha256 of the file.
    """

    name: str
    format: str
    samples: int
    bytes: int
    sha256: str

    def to_json(self) -> dict[str, Any]:
        """``{"name", "format", "samples", "bytes", "sha256"}``."""
        return {
            "name": self.name,
            "format": self.format,
            "samples": self.samples,
            "bytes": self.bytes,
            "sha256": self.sha256,
        }

    @classmethod
    def from_json(cls, d: Any, *, source: Path | None = None, where: str = "shard") -> Self:
        """Validate and read one entry."""
        f = _Fields(d, source, where, ("name", "format", "samples", "bytes", "sha256"))
        return cls(
            name=f.get("name", str),
            format=f.get("format", str),
            samples=f.get("samples", int),
            bytes=f.get("bytes", int),
            sha256=f.get("sha256", str),
        )


@dataclass(frozen=True)
class Counts:
    """The manifest's ``counts`` (they add up: checked when the manifest is built).

    Attributes:
        inputs: Inputs listed.
        inputs_written, inputs_rejected: Inputs written / rejected as a whole.
        samples: Samples in the cache.
        scenarios_rejected: Scenarios rejected inside inputs (None: not recorded).
    """

    inputs: int
    inputs_written: int
    inputs_rejected: int
    samples: int
    scenarios_rejected: int | None = None

    def to_json(self) -> dict[str, Any]:
        """The counts as written."""
        out: dict[str, Any] = {
            "inputs": self.inputs,
            "inputs_written": self.inputs_written,
            "inputs_rejected": self.inputs_rejected,
            "samples": self.samples,
        }
        _optional(out, "scenarios_rejected", self.scenarios_rejected)
        return out

    @classmethod
    def from_json(cls, d: Any, *, source: Path | None = None, where: str = "counts") -> Self:
        """Validate and read the counts."""
        f = _Fields(d, source, where, ("inputs", "inputs_written", "inputs_rejected", "samples"))
        return cls(
            inputs=f.get("inputs", int),
            inputs_written=f.get("inputs_written", int),
            inputs_rejected=f.get("inputs_rejected", int),
            samples=f.get("samples", int),
            scenarios_rejected=f.get("scenarios_rejected", int),
        )


@dataclass(frozen=True)
class RecordedOptions:
    """The prep options that determine a cache's content (``prep_units/options.json``).

    The manifest records them without ``sidecar_version``; all of them but ``raw_root`` make
    the options fingerprint (``gneva_data.cache.prep.options_fingerprint``).

    Attributes:
        dataset: Canonical dataset name.
        raw_root: The raw root, resolved.
        splits: Splits read.
        map_radius_m: Map crop radius, m.
        format: Shard format (``mcap`` / ``parquet``).
        limit: Only the first N input items, or None.
        adapter_options: Extra adapter keyword arguments, sorted by name (plain JSON).
        items_per_unit: Override of the items per work unit, or None.
        sidecar_version: :data:`SIDECAR_VERSION` of the sidecars.
        recording_splits: The adapter's ``split_report()`` (INTERACTION), else None.
    """

    dataset: str
    raw_root: str
    splits: tuple[str, ...]
    map_radius_m: float
    format: str
    limit: int | None
    adapter_options: dict[str, Any]
    items_per_unit: int | None
    sidecar_version: int = SIDECAR_VERSION
    recording_splits: dict[str, Any] | None = None

    def to_json(self) -> dict[str, Any]:
        """The options as ``options.json`` holds them."""
        out: dict[str, Any] = {
            "dataset": self.dataset,
            "raw_root": self.raw_root,
            "splits": list(self.splits),
            "map_radius_m": self.map_radius_m,
            "format": self.format,
            "limit": self.limit,
            "adapter_options": dict(self.adapter_options),
            "items_per_unit": self.items_per_unit,
            "sidecar_version": self.sidecar_version,
        }
        _optional(out, "recording_splits", self.recording_splits)
        return out

    def manifest_json(self) -> dict[str, Any]:
        """The options as the manifest records them (without ``sidecar_version``)."""
        return {k: v for k, v in self.to_json().items() if k != "sidecar_version"}

    @classmethod
    def from_json(cls, d: Any, *, source: Path | None = None, where: str = "options") -> Self:
        """Validate and read the options."""
        keys: tuple[str, ...] = ("dataset", "raw_root", "splits", "map_radius_m", "format")
        keys += ("limit", "adapter_options", "items_per_unit", "sidecar_version")
        f = _Fields(d, source, where, keys)
        splits = f.items("splits")
        for i, s in enumerate(splits):
            if not isinstance(s, str):
                raise CacheError(f"{f.source}: {where}.splits[{i}] must be a string, found {s!r}")
        return cls(
            dataset=f.get("dataset", str),
            raw_root=f.get("raw_root", str),
            splits=tuple(splits),
            map_radius_m=f.get("map_radius_m", (int, float)),
            format=f.get("format", str),
            limit=f.get("limit", (int, type(None))),
            adapter_options=f.get("adapter_options", dict),
            items_per_unit=f.get("items_per_unit", (int, type(None))),
            sidecar_version=f.get("sidecar_version", int),
            recording_splits=f.get("recording_splits", dict),
        )


#: Key of the manifest's checksum of its own content.
MANIFEST_SHA256_KEY = "manifest_sha256"
#: Key of the manifest's checksums of the index and the prep state files.
FILES_KEY = "files"


@dataclass(frozen=True)
class ManifestRecord:
    """``CACHE/manifest.json`` (docs/cache_format.md, "manifest.json" and "Integrity").

    Attributes:
        format_version: One of :data:`READABLE_FORMAT_VERSIONS`.
        dataset: Canonical dataset name.
        options: The prep options (:meth:`RecordedOptions.manifest_json`; any JSON object in
            manifests not written by prep).
        sources: Every input file's size and sha256, sorted by key.
        inputs: What became of every input, sorted by key.
        shards: The shard files, sorted by name.
        counts: Totals (they add up).
        gneva_version, created_utc: Who wrote it, when (ISO 8601 UTC); None when absent.
        map_coverage: ``{location: {"scenarios", "uncovered", "covered_share"}}``
            (``gneva_data.cache.coverage.merge_coverage``); None when absent.
        skipped: Entries of the split folders prep did not read; None when absent.
        warnings: e.g. the same input under two splits; None when absent.
        files: ``{relative path: {"bytes", "sha256"}}`` of the index and prep state, as
            recorded (``gneva check`` reports a malformed one); None in unsealed manifests.
        manifest_sha256: The checksum of the other keys, as recorded; None when unsealed.
        extra: Keys this gneva does not know, kept as read so that the checksum covers them.
    """

    format_version: int
    dataset: str
    options: dict[str, Any]
    sources: tuple[SourceEntry, ...]
    inputs: tuple[InputEntry, ...]
    shards: tuple[ShardEntry, ...]
    counts: Counts
    gneva_version: str | None = None
    created_utc: str | None = None
    map_coverage: dict[str, Any] | None = None
    skipped: tuple[KeyReason, ...] | None = None
    warnings: tuple[str, ...] | None = None
    files: Any = None
    manifest_sha256: Any = None
    extra: Mapping[str, Any] | None = None

    def to_json(self) -> dict[str, Any]:
        """The manifest as written (optional keys only when set, in the order merge adds them)."""
        out: dict[str, Any] = {"format_version": self.format_version}
        _optional(out, "gneva_version", self.gneva_version)
        _optional(out, "created_utc", self.created_utc)
        out |= {
            "dataset": self.dataset,
            "options": dict(self.options),
            "sources": [s.to_json() for s in self.sources],
            "inputs": [i.to_json() for i in self.inputs],
            "shards": [s.to_json() for s in self.shards],
            "counts": self.counts.to_json(),
        }
        _optional(out, "map_coverage", self.map_coverage)
        if self.skipped is not None:
            out["skipped"] = [s.to_json() for s in self.skipped]
        if self.warnings is not None:
            out["warnings"] = list(self.warnings)
        out |= dict(self.extra or {})
        _optional(out, FILES_KEY, self.files)
        _optional(out, MANIFEST_SHA256_KEY, self.manifest_sha256)
        return out

    @classmethod
    def from_json(cls, d: Any, *, source: Path | None = None) -> Self:
        """Validate and read a manifest.

        Raises:
            CacheError: A missing key, a value of the wrong type, or a format version this
                gneva does not read (naming ``source`` and the key).
        """
        keys = ("format_version", "dataset", "options", "sources", "inputs", "shards", "counts")
        f = _Fields(d, source, "manifest", keys)
        version = d["format_version"]
        if version not in READABLE_FORMAT_VERSIONS or isinstance(version, bool):
            readable = ", ".join(str(v) for v in READABLE_FORMAT_VERSIONS)
            raise CacheError(
                f"{f.source}: cache format version {version}, this gneva reads {readable}"
            )
        warnings = f.get("warnings", list)
        if warnings is not None and not all(isinstance(w, str) for w in warnings):
            raise CacheError(f"{f.source}: manifest.warnings must be a list of strings")
        skipped = f.get("skipped", list)
        known = {*keys, "gneva_version", "created_utc", "map_coverage", "skipped", "warnings"}
        known |= {FILES_KEY, MANIFEST_SHA256_KEY}
        return cls(
            format_version=version,
            dataset=f.get("dataset", str),
            options=f.get("options", dict),
            sources=tuple(
                SourceEntry.from_json(s, source=source, where=f.place("sources", i))
                for i, s in enumerate(f.items("sources"))
            ),
            inputs=tuple(
                InputEntry.from_json(s, source=source, where=f.place("inputs", i))
                for i, s in enumerate(f.items("inputs"))
            ),
            shards=tuple(
                ShardEntry.from_json(s, source=source, where=f.place("shards", i))
                for i, s in enumerate(f.items("shards"))
            ),
            counts=Counts.from_json(d["counts"], source=source, where="manifest 'counts'"),
            gneva_version=f.get("gneva_version", str),
            created_utc=f.get("created_utc", str),
            map_coverage=f.get("map_coverage", dict),
            skipped=None
            if skipped is None
            else tuple(
                KeyReason.from_json(s, source=source, where=f.place("skipped", i))
                for i, s in enumerate(skipped)
            ),
            warnings=None if warnings is None else tuple(warnings),
            files=d.get(FILES_KEY),
            manifest_sha256=d.get(MANIFEST_SHA256_KEY),
            extra={k: v for k, v in d.items() if k not in known} or None,
        )


#: Sidecar key of the sidecar's own checksum.
SIDECAR_SHA256_KEY = "sidecar_sha256"


@dataclass(frozen=True)
class UnitSidecar:
    """``CACHE/prep_units/<unit>.json``: what one work unit wrote.

    A unit is complete iff its sidecar exists and its shard has the recorded size.

    Attributes:
        sidecar_version: :data:`SIDECAR_VERSION`.
        fingerprint: The options fingerprint it was prepared with.
        dataset: Canonical dataset name.
        unit: The unit's name (``u{index:05d}-{hash}``).
        unit_index: Position of the unit in the plan (0-based).
        units_total: Units in the plan.
        items: The unit's input keys, in order.
        shard: Its shard, or None when no sample was written.
        index_rows: The index rows of its samples (``gneva_data.cache.layout.index_row``).
        inputs: What became of each input.
        sources: Size and sha256 of each input file.
        map_coverage: ``{location: {"scenarios", "uncovered"}}`` of this unit (None in
            sidecars of a gneva before map coverage).
        sidecar_sha256: Checksum of the other keys (``gneva_data.cache.rerun``), None unsealed.
    """

    sidecar_version: int
    fingerprint: str
    dataset: str
    unit: str
    unit_index: int
    units_total: int
    items: tuple[str, ...]
    shard: ShardEntry | None
    index_rows: tuple[dict[str, Any], ...]
    inputs: tuple[InputEntry, ...]
    sources: tuple[SourceEntry, ...]
    map_coverage: dict[str, Any] | None = None
    sidecar_sha256: str | None = None

    def to_json(self) -> dict[str, Any]:
        """The sidecar as written."""
        out: dict[str, Any] = {
            "sidecar_version": self.sidecar_version,
            "fingerprint": self.fingerprint,
            "dataset": self.dataset,
            "unit": self.unit,
            "unit_index": self.unit_index,
            "units_total": self.units_total,
            "items": list(self.items),
            "shard": None if self.shard is None else self.shard.to_json(),
            "index_rows": [dict(r) for r in self.index_rows],
            "inputs": [i.to_json() for i in self.inputs],
            "sources": [s.to_json() for s in self.sources],
        }
        _optional(out, "map_coverage", self.map_coverage)
        _optional(out, SIDECAR_SHA256_KEY, self.sidecar_sha256)
        return out

    @classmethod
    def from_json(cls, d: Any, *, source: Path | None = None) -> Self:
        """Validate and read a sidecar.

        Raises:
            CacheError: A missing key or a value of the wrong type (naming ``source``).
        """
        keys: tuple[str, ...] = ("sidecar_version", "fingerprint", "dataset", "unit")
        keys += ("unit_index",)
        keys += ("units_total", "items", "shard", "index_rows", "inputs", "sources")
        f = _Fields(d, source, "sidecar", keys)
        items = f.items("items")
        rows = f.items("index_rows")
        if not all(isinstance(k, str) for k in items):
            raise CacheError(f"{f.source}: sidecar.items must be a list of strings")
        if not all(isinstance(r, dict) for r in rows):
            raise CacheError(f"{f.source}: sidecar.index_rows must be a list of objects")
        shard = d["shard"]
        return cls(
            sidecar_version=f.get("sidecar_version", int),
            fingerprint=f.get("fingerprint", str),
            dataset=f.get("dataset", str),
            unit=f.get("unit", str),
            unit_index=f.get("unit_index", int),
            units_total=f.get("units_total", int),
            items=tuple(items),
            shard=None
            if shard is None
            else ShardEntry.from_json(shard, source=source, where="sidecar shard"),
            index_rows=tuple(rows),
            inputs=tuple(
                InputEntry.from_json(s, source=source, where=f.place("inputs", i))
                for i, s in enumerate(f.items("inputs"))
            ),
            sources=tuple(
                SourceEntry.from_json(s, source=source, where=f.place("sources", i))
                for i, s in enumerate(f.items("sources"))
            ),
            map_coverage=f.get("map_coverage", dict),
            sidecar_sha256=f.get(SIDECAR_SHA256_KEY, str),
        )

    def rejections(self) -> list[tuple[str, str]]:
        """``(key, reason)`` of every input rejected as a whole and every rejected scenario."""
        return rejections(self.inputs)


def rejections(inputs: Iterable[InputEntry]) -> list[tuple[str, str]]:
    """``(key, reason)`` of every rejected input (as a whole) and scenario, in input order."""
    out: list[tuple[str, str]] = []
    for entry in inputs:
        if entry.status == InputStatus.REJECTED:
            out.append((entry.key, str(entry.reason)))
        out.extend((r.key, r.reason) for r in entry.rejected_scenarios)
    return out
