"""``gneva train`` option errors and resume bookkeeping (issue 10: runs)."""

from __future__ import annotations

import json
from pathlib import Path

from click.testing import CliRunner
from gneva_cli.main import cli

from tests.cli.test_train_cli import _cache, _config


def _train(*args: str | Path) -> tuple[int, str]:
    result = CliRunner().invoke(cli, ["train", *(str(a) for a in args), "--no-progress"])
    return result.exit_code, result.output


def test_epochs_zero_without_trajectory_epochs_refuses(tmp_path: Path) -> None:
    cache = _cache(tmp_path / "cache")
    code, text = _train("--cache", cache, "--out", tmp_path / "run", "--epochs", "0")
    assert code == 2 and "--epochs" in text and "--trajectory-epochs" in text, text
    assert "Traceback" not in text and not (tmp_path / "run").exists()


def test_resume_of_a_missing_run_is_an_error(tmp_path: Path) -> None:
    cache = _cache(tmp_path / "cache")
    code, text = _train("--cache", cache, "--out", tmp_path / "nope", "--resume")
    assert code == 1 and "--resume" in text and str(tmp_path / "nope") in text, text
    assert "Traceback" not in text


def test_metrics_have_each_step_once_after_resume(tmp_path: Path) -> None:
    cache = _cache(tmp_path / "cache", n=8)
    cfg = _config(tmp_path / "cfg.json", {"warmup_steps": 1, "log_every": 1})
    run = tmp_path / "run"
    base: list[str | Path] = ["--cache", cache, "--out", run, "--config", cfg]
    base += ["--epochs", "2", "--batch-size", "2"]
    code, text = _train(*base, "--max-steps", "3")
    assert code == 0, text
    metrics = run / "metrics.jsonl"
    # a run killed after its checkpoint had logged two more steps and a torn line
    with metrics.open("a") as fh:
        fh.write(json.dumps({"event": "step", "stage": "spatial", "global_step": 4}) + "\n")
        fh.write(json.dumps({"event": "step", "stage": "spatial", "global_step": 5}) + "\n")
        fh.write('{"event": "step", "glob')
    code, text = _train(*base, "--resume")
    assert code == 0, text
    records = [json.loads(line) for line in metrics.read_text().splitlines()]
    steps = [r["global_step"] for r in records if r.get("event") == "step"]
    assert len(steps) == len(set(steps)), steps
    assert steps == list(range(1, max(steps) + 1))
    assert records[-1]["event"] == "finished"
