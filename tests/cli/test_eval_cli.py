"""``gneva eval`` / ``gneva viz`` on a cache prepared from the real INTERACTION sample files."""

from __future__ import annotations

import json
from pathlib import Path

import polars as pl
import pytest
import torch
from click.testing import CliRunner
from gneva_cli.main import cli

SMALL = "small_val.parquet"


@pytest.fixture(scope="module")
def val_cache(interaction_root: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    from gneva_data.cache.prep import prep

    out = tmp_path_factory.mktemp("cache")
    report = prep("interaction", interaction_root, out, splits=("val",), workers=1, progress=False)
    assert report.samples_written > 0
    # a small named split (every 10th val sample) keeps the model runs fast
    ids = pl.read_parquet(out / "index.parquet")["sample_id"].sort().gather_every(10)
    (out / "splits").mkdir(exist_ok=True)
    pl.DataFrame({"sample_id": ids}).write_parquet(out / "splits" / SMALL)
    return out


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An untrained run directory in the checkpoint layout (config.json + checkpoints/final.pt)."""
    from gneva_model.config import GnevaConfig, TrainConfig
    from gneva_model.nn.model import GNeVA
    from gneva_model.training.checkpoint import (
        CHECKPOINT_FORMAT,
        FINAL,
        checkpoint_path,
        save_checkpoint,
        write_json_atomic,
    )

    run = tmp_path_factory.mktemp("run")
    torch.manual_seed(0)
    cfg = GnevaConfig(hidden_size=16, subgraph_layers=1, context_layers=1, history_steps=10)
    model = GNeVA(cfg)
    write_json_atomic(
        {
            "model": cfg.to_dict(),
            "train": TrainConfig().to_dict(),
            "data": {"cache": None, "split": "val", "history_steps": 10},
        },
        run / "config.json",
    )
    save_checkpoint(
        checkpoint_path(run, FINAL), {"format": CHECKPOINT_FORMAT, "model": model.state_dict()}
    )
    return run


def _ids(cache: Path) -> list[str]:
    return pl.read_parquet(cache / "index.parquet")["sample_id"].to_list()


def test_eval_writes_json_markdown_and_submission(
    val_cache: Path, tiny_run: Path, tmp_path: Path
) -> None:
    out, md, sub = tmp_path / "m.json", tmp_path / "m.md", tmp_path / "sub"
    res = CliRunner().invoke(
        cli,
        [
            "eval", "--run", str(tiny_run), "--cache", str(val_cache), "--split", "small_val",
            "--by", "location", "--out", str(out), "--markdown", str(md),
            "--submission", str(sub), "--no-progress", "--batch-size", "32",
        ],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    js = json.loads(out.read_text())
    n = pl.read_parquet(val_cache / "splits" / SMALL).height
    assert js["num_samples"] == n and js["split"] == "small_val"
    assert set(js["models"]) == {"gneva", "constant_velocity", "constant_velocity_k6"}
    groups = js["models"]["gneva"]
    assert sum(v["count"] for g, v in groups.items() if g != "all") == groups["all"]["count"] == n
    assert groups["all"]["goalNLL"] is not None
    assert "| gneva |" in res.output and md.read_text() in res.output
    index = pl.read_parquet(val_cache / "index.parquet")
    small = pl.read_parquet(val_cache / "splits" / SMALL)
    locations = set(index.join(small, on="sample_id")["location"])
    assert sorted(p.name for p in sub.iterdir()) == sorted(f"{loc}_sub.csv" for loc in locations)
    rows = sum(pl.read_csv(p).height for p in sub.iterdir())
    assert rows == n * 30


def test_eval_scenario_filter_and_baselines_only(val_cache: Path, tmp_path: Path) -> None:
    index = pl.read_parquet(val_cache / "index.parquet")
    label = index["scenario_label"][0]
    out = tmp_path / "m.json"
    res = CliRunner().invoke(
        cli,
        [
            "eval", "--cache", str(val_cache), "--baselines-only", "--scenario", label,
            "--metrics", "argoverse", "--out", str(out), "--no-progress",
        ],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    js = json.loads(out.read_text())
    assert "gneva" not in js["models"]
    expected = index.filter(pl.col("scenario_label") == label).height
    assert js["models"]["constant_velocity"]["all"]["count"] == expected
    assert set(js["models"]["constant_velocity"]["all"]) == {
        "ADE_of_minFDE6", "minFDE6", "MR6_argoverse", "brier-minFDE6", "goalNLL", "count",
    }  # fmt: skip


@pytest.mark.parametrize("k", [1, 3, 6])
def test_eval_metric_names_come_from_k(
    val_cache: Path, tiny_run: Path, tmp_path: Path, k: int
) -> None:
    out = tmp_path / "m.json"
    res = CliRunner().invoke(
        cli,
        [
            "eval", "--run", str(tiny_run), "--cache", str(val_cache), "--split", "small_val",
            "--k", str(k), "--out", str(out), "--no-progress",
        ],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    js = json.loads(out.read_text())
    expected = [f"minADE{k}", f"ADE_of_minFDE{k}", f"minFDE{k}", f"MR{k}_argoverse"]
    expected += [f"MR{k}_interaction", f"brier-minFDE{k}", "goalNLL"]
    expected += ["cov50", "cov80", "cov95", "calErr", "gtLevel", "area80_med", "area80_mean"]
    expected += ["roadMass", f"roadGoals{k}", "roadGT", "modes2", "options2"]
    assert js["metrics"] == expected
    assert set(js["models"]) == {"gneva", "constant_velocity", f"constant_velocity_k{k}"}
    assert set(js["models"]["gneva"]["all"]) == {*expected, "count"}
    header = next(line for line in res.output.splitlines() if line.startswith("| model |"))
    assert header == "| model | " + " | ".join(expected) + " |"
    if k != 6:
        assert "minFDE6" not in res.output


def test_eval_warns_about_samples_the_run_was_trained_on(
    val_cache: Path, tiny_run: Path, tmp_path: Path
) -> None:
    import shutil

    from gneva_model.training.train import write_selection

    run = tmp_path / "run"
    shutil.copytree(tiny_run, run)
    small = pl.read_parquet(val_cache / "splits" / SMALL)["sample_id"].to_numpy()
    write_selection(run, small[:3])
    out = tmp_path / "m.json"
    res = CliRunner().invoke(
        cli,
        [
            "eval", "--run", str(run), "--cache", str(val_cache), "--split", "small_val",
            "--out", str(out), "--no-progress",
        ],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    assert f"3 of the {len(small)} scored samples are in the run's training selection" in res.output
    assert json.loads(out.read_text())["num_seen_in_training"] == 3


@pytest.mark.parametrize(
    ("args", "message"),
    [
        pytest.param(["--split", "nosuchsplit", "--baselines-only"], "unknown split", id="split"),
        pytest.param([], "--run is required", id="no-run"),
        pytest.param(["--run", "/nonexistent/run"], "not a gneva run directory", id="bad-run"),
        pytest.param(["--runs", "a=/x"], "go together", id="matrix-half"),
    ],
)
def test_eval_errors_are_clean(val_cache: Path, args: list[str], message: str) -> None:
    res = CliRunner().invoke(cli, ["eval", "--cache", str(val_cache), "--no-progress", *args])
    assert res.exit_code != 0
    assert message in res.output
    assert "Traceback" not in res.output


def test_viz_writes_png_and_reports_unknown_ids(
    val_cache: Path, tiny_run: Path, tmp_path: Path
) -> None:
    import matplotlib.image as mpimg

    sid = _ids(val_cache)[3]
    png = tmp_path / "v.png"
    res = CliRunner().invoke(
        cli,
        [
            "viz", "--run", str(tiny_run), "--cache", str(val_cache), "--sample", sid,
            "--out", str(png), "--radius-panel", "0,10",
        ],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    assert png.stat().st_size > 10_000 and float(mpimg.imread(png)[..., :3].var()) > 1e-3
    res = CliRunner().invoke(
        cli,
        [
            "viz", "--run", str(tiny_run), "--cache", str(val_cache), "--sample", "x/y",
            "--out", str(png),
        ],
    )  # fmt: skip
    assert res.exit_code == 1 and "gneva info" in res.output and "Traceback" not in res.output


def test_cross_scenario_matrix_cli(val_cache: Path, tiny_run: Path, tmp_path: Path) -> None:
    out = tmp_path / "matrix.json"
    res = CliRunner().invoke(
        cli,
        [
            "eval", "--cache", str(val_cache), "--runs", f"a={tiny_run},b={tiny_run}",
            "--matrix-splits", "val=small_val", "--out", str(out), "--no-progress",
        ],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    table = json.loads(out.read_text())["matrix"]
    assert set(table) == {"a", "b"} and table["a"]["val"] == pytest.approx(table["b"]["val"])


def _cell(cache: Path, run: Path, tmp_path: Path, *args: str) -> tuple[float, float, str]:
    """(matrix cell, ``gneva eval``'s value of the same metric, matrix stderr) for ``args``."""
    metric = args[args.index("--metric") + 1] if "--metric" in args else "minFDE6"
    matrix, tables = tmp_path / "matrix.json", tmp_path / "eval.json"
    common = ["--cache", str(cache), "--no-progress", "--batch-size", "32"]
    res = CliRunner().invoke(
        cli,
        ["eval", *common, "--runs", f"a={run}", "--matrix-splits", "val=small_val",
         "--out", str(matrix), *args],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    eval_args = [a for a in args if a not in ("--metric", metric)]
    ev = CliRunner().invoke(
        cli,
        ["eval", *common, "--run", str(run), "--split", "small_val", "--out", str(tables),
         *eval_args],
    )  # fmt: skip
    assert ev.exit_code == 0, ev.output
    cell = json.loads(matrix.read_text())["matrix"]["a"]["val"]
    return cell, json.loads(tables.read_text())["models"]["gneva"]["all"][metric], res.stderr


@pytest.mark.parametrize(
    "args",
    [
        pytest.param((), id="defaults"),
        pytest.param(("--nms-radius-m", "3", "--nms-iou", "0"), id="r3-gamma0"),
        pytest.param(("--nms-radius-m", "0.5", "--nms-iou", "0.5"), id="r0.5-gamma0.5"),
        pytest.param(("--k", "3", "--metric", "minFDE3"), id="k3"),
    ],
)
def test_matrix_scores_with_the_settings_of_gneva_eval(
    val_cache: Path, tiny_run: Path, tmp_path: Path, args: tuple[str, ...]
) -> None:
    """A real (untrained) GNeVA: the matrix cell is ``gneva eval``'s figure for the same K, r, γ."""
    cell, expected, _ = _cell(val_cache, tiny_run, tmp_path, *args)
    assert cell == pytest.approx(expected, rel=1e-9)


def test_matrix_settings_change_the_cells(val_cache: Path, tiny_run: Path, tmp_path: Path) -> None:
    default, _, _ = _cell(val_cache, tiny_run, tmp_path)
    wide, _, _ = _cell(val_cache, tiny_run, tmp_path, "--nms-radius-m", "3", "--nms-iou", "0")
    assert abs(default - wide) > 1e-3


def test_matrix_warns_about_samples_the_run_was_trained_on(
    val_cache: Path, tiny_run: Path, tmp_path: Path
) -> None:
    import shutil

    from gneva_model.training.train import write_selection

    run = tmp_path / "run"
    shutil.copytree(tiny_run, run)
    small = pl.read_parquet(val_cache / "splits" / SMALL)["sample_id"].to_numpy()
    write_selection(run, small[:3])
    _, _, stderr = _cell(val_cache, run, tmp_path)
    assert f"3 of the {len(small)} scored samples are in the run's training selection" in stderr


def test_eval_warns_about_a_recording_the_run_was_trained_on(
    leaked_cache: Path, tiny_run: Path, tmp_path: Path
) -> None:
    """Trained on a recording's ``train`` half, scored on its ``val`` half: no id is shared."""
    import shutil

    from gneva_model.training.train import write_selection

    run = tmp_path / "run"
    shutil.copytree(tiny_run, run)
    index = pl.read_parquet(leaked_cache / "index.parquet")
    train = index.filter(pl.col("split") == "train")["sample_id"].to_numpy()
    n_val = index.filter(pl.col("split") == "val").height
    write_selection(run, train)
    out = tmp_path / "m.json"
    res = CliRunner().invoke(
        cli,
        ["eval", "--run", str(run), "--cache", str(leaked_cache), "--split", "val",
         "--out", str(out), "--no-progress", "--batch-size", "64"],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    js = json.loads(out.read_text())
    assert js["num_seen_in_training"] == 0 and js["num_units_in_training"] == n_val
    assert f"{n_val} of the {n_val} scored samples come from a recording" in res.stderr


@pytest.mark.slow
def test_eval_a_trained_run(val_cache: Path, tmp_path: Path) -> None:
    """End to end with gneva_model.training.train (one short epoch) and load_run."""
    from gneva_model.config import GnevaConfig, TrainConfig
    from gneva_model.training.train import TrainOptions, train

    run = train(
        val_cache,
        tmp_path / "run",
        TrainOptions(
            model_config=GnevaConfig(hidden_size=16, subgraph_layers=1, context_layers=1),
            train_config=TrainConfig(epochs=1, batch_size=64),
            progress=False,
        ),
        split="small_val",
        allow_eval_rows=True,
    )
    out = tmp_path / "m.json"
    res = CliRunner().invoke(
        cli,
        ["eval", "--run", str(run), "--cache", str(val_cache), "--out", str(out), "--no-progress"],
    )
    assert res.exit_code == 0, res.output
    assert json.loads(out.read_text())["models"]["gneva"]["all"]["count"] > 0


def test_eval_density_columns_and_plots(val_cache: Path, tiny_run: Path, tmp_path: Path) -> None:
    """--metrics density with --plots: the PNGs are written; density columns only for gneva."""
    out, plots = tmp_path / "m.json", tmp_path / "plots"
    args = [
        "eval", "--run", str(tiny_run), "--cache", str(val_cache), "--split", "small_val",
        "--metrics", "density", "--by", "location", "--out", str(out), "--plots", str(plots),
        "--no-progress", "--density-temperature", "0.5",
    ]  # fmt: skip
    res = CliRunner().invoke(cli, args)
    assert res.exit_code == 0, res.output
    for name in ("reliability.png", "sharpness.png"):
        png = plots / name
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 5000
    js = json.loads(out.read_text())
    g, cv = js["models"]["gneva"]["all"], js["models"]["constant_velocity_k6"]["all"]
    assert all(g[c] is not None for c in ("cov50", "cov80", "cov95", "calErr", "area80_med"))
    assert 0.0 <= g["roadMass"] <= 1.0 and g["area80_med"] > 0
    assert cv["cov80"] is None and cv["roadGoals6"] is not None
    # the INTERACTION ground-truth goals lie on the lanelets far more often than not
    assert g["roadGT"] == cv["roadGT"] and g["roadGT"] > 0.7
    # τ = 0.5 shrinks every component by 2 (its area by 4; the union's a little less)
    res1 = CliRunner().invoke(cli, [*args[:-2], "--density-temperature", "1.0", "--out", str(out)])
    assert res1.exit_code == 0, res1.output
    g1 = json.loads(out.read_text())["models"]["gneva"]["all"]
    assert g1["area80_med"] > 2.5 * g["area80_med"]
    assert g1["cov80"] >= g["cov80"]


def test_eval_road_weight_moves_density_and_goals_onto_the_road(
    val_cache: Path, tiny_run: Path, tmp_path: Path
) -> None:
    """--road-weight ε < 1: the density's road mass and the goals' road share go up."""
    out = tmp_path / "m.json"
    base = [
        "eval", "--run", str(tiny_run), "--cache", str(val_cache), "--split", "small_val",
        "--metrics", "density", "--out", str(out), "--no-progress",
    ]  # fmt: skip
    got = {}
    for eps in ("1.0", "0.05"):
        res = CliRunner().invoke(cli, [*base, "--road-weight", eps])
        assert res.exit_code == 0, res.output
        got[eps] = json.loads(out.read_text())["models"]["gneva"]["all"]
    assert got["0.05"]["roadMass"] > got["1.0"]["roadMass"] + 0.05
    assert got["0.05"]["roadGoals6"] >= got["1.0"]["roadGoals6"]
    assert got["0.05"]["roadGT"] == got["1.0"]["roadGT"]  # the reference does not move
    bad = CliRunner().invoke(cli, [*base, "--road-weight", "0"])
    assert bad.exit_code != 0 and "--road-weight" in bad.output
