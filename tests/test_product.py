"""Tests of prtbake.product (tripling coefficients, B.20–B.31) against independent references.

References: exact Wigner 3j symbols (Racah's formula in rational arithmetic)
turned into real harmonics of prtbake's convention through the complex
Condon–Shortley ones, and Gauss–Legendre × uniform-φ quadrature of products
of eval_sh values (exact for band-limited integrands).
"""

import itertools
import math
from fractions import Fraction
from functools import lru_cache

import numpy as np
import pytest

from prtbake import product, sh

# --- tolerances, each with its reason ---------------------------------------
#: The SH core's accuracy target for Gaunt coefficients and product projections against
#: exact quadrature (sums of ~10³ float64 terms of size ≤ 1).
TOL_QUAD = 1e-12
#: Against the exact 3j reference: both sides are a handful of correctly
#: rounded operations on O(1) numbers, so a few ulps.
TOL_EXACT = 1e-14
#: Quadrature value of a coefficient the selection rules allow but the table
#: leaves out (an accidental zero of a 3j symbol): float64 rounding only.
TOL_DROPPED = 1e-14
#: Two float64 routes to the same O(1) number (different summation order):
#: a few ulps.
TOL_ULPS = 1e-15


@pytest.fixture
def rng():
    return np.random.default_rng(20240611)


# --- independent references ---------------------------------------------------
@lru_cache(maxsize=None)
def wigner3j(j1, j2, j3, m1, m2, m3) -> float:
    """Wigner 3j symbol from Racah's formula, exact until the final square root."""
    if m1 + m2 + m3 != 0 or not abs(j1 - j2) <= j3 <= j1 + j2:
        return 0.0
    if abs(m1) > j1 or abs(m2) > j2 or abs(m3) > j3:
        return 0.0
    f = math.factorial
    s = Fraction(0)
    for t in range(max(0, j2 - j3 - m1, j1 - j3 + m2), min(j1 + j2 - j3, j1 - m1, j2 + m2) + 1):
        s += Fraction((-1) ** t, f(t) * f(j3 - j2 + t + m1) * f(j3 - j1 + t - m2)
                      * f(j1 + j2 - j3 - t) * f(j1 - t - m1) * f(j2 - t + m2))
    if s == 0:
        return 0.0
    tri = Fraction(f(j1 + j2 - j3) * f(j1 - j2 + j3) * f(-j1 + j2 + j3), f(j1 + j2 + j3 + 1))
    sq = tri * f(j1 + m1) * f(j1 - m1) * f(j2 + m2) * f(j2 - m2) * f(j3 + m3) * f(j3 - m3) * s * s
    sign = (-1) ** (j1 - j2 - m3) * (1 if s > 0 else -1)
    return sign * math.sqrt(sq)


def complex_gaunt(l1, mu1, l2, mu2, l3, mu3) -> float:
    """∫ Y_l1^mu1 Y_l2^mu2 Y_l3^mu3 dω for Condon–Shortley complex harmonics."""
    return (math.sqrt((2 * l1 + 1) * (2 * l2 + 1) * (2 * l3 + 1) / (4 * math.pi))
            * wigner3j(l1, l2, l3, 0, 0, 0) * wigner3j(l1, l2, l3, mu1, mu2, mu3))


def real_from_complex(m):
    """{mu: U} with y_l^m (prtbake, no CS phase) = Σ_mu U Y_l^mu (CS complex).

    From y = √2 (−1)^m Re Y^m (m > 0), √2 (−1)^m Im Y^|m| (m < 0), Y^0 (m = 0)
    and conj(Y^mu) = (−1)^mu Y^−mu.
    """
    if m == 0:
        return {0: 1.0}
    r = 1 / math.sqrt(2)
    if m > 0:
        return {m: (-1) ** m * r, -m: r}
    am = -m
    return {am: -1j * (-1) ** m * r, -am: 1j * r}


def exact_real_gaunt(n_i, n_j, n_k) -> np.ndarray:
    out = np.zeros((n_i**2, n_j**2, n_k**2))
    for i, j, k in itertools.product(range(n_i**2), range(n_j**2), range(n_k**2)):
        (l1, m1), (l2, m2), (l3, m3) = sh.sh_lm(i), sh.sh_lm(j), sh.sh_lm(k)
        v = 0j
        for (u1, c1), (u2, c2), (u3, c3) in itertools.product(
                real_from_complex(m1).items(), real_from_complex(m2).items(),
                real_from_complex(m3).items()):
            if u1 + u2 + u3 == 0:
                v += c1 * c2 * c3 * complex_gaunt(l1, u1, l2, u2, l3, u3)
        assert abs(v.imag) < 1e-15
        out[i, j, k] = v.real
    return out


def quadrature_gaunt(n_i, n_j, n_k) -> np.ndarray:
    """∫ y_i y_j y_k under a rule exact for the degree (n_i−1)+(n_j−1)+(n_k−1)."""
    d, w = sh.sphere_quadrature(n_i + n_j + n_k - 3)
    yi, yj, yk = sh.eval_sh(d, n_i), sh.eval_sh(d, n_j), sh.eval_sh(d, n_k)
    return np.einsum("g,gi,gj,gk->ijk", w, yi, yj, yk, optimize=True)


def random_coeffs(rng, n, *channels):
    return rng.normal(size=(n * n, *channels)) / (1 + np.repeat(np.arange(n), 2 * np.arange(n) + 1))[
        (slice(None),) + (None,) * len(channels)]


# --- Gaunt coefficients ---------------------------------------------------------
def test_symmetric_in_i_j_k():
    g = product.gaunt(6).dense()
    for perm in itertools.permutations(range(3)):
        assert np.array_equal(g, g.transpose(perm)), perm


@pytest.mark.parametrize("bands", [(4, 4, 4), (5, 3, 4), (2, 4, 3)])
def test_matches_exact_wigner_3j_reference(bands):
    ref = exact_real_gaunt(*bands)
    got = product.gaunt(*bands).dense()
    assert np.abs(got - ref).max() <= TOL_EXACT


@pytest.mark.parametrize("bands", [(9, 9, 9), (8, 4, 6), (3, 7, 5), (1, 5, 5)])
def test_matches_quadrature_of_triple_products(bands):
    ref = quadrature_gaunt(*bands)
    got = product.gaunt(*bands).dense()
    assert np.abs(got - ref).max() <= TOL_QUAD


def test_known_values():
    g = product.gaunt(3).dense()
    y00 = 0.5 / math.sqrt(math.pi)
    assert g[0, 0, 0] == pytest.approx(y00, abs=TOL_ULPS)
    # ∫ y_0 y_i y_j = δ_ij / √(4π)  (orthonormality)
    assert np.abs(g[0] - np.eye(9) * y00).max() <= TOL_ULPS
    # C_{3,3,k}: coefficients of (y_1^1)² = (3/4π) x², written from B.3 by hand:
    # x² = 1/3 + (x² − y²)/2 − (3z² − 1)/6, with y_2^2 = √(15/16π)(x² − y²) and
    # y_2^0 = √(5/16π)(3z² − 1)
    expect = np.zeros(9)
    expect[0] = 3 / (4 * math.pi) / 3 / y00
    expect[8] = 3 / (4 * math.pi) / 2 / math.sqrt(15 / (16 * math.pi))
    expect[6] = -3 / (4 * math.pi) / 6 / math.sqrt(5 / (16 * math.pi))
    assert np.abs(g[3, 3] - expect).max() <= TOL_ULPS


def test_selection_rules_and_no_spurious_entries():
    bands = (9, 7, 8)
    g = product.gaunt(*bands)
    l1, m1 = (np.array(v) for v in zip(*map(sh.sh_lm, g.i)))
    l2, m2 = (np.array(v) for v in zip(*map(sh.sh_lm, g.j)))
    l3, m3 = (np.array(v) for v in zip(*map(sh.sh_lm, g.k)))
    assert ((np.abs(l2 - l3) <= l1) & (l1 <= l2 + l3)).all()
    assert ((l1 + l2 + l3) % 2 == 0).all()
    a1, a2, a3 = np.abs(m1), np.abs(m2), np.abs(m3)
    assert ((a1 == a2 + a3) | (a1 == np.abs(a2 - a3))).all()
    assert (((m1 < 0).astype(int) + (m2 < 0) + (m3 < 0)) % 2 == 0).all()
    assert (np.abs(g.value) > 1e-12).all()  # no rounding noise stored as an entry
    # the dense table is exactly zero wherever the band rules fail
    dense = g.dense()
    L1 = sh.band_of_each(bands[0])[:, None, None]
    L2 = sh.band_of_each(bands[1])[None, :, None]
    L3 = sh.band_of_each(bands[2])[None, None, :]
    bad = (L1 < np.abs(L2 - L3)) | (L1 > L2 + L3) | ((L1 + L2 + L3) % 2 == 1)
    assert bad.sum() > 0 and not dense[bad].any()
    # every entry left out (accidental 3j zeros included) is zero by quadrature
    ref = quadrature_gaunt(*bands)
    missing = dense == 0
    assert np.abs(ref[missing]).max() <= TOL_DROPPED


def test_accidental_zeros_are_dropped():
    # search the exact 3j symbols for zeros the selection rules allow
    g = product.gaunt(6)
    found = 0
    for i, j, k in itertools.product(range(36), repeat=3):
        (l1, m1), (l2, m2), (l3, m3) = sh.sh_lm(i), sh.sh_lm(j), sh.sh_lm(k)
        if (l1 + l2 + l3) % 2 or not abs(l2 - l3) <= l1 <= l2 + l3 or not (m1 >= 0 and m2 >= 0 and m3 >= 0):
            continue
        if m1 == m2 + m3 and wigner3j(l1, l2, l3, m1, -m2, -m3) == 0.0:
            found += 1
            assert g.dense()[i, j, k] == 0.0
    assert found > 0  # the case exists at these bands, so the test has teeth


def test_cached_and_read_only():
    g = product.gaunt(5, 4, 3)
    assert product.gaunt(5, 4, 3) is g
    with pytest.raises(ValueError):
        g.value[0] = 1.0
    assert g.indptr[-1] == g.nnz and (np.diff(g.indptr) >= 0).all()
    rows = np.repeat(np.arange(25), np.diff(g.indptr))
    assert np.array_equal(rows, g.i)


# --- products ---------------------------------------------------------------------
def projected_product(a, b, n):
    """Project the pointwise product ã·b̃ onto n bands under exact quadrature."""
    na, nb = sh.n_bands_of(a.shape[0]), sh.n_bands_of(b.shape[0])
    d, w = sh.sphere_quadrature((na - 1) + (nb - 1) + (n - 1))
    f = sh.reconstruct(a, d) * sh.reconstruct(b, d)
    return sh.project(d, f, w, n)


@pytest.mark.parametrize("na, nb, n", [(4, 5, 5), (4, 5, 8), (6, 3, 2), (3, 3, 11), (1, 4, 4)])
def test_product_project_equals_projected_pointwise_product(rng, na, nb, n):
    a, b = random_coeffs(rng, na), random_coeffs(rng, nb)
    ref = projected_product(a, b, n)
    got = product.product_project(a, b, n)
    assert got.shape == (n * n,)
    assert np.abs(got - ref).max() <= TOL_QUAD


def test_full_product_reconstructs_pointwise(rng):
    a, b = random_coeffs(rng, 5), random_coeffs(rng, 4)
    c = product.product_project(a, b, 5 + 4 - 1)  # band-limited: nothing truncated
    d = sh.fibonacci_sphere(500)
    assert np.abs(sh.reconstruct(c, d) - sh.reconstruct(a, d) * sh.reconstruct(b, d)).max() <= TOL_QUAD


def test_product_default_bands_and_commutes(rng):
    a, b = random_coeffs(rng, 3), random_coeffs(rng, 5)
    c = product.product_project(a, b)
    assert c.shape == (25,)
    assert np.abs(c - product.product_project(b, a)).max() <= TOL_ULPS


def test_product_with_channels(rng):
    a, b = random_coeffs(rng, 4, 3), random_coeffs(rng, 3, 3)
    both = product.product_project(a, b, 5)
    assert both.shape == (25, 3)
    for ch in range(3):
        assert np.abs(both[:, ch] - projected_product(a[:, ch], b[:, ch], 5)).max() <= TOL_QUAD
    b1 = b[:, 0]
    left = product.product_project(a, b1, 5)
    right = product.product_project(b1, a, 5)
    for ch in range(3):
        ref = projected_product(a[:, ch], b1, 5)
        assert np.abs(left[:, ch] - ref).max() <= TOL_QUAD
        assert np.abs(right[:, ch] - ref).max() <= TOL_QUAD


def test_transfer_matrix_applies_product(rng):
    b = random_coeffs(rng, 4)
    for n, n_out in ((4, None), (5, 3), (3, 6)):
        a = random_coeffs(rng, n)
        m = product.transfer_matrix(b, n, n_out=n_out)
        no = n if n_out is None else n_out
        assert m.shape == (no * no, n * n)
        assert np.abs(m @ a - product.product_project(a, b, no)).max() <= 1e-14
    m = product.transfer_matrix(b)
    assert m.shape == (16, 16) and np.abs(m - m.T).max() <= TOL_ULPS  # symmetric (C_ijk = C_jik)
    # per-channel b gives one matrix per channel
    b3 = random_coeffs(rng, 3, 2)
    m3 = product.transfer_matrix(b3, 4)
    assert m3.shape == (2, 16, 16)
    for ch in range(2):
        assert np.abs(m3[ch] - product.transfer_matrix(b3[:, ch], 4)).max() <= TOL_ULPS


# --- errors ------------------------------------------------------------------------
@pytest.mark.parametrize("call, exc, match", [
    (lambda: product.gaunt(0), ValueError, "n_i must be >= 1"),
    (lambda: product.gaunt(3, 0), ValueError, "n_j must be >= 1"),
    (lambda: product.gaunt(3, 3, 2.0), TypeError, "n_k must be an integer"),
    (lambda: product.product_project(np.zeros(5), np.zeros(4)), ValueError, "a: length 5"),
    (lambda: product.product_project(np.zeros(4), np.zeros((3, 2))), ValueError, "b: length 3"),
    (lambda: product.product_project(np.zeros((4, 2, 2)), np.zeros(4)), ValueError, r"a must have shape \(c,\) or \(c, C\)"),
    (lambda: product.product_project(np.zeros((4, 2)), np.zeros((9, 3))), ValueError, "same number of channels"),
    (lambda: product.product_project(np.zeros(4), np.zeros(4), 0), ValueError, "n_bands must be >= 1"),
    (lambda: product.product_project(np.zeros(4), np.zeros(4), 2.5), TypeError, "n_bands must be an integer"),
    (lambda: product.product_project(np.full(4, np.nan), np.zeros(4)), ValueError, "a must be finite"),
    (lambda: product.product_project(np.zeros(4, complex), np.zeros(4)), TypeError, "a must be a real"),
    (lambda: product.transfer_matrix(np.zeros(3)), ValueError, "b: length 3"),
    (lambda: product.transfer_matrix(np.zeros(4), 0), ValueError, "n_bands must be >= 1"),
    (lambda: product.transfer_matrix(np.zeros(4), n_out=-1), ValueError, "n_out must be >= 1"),
])
def test_bad_input_names_the_argument(call, exc, match):
    with pytest.raises(exc, match=match):
        call()


def test_exact_zero_test_agrees_with_reference_3j():
    # the module's own exact zero test, against the independent Racah evaluation above
    for j1, j2, j3 in itertools.product(range(6), repeat=3):
        for m1 in range(-j1, j1 + 1):
            for m2 in range(-j2, j2 + 1):
                m3 = -m1 - m2
                want = wigner3j(j1, j2, j3, m1, m2, m3) == 0.0
                assert product.three_j_vanishes(j1, j2, j3, m1, m2, m3) == want
