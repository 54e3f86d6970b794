"""The Euler routes: closed-form z-rotations, ZYZ and Křivánek's approximation.

D(Rz(φ)) is closed form per band (row m: cos(mφ) at column m, −sin(mφ) at
column −m).  A y-rotation is conjugated into one about z by the fixed ±90°
x-rotation blocks X± (Ry(β) = Rx(−90°) Rz(β) Rx(90°)), so the exact ZYZ
route is D = Z(α) X₋ Z(β) X₊ Z(γ); Křivánek et al.'s route replaces the
y-rotation by its second-order Taylor expansion in the y-generator G,
with the error bound :func:`krivanek_error`.  X₊ and G are built once per
band (:func:`fixed_blocks`) and kept.
"""

from __future__ import annotations

import numpy as np

from ..parallel import one_blas_thread
from ..validate import check_bands, check_finite, float_array
from .ivanic import BAND1_INDEX, ivanic_band, ivanic_blocks

__all__ = ["KRIVANEK_TOL", "z_rotation", "y_generator", "krivanek_error", "z_block", "fixed_blocks", "zyz_blocks"]

#: Default bound on the spectral-norm error of a "krivanek" rotation (see
#: :func:`krivanek_error`): 1e-3 is well below what shading shows, and allows
#: y-angles up to 0.18/(n_bands−1) rad (≈ 3.4° at n_bands = 4).
KRIVANEK_TOL = 1e-3


# ----------------------------------------------------------------------------
# closed-form z rotations, the fixed ±90° x-rotations, Euler and Křivánek
# ----------------------------------------------------------------------------
def _cos_sin_m(phi: np.ndarray, l: int):
    """cos(mφ), sin(mφ) for m = −l … l: two (2l+1, k) arrays."""
    x = np.arange(-l, l + 1, dtype=np.float64)[:, None] * phi[None, :]
    return np.cos(x), np.sin(x)


def _z_left(M, c, s):
    """Z(φ) @ M on K-last blocks: row m → cos(mφ) M[m] − sin(mφ) M[−m]."""
    return M * c[:, None, :] - M[::-1] * s[:, None, :]


def _z_right(M, c, s):
    """M @ Z(φ) on K-last blocks: column n → cos(nφ) M[:, n] + sin(nφ) M[:, −n]."""
    return M * c[None, :, :] + M[:, ::-1] * s[None, :, :]


def z_block(phi: np.ndarray, l: int) -> np.ndarray:
    """(2l+1, 2l+1, k) blocks of Rz(φ): cos(mφ) on the diagonal, −sin(mφ) at (m, −m)."""
    c, s = _cos_sin_m(phi, l)
    out = np.zeros((2 * l + 1, 2 * l + 1, phi.shape[0]))
    i = np.arange(2 * l + 1)
    out[i, i] = c
    out[i, i[::-1]] -= s  # m = 0 lands on the diagonal too, with sin(0) = 0
    return out


_fixed: dict = {"n": 0}


def _generator_blocks(axis3: np.ndarray, n: int) -> list:
    """Per-band generators G_l = dD_l(R(θ))/dθ at θ = 0 for the rotation about an axis.

    axis3 : (9,) the 3×3 generator dR/dθ at 0, row-major.  D_l(R) is the
    bilinear recurrence step B(D_1, D_{l−1}); differentiating at R = I gives
    the linear recursion G_l = B(G_1, I) + B(I, G_{l−1}).  Unlike the
    recurrence for D itself (whose rounding errors grow geometrically past
    l ≈ 40, see the study) this one stays at ~l ulp; it runs in extended
    precision.
    """
    ld = np.longdouble
    G1 = np.asarray(axis3, dtype=ld)[BAND1_INDEX].reshape(3, 3, 1)
    E1 = np.eye(3, dtype=ld).reshape(9)[BAND1_INDEX].reshape(3, 3, 1)
    out = [np.zeros((1, 1), dtype=ld)]
    if n > 1:
        out.append(G1[:, :, 0].copy())
    prevT = G1.transpose(1, 0, 2)
    for l in range(2, n):
        prevT = (ivanic_band(G1, np.eye(2 * l - 1, dtype=ld)[:, :, None], l)
                 + ivanic_band(E1, prevT, l))
        G = prevT[:, :, 0].T
        out.append(0.5 * (G - G.T))  # exactly antisymmetric
    return out


#: Up to this band X₊ comes from the Ivanic recurrence run in extended
#: precision at the exact matrix Rx(90°) (its growing error is still below
#: 1e-17 there); above it, from the eigenvectors of the x-generator.
_X_RECURRENCE_UPTO = 40


def fixed_blocks(n: int) -> dict:
    """Per-band X₊ = D(Rx(+90°)), G_y = dD(Ry(β))/dβ|₀ and G_y², bands < n (cached).

    Since Ry(β) = Rx(−90°) Rz(β) Rx(90°), D(Ry(β)) = X₋ Z(β) X₊ with
    X₋ = X₊ᵀ.  X₊ is the Ivanic recurrence in extended precision at the
    exact integer matrix Rx(90°) up to band :data:`_X_RECURRENCE_UPTO`;
    above it that recurrence loses digits (geometrically, see the study),
    so X₊ = exp((π/2) G_x) is taken from the eigen-decomposition of the
    Hermitian i·G_x instead (eigenvalues m = −l … l, gaps of 1: well
    conditioned), orthogonal and accurate to ~1e-15 at every band.

    Returns the module's cache, a dict with ``n`` (bands held, ≥ the
    argument) and the per-band lists ``X``, ``G`` and ``G2``, float64
    (2l+1, 2l+1) each: read them, do not change them.
    """
    if _fixed["n"] < n:
        m_rec = min(n, _X_RECURRENCE_UPTO + 1)
        D1 = np.array([1, 0, 0, 0, 0, -1, 0, 1, 0], dtype=np.longdouble)[BAND1_INDEX].reshape(3, 3, 1)
        X = [b[:, :, 0].astype(np.float64) for b in ivanic_blocks(D1, m_rec)]
        if n > m_rec:
            Gx = _generator_blocks(np.array([0, 0, 0, 0, 0, -1, 0, 1, 0]), n)
            with one_blas_thread():  # small eigen-problems: threads only spin
                for l in range(m_rec, n):
                    lam, V = np.linalg.eigh(1j * Gx[l].astype(np.float64))
                    X.append(np.ascontiguousarray(((V * np.exp(-0.5j * np.pi * lam)) @ V.conj().T).real))
        Gy = [g.astype(np.float64) for g in _generator_blocks(np.array([0, 0, 1, 0, 0, 0, -1, 0, 0]), n)]
        _fixed.update(n=n, X=X, G=Gy, G2=[g @ g for g in Gy])
    return _fixed


def y_generator(n_bands: int) -> list:
    """Per-band generators G_l = dD_l(Ry(β))/dβ at β = 0, (2l+1, 2l+1) float64.

    D_l(Ry(β)) = exp(β G_l); G_l is antisymmetric with eigenvalues i·m,
    |m| ≤ l, so ‖G_l‖₂ = l.  Built by the differentiated Ivanic recurrence
    in extended precision.

    >>> G = y_generator(3)
    >>> [g.shape for g in G], bool(np.allclose(G[2], -G[2].T))
    ([(1, 1), (3, 3), (5, 5)], True)
    """
    n = check_bands(n_bands)
    return [g.copy() for g in fixed_blocks(n)["G"][:n]]


def zyz_blocks(alpha, beta, gamma, n: int, krivanek: bool = False) -> list:
    """K-last blocks of Z(α) Y(β) Z(γ); Y exact (X₋ Z(β) X₊) or Taylor-2 (Křivánek)."""
    fx = fixed_blocks(n)
    k = alpha.shape[0]
    blocks = [np.ones((1, 1, k))]
    for l in range(1, n):
        w = 2 * l + 1
        if krivanek:
            M = (np.eye(w)[:, :, None] + fx["G"][l][:, :, None] * beta
                 + fx["G2"][l][:, :, None] * (0.5 * beta * beta))
        else:
            Xp = fx["X"][l]
            cb, sb = _cos_sin_m(beta, l)
            M = Xp[:, :, None] * cb[:, None, :] - Xp[::-1, :, None] * sb[:, None, :]  # Z(β) X₊
            M = (Xp.T @ M.reshape(w, w * k)).reshape(w, w, k)  # X₋ Z(β) X₊
        ca, sa = _cos_sin_m(alpha, l)
        cg, sg = _cos_sin_m(gamma, l)
        blocks.append(_z_right(_z_left(M, ca, sa), cg, sg))
    return blocks


def krivanek_error(beta, n_bands: int) -> np.ndarray:
    """Spectral-norm error of the "krivanek" rotation with y-angle β, over bands < n.

    The Taylor-2 y-rotation of band l is p(βG_l) with p(x) = 1 + x + x²/2
    and G_l normal with eigenvalues i·m, |m| ≤ l; the z-rotations around it
    are exact and orthogonal.  So the band-l error ‖D̃_l − D_l‖₂ is exactly
    max_m |e^{imβ} − p(imβ)| = |e^{ix} − 1 − ix + x²/2| at x = lβ, which
    grows with x: the worst band is l = n_bands − 1.  ≈ x³/6 for small x,
    ≈ x²/2 for large.  The ZYZ β is never more than the rotation angle.

    beta : (...) float radians.  Returns (...) float64.

    >>> float(krivanek_error(0.0, 4))
    0.0
    >>> bool(abs(krivanek_error(1e-2, 4) / ((3e-2) ** 3 / 6) - 1) < 1e-3)
    True
    """
    n = check_bands(n_bands)
    x = np.abs(np.asarray(beta, dtype=np.float64)) * (n - 1)
    # the series Σ_{j≥3} (ix)^j / j! for x ≤ 2 (no cancellation), closed form above
    xs = np.minimum(x, 2.0)
    re, im, term = np.zeros_like(x), np.zeros_like(x), np.ones_like(x)
    for j in range(1, 30):
        term = term * xs / j
        if j >= 3:
            sign = 1.0 if j % 4 in (0, 1) else -1.0
            if j % 2:
                im = im + sign * term
            else:
                re = re + sign * term
    series = np.hypot(re, im)
    direct = np.hypot(np.cos(x) - 1 + 0.5 * x * x, np.sin(x) - x)
    return np.where(x <= 2.0, series, direct)


def z_rotation(phi, n_bands: int) -> np.ndarray:
    """Closed-form D of Rz(φ): (n², n²), or (K, n², n²) for φ of shape (K,).

    Row (l, m) holds cos(mφ) at column (l, m) and −sin(mφ) at (l, −m).

    >>> from prtbake.rotation import euler_zyz_to_matrix, sh_rotation
    >>> bool(np.allclose(z_rotation(0.4, 3), sh_rotation(euler_zyz_to_matrix(0.4, 0, 0), 3)))
    True
    """
    n = check_bands(n_bands)
    p = float_array(phi, "phi").astype(np.float64)
    check_finite(p, "phi")
    if p.ndim > 1:
        raise ValueError(f"phi must be a scalar or (K,), got shape {p.shape}")
    pk = np.atleast_1d(p)
    out = np.zeros((pk.shape[0], n * n, n * n))
    out[:, 0, 0] = 1
    for l in range(1, n):
        i = l * l
        out[:, i:i + 2 * l + 1, i:i + 2 * l + 1] = z_block(pk, l).transpose(2, 0, 1)
    return out if p.ndim else out[0]
