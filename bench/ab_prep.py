"""Prep speed of two checkouts, interleaved: the fair before / after on a noisy machine.

Each run is a fresh child process that puts one checkout's ``gneva_data`` first on
``sys.path`` and preps the INTERACTION recording corpus (``interaction_recordings``) with one
worker, in-process. Runs alternate old/new, new/old, ... so that load drifting over the
minutes hits both equally; the medians are printed (and written with ``--json``).

    POLARS_MAX_THREADS=1 OMP_NUM_THREADS=1 python bench/ab_prep.py \\
        --old /tmp/gneva_before --repeat 6 --json ab_prep.json
    # the old checkout: e.g. `git worktree add /tmp/gneva_before <commit>`

Not a test.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
from pathlib import Path

from _common import SHARED, write_json

_CHILD = r"""
import sys, time
sys.path.insert(0, sys.argv[1])
import gneva_data
from gneva_data.cache.prep import prep
assert gneva_data.__file__.startswith(sys.argv[1]), gneva_data.__file__
t0 = time.perf_counter()
r = prep("interaction", sys.argv[2], sys.argv[3], workers=1, progress=False,
         limit=int(sys.argv[4]) or None)
print(r.samples_written, time.perf_counter() - t0, time.process_time())
"""


def _run(code: Path, raw: Path, out: Path, limit: int) -> tuple[int, float, float]:
    """One prep in a child process: (samples, wall s, CPU s)."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "POLARS_MAX_THREADS": "1"}
    done = subprocess.run(
        [sys.executable, "-c", _CHILD, str(code), str(raw), str(out), str(limit)],
        capture_output=True,
        text=True,
        env=env,
        check=False,
    )
    if done.returncode:
        raise SystemExit(f"prep with {code} failed:\n{done.stderr[-3000:]}")
    n, wall, cpu = done.stdout.split()[-3:]
    return int(n), float(wall), float(cpu)


def main() -> None:
    """Run the interleaved prep runs and print the medians."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--old", type=Path, required=True, help="the other checkout's root")
    parser.add_argument("--new", type=Path, default=Path(__file__).resolve().parents[1])
    parser.add_argument("--raw", type=Path, default=SHARED / "interaction_recordings")
    parser.add_argument("--work", type=Path, default=Path("/tmp/gneva_caches/ab_prep"))
    parser.add_argument("--repeat", type=int, default=6, help="runs per checkout")
    parser.add_argument("--limit", type=int, default=0, help="first N recordings (0: all)")
    parser.add_argument("--json", type=Path, default=None, help="where to write the figures")
    args = parser.parse_args()
    codes = {"old": args.old.resolve(), "new": args.new.resolve()}
    runs: dict[str, list[tuple[int, float, float]]] = {"old": [], "new": []}
    for rep in range(args.repeat):
        for name in ("old", "new") if rep % 2 == 0 else ("new", "old"):
            out = args.work / f"{name}_{rep}"
            runs[name].append(_run(codes[name], args.raw, out, args.limit))
            n, wall, cpu = runs[name][-1]
            print(f"{name} {n} samples {wall:.1f} s wall {cpu:.1f} s CPU", flush=True)
            subprocess.run(["rm", "-rf", str(out)], check=True)
    figures = {
        name: {
            "code": str(codes[name]),
            "median_samples_per_s": statistics.median(n / w for n, w, _ in r),
            "median_cpu_s": statistics.median(c for *_, c in r),
            "wall_s_all": [round(w, 2) for _, w, _ in r],
        }
        for name, r in runs.items()
    }
    for name, f in figures.items():
        print(
            f"{name}: median {f['median_samples_per_s']:.0f} samples/s, "
            f"median {f['median_cpu_s']:.1f} CPU s, wall {f['wall_s_all']}"
        )
    write_json(args.json, figures)


if __name__ == "__main__":
    main()
