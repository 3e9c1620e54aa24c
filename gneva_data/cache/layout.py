"""The cache folder layout, the Parquet index (one row per sample) and the manifest reader.

::

    CACHE/index.parquet     one row per sample, columns INDEX_COLUMNS
    CACHE/manifest.json     format version, prep options, sources, inputs, shards, counts
    CACHE/shards/<name>     sample shards (.mcap or .parquet)
    CACHE/splits/<name>.parquet   named sample-id selections (column sample_id)

Files are written to ``<final name>.tmp-<pid>`` and renamed when complete
(:mod:`gneva_data._io`); names matching :data:`TMP_PATTERN` are never read as valid data.
"""

from __future__ import annotations

import hashlib
import json
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, overload

import polars as pl

from gneva_data._io import TMP_PATTERN as TMP_PATTERN
from gneva_data._io import atomic_path, is_tmp_path, tmp_path_for
from gneva_data._io import sha256_file as file_sha256
from gneva_data.cache.records import ManifestRecord
from gneva_data.errors import CacheError
from gneva_data.sample import Sample


@dataclass(frozen=True)
class IndexColumn:
    """One column of ``index.parquet`` (docs/cache_format.md, "index.parquet").

    Attributes:
        name: Column name.
        dtype: Its polars dtype.
        from_sample: The value from the sample alone (what ``gneva check`` compares with the
            decoded sample); None for the columns that say where and how the sample is stored
            (``shard``, ``position``, ``payload_bytes``, ``group_id``: :func:`index_row`'s
            arguments).
        doc: What the column holds (units, frames).
    """

    name: str
    dtype: Any
    from_sample: Callable[[Sample], Any] | None
    doc: str


def _label_value(sample: Sample) -> str:
    label = sample.scenario_label
    return str(getattr(label, "value", label))


#: The index columns, in order: the one table the schema, :func:`index_row` and the deep
#: check's comparison with the decoded sample derive from.
INDEX_TABLE: tuple[IndexColumn, ...] = (
    IndexColumn("sample_id", pl.String, lambda s: s.sample_id, "unique sample id"),
    IndexColumn("dataset", pl.String, lambda s: s.dataset, "canonical dataset name"),
    IndexColumn("split", pl.String, lambda s: s.split, "train / val / test"),
    IndexColumn("location", pl.String, lambda s: s.location, "INTERACTION location or city"),
    IndexColumn("scenario_label", pl.String, _label_value, "a ScenarioLabel value"),
    IndexColumn("scenario_id", pl.String, lambda s: s.scenario_id, "case / sequence id"),
    IndexColumn("target_track_id", pl.String, lambda s: s.target_track_id, "agent row 0"),
    IndexColumn("shard", pl.String, None, "shard file name, relative to shards/"),
    IndexColumn("position", pl.Int64, None, "position in the shard (0-based)"),
    IndexColumn("num_agents", pl.Int32, lambda s: s.num_agents, "A"),
    IndexColumn("num_polylines", pl.Int32, lambda s: s.num_polylines, "P"),
    IndexColumn("num_map_points", pl.Int32, lambda s: int(s.map_points.shape[0]), "Npts"),
    IndexColumn("history_steps", pl.Int32, lambda s: s.history_steps, "H"),
    IndexColumn("future_steps", pl.Int32, lambda s: s.future_steps, "T (0 on test samples)"),
    IndexColumn("has_future", pl.Boolean, lambda s: s.has_future, "ground truth present"),
    IndexColumn("origin_x", pl.Float64, lambda s: float(s.origin_xy[0]), "world x, m"),
    IndexColumn("origin_y", pl.Float64, lambda s: float(s.origin_xy[1]), "world y, m"),
    IndexColumn("heading_rad", pl.Float64, lambda s: float(s.heading_rad), "target yaw, rad"),
    IndexColumn("map_radius_m", pl.Float64, lambda s: float(s.map_radius_m), "crop radius, m"),
    IndexColumn("payload_bytes", pl.Int64, None, "encoded size (uncompressed), bytes"),
    IndexColumn("group_id", pl.String, None, "the sample's independent unit"),
)
#: Index columns and their polars dtypes, in order.
INDEX_SCHEMA: dict[str, Any] = {c.name: c.dtype for c in INDEX_TABLE}
INDEX_COLUMNS: tuple[str, ...] = tuple(INDEX_SCHEMA)


def sample_columns(sample: Sample, payload_bytes: int) -> dict[str, Any]:
    """The index columns the sample itself records (and its encoded size), in index order.

    What ``gneva check --deep`` compares each index row with (the decoded sample and the
    length of its payload).
    """
    return {
        c.name: int(payload_bytes) if c.from_sample is None else c.from_sample(sample)
        for c in INDEX_TABLE
        if c.from_sample is not None or c.name == "payload_bytes"
    }


class _Entry:
    """A fixed entry of the cache folder: read on a :class:`CacheLayout`, ``CACHE/<name>``.

    Args:
        name: The file or folder name inside the cache folder.
    """

    def __init__(self, name: str) -> None:
        self.name = name

    @overload
    def __get__(self, layout: None, owner: type) -> _Entry: ...

    @overload
    def __get__(self, layout: CacheLayout, owner: type) -> Path: ...

    def __get__(self, layout: CacheLayout | None, owner: type) -> Path | _Entry:
        return self if layout is None else layout.root / self.name


@dataclass(frozen=True)
class CacheLayout:
    """Paths inside one cache folder (docs/cache_format.md)."""

    root: Path

    #: ``CACHE/index.parquet``.
    index_path = _Entry("index.parquet")
    #: ``CACHE/manifest.json``.
    manifest_path = _Entry("manifest.json")
    #: ``CACHE/shards``.
    shards_dir = _Entry("shards")
    #: ``CACHE/splits``.
    splits_dir = _Entry("splits")

    def __post_init__(self) -> None:
        object.__setattr__(self, "root", Path(self.root))

    def shard_path(self, name: str) -> Path:
        """Path of shard ``name`` (a file name relative to :attr:`shards_dir`)."""
        return self.shards_dir / name

    def split_path(self, name: str) -> Path:
        """Path of the named split, ``CACHE/splits/<name>.parquet``."""
        return self.splits_dir / f"{name}.parquet"

    @staticmethod
    def tmp_path_for(final: Path) -> Path:
        """Temporary sibling of ``final`` for this process (``name.tmp-<pid>``)."""
        return tmp_path_for(final)

    def stray_tmp_files(self) -> list[Path]:
        """Leftover temporary files anywhere in the cache (from an interrupted prep)."""
        if not self.root.is_dir():
            return []
        return sorted(p for p in self.root.rglob("*") if p.is_file() and is_tmp_path(p))


#: Scenario ids of cases cut from INTERACTION raw recordings: ``NNN-<case>`` (recording NNN).
_RECORDING_SCENARIO_ID = re.compile(r"^(\d+)-\d+$")


def scenario_group_id(sample: Sample) -> str:
    """The group of a sample whose scenario is its own independent unit (a case, a sequence)."""
    return f"{sample.dataset}/{sample.split}/{sample.location}/{sample.scenario_id}"


def derive_group_ids(index: pl.DataFrame) -> pl.Series:
    """``group_id`` of a version 1 index (which lacks the column).

    Version 1 caches were written by adapters whose only multi-scenario unit is the
    INTERACTION raw recording, with scenario ids ``NNN-<case>`` for ``vehicle_tracks_NNN``:
    those rows get ``interaction/{split}/{location}/vehicle_tracks_NNN`` (what version 2
    writes); every other row is its own scenario, ``{dataset}/{split}/{location}/{scenario_id}``.
    """
    rec = pl.col("scenario_id").str.extract(_RECORDING_SCENARIO_ID.pattern, 1)
    base = pl.concat_str([pl.col("dataset"), pl.col("split"), pl.col("location")], separator="/")
    expr = (
        pl.when((pl.col("dataset") == "interaction") & rec.is_not_null())
        .then(pl.concat_str([base, pl.lit("/vehicle_tracks_"), rec]))
        .otherwise(pl.concat_str([base, pl.col("scenario_id")], separator="/"))
    )
    return index.select(expr.alias("group_id")).to_series()


def index_row(
    sample: Sample,
    shard: str,
    position: int,
    *,
    payload_bytes: int | None = None,
    group_id: str | None = None,
) -> dict[str, Any]:
    """The index row of ``sample`` stored at ``position`` in shard ``shard``.

    Args:
        sample: The sample.
        shard: Shard file name relative to ``shards_dir``.
        position: Position of the sample in the shard.
        payload_bytes: Encoded size (``ShardWriter.last_payload_bytes``); encoded here if None.
        group_id: The sample's independent unit (``InputItem.group_id``); default
            :func:`scenario_group_id` (the scenario is its own unit).
    """
    if payload_bytes is None:
        from gneva_data.cache.codec import encode_sample

        payload_bytes = len(encode_sample(sample))
    stored = {
        "shard": str(shard),
        "position": int(position),
        "payload_bytes": int(payload_bytes),
        "group_id": scenario_group_id(sample) if group_id is None else str(group_id),
    }
    return {
        c.name: stored[c.name] if c.from_sample is None else c.from_sample(sample)
        for c in INDEX_TABLE
    }


def write_index(rows: list[dict[str, Any]] | pl.DataFrame, path: Path) -> None:
    """Write the index (atomically: temporary file, then rename)."""
    path = Path(path)
    if isinstance(rows, pl.DataFrame):
        missing = [c for c in INDEX_COLUMNS if c not in rows.columns]
        if missing:
            raise CacheError(f"{path}: index rows lack columns {missing}")
        df = rows.select([pl.col(c).cast(t) for c, t in INDEX_SCHEMA.items()])
    else:
        missing = sorted({c for r in rows[:1] for c in INDEX_COLUMNS if c not in r})
        if missing:
            raise CacheError(f"{path}: index rows lack columns {missing}")
        df = pl.from_dicts(rows, schema=INDEX_SCHEMA) if rows else pl.DataFrame(schema=INDEX_SCHEMA)
    with atomic_path(path) as tmp:  # e.g. a full disk: no half-written index is left behind
        df.write_parquet(tmp, compression="zstd")


#: Parquet key-value metadata key of a sealed file's content checksum.
CONTENT_SHA256_KEY = b"gneva.content_sha256"


def frame_content_sha256(df: pl.DataFrame) -> str:
    """sha256 of a frame's content (column names, then the rows as CSV)."""
    return hashlib.sha256(df.write_csv().encode("utf-8")).hexdigest()


def write_parquet_sealed(df: pl.DataFrame, path: Path) -> None:
    """Write ``df`` to ``path`` with page checksums and its content's sha256.

    The sha256 goes into the file's key-value metadata; :func:`read_parquet_safely` verifies
    it. The file is written directly (callers write a temporary name and rename it).
    """
    import pyarrow.parquet as pq

    table = df.to_arrow()
    meta = dict(table.schema.metadata or {})
    meta[CONTENT_SHA256_KEY] = frame_content_sha256(df).encode()
    pq.write_table(
        table.replace_schema_metadata(meta), path, compression="zstd", write_page_checksum=True
    )


def _read_with_pyarrow(
    path: str | Path, what: str, **read_options: Any
) -> tuple[pl.DataFrame, dict[bytes, bytes]]:
    """A Parquet file as a polars frame, and its key-value metadata, read with pyarrow.

    pyarrow, not polars: on a damaged file polars can panic (a ``BaseException``) or abort the
    process on an absurd allocation; pyarrow raises ordinary errors. The table is validated in
    full before polars sees it: pyarrow does not check the UTF-8 of string pages while it
    reads, and polars panics later (``PyObject pointer is null``) on a string that is not.

    Raises:
        CacheError: Unreadable (naming the file and ``what`` it is).
    """
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(path, **read_options)
        table.validate(full=True)  # UTF-8 of strings, offsets, lengths
        meta = dict(table.schema.metadata or {})
        df = pl.from_arrow(table.replace_schema_metadata(None))
    except (KeyboardInterrupt, SystemExit):
        raise
    except BaseException as e:  # pyarrow / polars raise many unrelated types (and panics)
        raise CacheError(f"{path}: unreadable {what} (damaged file?): {e}") from e
    if not isinstance(df, pl.DataFrame):
        raise CacheError(f"{path}: unreadable {what} (not a table)")
    return df, meta


def read_parquet_safely(path: str | Path, columns: list[str] | None = None) -> pl.DataFrame:
    """A Parquet file as a polars frame, read with pyarrow (safe on damaged files).

    polars can panic (a ``BaseException``) or abort the process on a damaged file; pyarrow
    raises ordinary errors, which become a :class:`CacheError` naming the file. A file
    written by :func:`write_parquet_sealed` must also match its content checksum.

    Raises:
        CacheError: unreadable, damaged, or lacking ``columns``.
    """
    df, meta = _read_with_pyarrow(path, "Parquet file", page_checksum_verification=True)
    want = meta.get(CONTENT_SHA256_KEY)
    if want is not None and want.decode("ascii", "replace") != frame_content_sha256(df):
        raise CacheError(f"{path}: content does not match its checksum (modified or damaged)")
    if columns is not None:
        missing = [c for c in columns if c not in df.columns]
        if missing:
            raise CacheError(f"{path}: no column(s) {missing} (found {df.columns})")
        df = df.select(columns)
    return df


def verify_index_checksum(root: str | Path) -> None:
    """Compare ``index.parquet`` with the size and sha256 its manifest records.

    Does nothing when the manifest is absent, unreadable or records no checksum (caches of
    older gneva versions); ``gneva check`` reports those cases.

    Raises:
        CacheError: The index differs from what the manifest records (modified or damaged).
    """
    layout = CacheLayout(Path(root))
    try:
        manifest = json.loads(layout.manifest_path.read_text(encoding="utf-8"))
        entry = manifest["files"]["index.parquet"]
        want_bytes, want_sha = int(entry["bytes"]), str(entry["sha256"])
    except (OSError, ValueError, KeyError, TypeError):
        return
    path = layout.index_path
    size = path.stat().st_size
    if size != want_bytes or file_sha256(path) != want_sha:
        raise CacheError(
            f"{path}: the index does not match the checksum in {layout.manifest_path} "
            f"({size} bytes, manifest says {want_bytes}; modified or damaged); "
            "re-run the same `gneva prep` command to rebuild it"
        )


def read_index(root: str | Path, *, verify: bool = True) -> pl.DataFrame:
    """The index of the cache at ``root``.

    Args:
        root: The cache folder.
        verify: First compare the file with the checksum its manifest records
            (:func:`verify_index_checksum`); ``gneva check`` reads without it and reports.

    Raises:
        CacheError: Index missing, unreadable, damaged or lacking columns (naming the path).
    """
    path = CacheLayout(Path(root)).index_path
    if not path.is_file():
        raise CacheError(f"{path}: cache index not found (is {root} a gneva cache? run gneva prep)")
    if verify:
        verify_index_checksum(root)
    df, _meta = _read_with_pyarrow(path, "index")
    if "group_id" not in df.columns and all(
        c in df.columns for c in ("dataset", "split", "location", "scenario_id")
    ):
        df = df.with_columns(derive_group_ids(df))  # a version 1 index
    missing = [c for c in INDEX_COLUMNS if c not in df.columns]
    if missing:
        raise CacheError(f"{path}: index lacks columns {missing} (found {df.columns})")
    wrong = [
        f"{c} ({df.schema[c]}, expected {t})"
        for c, t in INDEX_SCHEMA.items()
        if df.schema[c] != t and not (t == pl.String and df.schema[c] == pl.Utf8)
    ]
    if wrong:
        raise CacheError(f"{path}: index columns of the wrong type: {', '.join(wrong)}")
    return df


def read_manifest(root: str | Path) -> ManifestRecord:
    """The manifest of the cache at ``root``, validated (the one manifest reader).

    Raises:
        CacheError: Missing, invalid JSON, a missing key or a value of the wrong type (naming
            the key), or a format version not in ``READABLE_FORMAT_VERSIONS``.
    """
    path = CacheLayout(Path(root)).manifest_path
    if not path.is_file():
        raise CacheError(f"{path}: cache manifest not found")
    try:
        m = json.loads(path.read_text(encoding="utf-8"))
    except (ValueError, OSError) as e:
        raise CacheError(f"{path}: invalid manifest JSON: {e}") from e
    return ManifestRecord.from_json(m, source=path)
