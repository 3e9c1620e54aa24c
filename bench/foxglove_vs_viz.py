"""Check script (not a benchmark): a ``gneva export foxglove`` file against ``gneva viz``.

For one sample it decodes the export (mcap + the file's protobuf schemas), takes everything
back into the target frame with the exported FrameTransform, and compares it with what
``gneva viz`` draws for the same sample (same collate, same predictor, same view and density):
map points, the target's history, ground truth, goals, confidences, paths, density grid.
Writes ``gneva viz``'s PNG, the PNG rendered from the decoded file, and both side by side.

    python bench/foxglove_vs_viz.py --cache C --run R --mcap scenes.mcap --index 0 --out DIR \
        [--nms-radius-m 2 --nms-iou 0]   # the NMS the export was made with (viz: r 2, γ 0)
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--cache", type=Path, required=True)
    ap.add_argument("--run", type=Path, required=True)
    ap.add_argument("--mcap", type=Path, required=True)
    ap.add_argument("--split", default="val")
    ap.add_argument("--index", type=int, default=0)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--nms-radius-m", type=float, default=2.0)
    ap.add_argument("--nms-iou", type=float, default=0.0)
    a = ap.parse_args()

    from matplotlib.figure import Figure

    from gneva_data.dataset import GnevaDataset
    from gneva_data.sample import FrameTransform
    from gneva_model.config import GoalSampling
    from gneva_model.evaluation.evaluate import gneva_predictor
    from gneva_model.export.foxglove_export import (
        TOPIC_DENSITY,
        TOPIC_SCENE,
        TOPIC_TF,
        decode_foxglove_mcap,
        render_export_sample,
    )
    from gneva_model.export.viz import (
        PlotStyle,
        RenderOptions,
        _density_grid,
        plot_sample,
        render_sample,
    )
    from gneva_model.training.checkpoint import load_run

    model, config = load_run(a.run)
    ds = GnevaDataset(a.cache, a.split, history_steps=config.history_steps)
    sample = ds[a.index]
    by_time: dict[int, dict] = {}
    for _n, topic, t, msg in decode_foxglove_mcap(a.mcap):
        by_time.setdefault(t, {})[topic] = msg
    msgs = by_time[sorted(by_time)[a.index]]
    tf_msg = msgs[TOPIC_TF]
    q = tf_msg.rotation
    tf = FrameTransform(
        np.array([tf_msg.translation.x, tf_msg.translation.y]), 2 * math.atan2(q.z, q.w)
    )

    def xy(points) -> np.ndarray:  # type: ignore[no-untyped-def]
        return tf.points_to_target(np.array([(p.x, p.y) for p in points]).reshape(-1, 2))

    ents = {e.id: e for e in msgs[TOPIC_SCENE].entities}
    assert ents["map"].metadata[0].value == sample.sample_id
    batch = ds.collate_fn([sample])
    pred = gneva_predictor(model, GoalSampling(6, a.nms_radius_m, a.nms_iou))(batch)

    def max_nn(p: np.ndarray, r: np.ndarray) -> float:
        d = np.linalg.norm(p[:, None] - r[None], axis=-1)
        return float(max(d.min(1).max(), d.min(0).max()))

    valid = batch["map_point_valid"][0].numpy().astype(bool)
    fg_map = np.concatenate([xy(line.points) for line in ents["map"].lines])
    target = next(e for k, e in ents.items() if k.startswith("target/"))
    av = batch["agent_valid"][0, 0].numpy().astype(bool)
    keep = pred.goal_valid[0].numpy().astype(bool)
    pe = ents["prediction"]
    fig = Figure()
    ax = fig.subplots()
    plot_sample(ax, batch, pred, 0, PlotStyle(legend=False))
    extent = (*ax.get_xlim(), *ax.get_ylim())
    grid = msgs[TOPIC_DENSITY]
    dens = np.frombuffer(grid.data, "<f4").reshape(-1, grid.column_count)
    report = {
        "sample_id": sample.sample_id,
        "map_points_fg_vs_viz_max_m": max_nn(fg_map, batch["map_points"][0].numpy()[valid]),
        "map_points_exported": len(fg_map),
        "target_history_max_m": float(
            np.abs(xy(target.lines[0].points) - batch["agent_xy"][0, 0].numpy()[av]).max()
        ),
        "ground_truth_max_m": float(
            np.abs(xy(ents["ground_truth"].lines[0].points) - sample.target_future_xy).max()
        ),
        "goals_max_m": float(
            np.abs(xy([s.pose.position for s in pe.spheres]) - pred.goals[0].numpy()[keep]).max()
        ),
        "paths_max_m": float(
            np.abs(
                np.stack([xy(line.points) for line in pe.lines])
                - pred.trajectories[0].numpy()[keep]
            ).max()
        ),
        "confidence_max_abs": float(
            np.abs(
                np.array([float(kv.value) for kv in pe.metadata if kv.key.startswith("goal_")])
                - pred.goal_confidence[0].numpy()[keep]
            ).max()
        ),
        "density_grid_corner_vs_viz_view_m": float(
            abs(grid.pose.position.x + grid.cell_size.x / 2 - extent[0])
        ),
        "density_max_abs_vs_viz": float(
            np.abs(dens - _density_grid(pred, 0, extent, grid.column_count)).max()
        ),
    }
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "foxglove_vs_viz.json").write_text(json.dumps(report, indent=2) + "\n")
    print(json.dumps(report, indent=2))
    viz_png = render_sample(
        model,
        ds,
        sample.sample_id,
        a.out / "viz.png",
        RenderOptions(sampling=GoalSampling(6, a.nms_radius_m, a.nms_iou)),
    )
    fg_png = render_export_sample(a.mcap, a.index, a.out / "foxglove_decoded.png")
    import matplotlib.image as mpimg

    both = Figure(figsize=(11, 5.6))
    axes = both.subplots(1, 2)
    for axis, png, title in (
        (axes[0], viz_png, "gneva viz"),
        (axes[1], fg_png, "decoded from the Foxglove export"),
    ):
        axis.imshow(mpimg.imread(png))
        axis.set_title(title, fontsize=9)
        axis.axis("off")
    both.tight_layout()
    both.savefig(a.out / "foxglove_vs_viz.png", dpi=110)
    print(f"wrote {a.out / 'foxglove_vs_viz.png'}")


if __name__ == "__main__":
    main()
