"""Reader for the Argoverse 1 vector map (``pruned_argoverse_{CITY}_{ID}_vector_map.xml``).

The file holds ``<node id x y>`` points and ``<way lane_id>`` lane centrelines, each way with
``<tag k v>`` entries (``has_traffic_control``, ``turn_direction``, ``is_intersection``,
``l_neighbor_id``, ``r_neighbor_id``, zero or more ``predecessor`` / ``successor``) and ``<nd ref>``
references to nodes, in order. Every lane becomes one map element (its polygon is the centreline
buffered by half a lane width) with one ``LANE_CENTERLINE`` polyline.

Parsing uses the expat parser of the standard library (no extra dependency); every error names
the file and the line of the offending element.
"""

from __future__ import annotations

import re
import xml.parsers.expat
from pathlib import Path

import numpy as np
import shapely

from gneva_data.errors import MapError
from gneva_data.maps.vector_map import VectorMap
from gneva_data.types import MAP_ATTR_NAMES, MapElementType

#: Default lane width (metres) used to turn a centreline into a lane polygon.
DEFAULT_LANE_WIDTH_M = 3.8

_TRUE = {"true": True, "false": False, "1": True, "0": False}
_MAP_FILE_RE = re.compile(r"pruned_argoverse_([A-Z]+)_\d+_vector_map\.xml$")


def city_of_map_file(path: str | Path) -> str | None:
    """City code (``PIT``, ``MIA``) from a vector-map file name, or None if it does not match."""
    m = _MAP_FILE_RE.search(Path(path).name)
    return m.group(1) if m else None


class _Collector:
    """Expat callbacks that collect nodes and ways into flat Python lists (no tree)."""

    def __init__(self, path: Path, parser: xml.parsers.expat.XMLParserType) -> None:
        self.path = path
        self.parser = parser
        self.node_ids: list[str] = []
        self.node_x: list[str] = []
        self.node_y: list[str] = []
        self.node_lines: list[int] = []
        # per way
        self.lane_ids: list[int] = []
        self.way_lines: list[int] = []
        self.way_tags: list[dict[str, str]] = []
        self.way_succ: list[list[int]] = []
        self.way_pred: list[list[int]] = []
        self.refs: list[str] = []  # all nd refs, concatenated
        self.ref_way: list[int] = []  # way index of each ref
        self._way: int = -1

    def _fail(self, problem: str, **kw: object) -> None:
        raise MapError(self.path, problem, line=self.parser.CurrentLineNumber, **kw)  # type: ignore[arg-type]

    def start(self, tag: str, attrs: dict[str, str]) -> None:
        if tag == "node":
            try:
                self.node_ids.append(attrs["id"])
                self.node_x.append(attrs["x"])
                self.node_y.append(attrs["y"])
            except KeyError as e:
                self._fail("node without attribute", column=e.args[0])
            self.node_lines.append(self.parser.CurrentLineNumber)
        elif tag == "nd":
            if self._way < 0:
                self._fail("<nd> outside of a <way>")
            ref = attrs.get("ref")
            if ref is None:
                self._fail("<nd> without attribute", column="ref")
            self.refs.append(ref)  # type: ignore[arg-type]
            self.ref_way.append(self._way)
        elif tag == "tag":
            if self._way < 0:
                return  # tags outside ways carry nothing we use
            k, v = attrs.get("k"), attrs.get("v")
            if k is None or v is None:
                self._fail("<tag> without k / v attribute", column="k" if k is None else "v")
            assert k is not None and v is not None
            if k in ("successor", "predecessor"):
                try:
                    lane = int(v)
                except ValueError:
                    self._fail(
                        "non-integer lane id", column=k, expected="an integer lane id", found=v
                    )
                (self.way_succ if k == "successor" else self.way_pred)[self._way].append(lane)
            else:
                self.way_tags[self._way][k] = v
        elif tag == "way":
            if self._way >= 0:
                self._fail("nested <way>")
            raw = attrs.get("lane_id")
            if raw is None:
                self._fail("<way> without attribute", column="lane_id")
            try:
                lane_id = int(raw)  # type: ignore[arg-type]
            except ValueError:
                self._fail("non-integer lane id", column="lane_id", expected="integer", found=raw)
            self._way = len(self.lane_ids)
            self.lane_ids.append(lane_id)
            self.way_lines.append(self.parser.CurrentLineNumber)
            self.way_tags.append({})
            self.way_succ.append([])
            self.way_pred.append([])

    def end(self, tag: str) -> None:
        if tag == "way":
            self._way = -1


def _parse_bool(
    value: str | None, *, path: Path, line: int, lane: int, key: str, default: bool = False
) -> bool:
    if value is None:
        return default
    try:
        return _TRUE[value.strip().lower()]
    except KeyError:
        raise MapError(
            path,
            f"lane {lane}: bad boolean",
            line=line,
            column=key,
            expected="True/False",
            found=value,
        ) from None


def _parse_neighbor(value: str | None, *, path: Path, line: int, lane: int, key: str) -> int | None:
    if value is None or value.strip() in ("None", ""):
        return None
    try:
        return int(value)
    except ValueError:
        raise MapError(
            path,
            f"lane {lane}: bad neighbour id",
            line=line,
            column=key,
            expected="lane id or None",
            found=value,
        ) from None


def read_argoverse_vector_map(
    path: str | Path, *, name: str | None = None, lane_width_m: float = DEFAULT_LANE_WIDTH_M
) -> VectorMap:
    """Read one Argoverse 1 vector-map XML file into a :class:`VectorMap` (world frame, metres).

    Args:
        path: ``pruned_argoverse_{CITY}_{ID}_vector_map.xml``.
        name: Map name; default: the city code from the file name (``PIT``, ``MIA``), else the stem.
        lane_width_m: Lane width; each lane polygon is its centreline buffered by half of it
            (flat caps at the lane ends, round joins).

    Returns:
        One element per lane (``element_is_lane`` True), one ``LANE_CENTERLINE`` polyline per
        lane with attrs turn_left / turn_right / is_intersection / has_traffic_control / is_lane,
        and lane topology (successors, predecessors, (left, right) neighbours).

    Raises:
        MapError: unreadable, truncated or malformed XML (with the line), a way that references
            a missing node (naming the lane and node id), bad tag values, duplicate ids.
    """
    path = Path(path)
    if lane_width_m <= 0:
        raise MapError(path, "lane width must be > 0", expected="> 0", found=lane_width_m)
    if name is None:
        name = city_of_map_file(path) or path.stem
    col = _parse_xml(path)
    sorted_ids, order, node_xy = _node_table(col)
    lane_ids = _lane_ids(col)
    point_idx, ref_way = _resolve_refs(col, sorted_ids, order)

    counts = np.bincount(ref_way, minlength=len(lane_ids))
    keep = counts >= 1
    skipped = [
        f"{path}: line {col.way_lines[w]}: lane {col.lane_ids[w]} has no nodes"
        for w in np.flatnonzero(~keep).tolist()
    ]
    # refs are grouped by way in file order, so the CSR offsets follow from the counts
    kept_ways = np.flatnonzero(keep)
    points_xy = node_xy[point_idx[keep[ref_way]]]
    offsets = np.concatenate([[0], np.cumsum(counts[kept_ways])]).astype(np.int64)
    n_lanes = len(kept_ways)
    attrs, successors, predecessors, neighbors = _lane_attrs_and_topology(col, kept_ways)

    geoms = lane_polygons(points_xy, offsets, lane_width_m / 2.0)
    ids = lane_ids[kept_ways]
    return VectorMap(
        name=name,
        points_xy=points_xy,
        offsets=offsets,
        types=np.full(n_lanes, MapElementType.LANE_CENTERLINE.code, dtype=np.uint8),
        attrs=attrs,
        element_of_polyline=np.arange(n_lanes, dtype=np.int64),
        polyline_ids=ids.copy(),
        element_ids=ids.copy(),
        element_is_lane=np.ones(n_lanes, dtype=bool),
        element_geoms=geoms,
        skipped=skipped,
        lane_successors=successors,
        lane_predecessors=predecessors,
        lane_neighbors=neighbors,
    )


def _parse_xml(path: Path) -> _Collector:
    """The nodes and ways of the file, collected by expat (at least one way).

    Raises:
        MapError: unreadable file, malformed or truncated XML, a bad element, no lanes.
    """
    parser = xml.parsers.expat.ParserCreate()
    col = _Collector(path, parser)
    parser.StartElementHandler = col.start
    parser.EndElementHandler = col.end
    parser.buffer_text = True
    try:
        with path.open("rb") as fh:
            parser.ParseFile(fh)
    except OSError as e:
        raise MapError(path, f"cannot read map file: {e.strerror or e}") from None
    except xml.parsers.expat.ExpatError as e:
        raise MapError(
            path,
            f"malformed or truncated XML: {xml.parsers.expat.errors.messages[e.code]}",
            line=e.lineno,
        ) from None
    if not col.lane_ids:
        raise MapError(path, "no <way lane_id=...> lanes in the map", expected=">= 1 lane", found=0)
    return col


def _node_table(col: _Collector) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nodes as arrays for lookups: (sorted ids (N,) int64, order (N,) int64, xy (N, 2) m).

    ``order`` sorts the file's nodes by id (``sorted ids = ids[order]``); xy is in file order.

    Raises:
        MapError: a non-integer id, a non-numeric or non-finite coordinate, a duplicate id.
    """
    path = col.path
    try:
        node_ids = np.array(col.node_ids, dtype=np.int64)
    except ValueError:
        bad = next(i for i, v in enumerate(col.node_ids) if not v.strip().lstrip("-").isdigit())
        raise MapError(
            path,
            "non-integer node id",
            line=col.node_lines[bad],
            column="id",
            expected="integer",
            found=col.node_ids[bad],
        ) from None
    node_xy = np.empty((len(node_ids), 2), dtype=np.float64)
    for j, values in enumerate((col.node_x, col.node_y)):
        try:
            node_xy[:, j] = np.array(values, dtype=np.float64)
        except ValueError:
            bad = _first_non_float(values)
            raise MapError(
                path,
                "non-numeric node coordinate",
                line=col.node_lines[bad],
                column="xy"[j],
                expected="a number",
                found=values[bad],
            ) from None
    if not np.isfinite(node_xy).all():
        bad = int(np.flatnonzero(~np.isfinite(node_xy).all(axis=1))[0])
        raise MapError(
            path,
            "non-finite node coordinate",
            line=col.node_lines[bad],
            expected="finite x, y",
            found=node_xy[bad].tolist(),
        )
    order = np.argsort(node_ids, kind="stable")
    sorted_ids = node_ids[order]
    dup = np.flatnonzero(sorted_ids[1:] == sorted_ids[:-1])
    if dup.size:
        raise MapError(
            path,
            "duplicate node id",
            line=col.node_lines[int(order[dup[0] + 1])],
            column="id",
            found=int(sorted_ids[dup[0]]),
        )
    return sorted_ids, order, node_xy


def _lane_ids(col: _Collector) -> np.ndarray:
    """(W,) int64 lane id of each way, file order.

    Raises:
        MapError: a duplicate lane id (at its second way).
    """
    lane_ids = np.array(col.lane_ids, dtype=np.int64)
    lane_sorted = np.sort(lane_ids)
    ldup = np.flatnonzero(lane_sorted[1:] == lane_sorted[:-1])
    if ldup.size:
        lane = int(lane_sorted[ldup[0]])
        line = col.way_lines[int(np.flatnonzero(lane_ids == lane)[1])]
        raise MapError(col.path, f"duplicate lane id {lane}", line=line, column="lane_id")
    return lane_ids


def _resolve_refs(
    col: _Collector, sorted_ids: np.ndarray, order: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The ways' node references as (point index into the file's nodes (R,), way index (R,)).

    Raises:
        MapError: a non-integer reference, or one to a node the file does not define.
    """
    path = col.path
    ref_way = np.array(col.ref_way, dtype=np.int64)
    try:
        refs = np.array(col.refs, dtype=np.int64)
    except ValueError:
        bad = next(i for i, v in enumerate(col.refs) if not v.strip().lstrip("-").isdigit())
        w = col.ref_way[bad]
        raise MapError(
            path,
            f"lane {col.lane_ids[w]}: non-integer node reference",
            line=col.way_lines[w],
            column="ref",
            found=col.refs[bad],
        ) from None
    pos = np.searchsorted(sorted_ids, refs)
    pos_c = np.minimum(pos, max(len(sorted_ids) - 1, 0))
    found = (
        (pos < len(sorted_ids)) & (sorted_ids[pos_c] == refs)
        if len(sorted_ids)
        else (np.zeros(len(refs), bool))
    )
    if not found.all():
        bad = int(np.flatnonzero(~found)[0])
        w = int(ref_way[bad])
        raise MapError(
            path,
            f"lane {col.lane_ids[w]} references missing node {int(refs[bad])}",
            line=col.way_lines[w],
            column="nd ref",
            expected="a node id defined in the file",
            found=int(refs[bad]),
        )
    return order[pos_c], ref_way


def _lane_attrs_and_topology(
    col: _Collector, kept_ways: np.ndarray
) -> tuple[
    np.ndarray,
    dict[int, list[int]],
    dict[int, list[int]],
    dict[int, tuple[int | None, int | None]],
]:
    """Polyline attrs (L, len(MAP_ATTR_NAMES)) float32 and the topology of the kept ways.

    Returns:
        (attrs, successors, predecessors, (left, right) neighbours), dicts keyed by lane id.

    Raises:
        MapError: a bad ``turn_direction``, boolean or neighbour id tag.
    """
    path = col.path
    attrs = np.zeros((len(kept_ways), len(MAP_ATTR_NAMES)), dtype=np.float32)
    a_idx = {n: i for i, n in enumerate(MAP_ATTR_NAMES)}
    successors: dict[int, list[int]] = {}
    predecessors: dict[int, list[int]] = {}
    neighbors: dict[int, tuple[int | None, int | None]] = {}
    for k, w in enumerate(kept_ways.tolist()):
        lane = col.lane_ids[w]
        tags = col.way_tags[w]
        line = col.way_lines[w]
        turn = tags.get("turn_direction", "NONE").strip().upper()
        if turn not in ("NONE", "LEFT", "RIGHT"):
            raise MapError(
                path,
                f"lane {lane}: bad turn_direction",
                line=line,
                column="turn_direction",
                expected="NONE/LEFT/RIGHT",
                found=turn,
            )
        attrs[k, a_idx["turn_left"]] = turn == "LEFT"
        attrs[k, a_idx["turn_right"]] = turn == "RIGHT"
        for key in ("is_intersection", "has_traffic_control"):
            attrs[k, a_idx[key]] = _parse_bool(
                tags.get(key), path=path, line=line, lane=lane, key=key
            )
        successors[lane] = col.way_succ[w]
        predecessors[lane] = col.way_pred[w]
        neighbors[lane] = (
            _parse_neighbor(
                tags.get("l_neighbor_id"), path=path, line=line, lane=lane, key="l_neighbor_id"
            ),
            _parse_neighbor(
                tags.get("r_neighbor_id"), path=path, line=line, lane=lane, key="r_neighbor_id"
            ),
        )
    attrs[:, a_idx["is_lane"]] = 1.0
    return attrs, successors, predecessors, neighbors


def lane_polygons(points_xy: np.ndarray, offsets: np.ndarray, half_width_m: float) -> np.ndarray:
    """Lane polygons (E,) object array: each CSR centreline buffered by ``half_width_m``.

    Built in one vectorised shapely call. Single-point centrelines become discs.
    """
    lengths = np.diff(offsets)
    e = len(lengths)
    owner = np.repeat(np.arange(e), lengths)
    geoms = np.empty(e, dtype=object)
    multi = lengths >= 2
    if multi.any():
        sel = multi[owner]
        # renumber owners of multi-point lines to 0..m-1 as shapely expects
        m_idx = np.cumsum(multi) - 1
        lines = shapely.linestrings(points_xy[sel], indices=m_idx[owner[sel]])
        geoms[multi] = shapely.buffer(
            lines, half_width_m, quad_segs=4, cap_style="flat", join_style="round"
        )
    # single-point or zero-length centrelines (flat caps give an empty polygon): a disc
    single = ~multi
    single[multi] = shapely.is_empty(geoms[multi]) if multi.any() else False
    if single.any():
        pts = shapely.points(points_xy[offsets[:-1][single]])
        geoms[single] = shapely.buffer(pts, half_width_m, quad_segs=4)
    return geoms


def _first_non_float(values: list[str]) -> int:
    for i, v in enumerate(values):
        try:
            float(v)
        except ValueError:
            return i
    return 0
