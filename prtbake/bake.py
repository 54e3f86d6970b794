"""The baker: per-vertex SH transfer vectors by Monte-Carlo visibility (Sloan, Kautz & Snyder 2002).

For a vertex p with normal n and albedo ρ the transfer in the SH frame is

    T_i(p) = (ρ/π) ∫ V(p, ω) max(0, n·ω) y_i(ω) dω        (shadowed; V = 1: unshadowed)

plus, for ``mode="interreflected"``, Sloan et al.'s bounces

    T⁽ᵇ⁾_i(p) = (ρ/π) ∫ [ray hits the front of a face at q] T⁽ᵇ⁻¹⁾_i(q) max(0, n·ω) dω,

with T⁽ᵇ⁻¹⁾(q) interpolated barycentrically from the hit triangle's
vertices; T = T⁽⁰⁾ + … + T⁽ᴷ⁾ for K = ``bounces``.  Exit radiance under a
distant light L is then T · L (B.19).  A coloured albedo gives one transfer
per channel, shape (v, 3, c); a grey one (R = G = B) (v, c).

How it is computed
------------------
* **One fixed direction set** of S samples in the local tangent frame
  (+z = normal), drawn once from the seed; ``eval_sh`` of those local
  directions is computed once (S × c).  For a vertex the local-frame
  transfer is one BLAS product, (V·cos/pdf/π)(S) @ Y_local(S, c).
* **Control variate** (default; ``control_variate=False`` for the plain
  estimate): the set's error on a fully open vertex is known (the clamped
  cosine lobe is closed form), the same vector for every open vertex, and
  is subtracted scaled by the vertex's escaped fraction — exact for open and
  fully blocked vertices; for the rest unbiased with independent samples,
  and for nets and strata biased below the noise of a 200-seed mean
  (:func:`_estimate`).
* **Decorrelation**: each vertex turns the set by its own random angle α
  about its normal, so neighbouring vertices do not share noise; the
  local→SH-frame turn P·F·Rz(α) (F = tangent frame, P = up-axis map of
  docs/conventions.md) is applied to the coefficients with the batched
  :func:`prtbake.rotation.rotate`.
* **Determinism**: vertices are processed in fixed chunks of
  :data:`CHUNK_VERTICES` in spatial (Morton) order; chunk k draws its angles
  from ``SeedSequence(seed, spawn_key=(1, k))`` and the direction set from
  ``spawn_key=(0,)``.  No randomness depends on which worker runs a chunk,
  so any number of workers gives bit-identical output.
* **Workers**: threads sharing one :class:`~prtbake.raycast.RayScene`
  (embreex releases the GIL; measured near-linear scaling), each taking
  whole chunks.  Memory is O(chunk × S) for rays plus O(v × c) for the
  result — never v × S × c.
* **Dask** (``scheduler=``, :mod:`prtbake.distributed`): the same chunk
  functions run as tasks on a cluster's worker processes, each building its
  scene once from plan inputs scattered to it once; only the chunks' rows
  come back, so the output is bit-identical to the threaded bake.
* **Checkpoints** (``checkpoint=``, ``resume=``, either route): each
  finished chunk is written atomically to a folder keyed by the mesh and
  every setting, so an interrupted bake continues where it stopped.
* **Bounces** re-trace each chunk's rays (same seed, same directions) with
  closest-hit queries instead of storing v × S hits.
* **Identical vertices** (same position, normal and albedo: UV seams) are
  baked once and copied, so a seam never shows noise that differs on its
  two sides.  Orphan vertices (no face) get zero transfer.
* ``mode="unshadowed"`` is the closed form (ρ/π) A_l y_l^m(n) (B.37 with the
  clamped-cosine zonal coefficients): no rays, no noise.

Adaptive sampling (``samples="auto"``) meets ``tol`` (a fraction of
:data:`OPEN_NORM`, the L2 norm of a fully open white vertex's transfer) as
the RMS over vertices of the transfer error, in two passes.  A pilot of
:data:`AUTO_MIN_SAMPLES` (batches of :data:`AUTO_BATCH` directions,
consecutive blocks of one scrambled Sobol sequence for the default sampler)
estimates each vertex's error: the spread s of its batch means times
m^-AUTO_QMC_RATE after m batches (the union of a sequence's blocks beats m
independent batches, whose error would be s/√m; the other samplers use 1/2),
or, for a vertex whose rays all escaped (or all hit), the error of one ray
flipping, n/(√(4π) N).  The squared estimates are averaged over each
vertex's 1-ring, and a deterministic global pass (:func:`_auto_allocate`)
gives each vertex a power-of-two multiple of the pilot, up to
:data:`AUTO_MAX_SAMPLES` (:data:`AUTO_UNIFORM_CAP` for the all-open/blocked
ones), with the fewest rays for which the RMS of the extrapolated estimates
(N^-AUTO_ALLOC_RATE; 1/N for the all-open/blocked ones) is at most ``tol``.
Pass 2 resumes each chunk up to its counts.

``n_bands="auto"`` bakes :data:`AUTO_MAX_BANDS` bands and keeps the fewest n
whose truncation error is at most ``tol``.  Without a light the error is the
RMS over vertices of the dropped bands' norm, √(Σ_{l ≥ n} ‖T_l‖²) (the
worst-case exit-radiance error for a light of unit L2 norm) over OPEN_NORM.
With ``light`` (the SH coefficients the result will be relit with) it is the
relit radiance error for that light, relative: ‖Σ_{l ≥ n} T_l·L_l‖ / ‖T·L‖
over vertices and channels (the same averaged over all rotations of the
light, Σ ‖T_l‖²‖L_l‖²/(2l+1), is recorded too).  The shadowed mode at a
fixed count decides on its own data (:func:`_bands_probe`): 512 random
vertices traced again at 4096 samples in two independent halves (whose
difference is the noise, taken out band by band), with each vertex's total
energy ‖f‖² = ∫ (V cos⁺/π)² dω from the same rays, so that the error
without a light, √(‖f‖² − Σ_{l<n} ‖T_l‖²), counts every band beyond the cap
as measured; unshadowed knows ‖f‖² in closed form.  Otherwise (and for the
relit error with a light) the bands beyond the cap are estimated by a
power-law fit of the band energies.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import math
import os
import re
import sys
import threading
import time
import zipfile
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from . import __version__, sh
from .errors import PrtbakeError
from .frames import UP_AXES, sh_frame_matrix
from .io import atomic_output, write_bytes_atomic
from .mesh import Mesh, load_mesh
from .raycast import EPS_REL, RayScene
from .sampling import SAMPLERS, sample_directions
from .transfer import FORMAT, FORMAT_VERSION, SH_CONVENTION, TransferFile, mesh_hash

__all__ = [
    "MODES",
    "SAMPLERS",
    "DEFAULT_SAMPLER",
    "DEFAULT_SAMPLES",
    "DEFAULT_BANDS",
    "DEFAULT_BOUNCES",
    "DEFAULT_TOL",
    "MAX_BANDS",
    "MAX_SAMPLES",
    "CHUNK_VERTICES",
    "OPEN_NORM",
    "sh_frame_matrix",
    "tangent_frames",
    "origin_pull",
    "ray_origin_dirs",
    "bake",
    "checkpoint_folder",
    "remove_checkpoint",
]

MODES = ("unshadowed", "shadowed", "interreflected")
#: chosen by measurement (see docs/baking.md): Owen-scrambled Sobol has the
#: lowest transfer error per ray on the shadowed oracle and real meshes
DEFAULT_SAMPLER = "sobol"
DEFAULT_SAMPLES = 256
DEFAULT_BANDS = 4
#: indirect bounces for ``mode="interreflected"`` when none are given
DEFAULT_BOUNCES = 2
#: ``tol`` default for ``samples="auto"`` / ``n_bands="auto"`` (fraction of OPEN_NORM)
DEFAULT_TOL = 0.05
#: the largest n_bands accepted: (n²)² per-vertex rotation work grows as n⁴
MAX_BANDS = 16
#: the largest sample count accepted (per vertex, per pass)
MAX_SAMPLES = 1 << 16
#: samplers whose directions are independent draws: their control variate leaves each ray out (_estimate)
IID_SAMPLERS = ("uniform", "cosine")
#: fixed chunk of vertices (never derived from the worker count: determinism)
CHUNK_VERTICES = 512
#: adaptive sampling: batch size, and the range of samples per vertex
AUTO_BATCH = 16
AUTO_MIN_SAMPLES = 32
AUTO_MAX_SAMPLES = 4096
#: adaptive sampling: the error of the first m batches of one scrambled Sobol
#: sequence falls as m^-AUTO_QMC_RATE times the spread of single-batch means
#: (Owen-scrambled nets of a function with discontinuities: variance
#: O(N^-3/2), error N^-3/4), not as m^-1/2 as for independent batches
AUTO_QMC_RATE = 0.75
#: adaptive sampling: beyond the pilot, the uncalibrated model extrapolates the error of the default
#: sampler's power-of-two nets as N^-AUTO_ALLOC_RATE (the calibration then fits each mesh's own; measured
#: before the control variate, with a 64-ray pilot: the slope of the
#: fixed-count transfer error from 64 to 4096 samples on the five study meshes:
#: 0.80–0.83; with AUTO_SAFETY 1 `study auto` passed 5, 9, 6, 5 of 15 at 0.75, 0.8, 0.85, 0.9,
#: but at 0.8 rock missed tol 0.02 by 4.5 %)
AUTO_ALLOC_RATE = 0.8
#: adaptive sampling: the RMS of the vertices' estimated errors is brought to
#: AUTO_SAFETY × tol (margin for the noise of the estimate: at 1.0 and 0.97 rock
#: missed tol 0.02 by 4.5 % and 0.5 %; 0.95 meets all 15 `study auto` checks; docs/baking.md)
AUTO_SAFETY = 0.95
#: adaptive sampling: a vertex whose N rays so far all escaped (or all hit)
#: is given the error of one ray flipping, ‖y(ω)‖ / N = n / (√(4π) N) (addition
#: theorem; a cosine-weighted ray carries weight 1), and takes at most this
#: many samples, whatever tol (before the control variate, at 64 such rays the knot's "open" vertices
#: had error 0.031 × OPEN_NORM, mostly the direction set's own error on the open lobe, and the one-ray
#: figure says 0.038 at 4 bands; with it the calibration measures 0.28–0.34 of the figure on the knot)
AUTO_UNIFORM_CAP = 256
#: adaptive sampling calibrates its error model on this many vertices (a seeded draw of those whose
#: pilot rays both hit and escaped), each traced further with its own rays: the RMS error of their first
#: 32, 64, … samples against a deeper reference gives this mesh's scale and rate (:func:`_auto_calibrate`)
AUTO_CALIBRATION_VERTICES = 256
#: ... the batch counts (of AUTO_BATCH) at which the calibration measures the error
AUTO_CALIBRATION_BATCHES = (2, 4, 8, 16, 32, 64)
#: ... against a reference of this many times the largest count measured (nested prefixes refine each
#: other: ‖T_m − T_ref‖² ≈ e_m² − e_ref², 2–3 % low at 1/8, undone with the fitted rate; 1/4: 6–9 %)
AUTO_CALIBRATION_REF_FACTOR = 8
#: ... and this many of the all-open/blocked vertices, whose one-ray model (the error of a ray
#: flipping) is a bound, not a measure: the control variate makes a truly open vertex exact, so what
#: is left is the occluders the pilot missed, and how many vertices have them is a property of the mesh
AUTO_CALIBRATION_UNIFORM = 64
#: ``n_bands="auto"`` bakes this many bands and truncates
AUTO_MAX_BANDS = 12
#: ``n_bands="auto"`` keeps the fewest bands whose estimated error is at most this × tol
AUTO_BANDS_MARGIN = 1.0
#: ``n_bands="auto"`` (shadowed, fixed count) decides on this many vertices, drawn at random ...
AUTO_BANDS_PROBE_VERTICES = 512
#: ... each baked again with this many samples in two independent halves, plus their total energy
#: (:func:`_bands_probe`): at the bake's own 256 samples the noise energy of bands 6–11 exceeds what
#: tol = 0.05 allows, and its estimate from two halves is itself uncertain by ~30 % (every vertex
#: shares one direction set, so the vertices do not average it out)
AUTO_BANDS_PROBE_SAMPLES = 4096
#: L2 norm of the full (all bands) transfer of an open vertex with ρ = 1:
#: ‖(1/π) max(0, cos θ)‖₂ = √(∫ cos²θ dω) / π = √(2π/3) / π = √(2/(3π)).
OPEN_NORM = math.sqrt(2.0 / (3.0 * math.pi))

def tangent_frames(normals) -> np.ndarray:
    """(v, 3, 3) orthonormal frames [t, b, n] as columns (local → world), det +1.

    Branchless construction of Duff et al., "Building an Orthonormal Basis,
    Revisited", JCGT 6(1), 2017.
    """
    n = np.asarray(normals, dtype=np.float64)
    sign = np.where(n[:, 2] >= 0, 1.0, -1.0)
    a = -1.0 / (sign + n[:, 2])
    b = n[:, 0] * n[:, 1] * a
    t = np.stack([1.0 + sign * n[:, 0] ** 2 * a, sign * b, -sign * n[:, 0]], axis=1)
    bb = np.stack([b, sign + n[:, 1] ** 2 * a, -n[:, 1]], axis=1)
    return np.stack([t, bb, n], axis=2)


def _rz(alpha: np.ndarray) -> np.ndarray:
    c, s = np.cos(alpha), np.sin(alpha)
    out = np.zeros((len(alpha), 3, 3))
    out[:, 0, 0] = c
    out[:, 0, 1] = -s
    out[:, 1, 0] = s
    out[:, 1, 1] = c
    out[:, 2, 2] = 1.0
    return out


def _morton_order(p: np.ndarray) -> np.ndarray:
    """Indices sorting points along a 3-D Morton (Z-order) curve, 10 bits per axis."""
    if len(p) == 0:
        return np.zeros(0, np.int64)
    lo = p.min(axis=0)
    ext = float(np.ptp(p, axis=0).max()) or 1.0
    q = np.clip(((p - lo) / ext * 1023.0).astype(np.int64), 0, 1023).astype(np.uint64)
    code = np.zeros(len(p), dtype=np.uint64)
    for bit in range(10):
        for ax in range(3):
            code |= ((q[:, ax] >> np.uint64(bit)) & np.uint64(1)) << np.uint64(3 * bit + ax)
    return np.argsort(code, kind="stable")


# ----------------------------------------------------------------------------
# argument checks
# ----------------------------------------------------------------------------
def _int_arg(value, name, lo, hi=None):
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"{name} must be an integer, got {value!r}")
    if value < lo or (hi is not None and value > hi):
        rng = f"between {lo} and {hi}" if hi is not None else f">= {lo}"
        raise ValueError(f"{name} must be {rng}, got {value}")
    return int(value)


@dataclass
class _Settings:
    n_bands: int  # bands baked (AUTO_MAX_BANDS when auto)
    bands_auto: bool
    mode: str
    bounces: int
    samples: int  # per vertex (max when auto)
    samples_auto: bool
    sampler: str
    seed: int
    tol: float
    workers: int
    up: str
    bands_probe: bool = False  # the settings of _bands_probe's own bake (never a user's)
    control_variate: bool = True  # subtract the direction set's known error on an open vertex (_open_errors)


def _settings(n_bands, mode, bounces, samples, sampler, seed, tol, workers, up,
              control_variate: bool = True) -> _Settings:
    if mode not in MODES:
        raise ValueError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
    bands_auto = n_bands == "auto"
    nb = AUTO_MAX_BANDS if bands_auto else _int_arg(n_bands, "n_bands (--bands)", 1, MAX_BANDS)
    if bounces is None:
        bounces = DEFAULT_BOUNCES if mode == "interreflected" else 0
    bounces = _int_arg(bounces, "bounces (--bounces)", 0, 64)
    if bounces and mode != "interreflected":
        raise ValueError(f"bounces (--bounces) needs mode interreflected, got mode {mode} with bounces {bounces}")
    samples_auto = samples == "auto"
    if samples_auto:
        s = AUTO_MAX_SAMPLES
    else:
        s = _int_arg(samples, "samples (--samples)", 1, MAX_SAMPLES)
    if sampler not in SAMPLERS:
        raise ValueError(f"sampler (--sampler) must be one of {', '.join(SAMPLERS)}, got {sampler!r}")
    seed = _int_arg(seed, "seed (--seed)", 0, 2**63 - 1)
    if isinstance(tol, bool) or not isinstance(tol, (int, float, np.floating)) or not math.isfinite(tol) \
            or not tol > 0:
        raise ValueError(f"tol (--tol) must be a positive number, got {tol!r}")
    workers = (os.cpu_count() or 1) if workers is None else _int_arg(workers, "workers (--workers)", 1, 1024)
    if up not in UP_AXES:
        raise ValueError(f"up (--up) must be 'y' or 'z', got {up!r}")
    if not isinstance(control_variate, (bool, np.bool_)):
        raise ValueError(f"control_variate must be True or False, got {control_variate!r}")
    return _Settings(nb, bands_auto, mode, bounces, s, samples_auto, sampler, seed, float(tol), int(workers), up,
                     control_variate=bool(control_variate))


# ----------------------------------------------------------------------------
# the shared, read-only plan of a bake
# ----------------------------------------------------------------------------
@dataclass
class _DirectionSet:
    """The fixed local direction set, in batches."""

    dirs32: np.ndarray  # (N, 3) float32, local frame, only the directions traced
    weight: np.ndarray  # (N,) cos/(pdf·π) per sample (the MC estimate divides by the count)
    Y: np.ndarray  # (N, c) float64: eval_sh of the local directions
    WY: np.ndarray  # (N, c) weight[:, None] * Y
    #: (N, c) WY on a grid on which any batch's sum is exact in float64 (c + 1 columns when ``energy``):
    #: see :func:`_exact_grid`
    WYx: np.ndarray
    batch_slices: list  # per batch: slice into the arrays
    batch_size: int  # samples per batch (the divisor of its estimate)
    energy: bool = False  # WYx's last column estimates ∫ (V cos⁺/π)² dω (see _with_energy)
    #: (n_batches, columns of WYx) float64: each batch's own estimate of a fully open vertex minus the
    #: exact value (its quadrature error, known without a ray: see :func:`_open_errors`)
    open_error: np.ndarray | None = None
    open_cum: np.ndarray | None = None  # (n_batches + 1, columns): cumulative sums of open_error
    open_t: np.ndarray | None = None  # (columns,) the exact transfer of a fully open vertex (local frame)


def _replicate_halves(st: _Settings) -> bool:
    """n_bands="auto" at a fixed, even count ≥ 4: the direction set is two independent halves.

    (Not for the shadowed mode, which decides on :func:`_bands_probe`'s own bake.)
    """
    return (st.bands_auto and not st.samples_auto and st.samples >= 4 and st.samples % 2 == 0
            and (st.mode != "shadowed" or st.bands_probe))


def _uses_bands_probe(st: _Settings) -> bool:
    return st.bands_auto and not st.samples_auto and st.mode == "shadowed"


def _with_energy(st: _Settings) -> bool:
    """n_bands="auto" on the shadowed transfer at a fixed count: also estimate each vertex's total energy.

    The unit-albedo transfer function f(ω) = V(ω) max(0, cos θ)/π has
    ‖f‖² = ∫ V cos²θ / π² dω = Σ_l ‖T_l‖² over *all* bands, and the same rays
    estimate it: with the sampling weight w = cos/(pdf π), (1/N) Σ V w cos/π.
    One more column of the projection (nothing else is traced) gives the
    energy beyond the baked bands as ‖f‖² − Σ_{l < n_max} ‖T_l‖², measured
    rather than extrapolated (:func:`_band_errors`).
    """
    return st.bands_probe and _replicate_halves(st)


def _direction_set(st: _Settings) -> _DirectionSet:
    rng = np.random.default_rng(np.random.SeedSequence(st.seed, spawn_key=(0,)))
    if st.samples_auto:
        B, nb = AUTO_BATCH, AUTO_MAX_SAMPLES // AUTO_BATCH
        d, pdf = sample_directions(st.sampler, B, rng, batches=nb)
    elif _replicate_halves(st):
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
    energy = _with_energy(st)
    WYx = _exact_grid(np.concatenate([WY, (w * dirs[:, 2] / np.pi)[:, None]], axis=1) if energy else WY, B)
    open_error, open_t = _open_errors(WYx, slices, B, st.n_bands, energy)
    if not st.control_variate:  # the plain estimator: (1/N) Σ V w y, every correction below zero
        open_error = np.zeros_like(open_error)
    open_cum = np.concatenate([np.zeros((1, open_error.shape[1])), np.cumsum(open_error, axis=0)])
    return _DirectionSet(dirs32=np.ascontiguousarray(dirs, dtype=np.float32), weight=w, Y=Y, WY=WY,
                         WYx=WYx, batch_slices=slices, batch_size=B, energy=energy,
                         open_error=open_error, open_cum=open_cum, open_t=open_t)


def _exact_grid(WY: np.ndarray, batch_size: int) -> np.ndarray:
    """``WY`` rounded to the nearest multiples of one power of two, 2^e, so coarse that any sum of at most
    ``batch_size`` of its rows (a batch's projection, :func:`_project`) is exact in float64.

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


def _open_errors(WYx: np.ndarray, slices: list, batch_size: int, n_bands: int, energy: bool):
    """((n_batches, columns) each batch's estimate for a fully open vertex minus the exact open transfer,
    (columns,) that exact transfer).

    A vertex that sees the whole hemisphere has the transfer of the clamped
    cosine, (1/π) A_l y_l^0 in its local frame (B.37; the energy column:
    ∫ cos²θ/π² dω = OPEN_NORM²).  Every vertex shares the direction set, so
    the set's quadrature error on it is one fixed vector per batch, the same
    for every open vertex of the mesh — and not small: 64 scrambled Sobol
    directions miss it by 2.4–5.0 % of OPEN_NORM over seeds 1–4 (measured
    on far-apart open triangles), 32 by 4.2–8.4 %.  :func:`_estimate`
    subtracts it as a control variate, scaled by the vertex's escaped
    fraction; :func:`_trace_chunk` does the same per batch for the batches'
    spread, the adaptive pilot's noise estimate.
    """
    c = n_bands * n_bands
    open_t = np.zeros(WYx.shape[1])
    open_t[:c] = sh.rotate_zonal(sh.clamped_cosine_zonal(n_bands) / np.pi, np.array([0.0, 0.0, 1.0]))
    if energy:
        open_t[c] = OPEN_NORM ** 2
    # (a batch with no direction above the horizon estimates 0: its error is −open_t)
    return np.stack([WYx[sl].sum(axis=0) / batch_size - open_t for sl in slices]), open_t


def _estimate(plan: _Plan, state: _ChunkState) -> np.ndarray:
    """(K, columns) local-frame transfer of a traced chunk: the mean of its rays with the control variate.

    With g_k = w_k y(ω_k) the N = m·B samples of the vertex's m batches, n of
    them traced (above the horizon) and E of those escaped, the plain
    estimate is raw = (1/N) Σ V_k g_k, and the open vertex's
    T_o = E[g] is known (:func:`_open_errors`).  Subtracted:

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


@dataclass
class _Plan:
    st: _Settings
    scene: RayScene | None  # None in an index plan (chunking and directions only: the Dask client's)
    ds: _DirectionSet
    origins32: np.ndarray  # (u, 3) float32 internal-frame origins of the unique baked vertices
    frames: np.ndarray  # (u, 3, 3) tangent frames (local → world)
    P: np.ndarray  # (3, 3) world → SH frame
    order: np.ndarray  # (u,) unique vertices in Morton order; chunk k = order[k*C:(k+1)*C]
    n_chunks: int
    eps: float  # the scene's origin offset (world units)


def origin_pull(mesh: Mesh, rep: np.ndarray, inverse: np.ndarray) -> np.ndarray:
    """(u, 3) tangential pull of each baked vertex towards its own faces, in units of its edge length.

    (area-weighted centroid of the faces around the vertex − the vertex),
    projected on its tangent plane and divided by the mean length of those
    faces' edges; the faces of a vertex's identical twins (``inverse``) count
    as its own.  About 0.3–0.5 on a boundary or a split (unwelded) crease,
    ~0 inside a regular mesh.  The ray origin is p + ε (n + pull): a floor
    vertex on a split floor–wall crease lies exactly in the wall's plane, and
    p + ε n alone stays in it, leaving float32 rounding to pick the side of
    the wall (found and measured by the grazing study, docs/study-regimes.md:
    RMS transfer error 0.61 / 0.36 of OPEN_NORM → 0.009 / 0.012, no other
    case changed).
    """
    v, f = mesh.vertices, mesh.faces
    tri = v[f]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = 0.5 * np.linalg.norm(cross, axis=1)
    cen = tri.mean(axis=1)
    U = len(rep)
    acc = np.zeros((U, 3))
    wsum = np.zeros(U)
    elen = np.zeros(U)
    cnt = np.zeros(U)
    good = area > 0
    for k in range(3):
        u = inverse[f[:, k]]
        m = good & (u >= 0)
        uk = u[m]
        for a in range(3):
            acc[:, a] += np.bincount(uk, weights=(cen[m, a] * area[m]), minlength=U)
        wsum += np.bincount(uk, weights=area[m], minlength=U)
        elen += np.bincount(uk, weights=np.linalg.norm(tri[m, (k + 1) % 3] - tri[m, k], axis=1), minlength=U)
        cnt += np.bincount(uk, minlength=U)
    n = mesh.normals[rep]
    d = np.zeros((U, 3))
    ok = wsum > 0
    d[ok] = acc[ok] / wsum[ok, None] - v[rep][ok]
    d -= np.einsum("ij,ij->i", d, n)[:, None] * n
    h = np.where(cnt > 0, elen / np.maximum(cnt, 1.0), 1.0)
    return d / h[:, None]


def ray_origin_dirs(mesh: Mesh) -> np.ndarray:
    """(v, 3) the direction n + pull along which the baker offsets each vertex's ray origin.

    For renderers that must start rays where the baker does (the ground
    truth); orphan vertices get their normal.  See :func:`origin_pull`.
    """
    rep, inverse = _unique_vertices(mesh)
    out = np.array(mesh.normals, dtype=np.float64)
    live = inverse >= 0
    if len(rep):
        out[live] += origin_pull(mesh, rep, inverse)[inverse[live]]
    return out


def _make_plan(mesh: Mesh, st: _Settings, rep: np.ndarray, robust: bool = False,
               inverse: np.ndarray | None = None) -> _Plan:
    """The scene, direction set and chunking of a bake of the vertices ``rep``."""
    scene = RayScene(mesh.vertices, mesh.faces, robust=robust)
    normals_u = mesh.normals[rep]
    if inverse is None:
        inverse = np.full(mesh.n_vertices, -1, dtype=np.int64)
        inverse[rep] = np.arange(len(rep))
    # origin p + ε (n + pull): see origin_pull
    origins = scene.offset_origins(mesh.vertices[rep], normals_u + origin_pull(mesh, rep, inverse))
    return _Plan(st=st, scene=scene, ds=_direction_set(st), origins32=scene.to_internal(origins),
                 frames=tangent_frames(normals_u), P=sh_frame_matrix(st.up), order=_morton_order(mesh.vertices[rep]),
                 n_chunks=-(-len(rep) // CHUNK_VERTICES), eps=scene.eps)


def _scene_eps(mesh: Mesh) -> float:
    """The origin offset :class:`~prtbake.raycast.RayScene` would have, without building it.

    ``EPS_REL`` times the diagonal of the bounding box of the vertices that
    faces use, computed exactly as RayScene does (the same float).
    """
    v = np.asarray(mesh.vertices, dtype=np.float64)
    used = v[np.unique(mesh.faces)]
    return EPS_REL * float(np.linalg.norm(used.max(axis=0) - used.min(axis=0)))


def _index_plan(mesh: Mesh, st: _Settings, rep: np.ndarray) -> _Plan:
    """A plan without the scene, origins or frames: the chunking and the direction set only."""
    return _Plan(st=st, scene=None, ds=_direction_set(st), origins32=None, frames=None, P=sh_frame_matrix(st.up),
                 order=_morton_order(mesh.vertices[rep]), n_chunks=-(-len(rep) // CHUNK_VERTICES),
                 eps=_scene_eps(mesh))


@dataclass
class _Stats:
    rays: int = 0
    ray_seconds: float = 0.0
    busy_seconds: float = 0.0

    def add(self, other: _Stats) -> None:
        self.rays += other.rays
        self.ray_seconds += other.ray_seconds
        self.busy_seconds += other.busy_seconds


def _chunk_ids(plan: _Plan, k: int) -> np.ndarray:
    return plan.order[k * CHUNK_VERTICES:(k + 1) * CHUNK_VERTICES]


def _chunk_rotations(plan: _Plan, k: int, ids: np.ndarray):
    """Local → world matrices M = F Rz(α) of a chunk, and the SH-frame ones P M."""
    rng = np.random.default_rng(np.random.SeedSequence(plan.st.seed, spawn_key=(1, k)))
    alpha = rng.random(len(ids)) * (2.0 * np.pi)
    M = plan.frames[ids] @ _rz(alpha)
    return M, plan.P @ M


_local = threading.local()


def _buffer(name: str, shape) -> np.ndarray:
    """A per-thread float32 scratch array of ``shape`` (reused: no page faults per chunk)."""
    size = int(np.prod(shape))
    buf = getattr(_local, name, None)
    if buf is None or buf.size < size:
        buf = np.zeros(max(size, 1), dtype=np.float32)
        setattr(_local, name, buf)
    return buf[:size].reshape(shape)


def _trace_dirs(plan: _Plan, M32: np.ndarray, sl: slice):
    """(K·n, 3) float32 world directions of the direction-set slice ``sl`` for each vertex
    (a per-thread buffer, valid until the thread's next call)."""
    d = plan.ds.dirs32[sl]
    n = d.shape[0]
    out = _buffer("dirs", (M32.shape[0], n, 3))
    np.matmul(d[None], M32.transpose(0, 2, 1), out=out)
    return out.reshape(-1, 3), n


def _trace_origins(plan: _Plan, ids: np.ndarray, n: int) -> np.ndarray:
    """(K·n, 3) float32 origins, each vertex's repeated n times (a per-thread buffer)."""
    out = _buffer("origins", (len(ids), n, 3))
    # copy whole 12-byte rows (a void view): 4× faster than broadcasting 3 floats
    rows = np.ascontiguousarray(plan.origins32[ids]).view("V12")  # (K, 1)
    out.reshape(len(ids), n * 3).view("V12")[:] = rows
    return out.reshape(-1, 3)


def _project(vis: np.ndarray, WYx: np.ndarray) -> np.ndarray:
    """(K, c) float64 = vis (K, n) @ WYx (n, c), exactly (:func:`_exact_grid`), in row blocks.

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


def _to_sh(T_local: np.ndarray, R_sh: np.ndarray, n_bands: int) -> np.ndarray:
    from .rotation import rotate

    return rotate(T_local, R_sh, per_rotation=True, n_threads=1)


@dataclass
class _ChunkState:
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
    # the control variate (:func:`_open_errors`): rays traced and escaped per vertex, and Σ_b β_b δ_b of
    # the per-batch corrections folded into sums (undone by :func:`_estimate` for the pooled one)
    traced: np.ndarray | None = None
    escaped: np.ndarray | None = None
    cv: np.ndarray | None = None


def _new_state(plan: _Plan, k: int) -> _ChunkState:
    ids = _chunk_ids(plan, k)
    K, c = len(ids), plan.ds.WYx.shape[1]  # n_bands² (+ 1: the energy column)
    M, R_sh = _chunk_rotations(plan, k, ids)
    return _ChunkState(ids=ids, R_sh=R_sh, M32=M.astype(np.float32), sums=np.zeros((K, c)), sumsq=np.zeros((K, c)),
                       nb=np.zeros(K, dtype=np.int64), hit_any=np.zeros(K, dtype=bool), miss_any=np.zeros(K, dtype=bool))


def _trace_chunk(plan: _Plan, state: _ChunkState, until: np.ndarray, stats: _Stats) -> None:
    """Trace batches of a chunk until each vertex i has ``until[i]`` batches (resuming from ``state``)."""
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
        dirs, n = _trace_dirs(plan, state.M32[active], sl)
        if n:
            o = _trace_origins(plan, ids[active], n)
            t0 = time.perf_counter()
            occ = plan.scene.occluded_internal(o, dirs)
            stats.ray_seconds += time.perf_counter() - t0
            stats.rays += len(o)
            occ = occ.reshape(len(active), n)
            est = _project(~occ, ds.WYx[sl]) / ds.batch_size
            # the batch's own control variate (its spread then measures the corrected estimate's noise;
            # the transfer itself takes the pooled one: _estimate)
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


def _auto_pilot(plan: _Plan, k: int):
    """Pass 1 of ``samples="auto"``: AUTO_MIN_SAMPLES for every vertex of chunk k.

    Returns (ids, k, state, a (K,), r (K,), cap (K,) batches, stats): the estimated error of
    vertex i after m batches is a_i · m^-r_i (a fraction of OPEN_NORM), and it
    may take at most cap_i batches.
    """
    t_start = time.perf_counter()
    st, ds = plan.st, plan.ds
    state = _new_state(plan, k)
    stats = _Stats()
    m0 = AUTO_MIN_SAMPLES // AUTO_BATCH
    _trace_chunk(plan, state, np.full(len(state.ids), m0, dtype=np.int64), stats)
    rate = AUTO_QMC_RATE if st.sampler == "sobol" else 0.5
    se = _auto_error(state.sums, state.sumsq, state.nb, rate) / OPEN_NORM
    uniform = ~(state.hit_any & state.miss_any)  # all open or all blocked: the one-ray error, ∝ 1/N
    one_ray = st.n_bands / math.sqrt(4.0 * math.pi) / OPEN_NORM / ds.batch_size
    r_net = AUTO_ALLOC_RATE if st.sampler == "sobol" else 0.5
    a = np.where(uniform, one_ray, se * float(m0) ** r_net)
    r = np.where(uniform, 1.0, r_net)
    cap = np.where(uniform, max(m0, AUTO_UNIFORM_CAP // AUTO_BATCH), AUTO_MAX_SAMPLES // AUTO_BATCH)
    stats.busy_seconds = time.perf_counter() - t_start
    return state.ids, k, state, a, r, cap.astype(np.int64), stats


def _sub_plan(plan: _Plan, pick: np.ndarray, st: _Settings, ds: _DirectionSet) -> _Plan:
    """A plan over the baked vertices ``pick`` only (same scene), in that order, with ``st`` and ``ds``."""
    k = len(pick)
    return _Plan(st=st, scene=plan.scene, ds=ds, origins32=plan.origins32[pick], frames=plan.frames[pick], P=plan.P,
                 order=np.arange(k), n_chunks=-(-k // CHUNK_VERTICES), eps=plan.eps)


def _auto_calibrate(plan: _Plan, a: np.ndarray, noisy: np.ndarray, m_hi: int | None = None):
    """This mesh's error model for ``samples="auto"``, measured: a dict, or None (too few vertices).

    The pilot predicts vertex i's error after m batches as a_i m^-r (noisy
    vertices: r = AUTO_ALLOC_RATE, a spread-of-batches estimate at the
    pilot's m0; all-open/blocked ones: the one-ray bound, r = 1).  On
    :data:`AUTO_CALIBRATION_VERTICES` noisy vertices and
    :data:`AUTO_CALIBRATION_UNIFORM` all-open/blocked ones (seeded draws)
    the bake's own rays — same direction set, same turn about the normal,
    so their first m0 batches *are* their pilot — are traced to a reference
    of :data:`AUTO_CALIBRATION_REF_FACTOR` times the largest count measured
    (at most AUTO_MAX_SAMPLES), and the error of their first m batches
    against it is measured at m ∈ :data:`AUTO_CALIBRATION_BATCHES` up to
    ``m_hi`` batches (beyond, extrapolated per vertex at the fitted rate).
    ``m_hi`` comes from the uncalibrated allocation (the count it gives the
    90th percentile of the noisy vertices; at least 8 batches, so the fit
    has three points), so a loose tolerance does not pay for a 4096-sample
    reference it has no use for.  For each class the
    RMS is fitted (log-log least squares) as κ · RMS_i(a_i m0^-r) ·
    (m/m0)^-rate, and the allocation uses κ a_i m0^-r (m/m0)^-rate: the
    pilot's relative spread between vertices, this mesh's measured scale and
    rate.  The all-open/blocked class's κ is at least √(3/k) of its bound
    (k picked: were none of them wrong, the rule of three still allows 3/k
    of the class to hide an occluder the pilot missed).

    Returns {"noisy": (κ, rate, pick, err) or None, "uniform": (κ, rate) or
    None, "notes": {...}}: ``err`` (k, J), the measured errors of the picked
    noisy vertices at every candidate count m0·2^j, lets
    :func:`_auto_allocate` check its budget on measured errors (which also
    catches the vertices whose pilot happened to read low).  Deterministic;
    threads of this machine whatever the route.
    """
    st = plan.st
    m0 = AUTO_MIN_SAMPLES // AUTO_BATCH
    picks = []
    for key, mask, want, spawn in (("noisy", noisy, AUTO_CALIBRATION_VERTICES, 3),
                                   ("uniform", ~noisy, AUTO_CALIBRATION_UNIFORM, 4)):
        cand = np.flatnonzero(mask)
        k = min(want, len(cand))
        if k >= 16:
            rng = np.random.default_rng(np.random.SeedSequence(st.seed, spawn_key=(spawn,)))
            picks.append((key, np.sort(rng.choice(cand, size=k, replace=False))))
    if not picks:
        return None
    pick_all = np.concatenate([p for _, p in picks])
    k = len(pick_all)
    # the bake's own turn about the normal of each picked vertex (its chunk's draw)
    rank = np.zeros(len(plan.order), dtype=np.int64)
    rank[plan.order] = np.arange(len(plan.order))
    M = np.zeros((k, 3, 3))
    for kk in np.unique(rank[pick_all] // CHUNK_VERTICES):
        ids = _chunk_ids(plan, int(kk))
        Mk, _ = _chunk_rotations(plan, int(kk), ids)
        sel = np.flatnonzero(rank[pick_all] // CHUNK_VERTICES == kk)
        M[sel] = Mk[rank[pick_all][sel] - kk * CHUNK_VERTICES]
    sub = _sub_plan(plan, pick_all, st, plan.ds)
    ms = [m for m in AUTO_CALIBRATION_BATCHES if m_hi is None or m <= max(m_hi, AUTO_CALIBRATION_BATCHES[2])]
    m_ref = min(len(plan.ds.batch_slices), AUTO_CALIBRATION_REF_FACTOR * ms[-1])  # the reference's batches
    c = plan.ds.WYx.shape[1]

    def run(j):
        ids = _chunk_ids(sub, j)
        K = len(ids)
        state = _ChunkState(ids=ids, R_sh=plan.P @ M[ids], M32=M[ids].astype(np.float32), sums=np.zeros((K, c)),
                            sumsq=np.zeros((K, c)), nb=np.zeros(K, dtype=np.int64), hit_any=np.zeros(K, dtype=bool),
                            miss_any=np.zeros(K, dtype=bool))
        stats = _Stats()
        snaps = []
        for m in ms + [m_ref]:
            _trace_chunk(sub, state, np.full(K, m, dtype=np.int64), stats)
            snaps.append(_estimate(sub, state))
        # ‖T_m − T_ref‖: the nested prefixes of one sequence refine each other, so (measured on the knot
        # and the rock against an independent reference) ‖T_m − T_ref‖² ≈ e_m² − e_ref², which reads
        # 3 % low at 512 of 4096 and 9 % at 1024; undone below once the rate is known
        e = np.stack([np.linalg.norm(t - snaps[-1], axis=1) for t in snaps[:-1]], axis=1) / OPEN_NORM
        return ids, e, stats

    err_all = np.zeros((k, len(ms)))
    rays = 0
    for _, (ids, e, s) in _run_chunks(run, range(sub.n_chunks), st.workers):
        err_all[ids] = e
        rays += s.rays
    x = np.log(np.asarray(ms, dtype=np.float64) / m0)
    cand_m = m0 * 2 ** np.arange(int(np.log2(len(plan.ds.batch_slices) // m0)) + 1)
    at = {m: i for i, m in enumerate(ms)}
    out = {"noisy": None, "uniform": None}
    notes = {"vertices": int(k), "rays": int(rays), "reference_samples": int(m_ref * AUTO_BATCH)}
    start = 0
    for key, pick in picks:
        err = err_all[start:start + len(pick)]
        start += len(pick)
        r0 = (AUTO_ALLOC_RATE if st.sampler == "sobol" else 0.5) if key == "noisy" else 1.0
        pred0 = math.sqrt(float(np.mean((a[pick] * float(m0) ** -r0) ** 2)))
        rms = np.sqrt(np.mean(err ** 2, axis=0))
        floor = 0.25 if key == "noisy" else math.sqrt(3.0 / len(pick))
        nested = r0
        if np.all(rms > 0):
            nested = float(np.clip(-np.polyfit(x, np.log(rms), 1)[0], 0.4, 1.5))
            # e_m² = ‖T_m − T_ref‖² + e_ref², e_ref = e_m (m_ref/m)^-rate
            err = err / np.sqrt(1.0 - (np.asarray(ms, dtype=np.float64) / m_ref) ** (2.0 * nested))[None, :]
            rms = np.sqrt(np.mean(err ** 2, axis=0))
            slope, icpt = np.polyfit(x, np.log(rms), 1)
            rate = float(np.clip(-slope, 0.4, 1.5))
            kappa = float(np.clip(math.exp(icpt) / max(pred0, 1e-300), floor, 4.0))
        else:  # some count read exactly right on every picked vertex (truly open or blocked ones)
            rate, kappa = r0, float(np.clip(float(rms.max()) / max(pred0, 1e-300), floor, 4.0))
        sfx = "" if key == "noisy" else "_uniform"
        notes.update({f"vertices_{key}": int(len(pick)), f"kappa{sfx}": kappa, f"rate{sfx}": rate,
                      f"nested_rate{sfx}": nested,
                      f"rms_error_at{sfx}": {str(m * AUTO_BATCH): float(v) for m, v in zip(ms, rms)},
                      f"pilot_predicted_at_min{sfx}": pred0})
        if key == "noisy":
            # measured errors at every candidate count m0·2^j (beyond the measured ones: the last, at the fitted rate)
            err_c = np.stack([err[:, at[m]] if m in at else err[:, -1] * (m / ms[-1]) ** -rate for m in cand_m],
                             axis=1)
            out["noisy"] = (kappa, rate, pick, err_c)
        else:
            out["uniform"] = (kappa, rate)
    out["notes"] = notes
    return out


def _smooth_pilot(a: np.ndarray, noisy: np.ndarray, faces_u: np.ndarray) -> np.ndarray:
    """(n,) pilot error constants with each ``noisy`` one's square averaged over itself and its
    ``noisy`` mesh neighbours (edges of ``faces_u`` (F, 3), unique-vertex ids).

    A 64-ray pilot is two batches: each vertex's spread has few degrees of
    freedom, and an allocation from it starves the vertices it happens to
    underestimate (their error then exceeds the estimate).  Neighbours see
    nearly the same hemisphere, so the 1-ring mean of a² is a far steadier
    estimate.  A deterministic global pass (bincount sums in a fixed order).

    >>> _smooth_pilot(np.array([1.0, 3.0, 2.0]), np.array([True, True, False]), np.array([[0, 1, 2]])).tolist()
    [2.23606797749979, 2.23606797749979, 2.0]
    """
    n = len(a)
    if n == 0 or len(faces_u) == 0:
        return a.copy()
    e = np.concatenate([faces_u[:, [0, 1]], faces_u[:, [1, 2]], faces_u[:, [2, 0]]])
    e = np.sort(e, axis=1)
    key = np.unique(e[:, 0].astype(np.int64) * n + e[:, 1])  # one int64 per edge: 1-D unique, same (a, b) order
    e = np.stack([key // n, key % n], axis=1)
    e = e[(e[:, 0] != e[:, 1]) & noisy[e[:, 0]] & noisy[e[:, 1]]]
    a2 = a * a
    tot = a2 + np.bincount(e[:, 0], weights=a2[e[:, 1]], minlength=n) + np.bincount(e[:, 1], weights=a2[e[:, 0]], minlength=n)
    cnt = 1.0 + np.bincount(e[:, 0], minlength=n) + np.bincount(e[:, 1], minlength=n)
    return np.where(noisy, np.sqrt(tot / cnt), a)


def _auto_allocate(a: np.ndarray, r: np.ndarray, m0: int, cap: np.ndarray, tol: float, check=None) -> np.ndarray:
    """(n,) batch counts m_i ∈ {m0, 2 m0, 4 m0, …, cap_i} with the fewest rays such that the RMS over
    vertices of the estimated errors a_i m_i^-r_i is at most ``tol``.

    Powers of two times the pilot: a scrambled Sobol prefix of 2^k points is a
    net, one of 2^k + j points is hardly better than 2^k (the fixed-count
    curve is measured at powers of two).  Minimising Σ m_i subject to
    Σ a_i² m_i^(-2 r_i) ≤ n tol² by a Lagrange multiplier: each vertex takes
    the candidate minimising m + λ a² m^(-2r), and λ is found by bisection in
    log space (a deterministic global pass).  Where even the caps miss
    ``tol``, every vertex gets its cap.

    ``check`` = (group (n,) bool, pick (k,), err (k, J)): measured errors of
    some vertices of ``group`` at every candidate (:func:`_auto_calibrate`).
    The budget is then judged on the model's sum scaled, over ``group``, by
    Σ measured² / Σ model² on the picked vertices at the counts this λ gives
    them.

    >>> _auto_allocate(np.array([1.0, 1.0]), np.array([0.5, 0.5]), 2, np.array([100, 100]), 0.25).tolist()
    [16, 16]
    """
    n = len(a)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    budget = n * tol * tol
    cap = np.maximum(cap, m0)
    j_max = int(np.floor(np.log2(cap.max() / m0))) + 1
    cand = m0 * (2 ** np.arange(j_max + 1, dtype=np.int64))  # (J,)
    m = np.minimum(cand[None, :], cap[:, None])  # (n, J) — the last candidates clipped to the cap
    e2 = (a * a)[:, None] * m.astype(np.float64) ** (-2.0 * r[:, None])  # (n, J)
    rows = np.arange(n)

    if check is not None:
        group, cpick, cerr = check  # the picked vertices stand for the group
        cJ = min(cerr.shape[1], e2.shape[1])

    def total(j):
        s = e2[rows, j]
        if check is None:
            return float(s.sum())
        jc = np.minimum(j[cpick], cJ - 1)
        ratio = float(np.sum(cerr[np.arange(len(cpick)), jc] ** 2) / max(np.sum(e2[cpick, j[cpick]]), 1e-300))
        return float(s[~group].sum() + ratio * s[group].sum())

    def pick(log_lam):
        j = np.argmin(m + np.exp(log_lam) * e2, axis=1)
        return j, total(j)

    if total(np.zeros(n, dtype=np.int64)) <= budget:
        return m[:, 0].copy()
    if total(np.full(n, e2.shape[1] - 1)) > budget:
        return m[:, -1].copy()
    lo, hi = -100.0, 200.0
    while hi - lo > 1e-9:  # 39 halvings: log λ to 1e-9 (each one is an argmin over (n, J))
        mid = 0.5 * (lo + hi)
        if pick(mid)[1] <= budget:
            hi = mid
        else:
            lo = mid
    return m[rows, pick(hi)[0]]


def _finish_chunk(plan: _Plan, state: _ChunkState):
    """(T (K, c) SH frame, noise) of a traced chunk.

    With the energy column (:func:`_with_energy`) the noise is (K, c + 1):
    the noise vector and, last, each vertex's estimated ‖f‖².
    """
    st, ds = plan.st, plan.ds
    n_batches = len(ds.batch_slices)
    rate = AUTO_QMC_RATE if st.sampler == "sobol" else 0.5
    sums, sumsq, nb = state.sums, state.sumsq, state.nb
    c = st.n_bands ** 2
    T_local = _estimate(plan, state)
    T = _to_sh(T_local[:, :c], state.R_sh, st.n_bands)
    noise = None
    if st.bands_auto and not st.samples_auto and n_batches == 2:
        # two independent halves a, b: the noise of their mean is (a − b) / 2 (in the SH frame, all coefficients)
        half_diff = (2.0 * state.first_half[:, :c] - sums[:, :c]) / nb[:, None]  # ((a) − (a + b)/2) = (a − b) / 2
        noise = _to_sh(half_diff, state.R_sh, st.n_bands)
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


def _direct_chunk(plan: _Plan, k: int, state: _ChunkState | None = None, until: np.ndarray | None = None):
    """Unit-albedo shadowed transfer of chunk k: (ids, (K, c) SH frame, samples per vertex, stats, noise).

    A fixed-count bake traces every batch; ``samples="auto"`` resumes the
    pilot ``state`` up to ``until`` batches per vertex (:func:`_auto_allocate`).
    """
    t_start = time.perf_counter()
    if state is None:
        state = _new_state(plan, k)
    if until is None:
        until = np.full(len(state.ids), len(plan.ds.batch_slices), dtype=np.int64)
    stats = _Stats()
    _trace_chunk(plan, state, until, stats)
    T, noise = _finish_chunk(plan, state)
    stats.busy_seconds = time.perf_counter() - t_start
    return state.ids, T, state.nb * plan.ds.batch_size, stats, noise


def _auto_error(sums: np.ndarray, sumsq: np.ndarray, m: np.ndarray, rate: float) -> np.ndarray:
    """(K,) estimated L2 error of the mean of m batch estimates (sums/sumsq (K, c), m (K,) >= 2).

    The spread s of the single-batch means (unbiased variance, summed over
    the coefficients) times m^-AUTO_QMC_RATE: the batches are consecutive
    blocks of one scrambled Sobol sequence, so their union is a better point
    set than m independent batches (whose error would be s / √m: ``rate``
    1/2, the other samplers).
    """
    m = m.astype(np.float64)
    mean = sums / m[:, None]
    var = np.maximum(sumsq / m[:, None] - mean * mean, 0.0) * (m / (m - 1.0))[:, None]
    return np.sqrt(var.sum(axis=1)) * m ** -rate


def _bounce_chunk(plan: _Plan, k: int, nb_of: np.ndarray, prev: np.ndarray, faces: np.ndarray):
    """One bounce for chunk k: Σ_k w_k [front hit] T_prev(q_k) / count, (K, C·c) in the SH frame.

    ``prev`` is (v, C·c) float32 over all mesh vertices (albedo included);
    ``nb_of`` the batches each unique vertex used in the direct pass.
    """
    t_start = time.perf_counter()
    ds = plan.ds
    ids = _chunk_ids(plan, k)
    K = len(ids)
    M, _ = _chunk_rotations(plan, k, ids)
    M32 = M.astype(np.float32)
    stats = _Stats()
    cc = prev.shape[1]
    out = np.zeros((K, cc))
    nbk = nb_of[ids]
    for b in range(len(ds.batch_slices)):
        active = np.flatnonzero(nbk > b)
        if len(active) == 0:
            break
        sl = ds.batch_slices[b]
        dirs, n = _trace_dirs(plan, M32[active], sl)
        if not n:
            continue
        o = _trace_origins(plan, ids[active], n)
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
    return ids, out, stats


def _bands_probe(plan: _Plan):
    """The data ``n_bands="auto"`` decides on (shadowed, fixed count).

    :data:`AUTO_BANDS_PROBE_VERTICES` of the baked vertices (a seeded random
    draw) are traced again with :data:`AUTO_BANDS_PROBE_SAMPLES` directions in
    two independent halves, with the energy column (:func:`_with_energy`):
    the truncation error the decision needs is an RMS over vertices, which a
    few hundred of them estimate well, while its noise needs many rays per
    vertex.  The bake itself is untouched by it.

    Returns (pick (k,) indices into the baked vertices, T (k, c) unit albedo,
    noise (k, c), energy (k,), rays traced).
    """
    st = replace(plan.st, samples=AUTO_BANDS_PROBE_SAMPLES, bands_probe=True)
    u = len(plan.order)
    k = min(AUTO_BANDS_PROBE_VERTICES, u)
    rng = np.random.default_rng(np.random.SeedSequence(st.seed, spawn_key=(2,)))
    pick = plan.order[np.sort(rng.choice(u, size=k, replace=False))]  # in Morton order
    sub = _sub_plan(plan, pick, st, _direction_set(st))
    c = st.n_bands ** 2
    T, noise, energy = np.zeros((k, c)), np.zeros((k, c)), np.zeros(k)
    rays = 0
    for _, (ids, Tk, _, s, nz) in _run_chunks(lambda j: _direct_chunk(sub, j), range(sub.n_chunks), st.workers):
        T[ids], noise[ids], energy[ids] = Tk, nz[:, :c], nz[:, c]
        rays += s.rays
    return pick, T, noise, energy, rays


def _run_chunks(fn, ks, workers):
    """Run ``fn(k)`` for every chunk k of ``ks`` on ``workers`` threads, yielding (k, result) as they finish."""
    ks = list(ks)
    if workers <= 1 or len(ks) <= 1:
        for k in ks:
            yield k, fn(k)
        return
    with ThreadPoolExecutor(max_workers=min(workers, len(ks))) as pool:
        futures = {pool.submit(fn, k): k for k in ks}
        try:
            for f in as_completed(futures):
                yield futures[f], f.result()
        except BaseException:
            for f in futures:
                f.cancel()
            raise


# ----------------------------------------------------------------------------
# chunk work as a picklable task (threads here, or Dask workers: prtbake.distributed)
# ----------------------------------------------------------------------------
#: the kinds of chunk work: the ``samples="auto"`` pilot, the direct pass
#: (fixed count, or pass 2 of auto resuming a pilot state), one bounce
CHUNK_KINDS = ("pilot", "direct", "bounce")


class _PlanInputs:
    """Everything a process needs to build a bake's :class:`_Plan`: sent to each Dask worker once.

    The plan (Embree scene, direction set, chunking) is built on first use
    and cached on the object, so a worker holding the scattered inputs builds
    its scene once for all the chunks it runs; the cache never travels
    (``__getstate__``).
    """

    def __init__(self, mesh: Mesh, st: _Settings, rep: np.ndarray, inverse: np.ndarray, robust: bool):
        self.mesh, self.st, self.rep, self.inverse, self.robust = mesh, st, rep, inverse, bool(robust)
        self._cache = None
        self._lock = threading.Lock()

    def __getstate__(self):
        return {"mesh": self.mesh, "st": self.st, "rep": self.rep, "inverse": self.inverse, "robust": self.robust}

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._cache = None
        self._lock = threading.Lock()

    def for_workers(self) -> _PlanInputs:
        """The same inputs with only what a plan reads from the mesh (positions, faces, normals), to send.

        Albedo and the vertex map stay here (the albedo is folded in by this
        process); faces travel as int32 when they fit.
        """
        m = self.mesh
        faces = m.faces.astype(np.int32) if m.n_vertices < 2**31 else m.faces
        none = np.zeros(0, dtype=np.int64)
        slim = Mesh(vertices=m.vertices, faces=faces, normals=m.normals, albedo=np.zeros((0, 3)), vertex_node=none,
                    vertex_index=none, node_names=[], up=m.up, orphan=m.orphan, source=m.source)
        return _PlanInputs(slim, self.st, self.rep, self.inverse, self.robust)

    def index_plan(self) -> _Plan:
        """The chunking and direction set, with no scene (what a Dask client needs)."""
        return _index_plan(self.mesh, self.st, self.rep)

    def built(self):
        """(plan, faces (f, 3) int64 contiguous), built once per process."""
        with self._lock:
            if self._cache is None:
                plan = _make_plan(self.mesh, self.st, self.rep, self.robust, self.inverse)
                self._cache = (plan, np.ascontiguousarray(self.mesh.faces, dtype=np.int64))
            return self._cache


def _chunk_work(inputs: _PlanInputs, kind: str, k: int, per_chunk=None, shared=()):
    """One chunk's work: the result tuple of :func:`_auto_pilot`, :func:`_direct_chunk` or :func:`_bounce_chunk`.

    ``per_chunk``: (pilot state, batches per vertex) for pass 2 of
    ``samples="auto"``; ``shared``: (nb_of, prev) for a bounce.
    """
    plan, faces = inputs.built()
    if kind == "pilot":
        return _auto_pilot(plan, k)
    if kind == "direct":
        return _direct_chunk(plan, k) if per_chunk is None else _direct_chunk(plan, k, *per_chunk)
    if kind == "bounce":
        nb_of, prev = shared
        return _bounce_chunk(plan, k, nb_of, prev, faces)
    raise ValueError(f"kind must be one of {', '.join(CHUNK_KINDS)}, got {kind!r}")


def _worker_chunk(inputs: _PlanInputs, kind: str, k: int, per_chunk=None, *shared):
    """The task a Dask worker runs (see :mod:`prtbake.distributed`): :func:`_chunk_work`."""
    return _chunk_work(inputs, kind, k, per_chunk, shared)


class _ThreadRunner:
    """Chunks on this process's threads, sharing one scene (the default route)."""

    route = "threads"

    def __init__(self, inputs: _PlanInputs, workers: int):
        self.inputs, self.workers = inputs, workers

    @property
    def threads(self) -> int:
        return self.workers

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def map(self, name: str, kind: str, ks, per_chunk=None, shared=()):
        """Yield (k, result) for the chunks ``ks`` of the pass ``name``, as they finish."""
        fn = lambda k: _chunk_work(self.inputs, kind, k, None if per_chunk is None else per_chunk[k],  # noqa: E731
                                   shared)
        return _run_chunks(fn, ks, self.workers)


# ----------------------------------------------------------------------------
# checkpoints: finished chunks in a folder beside the output, for --resume
# ----------------------------------------------------------------------------
#: the checkpoint folder of an output file OUT is OUT + CHECKPOINT_SUFFIX
CHECKPOINT_SUFFIX = ".chunks"
_KEY_FILE = "key.json"
_CHECKPOINT_KIND = "prtbake bake checkpoint"


def checkpoint_folder(out) -> Path:
    """The checkpoint folder beside the output file ``out``: ``out`` + :data:`CHECKPOINT_SUFFIX`.

    >>> checkpoint_folder("bunny.npz").name
    'bunny.npz.chunks'
    """
    out = Path(out)
    return out.with_name(out.name + CHECKPOINT_SUFFIX)


def _checkpoint_fields(mesh: Mesh, st: _Settings, robust: bool) -> dict:
    """Everything a chunk's result depends on (not the worker count or the route)."""
    h = hashlib.sha256()
    for a in (mesh.normals.astype("<f8"), mesh.albedo.astype("<f8"), mesh.orphan.astype("u1")):
        h.update(np.ascontiguousarray(a).tobytes())
    used_tol = st.samples_auto or st.bands_auto
    return {"prtbake_version": __version__, "mesh_hash": mesh_hash(mesh.vertices, mesh.faces),
            "mesh_normals_albedo": h.hexdigest(), "n_bands": st.n_bands, "bands_auto": st.bands_auto,
            "mode": st.mode, "bounces": st.bounces, "samples": "auto" if st.samples_auto else st.samples,
            "sampler": st.sampler, "seed": st.seed, "tol": st.tol if used_tol else None, "up": st.up,
            "robust": bool(robust), "chunk_vertices": CHUNK_VERTICES, "control_variate": st.control_variate}


def _fields_key(fields_: dict) -> str:
    return hashlib.sha256(json.dumps(fields_, sort_keys=True).encode()).hexdigest()


def _encode_result(result: tuple) -> dict:
    """A chunk's result tuple as named arrays (an .npz, read back without pickle)."""
    out = {}
    for i, x in enumerate(result):
        if x is None:
            out[f"{i}.none"] = np.zeros(0)
        elif isinstance(x, np.ndarray):
            out[f"{i}.a"] = x
        elif isinstance(x, (int, np.integer)):
            out[f"{i}.int"] = np.array(int(x), dtype=np.int64)
        elif isinstance(x, _Stats):
            out[f"{i}.stats"] = np.array([x.rays, x.ray_seconds, x.busy_seconds], dtype=np.float64)
        elif isinstance(x, _ChunkState):
            for f in dataclasses.fields(x):
                if getattr(x, f.name) is not None:
                    out[f"{i}.state.{f.name}"] = getattr(x, f.name)
        else:  # pragma: no cover - every result element is one of the above
            raise TypeError(f"cannot checkpoint a {type(x).__name__}")
    return out


def _decode_result(z) -> tuple:
    items: dict = {}
    for name in z.files:
        i, tag = name.split(".", 1)
        i = int(i)
        if tag == "none":
            items[i] = None
        elif tag == "a":
            items[i] = z[name]
        elif tag == "int":
            items[i] = int(z[name])
        elif tag == "stats":
            s = z[name]
            items[i] = _Stats(rays=int(s[0]), ray_seconds=float(s[1]), busy_seconds=float(s[2]))
        elif tag.startswith("state."):
            items.setdefault(i, {})[tag[len("state."):]] = z[name]
        else:
            raise ValueError(f"unknown entry {name!r}")
    return tuple(_ChunkState(**items[i]) if isinstance(items[i], dict) else items[i] for i in range(len(items)))


class _Checkpoint:
    """A folder of finished chunks: ``key.json`` (what bake they belong to) and ``<pass>-<k>.npz``.

    Every file is written atomically (:func:`prtbake.io.atomic_output`), so
    an interrupted bake leaves only whole chunks; the folder is made with the
    first finished chunk (a bake that fails before any leaves nothing).  Opening an existing folder
    needs ``resume`` and a key equal to this bake's; otherwise a one-line
    :class:`PrtbakeError` names what differs.
    """

    def __init__(self, folder, fields_: dict, resume: bool):
        self.folder = Path(folder)
        self.fields = fields_
        key = _fields_key(fields_)
        f = self.folder
        if f.exists() and not f.is_dir():
            raise PrtbakeError(f"checkpoint {f} exists and is not a folder")
        if f.is_dir() and not resume:
            raise PrtbakeError(f"checkpoint folder {f} exists (from an interrupted bake?): continue it with "
                               f"--resume, or remove it")
        if f.is_dir():
            try:
                old = json.loads((f / _KEY_FILE).read_text())
            except (OSError, ValueError) as e:
                raise PrtbakeError(f"checkpoint folder {f} has no readable {_KEY_FILE} ({type(e).__name__}): "
                                   f"not a prtbake checkpoint; remove it") from None
            if not isinstance(old, dict) or old.get("kind") != _CHECKPOINT_KIND \
                    or not isinstance(old.get("fields"), dict):
                raise PrtbakeError(f"checkpoint folder {f}: {_KEY_FILE} is not a prtbake checkpoint key; remove it")
            if old.get("key") != key:
                o = old["fields"]
                diff = [f"{n} {o.get(n)!r} there, {v!r} here" for n, v in fields_.items() if o.get(n) != v]
                diff += [f"{n} {o[n]!r} there, absent here" for n in o if n not in fields_]
                raise PrtbakeError(f"--resume: checkpoint folder {f} is from a different bake ("
                                   f"{'; '.join(diff) or 'key differs'}): rerun with its settings or remove it")
        self._key_json = json.dumps({"kind": _CHECKPOINT_KIND, "key": key, "fields": fields_}, indent=1).encode()
        self._made = f.is_dir()  # a new folder is made with the first finished chunk

    def _path(self, name: str, k: int) -> Path:
        return self.folder / f"{name}-{k:06d}.npz"

    def load(self, name: str, k: int, ids: np.ndarray):
        """The stored result of chunk k of pass ``name``, or None (absent, unreadable, or not that chunk)."""
        p = self._path(name, k)
        if not p.is_file():
            return None
        try:
            with np.load(p, allow_pickle=False) as z:
                r = _decode_result(z)
        except (OSError, ValueError, KeyError, TypeError, EOFError, zipfile.BadZipFile):
            return None
        return r if np.array_equal(r[0], ids) else None

    def save(self, name: str, k: int, result: tuple) -> None:
        if not self._made:
            self.folder.mkdir(exist_ok=True)
            write_bytes_atomic(self.folder / _KEY_FILE, self._key_json)
            self._made = True
        with atomic_output(self._path(name, k)) as tmp:
            np.savez(tmp, **_encode_result(result))


#: a checkpoint's own files: the key, chunk files, and atomic_output's temporaries of either
_CHECKPOINT_FILE = re.compile(r"^\.?(key\.json|(pilot|direct|bounce\d+)-\d{6}\.npz)(\..+)?$")


def remove_checkpoint(folder) -> None:
    """Remove a checkpoint folder made by :func:`bake` (only its own files; a folder holding others stays).

    Call it once the result is saved: :func:`bake` leaves the folder in
    place so that a failed save loses nothing (the CLI removes it after
    saving).
    """
    f = Path(folder)
    if not f.is_dir():
        return
    for p in f.iterdir():
        if p.is_file() and _CHECKPOINT_FILE.match(p.name):
            p.unlink()
    with contextlib.suppress(OSError):
        f.rmdir()


# ----------------------------------------------------------------------------
# progress: a tqdm bar (vertices on threads, chunks on Dask) or a callback(done, total) in chunks
# ----------------------------------------------------------------------------
class _NoBar:
    def update(self, n):
        pass

    def close(self):
        pass

    def set_description(self, s):
        pass


def _progress_bar(enabled: bool, total: int, desc: str, unit: str = "vtx"):
    if not enabled:
        return _NoBar()
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, leave=False, dynamic_ncols=True)


class _Progress:
    """Counts finished chunks; feeds the bar and the ``progress`` callback."""

    def __init__(self, progress, total_chunks: int, total_vertices: int, by_chunk: bool):
        self.total, self.done = total_chunks, 0
        self.callback = progress if callable(progress) else None
        self.by_chunk = by_chunk
        enabled = bool(progress) and self.callback is None
        self.bar = _progress_bar(enabled, total_chunks if by_chunk else total_vertices, "bake",
                                 "chunk" if by_chunk else "vtx")

    def chunk_done(self, kind: str, n_vertices: int) -> None:
        self.done += 1
        if self.by_chunk:
            self.bar.update(1)
        elif kind != "pilot":
            self.bar.update(n_vertices)
        if self.callback is not None:
            self.callback(self.done, self.total)

    def close(self):
        self.bar.close()


def _run_pass(runner, store, prog, counts, name: str, kind: str, ks, ids_of, per_chunk=None, shared=()):
    """Yield (k, result) for every chunk of one pass: stored ones from the checkpoint, the rest from ``runner``.

    Each new result is checkpointed before it is counted, so an interrupt
    (even from the progress callback) never loses a chunk it reported.
    """
    todo = []
    for k in ks:
        r = store.load(name, k, ids_of(k)) if store is not None else None
        if r is None:
            todo.append(k)
            continue
        counts["resumed"] += 1
        prog.chunk_done(kind, len(r[0]))
        yield k, r
    with contextlib.closing(runner.map(name, kind, todo, per_chunk, shared)) as results:
        for k, r in results:
            if store is not None:
                store.save(name, k, r)
            counts["run"] += 1
            prog.chunk_done(kind, len(r[0]))
            yield k, r


# ----------------------------------------------------------------------------
# bake
# ----------------------------------------------------------------------------
def _unique_vertices(mesh: Mesh):
    """Representatives of identical (position, normal, albedo) vertices that are not orphans.

    Returns (rep (u,) mesh vertex ids, inverse (v,) unique id per vertex or −1 for orphans).
    """
    live = np.flatnonzero(~mesh.orphan)
    key = np.ascontiguousarray(np.concatenate([mesh.vertices[live], mesh.normals[live], mesh.albedo[live]],
                                              axis=1), dtype=np.float64)
    # bytewise rows (a 72-byte void view): twice as fast as unique(axis=0)
    _, first, inv = np.unique(key.view("V72").ravel(), return_index=True, return_inverse=True)
    # keep representatives in mesh order (first occurrence)
    order = np.argsort(first, kind="stable")
    rank = np.zeros_like(order)
    rank[order] = np.arange(len(order))
    rep = live[first[order]]
    inverse = np.full(mesh.n_vertices, -1, dtype=np.int64)
    inverse[live] = rank[inv.ravel()]
    return rep, inverse


def _band_energy(T: np.ndarray, n_max: int) -> np.ndarray:
    """(rows, n_max) ‖T_l‖² per row (vertex, or vertex × channel) and band l < n_max."""
    flat = T.reshape(-1, n_max * n_max)
    band = sh.band_of_each(n_max)
    energy = np.zeros((flat.shape[0], n_max))
    for l in range(n_max):
        energy[:, l] = np.sum(flat[:, band == l] ** 2, axis=1)
    return energy


def _signal_and_tail(w: np.ndarray, g: np.ndarray) -> tuple[np.ndarray, float, dict]:
    """Split measured band energies into signal and sampling noise; estimate the signal beyond the cap.

    Model, over the bands 2 … n_max − 1 that carry energy: w_l = a (l + 1)^-p + s g_l, a decaying
    signal plus white coefficient noise (``g_l``: the noise shape, (2l+1)
    coefficients times the band's light weight).  For each p of a grid the
    non-negative (a, s) are fitted by least squares relative to w_l; the best
    fit gives the tail a Σ_{l ≥ n_max} (l + 1)^-p (to l = 4 n_max, the rest
    by the integral) and the noise level s.

    Returns (the band energies as measured (n_max,), tail, fit notes).
    """
    from .nnls import nnls2

    n = len(w)
    l = np.arange(n, dtype=np.float64)
    # bands that carry energy (the clamped cosine's odd bands above 1 vanish on open vertices)
    fit = (l >= 2) & (w > 1e-12 * max(float(np.sum(w)), 1e-300))
    if n < 5 or fit.sum() < 3:
        return np.asarray(w, dtype=np.float64), 0.0, {"fit": "too few bands or empty bands: no tail estimate"}
    best = None
    for p in np.arange(1.5, 10.01, 0.25):
        A = np.stack([(l[fit] + 1.0) ** -p, g[fit]], axis=1) / w[fit, None]
        coef, res = nnls2(A, np.ones(fit.sum()))
        if best is None or res < best[0]:
            best = (res, float(p), coef)
    res, p, (a, s_) = best
    # the measured bands are kept as measured (noise and all: taking the fitted
    # noise out under-estimated the error by up to 40 %, rock under studio.exr);
    # only the tail beyond the cap comes from the fitted signal
    signal = np.asarray(w, dtype=np.float64).copy()
    ls = np.arange(n, 4 * n, dtype=np.float64)
    tail = a * (np.sum((ls + 1.0) ** -p) + (4.0 * n + 0.5) ** (1.0 - p) / (p - 1.0))
    return signal, float(tail), {"fit": "w_l = a (l+1)^-p + noise s g_l", "p": p, "a": float(a),
                                 "noise": float(s_), "rel_residual": float(math.sqrt(res ** 2 / fit.sum()))}


def _band_errors(T: np.ndarray, n_max: int, light=None, noise=None, energy=None):
    """Truncation errors (n_max,) when keeping n = 1 … n_max bands, tail beyond n_max estimated.

    Returns (errors, rotation-averaged errors or None, fit notes).

    Without a light: the RMS over rows of √(Σ_{l ≥ n} ‖T_l‖²) over
    OPEN_NORM (the worst-case exit-radiance error for a light of unit L2
    norm).  With a light L ((n_max², 3) SH frame): the relit radiance error,
    relative, averaged over all rotations of the light — a random rotation
    turns each band of L independently and uniformly, so
    E_R (Σ_l T_l · R_l L_l)² = Σ_l ‖T_l‖² ‖L_l‖² / (2l + 1) and the error of
    keeping n bands is √(Σ_rows Σ_{l ≥ n} ‖T_l‖² ‖L_l,ch‖² / (2l+1) /
    Σ_rows Σ_l …) (row = vertex and colour channel); and the error for the
    light as given, ‖Σ_{l ≥ n} T_l · L_l‖ / ‖Σ_l T_l · L_l‖ over vertices and
    channels, which the choice uses.  Both count the measured bands as
    baked (sampling noise included: conservative) plus the fitted tail beyond
    n_max (see :func:`_signal_and_tail`).

    ``energy`` (rows,): each row's ‖f‖² over all bands (:func:`_with_energy`).
    Without a light it replaces the fit: the error of keeping n bands is
    √(mean_rows(‖f‖² − Σ_{l < n} (‖T_l‖² − noise_l))) / OPEN_NORM — the
    bands as baked with their measured noise energy taken out (an unbiased
    estimate of each band's signal) and everything beyond them measured.
    """
    total = None if energy is None or light is not None else float(np.mean(energy))
    energy = _band_energy(T, n_max)  # (rows, n_max)
    vec = noise is not None and noise.shape == T.shape  # the noise vector itself (two independent halves)
    if total is not None:
        nz = _band_energy(noise, n_max) if vec else noise if noise is not None else np.zeros_like(energy)
        signal = (energy - nz).mean(axis=0)  # unbiased per band; not clipped per row
        beyond = total - np.cumsum(signal)  # beyond[n − 1] = ‖f‖² − Σ_{l < n}
        errs = np.sqrt(np.maximum(beyond, 0.0)) / OPEN_NORM
        return errs, None, {"fit": "none: the energy beyond the bands is measured (total energy − bands)",
                            "tail_estimate": float(max(beyond[-1], 0.0)) / OPEN_NORM ** 2}
    if noise is not None:  # measured sampling noise per row and band: signal ≈ energy − noise
        energy = np.maximum(energy - (_band_energy(noise, n_max) if vec else noise), 0.0)
    white = np.broadcast_to(2.0 * np.arange(n_max) + 1.0, energy.shape)  # noise shape per row
    if light is None:
        w, g = energy.mean(axis=0) / OPEN_NORM ** 2, white.mean(axis=0)
    else:
        C = light.shape[1]
        lw = _band_energy(light.T, n_max) / (2.0 * np.arange(n_max) + 1.0)  # (C, n_max)
        if T.ndim == 3:  # coloured: row v·3 + ch meets channel ch of the light
            ch = np.arange(energy.shape[0]) % C
            w, g = (energy * lw[ch]).mean(axis=0), (white * lw[ch]).mean(axis=0)
        else:  # grey: every channel of the light on each vertex
            w, g = (energy.mean(axis=0)[None, :] * lw).sum(axis=0), (white.mean(axis=0)[None, :] * lw).sum(axis=0)
    signal, tail, notes = _signal_and_tail(w, g)
    notes["tail_estimate"] = tail
    cum = np.cumsum(signal[::-1])[::-1]  # cum[n] = Σ_{n ≤ l < n_max}
    if light is None:
        return np.sqrt(np.append(cum[1:], 0.0) + tail), None, notes
    averaged = np.sqrt((np.append(cum[1:], 0.0) + tail) / max(float(signal.sum() + tail), 1e-300))
    # the light as given: ‖Σ_{l ≥ n} T_l · L_l‖² (mean over vertices), the tail added
    band = sh.band_of_each(n_max)
    per_band = np.stack([_relit(T[..., band == l], light[band == l]) for l in range(n_max)])  # (n_max, v, 3)
    upper = np.cumsum(per_band[::-1], axis=0)[::-1]  # upper[n] = Σ_{l ≥ n} relit of band l
    sq = (upper ** 2).sum(axis=-1).mean(axis=-1) if T.ndim == 2 else (upper ** 2).mean(axis=(-2, -1))
    if vec:  # its noise, relit the same way
        pn = np.stack([_relit(noise[..., band == l], light[band == l]) for l in range(n_max)])
        un = np.cumsum(pn[::-1], axis=0)[::-1]
        sq = np.maximum(sq - ((un ** 2).sum(axis=-1).mean(axis=-1) if T.ndim == 2 else (un ** 2).mean(axis=(-2, -1))),
                        0.0)
    elif noise is not None:  # its noise: Σ_{l ≥ n} noise_l ‖L_l‖² / (2l+1) (isotropic within a band)
        nz = (noise * lw[np.arange(noise.shape[0]) % C]).mean(axis=0) if T.ndim == 3 \
            else (noise.mean(axis=0)[None, :] * lw).sum(axis=0)
        sq = np.maximum(sq - np.cumsum(nz[::-1])[::-1], 0.0)
    num = np.append(sq[1:], 0.0) + tail
    given = np.sqrt(num / max(float(sq[0] + tail), 1e-300))
    return given, averaged, notes


def _light_arg(light, n_bands: int):
    """``light`` as (n_bands², 3) float64 (truncated, or zero-padded beyond its own bands)."""
    L = np.asarray(light, dtype=np.float64) if not isinstance(light, (str, bytes)) else None
    if L is None or L.ndim not in (1, 2) or (L.ndim == 2 and L.shape[1] != 3) or L.shape[0] < 1:
        raise ValueError(f"light (--probe) must be SH coefficients of shape (n², 3) or (n²,), "
                         f"got {getattr(L, 'shape', type(light).__name__)}")
    n = math.isqrt(L.shape[0])
    if n * n != L.shape[0]:
        raise ValueError(f"light (--probe) must have a square number of coefficients (n²), got {L.shape[0]}")
    if not np.isfinite(L).all():
        raise ValueError("light (--probe) has NaN or Inf coefficients")
    if L.ndim == 1:
        L = np.repeat(L[:, None], 3, axis=1)
    out = np.zeros((n_bands * n_bands, 3))
    k = min(n, n_bands) ** 2
    out[:k] = L[:k]
    return out


def _choose_bands(T: np.ndarray, st: _Settings, light, noise=None, energy=None):
    """(n chosen, meta["bands_auto"], one-line note) for ``n_bands="auto"``."""
    N = st.n_bands
    errs, averaged, tail = _band_errors(T, N, light, noise, energy)
    ok = np.flatnonzero(errs <= AUTO_BANDS_MARGIN * st.tol)
    n_out = int(ok[0]) + 1 if len(ok) else N
    if light is None and energy is not None:
        measure = ("RMS over vertices (and channels) of sqrt(|f|^2 - sum over l < n of (sum_m T_lm^2 - noise_l)) / "
                   "OPEN_NORM, |f|^2 = integral of (V max(0, cos)/pi)^2 (all bands) estimated by the bake's own "
                   "rays, noise_l from its two independent halves")
        what = "truncation error"
    elif light is None:
        measure = ("RMS over vertices (and channels) of sqrt(sum over l >= n of sum_m T_lm^2) / OPEN_NORM; "
                   f"bands as baked (noise included), bands l >= {N} estimated by a power-law fit (band_fit)")
        what = "truncation error"
    else:
        measure = ("relit radiance error for the light as given, relative (L2 over vertices and channels): "
                   "|sum over l >= n of T_l . L_l| / |T . L|; bands as baked (noise included), bands l >= "
                   f"{N} estimated by a power-law fit (band_fit)")
        what = "relit truncation error"
    meta = {"max_bands": N, "tol": st.tol, "chosen": n_out, "light_aware": light is not None,
            "tol_unit": "fraction of OPEN_NORM" if light is None else "relative relit radiance",
            "error_by_bands": {str(n + 1): round(float(e), 6) for n, e in enumerate(errs)},
            "met_tol": bool(len(ok)), "tail_beyond_max": float(tail["tail_estimate"]),
            "band_fit": {k: v for k, v in tail.items() if k != "tail_estimate"}, "measure": measure}
    if averaged is not None:
        meta["error_by_bands_any_rotation"] = {str(n + 1): round(float(e), 6) for n, e in enumerate(averaged)}
        meta["any_rotation"] = ("the same error averaged over all rotations of the light: sum over l >= n of "
                                "|T_l|^2 |L_l|^2 / (2l+1) over the sum over all l (relighting with --rotate)")
    if len(ok):
        msg = (f"--bands auto: {n_out} bands ({what} {errs[n_out - 1]:.4f} <= {AUTO_BANDS_MARGIN:g} x tol "
               f"{st.tol:g})")
    else:
        msg = (f"--bands auto: no band count up to {N} meets tol {st.tol:g} ({what} at {N} bands, tail "
               f"estimated: {errs[N - 1]:.4f}); keeping all {N}")
    return n_out, meta, msg


def _relit(T: np.ndarray, L: np.ndarray) -> np.ndarray:
    """(v, 3) exit radiance T · L for grey (v, c) or coloured (v, 3, c) transfer and L (c, 3)."""
    return T @ L if T.ndim == 2 else np.einsum("vkc,ck->vk", T, L)


def bake(mesh, n_bands=DEFAULT_BANDS, mode: str = "shadowed", bounces=None, samples=DEFAULT_SAMPLES,
         sampler: str = DEFAULT_SAMPLER, seed: int = 0, tol: float = DEFAULT_TOL, workers=None,
         progress=False, *, up: str | None = None, robust: bool = False,
         log=None, light=None, scheduler=None, dask_workers=None, checkpoint=None,
         resume: bool = False, control_variate: bool = True) -> TransferFile:
    """Bake per-vertex SH transfer (see the module docstring).

    Parameters
    ----------
    mesh : Mesh or path
        A :class:`prtbake.mesh.Mesh`, or a file for :func:`prtbake.mesh.load_mesh`.
    n_bands : int in [1, MAX_BANDS] or "auto"
    mode : {"unshadowed", "shadowed", "interreflected"}
    bounces : int, optional
        Indirect bounces added to the direct term (interreflected only;
        default :data:`DEFAULT_BOUNCES`).
    samples : int in [1, MAX_SAMPLES] or "auto"
        Directions per vertex (over the whole sphere for "uniform", of which
        the upper half is traced).
    sampler : one of :data:`SAMPLERS`
    seed : int >= 0
    tol : float > 0
        For "auto" samples/bands, a fraction of :data:`OPEN_NORM`.
    workers : int, optional
        Threads (default: all cores; unused with ``scheduler``).  The output
        does not depend on it.
    progress : bool or callable
        True: a tqdm bar on stderr (vertices on threads, chunks on Dask).
        A callable is called as ``progress(chunks_done, chunks_total)``
        after each chunk (all passes; it may raise, e.g. KeyboardInterrupt,
        to stop the bake: finished chunks are already checkpointed).
    up : {"y", "z"}, optional
        Override the mesh's up axis.
    robust : bool
        Embree's robust traversal (see :mod:`prtbake.raycast`).
    log : callable, optional
        Receives one-line notes (e.g. the ``n_bands="auto"`` choice).
    light : array_like (n², 3), optional
        The light the result will be relit with (SH frame, e.g.
        ``prtbake.scenes.resolve_probe(...).coeffs``).  Only used by
        ``n_bands="auto"``, which then keeps the fewest bands whose relit
        radiance error (relative, averaged over rotations of the light) is
        at most ``tol``; without it, the transfer's own truncation error
        (fraction of OPEN_NORM) is used.
    scheduler : str or distributed.Client, optional
        Run the chunks on a Dask cluster (:mod:`prtbake.distributed`): a
        scheduler address (``"tcp://HOST:PORT"``), ``"local"`` (a
        LocalCluster of ``dask_workers`` processes on this machine, closed
        afterwards) or a connected ``Client``.  The result is bit-identical
        to the threaded bake.  None (default): threads, no Dask import.
    dask_workers : int, optional
        Worker processes of ``scheduler="local"`` (default: all cores).
    checkpoint : path, optional
        A folder (made if absent; :func:`checkpoint_folder` names the one
        beside an output) where each finished chunk is written atomically,
        so an interrupted bake can be continued with ``resume=True``.  It is
        left in place: remove it with :func:`remove_checkpoint` once the
        result is saved.
    resume : bool
        Continue from ``checkpoint``'s chunks (refused, naming what differs,
        when they are from another mesh, seed or setting); without it an
        existing checkpoint folder is refused.
    control_variate : bool
        Subtract the direction set's known quadrature error on a fully open
        vertex, scaled by each vertex's escaped fraction (default; see
        :func:`_open_errors`).  False gives the plain Monte-Carlo estimator
        (1/N) Σ V w y, for comparisons.

    Returns
    -------
    TransferFile
        transfer (v, c) or (v, 3, c) float32 with ρ/π folded in; the meta
        records every setting, the mesh hash and the timings.
    """
    t_wall = time.perf_counter()
    if not isinstance(mesh, Mesh):
        mesh = load_mesh(mesh, up=up or "y")
    up = up or mesh.up
    st = _settings(n_bands, mode, bounces, samples, sampler, seed, tol, workers, up, control_variate)
    L_auto = _light_arg(light, st.n_bands) if (light is not None and st.bands_auto) else None
    V = mesh.n_vertices
    c = st.n_bands ** 2
    P = sh_frame_matrix(st.up)
    grey = mesh.grey
    rho = mesh.albedo[:, 0] if grey else mesh.albedo  # (v,) or (v, 3)
    rep, inverse = _unique_vertices(mesh)
    live = inverse >= 0
    stats = _Stats()
    pass_times = []
    samples_used = None
    calibration = None  # samples="auto": _auto_calibrate's notes
    counts = {"run": 0, "resumed": 0}
    if resume and checkpoint is None:
        raise ValueError("resume (--resume) needs a checkpoint folder")
    if dask_workers is not None:
        dask_workers = _int_arg(dask_workers, "dask_workers (--dask-workers)", 1, 4096)
    route, workers_used = ("threads" if scheduler is None else "dask"), st.workers
    noise_v = None  # (v, n_bands) direct-pass noise energy per band, unit albedo (n_bands="auto")
    probe = None  # n_bands="auto", shadowed: _bands_probe's data

    if st.mode == "unshadowed" or len(rep) == 0:
        zonal = sh.clamped_cosine_zonal(st.n_bands) / np.pi
        T_unit = np.zeros((V, c))
        if live.any():
            T_unit[live] = sh.rotate_zonal(zonal, mesh.normals[live] @ P.T)
        eps = None
    else:
        inputs = _PlanInputs(mesh, st, rep, inverse, robust)
        # on Dask the workers build the scene; this process needs only the chunking and direction set
        plan = inputs.built()[0] if scheduler is None else inputs.index_plan()
        eps = plan.eps
        store = None
        if checkpoint is not None:
            store = _Checkpoint(checkpoint, _checkpoint_fields(mesh, st, robust), resume)
        if scheduler is not None:
            from .distributed import DaskRunner

            runner = DaskRunner(scheduler, inputs, n_workers=dask_workers, log=log)
        else:
            runner = _ThreadRunner(inputs, st.workers)
        n_passes = 1 + st.bounces + (1 if st.samples_auto else 0)
        prog = _Progress(progress, n_passes * plan.n_chunks, len(rep) * (1 + st.bounces), runner.route != "threads")
        all_chunks = range(plan.n_chunks)
        ids_of = lambda k: _chunk_ids(plan, k)  # noqa: E731

        def run_pass(name, kind, per_chunk=None, shared=()):
            return _run_pass(runner, store, prog, counts, name, kind, all_chunks, ids_of, per_chunk, shared)

        def local_plan():
            """The plan with its scene, in this process (the auto modes' calibration traces here, on threads)."""
            return plan if plan.scene is not None else inputs.built()[0]

        try:
            with runner:
                route, workers_used = runner.route, runner.threads
                t0 = time.perf_counter()
                Tu = np.zeros((len(rep), c))
                nb_of = np.zeros(len(rep), dtype=np.int64)
                noise_u = None
                has_noise = False
                per_chunk = None
                if st.samples_auto:
                    # pass 1: a pilot for every vertex; a global, deterministic allocation; pass 2 resumes each chunk
                    pilots = [None] * plan.n_chunks
                    for k, (_, _, st_k, a, r, cap, s) in run_pass("pilot", "pilot"):
                        pilots[k] = (st_k, a, r, cap)
                        stats.add(s)
                    nu = len(rep)
                    a_u, r_u, cap_u = np.zeros(nu), np.zeros(nu), np.zeros(nu, dtype=np.int64)
                    for st_k, a, r, cap in pilots:
                        a_u[st_k.ids], r_u[st_k.ids], cap_u[st_k.ids] = a, r, cap
                    noisy = r_u != 1.0
                    faces_u = inverse[mesh.faces]
                    # (a degenerate face may hold a vertex no other face uses: an orphan, no unique id)
                    a_u = _smooth_pilot(a_u, noisy, faces_u[(faces_u >= 0).all(axis=1)])
                    m0 = AUTO_MIN_SAMPLES // AUTO_BATCH
                    # the counts the uncalibrated model would give: how far the calibration has to look
                    until0 = _auto_allocate(a_u, r_u, m0, cap_u, AUTO_SAFETY * st.tol)
                    m_hi = int(np.percentile(until0[noisy], 90)) if noisy.any() else None
                    cal = _auto_calibrate(local_plan(), a_u, noisy, m_hi)
                    check = None
                    if cal is not None:  # this mesh's measured scale and rate, for each class of vertices
                        calibration = cal["notes"]
                        stats.rays += calibration["rays"]
                        for mask, fit in ((noisy, cal["noisy"]), (~noisy, cal["uniform"])):
                            if fit is not None:
                                a_u = np.where(mask, fit[0] * a_u * float(m0) ** (fit[1] - r_u), a_u)
                                r_u = np.where(mask, fit[1], r_u)
                        if cal["noisy"] is not None:
                            check = (noisy, cal["noisy"][2], cal["noisy"][3])
                    until_u = _auto_allocate(a_u, r_u, m0, cap_u, AUTO_SAFETY * st.tol, check=check)
                    per_chunk = [(pl[0], until_u[pl[0].ids]) for pl in pilots]
                for _, (ids, T, ns, s, nz) in run_pass("direct", "direct", per_chunk):
                    Tu[ids] = T
                    if nz is not None:
                        if noise_u is None:
                            noise_u = np.zeros((len(rep), nz.shape[1]))
                        noise_u[ids] = nz
                        has_noise = True
                    nb_of[ids] = ns // plan.ds.batch_size
                    stats.add(s)
                per_chunk = None
                samples_used = nb_of * plan.ds.batch_size
                if _uses_bands_probe(st):  # on this machine's threads, whatever the route
                    probe = _bands_probe(local_plan())
                    stats.rays += probe[4]
                pass_times.append(time.perf_counter() - t0)
                T_unit = np.zeros((V, c))
                T_unit[live] = Tu[inverse[live]]
                if has_noise:
                    noise_v = np.zeros((V, noise_u.shape[1]))
                    noise_v[live] = noise_u[inverse[live]]
                if st.bounces:
                    T_total, s = _interreflect(plan, T_unit, rho, grey, inverse, nb_of, run_pass, pass_times)
                    stats.add(s)
        finally:
            prog.close()
    if st.mode != "interreflected" or not st.bounces or eps is None:
        T_total = T_unit * rho[:, None] if grey else T_unit[:, None, :] * rho[:, :, None]

    meta_bands = None
    n_out = st.n_bands
    if st.bands_auto:
        noise_rows = energy_rows = None
        T_decide = T_total
        if probe is not None:  # the probe vertices' own bake (albedo folded in like the transfer's)
            pick, Tp, Np, Ep, _ = probe
            r = rho[rep[pick]]
            fold = (lambda X: X * r[:, None]) if grey else (lambda X: X[:, None, :] * r[:, :, None])  # noqa: E731
            T_decide, noise_rows = fold(Tp), fold(Np)
            energy_rows = Ep * r ** 2 if grey else (Ep[:, None] * r ** 2).reshape(-1)
        elif st.mode == "unshadowed":  # exact: ‖f‖² = ρ² ∫ (cos⁺/π)² = ρ² OPEN_NORM² on every baked vertex
            energy_rows = ((rho ** 2) * (live if grey else live[:, None])).reshape(-1) * OPEN_NORM ** 2
        elif noise_v is not None and noise_v.shape[1] == c:  # the noise vector (v, c): albedo as the transfer's
            noise_rows = noise_v * rho[:, None] if grey else noise_v[:, None, :] * rho[:, :, None]
        elif noise_v is not None:  # per-band noise energy (v, n_bands)
            noise_rows = (noise_v * rho[:, None] ** 2 if grey else
                          noise_v[:, None, :] * (rho ** 2)[:, :, None]).reshape(-1, st.n_bands)
        n_out, meta_bands, msg = _choose_bands(T_decide, st, L_auto, noise_rows, energy_rows)
        T_total = T_total[..., : n_out * n_out]
        if log is not None:
            log(msg)
    if not np.isfinite(T_total).all():
        raise PrtbakeError("the bake produced NaN or Inf (please report this with the mesh)")

    wall = time.perf_counter() - t_wall
    meta = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "n_bands": n_out,
        "mode": st.mode,
        "bounces": st.bounces,
        "samples": "auto" if st.samples_auto else (0 if st.mode == "unshadowed" else st.samples),
        "sampler": st.sampler,
        "control_variate": st.control_variate if st.mode != "unshadowed" else None,
        "seed": st.seed,
        "tol": st.tol if (st.samples_auto or st.bands_auto) else None,
        "up": st.up,
        "sh_convention": SH_CONVENTION,
        "prtbake_version": __version__,
        "mesh_hash": mesh_hash(mesh.vertices, mesh.faces),
        "source": mesh.source,
        "albedo": "grey" if grey else "coloured",
        "transfer_layout": "(v, c)" if grey else "(v, 3, c) channels R, G, B",
        "radiometry": "transfer includes rho/pi: exit radiance = transfer . L (SH frame)",
        "unshadowed": "closed form (rho/pi) A_l y_l^m(n)" if st.mode == "unshadowed" else None,
        "eps_rel": EPS_REL,
        "eps": eps,
        "robust": bool(robust),
        "back_faces": "occluded (shadowed); dark (interreflected)",
        "normals_source": mesh.normals_source,
        "repairs": dict(mesh.repairs),
        "node_names": list(mesh.node_names),
        "vertex_map": "vertex_node indexes node_names; vertex_index is the vertex's index within that node "
                      "in the source file (see prtbake.mesh)",
        "vertices_baked": int(len(rep)),
        "orphans": int((~live).sum()),
        "chunk_vertices": CHUNK_VERTICES,
        "bands_auto": meta_bands,
        "samples_auto": None,
        "rays": int(stats.rays),
        "timing": {"wall_seconds": wall, "pass_seconds": pass_times, "ray_seconds": stats.ray_seconds,
                   "busy_seconds": stats.busy_seconds, "workers": workers_used, "route": route,
                   "chunks_run": counts["run"], "chunks_resumed": counts["resumed"]},
    }
    if st.samples_auto and samples_used is not None and len(samples_used):
        meta["samples_auto"] = {"tol": st.tol, "batch": AUTO_BATCH, "min": AUTO_MIN_SAMPLES,
                                "max": AUTO_MAX_SAMPLES, "mean": float(samples_used.mean()),
                                "median": float(np.median(samples_used)),
                                "at_min": int((samples_used == AUTO_MIN_SAMPLES).sum()),
                                "at_max": int((samples_used >= AUTO_MAX_SAMPLES).sum()),
                                "calibration": calibration}
    return TransferFile(
        transfer=np.ascontiguousarray(T_total, dtype=np.float32),
        vertices=mesh.vertices, faces=mesh.faces, normals=mesh.normals,
        albedo=mesh.albedo.astype(np.float32), vertex_node=mesh.vertex_node, vertex_index=mesh.vertex_index,
        meta=meta)


def _interreflect(plan, T_unit, rho, grey, inverse, nb_of, run_pass, pass_times):
    """Direct + ``bounces`` indirect bounces; returns (T_total (v, c) or (v, 3, c), stats).

    ``run_pass(name, kind, per_chunk, shared)`` yields (k, result) for every chunk of a pass.
    """
    st = plan.st
    V, c = T_unit.shape
    C = 1 if grey else 3
    rho2 = rho.reshape(V, C)  # (v, C)
    live = inverse >= 0
    direct = T_unit[:, None, :] * rho2[:, :, None]  # (v, C, c) albedo folded in
    total = direct.copy()
    prev = direct.reshape(V, C * c).astype(np.float32)
    stats = _Stats()
    for b in range(st.bounces):
        t0 = time.perf_counter()
        gathered = np.zeros((len(plan.order), C * c))
        for _, (ids, out, s) in run_pass(f"bounce{b + 1}", "bounce", None, (nb_of, prev)):
            gathered[ids] = out
            stats.add(s)
        nxt = np.zeros((V, C, c))
        nxt[live] = gathered[inverse[live]].reshape(-1, C, c) * rho2[live][:, :, None]
        total += nxt
        prev = nxt.reshape(V, C * c).astype(np.float32)
        pass_times.append(time.perf_counter() - t0)
    return (total[:, 0, :] if grey else total), stats
