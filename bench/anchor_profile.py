"""How far each goal anchor lies from the truth, per location (issue 16: the acceleration anchor).

For N evenly spaced scenes of a cache split whose target's final future step is observed,
prints per location the median distance (m) from the truth's goal to the ``origin``, the
``velocity`` anchor and the ``acceleration`` anchor for a grid of damping κ and clip values,
computed with the model's own :func:`gneva_model.nn.model.acceleration_anchor`. This is how
``ACCEL_ANCHOR_DAMPING`` / ``ACCEL_ANCHOR_CLIP_MPS2`` were chosen: on training rows
(``proto_train_fit``), never on the scored ones.

Usage:
    python bench/anchor_profile.py CACHE SPLIT [--n 4000] [--kappa 0.25,0.5,0.75,1]
        [--clip 1.5,3] [--speed LO,HI]
"""

from __future__ import annotations

import argparse
import collections

import numpy as np
import torch

from gneva_data.dataset import GnevaDataset, collate
from gneva_model.nn.model import SAMPLE_STEP_S, acceleration_anchor


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("cache")
    parser.add_argument("split")
    parser.add_argument("--n", type=int, default=4000)
    parser.add_argument("--kappa", default="0.25,0.5,0.75,1")
    parser.add_argument("--clip", default="1.5,3")
    parser.add_argument("--speed", default=None, help="LO,HI: only targets starting this fast")
    args = parser.parse_args()
    kappas = [float(x) for x in args.kappa.split(",")]
    clips = [float(x) for x in args.clip.split(",")]
    lo, hi = (float(x) for x in args.speed.split(",")) if args.speed else (0.0, np.inf)
    ds = GnevaDataset(args.cache, args.split)
    samples, goals, locs = [], [], []
    for i in np.linspace(0, len(ds) - 1, min(args.n, len(ds))).round().astype(int):
        s = ds[int(i)]
        if not s.has_future or not s.target_future_valid[-1]:
            continue
        if not lo <= float(np.hypot(*s.agent_vel[0, -1])) < hi:
            continue
        samples.append(s)
        goals.append(s.target_future_xy[-1])
        locs.append(s.location)
    batch = collate(samples)
    truth = torch.as_tensor(np.stack(goals), dtype=torch.float32)
    xy, vel, valid = batch["agent_xy"][:, 0], batch["agent_vel"][:, 0], batch["agent_valid"][:, 0]
    horizon_s = len(samples[0].target_future_xy) * SAMPLE_STEP_S
    anchors = {"origin": xy[:, -1], "velocity": acceleration_anchor(xy, vel, valid, horizon_s, 0.0)}
    for k in kappas:
        for c in clips:
            anchors[f"κ {k:g} / ±{c:g}"] = acceleration_anchor(xy, vel, valid, horizon_s, k, c)
    err = {name: (a - truth).norm(dim=-1).numpy() for name, a in anchors.items()}
    by: dict[str, list[int]] = collections.defaultdict(list)
    for j, loc in enumerate(locs):
        by[loc].append(j)
        by["all"].append(j)
    print("| location | n | " + " | ".join(anchors) + " |")
    print("|---|---:|" + "---:|" * len(anchors))
    for loc in sorted(by, key=lambda x: (x == "all", x)):
        idx = by[loc]
        cells = " | ".join(f"{np.median(e[idx]):.2f}" for e in err.values())
        print(f"| {loc} | {len(idx)} | {cells} |")


if __name__ == "__main__":
    main()
