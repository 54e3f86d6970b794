"""The glossy pass: per vertex the transfer matrix M_ij = ∫_{H+} V y_i y_j and the diffuse vector, from one set of rays.

Sloan, Kautz & Snyder 2002 §5 (appendix B.22–B.31): the shadowed incident
radiance of a vertex is L_in(ω) = V(ω) L(ω) on the upper hemisphere of its
normal (0 below: the surface itself), and its SH projection is L_in = M L.
Each vertex traces the direction set once; the same visibility gives

* the diffuse transfer T_i = (1/π) ∫ V max(0, cos θ) y_i (as the shadowed
  mode, albedo folded in later by the baker), and
* the matrix M_ij = ∫_{H+} V y_i y_j, (v, c, c).

**Direction set.**  M has no cosine in it, so a cosine-distributed set
(the shadowed mode's Sobol default) would weight it by π/cos θ, a weight
without a finite variance at the horizon.  The glossy mode draws the same
scrambled Sobol points mapped to the *uniform* hemisphere (pdf 1/2π): both
weights are bounded, 2 cos θ for T and 2π for M (:func:`glossy_direction_set`).
The control variate is the shadowed mode's: the set's known error on a
fully open vertex, for T (the clamped cosine) and for M (the hemisphere
Gram matrix ∫_{H+} y_i y_j, exact by Gauss–Legendre × trapezoid
quadrature, :func:`hemisphere_gram`), subtracted scaled by the escaped
fraction.

**Memory** O(chunk): a chunk holds its K × S visibility and K × c² sums;
nothing of size v × S × c is formed.  **Determinism**: the chunks, their
turns and the projection are the shadowed pass's
(:func:`prtbake.bake.trace.project` sums exactly on the grid of
:func:`prtbake.bake.directions.exact_grid`), so any number of workers gives
the same bits.  Fixed ``samples`` and ``n_bands`` only.

**Seam for compression**: the pass returns M per vertex as a plain
(v, c, c) array (``TransferFile.matrix``); a compressed form replaces that
array and :func:`prtbake.glossy.incident_radiance`, nothing else.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from .. import sh
from ..sampling import sobol_2d, stratified_square
from .directions import DirectionSet, exact_grid, open_errors
from .plan import Plan, chunk_ids, chunk_rotations
from .settings import Settings
from .trace import Stats, project, to_sh, trace_dirs, trace_origins

__all__ = ["GlossyDirectionSet", "GlossyResult", "glossy_direction_set", "hemisphere_gram",
           "square_to_uniform_hemisphere", "glossy_chunk"]


def square_to_uniform_hemisphere(u) -> np.ndarray:
    """(n, 3) directions uniform on the upper hemisphere (+z) from (n, 2) points of the unit square.

    z = u₀, φ = 2π u₁ (pdf 1/2π).
    """
    u = np.asarray(u, dtype=np.float64)
    z = u[:, 0]
    s = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = 2.0 * np.pi * u[:, 1]
    return np.stack([s * np.cos(phi), s * np.sin(phi), z], axis=1)


def hemisphere_gram(n_bands: int) -> np.ndarray:
    """(c, c) ∫_{z>0} y_i y_j dω: the transfer matrix of a fully open vertex in its local frame (+z = normal).

    y_i y_j is a polynomial of degree ≤ 2(n − 1) in (x, y, z): Gauss–Legendre
    in z on [0, 1] with 2n nodes and the trapezoid rule in φ with 4n + 2
    points integrate it exactly (up to rounding).
    """
    n = int(n_bands)
    x, w = np.polynomial.legendre.leggauss(2 * n)
    z, wz = 0.5 * (x + 1.0), 0.5 * w
    n_phi = 4 * n + 2
    phi = 2 * np.pi * np.arange(n_phi) / n_phi
    s = np.sqrt(1.0 - z * z)
    d = np.stack([np.outer(s, np.cos(phi)), np.outer(s, np.sin(phi)), np.repeat(z[:, None], n_phi, axis=1)], axis=-1)
    Y = sh.eval_sh(d.reshape(-1, 3), n, n_threads=1)
    wt = np.repeat(wz, n_phi) * (2 * np.pi / n_phi)
    return (Y * wt[:, None]).T @ Y


@dataclass
class GlossyDirectionSet(DirectionSet):
    """The glossy mode's direction set: the diffuse arrays of :class:`DirectionSet` and the matrix's own."""

    #: (N, c²) 2π y_i y_j of the local directions on an exact-sum grid (:func:`exact_grid`)
    WYYx: np.ndarray | None = None
    #: (c²,) the set's estimate of a fully open vertex's matrix minus :func:`hemisphere_gram` (0: no control variate)
    open_error_M: np.ndarray | None = None


def glossy_direction_set(st: Settings) -> GlossyDirectionSet:
    """``st.samples`` directions uniform on the hemisphere, drawn from ``SeedSequence(seed, spawn_key=(0,))``.

    "sobol" (default) and "stratified" map their points of the square; "uniform" and "cosine" (independent
    draws) become independent uniform points: the matrix wants a weight without 1/cos θ whatever the sampler.
    """
    rng = np.random.default_rng(np.random.SeedSequence(st.seed, spawn_key=(0,)))
    B = st.samples
    if st.sampler == "sobol":
        u = sobol_2d(B, rng)
    elif st.sampler == "stratified":
        u = stratified_square(B, rng)
    else:
        u = rng.random((B, 2))
    d = square_to_uniform_hemisphere(u)
    # sweep in azimuth: coherent rays trace faster (as the shadowed set)
    d = d[np.argsort(np.arctan2(d[:, 1], d[:, 0]), kind="stable")]
    n = st.n_bands
    c = n * n
    w = 2.0 * d[:, 2]  # cos / (pdf π), pdf = 1/(2π)
    Y = sh.eval_sh(d, n, n_threads=1)
    WY = Y * w[:, None]
    WYx = exact_grid(WY, B)
    slices = [slice(0, B)]
    open_error, open_t = open_errors(WYx, slices, B, n, False)
    WYYx = exact_grid(2.0 * np.pi * (Y[:, :, None] * Y[:, None, :]).reshape(B, c * c), B)
    open_error_M = WYYx.sum(axis=0) / B - hemisphere_gram(n).reshape(-1)
    if not st.control_variate:
        open_error = np.zeros_like(open_error)
        open_error_M = np.zeros_like(open_error_M)
    open_cum = np.concatenate([np.zeros((1, open_error.shape[1])), np.cumsum(open_error, axis=0)])
    return GlossyDirectionSet(dirs32=np.ascontiguousarray(d, dtype=np.float32), weight=w, Y=Y, WY=WY, WYx=WYx,
                              batch_slices=slices, batch_size=B, energy=False, open_error=open_error,
                              open_cum=open_cum, open_t=open_t, WYYx=WYYx, open_error_M=open_error_M)


class GlossyResult(NamedTuple):
    """A chunk of the glossy pass (:func:`glossy_chunk`); the field order is the checkpoint file's."""

    ids: np.ndarray  # (K,) unique-vertex ids of the chunk
    T: np.ndarray  # (K, c) unit-albedo shadowed transfer, SH frame
    M: np.ndarray  # (K, c, c) float32 transfer matrix, SH frame
    samples: np.ndarray  # (K,) samples each vertex took
    stats: Stats
    noise: np.ndarray | None  # always None (no adaptive modes); kept so the baker reads every direct result alike


def _matrix_to_sh(M_local: np.ndarray, R_sh: np.ndarray, n_bands: int) -> np.ndarray:
    """(K, c, c) D M Dᵀ with D the SH rotation of each vertex's local → SH-frame turn (B.28: M turns as an operator)."""
    from ..rotation import sh_rotation

    D = sh_rotation(R_sh, n_bands)
    return D @ M_local @ D.transpose(0, 2, 1)


def glossy_chunk(plan: Plan, k: int) -> GlossyResult:
    """The diffuse transfer and the transfer matrix of chunk k's vertices, from one trace of the direction set."""
    t_start = time.perf_counter()
    ds = plan.ds
    n = plan.st.n_bands
    c = n * n
    ids = chunk_ids(plan, k)
    K = len(ids)
    M, R_sh = chunk_rotations(plan, k, ids)
    stats = Stats()
    dirs, S = trace_dirs(plan, M.astype(np.float32), ds.batch_slices[0])
    if K and S:
        o = trace_origins(plan, ids, S)
        t0 = time.perf_counter()
        occ = plan.scene.occluded_internal(o, dirs).reshape(K, S)
        stats.ray_seconds += time.perf_counter() - t0
        stats.rays += K * S
        vis = ~occ
        beta = (S - np.count_nonzero(occ, axis=1)) / S
    else:
        vis = np.zeros((K, S), dtype=bool)
        beta = np.zeros(K)
    B = ds.batch_size
    T_local = project(vis, ds.WYx) / B - beta[:, None] * ds.open_error[0][None, :]
    M_local = project(vis, ds.WYYx) / B - beta[:, None] * ds.open_error_M[None, :]
    T = to_sh(T_local, R_sh, n)
    Msh = _matrix_to_sh(M_local.reshape(K, c, c), R_sh, n) if K else np.zeros((0, c, c))
    stats.busy_seconds = time.perf_counter() - t_start
    return GlossyResult(ids, T, Msh.astype(np.float32), np.full(K, B, dtype=np.int64), stats, None)
