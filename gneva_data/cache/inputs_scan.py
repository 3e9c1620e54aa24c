"""What prep did not read, and inputs that are the same file: for the manifest.

* :func:`skipped_entries`: the entries of the split folders that the adapter does not read
  (``.CSV``, ``.csv.gz``, nested folders, a folder or a dangling link named ``*.csv``, ...),
  each with its reason. The manifest lists them under ``skipped``, so it accounts for every
  entry of every split folder.
* :func:`duplicate_inputs`: inputs with the same sha256 (the same file under two splits, or
  twice in one); a warning in the prep output and the manifest's ``warnings``.
"""

from __future__ import annotations

import os
from collections import defaultdict
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from gneva_data.cache.records import InputEntry, KeyReason, SourceEntry

#: Manifest keys.
SKIPPED_KEY = "skipped"
WARNINGS_KEY = "warnings"
#: File name in ``CACHE/prep_units/`` holding the skipped entries (written by prep, read by merge).
SKIPPED_FILE = "skipped.json"
#: Item kinds whose folders are split folders (one input per file).
FILE_KINDS = ("case_file", "forecasting_csv")
#: Folders beside the inputs that are not inputs (maps, the recordings tree, Argoverse data/).
AUX_NAMES = frozenset({"maps", "map_files", "recorded_trackfiles", "data"})
#: Split folders of each dataset's layout (relative to the raw root), by split.
SPLIT_FOLDERS: dict[str, dict[str, tuple[str, ...]]] = {
    "interaction": {"train": ("train",), "val": ("val",), "test": ("test",)},
    "argoverse1": {
        "train": ("train/data", "train"),
        "val": ("val/data", "val"),
        "test": ("test_obs/data", "test_obs", "test/data", "test"),
    },
}
COMPRESSED = (".gz", ".bz2", ".xz", ".zip", ".zst", ".7z", ".tar")


def _reason(path: Path) -> str:
    name = path.name
    low = name.lower()
    if path.is_symlink() and not path.exists():
        try:
            os.stat(path)
        except OSError as e:
            return f"a symbolic link that cannot be followed ({e.strerror})"
        return "a symbolic link that cannot be followed"
    if path.is_dir():
        if low.endswith(".csv"):
            return "a folder named like a CSV file"
        return "a nested folder: prep reads the files of the split folder itself, not subfolders"
    if name.startswith("."):
        return "a hidden file"
    if any(low.endswith(ext) for ext in COMPRESSED):
        return "a compressed file: prep reads plain .csv files; decompress it"
    if low.endswith(".csv"):
        return f"extension {path.suffix!r}: prep reads '*.csv' (lower case) only; rename it"
    return "not a .csv file"


def skipped_entries(
    raw: Path, dataset: str, splits: Sequence[str], items: Iterable[Any]
) -> list[KeyReason]:
    """Entries of the split folders of ``splits`` that are not among ``items``, with reasons.

    Args:
        raw: The raw root.
        dataset: Canonical dataset name (``interaction``, ``argoverse1``, ...).
        splits: The splits read.
        items: The adapter's input items (``key`` relative to ``raw``, ``path``, ``kind``).
    """
    raw = Path(raw)
    items = list(items)
    keys = {str(it.key) for it in items}
    folders: set[Path] = {
        Path(it.path).parent for it in items if getattr(it, "kind", None) in FILE_KINDS
    }
    layout = SPLIT_FOLDERS.get(dataset, {})
    for split in splits:
        for rel in layout.get(split, ()):
            folder = raw / rel
            if folder.is_dir():
                folders.add(folder)
                break
    if dataset == "interaction" and raw.is_dir():
        folders |= {p for p in raw.iterdir() if p.is_dir() and p.name.startswith("test")}
    out: dict[str, str] = {}
    for folder in sorted(folders):
        try:
            entries = sorted(folder.iterdir())
        except OSError as e:
            out[_key(folder, raw)] = f"folder cannot be listed ({e.strerror})"
            continue
        for p in entries:
            key = _key(p, raw)
            if key in keys or (p.name in AUX_NAMES and p.is_dir()):
                continue
            out[key] = _reason(p)
    return [KeyReason(k, r) for k, r in sorted(out.items())]


def _key(path: Path, raw: Path) -> str:
    try:
        return path.relative_to(raw).as_posix()
    except ValueError:
        return path.as_posix()


def duplicate_inputs(sources: Iterable[SourceEntry], inputs: Iterable[InputEntry]) -> list[str]:
    """Warnings for inputs whose content (sha256) is the same, naming the keys and splits."""
    split_of = {i.key: i.split for i in inputs}
    by_sha: dict[str, list[str]] = defaultdict(list)
    for s in sources:
        if s.sha256:
            by_sha[s.sha256].append(s.key)
    warnings = []
    for sha, keys in sorted(by_sha.items(), key=lambda kv: sorted(kv[1])):
        if len(keys) < 2:
            continue
        keys = sorted(keys)
        splits = sorted({split_of.get(k, "?") for k in keys})
        where = f"under splits {' and '.join(splits)}" if len(splits) > 1 else f"in {splits[0]}"
        warnings.append(
            f"the same input (sha256 {sha[:12]}…) appears {len(keys)} times {where}: "
            f"{', '.join(keys)}"
            + ("; its samples are in both splits (a leak)" if len(splits) > 1 else "")
        )
    return warnings
