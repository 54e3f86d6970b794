"""The compiled relight from weight codes (prtbake.kernels.cpca) against the float64 formula and numpy's route."""

from __future__ import annotations

import numpy as np
import pytest

from prtbake import kernels
from prtbake.compress import CompressedTransfer, compress, quantise_weights
from prtbake.kernels import cpca
from prtbake.relight import rotation_matrix

EPS32 = 2.0**-24


@pytest.fixture
def fast():
    pytest.importorskip("numba")
    with kernels.use("compiled"):
        f = cpca.load()
        assert f is not None
        yield f


def _form(rng, v, K, P, m, channels=1, bits=8, matrix=False, runs=False):
    ids = (np.arange(v) * K // v) if runs else rng.integers(0, K, v)
    ct = CompressedTransfer(cluster=ids.astype(np.uint8), weights=rng.uniform(-1, 1, (v, P)).astype(np.float32),
                            means=rng.normal(size=(K, m)).astype(np.float32),
                            basis=rng.normal(size=(K, P, m)).astype(np.float32), channels=channels,
                            scale=rng.uniform(0, 1, (v, 3)).astype(np.float16) if channels == 3 else None,
                            matrix=matrix)
    return quantise_weights(ct, bits).validate()


def _reference_and_bound(ct, G):
    """The float64 relight of the decoded weights, and the bound on the kernel's distance from it.

    Per row and channel the kernel sums, in float32, the mean's projection
    and P products code × float32(step × G): each term carries the rounding
    of float32(step × G) and the decoded weight its own (code × step rounded
    once), the product one more, the P + 1 additions one each of at most the
    sum of |terms| S, and the albedo factor's multiply one: (P + 5) · 2⁻²⁴ · S
    (times the factor).  float16 → float32 of the factor is exact.
    """
    k = ct.cluster.astype(np.intp)
    w = ct.weights.astype(np.float64)
    ref = G[k, 0] + np.einsum("vp,vpw->vw", w, G[k, 1:])
    S = np.abs(G[k, 0]) + np.einsum("vp,vpw->vw", np.abs(w), np.abs(G[k, 1:]))
    if ct.scale is not None:
        f = ct.scale.astype(np.float64)
        ref, S = ref * f, S * f
    return ref, (ct.n_pca + 5) * EPS32 * S


@pytest.mark.parametrize("bits", [8, 16, 32])
@pytest.mark.parametrize("channels", [1, 3])
@pytest.mark.parametrize("runs", [False, True])
def test_compiled_relight_is_the_formula_within_float32_rounding(fast, bits, channels, runs):
    rng = np.random.default_rng(181 + bits + channels)
    # P = 6 takes the kernel's four-at-a-time step and its one-at-a-time remainder; 2100 rows cross tiles
    ct = _form(rng, 2100, 7, 6, 16 * channels, channels, bits, runs=runs)
    L, R = rng.normal(size=(16, 3)), rotation_matrix(15, 25, 35)
    out = ct.relight(L, R)
    ref, bound = _reference_and_bound(ct, ct._project(L, R, "warn"))
    assert out.dtype == np.float32 and out.shape == (2100, 3)
    assert (np.abs(out - ref) <= bound).all()
    assert (ct._coded_order()[0] is None) == runs  # runs of ids are relit in place, random ids gathered back
    # a batch of rotations is each rotation's relight, bit for bit
    batch = ct.relight(L, np.stack([R, np.eye(3)]))
    assert np.array_equal(batch[0], out) and np.array_equal(batch[1], ct.relight(L))


def test_compiled_and_numpy_routes_agree(fast):
    rng = np.random.default_rng(182)
    ct = _form(rng, 3000, 11, 5, 48, 3, 16)
    L = rng.normal(size=(16, 3))
    compiled_out = ct.relight(L)
    with kernels.use("numpy"):
        numpy_out = ct.relight(L)
    ref, bound = _reference_and_bound(ct, ct._project(L, None, "warn"))
    # numpy's route sums the same P + 1 float32 terms in BLAS's order from the decoded weights: the same bound
    assert (np.abs(numpy_out - ref) <= bound).all() and (np.abs(compiled_out - ref) <= bound).all()


def test_compiled_glossy_matrix_relight(fast):
    rng = np.random.default_rng(183)
    M = rng.normal(size=(500, 9, 9)).astype(np.float32)
    ct = compress(M, 5, 4, matrix=True, weight_bits=8)
    L = rng.normal(size=(9, 3))
    out = ct.relight(L)
    ref, bound = _reference_and_bound(ct, ct._project(L, None, "warn"))
    assert out.shape == (500, 9, 3)
    assert (np.abs(out.reshape(500, 27) - ref) <= bound).all()


def test_sorted_file_relights_to_the_same_bits_permuted(fast):
    # each row is the same float32 arithmetic wherever it sits, so sorting only moves the rows
    rng = np.random.default_rng(184)
    T = rng.normal(size=(400, 3, 16)).astype(np.float32)
    ct = compress(T, 6, 3, weight_bits=8)
    order = np.argsort(ct.cluster, kind="stable")
    s = CompressedTransfer(cluster=ct.cluster[order], weights=ct.weights[order], means=ct.means, basis=ct.basis,
                           channels=3, weight_bits=8, weight_step=ct.weight_step)
    L, R = rng.normal(size=(16, 3)), rotation_matrix(5, 10, 15)
    assert s._coded_order()[0] is None
    assert np.array_equal(s.relight(L, R), ct.relight(L, R)[order])


def test_kernel_result_does_not_depend_on_how_the_clusters_are_split(fast):
    rng = np.random.default_rng(185)
    ct = _form(rng, 5000, 9, 7, 16, runs=True)
    _, _, offsets, codes_t, scale = ct._coded_order()
    G = rng.normal(size=(9, 8, 3)).astype(np.float32)
    whole = np.zeros((5000, 3), np.float32)
    fast(offsets, codes_t, G, scale, whole, 0, 9)
    parts = np.zeros((5000, 3), np.float32)
    for k0, k1 in ((0, 2), (2, 3), (3, 9)):
        fast(offsets, codes_t, G, scale, parts, k0, k1)
    assert np.array_equal(whole, parts)


def test_numpy_mode_and_the_auto_rule(monkeypatch):
    with kernels.use("numpy"):
        assert cpca.compiled(1e9) is None
    # auto: numba is loaded only once the calls asking (these and the SH kernels') would have saved its load
    monkeypatch.setattr(kernels, "_state", {"mode": None, "module": None, "tried": False, "saved": 0.0})
    monkeypatch.setattr(kernels, "_build", lambda: "sh kernels")
    monkeypatch.setattr(cpca, "_state", {"module": None, "tried": False, "pool": None})
    monkeypatch.setattr(cpca, "_build", lambda: "kernel")
    with kernels.use("auto"):
        assert cpca.compiled(kernels.LOAD_COST_S * 0.6) is None
        assert cpca.compiled(kernels.LOAD_COST_S * 0.6) == "kernel"
        assert cpca.compiled(0.0) == "kernel"
