"""Sweep GNeVA's NMS goal-sampling settings (radius r, IoU threshold γ) of a trained run on a
cache split, to choose the inference defaults (``DEFAULT_NMS_*`` in gneva_model/config.py;
docs/results.md "Inference defaults").

    OMP_NUM_THREADS=1 python bench/sweep_nms.py --run RUN --cache CACHE --split val \\
        --radii 1,1.5,2,3 --ious 0,0.25,0.5 --every 4

The model runs once per batch; only the goal selection and the trajectory network are repeated
per setting. Prints a markdown table (minADE6, minFDE6, both miss rates, brier-minFDE6).
"""

from __future__ import annotations

import argparse
import itertools
import json
from pathlib import Path

import numpy as np
import torch

from gneva_data.dataset import GnevaDataset
from gneva_model.evaluation.predict import select_goals
from gneva_model.metrics import compute_metrics
from gneva_model.nn.distributions import posterior_predictive
from gneva_model.training.checkpoint import load_run

SHOWN = ("minADE6", "minFDE6", "MR6_argoverse", "MR6_interaction", "brier-minFDE6")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--run", type=Path, required=True)
    parser.add_argument("--cache", type=Path, required=True)
    parser.add_argument("--split", default="val")
    parser.add_argument("--radii", default="1,1.5,2,3")
    parser.add_argument("--ious", default="0,0.25,0.5")
    parser.add_argument("--every", type=int, default=1, help="use every N-th sample")
    parser.add_argument("--batch-size", type=int, default=64)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    torch.set_num_threads(1)
    model, config = load_run(args.run)
    full = GnevaDataset(args.cache, split=args.split)
    ids = full.index["sample_id"].to_list()[:: args.every]
    ds = GnevaDataset(args.cache, sample_ids=ids, history_steps=config.history_steps)
    settings = list(
        itertools.product(
            (float(r) for r in args.radii.split(",")), (float(g) for g in args.ious.split(","))
        )
    )
    values: dict[tuple[float, float], dict[str, list[np.ndarray]]] = {s: {} for s in settings}
    loader = torch.utils.data.DataLoader(ds, batch_size=args.batch_size, collate_fn=ds.collate_fn)
    with torch.no_grad():
        for batch in loader:
            out = model(batch)
            mixture = posterior_predictive(out)
            for r, g in settings:
                goals, conf, valid = select_goals(mixture, k=6, radius_m=r, iou_threshold=g)
                traj = model.trajectory(out.context, goals.to(out.context.dtype))
                per = compute_metrics(traj.numpy(), conf.numpy(), batch, mode_valid=valid.numpy())
                for name in SHOWN:
                    values[(r, g)].setdefault(name, []).append(per[name])
    rows = []
    print(f"run {args.run}, split {args.split!r}, n = {len(ds)} (every {args.every})")
    print("| r (m) | γ | " + " | ".join(SHOWN) + " |")
    print("|---:|---:|" + "---:|" * len(SHOWN))
    for (r, g), d in values.items():
        means = {n: float(np.nanmean(np.concatenate(v))) for n, v in d.items()}
        rows.append({"radius_m": r, "iou": g, **means})
        print(f"| {r} | {g} | " + " | ".join(f"{means[n]:.3f}" for n in SHOWN) + " |")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
