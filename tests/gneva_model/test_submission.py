"""Tests of the INTERACTION submission writer."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import polars as pl
import pytest
import torch

from gneva_data.errors import GnevaError
from gneva_data.sample import FrameTransform
from gneva_data.types import AgentType
from gneva_model.export.submission import SampleKey, submission_header, write_submission

T = 30


@dataclass
class FakePrediction:
    trajectories: torch.Tensor  # (B, K, T, 2)
    goal_confidence: torch.Tensor  # (B, K)


def make_batch(rng: np.random.Generator, locations: list[str], k: int, start_case: int = 1):
    b = len(locations)
    batch = {
        "sample_id": [
            f"interaction/test/{loc}/{start_case + i}/{i + 7}" for i, loc in enumerate(locations)
        ],
        "location": list(locations),
        "origin_xy": torch.tensor(rng.normal(size=(b, 2)) * 1000 + 1000, dtype=torch.float64),
        "heading_rad": torch.tensor(rng.uniform(-np.pi, np.pi, size=b), dtype=torch.float64),
        "agent_type": torch.tensor(
            [
                [AgentType.VEHICLE.code if i % 2 == 0 else AgentType.PEDESTRIAN.code, 0]
                for i in range(b)
            ]
        ),
    }
    traj = torch.tensor(np.cumsum(rng.normal(size=(b, k, T, 2)), axis=2), dtype=torch.float32)
    conf = torch.softmax(torch.tensor(rng.normal(size=(b, k)), dtype=torch.float32), dim=1)
    return batch, FakePrediction(traj, conf)


def test_header_matches_the_official_example(interaction_root: Path) -> None:
    example = interaction_root / "submission_example" / "DR_CHN_Merging_ZS0_sub.csv"
    header = example.read_text().splitlines()[0].split(",")
    k = (len(header) - 6) // 2
    assert submission_header(k) == header


def test_write_rows_frames_and_world_round_trip(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    k = 6
    locs = ["DR_USA_Intersection_EP0", "DR_DEU_Roundabout_OF", "DR_USA_Intersection_EP0"]
    pairs = [make_batch(rng, locs, k, 1), make_batch(rng, locs[:2], k, 10)]
    paths = write_submission(pairs, tmp_path)
    assert [p.name for p in paths] == [
        "DR_DEU_Roundabout_OF_sub.csv",
        "DR_USA_Intersection_EP0_sub.csv",
    ]
    header = paths[0].read_text().splitlines()[0].split(",")
    assert header == submission_header(k)
    assert header[-2:] == ["x6", "y6"]

    targets_per_loc = {"DR_USA_Intersection_EP0": 3, "DR_DEU_Roundabout_OF": 2}
    for path in paths:
        df = pl.read_csv(path, schema_overrides={"case_id": pl.Utf8, "track_id": pl.Utf8})
        loc = path.name.removesuffix("_sub.csv")
        assert df.height == targets_per_loc[loc] * T
        assert df["frame_id"].to_list()[:T] == list(range(11, 41))
        assert (df["timestamp_ms"] == df["frame_id"] * 100).all()
        assert (df["track_to_predict"] == 1).all()
        assert set(df["agent_type"]) <= {"car", "pedestrian/bicycle"}

    # world → target frame gives back the most confident mode of every target
    df = pl.read_csv(paths[1], schema_overrides={"case_id": pl.Utf8, "track_id": pl.Utf8})
    for batch, pred in pairs:
        for i, sid in enumerate(batch["sample_id"]):
            key = SampleKey.parse(sid)
            if key.location != "DR_USA_Intersection_EP0":
                continue
            rows = df.filter(
                (pl.col("case_id") == f"{float(key.case_id):.1f}")
                & (pl.col("track_id") == key.track_id)
            )
            assert rows.height == T
            tf = FrameTransform(batch["origin_xy"][i].numpy(), float(batch["heading_rad"][i]))
            conf = pred.goal_confidence[i].numpy()
            order = np.argsort(-conf)
            for mode_col, mode in ((1, order[0]), (k, order[-1])):
                world = rows.select(f"x{mode_col}", f"y{mode_col}").to_numpy()
                back = tf.points_to_target(world)
                np.testing.assert_allclose(back, pred.trajectories[i, mode].numpy(), atol=1e-4)
            expected_type = "car" if i % 2 == 0 else "pedestrian/bicycle"
            assert rows["agent_type"][0] == expected_type


def test_case_id_is_written_as_in_the_raw_files(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    (path,) = write_submission([make_batch(rng, ["DR_X"], 4, start_case=3)], tmp_path)
    first = path.read_text().splitlines()[1].split(",")
    assert first[:3] == ["3.0", "7", "11"]


@pytest.mark.parametrize(
    "sample_id",
    [pytest.param("interaction/test/DR_X/1", id="too-short"), pytest.param("x", id="no-slashes")],
)
def test_malformed_sample_ids_are_gneva_errors(sample_id: str) -> None:
    with pytest.raises(GnevaError, match="does not have the form"):
        SampleKey.parse(sample_id)


def test_empty_predictions_raise(tmp_path: Path) -> None:
    with pytest.raises(GnevaError, match="no predictions"):
        write_submission([], tmp_path)


@pytest.fixture(scope="module")
def val_cache(interaction_root: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    from gneva_data.cache.prep import prep

    out = tmp_path_factory.mktemp("cache")
    prep("interaction", interaction_root, out, splits=("val",), workers=1, progress=False)
    return out


def test_ground_truth_submission_reproduces_the_raw_val_rows(
    val_cache: Path, interaction_root: Path, tmp_path: Path
) -> None:
    """Predicting the ground truth must give back the raw CSV x/y of frames 11..40 (world)."""
    from gneva_data.dataset import GnevaDataset
    from gneva_model.export.submission import iter_predictions

    def truth(batch: dict) -> FakePrediction:
        gt = batch["target_future_xy"]
        return FakePrediction(gt[:, None].repeat(1, 2, 1, 1), torch.full((gt.shape[0], 2), 0.5))

    ds = GnevaDataset(val_cache, "val")
    paths = write_submission(iter_predictions(truth, ds, batch_size=50), tmp_path)
    ids = pl.Utf8
    for path in paths:
        loc = path.name.removesuffix("_sub.csv")
        sub = pl.read_csv(path, schema_overrides={"case_id": ids, "track_id": ids})
        raw = pl.read_csv(
            interaction_root / "val" / f"{loc}_val.csv",
            schema_overrides={"case_id": ids, "track_id": ids},
        )
        joined = sub.join(raw, on=["case_id", "track_id", "frame_id"], how="left")
        assert joined["x"].null_count() == 0  # every written row exists in the raw file
        assert (joined["timestamp_ms"] == joined["timestamp_ms_right"]).all()
        assert (joined["agent_type"] == joined["agent_type_right"]).all()
        for col in ("x1", "x2"):
            np.testing.assert_allclose(joined[col].to_numpy(), joined["x"].to_numpy(), atol=2e-3)
        np.testing.assert_allclose(joined["y1"].to_numpy(), joined["y"].to_numpy(), atol=2e-3)
    assert sum(pl.read_csv(p).height for p in paths) == len(ds) * T


def test_test_split_samples_without_future_get_30_frames(tmp_path: Path) -> None:
    """Test-split samples (no future in the batch) with the CV-K baseline fixed to T = 30."""
    from gneva_data.dataset import collate
    from gneva_data.testing import random_sample
    from gneva_model.evaluation.evaluate import CV_K, baseline_predictors

    rng = np.random.default_rng(5)
    samples = [
        random_sample(rng, future_steps=None, sample_id=f"interaction/test/DR_T/{i}/{i + 1}")
        for i in range(1, 4)
    ]
    batch = collate(samples)
    assert not bool(batch["has_future"].any())
    pred = baseline_predictors(6, future_steps=T)[CV_K](batch)
    (path,) = write_submission([(batch, pred)], tmp_path)
    df = pl.read_csv(path)
    assert df.height == len(samples) * T
    assert df["frame_id"].max() == 40 and df["frame_id"].min() == 11
    # CV-K mode order is by confidence (uniform → stable): mode 1 starts near the target origin
    tf = FrameTransform(samples[0].origin_xy, samples[0].heading_rad)
    first = tf.points_to_target(df.select("x1", "y1").to_numpy()[:1])
    speed = float(np.linalg.norm(samples[0].agent_vel[0, -1]))
    assert float(np.linalg.norm(first)) <= speed * 0.1 * 1.5 + 1e-6
