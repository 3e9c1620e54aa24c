"""``gneva info``: what a cache holds (counts per label, shard sizes, prep options)."""

from __future__ import annotations

from collections import Counter
from pathlib import Path
from typing import Any

import polars as pl

from gneva_data.cache.coverage import format_coverage
from gneva_data.cache.layout import CacheLayout, read_index, read_manifest
from gneva_data.cache.manifest import manifest_content_sha256
from gneva_data.cache.records import InputStatus, ManifestRecord
from gneva_data.errors import CacheError

#: Index columns that ``cache_info`` counts samples by.
GROUP_COLUMNS = ("dataset", "split", "location", "scenario_label")


def cache_info(root: str | Path) -> dict[str, Any]:
    """Summary of the cache at ``root`` as plain JSON-able data.

    Keys: ``root``, ``format_version``, ``gneva_version``, ``created_utc``, ``dataset``,
    ``samples``, ``counts_by`` ({column: [{value, samples}]} for :data:`GROUP_COLUMNS`),
    ``counts_by_split_location`` ([{split, location, samples, groups}]), ``groups`` (distinct
    ``group_id``: recordings / cases / sequences), ``recording_splits`` (how raw recordings got
    their splits, from the prep options; None when the adapter reports none),
    ``history_steps`` / ``future_steps`` ({steps: samples}), ``has_future``,
    ``shards`` ({count, bytes, by_format: {fmt: {count, samples, bytes, bytes_per_sample}}}),
    ``bytes_per_sample`` (shard bytes / samples), ``payload_bytes_mean`` (uncompressed),
    ``mean_agents``, ``mean_polylines``, ``options``, ``rejected``
    ({inputs, scenarios, reasons: {reason: count}}), ``counts`` (the manifest's),
    ``map_coverage`` ({location: {scenarios, uncovered, covered_share}}: scenarios whose
    targets the map did not cover are rejected), ``skipped`` ([{key, reason}]: entries of the
    split folders prep did not read), ``warnings`` (e.g. the same input under two splits).

    Raises:
        CacheError: Index or manifest missing, invalid, or not matching their checksums.
    """
    layout = CacheLayout(Path(root))
    manifest = read_manifest(layout.root)
    _check_sealed(layout, manifest)
    index = read_index(layout.root)
    n = index.height
    by_format = _shards_by_format(manifest)
    shard_bytes = sum(f["bytes"] for f in by_format.values())

    def steps(col: str) -> dict[str, int]:
        return {str(k): int(v) for k, v in index.group_by(col).len().sort(col).rows()}

    def mean(col: str) -> float | None:
        return float(index[col].mean()) if n else None  # type: ignore[arg-type]

    return {
        "root": str(layout.root),
        "format_version": manifest.format_version,
        "gneva_version": manifest.gneva_version,
        "created_utc": manifest.created_utc,
        "dataset": manifest.dataset,
        "samples": n,
        "counts_by": _counts_by(index),
        "counts_by_split_location": _counts_by_split_location(index),
        "groups": int(index["group_id"].n_unique()),
        "recording_splits": manifest.options.get("recording_splits"),
        "history_steps": steps("history_steps"),
        "future_steps": steps("future_steps"),
        "has_future": int(index["has_future"].sum()),
        "shards": {"count": len(manifest.shards), "bytes": shard_bytes, "by_format": by_format},
        "bytes_per_sample": shard_bytes / n if n else None,
        "payload_bytes_mean": mean("payload_bytes"),
        "mean_agents": mean("num_agents"),
        "mean_polylines": mean("num_polylines"),
        "options": manifest.options,
        "rejected": _rejected(manifest),
        "counts": manifest.counts.to_json(),
        "map_coverage": manifest.map_coverage,
        "skipped": [s.to_json() for s in manifest.skipped or ()],
        "warnings": list(manifest.warnings or ()),
    }


def _check_sealed(layout: CacheLayout, manifest: ManifestRecord) -> None:
    """A sealed manifest (gneva writes ``manifest_sha256`` and ``files``) matches its hash.

    Raises:
        CacheError: the content does not match its ``manifest_sha256``.
    """
    recorded = manifest.manifest_sha256
    sealed = recorded is not None or manifest.files is not None  # gneva writes both or neither
    if sealed and recorded != manifest_content_sha256(manifest):
        raise CacheError(
            f"{layout.manifest_path}: content does not match its manifest_sha256 (modified or "
            "damaged); run `gneva check`, re-run the same `gneva prep` command to rebuild it"
        )


def _counts_by(index: pl.DataFrame) -> dict[str, list[dict[str, Any]]]:
    """``{column: [{value, samples}]}`` for :data:`GROUP_COLUMNS`, most samples first."""
    return {
        col: [
            {"value": v, "samples": c}
            for v, c in index.group_by(col)
            .len()
            .sort(["len", col], descending=[True, False])
            .rows()
        ]
        for col in GROUP_COLUMNS
    }


def _counts_by_split_location(index: pl.DataFrame) -> list[dict[str, Any]]:
    """``[{split, location, samples, groups}]`` sorted by split and location."""
    return [
        {"split": sp, "location": loc, "samples": c, "groups": g}
        for sp, loc, c, g in index.group_by("split", "location")
        .agg(pl.len(), pl.col("group_id").n_unique())
        .sort("split", "location")
        .rows()
    ]


def _shards_by_format(manifest: ManifestRecord) -> dict[str, dict[str, Any]]:
    """``{format: {count, samples, bytes, bytes_per_sample}}`` of the manifest's shards."""
    by_format: dict[str, dict[str, Any]] = {}
    for s in manifest.shards:
        f = by_format.setdefault(s.format, {"count": 0, "samples": 0, "bytes": 0})
        f["count"] += 1
        f["samples"] += s.samples
        f["bytes"] += s.bytes
    for f in by_format.values():
        f["bytes_per_sample"] = f["bytes"] / f["samples"] if f["samples"] else None
    return by_format


def _rejected(manifest: ManifestRecord) -> dict[str, Any]:
    """``{inputs, scenarios, reasons: {reason: count}}`` of what prep rejected."""
    reasons: Counter[str] = Counter()
    rejected_scenarios = 0
    for item in manifest.inputs:
        if item.status == InputStatus.REJECTED:
            reasons[str(item.reason)] += 1
        for r in item.rejected_scenarios:
            reasons[r.reason] += 1
            rejected_scenarios += 1
    counts = manifest.counts
    return {
        "inputs": counts.inputs_rejected,
        "scenarios": rejected_scenarios
        if counts.scenarios_rejected is None
        else counts.scenarios_rejected,
        "reasons": dict(reasons.most_common()),
    }


def _table(headers: list[str], rows: list[list[Any]]) -> str:
    cells = [headers] + [[_fmt(c) for c in r] for r in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(headers))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in cells]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:,.1f}"
    if isinstance(v, int) and not isinstance(v, bool):
        return f"{v:,}"
    return str(v)


def format_info(info: dict[str, Any]) -> str:
    """Human-readable tables of a :func:`cache_info` result."""
    out = [
        f"cache {info['root']}  (format v{info['format_version']}, gneva "
        f"{info.get('gneva_version')}, created {info.get('created_utc')})",
        f"dataset {info['dataset']}: {info['samples']:,} samples "
        f"({info['has_future']:,} with future), history steps {info['history_steps']}, "
        f"future steps {info['future_steps']}",
        "",
    ]
    for col, rows in info["counts_by"].items():
        out += [_table([col, "samples"], [[r["value"], r["samples"]] for r in rows]), ""]
    rows = [
        [r["split"], r["location"], r["samples"], r["groups"]]
        for r in info["counts_by_split_location"]
    ]
    out += [_table(["split", "location", "samples", "groups"], rows), ""]
    out.append(f"groups (recordings / cases / sequences): {info['groups']:,}")
    rs = info.get("recording_splits")
    if rs:
        counts = ", ".join(f"{k} {v}" for k, v in rs.get("recordings", {}).items())
        out.append(f"recording splits: policy {rs['policy']} ({counts})")
        if rs.get("val_list"):
            out.append(f"  validation list {rs['val_list']} (sha256 {rs['val_list_sha256'][:12]}…)")
        if rs.get("missing_locations"):
            out.append(f"  listed, not on disk: {', '.join(rs['missing_locations'])}")
        if rs.get("missing_recordings"):
            out.append(f"  listed recordings not on disk: {', '.join(rs['missing_recordings'])}")
        if rs.get("unlisted_locations"):
            out.append(
                f"  on disk, not in the list (all train): {', '.join(rs['unlisted_locations'])}"
            )
    out.append("")
    sh = info["shards"]
    rows = [
        [fmt, f["count"], f["samples"], f["bytes"], f["bytes_per_sample"]]
        for fmt, f in sh["by_format"].items()
    ]
    out += [_table(["format", "shards", "samples", "bytes", "bytes/sample"], rows), ""]
    out.append(
        f"payload (uncompressed) mean {_fmt(info['payload_bytes_mean'])} bytes; mean agents "
        f"{_fmt(info['mean_agents'])}, mean polylines {_fmt(info['mean_polylines'])}"
    )
    rej = info["rejected"]
    out.append(f"rejected: {rej['inputs']:,} inputs, {rej['scenarios']:,} scenarios")
    out += format_coverage(info.get("map_coverage"))
    skipped = info.get("skipped") or []
    if skipped:
        out.append(f"skipped (not read, {len(skipped)}):")
        out += [f"  {s['key']}: {s['reason']}" for s in skipped[:20]]
        if len(skipped) > 20:
            out.append(f"  … and {len(skipped) - 20} more (manifest.json)")
    for warning in info.get("warnings") or []:
        out.append(f"warning: {warning}")
    if rej["reasons"]:
        out += ["", _table(["reason", "count"], [[k, v] for k, v in rej["reasons"].items()])]
    if info["options"]:
        shown = [[k, v] for k, v in info["options"].items() if k != "recording_splits"]
        out += ["", _table(["option", "value"], shown)]
    return "\n".join(out)
