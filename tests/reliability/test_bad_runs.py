"""Bad runs and predictions for ``gneva eval`` / ``viz`` / ``train`` (issue 18): one case per
class, each a clean one-line failure (status, message naming the option or file, no traceback).

The runs are tiny untrained models written in the checkpoint layout; the caches come from
the real INTERACTION (and Argoverse 2) sample files in ``../shared/data``.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import polars as pl
import pytest
import torch

from tests.reliability.helpers import assert_clean_failure, require_shared, run_cli
from tests.reliability.test_bad_inputs import Outcome, _good_cache, _train_args

pytestmark = pytest.mark.realdata


def tiny_run(out: Path, *, future_steps: int = 30, nan: bool = False) -> Path:
    """An untrained run (config.json + checkpoints/final.pt); ``nan``: NaN trajectories."""
    from gneva_model.config import GnevaConfig, TrainConfig
    from gneva_model.nn.model import GNeVA
    from gneva_model.training.checkpoint import (
        CHECKPOINT_FORMAT,
        FINAL,
        checkpoint_path,
        save_checkpoint,
        write_json_atomic,
    )

    torch.manual_seed(0)
    cfg = GnevaConfig(
        hidden_size=16, subgraph_layers=1, context_layers=1, history_steps=10,
        future_steps=future_steps,
    )  # fmt: skip
    model = GNeVA(cfg)
    state = model.state_dict()
    if nan:  # the trajectory network's last bias: every predicted point is NaN
        key = max(k for k in state if k.startswith("trajectory_net") and k.endswith("bias"))
        state[key] = torch.full_like(state[key], float("nan"))
    write_json_atomic(
        {"model": cfg.to_dict(), "train": TrainConfig().to_dict(),
         "data": {"cache": None, "split": "train", "history_steps": 10}},
        out / "config.json",
    )  # fmt: skip
    save_checkpoint(checkpoint_path(out, FINAL), {"format": CHECKPOINT_FORMAT, "model": state})
    return out


def _cache(tmp: Path) -> Path:
    """The good INTERACTION cache of ``tmp`` (prepared once)."""
    return tmp / "cache" if (tmp / "cache" / "index.parquet").is_file() else _good_cache(tmp)


def _eval(tmp: Path, run: Path, *extra: object) -> tuple[object, ...]:
    return ("eval", "--run", run, "--cache", _cache(tmp), "--split", "val",
            "--no-progress", *extra)  # fmt: skip


def nonfinite_refused(tmp: Path) -> Outcome:
    return Outcome(run_cli(*_eval(tmp, tiny_run(tmp / "run", nan=True))), 1,
                   ("non-finite", "--allow-nonfinite"))  # fmt: skip


def nonfinite_allowed_is_counted(tmp: Path) -> Outcome:
    out = tmp / "m.json"
    res = run_cli(*_eval(tmp, tiny_run(tmp / "run", nan=True), "--allow-nonfinite", "--out", out))
    assert res.code == 0, res.output
    js = json.loads(out.read_text())
    n = js["models"]["gneva"]["all"]["count"]
    assert js["num_nonfinite"]["gneva"] == n > 0
    assert js["models"]["gneva"]["all"]["MR6_interaction"] == 1.0
    assert js["models"]["gneva"]["all"]["minFDE6"] is None  # infinite: not a number in JSON
    # what the exit status cannot show is in the output: a warning naming the count
    return Outcome(run_cli(*_eval(tmp, tmp / "run")), 1, ("non-finite",))


def run_longer_than_samples(tmp: Path) -> Outcome:
    # a T = 60 run (Argoverse 2) on INTERACTION's T = 30 samples
    return Outcome(run_cli(*_eval(tmp, tiny_run(tmp / "run", future_steps=60))), 1,
                   ("T = 60", "--future-steps"))  # fmt: skip


def future_steps_beyond_samples(tmp: Path) -> Outcome:
    return Outcome(run_cli(*_eval(tmp, tiny_run(tmp / "run"), "--future-steps", "31")), 1,
                   ("--future-steps 31",))  # fmt: skip


def history_steps_beyond_samples(tmp: Path) -> Outcome:
    return Outcome(run_cli(*_eval(tmp, tiny_run(tmp / "run"), "--history-steps", "99")), 1,
                   ("history_steps 99",))  # fmt: skip


def cuda_without_gpu(tmp: Path) -> Outcome:
    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA")
    return Outcome(run_cli(*_eval(tmp, tiny_run(tmp / "run"), "--device", "cuda")), 1,
                   ("cuda", "CUDA is not available"))  # fmt: skip


def viz_unknown_extension(tmp: Path) -> Outcome:
    cache = _good_cache(tmp)
    sample = pl.read_parquet(cache / "index.parquet")["sample_id"][0]
    args = ("viz", "--run", tiny_run(tmp / "run"), "--cache", cache, "--sample", sample,
            "--out", tmp / "fig.xyz")  # fmt: skip
    return Outcome(run_cli(*args), 1, ("fig.xyz", "'.xyz'"))


def train_into_foreign_folder(tmp: Path) -> Outcome:
    (tmp / "run").mkdir()
    (tmp / "run" / "notes.txt").write_text("mine")
    res = run_cli(*_train_args(tmp, _good_cache(tmp), "--epochs", "1"))
    assert (tmp / "run" / "notes.txt").read_text() == "mine"
    assert sorted(p.name for p in (tmp / "run").iterdir()) == ["notes.txt"]
    return Outcome(res, 1, ("run", "notes.txt", "not a gneva run"))


def train_nothing_to_train(tmp: Path) -> Outcome:
    args = _train_args(tmp, _good_cache(tmp), "--epochs", "0", "--trajectory-epochs", "0")
    return Outcome(run_cli(*args), 2, ("--epochs",))


CASES: dict[str, Callable[[Path], Outcome]] = {
    "eval-nonfinite-predictions": nonfinite_refused,
    "eval-nonfinite-allowed-is-counted": nonfinite_allowed_is_counted,
    "eval-run-T-longer-than-samples": run_longer_than_samples,
    "eval-future-steps-beyond-samples": future_steps_beyond_samples,
    "eval-history-steps-beyond-samples": history_steps_beyond_samples,
    "eval-device-cuda-without-gpu": cuda_without_gpu,
    "viz-out-unknown-extension": viz_unknown_extension,
    "train-out-foreign-folder": train_into_foreign_folder,
    "train-nothing-to-train": train_nothing_to_train,
}


@pytest.mark.parametrize("name", list(CASES))
def test_bad_run(name: str, tmp_path: Path) -> None:
    require_shared()
    outcome = CASES[name](tmp_path)
    assert_clean_failure(outcome.result, outcome.code, *outcome.names)
