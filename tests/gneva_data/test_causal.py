"""Nothing a model sees depends on the future (docs/datasets/causal_features.md).

Real files of both datasets are read twice: as published (INTERACTION with ``psi_rad``
dropped, so headings come from motion) and with every row after the last history step
perturbed. Every history / map / frame field of every sample must be bit-identical while the
future changes. A history-only (test-split) copy of a file must give the same history features
as the full file.
"""

from __future__ import annotations

from dataclasses import fields
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from gneva_data.sample import Sample
from gneva_data.scenario import Scenario, build_samples, complete_kinematics
from gneva_data.sources.argoverse1 import Argoverse1Adapter
from gneva_data.sources.base import Rejected
from gneva_data.sources.interaction import InteractionAdapter
from gneva_data.types import ScenarioLabel

#: Every field computed from steps <= H: these must not change when the future changes (the
#: agent and map arrays of a Sample, and the target frame; map_radius_m is an option).
HISTORY_FIELDS = (
    *(
        f.name
        for f in fields(Sample)
        if f.name.startswith(("agent_", "map_")) and f.name != "map_radius_m"
    ),
    "origin_xy",
    "heading_rad",
)
RADIUS_M = 30.0
IA_LOCATION = "DR_USA_Intersection_EP0"


def _key(s: Sample) -> tuple[str, str]:
    return s.scenario_id, str(s.agent_track_id[0])


def _samples_of(adapter: Argoverse1Adapter | InteractionAdapter, split: str) -> dict:
    out: dict[tuple[str, str], Sample] = {}
    for item in adapter.discover((split,)):
        for sc in adapter.read(item):
            assert not isinstance(sc, Rejected), sc.reason
            index = adapter.map_index(sc.location)
            for s in build_samples(sc, index, RADIUS_M):
                s.validate()
                out[_key(s)] = s
    return out


def _assert_history_identical(a: dict, b: dict) -> None:
    assert a.keys() == b.keys() and len(a) > 0
    for k in a:
        for name in HISTORY_FIELDS:
            x, y = np.asarray(getattr(a[k], name)), np.asarray(getattr(b[k], name))
            assert x.dtype == y.dtype and x.shape == y.shape, (k, name)
            assert x.tobytes() == y.tobytes(), f"{k}: {name} depends on the future"


def _assert_only_the_future_changed(orig: dict, pert: dict) -> None:
    """History features bit-identical while the future did change (the test can fail: the
    perturbation is visible)."""
    _assert_history_identical(orig, pert)
    changed = [not np.array_equal(orig[k].target_future_xy, pert[k].target_future_xy) for k in orig]
    assert all(changed)


def _perturb_future(
    df: pl.DataFrame,
    columns: tuple[str, ...],
    future: np.ndarray,
    rng: np.random.Generator,
    sd: float,
) -> pl.DataFrame:
    """``df`` with N(0, ``sd``) noise added to ``columns`` in the ``future`` rows (as text)."""
    for col in columns:
        v = df[col].cast(pl.Float64).to_numpy()
        v = np.where(future, v + rng.normal(0.0, sd, v.size), v)
        df = df.with_columns(pl.Series(col, [repr(float(x)) for x in v]))
    return df


# ---------------------------------------------------------------- Argoverse 1
def _argoverse_copy(src: Path, dst_root: Path, perturb: bool, history_only: bool) -> None:
    folder = dst_root / ("test_obs" if history_only else "train") / "data"
    folder.mkdir(parents=True)
    map_link = dst_root / "map_files"
    if not map_link.exists():
        map_link.symlink_to(src.parent.parent / "map_files")
    rng = np.random.default_rng(0)
    for csv in sorted(src.glob("*.csv")):
        df = pl.read_csv(csv, infer_schema_length=0)
        ts = df["TIMESTAMP"].cast(pl.Float64).to_numpy()
        rank = np.searchsorted(np.unique(ts), ts)
        future = rank >= Argoverse1Adapter.history_steps
        if history_only:
            df = df.filter(pl.Series(~future))
        elif perturb:
            df = _perturb_future(df, ("X", "Y"), future, rng, 3.0)
        df.write_csv(folder / csv.name)


@pytest.fixture(scope="module")
def argoverse_variants(argoverse1_root: Path, tmp_path_factory: pytest.TempPathFactory) -> dict:
    src = argoverse1_root / "forecasting_sample" / "data"
    out = {}
    for name, perturb, history_only in (
        ("orig", False, False),
        ("perturbed", True, False),
        ("history_only", False, True),
    ):
        root = tmp_path_factory.mktemp(f"av1_{name}")
        _argoverse_copy(src, root, perturb, history_only)
        split = "test" if history_only else "train"
        out[name] = _samples_of(Argoverse1Adapter(root), split)
    return out


def test_argoverse_history_ignores_future_rows(argoverse_variants: dict) -> None:
    _assert_only_the_future_changed(argoverse_variants["orig"], argoverse_variants["perturbed"])


def test_argoverse_test_split_file_gives_train_history(argoverse_variants: dict) -> None:
    train, test = argoverse_variants["orig"], argoverse_variants["history_only"]
    _assert_history_identical(train, test)
    assert all(s.target_future_xy is None for s in test.values())


# ---------------------------------------------------------------- INTERACTION
def _interaction_copy(
    src_root: Path, dst_root: Path, perturb: bool, history_only: bool, targets: dict | None
) -> None:
    """Copy of the EP0 val case file, ``psi_rad`` emptied; optionally future rows perturbed or
    cut (a test-layout file with ``track_to_predict`` set for ``targets``)."""
    split_dir = dst_root / ("test_single-agent" if history_only else "val")
    split_dir.mkdir(parents=True)
    (dst_root / "maps").symlink_to(src_root / "maps")
    df = pl.read_csv(src_root / "val" / f"{IA_LOCATION}_val.csv", infer_schema_length=0)
    df = df.with_columns(pl.lit("").alias("psi_rad"))
    frame = df["frame_id"].cast(pl.Int64).to_numpy()
    future = frame > InteractionAdapter.history_steps  # case frames are 1..40, H = 10
    rng = np.random.default_rng(1)
    if history_only:
        assert targets is not None
        case = df["case_id"].cast(pl.Float64).cast(pl.Int64).cast(pl.Utf8).to_list()
        tid = df["track_id"].to_list()
        flag = ["1" if (c, t) in targets else "0" for c, t in zip(case, tid)]
        df = df.with_columns(pl.Series("track_to_predict", flag)).filter(pl.Series(~future))
        name = f"{IA_LOCATION}_obs.csv"
    else:
        if perturb:
            df = _perturb_future(df, ("x", "y", "vx", "vy"), future, rng, 2.0)
        name = f"{IA_LOCATION}_val.csv"
    df.write_csv(split_dir / name)


@pytest.fixture(scope="module")
def interaction_variants(interaction_root: Path, tmp_path_factory: pytest.TempPathFactory) -> dict:
    out = {}
    for name, perturb in (("orig", False), ("perturbed", True)):
        root = tmp_path_factory.mktemp(f"ia_{name}")
        _interaction_copy(interaction_root, root, perturb, False, None)
        out[name] = _samples_of(InteractionAdapter(root), "val")
    root = tmp_path_factory.mktemp("ia_history_only")
    _interaction_copy(interaction_root, root, False, True, set(out["orig"]))
    out["history_only"] = _samples_of(InteractionAdapter(root), "test")
    return out


def test_interaction_history_ignores_future_rows(interaction_variants: dict) -> None:
    orig, pert = interaction_variants["orig"], interaction_variants["perturbed"]
    # psi was dropped: headings come from motion, where a future leak would show
    assert all(np.isfinite(s.heading_rad) for s in orig.values())
    _assert_only_the_future_changed(orig, pert)


def test_interaction_test_split_file_gives_val_history(interaction_variants: dict) -> None:
    val, test = interaction_variants["orig"], interaction_variants["history_only"]
    _assert_history_identical(val, test)


# ---------------------------------------------------------------- unit cases
def _one_agent(xy: np.ndarray, h: int) -> Scenario:
    s = xy.shape[0]
    return Scenario(
        dataset="synthetic",
        split="train",
        location="L",
        scenario_id="1",
        scenario_label=ScenarioLabel.URBAN,
        track_ids=np.array(["a"]),
        agent_type=np.zeros(1, np.uint8),
        xy=xy[None].astype(np.float64),
        vel=np.full((1, s, 2), np.nan),
        heading=np.full((1, s), np.nan),
        valid=np.ones((1, s), bool),
        size=np.full((1, 2), np.nan, np.float32),
        timestamps_s=np.arange(s) * 0.1,
        history_steps=h,
        target_rows=np.array([0]),
    )


@pytest.mark.parametrize(
    ("name", "future_velocity", "expected_heading"),
    [
        ("stands_then_drives_north", (0.0, 5.0), 0.0),
        ("stands_then_drives_west", (-5.0, 0.0), 0.0),
    ],
)
def test_standing_target_heading_comes_from_history(
    name: str, future_velocity: tuple[float, float], expected_heading: float
) -> None:
    """A target that stands still through its history keeps the documented fallback heading,
    whatever it does later (before the fix its heading was back-filled from the future)."""
    h, s = 10, 40
    xy = np.zeros((s, 2))
    t = np.arange(s - h + 1) * 0.1
    xy[h - 1 :] = np.asarray(future_velocity)[None] * t[:, None]
    sc = _one_agent(xy, h)
    complete_kinematics(sc)
    assert sc.heading[0, h - 1] == expected_heading, name
    assert (sc.vel[0, :h] == 0).all()
    # the future's own fields may use the future: its heading follows the motion
    assert np.isclose(sc.heading[0, -1], np.arctan2(future_velocity[1], future_velocity[0]))


def test_agent_first_seen_at_last_history_step_has_zero_velocity() -> None:
    """One valid history step: no forward difference into the future."""
    h, s = 10, 20
    xy = np.cumsum(np.full((s, 2), 0.7), axis=0)
    sc = _one_agent(xy, h)
    sc.valid[0, : h - 1] = False
    complete_kinematics(sc)
    assert (sc.vel[0, h - 1] == 0).all()
    assert np.allclose(sc.vel[0, h:], 7.0)
