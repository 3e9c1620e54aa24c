"""Seeded synthetic traffic written in the real INTERACTION and Argoverse 1 raw formats.

The generated files are read by the same adapters as the real releases
(:class:`~gneva_data.sources.interaction.InteractionAdapter`,
:class:`~gneva_data.sources.argoverse1.Argoverse1Adapter`), with a *known* ground truth: the
probability of each exit per approach, the exit lane polylines, and the exit every vehicle took
(:class:`SynthManifest`, also written as ``synth_truth.json``).

Scenes (world frame, metres, lanes 3.5 m wide, right-hand traffic):

* ``roundabout``: a one-lane ring (radius 20 m, counter-clockwise) with 4 two-way arms;
  a vehicle takes exit 1 / 2 / 3 (right / straight / left) with configured probabilities.
* ``intersection``: a four-way intersection, 4 approaches, each with left / straight / right
  connector lanes (probabilities 0.25 / 0.5 / 0.25 by default), stop lines and crosswalks
  (pedestrians walk on them).
* ``merge``: a two-lane main road with an on-ramp and an acceleration lane; ramp vehicles merge
  into the right lane, main-road vehicles keep their lane or change lane with known probabilities.

Traffic: each vehicle follows a route polyline (lane centrelines, or a smooth lane-change blend
between two parallel lanes) by arc-length integration at 10 Hz. Its speed tends to its desired
speed (normal, default N(10, 1.5) m/s) but not above a curvature limit looked up ahead
(lateral acceleration <= 2 m/s^2), with bounded acceleration / deceleration, and keeps a gap
to the vehicle ahead (same approach queue, and any same-direction vehicle ahead within 40 m,
e.g. on the ring or after a merge). Crossing traffic is not modelled (no yielding, no signals),
so paths that cross or merge at an angle can come close. A small AR(1) lateral offset is
added. Everything is drawn from ``numpy.random.default_rng`` seeded by the caller: the same
seed gives identical bytes.

Writers:

* :func:`write_interaction` — ``maps/<LOCATION>.osm`` (lat/lon by inverting the INTERACTION
  projection: UTM zone 31, minus the projection of lat 0 / lon 0, as
  :func:`gneva_data.maps.lanelet2.project_latlon`) and ``.osm_xy``, raw recordings
  ``recorded_trackfiles/<LOCATION>/{vehicle,pedestrian}_tracks_000.csv`` and case files
  ``train/<LOCATION>_train.csv`` / ``val/<LOCATION>_val.csv`` cut like the devkit.
* :func:`write_argoverse1` — ``{train,val,test_obs}/data/<id>.csv`` and
  ``map_files/pruned_argoverse_SYN_10000_vector_map.xml`` (city ``SYN``; the three scenes sit
  side by side in that one city map).
"""

from __future__ import annotations

import io
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
from pyproj import Transformer

from gneva_data.errors import ConfigError

LANE_WIDTH_M = 3.5
HALF_LANE_M = LANE_WIDTH_M / 2.0
DT_S = 0.1
ROUTE_STEP_M = 0.5
SCENES: tuple[str, ...] = ("roundabout", "intersection", "merge")
#: INTERACTION-like location name of each scene (carries the scenario label word).
INTERACTION_LOCATIONS: dict[str, str] = {
    "roundabout": "SY_SYN_Roundabout_RA",
    "intersection": "SY_SYN_Intersection_IX",
    "merge": "SY_SYN_Merging_MG",
}
ARGOVERSE_CITY = "SYN"
ARGOVERSE_MAP_NAME = f"pruned_argoverse_{ARGOVERSE_CITY}_10000_vector_map.xml"
#: Scene placement (origin x, y in m; rotation in rad) in the INTERACTION location frames.
#: Each location has its own frame (like the real data, all near 1000 m), rotated so that the
#: scenes do not overlap when a location is read with another location's map.
INTERACTION_PLACEMENT: dict[str, tuple[float, float, float]] = {
    "roundabout": (1000.0, 1000.0, 0.0),
    "intersection": (1000.0, 1000.0, math.pi / 4),
    "merge": (880.0, 920.0, math.pi / 9),
}
#: Scene placement in the Argoverse city ``SYN`` (side by side, 1 km apart).
ARGOVERSE_PLACEMENT: dict[str, tuple[float, float, float]] = {
    "roundabout": (1000.0, 1000.0, 0.0),
    "intersection": (2000.0, 1000.0, 0.0),
    "merge": (2900.0, 1000.0, 0.0),
}
_ARGOVERSE_SPLITS: tuple[tuple[str, str, float], ...] = (
    ("train", "train", 0.7),
    ("val", "val", 0.15),
    ("test", "test_obs", 0.15),
)
_AV_TRACK_ID = "00000000-0000-0000-0000-000000000000"
_AGO_BASE_TIMESTAMP_S = 315_969_000.0


# ============================================================================ configuration
@dataclass(frozen=True)
class SynthConfig:
    """Traffic parameters (probabilities are per approach and must sum to 1).

    Attributes:
        intersection_turn_probs: P(left), P(straight), P(right) at each intersection approach.
        roundabout_exit_probs: P(exit 1), P(exit 2), P(exit 3) (1 = first exit counter-clockwise,
            i.e. a right turn).
        merge_change_probs: P(lane change) for main-road vehicles in the left / right lane
            (ramp vehicles always merge into the right lane).
        speed_mean_mps, speed_std_mps: desired speed distribution (clipped to mean +- 3 std,
            at least 3 m/s).
        lateral_accel_mps2: curvature speed limit, v <= sqrt(a / kappa).
        accel_mps2, decel_mps2: bounds of longitudinal acceleration / deceleration.
        lateral_noise_m: standard deviation of the AR(1) lateral offset.
        headway_s: minimum gap between two spawns on one approach (plus an exponential gap).
    """

    intersection_turn_probs: tuple[float, float, float] = (0.25, 0.5, 0.25)
    roundabout_exit_probs: tuple[float, float, float] = (0.3, 0.45, 0.25)
    merge_change_probs: tuple[float, float] = (0.25, 0.3)
    speed_mean_mps: float = 10.0
    speed_std_mps: float = 1.5
    lateral_accel_mps2: float = 2.0
    accel_mps2: float = 1.5
    decel_mps2: float = 3.0
    lateral_noise_m: float = 0.1
    headway_s: float = 4.0

    def validate(self) -> None:
        """Raise :class:`ConfigError` when a probability vector is not a distribution."""
        for name in ("intersection_turn_probs", "roundabout_exit_probs"):
            p = np.asarray(getattr(self, name), np.float64)
            if p.shape != (3,) or (p < 0).any() or abs(p.sum() - 1.0) > 1e-9:
                raise ConfigError(
                    f"SynthConfig.{name}: expected 3 probabilities >= 0 summing to 1, "
                    f"found {p.tolist()}"
                )
        q = np.asarray(self.merge_change_probs, np.float64)
        if q.shape != (2,) or (q < 0).any() or (q > 1).any():
            raise ConfigError(
                f"SynthConfig.merge_change_probs: expected 2 probabilities in [0, 1], "
                f"found {q.tolist()}"
            )
        if self.speed_mean_mps <= 0 or self.speed_std_mps < 0:
            raise ConfigError(
                "SynthConfig: speed_mean_mps must be > 0 and speed_std_mps >= 0, found "
                f"{self.speed_mean_mps}, {self.speed_std_mps}"
            )


# ============================================================================ geometry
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
    """(m, 2) polyline → points every ``step_m`` by arc length (last point kept)."""
    seg = np.hypot(*np.diff(xy, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    n = max(math.ceil(s[-1] / step_m) + 1, 2)
    t = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(t, s, xy[:, 0]), np.interp(t, s, xy[:, 1])], axis=1)


def _line(p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
    return resample(np.stack([p0, p1]).astype(np.float64), 1.0)


def _bezier(p0: np.ndarray, h0: np.ndarray, p3: np.ndarray, h3: np.ndarray) -> np.ndarray:
    """Cubic Bezier from p0 (unit heading h0) to p3 (unit heading h3), ~1 m spacing."""
    k = 0.39 * float(np.hypot(*(p3 - p0)))
    p1, p2 = p0 + k * h0, p3 - k * h3
    t = np.linspace(0.0, 1.0, 400)[:, None]
    pts = (1 - t) ** 3 * p0 + 3 * (1 - t) ** 2 * t * p1 + 3 * (1 - t) * t**2 * p2 + t**3 * p3
    return resample(pts, 1.0)


def _arc(radius_m: float, a0: float, a1: float) -> np.ndarray:
    n = max(int(abs(a1 - a0) * radius_m) + 2, 3)
    a = np.linspace(a0, a1, n)
    return radius_m * np.stack([np.cos(a), np.sin(a)], axis=1)


def _unit(a: float) -> np.ndarray:
    return np.array([math.cos(a), math.sin(a)])


def _right_of(u: np.ndarray) -> np.ndarray:
    return np.array([u[1], -u[0]])


def left_normals(xy: np.ndarray) -> np.ndarray:
    """(n, 2) unit normals to the left of a polyline's direction (central differences)."""
    t = np.gradient(xy, axis=0)
    t /= np.maximum(np.hypot(t[:, 0], t[:, 1]), 1e-12)[:, None]
    return np.stack([-t[:, 1], t[:, 0]], axis=1)


def lane_borders(centerline_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Left and right borders (n, 2) of a lane: its centreline offset by half a lane width."""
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


def _intersection_local(cfg: SynthConfig) -> tuple[list[SynthLane], list[SynthRoute], dict]:
    arm_len, box = 70.0, 14.0
    names = ("E", "N", "W", "S")
    dirs = [_unit(k * math.pi / 2) for k in range(4)]
    lanes: dict[int, SynthLane] = {}
    inbound: dict[int, np.ndarray] = {}
    outbound: dict[int, np.ndarray] = {}
    for k, d in enumerate(dirs):
        u = -d
        r_in = _right_of(u)
        inbound[k] = _line(arm_len * d + HALF_LANE_M * r_in, box * d + HALF_LANE_M * r_in)
        outbound[k] = _line(box * d - HALF_LANE_M * r_in, arm_len * d - HALF_LANE_M * r_in)
    probs = dict(zip(("left", "straight", "right"), cfg.intersection_turn_probs, strict=True))
    routes: list[SynthRoute] = []
    succ: dict[int, list[int]] = {10 + k: [] for k in range(4)}
    pred: dict[int, list[int]] = {20 + k: [] for k in range(4)}
    for k, d in enumerate(dirs):
        u = -d
        for m, (man, exit_k) in enumerate(
            (("left", (k + 3) % 4), ("straight", (k + 2) % 4), ("right", (k + 1) % 4))
        ):
            # exit arm: right turn → outward direction = right of u
            p0, p3 = inbound[k][-1], outbound[exit_k][0]
            h3 = dirs[exit_k]
            conn = _line(p0, p3) if man == "straight" else _bezier(p0, u, p3, h3)
            cid = 100 + 10 * k + m
            lanes[cid] = SynthLane(
                cid,
                conn,
                successors=(20 + exit_k,),
                predecessors=(10 + k,),
                turn_direction={"left": "LEFT", "right": "RIGHT"}.get(man, "NONE"),
                is_intersection=True,
                has_traffic_control=True,
                virtual_borders=True,
            )
            succ[10 + k].append(cid)
            pred[20 + exit_k].append(cid)
            routes.append(
                SynthRoute(
                    approach=f"from_{names[k]}",
                    manoeuvre=man,
                    exit_name=f"exit_{names[exit_k]}",
                    probability=float(probs[man]),
                    polyline_xy=_concat([inbound[k], conn, outbound[exit_k]]),
                    decision_s_m=arm_len - box,
                    lane_ids=(10 + k, cid, 20 + exit_k),
                )
            )
    # check exit arms: right of u for the right turn
    for k in range(4):
        assert np.allclose(dirs[(k + 1) % 4], _right_of(-dirs[k]))
        lanes[10 + k] = SynthLane(
            10 + k, inbound[k], successors=tuple(succ[10 + k]), has_traffic_control=True
        )
        lanes[20 + k] = SynthLane(20 + k, outbound[k], predecessors=tuple(pred[20 + k]))
    extras: dict[str, Any] = {"exits": {f"exit_{names[k]}": outbound[k] for k in range(4)}}
    # stop lines across the inbound lanes; crosswalks across each arm (12 m from the centre)
    stops, edges, paths = [], [], []
    for d in dirs:
        r_in = _right_of(-d)
        stops.append(np.stack([box * d, box * d + LANE_WIDTH_M * r_in]))
        for dist in (10.5, 13.0):
            edges.append(np.stack([dist * d - 5.0 * r_in, dist * d + 5.0 * r_in]))
        paths.append(np.stack([11.75 * d - 6.0 * r_in, 11.75 * d + 6.0 * r_in]))
    extras.update(stops=stops, edges=edges, paths=paths)
    return [lanes[i] for i in sorted(lanes)], routes, extras


def _roundabout_local(cfg: SynthConfig) -> tuple[list[SynthLane], list[SynthRoute], dict]:
    ring_r, arm_end, arm_len, delta = 20.0, 34.0, 90.0, math.radians(25.0)
    names = ("E", "N", "W", "S")
    theta = [k * math.pi / 2 for k in range(4)]
    lanes: dict[int, SynthLane] = {}
    inbound, outbound, entry, exit_c, at_arm, between = {}, {}, {}, {}, {}, {}
    for k, th in enumerate(theta):
        d = _unit(th)
        r_in = _right_of(-d)
        inbound[k] = _line(arm_len * d + HALF_LANE_M * r_in, arm_end * d + HALF_LANE_M * r_in)
        outbound[k] = _line(arm_end * d - HALF_LANE_M * r_in, arm_len * d - HALF_LANE_M * r_in)
        a_in, a_out = th + delta, th - delta
        entry[k] = _bezier(inbound[k][-1], -d, ring_r * _unit(a_in), _unit(a_in + math.pi / 2))
        exit_c[k] = _bezier(ring_r * _unit(a_out), _unit(a_out + math.pi / 2), outbound[k][0], d)
        at_arm[k] = _arc(ring_r, th - delta, th + delta)
        between[k] = _arc(ring_r, th + delta, th + math.pi / 2 - delta)
    for k in range(4):
        nk = (k + 1) % 4
        lanes[10 + k] = SynthLane(
            10 + k, inbound[k], successors=(30 + k,), has_traffic_control=True
        )
        lanes[20 + k] = SynthLane(20 + k, outbound[k], predecessors=(40 + k,))
        lanes[30 + k] = SynthLane(  # entry connector, ends on the ring after at_arm k
            30 + k, entry[k], successors=(60 + k,), predecessors=(10 + k,),
            turn_direction="RIGHT", is_intersection=True, virtual_borders=True,
        )  # fmt: skip
        lanes[40 + k] = SynthLane(  # exit connector, leaves the ring before at_arm k
            40 + k, exit_c[k], successors=(20 + k,), predecessors=(60 + (k + 3) % 4,),
            turn_direction="RIGHT", is_intersection=True, virtual_borders=True,
        )  # fmt: skip
        lanes[50 + k] = SynthLane(
            50 + k, at_arm[k], successors=(60 + k,), predecessors=(60 + (k + 3) % 4,),
            is_intersection=True, virtual_borders=True,
        )  # fmt: skip
        lanes[60 + k] = SynthLane(
            60 + k, between[k], successors=(50 + nk, 40 + nk), predecessors=(50 + k, 30 + k),
            is_intersection=True, virtual_borders=True,
        )  # fmt: skip
    routes: list[SynthRoute] = []
    for k in range(4):
        for n in (1, 2, 3):
            e = (k + n) % 4
            parts, ids = [inbound[k], entry[k], between[k]], [10 + k, 30 + k, 60 + k]
            for j in range(1, n):
                a = (k + j) % 4
                parts += [at_arm[a], between[a]]
                ids += [50 + a, 60 + a]
            parts += [exit_c[e], outbound[e]]
            ids += [40 + e, 20 + e]
            routes.append(
                SynthRoute(
                    approach=f"from_{names[k]}",
                    manoeuvre=f"exit_{n}",
                    exit_name=f"exit_{names[e]}",
                    probability=float(cfg.roundabout_exit_probs[n - 1]),
                    polyline_xy=_concat(parts),
                    decision_s_m=arm_len - arm_end,
                    lane_ids=tuple(ids),
                )
            )
    extras = {"exits": {f"exit_{names[k]}": outbound[k] for k in range(4)}}
    return [lanes[i] for i in sorted(lanes)], routes, extras


def _merge_local(cfg: SynthConfig) -> tuple[list[SynthLane], list[SynthRoute], dict]:
    x_up, x_mid, x_down, x_end = 0.0, 100.0, 170.0, 260.0
    y_l, y_r, y_acc = HALF_LANE_M, -HALF_LANE_M, -3 * HALF_LANE_M
    blend0, blend1 = 110.0, 160.0

    def hline(y: float, x0: float, x1: float) -> np.ndarray:
        return _line(np.array([x0, y]), np.array([x1, y]))

    ramp = _bezier(
        np.array([10.0, -40.0]), _unit(math.atan2(1.0, 3.0)), np.array([x_mid, y_acc]), _unit(0.0)
    )
    lanes = [
        SynthLane(1, hline(y_l, x_up, x_mid), successors=(3,), right_neighbor=2),
        SynthLane(2, hline(y_r, x_up, x_mid), successors=(4,), left_neighbor=1),
        SynthLane(3, hline(y_l, x_mid, x_down), (6,), (1,), right_neighbor=4),
        SynthLane(4, hline(y_r, x_mid, x_down), (7,), (2,), left_neighbor=3, right_neighbor=5),
        SynthLane(5, hline(y_acc, x_mid, x_down), (), (8,), left_neighbor=4),
        SynthLane(6, hline(y_l, x_down, x_end), (), (3,), right_neighbor=7),
        SynthLane(7, hline(y_r, x_down, x_end), (), (4,), left_neighbor=6),
        SynthLane(8, ramp, (5,), (), turn_direction="NONE", is_intersection=True),
    ]

    def blend(y0: float, y1: float) -> np.ndarray:
        x = np.arange(x_mid, x_end + 1e-9, ROUTE_STEP_M)
        return np.stack([x, y0 + (y1 - y0) * _smoothstep((x - blend0) / (blend1 - blend0))], 1)

    p_l, p_r = cfg.merge_change_probs
    up_l, up_r = hline(y_l, x_up, x_mid), hline(y_r, x_up, x_mid)
    ramp_len = float(np.hypot(*np.diff(ramp, axis=0).T).sum())
    routes = [
        SynthRoute("main_left", "keep", "left_lane", 1.0 - p_l,
                   _concat([up_l, blend(y_l, y_l)]), blend0, (1, 3, 6)),
        SynthRoute("main_left", "change", "right_lane", p_l,
                   _concat([up_l, blend(y_l, y_r)]), blend0, (1, 3, 4, 7)),
        SynthRoute("main_right", "keep", "right_lane", 1.0 - p_r,
                   _concat([up_r, blend(y_r, y_r)]), blend0, (2, 4, 7)),
        SynthRoute("main_right", "change", "left_lane", p_r,
                   _concat([up_r, blend(y_r, y_l)]), blend0, (2, 4, 3, 6)),
        SynthRoute("ramp", "merge", "right_lane", 1.0,
                   _concat([ramp, blend(y_acc, y_r)]), ramp_len + blend0 - x_mid, (8, 5, 4, 7)),
    ]  # fmt: skip
    routes = [r for r in routes if r.probability > 0]
    extras = {"exits": {"left_lane": lanes[5].centerline_xy, "right_lane": lanes[6].centerline_xy}}
    return lanes, routes, extras


_BUILDERS = {
    "roundabout": _roundabout_local,
    "intersection": _intersection_local,
    "merge": _merge_local,
}


def build_scene(
    scene: str,
    origin_xy: tuple[float, float],
    rotation_rad: float = 0.0,
    config: SynthConfig | None = None,
) -> SceneGeometry:
    """Geometry of ``scene`` placed at ``origin_xy`` (world metres), rotated by ``rotation_rad``.

    Raises:
        ConfigError: unknown scene name or invalid configuration.
    """
    cfg = config or SynthConfig()
    cfg.validate()
    if scene not in _BUILDERS:
        raise ConfigError(f"unknown synthetic scene {scene!r}; expected one of {list(SCENES)}")
    lanes, routes, extras = _BUILDERS[scene](cfg)
    rot, org = _rot(rotation_rad), np.asarray(origin_xy, np.float64)

    def tf(xy: np.ndarray) -> np.ndarray:
        return np.asarray(xy, np.float64) @ rot.T + org

    w_lanes = tuple(
        SynthLane(**{**ln.__dict__, "centerline_xy": tf(ln.centerline_xy)}) for ln in lanes
    )
    w_routes = tuple(
        SynthRoute(**{**r.__dict__, "polyline_xy": resample(tf(r.polyline_xy), ROUTE_STEP_M)})
        for r in routes
    )
    approaches = tuple(dict.fromkeys(r.approach for r in routes))
    return SceneGeometry(
        scene=scene,
        lanes=w_lanes,
        routes=w_routes,
        approaches=approaches,
        exits={k: tf(v) for k, v in extras["exits"].items()},
        crosswalk_paths_xy=tuple(tf(p) for p in extras.get("paths", ())),
        stop_lines_xy=tuple(tf(p) for p in extras.get("stops", ())),
        crosswalk_edges_xy=tuple(tf(p) for p in extras.get("edges", ())),
    )


# ============================================================================ simulation
@dataclass(frozen=True)
class _PackedRoutes:
    """All routes of a scene on one flat arc-length grid (ROUTE_STEP_M spacing)."""

    xy: np.ndarray  # (P, 2)
    heading: np.ndarray  # (P,) rad
    normal: np.ndarray  # (P, 2) left unit normals
    vlim: np.ndarray  # (P,) curvature speed limit, minimum over the next 30 m
    offsets: np.ndarray  # (R + 1,)
    length_m: np.ndarray  # (R,)


def _pack(routes: tuple[SynthRoute, ...], cfg: SynthConfig) -> _PackedRoutes:
    xys, heads, norms, vlims = [], [], [], []
    ahead = int(30.0 / ROUTE_STEP_M)
    for r in routes:
        xy = r.polyline_xy
        t = np.gradient(xy, axis=0)
        h = np.unwrap(np.arctan2(t[:, 1], t[:, 0]))
        seg = np.maximum(np.hypot(*np.diff(xy, axis=0).T), 1e-9)
        kappa = np.abs(np.gradient(h)) / np.concatenate([seg, seg[-1:]])
        kappa = np.convolve(kappa, np.ones(5) / 5, mode="same")
        v = np.minimum(np.sqrt(cfg.lateral_accel_mps2 / np.maximum(kappa, 1e-6)), 40.0)
        pad = np.concatenate([v, np.full(ahead, v[-1])])
        win = np.lib.stride_tricks.sliding_window_view(pad, ahead + 1)[: len(v)]
        xys.append(xy)
        heads.append(h)
        norms.append(left_normals(xy))
        vlims.append(win.min(axis=1))
    n = np.array([len(x) for x in xys])
    return _PackedRoutes(
        xy=np.concatenate(xys),
        heading=np.concatenate(heads),
        normal=np.concatenate(norms),
        vlim=np.concatenate(vlims),
        offsets=np.concatenate([[0], np.cumsum(n)]),
        length_m=(n - 1) * ROUTE_STEP_M,
    )


@dataclass
class _Tracks:
    """Simulated vehicle states, (N, K) per field; ``on_route`` marks 0 <= s <= route length."""

    xy: np.ndarray
    vel: np.ndarray
    heading: np.ndarray
    on_route: np.ndarray


def _group_members(group: np.ndarray) -> np.ndarray:
    """(G, Vmax) vehicle indices per group, padded with -1."""
    order = np.argsort(group, kind="stable")
    g = group[order]
    start = np.r_[0, np.flatnonzero(g[1:] != g[:-1]) + 1]
    counts = np.diff(np.r_[start, len(g)])
    rank = np.arange(len(g)) - np.repeat(start, counts)
    out = np.full((len(start), int(counts.max()) if len(counts) else 0), -1, np.int64)
    out[np.repeat(np.arange(len(start)), counts), rank] = order
    return out


def _perceived_cap(
    members: np.ndarray, on: np.ndarray, xy: np.ndarray, heading: np.ndarray
) -> np.ndarray:
    """(N,) speed cap (m/s, inf if free) from the nearest same-direction vehicle ahead."""
    valid = members >= 0
    m = np.where(valid, members, 0)
    valid &= on[m]
    p, h = xy[m], heading[m]  # (G, V, 2), (G, V)
    d = p[:, None, :, :] - p[:, :, None, :]  # [g, i, j] = p_j - p_i
    c, s = np.cos(h)[:, :, None], np.sin(h)[:, :, None]
    lon = d[..., 0] * c + d[..., 1] * s
    lat = -d[..., 0] * s + d[..., 1] * c
    dh = np.abs(np.angle(np.exp(1j * (h[:, None, :] - h[:, :, None]))))
    # "ahead" along the two vehicles' mean heading: antisymmetric, so two converging vehicles
    # never both wait for each other
    cj, sj = np.cos(h)[:, None, :], np.sin(h)[:, None, :]
    ahead = d[..., 0] * (c + cj) + d[..., 1] * (s + sj) > 0.0
    ok = valid[:, :, None] & valid[:, None, :] & ahead & (lon > -1.0) & (lon < 40.0)
    ok &= (np.abs(lat) < 2.0) & (dh < math.radians(70.0))
    gap = np.where(ok, lon, np.inf).min(axis=2)
    # (gap - 7 m) / 1 s (gap between centres), but creep at 1 m/s down to a 3 m gap so that a
    # ring of queued vehicles cannot lock up for good
    cap = np.where(gap > 3.0, np.maximum(gap - 7.0, 1.0), 0.0)
    out = np.full(len(on), np.inf)
    out[m[valid]] = cap[valid]
    return out


def _simulate(
    packed: _PackedRoutes,
    route: np.ndarray,
    v0: np.ndarray,
    s0: np.ndarray,
    n_steps: int,
    cfg: SynthConfig,
    rng: np.random.Generator,
    *,
    spawn_step: np.ndarray | None = None,
    leader: np.ndarray | None = None,
    follow_until_s: np.ndarray | None = None,
    group: np.ndarray | None = None,
) -> _Tracks:
    """Integrate arc length at 10 Hz for N vehicles (vectorised over vehicles).

    Args:
        spawn_step: (N,) first step a vehicle moves and is on the road (default 0).
        leader: (N,) index of the vehicle ahead on the same approach lane, -1 for none. While
            the follower's arc length is below ``follow_until_s`` (the end of the shared
            approach) its speed is capped at (gap - 8 m) / 1.2 s, gap = s_leader - s, braking
            up to 6 m/s^2 when the cap binds.
        group: (N,) group id (scenario) for perception-based following: a vehicle also keeps
            a distance to the nearest vehicle of its group ahead of it (0-40 m along its
            heading, < 2 m to the side, heading within 70 deg): speed <= gap - 7 m per s, at
            least 1 m/s while the gap is > 3 m (so a queue on the ring cannot lock up), e.g. on
            the ring or after a merge. Crossing traffic is not considered (no yielding).
    """
    n = len(route)
    off, length = packed.offsets[route], packed.length_m[route]
    spawn = np.zeros(n, np.int64) if spawn_step is None else np.asarray(spawn_step, np.int64)
    lead = np.full(n, -1, np.int64) if leader is None else np.asarray(leader, np.int64)
    until = np.full(n, -np.inf) if follow_until_s is None else np.asarray(follow_until_s)
    has_lead = lead >= 0
    lead_c = np.where(has_lead, lead, 0)
    s = np.empty((n, n_steps))
    v = np.empty((n, n_steps))
    cur_s, cur_v = s0.astype(np.float64).copy(), v0.astype(np.float64).copy()
    last = packed.offsets[route + 1] - 1

    def grid(si: np.ndarray) -> np.ndarray:
        o = off.reshape(-1, *([1] * (si.ndim - 1)))
        e = last.reshape(o.shape)
        return np.clip(o + np.floor(np.maximum(si, 0.0) / ROUTE_STEP_M).astype(np.int64), o, e)

    members = None if group is None else _group_members(np.asarray(group))

    def pose(si: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        gi = grid(si)
        return packed.xy[gi], packed.heading[gi]

    cur_v = np.minimum(cur_v, packed.vlim[grid(cur_s)])
    start_follow = has_lead & (cur_s < until) & (spawn[lead_c] <= 0)
    cap0 = np.maximum((cur_s[lead_c] - cur_s - 8.0) / 1.2, 0.0)
    cur_v = np.where(start_follow, np.minimum(cur_v, cap0), cur_v)
    for k in range(n_steps):
        s[:, k], v[:, k] = cur_s, cur_v
        active = spawn <= k
        target = np.minimum(v0, packed.vlim[grid(cur_s)])
        follow = has_lead & (cur_s < until) & (spawn[lead_c] <= k)
        cap = np.maximum((cur_s[lead_c] - cur_s - 8.0) / 1.2, 0.0)
        cap = np.where(follow, cap, np.inf)
        if members is not None:
            on = active & (cur_s >= 0.0) & (cur_s <= length)
            mem = members if spawn_step is None else np.flatnonzero(on)[None, :]
            if mem.size:
                cap = np.minimum(cap, _perceived_cap(mem, on, *pose(cur_s)))
        bound = cap < target
        target = np.where(bound, cap, target)
        decel = np.where(bound, max(cfg.decel_mps2, 6.0), cfg.decel_mps2)
        acc = np.clip((target - cur_v) / 1.0, -decel, cfg.accel_mps2)
        new_v = np.maximum(cur_v + acc * DT_S, 0.0)
        cur_v = np.where(active, new_v, cur_v)
        cur_s = np.where(active, cur_s + cur_v * DT_S, cur_s)
    # positions: linear interpolation on the route grid, plus AR(1) lateral offset
    i0 = grid(s)
    i1 = np.minimum(i0 + 1, last[:, None])
    frac = np.clip((np.maximum(s, 0.0) - (i0 - off[:, None]) * ROUTE_STEP_M) / ROUTE_STEP_M, 0, 1)
    xy = packed.xy[i0] * (1 - frac)[..., None] + packed.xy[i1] * frac[..., None]
    phi, sig = 0.95, cfg.lateral_noise_m * math.sqrt(1 - 0.95**2)
    eps = rng.normal(0.0, sig, (n, n_steps))
    lat = np.empty((n, n_steps))
    lat[:, 0] = rng.normal(0.0, cfg.lateral_noise_m, n)
    for k in range(1, n_steps):
        lat[:, k] = phi * lat[:, k - 1] + eps[:, k]
    xy = xy + lat[..., None] * packed.normal[i0]
    heading = packed.heading[i0]
    vel = v[..., None] * np.stack([np.cos(heading), np.sin(heading)], axis=-1)
    on_route = (s >= 0.0) & (s <= length[:, None])
    on_route &= np.arange(n_steps)[None, :] >= spawn[:, None]
    return _Tracks(xy=xy, vel=vel, heading=heading, on_route=on_route)


def _choose_routes(
    geom: SceneGeometry, approach_idx: np.ndarray, rng: np.random.Generator
) -> np.ndarray:
    """Route index per vehicle, drawn with each approach's probabilities (vectorised)."""
    u = rng.random(len(approach_idx))
    out = np.empty(len(approach_idx), np.int64)
    for a, name in enumerate(geom.approaches):
        idx = np.array([i for i, r in enumerate(geom.routes) if r.approach == name])
        p = np.array([geom.routes[i].probability for i in idx])
        cdf = np.cumsum(p / p.sum())
        sel = approach_idx == a
        out[sel] = idx[np.minimum(np.searchsorted(cdf, u[sel], side="right"), len(idx) - 1)]
    return out


def _desired_speeds(n: int, cfg: SynthConfig, rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(cfg.speed_mean_mps, cfg.speed_std_mps, n)
    lo = max(cfg.speed_mean_mps - 3 * cfg.speed_std_mps, 3.0)
    return np.clip(v, lo, cfg.speed_mean_mps + 3 * cfg.speed_std_mps)


# ============================================================================ manifest
@dataclass
class LocationTruth:
    """Ground truth of one location (INTERACTION) or scene of the Argoverse city.

    Attributes:
        location: Location name (INTERACTION) or ``SYN/<scene>`` (Argoverse).
        scene: Scene kind.
        exit_probs: approach → exit name → P(exit | approach).
        manoeuvre_exits: approach → manoeuvre → exit name.
        exit_polylines_xy: exit name → (n, 2) world polyline of the exit lane centreline.
        track_exits: track id → exit actually taken (every generated vehicle).
        track_approaches: track id → approach.
    """

    location: str
    scene: str
    exit_probs: dict[str, dict[str, float]]
    manoeuvre_exits: dict[str, dict[str, str]]
    exit_polylines_xy: dict[str, np.ndarray]
    track_exits: dict[str, str] = field(default_factory=dict)
    track_approaches: dict[str, str] = field(default_factory=dict)


@dataclass
class SynthManifest:
    """What was generated, with its ground truth (``synth_truth.json`` beside the data).

    Attributes:
        dataset: ``interaction`` or ``argoverse1``.
        seed: The generator seed.
        scenes: Scenes generated.
        locations: Location key → :class:`LocationTruth`.
        scenarios: Argoverse only: one dict per scenario (``id``, ``split``, ``location``,
            ``agent_track_id``, ``approach``, ``exit``).
        exit_distance_m: :meth:`classify_exit` gives ``none`` farther than this from every
            exit lane centreline (half a lane width).
    """

    dataset: str
    seed: int
    scenes: tuple[str, ...]
    locations: dict[str, LocationTruth]
    scenarios: list[dict[str, Any]] = field(default_factory=list)
    exit_distance_m: float = HALF_LANE_M

    def classify_exit(self, location: str, xy_world: np.ndarray) -> np.ndarray:
        """(N,) str: nearest exit branch of each (N, 2) world position, ``none`` when farther
        than ``exit_distance_m`` from every exit lane centreline.

        Raises:
            ConfigError: unknown location.
        """
        if location not in self.locations:
            raise ConfigError(
                f"unknown synthetic location {location!r}; expected one of {sorted(self.locations)}"
            )
        truth = self.locations[location]
        xy = np.asarray(xy_world, np.float64).reshape(-1, 2)
        names = sorted(truth.exit_polylines_xy)
        dist = np.stack([_polyline_distance(xy, truth.exit_polylines_xy[n]) for n in names], 1)
        best = np.argmin(dist, axis=1)
        out = np.asarray(names, dtype=object)[best]
        out[dist[np.arange(len(xy)), best] > self.exit_distance_m] = "none"
        return out.astype(str)

    def to_json_dict(self) -> dict[str, Any]:
        """JSON-serialisable form (arrays as nested lists, sorted keys when dumped)."""
        locs = {}
        for key, t in self.locations.items():
            locs[key] = {
                "scene": t.scene,
                "exit_probs": t.exit_probs,
                "manoeuvre_exits": t.manoeuvre_exits,
                "exit_polylines_xy": {
                    k: np.round(v, 4).tolist() for k, v in t.exit_polylines_xy.items()
                },
                "track_exits": t.track_exits,
                "track_approaches": t.track_approaches,
            }
        return {
            "dataset": self.dataset,
            "seed": self.seed,
            "scenes": list(self.scenes),
            "exit_distance_m": self.exit_distance_m,
            "locations": locs,
            "scenarios": self.scenarios,
        }

    def write(self, path: Path) -> None:
        """Write ``synth_truth.json`` (deterministic bytes)."""
        Path(path).write_text(json.dumps(self.to_json_dict(), sort_keys=True, indent=1) + "\n")

    @classmethod
    def read(cls, path: Path) -> SynthManifest:
        """Read a manifest written by :meth:`write`."""
        d = json.loads(Path(path).read_text())
        locs = {
            k: LocationTruth(
                location=k,
                scene=v["scene"],
                exit_probs=v["exit_probs"],
                manoeuvre_exits=v["manoeuvre_exits"],
                exit_polylines_xy={
                    n: np.asarray(p, np.float64) for n, p in v["exit_polylines_xy"].items()
                },
                track_exits=v["track_exits"],
                track_approaches=v["track_approaches"],
            )
            for k, v in d["locations"].items()
        }
        return cls(
            dataset=d["dataset"],
            seed=int(d["seed"]),
            scenes=tuple(d["scenes"]),
            locations=locs,
            scenarios=d["scenarios"],
            exit_distance_m=float(d["exit_distance_m"]),
        )


def _polyline_distance(xy: np.ndarray, line: np.ndarray) -> np.ndarray:
    """(N,) distance of points (N, 2) to a polyline (m, 2) (vectorised over segments)."""
    a, b = line[:-1], line[1:]
    ab = b - a
    denom = np.maximum((ab**2).sum(1), 1e-12)
    t = np.clip(((xy[:, None, :] - a[None]) * ab[None]).sum(-1) / denom, 0.0, 1.0)
    proj = a[None] + t[..., None] * ab[None]
    return np.sqrt(((xy[:, None, :] - proj) ** 2).sum(-1)).min(axis=1)


def _location_truth(key: str, geom: SceneGeometry) -> LocationTruth:
    probs: dict[str, dict[str, float]] = {}
    mans: dict[str, dict[str, str]] = {}
    for r in geom.routes:
        probs.setdefault(r.approach, {})
        probs[r.approach][r.exit_name] = probs[r.approach].get(r.exit_name, 0.0) + r.probability
        mans.setdefault(r.approach, {})[r.manoeuvre] = r.exit_name
    return LocationTruth(
        location=key,
        scene=geom.scene,
        exit_probs=probs,
        manoeuvre_exits=mans,
        exit_polylines_xy=dict(geom.exits),
    )


def _check_scenes(scenes: tuple[str, ...] | list[str]) -> tuple[str, ...]:
    scenes = tuple(scenes)
    bad = [s for s in scenes if s not in SCENES]
    if bad or not scenes or len(set(scenes)) != len(scenes):
        raise ConfigError(
            f"scenes must be distinct names from {list(SCENES)}, found {list(scenes)}"
        )
    return scenes


# ============================================================================ INTERACTION
def xy_to_latlon(xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 2) INTERACTION map metres → (lat, lon) degrees: inverse UTM zone 31 of xy + UTM(0, 0)."""
    utm = "+proj=utm +zone=31 +datum=WGS84 +units=m"
    fwd = Transformer.from_crs("EPSG:4326", utm, always_xy=True)
    inv = Transformer.from_crs(utm, "EPSG:4326", always_xy=True)
    x0, y0 = fwd.transform(0.0, 0.0)
    lon, lat = inv.transform(xy[:, 0] + x0, xy[:, 1] + y0)
    return np.asarray(lat), np.asarray(lon)


def _fmt_deg(v: float) -> str:
    return f"{v:.13f}".rstrip("0").rstrip(".")


def _lanelet2_xml(geom: SceneGeometry) -> tuple[str, str]:
    """(.osm, .osm_xy) texts of a scene: nodes, border / stop / crosswalk ways, lanelets."""
    node_xy: list[np.ndarray] = []
    ways: list[tuple[int, list[int], list[tuple[str, str]]]] = []
    rels: list[tuple[int, int, int]] = []
    next_node, next_way = [1000], [10000]

    def add_way(xy: np.ndarray, tags: list[tuple[str, str]]) -> int:
        ids = list(range(next_node[0], next_node[0] + len(xy)))
        next_node[0] += len(xy)
        node_xy.append(np.round(np.asarray(xy, np.float64), 5))
        wid = next_way[0]
        next_way[0] += 1
        ways.append((wid, ids, sorted(tags, key=lambda t: t[0])))
        return wid

    for k, ln in enumerate(geom.lanes):
        left, right = lane_borders(resample(ln.centerline_xy, 2.0))
        if ln.virtual_borders:
            lt, rt = [("type", "virtual")], [("type", "virtual")]
        else:
            lt = [("type", "line_thin"), ("subtype", "dashed")]
            rt = [("type", "line_thin"), ("subtype", "solid")]
        lw, rw = add_way(left, lt), add_way(right, rt)
        rels.append((30000 + k, lw, rw))
    for p in geom.stop_lines_xy:
        add_way(p, [("type", "stop_line")])
    for p in geom.crosswalk_edges_xy:
        add_way(p, [("type", "pedestrian_marking")])
    xy = np.concatenate(node_xy)
    ids = np.arange(1000, 1000 + len(xy))
    lat, lon = xy_to_latlon(xy)
    osm = ['<?xml version="1.0"?>', '<osm version="0.6" generator="lanelet2">']
    oxy = ["<osm_xy>"]
    for i, (la, lo, (x, y)) in enumerate(zip(lat.tolist(), lon.tolist(), xy.tolist(), strict=True)):
        nid = ids[i]
        osm.append(
            f'  <node id="{nid}" visible="true" version="1" lat="{_fmt_deg(la)}" '
            f'lon="{_fmt_deg(lo)}" />'
        )
        oxy.append(f'  <node id="{nid}" x="{x:.5f}" y="{y:.5f}" />')
    for wid, refs, tags in ways:
        osm.append(f'  <way id="{wid}" visible="true" version="1">')
        oxy.append(f'  <way id="{wid}">')
        body = [f'    <nd ref="{r}" />' for r in refs]
        body += [f'    <tag k="{k}" v="{v}" />' for k, v in tags]
        osm += [*body, "  </way>"]
        oxy += [*body, "  </way>"]
    lanelet_tags = [
        ("location", "urban"),
        ("one_way", "yes"),
        ("region", "synthetic"),
        ("subtype", "road"),
        ("type", "lanelet"),
    ]
    tag_lines = [f'    <tag k="{k}" v="{v}" />' for k, v in lanelet_tags]
    for rid, lw, rw in rels:
        osm += [
            f'  <relation id="{rid}" visible="true" version="1">',
            f'    <member type="way" ref="{lw}" role="left" />',
            f'    <member type="way" ref="{rw}" role="right" />',
            *tag_lines,
            "  </relation>",
        ]
        oxy += [
            f'  <relation id="{rid}">',
            f'    <member ref="{lw}" role="left" type="way" />',
            f'    <member ref="{rw}" role="right" type="way" />',
            *tag_lines,
            "  </relation>",
        ]
    osm.append("</osm>")
    oxy.append("</osm_xy>")
    return "\n".join(osm) + "\n", "\n".join(oxy)


def _csv_bytes(df: pl.DataFrame) -> bytes:
    buf = io.BytesIO()
    df.write_csv(buf, line_terminator="\n")
    return buf.getvalue()


def _interaction_tracks(
    geom: SceneGeometry, num_vehicles: int, cfg: SynthConfig, rng: np.random.Generator
) -> tuple[pl.DataFrame, pl.DataFrame, np.ndarray, np.ndarray]:
    """Vehicle rows, pedestrian rows, route index and approach index per vehicle (id order)."""
    n_app = len(geom.approaches)
    approach = rng.integers(0, n_app, num_vehicles)
    route = _choose_routes(geom, approach, rng)
    v0 = _desired_speeds(num_vehicles, cfg, rng)
    gaps = cfg.headway_s + rng.exponential(2.0, num_vehicles)
    spawn_s = np.empty(num_vehicles)
    for a in range(n_app):  # spawn times accumulate per approach
        sel = np.flatnonzero(approach == a)
        spawn_s[sel] = np.cumsum(gaps[sel]) - gaps[sel][:1].sum() + rng.uniform(0, 2.0)
    spawn_frame = 1 + np.round(spawn_s / DT_S).astype(np.int64)
    order = np.lexsort((np.arange(num_vehicles), spawn_frame))
    approach, route, v0, spawn_frame = approach[order], route[order], v0[order], spawn_frame[order]
    packed = _pack(geom.routes, cfg)
    spawn_step = spawn_frame - 1
    # long enough for the last vehicle to finish its route even at 1 m/s (queues)
    n_steps = int(spawn_step.max() + packed.length_m.max() / 1.0 / DT_S)
    # leader: the previous vehicle spawned on the same approach (vehicles are in spawn order)
    leader = np.full(num_vehicles, -1, np.int64)
    for a in range(n_app):
        sel = np.flatnonzero(approach == a)
        leader[sel[1:]] = sel[:-1]
    decision = np.array([r.decision_s_m for r in geom.routes])[route]
    tr = _simulate(
        packed, route, v0, np.zeros(num_vehicles), n_steps, cfg, rng,
        spawn_step=spawn_step, leader=leader, follow_until_s=decision,
        group=np.zeros(num_vehicles, np.int64),
    )  # fmt: skip
    length = np.round(rng.uniform(4.0, 5.2, num_vehicles), 2)
    width = np.round(rng.uniform(1.7, 2.0, num_vehicles), 2)
    veh, step = np.nonzero(tr.on_route)
    frame = step + 1
    vdf = pl.DataFrame(
        {
            "track_id": (veh + 1).astype(np.int64),
            "frame_id": frame,
            "timestamp_ms": frame * 100,
            "agent_type": np.full(len(veh), "car"),
            "x": np.round(tr.xy[veh, step, 0], 3),
            "y": np.round(tr.xy[veh, step, 1], 3),
            "vx": np.round(tr.vel[veh, step, 0], 3),
            "vy": np.round(tr.vel[veh, step, 1], 3),
            "psi_rad": np.round(np.angle(np.exp(1j * tr.heading[veh, step])), 3),
            "length": length[veh],
            "width": width[veh],
        }
    )
    pdf = _pedestrians(geom, int(frame.max()) if len(frame) else 100, num_vehicles, rng)
    return vdf, pdf, route, approach


def _pedestrians(
    geom: SceneGeometry, n_frames: int, num_vehicles: int, rng: np.random.Generator
) -> pl.DataFrame:
    """Pedestrians walking across the crosswalks (INTERACTION pedestrian file layout)."""
    cols = ("track_id", "frame_id", "timestamp_ms", "agent_type", "x", "y", "vx", "vy")
    paths = geom.crosswalk_paths_xy
    if not paths:
        return pl.DataFrame({c: [] for c in cols}, schema=dict.fromkeys(cols, pl.String))
    n = max(4, num_vehicles // 10)
    which = rng.integers(0, len(paths), n)
    flip = rng.random(n) < 0.5
    speed = np.clip(rng.normal(1.3, 0.15, n), 0.8, 1.8)
    p0 = np.stack([paths[w][1] if f else paths[w][0] for w, f in zip(which, flip, strict=True)])
    p1 = np.stack([paths[w][0] if f else paths[w][1] for w, f in zip(which, flip, strict=True)])
    d = p1 - p0
    dist = np.hypot(d[:, 0], d[:, 1])
    steps = np.ceil(dist / speed / DT_S).astype(np.int64) + 1
    start = 1 + rng.integers(0, max(n_frames - int(steps.max()), 1), n)
    order = np.lexsort((np.arange(n), start))
    p0, d, dist, speed, steps, start = (
        p0[order],
        d[order],
        dist[order],
        speed[order],
        steps[order],
        start[order],
    )
    ped = np.repeat(np.arange(n), steps)
    k = np.arange(len(ped)) - np.repeat(np.cumsum(steps) - steps, steps)
    u = d / dist[:, None]
    along = np.minimum(k * DT_S * speed[ped], dist[ped])
    noise = rng.normal(0.0, 0.05, (len(ped), 2))
    xy = p0[ped] + along[:, None] * u[ped] + noise
    vel = speed[ped, None] * u[ped]
    frame = start[ped] + k
    return pl.DataFrame(
        {
            "track_id": np.char.add("P", (ped + 1).astype(str)),
            "frame_id": frame,
            "timestamp_ms": frame * 100,
            "agent_type": np.full(len(ped), "pedestrian/bicycle"),
            "x": np.round(xy[:, 0], 3),
            "y": np.round(xy[:, 1], 3),
            "vx": np.round(vel[:, 0], 3),
            "vy": np.round(vel[:, 1], 3),
        }
    )


def _cut_cases(vdf: pl.DataFrame, pdf: pl.DataFrame) -> tuple[pl.DataFrame, pl.DataFrame]:
    """Devkit cut: 40-frame blocks every 20 frames from frame 1; train = first 80 % of kept
    blocks, one boundary block dropped, val = the rest. Returns (train rows, val rows)."""
    parts_in = [vdf.with_columns(pl.lit(0).alias("_is_ped"), pl.col("track_id").cast(pl.String))]
    if pdf.height:
        parts_in.append(
            pdf.with_columns(
                pl.lit(1).alias("_is_ped"),
                pl.lit(None, pl.Float64).alias("psi_rad"),
                pl.lit(None, pl.Float64).alias("length"),
                pl.lit(None, pl.Float64).alias("width"),
            )
            .select(*vdf.columns, "_is_ped")
            .with_columns(pl.col("track_id").cast(pl.String))
        )
    rows = pl.concat(parts_in, how="vertical_relaxed")
    last_frame = int(rows["frame_id"].max())  # type: ignore[arg-type]
    n_blocks = max((last_frame - 40) // 20 + 1, 0)
    starts = 1 + 20 * np.arange(n_blocks)
    span = vdf.group_by("track_id").agg(
        pl.col("frame_id").min().alias("f0"), pl.col("frame_id").max().alias("f1")
    )
    f0, f1 = span["f0"].to_numpy(), span["f1"].to_numpy()
    full = (f0[None, :] <= starts[:, None]) & (f1[None, :] >= starts[:, None] + 39)
    kept = np.flatnonzero(full.any(axis=1))
    n_train = math.floor(0.8 * len(kept))
    split_blocks = {"train": kept[:n_train], "val": kept[n_train + 1 :]}
    out = {}
    frames = rows["frame_id"].to_numpy()
    for split, blocks in split_blocks.items():
        case_of_block = np.full(n_blocks, -1, np.int64)
        case_of_block[blocks] = np.arange(1, len(blocks) + 1)
        parts = []
        for back in (0, 1):  # a frame lies in block (f-1)//20 and the one before it
            b = (frames - 1) // 20 - back
            ok = (b >= 0) & (b < n_blocks)
            b = np.where(ok, b, 0)
            ok &= case_of_block[b] > 0
            sel = np.flatnonzero(ok)
            parts.append(
                rows[sel].with_columns(
                    pl.Series("case_id", case_of_block[b[sel]]),
                    pl.Series("frame_id", frames[sel] - starts[b[sel]] + 1),
                )
            )
        df = pl.concat(parts).with_columns(
            (pl.col("frame_id") * 100).alias("timestamp_ms"),
            pl.col("track_id").str.strip_prefix("P").cast(pl.Int64).alias("_tnum"),
        )
        df = df.sort(["case_id", "frame_id", "_is_ped", "_tnum"]).with_columns(
            pl.col("case_id").cast(pl.Float64)
        )
        out[split] = df.select(
            "case_id", "track_id", "frame_id", "timestamp_ms", "agent_type",
            "x", "y", "vx", "vy", "psi_rad", "length", "width",
        )  # fmt: skip
    return out["train"], out["val"]


def write_interaction(
    out_root: Path,
    *,
    scenes: tuple[str, ...] | list[str] = SCENES,
    num_vehicles: int,
    seed: int,
    config: SynthConfig | None = None,
) -> SynthManifest:
    """Write an INTERACTION v1.2-like release root with synthetic traffic (see module doc).

    Args:
        out_root: Output folder (created).
        scenes: Scenes to generate, one location each (:data:`INTERACTION_LOCATIONS`).
        num_vehicles: Vehicles per location (one recording ``vehicle_tracks_000.csv``).
        seed: Seed of the generator; same seed → identical bytes.
        config: Traffic parameters.

    Returns:
        The ground truth, also written to ``out_root/synth_truth.json``.

    Raises:
        ConfigError: bad scene names, ``num_vehicles < 1`` or invalid configuration.
    """
    scenes = _check_scenes(scenes)
    if num_vehicles < 1:
        raise ConfigError(f"num_vehicles must be >= 1, found {num_vehicles}")
    cfg = config or SynthConfig()
    out_root = Path(out_root)
    for sub in ("maps", "train", "val", "recorded_trackfiles"):
        (out_root / sub).mkdir(parents=True, exist_ok=True)
    locations: dict[str, LocationTruth] = {}
    for si, scene in enumerate(SCENES):
        if scene not in scenes:
            continue
        rng = np.random.default_rng([seed, si])
        loc = INTERACTION_LOCATIONS[scene]
        ox, oy, rot = INTERACTION_PLACEMENT[scene]
        geom = build_scene(scene, (ox, oy), rot, cfg)
        osm, osm_xy = _lanelet2_xml(geom)
        (out_root / "maps" / f"{loc}.osm").write_text(osm)
        (out_root / "maps" / f"{loc}.osm_xy").write_text(osm_xy)
        vdf, pdf, route, approach = _interaction_tracks(geom, num_vehicles, cfg, rng)
        rec = out_root / "recorded_trackfiles" / loc
        rec.mkdir(parents=True, exist_ok=True)
        (rec / "vehicle_tracks_000.csv").write_bytes(_csv_bytes(vdf))
        if pdf.height:
            (rec / "pedestrian_tracks_000.csv").write_bytes(_csv_bytes(pdf))
        train, val = _cut_cases(vdf, pdf)
        (out_root / "train" / f"{loc}_train.csv").write_bytes(_csv_bytes(train))
        (out_root / "val" / f"{loc}_val.csv").write_bytes(_csv_bytes(val))
        truth = _location_truth(loc, geom)
        for i, (r, a) in enumerate(zip(route.tolist(), approach.tolist(), strict=True)):
            truth.track_exits[str(i + 1)] = geom.routes[r].exit_name
            truth.track_approaches[str(i + 1)] = geom.approaches[a]
        locations[loc] = truth
    manifest = SynthManifest(dataset="interaction", seed=seed, scenes=scenes, locations=locations)
    manifest.write(out_root / "synth_truth.json")
    return manifest


# ============================================================================ Argoverse 1
def _argoverse_lane_id(scene_index: int, local_id: int) -> int:
    return 9_000_000 + 1000 * scene_index + local_id


def _argoverse_xml(geoms: dict[int, SceneGeometry]) -> str:
    """Vector-map XML (``<ArgoverseVectorMap>``: nodes, then one way per lane) of the scenes."""
    nodes: list[str] = []
    ways: list[str] = []
    nid = 0
    for si, geom in sorted(geoms.items()):
        for ln in geom.lanes:
            pts = resample(ln.centerline_xy, 2.0)
            refs = list(range(nid, nid + len(pts)))
            nodes += [
                f'  <node id="{i}" x="{x!r}" y="{y!r}" />'
                for i, (x, y) in zip(refs, pts.tolist(), strict=True)
            ]
            nid += len(pts)

            def nb(v: int | None, si: int = si) -> str:
                return "None" if v is None else str(_argoverse_lane_id(si, v))

            ways += [
                f'  <way lane_id="{_argoverse_lane_id(si, ln.lane_id)}">',
                f'    <tag k="has_traffic_control" v="{ln.has_traffic_control}" />',
                f'    <tag k="turn_direction" v="{ln.turn_direction}" />',
                f'    <tag k="is_intersection" v="{ln.is_intersection}" />',
                f'    <tag k="l_neighbor_id" v="{nb(ln.left_neighbor)}" />',
                f'    <tag k="r_neighbor_id" v="{nb(ln.right_neighbor)}" />',
                *[f'    <nd ref="{r}" />' for r in refs],
                *[
                    f'    <tag k="predecessor" v="{_argoverse_lane_id(si, p)}" />'
                    for p in ln.predecessors
                ],
                *[
                    f'    <tag k="successor" v="{_argoverse_lane_id(si, s)}" />'
                    for s in ln.successors
                ],
                "  </way>",
            ]
    return "\n".join(["<ArgoverseVectorMap>", *nodes, *ways, "</ArgoverseVectorMap>"]) + "\n"


_ARGO_HEADER = b"TIMESTAMP,TRACK_ID,OBJECT_TYPE,X,Y,CITY_NAME\n"
_ARGO_BATCH = 1000
_ARGO_STEPS = 50
_ARGO_OBS_STEPS = 20


def _argoverse_split_of(num_scenarios: int) -> np.ndarray:
    """(S,) split index (0 train, 1 val, 2 test) by consecutive blocks of scenario ids."""
    bounds = np.cumsum([f for _, _, f in _ARGOVERSE_SPLITS])
    cut = np.floor(bounds * num_scenarios + 1e-9).astype(np.int64)
    cut[-1] = num_scenarios
    return np.searchsorted(cut, np.arange(num_scenarios), side="right")


def _argoverse_positions(
    owner: np.ndarray,
    role: np.ndarray,
    j: np.ndarray,
    approach: np.ndarray,
    route: np.ndarray,
    n_app: int,
    pk: _PackedRoutes,
    geom: SceneGeometry,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray]:
    """Initial arc lengths (N,) and leaders (N,) of the vehicles of a batch of scenarios.

    Vehicles of one scenario on one approach form a queue around an anchor: the AGENT (placed
    10-40 m before its decision point), else the AV (anywhere leaving >= 80 m of route), else
    the first OTHERS (anywhere, or up to 30 m before the start: it enters later). The others
    sit ahead of (p = 0.4) or behind the anchor with gaps of 15 m + Exp(15 m); behind means
    they may enter during the scenario, ahead that they may leave. Leader = next in the queue.
    """
    n = len(owner)
    length = pk.length_m[route]
    decision = np.array([r.decision_s_m for r in geom.routes])[route]
    u = rng.random(n)
    own = np.where(
        role == 0,
        np.maximum(decision - 10.0 - 30.0 * u, 0.0),
        np.where(role == 1, u * np.maximum(length - 80.0, 0.0), -30.0 + u * (length + 30.0)),
    )
    group = owner * n_app + approach
    order = np.lexsort((j, role, group))
    is_anchor = np.zeros(n, bool)
    g_sorted = group[order]
    is_anchor[order[np.r_[True, g_sorted[1:] != g_sorted[:-1]]]] = True
    anchor_s = np.zeros(int(group.max()) + 1)
    anchor_s[group[is_anchor]] = own[is_anchor]
    ahead = rng.random(n) < 0.4
    gaps = 15.0 + rng.exponential(15.0, n)
    s0 = own.copy()
    mem = np.flatnonzero(~is_anchor)
    if len(mem):
        o = mem[np.lexsort((j[mem], ahead[mem], group[mem]))]
        seg = np.r_[True, (group[o][1:] != group[o][:-1]) | (ahead[o][1:] != ahead[o][:-1])]
        cs = np.cumsum(gaps[o])
        seg_id = np.cumsum(seg) - 1
        start = np.flatnonzero(seg)
        rel = cs - (cs[start] - gaps[o][start])[seg_id]
        s0[o] = anchor_s[group[o]] + np.where(ahead[o], rel, -rel)
    srt = np.lexsort((s0, group))
    leader = np.full(n, -1, np.int64)
    same = group[srt][1:] == group[srt][:-1]
    leader[srt[:-1][same]] = srt[1:][same]
    return s0, leader


def _argoverse_batch(
    first: int,
    count: int,
    scenes: tuple[str, ...],
    geoms: dict[str, SceneGeometry],
    packed: dict[str, _PackedRoutes],
    split_of: np.ndarray,
    cfg: SynthConfig,
    rng: np.random.Generator,
) -> tuple[pl.DataFrame, np.ndarray, list[dict[str, Any]]]:
    """Rows (sorted by scenario, step) of scenarios ``first .. first+count-1``, rows per
    scenario (count,), and their truth records."""
    scn = np.arange(first, first + count)
    scene_of = scn % len(scenes)
    n_others = rng.integers(1, 7, count)
    base_ts = _AGO_BASE_TIMESTAMP_S + 10.0 * scn + rng.uniform(0.0, 0.1, count)
    frames: list[pl.DataFrame] = []
    truth: list[dict[str, Any]] = [{} for _ in range(count)]
    for sc_i, scene in enumerate(scenes):
        local = np.flatnonzero(scene_of == sc_i)
        if not len(local):
            continue
        geom, pk = geoms[scene], packed[scene]
        per = 2 + n_others[local]
        owner = np.repeat(local, per)  # batch-local scenario of each vehicle
        j = np.arange(len(owner)) - np.repeat(np.cumsum(per) - per, per)
        role = np.minimum(j, 2)  # 0 AGENT, 1 AV, 2 OTHERS
        n_app = len(geom.approaches)
        approach = rng.integers(0, n_app, len(owner))
        first_of = np.repeat(np.cumsum(per) - per, per)  # row of each vehicle's AGENT
        av_app = (approach[first_of] + 1 + rng.integers(0, n_app - 1, len(owner))) % n_app
        approach = np.where(role == 1, av_app, approach)  # the AV uses another approach
        route = _choose_routes(geom, approach, rng)
        v0 = _desired_speeds(len(owner), cfg, rng)
        s0, leader = _argoverse_positions(owner, role, j, approach, route, n_app, pk, geom, rng)
        decision = np.array([r.decision_s_m for r in geom.routes])[route]
        tr = _simulate(
            pk, route, v0, s0, _ARGO_STEPS, cfg, rng,
            leader=leader, follow_until_s=decision, group=owner,
        )  # fmt: skip
        valid = tr.on_route | (role < 2)[:, None]
        test = split_of[first + owner] == 2
        valid[test, _ARGO_OBS_STEPS:] = False
        veh, step = np.nonzero(valid)
        sid = first + owner[veh]
        tid = np.where(role[veh] == 1, 0, sid.astype(np.int64) * 16 + 1 + j[veh])
        frames.append(
            pl.DataFrame(
                {
                    "_scn": owner[veh],
                    "_step": step,
                    "_role": role[veh],
                    "_j": j[veh],
                    "TIMESTAMP": base_ts[owner[veh]] + DT_S * step,
                    "_tid": tid,
                    "_type": role[veh].astype(np.uint8),
                    "X": tr.xy[veh, step, 0],
                    "Y": tr.xy[veh, step, 1],
                }
            )
        )
        agents = np.flatnonzero(role == 0)
        for a in agents.tolist():
            b = int(owner[a])
            truth[b] = {
                "id": int(first + b + 1),
                "split": _ARGOVERSE_SPLITS[int(split_of[first + b])][0],
                "location": f"{ARGOVERSE_CITY}/{scene}",
                "agent_track_id": f"00000000-0000-0000-0000-{int(tid_of(first + b, 0)):012d}",
                "approach": geom.approaches[int(approach[a])],
                "exit": geom.routes[int(route[a])].exit_name,
            }
    df = pl.concat(frames).sort(["_scn", "_step", "_role", "_j"])
    rows_per = np.bincount(df["_scn"].to_numpy(), minlength=count)
    out = df.select(
        "TIMESTAMP",
        pl.format("00000000-0000-0000-0000-{}", pl.col("_tid").cast(pl.String).str.zfill(12)).alias(
            "TRACK_ID"
        ),
        pl.col("_type")
        .replace_strict({0: "AGENT", 1: "AV", 2: "OTHERS"}, return_dtype=pl.String)
        .alias("OBJECT_TYPE"),
        "X",
        "Y",
        pl.lit(ARGOVERSE_CITY).alias("CITY_NAME"),
    )
    return out, rows_per, truth


def tid_of(scenario_index: int, j: int) -> int:
    """Numeric part of the track id of vehicle ``j`` (0 = AGENT) of a scenario (not the AV)."""
    return scenario_index * 16 + 1 + j


def write_argoverse1(
    out_root: Path,
    *,
    num_scenarios: int,
    seed: int,
    scenes: tuple[str, ...] | list[str] = SCENES,
    config: SynthConfig | None = None,
    write_truth: bool = True,
) -> SynthManifest:
    """Write an Argoverse 1.1 forecasting-like root with synthetic scenarios (see module doc).

    Scenario ``i`` (file ``<i>.csv``, 1-based) uses scene ``scenes[(i - 1) % len(scenes)]``;
    the first 70 % of ids are train, the next 15 % val, the rest test (``test_obs``, 20 steps).
    Each scenario has an AGENT (placed so that it reaches its decision point, e.g. the stop
    line, around the last observed step), the AV and 1-6 OTHERS (which may enter or leave).
    Scenarios are drawn in batches of 1000 from ``default_rng([seed, 1000 + batch])``, so the
    bytes depend on ``(seed, num_scenarios, scenes, config)``.

    Args:
        out_root: Output folder (created).
        num_scenarios: Number of scenario files.
        seed: Generator seed; same seed → identical bytes.
        scenes: Scenes to use.
        config: Traffic parameters.
        write_truth: Whether to write ``synth_truth.json``.

    Raises:
        ConfigError: bad scene names, ``num_scenarios < 1`` or invalid configuration.
    """
    scenes = _check_scenes(scenes)
    if num_scenarios < 1:
        raise ConfigError(f"num_scenarios must be >= 1, found {num_scenarios}")
    cfg = config or SynthConfig()
    out_root = Path(out_root)
    geoms: dict[str, SceneGeometry] = {}
    for scene in scenes:
        ox, oy, rot = ARGOVERSE_PLACEMENT[scene]
        geoms[scene] = build_scene(scene, (ox, oy), rot, cfg)
    packed = {s: _pack(g.routes, cfg) for s, g in geoms.items()}
    (out_root / "map_files").mkdir(parents=True, exist_ok=True)
    (out_root / "map_files" / ARGOVERSE_MAP_NAME).write_text(
        _argoverse_xml({SCENES.index(s): g for s, g in geoms.items()})
    )
    dirs = []
    for _, folder, _ in _ARGOVERSE_SPLITS:
        d = out_root / folder / "data"
        d.mkdir(parents=True, exist_ok=True)
        dirs.append(d)
    split_of = _argoverse_split_of(num_scenarios)
    records: list[dict[str, Any]] = []
    for b, first in enumerate(range(0, num_scenarios, _ARGO_BATCH)):
        count = min(_ARGO_BATCH, num_scenarios - first)
        rng = np.random.default_rng([seed, 1000 + b])
        df, rows_per, truth = _argoverse_batch(
            first, count, scenes, geoms, packed, split_of, cfg, rng
        )
        buf = io.BytesIO()
        df.write_csv(buf, include_header=False, line_terminator="\n")
        data = buf.getvalue()
        ends = np.flatnonzero(np.frombuffer(data, np.uint8) == 10) + 1
        cut = np.concatenate([[0], ends[np.cumsum(rows_per) - 1]])
        for k in range(count):
            idx = first + k
            path = dirs[int(split_of[idx])] / f"{idx + 1}.csv"
            path.write_bytes(_ARGO_HEADER + data[cut[k] : cut[k + 1]])
        records += truth
    locations = {
        f"{ARGOVERSE_CITY}/{s}": _location_truth(f"{ARGOVERSE_CITY}/{s}", g)
        for s, g in geoms.items()
    }
    manifest = SynthManifest(
        dataset="argoverse1", seed=seed, scenes=scenes, locations=locations, scenarios=records
    )
    if write_truth:
        manifest.write(out_root / "synth_truth.json")
    return manifest
