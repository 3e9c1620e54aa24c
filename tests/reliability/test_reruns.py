"""Re-running the same ``gneva prep`` redoes every unit whose inputs (sha256), options or
outputs differ, says so, and never keeps a stale result; and what prep did not read is in the
manifest."""

from __future__ import annotations

import errno
import json
import shutil
from pathlib import Path

import pytest

from gneva_data.cache.check import check_cache
from gneva_data.cache.layout import read_index
from tests.reliability.helpers import (
    INTERACTION,
    LANELET2_EXAMPLE,
    VAL_FILE,
    assert_clean_failure,
    assert_manifest_accounts,
    manifest,
    prep_args,
    run_cli,
)

pytestmark = pytest.mark.realdata


def _prep(raw: Path, out: Path, *extra: object) -> str:
    result = run_cli(*prep_args(raw, out, *extra))
    assert result.code == 0, result.output
    assert check_cache(out).ok
    return result.output


def _status(out: Path, key: str) -> dict:
    return {i["key"]: i for i in manifest(out)["inputs"]}[key]


def _val_samples(out: Path) -> int:
    return int((read_index(out)["split"] == "val").sum())


def test_fixed_input_is_redone(raw: Path, out: Path) -> None:
    good = (raw / VAL_FILE).read_text()
    (raw / VAL_FILE).write_text(good.replace("case_id", "caseid", 1))  # broken header
    _prep(raw, out)
    assert _status(out, VAL_FILE)["status"] == "rejected"
    (raw / VAL_FILE).write_text(good)  # the user fixes it
    text = _prep(raw, out)
    assert "redone" in text and VAL_FILE in text and "changed" in text, text
    assert _status(out, VAL_FILE)["status"] == "written" and _val_samples(out) > 0


def test_changed_input_is_redone(raw: Path, out: Path) -> None:
    _prep(raw, out)
    before = _val_samples(out)
    # the same file name, now with three cases instead of two
    from tests.reliability.helpers import case_lines

    lines = case_lines(INTERACTION / "val" / "DR_DEU_Roundabout_OF_val.csv", ("1.0", "2.0", "3.0"))
    (raw / VAL_FILE).write_text("\n".join(lines) + "\n")
    text = _prep(raw, out)
    assert "redone" in text and VAL_FILE in text, text
    assert _val_samples(out) > before


@pytest.mark.parametrize("what", ["shard-flipped", "shard-truncated", "shard-deleted", "sidecar"])
def test_damaged_output_is_redone(raw: Path, out: Path, what: str) -> None:
    _prep(raw, out)
    index_before = read_index(out).drop("shard")
    shard = sorted((out / "shards").iterdir())[-1]
    if what == "shard-flipped":
        data = bytearray(shard.read_bytes())
        data[len(data) // 2] ^= 0x01
        shard.write_bytes(bytes(data))
    elif what == "shard-truncated":
        shard.write_bytes(shard.read_bytes()[:-100])
    elif what == "shard-deleted":
        shard.unlink()
    else:
        side = sorted((out / "prep_units").glob("u*.json"))[-1]
        sc = json.loads(side.read_text())
        sc["index_rows"][0]["split"] = "train"
        side.write_text(json.dumps(sc))
    text = _prep(raw, out)
    assert "redone" in text, text
    assert read_index(out).drop("shard").equals(index_before)


def test_removed_and_added_inputs_leave_no_stale_unit(raw: Path, out: Path) -> None:
    _prep(raw, out)
    (raw / "train" / "DR_USA_Intersection_EP0_train.csv").unlink()
    _prep(raw, out)
    assert set(read_index(out)["split"]) == {"val"}
    assert [i["key"] for i in manifest(out)["inputs"]] == [VAL_FILE]
    shutil.copy(INTERACTION / "train" / "DR_USA_Intersection_EP0_train.csv", raw / "train")
    _prep(raw, out)
    assert set(read_index(out)["split"]) == {"train", "val"}
    assert len(list((out / "prep_units").glob("u*.json"))) == 2


def test_unchanged_rerun_resumes_everything(raw: Path, out: Path) -> None:
    _prep(raw, out)
    first = manifest(out)
    text = _prep(raw, out)
    assert "redone" not in text and "0 run, 2 resumed" in text, text
    again = manifest(out)
    assert {k: v for k, v in again.items() if k not in ("created_utc", "manifest_sha256")} == {
        k: v for k, v in first.items() if k not in ("created_utc", "manifest_sha256")
    }


def test_skipped_entries_and_duplicate_inputs_are_in_the_manifest(raw: Path, out: Path) -> None:
    (raw / "val" / "nested").mkdir()
    shutil.copy(raw / VAL_FILE, raw / "val" / "nested" / "DR_DEU_Roundabout_OF_val.csv")
    shutil.copy(raw / VAL_FILE, raw / "val" / "DR_USA_Intersection_EP0_val.CSV")
    (raw / "val" / "DR_USA_Intersection_EP0_val.csv.gz").write_bytes(b"\x1f\x8b")
    # the same content under two splits (renamed so the location differs)
    shutil.copy(raw / VAL_FILE, raw / "train" / "DR_DEU_Roundabout_OF_train.csv")
    text = _prep(raw, out)
    m = manifest(out)
    skipped = {s["key"]: s["reason"] for s in m["skipped"]}
    assert set(skipped) == {"val/nested", "val/DR_USA_Intersection_EP0_val.CSV",
                            "val/DR_USA_Intersection_EP0_val.csv.gz"}  # fmt: skip
    assert_manifest_accounts(raw, out)
    assert any("train and val" in w for w in m["warnings"]), m["warnings"]
    assert "warning" in text and "train and val" in text, text
    info = run_cli("info", out)
    assert info.code == 0 and "skipped" in info.output and "nested" in info.output


def test_map_coverage_is_reported_and_strict_fails(raw: Path, out: Path, tmp_path: Path) -> None:
    # a map of another place (the Lanelet2 example, Karlsruhe) under the roundabout's name
    (raw / "maps" / "DR_DEU_Roundabout_OF.osm_xy").unlink()
    shutil.copy(LANELET2_EXAMPLE, raw / "maps" / "DR_DEU_Roundabout_OF.osm")
    result = run_cli(*prep_args(raw, out))
    assert result.code == 0, result.output  # the intersection is still written
    cov = manifest(out)["map_coverage"]
    assert cov["DR_DEU_Roundabout_OF"]["uncovered"] == cov["DR_DEU_Roundabout_OF"]["scenarios"] > 0
    assert cov["DR_USA_Intersection_EP0"]["uncovered"] == 0
    assert "nearest map element" in result.output
    info = run_cli("info", out)
    assert "DR_DEU_Roundabout_OF: 0 of" in info.output, info.output
    assert_clean_failure(run_cli(*prep_args(raw, tmp_path / "c2", "--strict")), 1,
                         "DR_DEU_Roundabout_OF")  # fmt: skip


def test_full_disk_while_a_shard_is_written(
    raw: Path, out: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from gneva_data.cache import shards

    original = shards.McapShardWriter._write_payload

    def full(self: object, sample_id: str, payload: bytes) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(shards.McapShardWriter, "_write_payload", full)
    result = run_cli(*prep_args(raw, out))
    assert_clean_failure(result, 3, "No space left on device", ".mcap")
    assert not [p for p in out.rglob("*") if ".tmp-" in p.name]
    monkeypatch.setattr(shards.McapShardWriter, "_write_payload", original)
    _prep(raw, out)
