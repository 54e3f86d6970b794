"""Interreflection: each bounce gathers the previous bounce at the hits of the direct pass's rays.

For ``mode="interreflected"`` (Sloan et al.)

    T⁽ᵇ⁾_i(p) = (ρ/π) ∫ [ray hits the front of a face at q] T⁽ᵇ⁻¹⁾_i(q) max(0, n·ω) dω,

with T⁽ᵇ⁻¹⁾(q) interpolated barycentrically from the hit triangle's
vertices; T = T⁽⁰⁾ + … + T⁽ᴷ⁾ for K = ``bounces``.  The hits are the direct
pass's own rays (same seed, same directions, the same batches per vertex):
kept from a direct pass traced with closest-hit queries in a
:class:`~prtbake.bake.hits.HitStore`, or traced again where they were not
kept (:mod:`prtbake.bake.hits`).
"""

from __future__ import annotations

import time
from typing import NamedTuple

import numpy as np

from .hits import HitStore, gather, trace_records
from .plan import Plan, chunk_ids
from .trace import Stats

__all__ = ["BounceResult", "bounce_chunk", "interreflect"]


class BounceResult(NamedTuple):
    """A chunk's share of one bounce (:func:`bounce_chunk`); the field order is the checkpoint file's."""

    ids: np.ndarray  # (K,) unique-vertex ids of the chunk
    out: np.ndarray  # (K, C·c) the bounce's transfer, SH frame (albedo of the hit points included)
    stats: Stats


def bounce_chunk(plan: Plan, k: int, nb_of: np.ndarray, prev: np.ndarray, faces: np.ndarray,
                 store: HitStore | None = None) -> BounceResult:
    """One bounce for chunk k: Σ_k w_k [front hit] T_prev(q_k) / count, (K, C·c) in the SH frame.

    ``prev`` is (v, C·c) float32 over all mesh vertices (albedo included);
    ``nb_of`` the batches each unique vertex used in the direct pass.  The
    chunk's hit records come from ``store`` when it holds them, else they
    are traced again (and offered to ``store``): the same records either way.
    """
    t_start = time.perf_counter()
    ids = chunk_ids(plan, k)
    stats = Stats()
    records = store.get(k) if store is not None else None
    if records is None:
        # the direct pass's own rays traced again: their time counts, but they are no new rays of the estimate
        again = Stats()
        records = trace_records(plan, k, nb_of, again)
        stats.ray_seconds += again.ray_seconds
        if store is not None:
            store.put(k, records)
    out = gather(plan, records, prev, faces, nb_of[ids])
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
