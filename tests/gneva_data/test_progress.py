"""Tests of gneva_data.progress: bars only on a terminal, plain lines elsewhere, quiet."""

from __future__ import annotations

import io

import pytest

from gneva_data.progress import (
    Counter,
    ProgressMode,
    Reporter,
    as_reporter,
    auto_mode,
    format_duration,
)


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


@pytest.mark.parametrize(
    ("stream", "mode"),
    [
        pytest.param(_Tty(), ProgressMode.BARS, id="terminal"),
        pytest.param(io.StringIO(), ProgressMode.LINES, id="file"),
    ],
)
def test_auto_mode_follows_the_terminal(stream: io.StringIO, mode: ProgressMode) -> None:
    assert auto_mode(stream) is mode


def test_as_reporter() -> None:
    r = Reporter(ProgressMode.LINES, interval_s=3.0)
    assert as_reporter(r) is r
    assert as_reporter(False).quiet and as_reporter(None).quiet
    assert as_reporter(True).mode in (ProgressMode.BARS, ProgressMode.LINES)


def test_lines_one_per_update_at_interval_zero_and_a_last_line() -> None:
    out = io.StringIO()
    items = list(Reporter(ProgressMode.LINES, 0.0, out).iterate(range(5), 5, "eval", "batch"))
    assert items == [0, 1, 2, 3, 4]
    lines = out.getvalue().splitlines()
    # one line per update but the last (which the "done" line reports), then the done line
    assert len(lines) == 5
    assert "\r" not in out.getvalue()
    assert lines[0].startswith("eval: 1/5 batch (20 %)") and "ETA" in lines[0]
    assert lines[-1].startswith("eval: done, 5/5 batch (100 %)") and "ETA" not in lines[-1]


def test_lines_respect_the_interval() -> None:
    out = io.StringIO()
    c = Reporter(ProgressMode.LINES, 3600.0, out).counter(100, "gneva prep", "input")
    for _ in range(100):
        c.update(1, samples=7)
    c.close()
    c.close()  # closing twice writes nothing more
    lines = out.getvalue().splitlines()
    assert lines == [lines[0]] and lines[0].startswith("gneva prep: done, 100/100 input")
    assert lines[0].endswith("; samples 7")


def test_quiet_writes_nothing() -> None:
    out = io.StringIO()
    r = Reporter(ProgressMode.QUIET, 0.0, out)
    list(r.iterate(range(3), 3, "eval", "batch"))
    r.line("hello")
    assert out.getvalue() == ""


def test_bars_write_to_the_stream() -> None:
    out = _Tty()
    c: Counter = Reporter(ProgressMode.BARS, 0.0, out).counter(4, "check", "shard")
    c.update(4)
    c.close()
    assert "check" in out.getvalue() and "\r" in out.getvalue()


@pytest.mark.parametrize(
    ("seconds", "text"),
    [
        pytest.param(-1.0, "0s", id="negative"),
        pytest.param(42.4, "42s", id="seconds"),
        pytest.param(185.0, "3m05s", id="minutes"),
        pytest.param(7260.0, "2h01m", id="hours"),
    ],
)
def test_format_duration(seconds: float, text: str) -> None:
    assert format_duration(seconds) == text
