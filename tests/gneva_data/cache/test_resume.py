"""Crash safety and resume of `gneva prep`: kill -9 mid-way, re-run, compare with a clean run."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from gneva_data.cache.check import check_cache
from gneva_data.cache.layout import CacheLayout, read_index, read_manifest
from gneva_data.cache.manifest import without_volatile
from gneva_data.cache.prep import prep, units_dir
from tests.helpers import link_argoverse, read_back

COPIES = 20  # 49 real CSVs x 20 symlinked copies = 980 inputs
ITEMS_PER_UNIT = 20  # -> 49 units


def _done_units(out: Path) -> int:
    d = units_dir(out)
    return len(list(d.glob("u*.json"))) if d.is_dir() else 0


@pytest.mark.realdata
def test_kill_9_then_resume_equals_uninterrupted_run(tmp_path: Path, argoverse1_root: Path) -> None:
    raw = link_argoverse(tmp_path / "raw", argoverse1_root, COPIES)
    killed, clean = tmp_path / "killed", tmp_path / "clean"
    cmd = [
        sys.executable, "-m", "gneva_cli.main", "prep", "--dataset", "argoverse",
        "--raw", str(raw), "--out", str(killed), "--workers", "1", "--no-progress",
        "--items-per-unit", str(ITEMS_PER_UNIT),
    ]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 60
    while _done_units(killed) < 3 and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.002)
    assert proc.poll() is None, "prep finished before it could be killed; add more input"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    done_at_kill = _done_units(killed)
    assert 3 <= done_at_kill < 49
    assert not (killed / "index.parquet").exists()  # nothing half-done is presented as a cache

    report = prep(
        "argoverse", raw, killed, workers=1, progress=False, items_per_unit=ITEMS_PER_UNIT
    )
    assert report.units_skipped >= done_at_kill - 1 and report.units_run >= 1
    assert report.units_skipped + report.units_run == 49
    assert CacheLayout(killed).stray_tmp_files() == []
    prep("argoverse", raw, clean, workers=1, progress=False, items_per_unit=ITEMS_PER_UNIT)

    assert read_index(killed).equals(read_index(clean))
    assert without_volatile(read_manifest(killed)) == without_volatile(read_manifest(clean))
    a, b = read_back(killed), read_back(clean)
    assert len(a) == COPIES * 49 and sorted(a) == sorted(b)
    assert all(a[k].equals(b[k]) for k in a)
    assert check_cache(killed).ok


@pytest.mark.realdata
def test_resume_redoes_broken_and_unconfirmed_units_only(
    tmp_path: Path, argoverse1_root: Path
) -> None:
    raw = tmp_path / "raw"
    (raw / "train" / "data").mkdir(parents=True)
    (raw / "map_files").symlink_to(argoverse1_root / "map_files")
    for src in sorted((argoverse1_root / "forecasting_sample" / "data").glob("*.csv")):
        (raw / "train" / "data" / src.name).symlink_to(src)
    out = tmp_path / "cache"
    opts = dict(workers=1, progress=False, items_per_unit=10)
    first = prep("argoverse", raw, out, **opts)  # type: ignore[arg-type]
    assert first.units_run == 5
    before = without_volatile(read_manifest(out))

    again = prep("argoverse", raw, out, **opts)  # type: ignore[arg-type]
    assert (again.units_run, again.units_skipped) == (0, 5)

    layout = CacheLayout(out)
    shards = sorted(layout.shards_dir.iterdir())
    with open(shards[0], "r+b") as f:  # truncated shard: its unit must be redone
        f.truncate(shards[0].stat().st_size - 7)
    sidecars = sorted(units_dir(out).glob("u*.json"))
    sidecars[1].unlink()  # shard renamed but sidecar never written: unconfirmed
    stray = shards[2].with_name(shards[2].name + ".tmp-999999")
    stray.write_bytes(b"half a shard")
    third = prep("argoverse", raw, out, **opts)  # type: ignore[arg-type]
    assert (third.units_run, third.units_skipped) == (2, 3)
    assert not stray.exists() and layout.stray_tmp_files() == []
    assert without_volatile(read_manifest(out)) == before
    assert check_cache(out).ok
