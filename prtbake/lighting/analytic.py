"""Analytic lights in closed form (SH frame): constant, directional, cone, and the zonal integrals they use.

Every light here is a sum of zonal functions turned to their axis
(:func:`prtbake.sh.rotate_zonal`, B.37), whose coefficients are integrals of
Legendre polynomials: no quadrature or sampling.
"""

from __future__ import annotations

import math

import numpy as np

from .. import sh
from ..validate import check_bands
from .checks import check_angle, check_direction, check_rgb

__all__ = ["constant_light", "directional_normalisation", "directional_light", "cap_zonal", "cone_light",
           "int_legendre", "int_t_legendre", "zonal_norm"]


def constant_light(rgb, n_bands: int) -> np.ndarray:
    """(c, 3) coefficients of a uniform environment of radiance ``rgb``.

    Only f_0 = rgb · √(4π) is non-zero.  A white diffuse surface with nothing
    in its way has exit radiance ``rgb`` under it (at any n_bands).

    >>> float(constant_light(1.0, 2)[0, 0]) == float(np.sqrt(4 * np.pi))
    True
    """
    c = check_rgb(rgb)
    out = np.zeros((check_bands(n_bands) ** 2, 3))
    out[0] = c * np.sqrt(4 * np.pi)
    return out


def directional_normalisation(n_bands: int) -> float:
    """s_n = (1/4π) Σ_{l<n} (2l+1) A_l: the band-limited clamped cosine at its pole.

    A_l = √(4π/(2l+1)) z_l are the clamped-cosine convolution factors
    (:func:`prtbake.sh.clamped_cosine_zonal`; A_0 = π, A_1 = 2π/3, A_2 = π/4).
    s_1 = 1/4, s_2 = 3/4, s_3 = s_4 = 17/16, → 1 as n grows.

    >>> [round(directional_normalisation(n), 12) for n in (1, 2, 3)]
    [0.25, 0.75, 1.0625]
    """
    n = check_bands(n_bands)
    A = sh.clamped_cosine_zonal(n) * sh.convolution_factors(n)
    return float(np.sum((2 * np.arange(n) + 1) * A) / (4 * np.pi))


def directional_light(direction, rgb, n_bands: int) -> np.ndarray:
    """(c, 3) coefficients of a distant light from ``direction`` (SH frame).

    A delta light band-limited to ``n_bands`` and scaled so that a white
    diffuse surface facing it — transfer T = (1/π) · clamped-cosine lobe at
    its normal, exit radiance T · L — has exit radiance exactly ``rgb`` at
    this n_bands::

        L_i = π · rgb · y_i(d) / s_n,   s_n = (1/4π) Σ_{l<n} (2l+1) A_l

    (:func:`directional_normalisation`).  With unlimited bands s_n → 1 and
    this is the delta light of irradiance π · rgb.  ``direction`` need not be
    unit (it is normalised).
    """
    d = check_direction(direction)
    c = check_rgb(rgb)
    n = check_bands(n_bands)
    y = sh.eval_sh(d, n)
    return (np.pi / directional_normalisation(n)) * y[:, None] * c[None, :]


def _legendre(x: float, n: int) -> np.ndarray:
    """(n,) P_l(x), l < n, by the three-term recurrence."""
    P = np.zeros(max(n, 1))
    P[0] = 1.0
    if n > 1:
        P[1] = x
    for l in range(1, n - 1):
        P[l + 1] = ((2 * l + 1) * x * P[l] - l * P[l - 1]) / (l + 1)
    return P[:n]


def int_legendre(x: float, n: int) -> np.ndarray:
    """(n,) ∫_x^1 P_l(t) dt: 1 − x for l = 0, (P_{l−1}(x) − P_{l+1}(x))/(2l+1) for l ≥ 1."""
    P = _legendre(x, n + 1)
    out = np.zeros(n)
    out[0] = 1.0 - x
    l = np.arange(1, n)
    out[1:] = (P[l - 1] - P[l + 1]) / (2 * l + 1)
    return out


def int_t_legendre(x: float, n: int) -> np.ndarray:
    """(n,) ∫_x^1 t P_l(t) dt via t P_l = ((l+1) P_{l+1} + l P_{l−1})/(2l+1)."""
    F = int_legendre(x, n + 1)
    out = np.zeros(n)
    for l in range(n):
        out[l] = ((l + 1) * F[l + 1] + (l * F[l - 1] if l > 0 else 0.0)) / (2 * l + 1)
    return out


def zonal_norm(n: int) -> np.ndarray:
    """(n,) 2π K_l = 2π √((2l+1)/4π): ∫ g(cos θ) y_l^0 dΩ = 2π K_l ∫ g(t) P_l(t) dt."""
    return 2 * np.pi * np.sqrt((2 * np.arange(n) + 1) / (4 * np.pi))


def cap_zonal(half_angle: float, n_bands: int) -> np.ndarray:
    """(n_bands,) zonal coefficients of the indicator of a cap θ ≤ ``half_angle`` about +z.

    z_l = 2π K_l ∫_{cos α}^1 P_l(t) dt, with ∫_x^1 P_l = (P_{l−1}(x) − P_{l+1}(x))/(2l+1)
    (l ≥ 1; 1 − x for l = 0): closed form, no quadrature.

    >>> z = cap_zonal(np.pi, 3)  # the whole sphere
    >>> bool(np.allclose(z, [np.sqrt(4 * np.pi), 0, 0]))
    True
    """
    a = check_angle(half_angle, "half_angle")
    n = check_bands(n_bands)
    return zonal_norm(n) * int_legendre(math.cos(a), n)


def cone_light(direction, half_angle: float, rgb, n_bands: int) -> np.ndarray:
    """(c, 3) coefficients of uniform radiance ``rgb`` inside a cone, 0 outside.

    The cone has its axis along ``direction`` (SH frame, normalised) and
    half-angle ``half_angle`` radians in (0, π].  Closed form: the cap's zonal
    coefficients (:func:`cap_zonal`) turned to ``direction`` with
    :func:`prtbake.sh.rotate_zonal` (B.37).  A white diffuse surface facing a
    cone of half-angle α ≤ π/2 has exit radiance rgb · sin²α (before band
    limiting).
    """
    d = check_direction(direction)
    c = check_rgb(rgb)
    z = cap_zonal(half_angle, n_bands)
    return sh.rotate_zonal(z, d)[:, None] * c[None, :]
