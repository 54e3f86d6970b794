"""Ray queries against a triangle mesh: the only module that talks to Embree.

:class:`RayScene` wraps one embreex scene.  Callers work in world units; the
scene is recentred on its bounding-box centre and scaled to a unit diagonal
before it is handed to Embree in float32 (as trimesh's ``_EmbreeWrap`` does),
so a mesh measured in kilometres or in microns sees the same float32
precision.  Everything that comes back (distances, hit points) is mapped back
to world units.

Facts this module relies on (re-measured here with embreex 4.4.0.post1 on
the 2-core development machine; ``prtbake bench bake --routes`` repeats the
measurement on the bake's own rays):

* ``EmbreeScene.run`` is single-threaded but releases the GIL: two Python
  threads calling it on one scene trace about twice the rays of one — each
  thread tracing the full 1 M-ray batch: 1.81 → 3.59 Mrays/s together;
  the bake's bunny rays split over two threads: 8.5 → 15.3 Mrays/s (the
  machine was shared with other jobs).  Threads share one scene (one BVH).
  Two forked processes that each build their own scene reached only
  9.9 Mrays/s on the same rays (pool start-up, a second BVH, copying
  results).  The scene commits (builds its BVH) on its first ``run``;
  :class:`RayScene` makes that first call itself, so threads never race
  to commit.
* Ray order matters (stanford-bunny, 256 cosine rays per vertex, one
  thread): vertices in random order 5.4–5.8 Mrays/s; in Morton order 6.3;
  Morton order with each vertex's directions swept in azimuth 6.6.
* Embree's default (non-robust) traversal lets a ray aimed exactly through a
  shared vertex or edge slip between the triangles (1 in 2·10⁶ random rays
  from inside a closed icosphere; 20 600 of 32 000 rays aimed exactly at its
  vertices).  ``robust=True`` closes those cracks for about 25 % of the rate
  (bunny: 7.6 → 5.9 Mrays/s occluded).
* ``query="OCCLUDED"`` returns int32, −1 for a ray that reaches ``tfar``
  unblocked (0, the geometry id, when blocked); ``tnear`` is fixed at 0, so
  origins must be offset by the caller (:meth:`RayScene.offset_origins`).
  ``output=1`` intersection gives ``Ng = cross(v1 − v0, v2 − v0)``
  (unnormalised) and u, v for vertices 1 and 2.

Back-face policy (docs/conventions.md): Embree culls nothing, so a ray that
hits the back of a face is *occluded*; :class:`Hits` reports ``front`` so
that interreflection can treat back-face hits as dark.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

__all__ = ["EPS_REL", "RayScene", "Hits", "FrontHits"]

#: Ray-origin offset as a fraction of the scene's bounding-box diagonal.
#: Inside the scene the geometry is scaled to a unit diagonal, so coordinates
#: are at most ~0.5 and a float32 ulp there is 2⁻²⁵ ≈ 3·10⁻⁸; Embree's
#: triangle test is accurate to a few ulps of the coordinates, so an offset
#: of 10⁻⁵ (≈ 300 ulps) is always clear of the surface a ray leaves, while
#: light leaking under a contact or into a crease narrower than 10⁻⁵ of the
#: scene is invisible at any sensible vertex density.  trimesh uses 10⁻⁶ of
#: the scale for single hits; PRT rays leave at grazing angles from vertices
#: whose smooth normal is not the face normal, which wants the larger margin.
EPS_REL = 1e-5

#: Embree's float32 traversal: embreex takes float32 (n, 3) arrays.
_F32 = np.float32


@dataclass(frozen=True)
class Hits:
    """Closest hits of a batch of rays (world units).

    Attributes
    ----------
    hit : (n,) bool
        The ray hit a triangle.
    prim : (n,) int64
        Index of the triangle hit, −1 on a miss.
    u, v : (n,) float64
        Barycentric coordinates of the hit point with respect to the
        triangle's vertices 1 and 2 (vertex 0 has weight 1 − u − v); 0 on a
        miss.
    t : (n,) float64
        Ray parameter of the hit, ``origin + t * dir`` (the distance in world
        units for unit directions); ``inf`` on a miss.
    front : (n,) bool
        The ray hit the front face: ``dot(dir, face normal) < 0`` with the
        face normal ``cross(v1 − v0, v2 − v0)`` (counter-clockwise winding).
        False on a miss.
    """

    hit: np.ndarray
    prim: np.ndarray
    u: np.ndarray
    v: np.ndarray
    t: np.ndarray
    front: np.ndarray

    def __len__(self) -> int:
        return int(self.hit.shape[0])

    def points(self, origins, dirs) -> np.ndarray:
        """(n, 3) float64 hit points ``origin + t dir`` in world units (NaN on a miss)."""
        o = np.asarray(origins, dtype=np.float64)
        d = np.asarray(dirs, dtype=np.float64)
        t = np.where(self.hit, self.t, np.nan)
        return o + t[:, None] * d


class FrontHits(NamedTuple):
    """Closest hits of a batch of rays as a bounce needs them (:meth:`RayScene.front_hits_internal`).

    Attributes
    ----------
    hit : (n,) bool
        The ray hit a triangle, front or back (it is occluded).
    good : (h,) int64
        The rays that hit a front face (as :attr:`Hits.front`), ascending.
    prim : (h,) int32
        The triangle each of them hit.
    u, v : (h,) float32
        Embree's barycentric coordinates of those hits (see :attr:`Hits.u`).
    """

    hit: np.ndarray
    good: np.ndarray
    prim: np.ndarray
    u: np.ndarray
    v: np.ndarray


def _check_points(a, name: str) -> np.ndarray:
    arr = np.asarray(a)
    if arr.dtype.kind not in "fiu":
        raise TypeError(f"{name} must be a float array, got dtype {arr.dtype}")
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name} must have shape (n, 3), got {arr.shape}")
    if arr.size and not np.isfinite(arr).all():
        k = int(np.flatnonzero(~np.isfinite(arr).all(axis=1))[0])
        raise ValueError(f"{name} must be finite; row {k} is {arr[k].tolist()}")
    return arr


class RayScene:
    """An Embree scene of one triangle mesh, queried in world units.

    Parameters
    ----------
    vertices : (V, 3) float
        Vertex positions in world units; finite.
    faces : (F, 3) int
        Triangles (counter-clockwise = front), indices into ``vertices``;
        F >= 1.  Degenerate (zero-area) triangles are allowed: Embree never
        reports a hit on them.
    robust : bool
        Embree's robust traversal (no rays slipping through shared edges or
        vertices), about 25 % slower; see the module notes.

    Attributes
    ----------
    center : (3,) float64
        Bounding-box centre (world).
    diagonal : float
        Bounding-box diagonal (world units), > 0.
    eps : float
        Scale-aware origin offset, ``EPS_REL * diagonal`` (world units).

    Notes
    -----
    Thread-safe for queries: the scene is committed in the constructor.

    >>> import numpy as np
    >>> tri = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    >>> scene = RayScene(tri, np.array([[0, 1, 2]]))
    >>> scene.occluded(np.array([[0.2, 0.2, 1.0]]), np.array([[0.0, 0.0, -1.0]])).tolist()
    [True]
    >>> hits = scene.intersect(np.array([[0.2, 0.2, 1.0]]), np.array([[0.0, 0.0, -1.0]]))
    >>> hits.prim.tolist(), round(float(hits.t[0]), 6), hits.front.tolist()
    ([0], 1.0, [True])
    """

    def __init__(self, vertices, faces, *, robust: bool = False):
        from embreex import rtcore_scene
        from embreex.mesh_construction import TriangleMesh

        v = _check_points(vertices, "vertices").astype(np.float64)
        f = np.asarray(faces)
        if f.dtype.kind not in "iu":
            raise TypeError(f"faces must be an integer array, got dtype {f.dtype}")
        if f.ndim != 2 or f.shape[1] != 3:
            raise ValueError(f"faces must have shape (F, 3), got {f.shape}")
        if f.shape[0] == 0:
            raise ValueError("faces is empty: a scene needs at least one triangle")
        if v.shape[0] == 0:
            raise ValueError("vertices is empty")
        if f.min() < 0 or f.max() >= v.shape[0]:
            raise ValueError(f"faces index vertices out of range [0, {v.shape[0]})")
        if v.shape[0] >= 2**31 or f.shape[0] >= 2**31:
            raise ValueError("meshes over 2**31 vertices or faces are not supported by Embree's int32 ids")
        in_face = np.zeros(v.shape[0], dtype=bool)
        in_face[f.ravel()] = True
        used = v[in_face]
        lo, hi = used.min(axis=0), used.max(axis=0)
        diag = float(np.linalg.norm(hi - lo))
        if not diag > 0 or not np.isfinite(diag):
            raise ValueError("the mesh has zero extent (every face vertex at one point)")
        self.center = 0.5 * (lo + hi)
        self.diagonal = diag
        self.scale = 1.0 / diag
        self.eps = EPS_REL * diag
        self.robust = bool(robust)
        self.n_faces = int(f.shape[0])
        self._vertices = v
        self._faces = f.astype(np.int64)
        e1 = v[f[:, 1]] - v[f[:, 0]]
        e2 = v[f[:, 2]] - v[f[:, 0]]
        #: (F, 3) float64 un-normalised face normals, cross(v1 − v0, v2 − v0)
        self.face_normals = np.cross(e1, e2)
        self._scene = rtcore_scene.EmbreeScene(robust=self.robust)
        self._geometry = TriangleMesh(self._scene, self.to_internal(v), np.ascontiguousarray(f, dtype=np.int32))
        # Commit (build the BVH) now, under a lock, so that threads sharing
        # this scene never race to commit it on their first query.
        self._lock = threading.Lock()
        with self._lock:
            self._scene.run(np.zeros((1, 3), _F32), np.array([[0, 0, 1]], _F32), query="OCCLUDED")

    @property
    def vertices(self) -> np.ndarray:
        """(V, 3) float64 the scene's vertices as given (world frame; for building another scene of them)."""
        return self._vertices

    @property
    def faces(self) -> np.ndarray:
        """(F, 3) int64 the scene's faces."""
        return self._faces

    @property
    def embree_scene(self):
        """The committed ``embreex.rtcore_scene.EmbreeScene``: for benchmarks timing bare Embree on the same BVH."""
        return self._scene

    # ------------------------------------------------------------------
    # frames
    # ------------------------------------------------------------------
    def to_internal(self, points) -> np.ndarray:
        """(n, 3) float32 positions in the scene's internal frame, ``(p − centre) / diagonal``."""
        p = np.asarray(points, dtype=np.float64)
        return np.ascontiguousarray((p - self.center) * self.scale, dtype=_F32)

    def offset_origins(self, points, normals) -> np.ndarray:
        """(n, 3) float64 ray origins ``points + eps * normals`` (world units).

        ``normals`` are usually unit normals; the baker passes n + pull (a
        small tangential shift, see :func:`prtbake.bake.origin_pull`).
        """
        p = _check_points(points, "points").astype(np.float64)
        n = _check_points(normals, "normals").astype(np.float64)
        if n.shape != p.shape:
            raise ValueError(f"normals must have the shape of points {p.shape}, got {n.shape}")
        return p + self.eps * n

    # ------------------------------------------------------------------
    # queries in world units
    # ------------------------------------------------------------------
    def _prepare(self, origins, dirs):
        o = _check_points(origins, "origins")
        d = _check_points(dirs, "dirs")
        if o.shape != d.shape:
            raise ValueError(f"origins {o.shape} and dirs {d.shape} must have the same shape")
        if d.size and not (np.einsum("ij,ij->i", d, d) > 0).all():
            raise ValueError("dirs must be non-zero")
        return self.to_internal(o), np.ascontiguousarray(d, dtype=_F32)

    def occluded(self, origins, dirs) -> np.ndarray:
        """(n,) bool: the ray ``origin + t dir, t > 0`` hits any triangle (front or back).

        Parameters
        ----------
        origins : (n, 3) float
            World positions (already offset off the surface: Embree's tnear is 0).
        dirs : (n, 3) float
            Directions, non-zero (need not be unit).
        """
        o, d = self._prepare(origins, dirs)
        return self.occluded_internal(o, d)

    def intersect(self, origins, dirs) -> Hits:
        """Closest hit of each ray; see :class:`Hits` (world units)."""
        o, d = self._prepare(origins, dirs)
        return self.intersect_internal(o, d, np.asarray(dirs, dtype=np.float64))

    # ------------------------------------------------------------------
    # queries in the internal frame (the baker's fast path: no conversion)
    # ------------------------------------------------------------------
    def occluded_internal(self, origins32: np.ndarray, dirs32: np.ndarray) -> np.ndarray:
        """:meth:`occluded` for C-contiguous float32 (n, 3) origins already in
        the internal frame (:meth:`to_internal`) and float32 directions.
        No validation: the caller guarantees shapes, dtypes and finiteness."""
        if origins32.shape[0] == 0:
            return np.zeros(0, dtype=bool)
        res = self._scene.run(origins32, dirs32, query="OCCLUDED")
        return res != -1

    def intersect_internal(self, origins32: np.ndarray, dirs32: np.ndarray, dirs_world=None) -> Hits:
        """:meth:`intersect` for internal-frame float32 input (see
        :meth:`occluded_internal`); ``dirs_world`` (n, 3) float64, when given,
        is used for the front-face test instead of ``dirs32``."""
        n = origins32.shape[0]
        if n == 0:
            z = np.zeros(0)
            return Hits(np.zeros(0, bool), np.zeros(0, np.int64), z, z.copy(), z.copy(), np.zeros(0, bool))
        r = self._scene.run(origins32, dirs32, query="INTERSECT", output=1)
        prim = r["primID"].astype(np.int64)
        hit = (prim >= 0) & (r["geomID"] >= 0)
        prim[~hit] = -1
        u = np.where(hit, r["u"], 0.0).astype(np.float64)
        v = np.where(hit, r["v"], 0.0).astype(np.float64)
        t = np.where(hit, r["tfar"].astype(np.float64) / self.scale, np.inf)
        d = dirs32 if dirs_world is None else dirs_world
        fn = self.face_normals[np.where(hit, prim, 0)]
        front = hit & (np.einsum("ij,ij->i", fn, d) < 0)
        return Hits(hit=hit, prim=prim, u=u, v=v, t=t, front=front)

    def front_hits_internal(self, origins32: np.ndarray, dirs32: np.ndarray) -> FrontHits:
        """The closest hits of internal-frame float32 rays, reduced to what a bounce gathers (see :class:`FrontHits`).

        The same hits and front test as :meth:`intersect_internal` with
        ``dirs_world=None``, with the per-ray work done on the hits only
        (a ray that hits nothing needs none): at a bake's hit fractions
        this costs a few per cent over Embree's own call, where building a
        full :class:`Hits` costs half as much again.  No validation.
        """
        n = origins32.shape[0]
        if n == 0:
            z = np.zeros(0, dtype=np.int64)
            return FrontHits(np.zeros(0, bool), z, z.astype(np.int32), z.astype(_F32), z.astype(_F32))
        r = self._scene.run(origins32, dirs32, query="INTERSECT", output=1)
        prim = r["primID"]
        hit = (prim >= 0) & (r["geomID"] >= 0)
        idx = np.flatnonzero(hit)
        good = idx[np.einsum("ij,ij->i", self.face_normals[prim[idx]], dirs32[idx]) < 0]
        return FrontHits(hit=hit, good=good, prim=prim[good].astype(np.int32), u=r["u"][good], v=r["v"][good])
