"""Compare GNeVA runs of `gneva protocol` folders on the density must-show columns (issue 16).

Reads the protocols' cached per-scene scores (``OUT/evals/RUN__EVALSET.parquet``) and tuning
results (``OUT/evals/RUN__tuning.json``); nothing is re-run.

Usage:
    python bench/density_compare.py table RUN EVALSET LABEL=OUT [LABEL=OUT ...] [--n N]
    python bench/density_compare.py figure RUN CACHE PNG BEFORE_OUT OPTION_OUT
    python bench/density_compare.py speed RUN EVALSET CACHE LABEL=OUT [LABEL=OUT ...]
    python bench/density_compare.py speed-figure RUN EVALSET CACHE PNG LABEL=OUT [LABEL=OUT ...]

``table`` prints one markdown row per OUT (accuracy, coverages, calErr, area, road columns,
modes2 split by whether the scene offers two lane places), calErr per location, and for every
OUT after the first the relative difference of the accuracy columns with a paired bootstrap
95 % interval over recordings (2,000 resamples, seed 0); ``--n N`` reads only N evenly spaced
scenes of the sorted sample ids (the rule of the tuning subsets). ``figure`` draws the same official val
scenes (one per location type among those that offer two lane places and where the option shows
two modes; the middle one of each sorted list, not a hand pick) for the first OUT's model with
its own density (τ = ε = 1), with its tuned τ and ε, and for the second OUT's model with its own.
``speed`` splits the scenes by the target's last observed speed (:data:`SPEED_BINS`, m/s) and
prints per bin the coverages, the 80 % area, GNeVA's minFDE6 and the K = 6 constant-velocity
baseline's (from the same folder's ``baselines__EVALSET``). ``speed-figure`` draws, for each
of the three fastest bins, the scene of median speed in that bin (by rule, not a hand pick), one
column per OUT's model with its tuned settings.
"""

from __future__ import annotations

import itertools
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

LEVELS = {"cov50": 0.5, "cov80": 0.8, "cov95": 0.95}
ACCURACY = ("minFDE6", "MR6_argoverse", "MR6_interaction")
FIGURE_LOCATIONS = ("Roundabout_EP", "Intersection_EP0", "Intersection_MA")
#: Upper edges (m/s) of the speed bins of ``speed`` (the last bin is open).
SPEED_BINS = (1.0, 3.0, 6.0, 9.0)


def load_scores(out: Path, run: str, evalset: str) -> pl.DataFrame:
    """Per-scene scores with the location and recording of each scene."""
    df = pl.read_parquet(out / "evals" / f"{run}__{evalset}.parquet")
    parts = df["sample_id"].str.split("/")
    return df.with_columns(
        loc=parts.list.get(2),
        rec=parts.list.get(2) + "/" + parts.list.get(3).str.split("-").list.get(0),
    )


def cal_err(df: pl.DataFrame) -> float:
    """Mean |coverage − level| over the three levels (a group statistic)."""
    return float(np.mean([abs(float(df[c].mean()) - a) for c, a in LEVELS.items()]))  # type: ignore[arg-type]


def _row(label: str, df: pl.DataFrame) -> str:
    two = df["options2"] == 1
    cells = [f"{df[c].mean():.3f}" for c in (*ACCURACY, "goalNLL")]
    cells.append(" / ".join(f"{df[c].mean():.3f}" for c in LEVELS))
    cells.append(f"{cal_err(df):.3f}")
    cells.append(f"{float(np.median(df['area80_mean'].to_numpy())):.1f}")
    cells += [f"{df[c].mean():.3f}" for c in ("roadMass", "roadGoals6", "roadGT", "modes2")]
    cells.append(f"{df.filter(two)['modes2'].mean():.2f} / {df.filter(~two)['modes2'].mean():.2f}")
    return f"| {label} ({len(df)}) | " + " | ".join(cells) + " |"


def paired_bootstrap(
    base: pl.DataFrame, other: pl.DataFrame, metric: str, rng: np.random.Generator
) -> tuple[float, float, float]:
    """Relative difference other / base − 1 of a metric's mean and its 95 % interval."""
    j = base.select("sample_id", "rec", metric).join(
        other.select("sample_id", metric), on="sample_id", suffix="_b"
    )
    sums = j.group_by("rec").agg(pl.col(metric).sum(), pl.col(f"{metric}_b").sum())
    a, b = sums[metric].to_numpy(), sums[f"{metric}_b"].to_numpy()
    pick = rng.integers(0, len(a), (2000, len(a)))
    rel = b[pick].sum(1) / a[pick].sum(1) - 1
    lo, hi = np.percentile(rel, [2.5, 97.5])
    return float(b.sum() / a.sum() - 1), float(lo), float(hi)


def evenly_spaced(df: pl.DataFrame, n: int | None) -> pl.DataFrame:
    """``n`` evenly spaced rows of ``df`` sorted by sample id (all rows if ``n`` is None)."""
    df = df.sort("sample_id")
    if n is None or n >= len(df):
        return df
    return df[np.linspace(0, len(df) - 1, n).round().astype(int).tolist()]


def table(run: str, evalset: str, outs: list[tuple[str, Path]], n: int | None = None) -> None:
    frames = {label: evenly_spaced(load_scores(out, run, evalset), n) for label, out in outs}
    print(
        f"| model ({evalset}, n) | " + " | ".join(ACCURACY) + " | goalNLL | cov50 / 80 / 95 | "
        "calErr | area80 med (m²) | roadMass | roadGoals6 | roadGT | modes2 | "
        "P(modes2 \\| options2) / P(modes2 \\| one) |"
    )
    print("|---" + "|---:" * 12 + "|")
    for label, df in frames.items():
        print(_row(label, df))
    print()
    for label, df in frames.items():
        per = ", ".join(
            f"{loc} {cal_err(df.filter(pl.col('loc') == loc)):.3f}"
            for loc in sorted(df["loc"].unique().to_list())
        )
        print(f"calErr per location, {label}: {per}")
    labels = list(frames)
    rng = np.random.default_rng(0)
    for label in labels[1:]:
        for m in ACCURACY:
            d, lo, hi = paired_bootstrap(frames[labels[0]], frames[label], m, rng)
            print(f"{label} vs {labels[0]}: {m} {d:+.1%} [{lo:+.1%}, {hi:+.1%}]")


def _save(fig: Any, png: Path, picks: list[str]) -> None:
    fig.tight_layout()
    fig.savefig(png, dpi=100)
    print("scenes:", ", ".join(picks))
    print("wrote", png)


def figure(run: str, cache: Path, png: Path, before: Path, option: Path) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from gneva_model.evaluation.evaluate import default_collate, gneva_predictor, open_dataset
    from gneva_model.evaluation.tuning import TuningResult
    from gneva_model.export.viz import PlotStyle, find_sample_index, plot_sample
    from gneva_model.training.checkpoint import load_run

    def tuned(out: Path):  # type: ignore[no-untyped-def]
        path = out / "evals" / f"{run}__tuning.json"
        return TuningResult.from_json(json.loads(path.read_text())).settings

    sb, so = load_scores(before, run, "val"), load_scores(option, run, "val")
    both = sb.select("sample_id", "options2").join(so.select("sample_id", "modes2"), on="sample_id")
    cand = both.filter((pl.col("options2") == 1) & (pl.col("modes2") == 1)).sort("sample_id")
    print(
        f"{len(cand)} of {len(both)} val scenes offer two lane places and the option shows two modes"
    )
    picks = []
    for loc in FIGURE_LOCATIONS:
        sub = cand.filter(pl.col("sample_id").str.contains(loc, literal=True))
        if len(sub):
            picks.append(sub["sample_id"][len(sub) // 2])
    ds = open_dataset(cache, "val")
    collate = default_collate(ds)
    mb, _ = load_run(before / "runs" / run)
    mo, _ = load_run(option / "runs" / run)
    tb, to = tuned(before), tuned(option)
    columns = [
        ("paper objective, own density (τ = ε = 1)", mb, tb, 1.0, 1.0),
        (f"paper objective, τ = {tb.density_temperature:g}, ε = {tb.road_weight:g}", mb, tb,
         tb.density_temperature, tb.road_weight),
        (f"option, τ = {to.density_temperature:g}, ε = {to.road_weight:g}", mo, to,
         to.density_temperature, to.road_weight),
    ]  # fmt: skip
    fig = Figure(figsize=(5.0 * len(columns), 5.0 * len(picks)))
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(picks), len(columns), squeeze=False)
    for i, sid in enumerate(picks):
        batch = collate([ds[find_sample_index(ds, sid)]])
        for j, (label, model, st, tau, eps) in enumerate(columns):
            model.eval()
            pred = gneva_predictor(model, st.sampling(), density_temperature=tau, road_weight=eps)
            style = PlotStyle(title=f"{label}\n{sid}", legend=(i == j == 0))
            plot_sample(axes[i][j], batch, pred(batch), 0, style)
    _save(fig, png, picks)


def target_speeds(cache: Path, sample_ids: list[str]) -> np.ndarray:
    """(N,) the target's speed at its last observed history step (m/s), in ``sample_ids`` order."""
    from gneva_data.dataset import GnevaDataset

    ds = GnevaDataset(cache, sample_ids=sample_ids)
    out = np.empty(len(ds))
    for i in range(len(ds)):
        s = ds[i]
        last = np.flatnonzero(s.agent_valid[0])[-1]
        out[i] = float(np.hypot(*s.agent_vel[0, last]))
    return out


def speed(run: str, evalset: str, cache: Path, outs: list[tuple[str, Path]]) -> None:
    edges = [-np.inf, *SPEED_BINS, np.inf]
    names = [f"{max(lo, 0):g}–{hi:g}" for lo, hi in itertools.pairwise(edges)]
    names[-1] = f"> {SPEED_BINS[-1]:g}"
    print(
        "| model | speed (m/s) | n | cov50 / 80 / 95 | area80 med (m²) | minFDE6 | CV-k6 minFDE6 |"
    )
    print("|---|---|---:|---:|---:|---:|---:|")
    for label, out in outs:
        df = load_scores(out, run, evalset)
        base = pl.read_parquet(out / "evals" / f"baselines__{evalset}.parquet")
        df = df.join(
            base.select("sample_id", pl.col("constant_velocity_k6|minFDE6").alias("cv6")),
            on="sample_id",
        )
        v = target_speeds(cache, df["sample_id"].to_list())
        which = np.digitize(v, SPEED_BINS, right=True)
        for b, name in enumerate(names):
            sub = df.filter(pl.Series(which == b))
            if not len(sub):
                continue
            cov = " / ".join(f"{sub[c].mean():.3f}" for c in LEVELS)
            area = float(np.median(sub["area80_mean"].to_numpy()))
            print(
                f"| {label} | {name} | {len(sub)} | {cov} | {area:.1f} | "
                f"{sub['minFDE6'].mean():.3f} | {sub['cv6'].mean():.3f} |"
            )


def speed_figure(
    run: str, evalset: str, cache: Path, png: Path, outs: list[tuple[str, Path]]
) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from gneva_data.dataset import GnevaDataset
    from gneva_model.evaluation.evaluate import default_collate, gneva_predictor
    from gneva_model.evaluation.tuning import TuningResult
    from gneva_model.export.viz import PlotStyle, plot_sample
    from gneva_model.training.checkpoint import load_run

    ids = load_scores(outs[0][1], run, evalset).sort("sample_id")["sample_id"].to_list()
    v = target_speeds(cache, ids)
    which = np.digitize(v, SPEED_BINS, right=True)
    picks = []
    for b in range(len(SPEED_BINS) - 2, len(SPEED_BINS) + 1):
        pos = np.flatnonzero(which == b)
        if pos.size:
            order = pos[np.argsort(v[pos], kind="stable")]
            picks.append(ids[int(order[len(order) // 2])])
    ds = GnevaDataset(cache, sample_ids=picks)
    collate = default_collate(ds)
    fig = Figure(figsize=(5.0 * len(outs), 5.0 * len(picks)))
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(picks), len(outs), squeeze=False)
    for j, (label, out) in enumerate(outs):
        model, _ = load_run(out / "runs" / run)
        model.eval()
        path = out / "evals" / f"{run}__tuning.json"
        st = TuningResult.from_json(json.loads(path.read_text())).settings
        pred = gneva_predictor(
            model,
            st.sampling(),
            density_temperature=st.density_temperature,
            road_weight=st.road_weight,
        )
        for i, sid in enumerate(picks):
            batch = collate([ds[i]])
            speed_i = v[ids.index(sid)]
            title = f"{label}, τ = {st.density_temperature:g}, ε = {st.road_weight:g}"
            style = PlotStyle(title=f"{title}\n{sid} ({speed_i:.1f} m/s)", legend=(i == j == 0))
            plot_sample(axes[i][j], batch, pred(batch), 0, style)
    _save(fig, png, picks)


def main(argv: list[str]) -> None:
    n = None
    if "--n" in argv:
        k = argv.index("--n")
        n, argv = int(argv[k + 1]), argv[:k] + argv[k + 2 :]
    if len(argv) >= 4 and argv[0] == "table":
        outs = [(a.split("=", 1)[0], Path(a.split("=", 1)[1])) for a in argv[3:]]
        table(argv[1], argv[2], outs, n)
    elif len(argv) >= 5 and argv[0] == "speed":
        outs = [(a.split("=", 1)[0], Path(a.split("=", 1)[1])) for a in argv[4:]]
        speed(argv[1], argv[2], Path(argv[3]), outs)
    elif len(argv) >= 6 and argv[0] == "speed-figure":
        outs = [(a.split("=", 1)[0], Path(a.split("=", 1)[1])) for a in argv[5:]]
        speed_figure(argv[1], argv[2], Path(argv[3]), Path(argv[4]), outs)
    elif len(argv) == 6 and argv[0] == "figure":
        figure(argv[1], Path(argv[2]), Path(argv[3]), Path(argv[4]), Path(argv[5]))
    else:
        sys.exit(__doc__)


if __name__ == "__main__":
    main(sys.argv[1:])
