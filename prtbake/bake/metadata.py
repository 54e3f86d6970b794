"""The meta record of a bake's :class:`~prtbake.transfer.TransferFile`: settings, mesh, choices, timings."""

from __future__ import annotations

import numpy as np

from .. import __version__
from ..mesh import Mesh
from ..raycast import EPS_REL
from ..transfer import FORMAT, FORMAT_VERSION, SH_CONVENTION, mesh_hash
from .settings import AUTO_BATCH, AUTO_MAX_SAMPLES, AUTO_MIN_SAMPLES, CHUNK_VERTICES, Settings
from .trace import Stats

__all__ = ["bake_meta"]


def bake_meta(mesh: Mesh, st: Settings, *, n_out: int, grey: bool, eps, robust: bool, n_baked: int,
              n_orphans: int, meta_bands, samples_used, calibration, stats: Stats, wall: float, pass_times: list,
              workers_used: int, route: str, counts: dict) -> dict:
    """The meta dict of a finished bake (see docs/baking.md, "Output").

    ``n_out``: the bands kept; ``eps``: the scene's origin offset (None
    without rays); ``meta_bands``: the ``n_bands="auto"`` record or None;
    ``samples_used`` (u,): samples per baked vertex or None;
    ``calibration``: the ``samples="auto"`` calibration's notes or None;
    ``counts``: chunks "run" and "resumed".
    """
    meta = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "n_bands": n_out,
        "mode": st.mode,
        "bounces": st.bounces,
        "samples": "auto" if st.samples_auto else (0 if st.mode == "unshadowed" else st.samples),
        "sampler": st.sampler,
        "control_variate": st.control_variate if st.mode != "unshadowed" else None,
        "seed": st.seed,
        "tol": st.tol if (st.samples_auto or st.bands_auto) else None,
        "up": st.up,
        "sh_convention": SH_CONVENTION,
        "prtbake_version": __version__,
        "mesh_hash": mesh_hash(mesh.vertices, mesh.faces),
        "source": mesh.source,
        "albedo": "grey" if grey else "coloured",
        "transfer_layout": "(v, c)" if grey else "(v, 3, c) channels R, G, B",
        "radiometry": "transfer includes rho/pi: exit radiance = transfer . L (SH frame)",
        "unshadowed": "closed form (rho/pi) A_l y_l^m(n)" if st.mode == "unshadowed" else None,
        "eps_rel": EPS_REL,
        "eps": eps,
        "robust": bool(robust),
        "back_faces": "occluded (shadowed); dark (interreflected)",
        "normals_source": mesh.normals_source,
        "repairs": dict(mesh.repairs),
        "node_names": list(mesh.node_names),
        "vertex_map": "vertex_node indexes node_names; vertex_index is the vertex's index within that node "
                      "in the source file (see prtbake.mesh)",
        "vertices_baked": int(n_baked),
        "orphans": int(n_orphans),
        "chunk_vertices": CHUNK_VERTICES,
        "bands_auto": meta_bands,
        "samples_auto": None,
        "rays": int(stats.rays),
        "timing": {"wall_seconds": wall, "pass_seconds": pass_times, "ray_seconds": stats.ray_seconds,
                   "busy_seconds": stats.busy_seconds, "workers": workers_used, "route": route,
                   "chunks_run": counts["run"], "chunks_resumed": counts["resumed"]},
    }
    if st.samples_auto and samples_used is not None and len(samples_used):
        meta["samples_auto"] = {"tol": st.tol, "batch": AUTO_BATCH, "min": AUTO_MIN_SAMPLES,
                                "max": AUTO_MAX_SAMPLES, "mean": float(samples_used.mean()),
                                "median": float(np.median(samples_used)),
                                "at_min": int((samples_used == AUTO_MIN_SAMPLES).sum()),
                                "at_max": int((samples_used >= AUTO_MAX_SAMPLES).sum()),
                                "calibration": calibration}
    return meta
