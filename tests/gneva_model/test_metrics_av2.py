"""Argoverse 2's official metrics (minADE, minFDE, MR at 2 m, brier-minFDE; K = 6 and K = 1)
are gneva's ADE_of_minFDE{K}, minFDE{K}, MR{K}_argoverse and brier-minFDE{K}: checked against
the ``av2`` package's own metric functions, on random forecasts and on the real AV2 samples."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gneva_data.cache.prep import prep
from gneva_data.dataset import GnevaDataset, collate
from gneva_model.evaluation.baselines import constant_velocity_k
from gneva_model.metrics import compute_metrics

av2_metrics = pytest.importorskip(
    "av2.datasets.motion_forecasting.eval.metrics",
    reason="the av2 package (pip install av2) is the oracle",
)


def _av2_official(pred: np.ndarray, conf: np.ndarray, gt: np.ndarray) -> dict[str, float]:
    """The AV2 challenge metrics of one forecast (K, T, 2) with the av2 functions."""
    fde = av2_metrics.compute_fde(pred, gt)
    best = int(np.argmin(fde))
    ade = av2_metrics.compute_ade(pred, gt)
    # av2 range-checks the probabilities before normalising: give them summing to 1
    brier = av2_metrics.compute_brier_fde(pred, gt, conf / conf.sum(), normalize=True)
    missed = av2_metrics.compute_is_missed_prediction(pred, gt, miss_threshold_m=2.0)
    return {
        "minADE": float(ade[best]),
        "minFDE": float(fde[best]),
        "MR": float(missed[best]),
        "brier-minFDE": float(brier[best]),
    }


def _gneva(per_sample: dict[str, np.ndarray], k: int, b: int) -> dict[str, float]:
    names = {
        "minADE": f"ADE_of_minFDE{k}",
        "minFDE": f"minFDE{k}",
        "MR": f"MR{k}_argoverse",
        "brier-minFDE": f"brier-minFDE{k}",
    }
    return {ours: float(per_sample[theirs][b]) for ours, theirs in names.items()}


def _batch(gt: np.ndarray) -> dict[str, np.ndarray]:
    b, t, _ = gt.shape
    return {
        "target_future_xy": gt.astype(np.float32),
        "target_future_valid": np.ones((b, t), bool),
        "target_future_heading": np.zeros((b, t), np.float32),
        "target_future_vel": np.ones((b, t, 2), np.float32),
        "has_future": np.ones(b, bool),
    }


@pytest.mark.parametrize("k", [6, 1])
def test_random_forecasts_agree_with_av2(k: int) -> None:
    rng = np.random.default_rng(k)
    b, t = 64, 60
    gt = np.cumsum(rng.normal(size=(b, t, 2)), axis=1)
    pred = (gt[:, None] + rng.normal(scale=2.0, size=(b, k, t, 2))).astype(np.float32)
    conf = rng.random((b, k)) + 0.01
    ours = compute_metrics(pred, conf, _batch(gt), k=k)
    misses = 0.0
    for i in range(b):
        ref = _av2_official(pred[i].astype(np.float64), conf[i], gt[i].astype(np.float32))
        got = _gneva(ours, k, i)
        for name, value in ref.items():
            assert got[name] == pytest.approx(value, rel=1e-5, abs=1e-5), (name, i)
        misses += ref["MR"]
    assert 0 < misses < b  # both outcomes of the 2 m threshold occur


def test_real_av2_samples_agree_with_av2(tmp_path: Path, argoverse2_root: Path) -> None:
    prep(
        "argoverse2",
        argoverse2_root,
        tmp_path / "c",
        workers=1,
        progress=False,
        splits=("train", "val"),
    )
    ds = GnevaDataset(tmp_path / "c")
    batch = collate([ds[i] for i in range(len(ds))])
    assert batch["target_future_xy"].shape[1] == 60
    for k in (6, 1):
        traj, conf = constant_velocity_k(batch, 60, k=k)
        pred, c = traj.numpy(), conf.numpy()
        ours = compute_metrics(pred, c, batch, k=k)
        gt = batch["target_future_xy"].numpy()
        for i in range(len(ds)):
            ref = _av2_official(pred[i].astype(np.float64), c[i], gt[i])
            got = _gneva(ours, k, i)
            assert got == pytest.approx(ref, rel=1e-5, abs=1e-5)
