"""``gneva check``: verify a cache folder against its manifest and index."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from gneva_data.cache.layout import (
    INDEX_COLUMNS,
    CacheLayout,
    file_sha256,
    is_tmp_path,
    read_index,
    read_manifest,
    read_parquet_safely,
    sample_columns,
)
from gneva_data.cache.manifest import PREP_STATE_DIR, checksummed_files, manifest_content_sha256
from gneva_data.cache.records import (
    FILES_KEY,
    MANIFEST_SHA256_KEY,
    SIDECAR_SHA256_KEY,
    ManifestRecord,
    ShardEntry,
    UnitSidecar,
)
from gneva_data.cache.rerun import seals_required, sidecar_seal_problem
from gneva_data.cache.shards import ShardFormat, ShardReader
from gneva_data.errors import CacheError, SampleError
from gneva_data.progress import Reporter, as_reporter
from gneva_data.sample import Sample

#: At most this many problems are listed; the rest are counted.
MAX_PROBLEMS = 1000


@dataclass
class CheckReport:
    """Result of :func:`check_cache`.

    Attributes:
        ok: True when no problem (errors) was found; warnings do not count.
        problems: Errors, each naming the shard and / or sample.
        warnings: Non-fatal findings (stray temporary files, shards not in the manifest).
        shards_checked: Shards listed in the manifest that were examined.
        samples_checked: Samples decoded (deep mode) or index rows checked.
        index_rows: Rows in the index.
        problems_omitted: Problems beyond :data:`MAX_PROBLEMS`, not listed.
    """

    ok: bool = True
    problems: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    shards_checked: int = 0
    samples_checked: int = 0
    index_rows: int = 0
    problems_omitted: int = 0

    def problem(self, text: str) -> None:
        """Record a problem: the report is no longer ok; past :data:`MAX_PROBLEMS` only counted."""
        self.ok = False
        if len(self.problems) < MAX_PROBLEMS:
            self.problems.append(text)
        else:
            self.problems_omitted += 1

    def summary(self) -> str:
        """One line: OK or the problem count, then shards, index rows, samples and warnings."""
        head = "OK" if self.ok else f"{len(self.problems) + self.problems_omitted} problem(s)"
        return (
            f"{head}: {self.shards_checked} shards, {self.index_rows} index rows, "
            f"{self.samples_checked} samples checked, {len(self.warnings)} warning(s)"
        )


def check_cache(root: Path, *, deep: bool = True, progress: bool | Reporter = False) -> CheckReport:
    """Check a cache: shard files against the manifest, index rows against shards.

    The manifest's own checksum and the checksums it records of the index and of the prep
    state (``prep_units/*.json``) are verified in both modes, so any change to any cache
    file is a problem (shards: size in quick mode, sha256 in deep mode).

    Args:
        root: The cache folder.
        deep: Also decode every sample, validate it and compare every index column that the
            sample records (id, split, label, target, sizes, steps, pose, radius, payload
            size) with the decoded sample.
        progress: Progress over shards (:func:`gneva_data.progress.as_reporter`).

    Returns:
        A :class:`CheckReport`; never raises for problems inside the cache.
    """
    layout = CacheLayout(Path(root))
    report = CheckReport()
    for tmp in layout.stray_tmp_files():
        report.warnings.append(f"stray temporary file {tmp} (interrupted prep; ignored)")
    try:
        manifest = read_manifest(layout.root)
    except CacheError as e:
        report.problem(str(e))
        manifest = None
    if manifest is not None:
        _check_manifest_checksums(layout, manifest, report)
    _check_sidecars(layout, report)
    try:
        index = read_index(layout.root, verify=False)  # the checksum is reported above
    except CacheError as e:
        report.problem(str(e))
        return report
    report.index_rows = index.height
    nulls = {c: n for c, n in zip(index.columns, index.null_count().row(0)) if n}
    for col, n in nulls.items():
        if col in INDEX_COLUMNS:
            report.problem(f"index column {col!r}: {n} null value(s)")
    if nulls:
        index = index.drop_nulls([c for c in ("sample_id", "shard", "position") if c in nulls])

    dup = index.group_by("sample_id").len().filter(pl.col("len") > 1)
    for sid, n in dup.sort("sample_id").iter_rows():
        report.problem(f"sample {sid}: appears {n} times in the index")
    dup_pos = index.group_by("shard", "position").len().filter(pl.col("len") > 1)
    for shard, pos, n in dup_pos.sort("shard", "position").iter_rows():
        report.problem(f"shard {shard}: position {pos} is referenced by {n} index rows")

    listed: dict[str, ShardEntry] = {}
    if manifest is not None:
        listed = {s.name: s for s in manifest.shards}
        n_manifest = manifest.counts.samples
        if n_manifest != index.height:
            report.problem(
                f"index has {index.height} rows but the manifest counts {n_manifest} samples"
            )
        n_shards = sum(s.samples for s in manifest.shards)
        if n_shards != index.height:
            report.problem(
                f"index has {index.height} rows but the manifest's shards hold {n_shards} samples"
            )
    if layout.shards_dir.is_dir():
        for p in sorted(layout.shards_dir.iterdir()):
            if p.is_file() and not is_tmp_path(p) and manifest is not None and p.name not in listed:
                report.warnings.append(f"shard {p.name} is not listed in the manifest")

    by_shard = {str(k[0]): g for k, g in index.group_by("shard")}
    names = sorted(set(listed) | set(by_shard))
    for name in as_reporter(progress).iterate(names, len(names), "check", "shard"):
        try:
            _check_shard(layout, name, listed.get(name), by_shard.get(name), deep, report)
        except OSError as e:  # e.g. a name the file system refuses, a permission
            report.problem(f"shard {name}: cannot be read: {e}")
    _check_splits(layout, index, report)
    return report


def _check_splits(layout: CacheLayout, index: pl.DataFrame, report: CheckReport) -> None:
    """Every split file reads (its content checksum included) and names indexed samples."""
    if not layout.splits_dir.is_dir():
        return
    known = set(index["sample_id"].to_list())
    for path in sorted(layout.splits_dir.glob("*.parquet")):
        try:
            ids = read_parquet_safely(path, columns=["sample_id"])["sample_id"].to_list()
        except CacheError as e:
            report.problem(str(e))
            continue
        unknown = [i for i in ids if i not in known]
        if unknown:
            report.problem(
                f"{path}: {len(unknown)} sample id(s) not in the index, e.g. {unknown[0]!r}"
            )


def _check_sidecars(layout: CacheLayout, report: CheckReport) -> None:
    """Every unit sidecar's own checksum (``sidecar_sha256``) matches its content.

    The manifest's ``files`` only say what the sidecars were at the last merge; their own
    checksums also catch a sidecar that was edited before a merge that recorded it.
    """
    folder = layout.root / PREP_STATE_DIR
    if not folder.is_dir():
        return
    required = seals_required(layout.root)
    for path in sorted(folder.glob("u*.json")):
        if is_tmp_path(path):
            continue
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as e:
            report.problem(f"{path}: unit sidecar is not readable JSON: {e}")
            continue
        if not isinstance(data, dict):
            report.problem(f"{path}: unit sidecar is not a JSON object")
            continue
        try:
            sealed = UnitSidecar.from_json(data, source=path).to_json()
        except CacheError as e:
            report.problem(str(e))
            continue
        problem = sidecar_seal_problem(sealed, required=required)
        if problem is not None:
            report.problem(f"{path}: unit sidecar {problem}")
        elif sealed.get(SIDECAR_SHA256_KEY) is None:
            report.warnings.append(
                f"{path}: unit sidecar without its own checksum (written by an older gneva)"
            )


def _check_manifest_checksums(
    layout: CacheLayout, manifest: ManifestRecord, report: CheckReport
) -> None:
    """The manifest's own checksum and those of the index and the prep state files."""
    recorded = manifest.manifest_sha256
    files = manifest.files
    if (recorded is None) != (files is None):  # gneva writes both or (before) neither
        report.problem(
            f"{layout.manifest_path}: has {FILES_KEY if files is not None else MANIFEST_SHA256_KEY}"
            f" but not {MANIFEST_SHA256_KEY if files is not None else FILES_KEY} "
            "(the manifest was modified or damaged)"
        )
    elif recorded is None:
        report.warnings.append(
            f"{layout.manifest_path}: no checksums of the manifest, the index and the prep "
            "state (written by an older gneva): changes to them are not detected; re-run the "
            "same `gneva prep` command to add them"
        )
    if recorded is not None and recorded != manifest_content_sha256(manifest):
        report.problem(
            f"{layout.manifest_path}: content does not match its manifest_sha256 "
            "(the manifest was modified or damaged)"
        )
    if files is None:
        return
    if not isinstance(files, dict):
        report.problem(f"{layout.manifest_path}: 'files' must be an object")
        return
    for rel, entry in sorted(files.items()):
        path = layout.root / str(rel)
        if not isinstance(entry, dict) or not {"bytes", "sha256"} <= set(entry):
            report.problem(f"{layout.manifest_path}: files[{rel!r}] lacks bytes / sha256")
            continue
        if not path.is_file():
            report.problem(f"{path}: file missing (the manifest records it)")
            continue
        size = path.stat().st_size
        if size != entry["bytes"]:
            report.problem(f"{path}: {size} bytes, manifest says {entry['bytes']} (modified)")
        elif file_sha256(path) != entry["sha256"]:
            report.problem(f"{path}: sha256 does not match the manifest (file modified)")
    for rel in checksummed_files(layout.root):
        if rel not in files:
            report.warnings.append(
                f"{layout.root / rel}: not recorded in the manifest (written after the last merge?)"
            )


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, float) or isinstance(b, float):
        try:
            fa, fb = float(a), float(b)
        except (TypeError, ValueError):
            return False
        return fa == fb or (fa != fa and fb != fb)
    return bool(a == b)


def _compare_row(
    name: str, pos: int, row: dict[str, Any], sample: Sample, nbytes: int, report: CheckReport
) -> None:
    """Every index column the sample records must equal the decoded sample's value."""
    for col, value in sample_columns(sample, nbytes).items():
        if col in row and not _same(row[col], value):
            report.problem(
                f"shard {name}, position {pos}: index column {col!r} of {row.get('sample_id')} "
                f"is {row[col]!r}, the sample says {value!r}"
            )


def _check_shard(
    layout: CacheLayout,
    name: str,
    entry: ShardEntry | None,
    rows: pl.DataFrame | None,
    deep: bool,
    report: CheckReport,
) -> None:
    path = layout.shard_path(name)
    n_rows = 0 if rows is None else rows.height
    if entry is None and layout.manifest_path.is_file():
        report.problem(f"shard {name}: referenced by {n_rows} index rows but not in the manifest")
    if not path.is_file():
        report.problem(f"shard {name}: file missing ({path}), {n_rows} index rows point to it")
        return
    report.shards_checked += 1
    if entry is not None:
        size = path.stat().st_size
        if size != entry.bytes:
            report.problem(f"shard {name}: {size} bytes, manifest says {entry.bytes}")
        elif file_sha256(path) != entry.sha256:
            report.problem(f"shard {name}: sha256 does not match the manifest (file modified)")
    try:
        fmt = ShardFormat(entry.format) if entry is not None else None
        reader = ShardReader(path, fmt)
    except (CacheError, ValueError) as e:
        report.problem(str(e))
        return
    with reader:
        length = len(reader)
        if entry is not None and length != entry.samples:
            report.problem(f"shard {name}: holds {length} samples, manifest says {entry.samples}")
        if rows is None:
            if length:
                report.problem(f"shard {name}: {length} samples but no index rows point to it")
            return
        positions = rows["position"].to_numpy()
        ids = rows["sample_id"].to_numpy()
        bad = (positions < 0) | (positions >= length)
        for sid, pos in zip(ids[bad], positions[bad]):
            report.problem(
                f"shard {name}, sample {sid}: position {pos} outside the shard (length {length})"
            )
        if n_rows != length:
            report.problem(f"shard {name}: {length} samples but {n_rows} index rows point to it")
        if not deep:
            report.samples_checked += int((~bad).sum())
            return
        expected = np.full(length, None, dtype=object)
        expected[positions[~bad]] = ids[~bad]
        row_at: dict[int, dict[str, Any]] = {
            int(r["position"]): r for r in rows.iter_rows(named=True) if 0 <= r["position"] < length
        }
        for pos in range(length):
            sid = expected[pos]
            try:
                sample = reader.read(pos, sid)
                sample.validate()
                nbytes = len(reader.read_payload(pos))
            except (CacheError, SampleError) as e:
                report.problem(str(e) if sid is None or str(sid) in str(e) else f"{sid}: {e}")
            else:
                row = row_at.get(pos)
                if row is not None:
                    _compare_row(name, pos, row, sample, nbytes, report)
            report.samples_checked += 1
