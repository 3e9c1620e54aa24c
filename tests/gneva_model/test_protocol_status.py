"""The status lines of ``gneva protocol``'s running trainings (their logs' last lines)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from gneva_model.experiments.protocols import RunRecord, _last_line, _run_trainings


@pytest.mark.parametrize(
    ("content", "last"),
    [
        pytest.param(b"", "", id="empty"),
        pytest.param(b"a\nb\n\n", "b", id="trailing-blank"),
        pytest.param(b"bar 1\rbar 2\r", "bar 2", id="carriage-returns"),
        pytest.param(b"x" * 5000 + b"\nend", "end", id="long"),
    ],
)
def test_last_line(tmp_path: Path, content: bytes, last: str) -> None:
    path = tmp_path / "run.log"
    path.write_bytes(content)
    assert _last_line(path) == last
    assert _last_line(tmp_path / "missing.log") == ""


def test_running_trainings_get_status_lines(tmp_path: Path) -> None:
    rec = RunRecord(
        name="r1", train_set="t", head="gneva", run_dir=str(tmp_path / "r1"), command="c", seed=0
    )
    script = "import time; print('step: spatial, step 1/9', flush=True); time.sleep(3)"
    lines: list[str] = []
    _run_trainings([(rec, [sys.executable, "-c", script])], 1, lines.append, 0.0)
    status = [line for line in lines if "step: spatial, step 1/9" in line]
    assert status and status[0].startswith("train r1: ")
    assert lines[-1].startswith("train r1: exit 0 after ")
