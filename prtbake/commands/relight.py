"""``prtbake relight TRANSFER --probe FILE|SPEC -o RADIANCE.npz``: exit radiance per vertex.

Writes ``radiance`` (v, 3) float32 linear RGB and a JSON ``meta`` into a
``.npz``; ``--ply``/``--glb`` also write the mesh with the radiance as
vertex colours (tone-mapped; sRGB-encoded in PLY, linear in glTF's COLOR_0).
"""

from __future__ import annotations

import io
import json
import sys
from pathlib import Path

import numpy as np

from ..errors import PrtbakeError
from ..io import write_bytes_atomic
from ._lighting_args import add_probe_arguments, lighting_for, relight_with_notes


def register(sub):
    p = sub.add_parser("relight", help="relight a baked transfer under a (rotated) light probe",
                       description="Exit radiance per vertex, B = T . L (SH double product), under a light "
                                   "probe turned by --rotate (the SH coefficients are rotated, the image is "
                                   "never re-projected).")
    p.add_argument("transfer", metavar="TRANSFER", help="transfer file from `prtbake bake` (.npz or .glb)")
    add_probe_arguments(p, rotate_help="turn the lighting: yaw about the up axis, then pitch, roll, in degrees "
                                       "(R = Rz(yaw) Ry(pitch) Rx(roll) in the SH frame)")
    p.add_argument("-o", "--output", required=True, metavar="RADIANCE.npz", help="output .npz (key 'radiance')")
    p.add_argument("--ply", metavar="OUT.ply", default=None, help="also write a vertex-coloured PLY")
    p.add_argument("--glb", metavar="OUT.glb", default=None, help="also write a vertex-coloured GLB")
    p.add_argument("--exposure", type=float, default=0.0, help="exposure in stops for --ply/--glb colours")
    p.set_defaults(func=run)


def _check_out(path, suffix, flag):
    if path is not None and Path(path).suffix.lower() != suffix:
        raise PrtbakeError(f"{flag} must end in {suffix}, got {path!r}")


def run(args) -> int:
    from ..transfer import load_transfer

    _check_out(args.output, ".npz", "-o")
    _check_out(args.ply, ".ply", "--ply")
    _check_out(args.glb, ".glb", "--glb")
    for p in (args.output, args.ply, args.glb):
        if p is not None and not Path(p).resolve().parent.is_dir():
            raise FileNotFoundError(f"output folder does not exist: {Path(p).parent}")
    tf = load_transfer(args.transfer)
    lighting, R = lighting_for(args, tf)
    rad, notes = relight_with_notes(tf, lighting, R, up=args.up or tf.up, split=not args.no_split,
                                    window=args.window)
    if getattr(tf, "matrix", None) is not None:  # the lobe depends on the view: per pixel only
        notes.append("a glossy transfer: this is its diffuse part per vertex; the specular lobe depends on the view "
                     "and is drawn per pixel by `prtbake render` and `prtbake view`")
    if tf.textured:  # a texture bake's transfer lacks the receiver's albedo: the vertex's own, here
        rad = (rad * tf.receiver_albedo()).astype(rad.dtype)
    for n in notes:
        print(f"prtbake: note: {n}", file=sys.stderr)
    rad = np.asarray(rad, dtype=np.float32)
    if not np.isfinite(rad).all():
        raise PrtbakeError("relit radiance is not finite (NaN/Inf in the transfer or lighting)")
    meta = {
        "format": "prtbake-radiance",
        "format_version": 1,
        "transfer": str(args.transfer),
        "mesh_hash": tf.meta.get("mesh_hash"),
        "probe": lighting.label,
        "probe_convention": lighting.convention,
        "rotate_deg": args.rotate,
        "up": tf.up,
        "n_bands": min(tf.n_bands, int(np.sqrt(lighting.coeffs.shape[0]))),
        "window": args.window,
        "notes": notes,
        "units": "linear RGB exit radiance",
    }
    # build every output in memory first, so a failure leaves no partial set of files
    buf = io.BytesIO()
    np.savez_compressed(buf, radiance=rad, meta=np.array(json.dumps(meta, sort_keys=True)))
    files = {args.output: buf.getvalue()}
    files.update(coloured_mesh_bytes(tf.vertices, tf.faces, tf.normals, rad, ply=args.ply, glb=args.glb,
                                     exposure=args.exposure))
    for path, data in files.items():
        write_bytes_atomic(path, data)
    written = list(files)
    lo, hi = rad.min(axis=0), rad.max(axis=0)
    print(f"relit {rad.shape[0]} vertices under {lighting.label}"
          + (f" ({lighting.convention_note})" if lighting.convention_note else "")
          + (f" turned by {args.rotate}" if args.rotate else "")
          + f": radiance R {lo[0]:.4g}..{hi[0]:.4g}, G {lo[1]:.4g}..{hi[1]:.4g}, B {lo[2]:.4g}..{hi[2]:.4g}")
    for w in written:
        print(f"wrote {w}")
    return 0


def coloured_mesh_bytes(vertices, faces, normals, radiance, *, ply=None, glb=None, exposure=0.0) -> dict:
    """{path: file bytes} of the mesh with tone-mapped radiance as vertex colours.

    PLY colours are sRGB-encoded bytes (the PLY custom); glTF's COLOR_0 is
    linear, so the GLB gets the display-linear tone-mapped value.
    """
    import trimesh

    from ..image import srgb_encode, tonemap

    lin = tonemap(np.asarray(radiance, dtype=np.float64)[None], exposure)[0]  # (v, 3) display-linear
    out = {}
    for path, encoded in ((ply, True), (glb, False)):
        if path is None:
            continue
        col = srgb_encode(lin) if encoded else lin
        rgba = np.concatenate([np.round(col * 255).astype(np.uint8), np.full((len(col), 1), 255, np.uint8)], axis=1)
        m = trimesh.Trimesh(vertices=vertices, faces=faces, vertex_normals=normals, vertex_colors=rgba,
                            process=False, validate=False)
        out[path] = m.export(file_type="ply" if encoded else "glb")
    return out
