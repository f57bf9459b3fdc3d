"""The explorer's code stays readable: no import cycles, no class over 20 methods, no function
over 80 lines."""

from __future__ import annotations

import ast
from pathlib import Path

APP = Path(__file__).resolve().parents[2] / "app"
MAX_METHODS = 20
MAX_LINES = 80


def _modules() -> dict[str, ast.Module]:
    return {f"app.{p.stem}": ast.parse(p.read_text()) for p in sorted(APP.glob("*.py"))}


def _imports(name: str, tree: ast.Module, known: set[str]) -> set[str]:
    """The app modules `tree` imports, TYPE_CHECKING blocks and function bodies included."""
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            found.add(node.module)
            found |= {f"{node.module}.{a.name}" for a in node.names}  # from app import monitor
    return {m for m in found if m in known and m != name}


def test_no_app_module_imports_one_that_imports_it_back():
    mods = _modules()
    graph = {name: _imports(name, tree, set(mods)) for name, tree in mods.items()}
    cycles = []

    def visit(node: str, path: list[str]) -> None:
        for nxt in graph[node]:
            if nxt in path:
                cycles.append(path[path.index(nxt) :] + [nxt])
            elif nxt not in done:
                visit(nxt, path + [nxt])
        done.add(node)

    done: set[str] = set()
    for name in graph:
        if name not in done:
            visit(name, [name])
    assert not cycles, f"import cycles: {cycles}"
    assert "app.server" not in graph["app.session"], "a session is built without the server"


def test_the_walk_sees_an_import_cycle(tmp_path):
    """The check above can fail: two modules importing each other under TYPE_CHECKING count."""
    a = ast.parse("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from app.b import B\n")
    b = ast.parse("from app import a\n")
    known = {"app.a", "app.b"}
    assert _imports("app.a", a, known) == {"app.b"}
    assert _imports("app.b", b, known) == {"app.a"}


def test_classes_are_small_and_functions_fit_on_a_screen():
    too_big = []
    for name, tree in _modules().items():
        for node in ast.walk(tree):
            if isinstance(node, ast.ClassDef):
                methods = [n for n in node.body if isinstance(n, ast.FunctionDef)]
                if len(methods) > MAX_METHODS:
                    too_big.append(f"{name}.{node.name}: {len(methods)} methods")
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                lines = node.end_lineno - node.lineno + 1
                if lines > MAX_LINES:
                    too_big.append(f"{name}.{node.name}: {lines} lines")
    assert not too_big
