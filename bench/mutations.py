"""Break the code on purpose and check that the tests notice (issue 18, "tests that cannot catch
what they test").

Each :class:`Mutation` is a text substitution in one source file. The script copies the
package sources and tests to a temporary folder (beside a link to ``../shared/data``, which
the tests read), applies one mutation there, runs the named tests against the copy (the
copy's packages come first on ``PYTHONPATH``) and prints whether they failed — "caught" — or
passed — "MISSED". A mutation whose text is no longer in the source is reported as
"stale" (the code changed; update the mutation). Exit status 0 only when every mutation is
caught.

Usage::

    OMP_NUM_THREADS=1 nice -n 15 python bench/mutations.py [NAME ...]
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
COPIED = ("gneva_data", "gneva_model", "cli", "tests", "pyproject.toml")


@dataclass(frozen=True)
class Mutation:
    """One deliberate bug.

    Attributes:
        name: Short name.
        file: Source file, relative to the repository root.
        old: Text to replace (must occur in ``file``).
        new: Its replacement.
        tests: pytest arguments (files, ``-k`` filters) that must fail under the mutation.
    """

    name: str
    file: str
    old: str
    new: str
    tests: tuple[str, ...]


MUTATIONS: tuple[Mutation, ...] = (
    Mutation(
        "mr_interaction_thresholds_from_step_0",
        "gneva_model/metrics.py",
        "    yaw = _np(gt_heading)[rows, last]\n"
        "    speed = np.linalg.norm(_np(gt_vel)[rows, last], axis=-1)",
        "    yaw = _np(gt_heading)[rows, 0]\n"
        "    speed = np.linalg.norm(_np(gt_vel)[rows, 0], axis=-1)",
        (
            "tests/gneva_model/test_metrics.py",
            "tests/gneva_model/test_metrics_av2.py",
            "tests/gneva_model/test_evaluate.py",
        ),
    ),
    Mutation(
        "evaluate_ignores_nms_radius_and_iou",
        "gneva_model/evaluation/evaluate.py",
        "            model_or_none,\n            s.sampling,\n",
        "            model_or_none,\n            GoalSampling(k=s.k),\n",
        (
            "tests/gneva_model/test_evaluate.py",
            "tests/gneva_model/test_predict.py",
        ),
    ),
    Mutation(
        "nw_kl_psi2_replaced_by_psi1",
        "gneva_model/nn/distributions.py",
        "+ 0.5 * (nu - nu0) * multivariate_digamma(0.5 * nu, D)",
        "+ 0.5 * (nu - nu0) * multivariate_digamma(0.5 * nu, 1)",
        ("tests/gneva_model/test_distributions.py", "-k", "kl"),
    ),
    Mutation(
        "past_deadline_always_false",
        "gneva_model/training/train.py",
        "return self.deadline is not None and time.monotonic() >= self.deadline",
        "return False",
        ("tests/gneva_model/test_train.py", "-k", "budget or deadline or max_minutes"),
    ),
    Mutation(
        # the old test derived its expected set with the code's own isinstance rule, so an
        # embedding built as an nn.Linear (decayed by that rule, against docs/design.md)
        # passed it; the by-name sets do not
        "embedding_built_as_linear_is_decayed",
        "gneva_model/nn/model.py",
        "self.agent_type_embedding = nn.Embedding(cfg.num_agent_types, e)",
        "self.agent_type_embedding = nn.Linear(e, cfg.num_agent_types, bias=False)",
        ("tests/gneva_model/test_train.py", "-k", "weight_decay"),
    ),
    Mutation(
        "nan_mode_counts_as_a_hit",
        "gneva_model/metrics.py",
        "    mv = mv & finite\n",
        "",
        ("tests/gneva_model/test_metrics.py", "tests/gneva_model/test_evaluate.py"),
    ),
    Mutation(
        "evaluate_does_not_refuse_nonfinite",
        "gneva_model/evaluation/evaluate.py",
        "    if not s.allow_nonfinite:\n        scores.check_finite()",
        "    if False:\n        scores.check_finite()",
        ("tests/gneva_model/test_evaluate.py",),
    ),
)


def _copy_tree(dest: Path) -> Path:
    """The sources and tests in ``dest/repo`` (plus ``gneva_cli`` = ``cli``), data linked."""
    repo = dest / "repo"
    repo.mkdir()
    ignore = shutil.ignore_patterns("__pycache__", ".pytest_cache", ".hypothesis", "*.pyc")
    for name in COPIED:
        src = ROOT / name
        if src.is_dir():
            shutil.copytree(src, repo / name, ignore=ignore)
        else:
            shutil.copy2(src, repo / name)
    (repo / "gneva_cli").symlink_to("cli")
    shared = ROOT.parent / "shared"
    if shared.exists():
        (dest / "shared").symlink_to(shared)
    return repo


def run_one(m: Mutation, timeout_s: float) -> tuple[str, float, str]:
    """(verdict, seconds, last line of pytest's output) of one mutation."""
    with tempfile.TemporaryDirectory(prefix="gneva-mutation-") as tmp:
        repo = _copy_tree(Path(tmp))
        path = repo / m.file
        text = path.read_text()
        if text.count(m.old) != 1:
            return "stale", 0.0, f"{m.file}: the text to mutate occurs {text.count(m.old)} times"
        path.write_text(text.replace(m.old, m.new))
        env = {**os.environ, "PYTHONPATH": str(repo), "PYTHONDONTWRITEBYTECODE": "1"}
        env.setdefault("OMP_NUM_THREADS", "1")
        check = subprocess.run(
            [sys.executable, "-c", "import gneva_model, gneva_cli; print(gneva_model.__file__)"],
            cwd=repo,
            env=env,
            capture_output=True,
            text=True,
        )
        if not check.stdout.strip().startswith(str(repo)):
            return "error", 0.0, f"the copy is not imported: {check.stdout or check.stderr}"
        t0 = time.monotonic()
        try:
            res = subprocess.run(
                [sys.executable, "-m", "pytest", "-q", "-x", "-n", "0", "-p", "no:cacheprovider",
                 *m.tests],
                cwd=repo,
                env=env,
                capture_output=True,
                text=True,
                timeout=timeout_s,
            )  # fmt: skip
        except subprocess.TimeoutExpired:
            return "timeout", time.monotonic() - t0, ""
        lines = [ln for ln in res.stdout.splitlines() if ln.strip()]
        last = lines[-1] if lines else res.stderr.strip()[-200:]
        if res.returncode == 1:
            failed = [ln for ln in lines if ln.startswith("FAILED")]
            return "caught", time.monotonic() - t0, (failed[0] if failed else last)
        if res.returncode == 0:
            return "MISSED", time.monotonic() - t0, last
        return f"error (pytest exit {res.returncode})", time.monotonic() - t0, last


def main(argv: list[str] | None = None) -> int:
    """Run the mutations (all, or the named ones) and print one line each."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*", help="Mutations to run (default: all).")
    parser.add_argument("--timeout-s", type=float, default=1800.0)
    args = parser.parse_args(argv)
    chosen = [m for m in MUTATIONS if not args.names or m.name in args.names]
    unknown = set(args.names) - {m.name for m in MUTATIONS}
    if unknown:
        parser.error(f"unknown mutation(s) {sorted(unknown)}")
    ok = True
    for m in chosen:
        verdict, secs, detail = run_one(m, args.timeout_s)
        ok &= verdict == "caught"
        print(f"{m.name:40s} {verdict:8s} {secs:6.0f} s  {detail}", flush=True)
    print("all caught" if ok else "NOT all caught")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
