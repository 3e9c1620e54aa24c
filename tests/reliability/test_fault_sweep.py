"""Fault sweep: random single-bit flips and truncations of every kind of cache file.

Caches of both shard formats are prepared from copies of real INTERACTION files; each fault
is applied to a fresh copy of the cache. ``gneva check`` must fail on every fault that
changes content (every flip and truncation of a binary file; for ``manifest.json`` every one
whose JSON differs), and nothing may crash: ``check_cache``, ``cache_info`` and reading every
sample through ``GnevaDataset`` either succeed or raise a :class:`GnevaError`, and the CLI
exits 1 with a message and no traceback.
"""

from __future__ import annotations

import json
import random
import shutil
from collections import Counter
from pathlib import Path

import pytest

from gneva_data.cache.check import check_cache
from gneva_data.cache.info import cache_info
from gneva_data.dataset import GnevaDataset
from gneva_data.errors import GnevaError
from tests.reliability.helpers import (
    assert_clean_failure,
    interaction_raw,
    prep_args,
    require_shared,
    run_cli,
)

#: Faults per cache file and shard format (half flips, a quarter truncations, ...).
FAULTS_PER_FILE = 24
#: Every n-th fault is also run through the CLI (``gneva check`` and ``gneva info``).
CLI_EVERY = 6

pytestmark = pytest.mark.realdata


@pytest.fixture(scope="module", params=["mcap", "parquet"])
def cache(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Path:
    require_shared()
    tmp = tmp_path_factory.mktemp(f"sweep-{request.param}")
    raw = interaction_raw(tmp)
    out = tmp / "cache"
    result = run_cli(*prep_args(raw, out, "--format", request.param))
    assert result.code == 0, result.output
    result = run_cli("split", "--cache", out, "--scenario", "roundabout")
    assert result.code == 0, result.output
    assert check_cache(out).ok
    return out


def cache_files(cache: Path) -> list[Path]:
    """Every file of the cache, by kind: index, shards, manifest, prep state."""
    files = sorted(p for p in cache.rglob("*") if p.is_file() and not p.name.startswith("."))
    kinds = {kind_of(p, cache) for p in files}
    assert kinds == {"index", "shard", "manifest", "options", "sidecar", "split"}, kinds
    return files


def kind_of(path: Path, cache: Path) -> str:
    rel = path.relative_to(cache).as_posix()
    if rel == "index.parquet":
        return "index"
    if rel == "manifest.json":
        return "manifest"
    if rel.startswith("shards/"):
        return "shard"
    if rel.startswith("splits/"):
        return "split"
    return "options" if path.name == "options.json" else "sidecar"


def mutate(data: bytes, rng: random.Random, k: int) -> tuple[str, bytes]:
    if k % 4 == 3:
        return "truncate", data[: rng.randrange(len(data))]
    b = bytearray(data)
    b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
    return "flip", bytes(b)


def changes_content(kind: str, old: bytes, new: bytes, path: Path) -> bool:
    """Whether the fault changes what the file says (bytes; JSON for the manifest; the rows
    of a split file, whose statistics and padding carry no content)."""
    if old == new:
        return False
    if kind == "manifest":
        try:
            return bool(json.loads(old) != json.loads(new))
        except ValueError:
            return True
    if kind == "split":
        import pyarrow.parquet as pq

        try:
            now = pq.read_table(path).to_pylist()
        except Exception:
            return True
        path.write_bytes(old)
        then = pq.read_table(path).to_pylist()
        path.write_bytes(new)
        return bool(now != then)
    return True


def read_everything(cache: Path) -> None:
    ds = GnevaDataset(cache)
    for i in range(len(ds)):
        ds[i]
    ds.close()


def test_every_content_changing_fault_fails_check_and_nothing_crashes(
    cache: Path, tmp_path: Path
) -> None:
    sweep(cache, tmp_path, FAULTS_PER_FILE, seed=10)


@pytest.mark.slow
def test_long_fault_sweep(cache: Path, tmp_path: Path) -> None:
    """The same, 200 faults per file (``pytest -m slow``)."""
    sweep(cache, tmp_path, 200, seed=11)


def sweep(cache: Path, tmp_path: Path, faults_per_file: int, seed: int) -> None:
    rng = random.Random(seed)
    figures: Counter[str] = Counter()
    missed: list[str] = []
    work = tmp_path / "work"
    for path in cache_files(cache):
        rel = path.relative_to(cache)
        kind = kind_of(path, cache)
        data = path.read_bytes()
        for k in range(faults_per_file):
            how, new = mutate(data, rng, k)
            shutil.rmtree(work, ignore_errors=True)
            shutil.copytree(cache, work)
            (work / rel).write_bytes(new)
            changed = changes_content(kind, data, new, work / rel)
            report = check_cache(work)  # must not raise
            figures[f"{kind}:{how}"] += 1
            if changed:
                figures["content_changed"] += 1
                if report.ok:
                    missed.append(f"{rel} {how} (fault {k})")
                else:
                    figures["detected"] += 1
            for reader in (cache_info, read_everything):
                try:
                    reader(work)
                except GnevaError:
                    figures[f"{reader.__name__}_refused"] += 1
            if k % CLI_EVERY == 0:
                result = run_cli("check", work)
                if changed:
                    assert_clean_failure(result, 1, work)
                result = run_cli("info", work)
                assert result.code in (0, 1) and "Traceback" not in result.output, result.output
                figures["cli_runs"] += 2
    print(f"\nfault sweep on {cache.name} ({cache.parent.name}): {dict(sorted(figures.items()))}")
    assert not missed, f"gneva check passed {len(missed)} damaged caches: {missed[:10]}"
    assert figures["detected"] == figures["content_changed"] > 0
