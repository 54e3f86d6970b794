"""Tests of prtbake.sh against independent references.

References: scipy.special.sph_harm_y (Condon–Shortley, complex), a 50-digit
mpmath evaluation of B.3–B.8 with exact factorials, scipy's Legendre
polynomials, and Gauss–Legendre × uniform-φ quadrature (exact for
polynomials, hence for products of band-limited functions).
"""

import math

import numpy as np
import pytest

from prtbake import sh

scipy_special = pytest.importorskip("scipy.special")

# --- tolerances, each with its reason ---------------------------------------
#: The SH core's accuracy target for eval_sh against an independent reference (absolute).
TOL_EVAL = 1e-13
#: scipy's own float64 recurrence drifts by ~7e-13 at l = 150 (measured
#: against the 50-digit reference below); agreement with scipy at high l can
#: only be asked to that level plus headroom.
TOL_SCIPY_HIGH_L = 2e-12
#: Highest l where scipy itself stays within TOL_EVAL of the exact value on
#: random directions (it reaches 1.3e-13 at l = 50).
L_SCIPY_EXACT = 40
#: Addition theorem at l = 500 and 2000 (the SH core's target), relative.
TOL_ADDITION = 1e-12
#: float32 path vs float64 for l <= 16, relative to the band's scale
#: sqrt((2l+1)/4π) (a value's magnitude can be near zero; the band's scale is
#: what float32's 6e-8 rounding is relative to).
TOL_F32 = 1e-6
#: Orthonormality Gram matrix under exact quadrature, spectral norm (the SH core's target).
TOL_GRAM = 1e-13
#: Projection + reconstruction of a band-limited function (the SH core's target).
TOL_ROUNDTRIP = 1e-12
#: Closed forms evaluated in float64: a few ulps of π.
TOL_CLOSED = 1e-14
#: Quadrature checks of sums of O(1) terms: float64 rounding over ~10³ terms.
TOL_QUAD = 1e-12


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


def random_dirs(rng, n):
    d = rng.normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def near_pole_dirs():
    """Directions within 1e-12 … 1e-3 rad of either pole, and on the equator."""
    out = []
    for t in (1e-12, 1e-9, 1e-7, 1e-3):
        for p in (0.3, 2.0, -2.5):
            for th in (t, np.pi - t):
                out.append([np.sin(th) * np.cos(p), np.sin(th) * np.sin(p), np.cos(th)])
    out += [[0, 0, 1.0], [0, 0, -1.0], [1.0, 0, 0], [0.6, 0.8, 0.0]]
    d = np.array(out)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def scipy_real_sh(l, m, d):
    """Our convention from scipy's complex Condon–Shortley harmonics."""
    theta = np.arctan2(np.hypot(d[:, 0], d[:, 1]), d[:, 2])  # accurate near the poles
    phi = np.arctan2(d[:, 1], d[:, 0])
    c = scipy_special.sph_harm_y(l, abs(m), theta, phi)
    if m > 0:
        return math.sqrt(2) * (-1) ** m * c.real
    if m < 0:
        return math.sqrt(2) * (-1) ** m * c.imag
    return c.real


def mp_real_sh(l, m, d, mp):
    """B.3–B.8 with exact factorials in 50-digit arithmetic, at d / |d|.

    The float64 input is not exactly unit; near a pole y_l^0 moves by
    l²/2 · |y| per unit of z, so the reference is taken on the sphere (the
    input projected onto it exactly), as eval_sh's high-band path does.
    """
    x, y, z = (mp.mpf(float(v)) for v in d)
    r = mp.sqrt(x * x + y * y + z * z)
    x, y, z = x / r, y / r, z / r
    am = abs(m)
    s = mp.sqrt(x * x + y * y)
    pmm = mp.fac2(2 * am - 1) * s**am if am else mp.mpf(1)
    if l == am:
        p = pmm
    else:
        p0, p1 = pmm, z * (2 * am + 1) * pmm
        for ll in range(am + 2, l + 1):
            p0, p1 = p1, (z * (2 * ll - 1) * p1 - (ll + am - 1) * p0) / (ll - am)
        p = p1
    k = mp.sqrt((2 * l + 1) / (4 * mp.pi) * mp.factorial(l - am) / mp.factorial(l + am))
    # (cos, sin)(|m| φ) as (x + iy)^|m| / s^|m|: exact where x or y is exactly 0 (atan2 gives π/2 to 50
    # digits there, and cos of it is 1e-51, not 0)
    e = mp.mpc(x, y) ** am / s**am if am and s else mp.mpc(1, 0)
    if m > 0:
        return mp.sqrt(2) * k * e.real * p
    if m < 0:
        return mp.sqrt(2) * k * e.imag * p
    return k * p


# --- indexing ------------------------------------------------------------------
def test_index_round_trip():
    for i in range(400):
        l, m = sh.sh_lm(i)
        assert sh.sh_index(l, m) == i and -l <= m <= l
    assert sh.n_coeffs(5) == 25
    with pytest.raises(ValueError, match="l >= 0"):
        sh.sh_index(1, 2)
    with pytest.raises(ValueError, match="n_bands"):
        sh.n_coeffs(0)
    with pytest.raises(TypeError, match="n_bands"):
        sh.n_coeffs(2.0)


# --- eval_sh against scipy and mpmath -----------------------------------------
def test_low_bands_match_closed_form(rng):
    """The B.3 definitions spelled out (not the appendix's faulty table)."""
    d = random_dirs(rng, 50)
    x, y, z = d.T
    y_ = sh.eval_sh(d, 3)
    c1, c2 = math.sqrt(3 / (4 * math.pi)), math.sqrt(15 / (4 * math.pi))
    expect = np.stack([
        np.full_like(x, 0.5 / math.sqrt(math.pi)),
        c1 * y, c1 * z, c1 * x,
        c2 * x * y, c2 * y * z, math.sqrt(5 / (16 * math.pi)) * (3 * z * z - 1),
        c2 * x * z, 0.5 * c2 * (x * x - y * y),
    ], axis=1)
    np.testing.assert_allclose(y_, expect, rtol=0, atol=TOL_CLOSED)


@pytest.mark.parametrize("kind", ["random", "near_pole"])
def test_eval_matches_scipy_low_l(rng, kind):
    d = random_dirs(rng, 200) if kind == "random" else near_pole_dirs()
    y_ = sh.eval_sh(d, L_SCIPY_EXACT + 1)
    for l in range(L_SCIPY_EXACT + 1):
        for m in range(-l, l + 1):
            err = np.abs(y_[:, sh.sh_index(l, m)] - scipy_real_sh(l, m, d)).max()
            assert err <= TOL_EVAL, (l, m, err)


@pytest.mark.parametrize("kind", ["random", "near_pole"])
def test_eval_matches_scipy_to_l150(rng, kind):
    d = random_dirs(rng, 100) if kind == "random" else near_pole_dirs()
    y_ = sh.eval_sh(d, 151)
    for l in list(range(41, 151, 7)) + [86, 100, 150]:
        for m in range(-l, l + 1):
            err = np.abs(y_[:, sh.sh_index(l, m)] - scipy_real_sh(l, m, d)).max()
            assert err <= TOL_SCIPY_HIGH_L, (l, m, err)


@pytest.mark.parametrize("l", [86, 100, 150])
def test_eval_matches_exact_reference_high_l(rng, l):
    mp = pytest.importorskip("mpmath")
    mp.mp.dps = 50
    d = np.vstack([random_dirs(rng, 6), near_pole_dirs()[::5]])
    y_ = sh.eval_sh(d, l + 1)
    for m in sorted({-l, -l + 1, -77 % l - l // 2, -5, -1, 0, 1, 2, 33, l - 1, l}):
        if abs(m) > l:
            continue
        for k in range(d.shape[0]):
            ref = float(mp_real_sh(l, m, d[k], mp))
            assert abs(y_[k, sh.sh_index(l, m)] - ref) <= TOL_EVAL, (l, m, k)


def cartesian_near_pole_dirs():
    """Unit vectors written in Cartesian form, 1e-3 … 1e-9 rad off each pole: (ε cos p, ε sin p, ±1)/|·|.

    Their z is within 5e-19 … 5e-7 of ±1, so 1 − z² keeps almost none of
    sin θ's digits (at 1e-7 rad, z = −0.9999999999999951 carries sin θ to
    1 %); only x and y do.
    """
    out = []
    for t in (1e-3, 1e-5, 1e-7, 1e-9):
        for p in (np.pi / 2, 0.3, -2.5):  # p = π/2 gives (0, ε, ±1): x exactly 0
            for pole in (1.0, -1.0):
                out.append([math.tan(t) * math.cos(p) if p != np.pi / 2 else 0.0, math.tan(t) * math.sin(p), pole])
    d = np.array(out)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


@pytest.mark.parametrize("l", [1, 2, 7, 23, 24, 25, 60, 150])
def test_eval_near_the_poles_keeps_every_digit(l):
    """Relative to a 50-digit evaluation at the input's own x, y, z (θ = atan2(√(x²+y²), z)), to 1e-13.

    A reference that takes θ = arccos(z) of the rounded z is itself off near
    the poles: at (0, 1e-7, −1)/|·|, l = 150, m = −1 it reads −5.14806e-05
    where the input's true value is −5.20832e-05 (1.2 %); eval_sh takes
    sin^|m| θ (cos, sin)(|m| φ) from x and y (the azimuth rows, and the
    scaled path's s = √(x² + y²)), never from 1 − z².  The bound is
    relative because the values fall as sin^|m| θ, far below an absolute
    1e-13 (1e-13 is TOL_EVAL, with room for the recurrence's ~l ulps); a
    reference below 1e-290 is compared absolutely (ldexp underflows there).
    """
    mp = pytest.importorskip("mpmath")
    mp.mp.dps = 50
    d = cartesian_near_pole_dirs()
    y_ = sh.eval_sh(d, l + 1)
    ms = range(-l, l + 1) if l <= 25 else sorted({-l, -l // 2, -3, -1, 0, 1, 2, l // 3, l})
    for m in ms:
        for k in range(d.shape[0]):
            ref = float(mp_real_sh(l, m, d[k], mp))
            got = y_[k, sh.sh_index(l, m)]
            assert abs(got - ref) <= TOL_EVAL * abs(ref) + 1e-290, (l, m, d[k].tolist(), got, ref)
    if l == 150:  # the point of the reported regression, spelled out
        dd = np.array([0.0, 1e-7, -1.0]) / math.hypot(1e-7, 1.0)
        v = sh.eval_sh(dd[None], 151)[0, sh.sh_index(150, -1)]
        assert abs(v - float(mp_real_sh(150, -1, dd, mp))) <= TOL_EVAL * abs(v)
        assert abs(v / -5.2083171411e-05 - 1) < 1e-9


@pytest.mark.parametrize("l", [500, 2000])
def test_high_bands_finite_and_addition_theorem(rng, l):
    d = np.vstack([random_dirs(rng, 3), near_pole_dirs()[[0, 7, -1]]])
    y_ = sh.eval_sh(d, l + 1)
    assert np.isfinite(y_).all()
    band = y_[:, l * l:(l + 1) ** 2]
    s = (band**2).sum(axis=1)
    np.testing.assert_allclose(s, (2 * l + 1) / (4 * math.pi), rtol=TOL_ADDITION)


def test_factorial_normalisation_overflows_where_recurrence_does_not():
    """B.4's (l+|m|)! leaves float64 at l = |m| = 86 (172! > 1.8e308)."""
    float(math.factorial(2 * 85))  # 170! ≈ 7.3e306 still fits
    with pytest.raises(OverflowError):
        float(math.factorial(2 * 86))
    assert np.isfinite(sh.eval_sh(np.array([[0.6, 0.0, 0.8]]), 200)).all()


def test_float32_path(rng):
    d = random_dirs(rng, 2000)
    y64 = sh.eval_sh(d, 17)
    y32 = sh.eval_sh(d.astype(np.float32), 17)
    assert y32.dtype == np.float32 and y64.dtype == np.float64
    scale = np.sqrt((2 * sh.band_of_each(17) + 1) / (4 * math.pi))
    rel = np.abs(y32.astype(np.float64) - y64) / scale
    assert rel.max() <= TOL_F32


def test_shapes_dtypes_and_threads(rng):
    d = random_dirs(rng, 10_000)
    assert sh.eval_sh(np.zeros((0, 3)), 4).shape == (0, 16)
    assert sh.eval_sh(d.reshape(100, 100, 3), 3).shape == (100, 100, 9)
    assert sh.eval_sh(d[0], 3).shape == (9,)
    assert sh.eval_sh(d.astype(np.float16), 2).dtype == np.float32
    np.testing.assert_array_equal(sh.eval_sh(d, 6, n_threads=1), sh.eval_sh(d, 6, n_threads=2))


@pytest.mark.parametrize(
    "bad, exc, match",
    [
        (np.zeros((4, 2)), ValueError, r"shape \(\.\.\., 3\)"),
        (np.array([[1.0, 1.0, 0.0]]), ValueError, "non-unit"),
        (np.array([[np.nan, 0.0, 1.0]]), ValueError, "NaN"),
        (np.array([[1 + 0j, 0, 0]]), TypeError, "dtype"),
    ],
)
def test_eval_rejects_bad_dirs(bad, exc, match):
    with pytest.raises(exc, match=match):
        sh.eval_sh(bad, 3)


def test_eval_rejects_bad_bands():
    with pytest.raises(ValueError, match="n_bands must be >= 1"):
        sh.eval_sh(np.array([[0, 0, 1.0]]), 0)
    with pytest.raises(TypeError, match="n_bands"):
        sh.eval_sh(np.array([[0, 0, 1.0]]), 3.5)


# --- orthonormality, projection, reconstruction ----------------------------------
@pytest.mark.parametrize("n", [4, 12, 20])
def test_orthonormality_exact_quadrature(n):
    d, w = sh.sphere_quadrature(2 * (n - 1))
    y_ = sh.eval_sh(d, n)
    gram = y_.T @ (y_ * w[:, None])
    assert np.linalg.norm(gram - np.eye(n * n), 2) <= TOL_GRAM


def test_project_reconstruct_round_trip(rng):
    n = 10
    coeffs = rng.normal(size=(n * n, 3))
    d, w = sh.sphere_quadrature(2 * (n - 1))
    values = sh.reconstruct(coeffs, d)
    back = sh.project(d, values, w, n)
    np.testing.assert_allclose(back, coeffs, rtol=0, atol=TOL_ROUNDTRIP)
    one = sh.project(d, values[:, 0], w, n)
    assert one.shape == (n * n,)


def test_project_rejects_bad_input(rng):
    d, w = sh.sphere_quadrature(4)
    with pytest.raises(ValueError, match="values must have shape"):
        sh.project(d, np.ones(len(d) + 1), w, 3)
    with pytest.raises(ValueError, match="weights"):
        sh.project(d, np.ones(len(d)), np.ones(3), 3)
    with pytest.raises(ValueError, match="finite"):
        sh.project(d, np.full(len(d), np.nan), w, 3)
    with pytest.raises(ValueError, match="square"):
        sh.reconstruct(np.ones(5), d)


def test_double_product_is_dot_product(rng):
    n = 8
    a, b = rng.normal(size=n * n), rng.normal(size=n * n)
    d, w = sh.sphere_quadrature(2 * (n - 1))
    integral = np.sum(w * sh.reconstruct(a, d) * sh.reconstruct(b, d))
    assert abs(integral - a @ b) <= TOL_QUAD


# --- zonal harmonics ------------------------------------------------------------------
def test_clamped_cosine_closed_form_values():
    A = sh.clamped_cosine_zonal(12) * sh.convolution_factors(12)
    np.testing.assert_allclose(A[:3], [math.pi, 2 * math.pi / 3, math.pi / 4], rtol=TOL_CLOSED)
    assert np.all(A[3::2] == 0)
    assert np.isfinite(sh.clamped_cosine_zonal(5000)).all()


def test_clamped_cosine_matches_quadrature():
    n = 41
    x, w = np.polynomial.legendre.leggauss(64)  # exact for degree <= 127 on [-1, 1]
    t = 0.5 * (x + 1)  # map to [0, 1]: the clamped cosine's support
    wt = 0.5 * w
    z = sh.clamped_cosine_zonal(n)
    for l in range(n):
        kl = math.sqrt((2 * l + 1) / (4 * math.pi))
        ref = 2 * math.pi * kl * np.sum(wt * t * scipy_special.eval_legendre(l, t))
        assert abs(z[l] - ref) <= TOL_QUAD, l


def test_hemisphere_light_gives_irradiance_pi_at_pole():
    """L = 1 on the upper hemisphere; irradiance at the pole is ∫ cosθ dω = π."""
    n = 6
    x, w = np.polynomial.legendre.leggauss(16)
    ct, wt = 0.5 * (x + 1), 0.5 * w  # upper hemisphere only: the light is polynomial there
    nphi = 16
    phi = 2 * np.pi * (np.arange(nphi) + 0.5) / nphi
    st = np.sqrt(1 - ct**2)
    d = np.stack([np.outer(st, np.cos(phi)), np.outer(st, np.sin(phi)), np.outer(ct, np.ones(nphi))], -1)
    light = sh.project(d.reshape(-1, 3), np.ones(d.size // 3), np.repeat(wt, nphi) * 2 * np.pi / nphi, n)
    irradiance = sh.convolve(light, sh.clamped_cosine_zonal(n))
    e_pole = sh.reconstruct(irradiance, np.array([0, 0, 1.0]))
    assert abs(e_pole - math.pi) <= TOL_QUAD


def test_rotate_zonal_is_addition_theorem(rng):
    n = 9
    zonal = rng.normal(size=n)
    axis = random_dirs(rng, 1)[0]
    g = sh.rotate_zonal(zonal, axis)
    d = random_dirs(rng, 40)
    ref = sum(zonal[l] * math.sqrt((2 * l + 1) / (4 * math.pi)) * scipy_special.eval_legendre(l, d @ axis)
              for l in range(n))
    np.testing.assert_allclose(sh.reconstruct(g, d), ref, rtol=0, atol=TOL_QUAD)


def test_convolve_with_clamped_cosine_is_irradiance(rng):
    """B.13 against direct quadrature of f(ω) max(0, n·ω) for band-limited f."""
    n = 6
    f = rng.normal(size=n * n)
    normal = random_dirs(rng, 1)[0]
    d, w = sh.sphere_quadrature(400)  # the kink of max(0, ·) makes quadrature slow to converge
    direct = np.sum(w * sh.reconstruct(f, d) * np.maximum(0, d @ normal))
    via_sh = sh.reconstruct(sh.convolve(f, sh.clamped_cosine_zonal(n)), normal)
    # Quadrature of a kinked integrand converges as O(N^-2): 1e-5 at degree 400.
    assert abs(direct - via_sh) <= 1e-5


# --- windows ------------------------------------------------------------------------
def test_window_weights_closed_forms():
    np.testing.assert_allclose(sh.window_weights(4, "hanning"), [1, (1 + math.cos(math.pi / 4)) / 2, 0.5,
                                                                 (1 + math.cos(3 * math.pi / 4)) / 2])
    w = sh.window_weights(4, "lanczos")
    np.testing.assert_allclose(w[1], math.sin(math.pi / 4) / (math.pi / 4))
    with pytest.raises(ValueError, match="window kind"):
        sh.window_weights(4, "boxcar")


def test_nonnegative_window_is_mildest_nonnegative():
    """A narrow cone light rings negative; the window makes it >= 0, barely."""
    n = 9
    cone = np.zeros(n)
    # zonal coefficients of the indicator of a 15° cap, by exact GL quadrature on the cap
    x, w = np.polynomial.legendre.leggauss(40)
    c0 = math.cos(math.radians(15))
    t = c0 + (1 - c0) * 0.5 * (x + 1)
    for l in range(n):
        cone[l] = 2 * math.pi * math.sqrt((2 * l + 1) / (4 * math.pi)) * np.sum(
            (1 - c0) * 0.5 * w * scipy_special.eval_legendre(l, t))
    coeffs = np.zeros(n * n)
    coeffs[[l * (l + 1) for l in range(n)]] = cone
    dense = sh.fibonacci_sphere(20000)
    assert sh.reconstruct(coeffs, dense).min() < -1e-3  # it rings
    windowed, weights = sh.window(coeffs, "nonnegative", return_weights=True)
    assert sh.reconstruct(windowed, dense).min() >= -1e-9
    alpha = -math.log(weights[1]) / 2
    milder = sh.window(coeffs, "gaussian", alpha=alpha * 0.9)
    assert sh.reconstruct(milder, dense).min() < 0  # any milder window still rings


def test_fast_path_matches_exact_reference(rng):
    """The float64 fast path (n_bands <= SCALED_ABOVE) at its top bands."""
    mp = pytest.importorskip("mpmath")
    mp.mp.dps = 50
    n = sh.SCALED_ABOVE
    d = np.vstack([random_dirs(rng, 40), near_pole_dirs()])
    y_ = sh.eval_sh(d, n)
    for l in (n - 3, n - 1):
        for m in (-l, -7, -1, 0, 2, l // 2, l):
            for k in range(d.shape[0]):
                ref = float(mp_real_sh(l, m, d[k], mp))
                assert abs(y_[k, sh.sh_index(l, m)] - ref) <= TOL_EVAL, (l, m, k)


def test_values_stable_under_input_scaling_within_unit_tolerance(rng):
    """Inputs inside UNIT_TOL give the values of the unit vector (renormalised)."""
    d = random_dirs(rng, 500)
    a = sh.eval_sh(d, sh.SCALED_ABOVE)
    b = sh.eval_sh(d * (1 + 1e-10), sh.SCALED_ABOVE)
    assert np.abs(a - b).max() <= 2e-13


def test_bad_direction_reported_with_its_index_across_blocks(rng):
    d = random_dirs(rng, 50_000)
    d[41_234] *= 1.5
    with pytest.raises(ValueError, match="entry 41234 is non-unit"):
        sh.eval_sh(d, 3)
