"""No import cycles among prtbake's modules (module-level imports, read with ast: nothing is imported).

A cycle makes a module's names depend on which of the two was imported
first, and ties two concepts together that the layout keeps apart.  An
import inside a function (run when called) or under ``if TYPE_CHECKING:``
(annotations only) is not a module-level edge and may point back.
"""

from __future__ import annotations

import ast
from pathlib import Path

import prtbake

ROOT = Path(prtbake.__file__).resolve().parent


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or \
        (isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _module_level(body):
    """The import statements run when the module body runs (into if/try/with blocks, not functions or classes)."""
    for node in body:
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            yield node
        elif isinstance(node, ast.If):
            if not _is_type_checking(node.test):
                yield from _module_level(node.body)
            yield from _module_level(node.orelse)
        elif isinstance(node, (ast.Try, ast.With)):
            for block in ("body", "orelse", "finalbody"):
                yield from _module_level(getattr(node, block, []))
            for h in getattr(node, "handlers", []):
                yield from _module_level(h.body)


def import_graph() -> dict[str, set[str]]:
    """{module: the prtbake modules its body imports}, packages included (importing a.b runs a first)."""
    files = {_module_name(p): p for p in ROOT.rglob("*.py")}
    graph = {}
    for name, path in files.items():
        is_pkg = path.name == "__init__.py"
        package = name if is_pkg else name.rpartition(".")[0]
        edges = set()
        for node in _module_level(ast.parse(path.read_text(encoding="utf-8")).body):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                if node.level:
                    base = package.split(".")
                    base = base[:len(base) - (node.level - 1)]
                    mod = ".".join(base + ([node.module] if node.module else []))
                else:
                    mod = node.module or ""
                # `from pkg import sub` imports the submodule pkg.sub
                targets = [mod] + [f"{mod}.{a.name}" for a in node.names if f"{mod}.{a.name}" in files]
            for t in targets:
                # importing a.b.c runs a and a.b first, except the packages that hold this module: those
                # are already being imported when it runs
                parts = t.split(".")
                for i in range(1, len(parts) + 1):
                    m = ".".join(parts[:i])
                    if m in files and m != name and not name.startswith(m + "."):
                        edges.add(m)
        graph[name] = edges
    return graph


def find_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted; sorted."""
    index, low, on, stack, out = {}, {}, set(), [], []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(out)


def test_the_cycle_finder_finds_a_cycle_and_ignores_a_chain():
    assert find_cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert find_cycles({"a": {"b"}, "b": {"c"}, "c": set()}) == []


def test_the_graph_sees_the_bake_package():
    g = import_graph()
    assert "prtbake.bake.settings" in g["prtbake.bake.plan"]
    assert "prtbake.bake.task" in g["prtbake.distributed"]
    # the baker imports Dask's runner only when a bake is given a scheduler (inside a function)
    assert "prtbake.distributed" not in set().union(*(g[m] for m in g if m.startswith("prtbake.bake")))


def test_the_bake_package_has_no_import_cycle():
    cycles = [c for c in find_cycles(import_graph()) if any(m.startswith(("prtbake.bake", "prtbake.distributed"))
                                                            for m in c)]
    assert cycles == []


def test_prtbake_has_no_import_cycle():
    assert find_cycles(import_graph()) == []
