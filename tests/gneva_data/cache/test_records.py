"""The typed records of the cache's JSON files read and write what prep writes, exactly.

docs/cache_format.md ("manifest.json", "Integrity"): ``to_json()`` of a record read with
``from_json`` must equal the JSON on disk (keys and values), so existing caches, their
checksums and the resume logic keep working.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from gneva_data.cache import records
from gneva_data.cache.layout import CacheLayout, read_manifest
from gneva_data.cache.manifest import manifest_content_sha256
from gneva_data.cache.prep import PrepOptions, prep, units_dir
from gneva_data.cache.rerun import sidecar_content_sha256
from gneva_data.errors import CacheError


@pytest.fixture(scope="module")
def cache(tmp_path_factory: pytest.TempPathFactory, interaction_root: Path) -> Path:
    out = tmp_path_factory.mktemp("records") / "cache"
    options = PrepOptions(splits=("train", "val"), workers=1, progress=False, limit=3)
    report = prep("interaction", interaction_root, out, options)
    assert report.merged and report.samples_written > 0
    return out


def _json(path: Path) -> dict:
    return json.loads(path.read_text(encoding="utf-8"))


def test_manifest_round_trip_is_exact(cache: Path) -> None:
    path = CacheLayout(cache).manifest_path
    on_disk = _json(path)
    record = read_manifest(cache)
    assert isinstance(record, records.ManifestRecord)
    assert record.to_json() == on_disk
    assert records.ManifestRecord.from_json(on_disk, source=path) == record
    assert record.format_version == records.CACHE_FORMAT_VERSION
    assert manifest_content_sha256(record) == on_disk["manifest_sha256"]
    # written as the JSON of the record (sorted keys, indent 1), byte for byte
    text = json.dumps(record.to_json(), indent=1, sort_keys=True, allow_nan=True) + "\n"
    assert path.read_text(encoding="utf-8") == text


def test_prep_state_round_trip_is_exact(cache: Path) -> None:
    state = units_dir(cache)
    options = _json(state / "options.json")
    assert records.RecordedOptions.from_json(options).to_json() == options
    skipped = _json(state / "skipped.json")
    assert [records.KeyReason.from_json(e).to_json() for e in skipped] == skipped
    sidecars = sorted(state.glob("u*.json"))
    assert sidecars
    for path in sidecars:
        on_disk = _json(path)
        record = records.UnitSidecar.from_json(on_disk, source=path)
        assert record.to_json() == on_disk
        assert sidecar_content_sha256(record.to_json()) == record.sidecar_sha256
        text = json.dumps(record.to_json(), sort_keys=True, allow_nan=True) + "\n"
        assert path.read_text(encoding="utf-8") == text


def test_older_manifest_versions_read(cache: Path) -> None:
    """A version 1 manifest (no split_policy, no coverage / skipped / checksums) still reads."""
    old = _json(CacheLayout(cache).manifest_path)
    for key in ("map_coverage", "skipped", "warnings", "files", "manifest_sha256"):
        old.pop(key)
    old["format_version"] = 1
    for entry in old["inputs"]:
        entry.pop("split_policy")
    del old["counts"]["scenarios_rejected"]
    assert 1 in records.READABLE_FORMAT_VERSIONS
    record = records.ManifestRecord.from_json(old)
    assert record.to_json() == old and record.files is None and record.counts.samples > 0


def test_unknown_manifest_keys_are_kept(cache: Path) -> None:
    """Keys this gneva does not know are kept, so the content checksum still covers them."""
    m = _json(CacheLayout(cache).manifest_path)
    m["added_later"] = {"x": 1}
    record = records.ManifestRecord.from_json(m)
    assert record.to_json() == m
    assert manifest_content_sha256(record) != m["manifest_sha256"]


@pytest.mark.parametrize(
    "edit, match",
    [
        pytest.param(lambda m: m["inputs"][0].pop("split"), r"inputs\[0\] lacks keys \['split'\]"),
        pytest.param(
            lambda m: m["inputs"][0].update(samples="3"),
            r"inputs\[0\]\.samples must be an integer, found '3'",
        ),
        pytest.param(
            lambda m: m["inputs"][0].update(status="lost"), r"inputs\[0\]\.status must be one of"
        ),
        pytest.param(
            lambda m: m["shards"][0].update(bytes=True),
            r"shards\[0\]\.bytes must be an integer, found True",
        ),
        pytest.param(
            lambda m: m["sources"][0].update(sha256=7), r"sources\[0\]\.sha256 must be a string"
        ),
        pytest.param(lambda m: m.update(dataset=None), r"manifest\.dataset must be a string"),
        pytest.param(
            lambda m: m["shards"][0].update(rows=1), r"shards\[0\] has unknown keys \['rows'\]"
        ),
    ],
)
def test_from_json_names_file_key_expected_and_found(cache: Path, edit, match: str) -> None:
    path = CacheLayout(cache).manifest_path
    m = _json(path)
    edit(m)
    with pytest.raises(CacheError, match=match) as info:
        records.ManifestRecord.from_json(m, source=path)
    assert str(path) in str(info.value)


def test_sidecar_validation_names_the_file(cache: Path) -> None:
    path = sorted(units_dir(cache).glob("u*.json"))[0]
    sc = _json(path)
    sc["shard"] = {**sc["shard"], "samples": -0.5} if sc["shard"] else {"name": "x"}
    with pytest.raises(CacheError, match=r"sidecar\.shard") as info:
        records.UnitSidecar.from_json(sc, source=path)
    assert str(path) in str(info.value)
    entry = records.ShardEntry("a.mcap", "mcap", 1, 2, "0" * 64)
    assert records.ShardEntry.from_json(entry.to_json()) == entry
