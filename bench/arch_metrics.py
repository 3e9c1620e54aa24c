"""Architecture figures of the library (issue 20): sizes, long functions, wide signatures, ``Any``.

Reads the Python files of ``gneva_data/``, ``gneva_model/`` and ``cli/`` with :mod:`ast` (nothing
is imported or run) and reports:

- the largest modules (lines);
- every function of 100 lines or more (from its ``def`` or first decorator to its last line);
- every function with more than 8 parameters, ``self`` / ``cls`` not counted (a function that
  takes one options dataclass counts that value as one parameter), and every function taking
  ``**kwargs: Any`` without ``*args`` (its keys are not typed, so it counts as wide whatever
  its length; a ``*args, **kwargs`` forwarding wrapper does not);
- how many of ``gneva_model``'s functions carry ``Any`` in their signature (a parameter's or the
  return annotation), and their share.

Run it on any checkout (``--root``, default: this one) and compare two runs::

    python bench/arch_metrics.py                       # markdown tables
    python bench/arch_metrics.py --root /tmp/old --json
"""

from __future__ import annotations

import argparse
import ast
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

#: The library packages measured (folder names under the checkout).
PACKAGES = ("gneva_data", "gneva_model", "cli")
#: A function of this many lines or more is long.
LONG_LINES = 100
#: A function with more parameters than this is wide.
MAX_PARAMS = 8


@dataclass(frozen=True)
class FunctionFact:
    """One function of the library.

    Attributes:
        name: ``path:Qualified.name``.
        lines: Lines from the first decorator (or ``def``) to the last line.
        params: Parameters, ``self`` / ``cls`` not counted (``*args`` / ``**kwargs`` count one).
        any_in_signature: ``Any`` appears in a parameter's or the return annotation.
        kwargs_any: The function takes ``**kwargs`` annotated ``Any`` (or not annotated) and no
            ``*args`` (a ``*args, **kwargs`` forwarding wrapper is not counted).
    """

    name: str
    lines: int
    params: int
    any_in_signature: bool
    kwargs_any: bool


@dataclass
class Metrics:
    """Figures of one checkout."""

    modules: list[tuple[str, int]] = field(default_factory=list)
    functions: list[FunctionFact] = field(default_factory=list)

    def long_functions(self) -> list[FunctionFact]:
        """Functions of :data:`LONG_LINES` lines or more, longest first."""
        return sorted((f for f in self.functions if f.lines >= LONG_LINES), key=lambda f: -f.lines)

    def wide_functions(self) -> list[FunctionFact]:
        """Functions with more than :data:`MAX_PARAMS` parameters (or ``**kwargs: Any``)."""
        return sorted(
            (f for f in self.functions if f.params > MAX_PARAMS or f.kwargs_any),
            key=lambda f: -f.params,
        )

    def any_counts(self, package: str = "gneva_model") -> tuple[int, int]:
        """(functions with ``Any`` in their signature, all functions) of ``package``."""
        mine = [f for f in self.functions if f.name.startswith(package + "/")]
        return sum(f.any_in_signature for f in mine), len(mine)


def _mentions_any(node: ast.expr | None) -> bool:
    if node is None:
        return False
    for sub in ast.walk(node):
        if isinstance(sub, ast.Name) and sub.id == "Any":
            return True
        if isinstance(sub, ast.Attribute) and sub.attr == "Any":
            return True
        if isinstance(sub, ast.Constant) and isinstance(sub.value, str) and "Any" in sub.value:
            # a string annotation ("dict[str, Any]")
            try:
                if _mentions_any(ast.parse(sub.value, mode="eval").body):
                    return True
            except SyntaxError:
                continue
    return False


def _function_fact(rel: str, qual: str, fn: ast.FunctionDef | ast.AsyncFunctionDef) -> FunctionFact:
    args = fn.args
    positional = [*args.posonlyargs, *args.args]
    if positional and positional[0].arg in ("self", "cls"):
        positional = positional[1:]
    every = [*positional, *args.kwonlyargs]
    if args.vararg is not None:
        every.append(args.vararg)
    if args.kwarg is not None:
        every.append(args.kwarg)
    annotations = [a.annotation for a in every] + [fn.returns]
    kwargs_any = (
        args.kwarg is not None
        and args.vararg is None
        and (args.kwarg.annotation is None or _mentions_any(args.kwarg.annotation))
    )
    start = min([fn.lineno, *(d.lineno for d in fn.decorator_list)])
    end = fn.end_lineno or fn.lineno
    return FunctionFact(
        name=f"{rel}:{qual}",
        lines=end - start + 1,
        params=len(every),
        any_in_signature=any(_mentions_any(a) for a in annotations),
        kwargs_any=kwargs_any,
    )


def _walk(rel: str, body: list[ast.stmt], prefix: str, out: list[FunctionFact]) -> None:
    for node in body:
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            qual = f"{prefix}{node.name}"
            out.append(_function_fact(rel, qual, node))
            _walk(rel, node.body, f"{qual}.", out)
        elif isinstance(node, ast.ClassDef):
            _walk(rel, node.body, f"{prefix}{node.name}.", out)


def measure(root: Path, packages: tuple[str, ...] = PACKAGES) -> Metrics:
    """Measure the Python files of ``packages`` under ``root``."""
    metrics = Metrics()
    for package in packages:
        for path in sorted((root / package).rglob("*.py")):
            rel = path.relative_to(root).as_posix()
            text = path.read_text(encoding="utf-8")
            metrics.modules.append((rel, len(text.splitlines())))
            _walk(rel, ast.parse(text, filename=rel).body, "", metrics.functions)
    metrics.modules.sort(key=lambda m: -m[1])
    return metrics


def summary(metrics: Metrics, top: int = 10) -> dict[str, object]:
    """The figures as one JSON-able dict."""
    with_any, total = metrics.any_counts()
    return {
        "largest_modules": metrics.modules[:top],
        "long_functions": [(f.name, f.lines) for f in metrics.long_functions()],
        "wide_functions": [
            (f.name, f.params, "**kwargs: Any" if f.kwargs_any else "")
            for f in metrics.wide_functions()
        ],
        "gneva_model_any": {
            "with_any": with_any,
            "functions": total,
            "share": round(with_any / total, 3) if total else 0.0,
        },
        "functions": [asdict(f) for f in metrics.functions],
    }


def markdown(metrics: Metrics, top: int = 10) -> str:
    """The figures as markdown tables."""
    lines = ["| largest modules | lines |", "| --- | ---: |"]
    lines += [f"| {name} | {n:,} |" for name, n in metrics.modules[:top]]
    long = metrics.long_functions()
    lines += ["", f"| functions ≥ {LONG_LINES} lines ({len(long)}) | lines |", "| --- | ---: |"]
    lines += [f"| {f.name} | {f.lines} |" for f in long]
    wide = metrics.wide_functions()
    lines += [
        "",
        f"| functions > {MAX_PARAMS} parameters ({len(wide)}) | parameters |",
        "| --- | ---: |",
    ]
    lines += [
        f"| {f.name} | {f.params}{' (**kwargs: Any)' if f.kwargs_any else ''} |" for f in wide
    ]
    with_any, total = metrics.any_counts()
    share = with_any / total if total else 0.0
    lines += [
        "",
        "| gneva_model functions | with `Any` in signature | share |",
        "| ---: | ---: | ---: |",
        f"| {total} | {with_any} | {share:.1%} |",
    ]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--root", type=Path, default=Path(__file__).resolve().parents[1])
    parser.add_argument("--top", type=int, default=10, help="how many largest modules to list")
    parser.add_argument("--json", action="store_true", help="print JSON instead of markdown")
    args = parser.parse_args()
    metrics = measure(args.root)
    if args.json:
        print(json.dumps(summary(metrics, args.top), indent=1))
    else:
        print(markdown(metrics, args.top))


if __name__ == "__main__":
    main()
