"""When is a prep unit done? When its inputs, options and outputs are what its sidecar says.

A re-run of ``gneva prep`` used to decide from names and options alone, so a fixed or changed
input, or a damaged shard, kept its old result. :func:`stale_reason` compares everything the
result depends on:

* the unit's input files: the same keys, and each file's size and sha256 as recorded (an input
  that was unreadable is recorded with its error and is redone once it can be read);
* the options: the sidecar's fingerprint (a folder with other options is refused before);
* the outputs: the sidecar's own checksum (``sidecar_sha256``), and the shard's size and
  sha256.

Units that are no longer in the plan (the set of inputs changed) are removed
(:func:`remove_stale_units`), and the plan is written to ``prep_units/plan.json`` so that
``merge`` only merges the units of the current plan.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from gneva_data._io import file_digest, sha256_file, write_json_atomic
from gneva_data.cache.layout import CacheLayout
from gneva_data.cache.records import SIDECAR_SHA256_KEY

PLAN_FILE = "plan.json"


def sidecar_content_sha256(sidecar: Mapping[str, Any]) -> str:
    """sha256 of the sidecar's content without its own checksum key (canonical JSON)."""
    body = {k: v for k, v in sidecar.items() if k != SIDECAR_SHA256_KEY}
    blob = json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=True)
    return hashlib.sha256(blob.encode("utf-8")).hexdigest()


def seal_sidecar(sidecar: Mapping[str, Any]) -> dict[str, Any]:
    """``sidecar`` with its own checksum set."""
    sealed = {k: v for k, v in sidecar.items() if k != SIDECAR_SHA256_KEY}
    sealed[SIDECAR_SHA256_KEY] = sidecar_content_sha256(sealed)
    return sealed


def sidecar_seal_problem(sidecar: Mapping[str, Any], *, required: bool = True) -> str | None:
    """What is wrong with a sidecar's own checksum, or None when it matches.

    Args:
        sidecar: The sidecar's JSON.
        required: A sidecar without ``sidecar_sha256`` is a problem (every sidecar of a prep
            state with ``plan.json`` is sealed: both came with the same gneva version); False
            for the prep state of an older gneva, whose sidecars have no checksum.
    """
    recorded = sidecar.get(SIDECAR_SHA256_KEY)
    if recorded is None:
        return f"has no {SIDECAR_SHA256_KEY} (modified, or unsealed)" if required else None
    if recorded != sidecar_content_sha256(sidecar):
        return f"content does not match its {SIDECAR_SHA256_KEY} (modified or damaged)"
    return None


def seals_required(out: Path) -> bool:
    """Whether every sidecar under ``out`` must be sealed (the prep state has ``plan.json``)."""
    return (Path(out) / "prep_units" / PLAN_FILE).is_file()


def source_entry(key: str, path: Path) -> dict[str, Any]:
    """``{"key", "bytes", "sha256"}`` of an input file, or with ``error`` if it cannot be read."""
    try:
        size, sha = file_digest(path)
    except OSError as e:
        why = e.strerror or str(e)
        path = Path(path)
        if path.is_symlink() and not path.exists():
            with contextlib.suppress(OSError):
                why = f"{why} (a symbolic link to {os.readlink(path)}, which cannot be followed)"
        return {"key": key, "bytes": None, "sha256": None, "error": why}
    return {"key": key, "bytes": size, "sha256": sha}


def stale_reason(
    out: Path,
    items: Sequence[Any],
    sidecar: Mapping[str, Any],
    *,
    current_sources: Mapping[str, Mapping[str, Any]] | None = None,
) -> str | None:
    """Why the unit of ``sidecar`` must be redone, or None when its result is current.

    Args:
        out: The cache folder.
        items: The unit's input items now (``key``, ``path``).
        sidecar: The unit's sidecar (already checked for fingerprint and name).
        current_sources: ``{key: source_entry}`` if already computed.
    """
    if sidecar_seal_problem(sidecar) is not None:  # unsealed: redone (sealed) too
        return "its sidecar was modified or damaged"
    keys = [str(it.key) for it in items]
    if list(sidecar.get("items") or []) != keys:
        return "its list of inputs changed"
    by_key = {str(s.get("key")): s for s in sidecar.get("sources") or []}
    for it in items:
        now = (current_sources or {}).get(str(it.key)) or source_entry(str(it.key), Path(it.path))
        then = by_key.get(str(it.key))
        if then is None:
            return f"{it.key} was not recorded"
        if now.get("sha256") != then.get("sha256") or now.get("bytes") != then.get("bytes"):
            if now.get("sha256") is None:
                return f"{it.key} cannot be read now ({now.get('error')})"
            if then.get("sha256") is None:
                return f"{it.key} can be read now (it could not before)"
            return f"{it.key} changed (sha256 differs from the recorded one)"
    shard = sidecar.get("shard")
    if shard is not None:
        path = CacheLayout(out).shard_path(str(shard["name"]))
        if not path.is_file():
            return f"its shard {shard['name']} is missing"
        if path.stat().st_size != shard["bytes"]:
            return f"its shard {shard['name']} has the wrong size (cut off or replaced)"
        if sha256_file(path) != shard["sha256"]:
            return f"its shard {shard['name']} was modified or damaged (sha256)"
    return None


def write_plan(out: Path, unit_names: Iterable[str]) -> None:
    """Record the current plan's unit names (what ``merge`` merges)."""
    write_json_atomic({"units": list(unit_names)}, Path(out) / "prep_units" / PLAN_FILE)


def read_plan(out: Path) -> list[str] | None:
    """The unit names of the last plan, or None (prep state of an older gneva)."""
    try:
        data = json.loads((Path(out) / "prep_units" / PLAN_FILE).read_text(encoding="utf-8"))
        return [str(u) for u in data["units"]]
    except (OSError, ValueError, KeyError, TypeError):
        return None


def remove_stale_units(
    out: Path, plan: Sequence[Any], shard: tuple[int, int] | None = None
) -> list[str]:
    """Delete sidecars and shards of units that are not in ``plan`` (the inputs changed).

    With ``shard=(I, N)`` only the stale units numbered ``k % N == I`` are removed (the other
    jobs clean theirs). Returns the removed unit names.
    """
    out = Path(out)
    names = {str(u.name) for u in plan}
    removed = []
    for path in sorted((out / "prep_units").glob("u*.json")):
        name = path.stem
        if name in names:
            continue
        try:
            k = int(name[1:6])
        except ValueError:
            continue
        if shard is not None and shard[1] > 1 and k % shard[1] != shard[0]:
            continue
        with contextlib.suppress(FileNotFoundError):
            path.unlink()
        for stale in (out / "shards").glob(f"{name}.*"):
            with contextlib.suppress(FileNotFoundError):
                stale.unlink()
        removed.append(name)
    return removed
