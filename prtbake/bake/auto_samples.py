"""``samples="auto"``: a pilot for every vertex, this mesh's error model measured, a global allocation of rays.

``samples="auto"`` meets ``tol`` (a fraction of
:data:`~prtbake.bake.settings.OPEN_NORM`, the L2 norm of a fully open white
vertex's transfer) as the RMS over vertices of the transfer error, in two
passes.  A pilot of :data:`~prtbake.bake.settings.AUTO_MIN_SAMPLES`
(batches of :data:`~prtbake.bake.settings.AUTO_BATCH` directions,
consecutive blocks of one scrambled Sobol sequence for the default sampler)
estimates each vertex's error (:func:`auto_pilot`): the spread s of its
batch means times m^-AUTO_QMC_RATE after m batches (the union of a
sequence's blocks beats m independent batches, whose error would be s/√m;
the other samplers use 1/2), or, for a vertex whose rays all escaped (or
all hit), the error of one ray flipping, n/(√(4π) N).  The squared
estimates are averaged over each vertex's 1-ring (:func:`smooth_pilot`);
a few hundred vertices are traced further to measure this mesh's own scale
and rate (:func:`auto_calibrate`), and a deterministic global pass
(:func:`auto_allocate`) gives each vertex a power-of-two multiple of the
pilot, up to :data:`~prtbake.bake.settings.AUTO_MAX_SAMPLES`
(:data:`AUTO_UNIFORM_CAP` for the all-open/blocked ones), with the fewest
rays for which the RMS of the extrapolated estimates is at most
:data:`AUTO_SAFETY` × ``tol``.  Pass 2 resumes each chunk up to its counts.
:func:`allocate_samples` runs all of it.  How the constants were chosen:
docs/study-bake.md ("How the adaptive constants were set").
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from .directions import AUTO_QMC_RATE, estimate
from .plan import Plan, chunk_ids, chunk_rotations, sub_plan
from .settings import AUTO_BATCH, AUTO_MAX_SAMPLES, AUTO_MIN_SAMPLES, CHUNK_VERTICES, OPEN_NORM
from .threads import run_chunks
from .trace import ChunkState, Stats, new_state, trace_chunk

__all__ = [
    "AUTO_ALLOC_RATE", "AUTO_SAFETY", "AUTO_UNIFORM_CAP", "AUTO_CALIBRATION_VERTICES", "AUTO_CALIBRATION_BATCHES",
    "AUTO_CALIBRATION_REF_FACTOR", "AUTO_CALIBRATION_UNIFORM", "PilotResult", "auto_pilot", "Fit", "NoisyFit",
    "Calibration", "auto_calibrate", "smooth_pilot", "BudgetCheck", "auto_allocate", "auto_error",
    "SampleAllocation", "allocate_samples",
]

#: beyond the pilot, the uncalibrated model extrapolates the error of the default sampler's power-of-two
#: nets as N^-AUTO_ALLOC_RATE, the slope of the fixed-count transfer error on the study meshes (the
#: calibration then fits each mesh's own, :func:`auto_calibrate`)
AUTO_ALLOC_RATE = 0.8
#: the RMS of the vertices' estimated errors is brought to AUTO_SAFETY × tol: a margin for the noise of
#: the estimate, the largest that meets every ``study auto`` check
AUTO_SAFETY = 0.95
#: a vertex whose N rays so far all escaped (or all hit) is given the error of one ray flipping,
#: ‖y(ω)‖ / N = n / (√(4π) N) (addition theorem; a cosine-weighted ray carries weight 1), and takes at
#: most this many samples, whatever tol: with the control variate an open vertex is exact, so the figure
#: is a bound on what an occluder the pilot missed can add, not a measure
AUTO_UNIFORM_CAP = 256
#: the calibration measures the error model on this many vertices (a seeded draw of those whose
#: pilot rays both hit and escaped), each traced further with its own rays: the RMS error of their first
#: 32, 64, … samples against a deeper reference gives this mesh's scale and rate (:func:`auto_calibrate`)
AUTO_CALIBRATION_VERTICES = 256
#: ... the batch counts (of AUTO_BATCH) at which the calibration measures the error
AUTO_CALIBRATION_BATCHES = (2, 4, 8, 16, 32, 64)
#: ... against a reference of this many times the largest count measured (nested prefixes refine each
#: other: ‖T_m − T_ref‖² ≈ e_m² − e_ref², which the fitted rate undoes)
AUTO_CALIBRATION_REF_FACTOR = 8
#: ... and this many of the all-open/blocked vertices, whose one-ray model (the error of a ray
#: flipping) is a bound, not a measure: the control variate makes a truly open vertex exact, so what
#: is left is the occluders the pilot missed, and how many vertices have them is a property of the mesh
AUTO_CALIBRATION_UNIFORM = 64


class PilotResult(NamedTuple):
    """A chunk's pilot (:func:`auto_pilot`); the field order is the checkpoint file's."""

    ids: np.ndarray  # (K,) unique-vertex ids of the chunk
    k: int  # the chunk
    state: ChunkState  # its running sums, resumed by pass 2
    a: np.ndarray  # (K,) error after m batches is a · m^-r (a fraction of OPEN_NORM)
    r: np.ndarray  # (K,)
    cap: np.ndarray  # (K,) the most batches each vertex may take
    stats: Stats


class Fit(NamedTuple):
    """This mesh's measured scale κ (relative to the pilot's prediction) and rate of one class of vertices."""

    kappa: float
    rate: float


class NoisyFit(NamedTuple):
    """:class:`Fit` of the noisy vertices, with the measured errors that check the allocation's budget."""

    kappa: float
    rate: float
    pick: np.ndarray  # (k,) the calibrated vertices (unique ids)
    err: np.ndarray  # (k, J) their measured errors at every candidate count m0·2^j


@dataclass
class Calibration:
    """:func:`auto_calibrate`'s result: one fit per class of vertices (None: too few of them) and notes."""

    noisy: NoisyFit | None
    uniform: Fit | None
    notes: dict  # meta["samples_auto"]["calibration"]


class BudgetCheck(NamedTuple):
    """Measured errors that :func:`auto_allocate` judges its budget on."""

    group: np.ndarray  # (n,) bool: the vertices the picked ones stand for
    pick: np.ndarray  # (k,) picked vertices
    err: np.ndarray  # (k, J) their errors at every candidate count


def auto_pilot(plan: Plan, k: int) -> PilotResult:
    """Pass 1 of ``samples="auto"``: AUTO_MIN_SAMPLES for every vertex of chunk k.

    The estimated error of vertex i after m batches is a_i · m^-r_i (a
    fraction of OPEN_NORM), and it may take at most cap_i batches.
    """
    t_start = time.perf_counter()
    st, ds = plan.st, plan.ds
    state = new_state(plan, k)
    stats = Stats()
    m0 = AUTO_MIN_SAMPLES // AUTO_BATCH
    trace_chunk(plan, state, np.full(len(state.ids), m0, dtype=np.int64), stats)
    rate = AUTO_QMC_RATE if st.sampler == "sobol" else 0.5
    se = auto_error(state.sums, state.sumsq, state.nb, rate) / OPEN_NORM
    uniform = ~(state.hit_any & state.miss_any)  # all open or all blocked: the one-ray error, ∝ 1/N
    one_ray = st.n_bands / math.sqrt(4.0 * math.pi) / OPEN_NORM / ds.batch_size
    r_net = AUTO_ALLOC_RATE if st.sampler == "sobol" else 0.5
    a = np.where(uniform, one_ray, se * float(m0) ** r_net)
    r = np.where(uniform, 1.0, r_net)
    cap = np.where(uniform, max(m0, AUTO_UNIFORM_CAP // AUTO_BATCH), AUTO_MAX_SAMPLES // AUTO_BATCH)
    stats.busy_seconds = time.perf_counter() - t_start
    return PilotResult(state.ids, k, state, a, r, cap.astype(np.int64), stats)


def auto_calibrate(plan: Plan, a: np.ndarray, noisy: np.ndarray, m_hi: int | None = None) -> Calibration | None:
    """This mesh's error model for ``samples="auto"``, measured, or None (too few vertices).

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

    :attr:`NoisyFit.err` (k, J), the measured errors of the picked noisy
    vertices at every candidate count m0·2^j, lets :func:`auto_allocate`
    check its budget on measured errors (which also catches the vertices
    whose pilot happened to read low).  Deterministic;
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
        ids = chunk_ids(plan, int(kk))
        Mk, _ = chunk_rotations(plan, int(kk), ids)
        sel = np.flatnonzero(rank[pick_all] // CHUNK_VERTICES == kk)
        M[sel] = Mk[rank[pick_all][sel] - kk * CHUNK_VERTICES]
    sub = sub_plan(plan, pick_all, st, plan.ds)
    ms = [m for m in AUTO_CALIBRATION_BATCHES if m_hi is None or m <= max(m_hi, AUTO_CALIBRATION_BATCHES[2])]
    m_ref = min(len(plan.ds.batch_slices), AUTO_CALIBRATION_REF_FACTOR * ms[-1])  # the reference's batches
    c = plan.ds.WYx.shape[1]

    def run(j):
        ids = chunk_ids(sub, j)
        K = len(ids)
        state = ChunkState(ids=ids, R_sh=plan.P @ M[ids], M32=M[ids].astype(np.float32), sums=np.zeros((K, c)),
                           sumsq=np.zeros((K, c)), nb=np.zeros(K, dtype=np.int64), hit_any=np.zeros(K, dtype=bool),
                           miss_any=np.zeros(K, dtype=bool))
        stats = Stats()
        snaps = []
        for m in ms + [m_ref]:
            trace_chunk(sub, state, np.full(K, m, dtype=np.int64), stats)
            snaps.append(estimate(sub, state))
        # ‖T_m − T_ref‖: the nested prefixes of one sequence refine each other, so (measured on the knot
        # and the rock against an independent reference) ‖T_m − T_ref‖² ≈ e_m² − e_ref², which reads
        # 3 % low at 512 of 4096 and 9 % at 1024; undone below once the rate is known
        e = np.stack([np.linalg.norm(t - snaps[-1], axis=1) for t in snaps[:-1]], axis=1) / OPEN_NORM
        return ids, e, stats

    err_all = np.zeros((k, len(ms)))
    rays = 0
    for _, (ids, e, s) in run_chunks(run, range(sub.n_chunks), st.workers):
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
            out["noisy"] = NoisyFit(kappa, rate, pick, err_c)
        else:
            out["uniform"] = Fit(kappa, rate)
    return Calibration(noisy=out["noisy"], uniform=out["uniform"], notes=notes)


def smooth_pilot(a: np.ndarray, noisy: np.ndarray, faces_u: np.ndarray) -> np.ndarray:
    """(n,) pilot error constants with each ``noisy`` one's square averaged over itself and its
    ``noisy`` mesh neighbours (edges of ``faces_u`` (F, 3), unique-vertex ids).

    A 64-ray pilot is two batches: each vertex's spread has few degrees of
    freedom, and an allocation from it starves the vertices it happens to
    underestimate (their error then exceeds the estimate).  Neighbours see
    nearly the same hemisphere, so the 1-ring mean of a² is a far steadier
    estimate.  A deterministic global pass (bincount sums in a fixed order).

    >>> smooth_pilot(np.array([1.0, 3.0, 2.0]), np.array([True, True, False]), np.array([[0, 1, 2]])).tolist()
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


def auto_allocate(a: np.ndarray, r: np.ndarray, m0: int, cap: np.ndarray, tol: float, check=None) -> np.ndarray:
    """(n,) batch counts m_i ∈ {m0, 2 m0, 4 m0, …, cap_i} with the fewest rays such that the RMS over
    vertices of the estimated errors a_i m_i^-r_i is at most ``tol``.

    Powers of two times the pilot: a scrambled Sobol prefix of 2^k points is a
    net, one of 2^k + j points is hardly better than 2^k (the fixed-count
    curve is measured at powers of two).  Minimising Σ m_i subject to
    Σ a_i² m_i^(-2 r_i) ≤ n tol² by a Lagrange multiplier: each vertex takes
    the candidate minimising m + λ a² m^(-2r), and λ is found by bisection in
    log space (a deterministic global pass).  Where even the caps miss
    ``tol``, every vertex gets its cap.

    ``check`` = :class:`BudgetCheck` (group (n,) bool, pick (k,), err (k, J)):
    measured errors of some vertices of ``group`` at every candidate
    (:func:`auto_calibrate`).
    The budget is then judged on the model's sum scaled, over ``group``, by
    Σ measured² / Σ model² on the picked vertices at the counts this λ gives
    them.

    >>> auto_allocate(np.array([1.0, 1.0]), np.array([0.5, 0.5]), 2, np.array([100, 100]), 0.25).tolist()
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


def auto_error(sums: np.ndarray, sumsq: np.ndarray, m: np.ndarray, rate: float) -> np.ndarray:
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


class SampleAllocation(NamedTuple):
    """What pass 2 of ``samples="auto"`` needs (:func:`allocate_samples`)."""

    per_chunk: list  # per chunk k: (its pilot ChunkState, (K,) batches per vertex)
    calibration: dict | None  # auto_calibrate's notes (meta["samples_auto"]["calibration"]), None if skipped


def allocate_samples(plan: Plan, run_pass, local_plan, inverse: np.ndarray, faces: np.ndarray, tol: float,
                     stats: Stats) -> SampleAllocation:
    """Pass 1 of ``samples="auto"`` and the allocation: each chunk's pilot, then a global, deterministic count.

    ``run_pass(name, kind)`` yields (k, result) for every chunk of a pass (on
    the bake's runner); ``local_plan()`` gives the plan with its scene in this
    process, where the calibration traces (threads, whatever the route).
    ``inverse`` (v,) and ``faces`` (f, 3) are the mesh's unique-vertex map and
    faces (for the 1-ring); the pilot's and the calibration's rays are added
    to ``stats``.
    """
    pilots = [None] * plan.n_chunks
    for k, p in run_pass("pilot", "pilot"):
        pilots[k] = p
        stats.add(p.stats)
    nu = len(plan.order)
    a_u, r_u, cap_u = np.zeros(nu), np.zeros(nu), np.zeros(nu, dtype=np.int64)
    for p in pilots:
        a_u[p.state.ids], r_u[p.state.ids], cap_u[p.state.ids] = p.a, p.r, p.cap
    noisy = r_u != 1.0
    faces_u = inverse[faces]
    # (a degenerate face may hold a vertex no other face uses: an orphan, no unique id)
    a_u = smooth_pilot(a_u, noisy, faces_u[(faces_u >= 0).all(axis=1)])
    m0 = AUTO_MIN_SAMPLES // AUTO_BATCH
    # the counts the uncalibrated model would give: how far the calibration has to look
    until0 = auto_allocate(a_u, r_u, m0, cap_u, AUTO_SAFETY * tol)
    m_hi = int(np.percentile(until0[noisy], 90)) if noisy.any() else None
    cal = auto_calibrate(local_plan(), a_u, noisy, m_hi)
    check = None
    calibration = None
    if cal is not None:  # this mesh's measured scale and rate, for each class of vertices
        calibration = cal.notes
        stats.rays += calibration["rays"]
        for mask, fit in ((noisy, cal.noisy), (~noisy, cal.uniform)):
            if fit is not None:
                a_u = np.where(mask, fit.kappa * a_u * float(m0) ** (fit.rate - r_u), a_u)
                r_u = np.where(mask, fit.rate, r_u)
        if cal.noisy is not None:
            check = BudgetCheck(noisy, cal.noisy.pick, cal.noisy.err)
    until_u = auto_allocate(a_u, r_u, m0, cap_u, AUTO_SAFETY * tol, check=check)
    return SampleAllocation([(p.state, until_u[p.state.ids]) for p in pilots], calibration)
