"""The bad-input suite: one case per kind of bad input or fault (issue 10).

Each case builds a modified copy of real files in ``tmp_path`` (CSV rows, maps, options,
caches, runs), runs the ``gneva`` CLI and asserts the exit status, that the message names
the file or option, that no traceback is printed, and, for prep, that the manifest accounts
for every input (written, rejected with a reason, or skipped with a reason).

Bad raw files are given next to a good one and prepared with ``--strict``: the good file is
written, the bad one rejected with its reason (so the exit status is 1 and the summary names
the file), and the rest of the prep goes on.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import polars as pl
import pytest

from tests.conftest import SHARED_DATA
from tests.reliability.helpers import (
    AV_CSV_DIR,
    CASE_HEADER,
    LANELET2_EXAMPLE,
    VAL_FILE,
    Result,
    argoverse_raw,
    assert_clean_failure,
    assert_manifest_accounts,
    interaction_raw,
    manifest,
    prep_args,
    require_shared,
    run_cli,
)

pytestmark = pytest.mark.realdata

VAL_KEY = VAL_FILE
AV_KEY = "train/data/2.csv"


@dataclass
class Case:
    """One kind of bad input: ``run(tmp)`` does the work and returns what to check."""

    group: str
    name: str
    run: Callable[[Path], Outcome]
    xfail: str | None = None


@dataclass
class Outcome:
    result: Result
    code: int
    names: tuple[object, ...]
    raw: Path | None = None  # prep cases: the manifest must account for every input here
    cache: Path | None = None
    rejected: tuple[str, ...] = ()  # input keys that must be rejected in the manifest
    extra: Callable[[], None] | None = None
    notes: list[str] = field(default_factory=list)


CASES: list[Case] = []


def case(group: str, name: str, xfail: str | None = None) -> Callable:
    def register(fn: Callable[[Path], Outcome]) -> Callable[[Path], Outcome]:
        CASES.append(Case(group, name, fn, xfail))
        return fn

    return register


# --------------------------------------------------------------------------- raw helpers


def _lines(path: Path) -> list[str]:
    return path.read_text().splitlines()


def _write_lines(path: Path, lines: list[str], newline: bool = True) -> None:
    path.write_text("\n".join(lines) + ("\n" if newline else ""))


def _val_rows(raw: Path) -> list[str]:
    return _lines(raw / VAL_KEY)


def _write_val(raw: Path, lines: list[str], newline: bool = True) -> None:
    _write_lines(raw / VAL_KEY, lines, newline)


LinesEdit = Callable[[list[str]], list[str]]


def _with_line(i: int, fn: Callable[[str], str]) -> LinesEdit:
    """A lines edit: line ``i`` (negative from the end) replaced by ``fn(line)``."""

    def change(lines: list[str]) -> list[str]:
        lines = list(lines)
        lines[i] = fn(lines[i])
        return lines

    return change


def _cut(line: str, fields: slice) -> str:
    """The ``fields`` of a CSV line, e.g. ``slice(None, 7)``: the first seven."""
    return ",".join(line.split(",")[fields])


def _edit_cell(line: str, column: str, value: str, header: str = CASE_HEADER) -> str:
    cols = header.split(",")
    cells = line.split(",")
    cells[cols.index(column)] = value
    return ",".join(cells)


def _prep_interaction(tmp: Path, edit: Callable[[Path], object], *extra: object) -> Outcome:
    raw = interaction_raw(tmp)
    edit(raw)
    out = tmp / "cache"
    result = run_cli(*prep_args(raw, out, "--strict", *extra))
    return Outcome(result, 1, (VAL_KEY,), raw=raw, cache=out, rejected=(VAL_KEY,))


def _prep_argoverse(tmp: Path, edit: Callable[[Path], object], *extra: object) -> Outcome:
    raw = argoverse_raw(tmp)
    edit(raw / AV_KEY)
    out = tmp / "cache"
    result = run_cli(*prep_args(raw, out, "--strict", *extra, dataset="argoverse"))
    return Outcome(result, 1, ("2.csv",), raw=raw, cache=out, rejected=(AV_KEY,))


_av_lines = _lines
_av_write = _write_lines

AV_HEADER = "TIMESTAMP,TRACK_ID,OBJECT_TYPE,X,Y,CITY_NAME"


def _av_edit(path: Path, fn: Callable[[list[list[str]]], object]) -> None:
    lines = _av_lines(path)
    rows = [ln.split(",") for ln in lines[1:]]
    fn(rows)
    _av_write(path, [lines[0]] + [",".join(r) for r in rows])


def _agent_rows(rows: list[list[str]]) -> list[list[str]]:
    return [r for r in rows if r[2] == "AGENT"]


def _lines_case(
    name: str,
    change: LinesEdit,
    *,
    group: str = "csv",
    dataset: str = "interaction",
    newline: bool = True,
    names: tuple[object, ...] | Callable[[Path], tuple[object, ...]] | None = None,
    xfail: str | None = None,
) -> None:
    """A case that rewrites the bad file (the val case file, or Argoverse ``2.csv``) with
    ``change`` of its lines (``newline``: with a final newline) and preps it next to a good one;
    ``names``: what the message must name (default: the file), or a function of the raw root
    that gives it."""

    def rewrite(path: Path) -> None:
        _write_lines(path, change(_lines(path)), newline)

    def run(tmp: Path) -> Outcome:
        if dataset == "interaction":
            out = _prep_interaction(tmp, lambda raw: rewrite(raw / VAL_KEY))
        else:
            out = _prep_argoverse(tmp, rewrite)
        if names is not None:
            out.names = names(out.raw or tmp) if callable(names) else names
        return out

    case(group, f"{dataset}-{name}", xfail)(run)


# --------------------------------------------------------------------------- CSV: INTERACTION


def _cell_case(name: str, column: str, value: str, row: int = 5, xfail: str | None = None) -> None:
    _lines_case(name, _with_line(row, lambda ln: _edit_cell(ln, column, value)), xfail=xfail,
                names=(VAL_KEY, f"line {row + 1}", repr(column)))  # fmt: skip  # file, line, column


_cell_case("non-numeric-x", "x", "abc")
_cell_case("empty-x", "x", "")
_cell_case("nan-y", "y", "nan")
_cell_case("inf-x", "x", "inf")
_cell_case("non-numeric-frame", "frame_id", "one")
_cell_case("fractional-frame", "frame_id", "1.5")
_cell_case("non-numeric-case-id", "case_id", "case")
_cell_case("non-numeric-timestamp", "timestamp_ms", "noon")
_cell_case("empty-track-id", "track_id", "")


def _drop_y(lines: list[str]) -> list[str]:
    drop = CASE_HEADER.split(",").index("y")
    return [",".join(c for i, c in enumerate(ln.split(",")) if i != drop) for ln in lines]


_lines_case("missing-column", _drop_y)
_lines_case("renamed-column", _with_line(0, lambda ln: ln.replace("frame_id", "frame")))


@case("csv", "interaction-empty-file")
def _(tmp: Path) -> Outcome:
    return _prep_interaction(tmp, lambda raw: (raw / VAL_KEY).write_bytes(b""))


@case("csv", "interaction-header-only")
def _(tmp: Path) -> Outcome:
    return _prep_interaction(tmp, lambda raw: _write_val(raw, [CASE_HEADER]))


@case("csv", "interaction-binary-garbage")
def _(tmp: Path) -> Outcome:
    return _prep_interaction(tmp, lambda raw: (raw / VAL_KEY).write_bytes(os.urandom(4096)))


@case("csv", "interaction-not-utf8")
def _(tmp: Path) -> Outcome:
    def edit(raw: Path) -> None:
        data = (raw / VAL_KEY).read_bytes()
        (raw / VAL_KEY).write_bytes(data.replace(b",car,", b",c\xe9\xff,", 3))

    return _prep_interaction(tmp, edit)


_lines_case("duplicate-row", lambda lines: [*lines[:6], lines[5], *lines[6:]])
_lines_case("row-with-extra-field", _with_line(7, lambda ln: ln + ",9.9"))
_lines_case("short-row-inside", _with_line(7, lambda ln: _cut(ln, slice(9))),
            names=(VAL_KEY, "line 8"))  # fmt: skip


_lines_case("cut-inside-last-row", _with_line(-1, lambda ln: _cut(ln, slice(7))), newline=False,
            names=lambda raw: (VAL_KEY, f"line {len(_val_rows(raw))}"))  # fmt: skip  # cut after y
_lines_case("cut-inside-last-number", _with_line(-1, lambda ln: _cut(ln, slice(-1))),
            newline=False)  # fmt: skip  # the width field is gone


@case("csv", "interaction-agent-type-changes")
def _(tmp: Path) -> Outcome:
    def edit(raw: Path) -> None:
        lines = _val_rows(raw)
        cols = CASE_HEADER.split(",")
        first = lines[1].split(",")
        track = first[cols.index("track_id")]
        case_id = first[0]
        rows = [i for i, ln in enumerate(lines[1:], 1)
                if ln.split(",")[0] == case_id and ln.split(",")[1] == track]  # fmt: skip
        for i in rows[len(rows) // 2 :]:
            lines[i] = _edit_cell(lines[i], "agent_type", "pedestrian/bicycle")
        _write_val(raw, lines)

    out = _prep_interaction(tmp, edit)
    out.names = (VAL_KEY, "agent_type")
    return out


# --------------------------------------------------------------------------- CSV: Argoverse 1


def _av_case(name: str, fn: Callable[[list[list[str]]], object], xfail: str | None = None) -> None:
    case("csv", f"argoverse-{name}", xfail)(
        lambda tmp: _prep_argoverse(tmp, lambda p: _av_edit(p, fn))
    )


def _set(col: int, value: str, which: int = 3) -> Callable[[list[list[str]]], None]:
    def fn(rows: list[list[str]]) -> None:
        _agent_rows(rows)[which][col] = value

    return fn


_av_case("non-numeric-x", _set(3, "oops"))
_av_case("nan-y", _set(4, "nan"))
_av_case("empty-x", _set(3, ""))
_av_case("unknown-object-type", _set(2, "UFO", 0))
_av_case("unknown-city", lambda rows: [r.__setitem__(5, "XYZ") for r in rows])
_av_case("two-cities", _set(5, "MIA"))
_av_case("no-agent", lambda rows: [r.__setitem__(2, "OTHERS") for r in _agent_rows(rows)])
_av_case("non-numeric-timestamp", _set(0, "t0"))


def _two_agents(rows: list[list[str]]) -> None:
    for r in rows:
        if r[2] == "OTHERS":
            r[2] = "AGENT"


_av_case("two-agents", _two_agents)


def _negative_time(rows: list[list[str]]) -> None:
    for r in rows:
        r[0] = str(-float(r[0]))


def _backwards_time(rows: list[list[str]]) -> None:
    times = sorted({float(r[0]) for r in rows})
    swap = {times[10]: times[11], times[11]: times[10]}
    t_old = {repr(t): t for t in times}
    for r in rows:
        t = float(r[0])
        if t in swap:
            r[0] = repr(swap[t]) if repr(t) in t_old else r[0]


def _reversed_time(rows: list[list[str]]) -> None:
    times = sorted({r[0] for r in rows}, key=float)
    flip = dict(zip(times, reversed(times)))
    for r in rows:
        r[0] = flip[r[0]]


_av_case("negative-timestamps", _negative_time)
_av_case("time-running-backwards", _reversed_time)


@case("csv", "argoverse-empty-file")
def _(tmp: Path) -> Outcome:
    return _prep_argoverse(tmp, lambda p: p.write_bytes(b""))


@case("csv", "argoverse-header-only")
def _(tmp: Path) -> Outcome:
    return _prep_argoverse(tmp, lambda p: p.write_text(AV_HEADER + "\n"))


_lines_case("missing-column", lambda lines: [_cut(ln, slice(5)) for ln in lines],
            dataset="argoverse")  # fmt: skip
_lines_case("duplicate-row", lambda lines: [*lines[:4], lines[3], *lines[4:]], dataset="argoverse")
_lines_case("cut-inside-last-row", _with_line(-1, lambda ln: _cut(ln, slice(4))),
            dataset="argoverse", newline=False)  # fmt: skip


# --------------------------------------------------------------------------- CSV: INTERACTION, ±inf


# psi_rad, length and width may be empty (NaN: not recorded), but never infinite
_cell_case("inf-psi", "psi_rad", "inf")
_cell_case("minus-inf-length", "length", "-inf")


# --------------------------------------------------------------------------- Argoverse 2

AV2 = SHARED_DATA / "argoverse2"


def _av2_raw(tmp: Path) -> tuple[Path, str]:
    """An AV2 raw root: the real train scenario and one real val scenario (copies); the key of
    the val scenario's Parquet, the one the cases modify."""
    raw = tmp / "av2_raw"
    for split in ("train", "val"):
        sid = sorted(p.name for p in (AV2 / split).iterdir())[0]
        shutil.copytree(AV2 / split / sid, raw / split / sid)
        for f in (raw / split / sid).iterdir():
            f.chmod(0o644)
    sid = sorted(p.name for p in (raw / "val").iterdir())[0]
    return raw, f"val/{sid}/scenario_{sid}.parquet"


def _av2_track(df: pl.DataFrame) -> str:
    """A non-focal track with at least 3 rows (the first by id)."""
    counts = df.filter(pl.col("track_id") != df["focal_track_id"][0]).group_by("track_id").len()
    return str(counts.filter(pl.col("len") >= 3).sort("track_id")["track_id"][0])


def _av2_case(name: str, edit: Callable[[pl.DataFrame, str], pl.DataFrame],
              *names: str) -> None:  # fmt: skip
    """Prep (``--strict``) the AV2 root with the val scenario's rows changed by ``edit(df,
    track)``: the scenario is rejected, the message names the file and ``names``."""

    def run(tmp: Path) -> Outcome:
        require_av2()
        raw, key = _av2_raw(tmp)
        df = pl.read_parquet(raw / key)
        edit(df, _av2_track(df)).write_parquet(raw / key)
        out = tmp / "cache"
        result = run_cli(*prep_args(raw, out, "--strict", dataset="argoverse2"))

        def rejected() -> None:  # (scenario folders are no split-folder entries to account for)
            status = {i["key"]: i["status"] for i in manifest(out)["inputs"]}
            assert status[key] == "rejected" and len(status) == 2, status

        return Outcome(result, 1, (Path(key).name, *names), extra=rejected)

    case("csv", f"argoverse2-{name}")(run)


def require_av2() -> None:
    if not AV2.is_dir():
        pytest.skip(f"Argoverse 2 sample scenarios not found at {AV2}")


def _av2_rows(col: str, value: object, from_row: int = 1) -> Callable:
    """An edit: ``col`` := ``value`` on the track's rows from its ``from_row``-th row on."""

    def edit(df: pl.DataFrame, track: str) -> pl.DataFrame:
        nth = pl.int_range(pl.len()).over("track_id")
        hit = (pl.col("track_id") == track) & (nth >= from_row)
        changed = pl.when(hit).then(pl.lit(value)).otherwise(pl.col(col))
        return df.with_columns(changed.cast(df.schema[col]).alias(col))

    return edit


def _av2_swap_rows(df: pl.DataFrame, track: str) -> pl.DataFrame:
    rows = df.with_row_index("_r").filter(pl.col("track_id") == track)["_r"].to_list()
    order = list(range(df.height))
    order[rows[0]], order[rows[1]] = order[rows[1]], order[rows[0]]
    return df[order]


_av2_case("negative-start-timestamp", lambda df, t: df.with_columns(-pl.col("start_timestamp")),
          "negative timestamp", "start_timestamp")  # fmt: skip
_av2_case("time-running-backwards", lambda df, t: df.with_columns(
    pl.col("start_timestamp").alias("end_timestamp"),
    pl.col("end_timestamp").alias("start_timestamp")), "time runs backwards", "end_timestamp")  # fmt: skip
_av2_case("track-rows-out-of-time-order", _av2_swap_rows, "time runs backwards", "timestep")
_av2_case("object-type-changes", _av2_rows("object_type", "pedestrian"),
          "changes object_type")  # fmt: skip
_av2_case("object-category-changes", _av2_rows("object_category", 2),
          "changes object_category")  # fmt: skip
_av2_case("inf-position", _av2_rows("position_x", float("inf"), 2), "row ", "'position_x'")
_av2_case("nan-heading", _av2_rows("heading", float("nan"), 2), "row ", "'heading'")


# --------------------------------------------------------------------------- maps


def _map_case(name: str, damage: Callable[[Path], object], *names: object) -> None:
    """A case that applies ``damage`` to each file (``.osm``, ``.osm_xy``) of the roundabout's
    map; the message must name the val case file and ``names``."""

    def edit(raw: Path) -> None:
        for p in (raw / "maps").glob("DR_DEU_Roundabout_OF.*"):
            damage(p)

    def run(tmp: Path) -> Outcome:
        out = _prep_interaction(tmp, edit)
        out.names = (VAL_KEY, *names)
        return out

    case("map", f"interaction-{name}")(run)


def _first_half(p: Path) -> None:
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 2])


def _without_ways(p: Path) -> None:
    import re

    text = p.read_text()
    text = re.sub(r"<way .*?</way>", "", text, flags=re.S)
    text = re.sub(r"<relation .*?</relation>", "", text, flags=re.S)
    p.write_text(text)


_map_case("map-missing", Path.unlink, "DR_DEU_Roundabout_OF")
_map_case("map-truncated-xml", _first_half, "DR_DEU_Roundabout_OF.osm")
_map_case("map-not-xml", lambda p: p.write_text("this is not a map\n"), "DR_DEU_Roundabout_OF.osm")


@case("map", "interaction-map-of-another-place")
def _(tmp: Path) -> Outcome:
    def edit(raw: Path) -> None:  # the Lanelet2 example map (Karlsruhe) under OF's name
        (raw / "maps" / "DR_DEU_Roundabout_OF.osm_xy").unlink()
        shutil.copy(LANELET2_EXAMPLE, raw / "maps" / "DR_DEU_Roundabout_OF.osm")

    out = _prep_interaction(tmp, edit)
    out.names = (VAL_KEY, "DR_DEU_Roundabout_OF", "nearest map element")
    return out


_map_case("map-without-ways", _without_ways, "DR_DEU_Roundabout_OF")


def _without_lanelets(p: Path) -> None:
    import re

    p.write_text(re.sub(r"<relation .*?</relation>", "", p.read_text(), flags=re.S))


# the ways are kept: samples would have only stand-alone ways, no lane
_map_case(
    "map-without-lanelets", _without_lanelets, "DR_DEU_Roundabout_OF.osm", "no usable lanelet"
)


def _far_off(lines: list[str]) -> list[str]:
    """Every row's x 50 km off."""
    out = [lines[0]]
    for line in lines[1:]:
        cells = line.split(",")
        cells[5] = f"{float(cells[5]) + 50000:.3f}"
        out.append(",".join(cells))
    return out


_lines_case("coordinates-far-off", _far_off, group="map",
            names=(VAL_KEY, "DR_DEU_Roundabout_OF", "nearest map element"))  # fmt: skip


@case("map", "argoverse-map-missing")
def _(tmp: Path) -> Outcome:
    raw = argoverse_raw(tmp, ("1.csv",))
    (raw / "map_files").unlink()
    (raw / "map_files").mkdir()
    out = tmp / "cache"
    result = run_cli(*prep_args(raw, out, "--strict", dataset="argoverse"))
    return Outcome(result, 1, ("map",))


@case("map", "argoverse-map-truncated")
def _(tmp: Path) -> Outcome:
    raw = argoverse_raw(tmp, ("1.csv",))
    src = (raw / "map_files").resolve()
    (raw / "map_files").unlink()
    (raw / "map_files").mkdir()
    for p in src.glob("*.xml"):
        (raw / "map_files" / p.name).write_bytes(p.read_bytes()[:100000])
    out = tmp / "cache"
    result = run_cli(*prep_args(raw, out, "--strict", dataset="argoverse"))
    return Outcome(result, 1, ("vector_map.xml",))


def _other_city(lines: list[str]) -> list[str]:
    city = lines[1].rsplit(",", 1)[1]
    other = "MIA" if city == "PIT" else "PIT"
    return [lines[0]] + [ln.rsplit(",", 1)[0] + "," + other for ln in lines[1:]]


_lines_case("city-label-wrong", _other_city, group="map", dataset="argoverse",
            names=("2.csv", "nearest map element"))  # fmt: skip


# --------------------------------------------------------------------------- unreadable inputs


def _unreadable_case(name: str, make: Callable[[Path, Path], object]) -> None:
    """A case whose second val input ``val/DR_USA_Intersection_EP0_val.csv`` is made by
    ``make(path, tmp)`` into something that cannot be read: it must be rejected and named."""
    key = "val/DR_USA_Intersection_EP0_val.csv"

    def run(tmp: Path) -> Outcome:
        out = _prep_interaction(tmp, lambda raw: make(raw / key, tmp))
        out.names = (Path(key).name,)
        out.rejected = (key,)
        return out

    case("unreadable", name)(run)


def _symlink_loop(a: Path, tmp: Path) -> None:
    b = a.parent / "loop.lnk"
    b.symlink_to(a)
    a.symlink_to(b)


_unreadable_case("directory-named-csv", lambda p, tmp: p.mkdir())
_unreadable_case("dangling-symlink", lambda p, tmp: p.symlink_to(tmp / "gone.csv"))
_unreadable_case("symlink-loop", _symlink_loop)


@case("unreadable", "no-permission")
def _(tmp: Path) -> Outcome:
    if os.geteuid() == 0:
        pytest.skip("running as root: file permissions do not apply")

    def edit(raw: Path) -> None:
        (raw / VAL_KEY).chmod(0)

    return _prep_interaction(tmp, edit)


@case("unreadable", "argoverse-directory-named-csv")
def _(tmp: Path) -> Outcome:
    def edit(p: Path) -> None:
        p.unlink()
        p.mkdir()

    return _prep_argoverse(tmp, edit)


# --------------------------------------------------------------------------- skipped entries


def _skipped_case(name: str, make: Callable[[Path], object], key: str,
                  dataset: str = "interaction") -> None:  # fmt: skip
    """Prep goes on (status 0), the summary and the manifest name the entry with a reason."""

    def run(tmp: Path) -> Outcome:
        raw = interaction_raw(tmp) if dataset == "interaction" else argoverse_raw(tmp)
        make(raw)
        out = tmp / "cache"
        result = run_cli(*prep_args(raw, out, dataset=dataset))

        def listed() -> None:
            assert key in {e["key"] for e in manifest(out)["skipped"]}

        return Outcome(result, 0, (key, "skipped"), raw=raw, cache=out, extra=listed)

    case("skipped", name)(run)


_skipped_case("uppercase-CSV", lambda raw: shutil.copy(raw / VAL_KEY, raw / "val" / "X_val.CSV"),
              "val/X_val.CSV")  # fmt: skip
_skipped_case("csv-gz", lambda raw: (raw / "val" / "X_val.csv.gz").write_bytes(b"\x1f\x8b"),
              "val/X_val.csv.gz")  # fmt: skip
_skipped_case("nested-folder", lambda raw: (raw / "val" / "old").mkdir(), "val/old")
_skipped_case("hidden-file", lambda raw: (raw / "train" / ".~lock").write_text("x"),
              "train/.~lock")  # fmt: skip
_skipped_case("argoverse-txt", lambda raw: (raw / "train" / "data" / "notes.txt").write_text("x"),
              "train/data/notes.txt", dataset="argoverse")  # fmt: skip
_skipped_case("argoverse-uppercase-CSV",
              lambda raw: shutil.copy(AV_CSV_DIR / "1.csv", raw / "train" / "data" / "9.CSV"),
              "train/data/9.CSV", dataset="argoverse")  # fmt: skip


@case("skipped", "same-input-under-two-splits")
def _(tmp: Path) -> Outcome:
    raw = interaction_raw(tmp)
    shutil.copy(raw / VAL_KEY, raw / "train" / "DR_DEU_Roundabout_OF_train.csv")
    out = tmp / "cache"
    result = run_cli(*prep_args(raw, out))

    def warned() -> None:
        assert any("train and val" in w for w in manifest(out)["warnings"])

    return Outcome(result, 0, ("warning", "train and val", VAL_KEY), raw=raw, cache=out,
                   extra=warned)  # fmt: skip


# --------------------------------------------------------------------------- options


def _option_case(name: str, extra: tuple[object, ...], code: int, names: tuple[object, ...],
                 dataset: str = "interaction", xfail: str | None = None) -> None:  # fmt: skip
    def run(tmp: Path) -> Outcome:
        raw = interaction_raw(tmp) if dataset == "interaction" else argoverse_raw(tmp)
        result = run_cli(*prep_args(raw, tmp / "cache", *extra, dataset=dataset))
        return Outcome(result, code, names)

    case("option", name, xfail)(run)


_option_case("map-radius-nan", ("--map-radius-m", "nan"), 1, ("--map-radius-m",))
_option_case("map-radius-inf", ("--map-radius-m", "inf"), 1, ("--map-radius-m",))
_option_case("map-radius-negative", ("--map-radius-m", "-1"), 1, ("--map-radius-m",))
_option_case("map-radius-not-a-number", ("--map-radius-m", "far"), 2, ("--map-radius-m",))
_option_case("items-per-unit-zero", ("--items-per-unit", "0"), 1, ("--items-per-unit",))
_option_case("items-per-unit-negative", ("--items-per-unit", "-2"), 1, ("--items-per-unit",))
_option_case("items-per-unit-zero-argoverse", ("--items-per-unit", "0"), 1,
             ("--items-per-unit",), dataset="argoverse")  # fmt: skip
_option_case("unknown-split", ("--splits", "train,bogus"), 1, ("--splits", "bogus"))
_option_case("unknown-split-argoverse", ("--splits", "tran"), 1, ("--splits", "tran"),
             dataset="argoverse")  # fmt: skip
_option_case("empty-splits", ("--splits", ","), 1, ("--splits",))
_option_case("workers-zero", ("--workers", "0"), 1, ("--workers",))
_option_case("limit-zero", ("--limit", "0"), 1, ("--limit",))
_option_case("shard-out-of-range", ("--shard", "3/2"), 2, ("--shard",))
_option_case("shard-not-i-n", ("--shard", "half"), 2, ("--shard",))
_option_case("val-list-with-argoverse", ("--val-list", "x.txt"), 2, ("--val-list",),
             dataset="argoverse")  # fmt: skip


@case("option", "unknown-dataset")
def _(tmp: Path) -> Outcome:
    result = run_cli("prep", "--dataset", "waymo", "--raw", tmp, "--out", tmp / "c")
    return Outcome(result, 2, ("--dataset",))


@case("option", "raw-missing")
def _(tmp: Path) -> Outcome:
    result = run_cli(*prep_args(tmp / "nowhere", tmp / "c"))
    return Outcome(result, 1, ("--raw", "nowhere"))


@case("option", "raw-is-a-file")
def _(tmp: Path) -> Outcome:
    (tmp / "raw.txt").write_text("x")
    result = run_cli(*prep_args(tmp / "raw.txt", tmp / "c"))
    return Outcome(result, 1, ("--raw", "raw.txt"))


@case("option", "raw-without-inputs")
def _(tmp: Path) -> Outcome:
    (tmp / "empty").mkdir()
    result = run_cli(*prep_args(tmp / "empty", tmp / "c"))
    return Outcome(result, 1, ("empty",))


@case("option", "out-is-a-file")
def _(tmp: Path) -> Outcome:
    (tmp / "out.txt").write_text("precious")
    result = run_cli(*prep_args(interaction_raw(tmp), tmp / "out.txt"))
    return Outcome(result, 1, ("--out", "out.txt"),
                   extra=lambda: _assert_text(tmp / "out.txt", "precious"))  # fmt: skip


@case("option", "out-under-a-file")
def _(tmp: Path) -> Outcome:
    (tmp / "out.txt").write_text("precious")
    result = run_cli(*prep_args(interaction_raw(tmp), tmp / "out.txt" / "cache"))
    return Outcome(result, 1, ("--out", "out.txt"))


@case("option", "out-non-empty-not-a-cache")
def _(tmp: Path) -> Outcome:
    out = tmp / "mine"
    out.mkdir()
    (out / "thesis.tex").write_text("precious")
    result = run_cli(*prep_args(interaction_raw(tmp), out))
    return Outcome(result, 1, ("--out", "thesis.tex"),
                   extra=lambda: _assert_only(out, {"thesis.tex"}))  # fmt: skip


@case("option", "out-with-other-options")
def _(tmp: Path) -> Outcome:
    raw = interaction_raw(tmp)
    assert run_cli(*prep_args(raw, tmp / "c")).code == 0
    result = run_cli(*prep_args(raw, tmp / "c", "--map-radius-m", "20", "--format", "parquet"))
    return Outcome(result, 1, ("other options", str(tmp / "c"), "--map-radius-m (recorded 50.0, "
                               "requested 20.0)", "--format (recorded 'mcap', requested "
                               "'parquet')"))  # fmt: skip


@case("option", "out-holds-another-tools-manifest-json")
def _(tmp: Path) -> Outcome:
    out = tmp / "webapp"
    out.mkdir()
    (out / "manifest.json").write_text('{"name": "my app", "icons": []}')
    (out / "index.html").write_text("precious")
    result = run_cli(*prep_args(interaction_raw(tmp), out))

    def untouched() -> None:
        _assert_only(out, {"manifest.json", "index.html"})
        _assert_text(out / "manifest.json", '{"name": "my app", "icons": []}')

    return Outcome(result, 1, ("--out", "manifest.json", "not a gneva cache"), extra=untouched)


@case("option", "out-holds-own-files-in-a-shards-folder")
def _(tmp: Path) -> Outcome:
    out = tmp / "mine"
    (out / "shards").mkdir(parents=True)
    (out / "shards" / "photo.jpg").write_text("precious")
    result = run_cli(*prep_args(interaction_raw(tmp), out))
    return Outcome(result, 1, ("--out", "shards/photo.jpg"),
                   extra=lambda: _assert_only(out / "shards", {"photo.jpg"}))  # fmt: skip


@case("option", "split-name-over-an-existing-split")
def _(tmp: Path) -> Outcome:
    cache = _good_cache(tmp)
    first = run_cli("split", "--cache", cache, "--scenario", "roundabout", "--name", "mine")
    assert first.code == 0 and "notice" not in first.output, first.output
    result = run_cli("split", "--cache", cache, "--scenario", "intersection", "--name", "mine")
    return Outcome(result, 0, ("notice: replaced the existing split mine", "samples before"))


@case("option", "merge-without-prep")
def _(tmp: Path) -> Outcome:
    (tmp / "c").mkdir()
    result = run_cli("prep", "--merge", "--out", tmp / "c")
    return Outcome(result, 1, (str(tmp / "c"),))


@case("option", "merge-with-missing-unit")
def _(tmp: Path) -> Outcome:
    raw = interaction_raw(tmp)
    r = run_cli(*prep_args(raw, tmp / "c", "--shard", "0/2"))
    assert r.code == 0, r.output
    result = run_cli("prep", "--merge", "--out", tmp / "c")
    return Outcome(result, 1, ("not complete", "--shard"))


def _split_option_case(name: str, args: tuple[object, ...], names: tuple[object, ...]) -> None:
    """``gneva split --cache GOOD ARGS`` fails with status 1 and names ``names``."""

    def run(tmp: Path) -> Outcome:
        return Outcome(run_cli("split", "--cache", _good_cache(tmp), *args), 1, names)

    case("option", f"split-{name}")(run)


_split_option_case("name-too-long", ("--scenario", "roundabout", "--name", "x" * 300),
                   ("--name", "100 characters"))  # fmt: skip
_split_option_case("name-with-slash", ("--scenario", "roundabout", "--name", "../up"), ("--name",))
_split_option_case("bad-hash-range", ("--hash-range", "0.9:0.1", "--name", "h"), ("0.9",))
_split_option_case("unknown-scenario", ("--scenario", "airport"), ("airport",))


# --------------------------------------------------------------------------- caches


def _good_cache(tmp: Path, fmt: str = "mcap") -> Path:
    out = tmp / "cache"
    r = run_cli(*prep_args(interaction_raw(tmp), out, "--format", fmt))
    assert r.code == 0, r.output
    return out


def _shard(cache: Path) -> Path:
    return sorted((cache / "shards").iterdir())[0]


def _flip(path: Path, at: float = 0.5) -> None:
    data = bytearray(path.read_bytes())
    data[int(len(data) * at)] ^= 0x10
    path.write_bytes(bytes(data))


def _cache_case(name: str, damage: Callable[[Path], object], command: str,
                names: Callable[[Path], tuple[object, ...]], fmt: str = "mcap") -> None:  # fmt: skip
    def run(tmp: Path) -> Outcome:
        cache = _good_cache(tmp, fmt)
        damage(cache)
        if command == "train":
            args: tuple[object, ...] = ("train", "--cache", cache, "--out", tmp / "run",
                                        "--epochs", "1", "--no-progress",
                                        "--config", _tiny_config(tmp))  # fmt: skip
        elif command == "split":
            args = ("split", "--cache", cache, "--scenario", "roundabout")
        else:
            args = (command, cache)
        return Outcome(run_cli(*args), 1, names(cache))

    case("cache", f"{name}-{command}")(run)


def _tiny_config(tmp: Path) -> Path:
    path = tmp / "tiny.json"
    path.write_text(json.dumps({"model": {"hidden_size": 16, "num_heads": 2,
                                          "subgraph_layers": 1, "context_layers": 1},
                                "train": {"warmup_steps": 1, "batch_size": 2}}))  # fmt: skip
    return path


def _index(c: Path) -> tuple[object, ...]:
    return ("index.parquet",)


for _cmd in ("check", "info", "train", "split"):
    _cache_case("index-flipped-byte", lambda c: _flip(c / "index.parquet"), _cmd, _index)
    _cache_case("index-truncated", lambda c: (c / "index.parquet").write_bytes(
        (c / "index.parquet").read_bytes()[:500]), _cmd, _index)  # fmt: skip
for _cmd in ("check", "info"):
    _cache_case("manifest-not-json", lambda c: (c / "manifest.json").write_text("{"), _cmd,
                lambda c: ("manifest.json",))  # fmt: skip
for _cmd in ("check", "info"):
    _cache_case("manifest-edited", lambda c: (c / "manifest.json").write_text(
        (c / "manifest.json").read_text().replace('"map_radius_m": 50.0', '"map_radius_m": 5.0')),
        _cmd, lambda c: ("manifest.json",))  # fmt: skip
for _cmd in ("check", "info"):
    _cache_case("manifest-checksum-key-renamed", lambda c: (c / "manifest.json").write_text(
        (c / "manifest.json").read_text().replace('"manifest_sha256"', '"manifest_sha257"')),
        _cmd, lambda c: ("manifest.json",))  # fmt: skip
_cache_case("manifest-missing", lambda c: (c / "manifest.json").unlink(), "check",
            lambda c: ("manifest.json",))  # fmt: skip
_cache_case("index-missing", lambda c: (c / "index.parquet").unlink(), "train",
            lambda c: ("index.parquet",))  # fmt: skip
_cache_case("sidecar-edited", lambda c: _flip(sorted((c / "prep_units").glob("u*.json"))[0]),
            "check", lambda c: ("prep_units",))  # fmt: skip
for _fmt in ("mcap", "parquet"):
    _cache_case(f"{_fmt}-shard-flipped-byte", lambda c: _flip(_shard(c), 0.6), "check",
                lambda c: (_shard(c).name,), fmt=_fmt)  # fmt: skip
    _cache_case(f"{_fmt}-shard-truncated", lambda c: _shard(c).write_bytes(
        _shard(c).read_bytes()[:3000]), "train", lambda c: (_shard(c).name,), fmt=_fmt)  # fmt: skip
    _cache_case(f"{_fmt}-shard-missing", lambda c: _shard(c).unlink(), "check",
                lambda c: ("missing",), fmt=_fmt)  # fmt: skip


def _sidecar_rows_edited(cache: Path) -> Path:
    """Change one index row of the first unit sidecar (its label), keeping its old seal."""
    path = sorted((cache / "prep_units").glob("u*.json"))[0]
    data = json.loads(path.read_text())
    data["index_rows"][0]["scenario_label"] = "merging"
    path.write_text(json.dumps(data, sort_keys=True))
    return path


@case("cache", "sidecar-rows-edited-merge")
def _(tmp: Path) -> Outcome:
    cache = _good_cache(tmp)
    path = _sidecar_rows_edited(cache)
    index = (cache / "index.parquet").read_bytes()

    def index_kept() -> None:
        assert (cache / "index.parquet").read_bytes() == index

    result = run_cli("prep", "--merge", "--out", cache)
    return Outcome(result, 1, (path.name, "sidecar_sha256"), extra=index_kept)


@case("cache", "sidecar-seal-removed-merge")
def _(tmp: Path) -> Outcome:
    cache = _good_cache(tmp)
    path = _sidecar_rows_edited(cache)
    data = json.loads(path.read_text())
    del data["sidecar_sha256"]
    path.write_text(json.dumps(data, sort_keys=True))
    return Outcome(run_cli("prep", "--merge", "--out", cache), 1, (path.name, "sidecar_sha256"))


@case("cache", "sidecar-rows-edited-then-recorded-check")
def _(tmp: Path) -> Outcome:
    """The manifest re-records the edited sidecar (what a merge that trusted it would write):
    check still finds it by the sidecar's own checksum."""
    from gneva_data.cache.layout import read_manifest
    from gneva_data.cache.manifest import write_manifest

    cache = _good_cache(tmp)
    path = _sidecar_rows_edited(cache)
    write_manifest(read_manifest(cache), cache / "manifest.json")
    return Outcome(run_cli("check", cache), 1, (path.name, "sidecar_sha256"))


def _flip_parquet_footer(path: Path) -> None:
    """Flip the first byte of a column name in the footer so that it is no longer UTF-8: the
    first flip that makes pyarrow raise UnicodeDecodeError while opening the file."""
    import re

    import pyarrow.parquet as pq

    data = path.read_bytes()
    for i in (m.start() for m in re.finditer(b"sample_id|payload", data)):
        b = bytearray(data)
        b[i] ^= 0xFF
        path.write_bytes(bytes(b))
        try:
            pq.ParquetFile(path).schema_arrow  # noqa: B018
        except UnicodeDecodeError:
            return
        except Exception:
            pass
    raise AssertionError("no column-name flip found that pyarrow reports as UnicodeDecodeError")


@case("cache", "parquet-shard-footer-not-utf8-train")
def _(tmp: Path) -> Outcome:
    cache = _good_cache(tmp, "parquet")
    shard = _shard(cache)
    _flip_parquet_footer(shard)
    args = _train_args(tmp, cache, "--epochs", "1")
    return Outcome(run_cli(*args), 1, (shard.name, "sample ", "unreadable Parquet file"))


@case("cache", "index-position-out-of-range-train")
def _(tmp: Path) -> Outcome:
    import polars as pl

    cache = _good_cache(tmp)
    m = manifest(cache)
    m.pop("files")
    m.pop("manifest_sha256")
    (cache / "manifest.json").write_text(json.dumps(m))  # an older cache: no index checksum
    index = pl.read_parquet(cache / "index.parquet")
    index.with_columns(pl.col("position") + 1000).write_parquet(cache / "index.parquet")
    args = ("train", "--cache", cache, "--out", tmp / "run", "--epochs", "1", "--no-progress",
            "--config", _tiny_config(tmp))  # fmt: skip
    return Outcome(run_cli(*args), 1, ("position", ".mcap"))


def _split_file_case(name: str, damage: Callable[[Path], object]) -> None:
    def run(tmp: Path) -> Outcome:
        cache = _good_cache(tmp)
        r = run_cli("split", "--cache", cache, "--scenario", "intersection", "--name", "ix")
        assert r.code == 0, r.output
        damage(cache / "splits" / "ix.parquet")
        args = _train_args(tmp, cache, "--epochs", "1", "--split", "ix")
        return Outcome(run_cli(*args), 1, ("ix.parquet",))

    case("cache", name)(run)


def _flip_content(path: Path) -> None:
    """Flip the first byte (from the middle on) whose flip changes what a plain read gives."""
    import pyarrow.parquet as pq

    data = path.read_bytes()
    want = pq.read_table(path).to_pylist()
    for i in range(len(data) // 2, len(data)):
        b = bytearray(data)
        b[i] ^= 0x04
        path.write_bytes(bytes(b))
        try:
            if pq.read_table(path).to_pylist() != want:
                return
        except Exception:
            return
    raise AssertionError("no content-changing flip found")


_split_file_case("split-file-flipped-train", _flip_content)
_split_file_case("split-file-truncated-train", lambda p: p.write_bytes(p.read_bytes()[:100]))
_split_file_case("split-file-not-parquet-train", lambda p: p.write_text("sample_id\nx\n"))


@case("cache", "check-not-a-cache")
def _(tmp: Path) -> Outcome:
    (tmp / "folder").mkdir()
    return Outcome(run_cli("check", tmp / "folder"), 1, ("folder",))


@case("cache", "info-missing-folder")
def _(tmp: Path) -> Outcome:
    return Outcome(run_cli("info", tmp / "nowhere"), 1, ("nowhere",))


# --------------------------------------------------------------------------- runs


def _train_args(tmp: Path, cache: Path, *extra: object) -> tuple[object, ...]:
    return ("train", "--cache", cache, "--out", tmp / "run", "--no-progress",
            "--config", _tiny_config(tmp), *extra)  # fmt: skip


@case("run", "train-epochs-zero")
def _(tmp: Path) -> Outcome:
    return Outcome(run_cli(*_train_args(tmp, _good_cache(tmp), "--epochs", "0")), 2,
                   ("--epochs", "--trajectory-epochs"))  # fmt: skip


@case("run", "train-resume-missing-run")
def _(tmp: Path) -> Outcome:
    return Outcome(run_cli(*_train_args(tmp, _good_cache(tmp), "--resume")), 1, ("--resume",))


@case("run", "train-existing-run")
def _(tmp: Path) -> Outcome:
    cache = _good_cache(tmp)
    first = run_cli(*_train_args(tmp, cache, "--epochs", "1", "--max-steps", "1"))
    assert first.code == 0, first.output
    return Outcome(run_cli(*_train_args(tmp, cache, "--epochs", "1")), 1, ("--resume",))


@case("run", "train-unknown-split")
def _(tmp: Path) -> Outcome:
    return Outcome(run_cli(*_train_args(tmp, _good_cache(tmp), "--split", "nope")), 1,
                   ("nope",))  # fmt: skip


@case("run", "train-cache-missing")
def _(tmp: Path) -> Outcome:
    return Outcome(run_cli(*_train_args(tmp, tmp / "nocache")), 1, ("nocache",))


def _train_config_case(name: str, text: str, names: tuple[object, ...]) -> None:
    """``gneva train --config bad.json`` holding ``text`` fails with status 1, naming ``names``."""

    def run(tmp: Path) -> Outcome:
        cfg = tmp / "bad.json"
        cfg.write_text(text)
        args = ("train", "--cache", _good_cache(tmp), "--out", tmp / "run", "--config", cfg)
        return Outcome(run_cli(*args), 1, names)

    case("run", f"train-config-{name}")(run)


_train_config_case("bad-json", '{"model": {', ("bad.json", "line 1"))
_train_config_case("unknown-section", '{"optimizer": {}}', ("bad.json", "optimizer"))


@case("run", "eval-run-missing")
def _(tmp: Path) -> Outcome:
    args = ("eval", "--run", tmp / "norun", "--cache", _good_cache(tmp), "--split", "val")
    return Outcome(run_cli(*args), 1, ("norun",))


# --------------------------------------------------------------------------- the test


def _assert_text(path: Path, text: str) -> None:
    assert path.read_text() == text


def _assert_only(folder: Path, names: set[str]) -> None:
    assert {p.name for p in folder.iterdir()} == names


def _params() -> list:
    out = []
    for c in CASES:
        marks = [pytest.mark.xfail(reason=c.xfail, strict=True)] if c.xfail else []
        out.append(pytest.param(c, id=f"{c.group}:{c.name}", marks=marks))
    return out


@pytest.mark.parametrize("bad", _params())
def test_bad_input(bad: Case, tmp_path: Path) -> None:
    require_shared()
    outcome = bad.run(tmp_path)
    assert_clean_failure(outcome.result, outcome.code, *outcome.names)
    if outcome.raw is not None and outcome.cache is not None:
        assert (outcome.cache / "manifest.json").is_file(), outcome.result.output
        assert_manifest_accounts(outcome.raw, outcome.cache)
        m = manifest(outcome.cache)
        status = {i["key"]: i for i in m["inputs"]}
        for key in outcome.rejected:
            assert status[key]["status"] == "rejected" or status[key]["rejected_scenarios"], status[
                key
            ]
    if outcome.extra is not None:
        outcome.extra()


def test_the_suite_has_at_least_60_kinds() -> None:
    names = [f"{c.group}:{c.name}" for c in CASES]
    assert len(names) == len(set(names))
    assert len(names) >= 60, len(names)
    assert {c.group for c in CASES} >= {"csv", "map", "option", "cache", "run"}
