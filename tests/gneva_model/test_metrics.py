"""Metrics on hand-computed cases (expected numbers worked out from the docs/design.md definitions)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from gneva_model import metrics as M

# One sample, K = 2 modes, T = 2 steps; gt moves along +x.
GT = np.array([[[1.0, 0.0], [2.0, 0.0]]])
PRED = np.array(
    [
        [
            [[1.0, 1.0], [2.0, 1.0]],  # mode 0: errors 1, 1      → ADE 1.0,  FDE 1.0
            [[4.0, 0.0], [2.0, 0.5]],  # mode 1: errors 3, 0.5    → ADE 1.75, FDE 0.5
        ]
    ]
)
CONF = np.array([[0.3, 0.1]])


def test_min_ade_min_fde_and_argoverse_ade() -> None:
    assert M.min_ade(PRED, GT)[0] == pytest.approx(1.0)  # mode 0
    assert M.min_fde(PRED, GT)[0] == pytest.approx(0.5)  # mode 1
    assert M.argoverse_min_ade(PRED, GT)[0] == pytest.approx(1.75)  # ADE of mode 1


def test_brier_min_fde() -> None:
    # p = 0.1 / (0.3 + 0.1) = 0.25 → 0.5 + 0.75² = 1.0625
    assert M.brier_min_fde(PRED, CONF, GT)[0] == pytest.approx(1.0625)


def test_miss_rate_argoverse_threshold() -> None:
    assert M.miss_rate_argoverse(PRED, GT)[0] == 0.0
    far = PRED + np.array([0.0, 2.5])  # final points (2, 3.5) and (2, 3.0)
    # mode 0 FDE = 3.5, mode 1 FDE = 3.0 > 2 → miss
    assert M.min_fde(far, GT)[0] == pytest.approx(3.0)
    assert M.miss_rate_argoverse(far, GT)[0] == 1.0
    exactly = GT[:, None] + np.array([2.0, 0.0])  # minFDE == 2.0 is not > 2.0
    assert M.miss_rate_argoverse(exactly, GT)[0] == 0.0


@pytest.mark.parametrize(
    ("speed", "expected"),
    [
        pytest.param(0.5, 1.0, id="slow"),
        pytest.param(1.4, 1.0, id="at1.4"),
        pytest.param(6.2, 1.5, id="mid"),  # 1 + 4.8 / 9.6
        pytest.param(11.0, 2.0, id="at11"),
        pytest.param(20.0, 2.0, id="fast"),
    ],
)
def test_interaction_longitudinal_threshold(speed: float, expected: float) -> None:
    assert float(M.interaction_longitudinal_threshold(np.array(speed))) == pytest.approx(expected)


def interaction_case(offset_xy: tuple[float, float], yaw: float, speed: float) -> float:
    """One mode whose final point is gt_T + offset; gt yaw/speed at T given."""
    gt = np.zeros((1, 3, 2))
    gt[0, :, 0] = [1.0, 2.0, 3.0]
    pred = gt[:, None].copy()
    pred[0, 0, -1] += offset_xy
    heading = np.full((1, 3), yaw)
    vel = np.zeros((1, 3, 2))
    vel[0, :, 0] = speed * math.cos(yaw)
    vel[0, :, 1] = speed * math.sin(yaw)
    return float(M.miss_rate_interaction(pred, gt, heading, vel)[0])


@pytest.mark.parametrize(
    ("offset", "yaw", "speed", "miss"),
    [
        pytest.param((1.4, 0.0), 0.0, 6.2, 0.0, id="lon1.4_below_thr1.5"),
        pytest.param((1.4, 0.0), 0.0, 0.5, 1.0, id="lon1.4_above_thr1.0"),
        pytest.param((1.9, 0.0), 0.0, 20.0, 0.0, id="lon1.9_fast"),
        pytest.param((0.0, 0.9), 0.0, 20.0, 0.0, id="lat0.9"),
        pytest.param((0.0, 1.1), 0.0, 20.0, 1.0, id="lat1.1"),
        # yaw 90°: an x offset is lateral, a y offset longitudinal
        pytest.param((1.5, 0.0), math.pi / 2, 20.0, 1.0, id="yaw90_x_is_lateral"),
        pytest.param((0.0, 1.9), math.pi / 2, 20.0, 0.0, id="yaw90_y_is_longitudinal"),
        # yaw 45°, offset (0.5, 0.5): lon = 0.707, lat = 0 → hit at thr 1
        pytest.param((0.5, 0.5), math.pi / 4, 0.0, 0.0, id="yaw45_along"),
        # yaw 45°, offset (-0.8, 0.8): lon = 0, lat = 1.131 → miss
        pytest.param((-0.8, 0.8), math.pi / 4, 0.0, 1.0, id="yaw45_across"),
    ],
)
def test_miss_rate_interaction_cases(
    offset: tuple[float, float], yaw: float, speed: float, miss: float
) -> None:
    assert interaction_case(offset, yaw, speed) == miss


def test_miss_rate_interaction_needs_every_mode_to_miss() -> None:
    gt = np.array([[[1.0, 0.0], [2.0, 0.0]]])
    pred = np.stack([gt[0] + [0.0, 3.0], gt[0] + [0.0, 0.5]])[None]  # mode 1 hits
    heading = np.zeros((1, 2))
    vel = np.zeros((1, 2, 2))
    assert M.miss_rate_interaction(pred, gt, heading, vel)[0] == 0.0
    assert M.miss_rate_interaction(pred[:, :1], gt, heading, vel)[0] == 1.0
    # an invalid mode never hits
    mv = np.array([[True, False]])
    assert M.miss_rate_interaction(pred, gt, heading, vel, mode_valid=mv)[0] == 1.0


def test_partial_validity_uses_last_valid_step() -> None:
    gt = np.array([[[1.0, 0.0], [2.0, 0.0], [3.0, 0.0]]])
    valid = np.array([[True, True, False]])
    pred = gt[:, None].copy()
    pred[0, 0, 0, 1] = 1.0  # error 1 at step 0
    pred[0, 0, 1, 1] = 3.0  # error 3 at step 1 (the last valid one)
    pred[0, 0, 2, 1] = 100.0  # invalid step: ignored
    assert M.min_ade(pred, gt, valid)[0] == pytest.approx(2.0)  # (1 + 3) / 2
    assert M.min_fde(pred, gt, valid)[0] == pytest.approx(3.0)
    assert M.miss_rate_argoverse(pred, gt, valid)[0] == 1.0
    # an invalid first step: ADE averages the valid ones only
    valid2 = np.array([[False, True, True]])
    assert M.min_ade(pred, gt, valid2)[0] == pytest.approx((3.0 + 100.0) / 2)


def fake_batch(gt: np.ndarray, valid: np.ndarray, has: np.ndarray) -> dict[str, torch.Tensor]:
    b, t, _ = gt.shape
    return {
        "target_future_xy": torch.tensor(gt, dtype=torch.float32),
        "target_future_valid": torch.tensor(valid),
        "target_future_heading": torch.zeros(b, t),
        "target_future_vel": torch.zeros(b, t, 2),
        "has_future": torch.tensor(has),
    }


def test_compute_metrics_and_exclusion_of_samples_without_future() -> None:
    gt = np.concatenate([GT, GT])
    pred = np.concatenate([PRED, PRED])
    valid = np.array([[True, True], [False, False]])
    batch = fake_batch(gt, valid, np.array([True, True]))
    res = M.compute_metrics(torch.tensor(pred), torch.tensor(np.concatenate([CONF, CONF])), batch)
    assert set(res) == set(M.METRIC_NAMES)
    assert res["minADE6"][0] == pytest.approx(1.0)
    assert res["minFDE6"][0] == pytest.approx(0.5)
    assert res["ADE_of_minFDE6"][0] == pytest.approx(1.75)
    assert res["brier-minFDE6"][0] == pytest.approx(1.0625)
    assert res["MR6_argoverse"][0] == 0.0
    # mode 1 error at T = (0, 0.5): lateral 0.5 < 1, lon 0 → hit
    assert res["MR6_interaction"][0] == 0.0
    for name in M.METRIC_NAMES:
        assert math.isnan(res[name][1])  # no valid future step → excluded
    assert math.isnan(res["goalNLL"][0])
    summary = M.summarize(res)
    assert summary["count"] == 1.0 and summary["minFDE6"] == pytest.approx(0.5)
    # has_future False excludes the sample even with valid flags set
    batch2 = fake_batch(gt, np.ones((2, 2), bool), np.array([True, False]))
    res2 = M.compute_metrics(pred, np.concatenate([CONF, CONF]), batch2, goal_nll=[1.5, 2.0])
    assert math.isnan(res2["minFDE6"][1]) and res2["goalNLL"].tolist() == [1.5, 2.0]


def test_mode_valid_excludes_modes() -> None:
    mv = np.array([[True, False]])
    assert M.min_fde(PRED, GT, mode_valid=mv)[0] == pytest.approx(1.0)
    assert M.min_ade(PRED, GT, mode_valid=mv)[0] == pytest.approx(1.0)
    # the only valid mode gets all the confidence: brier = 1.0 + 0
    assert M.brier_min_fde(PRED, CONF, GT, mode_valid=mv)[0] == pytest.approx(1.0)


def test_shape_errors_are_reported() -> None:
    with pytest.raises(ValueError, match="expected pred"):
        M.min_fde(PRED[0], GT)


def brute_force(pred: np.ndarray, gt: np.ndarray, valid: np.ndarray) -> dict[str, list[float]]:
    """Loop implementation of minADE / minFDE / ADE-of-minFDE straight from the definitions."""
    res: dict[str, list[float]] = {"minADE": [], "minFDE": [], "ADEofFDE": []}
    for i in range(pred.shape[0]):
        steps = [t for t in range(gt.shape[1]) if valid[i, t]]
        last = steps[-1]
        ades, fdes = [], []
        for k in range(pred.shape[1]):
            errs = [math.dist(pred[i, k, t], gt[i, t]) for t in steps]
            ades.append(sum(errs) / len(errs))
            fdes.append(math.dist(pred[i, k, last], gt[i, last]))
        best = fdes.index(min(fdes))
        res["minADE"].append(min(ades))
        res["minFDE"].append(min(fdes))
        res["ADEofFDE"].append(ades[best])
    return res


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000), angle=st.floats(-math.pi, math.pi))
def test_metrics_match_brute_force_and_are_rigid_invariant(seed: int, angle: float) -> None:
    rng = np.random.default_rng(seed)
    b, k, t = 3, 4, 6
    gt = rng.normal(size=(b, t, 2)) * 5
    pred = gt[:, None] + rng.normal(size=(b, k, t, 2)) * 1.5
    valid = rng.random((b, t)) > 0.3
    valid[:, 0] = True
    heading = rng.uniform(-math.pi, math.pi, size=(b, t))
    vel = rng.normal(size=(b, t, 2)) * 6
    ref = brute_force(pred, gt, valid)
    np.testing.assert_allclose(M.min_ade(pred, gt, valid), ref["minADE"], atol=1e-12)
    np.testing.assert_allclose(M.min_fde(pred, gt, valid), ref["minFDE"], atol=1e-12)
    np.testing.assert_allclose(M.argoverse_min_ade(pred, gt, valid), ref["ADEofFDE"], atol=1e-12)
    # rotate + translate everything (points, velocities, yaw): no metric may change
    c, s = math.cos(angle), math.sin(angle)
    rot = np.array([[c, s], [-s, c]])  # row vectors: p @ rot rotates by +angle
    shift = rng.normal(size=2) * 100

    def move(x: np.ndarray) -> np.ndarray:
        return x @ rot + shift

    mr = M.miss_rate_interaction(pred, gt, heading, vel, valid)
    mr_moved = M.miss_rate_interaction(move(pred), move(gt), heading + angle, vel @ rot, valid)
    np.testing.assert_array_equal(mr, mr_moved)
    np.testing.assert_allclose(
        M.min_fde(move(pred), move(gt), valid), M.min_fde(pred, gt, valid), atol=1e-9
    )


@pytest.mark.parametrize("k", [1, 3, 6])
def test_protocol_and_cli_column_sets_come_from_the_one_table(k: int) -> None:
    from gneva_model.experiments.protocols import TABLE_METRICS
    from gneva_model.metrics import METRIC_SET_NAMES, PROTOCOL_SET, metric_names

    everything = metric_names(k, "all")
    for column_set in (*METRIC_SET_NAMES, PROTOCOL_SET):
        names = metric_names(k, column_set)
        assert names and set(names) <= set(everything)
        assert f"minFDE{k}" in names
    assert metric_names(6, PROTOCOL_SET) == TABLE_METRICS
    with pytest.raises(ValueError, match="unknown metric set"):
        metric_names(k, "paper")


# ------------------------------------------------------ thresholds from the last valid step
def changing_case(
    offset_xy: tuple[float, float],
    yaw: tuple[float, float, float],
    speed: tuple[float, float, float],
    valid: tuple[bool, bool, bool] = (True, True, True),
) -> float:
    """One mode = gt + ``offset_xy`` at every step; the gt's yaw and speed change per step."""
    gt = np.zeros((1, 3, 2))
    gt[0, :, 0] = [1.0, 2.0, 3.0]
    pred = gt[:, None] + np.asarray(offset_xy)
    heading = np.asarray([yaw])
    vel = np.stack([np.asarray(speed) * np.cos(yaw), np.asarray(speed) * np.sin(yaw)], -1)[None]
    return float(M.miss_rate_interaction(pred, gt, heading, vel, np.asarray([valid]))[0])


@pytest.mark.parametrize(
    ("offset", "yaw", "speed", "valid", "miss"),
    [
        # the gt turns from +x to +y: at the last step a y offset is longitudinal (thr 2 at
        # 20 m/s: 1.5 hits); read at step 0 it would be lateral (1.5 > 1: a miss)
        pytest.param((0.0, 1.5), (0.0, 0.8, math.pi / 2), (20.0,) * 3, (True,) * 3, 0.0,
                     id="turn_y_offset_longitudinal_at_T"),
        # ... and an x offset lateral at the last step (a miss), longitudinal at step 0 (a hit)
        pytest.param((1.5, 0.0), (0.0, 0.8, math.pi / 2), (20.0,) * 3, (True,) * 3, 1.0,
                     id="turn_x_offset_lateral_at_T"),
        # slowing down from 20 m/s (thr 2) to 0.5 m/s (thr 1): a 1.5 m longitudinal error
        # misses at the last step, would hit at step 0
        pytest.param((1.5, 0.0), (0.0,) * 3, (20.0, 8.0, 0.5), (True,) * 3, 1.0,
                     id="slowing_down_thr_from_T"),
        # speeding up from 0.5 to 20 m/s: the same error hits at the last step
        pytest.param((1.5, 0.0), (0.0,) * 3, (0.5, 8.0, 20.0), (True,) * 3, 0.0,
                     id="speeding_up_thr_from_T"),
        # the last VALID step (index 1) decides, not step 0 and not the invalid step 2
        pytest.param((1.5, 0.0), (0.0, 0.0, 0.0), (0.5, 20.0, 0.5), (True, True, False), 0.0,
                     id="thr_from_last_valid_step"),
        pytest.param((0.0, 1.5), (0.0, math.pi / 2, 0.0), (20.0,) * 3, (True, True, False),
                     0.0, id="yaw_from_last_valid_step"),
    ],
)  # fmt: skip
def test_miss_rate_interaction_thresholds_come_from_the_last_valid_step(
    offset: tuple[float, float],
    yaw: tuple[float, float, float],
    speed: tuple[float, float, float],
    valid: tuple[bool, bool, bool],
    miss: float,
) -> None:
    assert changing_case(offset, yaw, speed, valid) == miss


# ------------------------------------------------------------------ non-finite predictions
@pytest.mark.parametrize(
    "bad", [float("nan"), float("inf"), -float("inf")], ids=["nan", "inf", "-inf"]
)
def test_a_non_finite_mode_never_hits_and_is_never_the_best(bad: float) -> None:
    gt = np.array([[[1.0, 0.0], [2.0, 0.0]]])
    heading, vel = np.zeros((1, 2)), np.zeros((1, 2, 2))
    far = gt[0] + [0.0, 3.0]  # a miss on every metric (3 m lateral)
    one_bad = np.stack([far, np.full_like(far, bad)])[None]  # (1, 2, 2, 2)
    assert M.miss_rate_interaction(one_bad, gt, heading, vel)[0] == 1.0
    assert M.miss_rate_argoverse(one_bad, gt)[0] == 1.0
    assert M.min_fde(one_bad, gt)[0] == pytest.approx(3.0)  # the finite mode's error
    assert M.min_ade(one_bad, gt)[0] == pytest.approx(3.0)
    assert M.argoverse_min_ade(one_bad, gt)[0] == pytest.approx(3.0)
    # the best mode is the finite one; like an invalid mode the non-finite one's confidence
    # is dropped before the renormalisation: p = 1 → 3 + 0²
    assert M.brier_min_fde(one_bad, np.array([[0.5, 0.5]]), gt)[0] == pytest.approx(3.0)
    # every mode non-finite: a miss with infinite errors (the worst case), never NaN / a hit
    all_bad = np.full((1, 2, 2, 2), bad)
    res = M.compute_metrics(
        all_bad,
        np.array([[0.5, 0.5]]),
        fake_batch(gt, np.ones((1, 2), bool), np.array([True])),
        k=2,
    )
    assert res["MR2_interaction"][0] == 1.0 and res["MR2_argoverse"][0] == 1.0
    for name in ("minADE2", "minFDE2", "ADE_of_minFDE2", "brier-minFDE2"):
        assert res[name][0] == np.inf, name
    assert M.nonfinite_samples(all_bad).tolist() == [True]
    assert M.nonfinite_samples(one_bad).tolist() == [True]
    assert M.nonfinite_samples(one_bad, mode_valid=np.array([[True, False]])).tolist() == [False]
    assert M.nonfinite_samples(gt[:, None], conf=np.array([[bad]])).tolist() == [True]
