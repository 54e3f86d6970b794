"""Vertex geometry of a bake: tangent frames, the turn about the normal, Morton order, unique vertices, ray origins.

Everything here is a pure function of the mesh (no rays, no randomness):
the local frame each vertex's directions are drawn in, the spatial order
that fixes the chunks, which vertices are baked (identical ones once), and
the direction along which a vertex's ray origin is offset off its surface.
"""

from __future__ import annotations

import numpy as np

from ..mesh import Mesh

__all__ = ["tangent_frames", "rz", "morton_order", "unique_vertices", "origin_pull", "ray_origin_dirs"]


def tangent_frames(normals) -> np.ndarray:
    """(v, 3, 3) orthonormal frames [t, b, n] as columns (local → world), det +1.

    Branchless construction of Duff et al., "Building an Orthonormal Basis,
    Revisited", JCGT 6(1), 2017.
    """
    n = np.asarray(normals, dtype=np.float64)
    sign = np.where(n[:, 2] >= 0, 1.0, -1.0)
    a = -1.0 / (sign + n[:, 2])
    b = n[:, 0] * n[:, 1] * a
    t = np.stack([1.0 + sign * n[:, 0] ** 2 * a, sign * b, -sign * n[:, 0]], axis=1)
    bb = np.stack([b, sign + n[:, 1] ** 2 * a, -n[:, 1]], axis=1)
    return np.stack([t, bb, n], axis=2)


def rz(alpha: np.ndarray) -> np.ndarray:
    """(k, 3, 3) rotations by ``alpha`` (k,) radians about +z: a vertex's turn of the direction set about its normal."""
    c, s = np.cos(alpha), np.sin(alpha)
    out = np.zeros((len(alpha), 3, 3))
    out[:, 0, 0] = c
    out[:, 0, 1] = -s
    out[:, 1, 0] = s
    out[:, 1, 1] = c
    out[:, 2, 2] = 1.0
    return out


def morton_order(p: np.ndarray) -> np.ndarray:
    """Indices sorting points along a 3-D Morton (Z-order) curve, 10 bits per axis."""
    if len(p) == 0:
        return np.zeros(0, np.int64)
    lo = p.min(axis=0)
    ext = float(np.ptp(p, axis=0).max()) or 1.0
    q = np.clip(((p - lo) / ext * 1023.0).astype(np.int64), 0, 1023).astype(np.uint64)
    code = np.zeros(len(p), dtype=np.uint64)
    for bit in range(10):
        for ax in range(3):
            code |= ((q[:, ax] >> np.uint64(bit)) & np.uint64(1)) << np.uint64(3 * bit + ax)
    return np.argsort(code, kind="stable")


def origin_pull(mesh: Mesh, rep: np.ndarray, inverse: np.ndarray) -> np.ndarray:
    """(u, 3) tangential pull of each baked vertex towards its own faces, in units of its edge length.

    (area-weighted centroid of the faces around the vertex − the vertex),
    projected on its tangent plane and divided by the mean length of those
    faces' edges; the faces of a vertex's identical twins (``inverse``) count
    as its own.  About 0.3–0.5 on a boundary or a split (unwelded) crease,
    ~0 inside a regular mesh.  The ray origin is p + ε (n + pull): a floor
    vertex on a split floor–wall crease lies exactly in the wall's plane, and
    p + ε n alone stays in it, leaving float32 rounding to pick the side of
    the wall (found and measured by the grazing study, docs/study-regimes.md:
    RMS transfer error 0.61 / 0.36 of OPEN_NORM → 0.009 / 0.012, no other
    case changed).
    """
    v, f = mesh.vertices, mesh.faces
    tri = v[f]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = 0.5 * np.linalg.norm(cross, axis=1)
    cen = tri.mean(axis=1)
    U = len(rep)
    acc = np.zeros((U, 3))
    wsum = np.zeros(U)
    elen = np.zeros(U)
    cnt = np.zeros(U)
    good = area > 0
    for k in range(3):
        u = inverse[f[:, k]]
        m = good & (u >= 0)
        uk = u[m]
        for a in range(3):
            acc[:, a] += np.bincount(uk, weights=(cen[m, a] * area[m]), minlength=U)
        wsum += np.bincount(uk, weights=area[m], minlength=U)
        elen += np.bincount(uk, weights=np.linalg.norm(tri[m, (k + 1) % 3] - tri[m, k], axis=1), minlength=U)
        cnt += np.bincount(uk, minlength=U)
    n = mesh.normals[rep]
    d = np.zeros((U, 3))
    ok = wsum > 0
    d[ok] = acc[ok] / wsum[ok, None] - v[rep][ok]
    d -= np.einsum("ij,ij->i", d, n)[:, None] * n
    h = np.where(cnt > 0, elen / np.maximum(cnt, 1.0), 1.0)
    return d / h[:, None]


def ray_origin_dirs(mesh: Mesh) -> np.ndarray:
    """(v, 3) the direction n + pull along which the baker offsets each vertex's ray origin.

    For renderers that must start rays where the baker does (the ground
    truth); orphan vertices get their normal.  See :func:`origin_pull`.
    """
    rep, inverse = unique_vertices(mesh)
    out = np.array(mesh.normals, dtype=np.float64)
    live = inverse >= 0
    if len(rep):
        out[live] += origin_pull(mesh, rep, inverse)[inverse[live]]
    return out

def unique_vertices(mesh: Mesh):
    """Representatives of identical (position, normal, albedo) vertices that are not orphans.

    Returns (rep (u,) mesh vertex ids, inverse (v,) unique id per vertex or −1 for orphans).
    """
    live = np.flatnonzero(~mesh.orphan)
    key = np.ascontiguousarray(np.concatenate([mesh.vertices[live], mesh.normals[live], mesh.albedo[live]],
                                              axis=1), dtype=np.float64)
    # bytewise rows (a 72-byte void view): twice as fast as unique(axis=0)
    _, first, inv = np.unique(key.view("V72").ravel(), return_index=True, return_inverse=True)
    # keep representatives in mesh order (first occurrence)
    order = np.argsort(first, kind="stable")
    rank = np.zeros_like(order)
    rank[order] = np.arange(len(order))
    rep = live[first[order]]
    inverse = np.full(mesh.n_vertices, -1, dtype=np.int64)
    inverse[live] = rank[inv.ravel()]
    return rep, inverse

