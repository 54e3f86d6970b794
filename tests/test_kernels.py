"""The compiled SH kernels (prtbake.kernels) against the numpy paths they stand in for.

Both paths are also held to the same references: tests/test_sh.py and
tests/test_rotation.py run on the numpy paths by default (their calls are too
small to load numba) and on the compiled kernels with PRTBAKE_KERNELS=compiled
(a second pass in CI).  Here each kernel is compared with its numpy path on
the same input, to tolerances derived below from the arithmetic.
"""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from prtbake import kernels, sh
from prtbake import rotation as rt
from prtbake.kernels import generate, generate_rotation

EPS = np.finfo(np.float64).eps
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def rng():
    return np.random.default_rng(20261218)


@pytest.fixture
def compiled():
    pytest.importorskip("numba")
    with kernels.use("compiled"):
        assert kernels.load() is not None
        yield


def _dirs(rng, k, dtype=np.float64):
    d = rng.normal(size=(k, 3))
    return (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(dtype)


def test_rotation_unrolled_module_is_what_the_generator_writes():
    path = Path(generate_rotation.__file__).with_name("_rotation_unrolled.py")
    assert path.read_text(encoding="utf-8") == generate_rotation.source(), \
        "run python -m prtbake.kernels.generate_rotation"


def test_unrolled_module_is_what_the_generator_writes():
    path = Path(generate.__file__).with_name("_unrolled.py")
    assert path.read_text(encoding="utf-8") == generate.source(), "run python -m prtbake.kernels.generate"


def _band_tol(n: int) -> np.ndarray:
    """(n²,) bound on |compiled − numpy| per coefficient of band l.

    The two paths run the same recurrence in the same order on inputs that
    differ by the renormalisation's rounding (x·(1/r) against x/r: ≤ 2 ulp
    per component).  That moves y_l^m by at most |∇y_l| · 2ε, and
    Σ_m |∇y_l^m|² = l(l+1)(2l+1)/4π (the addition theorem's derivative), so
    by at most 2ε √(l(l+1)(2l+1)/4π).  On top, each path's own rounding,
    about l ulps of the band's scale √((2l+1)/4π), now falls differently:
    twice that.  Factor 2 of headroom on the sum.
    """
    l = sh.band_of_each(n).astype(float)
    scale = np.sqrt((2 * l + 1) / (4 * np.pi))
    return 2 * (2 * EPS * np.sqrt(l * (l + 1)) * scale + 2 * (l + 1) * EPS * scale)


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5, 8, 9, 10, 16, 24])
def test_eval_sh_compiled_matches_numpy_path(rng, compiled, n):
    d = _dirs(rng, 5001)  # odd: the two-point loop of the low-band kernels and its one-point rest
    got = sh.eval_sh(d, n)
    with kernels.use("numpy"):
        ref = sh.eval_sh(d, n)
    assert got.shape == ref.shape and got.dtype == ref.dtype
    assert (np.abs(got - ref) <= _band_tol(n)).all()


@pytest.mark.parametrize("n", [2, 4, 9, 17])
def test_eval_sh_compiled_float32_is_float64_rounded_once(rng, compiled, n):
    """float32 input is evaluated in float64 and rounded once on the way out.

    So each value is within half a float32 ulp, 2^-24 relative, of the float64
    values of the same (float32) input, plus the float64 path's own error
    (≤ _band_tol, negligible beside it).
    """
    d32 = _dirs(rng, 3000, np.float32)
    got = sh.eval_sh(d32, n)
    d64 = d32.astype(np.float64)
    ref = sh.eval_sh(d64 / np.linalg.norm(d64, axis=1, keepdims=True), n)  # the kernel renormalises too
    assert got.dtype == np.float32
    assert (np.abs(got - ref) <= 2.0 ** -24 * np.abs(ref) + _band_tol(n)).all()


def test_eval_sh_compiled_matches_mpmath_at_low_bands(compiled):
    """The unrolled kernel against 50-digit values of B.3 at a few directions (the bound of test_sh)."""
    mp = pytest.importorskip("mpmath")
    from tests.test_sh import TOL_EVAL, mp_real_sh

    d = _dirs(np.random.default_rng(5), 12)
    y = sh.eval_sh(d, 9)
    for k in range(len(d)):
        for l in range(9):
            for m in range(-l, l + 1):
                ref = float(mp_real_sh(l, m, d[k], mp))
                assert abs(y[k, sh.sh_index(l, m)] - ref) <= TOL_EVAL, (l, m, k)


@pytest.mark.parametrize("n", [3, 9, 12])
def test_eval_sh_compiled_reports_the_first_bad_row(rng, compiled, n):
    d = _dirs(rng, 70000)
    d[61234] *= 1.01
    d[65000] = np.nan
    with pytest.raises(ValueError, match="entry 61234 is non-unit"):
        sh.eval_sh(d, n)
    d[61234] /= 1.01
    with pytest.raises(ValueError, match="entry 65000 is NaN or Inf"):
        sh.eval_sh(d, n)


def test_eval_sh_compiled_shapes(rng, compiled):
    assert sh.eval_sh(np.zeros((0, 3)), 4).shape == (0, 16)
    d = _dirs(rng, 24).reshape(2, 3, 4, 3)
    assert sh.eval_sh(d, 3).shape == (2, 3, 4, 9)
    strided = _dirs(rng, 40)[::2]  # not contiguous
    with kernels.use("numpy"):
        ref = sh.eval_sh(strided, 5)
    assert (np.abs(sh.eval_sh(strided, 5) - ref) <= _band_tol(5)).all()


def _rotation_tol(n: int) -> float:
    """Bound on |compiled − numpy| for an entry of a rotation matrix of n bands.

    Both run Ivanic & Ruedenberg's recurrence with the same coefficients, in
    different orders of summation.  Band l's step forms each entry from at
    most five products of entries ≤ 1 and coefficients ≤ 1, adding ≤ 10ε of
    rounding, and carries the previous band's error along amplified by at
    most the growth the module docstring measures (×1.23 per band): after
    n − 1 bands ≤ 10ε Σ_j 1.23^j.  Twice that for the two paths.
    """
    return 2 * 10 * EPS * sum(1.23 ** j for j in range(n))


def _rotations(rng, K):
    q = rng.normal(size=(K, 4))
    R = rt.quat_to_matrix(q / np.linalg.norm(q, axis=1, keepdims=True))
    R[::3] *= -1  # reflections too
    return R


@pytest.mark.parametrize("n", [1, 2, 3, 5, 9, 14])
def test_rotation_compiled_matches_numpy_path(rng, compiled, n):
    c = n * n
    R = _rotations(rng, 300)
    f, fk = rng.normal(size=(c, 2)), rng.normal(size=(300, c))
    calls = {
        "one matrix": lambda: rt.sh_rotation(R[0], n),
        "one reflection": lambda: rt.sh_rotation(R[3], n),
        "one float32": lambda: rt.sh_rotation(R[1].astype(np.float32), n),
        "rotate one": lambda: rt.rotate(f, R[0]),
        "batch": lambda: rt.sh_rotation(R, n),
        "batch out=": lambda: rt.sh_rotation(R, n, out=np.full((300, c, c), 7.0)),
        "blocks": lambda: rt.sh_rotation_blocks(R, n),
        "rotate batch": lambda: rt.rotate(f, R),
        "rotate per_rotation": lambda: rt.rotate(fk, R, per_rotation=True),
    }
    tol = _rotation_tol(n)
    for name, call in calls.items():
        got = call()
        with kernels.use("numpy"):
            ref = call()
        if isinstance(ref, list):
            assert [g.shape for g in got] == [r.shape for r in ref], name
            err = max(float(np.abs(g - r).max()) for g, r in zip(got, ref))
        else:
            assert got.shape == ref.shape, name
            # a rotated coefficient sums a band's 2l+1 products with |f| ≤ max|f|
            scale = (2 * n - 1) * float(np.abs(f).max() if "rotate" in name else 1.0)
            if "per_rotation" in name:
                scale = (2 * n - 1) * float(np.abs(fk).max())
            err = float(np.abs(got - ref).max()) / scale
        assert err <= tol, (name, err, tol)


def test_rotation_compiled_is_equivariant(rng, compiled):
    """eval_sh(R d) = D(R) eval_sh(d), the definition, for the compiled matrices (both reflections and not)."""
    n = 8
    R = _rotations(rng, 6)
    d = _dirs(rng, 50)
    D = rt.sh_rotation(R, n)
    for k in range(len(R)):
        lhs = sh.eval_sh(d @ R[k].T, n)
        rhs = sh.eval_sh(d, n) @ D[k].T
        # the values of band l are ≤ √((2l+1)/4π) ≤ 1.2; D's rows sum ≤ 2l+1 of them
        assert np.abs(lhs - rhs).max() <= 1e-13


def test_rotation_compiled_one_matches_its_batch(rng, compiled):
    """One rotation's short path gives the batch kernel's bits at every n ≤ 9.

    The batch runs the general band step (``rotation_bands``); one rotation
    runs the straight-line kernel at n ≤ ROTATION_UNROLLED_MAX and the
    general one above.  Both do the same operations on the same numbers in
    the same order, so the results are identical (signs of zeros included),
    not merely close.
    """
    R = _rotations(rng, 4)
    for n in range(1, 10):
        B = rt.sh_rotation(R, n)
        for k in range(len(R)):
            one = rt.sh_rotation(R[k], n)
            assert np.array_equal(one, B[k]) and np.array_equal(np.signbit(one), np.signbit(B[k])), (n, k)
        # the constants are cached by int n_bands only; other integer types still work
        assert np.array_equal(rt.sh_rotation(R[0], np.int64(n)), B[0]), n
    # a cached n still validates what it is given
    with pytest.raises(TypeError, match="n_bands must be an integer"):
        rt.sh_rotation(R[0], 3.0)
    with pytest.raises(ValueError, match="R is not orthogonal"):
        rt.sh_rotation(R[0] * 1.001, 3)


def test_rotation_compiled_rejects_bad_matrices(compiled):
    R = np.eye(3)
    R[0, 1] = 0.1
    with pytest.raises(ValueError, match=r"R is not orthogonal: max\|R R\^T - I\| = 0.1 > tol"):
        rt.sh_rotation(R, 3)
    R[0, 1] = np.nan
    with pytest.raises(ValueError, match="R contains NaN or Inf"):
        rt.rotate(np.zeros(9), R)


def _run(code: str, **env) -> str:
    import os

    e = dict(os.environ, PYTHONPATH=str(ROOT), **env)
    e.pop("PRTBAKE_KERNELS", None)
    e.update(env)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=e, timeout=120)
    assert out.returncode == 0, out.stderr
    return out.stdout.strip()


def test_small_work_never_imports_numba():
    """A process whose work would not pay for loading numba keeps the numpy paths and never imports it."""
    code = ("import sys, numpy as np\n"
            "from prtbake import sh, rotation as rt\n"
            "sh.eval_sh(np.array([[0.0, 0.0, 1.0]] * 1000), 9)\n"
            "for _ in range(100):\n"
            "    rt.sh_rotation(np.eye(3), 4)\n"
            "print('numba' in sys.modules)\n")
    assert _run(code) == "False"


def test_kernels_load_once_the_work_would_pay_for_it():
    """The rule of kernels.compiled: numba is imported once the callers' estimated savings reach LOAD_COST_S."""
    pytest.importorskip("numba")
    code = ("import sys\n"
            "from prtbake import kernels\n"
            "half = kernels.LOAD_COST_S / 2\n"
            "a = kernels.compiled(half)\n"
            "b = 'numba' in sys.modules\n"
            "c = kernels.compiled(half * 1.01)\n"
            "print(a is None, b, c is not None, kernels.compiled() is c)\n")
    assert _run(code) == "True False True True"


def test_no_cache_location_falls_back_to_numpy():
    """Where numba cannot cache (no writable folder), the numpy paths are taken and the values are the same."""
    pytest.importorskip("numba")
    code = ("import numba, numpy as np\n"
            "real = numba.njit\n"
            "def njit(*a, **k):\n"
            "    if k.get('cache'):\n"
            "        raise RuntimeError('cannot cache function: no locator available')\n"
            "    return real(*a, **k)\n"
            "numba.njit = njit\n"
            "from prtbake import kernels, sh\n"
            "with kernels.use('compiled'):\n"
            "    y = sh.eval_sh(np.array([[0.0, 0.6, 0.8]]), 3)\n"
            "print(kernels.load() is None, not hasattr(kernels._source.eval_sh_points, 'py_func'), float(y[0, 2]))\n")
    ok, plain, y2 = _run(code).split()
    assert ok == "True" and plain == "True"
    assert abs(float(y2) - math.sqrt(3 / (4 * math.pi)) * 0.8) <= 4 * EPS
