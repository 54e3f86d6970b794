""":func:`bake`: the baker's passes in order, from a mesh to a :class:`~prtbake.transfer.TransferFile`.

The steps, each in a module of its own: the settings are checked
(:mod:`.settings`); identical vertices are found (:mod:`.geometry`); the
plan is built (:mod:`.plan`, :mod:`.directions`); ``samples="auto"`` runs
its pilot and allocates (:mod:`.auto_samples`); the direct pass
(:mod:`.trace`) and the bounces (:mod:`.bounces`) run on a runner
(:mod:`.runners`, :mod:`.task`) through the checkpoint (:mod:`.checkpoint`)
and the progress bar (:mod:`.progress`); the albedo is folded in;
``n_bands="auto"`` truncates (:mod:`.auto_bands`); the meta is written
(:mod:`.metadata`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .. import sh
from ..errors import PrtbakeError
from ..frames import sh_frame_matrix
from ..mesh import Mesh, load_mesh
from ..transfer import TransferFile
from ..visibility import VisibilityMaps, map_bytes
from .auto_bands import BandsProbe, bands_probe, decide_bands, light_arg
from .auto_samples import allocate_samples
from .bounces import interreflect
from .checkpoint import Checkpoint, checkpoint_fields
from .geometry import unique_vertices
from .metadata import bake_meta
from .plan import chunk_ids
from .progress import Progress
from .runners import make_runner, run_pass
from .settings import DEFAULT_BANDS, DEFAULT_SAMPLER, DEFAULT_SAMPLES, DEFAULT_TOL, DEFAULT_VISIBILITY, Settings, \
    int_arg, make_settings, uses_bands_probe
from .task import PlanInputs
from .trace import Stats
from .vismap import coarse_step

__all__ = ["bake"]


def bake(mesh, n_bands=DEFAULT_BANDS, mode: str = "shadowed", bounces=None, samples=DEFAULT_SAMPLES,
         sampler: str = DEFAULT_SAMPLER, seed: int = 0, tol: float = DEFAULT_TOL, workers=None,
         progress=False, *, up: str | None = None, robust: bool = False,
         log=None, light=None, scheduler=None, dask_workers=None, checkpoint=None,
         resume: bool = False, control_variate: bool = True, visibility=DEFAULT_VISIBILITY,
         material=None, albedo: str = "vertex") -> TransferFile:
    """Bake per-vertex SH transfer (the method: :mod:`prtbake.bake` and docs/baking.md).

    Parameters
    ----------
    mesh : Mesh or path
        A :class:`prtbake.mesh.Mesh`, or a file for :func:`prtbake.mesh.load_mesh`.
    n_bands : int in [1, MAX_BANDS] or "auto"
        "auto": the fewest bands whose truncation error is at most ``tol``.
    mode : {"unshadowed", "shadowed", "interreflected", "glossy"}
        "glossy" also bakes the transfer matrix (:mod:`prtbake.bake.glossy`);
        fixed ``n_bands`` and ``samples`` only.
    bounces : int, optional
        Indirect bounces (interreflected only; default :data:`DEFAULT_BOUNCES`).
    samples : int in [1, MAX_SAMPLES] or "auto"
        Directions per vertex (over the whole sphere for "uniform", of which
        the upper half is traced); "auto": adaptive to ``tol``.
    sampler : one of :data:`SAMPLERS`
    seed : int >= 0
    tol : float > 0
        For "auto" samples/bands, a fraction of :data:`OPEN_NORM` (with
        ``light``, the bands' is relative relit radiance).
    workers : int, optional
        Threads (default: all cores; unused with ``scheduler``).  The output
        does not depend on it.
    progress : bool or callable
        True: a tqdm bar on stderr.  A callable is called as
        ``progress(chunks_done, chunks_total)`` after each chunk; it may
        raise to stop the bake (finished chunks are already checkpointed).
    up : {"y", "z"}, optional
        Override the mesh's up axis.
    robust : bool
        Embree's robust traversal (see :mod:`prtbake.raycast`).
    log : callable, optional
        Receives one-line notes (e.g. the ``n_bands="auto"`` choice).
    light : array_like (n², 3), optional
        The SH-frame light the result will be relit with; only used by
        ``n_bands="auto"``.
    scheduler : str or distributed.Client, optional
        Run the chunks on a Dask cluster (:mod:`prtbake.distributed`): an
        address, ``"local"`` or a connected ``Client``; the result is
        bit-identical.  None (default): threads, no Dask import.
    dask_workers : int, optional
        Worker processes of ``scheduler="local"`` (default: all cores).
    checkpoint : path, optional
        A folder (:func:`checkpoint_folder` names the one beside an output)
        where each finished chunk is written atomically; left in place
        (:func:`remove_checkpoint` once the result is saved).
    resume : bool
        Continue from ``checkpoint``'s chunks (refused, naming what differs,
        when they are from another bake).
    control_variate : bool
        Subtract the direction set's known error on an open vertex (default);
        False: the plain Monte-Carlo estimator, for comparisons.
    visibility : "off", "auto" or int in [MIN_RES, MAX_RES]
        Also bake per-vertex visibility maps over the sphere
        (:mod:`prtbake.visibility`, :mod:`.vismap`) of that many cells per side
        ("auto": :data:`AUTO_VISIBILITY_RES`), for compact lights' sharp
        shadows; "off" (default): none, and the bake is unchanged.
    material : prtbake.glossy.Material, optional
        Roughness and metallic of ``mode="glossy"`` (required there, refused
        elsewhere): the transfer then carries the diffuse albedo
        (1 − F0)(1 − metallic) ρ (:func:`prtbake.glossy.diffuse_colour`).
    albedo : {"vertex", "texture"}
        "vertex" (default): the vertex's own albedo is folded into its
        transfer (exit radiance = T · L).  "texture" (a mesh with a
        base-colour texture, ``mesh.texturing``): it is left out, so that
        exit radiance = ρ(x) · (T · L) with ρ sampled wherever the surface is
        seen; the bounces still carry the albedo (at the vertices) of the
        surfaces the light bounced off.  ``meta["albedo"]`` is "texture".

    Returns
    -------
    TransferFile
        transfer (v, c) or (v, 3, c) float32 with ρ/π folded in (1/π only
        for ``albedo="texture"``); the meta records every setting, the mesh
        hash and the timings; ``visibility`` holds the maps when asked for
        (``meta["visibility"]`` describes them).
    """
    t_wall = time.perf_counter()
    if not isinstance(mesh, Mesh):
        mesh = load_mesh(mesh, up=up or "y")
    st = make_settings(n_bands, mode, bounces, samples, sampler, seed, tol, workers, up or mesh.up, control_variate,
                       visibility)
    if albedo not in ("vertex", "texture"):
        raise ValueError(f"albedo (--albedo) must be 'vertex' or 'texture', got {albedo!r}")
    textured = albedo == "texture"
    if textured and getattr(mesh, "texturing", None) is None:
        raise PrtbakeError(f"{mesh.source or 'the mesh'} has no base-colour texture with texture coordinates: "
                           "bake it with --albedo vertex")
    if textured and material is not None:
        raise PrtbakeError("--albedo texture does not combine with --mode glossy yet (the glossy transfer carries "
                           "its diffuse albedo): bake one or the other")
    if textured and st.visibility:
        # the compact-light split folds the vertex albedo into its own term; it has no texture route yet
        raise PrtbakeError("--albedo texture does not combine with --visibility yet: bake one or the other")
    L_auto = light_arg(light, st.n_bands) if (light is not None and st.bands_auto) else None
    if (material is None) == (st.mode == "glossy"):
        raise ValueError("mode glossy needs a material (roughness, metallic), and only mode glossy takes one")
    grey = mesh.grey
    rho = mesh.albedo[:, 0] if grey else mesh.albedo  # (v,) or (v, 3)
    if material is not None:
        from ..glossy import diffuse_colour

        d = diffuse_colour(mesh.albedo, material.metallic)
        rho = d[:, 0] if grey else d
    rep, inverse = unique_vertices(mesh)
    live = inverse >= 0
    if resume and checkpoint is None:
        raise ValueError("resume (--resume) needs a checkpoint folder")
    if dask_workers is not None:
        dask_workers = int_arg(dask_workers, "dask_workers (--dask-workers)", 1, 4096)

    if st.mode == "unshadowed" or len(rep) == 0:
        passes = _Passes(T_unit=_unshadowed(mesh, st, live), route="threads" if scheduler is None else "dask",
                         workers_used=st.workers)
    else:
        passes = _trace_passes(mesh, st, rep, inverse, rho, grey, robust=robust, scheduler=scheduler,
                               dask_workers=dask_workers, log=log, progress=progress, checkpoint=checkpoint,
                               resume=resume, receiver_albedo=not textured)
    T_total = passes.T_total
    if T_total is None and textured:  # no bounces: the unit-albedo direct transfer, ρ(x) applied where seen
        T_total = passes.T_unit
    elif T_total is None:  # no bounces: the albedo folded into the direct transfer
        T_total = passes.T_unit * rho[:, None] if grey else passes.T_unit[:, None, :] * rho[:, :, None]
    rho_out, grey_out = rho, grey  # the albedo T_total holds at its own vertex
    if textured:
        grey_out = T_total.ndim == 2
        rho_out = np.ones(mesh.n_vertices) if grey_out else np.ones((mesh.n_vertices, 3))

    meta_bands = None
    n_out = st.n_bands
    if st.bands_auto:
        choice = decide_bands(T_total, st, L_auto, rho_out, grey_out, live, rep, passes.probe, passes.noise_v)
        n_out, meta_bands = choice.n_bands, choice.meta
        T_total = T_total[..., : n_out * n_out]
        if log is not None:
            log(choice.message)
    if not np.isfinite(T_total).all():
        raise PrtbakeError("the bake produced NaN or Inf (please report this with the mesh)")

    wall = time.perf_counter() - t_wall
    meta = bake_meta(mesh, st, n_out=n_out, grey=grey, eps=passes.eps, robust=robust, n_baked=len(rep),
                     n_orphans=int((~live).sum()), meta_bands=meta_bands, samples_used=passes.samples_used,
                     calibration=passes.calibration, stats=passes.stats, wall=wall, pass_times=passes.pass_times,
                     workers_used=passes.workers_used, route=passes.route, counts=passes.counts)
    if textured:
        meta["albedo"] = "texture"
        meta["transfer_layout"] = "(v, c)" if grey_out else "(v, 3, c) channels R, G, B"
        meta["radiometry"] = ("transfer includes 1/pi and the albedo of bounced-off surfaces, not the receiver's: "
                              "exit radiance = rho(x) * (transfer . L), rho the base-colour texture at x")
    if getattr(mesh, "notes", None):
        meta["material_notes"] = list(mesh.notes)
    matrix = None
    if material is not None:
        from ..glossy import glossy_meta

        meta["radiometry"] = ("transfer includes the diffuse albedo (1-F0)(1-metallic)rho/pi: diffuse radiance = "
                              "transfer . L; incident radiance L_in = transfer_matrix L (SH frame)")
        meta["glossy"] = glossy_meta(material, st.n_bands)
        matrix = passes.M_unit if passes.M_unit is not None else np.zeros((mesh.n_vertices, n_out**2, n_out**2),
                                                                          dtype=np.float32)
    vis = None
    if st.visibility:
        vis = _full_maps(passes.vis_bits, st.visibility, inverse, live)
        meta["visibility"] = {**vis.meta, "rays": passes.vis_rays, "below_tangent_plane": "occluded (not traced)",
                              "coarse_step": coarse_step(st.visibility)}
    return TransferFile(
        transfer=np.ascontiguousarray(T_total, dtype=np.float32),
        vertices=mesh.vertices, faces=mesh.faces, normals=mesh.normals,
        albedo=mesh.albedo.astype(np.float32), vertex_node=mesh.vertex_node, vertex_index=mesh.vertex_index,
        meta=meta, visibility=vis, matrix=matrix, texturing=mesh.texturing if textured else None)


def _full_maps(bits_u, res: int, inverse: np.ndarray, live: np.ndarray) -> VisibilityMaps:
    """(v, bytes) maps of every vertex from the baked ones (copies share their twin's; orphans all occluded)."""
    out = np.zeros((len(inverse), map_bytes(res)), dtype=np.uint8)
    if bits_u is not None and live.any():
        out[live] = bits_u[inverse[live]]
    return VisibilityMaps(out, res)


@dataclass
class _Passes:
    """What a bake's passes give back: the transfer and what the band choice and the meta need."""

    T_unit: np.ndarray | None = None  # (v, c) unit-albedo direct transfer, SH frame
    T_total: np.ndarray | None = None  # with the bounces and the albedo (interreflected with bounces), else None
    M_unit: np.ndarray | None = None  # (v, c, c) float32 glossy transfer matrix, SH frame (mode glossy)
    eps: float | None = None  # the scene's origin offset (None: no rays)
    noise_v: np.ndarray | None = None  # n_bands="auto": the direct pass's noise, unit albedo (decide_bands)
    probe: BandsProbe | None = None  # n_bands="auto", shadowed at a fixed count
    samples_used: np.ndarray | None = None  # (u,) samples per baked vertex
    calibration: dict | None = None  # samples="auto": the calibration's notes
    stats: Stats = field(default_factory=Stats)
    pass_times: list = field(default_factory=list)
    counts: dict = field(default_factory=lambda: {"run": 0, "resumed": 0})  # chunks run and resumed
    route: str = "threads"
    workers_used: int = 1
    vis_bits: np.ndarray | None = None  # (u, bytes) uint8 visibility maps of the baked vertices
    vis_rays: int = 0  # rays the visibility pass traced


def _unshadowed(mesh: Mesh, st: Settings, live: np.ndarray) -> np.ndarray:
    """(v, c) the closed form (1/π) A_l y_l^m(n) (B.37 with the clamped-cosine zonal coefficients): no rays."""
    P = sh_frame_matrix(st.up)
    zonal = sh.clamped_cosine_zonal(st.n_bands) / np.pi
    T_unit = np.zeros((mesh.n_vertices, st.n_bands ** 2))
    if live.any():
        T_unit[live] = sh.rotate_zonal(zonal, mesh.normals[live] @ P.T)
    return T_unit


def _trace_passes(mesh: Mesh, st: Settings, rep: np.ndarray, inverse: np.ndarray, rho: np.ndarray, grey: bool, *,
                  robust, scheduler, dask_workers, log, progress, checkpoint, resume,
                  receiver_albedo: bool = True) -> _Passes:
    """The traced passes: [the pilot,] the direct pass[, the band probe], the bounces, on a runner."""
    V, c = mesh.n_vertices, st.n_bands ** 2
    live = inverse >= 0
    out = _Passes()
    inputs = PlanInputs(mesh, st, rep, inverse, robust)
    # on Dask the workers build the scene; this process needs only the chunking and direction set
    plan = inputs.built()[0] if scheduler is None else inputs.index_plan()
    out.eps = plan.eps
    store = None
    if checkpoint is not None:
        store = Checkpoint(checkpoint, checkpoint_fields(mesh, st, robust), resume)
    runner = make_runner(scheduler, inputs, st.workers, dask_workers, log)
    n_passes = 1 + st.bounces + (1 if st.samples_auto else 0) + (1 if st.visibility else 0)
    prog = Progress(progress, n_passes * plan.n_chunks, len(rep) * (1 + st.bounces + (1 if st.visibility else 0)),
                    runner.route != "threads")
    all_chunks = range(plan.n_chunks)
    ids_of = lambda k: chunk_ids(plan, k)  # noqa: E731

    def a_pass(name, kind, per_chunk=None, shared=()):
        return run_pass(runner, store, prog, out.counts, name, kind, all_chunks, ids_of, per_chunk, shared)

    def local_plan():
        """The plan with its scene, in this process (the auto modes' calibration traces here, on threads)."""
        return plan if plan.scene is not None else inputs.built()[0]

    try:
        with runner:
            out.route, out.workers_used = runner.route, runner.threads
            t0 = time.perf_counter()
            Tu = np.zeros((len(rep), c))
            nb_of = np.zeros(len(rep), dtype=np.int64)
            noise_u = None
            per_chunk = None
            if st.samples_auto:
                alloc = allocate_samples(plan, a_pass, local_plan, inverse, mesh.faces, st.tol, out.stats)
                per_chunk, out.calibration = alloc.per_chunk, alloc.calibration
            Mu = np.zeros((len(rep), c, c), dtype=np.float32) if st.mode == "glossy" else None
            for _, r in a_pass("direct", "glossy" if Mu is not None else "direct", per_chunk):
                Tu[r.ids] = r.T
                if Mu is not None:
                    Mu[r.ids] = r.M
                if r.noise is not None:
                    if noise_u is None:
                        noise_u = np.zeros((len(rep), r.noise.shape[1]))
                    noise_u[r.ids] = r.noise
                nb_of[r.ids] = r.samples // plan.ds.batch_size
                out.stats.add(r.stats)
            out.samples_used = nb_of * plan.ds.batch_size
            if uses_bands_probe(st):  # on this machine's threads, whatever the route
                out.probe = bands_probe(local_plan())
                out.stats.rays += out.probe.rays
            out.pass_times.append(time.perf_counter() - t0)
            out.T_unit = np.zeros((V, c))
            out.T_unit[live] = Tu[inverse[live]]
            if Mu is not None:
                out.M_unit = np.zeros((V, c, c), dtype=np.float32)
                out.M_unit[live] = Mu[inverse[live]]
            if noise_u is not None:
                out.noise_v = np.zeros((V, noise_u.shape[1]))
                out.noise_v[live] = noise_u[inverse[live]]
            if st.bounces:
                out.T_total, s = interreflect(plan, out.T_unit, rho, grey, inverse, nb_of, a_pass, out.pass_times,
                                              receiver_albedo=receiver_albedo)
                out.stats.add(s)
            if st.visibility:
                t0 = time.perf_counter()
                out.vis_bits = np.zeros((len(rep), map_bytes(st.visibility)), dtype=np.uint8)
                rays0 = out.stats.rays
                for _, r in a_pass("vismap", "vismap"):
                    out.vis_bits[r.ids] = r.bits
                    out.stats.add(r.stats)
                out.vis_rays = out.stats.rays - rays0
                out.pass_times.append(time.perf_counter() - t0)
    finally:
        prog.close()
    return out
