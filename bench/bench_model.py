"""Benchmark GNeVA: parameter count, forward+backward time per training batch, and
single-scene inference latency (batch 1, one CPU thread, goal sampling + NMS included).

    python bench/bench_model.py                    # random_sample-based scenes
    python bench/bench_model.py --cache CACHE      # scenes from a cache (split train)

Target: inference ≤ 10 ms per scene on one CPU thread.
"""

from __future__ import annotations

import statistics
import time
from pathlib import Path

import numpy as np
import torch
from _common import cache_parser, timed_runs

from gneva_data.dataset import GnevaDataset, collate
from gneva_data.testing import random_sample
from gneva_model.config import GnevaConfig
from gneva_model.evaluation.predict import predict
from gneva_model.nn.distributions import spatial_loss
from gneva_model.nn.model import GNeVA
from gneva_model.training.train import goal_from_future


def _samples(cache: Path | None, split: str, n: int, seed: int) -> list:
    if cache is None:
        rng = np.random.default_rng(seed)
        return [random_sample(rng) for _ in range(n)]
    ds = GnevaDataset(cache, split=split)
    if len(ds) == 0:
        raise SystemExit(f"{cache}: split {split!r} has no samples")
    return [ds[i % len(ds)] for i in range(n)]


def main() -> None:
    parser = cache_parser(__doc__, split="train", cache_required=False)
    parser.add_argument("--train-iters", type=int, default=5)
    parser.add_argument("--scenes", type=int, default=50)
    parser.add_argument("--train-threads", type=int, default=0, help="0: torch default")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    torch.manual_seed(args.seed)
    model = GNeVA(GnevaConfig())
    print(
        f"parameters: {model.num_parameters():,} (trajectory network "
        f"{sum(p.numel() for p in model.trajectory_parameters()):,})"
    )

    if args.train_threads:
        torch.set_num_threads(args.train_threads)
    samples = _samples(args.cache, args.split, args.batch_size, args.seed)
    batch = collate(samples)
    goal, has = goal_from_future(batch)
    model.train()
    for p in model.trajectory_parameters():
        p.requires_grad_(False)

    def step() -> None:
        model.zero_grad(set_to_none=True)
        loss, _ = spatial_loss(goal, model(batch), model.prior, has)
        loss.backward()

    step()  # warm-up
    times, _ = timed_runs(step, args.train_iters)
    print(
        f"stage-1 forward+backward, batch {args.batch_size} ({torch.get_num_threads()} threads): "
        f"median {1e3 * statistics.median(times):.1f} ms, min {1e3 * min(times):.1f} ms"
    )

    torch.set_num_threads(1)
    model.eval()
    scenes = [collate([s]) for s in _samples(args.cache, args.split, args.scenes, args.seed + 1)]
    for b in scenes[:3]:
        predict(model, b)
    lat: list[float] = []
    spatial_only: list[float] = []
    with torch.inference_mode():
        for b in scenes:
            t0 = time.perf_counter()
            model(b)
            spatial_only.append(time.perf_counter() - t0)
    for b in scenes:
        t0 = time.perf_counter()
        predict(model, b)
        lat.append(time.perf_counter() - t0)
    p90 = float(np.percentile(lat, 90))
    print(
        f"inference per scene (batch 1, 1 thread, predict incl. NMS + trajectories): median "
        f"{1e3 * statistics.median(lat):.2f} ms, p90 {1e3 * p90:.2f} ms "
        f"(network forward alone: median {1e3 * statistics.median(spatial_only):.2f} ms)"
    )


if __name__ == "__main__":
    main()
