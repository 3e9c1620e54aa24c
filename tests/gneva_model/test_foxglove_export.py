"""``gneva export foxglove``: the real Argoverse 2 samples with a tiny trained run, read back
with ``mcap`` and decoded with the schemas in the file; the geometry equals what ``gneva viz``
draws for a sample (same points, same frame)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from gneva_data.dataset import GnevaDataset
from gneva_data.errors import ConfigError
from gneva_data.sample import FrameTransform
from gneva_data.types import MapElementType
from gneva_model.config import (
    DEFAULT_NMS_IOU,
    DEFAULT_NMS_RADIUS_M,
    GnevaConfig,
    GoalSampling,
    TrainConfig,
)
from gneva_model.evaluation.evaluate import gneva_predictor
from gneva_model.export.foxglove_export import (
    TOPIC_DENSITY,
    TOPIC_SCENE,
    TOPIC_TF,
    ExportOptions,
    decode_foxglove_mcap,
    export_foxglove,
    validate_foxglove_mcap,
)
from gneva_model.training.checkpoint import load_run
from gneva_model.training.train import TrainOptions, train
from tests.helpers import prep_real

pytest.importorskip("foxglove", reason="the optional foxglove-sdk package (gneva[foxglove])")
pytest.importorskip("google.protobuf", reason="protobuf (installed with foxglove-sdk)")

# Argoverse 2: T = 60 future steps (the model's default is 30)
TINY = GnevaConfig(
    hidden_size=16, num_heads=2, subgraph_layers=2, context_layers=1, future_steps=60
)


@pytest.fixture(scope="module")
def av2_cache(tmp_path_factory: pytest.TempPathFactory, argoverse2_root: Path) -> Path:
    return prep_real(tmp_path_factory, "fg", "argoverse2", argoverse2_root, map_radius_m=30.0)


@pytest.fixture(scope="module")
def tiny_run(av2_cache: Path) -> Path:
    tc = TrainConfig(epochs=2, trajectory_epochs=1, batch_size=2, warmup_steps=1)
    return train(
        av2_cache,
        av2_cache.parent / "run",
        TrainOptions(model_config=TINY, train_config=tc, progress=False),
        split="train",
    )


def _by_time(path: Path) -> dict[int, dict[str, object]]:
    out: dict[int, dict[str, object]] = {}
    for _name, topic, t, msg in decode_foxglove_mcap(path):
        out.setdefault(t, {})[topic] = msg
    return out


def _to_target(msg_tf: object, xy: np.ndarray) -> np.ndarray:
    """World points → the target frame given by a decoded foxglove FrameTransform."""
    q = msg_tf.rotation  # type: ignore[attr-defined]
    yaw = 2 * math.atan2(q.z, q.w)
    origin = np.array([msg_tf.translation.x, msg_tf.translation.y])  # type: ignore[attr-defined]
    return FrameTransform(origin, yaw).points_to_target(xy)


def _points(line: object) -> np.ndarray:
    return np.array([(p.x, p.y) for p in line.points])  # type: ignore[attr-defined]


def test_scenes_only_export_validates(tmp_path: Path, av2_cache: Path) -> None:
    report = export_foxglove(av2_cache, tmp_path / "s.mcap")
    assert report.samples == 4 and not report.with_predictions
    assert report.messages_by_topic == {TOPIC_TF: 4, TOPIC_SCENE: 4}
    check = validate_foxglove_mcap(report.path)
    assert check.ok, check.problems
    assert check.messages_by_schema == {"foxglove.FrameTransform": 4, "foxglove.SceneUpdate": 4}
    assert check.log_time_ns == [1_000_000_000 * (i + 1) for i in range(4)]  # 1 s per sample
    scenes = [m[TOPIC_SCENE] for m in _by_time(report.path).values()]
    for scene in scenes:
        ids = {e.id for e in scene.entities}  # type: ignore[attr-defined]
        assert "map" in ids and any(i.startswith("target/") for i in ids)
        assert len(scene.deletions) == 1  # type: ignore[attr-defined]
    # the history-only AV2 test sample has no ground truth entity, the others have one
    has_gt = sorted("ground_truth" in {e.id for e in s.entities} for s in scenes)  # type: ignore[attr-defined]
    assert has_gt == [False, True, True, True]


def test_export_with_run_matches_viz_geometry(
    tmp_path: Path, av2_cache: Path, tiny_run: Path
) -> None:
    from matplotlib.figure import Figure

    from gneva_data.dataset import collate
    from gneva_model.export.viz import PlotStyle, _density_grid, plot_sample

    report = export_foxglove(
        av2_cache, tmp_path / "p.mcap", ExportOptions(run=tiny_run, grid_size=40)
    )
    assert report.with_predictions
    assert report.messages_by_topic == {TOPIC_TF: 4, TOPIC_SCENE: 4, TOPIC_DENSITY: 4}
    check = validate_foxglove_mcap(report.path)
    assert check.ok, check.problems
    assert check.messages_by_schema == {
        "foxglove.FrameTransform": 4,
        "foxglove.SceneUpdate": 4,
        "foxglove.Grid": 4,
    }
    # one sample, as gneva viz draws it (render_sample: collate([sample]) → predictor)
    ds = GnevaDataset(av2_cache)
    i = next(j for j in range(len(ds)) if ds.sample_id(j).startswith("argoverse2/val/"))
    sample = ds[i]
    model, _ = load_run(tiny_run)
    batch = collate([sample])
    # the export's default NMS is the model's inference default (gneva eval's)
    pred = gneva_predictor(model, GoalSampling(6, DEFAULT_NMS_RADIUS_M, DEFAULT_NMS_IOU))(batch)
    msgs = _by_time(report.path)[1_000_000_000 * (i + 1)]
    tf, scene, grid = msgs[TOPIC_TF], msgs[TOPIC_SCENE], msgs[TOPIC_DENSITY]
    entities = {e.id: e for e in scene.entities}  # type: ignore[attr-defined]
    assert entities["map"].metadata[0].value == sample.sample_id

    # map: the points of the line lists (world) are the points viz draws (target frame)
    got = np.concatenate([_to_target(tf, _points(line)) for line in entities["map"].lines])
    valid = batch["map_point_valid"][0].numpy().astype(bool)
    drawn = batch["map_points"][0].numpy()[valid]
    assert _same_point_sets(got, drawn)
    # the target: box at the origin, heading +x in the target frame; history = viz's line
    target = next(e for k, e in entities.items() if k.startswith("target/"))
    box = target.cubes[0].pose
    assert np.allclose(_to_target(tf, np.array([[box.position.x, box.position.y]])), 0, atol=1e-6)
    hist = _to_target(tf, _points(target.lines[0]))
    viz_hist = batch["agent_xy"][0, 0].numpy()[batch["agent_valid"][0, 0].numpy().astype(bool)]
    assert np.allclose(hist, viz_hist, atol=1e-4)
    n_agents = int(batch["agent_mask"][0].sum())
    assert sum(k.startswith(("agent/", "target/")) for k in entities) == n_agents
    # ground truth, goals and paths
    gt = _to_target(tf, _points(entities["ground_truth"].lines[0]))
    assert np.allclose(gt, sample.target_future_xy, atol=1e-4)
    pe = entities["prediction"]
    goals = _to_target(tf, np.array([(s.pose.position.x, s.pose.position.y) for s in pe.spheres]))
    keep = pred.goal_valid[0].numpy().astype(bool)
    assert np.allclose(goals, pred.goals[0].numpy()[keep], atol=1e-3)
    paths = np.stack([_to_target(tf, _points(line)) for line in pe.lines])
    assert np.allclose(paths, pred.trajectories[0].numpy()[keep], atol=1e-3)
    conf = [float(kv.value) for kv in pe.metadata if kv.key.startswith("goal_")]
    assert np.allclose(conf, pred.goal_confidence[0].numpy()[keep], atol=1e-4)
    # density: the viz view (read off its axes) and the viz density on it
    fig = Figure()
    ax = fig.subplots()
    # (the view does not depend on the map; viz's MAP_STYLE has no colours for the AV2 codes)
    no_map = {**batch, "map_mask": torch.zeros_like(batch["map_mask"])}
    plot_sample(ax, no_map, pred, 0, PlotStyle(legend=False))
    extent = (*ax.get_xlim(), *ax.get_ylim())
    dens = np.frombuffer(grid.data, "<f4").reshape(40, 40)  # type: ignore[attr-defined]
    viz = _density_grid(pred, 0, extent, 40)
    assert grid.frame_id == "target" and grid.column_count == 40  # type: ignore[attr-defined]
    cell = grid.cell_size.x  # type: ignore[attr-defined]
    assert grid.pose.position.x + cell / 2 == pytest.approx(extent[0])  # type: ignore[attr-defined]
    assert np.allclose(dens, viz, atol=1e-3) and dens.max() == pytest.approx(1.0)


def _same_point_sets(a: np.ndarray, b: np.ndarray, tol: float = 1e-3) -> bool:
    """Every point of ``a`` is within ``tol`` of a point of ``b`` and vice versa."""
    d = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=-1)
    return bool(d.min(axis=1).max() < tol and d.min(axis=0).max() < tol)


def test_map_lines_are_grouped_by_type(tmp_path: Path, av2_cache: Path) -> None:
    ds = GnevaDataset(av2_cache)
    report = export_foxglove(av2_cache, tmp_path / "m.mcap", ExportOptions(limit=1))
    (msgs,) = _by_time(report.path).values()
    entity = next(e for e in msgs[TOPIC_SCENE].entities if e.id == "map")  # type: ignore[attr-defined]
    sample = ds[0]
    types = {MapElementType.from_code(int(c)) for c in sample.map_type}
    assert len(entity.lines) == len(types)
    segments = sum(len(line.points) // 2 for line in entity.lines)
    lengths = np.diff(sample.map_offsets)
    assert segments == int(np.maximum(lengths - 1, 1).sum())


def test_validation_catches_a_bad_message(tmp_path: Path, av2_cache: Path) -> None:
    from mcap.reader import make_reader
    from mcap.writer import Writer

    good = export_foxglove(av2_cache, tmp_path / "g.mcap", ExportOptions(limit=2)).path
    bad = tmp_path / "bad.mcap"
    with good.open("rb") as src, bad.open("wb") as dst:
        reader = make_reader(src)
        w = Writer(dst)
        w.start()
        ids: dict[int, int] = {}
        for schema, channel, message in reader.iter_messages():
            if channel.id not in ids:
                sid = w.register_schema(schema.name, schema.encoding, schema.data)
                ids[channel.id] = w.register_channel(channel.topic, "protobuf", sid)
            data = message.data
            if channel.topic == TOPIC_SCENE:
                data = b"\xff\xff\xff" + data  # not a valid protobuf message
            w.add_message(ids[channel.id], message.log_time, data, message.publish_time)
        w.finish()
    check = validate_foxglove_mcap(bad)
    assert not check.ok and "decode failed" in check.problems[0]


def test_cli_export_prints_counts_and_validation(tmp_path: Path, av2_cache: Path) -> None:
    from gneva_cli.main import cli

    out = tmp_path / "c.mcap"
    res = CliRunner().invoke(
        cli, ["export", "foxglove", "--cache", str(av2_cache), "--split", "val", "--out", str(out)]
    )
    assert res.exit_code == 0, res.output
    assert "2 samples" in res.output and "foxglove.SceneUpdate: 2 messages decoded" in res.output
    assert "validation:" in res.output and out.is_file()
    with pytest.raises(ConfigError, match="limit"):
        export_foxglove(av2_cache, tmp_path / "x.mcap", ExportOptions(limit=0))


def test_render_export_sample_draws_the_decoded_scene(
    tmp_path: Path, av2_cache: Path, tiny_run: Path
) -> None:
    from gneva_model.export.foxglove_export import render_export_sample

    mcap = export_foxglove(
        av2_cache, tmp_path / "r.mcap", ExportOptions(run=tiny_run, grid_size=16)
    ).path
    png = render_export_sample(mcap, 1, tmp_path / "r.png")
    assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b"\x89PNG"
    with pytest.raises(Exception, match="no sample 9"):
        render_export_sample(mcap, 9, tmp_path / "x.png")
