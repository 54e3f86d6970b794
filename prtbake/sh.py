"""Real spherical harmonics: basis, projection, zonal harmonics and windows.

Conventions (stated once; ``docs/conventions.md`` repeats them for users)
-------------------------------------------------------------------------
* Directions are unit vectors ``(x, y, z) = (sinθ cosφ, sinθ sinφ, cosθ)``
  (appendix B.2): θ is measured from +z (the *pole*), φ from +x towards +y.
* Real SH exactly as appendix B.3/B.4, with associated Legendre functions
  **without** the Condon–Shortley phase (−1)^m::

      y_l^m =  √2 K_l^m cos(mφ) P_l^m(cosθ)    m > 0
      y_l^0 =     K_l^0         P_l^0(cosθ)
      y_l^m =  √2 K_l^m sin(−mφ) P_l^{−m}(cosθ) m < 0

  so that ``y_1^{-1} = +√(3/4π) y``, ``y_1^0 = +√(3/4π) z``,
  ``y_1^1 = +√(3/4π) x``.  (The appendix's own Cartesian table is wrong in
  several entries, e.g. it lists y_1^{-1} ∝ x; trust B.3.)  sphericart uses
  the same convention.
* Condon–Shortley libraries (google/spherical-harmonics, DirectXMath's
  ``XMSH*``, Filament, ``scipy.special.sph_harm_y``) differ by a sign only::

      y_l^m(prtbake) = (−1)^m · y_l^m(Condon–Shortley, real form)

  i.e. flip the sign of every coefficient with odd m to convert either way.
  (For scipy's complex harmonics Y: y_l^m = √2 (−1)^m Re Y_l^m for m > 0,
  Y_l^0 for m = 0, √2 (−1)^m Im Y_l^{|m|} for m < 0.)
* Single index ``i = l(l+1) + m``.
* ``n_bands = n`` means bands l = 0 … n−1, i.e. n² coefficients (the
  appendix's "n-th order approximation").  The API never uses the word
  "order" for a parameter.
* Coefficient arrays put the coefficient axis first for projected functions
  (``(c,)`` or ``(c, C)`` with C colour channels) and last for basis values
  (``(..., c)``), so that ``eval_sh(d, n) @ coeffs`` reconstructs.

The evaluation uses the *normalised* three-term recurrence (Holmes &
Featherstone 2002) on ``K_l^m P_l^m`` multiplied by ``Re/Im (x + iy)^m``; no
factorial of B.4 is ever formed, so it stays accurate up to l = 2000 and
beyond.  Above ``SCALED_ABOVE`` bands the sectoral seeds carry a separate
binary exponent so that ``sin^m θ`` cannot underflow before the recurrence
in l has grown it back.
"""

from __future__ import annotations

import math
import threading

import numpy as np

from . import kernels
from .parallel import thread_map
from .validate import check_bands

__all__ = [
    "sh_index",
    "sh_lm",
    "n_coeffs",
    "n_bands_of",
    "band_of_each",
    "eval_sh",
    "eval_plain_recurrence",
    "SCALED_ABOVE",
    "project",
    "reconstruct",
    "sphere_quadrature",
    "fibonacci_sphere",
    "clamped_cosine_zonal",
    "convolution_factors",
    "rotate_zonal",
    "convolve",
    "band_energy",
    "window",
    "window_weights",
]

#: |‖d‖ − 1| allowed for an input direction, per dtype.  float32 unit vectors
#: carry about 1e-7 of rounding; 1e-5 leaves room for vectors normalised in
#: float32 and then transformed.  float64 vectors normalised by numpy are
#: good to 1e-15; 1e-9 catches un-normalised input without rejecting data
#: that went through a few float64 operations after normalisation.
UNIT_TOL = {np.dtype(np.float32): 1e-5, np.dtype(np.float64): 1e-9}

#: Above this many bands evaluation switches to the extended-precision path,
#: vectorised over m, whose seeds carry a binary exponent.  Two reasons: the
#: float64 recurrence accumulates ~l ulp (3e-13 absolute at l = 150, measured
#: against mpmath), and past l ≈ 1925 the seeds sin^m θ underflow before the
#: l-recurrence grows them back (m ln(l/m) > 708 needs l > 708 e).  Up to it
#: (l ≤ 23) the float64 fast path stays within 1e-13 of 50-digit mpmath; at
#: l = 31 it reached 1.4e-13 (40 000 random points), hence 24, not 32.
SCALED_ABOVE = 24

#: A block (one thread's unit of work in eval_sh) costs ~10·n_bands numpy
#: calls (≈ 1 µs of interpreter time each, under the GIL) and one thread-pool
#: task (≈ 15 µs), so low bands want large blocks and high bands small ones
#: (cache); see _block_size for the rule and its measurements.

#: Extra columns of the (c, k) block buffer.  A row stride of k + 8 instead of
#: a power of two keeps eval_sh's transposed copy into the (k, c) output from
#: mapping a whole column onto one cache set (measured: 2× faster copy for
#: c ≥ 25).
_PAD = 8

#: Bytes of scratch arrays a thread keeps between blocks (see _scratch).
_SCRATCH_BYTES = 1 << 25


# ----------------------------------------------------------------------------
# indexing
# ----------------------------------------------------------------------------
def sh_index(l: int, m: int) -> int:
    """Single index ``i = l(l+1) + m`` of coefficient (l, m).

    >>> sh_index(1, -1), sh_index(2, 2)
    (1, 8)
    """
    l, m = int(l), int(m)
    if l < 0 or abs(m) > l:
        raise ValueError(f"sh_index: need l >= 0 and |m| <= l, got l={l}, m={m}")
    return l * (l + 1) + m


def sh_lm(i: int) -> tuple[int, int]:
    """Inverse of :func:`sh_index`.

    >>> sh_lm(0), sh_lm(6)
    ((0, 0), (2, 0))
    """
    i = int(i)
    if i < 0:
        raise ValueError(f"sh_lm: index must be >= 0, got {i}")
    l = math.isqrt(i)
    return l, i - l * (l + 1)


def n_coeffs(n_bands: int) -> int:
    """Number of coefficients of ``n_bands`` bands, ``n_bands**2``.

    >>> n_coeffs(3)
    9
    """
    return _check_bands(n_bands) ** 2


def n_bands_of(n_coefficients: int, name: str = "coeffs") -> int:
    """Bands of a coefficient vector of length ``n_coefficients`` (a square)."""
    n = math.isqrt(int(n_coefficients))
    if n * n != n_coefficients or n < 1:
        raise ValueError(
            f"{name}: length {n_coefficients} along the coefficient axis is not a "
            "square number n_bands**2"
        )
    return n


def band_of_each(n_bands: int) -> np.ndarray:
    """(c,) int: the band l of every coefficient index."""
    n = _check_bands(n_bands)
    return np.repeat(np.arange(n), 2 * np.arange(n) + 1)


_check_bands = check_bands  # the module's many callers keep their short local name


def _as_dirs(dirs, name="dirs", *, check_unit=True):
    """Validate (..., 3) unit directions; keep float32/float64, promote the rest.

    Returns the array, or ``(array, tol)`` with ``check_unit=False`` so that the
    caller can run :func:`_unit_violation` itself (eval_sh does it per block,
    inside its threads).
    """
    a = np.asarray(dirs)
    tol = None
    if a.dtype == np.float16:
        a, tol = a.astype(np.float32), 2e-3  # float16 rounding is ~5e-4 per component
    elif a.dtype.kind in "iu":
        a = a.astype(np.float64)
    elif a.dtype not in (np.float32, np.float64):
        raise TypeError(f"{name} must be a float32 or float64 array, got dtype {a.dtype}")
    if a.ndim < 1 or a.shape[-1] != 3:
        raise ValueError(f"{name} must have shape (..., 3), got {a.shape}")
    tol = tol or 2 * UNIT_TOL[a.dtype]
    if not check_unit:
        return a, tol
    bad = _unit_violation(a.reshape(-1, 3), tol)
    if bad is not None:
        _raise_unit(name, a.reshape(-1, 3), bad)
    return a


def _unit_violation(flat: np.ndarray, tol: float):
    """Index of the first row of (k, 3) ``flat`` that is not a unit vector, or None."""
    if not flat.size:
        return None
    n2 = np.einsum("ij,ij->i", flat, flat)
    bad = ~(np.abs(n2 - 1) <= tol)
    return int(np.argmax(bad)) if bad.any() else None


def _raise_unit(name, flat, k):
    row = flat[k]
    what = "NaN or Inf" if not np.isfinite(row).all() else "non-unit"
    raise ValueError(f"{name} must be unit vectors; entry {k} is {what} (|d|^2 = {float(row @ row):.6g})")


# ----------------------------------------------------------------------------
# recurrence coefficients (cached per n_bands)
# ----------------------------------------------------------------------------
_coef_cache: dict[int, tuple] = {}


def _recurrence(n: int):
    """Normalised recurrence constants for n bands.

    Returns (sect, a, b) with
      sect[m]   = seed factor s_mm:  y_m^{±m} = s_mm · Re/Im (x+iy)^m,
      a[l, m], b[l, m] for  ȳ_l^m = a (z ȳ_{l-1}^m − b ȳ_{l-2}^m),
    where ȳ carries the same √2 and azimuth factor as its seed.
    """
    if n in _coef_cache:
        return _coef_cache[n]
    m = np.arange(n, dtype=np.float64)
    # s_00 = √(1/4π); s_mm = √2 K_m^m (2m−1)!! with ratio √((2m+1)/(2m)).
    ratio = np.ones(n)
    ratio[1:] = np.sqrt((2 * m[1:] + 1) / (2 * m[1:]))
    sect = np.sqrt(1 / (4 * np.pi)) * np.cumprod(ratio)
    sect[1:] *= np.sqrt(2.0)
    l = m[:, None]
    mm = m[None, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        a = np.sqrt((4 * l * l - 1) / (l * l - mm * mm))
        b = np.sqrt(((l - 1) ** 2 - mm * mm) / (4 * (l - 1) ** 2 - 1))
    a = np.where(l > mm, a, 0.0)
    b = np.where(l > mm + 1, b, 0.0)
    _coef_cache[n] = (sect, a, b)
    return _coef_cache[n]


_LD = np.longdouble
_coef_cache_ld: dict[int, tuple] = {}


def _recurrence_ld(n: int):
    """:func:`_recurrence` in extended precision (for the high-band path)."""
    if n not in _coef_cache_ld:
        m = np.arange(n, dtype=_LD)
        ratio = np.ones(n, dtype=_LD)
        ratio[1:] = np.sqrt((2 * m[1:] + 1) / (2 * m[1:]))
        sect = np.sqrt(_LD(1) / (4 * _LD(np.pi))) * np.cumprod(ratio)
        sect[1:] *= np.sqrt(_LD(2))
        l = m[:, None]
        mm = m[None, :]
        with np.errstate(divide="ignore", invalid="ignore"):
            a = np.sqrt((4 * l * l - 1) / (l * l - mm * mm))
            b = np.sqrt(((l - 1) ** 2 - mm * mm) / (4 * (l - 1) ** 2 - 1))
        a = np.where(l > mm, a, _LD(0))
        b = np.where(l > mm + 1, b, _LD(0))
        _coef_cache_ld[n] = (sect, a, b)
    return _coef_cache_ld[n]


_fast_cache: dict[int, tuple] = {}


def _fast_constants(n: int):
    """Per-band column vectors of the normalised recurrence for :func:`_legendre_rows`.

    Returns (sect, a_col, ab_col): a_col[l] = a[l, :l] and ab_col[l] =
    a[l, :l-1]·b[l, :l-1] as (rows, 1) float64 columns (see _recurrence).
    """
    if n not in _fast_cache:
        sect, a, b = _recurrence(n)
        a_col = [a[l, :l, None].copy() for l in range(n)]
        ab_col = [(a[l, : max(l - 1, 0)] * b[l, : max(l - 1, 0)])[:, None] for l in range(n)]
        _fast_cache[n] = (sect, a_col, ab_col)
    return _fast_cache[n]


_kernel_cache: dict[int, tuple] = {}


def _kernel_constants(n: int):
    """(sect, a, ab) of :func:`_recurrence` for the compiled kernel: ab = a·b, (n, n) float64."""
    if n not in _kernel_cache:
        sect, a, b = _recurrence(n)
        _kernel_cache[n] = (sect, a, a * b)
    return _kernel_cache[n]


_scratch_local = threading.local()


def _scratch(name: str, rows: int, k: int, dtype) -> np.ndarray:
    """(rows, k) work array of this thread, reused from block to block.

    Allocated with zeros once and then *not* cleared: callers write every
    element they later read.  At most _SCRATCH_BYTES are kept per thread
    (bigger requests are allocated afresh), so nothing large outlives a call.
    """
    cache = getattr(_scratch_local, "arrays", None)
    if cache is None:
        cache = _scratch_local.arrays = {}
    key = (name, np.dtype(dtype).char)
    a = cache.get(key)
    if a is None or a.shape[0] < rows or a.shape[1] < k:
        a = np.zeros((rows, k), dtype=dtype)
        kept = sum(v.nbytes for kk, v in cache.items() if kk != key)
        if kept + a.nbytes <= _SCRATCH_BYTES:
            cache[key] = a
        else:
            cache.pop(key, None)
    return a[:rows, :k]


def _azimuth_rows(A: np.ndarray, x: np.ndarray, y: np.ndarray, n: int, tmp: np.ndarray) -> None:
    """Fill A (2n−1, k): row n−1+m holds Re (x+iy)^m for m > 0, 1 for m = 0,
    Im (x+iy)^{|m|} for m < 0.

    Powers by doubling, w^{s+j} = w^j · w^s for j = 1 … s: ⌈log₂(n−1)⌉ steps
    of six slab-wide numpy calls, and each power is a product of at most
    ⌈log₂ m⌉ + 1 roundings (float32 stays within a few ulps).
    """
    A[n - 1] = 1
    if n == 1:
        return
    re = A[n:]  # re[j] = Re w^(j+1)
    im = A[n - 2 :: -1]  # im[j] = Im w^(j+1)
    re[0] = x
    im[0] = y
    s = 1
    while s < n - 1:
        t = min(s, n - 1 - s)
        rs, is_ = re[s - 1], im[s - 1]
        dre, dim, tt = re[s : s + t], im[s : s + t], tmp[:t]
        np.multiply(re[:t], rs, out=dre)
        np.multiply(im[:t], is_, out=tt)
        np.subtract(dre, tt, out=dre)
        np.multiply(re[:t], is_, out=dim)
        np.multiply(im[:t], rs, out=tt)
        np.add(dim, tt, out=dim)
        s += t


def _legendre_rows(P: np.ndarray, z: np.ndarray, n: int, tmp: np.ndarray) -> None:
    """Fill P (n(n+1)/2, k), row l(l+1)/2 + m (0 ≤ m ≤ l), with P̄_l^m(z) such that
    y_l^{±m} = A_{±m} · P̄_l^m (A from :func:`_azimuth_rows`).

    The normalised recurrence of _recurrence, one band at a time on the
    slab of all m < l: P̄_l = a_l (z P̄_{l−1} − b_l P̄_{l−2}), P̄_l^l = s_ll.
    """
    sect, a_col, ab_col = _fast_constants(n)
    P[0] = sect[0]
    for l in range(1, n):
        o = l * (l + 1) // 2
        cur = P[o : o + l]
        np.multiply(P[o - l : o], z, out=cur)
        np.multiply(cur, a_col[l], out=cur)
        if l >= 2:
            t = tmp[: l - 1]
            np.multiply(P[o - 2 * l + 1 : o - l], ab_col[l], out=t)
            np.subtract(cur[: l - 1], t, out=cur[: l - 1])
        P[o + l] = sect[l]


def _eval_block(d: np.ndarray, n: int, dtype) -> np.ndarray:
    """(c, k) basis values for a (k, 3) float64/float32 block (fast path).

    y_l^{±m} = A_{±m}(x, y) · P̄_l^m(z): the z-recurrence runs once per
    (l, |m|) instead of once per (l, m), each band as one slab-wide numpy
    call per step, and one multiplication per coefficient assembles the
    result.  The input is renormalised first (see below).  For float32
    blocks the z-recurrence runs in float64 (in float32 it loses ~l ulps:
    3e-6 of the band's scale at l = 16, against 4e-7 this way); the azimuth
    powers (by doubling, a few ulps) and the assembly stay float32.

    Returns a view of a (c, k + _PAD) buffer (see _PAD) with dtype ``dtype``.
    """
    k = d.shape[0]
    c = n * n
    f64 = np.dtype(np.float64)
    X = _scratch("xyz", 3, k, f64)
    np.copyto(X, d.T)
    # Project onto the sphere (in float64).  The recurrence is not homogeneous
    # in |d|, so an input that is unit only to δ is off by ~l²·δ: float32
    # vectors (δ ≈ 1e-7) by 4e-6 of the band's scale at l = 16, float64 ones
    # that UNIT_TOL accepts (δ ≤ 1e-9) by 1e-6 at l = 31.
    r = _scratch("r", 1, k, f64)[0]
    np.einsum("ij,ij->j", X, X, out=r)
    np.sqrt(r, out=r)
    np.divide(X, r, out=X)
    if dtype != f64:
        XY = _scratch("xy", 2, k, dtype)
        np.copyto(XY, X[:2])
    else:
        XY = X[:2]
    A = _scratch("A", 2 * n - 1, k, dtype)
    _azimuth_rows(A, XY[0], XY[1], n, _scratch("tA", max(n // 2, 1), k, dtype))
    P = _scratch("P", n * (n + 1) // 2, k, f64)
    _legendre_rows(P, X[2], n, _scratch("tP", max(n - 2, 1), k, f64))
    if dtype != f64:
        P32 = _scratch("P32", P.shape[0], k, dtype)
        np.copyto(P32, P)
        P = P32
    out = np.zeros((c, k + _PAD), dtype=dtype)[:, :k]
    for l in range(n):
        o = l * (l + 1) // 2
        b0 = l * l
        np.multiply(A[n - 1 : n + l], P[o : o + l + 1], out=out[b0 + l : b0 + 2 * l + 1])  # m = 0 … l
        if l:
            np.multiply(A[n - 1 - l : n - 1], P[o + l : o : -1], out=out[b0 : b0 + l])  # m = −l … −1
    return out


def _eval_block_scaled(d: np.ndarray, n: int) -> np.ndarray:
    """(c, k) float64 values for high bands: seeds carry a binary exponent.

    Runs in extended precision (np.longdouble, 64-bit mantissa on x86-64)
    so that the rounding error the recurrence accumulates over hundreds of
    bands stays below the final float64 rounding.  Loops over l, vectorised over (m, points).  The sectoral seed
    s_mm sin^m θ (cos mφ, sin mφ) is kept as mantissa × 2^e with e per
    (m, point); the l-recurrence runs on mantissas (it is linear),
    renormalising whenever a mantissa passes 2^400, and each value is written
    as ldexp(mantissa, e), which underflows gracefully to 0 where the true
    value is below the double range.
    """
    sect, a, b = _recurrence_ld(n)
    x, y, z = (d[:, j].astype(_LD) for j in range(3))
    # Project the input onto the sphere in extended precision: no float64
    # vector is exactly unit, and near a pole a 1e-16 error in |d| moves
    # y_l^0 by ~l²·1e-16 (4e-10 at l = 2000).
    r = np.sqrt(x * x + y * y + z * z)
    x, y, z = x / r, y / r, z / r
    k = d.shape[0]
    out = np.zeros((n * n, k))
    s = np.sqrt(x * x + y * y)
    safe = np.where(s > 0, s, 1.0)
    ux = np.where(s > 0, x / safe, 1.0)
    uy = np.where(s > 0, y / safe, 0.0)
    sm, se = np.frexp(s)
    # seeds: mantissa/exponent of s_mm sin^m θ, and cos mφ / sin mφ, per m
    seed_m = np.zeros((n, k), dtype=_LD)
    seed_e = np.zeros((n, k), dtype=np.int64)
    trig = np.zeros((2, n, k), dtype=_LD)
    pm, pe = np.ones(k, dtype=_LD), np.zeros(k, dtype=np.int64)
    c, si = np.ones(k, dtype=_LD), np.zeros(k, dtype=_LD)
    for m in range(n):
        if m > 0:
            f, e = np.frexp(pm * sm)
            pm, pe = f, pe + se + e
            c, si = c * ux - si * uy, c * uy + si * ux
        seed_m[m], seed_e[m] = sect[m] * pm, pe
        trig[0, m], trig[1, m] = c, si
    big = _LD(2.0) ** 400
    v1 = np.zeros((2, n, k), dtype=_LD)  # mantissas of ȳ_{l-1}^{±m}
    v2 = np.zeros((2, n, k), dtype=_LD)  # mantissas of ȳ_{l-2}^{±m}
    ex = np.zeros((n, k), dtype=np.int64)  # shared exponent per (m, point)
    ms = np.arange(n)
    for l in range(n):
        # m < l from the recurrence, m = l from the seed
        if l > 0:
            al = a[l, :l, None]
            bl = b[l, :l, None]
            new = al * (z * v1[:, :l] - bl * v2[:, :l])
            v2[:, :l] = v1[:, :l]
            v1[:, :l] = new
        v1[:, l] = seed_m[l] * trig[:, l]
        v2[:, l] = 0.0
        ex[l] = seed_e[l]
        hi = np.abs(v1[:, : l + 1]).max(axis=0) > big
        if hi.any():
            v1[:, : l + 1] = np.where(hi, v1[:, : l + 1] / big, v1[:, : l + 1])
            v2[:, : l + 1] = np.where(hi, v2[:, : l + 1] / big, v2[:, : l + 1])
            ex[: l + 1] = np.where(hi, ex[: l + 1] + 400, ex[: l + 1])
        base = l * (l + 1)
        vals = np.ldexp(v1[:, : l + 1], ex[None, : l + 1].astype(np.int32)).astype(np.float64)
        out[base + ms[: l + 1]] = vals[0]
        if l > 0:
            out[base - ms[1 : l + 1]] = vals[1, 1:]
    return out


def eval_sh(dirs, n_bands: int, *, n_threads: int | None = None) -> np.ndarray:
    """Real SH basis values ``y_i(d)`` for i < n_bands² (B.3).

    Parameters
    ----------
    dirs : (..., 3) float32 or float64
        Unit vectors.  float16 is promoted to float32, integers to float64.
    n_bands : int
        Bands l = 0 … n_bands−1.
    n_threads : int, optional
        Threads over blocks of points (numpy releases the GIL); default all
        cores.

    Returns
    -------
    (..., n_bands**2) same float dtype as ``dirs``.

    >>> import numpy as np
    >>> eval_sh(np.array([[0.0, 0.0, 1.0]]), 3).shape
    (1, 9)
    >>> bool(np.isclose(eval_sh(np.array([0.0, 0.0, 1.0]), 2)[2], np.sqrt(3 / (4 * np.pi)), rtol=1e-15))
    True
    """
    n = _check_bands(n_bands)
    d, tol = _as_dirs(dirs, check_unit=False)
    dtype = d.dtype
    lead = d.shape[:-1]
    flat = d.reshape(-1, 3)
    npts = flat.shape[0]
    scaled = n > SCALED_ABOVE
    # the compiled kernel saves about 3 ns of numpy CPU time per value (bench sh)
    ker = None if scaled or npts == 0 else kernels.compiled(3e-9 * npts * n * n)
    if ker is not None:
        return _eval_compiled(ker, flat, n, tol, n_threads).reshape(lead + (n * n,))
    out = np.zeros((npts, n * n), dtype=dtype)
    if npts == 0:
        return out.reshape(lead + (n * n,))
    block = _block_size(n) if not scaled else 64
    starts = range(0, npts, block)

    def work(s):
        # the unit check runs here, per block and in parallel, not as a serial pass
        blk = flat[s : s + block]
        bad = _unit_violation(blk, tol)
        if bad is not None:
            return s + bad
        vals = _eval_block_scaled(blk, n) if scaled else _eval_block(blk, n, dtype)
        out[s : s + block] = vals.T
        return None

    bads = [b for b in thread_map(work, starts, n_threads) if b is not None]
    if bads:
        _raise_unit("dirs", flat, min(bads))
    return out.reshape(lead + (n * n,))


def _eval_compiled(ker, flat: np.ndarray, n: int, tol: float, n_threads) -> np.ndarray:
    """eval_sh's fast path by the compiled kernel (:mod:`prtbake.kernels`): (k, n²), flat's dtype."""
    flat = np.ascontiguousarray(flat)
    # The kernel writes every element of each block that it returns -1 for, and
    # a block with a bad row makes this call raise, so no element of a returned
    # array is left unwritten: zeroing it first would cost a pass over memory
    # as long as the kernel's own writes.
    out = np.empty((flat.shape[0], n * n), dtype=flat.dtype)  # noqa: TID251
    sect, a, ab = _kernel_constants(n)
    block = _block_size(n)

    unrolled = ker.unrolled.get(n)

    def work(s):
        # the kernel checks each row's length as it reads it
        if unrolled is not None:
            bad = unrolled(flat[s : s + block], sect, a, ab, tol, out[s : s + block])
        else:
            bad = ker.eval_sh_points(flat[s : s + block], n, sect, a, ab, tol, out[s : s + block])
        return s + bad if bad >= 0 else None

    bads = [b for b in thread_map(work, range(0, flat.shape[0], block), n_threads) if b is not None]
    if bads:
        _raise_unit("dirs", flat, min(bads))
    return out


def eval_plain_recurrence(dirs, n_bands: int) -> np.ndarray:
    """(k, n_bands²) float64 basis values by the fast path's normalised recurrence in plain float64, at any
    band count — without the exponent-carrying seeds :func:`eval_sh` switches to above
    :data:`SCALED_ABOVE` bands.  For studying where plain float64 fails (``prtbake study normalisation``);
    ``dirs`` (k, 3) unit vectors.
    """
    d = np.asarray(dirs, dtype=np.float64).reshape(-1, 3)
    return np.ascontiguousarray(_eval_block(d, _check_bands(n_bands), np.dtype(np.float64)).T)


def _block_size(n: int) -> int:
    """Points per block for the fast path: about 2^20 values, 2048 … 32768 points.

    Measured (bench sh): ~16384 points is best at 3 bands, 8192–16384 at 9,
    2048 at 17 — i.e. a block of roughly constant size in values.
    """
    return int(np.clip(2**20 // (n * n), 2048, 32768))


# ----------------------------------------------------------------------------
# projection / reconstruction / quadrature
# ----------------------------------------------------------------------------
def project(dirs, values, weights, n_bands: int) -> np.ndarray:
    """Project samples onto the basis (B.10): ``f_i ≈ Σ_k w_k f(d_k) y_i(d_k)``.

    Parameters
    ----------
    dirs : (n, 3) float
        Unit sample directions.
    values : (n,) or (n, C) float
        Function values at ``dirs``.
    weights : (n,) float or scalar
        Quadrature weights (solid angle per sample; 4π/n for uniform Monte
        Carlo, 1/pdf/n in general).
    n_bands : int

    Returns
    -------
    (c,) or (c, C) float64 coefficients.
    """
    n = _check_bands(n_bands)
    d = _as_dirs(dirs).reshape(-1, 3)
    v = np.asarray(values, dtype=np.float64)
    if v.ndim not in (1, 2) or v.shape[0] != d.shape[0]:
        raise ValueError(
            f"values must have shape ({d.shape[0]},) or ({d.shape[0]}, C) to match dirs, got {v.shape}"
        )
    w = np.asarray(weights, dtype=np.float64)
    if w.ndim == 0:
        w = np.full(d.shape[0], float(w))
    if w.shape != (d.shape[0],):
        raise ValueError(f"weights must be a scalar or shape ({d.shape[0]},), got {w.shape}")
    if not (np.isfinite(v).all() and np.isfinite(w).all()):
        raise ValueError("values and weights must be finite")
    y = eval_sh(d.astype(np.float64), n)
    wv = v * w if v.ndim == 1 else v * w[:, None]
    return y.T @ wv


def reconstruct(coeffs, dirs) -> np.ndarray:
    """Evaluate the expansion (B.11/B.12) at ``dirs``.

    coeffs : (c,) or (c, C);  dirs : (..., 3)  →  (...,) or (..., C).
    """
    a = np.asarray(coeffs)
    if a.ndim not in (1, 2):
        raise ValueError(f"coeffs must have shape (c,) or (c, C), got {a.shape}")
    n = n_bands_of(a.shape[0])
    y = eval_sh(dirs, n)
    return y @ a.astype(np.result_type(y.dtype, a.dtype))


def sphere_quadrature(degree: int):
    """Exact quadrature for polynomials on the sphere up to ``degree``.

    Gauss–Legendre in cosθ × uniform in φ: exact for any product of SH
    whose bands add up to at most ``degree``.

    Returns
    -------
    dirs : (n, 3) float64,  weights : (n,) float64 summing to 4π.
    """
    degree = int(degree)
    if degree < 0:
        raise ValueError(f"degree must be >= 0, got {degree}")
    nt = degree // 2 + 1
    nphi = degree + 1
    xg, wg = np.polynomial.legendre.leggauss(nt)
    phi = 2 * np.pi * (np.arange(nphi) + 0.5) / nphi
    ct = np.repeat(xg, nphi)
    st = np.sqrt(1 - ct * ct)
    ph = np.tile(phi, nt)
    dirs = np.stack([st * np.cos(ph), st * np.sin(ph), ct], axis=1)
    w = np.repeat(wg, nphi) * (2 * np.pi / nphi)
    return dirs, w


def fibonacci_sphere(n: int) -> np.ndarray:
    """(n, 3) float64 near-uniform directions (golden spiral), deterministic."""
    n = int(n)
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    k = np.arange(n) + 0.5
    z = 1 - 2 * k / n
    r = np.sqrt(np.maximum(0.0, 1 - z * z))
    phi = np.pi * (1 + np.sqrt(5.0)) * k
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


# ----------------------------------------------------------------------------
# zonal harmonics and convolution
# ----------------------------------------------------------------------------
def convolution_factors(n_bands: int) -> np.ndarray:
    """(n_bands,) √(4π/(2l+1)), the factor of B.13 and B.37."""
    l = np.arange(_check_bands(n_bands))
    return np.sqrt(4 * np.pi / (2 * l + 1))


def clamped_cosine_zonal(n_bands: int) -> np.ndarray:
    """Zonal coefficients z_l of max(0, cosθ) on y_l^0, l < n_bands, closed form.

    With A_l = √(4π/(2l+1)) z_l (the convolution factor of B.13,
    Ramamoorthi & Hanrahan 2001): A_0 = π, A_1 = 2π/3, A_l = 0 for odd
    l > 1, and for even l ≥ 2

        A_l = 2π (−1)^{l/2−1} / ((l+2)(l−1)) · C(l, l/2) / 2^l.

    The central binomial over 2^l is built by its ratio recurrence, so no
    factorial is formed and every l is finite.

    >>> A = clamped_cosine_zonal(3) * convolution_factors(3)
    >>> bool(np.allclose(A, [np.pi, 2 * np.pi / 3, np.pi / 4]))
    True
    """
    n = _check_bands(n_bands)
    A = np.zeros(n)
    A[0] = np.pi
    if n > 1:
        A[1] = 2 * np.pi / 3
    cb = 1.0  # C(l, l/2) / 2^l at l = 0
    for l in range(2, n, 2):
        cb *= (l - 1) / l  # C(l,l/2)/2^l = C(l-2,(l-2)/2)/2^(l-2) · (l−1)/l
        A[l] = 2 * np.pi * (-1) ** (l // 2 - 1) / ((l + 2) * (l - 1)) * cb
    return A / convolution_factors(n)


def _check_zonal(zonal, name="zonal") -> np.ndarray:
    z = np.asarray(zonal, dtype=np.float64)
    if z.ndim != 1 or z.shape[0] < 1:
        raise ValueError(f"{name} must be a (n_bands,) array of per-band zonal coefficients, got {z.shape}")
    return z


def rotate_zonal(zonal, direction) -> np.ndarray:
    """Coefficients of a zonal function turned so its pole points at ``direction`` (B.37).

    g_l^m = √(4π/(2l+1)) z_l y_l^m(d).

    zonal : (n_bands,) float, the m = 0 coefficient of each band.
    direction : (..., 3) unit vectors.  Returns (..., n_bands**2).
    """
    z = _check_zonal(zonal)
    n = z.shape[0]
    y = eval_sh(direction, n)
    scale = np.repeat(convolution_factors(n) * z, 2 * np.arange(n) + 1)
    return y * scale.astype(y.dtype)


def convolve(coeffs, zonal) -> np.ndarray:
    """Convolve SH coefficients with a circularly symmetric kernel (B.13).

    coeffs : (c,) or (c, C);  zonal : (n_bands,) kernel coefficients h_l^0
    with n_bands ≥ the bands of ``coeffs`` (extra kernel bands are unused).
    """
    a = np.asarray(coeffs, dtype=np.float64)
    if a.ndim not in (1, 2):
        raise ValueError(f"coeffs must have shape (c,) or (c, C), got {a.shape}")
    n = n_bands_of(a.shape[0])
    z = _check_zonal(zonal)
    if z.shape[0] < n:
        raise ValueError(f"zonal has {z.shape[0]} bands but coeffs have {n}")
    f = np.repeat(convolution_factors(n) * z[:n], 2 * np.arange(n) + 1)
    return a * (f if a.ndim == 1 else f[:, None])


def band_energy(coeffs) -> np.ndarray:
    """(n_bands,) or (n_bands, C): Σ_m (f_l^m)², rotation invariant per band."""
    a = np.asarray(coeffs, dtype=np.float64)
    n = n_bands_of(a.shape[0])
    out = np.zeros((n,) + a.shape[1:])
    np.add.at(out, band_of_each(n), a * a)
    return out


# ----------------------------------------------------------------------------
# windows against ringing
# ----------------------------------------------------------------------------
WINDOWS = ("none", "hanning", "lanczos", "gaussian", "nonnegative")


def window_weights(n_bands: int, kind: str, *, width: float | None = None, alpha: float = 0.0) -> np.ndarray:
    """(n_bands,) per-band window factors w_l.

    kind:
      "none"      w_l = 1
      "hanning"   w_l = (1 + cos(π l / W)) / 2 for l < W, else 0; W = width or n_bands
      "lanczos"   w_l = sinc(l / W) (Lanczos σ factors); W = width or n_bands
      "gaussian"  w_l = exp(−alpha · l (l+1))  (heat-kernel smoothing)
    """
    n = _check_bands(n_bands)
    l = np.arange(n, dtype=np.float64)
    W = float(width) if width is not None else float(n)
    if W <= 0:
        raise ValueError(f"width must be > 0, got {width}")
    if kind == "none":
        return np.ones(n)
    if kind == "hanning":
        return np.where(l < W, 0.5 * (1 + np.cos(np.pi * l / W)), 0.0)
    if kind == "lanczos":
        return np.sinc(l / W)
    if kind == "gaussian":
        if alpha < 0:
            raise ValueError(f"alpha must be >= 0, got {alpha}")
        return np.exp(-alpha * l * (l + 1))
    raise ValueError(f"window kind must be one of {WINDOWS[:-1]}, got {kind!r}")


def window(coeffs, kind: str = "hanning", *, width: float | None = None, alpha: float = 0.0,
           n_check: int | None = None, return_weights: bool = False):
    """Apply a per-band window to coefficients (c,) or (c, C) to reduce ringing.

    ``kind="nonnegative"`` finds the mildest Gaussian window exp(−α l(l+1))
    (smallest α, by bisection to 1e-6 relative) whose reconstruction is ≥ 0 in
    every channel on ``n_check`` Fibonacci directions (default
    max(4096, 64 · n_bands²)).  It needs a non-negative mean (f_0 ≥ 0):
    otherwise no window can succeed and ValueError is raised.  The same α is
    used for every channel so colours are not shifted.
    """
    a = np.asarray(coeffs, dtype=np.float64)
    if a.ndim not in (1, 2):
        raise ValueError(f"coeffs must have shape (c,) or (c, C), got {a.shape}")
    n = n_bands_of(a.shape[0])

    def apply(w):
        f = np.repeat(w, 2 * np.arange(n) + 1)
        return a * (f if a.ndim == 1 else f[:, None])

    if kind != "nonnegative":
        w = window_weights(n, kind, width=width, alpha=alpha)
        return (apply(w), w) if return_weights else apply(w)
    if np.any(np.atleast_1d(a[0]) < 0):
        raise ValueError("window 'nonnegative': the function's mean (coefficient 0) is negative")
    d = fibonacci_sphere(n_check or max(4096, 64 * n * n))
    y = eval_sh(d, n)

    def ok(alpha_):
        r = y @ apply(window_weights(n, "gaussian", alpha=alpha_))
        return bool(np.min(r) >= -1e-12 * max(1.0, float(np.abs(a).max())))

    if ok(0.0):
        w = np.ones(n)
        return (a.copy(), w) if return_weights else a.copy()
    lo, hi = 0.0, 1e-3
    while not ok(hi):
        lo, hi = hi, hi * 4
        if hi > 1e6:
            raise ValueError("window 'nonnegative': no Gaussian window makes the reconstruction >= 0")
    while hi - lo > 1e-6 * hi:
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if ok(mid) else (mid, hi)
    w = window_weights(n, "gaussian", alpha=hi)
    return (apply(w), w) if return_weights else apply(w)
