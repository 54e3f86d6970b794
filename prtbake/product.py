"""Tripling (Gaunt) coefficients of the real SH basis and products in SH (B.20–B.31).

The tripling coefficient of three real harmonics (appendix B.22) is

    C_ijk = ∫ y_i(ω) y_j(ω) y_k(ω) dω,

with ``y`` the real, Condon–Shortley-free basis and index ``i = l(l+1)+m`` of
:mod:`prtbake.sh`.  It is symmetric in i, j, k and sparse: it vanishes unless
the bands (l₁, l₂, l₃) satisfy the triangle rule |l₂ − l₃| ≤ l₁ ≤ l₂ + l₃
with an even sum l₁ + l₂ + l₃, unless |m₁| is |m₂| + |m₃| or ||m₂| − |m₃||,
and unless an even number of the three m are negative (sines).

How it is computed (exactly, not by sampling)
---------------------------------------------
Each real harmonic separates as ``y_l^m(θ, φ) = Θ_l^{|m|}(cos θ) Φ_m(φ)``
with Φ_0 = 1/√(2π), Φ_m = cos(mφ)/√π (m > 0), Φ_m = sin(|m|φ)/√π (m < 0).
So C_ijk = F(m₁, m₂, m₃) · T, where

* F = ∫₀^{2π} Φ_{m₁} Φ_{m₂} Φ_{m₃} dφ is a closed form (products of cosines
  and sines reduce to Kronecker deltas of ±|m₁| ± |m₂| ± |m₃|, times π/2);
* T = ∫₋₁¹ Θ₁ Θ₂ Θ₃ dz is the integral of a polynomial of degree
  l₁ + l₂ + l₃ (the selection rules make the powers of √(1 − z²) pair up),
  which Gauss–Legendre quadrature with ⌊(l₁+l₂+l₃)/2⌋ + 1 nodes integrates
  exactly (up to float64 rounding, ≈ 1e-16 relative).

Entries whose quadrature value is tiny are tested with exact integer
arithmetic (Racah's formula for the Wigner 3j symbol that T is proportional
to), so accidental zeros of the 3j symbols are dropped and every stored entry
is a true non-zero.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction
from functools import lru_cache

import numpy as np

from . import sh
from .validate import check_bands

__all__ = ["Gaunt", "gaunt", "product_project", "three_j_vanishes", "transfer_matrix"]

#: A quadrature value T below this (relative to the entry's natural scale
#: 1/√(4π)) is re-examined with exact integer arithmetic.  Measured: the
#: quadrature value of an exact zero stays below 2e-14, the smallest genuine
#: |T| met (bands 31 × 16 × 16) is 4e-9, so 1e-10 × 1/√(4π) sits far from both;
#: and since every entry below it is decided exactly, neither kind can be lost.
_EXACT_CHECK_BELOW = 1e-10


@dataclass(frozen=True, eq=False)
class Gaunt:
    """Sparse tripling coefficients C_ijk (B.22) for i < n_i², j < n_j², k < n_k².

    Entries are sorted by (i, j, k); every stored value is non-zero.  The
    arrays are read-only (tables are cached and shared).

    Attributes
    ----------
    n_i, n_j, n_k : int
        Bands of the three factors.
    i, j, k : (nnz,) int64
        Coefficient indices ``l(l+1)+m`` of the three factors.
    value : (nnz,) float64
        C_ijk = ∫ y_i y_j y_k dω.
    indptr : (n_i² + 1,) int64
        Row pointer in i: entries ``indptr[i]:indptr[i+1]`` have that i.

    >>> g = gaunt(2)
    >>> g.nnz, g.dense().shape
    (10, (4, 4, 4))
    >>> bool(np.isclose(g.dense()[0, 0, 0], 0.5 / np.sqrt(np.pi)))  # ∫ y_0³
    True
    """

    n_i: int
    n_j: int
    n_k: int
    i: np.ndarray
    j: np.ndarray
    k: np.ndarray
    value: np.ndarray
    indptr: np.ndarray

    @property
    def nnz(self) -> int:
        """Number of stored (non-zero) coefficients."""
        return int(self.value.shape[0])

    @property
    def shape(self) -> tuple[int, int, int]:
        """(n_i², n_j², n_k²)."""
        return (self.n_i**2, self.n_j**2, self.n_k**2)

    def dense(self) -> np.ndarray:
        """(n_i², n_j², n_k²) float64 array of all coefficients (small n only)."""
        out = np.zeros(self.shape)
        out[self.i, self.j, self.k] = self.value
        return out


def gaunt(n_i: int, n_j: int | None = None, n_k: int | None = None) -> Gaunt:
    """Tripling coefficients C_ijk = ∫ y_i y_j y_k dω (B.20–B.22), exact, cached.

    Parameters
    ----------
    n_i : int
        Bands of the first factor (the *output* of :func:`product_project`).
    n_j, n_k : int, optional
        Bands of the second and third factors; default ``n_i``.

    Returns
    -------
    Gaunt
        Sparse table; the same object is returned for the same arguments.

    ``gaunt(n)`` is symmetric in i, j, k.  Cost (first call; later calls hit the
    cache), on the 2-core test machine: about 0.015 s at n = 10, 0.3 s at
    n = 16, 0.5 s for (31, 16, 16).

    >>> g = gaunt(3, 2, 2)
    >>> g.shape
    (9, 4, 4)
    >>> bool(np.allclose(g.dense(), gaunt(2, 2, 3).dense().transpose(2, 0, 1)))
    True
    """
    n_i = check_bands(n_i, "n_i")
    n_j = n_i if n_j is None else check_bands(n_j, "n_j")
    n_k = n_i if n_k is None else check_bands(n_k, "n_k")
    return _gaunt_cached(n_i, n_j, n_k)


def _lm_arrays(n: int):
    """(l, m) of every index i < n², as int64 arrays."""
    l = sh.band_of_each(n).astype(np.int64)
    m = np.arange(n * n, dtype=np.int64) - l * (l + 1)
    return l, m


def _phi_integral(m1, m2, m3) -> np.ndarray:
    """∫₀^{2π} Φ_{m₁} Φ_{m₂} Φ_{m₃} dφ for int arrays whose count of negatives is even.

    All cosines:  ∫ cos a cos b cos c = π/2 [δ(a+b+c) + δ(a+b−c) + δ(a−b+c) + δ(a−b−c)].
    Sines on p, q and cosine on r:
                  ∫ sin p sin q cos r = π/2 [δ(p−q+r) + δ(p−q−r) − δ(p+q+r) − δ(p+q−r)].
    """
    a, b, c = np.abs(m1), np.abs(m2), np.abs(m3)
    neg = (m1 < 0).astype(int) + (m2 < 0) + (m3 < 0)
    all_cos = (
        (a + b + c == 0).astype(float) + (a + b == c) + (a + c == b) + (b + c == a)
    )
    # with two sines, r is the cosine's |m| and p, q the sines' (order irrelevant)
    r = np.where(m1 >= 0, a, np.where(m2 >= 0, b, c))
    p = np.where(m1 >= 0, b, a)
    q = np.where((m1 >= 0) | (m2 >= 0), c, b)
    two_sin = (
        (p - q + r == 0).astype(float) + (p - q - r == 0) - (p + q + r == 0) - (p + q - r == 0)
    )
    j = np.where(neg == 0, all_cos, np.where(neg == 2, two_sin, 0.0)) * (np.pi / 2)
    norm = np.where(a == 0, 1 / math.sqrt(2 * np.pi), 1 / math.sqrt(np.pi))
    norm = norm * np.where(b == 0, 1 / math.sqrt(2 * np.pi), 1 / math.sqrt(np.pi))
    norm = norm * np.where(c == 0, 1 / math.sqrt(2 * np.pi), 1 / math.sqrt(np.pi))
    return j * norm


def _theta_table(n: int, n_nodes: int):
    """Θ_l^m(z_g) for l < n, 0 ≤ m ≤ l at Gauss–Legendre nodes, and the weights.

    Returns (theta (n(n+1)/2, n_nodes), weights (n_nodes,)); row l(l+1)/2 + m.
    Θ is read off eval_sh at φ = 0, where Φ_0 = 1/√(2π), Φ_{m>0} = 1/√π.
    """
    z, w = np.polynomial.legendre.leggauss(n_nodes)
    dirs = np.stack([np.sqrt((1 - z) * (1 + z)), np.zeros_like(z), z], axis=1)
    y = sh.eval_sh(dirs, n)  # (n_nodes, n²)
    rows = [(l, m) for l in range(n) for m in range(l + 1)]
    cols = np.array([l * (l + 1) + m for l, m in rows])
    scale = np.array([math.sqrt(2 * np.pi) if m == 0 else math.sqrt(np.pi) for _, m in rows])
    return (y[:, cols] * scale).T.copy(), w


def three_j_vanishes(j1: int, j2: int, j3: int, m1: int, m2: int, m3: int) -> bool:
    """Exactly whether the Wigner 3j symbol (j1 j2 j3; m1 m2 m3) is zero (Racah's sum).

    The square-root prefactor is non-zero inside the selection rules, so the
    symbol vanishes iff Racah's alternating sum does; it is summed in exact
    rational arithmetic.
    """
    if m1 + m2 + m3 != 0 or not abs(j1 - j2) <= j3 <= j1 + j2:
        return True
    if abs(m1) > j1 or abs(m2) > j2 or abs(m3) > j3:
        return True
    f = math.factorial
    t_min = max(0, j2 - j3 - m1, j1 - j3 + m2)
    t_max = min(j1 + j2 - j3, j1 - m1, j2 + m2)
    s = Fraction(0)
    for t in range(t_min, t_max + 1):
        den = (f(t) * f(j3 - j2 + t + m1) * f(j3 - j1 + t - m2) * f(j1 + j2 - j3 - t)
               * f(j1 - t - m1) * f(j2 - t + m2))
        s += Fraction((-1) ** t, den)
    return s == 0


def _theta_integral_vanishes(l1, a, l2, b, l3, c) -> bool:
    """Exactly whether ∫ Θ_{l1}^a Θ_{l2}^b Θ_{l3}^c dz = 0 (a, b, c ≥ 0, one is the sum or
    difference of the other two, l's within the triangle and parity rules).

    The integral is a non-zero multiple of the complex Gaunt coefficient with
    azimuthal numbers ±a, ±b, ±c summing to zero, i.e. of
    (l1 l2 l3; 0 0 0)(l1 l2 l3; μ1 μ2 μ3); the first factor is non-zero for
    an even l-sum.
    """
    for s1 in (1, -1):
        for s2 in (1, -1):
            mu1, mu2 = s1 * a, s2 * b
            if abs(mu1 + mu2) == c:
                return three_j_vanishes(l1, l2, l3, mu1, mu2, -(mu1 + mu2))
    raise AssertionError("azimuthal numbers do not couple")  # pragma: no cover


@lru_cache(maxsize=32)
def _gaunt_cached(n_i: int, n_j: int, n_k: int) -> Gaunt:
    lj, mj = _lm_arrays(n_j)
    lk, mk = _lm_arrays(n_k)
    # every (j, k) pair, then the (at most two) m₁ they couple to
    J = np.repeat(np.arange(n_j * n_j), n_k * n_k)
    K = np.tile(np.arange(n_k * n_k), n_j * n_j)
    l2, m2, l3, m3 = lj[J], mj[J], lk[K], mk[K]
    a2, a3 = np.abs(m2), np.abs(m3)
    neg1 = (m2 < 0) != (m3 < 0)  # an even number of sines overall
    cand = []
    for mag in (a2 + a3, np.abs(a2 - a3)):
        ok = ~neg1 | (mag > 0)
        cand.append((J[ok], K[ok], np.where(neg1, -mag, mag)[ok]))
    # drop the duplicate when |m2| or |m3| is zero (sum == difference)
    dup = (np.abs(mj[cand[1][0]]) == 0) | (np.abs(mk[cand[1][1]]) == 0)
    cand[1] = tuple(x[~dup] for x in cand[1])
    J = np.concatenate([cand[0][0], cand[1][0]])
    K = np.concatenate([cand[0][1], cand[1][1]])
    M1 = np.concatenate([cand[0][2], cand[1][2]])
    l2, l3 = lj[J], lk[K]
    # l₁ from max(|l2−l3|, |m₁|) (same parity as l2+l3) to min(l2+l3, n_i−1) in steps of 2
    lo = np.abs(l2 - l3)
    am1 = np.abs(M1)
    lo = np.where(am1 > lo, am1 + ((am1 - lo) % 2), lo)
    hi = np.minimum(l2 + l3, n_i - 1)
    hi = hi - ((hi - lo) % 2)
    count = np.where(hi >= lo, (hi - lo) // 2 + 1, 0)
    rep = np.repeat(np.arange(J.size), count)
    step = np.arange(rep.size) - np.repeat(np.cumsum(count) - count, count)
    J, K, M1 = J[rep], K[rep], M1[rep]
    L1 = lo[rep] + 2 * step
    I = L1 * (L1 + 1) + M1
    l2, m2, l3, m3 = lj[J], mj[J], lk[K], mk[K]

    F = _phi_integral(M1, m2, m3)
    # θ part: Gauss–Legendre, exact for degree (n_i−1)+(n_j−1)+(n_k−1)
    n_max = max(n_i, n_j, n_k)
    theta, w = _theta_table(n_max, (n_i + n_j + n_k - 3) // 2 + 1)
    rows = np.sort(np.stack([L1 * (L1 + 1) // 2 + np.abs(M1),
                             l2 * (l2 + 1) // 2 + np.abs(m2),
                             l3 * (l3 + 1) // 2 + np.abs(m3)]), axis=0)
    T = np.zeros(I.size)
    chunk = 1 << 15
    for s in range(0, I.size, chunk):
        r = rows[:, s:s + chunk]  # sorted rows: the product order, hence the value, is symmetric
        T[s:s + chunk] = (theta[r[0]] * theta[r[1]] * theta[r[2]]) @ w
    small = np.flatnonzero(np.abs(T) < _EXACT_CHECK_BELOW / math.sqrt(4 * np.pi))
    keep = np.ones(I.size, dtype=bool)
    for e in small:
        keep[e] = not _theta_integral_vanishes(int(L1[e]), int(abs(M1[e])), int(l2[e]),
                                               int(abs(m2[e])), int(l3[e]), int(abs(m3[e])))
    value = F * T
    keep &= value != 0
    I, J, K, value = I[keep], J[keep], K[keep], value[keep]
    order = np.lexsort((K, J, I))
    I, J, K, value = I[order], J[order], K[order], value[order]
    indptr = np.zeros(n_i * n_i + 1, dtype=np.int64)
    np.cumsum(np.bincount(I, minlength=n_i * n_i), out=indptr[1:])
    arrays = [I.astype(np.int64), J.astype(np.int64), K.astype(np.int64), value, indptr]
    for x in arrays:
        x.setflags(write=False)
    return Gaunt(n_i, n_j, n_k, *arrays)


# ----------------------------------------------------------------------------
# products
# ----------------------------------------------------------------------------
def _check_coeffs(x, name: str) -> tuple[np.ndarray, int]:
    a = np.asarray(x)
    if a.dtype.kind not in "fiu":
        raise TypeError(f"{name} must be a real float array, got dtype {a.dtype}")
    a = a.astype(np.float64, copy=False)
    if a.ndim not in (1, 2):
        raise ValueError(f"{name} must have shape (c,) or (c, C), got {a.shape}")
    n = sh.n_bands_of(a.shape[0], name)
    if not np.isfinite(a).all():
        raise ValueError(f"{name} must be finite")
    return a, n


def _segment_sum(keys: np.ndarray, vals: np.ndarray, size: int) -> np.ndarray:
    """Sum ``vals`` (nnz,) or (nnz, C) over sorted integer ``keys`` into ``size`` slots."""
    if vals.ndim == 1:
        return np.bincount(keys, weights=vals, minlength=size)
    out = np.zeros((size, vals.shape[1]))
    if keys.size:
        starts = np.flatnonzero(np.r_[True, keys[1:] != keys[:-1]])
        out[keys[starts]] = np.add.reduceat(vals, starts, axis=0)
    return out


def product_project(a, b, n_bands: int | None = None) -> np.ndarray:
    """SH coefficients of the product of two SH functions (double product projection, B.27).

    c_i = Σ_jk a_j b_k C_ijk, the projection of ã(ω) b̃(ω) onto the first
    ``n_bands`` bands.  The exact product has n_a + n_b − 1 bands; a smaller
    ``n_bands`` truncates it (each kept coefficient is still exact), a larger
    one only adds zeros.

    Parameters
    ----------
    a : (c_a,) or (c_a, C) float
        Coefficients of the first function (c_a = n_a²), optionally per channel.
    b : (c_b,) or (c_b, C) float
        Coefficients of the second function.  If both have channels, their
        counts C must match; a 1-D factor multiplies every channel of the other.
    n_bands : int, optional
        Bands of the result; default max(n_a, n_b).

    Returns
    -------
    (n_bands²,) or (n_bands², C) float64

    >>> one = np.array([np.sqrt(4 * np.pi), 0, 0, 0])   # the constant function 1
    >>> a = np.array([0.5, -0.2, 0.3, 0.1])
    >>> bool(np.allclose(product_project(a, one), a))
    True
    >>> product_project(a, a, 3).shape
    (9,)
    """
    a, na = _check_coeffs(a, "a")
    b, nb = _check_coeffs(b, "b")
    if a.ndim == 2 and b.ndim == 2 and a.shape[1] != b.shape[1]:
        raise ValueError(
            f"a and b must have the same number of channels, got {a.shape[1]} and {b.shape[1]}"
        )
    n = max(na, nb) if n_bands is None else check_bands(n_bands)
    if a.ndim == 2 and b.ndim == 1:
        return transfer_matrix(b, na, n_out=n) @ a
    if a.ndim == 1 and b.ndim == 2:
        return transfer_matrix(a, nb, n_out=n) @ b
    g = gaunt(n, na, nb)
    if a.ndim == 1:
        return _segment_sum(g.i, g.value * a[g.j] * b[g.k], n * n)
    out = np.zeros((n * n, a.shape[1]))
    step = max(1, (1 << 22) // max(g.nnz, 1))  # bound the (nnz, channels) temporary
    for s in range(0, a.shape[1], step):
        vals = g.value[:, None] * a[g.j, s:s + step] * b[g.k, s:s + step]
        out[:, s:s + step] = _segment_sum(g.i, vals, n * n)
    return out


def transfer_matrix(b, n_bands: int | None = None, *, n_out: int | None = None) -> np.ndarray:
    """Matrix of "multiply by b, then project" (B.28–B.31): M_ij = Σ_k b_k C_ijk.

    ``transfer_matrix(b) @ a`` equals ``product_project(a, b)``: applied to
    the coefficients of a function a, M returns those of the product a·b
    (e.g. b a visibility function, a the lighting).

    Parameters
    ----------
    b : (c_b,) or (c_b, C) float
        Coefficients of the multiplying function, optionally per channel.
    n_bands : int, optional
        Bands of the input a (columns); default the bands of ``b``.
    n_out : int, optional
        Bands of the output (rows); default ``n_bands``.

    Returns
    -------
    (n_out², n_bands²) float64, or (C, n_out², n_bands²) for a (c_b, C) ``b``.

    >>> one = np.array([np.sqrt(4 * np.pi), 0, 0, 0])
    >>> bool(np.allclose(transfer_matrix(one), np.eye(4)))
    True
    >>> transfer_matrix(one, 3, n_out=2).shape
    (4, 9)
    """
    b, nb = _check_coeffs(b, "b")
    n = nb if n_bands is None else check_bands(n_bands, "n_bands")
    no = n if n_out is None else check_bands(n_out, "n_out")
    g = gaunt(no, n, nb)
    key = g.i * (n * n) + g.j  # sorted, since entries are sorted by (i, j)
    vals = g.value * b[g.k] if b.ndim == 1 else g.value[:, None] * b[g.k]
    m = _segment_sum(key, vals, no * no * n * n)
    if b.ndim == 1:
        return m.reshape(no * no, n * n)
    return np.ascontiguousarray(m.T.reshape(b.shape[1], no * no, n * n))
