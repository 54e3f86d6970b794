"""``prtbake bench rotation``: SH rotation against pyshtools and a memory ceiling.

Two speed targets of the rotation (one rotation against pyshtools, and a batch's throughput), each timed side by side with its yardstick in one run:

* one rotation at n_bands ≤ 9: ``rotate(f, R)`` and ``sh_rotation(R, n)``
  against pyshtools' ``SHRotateRealCoef`` rotating the same coefficients by
  the same rotation (checked: the results agree), ratio = pyshtools time /
  prtbake time (> 1 means prtbake is faster);
* a batch of K = 10⁵ rotations at n_bands = 4: rotations per second of
  ``sh_rotation`` (the (K, 16, 16) matrices), ``sh_rotation_blocks`` (the
  per-band blocks) and ``rotate(..., per_rotation=True)`` (one transfer
  vector per rotation, no matrix kept), against the target 10⁶/s and against
  the ceiling of simply writing the (K, 16, 16) output once (``np.zeros`` +
  fill: page faults and memory bandwidth); ``sh_rotation(out=buffer)``
  reuses one output buffer and so pays no page faults.  pyshtools has no batch: its
  per-rotation time in a Python loop is printed for scale.

Timings are medians of ``--repeats`` runs; the two are interleaved so that
each ratio compares runs that saw the same load on the shared cores.

prtbake is timed on both of its paths in the same run: the compiled kernels
(:mod:`prtbake.kernels`, the ``fast`` extra; loaded before timing) and the
numpy path (what runs without numba, and ran before the kernels existed).
"""

from __future__ import annotations

import time

import numpy as np

from .. import kernels
from .. import rotation as rt
from ..study.rotation import from_cilm, median_time, to_cilm

NAME = "rotation"
HELP = "SH rotation: one rotation vs pyshtools (n_bands <= 9), 10^5 batched rotations/s at n_bands 4"


def add_arguments(p):
    p.add_argument("--batch", type=int, default=100_000, help="rotations in the batch (default 10^5)")
    p.add_argument("--bands", type=int, default=4, help="n_bands of the batch (default 4)")
    p.add_argument("--max-single", type=int, default=9, help="largest n_bands of the single-rotation table (default 9)")
    p.add_argument("--repeats", type=int, default=7, help="timed repeats; medians are reported (default 7)")
    p.add_argument("--threads", type=int, default=None, help="threads for the batch (default: all cores)")


def _interleaved(fns: dict, repeats: int) -> dict:
    """Median seconds of each function, all run once per repeat in turn."""
    for f in fns.values():
        f()
    ts = {k: [] for k in fns}
    for _ in range(repeats):
        for k, f in fns.items():
            t0 = time.perf_counter()
            f()
            ts[k].append(time.perf_counter() - t0)
    return {k: float(np.median(v)) for k, v in ts.items()}


def run(args) -> int:
    from ..errors import PrtbakeError

    if args.batch < 1 or args.bands < 1 or args.max_single < 2 or args.repeats < 1:
        raise PrtbakeError("--batch, --bands and --repeats must be >= 1 and --max-single >= 2")
    try:
        from pyshtools.rotate import SHRotateRealCoef, djpi2
    except ImportError as exc:
        raise PrtbakeError("bench rotation needs the peer pyshtools: pip install 'prtbake[bench]'") from exc
    rng = np.random.default_rng(0)
    alpha, beta, gamma = 0.7, 1.1, -0.4
    R = rt.euler_zyz_to_matrix(alpha, beta, gamma)
    x = np.array([-gamma, -beta, -alpha])  # pyshtools rotates the frame: body R is x(−γ, −β, −α)

    with kernels.use("compiled"):
        have_kernel = kernels.load() is not None
    if not have_kernel:
        print("bench rotation: the compiled kernels are not available (numba is not installed: "
              "pip install 'prtbake[fast]'); timing the numpy path only")
    paths = ("compiled", "numpy") if have_kernel else ("numpy",)

    def on(p, fn):
        def f():
            with kernels.use(p):
                return fn()
        return f

    print(f"one rotation (R = Rz({alpha}) Ry({beta}) Rz({gamma})), median of {args.repeats}; "
          "ratio = pyshtools / prtbake (> 1: prtbake faster)")
    print(f"{'n_bands':>7s} {'path':>8s} {'rotate us':>10s} {'matrix us':>10s} {'pyshtools us':>13s} "
          f"{'ratio rotate':>12s} {'ratio matrix':>12s} {'agree':>8s}")
    for n in range(2, args.max_single + 1):
        f = rng.normal(size=n * n)
        dj = djpi2(n - 1)
        cilm = to_cilm(f, n)
        for p in paths:
            agree = float(np.abs(from_cilm(SHRotateRealCoef(cilm, x, dj), n) - on(p, lambda: rt.rotate(f, R))()).max())
            if agree > 1e-12:
                raise PrtbakeError(f"pyshtools and prtbake ({p}) disagree by {agree:.3g} at n_bands={n}: "
                                   "not the same rotation")
            with kernels.use(p):  # the path is set outside the timed calls
                t = _interleaved({"rot": lambda: rt.rotate(f, R), "mat": lambda: rt.sh_rotation(R, n),
                                  "ps": lambda: SHRotateRealCoef(cilm, x, dj)}, max(args.repeats, 5) * 200)
            t_rot, t_mat, t_ps = t["rot"], t["mat"], t["ps"]
            print(f"{n:7d} {p:>8s} {t_rot * 1e6:10.1f} {t_mat * 1e6:10.1f} {t_ps * 1e6:13.1f} "
                  f"{t_ps / t_rot:12.2f} {t_ps / t_mat:12.2f} {agree:8.1e}")

    K, n = args.batch, args.bands
    c = n * n
    q = rng.normal(size=(K, 4))
    RK = rt.quat_to_matrix(q / np.linalg.norm(q, axis=1, keepdims=True))
    T = rng.normal(size=(K, c))

    def ceiling():
        out = np.zeros((K, c, c))
        out[:] = 1.0
        return out

    buf = np.zeros((K, c, c))
    cases = {"ceiling: write (K, c, c) once": ceiling}
    for p in paths:
        cases.update({
            f"{p}: sh_rotation (K, c, c)": on(p, lambda: rt.sh_rotation(RK, n, n_threads=args.threads)),
            f"{p}: sh_rotation(out=buffer)": on(p, lambda: rt.sh_rotation(RK, n, n_threads=args.threads, out=buf)),
            f"{p}: sh_rotation_blocks": on(p, lambda: rt.sh_rotation_blocks(RK, n, n_threads=args.threads)),
            f"{p}: rotate(per_rotation=True)": on(p, lambda: rt.rotate(T, RK, per_rotation=True,
                                                                         n_threads=args.threads)),
        })
    t = _interleaved(cases, args.repeats)
    sub = min(K, 2000)
    cl = [to_cilm(T[k], n) for k in range(sub)]
    dj = djpi2(n - 1)
    t_ps = _interleaved({"ps": lambda: [SHRotateRealCoef(cl[k], x, dj) for k in range(sub)]}, 3)["ps"] / sub
    print(f"\nbatch: K = {K} rotations at n_bands = {n}, median of {args.repeats} "
          f"(threads: {args.threads or 'all'}); target 1e6 rotations/s")
    print(f"{'case':42s} {'ms':>8s} {'rotations/s':>12s} {'vs target':>10s} {'vs ceiling':>11s}")
    for k, v in t.items():
        ceil = t["ceiling: write (K, c, c) once"]
        print(f"{k:42s} {v * 1e3:8.1f} {K / v:12.3g} {K / v / 1e6:10.2f} {ceil / v:11.2f}")
    print(f"{'pyshtools loop (coefficients)':42s} {t_ps * K * 1e3:8.1f} {1 / t_ps:12.3g} {1 / t_ps / 1e6:10.2f} "
          f"{'':>11s}")
    return 0
