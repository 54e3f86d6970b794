"""Interreflection: each bounce re-traces the direct pass's rays and gathers the previous bounce at the hits.

For ``mode="interreflected"`` (Sloan et al.)

    T⁽ᵇ⁾_i(p) = (ρ/π) ∫ [ray hits the front of a face at q] T⁽ᵇ⁻¹⁾_i(q) max(0, n·ω) dω,

with T⁽ᵇ⁻¹⁾(q) interpolated barycentrically from the hit triangle's
vertices; T = T⁽⁰⁾ + … + T⁽ᴷ⁾ for K = ``bounces``.  Each chunk's rays are
traced again (same seed, same directions, the same batches per vertex as
its direct pass) with closest-hit queries instead of storing v × S hits.
"""

from __future__ import annotations

import time
from typing import NamedTuple

import numpy as np

from .plan import Plan, chunk_ids, chunk_rotations
from .trace import Stats, trace_dirs, trace_origins

__all__ = ["BounceResult", "bounce_chunk", "interreflect"]


class BounceResult(NamedTuple):
    """A chunk's share of one bounce (:func:`bounce_chunk`); the field order is the checkpoint file's."""

    ids: np.ndarray  # (K,) unique-vertex ids of the chunk
    out: np.ndarray  # (K, C·c) the bounce's transfer, SH frame (albedo of the hit points included)
    stats: Stats


def bounce_chunk(plan: Plan, k: int, nb_of: np.ndarray, prev: np.ndarray, faces: np.ndarray) -> BounceResult:
    """One bounce for chunk k: Σ_k w_k [front hit] T_prev(q_k) / count, (K, C·c) in the SH frame.

    ``prev`` is (v, C·c) float32 over all mesh vertices (albedo included);
    ``nb_of`` the batches each unique vertex used in the direct pass.
    """
    t_start = time.perf_counter()
    ds = plan.ds
    ids = chunk_ids(plan, k)
    K = len(ids)
    M, _ = chunk_rotations(plan, k, ids)
    M32 = M.astype(np.float32)
    stats = Stats()
    cc = prev.shape[1]
    out = np.zeros((K, cc))
    nbk = nb_of[ids]
    for b in range(len(ds.batch_slices)):
        active = np.flatnonzero(nbk > b)
        if len(active) == 0:
            break
        sl = ds.batch_slices[b]
        dirs, n = trace_dirs(plan, M32[active], sl)
        if not n:
            continue
        o = trace_origins(plan, ids[active], n)
        t0 = time.perf_counter()
        hits = plan.scene.intersect_internal(o, dirs)
        stats.ray_seconds += time.perf_counter() - t0
        stats.rays += len(o)
        good = np.flatnonzero(hits.front)
        if len(good) == 0:
            continue
        corners = faces[hits.prim[good]]  # (h, 3) mesh vertex ids
        u, v = hits.u[good], hits.v[good]
        w = ds.weight[sl][good % n] / ds.batch_size
        val = (prev[corners[:, 0]] * ((1.0 - u - v) * w)[:, None]
               + prev[corners[:, 1]] * (u * w)[:, None]
               + prev[corners[:, 2]] * (v * w)[:, None])
        rows = active[good // n]
        uniq, first = np.unique(rows, return_index=True)
        out[uniq] += np.add.reduceat(val, first, axis=0)
    # the estimate divides by the vertex's own number of batches
    out /= np.maximum(nbk, 1)[:, None]
    stats.busy_seconds = time.perf_counter() - t_start
    return BounceResult(ids, out, stats)


def interreflect(plan, T_unit, rho, grey, inverse, nb_of, run_pass, pass_times, receiver_albedo: bool = True):
    """Direct + ``bounces`` indirect bounces; returns (T_total (v, c) or (v, 3, c), stats).

    ``run_pass(name, kind, per_chunk, shared)`` yields (k, result) for every chunk of a pass.
    ``receiver_albedo`` False leaves each vertex's own albedo out of its total (a texture
    supplies it per point), while what the next bounce gathers still carries it.
    """
    st = plan.st
    V, c = T_unit.shape
    C = 1 if grey else 3
    rho2 = rho.reshape(V, C)  # (v, C)
    live = inverse >= 0
    direct = T_unit[:, None, :] * rho2[:, :, None]  # (v, C, c) albedo folded in
    total = direct.copy() if receiver_albedo else np.repeat(T_unit[:, None, :], C, axis=1)
    prev = direct.reshape(V, C * c).astype(np.float32)
    stats = Stats()
    for b in range(st.bounces):
        t0 = time.perf_counter()
        gathered = np.zeros((len(plan.order), C * c))
        for _, r in run_pass(f"bounce{b + 1}", "bounce", None, (nb_of, prev)):
            gathered[r.ids] = r.out
            stats.add(r.stats)
        nxt = np.zeros((V, C, c))
        got = gathered[inverse[live]].reshape(-1, C, c)
        nxt[live] = got * rho2[live][:, :, None]
        if receiver_albedo:
            total += nxt
        else:
            total[live] += got
        prev = nxt.reshape(V, C * c).astype(np.float32)
        pass_times.append(time.perf_counter() - t0)
    return (total[:, 0, :] if grey else total), stats
