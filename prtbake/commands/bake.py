"""``prtbake bake MESH -o OUT``: bake per-vertex SH transfer into a .npz or .glb file.

``--scheduler tcp://HOST:PORT`` (or ``local``, or ``--dask-workers N``) runs
the chunks on a Dask cluster (:mod:`prtbake.distributed`), bit-identical to
the threaded bake.  ``--checkpoint`` (the default with a scheduler) keeps
each finished chunk in ``OUT.chunks/`` until the output is saved;
``--resume`` continues an interrupted bake from it.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from ..errors import PrtbakeError
from ._lighting_args import add_convention_argument


def _int_or_auto(flag: str, lo: int, hi: int):
    def parse(text: str):
        if text == "auto":
            return "auto"
        try:
            v = int(text)
        except ValueError:
            raise PrtbakeError(f"{flag} must be an integer or 'auto', got {text!r}") from None
        if not lo <= v <= hi:
            raise PrtbakeError(f"{flag} must be between {lo} and {hi} (or 'auto'), got {v}")
        return v
    return parse


def register(sub):
    from ..bake import DEFAULT_BANDS, DEFAULT_SAMPLER, DEFAULT_SAMPLES, DEFAULT_TOL, MODES, SAMPLERS

    p = sub.add_parser(
        "bake", help="bake per-vertex SH transfer of a mesh",
        description="Bake per-vertex spherical-harmonic transfer (Sloan et al. 2002) of an OBJ/glTF/GLB/PLY "
                    "mesh into OUT (.npz, or .glb with _TRANSFERk vertex attributes). See docs/baking.md.")
    p.add_argument("mesh", metavar="MESH", help="mesh file (.obj, .glb, .gltf, .ply, .stl, .off)")
    p.add_argument("-o", "--out", required=True, metavar="OUT", help="output file, .npz or .glb")
    p.add_argument("--mode", default="shadowed", choices=MODES, help="transfer mode (default: shadowed)")
    p.add_argument("--roughness", default=None, metavar="R",
                   help="glossy: perceptual roughness in (0, 1] (GGX alpha = R^2); overrides the glTF material's")
    p.add_argument("--metallic", default=None, metavar="M",
                   help="glossy: metallic in [0, 1]; overrides the glTF material's (default 0 for other formats)")
    p.add_argument("--bounces", default=None, metavar="K",
                   help="indirect bounces added to the direct term (interreflected only; default 2)")
    p.add_argument("--bands", default=str(DEFAULT_BANDS), metavar="N|auto",
                   help=f"SH bands l < N, or 'auto' (fewest bands whose truncation error is below --tol; "
                        f"default {DEFAULT_BANDS})")
    p.add_argument("--samples", default=str(DEFAULT_SAMPLES), metavar="S|auto",
                   help=f"directions per vertex, or 'auto' (adaptive to --tol; default {DEFAULT_SAMPLES})")
    p.add_argument("--tol", default=DEFAULT_TOL, metavar="T",
                   help=f"tolerance for 'auto' and --refine auto, a fraction of a fully open white vertex's transfer "
                        f"norm (with --probe, of the relit radiance) (default {DEFAULT_TOL})")
    p.add_argument("--sampler", default=DEFAULT_SAMPLER, choices=SAMPLERS,
                   help=f"direction sampler (default: {DEFAULT_SAMPLER})")
    p.add_argument("--no-control-variate", dest="control_variate", action="store_false",
                   help="the plain Monte-Carlo estimator, without subtracting the direction set's known error on "
                        "an open vertex (for comparisons; noisier)")
    p.add_argument("--seed", default="0", metavar="S", help="random seed (default 0)")
    p.add_argument("--up", default="y", choices=("y", "z"), help="world axis that is the SH pole (default y)")
    p.add_argument("--workers", default=None, metavar="N", help="worker threads (default: all cores)")
    p.add_argument("--robust", action="store_true", help="Embree's robust (crack-free) traversal, ~25%% slower")
    p.add_argument("--probe", default=None, metavar="FILE|SPEC",
                   help="the light the bake will be relit with (as for relight: EXR/HDR file, procedural:sky, "
                        "'sun-sky', ...): makes --bands auto keep the fewest bands whose relit error under it "
                        "is at most --tol (relative radiance), and --refine auto measure its misses in relit radiance")
    p.add_argument("--probe-flip", action="store_true", help="mirror the --probe left-right")
    add_convention_argument(p)
    p.add_argument("--albedo", default="vertex", choices=("vertex", "texture"),
                   help="'vertex' (default): each vertex's albedo is baked into its transfer; 'texture': it is "
                        "left out, and render, relight and view multiply by the base-colour texture where the "
                        "surface is seen (radiance = rho(x) (T . L)); needs a textured mesh")
    p.add_argument("--texture", default=None, metavar="IMAGE",
                   help="base-colour image (sRGB PNG/JPEG) for an OBJ/PLY with UVs whose file names none")
    p.add_argument("--visibility", default="off", metavar="auto|N|off",
                   help="also bake per-vertex visibility maps over the sphere (an N x N equal-area octahedral bitmask "
                        "per vertex, N in 4..90; 'auto' picks the resolution from docs/visibility.md's chart), for "
                        "compact lights' sharp shadows (default off)")
    p.add_argument("--quiet", action="store_true", help="no progress bar or summary on stderr")
    p.add_argument("--refine", default="off", metavar="auto|off",
                   help="'auto': split the surface where the interpolated transfer (with --probe, the relit "
                        "radiance) misses the baked transfer at edge midpoints by more than --tol, and bake the "
                        "new vertices, until none does (default off; see docs/baking.md)")
    p.add_argument("--max-vertices", default=None, metavar="N", help="vertex budget of --refine auto")
    p.add_argument("--refine-weight", default="edge", metavar="edge|area",
                   help="--refine auto: compare each edge's miss with --tol as it is ('edge', default), or scaled by "
                        "the square root of the area of its faces over the input's mean ('area': the per-pixel "
                        "error's weighting; fewer vertices along hard shadows, more over large smooth faces)")
    p.add_argument("--compress", default=None, metavar="K,P|tol=T",
                   help="also write the clustered-PCA form beside OUT as OUT's stem + .cpca.npz: K clusters of P "
                        "basis vectors, or the smallest size whose relit error under --probe (default: analytic "
                        "lights) is at most T (as `prtbake compress`; see docs/compression.md)")
    g = p.add_argument_group("distributed bakes (needs the 'distributed' extra: dask.distributed)")
    g.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT|local",
                   help="run the chunks on the Dask cluster at this scheduler address, or on a LocalCluster of "
                        "--dask-workers processes started here ('local'); the result is bit-identical")
    g.add_argument("--dask-workers", default=None, metavar="N",
                   help="worker processes of --scheduler local (default: all cores; alone, implies local)")
    g.add_argument("--checkpoint", default=None, action=argparse.BooleanOptionalAction,
                   help="keep finished chunks in OUT.chunks/ until OUT is saved, for --resume "
                        "(default: on with --scheduler, off otherwise)")
    g.add_argument("--resume", action="store_true",
                   help="continue an interrupted bake from OUT.chunks/ (same mesh and settings: checked)")
    p.set_defaults(func=run)


def _int(flag: str, text, lo: int, hi: int | None = None):
    if text is None:
        return None
    try:
        v = int(text)
    except (TypeError, ValueError):
        raise PrtbakeError(f"{flag} must be an integer, got {text!r}") from None
    if v < lo or (hi is not None and v > hi):
        raise PrtbakeError(f"{flag} must be {'>= ' + str(lo) if hi is None else f'between {lo} and {hi}'}, "
                           f"got {v}")
    return v


def _float(flag: str, text):
    if text is None:
        return None
    try:
        v = float(text)
    except (TypeError, ValueError):
        raise PrtbakeError(f"{flag} must be a number, got {text!r}") from None
    return v


def parse_visibility(text: str, mode: str):
    """``--visibility auto|N|off`` checked: "auto", "off" or the resolution."""
    from ..visibility import MAX_RES, MIN_RES

    if text in ("auto", "off"):
        value = text
    else:
        try:
            value = int(text)
        except ValueError:
            raise PrtbakeError(f"--visibility must be 'auto', 'off' or a resolution N, got {text!r}") from None
        if not MIN_RES <= value <= MAX_RES:
            raise PrtbakeError(f"--visibility must be between {MIN_RES} and {MAX_RES} (or 'auto' or 'off'), "
                               f"got {value}")
    if value != "off" and mode == "unshadowed":
        raise PrtbakeError("--visibility needs --mode shadowed or interreflected (unshadowed traces no rays)")
    return value


def _compress_spec(text):
    """``"K,P"`` or ``"tol=T"`` → keyword arguments of the compression (checked as `prtbake compress`)."""
    if text is None:
        return None
    from .compress import check_compress_arguments

    kw = {"clusters": None, "pca": None, "tol": None}
    try:
        if text.startswith("tol="):
            kw["tol"] = float(text[4:])
        else:
            k, p = text.split(",")
            kw["clusters"], kw["pca"] = int(k), int(p)
    except ValueError:
        raise PrtbakeError(f"--compress must be K,P (clusters, basis vectors) or tol=T, got {text!r}") from None
    check_compress_arguments(kw["clusters"], kw["pca"], kw["tol"], 0, None)
    return kw


def run(args) -> int:
    from ..bake import MAX_BANDS, MAX_SAMPLES, bake, checkpoint_folder, remove_checkpoint
    from ..mesh import load_mesh
    from ..transfer import SUFFIXES, save_transfer

    bands = _int_or_auto("--bands", 1, MAX_BANDS)(args.bands)
    samples = _int_or_auto("--samples", 1, MAX_SAMPLES)(args.samples)
    bounces = _int("--bounces", args.bounces, 0, 64)
    if bounces and args.mode != "interreflected":
        raise PrtbakeError(f"--bounces needs --mode interreflected (got --mode {args.mode})")
    seed = _int("--seed", args.seed, 0, 2**63 - 1)
    workers = _int("--workers", args.workers, 1, 1024)
    material_args = [_float(flag, text) for flag, text in (("--roughness", args.roughness),
                                                           ("--metallic", args.metallic))]
    if args.mode != "glossy" and any(x is not None for x in material_args):
        raise PrtbakeError(f"--roughness and --metallic need --mode glossy (got --mode {args.mode})")
    if args.mode == "glossy" and (bands == "auto" or samples == "auto"):
        raise PrtbakeError("--mode glossy bakes a fixed count: give --bands N and --samples S, not 'auto'")
    if args.mode == "glossy" and args.refine != "off":
        raise PrtbakeError("--mode glossy cannot --refine auto yet")
    try:
        tol = float(args.tol)
    except ValueError:
        raise PrtbakeError(f"--tol must be a number, got {args.tol!r}") from None
    if not tol > 0 or tol == float("inf"):
        raise PrtbakeError(f"--tol must be a positive number, got {args.tol}")
    out = Path(args.out)
    if out.suffix.lower() not in SUFFIXES:
        raise PrtbakeError(f"unknown output format {out.suffix or '(no suffix)'!r} for -o {out}: "
                           f"use {' or '.join(SUFFIXES)}")
    if not (out.parent if str(out.parent) else Path(".")).is_dir():
        raise PrtbakeError(f"output folder does not exist: {out.parent}")
    dask_workers = _int("--dask-workers", args.dask_workers, 1, 4096)
    compress = _compress_spec(args.compress)
    scheduler = args.scheduler
    if scheduler is not None and not scheduler.strip():
        raise PrtbakeError("--scheduler must be 'local' or a Dask scheduler address (tcp://HOST:PORT), got ''")
    if dask_workers is not None and scheduler not in (None, "local"):
        raise PrtbakeError(f"--dask-workers sizes a local cluster: it does not apply to --scheduler {scheduler}")
    if dask_workers is not None and scheduler is None:
        scheduler = "local"
    if scheduler is not None and workers is not None:
        raise PrtbakeError("--workers sets this machine's threads: with --scheduler the cluster's workers bake "
                           "(use --dask-workers for a local cluster)")
    if args.resume and args.checkpoint is False:
        raise PrtbakeError("--resume needs the checkpoint: drop --no-checkpoint")
    # the defaults (--refine off, --refine-weight edge) need no refine module: its import is start-up time
    refine_asked = args.refine != "off" or args.refine_weight != "edge"
    if refine_asked:
        from ..refine import REFINE_MODES, REFINE_WEIGHTS

        if args.refine not in REFINE_MODES:
            raise PrtbakeError(f"--refine must be 'auto' or 'off', got {args.refine!r}")
    visibility = parse_visibility(args.visibility, args.mode)
    max_vertices = _int("--max-vertices", args.max_vertices, 1)
    if max_vertices is not None and args.refine == "off":
        raise PrtbakeError("--max-vertices is the budget of --refine auto")
    if refine_asked and args.refine_weight not in REFINE_WEIGHTS:
        raise PrtbakeError(f"--refine-weight must be 'edge' or 'area', got {args.refine_weight!r}")
    if args.refine_weight != "edge" and args.refine == "off":
        raise PrtbakeError("--refine-weight applies to --refine auto")
    if args.refine == "auto" and (args.resume or args.checkpoint):
        raise PrtbakeError("--refine auto bakes several meshes in turn: it cannot --checkpoint or --resume")
    use_checkpoint = args.resume or (args.checkpoint if args.checkpoint is not None else
                                     scheduler is not None and args.refine == "off")
    folder = checkpoint_folder(out) if use_checkpoint else None

    def log(msg):
        if not args.quiet:
            print(f"prtbake: {msg}", file=sys.stderr)

    if folder is None and checkpoint_folder(out).is_dir():
        log(f"note: {checkpoint_folder(out)} holds an interrupted bake's chunks; --resume would continue it")
    elif args.resume and not folder.is_dir():
        log(f"--resume: no {folder}; baking from the start")
    t0 = time.perf_counter()
    mesh = load_mesh(args.mesh, up=args.up, texture=args.texture)
    for note in mesh.notes:
        log(f"note: {note}")
    material = None
    if args.mode == "glossy":
        from ..materials import glossy_material

        material = glossy_material(args.mesh, *material_args, log=log)
    light = lit = None
    probe_meta = None
    if args.probe is not None:
        if bands != "auto" and args.refine == "off":
            if compress is None:
                log(f"--probe informs --bands auto, --refine auto, --compress and meta['lights'] (its compact "
                    f"lights); baking {bands} bands as asked")
        else:
            from ..bake import AUTO_MAX_BANDS
            from ..scenes import resolve_probe

            lit = resolve_probe(args.probe, n_bands=AUTO_MAX_BANDS if bands == "auto" else bands, up=mesh.up,
                                flip=args.probe_flip, window="none", convention=args.probe_convention)
            light = lit.coeffs
            probe_meta = {"label": lit.label, "convention": lit.convention, "flip": bool(args.probe_flip)}
    kw = dict(n_bands=bands, mode=args.mode, bounces=bounces, samples=samples, sampler=args.sampler, seed=seed,
              tol=tol, workers=workers, progress=not args.quiet, robust=args.robust, log=log, light=light,
              scheduler=scheduler, dask_workers=dask_workers, checkpoint=folder, resume=args.resume,
              control_variate=args.control_variate, visibility=visibility)
    if material is not None:
        kw["material"] = material
    if args.albedo != "vertex":  # the default route's call stays exactly as it was
        kw["albedo"] = args.albedo
    try:
        if args.refine == "auto":
            from ..refine import refine_bake

            result = refine_bake(mesh, tol=tol, max_vertices=max_vertices, light=light, log=log, lighting=lit,
                                 weight=args.refine_weight,
                                 bake_kwargs={k: v for k, v in kw.items() if k not in ("checkpoint", "resume")})
        else:
            result = bake(mesh, **kw)
    except BaseException as exc:
        refused = isinstance(exc, PrtbakeError) and str(exc).startswith(("--resume", "checkpoint"))
        if folder is not None and folder.is_dir() and not refused and not args.quiet:
            print(f"prtbake: finished chunks are kept in {folder}: rerun with --resume to continue",
                  file=sys.stderr)
        raise
    if probe_meta is not None:  # the light --bands auto was chosen for, as it was read
        result.meta["probe"] = probe_meta
    if args.probe is not None:  # its compact lights (meta["lights"]), for relight and the viewer
        from ..sunlight import record_light_split

        record_light_split(result, args.probe, flip=args.probe_flip, convention=args.probe_convention, log=log)
    save_transfer(out, result)
    if folder is not None:
        remove_checkpoint(folder)
    if compress is not None:
        from .compress import compress_and_save

        compress_and_save(result, out.with_name(out.stem + ".cpca.npz"), **compress, seed=0, refine=None,
                          probe=args.probe, probe_flip=args.probe_flip,
                          probe_convention=args.probe_convention, log=log)
    m = result.meta
    extra = f", {m['bounces']} bounces" if m["bounces"] else ""
    samples_txt = (f"auto ~{m['samples_auto']['mean']:.0f}" if m.get("samples_auto") else str(m["samples"]))
    if m.get("refine"):
        r = m["refine"]
        log(f"refined {r['input_vertices']} -> {r['vertices']} vertices ({r['added']} added in {r['passes']} passes, "
            f"{r['stopped']}; worst remaining miss {r['worst_miss']:.3g}, {r['input_detail_vertices']} input vertices "
            f"carry detail above --tol)")
    log(f"baked {len(result.vertices)} vertices ({m['n_bands']} bands, {m['mode']}{extra}, {samples_txt} "
        f"{m['sampler']} samples, {m['rays']} rays) in {time.perf_counter() - t0:.2f} s -> {out}")
    if result.visibility is not None:
        v = m["visibility"]
        log(f"visibility maps {v['res']}x{v['res']} ({v['bytes_per_vertex']} bytes per vertex, {v['rays']} rays)")
    if m["timing"].get("chunks_resumed"):
        log(f"resumed {m['timing']['chunks_resumed']} chunks from {folder}, baked {m['timing']['chunks_run']}")
    if mesh.repairs:
        log("repairs: " + ", ".join(f"{k} {v}" for k, v in sorted(mesh.repairs.items())))
    return 0
