"""Snapshot of what ``gneva prep`` does, to show a refactoring changed no behaviour (issue 20).

Preps the real sample files of ``../shared/data`` (INTERACTION case files with and without
recordings, a recordings-only root with its validation list, Argoverse 1 with a broken file,
Argoverse 2, two ``--shard`` jobs and their ``--merge``) and records per cache: a SHA-256 of
every sample's payload, of every shard file and of the index, and the manifest (its timestamp
and the hash over it dropped); the exit status and message of ~30 bad invocations; the
``--help`` of every data command. Run it on the old code and on the new code **with the same
``--work`` folder** (paths are in the manifest), then compare::

    nice -n 15 env OMP_NUM_THREADS=1 python bench/prep_snapshot.py --work /tmp/snap
    cp /tmp/snap/snapshot.json /tmp/before.json      # old code, then switch the checkout
    nice -n 15 env OMP_NUM_THREADS=1 python bench/prep_snapshot.py --work /tmp/snap \\
        --compare /tmp/before.json

The comparison prints every difference and exits 1 when a cache differs.
"""

from __future__ import annotations

import argparse
import difflib
import hashlib
import json
import re
import shutil
import sys
from pathlib import Path
from typing import Any

from _common import SHARED

#: Case name -> ``gneva prep`` arguments (``{av1}`` / ``{rec}``: the raw roots built here).
PREPS: dict[str, list[str]] = {
    "interaction": ["--dataset", "interaction", "--raw", "{ix}"],
    "interaction_r0_parquet": ["--dataset", "interaction", "--raw", "{ix}", "--map-radius-m",
                               "0", "--format", "parquet", "--splits", "val"],
    "interaction_recordings_include": ["--dataset", "interaction", "--raw", "{ix}",
                                       "--recordings", "include", "--splits", "train",
                                       "--map-radius-m", "20"],
    "interaction_recordings_exclude": ["--dataset", "interaction", "--raw", "{ix}",
                                       "--recordings", "exclude", "--splits", "train"],
    "recordings_vallist": ["--dataset", "interaction", "--raw", "{rec}", "--map-radius-m", "5"],
    "recordings_novallist": ["--dataset", "interaction", "--raw", "{rec}", "--map-radius-m", "5",
                             "--no-val-list"],
    "recordings_explicit_list": ["--dataset", "interaction", "--raw", "{rec}", "--map-radius-m",
                                 "5", "--val-list", "{rec}/recorded_trackfiles/"
                                 "validation-set-list_INTERACTION-dataset_v1.txt"],
    "argoverse1": ["--dataset", "argoverse", "--raw", "{av1}", "--items-per-unit", "5"],
    "argoverse1_limit": ["--dataset", "argoverse1", "--raw", "{av1}", "--limit", "4",
                         "--map-radius-m", "30"],
    "argoverse2": ["--dataset", "av2", "--raw", "{av2}"],
}  # fmt: skip
_IX = ["--dataset", "interaction", "--raw", "{ix}"]
#: Bad invocation name -> ``gneva prep`` arguments (``--out`` is added unless given).
BAD: dict[str, list[str]] = {
    "radius_neg": [*_IX, "--map-radius-m", "-1"],
    "radius_nan": [*_IX, "--map-radius-m", "nan"],
    "radius_inf": [*_IX, "--map-radius-m", "inf"],
    "radius_text": [*_IX, "--map-radius-m", "abc"],
    "splits_unknown": [*_IX, "--splits", "train,dev"],
    "splits_empty": [*_IX, "--splits", ","],
    "splits_twice": [*_IX, "--splits", "train,train"],
    "workers0": [*_IX, "--workers", "0"],
    "limit0": [*_IX, "--limit", "0"],
    "ipu0": [*_IX, "--items-per-unit", "0"],
    "shard_range": [*_IX, "--shard", "3/2"],
    "shard_syntax": [*_IX, "--shard", "3-2"],
    "shard_n0": [*_IX, "--shard", "0/0"],
    "no_dataset": ["--raw", "{ix}"],
    "no_raw": ["--dataset", "interaction"],
    "raw_missing": ["--dataset", "interaction", "--raw", "{work}/nope"],
    "raw_file": ["--dataset", "interaction", "--raw", "{work}/afile"],
    "unknown_dataset": ["--dataset", "waymo", "--raw", "{ix}"],
    "vallist_av1": ["--dataset", "argoverse", "--raw", "{av1}", "--val-list", "{work}/afile"],
    "novallist_av1": ["--dataset", "argoverse", "--raw", "{av1}", "--no-val-list"],
    "vallist_both": [*_IX, "--val-list", "{work}/afile", "--no-val-list"],
    "recordings_av1": ["--dataset", "argoverse", "--raw", "{av1}", "--recordings", "include",
                       "--limit", "2"],
    "ray_shard": [*_IX, "--ray", "2", "--shard", "0/2"],
    "bad_format": [*_IX, "--format", "zip"],
    "av1_empty_raw": ["--dataset", "argoverse", "--raw", "{work}/nonempty"],
    "out_is_file": [*_IX, "--out", "{work}/afile"],
    "out_nonempty": [*_IX, "--out", "{work}/nonempty"],
    "merge_missing": ["--merge", "--out", "{work}/nomerge"],
    "merge_nonempty": ["--merge", "--out", "{work}/nonempty"],
    "merge_file": ["--merge", "--out", "{work}/afile"],
    "other_options": [*_IX, "--out", "{work}/c_interaction", "--map-radius-m", "10"],
}  # fmt: skip
COMMON = ["--workers", "1", "--no-progress"]
DATA_COMMANDS = ("prep", "split", "info", "check", "ls")


def _run(work: Path, args: list[str]) -> dict[str, Any]:
    from click.testing import CliRunner
    from gneva_cli.main import cli

    result = CliRunner().invoke(cli, args)
    text = result.output.replace(str(work), "WORK")
    text = re.sub(r"[0-9.]+ s, [0-9]+ samples/s", "T", text)  # durations
    lines = [ln for ln in text.splitlines() if not ln.startswith("gneva prep: ")]  # progress
    return {"code": result.exit_code, "out": "\n".join(lines)}


def _raw_roots(work: Path) -> dict[str, str]:
    """The raw roots of the cases: real folders and symlink trees of real files."""
    av1 = work / "av1raw"
    (av1 / "train" / "data").mkdir(parents=True)
    (av1 / "map_files").symlink_to(SHARED / "argoverse1" / "map_files")
    for src in sorted((SHARED / "argoverse1" / "forecasting_sample" / "data").glob("*.csv"))[:12]:
        (av1 / "train" / "data" / src.name).symlink_to(src)
    (av1 / "train" / "data" / "broken0.csv").write_text(
        "TIMESTAMP,TRACK_ID,OBJECT_TYPE,X\n1,a,AGENT,oops\n"
    )
    rec, corpus = work / "recraw", SHARED / "interaction_recordings"
    (rec / "recorded_trackfiles" / "DR_USA_Roundabout_EP").mkdir(parents=True)
    (rec / "maps").symlink_to(corpus / "maps")
    for f in (corpus / "recorded_trackfiles").glob("validation-set-list*"):
        (rec / "recorded_trackfiles" / f.name).symlink_to(f)
    for name in ("vehicle_tracks_000.csv", "vehicle_tracks_001.csv"):
        src = corpus / "recorded_trackfiles" / "DR_USA_Roundabout_EP" / name
        (rec / "recorded_trackfiles" / "DR_USA_Roundabout_EP" / name).symlink_to(src)
    (work / "nonempty").mkdir()
    (work / "nonempty" / "x.txt").write_text("x")
    (work / "afile").write_text("x")
    return {
        "ix": str(SHARED / "interaction"),
        "av2": str(SHARED / "argoverse2"),
        "av1": str(av1),
        "rec": str(rec),
        "work": str(work),
    }


def _cache_digest(cache: Path) -> dict[str, Any]:
    from gneva_data.cache.layout import CacheLayout, read_index
    from gneva_data.cache.shards import ShardReader

    layout = CacheLayout(cache)
    per_sample: dict[str, str] = {}
    for shard in sorted(layout.shards_dir.iterdir()):
        with ShardReader(shard) as reader:
            for position in range(len(reader)):
                sid = reader.read(position).sample_id
                per_sample[sid] = hashlib.sha256(reader.read_payload(position)).hexdigest()
    manifest = json.loads(layout.manifest_path.read_text())
    for key in ("created_utc", "manifest_sha256"):  # the hash covers the timestamp
        manifest.pop(key, None)
    return {
        "samples": len(per_sample),
        "per_sample": per_sample,
        "shard_files": {
            p.name: hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(layout.shards_dir.iterdir())
        },
        "index_csv_sha256": hashlib.sha256(read_index(cache).write_csv().encode()).hexdigest(),
        "manifest": manifest,
    }


def snapshot(work: Path) -> dict[str, Any]:
    """Prep every case into ``work`` (emptied first) and record what came out."""
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    roots = _raw_roots(work)
    snap: dict[str, Any] = {"preps": {}, "errors": {}, "help": {}}
    for name, args in PREPS.items():
        cache = work / f"c_{name}"
        argv = [a.format(**roots) for a in args] + ["--out", str(cache), *COMMON]
        entry = {"cli": _run(work, ["prep", *argv])}
        if (cache / "index.parquet").is_file():
            entry.update(_cache_digest(cache))
        snap["preps"][name] = entry
        print(name, entry["cli"]["code"], entry.get("samples"), flush=True)
    sharded = work / "c_sharded"
    for i in range(2):
        argv = [a.format(**roots) for a in _IX] + ["--out", str(sharded), "--shard", f"{i}/2"]
        snap["preps"][f"shard{i}"] = {"cli": _run(work, ["prep", *argv, *COMMON])}
    merged = _run(work, ["prep", "--merge", "--out", str(sharded)])
    snap["preps"]["merged"] = {"cli": merged, **_cache_digest(sharded)}
    for name, args in BAD.items():
        argv = [a.format(**roots) for a in args]
        if "--out" not in argv:
            argv += ["--out", str(work / f"bad_{name}")]
        snap["errors"][name] = _run(work, ["prep", *COMMON, *argv])
    for command in DATA_COMMANDS:
        snap["help"][command] = _run(work, [command, "--help"])["out"]
    return snap


def compare(before: dict[str, Any], after: dict[str, Any]) -> int:
    """Print every difference; the number of caches (or prep outputs) that differ."""
    differ = 0
    for name in sorted(set(before["preps"]) | set(after["preps"])):
        a, b = before["preps"].get(name, {}), after["preps"].get(name, {})
        keys = [k for k in ("cli", *sorted(set(a) | set(b))) if a.get(k) != b.get(k)]
        for key in dict.fromkeys(keys):
            print(f"prep {name}: {key} differs")
        differ += bool(keys)
    n = sum(int(v.get("samples", 0)) for v in before["preps"].values())
    print(f"{len(before['preps'])} preps, {n} samples compared; {differ} differ")
    for name in sorted(before["errors"]):
        a, b = before["errors"][name], after["errors"].get(name, {})
        if a != b:
            last = [(e.get("out") or "").strip().splitlines()[-1:] for e in (a, b)]
            print(f"error {name}: exit {a['code']} -> {b.get('code')}: {last[0]} -> {last[1]}")
    for command in DATA_COMMANDS:
        a, b = before["help"][command], after["help"].get(command, "")
        if a != b:
            print(f"gneva {command} --help differs:")
            diff = difflib.unified_diff(a.splitlines(), b.splitlines(), lineterm="", n=0)
            print("\n".join(diff))
    return differ


def main() -> None:
    """Command line: ``--work DIR`` [``--compare BEFORE.json``]."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", type=Path, required=True, help="Folder for the caches.")
    parser.add_argument("--compare", type=Path, help="snapshot.json of the other code.")
    args = parser.parse_args()
    snap = snapshot(args.work)
    (args.work / "snapshot.json").write_text(json.dumps(snap, indent=1, sort_keys=True))
    print(f"wrote {args.work / 'snapshot.json'}")
    if args.compare is not None:
        sys.exit(1 if compare(json.loads(args.compare.read_text()), snap) else 0)


if __name__ == "__main__":
    main()
