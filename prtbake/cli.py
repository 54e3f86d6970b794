"""The ``prtbake`` command line.

Subcommands are discovered: every module in :mod:`prtbake.commands` that
defines ``register(subparsers)`` adds one.  ``register`` creates its parser
and sets ``func=run`` where ``run(args) -> int`` does the work.

Errors that come from the user's input (``PrtbakeError``, ``ValueError``,
``TypeError``, ``OSError``) are printed as one line, ``prtbake: error: ...``,
with exit status 2 and no traceback; set ``PRTBAKE_DEBUG=1`` to see the
traceback.  So is a missing optional dependency: the error names the extra
that provides it (read from the installed package's metadata, so it cannot
disagree with ``pyproject.toml``).
"""

from __future__ import annotations

import argparse
import gc
import importlib
import os
import pkgutil
import re
import shutil
import sys

from . import __version__
from .errors import PrtbakeError


def discover(package: str):
    """Import every module of ``package`` (sorted by name) and yield it."""
    pkg = importlib.import_module(package)
    for info in sorted(pkgutil.iter_modules(pkg.__path__), key=lambda i: i.name):
        if not info.name.startswith("_"):
            yield importlib.import_module(f"{package}.{info.name}")


#: import names whose distribution is named otherwise (the metadata lists distributions)
_DISTRIBUTION_OF = {"cv2": "opencv-python-headless", "distributed": "dask", "mpl_toolkits": "matplotlib",
                    "PIL": "pillow"}


def _normalise(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def distribution_of(module: str) -> str:
    """The normalised name of the distribution that installs top-level ``module`` (``cv2``: opencv-python-headless)."""
    return _normalise(_DISTRIBUTION_OF.get(module, module))


def requirement_name(requirement: str) -> str:
    """The normalised distribution name of a requirement string (``"dask[distributed]>=2024.1"`` → ``"dask"``)."""
    return _normalise(re.match(r"[A-Za-z0-9._-]+", requirement).group(0))


def extras_providing(module: str) -> list[str]:
    """The extras of the installed prtbake that install the top-level ``module``, in declared order.

    Empty when none does, or when prtbake runs from a checkout that was never
    installed (no metadata to read).
    """
    from importlib.metadata import PackageNotFoundError, requires

    try:
        reqs = requires("prtbake") or []
    except PackageNotFoundError:
        return []
    dist = distribution_of(module)
    found = []
    for req in reqs:
        extra = re.search(r"""extra\s*==\s*['"]([^'"]+)['"]""", req)
        if extra and requirement_name(req) == dist and extra.group(1) not in found:
            found.append(extra.group(1))
    return found


def _missing_extra(exc: ModuleNotFoundError, command: str) -> str | None:
    """The one-line message for an optional dependency that is not installed, or None if ``exc`` is not one."""
    module = (exc.name or "").split(".")[0]
    extras = extras_providing(module) if module else []
    if not extras:
        return None
    # the extra named after the command when it has the module (study, bench), else the first that is not test's
    first = command.split()[0] if command else ""
    extra = first if first in extras else next((e for e in extras if e != "test"), extras[0])
    return f"{command or 'this command'} needs {module}, from the {extra!r} extra: pip install 'prtbake[{extra}]'"


def _command_name(args) -> str:
    words = [args.command] if args.command else []
    sub = getattr(args, f"{args.command}_name", None) if args.command else None
    return " ".join(words + ([sub] if sub else []))


def _same_file_on_path(typed: str, path: str) -> bool:
    """Whether the shell resolves the command ``typed`` to ``path`` (without following symlinks: a venv's python
    is a link to the system's, which lacks the venv's packages)."""
    found = shutil.which(typed)
    return found is not None and os.path.abspath(found) == os.path.abspath(path)


def command_prefix() -> list[str]:
    """The words that run prtbake again, in the shell (and folder) this process was started from.

    ``.venv/bin/python cli.py`` when started so, ``.venv/bin/prtbake`` (or
    ``prtbake`` where that is on PATH), ``python -m prtbake``; called from
    elsewhere (tests, a notebook), ``<this python> -m prtbake``.  The
    interpreter is named as typed when the shell finds the same one by that
    name, else by its absolute path.
    """
    orig = getattr(sys, "orig_argv", None) or [sys.executable]
    python = orig[0] if _same_file_on_path(orig[0], sys.executable) else sys.executable
    top = sys.modules.get("__main__")
    spec = getattr(top, "__spec__", None)
    argv0 = sys.argv[0] if sys.argv else ""
    launched = getattr(top, "program", None) is program or getattr(top, "main", None) is main
    if launched and argv0 and not (spec and spec.name.startswith("prtbake")):
        if argv0.endswith(".py"):  # the checkout's launcher, run by an interpreter
            return [python, argv0]
        return ["prtbake"] if _same_file_on_path("prtbake", argv0) else [argv0]  # the installed command
    return [python, "-m", "prtbake"]


def command_names() -> list[str]:
    """The subcommands: the public modules of :mod:`prtbake.commands`, each named as its command."""
    import prtbake.commands as pkg

    return sorted(i.name for i in pkgutil.iter_modules(pkg.__path__) if not i.name.startswith("_"))


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The command-line parser: every subcommand, or, when ``argv`` names one, that one alone.

    A command module imports what its options need (the bench and study
    suites import all their modules), so building only the command asked for
    keeps ``prtbake bake --help`` from loading the others.
    """
    parser = argparse.ArgumentParser(
        prog="prtbake",
        description="Precomputed radiance transfer: bake per-vertex SH transfer, relight under HDR probes.",
    )
    parser.add_argument("--version", action="version", version=f"prtbake {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    first = next((a for a in (argv or []) if not a.startswith("-")), None)
    names = command_names()
    for name in ([first] if first in names else names):
        mod = importlib.import_module(f"prtbake.commands.{name}")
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
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(argv)
    args = parser.parse_args(join_negative_values(argv, value_options(parser)))
    if not getattr(args, "func", None):
        parser.print_help()
        return 0 if args.command is None and not argv else 2
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("prtbake: interrupted", file=sys.stderr)
        return 130
    except ModuleNotFoundError as exc:
        msg = _missing_extra(exc, _command_name(args))
        if msg is None or os.environ.get("PRTBAKE_DEBUG"):
            raise
        print(f"prtbake: error: {msg}", file=sys.stderr)
        return 2
    except (PrtbakeError, ValueError, TypeError, OSError) as exc:
        if os.environ.get("PRTBAKE_DEBUG"):
            raise
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        if isinstance(exc, OSError) and exc.filename and str(exc.filename) not in msg:
            msg = f"{msg}: {exc.filename}"
        print(f"prtbake: error: {msg}", file=sys.stderr)
        return 2


def program() -> int:
    """The ``prtbake`` command and ``python -m prtbake``: :func:`main` in a process that ends when it returns.

    Freezing the process's objects once the work is done spares the
    interpreter's last garbage collections a pass over all of them (numpy,
    prtbake and the results): the exit after a bake of the 35k-vertex bunny
    took 14 ms instead of 51 (docs/baking.md).  Only here, never in
    :func:`main`, which tests and other programs call in their own process.
    """
    rc = main()
    gc.freeze()
    return rc


if __name__ == "__main__":
    sys.exit(program())
