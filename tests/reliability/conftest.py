"""Fixtures of the reliability suites: a small INTERACTION raw root and the cache path."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.reliability.helpers import interaction_raw, require_shared


@pytest.fixture
def raw(tmp_path: Path) -> Path:
    """:func:`interaction_raw` in ``tmp_path`` (the test skips without ../shared/data)."""
    require_shared()
    return interaction_raw(tmp_path)


@pytest.fixture
def out(tmp_path: Path) -> Path:
    """Where the test's cache goes (``tmp_path / "cache"``, not created)."""
    return tmp_path / "cache"
