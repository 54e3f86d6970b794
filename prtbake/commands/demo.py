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

import numpy as np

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
    p.add_argument("--gt-samples", type=int, default=512,
                   help="ground-truth samples per vertex for the SH-vs-ground-truth check (0: skip; default 512)")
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
    from tqdm import tqdm

    from ..image import contact_sheet, write_exr, write_png
    from ..io import write_bytes_atomic
    from ..raycast import RayScene
    from ..relight import relight, rotation_matrix
    from ..render import render
    from ..scenes import bake_scene, load_lighting, load_scene, probe_spec, scene_camera
    from ..transfer import save_transfer
    from .render import parse_size

    if args.frames < 1:
        raise PrtbakeError(f"--frames must be >= 1, got {args.frames}")
    if args.gt_samples < 0 or args.gt_samples == 1:
        raise PrtbakeError(f"--gt-samples must be 0 (skip) or >= 2, got {args.gt_samples}")
    if args.workers is not None and args.workers < 1:
        raise PrtbakeError(f"--workers must be >= 1, got {args.workers}")
    w, h = parse_size(args.size)
    scene = load_scene(_scene_path(args.scene))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    say = (lambda *a: None) if args.quiet else (lambda *a: print(*a, file=sys.stderr, flush=True))
    t0 = time.perf_counter()
    b = scene.bake
    say(f"[1/4] baking {scene.name}: {scene.mesh.name}, {b['mode']}, {b['bands']} bands, {b['samples']} samples")
    mesh, result = bake_scene(scene, workers=args.workers, progress=not args.quiet)
    t_bake = time.perf_counter() - t0
    written = [save_transfer(out / "transfer.npz", result)]

    say(f"[2/4] relighting {mesh.n_vertices} vertices under {args.frames} rotations of the probe")
    lighting = load_lighting(scene, n_bands=result.n_bands)
    yaws = [360.0 * k / args.frames for k in range(args.frames)]
    Rs = np.stack([rotation_matrix(y, 0.0, 0.0) for y in yaws])
    t1 = time.perf_counter()
    rad = relight(result.transfer, lighting.coeffs, Rs)  # (K, v, 3): one batched call
    t_relight = time.perf_counter() - t1

    say(f"[3/4] rendering {args.frames} frames at {w}x{h}")
    rs = RayScene(mesh.vertices, mesh.faces)
    scene.camera["size"] = [w, h]
    cam = scene_camera(scene, mesh.vertices)
    exposure, method = scene.camera["exposure"], scene.camera["tonemap"]
    images, labels = [], []
    for k in tqdm(range(args.frames), desc="frames", unit="frame", disable=args.quiet, file=sys.stderr):
        img = render(rs, mesh.faces, rad[k], cam, lighting.background(Rs[k]))
        stem = f"frame{k:02d}_yaw{yaws[k]:03.0f}"
        written.append(write_exr(out / f"{stem}.exr", img))
        written.append(write_png(out / f"{stem}.png", img, exposure=exposure, method=method))
        images.append(img)
        labels.append(f"yaw {yaws[k]:.0f} deg")
    from PIL import Image

    sheet = contact_sheet(images, labels, columns=min(4, args.frames), exposure=exposure, method=method)
    import io as _io

    buf = _io.BytesIO()
    Image.fromarray(sheet).save(buf, format="PNG")
    write_bytes_atomic(out / "contact_sheet.png", buf.getvalue())
    written.append(out / "contact_sheet.png")

    gt_line = None
    if args.gt_samples and lighting.image is not None and b["mode"] != "interreflected":
        from ..bake import ray_origin_dirs
        from ..groundtruth import ground_truth_radiance

        say(f"[4/4] ground truth (no SH): {args.gt_samples} probe/cosine samples per vertex, frame 0")
        bar = tqdm(total=mesh.n_vertices, desc="ground truth", unit="vertex", disable=args.quiet, file=sys.stderr)
        gt = ground_truth_radiance(rs, mesh.vertices, mesh.normals, mesh.albedo, lighting.image, up=scene.up,
                                   rotation=Rs[0], samples=args.gt_samples, rng=b["seed"], progress=bar.update,
                                   origin_dirs=ray_origin_dirs(mesh))
        bar.close()
        gimg = render(rs, mesh.faces, gt, cam, lighting.background(Rs[0]))
        written.append(write_exr(out / "frame00_ground_truth.exr", gimg))
        written.append(write_png(out / "frame00_ground_truth.png", gimg, exposure=exposure, method=method))
        err = float(np.sqrt(np.mean((rad[0] - gt) ** 2)) / np.sqrt(np.mean(gt**2)))
        gt_line = (f"SH relighting ({result.n_bands} bands) vs ground truth ({args.gt_samples} samples/vertex, "
                   f"direct light, no SH): per-vertex relative RMSE {100 * err:.1f}%")
    else:
        say("[4/4] ground-truth check skipped (analytic light, interreflected bake, or --gt-samples 0)")
    total = time.perf_counter() - t0

    print(f"prtbake demo: scene {scene.name!r} ({scene.description})")
    print(f"  {mesh.n_vertices} vertices, {len(mesh.faces)} triangles; bake {t_bake:.1f} s, "
          f"relight of {args.frames} rotations {1e3 * t_relight:.1f} ms, total {total:.1f} s")
    if gt_line:
        print("  " + gt_line)
    print("wrote:")
    for p in written:
        print(f"  {p}")
    probe = probe_spec(scene)
    t = out / "transfer.npz"
    print("next:")
    win = f" --window {scene.probe['window']}" if scene.probe["window"] != "none" else ""
    print(f"  prtbake view {t} --probe {probe}{win} --exposure {exposure:g}   "
          "# relight it live in the browser: drag to turn the light")
    print(f"  prtbake relight {t} --probe {probe}{win} --rotate 45,0,0 -o {out / 'radiance.npz'} "
          f"--ply {out / 'radiance.ply'}")
    print(f"  prtbake render {t} --probe {probe}{win} --rotate 90,20,0 --exposure {exposure:g} "
          f"-o {out / 'view.png'}")
    if scene.probe["file"]:
        print(f"  prtbake probe {probe} --bands {result.n_bands}")
    print("  prtbake regress        # re-render every bundled scene against its golden images")
    return 0
