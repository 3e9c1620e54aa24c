"""Export cache samples (and a run's predictions) as Foxglove scenes in one MCAP file.

``gneva export foxglove --cache C [--split S] [--run R] --out scenes.mcap`` writes, per sample
``i`` (log time ``i × period``, so scrubbing the timeline steps through the samples):

* ``/tf`` — ``foxglove.FrameTransform`` ``world`` → ``target``: the sample's target frame
  (translation = the target's world position at step H, rotation = its heading there);
* ``/scene`` — one ``foxglove.SceneUpdate`` in the ``world`` frame that first deletes every
  earlier entity, then adds: ``map`` (one line list per MapElementType, coloured by type),
  ``agent/<track id>`` (an oriented box at the last observed pose with its track id as text,
  and its history as a line strip; the target is ``target/<track id>``), ``ground_truth``
  (the future as a line strip, the goal as a sphere), and with a run ``prediction`` (the K
  paths, the K goals as spheres sized by confidence with ``p=…`` texts; confidences also in the
  entity's metadata);
* ``/density`` — with a GNeVA run, a ``foxglove.Grid`` in the ``target`` frame: the posterior
  predictive density (normalised to a maximum of 1) over the same square view ``gneva viz``
  draws it on.

Messages are the Foxglove protobuf schemas, written with the ``foxglove-sdk`` package (the
``foxglove`` extra: ``pip install gneva[foxglove]``). :func:`validate_foxglove_mcap` reads a
file back with ``mcap`` and decodes every message with the protobuf schema stored in the file.
Open the file in Foxglove (app.foxglove.dev or the desktop app: *Open local file*), add a 3D
panel with display frame ``world`` (or ``target`` to follow the target), and scrub the timeline.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING, Any

import numpy as np

from gneva_data._io import commit_tmp, tmp_path_for
from gneva_data.batch import BatchLike
from gneva_data.errors import ConfigError, GnevaError
from gneva_data.sample import FrameTransform, Sample
from gneva_data.types import AgentType, MapElementType
from gneva_model.config import DEFAULT_SAMPLING, GoalSampling
from gneva_model.evaluation.batches import as_numpy
from gneva_model.evaluation.predict import Prediction

if TYPE_CHECKING:
    from matplotlib.axes import Axes

WORLD_FRAME = "world"
TARGET_FRAME = "target"
TOPIC_TF, TOPIC_SCENE, TOPIC_DENSITY = "/tf", "/scene", "/density"
#: Seconds of log time between two samples.
DEFAULT_PERIOD_S = 1.0
#: Cells per side of the density grid.
DEFAULT_GRID_SIZE = 96

RGBA = tuple[float, float, float, float]


def _hex(colour: str, alpha: float = 1.0) -> RGBA:
    c = colour.lstrip("#")
    return (int(c[0:2], 16) / 255, int(c[2:4], 16) / 255, int(c[4:6], 16) / 255, alpha)


#: MapElementType → (colour, line thickness in metres); unknown types use OTHER's.
MAP_STYLE: dict[MapElementType, tuple[RGBA, float]] = {
    MapElementType.LANE_CENTERLINE: (_hex("#c8c8c8"), 0.08),
    MapElementType.LANE_BOUNDARY_SOLID: (_hex("#303030"), 0.15),
    MapElementType.LANE_BOUNDARY_DASHED: (_hex("#505050"), 0.12),
    MapElementType.LANE_BOUNDARY_VIRTUAL: (_hex("#909090"), 0.06),
    MapElementType.CURB: (_hex("#7a7a7a"), 0.3),
    MapElementType.STOP_LINE: (_hex("#d62728"), 0.25),
    MapElementType.CROSSWALK: (_hex("#1f77b4"), 0.2),
    MapElementType.OTHER: (_hex("#b0b0b0"), 0.06),
    MapElementType.DRIVABLE_AREA_BOUNDARY: (_hex("#8c564b"), 0.2),
    MapElementType.BIKE_LANE_CENTERLINE: (_hex("#2ca02c", 0.6), 0.08),
    MapElementType.BUS_LANE_CENTERLINE: (_hex("#bcbd22", 0.6), 0.08),
}
TARGET_COLOUR, OTHER_COLOUR = _hex("#e6550d"), _hex("#3182bd", 0.8)
GT_COLOUR, PRED_COLOUR, GOAL_COLOUR = _hex("#31a354"), _hex("#756bb1"), _hex("#000000", 0.8)
#: Box (length, width, height) in metres of agents whose size the dataset does not give.
DEFAULT_BOX_M: dict[AgentType, tuple[float, float, float]] = {
    AgentType.VEHICLE: (4.5, 2.0, 1.6),
    AgentType.PEDESTRIAN: (0.6, 0.6, 1.8),
    AgentType.CYCLIST: (1.8, 0.7, 1.7),
    AgentType.UNKNOWN: (1.0, 1.0, 1.0),
    AgentType.BUS: (12.0, 2.6, 3.2),
    AgentType.MOTORCYCLIST: (2.0, 0.8, 1.6),
    AgentType.STATIC: (1.0, 1.0, 1.0),
}


# ---------------------------------------------------------------------------- the scene
@dataclass
class AgentBox:
    """One agent of a scene: its box at the last observed step and its observed history."""

    track_id: str
    is_target: bool
    agent_type: AgentType
    xy: np.ndarray  # (2,) world, at the last observed step
    yaw: float  # world
    size: tuple[float, float, float]  # length, width, height
    history: np.ndarray  # (n, 2) world, observed steps


@dataclass
class Scene:
    """Everything drawn for one sample, in the world frame (float64 metres)."""

    sample_id: str
    frame: FrameTransform
    map_lines: dict[MapElementType, list[np.ndarray]]  # type → polylines (n, 2)
    agents: list[AgentBox]
    ground_truth: np.ndarray | None  # (n, 2) valid future steps
    goals: np.ndarray | None = None  # (K, 2)
    confidences: np.ndarray | None = None  # (K,)
    paths: np.ndarray | None = None  # (K, T, 2)
    density: np.ndarray | None = None  # (N, N) rows = y (target frame), max 1
    density_extent: tuple[float, float, float, float] | None = None  # x0, x1, y0, y1 target


def view_extent(
    sample: Sample,
    goals: np.ndarray | None,
    paths: np.ndarray | None,
    *,
    margin_m: float = 5.0,
    min_view_m: float = 20.0,
) -> tuple[float, float, float, float]:
    """The square target-frame view ``gneva viz`` draws (history, future, goals, paths)."""
    focus = [sample.agent_xy[0][sample.agent_valid[0]]]
    if sample.target_future_xy is not None and sample.target_future_valid is not None:
        focus.append(sample.target_future_xy[sample.target_future_valid])
    if goals is not None and paths is not None:
        focus += [goals, paths.reshape(-1, 2)]
    pts = np.concatenate([np.asarray(f, np.float64) for f in focus if len(f)], axis=0)
    lo, hi = pts.min(axis=0) - margin_m, pts.max(axis=0) + margin_m
    centre, half = (lo + hi) / 2, max(float(np.max(hi - lo)) / 2, min_view_m / 2)
    return (
        float(centre[0] - half),
        float(centre[0] + half),
        float(centre[1] - half),
        float(centre[1] + half),
    )


def build_scene(
    sample: Sample,
    *,
    goals: np.ndarray | None = None,
    confidences: np.ndarray | None = None,
    paths: np.ndarray | None = None,
    log_density: Callable[[np.ndarray], np.ndarray] | None = None,
    grid_size: int = DEFAULT_GRID_SIZE,
) -> Scene:
    """The :class:`Scene` of one sample; predictions (target frame) are optional.

    Args:
        sample: The sample (target frame).
        goals: (K, 2) predicted goals, target frame, metres.
        confidences: (K,) confidence of each goal.
        paths: (K, T, 2) predicted trajectories, target frame, metres.
        log_density: target-frame points (N, 2) → log density (N,), for the density grid.
        grid_size: Cells per side of the density grid.
    """
    tf = FrameTransform(np.asarray(sample.origin_xy, np.float64), float(sample.heading_rad))
    map_lines: dict[MapElementType, list[np.ndarray]] = {}
    off = sample.map_offsets
    for p, code in enumerate(sample.map_type.tolist()):
        pts = sample.map_points[off[p] : off[p + 1]]
        if len(pts) == 0:
            continue
        member = MapElementType.from_code(int(code))
        map_lines.setdefault(member, []).append(tf.points_to_world(pts))
    agents = []
    for a in range(sample.num_agents):
        valid = sample.agent_valid[a]
        if not valid.any():
            continue
        last = int(np.flatnonzero(valid)[-1])
        kind = AgentType.from_code(int(sample.agent_type[a]))
        length, width = (float(v) for v in sample.agent_size[a])
        dl, dw, dh = DEFAULT_BOX_M.get(kind, DEFAULT_BOX_M[AgentType.UNKNOWN])
        size = (
            length if math.isfinite(length) and length > 0 else dl,
            width if math.isfinite(width) and width > 0 else dw,
            dh,
        )
        agents.append(
            AgentBox(
                track_id=str(sample.agent_track_id[a]),
                is_target=a == 0,
                agent_type=kind,
                xy=tf.points_to_world(sample.agent_xy[a, last]),
                yaw=float(sample.agent_heading[a, last]) + tf.heading_rad,
                size=size,
                history=tf.points_to_world(sample.agent_xy[a][valid]),
            )
        )
    gt = None
    if sample.target_future_xy is not None and sample.target_future_valid is not None:
        gt = tf.points_to_world(sample.target_future_xy[sample.target_future_valid])
    scene = Scene(sample.sample_id, tf, map_lines, agents, gt)
    if goals is not None and paths is not None:
        scene.goals = tf.points_to_world(goals)
        scene.paths = tf.points_to_world(paths)
        scene.confidences = (
            np.asarray(confidences, np.float64)
            if confidences is not None
            else np.full(len(goals), 1.0 / max(len(goals), 1))
        )
    if log_density is not None:
        extent = view_extent(sample, goals, paths)
        x0, x1, y0, y1 = extent
        gx, gy = np.meshgrid(np.linspace(x0, x1, grid_size), np.linspace(y0, y1, grid_size))
        logp = np.asarray(log_density(np.stack([gx.ravel(), gy.ravel()], axis=-1)), np.float64)
        dens = np.exp(logp - np.nanmax(logp))
        scene.density = np.nan_to_num(dens).reshape(grid_size, grid_size)
        scene.density_extent = extent
    return scene


# ---------------------------------------------------------------------------- messages
def _foxglove() -> ModuleType:
    try:
        import foxglove
        import foxglove.messages
    except ImportError:
        raise GnevaError(
            "gneva export foxglove needs the foxglove-sdk package: pip install 'gneva[foxglove]'"
        ) from None
    return foxglove


def _quat_yaw(m: ModuleType, yaw: float) -> object:
    return m.Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))


def _pose(m: ModuleType, x: float, y: float, z: float = 0.0, yaw: float = 0.0) -> object:
    return m.Pose(
        position=m.Vector3(x=float(x), y=float(y), z=float(z)), orientation=_quat_yaw(m, yaw)
    )


def _colour(m: ModuleType, rgba: RGBA) -> object:
    return m.Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])


def _pts(m: ModuleType, xy: np.ndarray, z: float = 0.0) -> list[object]:
    return [m.Point3(x=float(x), y=float(y), z=z) for x, y in np.asarray(xy, np.float64)]


def _timestamp(m: ModuleType, ns: int) -> object:
    return m.Timestamp(ns // 1_000_000_000, ns % 1_000_000_000)


@dataclass
class _SceneMessages:
    """Builds the foxglove messages of one scene (``m``: the ``foxglove.messages`` module)."""

    m: ModuleType
    scene: Scene
    ts: object
    meta: list[object]

    def entity(self, eid: str, **primitives: list[object]) -> object:
        """A world-frame scene entity of the sample with these primitives (``lines=[...]``)."""
        return self.m.SceneEntity(
            timestamp=self.ts, frame_id=WORLD_FRAME, id=eid, metadata=self.meta, **primitives
        )

    def line(self, points: np.ndarray, z: float, thickness: float, colour: RGBA) -> object:
        """A line strip through ``points`` (N, 2) at height ``z``."""
        m = self.m
        return m.LinePrimitive(
            type=m.LinePrimitiveLineType.LineStrip,
            pose=_pose(m, 0, 0),
            thickness=thickness,
            points=_pts(m, points, z),
            color=_colour(m, colour),
        )

    def text(self, x: float, y: float, z: float, size: float, colour: RGBA, text: str) -> object:
        """A billboard text at (x, y, z)."""
        m = self.m
        return m.TextPrimitive(
            pose=_pose(m, x, y, z),
            billboard=True,
            font_size=size,
            scale_invariant=True,
            color=_colour(m, colour),
            text=text,
        )

    def map_entity(self) -> object:
        """The map: one line list per element kind."""
        m = self.m
        lines = []
        for kind, polylines in self.scene.map_lines.items():
            colour, thickness = MAP_STYLE.get(kind, MAP_STYLE[MapElementType.OTHER])
            segs = [
                np.repeat(p, 2, axis=0)[1:-1] if len(p) > 1 else np.repeat(p, 2, 0)
                for p in polylines
            ]
            lines.append(
                m.LinePrimitive(
                    type=m.LinePrimitiveLineType.LineList,
                    pose=_pose(m, 0, 0),
                    thickness=thickness,
                    points=_pts(m, np.concatenate(segs)),
                    color=_colour(m, colour),
                )
            )
        return self.entity("map", lines=lines)

    def agent_entity(self, ag: AgentBox) -> object:
        """An agent: its box, label and history."""
        m = self.m
        colour = TARGET_COLOUR if ag.is_target else OTHER_COLOUR
        length, width, height = ag.size
        x, y = (float(v) for v in ag.xy)
        box = m.CubePrimitive(
            pose=_pose(m, x, y, height / 2, ag.yaw),
            size=m.Vector3(x=length, y=width, z=height),
            color=_colour(m, colour),
        )
        label = f"{ag.track_id} ({ag.agent_type.value})"
        return self.entity(
            f"{'target' if ag.is_target else 'agent'}/{ag.track_id}",
            cubes=[box],
            texts=[self.text(x, y, height + 0.5, 14.0, (0.1, 0.1, 0.1, 1.0), label)],
            lines=[self.line(ag.history, 0.05, 0.25 if ag.is_target else 0.12, colour)],
        )

    def ground_truth_entity(self, truth: np.ndarray) -> object:
        """The ground-truth future and its goal."""
        m = self.m
        gx, gy = (float(v) for v in truth[-1])
        goal = m.SpherePrimitive(
            pose=_pose(m, gx, gy, 0.1),
            size=m.Vector3(x=1.0, y=1.0, z=1.0),
            color=_colour(m, GT_COLOUR),
        )
        return self.entity(
            "ground_truth", lines=[self.line(truth, 0.1, 0.25, GT_COLOUR)], spheres=[goal]
        )

    def prediction_entity(self, goals: np.ndarray, paths: np.ndarray, conf: np.ndarray) -> object:
        """The K goals (size = confidence), their confidences and paths."""
        m = self.m
        spheres, texts = [], []
        for (x, y), p in zip(goals.tolist(), conf.tolist()):
            d = 0.5 + 2.5 * float(np.clip(p, 0, 1))
            spheres.append(
                m.SpherePrimitive(
                    pose=_pose(m, x, y, 0.15),
                    size=m.Vector3(x=d, y=d, z=0.3),
                    color=_colour(m, GOAL_COLOUR),
                )
            )
            texts.append(self.text(x, y, 1.0, 12.0, PRED_COLOUR, f"p={p:.2f}"))
        pmeta = self.meta + [
            m.KeyValuePair(key=f"goal_{i}_confidence", value=f"{p:.6f}")
            for i, p in enumerate(conf.tolist())
        ]
        return m.SceneEntity(
            timestamp=self.ts,
            frame_id=WORLD_FRAME,
            id="prediction",
            metadata=pmeta,
            lines=[self.line(path, 0.12, 0.15, PRED_COLOUR) for path in paths],
            spheres=spheres,
            texts=texts,
        )

    def density_grid(
        self, density: np.ndarray, extent: tuple[float, float, float, float]
    ) -> object:
        """The goal density as a target-frame grid (cell centres at the sample points)."""
        m = self.m
        x0, x1, y0, y1 = extent
        n_rows, n_cols = density.shape
        dx, dy = (x1 - x0) / max(n_cols - 1, 1), (y1 - y0) / max(n_rows - 1, 1)
        # cell centres at the sample points: the grid's corner is half a cell before x0, y0
        return m.Grid(
            timestamp=self.ts,
            frame_id=TARGET_FRAME,
            pose=_pose(m, x0 - dx / 2, y0 - dy / 2, 0.02),
            column_count=n_cols,
            cell_size=m.Vector2(x=dx, y=dy),
            row_stride=4 * n_cols,
            cell_stride=4,
            fields=[
                m.PackedElementField(
                    name="density", offset=0, type=m.PackedElementFieldNumericType.Float32
                )
            ],
            data=density.astype("<f4").tobytes(),
        )


def scene_messages(scene: Scene, log_time_ns: int) -> dict[str, object]:
    """The foxglove messages of one scene: topic → message (``/density`` only with a grid)."""
    m = _foxglove().messages
    ts = _timestamp(m, log_time_ns)
    tf = scene.frame
    build = _SceneMessages(m, scene, ts, [m.KeyValuePair(key="sample_id", value=scene.sample_id)])
    entities = [build.map_entity(), *(build.agent_entity(ag) for ag in scene.agents)]
    if scene.ground_truth is not None and len(scene.ground_truth):
        entities.append(build.ground_truth_entity(scene.ground_truth))
    if scene.goals is not None and scene.paths is not None and scene.confidences is not None:
        entities.append(build.prediction_entity(scene.goals, scene.paths, scene.confidences))
    out: dict[str, object] = {
        TOPIC_TF: m.FrameTransform(
            timestamp=ts,
            parent_frame_id=WORLD_FRAME,
            child_frame_id=TARGET_FRAME,
            translation=m.Vector3(x=float(tf.origin_xy[0]), y=float(tf.origin_xy[1]), z=0.0),
            rotation=_quat_yaw(m, tf.heading_rad),
        ),
        TOPIC_SCENE: m.SceneUpdate(
            deletions=[m.SceneEntityDeletion(timestamp=ts, type=m.SceneEntityDeletionType.All)],
            entities=entities,
        ),
    }
    if scene.density is not None and scene.density_extent is not None:
        out[TOPIC_DENSITY] = build.density_grid(scene.density, scene.density_extent)
    return out


# ---------------------------------------------------------------------------- export
@dataclass
class ExportReport:
    """What :func:`export_foxglove` wrote: the file, sample count, messages per topic."""

    path: Path
    samples: int
    messages_by_topic: dict[str, int] = field(default_factory=dict)
    with_predictions: bool = False


def _predicted_scenes(
    samples: Sequence[Sample],
    predictor: Callable[[BatchLike], Prediction] | None,
    collate_fn: Callable[[list[Sample]], BatchLike],
    grid_size: int,
) -> Iterator[Scene]:
    if predictor is None:
        for s in samples:
            yield build_scene(s)
        return
    import torch

    batch = collate_fn(list(samples))
    with torch.no_grad():
        pred = predictor(batch)

    np_ = as_numpy
    goals, conf, valid = np_(pred.goals), np_(pred.goal_confidence), np_(pred.goal_valid)
    paths = np_(pred.trajectories)
    mixture = getattr(pred, "mixture", None)
    loc = getattr(mixture, "loc", None)
    dtype = loc.dtype if isinstance(loc, torch.Tensor) else torch.float32
    device = loc.device if isinstance(loc, torch.Tensor) else torch.device("cpu")
    b = goals.shape[0]

    def density_of(row: int) -> Callable[[np.ndarray], np.ndarray] | None:
        if mixture is None:
            return None

        def log_density(xy: np.ndarray) -> np.ndarray:
            x = torch.as_tensor(xy, dtype=dtype, device=device)[None].expand(b, -1, -1)
            with torch.no_grad():
                return np_(mixture.log_prob(x))[row]

        return log_density

    for row, s in enumerate(samples):
        keep = valid[row].astype(bool)
        log_density = density_of(row)
        yield build_scene(
            s,
            goals=goals[row][keep],
            confidences=conf[row][keep],
            paths=paths[row][keep],
            log_density=log_density,
            grid_size=grid_size,
        )


@dataclass(frozen=True)
class ExportOptions:
    """What :func:`export_foxglove` exports and how (one options value).

    Attributes:
        split: A named split or train / val / test (see :class:`gneva_data.dataset.GnevaDataset`).
        run: A run directory: add its K goals, confidences, paths and (GNeVA) the density.
        history_steps: Cut histories (default: the run's training history length).
        limit: Export at most this many samples.
        sample_ids: Explicit sample ids to export (their order).
        sampling: K, NMS radius and IoU threshold of the predictions (default: the model's
            inference defaults).
        batch_size: Samples per model call. 1 (default) makes exactly the predictions
            ``gneva viz`` makes; larger batches are faster, but batched float rounding can
            reorder near-tied NMS candidates.
        grid_size: Density grid cells per side.
        period_s: Log time between two samples.
    """

    split: str | None = None
    run: str | Path | None = None
    history_steps: int | None = None
    limit: int | None = None
    sample_ids: Sequence[str] | None = None
    sampling: GoalSampling = DEFAULT_SAMPLING
    batch_size: int = 1
    grid_size: int = DEFAULT_GRID_SIZE
    period_s: float = DEFAULT_PERIOD_S


def export_foxglove(
    cache: str | Path, out: str | Path, options: ExportOptions = ExportOptions()
) -> ExportReport:
    """Write the samples of ``cache`` (``options.split``; the first ``limit``) as Foxglove scenes.

    Args:
        cache: Cache root written by ``gneva prep``.
        out: The ``.mcap`` file (written to a temporary name, then renamed).
        options: Split, run, selection, sampling, batching, grid and period
            (:class:`ExportOptions`).

    Raises:
        GnevaError: foxglove-sdk missing, bad option, empty selection.
    """
    from gneva_data.dataset import GnevaDataset

    o = options
    split, limit, history_steps, batch_size = o.split, o.limit, o.history_steps, o.batch_size
    grid_size, period_s = o.grid_size, o.period_s
    fg = _foxglove()
    if limit is not None and limit < 1:
        raise ConfigError(f"limit must be >= 1, found {limit}")
    if period_s <= 0 or grid_size < 2 or batch_size < 1:
        raise ConfigError("period_s must be > 0, grid_size >= 2, batch_size >= 1")
    predictor = None
    if o.run is not None:
        from gneva_model.evaluation.evaluate import gneva_predictor
        from gneva_model.training.checkpoint import load_run

        model, config = load_run(o.run)
        predictor = gneva_predictor(model, o.sampling)
        if history_steps is None:
            history_steps = config.history_steps
    dataset = GnevaDataset(cache, split, sample_ids=o.sample_ids, history_steps=history_steps)
    n = len(dataset) if limit is None else min(limit, len(dataset))
    if n == 0:
        raise ConfigError(f"no samples to export in {cache} (split {split!r})")
    from gneva_model.evaluation.evaluate import default_collate

    collate_fn = default_collate(dataset)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = tmp_path_for(out)
    ctx = fg.Context()
    from foxglove.channels import FrameTransformChannel, GridChannel, SceneUpdateChannel

    writer = fg.open_mcap(tmp, allow_overwrite=True, context=ctx)
    counts: Counter[str] = Counter()
    try:
        channels: dict[str, Any] = {
            TOPIC_TF: FrameTransformChannel(TOPIC_TF, context=ctx),
            TOPIC_SCENE: SceneUpdateChannel(TOPIC_SCENE, context=ctx),
        }
        if predictor is not None:
            channels[TOPIC_DENSITY] = GridChannel(TOPIC_DENSITY, context=ctx)
        period_ns = round(period_s * 1e9)
        i = 0
        for start in range(0, n, batch_size):
            chunk = [dataset[j] for j in range(start, min(start + batch_size, n))]
            for scene in _predicted_scenes(chunk, predictor, collate_fn, grid_size):
                t = (i + 1) * period_ns
                for topic, msg in scene_messages(scene, t).items():
                    channels[topic].log(msg, log_time=t)
                    counts[topic] += 1
                i += 1
    finally:
        writer.close()
    commit_tmp(tmp, out)
    return ExportReport(out, n, dict(counts), predictor is not None)


# ---------------------------------------------------------------------------- validation
@dataclass
class ValidationReport:
    """Result of :func:`validate_foxglove_mcap`."""

    messages_by_schema: dict[str, int]
    problems: list[str]
    log_time_ns: list[int]

    @property
    def ok(self) -> bool:
        """Whether the file passed every check."""
        return not self.problems


def _unknown_fields(msg: Any) -> int:
    """Unknown fields anywhere in a decoded protobuf message."""
    from google.protobuf.descriptor import FieldDescriptor
    from google.protobuf.unknown_fields import UnknownFieldSet

    n = len(UnknownFieldSet(msg))
    for fd, value in msg.ListFields():
        if fd.type != FieldDescriptor.TYPE_MESSAGE:
            continue
        repeated = getattr(fd, "is_repeated", None)  # protobuf >= 6; older: the label
        if repeated is None:
            repeated = fd.label == FieldDescriptor.LABEL_REPEATED
        children = value if repeated else [value]
        n += sum(_unknown_fields(c) for c in children)
    return n


def decode_foxglove_mcap(path: str | Path) -> Iterator[tuple[str, str, int, Any]]:
    """Yield (schema name, topic, log time ns, decoded protobuf message) of every message.

    Messages are decoded with the protobuf schema (FileDescriptorSet) stored in the file itself.
    """
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
    from mcap.reader import make_reader

    classes: dict[int, Any] = {}
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            if schema is None:
                raise GnevaError(f"{path}: channel {channel.topic} has no schema")
            cls = classes.get(schema.id)
            if cls is None:
                if schema.encoding != "protobuf":
                    raise GnevaError(f"{path}: schema {schema.name} is {schema.encoding!r}")
                fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
                pool = descriptor_pool.DescriptorPool()
                for fd in fds.file:
                    pool.Add(fd)
                cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))
                classes[schema.id] = cls
            if channel.message_encoding != "protobuf":
                raise GnevaError(f"{path}: {channel.topic} is {channel.message_encoding!r}")
            yield schema.name, channel.topic, message.log_time, cls.FromString(message.data)


def validate_foxglove_mcap(path: str | Path) -> ValidationReport:
    """Read an export back with ``mcap`` and check every message against its schema.

    Each message must decode with the protobuf schema stored in the file, with no unknown
    fields; frames must be ``world`` / ``target``; SceneUpdates, FrameTransforms and Grids
    must come in the same log times, in non-decreasing order.
    """
    counts: Counter[str] = Counter()
    problems: list[str] = []
    times: dict[str, list[int]] = {}
    try:
        for name, topic, t, msg in decode_foxglove_mcap(path):
            counts[name] += 1
            times.setdefault(topic, []).append(t)
            where = f"{topic} @ {t}"
            if _unknown_fields(msg):
                problems.append(f"{where}: unknown fields")
            if name == "foxglove.FrameTransform":
                if (msg.parent_frame_id, msg.child_frame_id) != (WORLD_FRAME, TARGET_FRAME):
                    problems.append(
                        f"{where}: transform {msg.parent_frame_id}->{msg.child_frame_id}"
                    )
            elif name == "foxglove.SceneUpdate":
                bad = [e.id for e in msg.entities if e.frame_id != WORLD_FRAME]
                if bad:
                    problems.append(f"{where}: entities not in the world frame: {bad[:3]}")
                if not msg.entities:
                    problems.append(f"{where}: no entities")
            elif name == "foxglove.Grid":
                need = msg.row_stride * (len(msg.data) // max(msg.row_stride, 1))
                if msg.frame_id != TARGET_FRAME or len(msg.data) != need or not msg.column_count:
                    problems.append(f"{where}: bad grid layout")
            else:
                problems.append(f"{where}: unexpected schema {name}")
    except Exception as exc:  # a message that does not decode: the file is invalid
        problems.append(f"decode failed: {type(exc).__name__}: {exc}")
    for topic, ts in times.items():
        if ts != sorted(ts):
            problems.append(f"{topic}: log times not in order")
    tf_times = times.get(TOPIC_TF, [])
    for topic in (TOPIC_SCENE, TOPIC_DENSITY):
        if topic in times and times[topic] != tf_times:
            problems.append(f"{topic}: log times differ from {TOPIC_TF}")
    return ValidationReport(dict(counts), problems, tf_times)


# ---------------------------------------------------------------------------- preview
def _rgba(c: Any) -> RGBA:
    return (c.r, c.g, c.b, c.a)


@dataclass
class _DecodedScene:
    """The decoded messages of one sample of an export, drawn in its target frame."""

    tf: FrameTransform
    entities: dict[str, Any]

    def xy(self, points: Iterable[Any]) -> np.ndarray:
        """World-frame protobuf points → (N, 2) target frame."""
        return self.tf.points_to_target(np.array([(p.x, p.y) for p in points]).reshape(-1, 2))

    def draw(self, ax: Axes) -> list[np.ndarray]:
        """Draw map, agents, ground truth and prediction; the points the view must show."""
        from matplotlib.collections import LineCollection

        for line in self.entities["map"].lines:
            pts = self.xy(line.points)
            ax.add_collection(
                LineCollection(
                    list(pts.reshape(-1, 2, 2)), colors=[_rgba(line.color)], linewidths=0.9
                )
            )
        focus = []
        for eid, e in self.entities.items():
            if eid.startswith(("agent/", "target/")):
                hist = self._draw_agent(ax, e)
                if eid.startswith("target/"):
                    focus.append(hist)
        if "ground_truth" in self.entities:
            gt = self.xy(self.entities["ground_truth"].lines[0].points)
            ax.plot(gt[:, 0], gt[:, 1], color=GT_COLOUR, lw=2.2, zorder=8, label="ground truth")
            focus.append(gt)
        if "prediction" in self.entities:
            focus.extend(self._draw_prediction(ax, self.entities["prediction"]))
        return focus

    def _draw_agent(self, ax: Axes, e: Any) -> np.ndarray:
        from matplotlib.patches import Polygon

        cube = e.cubes[0]
        c = self.xy([cube.pose.position])[0]
        yaw = 2 * math.atan2(cube.pose.orientation.z, cube.pose.orientation.w)
        yaw -= self.tf.heading_rad
        dx, dy = cube.size.x / 2, cube.size.y / 2
        corners = np.array([(dx, dy), (-dx, dy), (-dx, -dy), (dx, -dy)])
        rot = np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
        ax.add_patch(Polygon(corners @ rot.T + c, closed=True, color=_rgba(cube.color), zorder=5))
        hist = self.xy(e.lines[0].points)
        ax.plot(hist[:, 0], hist[:, 1], color=_rgba(e.lines[0].color), lw=1.2, zorder=4)
        return hist

    def _draw_prediction(self, ax: Axes, e: Any) -> list[np.ndarray]:
        paths = []
        for line in e.lines:
            p = self.xy(line.points)
            ax.plot(p[:, 0], p[:, 1], color=PRED_COLOUR, lw=1.3, zorder=8)
            paths.append(p)
        goals = self.xy([s.pose.position for s in e.spheres])
        sizes = np.array([s.size.x for s in e.spheres])
        ax.scatter(
            goals[:, 0],
            goals[:, 1],
            s=30 + 160 * (sizes - 0.5),
            facecolors="none",
            edgecolors="k",
            zorder=10,
        )
        return paths


def _decoded_view(ax: Axes, grid: Any | None, focus: list[np.ndarray]) -> None:
    """The view: the density grid's extent (drawn), else a square around ``focus``."""
    from gneva_model.export.viz import draw_density

    if grid is not None:
        g = grid
        dens = np.frombuffer(g.data, "<f4").reshape(-1, g.column_count)
        x0 = g.pose.position.x + g.cell_size.x / 2
        y0 = g.pose.position.y + g.cell_size.y / 2
        x1 = x0 + g.cell_size.x * (g.column_count - 1)
        y1 = y0 + g.cell_size.y * (dens.shape[0] - 1)
        draw_density(ax, dens, (x0, x1, y0, y1))
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
    elif focus:
        pts = np.concatenate(focus)
        lo, hi = pts.min(0) - 5, pts.max(0) + 5
        half = max(float((hi - lo).max()) / 2, 10.0)
        c = (lo + hi) / 2
        ax.set_xlim(c[0] - half, c[0] + half)
        ax.set_ylim(c[1] - half, c[1] + half)


def render_export_sample(
    path: str | Path, index: int, out_png: str | Path, *, dpi: int = 130
) -> Path:
    """Draw sample ``index`` (0-based, in log-time order) of an export, as decoded from the file.

    Drawn in its target frame (the frame ``gneva viz`` draws in): a check of what Foxglove shows.

    Raises:
        GnevaError: no sample ``index`` in the file.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    by_time: dict[int, dict[str, object]] = {}
    for _name, topic, t, msg in decode_foxglove_mcap(path):
        by_time.setdefault(t, {})[topic] = msg
    times = sorted(by_time)
    if not 0 <= index < len(times):
        raise GnevaError(f"{path}: no sample {index} (the file has {len(times)})")
    msgs: dict[str, Any] = by_time[times[index]]
    tf_msg = msgs[TOPIC_TF]
    q = tf_msg.rotation
    tf = FrameTransform(
        np.array([tf_msg.translation.x, tf_msg.translation.y]), 2 * math.atan2(q.z, q.w)
    )
    fig = Figure(figsize=(5.4, 5.4))
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    scene = _DecodedScene(tf, {e.id: e for e in msgs[TOPIC_SCENE].entities})
    focus = scene.draw(ax)
    _decoded_view(ax, msgs.get(TOPIC_DENSITY), focus)
    ax.set_aspect("equal")
    ax.set_xlabel("x target frame [m]")
    ax.set_ylabel("y target frame [m]")
    sample_id = scene.entities["map"].metadata[0].value
    ax.set_title(f"decoded from {Path(path).name}: {sample_id}", fontsize=7)
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=dpi, bbox_inches="tight")
    return out_png
