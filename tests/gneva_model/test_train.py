"""Tests of the two-stage training loop: run dir, resume equivalence, stage freezing, errors,
``train`` on a real cache written with the cache writers, overfitting."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from gneva_data._io import is_tmp_path
from gneva_data.dataset import collate
from gneva_data.errors import ConfigError
from gneva_data.sample import Sample
from gneva_data.testing import random_sample
from gneva_model.config import GnevaConfig, TrainConfig
from gneva_model.training.checkpoint import (
    FINAL,
    SPATIAL_LAST,
    TRAJECTORY_LAST,
    checkpoint_path,
    load_checkpoint,
    load_run,
)
from gneva_model.training.train import TrainOptions, fit, train
from tests.helpers import random_samples, write_cache

TINY = GnevaConfig(hidden_size=16, num_heads=2, subgraph_layers=2, context_layers=1)
OVERFIT_SPATIAL_STEPS = 400  # one step per epoch (batch = all 32 samples)
OVERFIT_TRAJECTORY_STEPS = 100


def _samples(n: int, seed: int = 0, **kwargs: int) -> list[Sample]:
    return random_samples(n, seed=seed, max_polylines=4, **kwargs)


def _fit(samples: list[Sample], out: Path, tc: TrainConfig, **kwargs: object) -> Path:
    options = {k: kwargs.pop(k) for k in ("resume", "max_steps") if k in kwargs}
    return fit(
        samples,
        out,
        TrainOptions(model_config=TINY, train_config=tc, progress=False, **options),  # type: ignore[arg-type]
        collate_fn=collate,
        **kwargs,  # type: ignore[arg-type]
    )


def _tc(**kwargs: object) -> TrainConfig:
    base = {"epochs": 2, "trajectory_epochs": 1, "batch_size": 4, "warmup_steps": 2, "log_every": 1}
    return TrainConfig(**{**base, **kwargs})  # type: ignore[arg-type]


def _state(path: Path) -> dict[str, torch.Tensor]:
    return load_checkpoint(path)["model"]  # type: ignore[no-any-return]


def test_run_dir_layout_and_load_run(tmp_path: Path) -> None:
    samples = _samples(10)
    run = _fit(samples, tmp_path / "run", _tc())
    config = json.loads((run / "config.json").read_text())
    assert GnevaConfig.from_dict(config["model"]).hidden_size == TINY.hidden_size
    assert config["model"]["history_steps"] == samples[0].history_steps
    assert TrainConfig.from_dict(config["train"]) == _tc()
    for name in (SPATIAL_LAST, TRAJECTORY_LAST, FINAL):
        assert checkpoint_path(run, name).is_file()
    lines = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    spe = 3  # ceil(10 / 4)
    steps = [x for x in lines if x["event"] == "step"]
    assert len(steps) == 2 * spe + 1 * spe
    assert {x["stage"] for x in steps} == {"spatial", "trajectory"}
    assert all(np.isfinite(x["loss"]) for x in steps)
    assert lines[-1]["event"] == "finished"
    model, cfg = load_run(run)
    assert cfg.raw == config and cfg.model == GnevaConfig.from_dict(config["model"])
    assert cfg.train == _tc() and cfg.history_steps == samples[0].history_steps
    assert cfg.future_steps == TINY.future_steps and cfg.data == config["data"]
    final = _state(checkpoint_path(run, FINAL))
    for k, v in model.state_dict().items():
        assert torch.equal(v, final[k]), k
    assert not any(is_tmp_path(p) for p in run.rglob("*"))  # no temporary file left


@pytest.mark.parametrize(
    "stop_at",
    [
        pytest.param(4, id="mid-stage1-epoch2"),
        pytest.param(6, id="end-of-stage1"),
        pytest.param(8, id="mid-stage2"),
    ],
)
def test_resume_gives_same_final_weights(tmp_path: Path, stop_at: int) -> None:
    samples = _samples(10, seed=1)
    straight = _fit(samples, tmp_path / "straight", _tc(trajectory_epochs=2))
    part = _fit(samples, tmp_path / "part", _tc(trajectory_epochs=2), max_steps=stop_at)
    assert not checkpoint_path(part, FINAL).is_file()
    resumed = _fit(samples, part, _tc(trajectory_epochs=2), resume=True)
    a, b = _state(checkpoint_path(straight, FINAL)), _state(checkpoint_path(resumed, FINAL))
    for k in a:
        assert torch.equal(a[k], b[k]), k
    logged = [json.loads(x) for x in (resumed / "metrics.jsonl").read_text().splitlines()]
    steps = [x["global_step"] for x in logged if x["event"] == "step"]
    assert steps == list(range(1, 2 * 3 + 2 * 3 + 1))  # every step once, across both runs


def test_stages_train_disjoint_parameters(tmp_path: Path) -> None:
    samples = _samples(8, seed=2)
    torch.manual_seed(0)
    run = _fit(samples, tmp_path / "run", _tc(seed=0))
    from gneva_model.nn.model import GNeVA

    torch.manual_seed(0)
    init = GNeVA(GnevaConfig.from_dict({**TINY.to_dict(), "history_steps": 10})).state_dict()
    spatial, final = _state(checkpoint_path(run, SPATIAL_LAST)), _state(checkpoint_path(run, FINAL))
    for k in init:
        if k.startswith("trajectory_net."):
            assert torch.equal(spatial[k], init[k]), f"stage 1 changed {k}"
            assert not torch.equal(final[k], spatial[k]), f"stage 2 did not train {k}"
        else:
            assert torch.equal(final[k], spatial[k]), f"stage 2 changed {k}"
    changed = [
        k
        for k in init
        if not k.startswith("trajectory_net.") and not torch.equal(spatial[k], init[k])
    ]
    assert len(changed) == sum(1 for k in init if not k.startswith("trajectory_net."))


def test_existing_run_needs_resume(tmp_path: Path) -> None:
    samples = _samples(4)
    run = _fit(samples, tmp_path / "run", _tc(epochs=1, trajectory_epochs=0))
    with pytest.raises(ConfigError, match="already exists"):
        _fit(samples, run, _tc())
    # resuming a finished run is a no-op
    before = checkpoint_path(run, FINAL).stat().st_mtime_ns
    _fit(samples, run, _tc(), resume=True)
    assert checkpoint_path(run, FINAL).stat().st_mtime_ns == before


@pytest.mark.parametrize(
    ("tc", "match"),
    [
        pytest.param({"device": "tpu"}, "device", id="unknown-device"),
        pytest.param({"batch_size": 0}, "batch_size", id="zero-batch"),
        pytest.param({"lr": -1.0}, "lr", id="negative-lr"),
    ],
)
def test_bad_train_config(tmp_path: Path, tc: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        _fit(_samples(2), tmp_path / "run", _tc(**tc))


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the no-CUDA error")
def test_cuda_without_gpu_is_config_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cuda"):
        _fit(_samples(2), tmp_path / "run", _tc(device="cuda"))


def test_config_from_dict_rejects_bad_input() -> None:
    with pytest.raises(ConfigError, match="unknown key"):
        GnevaConfig.from_dict({"hidden": 3})
    with pytest.raises(ConfigError, match="hidden_size"):
        GnevaConfig.from_dict({"hidden_size": "big"})
    with pytest.raises(ConfigError, match="num_heads"):
        GnevaConfig.from_dict({"hidden_size": 30, "num_heads": 4})
    with pytest.raises(ConfigError, match="trajectory_epochs"):
        TrainConfig.from_dict({"trajectory_epochs": "x"})
    tc = TrainConfig(epochs=3, lr=2e-3)
    assert TrainConfig.from_dict(json.loads(json.dumps(tc.to_dict()))) == tc
    assert TrainConfig.from_dict({"lr": 1}).lr == 1.0


def test_train_on_cache_with_val_split(tmp_path: Path) -> None:
    cache = write_cache(tmp_path / "cache", _samples(6, seed=4))
    run = train(
        cache,
        tmp_path / "run",
        TrainOptions(
            model_config=TINY, train_config=_tc(epochs=1, trajectory_epochs=1), progress=False
        ),
        val_split="train",
    )
    lines = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    epochs = [x for x in lines if x["event"] == "epoch"]
    assert [x["stage"] for x in epochs] == ["spatial", "trajectory"]
    assert all(np.isfinite(x["val_loss"]) for x in epochs)
    config = json.loads((run / "config.json").read_text())
    assert config["data"]["cache"] == str(cache) and config["data"]["split"] == "train"
    model, _ = load_run(run)
    assert model.config.history_steps == 10


def test_empty_split_is_config_error(tmp_path: Path) -> None:
    cache = write_cache(tmp_path / "cache", _samples(3))
    with pytest.raises(ConfigError):
        train(
            cache,
            tmp_path / "run",
            TrainOptions(model_config=TINY, train_config=_tc(), progress=False),
            split="val",
        )


def _interaction_samples(root: Path, n: int, radius_m: float) -> list[Sample]:
    from gneva_data.scenario import Scenario, build_samples
    from gneva_data.sources import get_adapter

    adapter = get_adapter("interaction", root)
    out: list[Sample] = []
    for item in adapter.discover(("train",)):
        if item.kind != "case_file":  # the case files in interaction/train
            continue
        for sc in adapter.read(item):
            if isinstance(sc, Scenario):
                out += build_samples(sc, adapter.map_index(sc.location), radius_m)
            if len(out) >= n:
                return out[:n]
    return out


def _min_fde6(model: torch.nn.Module, batch: dict) -> float:
    from gneva_model.evaluation.predict import predict
    from gneva_model.training.train import goal_from_future

    pred = predict(model, batch)  # type: ignore[arg-type]
    goal, _ = goal_from_future(batch)
    end = pred.trajectories[:, :, -1]
    return float((end - goal[:, None]).norm(dim=-1).min(dim=1).values.mean())


@pytest.mark.slow
@pytest.mark.realdata
def test_overfit_32_interaction_samples(tmp_path: Path, interaction_root: Path) -> None:
    """Stage 1 drives the loss down and the goals towards the truth; stage 2 fits the
    trajectories given the ground-truth goals."""
    samples = _interaction_samples(interaction_root, 32, radius_m=15.0)
    assert len(samples) == 32
    batch = collate(samples)
    config = GnevaConfig(hidden_size=64)
    tc = TrainConfig(
        epochs=OVERFIT_SPATIAL_STEPS,
        trajectory_epochs=OVERFIT_TRAJECTORY_STEPS,
        batch_size=32,
        lr=3e-3,
        min_lr=3e-4,
        warmup_steps=10,
        log_every=10,
    )
    torch.manual_seed(tc.seed)
    from gneva_model.nn.model import GNeVA

    untrained_fde = _min_fde6(GNeVA(config), batch)
    run = fit(
        samples,
        tmp_path / "run",
        TrainOptions(model_config=config, train_config=tc, progress=False),
        collate_fn=collate,
    )
    lines = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    spatial = [x["loss"] for x in lines if x["event"] == "step" and x["stage"] == "spatial"]
    traj = [x for x in lines if x["event"] == "step" and x["stage"] == "trajectory"]
    assert spatial[-1] < spatial[0] - 2.0
    model, _ = load_run(run)
    from gneva_model.training.train import goal_from_future

    goal, _ = goal_from_future(batch)
    with torch.no_grad():
        context = model(batch).context
        fitted = model.trajectory(context, goal[:, None])[:, 0]
    valid = batch["target_future_valid"]
    ade_gt_goal = float(
        ((fitted - batch["target_future_xy"]).norm(dim=-1) * valid).sum() / valid.sum()
    )
    assert traj[-1]["ade_m"] < 0.5 and ade_gt_goal < 0.5
    fde = _min_fde6(model, batch)
    print(
        f"overfit: minFDE6 {fde:.3f} m (untrained {untrained_fde:.3f} m), ADE given GT goal {ade_gt_goal:.3f} m, stage-1 loss {spatial[0]:.2f} -> {spatial[-1]:.2f}"
    )
    assert fde < 0.1, (fde, untrained_fde)


def test_logged_learning_rates_follow_the_schedule(tmp_path: Path) -> None:
    from gneva_model.training.schedule import effective_warmup_steps, lr_at

    tc = _tc(epochs=3, trajectory_epochs=0, warmup_steps=1000, lr=2e-3, min_lr=1e-5)
    run = _fit(_samples(10, seed=5), tmp_path / "run", tc)
    lines = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    lrs = [x["lr"] for x in lines if x["event"] == "step"]
    total = 3 * 3
    w = effective_warmup_steps(1000, total)
    assert w == 1
    expected = [
        lr_at(s, lr=2e-3, min_lr=1e-5, warmup_steps=w, total_steps=total) for s in range(total)
    ]
    assert lrs == pytest.approx(expected)
    assert lrs[-1] == pytest.approx(1e-5)


# ------------------------------------------------------------------ weight decay
def test_weight_decay_only_on_linear_weights() -> None:
    from gneva_model.nn.model import build_model
    from gneva_model.training.train import decay_param_groups

    for head in ("gneva", "regression"):
        model = build_model(GnevaConfig(hidden_size=16, num_heads=2, head=head))
        params = list(model.parameters())
        decay, no_decay = decay_param_groups(model, params, 1e-3)
        assert decay["weight_decay"] == 1e-3 and no_decay["weight_decay"] == 0.0
        names = {id(p): n for n, p in model.named_parameters()}
        decayed = {names[id(p)] for p in decay["params"]}
        kept = {names[id(p)] for p in no_decay["params"]}
        assert len(decayed) + len(kept) == len(params)
        linear = {
            f"{m}.weight" for m, mod in model.named_modules() if isinstance(mod, torch.nn.Linear)
        } | {
            f"{m}.in_proj_weight"
            for m, mod in model.named_modules()
            if isinstance(mod, torch.nn.MultiheadAttention)
        }
        assert decayed == linear
        assert all(
            n.endswith(("bias", "in_proj_bias"))
            or "norm" in n
            or "embedding" in n
            or "role" in n
            or n.startswith("prior.")
            or ".net.1." in n
            for n in kept
        ), kept
        if head == "gneva":
            assert {"prior.pi_logits", "prior.log_beta0", "prior.eta0_param"} <= kept


# ------------------------------------------------------------------ budget
def test_max_minutes_fits_both_stages_to_the_budget(tmp_path: Path) -> None:
    samples = _samples(24)
    tc = _tc(max_minutes=0.1, epochs=1000, trajectory_epochs=1000)
    run = _fit(samples, tmp_path / "run", tc)
    plan = json.loads((run / "budget.json").read_text())
    lines = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    ends = {x["stage"]: x for x in lines if x["event"] == "stage_end"}
    cut = {x["stage"] for x in lines if x["event"] == "deadline"}
    # the schedule spans the planned (then re-fitted) steps, not the 1000 configured epochs
    assert 1 <= plan["spatial_steps"] < 1000 * 6 and plan["trajectory_share"] == 0.15
    for stage in ("spatial", "trajectory"):
        end = ends[stage]
        assert 1 <= end["stage_step"] <= end["planned_steps"]
        assert stage in cut or end["stage_step"] == end["planned_steps"]
    assert lines[-1]["event"] == "finished" and checkpoint_path(run, FINAL).is_file()
    # the whole run stays within the budget (plus a generous margin for a loaded machine)
    assert lines[-1]["time_s"] <= 60 * 0.1 + 5.0
    # a stage that ran its schedule to the end finished at the cosine's minimum
    steps = [x for x in lines if x["event"] == "step" and x["stage"] == "spatial"]
    if "spatial" not in cut and steps[-1]["stage_step"] == ends["spatial"]["stage_step"]:
        assert steps[-1]["lr"] == pytest.approx(tc.min_lr, rel=1e-6)


def test_max_minutes_is_validated() -> None:
    for bad in (0, -1, float("nan"), float("inf")):
        with pytest.raises(ConfigError, match="max_minutes"):
            TrainConfig(max_minutes=bad).validate()


# ------------------------------------------------------------------ regression comparator
def test_regression_run_trains_loads_and_is_named_in_eval(tmp_path: Path) -> None:
    from gneva_model.config import GoalSampling
    from gneva_model.evaluation.evaluate import EvalSettings, evaluate
    from gneva_model.nn.model import GoalRegressor

    samples = _samples(16)
    cfg = GnevaConfig(**{**TINY.to_dict(), "head": "regression"})
    run = fit(
        samples,
        tmp_path / "run",
        TrainOptions(model_config=cfg, train_config=_tc(), progress=False),
        collate_fn=collate,
    )  # type: ignore[arg-type]
    model, config = load_run(run)
    assert isinstance(model, GoalRegressor) and config.model.head == "regression"
    res = evaluate(
        model, samples, EvalSettings(batch_size=8, sampling=GoalSampling(k=3)), progress=False
    )
    assert "regression" in res.models and "constant_velocity_k3" in res.models
    assert "minFDE3" in res.models["regression"]["all"]
    assert "goalNLL" not in res.models["regression"]["all"] or not np.isfinite(
        res.models["regression"]["all"]["goalNLL"]
    )


# ------------------------------------------------------------------ eval rows, selection
def test_train_refuses_eval_rows_and_records_the_selection(tmp_path: Path) -> None:
    from gneva_model.evaluation.evaluate import EvalSettings, evaluate
    from gneva_model.training.train import read_selection

    rng = np.random.default_rng(3)
    samples = [
        random_sample(rng, num_polylines=2, sample_id=f"interaction/{split}/DR_Test/{i}/1")
        for i, split in enumerate(["train"] * 6 + ["val"] * 3)
    ]
    for s in samples:
        s.split = s.sample_id.split("/")[1]
    cache = write_cache(tmp_path / "cache", samples)
    kw = {
        "model_config": TINY,
        "train_config": _tc(epochs=1, trajectory_epochs=1),
        "progress": False,
    }
    with pytest.raises(ConfigError, match="--allow-eval-rows"):
        train(cache, tmp_path / "bad", TrainOptions(**kw), split="val")  # type: ignore[arg-type]
    assert not (tmp_path / "bad").exists()
    run = train(cache, tmp_path / "ok", TrainOptions(**kw), split="train")  # type: ignore[arg-type]
    ids = read_selection(run)
    assert ids == {s.sample_id for s in samples[:6]}
    config = json.loads((run / "config.json").read_text())
    assert config["data"]["selection"]["num_samples"] == 6
    model, _ = load_run(run)
    res = evaluate(model, samples, EvalSettings(batch_size=4, trained_ids=ids), progress=False)
    assert res.num_seen_in_training == 6 and "training selection" in res.warnings[0]
    held_out = evaluate(
        model, samples[6:], EvalSettings(batch_size=4, trained_ids=ids), progress=False
    )
    assert held_out.num_seen_in_training == 0 and not held_out.warnings
    forced = train(
        cache, tmp_path / "forced", TrainOptions(**kw), split="val", allow_eval_rows=True
    )  # type: ignore[arg-type]
    assert (
        json.loads((forced / "config.json").read_text())["data"]["selection"]["eval_rows"]["val"]
        == 3
    )


def test_train_takes_future_steps_from_the_data_and_validates_on_another_split(
    tmp_path: Path,
) -> None:
    """T = 60 data (Argoverse 2's length) trains without a config flag; ``val_split`` batches
    go through the validation dataset's own collate (its ids are not the training split's)."""
    rng = np.random.default_rng(4)
    samples = [
        random_sample(
            rng, num_polylines=2, future_steps=60, sample_id=f"argoverse2/{split}/X/{i}/1"
        )
        for i, split in enumerate(["train"] * 6 + ["val"] * 3)
    ]
    for s in samples:
        s.split = s.sample_id.split("/")[1]
    cache = write_cache(tmp_path / "cache", samples)
    run = train(
        cache,
        tmp_path / "run",
        TrainOptions(
            model_config=TINY, train_config=_tc(epochs=1, trajectory_epochs=1), progress=False
        ),
        split="train",
        val_split="val",
    )
    config = json.loads((run / "config.json").read_text())
    assert config["model"]["future_steps"] == 60
    lines = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    epochs = [x for x in lines if x["event"] == "epoch"]
    assert len(epochs) == 2 and all(np.isfinite(x["val_loss"]) for x in epochs)
    model, _ = load_run(run)
    assert model.trajectory(torch.zeros(1, TINY.hidden_size), torch.zeros(1, 2, 2)).shape[2] == 60


class _SlowSamples:
    """Samples whose reading takes ``delay_s`` each (a validation split slower than the probe)."""

    def __init__(self, samples: list[Sample], delay_s: float) -> None:
        self.samples, self.delay_s = samples, delay_s

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, i: int) -> Sample:
        import time

        time.sleep(self.delay_s)
        return self.samples[i]


def test_budget_validation_is_cut_at_the_deadline(tmp_path: Path) -> None:
    """A full validation pass takes ~8 s, the budget 3 s: the run still ends within it."""
    val = _SlowSamples(_samples(80, seed=1), delay_s=0.1)
    tc = _tc(max_minutes=0.05, epochs=1000, trajectory_epochs=1000)
    run = _fit(_samples(8), tmp_path / "run", tc, val_dataset=val)
    lines = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    epochs = [x for x in lines if x["event"] == "epoch"]
    assert any("val_cut" in x or "val_skipped" in x for x in epochs)
    assert lines[-1]["event"] == "finished"
    assert lines[-1]["time_s"] <= 60 * 0.05 + 2.0


def test_refit_trajectory_steps_uses_stage_1_speed() -> None:
    from gneva_model.training.train import BudgetPlan, refit_trajectory_steps

    plan = BudgetPlan(
        minutes=1.0, spatial_step_s=0.01, trajectory_step_s=0.02, eval_batch_s=0.0, probe_s=1.0,
        spatial_steps=100, trajectory_steps=50, spatial_deadline_s=50.0,
        trajectory_deadline_s=58.0, trajectory_share=0.15,
    )  # fmt: skip

    class Ctx:
        val_dataset = None
        steps_per_epoch = 1000
        tc = TrainConfig()

    # stage 1 ran at 0.02 s / step, twice the probe's 0.01: stage 2 is planned at 0.04 s / step
    spatial = {"session_steps": 100, "train_s": 2.0, "val_s": 0.0, "val_batches": 0}
    out = refit_trajectory_steps(plan, spatial, 10.0, Ctx())  # type: ignore[arg-type]
    assert out["speed_factor"] == pytest.approx(2.0)
    assert out["trajectory_steps"] == int(0.95 * 10.0 / 0.04)


@pytest.mark.parametrize(
    ("tc_kwargs", "mode", "steps"),
    [
        pytest.param({}, "epochs", {"spatial": 2 * 3, "trajectory": 3}, id="epochs"),
        pytest.param(
            {"spatial_steps": 5, "trajectory_steps": 2},
            "steps",
            {"spatial": 5, "trajectory": 2},
            id="equal-steps",
        ),
    ],
)
def test_schedule_records_steps_and_wall_time_per_stage(
    tmp_path: Path, tc_kwargs: dict, mode: str, steps: dict[str, int]
) -> None:
    run = _fit(_samples(12), tmp_path / "run", _tc(**tc_kwargs))
    stages = json.loads((run / "schedule.json").read_text())["stages"]
    lines = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    for stage, n in steps.items():
        entry = stages[stage]
        assert entry["mode"] == mode and entry["stopped_by"] == "plan"
        assert entry["steps"] == entry["planned_steps"] == n
        assert entry["steps_per_epoch"] == 3 and entry["epochs"] == pytest.approx(n / 3, abs=1e-3)
        assert entry["warmup_steps"] == 1  # 2 configured, capped at 10 % of the stage
        logged = [x for x in lines if x["event"] == "step" and x["stage"] == stage]
        assert logged[-1]["stage_step"] == n
        assert 0 < entry["train_s"] <= entry["wall_s"]
    # config.json keeps the configured schedule and records the one that ran
    config = json.loads((run / "config.json").read_text())
    assert config["train"]["warmup_steps"] == 2
    for stage, n in steps.items():
        eff = config["effective_schedule"][stage]
        assert eff["steps"] == n and eff["warmup_steps"] == 1 and eff["mode"] == mode


def test_schedule_of_a_budget_run(tmp_path: Path) -> None:
    run = _fit(_samples(12), tmp_path / "run", _tc(max_minutes=0.05, epochs=1000))
    stages = json.loads((run / "schedule.json").read_text())["stages"]
    lines = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    refit = next(x for x in lines if x["event"] == "budget_stage2")
    assert refit["speed_factor"] > 0
    for stage in ("spatial", "trajectory"):
        assert stages[stage]["mode"] == "budget" and stages[stage]["steps"] >= 1
        assert stages[stage]["stopped_by"] in ("plan", "deadline")
    assert sum(s["wall_s"] for s in stages.values()) <= 60 * 0.05 + 1.0


# ------------------------------------------------------------------ weight decay, by name
_ENCODER_DECAY = {
    "agent_encoder.layers.0.net.0.weight",
    "agent_encoder.layers.0.net.3.weight",
    "map_encoder.layers.0.net.0.weight",
    "map_encoder.layers.0.net.3.weight",
    "context_attention.layers.0.attn.in_proj_weight",
    "context_attention.layers.0.attn.out_proj.weight",
    "interaction_attention.layers.0.attn.in_proj_weight",
    "interaction_attention.layers.0.attn.out_proj.weight",
    "trajectory_net.mlp.net.0.weight",
    "trajectory_net.mlp.net.3.weight",
}
#: The decayed parameters of a 1-layer model, written out by hand (docs/design.md
#: "Training": the weights of linear maps, never embeddings, norms, biases or the prior).
EXPECTED_DECAY = {
    "gneva": _ENCODER_DECAY
    | {f"{h}_head.net.{i}.weight" for h in ("eta", "beta", "V", "nu", "z") for i in (0, 3)},
    "regression": _ENCODER_DECAY
    | {f"{h}_head.net.{i}.weight" for h in ("goal", "confidence") for i in (0, 3)},
}
#: Some of what must not be decayed (every other parameter is checked by the count).
EXPECTED_KEPT = {
    "agent_type_embedding.weight",
    "map_type_embedding.weight",
    "context_role.weight",
    "interaction_role.weight",
    "agent_encoder.layers.0.net.0.bias",
    "agent_encoder.layers.0.net.1.weight",  # LayerNorm
    "context_attention.layers.0.attn.in_proj_bias",
    "context_attention.layers.0.norm.weight",
    "trajectory_net.mlp.net.3.bias",
}


@pytest.mark.parametrize("head", ["gneva", "regression"])
def test_weight_decay_groups_by_name(head: str) -> None:
    from gneva_model.nn.model import build_model
    from gneva_model.training.train import decay_param_groups

    cfg = GnevaConfig(hidden_size=4, num_heads=2, subgraph_layers=1, context_layers=1, head=head)
    model = build_model(cfg)
    params = list(model.parameters())
    decay, no_decay = decay_param_groups(model, params, 1e-3)
    names = {id(p): n for n, p in model.named_parameters()}
    decayed = {names[id(p)] for p in decay["params"]}
    kept = {names[id(p)] for p in no_decay["params"]}
    assert decayed == EXPECTED_DECAY[head]
    assert EXPECTED_KEPT <= kept and not decayed & kept
    assert len(decayed) + len(kept) == len(params) == len(names)
    if head == "gneva":
        prior = {"prior.eta0_param", "prior.log_beta0", "prior.V0_diag_raw", "prior.V0_off"}
        assert prior | {"prior.nu0_raw", "prior.pi_logits"} <= kept


# ------------------------------------------------------------------ the deadline stops a run
class FakeClock:
    """``time.monotonic`` / ``time.perf_counter`` that advance only when a batch is made.

    Every collate costs ``0.1`` s at first; from the 21st on each costs 0.3 s more than the one
    before (the machine gets slower): the step-time estimates of the plan and its re-fits are
    always too low, so only the deadline keeps the run inside its budget.
    """

    def __init__(self) -> None:
        self.now = 1000.0
        self.calls = 0
        self.last_cost = 0.0

    def __call__(self) -> float:
        return self.now

    def collate(self, items: list[Sample]) -> object:
        self.calls += 1
        self.last_cost = 0.1 + 0.3 * max(0, self.calls - 20)
        self.now += self.last_cost
        return collate(items)


def test_the_deadline_stops_a_budget_run_that_gets_slower(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import time

    clock = FakeClock()
    monkeypatch.setattr(time, "monotonic", clock)
    monkeypatch.setattr(time, "perf_counter", clock)
    tc = _tc(max_minutes=1.0, epochs=1000, trajectory_epochs=1000)
    run = fit(
        _samples(24),
        tmp_path / "run",
        TrainOptions(model_config=TINY, train_config=tc, progress=False),
        collate_fn=clock.collate,
    )  # type: ignore[arg-type]
    lines = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert lines[-1]["event"] == "finished"
    assert {x["stage"] for x in lines if x["event"] == "deadline"} == {"spatial", "trajectory"}
    # the run ends within one (slow) step of its 60 s; without the deadline the re-fits
    # (every 25 steps, from too-low step times) let it run on for minutes
    assert lines[-1]["time_s"] <= 60.0 + 2 * clock.last_cost, (lines[-1], clock.last_cost)


# ------------------------------------------------------------------ library refusals
def test_library_refusals_without_a_run_to_resume(tmp_path: Path) -> None:
    rng = np.random.default_rng(5)
    samples = [
        random_sample(rng, num_polylines=2, sample_id=f"interaction/{split}/DR_Test/{i}/1")
        for i, split in enumerate(["train"] * 4 + ["val"] * 2)
    ]
    for s in samples:
        s.split = s.sample_id.split("/")[1]
    cache = write_cache(tmp_path / "cache", samples)
    kw = {
        "model_config": TINY,
        "train_config": _tc(epochs=1, trajectory_epochs=1),
        "progress": False,
    }
    # resume=True on a folder without a run is a fresh start: the eval-row refusal holds
    with pytest.raises(ConfigError, match="--allow-eval-rows"):
        train(cache, tmp_path / "fresh", TrainOptions(resume=True, **kw), split="val")  # type: ignore[arg-type]
    assert not (tmp_path / "fresh").exists()
    # a folder of the user's own files is not a run directory
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep")
    for resume in (False, True):
        with pytest.raises(ConfigError, match=r"not a gneva run \(it holds notes.txt\)"):
            train(cache, mine, TrainOptions(resume=resume, **kw), split="train")  # type: ignore[arg-type]
    assert sorted(p.name for p in mine.iterdir()) == ["notes.txt"]
    # nothing to train: refused, not a silent empty run
    nothing = {**kw, "train_config": _tc(epochs=0, trajectory_epochs=0)}
    with pytest.raises(ConfigError, match="nothing to train"):
        train(cache, tmp_path / "none", TrainOptions(**nothing), split="train")  # type: ignore[arg-type]
    assert not (tmp_path / "none" / "config.json").exists()
    # ... but stage 2 alone trains
    stage2 = {**kw, "train_config": _tc(epochs=0, trajectory_epochs=1)}
    run = train(cache, tmp_path / "s2", TrainOptions(**stage2), split="train")  # type: ignore[arg-type]
    assert checkpoint_path(run, FINAL).is_file()
