"""Shared fixtures: the real sample data in ../shared/data (tests skip when it is absent)."""

from __future__ import annotations

from pathlib import Path

import pytest

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


def _require(path: Path) -> Path:
    if not path.exists():
        pytest.skip(
            f"real sample data not found at {path} (expected ../shared/data beside the repo)"
        )
    return path


@pytest.fixture(scope="session")
def shared_data() -> Path:
    return _require(SHARED_DATA)


@pytest.fixture(scope="session")
def interaction_root(shared_data: Path) -> Path:
    return _require(shared_data / "interaction")


@pytest.fixture(scope="session")
def argoverse1_root(shared_data: Path) -> Path:
    return _require(shared_data / "argoverse1")


def pytest_configure(config: pytest.Config) -> None:
    """One torch / BLAS thread per pytest-xdist worker (``pytest -n 2`` on two cores).

    Without it every worker's torch uses all cores and the workers oversubscribe the machine
    (torch runs several times slower); subprocesses started by tests inherit the setting.
    """
    import os

    if os.environ.get("PYTEST_XDIST_WORKER") is None:
        return
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("MKL_NUM_THREADS", "1")
    try:
        import torch
    except ImportError:  # torch is a dependency; without it the model tests fail anyway
        return
    torch.set_num_threads(1)
