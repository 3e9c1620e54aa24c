"""The CLI's exit-status contract (cli/errors.py, README "Errors and exit statuses")."""

from __future__ import annotations

import errno
from pathlib import Path

import pytest
from click.testing import CliRunner
from gneva_cli.main import cli

from gneva_data.errors import CacheError


def _run(*args: object) -> tuple[int, str]:
    result = CliRunner().invoke(cli, [str(a) for a in args])
    return result.exit_code, result.output


def _boom(exc: BaseException):  # type: ignore[no-untyped-def]
    def raiser(*args: object, **kwargs: object) -> None:
        raise exc

    return raiser


def test_user_error_is_one_line_and_status_1(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import gneva_data.cache.info as info

    monkeypatch.setattr(info, "cache_info", _boom(CacheError(f"{tmp_path}/x:\n  two\n  lines")))
    code, text = _run("info", tmp_path)
    assert code == 1 and "Traceback" not in text
    assert text.strip().splitlines() == [f"Error: {tmp_path}/x:; two; lines"]


def test_os_error_names_the_file_and_status_3(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import gneva_data.cache.info as info

    exc = OSError(errno.ENOSPC, "No space left on device", str(tmp_path / "index.parquet"))
    monkeypatch.setattr(info, "cache_info", _boom(exc))
    code, text = _run("info", tmp_path)
    assert code == 3 and "Traceback" not in text
    assert "index.parquet: No space left on device" in text and "re-run" in text


def test_a_bug_prints_the_traceback_and_asks_for_a_report(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import gneva_data.cache.info as info

    monkeypatch.setattr(info, "cache_info", _boom(ZeroDivisionError("oops")))
    result = CliRunner().invoke(cli, ["info", str(tmp_path)])
    assert result.exit_code == 70
    assert "Traceback" in result.output and "ZeroDivisionError: oops" in result.output
    assert "this is a bug in gneva" in result.output and "please report" in result.output


def test_a_panic_is_a_bug_too(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from polars.exceptions import PanicException

    import gneva_data.cache.info as info

    monkeypatch.setattr(info, "cache_info", _boom(PanicException("rust panicked")))
    code, text = _run("info", tmp_path)
    assert code == 70 and "PanicException" in text and "please report" in text


def test_interrupt_is_130(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import gneva_data.cache.info as info

    monkeypatch.setattr(info, "cache_info", _boom(KeyboardInterrupt()))
    code, text = _run("info", tmp_path)
    assert code == 130 and "interrupted" in text


def test_usage_error_is_2() -> None:
    code, text = _run("check", "--no-such-option")
    assert code == 2 and "--no-such-option" in text
