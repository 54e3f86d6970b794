"""The glossy specular from a prefiltered environment, with occlusion from the transfer matrix.

The SH-only route (:func:`prtbake.glossy.specular_radiance`) convolves the
band-limited incident radiance L_in = M (D L) with the band-limited lobe; a
lobe of roughness 0.4 sees detail that 5 bands cannot hold.  This module
splits the specular of the model of :mod:`prtbake.glossy` (no Fresnel
variation, the lobe p_α about the reflected view direction r, incident
radiance V·L above the shading plane) into the part an unoccluded point
sees, computed without SH, and the part occlusion takes away, in SH:

    L_s / F0 = S(r, n) + Σ_lm ĝ_l y_lm(r) [M (D L) − U(n) (D L)]_lm      (difference)
    L_s / F0 = S(r, n) · clip(Σ ĝ y(r)·M (D L) / Σ ĝ y(r)·U(n) (D L), 0, 1) (ratio)

* S(r, n) = ∫ L(R⁻¹ω) p_α(ω·r) [n·ω > 0] dω, the specular of the same
  point with V = 1: the probe prefiltered with the lobe, P(R⁻¹ r)
  (:class:`PrefilteredProbe`, computed once per probe and roughness, looked
  up at the reflected direction turned back by the light's rotation R:
  rotating the probe is rotating the lookup), less the part of the lobe
  below the shading plane (:func:`horizon_cut`, a sum over a coarse copy of
  the probe).
* U(n) = ∫_{n·ω>0} y_i y_j dω, the transfer matrix of a point open over its
  whole hemisphere, so M − U is the SH of −(1 − V)[n·ω > 0]: the difference
  form is exact where V = 1 (M = U at a fully open vertex, which the bake's
  control variate makes exact) and band-limited only in the occluded part.
  (U L per vertex: :func:`unshadowed_incident`, exact by the Gaunt
  coefficients of the hemisphere's indicator.)  The ratio form scales S by
  the band-limited fraction of the lobe's light that is not occluded,
  clipped to [0, 1] since visibility cannot add light.
"""

from __future__ import annotations

import math

import numpy as np

from . import sh
from .glossy import Material, legendre_table, lobe_gains, reflection_lobe
from .lighting.geometry import latlong_directions, latlong_pixel, latlong_row_solid_angle, latlong_theta

__all__ = ["ROUTES", "CUT_ROWS", "PrefilteredProbe", "GlossyEnvironment", "glossy_environment", "table_height",
           "cut_rows", "block_mean", "hemisphere_coeffs", "unshadowed_incident", "horizon_cut", "environment_cut",
           "specular_environment"]

#: how render_glossy evaluates the specular: the prefiltered environment with the ratio (the better in the
#: glossy study, docs/glossy.md) or the difference form of occlusion, or the SH-only zonal convolution of L_in
ROUTES = ("ratio", "difference", "sh")
#: smallest table (rows); the lobe of roughness 1 is uniform, its prefiltered probe a constant
MIN_ROWS = 32
#: fewest and most rows of the probe the below-horizon part of the lobe is summed over (:func:`cut_rows`)
CUT_ROWS = (32, 64)


def _rows_dividing(probe_rows: int, want: int) -> int:
    """The fewest rows ≥ ``want`` (or all of them) that a whole number of the probe's rows make up."""
    for f in range(max(1, probe_rows // max(1, want)), 0, -1):
        if probe_rows % f == 0:
            return probe_rows // f
    return probe_rows


def table_height(alpha: float, probe_rows: int) -> int:
    """Rows of the prefiltered table (and of the probe it sums): a pixel ≤ α/4 radians, at least :data:`MIN_ROWS`.

    The lobe's mirror directions lie within about 2α of r (θ = 2θ_h, tan θ_h
    ~ α), so α/4 puts several pixels across its core.  The power of two
    that reaches it, or the next finer height that whole blocks of the
    probe's rows make (all of them where none does), never more than the
    probe has.
    """
    want = max(MIN_ROWS, 1 << math.ceil(math.log2(4.0 * math.pi / alpha)))
    return _rows_dividing(int(probe_rows), want)


def cut_rows(alpha: float, probe_rows: int) -> int:
    """Rows of the coarse probe :func:`horizon_cut` sums over: a pixel ≤ α/2 radians, within :data:`CUT_ROWS`
    (as :func:`table_height` fits them to the probe; the cost is m × 2 rows² per image, and the cut is a smooth,
    partial part of the lobe)."""
    want = min(max(1 << math.ceil(math.log2(2.0 * math.pi / alpha)), CUT_ROWS[0]), CUT_ROWS[1])
    return _rows_dividing(int(probe_rows), want)


def block_mean(image: np.ndarray, rows: int) -> np.ndarray:
    """(rows, 2 rows, 3) solid-angle-weighted block means of a lat-long image (H, 2H, 3) whose height ``rows``
    divides (the image itself when rows = H)."""
    H, W = image.shape[:2]
    f = H // rows
    if f <= 1:
        return image
    w = latlong_row_solid_angle(H, W)[:, None, None]
    num = (image * w).reshape(rows, f, W // f, f, 3).sum(axis=(1, 3))
    den = w.reshape(rows, f, 1, 1).sum(axis=1) * f
    return num / den


def _lookup(table: np.ndarray, dirs_sh) -> np.ndarray:
    """(m, 3) bilinear lookup of a lat-long table between pixel centres (φ wraps, θ clamps at the poles)."""
    h, w = table.shape[:2]
    r, c = latlong_pixel(dirs_sh, h, w)
    r = np.clip(r, 0.0, h - 1.0)
    r0 = np.minimum(np.floor(r).astype(np.int64), h - 2) if h > 1 else np.zeros(len(r), np.int64)
    fr = (r - r0)[:, None]
    c0f = np.floor(c)
    fc = (c - c0f)[:, None]
    c0 = np.mod(c0f.astype(np.int64), w)
    c1 = np.mod(c0 + 1, w)
    r1 = np.minimum(r0 + 1, h - 1)
    return ((1 - fr) * ((1 - fc) * table[r0, c0] + fc * table[r0, c1])
            + fr * ((1 - fc) * table[r1, c0] + fc * table[r1, c1]))


class PrefilteredProbe:
    """The probe convolved with the reflection lobe p_α: P(r) = ∫ L(ω) p_α(ω·r) dω on a lat-long grid.

    Parameters
    ----------
    image : (H, W, 3) float
        Lat-long probe in the SH frame (linear radiance, ``docs/conventions.md``), W = 2H.
    roughness : float in (0, 1]

    The probe is block-averaged to :func:`table_height` rows (solid-angle
    weights) and the table has the same pixel centres, so along φ the sum
    over the probe's pixels is a circular convolution: one FFT per probe row
    and per table row.  Each table row's kernel is divided by its own sum
    over the sphere, so a constant probe gives exactly that constant (the
    lobe integrates to 1) at every resolution.  Memory is O(rows × cols) per
    table row; time O(rows² cols log cols).
    """

    def __init__(self, image, roughness: float):
        img = np.asarray(image, dtype=np.float64)
        if img.ndim != 3 or img.shape[2] != 3 or img.shape[1] != 2 * img.shape[0]:
            raise ValueError(f"probe image must be a 2:1 lat-long (H, 2H, 3), got {img.shape}")
        alpha = Material(roughness).alpha
        self.roughness, self.alpha = float(roughness), alpha
        probe = block_mean(img, table_height(alpha, img.shape[0]))
        h, w = probe.shape[:2]
        theta = latlong_theta(h)
        dw = latlong_row_solid_angle(h, w)
        Lf = np.fft.rfft(probe * dw[:, None, None], axis=1)  # (h, w/2+1, 3)
        dphi = 2 * np.pi * np.arange(w) / w
        st, ct = np.sin(theta), np.cos(theta)
        cos_dphi = np.cos(dphi)
        table = np.zeros((h, w, 3))
        # mirrored about the equator (θ → π − θ for the row and every probe row), row h − 1 − i's kernel is row
        # i's with the probe's rows reversed: one lobe and one FFT of it serve both rows
        for i in range((h + 1) // 2):
            K = reflection_lobe(ct[i] * ct[:, None] + st[i] * st[:, None] * cos_dphi[None, :], alpha)  # (h, w)
            Kf = np.fft.rfft(K, axis=1)
            rows_of = (i,) if h - 1 - i == i else (i, h - 1 - i)
            for j, Kj, Kjf in zip(rows_of, (K, K[::-1]), (Kf, Kf[::-1])):
                norm = float((Kj.sum(axis=1) * dw).sum())
                table[j] = np.fft.irfft(np.einsum("tf,tfk->fk", Kjf, Lf), n=w, axis=0) / norm
        self.table = np.maximum(table, 0.0)

    def lookup(self, dirs_sh) -> np.ndarray:
        """(m, 3) P at unit SH-frame directions (m, 3) (probe frame: turn by R⁻¹ first)."""
        return _lookup(self.table, np.asarray(dirs_sh, dtype=np.float64))


def horizon_cut(cut_probe, refl, normals, alpha: float, block: int = 64) -> np.ndarray:
    """(m, 3) ∫ L(ω) p_α(ω·r) [n·ω < 0] dω: the part of the lobe's light from below the shading plane.

    ``cut_probe`` (h, 2h, 3) the probe block-averaged to :func:`cut_rows`
    rows; ``refl``, ``normals`` (m, 3) unit, in the probe's frame (turned by
    R⁻¹).  A sum over the coarse probe's pixels, each weighed by the share
    of it below the plane (linear in its height over the plane across one
    pixel, so the cut does not alias on the pixel grid).  At pixels of
    α/2 or finer the lobe is smooth across a pixel: against the hard step
    summed over 256 rows of Grace, the RMS error over random views is 0.7 %
    of the whole specular at roughness 0.4 (64 rows), 0.7 % at 0.7 and
    0.5 % at 1 (32 rows) (docs/glossy.md).  In float32 (its
    rounding, ~1e-6 of the sum, is far below that); O(m · h²) time,
    O(block · h²) memory.

    The pixels go in blocks of ``block`` whose normals lie close together
    (sorted by the normal's cell on a 16 × 32 lat-long grid), so that each
    block's (block, 2h²) arrays stay in cache and the probe pixels above the
    plane of every normal in the block (about half of them) are skipped: a
    pixel is kept where the block's normal cone (its mean normal c and
    angular radius ρ) can put it less than the ramp's half width above some
    plane, angle(c, ω) > π/2 − ρ − (ramp) less a margin; a skipped pixel's
    weight is exactly 0, so skipping changes only the order of the float32
    sums.  The three-term dot products are written out elementwise: numpy's
    matmul with an inner size of 3 is several times slower than the
    broadcast multiply-adds.
    """
    img = np.asarray(cut_probe, dtype=np.float64)
    h, w = img.shape[:2]
    D = latlong_directions(h, w).reshape(-1, 3).T.astype(np.float32)
    Lw = (img.reshape(-1, 3) * np.repeat(latlong_row_solid_angle(h, w), w)[:, None]).astype(np.float32)
    ramp = 2.0 * np.sin(0.5 * np.pi / h)  # a pixel's height over the plane: the ramp runs over ±ramp/2
    half = np.float32(0.5)
    a2 = np.float32(alpha * alpha)
    # p_α(c) = α² / (4π ((α² − 1) cos²(θ/2) + 1)²), cos²(θ/2) = (1 + c)/2, as glossy.reflection_lobe:
    # the denominator's root is k1 (r·ω) + k0; r carries k1 and n carries −1/ramp, so each is one pass
    k1 = half * (a2 - np.float32(1.0))
    k0 = k1 + np.float32(1.0)
    r64 = np.asarray(refl, dtype=np.float64)
    n64 = np.asarray(normals, dtype=np.float64)
    rk = (r64 * float(k1)).astype(np.float32)
    nk = (n64 * (-1.0 / ramp)).astype(np.float32)
    cr, cc = latlong_pixel(n64, 16, 32)
    order = np.argsort(np.floor(cr).astype(np.int64) * 32 + np.floor(cc).astype(np.int64), kind="stable")
    Dt = D.T.astype(np.float64)
    out = np.zeros((len(r64), 3))
    for s in range(0, len(r64), block):
        idx = order[s:s + block]
        c = n64[idx].sum(axis=0)
        cn = float(np.linalg.norm(c))
        if cn > 1e-6:
            c /= cn
            rho = float(np.arccos(np.clip(np.min(n64[idx] @ c), -1.0, 1.0)))
            # kept: the pixel's height over the plane of some normal in the cone can be below ramp/2
            # (the margin, 1e-3 rad, covers the float32 rounding of the ramp's argument, ~1e-6)
            ang = np.arccos(np.clip(Dt @ c, -1.0, 1.0))
            keep = np.flatnonzero(ang > 0.5 * np.pi - rho - np.arcsin(min(1.0, 0.5 * ramp)) - 1e-3)
        else:
            keep = np.arange(D.shape[1])
        Dk = D[:, keep]
        nb, rb = nk[idx], rk[idx]
        below = np.multiply(nb[:, 0:1], Dk[0])
        below += nb[:, 1:2] * Dk[1]
        below += nb[:, 2:3] * Dk[2]
        below += half
        np.clip(below, 0.0, 1.0, out=below)
        q = np.multiply(rb[:, 0:1], Dk[0])
        q += rb[:, 1:2] * Dk[1]
        q += rb[:, 2:3] * Dk[2]
        q += k0
        np.square(q, out=q)
        np.divide(below, q, out=below)
        out[idx] = below @ Lw[keep]
    return out * (float(a2) / (4.0 * np.pi))


def hemisphere_coeffs(normals_sh, n_bands: int) -> np.ndarray:
    """(v, n_bands²) SH coefficients of the indicator [n·ω > 0] about each unit normal (SH frame).

    Zonal about n: H_lm = 2π (∫_0^1 P_l(t) dt) y_lm(n) (B.13's rotation of a
    zonal function), the integral exact by Gauss–Legendre.
    """
    nb = int(n_bands)
    x, w = np.polynomial.legendre.leggauss(nb + 1)
    zl = 2 * np.pi * (legendre_table(0.5 * (x + 1.0), nb) @ (0.5 * w))
    Y = sh.eval_sh(np.asarray(normals_sh, dtype=np.float64), nb, n_threads=1)
    return Y * np.repeat(zl, 2 * np.arange(nb) + 1)[None, :]


def unshadowed_incident(normals_sh, light, n_bands: int) -> np.ndarray:
    """(v, c, 3) U(n) L: the incident radiance of a point open over its hemisphere, projected to n_bands.

    U(n)_ij = ∫_{n·ω>0} y_i y_j = Σ_k H_k(n) C_ijk with the hemisphere's
    coefficients to 2n − 1 bands (y_i y_j has no higher band, so this is
    exact): (U L)_i = Σ_k H_k T_ki, T_ki = Σ_j C_ijk L_j formed once.
    """
    from .product import gaunt

    n = int(n_bands)
    c = n * n
    L = np.asarray(light, dtype=np.float64)[:c]
    nk = 2 * n - 1
    g = gaunt(n, n, nk)
    T = np.zeros((nk * nk, c, 3))
    np.add.at(T, (g.k, g.i), g.value[:, None] * L[g.j])
    Hc = hemisphere_coeffs(normals_sh, nk)
    return np.einsum("vk,kcj->vcj", Hc, T)


class GlossyEnvironment:
    """What the prefiltered routes need for one probe, roughness and light turn (:func:`glossy_environment`)."""

    def __init__(self, prefiltered: PrefilteredProbe, cut_probe: np.ndarray, light: np.ndarray, rotation):
        self.prefiltered = prefiltered
        self.cut_probe = cut_probe  # (h, 2h, 3) block means of the probe (cut_rows), for horizon_cut
        self.light = light  # (c, 3) SH-frame light after the turn, as relight_glossy applies it
        self.rotation = None if rotation is None else np.asarray(rotation, dtype=np.float64)


def glossy_environment(image, roughness: float, light_coeffs, rotation=None, *, prefiltered=None) -> GlossyEnvironment:
    """The prefiltered probe and filtered copies of ``image`` ((H, 2H, 3), SH frame) for one roughness, and the
    SH light (c', 3) turned by ``rotation`` ((3, 3) SH frame or None) as :func:`prtbake.glossyrender.relight_glossy`
    turns it.  ``prefiltered`` reuses a :class:`PrefilteredProbe` of the same image and roughness (a new turn
    of the light needs no new table)."""
    from .relight import rotate_light

    pf = prefiltered if prefiltered is not None else PrefilteredProbe(image, roughness)
    if abs(pf.roughness - float(roughness)) > 0:
        raise ValueError(f"prefiltered probe is for roughness {pf.roughness:g}, not {roughness:g}")
    L = np.asarray(light_coeffs, dtype=np.float64)
    if rotation is not None:
        L = rotate_light(L, rotation)
    img = np.asarray(image, dtype=np.float64)
    return GlossyEnvironment(pf, block_mean(img, cut_rows(pf.alpha, img.shape[0])), L, rotation)


def environment_cut(env: GlossyEnvironment, refl_sh, normals_sh) -> np.ndarray:
    """(m, 3) :func:`horizon_cut` of ``env``'s probe at SH-frame reflections and normals (m, 3), turned by R⁻¹."""
    r = np.asarray(refl_sh, dtype=np.float64)
    nrm = np.asarray(normals_sh, dtype=np.float64)
    rr, nr = (r, nrm) if env.rotation is None else (r @ env.rotation, nrm @ env.rotation)
    return horizon_cut(env.cut_probe, rr, nr, env.prefiltered.alpha)


def specular_environment(env: GlossyEnvironment, L_in, UL, refl_sh, normals_sh, f0, n_bands: int,
                         route: str = "ratio", cut=None) -> np.ndarray:
    """(m, 3) the specular of the module docstring's ``route`` at m pixels.

    ``L_in`` and ``UL`` (m, c, 3) the interpolated M (D L) and U(n) (D L);
    ``refl_sh``, ``normals_sh`` (m, 3) unit, SH frame; ``f0`` (m, 3).
    ``cut`` (m, 3) the below-plane part where the caller has it (interpolated
    from the vertices, :func:`prtbake.glossyrender.render_glossy`), else
    :func:`environment_cut` at the pixels.
    """
    if route not in ROUTES[:2]:
        raise ValueError(f"route must be one of {ROUTES[:2]}, got {route!r}")
    r = np.asarray(refl_sh, dtype=np.float64)
    nrm = np.asarray(normals_sh, dtype=np.float64)
    # the light turned by R is the probe read at R⁻¹ω: turn the lookups, not the probe (row-wise x @ R = R⁻¹ x)
    rr = r if env.rotation is None else r @ env.rotation
    S = env.prefiltered.lookup(rr) - (environment_cut(env, r, nrm) if cut is None else np.asarray(cut))
    S = np.maximum(S, 0.0)
    n = int(n_bands)
    g = np.repeat(lobe_gains(n, env.prefiltered.roughness), 2 * np.arange(n) + 1)
    y = sh.eval_sh(r, n, n_threads=1) * g[None, :]
    shadowed = np.einsum("mc,mck->mk", y, np.asarray(L_in, dtype=np.float64))
    open_ = np.einsum("mc,mck->mk", y, np.asarray(UL, dtype=np.float64))
    if route == "difference":
        spec = S + shadowed - open_
    else:
        with np.errstate(divide="ignore", invalid="ignore"):
            frac = np.where(open_ > 0, shadowed / open_, 1.0)
        spec = S * np.clip(frac, 0.0, 1.0)
    return np.maximum(spec, 0.0) * np.asarray(f0, dtype=np.float64)
