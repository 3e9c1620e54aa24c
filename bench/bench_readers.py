"""Reader benchmark: raw-file reading, map loading and sample building, timed separately.

Times, on the real sample data in ../shared/data (single process; set POLARS_MAX_THREADS=1
and pin with ``taskset -c 0`` for per-worker figures):

* reading all Argoverse 1 forecasting CSVs (``read_forecasting_csv``) and all INTERACTION
  case files of ``train`` + ``val`` (``InteractionAdapter.read``), maps excluded;
* loading each map (Argoverse city XML; INTERACTION location ``.osm`` and ``.osm_xy``),
  map index (STRtree) included;
* building samples (``complete_kinematics`` + ``build_sample`` at ``--radius-m``).

    POLARS_MAX_THREADS=1 taskset -c 0 python bench/bench_readers.py --repeat 3

Not a test. Prints one table; ``--json`` also writes the figures.
"""

from __future__ import annotations

import argparse
import statistics
import sys
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

from _common import SHARED, print_rows, timed_runs, write_json


def _best(fn: Callable[[], Any], repeat: int) -> tuple[float, float, Any]:
    """(best seconds, median seconds, last result) of ``repeat`` runs of ``fn``."""
    times, out = timed_runs(fn, repeat)
    return min(times), statistics.median(times), out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=SHARED, help="the shared data folder")
    ap.add_argument("--repeat", type=int, default=3, help="runs per measurement (best is shown)")
    ap.add_argument("--radius-m", type=float, default=50.0, help="map crop radius")
    ap.add_argument("--json", type=Path, default=None, help="where to write the figures")
    args = ap.parse_args()
    if not args.data.is_dir():
        sys.exit(f"real sample data not found at {args.data}")

    from gneva_data.maps.argoverse_xml import read_argoverse_vector_map
    from gneva_data.maps.lanelet2 import read_lanelet2_map
    from gneva_data.maps.vector_map import MapIndex
    from gneva_data.scenario import Scenario, build_sample, complete_kinematics
    from gneva_data.sources import get_adapter
    from gneva_data.sources.argoverse1 import Argoverse1Adapter, read_forecasting_csv

    rows: list[dict[str, Any]] = []

    def add(what: str, seconds: float, median: float, count: int, unit: str) -> None:
        rows.append(
            {
                "what": what,
                "best_s": seconds,
                "median_s": median,
                "count": count,
                "unit": unit,
                "per_s": count / seconds if seconds > 0 else float("inf"),
                "ms_each": 1e3 * seconds / count if count else float("nan"),
            }
        )

    # ------------------------------------------------------------------ Argoverse
    av_root = args.data / "argoverse1" / "forecasting_sample"
    csvs = sorted((av_root / "data").glob("*.csv"))
    best, med, scenarios = _best(
        lambda: [read_forecasting_csv(p, split="train") for p in csvs], args.repeat
    )
    add("argoverse read CSVs", best, med, len(csvs), "files")
    av = Argoverse1Adapter(av_root)
    av_index: dict[str, MapIndex] = {}
    for city in sorted({sc.location for sc in scenarios}):
        path = av.map_file(city)
        # once: a city XML takes seconds (and a second run would measure a warm cache only)
        best, med, vm = _best(partial(read_argoverse_vector_map, path, name=city), 1)
        add(f"argoverse map {city} read ({path.suffix})", best, med, 1, "maps")
        best, med, idx = _best(partial(MapIndex, vm), 1)
        add(f"argoverse map {city} index", best, med, 1, "maps")
        av_index[city] = idx

    def build_all(scs: list[Scenario], index: dict[str, MapIndex]) -> int:
        n = 0
        for sc in scs:
            complete_kinematics(sc)
            for r in sc.target_rows:
                build_sample(sc, int(r), index[sc.location], args.radius_m)
                n += 1
        return n

    def fresh_av() -> list[Scenario]:
        return [read_forecasting_csv(p, split="train") for p in csvs]

    copies = [fresh_av() for _ in range(args.repeat)]
    it_av = iter(copies)
    best, med, n = _best(lambda: build_all(next(it_av), av_index), args.repeat)
    add(f"argoverse build samples r={args.radius_m:g}", best, med, n, "samples")

    # ---------------------------------------------------------------- INTERACTION
    it_root = args.data / "interaction"
    it = get_adapter("interaction", it_root, include_recordings=False)
    items = it.discover(("train", "val"))

    def read_cases() -> list[Scenario]:
        return [x for item in items for x in it.read(item) if isinstance(x, Scenario)]

    best, med, cases = _best(read_cases, args.repeat)
    add(f"interaction read case files ({len(items)} files)", best, med, len(cases), "cases")
    it_index: dict[str, MapIndex] = {}
    for loc in sorted({sc.location for sc in cases}):
        for suffix in (".osm", ".osm_xy"):
            path = it_root / "maps" / f"{loc}{suffix}"
            if not path.is_file():
                continue
            best, med, vm = _best(partial(read_lanelet2_map, path, name=loc), args.repeat)
            add(f"interaction map {loc} read ({suffix})", best, med, 1, "maps")
            best, med, idx = _best(partial(MapIndex, vm), args.repeat)
            add(f"interaction map {loc} index ({suffix})", best, med, 1, "maps")
            if suffix == ".osm_xy" or loc not in it_index:  # as map_format="auto" picks
                it_index[loc] = idx
    it_copies = [read_cases() for _ in range(args.repeat)]
    it_it = iter(it_copies)
    best, med, n = _best(lambda: build_all(next(it_it), it_index), args.repeat)
    add(f"interaction build samples r={args.radius_m:g}", best, med, n, "samples")

    w = max(len(r["what"]) for r in rows)
    header = (
        f"{'what':{w}s} | {'count':>7s} | {'best s':>8s} | {'median s':>8s} | {'per s':>9s} | "
        f"{'ms each':>8s}"
    )
    print_rows([header], rows, lambda r: (
        f"{r['what']:{w}s} | {r['count']:>7d} | {r['best_s']:8.3f} | {r['median_s']:8.3f} | "
        f"{r['per_s']:9.1f} | {r['ms_each']:8.3f}  {r['unit']}"
    ))  # fmt: skip
    write_json(args.json, rows)


if __name__ == "__main__":
    main()
