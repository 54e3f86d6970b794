"""``prtbake bench dask``: the Dask route's overhead against the threaded bake, and what it sends.

On one mesh (default the Stanford bunny of ../shared/data) at 256 samples it
bakes, in each repeat and back to back (so all see the same load on the
shared cores),

1. the threaded bake (``workers`` threads sharing one scene: the default route);
2. the same bake on a Dask ``LocalCluster`` of 1 and of 2 single-threaded
   worker processes (``--dask-workers``), started once before the repeats
   (their start-up is reported apart; each bake scatters the mesh and builds
   a scene on every worker, which the bake's time includes);

checks that every Dask result is bit-identical to the threaded one, and
prints median seconds, Mrays/s and the ratio Dask time / threaded time.

It also measures what travels (pickle protocol 5 sizes, which is what
distributed sends for these objects): the plan inputs scattered to every
worker once, a chunk's task arguments and its result rows, and the array
scattered per bounce.
"""

from __future__ import annotations

import os
import pickle
import time
from pathlib import Path

import numpy as np

from ..validate import check_flag

NAME = "dask"
HELP = "dask: the bake on a Dask LocalCluster (1, 2 worker processes) against the threaded bake, same run"


def add_arguments(p):
    p.add_argument("--mesh", default=None, metavar="PATH",
                   help="mesh to bench (default: ../shared/data/meshes/stanford-bunny.obj)")
    p.add_argument("--samples", type=int, default=256, help="samples per vertex (default 256)")
    p.add_argument("--bands", type=int, default=4, help="n_bands (default 4)")
    p.add_argument("--mode", default="shadowed", choices=("shadowed", "interreflected"),
                   help="bake mode (default shadowed)")
    p.add_argument("--workers", type=int, default=None, help="threads of the threaded bake (default: all cores)")
    p.add_argument("--dask-workers", default=None, metavar="N,N",
                   help="comma-separated LocalCluster sizes (default 1 and the core count)")
    p.add_argument("--repeats", type=int, default=3, help="repeats; medians are reported (default 3)")


def _sizes(mesh, samples, n_bands, mode):
    """Bytes sent: plan inputs (once per worker), a chunk's task and result, a bounce's shared array, and
    the pilot state a ``--samples auto`` chunk carries to its second pass."""
    from ..bake.geometry import unique_vertices
    from ..bake.settings import DEFAULT_SAMPLER, DEFAULT_TOL, make_settings
    from ..bake.task import PlanInputs, chunk_work

    st = make_settings(n_bands, mode, None, samples, DEFAULT_SAMPLER, 0, DEFAULT_TOL, 1, mesh.up)
    rep, inverse = unique_vertices(mesh)
    inputs = PlanInputs(mesh, st, rep, inverse, False)
    r = chunk_work(inputs, "direct", 0)
    st_auto = make_settings(n_bands, mode, None, "auto", DEFAULT_SAMPLER, 0, DEFAULT_TOL, 1, mesh.up)
    pilot = chunk_work(PlanInputs(mesh, st_auto, rep, inverse, False), "pilot", 0)
    C = 1 if mesh.grey else 3
    size = lambda x: len(pickle.dumps(x, protocol=5))  # noqa: E731
    return {"plan inputs (once per worker)": size(inputs.for_workers()),
            "task arguments (pass, chunk index)": size(("direct", 0)),
            f"result rows of one chunk ({len(r.ids)} vertices)": size(r),
            "per bounce pass (once per worker)": 4 * mesh.n_vertices * C * st.n_bands ** 2 + 8 * len(rep),
            "--samples auto: a chunk's pilot result, and its pass-2 task": size(pilot),
            }


def run(args) -> int:
    from dask import distributed as dd

    from ..bake import bake
    from ..mesh import load_mesh
    from ..study.kit import data_dir

    cores = os.cpu_count() or 1
    workers = args.workers or cores
    path = Path(args.mesh) if args.mesh else data_dir() / "meshes" / "stanford-bunny.obj"
    if not path.is_file():
        print(f"bench dask: {path} is absent; nothing to bench (pass --mesh PATH)")
        return 0
    try:
        sizes = [int(s) for s in (args.dask_workers or f"1,{cores}").split(",") if s.strip()]
    except ValueError:
        raise ValueError(f"--dask-workers must be comma-separated integers, got {args.dask_workers!r}") from None
    if not sizes or min(sizes) < 1:
        raise ValueError(f"--dask-workers must be integers >= 1, got {args.dask_workers!r}")
    check_flag(args.repeats, "--repeats")
    mesh = load_mesh(path)
    kw = dict(n_bands=args.bands, samples=args.samples, mode=args.mode, seed=0)
    print(f"bench dask: {path.name}, {mesh.n_vertices} vertices, {args.mode}, {args.samples} samples, "
          f"n_bands {args.bands}, {cores} cores, repeats {args.repeats} (medians)")
    clusters = {}
    try:
        for n in sizes:
            t0 = time.perf_counter()
            cluster = dd.LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                                      dashboard_address=":0")
            client = dd.Client(cluster, set_as_default=False)
            clusters[n] = (cluster, client, time.perf_counter() - t0)
        times = {"threads": []} | {n: [] for n in sizes}
        rays = None
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            ref = bake(mesh, workers=workers, **kw)
            times["threads"].append(time.perf_counter() - t0)
            rays = ref.meta["rays"]
            for n in sizes:
                t0 = time.perf_counter()
                got = bake(mesh, scheduler=clusters[n][1], **kw)
                times[n].append(time.perf_counter() - t0)
                if got.transfer.tobytes() != ref.transfer.tobytes():
                    raise RuntimeError(f"the Dask bake on {n} workers differs from the threaded bake")
    finally:
        for cluster, client, _ in clusters.values():
            client.close()
            cluster.close()
    base = float(np.median(times["threads"]))
    print(f"{'route':<34} {'bake s':>7} {'Mrays/s':>8} {'ratio':>6}")
    print(f"{f'threads ({workers})':<34} {base:>7.2f} {rays / base / 1e6:>8.2f} {1.0:>6.2f}")
    for n in sizes:
        t = float(np.median(times[n]))
        label = f"dask LocalCluster ({n} proc x 1 thr)"
        print(f"{label:<34} {t:>7.2f} {rays / t / 1e6:>8.2f} {t / base:>6.2f}")
    print("ratio = Dask bake time / threaded bake time (median); every Dask result is bit-identical; "
          "cluster start-up (not in the times): " +
          ", ".join(f"{n} proc {clusters[n][2]:.1f} s" for n in sizes))
    print("bytes sent (pickle protocol 5):")
    for k, v in _sizes(mesh, args.samples, args.bands, args.mode).items():
        print(f"  {k}: {v / 1e6:.3f} MB" if v >= 1e5 else f"  {k}: {v} B")
    return 0
