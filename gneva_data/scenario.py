"""World-frame scenarios (what adapters read) and their conversion into target-centric Samples.

An adapter reads raw files into :class:`Scenario` objects (all agents, all steps, world
frame). :func:`build_sample` turns one target of a scenario into a :class:`Sample`: it
orders agents (target first), converts to the target frame, splits history / future and
crops the map. This is the one place where that logic lives, for every dataset.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from gneva_data.errors import SampleError
from gneva_data.maps.vector_map import MapIndex
from gneva_data.sample import FrameTransform, Sample, wrap_angle
from gneva_data.types import MAP_ATTR_NAMES, DatasetName, ScenarioLabel, Split

#: Below this speed (m/s) a heading "from motion" is not trusted and the last one is held.
MIN_SPEED_FOR_HEADING_MPS = 0.5
#: Heading (world frame, rad) of an agent without a given heading that never moves faster than
#: ``MIN_SPEED_FOR_HEADING_MPS`` in the steps it is completed from: the world +x axis.
HEADING_FALLBACK_RAD = 0.0


@dataclass
class Scenario:
    """All agents of one scenario / case in world coordinates.

    Attributes:
        dataset, split, location, scenario_id: identification (strings).
        scenario_label: :class:`ScenarioLabel`.
        track_ids: (A,) str.
        agent_type: (A,) uint8 AgentType codes.
        xy: (A, S, 2) float64 world positions (0 where invalid).
        vel: (A, S, 2) float64 world velocities; NaN where the source gives none.
        heading: (A, S) float64 world yaw; NaN where the source gives none.
        valid: (A, S) bool.
        size: (A, 2) float32 length, width; NaN where unknown.
        timestamps_s: (S,) float64.
        history_steps: H; steps ``[0, H)`` are history, ``[H, S)`` the future.
        target_rows: (N,) int64 rows of ``track_ids`` that are prediction targets.
        source: file the scenario was read from (for error messages / manifest).
    """

    dataset: str
    split: str
    location: str
    scenario_id: str
    scenario_label: ScenarioLabel
    track_ids: np.ndarray
    agent_type: np.ndarray
    xy: np.ndarray
    vel: np.ndarray
    heading: np.ndarray
    valid: np.ndarray
    size: np.ndarray
    timestamps_s: np.ndarray
    history_steps: int
    target_rows: np.ndarray
    source: str = ""

    @property
    def num_steps(self) -> int:
        """S, the number of steps (history and future)."""
        return int(self.xy.shape[1])

    @property
    def future_steps(self) -> int:
        """S − H, the number of future steps (0 for test scenarios)."""
        return self.num_steps - self.history_steps


def _ffill_bfill(values: np.ndarray, known: np.ndarray) -> np.ndarray:
    """Forward- then backward-fill ``values`` (A, S) along axis 1 where ``known`` is False."""
    a, s = values.shape
    idx = np.where(known, np.arange(s)[None, :], -1)
    np.maximum.accumulate(idx, axis=1, out=idx)
    rows = np.arange(a)[:, None]
    out = np.where(idx >= 0, values[rows, np.maximum(idx, 0)], np.nan)
    # backward fill the leading gap with the first known value
    first = np.argmax(known, axis=1)
    has_any: np.ndarray = np.asarray(known.any(axis=1))
    lead = np.isnan(out) & has_any[:, None]
    out = np.where(lead, values[np.arange(a), first][:, None], out)
    return out


def _where_valid(valid: np.ndarray, values: np.ndarray) -> np.ndarray:
    """``np.where(valid, np.nan_to_num(values), 0.0)``, fast when the valid values are finite.

    ``valid`` (A, S) masks the cells of ``values`` (A, S) or (A, S, k) (all k components of a
    cell). nan_to_num is skipped when the values at valid cells are all finite (the usual
    case; other cells become 0 either way).
    """
    mask = valid if values.ndim == valid.ndim else valid[..., None]
    if np.isfinite(values[valid]).all():
        return np.where(mask, values, 0.0)
    return np.where(mask, np.nan_to_num(values), 0.0)


def _complete_steps(
    xy: np.ndarray,
    vel: np.ndarray,
    heading: np.ndarray,
    valid: np.ndarray,
    timestamps_s: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Velocities and headings completed from the given steps only.

    See :func:`complete_kinematics`; returns new (A, S, 2) and (A, S) arrays.
    """
    vel_nan = np.isnan(vel)
    need_vel = (vel_nan[..., 0] | vel_nan[..., 1]) & valid
    if need_vel.any():
        dt = np.diff(timestamps_s)
        dt = np.where(dt > 0, dt, np.nan)
        d = np.diff(xy, axis=1) / dt[None, :, None]
        both = valid[:, 1:] & valid[:, :-1]
        d[~both] = np.nan
        a, s = valid.shape
        # backward difference where known, else forward difference, else 0
        fd = np.empty((a, s, 2), dtype=np.float64)
        fd[:, 0] = np.nan
        fd[:, 1:] = d
        head = fd[:, :-1]  # view: steps with a forward difference d[:, t]
        no_back = np.isnan(head)
        head[no_back] = d[no_back]
        fd[np.isnan(fd)] = 0.0
        vel = np.where(need_vel[..., None], fd, vel)
    vel = _where_valid(valid, vel)
    need_heading = np.isnan(heading) & valid
    if need_heading.any():
        vx, vy = vel[..., 0], vel[..., 1]
        speed = np.hypot(vx, vy)
        motion = np.arctan2(vy, vx)
        trusted = valid & (speed > MIN_SPEED_FOR_HEADING_MPS)
        filled = _ffill_bfill(np.where(trusted, motion, np.nan), trusted)
        filled = np.where(np.isnan(filled), HEADING_FALLBACK_RAD, filled)
        heading = np.where(need_heading, filled, heading)
    heading = _where_valid(valid, heading)
    return vel, heading


def complete_kinematics(sc: Scenario, future_rows: np.ndarray | None = None) -> None:
    """Fill missing velocities and headings of ``sc`` in place, causally.

    Velocities come from finite differences, headings from motion; nothing at a history step
    depends on a future step.

    The history (steps ``[0, H)``) is completed from the history alone; the future (steps
    ``[H, S)``) from all steps (the future's own derived fields may use the future). Within
    each part: velocities are the backward difference between consecutive valid steps (the
    forward difference at an agent's first valid step, 0 for a single valid step); headings
    are ``atan2(vy, vx)`` where speed exceeds ``MIN_SPEED_FOR_HEADING_MPS``, otherwise the
    nearest trusted heading of the same agent (held forward, then backward), and
    ``HEADING_FALLBACK_RAD`` (0: the world +x axis) for an agent that does not move. So a
    target standing still through its history gets its frame heading from the given ``psi``,
    else its last motion heading in the history, else 0 — never from later steps
    (docs/datasets: "Causal features").

    Args:
        sc: The scenario (``vel`` / ``heading`` are replaced).
        future_rows: Agent rows whose future steps are completed (default: all). A sample
            holds only its target's future, so :func:`build_samples` completes the target rows
            only; other rows keep their future cells as the source gave them.
    """
    h = sc.history_steps
    if not 0 < h < sc.num_steps:
        sc.vel, sc.heading = _complete_steps(sc.xy, sc.vel, sc.heading, sc.valid, sc.timestamps_s)
        return
    rows = np.arange(sc.xy.shape[0]) if future_rows is None else np.asarray(future_rows)
    vel, heading = sc.vel.copy(), sc.heading.copy()
    if rows.size:
        fut_vel, fut_heading = _complete_steps(
            sc.xy[rows], sc.vel[rows], sc.heading[rows], sc.valid[rows], sc.timestamps_s
        )
        vel[rows, h:] = fut_vel[:, h:]
        heading[rows, h:] = fut_heading[:, h:]
    vel[:, :h], heading[:, :h] = _complete_steps(
        sc.xy[:, :h], sc.vel[:, :h], sc.heading[:, :h], sc.valid[:, :h], sc.timestamps_s[:h]
    )
    sc.vel, sc.heading = vel, heading


def sample_id_for(dataset: str, split: str, location: str, scenario_id: str, track_id: str) -> str:
    """The sample id ``{dataset}/{split}/{location}/{scenario_id}/{track_id}``."""
    return f"{dataset}/{split}/{location}/{scenario_id}/{track_id}"


def build_sample(sc: Scenario, target_row: int, index: MapIndex | None, radius_m: float) -> Sample:
    """Target-centric :class:`Sample` for agent ``target_row`` of ``sc``.

    Agents kept: the target (row 0), then every other agent observed at least once in the
    history, in their scenario order. Call :func:`complete_kinematics` on ``sc`` first.

    Raises:
        SampleError: the scenario's dataset or split is not a :class:`DatasetName` /
            :class:`Split` value, or the target is not observed at the last history step.
    """
    try:
        dataset, split = DatasetName(sc.dataset), Split(sc.split)
    except ValueError as e:  # "'dev' is not a valid Split"
        raise SampleError(f"{sc.source}: scenario {sc.scenario_id}: {e}") from None
    h = sc.history_steps
    if not sc.valid[target_row, h - 1]:
        raise SampleError(
            f"{sc.source}: scenario {sc.scenario_id}: target {sc.track_ids[target_row]} "
            f"is not observed at the last history step {h}"
        )
    others = np.flatnonzero(sc.valid[:, :h].any(axis=1))
    others = others[others != target_row]
    rows = np.concatenate([[target_row], others]).astype(np.int64)
    tf = FrameTransform(
        sc.xy[target_row, h - 1].astype(np.float64), float(sc.heading[target_row, h - 1])
    )
    valid_h = sc.valid[rows, :h]
    xy = np.where(valid_h[..., None], tf.points_to_target(sc.xy[rows, :h]), 0.0)
    xy[0, -1] = 0.0  # exact origin (removes rounding noise)
    vel = np.where(valid_h[..., None], tf.vectors_to_target(sc.vel[rows, :h]), 0.0)
    heading = np.where(valid_h, tf.heading_to_target(sc.heading[rows, :h]), 0.0)

    fut_xy = fut_vel = fut_heading = fut_valid = None
    if sc.future_steps > 0:
        fv = sc.valid[target_row, h:]
        fut_xy = np.where(fv[:, None], tf.points_to_target(sc.xy[target_row, h:]), 0.0).astype(
            np.float32
        )
        fut_vel = np.where(fv[:, None], tf.vectors_to_target(sc.vel[target_row, h:]), 0.0).astype(
            np.float32
        )
        fut_heading = np.where(fv, tf.heading_to_target(sc.heading[target_row, h:]), 0.0).astype(
            np.float32
        )
        fut_valid = fv.copy()

    if index is not None and radius_m > 0:
        crop = index.crop(tf.origin_xy, radius_m)
        map_points = tf.points_to_target(crop.points_xy).astype(np.float32)
        map_offsets, map_type, map_attrs, map_ids = (
            crop.offsets,
            crop.types,
            crop.attrs,
            crop.polyline_ids,
        )
    else:
        map_points = np.zeros((0, 2), np.float32)
        map_offsets = np.zeros(1, np.int32)
        map_type = np.zeros(0, np.uint8)
        map_attrs = np.zeros((0, len(MAP_ATTR_NAMES)), np.float32)
        map_ids = np.zeros(0, np.int64)

    track_id = str(sc.track_ids[target_row])
    return Sample(
        sample_id=sample_id_for(sc.dataset, sc.split, sc.location, sc.scenario_id, track_id),
        dataset=dataset,
        split=split,
        location=sc.location,
        scenario_id=sc.scenario_id,
        scenario_label=sc.scenario_label,
        agent_xy=xy.astype(np.float32),
        agent_vel=vel.astype(np.float32),
        agent_heading=heading.astype(np.float32),
        agent_valid=valid_h.copy(),
        agent_type=sc.agent_type[rows].astype(np.uint8),
        agent_size=sc.size[rows].astype(np.float32),
        agent_track_id=np.asarray(sc.track_ids[rows]).astype(str),
        target_future_xy=fut_xy,
        target_future_vel=fut_vel,
        target_future_heading=fut_heading,
        target_future_valid=fut_valid,
        map_points=map_points,
        map_offsets=map_offsets.astype(np.int32),
        map_type=map_type.astype(np.uint8),
        map_attrs=map_attrs.astype(np.float32),
        map_element_id=map_ids.astype(np.int64),
        origin_xy=tf.origin_xy,
        heading_rad=tf.heading_rad,
        map_radius_m=float(radius_m),
        timestamps_s=sc.timestamps_s.astype(np.float64).copy(),
    )


def build_samples(sc: Scenario, index: MapIndex | None, radius_m: float) -> list[Sample]:
    """One Sample per target of ``sc`` (after filling kinematics; futures of the targets only).

    The same samples, bit for bit, as :func:`build_sample` for each target in turn (checked in
    tests/gneva_data/test_scenario.py), computed for all targets at once: the frame transforms
    of the history and the future run as one batched ``matmul`` (the same ``(steps, 2) @ (2,
    2)`` product per agent and target as :class:`FrameTransform`), only the map crop is
    transformed per target. The first target not observed at the last history step rejects
    the scenario, as with :func:`build_sample`.
    """
    complete_kinematics(sc, future_rows=sc.target_rows)
    targets = np.asarray(sc.target_rows, dtype=np.int64).reshape(-1)
    if targets.size == 0:
        return []
    try:
        dataset, split = DatasetName(sc.dataset), Split(sc.split)
    except ValueError as e:  # "'dev' is not a valid Split"
        raise SampleError(f"{sc.source}: scenario {sc.scenario_id}: {e}") from None
    h = sc.history_steps
    unseen = np.flatnonzero(~sc.valid[targets, h - 1])
    if unseen.size:
        raise SampleError(
            f"{sc.source}: scenario {sc.scenario_id}: target {sc.track_ids[targets[unseen[0]]]} "
            f"is not observed at the last history step {h}"
        )
    batch = _TargetBatch.of(sc, targets)
    hist = _history_in_target_frames(sc, batch)
    fut = _future_in_target_frames(sc, batch) if sc.future_steps > 0 else None
    track_ids = np.asarray(sc.track_ids[batch.rows]).astype(str)  # same rows: same width
    agent_type = sc.agent_type[batch.rows].astype(np.uint8)
    agent_size = sc.size[batch.rows].astype(np.float32)
    timestamps = sc.timestamps_s.astype(np.float64)
    out: list[Sample] = []
    for i, target in enumerate(targets.tolist()):
        origin, rot = batch.origins[i].copy(), batch.rotations[i]
        m_points, m_offsets, m_type, m_attrs, m_ids = _map_in_target_frame(
            index, radius_m, origin, rot
        )
        track_id = str(sc.track_ids[target])
        out.append(
            Sample(
                sample_id=sample_id_for(
                    sc.dataset, sc.split, sc.location, sc.scenario_id, track_id
                ),
                dataset=dataset,
                split=split,
                location=sc.location,
                scenario_id=sc.scenario_id,
                scenario_label=sc.scenario_label,
                agent_xy=hist[0][i],
                agent_vel=hist[1][i],
                agent_heading=hist[2][i],
                agent_valid=hist[3][i],
                agent_type=agent_type[i],
                agent_size=agent_size[i],
                agent_track_id=track_ids[i],
                target_future_xy=None if fut is None else fut[0][i],
                target_future_vel=None if fut is None else fut[1][i],
                target_future_heading=None if fut is None else fut[2][i],
                target_future_valid=None if fut is None else fut[3][i],
                map_points=m_points,
                map_offsets=m_offsets,
                map_type=m_type,
                map_attrs=m_attrs,
                map_element_id=m_ids,
                origin_xy=origin,
                heading_rad=float(batch.headings[i]),
                map_radius_m=float(radius_m),
                timestamps_s=timestamps.copy(),
            )
        )
    return out


@dataclass(frozen=True)
class _TargetBatch:
    """The agents and frames of all targets of one scenario (N targets, M agents each).

    Attributes:
        rows: (N, M) int64 scenario rows of each sample's agents: the target, then every
            other agent observed in the history, in scenario order (as :func:`build_sample`).
        origins: (N, 2) float64 world position of each target at step H.
        headings: (N,) float64 world yaw of each target at step H.
        rotations: (N, 2, 2) float64 world → target rotation (:class:`FrameTransform`'s).
    """

    rows: np.ndarray
    origins: np.ndarray
    headings: np.ndarray
    rotations: np.ndarray

    @classmethod
    def of(cls, sc: Scenario, targets: np.ndarray) -> _TargetBatch:
        """The batch of ``targets`` (each observed at the last history step)."""
        h = sc.history_steps
        observed = np.flatnonzero(sc.valid[:, :h].any(axis=1))
        first = np.searchsorted(observed, targets)  # each target is observed (at H)
        rest = np.arange(observed.size - 1)[None, :]
        order = np.concatenate([first[:, None], rest + (rest >= first[:, None])], axis=1)
        headings = sc.heading[targets, h - 1].astype(np.float64)
        rotations = np.empty((targets.size, 2, 2), dtype=np.float64)
        for i, yaw in enumerate(headings.tolist()):  # as FrameTransform: math.cos / math.sin
            c, s = math.cos(yaw), math.sin(yaw)
            rotations[i] = ((c, -s), (s, c))
        return cls(
            rows=observed[order].astype(np.int64),
            origins=sc.xy[targets, h - 1].astype(np.float64),
            headings=headings,
            rotations=rotations,
        )


def _history_in_target_frames(
    sc: Scenario, b: _TargetBatch
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(N, M, H, 2) xy, vel, (N, M, H) heading float32 and valid of every sample's history."""
    h = sc.history_steps
    valid = sc.valid[:, :h][b.rows]
    rot = b.rotations[:, None]  # (N, 1, 2, 2): the same (H, 2) @ (2, 2) per agent
    xy = (np.asarray(sc.xy[:, :h], dtype=np.float64)[b.rows] - b.origins[:, None, None]) @ rot
    xy = np.where(valid[..., None], xy, 0.0)
    xy[:, 0, -1] = 0.0  # exact origin (removes rounding noise)
    vel = np.asarray(sc.vel[:, :h], dtype=np.float64)[b.rows] @ rot
    vel = np.where(valid[..., None], vel, 0.0)
    yaw = wrap_angle(
        np.asarray(sc.heading[:, :h], dtype=np.float64)[b.rows] - b.headings[:, None, None]
    )
    yaw = np.where(valid, yaw, 0.0)
    return xy.astype(np.float32), vel.astype(np.float32), yaw.astype(np.float32), valid


def _future_in_target_frames(
    sc: Scenario, b: _TargetBatch
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(N, T, 2) xy, vel, (N, T) heading float32 and valid of every target's future."""
    h, targets = sc.history_steps, b.rows[:, 0]
    fv = sc.valid[targets, h:]
    xy = (np.asarray(sc.xy[targets, h:], dtype=np.float64) - b.origins[:, None]) @ b.rotations
    vel = np.asarray(sc.vel[targets, h:], dtype=np.float64) @ b.rotations
    yaw = wrap_angle(np.asarray(sc.heading[targets, h:], dtype=np.float64) - b.headings[:, None])
    return (
        np.where(fv[..., None], xy, 0.0).astype(np.float32),
        np.where(fv[..., None], vel, 0.0).astype(np.float32),
        np.where(fv, yaw, 0.0).astype(np.float32),
        fv,
    )


def _map_in_target_frame(
    index: MapIndex | None, radius_m: float, origin: np.ndarray, rot: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Points (float32, target frame), offsets, types, attrs, ids of the crop around ``origin``."""
    if index is None or radius_m <= 0:
        return (
            np.zeros((0, 2), np.float32),
            np.zeros(1, np.int32),
            np.zeros(0, np.uint8),
            np.zeros((0, len(MAP_ATTR_NAMES)), np.float32),
            np.zeros(0, np.int64),
        )
    crop = index.crop(origin, radius_m)  # the caller's own arrays: no second copy below
    points = ((np.asarray(crop.points_xy, dtype=np.float64) - origin) @ rot).astype(np.float32)
    return (
        points,
        crop.offsets.astype(np.int32, copy=False),
        crop.types.astype(np.uint8, copy=False),
        crop.attrs.astype(np.float32, copy=False),
        crop.polyline_ids.astype(np.int64, copy=False),
    )
