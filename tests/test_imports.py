"""No import cycle between the modules of the three packages.

The rule: every ``import`` counts, one inside a function too; one under ``if
TYPE_CHECKING:`` does not; ``from pkg import name`` is an edge to ``pkg.name`` where that is
a module, else to ``pkg``; a package importing its own submodules is not a cycle (its
``__init__`` re-exports them)."""

from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("vsdata", "models", "plant")


def _modules() -> dict[str, Path]:
    """Module name to file, of every module of the three packages."""
    out = {}
    for package in PACKAGES:
        for path in sorted((REPO / package).rglob("*.py")):
            parts = list(path.relative_to(REPO).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(parts)] = path
    return out


def _is_type_checking(node: ast.If) -> bool:
    test = node.test
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _imports(tree: ast.AST, module: str, is_package: bool, known: set[str]) -> set[str]:
    """The modules of ``known`` that ``module`` imports, by the rule above."""
    found: set[str] = set()

    def resolve(base: str, level: int) -> str:
        if not level:
            return base
        parts = module.split(".")
        anchor = parts if is_package else parts[:-1]
        anchor = anchor[: len(anchor) - (level - 1)]
        return ".".join([*anchor, base] if base else anchor)

    def visit(node: ast.AST) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and _is_type_checking(child):
                for other in child.orelse:
                    visit_one(other)
                continue
            visit_one(child)

    def visit_one(node: ast.AST) -> None:
        if isinstance(node, ast.Import):
            for alias in node.names:
                name = alias.name
                while name and name not in known:
                    name = name.rpartition(".")[0]
                if name:
                    found.add(name)
        elif isinstance(node, ast.ImportFrom):
            base = resolve(node.module or "", node.level)
            for alias in node.names:
                target = f"{base}.{alias.name}"
                if target in known:
                    found.add(target)
                elif base in known:
                    found.add(base)
        else:
            visit(node)

    visit(tree)
    found.discard(module)
    if is_package:  # its own submodules: not a cycle
        found = {m for m in found if not m.startswith(module + ".")}
    return found


def import_graph() -> dict[str, set[str]]:
    """Each module's imports of the three packages' modules."""
    modules = _modules()
    known = set(modules)
    return {
        name: _imports(
            ast.parse(path.read_text(), str(path)), name, path.name == "__init__.py", known
        )
        for name, path in modules.items()
    }


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []

    def connect(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                connect(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                out.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            connect(v)
    return out


def test_the_rule_finds_a_cycle_and_spares_a_package_and_type_checking() -> None:
    """The walk itself: a cycle through a function's import is found; a package importing
    its submodules and a TYPE_CHECKING import are no edges."""
    known = {"p", "p.a", "p.b"}
    a = ast.parse("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from p import b\n")
    b = ast.parse("def f():\n    from . import a\n")
    init = ast.parse("from p.a import x\nfrom p import b\n")
    assert _imports(a, "p.a", False, known) == set()
    assert _imports(b, "p.b", False, known) == {"p.a"}
    assert _imports(init, "p", True, known) == set()
    assert cycles({"p.a": {"p.b"}, "p.b": {"p.a"}, "p": set()}) == [["p.a", "p.b"]]


def test_no_import_cycle() -> None:
    found = cycles(import_graph())
    assert not found, "import cycles: " + "; ".join(" <-> ".join(c) for c in found)
