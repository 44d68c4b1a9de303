"""The layering the code promises (docs/architecture.md), checked on the code itself.

- The functional core (``robotd.core``, ``robotd.protocol``, ``robotd.inbox`` and the few
  other pure modules of :data:`PURE_MODULES`) imports nothing that does I/O or concurrency:
  no asyncio, Zenoh, serial port, MCAP or front-end library. Each module is imported in a
  fresh interpreter and ``sys.modules`` is checked, so an import hidden behind another module
  is caught too.
- ``robotd`` and ``robotctl`` have no import cycle among their modules' top-level imports
  (read from the source's AST: what runs when a module is first imported).
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
ROBOTD = REPO / "daemon" / "robotd"
PACKAGES = {"robotd": ROBOTD, "robotctl": REPO / "clients" / "robotctl"}
# Libraries of the imperative shell: none of them may load with a pure module.
SHELL_ONLY = ("asyncio", "zenoh", "serial", "mcap", "foxglove", "websockets",
              "rclpy", "rosbags")


def module_name(path: Path, package: str, root: Path) -> str:
    parts = [package, *path.relative_to(root).with_suffix("").parts]
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def modules() -> dict[str, Path]:
    """Every module of both packages: dotted name -> file."""
    return {module_name(p, pkg, root): p
            for pkg, root in PACKAGES.items() for p in sorted(root.rglob("*.py"))}


# Pure modules outside core/ and protocol/ (docs/architecture.md lists them).
PURE_MODULES = ("robotd.inbox", "robotd.config_change", "robotd.election", "robotd.snapshot",
                "robotd.foxglove.schemas", "robotd.tuning_session", "robotd.tuning_trace",
                "robotd.tuning_model", "robotd.tuning_sim")


def pure_modules() -> list[str]:
    names = [n for n in modules() if n.startswith(("robotd.core", "robotd.protocol"))]
    return sorted([*names, *PURE_MODULES])


@pytest.mark.parametrize("name", pure_modules())
def test_pure_module_imports_no_shell_library(name: str) -> None:
    code = (f"import json, sys; import {name}; "
            "print(json.dumps(sorted(m for m in sys.modules if '.' not in m)))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=60, check=False)
    assert done.returncode == 0, done.stderr
    loaded = set(json.loads(done.stdout))
    assert not loaded & set(SHELL_ONLY), f"{name} loads {sorted(loaded & set(SHELL_ONLY))}"


def test_the_pure_modules_are_found() -> None:
    found = pure_modules()
    assert {"robotd.core.controller", "robotd.protocol.framing", "robotd.inbox"} <= set(found)
    assert all((ROBOTD / f"{m.split('.', 1)[1].replace('.', '/')}.py").exists()
               for m in PURE_MODULES)


def _is_type_checking(node: ast.If) -> bool:
    test = node.test
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _top_level_imports(tree: ast.Module) -> list[ast.Import | ast.ImportFrom]:
    """Imports run at import time: the module body, inside top-level if/try/with blocks, but
    not under ``if TYPE_CHECKING:`` (never run) nor inside functions or classes."""
    found: list[ast.Import | ast.ImportFrom] = []
    pending: list[ast.stmt] = list(tree.body)
    while pending:
        node = pending.pop()
        if isinstance(node, ast.Import | ast.ImportFrom):
            found.append(node)
        elif isinstance(node, ast.If) and not _is_type_checking(node):
            pending += node.body + node.orelse
        elif isinstance(node, ast.Try):
            pending += node.body + node.orelse + node.finalbody
            for handler in node.handlers:
                pending += handler.body
        elif isinstance(node, ast.With):
            pending += node.body
    return found


def module_edges(name: str, is_package: bool, source: str, known: set[str]) -> set[str]:
    """The modules of ``known`` that module ``name``'s top-level imports load."""
    edges: set[str] = set()
    for node in _top_level_imports(ast.parse(source)):
        if isinstance(node, ast.Import):
            edges |= {a.name for a in node.names if a.name in known}
            continue
        base = node.module or ""
        if node.level:  # relative: from the package (a package's own __init__ is its anchor)
            anchor = name.split(".") if is_package else name.split(".")[:-1]
            anchor = anchor[: len(anchor) - (node.level - 1)]
            base = ".".join([*anchor, *([base] if base else [])])
        for alias in node.names:
            sub = f"{base}.{alias.name}"
            if sub in known:
                edges.add(sub)  # `from pkg import module`
            elif base in known:
                edges.add(base)
    return edges - {name}


def import_graph() -> dict[str, set[str]]:
    """Module -> the package modules its top-level imports load."""
    known = modules()
    return {name: module_edges(name, path.name == "__init__.py", path.read_text(), set(known))
            for name, path in known.items()}


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle (a path that comes back to its start), or None."""
    state: dict[str, int] = {}  # 1 on the current path, 2 done
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return [*path[path.index(nxt):], nxt]
            if nxt not in state and (cycle := visit(nxt)):
                return cycle
        path.pop()
        state[node] = 2
        return None

    for start in sorted(graph):
        if start not in state and (cycle := visit(start)):
            return cycle
    return None


def test_no_import_cycle() -> None:
    graph = import_graph()
    assert "robotd.config" in graph["robotd.service"]  # the graph sees real edges
    cycle = find_cycle(graph)
    assert cycle is None, "import cycle: " + " -> ".join(cycle or [])


def test_the_cycle_finder_finds_cycles() -> None:
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b", "c"}, "b": {"c"}, "c": set()}) is None


def test_relative_and_nested_imports_are_resolved() -> None:
    source = (
        "from typing import TYPE_CHECKING\n"
        "from . import a\n"
        "from .b import thing\n"
        "from ..top import c\n"
        "try:\n    import p.d\nexcept ImportError:\n    import p.e\n"
        "if TYPE_CHECKING:\n    import p.f\n"
        "def later():\n    import p.g\n"
    )
    known = {"p", "p.sub", "p.sub.a", "p.sub.b", "p.top", "p.d", "p.e", "p.f", "p.g"}
    assert module_edges("p.sub.m", False, source, known) == {"p.sub.a", "p.sub.b", "p.top",
                                                             "p.d", "p.e"}
    assert module_edges("p.sub", True, "from . import a\n", known) == {"p.sub.a"}
