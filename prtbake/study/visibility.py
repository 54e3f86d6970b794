"""``prtbake study visibility``: storage and bake cost of the visibility maps against the sun-shadow error.

For each mesh (the demo scene, ``scenes/sphere.toml``, and the bunny of the
shared data when present) and each map resolution N the study

* times the bake with ``visibility=N`` against the default shadowed bake,
  interleaved in pairs in the same run (:func:`prtbake.bench.interleaved`:
  the machine is shared, so only the ratio of the medians is quoted);
* measures the shadow error of the maps for compact lights of two radii
  (the real sun, 0.267°, and a 3° disk) from several directions: on a
  vertex subset, the truth is the visible fraction of the light's disk
  traced directly, 256 rays per vertex in a sunflower pattern over the
  disk, from the bake's own ray origins; the error is the relative L2 of
  the light's direct radiance max(0, n·s) V over the subset,
  ‖cos·(V_map − V_true)‖ / ‖cos·V_true‖, and ``gross`` the fraction of lit
  vertices whose V is off by more than one half (a shadow in the wrong
  place, not a soft edge).

``visibility.csv`` has a row per mesh, N and light radius;
``visibility.png`` the chart (error against bytes per vertex and against
the bake-time ratio, the targets marked); ``visibility.md`` the table and
the resolution it picks: the lowest error among the resolutions within
1 KB per vertex and 4× the default bake on every mesh.
"""

from __future__ import annotations

import math

import numpy as np

from ..validate import check_flag
from . import kit

NAME = "visibility"
HELP = "visibility maps: storage and bake cost against the sun-shadow error, per resolution (bake --visibility)"

#: the real sun's angular radius (0.267°) and a small softbox's (3°), radians
RADII = (math.radians(0.267), math.radians(3.0))
#: the targets the chart marks: storage per vertex and bake time against the default shadowed bake
TARGET_BYTES = 1024
TARGET_BAKE_RATIO = 4.0
#: rays per vertex of the directly traced truth (sunflower points over the disk)
TRUTH_RAYS = 256


def add_arguments(p):
    p.add_argument("--res", default=None, help="comma-separated map resolutions (default 16,24,32,48,64,90)")
    p.add_argument("--vertices", type=int, default=None,
                   help="vertices of the error subset per mesh (default 3000; quick 300)")
    p.add_argument("--repeats", type=int, default=None, help="timed pairs per resolution (default 3; quick 1)")
    p.add_argument("--suns", type=int, default=None, help="light directions (default 8; quick 2)")


def sun_directions(n: int, up: str, seed: int = 0) -> np.ndarray:
    """(n, 3) world directions above the horizon, elevations spread from 8° to 75°, seeded azimuths."""
    rng = np.random.default_rng(seed)
    el = np.radians(np.linspace(8.0, 75.0, n))
    az = rng.random(n) * 2.0 * np.pi
    h = np.stack([np.cos(el) * np.cos(az), np.sin(el), np.cos(el) * np.sin(az)], axis=1)  # y up
    return h if up == "y" else h[:, [0, 2, 1]] * [1.0, -1.0, 1.0]


class Truth:
    """The directly traced visible fraction of lights' disks on a vertex subset, from the bake's ray origins."""

    def __init__(self, mesh, n_vertices: int, seed: int = 0):
        from ..bake.geometry import unique_vertices
        from ..bake.plan import make_plan
        from ..bake.settings import make_settings

        rep, inverse = unique_vertices(mesh)
        st = make_settings(4, "shadowed", None, 16, "sobol", 0, 0.05, 1, mesh.up)
        self.plan = make_plan(mesh, st, rep, inverse=inverse)
        rng = np.random.default_rng(seed)
        live = np.flatnonzero(inverse >= 0)
        self.vertices = np.sort(rng.choice(live, size=min(n_vertices, len(live)), replace=False))
        self.u = inverse[self.vertices]  # their rows of the plan
        self.normals = mesh.normals[self.vertices]

    def visible(self, direction: np.ndarray, radius: float) -> np.ndarray:
        """(n,) the fraction of :data:`TRUTH_RAYS` rays over the disk that escape, per subset vertex."""
        from ..visibility import sunflower

        d = sunflower(direction, radius, TRUTH_RAYS).astype(np.float32)
        n = len(self.u)
        o = np.repeat(self.plan.origins32[self.u], len(d), axis=0)
        dirs = np.ascontiguousarray(np.tile(d, (n, 1)))
        occ = self.plan.scene.occluded_internal(np.ascontiguousarray(o), dirs).reshape(n, len(d))
        return 1.0 - occ.mean(axis=1)


def shadow_errors(maps, truth: Truth, suns: np.ndarray, radius: float, P: np.ndarray):
    """(relative L2 of max(0, n·s)·V over the subset and the suns, fraction of lit vertices off by > ½)."""
    num = den = 0.0
    gross = lit = 0
    for s in suns:
        cos = np.maximum(truth.normals @ s, 0.0)
        v_true = truth.visible(s, radius)
        v_map = maps.lookup(P @ s, radius, index=truth.vertices)
        num += float(np.sum((cos * (v_map - v_true)) ** 2))
        den += float(np.sum((cos * v_true) ** 2))
        on = cos > 0
        gross += int(np.sum(np.abs(v_map - v_true)[on] > 0.5))
        lit += int(on.sum())
    return math.sqrt(num / den) if den > 0 else float("nan"), gross / max(lit, 1)


def _parse_res(text, quick):
    from ..visibility import MAX_RES, MIN_RES

    if text is None:
        return [8, 16] if quick else [16, 24, 32, 48, 64, 90]
    try:
        vals = [int(x) for x in str(text).split(",") if x.strip()]
    except ValueError:
        raise ValueError(f"--res must be comma-separated integers, got {text!r}") from None
    if not vals:
        raise ValueError("--res must name at least one resolution")
    bad = [v for v in vals if not MIN_RES <= v <= MAX_RES]
    if bad:
        raise ValueError(f"--res values must be between {MIN_RES} and {MAX_RES}, got {bad[0]}")
    return vals


def measure(sm, resolutions, n_vertices: int, repeats: int, n_suns: int, log=print):
    """Rows (mesh, vertices, res, bytes, bake_ratio, base_s, maps_s, radius_deg, rel_error, gross) for one mesh."""
    from ..bake import bake
    from ..bench import interleaved
    from ..frames import sh_frame_matrix
    from ..visibility import map_bytes

    mesh = sm.mesh
    kit.warm_up(mesh)
    truth = Truth(mesh, n_vertices)
    suns = sun_directions(n_suns, mesh.up)
    P = sh_frame_matrix(mesh.up)
    rows = []
    for res in resolutions:
        held = {}

        def with_maps(res=res):
            held["tf"] = bake(mesh, seed=0, visibility=res)

        t_base, t_maps = interleaved(lambda: bake(mesh, seed=0), with_maps, repeats, alternate=True)
        ratio = float(np.median(t_maps / t_base))
        maps = held["tf"].visibility
        for radius in RADII:
            err, gross = shadow_errors(maps, truth, suns, radius, P)
            rows.append((sm.name, mesh.n_vertices, res, map_bytes(res), ratio, float(np.median(t_base)),
                         float(np.median(t_maps)), math.degrees(radius), err, gross))
        log(f"  {sm.name} N={res}: {map_bytes(res)} B/vertex, bake x{ratio:.2f}, sun error "
            f"{rows[-2][8]:.3f}, 3-degree light error {rows[-1][8]:.3f}")
    return rows


def pick(rows) -> int | None:
    """The resolution with the lowest sun error (worst over the meshes) within both targets on every mesh."""
    by_res: dict = {}
    for r in rows:
        by_res.setdefault(r[2], []).append(r)
    ok = {}
    for res, rr in by_res.items():
        if all(r[3] <= TARGET_BYTES and r[4] <= TARGET_BAKE_RATIO for r in rr):
            ok[res] = max(r[8] for r in rr if abs(r[7] - math.degrees(RADII[0])) < 1e-9)
    return min(ok, key=lambda k: (ok[k], k)) if ok else None


def chart(rows, path, chosen):
    plt = kit.pyplot(NAME)
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    meshes = sorted({r[0] for r in rows})
    markers = {0: "o", 1: "s"}
    for mi, name in enumerate(meshes):
        for ri, radius in enumerate(RADII):
            rr = sorted((r for r in rows if r[0] == name and abs(r[7] - math.degrees(radius)) < 1e-9),
                        key=lambda r: r[2])
            if not rr:
                continue
            lab = f"{name}, {math.degrees(radius):.3g}° light"
            ls = "-" if ri == 0 else "--"
            axes[0].plot([r[3] for r in rr], [r[8] for r in rr], ls, marker=markers[mi % 2], label=lab)
            axes[1].plot([r[4] for r in rr], [r[8] for r in rr], ls, marker=markers[mi % 2], label=lab)
            for r in rr:
                axes[0].annotate(str(r[2]), (r[3], r[8]), fontsize=7, xytext=(3, 3), textcoords="offset points")
    axes[0].axvline(TARGET_BYTES, color="grey", lw=0.8, ls=":")
    axes[0].set_xscale("log")
    axes[0].set_xlabel("storage per vertex (bytes, labels: N)")
    axes[1].axvline(TARGET_BAKE_RATIO, color="grey", lw=0.8, ls=":")
    axes[1].set_xlabel("bake time / default shadowed bake (median of pairs)")
    for ax in axes:
        ax.set_yscale("log")
        ax.set_ylabel("relative L2 error of max(0, n.s) V")
        ax.grid(alpha=0.3, which="both")
    axes[0].legend(fontsize=7)
    kit.finish_figure(fig, path, f"visibility maps: shadow error against storage and bake cost (targets dotted; "
                                 f"auto = {chosen})")


def run(args) -> int:
    quick = args.quick
    resolutions = _parse_res(args.res, quick)
    n_vertices = args.vertices if args.vertices is not None else (300 if quick else 3000)
    repeats = args.repeats if args.repeats is not None else (1 if quick else 3)
    n_suns = args.suns if args.suns is not None else (2 if quick else 8)
    check_flag(n_vertices, "--vertices", 1)
    check_flag(repeats, "--repeats", 1)
    check_flag(n_suns, "--suns", 1)
    kit.pyplot(NAME)
    out = kit.out_dir(args)
    meshes = [kit.decimated(kit.scene_mesh("sphere"), 600 if quick else None)]
    bunny = kit.real_mesh(600 if quick else 100000)
    if bunny is not None:
        meshes.append(bunny)
    rows = []
    for sm in meshes:
        print(f"study visibility: {sm.source}", flush=True)
        rows += measure(sm, resolutions, n_vertices, repeats, n_suns)
    from ..bake import AUTO_VISIBILITY_RES

    chosen = pick(rows)
    header = ["mesh", "vertices", "res", "bytes_per_vertex", "bake_ratio", "base_seconds", "maps_seconds",
              "light_radius_deg", "rel_error", "gross_fraction"]
    kit.write_csv(out / "visibility.csv", header, rows)
    chart(rows, out / "visibility.png", chosen)
    lines = ["# Visibility maps: storage and bake cost against the shadow error", "",
             f"Meshes: {'; '.join(sm.source for sm in meshes)}. {n_suns} light directions (elevations 8-75°), "
             f"error on {n_vertices} vertices per mesh against {TRUTH_RAYS} traced rays per vertex over the "
             f"light's disk; bake times are medians of {repeats} interleaved pairs with the default shadowed bake "
             "(256 samples, 4 bands) on this machine's shared cores: quote the ratios only.", "",
             "| mesh | N | bytes/vertex | bake ratio | light radius (°) | rel. error | gross |",
             "|---|---:|---:|---:|---:|---:|---:|"]
    lines += [f"| {r[0]} | {r[2]} | {r[3]} | {kit.fmt(r[4])} | {kit.fmt(r[7])} | {kit.fmt(r[8])} | {kit.fmt(r[9])} |"
              for r in rows]
    lines += ["", f"Picked for `--visibility auto`: N = {chosen} (lowest sun error within {TARGET_BYTES} bytes per "
                  f"vertex and {TARGET_BAKE_RATIO:g}x the default bake on every mesh); the baker's "
                  f"AUTO_VISIBILITY_RES is {AUTO_VISIBILITY_RES}."]
    kit.write_text(out / "visibility.md", "\n".join(lines) + "\n")
    print("\n".join(lines[-1:]))
    print(f"wrote visibility.csv, visibility.png and visibility.md in {out}")
    return 0
