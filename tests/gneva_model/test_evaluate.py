"""Tests of gneva_model.evaluation.evaluate on small synthetic batches with fake predictors."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from gneva_data.errors import GnevaError
from gneva_data.types import ScenarioLabel
from gneva_model.evaluation.evaluate import (
    CV,
    CV_K,
    GNEVA,
    METRIC_SETS,
    EvalResult,
    EvalSettings,
    MatrixHooks,
    aggregate,
    cross_scenario_matrix,
    evaluate,
)

H, T, A, P, L = 10, 30, 3, 4, 5
DT = 0.1
LABELS = [ScenarioLabel.ROUNDABOUT, ScenarioLabel.MERGING, ScenarioLabel.INTERSECTION]


def make_item(
    rng: np.random.Generator, i: int, *, label: ScenarioLabel, straight: bool, future: bool = True
) -> dict[str, Any]:
    """One sample in the batch layout without the batch dimension (target frame)."""
    speed = float(rng.uniform(2, 12))
    agent_xy = rng.normal(size=(A, H, 2)).astype(np.float32) * 5
    agent_xy[0, :, 0] = -speed * DT * np.arange(H - 1, -1, -1)
    agent_xy[0, :, 1] = 0
    agent_vel = rng.normal(size=(A, H, 2)).astype(np.float32)
    agent_vel[0] = [speed, 0.0]
    steps = np.arange(1, T + 1)
    if straight:  # constant velocity along +x: the CV baseline is exact
        fut = np.stack([speed * DT * steps, np.zeros(T)], axis=-1)
    else:
        fut = np.cumsum(rng.normal(size=(T, 2)), axis=0) + np.array([speed * DT, 0.0])
    fut_vel = np.gradient(fut, DT, axis=0)
    loc = f"DR_{label.value}_{i % 2}"
    return {
        "agent_xy": torch.tensor(agent_xy),
        "agent_vel": torch.tensor(agent_vel),
        "agent_heading": torch.zeros(A, H),
        "agent_valid": torch.ones(A, H, dtype=torch.bool),
        "agent_type": torch.zeros(A, dtype=torch.int64),
        "agent_size": torch.full((A, 2), 2.0),
        "agent_mask": torch.ones(A, dtype=torch.bool),
        "map_points": torch.tensor(rng.normal(size=(P, L, 2)) * 10, dtype=torch.float32),
        "map_point_valid": torch.ones(P, L, dtype=torch.bool),
        "map_type": torch.tensor(rng.integers(0, 8, P)),
        "map_attrs": torch.zeros(P, 5),
        "map_mask": torch.ones(P, dtype=torch.bool),
        "target_future_xy": torch.tensor(
            fut if future else np.zeros_like(fut), dtype=torch.float32
        ),
        "target_future_vel": torch.tensor(fut_vel if future else 0 * fut_vel, dtype=torch.float32),
        "target_future_heading": torch.tensor(
            np.arctan2(fut_vel[:, 1], fut_vel[:, 0]) if future else np.zeros(T),
            dtype=torch.float32,
        ),
        "target_future_valid": torch.full((T,), future, dtype=torch.bool),
        "has_future": torch.tensor(future),
        "origin_xy": torch.tensor(rng.normal(size=2) * 1000, dtype=torch.float64),
        "heading_rad": torch.tensor(float(rng.uniform(-math.pi, math.pi)), dtype=torch.float64),
        "scenario_label": torch.tensor(label.code),
        "index": torch.tensor(i),
        "sample_id": f"interaction/val/{loc}/{i + 1}/{i % 3 + 1}",
        "location": loc,
    }


def stack_collate(items: list[dict[str, Any]]) -> dict[str, Any]:
    """Test collate: all items have equal shapes, so stacking is the padding-free collate."""
    return {
        k: torch.stack([it[k] for it in items])
        if isinstance(items[0][k], torch.Tensor)
        # strings → list[str]
        else [it[k] for it in items]
        for k in items[0]
    }


def make_dataset(seed: int, n: int, *, straight: bool = False, no_future: int = 0) -> list:
    rng = np.random.default_rng(seed)
    items = [make_item(rng, i, label=LABELS[i % len(LABELS)], straight=straight) for i in range(n)]
    items += [
        make_item(rng, n + j, label=LABELS[0], straight=straight, future=False)
        for j in range(no_future)
    ]
    return items


@dataclass
class FakeOutput:
    trajectories: torch.Tensor
    goal_confidence: torch.Tensor
    goal_nll: torch.Tensor | None = None


def offset_predictor(offset_xy: tuple[float, float], k: int = 6):
    """Every mode = ground truth + a constant offset; uniform confidences; goalNLL = 0."""

    def run(batch: dict[str, Any]) -> FakeOutput:
        gt = batch["target_future_xy"]
        traj = gt[:, None].repeat(1, k, 1, 1) + torch.tensor(offset_xy)
        b = gt.shape[0]
        return FakeOutput(traj, torch.full((b, k), 1.0 / k), torch.zeros(b))

    return run


#: The keyword arguments of :func:`evaluate` itself; the others are :class:`EvalSettings` fields.
_CALL_ARGS = {"predictor", "baselines", "collate_fn", "batches", "progress"}


def evaluate_fake(data: Any, **kwargs: Any) -> EvalResult:
    """:func:`evaluate` without a model (the predictor or baselines only) on plain dict samples."""
    settings = EvalSettings(**{k: v for k, v in kwargs.items() if k not in _CALL_ARGS})
    call = {k: v for k, v in kwargs.items() if k in _CALL_ARGS}
    return evaluate(None, data, settings, collate_fn=stack_collate, progress=False, **call)


def test_perfect_predictor_has_zero_error_and_baselines_are_reported() -> None:
    ds = make_dataset(0, 10)
    res = evaluate_fake(
        ds,
        predictor=offset_predictor((0, 0)),
        batch_size=4,
    )
    row = res.models[GNEVA]["all"]
    assert row["minFDE6"] == pytest.approx(0, abs=1e-6)
    assert row["minADE6"] == pytest.approx(0, abs=1e-6)
    assert row["MR6_argoverse"] == 0 and row["MR6_interaction"] == 0
    assert row["count"] == 10
    js = res.to_json()
    assert set(js["models"]) == {GNEVA, CV, CV_K}
    assert js["num_samples"] == 10
    # random-walk futures: the CV baseline is not exact
    assert js["models"][CV]["all"]["minFDE6"] > 0.1
    assert js["models"][CV]["all"]["goalNLL"] is None  # no goal density for baselines
    json.dumps(js, allow_nan=False)  # strictly serialisable


def test_offset_predictor_metrics_match_hand_values() -> None:
    k = 6
    res = evaluate_fake(
        make_dataset(1, 7),
        predictor=offset_predictor((3.0, 4.0), k),
        baselines={},
        batch_size=3,
    )
    row = res.models[GNEVA]["all"]
    assert row["minFDE6"] == pytest.approx(5.0, rel=1e-5)
    assert row["minADE6"] == pytest.approx(5.0, rel=1e-5)
    assert row["ADE_of_minFDE6"] == pytest.approx(5.0, rel=1e-5)
    assert row["MR6_argoverse"] == 1.0
    # the min-FDE mode has renormalised confidence 1/K
    assert row["brier-minFDE6"] == pytest.approx(5.0 + (1 - 1 / k) ** 2, rel=1e-5)
    assert row["goalNLL"] == pytest.approx(0.0)


def test_constant_velocity_is_exact_on_straight_constant_speed_targets() -> None:
    res = evaluate_fake(make_dataset(2, 6, straight=True))
    assert res.models[CV]["all"]["minFDE6"] == pytest.approx(0, abs=1e-3)
    assert res.models[CV]["all"]["MR6_interaction"] == 0
    assert GNEVA not in res.models


@pytest.mark.parametrize(
    "by", [pytest.param("label", id="label"), pytest.param("location", id="location")]
)
def test_group_counts_add_up(by: str) -> None:
    n, no_future = 11, 2
    ds = make_dataset(3, n, no_future=no_future)
    res = evaluate_fake(
        ds,
        by=by,
        predictor=offset_predictor((1.0, 0.0)),
        batch_size=4,
    )
    groups = res.models[GNEVA]
    expected_keys = {
        ScenarioLabel.from_code(int(it["scenario_label"])).value
        if by == "label"
        else it["location"]
        for it in ds[:n]
    }
    assert set(groups) - {"all"} == expected_keys
    assert sum(groups[g]["count"] for g in expected_keys) == groups["all"]["count"] == n
    assert res.num_without_future == no_future and res.num_samples == n + no_future
    md = res.to_markdown()
    assert md.count("### ") == len(expected_keys) + 1
    for model in (GNEVA, CV, CV_K):
        assert f"| {model} |" in md


@pytest.mark.parametrize("metrics", [pytest.param(m, id=m) for m in METRIC_SETS])
def test_metric_sets_select_columns(metrics: str) -> None:
    res = evaluate_fake(
        make_dataset(4, 3),
        metrics=metrics,
        predictor=offset_predictor((0.5, 0.0)),
    )
    cols = set(res.models[GNEVA]["all"]) - {"count"}
    assert cols == set(METRIC_SETS[metrics])
    header = res.to_markdown().splitlines()[2]
    assert all(m in header for m in METRIC_SETS[metrics])


def test_aggregate_means_per_group() -> None:
    vals = {"minFDE6": np.array([1.0, 3.0, 5.0, np.nan])}
    out = aggregate(vals, ["a", "b", "a", "b"], ["minFDE6", "minADE6"])
    assert out["a"]["minFDE6"] == 3.0 and out["b"]["minFDE6"] == 3.0
    assert out["all"]["minFDE6"] == 3.0 and out["all"]["count"] == 4
    assert math.isnan(out["a"]["minADE6"])


def test_bad_options_and_empty_inputs_raise_gneva_errors() -> None:
    with pytest.raises(GnevaError, match="grouping"):
        evaluate_fake(make_dataset(5, 2), by="city")
    with pytest.raises(GnevaError, match="metric set"):
        evaluate_fake(make_dataset(5, 2), metrics="x")
    with pytest.raises(GnevaError, match="empty"):
        evaluate_fake([])
    with pytest.raises(GnevaError, match="ground-truth future"):
        evaluate_fake(make_dataset(5, 0, no_future=3))


def test_real_untrained_gneva_runs_through_evaluate() -> None:
    from gneva_model.config import GnevaConfig
    from gneva_model.nn.model import GNeVA

    torch.manual_seed(0)
    cfg = GnevaConfig(hidden_size=32, history_steps=H, future_steps=T)
    model = GNeVA(cfg)
    res = evaluate(
        model, make_dataset(6, 5), EvalSettings(batch_size=5), collate_fn=stack_collate,
        progress=False,
    )  # fmt: skip
    row = res.models[GNEVA]["all"]
    assert row["count"] == 5
    assert all(math.isfinite(row[m]) for m in METRIC_SETS["all"])
    assert row["minFDE6"] > 0


def test_cross_scenario_matrix_rows_and_columns(tmp_path: Path) -> None:
    """Runs named A (offset 1 m) and B (offset 2 m): every cell's minFDE6 is the run's offset."""
    splits = {"r": make_dataset(7, 3), "m": make_dataset(8, 4)}
    md, table, warnings = cross_scenario_matrix(
        {"A": tmp_path / "1", "B": tmp_path / "2"},
        tmp_path,
        {"roundabout": "r", "merging": "m"},
        hooks=MatrixHooks(
            load=lambda p: float(p.name),
            open_split=lambda cache, split: splits[split],
            make_predictor=lambda offset: offset_predictor((offset, 0.0)),
            collate_fn=stack_collate,
        ),
    )
    assert table == {
        "A": {"roundabout": pytest.approx(1.0), "merging": pytest.approx(1.0)},
        "B": {"roundabout": pytest.approx(2.0), "merging": pytest.approx(2.0)},
    }
    assert warnings == []  # no RUN/train_selection.parquet: nothing to check
    lines = md.splitlines()
    assert "roundabout" in lines[0] and "merging" in lines[0]
    assert lines[2].startswith("| A |") and lines[3].startswith("| B |")


# ------------------------------------------------------------------ non-finite predictions
def far_with_one_nan(batch: dict[str, Any]) -> FakeOutput:
    """Every mode 5 m off (a miss on every metric); sample 0's modes are all NaN."""
    gt = batch["target_future_xy"]
    traj = gt[:, None].repeat(1, 6, 1, 1) + torch.tensor([0.0, 5.0])
    traj[0] = float("nan")
    b = gt.shape[0]
    return FakeOutput(traj, torch.full((b, 6), 1.0 / 6), torch.zeros(b))


def test_a_nan_prediction_is_refused_or_scored_as_a_miss() -> None:
    """The issue-18 case: 4 samples, every one a miss, one prediction NaN."""
    data = make_dataset(31, 4)
    with pytest.raises(GnevaError, match=r"non-finite .*gneva: 1 of 4 .*--allow-nonfinite"):
        evaluate_fake(data, predictor=far_with_one_nan, batch_size=4)
    res = evaluate_fake(data, predictor=far_with_one_nan, batch_size=4, allow_nonfinite=True)
    row = res.models[GNEVA]["all"]
    assert row["count"] == 4 and res.num_nonfinite[GNEVA] == 1
    assert row["MR6_interaction"] == 1.0 and row["MR6_argoverse"] == 1.0
    # the NaN sample is in every mean as the worst case, not dropped by a nan-mean
    for name in ("minADE6", "minFDE6", "ADE_of_minFDE6", "brier-minFDE6"):
        assert row[name] == math.inf and res.per_sample[GNEVA][name].shape == (4,), name
    assert np.isfinite(res.per_sample[GNEVA]["minFDE6"][1:]).all()
    js = res.to_json()
    assert js["num_nonfinite"] == {GNEVA: 1, CV: 0, CV_K: 0}
    assert any("1 of the 4 scored samples have non-finite" in w for w in js["warnings"])
    assert "| inf |" in res.to_markdown().replace(" inf |", " inf |")


# ------------------------------------------------------------------ future steps
def test_future_steps_cut_longer_samples_and_refuse_a_mismatch() -> None:
    data = make_dataset(32, 3)  # T = 30
    short = offset_predictor((1.0, 0.0))

    def twenty(batch: dict[str, Any]) -> FakeOutput:
        out = short(batch)
        return FakeOutput(out.trajectories[:, :, :20], out.goal_confidence, out.goal_nll)

    with pytest.raises(GnevaError, match=r"T = 20 .*T = 30.*--future-steps 20"):
        evaluate_fake(data, predictor=twenty, baselines={})
    res = evaluate_fake(data, predictor=twenty, future_steps=20)
    assert res.models[GNEVA]["all"]["minFDE6"] == pytest.approx(1.0)
    # the baselines follow the cut: the CV is exact on straight targets whatever T
    straight = evaluate_fake(make_dataset(33, 3, straight=True), future_steps=10)
    assert straight.models[CV]["all"]["minFDE6"] == pytest.approx(0.0, abs=1e-4)
    with pytest.raises(GnevaError, match="fewer than future_steps"):
        evaluate_fake(data, future_steps=40)


# ------------------------------------------------------------------ NMS settings reach predict
def test_evaluate_passes_the_nms_settings_to_the_model() -> None:
    """A real (untrained) GNeVA: evaluate's numbers are those of predict() with the same NMS
    radius / IoU, and the settings change them."""
    from gneva_model.config import GnevaConfig, GoalSampling
    from gneva_model.evaluation.predict import PredictSettings, predict
    from gneva_model.metrics import compute_metrics
    from gneva_model.nn.model import GNeVA

    torch.manual_seed(0)
    model = GNeVA(GnevaConfig(hidden_size=16, history_steps=H, future_steps=T))
    data = make_dataset(34, 4)
    batch = stack_collate(data)
    results = {}
    for radius, iou in ((0.2, 0.0), (8.0, 0.0), (8.0, 0.6)):
        settings = EvalSettings(batch_size=4, sampling=GoalSampling(radius_m=radius, iou=iou))
        res = evaluate(
            model, data, settings, collate_fn=stack_collate, progress=False, baselines={}
        )
        pred = predict(model, batch, PredictSettings.of(GoalSampling(radius_m=radius, iou=iou)))
        direct = compute_metrics(pred.trajectories, pred.goal_confidence, batch,
                                 mode_valid=pred.goal_valid)  # fmt: skip
        np.testing.assert_allclose(res.per_sample[GNEVA]["minFDE6"], direct["minFDE6"], rtol=1e-6)
        results[(radius, iou)] = res.per_sample[GNEVA]["minFDE6"]
    assert not np.allclose(results[(0.2, 0.0)], results[(8.0, 0.0)])
    assert not np.allclose(results[(8.0, 0.0)], results[(8.0, 0.6)])
