"""Prep guards: one writer per cache folder (lock), a full disk, rows cut short, skipped
entries and duplicate inputs, map coverage helpers."""

from __future__ import annotations

import errno
import subprocess
import sys
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from gneva_data.cache.coverage import Coverage, format_coverage, merge_coverage
from gneva_data.cache.inputs_scan import duplicate_inputs, skipped_entries
from gneva_data.cache.records import InputEntry, InputStatus, SourceEntry
from gneva_data.csv_rows import check_field_counts
from gneva_data.errors import SchemaError
from tests.reliability.helpers import (
    assert_clean_failure,
    prep_args,
    run_cli,
)

HOLD = """
import sys, time
from pathlib import Path
from gneva_data.cache.guard import prep_lock
shard = None if sys.argv[2] == "-" else tuple(int(x) for x in sys.argv[2].split("/"))
with prep_lock(Path(sys.argv[1]), shard):
    print("held", flush=True)
    time.sleep(60)
"""


class Holder:
    """Another process that holds the prep lock of ``out`` (whole prep or one shard job)."""

    def __init__(self, out: Path, shard: str = "-") -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-c", HOLD, str(out), shard], stdout=subprocess.PIPE, text=True
        )
        assert self.proc.stdout is not None
        assert self.proc.stdout.readline().strip() == "held"

    def stop(self) -> None:
        self.proc.kill()  # only the process this test started
        self.proc.wait()


@pytest.mark.realdata
def test_second_prep_into_the_same_out_refuses_and_leaves_the_first_alone(
    raw: Path, out: Path
) -> None:
    holder = Holder(out)
    try:
        # the first prep's temporary shard, which a second prep used to delete
        (out / "shards").mkdir(parents=True)
        tmp_shard = out / "shards" / "u00000-abc.mcap.tmp-999999"
        tmp_shard.write_bytes(b"in progress")
        result = run_cli(*prep_args(raw, out))
        assert_clean_failure(result, 1, "--out", "another gneva prep", "pid")
        assert tmp_shard.read_bytes() == b"in progress"
        result = run_cli("prep", "--merge", "--out", out)
        assert_clean_failure(result, 1, "another gneva prep")
    finally:
        holder.stop()
    tmp_shard.unlink()
    assert run_cli(*prep_args(raw, out)).code == 0  # the lock went with its process


@pytest.mark.realdata
def test_shard_jobs_run_side_by_side_but_not_twice(raw: Path, out: Path) -> None:
    holder = Holder(out, "0/2")
    try:
        assert run_cli(*prep_args(raw, out, "--shard", "1/2")).code == 0
        assert_clean_failure(run_cli(*prep_args(raw, out, "--shard", "0/2")), 1, "shard-0-of-2")
        assert_clean_failure(run_cli(*prep_args(raw, out)), 1, "another gneva prep")
    finally:
        holder.stop()
    assert run_cli(*prep_args(raw, out, "--shard", "0/2")).code == 0
    assert run_cli("prep", "--merge", "--out", out).code == 0


@pytest.mark.realdata
def test_full_disk_while_the_index_is_written(
    raw: Path, out: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    original = pl.DataFrame.write_parquet

    def full(self: pl.DataFrame, file: object, *a: object, **k: object) -> None:
        if "index.parquet" in str(file):
            Path(str(file)).write_bytes(b"PAR1 half")
            raise OSError(errno.ENOSPC, "No space left on device")
        original(self, file, *a, **k)  # type: ignore[arg-type]

    monkeypatch.setattr(pl.DataFrame, "write_parquet", full)
    result = run_cli(*prep_args(raw, out))
    assert_clean_failure(result, 3, "index.parquet", "No space left on device")
    assert not (out / "index.parquet").exists()
    assert not list(out.glob("index.parquet.tmp-*"))
    monkeypatch.setattr(pl.DataFrame, "write_parquet", original)
    result = run_cli(*prep_args(raw, out))
    assert result.code == 0, result.output
    assert run_cli("check", out).code == 0


def test_field_counts() -> None:
    check_field_counts("f.csv", b"a,b,c\n1,2,3\r\n\n4,5,6")
    with pytest.raises(SchemaError, match=r"line 3.*cut off"):
        check_field_counts("f.csv", b"a,b,c\n1,2,3\n4,5")
    with pytest.raises(SchemaError, match=r"f\.csv, line 2: row has fewer"):
        check_field_counts("f.csv", b"a,b,c\n1,2\n4,5,6\n")
    with pytest.raises(SchemaError, match=r"line 2: row has more"):
        check_field_counts("f.csv", b'a,"b"\n1,2,3\n')


def test_skipped_entries_and_duplicates(tmp_path: Path) -> None:
    from gneva_data.sources.base import InputItem

    raw = tmp_path / "raw"
    (raw / "val" / "nested").mkdir(parents=True)
    for name in ("A_val.csv", "B_val.CSV", "C_val.csv.gz", "notes.txt"):
        (raw / "val" / name).write_text("x")
    (raw / "val" / "D_val.csv").symlink_to(tmp_path / "gone")
    items = [InputItem(key="val/A_val.csv", path=raw / "val" / "A_val.csv", split="val",
                       kind="case_file")]  # fmt: skip
    got = {s.key: s.reason for s in skipped_entries(raw, "interaction", ["val"], items)}
    assert set(got) == {"val/nested", "val/B_val.CSV", "val/C_val.csv.gz", "val/notes.txt",
                        "val/D_val.csv"}  # fmt: skip
    assert "lower case" in got["val/B_val.CSV"] and "decompress" in got["val/C_val.csv.gz"]
    assert "subfolders" in got["val/nested"] and "symbolic link" in got["val/D_val.csv"]
    sources = [SourceEntry("train/a.csv", 1, "f" * 64), SourceEntry("val/a.csv", 1, "f" * 64),
               SourceEntry("val/b.csv", 1, "e" * 64)]  # fmt: skip
    inputs = [InputEntry(k, split, InputStatus.WRITTEN, 1, "", ())
              for k, split in (("train/a.csv", "train"), ("val/a.csv", "val"))]  # fmt: skip
    (warning,) = duplicate_inputs(sources, inputs)
    assert "train and val" in warning and "train/a.csv" in warning and "val/a.csv" in warning


def test_coverage_counts() -> None:
    a, b = Coverage(), Coverage()
    a.add("X", False)
    a.add("X", True)
    b.add("X", False)
    b.add("Y", True)
    merged = merge_coverage([a.to_json(), b.to_json(), None])
    assert merged["X"] == {"scenarios": 3, "uncovered": 1, "covered_share": pytest.approx(2 / 3)}
    assert merged["Y"]["uncovered"] == 1
    lines = format_coverage(merged)
    assert any("Y: 0 of 1 covered" in ln and "does not cover" in ln for ln in lines)
    assert np.isfinite(merged["X"]["covered_share"])
