"""Bakes for the studies: timed bakes, converged references, ground truth, error measures.

Error measures (all computed here, used by every study)
-------------------------------------------------------
* :func:`rel_l2` — ‖a − b‖₂ / ‖b‖₂ over every vertex, channel and
  coefficient: the transfer-vector relative L2.
* :func:`tol_error` — √(mean over vertex rows of ‖(T − T_ref)/ρ‖²) /
  :data:`prtbake.bake.OPEN_NORM`: the unit of ``bake(..., tol=)``, which
  measures the unit-albedo transfer's error as a fraction of a fully open
  white vertex's transfer norm.
* relit errors are :func:`rel_l2` of (v, 3) linear radiance.

References are the mean of ``replicates`` independent bakes (different
seeds: independent Owen scrambles and per-vertex rotations).  The spread of
the replicates estimates the mean's own error without knowing the truth:
for R replicates, ‖mean − truth‖² ≈ Σ_r ‖T_r − mean‖² / (R (R − 1)).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

__all__ = ["warm_up", "timed_bake", "Reference", "reference_bake", "transfer_energy", "albedo_rows", "tol_error",
           "tol_error_rows", "rel_l2", "relit", "GroundTruth", "ground_truth", "GROSS_DEVIATION", "GROSS_FRACTION",
           "gross_disagreement"]


# ----------------------------------------------------------------------------
# bakes and references
# ----------------------------------------------------------------------------
def warm_up(mesh) -> None:
    """One tiny bake so imports, thread pools and BLAS start before anything is timed."""
    from ...bake import bake

    bake(mesh, samples=16)


def timed_bake(mesh, seed: int, **kw):
    """(wall seconds of the whole ``bake()`` call, TransferFile); the mesh is already loaded."""
    from ...bake import bake

    t0 = time.perf_counter()
    tf = bake(mesh, seed=seed, **kw)
    return time.perf_counter() - t0, tf


@dataclass
class Reference:
    """A converged bake: the mean of independent replicates and its own error estimate."""

    transfer: np.ndarray  # (v, c) or (v, 3, c) float64, the mean
    replicates: list  # the replicates' transfers (float64)
    samples: int
    seconds: float
    n_bands: int
    mode: str

    @property
    def own_rel_error(self) -> float:
        """Estimated ‖mean − truth‖ / ‖mean‖ from the replicates' spread."""
        R = len(self.replicates)
        ss = sum(float(np.sum((t - self.transfer) ** 2)) for t in self.replicates)
        return math.sqrt(ss / (R * (R - 1))) / float(np.linalg.norm(self.transfer))

    def own_tol_error(self, rho, n_bands: int | None = None) -> float:
        """The mean's estimated error in :func:`tol_error` units (over its first ``n_bands`` bands)."""
        R = len(self.replicates)
        c = (n_bands or self.n_bands) ** 2
        ss = sum(_row_sq((t - self.transfer)[..., :c], rho).mean() for t in self.replicates)
        return math.sqrt(ss / (R * (R - 1))) / _open_norm()

    def band_energy(self) -> tuple[np.ndarray, np.ndarray]:
        """(n_bands,) mean over vertex rows of Σ_m T_lm², raw and noise-corrected.

        The mean's noise adds its own energy to every band; its expected
        energy is estimated from the replicates' spread and subtracted
        (clipped at 0), which matters in the high bands of a visibility tail.
        """
        from ... import sh

        n = self.n_bands
        band = sh.band_of_each(n)
        flat = self.transfer.reshape(-1, n * n)
        R = len(self.replicates)
        noise = sum((t - self.transfer).reshape(-1, n * n) ** 2 for t in self.replicates) / (R * (R - 1))
        raw = np.array([np.sum(flat[:, band == l] ** 2, axis=1).mean() for l in range(n)])
        nse = np.array([np.sum(noise[:, band == l], axis=1).mean() for l in range(n)])
        return raw, np.maximum(raw - nse, 0.0)


def reference_bake(mesh, *, mode: str, n_bands: int, samples: int, replicates: int = 2, bounces=None,
                   seed0: int = 1000) -> Reference:
    """Mean of ``replicates`` bakes at ``samples`` with the default sampler (seeds seed0, seed0+1, …)."""
    from ...bake import bake

    t0 = time.perf_counter()
    reps = []
    for r in range(replicates):
        tf = bake(mesh, n_bands=n_bands, mode=mode, bounces=bounces, samples=samples, seed=seed0 + r)
        reps.append(tf.transfer.astype(np.float64))
    mean = sum(reps) / len(reps)
    return Reference(mean, reps, samples, time.perf_counter() - t0, n_bands, mode)


def _open_norm() -> float:
    from ...bake import OPEN_NORM

    return OPEN_NORM


def transfer_energy(mesh, *, samples: int = 4096, seed: int = 0, block: int = 256) -> np.ndarray:
    """(v,) ‖f‖² = ∫ (V(ω) max(0, cos θ)/π)² dω per vertex, unit albedo, over all bands.

    An estimate independent of the baker's projection: its own rays
    (through :class:`prtbake.raycast.RayScene` from the baker's origins,
    :func:`prtbake.bake.ray_origin_dirs`), a jittered ``samples``-point grid
    per vertex mapped to the cosine-weighted hemisphere (polar map), a fresh
    jitter and turn about the normal per vertex, estimator mean(V cos/π).
    With it the truncation error of keeping n bands is measured including
    every band beyond the reference's: ‖f‖² − Σ_{l<n} ‖T_l‖².
    """
    from ...bake import ray_origin_dirs, tangent_frames
    from ...raycast import RayScene
    from ...sampling import square_to_cosine_hemisphere, stratified_square

    scene = RayScene(mesh.vertices, mesh.faces)
    origins = scene.to_internal(scene.offset_origins(mesh.vertices, ray_origin_dirs(mesh)))
    frames = tangent_frames(mesh.normals)
    out = np.zeros(mesh.n_vertices)
    for b0 in range(0, mesh.n_vertices, block):
        ids = np.arange(b0, min(b0 + block, mesh.n_vertices))
        rng = np.random.default_rng([seed, b0])
        local = np.stack([square_to_cosine_hemisphere(stratified_square(samples, rng), mapping="polar")
                          for _ in ids])  # (m, S, 3)
        alpha = rng.random(len(ids)) * 2 * np.pi
        ca, sa = np.cos(alpha)[:, None], np.sin(alpha)[:, None]
        x, y = local[..., 0] * ca - local[..., 1] * sa, local[..., 0] * sa + local[..., 1] * ca
        local = np.stack([x, y, local[..., 2]], axis=-1)
        world = np.einsum("mij,msj->msi", frames[ids], local)
        o = np.repeat(origins[ids], samples, axis=0)
        occ = scene.occluded_internal(np.ascontiguousarray(o, dtype=np.float32),
                                      np.ascontiguousarray(world.reshape(-1, 3), dtype=np.float32))
        out[ids] = np.mean(np.where(occ.reshape(len(ids), samples), 0.0, local[..., 2] / np.pi), axis=1)
    return out


def albedo_rows(mesh, transfer_shape) -> np.ndarray:
    """ρ per row of a transfer reshaped to (rows, c): (v,) for (v, c), (3v,) for (v, 3, c)."""
    if len(transfer_shape) == 2:
        return np.asarray(mesh.albedo[:, 0], dtype=np.float64)
    return np.asarray(mesh.albedo, dtype=np.float64).reshape(-1)


def _row_sq(diff: np.ndarray, rho) -> np.ndarray:
    c = diff.shape[-1]
    d = diff.reshape(-1, c)
    r = np.asarray(rho, dtype=np.float64).reshape(-1)
    r = np.where(r > 0, r, 1.0)
    return np.sum(d * d, axis=1) / (r * r)


def tol_error(T, T_ref, rho) -> float:
    """√(mean over rows ‖(T − T_ref)/ρ‖²) / OPEN_NORM: the unit of ``bake(tol=...)``.

    Only the coefficients both arrays have are compared (the reference may
    have more bands).
    """
    c = T.shape[-1]
    return math.sqrt(_row_sq(np.asarray(T, np.float64) - np.asarray(T_ref, np.float64)[..., :c], rho).mean()) \
        / _open_norm()


def tol_error_rows(T, T_ref, rho) -> np.ndarray:
    """Per vertex row ‖(T − T_ref)/ρ‖ / OPEN_NORM (the per-vertex quantity ``tol`` bounds), (rows,)."""
    c = T.shape[-1]
    return np.sqrt(_row_sq(np.asarray(T, np.float64) - np.asarray(T_ref, np.float64)[..., :c], rho)) \
        / _open_norm()


def rel_l2(a, b) -> float:
    """‖a − b‖₂ / ‖b‖₂ over all elements (b truncated to a's last axis when it is longer)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)[..., : a.shape[-1]]
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def relit(transfer, light) -> np.ndarray:
    """(v, 3) exit radiance T · L with both truncated to the smaller band count (exact)."""
    from ...relight import relight

    T = np.asarray(transfer, dtype=np.float64)
    L = np.asarray(light, dtype=np.float64)
    c = min(T.shape[-1], L.shape[0])
    return relight(T[..., :c], L[:c], on_mismatch="ignore")


# ----------------------------------------------------------------------------
# ground truth on a subset of vertices
# ----------------------------------------------------------------------------
@dataclass
class GroundTruth:
    """Ground-truth radiance on a vertex subset: the mean of two independent renders and its noise."""

    ids: np.ndarray  # (k,) vertex ids
    radiance: np.ndarray  # (k, 3) mean of two independent estimates
    noise: float  # estimated relative L2 error of ``radiance``
    samples: int  # per vertex per estimate
    seconds: float
    probe: str = ""
    extra: dict = field(default_factory=dict)


def ground_truth(mesh, image, *, n_vertices: int, samples: int, seed: int = 0, probe_label: str = "") \
        -> GroundTruth:
    """Direct radiance of ``n_vertices`` random vertices by :func:`prtbake.groundtruth.ground_truth_radiance`.

    Two independent estimates (seeds ``seed`` and ``seed + 1``) are averaged;
    their difference gives the average's own error: ‖(g₁ − g₂)/2‖ / ‖g‖.
    """
    from ...bake import ray_origin_dirs
    from ...groundtruth import ground_truth_radiance
    from ...raycast import RayScene

    live = np.flatnonzero(~np.asarray(mesh.orphan))
    rng = np.random.default_rng(seed)
    ids = np.sort(rng.choice(live, size=min(n_vertices, len(live)), replace=False))
    scene = RayScene(mesh.vertices, mesh.faces)
    t0 = time.perf_counter()
    args = (scene, mesh.vertices[ids], mesh.normals[ids], mesh.albedo[ids], image)
    od = ray_origin_dirs(mesh)[ids]  # rays start where the baker's do
    g1 = ground_truth_radiance(*args, up=mesh.up, samples=samples, rng=seed, origin_dirs=od)
    g2 = ground_truth_radiance(*args, up=mesh.up, samples=samples, rng=seed + 1, origin_dirs=od)
    g = 0.5 * (g1 + g2)
    noise = float(np.linalg.norm(g1 - g2) / 2.0 / np.linalg.norm(g))
    return GroundTruth(ids, g, noise, samples, time.perf_counter() - t0, probe_label)


#: a vertex where the converged bake and the ground truth differ by more than this (relative luminance) ...
GROSS_DEVIATION = 0.3
#: ... on more than this fraction of the ground-truth vertices means they do not model the same thing there
GROSS_FRACTION = 0.05


def gross_disagreement(radiance, gt: GroundTruth) -> float:
    """Fraction of the ground-truth vertices where ``radiance`` (v, 3) deviates by > GROSS_DEVIATION.

    Relative luminance deviation, the denominator floored at 5 % of the mean
    (dark vertices).  With a converged many-band bake this is well under 1 %
    on every study mesh whose geometry both renderers treat alike; a large
    value flags a modelling difference (e.g. ray origins at split creases),
    not a sampling or band-limit error.
    """
    from ...groundtruth import LUMINANCE

    b = np.asarray(radiance, dtype=np.float64)[gt.ids] @ LUMINANCE
    g = gt.radiance @ LUMINANCE
    den = np.maximum(g, 0.05 * float(g.mean()) + 1e-300)
    return float(np.mean(np.abs(b - g) / den > GROSS_DEVIATION))
