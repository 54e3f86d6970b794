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


#: a float32 3-vector as one 12-byte item: gathering rows of (n, 3) float32 through this view moves
#: each row as one element, several times faster than np.take(..., axis=0) on the (n, 3) array
_ROW = np.dtype((np.void, 12))


def _rows(a: np.ndarray) -> np.ndarray:
    """(n,) 12-byte items viewing the rows of a C-contiguous (n, 3) float32 array (see :data:`_ROW`)."""
    return np.ascontiguousarray(a, dtype=np.float32).view(_ROW).reshape(-1)


def _flat(a: np.ndarray) -> np.ndarray:
    """(K, a, b) C-contiguous as a (K, a·b) view (spelt out, so that K = 0 reshapes too)."""
    return a.reshape(a.shape[0], a.shape[1] * a.shape[2])


def _trace(plan: Plan, origins: np.ndarray, dirs: np.ndarray, mask: np.ndarray, vis: np.ndarray,
           stats: Stats) -> None:
    """Trace the cells ``mask`` (K, L) and write their bits into ``vis`` (K, L), both C-contiguous.

    Row k is a vertex (ray origin ``origins[k]``), column j a cell of the
    level's lattice (direction ``dirs[j]``), both as :func:`_rows` items.
    Rays go to Embree grouped per vertex, cells in row-major order, in blocks
    of whole vertices holding at most :data:`VISMAP_BLOCK_RAYS` cells of the
    lattice (one vertex at least), so memory is O(block); Embree answers each
    ray on its own, so the blocking changes no bit.
    """
    K, L = mask.shape
    rows = max(1, VISMAP_BLOCK_RAYS // L)
    flat_vis = vis.reshape(-1)
    for r0 in range(0, K, rows):
        flat = np.flatnonzero(mask[r0:r0 + rows])  # row-major: grouped per vertex
        if len(flat) == 0:
            continue
        # flat is sorted, so each vertex's rays end where the next vertex's row starts
        starts = np.arange(0, min(rows, K - r0) * L, L)
        per_vertex = np.diff(np.searchsorted(flat, starts), append=len(flat))
        col = flat - np.repeat(starts, per_vertex)
        o = np.repeat(origins[r0:r0 + rows], per_vertex).view(np.float32).reshape(-1, 3)
        d = np.take(dirs, col).view(np.float32).reshape(-1, 3)
        t0 = time.perf_counter()
        occ = plan.scene.occluded_internal(o, d)
        stats.ray_seconds += time.perf_counter() - t0
        stats.rays += len(flat)
        flat_vis[r0 * L + flat] = ~occ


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
    rows = pad[:, :-2] | pad[:, 1:-1] | pad[:, 2:]  # (K, nb, nb + 2)
    # the columns' OR over the flattened rows shifted by 0, 1, 2: one long pass instead of K·nb short
    # ones; the last two columns of each row mix in the next row and are cut off
    flat = rows.reshape(-1)
    out = np.zeros_like(rows)
    near = out.reshape(-1)[:-2]
    np.bitwise_or(flat[:-2], flat[1:-1], out=near)
    near |= flat[2:]
    return out[:, :, :nb]


def _doubled(flags: np.ndarray) -> np.ndarray:
    """(K, nb, 1, nb) uint16 whose two bytes are each the flag of (K, nb, nb) bool ``flags``."""
    return (flags.view(np.uint8).astype(np.uint16) * np.uint16(0x0101))[:, :, None, :]


def _refine(val: np.ndarray, known: np.ndarray, above_h: np.ndarray, res: int, s: int) -> tuple:
    """One level of the coarse-to-fine pass, on the lattices of the ``s`` and ``s/2`` spacings.

    ``val`` and ``known`` (K, nb, nb) are the bits and the above-the-tangent-
    plane flags of the blocks' samples (cells ``[::s, ::s]`` of the map);
    ``above_h`` is the flag of every cell of the ``s/2`` lattice (cells
    ``[::s/2, ::s/2]``).  A block whose 3 × 3 neighbourhood of samples above
    the tangent plane is all open or all blocked fills its new cells from its
    own sample here; one with both, or whose own sample is below the tangent
    plane, has them returned to be traced.  Returns (the ``s/2`` lattice's
    bits with the filled cells set, the cells to trace), both like ``above_h``.
    """
    K = len(val)
    near = _near(np.concatenate([known & val, known & ~val]), res, s)  # one call: open, then blocked
    mixed = (near[:K] & near[K:]) | ~known
    fill = val & ~mixed  # the bit a block's new cells take where it is not traced
    nb = val.shape[1]
    n = above_h.shape[1]
    if n != 2 * nb:  # the last block row and column are cut by the map's edge: pad them to whole blocks
        padded = np.zeros((K, 2 * nb, 2 * nb), dtype=bool)
        padded[:, :n, :n] = above_h
        above_h = padded
    # a block's flag goes to its 2 × 2 cells of the finer lattice: two neighbouring cells of a row read as one
    # uint16 meets the flag's byte doubled (× 0x0101), broadcast over the block's two rows, so each
    # test is one pass over contiguous memory (np.repeat or size-2 axes cost several times more)
    pairs = above_h.view(np.uint16).reshape(K, nb, 2, nb)
    trace = (pairs & _doubled(mixed)).view(bool).reshape(K, 2 * nb, 2 * nb)
    val_h = (pairs & _doubled(fill)).view(bool).reshape(K, 2 * nb, 2 * nb)
    trace[:, ::2, ::2] = False  # the samples themselves are known
    val_h[:, ::2, ::2] = val
    if n != 2 * nb:
        trace, val_h = np.ascontiguousarray(trace[:, :n, :n]), np.ascontiguousarray(val_h[:, :n, :n])
    return val_h, trace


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
    origins = _rows(plan.origins32[ids])
    stats = Stats()
    if step == 1:
        vis = np.zeros(above.shape, dtype=bool)
        _trace(plan, origins, _rows(world32), above, vis, stats)
    else:
        # each level works on its own lattice of cells (every s-th in u and v), contiguous, so no
        # pass runs over the full res² grid before the last
        above3, world3 = above.reshape(-1, res, res), _rows(world32).reshape(res, res)  # row = v index
        s = step
        known = np.ascontiguousarray(above3[:, ::s, ::s])
        vis = np.zeros_like(known)
        _trace(plan, origins, world3[::s, ::s].ravel(), _flat(known), _flat(vis), stats)
        while s > 1:
            h = s // 2
            above_h = np.ascontiguousarray(above3[:, ::h, ::h]) if h > 1 else above3
            vis, trace = _refine(vis, known, above_h, res, s)
            _trace(plan, origins, world3[::h, ::h].ravel(), _flat(trace), _flat(vis), stats)
            known, s = above_h, h
        vis = vis.reshape(above.shape)
    bits = pack_bits(vis)  # (K, map_bytes(res))
    stats.busy_seconds = time.perf_counter() - t_start
    return VismapResult(ids, bits, stats)
