"""Benchmark ``gneva eval`` throughput: samples/s of :func:`gneva_model.evaluation.evaluate.evaluate`
(data loading, collate, the model's forward, candidate scoring + NMS goal sampling, the
trajectory network, the metrics and both constant-velocity baselines), batches of 64, one CPU
thread, on a real cache, for a seeded untrained GNeVA at hidden 64 and 128.

    OMP_NUM_THREADS=1 python bench/bench_eval.py --cache CACHE [--split val] [--samples 1280]

It uses only APIs that earlier gneva versions have too, so the same script measures an older
checkout in the same session (``PYTHONPATH=/path/to/old/checkout python bench/bench_eval.py``),
which is how the before / after figures in docs/results.md were taken. Not a test.
"""

from __future__ import annotations

import json
import statistics
from functools import partial

import torch
from _common import cache_parser, code_checkout, int_list, timed_runs

from gneva_data.dataset import GnevaDataset
from gneva_model.config import GnevaConfig
from gneva_model.evaluation.evaluate import evaluate
from gneva_model.nn.model import GNeVA


def main() -> None:
    parser = cache_parser(__doc__, split="val")
    parser.add_argument("--samples", type=int, default=1280)
    parser.add_argument("--hidden", default="64,128")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    full = GnevaDataset(args.cache, split=args.split)
    ids = full.index["sample_id"].to_list()
    step = max(1, len(ids) // args.samples)
    ds = GnevaDataset(args.cache, sample_ids=ids[::step][: args.samples])
    where = code_checkout()
    for hidden in int_list(args.hidden):
        torch.manual_seed(0)
        model = GNeVA(GnevaConfig(hidden_size=hidden, history_steps=10)).eval()
        run = partial(evaluate, model, ds, batch_size=args.batch_size, progress=False)
        times, _ = timed_runs(run, args.repeats)
        med = statistics.median(times)
        row = {
            "code": where,
            "hidden": hidden,
            "samples": len(ds),
            "eval_median_s": round(med, 3),
            "samples_per_s": round(len(ds) / med, 1),
        }
        print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
