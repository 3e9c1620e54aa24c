"""Scene geometry types (lanes, routes, scenes) and the polyline helpers that build them."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from gneva_data.synth.config import HALF_LANE_M

#: Point spacing (m) of the straight and Bezier pieces the scene builders assemble (routes are
#: resampled to ROUTE_STEP_M once placed, see :func:`gneva_data.synth.scenes.build_scene`).
_PIECE_STEP_M = 1.0
#: Bezier handle length as a fraction of the chord (0.39 ~ a circular quarter arc).
_BEZIER_HANDLE = 0.39
#: Samples of a Bezier curve before it is resampled by arc length.
_BEZIER_SAMPLES = 400


@dataclass(frozen=True)
class SynthLane:
    """One lane (lanelet / Argoverse lane) in world coordinates.

    Attributes:
        lane_id: Id unique within its scene.
        centerline_xy: (n, 2) world metres, in the driving direction.
        successors, predecessors: Lane ids within the scene.
        turn_direction: ``NONE`` / ``LEFT`` / ``RIGHT``.
        is_intersection: True for connector lanes (intersection box, ring, ramp junction).
        has_traffic_control: True for lanes ending at a stop line or yield line.
        left_neighbor, right_neighbor: Parallel lanes in the same direction (or None).
        virtual_borders: Borders written as ``virtual`` (else line_thin dashed / solid).
    """

    lane_id: int
    centerline_xy: np.ndarray
    successors: tuple[int, ...] = ()
    predecessors: tuple[int, ...] = ()
    turn_direction: str = "NONE"
    is_intersection: bool = False
    has_traffic_control: bool = False
    left_neighbor: int | None = None
    right_neighbor: int | None = None
    virtual_borders: bool = False


@dataclass(frozen=True)
class SynthRoute:
    """A path a vehicle can take, with the probability of choosing it from its approach.

    Attributes:
        approach: Approach name (where the vehicle enters).
        manoeuvre: ``left`` / ``straight`` / ``right``, ``exit_1..3``, ``keep`` / ``change`` /
            ``merge``.
        exit_name: Exit branch the route ends on (a key of ``SceneGeometry.exits``).
        probability: P(route | approach).
        polyline_xy: (n, 2) world metres, points every ``ROUTE_STEP_M`` by arc length.
        decision_s_m: Arc length where this route separates from the approach's other routes.
        lane_ids: Lanes the route runs on, in order.
    """

    approach: str
    manoeuvre: str
    exit_name: str
    probability: float
    polyline_xy: np.ndarray
    decision_s_m: float
    lane_ids: tuple[int, ...]


@dataclass(frozen=True)
class SceneGeometry:
    """Lanes, routes, exits and pedestrian paths of one scene (world frame)."""

    scene: str
    lanes: tuple[SynthLane, ...]
    routes: tuple[SynthRoute, ...]
    approaches: tuple[str, ...]
    exits: dict[str, np.ndarray]
    crosswalk_paths_xy: tuple[np.ndarray, ...] = ()
    stop_lines_xy: tuple[np.ndarray, ...] = ()
    crosswalk_edges_xy: tuple[np.ndarray, ...] = ()


def _rot(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s], [s, c]])


def resample(xy: np.ndarray, step_m: float) -> np.ndarray:
    """Resample a polyline to points evenly spaced by arc length.

    Args:
        xy: (m, 2) polyline.
        step_m: Largest spacing (m); the spacing is the length divided into equal steps.

    Returns:
        (n, 2) points, the first and the last point kept, n >= 2.
    """
    seg = np.hypot(*np.diff(xy, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    n = max(math.ceil(s[-1] / step_m) + 1, 2)
    t = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(t, s, xy[:, 0]), np.interp(t, s, xy[:, 1])], axis=1)


def _line(p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
    return resample(np.stack([p0, p1]).astype(np.float64), _PIECE_STEP_M)


def _bezier(p0: np.ndarray, h0: np.ndarray, p3: np.ndarray, h3: np.ndarray) -> np.ndarray:
    """Cubic Bezier from p0 (unit heading h0) to p3 (unit heading h3), ~1 m spacing."""
    k = _BEZIER_HANDLE * float(np.hypot(*(p3 - p0)))
    p1, p2 = p0 + k * h0, p3 - k * h3
    t = np.linspace(0.0, 1.0, _BEZIER_SAMPLES)[:, None]
    pts = (1 - t) ** 3 * p0 + 3 * (1 - t) ** 2 * t * p1 + 3 * (1 - t) * t**2 * p2 + t**3 * p3
    return resample(pts, _PIECE_STEP_M)


def _arc(radius_m: float, a0: float, a1: float) -> np.ndarray:
    n = max(int(abs(a1 - a0) * radius_m) + 2, 3)
    a = np.linspace(a0, a1, n)
    return radius_m * np.stack([np.cos(a), np.sin(a)], axis=1)


def _unit(a: float) -> np.ndarray:
    return np.array([math.cos(a), math.sin(a)])


def _right_of(u: np.ndarray) -> np.ndarray:
    return np.array([u[1], -u[0]])


def left_normals(xy: np.ndarray) -> np.ndarray:
    """Unit normals to the left of a polyline's direction (central differences).

    Args:
        xy: (n, 2) polyline.

    Returns:
        (n, 2) unit normals.
    """
    t = np.gradient(xy, axis=0)
    t /= np.maximum(np.hypot(t[:, 0], t[:, 1]), 1e-12)[:, None]
    return np.stack([-t[:, 1], t[:, 0]], axis=1)


def lane_borders(centerline_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Left and right borders of a lane: its centreline offset by half a lane width.

    Args:
        centerline_xy: (n, 2) lane centreline in the driving direction.

    Returns:
        (left, right) borders, (n, 2) each.
    """
    n = left_normals(centerline_xy)
    return centerline_xy + HALF_LANE_M * n, centerline_xy - HALF_LANE_M * n


def _smoothstep(u: np.ndarray) -> np.ndarray:
    u = np.clip(u, 0.0, 1.0)
    return u * u * (3 - 2 * u)


def _concat(parts: list[np.ndarray]) -> np.ndarray:
    out = [parts[0]]
    for p in parts[1:]:
        out.append(p[1:] if np.hypot(*(p[0] - out[-1][-1])) < 1e-6 else p)
    return np.concatenate(out)
