"""Ground-truth direct lighting with no SH in it: Monte Carlo against the probe's pixels.

For each vertex p with normal n and albedo ρ, under a lat-long probe L turned
by R (L'(ω) = L(Rᵀ P ω) with P the world → SH-frame matrix):

    B(p) = (ρ/π) ∫ L'(ω) V(p, ω) max(0, n·ω) dω.

The probe is the piecewise-constant function its pixels define (the same
function :func:`prtbake.lighting.project_probe` integrates with exact
per-pixel solid angles), so as the sample count grows this converges to the
exact direct lighting of that image, and SH relighting converges to it as
the bands grow.  It is the yardstick of what the band limit costs.

Estimator: multiple importance sampling (balance heuristic) of two
strategies, half the samples each — the probe (a pixel chosen with
probability ∝ luminance × solid angle, then a direction uniform in solid
angle inside it) and the cosine-weighted hemisphere around n.  Every sample
ω contributes f(ω) / ((S/2)(p_probe(ω) + p_cos(ω))), which is unbiased and
stays robust for bright small suns (probe sampling) and for dim, broad
probes (cosine sampling).  Visibility rays go through
:class:`prtbake.raycast.RayScene` from origins offset by its scale-aware
ε; a ray that hits the back of a face is occluded, like the baker's.

Interreflection is not included: this is the oracle of *direct* (shadowed or
unshadowed) transfer.

Determinism: vertices are processed in blocks of
min(:data:`BLOCK`, :data:`BLOCK_RAYS` / samples) vertices (a function of the
sample count only, which also bounds a block's memory), and block b draws
from ``numpy.random.default_rng([seed, b])``, so the result does not depend
on the number of worker threads.
"""

from __future__ import annotations


import numpy as np

from .bake import tangent_frames
from .frames import sh_frame_matrix
from .lighting.geometry import latlong_cell_solid_angle, latlong_nearest_pixel, latlong_theta_edges
from .parallel import one_blas_thread, thread_count, thread_map
from .sampling import as_generator, square_to_cosine_hemisphere

__all__ = ["ProbeSampler", "ground_truth_radiance", "BLOCK", "BLOCK_RAYS", "LUMINANCE"]

#: Vertices per block at most (one RNG stream per block).
BLOCK = 256
#: Directions per block at most (about 60 MB of float64 temporaries per thread).
BLOCK_RAYS = 1 << 18
#: Rec. 709 luminance weights of linear RGB.
LUMINANCE = np.array([0.2126, 0.7152, 0.0722])


class ProbeSampler:
    """Importance sampling of a lat-long probe by pixel luminance × solid angle.

    Parameters
    ----------
    image : (H, W, 3) float
        Lat-long probe, SH frame (``docs/conventions.md``); must be finite and ≥ 0.
    """

    def __init__(self, image):
        img = np.asarray(image, dtype=np.float64)
        if img.ndim != 3 or img.shape[2] != 3:
            raise ValueError(f"probe image must have shape (H, W, 3), got {img.shape}")
        if not np.isfinite(img).all():
            raise ValueError("probe image must be finite (found NaN or Inf)")
        if (img < 0).any():
            raise ValueError("probe image must be non-negative")
        H, W = img.shape[:2]
        self.image, self.H, self.W = img, H, W
        self.cos_edges = np.cos(latlong_theta_edges(H))  # decreasing: row r spans cos_edges[r] .. cos_edges[r+1]
        # the cells' measure from the very edges sample() draws z between, so sample and pdf agree
        self.row_solid_angle = latlong_cell_solid_angle(self.cos_edges[:-1], self.cos_edges[1:], W)
        w = (img @ LUMINANCE) * self.row_solid_angle[:, None]
        total = w.sum()
        self.empty = not total > 0
        flat = w.ravel() / total if not self.empty else np.full(H * W, 1.0 / (H * W))
        self.pmf = flat
        self.cdf = np.cumsum(flat)
        self.cdf[-1] = 1.0

    def sample(self, u):
        """Directions (n, 3) in the probe's SH frame, their pdf (n,) per steradian and pixel ids (n,).

        ``u`` : (n, 3) uniforms in [0, 1).
        """
        k = np.searchsorted(self.cdf, u[:, 0], side="right")
        k = np.minimum(k, self.H * self.W - 1)
        r, c = np.divmod(k, self.W)
        z = self.cos_edges[r] + (self.cos_edges[r + 1] - self.cos_edges[r]) * u[:, 1]
        phi = 2 * np.pi * (c + u[:, 2]) / self.W
        s = np.sqrt(np.maximum(0.0, 1 - z * z))
        d = np.stack([s * np.cos(phi), s * np.sin(phi), z], axis=1)
        return d, self.pmf[k] / self.row_solid_angle[r], k

    def pixel_of(self, dirs):
        """Pixel index (n,) that contains each SH-frame direction (n, 3)."""
        ri, ci = latlong_nearest_pixel(dirs, self.H, self.W)
        return ri * self.W + ci

    def pdf_of_pixel(self, k):
        """pdf per steradian of directions inside pixel ids ``k``."""
        return self.pmf[k] / self.row_solid_angle[k // self.W]

    def radiance_of_pixel(self, k):
        """(n, 3) radiance of pixel ids ``k``."""
        return self.image.reshape(-1, 3)[k]


def _block(scene, points, normals, albedo, sampler, M, S, seed, b, offset_dirs):
    """Radiance (m, 3) of one block of m vertices (see the module docstring)."""
    m = len(points)
    if sampler.empty:  # a black probe lights nothing
        return np.zeros((m, 3))
    rng = np.random.default_rng([seed, b])
    n_env = S // 2
    n_cos = S - n_env
    # probe strategy: directions in the probe frame, to the world with Mᵀ (M = Rᵀ P: world → probe)
    d_env_p, _, k_env = sampler.sample(rng.random((m * n_env, 3)))
    d_env = (d_env_p @ M).reshape(m, n_env, 3)  # rows: d_world = d_probe @ M
    cos_env = np.einsum("msj,mj->ms", d_env, normals)
    # cosine strategy about each normal: cos θ is the local z
    local = square_to_cosine_hemisphere(rng.random((m * n_cos, 2)), mapping="polar").reshape(m, n_cos, 3)
    d_cos = np.einsum("mij,msj->msi", tangent_frames(normals), local)
    k_cos = sampler.pixel_of(d_cos.reshape(-1, 3) @ M.T).reshape(m, n_cos)
    d = np.concatenate([d_env, d_cos], axis=1)  # (m, S, 3): per vertex [probe | cosine] samples
    k = np.concatenate([k_env.reshape(m, n_env), k_cos], axis=1)
    cos = np.concatenate([cos_env, local[..., 2]], axis=1)
    live = cos > 0  # only these rays are traced
    vi, si = np.nonzero(live)
    kl, cl = k[vi, si], cos[vi, si]
    origins32 = scene.to_internal(scene.offset_origins(points, offset_dirs))  # one origin per vertex
    open_ = ~scene.occluded_internal(np.ascontiguousarray(origins32[vi]),
                                     np.ascontiguousarray(d[vi, si], dtype=np.float32))
    # balance heuristic over both strategies: f / (n_env p_probe + n_cos p_cos)
    w = np.where(open_, cl / (n_env * sampler.pdf_of_pixel(kl) + n_cos * cl / np.pi), 0.0)
    rad = sampler.radiance_of_pixel(kl)
    out = np.stack([np.bincount(vi, weights=rad[:, j] * w, minlength=m) for j in range(3)], axis=1)
    return albedo / np.pi * out


def ground_truth_radiance(scene, points, normals, albedo, probe, *, up: str = "y", rotation=None,
                          samples: int = 1024, rng=None, workers: int | None = None,
                          progress=None, origin_dirs=None) -> np.ndarray:
    """Direct exit radiance per vertex by Monte Carlo against the probe's pixels.

    Parameters
    ----------
    scene : prtbake.raycast.RayScene
        Occluders (usually the mesh itself).
    points, normals : (v, 3) float
        Vertex positions and unit normals, world frame.
    albedo : (v, 3) float
        Linear albedo ρ per vertex.
    probe : (H, W, 3) float
        Lat-long probe in the SH frame, finite and ≥ 0.
    up : {"y", "z"}
        World up axis (the SH pole).
    rotation : (3, 3) float, optional
        Turn the lighting by R in the SH frame (L'(ω) = L(Rᵀω)).
    samples : int
        Directions per vertex (≥ 2; half probe-sampled, half cosine-sampled).
    rng : numpy.random.Generator, int or None
        Seed source; a Generator contributes one draw for the base seed.
    workers : int, optional
        Threads (Embree releases the GIL); the result does not depend on it.
    progress : callable, optional
        Called with the number of vertices finished after each block.
    origin_dirs : (v, 3) float, optional
        Ray origins are p + ε · origin_dirs (default: the normals).  Pass
        :func:`prtbake.bake.ray_origin_dirs` of the mesh to start rays exactly
        where the baker does (n + pull, which keeps vertices on split creases
        on the right side of the other face's plane).

    Returns
    -------
    (v, 3) float64 linear exit radiance.
    """
    pts = np.asarray(points, dtype=np.float64)
    nrm = np.asarray(normals, dtype=np.float64)
    alb = np.asarray(albedo, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must have shape (v, 3), got {pts.shape}")
    for name, a in (("normals", nrm), ("albedo", alb)):
        if a.shape != pts.shape:
            raise ValueError(f"{name} must have shape {pts.shape} like points, got {a.shape}")
    odir = nrm if origin_dirs is None else np.asarray(origin_dirs, dtype=np.float64)
    if odir.shape != pts.shape:
        raise ValueError(f"origin_dirs must have shape {pts.shape} like points, got {odir.shape}")
    if isinstance(samples, bool) or int(samples) != samples or samples < 2:
        raise ValueError(f"samples must be an integer >= 2, got {samples!r}")
    samples = int(samples)
    R = np.eye(3) if rotation is None else np.asarray(rotation, dtype=np.float64)
    if R.shape != (3, 3):
        raise ValueError(f"rotation must be a (3, 3) matrix, got {R.shape}")
    M = R.T @ sh_frame_matrix(up)
    sampler = ProbeSampler(probe)
    if isinstance(rng, (int, np.integer)) and not isinstance(rng, bool):
        seed = int(rng)
        if seed < 0:
            raise ValueError(f"rng seed must be >= 0, got {seed}")
    else:
        seed = int(as_generator(rng).integers(0, 2**63 - 1))
    V = len(pts)
    out = np.zeros((V, 3))
    blk = max(1, min(BLOCK, BLOCK_RAYS // samples))
    starts = list(range(0, V, blk))

    def work(ib):
        s = starts[ib]
        out[s:s + blk] = _block(scene, pts[s:s + blk], nrm[s:s + blk], alb[s:s + blk], sampler, M,
                                  samples, seed, ib, odir[s:s + blk])
        return min(blk, V - s)

    nw = thread_count(workers or None)
    # our own threads share the scene (RayScene commits its BVH when built); BLAS threads
    # spinning on top of them made the small (n, 3) @ (3, 3) products 10x slower under load
    with one_blas_thread():
        for done in thread_map(work, range(len(starts)), nw):
            if progress:
                progress(done)
        return out
