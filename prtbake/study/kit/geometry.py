"""Test geometry of the failure-regime studies, and the baker's ray pattern for studies that trace their own rays.

A generic rotation (so the axis-aligned test scenes have no coordinate that
is exact in float32), planar meshes built cell by cell, and the baker's
direction set in each vertex's frame.
"""

from __future__ import annotations

import numpy as np

__all__ = ["GENERIC_AXIS", "GENERIC_ANGLE", "generic_rotation", "bake_ray_pattern", "quad_grid", "merge_parts",
           "weld"]

#: a generic rotation (axis (0.3, −0.8, 0.52), 0.7 rad) that turns the
#: studies' axis-aligned test scenes so no coordinate is exactly representable
GENERIC_AXIS = np.array([0.3, -0.8, 0.52]) / np.linalg.norm([0.3, -0.8, 0.52])
GENERIC_ANGLE = 0.7

def generic_rotation() -> np.ndarray:
    """(3, 3) the rotation by :data:`GENERIC_ANGLE` about :data:`GENERIC_AXIS`."""
    from ...rotation import axis_angle_to_matrix

    return np.asarray(axis_angle_to_matrix(GENERIC_AXIS, GENERIC_ANGLE), dtype=np.float64)


def bake_ray_pattern(normals, samples: int, rng=None) -> np.ndarray:
    """(v, S, 3) float64 world directions distributed as the baker's rays.

    One direction set of ``samples`` points from the default sampler
    (:data:`prtbake.bake.DEFAULT_SAMPLER`, cosine-weighted about +z), turned
    into each vertex's tangent frame (:func:`prtbake.bake.tangent_frames`)
    after a random turn about its normal — the baker's decorrelation.  Every
    direction has ``dot(normal, d) > 0``.  Because the sampler is cosine
    weighted, the mean of a visibility over a vertex's rays estimates its
    cosine-weighted visible fraction, and ``mean(V · y_i)`` its transfer
    ``T_i`` for ρ = 1 (the weight cos/(pdf·π) is 1).
    """
    from ...bake import DEFAULT_SAMPLER, tangent_frames
    from ...sampling import as_generator, sample_directions

    rng = as_generator(rng)
    n = np.asarray(normals, dtype=np.float64)
    local, _ = sample_directions(DEFAULT_SAMPLER, int(samples), rng)
    local = local[local[:, 2] > 0]
    a = rng.random(len(n)) * (2.0 * np.pi)
    c, s = np.cos(a), np.sin(a)
    rz = np.zeros((len(n), 3, 3))
    rz[:, 0, 0], rz[:, 0, 1], rz[:, 1, 0], rz[:, 1, 1], rz[:, 2, 2] = c, -s, s, c, 1.0
    return np.einsum("vij,sj->vsi", tangent_frames(n) @ rz, local)

def quad_grid(origin, eu, ev, nu: int, nv: int):
    """A planar nu × nv cell grid origin + s·eu + t·ev (s, t ∈ [0, 1]).

    Returns (vertices (v, 3), faces (f, 3) int64 wound so the face normal is
    eu × ev, normals (v, 3) = unit eu × ev).
    """
    o, eu, ev = (np.asarray(x, dtype=np.float64) for x in (origin, eu, ev))
    s, t = np.meshgrid(np.linspace(0.0, 1.0, nu + 1), np.linspace(0.0, 1.0, nv + 1))
    st = np.stack([s.ravel(), t.ravel()], axis=1)
    verts = o + st[:, :1] * eu + st[:, 1:] * ev
    i = (np.arange(nv)[:, None] * (nu + 1) + np.arange(nu)[None, :]).ravel()
    a, b, c, d = i, i + 1, i + nu + 2, i + nu + 1
    faces = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)]).astype(np.int64)
    nrm = np.cross(eu, ev)
    return verts, faces, np.tile(nrm / np.linalg.norm(nrm), (len(verts), 1))


def merge_parts(parts):
    """Concatenate (vertices, faces, normals) parts into one (unwelded) mesh."""
    vs, fs, ns, off = [], [], [], 0
    for v, f, n in parts:
        vs.append(v)
        fs.append(f + off)
        ns.append(n)
        off += len(v)
    return np.concatenate(vs), np.concatenate(fs), np.concatenate(ns)


def weld(vertices, faces, normals, decimals: int = 9):
    """Merge vertices at the same position (rounded to ``decimals``); normals averaged and renormalised."""
    key = np.round(np.asarray(vertices, dtype=np.float64), decimals)
    _, first, inv = np.unique(key, axis=0, return_index=True, return_inverse=True)
    inv = inv.ravel()
    n = np.zeros((len(first), 3))
    np.add.at(n, inv, normals)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    return np.asarray(vertices, dtype=np.float64)[first], inv[np.asarray(faces)], n
