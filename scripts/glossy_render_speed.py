"""The prefiltered glossy render's cost and the gap of its vertex-summed below-plane cut.

Renders a glossy transfer under a probe at one size three ways, in
interleaved rounds (:func:`prtbake.bench.interleaved` style: each round runs
all three under the same load): the ratio route with the cut summed at the
hit triangles' vertices and interpolated (the default where they are fewer
than the pixels), the ratio route with the cut summed at every pixel, and
the SH-only route.  Prints the median times, their ratios, the peak memory
growth of one render of each, and the gap between the two ratio images
(relative RMS over the hit pixels, and the largest pixel's gap as a share
of the image's largest value).  The numbers in docs/glossy.md come from:

    python scripts/glossy_render_speed.py bunny04.npz PROBE.exr [WxH] [ROUNDS]
"""

from __future__ import annotations

import sys
import time
import tracemalloc
import warnings

import numpy as np


def main(argv=None) -> int:
    from prtbake.glossy import material_of
    from prtbake.glossyenv import PrefilteredProbe, glossy_environment
    from prtbake.glossyrender import relight_glossy, render_glossy
    from prtbake.lighting.resolve import resolve_probe
    from prtbake.raycast import RayScene
    from prtbake.render import frame_mesh
    from prtbake.transfer import load_transfer

    argv = sys.argv[1:] if argv is None else argv
    tf = load_transfer(argv[0])
    size = argv[2] if len(argv) > 2 else "640x480"
    rounds = int(argv[3]) if len(argv) > 3 else 5
    w, h = (int(x) for x in size.split("x"))
    lit = resolve_probe(argv[1], n_bands=tf.n_bands, up=tf.up)
    rs = RayScene(tf.vertices, tf.faces)
    cam = frame_mesh(tf.vertices, up=tf.up, width=w, height=h)
    rough = material_of(tf.meta).roughness
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        relit = relight_glossy(tf, lit.coeffs)
    t = time.perf_counter()
    pf = PrefilteredProbe(lit.image, rough)
    print(f"table: {time.perf_counter() - t:.2f} s, {pf.table.shape[0]} rows")
    env = glossy_environment(lit.image, rough, lit.coeffs, prefiltered=pf)
    runs = {"ratio, cut at vertices": lambda: render_glossy(rs, tf, relit, cam, env=env, vertex_cut=True),
            "ratio, cut at pixels": lambda: render_glossy(rs, tf, relit, cam, env=env, vertex_cut=False),
            "sh": lambda: render_glossy(rs, tf, relit, cam)}
    import prtbake.glossyenv as ge

    imgs, times, peaks, sums = {}, {k: [] for k in runs}, {}, {}
    cut = ge.horizon_cut
    for k, fn in runs.items():
        count = []
        ge.horizon_cut = lambda *a, **kw: (count.append(len(a[1])), cut(*a, **kw))[1]  # noqa: E731
        tracemalloc.start()
        imgs[k] = fn()
        peaks[k] = tracemalloc.get_traced_memory()[1] / 2 ** 20
        tracemalloc.stop()
        ge.horizon_cut = cut
        sums[k] = sum(count)
    for _ in range(rounds):
        for k, fn in runs.items():
            t = time.perf_counter()
            fn()
            times[k].append(time.perf_counter() - t)
    base = np.median(times["sh"])
    for k in runs:
        print(f"{k}: median {np.median(times[k]):.3f} s ({np.median(times[k]) / base:.2f}x sh), "
              f"numpy peak {peaks[k]:.0f} MiB, cut summed at {sums[k]} points")
    a, b = imgs["ratio, cut at vertices"], imgs["ratio, cut at pixels"]
    hit = np.any(b != 0, axis=2)
    gap = np.sqrt(np.mean((a - b)[hit] ** 2)) / np.sqrt(np.mean(b[hit] ** 2))
    print(f"vertex cut against pixel cut: relative RMS {gap:.2e}, largest {np.abs(a - b).max() / b.max():.2e} "
          f"of the brightest pixel; {int(hit.sum())} hit pixels")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
