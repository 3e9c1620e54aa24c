"""A run's ``config.json`` as one typed record, read once (:func:`read_run`).

The file's format is unchanged (``gneva_model.training.train`` writes it; docs/design.md "Training"):
``{"model": GnevaConfig dict, "train": TrainConfig dict, "data": {"cache", "split",
"val_split", "history_steps", "selection"}, "effective_schedule": {stage: {...}}}``.
:class:`RunConfig` gives its parts as the config classes and the data facts the commands need
(H, T), so that no caller looks keys up by hand.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gneva_data.errors import ConfigError
from gneva_model.config import LEGACY_MODEL_KEYS, GnevaConfig, TrainConfig

#: The run directory's config file.
CONFIG_NAME = "config.json"


def _steps(sections: Mapping[str, Any], key: str, names: tuple[str, ...]) -> int | None:
    """The first non-null ``key`` of the named sections, as an int."""
    for name in names:
        value = (sections.get(name) or {}).get(key)
        if value is not None:
            return int(value)
    return None


@dataclass(frozen=True)
class RunConfig:
    """What a run was trained as and on (its ``config.json``).

    Attributes:
        model: The network's config (``model`` section).
        train: The configured training (``train`` section; None in a file without one). The
            steps that really ran are in ``effective_schedule``.
        data: The ``data`` section as written (``cache``, ``split``, ``val_split``,
            ``history_steps``, ``selection``; {} when absent).
        effective_schedule: What each stage ran (steps, warm-up used, epochs; None for a run
            that has not finished a stage or predates the section).
        history_steps: H the model was trained with (the data section's, else the model's;
            None when neither says).
        future_steps: T the model predicts (the model section's; None when it does not say).
        raw: The file's JSON object as read.
    """

    model: GnevaConfig
    train: TrainConfig | None
    data: Mapping[str, Any]
    effective_schedule: Mapping[str, Mapping[str, Any]] | None
    history_steps: int | None
    future_steps: int | None
    raw: Mapping[str, Any]

    @classmethod
    def from_json(cls, obj: object, source: str = CONFIG_NAME) -> RunConfig:
        """The record of a parsed ``config.json`` object.

        Raises:
            ConfigError: Not an object with a ``model`` section, or a section the config
                classes refuse.
        """
        if not isinstance(obj, dict) or "model" not in obj:
            raise ConfigError(f"{source}: expected a JSON object with a 'model' section")
        train = obj.get("train")
        return cls(
            model=GnevaConfig.from_dict({**LEGACY_MODEL_KEYS, **obj["model"]}),
            train=None if train is None else TrainConfig.from_dict(train),
            data=dict(obj.get("data") or {}),
            effective_schedule=obj.get("effective_schedule"),
            history_steps=_steps(obj, "history_steps", ("data", "model")),
            future_steps=_steps(obj, "future_steps", ("model",)),
            raw=obj,
        )


def read_run_config(run_dir: Path) -> dict[str, Any]:
    """``RUN/config.json`` as a dict (raises :class:`ConfigError` if missing / malformed)."""
    path = Path(run_dir) / CONFIG_NAME
    if not path.is_file():
        raise ConfigError(f"{run_dir}: not a gneva run directory ({CONFIG_NAME} not found)")
    try:
        config = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{path}: invalid JSON at line {exc.lineno}: {exc.msg}") from exc
    if not isinstance(config, dict) or "model" not in config:
        raise ConfigError(f"{path}: expected a JSON object with a 'model' section")
    return config


def read_run(run_dir: Path) -> RunConfig:
    """The :class:`RunConfig` of run directory ``run_dir``.

    Raises:
        ConfigError: No or a malformed ``config.json``.
    """
    return RunConfig.from_json(read_run_config(run_dir), str(Path(run_dir) / CONFIG_NAME))
