"""Geometry of the two internal probe layouts: pixel ↔ direction maps and solid angles, written once.

Everything that turns a lat-long or angular-map pixel into a direction (or
back), or weighs a pixel by its solid angle — the projection, the sky
images, the render background, the ground-truth sampler, the angular →
lat-long resampling of the resolver — calls this module.

Internal probe layouts (pinned by ``docs/probe-mapping.png`` and ``docs/probes.md``)
--------------------------------------------------------------------------------------
Every probe is turned into one of two layouts when it is read (an exact pixel
permutation, :mod:`prtbake.lighting.conventions`), so everything downstream — projection,
the render background, the viewer, the ground truth — has one code path.

``"latlong"`` (2:1)
    Row 0 is the top edge.  Pixel (r, c) of an H × W image is centred on
    θ = π(r+½)/H, φ = 2π(c+½)/W, direction (sinθ cosφ, sinθ sinφ, cosθ) in the
    SH frame (appendix B.2; pbrt-v2's layout).  Row r covers the exact solid
    angle (2π/W)(cos θ_r − cos θ_{r+1}), θ_r = πr/H.
``"angular"`` (square; Debevec's angular map / "light probe" layout)
    With u = 2(c+½)/W − 1 (right +), v = 1 − 2(r+½)/H (up +), ρ = √(u²+v²)
    and α = πρ, the pixel looks along d = (−u sinα/ρ, v sinα/ρ, −cosα) in the
    probe's own frame (x, y = up, z): the centre looks forward (−z), the rim
    backward (+z).  That is Debevec's "rotate (0,0,−1) by φ = πρ about y (up),
    then by θ = atan2(v, u) about −z (forward)".  A pixel covers
    ``(2/W)(2/H) · π sin(πρ)/ρ`` steradians (the Jacobian of the map at the
    pixel centre; 0 outside the disc ρ < 1).
"""

from __future__ import annotations

import numpy as np

from ..frames import P_Y_UP

__all__ = ["LAYOUTS", "check_layout", "check_probe_size", "latlong_theta_edges", "latlong_theta", "latlong_phi",
           "latlong_directions", "latlong_row_solid_angle", "latlong_cell_solid_angle", "latlong_pixel",
           "latlong_nearest_pixel", "latlong_lookup", "angular_rows", "angular_to_latlong"]

LAYOUTS = ("latlong", "angular")


def check_layout(layout) -> str:
    """Validate a layout name (one of :data:`LAYOUTS`)."""
    if layout not in LAYOUTS:
        raise ValueError(f"layout must be one of {LAYOUTS}, got {layout!r}")
    return layout


def check_probe_size(H, W, layout):
    """Validate an H × W probe size for ``layout`` (lat-long 2:1, angular square); returns (H, W).

    >>> check_probe_size(256, 512, "latlong")
    (256, 512)
    """
    for name, v in (("H", H), ("W", W)):
        if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)):
            raise TypeError(f"{name} must be an integer, got {type(v).__name__}")
        if v < 1:
            raise ValueError(f"{name} must be >= 1, got {v}")
    H, W = int(H), int(W)
    if layout == "latlong" and W != 2 * H:
        raise ValueError(
            f"a lat-long probe must be 2:1 (width = 2 x height), got {W}x{H}; "
            "a square image is probably an angular map (layout 'angular')"
        )
    if layout == "angular" and W != H:
        raise ValueError(
            f"an angular-map probe must be square, got {W}x{H}; "
            "a 2:1 image is probably lat-long (layout 'latlong')"
        )
    return H, W


# ----------------------------------------------------------------------------
# lat-long
# ----------------------------------------------------------------------------
def latlong_theta(H: int) -> np.ndarray:
    """(H,) polar angle θ = π(r+½)/H of each row's pixel centres."""
    return np.pi * (np.arange(H) + 0.5) / H


def latlong_phi(W: int) -> np.ndarray:
    """(W,) azimuth φ = 2π(c+½)/W of each column's pixel centres."""
    return 2 * np.pi * (np.arange(W) + 0.5) / W


def latlong_directions(H: int, W: int) -> np.ndarray:
    """(H, W, 3) SH-frame unit direction (sinθ cosφ, sinθ sinφ, cosθ) of every pixel centre."""
    theta, phi = latlong_theta(H), latlong_phi(W)
    st, ct = np.sin(theta)[:, None], np.cos(theta)[:, None]
    return np.stack(np.broadcast_arrays(st * np.cos(phi), st * np.sin(phi), ct), axis=-1)


def latlong_theta_edges(H: int) -> np.ndarray:
    """(H+1,) polar angle θ_r = πr/H of the row edges (row r spans θ_r .. θ_{r+1})."""
    return np.pi * np.arange(H + 1) / H


def latlong_row_solid_angle(H: int, W: int) -> np.ndarray:
    """(H,) exact solid angle of one pixel in each row: (2π/W)(cos θ_r − cos θ_{r+1})."""
    t = latlong_theta_edges(H)
    # cos a − cos b = 2 sin((a+b)/2) sin((b−a)/2): no cancellation near the poles.
    return (2 * np.pi / W) * 2 * np.sin(0.5 * (t[:-1] + t[1:])) * np.sin(0.5 * (t[1:] - t[:-1]))


def latlong_cell_solid_angle(z_top, z_bottom, W: int):
    """Solid angle (2π/W)(z_top − z_bottom) of one column of the band between heights z_bottom ≤ z = cos θ ≤ z_top.

    Written as the plain difference of the given heights (broadcasting), so
    a sampler that draws z uniformly between the same floats and φ uniformly
    in the column has exactly this pdf denominator;
    :func:`latlong_row_solid_angle` is the same measure of whole rows without
    the cancellation near the poles, for quadrature.
    """
    return (2 * np.pi / W) * (np.asarray(z_top) - np.asarray(z_bottom))


def latlong_pixel(dirs_sh, height: int, width: int):
    """Continuous pixel coordinates (row, col) of SH-frame unit directions, (...,) each.

    Inverse of the pixel-centre map θ = π(r+½)/H, φ = 2π(c+½)/W: the centre of
    pixel (r, c) maps to exactly (r, c); col is in [−½, W−½).
    """
    d = np.asarray(dirs_sh, dtype=np.float64)
    theta = np.arccos(np.clip(d[..., 2], -1.0, 1.0))
    phi = np.mod(np.arctan2(d[..., 1], d[..., 0]), 2 * np.pi)
    return theta * height / np.pi - 0.5, phi * width / (2 * np.pi) - 0.5


def latlong_nearest_pixel(dirs_sh, height: int, width: int):
    """Integer (row, col) of the pixel that contains each SH-frame direction, (...,) each."""
    r, c = latlong_pixel(dirs_sh, height, width)
    ri = np.clip(np.floor(r + 0.5).astype(np.int64), 0, height - 1)
    ci = np.mod(np.floor(c + 0.5).astype(np.int64), width)
    return ri, ci


def latlong_lookup(image, dirs_sh, *, interpolation: str = "bilinear") -> np.ndarray:
    """Sample a lat-long probe at SH-frame directions: (..., 3) → (..., 3) float64.

    ``bilinear`` wraps in azimuth and clamps at the poles; ``nearest`` returns
    the pixel that contains the direction (the piecewise-constant probe the
    projection and the ground-truth renderer integrate).
    """
    img = np.asarray(image)
    H, W = img.shape[:2]
    if interpolation == "nearest":
        ri, ci = latlong_nearest_pixel(dirs_sh, H, W)
        return img[ri, ci].astype(np.float64)
    if interpolation != "bilinear":
        raise ValueError(f"interpolation must be 'bilinear' or 'nearest', got {interpolation!r}")
    r, c = latlong_pixel(dirs_sh, H, W)
    r = np.clip(r, 0, H - 1)
    r0 = np.minimum(np.floor(r).astype(np.int64), H - 1)
    r1 = np.minimum(r0 + 1, H - 1)
    fr = (r - r0)[..., None]
    c0f = np.floor(c)
    fc = (c - c0f)[..., None]
    c0 = np.mod(c0f.astype(np.int64), W)
    c1 = np.mod(c0 + 1, W)
    top = img[r0, c0] * (1 - fc) + img[r0, c1] * fc
    bot = img[r1, c0] * (1 - fc) + img[r1, c1] * fc
    return (top * (1 - fr) + bot * fr).astype(np.float64)


# ----------------------------------------------------------------------------
# angular map
# ----------------------------------------------------------------------------
def angular_rows(r0: int, r1: int, H: int, W: int):
    """Directions (SH frame) (r1−r0, W, 3) and solid angles (r1−r0, W) of rows r0..r1 of an H × W angular map."""
    u = 2 * (np.arange(W) + 0.5) / W - 1
    v = 1 - 2 * (np.arange(r0, r1) + 0.5) / H
    u, v = np.meshgrid(u, v)
    rho = np.hypot(u, v)
    inside = rho < 1.0
    alpha = np.pi * np.minimum(rho, 1.0)
    s = np.where(rho > 0, np.sin(alpha) / np.where(rho > 0, rho, 1.0), 0.0)
    probe = np.stack([-u * s, v * s, -np.cos(alpha)], axis=-1)
    probe /= np.linalg.norm(probe, axis=-1, keepdims=True)
    # the probe frame (y up) to the SH frame, d_sh = P d_probe, so its up axis is the SH pole
    dirs = probe @ P_Y_UP.T
    # dΩ = sin α dα dθ = π sin(πρ)/ρ du dv  (ρ dρ dθ = du dv); np.sinc(x) = sin(πx)/(πx).
    w = np.where(inside, np.pi**2 * np.sinc(rho), 0.0) * (2.0 / W) * (2.0 / H)
    return dirs, w


def angular_to_latlong(img) -> np.ndarray:
    """Resample an angular-map probe onto a lat-long grid (H = W/2 = its side), nearest pixel, float32.

    Used only for the background and the ground-truth renderer; the SH
    coefficients are projected from the angular map itself.
    """
    side = img.shape[0]
    H, W = side, 2 * side
    dirs = latlong_directions(H, W)
    # invert the angular map: SH → probe frame (x, y = up, z) with P_Y_UP (d_sh = P d_probe)
    d = dirs @ P_Y_UP  # d_probe = Pᵀ d_sh, as rows
    alpha = np.arccos(np.clip(-d[..., 2], -1, 1))
    s = np.hypot(d[..., 0], d[..., 1])
    rho = alpha / np.pi
    with np.errstate(invalid="ignore", divide="ignore"):
        u = np.where(s > 0, -d[..., 0] / s * rho, 0.0)
        v = np.where(s > 0, d[..., 1] / s * rho, 0.0)
    c = np.clip(np.floor((u + 1) / 2 * side).astype(int), 0, side - 1)
    r = np.clip(np.floor((1 - v) / 2 * side).astype(int), 0, side - 1)
    return np.ascontiguousarray(img[r, c], dtype=np.float32)
