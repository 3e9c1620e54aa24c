"""The cache folder layout, the Parquet index (one row per sample) and the manifest reader.

::

    CACHE/index.parquet     one row per sample, columns INDEX_COLUMNS
    CACHE/manifest.json     format version, prep options, sources, inputs, shards, counts
    CACHE/shards/<name>     sample shards (.mcap or .parquet)
    CACHE/splits/<name>.parquet   named sample-id selections (column sample_id)

Files are written to ``<final name>.tmp-<pid>`` and renamed when complete; names matching
:data:`TMP_PATTERN` are never read as valid data.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import polars as pl

from gneva_data.errors import CacheError, os_error_naming
from gneva_data.sample import Sample

#: Cache format written. 2: the index has ``group_id`` (the independent unit of a sample:
#: a raw recording, a case, a sequence; hash-based held-out divisions group by it).
FORMAT_VERSION = 2
#: Cache formats read. A version 1 index (no ``group_id``) gets it derived on reading
#: (:func:`derive_group_ids`).
READABLE_FORMAT_VERSIONS = (1, 2)
TMP_PATTERN = re.compile(r"\.tmp-\d+$")

#: Index columns and their polars dtypes, in order.
INDEX_SCHEMA: dict[str, Any] = {
    "sample_id": pl.String,
    "dataset": pl.String,
    "split": pl.String,
    "location": pl.String,
    "scenario_label": pl.String,
    "scenario_id": pl.String,
    "target_track_id": pl.String,
    "shard": pl.String,
    "position": pl.Int64,
    "num_agents": pl.Int32,
    "num_polylines": pl.Int32,
    "num_map_points": pl.Int32,
    "history_steps": pl.Int32,
    "future_steps": pl.Int32,
    "has_future": pl.Boolean,
    "origin_x": pl.Float64,
    "origin_y": pl.Float64,
    "heading_rad": pl.Float64,
    "map_radius_m": pl.Float64,
    "payload_bytes": pl.Int64,
    "group_id": pl.String,
}
INDEX_COLUMNS: tuple[str, ...] = tuple(INDEX_SCHEMA)

MANIFEST_KEYS = ("format_version", "dataset", "options", "sources", "inputs", "shards", "counts")
MANIFEST_SHARD_KEYS = ("name", "format", "samples", "bytes", "sha256")
MANIFEST_COUNT_KEYS = ("inputs", "inputs_written", "inputs_rejected", "samples")


def is_tmp_path(path: str | Path) -> bool:
    """True for temporary (incomplete) files, ``*.tmp-<pid>``."""
    return TMP_PATTERN.search(Path(path).name) is not None


@dataclass(frozen=True)
class CacheLayout:
    """Paths inside one cache folder."""

    root: Path

    def __post_init__(self) -> None:
        object.__setattr__(self, "root", Path(self.root))

    @property
    def index_path(self) -> Path:
        """``CACHE/index.parquet``."""
        return self.root / "index.parquet"

    @property
    def manifest_path(self) -> Path:
        """``CACHE/manifest.json``."""
        return self.root / "manifest.json"

    @property
    def shards_dir(self) -> Path:
        """``CACHE/shards``."""
        return self.root / "shards"

    @property
    def splits_dir(self) -> Path:
        """``CACHE/splits``."""
        return self.root / "splits"

    def shard_path(self, name: str) -> Path:
        """Path of shard ``name`` (a file name relative to :attr:`shards_dir`)."""
        return self.shards_dir / name

    def split_path(self, name: str) -> Path:
        """Path of the named split, ``CACHE/splits/<name>.parquet``."""
        return self.splits_dir / f"{name}.parquet"

    @staticmethod
    def tmp_path_for(final: Path) -> Path:
        """Temporary sibling of ``final`` for this process (``name.tmp-<pid>``)."""
        final = Path(final)
        return final.with_name(f"{final.name}.tmp-{os.getpid()}")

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
    label = sample.scenario_label
    return {
        "sample_id": sample.sample_id,
        "dataset": sample.dataset,
        "split": sample.split,
        "location": sample.location,
        "scenario_label": str(getattr(label, "value", label)),
        "scenario_id": sample.scenario_id,
        "target_track_id": sample.target_track_id,
        "shard": str(shard),
        "position": int(position),
        "num_agents": sample.num_agents,
        "num_polylines": sample.num_polylines,
        "num_map_points": int(sample.map_points.shape[0]),
        "history_steps": sample.history_steps,
        "future_steps": sample.future_steps,
        "has_future": sample.has_future,
        "origin_x": float(sample.origin_xy[0]),
        "origin_y": float(sample.origin_xy[1]),
        "heading_rad": float(sample.heading_rad),
        "map_radius_m": float(sample.map_radius_m),
        "payload_bytes": int(payload_bytes),
        "group_id": scenario_group_id(sample) if group_id is None else str(group_id),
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
    tmp = CacheLayout.tmp_path_for(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        df.write_parquet(tmp, compression="zstd")
        os.replace(tmp, path)
    except BaseException as exc:  # e.g. a full disk: no half-written index is left behind
        with contextlib.suppress(OSError):
            tmp.unlink()
        named = os_error_naming(exc, path)
        if named is exc:
            raise
        raise named from exc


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


def read_parquet_safely(path: str | Path, columns: list[str] | None = None) -> pl.DataFrame:
    """A Parquet file as a polars frame, read with pyarrow (safe on damaged files).

    polars can panic (a ``BaseException``) or abort the process on a damaged file; pyarrow
    raises ordinary errors, which become a :class:`CacheError` naming the file. A file
    written by :func:`write_parquet_sealed` must also match its content checksum.

    Raises:
        CacheError: unreadable, damaged, or lacking ``columns``.
    """
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(path, page_checksum_verification=True)
        meta = table.schema.metadata or {}
        df = pl.from_arrow(table.replace_schema_metadata(None))
    except (KeyboardInterrupt, SystemExit):
        raise
    except BaseException as e:  # pyarrow / polars raise many unrelated types (and panics)
        raise CacheError(f"{path}: unreadable Parquet file (damaged?): {e}") from e
    if not isinstance(df, pl.DataFrame):
        raise CacheError(f"{path}: unreadable Parquet file (not a table)")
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
    import pyarrow.parquet as pq

    try:
        # pyarrow, not polars: on a damaged file polars can panic (a BaseException) or abort
        # the process on an absurd allocation; pyarrow raises an ordinary error
        df = pl.from_arrow(pq.read_table(path))
    except (KeyboardInterrupt, SystemExit):
        raise
    except BaseException as e:  # pyarrow / polars raise many unrelated types (and panics)
        raise CacheError(f"{path}: unreadable index (damaged file?): {e}") from e
    if not isinstance(df, pl.DataFrame):
        raise CacheError(f"{path}: unreadable index (not a table)")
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


def read_manifest(root: str | Path) -> dict[str, Any]:
    """The manifest of the cache at ``root``, with its required keys checked.

    Raises:
        CacheError: Missing / invalid JSON / missing keys / unsupported format version.
    """
    path = CacheLayout(Path(root)).manifest_path
    if not path.is_file():
        raise CacheError(f"{path}: cache manifest not found")
    try:
        m = json.loads(path.read_text())
    except (ValueError, OSError) as e:
        raise CacheError(f"{path}: invalid manifest JSON: {e}") from e
    if not isinstance(m, dict):
        raise CacheError(f"{path}: manifest must be a JSON object, found {type(m).__name__}")
    missing = [k for k in MANIFEST_KEYS if k not in m]
    if missing:
        raise CacheError(f"{path}: manifest lacks keys {missing}")
    if m["format_version"] not in READABLE_FORMAT_VERSIONS:
        readable = ", ".join(str(v) for v in READABLE_FORMAT_VERSIONS)
        raise CacheError(
            f"{path}: cache format version {m['format_version']}, this gneva reads {readable}"
        )
    if not isinstance(m["shards"], list) or not isinstance(m["counts"], dict):
        raise CacheError(f"{path}: manifest 'shards' must be a list and 'counts' an object")
    for i, s in enumerate(m["shards"]):
        lack = [k for k in MANIFEST_SHARD_KEYS if not isinstance(s, dict) or k not in s]
        if lack:
            raise CacheError(f"{path}: manifest shards[{i}] lacks keys {lack}")
        for key, typ in _MANIFEST_SHARD_TYPES.items():
            if not isinstance(s[key], typ) or isinstance(s[key], bool):
                raise CacheError(
                    f"{path}: manifest shards[{i}].{key} must be {typ.__name__}, found {s[key]!r}"
                )
    lack = [k for k in MANIFEST_COUNT_KEYS if k not in m["counts"]]
    if lack:
        raise CacheError(f"{path}: manifest 'counts' lacks keys {lack}")
    for key in MANIFEST_COUNT_KEYS:
        value = m["counts"][key]
        if not isinstance(value, int) or isinstance(value, bool):
            raise CacheError(f"{path}: manifest counts.{key} must be an integer, found {value!r}")
    for key, typ in (("sources", list), ("inputs", list), ("options", dict), ("dataset", str)):
        if not isinstance(m[key], typ):
            raise CacheError(
                f"{path}: manifest {key!r} must be a {typ.__name__}, found {type(m[key]).__name__}"
            )
    return m


_MANIFEST_SHARD_TYPES: dict[str, type] = {
    "name": str,
    "format": str,
    "samples": int,
    "bytes": int,
    "sha256": str,
}


def file_sha256(path: Path, block_bytes: int = 1 << 20) -> str:
    """Hex sha256 of a file, read in blocks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(block_bytes):
            h.update(block)
    return h.hexdigest()
