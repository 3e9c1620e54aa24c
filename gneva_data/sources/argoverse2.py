"""Argoverse 2 motion-forecasting adapter (scenario Parquet + per-scenario log map JSON).

Expected layout (as the official tarballs extract)::

    RAW_ROOT/train/<scenario_id>/scenario_<scenario_id>.parquet   110 steps (H = 50, T = 60)
    RAW_ROOT/train/<scenario_id>/log_map_archive_<scenario_id>.json
    RAW_ROOT/val/<scenario_id>/...                                110 steps
    RAW_ROOT/test/<scenario_id>/...                               50 steps (history only)

A folder holding ``<scenario_id>/`` folders directly (no split level) is read as split
``default_split``. One Parquet file = one scenario at 10 Hz, one row per (track, timestep):
``observed, track_id, object_type, object_category, timestep, position_x, position_y, heading,
velocity_x, velocity_y, scenario_id, start_timestamp, end_timestamp, num_timestamps,
focal_track_id, city`` (newer files add ``map_id`` and ``slice_id``; extra columns are ignored).
Step t's time is ``linspace(start_timestamp, end_timestamp, num_timestamps)[t]`` (ns → s, as
the ``av2`` package computes it).

Targets: the focal track (``object_category`` 3) by default; ``targets="scored"`` also takes the
scored tracks (category 2) observed at the last history step. Every other track is context.
Object types: vehicle → vehicle, bus → bus, pedestrian, cyclist, motorcyclist → their own
codes, static / background / construction / riderless_bicycle → static, unknown → unknown.
No sizes in the format (NaN). Headings and velocities are the file's. Scenario label: urban;
location: the city (``austin``, ``pittsburgh``, …).

Every scenario has its own map (``log_map_archive_*.json``); :meth:`Argoverse2Adapter.map_index`
returns the index of the map of the scenario :meth:`~Argoverse2Adapter.read` yielded last for
that city (prep asks for it right after reading a scenario).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from gneva_data.errors import InputError, MapError, SchemaError
from gneva_data.maps.argoverse2_map import read_av2_map_json
from gneva_data.maps.vector_map import MapIndex
from gneva_data.scenario import Scenario
from gneva_data.sources.base import InputItem, Rejected, check_option
from gneva_data.types import AgentType, ScenarioLabel

#: Columns every AV2 scenario Parquet must have (any order; extra columns ignored).
REQUIRED_COLUMNS: tuple[str, ...] = (
    "observed",
    "track_id",
    "object_type",
    "object_category",
    "timestep",
    "position_x",
    "position_y",
    "heading",
    "velocity_x",
    "velocity_y",
    "scenario_id",
    "start_timestamp",
    "end_timestamp",
    "num_timestamps",
    "focal_track_id",
    "city",
)
SPLITS: tuple[str, ...] = ("train", "val", "test")
HISTORY_STEPS = 50
FUTURE_STEPS = 60
#: TrackCategory codes of the format.
CATEGORY_TRACK_FRAGMENT, CATEGORY_UNSCORED, CATEGORY_SCORED, CATEGORY_FOCAL = 0, 1, 2, 3
#: AV2 object_type → AgentType.
OBJECT_TYPES: dict[str, AgentType] = {
    "vehicle": AgentType.VEHICLE,
    "bus": AgentType.BUS,
    "pedestrian": AgentType.PEDESTRIAN,
    "cyclist": AgentType.CYCLIST,
    "motorcyclist": AgentType.MOTORCYCLIST,
    "static": AgentType.STATIC,
    "background": AgentType.STATIC,
    "construction": AgentType.STATIC,
    "riderless_bicycle": AgentType.STATIC,
    "unknown": AgentType.UNKNOWN,
}
TARGET_POLICIES: tuple[str, ...] = ("focal", "scored")
#: Work-unit kind of one AV2 scenario (prep groups many per unit).
KIND = "av2_scenario"


def scenario_files(folder: Path) -> tuple[Path, Path] | None:
    """(scenario parquet, map json) of a scenario folder, or None when it is not one."""
    sid = folder.name
    pq = folder / f"scenario_{sid}.parquet"
    js = folder / f"log_map_archive_{sid}.json"
    if pq.is_file():
        return pq, js
    found = sorted(folder.glob("scenario_*.parquet"))
    if len(found) == 1:
        maps = sorted(folder.glob("log_map_archive_*.json"))
        return found[0], (maps[0] if len(maps) == 1 else js)
    return None


class Argoverse2Adapter:
    """Reads Argoverse 2 motion-forecasting scenarios into :class:`Scenario` objects.

    Args:
        raw_root: Folder with ``train/ val/ test/`` (each ``<id>/scenario_<id>.parquet`` +
            ``log_map_archive_<id>.json``), or one folder of scenario folders.
        targets: ``focal`` (the focal track, the official single-agent task) or ``scored``
            (focal + scored tracks observed at the last history step).
        default_split: Split of the scenarios of a folder without split level.
    """

    name = "argoverse2"
    history_steps = HISTORY_STEPS
    future_steps = FUTURE_STEPS

    def __init__(
        self, raw_root: Path, *, targets: str = "focal", default_split: str = "train"
    ) -> None:
        self.raw_root = Path(raw_root)
        check_option("targets", targets, TARGET_POLICIES, "unknown target policy")
        check_option("default_split", default_split, SPLITS, "unknown default_split")
        self.targets = targets
        self.default_split = default_split
        self._maps: dict[Path, Path] = {}  # scenario parquet → its map json
        self._indexes: dict[str, MapIndex] = {}  # city → map index of the last scenario read

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_indexes"] = {}
        return state

    # ------------------------------------------------------------------ discovery
    def _scenario_dirs(self, folder: Path) -> list[Path]:
        return sorted(p for p in folder.iterdir() if p.is_dir() and scenario_files(p))

    def discover(self, splits: tuple[str, ...]) -> list[InputItem]:
        """Scenario Parquet files of ``splits``, sorted by key (``{split}/{id}/scenario_{id}.parquet``).

        Raises:
            InputError: unknown split, missing raw root, or no scenario found for ``splits``.
        """
        for s in splits:
            if s not in SPLITS:
                raise InputError(self.raw_root, "unknown split", expected=list(SPLITS), found=s)
        if not self.raw_root.is_dir():
            raise InputError(self.raw_root, "raw root folder does not exist")
        found: list[tuple[Path, Path, str]] = []
        if any((self.raw_root / s).is_dir() for s in SPLITS):
            for s in splits:
                if (self.raw_root / s).is_dir():
                    for d in self._scenario_dirs(self.raw_root / s):
                        pq, js = scenario_files(d) or (d, d)
                        found.append((pq, js, s))
        elif self.default_split in splits:
            for d in self._scenario_dirs(self.raw_root):
                pq, js = scenario_files(d) or (d, d)
                found.append((pq, js, self.default_split))
        if not found:
            raise InputError(
                self.raw_root,
                f"no Argoverse 2 scenarios for splits {list(splits)}",
                expected="{split}/<scenario_id>/scenario_<scenario_id>.parquet",
                found="none",
            )
        items = []
        for pq, js, s in found:
            self._maps[pq] = js
            items.append(
                InputItem(key=pq.relative_to(self.raw_root).as_posix(), path=pq, split=s, kind=KIND)
            )
        return sorted(items, key=lambda it: it.key)

    # ------------------------------------------------------------------ reading
    def map_file(self, scenario_parquet: Path) -> Path:
        """The log map archive JSON beside ``scenario_parquet`` (it may not exist)."""
        js = self._maps.get(scenario_parquet)
        if js is None:
            js = (scenario_files(scenario_parquet.parent) or (scenario_parquet, Path()))[1]
        return js

    def read(self, item: InputItem) -> Iterator[Scenario | Rejected]:
        """Yield the one scenario of a Parquet file, with its map loaded for :meth:`map_index`.

        A :class:`Rejected` is yielded instead if no target is observed at the last history
        step.

        Raises:
            SchemaError: missing columns, wrong types, nulls, unknown object type, several
                scenario ids / cities / focal tracks in the file, duplicate (track, timestep),
                a track whose object_type or object_category changes.
            InputError: bad step count, timesteps out of range, no focal track rows, time
                running backwards (a negative start, an end not after the start, a track's
                rows out of timestep order), a non-finite value (row and column named).
            MapError: the scenario's map is missing or malformed.
        """
        sc = read_scenario_parquet(item.path, split=item.split, targets=self.targets)
        js = self.map_file(item.path)
        if not js.is_file():
            raise MapError(js, "the scenario's log map archive is missing")
        self._indexes[sc.location] = MapIndex(read_av2_map_json(js, name=sc.location))
        h = sc.history_steps
        observed = sc.valid[sc.target_rows, h - 1]
        if not observed.any():
            yield Rejected(
                key=f"{item.key}#{sc.scenario_id}",
                reason=(
                    f"{item.path}: focal track {sc.track_ids[sc.target_rows[0]]} is not "
                    f"observed at the last history step {h}"
                ),
            )
            return
        sc.target_rows = sc.target_rows[observed]
        yield sc

    def map_index(self, location: str) -> MapIndex:
        """The map index of the scenario of city ``location`` that :meth:`read` yielded last.

        Raises:
            MapError: no scenario of that city was read yet.
        """
        index = self._indexes.get(location)
        if index is None:
            raise MapError(
                self.raw_root, f"no Argoverse 2 scenario of city {location!r} was read yet"
            )
        return index


# ---------------------------------------------------------------------- Parquet reading
def _one_value(df: pl.DataFrame, col: str, path: Path) -> Any:
    values = df[col].unique()
    if len(values) != 1:
        raise SchemaError(
            path, f"column {col} must hold one value", column=col, found=values.to_list()[:5]
        )
    return values[0]


#: Columns that must be finite numbers in every row.
FINITE_COLUMNS: tuple[str, ...] = (
    "position_x",
    "position_y",
    "heading",
    "velocity_x",
    "velocity_y",
)


def _row_where(df: pl.DataFrame, row: int) -> str:
    """``row R (track T, timestep S)`` of a 0-based row (rows counted from 1, as a reader would)."""
    return f"row {row + 1} (track {df['track_id'][row]}, timestep {df['timestep'][row]})"


def _check_time(path: Path, t0: float, t1: float) -> None:
    """The scenario's time runs forwards: ``0 <= start_timestamp < end_timestamp``.

    Step t's time is ``linspace(start, end, num_timestamps)[t]``: an end before the start runs
    time backwards for every step (what Argoverse 1's ``TIMESTAMP`` check refuses per row).

    Raises:
        InputError: naming the column and both values.
    """
    if not (math.isfinite(t0) and math.isfinite(t1)):
        raise InputError(path, "non-finite timestamp", column="start_timestamp / end_timestamp",
                         expected="finite ns", found=[t0, t1])  # fmt: skip
    if t0 < 0:
        raise InputError(path, "negative timestamp", column="start_timestamp",
                         expected=">= 0 ns", found=t0)  # fmt: skip
    if t1 <= t0:
        raise InputError(
            path,
            "time runs backwards (end_timestamp not after start_timestamp)",
            column="end_timestamp",
            expected=f"> start_timestamp {t0:.0f}",
            found=f"{t1:.0f}",
        )


def _check_tracks(
    path: Path, df: pl.DataFrame, agent: np.ndarray, ts: np.ndarray, tracks: np.ndarray
) -> None:
    """Each track keeps one ``object_type`` and ``object_category``, its rows in time order.

    Args:
        path: The scenario Parquet (for messages).
        df: Its rows, typed.
        agent: (N,) agent row of each file row.
        ts: (N,) timestep of each file row.
        tracks: (A,) track ids, by agent row.

    Raises:
        SchemaError: a track whose type or category changes (naming the track and the values).
        InputError: a track whose timesteps decrease from one of its rows to the next (time
            runs backwards), naming the row.
    """
    for col in ("object_type", "object_category"):
        values = df[col].to_numpy()
        first = np.full(len(tracks), len(values), np.int64)  # the first row of every agent
        np.minimum.at(first, agent, np.arange(len(values)))
        changed = np.flatnonzero(values != values[first[agent]])
        if changed.size:
            r = int(changed[0])
            k = int(agent[r])
            seen = sorted({str(v) for v in values[agent == k]})
            raise SchemaError(
                path,
                f"track {tracks[k]} changes {col} ({' / '.join(seen)}; first at "
                f"{_row_where(df, r)}); one track has one {col}",
                column=col,
            )
    order = np.argsort(agent, kind="stable")  # each track's rows, in file order
    same = agent[order][1:] == agent[order][:-1]
    back = np.flatnonzero(same & (ts[order][1:] <= ts[order][:-1]))
    if back.size:
        r = int(order[back[0] + 1])
        prev = int(ts[order][back[0]])
        raise InputError(
            path,
            f"time runs backwards at {_row_where(df, r)}: the track's previous row has "
            f"timestep {prev} (a track's rows must be in timestep order)",
            column="timestep",
        )


def _check_finite(path: Path, df: pl.DataFrame) -> None:
    """Positions, headings and velocities are finite (NaN, ±inf: the row and column named).

    Raises:
        InputError: the first non-finite value in row order.
    """
    for col in FINITE_COLUMNS:
        values = df[col].to_numpy()
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            r = int(bad[0])
            raise InputError(
                path,
                f"non-finite value at {_row_where(df, r)}",
                column=col,
                expected="a finite number",
                found=repr(float(values[r])),
            )


def _read_table(path: Path) -> pl.DataFrame:
    """The scenario Parquet's rows, every required column present, non-null and cast.

    Raises:
        InputError: not a readable Parquet file.
        SchemaError: missing columns, no rows, null values, a column of the wrong type.
    """
    try:
        df = pl.read_parquet(path)
    except (OSError, pl.exceptions.PolarsError) as e:
        raise InputError(path, f"cannot read Parquet file: {e}") from None
    missing = [c for c in REQUIRED_COLUMNS if c not in df.columns]
    if missing:
        raise SchemaError(
            path, "missing columns", expected=list(REQUIRED_COLUMNS), found=df.columns
        )
    if df.height == 0:
        raise SchemaError(path, "no rows")
    nulls = [c for c in REQUIRED_COLUMNS if df[c].null_count()]
    if nulls:
        raise SchemaError(path, "null values", column=nulls[0], found=df[nulls[0]].null_count())
    try:
        return df.with_columns(
            pl.col("track_id").cast(pl.String),
            pl.col("focal_track_id").cast(pl.String),
            pl.col("object_type").cast(pl.String),
            pl.col("scenario_id").cast(pl.String),
            pl.col("city").cast(pl.String),
            pl.col("observed").cast(pl.Boolean),
            pl.col("object_category", "timestep", "num_timestamps").cast(pl.Int64),
            pl.col(
                "position_x",
                "position_y",
                "heading",
                "velocity_x",
                "velocity_y",
                "start_timestamp",
                "end_timestamp",
            ).cast(pl.Float64),
        )
    except pl.exceptions.PolarsError as e:
        raise SchemaError(path, f"column of the wrong type: {e}") from None


@dataclass(frozen=True)
class _Header:
    """The per-scenario values of a scenario Parquet (one value in every row).

    Attributes:
        scenario_id, focal, city: Scenario id, focal track id, city name.
        n_ts: ``num_timestamps`` of the scenario (110).
        t0_ns, t1_ns: Start and end timestamps (ns).
        steps: Steps read: ``n_ts`` for train / val, the history (50) for test.
    """

    scenario_id: str
    focal: str
    city: str
    n_ts: int
    t0_ns: float
    t1_ns: float
    steps: int

    @classmethod
    def of(cls, df: pl.DataFrame, path: Path, split: str) -> _Header:
        """The header of a table from :func:`_read_table`.

        Raises:
            SchemaError / InputError: a value that differs between rows, bad timestamps, too
                few time steps.
        """
        scenario_id = str(_one_value(df, "scenario_id", path))
        focal = str(_one_value(df, "focal_track_id", path))
        city = str(_one_value(df, "city", path))
        n_ts = int(_one_value(df, "num_timestamps", path))
        t0 = float(_one_value(df, "start_timestamp", path))
        t1 = float(_one_value(df, "end_timestamp", path))
        _check_time(path, t0, t1)
        if n_ts <= HISTORY_STEPS:
            raise InputError(
                path, "too few time steps", column="num_timestamps", expected="> 50", found=n_ts
            )
        steps = HISTORY_STEPS if split == "test" else n_ts
        return cls(scenario_id, focal, city, n_ts, t0, t1, steps)


def _check_steps_and_types(
    path: Path, ts: np.ndarray, types: np.ndarray, steps: int, split: str
) -> None:
    """Timesteps within ``0..steps - 1`` and known object types.

    Raises:
        InputError: a timestep out of range.
        SchemaError: an unknown ``object_type``.
    """
    if ts.min() < 0 or ts.max() >= steps:
        raise InputError(
            path,
            "timestep out of range",
            column="timestep",
            expected=f"0..{steps - 1} ({split})",
            found=[int(ts.min()), int(ts.max())],
        )
    bad = sorted(set(np.unique(types).tolist()) - set(OBJECT_TYPES))
    if bad:
        raise SchemaError(
            path,
            "unknown object_type",
            column="object_type",
            expected=sorted(OBJECT_TYPES),
            found=bad,
        )


def _agent_rows(path: Path, df: pl.DataFrame, focal: str) -> tuple[np.ndarray, np.ndarray]:
    """The tracks (focal first, then in order of first appearance) and each row's agent row.

    Returns:
        ``tracks`` (A,) track ids and ``agent`` (N,) int64 agent row of every file row.

    Raises:
        InputError: no row of the focal track.
    """
    tracks = df["track_id"].unique(maintain_order=True).to_numpy().astype(str)
    if focal not in set(tracks.tolist()):
        raise InputError(path, f"no rows of the focal track {focal}", column="focal_track_id")
    tracks = np.concatenate([[focal], tracks[tracks != focal]])
    row_of = {t: i for i, t in enumerate(tracks.tolist())}
    agent = np.array([row_of[t] for t in df["track_id"].to_list()], dtype=np.int64)
    return tracks, agent


def _check_observed(path: Path, df: pl.DataFrame, ts: np.ndarray) -> None:
    """``observed`` is True exactly at the history's timesteps (< 50).

    Raises:
        SchemaError: naming how many rows differ.
    """
    observed = df["observed"].to_numpy()
    if (observed != (ts < HISTORY_STEPS)).any():
        raise SchemaError(
            path,
            "'observed' must be True exactly at timesteps < 50",
            column="observed",
            found=int((observed != (ts < HISTORY_STEPS)).sum()),
        )


def _target_rows(category: np.ndarray, targets: str) -> np.ndarray:
    """Agent rows to predict: the focal track (row 0), with ``scored`` also the scored ones."""
    target_rows = [0]
    if targets == "scored":
        scored = np.flatnonzero(category == CATEGORY_SCORED)
        target_rows += [int(r) for r in scored if r != 0]
    return np.array(target_rows, dtype=np.int64)


def read_scenario_parquet(path: Path, *, split: str, targets: str = "focal") -> Scenario:
    """One AV2 scenario Parquet → :class:`Scenario` (city frame; heading / velocity given).

    Agent order: the focal track, then the other tracks in order of first appearance.
    Steps: ``num_timestamps`` (110) for train / val, the history (50) for test.

    Raises:
        SchemaError / InputError: see :meth:`Argoverse2Adapter.read`.
    """
    path = Path(path)
    df = _read_table(path)
    head = _Header.of(df, path, split)
    steps = head.steps
    ts = df["timestep"].to_numpy()
    types = df["object_type"].to_numpy().astype(str)
    _check_steps_and_types(path, ts, types, steps, split)
    tracks, agent = _agent_rows(path, df, head.focal)
    a = len(tracks)
    flat = agent * steps + ts
    if np.unique(flat).size != flat.size:
        raise SchemaError(path, "duplicate (track_id, timestep) rows", column="timestep")
    _check_tracks(path, df, agent, ts, tracks)
    valid = np.zeros(a * steps, dtype=bool)
    valid[flat] = True
    _check_observed(path, df, ts)

    def grid(cols: tuple[str, ...]) -> np.ndarray:
        out = np.zeros((a * steps, len(cols)), dtype=np.float64)
        out[flat] = np.stack([df[c].to_numpy() for c in cols], axis=1)
        return out.reshape(a, steps, len(cols))

    xy = grid(("position_x", "position_y"))
    vel = grid(("velocity_x", "velocity_y"))
    heading = grid(("heading",))[..., 0]
    _check_finite(path, df)
    type_codes = {k: v.code for k, v in OBJECT_TYPES.items()}
    agent_type = np.zeros(a, dtype=np.uint8)
    agent_type[agent] = [type_codes[t] for t in types.tolist()]
    category = np.zeros(a, dtype=np.int64)
    category[agent] = df["object_category"].to_numpy()
    timestamps = np.linspace(head.t0_ns, head.t1_ns, num=head.n_ts)[:steps] / 1e9
    return Scenario(
        dataset="argoverse2",
        split=split,
        location=head.city,
        scenario_id=head.scenario_id,
        scenario_label=ScenarioLabel.URBAN,
        track_ids=tracks,
        agent_type=agent_type,
        xy=xy,
        vel=vel,
        heading=heading,
        valid=valid.reshape(a, steps),
        size=np.full((a, 2), np.nan, dtype=np.float32),
        timestamps_s=timestamps,
        history_steps=HISTORY_STEPS,
        target_rows=_target_rows(category, targets),
        source=str(path),
    )
