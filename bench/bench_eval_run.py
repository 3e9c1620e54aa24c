"""Benchmark the protocol's scoring path: a *trained* run evaluated with its tuned inference
settings (density temperature τ, road prior ε, NMS), every metric set including the density
columns, batches of 64, one CPU thread, N evenly spaced scenes of a real cache split.

    OMP_NUM_THREADS=1 python bench/bench_eval_run.py --cache CACHE --run RUN [--split val]
        [--samples 256] [--density-temperature 0.6] [--road-weight 0.03] [--repeats 3]

Untrained models (bench/bench_eval.py) put little mass on the road and few goals near lanes,
so the road test and the road prior's rejection sampling cost less there than in a real
evaluation; this script measures what ``gneva protocol`` pays per scene. It uses only APIs that
earlier gneva versions have too (``PYTHONPATH=/path/to/old/checkout python bench/...`` measures
an older checkout in the same session). Not a test.
"""

from __future__ import annotations

import json
import statistics
from functools import partial
from pathlib import Path

import numpy as np
import torch
from _common import cache_parser, code_checkout, timed_runs

from gneva_data.dataset import GnevaDataset
from gneva_model.config import GoalSampling
from gneva_model.evaluation.evaluate import EvalSettings, evaluate
from gneva_model.training.checkpoint import load_run


def main() -> None:
    parser = cache_parser(__doc__, split="val")
    parser.add_argument("--run", type=Path, required=True)
    parser.add_argument("--samples", type=int, default=256)
    parser.add_argument("--density-temperature", type=float, default=0.6)
    parser.add_argument("--road-weight", type=float, default=0.03)
    parser.add_argument("--nms", default="2.0,0.25", help="radius_m,iou")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    torch.set_num_threads(1)
    full = GnevaDataset(args.cache, split=args.split)
    ids = full.index["sample_id"].to_list()
    pick = np.linspace(0, len(ids) - 1, min(args.samples, len(ids))).round().astype(int)
    ds = GnevaDataset(args.cache, sample_ids=[ids[i] for i in pick])
    model = load_run(args.run)[0]
    radius, iou = (float(x) for x in args.nms.split(","))
    settings = EvalSettings(
        batch_size=args.batch_size,
        sampling=GoalSampling(radius_m=radius, iou=iou),
        density_temperature=args.density_temperature,
        road_weight=args.road_weight,
    )
    times, _ = timed_runs(partial(evaluate, model, ds, settings, progress=False), args.repeats)
    med = statistics.median(times)
    row = {
        "code": code_checkout(),
        "samples": len(ds),
        "eval_median_s": round(med, 2),
        "eval_times_s": [round(t, 2) for t in times],
        "ms_per_scene": round(1000 * med / len(ds), 1),
    }
    print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
