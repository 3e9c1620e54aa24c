"""The goal-head registry (gneva_model/heads.py): every place that tells heads apart reads it."""

from __future__ import annotations

import functools

import numpy as np
import pytest
import torch

from gneva_data.dataset import collate
from gneva_data.errors import ConfigError
from gneva_data.testing import random_sample
from gneva_model.config import HEADS, GnevaConfig
from gneva_model.evaluation.evaluate import model_name
from gneva_model.evaluation.predict import PredictSettings, predict
from gneva_model.heads import DEFAULT_HEAD, HEAD_NAMES, HEAD_SPECS, get_head, head_of, heads_help
from gneva_model.nn.distributions import spatial_loss
from gneva_model.nn.model import build_model
from gneva_model.training.train import _default_spatial_loss, goal_from_future

SPECS = {spec.name: spec for spec in HEAD_SPECS}


def _batch(seed: int = 3, n: int = 4) -> dict:
    rng = np.random.default_rng(seed)
    return collate([random_sample(rng) for _ in range(n)])


def _model(head: str) -> torch.nn.Module:
    torch.manual_seed(0)
    return build_model(GnevaConfig(hidden_size=16, num_heads=2, head=head))


def test_the_config_names_the_registry_heads() -> None:
    assert HEADS == HEAD_NAMES == tuple(SPECS) and DEFAULT_HEAD == GnevaConfig().head
    assert heads_help() == (
        "gneva (variational mixture) or regression (the point-estimate comparator)"
    )
    with pytest.raises(ConfigError, match="unknown goal head 'nope'"):
        get_head("nope")
    with pytest.raises(ConfigError, match="head must be one of"):
        GnevaConfig(head="nope").validate()


@pytest.mark.parametrize("head", HEAD_NAMES)
def test_each_head_builds_trains_and_predicts_as_its_spec_says(head: str) -> None:
    spec = get_head(head)
    model = _model(head)
    assert type(model) is spec.model_class() and model.head_name == head
    assert head_of(model) is spec and model_name(model) == head
    batch = _batch()
    goal, has = goal_from_future(batch)
    loss, logs = _default_spatial_loss(model)(
        goal, model(batch), getattr(model, "prior", None), has
    )
    assert torch.isfinite(loss) and logs["loss"] == pytest.approx(float(loss.detach()))
    pred = predict(model, batch, PredictSettings(k=3))
    assert pred.goals.shape == (4, 3, 2) and pred.trajectories.shape[:2] == (4, 3)
    assert (pred.mixture is not None) == spec.has_density
    assert (pred.goal_nll is not None) == spec.has_density


def test_the_gneva_loss_reads_the_density_options() -> None:
    spec = get_head("gneva")
    paper = GnevaConfig(kl_weight=1.0, assignment="elbo")
    assert spec.loss_for(paper) is spatial_loss  # the paper's options: the function itself
    assert spec.loss_for(GnevaConfig()).keywords == {"kl_weight": 0.1, "assignment": "elbo"}
    bound = spec.loss_for(GnevaConfig(kl_weight=0.5, assignment="nearest"))
    assert isinstance(bound, functools.partial) and bound.func is spatial_loss
    assert bound.keywords == {"kl_weight": 0.5, "assignment": "nearest"}


def test_a_model_without_a_head_name_is_the_default_head() -> None:
    assert head_of(object()).name == DEFAULT_HEAD
