"""``prtbake bench sh``: eval_sh against sphericart, side by side in one run.

sphericart (``sphericart.SphericalHarmonics(l_max).compute(xyz)``) computes
the same real harmonics (no Condon–Shortley phase, index l(l+1)+m) with a
C++ kernel and OpenMP threads; it is a benchmark-only dependency (the
``bench`` extra).  Both are timed on the same 10⁶ random unit directions,
float64 and float32, with the calls interleaved so that each ratio compares
two runs that saw the same load from other processes.  Before timing, the two
results are compared (max abs difference) so the comparison is of the same
function.  The SH kernel's target: eval_sh at most sphericart's time per point for
n_bands ≤ 9 on the same thread count.

eval_sh is timed twice against the peer: with its compiled kernel
(:mod:`prtbake.kernels`, the ``fast`` extra; loaded before timing) and with
its numpy path (what eval_sh runs without numba, and ran before the kernel
existed), each in its own interleaved pairs with sphericart, so both ratios
come from one run.
"""

from __future__ import annotations

import os
import time

import numpy as np

from . import interleaved
from ..validate import check_flag

NAME = "sh"
HELP = "eval_sh against sphericart at n_bands 3, 5, 9, 17 for 10^6 directions, float64 and float32"

#: The SH kernel's speed target applies up to this many bands.
TARGET_MAX_BANDS = 9


def add_arguments(p):
    p.add_argument("--points", type=int, default=1_000_000, help="directions (default 10^6)")
    p.add_argument("--bands", default="3,5,9,17", help="comma-separated n_bands (default 3,5,9,17)")
    p.add_argument("--repeats", type=int, default=7,
                   help="timed pairs per case; medians are reported (default 7, at least 5)")
    p.add_argument("--dtype", choices=("both", "float64", "float32"), default="both")


def _version(dist: str) -> str:
    from importlib import metadata

    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return "?"


def _omp_threads() -> int:
    env = os.environ.get("OMP_NUM_THREADS", "")
    return int(env) if env.strip().isdigit() else (os.cpu_count() or 1)


def _paired(peer, ours, repeats):
    """Median times of both and the median of per-pair ratios; the order alternates."""
    tp, to = interleaved(peer, ours, repeats, alternate=True)
    return float(np.median(tp)), float(np.median(to)), float(np.median(to / tp))


def run(args) -> int:
    from .. import kernels
    from ..errors import PrtbakeError
    from ..sh import eval_sh

    try:
        bands = [int(b) for b in args.bands.split(",") if b.strip()]
    except ValueError:
        raise PrtbakeError(f"--bands must be comma-separated integers, got {args.bands!r}") from None
    if not bands or min(bands) < 1:
        raise PrtbakeError(f"--bands must be integers >= 1, got {args.bands!r}")
    check_flag(args.points, "--points")
    check_flag(args.repeats, "--repeats", 5)
    try:
        import sphericart
    except ImportError:
        sphericart = None
        print("bench sh: sphericart is not installed (pip install 'prtbake[bench]'); "
              "timing eval_sh alone, no ratios")
    with kernels.use("compiled"):
        have_kernel = kernels.load() is not None
    if not have_kernel:
        print("bench sh: the compiled kernel is not available (numba is not installed: "
              "pip install 'prtbake[fast]'); timing the numpy path only")
    paths = ("compiled", "numpy") if have_kernel else ("numpy",)
    rng = np.random.default_rng(0)
    d = rng.normal(size=(args.points, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    dtypes = ("float64", "float32") if args.dtype == "both" else (args.dtype,)
    threads = os.cpu_count() or 1
    print(f"bench sh: {args.points} random unit directions; eval_sh on {threads} threads"
          + (f", sphericart {_version('sphericart')} on {_omp_threads()} OpenMP threads"
             if sphericart else "")
          + f"; median of {args.repeats} interleaved pairs")
    head = "".join(f" {p + ' ns/pt':>14s}" for p in paths)
    if sphericart:
        head += f" {'peer ns/pt':>10s}" + "".join(f" {'ratio ' + p:>14s}" for p in paths) + f" {'max |diff|':>10s}"
    print(f"{'dtype':8s} {'n_bands':>7s} {'coeffs':>6s}" + head)
    worst: dict = {}
    for dt in dtypes:
        x = d.astype(dt)
        for n in bands:
            def ours(p):
                def f():
                    with kernels.use(p):
                        return eval_sh(x, n)
                return f

            if sphericart is None:
                row = ""
                for p in paths:
                    ours(p)()
                    ts = []
                    for _ in range(args.repeats):
                        t = time.perf_counter()
                        ours(p)()
                        ts.append(time.perf_counter() - t)
                    row += f" {np.median(ts) / args.points * 1e9:14.1f}"
                print(f"{dt:8s} {n:7d} {n * n:6d}" + row)
                continue
            calc = sphericart.SphericalHarmonics(n - 1)
            peer = lambda: calc.compute(x)  # noqa: E731
            a = np.asarray(peer())
            diff = 0.0
            for p in paths:
                b = ours(p)()
                if a.shape != b.shape or a.dtype != b.dtype:
                    raise PrtbakeError(f"sphericart returned {a.shape} {a.dtype}, eval_sh {b.shape} {b.dtype}")
                diff = max(diff, float(np.abs(a.astype(np.float64) - b).max()))
                del b
            del a
            t_ours, t_peer, ratios = {}, [], {}
            for p in paths:
                tp, to, r = _paired(peer, ours(p), args.repeats)
                t_ours[p], ratios[p] = to, r
                t_peer.append(tp)
                if n <= TARGET_MAX_BANDS:
                    worst[p] = max(worst.get(p, r), r)
            print(f"{dt:8s} {n:7d} {n * n:6d}" + "".join(f" {t_ours[p] / args.points * 1e9:14.1f}" for p in paths)
                  + f" {np.median(t_peer) / args.points * 1e9:10.1f}" + "".join(f" {ratios[p]:14.2f}" for p in paths)
                  + f" {diff:10.1e}")
    if worst:
        print("ratio = eval_sh time / sphericart time (median of per-pair ratios); target <= 1 for "
              f"n_bands <= {TARGET_MAX_BANDS}: "
              + "; ".join(f"{p} worst {w:.2f} ({'meets' if w <= 1 else 'misses'})" for p, w in worst.items()))
    return 0
