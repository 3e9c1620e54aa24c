"""INTERACTION v1.2 adapter: case files (train / val / test) and raw recordings.

Layout under ``raw_root`` (the v1.2 release)::

    train/<LOCATION>_train.csv            case files, 40 frames per case (H=10, T=30)
    val/<LOCATION>_val.csv
    test_*/<LOCATION>_*.csv                test case files: 10 frames, ``track_to_predict``
    recorded_trackfiles/<LOCATION>/vehicle_tracks_NNN.csv, pedestrian_tracks_NNN.csv
    maps/<LOCATION>.osm, <LOCATION>.osm_xy  (or ``map_dir``, or ``raw_root/../maps``)

Decisions (documented in docs/datasets/interaction.md):

* ``agent_type`` ``car``/``truck``/``bus``/... → VEHICLE; ``pedestrian/bicycle`` → PEDESTRIAN
  (INTERACTION does not tell cyclists from pedestrians). A missing ``agent_type`` column (or an
  empty value) defaults by the file: ``vehicle_tracks`` → vehicle, ``pedestrian_tracks`` →
  pedestrian, case files → pedestrian when the track id starts with ``P`` else vehicle.
* ``psi_rad`` / ``length`` / ``width`` missing (column or value) → NaN; heading then comes from
  motion (:func:`~gneva_data.scenario.complete_kinematics`).
* Steps are the dense rank of ``frame_id`` within a case; a case must have exactly 40 (test: 10)
  distinct, consecutive frames.
* Recordings: one :class:`InputItem` per ``vehicle_tracks_NNN.csv``; its pedestrians are every
  ``pedestrian_tracks_*.csv`` of the folder when the folder has a single vehicle file, else the
  ``pedestrian_tracks_NNN.csv`` with the same ``NNN``. Recordings are cut like the devkit: 40-frame
  blocks starting at the first frame and every 20 frames after it; a block is a case when a
  vehicle is present in all its 40 frames; cases are numbered 1.. in block order, scenario id
  ``NNN-<case>``; frame ids / timestamps are made relative (frame 1..40, t = 0.1 s * frame).
* Recording splits: with the official list of validation recordings
  (``recorded_trackfiles/validation-set-list*.txt``, or ``val_list``), every block of a listed
  recording is ``val`` and every other recording is ``train``
  (:mod:`gneva_data.sources.interaction_val_list`); without a list every recording gets
  ``recording_split`` (default ``train``). :meth:`InteractionAdapter.split_report` says which
  policy applied and what in the list does not match the disk (for the manifest).
* Held-out divisions group a recording's samples together (its blocks overlap by 20 frames):
  recording items have ``group_unit = input``; case-file cases are groups of their own.
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from gneva_data.csv_rows import check_field_counts
from gneva_data.errors import ConfigError, InputError, MapError, SchemaError
from gneva_data.maps.lanelet2 import read_lanelet2_map
from gneva_data.maps.vector_map import MapIndex
from gneva_data.scenario import Scenario
from gneva_data.sources.base import GroupUnit, InputItem, Rejected, SplitPolicy
from gneva_data.sources.interaction_val_list import (
    ValListReport,
    compare_with_disk,
    find_val_list,
    read_val_list,
)
from gneva_data.types import AgentType, scenario_label_from_location

CASE_COLUMNS = ("case_id", "track_id", "frame_id", "x", "y", "vx", "vy")
RECORDING_COLUMNS = ("track_id", "frame_id", "x", "y", "vx", "vy")
OPTIONAL_FLOAT_COLUMNS = ("psi_rad", "length", "width")
BLOCK_STEPS = 40
BLOCK_STRIDE = 20
FRAME_DT_S = 0.1

_VEHICLE_WORDS = ("car", "truck", "bus", "van", "vehicle", "motorcycle", "trailer")
_SPLIT_SUFFIX = re.compile(r"_(train|val|test|obs)$")
_TRACKS_FILE = re.compile(r"^(vehicle|pedestrian)_tracks_(\d+)\.csv$")


def location_from_stem(stem: str) -> str:
    """``DR_USA_Intersection_EP0_train`` → ``DR_USA_Intersection_EP0``."""
    return _SPLIT_SUFFIX.sub("", stem)


def _agent_type_codes(types: np.ndarray, default_codes: np.ndarray) -> np.ndarray:
    """(N,) uint8 AgentType codes from raw agent_type strings (None → default)."""
    out = default_codes.astype(np.uint8).copy()
    uniq, inv = np.unique(np.asarray(types, dtype=object).astype(str), return_inverse=True)
    mapped = np.empty(len(uniq), np.int16)
    for i, u in enumerate(uniq):
        low = u.lower()
        if u == "None" or u == "":
            mapped[i] = -1
        elif "pedestrian" in low or "bicycle" in low:
            mapped[i] = AgentType.PEDESTRIAN.code
        elif any(w in low for w in _VEHICLE_WORDS):
            mapped[i] = AgentType.VEHICLE.code
        else:
            mapped[i] = AgentType.UNKNOWN.code
    m = mapped[inv]
    out[m >= 0] = m[m >= 0]
    return out


def _agent_type_codes_of_series(types: pl.Series, default_codes: np.ndarray) -> np.ndarray:
    """:func:`_agent_type_codes` of a string column, mapping each distinct value once."""
    filled = types.fill_null("None")  # as ``np.asarray(..., object).astype(str)`` spells None
    uniq = filled.unique().to_numpy().astype(str)
    codes = _agent_type_codes(uniq, np.full(uniq.size, 255, dtype=np.uint8)).astype(np.int16)
    codes[codes == 255] = -1  # "None" / "": keep the default
    lookup = dict(zip(uniq.tolist(), codes.tolist(), strict=True))
    m = filled.replace_strict(lookup, return_dtype=pl.Int16).to_numpy()
    out = default_codes.astype(np.uint8).copy()
    out[m >= 0] = m[m >= 0]
    return out


#: InputItem kind of a recording skipped by the "auto" policy (its location has case files).
RECORDING_WITH_CASES = "recording_with_case_files"

#: Columns parsed as numbers by the typed first read (:meth:`InteractionAdapter._load_csv`).
NUMERIC_COLUMNS = (
    "case_id", "frame_id", "timestamp_ms", "x", "y", "vx", "vy", "psi_rad", "length", "width",
    "track_to_predict", "interesting_agent",
)  # fmt: skip


class _NeedStrings(Exception):
    """The typed read met something only the string read can judge (or name) exactly."""


class InteractionAdapter:
    """INTERACTION v1.2 :class:`~gneva_data.sources.base.SourceAdapter` (see module doc).

    Args:
        raw_root: Folder with ``train/``, ``val/``, ``test_*/``, ``recorded_trackfiles/``, ``maps/``.
        map_dir: Map folder (default ``raw_root/maps``, else ``raw_root/../maps``).
        map_format: ``auto`` (``.osm_xy`` if present, else ``.osm``), ``osm`` or ``osm_xy``.
        recording_split: Split given to cases cut from raw recordings when there is no
            validation list (or ``use_val_list`` is False).
        val_list: The official validation list to use (default: the one
            ``recorded_trackfiles/validation-set-list*.txt``, if there is one).
        use_val_list: False ignores any validation list (every recording gets
            ``recording_split``).
        include_recordings: ``True``: read raw recordings; ``False``: ignore them; ``None``
            (default, "auto"): read a location's recordings only when none of the location's
            case files is among the discovered inputs. The case files are cut from the same
            recordings, so reading both would duplicate every case (and put val cases into
            the recordings' split). Under "auto" a skipped recording is still listed and
            read as one :class:`Rejected` with that reason, so the manifest accounts for it.
    """

    name = "interaction"
    history_steps = 10
    future_steps = 30

    def __init__(
        self,
        raw_root: Path,
        *,
        map_dir: Path | None = None,
        map_format: str = "auto",
        recording_split: str = "train",
        include_recordings: bool | None = None,
        val_list: Path | str | None = None,
        use_val_list: bool = True,
    ) -> None:
        if map_format not in ("auto", "osm", "osm_xy"):
            raise ConfigError(
                f"INTERACTION map_format {map_format!r}: expected 'auto', 'osm' or 'osm_xy'"
            )
        self.raw_root = Path(raw_root)
        self.map_dir = None if map_dir is None else Path(map_dir)
        self.map_format = map_format
        self.recording_split = recording_split
        self.include_recordings = include_recordings
        self.val_list = None if val_list is None else Path(val_list)
        self.use_val_list = use_val_list
        self._split_report: ValListReport | None = None
        self._maps: dict[str, MapIndex] = {}

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_maps"] = {}  # map indexes are rebuilt lazily in each process
        return state

    # ------------------------------------------------------------------ discovery
    def discover(self, splits: tuple[str, ...]) -> list[InputItem]:
        """Case files of ``splits`` (folder ``train``, ``val``, ``test*``) and recordings."""
        root = self.raw_root
        if not root.is_dir():
            raise InputError(root, "INTERACTION raw root does not exist")
        items: list[InputItem] = []
        for folder in sorted(p for p in root.iterdir() if p.is_dir()):
            split = "test" if folder.name.startswith("test") else folder.name
            if split not in ("train", "val", "test") or split not in splits:
                continue
            for f in sorted(folder.glob("*.csv")):
                items.append(
                    InputItem(
                        key=f.relative_to(root).as_posix(),
                        path=f,
                        split=split,
                        location=location_from_stem(f.stem),
                        kind="case_file",
                    )
                )
        rec = root / "recorded_trackfiles"
        self._split_report = None
        if self.include_recordings is not False and rec.is_dir():
            with_cases = {i.location for i in items}
            files = sorted(rec.glob("*/vehicle_tracks_*.csv"))
            split_of, policy = self._recording_splits(rec, files)
            for f in files:
                split = split_of[f]
                if split not in splits:
                    continue
                duplicate = self.include_recordings is None and f.parent.name in with_cases
                items.append(
                    InputItem(
                        key=f.relative_to(root).as_posix(),
                        path=f,
                        split=split,
                        location=f.parent.name,
                        kind=RECORDING_WITH_CASES if duplicate else "recording",
                        split_policy=policy,
                        group_unit=GroupUnit.INPUT,
                    )
                )
        if not items:
            raise InputError(
                root,
                f"no INTERACTION inputs for splits {list(splits)}",
                expected="train/*.csv, val/*.csv, test_*/*.csv or "
                "recorded_trackfiles/<LOCATION>/vehicle_tracks_*.csv",
                found=sorted(p.name for p in root.iterdir()),
            )
        return sorted(items, key=lambda i: i.key)

    def _recording_splits(
        self, rec: Path, files: list[Path]
    ) -> tuple[dict[Path, str], SplitPolicy]:
        """Split of every recording file, the policy that gave it, and the report."""
        list_path = None
        if self.use_val_list:
            list_path = self.val_list if self.val_list is not None else find_val_list(rec)
        if list_path is None:
            counts = {self.recording_split: len(files)} if files else {}
            self._split_report = ValListReport(
                policy=SplitPolicy.RECORDING_SPLIT.value, recordings=counts
            )
            return {f: self.recording_split for f in files}, SplitPolicy.RECORDING_SPLIT
        if not list_path.is_file():
            raise InputError(
                list_path,
                "validation list not found",
                expected="an existing validation-set-list*.txt file",
                found="no such file",
            )
        vlist = read_val_list(list_path)
        on_disk: dict[str, list[str]] = {}
        for d in sorted(p for p in rec.iterdir() if p.is_dir()):
            on_disk[d.name] = []
        for f in files:
            on_disk[f.parent.name].append(f.stem)
        absolute = Path(os.path.abspath(list_path))  # symlinks kept: the path as laid out
        try:
            shown = absolute.relative_to(os.path.abspath(self.raw_root)).as_posix()
        except ValueError:
            shown = str(absolute)
        self._split_report = compare_with_disk(vlist, on_disk, shown)
        split_of = {f: "val" if vlist.is_val(f.parent.name, f.stem) else "train" for f in files}
        return split_of, SplitPolicy.VAL_LIST

    def split_report(self) -> dict[str, Any] | None:
        """How the last :meth:`discover` gave recordings their splits (None: no recordings).

        Keys: ``policy`` (``val_list`` or ``recording_split``), ``val_list`` (path, relative
        to the raw root when inside it), ``val_list_sha256``, ``recordings`` (per split),
        ``val_recordings``, ``missing_locations`` (listed, not on disk, with their stems),
        ``missing_recordings`` (listed under a location on disk, file absent),
        ``unlisted_locations`` (on disk, not in the list: all ``train``).
        """
        return None if self._split_report is None else self._split_report.as_dict()

    # ----------------------------------------------------------------------- maps
    def map_path(self, location: str) -> Path:
        """The map file of ``location`` (raises MapError listing where it looked)."""
        dirs = (
            [self.map_dir]
            if self.map_dir is not None
            else [self.raw_root / "maps", self.raw_root.parent / "maps"]
        )
        suffixes = {"auto": (".osm_xy", ".osm"), "osm": (".osm",), "osm_xy": (".osm_xy",)}
        tried = []
        for suffix in suffixes[self.map_format]:
            for d in dirs:
                p = d / f"{location}{suffix}"
                tried.append(str(p))
                if p.is_file():
                    return p
        raise MapError(None, f"no map for location {location!r}", expected=tried, found="none")

    def map_index(self, location: str) -> MapIndex:
        """The (cached, lazily built) map index of ``location``."""
        if location not in self._maps:
            vm = read_lanelet2_map(self.map_path(location), name=location)
            self._maps[location] = MapIndex(vm)
        return self._maps[location]

    # ---------------------------------------------------------------------- read
    def read(self, item: InputItem) -> Iterator[Scenario | Rejected]:
        """Scenarios of one case file or raw recording; unusable ones as :class:`Rejected`.

        Under ``include_recordings=None`` ("auto") a recording whose location also has case
        files is yielded as one :class:`Rejected` (the cases are cut from the same recordings).

        Raises:
            InputError: (a subclass naming file, line, column) when the whole file is unusable.
        """
        if item.kind == RECORDING_WITH_CASES:
            yield Rejected(
                item.key,
                f"{item.path}: recording skipped: case files of {item.location} were found, "
                "and they are cut from the same recordings (reading both duplicates every "
                "case); pass include_recordings=True (gneva prep --recordings include) to read it",
            )
            return
        if item.kind == "recording":
            yield from self._read_recording(item)
        else:
            yield from self._read_case_file(item)

    # ------------------------------------------------------------------ helpers
    def _load_csv(self, path: Path, required: tuple[str, ...], typed: bool) -> pl.DataFrame:
        """The CSV with a ``_line`` column; all columns strings, or numbers typed.

        ``typed``: the :data:`NUMERIC_COLUMNS` are parsed as Float64 by polars (2-3x faster
        than strings + cast, same values); anything unusual raises :class:`_NeedStrings`
        and the caller reads the file again as strings, which judges and names every cell.
        """
        if typed:  # the first read of every file: rows cut short are an error here
            check_field_counts(path)
            try:
                with open(path, encoding="utf-8") as f:
                    names = f.readline().rstrip("\r\n").split(",")
                overrides = {n: pl.Float64 for n in names if n.strip() in NUMERIC_COLUMNS}
                df = pl.read_csv(
                    path, infer_schema_length=0, null_values=[""], schema_overrides=overrides
                )
            except (pl.exceptions.PolarsError, OSError, UnicodeDecodeError, ValueError):
                raise _NeedStrings from None
            if any(df[n].dtype != pl.Float64 for n in overrides):
                raise _NeedStrings
            return self._checked_frame(path, df, required)
        try:
            df = pl.read_csv(path, infer_schema_length=0, null_values=[""])
        except pl.exceptions.NoDataError:
            raise SchemaError(path, "empty file", expected=f"header {','.join(required)}") from None
        except (pl.exceptions.ComputeError, pl.exceptions.PolarsError, OSError) as exc:
            raise SchemaError(path, f"cannot parse CSV: {str(exc).splitlines()[0]}") from None
        return self._checked_frame(path, df, required)

    @staticmethod
    def _checked_frame(path: Path, df: pl.DataFrame, required: tuple[str, ...]) -> pl.DataFrame:
        df = df.rename({c: c.strip() for c in df.columns})
        missing = [c for c in required if c not in df.columns]
        if missing:
            raise SchemaError(
                path,
                "missing column(s)",
                line=1,
                column=missing[0],
                expected=",".join(required),
                found=",".join(df.columns),
            )
        if df.height == 0:
            raise SchemaError(path, "no data rows after the header", line=2)
        return df.with_row_index("_line", offset=2)

    @staticmethod
    def _floats(
        path: Path,
        df: pl.DataFrame,
        column: str,
        *,
        allow_missing: bool,
        case_col: str | None = None,
    ) -> np.ndarray:
        """Column as float64 (NaN for empty); raise InputError at the first bad value."""
        if column not in df.columns:
            return np.full(df.height, np.nan)
        if df[column].dtype == pl.Float64:  # typed read: only numbers and empty cells
            typed = df[column]
            if typed.is_infinite().any() or (
                not allow_missing and (typed.is_null().any() or typed.is_nan().any())
            ):
                raise _NeedStrings  # the string read names the cell as it is written
            return typed.fill_null(np.nan).to_numpy().astype(np.float64)
        raw = df[column].str.strip_chars()
        vals = raw.cast(pl.Float64, strict=False)
        bad = (vals.is_null() & raw.is_not_null()) | vals.is_infinite()  # ±inf is never a value
        if not allow_missing:  # NaN is no coordinate / velocity / frame either
            bad = bad | raw.is_null() | vals.is_nan()
        if bad.any():
            i = int(bad.arg_max() or 0)
            raise InputError(
                path,
                "non-numeric, missing or infinite value"
                if not allow_missing
                else "non-numeric or infinite value",
                line=int(df["_line"][i]),
                column=column,
                case=None if case_col is None else str(df[case_col][i]),
                expected="a number",
                found=repr(raw[i]),
            )
        return vals.fill_null(np.nan).to_numpy().astype(np.float64)

    def _ints(
        self, path: Path, df: pl.DataFrame, column: str, case_col: str | None = None
    ) -> np.ndarray:
        v = self._floats(path, df, column, allow_missing=False, case_col=case_col)
        bad = v != np.round(v)
        if bad.any():
            if df[column].dtype == pl.Float64:
                raise _NeedStrings
            i = int(np.argmax(bad))
            raise InputError(
                path,
                "not an integer",
                line=int(df["_line"][i]),
                column=column,
                expected="an integer",
                found=repr(df[column][i]),
            )
        return v.astype(np.int64)

    def _columns(
        self, path: Path, df: pl.DataFrame, case_col: str | None, default_type: np.ndarray
    ) -> dict[str, np.ndarray]:
        """Numeric / typed columns of ``df`` (rows in file order)."""
        out: dict[str, np.ndarray] = {}
        for c in ("x", "y", "vx", "vy"):
            out[c] = self._floats(path, df, c, allow_missing=False, case_col=case_col)
        for c in OPTIONAL_FLOAT_COLUMNS:
            out[c] = self._floats(path, df, c, allow_missing=True, case_col=case_col)
        out["frame_id"] = self._ints(path, df, "frame_id", case_col)
        if "timestamp_ms" in df.columns:  # not used (steps come from frame_id), but checked
            self._floats(path, df, "timestamp_ms", allow_missing=False, case_col=case_col)
        tid = df["track_id"].str.strip_chars()
        if tid.is_null().any():
            i = int(tid.is_null().arg_max() or 0)
            raise InputError(path, "empty track id", line=int(df["_line"][i]), column="track_id")
        out["track_id"] = tid.to_numpy().astype(str)
        if "agent_type" in df.columns:
            out["agent_type"] = _agent_type_codes_of_series(df["agent_type"], default_type)
        else:
            out["agent_type"] = _agent_type_codes(
                np.full(df.height, None, dtype=object), default_type
            )
        return out

    @staticmethod
    def _track_order(track_ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Unique track ids in natural order (numeric ids first, then others) and the inverse."""
        uniq, inv = np.unique(track_ids, return_inverse=True)
        nums = np.array([int(u) if u.isdigit() else -1 for u in uniq], np.int64)
        order = np.lexsort((uniq, nums, nums < 0))
        rank = np.empty_like(order)
        rank[order] = np.arange(len(order))
        return uniq[order], rank[inv]

    def _scenario(
        self,
        item: InputItem,
        scenario_id: str,
        cols: dict[str, np.ndarray],
        rows: np.ndarray,
        steps: np.ndarray,
        num_steps: int,
        target_flag: np.ndarray | None,
        track_order: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> Scenario | Rejected:
        """Pivot the rows ``rows`` (with step index ``steps``) into a Scenario.

        ``track_order``: :meth:`_track_order` of all rows of ``cols`` (computed once per
        file); the natural order of a case's tracks is that order restricted to the case.
        """
        key = f"{item.key}#{scenario_id}"
        if track_order is None:
            tids, t = self._track_order(cols["track_id"][rows])
        else:
            all_tids, rank_of_row = track_order
            used, t = np.unique(rank_of_row[rows], return_inverse=True)
            tids = all_tids[used]
        a = len(tids)
        flat = t * num_steps + steps
        counts = np.bincount(flat, minlength=a * num_steps)
        if counts.max() > 1:
            dup = int(np.flatnonzero(counts > 1)[0])
            return Rejected(
                key,
                f"{item.path}: case {scenario_id}: duplicate rows for track {tids[dup // num_steps]} "
                f"at step {dup % num_steps + 1} ({int((counts > 1).sum())} duplicated "
                "(track, frame) pairs)",
            )
        xy = np.zeros((a, num_steps, 2))
        vel = np.zeros((a, num_steps, 2))
        heading = np.full((a, num_steps), np.nan)
        valid = np.zeros((a, num_steps), bool)
        xy[t, steps, 0] = cols["x"][rows]
        xy[t, steps, 1] = cols["y"][rows]
        vel[t, steps, 0] = cols["vx"][rows]
        vel[t, steps, 1] = cols["vy"][rows]
        heading[t, steps] = cols["psi_rad"][rows]
        valid[t, steps] = True
        agent_type = np.zeros(a, np.uint8)
        codes = cols["agent_type"][rows]
        agent_type[t] = codes
        lo, hi = np.full(a, 255, np.int16), np.zeros(a, np.int16)
        np.minimum.at(lo, t, codes.astype(np.int16))
        np.maximum.at(hi, t, codes.astype(np.int16))
        changes = np.flatnonzero(lo != hi)  # a track whose agent_type changes
        if changes.size:
            k = int(changes[0])
            seen = sorted({AgentType.from_code(int(c)).value for c in codes[t == k]})
            return Rejected(
                key,
                f"{item.path}: case {scenario_id}: track {tids[k]} changes agent_type between "
                f"frames ({' / '.join(seen)}); one track has one type",
            )
        size = np.full((a, 2), np.nan, np.float32)
        size[t, 0] = cols["length"][rows]
        size[t, 1] = cols["width"][rows]
        if target_flag is None:
            targets = np.flatnonzero(valid.all(axis=1) & (agent_type == AgentType.VEHICLE.code))
            rule = f"no vehicle present in all {num_steps} frames"
        else:
            flag = np.zeros(a, bool)
            flag[t] = target_flag[rows]
            targets = np.flatnonzero(flag & valid[:, -1])
            rule = "no track with track_to_predict == 1 observed at the last frame"
        if targets.size == 0:
            return Rejected(key, f"{item.path}: case {scenario_id}: {rule}")
        location = item.location or location_from_stem(item.path.stem)
        return Scenario(
            dataset=self.name,
            split=item.split,
            location=location,
            scenario_id=scenario_id,
            scenario_label=scenario_label_from_location(location),
            track_ids=tids.astype(str),
            agent_type=agent_type,
            xy=xy,
            vel=vel,
            heading=heading,
            valid=valid,
            size=size,
            timestamps_s=FRAME_DT_S * np.arange(1, num_steps + 1, dtype=np.float64),
            history_steps=self.history_steps,
            target_rows=targets.astype(np.int64),
            source=str(item.path),
        )

    # --------------------------------------------------------------- case files
    def _read_case_file(self, item: InputItem) -> Iterator[Scenario | Rejected]:
        path = item.path
        is_test = item.split == "test"
        try:
            cols, case_ids, flag = self._case_file_columns(item, typed=True)
        except _NeedStrings:
            cols, case_ids, flag = self._case_file_columns(item, typed=False)
        num_steps = self.history_steps if is_test else self.history_steps + self.future_steps
        track_order = self._track_order(cols["track_id"])
        order = np.lexsort((cols["frame_id"], case_ids))
        sorted_cases = case_ids[order]
        bounds = np.flatnonzero(np.diff(sorted_cases)) + 1
        starts = np.concatenate([[0], bounds])
        ends = np.concatenate([bounds, [len(order)]])
        for s, e in zip(starts, ends):
            rows = order[s:e]
            cid = str(int(sorted_cases[s]))
            frames = cols["frame_id"][rows]
            uniq, steps = np.unique(frames, return_inverse=True)
            if len(uniq) != num_steps or uniq[-1] - uniq[0] != num_steps - 1:
                yield Rejected(
                    f"{item.key}#{cid}",
                    f"{path}: case {cid}: column 'frame_id': expected {num_steps} consecutive "
                    f"frames, found {len(uniq)} distinct frames {int(uniq[0])}..{int(uniq[-1])}",
                )
                continue
            yield self._scenario(item, cid, cols, rows, steps, num_steps, flag, track_order)

    def _case_file_columns(
        self, item: InputItem, *, typed: bool
    ) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray | None]:
        """(columns, case ids, test target flags or None) of a case file; see ``_load_csv``."""
        path = item.path
        df = self._load_csv(path, CASE_COLUMNS, typed)
        is_test = item.split == "test"
        if is_test and "track_to_predict" not in df.columns:
            raise SchemaError(
                path,
                "test case file lacks the target column",
                line=1,
                column="track_to_predict",
                found=",".join(c for c in df.columns if c != "_line"),
            )
        case_f = self._floats(path, df, "case_id", allow_missing=False)
        if (case_f != np.round(case_f)).any():
            if df["case_id"].dtype == pl.Float64:
                raise _NeedStrings
            i = int(np.argmax(case_f != np.round(case_f)))
            raise InputError(
                path,
                "case id is not an integer",
                line=int(df["_line"][i]),
                column="case_id",
                found=repr(df["case_id"][i]),
            )
        case_ids = case_f.astype(np.int64)
        tid = df["track_id"].str.strip_chars().fill_null("").to_numpy().astype(str)
        default = np.where(
            np.char.startswith(tid, "P"), AgentType.PEDESTRIAN.code, AgentType.VEHICLE.code
        )
        # integer case ids (messages print them as the strings "12", not "12.0")
        df = df.with_columns(pl.Series("case_id", case_ids, dtype=pl.Int64))
        cols = self._columns(path, df, "case_id", default)
        flag = None
        if is_test:
            flag = self._floats(path, df, "track_to_predict", allow_missing=True) == 1
        return cols, case_ids, flag

    # --------------------------------------------------------------- recordings
    def pedestrian_files(self, vehicle_file: Path) -> list[Path]:
        """Pedestrian files merged with ``vehicle_file`` (see module doc)."""
        folder = vehicle_file.parent
        vehicles = sorted(folder.glob("vehicle_tracks_*.csv"))
        peds = sorted(folder.glob("pedestrian_tracks_*.csv"))
        if len(vehicles) <= 1:
            return peds
        m = _TRACKS_FILE.match(vehicle_file.name)
        num = m.group(2) if m else ""
        return [p for p in peds if p.name == f"pedestrian_tracks_{num}.csv"]

    def _recording_columns(
        self, path: Path, kind: AgentType, *, typed: bool
    ) -> dict[str, np.ndarray]:
        """Columns of one vehicle / pedestrian file of a recording; see ``_load_csv``."""
        df = self._load_csv(path, RECORDING_COLUMNS, typed)
        return self._columns(path, df, None, np.full(df.height, kind.code))

    def _read_recording(self, item: InputItem) -> Iterator[Scenario | Rejected]:
        frames: list[dict[str, np.ndarray]] = []
        files = [(item.path, AgentType.VEHICLE)]
        files += [(p, AgentType.PEDESTRIAN) for p in self.pedestrian_files(item.path)]
        for path, kind in files:
            try:
                frames.append(self._recording_columns(path, kind, typed=True))
            except _NeedStrings:
                frames.append(self._recording_columns(path, kind, typed=False))
        cols = {k: np.concatenate([f[k] for f in frames]) for k in frames[0]}
        m = _TRACKS_FILE.match(item.path.name)
        rec = m.group(2) if m else item.path.stem
        order = np.argsort(cols["frame_id"], kind="stable")
        fr = cols["frame_id"][order]
        first, last = int(cols["frame_id"][: len(frames[0]["x"])].min()), int(fr.max())
        is_vehicle = cols["agent_type"] == AgentType.VEHICLE.code
        case_no = 0
        for start in range(first, last - BLOCK_STEPS + 2, BLOCK_STRIDE):
            lo = np.searchsorted(fr, start, "left")
            hi = np.searchsorted(fr, start + BLOCK_STEPS, "left")
            rows = order[lo:hi]
            # a block is a case when some vehicle is present in all its frames
            vrows = rows[is_vehicle[rows]]
            if vrows.size == 0:
                continue
            _, vt = np.unique(cols["track_id"][vrows], return_inverse=True)
            pairs = np.unique(vt * BLOCK_STEPS + (cols["frame_id"][vrows] - start))
            if not (np.bincount(pairs // BLOCK_STEPS) >= BLOCK_STEPS).any():
                continue
            case_no += 1
            steps = cols["frame_id"][rows] - start
            yield self._scenario(item, f"{rec}-{case_no}", cols, rows, steps, BLOCK_STEPS, None)
