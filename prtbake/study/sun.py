"""Compact lights out of SH: the demo scene's error and penumbra against the truth, and the failure regimes.

1. **Demo scene, sky probe** (``scenes/sphere.toml``: a sphere on a floor,
   shadowed, 6 bands, ``probes/sky.exr``).  Per-vertex exit radiance against
   the per-vertex ground truth (:func:`prtbake.groundtruth.ground_truth_radiance`
   on the probe's pixels, two seeds, its noise taken out in quadrature), for
   the scene's rotations: SH alone (no window, and the scene's Lanczos
   window), and SH + sun through the baked visibility maps
   (``bake --visibility auto``) and through ray-traced visibility
   (:class:`prtbake.sunlight.RayVisibility`, the relighting apart from the
   map's resolution).  Also the fraction of negative relit values (ringing).
2. **Penumbra width** across the sphere's shadow edge on the floor, along
   the line through the shadow's centre perpendicular to the sun's azimuth:
   the 10 %–90 % width of the sun's visible fraction, split (ray-traced
   visibility of the fitted disk at every point) against the truth (the
   probe's own sun pixels, sampled explicitly), at points, not vertices.
3. **Regimes** on a small sphere-on-floor (451 vertices): a sun at the
   zenith and at the horizon, two suns, a soft box inside and outside the
   compact radius, a probe with no compact light, the studio, and the real
   Stage probe where /work/shared/data is present; and a sun smaller than
   one map cell (maps of 8 … 90 cells a side).
4. The figure for the README: SH alone, SH + sun, and the per-pixel truth of
   the demo view, side by side.

Writes ``sun.csv``, ``sun.md``, ``sun_penumbra.png`` and ``sun_compare.png``
into ``--out``.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from .kit import pyplot, save_figure, write_csv, write_text

NAME = "sun"
HELP = "compact lights split out of SH: demo-scene error and penumbra vs the truth, and the failure regimes"

HEADER = ["part", "case", "variant", "value", "unit", "note"]


def add_arguments(p):
    p.add_argument("--truth-samples", type=int, default=4096,
                   help="per-vertex ground-truth samples (default 4096; --quick 256)")
    p.add_argument("--pixel-samples", type=int, default=64,
                   help="per-pixel truth samples of the comparison figure (default 64; 0 skips the figure)")


def _truth_error(rad, a, b):
    """Relative RMS error of ``rad`` against truth ``a``, the truth's own noise (from ``b``) taken out."""
    ms = float(np.mean(a ** 2))
    noise2 = float(np.mean((a - b) ** 2)) / 2
    return math.sqrt(max(float(np.mean((rad - a) ** 2)) - noise2, 0.0) / ms)


def _width(x, f, lo=0.1, hi=0.9):
    """Distance between where the profile f(x) (0 in shadow → 1 lit, any order) crosses lo and hi."""
    order = np.argsort(x)
    x, f = np.asarray(x)[order], np.asarray(f)[order]
    if f[0] > f[-1]:
        x, f = -x[::-1], f[::-1]
    g = np.maximum.accumulate(f)  # monotone envelope against the truth's noise

    def cross(level):
        k = int(np.argmax(g >= level))
        if k == 0:
            return float(x[0])
        t = (level - g[k - 1]) / max(g[k] - g[k - 1], 1e-300)
        return float(x[k - 1] + t * (x[k] - x[k - 1]))

    return abs(cross(hi) - cross(lo))


def demo_scene(truth_samples: int, quick: bool):
    """Part 1 and 2: rows and the data of the penumbra chart."""
    from ..bake import bake, ray_origin_dirs
    from ..frames import from_sh_frame, to_sh_frame
    from ..groundtruth import ground_truth_radiance
    from ..raycast import RayScene
    from ..relight import relight, rotation_matrix
    from ..scenes import bake_scene, load_lighting, load_scene, scenes_dir
    from ..sunlight import RayVisibility, relighter_for_transfer, split_for_transfer

    scene = load_scene(scenes_dir() / "sphere.toml")
    mesh, tf = bake_scene(scene)
    maps_tf = bake(mesh, n_bands=tf.n_bands, mode="shadowed", samples=scene.bake["samples"],
                   seed=scene.bake["seed"], visibility="auto")
    raw = load_lighting(scene, tf.n_bands, window="none")
    win = load_lighting(scene, tf.n_bands)
    rs = RayScene(mesh.vertices, mesh.faces)
    od = ray_origin_dirs(mesh)
    rays = RayVisibility(rs, mesh.vertices, od, up=scene.up)
    rows = []
    split = split_for_transfer(maps_tf, raw)
    rows.append(["demo", "sky", "split decision", float(split.split), "lights", split.message])
    relighters = {f"SH + sun, maps {maps_tf.visibility.res}x{maps_tf.visibility.res} (auto)":
                  relighter_for_transfer(maps_tf, split)}
    for res in (() if quick else (40, 90)):
        fine = bake(mesh, n_bands=tf.n_bands, mode="shadowed", samples=scene.bake["samples"],
                    seed=scene.bake["seed"], visibility=res)
        relighters[f"SH + sun, maps {res}x{res}"] = relighter_for_transfer(fine, split)
    relighters["SH + sun, ray-traced visibility"] = relighter_for_transfer(maps_tf, split, rays)
    rotations = scene.rotations[:1] if quick else scene.rotations
    for yaw, pitch, roll in rotations:
        R = rotation_matrix(yaw, pitch, roll)
        a, b = (ground_truth_radiance(rs, mesh.vertices, mesh.normals, mesh.albedo, raw.image, up=scene.up,
                                      rotation=R, samples=truth_samples, rng=seed, origin_dirs=od)
                for seed in (11, 12))
        case = f"rotate {yaw:g},{pitch:g},{roll:g}"
        variants = {"SH, no window": relight(tf.transfer, raw.coeffs, R),
                    "SH, lanczos (the scene's)": relight(tf.transfer, win.coeffs, R),
                    **{name: r(R) for name, r in relighters.items()}}
        errs = {}
        for name, rad in variants.items():
            errs[name] = _truth_error(np.asarray(rad, dtype=np.float64), a, b)
            rows.append(["demo", case, name, errs[name], "relative RMSE", "per vertex, truth's noise out"])
            rows.append(["demo", case, name, float(np.mean(np.asarray(rad) < 0)), "fraction negative", "ringing"])
        sh6 = errs["SH, no window"]
        for name in list(variants)[2:]:
            rows.append(["demo", case, name, errs[name] / sh6, "ratio to SH (no window)", "target <= 0.25"])
    # penumbra: the points of a line across the shadow edge on the floor
    sun = split.lights[0]
    s_w = from_sh_frame(sun.direction, scene.up)
    up_w = from_sh_frame(np.array([0.0, 0.0, 1.0]), scene.up)
    centre = np.array([0.0, 1.0, 0.0]) - s_w * (1.0 / float(s_w @ up_w))  # the sphere centre's shadow
    across = np.cross(up_w, s_w)
    across /= np.linalg.norm(across)
    n_pts = 201 if quick else 801
    t = np.linspace(0.85, 1.15, n_pts)  # the edge is about 1 unit (the sphere's radius) from the centre line
    pts = centre[None, :] + t[:, None] * across[None, :]
    nrm = np.broadcast_to(up_w, pts.shape).copy()
    vis = RayVisibility(rs, pts, nrm, up=scene.up, samples=256).lookup(sun.direction, sun.radius)
    # the truth: the probe's sun pixels alone, sampled explicitly (all samples land on them)
    sun_img = _sun_pixels(raw.image)
    alb = np.full(pts.shape, 1.0)
    tr = ground_truth_radiance(rs, pts, nrm, alb, sun_img, up=scene.up, samples=truth_samples, rng=5)
    far = RayScene(np.array([[0.0, -100.0, 0.0], [1.0, -100.0, 0.0], [0.0, -100.0, 1.0]]), np.array([[0, 1, 2]]))
    open_ = ground_truth_radiance(far, pts, nrm, alb, sun_img, up=scene.up, samples=truth_samples, rng=6)
    f_truth = tr[:, 1] / np.maximum(open_[:, 1], 1e-300)
    w_split, w_truth = _width(t, vis), _width(t, f_truth)
    rows.append(["penumbra", "demo sky", "SH + sun (fitted disk)", w_split, "scene units", "10-90 % of V"])
    rows.append(["penumbra", "demo sky", "truth (probe pixels)", w_truth, "scene units", "10-90 % of V"])
    rows.append(["penumbra", "demo sky", "ratio", w_split / w_truth, "split / truth", "target within 20 %"])
    # the same line under the analytic sun-sky (the exact 0.27° disk): the truth samples the disk itself
    from ..lighting import Lighting, analytic_light
    from ..lighting.compact import find_compact_lights
    from ..sunlight import compact_truth

    exact = find_compact_lights(Lighting(analytic_light("sun-sky", tf.n_bands, scene.up), None, scene.up,
                                         "sun-sky")).lights[0]
    v_exact = RayVisibility(rs, pts, nrm, up=scene.up, samples=256).lookup(exact.direction, exact.radius)
    tr_e = compact_truth(rs, pts, nrm, alb, [exact], up=scene.up, samples=256, rng=7)
    op_e = compact_truth(far, pts, nrm, alb, [exact], up=scene.up, samples=256, rng=8)
    f_exact = tr_e[:, 1] / np.maximum(op_e[:, 1], 1e-300)
    we_split, we_truth = _width(t, v_exact), _width(t, f_exact)
    rows.append(["penumbra", "analytic sun-sky", "SH + sun (exact disk)", we_split, "scene units", "10-90 % of V"])
    rows.append(["penumbra", "analytic sun-sky", "truth (disk, next-event)", we_truth, "scene units",
                 "10-90 % of V"])
    rows.append(["penumbra", "analytic sun-sky", "ratio", we_split / we_truth, "split / truth",
                 "target within 20 %"])
    rows += decision_under_rotation(maps_tf, raw, quick)
    return rows, {"t": t, "split": vis, "truth": f_truth, "radius_deg": math.degrees(sun.radius),
                  "scene": scene, "split_obj": split, "maps_tf": maps_tf, "rs": rs, "od": od,
                  "normals_sh": to_sh_frame(mesh.normals, scene.up)}


def decision_under_rotation(tf, lighting, quick: bool) -> list:
    """The split decision for the light turned by each of a set of rotations, against the unrotated one's.

    The decision (:func:`prtbake.lighting.compact.split_lighting`) measures
    the error of keeping each light in SH over the transfer's vertices; a
    rotation moves the light over other geometry, so that error depends on
    it.  The candidates are turned (their directions by R, their SH parts
    by D(R)) rather than found again, as the relighting turns them.
    """
    from ..lighting import Lighting
    from ..lighting.compact import Candidates, CompactLight, find_compact_lights
    from ..relight import rotate_light, rotation_matrix
    from ..sunlight import split_for_transfer

    cand = find_compact_lights(lighting)
    yaws = range(0, 360, 90 if quick else 30)
    pitches = (0,) if quick else (-30, 0, 30)
    split, full = [], []
    for pitch in pitches:
        for yaw in yaws:
            R = rotation_matrix(yaw, pitch, 0)
            turned = Candidates(tuple(CompactLight(R @ li.direction, li.radius, li.irradiance) for li in cand.lights),
                                [rotate_light(p, R) for p in cand.parts], rotate_light(cand.full, R), cand.source,
                                list(cand.notes), cand.regions, cand.shape, cand.window)
            lit = Lighting(turned.full, None, lighting.up, lighting.label)
            lit.compact = turned
            d = split_for_transfer(tf, lit)
            split.append(d.meta["split"])
            full.append(d.meta["relit_error"]["full"])
    n = len(split)
    what = f"{len(yaws)} yaws x {len(pitches)} pitches"
    return [["decision", "demo sky", "lights split, rotation 0", float(split[pitches.index(0) * len(yaws)]),
             "lights", what],
            ["decision", "demo sky", "rotations splitting as many as rotation 0",
             sum(x == split[pitches.index(0) * len(yaws)] for x in split) / n, "fraction", what],
            ["decision", "demo sky", "SH-alone relit error, min over rotations", min(full), "relative", what],
            ["decision", "demo sky", "SH-alone relit error, max over rotations", max(full), "relative", what]]


def _sun_pixels(image):
    """The probe image holding only its brightest compact region's excess over its surroundings."""
    from ..lighting import Lighting
    from ..lighting.compact import find_compact_lights

    img = np.asarray(image, dtype=np.float64)
    cand = find_compact_lights(Lighting(np.zeros((1, 3)), img, "y", "probe"))
    return cand.light_image(0) if cand.regions else np.zeros_like(img)


def regimes(truth_samples: int, quick: bool):
    """Part 3: the failure regimes on a small scene."""
    from ..bake import bake, ray_origin_dirs
    from ..groundtruth import ground_truth_radiance
    from ..lighting import Lighting, procedural_sky, procedural_studio, project_probe
    from ..mesh import Mesh
    from ..procedural import sphere_on_plane
    from ..raycast import RayScene
    from ..relight import relight
    from ..sunlight import RayVisibility, relight_split
    from .kit import data_dir

    m = sphere_on_plane(2, 16)
    mesh = Mesh.from_arrays(m["vertices"], m["faces"], normals=m["normals"], albedo=0.8, up="y")
    tf = bake(mesh, n_bands=6, samples=256, seed=0, workers=1)
    rs = RayScene(tf.vertices, tf.faces)
    od = ray_origin_dirs(mesh)
    vis = RayVisibility(rs, tf.vertices, od, up="y")

    def box(elev, az, half, rgb):
        return ((az, elev), half, rgb)

    cases = {
        "sun at the zenith": procedural_sky(128, 256, sun_direction=(0, 0, 1)),
        "sun at the horizon (1.7 deg)": procedural_sky(128, 256, sun_direction=(1, 0, 0.03)),
        "two suns": procedural_studio(128, 256, softboxes=[box(40, 30, 0.5, (2, 2, 2)),
                                                           box(60, 200, 1.0, (1.5, 1.2, 1))],
                                      background_rgb=(0.2,) * 3),
        "soft box 18 deg (compact)": procedural_studio(128, 256, softboxes=[box(45, 30, 18, (2, 2, 2))],
                                                       background_rgb=(0.05,) * 3),
        "soft box 23 deg (not compact)": procedural_studio(128, 256, softboxes=[box(45, 30, 23, (2, 2, 2))],
                                                           background_rgb=(0.05,) * 3),
        "no compact light (sky, no sun)": procedural_sky(128, 256, sun_rgb=(0, 0, 0)),
        "studio": procedural_studio(128, 256),
    }
    stage = data_dir() / "probes" / "StageEnvLatLong.exr" if data_dir() is not None else None
    if stage is not None and stage.is_file() and not quick:
        from ..lighting import read_probe

        cases["Stage (real probe)"] = np.asarray(read_probe(stage).image, dtype=np.float32)
    if quick:
        cases = {k: cases[k] for k in list(cases)[:1]}
    rows = []
    for name, img in cases.items():
        lit = Lighting(project_probe(img, 6, up="y"), img, "y", name)
        rad, msg = relight_split(tf, lit, visibility=vis)
        shr = relight(tf.transfer, lit.coeffs)
        a, b = (ground_truth_radiance(rs, tf.vertices, tf.normals, tf.albedo.astype(np.float64), img, up="y",
                                      samples=truth_samples, rng=seed, origin_dirs=od) for seed in (3, 4))
        e_split, e_sh = _truth_error(rad, a, b), _truth_error(shr, a, b)
        rows += [["regime", name, "SH", e_sh, "relative RMSE", ""],
                 ["regime", name, "split", e_split, "relative RMSE", msg],
                 ["regime", name, "SH", float(np.mean(shr < 0)), "fraction negative", ""],
                 ["regime", name, "split", float(np.mean(rad < 0)), "fraction negative", ""]]
    rows += _cell_rows(tf, rs, od, vis, quick)
    return rows


def _cell_rows(tf, rs, od, vis, quick):
    """A sun far smaller than one map cell: the sun term against its next-event truth, by map resolution."""
    from ..lighting import Lighting, analytic_light
    from ..lighting.compact import find_compact_lights
    from ..sunlight import SplitRelighter, compact_truth, traced_maps

    spec = "sun-sky:elev=40:az=30"
    cand = find_compact_lights(Lighting(analytic_light(spec, 6, "y"), None, "y", spec))
    split = cand.split_all()
    truth = compact_truth(rs, tf.vertices, tf.normals, tf.albedo, cand.lights, up="y", samples=256, rng=1,
                          origin_dirs=od)
    ms = math.sqrt(float(np.mean(truth ** 2)))
    rows = []
    for res in ((8,) if quick else (8, 16, 32, 64, 90)):
        maps = traced_maps(rs, tf.vertices, od, res, up="y")
        got = SplitRelighter(tf.transfer, tf.normals, tf.albedo, split, maps, up="y").compact_radiance()
        cell = math.degrees(math.sqrt(4 * math.pi) / res)
        rows.append(["cell", "sun 0.27 deg", f"maps {res}x{res} (cell ~{cell:.1f} deg)",
                     math.sqrt(float(np.mean((got - truth) ** 2))) / ms, "relative RMSE of the sun term", ""])
    got = SplitRelighter(tf.transfer, tf.normals, tf.albedo, split, vis, up="y").compact_radiance()
    rows.append(["cell", "sun 0.27 deg", "ray-traced visibility",
                 math.sqrt(float(np.mean((got - truth) ** 2))) / ms, "relative RMSE of the sun term", ""])
    return rows


def figure(info, out: Path, samples: int):
    """Part 4: SH alone | SH + sun | per-pixel truth of the demo view (rotation 0), one small PNG."""
    from ..pipeline import pixel_truth, render_scene, render_view
    from ..sunlight import relighter_for_transfer

    scene = info["scene"]
    sr = render_scene(scene, rotations=[(0.0, 0.0, 0.0)], size=(240, 180), background=False)
    split_rad = relighter_for_transfer(info["maps_tf"], info["split_obj"])(None)
    panels = [sr.images[0], render_view(sr, split_rad, background=False)]
    truth = pixel_truth(sr, samples=samples, seed=1, background=False)
    panels.append(truth.image)
    from ..image import contact_sheet

    res = info["maps_tf"].visibility.res
    labels = [f"SH alone ({sr.transfer.n_bands} bands)", f"SH + sun ({res}x{res} maps)",
              f"truth ({samples} samples/pixel)"]
    sheet = contact_sheet(panels, labels, columns=3, exposure=scene.camera["exposure"],
                          method=scene.camera["tonemap"])
    from PIL import Image

    Image.fromarray(sheet).save(out / "sun_compare.png")


def plot(info, out: Path):
    plt = pyplot(NAME)
    fig, ax = plt.subplots(figsize=(6, 3.2))
    ax.plot(info["t"], info["truth"], label="truth (probe's sun pixels)", color="k", lw=1)
    ax.plot(info["t"], info["split"], label=f"SH + sun (disk {info['radius_deg']:.2f} deg)", color="C1", lw=1.5)
    ax.set_xlabel("distance from the shadow's centre line (scene units)")
    ax.set_ylabel("visible fraction of the sun")
    ax.set_title("penumbra across the sphere's shadow edge (demo scene)")
    ax.legend(fontsize=8)
    save_figure(fig, out / "sun_penumbra.png")


def run(args) -> int:
    quick = bool(args.quick)
    samples = 256 if quick else int(args.truth_samples)
    if samples < 4 or samples % 2:
        raise ValueError(f"--truth-samples must be an even integer >= 4, got {samples}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    pyplot(NAME)
    t0 = time.perf_counter()
    rows, info = demo_scene(samples, quick)
    rows += regimes(samples, quick)
    write_csv(out / "sun.csv", HEADER, rows, line_end="\n")
    plot(info, out)
    if args.pixel_samples and not quick:
        figure(info, out, int(args.pixel_samples))
    lines = [f"# study sun{' (quick)' if quick else ''}", "",
             f"{time.perf_counter() - t0:.0f} s on a loaded 2-core machine; truth {samples} samples per vertex "
             "(two seeds, its noise taken out in quadrature)", "",
             "| part | case | variant | value | unit | note |", "|---|---|---|---|---|---|"]
    for r in rows:
        v = r[3]
        lines.append(f"| {r[0]} | {r[1]} | {r[2]} | {v:.4g} | {r[4]} | {r[5]} |")
    text = "\n".join(lines) + "\n"
    write_text(out / "sun.md", text)
    print(text)
    print(f"wrote sun.csv, sun.md, sun_penumbra.png{'' if quick or not args.pixel_samples else ', sun_compare.png'} "
          f"in {out}")
    return 0
