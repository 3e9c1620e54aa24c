"""Score training variants the way docs/results.md "Choosing the defaults" does (issue 16).

Every run's inference settings (NMS, confidence T, density τ, road prior ε) are tuned like
``gneva protocol`` tunes them, on half A of ``N`` evenly spaced rows of a tuning split carved from
*training* recordings, and every column is read on the other half B (never a scored val row):
half A = the even positions of the evenly spaced subset, half B = the odd ones.

Usage:
    python bench/variant_score.py CACHE TUNE_SPLIT OUT LABEL=RUN [LABEL=RUN ...] [--n 1000]

Writes ``OUT/LABEL.parquet`` (per-scene scores of half B), ``OUT/LABEL.tuning.json`` and prints
one markdown row per run (the columns of ``bench/density_compare.py table``). A run already
scored in OUT is read back, not scored again.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import polars as pl

sys.path.insert(0, str(Path(__file__).resolve().parent))
from density_compare import _row


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("cache", type=Path)
    parser.add_argument("tune_split")
    parser.add_argument("out", type=Path)
    parser.add_argument("runs", nargs="+", help="LABEL=RUN_DIR")
    parser.add_argument("--n", type=int, default=1000, help="evenly spaced tuning rows (A + B)")
    args = parser.parse_args(argv)

    import torch

    from gneva_data.dataset import GnevaDataset
    from gneva_model.evaluation.evaluate import EvalSettings, evaluate, gneva_predictor
    from gneva_model.evaluation.tuning import TuneOptions, tempered, tune, tuning_subset
    from gneva_model.training.checkpoint import load_run

    torch.set_num_threads(1)
    full = GnevaDataset(args.cache, args.tune_split)
    ids = full.index["sample_id"].to_list()
    picked = [ids[i] for i in tuning_subset(full, args.n)]
    half_a = GnevaDataset(args.cache, sample_ids=picked[0::2])
    half_b = GnevaDataset(args.cache, sample_ids=picked[1::2])
    args.out.mkdir(parents=True, exist_ok=True)
    header = (
        "| run (half B, n) | minFDE6 | MR6_argoverse | MR6_interaction | goalNLL | cov50 / 80 / 95 "
        "| calErr | area80 med (m²) | roadMass | roadGoals6 | roadGT | modes2 "
        "| P(modes2 \\| options2) / P(modes2 \\| one) |"
    )
    rows = []
    for spec in args.runs:
        label, run = spec.split("=", 1)
        path = args.out / f"{label}.parquet"
        if not path.is_file():
            model, _ = load_run(Path(run))
            result = tune(
                model,
                half_a,
                TuneOptions(has_density=True, split=f"{args.tune_split} half A", fit_density=True),
            )
            (args.out / f"{label}.tuning.json").write_text(json.dumps(result.to_json(), indent=1))
            s = result.settings
            pred = gneva_predictor(
                model,
                s.sampling(),
                density_temperature=s.density_temperature,
                road_weight=s.road_weight,
            )
            res = evaluate(
                None,
                half_b,
                EvalSettings(metrics="all", name=label),
                predictor=tempered(pred, s.confidence_temperature),
                progress=False,
                baselines={},
            )
            per = res.per_sample[label]
            pl.DataFrame(
                {"sample_id": res.sample_ids, **{k: v for k, v in per.items()}}
            ).write_parquet(path)
        settings = json.loads((args.out / f"{label}.tuning.json").read_text())["settings"]
        df = pl.read_parquet(path)
        rows.append(_row(f"{label} {settings}", df))
        print(rows[-1], flush=True)
    print(header)
    print("|---|" + "---:|" * 12)
    for r in rows:
        print(r)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
