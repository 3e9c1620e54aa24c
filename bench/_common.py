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


def print_table(
    rows: Iterable[Mapping[str, Any]],
    columns: Sequence[str],
    formats: Mapping[str, str] | None = None,
) -> None:
    """Prints ``rows`` as ``" | "``-separated lines under a header of the column keys.

    Args:
        rows: one mapping per line.
        columns: the keys to show; a row without the key shows ``-``.
        formats: format per key (e.g. ``{"wall_s": "{:.1f}"}``); otherwise floats are shown
            rounded to whole numbers and everything else as it is.
    """
    formats = formats or {}
    print(" | ".join(columns))
    for r in rows:
        cells = []
        for c in columns:
            if c not in r:
                cells.append("-")
                continue
            default = "{:.0f}" if isinstance(r[c], float) else "{}"
            cells.append(formats.get(c, default).format(r[c]))
        print(" | ".join(cells))


def print_runs(
    results: Mapping[str, Any],
    columns: Sequence[str],
    json_path: Path | None,
    *,
    targets_label: str = "targets",
    formats: Mapping[str, str] | None = None,
) -> None:
    """The end of a prep bench: ``results["runs"]`` as a table, the targets, the JSON file.

    Args:
        results: ``{"targets": ..., "runs": [row, ...], ...}``.
        columns: the table's columns (:func:`print_table`).
        json_path: where to write ``results`` (``--json``; nothing when None).
        targets_label: the label of the targets line.
        formats: :func:`print_table` formats.
    """
    print_table(results["runs"], columns, formats)
    print(f"{targets_label}:", json.dumps(results["targets"]))
    write_json(json_path, results)


def print_rows(header: Sequence[str], rows: Iterable[Any], line: Callable[[Any], str]) -> None:
    """Prints the ``header`` lines, then ``line(row)`` for every row."""
    for text in header:
        print(text)
    for r in rows:
        print(line(r))


def timed_child_prep(args: argparse.Namespace, **options: Any) -> tuple[Any, float]:
    """The child mode's one prep (:func:`add_child_prep_args`): its report and wall seconds.

    Args:
        args: the parsed options (``--dataset``, ``--raw``, ``--out``, ``--workers`` and the
            bench's ``--map-radius-m``).
        **options: further keywords of ``gneva_data.cache.prep.prep``.
    """
    from gneva_data.cache.prep import prep

    t0 = time.perf_counter()
    report = prep(
        args.dataset,
        Path(args.raw),
        Path(args.out),
        workers=args.workers,
        progress=False,
        map_radius_m=args.map_radius_m,
        **options,
    )
    return report, time.perf_counter() - t0


def add_child_prep_args(parser: argparse.ArgumentParser) -> None:
    """The hidden options of a prep bench's child mode (one prep in a fresh process)."""
    parser.add_argument("--child-prep", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--dataset", help=argparse.SUPPRESS)
    parser.add_argument("--raw", help=argparse.SUPPRESS)
    parser.add_argument("--out", help=argparse.SUPPRESS)
    parser.add_argument("--workers", type=int, default=1, help=argparse.SUPPRESS)


def write_json(path: Path | None, figures: Any) -> None:
    """Writes ``figures`` as indented JSON to ``path`` (``--json``; nothing when None)."""
    if path is not None:
        path.write_text(json.dumps(figures, indent=2))
