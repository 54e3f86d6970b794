"""``prtbake demo``: the main job, end to end, on a bundled scene.

Bakes a scene from ``scenes/`` (default ``sphere``: shadowed transfer of a
sphere on a floor), relights it under a turn of the probe (one batched SH
rotation per frame), renders every frame as linear EXR and tone-mapped PNG,
lays them out on a contact sheet, and measures what the band limit costs
against the ground-truth renderer on the first frame.  Prints every file it
wrote and the commands to go on with.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from ..errors import PrtbakeError


def register(sub):
    p = sub.add_parser("demo", help="bake a bundled scene, relight it under a turning probe, write images",
                       description="The main job: bake a bundled scene, relight it under several rotations of "
                                   "its probe, write EXR/PNG frames and a contact sheet into a folder.")
    p.add_argument("-o", "--out", default="demo-out", help="output folder (default demo-out/, created)")
    p.add_argument("--scene", default="sphere",
                   help="a scene name in scenes/ or a scene .toml file (default sphere)")
    p.add_argument("--frames", type=int, default=8, help="probe rotations, evenly in yaw (default 8)")
    p.add_argument("--size", default="320x240", metavar="WxH", help="frame size (default 320x240)")
    p.add_argument("--workers", type=int, default=None, help="bake workers (default: all cores)")
    p.add_argument("--gt-samples", type=int, default=256,
                   help="samples per pixel of the per-pixel ground truth of frame 0 (even, >= 4; 0: skip; "
                        "default 256)")
    p.add_argument("--no-split", action="store_true",
                   help="relight with SH alone (by default the bake also stores visibility maps and the probe's "
                        "compact lights, a sun, are split out of SH so that their shadows stay crisp)")
    p.add_argument("--quiet", action="store_true", help="no progress display")
    p.set_defaults(func=run)


def _scene_path(name: str) -> Path:
    from ..scenes import list_scenes, scenes_dir

    p = Path(name)
    if p.suffix == ".toml":
        return p
    cand = scenes_dir() / f"{name}.toml"
    if not cand.is_file():
        known = ", ".join(s.stem for s in list_scenes())
        raise PrtbakeError(f"--scene {name!r}: no such scene in {scenes_dir()} (known: {known})")
    return cand


def run(args) -> int:
    import shlex

    from ..cli import command_prefix
    from ..image import contact_sheet, write_exr, write_png
    from ..pipeline import pixel_truth, render_scene
    from ..scenes import load_scene, probe_spec
    from ..transfer import save_transfer
    from .render import parse_size

    if args.frames < 1:
        raise PrtbakeError(f"--frames must be >= 1, got {args.frames}")
    if args.gt_samples != 0 and (args.gt_samples < 4 or args.gt_samples % 2):
        raise PrtbakeError(f"--gt-samples must be 0 (skip) or an even integer >= 4, got {args.gt_samples}")
    if args.workers is not None and args.workers < 1:
        raise PrtbakeError(f"--workers must be >= 1, got {args.workers}")
    w, h = parse_size(args.size)
    scene = load_scene(_scene_path(args.scene))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    say = (lambda *a: None) if args.quiet else (lambda *a: print(*a, file=sys.stderr, flush=True))
    t0 = time.perf_counter()
    b = scene.bake
    say(f"bake, relight, render {scene.name}: {scene.mesh.name}, {b['mode']}, {b['bands']} bands, "
        f"{b['samples']} samples; {args.frames} rotations of the probe at {w}x{h}")
    yaws = [360.0 * k / args.frames for k in range(args.frames)]
    sr = render_scene(scene, rotations=[(y, 0.0, 0.0) for y in yaws], size=(w, h), workers=args.workers,
                      progress=not args.quiet, split=not args.no_split)
    if sr.light_split is not None:
        say(sr.light_split.message)
    mesh, result, lighting = sr.mesh, sr.transfer, sr.lighting
    written = [save_transfer(out / "transfer.npz", result)]
    exposure, method = scene.camera["exposure"], scene.camera["tonemap"]
    labels = []
    for k, img in enumerate(sr.images):
        stem = f"frame{k:02d}_yaw{yaws[k]:03.0f}"
        written.append(write_exr(out / f"{stem}.exr", img))
        written.append(write_png(out / f"{stem}.png", img, exposure=exposure, method=method))
        labels.append(f"yaw {yaws[k]:.0f} deg")
    sheet = contact_sheet(sr.images, labels, columns=min(4, args.frames), exposure=exposure, method=method)
    written.append(write_png(out / "contact_sheet.png", sheet))

    gt_line = None
    if args.gt_samples and lighting.image is not None:
        from ..pixeltruth import relative_rmse

        say(f"ground truth (no SH): {args.gt_samples} samples per pixel, frame 0")
        truth = pixel_truth(sr, samples=args.gt_samples, seed=b["seed"], progress=not args.quiet)
        written.append(write_exr(out / "frame00_ground_truth.exr", truth.image))
        written.append(write_png(out / "frame00_ground_truth.png", truth.image, exposure=exposure, method=method))
        light = "direct light" if not truth.bounces else f"{truth.bounces} diffuse bounces"
        how = "SH relighting" if sr.light_split is None or not sr.light_split.lights else "SH + sun relighting"
        gt_line = (f"{how} ({result.n_bands} bands) vs per-pixel ground truth ({args.gt_samples} "
                   f"samples/pixel, {light}, no SH): relative RMSE of luminance "
                   f"{100 * relative_rmse(sr.images[0], truth):.1f}% (the truth's own noise taken out)")
        if how != "SH relighting":  # the same frame with SH alone, for comparison
            from ..pipeline import render_view
            from ..relight import relight

            sh_img = render_view(sr, relight(result.transfer, lighting.coeffs, sr.rotations[0]))
            gt_line += f"; SH alone {100 * relative_rmse(sh_img, truth):.1f}%"
    else:
        say("ground-truth check skipped (analytic light, or --gt-samples 0)")
    total = time.perf_counter() - t0

    tm = sr.timings
    print(f"prtbake demo: scene {scene.name!r} ({scene.description})")
    print(f"  {mesh.n_vertices} vertices, {len(mesh.faces)} triangles; bake {tm['bake']:.1f} s, "
          f"relight of {args.frames} rotations {1e3 * tm['relight']:.1f} ms, total {total:.1f} s")
    if gt_line:
        print("  " + gt_line)
    print("wrote:")
    for p in written:
        print(f"  {p}")
    # commands that run as printed in the shell the demo was started from: the demo's own invocation, quoted
    prefix = command_prefix()
    t = str(out / "transfer.npz")
    light = ["--probe", probe_spec(scene)] + (["--window", scene.probe["window"]]
                                              if scene.probe["window"] != "none" else [])

    def cmd(*words, note=""):
        print("  " + shlex.join(prefix + [str(x) for x in words]) + (f"   # {note}" if note else ""))

    print("next:")
    cmd("view", t, *light, "--exposure", f"{exposure:g}", note="relight it live in the browser: drag to turn the light")
    cmd("relight", t, *light, "--rotate", "45,0,0", "-o", out / "radiance.npz", "--ply", out / "radiance.ply")
    cmd("render", t, *light, "--rotate", "90,20,0", "--exposure", f"{exposure:g}", "-o", out / "view.png")
    if lighting.image is not None:
        cmd("render", t, *light, "--rotate", "90,20,0", "--exposure", f"{exposure:g}", "--ground-truth",
            "-o", out / "view_truth.png", note="the same view without SH: Monte Carlo at every pixel")
    if scene.probe["file"]:
        cmd("probe", probe_spec(scene), "--bands", result.n_bands)
    cmd("regress", note="re-render every bundled scene against its golden images")
    return 0

