"""The layers import only downwards (docs/design.md "Architecture and data flow").

Between the packages: gneva_cli → gneva_model → gneva_data. Inside gneva_model, the
sub-packages are the model's stages, each importing only from the ones below it:
experiments → export → evaluation → training → nn → the top-level modules (config,
config_doc, heads, metrics: the configs, the head registry and the metric names). Imports
under ``if TYPE_CHECKING:`` are annotations only and do not count for the layers; no module
imports itself in a circle, though, counting every import (inside functions and under
``TYPE_CHECKING`` too): a shared piece moves down a layer instead.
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


def _imports(path: Path, every: bool = False) -> list[tuple[int, str]]:
    """(line, module) of the imports of a file; ``every``: those under TYPE_CHECKING too."""
    tree = ast.parse(path.read_text(), filename=str(path))
    skip = set() if every else _type_checking_lines(tree)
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
    # the head registry is the lowest layer: it names the model classes only as strings
    heads = {mod for _, mod in _imports(ROOT / "gneva_model" / "heads.py", every=True)}
    assert not {m for m in heads if m.startswith("gneva_model")}
    # the circle check follows imports inside functions (the circle it once missed)
    graph = _module_graph()
    assert "gneva_model.training.selection" in graph["gneva_model.evaluation.evaluate"]
    assert _circles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = ["gneva_cli" if rel.parts[0] == "cli" else rel.parts[0], *rel.parts[1:]]
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _module_graph() -> dict[str, set[str]]:
    """module → the library modules it imports (every import, at any depth).

    ``from package import module`` is an arrow to the module only (the package's other names
    are not read); ``from package import name`` an arrow to the package.
    """
    files = [
        p for folder in ("gneva_data", "gneva_model", "cli") for p in (ROOT / folder).rglob("*.py")
    ]
    names = {_module_name(p): p for p in files}
    graph: dict[str, set[str]] = {}
    for name, path in names.items():
        targets: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.Import):
                targets.update(a.name for a in node.names)
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                subs = {f"{node.module}.{a.name}" for a in node.names}
                targets.update(subs & names.keys())
                if subs - names.keys():
                    targets.add(node.module)
        graph[name] = {t for t in targets if t in names and t != name}
    return graph


def _circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_no_import_circles() -> None:
    circles = _circles(_module_graph())
    assert not circles, "modules that import each other in a circle:\n" + "\n".join(
        " → ".join(c) for c in circles
    )
