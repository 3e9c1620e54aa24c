"""``gneva prep`` on a distributed engine: every shard of the work units a Ray task, then merge.

The shard jobs are the ``--shard I/N`` jobs of docs/scaling_out.md: each runs
:func:`gneva_data.cache.prep.prep` with ``shard=(I, N)`` into the same cache folder (which
every worker must see), and a final :func:`~gneva_data.cache.prep.merge` writes the index and
the manifest. The cache is the one a single-process prep of the same input writes (the same
index, shards and sample bytes; tests/gneva_data/cache/test_distributed.py checks it).

Ray is an optional dependency (``pip install 'gneva[ray]'``); it is imported only here, when
called.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from gneva_data.cache.guard import check_out_folder
from gneva_data.cache.prep import PrepOptions, PrepReport, merge, prep
from gneva_data.errors import ConfigError, OptionUsageError


@dataclass(frozen=True)
class ShardResult:
    """What one shard task did.

    Attributes:
        shard: ``(I, N)``.
        units_run: Work units it ran (the others were complete already).
        samples_written: Samples in its units.
        seconds: Its wall time.
    """

    shard: tuple[int, int]
    units_run: int
    samples_written: int
    seconds: float


def run_shard(
    dataset: str, raw: str, out: str, options: PrepOptions, shard: tuple[int, int]
) -> ShardResult:
    """One shard job (what a Ray task, a Dask task or a Slurm array task runs)."""
    report = prep(
        dataset,
        Path(raw),
        Path(out),
        replace(options, shard=shard, progress=False, merge_after=False),
    )
    return ShardResult(shard, report.units_run, report.samples_written, report.seconds)


def _ray() -> Any:
    try:
        import ray
    except ImportError:
        raise ConfigError(
            "prep on Ray needs the ray package: pip install 'gneva[ray]' (or pip install ray)"
        ) from None
    return ray


def prep_on_ray(
    dataset: str,
    raw: Path,
    out: Path,
    *,
    shards: int,
    options: PrepOptions | None = None,
    cpus_per_task: float = 1.0,
    **overrides: Any,
) -> tuple[PrepReport, list[ShardResult]]:
    """Prepare a cache with one Ray task per shard of the work units, then merge.

    Uses the Ray cluster the process is connected to (``ray.init(...)`` before the call);
    when none is, ``ray.init()`` connects to ``RAY_ADDRESS`` or starts a local one.

    Args:
        dataset: As for :func:`~gneva_data.cache.prep.prep`.
        raw: Raw root; the same path must be readable by every Ray worker.
        out: Cache folder; the same path must be writable by every Ray worker (a shared file
            system with atomic rename).
        shards: Number of tasks N (task I runs the units with ``index % N == I``).
        options: :class:`~gneva_data.cache.prep.PrepOptions` (``workers`` is per task,
            default 1; ``shard``, ``progress`` and ``merge_after`` are set per task).
        cpus_per_task: Ray's ``num_cpus`` of each task (set it to ``workers``).
        **overrides: :class:`PrepOptions` fields, as for ``prep``.

    Returns:
        The merge's report (counts of the whole cache) and every task's :class:`ShardResult`.

    Raises:
        ConfigError: Ray is not installed, ``shards < 1``, or a bad option (checked here, before
            any task starts, as :func:`~gneva_data.cache.prep.prep` checks them).
        OptionUsageError: ``options.shard`` is set (every task gets its own), or options that
            do not go together.
        CacheError: The merge found a unit missing (a task failed: re-run, it resumes).
    """
    if shards < 1:
        raise ConfigError(f"shards must be >= 1, found {shards}")
    check_out_folder(Path(out))
    opts = replace(options or PrepOptions(workers=1), **overrides)
    if opts.shard is not None:
        raise OptionUsageError("--ray runs every shard itself: drop --shard")
    opts = opts.checked(dataset, Path(raw))
    ray = _ray()
    if opts.workers is None:
        opts = replace(opts, workers=1)
    if not ray.is_initialized():
        ray.init()
    task = ray.remote(num_cpus=cpus_per_task)(run_shard)
    raw_s, out_s = str(Path(raw).resolve()), str(Path(out).resolve())
    Path(out_s).mkdir(parents=True, exist_ok=True)
    refs = [task.remote(dataset, raw_s, out_s, opts, (i, shards)) for i in range(shards)]
    results: list[ShardResult] = ray.get(refs)
    return merge(Path(out_s)), sorted(results, key=lambda r: r.shard)
