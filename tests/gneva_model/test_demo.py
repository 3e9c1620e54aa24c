"""The demo pipeline and its manoeuvre classification on the synthetic intersection."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from gneva_model.experiments.demo import DemoOptions, _route_points, classify_manoeuvre, run_demo


@pytest.fixture(scope="module")
def routes() -> list:
    return _route_points()


def test_points_past_the_decision_point_take_their_route(routes: list) -> None:
    from gneva_data.synth import ROUTE_STEP_M

    for r in routes:
        k = int((r.decision_s_m + 10.0) / ROUTE_STEP_M)
        got = classify_manoeuvre(routes, r.approach, r.polyline_xy[k : k + 20])
        assert (got == r.manoeuvre).all(), (r.approach, r.manoeuvre, set(got))


def test_points_before_the_decision_point_or_off_road_are_undecided(routes: list) -> None:
    r = routes[0]
    before = r.polyline_xy[:10]
    assert (classify_manoeuvre(routes, r.approach, before) == "undecided").all()
    far = r.polyline_xy[-5:] + 50.0
    assert (classify_manoeuvre(routes, r.approach, far) == "undecided").all()


#: Largest allowed |predicted mass − generator probability| per manoeuvre in the demo test.
MANOEUVRE_MASS_TOLERANCE = 0.15


@pytest.mark.slow
def test_demo_runs_end_to_end(tmp_path: Path) -> None:
    options = DemoOptions(
        minutes=4.0,
        num_vehicles=60,
        hidden_size=32,
        # fixed steps: the result must not depend on the machine's load; 8 + 4 epochs (348
        # steps, a third of 30 + 12) gave minFDE6 1.19 m against CV-k6 1.43 m and manoeuvre
        # masses within 0.10 of the generator's (measured 2026-12-22; the margins of this test)
        epochs=(8, 4),
    )
    report = run_demo(tmp_path / "demo", options, progress=False, echo=lambda _: None)
    assert report.figure.stat().st_size > 10_000
    result = json.loads(report.metrics_json.read_text())
    assert {"gneva", "constant_velocity", "constant_velocity_k6"} <= set(result["models"])
    gneva = result["models"]["gneva"]["all"]
    cv_k6 = result["models"]["constant_velocity_k6"]["all"]
    # the trained model beats the K = 6 constant-velocity baseline on the demo's val
    assert gneva["minFDE6"] < cv_k6["minFDE6"], (gneva, cv_k6)
    assert report.exit_mass is not None and report.exit_mass.num_samples > 0
    gen = sum(r.generator_probability for r in report.exit_mass.rows)
    pred = sum(r.predicted_mass for r in report.exit_mass.rows)
    assert gen == pytest.approx(1.0) and pred == pytest.approx(1.0, abs=1e-6)
    # the posterior predictive's mass per manoeuvre follows the generator's probabilities
    for row in report.exit_mass.rows:
        assert abs(row.predicted_mass - row.generator_probability) <= MANOEUVRE_MASS_TOLERANCE, row
    summary = json.loads((tmp_path / "demo" / "demo.json").read_text())
    assert summary["wall_s"] > 0 and Path(summary["figure"]).exists()
