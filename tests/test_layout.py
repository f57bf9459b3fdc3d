"""The layout's rules: the log reader stays light, and no project module imports itself back."""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("pilotnet", "app")


def _modules_after(statement: str) -> set[str]:
    """The modules loaded in a new interpreter by `statement`, with this tree first on the path."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO), env.get("PYTHONPATH")]))
    code = f"{statement}\nimport json, sys\nprint(json.dumps(sorted(sys.modules)))"
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120
    )
    assert done.returncode == 0, done.stderr
    return set(json.loads(done.stdout.splitlines()[-1]))


def test_importing_the_log_reader_loads_no_protobuf_and_no_writer():
    """Reading a log needs neither protobuf (the writer's Foxglove schemas) nor the writer."""
    loaded = _modules_after("import pilotnet.logs.reader")
    assert "pilotnet.logs.reader" in loaded  # the statement ran in this tree
    protobuf = {m for m in loaded if m.startswith("google.protobuf") or m.endswith("_pb2")}
    assert protobuf == set()
    assert "pilotnet.logs.writer" not in loaded


def _project_modules() -> dict[str, Path]:
    """Dotted name -> file for every module under the project's packages."""
    found = {}
    for pkg in PACKAGES:
        for path in (REPO / pkg).rglob("*.py"):
            parts = list(path.relative_to(REPO).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            found[".".join(parts)] = path
    return found


def _imported_names(name: str, path: Path) -> set[str]:
    """Every module name an import statement in the file names, at any depth (functions, and
    TYPE_CHECKING blocks too: a module that names another's types depends on it); `from a import b`
    gives both `a` and `a.b`, and the caller keeps the ones that are modules."""
    is_package = path.name == "__init__.py"
    here = name.split(".") if is_package else name.split(".")[:-1]
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = here[: len(here) - (node.level - 1)]
                stem = ".".join(base + ([node.module] if node.module else []))
            else:
                stem = node.module or ""
            names.add(stem)
            names.update(f"{stem}.{alias.name}" for alias in node.names)
    return names


def import_graph() -> dict[str, set[str]]:
    """Project module -> the project modules it imports by name."""
    modules = _project_modules()
    return {
        name: {m for m in _imported_names(name, path) if m in modules and m != name}
        for name, path in modules.items()
    }


def import_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected groups of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    groups: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                group.append(w)
                if w == v:
                    break
            if len(group) > 1:
                groups.append(sorted(group))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(groups)


def test_the_cycle_finder_finds_a_pair_and_a_ring_and_passes_a_chain():
    graph = {"a": {"b"}, "b": {"a"}, "c": {"d"}, "d": {"e"}, "e": {"c"}, "f": {"a"}, "g": set()}
    assert import_cycles(graph) == [["a", "b"], ["c", "d", "e"]]
    assert import_cycles({"a": {"b"}, "b": {"c"}, "c": set()}) == []


def test_the_import_graph_sees_function_level_relative_and_from_imports(tmp_path):
    """The walk is only as good as its parser: imports inside functions and `from . import x`
    count, and `from pkg import name` resolves to the submodule when there is one."""
    src = (
        "from . import sibling\n"
        "from .deep.leaf import thing\n"
        "def f():\n"
        "    import pkg.other\n"
        "    from pkg import third\n"
    )
    path = tmp_path / "pkg" / "mod.py"
    path.parent.mkdir()
    path.write_text(src)
    names = _imported_names("pkg.mod", path)
    for expected in ("pkg.sibling", "pkg.deep.leaf", "pkg.other", "pkg.third"):
        assert expected in names


def test_the_graph_knows_the_project_layout():
    """A sanity check on real edges, so an empty graph cannot pass the cycle test."""
    graph = import_graph()
    assert "pilotnet.model.checkpoint" in graph["pilotnet.training.shipped"]
    assert "pilotnet.errors" in graph["pilotnet.model.checkpoint"]
    assert "pilotnet.resources" in graph["app.assets"]


def test_no_project_module_imports_another_that_imports_it_back():
    """Over pilotnet/ and app/, the import graph has no cycle (of two modules or more)."""
    cycles = import_cycles(import_graph())
    assert cycles == [], "import cycles: " + "; ".join(" <-> ".join(c) for c in cycles)
