"""Study of glossy PRT: relit error against the glossy ground truth by roughness and bands, and its costs.

``prtbake study glossy [-o OUT] [--quick] [--no-speed] [--viewer G S]`` measures

* **error**: for the bunny and a sphere-on-plane under the Grace and Kerner
  probes, the glossy render (:mod:`prtbake.glossyrender`) against the glossy
  per-pixel truth (:mod:`prtbake.glossytruth`, its own noise taken out:
  :func:`prtbake.pixeltruth.relative_rmse`), for roughness 0.1–1 and 3–6
  bands, by each specular route (:data:`prtbake.glossyenv.ROUTES`: the
  prefiltered probe with the ratio or the difference form of occlusion, and
  the SH-only convolution); the yardstick is the diffuse band-limit error at
  the same bands (the shadowed render against the diffuse per-pixel truth);
* **speed**: the glossy bake against the shadowed bake at the same samples
  (interleaved pairs, medians), and one rotation's glossy relight
  (L_in = M (D L) for 10⁵ vertices at 4 bands) against a copy of the
  matrix's bytes;
* **storage**: the bunny's glossy transfer, MB on disk and seconds to bake.

It writes ``glossy_error.png`` (the chart), ``glossy.csv`` and ``glossy.md``
into OUT; the numbers in docs/glossy.md come from it.  The full run needs
the shared data (``PRTBAKE_DATA``: the bunny, Grace and Kerner); ``--quick``
(the sphere-on-plane under the bundled sky and studio probes, two
roughnesses, two band counts, no speed) needs nothing else.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

NAME = "glossy"
HELP = "glossy PRT: relit error against the glossy truth by roughness and bands; bake, relight and storage costs"

PROBES = {"grace": "probes/grace_latlong.exr", "kerner": "probes/KernerEnvLatLong.exr"}
QUICK_PROBES = {"sky": "probes/sky.exr", "studio": "probes/studio.exr"}


def _data() -> Path:
    from .kit import data_dir

    return data_dir()


def _meshes(quick: bool):
    from ..mesh import Mesh, load_mesh
    from ..procedural import sphere_on_plane

    s = sphere_on_plane(3, 30)
    k = len(s["vertices"])
    sop = Mesh(vertices=s["vertices"], faces=s["faces"], normals=s["normals"], albedo=s["albedo"],
               vertex_node=np.zeros(k, np.int64), vertex_index=np.arange(k), node_names=["sphere-on-plane"])
    out = {"sphere-on-plane": sop}
    if not quick:
        out["bunny"] = load_mesh(_data() / "meshes/stanford-bunny.obj")
    return out


def error_table(quick: bool, roughness, bands, samples: int, gt_samples: int, size, metallic: float):
    """rows of (mesh, probe, bands, roughness or 'diffuse', route or 'diffuse', relative RMSE, truth noise)."""
    from ..bake import bake
    from ..glossy import Material
    from ..glossyenv import ROUTES, glossy_environment
    from ..glossyrender import relight_glossy, render_glossy
    from ..glossytruth import glossy_pixel_truth
    from ..lighting.resolve import resolve_probe
    from ..pixeltruth import pixel_ground_truth, relative_rmse
    from ..raycast import RayScene
    from ..relight import relight
    from ..render import frame_mesh, render

    rows = []
    for mname, mesh in _meshes(quick).items():
        rs = RayScene(mesh.vertices, mesh.faces)
        cam = frame_mesh(mesh.vertices, up=mesh.up, width=size[0], height=size[1])
        nbs = bands if mname != "bunny" else [b for b in bands if b in (4, 5)]
        rgh = roughness if mname != "bunny" else [r for r in roughness if r in (0.2, 0.4, 0.6, 1.0)]
        if quick:
            from .kit import repo_scenes_dir

            probes = {p: repo_scenes_dir() / rel for p, rel in QUICK_PROBES.items()}
        else:
            probes = {p: _data() / rel for p, rel in PROBES.items()}
        lits = {p: resolve_probe(str(f), n_bands=max(nbs), up=mesh.up) for p, f in probes.items()}
        diffuse = {nb: bake(mesh, n_bands=nb, samples=samples) for nb in nbs}
        for pname, lit in lits.items():
            dtruth = pixel_ground_truth(rs, mesh.vertices, mesh.faces, mesh.normals, mesh.albedo, lit.image, cam,
                                        up=mesh.up, samples=gt_samples)
            for nb in nbs:
                img = render(rs, mesh.faces, relight(diffuse[nb].transfer, lit.coeffs[:nb * nb]), cam)
                rows.append((mname, pname, nb, "diffuse", "diffuse", relative_rmse(img, dtruth),
                             dtruth.relative_noise))
                print(rows[-1], file=sys.stderr, flush=True)
        for r in rgh:
            mat = Material(r, metallic)
            tfs = {nb: bake(mesh, n_bands=nb, mode="glossy", samples=samples, material=mat) for nb in nbs}
            for pname, lit in lits.items():
                gt = glossy_pixel_truth(rs, mesh.vertices, mesh.faces, mesh.normals, mesh.albedo, lit.image, cam,
                                        mat, up=mesh.up, samples=gt_samples)
                env = glossy_environment(lit.image, r, lit.coeffs)
                for nb in nbs:
                    with warnings.catch_warnings():
                        warnings.simplefilter("ignore")
                        relit = relight_glossy(tfs[nb], lit.coeffs)
                    for route in ROUTES:
                        img = render_glossy(rs, tfs[nb], relit, cam, env=env, route=route)
                        rows.append((mname, pname, nb, r, route, relative_rmse(img, gt), gt.relative_noise))
                        print(rows[-1], file=sys.stderr, flush=True)
    return rows


def speed(repeats: int = 5):
    """(glossy / shadowed bake time medians and ratio, relight / copy medians and ratio, storage) on the bunny."""
    from ..bake import bake
    from ..bench import interleaved
    from ..glossy import Material, incident_radiance
    from ..mesh import load_mesh
    from ..transfer import save_transfer

    mesh = load_mesh(_data() / "meshes/stanford-bunny.obj")
    mat = Material(0.5, 0.0)
    res = {}
    tg, ts = interleaved(lambda: bake(mesh, n_bands=4, mode="glossy", samples=256, material=mat),
                         lambda: bake(mesh, n_bands=4, samples=256), repeats, alternate=True)
    res["bake"] = (float(np.median(tg)), float(np.median(ts)), float(np.median(tg / ts)))
    rng = np.random.default_rng(0)
    M = rng.random((100_000, 16, 16), dtype=np.float32)
    L = rng.normal(size=(16, 3))
    dst = np.zeros_like(M)
    tr, tc = interleaved(lambda: incident_radiance(M, L), lambda: np.copyto(dst, M), repeats * 4, alternate=True)
    res["relight"] = (float(np.median(tr)), float(np.median(tc)), float(np.median(tr / tc)))
    t = time.perf_counter()
    tf = bake(mesh, n_bands=4, mode="glossy", samples=256, material=mat)
    t_bake = time.perf_counter() - t
    with tempfile.TemporaryDirectory() as d:
        t = time.perf_counter()
        p = save_transfer(Path(d) / "bunny.npz", tf)
        t_save = time.perf_counter() - t
        res["storage"] = (p.stat().st_size / 1e6, tf.matrix.nbytes / 1e6, t_bake, t_save)
    return res


def viewer_fps(glossy_path, shadowed_path, repeats: int = 2, seconds: float = 3.0, probe=None) -> dict:
    """Camera-orbit frame rate and browser CPU ms a frame of the viewer page for a glossy bake and a shadowed
    bake of the same mesh, interleaved in one headless Chromium (:mod:`prtbake.bench.view`'s measurement)."""
    import statistics

    from ..bench import view as bv
    from ..transfer import load_transfer
    from ..viewer.server import ViewerServer

    probe = probe or str(Path(__file__).resolve().parents[2] / "scenes" / "probes" / "sky.exr")
    servers = {k: ViewerServer(load_transfer(p), probe).start()
               for k, p in (("glossy", glossy_path), ("shadowed", shadowed_path))}
    driver, profile = bv.start_chromium()
    res = {k: [] for k in servers}
    try:
        for _ in range(repeats):
            for k, srv in servers.items():
                bv.load_page(driver, srv.url + "?size=640x480")
                res[k].append(bv._measure(driver, seconds, "camera"))
    finally:
        driver.quit()
        for srv in servers.values():
            srv.close()
        import shutil

        shutil.rmtree(profile, ignore_errors=True)
    return {k: (statistics.median(x[0] for x in v), statistics.median(x[1] for x in v)) for k, v in res.items()}


#: line style of each route in the chart
ROUTE_STYLE = {"ratio": "-", "difference": "--", "sh": ":"}


def chart(rows, out: Path):
    """Error against roughness per (mesh, probe): colour the bands, line style the route; the 1.5 × diffuse
    bound of each band count as a thin horizontal line."""
    from .kit import pyplot

    plt = pyplot(NAME)

    keys = sorted({(r[0], r[1]) for r in rows})
    every = sorted({r[2] for r in rows})  # one colour per band count in every panel
    fig, axes = plt.subplots(1, len(keys), figsize=(3.4 * len(keys), 3.3), sharey=True, squeeze=False)
    for ax, (m, p) in zip(axes[0], keys):
        sub = [r for r in rows if r[0] == m and r[1] == p]
        bands = sorted({r[2] for r in sub})
        rough = sorted({r[3] for r in sub if r[3] != "diffuse"})
        for nb in bands:
            colour = f"C{every.index(nb)}"
            for route, ls in ROUTE_STYLE.items():
                ys = [next((r[5] for r in sub if r[2] == nb and r[3] == x and r[4] == route), np.nan) for x in rough]
                ax.plot(rough, ys, ls, marker="o", ms=2.5, color=colour, lw=1.0,
                        label=f"{nb} bands" if route == "ratio" else None)
            d = next(r[5] for r in sub if r[2] == nb and r[3] == "diffuse")
            ax.axhline(1.5 * d, color=colour, ls="-", lw=0.5, alpha=0.6)
        ax.set_title(f"{m}, {p}", fontsize=9)
        ax.set_xlabel("roughness")
        ax.set_yscale("log")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("relative RMSE vs glossy truth")
    from matplotlib.lines import Line2D

    handles, labels = axes[0][-1].get_legend_handles_labels()
    handles += [Line2D([], [], color="k", ls=ls, lw=1.0) for ls in ROUTE_STYLE.values()]
    labels += ["prefiltered, ratio", "prefiltered, difference", "SH only"]
    axes[0][-1].legend(handles, labels, fontsize=6, title="thin: 1.5 × diffuse", title_fontsize=6)
    fig.tight_layout()
    fig.savefig(out, dpi=90)


def add_arguments(p):
    p.add_argument("--no-speed", action="store_true", help="skip the bake, relight and storage measurements")
    p.add_argument("--metallic", type=float, default=1.0, help="metallic of the error study (default 1: all specular)")
    p.add_argument("--viewer", nargs=2, metavar=("GLOSSY.npz", "SHADOWED.npz"), default=None,
                   help="only the viewer's camera-orbit frame rate of these two bakes, interleaved")


def run(args) -> int:
    from .kit import pyplot, write_csv

    if args.viewer:
        for k, (fps, ms) in viewer_fps(*args.viewer).items():
            print(f"{k}: camera orbiting {fps:.2f} fps (median), {ms:.0f} ms of browser CPU a frame")
        return 0
    pyplot(NAME)
    quick = bool(args.quick)
    rough = (0.1, 0.2, 0.4, 0.6, 0.8, 1.0) if not quick else (0.4, 0.8)
    bands = (3, 4, 5, 6) if not quick else (3, 5)
    rows = error_table(quick, rough, bands, samples=256 if not quick else 64, gt_samples=512 if not quick else 64,
                       size=(96, 72) if not quick else (48, 36), metallic=args.metallic)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    chart(rows, out / "glossy_error.png")
    write_csv(out / "glossy.csv", ["mesh", "probe", "bands", "roughness", "route", "rel_rmse", "truth_noise"], rows)
    lines = ["| mesh | probe | bands | roughness | route | relative RMSE | × diffuse | truth noise |",
             "|---|---|---|---|---|---|---|---|"]
    diffuse = {(r[0], r[1], r[2]): r[5] for r in rows if r[4] == "diffuse"}
    lines += [f"| {r[0]} | {r[1]} | {r[2]} | {r[3]} | {r[4]} | {r[5]:.3f} | {r[5] / diffuse[r[:3]]:.2f} | "
              f"{r[6]:.3f} |" for r in rows]
    if not args.no_speed and not quick:
        s = speed()
        lines += ["", f"glossy bake {s['bake'][0]:.2f} s, shadowed {s['bake'][1]:.2f} s, ratio (median of pairs) "
                      f"{s['bake'][2]:.2f}",
                  f"glossy relight 1e5 vertices 4 bands {s['relight'][0] * 1e3:.1f} ms, copy of the matrix "
                  f"{s['relight'][1] * 1e3:.1f} ms, ratio {s['relight'][2]:.2f}",
                  f"bunny glossy .npz {s['storage'][0]:.1f} MB on disk ({s['storage'][1]:.1f} MB of float32 matrix), "
                  f"bake {s['storage'][2]:.2f} s, save {s['storage'][3]:.2f} s"]
    text = "\n".join(lines) + "\n"
    from ..io import atomic_output

    with atomic_output(out / "glossy.md") as tmp:
        Path(tmp).write_text(text, encoding="utf-8")
    print(text, end="")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=HELP)
    ap.add_argument("-o", "--out", default="study-out/glossy")
    ap.add_argument("--quick", action="store_true")
    add_arguments(ap)
    return run(ap.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
