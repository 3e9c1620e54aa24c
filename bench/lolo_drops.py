"""Leave-one-location-out relative OOD drops of minFDE6 against the in-distribution runs.

For each held-out location L: OOD = the ``gneva protocol lolo`` runs trained without L, ID = the
``gneva protocol in-distribution`` runs trained on every location, both scored on L's official
val scenes (their per-scene parquet files in ``OUT/evals``). The drop of a head is
``(mean OOD − mean ID) / mean ID``; GNeVA − comparator gets a paired bootstrap 95 % interval over
scenes grouped by recording (per-scene values averaged over the seeds first;
:func:`gneva_model.evaluation.intervals.relative_drop_difference`). A second table gives the
pooled drops of each seed alone (the seed spread, which the scene interval does not contain).

Usage::

    python bench/lolo_drops.py --lolo OUT/lolo --in-dist OUT/in_dist --cache C --seeds 0,1,2 \
        [--json drops.json]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import polars as pl

from gneva_data.splits import unit_key
from gneva_model.evaluation.intervals import relative_drop_difference

M = "minFDE6"
HEADS = ("gneva", "regression")


def _scores(paths: list[Path]) -> pl.DataFrame:
    """Per-scene ``M`` averaged over the given per-seed parquet files (inner join on sample_id)."""
    for p in paths:
        if not p.is_file():
            raise SystemExit(f"lolo_drops: missing per-scene scores {p}")
    frames = [
        pl.read_parquet(p).select("sample_id", pl.col(M).alias(f"s{i}"))
        for i, p in enumerate(paths)
    ]
    j = frames[0]
    for f in frames[1:]:
        j = j.join(f, on="sample_id")
    cols = [c for c in j.columns if c != "sample_id"]
    return j.select("sample_id", pl.mean_horizontal(cols).alias(M))


def _location_frame(lolo: Path, in_dist: Path, loc: str, seeds: list[int]) -> pl.DataFrame:
    """OOD and ID scores of both heads on ``loc``'s val scenes: columns M, M_id, M_r, M_id_r."""
    parts = {}
    for head in HEADS:
        ood = _scores(
            [lolo / "evals" / f"minus_{loc}__{head}__s{s}__{loc}_val.parquet" for s in seeds]
        )
        idd = _scores([in_dist / "evals" / f"train__{head}__s{s}__val.parquet" for s in seeds])
        parts[head] = ood.join(idd, on="sample_id", suffix="_id")
    return parts["gneva"].join(parts["regression"], on="sample_id", suffix="_r")


def _drops(j: pl.DataFrame, groups: list[str]) -> dict[str, object]:
    dg, dr, diff = relative_drop_difference(
        j[M].to_numpy(),
        j[f"{M}_id"].to_numpy(),
        j[f"{M}_r"].to_numpy(),
        j[f"{M}_id_r"].to_numpy(),
        groups,
    )
    return {
        "n": j.height,
        "recordings": len(set(groups)),
        "gneva": dg.to_json(),
        "regression": dr.to_json(),
        "gneva_minus_regression": diff.to_json(),
        "means": {c: float(j[c].mean()) for c in (M, f"{M}_id", f"{M}_r", f"{M}_id_r")},  # type: ignore[arg-type]
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--lolo", type=Path, required=True, help="gneva protocol lolo output folder")
    ap.add_argument(
        "--in-dist", type=Path, required=True, help="gneva protocol in-distribution output"
    )
    ap.add_argument("--cache", type=Path, required=True, help="the cache both were scored on")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--json", type=Path)
    a = ap.parse_args()
    seeds = [int(s) for s in a.seeds.split(",")]
    locs = [
        t["name"].removeprefix("minus_")
        for t in json.loads((a.lolo / "results.json").read_text())["train_sets"]
    ]
    groups_of = dict(
        pl.read_parquet(a.cache / "index.parquet")
        .select("sample_id", pl.col("group_id").cast(pl.Utf8))
        .iter_rows()
    )
    out: dict[str, object] = {}
    frames = []
    for loc in locs:
        j = _location_frame(a.lolo, a.in_dist, loc, seeds)
        frames.append(j)
        out[loc] = _drops(j, [unit_key(groups_of[s]) for s in j["sample_id"].to_list()])
    pooled = pl.concat(frames)
    out["pooled"] = _drops(pooled, [unit_key(groups_of[s]) for s in pooled["sample_id"].to_list()])
    print(
        "| held-out location | n (recordings) | GNeVA ID → OOD minFDE6 | comparator ID → OOD "
        "| GNeVA drop | comparator drop | GNeVA − comparator [95 % CI] |"
    )
    print("|---|---:|---|---|---:|---:|---|")
    for k, v in out.items():
        m, iv = v["means"], v["gneva_minus_regression"]  # type: ignore[index]
        print(
            f"| {k.removeprefix('DR_USA_')} | {v['n']} ({v['recordings']}) "  # type: ignore[index]
            f"| {m[M + '_id']:.3f} → {m[M]:.3f} | {m[M + '_id_r']:.3f} → {m[M + '_r']:.3f} "
            f"| {100 * v['gneva']['estimate']:+.1f} % | {100 * v['regression']['estimate']:+.1f} % "  # type: ignore[index]
            f"| {100 * iv['estimate']:+.1f} [{100 * iv['low']:+.1f}, {100 * iv['high']:+.1f}] pp |"
        )
    per_seed: dict[int, dict[str, float]] = {}
    print("\n| seed | GNeVA pooled drop | comparator pooled drop | GNeVA − comparator |")
    print("|---:|---:|---:|---:|")
    for s in seeds:
        j = pl.concat([_location_frame(a.lolo, a.in_dist, loc, [s]) for loc in locs])
        g = float(j[M].mean()) / float(j[f"{M}_id"].mean()) - 1  # type: ignore[arg-type]
        r = float(j[f"{M}_r"].mean()) / float(j[f"{M}_id_r"].mean()) - 1  # type: ignore[arg-type]
        per_seed[s] = {"gneva": g, "regression": r}
        print(f"| {s} | {100 * g:+.1f} % | {100 * r:+.1f} % | {100 * (g - r):+.1f} pp |")
    if len(seeds) > 1:
        d = [100 * (v["gneva"] - v["regression"]) for v in per_seed.values()]
        print(f"| mean ± sd | | | {np.mean(d):+.1f} ± {np.std(d, ddof=1):.1f} pp |")
    out["per_seed_pooled"] = per_seed
    if a.json:
        a.json.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
