"""Ivanic & Ruedenberg's recurrence for the rotation blocks of band l ≥ 2.

Band l is built from band 1 (R itself, permuted to the (y, z, x) order of
the real SH) and band l − 1 (J. Phys. Chem. 100, 6342, 1996, Tables 1 and 2,
with the 1998 errata and the one fix the errata still needs: see
:func:`ivanic_table`).  Two paths share the tables: :func:`ivanic_blocks`
runs a batch of K rotations in a K-last layout, a few numpy calls per band;
:func:`single_ivanic` runs one rotation with as few numpy calls as
possible, after :func:`single_matrix` has validated it with Python floats.
"""

from __future__ import annotations

import math

import numpy as np

from .convert import ORTHO_TOL

__all__ = ["BAND1_INDEX", "DENSE_UPTO", "ivanic_table", "kernel_table", "ivanic_band", "ivanic_blocks", "single_matrix",
           "single_ivanic"]

#: Bands up to this use the dense (2l+1) × 3(2l−1) row map of the recurrence
#: (one matrix product per band); above it the five sparse terms are cheaper
#: (O(l²) against O(l³) work per rotation and band).
DENSE_UPTO = 12

#: Band 1 is ∝ (y, z, x), so its block is D1[i, j] = R[p_i, p_j] with
#: p = (1, 2, 0).  These are the rows of the (9, K) layout T[3r + c] = R[r, c]
#: that give it, row-major: ``T[BAND1_INDEX].reshape(3, 3, K)``.
_P1 = (1, 2, 0)
BAND1_INDEX = np.array([3 * _P1[i] + _P1[j] for i in range(3) for j in range(3)])
_BAND1_LIST = [int(k) for k in BAND1_INDEX]


# ----------------------------------------------------------------------------
# Ivanic & Ruedenberg recurrence, vectorised over the batch (K last)
# ----------------------------------------------------------------------------
_table_cache: dict = {}


def ivanic_table(l: int, dtype, errata: bool = False):
    """Gather rows and coefficients of the recurrence for band l ≥ 2.

    Band l is  D^l[m, n] = Σ_t C_t[m, n] · P[r_t(m), n]  over five terms t
    (u·U, two halves of v·V, two of w·W; Tables 1–2 of Ivanic & Ruedenberg
    with the 1998 corrections), where P is the stack over i ∈ {−1, 0, 1} and
    a ∈ [−(l−1), l−1] of the helper ``iP^l_{a n}`` (row r = (i+1)(2l−1) + a +
    l − 1).  Every coefficient factors as f_t(m) · g(n), g(n) = 1/√((l+n)(l−n))
    for |n| < l and 1/√(2l(2l−1)) for |n| = l.

    ``errata=True`` uses V for m < 0 exactly as printed in the 1998 errata
    (√(1 − δ_{m,−1}) on the second term) — wrong; kept for the test that
    shows it.

    Returns ``(g, M, terms)``, cached per (l, dtype, errata): g (2l+1,) the
    column factors; M (2l+1, 3(2l−1)) the dense row map Σ_t f_t(m) [r = r_t(m)];
    terms the sparse form, a list of (lo, hi, rows, f) with rows of P and
    factors f (hi − lo, 1, 1) for the output rows lo:hi.
    """
    key = (l, np.dtype(dtype), errata)
    if key in _table_cache:
        return _table_cache[key]
    L = 2 * l - 1
    rows = np.zeros((5, 2 * l + 1), dtype=np.intp)
    f = np.zeros((5, 2 * l + 1), dtype=dtype)
    sq = lambda v: np.sqrt(np.asarray(v, dtype=dtype))  # noqa: E731

    def put(t, m, i, a, c):
        rows[t, m + l] = (i + 1) * L + a + l - 1
        f[t, m + l] = c

    for m in range(-l, l + 1):
        am = abs(m)
        d0 = 1 if m == 0 else 0
        fu = sq((l + m) * (l - m))
        fv = 0.5 * sq((1 + d0) * (l + am - 1) * (l + am)) * (1 - 2 * d0)
        fw = -0.5 * sq(max(0, (l - am - 1) * (l - am))) * (1 - d0)
        if am < l:
            put(0, m, 0, m, fu)
        if m == 0:
            put(1, m, 1, 1, fv)
            put(2, m, -1, -1, fv)
        elif m > 0:
            d1 = 1 if m == 1 else 0
            put(1, m, 1, m - 1, fv * sq(1 + d1))
            put(2, m, -1, -m + 1, -fv * (1 - d1))
        else:
            d1 = 1 if m == -1 else 0
            put(1, m, 1, m + 1, fv * (1 - d1))
            put(2, m, -1, -m - 1, fv * (sq(1 - d1) if errata else sq(1 + d1)))
        if 0 < am < l - 1:
            if m > 0:
                put(3, m, 1, m + 1, fw)
                put(4, m, -1, -m - 1, fw)
            else:
                put(3, m, 1, m - 1, fw)
                put(4, m, -1, -m + 1, -fw)
    n = np.arange(-l, l + 1)
    den = np.where(np.abs(n) < l, (l + n) * (l - n), 2 * l * (2 * l - 1))
    g = 1 / sq(den)
    # dense row map M[m, r] = Σ_t f_t(m) [r = r_t(m)] for the small bands (one
    # BLAS call), and the sparse term list (five gathers) for the large ones
    M = np.zeros((2 * l + 1, 3 * L), dtype=dtype)
    terms = []
    for t in range(5):
        nz = np.flatnonzero(f[t] != 0)
        if nz.size == 0:
            continue
        np.add.at(M, (nz, rows[t, nz]), f[t, nz])
        lo, hi = int(nz[0]), int(nz[-1]) + 1
        terms.append((lo, hi, rows[t, lo:hi].copy(), f[t, lo:hi, None, None].copy()))
    tab = (g, M, terms)
    _table_cache[key] = tab
    return tab


_kernel_tables: dict = {}


def kernel_table(n: int) -> np.ndarray:
    """(11 n²,) float64: :func:`ivanic_table`'s terms of bands 2 … n−1 packed for the compiled kernel.

    Band l's part starts at 11 l² (Σ_{j<l} 11(2j+1)) and holds, for its 2l+1
    output rows m, the P row of each of the five terms (5, 2l+1; as floats,
    exact), their factors f (5, 2l+1; 0 where a term is absent) and the
    column factors g (2l+1,): ``prtbake.kernels._source.rotation_bands``.
    """
    if n not in _kernel_tables:
        tab = np.zeros(11 * n * n)
        for l in range(2, n):
            w, tb = 2 * l + 1, 11 * l * l
            g, _, terms = ivanic_table(l, np.float64)
            for t, (lo, hi, rows, f) in enumerate(terms):
                tab[tb + t * w + lo:tb + t * w + hi] = rows
                tab[tb + 5 * w + t * w + lo:tb + 5 * w + t * w + hi] = f[:, 0, 0]
            tab[tb + 10 * w:tb + 11 * w] = g
        _kernel_tables[n] = tab
    return _kernel_tables[n]


def ivanic_band(D1: np.ndarray, prevT: np.ndarray, l: int, errata: bool = False,
                 work: tuple | None = None) -> np.ndarray:
    """Band l from band 1 and band l−1, in transposed K-last layout.

    D1 : (3, 3, k) band-1 blocks; prevT : (2l−1, 2l−1, k) band l−1 stored
    transposed, prevT[n, a] = D^{l−1}[a, n].  Returns D^l transposed,
    (2l+1, 2l+1, k) with [n, m] = D^l[m, n].  The transposed layout makes
    every operand contiguous: the helper P is built per column n, and the
    row map M acts on it as a matrix product per n.  ``work`` = (pt, out):
    preallocated (2l+1, 3(2l−1), k) and (2l+1, 2l+1, k) arrays of the dtype,
    reused across chunks (both fully overwritten).
    """
    dtype = prevT.dtype
    k = prevT.shape[-1]
    L, w = 2 * l - 1, 2 * l + 1
    g, M, terms = ivanic_table(l, dtype, errata)
    if work is None:
        pt, out = np.zeros((w, 3 * L, k), dtype=dtype), np.zeros((w, w, k), dtype=dtype)
    else:
        pt, out = work
    p4 = pt.reshape(w, 3, L, k)
    # iP^l_{a n} = R1[i, 0] D[a, n] for |n| < l; the edge columns n = ±l mix
    # R1[i, ±1] with D[a, ±(l−1)].  The column factor g(n) is folded in here.
    d1g = D1[:, 1, None, :] * g[None, 1:-1, None]  # (3, L, k): [i, n]
    np.multiply(d1g.transpose(1, 0, 2)[:, :, None, :], prevT[:, None, :, :], out=p4[1:-1])
    r1p, r1m = D1[:, 2, None, :] * g[-1], D1[:, 0, None, :] * g[-1]
    first, last = prevT[None, 0], prevT[None, -1]
    np.multiply(r1p, last, out=p4[-1])
    p4[-1] -= r1m * first
    np.multiply(r1p, first, out=p4[0])
    p4[0] += r1m * last
    if l <= DENSE_UPTO:
        np.matmul(M, pt, out=out)
    else:
        out[...] = 0
        for lo, hi, rows, f in terms:
            out[:, lo:hi] += f[None, :, :, 0] * pt[:, rows]
    return out


def ivanic_blocks(D1: np.ndarray, n: int, errata: bool = False, state: dict | None = None) -> list:
    """Per-band blocks (2l+1, 2l+1, k) from the band-1 blocks D1 (3, 3, k).

    ``state``: a dict keeping scratch arrays between calls with the same k;
    the returned blocks (transposed views of them) live in it, so use them
    before the next call.
    """
    k = D1.shape[-1]
    blocks = [np.ones((1, 1, k), dtype=D1.dtype)]
    if n > 1:
        blocks.append(D1)
    prevT = D1.transpose(1, 0, 2)
    for l in range(2, n):
        work = None
        if state is not None:
            key = ("ivanic", l, k, D1.dtype)
            work = state.get(key)
            if work is None:
                w = 2 * l + 1
                work = state[key] = (np.zeros((w, 3 * (w - 2), k), D1.dtype), np.zeros((w, w, k), D1.dtype))
        prevT = ivanic_band(D1, prevT, l, errata, work)
        blocks.append(prevT.transpose(1, 0, 2))
    return blocks


# ----------------------------------------------------------------------------
# one rotation: the same recurrence with as few numpy calls as possible
# ----------------------------------------------------------------------------
_single_cache: dict = {}


def _single_table(l: int):
    """(idx, coef, M) of band l for one rotation.

    The helper P of :func:`ivanic_band` is ``D1 @ Q`` with Q[j, a, n] a
    signed, g-scaled gather of D^{l−1}: j = centre column for |n| < l, and
    the (+1, −1) columns at the edges n = ±l.  Then D^l = M @ P.
    """
    if l not in _single_cache:
        L, w = 2 * l - 1, 2 * l + 1
        g, M, _ = ivanic_table(l, np.float64)
        a = np.arange(L) * L
        idx = np.zeros((3, L, w), dtype=np.intp)
        coef = np.zeros((3, L, w))
        for n in range(1, w - 1):
            idx[1, :, n], coef[1, :, n] = a + n - 1, g[n]
        idx[2, :, -1], coef[2, :, -1] = a + L - 1, g[-1]
        idx[2, :, 0], coef[2, :, 0] = a, g[-1]
        idx[0, :, -1], coef[0, :, -1] = a, -g[-1]
        idx[0, :, 0], coef[0, :, 0] = a + L - 1, g[-1]
        _single_cache[l] = (idx.reshape(3, L * w), coef.reshape(3, L * w), M)
    return _single_cache[l]


def single_matrix(R, tol):
    """One plain (3, 3) rotation validated with Python floats → (9 floats, det sign).

    None when R is anything else (then the general path validates it).
    """
    a = R if isinstance(R, np.ndarray) else None
    if a is None or a.shape != (3, 3) or a.dtype not in (np.float64, np.float32):
        return None
    r = a.ravel().tolist()
    if not all(map(math.isfinite, r)):
        raise ValueError("R contains NaN or Inf")
    t = ORTHO_TOL[a.dtype] if tol is None else float(tol)
    err = 0.0
    for i in range(3):
        for j in range(i, 3):
            gij = r[3 * i] * r[3 * j] + r[3 * i + 1] * r[3 * j + 1] + r[3 * i + 2] * r[3 * j + 2]
            err = max(err, abs(gij - (i == j)))
    if not err <= t:
        raise ValueError(f"R is not orthogonal: max|R R^T - I| = {err:.3g} > tol {t:.3g}")
    det = (r[0] * (r[4] * r[8] - r[5] * r[7]) - r[1] * (r[3] * r[8] - r[5] * r[6])
           + r[2] * (r[3] * r[7] - r[4] * r[6]))
    if det < 0:
        return [-x for x in r], -1.0
    return r, 1.0


def single_ivanic(r: list, sign: float, n: int) -> list:
    """Blocks (2l+1, 2l+1) of one proper rotation r (9 floats), odd bands × sign."""
    D1 = np.array([r[k] for k in _BAND1_LIST]).reshape(3, 3)
    blocks = [np.ones((1, 1)), D1 * sign if sign < 0 else D1][:n]
    prev = D1
    for l in range(2, n):
        idx, coef, M = _single_table(l)
        Q = prev.ravel()[idx]
        Q *= coef
        pt = (D1 @ Q).reshape(3 * (2 * l - 1), 2 * l + 1)
        if l <= DENSE_UPTO:
            prev = M @ pt
        else:  # the five sparse terms: O(l²) instead of the dense O(l³)
            prev = np.zeros((2 * l + 1, 2 * l + 1))
            for lo, hi, rows, f in ivanic_table(l, np.float64)[2]:
                prev[lo:hi] += f[:, :, 0] * pt[rows]
        blocks.append(-prev if (sign < 0 and l % 2) else prev)
    return blocks


