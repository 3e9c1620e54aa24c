"""Guards of ``gneva prep``: its options, its output folder, and one writer at a time.

* :func:`validate_prep_options`: option values every dataset shares (map radius finite and
  >= 0, known split names, ``items_per_unit`` >= 1, ``workers`` >= 1, ``limit`` >= 1,
  ``shard`` ``(I, N)`` with ``0 <= I < N``); :func:`check_raw_folder`: ``--raw`` is a folder.
* :func:`check_out_folder`: ``--out`` must be a folder (or not exist yet); a non-empty folder
  that is not a gneva cache is refused, so prep never mixes its files with the user's.
* :func:`prep_lock`: an advisory lock (``fcntl.flock``) in ``CACHE/prep_units/``, so two
  preps into the same folder never delete each other's temporary shards. A whole prep (and
  ``--merge``) holds ``.lock-all`` exclusively; a ``--shard I/N`` job holds it shared plus
  ``.lock-shard-I-of-N`` exclusively, so the N jobs of one array run side by side but the same
  job twice, or a prep next to a shard job, is refused with the holder's pid. Locks vanish
  with their process (a ``kill -9`` leaves nothing to clean up). ``flock`` is local to one
  machine on some network file systems: there, run only the distinct ``--shard`` jobs at once.
"""

from __future__ import annotations

import contextlib
import errno
import math
import os
import socket
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Protocol

from gneva_data.errors import ConfigError, OptionUsageError, some_of

#: Split names every adapter knows.
SPLIT_NAMES = ("train", "val", "test")
#: Entries gneva writes into a cache folder (anything else makes a folder "not a cache").
CACHE_ENTRIES = frozenset({"index.parquet", "manifest.json", "shards", "prep_units", "splits"})
LOCK_DIRNAME = "prep_units"


class LockedError(ConfigError):
    """Another gneva prep holds the cache folder's lock."""


class PrepValues(Protocol):
    """The option values :func:`validate_prep_options` checks (a ``PrepOptions`` has them)."""

    @property
    def splits(self) -> Sequence[str]: ...  # noqa: D102
    @property
    def map_radius_m(self) -> float: ...  # noqa: D102
    @property
    def items_per_unit(self) -> int | None: ...  # noqa: D102
    @property
    def workers(self) -> int | None: ...  # noqa: D102
    @property
    def limit(self) -> int | None: ...  # noqa: D102
    @property
    def shard(self) -> tuple[int, int] | None: ...  # noqa: D102


def validate_prep_options(options: PrepValues) -> None:
    """Refuse option values that no dataset accepts (one message naming the option).

    Raises:
        ConfigError: the first bad value.
        OptionUsageError: ``shard`` ``(I, N)`` without ``0 <= I < N``.
    """
    map_radius_m, splits, shard = options.map_radius_m, options.splits, options.shard
    items_per_unit, workers, limit = options.items_per_unit, options.workers, options.limit
    try:
        radius = float(map_radius_m)
    except (TypeError, ValueError):
        raise ConfigError(f"--map-radius-m: expected a number, found {map_radius_m!r}") from None
    if not math.isfinite(radius) or radius < 0:
        raise ConfigError(f"--map-radius-m: must be a finite number >= 0 m, found {map_radius_m}")
    names = list(splits)
    if not names:
        raise ConfigError(f"--splits: no split given (expected some of {', '.join(SPLIT_NAMES)})")
    unknown = [s for s in names if s not in SPLIT_NAMES]
    if unknown:
        raise ConfigError(
            f"--splits: unknown split(s) {', '.join(map(repr, unknown))} "
            f"(expected some of {', '.join(SPLIT_NAMES)})"
        )
    if len(set(names)) != len(names):
        raise ConfigError(f"--splits: a split is named twice ({','.join(names)})")
    for option, value in (("--items-per-unit", items_per_unit), ("--workers", workers)):
        if value is not None and int(value) < 1:
            raise ConfigError(f"{option}: must be >= 1, found {value}")
    if limit is not None and int(limit) < 1:
        raise ConfigError(f"--limit: must be >= 1, found {limit}")
    if shard is not None and (shard[1] < 1 or not 0 <= shard[0] < shard[1]):
        raise OptionUsageError(f"--shard: expected 0 <= I < N, found {shard[0]}/{shard[1]}")


def check_raw_folder(raw: Path) -> None:
    """``raw`` must be an existing folder (the raw dataset root).

    Raises:
        ConfigError: naming ``--raw`` and what is wrong.
    """
    raw = Path(raw)
    if not raw.exists():
        raise ConfigError(f"--raw {raw}: folder not found")
    if not raw.is_dir():
        raise ConfigError(f"--raw {raw}: is a file, not the raw dataset folder")


#: Keys every gneva manifest has (another tool's ``manifest.json`` is not a cache's).
_MANIFEST_KEYS = frozenset({"format_version", "dataset", "options", "inputs", "shards", "counts"})


def _is_gneva_manifest(path: Path) -> bool:
    import json

    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return isinstance(data, dict) and _MANIFEST_KEYS <= set(data)


def is_gneva_cache(folder: Path) -> bool:
    """True when ``folder`` holds a cache (a gneva ``manifest.json``) or the prep state of one.

    A ``manifest.json`` of another tool (a web app's, a package's) does not make a cache.
    """
    folder = Path(folder)
    return (
        _is_gneva_manifest(folder / "manifest.json")
        or (folder / "prep_units" / "options.json").is_file()
    )


def _foreign_entries(out: Path) -> list[str]:
    """What in a folder that is not a cache gneva did not write (relative names).

    The names gneva uses count only as what gneva writes there: the folders ``shards``,
    ``splits`` and ``prep_units`` holding only shard / split / prep-state names (an
    interrupted first prep leaves ``prep_units/.lock-all``), never a ``manifest.json`` (a
    gneva one makes a cache) or a folder where a file belongs.
    """
    from gneva_data._io import is_tmp_path

    inside = {
        "shards": lambda p: p.is_file() and (p.suffix in (".mcap", ".parquet") or is_tmp_path(p)),
        "splits": lambda p: p.is_file() and (p.suffix == ".parquet" or is_tmp_path(p)),
        "prep_units": lambda p: (
            p.is_file() and (p.suffix == ".json" or p.name.startswith(".lock-") or is_tmp_path(p))
        ),
    }
    foreign: list[str] = []
    for p in sorted(out.iterdir()):
        if p.name not in CACHE_ENTRIES or p.name == "manifest.json":
            foreign.append(p.name)
        elif p.name in inside:
            if not p.is_dir():
                foreign.append(p.name)
            else:
                foreign += [
                    f"{p.name}/{q.name}" for q in sorted(p.iterdir()) if not inside[p.name](q)
                ]
        elif not p.is_file():  # index.parquet that is a folder
            foreign.append(p.name)
    return foreign


def check_out_folder(out: Path) -> None:
    """``out`` must not be a file, and a non-empty folder must be a gneva cache.

    Raises:
        ConfigError: naming ``--out`` and what is in the way.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out}: is a file, not a folder (give a folder for the cache)")
    for parent in out.parents:
        if parent.exists():
            if not parent.is_dir():
                raise ConfigError(f"--out {out}: {parent} is a file, not a folder")
            break
    if not out.is_dir() or is_gneva_cache(out):
        return
    foreign = _foreign_entries(out)
    if foreign:
        raise ConfigError(
            f"--out {out}: folder is not empty and is not a gneva cache ({some_of(foreign)}); "
            "prep would mix its files with yours: give an empty or new folder"
        )


#: Locks this process holds: path -> (file descriptor, exclusive).
_HELD: dict[Path, tuple[int, bool]] = {}


@contextlib.contextmanager
def _lock_file(path: Path, exclusive: bool) -> Iterator[None]:
    import fcntl

    path = path.resolve()
    held = _HELD.get(path)
    if held is not None and (held[1] or not exclusive):
        yield  # this process already holds it (prep's own merge)
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, (fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH) | fcntl.LOCK_NB)
        except OSError as e:
            if e.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise
            holder = os.pread(fd, 200, 0).decode("utf-8", "replace").strip() or "unknown"
            raise LockedError(
                f"--out {path.parent.parent}: another gneva prep is writing into this folder "
                f"({path.name} is locked; last taken by {holder}); wait for it to finish, or "
                "use another --out"
            ) from None
        stamp = f"pid {os.getpid()} on {socket.gethostname()} since {time.ctime()}"
        if exclusive or not os.fstat(fd).st_size:
            os.ftruncate(fd, 0)
            os.pwrite(fd, stamp.encode(), 0)
        _HELD[path] = (fd, exclusive)
        try:
            yield
        finally:
            del _HELD[path]
    finally:
        os.close(fd)  # releases the lock


@contextlib.contextmanager
def prep_lock(out: Path, shard: tuple[int, int] | None = None) -> Iterator[None]:
    """Hold the cache folder's prep lock for a whole prep or for one ``--shard I/N`` job.

    A whole prep (``shard`` None or N == 1, or a merge) takes the folder's lock exclusively;
    a shard job takes it shared plus its own shard lock exclusively.

    Args:
        out: The cache folder (the lock files live in its ``LOCK_DIRNAME`` subfolder).
        shard: ``(I, N)`` of a ``--shard I/N`` job, or None for a whole prep.

    Raises:
        LockedError: another process holds a conflicting lock.
    """
    folder = Path(out) / LOCK_DIRNAME
    if shard is None or shard[1] == 1:
        with _lock_file(folder / ".lock-all", True):
            yield
        return
    i, n = shard
    with (
        _lock_file(folder / ".lock-all", False),
        _lock_file(folder / f".lock-shard-{i}-of-{n}", True),
    ):
        yield
