"""Inference settings chosen on tuning rows (``gneva_model.evaluation.tuning``)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from gneva_model.evaluation.tuning import (
    COMPARATOR_TEMPERATURE_GRID,
    CONFIDENCE_CRITERION,
    GOAL_CRITERION,
    NMS_GRID,
    TEMPERATURE_GRID,
    InferenceSettings,
    TuneOptions,
    TuningResult,
    temper_confidence,
    tune,
    tuning_subset,
)
from tests.gneva_model.test_evaluate import H, T, make_dataset, stack_collate


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.one_of(st.just(0.0), st.floats(1e-4, 1.0)), min_size=2, max_size=8).filter(
        lambda v: sum(v) > 1e-3
    ),
    st.floats(0.05, 20.0),
)
def test_tempered_confidences_are_a_distribution_with_the_same_order(
    raw: list[float], t: float
) -> None:
    conf = np.asarray(raw) / sum(raw)
    out = temper_confidence(conf[None], t)[0]
    assert out.sum() == pytest.approx(1.0)
    assert ((out == 0) == (conf == 0)).all()  # zero slots stay zero
    nz = conf > 0
    # order of the non-zero slots is kept (ties allowed)
    order = np.argsort(conf[nz], kind="stable")
    assert np.all(np.diff(out[nz][order]) >= -1e-12)


def test_temperature_one_is_identity_and_extremes() -> None:
    conf = np.array([[0.5, 0.3, 0.2, 0.0]])
    np.testing.assert_allclose(temper_confidence(conf, 1.0), conf)
    np.testing.assert_allclose(temper_confidence(conf, 0.01), [[1.0, 0.0, 0.0, 0.0]], atol=1e-9)
    np.testing.assert_allclose(
        temper_confidence(conf, 1e6), [[1 / 3, 1 / 3, 1 / 3, 0.0]], atol=1e-5
    )
    # the same as dividing the logits by t
    logits = np.log(conf[0, :3])
    want = np.exp(logits / 2.0) / np.exp(logits / 2.0).sum()
    np.testing.assert_allclose(temper_confidence(conf, 2.0)[0, :3], want)
    with pytest.raises(ValueError, match="temperature"):
        temper_confidence(conf, 0.0)


def test_comparator_gets_as_many_tries_as_gneva() -> None:
    from gneva_model.evaluation.road_prior import ROAD_WEIGHT_GRID
    from gneva_model.evaluation.tuning import comparator_temperature_grid

    assert len(COMPARATOR_TEMPERATURE_GRID) == (
        len(NMS_GRID) + len(TEMPERATURE_GRID) + len(ROAD_WEIGHT_GRID)
    )
    # without the road prior GNeVA tries NMS and temperatures only, and so does the comparator
    assert len(comparator_temperature_grid(False)) == len(NMS_GRID) + len(TEMPERATURE_GRID)
    assert 1.0 in TEMPERATURE_GRID  # the model's own confidences are one of the tries


def test_tuning_subset_is_even_and_bounded() -> None:
    assert tuning_subset(list(range(10)), 20) == list(range(10))
    sub = tuning_subset(list(range(1000)), 5)
    assert sub == [0, 250, 500, 749, 999]


@pytest.mark.parametrize("head", ["gneva", "regression"])
def test_tune_picks_the_best_try_of_each_knob(head: str) -> None:
    from gneva_model.config import GnevaConfig
    from gneva_model.nn.model import build_model

    torch.manual_seed(0)
    model = build_model(GnevaConfig(hidden_size=16, history_steps=H, future_steps=T, head=head))
    data = make_dataset(3, 12)
    res = tune(
        model,
        data,
        TuneOptions(has_density=head == "gneva", batch_size=6),
        collate_fn=stack_collate,
    )
    goal_tries = [t for t in res.tries if GOAL_CRITERION in t]
    temp_tries = [t for t in res.tries if CONFIDENCE_CRITERION in t]
    if head == "gneva":
        assert len(goal_tries) == len(NMS_GRID) and len(temp_tries) == len(TEMPERATURE_GRID)
        best = min(goal_tries, key=lambda t: t[GOAL_CRITERION])
        assert (res.settings.nms_radius_m, res.settings.nms_iou) == (
            best["nms_radius_m"],
            best["nms_iou"],
        )
    else:
        assert not goal_tries and len(temp_tries) == len(COMPARATOR_TEMPERATURE_GRID)
        assert res.settings.nms_radius_m is None and res.settings.nms_iou is None
    best_t = min(temp_tries, key=lambda t: t[CONFIDENCE_CRITERION])
    assert res.settings.confidence_temperature == best_t["confidence_temperature"]
    assert res.num_samples == 12
    # the temperature moves brier-minFDE (else tuning it would be pointless)
    assert len({round(t[CONFIDENCE_CRITERION], 9) for t in temp_tries}) > 1
    again = TuningResult.from_json(res.to_json())
    assert again.settings == res.settings and again.tries == res.tries


def test_settings_round_trip() -> None:
    s = InferenceSettings(1.5, 0.25, 0.7)
    assert InferenceSettings.from_json(s.to_json()) == s


def test_tune_fits_the_density_temperature_on_the_tuning_rows() -> None:
    from gneva_model.config import GnevaConfig
    from gneva_model.evaluation.density_metrics import (
        DEFAULT_TEMPERATURE_GRID,
        fit_density_temperature,
    )
    from gneva_model.evaluation.road_prior import ROAD_WEIGHT_GRID
    from gneva_model.nn.model import build_model

    torch.manual_seed(0)
    model = build_model(GnevaConfig(hidden_size=16, history_steps=H, future_steps=T))
    data = make_dataset(3, 12)
    res = tune(
        model,
        data,
        TuneOptions(has_density=True, batch_size=6, fit_density=True),
        collate_fn=stack_collate,
    )
    tau_tries = [t for t in res.tries if "density_temperature" in t]
    assert [t["density_temperature"] for t in tau_tries] == list(DEFAULT_TEMPERATURE_GRID)
    best = min(tau_tries, key=lambda t: (t["calibration_error"], abs(t["density_temperature"] - 1)))
    assert res.settings.density_temperature == best["density_temperature"]

    class Rows(list):  # type: ignore[type-arg]
        collate_fn = staticmethod(stack_collate)

    want, _ = fit_density_temperature(model, Rows(data[i] for i in range(12)), batch_size=6)
    assert res.settings.density_temperature == want
    # the road weight ε (before NMS), by goalNLL of the model's own density
    eps_tries = [t for t in res.tries if "road_weight" in t]
    assert [t["road_weight"] for t in eps_tries] == list(ROAD_WEIGHT_GRID)
    best_eps = min(eps_tries, key=lambda t: (t["goal_nll"], abs(t["road_weight"] - 1)))
    assert res.settings.road_weight == best_eps["road_weight"]
    # without fit_density (and for the comparator) τ stays the model's own
    assert (
        tune(
            model, data, TuneOptions(has_density=True, batch_size=6), collate_fn=stack_collate
        ).settings.density_temperature
        == 1.0
    )


def test_settings_without_a_density_temperature_load_as_the_models_own() -> None:
    s = InferenceSettings.from_json(
        {"nms_radius_m": 1.5, "nms_iou": 0.25, "confidence_temperature": 0.7}
    )
    assert s.density_temperature == 1.0


def test_tempered_keeps_the_goals_their_validity_and_the_density() -> None:
    """The protocol scores runs through ``tempered``: the density columns need the mixture and
    the goals (a version that rebuilt a plain output made every density column NaN)."""
    from gneva_model.config import GnevaConfig
    from gneva_model.evaluation.evaluate import gneva_predictor
    from gneva_model.evaluation.tuning import tempered
    from gneva_model.nn.model import build_model

    torch.manual_seed(0)
    model = build_model(GnevaConfig(hidden_size=16, history_steps=H, future_steps=T)).eval()
    batch = stack_collate(make_dataset(4, 5))
    pred = gneva_predictor(model)
    own, hot = pred(batch), tempered(pred, 0.5)(batch)
    assert type(hot) is type(own) and hot.mixture is not None
    torch.testing.assert_close(hot.mixture.loc, own.mixture.loc)
    torch.testing.assert_close(hot.goals, own.goals)
    assert torch.equal(hot.goal_valid, own.goal_valid)
    torch.testing.assert_close(hot.trajectories, own.trajectories)
    want = temper_confidence(own.goal_confidence.numpy(), 0.5)
    assert isinstance(hot.goal_confidence, torch.Tensor)
    np.testing.assert_allclose(hot.goal_confidence.numpy(), want, rtol=1e-5, atol=1e-7)
    assert not np.allclose(want, own.goal_confidence.numpy())
    with pytest.raises(TypeError, match="dataclass"):
        tempered(lambda b: {"goal_confidence": np.ones((1, 6)) / 6}, 0.5)(batch)  # type: ignore[arg-type,return-value]


def test_a_tempered_gneva_is_scored_on_every_density_column() -> None:
    """Tempering the confidences changes no density column (and leaves none undefined)."""
    from gneva_model.config import GnevaConfig
    from gneva_model.evaluation.evaluate import EvalSettings, evaluate, gneva_predictor
    from gneva_model.evaluation.tuning import tempered
    from gneva_model.metrics import metric_names
    from gneva_model.nn.model import build_model

    torch.manual_seed(0)
    model = build_model(GnevaConfig(hidden_size=16, history_steps=H, future_steps=T)).eval()
    data = make_dataset(6, 5)

    def score(temperature: float) -> Any:
        return evaluate(
            None,
            data,
            EvalSettings(batch_size=5, metrics="all", name="gneva"),
            predictor=tempered(gneva_predictor(model), temperature),
            baselines={},
            collate_fn=stack_collate,
            progress=False,
        )

    own, hot = score(1.0), score(0.5)
    assert hot.models["gneva"]["all"]["count"] == 5
    for m in metric_names(6, "density"):
        assert np.isfinite(hot.models["gneva"]["all"][m]), m
        if m in own.per_sample["gneva"]:
            np.testing.assert_allclose(
                hot.per_sample["gneva"][m], own.per_sample["gneva"][m], err_msg=m
            )
