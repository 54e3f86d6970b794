"""The surface as the third dimension of error: per-pixel error against vertex count and bake time.

For each scene one per-pixel ground truth (:func:`prtbake.pixeltruth.pixel_ground_truth`,
on the input mesh: every variant below covers the same surface, so one truth
serves them all) is compared with the relit render of

* the input mesh as the file has it,
* uniform midpoint subdivision ×4, ×16 (and ×64 where ``--max-level 3``)
  triangles (:func:`prtbake.refine.subdivide`, baked like the input),
* adaptive refinement (:func:`prtbake.refine.refine_bake` with the probe's
  light, i.e. ``bake --refine auto --probe``) at each of ``--tols``, with a
  budget of ``--budget`` × the input's vertices; ``--weights edge,area``
  also runs each tolerance with the area-weighted miss (variant
  ``adaptive-area``, :data:`prtbake.refine.REFINE_WEIGHTS`).

The figure is :func:`prtbake.pixeltruth.relative_rmse` with the truth's own
noise taken out.  Beside it, per scene, the *band limit*: the PRT render of
the input mesh against the per-vertex ground truth
(:func:`prtbake.groundtruth.ground_truth_radiance` at the vertices, rendered
through the same interpolation), the error that no refinement of the
surface removes.  Bake times are wall seconds of the whole bake (all
passes), measured in the same run, on whatever else the machine runs.

``--quick`` runs a box standing on a floor of two triangles
(:func:`box_on_floor`, the Cornell box's missing contact shadow in
miniature) at small settings, for the test suite.

Writes ``surface.csv``, ``surface.png`` and ``surface.md`` into ``--out``
(``--figure PATH`` also writes a side-by-side image: input, refined, truth,
of the first scene).
"""

from __future__ import annotations

import csv
import io
import time
from pathlib import Path

import numpy as np

from ..errors import PrtbakeError
from ..io import atomic_output

NAME = "surface"
HELP = "per-pixel error against vertex count and bake time: input mesh, uniform subdivision, adaptive refinement"

HEADER = ("scene", "variant", "level_or_tol", "vertices", "faces", "bake_seconds", "rel_rmse", "band_limit",
          "truth_noise", "refine_stopped", "refine_passes")

#: data/meshes and data/probes of the shared data folder (repository's ../shared/data)
DATA = Path(__file__).resolve().parents[3] / "shared" / "data"


def _data() -> Path:
    for p in (DATA, Path("/work/shared/data")):
        if p.is_dir():
            return p
    return DATA


def _scenes():
    d = _data()
    grace = d / "probes" / "grace_latlong.exr"
    repo = Path(__file__).resolve().parents[2] / "scenes"
    return {
        "truck": dict(mesh=d / "meshes" / "gltf" / "CesiumMilkTruck.glb", probe=grace, bands=8, window="none"),
        # looking in through the open front, where the probe's light enters
        "cornell": dict(mesh=d / "meshes" / "cornell_box_mcguire" / "CornellBox-Original.obj", probe=grace, bands=8,
                        window="none", direction=(0.0, 0.25, 1.0)),
        "duck": dict(mesh=d / "meshes" / "gltf" / "Duck.glb", probe=grace, bands=8, window="none"),
        "spot": dict(mesh=d / "meshes" / "spot" / "spot_triangulated.obj", probe=grace, bands=8, window="none"),
        # the scene's own probe, window and camera, at the 12 bands the surface's share was measured at; the sun
        # relit through visibility maps, as `demo` relights it (its limit in SH alone is the sun's band limit)
        "demo": dict(scene=repo / "sphere.toml", bands=12, split=True),
    }


def add_arguments(p):
    p.add_argument("--scenes", nargs="*", default=None, metavar="NAME",
                   help="truck cornell duck spot demo (default: all whose data exist)")
    p.add_argument("--tols", default="0.8,0.4,0.2,0.1,0.05",
                   help="adaptive tolerances, relit relative (default 0.8,0.4,0.2,0.1,0.05)")
    p.add_argument("--samples", type=int, default=1024, help="bake samples per vertex (default 1024)")
    p.add_argument("--gt-samples", type=int, default=512, help="ground-truth samples per pixel (default 512)")
    p.add_argument("--max-level", type=int, default=3, help="uniform subdivision levels, x4 each (default 3: x64)")
    p.add_argument("--max-uniform-vertices", type=int, default=150_000,
                   help="skip uniform levels whose estimated vertex count exceeds this (default 150000)")
    p.add_argument("--budget", type=float, default=10.0, help="adaptive vertex budget, x the input's (default 10)")
    p.add_argument("--weights", default="edge",
                   help="adaptive miss weightings to run, comma-separated: edge, area (default edge)")
    p.add_argument("--size", default="160x120", help="image size (default 160x120)")
    p.add_argument("--figure", default=None, help="also write a side-by-side PNG (input, refined, truth) here")
    p.add_argument("--workers", type=int, default=None)


# ----------------------------------------------------------------------------
# scenes
# ----------------------------------------------------------------------------
def box_on_floor(floor_half: float = 2.0, box_half: float = 0.4, height: float = 0.8):
    """A floor quad of 2 triangles (y = 0, facing +y) under a closed box (24 vertices, flat normals).

    >>> m = box_on_floor()
    >>> m.n_vertices, len(m.faces)
    (28, 14)
    """
    from ..mesh import Mesh

    fv = np.array([[-1, 0, -1], [1, 0, -1], [1, 0, 1], [-1, 0, 1]], float) * [floor_half, 1, floor_half]
    verts, faces, norms = [fv], [np.array([[0, 2, 1], [0, 3, 2]])], [np.tile([0.0, 1.0, 0.0], (4, 1))]
    off = 4
    ext = np.array([box_half, height / 2, box_half])
    for axis in range(3):
        for sign in (-1.0, 1.0):
            n = np.zeros(3)
            n[axis] = sign
            u = np.zeros(3)
            u[(axis + 1) % 3] = 1.0
            w = np.cross(n, u)
            c = np.array([0.0, height / 2, 0.0]) + n * ext
            verts.append(np.array([c + (-u - w) * ext, c + (u - w) * ext, c + (u + w) * ext, c + (-u + w) * ext]))
            norms.append(np.tile(n, (4, 1)))
            faces.append(np.array([[0, 1, 2], [0, 2, 3]]) + off)
            off += 4
    return Mesh.from_arrays(np.concatenate(verts), np.concatenate(faces), np.concatenate(norms), source="box_on_floor")


def _load(name: str, spec: dict):
    """(mesh, Lighting, camera settings, bands) of a scene; a scene file's probe window goes into ``spec``."""
    from ..mesh import load_mesh
    from ..scenes import load_lighting, load_scene, resolve_probe

    if name == "box":
        mesh = box_on_floor()
        light = resolve_probe("procedural:sky", n_bands=spec["bands"], up="y", window="none", height=64)
        return mesh, light, {}, spec["bands"]
    if "scene" in spec:
        sc = load_scene(spec["scene"])
        mesh = load_mesh(sc.mesh, up=sc.up)
        bands = spec.get("bands") or (sc.bake["bands"] if isinstance(sc.bake["bands"], int) else 8)
        cam = {k: sc.camera[k] for k in ("eye", "target", "direction", "fov")}
        spec.setdefault("window", sc.probe["window"])
        return mesh, load_lighting(sc, bands), cam, bands
    mesh = load_mesh(spec["mesh"])
    light = resolve_probe(str(spec["probe"]), n_bands=spec["bands"], window=spec["window"])
    return mesh, light, {"direction": spec.get("direction")}, spec["bands"]


# ----------------------------------------------------------------------------
# measuring
# ----------------------------------------------------------------------------
def render_transfer(tf, light, cam, window: str = "none"):
    """(H, W, 3) image of transfer file ``tf`` relit by ``light`` (a Lighting) through camera ``cam``.

    A transfer with visibility maps relights as ``render`` does: the probe's
    compact lights split out of SH and seen through the maps
    (:func:`prtbake.sunlight.relight_split`, ``window`` on the SH residual);
    otherwise SH alone.  A texture
    bake's albedo is sampled per pixel.
    """
    from ..raycast import RayScene
    from ..relight import relight
    from ..render import render

    if tf.visibility is not None:
        from ..sunlight import relight_split

        rad = relight_split(tf, light, window=window)[0]
    else:
        rad = relight(np.asarray(tf.transfer, dtype=np.float64), light.coeffs, on_mismatch="ignore")
    tex = tf.texturing if getattr(tf, "textured", False) else None
    return render(RayScene(tf.vertices, tf.faces), tf.faces, rad, cam, **({"texturing": tex} if tex else {}))


def measure_scene(name, spec, *, tols, samples, gt_samples, max_level, budget, size, workers, max_uniform=150_000,
                  weights=("edge",), log=print):
    """Rows of :data:`HEADER` for one scene, and the images (input, best adaptive, truth)."""
    from ..bake import bake, ray_origin_dirs
    from ..groundtruth import LUMINANCE, ground_truth_radiance
    from ..pixeltruth import pixel_ground_truth, relative_rmse
    from ..raycast import RayScene
    from ..refine import refine_bake, subdivide
    from ..render import frame_mesh, render

    spec = dict(spec)
    mesh, light, camkw, bands = _load(name, spec)
    window = spec.get("window", "none") if spec.get("split") else "none"
    w, h = size
    cam = frame_mesh(mesh.vertices, up=mesh.up, width=w, height=h, **{k: v for k, v in camkw.items() if v is not None})
    scene = RayScene(mesh.vertices, mesh.faces)
    t0 = time.perf_counter()
    truth = pixel_ground_truth(scene, mesh.vertices, mesh.faces, mesh.normals, mesh.albedo, light.image, cam,
                               up=mesh.up, samples=gt_samples, seed=1, workers=workers)
    m = truth.mask
    noise = truth.relative_noise
    log(f"[{name}] truth {w}x{h} at {gt_samples} samples in {time.perf_counter() - t0:.1f} s "
        f"(noise {noise:.3f} of RMS)")
    kw = dict(n_bands=bands, samples=samples, workers=workers, seed=0)
    if spec.get("split"):
        kw["visibility"] = "auto"
    rows, images = [], {}

    def add(variant, level, tf, seconds, stopped="", passes=""):
        img = render_transfer(tf, light, cam, window)
        e = relative_rmse(img, truth)
        rows.append([name, variant, level, int(len(tf.vertices)), int(len(tf.faces)), seconds, e, band_limit,
                     noise, stopped, passes])
        log(f"[{name}] {variant} {level}: {len(tf.vertices)} vertices, {seconds:.2f} s, per-pixel error {e:.4f}")
        return img

    t = time.perf_counter()
    tf_in = bake(mesh, **kw)
    t_in = time.perf_counter() - t
    # band limit: the same bake against the per-vertex truth, interpolated through the same render
    gt_v = ground_truth_radiance(scene, mesh.vertices, mesh.normals, mesh.albedo, light.image, up=mesh.up,
                                 samples=max(gt_samples, 64), rng=2, workers=workers,
                                 origin_dirs=ray_origin_dirs(mesh))
    img_vt = render(scene, mesh.faces, gt_v, cam)
    yv = img_vt[m] @ LUMINANCE
    yp = render_transfer(tf_in, light, cam, window)[m] @ LUMINANCE
    band_limit = float(np.sqrt(np.mean((yp - yv) ** 2) / np.mean(yv ** 2)))
    images["input"] = add("input", 0, tf_in, t_in)
    for level in range(1, max_level + 1):
        if mesh.n_vertices * 4 ** level > max_uniform:
            log(f"[{name}] uniform x{4 ** level} skipped: about {mesh.n_vertices * 4 ** level} vertices")
            break
        sub = subdivide(mesh, level)
        t = time.perf_counter()
        tf = bake(sub, **kw)
        add("uniform", 4 ** level, tf, time.perf_counter() - t)
    best = None
    for weight in weights:
        for tol in tols:
            t = time.perf_counter()
            tf = refine_bake(mesh, tol=tol, max_vertices=int(budget * mesh.n_vertices), lighting=light, bake_kwargs=kw,
                             weight=weight)
            img = add("adaptive" if weight == "edge" else f"adaptive-{weight}", tol, tf, time.perf_counter() - t,
                      tf.meta["refine"]["stopped"], tf.meta["refine"]["passes"])
            if weight == weights[0]:
                best = img
    images["refined"] = best
    images["truth"] = truth.image
    return rows, images


# ----------------------------------------------------------------------------
# output
# ----------------------------------------------------------------------------
def _write_csv(path, rows):
    buf = io.StringIO()
    wr = csv.writer(buf, lineterminator="\n")
    wr.writerow(HEADER)
    for r in rows:
        wr.writerow([f"{x:.6g}" if isinstance(x, float) else x for x in r])
    with atomic_output(Path(path)) as tmp:
        Path(tmp).write_text(buf.getvalue())


def _write_text(path, text):
    with atomic_output(Path(path)) as tmp:
        Path(tmp).write_text(text)


def _pyplot():
    try:
        import matplotlib
    except ImportError as exc:
        raise PrtbakeError("study surface needs matplotlib for its chart: pip install 'prtbake[study]'") from exc
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path, dpi=90):
    with atomic_output(Path(path)) as tmp:
        fig.savefig(tmp, dpi=dpi, format="png")


def plot(rows, path):
    plt = _pyplot()
    scenes = list(dict.fromkeys(r[0] for r in rows))
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for i, s in enumerate(scenes):
        col = f"C{i}"
        for variant, marker, ls in (("uniform", "s", "--"), ("adaptive", "o", "-"), ("adaptive-area", "^", "-.")):
            rs = [r for r in rows if r[0] == s and r[1] in ("input", variant)]
            if len(rs) < 2:
                continue
            rs.sort(key=lambda r: r[3])
            for ax, x in ((axes[0], 3), (axes[1], 5)):
                ax.plot([r[x] for r in rs], [r[6] for r in rs], ls, marker=marker, color=col,
                        label=f"{s} {variant}" if ax is axes[0] else None, ms=4)
        bl = [r for r in rows if r[0] == s][0][7]
        for ax in axes:
            ax.axhline(bl, color=col, lw=0.6, ls=":")
    for ax, xl in ((axes[0], "vertices"), (axes[1], "bake seconds (wall, 2 cores)")):
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel(xl)
        ax.set_ylabel("per-pixel relative RMSE (truth's noise removed)")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle("input mesh (first point), uniform subdivision (dashed), adaptive refinement (solid; "
                 "area-weighted dash-dot); dotted: band limit", fontsize=9)
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)


def side_by_side(images, path, exposure: float = 0.0):
    """A PNG of input | refined | truth, tonemapped alike (sRGB of a clipped linear image)."""
    from PIL import Image

    tiles = [np.asarray(images[k], dtype=np.float64) for k in ("input", "refined", "truth")]
    ref = float(np.percentile(tiles[2][tiles[2].sum(axis=2) > 0].ravel(), 99)) or 1.0
    out = []
    for t in tiles:
        x = np.clip(t * (2.0 ** exposure) / ref, 0, 1)
        x = np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055)
        out.append((x * 255 + 0.5).astype(np.uint8))
    gap = np.full((out[0].shape[0], 4, 3), 255, np.uint8)
    img = np.concatenate([out[0], gap, out[1], gap, out[2]], axis=1)
    with atomic_output(Path(path)) as tmp:
        Image.fromarray(img).save(tmp, format="PNG", optimize=True)


def summarise(rows, seconds):
    lines = ["# study surface", "", f"Run time {seconds:.0f} s.", "",
             "| scene | variant | level / tol | vertices | bake s | per-pixel error | band limit | truth noise |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r[0]} | {r[1]} | {r[2]} | {r[3]} | {r[5]:.2f} | {r[6]:.4f} | {r[7]:.4f} | {r[8]:.4f} |")
    return "\n".join(lines) + "\n"


def _check_trends(rows) -> None:
    """The quick run's trends: finer uniform subdivision and every adaptive run beat the input mesh."""
    err = {(r[1], r[2]): r[6] for r in rows}
    base = err[("input", 0)]
    uniform = [err[k] for k in sorted(k for k in err if k[0] == "uniform")]
    adaptive = [e for k, e in err.items() if k[0] == "adaptive"]
    if not (uniform[-1] < base and all(e < base for e in adaptive)):
        raise PrtbakeError(f"study surface --quick: the per-pixel error did not fall (input {base:.4f}, uniform "
                           f"{', '.join(f'{e:.4f}' for e in uniform)}, adaptive {', '.join(f'{e:.4f}' for e in adaptive)})")


def run(args) -> int:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    try:
        w, h = (int(x) for x in str(args.size).lower().split("x"))
    except ValueError:
        raise PrtbakeError(f"--size must look like WxH, got {args.size!r}") from None
    try:
        tols = [float(x) for x in str(args.tols).split(",")]
    except ValueError:
        raise PrtbakeError(f"--tols must be comma-separated numbers, got {args.tols!r}") from None
    if not tols or not all(t > 0 for t in tols):
        raise PrtbakeError(f"--tols must be positive, got {args.tols!r}")
    from ..refine import REFINE_WEIGHTS

    weights = tuple(w.strip() for w in str(args.weights).split(","))
    if not weights or any(w not in REFINE_WEIGHTS for w in weights):
        raise PrtbakeError(f"--weights must be a comma-separated list of {', '.join(REFINE_WEIGHTS)}, "
                           f"got {args.weights!r}")
    t0 = time.perf_counter()
    if args.quick:
        scenes = {"box": dict(bands=4)}
        settings = dict(tols=[0.3, 0.1], samples=64, gt_samples=32, max_level=2, budget=20.0, size=(64, 48))
    else:
        known = _scenes()
        names = args.scenes or list(known)
        unknown = [n for n in names if n not in known]
        if unknown:
            raise PrtbakeError(f"--scenes: unknown {', '.join(unknown)} (known: {', '.join(known)})")
        scenes = {n: known[n] for n in names
                  if Path(known[n].get("mesh", known[n].get("scene"))).exists()}
        if not scenes:
            raise PrtbakeError(f"none of the scenes' data exist (looked in {_data()})")
        settings = dict(tols=tols, samples=args.samples, gt_samples=args.gt_samples, max_level=args.max_level,
                        budget=args.budget, size=(w, h), max_uniform=args.max_uniform_vertices, weights=weights)
    rows, first = [], None
    for name, spec in scenes.items():
        r, images = measure_scene(name, spec, workers=args.workers, **settings)
        rows += r
        first = first or images
        _write_csv(out / "surface.csv", rows)  # after each scene: a long run keeps what it measured
    if args.quick:
        _check_trends(rows)
    plot(rows, out / "surface.png")
    _write_text(out / "surface.md", summarise(rows, time.perf_counter() - t0))
    if args.figure:
        side_by_side(first, args.figure)
    print(f"wrote {out / 'surface.csv'}, {out / 'surface.png'}, {out / 'surface.md'}")
    return 0
