"""The shared, read-only plan of a bake: its scene, direction set, ray origins, frames and fixed chunks.

**Determinism**: vertices are processed in fixed chunks of
:data:`~prtbake.bake.settings.CHUNK_VERTICES` in spatial (Morton) order;
chunk k draws its vertices' turns about their normals from
``SeedSequence(seed, spawn_key=(1, k))`` (:func:`chunk_rotations`).  No
randomness depends on which worker runs a chunk, so any number of workers,
threads or Dask processes, gives bit-identical output.  The ray origin of a
vertex p is p + ε (n + pull) (:func:`prtbake.bake.geometry.origin_pull`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..frames import sh_frame_matrix
from ..mesh import Mesh
from ..raycast import EPS_REL, RayScene
from .directions import DirectionSet, shared_direction_set
from .geometry import morton_order, origin_pull, rz, tangent_frames
from .settings import CHUNK_VERTICES, Settings

__all__ = ["Plan", "make_plan", "scene_eps", "index_plan", "sub_plan", "chunk_ids", "chunk_rotations"]


@dataclass
class Plan:
    """What every chunk of a bake reads: built once per process (:func:`make_plan`), never written."""

    st: Settings
    scene: RayScene | None  # None in an index plan (chunking and directions only: the Dask client's)
    ds: DirectionSet
    origins32: np.ndarray  # (u, 3) float32 internal-frame origins of the unique baked vertices
    frames: np.ndarray  # (u, 3, 3) tangent frames (local → world)
    P: np.ndarray  # (3, 3) world → SH frame
    order: np.ndarray  # (u,) unique vertices in Morton order; chunk k = order[k*C:(k+1)*C]
    n_chunks: int
    eps: float  # the scene's origin offset (world units)


def make_plan(mesh: Mesh, st: Settings, rep: np.ndarray, robust: bool = False,
              inverse: np.ndarray | None = None) -> Plan:
    """The scene, direction set and chunking of a bake of the vertices ``rep``."""
    scene = RayScene(mesh.vertices, mesh.faces, robust=robust)
    normals_u = mesh.normals[rep]
    if inverse is None:
        inverse = np.full(mesh.n_vertices, -1, dtype=np.int64)
        inverse[rep] = np.arange(len(rep))
    # origin p + ε (n + pull): see origin_pull
    origins = scene.offset_origins(mesh.vertices[rep], normals_u + origin_pull(mesh, rep, inverse))
    return Plan(st=st, scene=scene, ds=shared_direction_set(st), origins32=scene.to_internal(origins),
                frames=tangent_frames(normals_u), P=sh_frame_matrix(st.up), order=morton_order(mesh.vertices[rep]),
                n_chunks=-(-len(rep) // CHUNK_VERTICES), eps=scene.eps)


def scene_eps(mesh: Mesh) -> float:
    """The origin offset :class:`~prtbake.raycast.RayScene` would have, without building it.

    ``EPS_REL`` times the diagonal of the bounding box of the vertices that
    faces use, computed exactly as RayScene does (the same float).
    """
    v = np.asarray(mesh.vertices, dtype=np.float64)
    used = v[np.unique(mesh.faces)]
    return EPS_REL * float(np.linalg.norm(used.max(axis=0) - used.min(axis=0)))


def index_plan(mesh: Mesh, st: Settings, rep: np.ndarray) -> Plan:
    """A plan without the scene, origins or frames: the chunking and the direction set only."""
    return Plan(st=st, scene=None, ds=shared_direction_set(st), origins32=None, frames=None,
                P=sh_frame_matrix(st.up),
                order=morton_order(mesh.vertices[rep]), n_chunks=-(-len(rep) // CHUNK_VERTICES),
                eps=scene_eps(mesh))


def sub_plan(plan: Plan, pick: np.ndarray, st: Settings, ds: DirectionSet) -> Plan:
    """A plan over the baked vertices ``pick`` only (same scene), in that order, with ``st`` and ``ds``."""
    k = len(pick)
    return Plan(st=st, scene=plan.scene, ds=ds, origins32=plan.origins32[pick], frames=plan.frames[pick], P=plan.P,
                order=np.arange(k), n_chunks=-(-k // CHUNK_VERTICES), eps=plan.eps)

def chunk_ids(plan: Plan, k: int) -> np.ndarray:
    """The unique-vertex ids of chunk k, in Morton order."""
    return plan.order[k * CHUNK_VERTICES:(k + 1) * CHUNK_VERTICES]


def chunk_rotations(plan: Plan, k: int, ids: np.ndarray):
    """Local → world matrices M = F Rz(α) of a chunk, and the SH-frame ones P M."""
    rng = np.random.default_rng(np.random.SeedSequence(plan.st.seed, spawn_key=(1, k)))
    alpha = rng.random(len(ids)) * (2.0 * np.pi)
    M = plan.frames[ids] @ rz(alpha)
    return M, plan.P @ M

