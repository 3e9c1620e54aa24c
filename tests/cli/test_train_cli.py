"""Tests of ``gneva train`` (click runner on a tiny cache written with the cache writers)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner
from gneva_cli.main import cli

from tests.helpers import random_samples, write_cache

TINY_MODEL = {"hidden_size": 16, "num_heads": 2, "subgraph_layers": 2, "context_layers": 1}


def _cache(root: Path, n: int = 6) -> Path:
    return write_cache(root, random_samples(n), shard="a.mcap")


def _config(path: Path, train: dict | None = None) -> Path:
    path.write_text(json.dumps({"model": TINY_MODEL, "train": train or {"warmup_steps": 1}}))
    return path


def test_train_command_writes_run(tmp_path: Path) -> None:
    cache = _cache(tmp_path / "cache")
    cfg = _config(tmp_path / "cfg.json", {"warmup_steps": 1, "batch_size": 99})
    args = ["train", "--cache", str(cache), "--out", str(tmp_path / "run"), "--config", str(cfg)]
    args += ["--epochs", "1", "--trajectory-epochs", "2", "--batch-size", "4", "--seed", "3"]
    result = CliRunner().invoke(cli, [*args, "--no-progress"])
    assert result.exit_code == 0, result.output
    assert f"run: {tmp_path / 'run'}" in result.output
    config = json.loads((tmp_path / "run" / "config.json").read_text())
    assert config["model"]["hidden_size"] == 16
    # command-line options override the file
    assert config["train"]["batch_size"] == 4 and config["train"]["seed"] == 3
    assert config["train"]["epochs"] == 1 and config["train"]["trajectory_epochs"] == 2
    assert config["train"]["warmup_steps"] == 1
    assert (tmp_path / "run" / "checkpoints" / "final.pt").is_file()
    # a second run into the same directory needs --resume
    again = CliRunner().invoke(cli, [*args, "--no-progress"])
    assert again.exit_code == 1 and "--resume" in again.output
    assert "Traceback" not in again.output


def test_max_steps_then_resume(tmp_path: Path) -> None:
    cache = _cache(tmp_path / "cache")
    cfg = _config(tmp_path / "cfg.json")
    run = tmp_path / "run"
    base = [
        "train",
        "--cache",
        str(cache),
        "--out",
        str(run),
        "--config",
        str(cfg),
        "--no-progress",
    ]
    base += ["--epochs", "1", "--batch-size", "3"]
    first = CliRunner().invoke(cli, [*base, "--max-steps", "1"])
    assert first.exit_code == 0, first.output
    assert not (run / "checkpoints" / "final.pt").exists()
    second = CliRunner().invoke(cli, [*base, "--resume"])
    assert second.exit_code == 0, second.output
    assert (run / "checkpoints" / "final.pt").is_file()


@pytest.mark.parametrize(
    ("content", "extra", "message"),
    [
        pytest.param("{not json", [], "invalid JSON at line 1", id="bad-json"),
        pytest.param('{"optim": {}}', [], "unknown section", id="unknown-section"),
        pytest.param('{"model": {"hidden": 1}}', [], "unknown key", id="unknown-model-key"),
        pytest.param('{"train": {"epochs": "many"}}', [], "epochs", id="bad-type"),
        pytest.param("{}", ["--device", "cuda"], "cuda", id="no-cuda"),
    ],
)
def test_config_errors_are_clean(
    tmp_path: Path, content: str, extra: list[str], message: str
) -> None:
    import torch

    if extra and torch.cuda.is_available():
        pytest.skip("CUDA is available here")
    cache = _cache(tmp_path / "cache", n=2)
    cfg = tmp_path / "cfg.json"
    cfg.write_text(content)
    args = ["train", "--cache", str(cache), "--out", str(tmp_path / "run"), "--config", str(cfg)]
    result = CliRunner().invoke(cli, [*args, *extra, "--no-progress"])
    assert result.exit_code == 1, result.output
    assert message in result.output and "Traceback" not in result.output


def test_missing_cache_is_clean(tmp_path: Path) -> None:
    result = CliRunner().invoke(
        cli, ["train", "--cache", str(tmp_path / "nope"), "--out", str(tmp_path / "run")]
    )
    assert result.exit_code == 1
    assert "cache folder not found" in result.output
