"""The fixed direction set every vertex shares, and its control variate (the set's known error on an open vertex).

* **One fixed direction set** of S samples in the local tangent frame
  (+z = normal), drawn once from the seed (``SeedSequence(seed,
  spawn_key=(0,))``); ``eval_sh`` of those local directions is computed once
  (S × c).  For a vertex the local-frame transfer is one BLAS product,
  (V·cos/pdf/π)(S) @ Y_local(S, c).  The set is cut into batches: one for a
  fixed count, :data:`~prtbake.bake.settings.AUTO_BATCH`-sample blocks of one
  sequence for ``samples="auto"``, two independent halves for
  ``n_bands="auto"`` at a fixed count (:func:`~prtbake.bake.settings.replicate_halves`).
* **Control variate** (default; ``control_variate=False`` for the plain
  estimate): the set's error on a fully open vertex is known (the clamped
  cosine lobe is closed form), the same vector for every open vertex, and
  is subtracted scaled by the vertex's escaped fraction — exact for open and
  fully blocked vertices; for the rest unbiased with independent samples,
  and for nets and strata biased below the noise of a 200-seed mean
  (:func:`estimate`).
"""

from __future__ import annotations

import dataclasses
import math
import threading
from collections import OrderedDict
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .. import sh
from ..sampling import sample_directions
from .settings import AUTO_BATCH, AUTO_MAX_SAMPLES, IID_SAMPLERS, OPEN_NORM, Settings, replicate_halves, with_energy

if TYPE_CHECKING:  # annotations only: the plan and the chunk state hold a direction set
    from .plan import Plan
    from .trace import ChunkState

__all__ = ["AUTO_QMC_RATE", "DIRECTION_CACHE_BYTES", "DirectionSet", "direction_set", "shared_direction_set",
           "clear_direction_sets", "open_errors", "estimate"]

#: adaptive sampling: the error of the first m batches of one scrambled Sobol
#: sequence falls as m^-AUTO_QMC_RATE times the spread of single-batch means
#: (Owen-scrambled nets of a function with discontinuities: variance
#: O(N^-3/2), error N^-3/4), not as m^-1/2 as for independent batches
AUTO_QMC_RATE = 0.75


@dataclass
class DirectionSet:
    """The fixed local direction set, in batches (:func:`direction_set`)."""

    dirs32: np.ndarray  # (N, 3) float32, local frame, only the directions traced
    weight: np.ndarray  # (N,) cos/(pdf·π) per sample (the MC estimate divides by the count)
    Y: np.ndarray  # (N, c) float64: eval_sh of the local directions
    WY: np.ndarray  # (N, c) weight[:, None] * Y
    #: (N, c) WY on a grid on which any batch's sum is exact in float64 (c + 1 columns when ``energy``):
    #: see :func:`exact_grid`
    WYx: np.ndarray
    batch_slices: list  # per batch: slice into the arrays
    batch_size: int  # samples per batch (the divisor of its estimate)
    energy: bool = False  # WYx's last column estimates ∫ (V cos⁺/π)² dω (see with_energy)
    #: (n_batches, columns of WYx) float64: each batch's own estimate of a fully open vertex minus the
    #: exact value (its quadrature error, known without a ray: see :func:`open_errors`)
    open_error: np.ndarray | None = None
    open_cum: np.ndarray | None = None  # (n_batches + 1, columns): cumulative sums of open_error
    open_t: np.ndarray | None = None  # (columns,) the exact transfer of a fully open vertex (local frame)


def direction_set(st: Settings) -> DirectionSet:
    """The direction set of the settings ``st``: drawn from its seed, batched, with its open-vertex errors."""
    if st.mode == "glossy":  # uniform on the hemisphere, with the matrix's arrays
        from .glossy import glossy_direction_set

        return glossy_direction_set(st)
    rng = np.random.default_rng(np.random.SeedSequence(st.seed, spawn_key=(0,)))
    if st.samples_auto:
        B, nb = AUTO_BATCH, AUTO_MAX_SAMPLES // AUTO_BATCH
        d, pdf = sample_directions(st.sampler, B, rng, batches=nb)
    elif replicate_halves(st):
        # n_bands="auto" at a fixed count: two independent half-size sets, whose
        # difference measures the sampling noise of each band
        B, nb = st.samples // 2, 2
        d2 = [sample_directions(st.sampler, B, np.random.default_rng(np.random.SeedSequence(st.seed, spawn_key=(0, r))))
              for r in range(2)]
        d, pdf = np.concatenate([x[0] for x in d2]), np.concatenate([x[1] for x in d2])
    else:
        B, nb = st.samples, 1
        d, pdf = sample_directions(st.sampler, B, rng, batches=nb)
    cos = d[:, 2]
    keep_d, keep_w, slices = [], [], []
    start = 0
    for b in range(nb):
        db, cb, pb = d[b * B:(b + 1) * B], cos[b * B:(b + 1) * B], pdf[b * B:(b + 1) * B]
        up = cb > 0  # below the horizon max(0, cos) = 0: never traced
        db, cb, pb = db[up], cb[up], pb[up]
        # sweep each batch in azimuth: coherent rays trace faster (raycast notes)
        order = np.argsort(np.arctan2(db[:, 1], db[:, 0]), kind="stable")
        keep_d.append(db[order])
        keep_w.append((cb / (pb * np.pi))[order])
        slices.append(slice(start, start + len(order)))
        start += len(order)
    dirs = np.concatenate(keep_d) if keep_d else np.zeros((0, 3))
    w = np.concatenate(keep_w) if keep_w else np.zeros(0)
    Y = sh.eval_sh(dirs, st.n_bands, n_threads=1) if len(dirs) else np.zeros((0, st.n_bands ** 2))
    WY = Y * w[:, None]
    energy = with_energy(st)
    WYx = exact_grid(np.concatenate([WY, (w * dirs[:, 2] / np.pi)[:, None]], axis=1) if energy else WY, B)
    open_error, open_t = open_errors(WYx, slices, B, st.n_bands, energy)
    if not st.control_variate:  # the plain estimator: (1/N) Σ V w y, every correction below zero
        open_error = np.zeros_like(open_error)
    open_cum = np.concatenate([np.zeros((1, open_error.shape[1])), np.cumsum(open_error, axis=0)])
    return DirectionSet(dirs32=np.ascontiguousarray(dirs, dtype=np.float32), weight=w, Y=Y, WY=WY,
                        WYx=WYx, batch_slices=slices, batch_size=B, energy=energy,
                        open_error=open_error, open_cum=open_cum, open_t=open_t)


#: Direction sets kept by :func:`shared_direction_set`, at most this many bytes in all.  A set is a fixed
#: function of the settings and costs a few milliseconds to draw, project and grid, as much as tracing a
#: small mesh: a caller that bakes many small meshes with one setting (adaptive refinement, two bakes a
#: pass) draws it once.
DIRECTION_CACHE_BYTES = 64 * 2 ** 20
_cache: OrderedDict = OrderedDict()
_cache_lock = threading.Lock()


def _arrays(ds) -> list:
    return [a for a in vars(ds).values() if isinstance(a, np.ndarray)]


def shared_direction_set(st: Settings):
    """:func:`direction_set` of ``st``, shared: the same settings (every field but ``workers``, which only
    schedules the chunks) give the same object, its arrays read-only, from a cache of the most recent sets
    (:data:`DIRECTION_CACHE_BYTES`).  Settings that do not hash are drawn afresh."""
    key = tuple((f.name, getattr(st, f.name)) for f in dataclasses.fields(st) if f.name != "workers")
    try:
        hash(key)
    except TypeError:
        return direction_set(st)
    with _cache_lock:
        ds = _cache.get(key)
        if ds is not None:
            _cache.move_to_end(key)
            return ds
    ds = direction_set(st)
    for a in _arrays(ds):
        a.flags.writeable = False  # shared by every bake with these settings
    with _cache_lock:
        _cache[key] = ds
        total = sum(a.nbytes for d in _cache.values() for a in _arrays(d))
        while len(_cache) > 1 and total > DIRECTION_CACHE_BYTES:
            total -= sum(a.nbytes for a in _arrays(_cache.popitem(last=False)[1]))
    return ds


def clear_direction_sets() -> None:
    """Empty :func:`shared_direction_set`'s cache (the memory back; the next bake draws its set afresh)."""
    with _cache_lock:
        _cache.clear()


def exact_grid(WY: np.ndarray, batch_size: int) -> np.ndarray:
    """``WY`` rounded to the nearest multiples of one power of two, 2^e, so coarse that any sum of at most
    ``batch_size`` of its rows (a batch's projection, :func:`prtbake.bake.trace.project`) is exact in float64.

    With |WY| ≤ A and 2^e ≥ A · batch_size · 2^-52, every partial sum of a
    batch is an integer multiple of 2^e below 2^53 · 2^e in magnitude, so
    no addition rounds: the projection's bits cannot depend on the order in
    which BLAS sums it, which differs with the matrix's shape (a vertex
    projected in a chunk of 512 or in the calibration's chunk of 26) and
    with the CPU's kernel (AVX2 or AVX-512).  The grid's step is at most
    A · batch_size · 2^-51 — 2^-43 A at 256 rays a batch, far finer than a
    float32 copy's 2^-24.
    """
    A = float(np.abs(WY).max()) if WY.size else 0.0
    if A == 0.0:
        return np.zeros_like(WY, dtype=np.float64)
    e = math.ceil(math.log2(A * max(batch_size, 1))) - 52
    return np.ldexp(np.rint(np.ldexp(WY, -e)), e)


def open_errors(WYx: np.ndarray, slices: list, batch_size: int, n_bands: int, energy: bool):
    """((n_batches, columns) each batch's estimate for a fully open vertex minus the exact open transfer,
    (columns,) that exact transfer).

    A vertex that sees the whole hemisphere has the transfer of the clamped
    cosine, (1/π) A_l y_l^0 in its local frame (B.37; the energy column:
    ∫ cos²θ/π² dω = OPEN_NORM²).  Every vertex shares the direction set, so
    the set's quadrature error on it is one fixed vector per batch, the same
    for every open vertex of the mesh — and not small: 64 scrambled Sobol
    directions miss it by 2.4–5.0 % of OPEN_NORM over seeds 1–4 (measured
    on far-apart open triangles), 32 by 4.2–8.4 %.  :func:`estimate`
    subtracts it as a control variate, scaled by the vertex's escaped
    fraction; :func:`trace_chunk` does the same per batch for the batches'
    spread, the adaptive pilot's noise estimate.
    """
    c = n_bands * n_bands
    open_t = np.zeros(WYx.shape[1])
    open_t[:c] = sh.rotate_zonal(sh.clamped_cosine_zonal(n_bands) / np.pi, np.array([0.0, 0.0, 1.0]))
    if energy:
        open_t[c] = OPEN_NORM ** 2
    # (a batch with no direction above the horizon estimates 0: its error is −open_t)
    return np.stack([WYx[sl].sum(axis=0) / batch_size - open_t for sl in slices]), open_t


def estimate(plan: Plan, state: ChunkState) -> np.ndarray:
    """(K, columns) local-frame transfer of a traced chunk: the mean of its rays with the control variate.

    With g_k = w_k y(ω_k) the N = m·B samples of the vertex's m batches, n of
    them traced (above the horizon) and E of those escaped, the plain
    estimate is raw = (1/N) Σ V_k g_k, and the open vertex's
    T_o = E[g] is known (:func:`open_errors`).  Subtracted:

        C = (1/N) Σ_k β₋ₖ (g_k − T_o),   β₋ₖ = (E − V_k)/(n − 1),

    the escaped fraction of the *other* traced rays (β₋ₖ = E/n for a sample
    below the horizon), for the samplers of independent directions
    (:data:`IID_SAMPLERS`): leaving sample k out makes β₋ₖ independent of
    g_k, so E[C] = 0 and raw − C is unbiased, where β = E/n for every k has
    the ratio estimator's bias Cov(V, g)/N (measured: 5–7 standard errors at
    8 uniform samples over 400 seeds; 1 with the leave-one-out form).  For
    stratified and scrambled-net samples the points are not independent and
    the leave-one-out term itself is an O(1/N) bias (measured for Sobol on a
    half-open well: 0.4–0.6 of the RMS error at 256–1024 samples), while
    β = E/n for every k is biased only by Cov(β, Δ_m), a product of two
    quadrature errors (measured over 200 seeds on wells open to 45° and 72°:
    |mean − closed form| 0.03–0.11 of the RMS error at 8–1024 samples, the
    noise of a 200-seed mean, as without the control variate), so those
    take C = (E/n) Δ_m, Δ_m = open_cum[m]/m.
    Pooled over all the vertex's batches, not per batch (which keeps each
    small batch's covariance, a floor that does not fall with m).  Both are
    exact for a fully open (E = n) and a fully blocked (E = 0) vertex.  The
    leave-one-out form from the chunk's sums (Σ_{traced} g_k = N (Δ_m + T_o)):

        N C = [E (N (Δ_m + T_o) − n T_o) − N raw + E T_o] / (n − 1) − (N − n) (E/n) T_o.
    """
    ds = plan.ds
    nb = state.nb
    m = np.maximum(nb, 1).astype(np.float64)
    raw = (state.sums + state.cv) / m[:, None]
    if not plan.st.control_variate:
        return raw
    N = nb.astype(np.float64) * ds.batch_size
    n = state.traced.astype(np.float64)
    E = state.escaped.astype(np.float64)
    To = ds.open_t[None, :]
    delta = ds.open_cum[nb] / m[:, None]
    if plan.st.sampler not in IID_SAMPLERS:
        # stratified and scrambled-net samples: β = E/n for all (see above)
        return raw - np.where(n > 0, E / np.maximum(n, 1.0), 0.0)[:, None] * delta
    ok = n >= 2  # one traced ray leaves no other ray to take β from: the plain estimate
    n1 = np.where(ok, n - 1.0, 1.0)[:, None]
    NC = ((E[:, None] * (N[:, None] * (delta + To) - n[:, None] * To) - N[:, None] * raw + E[:, None] * To) / n1
          - ((N - n) * np.where(n > 0, E / np.maximum(n, 1.0), 0.0))[:, None] * To)
    C = NC / np.maximum(N, 1.0)[:, None]
    return np.where(ok[:, None], raw - C, raw)


