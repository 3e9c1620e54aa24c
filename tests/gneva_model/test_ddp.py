"""Multi-process training: ``torchrun --standalone --nproc_per_node=2 -m gneva_cli.main train``
with 2 CPU (gloo) processes on a tiny cache written with the cache writers."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from gneva_model.training.checkpoint import load_run
from tests.helpers import random_samples, write_cache

N_SAMPLES, BATCH, WORLD = 10, 2, 2


@pytest.mark.slow
@pytest.mark.skipif(not torch.distributed.is_available(), reason="torch.distributed missing")
def test_torchrun_two_cpu_processes(tmp_path: Path) -> None:
    cache = write_cache(tmp_path / "cache", random_samples(N_SAMPLES), shard="a.mcap")
    cfg = tmp_path / "cfg.json"
    cfg.write_text(
        json.dumps(
            {
                "model": {
                    "hidden_size": 16,
                    "num_heads": 2,
                    "subgraph_layers": 2,
                    "context_layers": 1,
                },
                "train": {"warmup_steps": 1, "log_every": 1},
            }
        )
    )
    run = tmp_path / "run"
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--standalone",
        f"--nproc_per_node={WORLD}",
    ]
    cmd += ["-m", "gneva_cli.main", "train", "--cache", str(cache), "--out", str(run)]
    cmd += ["--config", str(cfg), "--epochs", "2", "--trajectory-epochs", "1"]
    cmd += ["--batch-size", str(BATCH), "--no-progress"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    for key in ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT"):
        env.pop(key, None)
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert proc.stdout.count("run: ") == 1  # only rank 0 reports
    steps_per_epoch = math.ceil(math.ceil(N_SAMPLES / WORLD) / BATCH)
    lines = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    steps = [x["global_step"] for x in lines if x["event"] == "step"]
    # each step logged once (rank 0 only), each process saw its half of the samples
    assert steps == list(range(1, 3 * steps_per_epoch + 1))
    model, config = load_run(run)
    assert config.train is not None and config.train.batch_size == BATCH
    assert all(torch.isfinite(p).all() for p in model.parameters())


@pytest.mark.slow
@pytest.mark.skipif(not torch.distributed.is_available(), reason="torch.distributed missing")
def test_torchrun_budget_run_ends_with_both_ranks_at_the_same_step(tmp_path: Path) -> None:
    """``--max-minutes 0.25`` on 2 gloo ranks: rank 0 plans and decides every stop.

    Ranks that planned and stopped on their own clocks disagreed on the steps and hung in the
    next collective (at the start of stage 2); the subprocess timeout catches a hang.
    """
    cache = write_cache(tmp_path / "cache", random_samples(40), shard="a.mcap")
    run = tmp_path / "run"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone"]
    cmd += [f"--nproc_per_node={WORLD}", "-m", "gneva_cli.main", "train"]
    cmd += ["--cache", str(cache), "--out", str(run), "--max-minutes", "0.25"]
    cmd += ["--hidden-size", "16", "--batch-size", str(BATCH), "--no-progress"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    for key in ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT"):
        env.pop(key, None)
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120, env=env)
    except subprocess.TimeoutExpired as exc:
        pytest.fail(f"the 15 s budget run hung (ranks disagree): {exc.stderr!r}")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    lines = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    agree = next(x for x in lines if x["event"] == "ranks_agree")
    finished = next(x for x in lines if x["event"] == "finished")
    assert agree["ranks"] == [finished["global_step"]] * WORLD
    stages = json.loads((run / "schedule.json").read_text())["stages"]
    assert stages["spatial"]["steps"] + stages["trajectory"]["steps"] == finished["global_step"]
