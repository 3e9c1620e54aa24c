"""The paper's protocols (``gneva_model.experiments.protocols``) on a cache of the real INTERACTION case
files (EP0 intersection + OF roundabout, train and val)."""

from __future__ import annotations

import json
from pathlib import Path

import polars as pl
import pytest

from gneva_data.errors import ConfigError, GnevaError
from gneva_data.splits import select_samples, shared_units
from gneva_model.experiments.protocols import (
    PROTOCOLS,
    ProtocolOptions,
    check_no_overlap,
    plan_protocol,
    run_protocol,
)


@pytest.fixture(scope="module")
def cache(interaction_root: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    from gneva_data.cache.prep import prep

    out = tmp_path_factory.mktemp("proto_cache")
    prep("interaction", interaction_root, out, splits=("train", "val"), workers=1, progress=False)
    return out


def _rows(cache: Path, select: dict) -> pl.DataFrame:
    index = pl.read_parquet(cache / "index.parquet")
    return select_samples(index, **select) if select else index


@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_train_sets_hold_train_rows_and_eval_sets_val_rows(cache: Path, protocol: str) -> None:
    plan = plan_protocol(protocol, cache)
    index = pl.read_parquet(cache / "index.parquet")
    evals = {e.name: e for e in plan.eval_sets}
    for ts in plan.train_sets:
        rows = (
            index.filter(pl.col("split") == "train")
            if ts.split == "train"
            else _rows(cache, ts.select).join(index, on="sample_id")
        )
        assert set(rows["split"].unique()) == {"train"}, ts.name
        for name in ts.eval_sets:
            es = evals[name]
            ev = (
                index.filter(pl.col("split") == "val")
                if es.split == "val"
                else _rows(cache, es.select).join(index, on="sample_id")
            )
            assert set(ev["split"].unique()) == {"val"}
            # no case / recording on both sides (compared without the split: unit keys)
            assert not shared_units(ev, rows), (ts.name, name)


def test_cross_scenario_and_lolo_plans(cache: Path) -> None:
    cs = plan_protocol("cross-scenario", cache)
    assert [t.name for t in cs.train_sets] == ["intersection", "roundabout"]
    assert [e.name for e in cs.eval_sets] == ["intersection_val", "roundabout_val"]
    assert all(t.eval_sets == ("intersection_val", "roundabout_val") for t in cs.train_sets)
    lolo = plan_protocol("lolo", cache)
    assert [t.name for t in lolo.train_sets] == [
        "minus_DR_DEU_Roundabout_OF",
        "minus_DR_USA_Intersection_EP0",
    ]
    assert lolo.train_sets[0].select["exclude_locations"] == ["DR_DEU_Roundabout_OF"]
    assert lolo.train_sets[0].eval_sets == ("DR_DEU_Roundabout_OF_val",)


def test_unknown_protocol_and_missing_val_rows(cache: Path, tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="unknown protocol"):
        plan_protocol("table-9", cache)
    only_train = tmp_path / "c"
    index = pl.read_parquet(cache / "index.parquet").filter(pl.col("split") == "train")
    only_train.mkdir()
    index.write_parquet(only_train / "index.parquet")
    with pytest.raises(ConfigError, match="needs train and val rows"):
        plan_protocol("in-distribution", only_train)


def test_tuning_split_is_carved_from_the_training_recordings(cache: Path) -> None:
    """fit ∪ tune = the training set's rows; fit, tune and every eval set share no recording."""
    index = pl.read_parquet(cache / "index.parquet")
    untuned = {
        t.name: t for t in plan_protocol("cross-scenario", cache, tuning_fraction=0.0).train_sets
    }
    for ts in plan_protocol("cross-scenario", cache).train_sets:
        assert ts.tune_split is not None and ts.split.endswith("_fit")
        fit = _rows(cache, ts.select)
        tune = _rows(cache, ts.tune_select)
        whole = _rows(cache, untuned[ts.name].select)
        assert fit.height and tune.height
        assert sorted(fit["sample_id"].to_list() + tune["sample_id"].to_list()) == sorted(
            whole["sample_id"].to_list()
        )
        fit_groups = set(fit.join(index, on="sample_id")["group_id"])
        tune_groups = set(tune.join(index, on="sample_id")["group_id"])
        assert not fit_groups & tune_groups
        assert set(tune.join(index, on="sample_id")["split"]) == {"train"}


def test_bad_tuning_fraction(cache: Path) -> None:
    with pytest.raises(ConfigError, match="tuning fraction"):
        plan_protocol("in-distribution", cache, tuning_fraction=1.0)


@pytest.mark.slow
def test_cross_scenario_protocol_end_to_end(cache: Path, tmp_path: Path) -> None:
    from gneva_model.experiments.protocols import TrainingSettings

    out = tmp_path / "proto"
    training = TrainingSettings(
        hidden_size=16, max_minutes=None, spatial_steps=6, trajectory_steps=3
    )
    payload = run_protocol(
        "cross-scenario",
        cache,
        out,
        ProtocolOptions(heads=("gneva", "regression"), seeds=(0, 1), training=training, parallel=2),
        log=lambda _: None,
    )
    results = json.loads((out / "results.json").read_text())
    assert results["protocol"] == "cross-scenario"
    for name in ("intersection_val", "roundabout_val"):
        rows = results["results"][name]
        assert {"constant_velocity", "constant_velocity_k6"} <= set(rows)
        for row in ("intersection__gneva", "roundabout__regression"):
            assert rows[row]["count"] > 0 and rows[row]["minFDE6"] > 0 and rows[row]["seeds"] == 2
            per_seed = [
                results["results_per_seed"][name][f"{row}__s{s}"]["minFDE6"] for s in (0, 1)
            ]
            assert rows[row]["minFDE6"] == pytest.approx(sum(per_seed) / 2)
    # every run's inference settings were chosen on its own tuning split
    for r in results["runs"]:
        assert r["returncode"] == 0 and r["steps"] == {"spatial": 6, "trajectory": 3}
        tuned = json.loads((out / "evals" / f"{r['name']}__tuning.json").read_text())
        assert tuned["split"] == f"proto_{r['train_set']}_tune"
        assert (tuned["settings"]["nms_radius_m"] is None) == (r["head"] == "regression")
    assert {c["metric"] for c in payload["comparisons"]} == {
        "minFDE6",
        "MR6_argoverse",
        "MR6_interaction",
    }
    for c in payload["comparisons"]:
        assert c["low"] <= c["estimate"] <= c["high"]
    assert len(payload["ood_drop_intervals"]) == 2
    md = (out / "results.md").read_text()
    assert "Relative OOD drop" in md and "gneva train --cache" in md and "95 %" in md
    assert (out / "matrix.png").stat().st_size > 1000
    # a rerun reuses everything; other settings are refused, not silently reused
    again = run_protocol(
        "cross-scenario",
        cache,
        out,
        ProtocolOptions(seeds=(0, 1), training=training),
        log=lambda _: None,
    )
    # (NaN-aware: the baselines' density columns are NaN)
    assert json.dumps(again["results"], sort_keys=True) == json.dumps(
        payload["results"], sort_keys=True
    )
    other = TrainingSettings(hidden_size=16, max_minutes=None, spatial_steps=7, trajectory_steps=3)
    with pytest.raises(GnevaError, match="other settings"):
        run_protocol(
            "cross-scenario",
            cache,
            out,
            ProtocolOptions(seeds=(0,), training=other),
            log=lambda _: None,
        )


def test_check_no_overlap_refuses_a_recording_in_both_sides(leaked_cache: Path) -> None:
    """One recording, its first half ``train`` and second half ``val`` (ids all differ)."""
    from gneva_model.evaluation.evaluate import open_dataset
    from tests.conftest import LEAKED_RECORDING

    index = pl.read_parquet(leaked_cache / "index.parquet")
    train_ids = set(index.filter(pl.col("split") == "train")["sample_id"])
    val = open_dataset(leaked_cache, "val")
    assert not train_ids & set(val.index["sample_id"])  # what evaluate's trained_ids compared
    with pytest.raises(GnevaError, match=rf"in both .*{LEAKED_RECORDING}"):
        check_no_overlap(train_ids, val, what="run on val")
    with pytest.raises(GnevaError, match="no training selection"):
        check_no_overlap(None, val, what="run on val")


def test_check_no_overlap_passes_held_out_recordings(cache: Path) -> None:
    from gneva_model.evaluation.evaluate import open_dataset

    index = pl.read_parquet(cache / "index.parquet")
    train_ids = set(index.filter(pl.col("split") == "train")["sample_id"])
    check_no_overlap(train_ids, open_dataset(cache, "val"), what="run on val")


def _write_run_config(tmp_path: Path, seed: int, split: str) -> tuple[Path, dict]:
    """A run folder whose config.json is a 560 + 160-step hidden-64 GNeVA run without the density
    keys (so, by LEGACY_MODEL_KEYS, a paper run: λ = 1, elbo, context, origin)."""
    run = tmp_path / "run"
    run.mkdir()
    cfg = {
        "model": {"head": "gneva", "hidden_size": 64},
        "train": {
            "batch_size": 64,
            "seed": seed,
            "max_minutes": None,
            "spatial_steps": 560,
            "trajectory_steps": 160,
        },
        "data": {"split": split},
    }
    (run / "config.json").write_text(json.dumps(cfg))
    return run, cfg


def test_config_mismatches_names_every_difference(tmp_path: Path) -> None:
    """A reused run must have been trained the way the protocol says (else it is refused)."""
    from gneva_model.experiments.protocols import TrainingSettings, config_mismatches

    ts = TrainingSettings(
        hidden_size=64,
        max_minutes=None,
        spatial_steps=560,
        trajectory_steps=160,
        kl_weight=1.0,
        goal_anchor="origin",
    )
    run, cfg = _write_run_config(tmp_path, seed=1, split="proto_train_fit")
    assert config_mismatches(run, ts.expected("gneva", 1, "proto_train_fit")) == []
    bad = config_mismatches(run, ts.expected("regression", 2, "proto_other_fit"))
    assert [b.split(":")[0] for b in bad] == ["model.head", "train.seed", "data.split"]
    cfg["train"]["spatial_steps"] = 500
    (run / "config.json").write_text(json.dumps(cfg))
    assert config_mismatches(run, ts.expected("gneva", 1, "proto_train_fit")) == [
        "train.spatial_steps: run has 500, protocol wants 560"
    ]


def test_a_lane_means_protocol_refuses_a_paper_run_and_trains_with_the_option(
    tmp_path: Path,
) -> None:
    """goal_means is part of what a reused run must match (a run without the key is the
    paper's ``context``), and the protocol's train command passes it on."""
    from gneva_model.experiments.protocols import (
        TrainingSettings,
        _train_command,
        config_mismatches,
    )

    lanes = TrainingSettings(
        max_minutes=None,
        spatial_steps=560,
        trajectory_steps=160,
        goal_means="lanes",
        kl_weight=1.0,
        goal_anchor="origin",
    )
    run, cfg = _write_run_config(tmp_path, seed=0, split="s")
    assert config_mismatches(run, lanes.expected("gneva", 0, "s")) == [
        "model.goal_means: run has 'context', protocol wants 'lanes'"
    ]
    cfg["model"]["goal_means"] = "lanes"
    (run / "config.json").write_text(json.dumps(cfg))
    assert config_mismatches(run, lanes.expected("gneva", 0, "s")) == []
    cmd = _train_command(tmp_path, "s", run, "gneva", 0, lanes)
    assert cmd[cmd.index("--goal-means") + 1] == "lanes"
    assert "--goal-means" not in _train_command(tmp_path, "s", run, "regression", 0, lanes)


@pytest.mark.parametrize("head", ["gneva", "regression"])
def test_a_velocity_anchor_protocol_gives_every_head_the_option(tmp_path: Path, head: str) -> None:
    """goal_anchor applies to both heads (the comparator gets the same option): a run without
    the key is an ``origin`` run and is refused, and every head's train command passes it."""
    from gneva_model.experiments.protocols import (
        TrainingSettings,
        _train_command,
        config_mismatches,
    )

    ts = TrainingSettings(
        max_minutes=None,
        spatial_steps=560,
        trajectory_steps=160,
        kl_weight=1.0,
        goal_anchor="velocity",
    )
    run, cfg = _write_run_config(tmp_path, seed=0, split="s")
    cfg["model"]["head"] = head
    (run / "config.json").write_text(json.dumps(cfg))
    assert config_mismatches(run, ts.expected(head, 0, "s")) == [
        "model.goal_anchor: run has 'origin', protocol wants 'velocity'"
    ]
    cmd = _train_command(tmp_path, "s", run, head, 0, ts)
    assert cmd[cmd.index("--goal-anchor") + 1] == "velocity"


@pytest.mark.parametrize(("density", "road_prior"), [(True, True), (False, False)])
def test_evaluation_passes_the_density_and_road_prior_choices_to_the_tuning(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, density: bool, road_prior: bool
) -> None:
    """--no-density / --no-road-prior must reach every run's tuning (a reformat once lost one)."""
    import polars as pl

    from gneva_model.evaluation import evaluate as ev_mod
    from gneva_model.experiments import protocols as proto
    from gneva_model.training import checkpoint as ckpt

    class Stop(Exception):
        pass

    seen: dict[str, bool] = {}

    def fake_run_settings(*args: object, **kwargs: object) -> None:
        options = args[5]
        assert isinstance(options, proto.ProtocolOptions)
        seen["density"], seen["road_prior"] = options.density, options.road_prior
        raise Stop

    class FakeSet:
        index = pl.DataFrame(
            {"sample_id": [], "group_id": []}, schema={"sample_id": pl.Utf8, "group_id": pl.Utf8}
        )

        def __len__(self) -> int:
            return 0

    monkeypatch.setattr(ev_mod, "open_dataset", lambda cache, split: FakeSet())
    monkeypatch.setattr(ckpt, "load_run", lambda run_dir: (None, None))
    monkeypatch.setattr(proto, "_scores", lambda *a, **k: pl.DataFrame({"sample_id": []}))
    monkeypatch.setattr(proto, "_run_settings", fake_run_settings)
    ts = proto.TrainSet("a", "proto_a_fit", {}, ("b_val",), tune_split="proto_a_tune")
    plan = proto.ProtocolPlan("lolo", [ts], [proto.EvalSet("b_val", "proto_b_val", {})])
    rec = proto.RunRecord("a__gneva__s0", "a", "gneva", str(tmp_path / "run"), "cmd")
    with pytest.raises(Stop):
        options = proto.ProtocolOptions(eval_batch_size=4, density=density, road_prior=road_prior)
        proto._evaluate_protocol(plan, tmp_path, tmp_path, [rec], options, lambda _: None)
    assert seen == {"density": density, "road_prior": road_prior}


def test_protocol_means_fill_the_group_statistics_like_gneva_eval() -> None:
    """calErr and area80_med are NaN per scene; the protocol's tables compute them over the
    scenes (they showed "—" before), the other columns are means of the finite values."""
    import polars as pl

    from gneva_model.experiments.protocols import _means

    nan = float("nan")
    frame = pl.DataFrame(
        {
            "sample_id": ["a", "b", "c", "d"],
            "cov50": [1.0, 0.0, 1.0, 0.0],
            "cov80": [1.0, 1.0, 1.0, 0.0],
            "cov95": [1.0, 1.0, 1.0, 1.0],
            "calErr": [nan] * 4,
            "area80_mean": [1.0, 2.0, 3.0, 100.0],
            "area80_med": [nan] * 4,
            "minFDE6": [1.0, 2.0, nan, float("inf")],
        }
    )
    m = _means(frame)
    assert m["calErr"] == pytest.approx((0.0 + 0.05 + 0.05) / 3)
    assert m["area80_med"] == pytest.approx(2.5)
    assert m["area80_mean"] == pytest.approx(26.5)
    assert m["cov80"] == pytest.approx(0.75)
    assert m["minFDE6"] == pytest.approx(1.5)
