"""``gneva check``: verify a cache folder against its manifest and index."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from gneva_data.cache.layout import (
    CacheLayout,
    file_sha256,
    is_tmp_path,
    read_index,
    read_manifest,
)
from gneva_data.cache.shards import ShardFormat, ShardReader
from gneva_data.errors import CacheError, SampleError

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
        self.ok = False
        if len(self.problems) < MAX_PROBLEMS:
            self.problems.append(text)
        else:
            self.problems_omitted += 1

    def summary(self) -> str:
        head = "OK" if self.ok else f"{len(self.problems) + self.problems_omitted} problem(s)"
        return (
            f"{head}: {self.shards_checked} shards, {self.index_rows} index rows, "
            f"{self.samples_checked} samples checked, {len(self.warnings)} warning(s)"
        )


def check_cache(root: Path, *, deep: bool = True, progress: bool = False) -> CheckReport:
    """Check a cache: shard files against the manifest, index rows against shards.

    Args:
        root: The cache folder.
        deep: Also decode every sample, validate it and compare its id with the index row.
        progress: Show a tqdm progress bar over shards.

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
    try:
        index = read_index(layout.root)
    except CacheError as e:
        report.problem(str(e))
        return report
    report.index_rows = index.height

    dup = index.group_by("sample_id").len().filter(pl.col("len") > 1)
    for sid, n in dup.sort("sample_id").iter_rows():
        report.problem(f"sample {sid}: appears {n} times in the index")
    dup_pos = index.group_by("shard", "position").len().filter(pl.col("len") > 1)
    for shard, pos, n in dup_pos.sort("shard", "position").iter_rows():
        report.problem(f"shard {shard}: position {pos} is referenced by {n} index rows")

    listed: dict[str, dict[str, Any]] = {}
    if manifest is not None:
        listed = {str(s["name"]): s for s in manifest["shards"]}
        n_manifest = manifest["counts"]["samples"]
        if n_manifest != index.height:
            report.problem(
                f"index has {index.height} rows but the manifest counts {n_manifest} samples"
            )
        n_shards = sum(int(s["samples"]) for s in manifest["shards"])
        if n_shards != index.height:
            report.problem(
                f"index has {index.height} rows but the manifest's shards hold {n_shards} samples"
            )
    if layout.shards_dir.is_dir():
        for p in sorted(layout.shards_dir.iterdir()):
            if p.is_file() and not is_tmp_path(p) and manifest is not None and p.name not in listed:
                report.warnings.append(f"shard {p.name} is not listed in the manifest")

    by_shard = {
        str(k[0]): g for k, g in index.select("shard", "position", "sample_id").group_by("shard")
    }
    names = sorted(set(listed) | set(by_shard))
    iterator: Any = names
    if progress:
        from tqdm import tqdm

        iterator = tqdm(names, desc="check", unit="shard")
    for name in iterator:
        _check_shard(layout, name, listed.get(name), by_shard.get(name), deep, report)
    return report


def _check_shard(
    layout: CacheLayout,
    name: str,
    entry: dict[str, Any] | None,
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
        if size != int(entry["bytes"]):
            report.problem(f"shard {name}: {size} bytes, manifest says {entry['bytes']}")
        elif file_sha256(path) != entry["sha256"]:
            report.problem(f"shard {name}: sha256 does not match the manifest (file modified)")
    try:
        fmt = ShardFormat(entry["format"]) if entry is not None else None
        reader = ShardReader(path, fmt)
    except (CacheError, ValueError) as e:
        report.problem(str(e))
        return
    with reader:
        length = len(reader)
        if entry is not None and length != int(entry["samples"]):
            report.problem(
                f"shard {name}: holds {length} samples, manifest says {entry['samples']}"
            )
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
        for pos in range(length):
            sid = expected[pos]
            try:
                reader.read(pos, sid).validate()
            except (CacheError, SampleError) as e:
                report.problem(str(e) if sid is None or str(sid) in str(e) else f"{sid}: {e}")
            report.samples_checked += 1
