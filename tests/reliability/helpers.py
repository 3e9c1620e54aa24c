"""Helpers of the bad-input and fault-sweep suites: modified copies of the real files.

Every case works on a copy in ``tmp_path`` of a few real files of ``../shared/data`` (never
the originals), runs the ``gneva`` CLI in-process with click's CliRunner and checks the
exit status, that the message names the file or option, and that no traceback was printed.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path

import pytest
from click.testing import CliRunner
from gneva_cli.main import cli

from tests.conftest import SHARED_DATA

INTERACTION = SHARED_DATA / "interaction"
ARGOVERSE1 = SHARED_DATA / "argoverse1"
AV_CSV_DIR = ARGOVERSE1 / "forecasting_sample" / "data"
#: The Lanelet2 project's example map (Karlsruhe): a real map of another place.
LANELET2_EXAMPLE = SHARED_DATA / "lanelet2" / "mapping_example.osm"
#: The two locations of the real case files.
LOCATIONS = ("DR_DEU_Roundabout_OF", "DR_USA_Intersection_EP0")
#: The val case file of :func:`interaction_raw` (relative to the raw root).
VAL_FILE = "val/DR_DEU_Roundabout_OF_val.csv"
#: INTERACTION case-file header.
CASE_HEADER = "case_id,track_id,frame_id,timestamp_ms,agent_type,x,y,vx,vy,psi_rad,length,width"


def require_shared() -> None:
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real sample data not found at {SHARED_DATA}")


@dataclass
class Result:
    code: int
    output: str
    exception: BaseException | None


def run_cli(*args: object) -> Result:
    """``gneva ARGS`` in-process (stdout and stderr together)."""
    result = CliRunner().invoke(cli, [str(a) for a in args])
    exc = result.exception if not isinstance(result.exception, SystemExit) else None
    return Result(result.exit_code, result.output, exc)


def assert_clean_failure(result: Result, code: int, *names: object) -> None:
    """Exit status ``code``, no traceback, and a message line naming every one of ``names``."""
    assert result.code == code, (result.code, result.output, result.exception)
    assert "Traceback" not in result.output and result.exception is None, result.output
    lines = [ln for ln in result.output.splitlines() if ln.strip()]
    assert lines, "no message"
    for name in names:
        assert str(name) in result.output, (name, result.output)


def case_lines(src: Path, cases: tuple[str, ...]) -> list[str]:
    """Header + the rows of ``cases`` (case ids as written, e.g. ``"1.0"``) of a case file."""
    lines = src.read_text().splitlines()
    return [lines[0]] + [ln for ln in lines[1:] if ln.split(",", 1)[0] in cases]


def interaction_raw(tmp: Path, *, val_cases: tuple[str, ...] = ("1.0", "2.0")) -> Path:
    """A small INTERACTION raw root: both maps, one train case file, one val case file.

    ``train/DR_USA_Intersection_EP0_train.csv`` (case 1) and
    ``val/DR_DEU_Roundabout_OF_val.csv`` (``val_cases``), cut from the real files.
    """
    raw = tmp / "raw"
    (raw / "maps").mkdir(parents=True)
    for loc in LOCATIONS:
        for ext in (".osm", ".osm_xy"):
            if (INTERACTION / "maps" / f"{loc}{ext}").is_file():
                shutil.copy(INTERACTION / "maps" / f"{loc}{ext}", raw / "maps" / f"{loc}{ext}")
    (raw / "train").mkdir()
    (raw / "val").mkdir()
    train = case_lines(INTERACTION / "train" / "DR_USA_Intersection_EP0_train.csv", ("1.0",))
    (raw / "train" / "DR_USA_Intersection_EP0_train.csv").write_text("\n".join(train) + "\n")
    val = case_lines(INTERACTION / "val" / "DR_DEU_Roundabout_OF_val.csv", val_cases)
    (raw / "val" / "DR_DEU_Roundabout_OF_val.csv").write_text("\n".join(val) + "\n")
    return raw


def argoverse_raw(tmp: Path, names: tuple[str, ...] = ("1.csv", "2.csv")) -> Path:
    """A small Argoverse 1 raw root: ``train/data/<names>`` copied, the real maps linked."""
    raw = tmp / "av_raw"
    data = raw / "train" / "data"
    data.mkdir(parents=True)
    (raw / "map_files").symlink_to(ARGOVERSE1 / "map_files")
    for name in names:
        shutil.copy(AV_CSV_DIR / name, data / name)
    return raw


def prep_args(raw: Path, out: Path, *extra: object, dataset: str = "interaction") -> list[object]:
    return ["prep", "--dataset", dataset, "--raw", raw, "--out", out, "--workers", "1",
            "--no-progress", *extra]  # fmt: skip


def manifest(cache: Path) -> dict:
    return json.loads((cache / "manifest.json").read_text())


def raw_entries(raw: Path) -> set[str]:
    """Keys (relative paths) of everything under the raw split folders: files, links, and
    folders named ``*.csv``; a nested folder counts through its own key."""
    found: set[str] = set()
    for split_dir in ("train", "val", "test", "test_obs"):
        folder = raw / split_dir
        if not folder.is_dir():
            continue
        base = folder / "data" if (folder / "data").is_dir() else folder
        for p in base.iterdir():
            found.add(p.relative_to(raw).as_posix())
    return found


def assert_manifest_accounts(raw: Path, cache: Path) -> None:
    """Every entry of the raw split folders is in the manifest exactly once: an input
    (written, or rejected with its reason) or a skipped entry (with its reason)."""
    m = manifest(cache)
    keys = [i["key"] for i in m["inputs"]] + [s["key"] for s in m.get("skipped", [])]
    assert len(keys) == len(set(keys)), keys
    missing = sorted(raw_entries(raw) - {k.rstrip("/") for k in keys})
    assert not missing, f"not accounted for in the manifest: {missing}"
    for entry in m["inputs"]:
        assert entry["status"] in ("written", "rejected")
        if entry["status"] == "rejected":
            assert entry["reason"], entry
    for entry in m.get("skipped", []):
        assert entry["reason"], entry
