"""A run's config.json read once as a RunConfig (gneva_model/training/run_config.py); old files load."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from gneva_data.errors import ConfigError
from gneva_model.config import GnevaConfig, TrainConfig
from gneva_model.training.run_config import RunConfig, read_run


def _write(run: Path, obj: object) -> Path:
    run.mkdir(parents=True, exist_ok=True)
    (run / "config.json").write_text(json.dumps(obj))
    return run


def test_a_current_file_gives_every_part(tmp_path: Path) -> None:
    model = GnevaConfig(hidden_size=16, history_steps=10, future_steps=30).to_dict()
    train = TrainConfig(batch_size=4).to_dict()
    eff = {"spatial": {"steps": 20}}
    obj = {"model": model, "train": train, "data": {"split": "train", "history_steps": 8}}
    cfg = read_run(_write(tmp_path / "run", {**obj, "effective_schedule": eff}))
    assert cfg.model.hidden_size == 16 and cfg.train == TrainConfig(batch_size=4)
    assert cfg.history_steps == 8  # the data section's H wins over the model's
    assert cfg.future_steps == 30 and cfg.effective_schedule == eff
    assert cfg.data["split"] == "train" and cfg.raw["model"] == model


@pytest.mark.parametrize(
    ("obj", "history", "future"),
    [
        pytest.param({"model": {"history_steps": 10}}, 10, None, id="model-section-only"),
        pytest.param({"model": {}, "data": {"history_steps": None}}, None, None, id="no-h"),
        pytest.param({"model": {"future_steps": 60}, "data": {}}, None, 60, id="t-only"),
    ],
)
def test_older_files_load(
    tmp_path: Path, obj: dict, history: int | None, future: int | None
) -> None:
    cfg = read_run(_write(tmp_path / "run", obj))
    assert (cfg.history_steps, cfg.future_steps) == (history, future)
    assert cfg.train is None and cfg.effective_schedule is None and cfg.data == obj.get("data", {})


@pytest.mark.parametrize(
    ("obj", "message"),
    [
        pytest.param([1], "expected a JSON object with a 'model' section", id="not-an-object"),
        pytest.param({"train": {}}, "expected a JSON object with a 'model' section", id="no-model"),
        pytest.param({"model": {"nope": 1}}, "unknown key", id="unknown-model-key"),
        pytest.param({"model": {}, "train": {"lr": "x"}}, "key 'lr'", id="bad-train-value"),
    ],
)
def test_bad_files_are_refused(tmp_path: Path, obj: object, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        read_run(_write(tmp_path / "run", obj))
    with pytest.raises(ConfigError, match=message):
        RunConfig.from_json(obj)


def test_a_folder_without_the_file_is_not_a_run(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="not a gneva run directory"):
        read_run(tmp_path)


def test_a_run_without_the_density_keys_is_the_paper_model_whatever_the_defaults(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A run saved before a key existed keeps the value it was trained with (LEGACY_MODEL_KEYS),
    even when today's defaults are others (a config class with other defaults here); a saved
    key wins."""
    from dataclasses import dataclass

    from gneva_model.config import LEGACY_MODEL_KEYS
    from gneva_model.training import run_config

    @dataclass
    class OtherDefaults(GnevaConfig):
        kl_weight: float = 0.1
        assignment: str = "nearest"
        goal_means: str = "lanes"
        goal_anchor: str = "velocity"

    monkeypatch.setattr(run_config, "GnevaConfig", OtherDefaults)
    assert OtherDefaults().goal_anchor == "velocity"
    old = read_run(_write(tmp_path / "old", {"model": {"hidden_size": 16}}))
    assert {k: getattr(old.model, k) for k in LEGACY_MODEL_KEYS} == LEGACY_MODEL_KEYS
    new = {"model": {"hidden_size": 16, "goal_anchor": "velocity"}}
    assert read_run(_write(tmp_path / "new", new)).model.goal_anchor == "velocity"
