"""Reading a plain OBJ (``v x y z`` and triangle ``f a b c`` records, comments) in a few whole-file passes.

:func:`read_plain_obj` finds the lines by their first two bytes with numpy
instead of a Python loop over every line, and hands all ``v`` numbers and all
``f`` numbers to numpy's C text parser in one call each.  It reads the same
tokens, in the same order, with the same parser as the line-by-line reader in
:mod:`prtbake.mesh` (which it stands in for on ASCII text with ``\\n`` line
breaks), so the arrays are equal bit for bit; on the 35k-vertex bunny it takes
about a third of that reader's time (docs/kernels.md).
"""

from __future__ import annotations

import warnings

import numpy as np

__all__ = ["NOT_PLAIN", "UNKNOWN", "read_plain_obj"]

#: the file holds a record other than ``v`` and triangle ``f`` (trimesh reads it)
NOT_PLAIN = "not plain"
#: bytes this reader leaves to the line-by-line reader (not ASCII, a line break other than ``\n``, a control byte)
UNKNOWN = "unknown"

_NL, _SPACE, _HASH, _SLASH = 10, 32, 35, 47
_V, _F = ord("v"), ord("f")


def _tokens(b: np.ndarray) -> int:
    """The number of space- or newline-separated tokens in the byte array ``b``."""
    word = (b != _SPACE) & (b != _NL)
    return int(np.count_nonzero(word[1:] & ~word[:-1])) + int(word[:1].sum())


def read_plain_obj(data: bytes):
    """The ``v`` records and ``f`` triangles of a plain OBJ file's bytes.

    Parameters
    ----------
    data : bytes
        The whole file.

    Returns
    -------
    (records, faces) : ((n, 3) float64, (m, 3) int64)
        Every ``v`` record in file order and every face with its 1-based
        indices as written; or :data:`NOT_PLAIN` when a line is neither a
        ``v``/``f`` record (starting with ``"v "``/``"f "``), a comment nor
        blank, when no ``f`` record exists, an ``f`` token holds ``/``, the
        ``v`` or ``f`` numbers do not come to three a record, or a number
        does not parse; or :data:`UNKNOWN` when ``data`` holds a byte
        outside printable ASCII and ``\\n``.

    >>> read_plain_obj(b"# tri\\nv 0 0 0\\nv 1 0 0\\nv 0 1 0\\nf 1 2 3\\n")[1]
    array([[1, 2, 3]])
    >>> read_plain_obj(b"v 0 0 0\\nvt 0 0\\n")
    'not plain'
    """
    arr = np.frombuffer(data, dtype=np.uint8)
    if ((arr < _SPACE) & (arr != _NL)).any() or (arr > 126).any():
        return UNKNOWN
    n = len(arr)
    nl = np.flatnonzero(arr == _NL)
    starts = np.concatenate(([0], nl + 1))
    lens = np.concatenate((nl, [n])) - starts
    del nl
    # a line's first two bytes, or a newline past its end (never "v " or "f ")
    c0 = np.where(lens > 0, arr[np.minimum(starts, n - 1)], _NL) if n else np.full(len(starts), _NL, np.uint8)
    c1 = np.where(lens > 1, arr[np.minimum(starts + 1, n - 1)], _NL) if n else c0
    is_v = (c0 == _V) & (c1 == _SPACE)
    is_f = (c0 == _F) & (c1 == _SPACE)
    del c0, c1
    if not is_f.any():
        return NOT_PLAIN
    for k in np.flatnonzero(~(is_v | is_f)):  # any other line must be blank or a comment
        rest = data[starts[k]:starts[k] + lens[k]].lstrip(b" ")
        if rest and rest[0] != _HASH:
            return NOT_PLAIN
    bodies = []
    for is_r in (is_v, is_f):
        # the bytes of these lines, each with its newline; the record letter blanked (it is no number)
        body = arr[np.repeat(is_r, lens + 1)[:n]]
        width = lens[is_r] + 1
        body[np.cumsum(width) - width] = _SPACE
        bodies.append(body)
    v_body, f_body = bodies
    n_v, n_f = int(is_v.sum()), int(is_f.sum())
    if (f_body == _SLASH).any() or _tokens(v_body) != 3 * n_v or _tokens(f_body) != 3 * n_f:
        return NOT_PLAIN
    with warnings.catch_warnings():
        # numpy's C text parser; it warns and stops at a token that is not a number
        warnings.simplefilter("error")
        try:
            records = np.fromstring(v_body.tobytes(), dtype=np.float64, sep=" ").reshape(-1, 3)
            faces = np.fromstring(f_body.tobytes(), dtype=np.int64, sep=" ").reshape(-1, 3)
        except (ValueError, DeprecationWarning):
            return NOT_PLAIN
    if len(records) != n_v or len(faces) != n_f:
        return NOT_PLAIN
    return records, faces
