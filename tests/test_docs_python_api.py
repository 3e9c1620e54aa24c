"""The ```python blocks of docs/python_api.md and README.md run, in order, as written.

``CACHE`` / ``RUN`` (``caches/interaction``, ``runs/ix`` in the text) are replaced by a small
cache prepped from ../shared/data and a tiny run trained on it.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "docs" / "python_api.md", ROOT / "README.md"]
_BLOCK = re.compile(r"^```python\n(.*?)^```", re.S | re.M)


def python_blocks(path: Path) -> list[str]:
    """The ```python blocks of a markdown file, in order."""
    return _BLOCK.findall(path.read_text(encoding="utf-8"))


@pytest.mark.parametrize("path", DOCS, ids=lambda p: p.name)
def test_blocks_compile(path: Path) -> None:
    blocks = python_blocks(path)
    assert blocks, f"{path}: no python block"
    for i, block in enumerate(blocks):
        compile(block, f"{path.name} block {i + 1}", "exec")


@pytest.fixture(scope="module")
def cache_and_run(tmp_path_factory: pytest.TempPathFactory, interaction_root: Path) -> tuple:
    from gneva_data.cache.prep import prep
    from gneva_model.config import GnevaConfig, TrainConfig
    from gneva_model.training.train import TrainOptions, train

    root = tmp_path_factory.mktemp("api")
    cache, run = root / "cache", root / "run"
    prep("interaction", interaction_root, cache, splits=("val",), workers=1, progress=False)
    # a tiny run on the val rows (only the snippets' mechanics are tested)
    train(
        cache,
        run,
        TrainOptions(
            model_config=GnevaConfig(
                hidden_size=16, num_heads=2, subgraph_layers=1, context_layers=1
            ),
            train_config=TrainConfig(batch_size=16, spatial_steps=2, trajectory_steps=2),
            progress=False,
        ),
        split="val",
        allow_eval_rows=True,
    )
    return cache, run


@pytest.mark.slow
@pytest.mark.realdata
@pytest.mark.parametrize("path", DOCS, ids=lambda p: p.name)
def test_blocks_run(path: Path, cache_and_run: tuple, capsys: pytest.CaptureFixture) -> None:
    cache, run = cache_and_run
    namespace: dict = {"__name__": "docs"}
    for i, block in enumerate(python_blocks(path)):
        code = block.replace('"caches/interaction"', repr(str(cache)))
        code = code.replace('"runs/ix"', repr(str(run)))
        exec(compile(code, f"{path.name} block {i + 1}", "exec"), namespace)
    assert namespace["CACHE"] == Path(cache) and namespace["RUN"] == Path(run)
    assert capsys.readouterr().out  # the snippets print what they show
