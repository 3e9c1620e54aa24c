"""Benchmark GNeVA training throughput on a real cache: samples/s per core of a stage-1 step
(data loading + collate + forward + loss + backward + AdamW step), for hidden 64 and 128.

    OMP_NUM_THREADS=1 python bench/bench_train.py --cache CACHE [--split train] [--steps 12]

Each configuration runs ``--warmup`` untimed steps and then ``--steps`` timed steps on random
batches of the split (the same order for every configuration); the report gives the median
step time, samples/s (batch / median step) and the share of the step spent reading + collating.
With one torch thread (``OMP_NUM_THREADS=1``, or ``--threads 1``) samples/s is per core.
The script also runs against an older checkout (``PYTHONPATH=/path/to/old/checkout``), which
is how the before / after figures in docs/results.md were taken in one session. Not a test: it
measures; the figures go in the issue notes / docs/results.md.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from _common import cache_parser, code_checkout, int_list, print_rows, write_json

from gneva_data.dataset import GnevaDataset
from gneva_model.config import GnevaConfig
from gneva_model.training.train import goal_from_future

try:  # this version
    from gneva_model.nn.model import build_model
    from gneva_model.training.train import spatial_objective
except ImportError:  # an older checkout (PYTHONPATH=...): the same step with its own API
    from gneva_model.nn.distributions import spatial_loss
    from gneva_model.nn.model import GNeVA

    def build_model(config: GnevaConfig) -> Any:  # type: ignore[misc]
        return GNeVA(config)

    def spatial_objective(model: Any, batch: Any, goal: Any, has: Any) -> Any:  # type: ignore[misc]
        return spatial_loss(goal, model(batch), model.prior, has)


MARKDOWN_HEADER = (
    "| head | hidden | batch | step (median) | samples/s | data share |",
    "|---|---:|---:|---:|---:|---:|",
)


def _markdown_row(r: dict) -> str:
    return (
        f"| {r['head']} | {r['hidden']} | {r['batch_size']} | {r['step_median_s'] * 1e3:.0f} ms "
        f"| {r['samples_per_s']} | {r['data_share']:.0%} |"
    )


def _run(
    ds: GnevaDataset, order: np.ndarray, hidden: int, head: str, args: argparse.Namespace
) -> dict:
    torch.manual_seed(0)
    cfg = {"hidden_size": hidden, "history_steps": 10}
    if head != "gneva":
        cfg["head"] = head
    model = build_model(GnevaConfig(**cfg))
    model.train()
    for p in model.trajectory_parameters():
        p.requires_grad_(False)
    params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=1e-4)
    collate = ds.collate_fn
    bs = args.batch_size
    data_s, step_s = [], []
    n_total = args.warmup + args.steps
    for i in range(n_total):
        idx = order[(i * bs) % len(order) : (i * bs) % len(order) + bs]
        t0 = time.perf_counter()
        batch = collate([ds[int(j)] for j in idx])
        t1 = time.perf_counter()
        goal, has = goal_from_future(batch)
        loss, _ = spatial_objective(model, batch, goal, has)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        t2 = time.perf_counter()
        if i >= args.warmup:
            data_s.append(t1 - t0)
            step_s.append(t2 - t0)
    med = statistics.median(step_s)
    return {
        "hidden": hidden,
        "head": head,
        "batch_size": bs,
        "step_median_s": round(med, 4),
        "samples_per_s": round(bs / med, 1),
        "data_share": round(statistics.median(data_s) / med, 3),
    }


def main() -> None:
    parser = cache_parser(__doc__, split="train")
    parser.add_argument("--steps", type=int, default=12)
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument("--hidden", default="64,128")
    parser.add_argument("--heads", default="gneva")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (0: default)")
    parser.add_argument("--json", type=Path, default=None, help="also write the rows here")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    ds = GnevaDataset(args.cache, split=args.split)
    order = np.random.default_rng(0).permutation(len(ds))
    rows = []
    code = code_checkout()
    for head in args.heads.split(","):
        for hidden in int_list(args.hidden):
            row = {"code": code, **_run(ds, order, hidden, head, args)}
            rows.append(row)
            print(json.dumps(row), flush=True)
    print(f"threads {torch.get_num_threads()}, split {args.split!r} ({len(ds)} samples)")
    print_rows(MARKDOWN_HEADER, rows, _markdown_row)
    write_json(args.json, rows)


if __name__ == "__main__":
    main()
