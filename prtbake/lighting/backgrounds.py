"""Backgrounds: what a camera ray that misses the mesh sees, as functions world dirs (n, 3) → radiance (n, 3).

A probe image is looked up in the SH frame (d_sh = P d_world,
``docs/conventions.md``) with the lighting turned by R, L'(ω) = L(Rᵀω);
an analytic light shows its SH expansion.  :class:`prtbake.lighting.Lighting`
picks the right one (:meth:`~prtbake.lighting.Lighting.background`);
:func:`prtbake.render.render` calls it.
"""

from __future__ import annotations

import numpy as np

from ..frames import sh_frame_matrix
from .geometry import latlong_lookup

__all__ = ["probe_background", "sh_background", "constant_background"]


def _check_R(rotation):
    if rotation is None:
        return np.eye(3)
    R = np.asarray(rotation, dtype=np.float64)
    if R.shape != (3, 3):
        raise ValueError(f"rotation must be a (3, 3) matrix, got {R.shape}")
    return R


def probe_background(image, *, up: str = "y", rotation=None, interpolation: str = "bilinear"):
    """Background function world dirs (n, 3) → radiance (n, 3) of a lat-long probe turned by R.

    L'(ω) = L(Rᵀ P ω_world): the probe pixel that, before the rotation, lay in
    the direction the light now comes from.
    """
    P, R = sh_frame_matrix(up), _check_R(rotation)
    M = R.T @ P
    img = np.asarray(image, dtype=np.float32)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"probe image must have shape (H, W, 3), got {img.shape}")

    def bg(dirs_world):
        return latlong_lookup(img, np.asarray(dirs_world) @ M.T, interpolation=interpolation)

    return bg


def sh_background(light_coeffs, *, up: str = "y", rotation=None):
    """Background of an SH light (c, 3), turned by R (coefficients rotated with prtbake.rotation).

    Negative values of the truncated expansion (ringing) are clamped to 0.
    """
    from ..relight import rotate_light
    from ..sh import reconstruct

    L = np.asarray(light_coeffs, dtype=np.float64)
    if rotation is not None:
        L = rotate_light(L, _check_R(rotation))
    P = sh_frame_matrix(up)

    def bg(dirs_world):
        d = np.asarray(dirs_world, dtype=np.float64) @ P.T
        d /= np.linalg.norm(d, axis=-1, keepdims=True)
        return np.maximum(reconstruct(L, d), 0.0)

    return bg


def constant_background(rgb=(0.0, 0.0, 0.0)):
    """Background of one colour (n, 3)."""
    c = np.asarray(rgb, dtype=np.float64).reshape(3)

    def bg(dirs_world):
        return np.broadcast_to(c, np.shape(dirs_world)).copy()

    return bg
