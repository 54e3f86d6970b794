"""Relighting: exit radiance per vertex as the SH double product T · L (B.19).

Transfer vectors and light coefficients both live in the SH frame
(``docs/conventions.md``) and the transfer already carries ρ/π, so the exit
radiance of vertex p in channel k is

    B_k(p) = Σ_i T_i(p) L_{i,k}            (grey transfer, shape (v, c))
    B_k(p) = Σ_i T_{k,i}(p) L_{i,k}        (coloured transfer, shape (v, 3, c)).

A rotation R turns the *lighting* (a light that came from d now comes from
R d): the coefficients become D(R) L with D from
:func:`prtbake.rotation.sh_rotation`; the probe image is never re-projected.
A batch of K rotations (an animation) is one matrix product over all of them.

Bands: the double product of a transfer with n_t bands and a light with n_l
bands only involves the first min(n_t, n_l)² coefficients of either (the
basis is orthonormal), so truncating the longer one to the shorter is
*exact* for the functions as given — but it means the lighting above the
transfer's bands (or the transfer above the light's) is ignored, which the
caller usually wants to know: :func:`relight` says so with a
:class:`BandMismatchWarning` (or raises, or stays silent: ``on_mismatch``).
"""

from __future__ import annotations

import math
import warnings

import numpy as np

from .errors import PrtbakeError

__all__ = [
    "BandMismatchWarning",
    "relight",
    "rotate_light",
    "relight_transfer",
    "parse_rotation",
    "rotation_matrix",
]

class BandMismatchWarning(UserWarning):
    """Transfer and lighting have different band counts; the longer was truncated."""


def _bands(c: int, name: str) -> int:
    n = math.isqrt(int(c))
    if n < 1 or n * n != c:
        raise ValueError(f"{name}: the coefficient axis has length {c}, not a square n_bands**2")
    return n


def _check_transfer(transfer) -> np.ndarray:
    t = np.asarray(transfer)
    if t.dtype not in (np.float32, np.float64):
        if t.dtype.kind in "iu" or t.dtype == np.float16:
            t = t.astype(np.float32 if t.dtype == np.float16 else np.float64)
        else:
            raise TypeError(f"transfer must be a float32 or float64 array, got dtype {t.dtype}")
    if t.ndim == 3 and t.shape[1] != 3:
        raise ValueError(f"coloured transfer must have shape (v, 3, c), got {t.shape}")
    if t.ndim not in (2, 3):
        raise ValueError(f"transfer must have shape (v, c) or (v, 3, c), got {t.shape}")
    _bands(t.shape[-1], "transfer")
    return t


def _check_light(light_coeffs) -> np.ndarray:
    a = np.asarray(light_coeffs)
    if a.dtype.kind not in "fiu":
        raise TypeError(f"light_coeffs must be a float array, got dtype {a.dtype}")
    a = a.astype(np.float64)
    if a.ndim == 1:
        a = np.repeat(a[:, None], 3, axis=1)
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"light_coeffs must have shape (c,) or (c, 3), got {np.shape(light_coeffs)}")
    _bands(a.shape[0], "light_coeffs")
    if not np.isfinite(a).all():
        raise ValueError("light_coeffs must be finite (found NaN or Inf)")
    return a


def _check_rotation(rotation) -> np.ndarray:
    R = np.asarray(rotation)
    if R.dtype.kind not in "fiu":
        raise TypeError(f"rotation must be a float array of rotation matrices, got dtype {R.dtype}")
    R = R.astype(np.float64)
    if R.shape[-2:] != (3, 3) or R.ndim not in (2, 3):
        raise ValueError(f"rotation must have shape (3, 3) or (K, 3, 3), got {R.shape}")
    return R


def rotate_light(light_coeffs, rotation) -> np.ndarray:
    """Coefficients of the lighting turned by ``rotation``: D(R) @ L.

    Parameters
    ----------
    light_coeffs : (c,) or (c, 3) float
        SH-frame light coefficients ((c,) is a grey light, repeated in RGB).
    rotation : (3, 3) or (K, 3, 3) float
        Rotation matrices in the SH frame.

    Returns
    -------
    (c, 3) or (K, c, 3) float64
    """
    from .rotation import sh_rotation

    L = _check_light(light_coeffs)
    R = _check_rotation(rotation)
    n = _bands(L.shape[0], "light_coeffs")
    D = sh_rotation(R, n)
    return D @ L


def relight(transfer, light_coeffs, rotation=None, *, on_mismatch: str = "warn") -> np.ndarray:
    """Exit radiance per vertex under (rotated) SH lighting, B = T · L (B.19).

    Parameters
    ----------
    transfer : (v, c) or (v, 3, c) float32 or float64
        Transfer vectors in the SH frame, ρ/π folded in (``docs/conventions.md``);
        (v, 3, c) is per colour channel.  A compressed transfer
        (:class:`prtbake.compress.CompressedTransfer`) relights itself.
    light_coeffs : (c', 3) or (c',) float
        Light coefficients in the SH frame, linear RGB ((c',) is grey).
    rotation : (3, 3) or (K, 3, 3) float, optional
        Turn the lighting by R (a light from d comes from R d) with
        :func:`prtbake.rotation.sh_rotation`; a stack of K rotations is
        relit in one matrix product.
    on_mismatch : {"warn", "ignore", "raise"}
        What to do when c ≠ c' (both are truncated to the smaller band count,
        which is exact for the double product; see the module docstring).

    Returns
    -------
    (v, 3) or, for K rotations, (K, v, 3) array, float32 when ``transfer``
    is float32 (the products are summed by BLAS in that precision: about
    1e-7 relative), else float64.

    >>> t = np.zeros((2, 4)); t[:, 0] = 1.0
    >>> relight(t, np.eye(4, 3)).tolist()
    [[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]]
    """
    if not isinstance(transfer, np.ndarray) and hasattr(transfer, "relight"):
        # a compressed transfer (prtbake.compress.CompressedTransfer) relights from its own form
        return transfer.relight(light_coeffs, rotation, on_mismatch=on_mismatch)
    T = _check_transfer(transfer)
    L = _check_light(light_coeffs)
    if on_mismatch not in ("warn", "ignore", "raise"):
        raise ValueError(f"on_mismatch must be 'warn', 'ignore' or 'raise', got {on_mismatch!r}")
    nt, nl = _bands(T.shape[-1], "transfer"), _bands(L.shape[0], "light_coeffs")
    n = min(nt, nl)
    if nt != nl:
        msg = (f"transfer has {nt} bands and the lighting {nl}: using the first {n} bands of both "
               f"(the {'lighting' if nl > nt else 'transfer'}'s bands {n}..{max(nt, nl) - 1} are ignored)")
        if on_mismatch == "raise":
            raise PrtbakeError(msg)
        if on_mismatch == "warn":
            warnings.warn(msg, BandMismatchWarning, stacklevel=2)
    c = n * n
    L = L[:c]
    if rotation is not None:
        L = rotate_light(L, rotation)  # (c, 3) or (K, c, 3)
    dtype = T.dtype
    batched = L.ndim == 3
    K = L.shape[0] if batched else 1
    Ls = L if batched else L[None]  # (K, c, 3)
    V = T.shape[0]
    if T.ndim == 2:
        Tc = T if T.shape[1] == c else T[:, :c]
        M = np.ascontiguousarray(Ls.transpose(1, 0, 2).reshape(c, 3 * K), dtype=dtype)
        out = _rows_matmul(Tc, M)  # (v, 3K)
    else:
        # one product over all three channels: (v, 3c) @ block-diagonal (3c, 3K)
        Tc = (T if T.shape[2] == c else T[:, :, :c]).reshape(V, 3 * c)
        M = np.zeros((3, c, K, 3), dtype=dtype)
        for k in range(3):
            M[k, :, :, k] = Ls[:, :, k].T
        out = _rows_matmul(Tc, M.reshape(3 * c, 3 * K))
    out = out.reshape(V, K, 3)
    return np.ascontiguousarray(out.transpose(1, 0, 2)) if batched else out[:, 0, :]


#: Rows per block of the threaded product (a block of grey float32 transfer at c = 16 is 16 MB).
_ROWS = 262144


def _rows_matmul(A: np.ndarray, M: np.ndarray) -> np.ndarray:
    """A (v, k) @ M (k, m) over blocks of rows in Python threads, BLAS held to one thread.

    The product is memory-bound (m is 3K, tiny): reading A once is the cost.
    OpenBLAS's own threads spin while they wait, and on a shared 2-core
    machine under load that made the plain ``A @ M`` 5× slower than a copy of
    A (spikes to 17×; measured with ``prtbake bench relight``), while one BLAS
    thread per Python thread degrades gracefully.  Blocks are fixed, so the
    result does not depend on the thread count.
    """
    from .parallel import one_blas_thread, thread_map

    V = A.shape[0]
    out = np.zeros((V, M.shape[1]), dtype=np.result_type(A.dtype, M.dtype))
    starts = range(0, V, _ROWS)

    def work(s):
        np.matmul(A[s:s + _ROWS], M, out=out[s:s + _ROWS])

    with one_blas_thread():
        for _ in thread_map(work, starts):
            pass
    return out


# ----------------------------------------------------------------------------
# transfer files
# ----------------------------------------------------------------------------
def relight_transfer(tf, light_coeffs, rotation=None, *, up: str | None = None,
                     on_mismatch: str = "warn") -> np.ndarray:
    """Relight a loaded transfer file after checking its meta against the lighting.

    Parameters
    ----------
    tf : prtbake.transfer.TransferFile
        From :func:`prtbake.transfer.load_transfer`.  Its meta is checked
        (:meth:`~prtbake.transfer.TransferFile.validate`: format, version,
        SH convention — the lighting is always in prtbake's convention —,
        n_bands against the array) and its up axis must be ``up``.
    light_coeffs, rotation, on_mismatch
        As :func:`relight` (bands are truncated to the smaller count, with a
        :class:`BandMismatchWarning`).
    up : {"y", "z"}, optional
        The up axis the lighting was made for.

    Returns
    -------
    (v, 3) or (K, v, 3), see :func:`relight`.

    Raises
    ------
    PrtbakeError
        On any mismatch, with a message naming it.
    """
    tf.validate()
    if up is not None:
        tf.check_up(up)
    if hasattr(tf, "relight"):  # a compressed transfer file (prtbake.compress) relights from its own form
        return tf.relight(light_coeffs, rotation, on_mismatch=on_mismatch)
    return relight(tf.transfer, light_coeffs, rotation, on_mismatch=on_mismatch)


# ----------------------------------------------------------------------------
# rotations from the command line
# ----------------------------------------------------------------------------
def rotation_matrix(yaw: float = 0.0, pitch: float = 0.0, roll: float = 0.0, *, degrees: bool = True) -> np.ndarray:
    """(3, 3) R = Rz(yaw) · Ry(pitch) · Rx(roll) in the SH frame (yaw turns about the up axis)."""
    from .rotation import yaw_pitch_roll_to_matrix

    a = np.array([yaw, pitch, roll], dtype=np.float64)
    if not np.isfinite(a).all():
        raise ValueError(f"rotation angles must be finite, got {a.tolist()}")
    if degrees:
        a = np.radians(a)
    return np.asarray(yaw_pitch_roll_to_matrix(*a), dtype=np.float64)


def parse_rotation(text: str, flag: str = "--rotate") -> np.ndarray:
    """Parse ``"YAW,PITCH,ROLL"`` (degrees; missing trailing values are 0) into a (3, 3) matrix.

    >>> parse_rotation("0").shape
    (3, 3)
    """
    parts = [p.strip() for p in str(text).split(",")]
    if not 1 <= len(parts) <= 3 or any(p == "" for p in parts):
        raise ValueError(f"{flag} must be YAW[,PITCH[,ROLL]] in degrees, got {text!r}")
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        raise ValueError(f"{flag} must be YAW[,PITCH[,ROLL]] in degrees, got {text!r}") from None
    if not all(math.isfinite(v) for v in vals):
        raise ValueError(f"{flag} angles must be finite, got {text!r}")
    vals += [0.0] * (3 - len(vals))
    return rotation_matrix(*vals)
