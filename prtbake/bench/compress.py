"""``prtbake bench compress``: relighting 10⁶ vertices from the clustered-PCA form against the uncompressed relight.

Both relights run in the same process, interleaved pair by pair, so each
ratio compares two runs that saw the same load from the machine's other
processes.  The compressed form is random (the time does not depend on the
values, only on v, K, P and how the cluster ids are laid out over the
vertices): ids drawn at random are the worst case for the gather back into
vertex order; ids in runs of consecutive vertices are sorted, the layout of
a file written with ``prtbake compress --sort-vertices``, relit with no
gather at all.  A coloured
form carries its float16 albedo factor, as ``prtbake compress`` writes it,
and the weights are stored as 8- and 16-bit codes (``--weight-bits``).
Each compressed case runs on both relight paths where numba is installed:
numpy's and the compiled kernel from the codes (:mod:`prtbake.kernels.cpca`).
``--transfer FILE`` times a real compressed file instead (its cluster ids as
the compressor laid them over the mesh's vertices) against its own
decompression, relit as an uncompressed transfer.  Target: one
rotation from the compressed form is at least 3× faster than from the
uncompressed transfer.
"""

from __future__ import annotations

import numpy as np

from . import interleaved

NAME = "compress"
HELP = "relight 10^6 vertices from the CPCA form against the uncompressed relight (n_bands 4, RGB), ratios"


def add_arguments(p):
    p.add_argument("--vertices", type=int, default=1_000_000, help="vertices (default 10^6)")
    p.add_argument("--bands", type=int, default=4, help="n_bands (default 4)")
    p.add_argument("--clusters", type=int, default=256, help="clusters K (default 256)")
    p.add_argument("--pca", type=int, nargs="+", default=[4, 8], help="basis vectors P (default 4 8)")
    p.add_argument("--repeats", type=int, default=15, help="timed pairs; medians are reported (default 15)")
    p.add_argument("--batch", type=int, default=8, help="rotations in the batched case (default 8; 0: none)")
    p.add_argument("--weight-bits", type=int, nargs="+", default=[8, 16], choices=(8, 16, 32),
                   help="stored weight widths of the synthetic forms (default 8 16)")
    p.add_argument("--transfer", default=None, metavar="FILE",
                   help="a compressed file from `prtbake compress`: time it against its decompression instead")


def _pairs(base, fn, repeats):
    """Median times of ``base`` and ``fn`` and the median of their per-pair ratios, interleaved."""
    tb, tf = interleaved(base, fn, repeats)
    return float(np.median(tb)), float(np.median(tf)), float(np.median(tb / tf))


def _real(args, R, Rs) -> int:
    """One compressed file against its own decompression (float32, as a bake stores it)."""
    from ..compress import CompressedTransferFile
    from ..errors import PrtbakeError
    from ..relight import relight
    from ..transfer import load_transfer

    ctf = load_transfer(args.transfer)
    if not isinstance(ctf, CompressedTransferFile):
        raise PrtbakeError(f"--transfer {args.transfer}: not a compressed transfer (make one with prtbake compress)")
    ct = ctf.compressed
    T = ct.decompress()
    c = ct.n_coeffs
    L = np.random.default_rng(0).normal(size=(c, 3))  # a light of the file's own bands
    print(f"compress: {args.transfer}: {ct.n_vertices} vertices, {ct.shape}, {ct.n_clusters} clusters x {ct.n_pca} "
          f"pca, {ct.weight_bits}-bit weights; median of {args.repeats} interleaved pairs")
    print(f"{'case':44s} {'bytes':>15s} {'full ms':>8s} {'cpca ms':>8s} {'speed-up':>8s}")
    worst: dict = {}
    rotations = (("one rotation", R, 1),) + (((f"batch of {args.batch}", Rs, args.batch),) if args.batch else ())
    for path in _paths():
        for sub, rot, k in rotations:
            tb, tc, ratio = _pairs(lambda rot=rot: relight(T, L, rot), _on(path, lambda rot=rot: ct.relight(L, rot)),
                                   args.repeats)
            if k == 1:
                worst[path] = ratio
            print(f"{sub + ', ' + path:44s} {ct.nbytes / 1e6:6.1f}/{T.nbytes / 1e6:5.1f}MB {tb * 1e3:8.2f} "
                  f"{tc * 1e3:8.2f} {ratio:7.2f}x")
    for path, r in worst.items():
        print(f"single-rotation speed-up, {path}: {r:.2f}x ({'meets' if r >= 3 else 'misses'} the >= 3x target)")
    return 0


#: the relight paths of the compressed form: prtbake.kernels.use's names
PATHS = ("numpy", "compiled")


def _paths():
    """The paths this process can time: numpy's, and the compiled kernel where numba is installed."""
    from ..kernels import cpca, use

    with use("compiled"):
        return PATHS if cpca.load() is not None else PATHS[:1]


def _on(path, fn):
    from ..kernels import use

    def call():
        with use(path):
            return fn()

    return call


def run(args) -> int:
    from ..compress import CompressedTransfer, quantise_weights
    from ..errors import PrtbakeError
    from ..relight import relight, rotation_matrix

    if min(args.vertices, args.bands, args.clusters, args.repeats) < 1 or min(args.pca) < 0 or args.batch < 0:
        raise PrtbakeError("--vertices, --bands, --clusters and --repeats must be >= 1, --pca and --batch >= 0")
    if args.clusters > 2**16:
        raise PrtbakeError(f"--clusters must be at most {2**16}, got {args.clusters}")
    rng = np.random.default_rng(0)
    v, c, K = args.vertices, args.bands**2, args.clusters
    L = rng.normal(size=(c, 3))
    R = rotation_matrix(30.0, 20.0, 10.0)
    Rs = np.stack([rotation_matrix(360.0 * k / max(args.batch, 1), 15.0, 0.0) for k in range(max(args.batch, 1))])
    if args.transfer is not None:
        return _real(args, R, Rs)
    ids_dtype = np.uint8 if K <= 256 else np.uint16
    layouts = {"random ids": rng.integers(0, K, v).astype(ids_dtype),
               "ids in runs": (np.arange(v) * K // v).astype(ids_dtype)}
    paths = _paths()
    print(f"compress: {v} vertices, n_bands {args.bands} ({c} coefficients), RGB light, {K} clusters; "
          f"median of {args.repeats} interleaved pairs; compressed paths: {', '.join(paths)}")
    print(f"{'case':58s} {'bytes':>15s} {'full ms':>8s} {'cpca ms':>8s} {'speed-up':>8s}")
    worst: dict = {}
    rotations = (("", R, 1),) + (((f", batch of {args.batch}", Rs, args.batch),) if args.batch else ())
    for label, shape in (("grey", (v, c)), ("coloured", (v, 3, c))):
        T = rng.random(shape, dtype=np.float32)
        m = int(np.prod(shape[1:]))
        for P in args.pca:
            for bits in args.weight_bits:
                for layout, ids in layouts.items():
                    ct = CompressedTransfer(cluster=ids, weights=rng.uniform(-1, 1, (v, P)).astype(np.float32),
                                            means=rng.random((K, m), dtype=np.float32),
                                            basis=rng.random((K, P, m), dtype=np.float32),
                                            channels=1 if len(shape) == 2 else 3,
                                            scale=None if len(shape) == 2 else  # the albedo factor
                                            rng.uniform(0.1, 1.0, (v, 3)).astype(np.float16))
                    ct = quantise_weights(ct, bits)
                    for path in paths:
                        for sub, rot, k in rotations:
                            tb, tc, ratio = _pairs(lambda rot=rot: relight(T, L, rot),
                                                   _on(path, lambda rot=rot: ct.relight(L, rot)), args.repeats)
                            if k == 1:
                                key = (label, layout == "ids in runs", path)
                                worst[key] = min(worst.get(key, np.inf), ratio)
                            case = f"{label}, P={P}, {bits}-bit, {layout}, {path}{sub}"
                            print(f"{case:58s} {ct.nbytes / 1e6:6.1f}/{T.nbytes / 1e6:5.1f}MB "
                                  f"{tb * 1e3:8.2f} {tc * 1e3:8.2f} {ratio:7.2f}x")
                    del ct
    print("speed-up = uncompressed relight time / compressed relight time, one rotation (or a batch), per pair")
    for (label, runs, path), r in worst.items():
        print(f"smallest single-rotation speed-up, {label}, {'ids in runs' if runs else 'random ids'}, {path}: "
              f"{r:.2f}x ({'meets' if r >= 3 else 'misses'} the >= 3x target)")
    return 0
