"""Images of relit meshes: a pinhole camera, Embree primary rays, a probe background.

A pixel whose primary ray hits triangle f at barycentrics (u, v) shows the
per-vertex exit radiance interpolated as (1 − u − v) B₀ + u B₁ + v B₂ (the
same interpolation the baker's bounces use), times, for a texture bake
(radiance = ρ(x) · (T · L)), the base-colour albedo sampled at the pixel's
interpolated texture coordinates (:meth:`prtbake.texture.Texturing.albedo_at`:
bilinear, the file's wrap modes, sRGB decoded); a pixel whose ray escapes shows
the lighting in that direction: with the lighting turned by R,
L'(ω) = L(Rᵀω), looked up in the probe image in the SH frame
(d_sh = P d_world, ``docs/conventions.md``), bilinearly with the azimuth
wrapped — or, for an analytic light, its SH expansion (the backgrounds of
:mod:`prtbake.lighting.backgrounds`).

The camera looks from ``eye`` at ``target``; ``fov`` is the *vertical* field
of view in degrees; image row 0 is the top.  :func:`frame_mesh` places it so
that the mesh's bounding sphere fills the view, by default from
:func:`default_camera_direction`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .frames import sh_frame_matrix
from .lighting.backgrounds import constant_background, probe_background, sh_background
from .lighting.geometry import latlong_lookup, latlong_pixel

# The backgrounds and the lat-long lookups live in prtbake.lighting; they are
# re-exported here, where the renderer's callers have always found them.
__all__ = [
    "world_to_sh",
    "default_camera_direction",
    "Camera",
    "frame_mesh",
    "latlong_lookup",
    "latlong_pixel",
    "probe_background",
    "sh_background",
    "constant_background",
    "render",
]


#: (3, 3) P with d_sh = P @ d_world (docs/conventions.md).
world_to_sh = sh_frame_matrix


def default_camera_direction(up: str) -> tuple[float, float, float]:
    """World direction from the target towards the default eye: front, a little right and above."""
    return (0.45, 0.5, 1.0) if up == "y" else (0.45, -1.0, 0.5)


def _unit(v, name):
    v = np.asarray(v, dtype=np.float64)
    if v.shape != (3,) or not np.isfinite(v).all():
        raise ValueError(f"{name} must be 3 finite numbers, got {v.tolist() if v.size < 10 else v.shape}")
    n = np.linalg.norm(v)
    if n == 0:
        raise ValueError(f"{name} must not be the zero vector")
    return v / n


@dataclass(frozen=True)
class Camera:
    """A pinhole camera.

    Attributes
    ----------
    eye, target : (3,) float
        World position of the camera and the point it looks at.
    up : (3,) float
        World up hint (the image's vertical); must not be parallel to the view.
    fov : float
        Vertical field of view, degrees, in (0, 179).
    width, height : int
        Image size in pixels.
    """

    eye: tuple
    target: tuple
    up: tuple = (0.0, 1.0, 0.0)
    fov: float = 40.0
    width: int = 160
    height: int = 120

    def __post_init__(self):
        for k in ("eye", "target", "up"):
            v = np.asarray(getattr(self, k), dtype=np.float64)
            if v.shape != (3,) or not np.isfinite(v).all():
                raise ValueError(f"camera {k} must be 3 finite numbers, got {getattr(self, k)!r}")
            object.__setattr__(self, k, tuple(float(x) for x in v))
        if not (0 < float(self.fov) < 179):
            raise ValueError(f"--fov must be in (0, 179) degrees, got {self.fov}")
        for k in ("width", "height"):
            v = getattr(self, k)
            if isinstance(v, bool) or int(v) != v or int(v) < 1:
                raise ValueError(f"camera {k} must be a positive integer, got {v!r}")
            object.__setattr__(self, k, int(v))
        f = np.subtract(self.target, self.eye)
        if np.linalg.norm(f) == 0:
            raise ValueError("camera eye and target must differ")
        if np.linalg.norm(np.cross(f / np.linalg.norm(f), _unit(self.up, "camera up"))) < 1e-9:
            raise ValueError("camera up must not be parallel to the view direction (eye → target)")

    def basis(self):
        """(forward, right, up) orthonormal world vectors of the image plane."""
        f = _unit(np.subtract(self.target, self.eye), "view direction")
        r = np.cross(f, _unit(self.up, "camera up"))
        r /= np.linalg.norm(r)
        u = np.cross(r, f)
        return f, r, u

    def rays(self):
        """Primary rays through pixel centres: origins (n, 3) and unit dirs (n, 3), n = H·W, row-major."""
        f, r, u = self.basis()
        t = np.tan(np.radians(self.fov) / 2)
        aspect = self.width / self.height
        x = (2 * (np.arange(self.width) + 0.5) / self.width - 1) * t * aspect
        y = (1 - 2 * (np.arange(self.height) + 0.5) / self.height) * t
        d = f[None, None, :] + x[None, :, None] * r[None, None, :] + y[:, None, None] * u[None, None, :]
        d = d.reshape(-1, 3)
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        o = np.broadcast_to(np.asarray(self.eye), d.shape).copy()
        return o, d


def frame_mesh(vertices, *, up: str = "y", direction=None, fov: float = 40.0, width: int = 160,
               height: int = 120, margin: float = 1.08, eye=None, target=None) -> Camera:
    """A camera that frames ``vertices``: it looks at their bounding-box centre from far
    enough along ``direction`` that the bounding sphere (× ``margin``) fits the narrower
    field of view.  ``eye``/``target`` override the computed ones.

    ``direction`` (world, from the target towards the eye) defaults to
    :func:`default_camera_direction`; the camera's up is the world up axis.
    """
    v = np.asarray(vertices, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
        raise ValueError(f"vertices must have shape (v, 3) with v >= 1, got {v.shape}")
    lo, hi = v.min(axis=0), v.max(axis=0)
    centre = (lo + hi) / 2 if target is None else np.asarray(target, dtype=np.float64)
    radius = max(float(np.linalg.norm(v - centre, axis=1).max()), 1e-12)
    upv = np.array([0.0, 1.0, 0.0]) if up == "y" else np.array([0.0, 0.0, 1.0])
    if eye is None:
        d = _unit(direction if direction is not None else default_camera_direction(up), "--direction")
        half = np.radians(fov) / 2
        half_min = min(half, np.arctan(np.tan(half) * width / height))
        eye = centre + d * radius * margin / np.sin(half_min)
    eye = np.asarray(eye, dtype=np.float64)
    fwd = centre - eye
    if np.linalg.norm(fwd) > 0 and np.linalg.norm(np.cross(fwd / np.linalg.norm(fwd), upv)) < 1e-6:
        upv = np.array([0.0, 0.0, -1.0]) if up == "y" else np.array([0.0, 1.0, 0.0])
    return Camera(tuple(eye), tuple(centre), tuple(upv), fov, width, height)


def render(scene, faces, vertex_radiance, camera: Camera, background=None, texturing=None) -> np.ndarray:
    """Render per-vertex radiance through a pinhole camera.

    Parameters
    ----------
    scene : prtbake.raycast.RayScene
        The mesh's ray scene (same vertices and faces as ``faces`` indexes).
    faces : (f, 3) int
    vertex_radiance : (v, 3) float
        Linear exit radiance per vertex (e.g. :func:`prtbake.relight.relight`).
    camera : Camera
    background : callable, optional
        World directions (n, 3) → radiance (n, 3) for rays that miss
        (:func:`probe_background`, :func:`sh_background`); default black.
    texturing : prtbake.texture.Texturing, optional
        Multiply each hit by the albedo at its point: ``vertex_radiance`` is
        then the relit ``T · L`` of an ``albedo="texture"`` bake.

    Returns
    -------
    (H, W, 3) float32 linear radiance.
    """
    F = np.asarray(faces)
    B = np.asarray(vertex_radiance, dtype=np.float64)
    if B.ndim != 2 or B.shape[1] != 3:
        raise ValueError(f"vertex_radiance must have shape (v, 3), got {B.shape}")
    if F.ndim != 2 or F.shape[1] != 3:
        raise ValueError(f"faces must have shape (f, 3), got {F.shape}")
    if F.size and F.max() >= len(B):
        raise ValueError(f"faces index vertex {int(F.max())} but vertex_radiance has {len(B)} rows")
    o, d = camera.rays()
    hits = scene.intersect(o, d)
    out = np.zeros((len(d), 3))
    h = np.asarray(hits.hit, dtype=bool)
    if h.any():
        f = F[np.asarray(hits.prim)[h]]
        u = np.asarray(hits.u, dtype=np.float64)[h, None]
        v = np.asarray(hits.v, dtype=np.float64)[h, None]
        out[h] = (1 - u - v) * B[f[:, 0]] + u * B[f[:, 1]] + v * B[f[:, 2]]
        if texturing is not None:
            out[h] *= texturing.albedo_at(F, np.asarray(hits.prim)[h], u[:, 0], v[:, 0])
    if background is not None and (~h).any():
        out[~h] = background(d[~h])
    return out.reshape(camera.height, camera.width, 3).astype(np.float32)
