"""Write a large synthetic Argoverse 1 (and optionally INTERACTION) tree for benchmarks.

Usage::

    python bench/make_synth_bench.py --num 200000 --out /tmp/gneva_synth_bench
    python bench/make_synth_bench.py --num 20000            # into a fresh temporary folder

The output is never meant to be committed: by default it goes to a new folder under the
system temporary directory. Prints the folder, the number of files and the seconds taken.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

from gneva_data.synth import SCENES, write_argoverse1, write_interaction


def main(argv: list[str] | None = None) -> int:
    """Parse arguments, write the synthetic tree, print timings."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--num", type=int, default=20_000, help="Argoverse scenarios (default 20000)")
    ap.add_argument("--out", type=Path, default=None, help="output folder (default: new temp dir)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--interaction-vehicles",
        type=int,
        default=0,
        help="also write an INTERACTION root with this many vehicles per location (0: none)",
    )
    ap.add_argument("--no-truth", action="store_true", help="skip synth_truth.json (Argoverse)")
    args = ap.parse_args(argv)
    out = args.out or Path(tempfile.mkdtemp(prefix="gneva_synth_bench_"))
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    write_argoverse1(
        out / "argoverse1", num_scenarios=args.num, seed=args.seed, write_truth=not args.no_truth
    )
    t1 = time.perf_counter()
    print(f"argoverse1: {args.num} scenarios in {t1 - t0:.1f} s -> {out / 'argoverse1'}")
    if args.interaction_vehicles > 0:
        write_interaction(
            out / "interaction",
            scenes=SCENES,
            num_vehicles=args.interaction_vehicles,
            seed=args.seed,
        )
        t2 = time.perf_counter()
        print(
            f"interaction: {args.interaction_vehicles} vehicles x {len(SCENES)} locations in "
            f"{t2 - t1:.1f} s -> {out / 'interaction'}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
