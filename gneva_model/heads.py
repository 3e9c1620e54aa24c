"""The goal-head registry: one :class:`HeadSpec` per ``GnevaConfig.head``.

Everything that tells the heads apart reads this table: the config's validation
(``config.HEADS``), :func:`gneva_model.nn.model.build_model`, the stage-1 loss of training,
inference (:func:`gneva_model.evaluation.predict.predict`), the table names of ``gneva eval``, which
columns a protocol scores and the CLI's ``--head`` / ``--heads`` choices. Adding a head is a
new entry here plus the code it names (docs/extending.md "A new goal head").

The module imports nothing of gneva_model, not even for annotations: it is the lowest layer
(``config.py`` imports it) and the model class, loss builder and predict function are
``module:attribute`` targets, imported on first use, as the adapter registry
``gneva_data.sources.ADAPTERS`` does. The layers that use them give them their types:
:data:`gneva_model.nn.model.SpatialLossFn` and :data:`gneva_model.evaluation.predict.PredictFn`.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass

from gneva_data.errors import ConfigError


def _load(target: str) -> object:
    module, _, attr = target.partition(":")
    loaded: object = getattr(importlib.import_module(module), attr)
    return loaded


@dataclass(frozen=True)
class HeadSpec:
    """One goal head in the registry.

    Attributes:
        name: ``GnevaConfig.head`` value, ``head_name`` of the model class and the model's
            table name in ``gneva eval`` / protocol results.
        summary: Few words for the CLI's ``--head`` help, e.g. ``variational mixture``.
        model: ``module:Class`` of the model (a ``GoalEncoder`` taking a ``GnevaConfig``).
        loss: ``module:function`` mapping a ``GnevaConfig`` to the stage-1 loss
            (:data:`gneva_model.nn.model.SpatialLossFn`); the builder reads the config's loss
            options.
        predict: ``module:function`` of the head's inference
            (:data:`gneva_model.evaluation.predict.PredictFn`).
        has_density: The head reports a goal density (``Prediction.mixture``, goalNLL, the
            density metrics, density calibration and tuning); without one only goals,
            confidences and trajectories are reported.
    """

    name: str
    summary: str
    model: str
    loss: str
    predict: str
    has_density: bool

    def model_class(self) -> type:
        """The model class (``gneva_model.nn.model.build_model`` checks what it builds)."""
        cls = _load(self.model)
        if not isinstance(cls, type):
            raise ConfigError(f"head {self.name!r}: model {self.model!r} is not a class")
        return cls

    def loss_for(self, config: object) -> Callable[..., object]:
        """The stage-1 loss of a model built from ``config`` (a ``GnevaConfig``).

        Typed by its user: ``gneva_model.nn.model.head_loss``.
        """
        build = _load(self.loss)
        if not callable(build):
            raise ConfigError(f"head {self.name!r}: loss {self.loss!r} is not callable")
        loss = build(config)
        if not callable(loss):
            raise ConfigError(f"head {self.name!r}: loss {self.loss!r} built no function")
        return loss

    def predictor(self) -> Callable[..., object]:
        """The head's inference function (typed by its user, ``evaluation.predict.predict``)."""
        fn = _load(self.predict)
        if not callable(fn):
            raise ConfigError(f"head {self.name!r}: predict {self.predict!r} is not callable")
        return fn


#: The head registry, the default first (docs/extending.md "A new goal head").
HEAD_SPECS: tuple[HeadSpec, ...] = (
    HeadSpec(
        name="gneva",
        summary="variational mixture",
        model="gneva_model.nn.model:GNeVA",
        loss="gneva_model.nn.model:gneva_objective",
        predict="gneva_model.evaluation.predict:predict_mixture",
        has_density=True,
    ),
    HeadSpec(
        name="regression",
        summary="the point-estimate comparator",
        model="gneva_model.nn.model:GoalRegressor",
        loss="gneva_model.nn.model:regression_objective",
        predict="gneva_model.evaluation.predict:predict_regression",
        has_density=False,
    ),
)
#: The names a model config can give as ``head``, the default first.
HEAD_NAMES: tuple[str, ...] = tuple(spec.name for spec in HEAD_SPECS)
DEFAULT_HEAD = HEAD_NAMES[0]
_BY_NAME = {spec.name: spec for spec in HEAD_SPECS}


def get_head(name: str) -> HeadSpec:
    """The spec of head ``name``.

    Raises:
        ConfigError: No such head.
    """
    try:
        return _BY_NAME[name]
    except KeyError:
        raise ConfigError(f"unknown goal head {name!r}: one of {HEAD_NAMES}") from None


def head_of(model: object) -> HeadSpec:
    """The spec of a model's head (its ``head_name``; the default head for a model without one)."""
    return get_head(str(getattr(model, "head_name", "") or DEFAULT_HEAD))


def heads_help() -> str:
    """``gneva (variational mixture) or regression (the point-estimate comparator)``."""
    parts = [f"{s.name} ({s.summary})" for s in HEAD_SPECS]
    return ", ".join(parts[:-1]) + " or " + parts[-1] if len(parts) > 1 else parts[0]
