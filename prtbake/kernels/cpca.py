"""Compiled relight of a clustered-PCA transfer straight from its weight codes (numba).

:meth:`prtbake.compress.CompressedTransfer.relight` projects the light onto
every cluster's mean and basis once (G, K × (P + 1) rows of W values: W = 3
for exit radiance, 3c for a glossy matrix's L_in) and then needs, per vertex,

    out[v] = G[k(v), 0] + Σ_p q[v, p] · (s[k(v), p] · G[k(v), p + 1])

with q the stored integer codes and s their steps (or the float32 weights,
s = 1).  :func:`expand_sorted` does that in one pass over the vertices in
cluster order, tile by tile: it reads each vertex's P codes once (P bytes a
vertex for 8-bit codes, where an uncompressed grey 4-band transfer is 64) and
writes its W values, with the cluster's G in registers.  numpy's route
instead decodes the weights to float32 and multiplies cluster by cluster with
BLAS, whose tiny (n_k, P + 1) @ (P + 1, 3) products run far below the memory
bandwidth.  A file whose vertices are not in cluster order is relit the same
way into a cluster-order scratch, gathered back afterwards
(:meth:`prtbake.compress.CompressedTransfer.relight`).

numba is the optional ``fast`` extra, as for :mod:`prtbake.kernels`; the same
switch chooses the path (``PRTBAKE_KERNELS``, :func:`prtbake.kernels.use`),
and :func:`compiled` loads numba only once the relights asking for it would
have saved as much time as loading costs (:data:`prtbake.kernels.LOAD_COST_S`),
so one relight of a small file stays on numpy.

Arithmetic: float32 in a fixed order (see :func:`expand_sorted`), with no
fast-math, so the result does not depend on the CPU's vector width; each
output row is written by one call, so it does not depend on the thread count
either.
"""

from __future__ import annotations

import threading

import numpy as np

__all__ = ["TILE", "expand_sorted", "compiled", "load", "run_parts", "SAVES_NS_PER_VALUE"]

#: Nanoseconds per output value (v · W a relight) that the compiled pass saves over numpy's route: the
#: median (1.47 ns; −2.6 to 4.1 on the loaded machine) of ``prtbake bench compress``'s 32 cases on 10⁶ vertices
#: (docs/compression.md); the estimate by which :func:`compiled` decides when loading numba has paid.
SAVES_NS_PER_VALUE = 1.5

_lock = threading.Lock()
_state: dict = {"module": None, "tried": False, "pool": None}


#: vertices per tile of :func:`expand_sorted`: W rows of TILE float32 accumulators (6 KB for W = 3) stay in L1
TILE = 512


def expand_sorted(offsets, codes_t, G, scale, out, k0, k1):
    """Rows of clusters k0 … k1 − 1 of out (v, W) float32, the vertices in cluster order.

    Cluster k's vertices are rows offsets[k] … offsets[k + 1] − 1; each gets
    G[k, 0] + Σ_p codes_t[p, v] · G[k, p + 1], times scale[v] when scale has
    rows (the albedo factor), else nothing.

    offsets (K + 1,) int64; codes_t (P, v) int8, int16 or float32: the codes
    transposed, so that a tile's codes of one basis vector are contiguous and
    the loops over the tile's vertices become vector instructions; G (K,
    P + 1, W) float32 with the steps folded into rows 1 … P; scale (v, W)
    float32 or (0, 0).

    Arithmetic, float32 in a fixed order: the accumulator starts at the
    mean's projection and takes the basis vectors four at a time,
    ((q₀g₀ + q₁g₁) + (q₂g₂ + q₃g₃)), then one at a time.  Codes of up to 16
    bits are exact in float32, so a row's error is at most (P + 2) float32
    roundings of Σ |terms| (the test's bound).
    """
    P = codes_t.shape[0]
    W = G.shape[2]
    acc = np.zeros((W, TILE), np.float32)
    scaled = scale.shape[0] > 0
    for k in range(k0, k1):
        a = offsets[k]
        b = offsets[k + 1]
        for t0 in range(a, b, TILE):
            n = min(TILE, b - t0)
            for w in range(W):
                acc[w, :n] = G[k, 0, w]
            p = 0
            while p + 4 <= P:
                # slices, not t0 + j indices: numba then knows the index is not negative and vectorises
                c0 = codes_t[p, t0:t0 + n]
                c1 = codes_t[p + 1, t0:t0 + n]
                c2 = codes_t[p + 2, t0:t0 + n]
                c3 = codes_t[p + 3, t0:t0 + n]
                for w in range(W):
                    g0 = G[k, p + 1, w]
                    g1 = G[k, p + 2, w]
                    g2 = G[k, p + 3, w]
                    g3 = G[k, p + 4, w]
                    aw = acc[w]
                    for j in range(n):
                        aw[j] += ((np.float32(c0[j]) * g0 + np.float32(c1[j]) * g1)
                                  + (np.float32(c2[j]) * g2 + np.float32(c3[j]) * g3))
                p += 4
            while p < P:
                c0 = codes_t[p, t0:t0 + n]
                for w in range(W):
                    g0 = G[k, p + 1, w]
                    aw = acc[w]
                    for j in range(n):
                        aw[j] += np.float32(c0[j]) * g0
                p += 1
            dst = out[t0:t0 + n]
            if scaled:
                sc = scale[t0:t0 + n]
                for w in range(W):
                    aw = acc[w]
                    for j in range(n):
                        dst[j, w] = aw[j] * sc[j, w]
            else:
                for w in range(W):
                    aw = acc[w]
                    for j in range(n):
                        dst[j, w] = aw[j]


def run_parts(fn, parts) -> None:
    """``fn(part)`` for every part, the first on the calling thread and the rest on a pool kept for the process.

    A relight of 10⁶ vertices from codes takes a few milliseconds, and
    starting a fresh thread pool for each (``prtbake.parallel.thread_map``)
    costs about half a millisecond more; the pool's threads wait idle between
    relights.
    """
    parts = list(parts)
    if len(parts) <= 1:
        for part in parts:
            fn(part)
        return
    with _lock:
        if _state["pool"] is None:
            from concurrent.futures import ThreadPoolExecutor

            from ..parallel import thread_count

            _state["pool"] = ThreadPoolExecutor(max(thread_count() - 1, 1), thread_name_prefix="prtbake-cpca")
        pool = _state["pool"]
    futures = [pool.submit(fn, part) for part in parts[1:]]
    fn(parts[0])
    for f in futures:
        f.result()


def compiled(saves_s: float = 0.0):
    """The compiled :func:`expand_sorted`, or None: then the caller takes numpy's route.

    One decision for the process with :func:`prtbake.kernels.compiled`
    (``saves_s`` adds to the same estimate of what the compiled kernels would
    have saved): None while that gives None — numba not installed, the numpy
    paths chosen, or in "auto" mode until the savings repay numba's load.
    """
    from . import compiled as kernels_compiled

    return None if kernels_compiled(saves_s) is None else load()


def load():
    """Compile (or load from numba's cache) :func:`expand_sorted` now; the compiled function, or None.

    None where :func:`prtbake.kernels.load` gives None (numba not installed,
    the numpy paths chosen, or no writable cache location).
    """
    from . import _build_once, load as kernels_load

    if kernels_load() is None:
        return None
    return _build_once(_state, _lock, _build)


def _build():
    import numba

    return numba.njit(nogil=True, cache=True, error_model="numpy")(expand_sorted)
