"""Where the bundled scenes and golden images are: a source checkout's folders, or an installed wheel's copy.

A checkout (``python cli.py``, or ``pip install -e .``) reads ``scenes/`` and
``tests/golden/`` beside the ``prtbake`` package, and ``prtbake regress
--update`` rewrites the goldens there.  A wheel (``pip install .``) carries
copies of both as package data in ``prtbake/_bundled/`` (``setup.py`` puts
them there), read through importlib.resources; they belong to the
installation, so nothing rewrites them: commands that would (``regress
--update``, ``--regenerate-assets``) ask for a folder of the user's instead
(:func:`checkout_folder`).
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from .errors import PrtbakeError

__all__ = ["checkout_root", "checkout_folder", "golden_dir", "scenes_dir"]

#: name → folder of a checkout, relative to its root (the wheel's copy is ``prtbake/_bundled/<name>``)
_CHECKOUT_FOLDERS = {"scenes": Path("scenes"), "golden": Path("tests") / "golden"}
_WHAT = {"scenes": "scenes", "golden": "golden images"}


def _packaged(name: str) -> Path | None:
    copy = resources.files("prtbake") / "_bundled" / name
    if not copy.is_dir():
        return None
    if not isinstance(copy, Path):  # a zip import has no paths to hand to OpenEXR and Embree
        raise PrtbakeError(f"prtbake's bundled {_WHAT[name]} are inside an archive ({copy}); install it unzipped")
    return copy


def checkout_root() -> Path | None:
    """The source checkout this prtbake runs from, or None for an installed wheel."""
    if _packaged("scenes") is not None:
        return None
    root = Path(__file__).resolve().parents[1]
    return root if (root / "pyproject.toml").is_file() and (root / "scenes").is_dir() else None


def _folder(name: str) -> Path:
    packaged = _packaged(name)
    if packaged is not None:
        return packaged
    root = checkout_root()
    if root is None:
        raise PrtbakeError(f"this prtbake ({Path(__file__).parent}) has neither a source checkout around it nor "
                           f"bundled {_WHAT[name]}: reinstall it from a wheel or a checkout")
    return root / _CHECKOUT_FOLDERS[name]


def scenes_dir() -> Path:
    """The bundled scenes (``*.toml``, ``meshes/``, ``probes/``)."""
    return _folder("scenes")


def golden_dir() -> Path:
    """The golden images of :mod:`prtbake.regress` and their ``manifest.json``."""
    return _folder("golden")


def checkout_folder(name: str, what: str, flag: str) -> Path:
    """The checkout's folder ``name`` for a command that rewrites it; a one-line error on an installed copy.

    ``what`` names the command that would rewrite it and ``flag`` the option
    that points it at another folder instead (``"--golden DIR"``).
    """
    root = checkout_root()
    if root is None:
        raise PrtbakeError(f"{what} rewrites the {_WHAT[name]} of a source checkout, and this prtbake is installed "
                           f"({Path(__file__).parent}): give {flag} to write them elsewhere")
    return root / _CHECKOUT_FOLDERS[name]
