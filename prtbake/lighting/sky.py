"""Sun and sky, and the studio: analytic coefficients and the matching procedural lat-long images.

:func:`sun_and_sky` / :func:`studio_light` give the closed-form SH
coefficients; :func:`procedural_sky` / :func:`procedural_studio` draw the
same models as images, each pixel the model's average over its solid angle,
so projecting the image reproduces the coefficients up to the pixel grid's
quadrature error.
"""

from __future__ import annotations

import math

import numpy as np

from .. import sh
from ..validate import check_bands
from .analytic import cap_zonal, cone_light, constant_light, int_legendre, int_t_legendre, zonal_norm
from .checks import check_angle, check_direction, check_rgb
from .geometry import check_probe_size, latlong_directions, latlong_theta_edges

__all__ = ["DEFAULT_SUN", "SKY_DEFAULTS", "sun_and_sky", "procedural_sky", "STUDIO_SOFTBOXES", "studio_light",
           "procedural_studio"]

#: Default sun direction (SH frame): 35° above the horizon, azimuth φ = 225°
#: (left of the lat-long image centre, which looks along φ = 180°).
DEFAULT_SUN = (
    math.cos(math.radians(35)) * math.cos(math.radians(225)),
    math.cos(math.radians(35)) * math.sin(math.radians(225)),
    math.sin(math.radians(35)),
)
#: Default parameters of :func:`sun_and_sky` / :func:`procedural_sky` (linear RGB; radians).
SKY_DEFAULTS = dict(
    sun_rgb=(3.0, 2.8, 2.5),
    sun_half_angle=math.radians(0.2665),  # the real sun's angular radius
    zenith_rgb=(0.25, 0.45, 0.9),
    horizon_rgb=(0.8, 0.85, 0.95),
    ground_rgb=(0.25, 0.23, 0.2),
)


def _sky_zonal(n, zenith, horizon, ground) -> np.ndarray:
    """(n, 3) zonal coefficients about +z_sh of the sky/ground model."""
    F0 = int_legendre(0.0, n)          # ∫_0^1 P_l
    G0 = int_t_legendre(0.0, n)        # ∫_0^1 t P_l
    Fm = -F0.copy()                     # ∫_{-1}^0 P_l = ∫_{-1}^1 P_l − ∫_0^1 P_l
    Fm[0] += 2.0
    k = zonal_norm(n)[:, None]
    return k * (horizon[None, :] * F0[:, None] + (zenith - horizon)[None, :] * G0[:, None]
                + ground[None, :] * Fm[:, None])


def _irradiance_radiance(rgb, half_angle, name):
    """Radiance L of a cap whose light gives a white surface facing it exit radiance rgb: L = rgb / sin²α."""
    a = check_angle(half_angle, name, hi=math.pi / 2)
    return check_rgb(rgb, name.replace("half_angle", "rgb")) / math.sin(a) ** 2, a


def _sky_params(kw):
    unknown = set(kw) - set(SKY_DEFAULTS)
    if unknown:
        raise TypeError(f"unknown sky parameter(s): {', '.join(sorted(unknown))}")
    p = {**SKY_DEFAULTS, **kw}
    L_sun, a = _irradiance_radiance(p["sun_rgb"], p["sun_half_angle"], "sun_half_angle")
    return (L_sun, a, check_rgb(p["zenith_rgb"], "zenith_rgb"), check_rgb(p["horizon_rgb"], "horizon_rgb"),
            check_rgb(p["ground_rgb"], "ground_rgb"))


def sun_and_sky(sun_direction, n_bands: int, **params) -> np.ndarray:
    """(c, 3) coefficients of a simple sky: a sky/ground gradient plus a sun disk.

    The model (SH frame, z = cos θ is the height above the horizon):

    * sky, z ≥ 0: L = horizon_rgb + (zenith_rgb − horizon_rgb) · z (linear in z);
    * ground, z < 0: L = ground_rgb;
    * plus a sun disk (added on top, wherever it is): a cone of half-angle
      ``sun_half_angle`` (default 0.2665°, the real sun) about
      ``sun_direction`` with radiance sun_rgb / sin²(sun_half_angle), so that
      the sun alone gives a white diffuse surface facing it exit radiance
      ``sun_rgb`` (before band limiting).

    Every part is zonal, so the coefficients are closed form (integrals of
    Legendre polynomials, :func:`cap_zonal`), no quadrature or sampling.
    Defaults: sun_rgb (3.0, 2.8, 2.5), zenith_rgb (0.25, 0.45, 0.9),
    horizon_rgb (0.8, 0.85, 0.95), ground_rgb (0.25, 0.23, 0.2), all linear.
    :func:`procedural_sky` draws the same model as a lat-long image.
    """
    n = check_bands(n_bands)
    d = check_direction(sun_direction, "sun_direction")
    L_sun, a, zen, hor, gnd = _sky_params(params)
    out = np.zeros((n * n, 3))
    l = np.arange(n)
    out[l * (l + 1)] = _sky_zonal(n, zen, hor, gnd)  # zonal about the pole +z: only m = 0
    out += sh.rotate_zonal(cap_zonal(a, n), d)[:, None] * L_sun[None, :]
    return out


#: Default soft boxes of :func:`procedural_studio` / :func:`studio_light`:
#: (direction in the SH frame as (azimuth φ°, elevation°), half-angle°, rgb),
#: rgb being the exit radiance the box alone gives a white diffuse surface
#: facing it (the box radiance is rgb / sin²(half-angle)).  Key light up and
#: left of the lat-long image centre (φ = 180°), a larger dim fill on the
#: other side, a small bright rim light behind and above.
STUDIO_SOFTBOXES = (
    ((215.0, 30.0), 15.0, (2.0, 1.9, 1.75)),
    ((120.0, 10.0), 25.0, (0.5, 0.55, 0.6)),
    ((10.0, 55.0), 8.0, (1.2, 1.2, 1.2)),
)
_STUDIO_BACKGROUND = (0.03, 0.03, 0.03)


def _softboxes(softboxes):
    boxes = STUDIO_SOFTBOXES if softboxes is None else softboxes
    out = []
    for k, box in enumerate(boxes):
        try:
            (az, el), half_deg, rgb = box
        except (TypeError, ValueError) as exc:
            raise ValueError(f"softboxes[{k}] must be ((azimuth_deg, elevation_deg), half_angle_deg, rgb)") from exc
        az, el = math.radians(float(az)), math.radians(float(el))
        d = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
        L, a = _irradiance_radiance(rgb, math.radians(float(half_deg)), f"softboxes[{k}] half_angle")
        out.append((d, a, L))
    return out


def studio_light(n_bands: int, softboxes=None, background_rgb=_STUDIO_BACKGROUND) -> np.ndarray:
    """(c, 3) coefficients of the studio of :func:`procedural_studio`, closed form.

    A uniform ``background_rgb`` (a constant light) plus round soft boxes
    (uniform caps, :func:`cone_light`); ``softboxes`` as
    :data:`STUDIO_SOFTBOXES`.
    """
    n = check_bands(n_bands)
    out = constant_light(background_rgb, n)
    for d, a, L in _softboxes(softboxes):
        out += cone_light(d, a, L, n)
    return out


def _cap_coverage(H, W, d, a):
    """(H, W) fraction of each lat-long pixel's solid angle inside the cap (d, a).

    Pixels whose centre is more than δ = π/(2H) + π/W (a bound on the angle
    from a pixel's centre to its corners) inside/outside the cap edge are 1/0;
    the rest are sub-sampled s × s uniformly in (cos θ, φ), i.e. uniformly in
    solid angle, with s ≥ 16 and fine enough for 32 sub-samples across the
    cap's radius (at most 256).
    """
    dirs = latlong_directions(H, W)
    cosb = np.clip(dirs @ d, -1.0, 1.0)
    beta = np.arccos(cosb)
    delta = np.pi / (2 * H) + np.pi / W
    cov = (beta <= a - delta).astype(np.float64)
    edge = np.argwhere(np.abs(beta - a) < delta)
    if len(edge):
        pix = max(np.pi / H, 2 * np.pi / W)
        s = int(min(256, max(16, math.ceil(pix / (a / 32)))))
        t = (np.arange(s) + 0.5) / s
        te = latlong_theta_edges(H)
        r, c = edge[:, 0], edge[:, 1]
        z0, z1 = np.cos(te[r]), np.cos(te[r + 1])
        zs = z0[:, None] + (z1 - z0)[:, None] * t[None, :]                # (k, s)
        ps = 2 * np.pi * (c[:, None] + t[None, :]) / W                    # (k, s)
        rs = np.sqrt(np.maximum(0.0, 1 - zs * zs))
        # dot of sub-sample (rs cos ps, rs sin ps, zs) with d, over the s × s grid
        dot = rs[:, :, None] * (d[0] * np.cos(ps)[:, None, :] + d[1] * np.sin(ps)[:, None, :]) \
            + d[2] * zs[:, :, None]
        cov[r, c] = (dot >= math.cos(a)).mean(axis=(1, 2))
    return cov


def _sky_rows(H, zen, hor, gnd):
    """(H, 3) exact average of the sky/ground gradient over each lat-long row (dΩ ∝ dz)."""
    te = latlong_theta_edges(H)
    ztop, zbot = np.cos(te[:-1]), np.cos(te[1:])
    a, b = np.maximum(zbot, 0.0), np.maximum(ztop, 0.0)  # sky part [a, b] ⊂ [0, 1]
    sky = hor[None, :] * (b - a)[:, None] + (zen - hor)[None, :] * (0.5 * (b * b - a * a))[:, None]
    ground = gnd[None, :] * (np.minimum(ztop, 0.0) - np.minimum(zbot, 0.0))[:, None]
    return (sky + ground) / (ztop - zbot)[:, None]


def procedural_sky(H: int, W: int, sun_direction=DEFAULT_SUN, **params) -> np.ndarray:
    """(H, W, 3) float32 lat-long image of the :func:`sun_and_sky` model.

    Each pixel holds the model's average over the pixel (the gradient exactly,
    the sun disk by its covered fraction), so projecting the image with
    :func:`project_probe` reproduces :func:`sun_and_sky` up to the pixel
    grid's quadrature error.  Deterministic; nothing is read or downloaded.
    """
    H, W = check_probe_size(H, W, "latlong")
    d = check_direction(sun_direction, "sun_direction")
    L_sun, a, zen, hor, gnd = _sky_params(params)
    img = np.repeat(_sky_rows(H, zen, hor, gnd)[:, None, :], W, axis=1)
    img += _cap_coverage(H, W, d, a)[..., None] * L_sun[None, None, :]
    return img.astype(np.float32)


def procedural_studio(H: int, W: int, softboxes=None, background_rgb=_STUDIO_BACKGROUND) -> np.ndarray:
    """(H, W, 3) float32 lat-long image of a studio: dim background + round soft boxes.

    The image of :func:`studio_light` (same parameters), each pixel the
    average over its solid angle.  Deterministic; nothing is downloaded.
    """
    H, W = check_probe_size(H, W, "latlong")
    img = np.zeros((H, W, 3)) + check_rgb(background_rgb, "background_rgb")[None, None, :]
    for d, a, L in _softboxes(softboxes):
        img += _cap_coverage(H, W, d, a)[..., None] * L[None, None, :]
    return img.astype(np.float32)
