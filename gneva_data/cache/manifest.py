"""The cache manifest (``CACHE/manifest.json``): what was prepared, from what, and what was rejected.

Shape (``format_version`` 2; version 1 had no ``split_policy`` per input and no
``group_id`` index column)::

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

import contextlib
import datetime as _dt
import hashlib
import json
import os
from collections.abc import Iterable, Mapping
from importlib import metadata
from pathlib import Path
from typing import Any

from gneva_data.errors import CacheError, os_error_naming

MANIFEST_FORMAT_VERSION = 2
#: Manifest versions :func:`load_manifest` reads.
READABLE_MANIFEST_VERSIONS = (1, 2)

#: Values of ``inputs[*].status``.
STATUS_WRITTEN = "written"
STATUS_REJECTED = "rejected"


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
    sources: Iterable[Mapping[str, Any]],
    inputs: Iterable[Mapping[str, Any]],
    shards: Iterable[Mapping[str, Any]],
    created_utc: str | None = None,
) -> dict[str, Any]:
    """Assemble the manifest dict (lists sorted by key / name) and check its counts.

    Raises:
        CacheError: an input has an unknown status, or the counts do not add up.
    """
    inputs_l = sorted((dict(i) for i in inputs), key=lambda i: str(i["key"]))
    sources_l = sorted((dict(s) for s in sources), key=lambda s: str(s["key"]))
    shards_l = sorted((dict(s) for s in shards), key=lambda s: str(s["name"]))
    for item in inputs_l:
        if item["status"] not in (STATUS_WRITTEN, STATUS_REJECTED):
            raise CacheError(f"manifest input {item['key']}: unknown status {item['status']!r}")
    keys = [i["key"] for i in inputs_l]
    if len(set(keys)) != len(keys):
        raise CacheError("manifest: an input key appears more than once")
    written = sum(1 for i in inputs_l if i["status"] == STATUS_WRITTEN)
    rejected = sum(1 for i in inputs_l if i["status"] == STATUS_REJECTED)
    samples = sum(int(i["samples"]) for i in inputs_l)
    scen_rej = sum(len(i["rejected_scenarios"]) for i in inputs_l)
    shard_samples = sum(int(s["samples"]) for s in shards_l)
    counts = {
        "inputs": len(inputs_l),
        "inputs_written": written,
        "inputs_rejected": rejected,
        "samples": samples,
        "scenarios_rejected": scen_rej,
    }
    if written + rejected != len(inputs_l) or shard_samples != samples:
        raise CacheError(
            f"manifest counts do not add up: {counts}, samples in shards {shard_samples}"
        )
    return {
        "format_version": MANIFEST_FORMAT_VERSION,
        "gneva_version": gneva_version(),
        "created_utc": created_utc
        or _dt.datetime.now(_dt.UTC).replace(microsecond=0).isoformat().replace("+00:00", "Z"),
        "dataset": dataset,
        "options": dict(options),
        "sources": sources_l,
        "inputs": inputs_l,
        "shards": shards_l,
        "counts": counts,
    }


def write_json_atomic(obj: Any, path: Path) -> None:
    """Write ``obj`` as JSON to ``path`` via a temporary file + ``os.replace`` (never half-written)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.name}.tmp-{os.getpid()}")  # matches layout.TMP_PATTERN
    try:
        with open(tmp, "w", encoding="utf-8") as f:
            json.dump(obj, f, indent=1, sort_keys=True, allow_nan=True)
            f.write("\n")
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as exc:  # e.g. a full disk: never leave a half-written file
        with contextlib.suppress(OSError):
            tmp.unlink()
        named = os_error_naming(exc, path)
        if named is exc:
            raise
        raise named from exc


#: Key of the manifest's checksum of its own content.
MANIFEST_SHA256_KEY = "manifest_sha256"
#: Key of the checksums of the index and the prep state files.
FILES_KEY = "files"
#: Cache files (relative to the cache root) whose checksums ``files`` records, besides the
#: shards (which ``shards`` covers): the index and the prep state.
INDEX_FILE = "index.parquet"
PREP_STATE_DIR = "prep_units"


def _file_digest(path: Path) -> dict[str, Any]:
    h = hashlib.sha256()
    size = 0
    with open(path, "rb") as f:
        while block := f.read(1 << 20):
            h.update(block)
            size += len(block)
    return {"bytes": size, "sha256": h.hexdigest()}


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
    return {rel: _file_digest(Path(root) / rel) for rel in checksummed_files(root)}


def manifest_content_sha256(manifest: Mapping[str, Any]) -> str:
    """sha256 of the manifest's content without its own checksum key (canonical JSON)."""
    body = {k: v for k, v in manifest.items() if k != MANIFEST_SHA256_KEY}
    blob = json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=True)
    return hashlib.sha256(blob.encode("utf-8")).hexdigest()


def seal_manifest(manifest: Mapping[str, Any], root: Path) -> dict[str, Any]:
    """Return a copy of ``manifest`` with its checksums set.

    ``files`` gets the checksums of the index and prep state under ``root``,
    ``manifest_sha256`` the checksum of the manifest's own content.
    """
    sealed = {k: v for k, v in manifest.items() if k != MANIFEST_SHA256_KEY}
    sealed[FILES_KEY] = file_checksums(root)
    sealed[MANIFEST_SHA256_KEY] = manifest_content_sha256(sealed)
    return sealed


def write_manifest(manifest: Mapping[str, Any], path: Path) -> None:
    """Write the manifest atomically, sealed (:func:`seal_manifest`).

    The checksums cover the files next to ``path`` *as they are now*, so write the index
    (and the prep state) first: ``merge`` writes ``index.parquet``, then the manifest.
    """
    path = Path(path)
    write_json_atomic(seal_manifest(manifest, path.parent), path)


def load_manifest(path: Path) -> dict[str, Any]:
    """Read a manifest written by :func:`write_manifest`.

    Raises:
        CacheError: missing, not JSON, or an unsupported ``format_version``.
    """
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise CacheError(f"{path}: manifest not found (run `gneva prep` first)") from None
    except (OSError, ValueError) as exc:
        raise CacheError(f"{path}: manifest is not readable JSON: {exc}") from None
    if not isinstance(data, dict) or data.get("format_version") not in READABLE_MANIFEST_VERSIONS:
        found = data.get("format_version") if isinstance(data, dict) else type(data).__name__
        raise CacheError(
            f"{path}: unsupported manifest format_version (expected one of "
            f"{READABLE_MANIFEST_VERSIONS}, found {found})"
        )
    return data


def without_volatile(manifest: Mapping[str, Any]) -> dict[str, Any]:
    """The manifest without the fields that legitimately differ between equal runs.

    These are ``created_utc`` and ``manifest_sha256`` (which covers it).
    """
    return {k: v for k, v in manifest.items() if k not in ("created_utc", MANIFEST_SHA256_KEY)}
