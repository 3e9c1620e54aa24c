"""The cache manifest (``CACHE/manifest.json``): what was prepared, from what, and what was rejected.

The manifest is a :class:`~gneva_data.cache.records.ManifestRecord` (its entries are the
records of :mod:`gneva_data.cache.records`); JSON shape (``format_version``
:data:`~gneva_data.cache.records.CACHE_FORMAT_VERSION`; version 1 had no ``split_policy`` per
input and no ``group_id`` index column)::

    {"format_version": 2, "gneva_version": str, "created_utc": str, "dataset": str,
     "options": {...prep options...},
     "sources": [{"key", "bytes", "sha256"}],
     "inputs": [{"key", "split", "status": "written" | "rejected", "samples", "reason",
                 "rejected_scenarios": [{"key", "reason"}], "split_policy"}],
     "shards": [{"name", "format", "samples", "bytes", "sha256"}],
     "counts": {"inputs", "inputs_written", "inputs_rejected", "samples", "scenarios_rejected"}}

Every discovered input appears in ``inputs``, either written or rejected with its reason;
the counts add up (checked by :func:`build_manifest` before anything is written).

Integrity keys, added by :func:`write_manifest` (so every file of the cache is covered by a
checksum that ``gneva check`` verifies):

* ``files``: ``{relative path: {"bytes", "sha256"}}`` of ``index.parquet`` and of the prep
  state (``prep_units/options.json`` and every unit sidecar ``prep_units/u*.json``);
  the shards have theirs in ``shards``.
* ``manifest_sha256``: sha256 of the manifest's own content (:func:`manifest_content_sha256`:
  canonical JSON of every other key), so an edit of the manifest itself is detected too.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
from collections.abc import Iterable, Mapping
from dataclasses import replace
from importlib import metadata
from pathlib import Path
from typing import Any

from gneva_data._io import file_digest, write_json_atomic
from gneva_data.cache.records import (
    CACHE_FORMAT_VERSION,
    MANIFEST_SHA256_KEY,
    Counts,
    InputEntry,
    InputStatus,
    ManifestRecord,
    ShardEntry,
    SourceEntry,
)
from gneva_data.errors import CacheError


def gneva_version() -> str:
    """Installed version of the ``gneva`` distribution (``"unknown"`` when not installed)."""
    try:
        return metadata.version("gneva")
    except metadata.PackageNotFoundError:
        return "unknown"


def build_manifest(
    *,
    dataset: str,
    options: Mapping[str, Any],
    sources: Iterable[SourceEntry],
    inputs: Iterable[InputEntry],
    shards: Iterable[ShardEntry],
    created_utc: str | None = None,
) -> ManifestRecord:
    """Assemble the manifest (lists sorted by key / name) and check its counts.

    Raises:
        CacheError: an input key appears twice, or the counts do not add up.
    """
    inputs_l = tuple(sorted(inputs, key=lambda i: i.key))
    sources_l = tuple(sorted(sources, key=lambda s: s.key))
    shards_l = tuple(sorted(shards, key=lambda s: s.name))
    keys = [i.key for i in inputs_l]
    if len(set(keys)) != len(keys):
        raise CacheError("manifest: an input key appears more than once")
    written = sum(1 for i in inputs_l if i.status == InputStatus.WRITTEN)
    rejected = sum(1 for i in inputs_l if i.status == InputStatus.REJECTED)
    samples = sum(i.samples for i in inputs_l)
    shard_samples = sum(s.samples for s in shards_l)
    counts = Counts(
        inputs=len(inputs_l),
        inputs_written=written,
        inputs_rejected=rejected,
        samples=samples,
        scenarios_rejected=sum(len(i.rejected_scenarios) for i in inputs_l),
    )
    if written + rejected != len(inputs_l) or shard_samples != samples:
        raise CacheError(
            f"manifest counts do not add up: {counts.to_json()}, samples in shards {shard_samples}"
        )
    return ManifestRecord(
        format_version=CACHE_FORMAT_VERSION,
        gneva_version=gneva_version(),
        created_utc=created_utc
        or _dt.datetime.now(_dt.UTC).replace(microsecond=0).isoformat().replace("+00:00", "Z"),
        dataset=dataset,
        options=dict(options),
        sources=sources_l,
        inputs=inputs_l,
        shards=shards_l,
        counts=counts,
    )


#: Cache files (relative to the cache root) whose checksums ``files`` records, besides the
#: shards (which ``shards`` covers): the index and the prep state.
INDEX_FILE = "index.parquet"
PREP_STATE_DIR = "prep_units"


def checksummed_files(root: Path) -> list[str]:
    """Relative paths of the files ``manifest["files"]`` covers in the cache at ``root``.

    ``index.parquet`` and ``prep_units/*.json`` (temporary ``*.tmp-<pid>`` names excluded).
    """
    root = Path(root)
    rel: list[str] = []
    if (root / INDEX_FILE).is_file():
        rel.append(INDEX_FILE)
    state = root / PREP_STATE_DIR
    if state.is_dir():
        rel += sorted(f"{PREP_STATE_DIR}/{p.name}" for p in state.glob("*.json") if p.is_file())
    return rel


def file_checksums(root: Path) -> dict[str, dict[str, Any]]:
    """``{relative path: {"bytes", "sha256"}}`` of :func:`checksummed_files`."""
    checksums: dict[str, dict[str, Any]] = {}
    for rel in checksummed_files(root):
        size, sha = file_digest(Path(root) / rel)
        checksums[rel] = {"bytes": size, "sha256": sha}
    return checksums


def manifest_content_sha256(manifest: ManifestRecord) -> str:
    """sha256 of the manifest's content without its own checksum key (canonical JSON)."""
    body = {k: v for k, v in manifest.to_json().items() if k != MANIFEST_SHA256_KEY}
    blob = json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=True)
    return hashlib.sha256(blob.encode("utf-8")).hexdigest()


def seal_manifest(manifest: ManifestRecord, root: Path) -> ManifestRecord:
    """Return ``manifest`` with its checksums set.

    ``files`` gets the checksums of the index and prep state under ``root``,
    ``manifest_sha256`` the checksum of the manifest's own content.
    """
    sealed = replace(manifest, files=file_checksums(root), manifest_sha256=None)
    return replace(sealed, manifest_sha256=manifest_content_sha256(sealed))


def write_manifest(manifest: ManifestRecord, path: Path) -> None:
    """Write the manifest atomically, sealed (:func:`seal_manifest`).

    The checksums cover the files next to ``path`` *as they are now*, so write the index
    (and the prep state) first: ``merge`` writes ``index.parquet``, then the manifest.
    """
    path = Path(path)
    write_json_atomic(seal_manifest(manifest, path.parent).to_json(), path)


def without_volatile(manifest: ManifestRecord) -> dict[str, Any]:
    """The manifest's JSON without the fields that legitimately differ between equal runs.

    These are ``created_utc`` and ``manifest_sha256`` (which covers it).
    """
    volatile = ("created_utc", MANIFEST_SHA256_KEY)
    return {k: v for k, v in manifest.to_json().items() if k not in volatile}
