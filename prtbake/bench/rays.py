"""``prtbake bench rays``: ray throughput of prtbake's RayScene next to Open3D's RaycastingScene.

The rays are exactly the baker's (``prtbake bench bake``'s plan: the
default sampler's directions per vertex, vertices in Morton order, chunk by
chunk), on the Stanford bunny of ``../shared/data/meshes`` or ``--mesh``
(the procedural rock when neither is there).  Timed in one run, medians of
``--repeats``:

* ``RayScene.occluded_internal`` — the baker's path (float32 origins already
  in the scene's recentred frame), one thread, and ``--threads`` threads
  sharing the scene (embreex releases the GIL);
* ``RayScene.occluded`` — the world-unit API (validation and the conversion
  to float32 included), one thread;
* Open3D's ``RaycastingScene.test_occlusions`` (Embree 4 too, its own
  threads) on the same rays in world units, with ``nthreads=1`` and
  ``nthreads=--threads``;

and the scene build (BVH) of each.  It prints Mrays/s and the ratios
prtbake / Open3D, and how often the two agree on a ray.  Open3D is
optional (the ``bench`` extra; its wheel needs Debian's ``libusb-1.0-0``):
without it only prtbake is timed.
"""

from __future__ import annotations

import os
import statistics
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from ..validate import check_flag

NAME = "rays"
HELP = "ray throughput: prtbake RayScene.occluded on the bake's rays vs Open3D RaycastingScene (same run, ratios)"


def add_arguments(p):
    p.add_argument("--mesh", default=None, metavar="PATH",
                   help="mesh (default: stanford-bunny.obj from ../shared/data/meshes, else the procedural rock)")
    p.add_argument("--samples", type=int, default=256, help="rays per vertex (default 256, the bake's default)")
    p.add_argument("--max-vertices", type=int, default=4096, metavar="N",
                   help="trace the rays of the first N vertices in the bake's order (default 4096)")
    p.add_argument("--threads", type=int, default=None, help="threads for the multi-threaded runs (default: cores)")
    p.add_argument("--repeats", type=int, default=5, help="timed repeats; medians are reported (default 5)")


def _mesh(path):
    from ..mesh import Mesh, load_mesh
    from ..study.kit import data_dir

    if path is not None:
        return load_mesh(path), str(path)
    bunny = data_dir() / "meshes" / "stanford-bunny.obj"
    if bunny.is_file():
        return load_mesh(bunny), bunny.name
    from ..procedural import rock

    m = rock()
    return Mesh.from_arrays(m["vertices"], m["faces"], normals=m["normals"]), "procedural rock"


def bake_rays(mesh, samples: int, max_vertices: int):
    """(scene, origins32, dirs32): the baker's rays of its first chunks, internal frame."""
    from .bake import bake_plan, chunk_rays

    plan = bake_plan(mesh, 4, samples)
    n_chunks = min(plan.n_chunks, max(1, -(-max_vertices // 512)))
    parts = [chunk_rays(plan, k) for k in range(n_chunks)]
    o = np.ascontiguousarray(np.concatenate([p[0] for p in parts]), dtype=np.float32)
    d = np.ascontiguousarray(np.concatenate([p[1] for p in parts]), dtype=np.float32)
    return plan.scene, o, d


def _median(f, repeats):
    f()  # warm up
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        f()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def _threaded(fn, o, d, threads):
    blocks = np.array_split(np.arange(len(o)), threads)
    spans = [(b[0], b[-1] + 1) for b in blocks if len(b)]
    with ThreadPoolExecutor(threads) as pool:
        return np.concatenate(list(pool.map(lambda s: fn(o[s[0]:s[1]], d[s[0]:s[1]]), spans)))


def run(args) -> int:
    check_flag(args.samples, "--samples")
    check_flag(args.max_vertices, "--max-vertices")
    check_flag(args.repeats, "--repeats")
    threads = check_flag(args.threads or os.cpu_count() or 1, "--threads")
    if args.mesh is not None and not Path(args.mesh).is_file():
        raise FileNotFoundError(f"--mesh: no such file: {args.mesh}")
    from ..raycast import RayScene

    mesh, name = _mesh(args.mesh)
    scene, o32, d32 = bake_rays(mesh, args.samples, args.max_vertices)
    n = len(o32)
    ow = o32.astype(np.float64) / scene.scale + scene.center  # world origins
    dw = d32.astype(np.float64)
    t_build = _median(lambda: RayScene(mesh.vertices, mesh.faces), 1)
    res = {}
    occ = scene.occluded_internal(o32, d32)
    res["prtbake internal, 1 thread"] = _median(lambda: scene.occluded_internal(o32, d32), args.repeats)
    res["prtbake world API, 1 thread"] = _median(lambda: scene.occluded(ow, dw), args.repeats)
    res[f"prtbake internal, {threads} threads"] = _median(
        lambda: _threaded(scene.occluded_internal, o32, d32, threads), args.repeats)
    agree = None
    o3d_build = None
    try:
        import open3d as o3d
    except ImportError:
        o3d = None
        print("Open3D is not installed (pip install open3d, the 'bench' extra; on Debian it needs libusb-1.0-0): "
              "timing prtbake only")
    if o3d is not None:
        def build():
            s = o3d.t.geometry.RaycastingScene()
            s.add_triangles(o3d.core.Tensor(mesh.vertices.astype(np.float32)),
                            o3d.core.Tensor(mesh.faces.astype(np.uint32)))
            s.test_occlusions(o3d.core.Tensor(np.zeros((1, 6), np.float32)))  # builds the BVH
            return s

        o3d_build = _median(build, 1)
        s3 = build()
        rays = o3d.core.Tensor(np.ascontiguousarray(np.concatenate([ow, dw], axis=1), dtype=np.float32))
        occ3 = s3.test_occlusions(rays, nthreads=1).numpy().astype(bool)
        agree = float(np.mean(occ3 == occ))
        res["Open3D, 1 thread"] = _median(lambda: s3.test_occlusions(rays, nthreads=1), args.repeats)
        res[f"Open3D, {threads} threads"] = _median(lambda: s3.test_occlusions(rays, nthreads=threads),
                                                    args.repeats)
    print(f"bench rays: {name}, {mesh.n_vertices} vertices, {len(mesh.faces)} faces; {n} rays "
          f"({args.samples} per vertex, the bake's pattern), medians of {args.repeats}")
    print(f"{'route':34s} {'seconds':>9s} {'Mrays/s':>9s}")
    for k, t in res.items():
        print(f"{k:34s} {t:9.4f} {n / t / 1e6:9.2f}")
    print(f"scene build: prtbake {t_build * 1e3:.1f} ms" + (f", Open3D {o3d_build * 1e3:.1f} ms" if o3d_build else ""))
    if o3d is not None:
        r1 = res["Open3D, 1 thread"] / res["prtbake internal, 1 thread"]
        rn = res[f"Open3D, {threads} threads"] / res[f"prtbake internal, {threads} threads"]
        rw = res["Open3D, 1 thread"] / res["prtbake world API, 1 thread"]
        print(f"ratio prtbake / Open3D (rays per second): 1 thread {r1:.2f}, {threads} threads {rn:.2f}; "
              f"world-unit API at 1 thread {rw:.2f}")
        print(f"agreement on occlusion: {agree:.6f} of rays ({int(round((1 - agree) * n))} differ)")
    print(f"fraction of rays occluded: {occ.mean():.4f}")
    return 0
