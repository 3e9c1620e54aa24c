"""Tests of the warm-up + cosine learning-rate schedule."""

from __future__ import annotations

import itertools
import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from gneva_model.training.schedule import build_scheduler, effective_warmup_steps, lr_at

LR, MIN_LR = 1e-3, 3e-7


@pytest.mark.parametrize(
    ("warmup", "total", "expected"),
    [
        pytest.param(1000, 100_000, 1000, id="paper-long-run"),
        pytest.param(1000, 500, 50, id="capped-at-10pct"),
        pytest.param(1000, 5, 1, id="tiny-run"),
        pytest.param(0, 500, 0, id="no-warmup"),
        pytest.param(10, 0, 0, id="no-steps"),
    ],
)
def test_effective_warmup(warmup: int, total: int, expected: int) -> None:
    assert effective_warmup_steps(warmup, total) == expected


def test_paper_schedule_values() -> None:
    w, n = 1000, 11_001
    kw = {"lr": LR, "min_lr": MIN_LR, "warmup_steps": w, "total_steps": n}
    assert lr_at(0, **kw) == pytest.approx(LR / w)
    assert lr_at(499, **kw) == pytest.approx(LR / 2)
    assert lr_at(w - 1, **kw) == pytest.approx(LR)
    assert lr_at(w, **kw) == pytest.approx(LR)  # cosine starts at the peak
    mid = w + (n - 1 - w) // 2
    assert lr_at(mid, **kw) == pytest.approx((LR + MIN_LR) / 2)
    quarter = w + (n - 1 - w) // 4
    assert lr_at(quarter, **kw) == pytest.approx(
        MIN_LR + (LR - MIN_LR) * (1 + math.cos(math.pi / 4)) / 2
    )
    assert lr_at(n - 1, **kw) == pytest.approx(MIN_LR)


@settings(max_examples=40, deadline=None)
@given(warmup=st.integers(0, 50), total=st.integers(2, 400))
def test_schedule_shape(warmup: int, total: int) -> None:
    w = effective_warmup_steps(warmup, total)
    lrs = [lr_at(s, lr=LR, min_lr=MIN_LR, warmup_steps=w, total_steps=total) for s in range(total)]
    assert all(MIN_LR - 1e-15 <= x <= LR + 1e-15 for x in lrs)
    assert all(a <= b for a, b in itertools.pairwise(lrs[:w]))  # warm-up rises
    assert all(a >= b - 1e-15 for a, b in itertools.pairwise(lrs[w:]))  # cosine falls
    assert max(lrs) == pytest.approx(LR)
    assert lrs[-1] == pytest.approx(MIN_LR if total > w else LR)


def test_scheduler_drives_optimizer_lr() -> None:
    p = torch.nn.Parameter(torch.zeros(1))
    opt = torch.optim.AdamW([p], lr=LR)
    total = 200
    sched = build_scheduler(opt, lr=LR, min_lr=MIN_LR, warmup_steps=1000, total_steps=total)
    w = effective_warmup_steps(1000, total)
    seen = []
    for _ in range(total):
        seen.append(opt.param_groups[0]["lr"])
        opt.step()
        sched.step()
    expected = [
        lr_at(s, lr=LR, min_lr=MIN_LR, warmup_steps=w, total_steps=total) for s in range(total)
    ]
    assert seen == pytest.approx(expected, rel=1e-9, abs=1e-15)
    # state round trip: a fresh scheduler loaded from the state continues identically
    opt2 = torch.optim.AdamW([p], lr=LR)
    sched2 = build_scheduler(opt2, lr=LR, min_lr=MIN_LR, warmup_steps=1000, total_steps=total)
    sched2.load_state_dict(sched.state_dict())
    assert sched2.get_last_lr() == sched.get_last_lr()
