"""Typed records of the cache's JSON files: the manifest, the unit sidecars and their entries.

Every JSON document that prep, merge, check and info pass between them is one of these
frozen dataclasses (docs/cache_format.md describes the files):

* :class:`ManifestRecord`: ``CACHE/manifest.json``, with :class:`SourceEntry`,
  :class:`InputEntry` (and its :class:`KeyReason` rejected scenarios), :class:`ShardEntry`
  and :class:`Counts`;
* :class:`UnitSidecar`: ``CACHE/prep_units/<unit>.json``, what one work unit wrote;
* :class:`RecordedOptions`: ``CACHE/prep_units/options.json``, the options that determine the
  cache content (the manifest's ``options`` without ``sidecar_version``).

A record's fields are its JSON keys, and their annotations its JSON types (:class:`_Record`):
``str``, ``int`` (never a boolean), ``float`` (an integer too), ``dict[str, Any]`` (an
object), ``tuple[T, ...]`` (a list), a nested record (an object), a ``StrEnum`` (one of its
values), ``X | None`` (null allowed). A field without a default is a required key; a field
that defaults to None is a key older files lack, absent from the JSON while it is None.

``to_json()`` gives exactly the JSON object that is written (same keys, same values), so
existing caches read and re-write byte for byte and the checksums over canonical JSON
(``manifest_sha256``, ``sidecar_sha256``) stay valid. ``from_json(d, source=path)``
validates: a missing or unknown key or a value of the wrong type is a
:class:`~gneva_data.errors.CacheError` naming the file, the place and the key, what was
expected and what was found. Values are kept as read (an ``int`` stays an ``int``).
"""

from __future__ import annotations

import dataclasses
import functools
import types
import typing
from collections.abc import Hashable, Iterable, Mapping
from dataclasses import dataclass, field
from enum import Enum, StrEnum
from pathlib import Path
from typing import Any, ClassVar, Self

from gneva_data.errors import CacheError

#: Cache format written (the manifest's ``format_version``). 2: the index has ``group_id``
#: (the independent unit of a sample: a raw recording, a case, a sequence; hash-based held-out
#: divisions group by it) and every manifest input has its ``split_policy``.
#: 3: sample payloads are ``gneva-ndarray-v2`` (binary header, ``gneva_data.cache.codec``), so
#: a gneva that reads only 1 / 2 refuses the cache at its manifest.
CACHE_FORMAT_VERSION = 3
#: Cache formats read. A version 1 index (no ``group_id``) gets it derived on reading
#: (``gneva_data.cache.layout.derive_group_ids``); version 1 inputs have no ``split_policy``;
#: version 1 / 2 shards hold ``gneva-ndarray-v1`` payloads (still decoded).
READABLE_FORMAT_VERSIONS = (1, 2, 3)
#: Version of the unit sidecar layout (part of the options, hence of the fingerprint).
SIDECAR_VERSION = 2
#: Key of the manifest's checksum of its own content.
MANIFEST_SHA256_KEY = "manifest_sha256"
#: Key of the manifest's checksums of the index and the prep state files.
FILES_KEY = "files"
#: Sidecar key of the sidecar's own checksum.
SIDECAR_SHA256_KEY = "sidecar_sha256"
#: Field metadata of a record field that is not a JSON key.
_NOT_JSON = {"json": False}


class InputStatus(StrEnum):
    """What became of an input file (``inputs[*].status``)."""

    WRITTEN = "written"
    REJECTED = "rejected"


_TYPE_NAMES: dict[Any, str] = {str: "a string", int: "an integer", float: "a number"}
_TYPE_NAMES |= {dict: "an object", tuple: "a list"}


class _Place:
    """Where a JSON value is, for error messages: the file and the place inside it.

    Args:
        source: The file (None: named ``<json>``).
        where: The place, e.g. ``manifest shards[0]``.
    """

    def __init__(self, source: Path | None, where: str) -> None:
        self.source = source
        self.where = where

    def at(self, where: str) -> _Place:
        """The same file, another place."""
        return _Place(self.source, where)

    def error(self, problem: str) -> CacheError:
        """A :class:`CacheError` naming the file and the place."""
        return CacheError(f"{'<json>' if self.source is None else self.source}: {problem}")


def _is_record(hint: Any) -> bool:
    return isinstance(hint, type) and issubclass(hint, _Record)


def _convert(value: Any, hint: Any, place: _Place) -> Any:
    """``value`` checked against the annotation ``hint`` (a list becomes a tuple)."""
    if hint is Any:
        return value
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        (hint,) = [a for a in args if a is not type(None)]
        if value is None:
            raise place.error(f"{place.where} must be {_expected(hint)} or null, found None")
        return _convert(value, hint, place)
    if origin is tuple:
        if not isinstance(value, list):
            raise place.error(f"{place.where} must be a list, found {value!r}")
        return tuple(
            _convert(v, args[0], place.at(f"{place.where}[{i}]")) for i, v in enumerate(value)
        )
    if _is_record(hint):
        return hint.from_json(value, source=place.source, where=place.where)
    if isinstance(hint, type) and issubclass(hint, Enum):
        if value not in [m.value for m in hint]:
            allowed = [m.value for m in hint]
            raise place.error(f"{place.where} must be one of {allowed}, found {value!r}")
        return hint(value)
    plain = origin or hint
    accepted = (int, float) if plain is float else (plain,)
    if not isinstance(value, accepted) or isinstance(value, bool):
        raise place.error(f"{place.where} must be {_expected(hint)}, found {value!r}")
    return value


def _expected(hint: Any) -> str:
    plain = typing.get_origin(hint) or hint
    return _TYPE_NAMES.get(plain, getattr(plain, "__name__", str(plain)))


def _dump(value: Any) -> Any:
    """The JSON value of a field value (records, enums, tuples, dicts)."""
    if isinstance(value, _Record):
        return value.to_json()
    if isinstance(value, Enum):
        return value.value
    if isinstance(value, tuple):
        return [_dump(v) for v in value]
    if isinstance(value, dict):
        return dict(value)
    return value


@functools.cache
def _fields_of(cls: Any) -> tuple[tuple[str, Any, bool], ...]:
    hints = typing.get_type_hints(cls)
    return tuple(
        (f.name, hints[f.name], f.default is dataclasses.MISSING)
        for f in dataclasses.fields(cls)
        if f.metadata.get("json", True)
    )


def _json_fields(cls: type[_Record]) -> tuple[tuple[str, Any, bool], ...]:
    """``(key, annotation, required)`` of each JSON field of the record class ``cls``, in order.

    Computed once per class (the annotations resolved, the ``_NOT_JSON`` fields left out).
    """
    return _fields_of(typing.cast(Hashable, cls))


class _Record:
    """A frozen dataclass whose fields are the keys of a JSON object (see the module doc)."""

    #: The place named in errors when ``from_json`` is given none.
    WHERE: ClassVar[str] = "entry"

    def to_json(self) -> dict[str, Any]:
        """The JSON object (optional keys only when set)."""
        out: dict[str, Any] = {}
        for key, _hint, required in _json_fields(type(self)):
            value = getattr(self, key)
            if required or value is not None:
                out[key] = _dump(value)
        return out

    @classmethod
    def from_json(cls, d: Any, *, source: Path | None = None, where: str | None = None) -> Self:
        """Validate and read a JSON object.

        Args:
            d: The parsed JSON value.
            source: The file it was read from (named in errors).
            where: The place in the file (default :attr:`WHERE`).

        Raises:
            CacheError: Not an object, a missing or unknown key, or a value of the wrong type.
        """
        place = _Place(source, cls.WHERE if where is None else where)
        if not isinstance(d, dict):
            raise place.error(f"{place.where} must be a JSON object, found {type(d).__name__}")
        fields = _json_fields(cls)
        missing = [key for key, _hint, required in fields if required and key not in d]
        if missing:
            raise place.error(f"{place.where} lacks keys {missing}")
        unknown = cls._unknown_keys(d, {key for key, _hint, _required in fields}, place)
        values = {
            key: _convert(d[key], hint, place.at(f"{place.where}.{key}"))
            for key, hint, _required in fields
            if key in d
        }
        return cls(**values, **unknown)

    @classmethod
    def _unknown_keys(cls, d: dict[str, Any], known: set[str], place: _Place) -> dict[str, Any]:
        """Constructor arguments for the keys this record does not know (default: an error)."""
        unknown = sorted(set(d) - known)
        if unknown:
            raise place.error(f"{place.where} has unknown keys {unknown} (known: {sorted(known)})")
        return {}


@dataclass(frozen=True)
class KeyReason(_Record):
    """A named thing and why it was rejected or skipped (``{"key", "reason"}``).

    Used for an input's rejected scenarios (``key`` = ``<input key>#<scenario id>``) and the
    manifest's ``skipped`` entries (``key`` relative to the raw root).
    """

    key: str
    reason: str


@dataclass(frozen=True)
class SourceEntry(_Record):
    """An input file's size and sha256 (``sources[*]``), or why it could not be read.

    Attributes:
        key: The input's key (path relative to the raw root).
        bytes: Size in bytes; None when unreadable.
        sha256: Hex sha256 of the content; None when unreadable.
        error: Why the file could not be read (only then present).
    """

    WHERE: ClassVar[str] = "source"

    key: str
    bytes: int | None
    sha256: str | None
    error: str | None = None


@dataclass(frozen=True)
class InputEntry(_Record):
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

    WHERE: ClassVar[str] = "input"

    key: str
    split: str
    status: InputStatus
    samples: int
    reason: str | None
    rejected_scenarios: tuple[KeyReason, ...]
    split_policy: str | None = None


@dataclass(frozen=True)
class ShardEntry(_Record):
    """One shard file (``shards[*]``, and a sidecar's ``shard``).

    Attributes:
        name: File name relative to ``CACHE/shards``.
        format: ``mcap`` or ``parquet`` (a ``ShardFormat`` value).
        samples: Samples in the shard.
        bytes: File size in bytes.
        sha256: Hex sha256 of the file.
    """

    WHERE: ClassVar[str] = "shard"

    name: str
    format: str
    samples: int
    bytes: int
    sha256: str


@dataclass(frozen=True)
class Counts(_Record):
    """The manifest's ``counts`` (they add up: checked when the manifest is built).

    Attributes:
        inputs: Inputs listed.
        inputs_written, inputs_rejected: Inputs written / rejected as a whole.
        samples: Samples in the cache.
        scenarios_rejected: Scenarios rejected inside inputs (None: not recorded).
    """

    WHERE: ClassVar[str] = "counts"

    inputs: int
    inputs_written: int
    inputs_rejected: int
    samples: int
    scenarios_rejected: int | None = None


@dataclass(frozen=True)
class RecordedOptions(_Record):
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

    WHERE: ClassVar[str] = "options"

    dataset: str
    raw_root: str
    splits: tuple[str, ...]
    map_radius_m: float
    format: str
    limit: int | None
    adapter_options: dict[str, Any]
    items_per_unit: int | None
    sidecar_version: int
    recording_splits: dict[str, Any] | None = None

    def manifest_json(self) -> dict[str, Any]:
        """The options as the manifest records them (without ``sidecar_version``)."""
        return {k: v for k, v in self.to_json().items() if k != "sidecar_version"}


@dataclass(frozen=True)
class ManifestRecord(_Record):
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

    WHERE: ClassVar[str] = "manifest"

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
    extra: Mapping[str, Any] | None = field(default=None, metadata=_NOT_JSON)

    def to_json(self) -> dict[str, Any]:
        """The manifest as written (optional keys only when set, unknown keys as read)."""
        return {**super().to_json(), **(self.extra or {})}

    @classmethod
    def from_json(cls, d: Any, *, source: Path | None = None, where: str | None = None) -> Self:
        """Validate and read a manifest.

        Raises:
            CacheError: A missing key, a value of the wrong type, or a format version this
                gneva does not read (naming ``source`` and the key).
        """
        record = super().from_json(d, source=source, where=where)
        if record.format_version not in READABLE_FORMAT_VERSIONS:
            readable = ", ".join(str(v) for v in READABLE_FORMAT_VERSIONS)
            raise _Place(source, cls.WHERE).error(
                f"cache format version {record.format_version}, this gneva reads {readable}"
            )
        return record

    @classmethod
    def _unknown_keys(cls, d: dict[str, Any], known: set[str], place: _Place) -> dict[str, Any]:
        extra = {k: v for k, v in d.items() if k not in known}
        return {"extra": extra or None}


@dataclass(frozen=True)
class UnitSidecar(_Record):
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

    WHERE: ClassVar[str] = "sidecar"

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
