"""Layering of the packages, read from the source (docs/architecture.md §4): control/ imports
nothing from server/ (not even inside a function), and the module-level imports of control/ and
server/ form no cycle.  Oracle: the import statements themselves (``ast``), not a run."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("control", "server")


def modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for f in sorted((ROOT / pkg).rglob("*.py")):
            out[".".join(f.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")] = f
    return out


def imports(tree: ast.AST, known: dict[str, Path], top_level_only: bool) -> set[str]:
    """Project modules imported by ``tree`` (``from a import b`` names ``a.b`` when it is a module)."""
    nodes = tree.body if top_level_only and isinstance(tree, ast.Module) else list(ast.walk(tree))
    out = set()
    for node in nodes:
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            for a in node.names:
                sub = f"{node.module}.{a.name}"
                out.add(sub if sub in known else node.module)
        elif isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
    return {m for m in out if m.split(".")[0] in PACKAGES}


def test_control_imports_nothing_from_server() -> None:
    known = modules()
    bad = sorted((m, d) for m, f in known.items() if m.startswith("control")
                 for d in imports(ast.parse(f.read_text()), known, top_level_only=False) if d.startswith("server"))
    assert not bad, bad


def test_no_import_cycle() -> None:
    known = modules()
    graph = {m: imports(ast.parse(f.read_text()), known, top_level_only=True) & set(known) - {m}
             for m, f in known.items()}
    # a cycle exists iff a depth-first search meets a module still on its path
    state: dict[str, int] = {}
    path: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        path.append(m)
        for d in sorted(graph[m]):
            if state.get(d) == 1:
                return [*path[path.index(d):], d]
            if d not in state and (cyc := visit(d)):
                return cyc
        path.pop()
        state[m] = 2
        return None

    for m in sorted(graph):
        if m not in state:
            cyc = visit(m)
            assert cyc is None, " -> ".join(cyc)
