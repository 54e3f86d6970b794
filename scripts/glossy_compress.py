"""Glossy matrix CPCA on a real bake: incident-radiance error against stored bytes over a K × P grid.

    python cli.py bake MESH --mode glossy --roughness 0.5 --bands 4 -o g.npz
    python scripts/glossy_compress.py g.npz OUT_DIR [PROBE ...] [--clusters 8,16,32 --pca 12,16 --bits 8]

For each probe (default Grace Cathedral and Kerner from ../shared/data/probes) the matrices are
compressed as ``prtbake compress --probe PROBE`` does (``matrix_metric`` of the probe unturned and
under 3 seeded rotations, seed 0; 8 CPCA refinement iterations; 16- and 8-bit weights), once per K with the
largest P of the grid, and each smaller P is that clustering's nested truncation (``truncated``:
the clusters were refined for the largest P, so a smaller P is at most as good as compressing with
it directly).  The errors are measured under the probe unturned and under 7 other seeded rotations
(seed 12345, as ``study compress``), worst over them:

* ``lin``: relative RMSE of L_in = M L (v, c, 3) against the uncompressed matrices' (``--tol``'s measure);
* ``spec``: relative RMSE of the specular term F0 Σ ĝ_l y_lm(n) L_in,lm seen along each vertex's
  normal (the relit glossy lobe at r = n), against the uncompressed.

Bytes are the stored matrix arrays over the float32 matrices (``bytes_ratio``), and the whole
compressed transfer (diffuse CPCA at 32 × 8, 16-bit, as `prtbake compress` stores it, plus the matrix) over the whole float32 glossy
transfer (``total_ratio``).  Writes ``glossy_compress.csv`` and prints a table; a heavy measurement,
not a test.
"""

from __future__ import annotations

import csv
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

CLUSTERS = (8, 16, 32, 64, 128)
PCA = (4, 8, 12, 16, 24)
#: the weights' storage, as `prtbake compress --weight-bits` (--tol chooses between 8 and 16)
WEIGHT_BITS = (16, 8)


def main(argv) -> int:
    from prtbake.compress import (DEFAULT_WEIGHT_BITS, REFINE, TURNS, band_metric, compress, matrix_metric,
                                  quantise_weights, relit_error, turned)
    from prtbake.frames import sh_frame_matrix
    from prtbake.glossy import incident_radiance, lobe_gains, material_of, specular_colour, specular_radiance
    from prtbake.scenes import resolve_probe
    from prtbake.transfer import load_transfer

    import argparse

    ap = argparse.ArgumentParser()
    ap.add_argument("transfer")
    ap.add_argument("out")
    ap.add_argument("probes", nargs="*")
    ap.add_argument("--clusters", default=",".join(map(str, CLUSTERS)))
    ap.add_argument("--pca", default=",".join(map(str, PCA)))
    ap.add_argument("--bits", default=",".join(map(str, WEIGHT_BITS)))
    a = ap.parse_args(argv)
    clusters, pcas, widths = ([int(x) for x in t.split(",")] for t in (a.clusters, a.pca, a.bits))
    src, out = Path(a.transfer), Path(a.out)
    probes = a.probes or [str(ROOT.parent / "shared/data/probes" / n)
                          for n in ("grace_latlong.exr", "KernerEnvLatLong.exr")]
    out.mkdir(parents=True, exist_ok=True)
    tf = load_transfer(src)
    M = tf.matrix
    v, c, _ = M.shape
    mat = material_of(tf.meta)
    gains = lobe_gains(tf.n_bands, mat.roughness)
    n_sh = np.asarray(tf.normals, dtype=np.float64) @ sh_frame_matrix(tf.up).T
    n_sh /= np.linalg.norm(n_sh, axis=1, keepdims=True)
    f0 = specular_colour(tf.albedo, mat.metallic)
    total_full = 4 * v * (c * c + int(np.prod(tf.transfer.shape[1:])))
    rows = []
    for probe in probes:
        light = resolve_probe(probe, n_bands=tf.n_bands, up=tf.up, flip=False, window="none", convention=None)
        fit_lights = turned(light.coeffs, TURNS, 0)
        test_lights = turned(light.coeffs, 8, 12345)
        refs = [incident_radiance(M, L).astype(np.float64) for L in test_lights]
        spec_refs = [specular_radiance(r, n_sh, f0, gains) for r in refs]
        ch = 3 if tf.transfer.ndim == 3 else 1
        diff = compress(tf.transfer, 32, 8, metric=band_metric(fit_lights, ch),
                        albedo=tf.albedo if ch == 3 else None, weight_bits=DEFAULT_WEIGHT_BITS)
        for K in clusters:
            t0 = time.perf_counter()
            top = compress(M, K, max(pcas), metric=matrix_metric(fit_lights), refine=REFINE, matrix=True)
            secs = time.perf_counter() - t0
            for P, bits in ((P, bits) for P in pcas for bits in widths):
                ct = quantise_weights(top.truncated(P), bits)
                lin = [ct.relight(L).astype(np.float64) for L in test_lights]
                e_lin = max(relit_error(r, a) for r, a in zip(refs, lin))
                e_spec = max(relit_error(s, specular_radiance(a, n_sh, f0, gains)) for s, a in zip(spec_refs, lin))
                row = {"probe": Path(probe).name, "K": ct.n_clusters, "P": P, "bits": bits, "bytes": ct.nbytes,
                       "bytes_ratio": ct.nbytes / M.nbytes, "total_ratio": (ct.nbytes + diff.nbytes) / total_full,
                       "lin": e_lin, "spec": e_spec, "compress_s_for_K": secs}
                rows.append(row)
                print(f"{row['probe']:22s} K={row['K']:4d} P={P:3d} {bits:2d}-bit  1/{1 / row['bytes_ratio']:6.1f} of the matrix "
                      f"bytes (1/{1 / row['total_ratio']:5.1f} total)  L_in {e_lin:.4f}  spec {e_spec:.4f}",
                      flush=True)
    with open(out / "glossy_compress.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    print(f"wrote {out / 'glossy_compress.csv'}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
