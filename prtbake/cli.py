"""The ``prtbake`` command line.

Subcommands are discovered: every module in :mod:`prtbake.commands` that
defines ``register(subparsers)`` adds one.  ``register`` creates its parser
and sets ``func=run`` where ``run(args) -> int`` does the work.

Errors that come from the user's input (``PrtbakeError``, ``ValueError``,
``TypeError``, ``OSError``) are printed as one line, ``prtbake: error: ...``,
with exit status 2 and no traceback; set ``PRTBAKE_DEBUG=1`` to see the
traceback.
"""

from __future__ import annotations

import argparse
import importlib
import os
import pkgutil
import re
import sys

from . import __version__
from .errors import PrtbakeError


def discover(package: str):
    """Import every module of ``package`` (sorted by name) and yield it."""
    pkg = importlib.import_module(package)
    for info in sorted(pkgutil.iter_modules(pkg.__path__), key=lambda i: i.name):
        if not info.name.startswith("_"):
            yield importlib.import_module(f"{package}.{info.name}")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="prtbake",
        description="Precomputed radiance transfer: bake per-vertex SH transfer, relight under HDR probes.",
    )
    parser.add_argument("--version", action="version", version=f"prtbake {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for mod in discover("prtbake.commands"):
        if hasattr(mod, "register"):
            mod.register(sub)
    return parser


#: A value that starts like a negative number: "-6", "-.5", "-60,20,0", "-1e-3".  No prtbake
#: option starts this way, so such a token after a value-taking option is always its value.
_NEGATIVE_VALUE = re.compile(r"-\.?\d")


def value_options(parser: argparse.ArgumentParser) -> set[str]:
    """Option strings of ``parser`` and all its subcommands that take exactly one value.

    argparse keeps a parser's actions in ``_actions`` (unchanged since Python
    2.7; there is no public accessor).
    """
    out, todo = set(), [parser]
    while todo:
        p = todo.pop()
        for action in p._actions:
            if isinstance(action, argparse._SubParsersAction):
                todo.extend(action.choices.values())
            elif action.option_strings and action.nargs is None:
                out.update(action.option_strings)
    return out


def join_negative_values(argv: list[str], options: set[str]) -> list[str]:
    """Attach a negative-number value to its option: ``--rotate -60,20,0`` → ``--rotate=-60,20,0``.

    argparse takes ``-60,20,0`` for an unknown option and fails with
    "expected one argument"; only the ``--rotate=-60,20,0`` form reaches it
    as a value.  Only a token right after an option that takes a value, and
    that starts like a negative number, is joined — never an option string
    (none starts with a digit) — and nothing after ``--``.

    >>> join_negative_values(["render", "--rotate", "-60,20,0", "-o", "-1.png", "--quiet"],
    ...                      {"--rotate", "-o"})
    ['render', '--rotate=-60,20,0', '-o-1.png', '--quiet']
    """
    out, i = [], 0
    while i < len(argv):
        tok = argv[i]
        if tok == "--":
            out.extend(argv[i:])
            break
        nxt = argv[i + 1] if i + 1 < len(argv) else None
        if tok in options and nxt is not None and _NEGATIVE_VALUE.match(nxt) and nxt not in options:
            out.append(f"{tok}={nxt}" if tok.startswith("--") else f"{tok}{nxt}")
            i += 2
            continue
        out.append(tok)
        i += 1
    return out


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(join_negative_values(argv, value_options(parser)))
    if not getattr(args, "func", None):
        parser.print_help()
        return 0 if args.command is None and not argv else 2
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("prtbake: interrupted", file=sys.stderr)
        return 130
    except (PrtbakeError, ValueError, TypeError, OSError) as exc:
        if os.environ.get("PRTBAKE_DEBUG"):
            raise
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        if isinstance(exc, OSError) and exc.filename and str(exc.filename) not in msg:
            msg = f"{msg}: {exc.filename}"
        print(f"prtbake: error: {msg}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
