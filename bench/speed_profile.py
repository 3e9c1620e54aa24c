"""How the targets' truths depart from constant velocity, per location (issue 16, held-out MA).

For N evenly spaced scenes of a cache split whose target starts at a speed in [LO, HI) m/s,
prints per location the median ratio of the truth's final displacement to the constant-velocity
one (speed · horizon), the fraction below 0.7 of it (slowing down), and the median ratio of the
final to the starting speed.

Usage:
    python bench/speed_profile.py CACHE SPLIT [--n 3000] [--speed 3,9]
"""

from __future__ import annotations

import argparse
import collections

import numpy as np

from gneva_data.dataset import GnevaDataset

STEP_S = 0.1  # INTERACTION's sampling step


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("cache")
    parser.add_argument("split")
    parser.add_argument("--n", type=int, default=3000)
    parser.add_argument("--speed", default="3,9", help="LO,HI start speed (m/s)")
    args = parser.parse_args()
    lo, hi = (float(x) for x in args.speed.split(","))
    ds = GnevaDataset(args.cache, args.split)
    by: dict[str, list[tuple[float, float]]] = collections.defaultdict(list)
    for i in np.linspace(0, len(ds) - 1, min(args.n, len(ds))).round().astype(int):
        s = ds[int(i)]
        if not s.has_future or not s.target_future_valid[-1]:
            continue
        speed = float(np.hypot(*s.agent_vel[0, -1]))
        if not lo <= speed < hi:
            continue
        cv = speed * len(s.target_future_xy) * STEP_S
        gt = float(np.hypot(*s.target_future_xy[-1]))
        by[s.location].append((gt / cv, float(np.hypot(*s.target_future_vel[-1])) / speed))
    print("| location | n | truth / CV displacement (median) | share < 0.7 | end / start speed |")
    print("|---|---:|---:|---:|---:|")
    for loc, rows in sorted(by.items()):
        a = np.array(rows)
        print(
            f"| {loc} | {len(a)} | {np.median(a[:, 0]):.2f} | {np.mean(a[:, 0] < 0.7):.2f} | "
            f"{np.median(a[:, 1]):.2f} |"
        )


if __name__ == "__main__":
    main()
