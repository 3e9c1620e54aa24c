"""The layers import only downwards: gneva_cli → gneva_model → gneva_data (docs/design.md)."""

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


def _imports(path: Path) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text(), filename=str(path))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.extend((node.lineno, a.name) for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.append((node.lineno, node.module))
    return out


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


def test_the_check_sees_imports() -> None:
    """The scan finds imports at all (so the test above can fail)."""
    found = {mod for _, mod in _imports(ROOT / "gneva_model" / "train.py")}
    assert "gneva_data.batch" in found and "torch" in found
