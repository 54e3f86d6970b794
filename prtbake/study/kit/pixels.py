"""The per-pixel ground truth as a study's yardstick: one truth image per mesh and probe, every bake through it.

A ground truth at a subset of vertices compares the bake where the bake is
exact by construction (at its own vertices) and misses whatever happens
between them.  :func:`pixel_yardstick` renders one per-pixel ground truth
(:func:`prtbake.pixeltruth.pixel_ground_truth`) of a mesh under a probe, at
a small image, and keeps each mesh pixel's face and barycentric weights, so
that every bake of the study is compared through the same pixels by one
interpolation (no ray per bake): :meth:`PixelYardstick.error` is
:func:`prtbake.pixeltruth.relative_rmse` of the relit radiance, interpolated
exactly as :func:`prtbake.render.render` does, with the truth's noise taken out.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from .bakes import GROSS_DEVIATION

__all__ = ["GT_SIZE", "PixelYardstick", "pixel_yardstick"]

#: The studies' truth image (width, height): a few thousand mesh pixels, enough for a relative RMSE whose own
#: noise (taken out) is small beside the errors the studies compare, at a fraction of a bake's cost.
GT_SIZE = (96, 72)


@dataclass(frozen=True)
class PixelYardstick:
    """A per-pixel ground truth and the interpolation that brings per-vertex radiance to its pixels.

    Attributes
    ----------
    truth : prtbake.pixeltruth.PixelTruth
    corners : (p, 3) int64
        The vertices of the face each mesh pixel (row-major over ``truth.mask``) sees.
    weights : (p, 3) float64
        Their barycentric weights at the pixel's hit.
    seconds : float
        Wall time of the truth.
    probe : str
    """

    truth: object
    corners: np.ndarray
    weights: np.ndarray
    seconds: float
    probe: str = ""

    @property
    def samples(self) -> int:
        """Direct-light samples per pixel (both halves)."""
        return int(self.truth.samples)

    @property
    def pixels(self) -> int:
        """Mesh pixels compared."""
        return int(self.corners.shape[0])

    @property
    def noise(self) -> float:
        """The truth's relative noise (:attr:`prtbake.pixeltruth.PixelTruth.relative_noise`)."""
        return float(self.truth.relative_noise)

    def image(self, radiance) -> np.ndarray:
        """(H, W, 3) float64 image of per-vertex radiance ``radiance`` (v, 3) through the truth's pixels."""
        B = np.asarray(radiance, dtype=np.float64)
        if B.ndim != 2 or B.shape[1] != 3:
            raise ValueError(f"radiance must have shape (v, 3), got {B.shape}")
        m = self.truth.mask
        out = np.zeros(m.shape + (3,))
        out[m] = np.einsum("pk,pkc->pc", self.weights, B[self.corners])
        return out

    def error(self, radiance) -> float:
        """Relative RMSE of luminance against the truth over its mesh pixels, the truth's noise taken out."""
        from ...pixeltruth import relative_rmse

        return relative_rmse(self.image(radiance), self.truth)

    def gross_fraction(self, radiance, deviation: float = GROSS_DEVIATION) -> float:
        """Fraction of the mesh pixels where ``radiance`` and the truth differ in luminance by more than
        ``deviation`` of the truth plus three of the pixel's own standard errors (a difference the truth's
        noise cannot explain)."""
        from ...groundtruth import LUMINANCE

        m = self.truth.mask
        y = self.image(radiance)[m] @ LUMINANCE
        yt = self.truth.image[m].astype(np.float64) @ LUMINANCE
        se = np.abs(self.truth.half_difference[m].astype(np.float64) @ LUMINANCE)
        return float(np.mean(np.abs(y - yt) > deviation * np.abs(yt) + 3.0 * se)) if len(yt) else 0.0


def pixel_yardstick(mesh, image, *, size=GT_SIZE, samples: int = 256, seed: int = 0, probe_label: str = "",
                    direction=None) -> PixelYardstick:
    """The per-pixel ground truth of ``mesh`` under lat-long ``image`` (SH frame), through the camera that
    :func:`prtbake.render.frame_mesh` frames it with at ``size`` (width, height), ``samples`` per pixel."""
    from ...pixeltruth import pixel_ground_truth
    from ...raycast import RayScene
    from ...render import frame_mesh

    w, h = size
    cam = frame_mesh(mesh.vertices, up=mesh.up, width=w, height=h, direction=direction)
    scene = RayScene(mesh.vertices, mesh.faces)
    t0 = time.perf_counter()
    truth = pixel_ground_truth(scene, mesh.vertices, mesh.faces, mesh.normals, mesh.albedo, image, cam, up=mesh.up,
                               samples=samples, seed=seed)
    seconds = time.perf_counter() - t0
    o, d = cam.rays()
    hits = scene.intersect(o, d)
    hit = np.asarray(hits.hit, dtype=bool)
    if not np.array_equal(hit.reshape(truth.mask.shape), truth.mask):
        raise RuntimeError("the primary rays hit other pixels than the truth's")  # one scene, one camera
    F = np.asarray(mesh.faces, dtype=np.int64)
    u = np.asarray(hits.u, dtype=np.float64)[hit]
    v = np.asarray(hits.v, dtype=np.float64)[hit]
    return PixelYardstick(truth=truth, corners=F[np.asarray(hits.prim)[hit]],
                          weights=np.stack([1.0 - u - v, u, v], axis=1), seconds=seconds, probe=probe_label)
