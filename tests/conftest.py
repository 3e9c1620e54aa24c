"""Shared fixtures: the real sample data in ../shared/data (tests skip when it is absent)."""

from __future__ import annotations

from pathlib import Path

import pytest

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
#: The official INTERACTION validation list, beside the recordings of the corpus.
VAL_LIST = "validation-set-list_INTERACTION-dataset_v1.txt"


def require(path: Path, what: str = "real sample data") -> Path:
    """``path``, or skip the test (``what`` not found) when it does not exist."""
    if not path.exists():
        pytest.skip(f"{what} not found at {path} (expected ../shared/data beside the repo)")
    return path


@pytest.fixture(scope="session")
def shared_data() -> Path:
    return require(SHARED_DATA)


@pytest.fixture(scope="session")
def interaction_root(shared_data: Path) -> Path:
    return require(shared_data / "interaction")


@pytest.fixture(scope="session")
def argoverse1_root(shared_data: Path) -> Path:
    return require(shared_data / "argoverse1")


@pytest.fixture(scope="session")
def argoverse2_root(shared_data: Path) -> Path:
    return require(shared_data / "argoverse2", "Argoverse 2 sample scenarios")


@pytest.fixture(scope="session")
def recordings_corpus(shared_data: Path) -> Path:
    """The INTERACTION raw-recording corpus (``interaction_recordings``) with its val list."""
    root = shared_data / "interaction_recordings"
    require(root / "recorded_trackfiles" / VAL_LIST, "real recordings corpus")
    return root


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
