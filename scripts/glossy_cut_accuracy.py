"""How close the prefiltered route's below-plane cut (prtbake.glossyenv.horizon_cut) is to the hard step.

For 300 random (normal, view) pairs (seeded), the cut summed over the coarse
probe of :func:`prtbake.glossyenv.cut_rows` rows against the hard step
[n·ω < 0] summed over Grace block-averaged to 256 rows, as a share of the
whole lobe's light (luminance); prints the RMS per roughness.  The numbers
in docs/glossy.md come from it:

    python scripts/glossy_cut_accuracy.py [PROBE.exr]
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from prtbake.glossy import Material, reflection_lobe
from prtbake.glossyenv import block_mean, cut_rows, horizon_cut
from prtbake.lighting.geometry import latlong_directions, latlong_row_solid_angle
from prtbake.lighting.resolve import resolve_probe

LUMA = np.array([0.2126, 0.7152, 0.0722])


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    probe = argv[0] if argv else str(Path(__file__).resolve().parents[2] / "shared/data/probes/grace_latlong.exr")
    img = resolve_probe(probe, n_bands=1, up="y").image
    fine = block_mean(img, 256)
    D = latlong_directions(256, 512).reshape(-1, 3)
    dw = np.repeat(latlong_row_solid_angle(256, 512), 512)
    L = fine.reshape(-1, 3) @ LUMA
    rng = np.random.default_rng(1)
    n = rng.normal(size=(300, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    v = rng.normal(size=(300, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    v = np.where((np.einsum("ij,ij->i", n, v) < 0)[:, None], -v, v)
    r = 2 * np.einsum("ij,ij->i", n, v)[:, None] * n - v
    for rough in (0.4, 0.7, 1.0):
        a = Material(rough).alpha
        K = reflection_lobe(r @ D.T, a) * dw
        full = K @ L
        below = (K * ((n @ D.T) < 0)) @ L
        rows = cut_rows(a, img.shape[0])
        got = horizon_cut(block_mean(img, rows), r, n, a) @ LUMA
        e = (got - below) / full
        print(f"roughness {rough}: {rows} rows, RMS {np.sqrt(np.mean(e ** 2)):.4f} of the whole specular")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
