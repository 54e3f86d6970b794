"""The closed-form two-column NNLS against scipy.optimize.nnls (Lawson–Hanson, an independent route)."""

import numpy as np
import pytest

from prtbake.nnls import nnls2

nnls = pytest.importorskip("scipy.optimize").nnls

EPS = np.finfo(np.float64).eps


def _residual_tol(A, b, x):
    # Both residuals are optimal: a coefficient error δ raises ‖Ax − b‖ only at second order (the gradient
    # vanishes along every free direction at the optimum), so what is left is the rounding of forming A x − b
    # and its norm: m products and sums each, a few ε of ‖A‖‖x‖ + ‖b‖; 8 m ε bounds it with room.
    m = A.shape[0]
    return 8 * m * EPS * (np.linalg.norm(A) * np.linalg.norm(x) + np.linalg.norm(b)) + 1e-300


def _coef_tol(A, b, x, r):
    # A unique minimiser (full column rank) moves under rounding by the least-squares perturbation bound
    # ‖δx‖ ≲ m ε (κ ‖x‖ + κ² ‖r‖ / ‖A‖) (Golub & Van Loan §5.3); both solvers are backward stable,
    # so 16 × that bounds the difference of the two (zeros set by a constraint are exact in both).
    m = A.shape[0]
    kappa = np.linalg.cond(A)
    return 16 * m * EPS * (kappa * np.linalg.norm(x) + kappa**2 * r / np.linalg.norm(A)) + 1e-300


def _check(A, b, unique):
    x, r = nnls2(A, b)
    xs, rs = nnls(A, b)
    assert x.shape == (2,) and x.dtype == np.float64 and (x >= 0).all()
    assert r == pytest.approx(float(np.linalg.norm(A @ x - b)), rel=0, abs=_residual_tol(A, b, x))
    assert abs(r - rs) <= _residual_tol(A, b, x)
    if unique:
        assert np.linalg.norm(x - xs) <= _coef_tol(A, b, xs, rs)
    return x


def test_nnls2_matches_scipy_on_random_full_rank_problems_in_every_branch():
    rng = np.random.default_rng(20261218)
    outcomes = set()
    for trial in range(400):
        m = int(rng.choice([2, 3, 5, 20, 100]))
        # columns of very different scale, as the band-energy fit has: (l+1)^-p against the noise shape
        A = rng.standard_normal((m, 2)) * 10.0 ** rng.uniform(-4, 4, size=2)
        b = rng.standard_normal(m) * 10.0 ** rng.uniform(-3, 3)
        if trial % 3 == 0:  # mostly positive data, as in the fit, so the interior branch is hit often
            A, b = np.abs(A), np.abs(b)
        x = _check(A, b, unique=True)
        outcomes.add(tuple(x > 0))
    # interior, either edge and the origin all came up, so each branch was compared
    assert outcomes == {(True, True), (True, False), (False, True), (False, False)}


@pytest.mark.parametrize("case", ["zero column", "zero matrix", "b zero", "collinear", "opposite columns",
                                  "negative cone", "b is a column", "one row", "duplicate rows"])
def test_nnls2_matches_scipy_on_degenerate_problems(case):
    rng = np.random.default_rng(7)
    a = rng.standard_normal(6)
    A = rng.standard_normal((6, 2))
    b = rng.standard_normal(6)
    unique = False
    if case == "zero column":
        A[:, 1] = 0.0
    elif case == "zero matrix":
        A[:] = 0.0
    elif case == "b zero":
        b[:] = 0.0
        unique = True  # x = 0, the only minimiser of a full-rank A
    elif case == "collinear":
        A = np.stack([a, 2.5 * a], axis=1)
        b = 3.0 * a + 0.1 * rng.standard_normal(6)
    elif case == "opposite columns":  # the minimum-norm solution is infeasible, an edge reaches its residual
        A = np.stack([a, -a], axis=1)
        b = -2.0 * a
    elif case == "negative cone":
        b = -(A @ np.array([1.0, 2.0]))
        unique = True
    elif case == "b is a column":
        b = A[:, 0].copy()
        unique = True
    elif case == "one row":
        A, b = A[:1], b[:1]
    elif case == "duplicate rows":
        A = np.repeat(A[:2], 3, axis=0)
        b = np.repeat(b[:2], 3)
        unique = True
    x = _check(A, b, unique)
    if case in ("zero matrix", "b zero", "negative cone"):
        assert (x == 0).all()
    if case == "b is a column":
        assert x[1] == 0


def test_nnls2_rejects_bad_shapes_and_non_finite_input():
    with pytest.raises(ValueError, match="A must be an"):
        nnls2(np.ones((3, 3)), np.ones(3))
    with pytest.raises(ValueError, match="b must be"):
        nnls2(np.ones((3, 2)), np.ones(4))
    with pytest.raises(ValueError, match="finite"):
        nnls2(np.array([[1.0, np.nan], [0.0, 1.0]]), np.ones(2))
