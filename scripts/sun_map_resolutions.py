#!/usr/bin/env python3
"""The split's per-vertex error against the truth for several visibility-map resolutions and trace steps.

    python scripts/sun_map_resolutions.py [--scene sphere] [--maps 40:1,48:2,56:2,64:4,64:1] [--samples 4096]

For a bundled scene (baked *shadowed* whatever its own mode, so that the
per-vertex truth, direct light on the probe's pixels, is the whole
answer), under its probe without a window and at each of its rotations:
SH alone, SH + the probe's compact lights through maps of each
``N:step`` (N cells a side, traced coarse to fine from a lattice of every
step-th cell; step 1 traces every cell), and through ray-traced
visibility.  The split is decided once, with the first maps.  Errors are
relative RMS against the truth at ``--samples`` per vertex from two seeds,
the truth's noise taken out in quadrature (as ``prtbake study sun``).

docs/sunlight.md quotes its runs for the demo scene (``sphere``) and the
room; the printed rays are the map pass's per vertex.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv=None) -> int:
    from prtbake.bake import bake, ray_origin_dirs, vismap
    from prtbake.bake.settings import DEFAULT_SAMPLES
    from prtbake.groundtruth import ground_truth_radiance
    from prtbake.raycast import RayScene
    from prtbake.relight import relight, rotation_matrix
    from prtbake.scenes import bake_scene, load_lighting, load_scene, scenes_dir
    from prtbake.study.sun import _truth_error
    from prtbake.sunlight import RayVisibility, relighter_for_transfer, split_for_transfer

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scene", default="sphere")
    p.add_argument("--maps", default="40:1,48:2,56:2,64:4,64:1", help="comma-separated N:step")
    p.add_argument("--samples", type=int, default=4096)
    args = p.parse_args(argv)
    maps = [tuple(int(x) for x in m.split(":")) for m in args.maps.split(",")]
    scene = load_scene(scenes_dir() / f"{args.scene}.toml")
    mesh, tf = bake_scene(scene)
    n_bands, samples, seed = tf.n_bands, scene.bake.get("samples", DEFAULT_SAMPLES), scene.bake.get("seed", 0)
    raw = load_lighting(scene, n_bands, window="none")
    rs, od = RayScene(mesh.vertices, mesh.faces), ray_origin_dirs(mesh)
    steps = vismap.coarse_step
    tfs = {}
    try:
        for res, step in maps:
            vismap.coarse_step = lambda r, s=step: s  # noqa: E731 - this run's step, whatever the policy
            tfs[(res, step)] = bake(mesh, n_bands=n_bands, mode="shadowed", samples=samples, seed=seed,
                                    visibility=res)
    finally:
        vismap.coarse_step = steps
    first = tfs[maps[0]]
    split = split_for_transfer(first, raw)
    print(f"{args.scene}: {mesh.n_vertices} vertices, {n_bands} bands; {split.message}", flush=True)
    rel = {f"{r}:{s} ({t.meta['visibility']['rays'] / mesh.n_vertices:.0f} rays)": relighter_for_transfer(t, split)
           for (r, s), t in tfs.items()}
    rel["ray traced"] = relighter_for_transfer(first, split, RayVisibility(rs, mesh.vertices, od, up=scene.up))
    for yaw, pitch, roll in scene.rotations:
        R = rotation_matrix(yaw, pitch, roll)
        a, b = (ground_truth_radiance(rs, mesh.vertices, mesh.normals, mesh.albedo, raw.image, up=scene.up,
                                      rotation=R, samples=args.samples, rng=s, origin_dirs=od) for s in (11, 12))
        sh = _truth_error(np.asarray(relight(first.transfer, raw.coeffs, R), np.float64), a, b)
        print(f"rotate {yaw:g},{pitch:g},{roll:g}: SH {sh:.4f}")
        for name, r in rel.items():
            e = _truth_error(np.asarray(r(R), np.float64), a, b)
            print(f"  {name}: {e:.4f} ({e / sh:.3f} of SH)", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
