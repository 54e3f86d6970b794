"""``prtbake compress T.npz -o T.cpca.npz``: clustered PCA of a transfer, relit straight from the compressed form.

``--clusters K --pca P`` compresses to that size; ``--tol T`` picks the
smallest stored size whose relit error (relative RMSE over vertices against
the uncompressed relight, worst over the lights) is at most T.  The lights
are ``--probe`` unturned and under three seeded random rotations, or, with
no probe, prtbake's analytic sun-sky and studio lights turned the same way.
See docs/compression.md.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from ..errors import PrtbakeError

from ._lighting_args import add_convention_argument


def register(sub):
    p = sub.add_parser("compress", help="compress a transfer by clustered PCA (relight, render read it directly)",
                       description="Clustered PCA of a baked transfer (Sloan et al. 2003): per vertex a cluster "
                                   "and P weights, per cluster a mean and P basis vectors; relight and render "
                                   "read the result directly.  See docs/compression.md.")
    p.add_argument("transfer", metavar="TRANSFER", help="transfer file from `prtbake bake` (.npz or .glb)")
    p.add_argument("-o", "--output", required=True, metavar="OUT.npz",
                   help="compressed transfer (.npz, or .glb: attributes plus a per-cluster buffer)")
    add_compress_arguments(p)
    p.add_argument("--probe", default=None, metavar="FILE|SPEC",
                   help="the light the transfer will be relit with (as for relight): the metric and --tol's "
                        "error are measured under it (default: analytic sun-sky and studio lights)")
    p.add_argument("--probe-flip", action="store_true", help="mirror the --probe left-right")
    add_convention_argument(p)
    p.set_defaults(func=run)


def add_compress_arguments(p):
    p.add_argument("--clusters", type=int, default=None, metavar="K", help="clusters (with --pca)")
    p.add_argument("--pca", type=int, default=None, metavar="P", help="basis vectors per cluster (with --clusters)")
    p.add_argument("--tol", type=float, default=None, metavar="T",
                   help="relative relit error to meet with the smallest stored size (instead of --clusters/--pca)")
    p.add_argument("--seed", type=int, default=0, help="k-means++ seed (default 0)")
    p.add_argument("--refine", type=int, default=None, metavar="N",
                   help="CPCA refinement iterations after k-means (default 8; 0: k-means clusters only)")
    p.add_argument("--weight-bits", type=int, default=None, metavar="{8,16,32}",
                   help="store the per-vertex weights as 8- or 16-bit codes with a step per cluster, or float32 "
                        "(default 16 with --clusters/--pca; with --tol, whichever of 8 and 16 is smaller)")
    p.add_argument("--matrix-clusters", type=int, default=None, metavar="K",
                   help="glossy transfer: clusters of the matrices (default --clusters)")
    p.add_argument("--matrix-pca", type=int, default=None, metavar="P",
                   help="glossy transfer: basis matrices per cluster (default --pca)")
    p.add_argument("--sort-vertices", action="store_true",
                   help="store the mesh's vertices in cluster order (vertex_index still maps them to the source): "
                        "relighting then needs no gather back into vertex order")


def check_compress_arguments(clusters, pca, tol, seed, refine, weight_bits=None):
    """Range checks of the compression options, with messages naming the flag."""
    if weight_bits is not None and weight_bits not in (8, 16, 32):
        raise PrtbakeError(f"--weight-bits must be 8, 16 or 32, got {weight_bits}")
    if (clusters is None) != (pca is None):
        raise PrtbakeError("--clusters and --pca go together")
    if tol is not None and clusters is not None:
        raise PrtbakeError("give either --clusters K --pca P or --tol T, not both")
    if tol is None and clusters is None:
        raise PrtbakeError("give --clusters K --pca P, or --tol T")
    if clusters is not None and clusters < 1:
        raise PrtbakeError(f"--clusters must be >= 1, got {clusters}")
    if pca is not None and pca < 0:
        raise PrtbakeError(f"--pca must be >= 0, got {pca}")
    if tol is not None and not 0 < tol < float("inf"):
        raise PrtbakeError(f"--tol must be a positive number, got {tol}")
    if seed < 0:
        raise PrtbakeError(f"--seed must be >= 0, got {seed}")
    if refine is not None and refine < 0:
        raise PrtbakeError(f"--refine must be >= 0, got {refine}")


def compress_and_save(tf, out, *, clusters, pca, tol, seed, refine, probe=None, probe_flip=False,
                      probe_convention=None, weight_bits=None, sort_vertices=False, matrix_clusters=None,
                      matrix_pca=None, log=print):
    """Compress a loaded transfer and write it atomically to ``out``; print a summary and any notes."""
    from ..compress import REFINE, TURNS, CompressedTransferFile, compress_transfer_file, save_compressed, turned

    if isinstance(tf, CompressedTransferFile):
        raise PrtbakeError("the transfer is already compressed")
    lights, label = None, None
    if probe is not None:
        from ..scenes import resolve_probe

        light = resolve_probe(probe, n_bands=tf.n_bands, up=tf.up, flip=probe_flip, window="none",
                              convention=probe_convention)
        lights = turned(light.coeffs, TURNS, seed)
        label = f"{light.label}, unturned and under {TURNS - 1} seeded rotations"
    values = int(np.prod(tf.transfer.shape[1:]))
    if pca is not None and pca > values:
        raise PrtbakeError(f"--pca {pca} is more than the {values} values per vertex")
    glossy = getattr(tf, "matrix", None) is not None
    if not glossy and (matrix_clusters is not None or matrix_pca is not None):
        raise PrtbakeError("--matrix-clusters and --matrix-pca take a glossy transfer (bake --mode glossy)")
    if glossy:
        if tol is not None and (matrix_clusters is not None or matrix_pca is not None):
            raise PrtbakeError("give either --tol T or --matrix-clusters/--matrix-pca, not both")
        mvalues = int(np.prod(tf.matrix.shape[1:]))
        mp = pca if matrix_pca is None else matrix_pca
        if mp is not None and not 0 <= mp <= mvalues:
            raise PrtbakeError(f"--matrix-pca must be between 0 and the {mvalues} matrix values per vertex, got {mp}")
        if matrix_clusters is not None and matrix_clusters < 1:
            raise PrtbakeError(f"--matrix-clusters must be >= 1, got {matrix_clusters}")
    ctf, notes = compress_transfer_file(tf, clusters=clusters, pca=pca, tol=tol, lights=lights, light_label=label,
                                        seed=seed, refine=REFINE if refine is None else refine,
                                        weight_bits=weight_bits, sort_vertices=sort_vertices,
                                        matrix_clusters=matrix_clusters, matrix_pca=matrix_pca)
    for n in notes:
        print(f"prtbake: note: {n}", file=sys.stderr)
    save_compressed(out, ctf)
    c = ctf.meta["compression"]
    log(f"compressed {ctf.transfer.n_vertices} vertices to {c['clusters']} clusters x {c['pca']} pca "
        f"({c['weight_bits']}-bit weights): "
        f"{c['stored_bytes'] / 1e6:.3g} MB of {c['uncompressed_bytes'] / 1e6:.3g} MB "
        f"({c['stored_bytes'] / c['uncompressed_bytes']:.1%}), relit error {c['relit_error']:.3g} "
        f"(worst over {c['lights']})")
    if "matrix" in c:
        m = c["matrix"]
        log(f"glossy matrix: {m['clusters']} clusters x {m['pca']} pca ({m['weight_bits']}-bit weights): "
            f"{m['stored_bytes'] / 1e6:.3g} MB of {m['uncompressed_bytes'] / 1e6:.3g} MB "
            f"({m['stored_bytes'] / m['uncompressed_bytes']:.1%}), incident-radiance error {m['relit_error']:.3g}")
    log(f"wrote {out}")
    return ctf


def run(args) -> int:
    from ..transfer import load_transfer

    check_compress_arguments(args.clusters, args.pca, args.tol, args.seed, args.refine, args.weight_bits)
    out = Path(args.output)
    if out.suffix.lower() not in (".npz", ".glb"):
        raise PrtbakeError(f"-o must end in .npz or .glb, got {args.output!r}")
    if not out.resolve().parent.is_dir():
        raise FileNotFoundError(f"output folder does not exist: {out.parent}")
    tf = load_transfer(args.transfer)
    if tf.textured and out.suffix.lower() == ".glb":
        raise PrtbakeError(f"-o {args.output}: a compressed texture bake is written as .npz only")
    compress_and_save(tf, out, clusters=args.clusters, pca=args.pca, tol=args.tol, seed=args.seed,
                      refine=args.refine, probe=args.probe, probe_flip=args.probe_flip,
                      probe_convention=args.probe_convention, weight_bits=args.weight_bits,
                      sort_vertices=args.sort_vertices, matrix_clusters=args.matrix_clusters,
                      matrix_pca=args.matrix_pca)
    return 0
