"""The visibility-map pass: one ray per map cell above each vertex's tangent plane, packed into bits.

A vertex's map (:mod:`prtbake.visibility`) has a bit per cell of the
equal-area octahedral map in the SH frame.  The pass traces, from the same
ray origins as the direct pass, rays towards cells' centres (turned into
the world frame by Pᵀ, docs/conventions.md) whose direction is above the
vertex's tangent plane; cells below it are stored as occluded without a
ray (the surface hides them, and a light there has n·s ≤ 0 anyway), which
halves the rays.

**Coarse to fine** (from :data:`ADAPTIVE_MIN_RES` cells a side).  Most of a
map is sky or solid occluder, and a shadow edge is a curve across it, so
the pass first traces the cells of a coarse lattice (every
:func:`coarse_step`-th cell in u and v: blocks of step × step cells, each
with its sample at its low corner), then, halving the spacing until every
cell is set, traces the new cells of the blocks whose 3 × 3 neighbourhood
of samples holds both open and blocked ones (folded across the square's
seams) or whose own sample lies below the tangent plane; every other
block's new cells take its sample's bit.  Samples below the tangent plane
say nothing about occluders, so they count as neither.  The one-block
margin refines a cell whenever an occluder touches a sample of a
neighbouring block; what it can lose is an occluder that slips between the
coarse samples of a uniform neighbourhood, narrower than the coarse
spacing (docs/visibility.md measures how often that happens on the demo
scene and the bunny against the full trace, ``step=1``).

Nothing is random, so a chunk's bits depend only on its vertices:
bit-identical for any worker count and on the Dask route.  Rays go to
Embree grouped per vertex (the fast order) in blocks of at most
:data:`VISMAP_BLOCK_RAYS`, so memory is O(block) whatever the resolution.
"""

from __future__ import annotations

import functools
import time
from typing import NamedTuple

import numpy as np

from ..parallel import one_blas_thread
from ..visibility import cell_directions, pack_bits, wrap_cell
from .plan import Plan, chunk_ids
from .trace import Stats

__all__ = ["VISMAP_BLOCK_RAYS", "ADAPTIVE_MIN_RES", "ADAPTIVE_STEPS", "COARSE_MIN_SIDE", "coarse_step", "VismapResult",
           "vismap_chunk"]

#: rays per Embree call of the pass: 2¹⁸ rays are 6 MB of float32 origins and directions, large enough
#: that the per-call overhead is negligible
VISMAP_BLOCK_RAYS = 1 << 18
#: from this resolution on, the pass traces a coarse lattice first and refines only where it is mixed
#: (see the module docstring); below it every cell is traced
ADAPTIVE_MIN_RES = 48
#: the coarse lattice's spacing in cells: the largest of these ...
ADAPTIVE_STEPS = (4, 2)
#: ... that leaves at least this many coarse samples a side, so that the coarse lattice is never
#: coarser than a 16² map's cells (12.7°)
COARSE_MIN_SIDE = 16


class VismapResult(NamedTuple):
    """A chunk's visibility maps (:func:`vismap_chunk`); the field order is the checkpoint file's."""

    ids: np.ndarray  # (K,) unique-vertex ids of the chunk
    bits: np.ndarray  # (K, ⌈res²/8⌉) uint8 packed maps (1 = unoccluded)
    stats: Stats


def _trace(plan: Plan, ids: np.ndarray, world32: np.ndarray, mask: np.ndarray, vis: np.ndarray,
           stats: Stats) -> None:
    """Trace the cells ``mask`` (K, m) of the vertices ``ids`` and write their bits into ``vis`` (K, m)."""
    m = mask.shape[1]
    per_vertex = np.count_nonzero(mask, axis=1)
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


@functools.lru_cache(maxsize=16)
def _ring(res: int, s: int) -> tuple[np.ndarray, np.ndarray]:
    """The one-block ring around the ``nb × nb`` blocks of ``s × s`` cells, folded across the square's edges.

    Returns (rows, cols) of the padded ``(nb + 2)²`` grid's ring and (its
    source blocks (n,) flat): a step of s from a block's sample across a
    seam (:func:`wrap_cell`) lands in the block it names.
    """
    nb = -(-res // s)
    pv, pu = np.meshgrid(np.arange(nb + 2), np.arange(nb + 2), indexing="ij")
    on_ring = (pv == 0) | (pv == nb + 1) | (pu == 0) | (pu == nb + 1)
    pv, pu = pv[on_ring], pu[on_ring]
    tu, tv = wrap_cell((pu - 1) * s, (pv - 1) * s, res)
    src = (np.clip(tv, 0, res - 1) // s) * nb + np.clip(tu, 0, res - 1) // s
    out = (np.stack([pv, pu]), src)
    for x in out:
        x.setflags(write=False)
    return out


def _near(flags: np.ndarray, res: int, s: int) -> np.ndarray:
    """(K, nb, nb) bool: whether any of the 3 × 3 blocks around each block (folded at the seams) is set."""
    K, nb, _ = flags.shape
    (pv, pu), src = _ring(res, s)
    pad = np.zeros((K, nb + 2, nb + 2), dtype=bool)
    pad[:, 1:-1, 1:-1] = flags
    pad[:, pv, pu] = flags.reshape(K, nb * nb)[:, src]
    rows = pad[:, :-2] | pad[:, 1:-1] | pad[:, 2:]
    return rows[:, :, :-2] | rows[:, :, 1:-1] | rows[:, :, 2:]


def _refine(vis3: np.ndarray, above3: np.ndarray, s: int) -> np.ndarray:
    """One level of the coarse-to-fine pass: the new cells of the ``s/2`` lattice to trace, (K, res, res) bool.

    The blocks are ``s × s`` cells with their sample at the low corner
    (``vis3[:, ::s, ::s]``, all set).  A block whose 3 × 3 neighbourhood of
    samples above the tangent plane is all open or all blocked fills its new
    cells from its own sample here; one with both, or whose own sample is
    below the tangent plane, is returned to be traced.
    """
    res = vis3.shape[1]
    h = s // 2
    known = np.ascontiguousarray(above3[:, ::s, ::s])
    val = np.ascontiguousarray(vis3[:, ::s, ::s])
    mixed = (_near(known & val, res, s) & _near(known & ~val, res, s)) | ~known
    fill = val & ~mixed  # the bit a block's new cells take where it is not traced
    trace = np.zeros_like(vis3)
    for dv, du in ((0, h), (h, 0), (h, h)):
        todo = above3[:, dv::s, du::s]
        nv, nu = todo.shape[1:]
        trace[:, dv::s, du::s] = todo & mixed[:, :nv, :nu]
        vis3[:, dv::s, du::s] = todo & fill[:, :nv, :nu]
    return trace


def coarse_step(res: int) -> int:
    """The spacing (cells) of the first, coarse samples of the pass at ``res`` cells per side.

    1 (every cell traced) below :data:`ADAPTIVE_MIN_RES`; else the largest of
    :data:`ADAPTIVE_STEPS` with at least :data:`COARSE_MIN_SIDE` coarse
    samples a side.

    >>> coarse_step(40), coarse_step(48), coarse_step(64)
    (1, 2, 4)
    """
    if res < ADAPTIVE_MIN_RES:
        return 1
    return next((s for s in ADAPTIVE_STEPS if res // s >= COARSE_MIN_SIDE), 1)


def vismap_chunk(plan: Plan, k: int, step: int | None = None) -> VismapResult:
    """The visibility maps of chunk k at ``plan.st.visibility`` cells per side.

    ``step`` is the spacing of the coarse samples (a power of two; default
    :func:`coarse_step`); 1 traces every cell above the tangent plane.
    """
    t_start = time.perf_counter()
    res = plan.st.visibility
    step = coarse_step(res) if step is None else int(step)
    if step < 1 or step & (step - 1):
        raise ValueError(f"step must be a power of two, got {step}")
    ids = chunk_ids(plan, k)
    world = cell_directions(res) @ plan.P  # d_world = Pᵀ d_sh, as rows
    world32 = np.ascontiguousarray(world, dtype=np.float32)
    normals32 = plan.frames[ids][:, :, 2].astype(np.float32)  # the normal is the frame's third column
    with one_blas_thread():  # a product this thin only spins OpenBLAS's threads on a loaded machine
        above = normals32 @ world32.T > 0  # (K, m)
    vis = np.zeros(above.shape, dtype=bool)
    stats = Stats()
    if step == 1:
        _trace(plan, ids, world32, above, vis, stats)
    else:
        vis3, above3 = vis.reshape(-1, res, res), above.reshape(-1, res, res)  # row = v index
        coarse = np.zeros_like(above3)
        coarse[:, ::step, ::step] = above3[:, ::step, ::step]
        _trace(plan, ids, world32, coarse.reshape(above.shape), vis, stats)
        s = step
        while s > 1:
            trace = _refine(vis3, above3, s)
            _trace(plan, ids, world32, trace.reshape(above.shape), vis, stats)
            s //= 2
    bits = pack_bits(vis)  # (K, map_bytes(res))
    stats.busy_seconds = time.perf_counter() - t_start
    return VismapResult(ids, bits, stats)
