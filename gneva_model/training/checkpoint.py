"""Run directories and checkpoints.

Layout (docs/design.md "Architecture and data flow")::

    RUN/config.json                 {"model": GnevaConfig dict, "train": TrainConfig dict,
                                     "data": {"cache", "split", "val_split", "history_steps"},
                                     "effective_schedule"} (read as a RunConfig: run_config.py)
    RUN/checkpoints/spatial_last.pt  latest stage-1 state (resumable)
    RUN/checkpoints/trajectory_last.pt latest stage-2 state (resumable)
    RUN/checkpoints/final.pt         weights after both stages
    RUN/metrics.jsonl                one JSON object per logged step / epoch

Checkpoints are ``torch.save`` files of dicts holding only tensors, numbers, strings, lists and
dicts (model / optimiser / scheduler state dicts, counters, RNG states), so they load with
``torch.load(weights_only=True)``. Every file is written to a temporary name and moved into
place (:mod:`gneva_data._io`), so a crash never leaves a half-written checkpoint behind.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from gneva_data import _io
from gneva_data.errors import ConfigError
from gneva_model.nn.model import GNeVA, GoalRegressor, build_model
from gneva_model.training.run_config import CONFIG_NAME as CONFIG_NAME  # re-exported
from gneva_model.training.run_config import RunConfig, read_run
from gneva_model.training.run_config import read_run_config as read_run_config  # re-exported

METRICS_NAME = "metrics.jsonl"
CHECKPOINT_DIR = "checkpoints"
SPATIAL_LAST = "spatial_last.pt"
TRAJECTORY_LAST = "trajectory_last.pt"
FINAL = "final.pt"
CHECKPOINT_FORMAT = 1


def checkpoint_path(run_dir: Path, name: str) -> Path:
    """``RUN/checkpoints/<name>``."""
    return Path(run_dir) / CHECKPOINT_DIR / name


def save_checkpoint(path: Path, state: dict[str, Any]) -> None:
    """``torch.save`` ``state`` to ``path`` atomically (:func:`gneva_data._io.atomic_path`)."""
    with _io.atomic_path(path) as tmp:
        torch.save(state, tmp)


def load_checkpoint(path: Path, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Load a checkpoint written by :func:`save_checkpoint` (``weights_only=True``).

    Raises:
        ConfigError: The file is missing or not a gneva checkpoint.
    """
    if not path.is_file():
        raise ConfigError(f"{path}: checkpoint not found")
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:  # torch raises many types for corrupt / foreign files
        raise ConfigError(f"{path}: not a readable gneva checkpoint ({exc})") from exc
    if (
        not isinstance(state, dict)
        or state.get("format") != CHECKPOINT_FORMAT
        or "model" not in state
    ):
        raise ConfigError(
            f"{path}: not a gneva checkpoint (expected a dict with format={CHECKPOINT_FORMAT} "
            "and 'model')"
        )
    return state


def write_json_atomic(obj: object, path: Path) -> None:
    """Write ``obj`` as JSON to ``path`` atomically, indented by 2 (the run directory's format)."""
    _io.write_json_atomic(obj, path, indent=2)


def latest_checkpoint(run_dir: Path) -> Path | None:
    """The most advanced checkpoint of a run: final, else trajectory_last, else spatial_last."""
    for name in (FINAL, TRAJECTORY_LAST, SPATIAL_LAST):
        path = checkpoint_path(run_dir, name)
        if path.is_file():
            return path
    return None


def check_device(device: str | torch.device) -> torch.device:
    """``device`` as a :class:`torch.device`, refused when this machine cannot use it.

    Raises:
        ConfigError: Not a device name, or a CUDA device while CUDA is not available (or
            an index beyond the GPUs present).
    """
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError) as exc:
        raise ConfigError(f"device {device!r}: not a torch device name ({exc})") from exc
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise ConfigError(
                f"device {str(device)!r}: CUDA is not available on this machine "
                "(torch.cuda.is_available() is False); use --device cpu"
            )
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            raise ConfigError(
                f"device {str(device)!r}: this machine has {torch.cuda.device_count()} CUDA "
                "device(s)"
            )
    return dev


def load_run(
    run_dir: str | Path, map_location: str | torch.device = "cpu"
) -> tuple[GNeVA | GoalRegressor, RunConfig]:
    """The trained model of a run directory (eval mode) and its config (:class:`RunConfig`).

    Uses ``final.pt`` when present, else the latest stage checkpoint.

    Raises:
        ConfigError: Not a run directory, no checkpoint in it, or a ``map_location`` this
            machine cannot use (e.g. ``cuda`` without a GPU).
    """
    check_device(map_location)
    run = Path(run_dir)
    config = read_run(run)
    path = latest_checkpoint(run)
    if path is None:
        raise ConfigError(f"{run}: no checkpoint in {run / CHECKPOINT_DIR}")
    model = build_model(config.model)
    state = load_checkpoint(path, map_location=map_location)
    try:
        model.load_state_dict(state["model"])
    except RuntimeError as exc:
        raise ConfigError(f"{path}: weights do not match {run / CONFIG_NAME} ({exc})") from exc
    model.to(map_location)
    model.eval()
    return model, config


# --------------------------------------------------------------------------- RNG state
def rng_state() -> dict[str, Any]:
    """Global torch (and CUDA) RNG states as tensors (``weights_only`` loadable).

    gneva draws no numbers from numpy's or Python's global generators (data code uses seeded
    :class:`numpy.random.Generator` instances), so only torch's state matters for resuming.
    """
    state: dict[str, Any] = {"torch": torch.get_rng_state()}
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    """Inverse of :func:`rng_state`."""
    torch.set_rng_state(state["torch"].cpu())
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all([s.cpu() for s in state["cuda"]])
