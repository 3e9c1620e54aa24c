"""Figures of one sample: map, agents, ground truth, posterior predictive density, goals, paths.

Everything is drawn in the target frame (metres; the target at the origin heading +x).
Figures are made with :class:`matplotlib.figure.Figure` on an Agg canvas created inside the
functions, so importing this module never touches matplotlib's global backend.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np
import torch

from gneva_data.batch import BatchLike
from gneva_data.errors import GnevaError
from gneva_data.sample import Sample
from gneva_data.types import MapElementType
from gneva_model.config import DEFAULT_SAMPLING, GoalSampling
from gneva_model.evaluation.batches import SampleSource
from gneva_model.evaluation.predict import Prediction

if TYPE_CHECKING:
    from matplotlib.axes import Axes

#: MapElementType → (colour, linestyle, linewidth, zorder).
MAP_STYLE: dict[MapElementType, tuple[str, Any, float, int]] = {
    MapElementType.LANE_CENTERLINE: ("#c8c8c8", (0, (4, 3)), 0.8, 1),
    MapElementType.LANE_BOUNDARY_SOLID: ("#303030", "-", 1.2, 2),
    MapElementType.LANE_BOUNDARY_DASHED: ("#505050", (0, (5, 4)), 1.0, 2),
    MapElementType.LANE_BOUNDARY_VIRTUAL: ("#909090", ":", 0.8, 2),
    MapElementType.CURB: ("#7a7a7a", "-", 2.6, 2),
    MapElementType.STOP_LINE: ("#d62728", "-", 1.8, 3),
    MapElementType.CROSSWALK: ("#1f77b4", "-", 1.6, 3),
    MapElementType.OTHER: ("#b0b0b0", "-", 0.6, 1),
    MapElementType.DRIVABLE_AREA_BOUNDARY: ("#5a5a5a", "-", 1.4, 2),
    MapElementType.BIKE_LANE_CENTERLINE: ("#9ecae1", (0, (4, 3)), 0.8, 1),
    MapElementType.BUS_LANE_CENTERLINE: ("#fdae6b", (0, (4, 3)), 0.8, 1),
}
TARGET_COLOUR = "#e6550d"
OTHER_AGENT_COLOUR = "#3182bd"
GT_COLOUR = "#31a354"
PRED_COLOUR = "#756bb1"


def _np(x: object) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        return x.detach().cpu().numpy()
    return np.asarray(x)


def _draw_map(ax: Axes, batch: BatchLike, row: int) -> None:
    from matplotlib.collections import LineCollection

    pts = _np(batch["map_points"][row])  # (P, L, 2)
    valid = _np(batch["map_point_valid"][row]).astype(bool)  # (P, L)
    types = _np(batch["map_type"][row]).astype(np.int64)  # (P,)
    mask = _np(batch["map_mask"][row]).astype(bool)  # (P,)
    for code in np.unique(types[mask]):
        member = MapElementType.from_code(int(code))
        colour, ls, lw, z = MAP_STYLE[member]
        segs = [pts[p][valid[p]] for p in np.flatnonzero(mask & (types == code))]
        segs = [s for s in segs if len(s) >= 1]
        if not segs:
            continue
        ax.add_collection(
            LineCollection(
                segs, colors=colour, linestyles=ls, linewidths=lw, zorder=z, label=member.value
            )
        )


def _density_grid(
    prediction: Prediction, row: int, extent: tuple[float, float, float, float], grid_size: int
) -> np.ndarray:
    """Posterior predictive density on a (grid_size, grid_size) grid (rows = y)."""
    x0, x1, y0, y1 = extent
    gx, gy = np.meshgrid(np.linspace(x0, x1, grid_size), np.linspace(y0, y1, grid_size))
    grid = np.stack([gx.ravel(), gy.ravel()], axis=-1)  # (N, 2)
    mixture = prediction.mixture
    if mixture is None:
        raise GnevaError("viz: the prediction has no goal density to draw")
    b = int(_np(prediction.goal_confidence).shape[0])
    loc = getattr(mixture, "loc", None)
    dtype = loc.dtype if isinstance(loc, torch.Tensor) else torch.float32
    device = loc.device if isinstance(loc, torch.Tensor) else torch.device("cpu")
    x = torch.as_tensor(grid, dtype=dtype, device=device)[None].expand(b, -1, -1)
    with torch.no_grad():
        logp = _np(mixture.log_prob(x))[row]  # (N,)
    dens = np.exp(logp - np.nanmax(logp))
    return dens.reshape(grid_size, grid_size)


def draw_density(ax: Axes, density: np.ndarray, extent: tuple[float, float, float, float]) -> None:
    """Draw a goal density grid under everything else (values < 1e-2 left transparent).

    Args:
        ax: A matplotlib axes.
        density: (rows = y, columns = x) density, peak-normalised.
        extent: (x0, x1, y0, y1) of the grid's outer cell centres, target frame, metres.
    """
    ax.imshow(
        np.ma.masked_less(density, 1e-2),
        extent=extent,
        origin="lower",
        cmap="magma_r",
        alpha=0.7,
        zorder=0,
        interpolation="bilinear",
        aspect="auto",
    )


@dataclass(frozen=True)
class PlotStyle:
    """How :func:`plot_sample` draws a row (one options value).

    Attributes:
        grid_size: Density grid resolution per axis.
        margin_m: Margin around goals / future / history for the view and the density grid.
        title: Axes title.
        show_density: Draw the posterior predictive density heat map.
        legend: Draw a legend.
        min_view_m: Smallest side of the (square) view, metres.
    """

    grid_size: int = 120
    margin_m: float = 5.0
    title: str | None = None
    show_density: bool = True
    legend: bool = True
    min_view_m: float = 20.0


def _draw_agents(ax: Axes, batch: BatchLike, row: int) -> list[np.ndarray]:
    """Draw every agent's history (the target's bold); the points the view must show."""
    a_xy = _np(batch["agent_xy"][row])  # (A, H, 2)
    a_valid = _np(batch["agent_valid"][row]).astype(bool)
    a_mask = _np(batch["agent_mask"][row]).astype(bool)
    for a in np.flatnonzero(a_mask)[::-1]:
        h = a_xy[a][a_valid[a]]
        if len(h) == 0:
            continue
        is_target = a == 0
        ax.plot(
            h[:, 0],
            h[:, 1],
            color=TARGET_COLOUR if is_target else OTHER_AGENT_COLOUR,
            lw=2.4 if is_target else 1.2,
            alpha=1.0 if is_target else 0.7,
            zorder=6 if is_target else 4,
            label="target history" if is_target else None,
        )
        ax.scatter(
            h[-1:, 0],
            h[-1:, 1],
            s=40 if is_target else 14,
            color=TARGET_COLOUR if is_target else OTHER_AGENT_COLOUR,
            zorder=7 if is_target else 4,
        )
    focus = [a_xy[0][a_valid[0]]]
    if bool(_np(batch["has_future"])[row]):
        fut = _np(batch["target_future_xy"][row])
        fut = fut[_np(batch["target_future_valid"][row]).astype(bool)]
        ax.plot(fut[:, 0], fut[:, 1], color=GT_COLOUR, lw=2.2, zorder=8, label="ground truth")
        if len(fut):
            ax.scatter(fut[-1, 0], fut[-1, 1], marker="*", s=160, color=GT_COLOUR, zorder=9)
        focus.append(fut)
    return focus


def _view(ax: Axes, focus: list[np.ndarray], style: PlotStyle) -> tuple[float, float, float, float]:
    """Set a square view around the points of interest; its extent (the density grid's)."""
    pts = np.concatenate([f for f in focus if len(f)], axis=0)
    lo, hi = pts.min(axis=0) - style.margin_m, pts.max(axis=0) + style.margin_m
    centre, half = (lo + hi) / 2, max(float(np.max(hi - lo)) / 2, style.min_view_m / 2)
    extent = (
        float(centre[0] - half),
        float(centre[0] + half),
        float(centre[1] - half),
        float(centre[1] + half),
    )
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    return extent


def _draw_prediction(ax: Axes, goals: np.ndarray, conf: np.ndarray, traj: np.ndarray) -> None:
    """Draw the K predicted paths and goals (marker size = confidence)."""
    for i in range(traj.shape[0]):
        ax.plot(
            traj[i, :, 0],
            traj[i, :, 1],
            color=PRED_COLOUR,
            lw=1.3,
            alpha=0.9,
            zorder=8,
            label="predicted paths" if i == 0 else None,
        )
    ax.scatter(
        goals[:, 0],
        goals[:, 1],
        s=30 + 400 * np.clip(conf, 0, 1),
        facecolors="none",
        edgecolors="#000000",
        linewidths=1.4,
        zorder=10,
        label="goals (size = confidence)",
    )


def plot_sample(
    ax: Axes,
    batch: BatchLike,
    prediction: Prediction | None,
    row: int = 0,
    style: PlotStyle = PlotStyle(),
) -> None:
    """Draw one batch row and its prediction on ``ax`` (target frame, metres).

    Args:
        ax: A matplotlib Axes.
        batch: BatchLike (gneva_data/batch.py layout).
        prediction: Has ``goals`` (B, K, 2), ``goal_confidence`` (B, K), ``trajectories``
            (B, K, T, 2) and ``mixture`` (``log_prob(x (B, N, 2)) -> (B, N)``); None draws
            only the scene.
        row: BatchLike row to draw.
        style: Density grid, margins, title, legend (:class:`PlotStyle`).
    """
    _draw_map(ax, batch, row)
    focus = _draw_agents(ax, batch, row)
    if prediction is not None:
        goals = _np(prediction.goals)[row]  # (K, 2)
        conf = _np(prediction.goal_confidence)[row]  # (K,)
        traj = _np(prediction.trajectories)[row]  # (K, T, 2)
        focus += [goals, traj.reshape(-1, 2)]
    extent = _view(ax, focus, style)
    if prediction is not None:
        if style.show_density and getattr(prediction, "mixture", None) is not None:
            dens = _density_grid(prediction, row, extent, style.grid_size)
            draw_density(ax, dens, extent)
        _draw_prediction(ax, goals, conf, traj)
    ax.set_aspect("equal")
    ax.set_xlabel("x target frame [m]")
    ax.set_ylabel("y target frame [m]")
    if style.title:
        ax.set_title(style.title, fontsize=8)
    if style.legend:
        ax.legend(loc="upper left", fontsize=6, framealpha=0.8)


def crop_sample_map(sample: Sample, radius_m: float) -> Sample:
    """Keep the sample's polylines having any point within ``radius_m`` of the target.

    The cached map was cropped with lane polygons at radius r0 >= radius_m; re-cropping by
    polyline points in the target frame approximates that lane-polygon crop (a lane whose
    polygon, but none of whose points, touches the circle is dropped). ``radius_m <= 0``
    keeps no map.
    """
    offsets = sample.map_offsets.astype(np.int64)
    p = sample.num_polylines
    if radius_m <= 0 or p == 0:
        keep = np.zeros(p, dtype=bool)
    else:
        near = np.linalg.norm(sample.map_points.astype(np.float64), axis=1) <= radius_m
        seg_id = np.repeat(np.arange(p), np.diff(offsets))
        keep = np.bincount(seg_id, weights=near, minlength=p) > 0
    lengths = np.diff(offsets)[keep]
    point_keep = np.repeat(keep, np.diff(offsets))
    return dataclasses.replace(
        sample,
        map_points=sample.map_points[point_keep],
        map_offsets=np.concatenate([[0], np.cumsum(lengths)]).astype(np.int32),
        map_type=sample.map_type[keep],
        map_attrs=sample.map_attrs[keep],
        map_element_id=sample.map_element_id[keep],
        map_radius_m=float(min(radius_m, sample.map_radius_m)) if radius_m > 0 else 0.0,
    )


def find_sample_index(dataset: SampleSource, sample_id: str) -> int:
    """Dataset index of ``sample_id``; :class:`GnevaError` naming how to list ids otherwise."""
    index_of = getattr(dataset, "index_of", None)
    if callable(index_of):
        try:
            return int(index_of([sample_id])[0])
        except KeyError:
            id_of = getattr(dataset, "sample_id")  # noqa: B009 (a GnevaDataset's, not Sample's)
            ids = [str(id_of(i)) for i in range(min(len(dataset), 3))]
    else:
        ids = [dataset[i].sample_id for i in range(len(dataset))]
        if sample_id in ids:
            return ids.index(sample_id)
        ids = ids[:3]
    raise GnevaError(
        f"sample id {sample_id!r} is not in this dataset ({len(dataset)} samples; e.g. "
        f"{', '.join(ids) or 'none'}). `gneva info CACHE` summarises the cache's splits, labels "
        "and locations; `gneva ls CACHE --split S --location L` lists the ids; they look like "
        "{dataset}/{split}/{location}/{case_id}/{track_id}"
    )


def png_path(out: str | Path, sample_id: str) -> Path:
    """Where :func:`render_sample` writes for ``out`` (what ``gneva viz --out`` accepts).

    An existing folder, or a name ending in ``/``, gets ``<sample id>.png`` inside (the id's
    ``/`` become ``_``); a name without an extension gets ``.png``; a name with an extension
    must be an image format matplotlib writes (png, pdf, svg, jpg, ...).

    Raises:
        GnevaError: An extension matplotlib cannot write.
    """
    text = str(out)
    path = Path(text)
    if path.is_dir() or text.endswith(("/", "\\")):
        return path / (sample_id.replace("/", "_").replace("\\", "_") + ".png")
    if not path.suffix:
        return path.with_name(path.name + ".png")
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    formats = FigureCanvasAgg(Figure()).get_supported_filetypes()
    if path.suffix[1:].lower() not in formats:
        raise GnevaError(
            f"{path}: matplotlib cannot write {path.suffix!r} files (formats: "
            f"{', '.join(sorted(formats))}); use a .png name or a folder"
        )
    return path


def _min_fde(prediction: Prediction, batch: BatchLike) -> float:
    if not bool(_np(batch["has_future"])[0]):
        return float("nan")
    valid = _np(batch["target_future_valid"][0]).astype(bool)
    if not valid.any():
        return float("nan")
    last = int(np.flatnonzero(valid)[-1])
    traj = _np(prediction.trajectories)[0]  # (K, T, 2)
    t_gt = int(batch["target_future_xy"].shape[1])
    if traj.shape[1] != t_gt:
        from gneva_model.evaluation.evaluate import FutureStepsMismatchError

        raise FutureStepsMismatchError(
            f"render_sample: the model predicts T = {traj.shape[1]} future steps, the sample "
            f"has {t_gt}; open the dataset with future_steps={traj.shape[1]} (gneva viz "
            f"--future-steps {traj.shape[1]})"
        )
    gt = _np(batch["target_future_xy"][0])[last]
    return float(np.min(np.linalg.norm(traj[:, last] - gt, axis=-1)))


def _cut_predictions(
    predictor: Callable[[BatchLike], Prediction], future_steps: int
) -> Callable[[BatchLike], Prediction]:
    """``predictor`` whose trajectories are cut to the first ``future_steps`` steps."""

    def run(batch: BatchLike) -> Prediction:
        out = predictor(batch)
        return dataclasses.replace(out, trajectories=out.trajectories[:, :, :future_steps])

    return run


@dataclass(frozen=True)
class RenderOptions:
    """What :func:`render_sample` draws and how the model predicts (one options value).

    Attributes:
        radius_panel: Map radii in metres (e.g. ``(0, 5, 10, 20)``): one subplot per radius,
            map re-cropped with :func:`crop_sample_map` and the model re-run.
        sampling: K goals (modes) drawn per sample, NMS radius and IoU threshold.
        dpi: Figure resolution.
        future_steps: Draw the first N predicted steps (a model of T = 30 on a dataset cut
            to fewer steps); None: the model's T must be the samples'.
        density_temperature: Post-hoc density calibration τ (1: the paper's predictive).
        road_weight: The road prior's off-road weight ε (1: off;
            :mod:`gneva_model.evaluation.road_prior`).
    """

    radius_panel: Sequence[float] | None = None
    sampling: GoalSampling = DEFAULT_SAMPLING
    dpi: int = 130
    future_steps: int | None = None
    density_temperature: float = 1.0
    road_weight: float = 1.0


def render_sample(
    model: torch.nn.Module | None,
    dataset: SampleSource,
    sample_id: str,
    out_png: str | Path,
    options: RenderOptions = RenderOptions(),
    *,
    predictor: Callable[[BatchLike], Prediction] | None = None,
    collate_fn: Callable[[list[Sample]], BatchLike] | None = None,
) -> Path:
    """Render one sample (and optionally the map-radius sensitivity panel) to a PNG.

    Args:
        model: GNeVA model (ignored when ``predictor`` is given).
        dataset: ``GnevaDataset`` whose items are :class:`Sample` s.
        sample_id: Id of the sample to draw.
        out_png: Output file, or a folder (see :func:`png_path`).
        options: Panels, goal sampling, resolution, future cut, density options
            (:class:`RenderOptions`).
        predictor: ``batch -> prediction`` (default: :func:`gneva_model.evaluation.predict.predict`).
        collate_fn: Defaults to :func:`gneva_data.dataset.collate`.

    Returns:
        The file written (:func:`png_path` of ``out_png``).
    """
    o = options
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    target = png_path(out_png, sample_id)
    if predictor is None:
        if model is None:
            raise GnevaError("render_sample: need a model or a predictor")
        from gneva_model.evaluation.evaluate import gneva_predictor

        model.eval()
        predictor = cast(
            "Callable[[BatchLike], Prediction]",
            gneva_predictor(
                model,
                o.sampling,
                density_temperature=o.density_temperature,
                road_weight=o.road_weight,
            ),
        )
    if o.future_steps is not None:
        predictor = _cut_predictions(predictor, o.future_steps)
    if collate_fn is None:
        from gneva_model.evaluation.evaluate import default_collate

        collate_fn = default_collate(dataset)
    sample = dataset[find_sample_index(dataset, sample_id)]
    if not isinstance(sample, Sample):
        raise GnevaError(f"render_sample: dataset items must be Samples, found {type(sample)}")

    variants: list[tuple[str, Sample]]
    if o.radius_panel:
        variants = [
            (f"map radius {r:g} m", crop_sample_map(sample, float(r))) for r in o.radius_panel
        ]
    else:
        variants = [(f"map radius {sample.map_radius_m:g} m", sample)]
    n = len(variants)
    fig = Figure(figsize=(5.2 * n, 5.4))
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, n, squeeze=False)[0]
    for ax, (label, s) in zip(axes, variants):
        batch = collate_fn([s])
        pred = predictor(batch)
        fde = _min_fde(pred, batch)
        fde_txt = "n/a" if not np.isfinite(fde) else f"{fde:.2f} m"
        title = f"{label}, minFDE{o.sampling.k} {fde_txt}"
        plot_sample(ax, batch, pred, 0, PlotStyle(title=title, legend=ax is axes[0]))
    fig.suptitle(sample_id, fontsize=9)
    fig.tight_layout()
    target.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(target, dpi=o.dpi)
    return target
