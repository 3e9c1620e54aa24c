"""Benchmark of the inference glue: posterior predictive + candidate scoring + NMS.

Times :func:`gneva_model.evaluation.predict.select_goals` (candidates, mixture log density, NMS to K = 6,
confidences) for one scene at a time on one CPU thread — the part of ``predict`` after the
model forward (which ``bench/bench_model.py`` measures). Target: ≤ 10 ms per scene.

    python bench/bench_inference.py [--batch 1] [--repeats 300] [--components 6]
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from gneva_model.evaluation.predict import select_goals
from gneva_model.evaluation.sampling import candidate_goals, nms_select
from gneva_model.nn.distributions import posterior_predictive
from gneva_model.nn.model import SpatialOutput


def random_output(b: int, c: int, seed: int = 0) -> SpatialOutput:
    g = torch.Generator().manual_seed(seed)
    tril = torch.diag_embed(torch.rand(b, c, 2, generator=g) * 1.5 + 0.3)
    tril[..., 1, 0] = torch.randn(b, c, generator=g) * 0.3
    return SpatialOutput(
        eta=torch.randn(b, c, 2, generator=g) * 10,
        beta=torch.rand(b, c, generator=g) + 0.5,
        V_tril=tril,
        nu=torch.rand(b, c, generator=g) * 5 + 2,
        z_logits=torch.randn(b, c, generator=g),
        context=torch.zeros(b, 128),
    )


def timed(fn, repeats: int) -> list[float]:  # type: ignore[no-untyped-def]
    for _ in range(10):
        fn()
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t0) * 1e3)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--batch", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=300)
    ap.add_argument("--components", type=int, default=6)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument(
        "--with-model",
        action="store_true",
        help="also time the whole predict() with a default-size GNeVA on random samples",
    )
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    out = random_output(args.batch, args.components)

    def full() -> None:
        with torch.no_grad():
            select_goals(posterior_predictive(out), k=6, radius_m=2.0)

    mix = posterior_predictive(out)
    cands = candidate_goals(mix)
    lp = mix.log_prob(cands)
    parts = {
        "posterior_predictive": lambda: posterior_predictive(out),
        "candidate_goals": lambda: candidate_goals(mix),
        "mixture log_prob": lambda: mix.log_prob(cands),
        "nms_select (K=6)": lambda: nms_select(cands, lp, k=6, radius_m=2.0),
        "total (select_goals)": full,
    }
    print(
        f"batch={args.batch} C={args.components} candidates N={cands.shape[1]} "
        f"threads={torch.get_num_threads()} torch={torch.__version__}"
    )
    with torch.no_grad():
        for name, fn in parts.items():
            ms = timed(fn, args.repeats)
            ms.sort()
            p90 = ms[int(0.9 * len(ms))]
            print(
                f"  {name:24s} median {statistics.median(ms):7.3f} ms   p90 {p90:7.3f} ms   "
                f"per scene {statistics.median(ms) / args.batch:7.3f} ms"
            )
    if args.with_model:
        import numpy as np

        from gneva_data.dataset import collate
        from gneva_data.testing import random_sample
        from gneva_model.config import GnevaConfig
        from gneva_model.evaluation.predict import predict
        from gneva_model.nn.model import GNeVA

        rng = np.random.default_rng(0)
        batch = collate([random_sample(rng, history_steps=10) for _ in range(args.batch)])
        model = GNeVA(GnevaConfig(history_steps=10, num_components=args.components)).eval()
        ms = sorted(timed(lambda: predict(model, batch), max(args.repeats // 5, 20)))
        print(
            f"  {'predict() incl. model':24s} median {statistics.median(ms):7.3f} ms   "
            f"p90 {ms[int(0.9 * len(ms))]:7.3f} ms   (random samples, untrained weights)"
        )


if __name__ == "__main__":
    main()
