"""TensorBoard scalars of ``train``: every numeric field of the step / epoch records of
``metrics.jsonl`` is in the event file beside it, at the record's global step."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from gneva_model.config import GnevaConfig, TrainConfig
from gneva_model.training.tensorboard import (
    COUNTER_FIELDS,
    TensorBoardScalars,
    scalars_of,
    tensorboard_available,
)
from gneva_model.training.train import TrainOptions, train
from tests.helpers import random_samples, write_cache

TINY = GnevaConfig(hidden_size=16, num_heads=2, subgraph_layers=2, context_layers=1)

needs_tensorboard = pytest.mark.skipif(
    not tensorboard_available(),
    reason="the optional tensorboard package is not installed (pip install gneva[tensorboard])",
)


def test_scalars_of_records() -> None:
    step = {
        "event": "step",
        "stage": "spatial",
        "epoch": 0,
        "stage_step": 3,
        "global_step": 3,
        "lr": 1e-3,
        "loss": 2.5,
        "nll": 1,
        "flag": True,
        "time_s": 0.2,
    }
    assert scalars_of(step) == {"spatial/lr": 1e-3, "spatial/loss": 2.5, "spatial/nll": 1.0}
    epoch = {"event": "epoch", "stage": "trajectory", "global_step": 9, "train_loss": 0.5}
    assert scalars_of({**epoch, "val_loss": 0.7}) == {
        "trajectory/epoch/train_loss": 0.5,
        "trajectory/epoch/val_loss": 0.7,
    }
    assert scalars_of({**epoch, "val_loss": math.nan}) == {"trajectory/epoch/train_loss": 0.5}
    assert scalars_of({"event": "budget", "global_step": 0, "seconds": 3.0}) == {}


def test_disabled_writer_writes_nothing(tmp_path: Path) -> None:
    writer = TensorBoardScalars(tmp_path, enabled=False)
    writer.log({"event": "step", "stage": "spatial", "global_step": 1, "loss": 1.0})
    writer.close()
    assert not writer.active and list(tmp_path.iterdir()) == []


@needs_tensorboard
def test_event_file_holds_every_logged_scalar(tmp_path: Path) -> None:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    cache = write_cache(tmp_path / "cache", random_samples(6, seed=3, max_polylines=4))
    tc = {"epochs": 2, "trajectory_epochs": 1, "batch_size": 4, "warmup_steps": 2, "log_every": 1}
    run = train(
        cache,
        tmp_path / "run",
        TrainOptions(model_config=TINY, train_config=TrainConfig(**tc), progress=False),
        val_split="train",
    )
    events = sorted(run.glob("events.out.tfevents.*"))
    assert len(events) == 1  # beside metrics.jsonl
    acc = EventAccumulator(str(run), size_guidance={"scalars": 0})
    acc.Reload()
    got = {tag: {e.step: e.value for e in acc.Scalars(tag)} for tag in acc.Tags()["scalars"]}
    records = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    expected: dict[str, dict[int, float]] = {}
    for r in records:
        if r["event"] not in ("step", "epoch"):
            continue
        for key, value in r.items():
            if key in COUNTER_FIELDS or key in ("event", "stage") or isinstance(value, bool):
                continue
            assert isinstance(value, int | float), (key, value)
            prefix = "epoch/" if r["event"] == "epoch" else ""
            expected.setdefault(f"{r['stage']}/{prefix}{key}", {})[r["global_step"]] = value
    assert {"spatial/loss", "spatial/lr", "trajectory/loss", "trajectory/lr"} <= set(expected)
    assert {"spatial/epoch/train_loss", "spatial/epoch/val_loss"} <= set(expected)
    assert set(got) == set(expected)
    n = 0
    for tag, by_step in expected.items():
        assert set(got[tag]) == set(by_step), tag
        for step, value in by_step.items():
            assert got[tag][step] == pytest.approx(value, rel=1e-6, abs=1e-12), (tag, step)
            n += 1
    assert n == sum(len(v) for v in expected.values()) > 20
