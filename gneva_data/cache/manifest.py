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
"""

from __future__ import annotations

import datetime as _dt
import json
import os
from collections.abc import Iterable, Mapping
from importlib import metadata
from pathlib import Path
from typing import Any

from gneva_data.errors import CacheError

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
    with open(tmp, "w", encoding="utf-8") as f:
        json.dump(obj, f, indent=1, sort_keys=True, allow_nan=True)
        f.write("\n")
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def write_manifest(manifest: Mapping[str, Any], path: Path) -> None:
    """Write the manifest atomically."""
    write_json_atomic(dict(manifest), path)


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
    """The manifest without fields that legitimately differ between equal runs (``created_utc``)."""
    return {k: v for k, v in manifest.items() if k != "created_utc"}
