"""Protocol figures (``gneva_model.experiments.protocol_plots``) from hand-made results payloads."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from gneva_data.errors import ConfigError
from gneva_model.experiments.protocol_plots import plot_learning_curves, plot_matrix, read_results


def _payload(steps: tuple[int, int] | None, fde: float) -> dict:
    rows = {
        "constant_velocity_k6": {"minFDE6": 2.0, "MR6_interaction": 0.5, "count": 10},
        "intersection__gneva": {"minFDE6": fde, "MR6_interaction": 0.2, "count": 10, "seeds": 3},
        "intersection__regression": {"minFDE6": fde + 0.1, "MR6_interaction": 0.25, "count": 10},
    }
    return {
        "protocol": "cross-scenario",
        "cache": "C",
        "settings": {
            "seeds": [0, 1, 2],
            "spatial_steps": None if steps is None else steps[0],
            "trajectory_steps": None if steps is None else steps[1],
        },
        "eval_sets": [{"name": "intersection_val", "n": 10}],
        "results": {"intersection_val": rows},
        "results_std": {"intersection_val": {"intersection__gneva": {"minFDE6": 0.05}}},
        "comparisons": [
            {
                "train_set": "intersection",
                "eval_set": "intersection_val",
                "metric": "minFDE6",
                "estimate": -0.1,
                "low": -0.2,
                "high": 0.0,
            }
        ],
    }


def test_matrix_and_learning_curves_are_written(tmp_path: Path) -> None:
    png = plot_matrix(_payload((10, 2), 1.0), tmp_path / "m.png")
    assert png.stat().st_size > 1000
    curves = plot_learning_curves(
        [_payload((40, 8), 0.8), _payload((10, 2), 1.2)], tmp_path / "c.png"
    )
    assert curves.stat().st_size > 1000


def test_learning_curves_need_equal_steps_runs(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="equal-steps"):
        plot_learning_curves([_payload(None, 1.0)], tmp_path / "c.png")
    with pytest.raises(ConfigError, match="not a protocol results file"):
        read_results(tmp_path / "missing")


def test_cli_protocol_curves(tmp_path: Path) -> None:
    from gneva_cli.main import cli

    dirs = []
    for i, steps in enumerate([(10, 2), (20, 4)]):
        d = tmp_path / f"b{i}"
        d.mkdir()
        (d / "results.json").write_text(json.dumps(_payload(steps, 1.0 - 0.1 * i)))
        dirs.append(str(d))
    res = CliRunner().invoke(cli, ["protocol-curves", *dirs, "--out", str(tmp_path / "lc.png")])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "lc.png").stat().st_size > 1000
