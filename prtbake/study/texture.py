"""Textured albedo per pixel against the per-vertex albedo, each against its own per-pixel truth.

For each textured scene (the CesiumMilkTruck and the Duck with their glTF
textures, Spot with its PNG) under the Grace probe, at the bands and
samples of ``study surface``:

* **vertex**: the bake as before (``albedo="vertex"``: the texture sampled at
  the vertices and folded in), rendered by interpolating the vertices'
  radiance, against the per-pixel truth with the interpolated vertex albedo
  — the figure ``study surface`` reports for the input mesh (band limit and
  surface error together);
* **texture**: ``bake(albedo="texture")`` rendered with the texture sampled
  at every pixel, against the per-pixel truth with the texture albedo at
  every hit (:func:`prtbake.pixeltruth.pixel_ground_truth` with the
  texturing);
* **vertex vs textured truth**: the vertex route's render against the
  textured truth — what is lost when the texture is folded to the vertices;
* **constant albedo**: the same surface with no texture at all (albedo 1:
  the texture bake's own transfer, rendered without the texture, against
  the unit-albedo truth) — the band and surface error of the geometry
  alone, which no albedo weights.

The target is texture ≤ vertex: sampling the texture per pixel adds no error
beyond the band and surface errors the untextured route already has.  Each
figure is :func:`prtbake.pixeltruth.relative_rmse` with the truth's noise
taken out; the truth's own relative noise is in the table.

``--refine-tol T`` also refines each mesh adaptively (``bake --refine auto
--probe`` at tolerance T, a budget of ``--budget`` × the input's vertices),
once per route, and measures both refined renders against the same truths
(the refined mesh covers the input's surface, with the same albedo and
texture at every point): the texture route's target is then the refined
vertex route's error, the band and surface errors that remain.

``--quick`` runs a box on a floor with a procedural checker texture at small
settings (for the test suite).  Writes ``texture.csv``, ``texture.png`` (the
four errors per scene) and ``texture.md`` into ``--out``; ``--figure PATH``
writes render | truth of the first scene (tone-mapped alike) as a PNG.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from ..errors import PrtbakeError
from ..io import atomic_output
from .kit import finish_figure, pyplot, write_csv, write_text

NAME = "texture"
HELP = "textured albedo per pixel vs per vertex, each against its own per-pixel truth (truck, Duck, Spot)"

HEADER = ("scene", "vertices", "bands", "samples", "gt_samples", "err_vertex", "err_texture",
          "err_vertex_vs_textured_truth", "truth_noise_vertex", "truth_noise_texture", "bake_s_vertex",
          "bake_s_texture", "err_constant_albedo", "refine_tol", "refined_vertices_vertex",
          "refined_vertices_texture", "err_vertex_refined", "err_texture_refined")


def add_arguments(p):
    p.add_argument("--scenes", nargs="*", default=None, metavar="NAME", help="truck duck spot (default: all)")
    p.add_argument("--bands", type=int, default=8, help="bands (default 8, as study surface)")
    p.add_argument("--samples", type=int, default=1024, help="bake samples per vertex (default 1024)")
    p.add_argument("--gt-samples", type=int, default=512, help="ground-truth samples per pixel (default 512)")
    p.add_argument("--size", default="160x120", help="image size of the measurement (default 160x120)")
    p.add_argument("--figure", default=None, help="also write render | truth of the first scene here (PNG)")
    p.add_argument("--figure-size", default="320x240", help="size of each half of --figure (default 320x240)")
    p.add_argument("--refine-tol", type=float, default=None, metavar="T",
                   help="also refine each mesh (bake --refine auto --probe, tolerance T) and measure both routes")
    p.add_argument("--budget", type=float, default=10.0, help="--refine-tol vertex budget, x the input's (default 10)")
    p.add_argument("--workers", type=int, default=None)


def _scenes():
    from .surface import _data

    d = _data()
    m = d / "meshes"
    return {
        "truck": dict(mesh=m / "gltf" / "CesiumMilkTruck.glb"),
        "duck": dict(mesh=m / "gltf" / "Duck.glb"),
        "spot": dict(mesh=m / "spot" / "spot_triangulated.obj", texture=m / "spot" / "spot_texture.png"),
    }


def checker_box():
    """The box on a floor of ``study surface`` with an 8×8 checker (sRGB 40 / 220) over the floor's
    two triangles and each box face: a texture far finer than the 28 vertices."""
    from ..mesh import Mesh
    from ..texture import Texture, Texturing
    from .surface import box_on_floor

    m = box_on_floor()
    v = m.vertices
    st = np.zeros((m.n_vertices, 2))
    corners = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    for q in range(m.n_vertices // 4):
        st[4 * q: 4 * q + 4] = corners * (2.0 if q == 0 else 1.0)
    yy, xx = np.mgrid[0:8, 0:8]
    img = np.where(((xx + yy) % 2 == 0)[..., None], 220, 40).astype(np.uint8).repeat(3, axis=2)
    tx = Texturing(st, np.zeros(m.n_vertices, np.int64), np.ones((m.n_vertices, 3)), [Texture(img)])
    return Mesh.from_arrays(v, m.faces, m.normals, texturing=tx, source="checker box")


def _render(tf, light, cam, scene, textured):
    from ..relight import relight
    from ..render import render

    rad = relight(np.asarray(tf.transfer, dtype=np.float64), light.coeffs, on_mismatch="ignore")
    return render(scene, tf.faces, rad, cam, texturing=tf.texturing if textured else None)


def measure_scene(name, mesh, light, *, bands, samples, gt_samples, size, workers, log=print, refine_tol=None,
                  budget=10.0):
    """One row of :data:`HEADER` and the images (texture render, textured truth)."""
    from ..bake import bake
    from ..pixeltruth import pixel_ground_truth, relative_rmse
    from ..raycast import RayScene
    from ..render import frame_mesh

    w, h = size
    cam = frame_mesh(mesh.vertices, up=mesh.up, width=w, height=h)
    scene = RayScene(mesh.vertices, mesh.faces)
    kw = dict(n_bands=bands, samples=samples, workers=workers, seed=0)
    t = time.perf_counter()
    tf_v = bake(mesh, **kw)
    t_v = time.perf_counter() - t
    t = time.perf_counter()
    tf_t = bake(mesh, albedo="texture", **kw)
    t_t = time.perf_counter() - t
    gt = dict(up=mesh.up, samples=gt_samples, seed=1, workers=workers)
    truth_v = pixel_ground_truth(scene, mesh.vertices, mesh.faces, mesh.normals, mesh.albedo, light.image, cam, **gt)
    truth_t = pixel_ground_truth(scene, mesh.vertices, mesh.faces, mesh.normals, mesh.albedo, light.image, cam,
                                 texturing=mesh.texturing, **gt)
    ones = np.ones((mesh.n_vertices, 3))
    truth_1 = pixel_ground_truth(scene, mesh.vertices, mesh.faces, mesh.normals, ones, light.image, cam, **gt)
    img_v = _render(tf_v, light, cam, scene, False)
    img_t = _render(tf_t, light, cam, scene, True)
    e_v, e_t = relative_rmse(img_v, truth_v), relative_rmse(img_t, truth_t)
    e_x = relative_rmse(img_v, truth_t)
    e_1 = relative_rmse(_render(tf_t, light, cam, scene, False), truth_1)
    log(f"[{name}] {mesh.n_vertices} vertices: vertex route {e_v:.4f}, texture route {e_t:.4f}, "
        f"vertex route vs textured truth {e_x:.4f}, constant albedo {e_1:.4f} "
        f"(truth noise {truth_t.relative_noise:.4f})")
    row = [name, mesh.n_vertices, bands, samples, gt_samples, e_v, e_t, e_x, truth_v.relative_noise,
           truth_t.relative_noise, t_v, t_t, e_1]
    if refine_tol is None:
        row += ["", "", "", "", ""]
    else:
        from ..refine import refine_bake

        cap = int(budget * mesh.n_vertices)
        rv = refine_bake(mesh, tol=refine_tol, max_vertices=cap, lighting=light, bake_kwargs=kw)
        rt = refine_bake(mesh, tol=refine_tol, max_vertices=cap, lighting=light, bake_kwargs=dict(kw, albedo="texture"))
        # the truths stay the input mesh's: the refined one covers the same surface with the same albedo
        e_rv = relative_rmse(_render(rv, light, cam, RayScene(rv.vertices, rv.faces), False), truth_v)
        e_rt = relative_rmse(_render(rt, light, cam, RayScene(rt.vertices, rt.faces), True), truth_t)
        log(f"[{name}] refined at --tol {refine_tol:g}: vertex route {e_rv:.4f} ({len(rv.vertices)} vertices), "
            f"texture route {e_rt:.4f} ({len(rt.vertices)} vertices)")
        row += [float(refine_tol), len(rv.vertices), len(rt.vertices), e_rv, e_rt]
    return row, {"render": img_t, "truth": truth_t.image, "mesh": mesh, "light": light, "tf": tf_t}


def figure(mesh, tf, light, path, size, gt_samples, workers):
    """A PNG of the texture render | its per-pixel truth at ``size`` each, tone-mapped alike."""
    from PIL import Image

    from ..pixeltruth import pixel_ground_truth
    from ..raycast import RayScene
    from ..render import frame_mesh

    w, h = size
    cam = frame_mesh(mesh.vertices, up=mesh.up, width=w, height=h)
    scene = RayScene(mesh.vertices, mesh.faces)
    img = _render(tf, light, cam, scene, True)
    truth = pixel_ground_truth(scene, mesh.vertices, mesh.faces, mesh.normals, mesh.albedo, light.image, cam,
                               up=mesh.up, samples=gt_samples, seed=1, workers=workers, texturing=mesh.texturing)
    tiles = [np.asarray(img, np.float64), np.asarray(truth.image, np.float64)]
    ref = float(np.percentile(tiles[1][truth.mask].ravel(), 99)) or 1.0
    out = []
    for t in tiles:
        x = np.clip(t / ref, 0, 1)
        x = np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055)
        out.append((x * 255 + 0.5).astype(np.uint8))
    gap = np.full((h, 4, 3), 255, np.uint8)
    with atomic_output(Path(path)) as tmp:
        Image.fromarray(np.concatenate([out[0], gap, out[1]], axis=1)).save(tmp, format="PNG", optimize=True)


def _size(text, flag):
    try:
        w, h = (int(x) for x in str(text).lower().split("x"))
    except ValueError:
        raise PrtbakeError(f"{flag} must look like WxH, got {text!r}") from None
    if w < 1 or h < 1:
        raise PrtbakeError(f"{flag} must be at least 1x1, got {text!r}")
    return w, h


def plot(rows, path):
    """Bars per scene: the vertex and texture routes against their truths, the vertex route against the
    textured truth, and the constant-albedo band and surface error."""
    plt = pyplot(NAME)
    labels = ("vertex route", "texture route", "vertex route vs textured truth", "constant albedo")
    cols = (5, 6, 7, 12)
    fig, ax = plt.subplots(figsize=(6.4, 3.2))
    x = np.arange(len(rows))
    for j, (lab, c) in enumerate(zip(labels, cols)):
        ax.bar(x + (j - 1.5) * 0.2, [r[c] for r in rows], 0.2, label=lab, color=f"C{j}")
    ax.set_xticks(x, [r[0] for r in rows])
    ax.set_ylabel("per-pixel relative RMSE")
    ax.set_yscale("log")
    ax.legend(fontsize=7)
    finish_figure(fig, path, "textured albedo per pixel: error against each route's per-pixel truth")


def summarise(rows, seconds, quick):
    lines = ["# study texture", "", f"Run time {seconds:.0f} s{' (quick)' if quick else ''}.", "",
             "| scene | vertices | bands | vertex route | texture route | vertex route vs textured truth | "
             "constant albedo | truth noise | bake s (vertex / texture) |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r[0]} | {r[1]} | {r[2]} | {r[5]:.4f} | {r[6]:.4f} | {r[7]:.4f} | {r[12]:.4f} | "
                     f"{r[9]:.4f} | {r[10]:.2f} / {r[11]:.2f} |")
    refined = [r for r in rows if r[13] != ""]
    if refined:
        lines += ["", "Refined adaptively (`bake --refine auto --probe`), against the same truths:", "",
                  "| scene | tol | vertices (vertex / texture route) | vertex route | texture route |",
                  "|---|---|---|---|---|"]
        for r in refined:
            lines.append(f"| {r[0]} | {r[13]:g} | {r[14]} / {r[15]} | {r[16]:.4f} | {r[17]:.4f} |")
    return "\n".join(lines) + "\n"


def run(args) -> int:
    from ..mesh import load_mesh
    from ..scenes import resolve_probe
    from .surface import _data

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    pyplot(NAME)  # a missing matplotlib costs nothing
    size = _size(args.size, "--size")
    t0 = time.perf_counter()
    if args.quick:
        scenes = {"checker box": checker_box}
        bands, samples, gt_samples, size = 4, 64, 32, (64, 48)
    else:
        known = _scenes()
        bad = sorted(set(args.scenes or ()) - set(known))
        if bad:
            raise PrtbakeError(f"--scenes: unknown {', '.join(bad)} (known: {', '.join(known)})")
        scenes = {n: (lambda s=known[n]: load_mesh(s["mesh"], texture=s.get("texture")))
                  for n in (args.scenes or known) if known[n]["mesh"].exists()}
        if not scenes:
            raise PrtbakeError(f"none of the scenes' data exist (looked in {_data()})")
        bands, samples, gt_samples = args.bands, args.samples, args.gt_samples
    grace = _data() / "probes" / "grace_latlong.exr"
    probe = str(grace) if grace.exists() and not args.quick else "procedural:sky"
    rows, first = [], None
    for name, make in scenes.items():
        mesh = make()
        light = resolve_probe(probe, n_bands=bands, up=mesh.up, window="none", height=64 if args.quick else None)
        row, images = measure_scene(name, mesh, light, bands=bands, samples=samples, gt_samples=gt_samples,
                                    size=size, workers=args.workers, refine_tol=args.refine_tol, budget=args.budget)
        rows.append(row)
        first = first or images
    write_csv(out / "texture.csv", HEADER, rows)
    plot(rows, out / "texture.png")
    write_text(out / "texture.md", summarise(rows, time.perf_counter() - t0, args.quick))
    if args.quick:
        r = rows[0]
        if not r[6] < r[7]:  # the checker is far finer than the vertices: only the texture route sees it
            raise PrtbakeError(f"study texture --quick: the texture route ({r[6]:.4f}) did not beat the vertex "
                               f"route against the textured truth ({r[7]:.4f})")
    if args.figure:
        figure(first["mesh"], first["tf"], first["light"], args.figure, _size(args.figure_size, "--figure-size"),
               gt_samples, args.workers)
    print(f"wrote {out / 'texture.csv'}, {out / 'texture.png'}, {out / 'texture.md'}"
          + (f", {args.figure}" if args.figure else ""))
    return 0
