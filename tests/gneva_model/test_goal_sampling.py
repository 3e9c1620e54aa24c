"""One GoalSampling value with one default (gneva_model/config.py), from the CLI's NMS options
and from a run's tuned InferenceSettings."""

from __future__ import annotations

import pytest

from gneva_model.config import (
    DEFAULT_NMS_IOU,
    DEFAULT_NMS_RADIUS_M,
    DEFAULT_SAMPLING,
    GoalSampling,
    fixed_sampling,
)
from gneva_model.evaluation.tuning import InferenceSettings


def test_the_default_is_gnevas_inference_default() -> None:
    assert DEFAULT_SAMPLING == GoalSampling(6, DEFAULT_NMS_RADIUS_M, DEFAULT_NMS_IOU)


@pytest.mark.parametrize(
    ("radius", "iou", "k", "expected"),
    [
        pytest.param(None, None, 6, None, id="neither-given"),
        pytest.param(2.0, None, 6, GoalSampling(6, 2.0, DEFAULT_NMS_IOU), id="radius-only"),
        pytest.param(None, 0.0, 3, GoalSampling(3, DEFAULT_NMS_RADIUS_M, 0.0), id="iou-zero"),
        pytest.param(2.0, 0.0, 6, GoalSampling(6, 2.0, 0.0), id="the-papers"),
    ],
)
def test_fixed_sampling(
    radius: float | None, iou: float | None, k: int, expected: GoalSampling | None
) -> None:
    assert fixed_sampling(radius, iou, k) == expected


@pytest.mark.parametrize(
    ("settings", "k", "expected"),
    [
        pytest.param(
            InferenceSettings(1.5, 0.0), 6, GoalSampling(6, 1.5, 0.0), id="tuned-zero-iou"
        ),
        pytest.param(InferenceSettings(None, None), 3, GoalSampling(3), id="no-density"),
    ],
)
def test_inference_settings_give_one_sampling(
    settings: InferenceSettings, k: int, expected: GoalSampling
) -> None:
    assert settings.sampling(k) == expected
