"""`gneva prep` on a real distributed engine: shard jobs as Ray tasks on a local cluster."""

from __future__ import annotations

import os
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from gneva_data.cache.distributed import prep_on_ray, run_shard
from gneva_data.cache.layout import CacheLayout, file_sha256, read_index
from gneva_data.cache.prep import PrepOptions, prep
from gneva_data.errors import ConfigError
from tests.gneva_data.cache.test_prep import assert_same_cache
from tests.helpers import link_argoverse

OPTS: dict[str, Any] = dict(workers=1, progress=False, items_per_unit=7)  # 49 files: 7 units


@pytest.fixture(scope="module")
def av_raw(tmp_path_factory: pytest.TempPathFactory, argoverse1_root: Path) -> Path:
    return link_argoverse(tmp_path_factory.mktemp("av") / "av_raw", argoverse1_root)


@pytest.fixture(scope="module")
def ray_cluster() -> Iterator[Any]:
    """A local cluster whose workers run at the tests' priority.

    Ray starts its workers at nice 15 (``RAY_worker_niceness``): beside the other pytest-xdist
    worker they got a few percent of a core and the prep took 300 s instead of 10 s.
    """
    ray = pytest.importorskip("ray", reason="the optional extra gneva[ray] is not installed")
    old = os.environ.get("RAY_worker_niceness")
    os.environ["RAY_worker_niceness"] = "0"  # read by the raylet that ray.init starts
    try:
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
        yield ray
    finally:
        ray.shutdown()
        if old is None:
            del os.environ["RAY_worker_niceness"]
        else:
            os.environ["RAY_worker_niceness"] = old


def _shard_bytes(cache: Path) -> dict[str, str]:
    shards = CacheLayout(cache).shards_dir
    return {p.name: file_sha256(p) for p in sorted(shards.iterdir())}


@pytest.mark.slow
@pytest.mark.realdata
def test_ray_prep_equals_one_process(tmp_path: Path, av_raw: Path, ray_cluster: Any) -> None:
    single, on_ray = tmp_path / "single", tmp_path / "ray"
    prep("argoverse", av_raw, single, **OPTS)
    report, shards = prep_on_ray("argoverse", av_raw, on_ray, shards=3, **OPTS)
    assert [s.shard for s in shards] == [(0, 3), (1, 3), (2, 3)]
    assert [s.units_run for s in shards] == [3, 2, 2]  # units 0,3,6 / 1,4 / 2,5
    assert sum(s.samples_written for s in shards) == report.samples_written == 49
    assert report.merged
    assert read_index(single).equals(read_index(on_ray))
    assert _shard_bytes(single) == _shard_bytes(on_ray)  # the sample bytes
    assert_same_cache(single, on_ray)  # manifest and decoded samples too
    # a second run resumes: every unit complete, nothing redone
    _, again = prep_on_ray("argoverse", av_raw, on_ray, shards=3, **OPTS)
    assert sum(s.units_run for s in again) == 0


def test_without_ray_the_error_names_the_extra(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray raises ImportError
    with pytest.raises(ConfigError, match=r"pip install 'gneva\[ray\]'"):
        prep_on_ray("argoverse", tmp_path, tmp_path / "c", shards=2)
    with pytest.raises(ConfigError, match="shards must be >= 1"):
        prep_on_ray("argoverse", tmp_path, tmp_path / "c", shards=0)


@pytest.mark.realdata
def test_run_shard_is_one_shard_job(tmp_path: Path, av_raw: Path) -> None:
    res = run_shard("argoverse", str(av_raw), str(tmp_path / "c"), PrepOptions(**OPTS), (0, 7))
    assert res.shard == (0, 7) and res.units_run == 1 and res.samples_written == 7
    assert not (tmp_path / "c" / "index.parquet").exists()  # the merge comes after all jobs
