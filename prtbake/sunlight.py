"""Relighting with compact lights split out of SH: the residual's SH product plus each light in closed form.

For a rotation R of the lighting (a light from s now comes from R s), the
exit radiance of vertex p with normal n and albedo ρ is

    B(p) = T(p) · D(R) L_res + Σ_k (ρ/π) E_k C(n · R s_k, α_k) V(p, R s_k, α_k)
           [+ T_bounce(p) · D(R) L_k   for interreflected transfer]

with L_res the residual SH light (:func:`prtbake.lighting.compact.split_lighting`),
E_k the light's irradiance at normal incidence, C the clamped cosine averaged
over the light's disk (:func:`disk_cosine`, exact also where the disk
straddles the horizon of n), and V the visible fraction of the disk
(``visibility.lookup(direction, radius)``: the baked visibility maps of
:mod:`prtbake.visibility`, or :class:`RayVisibility`, ray traced).  The
product ⟨cos⁺⟩⟨V⟩ over the disk is exact for a disk wholly above the horizon
that is wholly visible or wholly hidden; inside a penumbra it is the usual
separable approximation, which is what keeps the penumbra's width that of
the disk.

The bounce term: interreflected transfer keeps only the total T = T_direct
+ T_bounce, so the direct part is rebuilt from the visibility itself
(:func:`direct_transfer`, a quadrature of V cos⁺ y over the sphere) and the
light's indirect part goes through T − T_direct, which is smooth, with the
light's own SH form.

The compact lights' ground truth (:func:`compact_truth`) samples each disk
explicitly (next-event estimation), which a sun needs: a hemisphere sampler
would find a 0.27° disk once in 10⁵ rays.
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np

from .frames import from_sh_frame, to_sh_frame

__all__ = ["VisibilityLookup", "RayVisibility", "disk_cosine", "disk_above_horizon", "cone_directions",
           "light_weight", "light_radiance", "SplitRelighter",
           "direct_transfer", "compact_truth", "DIRECT_TRANSFER_DIRECTIONS", "RAY_VISIBILITY_SAMPLES",
           "transfer_visibility", "split_for_transfer", "relighter_for_transfer", "relight_split",
           "record_light_split", "traced_maps"]

#: Rays per point and disk of :class:`RayVisibility` where no maps were baked: the visible fraction
#: of a half-shadowed disk to ±1/64, finer than the 1/2⁸ of an 8-bit display.
RAY_VISIBILITY_SAMPLES = 64
#: Directions of the quadrature that rebuilds the direct transfer from the visibility (the
#: bounce term needs T_direct at the transfer's bands, ≤ 16: 1024 points hold l ≤ 16 to ~1 %).
DIRECT_TRANSFER_DIRECTIONS = 1024


class VisibilityLookup(Protocol):
    """What the relighting needs of a visibility: the visible fraction of a cone, per vertex."""

    def lookup(self, direction, radius: float) -> np.ndarray:
        """(v,) float64 in [0, 1]: the visible fraction of the cone of half-angle ``radius`` about the
        unit SH-frame ``direction``."""


def disk_cosine(cos_beta, radius: float) -> np.ndarray:
    """(v,) irradiance of a uniform disk of angular radius ``radius`` at angle β from n, over its E.

    That is ∫_disk max(0, n·ω) dω / ∫_disk (ω·s) dω, so that (ρ/π) E times
    it is the disk's unshadowed exit radiance.  Wholly above the horizon
    (β ≤ π/2 − α) it is cos β exactly (the cap's first moment is
    π sin²α · s); wholly below it is 0; in between the closed form of the
    irradiance of a spherical cap on a tilted plane (Snyder 1996, "Area light
    sources for real-time graphics"; as written in Lagarde & de Rousiers
    2014, "Moving Frostbite to PBR", eq. 19), over the cap's π sin²α.
    ``radius`` 0 is the point light, max(0, cos β).
    """
    c = np.asarray(cos_beta)
    c = c if c.dtype in (np.float32, np.float64) else c.astype(np.float64)
    a = float(radius)
    if a <= 0.0:
        return np.maximum(c, 0.0)
    s2 = math.sin(a) ** 2
    out = np.maximum(c, 0.0)
    mid = np.abs(c) <= math.sin(a)  # the disk straddles the horizon
    if mid.any():
        cm = np.clip(c[mid], -1.0, 1.0)
        sn = np.sqrt(np.maximum(1.0 - cm * cm, 1e-300))
        x = math.sqrt(1.0 / s2 - 1.0)  # cot α
        y = np.clip(-x * cm / sn, -1.0, 1.0)
        sy = sn * np.sqrt(1.0 - y * y)
        ill = (cm * np.arccos(y) - x * sy) * s2 + np.arctan(sy / x)
        out[mid] = np.maximum(ill, 0.0) / (math.pi * s2)
    return out


def disk_above_horizon(cos_beta, radius: float) -> np.ndarray:
    """(v,) the fraction of a disk of angular ``radius`` at angle β from n that lies above n's horizon.

    The disk taken flat (small radius): a circle of radius α cut by a chord
    at distance h = π/2 − β from its centre, the fraction above it
    1 − (acos(h/α) − (h/α)√(1 − h²/α²))/π.
    """
    c = np.clip(np.asarray(cos_beta, dtype=np.float64), -1.0, 1.0)
    a = float(radius)
    if a <= 0.0:
        return (c > 0).astype(np.float64)
    x = np.clip((math.pi / 2 - np.arccos(c)) / a, -1.0, 1.0)
    return 1.0 - (np.arccos(x) - x * np.sqrt(1.0 - x * x)) / math.pi


def cone_directions(direction, radius: float, n: int) -> np.ndarray:
    """(n, 3) directions uniform in solid angle over the cap of ``radius`` about ``direction``.

    A deterministic spiral (golden angle in φ, cos θ stratified): the same
    n directions every call, so that a lookup is a fixed quadrature.
    """
    d = np.asarray(direction, dtype=np.float64)
    d = d / np.linalg.norm(d)
    if radius <= 0.0 or n <= 1:
        return d[None, :].copy()
    k = np.arange(n) + 0.5
    z = 1.0 - (1.0 - math.cos(radius)) * k / n
    phi = k * math.pi * (3.0 - math.sqrt(5.0))
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    local = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)
    return local @ _frame(d)


def _frame(d: np.ndarray) -> np.ndarray:
    """(3, 3) rows t, b, d: an orthonormal frame whose third row is the unit ``d``."""
    a = np.array([1.0, 0.0, 0.0]) if abs(d[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    t = np.cross(a, d)
    t /= np.linalg.norm(t)
    return np.stack([t, np.cross(d, t), d])


class RayVisibility:
    """A visibility traced on demand: each lookup shoots ``samples`` rays over the disk from every point.

    The reference the baked visibility maps are checked against, and the
    visibility of points that are not vertices (the penumbra study's
    lines across a shadow edge).

    Parameters
    ----------
    scene : prtbake.raycast.RayScene
    points, origin_dirs : (v, 3) float
        World positions and the directions their ray origins are offset
        along (the normals, or :func:`prtbake.bake.ray_origin_dirs`).
    up : {"y", "z"}
        World up axis (the SH pole).
    samples : int
        Rays per point over a disk of radius > 0 (one ray for a point light).
    """

    def __init__(self, scene, points, origin_dirs, *, up: str = "y", samples: int = 64):
        self.scene = scene
        self.up = up
        self.samples = int(samples)
        self.origins32 = scene.to_internal(scene.offset_origins(points, origin_dirs))

    def lookup(self, direction, radius: float, samples: int | None = None) -> np.ndarray:
        """(v,) the fraction of ``samples`` (default the instance's) rays over the disk that escape."""
        dirs = from_sh_frame(cone_directions(direction, radius, samples or self.samples), self.up)
        m = len(dirs)
        v = len(self.origins32)
        o = np.ascontiguousarray(np.repeat(self.origins32, m, axis=0))
        d = np.ascontiguousarray(np.tile(dirs, (v, 1)), dtype=np.float32)
        hit = self.scene.occluded_internal(o, d).reshape(v, m)
        return 1.0 - hit.mean(axis=1)


def direct_transfer(visibility: VisibilityLookup, normals_sh, n_bands: int,
                    directions: int = DIRECT_TRANSFER_DIRECTIONS) -> np.ndarray:
    """(v, c) unit-albedo direct transfer (1/π) ∫ V(ω) max(0, n·ω) y(ω) dω rebuilt from a visibility.

    Visibility maps (:class:`prtbake.visibility.VisibilityMaps`) are summed
    cell by cell (every cell has the solid angle 4π/res²).  Any other lookup
    is a quadrature over a spiral of ``directions`` points on the sphere,
    each weighted 4π/directions, with V the lookup over a cap of that solid
    angle (so that the caps about tile the sphere).
    """
    from . import sh

    nrm = np.asarray(normals_sh, dtype=np.float64)
    if hasattr(visibility, "unpack") and hasattr(visibility, "res"):  # maps: every cell is one sample
        from .visibility import cell_directions

        dirs = cell_directions(visibility.res)
        Y = sh.eval_sh(dirs, n_bands)  # (cells, c)
        out = np.zeros((len(nrm), n_bands * n_bands))
        for s0 in range(0, len(nrm), 2048):
            idx = np.arange(s0, min(len(nrm), s0 + 2048))
            w = np.maximum(nrm[idx] @ dirs.T, 0.0) * visibility.unpack(idx)
            out[idx] = w @ Y
        return out * (4.0 / len(dirs))  # (4π/cells) / π
    N = int(directions)
    k = np.arange(N) + 0.5
    z = 1.0 - 2.0 * k / N
    phi = k * math.pi * (3.0 - math.sqrt(5.0))
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    dirs = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)
    cell = math.acos(1.0 - 2.0 / N)  # a cap of solid angle 4π/N
    Y = sh.eval_sh(dirs, n_bands)  # (N, c)
    out = np.zeros((len(nrm), n_bands * n_bands))
    for j in range(N):
        w = np.maximum(nrm @ dirs[j], 0.0)
        live = w > 0
        if not live.any():
            continue
        vis = visibility.lookup(dirs[j], cell, samples=4) if isinstance(visibility, RayVisibility) \
            else visibility.lookup(dirs[j], cell)
        out += np.outer(w * vis, Y[j])
    return out * (4.0 / N)  # (4π/N) / π


class _MapColumns:
    """Visibility maps with their bytes stored cell-major ((bytes, v), one contiguous row per byte).

    The maps keep each vertex's bits together (v, bytes), so a light's few
    cells are a strided column read that touches a cache line per vertex and
    byte: as much memory traffic as the SH product itself.  A relighter turns
    many lights and rotations through the same maps, so it transposes them
    once; each lookup then reads k contiguous rows of v bytes.
    """

    def __init__(self, maps):
        self.maps = maps
        self.cols = np.ascontiguousarray(maps.bits.T)

    def lookup(self, direction, radius: float) -> np.ndarray:
        return self.maps.lookup(direction, radius)


def _lookup(visibility, direction, radius: float, dtype) -> np.ndarray:
    """(v,) ``visibility.lookup(direction, radius)`` in ``dtype``; cell-major maps by a column sum.

    The maps' filter touches a handful of cells (:func:`prtbake.visibility.cell_weights`); summing
    those bit columns one by one reads each byte column once and never calls BLAS, whose threads
    spin on a loaded machine for a (v, m) @ (m,) product this thin.  Same weights, same cells.
    """
    from .visibility import cell_weights

    if not isinstance(visibility, _MapColumns):
        return np.asarray(visibility.lookup(direction, radius)).astype(dtype, copy=False)
    cells, w = cell_weights(visibility.maps.res, direction, radius)
    dt = np.dtype(dtype)
    out = np.zeros(visibility.maps.n_vertices, dtype=dt)
    for g in range(0, len(cells), 8):
        # up to 8 cells' bits packed into one code per vertex, then one gather from the 256
        # weighted sums of those cells: byte-wide bit work, a single float pass per 8 cells
        group = cells[g:g + 8]
        code = np.zeros(visibility.maps.n_vertices, dtype=np.uint8)
        for j, cell in enumerate(group):
            bit = (visibility.cols[cell >> 3] >> np.uint8(7 - (cell & 7))) & np.uint8(1)
            code |= bit << np.uint8(j)
        k = np.arange(256)
        table = (((k[:, None] >> np.arange(len(group))[None, :]) & 1) @ w[g:g + 8]).astype(dt)
        out += table[code]
    return out


def light_weight(cos_beta, light, direction, visibility) -> np.ndarray:
    """(v,) one compact light's C(n·s, α) V(s, α): its direct exit radiance is (ρ/π) E times this.

    ``cos_beta`` (v,) is n · s for the light where it is now (``direction``,
    R s, SH frame); ``light`` a :class:`~prtbake.lighting.compact.CompactLight`
    (its radius); ``visibility`` anything with ``lookup``.
    """
    cb = np.asarray(cos_beta)
    shade = disk_cosine(cb, light.radius)
    w = shade * _lookup(visibility, direction, light.radius, shade.dtype)
    if light.radius > 0.0:
        # a disk across the horizon: its part below is occluded by the surface itself, and the disk
        # cosine already leaves that part out, so V is the visible fraction of the part above
        cross = np.flatnonzero((cb < math.sin(light.radius)) & (shade > 0))
        if len(cross):
            up = np.maximum(disk_above_horizon(cb[cross], light.radius), 1e-12)
            w[cross] = shade[cross] * np.minimum(1.0, w[cross] / shade[cross] / up)
    return w


def light_radiance(normals_sh, rho_pi, light, direction, visibility) -> np.ndarray:
    """(v, 3) one compact light's direct exit radiance (ρ/π) E C(n·s, α) V(s, α) (:func:`light_weight`).

    ``normals_sh`` (v, 3) unit SH-frame normals, ``rho_pi`` (v, 3) albedo over π.
    """
    w = light_weight(np.asarray(normals_sh) @ np.asarray(direction, dtype=np.float64), light, direction, visibility)
    return rho_pi * (w[:, None] * np.asarray(light.irradiance, dtype=np.float64)[None, :])


class SplitRelighter:
    """Relight a transfer under a :class:`~prtbake.lighting.compact.LightSplit` for any rotation.

    Parameters
    ----------
    transfer : (v, c) or (v, 3, c) float
        SH-frame transfer with ρ/π folded in.
    normals, albedo : (v, 3) float
        World unit normals and linear albedo of the vertices.
    split : prtbake.lighting.compact.LightSplit
    visibility : VisibilityLookup
        Looked up at R s_k in the SH frame for each light.
    up : {"y", "z"}
    bounce : (v, c) or (v, 3, c) float, optional
        The transfer's indirect part (interreflected transfer: T − T_direct,
        :func:`direct_transfer`); None for direct-only transfer.
    """

    def __init__(self, transfer, normals, albedo, split, visibility, *, up: str = "y", bounce=None):
        from .lighting.compact import compact_light_coeffs
        from .visibility import VisibilityMaps

        self.T = transfer
        self.n_bands = math.isqrt(np.shape(transfer)[-1])
        # float32 transfer relights in float32 (~1e-7): the per-vertex light terms follow it
        dt = np.float32 if np.asarray(transfer).dtype == np.float32 else np.float64
        self.normals_sh = to_sh_frame(np.asarray(normals, dtype=np.float64), up).astype(dt)
        self.rho_pi = (np.asarray(albedo, dtype=np.float64) / math.pi).astype(dt)
        self.split = split
        self.visibility = _MapColumns(visibility) if isinstance(visibility, VisibilityMaps) else visibility
        # (ρ/π) E_k per vertex and light: one product less per light and rotation
        self.rho_e = [self.rho_pi * np.asarray(li.irradiance, dtype=dt)[None, :] for li in split.lights]
        self.bounce = bounce
        self.light_sh = sum(compact_light_coeffs(li, self.n_bands) for li in split.lights) \
            if split.lights and bounce is not None else None

    def _add_compact(self, out, R) -> None:
        """Add the compact lights' direct radiance under R to ``out`` (v, 3), in place."""
        from .parallel import one_blas_thread

        for li, rho_e in zip(self.split.lights, self.rho_e):
            s = R @ li.direction
            with one_blas_thread():  # OpenBLAS's own threads spin on a loaded machine for a product this thin
                cb = self.normals_sh @ s.astype(self.normals_sh.dtype)
            w = light_weight(cb, li, s, self.visibility)
            out += w[:, None] * rho_e

    def compact_radiance(self, rotation=None) -> np.ndarray:
        """(v, 3) the compact lights' direct radiance alone, under ``rotation``."""
        out = np.zeros_like(self.rho_pi)
        self._add_compact(out, np.eye(3) if rotation is None else np.asarray(rotation, dtype=np.float64))
        return out

    def __call__(self, rotation=None) -> np.ndarray:
        """(v, 3) exit radiance for one rotation (3, 3) in the SH frame (or none).

        float32 for float32 transfer (as :func:`prtbake.relight.relight`), else float64.
        """
        from .relight import relight

        out = relight(self.T, self.split.residual, rotation, on_mismatch="ignore")
        self._add_compact(out, np.eye(3) if rotation is None else np.asarray(rotation, dtype=np.float64))
        if self.light_sh is not None:
            out += relight(self.bounce, self.light_sh, rotation, on_mismatch="ignore")
        return out

    def relight_many(self, rotations) -> np.ndarray:
        """(K, v, 3) for a stack (K, 3, 3) of rotations."""
        return np.stack([self(R) for R in np.asarray(rotations, dtype=np.float64).reshape(-1, 3, 3)])


def compact_truth(scene, points, normals, albedo, lights, *, up: str = "y", rotation=None, samples: int = 256,
                  rng=0, origin_dirs=None) -> np.ndarray:
    """(v, 3) the compact lights' direct exit radiance without SH or lookups: next-event estimation.

    Each light's disk is sampled uniformly in solid angle (``samples`` rays
    per point and light, a fresh random rotation of a stratified pattern per
    point), each ray weighted by the disk's radiance E/(π sin²α) × solid
    angle / samples × max(0, n·ω) and traced for visibility: an unbiased
    estimate of (ρ/π) ∫_disk L V max(0, n·ω) dω.  A point light is one
    exact ray.
    """
    from .sampling import as_generator

    pts = np.asarray(points, dtype=np.float64)
    nrm = np.asarray(normals, dtype=np.float64)
    odir = nrm if origin_dirs is None else np.asarray(origin_dirs, dtype=np.float64)
    R = np.eye(3) if rotation is None else np.asarray(rotation, dtype=np.float64)
    gen = as_generator(rng)
    origins32 = scene.to_internal(scene.offset_origins(pts, odir))
    out = np.zeros((len(pts), 3))
    V = len(pts)
    for li in lights:
        s = from_sh_frame(R @ li.direction, up)
        a = float(li.radius)
        if a <= 0.0:
            cos = nrm @ s
            lit = np.flatnonzero(cos > 0)
            d = np.ascontiguousarray(np.broadcast_to(s, (len(lit), 3)), dtype=np.float32)
            vis = ~scene.occluded_internal(np.ascontiguousarray(origins32[lit]), d)
            out[lit] += (cos[lit] * vis)[:, None] * li.irradiance[None, :]
            continue
        m = int(samples)
        L = li.irradiance / (math.pi * math.sin(a) ** 2)
        omega = 2 * math.pi * (1 - math.cos(a))
        frame = _frame(s)
        block = max(1, (1 << 18) // m)
        for b0 in range(0, V, block):
            b1 = min(V, b0 + block)
            k = b1 - b0
            # stratified in cos θ, jittered; φ uniform per sample
            u = (np.arange(m)[None, :] + gen.random((k, m))) / m
            z = 1.0 - (1.0 - math.cos(a)) * u
            phi = 2 * math.pi * gen.random((k, m))
            r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
            local = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=-1)  # (k, m, 3)
            d = local @ frame
            cos = np.einsum("kmj,kj->km", d, nrm[b0:b1])
            vi, si = np.nonzero(cos > 0)
            if len(vi) == 0:
                continue
            o = np.ascontiguousarray(origins32[b0:b1][vi])
            vis = ~scene.occluded_internal(o, np.ascontiguousarray(d[vi, si], dtype=np.float32))
            acc = np.bincount(vi, weights=cos[vi, si] * vis, minlength=k) * (omega / m)
            out[b0:b1] += acc[:, None] * L[None, :]
    return out * np.asarray(albedo, dtype=np.float64) / math.pi


# ----------------------------------------------------------------------------
# transfer files
# ----------------------------------------------------------------------------
def transfer_visibility(tf, *, samples: int = RAY_VISIBILITY_SAMPLES):
    """The visibility a transfer file relights its compact lights with: its baked maps, else ray traced.

    ``tf`` is a :class:`prtbake.transfer.TransferFile` (or anything with
    ``vertices``, ``faces``, ``normals``, ``up`` and optionally
    ``visibility``).  Without maps, a :class:`RayVisibility` of its own mesh
    (rays from the vertices offset along their normals).
    """
    maps = getattr(tf, "visibility", None)
    if maps is not None:
        return maps
    from .raycast import RayScene

    return RayVisibility(RayScene(tf.vertices, tf.faces), tf.vertices, tf.normals, up=tf.up, samples=samples)


def split_for_transfer(tf, lighting, *, tol: float | None = None, window: str = "none", visibility=None,
                       max_lights: int | None = None):
    """:func:`prtbake.lighting.compact.split_lighting` for a transfer file, the error measured with its visibility."""
    from .bake.settings import DEFAULT_TOL
    from .lighting.compact import split_lighting

    vis = transfer_visibility(tf) if visibility is None else visibility
    return split_lighting(lighting, tf.transfer, tol=DEFAULT_TOL if tol is None else tol, window=window,
                          visibility=vis, normals_sh=to_sh_frame(np.asarray(tf.normals, dtype=np.float64), tf.up),
                          albedo=tf.albedo, max_lights=max_lights)


def relighter_for_transfer(tf, split, visibility=None) -> SplitRelighter:
    """A :class:`SplitRelighter` for a transfer file; interreflected transfer gets its bounce part.

    The bake keeps only the total transfer, so the bounce part is T minus the
    direct transfer rebuilt from the visibility (:func:`direct_transfer`,
    albedo folded in as the bake folds it).
    """
    vis = transfer_visibility(tf) if visibility is None else visibility
    bounce = None
    if tf.meta.get("mode") == "interreflected" and split.lights:
        n = math.isqrt(np.shape(tf.transfer)[-1])
        unit = direct_transfer(vis, to_sh_frame(np.asarray(tf.normals, dtype=np.float64), tf.up), n)
        rho = np.asarray(tf.albedo, dtype=np.float64)
        T = tf.transfer
        direct = unit * rho[:, :1] if len(T.shape) == 2 else unit[:, None, :] * rho[:, :, None]
        if hasattr(T, "relight"):  # compressed (prtbake.compress): relit as its own relight minus the direct's
            from .compress import TransferMinus

            bounce = TransferMinus(T, direct)
        else:
            bounce = np.asarray(T, dtype=np.float64) - direct
    return SplitRelighter(tf.transfer, tf.normals, tf.albedo, split, vis, up=tf.up, bounce=bounce)


def relight_split(tf, lighting, rotation=None, *, window: str = "none", tol: float | None = None, visibility=None):
    """(radiance (v, 3) or (K, v, 3) float64, the split's one-line message) for a transfer file.

    SH for the residual, closed form for the compact lights; a lighting that
    stays pure SH relights exactly as :func:`prtbake.relight.relight`.
    """
    from .relight import relight

    vis = transfer_visibility(tf) if visibility is None else visibility
    split = split_for_transfer(tf, lighting, tol=tol, window=window, visibility=vis)
    if not split.lights:
        return np.asarray(relight(tf.transfer, lighting.coeffs, rotation, on_mismatch="ignore"),
                          dtype=np.float64), split.message
    r = relighter_for_transfer(tf, split, vis)
    R = None if rotation is None else np.asarray(rotation, dtype=np.float64)
    rad = r(R) if R is None or R.ndim == 2 else r.relight_many(R)
    return rad, split.message


def record_light_split(tf, probe: str, *, flip: bool = False, convention: str | None = None, log=None):
    """Split the bake's ``--probe`` for its own transfer and write ``meta["lights"]`` (and ``meta["light_split"]``).

    ``meta["lights"]`` is ``[{"direction": [x, y, z] (SH frame), "radius": rad,
    "irradiance": [r, g, b]}, ...]``, empty when the light stays pure SH;
    ``meta["light_split"]`` is the decision (errors, tolerance, notes).
    The visibility is the bake's maps when it has them, else ray traced.
    """
    from .lighting.compact import lights_meta
    from .scenes import resolve_probe

    lit = resolve_probe(probe, n_bands=tf.n_bands, up=tf.up, flip=flip, window="none", convention=convention)
    split = split_for_transfer(tf, lit)
    tf.meta["lights"] = lights_meta(split)
    tf.meta["light_split"] = {k: v for k, v in split.meta.items() if k != "lights"} | {"frame": "sh"}
    if log is not None:
        log(split.message)
    return split


def traced_maps(scene, points, origin_dirs, res: int, *, up: str = "y"):
    """:class:`prtbake.visibility.VisibilityMaps` traced here, one ray per cell centre.

    The reference of what a map holds (the bake's own pass,
    :mod:`prtbake.bake.vismap`, traces the same cells with its chunks and
    runners); the failure-regime study and tests look up these to see a
    map resolution's cost apart from the bake.
    """
    from .visibility import VisibilityMaps, cell_directions, pack_bits

    d = from_sh_frame(cell_directions(res), up)
    o = scene.to_internal(scene.offset_origins(points, origin_dirs))
    hit = scene.occluded_internal(np.ascontiguousarray(np.repeat(o, len(d), axis=0)),
                                  np.ascontiguousarray(np.tile(d, (len(o), 1)), dtype=np.float32))
    return VisibilityMaps(pack_bits(~hit.reshape(len(o), -1)), res)
