"""Snapshot of what the CLI does, to show a refactoring changed no behaviour (issue 20).

Makes a small INTERACTION cache from ``../shared/data`` (once), trains tiny runs of every head
(and one with the GNeVA density options), evaluates them (``gneva eval --out``), exports one
Foxglove file and one viz image, and records: the eval JSON (timestamps and paths dropped), a
SHA-256 of every checkpoint tensor, the viz/export bytes and the ``--help`` text of every
command. Run it on the old code and on the new code, then compare the two files::

    nice -n 15 env OMP_NUM_THREADS=1 python bench/behaviour_snapshot.py --work /tmp/arch/before
    nice -n 15 env OMP_NUM_THREADS=1 python bench/behaviour_snapshot.py --work /tmp/arch/after \
        --compare /tmp/arch/before/snapshot.json
"""

from __future__ import annotations

import argparse
import hashlib
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

from _common import SHARED

#: The runs trained: name -> extra ``gneva train`` options.
RUNS: dict[str, list[str]] = {
    "gneva": [],
    "regression": ["--head", "regression"],
    "gneva_opts": ["--kl-weight", "0.5", "--assignment", "nearest", "--num-components", "4"],
}
TRAIN = ["--spatial-steps", "20", "--trajectory-steps", "10", "--hidden-size", "16"]
TRAIN += ["--seed", "0", "--batch-size", "16", "-q"]
#: The evaluated split: a fifth of the val rows (``gneva split --hash-range 0:0.2``).
EVAL_SPLIT = "val20"
#: Keys whose values are timestamps, paths or durations (differ between two identical runs).
VOLATILE = ("time", "date", "path", "seconds", "_s", "run", "cache", "created", "version")


def _gneva(*args: str) -> str:
    cmd = [sys.executable, "-m", "gneva_cli.main", *args]
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{done.stdout}\n{done.stderr}")
    return done.stdout


def _scrub(value: Any) -> Any:
    if isinstance(value, dict):
        return {
            k: _scrub(v)
            for k, v in value.items()
            if not any(w in k.lower() for w in VOLATILE) or isinstance(v, dict | list)
        }
    if isinstance(value, list):
        return [_scrub(v) for v in value]
    return value


def _tensor_hashes(run: Path) -> dict[str, str]:
    import torch

    out: dict[str, str] = {}
    for ckpt in sorted(run.rglob("*.pt")):
        state = torch.load(ckpt, map_location="cpu", weights_only=False)

        def walk(prefix: str, obj: Any, ckpt: Path = ckpt) -> None:
            if isinstance(obj, torch.Tensor):
                t = obj.detach().contiguous().cpu()
                digest = hashlib.sha256(t.numpy().tobytes() if t.dtype != torch.bfloat16 else b"")
                out[f"{ckpt.relative_to(run)}:{prefix}"] = (
                    f"{t.dtype}{tuple(t.shape)}:{digest.hexdigest()}"
                )
            elif isinstance(obj, dict):
                for k, v in obj.items():
                    walk(f"{prefix}/{k}", v)
            elif isinstance(obj, list | tuple):
                for i, v in enumerate(obj):
                    walk(f"{prefix}/{i}", v)

        walk("", state)
    return out


def _helps() -> dict[str, str]:
    import click
    from click.testing import CliRunner
    from gneva_cli.main import cli

    texts: dict[str, str] = {}

    def walk(path: list[str], cmd: click.Command) -> None:
        res = CliRunner().invoke(cli, [*path, "--help"], terminal_width=100)
        texts[" ".join(path) or "gneva"] = res.output
        if isinstance(cmd, click.Group):
            for name, sub in sorted(cmd.commands.items()):
                walk([*path, name], sub)

    walk([], cli)
    return texts


def snapshot(work: Path) -> dict[str, Any]:
    """Run everything under ``work`` and return the snapshot."""
    cache = work.parent / "cache"
    if not (cache / "index.parquet").exists() and not (cache / "manifest.json").exists():
        _gneva(
            "prep",
            "--dataset",
            "interaction",
            "--raw",
            str(SHARED / "interaction"),
            "--out",
            str(cache),
            "--splits",
            "train,val",
            "--workers",
            "1",
            "-q",
        )
    if not (cache / "splits" / f"{EVAL_SPLIT}.parquet").exists():
        _gneva(
            "split",
            "--cache",
            str(cache),
            "--from-split",
            "val",
            "--hash-range",
            "0:0.2",
            "--name",
            EVAL_SPLIT,
        )
    snap: dict[str, Any] = {"help": _helps(), "eval": {}, "tensors": {}, "files": {}}
    for name, extra in RUNS.items():
        run = work / "runs" / name
        if not (run / "config.json").exists():
            _gneva("train", "--cache", str(cache), "--out", str(run), *TRAIN, *extra)
        out = work / f"eval_{name}.json"
        _gneva(
            "eval",
            "--run",
            str(run),
            "--cache",
            str(cache),
            "--split",
            EVAL_SPLIT,
            "-q",
            "--out",
            str(out),
            "--submission",
            str(work / f"sub_{name}"),
        )
        snap["eval"][name] = _scrub(json.loads(out.read_text()))
        snap["tensors"][name] = _tensor_hashes(run)
        for sub in sorted((work / f"sub_{name}").glob("*.csv")):
            snap["files"][f"sub_{name}/{sub.name}"] = hashlib.sha256(sub.read_bytes()).hexdigest()
        cfg = json.loads((run / "config.json").read_text())
        snap["files"][f"{name}/config.json"] = _scrub(cfg)
    ids = _gneva("ls", str(cache), "--split", EVAL_SPLIT).split()
    run = work / "runs" / "gneva"
    mcap = work / "export.mcap"
    _gneva(
        "export",
        "foxglove",
        "--cache",
        str(cache),
        "--split",
        EVAL_SPLIT,
        "--run",
        str(run),
        "--out",
        str(mcap),
        "--limit",
        "3",
    )
    snap["files"]["export.mcap"] = hashlib.sha256(mcap.read_bytes()).hexdigest()
    png = work / "viz.png"
    _gneva("viz", "--run", str(run), "--cache", str(cache), "--sample", ids[0], "--out", str(png))
    snap["files"]["viz.png.size"] = png.stat().st_size
    return snap


def _diff(a: Any, b: Any, where: str, out: list[str]) -> None:
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            if k not in a or k not in b:
                out.append(f"{where}/{k}: only in {'after' if k not in a else 'before'}")
            else:
                _diff(a[k], b[k], f"{where}/{k}", out)
    elif a != b:
        out.append(f"{where}: {str(a)[:200]!r} != {str(b)[:200]!r}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--work", type=Path, required=True)
    parser.add_argument("--compare", type=Path, default=None, help="snapshot.json to compare to")
    args = parser.parse_args()
    args.work.mkdir(parents=True, exist_ok=True)
    snap = snapshot(args.work)
    (args.work / "snapshot.json").write_text(json.dumps(snap, indent=1, sort_keys=True))
    print(f"snapshot: {args.work / 'snapshot.json'}")
    if args.compare is not None:
        diffs: list[str] = []
        _diff(json.loads(args.compare.read_text()), json.loads(json.dumps(snap)), "", diffs)
        print("\n".join(diffs) if diffs else "IDENTICAL")
        raise SystemExit(1 if diffs else 0)


if __name__ == "__main__":
    main()
