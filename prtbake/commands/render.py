"""``prtbake render TRANSFER --probe FILE|SPEC -o out.exr|out.png``: an image of the relit mesh.

A pinhole camera (framing the mesh unless ``--eye``/``--target`` say
otherwise) shoots one primary ray per pixel through Embree; hits show the
per-vertex radiance interpolated barycentrically, misses show the rotated
probe.  EXR output is linear; PNG is exposed, tone-mapped and sRGB-encoded.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

import numpy as np

from ..errors import PrtbakeError
from ._lighting_args import add_probe_arguments, lighting_for, relight_with_notes


def register(sub):
    p = sub.add_parser("render", help="render the relit mesh through a pinhole camera (EXR or PNG)",
                       description="Relight a transfer under a (rotated) probe and render it: primary rays "
                                   "through Embree, per-vertex radiance interpolated at the hit, the rotated "
                                   "probe as background.  EXR is linear, PNG tone-mapped and sRGB.")
    p.add_argument("transfer", metavar="TRANSFER", help="transfer file from `prtbake bake` (.npz or .glb)")
    add_probe_arguments(p, rotate_help="turn the lighting (and the background): yaw about the up axis, pitch, "
                                       "roll in degrees")
    p.add_argument("-o", "--output", required=True, metavar="OUT.exr|OUT.png", help="output image")
    p.add_argument("--eye", metavar="X,Y,Z", default=None, help="camera position (default: frames the mesh)")
    p.add_argument("--target", metavar="X,Y,Z", default=None, help="point looked at (default: the mesh's centre)")
    p.add_argument("--fov", type=float, default=40.0, help="vertical field of view in degrees (default 40)")
    p.add_argument("--size", metavar="WxH", default="640x480", help="image size (default 640x480)")
    p.add_argument("--exposure", type=float, default=0.0, help="PNG exposure in stops (default 0)")
    p.add_argument("--tonemap", choices=("aces", "reinhard", "clip"), default="aces",
                   help="PNG tone-mapping operator (default aces)")
    p.add_argument("--background", choices=("probe", "black"), default="probe",
                   help="what rays that miss the mesh show (default: the rotated probe)")
    p.add_argument("--glossy-route", choices=("ratio", "difference", "sh"), default="ratio",
                   help="glossy transfer: the specular from the probe prefiltered with the lobe, occlusion by the "
                        "ratio (default) or difference form, or the SH-only convolution (docs/glossy.md)")
    g = p.add_argument_group("ground truth (no SH: Monte Carlo at every pixel's hit, see docs/relighting.md)")
    g.add_argument("--ground-truth", action="store_true",
                   help="render the per-pixel ground truth instead of the relit transfer: direct light "
                        "against the probe's pixels at each pixel's own point, plus the transfer's diffuse "
                        "bounces as a path tracer")
    g.add_argument("--gt-samples", type=int, default=256, metavar="S",
                   help="direct-light directions per pixel, even, >= 4 (default 256)")
    g.add_argument("--gt-bounces", type=int, default=None, metavar="K",
                   help="diffuse bounces (default: the transfer's, 0 for shadowed)")
    g.add_argument("--gt-noise", default=None, metavar="NOISE.exr",
                   help="also write the truth's per-pixel standard error (linear EXR)")
    g.add_argument("--seed", type=int, default=0, help="seed of the ground truth (default 0)")
    p.set_defaults(func=run)


def parse_vector(text, flag):
    parts = str(text).split(",")
    try:
        v = [float(x) for x in parts]
    except ValueError:
        v = []
    if len(v) != 3 or not all(np.isfinite(v)):
        raise PrtbakeError(f"{flag} must be three numbers X,Y,Z, got {text!r}")
    return v


def parse_size(text, flag="--size"):
    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", str(text))
    if not m or int(m.group(1)) < 1 or int(m.group(2)) < 1:
        raise PrtbakeError(f"{flag} must look like WxH with W, H >= 1 (e.g. 640x480), got {text!r}")
    w, h = int(m.group(1)), int(m.group(2))
    if w * h > 64_000_000:
        raise PrtbakeError(f"{flag} {w}x{h} is over 64 megapixels")
    return w, h


def run(args) -> int:
    from ..image import write_image
    from ..raycast import RayScene
    from ..render import constant_background, frame_mesh, render
    from ..transfer import load_transfer

    out = Path(args.output)
    if out.suffix.lower() not in (".exr", ".png"):
        raise PrtbakeError(f"-o must end in .exr or .png, got {args.output!r}")
    if not out.resolve().parent.is_dir():
        raise FileNotFoundError(f"output folder does not exist: {out.parent}")
    if not 0 < args.fov < 179:
        raise PrtbakeError(f"--fov must be in (0, 179) degrees, got {args.fov}")
    if not np.isfinite(args.exposure):
        raise PrtbakeError(f"--exposure must be finite, got {args.exposure}")
    w, h = parse_size(args.size)
    eye = parse_vector(args.eye, "--eye") if args.eye else None
    target = parse_vector(args.target, "--target") if args.target else None
    gt = _ground_truth_settings(args)
    tf = load_transfer(args.transfer)
    lighting, R = lighting_for(args, tf)
    try:
        cam = frame_mesh(tf.vertices, up=tf.up, fov=args.fov, width=w, height=h, eye=eye, target=target)
    except ValueError as exc:
        raise PrtbakeError(f"camera: {exc}") from None
    bg = lighting.background(R) if args.background == "probe" else constant_background()
    scene = RayScene(tf.vertices, tf.faces)
    extra = None
    if gt is None and getattr(tf, "matrix", None) is not None:
        img = _render_glossy(args, tf, lighting, R, cam, bg, scene)
    elif gt is None:
        rad, notes = relight_with_notes(tf, lighting, R, up=args.up or tf.up, split=not args.no_split,
                                        window=args.window)
        for n in notes:
            print(f"prtbake: note: {n}", file=sys.stderr)
        img = render(scene, tf.faces, rad, cam, bg, tf.texturing if tf.textured else None)
    else:
        img, extra = _render_ground_truth(args, tf, lighting, R, cam, bg, scene, gt)
    write_image(out, img, exposure=args.exposure, method=args.tonemap)
    if lighting.convention_note:
        print(f"probe {lighting.label}: {lighting.convention_note}")
    print(f"rendered {w}x{h} from eye {np.round(cam.eye, 4).tolist()} towards {np.round(cam.target, 4).tolist()}")
    print(f"wrote {out}")
    if extra is not None:
        write_image(*extra)
        print(f"wrote {extra[0]}")
    return 0


def _ground_truth_settings(args):
    """(samples, bounces or None, noise path or None) of ``--ground-truth``, checked; None without it."""
    if not args.ground_truth:
        for flag, val, default in (("--gt-samples", args.gt_samples, 256), ("--gt-bounces", args.gt_bounces, None),
                                   ("--gt-noise", args.gt_noise, None)):
            if val != default:
                raise PrtbakeError(f"{flag} needs --ground-truth")
        return None
    if args.gt_samples < 4 or args.gt_samples % 2:
        raise PrtbakeError(f"--gt-samples must be an even integer >= 4, got {args.gt_samples}")
    if args.gt_bounces is not None and args.gt_bounces < 0:
        raise PrtbakeError(f"--gt-bounces must be >= 0, got {args.gt_bounces}")
    if args.seed < 0:
        raise PrtbakeError(f"--seed must be >= 0, got {args.seed}")
    noise = Path(args.gt_noise) if args.gt_noise else None
    if noise is not None:
        if noise.suffix.lower() != ".exr":
            raise PrtbakeError(f"--gt-noise must end in .exr, got {args.gt_noise!r}")
        if not noise.resolve().parent.is_dir():
            raise FileNotFoundError(f"--gt-noise folder does not exist: {noise.parent}")
        if noise.resolve() == Path(args.output).resolve():
            raise PrtbakeError("--gt-noise must differ from -o")
    return args.gt_samples, args.gt_bounces, noise


def _render_glossy(args, tf, lighting, R, cam, bg, scene):
    """The glossy transfer's image: diffuse and L_in per vertex, the lobe per pixel (prtbake.glossyrender)."""
    from ..glossy import check_lobe, material_of
    from ..glossyrender import relight_glossy, render_glossy

    tf.check_up(args.up or tf.up)
    n = tf.n_bands
    if lighting.coeffs.shape[0] < n * n:
        raise PrtbakeError(f"the lighting has {int(np.sqrt(lighting.coeffs.shape[0]))} bands, the glossy transfer {n}")
    route = args.glossy_route
    if route != "sh" and lighting.image is None:
        print(f"prtbake: note: {args.probe!r} has no probe image to prefilter: the glossy specular is the SH-only "
              f"convolution (--glossy-route sh)", file=sys.stderr)
        route = "sh"
    if route == "sh":
        note = check_lobe(n, material_of(tf.meta).roughness, on_sharp="ignore")
        if note:
            print(f"prtbake: note: {note}", file=sys.stderr)
    env = None
    if route != "sh":
        from ..glossyenv import glossy_environment

        try:
            env = glossy_environment(lighting.image, material_of(tf.meta).roughness, lighting.coeffs, R)
        except ValueError as exc:
            raise PrtbakeError(f"--glossy-route {route}: {exc}") from None
    return render_glossy(scene, tf, relight_glossy(tf, lighting.coeffs, R, on_sharp="ignore"), cam, bg, env=env,
                         route=route)


def _render_ground_truth(args, tf, lighting, R, cam, bg, scene, gt):
    from ..pixeltruth import pixel_ground_truth

    samples, bounces, noise_out = gt
    if lighting.image is None:
        raise PrtbakeError(f"--ground-truth needs a probe image; {args.probe!r} is an analytic light with none")
    if bounces is None:
        bounces = int(tf.meta.get("bounces") or 0) if tf.meta["mode"] == "interreflected" else 0
    if tf.meta["mode"] == "glossy":
        from ..glossy import material_of
        from ..glossytruth import glossy_pixel_truth

        if bounces:
            raise PrtbakeError("--gt-bounces: the glossy ground truth is direct light only (as the glossy transfer)")
        truth = glossy_pixel_truth(scene, tf.vertices, tf.faces, tf.normals, tf.albedo, lighting.image, cam,
                                   material_of(tf.meta), up=args.up or tf.up, rotation=R, samples=samples,
                                   seed=args.seed, background=bg)
        print(f"glossy ground truth: {samples} samples per term per pixel; noise (RMS standard error) "
              f"{truth.relative_noise:.2%} of the RMS luminance")
        return truth.image, (noise_out, truth.noise) if noise_out is not None else None
    truth = pixel_ground_truth(scene, tf.vertices, tf.faces, tf.normals, tf.albedo, lighting.image, cam,
                               up=args.up or tf.up, rotation=R, samples=samples, bounces=bounces, seed=args.seed,
                               background=bg, workers=None, texturing=tf.texturing if tf.textured else None)
    if truth.mask.any():
        print(f"ground truth: {samples} samples, {bounces} bounces ({truth.paths} paths) per pixel; "
              f"noise (RMS standard error) {truth.relative_noise:.2%} of the RMS luminance")
    return truth.image, (noise_out, truth.noise) if noise_out is not None else None
