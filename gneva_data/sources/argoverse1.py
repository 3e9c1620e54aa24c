"""Argoverse 1.1 motion-forecasting adapter (CSV scenarios + vector-map XML).

Expected layout (as the official tarballs extract)::

    RAW_ROOT/train/data/*.csv        50 steps (H = 20 history, T = 30 future)
    RAW_ROOT/val/data/*.csv          50 steps
    RAW_ROOT/test_obs/data/*.csv     20 steps (history only)
    RAW_ROOT/map_files/pruned_argoverse_{PIT_10314,MIA_10316}_vector_map.xml

``map_files/`` may also sit beside ``RAW_ROOT`` (``RAW_ROOT/../map_files``). A flat folder of
CSVs (``RAW_ROOT/*.csv`` or ``RAW_ROOT/data/*.csv``) is read as split ``default_split``.
Each CSV is one scenario: ``TIMESTAMP,TRACK_ID,OBJECT_TYPE,X,Y,CITY_NAME`` (extra columns are
ignored, CRLF line endings are fine). Steps are the ranks of the distinct timestamps (the real
files have irregular steps); the target is the ``AGENT`` track.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import pyarrow.compute as pc

from gneva_data.csv_rows import check_field_counts
from gneva_data.errors import InputError, MapError, SchemaError
from gneva_data.maps.argoverse_xml import (
    DEFAULT_LANE_WIDTH_M,
    city_of_map_file,
    read_argoverse_vector_map,
)
from gneva_data.maps.vector_map import MapIndex
from gneva_data.scenario import Scenario
from gneva_data.sources.base import InputItem, Rejected, check_option
from gneva_data.types import AgentType, ScenarioLabel

#: Columns every Argoverse 1 forecasting CSV must have (any order; extra columns ignored).
REQUIRED_COLUMNS: tuple[str, ...] = ("TIMESTAMP", "TRACK_ID", "OBJECT_TYPE", "X", "Y", "CITY_NAME")
#: OBJECT_TYPE values of the format.
OBJECT_TYPES: tuple[str, ...] = ("AGENT", "AV", "OTHERS")
#: Split name → folder name under the raw root.
SPLIT_FOLDERS: dict[str, str] = {"train": "train", "val": "val", "test": "test_obs"}
#: Other folder names accepted for a split (as some tarball versions / tools name them).
SPLIT_FOLDER_ALIASES: dict[str, tuple[str, ...]] = {
    "train": ("forecasting_train_v1.1",),
    "val": ("forecasting_val_v1.1",),
    "test": ("test", "forecasting_test_v1.1"),
}
HISTORY_STEPS = 20
FUTURE_STEPS = 30
#: CSVs parsed together by one polars call after :meth:`Argoverse1Adapter.prefetch_inputs`.
PREFETCH_FILES = 64


class Argoverse1Adapter:
    """Reads Argoverse 1.1 forecasting CSVs into :class:`Scenario` objects (world/city frame).

    Args:
        raw_root: Folder with ``train/ val/ test_obs/`` (each ``data/*.csv``), or a flat folder
            of CSVs (``*.csv`` or ``data/*.csv``).
        map_dir: Folder with the ``pruned_argoverse_*_vector_map.xml`` files; default
            ``raw_root/map_files``, else ``raw_root.parent/map_files`` (or one level higher).
        lane_width_m: Lane width used for the lane polygons of the crop.
        default_split: Split name given to the CSVs of a flat folder.
    """

    name = "argoverse1"
    history_steps = HISTORY_STEPS
    future_steps = FUTURE_STEPS

    def __init__(
        self,
        raw_root: Path,
        *,
        map_dir: Path | None = None,
        lane_width_m: float = DEFAULT_LANE_WIDTH_M,
        default_split: str = "train",
    ) -> None:
        self.raw_root = Path(raw_root)
        self._map_dir_option = None if map_dir is None else Path(map_dir)
        self.lane_width_m = float(lane_width_m)
        check_option("default_split", default_split, sorted(SPLIT_FOLDERS), "unknown default_split")
        self.default_split = default_split
        self._indexes: dict[str, MapIndex] = {}  # per-process cache, city → index
        # prefetch_inputs: paths still to parse (in order) and parsed frames by path
        self._pending: dict[Path, int] = {}
        self._pending_order: list[Path] = []
        self._frames: dict[Path, _Columns] = {}

    # pickling (prep sends one adapter to each worker): never ship built map indexes
    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_indexes"] = {}
        state["_pending"], state["_pending_order"], state["_frames"] = {}, [], {}
        return state

    # ------------------------------------------------------------------ batching
    def prefetch_inputs(self, items: list[InputItem]) -> None:
        """Announce the items about to be read, in order, so they are parsed in batches.

        :meth:`read` then parses :data:`PREFETCH_FILES` announced CSVs at a time with one
        polars call (:func:`read_csv_batch`) instead of one call per file (a CSV of ~900 rows
        costs more in polars' per-call set-up than in parsing). Nothing changes in what is
        read: a file the batch cannot take as it is goes through the one-file readers.
        Replaces an earlier announcement.
        """
        self._pending_order = [it.path for it in items]
        self._pending = {p: i for i, p in enumerate(self._pending_order)}
        self._frames = {}

    def _prefetched(self, path: Path) -> _Columns | None:
        cols = self._frames.pop(path, None)
        if cols is not None or path not in self._pending:
            return cols
        start = self._pending[path]
        batch = self._pending_order[start : start + PREFETCH_FILES]
        for p in batch:
            self._pending.pop(p, None)
        self._frames.update(fast_columns_batch(batch))
        return self._frames.pop(path, None)

    # ------------------------------------------------------------------ discovery
    def _is_split_layout(self) -> bool:
        return any(self._split_folders(s) for s in SPLIT_FOLDERS)

    def _split_folders(self, split: str) -> list[Path]:
        names = (SPLIT_FOLDERS[split], *SPLIT_FOLDER_ALIASES[split])
        return [self.raw_root / n for n in names if (self.raw_root / n).is_dir()]

    @staticmethod
    def _csvs_in(folder: Path) -> list[Path]:
        data = folder / "data"
        base = data if data.is_dir() else folder
        # every *.csv entry, also a folder or a broken link of that name: prep rejects those
        # with their reason instead of leaving them out silently
        return sorted(base.glob("*.csv"))

    def discover(self, splits: tuple[str, ...]) -> list[InputItem]:
        """CSV files of ``splits`` (``train``, ``val``, ``test``), sorted by key.

        Requested splits that have no folder are not listed; if none of them has any CSV,
        that is an error.

        Raises:
            InputError: unknown split name, missing raw root, or no CSV found for ``splits``.
        """
        for s in splits:
            if s not in SPLIT_FOLDERS:
                raise InputError(
                    self.raw_root, "unknown split", expected=sorted(SPLIT_FOLDERS), found=s
                )
        if not self.raw_root.is_dir():
            raise InputError(self.raw_root, "raw root folder does not exist")
        found: list[tuple[Path, str]] = []
        if self._is_split_layout():
            for s in splits:
                for folder in self._split_folders(s):
                    found.extend((p, s) for p in self._csvs_in(folder))
        elif self.default_split in splits:
            found.extend((p, self.default_split) for p in self._csvs_in(self.raw_root))
        if not found:
            wanted = ", ".join(f"{SPLIT_FOLDERS[s]}/data/*.csv" for s in splits)
            raise InputError(
                self.raw_root,
                f"no Argoverse 1 CSV files for splits {list(splits)}",
                expected=f"{wanted} (or a flat folder of *.csv read as split "
                f"{self.default_split!r})",
                found="none",
            )
        items = [
            InputItem(
                key=p.relative_to(self.raw_root).as_posix(),
                path=p,
                split=s,
                kind="forecasting_csv",
            )
            for p, s in found
        ]
        return sorted(items, key=lambda it: it.key)

    # ------------------------------------------------------------------ reading
    def read(self, item: InputItem) -> Iterator[Scenario | Rejected]:
        """The one scenario of a CSV, or a :class:`Rejected` if its AGENT is not observed at H.

        Raises:
            SchemaError: missing / renamed columns, non-numeric or missing values, unknown
                OBJECT_TYPE, duplicate (TRACK_ID, TIMESTAMP) rows, empty file.
            InputError: NaN coordinates, not exactly one AGENT, wrong number of time steps,
                several cities.
        """
        check_field_counts(item.path)  # a row cut short (a cut-off file) names its line
        prepared = self._prefetched(item.path)
        sc = None if prepared is None else _pivot_fast(item.path, item.split, prepared)
        if sc is None:
            sc = read_forecasting_csv(item.path, split=item.split)
        h = sc.history_steps
        agent_row = int(sc.target_rows[0])
        if not sc.valid[agent_row, h - 1]:
            yield Rejected(
                key=f"{item.key}#{sc.scenario_id}",
                reason=(
                    f"{item.path}: AGENT {sc.track_ids[agent_row]} is not observed at the last "
                    f"history step {h} (timestamp {sc.timestamps_s[h - 1]!r})"
                ),
            )
            return
        yield sc

    # ------------------------------------------------------------------ maps
    @property
    def map_dir(self) -> Path:
        """The folder holding the vector-map XML files.

        Raises:
            MapError: no candidate folder exists.
        """
        if self._map_dir_option is not None:
            return self._map_dir_option
        candidates = [
            self.raw_root / "map_files",
            self.raw_root.parent / "map_files",
            self.raw_root.parent.parent / "map_files",
        ]
        for c in candidates:
            if c.is_dir():
                return c
        raise MapError(
            candidates[0],
            "Argoverse map folder not found",
            expected=" or ".join(str(c) for c in candidates[:2]),
            found="none",
        )

    def map_file(self, city: str) -> Path:
        """The vector-map XML of ``city`` (``PIT`` / ``MIA``).

        Raises:
            MapError: no ``pruned_argoverse_{city}_*_vector_map.xml`` in the map folder.
        """
        folder = self.map_dir
        files = sorted(
            p for p in folder.glob("pruned_argoverse_*_vector_map.xml") if city_of_map_file(p)
        )
        for p in files:
            if city_of_map_file(p) == city:
                return p
        raise MapError(
            folder,
            f"no vector map for city {city!r}",
            expected=f"pruned_argoverse_{city}_*_vector_map.xml",
            found=[p.name for p in files] or "none",
        )

    def map_index(self, location: str) -> MapIndex:
        """The map index of city ``location``, built on first use and kept on this adapter."""
        index = self._indexes.get(location)
        if index is None:
            vm = read_argoverse_vector_map(
                self.map_file(location), name=location, lane_width_m=self.lane_width_m
            )
            index = MapIndex(vm)
            self._indexes[location] = index
        return index


# ---------------------------------------------------------------------- CSV reading
def _expected_steps(split: str) -> int:
    return HISTORY_STEPS if split == "test" else HISTORY_STEPS + FUTURE_STEPS


#: Column types of the fast reader (anything that does not parse exactly as these goes
#: through the careful reader, which names the offending line / column).
_FAST_SCHEMA: dict[str, Any] = {
    "TIMESTAMP": pl.Float64,
    "X": pl.Float64,
    "Y": pl.Float64,
    "OBJECT_TYPE": pl.Enum(list(OBJECT_TYPES)),
}


def read_forecasting_csv(path: Path, *, split: str, frame: pl.DataFrame | None = None) -> Scenario:
    """One Argoverse 1 forecasting CSV → :class:`Scenario` (world frame; kinematics NaN).

    Vectorised: rows are pivoted to (A, S) arrays by the ranks of tracks and timestamps.
    Agent order: the AGENT first, then the AV, then the others in order of first appearance.

    A fast reader (one typed ``pl.read_csv``, numpy for the rest) handles well-formed files;
    any file it does not accept exactly is read again by the careful reader, which gives the
    same result for good files and the precise error for bad ones.

    Args:
        path: The CSV.
        split: Its split (sets the expected number of steps).
        frame: The file already parsed with the fast reader's types (by
            :func:`read_csv_batch`); the file is read when None.

    Raises:
        SchemaError / InputError: see :meth:`Argoverse1Adapter.read`.
    """
    path = Path(path)
    fast = _read_fast(path, split, frame)
    if fast is not None:
        return fast
    return _read_careful(path, split)


def read_csv_batch(paths: list[Path]) -> dict[Path, pl.DataFrame]:
    """Parse many forecasting CSVs with one polars call; path → the frame ``_read_fast`` reads.

    See :func:`_read_csv_joined`; files it leaves out are not in the result.
    """
    joined = _read_csv_joined(paths)
    if joined is None:
        return {}
    df, kept = joined
    out: dict[Path, pl.DataFrame] = {}
    start = 0
    for p, n in kept:
        out[p] = df.slice(start, n)
        start += n
    return out


def _read_csv_joined(paths: list[Path]) -> tuple[pl.DataFrame, list[tuple[Path, int]]] | None:
    """One frame of many forecasting CSVs and (path, rows) of each file in it, in order.

    The bodies of files with the same header line are joined under one header and parsed
    once (cut back into files by their line counts). Files this cannot represent exactly
    (another header, quotes, CR, no rows) are left out, and everything is (None) when the
    joined parse fails or its row count differs from the line counts (a malformed value, a
    blank line somewhere): the caller reads what is missing one file at a time, which
    reports any error precisely.
    """
    blobs: list[tuple[Path, bytes]] = []
    for p in paths:
        try:
            blobs.append((p, Path(p).read_bytes()))
        except OSError:
            continue  # the one-file reader reports it
    if not blobs:
        return None
    head = blobs[0][1].split(b"\n", 1)[0] + b"\n"
    parts: list[memoryview | bytes] = [head]
    kept: list[tuple[Path, int]] = []
    for p, blob in blobs:
        if not blob.startswith(head) or b'"' in blob or b"\r" in blob:
            continue
        body = memoryview(blob)[len(head) :]
        rows = blob.count(b"\n") - 1
        if not blob.endswith(b"\n"):
            rows += 1
        if rows < 1:
            continue
        parts.append(body)
        if not blob.endswith(b"\n"):
            parts.append(b"\n")
        kept.append((p, rows))
    if not kept:
        return None
    try:
        df = pl.read_csv(
            b"".join(parts), has_header=True, infer_schema=False, schema_overrides=_FAST_SCHEMA
        )
    except (pl.exceptions.PolarsError, UnicodeDecodeError, ValueError):
        return None
    if df.height != sum(n for _, n in kept):
        return None
    return df, kept


@dataclass(frozen=True)
class _Columns:
    """The parsed rows of one CSV that :func:`_pivot` turns into a scenario (N rows, A tracks).

    Attributes:
        numeric: ``TIMESTAMP``, ``X``, ``Y`` → (N,) float64 (finite).
        otype_code: (N,) index into :data:`OBJECT_TYPES`.
        agent_of_row: (N,) dense track index of each row (any order of the distinct tracks).
        track_names: (N,) track id of each row.
        city: The file's ``CITY_NAME`` (the scenario's location).
        first_row: (A,) first row of each track (computed when None).
        names_of_track: (A,) str id of each track (taken from ``track_names`` when None).
    """

    numeric: dict[str, np.ndarray]
    otype_code: np.ndarray
    agent_of_row: np.ndarray
    track_names: pl.Series
    city: str
    first_row: np.ndarray | None = None
    names_of_track: np.ndarray | None = None


def _pivot_fast(path: Path, split: str, c: _Columns) -> Scenario | None:
    """:func:`_pivot` of prepared columns; None where the careful reader must decide."""
    try:
        return _pivot(path, split, c)
    except (InputError, SchemaError):
        return None


def fast_columns_batch(paths: list[Path]) -> dict[Path, _Columns]:
    """:func:`_read_csv_joined`, then the fast reader's column checks once for the whole batch.

    Per file the same checks as :func:`_read_fast` (no empty cell, finite numbers, one city
    without surrounding spaces, track ids without surrounding spaces), done with one polars /
    numpy pass over the batch instead of a dozen small calls per file; track indices are in
    order of first appearance in the file, as arrow's dictionary encoding of the file gives
    them. A file that fails a check is left out (the one-file readers decide about it).
    """
    joined = _read_csv_joined(paths)
    if joined is None:
        return {}
    df, kept = joined
    if any(c not in df.columns for c in REQUIRED_COLUMNS):
        return {}
    any_null = df.select(
        pl.any_horizontal(*(pl.col(c).is_null() for c in REQUIRED_COLUMNS))
    ).to_series()
    nulls = any_null.to_numpy()
    numeric = {c: df[c].to_numpy().astype(np.float64, copy=False) for c in ("TIMESTAMP", "X", "Y")}
    finite = (
        np.isfinite(numeric["TIMESTAMP"]) & np.isfinite(numeric["X"]) & np.isfinite(numeric["Y"])
    )
    ok_row = finite & ~nulls
    city_enc = _as_array(df["CITY_NAME"].to_arrow()).dictionary_encode()
    # (empty cells, whose rows fail ok_row, get code 0 instead of a NaN)
    city_code = pc.fill_null(city_enc.indices, 0).to_numpy(zero_copy_only=False)
    city_names = city_enc.dictionary.to_pylist()
    track_col = df["TRACK_ID"]
    track_enc = _as_array(track_col.to_arrow()).dictionary_encode()
    track_code = pc.fill_null(track_enc.indices, 0).to_numpy(zero_copy_only=False)
    track_code = track_code.astype(np.int64)
    track_names = track_enc.dictionary.to_pylist()
    track_stripped = np.array([t == t.strip() for t in track_names], dtype=bool)
    otype_code = df["OBJECT_TYPE"].to_physical().fill_null(0).to_numpy().astype(np.int64)
    out: dict[Path, _Columns] = {}
    start = 0
    for path, n in kept:
        end = start + n
        sl = slice(start, end)
        start = end
        if not ok_row[sl].all():
            continue
        cc = city_code[sl]
        if cc.min() != cc.max():
            continue
        city = str(city_names[int(cc[0])])
        if city != city.strip():
            continue
        codes = track_code[sl]
        uniq, first_idx, inverse = np.unique(codes, return_index=True, return_inverse=True)
        if not track_stripped[uniq].all():
            continue
        order = np.argsort(first_idx, kind="stable")  # tracks by first appearance
        rank = np.empty_like(order)
        rank[order] = np.arange(order.size)
        out[path] = _Columns(
            numeric={c: a[sl] for c, a in numeric.items()},
            otype_code=otype_code[sl],
            agent_of_row=rank[inverse].astype(np.int64),
            track_names=track_col.slice(end - n, n),
            city=city,
            first_row=first_idx[order].astype(np.int64),
            names_of_track=np.array([track_names[int(u)] for u in uniq[order]]).astype(str),
        )
    return out


def _read_fast(path: Path, split: str, frame: pl.DataFrame | None = None) -> Scenario | None:
    """The scenario of a well-formed CSV, or None when the careful reader must decide."""
    if frame is not None:
        df = frame
    else:
        try:  # from bytes: skips polars' scan set-up, measurably faster for small files
            df = pl.read_csv(
                path.read_bytes(),
                has_header=True,
                infer_schema=False,
                schema_overrides=_FAST_SCHEMA,
            )
        except (pl.exceptions.PolarsError, OSError, UnicodeDecodeError, ValueError):
            return None
    if df.height == 0 or any(c not in df.columns for c in REQUIRED_COLUMNS):
        return None
    if any(df[c].null_count() for c in REQUIRED_COLUMNS):
        return None
    numeric = {c: df[c].to_numpy().astype(np.float64, copy=False) for c in ("TIMESTAMP", "X", "Y")}
    if not all(np.isfinite(a).all() for a in numeric.values()):
        return None
    city_col = df["CITY_NAME"]
    if city_col.n_unique() != 1:
        return None
    city = str(city_col[0])
    if city != city.strip():
        return None
    track_col = df["TRACK_ID"]
    # arrow's dictionary encoding numbers the distinct ids in order of first appearance
    encoded = _as_array(track_col.to_arrow()).dictionary_encode()
    agent_of_row = encoded.indices.to_numpy(zero_copy_only=False).astype(np.int64)
    names_of_track = encoded.dictionary.to_numpy(zero_copy_only=False).astype(str)
    running_max = np.maximum.accumulate(agent_of_row)
    first_row = np.flatnonzero(np.concatenate([[True], running_max[1:] > running_max[:-1]]))
    n_tracks = names_of_track.size
    if first_row.size != n_tracks or not np.array_equal(
        agent_of_row[first_row], np.arange(n_tracks)
    ):
        return None
    if any(t != t.strip() for t in names_of_track.tolist()):
        return None
    otypes = _as_array(df["OBJECT_TYPE"].to_arrow())
    categories = otypes.dictionary.to_pylist()
    if any(c not in OBJECT_TYPES for c in categories):
        return None
    lookup = np.array([OBJECT_TYPES.index(c) for c in categories], dtype=np.int64)
    otype_code = lookup[otypes.indices.to_numpy(zero_copy_only=False)]
    try:
        sc = _pivot(
            path,
            split,
            _Columns(
                numeric,
                otype_code,
                agent_of_row.astype(np.int64),
                track_col,
                city,
                first_row.astype(np.int64),
                names_of_track,
            ),
        )
    except (InputError, SchemaError):
        return None
    return sc


def _as_array(values: Any) -> Any:
    """One pyarrow Array from an Array or ChunkedArray."""
    return values.combine_chunks() if hasattr(values, "combine_chunks") else values


def _line_of(row: int) -> int:
    """The 1-based file line of data row ``row`` (0-based, after the header line)."""
    return int(row) + 2


def _read_text_table(path: Path) -> pl.DataFrame:
    """The CSV as strings, its header stripped and complete, at least one data row.

    Raises:
        InputError: the file cannot be read.
        SchemaError: empty file, not a readable CSV, wrong header, missing columns, no rows.
    """
    try:
        size = path.stat().st_size
    except OSError as e:
        raise InputError(path, f"cannot read file: {e.strerror or e}") from None
    if size == 0:
        raise SchemaError(path, "empty file", expected="a CSV header and rows", found="0 bytes")
    try:
        df = pl.read_csv(path, infer_schema=False, has_header=True)
    except (pl.exceptions.PolarsError, OSError, UnicodeDecodeError) as e:
        raise _unreadable_csv(path, e) from None
    header = [c.strip().lstrip("\ufeff") for c in df.columns]
    df.columns = header
    missing = [c for c in REQUIRED_COLUMNS if c not in header]
    if len(missing) == len(REQUIRED_COLUMNS):
        raise SchemaError(
            path,
            "wrong header: the first line is not the Argoverse 1 CSV header",
            line=1,
            expected=",".join(REQUIRED_COLUMNS),
            found=",".join(header),
        )
    if missing:
        unknown = [c for c in header if c not in REQUIRED_COLUMNS]
        raise SchemaError(
            path,
            "missing column"
            + ("s" if len(missing) > 1 else "")
            + (f"; unexpected columns {unknown}" if unknown else ""),
            line=1,
            column=missing[0] if len(missing) == 1 else ",".join(missing),
            expected=",".join(REQUIRED_COLUMNS),
            found=",".join(header),
        )
    if df.height == 0:
        raise SchemaError(path, "header only, no data rows", line=2, expected=">= 1 row", found=0)
    return df


def _parsed_cells(df: pl.DataFrame) -> pl.DataFrame:
    """One polars pass (one collect): numbers, object-type codes, track ranks, city, nulls."""
    stripped = {c: pl.col(c).str.strip_chars() for c in REQUIRED_COLUMNS}
    otype_codes = {t: i for i, t in enumerate(OBJECT_TYPES)}
    return df.select(
        *(stripped[c].cast(pl.Float64, strict=False).alias(c) for c in ("TIMESTAMP", "X", "Y")),
        stripped["OBJECT_TYPE"]
        .replace_strict(otype_codes, default=-1, return_dtype=pl.Int8)
        .alias("otype"),
        (stripped["TRACK_ID"].rank("dense") - 1).cast(pl.Int64).alias("track"),
        stripped["CITY_NAME"].alias("city"),
        pl.any_horizontal(*(pl.col(c).is_null() for c in REQUIRED_COLUMNS)).alias("any_null"),
    )


def _bad_cell(
    path: Path, df: pl.DataFrame, kind: type[InputError], problem: str, where: tuple[int, str]
) -> InputError:
    """``kind`` naming a cell ``(row, column)`` (line, column) and its stripped text as found."""
    row, column = where
    expected = "a number" if kind is SchemaError else "a finite number"
    found = repr(df[column][row].strip())
    return kind(path, problem, line=_line_of(row), column=column, expected=expected, found=found)


def _numeric_columns(path: Path, df: pl.DataFrame, cols: pl.DataFrame) -> dict[str, np.ndarray]:
    """``TIMESTAMP``, ``X``, ``Y`` as (N,) float64, every cell a finite number.

    Raises:
        SchemaError: an empty cell (any column) or a non-numeric one.
        InputError: a non-finite number.
    """
    any_null = cols["any_null"].to_numpy()
    if any_null.any():
        r = int(np.flatnonzero(any_null)[0])
        c = next(c for c in REQUIRED_COLUMNS if df[c][r] is None)
        raise SchemaError(
            path, "missing value", line=_line_of(r), column=c, expected="a value", found="empty"
        )
    numeric: dict[str, np.ndarray] = {}
    for c in ("TIMESTAMP", "X", "Y"):
        arr = cols[c].to_numpy()
        bad_mask = cols[c].is_null().to_numpy() if cols[c].null_count() else None
        if bad_mask is not None:
            r = int(np.flatnonzero(bad_mask)[0])
            raise _bad_cell(path, df, SchemaError, "non-numeric value", (r, c))
        arr = arr.astype(np.float64, copy=False)
        nonfinite = np.flatnonzero(~np.isfinite(arr))
        if nonfinite.size:
            problem = "non-finite value (NaN coordinate or timestamp)"
            raise _bad_cell(path, df, InputError, problem, (int(nonfinite[0]), c))
        numeric[c] = arr
    return numeric


def _object_types_and_city(
    path: Path, df: pl.DataFrame, cols: pl.DataFrame
) -> tuple[np.ndarray, str]:
    """(N,) object-type codes (all known) and the file's one city.

    Raises:
        SchemaError: an unknown ``OBJECT_TYPE``.
        InputError: more than one city.
    """
    otype_code = cols["otype"].to_numpy()
    bad_type = np.flatnonzero(otype_code < 0)
    if bad_type.size:
        r = int(bad_type[0])
        raise SchemaError(
            path,
            "unknown OBJECT_TYPE",
            line=_line_of(r),
            column="OBJECT_TYPE",
            expected="/".join(OBJECT_TYPES),
            found=df["OBJECT_TYPE"][r].strip(),
        )
    city_col = cols["city"]
    if city_col.n_unique() != 1:
        first_other = int(np.flatnonzero((city_col != city_col[0]).to_numpy())[0])
        raise InputError(
            path,
            "more than one city in one scenario",
            line=_line_of(first_other),
            column="CITY_NAME",
            expected="one city",
            found=sorted(city_col.unique().to_list()),
        )
    return otype_code, str(city_col[0])


def _read_careful(path: Path, split: str) -> Scenario:
    """Reads everything as strings and checks every cell; raises the precise error."""
    df = _read_text_table(path)
    cols = _parsed_cells(df)
    numeric = _numeric_columns(path, df, cols)
    otype_code, city = _object_types_and_city(path, df, cols)
    agent_of_row = cols["track"].to_numpy()  # (N,) dense rank of the track id (sorted ids)
    track_names = df["TRACK_ID"].str.strip_chars()
    return _pivot(path, split, _Columns(numeric, otype_code, agent_of_row, track_names, city))


def _track_types(path: Path, c: _Columns, first_row: np.ndarray) -> np.ndarray:
    """(A,) object-type code of each track: one per track, exactly one AGENT track.

    Raises:
        SchemaError: a track that changes ``OBJECT_TYPE`` (naming its first such line).
        InputError: not exactly one AGENT track.
    """
    otype_code, agent_of_row = c.otype_code, c.agent_of_row
    types_of_track = otype_code[first_row]
    inconsistent = np.flatnonzero(otype_code != types_of_track[agent_of_row])
    if inconsistent.size:
        r = int(inconsistent[0])
        raise SchemaError(
            path,
            f"track {c.track_names[r]} changes OBJECT_TYPE",
            line=_line_of(r),
            column="OBJECT_TYPE",
            expected=OBJECT_TYPES[types_of_track[agent_of_row[r]]],
            found=OBJECT_TYPES[otype_code[r]],
        )
    agents = np.flatnonzero(types_of_track == OBJECT_TYPES.index("AGENT"))
    if agents.size != 1:
        names = c.track_names.gather(first_row[agents]).to_list()
        raise InputError(
            path,
            "expected exactly one AGENT track",
            column="OBJECT_TYPE",
            expected=1,
            found=f"{agents.size} ({names})",
        )
    return types_of_track


def _agent_order(types_of_track: np.ndarray, first_row: np.ndarray) -> np.ndarray:
    """(A,) old track index in scenario row order: AGENT, AV, others by first appearance."""
    agent_code, av_code = OBJECT_TYPES.index("AGENT"), OBJECT_TYPES.index("AV")
    rank_key = np.where(types_of_track == agent_code, 0, np.where(types_of_track == av_code, 1, 2))
    return np.lexsort((first_row, rank_key))


def _check_one_row_per_cell(path: Path, c: _Columns, flat: np.ndarray, n_cells: int) -> None:
    """At most one row per (track, timestamp) cell (``flat``: (N,) cell of each row).

    Raises:
        SchemaError: naming the second row of the first duplicated cell.
    """
    counts = np.bincount(flat, minlength=n_cells)
    if counts.max() > 1:
        dup_cell = int(np.argmax(counts > 1))
        r = int(np.flatnonzero(flat == dup_cell)[1])
        raise SchemaError(
            path,
            f"duplicate row for track {c.track_names[r]} at one timestamp",
            line=_line_of(r),
            column="TIMESTAMP",
            expected="one row per track and timestamp",
            found=f"{int(counts[dup_cell])} rows",
        )


def _check_time_order(path: Path, ts: np.ndarray) -> None:
    """Timestamps are >= 0 and never decrease from one row to the next.

    Raises:
        InputError: naming the first negative or decreasing row.
    """
    if ts.min() < 0:
        r = int(np.argmax(ts < 0))
        raise InputError(
            path, "negative timestamp", line=_line_of(r), column="TIMESTAMP",
            expected="a time >= 0 s", found=repr(float(ts[r])),
        )  # fmt: skip
    back = np.flatnonzero(np.diff(ts) < 0)
    if back.size:
        r = int(back[0]) + 1
        raise InputError(
            path, "time runs backwards (rows must be in time order)", line=_line_of(r),
            column="TIMESTAMP", expected=f">= {float(ts[r - 1])!r} (the row before)",
            found=repr(float(ts[r])),
        )  # fmt: skip


def _pivot(path: Path, split: str, c: _Columns) -> Scenario:
    """Rows → (A, S) arrays.

    Args:
        path: The CSV file (named in errors).
        split: Split name; sets the expected number of timestamps (test: history only).
        c: The parsed rows.
    """
    agent_of_row = c.agent_of_row
    uniq_ts, step = _ranks(c.numeric["TIMESTAMP"])
    want = _expected_steps(split)
    if uniq_ts.size != want:
        raise InputError(
            path,
            f"wrong number of distinct timestamps for split {split!r}",
            column="TIMESTAMP",
            expected=want,
            found=int(uniq_ts.size),
        )
    first_row = c.first_row
    if first_row is None:
        n_tracks = int(agent_of_row.max()) + 1
        first_row = np.full(n_tracks, agent_of_row.size, dtype=np.int64)
        np.minimum.at(first_row, agent_of_row, np.arange(agent_of_row.size))
    order = _agent_order(_track_types(path, c, first_row), first_row)
    new_of_old = np.empty_like(order)
    new_of_old[order] = np.arange(order.size)
    a_row = new_of_old[agent_of_row]
    n_agents, n_steps = order.size, uniq_ts.size
    names_of_track = c.names_of_track
    if names_of_track is None:
        names_of_track = c.track_names.gather(first_row).to_numpy().astype(str)
    track_ids = names_of_track[order].astype(str)

    flat = a_row * n_steps + step
    _check_one_row_per_cell(path, c, flat, n_agents * n_steps)
    _check_time_order(path, c.numeric["TIMESTAMP"])
    xy = np.zeros((n_agents, n_steps, 2), dtype=np.float64)
    xy[a_row, step, 0] = c.numeric["X"]
    xy[a_row, step, 1] = c.numeric["Y"]
    valid = np.zeros((n_agents, n_steps), dtype=bool)
    valid[a_row, step] = True

    return Scenario(
        dataset=Argoverse1Adapter.name,
        split=split,
        location=c.city,
        scenario_id=path.stem,
        scenario_label=ScenarioLabel.URBAN,
        track_ids=track_ids,
        agent_type=np.full(n_agents, AgentType.VEHICLE.code, dtype=np.uint8),
        xy=xy,
        vel=np.full((n_agents, n_steps, 2), np.nan),
        heading=np.full((n_agents, n_steps), np.nan),
        valid=valid,
        size=np.full((n_agents, 2), np.nan, dtype=np.float32),
        timestamps_s=uniq_ts.astype(np.float64),
        history_steps=HISTORY_STEPS,
        target_rows=np.array([0], dtype=np.int64),
        source=str(path),
    )


def _ranks(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``np.unique(values, return_inverse=True)``, without a sort when already sorted."""
    if values.size and bool(np.all(values[1:] >= values[:-1])):
        new = np.concatenate([[True], values[1:] != values[:-1]])
        return values[new], np.cumsum(new) - 1
    return np.unique(values, return_inverse=True)


def _unreadable_csv(path: Path, err: Exception) -> SchemaError:
    """A SchemaError for a CSV that polars cannot parse; names the first ragged line if any."""
    try:
        lines = np.array(path.read_text(errors="replace").splitlines())
    except OSError:
        lines = np.zeros(0, dtype=str)
    if lines.size > 1:
        n_fields = np.char.count(lines, ",") + 1
        bad = np.flatnonzero(n_fields != n_fields[0])
        if bad.size:
            return SchemaError(
                path,
                "wrong number of fields",
                line=int(bad[0]) + 1,
                expected=f"{int(n_fields[0])} fields as in the header",
                found=int(n_fields[bad[0]]),
            )
    text = str(err).strip()
    first = text.splitlines()[0] if text else type(err).__name__
    return SchemaError(path, f"not a readable CSV: {first}")
