"""``gneva eval`` / ``gneva viz`` of a T = 30, H = 10 run (INTERACTION's lengths) on caches of
other lengths: the real Argoverse 2 (H = 50, T = 60) and Argoverse 1 (H = 20) sample files."""

from __future__ import annotations

import json
from pathlib import Path

import polars as pl
import pytest
from click.testing import CliRunner
from gneva_cli.main import cli

from tests.reliability.test_bad_runs import tiny_run


@pytest.fixture(scope="module")
def av2_cache(argoverse2_root: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    from gneva_data.cache.prep import prep

    out = tmp_path_factory.mktemp("av2")
    prep("argoverse2", argoverse2_root, out, workers=1, progress=False)
    return out


@pytest.fixture(scope="module")
def run30(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tiny_run(tmp_path_factory.mktemp("run"))


def _invoke(*args: object) -> tuple[int, str, str]:
    res = CliRunner().invoke(cli, [str(a) for a in args])
    return res.exit_code, res.stdout, res.stderr


def test_eval_of_a_T30_run_on_argoverse2_cuts_with_notices(
    av2_cache: Path, run30: Path, tmp_path: Path
) -> None:
    out = tmp_path / "m.json"
    code, stdout, stderr = _invoke(
        "eval", "--run", run30, "--cache", av2_cache, "--split", "val", "--no-progress",
        "--out", out,
    )  # fmt: skip
    assert code == 0, stdout + stderr
    assert "futures cut to the run's T = 30 steps" in stderr and "have 60" in stderr
    assert "histories cut to the run's 10 steps" in stderr
    js = json.loads(out.read_text())
    n_val = pl.read_parquet(av2_cache / "index.parquet").filter(pl.col("split") == "val").height
    assert js["models"]["gneva"]["all"]["count"] == n_val > 0
    # --future-steps scores fewer steps: the CV's error grows with the horizon
    code, _, stderr = _invoke(
        "eval", "--run", run30, "--cache", av2_cache, "--split", "val", "--no-progress",
        "--out", tmp_path / "m10.json", "--future-steps", "10",
    )  # fmt: skip
    assert code == 0 and "first 10 of 60" in stderr
    short = json.loads((tmp_path / "m10.json").read_text())["models"]["constant_velocity"]
    assert short["all"]["minFDE6"] < js["models"]["constant_velocity"]["all"]["minFDE6"]


def test_viz_on_argoverse2_and_out_folders(av2_cache: Path, run30: Path, tmp_path: Path) -> None:
    sample = pl.read_parquet(av2_cache / "index.parquet").filter(pl.col("split") == "val")[
        "sample_id"
    ][0]
    base = ("viz", "--run", run30, "--cache", av2_cache, "--sample", sample)
    expected_name = sample.replace("/", "_") + ".png"
    code, stdout, stderr = _invoke(*base, "--out", f"{tmp_path / 'figs'}/")
    assert code == 0, stdout + stderr
    assert "futures cut" in stderr
    written = tmp_path / "figs" / expected_name
    assert stdout.strip() == f"wrote {written}" and written.is_file()
    # an existing folder without the slash: the same file inside it
    code, stdout, _ = _invoke(*base, "--out", tmp_path / "figs")
    assert code == 0 and stdout.strip() == f"wrote {written}"
    # a name without extension: .png added, and the printed path is the real one
    code, stdout, _ = _invoke(*base, "--out", tmp_path / "fig")
    assert code == 0 and stdout.strip() == f"wrote {tmp_path / 'fig.png'}"
    assert (tmp_path / "fig.png").is_file() and not (tmp_path / "fig").exists()
