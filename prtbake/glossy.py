"""Glossy PRT: the material, its lobe as zonal harmonics, incident radiance L_in = M (R L), and the specular term.

The model (stated once here and in docs/glossy.md; the per-pixel truth of
:mod:`prtbake.glossytruth` uses exactly this one):

* **Specular**: a GGX lobe in *reflection space*.  For a point with shading
  normal n seen from direction v (towards the eye), r = 2 (n·v) n − v, and

      L_s = F0 ∫ L_in(ω) p_α(ω·r) dω,     p_α(cos θ) = D_α(θ/2) / 4,

  with D_α the GGX (Trowbridge–Reitz) normal distribution, α = roughness².
  p_α is the density of mirror directions about the normal at normal
  incidence (ω = reflect(n, h), h ~ D cos θ_h), turned to point at r — the
  reflective parameterisation of Kautz et al. 2002 and Sloan et al. 2002 §5:
  a circularly symmetric lobe, so its convolution with the light is the
  zonal-harmonic product of B.13 and it integrates to 1 over the sphere.
  No shadowing-masking term and no cos θ_i: the lobe is the BRDF × cosine.
* **Fresnel**: none that varies with angle; the specular colour is the
  glTF metallic-roughness F0 = mix(0.04, albedo, metallic).
* **Diffuse**: Lambertian with albedo (1 − F0)(1 − metallic) ρ, so that a
  white (ρ = 1) surface under a white furnace never reflects more than it
  receives: F0 E + (1 − F0) ≤ 1 with E ≤ 1 the part of the lobe above the
  horizon.
* **Incident radiance** L_in(ω) = V(ω) L(ω) above the shading tangent
  plane, 0 below; per vertex its SH projection is L_in = M L with the
  transfer matrix M_ij = ∫_{H+} V y_i y_j (B.22–B.31, baked by
  :mod:`prtbake.bake.glossy`), and a rotation R of the light is the SH
  rotation of L only: L_in = M (D(R) L).

The lobe's zonal coefficients are its exact projection (composite
Gauss–Legendre on θ_h, :func:`ggx_zonal`), not a fit; at b bands the
specular is Σ_lm ĝ_l y_lm(r) L_in,lm with ĝ_l = √(4π/(2l+1)) z_l (B.13).
A lobe sharper than the bands can resolve is reported
(:func:`lobe_band_loss`, :class:`LobeBandLimitWarning`).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np

from . import sh

__all__ = ["DIELECTRIC_F0", "LOBE_MODEL", "LOBE_LOSS_WARN", "Material", "LobeBandLimitWarning", "ggx_ndf",
           "reflection_lobe", "legendre_table", "ggx_zonal", "lobe_gains", "lobe_band_loss", "check_lobe",
           "specular_colour", "diffuse_colour", "reflect", "matrix_light", "incident_radiance", "specular_radiance", "glossy_meta",
           "material_of"]

#: F0 of a dielectric in the glTF metallic-roughness model (4 % at normal incidence)
DIELECTRIC_F0 = 0.04
#: recorded in a glossy transfer's meta: what the lobe is
LOBE_MODEL = "ggx-reflection-space-zh"
#: warn when the band-limited lobe misses more than this fraction of its own L2 norm (see lobe_band_loss)
LOBE_LOSS_WARN = 0.5


class LobeBandLimitWarning(UserWarning):
    """The specular lobe is sharper than the transfer's bands resolve: highlights come out blurred."""


@dataclass(frozen=True)
class Material:
    """A glTF metallic-roughness material, one per bake.

    Attributes
    ----------
    roughness : float in (0, 1]
        Perceptual roughness; the GGX α is its square.
    metallic : float in [0, 1]
    """

    roughness: float
    metallic: float = 0.0

    def __post_init__(self):
        for name, val, lo_open in (("roughness", self.roughness, True), ("metallic", self.metallic, False)):
            if isinstance(val, bool) or not isinstance(val, (int, float, np.floating, np.integer)) \
                    or not math.isfinite(val):
                raise ValueError(f"{name} (--{name}) must be a number, got {val!r}")
            ok = (0.0 < val <= 1.0) if lo_open else (0.0 <= val <= 1.0)
            if not ok:
                raise ValueError(f"{name} (--{name}) must be in {'(0, 1]' if lo_open else '[0, 1]'}, got {val}")
            object.__setattr__(self, name, float(val))

    @property
    def alpha(self) -> float:
        """GGX α = roughness² (the glTF convention)."""
        return self.roughness ** 2


def ggx_ndf(cos_h, alpha: float) -> np.ndarray:
    """GGX normal distribution D(h) = α² / (π ((α² − 1) cos²θ_h + 1)²), normalised so ∫ D cos θ_h dω = 1."""
    c2 = np.asarray(cos_h, dtype=np.float64) ** 2
    a2 = alpha * alpha
    return a2 / (np.pi * ((a2 - 1.0) * c2 + 1.0) ** 2)


def reflection_lobe(cos_theta, alpha: float) -> np.ndarray:
    """p_α(cos θ) = D(θ/2) / 4: the lobe about r as a density over the sphere (integrates to 1)."""
    c = np.clip(np.asarray(cos_theta, dtype=np.float64), -1.0, 1.0)
    return ggx_ndf(np.sqrt((1.0 + c) / 2.0), alpha) / 4.0


def _theta_h_rule(alpha: float, nodes: int = 24):
    """(θ_h nodes, weights) of the density of θ_h ∈ [0, π/2], 2π D cos θ_h sin θ_h, summing to 1.

    Composite Gauss–Legendre on segments whose ends grow geometrically from
    α/64 (the lobe's scale is α, from 10⁻⁴ to 1), so every roughness is
    resolved by the same rule.
    """
    edges = [0.0]
    e = alpha / 64.0
    while e < np.pi / 2:
        edges.append(e)
        e *= 2.0
    edges.append(np.pi / 2)
    x, w = np.polynomial.legendre.leggauss(nodes)
    th, wt = [], []
    for a, b in zip(edges[:-1], edges[1:]):
        t = 0.5 * (b - a) * x + 0.5 * (a + b)
        th.append(t)
        wt.append(0.5 * (b - a) * w * 2 * np.pi * ggx_ndf(np.cos(t), alpha) * np.cos(t) * np.sin(t))
    return np.concatenate(th), np.concatenate(wt)


def legendre_table(t: np.ndarray, n_bands: int) -> np.ndarray:
    """(n_bands, k) Legendre polynomials P_l(t), l < n_bands, of the points t (k,), by the three-term recurrence."""
    P = np.zeros((n_bands, len(t)))
    P[0] = 1.0
    if n_bands > 1:
        P[1] = t
    for l in range(2, n_bands):
        P[l] = ((2 * l - 1) * t * P[l - 1] - (l - 1) * P[l - 2]) / l
    return P


def ggx_zonal(n_bands: int, roughness: float) -> np.ndarray:
    """(n_bands,) zonal coefficients z_l = ∫ p_α(ω·z) y_l^0(ω) dω of the reflection lobe (α = roughness²).

    Exact projection by quadrature over θ_h (the mirror direction is at
    θ = 2θ_h): z_l = √((2l+1)/4π) E[P_l(cos 2θ_h)].

    >>> z = ggx_zonal(3, 1.0)   # α = 1: D = 1/π, the lobe is uniform, 1/(4π)
    >>> bool(np.allclose(z, [0.5 / np.sqrt(np.pi), 0, 0]))
    True
    """
    n = int(n_bands)
    if n < 1:
        raise ValueError(f"n_bands must be >= 1, got {n_bands!r}")
    alpha = Material(roughness).alpha
    th, w = _theta_h_rule(alpha)
    P = legendre_table(np.cos(2.0 * th), n)
    l = np.arange(n)
    return np.sqrt((2 * l + 1) / (4 * np.pi)) * (P @ w)


def lobe_gains(n_bands: int, roughness: float) -> np.ndarray:
    """(n_bands,) ĝ_l = √(4π/(2l+1)) z_l: what the lobe passes of band l (ĝ_0 = 1, the lobe's integral)."""
    return sh.convolution_factors(n_bands) * ggx_zonal(n_bands, roughness)


def lobe_band_loss(n_bands: int, roughness: float) -> float:
    """Relative L2 norm of the lobe beyond ``n_bands``: √(1 − Σ_{l<n} z_l² / ‖p_α‖²).

    ‖p_α‖² = ∫ p_α² dω = E_{ω∼p_α}[p_α(ω)] (the same quadrature); 0 for a
    uniform lobe, → 1 as the lobe sharpens.  Above :data:`LOBE_LOSS_WARN`
    the band-limited lobe is mostly ringing, not the lobe.
    """
    alpha = Material(roughness).alpha
    th, w = _theta_h_rule(alpha)
    norm2 = float(w @ (ggx_ndf(np.cos(th), alpha) / 4.0))
    z = ggx_zonal(n_bands, roughness)
    return float(np.sqrt(max(0.0, 1.0 - float(z @ z) / norm2)))


def check_lobe(n_bands: int, roughness: float, *, on_sharp: str = "warn") -> str | None:
    """The one-line note when the lobe is too sharp for ``n_bands`` (warned, raised or returned), else None."""
    loss = lobe_band_loss(n_bands, roughness)
    if loss <= LOBE_LOSS_WARN:
        return None
    msg = (f"the specular lobe of roughness {roughness:g} is sharper than {n_bands} bands resolve: the band-limited "
           f"lobe misses {loss:.0%} of its L2 norm (highlights come out blurred); bake more bands or a rougher "
           f"material")
    if on_sharp == "warn":
        warnings.warn(msg, LobeBandLimitWarning, stacklevel=2)
    elif on_sharp == "raise":
        raise ValueError(msg)
    return msg


def specular_colour(albedo, metallic: float) -> np.ndarray:
    """(v, 3) F0 = mix(0.04, albedo, metallic) (glTF metallic-roughness), constant in angle (no Fresnel term)."""
    a = np.asarray(albedo, dtype=np.float64)
    return DIELECTRIC_F0 * (1.0 - metallic) + a * metallic


def diffuse_colour(albedo, metallic: float) -> np.ndarray:
    """(v, 3) the Lambertian albedo (1 − F0)(1 − metallic) ρ of the same model."""
    a = np.asarray(albedo, dtype=np.float64)
    return (1.0 - specular_colour(a, metallic)) * (1.0 - metallic) * a


def reflect(view_to_eye, normals) -> np.ndarray:
    """(m, 3) r = 2 (n·v) n − v of unit v (towards the eye) about unit n."""
    v = np.asarray(view_to_eye, dtype=np.float64)
    n = np.asarray(normals, dtype=np.float64)
    return 2.0 * np.einsum("ij,ij->i", n, v)[:, None] * n - v


def matrix_light(light_coeffs, c: int, rotation=None, *, what: str = "the transfer") -> np.ndarray:
    """The (c, 3) float64 SH-frame light a (c, c) matrix applies to: the first c of ``light_coeffs``
    (c' ≥ c, exact for the matrix, B.25), turned by ``rotation`` ((3, 3), or (R, 3, 3) for (R, c, 3))."""
    from .relight import rotate_light

    L = np.asarray(light_coeffs, dtype=np.float64)
    if L.ndim != 2 or L.shape[1] != 3 or L.shape[0] < c:
        raise ValueError(f"light_coeffs must have shape (c', 3) with c' >= {c} ({what}'s {math.isqrt(c)} bands), "
                         f"got {L.shape}")
    L = L[:c]
    return L if rotation is None else rotate_light(L, rotation)


def incident_radiance(matrix, light_coeffs) -> np.ndarray:
    """(v, c, 3) L_in = M L per vertex: the shadowed incident radiance's SH coefficients.

    ``matrix`` (v, c, c) float32 or float64 (SH frame, :mod:`prtbake.bake.glossy`);
    ``light_coeffs`` (c', 3) SH-frame light, already rotated (c' ≥ c: the
    first c are used, exact for the product, B.25).  One row-blocked BLAS
    product (v·c, c) @ (c, 3): memory-bound, it reads M once.
    """
    from .relight import _rows_matmul

    M = np.asarray(matrix)
    if M.ndim != 3 or M.shape[1] != M.shape[2]:
        raise ValueError(f"matrix must have shape (v, c, c), got {M.shape}")
    L = np.asarray(light_coeffs, dtype=np.float64)
    c = M.shape[1]
    if L.ndim != 2 or L.shape[1] != 3 or L.shape[0] < c:
        raise ValueError(f"light_coeffs must have shape (c', 3) with c' >= {c}, got {L.shape}")
    Lc = np.ascontiguousarray(L[:c], dtype=M.dtype if M.dtype in (np.float32, np.float64) else np.float64)
    return _rows_matmul(M.reshape(-1, c), Lc).reshape(M.shape[0], c, 3)


def specular_radiance(L_in, refl_sh, f0, gains) -> np.ndarray:
    """(m, 3) F0 Σ_lm ĝ_l y_lm(r) L_in,lm: the lobe about r convolved with the incident radiance (B.13).

    ``L_in`` (m, c, 3); ``refl_sh`` (m, 3) unit reflection directions in the
    SH frame; ``f0`` (m, 3); ``gains`` (≥ n_bands,) from :func:`lobe_gains`.
    """
    Li = np.asarray(L_in, dtype=np.float64)
    c = Li.shape[1]
    n = math.isqrt(c)
    y = sh.eval_sh(np.asarray(refl_sh, dtype=np.float64), n, n_threads=1) * \
        np.repeat(np.asarray(gains, dtype=np.float64)[:n], 2 * np.arange(n) + 1)[None, :]
    return np.einsum("mc,mck->mk", y, Li) * np.asarray(f0, dtype=np.float64)


def glossy_meta(material: Material, n_bands: int) -> dict:
    """The ``meta["glossy"]`` record of a glossy transfer: the material and the model it is relit with."""
    return {"roughness": material.roughness, "metallic": material.metallic, "alpha": material.alpha,
            "lobe": LOBE_MODEL, "fresnel": f"none: F0 = mix({DIELECTRIC_F0}, albedo, metallic)",
            "diffuse": "Lambert, albedo (1-F0)(1-metallic)rho, folded into transfer",
            "matrix": "M_ij = integral over the upper hemisphere of V y_i y_j (SH frame), unit albedo",
            "directions": "uniform on the hemisphere", "lobe_band_loss": lobe_band_loss(n_bands, material.roughness)}


def material_of(meta: dict) -> Material:
    """The :class:`Material` a glossy transfer's meta records (ValueError for another transfer)."""
    g = meta.get("glossy") if isinstance(meta, dict) else None
    if not isinstance(g, dict):
        raise ValueError("not a glossy transfer (meta has no 'glossy' record): bake it with --mode glossy")
    return Material(g["roughness"], g["metallic"])
