"""Command-line options shared by ``relight`` and ``render``: the probe and its rotation."""

from __future__ import annotations

import warnings

from ..errors import PrtbakeError
from ..sh import WINDOWS


def add_probe_arguments(p, *, rotate_help: str):
    p.add_argument("--probe", required=True, metavar="FILE|SPEC",
                   help="light probe: an EXR/HDR file (lat-long 2:1 or angular square), procedural:sky|studio, "
                        "or an analytic light such as 'sun-sky', 'constant:rgb=1', "
                        "'directional:dir=0,1,0:rgb=1', 'cone:dir=0,1,0:angle=20', 'studio' "
                        "(see docs/relighting.md)")
    p.add_argument("--up", choices=("y", "z"), default=None,
                   help="world up axis of the lighting; must match the transfer's (default: the transfer's)")
    p.add_argument("--rotate", metavar="YAW,PITCH,ROLL", default=None, help=rotate_help)
    add_convention_argument(p)
    p.add_argument("--probe-flip", action="store_true",
                   help="mirror the probe left-right after reading it in its convention")
    p.add_argument("--clamp-negative", action="store_true", help="set negative probe pixels to 0 instead of failing")
    p.add_argument("--window", choices=[w for w in WINDOWS], default="none",
                   help="per-band window on the light coefficients against ringing (default none)")
    p.add_argument("--no-split", action="store_true",
                   help="relight with SH alone, even where the transfer carries visibility maps (by default "
                        "the compact lights, suns and soft boxes, are split out of SH and shadowed through the "
                        "maps; docs/sunlight.md)")
    p.add_argument("--bands", type=int, default=None, metavar="N",
                   help="bands of the lighting (default: the transfer's); a different count is truncated "
                        "to the smaller, with a note")


def add_convention_argument(p, flag: str = "--probe-convention"):
    """The ``--probe-convention`` option: how a probe file maps pixels to directions."""
    from ..lighting import CONVENTIONS

    p.add_argument(flag, choices=CONVENTIONS, default=None, metavar="NAME",
                   help="pixel-to-direction convention of the probe file: " + ", ".join(CONVENTIONS)
                        + " (default: what an EXR's envmap header declares, else angular for a square image "
                          "and openexr for a 2:1 one; docs/probes.md)")


def lighting_for(args, tf):
    """(Lighting, R or None, notes) for a loaded transfer file and the parsed options."""
    from ..relight import parse_rotation
    from ..scenes import resolve_probe

    if args.bands is not None and args.bands < 1:
        raise PrtbakeError(f"--bands must be >= 1, got {args.bands}")
    up = args.up or tf.up
    tf.check_up(up)
    n = args.bands or tf.n_bands
    lighting = resolve_probe(args.probe, n_bands=n, up=up, flip=args.probe_flip, window=args.window,
                             clamp_negative=args.clamp_negative, convention=args.probe_convention)
    R = parse_rotation(args.rotate) if args.rotate is not None else None
    return lighting, R


def relight_with_notes(tf, lighting, R, *, up, split: bool = True, window: str = "none"):
    """Relight and return (radiance, notes) where notes are the BandMismatchWarning messages.

    A transfer with visibility maps splits the compact lights out of SH
    (:func:`prtbake.sunlight.split_for_transfer`) unless ``split`` is False;
    the split's decision is the first note.
    """
    from ..relight import BandMismatchWarning, relight_transfer

    pre = []
    if split and getattr(tf, "visibility", None) is not None:
        from ..sunlight import relighter_for_transfer, split_for_transfer

        tf.validate()
        tf.check_up(up)
        decision = split_for_transfer(tf, lighting, window=window)
        pre.append(decision.message)
        if decision.lights:
            r = relighter_for_transfer(tf, decision)
            return (r(R) if R is None or R.ndim == 2 else r.relight_many(R)), pre
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", BandMismatchWarning)
        rad = relight_transfer(tf, lighting.coeffs, R, up=up)
    notes = pre + [str(w.message) for w in caught if issubclass(w.category, BandMismatchWarning)]
    for w in caught:
        if not issubclass(w.category, BandMismatchWarning):
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    return rad, notes
