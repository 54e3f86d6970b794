"""A ground truth per pixel: Monte Carlo at every primary hit, with no SH and no per-vertex interpolation.

The ground truth of :mod:`prtbake.groundtruth` is computed at the mesh's
vertices; interpolated across the triangles like the bake, it shares the
bake's blind spot, the surface between the vertices.  Here every pixel's
primary ray finds its own point p on the mesh, and the radiance there is
estimated from scratch:

* the shading normal n is the barycentric interpolation of the vertex
  normals (normalised), and the albedo ρ the interpolation of the vertex
  albedo — the surface as the bake sees it — or, given a ``texturing``
  (:class:`prtbake.texture.Texturing`), the base-colour texture at p's
  interpolated texture coordinates, at the primary hit and at every bounce's
  hit alike (the truth of a texture bake, whose bounces carry the vertex
  albedo: the difference is part of the error it measures);
* direct light, (ρ/π) ∫ L(ω) V(p, ω) max(0, n·ω) dω, by
  :func:`prtbake.groundtruth.ground_truth_radiance` (probe × cosine
  sampling, balance heuristic) at p;
* for ``bounces`` K > 0 (the ``interreflected`` transfer), K diffuse
  bounces as a path tracer: from p a cosine-distributed direction about n
  (its weight (ρ/π) cos / pdf is exactly ρ), the closest hit q, the direct
  light at q by the same estimator, and on from q.  A path ends where its
  ray escapes (the sky is already the direct term) or meets the back of a
  face (occluded, as in the baker).

Rays start at p + ε N, with N the face's geometric normal turned to n's
side and ε the scene's scale-aware offset (:class:`prtbake.raycast.RayScene`).

Noise: every pixel is estimated twice, from two independent halves of the
samples; the truth is their mean and ``|A − B| / 2`` estimates its standard
error per pixel (E[(A − B)²/4] is the variance of (A + B)/2), so an error
measured against the truth can take the truth's own noise out
(:func:`relative_rmse`).

Determinism: pixels are taken in tiles of :data:`TILE` mesh pixels, and
tile t, half h draws from seeds derived from (seed, t, h) alone, so the
image does not depend on the number of threads.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .groundtruth import LUMINANCE, ground_truth_radiance
from .sampling import square_to_cosine_hemisphere

__all__ = ["PixelTruth", "TILE", "pixel_ground_truth", "relative_rmse", "surface_at_hits"]

#: Mesh pixels per tile (one set of seeds per tile and half).
TILE = 2048


@dataclass(frozen=True)
class PixelTruth:
    """A per-pixel ground-truth image and its noise.

    Attributes
    ----------
    image : (H, W, 3) float32
        Linear radiance: the mean of the two halves on mesh pixels, the
        background (or 0) elsewhere.
    half_difference : (H, W, 3) float32
        (A − B) / 2 of the two halves (0 off the mesh); its magnitude,
        :attr:`noise`, estimates the standard error of ``image`` per pixel.
    mask : (H, W) bool
        Pixels whose primary ray hits the mesh.
    samples : int
        Direct-light directions per pixel (both halves together).
    bounces : int
        Diffuse bounces after the direct term.
    paths : int
        Bounce paths per pixel (both halves together; 0 without bounces).
    """

    image: np.ndarray
    half_difference: np.ndarray
    mask: np.ndarray
    samples: int
    bounces: int
    paths: int

    @property
    def noise(self) -> np.ndarray:
        """(H, W, 3) standard error of ``image`` per pixel, ``|A − B| / 2``."""
        return np.abs(self.half_difference)

    @property
    def relative_noise(self) -> float:
        """The truth's RMS standard error of luminance over its mesh pixels, relative to their RMS luminance
        (what :func:`relative_rmse` takes out); 0 without mesh pixels or light."""
        m = self.mask
        yt = self.image[m].astype(np.float64) @ LUMINANCE
        se = self.half_difference[m].astype(np.float64) @ LUMINANCE
        return float(np.sqrt(np.mean(se**2) / np.mean(yt**2))) if m.any() and np.any(yt) else 0.0


def surface_at_hits(hits, vertices, faces, normals, albedo, face_normals, texturing=None):
    """(points, shading normals, albedo, offset directions) at the hit rows of ``hits``.

    ``hits`` a :class:`prtbake.raycast.Hits`; every input row must have hit.
    The offset direction is the unit face normal turned to the side of the
    shading normal.  The albedo is the vertex albedo interpolated, or with
    ``texturing`` the texture's at the hit.
    """
    f = faces[hits.prim]
    u = hits.u[:, None]
    v = hits.v[:, None]
    w0 = 1.0 - u - v

    def interp(a):
        return w0 * a[f[:, 0]] + u * a[f[:, 1]] + v * a[f[:, 2]]

    p = interp(vertices)
    n = interp(normals)
    ln = np.linalg.norm(n, axis=1, keepdims=True)
    fn = face_normals[hits.prim]
    fn = fn / np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-300)
    # where the corner normals cancel (a fold), the face's own normal
    n = np.where(ln > 1e-12, n / np.maximum(ln, 1e-300), fn)
    od = fn * np.where(np.einsum("ij,ij->i", fn, n) < 0, -1.0, 1.0)[:, None]
    rho = interp(albedo) if texturing is None else texturing.albedo_at(faces, hits.prim, hits.u, hits.v)
    return p, n, rho, od


def _seed(*key: int) -> int:
    return int(np.random.SeedSequence(list(key)).generate_state(1, dtype=np.uint64)[0] >> np.uint64(1))


def _cosine_dirs(normals, rng):
    from .bake import tangent_frames

    local = square_to_cosine_hemisphere(rng.random((len(normals), 2)), mapping="polar")
    return np.einsum("mij,mj->mi", tangent_frames(normals), local)


def _estimate(scene, surf, arrays, probe, kw, samples, bounces, paths, key):
    """One half's radiance (m, 3) at the tile's points ``surf`` (see the module docstring)."""
    vertices, faces, normals, albedo, texturing = arrays
    p, n, rho, od = surf
    out = ground_truth_radiance(scene, p, n, rho, probe, samples=samples, rng=_seed(*key, 0), origin_dirs=od, **kw)
    if bounces == 0 or paths == 0:
        return out
    m = len(p)
    rng = np.random.default_rng(_seed(*key, 1))
    # `paths` paths start at each pixel's point; path_id says which path each live row continues
    path_id = np.arange(m * paths)
    start = path_id // paths
    cur = (p[start], n[start], rho[start], od[start])
    beta = rho[start].copy()  # the path's throughput: the albedos met so far (ρ per cosine-sampled bounce)
    acc = np.zeros((m * paths, 3))
    for k in range(bounces):
        cp, cn, _, cod = cur
        hits = scene.intersect(scene.offset_origins(cp, cod), _cosine_dirs(cn, rng))
        go = np.flatnonzero(hits.front)  # escaped: the sky is the direct term; a back face: occluded
        if len(go) == 0:
            break
        cur = surface_at_hits(_take(hits, go), vertices, faces, normals, albedo, scene.face_normals, texturing)
        direct = ground_truth_radiance(scene, cur[0], cur[1], cur[2], probe, samples=2, rng=_seed(*key, 2, k),
                                       origin_dirs=cur[3], **kw)
        path_id = path_id[go]
        beta = beta[go]
        acc[path_id] += beta * direct
        beta = beta * cur[2]
    return out + acc.reshape(m, paths, 3).mean(axis=1)


def _take(hits, rows):
    return type(hits)(hit=hits.hit[rows], prim=hits.prim[rows], u=hits.u[rows], v=hits.v[rows], t=hits.t[rows],
                      front=hits.front[rows])


def pixel_ground_truth(scene, vertices, faces, normals, albedo, probe, camera, *, up: str = "y", rotation=None,
                       samples: int = 256, bounces: int = 0, paths: int | None = None, seed: int = 0,
                       background=None, workers: int | None = None, progress=None, texturing=None) -> PixelTruth:
    """Per-pixel ground truth of the mesh under a probe, through ``camera`` (see the module docstring).

    Parameters
    ----------
    scene : prtbake.raycast.RayScene
        The mesh's ray scene (``vertices``/``faces``).
    vertices, normals : (v, 3) float
        World positions and unit vertex normals (the bake's).
    faces : (f, 3) int
    albedo : (v, 3) float
        Linear albedo per vertex.
    probe : (H, W, 3) float
        Lat-long probe in the SH frame, finite and ≥ 0.
    camera : prtbake.render.Camera
    up : {"y", "z"}
    rotation : (3, 3) float, optional
        Turn the lighting by R in the SH frame, as :func:`prtbake.relight.relight`.
    samples : int
        Direct-light directions per pixel, even, ≥ 4 (two halves of ≥ 2).
    bounces : int
        Diffuse bounces (0: shadowed direct light only).
    paths : int, optional
        Bounce paths per pixel, even (default ``max(2, samples // 4)`` rounded
        to even); ignored without bounces.
    seed : int
        ≥ 0; the image depends on it and nothing else random.
    background : callable, optional
        World directions (n, 3) → radiance (n, 3) for pixels off the mesh.
    workers : int, optional
        Threads for the rays; the result does not depend on it.
    progress : callable, optional
        Called with the number of mesh pixels finished after each tile.
    texturing : prtbake.texture.Texturing, optional
        The albedo per point from a base-colour texture (module docstring).
    """
    for name, val, lo in (("samples", samples, 4), ("bounces", bounces, 0), ("seed", seed, 0)):
        if isinstance(val, bool) or not isinstance(val, (int, np.integer)) or val < lo:
            raise ValueError(f"{name} must be an integer >= {lo}, got {val!r}")
    if samples % 2:
        raise ValueError(f"samples must be even (two independent halves), got {samples}")
    if paths is None:
        paths = max(2, (samples // 4) // 2 * 2)
    if isinstance(paths, bool) or not isinstance(paths, (int, np.integer)) or paths < 2 or paths % 2:
        raise ValueError(f"paths must be an even integer >= 2, got {paths!r}")
    paths = int(paths) if bounces else 0
    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int64)
    N = np.asarray(normals, dtype=np.float64)
    A = np.asarray(albedo, dtype=np.float64)
    if N.shape != V.shape or A.shape != V.shape:
        raise ValueError(f"normals {N.shape} and albedo {A.shape} must have the shape of vertices {V.shape}")
    kw = dict(up=up, rotation=rotation, workers=workers)

    def halves(sub, _dirs, t):
        surf = surface_at_hits(sub, V, F, N, A, scene.face_normals, texturing)
        return [_estimate(scene, surf, (V, F, N, A, texturing), probe, kw, samples // 2, bounces, paths // 2,
                          (int(seed), t, half)) for half in (0, 1)]

    return tiled_truth(scene, camera, halves, background=background, progress=progress, samples=samples,
                       bounces=bounces, paths=paths)


def tiled_truth(scene, camera, halves, *, background=None, progress=None, samples: int, bounces: int = 0,
                paths: int = 0) -> PixelTruth:
    """The :class:`PixelTruth` through ``camera``, its mesh pixels estimated a tile at a time.

    ``halves(hits, directions, t)`` gives the two independent half
    estimates, (k, 3) each, for tile ``t``'s hits and their camera rays'
    directions; their mean is the image and half
    their difference the noise estimate.  Pixels that miss take
    ``background(directions)`` (or 0).
    """
    o, d = camera.rays()
    hits = scene.intersect(o, d)
    h = np.flatnonzero(hits.hit)
    img = np.zeros((len(d), 3))
    half_diff = np.zeros((len(d), 3))
    for t, s in enumerate(range(0, len(h), TILE)):
        sel = h[s:s + TILE]
        h0, h1 = halves(_take(hits, sel), d[sel], t)
        img[sel] = 0.5 * (h0 + h1)
        half_diff[sel] = 0.5 * (h0 - h1)
        if progress:
            progress(len(sel))
    if background is not None and len(h) < len(d):
        miss = np.flatnonzero(~hits.hit)
        img[miss] = background(d[miss])
    shape = (camera.height, camera.width)
    return PixelTruth(image=img.reshape(shape + (3,)).astype(np.float32),
                      half_difference=half_diff.reshape(shape + (3,)).astype(np.float32),
                      mask=hits.hit.reshape(shape), samples=int(samples), bounces=int(bounces), paths=int(paths))


def relative_rmse(image, truth: PixelTruth, *, denoise: bool = True) -> float:
    """Relative RMSE of luminance over the mesh pixels of ``image`` against ``truth``.

    ``sqrt(mean((Y − Y_t)²) / mean(Y_t²))`` over ``truth.mask``, with Y the
    Rec. 709 luminance.  With ``denoise`` the truth's own variance (the
    squared luminance of its ``half_difference``) is taken out of the numerator, so the figure
    estimates the error against the noise-free truth (clamped at 0).
    """
    x = np.asarray(image, dtype=np.float64)
    if x.shape != truth.image.shape:
        raise ValueError(f"image must have shape {truth.image.shape} like the truth, got {x.shape}")
    m = truth.mask
    if not m.any():
        raise ValueError("the truth has no mesh pixels: nothing to compare")
    y = x[m] @ LUMINANCE
    yt = truth.image[m].astype(np.float64) @ LUMINANCE
    num = float(np.mean((y - yt) ** 2))
    if denoise:
        num = max(0.0, num - float(np.mean((truth.half_difference[m].astype(np.float64) @ LUMINANCE) ** 2)))
    den = float(np.mean(yt ** 2))
    return float(np.sqrt(num / den)) if den > 0 else float("inf")
