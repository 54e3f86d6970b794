"""Which prtbake source files a computation depends on, and their digests.

A Dask worker returns the bytes its own copy of prtbake computes; a worker
whose ``sampling.py`` or ``rotation.py`` differs from the client's would
return other bytes for the same chunk.  :func:`code_digests` follows the
``import`` statements of prtbake's own modules — at module level and inside
functions, absolute (``prtbake.x``) and relative (``from .x import y``) —
from a root module, and hashes every file it reaches.  The source files
are read, not the loaded modules (finding a submodule's file imports its
parent packages, as ``importlib.util.find_spec`` does).
"""

from __future__ import annotations

import ast
import hashlib
import importlib.util
from pathlib import Path

__all__ = ["code_digests", "first_difference"]

_PACKAGE = "prtbake"


def _resolve(module: str, level: int, current: str, is_package: bool) -> str | None:
    """The absolute name an import statement of ``current`` names (None outside prtbake)."""
    if level:
        parts = current.split(".")
        base = parts if is_package else parts[:-1]
        if level > 1:
            base = base[: len(base) - (level - 1)]
        name = ".".join(base + ([module] if module else []))
    else:
        name = module
    return name if name == _PACKAGE or name.startswith(_PACKAGE + ".") else None


def _source(name: str) -> Path | None:
    try:
        spec = importlib.util.find_spec(name)
    except (ImportError, ValueError):
        return None
    if spec is None or not spec.origin or not spec.origin.endswith(".py"):
        return None
    return Path(spec.origin)


def code_digests(root: str) -> dict[str, str]:
    """{module name: SHA-256 of its source} for ``root`` and every prtbake module it imports, transitively.

    ``from .pkg import name`` also reaches ``pkg.name`` where that is a
    module.  Parent packages are included (importing ``a.b`` runs
    ``a/__init__.py``).
    """
    out: dict[str, str] = {}
    todo = [root]
    while todo:
        name = todo.pop()
        if name in out:
            continue
        path = _source(name)
        if path is None:
            continue
        data = path.read_bytes()
        out[name] = hashlib.sha256(data).hexdigest()
        is_package = path.name == "__init__.py"
        parent = name.rpartition(".")[0]
        if parent:
            todo.append(parent)
        for node in ast.walk(ast.parse(data, str(path))):
            if isinstance(node, ast.Import):
                todo.extend(n for a in node.names if (n := _resolve(a.name, 0, name, is_package)))
            elif isinstance(node, ast.ImportFrom):
                target = _resolve(node.module or "", node.level, name, is_package)
                if target:
                    todo.append(target)
                    todo.extend(f"{target}.{a.name}" for a in node.names if a.name != "*")
    return dict(sorted(out.items()))


def first_difference(here: dict[str, str], there: dict[str, str]) -> tuple[str, str | None, str | None] | None:
    """(module, digest there, digest here) of the first module that differs or is missing on one side."""
    for name in sorted(set(here) | set(there)):
        if here.get(name) != there.get(name):
            return name, there.get(name), here.get(name)
    return None
