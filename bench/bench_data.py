"""Data-pipeline benchmark: prep throughput, peak memory, cache size, Dataset random access.

Builds raw folders of the real sample files repeated under new names (Argoverse: symlinked
CSV copies; INTERACTION: case files with case ids offset per copy, so every copy is a new
case at the same location / map), prepares caches in both shard formats and measures.

    python bench/bench_data.py --work /tmp/gneva-bench --samples 20000 --json bench.json

Not a test; needs ../shared/data. Each prep runs in a fresh child process so its peak RSS
(``ru_maxrss``) is that of one prep worker (``--workers 1`` runs in-process).
"""

from __future__ import annotations

import argparse
import json
import math
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from _common import SHARED, add_child_prep_args, cache_bytes, print_runs, timed_child_prep

TARGETS = {
    "argoverse_prep_samples_per_s": 500.0,
    "interaction_prep_samples_per_s": 2000.0,
    "argoverse_bytes_per_sample": 15_000.0,
    "dataset_samples_per_s": 5000.0,
    "peak_rss_mb_per_worker": 1536.0,
}
#: The columns of the summary table (floats shown rounded).
COLUMNS = (
    "dataset", "format", "workers", "samples", "samples_per_s_total", "samples_per_s_units",
    "peak_rss_mb_main", "peak_rss_mb_worker_max", "shard_bytes_per_sample",
    "getitem_samples_per_s", "getitem_collate_samples_per_s", "loader2_samples_per_s",
)  # fmt: skip


def build_argoverse_raw(work: Path, n: int) -> Path:
    raw = work / "raw_argoverse"
    if raw.exists():
        shutil.rmtree(raw)
    data = raw / "train" / "data"
    data.mkdir(parents=True)
    (raw / "map_files").symlink_to(SHARED / "argoverse1" / "map_files")
    src = sorted((SHARED / "argoverse1" / "forecasting_sample" / "data").glob("*.csv"))
    for i in range(n):
        s = src[i % len(src)]
        (data / f"{i:06d}_{s.stem}.csv").symlink_to(s)
    return raw


def build_interaction_raw(work: Path, copies: int) -> Path:
    import polars as pl

    raw = work / "raw_interaction"
    if raw.exists():
        shutil.rmtree(raw)
    raw.mkdir(parents=True)
    (raw / "maps").symlink_to(SHARED / "interaction" / "maps")
    for split in ("train", "val"):
        (raw / split).mkdir()
        for f in sorted((SHARED / "interaction" / split).glob("*.csv")):
            df = pl.read_csv(f, infer_schema_length=0)
            # copy k holds cases k * n + 1 .. k * n + n: dense ids, as in the real files
            # (trajdata's INTERACTION loader reads case ids 1 .. the last one)
            case = df["case_id"].cast(pl.Float64).rank("dense").cast(pl.Float64)
            n = float(case.max())  # type: ignore[arg-type]
            parts = [df.with_columns((case + k * n).alias("case_id")) for k in range(copies)]
            pl.concat(parts).write_csv(raw / split / f.name)
    return raw


def child_prep(args: argparse.Namespace) -> None:
    """Runs in a fresh process: one prep, then prints its figures as JSON."""
    opts = json.loads(args.adapter_options)
    rep, wall = timed_child_prep(args, fmt=args.format, adapter_options=opts)
    self_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    child_kb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    print(
        json.dumps(
            {
                "samples": rep.samples_written,
                "seconds_total": wall,
                "samples_per_s_units": rep.samples_per_s,
                "samples_per_s_total": rep.samples_written / wall,
                "peak_rss_mb_main": self_kb / 1024,
                "peak_rss_mb_worker_max": child_kb / 1024,
                "rejected": rep.inputs_rejected + rep.scenarios_rejected,
            }
        )
    )


def run_prep(dataset: str, raw: Path, out: Path, fmt: str, workers: int, opts: dict) -> dict:
    if out.exists():
        shutil.rmtree(out)
    cmd = [
        sys.executable, __file__, "--child-prep", "--dataset", dataset, "--raw", str(raw),
        "--out", str(out), "--format", fmt, "--workers", str(workers),
        "--adapter-options", json.dumps(opts),
    ]  # fmt: skip
    res = subprocess.run(cmd, capture_output=True, text=True, check=True)
    return json.loads(res.stdout.strip().splitlines()[-1])


def dataset_access(out: Path, n: int, batch: int = 64) -> dict[str, float]:
    import torch
    from torch.utils.data import DataLoader, RandomSampler

    from gneva_data.dataset import GnevaDataset

    ds = GnevaDataset(out)
    rng = np.random.default_rng(0)
    idx = rng.permutation(len(ds))[: min(n, len(ds))]
    collate = ds.collate_fn
    t0 = time.perf_counter()
    for i in idx:
        ds[int(i)]
    t_get = time.perf_counter() - t0
    t0 = time.perf_counter()
    for b in range(0, len(idx), batch):
        collate([ds[int(i)] for i in idx[b : b + batch]])
    t_coll = time.perf_counter() - t0
    ds.close()
    sampler = RandomSampler(ds, num_samples=len(idx), generator=torch.Generator().manual_seed(0))
    loader = DataLoader(ds, batch_size=batch, sampler=sampler, num_workers=2, collate_fn=collate)
    t0 = time.perf_counter()
    seen = 0
    first_at = None
    for out_batch in loader:
        if first_at is None:
            first_at = time.perf_counter()
        seen += int(next(iter(v for v in out_batch.values() if hasattr(v, "shape"))).shape[0])
    t_end = time.perf_counter()
    return {
        "getitem_samples_per_s": len(idx) / t_get,
        "getitem_collate_samples_per_s": len(idx) / t_coll,
        "loader2_samples_per_s": seen / (t_end - t0),
        "loader2_startup_s": (first_at or t_end) - t0,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, default=Path("/tmp/gneva-bench"))
    ap.add_argument("--samples", type=int, default=20_000, help="samples per dataset (at least)")
    ap.add_argument("--access-samples", type=int, default=5000)
    ap.add_argument("--json", type=Path, default=None, help="where to write the figures")
    ap.add_argument("--formats", default="mcap,parquet")
    ap.add_argument("--map-radius-m", type=float, default=50.0)
    add_child_prep_args(ap)  # child mode (internal), with:
    ap.add_argument("--format", help=argparse.SUPPRESS)
    ap.add_argument("--adapter-options", default="{}", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child_prep:
        child_prep(args)
        return
    if not SHARED.is_dir():
        sys.exit(f"real sample data not found at {SHARED}")
    work: Path = args.work
    work.mkdir(parents=True, exist_ok=True)
    results: dict[str, Any] = {"targets": TARGETS, "runs": []}

    av_raw = build_argoverse_raw(work, args.samples)
    # INTERACTION case files: 1 copy gives this many samples (train + val, no recordings)
    probe = run_prep(
        "interaction", SHARED / "interaction", work / "probe", "mcap", 1,
        {"include_recordings": False},
    )  # fmt: skip
    copies = math.ceil(args.samples / probe["samples"])
    it_raw = build_interaction_raw(work, copies)

    plan = [("argoverse", av_raw, {}), ("interaction", it_raw, {"include_recordings": False})]
    for dataset, raw, opts in plan:
        for fmt in args.formats.split(","):
            out = work / f"cache_{dataset}_{fmt}"
            prep_fig = run_prep(dataset, raw, out, fmt, 1, opts)
            row = {"dataset": dataset, "format": fmt, "workers": 1, **prep_fig}
            row.update(cache_bytes(out))
            row.update(dataset_access(out, args.access_samples))
            results["runs"].append(row)
            print(json.dumps(row), flush=True)
    two = run_prep("argoverse", av_raw, work / "cache_argoverse_w2", "mcap", 2, {})
    results["runs"].append({"dataset": "argoverse", "format": "mcap", "workers": 2, **two})

    print_runs(results, COLUMNS, args.json)


if __name__ == "__main__":
    main()
