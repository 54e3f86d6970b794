"""Rotation of SH coefficients for one rotation or a batch: the public entry points.

:func:`sh_rotation` (the (n², n²) matrices), :func:`sh_rotation_blocks`
(their per-band blocks) and :func:`rotate` (D @ coeffs without forming D,
and B.37 for zonal input) validate the rotation, split reflections off and
dispatch to a method: the recurrence of :mod:`prtbake.rotation.ivanic` or
the Euler routes of :mod:`prtbake.rotation.euler`.  One plain matrix takes
a short path (Python-float validation, 2-D blocks); a batch of K runs in
chunks of :data:`CHUNK` rotations spread over threads, with no Python loop
over K.
"""

from __future__ import annotations

import warnings

import numpy as np

from .. import kernels, sh
from ..parallel import one_blas_thread, thread_count, thread_map
from ..validate import check_bands, check_finite, float_array
from .convert import ORTHO_TOL, rotation_rows, rows_det, rows_to_zyz
from .euler import KRIVANEK_TOL, fixed_blocks, krivanek_error, z_block, zyz_blocks
from .ivanic import BAND1_INDEX, ivanic_blocks, ivanic_table, kernel_table, single_ivanic, single_matrix

__all__ = ["METHODS", "CHUNK", "sh_rotation", "sh_rotation_blocks", "rotate"]

#: Every method name; "zonal" works through :func:`rotate` only (B.37 is not a matrix).
METHODS = ("ivanic", "zyz", "z", "krivanek", "zonal")

#: Rotations per chunk of the batched path: one band's scratch, 3(2l−1)(2l+1)
#: doubles per rotation, stays in L2 cache (measured best at n_bands ≤ 6;
#: higher bands take a quarter of it, see :func:`_chunk`).
CHUNK = 512


def _chunk(n: int) -> int:
    return CHUNK if n <= 6 else max(1, CHUNK // 4)


# ----------------------------------------------------------------------------
# the batch machinery
# ----------------------------------------------------------------------------
class _Batch:
    """Validated rotations in (9, K) row layout, reflections split off.

    ``T`` holds the proper part Q (R = sign · Q), ``sign`` is ±1 per rotation,
    ``angles`` the ZYZ angles of Q where the method needs them.
    """

    def __init__(self, R, n_bands, method, form, tol, krivanek_tol, on_excess):
        self.n = check_bands(n_bands)
        if method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {method!r}")
        if method == "zonal":
            raise ValueError("method 'zonal' rotates zonal coefficients only: use rotate(coeffs, R, method='zonal')")
        if on_excess not in ("raise", "warn"):
            raise ValueError(f"on_excess must be 'raise' or 'warn', got {on_excess!r}")
        self.method = method
        T, self.batched, angles = rotation_rows(R, form, tol)
        self.K = T.shape[1]
        det = rows_det(T)
        self.sign = np.where(det < 0, -1.0, 1.0)
        self.reflect = bool((det < 0).any())
        self.T = T * self.sign if self.reflect else T
        if method == "z":
            t = ORTHO_TOL[np.dtype(np.float64)] if tol is None else float(tol)
            off = np.abs(np.stack([self.T[2], self.T[5], self.T[6], self.T[7], self.T[8] - 1])).max(0)
            bad = ~(off <= max(t, 1e-12))
            if bad.any():
                k = int(np.flatnonzero(bad)[0])
                raise ValueError(f"method 'z' needs rotations about the z axis; R{f'[{k}]' if self.batched else ''} "
                                 f"is not one (off-axis entries up to {off[k]:.3g})")
            self.phi = np.arctan2(self.T[3], self.T[0])
        if method in ("zyz", "krivanek"):
            # angles as given (form='zyz') are used as they are; else read off Q
            self.angles = angles if angles is not None and not self.reflect else rows_to_zyz(self.T)
            fixed_blocks(self.n)
        if method == "krivanek":
            beta = self.angles[1]
            err = krivanek_error(beta, self.n)
            ktol = KRIVANEK_TOL if krivanek_tol is None else float(krivanek_tol)
            if err.size and err.max() > ktol:
                k = int(np.argmax(err))
                msg = (f"method 'krivanek': error bound {err[k]:.3g} > krivanek_tol {ktol:.3g} at n_bands={self.n} "
                       f"(y-angle {abs(beta[k]):.3g} rad{f' for R[{k}]' if self.batched else ''}); "
                       "rotate by less, use fewer bands, raise krivanek_tol or use method='ivanic'")
                if on_excess == "raise":
                    raise ValueError(msg)
                warnings.warn(msg, RuntimeWarning, stacklevel=4)
        if method == "ivanic":
            for l in range(2, self.n):
                ivanic_table(l, np.float64)

    def blocks(self, s: int, e: int, state: dict, errata: bool = False) -> list:
        """K-last blocks (2l+1, 2l+1, e−s) of rotations s:e (odd bands × sign)."""
        n, m = self.n, self.method
        if m == "ivanic":
            D1 = self.T[BAND1_INDEX, s:e].reshape(3, 3, e - s)
            blocks = ivanic_blocks(D1, n, errata, state)
        elif m == "z":
            blocks = [np.ones((1, 1, e - s))] + [z_block(self.phi[s:e], l) for l in range(1, n)]
        else:
            blocks = zyz_blocks(*(a[s:e] for a in self.angles), n, krivanek=m == "krivanek")
        if self.reflect:
            sg = self.sign[s:e]
            for l in range(1, n, 2):
                blocks[l] = blocks[l] * sg
        return blocks

    def run(self, process, n_threads) -> None:
        """Call ``process(s, e, state)`` over chunks; threads over groups of chunks.

        Each thread takes a contiguous group and keeps its own ``state`` dict
        (scratch reused from chunk to chunk); numpy releases the GIL.
        """
        ch = _chunk(self.n)
        spans = [(s, min(self.K, s + ch)) for s in range(0, self.K, ch)]
        threads = min(thread_count(n_threads), len(spans))

        def run(group):
            state: dict = {}
            for s, e in group:
                process(s, e, state)

        cut = np.linspace(0, len(spans), threads + 1).round().astype(int)
        with one_blas_thread():
            for _ in thread_map(run, [spans[cut[i]:cut[i + 1]] for i in range(threads)], threads):
                pass


# ----------------------------------------------------------------------------
# the compiled kernels (prtbake.kernels), where loaded
# ----------------------------------------------------------------------------
#: numpy CPU time the compiled kernels save: per single rotation (its ~10–30
#: µs of numpy calls, against ~1 µs) and per rotation of a batch (bench rotation).
_SAVES_ONE_S, _SAVES_BATCH_S = 1e-5, 2e-6


#: ORTHO_TOL by dtype character: one rotation's fast path looks it up per call
#: (float64 first, by the identity of its dtype, the commonest case).
_ORTHO_TOL_CHAR = {dt.char: t for dt, t in ORTHO_TOL.items()}
_F64 = np.dtype(np.float64)
_F64_TOL = _ORTHO_TOL_CHAR["d"]

#: One rotation's per-n_bands constants, by int n_bands: (n, the kernel's
#: table, the matrix's shape, the straight-line kernel of that n or None),
#: so that a call looks them up once.
_ONE: dict = {}


def _compiled_one(R, n_bands, tol):
    """(n², n²) matrix of one plain (3, 3) float R by the compiled kernel, or None (numpy path).

    Written for the call's own overhead (about as much as the arithmetic of
    a 5-band matrix): the checks are the cheapest that select the case, the
    per-n constants come from one dict lookup, and the kernel validates R
    itself.  At n_bands ≤ ``ROTATION_UNROLLED_MAX`` the kernel is the
    straight-line one of :mod:`prtbake.kernels._rotation_unrolled` (the same
    bits, half the time).  The output is allocated here, not in the kernel: numba's boxing
    of a returned array costs about twice numpy's allocation.
    """
    if type(R) is not np.ndarray or R.shape != (3, 3):
        return None
    dt = R.dtype
    t = _F64_TOL if dt is _F64 else _ORTHO_TOL_CHAR.get(dt.char)
    if t is None:
        return None
    ker = kernels.compiled(_SAVES_ONE_S)
    if ker is None:
        return None
    one = _ONE.get(n_bands) if type(n_bands) is int else None
    if one is None:
        n = check_bands(n_bands)
        one = (n, kernel_table(n), (n * n, n * n), ker.rotation_unrolled.get(n))
        if type(n_bands) is int:
            _ONE[n_bands] = one
    n, tab, shape, straight = one
    if tol is not None:
        t = float(tol)
    out = np.zeros(shape)
    code = ker.rotation_one(R, n, tab, t, out) if straight is None else straight(R, t, out)
    if code == 0.0:
        return out
    if code == 1.0:
        raise ValueError("R contains NaN or Inf")
    raise ValueError(f"R is not orthogonal: max|R R^T - I| = {code - 2.0:.3g} > tol {t:.3g}")


def _compiled_batch(b: _Batch):
    """(the compiled kernels, their table of the recurrence) for batch b, or None (numpy path)."""
    if b.method != "ivanic" or not b.batched or b.K == 0:
        return None
    ker = kernels.compiled(_SAVES_BATCH_S * b.K)
    if ker is None:
        return None
    return ker, kernel_table(b.n)


def _run_compiled(b: _Batch, fn, n_threads) -> None:
    """``fn(s, e)`` over chunks of rotations on threads (the kernels release the GIL)."""
    ch = 4096
    for _ in thread_map(lambda s: fn(s, min(b.K, s + ch)), range(0, b.K, ch), n_threads):
        pass


# ----------------------------------------------------------------------------
# public API
# ----------------------------------------------------------------------------
def sh_rotation(R, n_bands: int, method: str = "ivanic", *, form: str | None = None,
                tol: float | None = None, krivanek_tol: float | None = None,
                on_excess: str = "raise", n_threads: int | None = None,
                out: np.ndarray | None = None) -> np.ndarray:
    """SH rotation matrix D with eval_sh(R d) = D eval_sh(d) (block diagonal).

    Parameters
    ----------
    R : rotation(s): (3, 3) / (K, 3, 3) matrices, (4,) / (K, 4) quaternions
        (w, x, y, z), or another form (see ``form``, :func:`as_rotation_matrix`).
    n_bands : int
        Bands l < n_bands.
    method : {"ivanic", "zyz", "z", "krivanek"}
        See the :mod:`prtbake.rotation` docstring ("zonal" works through :func:`rotate`).
    form : {"matrix", "quat", "axis_angle", "zyz"}, optional
        How to read R; with "zyz" the "zyz" and "krivanek" methods use the
        angles as given.
    tol : float, optional
        Orthogonality tolerance on max|R Rᵀ − I| (default :data:`ORTHO_TOL`).
    krivanek_tol : float, optional
        Largest :func:`krivanek_error` allowed (default :data:`KRIVANEK_TOL`).
    on_excess : {"raise", "warn"}
        What "krivanek" does beyond ``krivanek_tol``: ValueError or a
        RuntimeWarning (then the approximate result is returned).
    n_threads : int, optional
        Threads over chunks of a batch; default all cores.
    out : (K, n², n²) float64 C-contiguous array, optional
        For a batch: written in full (zeros off the blocks) and returned.
        Reusing one buffer across calls saves the page faults of a fresh
        K · n⁴ · 8-byte array, which dominate at n_bands = 4 (see
        ``prtbake bench rotation``).

    Returns
    -------
    (n², n²) float64, or (K, n², n²) for a batch.  A batch takes
    K · n⁴ · 8 bytes (2 KiB per rotation at n_bands = 4, 32 KiB at 8):
    for large K prefer :func:`rotate` (chunked, never forms D) or
    :func:`sh_rotation_blocks` (K · Σ(2l+1)² values).

    >>> from prtbake.rotation import yaw_pitch_roll_to_matrix
    >>> D = sh_rotation(yaw_pitch_roll_to_matrix(0.3, 0.2, 0.1), 3)
    >>> D.shape, bool(np.allclose(D @ D.T, np.eye(9)))
    ((9, 9), True)
    >>> sh_rotation(np.stack([np.eye(3)] * 5), 2).shape
    (5, 4, 4)
    """
    D = _compiled_one(R, n_bands, tol) if method == "ivanic" and form is None and out is None else None
    if D is not None:
        return D
    plain = method == "ivanic" and form in (None, "matrix")
    one = single_matrix(R, tol) if plain else None
    if one is not None:
        n = check_bands(n_bands)
        out = np.zeros((n * n, n * n))
        for l, blk in enumerate(single_ivanic(*one, n)):
            out[l * l:(l + 1) ** 2, l * l:(l + 1) ** 2] = blk
        return out
    b = _Batch(R, n_bands, method, form, tol, krivanek_tol, on_excess)
    n, K = b.n, b.K
    c = n * n
    fast = _compiled_batch(b)
    if out is None:
        out = np.zeros((K, c, c))
    else:
        if not b.batched:
            raise ValueError("out is for a batch of rotations (K, 3, 3)")
        if not isinstance(out, np.ndarray) or out.dtype != np.float64:
            raise TypeError(f"out must be a float64 array, got {getattr(out, 'dtype', type(out).__name__)}")
        if out.shape != (K, c, c) or not out.flags.c_contiguous or not out.flags.writeable:
            raise ValueError(f"out must be a writeable C-contiguous ({K}, {c}, {c}) array, got {out.shape}")
        if c > 25 and fast is None:
            out[...] = 0  # the big-matrix path writes the blocks only
    if fast is not None:
        ker, tab = fast
        _run_compiled(b, lambda s, e: ker.rotation_batch_matrices(b.T[:, s:e], b.sign[s:e], n, tab, out[s:e]),
                      n_threads)
        return out

    def process(s, e, state):
        blocks = b.blocks(s, e, state)
        if c > 25:  # big matrices: write the blocks straight into the output
            for l, blk in enumerate(blocks):
                i = l * l
                out[s:e, i:i + 2 * l + 1, i:i + 2 * l + 1] = blk.transpose(2, 0, 1)
            return
        # small ones: assemble the chunk in a reused (k, c, c) buffer whose
        # off-block entries stay zero, then copy it out in one contiguous piece
        cb = state.get("cb")
        if cb is None:
            cb = state["cb"] = np.zeros((min(_chunk(n), K), c, c))
        for l, blk in enumerate(blocks):
            i = l * l
            cb[:e - s, i:i + 2 * l + 1, i:i + 2 * l + 1] = blk.transpose(2, 0, 1)
        out[s:e] = cb[:e - s]

    b.run(process, n_threads)
    return out if b.batched else out[0]


def sh_rotation_blocks(R, n_bands: int, method: str = "ivanic", *, form: str | None = None,
                       tol: float | None = None, krivanek_tol: float | None = None,
                       on_excess: str = "raise", n_threads: int | None = None) -> list:
    """Per-band blocks D_l of :func:`sh_rotation`, row/column index m + l.

    Parameters
    ----------
    R : rotation(s): (3, 3) / (K, 3, 3) matrices, (4,) / (K, 4) quaternions
        (w, x, y, z), or another form (see ``form``, :func:`as_rotation_matrix`).
    n_bands : int
        Bands l < n_bands.
    method : {"ivanic", "zyz", "z", "krivanek"}
        See the :mod:`prtbake.rotation` docstring ("zonal" works through :func:`rotate`).
    form : {"matrix", "quat", "axis_angle", "zyz"}, optional
        How to read R; with "zyz" the "zyz" and "krivanek" methods use the
        angles as given.
    tol : float, optional
        Orthogonality tolerance on max|R Rᵀ − I| (default :data:`ORTHO_TOL`).
    krivanek_tol : float, optional
        Largest :func:`krivanek_error` allowed (default :data:`KRIVANEK_TOL`).
    on_excess : {"raise", "warn"}
        What "krivanek" does beyond ``krivanek_tol``: ValueError or a
        RuntimeWarning (then the approximate result is returned).
    n_threads : int, optional
        Threads over chunks of a batch; default all cores.

    Returns
    -------
    list of n_bands float64 arrays, (2l+1, 2l+1) each, or (K, 2l+1, 2l+1)
    for a batch (84 values per rotation at n_bands = 4 instead of 256).

    >>> [b.shape for b in sh_rotation_blocks(np.eye(3), 3)]
    [(1, 1), (3, 3), (5, 5)]
    """
    one = single_matrix(R, tol) if method == "ivanic" and form in (None, "matrix") else None
    if one is not None:
        return single_ivanic(*one, check_bands(n_bands))
    b = _Batch(R, n_bands, method, form, tol, krivanek_tol, on_excess)
    fast = _compiled_batch(b)
    if fast is not None:
        ker, tab = fast
        flat = np.zeros((b.K, kernels.band_offset(b.n)))
        _run_compiled(b, lambda s, e: ker.rotation_batch_blocks(b.T[:, s:e], b.sign[s:e], b.n, tab, flat[s:e]),
                      n_threads)
        off = [kernels.band_offset(l) for l in range(b.n + 1)]
        return [flat[:, off[l]:off[l + 1]].reshape(b.K, 2 * l + 1, 2 * l + 1) for l in range(b.n)]
    out = [np.zeros((b.K, 2 * l + 1, 2 * l + 1)) for l in range(b.n)]

    def process(s, e, state):
        for l, blk in enumerate(b.blocks(s, e, state)):
            out[l][s:e] = blk.transpose(2, 0, 1)

    b.run(process, n_threads)
    return out if b.batched else [o[0] for o in out]


def rotate(coeffs, R, *, method: str = "ivanic", form: str | None = None, per_rotation: bool = False,
           tol: float | None = None, krivanek_tol: float | None = None, on_excess: str = "raise",
           zonal_tol: float = 1e-12, n_threads: int | None = None) -> np.ndarray:
    """Coefficients of the turned function ω ↦ f(Rᵀω), i.e. D(R) @ coeffs.

    Parameters
    ----------
    coeffs : (c,) or (c, C) float
        Coefficients (c = n_bands², C channels); with ``per_rotation`` one
        set per rotation, (K, c) or (K, c, C).
    R : one rotation or a batch of K, in any form :func:`sh_rotation` takes.
    method : {"ivanic", "zyz", "z", "krivanek", "zonal"}
        "zonal" (B.37) needs zonal input: every m ≠ 0 coefficient within
        ``zonal_tol`` × max|coeffs| of zero, else ValueError.
    per_rotation : bool
        False: the same coeffs for every rotation.  True: coeffs has a
        leading K axis matching the batch (a transfer vector per vertex).
    form, tol, krivanek_tol, on_excess, n_threads
        As for :func:`sh_rotation`.

    Returns
    -------
    float64: coeffs' shape for one rotation; (K,) + coeffs' shape for a batch
    (coeffs' shape with ``per_rotation``).  Batches go in chunks: no
    (K, c, c) matrix is ever formed.

    >>> from prtbake.rotation import axis_angle_to_matrix
    >>> f = np.zeros(4); f[2] = 1.0                   # f ∝ z: a lobe up
    >>> rotate(f, axis_angle_to_matrix([1, 0, 0], -np.pi / 2)).round(12).tolist()
    [0.0, 1.0, 0.0, 0.0]
    """
    a = float_array(coeffs, "coeffs").astype(np.float64)
    check_finite(a, "coeffs")
    if per_rotation:
        if a.ndim not in (2, 3):
            raise ValueError(f"coeffs with per_rotation=True must be (K, c) or (K, c, C), got {a.shape}")
        core = a.shape[1:]
    else:
        if a.ndim not in (1, 2):
            raise ValueError(f"coeffs must have shape (c,) or (c, C), got {a.shape}")
        core = a.shape
    n = sh.n_bands_of(core[0])
    if method == "zonal":
        return _rotate_zonal(a, R, n, form, tol, per_rotation, zonal_tol)
    plain = method == "ivanic" and form in (None, "matrix") and not per_rotation
    D = _compiled_one(R, n, tol) if plain and form is None else None
    if D is not None:
        return D @ a
    one = single_matrix(R, tol) if plain else None
    if one is not None:
        out = np.zeros(a.shape)
        for l, blk in enumerate(single_ivanic(*one, n)):
            out[l * l:(l + 1) ** 2] = blk @ a[l * l:(l + 1) ** 2]
        return out
    b = _Batch(R, n, method, form, tol, krivanek_tol, on_excess)
    if per_rotation and (not b.batched or b.K != a.shape[0]):
        raise ValueError(f"per_rotation=True needs a batch of R matching coeffs' {a.shape[0]} rows, "
                         f"got {f'{b.K} rotations' if b.batched else 'one rotation'}")
    out = np.zeros((b.K,) + core)
    fast = _compiled_batch(b)
    if fast is not None:
        ker, tab = fast
        f3 = a.reshape((a.shape[0] if per_rotation else 1, core[0], -1))
        o3 = out.reshape(b.K, core[0], -1)
        _run_compiled(b, lambda s, e: ker.rotation_batch_apply(b.T[:, s:e], b.sign[s:e], n, tab,
                                                                f3[s:e] if per_rotation else f3, per_rotation,
                                                                o3[s:e]), n_threads)
        return out

    def process(s, e, state):
        for l, blk in enumerate(b.blocks(s, e, state)):
            i, j = l * l, (l + 1) ** 2
            if per_rotation:
                out[s:e, i:j] = np.einsum("mnk,kn...->km...", blk, a[s:e, i:j])
            else:
                out[s:e, i:j] = np.einsum("mnk,n...->km...", blk, a[i:j])

    b.run(process, n_threads)
    return out if b.batched else out[0]


def _rotate_zonal(a, R, n, form, tol, per_rotation, zonal_tol):
    """B.37: g_l^m = √(4π/(2l+1)) f_l^0 y_l^m(R ẑ)."""
    T, batched, _ = rotation_rows(R, form, tol)
    K = T.shape[1]
    if per_rotation and (not batched or K != a.shape[0]):
        raise ValueError(f"per_rotation=True needs a batch of R matching coeffs' {a.shape[0]} rows")
    axis = 1 if per_rotation else 0
    m = np.concatenate([np.arange(-l, l + 1) for l in range(n)])
    rest = np.take(a, np.flatnonzero(m != 0), axis=axis)
    scale = max(float(np.abs(a).max()) if a.size else 0.0, np.finfo(np.float64).tiny)
    if rest.size and np.abs(rest).max() > zonal_tol * scale:
        raise ValueError(f"method 'zonal' needs zonal coefficients (all m != 0 zero); the largest m != 0 "
                         f"coefficient is {np.abs(rest).max():.3g} against max {scale:.3g}")
    # f(ω) = h(ω·ẑ) turned by any orthogonal R (det ±1) is h(ω·Rẑ): the pole
    # image is R's third column, renormalised against its last-ulp rounding
    d = T[[2, 5, 8]].T
    y = sh.eval_sh(d / np.linalg.norm(d, axis=1, keepdims=True), n)  # (K, c)
    l_of = sh.band_of_each(n)
    f0 = np.take(a, [l * (l + 1) for l in range(n)], axis=axis)  # ([K,] n[, C])
    cf = sh.convolution_factors(n)
    if per_rotation:
        z = f0 * (cf[:, None] if a.ndim == 3 else cf)
        g = y[:, :, None] * z[:, l_of] if a.ndim == 3 else y * z[:, l_of]
        return g
    z = f0 * (cf[:, None] if a.ndim == 2 else cf)
    g = y[:, :, None] * z[l_of][None] if a.ndim == 2 else y * z[l_of]
    return g if batched else g[0]
