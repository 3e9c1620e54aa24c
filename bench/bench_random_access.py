"""Random and sequential ``GnevaDataset.__getitem__`` speed, side by side (issue 21).

Measures, on one thread, in fresh child processes:

* ``random``: ``ds[i]`` for ``--reads`` seeded random indices; ``sequential``: ``ds[i]`` in
  (shard, position) order. ``warm``: the files are in the page cache and the readers open
  (after one untimed pass); ``cold``: a fresh process right after the cache's shard files
  were evicted from the page cache (``posix_fadvise(DONTNEED)`` on a private copy; the
  corpus cache is copied first, it is never written to).
* on a cache of the shared INTERACTION case files repeated ``--copies`` times (5: 4,820
  targets, prepared here by each checkout) and on ``--corpus`` (read-only, copied for cold);
* for every checkout given (``--before DIR``: a ``git archive`` of the old commit; this
  checkout is ``after``), runs interleaved before / after so that load drifting over the
  minutes hits both; medians of ``--repeats`` runs of wall-clock and of CPU (process) time;
* ``--chunk-sweep 0,16384,...``: the case-file cache re-chunked with each MCAP chunk size
  (same payloads, same positions): random / sequential reads/s and shard bytes per sample;
* ``--prep``: the whole ``gneva prep`` process (CLI, one worker) on the case files, per
  checkout, samples/s;
* with ``--peers-python PY`` (a Python with trajdata, the ``peers`` extra, in its own venv):
  trajdata's ``UnifiedDataset`` on the same case files in the same run (its prep, random and
  sequential ``__getitem__`` over ``--peer-reads`` x ``--peer-repeats`` reads, its cache bytes
  per sample) and the ratios gneva / trajdata. trajdata reads a data dir of links to the same
  case files and to the ``.osm`` maps Lanelet2 loads (:func:`build_peer_raw`: it caches every
  map it finds and the shared TC_BGR_Intersection_VA.osm is refused); the output names the
  files each side read and what was left out. Agent-centric with 0.9 s history (10 steps
  with the current one, gneva's H) and 3 s future, trajdata makes a sample of every agent
  with a full history and future (more than the case files' 4,820 targets): per-sample
  figures compare.

    OMP_NUM_THREADS=1 nice -n 15 python bench/bench_random_access.py --work /tmp/gneva-ra \\
        --before /tmp/perf-before --corpus /work/caches/corpus --chunk-sweep 0,16384,65536 \\
        --prep --peers-python /tmp/peers/bin/python --json ra.json

Not a test; needs ../shared/data. On a shared machine compare only rows of the same run;
``cpu_per_s`` (reads per CPU second of the reading process) is what load changes least.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from _common import print_table, write_json

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
#: The issue's targets (reads per second, one thread, warm).
TARGETS = {
    "case_files_random_warm_per_s": 10_000.0,
    "corpus_random_warm_per_s": 5_000.0,
    "prep_samples_per_s": 1_300.0,
}

# One child: a fresh process with one checkout first on sys.path. argv: code root, cache,
# reads, repeats, seed, cold (1 / 0). With cold, the first pass of each mode runs on files
# the parent evicted from the page cache (random first, then sequential on other shards'
# pages: the sequential cold pass starts where the random one did not read much). Then the
# shard files are read into the page cache and ``repeats`` warm passes of each mode are
# timed. Prints JSON.
_READ_CHILD = r"""
import json, pathlib, sys, time
sys.path.insert(0, sys.argv[1])
import numpy as np
import gneva_data
from gneva_data.dataset import GnevaDataset
assert gneva_data.__file__.startswith(sys.argv[1]), gneva_data.__file__
cache = sys.argv[2]
reads, repeats, seed, cold = map(int, sys.argv[3:7])
ds = GnevaDataset(cache)
n = len(ds)
rng = np.random.default_rng(seed)
storage = np.lexsort((ds.index["position"].to_numpy(), ds.index["shard"].to_numpy()))
def indices(mode, rep):
    if mode == "random":
        return [int(i) for i in rng.integers(0, n, reads)]
    start = (rep * reads) % max(1, n - reads) if n > reads else 0
    return [int(i) for i in storage[start:start + reads]]
def timed(idx):
    t0, c0 = time.perf_counter(), time.process_time()
    for i in idx:
        ds[i]
    return len(idx) / (time.perf_counter() - t0), len(idx) / max(time.process_time() - c0, 1e-9)
out = {"samples": n}
if cold:
    for mode, rep in (("random", 0), ("sequential", n // (2 * reads) if n > 2 * reads else 0)):
        w, c = timed(indices(mode, rep))
        out[f"cold_{mode}"] = {"per_s": w, "cpu_per_s": c, "all_per_s": [round(w)]}
for f in sorted(pathlib.Path(cache, "shards").iterdir()):  # warm: files in the page cache
    f.read_bytes()
timed(indices("random", 0)[:500])
for mode in ("random", "sequential"):
    runs = [timed(indices(mode, rep)) for rep in range(repeats)]
    out[f"warm_{mode}"] = {"per_s": float(np.median([w for w, _ in runs])),
                           "cpu_per_s": float(np.median([c for _, c in runs])),
                           "all_per_s": [round(w) for w, _ in runs]}
print(json.dumps(out))
"""

# trajdata on the same raw case files (argv: raw root, trajdata cache, reads, repeats, seed).
_TRAJDATA_CHILD = r"""
import json, sys, time, os
import numpy as np
raw, cache, reads, repeats, seed = sys.argv[1], sys.argv[2], *map(int, sys.argv[3:6])
# trajdata 1.4.0 uses aliases NumPy 2.0 removed (np.string_ in its data index): the same types
for old, new in (("string_", "bytes_"), ("unicode_", "str_"), ("float_", "float64"),
                 ("complex_", "complex128"), ("NaN", "nan"), ("Inf", "inf")):
    if old not in np.__dict__:
        setattr(np, old, getattr(np, new))
from trajdata import UnifiedDataset
t0 = time.perf_counter()
ds = UnifiedDataset(
    desired_data=["interaction_multi-train", "interaction_multi-val"],
    data_dirs={"interaction_multi": raw},
    cache_location=cache, centric="agent", history_sec=(0.9, 0.9), future_sec=(3.0, 3.0),
    incl_vector_map=True, vector_map_params={"incl_road_lanes": True, "incl_road_areas": False,
    "incl_ped_crosswalks": False, "incl_ped_walkways": False, "collate": False},
    num_workers=0, verbose=False,
)
prep_s = time.perf_counter() - t0
n = len(ds)
rng = np.random.default_rng(seed)
out = {"samples": n, "prep_s": prep_s, "prep_per_s": n / prep_s}
for mode in ("random", "sequential"):
    walls, cpus = [], []
    for rep in range(repeats):
        idx = rng.integers(0, n, reads) if mode == "random" else range(rep * reads % max(1, n - reads), rep * reads % max(1, n - reads) + min(reads, n))
        idx = [int(i) for i in idx]
        t0, c0 = time.perf_counter(), time.process_time()
        for i in idx:
            ds[i]
        walls.append(len(idx) / (time.perf_counter() - t0))
        cpus.append(len(idx) / max(time.process_time() - c0, 1e-9))
    out[mode] = {"per_s": float(np.median(walls)), "cpu_per_s": float(np.median(cpus))}
size = sum(os.path.getsize(os.path.join(d, f)) for d, _, fs in os.walk(cache) for f in fs)
out["bytes_per_sample"] = size / max(n, 1)
import pathlib
out["files_read"] = sorted(str(p.relative_to(raw)) for p in pathlib.Path(raw).glob("**/*.csv"))
out["maps_cached"] = len(list(pathlib.Path(raw).glob("**/*.osm")))  # what its loader globs
print(json.dumps(out))
"""

# Loads each .osm in argv with lanelet2 as trajdata's INTERACTION loader does (strict
# ``lanelet2.io.load``, UTM projector at (0, 0)); prints {path: "" or the first error}.
_LANELET2_CHECK = r"""
import json, sys
import lanelet2
proj = lanelet2.projection.UtmProjector(lanelet2.io.Origin(0.0, 0.0))
out = {}
for path in sys.argv[1:]:
    try:
        lanelet2.io.load(path, proj)
        out[path] = ""
    except RuntimeError as e:
        lines = [x.strip(" \t-") for x in str(e).splitlines() if x.strip()]
        out[path] = "; ".join(lines[1:3] or lines[:1])
print(json.dumps(out))
"""


def _env() -> dict[str, str]:
    return {**os.environ, "OMP_NUM_THREADS": "1", "POLARS_MAX_THREADS": "1", "MKL_NUM_THREADS": "1"}


def _child(argv: list[str], what: str) -> dict[str, Any]:
    done = subprocess.run(argv, capture_output=True, text=True, env=_env(), check=False)
    if done.returncode:
        raise SystemExit(f"{what} failed:\n{done.stderr[-4000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])  # type: ignore[no-any-return]


def evict(folder: Path) -> None:
    """Drop the page-cache pages of every file under ``folder`` (fsync first, then DONTNEED)."""
    for p in folder.rglob("*"):
        if p.is_file():
            fd = os.open(p, os.O_RDONLY)
            try:
                os.fsync(fd)
                os.posix_fadvise(fd, 0, 0, os.POSIX_FADV_DONTNEED)
            finally:
                os.close(fd)


def read_rates(
    code: Path, cache: Path, *, reads: int, repeats: int, seed: int, cold: bool
) -> dict[str, Any]:
    """One child's reads/s (:data:`_READ_CHILD`); cold: ``cache``'s shards evicted first."""
    if cold:
        evict(cache / "shards")
    argv = [sys.executable, "-c", _READ_CHILD, str(code), str(cache), str(reads)]
    argv += [str(repeats), str(seed), str(int(cold))]
    return _child(argv, f"reads with {code} on {cache}")


def build_case_raw(work: Path, copies: int) -> Path:
    """The shared INTERACTION case files repeated ``copies`` times (bench_data's builder)."""
    raw = work / f"case_files_x{copies}"  # dense case ids (raw_interaction_x*: older ones)
    if not (raw / "train").is_dir():
        sys.path.insert(0, str(HERE))
        from bench_data import build_interaction_raw

        built = build_interaction_raw(work / "tmp_raw", copies)
        maps = built / "maps"
        target = maps.resolve()
        maps.unlink()  # a real folder: trajdata's glob("**/*.osm") does not follow links
        shutil.copytree(target, maps)
        shutil.move(str(built), raw)
    return raw


def case_file_locations(raw: Path) -> dict[str, list[Path]]:
    """The case files of ``raw`` (``<split>/<LOCATION>_<split>.csv``) by location."""
    out: dict[str, list[Path]] = {}
    for f in sorted(raw.glob("*/*.csv")):
        out.setdefault(f.stem.rsplit("_", 1)[0], []).append(f)
    return out


def gneva_files_read(raw: Path) -> list[str]:
    """What gneva's INTERACTION adapter reads for the case files: them, and one map each.

    Its ``map_format="auto"`` takes ``maps/<LOCATION>.osm_xy`` where present, else ``.osm``.
    """
    files = []
    for loc, csvs in case_file_locations(raw).items():
        files += [str(f.relative_to(raw)) for f in csvs]
        xy = raw / "maps" / f"{loc}.osm_xy"
        files.append(str((xy if xy.is_file() else xy.with_suffix(".osm")).relative_to(raw)))
    return sorted(files)


def build_peer_raw(raw: Path, work: Path, peers_python: str) -> tuple[Path, dict[str, Any]]:
    """trajdata's data dir: the same case files and the ``.osm`` maps Lanelet2 loads (links).

    trajdata's INTERACTION loader caches every ``**/*.osm`` under its data dir with Lanelet2
    and then needs the map of each location it knows (all 18 of the dataset's), so one map it
    cannot parse stops it: ``TC_BGR_Intersection_VA.osm`` of the shared maps (a location
    trajdata 1.4.0 does not know, not used by the case files) is refused ("Lanelet has not
    exactly one left border"). Each map is loaded once with Lanelet2 first, as trajdata
    does; a refused map is left out (and reported), and so are the case files of its
    location (gneva still reads them: compare the sample counts).

    Returns:
        The folder, and ``{"left_out": {file: reason}}``.
    """
    peer = work / "trajdata_raw"
    shutil.rmtree(peer, ignore_errors=True)
    maps = sorted((raw / "maps").glob("*.osm"))
    check = _child([peers_python, "-c", _LANELET2_CHECK, *(str(m) for m in maps)], "lanelet2")
    left_out = {str(m.relative_to(raw)): check[str(m)] for m in maps if check.get(str(m))}
    keep = [m for m in maps if not check.get(str(m))]
    for loc, csvs in case_file_locations(raw).items():
        if raw / "maps" / f"{loc}.osm" in keep:
            keep += csvs
        else:
            left_out.update({str(f.relative_to(raw)): f"no usable maps/{loc}.osm" for f in csvs})
    for src in keep:
        dst = peer / src.relative_to(raw)
        dst.parent.mkdir(parents=True, exist_ok=True)
        try:
            os.link(src, dst)
        except OSError:  # another file system, or no right to link: a copy
            shutil.copyfile(src, dst)
    return peer, {"left_out": left_out}


def prep_cli(code: Path, raw: Path, out: Path) -> dict[str, float]:
    """The whole ``gneva prep`` process of ``code`` (CLI, one worker): samples/s, wall s."""
    shutil.rmtree(out, ignore_errors=True)
    env = {**_env(), "PYTHONPATH": str(code)}
    argv = [sys.executable, "-m", "gneva_cli.main", "prep", "--dataset", "interaction"]
    argv += ["--raw", str(raw), "--out", str(out), "--workers", "1", "--no-progress"]
    t0, c0 = time.perf_counter(), resource.getrusage(resource.RUSAGE_CHILDREN)
    done = subprocess.run(argv, capture_output=True, text=True, env=env, cwd=code, check=False)
    wall = time.perf_counter() - t0
    c1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (c1.ru_utime - c0.ru_utime) + (c1.ru_stime - c0.ru_stime)
    if done.returncode:
        raise SystemExit(f"prep with {code} failed:\n{done.stderr[-4000:]}")
    n = int(_child([sys.executable, "-c", _COUNT, str(out)], "count"))  # type: ignore[call-overload]
    return {"samples": n, "wall_s": wall, "per_s": n / wall, "cpu_per_s": n / cpu}


_COUNT = "import sys, pyarrow.parquet as pq; print(pq.read_metadata(sys.argv[1] + '/index.parquet').num_rows)"


def rechunk(src: Path, dst: Path, chunk_bytes: int) -> float:
    """A copy of cache ``src`` whose MCAP shards have ``chunk_bytes`` chunks; shard bytes/sample.

    Same payloads at the same positions (the index stays valid; the manifest's shard
    checksums do not, so the copy is for reading benchmarks only).
    """
    from gneva_data.cache import shards
    from gneva_data.cache.codec import (
        MESSAGE_ENCODING,
        SCHEMA_ENCODING,
        SCHEMA_NAME,
        SCHEMA_VERSION,
        schema_json,
    )
    from gneva_data.cache.shards import TOPIC, McapFileWriter, ShardReader

    shutil.rmtree(dst, ignore_errors=True)
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns("*.mcap"))
    total = samples = 0
    for shard in sorted((src / "shards").glob("*.mcap")):
        out = dst / "shards" / shard.name
        with ShardReader(shard) as r, open(out, "wb") as f:
            w = McapFileWriter(
                f,
                chunk_bytes=chunk_bytes,
                library="gneva",
                schema=(SCHEMA_NAME, SCHEMA_ENCODING, schema_json()),
                channel=(TOPIC, MESSAGE_ENCODING, {"schema_version": str(SCHEMA_VERSION)}),
                level=getattr(shards, "MCAP_ZSTD_LEVEL", 3),  # what this checkout's prep writes
            )
            for p in range(len(r)):
                w.add(p, r.read_payload(p))
            w.finish()
            samples += len(r)
        total += out.stat().st_size
    return total / max(samples, 1)


def shard_bytes_per_sample(cache: Path) -> float:
    files = list((cache / "shards").glob("*"))
    n = int(_child([sys.executable, "-c", _COUNT, str(cache)], "count"))  # type: ignore[call-overload]
    return sum(p.stat().st_size for p in files) / max(n, 1)


def main() -> None:
    """Run the measurements and print the tables."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--work", type=Path, default=Path("/tmp/gneva-bench-ra"))
    parser.add_argument("--before", type=Path, default=None, help="the old checkout's root")
    parser.add_argument("--corpus", type=Path, default=None, help="a prepared cache (read only)")
    parser.add_argument("--copies", type=int, default=5)
    parser.add_argument("--reads", type=int, default=1000)
    parser.add_argument("--repeats", type=int, default=5, help="timed passes per child")
    parser.add_argument("--rounds", type=int, default=3, help="interleaved children per case")
    parser.add_argument("--chunk-sweep", default="", help="MCAP chunk bytes, e.g. 0,16384")
    parser.add_argument("--prep", action="store_true", help="also time gneva prep (CLI)")
    parser.add_argument("--no-cold", action="store_true")
    parser.add_argument(
        "--peers-python",
        default="/tmp/peers/bin/python",
        help="a Python with trajdata (default /tmp/peers/bin/python; skipped when absent)",
    )
    parser.add_argument(
        "--peer-reads", type=int, default=300, help="trajdata reads per timed pass (~125/s)"
    )
    parser.add_argument("--peer-repeats", type=int, default=3, help="trajdata passes per mode")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    work: Path = args.work
    work.mkdir(parents=True, exist_ok=True)
    codes = {"after": ROOT}
    if args.before is not None:
        codes = {"before": args.before.resolve(), "after": ROOT}
    raw = build_case_raw(work, args.copies)
    results: dict[str, Any] = {"targets": TARGETS, "codes": {k: str(v) for k, v in codes.items()}}

    # caches of the case files, each prepared by its own checkout (and prep timed)
    prep_rows: list[dict[str, Any]] = []
    caches: dict[str, Path] = {}
    for rnd in range(args.rounds if args.prep else 1):
        for name in codes if rnd % 2 == 0 else reversed(list(codes)):
            out = work / f"cache_{name}"
            r = prep_cli(codes[name], raw, out)
            prep_rows.append({"code": name, **r})
            caches[name] = out
            print(f"prep {name}: {r['samples']} samples {r['per_s']:.0f}/s", flush=True)
    if args.prep:
        results["prep"] = {
            name: {
                "median_per_s": statistics.median(
                    r["per_s"] for r in prep_rows if r["code"] == name
                ),
                "median_cpu_per_s": statistics.median(
                    r["cpu_per_s"] for r in prep_rows if r["code"] == name
                ),
                "all_per_s": [round(r["per_s"]) for r in prep_rows if r["code"] == name],
                "samples": prep_rows[-1]["samples"],
            }
            for name in codes
        }

    cases: list[tuple[str, str, Path]] = [(name, "case files", caches[name]) for name in codes]
    if "before" in codes:  # the new reader on the old chunking (what the corpus cache is)
        cases.append(("after", "case files, before's chunking", caches["before"]))
    corpus_copy: Path | None = None
    if args.corpus is not None:
        cases += [(name, "corpus", args.corpus) for name in codes]
        if not args.no_cold:
            corpus_copy = work / "corpus_copy"
            if not (corpus_copy / "index.parquet").is_file():
                shutil.copytree(args.corpus, corpus_copy, dirs_exist_ok=True)
    rows: list[dict[str, Any]] = []
    for name, label, cache in cases:
        cold = not args.no_cold
        target = cache
        if label == "corpus" and cold:
            target = corpus_copy if corpus_copy is not None else cache
        runs = [
            read_rates(codes[name], target, reads=args.reads, repeats=args.repeats,
                       seed=args.seed + k, cold=cold)
            for k in range(args.rounds)
        ]  # fmt: skip
        for key in [k for k in runs[0] if k != "samples"]:
            temp, mode = key.split("_")
            row = {
                "cache": label, "code": name, "temp": temp, "mode": mode,
                "per_s": statistics.median(r[key]["per_s"] for r in runs),
                "cpu_per_s": statistics.median(r[key]["cpu_per_s"] for r in runs),
                "runs": [x for r in runs for x in r[key]["all_per_s"]],
            }  # fmt: skip
            rows.append(row)
            print(row, flush=True)
    results["reads"] = rows
    print("\n## reads (medians; per_s = wall, cpu_per_s = per CPU second of the reader)")
    print_table(rows, ["cache", "code", "temp", "mode", "per_s", "cpu_per_s", "runs"])

    sweep: list[dict[str, Any]] = []
    if args.chunk_sweep:
        src = caches["after"]
        for cb in [int(x) for x in args.chunk_sweep.split(",")]:
            dst = work / f"sweep_{cb}"
            bps = rechunk(src, dst, cb)
            row: dict[str, Any] = {"chunk_bytes": cb, "shard_bytes_per_sample": bps}
            runs = [
                read_rates(ROOT, dst, reads=args.reads, repeats=args.repeats,
                           seed=args.seed + k, cold=False)
                for k in range(args.rounds)
            ]  # fmt: skip
            for mode in ("random", "sequential"):
                key = f"warm_{mode}"
                row[f"{mode}_per_s"] = statistics.median(r[key]["per_s"] for r in runs)
                row[f"{mode}_cpu_per_s"] = statistics.median(r[key]["cpu_per_s"] for r in runs)
            sweep.append(row)
            print(row, flush=True)
        results["chunk_sweep"] = sweep
        print("\n## chunk size trade-off (this checkout's reader, warm, case files)")
        print_table(sweep, ["chunk_bytes", "shard_bytes_per_sample", "random_per_s",
                            "random_cpu_per_s", "sequential_per_s", "sequential_cpu_per_s"])  # fmt: skip

    has_trajdata = bool(args.peers_python) and Path(args.peers_python).exists()
    if has_trajdata:
        probe = subprocess.run(
            [args.peers_python, "-c", "import trajdata"], capture_output=True, check=False
        )
        has_trajdata = probe.returncode == 0
    if not has_trajdata:
        print("\ntrajdata not installed: ratios skipped")
        results["trajdata"] = "not installed"
    results["gneva_files_read"] = gneva_files_read(raw)
    if has_trajdata:
        tcache = work / "trajdata_cache"
        shutil.rmtree(tcache, ignore_errors=True)
        peer_raw, peer_info = build_peer_raw(raw, work, args.peers_python)
        results["trajdata_left_out"] = peer_info["left_out"]
        argv = [args.peers_python, "-c", _TRAJDATA_CHILD, str(peer_raw), str(tcache)]
        argv += [str(args.peer_reads), str(args.peer_repeats), str(args.seed)]
        try:
            t = _child(argv, "trajdata")
        except SystemExit as e:  # report why, keep the other figures
            print(f"\ntrajdata could not be measured: {e}")
            results["trajdata_error"] = str(e)[-2000:]
            write_json(args.json, results)
            return
        results["trajdata"] = t
        mine = {(r["cache"], r["code"], r["temp"], r["mode"]): r for r in rows}
        ratios = []
        for mode in ("random", "sequential"):
            g = mine[("case files", "after", "warm", mode)]
            ratios.append({"figure": f"{mode} __getitem__/s (warm)", "gneva": g["per_s"],
                           "trajdata": t[mode]["per_s"], "ratio": g["per_s"] / t[mode]["per_s"]})  # fmt: skip
        if args.prep:
            g_prep = results["prep"]["after"]["median_per_s"]
            ratios.append({"figure": "prep samples/s", "gneva": g_prep,
                           "trajdata": t["prep_per_s"], "ratio": g_prep / t["prep_per_s"]})  # fmt: skip
        g_bytes = shard_bytes_per_sample(caches["after"])
        ratios.append({"figure": "cache bytes/sample", "gneva": g_bytes,
                       "trajdata": t["bytes_per_sample"], "ratio": g_bytes / t["bytes_per_sample"]})  # fmt: skip
        results["ratios"] = ratios
        print(
            f"\n## gneva (after) / trajdata, same files, same run (gneva: "
            f"{results['prep']['after']['samples'] if args.prep else '?'} samples, trajdata: "
            f"{t['samples']} samples; trajdata {args.peer_reads} reads x {args.peer_repeats} "
            "passes per mode)"
        )
        print_table(ratios, ["figure", "gneva", "trajdata", "ratio"], {"ratio": "{:.2f}"})
        print(f"gneva read ({raw}): {', '.join(results['gneva_files_read'])}")
        print(
            f"trajdata read ({peer_raw}): {', '.join(t['files_read'])}, and cached all "
            f"{t['maps_cached']} maps/*.osm there (its loader caches every map it finds)"
        )
        for name, why in peer_info["left_out"].items():
            print(f"left out for trajdata: {name} ({why})")
    if args.prep:
        print("\n## gneva prep (whole CLI process, one worker), medians")
        print_table([{"code": k, **v} for k, v in results["prep"].items()],
                    ["code", "samples", "median_per_s", "median_cpu_per_s", "all_per_s"])  # fmt: skip
    write_json(args.json, results)


if __name__ == "__main__":
    main()
