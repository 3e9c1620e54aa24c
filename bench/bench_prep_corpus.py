"""Prep throughput on real-scale inputs: samples/s with 1 and 2 workers, memory, bytes/sample.

Inputs (all real files from ../shared/data):

* ``recordings``: the whole INTERACTION raw-recording corpus (``interaction_recordings``: 54
  recordings at 5 locations, ~61,000 targets; official validation list);
* ``cases``: INTERACTION case files (the sample ``train``/``val`` files repeated with new case
  ids until ``--case-samples`` targets, as bench_data.py builds them);
* ``argoverse``: Argoverse 1 forecasting CSVs (the 49 real sequences linked under
  ``--argoverse-scenarios`` names, as bench_data.py builds them).

On a machine shared with other jobs use ``--repeat N`` (the fastest of N runs is kept; all
rates are recorded) and read ``samples_per_cpu_s`` next to the wall-clock rates.

Each prep runs in a fresh child process (``--workers 1`` in-process, ``--workers 2`` a spawn
pool), so its peak RSS is one prep's: ``peak_rss_mb_worker`` is the largest worker's (the
process itself with 1 worker). Figures per run: samples, wall seconds, ``samples_per_s``
(what ``gneva prep`` prints: samples of the run / time of the work units, map loading
included), ``samples_per_s_wall`` (whole command), ``cpu_s`` (all processes) and
``samples_per_cpu_s`` (per-worker throughput that does not depend on other load on the
machine), bytes per sample of the shards and of the whole cache.

    POLARS_MAX_THREADS=1 OMP_NUM_THREADS=1 python bench/bench_prep_corpus.py \\
        --work /tmp/gneva_caches/bench --json prep_corpus.json
    # before / after: the same runs with another checkout's code (e.g. `git archive` of a commit)
    python bench/bench_prep_corpus.py --code /tmp/gneva_before --work /tmp/gneva_caches/bench_b
    # where the time goes (one worker, in-process, cProfile sorted by own time)
    python bench/bench_prep_corpus.py --profile recordings --limit 8

Not a test.
"""

from __future__ import annotations

import argparse
import cProfile
import json
import os
import pstats
import resource
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

from _common import SHARED, add_child_prep_args, cache_bytes, print_runs, timed_child_prep

TARGETS = {
    "interaction_samples_per_s_per_worker": 2000.0,
    "argoverse_samples_per_s_per_worker": 500.0,
}
#: The columns of the summary table (floats shown rounded, wall_s to 0.1 s).
COLUMNS = (
    "input", "workers", "samples", "wall_s", "samples_per_s", "samples_per_cpu_s",
    "peak_rss_mb_worker", "peak_rss_mb_main", "shard_bytes_per_sample", "cache_bytes_per_sample",
)  # fmt: skip


def _raw_inputs(work: Path, data: Path, case_samples: int, av_scenarios: int) -> dict[str, Path]:
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from bench_data import build_argoverse_raw, build_interaction_raw

    raws = {"recordings": data / "interaction_recordings"}
    # the sample case files hold 964 targets (train + val) per copy
    raws["cases"] = build_interaction_raw(work, max(1, -(-case_samples // 964)))
    raws["argoverse"] = build_argoverse_raw(work, av_scenarios)
    return raws


def _dataset(name: str) -> str:
    return "argoverse" if name == "argoverse" else "interaction"


def child_prep(args: argparse.Namespace) -> None:
    """Runs in a fresh process: one prep, then its figures as one JSON line."""
    rep, wall = timed_child_prep(args, limit=args.limit)
    me = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime
    peak_main = me.ru_maxrss / 1024
    peak_worker = kids.ru_maxrss / 1024 if args.workers > 1 else peak_main
    print(
        json.dumps(
            {
                "samples": rep.samples_written,
                "wall_s": wall,
                "samples_per_s": rep.samples_per_s,
                "samples_per_s_wall": rep.samples_written / wall,
                "cpu_s": cpu,
                "samples_per_cpu_s": rep.samples_written / cpu,
                "peak_rss_mb_main": peak_main,
                "peak_rss_mb_worker": peak_worker,
                "rejected": rep.inputs_rejected + rep.scenarios_rejected,
                "gneva_data": str(Path(sys.modules["gneva_data"].__file__ or "").parent),
            }
        )
    )


def run_prep(
    name: str, raw: Path, out: Path, workers: int, args: argparse.Namespace
) -> dict[str, Any]:
    if out.exists():
        shutil.rmtree(out)
    cmd = [
        sys.executable, __file__, "--child-prep", "--dataset", _dataset(name), "--raw", str(raw),
        "--out", str(out), "--workers", str(workers), "--map-radius-m", str(args.map_radius_m),
    ]  # fmt: skip
    if args.limit is not None:
        cmd += ["--limit", str(args.limit)]
    env = dict(os.environ, POLARS_MAX_THREADS="1", OMP_NUM_THREADS="1")
    if args.code is not None:
        env["PYTHONPATH"] = str(args.code)
    res = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
    if res.returncode != 0:
        sys.exit(f"prep of {name} failed:\n{res.stderr[-3000:]}")
    row: dict[str, Any] = {"input": name, "workers": workers}
    row.update(json.loads(res.stdout.strip().splitlines()[-1]))
    row.update(cache_bytes(out))
    return row


def profile(name: str, raw: Path, out: Path, args: argparse.Namespace) -> None:
    from gneva_data.cache.prep import prep

    if out.exists():
        shutil.rmtree(out)
    prof = cProfile.Profile()
    prof.enable()
    rep = prep(
        _dataset(name), raw, out, workers=1, progress=False, limit=args.limit,
        map_radius_m=args.map_radius_m,
    )  # fmt: skip
    prof.disable()
    print(f"{name}: {rep.samples_written} samples")
    pstats.Stats(prof).sort_stats("tottime").print_stats(args.profile_rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=SHARED, help="the shared data folder")
    ap.add_argument("--work", type=Path, default=Path("/tmp/gneva_caches/bench_prep"))
    ap.add_argument("--inputs", default="recordings,cases,argoverse")
    ap.add_argument("--workers-list", default="1,2", help="worker counts to run")
    ap.add_argument("--case-samples", type=int, default=20_000)
    ap.add_argument("--argoverse-scenarios", type=int, default=10_000)
    ap.add_argument("--map-radius-m", type=float, default=50.0)
    ap.add_argument("--limit", type=int, default=None, help="first N input files only")
    ap.add_argument("--repeat", type=int, default=1, help="runs per figure; the fastest is kept")
    ap.add_argument("--code", type=Path, default=None, help="run another checkout's gneva_data")
    ap.add_argument("--profile", default=None, help="cProfile one input (1 worker) instead")
    ap.add_argument("--profile-rows", type=int, default=30)
    ap.add_argument("--json", type=Path, default=None, help="where to write the figures")
    add_child_prep_args(ap)  # child mode (internal)
    args = ap.parse_args()
    if args.child_prep:
        child_prep(args)
        return
    if not (args.data / "interaction_recordings").is_dir():
        sys.exit(f"real data not found at {args.data}")
    work: Path = args.work
    work.mkdir(parents=True, exist_ok=True)
    names = [n.strip() for n in args.inputs.split(",") if n.strip()]
    raws = _raw_inputs(work, args.data, args.case_samples, args.argoverse_scenarios)
    if args.profile is not None:
        profile(args.profile, raws[args.profile], work / "profile_cache", args)
        return
    results: dict[str, Any] = {"targets": TARGETS, "code": str(args.code or "this"), "runs": []}
    for name in names:
        for w in (int(x) for x in args.workers_list.split(",")):
            tries = [
                run_prep(name, raws[name], work / f"cache_{name}_w{w}", w, args)
                for _ in range(args.repeat)
            ]
            row = max(tries, key=lambda r: r["samples_per_s"])  # the least disturbed run
            row["samples_per_s_all"] = [round(r["samples_per_s"]) for r in tries]
            row["samples_per_cpu_s_all"] = [round(r["samples_per_cpu_s"]) for r in tries]
            row["load_avg_1min"] = os.getloadavg()[0]
            results["runs"].append(row)
            print(json.dumps(row), flush=True)
    print_runs(
        results,
        COLUMNS,
        args.json,
        targets_label="targets per worker",
        formats={"wall_s": "{:.1f}"},
    )


if __name__ == "__main__":
    main()
