"""The compiled kernels' source: plain Python over numpy arrays, compiled by numba in :mod:`prtbake.kernels`.

Nothing here imports numba, so this module imports (and its functions even
run, slowly) without the ``fast`` extra; :func:`prtbake.kernels.compiled`
compiles every function below with ``numba.njit(nogil=True)`` and swaps the
compiled helpers into this module's namespace before their callers compile,
so that the callers call compiled code.

Each kernel computes exactly what its numpy counterpart computes, with the
same roundings where the order is free to choose (see each docstring), and
with float64 arithmetic throughout.  No fast-math: LLVM then neither
reassociates nor fuses a multiply and an add into one rounding, so a kernel's
result does not depend on the CPU's FMA or vector width.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["TILE", "eval_sh_points", "rotation_bands", "rotation_one", "rotation_batch_matrices",
           "rotation_batch_blocks", "rotation_batch_apply"]


# ----------------------------------------------------------------------------
# real SH basis values (prtbake.sh.eval_sh's fast path)
# ----------------------------------------------------------------------------
#: Points per tile of :func:`eval_sh_points`: the recurrence runs on a tile at
#: once, its innermost loop over the tile's points, which LLVM turns into
#: vector instructions (a compile-time constant, so the loop is unrolled).
TILE = 64


def eval_sh_points(xyz, n, sect, a, ab, tol, out):
    """Fill out (k, n²) with y_i of the k rows of xyz (k, 3); returns −1, or the first non-unit row.

    The normalised recurrence of ``prtbake.sh._legendre_rows`` (P̄_l^m =
    a z P̄_{l−1}^m − ab P̄_{l−2}^m, seeds ``sect``) and the azimuth powers by
    doubling of ``_azimuth_rows`` (Re/Im (x + iy)^m), in the same order of
    operations: for float64 input the values are those of the numpy path up
    to the renormalisation's last bit.  ``a`` and ``ab`` are the (n, n)
    tables a[l, m] and a[l, m]·b[l, m].  A row is rejected when
    |x² + y² + z² − 1| > tol (NaN included).  float32 input is computed in
    float64 and rounded once on the way out.  Points go in tiles of
    :data:`TILE`; a short last tile is padded with the pole (0, 0, 1).
    """
    k = xyz.shape[0]
    G = TILE
    P = np.zeros((n * (n + 1) // 2, G))
    re = np.zeros((max(n - 1, 1), G))
    im = np.zeros((max(n - 1, 1), G))
    X = np.zeros((3, G))
    c = n * n
    Y = np.zeros((c, G))
    for p0 in range(0, k, G):
        cnt = min(G, k - p0)
        for g in range(cnt):
            X[0, g] = xyz[p0 + g, 0]
            X[1, g] = xyz[p0 + g, 1]
            X[2, g] = xyz[p0 + g, 2]
        for g in range(cnt, G):
            X[0, g] = 0.0
            X[1, g] = 0.0
            X[2, g] = 1.0
        bad = False
        for g in range(G):
            r2 = X[0, g] * X[0, g] + X[1, g] * X[1, g] + X[2, g] * X[2, g]
            bad |= not abs(r2 - 1.0) <= tol
            r = math.sqrt(r2)
            X[0, g] = X[0, g] / r
            X[1, g] = X[1, g] / r
            X[2, g] = X[2, g] / r
        if bad:
            for g in range(cnt):
                x = np.float64(xyz[p0 + g, 0])
                y = np.float64(xyz[p0 + g, 1])
                z = np.float64(xyz[p0 + g, 2])
                if not abs(x * x + y * y + z * z - 1.0) <= tol:
                    return p0 + g
        # Re/Im w^(j+1), w = x + iy, by doubling: w^(s+j) = w^j · w^s
        if n > 1:
            for g in range(G):
                re[0, g] = X[0, g]
                im[0, g] = X[1, g]
            s = 1
            while s < n - 1:
                t = min(s, n - 1 - s)
                for j in range(t):
                    for g in range(G):
                        re[s + j, g] = re[j, g] * re[s - 1, g] - im[j, g] * im[s - 1, g]
                        im[s + j, g] = re[j, g] * im[s - 1, g] + im[j, g] * re[s - 1, g]
                s += t
        for g in range(G):
            P[0, g] = sect[0]
        for l in range(1, n):
            o = l * (l + 1) // 2
            for m in range(l):
                al = a[l, m]
                if m < l - 1:
                    abl = ab[l, m]
                    for g in range(G):
                        P[o + m, g] = P[o - l + m, g] * X[2, g] * al - P[o - 2 * l + 1 + m, g] * abl
                else:
                    for g in range(G):
                        P[o + m, g] = P[o - l + m, g] * X[2, g] * al
            for g in range(G):
                P[o + l, g] = sect[l]
        for l in range(n):
            o = l * (l + 1) // 2
            c0 = l * (l + 1)
            for g in range(G):
                Y[c0, g] = P[o, g]
            for m in range(1, l + 1):
                for g in range(G):
                    Y[c0 + m, g] = re[m - 1, g] * P[o + m, g]
                    Y[c0 - m, g] = im[m - 1, g] * P[o + m, g]
        for g in range(cnt):
            for i in range(c):
                out[p0 + g, i] = Y[i, g]
    return -1


# ----------------------------------------------------------------------------
# SH rotation matrices (prtbake.rotation's "ivanic" method)
# ----------------------------------------------------------------------------
def rotation_bands(r, sign, n, tab, buf, P, rows, fs):
    """Blocks of bands 0 … n−1 of the proper rotation r (9,), odd bands × sign, into flat buf.

    Band l's block D^l[m, n'] (row/column m + l) is at buf[o_l +
    (m + l)(2l+1) + n' + l], o_l = Σ_{j<l} (2j+1)² = l(2l−1)(2l+1)/3.
    Ivanic & Ruedenberg's recurrence exactly as the numpy path runs it
    (``prtbake.rotation.ivanic.ivanic_band``): the helper P[(i, a), n'] of
    band 1's row i against band l−1's row a, with the column factor g(n')
    folded in, then D^l[m, n'] = Σ_t f_t(m) P[row_t(m), n'] over the five
    terms u, v (two), w (two).  tab packs row_t, f_t and g of every band
    (``prtbake.rotation.ivanic.kernel_table``).
    """
    # band 0 and band 1: D1[i, j] = R[p_i, p_j], p = (1, 2, 0) (real SH band 1 ∝ (y, z, x))
    buf[0] = 1.0
    if n < 2:
        return
    for i in range(3):
        pi = (i + 1) % 3
        for j in range(3):
            pj = (j + 1) % 3
            buf[1 + 3 * i + j] = r[3 * pi + pj]
    for l in range(2, n):
        L = 2 * l - 1  # width of band l−1
        w = 2 * l + 1
        o = _offset(l)
        po = _offset(l - 1)
        tb = 11 * l * l  # band l's part of tab: rows (5, w), f (5, w), g (w)
        g = tab[tb + 10 * w:tb + 11 * w]
        g0 = g[0]
        gl = g[w - 1]
        for i3 in range(3):
            r1 = 1 + 3 * i3  # band 1's row i = i3 − 1: columns −1, 0, +1
            cm = buf[r1]
            c0 = buf[r1 + 1]
            cp = buf[r1 + 2]
            for a in range(L):
                prev = buf[po + a * L:po + (a + 1) * L]  # band l−1's row a
                pr = P[(i3 * L + a) * w:(i3 * L + a + 1) * w]
                for nn in range(1, w - 1):
                    pr[nn] = c0 * g[nn] * prev[nn - 1]
                pr[w - 1] = (cp * prev[L - 1] - cm * prev[0]) * gl
                pr[0] = (cp * prev[0] + cm * prev[L - 1]) * g0
        for mi in range(w):
            nt = 0
            for t in range(5):
                f = tab[tb + 5 * w + t * w + mi]
                if f != 0.0:
                    rows[nt] = int(tab[tb + t * w + mi]) * w
                    fs[nt] = f
                    nt += 1
            # each entry summed in a register, terms in table order from 0.0:
            # the sums of the numpy path.  A row has two to five terms; each
            # count is spelled out, so that its loop over the row's columns
            # carries no inner loop over the terms.
            d = buf[o + mi * w:o + (mi + 1) * w]
            if nt == 5:
                f0, f1, f2, f3, f4 = fs[0], fs[1], fs[2], fs[3], fs[4]
                p0, p1, p2, p3, p4 = rows[0], rows[1], rows[2], rows[3], rows[4]
                for nn in range(w):
                    d[nn] = ((((0.0 + f0 * P[p0 + nn]) + f1 * P[p1 + nn]) + f2 * P[p2 + nn])
                             + f3 * P[p3 + nn]) + f4 * P[p4 + nn]
            elif nt == 3:
                f0, f1, f2 = fs[0], fs[1], fs[2]
                p0, p1, p2 = rows[0], rows[1], rows[2]
                for nn in range(w):
                    d[nn] = ((0.0 + f0 * P[p0 + nn]) + f1 * P[p1 + nn]) + f2 * P[p2 + nn]
            elif nt == 4:
                f0, f1, f2, f3 = fs[0], fs[1], fs[2], fs[3]
                p0, p1, p2, p3 = rows[0], rows[1], rows[2], rows[3]
                for nn in range(w):
                    d[nn] = (((0.0 + f0 * P[p0 + nn]) + f1 * P[p1 + nn]) + f2 * P[p2 + nn]) + f3 * P[p3 + nn]
            elif nt == 2:
                f0, f1 = fs[0], fs[1]
                p0, p1 = rows[0], rows[1]
                for nn in range(w):
                    d[nn] = (0.0 + f0 * P[p0 + nn]) + f1 * P[p1 + nn]
            else:
                for nn in range(w):
                    acc = 0.0
                    for t in range(nt):
                        acc += fs[t] * P[rows[t] + nn]
                    d[nn] = acc
    if sign < 0:
        for l in range(1, n, 2):
            for t in range(_offset(l), _offset(l + 1)):
                buf[t] = -buf[t]


def _scratch(n):
    """:func:`rotation_bands`' scratch at n bands, allocated once per call of a kernel rather than per rotation.

    P (the largest band's helper, 3 (2n−3)(2n−1) doubles), and a row's term
    rows and factors (5 each); every entry is written before it is read.
    """
    return np.empty(max(1, 3 * (2 * n - 3) * (2 * n - 1))), np.empty(5, dtype=np.int64), np.empty(5)


def _offset(l):
    """Start of band l's block in the flat layout, Σ_{j<l} (2j+1)²."""
    return l * (2 * l - 1) * (2 * l + 1) // 3


def rotation_one(R, n, tab, tol, out):
    """One (3, 3) rotation R into its (n², n²) matrix out (the blocks; out's zeros are the caller's); the error code.

    Validates first, as ``prtbake.rotation.ivanic.single_matrix`` does: 1.0
    when an entry is NaN or Inf, 2.0 + max|R Rᵀ − I| when that exceeds tol,
    else 0.0 (and out is written).  A reflection (det < 0) is −Q with Q
    proper, and D_l(−Q) = (−1)^l D_l(Q).
    """
    r = np.empty(9)
    code, sign = validate_one(R, tol, r)
    if code != 0.0:
        return code
    buf = np.empty(_offset(n))
    P, rows, fs = _scratch(n)
    rotation_bands(r, sign, n, tab, buf, P, rows, fs)
    _scatter(buf, n, out)
    return 0.0


def validate_one(R, tol, r):
    """(error code, sign) of the (3, 3) R, its proper part Q (R = sign · Q) into r (9,), row-major.

    The code is 0.0, or 1.0 when an entry is NaN or Inf (r then not all
    written), or 2.0 + max|R Rᵀ − I| when that exceeds tol.
    """
    for i in range(3):
        for j in range(3):
            v = np.float64(R[i, j])
            if not math.isfinite(v):
                return 1.0, 1.0
            r[3 * i + j] = v
    err = 0.0
    for i in range(3):
        for j in range(i, 3):
            g = r[3 * i] * r[3 * j] + r[3 * i + 1] * r[3 * j + 1] + r[3 * i + 2] * r[3 * j + 2]
            e = abs(g - (1.0 if i == j else 0.0))
            if e > err:
                err = e
    if not err <= tol:
        return 2.0 + err, 1.0
    det = (r[0] * (r[4] * r[8] - r[5] * r[7]) - r[1] * (r[3] * r[8] - r[5] * r[6])
           + r[2] * (r[3] * r[7] - r[4] * r[6]))
    if det < 0:
        for t in range(9):
            r[t] = -r[t]
        return 0.0, -1.0
    return 0.0, 1.0


def _scatter(buf, n, out):
    """The flat blocks buf of n bands onto the diagonal of out (n², n²)."""
    for l in range(n):
        w = 2 * l + 1
        base = l * l
        o = _offset(l)
        for i in range(w):
            for j in range(w):
                out[base + i, base + j] = buf[o + i * w + j]


def _load(T, sign, k, r):
    """Rotation k of the (9, K) rows T into r (9,); its sign."""
    for t in range(9):
        r[t] = T[t, k]
    return sign[k]


def rotation_batch_matrices(T, sign, n, tab, out):
    """Rotations T (9, K) (rows of proper rotations), sign (K,) ±1, into out (K, n², n²).

    Every entry is written (zeros off the blocks).
    """
    K = T.shape[1]
    r = np.zeros(9)
    buf = np.zeros(_offset(n))
    P, rows, fs = _scratch(n)
    for k in range(K):
        rotation_bands(r, _load(T, sign, k, r), n, tab, buf, P, rows, fs)
        out[k] = 0.0  # here, while out[k] is in cache, not as a pass of its own
        _scatter(buf, n, out[k])


def rotation_batch_blocks(T, sign, n, tab, out):
    """As :func:`rotation_batch_matrices`, into out (K, Σ(2l+1)²): the flat blocks of each rotation."""
    K = T.shape[1]
    r = np.zeros(9)
    P, rows, fs = _scratch(n)
    for k in range(K):
        rotation_bands(r, _load(T, sign, k, r), n, tab, out[k], P, rows, fs)


def rotation_batch_apply(T, sign, n, tab, f, per_rotation, out):
    """out[k] = D(R_k) f[k or 0] for f (K or 1, n², C): the blocks applied, no matrix kept.

    Each coefficient is a sum over its band in ascending column order.
    """
    K = T.shape[1]
    C = f.shape[2]
    r = np.zeros(9)
    buf = np.zeros(_offset(n))
    P, rows, fs = _scratch(n)
    for k in range(K):
        rotation_bands(r, _load(T, sign, k, r), n, tab, buf, P, rows, fs)
        src = k if per_rotation else 0
        for l in range(n):
            w = 2 * l + 1
            base = l * l
            o = _offset(l)
            for i in range(w):
                for ch in range(C):
                    acc = 0.0
                    for j in range(w):
                        acc += buf[o + i * w + j] * f[src, base + j, ch]
                    out[k, base + i, ch] = acc
