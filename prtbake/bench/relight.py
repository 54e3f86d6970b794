"""``prtbake bench relight``: relighting 10⁶ vertices against a plain copy of the same bytes.

The ceiling is memory bandwidth: relighting must at least read every
transfer coefficient once, so ``numpy.copyto`` of the transfer array (read
+ write of the same bytes) in the same run is the yardstick.  Target: the
relight takes at most 2× the copy.  Both grey (v, c) and coloured
(v, 3, c) float32 transfers are timed, with one rotation and with a batch.
"""

from __future__ import annotations

import numpy as np

from . import interleaved

NAME = "relight"
HELP = "relight 10^6 vertices (n_bands 4, RGB) against a numpy copy of the same bytes"


def add_arguments(p):
    p.add_argument("--vertices", type=int, default=1_000_000, help="vertices (default 10^6)")
    p.add_argument("--bands", type=int, default=4, help="n_bands (default 4)")
    p.add_argument("--repeats", type=int, default=15, help="timed repeats; the median is reported (default 15)")
    p.add_argument("--batch", type=int, default=8, help="rotations in the batched case (default 8)")
    from ..bake.settings import AUTO_VISIBILITY_RES

    p.add_argument("--split-res", type=int, default=AUTO_VISIBILITY_RES,
                   help=f"visibility-map resolution of the split case (SH + one sun; default {AUTO_VISIBILITY_RES}, "
                        "the bake's auto)")


def _paired(copy, fn, repeats):
    """Median copy time, median fn time and the sorted per-pair ratios fn/copy, interleaved."""
    tc, tf = interleaved(copy, fn, repeats)
    return float(np.median(tc)), float(np.median(tf)), np.sort(tf / tc)


def run(args) -> int:
    from ..errors import PrtbakeError
    from ..relight import relight, rotation_matrix

    if args.vertices < 1 or args.bands < 1 or args.repeats < 1 or args.batch < 1:
        raise PrtbakeError("--vertices, --bands, --repeats and --batch must be >= 1")
    rng = np.random.default_rng(0)
    c = args.bands**2
    L = rng.normal(size=(c, 3))
    R = rotation_matrix(30.0, 20.0, 10.0)
    Rs = np.stack([rotation_matrix(360.0 * k / args.batch, 15.0, 0.0) for k in range(args.batch)])
    print(f"relight: {args.vertices} vertices, n_bands {args.bands} ({c} coefficients), RGB light; "
          f"median of {args.repeats}")
    print(f"{'case':38s} {'bytes':>8s} {'copy ms':>8s} {'relight ms':>10s} {'ratio':>6s} {'p90':>6s}")
    worst = 0.0
    for label, shape in (("grey (v, c)", (args.vertices, c)), ("coloured (v, 3, c)", (args.vertices, 3, c))):
        T = rng.random(shape, dtype=np.float32)
        dst = np.zeros_like(T)

        def copy():
            np.copyto(dst, T)

        for sub, fn, k in (("", lambda: relight(T, L), 1),
                           (" + rotation", lambda: relight(T, L, R), 1),
                           (f" + batch of {args.batch} rotations", lambda: relight(T, L, Rs), args.batch)):
            t_copy, t, ratios = _paired(copy, fn, args.repeats)
            ratios = ratios / k  # a batch does the work of k relights: compare per rotation
            med, p90 = float(np.median(ratios)), float(np.quantile(ratios, 0.9))
            if k == 1:
                worst = max(worst, med)
            print(f"{label + sub:38s} {T.nbytes / 1e6:6.1f}MB {t_copy * 1e3:8.2f} {t * 1e3:10.2f} {med:6.2f} "
                  f"{p90:6.2f}" + ("  per rotation" if k > 1 else ""))
    print(f"ratio = relight time / copy time of the transfer's bytes, median of {args.repeats} interleaved pairs")
    print(f"worst single-relight ratio: {worst:.2f} ({'meets' if worst <= 2 else 'misses'} the <= 2 target)")
    _split_case(args, rng, L, R)
    return 0


def _split_case(args, rng, L, R):
    """SH + one compact light through visibility maps (prtbake.sunlight) against the SH-only relight.

    Same transfer, light and rotation, interleaved; the maps are random bits
    (the lookup's cost does not depend on them), the sun 0.27° at 35°.
    """
    from ..lighting.compact import CompactLight, LightSplit
    from ..relight import relight
    from ..sunlight import SplitRelighter
    from ..visibility import VisibilityMaps, map_bytes

    V, c = args.vertices, args.bands ** 2
    nrm = rng.normal(size=(V, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    albedo = np.full((V, 3), 0.8)
    maps = VisibilityMaps(rng.integers(0, 256, size=(V, map_bytes(args.split_res)), dtype=np.uint8), args.split_res)
    e = np.radians(35.0)
    sun = CompactLight(np.array([np.cos(e), 0.0, np.sin(e)]), float(np.radians(0.2665)), np.array([9.4, 8.8, 7.9]))
    print(f"split: SH + one sun through {args.split_res}x{args.split_res} visibility maps "
          f"({map_bytes(args.split_res)} bytes per vertex) against the SH-only relight, one rotation")
    print(f"{'case':38s} {'SH ms':>8s} {'split ms':>10s} {'ratio':>6s} {'p90':>6s}")
    for label, shape in (("grey (v, c)", (V, c)), ("coloured (v, 3, c)", (V, 3, c))):
        T = rng.random(shape, dtype=np.float32)
        sr = SplitRelighter(T, nrm, albedo, LightSplit((sun,), L, {}, ""), maps, up="z")
        t_sh, t_split, ratios = _paired(lambda: relight(T, L, R), lambda: sr(R), args.repeats)
        med, p90 = float(np.median(ratios)), float(np.quantile(ratios, 0.9))
        print(f"{label:38s} {t_sh * 1e3:8.2f} {t_split * 1e3:10.2f} {med:6.2f} {p90:6.2f}")
    print("ratio = split relight / SH-only relight, median of interleaved pairs (target <= 3)")
