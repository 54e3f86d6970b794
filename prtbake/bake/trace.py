"""Tracing a chunk's direct pass: its rays, their visibility projected on the direction set's SH, and the result.

A vertex's rays are the direction set turned into its frame, P·F·Rz(α)
(F = tangent frame, P = up-axis map of docs/conventions.md); the
local-frame transfer of every vertex of a chunk is one product of the
visibility with the set's weighted SH (:func:`project`), turned into the SH
frame by the batched :func:`prtbake.rotation.rotate` (:func:`to_sh`).
:func:`trace_chunk` keeps running sums (:class:`ChunkState`), so that a
``samples="auto"`` bake can resume a chunk's pilot up to the counts the
allocation gives it.  Memory is O(chunk × S) for rays, never v × S × c.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from .. import sh
from .directions import AUTO_QMC_RATE, estimate
from .plan import Plan, chunk_ids, chunk_rotations

__all__ = ["Stats", "trace_dirs", "trace_origins", "project", "to_sh", "ChunkState", "new_state", "trace_chunk",
           "finish_chunk", "DirectResult", "direct_chunk"]


@dataclass
class Stats:
    """Rays and seconds spent by chunks (added up over a bake; ``meta["rays"]``, ``meta["timing"]``).

    ``rays`` counts each ray of the estimate once: a bounce that traces the
    direct pass's rays again (:mod:`prtbake.bake.hits`) adds their seconds, not their count.
    """

    rays: int = 0
    ray_seconds: float = 0.0
    busy_seconds: float = 0.0

    def add(self, other: Stats) -> None:
        """Add ``other``'s counts to these."""
        self.rays += other.rays
        self.ray_seconds += other.ray_seconds
        self.busy_seconds += other.busy_seconds


_local = threading.local()


def _buffer(name: str, shape) -> np.ndarray:
    """A per-thread float32 scratch array of ``shape`` (reused: no page faults per chunk)."""
    size = int(np.prod(shape))
    buf = getattr(_local, name, None)
    if buf is None or buf.size < size:
        buf = np.zeros(max(size, 1), dtype=np.float32)
        setattr(_local, name, buf)
    return buf[:size].reshape(shape)


def trace_dirs(plan: Plan, M32: np.ndarray, sl: slice):
    """(K·n, 3) float32 world directions of the direction-set slice ``sl`` for each vertex
    (a per-thread buffer, valid until the thread's next call)."""
    d = plan.ds.dirs32[sl]
    n = d.shape[0]
    out = _buffer("dirs", (M32.shape[0], n, 3))
    np.matmul(d[None], M32.transpose(0, 2, 1), out=out)
    return out.reshape(-1, 3), n


def trace_origins(plan: Plan, ids: np.ndarray, n: int) -> np.ndarray:
    """(K·n, 3) float32 origins, each vertex's repeated n times (a per-thread buffer)."""
    out = _buffer("origins", (len(ids), n, 3))
    # copy whole 12-byte rows (a void view): 4× faster than broadcasting 3 floats
    rows = np.ascontiguousarray(plan.origins32[ids]).view("V12")  # (K, 1)
    out.reshape(len(ids), n * 3).view("V12")[:] = rows
    return out.reshape(-1, 3)


def project(vis: np.ndarray, WYx: np.ndarray) -> np.ndarray:
    """(K, c) float64 = vis (K, n) @ WYx (n, c), exactly (:func:`prtbake.bake.directions.exact_grid`), in row blocks.

    Exact, so every vertex gets the same bits whatever the block's shape and
    whichever kernel OpenBLAS picks on this CPU.  Blocks of at most 2¹⁸
    multiply-adds stay below OpenBLAS's threshold for threading (65536 ×
    GEMM_MULTITHREAD_THRESHOLD = 4): its own threads would fight the bake's
    workers for the cores (5–12 ms stalls per chunk against 0.1 ms).
    """
    K, n = vis.shape
    c = WYx.shape[1]
    rows = max(1, (1 << 18) // max(1, n * c))
    out = np.zeros((K, c))
    for s in range(0, K, rows):
        out[s:s + rows] = vis[s:s + rows].astype(np.float64) @ WYx
    return out


def to_sh(T_local: np.ndarray, R_sh: np.ndarray, n_bands: int) -> np.ndarray:
    """(K, c) local-frame coefficients turned into the SH frame by each vertex's (3, 3) ``R_sh``, one thread."""
    from ..rotation import rotate

    return rotate(T_local, R_sh, per_rotation=True, n_threads=1)


@dataclass
class ChunkState:
    """Running sums of a chunk's direct pass (so an adaptive bake can resume it)."""

    ids: np.ndarray
    R_sh: np.ndarray
    M32: np.ndarray
    sums: np.ndarray
    sumsq: np.ndarray
    nb: np.ndarray
    hit_any: np.ndarray
    miss_any: np.ndarray
    first_half: np.ndarray | None = None
    # the control variate (:func:`open_errors`): rays traced and escaped per vertex, and Σ_b β_b δ_b of
    # the per-batch corrections folded into sums (undone by :func:`estimate` for the pooled one)
    traced: np.ndarray | None = None
    escaped: np.ndarray | None = None
    cv: np.ndarray | None = None


def new_state(plan: Plan, k: int) -> ChunkState:
    """The empty state of chunk k: its vertices, their turns, zero sums."""
    ids = chunk_ids(plan, k)
    K, c = len(ids), plan.ds.WYx.shape[1]  # n_bands² (+ 1: the energy column)
    M, R_sh = chunk_rotations(plan, k, ids)
    return ChunkState(ids=ids, R_sh=R_sh, M32=M.astype(np.float32), sums=np.zeros((K, c)), sumsq=np.zeros((K, c)),
                      nb=np.zeros(K, dtype=np.int64), hit_any=np.zeros(K, dtype=bool), miss_any=np.zeros(K, dtype=bool))


def trace_chunk(plan: Plan, state: ChunkState, until: np.ndarray, stats: Stats, records: list | None = None) -> None:
    """Trace batches of a chunk until each vertex i has ``until[i]`` batches (resuming from ``state``).

    With ``records`` (a list) the rays take closest-hit queries, and each
    batch's front hits are appended to it (:func:`prtbake.bake.hits.batch_hits`)
    for the bounces of an interreflected bake.
    """
    st, ds = plan.st, plan.ds
    c = ds.WYx.shape[1]
    ids = state.ids
    if state.traced is None:
        state.traced = np.zeros(len(ids), dtype=np.int64)
        state.escaped = np.zeros(len(ids), dtype=np.int64)
        state.cv = np.zeros((len(ids), c))
    start = int(state.nb.min()) if len(ids) else 0
    for b in range(start, int(until.max()) if len(ids) else 0):
        active = np.flatnonzero((state.nb == b) & (until > b))
        if len(active) == 0:
            continue
        sl = ds.batch_slices[b]
        dirs, n = trace_dirs(plan, state.M32[active], sl)
        if n:
            o = trace_origins(plan, ids[active], n)
            if records is None:
                t0 = time.perf_counter()
                occ = plan.scene.occluded_internal(o, dirs)
                stats.ray_seconds += time.perf_counter() - t0
                stats.rays += len(o)
            else:
                from .hits import batch_hits, traced_hits

                hits = traced_hits(plan, o, dirs, stats)
                records.append(batch_hits(b, active, n, hits))
                occ = hits.hit
            occ = occ.reshape(len(active), n)
            est = project(~occ, ds.WYx[sl]) / ds.batch_size
            # the batch's own control variate (its spread then measures the corrected estimate's noise;
            # the transfer itself takes the pooled one: estimate)
            esc = n - np.count_nonzero(occ, axis=1)
            corr = (esc / n)[:, None] * ds.open_error[b][None, :]
            est -= corr
            state.cv[active] += corr
            state.traced[active] += n
            state.escaped[active] += esc
            if st.samples_auto:
                state.hit_any[active] |= occ.any(axis=1)
                state.miss_any[active] |= ~occ.all(axis=1)
        else:
            est = np.zeros((len(active), c))
        if len(active) == len(ids):
            state.sums += est
            state.sumsq += est * est
        else:
            state.sums[active] += est
            state.sumsq[active] += est * est
        if b == 0:
            state.first_half = state.sums.copy()
        state.nb[active] += 1


def finish_chunk(plan: Plan, state: ChunkState):
    """(T (K, c) SH frame, noise) of a traced chunk.

    With the energy column (:func:`~prtbake.bake.settings.with_energy`) the noise is (K, c + 1):
    the noise vector and, last, each vertex's estimated ‖f‖².
    """
    st, ds = plan.st, plan.ds
    n_batches = len(ds.batch_slices)
    rate = AUTO_QMC_RATE if st.sampler == "sobol" else 0.5
    sums, sumsq, nb = state.sums, state.sumsq, state.nb
    c = st.n_bands ** 2
    T_local = estimate(plan, state)
    T = to_sh(T_local[:, :c], state.R_sh, st.n_bands)
    noise = None
    if st.bands_auto and not st.samples_auto and n_batches == 2:
        # two independent halves a, b: the noise of their mean is (a − b) / 2 (in the SH frame, all coefficients)
        half_diff = (2.0 * state.first_half[:, :c] - sums[:, :c]) / nb[:, None]  # ((a) − (a + b)/2) = (a − b) / 2
        noise = to_sh(half_diff, state.R_sh, st.n_bands)
        if ds.energy:
            noise = np.concatenate([noise, T_local[:, c:]], axis=1)
    elif st.bands_auto and n_batches >= 2:
        # (K, n_bands) variance of the estimate per band (a rotation keeps each band's energy):
        # independent halves: the batch variance / m; one Sobol sequence's blocks: × m^(1 − 2·rate)
        m = np.maximum(nb, 2).astype(np.float64)
        var = np.maximum(sumsq / m[:, None] - T_local ** 2, 0.0) * (m / (m - 1.0))[:, None]
        var *= (m ** (-2.0 * rate if st.samples_auto else -1.0))[:, None]
        band = sh.band_of_each(st.n_bands)
        noise = np.stack([var[:, band == l].sum(axis=1) for l in range(st.n_bands)], axis=1)
    return T, noise


class DirectResult(NamedTuple):
    """A chunk's direct pass (:func:`direct_chunk`); the field order is the checkpoint file's."""

    ids: np.ndarray  # (K,) unique-vertex ids of the chunk
    T: np.ndarray  # (K, c) unit-albedo shadowed transfer, SH frame
    samples: np.ndarray  # (K,) samples each vertex took
    stats: Stats
    noise: np.ndarray | None  # for n_bands="auto": see finish_chunk; else None


def direct_chunk(plan: Plan, k: int, state: ChunkState | None = None,
                 until: np.ndarray | None = None, records: list | None = None) -> DirectResult:
    """Unit-albedo shadowed transfer of chunk k.

    A fixed-count bake traces every batch; ``samples="auto"`` resumes the
    pilot ``state`` up to ``until`` batches per vertex
    (:func:`prtbake.bake.auto_samples.auto_allocate`).  ``records``: see
    :func:`trace_chunk`.
    """
    t_start = time.perf_counter()
    if state is None:
        state = new_state(plan, k)
    if until is None:
        until = np.full(len(state.ids), len(plan.ds.batch_slices), dtype=np.int64)
    stats = Stats()
    trace_chunk(plan, state, until, stats, records)
    T, noise = finish_chunk(plan, state)
    stats.busy_seconds = time.perf_counter() - t_start
    return DirectResult(state.ids, T, state.nb * plan.ds.batch_size, stats, noise)
