"""``prtbake probe FILE --bands N``: a probe's SH coefficients and per-band energy.

Prints the coefficients (SH frame, one column per colour channel) and the
rotation-invariant energy Σ_m (f_l^m)² of every band, and can write the
band-limited probe back as an OpenEXR image for inspection.
"""

from __future__ import annotations

import re
import sys

import numpy as np

from .. import lighting, sh
from ..errors import PrtbakeError
from ._lighting_args import add_convention_argument


def register(sub):
    p = sub.add_parser(
        "probe",
        help="project an HDR light probe onto SH; print coefficients and band energy",
        description="Project an HDR light probe (OpenEXR or Radiance .hdr) onto real SH in the SH frame of "
                    "docs/conventions.md; print the convention it was read in, the coefficients and the "
                    "per-band energy.",
    )
    p.add_argument("file", metavar="FILE", help="probe image (.exr or .hdr)")
    p.add_argument("--bands", type=int, required=True, metavar="N", help="SH bands l < N (N^2 coefficients)")
    add_convention_argument(p)
    p.add_argument("--layout", choices=lighting.LAYOUTS, default=None,
                   help="latlong (2:1) or angular (Debevec angular map, square); default: the convention's "
                        "(--layout angular is --probe-convention angular)")
    p.add_argument("--up", choices=lighting.UP_AXES, default="y",
                   help="world up axis (default y); the image's top is up for either choice")
    p.add_argument("--flip", action="store_true",
                   help="mirror the image left-right after reading it in its convention")
    p.add_argument("--clamp-negative", action="store_true", help="set negative pixels to 0 instead of failing")
    p.add_argument("--window", choices=[w for w in sh.WINDOWS], default="none",
                   help="per-band window against ringing (default none)")
    p.add_argument("--window-width", type=float, default=None, metavar="W",
                   help="width of the hanning/lanczos window (default: N)")
    p.add_argument("--window-alpha", type=float, default=0.0, metavar="A",
                   help="alpha of the gaussian window exp(-A l(l+1)) (default 0)")
    p.add_argument("--write-exr", metavar="OUT.exr", default=None,
                   help="write the band-limited (windowed) probe as an OpenEXR image")
    p.add_argument("--size", metavar="WxH", default=None,
                   help="size of the --write-exr image (default: the input's size)")
    p.set_defaults(func=run)


def _parse_size(text: str):
    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text)
    if not m:
        raise PrtbakeError(f"--size must look like WxH (e.g. 512x256), got {text!r}")
    W, H = int(m.group(1)), int(m.group(2))
    if W < 1 or H < 1:
        raise PrtbakeError(f"--size must be at least 1x1, got {text!r}")
    return W, H


def run(args) -> int:
    if args.bands < 1:
        raise PrtbakeError(f"--bands must be >= 1, got {args.bands}")
    if args.window_alpha < 0:
        raise PrtbakeError(f"--window-alpha must be >= 0, got {args.window_alpha}")
    if args.window_width is not None and args.window_width <= 0:
        raise PrtbakeError(f"--window-width must be > 0, got {args.window_width}")
    size = _parse_size(args.size) if args.size else None
    if size and args.write_exr is None:
        raise PrtbakeError("--size only applies with --write-exr")
    convention = args.probe_convention
    if convention is None and args.layout == "angular":
        convention = "angular"
    probe = lighting.read_probe(args.file, convention=convention, flip=args.flip,
                                negative="clamp" if args.clamp_negative else "error")
    if args.layout is not None and args.layout != probe.layout:
        raise PrtbakeError(f"--layout {args.layout} does not fit {probe.summary()}")
    img, layout = probe.image, probe.layout
    H, W = img.shape[:2]
    if size:
        try:
            lighting.check_probe_size(size[1], size[0], layout)
        except ValueError as exc:
            raise PrtbakeError(f"--size {args.size}: {exc}") from exc
    coeffs = lighting.project_probe(img, args.bands, layout, args.up,
                                    window=None if args.window == "none" else args.window,
                                    window_width=args.window_width, window_alpha=args.window_alpha)
    out = sys.stdout
    n = args.bands
    print(f"probe {args.file}: {W}x{H} {layout}, {probe.summary()}, up {args.up}, "
          f"flip {'yes' if args.flip else 'no'}, "
          f"{n} bands ({n * n} coefficients), window {args.window}", file=out)
    print("coefficients (SH frame; real SH without Condon-Shortley phase; i = l(l+1)+m):", file=out)
    print(f"{'i':>5} {'l':>3} {'m':>4} {'R':>14} {'G':>14} {'B':>14}", file=out)
    for i in range(n * n):
        l, m = sh.sh_lm(i)
        r, g, b = coeffs[i]
        print(f"{i:>5} {l:>3} {m:>4} {r:>14.6e} {g:>14.6e} {b:>14.6e}", file=out)
    energy = sh.band_energy(coeffs)
    total = float(energy.sum())
    print("band energy sum_m (f_l^m)^2 (rotation invariant):", file=out)
    print(f"{'l':>5} {'R':>14} {'G':>14} {'B':>14} {'share':>8}", file=out)
    for l in range(n):
        share = float(energy[l].sum()) / total if total > 0 else 0.0
        r, g, b = energy[l]
        print(f"{l:>5} {r:>14.6e} {g:>14.6e} {b:>14.6e} {share:>8.2%}", file=out)
    if args.write_exr:
        Wo, Ho = size if size else (W, H)
        rec = lighting.reconstruct_probe(coeffs, Ho, Wo, layout, args.up)
        dtype = "half" if float(np.abs(rec).max()) <= lighting.HALF_MAX else "float"
        out_convention = "angular" if layout == "angular" else "openexr"
        lighting.write_probe(args.write_exr, rec, dtype=dtype, convention=out_convention)
        print(f"wrote {args.write_exr} ({Wo}x{Ho} {layout}, {dtype}, convention {out_convention}; "
              f"band-limited to {n} bands"
              f"{', window ' + args.window if args.window != 'none' else ''})", file=out)
    return 0
