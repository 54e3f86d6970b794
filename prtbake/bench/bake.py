"""``prtbake bench bake``: the baker's ray rate against bare Embree on the same rays.

For each mesh (the Stanford bunny, armadillo and dragon of ../shared/data, or
``--mesh PATH``) and each sample count (256 and 1024 at n_bands 4) it

1. bakes (shadowed, default sampler, all cores) and times the whole
   ``bake()`` call: rays/s and vertices/s of the bake;
2. regenerates exactly the rays that bake traced, chunk by chunk, and times
   only bare ``EmbreeScene.run(..., query="OCCLUDED")`` on them in this one
   thread: the single-process rate, × the number of cores = the ceiling;
3. prints the ratio bake rate / ceiling (target ≥ 0.9) and the fraction of
   the bake's wall time that is not ray tracing (target ≤ 15 %), measured
   with the bake's own per-thread timers: 1 − Σ(time inside Embree) /
   (workers × wall);
4. with ``--profile``, times each stage of one worker's chunk loop (direction
   generation, origins, rays, projection, SH rotation) on the first chunks;
5. with ``--routes``, compares the two ways to use every core on the same
   rays: threads sharing one scene, and processes that each build their own
   scene (BVH build included), both as bare Embree;
6. with ``--command``, runs the whole ``prtbake bake MESH -o OUT`` in a
   fresh interpreter at the same settings and prints its wall time against
   the ``bake()`` call inside it (the meta's ``wall_seconds``, same run):
   start-up, loading the mesh and writing the file are the difference.
   The target's line reads compiled modules from a bytecode cache, as an
   installed prtbake does; where the environment sets
   ``PYTHONDONTWRITEBYTECODE`` (a checkout run so compiles every module
   at each start), a second line times that, interleaved run by run;
7. with ``--orders``, times bare Embree on the bake's rays of the first
   mesh in other orders (each chunk's rays direction-major: the same rays,
   so the same per-vertex decorrelation; direction-major in blocks of 8
   directions; and, as a bound, without the per-vertex turn about the
   normal), by this thread's CPU time, which a loaded machine disturbs far
   less than wall time;
8. with ``--bounces N``, times ``mode="interreflected"`` with N bounces
   against the shadowed bake at the same samples, in interleaved triples
   with the route that traces every bounce again (no kept hits,
   :mod:`prtbake.bake.hits`).

The ceiling's rays are the bake's own, in the bake's order (its chunks'
vertices in Morton order, each vertex's rays together, swept in azimuth):
the order is the baker's choice, so a ceiling in another order would
measure the order, not the baker.  ``1-core × cores`` assumes two threads
trace twice as fast as one; the ``thr-ceil`` column measures bare Embree
on ``workers`` threads sharing the scene instead (what the bake can reach
on a loaded machine), and ``ratio2`` is the bake against it.  Neither
ceiling pays the plan's fixed cost (BVH build, Morton sort, frames).

The bake and its ceiling run back to back in one process, so they see the
same load on the shared cores; repeat with ``--repeats`` for medians.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

NAME = "bake"
HELP = ("bake: rays/s and vertices/s of the bake against bare Embree occlusion on the same rays x cores; "
        "--command: the whole command; --bounces N: interreflected against shadowed")

_DEFAULT_MESHES = ("stanford-bunny.obj", "armadillo.obj", "dragon_vrip_res3.ply")


def add_arguments(p):
    p.add_argument("--mesh", action="append", default=None, metavar="PATH",
                   help="mesh to bench (repeatable; default: bunny, armadillo, dragon from ../shared/data/meshes)")
    p.add_argument("--max-vertices", type=int, default=None, metavar="N",
                   help="bake only N vertices of each mesh (an even stride over them)")
    p.add_argument("--samples", default="256,1024", help="comma-separated sample counts (default 256,1024)")
    p.add_argument("--bands", type=int, default=4, help="n_bands (default 4)")
    p.add_argument("--workers", type=int, default=None, help="bake threads (default: all cores)")
    p.add_argument("--repeats", type=int, default=1, help="repeats; medians are reported (default 1)")
    p.add_argument("--profile", action="store_true", help="time the stages of a worker's chunk loop")
    p.add_argument("--glossy", action="store_true",
                   help="also the glossy bake (roughness 0.5) against the shadowed bake at the same samples, "
                        "interleaved pairs: the median of the per-pair time ratio (target <= 3)")
    p.add_argument("--routes", action="store_true", help="threads sharing one scene vs processes, bare Embree")
    p.add_argument("--one-worker", action="store_true",
                   help="also bake with one worker against the one-core rate (overhead without core contention)")
    p.add_argument("--command", action="store_true",
                   help="also time the whole 'prtbake bake' command against its bake() call (same run)")
    p.add_argument("--orders", action="store_true",
                   help="bare Embree on the bake's rays in direction-coherent orders against the bake's (CPU time)")
    p.add_argument("--bounces", type=int, default=None, metavar="N",
                   help="also time interreflected with N bounces against shadowed (kept hits and traced again)")


def bake_plan(mesh, n_bands, samples):
    """The bake's own plan (scene, direction set, chunks) for the given settings (shadowed, default sampler)."""
    from ..bake.geometry import unique_vertices
    from ..bake.plan import make_plan
    from ..bake.settings import DEFAULT_SAMPLER, DEFAULT_TOL, make_settings

    st = make_settings(n_bands, "shadowed", None, samples, DEFAULT_SAMPLER, 0, DEFAULT_TOL, 1, mesh.up)
    rep, inverse = unique_vertices(mesh)
    return make_plan(mesh, st, rep, inverse=inverse)


def chunk_rays(plan, k):
    """(origins, directions) float32, internal frame: the rays of chunk k's first batch, as the bake traces them."""
    from ..bake.plan import chunk_ids, chunk_rotations
    from ..bake.trace import trace_dirs, trace_origins

    ids = chunk_ids(plan, k)
    M, _ = chunk_rotations(plan, k, ids)
    d, n = trace_dirs(plan, M.astype(np.float32), plan.ds.batch_slices[0])
    return trace_origins(plan, ids, n), d


def _bare(plan, chunks):
    """(rays, seconds inside EmbreeScene.run) for bare occlusion of the bake's rays of ``chunks``."""
    rays, secs = 0, 0.0
    run = plan.scene.embree_scene.run
    for k in chunks:
        o, d = chunk_rays(plan, k)
        t0 = time.perf_counter()
        run(o, d, query="OCCLUDED")
        secs += time.perf_counter() - t0
        rays += len(o)
    return rays, secs


def _bare_threads(plan, workers):
    """Rays/s of bare occlusion of all the bake's rays on ``workers`` threads sharing its scene (chunks dealt round)."""
    from concurrent.futures import ThreadPoolExecutor

    chunks = list(range(plan.n_chunks))
    parts = [chunks[i::workers] for i in range(workers)]
    rays = [chunk_rays(plan, k) for k in chunks]  # built before the clock starts, as in _bare
    run = plan.scene.embree_scene.run

    def trace(part):
        for k in part:
            run(*rays[k], query="OCCLUDED")

    t0 = time.perf_counter()
    with ThreadPoolExecutor(workers) as pool:
        list(pool.map(trace, parts))
    return sum(len(rays[k][0]) for k in chunks) / (time.perf_counter() - t0)


def _command_env(cache: Path | None) -> dict:
    """The environment of a timed ``prtbake bake``: with ``cache``, compiled modules are read from and written to
    that folder (what an installed prtbake does: pip compiles its bytecode); with None, this process's own."""
    env = dict(os.environ)
    if cache is not None:
        env.pop("PYTHONDONTWRITEBYTECODE", None)
        env["PYTHONPYCACHEPREFIX"] = str(cache)
    return env


def _command(path, n_bands, samples, workers, env=None):
    """(whole-command seconds, its bake() call's seconds from the meta) of ``prtbake bake`` in a fresh interpreter."""
    import json
    import subprocess
    import sys
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "bench.npz"
        cmd = [sys.executable, "-m", "prtbake", "bake", str(path), "-o", str(out), "--samples", str(samples),
               "--bands", str(n_bands), "--workers", str(workers)]
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
        wall = time.perf_counter() - t0
        with np.load(out, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
    return wall, meta["timing"]["wall_seconds"]


def _command_rows(path, n_bands, samples, workers, repeats):
    """The ``--command`` lines: whole command ÷ its bake(), with bytecode cached (as installed), and, where this
    environment sets PYTHONDONTWRITEBYTECODE, as it runs here (every prtbake module compiled from source at each
    start), interleaved run by run."""
    import tempfile

    with tempfile.TemporaryDirectory() as cache:
        routes = {"": _command_env(Path(cache))}
        if os.environ.get("PYTHONDONTWRITEBYTECODE"):
            routes[", with PYTHONDONTWRITEBYTECODE=1 as set here"] = _command_env(None)
        _command(path, n_bands, samples, workers, routes[""])  # writes the cache; not timed
        runs = {k: [] for k in routes}
        for _ in range(repeats):
            for k, env in routes.items():
                runs[k].append(_command(path, n_bands, samples, workers, env))
    lines = []
    for k, rs in runs.items():
        whole, inner = np.array([r[0] for r in rs]), np.array([r[1] for r in rs])
        what = "target <= 1.3; bytecode cached, as installed" if not k else "every prtbake module compiled at start"
        lines.append(f"command {path.name}, S={samples}{k}: whole 'prtbake bake' {np.median(whole):.2f} s, its "
                     f"bake() {np.median(inner):.2f} s, ratio {np.median(whole / inner):.2f} ({what})")
    return lines


def _orders(plan, repeats, block=8):
    """{order: median thread CPU seconds / the bake order's} for bare occlusion of the bake's rays in other orders."""
    from ..bake.geometry import rz
    from ..bake.plan import chunk_ids
    from ..bake.trace import trace_dirs

    orders = {"bake (vertex-major)": [], "direction-major": [], f"direction-major, blocks of {block}": [],
              "direction-major, no per-vertex turn (correlated; a bound)": []}
    for k in range(0, plan.n_chunks, max(1, plan.n_chunks // 24)):
        o, d = chunk_rays(plan, k)
        o, d = o.copy(), d.copy()
        ids = chunk_ids(plan, k)
        K, n = len(ids), len(o) // max(1, len(ids))
        dm = np.arange(K * n).reshape(K, n).T.ravel()
        nb = n - n % block
        blocks = np.arange(K * n).reshape(K, n)[:, :nb].reshape(K, nb // block, block).transpose(1, 0, 2).ravel()
        blocks = np.concatenate([blocks, np.arange(K * n).reshape(K, n)[:, nb:].ravel()])
        d0, _ = trace_dirs(plan, (plan.frames[ids] @ rz(np.zeros(K))).astype(np.float32), plan.ds.batch_slices[0])
        for name, (oo, dd) in zip(orders, [(o, d), (o[dm], d[dm]), (o[blocks], d[blocks]), (o[dm], d0[dm])]):
            orders[name].append((np.ascontiguousarray(oo), np.ascontiguousarray(dd)))
    run = plan.scene.embree_scene.run
    secs = {name: [] for name in orders}
    for _ in range(repeats + 1):  # the first round untimed
        for name, rays in orders.items():
            t0 = time.thread_time()
            for oo, dd in rays:
                run(oo, dd, query="OCCLUDED")
            secs[name].append(time.thread_time() - t0)
    base = np.array(secs["bake (vertex-major)"][1:])
    return {name: float(np.median(np.array(v[1:]) / base)) for name, v in secs.items()}


def _bounce_times(mesh, n_bands, samples, workers, bounces, repeats):
    """Wall and CPU seconds ((repeats,) each) of the shadowed bake, interreflected with kept hits and
    interreflected traced again, run in triples: ([3 wall arrays], [3 process CPU arrays])."""
    from ..bake import bake
    from ..bake import hits

    def shadowed():
        bake(mesh, n_bands=n_bands, samples=samples, workers=workers)

    def kept():
        bake(mesh, n_bands=n_bands, samples=samples, workers=workers, mode="interreflected", bounces=bounces)

    def again():
        budget = hits.HIT_STORE_BYTES
        hits.HIT_STORE_BYTES = 0  # no hit kept: the direct pass takes occlusion queries, each bounce traces again
        try:
            kept()
        finally:
            hits.HIT_STORE_BYTES = budget

    fns = (shadowed, kept, again)
    for fn in fns:  # untimed first runs (page faults, thread pools)
        fn()
    times, cpu = [[], [], []], [[], [], []]
    for _ in range(repeats):
        for i, fn in enumerate(fns):
            t0, c0 = time.perf_counter(), time.process_time()
            fn()
            times[i].append(time.perf_counter() - t0)
            cpu[i].append(time.process_time() - c0)
    return [np.array(t) for t in times], [np.array(c) for c in cpu]


def _profile(plan, n_chunks=12):
    from ..bake.plan import chunk_ids, chunk_rotations
    from ..bake.trace import project, to_sh, trace_dirs, trace_origins

    acc = {}

    def tic(name, t0):
        acc[name] = acc.get(name, 0.0) + time.perf_counter() - t0

    ds = plan.ds
    for k in range(min(n_chunks, plan.n_chunks)):
        t0 = time.perf_counter()
        ids = chunk_ids(plan, k)
        M, R = chunk_rotations(plan, k, ids)
        M32 = M.astype(np.float32)
        tic("frames + angles", t0)
        t0 = time.perf_counter()
        d, n = trace_dirs(plan, M32, ds.batch_slices[0])
        tic("directions", t0)
        t0 = time.perf_counter()
        o = trace_origins(plan, ids, n)
        tic("origins", t0)
        t0 = time.perf_counter()
        occ = plan.scene.occluded_internal(o, d).reshape(len(ids), n)
        tic("RAYS (Embree)", t0)
        t0 = time.perf_counter()
        est = project(~occ, ds.WYx) / ds.batch_size
        tic("projection", t0)
        t0 = time.perf_counter()
        to_sh(est, R, plan.st.n_bands)
        tic("SH rotation", t0)
    return acc


def _routes(plan, workers):
    """Rays/s of bare occlusion over all chunks: 1 thread, ``workers`` threads on one scene, processes."""
    import multiprocessing as mp
    from concurrent.futures import ThreadPoolExecutor

    chunks = list(range(plan.n_chunks))
    parts = [chunks[i::workers] for i in range(workers)]
    rays1, secs1 = _bare(plan, chunks)
    t0 = time.perf_counter()
    with ThreadPoolExecutor(workers) as pool:
        res = list(pool.map(lambda c: _bare(plan, c), parts))
    t_threads = time.perf_counter() - t0
    t0 = time.perf_counter()
    global _ROUTE_PLAN
    _ROUTE_PLAN = plan
    try:
        ctx = mp.get_context("fork")
        with ctx.Pool(workers) as pool:
            out = pool.map(_process_part, parts)
    finally:
        _ROUTE_PLAN = None
    t_proc = time.perf_counter() - t0
    build = max(b for b, _ in out)
    return {"one thread": rays1 / secs1, f"{workers} threads, one scene": sum(r for r, _ in res) / t_threads,
            f"{workers} processes, own scenes (BVH build {build:.2f} s each)": rays1 / t_proc}


_ROUTE_PLAN = None


def _process_part(part):
    """In a forked worker: build a fresh scene (timed) and trace the part's chunks."""
    from ..raycast import RayScene

    plan = _ROUTE_PLAN
    t0 = time.perf_counter()
    scene = RayScene(plan.scene.vertices, plan.scene.faces)
    build = time.perf_counter() - t0
    plan.scene = scene
    _bare(plan, part)
    return build, 0


def run(args) -> int:
    from ..bake import bake
    from ..mesh import load_mesh

    cores = os.cpu_count() or 1
    workers = args.workers or cores
    try:
        sample_list = [int(s) for s in str(args.samples).split(",") if s.strip()]
    except ValueError:
        raise ValueError(f"--samples must be comma-separated integers, got {args.samples!r}") from None
    if args.mesh:
        paths = [Path(p) for p in args.mesh]
    else:
        from ..study.kit import data_dir

        folder = data_dir() / "meshes"
        if not folder.is_dir():
            print(f"bench bake: {folder} is absent; nothing to bench (pass --mesh PATH)")
            return 0
        paths = [folder / n for n in _DEFAULT_MESHES if (folder / n).is_file()]
        for n in _DEFAULT_MESHES:
            if not (folder / n).is_file():
                print(f"bench bake: skipping {n} (not in {folder})")
    print(f"bench bake: {cores} cores, {workers} bake workers, n_bands {args.bands}, "
          f"repeats {args.repeats} (medians)")
    header = (f"{'mesh':<22} {'verts':>7} {'S':>5} {'rays':>10} {'bake s':>7} {'Mrays/s':>8} {'kvtx/s':>7} "
              f"{'1-core':>7} {'ceiling':>8} {'ratio':>6} {'non-ray':>8}")
    rows = []
    worker_counts = [workers] + ([1] if args.one_worker and workers != 1 else [])
    for path in paths:
        mesh = load_mesh(path)
        subset = None
        if args.max_vertices and args.max_vertices < mesh.n_vertices:
            subset = np.unique(np.linspace(0, mesh.n_vertices - 1, args.max_vertices).astype(np.int64))
            keep = np.zeros(mesh.n_vertices, bool)
            keep[subset] = True
            mesh.orphan = mesh.orphan | ~keep  # bake only the subset (others get zero transfer)
        n_v = int((~mesh.orphan).sum())
        for S, w in [(S, w) for S in sample_list for w in worker_counts]:
            walls, rates, nonray, ceil1, ceil_t = [], [], [], [], []
            rays = 0
            for _ in range(args.repeats):
                t0 = time.perf_counter()
                r = bake(mesh, n_bands=args.bands, samples=S, workers=w)
                wall = time.perf_counter() - t0
                rays = r.meta["rays"]
                tm = r.meta["timing"]
                walls.append(wall)
                nonray.append(1.0 - tm["ray_seconds"] / (w * wall))
                plan = bake_plan(mesh, args.bands, S)
                bare_rays, secs = _bare(plan, range(plan.n_chunks))
                if bare_rays != rays:
                    raise RuntimeError(f"ceiling traced {bare_rays} rays, the bake {rays}")
                ceil1.append(bare_rays / secs)
                ceil_t.append(_bare_threads(plan, w))
                rates.append(rays / wall)
            wall, rate, c1, nr, ct = (float(np.median(x)) for x in (walls, rates, ceil1, nonray, ceil_t))
            ceiling = c1 * (cores if w == workers else 1)
            rows.append((path.name, w, n_v, S, rays, wall, rate, n_v / wall, c1, ceiling, rate / ceiling, ct,
                         rate / ct, nr))
    print(header.replace("mesh                  ", "mesh               wk") + f" {'thr-ceil':>8} {'ratio2':>6}")
    for name, w, n_v, S, rays, wall, rate, vps, c1, ceiling, ratio, ct, ratio2, nr in rows:
        print(f"{name:<19}{w:>3} {n_v:>7} {S:>5} {rays:>10} {wall:>7.2f} {rate / 1e6:>8.2f} {vps / 1e3:>7.1f} "
              f"{c1 / 1e6:>7.2f} {ceiling / 1e6:>8.2f} {ratio:>6.2f} {100 * nr:>7.1f}% {ct / 1e6:>8.2f} {ratio2:>6.2f}")
    print("wk = bake workers; ratio = bake rays/s / (bare Embree rays/s on one core x cores; x 1 for a "
          "one-worker row), target >= 0.90; non-ray = 1 - sum(time in Embree) / (wk x wall), target <= 15%; "
          "thr-ceil = bare Embree on wk threads sharing the scene, ratio2 = bake / thr-ceil")
    if args.command:
        for path in paths:
            for S in sample_list:
                for line in _command_rows(path, args.bands, S, workers, args.repeats):
                    print(line)
    if args.orders and paths:
        mesh = load_mesh(paths[0])
        res = _orders(bake_plan(mesh, args.bands, sample_list[0]), max(args.repeats, 5))
        print(f"orders on {paths[0].name}, S={sample_list[0]}, bare Embree, CPU time against the bake's order: " +
              ", ".join(f"{k} {v:.3f}" for k, v in res.items()))
    if args.bounces:
        for path in paths:
            mesh = load_mesh(path)
            for S in sample_list:
                (sh_t, kept_t, again_t), (sh_c, kept_c, again_c) = _bounce_times(mesh, args.bands, S, workers,
                                                                                  args.bounces, args.repeats)
                print(f"bounces {path.name}, S={S}, {args.bounces} bounces: shadowed {np.median(sh_t):.2f} s, "
                      f"interreflected {np.median(kept_t):.2f} s (ratio {np.median(kept_t / sh_t):.2f}, target "
                      f"<= 2.0), traced again {np.median(again_t):.2f} s (ratio {np.median(again_t / sh_t):.2f}); "
                      f"by CPU time: {np.median(kept_c / sh_c):.2f} and {np.median(again_c / sh_c):.2f}")
    if args.glossy and paths:
        from ..bench import interleaved
        from ..glossy import Material

        for path in paths:
            mesh = load_mesh(path)
            for S in sample_list:
                tg, ts = interleaved(lambda: bake(mesh, n_bands=args.bands, mode="glossy", samples=S,
                                                  workers=workers, material=Material(0.5)),
                                     lambda: bake(mesh, n_bands=args.bands, samples=S, workers=workers),
                                     max(1, args.repeats), alternate=True)
                ratio = float(np.median(tg / ts))
                print(f"glossy vs shadowed bake, {path.name}, S={S}: {np.median(tg):.2f} s vs {np.median(ts):.2f} s, "
                      f"ratio {ratio:.2f} ({'meets' if ratio <= 3 else 'misses'} the 3x target; "
                      f"{max(1, args.repeats)} interleaved pairs)")
    if args.profile and paths:
        mesh = load_mesh(paths[0])
        for S in sample_list:
            acc = _profile(bake_plan(mesh, args.bands, S))
            tot = sum(acc.values())
            print(f"profile {paths[0].name}, S={S}, one worker, first chunks: " +
                  ", ".join(f"{k} {100 * v / tot:.1f}%" for k, v in acc.items()))
    if args.routes and paths:
        mesh = load_mesh(paths[0])
        res = _routes(bake_plan(mesh, args.bands, sample_list[0]), workers)
        print(f"routes on {paths[0].name}, S={sample_list[0]}, bare Embree on the bake's rays:")
        for k, v in res.items():
            print(f"  {k}: {v / 1e6:.2f} Mrays/s")
    return 0
