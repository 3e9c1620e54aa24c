"""The three scene layouts (roundabout, four-way intersection, merge) and :func:`build_scene`.

Each ``_<scene>_local`` builder draws its lanes and routes in a local frame (origin at the
scene centre, metres); :func:`build_scene` places them in the world frame.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from gneva_data.errors import ConfigError
from gneva_data.synth.config import HALF_LANE_M, LANE_WIDTH_M, ROUTE_STEP_M, SCENES, SynthConfig
from gneva_data.synth.geometry import (
    SceneGeometry,
    SynthLane,
    SynthRoute,
    _arc,
    _bezier,
    _concat,
    _line,
    _right_of,
    _rot,
    _smoothstep,
    _unit,
    resample,
)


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

    Args:
        scene: One of :data:`SCENES`.
        origin_xy: World position (m) of the scene centre (local origin).
        rotation_rad: Rotation of the local frame, counter-clockwise.
        config: Traffic parameters (route probabilities); default :class:`SynthConfig`.

    Returns:
        Lanes, routes (resampled to ``ROUTE_STEP_M``), exits and pedestrian paths in the world
        frame.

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
