"""Ground truth for glossy transfer: the same material model, by Monte Carlo, with no SH and no interpolation.

At a point p with shading normal n, seen from direction v (towards the eye),
under a probe L turned by R, the model of :mod:`prtbake.glossy`:

    B = (ρ_d/π) ∫_{H+} V L max(0, n·ω) dω  +  F0 ∫ V L p_α(ω·r) [n·ω > 0] dω,

ρ_d = (1 − F0)(1 − metallic) ρ, F0 = mix(0.04, ρ, metallic), r the
reflection of v about n, p_α the GGX reflection lobe (no Fresnel variation,
no shadowing-masking).  The diffuse term is
:func:`prtbake.groundtruth.ground_truth_radiance` (probe × cosine sampling,
balance heuristic); the specular term likewise combines the probe and the
lobe, sampled exactly (θ_h from the GGX distribution, tan²θ_h = α² u / (1 − u),
θ = 2θ_h about r) (:func:`specular_truth`).  Rays leave p + ε N as the diffuse
truth's do, and a ray that meets the back of a face is occluded.

:func:`glossy_pixel_truth` does this at every pixel's primary hit (points,
normals and albedo interpolated as :mod:`prtbake.pixeltruth` does) from two
independent halves of the samples, giving a :class:`~prtbake.pixeltruth.PixelTruth`
whose ``half_difference`` estimates its noise.  Seeds come from (seed, tile,
half) only, so the image does not depend on the thread count.
"""

from __future__ import annotations

import numpy as np

from .frames import sh_frame_matrix
from .glossy import Material, diffuse_colour, reflect, specular_colour
from .groundtruth import ProbeSampler, ground_truth_radiance
from .pixeltruth import PixelTruth, surface_at_hits, tiled_truth

__all__ = ["sample_lobe", "specular_truth", "glossy_radiance", "glossy_pixel_truth"]


def sample_lobe(refl, alpha: float, u) -> np.ndarray:
    """(m, S, 3) directions drawn from the GGX reflection lobe p_α about each unit ``refl`` (m, 3).

    ``u`` (m, S, 2) uniforms in [0, 1): tan²θ_h = α² u₀ / (1 − u₀) inverts the
    GGX distribution of θ_h (density 2π D cos θ_h sin θ_h), θ = 2θ_h from r,
    φ = 2π u₁ about it.
    """
    from .bake import tangent_frames

    u = np.asarray(u, dtype=np.float64)
    t2 = alpha * alpha * u[..., 0] / np.maximum(1.0 - u[..., 0], 1e-300)
    cos_h2 = 1.0 / (1.0 + t2)  # cos²θ_h
    cos_t = 2.0 * cos_h2 - 1.0  # cos 2θ_h
    sin_t = np.sqrt(np.maximum(0.0, 1.0 - cos_t * cos_t))
    phi = 2.0 * np.pi * u[..., 1]
    local = np.stack([sin_t * np.cos(phi), sin_t * np.sin(phi), cos_t], axis=-1)
    return np.einsum("mij,msj->msi", tangent_frames(np.asarray(refl, dtype=np.float64)), local)


def specular_truth(scene, points, normals, refl, probe, alpha: float, *, up: str = "y", rotation=None,
                   samples: int = 256, rng=0, origin_dirs=None) -> np.ndarray:
    """(m, 3) ∫ V L p_α(ω·r) [n·ω > 0] dω (unit F0; see the module docstring).

    Multiple importance sampling, balance heuristic, half the samples from
    each strategy: the probe (pixels ∝ luminance × solid angle, as the
    diffuse truth) and the lobe (:func:`sample_lobe`, whose density is
    p_α itself).  Each sample weighs f / (S_p p_probe + S_l p_α) with
    f = V L p_α [n·ω > 0]: bright small sources and sharp lobes both stay
    cheap.  ``probe`` (H, W, 3) lat-long in the SH frame (the
    piecewise-constant function of its pixels); ``rng`` a seed or Generator.
    """
    from .glossy import reflection_lobe
    from .sampling import as_generator

    p = np.asarray(points, dtype=np.float64)
    n = np.asarray(normals, dtype=np.float64)
    r = np.asarray(refl, dtype=np.float64)
    m = len(p)
    if m == 0:
        return np.zeros((0, 3))
    sampler = ProbeSampler(probe)
    if sampler.empty:
        return np.zeros((m, 3))
    g = as_generator(rng)
    R = np.eye(3) if rotation is None else np.asarray(rotation, dtype=np.float64)
    M = R.T @ sh_frame_matrix(up)  # world → probe frame
    n_env = samples // 2
    n_lobe = samples - n_env
    d_env = (sampler.sample(g.random((m * n_env, 3)))[0] @ M).reshape(m, n_env, 3)
    d_lobe = sample_lobe(r, alpha, g.random((m, n_lobe, 2)))
    d = np.concatenate([d_env, d_lobe], axis=1)  # (m, S, 3) world
    above = np.einsum("msj,mj->ms", d, n) > 0
    vi, si = np.nonzero(above)
    dl = d[vi, si]
    od = n if origin_dirs is None else np.asarray(origin_dirs, dtype=np.float64)
    o32 = scene.to_internal(scene.offset_origins(p, od))
    open_ = ~scene.occluded_internal(np.ascontiguousarray(o32[vi]), np.ascontiguousarray(dl, dtype=np.float32))
    k = sampler.pixel_of(dl @ M.T)
    lobe = reflection_lobe(np.einsum("ij,ij->i", dl, r[vi]), alpha)
    w = np.where(open_, lobe / (n_env * sampler.pdf_of_pixel(k) + n_lobe * lobe), 0.0)
    rad = sampler.radiance_of_pixel(k) * w[:, None]
    return np.stack([np.bincount(vi, weights=rad[:, j], minlength=m) for j in range(3)], axis=1)


def glossy_radiance(scene, points, normals, view_to_eye, albedo, probe, material: Material, *, up: str = "y",
                    rotation=None, samples: int = 256, seed: int = 0, origin_dirs=None, workers=None) -> np.ndarray:
    """(m, 3) the model's exit radiance at points seen from unit directions ``view_to_eye`` (m, 3).

    ``samples`` directions for each of the two terms; ``seed`` seeds both.
    """
    n = np.asarray(normals, dtype=np.float64)
    r = reflect(view_to_eye, n)
    r /= np.linalg.norm(r, axis=1, keepdims=True)
    rho = np.asarray(albedo, dtype=np.float64)
    ss = np.random.SeedSequence(int(seed)).spawn(2)
    diff = ground_truth_radiance(scene, points, n, diffuse_colour(rho, material.metallic), probe, up=up,
                                 rotation=rotation, samples=samples, rng=int(ss[0].generate_state(1)[0] >> 1),
                                 origin_dirs=origin_dirs, workers=workers)
    spec = specular_truth(scene, points, n, r, probe, material.alpha, up=up, rotation=rotation, samples=samples,
                          rng=np.random.default_rng(ss[1]), origin_dirs=origin_dirs)
    return diff + specular_colour(rho, material.metallic) * spec


def glossy_pixel_truth(scene, vertices, faces, normals, albedo, probe, camera, material: Material, *,
                       up: str = "y", rotation=None, samples: int = 256, seed: int = 0, background=None,
                       workers=None, progress=None) -> PixelTruth:
    """Per-pixel glossy ground truth through ``camera``: two independent halves of ``samples`` (even, ≥ 4) each term.

    Arguments as :func:`prtbake.pixeltruth.pixel_ground_truth`, plus the
    :class:`~prtbake.glossy.Material`.
    """
    if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or samples < 4 or samples % 2:
        raise ValueError(f"samples must be an even integer >= 4, got {samples!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int64)
    N = np.asarray(normals, dtype=np.float64)
    A = np.asarray(albedo, dtype=np.float64)

    def halves(sub, dirs, t):
        p, n, rho, od = surface_at_hits(sub, V, F, N, A, scene.face_normals)
        return [glossy_radiance(scene, p, n, -dirs, rho, probe, material, up=up, rotation=rotation,
                                samples=samples // 2,
                                seed=int(np.random.SeedSequence([int(seed), t, half]).generate_state(1)[0]),
                                origin_dirs=od, workers=workers) for half in (0, 1)]

    return tiled_truth(scene, camera, halves, background=background, progress=progress, samples=samples)
