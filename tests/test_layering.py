"""The layers import only downwards (docs/design.md "Architecture and data flow").

Between the packages: gneva_cli → gneva_model → gneva_data. Inside gneva_model, the
sub-packages are the model's stages, each importing only from the ones below it:
experiments → export → evaluation → training → nn → the top-level modules (config,
config_doc, heads, metrics: the configs, the head registry and the metric names). Imports
under ``if TYPE_CHECKING:`` are annotations only and do not count.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: package folder → its import name and the packages it may not import.
LAYERS = {
    "gneva_data": ("gneva_data", ("gneva_model", "gneva_cli")),
    "gneva_model": ("gneva_model", ("gneva_cli",)),
}
#: gneva_model's layers, lowest first ("" = the top-level modules of gneva_model).
MODEL_LAYERS = ("", "nn", "training", "evaluation", "export", "experiments")


def _type_checking_lines(tree: ast.Module) -> set[int]:
    lines: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            for sub in node.body:
                lines.update(range(sub.lineno, (sub.end_lineno or sub.lineno) + 1))
    return lines


def _imports(path: Path) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text(), filename=str(path))
    skip = _type_checking_lines(tree)
    out = []
    for node in ast.walk(tree):
        if getattr(node, "lineno", None) in skip:
            continue
        if isinstance(node, ast.Import):
            out.extend((node.lineno, a.name) for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.append((node.lineno, node.module))
            # ``from gneva_model import evaluation``: the names are modules too
            out.extend((node.lineno, f"{node.module}.{a.name}") for a in node.names)
    return out


def _model_layer(module: str) -> int:
    """The layer of a gneva_model module name (``gneva_model.nn.model`` → 1)."""
    parts = module.split(".")
    sub = parts[1] if len(parts) > 2 or (len(parts) == 2 and parts[1] in MODEL_LAYERS) else ""
    return MODEL_LAYERS.index(sub) if sub in MODEL_LAYERS else 0


@pytest.mark.parametrize("folder", sorted(LAYERS))
def test_no_upward_imports(folder: str) -> None:
    _, forbidden = LAYERS[folder]
    files = sorted((ROOT / folder).rglob("*.py"))
    assert files, f"no python files under {folder}"
    bad = [
        f"{p.relative_to(ROOT)}:{line} imports {mod}"
        for p in files
        for line, mod in _imports(p)
        if mod.split(".")[0] in forbidden
    ]
    assert not bad, "upward imports:\n" + "\n".join(bad)


def test_every_model_sub_package_is_a_layer() -> None:
    subs = {p.parent.name for p in (ROOT / "gneva_model").glob("*/__init__.py")}
    assert subs == set(MODEL_LAYERS) - {""}


@pytest.mark.parametrize("layer", [x or "top" for x in MODEL_LAYERS])
def test_model_layers_import_only_downwards(layer: str) -> None:
    level = MODEL_LAYERS.index("" if layer == "top" else layer)
    folder = ROOT / "gneva_model" / ("" if layer == "top" else layer)
    files = sorted(folder.glob("*.py"))
    assert files, f"no python files in {folder}"
    bad = [
        f"{p.relative_to(ROOT)}:{line} imports {mod}"
        for p in files
        for line, mod in _imports(p)
        if mod.startswith("gneva_model.") and _model_layer(mod) > level
    ]
    assert not bad, "upward imports inside gneva_model:\n" + "\n".join(bad)


def test_the_check_sees_imports() -> None:
    """The scan finds imports at all, and the layer of each (so the tests above can fail)."""
    found = {mod for _, mod in _imports(ROOT / "gneva_model" / "training" / "train.py")}
    assert "gneva_data.batch" in found and "torch" in found
    assert "gneva_model.nn.model" in found
    assert [_model_layer(m) for m in ("gneva_model.config", "gneva_model.nn.model")] == [0, 1]
    assert _model_layer("gneva_model.experiments.protocols") == 5
    assert _model_layer("gneva_model.evaluation") == 3
    # annotation-only imports do not count: heads.py names the model classes only for mypy
    heads = {mod for _, mod in _imports(ROOT / "gneva_model" / "heads.py")}
    assert "gneva_model.nn.model" not in heads
