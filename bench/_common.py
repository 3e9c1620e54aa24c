"""Helpers shared by the benchmark scripts in bench/ (not a test, not part of the library).

The scripts import it as ``_common`` (their own folder is first on ``sys.path`` when run as
``python bench/<script>.py``). It uses the standard library only and imports gneva lazily, so
that bench_train.py and bench_eval.py still run against an older checkout put first on
``PYTHONPATH`` (how the before / after figures in docs/results.md were taken).
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

#: The real sample data: ``../shared/data`` beside the checkout.
SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"


def timed_runs(fn: Callable[[], Any], repeats: int) -> tuple[list[float], Any]:
    """Wall-clock seconds of each of ``repeats`` calls of ``fn``, and the last call's result."""
    times: list[float] = []
    out: Any = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return times, out


def cache_parser(doc: str, *, split: str, cache_required: bool = True) -> argparse.ArgumentParser:
    """The argument parser of a bench on a cache: ``--cache``, ``--split``, ``--batch-size``.

    Args:
        doc: the script's docstring; its first paragraph is the description.
        split: the default of ``--split``.
        cache_required: ``--cache`` must be given (else it defaults to None).
    """
    parser = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    parser.add_argument("--cache", type=Path, required=cache_required, default=None)
    parser.add_argument("--split", default=split)
    parser.add_argument("--batch-size", type=int, default=64)
    return parser


def int_list(text: str) -> list[int]:
    """``"64,128"`` -> ``[64, 128]`` (e.g. ``--hidden``)."""
    return [int(x) for x in text.split(",")]


def code_checkout() -> str:
    """The checkout whose ``gneva_model`` is imported (this one, or one on PYTHONPATH)."""
    import gneva_model

    return str(Path(gneva_model.__file__).resolve().parent.parent)


def cache_bytes(out: Path) -> dict[str, float]:
    """Bytes per sample of a cache's shards and of the whole cache folder ``out``."""
    from gneva_data.cache.layout import read_manifest

    m = read_manifest(out)
    shard_bytes = sum(s.bytes for s in m.shards)
    total = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
    n = max(m.counts.samples, 1)
    return {"shard_bytes_per_sample": shard_bytes / n, "cache_bytes_per_sample": total / n}


def print_table(rows: Iterable[Mapping[str, Any]], cols: Sequence[tuple[str, str]]) -> None:
    """Prints ``rows`` as ``" | "``-separated lines under a header of the column keys.

    Args:
        rows: one mapping per line.
        cols: ``(key, format)`` per column, e.g. ``("samples_per_s", "{:.0f}")``; a row without
            the key shows ``-``.
    """
    print(" | ".join(c for c, _ in cols))
    for r in rows:
        print(" | ".join(f.format(r[c]) if c in r else "-" for c, f in cols))


def write_json(path: Path | None, figures: Any) -> None:
    """Writes ``figures`` as indented JSON to ``path`` (``--json``; nothing when None)."""
    if path is not None:
        path.write_text(json.dumps(figures, indent=2))
