"""``n_bands="auto"``: bake :data:`~prtbake.bake.settings.AUTO_MAX_BANDS` bands, keep the fewest that meet ``tol``.

Without a light the error is the RMS over vertices of the dropped bands'
norm, √(Σ_{l ≥ n} ‖T_l‖²) (the worst-case exit-radiance error for a light
of unit L2 norm) over OPEN_NORM.  With ``light`` (the SH coefficients the
result will be relit with) it is the relit radiance error for that light,
relative: ‖Σ_{l ≥ n} T_l·L_l‖ / ‖T·L‖ over vertices and channels (the same
averaged over all rotations of the light, Σ ‖T_l‖²‖L_l‖²/(2l+1), is
recorded too).  The shadowed mode at a fixed count decides on its own data
(:func:`bands_probe`): 512 random vertices traced again at 4096 samples in
two independent halves (whose difference is the noise, taken out band by
band), with each vertex's total energy ‖f‖² = ∫ (V cos⁺/π)² dω from the
same rays, so that the error without a light, √(‖f‖² − Σ_{l<n} ‖T_l‖²),
counts every band beyond the cap as measured; unshadowed knows ‖f‖² in
closed form.  Otherwise (and for the relit error with a light) the bands
beyond the cap are estimated by a power-law fit of the band energies
(:func:`_signal_and_tail`).  :func:`decide_bands` makes the choice from a
finished bake.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import NamedTuple

import numpy as np

from .. import sh
from .directions import direction_set
from .plan import Plan, sub_plan
from .settings import OPEN_NORM, Settings
from .threads import run_chunks
from .trace import direct_chunk

__all__ = ["AUTO_BANDS_MARGIN", "AUTO_BANDS_PROBE_VERTICES", "AUTO_BANDS_PROBE_SAMPLES", "BandsProbe", "bands_probe",
           "band_energy", "BandErrors", "band_errors", "light_arg", "BandsChoice", "choose_bands", "decide_bands"]

#: ``n_bands="auto"`` keeps the fewest bands whose estimated error is at most this × tol
AUTO_BANDS_MARGIN = 1.0
#: ``n_bands="auto"`` (shadowed, fixed count) decides on this many vertices, drawn at random ...
AUTO_BANDS_PROBE_VERTICES = 512
#: ... each baked again with this many samples in two independent halves, plus their total energy
#: (:func:`bands_probe`): at the bake's own 256 samples the noise energy of bands 6–11 exceeds what
#: tol = 0.05 allows, and its estimate from two halves is itself uncertain by ~30 % (every vertex
#: shares one direction set, so the vertices do not average it out)
AUTO_BANDS_PROBE_SAMPLES = 4096


class BandsProbe(NamedTuple):
    """The probe's bake (:func:`bands_probe`)."""

    pick: np.ndarray  # (k,) indices into the baked (unique) vertices
    T: np.ndarray  # (k, c) unit-albedo transfer
    noise: np.ndarray  # (k, c) the noise vector (half the difference of the two halves)
    energy: np.ndarray  # (k,) each vertex's ‖f‖² over all bands
    rays: int  # rays traced


class BandErrors(NamedTuple):
    """Truncation errors of keeping n = 1 … n_max bands (:func:`band_errors`)."""

    errors: np.ndarray  # (n_max,)
    any_rotation: np.ndarray | None  # (n_max,) averaged over rotations of the light; None without one
    notes: dict  # the tail fit's notes, with "tail_estimate"


class BandsChoice(NamedTuple):
    """The band count ``n_bands="auto"`` keeps (:func:`choose_bands`)."""

    n_bands: int
    meta: dict  # meta["bands_auto"]
    message: str  # a one-line note for the log


def bands_probe(plan: Plan) -> BandsProbe:
    """The data ``n_bands="auto"`` decides on (shadowed, fixed count).

    :data:`AUTO_BANDS_PROBE_VERTICES` of the baked vertices (a seeded random
    draw) are traced again with :data:`AUTO_BANDS_PROBE_SAMPLES` directions in
    two independent halves, with the energy column
    (:func:`~prtbake.bake.settings.with_energy`):
    the truncation error the decision needs is an RMS over vertices, which a
    few hundred of them estimate well, while its noise needs many rays per
    vertex.  The bake itself is untouched by it.
    """
    st = replace(plan.st, samples=AUTO_BANDS_PROBE_SAMPLES, bands_probe=True)
    u = len(plan.order)
    k = min(AUTO_BANDS_PROBE_VERTICES, u)
    rng = np.random.default_rng(np.random.SeedSequence(st.seed, spawn_key=(2,)))
    pick = plan.order[np.sort(rng.choice(u, size=k, replace=False))]  # in Morton order
    sub = sub_plan(plan, pick, st, direction_set(st))
    c = st.n_bands ** 2
    T, noise, energy = np.zeros((k, c)), np.zeros((k, c)), np.zeros(k)
    rays = 0
    for _, r in run_chunks(lambda j: direct_chunk(sub, j), range(sub.n_chunks), st.workers):
        T[r.ids], noise[r.ids], energy[r.ids] = r.T, r.noise[:, :c], r.noise[:, c]
        rays += r.stats.rays
    return BandsProbe(pick, T, noise, energy, rays)


def band_energy(T: np.ndarray, n_max: int) -> np.ndarray:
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
    from ..nnls import nnls2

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


def band_errors(T: np.ndarray, n_max: int, light=None, noise=None, energy=None) -> BandErrors:
    """Truncation errors (n_max,) when keeping n = 1 … n_max bands, tail beyond n_max estimated.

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

    ``energy`` (rows,): each row's ‖f‖² over all bands
    (:func:`~prtbake.bake.settings.with_energy`).
    Without a light it replaces the fit: the error of keeping n bands is
    √(mean_rows(‖f‖² − Σ_{l < n} (‖T_l‖² − noise_l))) / OPEN_NORM — the
    bands as baked with their measured noise energy taken out (an unbiased
    estimate of each band's signal) and everything beyond them measured.
    """
    total = None if energy is None or light is not None else float(np.mean(energy))
    energy = band_energy(T, n_max)  # (rows, n_max)
    vec = noise is not None and noise.shape == T.shape  # the noise vector itself (two independent halves)
    if total is not None:
        nz = band_energy(noise, n_max) if vec else noise if noise is not None else np.zeros_like(energy)
        signal = (energy - nz).mean(axis=0)  # unbiased per band; not clipped per row
        beyond = total - np.cumsum(signal)  # beyond[n − 1] = ‖f‖² − Σ_{l < n}
        errs = np.sqrt(np.maximum(beyond, 0.0)) / OPEN_NORM
        return BandErrors(errs, None, {"fit": "none: the energy beyond the bands is measured (total energy − bands)",
                                       "tail_estimate": float(max(beyond[-1], 0.0)) / OPEN_NORM ** 2})
    if noise is not None:  # measured sampling noise per row and band: signal ≈ energy − noise
        energy = np.maximum(energy - (band_energy(noise, n_max) if vec else noise), 0.0)
    white = np.broadcast_to(2.0 * np.arange(n_max) + 1.0, energy.shape)  # noise shape per row
    if light is None:
        w, g = energy.mean(axis=0) / OPEN_NORM ** 2, white.mean(axis=0)
    else:
        C = light.shape[1]
        lw = band_energy(light.T, n_max) / (2.0 * np.arange(n_max) + 1.0)  # (C, n_max)
        if T.ndim == 3:  # coloured: row v·3 + ch meets channel ch of the light
            ch = np.arange(energy.shape[0]) % C
            w, g = (energy * lw[ch]).mean(axis=0), (white * lw[ch]).mean(axis=0)
        else:  # grey: every channel of the light on each vertex
            w, g = (energy.mean(axis=0)[None, :] * lw).sum(axis=0), (white.mean(axis=0)[None, :] * lw).sum(axis=0)
    signal, tail, notes = _signal_and_tail(w, g)
    notes["tail_estimate"] = tail
    cum = np.cumsum(signal[::-1])[::-1]  # cum[n] = Σ_{n ≤ l < n_max}
    if light is None:
        return BandErrors(np.sqrt(np.append(cum[1:], 0.0) + tail), None, notes)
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
    return BandErrors(given, averaged, notes)


def light_arg(light, n_bands: int):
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


def choose_bands(T: np.ndarray, st: Settings, light, noise=None, energy=None) -> BandsChoice:
    """The band count ``n_bands="auto"`` keeps for the transfer ``T`` (rows: vertices, or vertices × channels).

    ``light``: (n², 3) SH frame or None (:func:`light_arg`); ``noise`` and
    ``energy``: see :func:`band_errors`.
    """
    N = st.n_bands
    errs, averaged, tail = band_errors(T, N, light, noise, energy)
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
    return BandsChoice(n_out, meta, msg)


def _relit(T: np.ndarray, L: np.ndarray) -> np.ndarray:
    """(v, 3) exit radiance T · L for grey (v, c) or coloured (v, 3, c) transfer and L (c, 3)."""
    return T @ L if T.ndim == 2 else np.einsum("vkc,ck->vk", T, L)


def decide_bands(T_total: np.ndarray, st: Settings, light, rho: np.ndarray, grey: bool, live: np.ndarray,
                 rep: np.ndarray, probe: BandsProbe | None, noise_v: np.ndarray | None) -> BandsChoice:
    """The ``n_bands="auto"`` choice for a finished bake, on the data its route measured.

    ``T_total`` (v, c) or (v, 3, c) with the albedo ``rho`` ((v,) grey, (v, 3)
    coloured) folded in; ``live`` (v,) the baked (non-orphan) vertices;
    ``rep`` the unique vertices' mesh ids.  The shadowed mode at a fixed
    count decides on the ``probe``'s own bake (:func:`bands_probe`);
    unshadowed knows each vertex's total energy exactly; otherwise
    ``noise_v``, the direct pass's noise, unit albedo: the noise vector
    (v, c) of two independent halves, or per-band noise energy (v, n_bands).
    """
    c = st.n_bands ** 2
    noise_rows = energy_rows = None
    T_decide = T_total
    if probe is not None:  # the probe vertices' own bake (albedo folded in like the transfer's)
        r = rho[rep[probe.pick]]
        fold = (lambda X: X * r[:, None]) if grey else (lambda X: X[:, None, :] * r[:, :, None])  # noqa: E731
        T_decide, noise_rows = fold(probe.T), fold(probe.noise)
        energy_rows = probe.energy * r ** 2 if grey else (probe.energy[:, None] * r ** 2).reshape(-1)
    elif st.mode == "unshadowed":  # exact: ‖f‖² = ρ² ∫ (cos⁺/π)² = ρ² OPEN_NORM² on every baked vertex
        energy_rows = ((rho ** 2) * (live if grey else live[:, None])).reshape(-1) * OPEN_NORM ** 2
    elif noise_v is not None and noise_v.shape[1] == c:  # the noise vector (v, c): albedo as the transfer's
        noise_rows = noise_v * rho[:, None] if grey else noise_v[:, None, :] * rho[:, :, None]
    elif noise_v is not None:  # per-band noise energy (v, n_bands)
        noise_rows = (noise_v * rho[:, None] ** 2 if grey else
                      noise_v[:, None, :] * (rho ** 2)[:, :, None]).reshape(-1, st.n_bands)
    return choose_bands(T_decide, st, light, noise_rows, energy_rows)
