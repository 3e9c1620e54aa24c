"""Traffic simulation: route packing, the 10 Hz car-following integrator, route and speed draws.

Also the INTERACTION recordings (vehicles and pedestrians) and Argoverse 1 scenario placements.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import polars as pl

from gneva_data.synth.config import DT_S, FIRST_FRAME_ID, MS_PER_FRAME, ROUTE_STEP_M, SynthConfig
from gneva_data.synth.geometry import SceneGeometry, SynthRoute, left_normals

#: The curvature speed limit at a point is the minimum over this far ahead (m).
_VLIM_LOOKAHEAD_M = 30.0
#: Speed limit (m/s) on straight route pieces (no curvature limit).
_VLIM_MAX_MPS = 40.0
#: AR(1) coefficient of the lateral offset per step.
_LATERAL_AR1_PHI = 0.95
#: Slowest average speed (m/s) a recording is made long enough for (queues included).
_SLOWEST_MPS = 1.0
#: INTERACTION spawns: mean (s) of the exponential gap added to ``SynthConfig.headway_s`` ...
_SPAWN_GAP_EXP_S = 2.0
#: ... and the width (s) of the uniform start offset of each approach.
_SPAWN_OFFSET_S = 2.0
#: Vehicle length range (m), uniform, rounded to cm.
_VEHICLE_LENGTH_M = (4.0, 5.2)
#: Vehicle width range (m), uniform, rounded to cm.
_VEHICLE_WIDTH_M = (1.7, 2.0)
#: Argoverse AGENT: placed this far (m) before its decision point ...
_AGENT_LEAD_MIN_M = 10.0
#: ... plus up to this much (m) more, uniform.
_AGENT_LEAD_SPAN_M = 30.0
#: Argoverse AV (anchor without an AGENT): at least this much route (m) left ahead of it.
_AV_ROUTE_LEFT_M = 80.0
#: Argoverse first OTHERS (anchor without AGENT / AV): up to this far (m) before its route start.
_OTHERS_ENTRY_M = 30.0
#: Argoverse queue members: probability of sitting ahead of the anchor (else behind).
_P_AHEAD_OF_ANCHOR = 0.4
#: Argoverse queue gaps (m): this minimum ...
_QUEUE_GAP_MIN_M = 15.0
#: ... plus an exponential gap with this mean (m).
_QUEUE_GAP_EXP_M = 15.0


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
    ahead = int(_VLIM_LOOKAHEAD_M / ROUTE_STEP_M)
    for r in routes:
        xy = r.polyline_xy
        t = np.gradient(xy, axis=0)
        h = np.unwrap(np.arctan2(t[:, 1], t[:, 0]))
        seg = np.maximum(np.hypot(*np.diff(xy, axis=0).T), 1e-9)
        kappa = np.abs(np.gradient(h)) / np.concatenate([seg, seg[-1:]])
        kappa = np.convolve(kappa, np.ones(5) / 5, mode="same")
        v = np.minimum(np.sqrt(cfg.lateral_accel_mps2 / np.maximum(kappa, 1e-6)), _VLIM_MAX_MPS)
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


@dataclass(frozen=True)
class _Fleet:
    """The N vehicles :func:`_simulate` integrates (vectorised over vehicles).

    Attributes:
        route: (N,) route index of each vehicle.
        v0: (N,) desired speed of each vehicle, m/s (also its start speed, capped by the
            route's curvature speed limit).
        s0: (N,) arc length along the route at step 0, metres (off the road while negative).
        spawn_step: (N,) first step a vehicle moves and is on the road (default 0).
        leader: (N,) index of the vehicle ahead on the same approach lane, -1 for none. While
            the follower's arc length is below ``follow_until_s`` (the end of the shared
            approach) its speed is capped at (gap - 8 m) / 1.2 s, gap = s_leader - s, braking
            up to 6 m/s^2 when the cap binds.
        follow_until_s: (N,) arc length, metres, where the approach shared with ``leader``
            ends (default: no leader following).
        group: (N,) group id (scenario) for perception-based following: a vehicle also keeps
            a distance to the nearest vehicle of its group ahead of it (0-40 m along its
            heading, < 2 m to the side, heading within 70 deg): speed <= gap - 7 m per s, at
            least 1 m/s while the gap is > 3 m (so a queue on the ring cannot lock up), e.g. on
            the ring or after a merge. Crossing traffic is not considered (no yielding).
    """

    route: np.ndarray
    v0: np.ndarray
    s0: np.ndarray
    spawn_step: np.ndarray | None = None
    leader: np.ndarray | None = None
    follow_until_s: np.ndarray | None = None
    group: np.ndarray | None = None


class _RouteGrid:
    """Arc length → index into the packed route grid, per vehicle (clamped to its route)."""

    def __init__(self, packed: _PackedRoutes, route: np.ndarray) -> None:
        self.packed = packed
        self.off = packed.offsets[route]
        self.last = packed.offsets[route + 1] - 1

    def __call__(self, si: np.ndarray) -> np.ndarray:
        """Grid index of arc lengths ``si`` (N, ...) in metres."""
        o = self.off.reshape(-1, *([1] * (si.ndim - 1)))
        e = self.last.reshape(o.shape)
        return np.clip(o + np.floor(np.maximum(si, 0.0) / ROUTE_STEP_M).astype(np.int64), o, e)

    def pose(self, si: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Grid position (N, ..., 2) and heading (N, ...) at arc lengths ``si``."""
        gi = self(si)
        return self.packed.xy[gi], self.packed.heading[gi]


def _simulate(
    packed: _PackedRoutes,
    fleet: _Fleet,
    n_steps: int,
    cfg: SynthConfig,
    rng: np.random.Generator,
) -> _Tracks:
    """Integrate arc length at 10 Hz for N vehicles (vectorised over vehicles).

    Args:
        packed: The scene's routes on one flat arc-length grid.
        fleet: The vehicles, their routes, speeds, start positions and leaders.
        n_steps: Number of 10 Hz steps to integrate.
        cfg: Acceleration / deceleration limits and the lateral noise.
        rng: Source of the AR(1) lateral offsets.
    """
    grid = _RouteGrid(packed, fleet.route)
    s, v = _integrate(packed, fleet, grid, n_steps, cfg)
    n, route = len(fleet.route), fleet.route
    length = packed.length_m[route]
    spawn = (
        np.zeros(n, np.int64)
        if fleet.spawn_step is None
        else np.asarray(fleet.spawn_step, np.int64)
    )
    # positions: linear interpolation on the route grid, plus AR(1) lateral offset
    i0 = grid(s)
    i1 = np.minimum(i0 + 1, grid.last[:, None])
    frac = np.clip(
        (np.maximum(s, 0.0) - (i0 - grid.off[:, None]) * ROUTE_STEP_M) / ROUTE_STEP_M, 0, 1
    )
    xy = packed.xy[i0] * (1 - frac)[..., None] + packed.xy[i1] * frac[..., None]
    xy = xy + _lateral_offsets(n, n_steps, cfg, rng)[..., None] * packed.normal[i0]
    heading = packed.heading[i0]
    vel = v[..., None] * np.stack([np.cos(heading), np.sin(heading)], axis=-1)
    on_route = (s >= 0.0) & (s <= length[:, None])
    on_route &= np.arange(n_steps)[None, :] >= spawn[:, None]
    return _Tracks(xy=xy, vel=vel, heading=heading, on_route=on_route)


def _integrate(
    packed: _PackedRoutes, fleet: _Fleet, grid: _RouteGrid, n_steps: int, cfg: SynthConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Arc length s (N, n_steps), metres, and speed v (N, n_steps), m/s, of every vehicle."""
    route, v0, spawn_step = fleet.route, fleet.v0, fleet.spawn_step
    n = len(route)
    length = packed.length_m[route]
    spawn = np.zeros(n, np.int64) if spawn_step is None else np.asarray(spawn_step, np.int64)
    lead = np.full(n, -1, np.int64) if fleet.leader is None else np.asarray(fleet.leader, np.int64)
    until = (
        np.full(n, -np.inf) if fleet.follow_until_s is None else np.asarray(fleet.follow_until_s)
    )
    has_lead = lead >= 0
    lead_c = np.where(has_lead, lead, 0)
    s = np.empty((n, n_steps))
    v = np.empty((n, n_steps))
    cur_s, cur_v = fleet.s0.astype(np.float64).copy(), v0.astype(np.float64).copy()
    members = None if fleet.group is None else _group_members(np.asarray(fleet.group))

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
                cap = np.minimum(cap, _perceived_cap(mem, on, *grid.pose(cur_s)))
        bound = cap < target
        target = np.where(bound, cap, target)
        decel = np.where(bound, max(cfg.decel_mps2, 6.0), cfg.decel_mps2)
        acc = np.clip((target - cur_v) / 1.0, -decel, cfg.accel_mps2)
        new_v = np.maximum(cur_v + acc * DT_S, 0.0)
        cur_v = np.where(active, new_v, cur_v)
        cur_s = np.where(active, cur_s + cur_v * DT_S, cur_s)
    return s, v


def _lateral_offsets(
    n: int, n_steps: int, cfg: SynthConfig, rng: np.random.Generator
) -> np.ndarray:
    """(n, n_steps) AR(1) lateral offsets, metres (stationary std ``cfg.lateral_noise_m``)."""
    phi = _LATERAL_AR1_PHI
    sig = cfg.lateral_noise_m * math.sqrt(1 - _LATERAL_AR1_PHI**2)
    eps = rng.normal(0.0, sig, (n, n_steps))
    lat = np.empty((n, n_steps))
    lat[:, 0] = rng.normal(0.0, cfg.lateral_noise_m, n)
    for k in range(1, n_steps):
        lat[:, k] = phi * lat[:, k - 1] + eps[:, k]
    return lat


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


def _interaction_tracks(
    geom: SceneGeometry, num_vehicles: int, cfg: SynthConfig, rng: np.random.Generator
) -> tuple[pl.DataFrame, pl.DataFrame, np.ndarray, np.ndarray]:
    """Vehicle rows, pedestrian rows, route index and approach index per vehicle (id order)."""
    n_app = len(geom.approaches)
    approach = rng.integers(0, n_app, num_vehicles)
    route = _choose_routes(geom, approach, rng)
    v0 = _desired_speeds(num_vehicles, cfg, rng)
    gaps = cfg.headway_s + rng.exponential(_SPAWN_GAP_EXP_S, num_vehicles)
    spawn_s = np.empty(num_vehicles)
    for a in range(n_app):  # spawn times accumulate per approach
        sel = np.flatnonzero(approach == a)
        spawn_s[sel] = np.cumsum(gaps[sel]) - gaps[sel][:1].sum() + rng.uniform(0, _SPAWN_OFFSET_S)
    spawn_frame = FIRST_FRAME_ID + np.round(spawn_s / DT_S).astype(np.int64)
    order = np.lexsort((np.arange(num_vehicles), spawn_frame))
    approach, route, v0, spawn_frame = approach[order], route[order], v0[order], spawn_frame[order]
    packed = _pack(geom.routes, cfg)
    spawn_step = spawn_frame - FIRST_FRAME_ID
    # long enough for the last vehicle to finish its route even at 1 m/s (queues)
    n_steps = int(spawn_step.max() + packed.length_m.max() / _SLOWEST_MPS / DT_S)
    # leader: the previous vehicle spawned on the same approach (vehicles are in spawn order)
    leader = np.full(num_vehicles, -1, np.int64)
    for a in range(n_app):
        sel = np.flatnonzero(approach == a)
        leader[sel[1:]] = sel[:-1]
    decision = np.array([r.decision_s_m for r in geom.routes])[route]
    fleet = _Fleet(
        route, v0, np.zeros(num_vehicles), spawn_step=spawn_step, leader=leader,
        follow_until_s=decision, group=np.zeros(num_vehicles, np.int64),
    )  # fmt: skip
    tr = _simulate(packed, fleet, n_steps, cfg, rng)
    length = np.round(rng.uniform(*_VEHICLE_LENGTH_M, num_vehicles), 2)
    width = np.round(rng.uniform(*_VEHICLE_WIDTH_M, num_vehicles), 2)
    veh, step = np.nonzero(tr.on_route)
    frame = step + FIRST_FRAME_ID
    vdf = pl.DataFrame(
        {
            "track_id": (veh + 1).astype(np.int64),
            "frame_id": frame,
            "timestamp_ms": frame * MS_PER_FRAME,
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
    start = FIRST_FRAME_ID + rng.integers(0, max(n_frames - int(steps.max()), 1), n)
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
            "timestamp_ms": frame * MS_PER_FRAME,
            "agent_type": np.full(len(ped), "pedestrian/bicycle"),
            "x": np.round(xy[:, 0], 3),
            "y": np.round(xy[:, 1], 3),
            "vx": np.round(vel[:, 0], 3),
            "vy": np.round(vel[:, 1], 3),
        }
    )


@dataclass(frozen=True)
class _BatchVehicles:
    """The N vehicles of a batch of Argoverse scenarios on one scene.

    Attributes:
        owner: (N,) batch-local scenario of each vehicle.
        role: (N,) 0 AGENT, 1 AV, 2 OTHERS.
        j: (N,) position of the vehicle in its scenario (0 the AGENT, 1 the AV).
        approach: (N,) approach index of each vehicle.
        route: (N,) route index of each vehicle.
    """

    owner: np.ndarray
    role: np.ndarray
    j: np.ndarray
    approach: np.ndarray
    route: np.ndarray


def _argoverse_positions(
    vehicles: _BatchVehicles,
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
    owner, role, j, approach, route = (
        vehicles.owner, vehicles.role, vehicles.j, vehicles.approach, vehicles.route
    )  # fmt: skip
    n = len(owner)
    length = pk.length_m[route]
    decision = np.array([r.decision_s_m for r in geom.routes])[route]
    u = rng.random(n)
    own = np.where(
        role == 0,
        np.maximum(decision - _AGENT_LEAD_MIN_M - _AGENT_LEAD_SPAN_M * u, 0.0),
        np.where(
            role == 1,
            u * np.maximum(length - _AV_ROUTE_LEFT_M, 0.0),
            -_OTHERS_ENTRY_M + u * (length + _OTHERS_ENTRY_M),
        ),
    )
    group = owner * n_app + approach
    order = np.lexsort((j, role, group))
    is_anchor = np.zeros(n, bool)
    g_sorted = group[order]
    is_anchor[order[np.r_[True, g_sorted[1:] != g_sorted[:-1]]]] = True
    anchor_s = np.zeros(int(group.max()) + 1)
    anchor_s[group[is_anchor]] = own[is_anchor]
    ahead = rng.random(n) < _P_AHEAD_OF_ANCHOR
    gaps = _QUEUE_GAP_MIN_M + rng.exponential(_QUEUE_GAP_EXP_M, n)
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
