"""Batch logs: the CLI with its output redirected to a file (as under nohup, Slurm, a pipe).

Standard error is not a terminal there, so no progress bar may be drawn: every line is
complete (no ``\\r``), there is one ``step:`` line per interval, one ``epoch:`` line per epoch,
the plan first and a summary last; ``--quiet`` prints nothing.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner
from gneva_cli.main import cli

from tests.helpers import random_samples, write_cache

TINY = {"hidden_size": 16, "num_heads": 2, "subgraph_layers": 2, "context_layers": 1}


def _gneva(args: list[str], log: Path, cwd: Path) -> int:
    """Run ``gneva ARGS`` with stdout and stderr going to the file ``log``."""
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    with log.open("wb") as fh:
        return subprocess.run(
            [sys.executable, "-m", "gneva_cli.main", *args],
            stdout=fh,
            stderr=fh,
            stdin=subprocess.DEVNULL,
            cwd=cwd,
            env=env,
            timeout=300,
        ).returncode


def _records(run: Path, event: str) -> list[dict]:
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    return [r for r in rows if r.get("event") == event]


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("logs")
    cache = write_cache(root / "cache", random_samples(6), shard="a.mcap")
    cfg = root / "cfg.json"
    cfg.write_text(json.dumps({"model": TINY, "train": {"warmup_steps": 1, "log_every": 1}}))
    return cache, cfg


@pytest.mark.slow
def test_train_log_to_a_file(tiny: tuple[Path, Path], tmp_path: Path) -> None:
    cache, cfg = tiny
    run, log = tmp_path / "run", tmp_path / "train.log"
    args = ["train", "--cache", str(cache), "--out", str(run), "--config", str(cfg)]
    args += ["--epochs", "2", "--batch-size", "3", "--progress-interval", "0"]
    assert _gneva(args, log, tmp_path) == 0, log.read_text()
    text = log.read_text()
    lines = text.splitlines()
    assert "\r" not in text
    # interval 0: one step line per logged step (log_every 1: every step), one per epoch
    steps, epochs = _records(run, "step"), _records(run, "epoch")
    assert len(steps) == 2 * 2 * 2  # 2 stages x 2 epochs x 2 batches of 3
    assert sum(line.startswith("step: ") for line in lines) == len(steps)
    assert sum(line.startswith("epoch: ") for line in lines) == len(epochs) == 4
    # the plan of each stage before its steps, the summary and the run at the end
    assert lines[0].startswith("plan: spatial: 4 steps (2 epochs of 2 steps, batch 3")
    assert sum(line.startswith("plan: trajectory: 4 steps") for line in lines) == 1
    assert lines[-2].startswith("summary: 8 steps") and "spatial 4 steps" in lines[-2]
    assert lines[-1] == f"run: {run}"
    first = next(line for line in lines if line.startswith("step: "))
    for field in ("spatial", "epoch 1/2", "step 1/4", "loss ", "kl_nw ", "lr ", "samples/s"):
        assert field in first, (field, first)
    assert "ETA" in first


@pytest.mark.slow
def test_train_log_interval_limits_the_step_lines(tiny: tuple[Path, Path], tmp_path: Path) -> None:
    cache, cfg = tiny
    run, log = tmp_path / "run", tmp_path / "train.log"
    args = ["train", "--cache", str(cache), "--out", str(run), "--config", str(cfg)]
    args += ["--epochs", "2", "--batch-size", "3", "--no-progress"]  # default interval: 10 s
    assert _gneva(args, log, tmp_path) == 0, log.read_text()
    lines = log.read_text().splitlines()
    # a run of a few seconds: only the first step of each stage gets a step line
    assert sum(line.startswith("step: ") for line in lines) == 2
    assert sum(line.startswith("epoch: ") for line in lines) == 4
    assert any(line.startswith("summary: ") for line in lines)


@pytest.mark.slow
def test_train_quiet_prints_nothing(tiny: tuple[Path, Path], tmp_path: Path) -> None:
    cache, cfg = tiny
    run, log = tmp_path / "run", tmp_path / "train.log"
    args = ["train", "--cache", str(cache), "--out", str(run), "--config", str(cfg)]
    assert _gneva([*args, "--epochs", "1", "--batch-size", "3", "--quiet"], log, tmp_path) == 0
    assert log.read_text() == ""
    assert (run / "checkpoints" / "final.pt").is_file()
    # errors still are printed
    assert _gneva([*args, "--epochs", "1", "--quiet"], log, tmp_path) == 1
    assert log.read_text().startswith("Error: ") and "--resume" in log.read_text()


@pytest.mark.slow
def test_prep_and_eval_logs_to_a_file(interaction_root: Path, tmp_path: Path) -> None:
    cache, log = tmp_path / "cache", tmp_path / "prep.log"
    args = ["prep", "--dataset", "interaction", "--raw", str(interaction_root)]
    args += ["--out", str(cache), "--splits", "val", "--workers", "1", "--limit", "1"]
    assert _gneva([*args, "--progress-interval", "0"], log, tmp_path) == 0, log.read_text()
    text = log.read_text()
    assert "\r" not in text
    done = [line for line in text.splitlines() if line.startswith("gneva prep: done, ")]
    assert len(done) == 1 and "samples " in done[0], text
    assert f"cache: {cache}" in text
    quiet = tmp_path / "quiet.log"
    assert _gneva(["prep", "--out", str(cache), "--merge", "--quiet"], quiet, tmp_path) == 0
    assert quiet.read_text() == ""

    elog = tmp_path / "eval.log"
    eargs = ["eval", "--baselines-only", "--cache", str(cache), "--split", "val"]
    assert _gneva([*eargs, "--batch-size", "8", "--progress-interval", "0"], elog, tmp_path) == 0
    etext = elog.read_text()
    assert "\r" not in etext
    eval_lines = [line for line in etext.splitlines() if line.startswith("eval: ")]
    assert eval_lines and eval_lines[-1].startswith("eval: done, "), etext
    n_batches = int(eval_lines[-1].split("/")[1].split()[0])
    assert len(eval_lines) == n_batches  # one per batch at interval 0 (the last: "done")
    assert "constant_velocity" in etext  # the table


def test_train_lines_in_process(tiny: tuple[Path, Path], tmp_path: Path) -> None:
    """The default suite's check (the file-redirected runs above are slow): click's runner
    captures standard error into a buffer, which is not a terminal either."""
    cache, cfg = tiny
    run = tmp_path / "run"
    args = ["train", "--cache", str(cache), "--out", str(run), "--config", str(cfg)]
    args += ["--epochs", "1", "--batch-size", "3", "--progress-interval", "0"]
    result = CliRunner().invoke(cli, args)
    assert result.exit_code == 0, result.output
    lines = result.output.splitlines()
    assert "\r" not in result.output
    assert sum(line.startswith("step: ") for line in lines) == len(_records(run, "step")) == 4
    assert [line.split(",")[0] for line in lines if line.startswith("epoch: ")] == [
        "epoch: spatial 1/1",
        "epoch: trajectory 1/1",
    ]
    assert lines[0].startswith("plan: spatial") and lines[-2].startswith("summary: 4 steps")
    quiet = CliRunner().invoke(cli, [*args[:4], str(tmp_path / "q"), *args[5:], "--quiet"])
    assert quiet.exit_code == 0 and quiet.output == ""
