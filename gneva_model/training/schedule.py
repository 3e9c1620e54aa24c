"""Learning-rate schedule: linear warm-up to the peak, then cosine decay to ``min_lr``.

Steps are 0-based optimiser steps within one training stage. With W warm-up steps and N
steps in total::

    lr(s) = lr_peak · (s + 1) / W                                    s < W
    lr(s) = min_lr + ½ (lr_peak − min_lr) (1 + cos(π · (s − W) / (N − 1 − W)))   s ≥ W

so the peak is reached at step W − 1 (or step 0 without warm-up) and ``min_lr`` at the last
step N − 1. The paper warms up over 1000 steps; for short runs (tests, small caches) the
warm-up is capped at 10 % of the stage's steps (:func:`effective_warmup_steps`) so that a
run of a few hundred steps still spends most of its time at a useful learning rate.
"""

from __future__ import annotations

import math

import torch
from torch.optim.lr_scheduler import LambdaLR

#: Largest fraction of a stage's steps spent warming up.
MAX_WARMUP_FRACTION = 0.1


def effective_warmup_steps(warmup_steps: int, total_steps: int) -> int:
    """``min(warmup_steps, ceil(10 % of total_steps))`` (0 stays 0)."""
    if warmup_steps <= 0 or total_steps <= 0:
        return 0
    return min(warmup_steps, max(1, math.ceil(MAX_WARMUP_FRACTION * total_steps)))


def lr_at(step: int, *, lr: float, min_lr: float, warmup_steps: int, total_steps: int) -> float:
    """Learning rate of 0-based step ``step`` (``warmup_steps`` already effective)."""
    w = warmup_steps
    if step < w:
        return lr * (step + 1) / w
    span = total_steps - 1 - w
    progress = 1.0 if span <= 0 else min(1.0, max(0.0, (step - w) / span))
    return min_lr + 0.5 * (lr - min_lr) * (1.0 + math.cos(math.pi * progress))


def build_scheduler(
    optimizer: torch.optim.Optimizer,
    *,
    lr: float,
    min_lr: float,
    warmup_steps: int,
    total_steps: int,
    horizon: Horizon | None = None,
) -> LambdaLR:
    """A :class:`LambdaLR` following :func:`lr_at` (optimizer lr must be set to ``lr``).

    ``warmup_steps`` is the configured value; it is capped by :func:`effective_warmup_steps`.
    ``horizon`` (optional) holds the stage length the cosine decays over; moving its ``total``
    moves the decay and the warm-up cap (budget runs).
    """
    horizon = Horizon(total_steps) if horizon is None else horizon

    def factor(step: int) -> float:
        # the warm-up cap follows the horizon: a budget run re-fitted to fewer steps than its
        # first warm-up still reaches min_lr at its last step
        w = effective_warmup_steps(warmup_steps, horizon.total)
        return lr_at(step, lr=lr, min_lr=min_lr, warmup_steps=w, total_steps=horizon.total) / lr

    return LambdaLR(optimizer, factor)


class Horizon:
    """The stage length (optimiser steps) a scheduler decays over.

    Budget runs move it (``gneva train --max-minutes`` re-fits the remaining steps to the time
    left), epoch runs never do.
    """

    def __init__(self, total: int) -> None:
        self.total = int(total)
