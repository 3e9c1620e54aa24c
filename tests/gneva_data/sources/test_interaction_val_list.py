"""The official INTERACTION validation list: parsing the real file, splits of raw recordings."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from gneva_data.errors import ConfigError, InputError
from gneva_data.sources.base import GroupUnit, SplitPolicy
from gneva_data.sources.interaction import InteractionAdapter
from gneva_data.sources.interaction_val_list import find_val_list, read_val_list
from tests.conftest import VAL_LIST
from tests.helpers import link_recordings

#: Locations of the real list that the corpus in ../shared/data does not have.
NOT_IN_CORPUS = (
    "DR_CHN_Merging_ZS",
    "DR_CHN_Roundabout_LN",
    "DR_DEU_Merging_MT",
    "DR_DEU_Roundabout_OF",
    "DR_USA_Intersection_GL",
    "DR_USA_Roundabout_FT",
)


@pytest.fixture(scope="module")
def real_list(recordings_corpus: Path) -> Path:
    return recordings_corpus / "recorded_trackfiles" / VAL_LIST


def test_real_list_parses_as_it_is(real_list: Path) -> None:
    text = real_list.read_text()
    assert "DR_USA_Intersection_EP0 \n" in text and not text.endswith("\n")  # as published
    vl = read_val_list(real_list)
    assert len(vl.recordings) == 11
    assert vl.recordings["DR_USA_Intersection_EP0"] == ("vehicle_tracks_005", "vehicle_tracks_007")
    assert vl.recordings["DR_DEU_Roundabout_OF"] == ("vehicle_tracks_002", "vehicle_tracks_008")
    # the last line has no newline
    assert vl.recordings["DR_USA_Roundabout_SR"] == ("vehicle_tracks_001", "vehicle_tracks_006")
    assert len(vl.recordings["DR_USA_Intersection_GL"]) == 11
    assert all(" " not in loc for loc in vl.recordings)
    assert vl.is_val("DR_USA_Intersection_MA", "vehicle_tracks_019")
    assert not vl.is_val("DR_USA_Intersection_MA", "vehicle_tracks_018")
    assert not vl.is_val("DR_USA_Intersection_XX", "vehicle_tracks_019")
    assert len(vl.sha256) == 64


def test_layout_variants_parse_alike(tmp_path: Path, real_list: Path) -> None:
    text = real_list.read_text()
    variants = {
        "crlf": text.replace("\n", "\r\n"),
        "bom_final_newline": "\ufeff" + text + "\n",
        "extra_blank_lines_and_indent": "\n\n" + text.replace("\n", "\n\n  "),
        "csv_suffix_and_tabs": text.replace("_tracks_005", "_tracks_005.csv\t"),
        "repeated_block": text + "\nDR_USA_Intersection_EP0\nvehicle_tracks_005\n",
    }
    expected = read_val_list(real_list).recordings
    for name, body in variants.items():
        p = tmp_path / f"{name}.txt"
        p.write_bytes(body.encode("utf-8"))
        assert read_val_list(p).recordings == expected, name


@pytest.mark.parametrize(
    "body, line, match",
    [
        pytest.param("vehicle_tracks_001\nDR_A\n", 1, "before any location", id="no-header"),
        pytest.param("DR_A\nvehicle_tracks_001\nDR A B\n", 3, "neither", id="spaces-inside"),
        pytest.param("DR_A\n\nvehicle tracks 002\n", 3, "neither", id="bad-stem"),
        pytest.param("DR_A\nDR_B\n", None, "names no recording", id="empty"),
        pytest.param("", None, "names no recording", id="empty-file"),
    ],
)
def test_bad_lists_name_the_line(tmp_path: Path, body: str, line: int | None, match: str) -> None:
    p = tmp_path / "validation-set-list_bad.txt"
    p.write_text(body)
    with pytest.raises(InputError, match=match) as info:
        read_val_list(p)
    assert info.value.path == p and info.value.line == line
    if line is not None:
        assert f"line {line}" in str(info.value)


def test_unreadable_and_several_lists(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="cannot read"):
        read_val_list(tmp_path / "absent.txt")
    (tmp_path / "bin.txt").write_bytes(b"DR_A\n\xff\xfe\n")
    with pytest.raises(InputError, match="not UTF-8"):
        read_val_list(tmp_path / "bin.txt")
    assert find_val_list(tmp_path / "nope") is None
    assert find_val_list(tmp_path) is None
    (tmp_path / "validation-set-list_a.txt").write_text("DR_A\nvehicle_tracks_000\n")
    assert find_val_list(tmp_path) == tmp_path / "validation-set-list_a.txt"
    (tmp_path / "validation-set-list_b.txt").write_text("DR_A\nvehicle_tracks_001\n")
    with pytest.raises(ConfigError, match="2 validation lists"):
        find_val_list(tmp_path)


@pytest.mark.realdata
def test_corpus_recordings_take_the_official_split(
    recordings_corpus: Path, real_list: Path
) -> None:
    adapter = InteractionAdapter(recordings_corpus)
    items = adapter.discover(("train", "val", "test"))
    assert len(items) == 54 and all(i.kind == "recording" for i in items)
    vl = read_val_list(real_list)
    for i in items:
        stem = Path(i.key).stem
        assert i.split == ("val" if vl.is_val(i.location, stem) else "train"), i.key
        assert i.split_policy == SplitPolicy.VAL_LIST and i.group_unit == GroupUnit.INPUT
    assert sum(i.split == "val" for i in items) == 11
    report = adapter.split_report()
    assert report is not None
    assert report["policy"] == "val_list" and report["recordings"] == {"train": 43, "val": 11}
    assert report["val_list"] == f"recorded_trackfiles/{VAL_LIST}"
    assert tuple(report["missing_locations"]) == NOT_IN_CORPUS
    assert report["missing_locations"]["DR_DEU_Roundabout_OF"] == [
        "vehicle_tracks_002",
        "vehicle_tracks_008",
    ]
    assert report["missing_recordings"] == [] and report["unlisted_locations"] == []
    assert "DR_USA_Roundabout_SR/vehicle_tracks_006" in report["val_recordings"]
    # only val asked for: only the listed recordings
    val_only = adapter.discover(("val",))
    assert sorted(i.key for i in val_only) == sorted(i.key for i in items if i.split == "val")


@pytest.mark.realdata
def test_without_a_list_recordings_keep_recording_split(
    tmp_path: Path, recordings_corpus: Path
) -> None:
    raw = link_recordings(
        tmp_path / "raw",
        recordings_corpus,
        {"DR_USA_Intersection_EP1": ["vehicle_tracks_000"]},
        val_list=False,
    )
    items = InteractionAdapter(raw).discover(("train", "val"))
    assert [(i.split, i.split_policy) for i in items] == [("train", SplitPolicy.RECORDING_SPLIT)]
    ad = InteractionAdapter(raw, recording_split="val")
    assert [i.split for i in ad.discover(("train", "val"))] == ["val"]
    assert ad.split_report() == {
        "policy": "recording_split",
        "val_list": None,
        "val_list_sha256": None,
        "recordings": {"val": 1},
        "val_recordings": [],
        "missing_locations": {},
        "missing_recordings": [],
        "unlisted_locations": [],
    }
    with pytest.raises(InputError, match="no INTERACTION inputs"):
        InteractionAdapter(raw).discover(("val",))


@pytest.mark.realdata
def test_given_list_reports_what_the_disk_lacks(tmp_path: Path, recordings_corpus: Path) -> None:
    raw = link_recordings(
        tmp_path / "raw",
        recordings_corpus,
        {
            "DR_USA_Intersection_EP1": ["vehicle_tracks_000", "vehicle_tracks_002"],
            "DR_USA_Roundabout_SR": ["vehicle_tracks_000"],
        },
        val_list=False,
    )
    own = tmp_path / "my_val.txt"
    own.write_text(
        "DR_USA_Intersection_EP1 \nvehicle_tracks_002\nvehicle_tracks_004\n\n"
        "DR_XX_Unknown_Place\nvehicle_tracks_000\n"
    )
    ad = InteractionAdapter(raw, val_list=own)
    splits = {i.key: i.split for i in ad.discover(("train", "val"))}
    assert splits == {
        "recorded_trackfiles/DR_USA_Intersection_EP1/vehicle_tracks_000.csv": "train",
        "recorded_trackfiles/DR_USA_Intersection_EP1/vehicle_tracks_002.csv": "val",
        "recorded_trackfiles/DR_USA_Roundabout_SR/vehicle_tracks_000.csv": "train",
    }
    report = ad.split_report()
    assert report is not None and report["val_list"] == os.path.abspath(own)
    assert report["missing_locations"] == {"DR_XX_Unknown_Place": ["vehicle_tracks_000"]}
    assert report["missing_recordings"] == ["DR_USA_Intersection_EP1/vehicle_tracks_004"]
    assert report["unlisted_locations"] == ["DR_USA_Roundabout_SR"]
    # use_val_list=False ignores it; a list that does not exist is an error
    off = InteractionAdapter(raw, val_list=own, use_val_list=False)
    assert {i.split for i in off.discover(("train", "val"))} == {"train"}
    with pytest.raises(InputError, match="validation list not found"):
        InteractionAdapter(raw, val_list=tmp_path / "absent.txt").discover(("train",))
