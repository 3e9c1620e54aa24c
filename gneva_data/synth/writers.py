"""The INTERACTION and Argoverse 1 writers, in the byte layout of the real releases.

Map files, raw recordings, devkit case files and scenario files (see :mod:`gneva_data.synth`).
"""

from __future__ import annotations

import io
import math
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
from pyproj import Transformer

from gneva_data.errors import ConfigError
from gneva_data.sources.interaction import BLOCK_STEPS, BLOCK_STRIDE
from gneva_data.synth import config as C  # the generator's named constants
from gneva_data.synth.config import SynthConfig, _check_scenes
from gneva_data.synth.geometry import SceneGeometry, lane_borders, resample
from gneva_data.synth.scenes import build_scene
from gneva_data.synth.traffic import (
    _argoverse_positions,
    _BatchVehicles,
    _choose_routes,
    _desired_speeds,
    _Fleet,
    _interaction_tracks,
    _pack,
    _PackedRoutes,
    _simulate,
)
from gneva_data.synth.truth import LocationTruth, SynthManifest, _location_truth

#: Header line of every Argoverse 1 scenario file.
_ARGO_HEADER = b"TIMESTAMP,TRACK_ID,OBJECT_TYPE,X,Y,CITY_NAME\n"


def _writer_arguments(
    out_root: Path,
    scenes: tuple[str, ...] | list[str],
    config: SynthConfig | None,
    size_name: str,
    size: int,
) -> tuple[Path, tuple[str, ...], SynthConfig]:
    """The checked arguments of a writer: (output folder, scenes, traffic parameters).

    Args:
        out_root: Output folder.
        scenes: Scene names (checked by :func:`~gneva_data.synth.config._check_scenes`).
        config: Traffic parameters (default :class:`SynthConfig`).
        size_name: Name of the writer's size argument (``num_vehicles``, ``num_scenarios``).
        size: Its value; at least 1.

    Raises:
        ConfigError: bad scene names or a size below 1.
    """
    checked = _check_scenes(scenes)
    if size < 1:
        raise ConfigError(f"{size_name} must be >= 1, found {size}")
    return Path(out_root), checked, config or SynthConfig()


# ============================================================================ INTERACTION
def xy_to_latlon(xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """INTERACTION map metres to latitude / longitude (inverse of the INTERACTION projection).

    The INTERACTION maps are UTM zone 31 minus the projection of lat 0 / lon 0
    (:func:`gneva_data.maps.lanelet2.project_latlon`); this adds UTM(0, 0) back and inverts.

    Args:
        xy: (N, 2) map metres.

    Returns:
        (lat, lon) in degrees, (N,) each.
    """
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
    next_node, next_way = [C.LANELET2_FIRST_NODE_ID], [C.LANELET2_FIRST_WAY_ID]

    def add_way(xy: np.ndarray, tags: list[tuple[str, str]]) -> int:
        ids = list(range(next_node[0], next_node[0] + len(xy)))
        next_node[0] += len(xy)
        node_xy.append(np.round(np.asarray(xy, np.float64), 5))
        wid = next_way[0]
        next_way[0] += 1
        ways.append((wid, ids, sorted(tags, key=lambda t: t[0])))
        return wid

    for k, ln in enumerate(geom.lanes):
        left, right = lane_borders(resample(ln.centerline_xy, C.MAP_POINT_STEP_M))
        if ln.virtual_borders:
            lt, rt = [("type", "virtual")], [("type", "virtual")]
        else:
            lt = [("type", "line_thin"), ("subtype", "dashed")]
            rt = [("type", "line_thin"), ("subtype", "solid")]
        lw, rw = add_way(left, lt), add_way(right, rt)
        rels.append((C.LANELET2_FIRST_RELATION_ID + k, lw, rw))
    for p in geom.stop_lines_xy:
        add_way(p, [("type", "stop_line")])
    for p in geom.crosswalk_edges_xy:
        add_way(p, [("type", "pedestrian_marking")])
    xy = np.concatenate(node_xy)
    ids = np.arange(C.LANELET2_FIRST_NODE_ID, C.LANELET2_FIRST_NODE_ID + len(xy))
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


def _cut_cases(vdf: pl.DataFrame, pdf: pl.DataFrame) -> tuple[pl.DataFrame, pl.DataFrame]:
    """Cut a recording into case files like the INTERACTION devkit.

    Blocks of ``BLOCK_STEPS`` = 40 frames (10 history + 30 future) start every
    ``BLOCK_STRIDE`` = 20 frames from frame 1; a block is kept when some vehicle spans it fully.
    Train = the first ``DEVKIT_TRAIN_FRACTION`` (80 %) of the kept blocks, then
    ``DEVKIT_GAP_BLOCKS`` (1) boundary block is dropped, val = the rest. In a case, frame ids
    run 1..40 and ``timestamp_ms = MS_PER_FRAME * frame_id`` (100 ms per frame).

    Args:
        vdf: Vehicle recording rows.
        pdf: Pedestrian recording rows (may be empty).

    Returns:
        (train rows, val rows), sorted by case, frame, vehicles before pedestrians, track.
    """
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
    n_blocks = max((last_frame - BLOCK_STEPS) // BLOCK_STRIDE + 1, 0)
    starts = C.FIRST_FRAME_ID + BLOCK_STRIDE * np.arange(n_blocks)
    span = vdf.group_by("track_id").agg(
        pl.col("frame_id").min().alias("f0"), pl.col("frame_id").max().alias("f1")
    )
    f0, f1 = span["f0"].to_numpy(), span["f1"].to_numpy()
    full = (f0[None, :] <= starts[:, None]) & (f1[None, :] >= starts[:, None] + BLOCK_STEPS - 1)
    kept = np.flatnonzero(full.any(axis=1))
    n_train = math.floor(C.DEVKIT_TRAIN_FRACTION * len(kept))
    split_blocks = {"train": kept[:n_train], "val": kept[n_train + C.DEVKIT_GAP_BLOCKS :]}
    out = {}
    frames = rows["frame_id"].to_numpy()
    for split, blocks in split_blocks.items():
        case_of_block = np.full(n_blocks, -1, np.int64)
        case_of_block[blocks] = np.arange(1, len(blocks) + 1)
        parts = []
        # a frame lies in block (f - 1) // BLOCK_STRIDE and the one(s) before it
        for back in range(C.DEVKIT_BLOCKS_PER_FRAME):
            b = (frames - C.FIRST_FRAME_ID) // BLOCK_STRIDE - back
            ok = (b >= 0) & (b < n_blocks)
            b = np.where(ok, b, 0)
            ok &= case_of_block[b] > 0
            sel = np.flatnonzero(ok)
            parts.append(
                rows[sel].with_columns(
                    pl.Series("case_id", case_of_block[b[sel]]),
                    pl.Series("frame_id", frames[sel] - starts[b[sel]] + C.FIRST_FRAME_ID),
                )
            )
        df = pl.concat(parts).with_columns(
            (pl.col("frame_id") * C.MS_PER_FRAME).alias("timestamp_ms"),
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
    scenes: tuple[str, ...] | list[str] = C.SCENES,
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
    out_root, scenes, cfg = _writer_arguments(
        out_root, scenes, config, "num_vehicles", num_vehicles
    )
    for sub in ("maps", "train", "val", "recorded_trackfiles"):
        (out_root / sub).mkdir(parents=True, exist_ok=True)
    locations: dict[str, LocationTruth] = {}
    for si, scene in enumerate(C.SCENES):
        if scene not in scenes:
            continue
        rng = np.random.default_rng([seed, si])
        loc = C.INTERACTION_LOCATIONS[scene]
        ox, oy, rot = C.INTERACTION_PLACEMENT[scene]
        geom = build_scene(scene, (ox, oy), rot, cfg)
        osm, osm_xy = _lanelet2_xml(geom)
        (out_root / "maps" / f"{loc}.osm").write_text(osm)
        (out_root / "maps" / f"{loc}.osm_xy").write_text(osm_xy)
        vdf, pdf, route, approach = _interaction_tracks(geom, num_vehicles, cfg, rng)
        rec = out_root / "recorded_trackfiles" / loc
        rec.mkdir(parents=True, exist_ok=True)
        (rec / C.INTERACTION_VEHICLE_TRACKS).write_bytes(_csv_bytes(vdf))
        if pdf.height:
            (rec / C.INTERACTION_PEDESTRIAN_TRACKS).write_bytes(_csv_bytes(pdf))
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
    return C.ARGOVERSE_LANE_ID_BASE + C.ARGOVERSE_LANE_IDS_PER_SCENE * scene_index + local_id


def _argoverse_xml(geoms: dict[int, SceneGeometry]) -> str:
    """Vector-map XML (``<ArgoverseVectorMap>``: nodes, then one way per lane) of the scenes."""
    nodes: list[str] = []
    ways: list[str] = []
    nid = 0
    for si, geom in sorted(geoms.items()):
        for ln in geom.lanes:
            pts = resample(ln.centerline_xy, C.MAP_POINT_STEP_M)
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


def _argoverse_split_of(num_scenarios: int) -> np.ndarray:
    """(S,) split index (0 train, 1 val, 2 test) by consecutive blocks of scenario ids."""
    bounds = np.cumsum([f for _, _, f in C.ARGOVERSE_SPLITS])
    cut = np.floor(bounds * num_scenarios + 1e-9).astype(np.int64)
    cut[-1] = num_scenarios
    return np.searchsorted(cut, np.arange(num_scenarios), side="right")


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
    """Simulate Argoverse 1 scenarios ``first .. first+count-1``.

    Returns:
        Their rows (sorted by scenario, step), the number of rows per scenario (count,),
        and their truth records.
    """
    scn = np.arange(first, first + count)
    scene_of = scn % len(scenes)
    n_others = rng.integers(C.ARGOVERSE_MIN_OTHERS, C.ARGOVERSE_MAX_OTHERS + 1, count)
    base_ts = (
        C.ARGOVERSE_BASE_TIMESTAMP_S
        + C.ARGOVERSE_SCENARIO_SPACING_S * scn
        + rng.uniform(0.0, C.ARGOVERSE_START_JITTER_S, count)
    )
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
        vehicles = _BatchVehicles(owner, role, j, approach, route)
        s0, leader = _argoverse_positions(vehicles, n_app, pk, geom, rng)
        decision = np.array([r.decision_s_m for r in geom.routes])[route]
        fleet = _Fleet(route, v0, s0, leader=leader, follow_until_s=decision, group=owner)
        tr = _simulate(pk, fleet, C.ARGOVERSE_STEPS, cfg, rng)
        valid = tr.on_route | (role < 2)[:, None]
        test = split_of[first + owner] == 2
        valid[test, C.ARGOVERSE_OBS_STEPS :] = False
        veh, step = np.nonzero(valid)
        sid = first + owner[veh]
        tid = np.where(
            role[veh] == 1,
            C.ARGOVERSE_AV_TRACK_NUMBER,
            sid.astype(np.int64) * C.ARGOVERSE_TRACK_IDS_PER_SCENARIO + 1 + j[veh],
        )
        frames.append(
            pl.DataFrame(
                {
                    "_scn": owner[veh],
                    "_step": step,
                    "_role": role[veh],
                    "_j": j[veh],
                    "TIMESTAMP": base_ts[owner[veh]] + C.DT_S * step,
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
                "split": C.ARGOVERSE_SPLITS[int(split_of[first + b])][0],
                "location": f"{C.ARGOVERSE_CITY}/{scene}",
                "agent_track_id": f"{C.ARGOVERSE_TRACK_ID_PREFIX}{int(tid_of(first + b, 0)):012d}",
                "approach": geom.approaches[int(approach[a])],
                "exit": geom.routes[int(route[a])].exit_name,
            }
    df = pl.concat(frames).sort(["_scn", "_step", "_role", "_j"])
    rows_per = np.bincount(df["_scn"].to_numpy(), minlength=count)
    out = df.select(
        "TIMESTAMP",
        pl.format(
            C.ARGOVERSE_TRACK_ID_PREFIX + "{}", pl.col("_tid").cast(pl.String).str.zfill(12)
        ).alias("TRACK_ID"),
        pl.col("_type")
        .replace_strict({0: "AGENT", 1: "AV", 2: "OTHERS"}, return_dtype=pl.String)
        .alias("OBJECT_TYPE"),
        "X",
        "Y",
        pl.lit(C.ARGOVERSE_CITY).alias("CITY_NAME"),
    )
    return out, rows_per, truth


def tid_of(scenario_index: int, j: int) -> int:
    """Numeric part of the track id of vehicle ``j`` of a scenario (not the AV, which is 0).

    Args:
        scenario_index: 0-based scenario index (file ``<scenario_index + 1>.csv``).
        j: Vehicle index in the scenario (0 = AGENT, 2.. = OTHERS).

    Returns:
        ``ARGOVERSE_TRACK_IDS_PER_SCENARIO * scenario_index + 1 + j``; the track id is
        ``ARGOVERSE_TRACK_ID_PREFIX`` and this number zero-padded to 12 digits.
    """
    return scenario_index * C.ARGOVERSE_TRACK_IDS_PER_SCENARIO + 1 + j


def write_argoverse1(
    out_root: Path,
    *,
    num_scenarios: int,
    seed: int,
    scenes: tuple[str, ...] | list[str] = C.SCENES,
    config: SynthConfig | None = None,
    write_truth: bool = True,
) -> SynthManifest:
    """Write an Argoverse 1.1 forecasting-like root with synthetic scenarios (see module doc).

    Scenario ``i`` (file ``<i>.csv``, 1-based) uses scene ``scenes[(i - 1) % len(scenes)]``;
    the first 70 % of ids are train, the next 15 % val, the rest test (``test_obs``, 20 steps)
    (:data:`ARGOVERSE_SPLITS`). A scenario has ``ARGOVERSE_STEPS`` = 50 steps at 10 Hz, of which
    ``ARGOVERSE_OBS_STEPS`` = 20 are observed. Each scenario has an AGENT (placed so that it
    reaches its decision point, e.g. the stop line, around the last observed step), the AV and
    1-6 OTHERS (which may enter or leave). Scenarios are drawn in batches of
    ``ARGOVERSE_BATCH_SCENARIOS`` = 1000 from ``default_rng([seed, 1000 + batch])``
    (``ARGOVERSE_BATCH_SEED_OFFSET``), so the bytes depend on
    ``(seed, num_scenarios, scenes, config)``.

    Args:
        out_root: Output folder (created).
        num_scenarios: Number of scenario files.
        seed: Generator seed; same seed → identical bytes.
        scenes: Scenes to use.
        config: Traffic parameters.
        write_truth: Whether to write ``synth_truth.json``.

    Returns:
        The ground truth (one record per scenario in ``scenarios``).

    Raises:
        ConfigError: bad scene names, ``num_scenarios < 1`` or invalid configuration.
    """
    out_root, scenes, cfg = _writer_arguments(
        out_root, scenes, config, "num_scenarios", num_scenarios
    )
    geoms: dict[str, SceneGeometry] = {}
    for scene in scenes:
        ox, oy, rot = C.ARGOVERSE_PLACEMENT[scene]
        geoms[scene] = build_scene(scene, (ox, oy), rot, cfg)
    packed = {s: _pack(g.routes, cfg) for s, g in geoms.items()}
    (out_root / "map_files").mkdir(parents=True, exist_ok=True)
    (out_root / "map_files" / C.ARGOVERSE_MAP_NAME).write_text(
        _argoverse_xml({C.SCENES.index(s): g for s, g in geoms.items()})
    )
    dirs = []
    for _, folder, _ in C.ARGOVERSE_SPLITS:
        d = out_root / folder / "data"
        d.mkdir(parents=True, exist_ok=True)
        dirs.append(d)
    split_of = _argoverse_split_of(num_scenarios)
    records: list[dict[str, Any]] = []
    for b, first in enumerate(range(0, num_scenarios, C.ARGOVERSE_BATCH_SCENARIOS)):
        count = min(C.ARGOVERSE_BATCH_SCENARIOS, num_scenarios - first)
        rng = np.random.default_rng([seed, C.ARGOVERSE_BATCH_SEED_OFFSET + b])
        df, rows_per, truth = _argoverse_batch(
            first, count, scenes, geoms, packed, split_of, cfg, rng
        )
        buf = io.BytesIO()
        df.write_csv(buf, include_header=False, line_terminator="\n")
        data = buf.getvalue()
        ends = np.flatnonzero(np.frombuffer(data, np.uint8) == ord("\n")) + 1
        cut = np.concatenate([[0], ends[np.cumsum(rows_per) - 1]])
        for k in range(count):
            idx = first + k
            path = dirs[int(split_of[idx])] / f"{idx + 1}.csv"
            path.write_bytes(_ARGO_HEADER + data[cut[k] : cut[k + 1]])
        records += truth
    locations = {
        f"{C.ARGOVERSE_CITY}/{s}": _location_truth(f"{C.ARGOVERSE_CITY}/{s}", g)
        for s, g in geoms.items()
    }
    manifest = SynthManifest(
        dataset="argoverse1", seed=seed, scenes=scenes, locations=locations, scenarios=records
    )
    if write_truth:
        manifest.write(out_root / "synth_truth.json")
    return manifest
