"""One chunk's work as a picklable task: what the threaded runner and the Dask workers both run.

:class:`PlanInputs` is everything a process needs to build a bake's plan
(sent to each Dask worker once); :func:`chunk_work` runs one chunk of one
pass on it and returns the pass's named result (:data:`RESULT_TYPES`).
:func:`worker_chunk` is the same with the shared arrays as trailing
arguments, the form :meth:`distributed.Client.submit` is given.  Nothing
here knows which runner called it.
"""

from __future__ import annotations

import threading

import numpy as np

from ..mesh import Mesh
from .auto_samples import PilotResult, auto_pilot
from .bounces import BounceResult, bounce_chunk
from .glossy import GlossyResult, glossy_chunk
from .hits import HitStore
from .plan import Plan, index_plan, make_plan
from .settings import Settings
from .trace import DirectResult, direct_chunk
from .vismap import VismapResult, vismap_chunk

__all__ = ["CHUNK_KINDS", "RESULT_TYPES", "PlanInputs", "chunk_work", "worker_chunk"]

#: the kinds of chunk work: the ``samples="auto"`` pilot, the direct pass
#: (fixed count, or pass 2 of auto resuming a pilot state), one bounce, the visibility maps, the glossy direct pass
CHUNK_KINDS = ("pilot", "direct", "bounce", "vismap", "glossy")
#: the named result of each kind of chunk work
RESULT_TYPES = {"pilot": PilotResult, "direct": DirectResult, "bounce": BounceResult, "vismap": VismapResult,
                "glossy": GlossyResult}


class PlanInputs:
    """Everything a process needs to build a bake's :class:`Plan`: sent to each Dask worker once.

    The plan (Embree scene, direction set, chunking) is built on first use
    and cached on the object, so a worker holding the scattered inputs builds
    its scene once for all the chunks it runs; the cache never travels
    (``__getstate__``).
    """

    def __init__(self, mesh: Mesh, st: Settings, rep: np.ndarray, inverse: np.ndarray, robust: bool):
        self.mesh, self.st, self.rep, self.inverse, self.robust = mesh, st, rep, inverse, bool(robust)
        self._cache = None
        self._lock = threading.Lock()
        self.hit_store = HitStore()

    def __getstate__(self):
        return {"mesh": self.mesh, "st": self.st, "rep": self.rep, "inverse": self.inverse, "robust": self.robust}

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._cache = None
        self._lock = threading.Lock()
        self.hit_store = HitStore()

    def for_workers(self) -> PlanInputs:
        """The same inputs with only what a plan reads from the mesh (positions, faces, normals), to send.

        Albedo and the vertex map stay here (the albedo is folded in by this
        process); faces travel as int32 when they fit.
        """
        m = self.mesh
        faces = m.faces.astype(np.int32) if m.n_vertices < 2**31 else m.faces
        none = np.zeros(0, dtype=np.int64)
        slim = Mesh(vertices=m.vertices, faces=faces, normals=m.normals, albedo=np.zeros((0, 3)), vertex_node=none,
                    vertex_index=none, node_names=[], up=m.up, orphan=m.orphan, source=m.source)
        return PlanInputs(slim, self.st, self.rep, self.inverse, self.robust)

    def index_plan(self) -> Plan:
        """The chunking and direction set, with no scene (what a Dask client needs)."""
        return index_plan(self.mesh, self.st, self.rep)

    def built(self):
        """(plan, faces (f, 3) int64 contiguous), built once per process."""
        with self._lock:
            if self._cache is None:
                plan = make_plan(self.mesh, self.st, self.rep, self.robust, self.inverse)
                self._cache = (plan, np.ascontiguousarray(self.mesh.faces, dtype=np.int64))
            return self._cache


def chunk_work(inputs: PlanInputs, kind: str, k: int, per_chunk=None, shared=()):
    """One chunk's work: a :class:`~prtbake.bake.auto_samples.PilotResult`,
    :class:`~prtbake.bake.trace.DirectResult` or :class:`~prtbake.bake.bounces.BounceResult`.

    ``per_chunk``: (pilot state, batches per vertex) for pass 2 of
    ``samples="auto"``; ``shared``: (nb_of, prev) for a bounce.
    """
    plan, faces = inputs.built()
    if kind == "pilot":
        return auto_pilot(plan, k)
    if kind == "direct":
        if per_chunk is not None:
            return direct_chunk(plan, k, *per_chunk)
        if not plan.st.bounces or not inputs.hit_store.has_room():
            return direct_chunk(plan, k)  # occlusion queries: nothing more will be kept
        # a fixed-count interreflected bake: one closest-hit pass serves the direct term and every bounce
        records = []
        result = direct_chunk(plan, k, records=records)
        inputs.hit_store.put(k, records)
        return result
    if kind == "glossy":
        return glossy_chunk(plan, k)
    if kind == "bounce":
        nb_of, prev = shared
        return bounce_chunk(plan, k, nb_of, prev, faces, inputs.hit_store)
    if kind == "vismap":
        return vismap_chunk(plan, k)
    raise ValueError(f"kind must be one of {', '.join(CHUNK_KINDS)}, got {kind!r}")


def worker_chunk(inputs: PlanInputs, kind: str, k: int, per_chunk=None, *shared):
    """The task a Dask worker runs (see :mod:`prtbake.distributed`): :func:`chunk_work`, ``shared`` unpacked."""
    return chunk_work(inputs, kind, k, per_chunk, shared)
