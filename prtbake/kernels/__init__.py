"""Compiled SH kernels (numba), used by :func:`prtbake.sh.eval_sh` and :mod:`prtbake.rotation` when available.

numba is an optional dependency (the ``fast`` extra, ``pip install
'prtbake[fast]'``); without it every caller takes its numpy path, which
computes the same values (the tests hold both paths to one tolerance).  It
stays optional because numba caps numpy's version (numba 0.68: numpy < 2.6)
and brings llvmlite (about 40 MB); the numpy paths serve every numpy that
prtbake itself supports.

numba is imported only once the work asks for it (see :func:`compiled`),
never at ``import prtbake``: loading costs a process about 0.6 s of CPU
(:data:`LOAD_COST_S`), so small work stays on numpy.  Each kernel is compiled
on its first call for each argument type.  The compiled
code is cached on disk (numba's ``cache=True``): next to this file where that
is writable, else in numba's per-user cache folder (a read-only install);
where neither is writable the numpy paths are taken (compiling every
kernel anew in each process would cost seconds).

``PRTBAKE_KERNELS=numpy`` in the environment, or :func:`use` ("numpy"), makes
every caller take its numpy path; ``PRTBAKE_KERNELS=compiled`` (or
:func:`use` ("compiled")) loads the kernels on the first call that can use
them, whatever its size (the test suite runs both ways).
"""

from __future__ import annotations

import contextlib
import os
import threading

import numpy as np

__all__ = ["LOAD_COST_S", "compiled", "load", "use", "mode", "band_offset"]

_lock = threading.Lock()
_state: dict = {"mode": None, "module": None, "tried": False, "saved": 0.0}

_KERNELS = ("eval_sh_points", "rotation_bands", "rotation_one", "rotation_batch_matrices",
            "rotation_batch_blocks", "rotation_batch_apply")
#: Compiled first, so that the kernels calling them see compiled functions.
_HELPERS = ("_offset", "_scratch", "validate_one", "_scatter", "_load")


#: ``PRTBAKE_KERNELS`` as read at import: "compiled", "numpy" or "auto".
_ENV = os.environ.get("PRTBAKE_KERNELS", "").strip().lower()
_ENV = _ENV if _ENV in ("compiled", "numpy") else "auto"


def mode() -> str:
    """"auto", "compiled" or "numpy": what the callers use now (:func:`use`, else ``PRTBAKE_KERNELS``)."""
    return _state["mode"] or _ENV


@contextlib.contextmanager
def use(which: str):
    """Make the callers take ``which`` path inside the ``with`` block.

    "numpy": the numpy paths; "compiled": the kernels, loaded now; "auto":
    the rule of :func:`compiled`.  Process-wide (for tests and benchmarks that
    compare the paths in one run); "compiled" still falls back to numpy where
    numba is absent.
    """
    if which not in ("auto", "compiled", "numpy"):
        raise ValueError(f"kernels.use: which must be 'auto', 'compiled' or 'numpy', got {which!r}")
    before = _state["mode"]
    _state["mode"] = which
    if which == "compiled":
        load()
    try:
        yield
    finally:
        _state["mode"] = before


#: CPU seconds that loading the kernels costs a process: ``import numba``
#: (0.25 s) plus the first call's load of the cached machine code (0.34 s),
#: measured here with time.process_time.
LOAD_COST_S = 0.6


def compiled(saves_s: float = 0.0):
    """The module of compiled kernels, or None: then the caller takes its numpy path.

    None where numba is not installed or the numpy path is chosen (see
    :func:`use`).  Otherwise the kernels are loaded once the calls that
    asked for them would have saved, by their callers' estimate ``saves_s``
    (CPU seconds of numpy work the compiled kernel avoids), as much time as
    loading costs (:data:`LOAD_COST_S`): a process that evaluates a few
    thousand values, or turns one light, keeps the numpy paths and never pays
    for numba; one that evaluates 10⁸ values, or rotates 10⁵ times, loads.
    :func:`load` loads at once.
    """
    m = mode()
    if m == "numpy":
        return None
    if _state["tried"]:
        return _state["module"]
    if m == "compiled":
        return load()
    with _lock:
        _state["saved"] += saves_s
        if _state["saved"] < LOAD_COST_S:
            return None
    return load()


def load():
    """Load (import numba, find or compile the kernels) now; the module, or None without numba."""
    if mode() == "numpy":
        return None
    return _build_once(_state, _lock, _build)


def _build_once(state: dict, lock, build):
    """``build()``'s result, made by the first caller only (``state`` holds ``tried`` and ``module``, under
    ``lock``): a failed or absent build is remembered too, so no later call pays for it again."""
    with lock:
        if not state["tried"]:
            state["module"] = build()
            state["tried"] = True
    return state["module"]


def _build():
    try:
        import numba
    except ImportError:
        return None
    from . import _rotation_unrolled, _source, _unrolled

    # error_model="numpy": a float division by zero gives inf/nan instead of
    # raising, so the loops carry no per-element check and vectorise.
    try:
        jit = numba.njit(nogil=True, cache=True, error_model="numpy")
        for name in _HELPERS + _KERNELS:
            setattr(_source, name, jit(getattr(_source, name)))
        for name in _unrolled.__all__:
            setattr(_unrolled, name, jit(getattr(_unrolled, name)))
        for name in _rotation_unrolled.__all__:
            setattr(_rotation_unrolled, name, jit(getattr(_rotation_unrolled, name)))
    except RuntimeError:
        # numba found no writable cache location (next to the source, or a
        # per-user folder): compiling every kernel anew in each process costs
        # seconds, more than any one process gains, so take the numpy paths
        import importlib

        importlib.reload(_source)
        importlib.reload(_unrolled)
        importlib.reload(_rotation_unrolled)
        return None
    _source.unrolled = {int(name.rsplit("n", 1)[1]): getattr(_unrolled, name) for name in _unrolled.__all__}
    _source.rotation_unrolled = {int(name.rsplit("n", 1)[1]): getattr(_rotation_unrolled, name)
                                 for name in _rotation_unrolled.__all__}
    return _source


def band_offset(l: int) -> int:
    """Where band l's (2l+1)² block starts in the flat layout of the rotation kernels: Σ_{j<l} (2j+1)²."""
    return l * (2 * l - 1) * (2 * l + 1) // 3
