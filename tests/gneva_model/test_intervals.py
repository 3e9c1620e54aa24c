"""Seed aggregation and paired grouped bootstrap intervals (``gneva_model.evaluation.intervals``)."""

from __future__ import annotations

import numpy as np
import pytest

from gneva_model.evaluation.intervals import (
    group_sums,
    grouped_bootstrap,
    mean_std,
    paired_difference,
    relative_drop_difference,
)


def _clustered(rng: np.random.Generator, groups: int, per: int, group_sd: float) -> tuple:
    """Scenes of ``groups`` recordings: a recording effect (sd ``group_sd``) + scene noise."""
    effect = rng.normal(0.0, group_sd, groups)
    keys = np.repeat([f"rec{g:03d}" for g in range(groups)], per)
    values = np.repeat(effect, per) + rng.normal(0.0, 1.0, groups * per)
    return values, keys.tolist()


def test_group_sums() -> None:
    sums, counts, keys = group_sums({"x": np.array([1.0, 2.0, 3.0, 4.0])}, ["b", "a", "b", "a"])
    assert keys == ["a", "b"]
    np.testing.assert_allclose(sums["x"], [6.0, 4.0])
    np.testing.assert_allclose(counts, [2.0, 2.0])
    with pytest.raises(ValueError, match="non-finite"):
        group_sums({"x": np.array([1.0, np.nan])}, ["a", "b"])
    with pytest.raises(ValueError, match="shape"):
        group_sums({"x": np.array([1.0])}, ["a", "b"])


def test_interval_covers_the_true_mean_at_its_level_under_recording_effects() -> None:
    """With strong recording effects, resampling recordings covers the true mean (0) ~95 % of
    the time; resampling scenes one by one would cover it far less often (too narrow)."""
    rng = np.random.default_rng(0)
    hits = 0
    trials = 150
    for i in range(trials):
        values, keys = _clustered(rng, groups=30, per=40, group_sd=1.0)
        iv = grouped_bootstrap({"v": values}, keys, lambda m: m["v"], resamples=400, seed=i)
        hits += iv.low <= 0.0 <= iv.high
    assert 0.86 <= hits / trials <= 1.0, hits / trials


def test_scene_level_resampling_would_be_too_narrow() -> None:
    """The same data with every scene its own group: the interval is much narrower, i.e. the
    grouping is what makes the interval honest."""
    rng = np.random.default_rng(1)
    values, keys = _clustered(rng, groups=20, per=50, group_sd=1.0)
    by_rec = grouped_bootstrap({"v": values}, keys, lambda m: m["v"], resamples=500)
    by_scene = grouped_bootstrap(
        {"v": values}, [str(i) for i in range(len(values))], lambda m: m["v"], resamples=500
    )
    assert (by_rec.high - by_rec.low) > 3 * (by_scene.high - by_scene.low)
    assert by_rec.groups == 20


def test_paired_difference_of_a_constant_shift_is_exact() -> None:
    rng = np.random.default_rng(2)
    b, keys = _clustered(rng, groups=8, per=10, group_sd=2.0)
    iv = paired_difference(b + 0.5, b, keys, resamples=300)
    assert iv.estimate == pytest.approx(0.5)
    assert iv.low == pytest.approx(0.5) and iv.high == pytest.approx(0.5)
    assert iv.excludes_zero
    same = paired_difference(b, b, keys, resamples=300)
    assert same.estimate == 0.0 and not same.excludes_zero


def test_relative_drop_difference() -> None:
    rng = np.random.default_rng(3)
    base, keys = _clustered(rng, groups=10, per=20, group_sd=0.1)
    base = np.abs(base) + 1.0
    # model a: OOD is 1.5 × ID (drop +50 %); model b: OOD is 1.2 × ID (+20 %)
    da, db, diff = relative_drop_difference(1.5 * base, base, 1.2 * base, base, keys, resamples=300)
    assert da.estimate == pytest.approx(0.5) and db.estimate == pytest.approx(0.2)
    assert diff.estimate == pytest.approx(0.3)
    assert diff.low == pytest.approx(0.3) and diff.excludes_zero


def test_mean_std() -> None:
    assert mean_std([1.0, 2.0, 3.0]) == (2.0, 1.0)
    assert mean_std([4.0]) == (4.0, 0.0)
    m, s = mean_std([])
    assert np.isnan(m) and np.isnan(s)
