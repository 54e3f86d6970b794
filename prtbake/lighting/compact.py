"""Compact lights out of SH: suns and small bright sources, split from a residual that SH holds well.

A probe whose energy sits in a small solid angle (a sun, a studio soft box)
is the one thing a few SH bands cannot hold: its band energies do not decay,
so a shadowed transfer relit with it keeps a large truncation error at any
band count, and the light rings.  This module finds such lights and takes
them out of the SH light:

* :func:`find_compact_lights` — the *candidates*: for a probe image, bright
  connected regions that stand out of their surroundings and fit in a cap of
  at most :data:`COMPACT_MAX_RADIUS`; for an analytic light
  (``directional``, ``cone``, ``sun-sky``, ``studio``) the exact parts of
  the model.  Each is a :class:`CompactLight` (direction, angular radius,
  irradiance per channel) and the :class:`Candidates` carry the residual
  light without them.
* :func:`split_lighting` — the *decision*, for the transfer the light will
  be relit with: a candidate is split out only where keeping it in SH costs
  more than ``tol`` of the relit radiance, measured with the light-aware
  error ``--bands auto`` uses (:func:`prtbake.bake.auto_bands.band_errors`:
  the relit truncation error of the bands beyond the transfer's, estimated
  by its power-law tail fit).  A light whose full SH form already meets the
  tolerance stays pure SH, and the :class:`LightSplit` says so.

Everything is in the SH frame of ``docs/conventions.md``.  Irradiance E is
at normal incidence, ∫_disk L(ω) (ω·s) dω: a white diffuse surface facing
the light, unshadowed, has exit radiance E/π from it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .. import sh
from .analytic import cap_zonal
from .geometry import latlong_directions, latlong_row_solid_angle
from .projection import project_probe

__all__ = ["COMPACT_MAX_RADIUS", "COMPACT_CONTRAST", "MAX_COMPACT_LIGHTS", "DISK_PENUMBRA_WIDTH", "CompactLight",
           "Candidates", "LightSplit", "penumbra_radius", "find_compact_lights", "compact_light_coeffs",
           "split_lighting", "lights_meta"]

#: The largest angular radius (radians) a light may have to count as compact.  Beyond it the
#: light is smooth enough for a few bands and its cosine and visibility vary across the disk
#: too much for the one-lookup form ⟨cos⁺⟩⟨V⟩ of :mod:`prtbake.sunlight`.
COMPACT_MAX_RADIUS = math.radians(20.0)
#: A probe region is a candidate only where its peak luminance is at least this many times the
#: probe's median luminance: dimmer bumps are part of the smooth residual.
COMPACT_CONTRAST = 16.0
#: At most this many compact lights are looked for in one probe.
MAX_COMPACT_LIGHTS = 8
#: A region is the connected pixels above background + this fraction of (peak − background) (the
#: light's full extent, for its power) ...
_EDGE_FRACTION = 0.02
#: ... and a first check of its size is the cap with the solid angle of the pixels above half the
#: peak (a uniform disk's edge pixels are half covered on average).
_HALF_FRACTION = 0.5
#: Rec. 709 luminance weights of linear RGB (as the ground truth's sampler).
_LUMINANCE = np.array([0.2126, 0.7152, 0.0722])


@dataclass(frozen=True)
class CompactLight:
    """One compact light (SH frame).

    Attributes
    ----------
    direction : (3,) float64
        Unit direction towards the light's centre.
    radius : float
        Angular radius of its disk, radians (0: a point light).
    irradiance : (3,) float64
        Linear RGB irradiance at normal incidence, ∫_disk L(ω)(ω·s) dω.
    """

    direction: np.ndarray
    radius: float
    irradiance: np.ndarray

    def as_meta(self) -> dict:
        """The JSON form written into a transfer's ``meta["lights"]``."""
        return {"direction": [float(x) for x in self.direction], "radius": float(self.radius),
                "irradiance": [float(x) for x in self.irradiance]}


@dataclass
class Candidates:
    """The compact lights found in a lighting and what remains without each (:func:`find_compact_lights`).

    ``parts[k]`` is light k's own SH form (c, 3), so that the residual
    without any subset S is ``full − Σ_{k ∈ S} parts[k]``.
    """

    lights: tuple  # CompactLight, brightest first
    parts: list  # (c, 3) float64 SH coefficients of each light as the full light holds it
    full: np.ndarray  # (c, 3) the lighting's coefficients
    source: str  # "image" or "analytic"
    notes: list = field(default_factory=list)
    regions: list = field(default_factory=list)  # image lights: (pixel ids (k,), excess radiance (k, 3)) each
    shape: tuple = ()  # the probe image's (H, W)
    window: str = "none"  # the window the SH parts carry

    def split_all(self) -> "LightSplit":
        """Every candidate out of SH, no decision: what a study or test of the split form itself needs."""
        residual = self.full - sum(self.parts) if self.parts else self.full.copy()
        return LightSplit(self.lights, residual, {"split": len(self.lights), "forced": True},
                          f"light split: all {len(self.lights)} candidate(s), no decision")

    def light_image(self, k: int) -> np.ndarray:
        """(H, W, 3) the probe image's pixels of light k alone (its excess over its surroundings)."""
        idx, excess = self.regions[k]
        img = np.zeros((self.shape[0] * self.shape[1], 3))
        img[idx] = excess
        return img.reshape(self.shape[0], self.shape[1], 3)


@dataclass
class LightSplit:
    """The decision of :func:`split_lighting`.

    ``lights`` is empty when the lighting stays pure SH; ``residual`` is
    what SH relights ((c, 3), the lighting itself then).
    """

    lights: tuple
    residual: np.ndarray
    meta: dict
    message: str

    @property
    def split(self) -> bool:
        return bool(self.lights)


def compact_light_coeffs(light: CompactLight, n_bands: int) -> np.ndarray:
    """(c, 3) SH coefficients of a compact light: a uniform cap, or a delta when ``radius`` is 0.

    The cap's radiance is E / (π sin²α) (its irradiance at normal incidence
    is π L sin²α); the delta's coefficients are E · y(s).  Closed form
    (:func:`prtbake.lighting.cap_zonal`, B.37), no quadrature.
    """
    a = float(light.radius)
    E = np.asarray(light.irradiance, dtype=np.float64)
    if a <= 0.0:
        return sh.eval_sh(light.direction, n_bands)[:, None] * E[None, :]
    z = cap_zonal(a, n_bands) / (math.pi * math.sin(a) ** 2)
    return sh.rotate_zonal(z, light.direction)[:, None] * E[None, :]


def _disk_edge_quantile(q: float) -> float:
    """The x in (−1, 1) where a straight edge at x·r from a uniform disk's centre leaves the fraction q of it on
    the low side: (acos(−x) + x√(1 − x²)) / π = q, by bisection (the left side increases with x)."""
    lo, hi = -1.0, 1.0
    for _ in range(60):
        x = 0.5 * (lo + hi)
        if (math.acos(-x) + x * math.sqrt(1.0 - x * x)) / math.pi < q:
            lo = x
        else:
            hi = x
    return 0.5 * (lo + hi)


#: the 10–90 % width of a uniform disk's penumbra across a straight edge, in radii (≈ 1.375): the
#: disk's area beyond a chord is the edge's profile, the same in every direction
DISK_PENUMBRA_WIDTH = _disk_edge_quantile(0.9) - _disk_edge_quantile(0.1)
#: edge directions the light's own penumbra width is averaged over (half a turn: a width is the
#: same for u and −u)
_EDGE_DIRECTIONS = 16


def penumbra_radius(pixels, excess, shape, direction) -> float:
    """The radius (rad) of the uniform disk whose penumbra is as wide as a probe light's own.

    A straight shadow edge far from the receiver, sweeping across a light,
    leaves visible the light's flux on one side of a line through it: the
    penumbra's profile is the cumulative distribution of the flux projected
    on the line's normal, and its 10–90 % width the distance between that
    distribution's 10 % and 90 % quantiles.  The light is the lat-long
    pixels ``pixels`` (flat ids into ``shape`` (H, W)) with the excess
    luminance ``excess`` (k,), each uniform over its pixel (as the probe's
    truth samples it): sub-sampled (up to 8 × 8 points a pixel, weighted by
    sin θ, fewer for lights of many pixels), mapped to the plane about
    ``direction`` by the azimuthal equidistant projection, and the width
    averaged over :data:`_EDGE_DIRECTIONS` edge directions.  The radius is
    that width over :data:`DISK_PENUMBRA_WIDTH`: for a uniform disk it is the
    disk's radius, and a sun smaller than a pixel gets the pixels' footprint.
    Unlike the flux's second moment, it keeps a light two pixels wide and
    one high (a sun on a pixel boundary) as wide as its widest edges are on
    average, where the second moment's disk is narrower than its pixels.
    """
    H, W = shape
    pix = np.asarray(pixels, dtype=np.int64)
    w_pix = np.asarray(excess, dtype=np.float64)
    sub = int(min(8, max(1, math.ceil(32.0 / math.sqrt(max(len(pix), 1))))))
    f = (np.arange(sub) + 0.5) / sub
    r, c = np.divmod(pix, W)
    theta = (np.pi / H) * (r[:, None, None] + f[None, :, None])  # (k, sub, 1)
    phi = (2 * np.pi / W) * (c[:, None, None] + f[None, None, :])  # (k, 1, sub)
    theta, phi = np.broadcast_arrays(theta, phi)
    st = np.sin(theta)
    d = np.stack([st * np.cos(phi), st * np.sin(phi), np.cos(theta)], axis=-1).reshape(-1, 3)
    w = (w_pix[:, None, None] * st).reshape(-1)
    s = np.asarray(direction, dtype=np.float64)
    a = np.array([1.0, 0.0, 0.0]) if abs(s[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    t = np.cross(s, a)
    t /= np.linalg.norm(t)
    b = np.cross(s, t)
    ang = np.arccos(np.clip(d @ s, -1.0, 1.0))
    psi = np.arctan2(d @ b, d @ t)
    xy = np.stack([ang * np.cos(psi), ang * np.sin(psi)], axis=1)
    widths = []
    for k in range(_EDGE_DIRECTIONS):
        al = math.pi * k / _EDGE_DIRECTIONS
        p = xy @ np.array([math.cos(al), math.sin(al)])
        order = np.argsort(p, kind="stable")
        cw = np.cumsum(w[order])
        cw /= cw[-1]
        # the quantiles of the distribution whose mass w sits at the points p (midpoint rule)
        mid = cw - 0.5 * w[order] / w.sum()
        q10, q90 = np.interp([0.1, 0.9], mid, p[order])
        widths.append(q90 - q10)
    return float(np.mean(widths)) / DISK_PENUMBRA_WIDTH


def _cap_radius(solid_angle: float) -> float:
    """Angular radius of the cap of the given solid angle: 2π(1 − cos α) = Ω."""
    return math.acos(max(-1.0, 1.0 - solid_angle / (2 * math.pi)))


def _grow(seed_mask: np.ndarray, allowed: np.ndarray, max_pixels: int) -> tuple[np.ndarray, bool]:
    """The connected part of ``allowed`` (H, W) that contains ``seed_mask``, 8-neighbours, wrapping in φ.

    Grows by dilation; stops (returning False) once it holds more than
    ``max_pixels`` pixels, which keeps a broad region from costing more than
    a compact one would.
    """
    region = seed_mask & allowed
    while True:
        d = region.copy()
        d[1:] |= region[:-1]
        d[:-1] |= region[1:]
        d = d | np.roll(d, 1, axis=1) | np.roll(d, -1, axis=1)
        d &= allowed
        if d.sum() > max_pixels:
            return d, False
        if np.array_equal(d, region):
            return region, True
        region = d


def _image_candidates(image: np.ndarray, n_bands: int, up: str, window: str) -> Candidates:
    """Compact lights of a lat-long probe image (SH frame), brightest first."""
    img = np.asarray(image, dtype=np.float64)
    H, W = img.shape[:2]
    omega = np.broadcast_to(latlong_row_solid_angle(H, W)[:, None], (H, W))
    dirs = latlong_directions(H, W)
    Y = img @ _LUMINANCE
    background = float(np.median(Y))
    floor = COMPACT_CONTRAST * max(background, 1e-12 * max(float(Y.max()), 1e-300))
    taken = np.zeros((H, W), dtype=bool)
    lights, parts, notes, regions = [], [], [], []
    cap_omega = 2 * math.pi * (1 - math.cos(COMPACT_MAX_RADIUS))
    full = project_probe(img, n_bands, up=up, window=window)
    for _ in range(4 * MAX_COMPACT_LIGHTS):
        if len(lights) == MAX_COMPACT_LIGHTS:
            break
        masked = np.where(taken, -np.inf, Y)
        p = np.unravel_index(int(np.argmax(masked)), Y.shape)
        peak = float(Y[p])
        if not peak > floor:
            break
        seed = np.zeros((H, W), dtype=bool)
        seed[p] = True
        # every pixel of the region must fit the compact cap, with a margin for the light's own ring
        max_pixels = int(4 * cap_omega / float(omega[p]) + 16)
        low = Y > background + _EDGE_FRACTION * (peak - background)
        region, closed = _grow(seed, low & ~taken, max_pixels)
        half, _ = _grow(seed, (Y > background + _HALF_FRACTION * (peak - background)) & region, max_pixels)
        taken |= region
        radius = _cap_radius(float(omega[half].sum()))
        if not closed or radius > COMPACT_MAX_RADIUS:
            notes.append(f"a bright region at {np.round(dirs[p], 3).tolist()} is not compact "
                         f"(radius > {math.degrees(COMPACT_MAX_RADIUS):.0f} deg): left in SH")
            continue
        # the local background: the mean of a one-pixel ring around the region
        ring = region.copy()
        ring[1:] |= region[:-1]
        ring[:-1] |= region[1:]
        ring = (ring | np.roll(ring, 1, axis=1) | np.roll(ring, -1, axis=1)) & ~region
        ring_w = omega[ring]
        bg = (img[ring] * ring_w[:, None]).sum(axis=0) / ring_w.sum() if ring.any() else np.zeros(3)
        excess = np.maximum(img[region] - bg[None, :], 0.0)  # (k, 3) the light above its surroundings
        w = omega[region]
        flux = excess * w[:, None]
        centre = (dirs[region] * (flux @ _LUMINANCE)[:, None]).sum(axis=0)
        if not np.linalg.norm(centre) > 0:
            continue
        s = centre / np.linalg.norm(centre)
        E = (flux * np.maximum(dirs[region] @ s, 0.0)[:, None]).sum(axis=0)
        # the disk whose shadow edges are as wide as the light's own (see penumbra_radius): a sun
        # smaller than a pixel gets the footprint of the pixels that hold it, the light the probe
        # actually describes
        radius = penumbra_radius(np.flatnonzero(region), excess @ _LUMINANCE, (H, W), s)
        if radius > COMPACT_MAX_RADIUS:
            notes.append(f"a bright region at {np.round(s, 3).tolist()} is not compact "
                         f"(radius {math.degrees(radius):.1f} > {math.degrees(COMPACT_MAX_RADIUS):.0f} deg): "
                         "left in SH")
            continue
        lights.append(CompactLight(s, radius, E))
        part_img = np.zeros_like(img)
        part_img[region] = excess
        parts.append(project_probe(part_img, n_bands, up=up, window=window))
        regions.append((np.flatnonzero(region), excess))
    return Candidates(tuple(lights), parts, full, "image", notes, regions, (H, W))


def _analytic_candidates(spec: str, n_bands: int, up: str, window: str) -> Candidates:
    """The exact compact parts of an analytic light spec (:func:`prtbake.lighting.parse_light_spec`)."""
    from .resolve import analytic_light, parse_light_spec
    from .sky import DEFAULT_SUN, SKY_DEFAULTS, _softboxes

    name, k = parse_light_spec(spec)
    full = analytic_light(spec, n_bands, up)
    if window not in (None, "none"):
        full = sh.window(full, window)

    def direction(default):
        from ..frames import to_sh_frame

        if "dir" in k:
            d = np.asarray(k["dir"], dtype=np.float64)
            return to_sh_frame(d / np.linalg.norm(d), up)
        if "elev" in k or "az" in k:
            e, a = math.radians(k.get("elev", 90.0)), math.radians(k.get("az", 0.0))
            return np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])
        return np.asarray(default, dtype=np.float64)

    rgb = np.asarray(k.get("rgb", [1.0, 1.0, 1.0]), dtype=np.float64)
    lights, notes = [], []
    if name == "directional":  # exit radiance rgb facing it: E = π rgb
        lights.append(CompactLight(direction([0, 0, 1]), 0.0, math.pi * rgb))
    elif name == "cone":  # uniform radiance rgb in a cap: E = π rgb sin²α
        a = math.radians(k.get("angle", 30.0))
        if a <= COMPACT_MAX_RADIUS:
            lights.append(CompactLight(direction([0, 0, 1]), a, math.pi * rgb * math.sin(a) ** 2))
        else:
            notes.append(f"the cone's radius {math.degrees(a):g} deg is not compact "
                         f"(> {math.degrees(COMPACT_MAX_RADIUS):.0f} deg): left in SH")
    elif name == "sun-sky":  # the sun gives exit radiance sun_rgb facing it: E = π sun_rgb
        sun_rgb = np.asarray(k.get("sun_rgb", SKY_DEFAULTS["sun_rgb"]), dtype=np.float64)
        a = math.radians(k["sun_angle"]) if "sun_angle" in k else SKY_DEFAULTS["sun_half_angle"]
        lights.append(CompactLight(direction(DEFAULT_SUN), a, math.pi * sun_rgb))
    elif name == "studio":
        for d, a, L in _softboxes(None):
            E = math.pi * L * math.sin(a) ** 2
            if a <= COMPACT_MAX_RADIUS:
                lights.append(CompactLight(d, a, E))
            else:
                notes.append(f"a soft box of radius {math.degrees(a):g} deg is not compact: left in SH")
    if name == "directional":
        # the SH form of directional_light is normalised to its band limit (s_n), not E · y(s)
        parts = [full.copy()]
    else:
        parts = [compact_light_coeffs(li, n_bands) for li in lights]
        if window not in (None, "none"):
            parts = [sh.window(p, window) for p in parts]
    order = np.argsort([-float(li.irradiance @ _LUMINANCE) for li in lights], kind="stable")
    return Candidates(tuple(lights[i] for i in order), [parts[i] for i in order], full, "analytic", notes)


def find_compact_lights(lighting, *, window: str = "none") -> Candidates:
    """The compact-light candidates of a :class:`prtbake.lighting.Lighting` (cached on ``lighting.compact``).

    A probe image is searched (regions at least :data:`COMPACT_CONTRAST`
    × the median luminance, within :data:`COMPACT_MAX_RADIUS`); an analytic
    light maps onto its exact parts.  ``window`` is the per-band window the
    SH parts carry (as the lighting's coefficients).
    """
    cached = getattr(lighting, "compact", None)
    if isinstance(cached, Candidates) and cached.full.shape == np.shape(lighting.coeffs) and cached.window == window:
        return cached
    n = math.isqrt(np.shape(lighting.coeffs)[0])
    if lighting.image is not None:
        cand = _image_candidates(lighting.image, n, lighting.up, window)
        cand.full = np.asarray(lighting.coeffs, dtype=np.float64)
    else:
        try:
            cand = _analytic_candidates(lighting.label, n, lighting.up, window)
        except ValueError:  # not an analytic spec (coefficients from elsewhere): nothing to split
            cand = Candidates((), [], np.asarray(lighting.coeffs, dtype=np.float64), "analytic",
                              ["not an analytic light spec: no compact light known"])
        else:
            cand.full = np.asarray(lighting.coeffs, dtype=np.float64)
    cand.window = window
    lighting.compact = cand
    return cand


def _relit_sq(T: np.ndarray, L: np.ndarray) -> float:
    """Mean square relit radiance, normalised as :func:`~prtbake.bake.auto_bands.band_errors` does."""
    if T.ndim == 2:
        return float(((T @ L) ** 2).sum(axis=-1).mean())
    return float((np.einsum("vkc,ck->vk", T, L) ** 2).mean())


def _relit_error(T: np.ndarray, light: np.ndarray, n: int) -> tuple[float, bool]:
    """(RMS relit radiance error beyond the transfer's n bands, absolute; whether the tail was fitted).

    :func:`~prtbake.bake.auto_bands.band_errors` returns it relative to
    √(mean square relit radiance + tail); this undoes that, so that errors of
    different lights can be compared against one scale.
    """
    from ..bake.auto_bands import band_errors

    errs, _, notes = band_errors(T, n, light)
    return float(errs[n - 1]) * math.sqrt(_relit_sq(T, light) + notes["tail_estimate"]), "p" in notes


def split_lighting(lighting, transfer, *, tol: float = 0.05, window: str = "none", visibility=None,
                   normals_sh=None, albedo=None, max_lights: int | None = None) -> LightSplit:
    """Split out the compact lights that SH cannot hold to ``tol`` for this ``transfer``.

    Parameters
    ----------
    lighting : prtbake.lighting.Lighting
        The light (its coefficients at the transfer's bands or more).
    transfer : (v, c) or (v, 3, c) float
        The transfer it will be relit with (SH frame, ρ/π folded in).
    tol : float
        The tolerated relit error, relative (L2 over vertices and channels)
        to the relit radiance of the whole light: ``--bands auto``'s
        light-aware unit.
    window : str
        Window of the SH parts (:data:`prtbake.sh.WINDOWS`).
    visibility : object with ``lookup(direction, radius)``, optional
        With it (and ``normals_sh`` (v, 3), ``albedo`` (v, 3)) the error of
        keeping a light in SH is *measured*: ‖T·L_k − (ρ/π) E_k C V_k‖ over
        vertices and channels, the relit radiance error for the light as
        given against its closed form (:mod:`prtbake.sunlight`).  Without it
        the error is :func:`prtbake.bake.auto_bands.band_errors`' estimate
        of the bands beyond the transfer's (its power-law tail fit), which
        under-estimates a sun's (see docs/sunlight.md); below 5 bands that
        fit is not possible and every candidate is split, since a compact
        light's band energies do not decay and four bands never hold one.

    Candidates are taken out brightest first until what stays in SH meets
    ``tol`` and (measured) makes no more relit values negative than the
    full split does: a light that rings is split whatever its RMS error.  If
    the full light meets both it stays pure SH.
    """
    compressed = not isinstance(transfer, np.ndarray) and hasattr(transfer, "relight")  # prtbake.compress
    T = transfer if compressed else np.asarray(transfer, dtype=np.float64)
    n = math.isqrt(T.shape[-1])
    cand = find_compact_lights(lighting, window=window)
    if max_lights is not None and len(cand.lights) > max_lights:
        cand = Candidates(cand.lights[:max_lights], cand.parts[:max_lights], cand.full, cand.source,
                          cand.notes + [f"only the {max_lights} brightest compact lights considered"],
                          cand.regions[:max_lights], cand.shape, cand.window)
    full = np.zeros((n * n, 3))
    k = min(n * n, cand.full.shape[0])
    full[:k] = cand.full[:k]
    parts = [np.pad(p[:k], ((0, n * n - k), (0, 0))) for p in cand.parts]
    relit = (lambda L: T @ L) if T.ndim == 2 else (lambda L: np.einsum("vkc,ck->vk", T, L))  # noqa: E731
    if compressed:
        relit = lambda L: np.asarray(T.relight(L, on_mismatch="ignore"), dtype=np.float64)  # noqa: E731
    errors = {}
    notes_ring = False
    chosen = 0
    measured = visibility is not None and bool(cand.lights)
    fitted = True
    if measured:
        from ..sunlight import light_radiance

        rho_pi = np.asarray(albedo, dtype=np.float64) / math.pi
        nrm = np.asarray(normals_sh, dtype=np.float64)
        # each light's SH error: its SH form relit minus its closed form
        miss = []
        exact_sum = np.zeros_like(rho_pi)
        for li, part in zip(cand.lights, parts):
            exact = light_radiance(nrm, rho_pi, li, li.direction, visibility)
            exact_sum += exact
            miss.append(relit(part) - exact)
        split_all = relit(full - sum(parts)) + exact_sum
        scale = max(math.sqrt(float(np.mean(split_all ** 2))), 1e-300)
        negative_all = int(np.count_nonzero(split_all < 0))
        for j in range(len(cand.lights) + 1):
            kept = sum(miss[j:]) if j < len(miss) else np.zeros_like(rho_pi)
            e = math.sqrt(float(np.mean(kept ** 2))) / scale
            # ringing: a light kept in SH must not drive more relit values negative than the split does
            rings = int(np.count_nonzero(split_all + kept < 0)) > negative_all
            errors["full" if j == 0 else f"without {j}"] = e
            chosen = j
            if e <= tol and not rings:
                break
            if rings:
                notes_ring = True
    else:
        if compressed:  # the band-error estimate reads the transfer's coefficients themselves
            T = np.asarray(T.decompress(), dtype=np.float64)
        err_full, fitted = _relit_error(T, full, n)
        scale = max(math.sqrt(_relit_sq(T, full)), 1e-300)
        errors["full"] = err_full / scale
        if cand.lights and not fitted:
            chosen = len(cand.lights)
        elif cand.lights and err_full / scale > tol:
            for j in range(1, len(cand.lights) + 1):
                e, _ = _relit_error(T, full - sum(parts[:j]), n)
                errors[f"without {j}"] = e / scale
                chosen = j
                if e / scale <= tol:
                    break
    lights = tuple(cand.lights[:chosen])
    residual = full - sum(parts[:chosen]) if chosen else full
    how = ("measured: |T.L_k - closed form| over vertices and channels, relative to the relit radiance" if measured
           else "estimated: relit truncation error beyond the transfer's bands (band_errors, power-law tail)")
    meta = {"tol": tol, "candidates": len(cand.lights), "split": len(lights), "source": cand.source,
            "relit_error": {k_: round(v, 6) for k_, v in errors.items()}, "measure": how,
            "notes": list(cand.notes), "lights": [li.as_meta() for li in lights]}
    if notes_ring:
        meta["notes"].append("kept in SH, a compact light made relit radiance negative (ringing): split")
    if lights:
        what = (f"SH alone: relit error {errors['full']:.3f}, tol {tol:g}"
                + ("; it rings (negative radiance)" if notes_ring else "") if fitted
                else f"{n} bands: too few to fit the tail, and a compact light never fits them")
        msg = (f"light split: {len(lights)} compact light(s) out of SH ("
               + ", ".join(f"radius {math.degrees(li.radius):.2f} deg" for li in lights) + f"; {what})")
    elif cand.lights:
        msg = (f"light stays pure SH: relit error {errors.get('full', 0.0):.4f} <= tol {tol:g} with its "
               f"compact light(s) in SH")
    else:
        msg = "light stays pure SH: no compact light in it"
    return LightSplit(lights, residual, meta, msg)


def lights_meta(split: LightSplit) -> list:
    """``meta["lights"]`` of a transfer baked with ``--probe``: one dict per split light."""
    return [li.as_meta() for li in split.lights]
