"""Tests of prtbake.rotation against independent references.

Oracles: ``prtbake.sh.eval_sh`` (equivariance eval_sh(R d) = D eval_sh(d),
an independent route: it never sees D), Gauss–Legendre × uniform-φ
quadrature (exact for band-limited products, so projecting the turned
function gives its coefficients exactly), ``scipy.linalg.expm`` of the
y-generator, closed forms of z-rotations and of known axis rotations, and
the group laws.  Every random input is seeded.
"""

import csv
import importlib.util

import numpy as np
import pytest

from prtbake import rotation as rt
from prtbake.rotation.convert import ry_matrix, rz_matrix
from prtbake.rotation import ivanic
from prtbake.rotation.ivanic import BAND1_INDEX, ivanic_blocks
from prtbake import sh

# --- tolerances, each with its reason ---------------------------------------
#: The exact methods' accuracy target ("ivanic", "zyz", "z"): equivariance,
#: orthogonality, group laws, quadrature round trip, n_bands <= 20.  Measured
#: worst cases here are 3e-14 (equivariance, l = 19: basis values up to
#: √(39/4π) ≈ 1.8 summed over 39 terms) and 1.1e-14 (ivanic ‖DDᵀ − I‖).
TOL_EXACT = 1e-12
#: Agreement between two exact methods, and between two exact routes of one
#: method (dense vs sparse recurrence; batched vs one by one): both are
#: rounding-level, ~l ulp of O(1) entries.
TOL_AGREE = 1e-13
#: Matrix conversions (quaternion, axis-angle, Euler) built from sin/cos of
#: the same angles: a few ulp of entries of size <= 1.
TOL_CONVERT = 1e-14
#: "krivanek": the spectral-norm error it shows must equal the closed form
#: krivanek_error to this relative precision (float64 norm of a difference
#: of O(1) matrices ~1e-16 absolute against errors >= 1e-9 here).
TOL_KRIVANEK_REL = 1e-5
#: The 1998 errata's V for m < 0 must break equivariance by far more than
#: rounding: its error is O(1) (a whole √2 term missing).
ERRATA_MIN_ERROR = 1e-2

RNG_SEED = 20240603


@pytest.fixture
def rng():
    return np.random.default_rng(RNG_SEED)


def random_rotations(rng, k):
    q = rng.normal(size=(k, 4))
    return rt.quat_to_matrix(q / np.linalg.norm(q, axis=1, keepdims=True))


def random_dirs(rng, k):
    d = rng.normal(size=(k, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def equivariance_error(D, R, dirs, n):
    """max |eval_sh(R d) − D eval_sh(d)| over dirs, for D (K, c, c), R (K, 3, 3)."""
    y = sh.eval_sh(dirs, n)
    yr = sh.eval_sh(np.einsum("kij,pj->kpi", R, dirs), n)
    return float(np.abs(yr - np.einsum("kij,pj->kpi", D, y)).max())


MIRRORS = [np.diag([1.0, 1.0, -1.0]), np.diag([-1.0, 1.0, 1.0]), -np.eye(3)]


# ----------------------------------------------------------------------------
# the defining property and the group laws
# ----------------------------------------------------------------------------
@pytest.mark.parametrize("method", ["ivanic", "zyz"])
@pytest.mark.parametrize("n", [1, 2, 3, 4, 8, 13, 20])
def test_equivariance(rng, method, n):
    R = random_rotations(rng, 6)
    D = rt.sh_rotation(R, n, method)
    assert D.shape == (6, n * n, n * n)
    assert equivariance_error(D, R, random_dirs(rng, 40), n) <= TOL_EXACT


@pytest.mark.parametrize("method", ["ivanic", "zyz"])
def test_reflections_are_handled(rng, method):
    """det = −1: D_l(−Q) = (−1)^l D_l(Q); equivariance holds for mirrors too."""
    n = 12
    Q = random_rotations(rng, 3)
    R = np.concatenate([np.stack(MIRRORS), MIRRORS[0] @ Q, -Q])
    D = rt.sh_rotation(R, n, method)
    assert equivariance_error(D, R, random_dirs(rng, 30), n) <= TOL_EXACT
    parity = np.diag(np.repeat((-1.0) ** np.arange(n), 2 * np.arange(n) + 1))
    assert np.abs(D[2] - parity).max() <= TOL_EXACT  # −I
    Dq = rt.sh_rotation(Q, n, method)
    assert np.abs(D[-3:] - parity @ Dq).max() <= TOL_AGREE


def test_one_rotation_path_matches_batch(rng):
    """The lean single-rotation path (Python-float validation) equals the batched one, reflections too."""
    n = 15
    Q = random_rotations(rng, 2)
    R = np.stack([Q[0], -Q[1], MIRRORS[0] @ Q[1]])
    D = rt.sh_rotation(R, n)
    for k in range(3):
        assert np.abs(rt.sh_rotation(R[k], n) - D[k]).max() <= TOL_AGREE
        for l, b in enumerate(rt.sh_rotation_blocks(R[k], n)):
            assert np.abs(b - D[k, l * l:(l + 1) ** 2, l * l:(l + 1) ** 2]).max() <= TOL_AGREE
    f = rng.normal(size=(n * n, 2))
    assert np.abs(rt.rotate(f, R[1]) - D[1] @ f).max() <= TOL_AGREE
    with pytest.raises(ValueError, match="not orthogonal"):
        rt.sh_rotation(2 * Q[0], 3)


def test_forms_accepted(rng):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    R = rt.quat_to_matrix(q)
    assert np.abs(rt.as_rotation_matrix(q) - R).max() <= TOL_CONVERT
    assert np.abs(rt.as_rotation_matrix(q.astype(np.float32)) - R).max() <= 1e-6
    ax, an = rt.matrix_to_axis_angle(R)
    assert np.abs(rt.as_rotation_matrix((ax, an), "axis_angle") - R).max() <= TOL_CONVERT
    assert np.abs(rt.as_rotation_matrix(rt.matrix_to_euler_zyz(R), "zyz") - R).max() <= TOL_CONVERT
    assert rt.as_rotation_matrix(np.stack([q, q]), "quat").shape == (2, 3, 3)


@pytest.mark.parametrize("method", ["ivanic", "zyz"])
def test_group_laws(rng, method):
    n = 20
    R1, R2 = random_rotations(rng, 2)
    D1, D2 = rt.sh_rotation(R1, n, method), rt.sh_rotation(R2, n, method)
    eye = np.eye(n * n)
    assert np.abs(D1 @ D1.T - eye).max() <= TOL_EXACT
    assert np.abs(rt.sh_rotation(R1 @ R2, n, method) - D1 @ D2).max() <= TOL_EXACT
    assert np.abs(rt.sh_rotation(R1.T, n, method) - D1.T).max() <= TOL_EXACT
    assert np.abs(rt.sh_rotation(np.eye(3), n, method) - eye).max() <= TOL_EXACT


def test_block_structure_and_blocks(rng):
    n = 6
    R = random_rotations(rng, 3)
    D = rt.sh_rotation(R, n)
    blocks = rt.sh_rotation_blocks(R, n)
    mask = np.zeros((n * n, n * n), dtype=bool)
    for l, b in enumerate(blocks):
        i = l * l
        assert b.shape == (3, 2 * l + 1, 2 * l + 1)
        assert np.array_equal(D[:, i:i + 2 * l + 1, i:i + 2 * l + 1], b)
        mask[i:i + 2 * l + 1, i:i + 2 * l + 1] = True
    assert not D[:, ~mask].any()
    single = rt.sh_rotation_blocks(R[0], n)
    assert [b.shape for b in single] == [(2 * l + 1, 2 * l + 1) for l in range(n)]


def test_band1_is_the_permuted_matrix(rng):
    """y_1 ∝ (y, z, x) without the Condon–Shortley phase: D_1[i, j] = R[p_i, p_j]."""
    R = random_rotations(rng, 1)[0]
    p = [1, 2, 0]
    assert np.abs(rt.sh_rotation(R, 2)[1:, 1:] - R[np.ix_(p, p)]).max() <= TOL_CONVERT


def test_known_rotation_of_a_lobe():
    """A lobe along +x turned by Rz(90°) points along +y (a light from d comes from R d)."""
    f = sh.eval_sh(np.array([1.0, 0.0, 0.0]), 5)  # ∝ delta at +x, band-limited
    g = rt.rotate(f, rt.axis_angle_to_matrix([0, 0, 1], np.pi / 2))
    assert np.abs(g - sh.eval_sh(np.array([0.0, 1.0, 0.0]), 5)).max() <= TOL_CONVERT


@pytest.mark.parametrize("method", ["ivanic", "zyz"])
def test_rotate_matches_projection_of_turned_function(rng, method):
    """rotate(f, R) = coefficients of ω ↦ f(Rᵀω), projected by exact quadrature."""
    n = 20
    f = rng.normal(size=n * n)
    R = random_rotations(rng, 1)[0]
    dirs, w = sh.sphere_quadrature(2 * (n - 1))
    turned = sh.reconstruct(f, dirs @ R)  # rows Rᵀ d
    expect = sh.project(dirs, turned, w, n)
    assert np.abs(rt.rotate(f, R, method=method) - expect).max() <= TOL_EXACT


# ----------------------------------------------------------------------------
# methods against each other and against their closed forms
# ----------------------------------------------------------------------------
def test_ivanic_against_zyz(rng):
    R = random_rotations(rng, 20)
    assert np.abs(rt.sh_rotation(R, 16) - rt.sh_rotation(R, 16, "zyz")).max() <= TOL_AGREE


def test_errata_v_error_is_real(rng):
    """The 1998 errata's V (m < 0) with √(1 − δ) breaks band 2 at row m = −1 only."""
    R = random_rotations(rng, 4)
    T = np.ascontiguousarray(R.reshape(-1, 9).T)
    D1 = T[BAND1_INDEX].reshape(3, 3, 4)
    good = ivanic_blocks(D1, 6)
    bad = ivanic_blocks(D1, 6, errata=True)
    diff = np.abs(good[2] - bad[2]).max(axis=(1, 2))  # per row m of band 2
    assert diff[1] > ERRATA_MIN_ERROR  # m = −1
    assert np.all(diff[[0, 2, 3, 4]] == 0)
    D = np.zeros((4, 36, 36))
    for l, b in enumerate(bad):
        D[:, l * l:(l + 1) ** 2, l * l:(l + 1) ** 2] = b.transpose(2, 0, 1)
    assert equivariance_error(D, R, random_dirs(rng, 20), 6) > ERRATA_MIN_ERROR


def test_sparse_recurrence_matches_dense(rng, monkeypatch):
    """The five-term sparse path (high bands) equals the dense row map."""
    R = random_rotations(rng, 5)
    dense = rt.sh_rotation(R, 20)
    monkeypatch.setattr(ivanic, "DENSE_UPTO", 0)
    assert np.abs(rt.sh_rotation(R, 20) - dense).max() <= TOL_AGREE


def test_high_band_ivanic(rng):
    """Past the dense bands and into eval_sh's extended-precision range (l > 32)."""
    n = 48
    R = random_rotations(rng, 2)
    D = rt.sh_rotation(R, n)
    # measured 2e-13 (equivariance) and 8e-14 (orthogonality) at l = 47
    assert equivariance_error(D, R, random_dirs(rng, 10), n) <= 10 * TOL_EXACT
    assert np.abs(D[0] @ D[0].T - np.eye(n * n)).max() <= TOL_EXACT


def test_z_method_against_closed_form(rng):
    n = 9
    phi = rng.uniform(-np.pi, np.pi, size=7)
    R = rt.euler_zyz_to_matrix(phi, 0.0, 0.0)
    closed = np.zeros((7, n * n, n * n))
    for l in range(n):
        for m in range(-l, l + 1):
            i = l * (l + 1)
            closed[:, i + m, i + m] = np.cos(m * phi)
            closed[:, i + m, i - m] -= np.sin(m * phi) if m else 0.0
    assert np.abs(rt.z_rotation(phi, n) - closed).max() <= TOL_CONVERT
    assert np.abs(rt.sh_rotation(R, n, "z") - closed).max() <= TOL_CONVERT
    assert np.abs(rt.sh_rotation(R, n) - closed).max() <= TOL_AGREE
    assert equivariance_error(closed, R, random_dirs(rng, 20), n) <= TOL_EXACT
    assert rt.z_rotation(0.3, 2).shape == (4, 4)


def test_z_method_refuses_other_axes():
    with pytest.raises(ValueError, match="about the z axis"):
        rt.sh_rotation(rt.axis_angle_to_matrix([1, 0, 0], 0.1), 3, "z")


@pytest.mark.parametrize("channels", [None, 3])
def test_zonal_against_general(rng, channels):
    n = 10
    shape = (n * n,) if channels is None else (n * n, channels)
    f = np.zeros(shape)
    idx = [l * (l + 1) for l in range(n)]
    f[idx] = rng.normal(size=(n,) + shape[1:])
    R = np.concatenate([random_rotations(rng, 4), np.stack(MIRRORS)])
    for Rk in R:
        assert np.abs(rt.rotate(f, Rk, method="zonal") - rt.rotate(f, Rk)).max() <= TOL_AGREE
    batched = rt.rotate(f, R, method="zonal")
    assert batched.shape == (len(R),) + shape
    assert np.abs(batched - rt.rotate(f, R)).max() <= TOL_AGREE
    per = np.stack([f] * len(R))
    assert np.abs(rt.rotate(per, R, method="zonal", per_rotation=True) - batched).max() <= TOL_AGREE
    # B.37 itself, through prtbake.sh
    if channels is None:
        got = rt.rotate(f, R[0], method="zonal")
        assert np.abs(got - sh.rotate_zonal(f[idx], R[0][:, 2])).max() <= TOL_AGREE


def test_zonal_refuses_non_zonal(rng):
    f = np.zeros(9)
    f[0], f[5] = 1.0, 1e-6
    with pytest.raises(ValueError, match="zonal coefficients"):
        rt.rotate(f, np.eye(3), method="zonal")
    with pytest.raises(ValueError, match="rotate"):
        rt.sh_rotation(np.eye(3), 3, "zonal")


# ----------------------------------------------------------------------------
# Křivánek's approximation: its error is known exactly
# ----------------------------------------------------------------------------
def test_y_generator_exponentiates_to_the_y_rotation():
    linalg = pytest.importorskip("scipy.linalg")
    n, beta = 12, 0.7
    D = rt.sh_rotation_blocks(rt.euler_zyz_to_matrix(0.0, beta, 0.0), n)
    for l, G in enumerate(rt.y_generator(n)):
        assert np.abs(G + G.T).max() == 0 or np.abs(G + G.T).max() <= TOL_CONVERT
        assert np.abs(linalg.expm(beta * G) - D[l]).max() <= TOL_EXACT
        ev = np.sort(np.abs(np.linalg.eigvals(G).imag))
        assert np.abs(ev - np.sort(np.abs(np.arange(-l, l + 1)))).max() <= 1e-12


@pytest.mark.parametrize("n", [3, 4, 6, 8])
def test_krivanek_error_is_the_closed_form(rng, n):
    for beta in (1e-3, 1e-2, 0.05, 0.2):
        R = rt.euler_zyz_to_matrix(rng.uniform(-3, 3), beta, rng.uniform(-3, 3))
        approx = rt.sh_rotation(R, n, "krivanek", krivanek_tol=np.inf)
        exact = rt.sh_rotation(R, n)
        measured = np.linalg.norm(approx - exact, 2)
        predicted = float(rt.krivanek_error(beta, n))
        assert abs(measured / predicted - 1) <= TOL_KRIVANEK_REL
    x = np.linspace(0, 20, 2001)
    e = rt.krivanek_error(x, 2)
    assert np.all(np.diff(e) > 0)  # grows with the angle: the worst band is the last
    assert abs(rt.krivanek_error(1e-4, 2) / (1e-12 / 6) - 1) < 1e-7


def test_krivanek_small_angle_is_close_and_refuses_large():
    R = rt.axis_angle_to_matrix([1, 1, 0], 0.01)
    D = rt.sh_rotation(R, 4, "krivanek")
    assert np.linalg.norm(D - rt.sh_rotation(R, 4), 2) <= rt.krivanek_error(0.01, 4) * (1 + TOL_KRIVANEK_REL)
    big = rt.axis_angle_to_matrix([1, 0, 0], 0.5)
    with pytest.raises(ValueError, match="krivanek_tol"):
        rt.sh_rotation(big, 4, "krivanek")
    with pytest.warns(RuntimeWarning, match="krivanek_tol"):
        rt.sh_rotation(big, 4, "krivanek", on_excess="warn")
    rt.sh_rotation(big, 4, "krivanek", krivanek_tol=1.0)  # the caller may accept it
    with pytest.raises(ValueError, match="on_excess"):
        rt.sh_rotation(big, 4, "krivanek", on_excess="ignore")


# ----------------------------------------------------------------------------
# batches
# ----------------------------------------------------------------------------
@pytest.mark.parametrize("method", ["ivanic", "zyz", "krivanek"])
def test_batch_equals_one_by_one(rng, method):
    K = 2 * rt.CHUNK + 3  # crosses chunk and thread boundaries
    if method == "krivanek":
        R = rt.euler_zyz_to_matrix(rng.uniform(-3, 3, K), rng.uniform(0, 0.01, K), rng.uniform(-3, 3, K))
    else:
        R = random_rotations(rng, K)
    R[5] = -R[5]
    opts = {"krivanek_tol": np.inf} if method == "krivanek" else {}
    D = rt.sh_rotation(R, 5, method, n_threads=2, **opts)
    D1 = rt.sh_rotation(R, 5, method, n_threads=1, **opts)
    assert np.array_equal(D, D1)
    for k in (0, 5, rt.CHUNK - 1, rt.CHUNK, K - 1):
        assert np.abs(D[k] - rt.sh_rotation(R[k], 5, method, **opts)).max() <= TOL_AGREE


@pytest.mark.parametrize("n", [3, 7])
def test_out_buffer(rng, n):
    R = random_rotations(rng, 40)
    buf = np.full((40, n * n, n * n), np.nan)  # every entry must be overwritten
    got = rt.sh_rotation(R, n, out=buf)
    assert got is buf
    assert np.array_equal(buf, rt.sh_rotation(R, n))
    with pytest.raises(ValueError, match="out must be"):
        rt.sh_rotation(R, n, out=np.zeros((39, n * n, n * n)))
    with pytest.raises(TypeError, match="float64"):
        rt.sh_rotation(R, n, out=np.zeros((40, n * n, n * n), np.float32))


def test_empty_batch():
    assert rt.sh_rotation(np.zeros((0, 3, 3)), 3).shape == (0, 9, 9)
    assert rt.rotate(np.ones(4), np.zeros((0, 3, 3))).shape == (0, 4)


def test_rotate_shapes_and_per_rotation(rng):
    n, K = 4, 7
    R = random_rotations(rng, K)
    D = rt.sh_rotation(R, n)
    f = rng.normal(size=(n * n, 3))
    assert np.abs(rt.rotate(f, R) - D @ f).max() <= TOL_AGREE
    assert np.abs(rt.rotate(f[:, 0], R[0]) - D[0] @ f[:, 0]).max() <= TOL_AGREE
    per = rng.normal(size=(K, n * n))
    assert np.abs(rt.rotate(per, R, per_rotation=True) - np.einsum("kij,kj->ki", D, per)).max() <= TOL_AGREE
    per3 = rng.normal(size=(K, n * n, 3))
    assert np.abs(rt.rotate(per3, R, per_rotation=True) - D @ per3).max() <= TOL_AGREE
    with pytest.raises(ValueError, match="per_rotation"):
        rt.rotate(per, R[:3], per_rotation=True)
    with pytest.raises(ValueError, match="square"):
        rt.rotate(np.ones(5), R[0])


# ----------------------------------------------------------------------------
# conversions
# ----------------------------------------------------------------------------
def test_quaternion_round_trip(rng):
    q = rng.normal(size=(50, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    R = rt.quat_to_matrix(q)
    assert np.abs(rt.quat_to_matrix(-q) - R).max() <= TOL_CONVERT
    back = rt.matrix_to_quat(R)
    assert np.abs(back - q * np.sign(q[:, :1])).max() <= TOL_CONVERT
    assert np.all(back[:, 0] >= 0)
    # Shepperd's pivots: rotations by π about each axis (w = 0) convert exactly
    for axis in np.eye(3):
        Rpi = rt.axis_angle_to_matrix(axis, np.pi)
        assert np.abs(rt.quat_to_matrix(rt.matrix_to_quat(Rpi)) - Rpi).max() <= TOL_CONVERT
    # sh_rotation takes quaternions directly
    assert np.abs(rt.sh_rotation(q[:3], 4) - rt.sh_rotation(R[:3], 4)).max() <= TOL_AGREE


def test_axis_angle(rng):
    axis = rng.normal(size=(20, 3))
    angle = rng.uniform(0, np.pi, 20)
    R = rt.axis_angle_to_matrix(axis, angle)
    u = axis / np.linalg.norm(axis, axis=1, keepdims=True)
    # Rodrigues, independently: R = I + sinθ K + (1 − cosθ) K²
    Kx = np.zeros((20, 3, 3))
    Kx[:, 0, 1], Kx[:, 0, 2], Kx[:, 1, 2] = -u[:, 2], u[:, 1], -u[:, 0]
    Kx -= Kx.transpose(0, 2, 1)
    rod = np.eye(3) + np.sin(angle)[:, None, None] * Kx + (1 - np.cos(angle))[:, None, None] * Kx @ Kx
    assert np.abs(R - rod).max() <= TOL_CONVERT
    ax, an = rt.matrix_to_axis_angle(R)
    assert np.abs(an - angle).max() <= 1e-12  # acos-free, but θ near π is flat in w
    assert np.abs(rt.axis_angle_to_matrix(ax, an) - R).max() <= TOL_CONVERT
    D = rt.sh_rotation((axis[:2], angle[:2]), 3, form="axis_angle")
    assert np.abs(D - rt.sh_rotation(R[:2], 3)).max() <= TOL_AGREE


def test_euler_zyz_round_trip_and_gimbal_lock(rng):
    a, b, g = rng.uniform(-np.pi, np.pi, 30), rng.uniform(0, np.pi, 30), rng.uniform(-np.pi, np.pi, 30)
    R = rt.euler_zyz_to_matrix(a, b, g)
    hand = np.einsum("kij,kjl,klm->kim", rz_matrix(a), ry_matrix(b), rz_matrix(g))
    assert np.abs(R - hand).max() <= TOL_CONVERT
    a2, b2, g2 = rt.matrix_to_euler_zyz(R)
    assert np.abs(b2 - b).max() <= 1e-12
    assert np.abs(rt.euler_zyz_to_matrix(a2, b2, g2) - R).max() <= TOL_CONVERT
    # near and at gimbal lock the angles still reproduce R to rounding
    for beta in (0.0, 1e-300, 1e-12, 1e-7, np.pi - 1e-9, np.pi):
        Rg = rt.euler_zyz_to_matrix(0.4, beta, 1.1)
        back = rt.euler_zyz_to_matrix(*rt.matrix_to_euler_zyz(Rg))
        assert np.abs(back - Rg).max() <= TOL_CONVERT
        # and so does the "zyz" method built on them
        assert np.abs(rt.sh_rotation(Rg, 8, "zyz") - rt.sh_rotation(Rg, 8)).max() <= TOL_AGREE
    # angles given directly
    D = rt.sh_rotation((0.1, 0.2, 0.3), 6, "zyz", form="zyz")
    assert np.abs(D - rt.sh_rotation(rt.euler_zyz_to_matrix(0.1, 0.2, 0.3), 6)).max() <= TOL_AGREE
    Db = rt.sh_rotation(np.stack([a, b, g], 1)[:4], 6, form="zyz")
    assert np.abs(Db - rt.sh_rotation(R[:4], 6)).max() <= TOL_AGREE


def test_yaw_pitch_roll():
    # yaw turns about the up (z) axis: +x goes to +y
    R = rt.yaw_pitch_roll_to_matrix(np.pi / 2, 0.0, 0.0)
    assert np.abs(R @ [1, 0, 0] - [0, 1, 0]).max() <= TOL_CONVERT
    y, p, r = 0.3, -0.4, 1.2
    expect = (rt.axis_angle_to_matrix([0, 0, 1], y) @ rt.axis_angle_to_matrix([0, 1, 0], p)
              @ rt.axis_angle_to_matrix([1, 0, 0], r))
    assert np.abs(rt.yaw_pitch_roll_to_matrix(y, p, r) - expect).max() <= TOL_CONVERT
    assert rt.yaw_pitch_roll_to_matrix(np.zeros(5), 0.1, 0.2).shape == (5, 3, 3)


# ----------------------------------------------------------------------------
# bad input
# ----------------------------------------------------------------------------
def test_validation():
    with pytest.raises(ValueError, match="not orthogonal"):
        rt.sh_rotation(np.diag([1.0, 1.0, 1.001]), 3)
    with pytest.raises(ValueError, match=r"not orthogonal \(R\[1\]\)"):
        rt.sh_rotation(np.stack([np.eye(3), [[1, 0.1, 0], [0, 1, 0], [0, 0, 1]]]), 3)
    with pytest.raises(ValueError, match="NaN"):
        rt.sh_rotation(np.full((3, 3), np.nan), 3)
    with pytest.raises(ValueError, match="shape"):
        rt.sh_rotation(np.eye(2), 3)
    with pytest.raises(ValueError, match="form="):
        rt.sh_rotation(np.zeros(3), 3)
    with pytest.raises(ValueError, match="ambiguous"):
        rt.sh_rotation((np.array([0, 0, 1.0]), 0.3), 3)
    with pytest.raises(TypeError, match="dtype"):
        rt.sh_rotation(np.eye(3, dtype=complex), 3)
    with pytest.raises(TypeError, match="n_bands"):
        rt.sh_rotation(np.eye(3), 3.0)
    with pytest.raises(ValueError, match="n_bands"):
        rt.sh_rotation(np.eye(3), 0)
    with pytest.raises(ValueError, match="method"):
        rt.sh_rotation(np.eye(3), 3, "euler")
    with pytest.raises(ValueError, match="form"):
        rt.sh_rotation(np.eye(3), 3, form="rotvec")
    with pytest.raises(ValueError, match="unit quaternions"):
        rt.quat_to_matrix([1.0, 1.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="non-zero"):
        rt.axis_angle_to_matrix([0.0, 0.0, 0.0], 1.0)
    with pytest.raises(ValueError, match="reflection"):
        rt.matrix_to_quat(-np.eye(3))
    assert rt.sh_rotation(np.eye(3, dtype=int), 2).shape == (4, 4)  # ints are fine
    f32 = rt.axis_angle_to_matrix([1, 2, 3], 0.4).astype(np.float32)
    assert rt.sh_rotation(f32, 3).dtype == np.float64  # float32 within its own tolerance


# ----------------------------------------------------------------------------
# the stability study, quick mode
# ----------------------------------------------------------------------------
@pytest.mark.slow
def test_quick_study_trends(tmp_path):
    if importlib.util.find_spec("matplotlib") is None:
        pytest.skip("matplotlib is not installed (the optional 'study' extra)")
    from prtbake.study import rotation as study

    class Args:
        out = str(tmp_path)
        quick = True

    assert study.run(Args()) == 0
    for name in ("rotation_accuracy.csv", "rotation_krivanek.csv", "rotation_timing.csv",
                 "rotation_drift.csv", "rotation.png", "rotation.md"):
        assert (tmp_path / name).stat().st_size > 0
    def rows(name):
        with open(tmp_path / name, newline="") as fh:
            return list(csv.DictReader(fh))

    acc = rows("rotation_accuracy.csv")
    err = {}
    for method in ("ivanic", "zyz", "z", "zonal"):
        sel = {int(r["l"]): float(r["equivariance_error"]) for r in acc
               if r["method"] == method and r["angle"] == "generic"}
        assert max(sel) >= 100
        err[method] = sel
    # every exact method is exact over the bands prtbake uses ...
    for method, e in err.items():
        assert max(v for l, v in e.items() if l <= 30) <= TOL_EXACT, method
    # ... zyz (fixed X± from the generator's eigenvectors), z and zonal stay
    # exact to l = 100, while the Ivanic recurrence's rounding grows
    # geometrically past l ≈ 40 at a generic angle (the study's finding)
    for method in ("zyz", "z", "zonal"):
        assert max(err[method].values()) <= TOL_EXACT, method
    assert err["ivanic"][100] > 100 * err["ivanic"][40]
    kr = rows("rotation_krivanek.csv")
    for n in range(3, 9):
        sel = sorted((float(r["angle_rad"]), float(r["measured_error"]), float(r["predicted_error"]))
                     for r in kr if int(r["n_bands"]) == n)
        e = [m for _, m, _ in sel]
        assert all(b >= a for a, b in zip(e, e[1:]))  # error grows with the angle
        assert all(abs(m - p) <= 1e-3 * p + 1e-13 for _, m, p in sel)
    drift = {r["method"]: r for r in rows("rotation_drift.csv")}
    for method in ("ivanic", "zyz", "z"):
        assert float(drift[method]["drift_error"]) <= 1e-9, method
    assert float(drift["krivanek"]["drift_error"]) > 1e3 * float(drift["ivanic"]["drift_error"])
    timing = rows("rotation_timing.csv")
    peers = [r for r in timing if r["method"] == "pyshtools"]
    if peers:  # pyshtools installed: it rotated the same coefficients the same way
        assert all(float(r["peer_agreement"]) <= TOL_AGREE * 10 for r in peers)
    assert {r["method"] for r in timing} >= {"ivanic", "zyz", "z", "krivanek", "zonal"}


def test_batches_restore_blas_threads(rng):
    """Concurrent batches hold BLAS to one thread and leave its setting as they found it."""
    threadpoolctl = pytest.importorskip("threadpoolctl")
    from concurrent.futures import ThreadPoolExecutor

    def blas_threads():
        return [c.num_threads for c in threadpoolctl.ThreadpoolController().lib_controllers
                if c.user_api == "blas"]

    np.ones((2, 2)) @ np.ones((2, 2))  # load BLAS
    before = blas_threads()
    R = random_rotations(rng, 3 * rt.CHUNK)
    with ThreadPoolExecutor(4) as pool:
        results = list(pool.map(lambda k: rt.sh_rotation(R, 4, n_threads=2), range(8)))
    assert all(np.array_equal(r, results[0]) for r in results)
    assert blas_threads() == before
