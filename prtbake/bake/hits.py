"""Closest-hit records of a chunk's rays, kept between passes so that an interreflected bake traces its rays once.

At a fixed sample count the direct pass of an interreflected bake traces
its rays with closest-hit queries instead of occlusion queries (a ray that
hits anything is occluded, front face or back) and keeps, per batch, the
rays that hit a front face: which ray, which triangle and the barycentric
u, v — 16 bytes a hit (:class:`BatchHits`).  Every bounce then gathers the
previous bounce at those hits (:func:`gather`) without tracing again.

The records of all chunks add up to O(v × front hits per vertex), so they
live in a :class:`HitStore` with a byte budget (:data:`HIT_STORE_BYTES`).
A chunk whose records are not in this process's store (over the budget,
run by another Dask worker, resumed from a checkpoint, or a
``samples="auto"`` bake, whose direct pass resumes occlusion-traced pilots)
is traced again by :func:`trace_records`: the same rays in the same
batches, so the same records bit for bit, and the bake's output does not
depend on which chunks were kept.  Once the budget is spent, the direct
pass's remaining chunks take occlusion queries (the cheaper query; their
bounces trace again), so a budget of 0 is the route that traces every
bounce again.
"""

from __future__ import annotations

import threading
import time
from typing import NamedTuple

import numpy as np

from ..raycast import FrontHits
from .plan import Plan, chunk_ids, chunk_rotations
from .trace import Stats, trace_dirs, trace_origins

__all__ = ["HIT_STORE_BYTES", "BatchHits", "batch_hits", "HitStore", "trace_records", "traced_hits", "gather"]

#: The most bytes of hit records one process keeps for a bake: the bunny
#: (35k vertices, 256 rays each, 8.9 M rays) keeps 13 MB, 1.5 bytes a ray; a
#: mesh past the budget keeps the chunks that fit and traces the others
#: again at each bounce.
HIT_STORE_BYTES = 1 << 30


class BatchHits(NamedTuple):
    """The front-face hits of one batch of a chunk's rays (the rays of vertex ``active[i]`` are rows i·n … i·n + n − 1)."""

    batch: int  # index into the direction set's batch_slices
    active: np.ndarray  # (K_b,) int64 rows of the chunk that traced this batch
    n: int  # rays per vertex in this batch
    good: np.ndarray  # (h,) int32 ray index (row-major over active × n) of each front hit
    prim: np.ndarray  # (h,) int32 triangle hit
    u: np.ndarray  # (h,) float32 barycentric coordinates of the hit (Embree's own float32 values)
    v: np.ndarray  # (h,) float32

    @property
    def nbytes(self) -> int:
        """Bytes held by the arrays."""
        return sum(a.nbytes for a in (self.active, self.good, self.prim, self.u, self.v))


def batch_hits(b: int, active: np.ndarray, n: int, hits: FrontHits) -> BatchHits:
    """The :class:`BatchHits` of batch b from its :class:`~prtbake.raycast.FrontHits` (K_b · n rays)."""
    idx = np.int32 if len(hits.hit) < 2**31 else np.int64
    return BatchHits(b, active, n, hits.good.astype(idx), hits.prim, hits.u, hits.v)


class HitStore:
    """Each chunk's hit records (a list of :class:`BatchHits`) up to a byte budget; safe to share between threads."""

    def __init__(self, budget: int | None = None):
        self.budget = HIT_STORE_BYTES if budget is None else int(budget)
        self.used = 0
        self._chunks: dict = {}
        self._lock = threading.Lock()

    def put(self, k: int, records: list) -> bool:
        """Keep chunk k's records if they fit in what is left of the budget; True if kept."""
        size = sum(r.nbytes for r in records)
        with self._lock:
            if k in self._chunks or self.used + size > self.budget:
                return False
            self._chunks[k] = records
            self.used += size
            return True

    def has_room(self) -> bool:
        """Some of the budget is left (a direct pass stops collecting records, and takes occlusion queries, once not)."""
        with self._lock:
            return self.used < self.budget

    def get(self, k: int):
        """Chunk k's records, or None."""
        with self._lock:
            return self._chunks.get(k)

    def __len__(self) -> int:
        return len(self._chunks)


def trace_records(plan: Plan, k: int, nb_of: np.ndarray, stats: Stats) -> list:
    """Chunk k's hit records, traced with closest-hit queries: the batches each vertex used in the direct pass."""
    ds = plan.ds
    ids = chunk_ids(plan, k)
    M, _ = chunk_rotations(plan, k, ids)
    M32 = M.astype(np.float32)
    nbk = nb_of[ids]
    records = []
    for b in range(len(ds.batch_slices)):
        active = np.flatnonzero(nbk > b)
        if len(active) == 0:
            break
        dirs, n = trace_dirs(plan, M32[active], ds.batch_slices[b])
        if not n:
            continue
        o = trace_origins(plan, ids[active], n)
        records.append(batch_hits(b, active, n, traced_hits(plan, o, dirs, stats)))
    return records


def traced_hits(plan: Plan, o: np.ndarray, dirs: np.ndarray, stats: Stats) -> FrontHits:
    """Closest hits of internal-frame rays, their time and count added to ``stats``."""
    t0 = time.perf_counter()
    hits = plan.scene.front_hits_internal(o, dirs)
    stats.ray_seconds += time.perf_counter() - t0
    stats.rays += len(o)
    return hits


def gather(plan: Plan, records: list, prev: np.ndarray, faces: np.ndarray, nbk: np.ndarray) -> np.ndarray:
    """(K, C·c) float64 Σ_k w_k [front hit] T_prev(q_k) / batches, T_prev interpolated barycentrically at each hit.

    ``prev`` is (v, C·c) float32 over all mesh vertices; ``nbk`` (K,) the
    batches each vertex of the chunk used.
    """
    ds = plan.ds
    out = np.zeros((len(nbk), prev.shape[1]))
    for r in records:
        if len(r.good) == 0:
            continue
        sl = ds.batch_slices[r.batch]
        corners = faces[r.prim]  # (h, 3) mesh vertex ids
        u, v = r.u.astype(np.float64), r.v.astype(np.float64)
        w = ds.weight[sl][r.good % r.n] / ds.batch_size
        val = (prev[corners[:, 0]] * ((1.0 - u - v) * w)[:, None]
               + prev[corners[:, 1]] * (u * w)[:, None]
               + prev[corners[:, 2]] * (v * w)[:, None])
        rows = r.active[r.good // r.n]
        uniq, first = np.unique(rows, return_index=True)
        out[uniq] += np.add.reduceat(val, first, axis=0)
    # the estimate divides by the vertex's own number of batches
    out /= np.maximum(nbk, 1)[:, None]
    return out
