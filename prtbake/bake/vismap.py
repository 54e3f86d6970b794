"""The visibility-map pass: one ray per map cell above each vertex's tangent plane, packed into bits.

A vertex's map (:mod:`prtbake.visibility`) has a bit per cell of the
equal-area octahedral map in the SH frame.  The pass traces, from the same
ray origins as the direct pass, one ray towards each cell's centre (turned
into the world frame by Pᵀ, docs/conventions.md) whose direction is above
the vertex's tangent plane; cells below it are stored as occluded without a
ray (the surface hides them, and a light there has n·s ≤ 0 anyway), which
halves the rays.  Every such cell is traced: filling cells in from traced
neighbours would lose the occluders that fit between those
(docs/visibility.md).

Nothing is random, so a chunk's bits depend only on its vertices:
bit-identical for any worker count and on the Dask route.  Rays go to
Embree grouped per vertex (the fast order) in blocks of at most
:data:`VISMAP_BLOCK_RAYS`, so memory is O(block) whatever the resolution.
"""

from __future__ import annotations

import time
from typing import NamedTuple

import numpy as np

from ..visibility import cell_directions, pack_bits
from .plan import Plan, chunk_ids
from .trace import Stats

__all__ = ["VISMAP_BLOCK_RAYS", "VismapResult", "vismap_chunk"]

#: rays per Embree call of the pass: 2¹⁸ rays are 6 MB of float32 origins and directions, large enough
#: that the per-call overhead is negligible
VISMAP_BLOCK_RAYS = 1 << 18


class VismapResult(NamedTuple):
    """A chunk's visibility maps (:func:`vismap_chunk`); the field order is the checkpoint file's."""

    ids: np.ndarray  # (K,) unique-vertex ids of the chunk
    bits: np.ndarray  # (K, ⌈res²/8⌉) uint8 packed maps (1 = unoccluded)
    stats: Stats


def _trace(plan: Plan, ids: np.ndarray, world32: np.ndarray, mask: np.ndarray, vis: np.ndarray,
           stats: Stats) -> None:
    """Trace the cells ``mask`` (K, m) of the vertices ``ids`` and write their bits into ``vis`` (K, m)."""
    m = mask.shape[1]
    per_vertex = mask.sum(axis=1)
    rows = max(1, VISMAP_BLOCK_RAYS // max(1, m))
    flat_vis = vis.reshape(-1)
    for s in range(0, len(ids), rows):
        flat = np.flatnonzero(mask[s:s + rows])  # row-major: grouped per vertex
        if len(flat) == 0:
            continue
        o = np.repeat(plan.origins32[ids[s:s + rows]], per_vertex[s:s + rows], axis=0)
        d = np.take(world32, flat % m, axis=0)
        t0 = time.perf_counter()
        occ = plan.scene.occluded_internal(o, d)
        stats.ray_seconds += time.perf_counter() - t0
        stats.rays += len(o)
        flat_vis[s * m + flat] = ~occ


def vismap_chunk(plan: Plan, k: int) -> VismapResult:
    """The visibility maps of chunk k at ``plan.st.visibility`` cells per side."""
    t_start = time.perf_counter()
    res = plan.st.visibility
    ids = chunk_ids(plan, k)
    world = cell_directions(res) @ plan.P  # d_world = Pᵀ d_sh, as rows
    world32 = np.ascontiguousarray(world, dtype=np.float32)
    above = plan.frames[ids][:, :, 2] @ world.T > 0  # (K, m): the normal is the frame's third column
    vis = np.zeros(above.shape, dtype=bool)
    stats = Stats()
    _trace(plan, ids, world32, above, vis, stats)
    bits = pack_bits(vis)  # (K, map_bytes(res))
    stats.busy_seconds = time.perf_counter() - t_start
    return VismapResult(ids, bits, stats)
