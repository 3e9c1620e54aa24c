"""The data commands through click's CliRunner: prep / split / info / check and exit codes."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import polars as pl
import pytest
from click.testing import CliRunner
from gneva_cli.main import cli

from gneva_data.cache.layout import CacheLayout, read_index
from tests.conftest import VAL_LIST
from tests.helpers import link_recordings


def _run(*args: str) -> tuple[int, str]:
    result = CliRunner().invoke(cli, [str(a) for a in args])
    return result.exit_code, result.output


@pytest.fixture(scope="module")
def interaction_cache(tmp_path_factory: pytest.TempPathFactory, interaction_root: Path) -> Path:
    out = tmp_path_factory.mktemp("cli") / "cache"
    code, text = _run(
        "prep", "--dataset", "interaction", "--raw", interaction_root, "--out", out,
        "--workers", "1", "--no-progress",
    )  # fmt: skip
    assert code == 0, text
    return out


def _av_raw(tmp: Path, argoverse1_root: Path, n: int, broken: int) -> Path:
    raw = tmp / "raw"
    data = raw / "train" / "data"
    data.mkdir(parents=True)
    (raw / "map_files").symlink_to(argoverse1_root / "map_files")
    for src in sorted((argoverse1_root / "forecasting_sample" / "data").glob("*.csv"))[:n]:
        (data / src.name).symlink_to(src)
    for k in range(broken):
        (data / f"broken{k}.csv").write_text("TIMESTAMP,TRACK_ID,OBJECT_TYPE,X\n1,a,AGENT,oops\n")
    return raw


@pytest.mark.realdata
def test_prep_prints_summary_and_check_is_clean(interaction_cache: Path) -> None:
    n = read_index(interaction_cache).height
    code, text = _run("check", interaction_cache)
    assert code == 0 and "OK" in text, text
    code, text = _run("info", interaction_cache, "--json")
    assert code == 0 and json.loads(text)
    code, text = _run("info", interaction_cache)
    assert code == 0 and "roundabout" in text and f"{n:,}" in text


@pytest.mark.realdata
@pytest.mark.parametrize(
    "label, location",
    [
        pytest.param("roundabout", "DR_DEU_Roundabout_OF", id="roundabout-OF"),
        pytest.param("intersection", "DR_USA_Intersection_EP0", id="intersection-EP0"),
    ],
)
def test_split_by_scenario_selects_exactly_that_location(
    interaction_cache: Path, label: str, location: str
) -> None:
    code, text = _run("split", "--cache", interaction_cache, "--scenario", label)
    assert code == 0, text
    got = pl.read_parquet(interaction_cache / "splits" / f"{label}_all.parquet")
    index = read_index(interaction_cache)
    # sample ids are {dataset}/{split}/{location}/...: derive the expectation from the id text
    want = sorted(s for s in index["sample_id"].to_list() if s.split("/")[2] == location)
    assert got["sample_id"].to_list() == want and len(want) > 0


@pytest.mark.realdata
def test_split_errors_list_what_is_available(interaction_cache: Path) -> None:
    code, text = _run("split", "--cache", interaction_cache, "--scenario", "merging")
    assert code == 1 and "intersection" in text and "roundabout" in text
    code, text = _run("split", "--cache", interaction_cache, "--locations", "Nowhere")
    assert code == 1 and "DR_DEU_Roundabout_OF" in text
    code, text = _run(
        "split", "--cache", interaction_cache, "--scenario", "roundabout",
        "--protocol", "cross-scenario",
    )  # fmt: skip
    assert code == 0 and "val_intersection" in text and "val_roundabout" in text


@pytest.mark.realdata
def test_truncated_shard_fails_check_naming_it(tmp_path: Path, interaction_cache: Path) -> None:
    cache = tmp_path / "copy"
    shutil.copytree(interaction_cache, cache)
    shard = sorted(CacheLayout(cache).shards_dir.iterdir())[1]
    with open(shard, "r+b") as f:
        f.truncate(shard.stat().st_size - 5)
    for quick in ([], ["--quick"]):
        code, text = _run("check", cache, *quick)
        assert code == 1 and shard.name in text, text
    code, text = _run("check", cache, "--json")
    assert code == 1 and not json.loads(text)["ok"]


@pytest.mark.realdata
def test_strict_and_non_strict_exit_codes(tmp_path: Path, argoverse1_root: Path) -> None:
    raw = _av_raw(tmp_path, argoverse1_root, n=3, broken=1)
    base = ["prep", "--dataset", "argoverse", "--raw", raw, "--workers", "1", "--no-progress"]
    code, text = _run(*base, "--out", tmp_path / "lenient")
    assert code == 0 and "broken0.csv" in text and "inputs rejected 1" in text, text
    code, text = _run(*base, "--out", tmp_path / "strict", "--strict")
    assert code == 1 and "broken0.csv" in text and "--strict" in text, text
    raw_bad = _av_raw(tmp_path / "b", argoverse1_root, n=0, broken=2)
    code, text = _run("prep", "--dataset", "argoverse", "--raw", raw_bad, "--out",
                      tmp_path / "none", "--workers", "1", "--no-progress")  # fmt: skip
    assert code == 1 and "no sample was written" in text


def test_bad_invocations(tmp_path: Path) -> None:
    code, text = _run("prep", "--dataset", "interaction", "--raw", tmp_path, "--out",
                      tmp_path / "o", "--shard", "3/2")  # fmt: skip
    assert code == 2 and "0 <= I < N" in text
    code, text = _run("prep", "--merge", "--out", tmp_path / "empty")
    assert code == 1 and "no prep state" in text
    code, text = _run("prep", "--out", tmp_path / "o")
    assert code == 2 and "--dataset" in text
    code, text = _run("check", tmp_path / "missing")
    assert code == 1


@pytest.mark.realdata
def test_prep_of_recordings_with_the_official_list_gives_train_and_val(
    tmp_path: Path, recordings_corpus: Path
) -> None:
    raw = link_recordings(  # 000 is listed (val)
        tmp_path / "raw",
        recordings_corpus,
        {"DR_USA_Roundabout_EP": ["vehicle_tracks_000", "vehicle_tracks_001"]},
    )
    # no --splits / --recordings / --val-list: the list next to the recordings is used
    code, text = _run("prep", "--dataset", "interaction", "--raw", raw, "--out", tmp_path / "c",
                      "--workers", "1", "--no-progress", "--map-radius-m", "5")  # fmt: skip
    assert code == 0, text
    index = read_index(tmp_path / "c")
    assert set(index["split"]) == {"train", "val"}
    code, text = _run("info", tmp_path / "c")
    assert code == 0 and "policy val_list (train 1, val 1)" in text, text
    n_val = index.filter(pl.col("split") == "val").height
    assert f"val    DR_USA_Roundabout_EP  {n_val:,}" in text, text
    assert "listed, not on disk: DR_CHN_Merging_ZS" in text
    code, text = _run("info", tmp_path / "c", "--json")
    rows = json.loads(text)["counts_by_split_location"]
    assert {(r["split"], r["groups"]) for r in rows} == {("train", 1), ("val", 1)}
    # --no-val-list: every recording is train; --val-list with argoverse is a usage error
    code, text = _run("prep", "--dataset", "interaction", "--raw", raw, "--out", tmp_path / "n",
                      "--workers", "1", "--no-progress", "--map-radius-m", "0", "--no-val-list")  # fmt: skip
    assert code == 0 and set(read_index(tmp_path / "n")["split"]) == {"train"}, text
    code, text = _run("prep", "--dataset", "argoverse", "--raw", raw, "--out", tmp_path / "a",
                      "--val-list", raw / "recorded_trackfiles" / VAL_LIST)  # fmt: skip
    assert code == 2 and "--dataset interaction" in text
