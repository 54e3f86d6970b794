"""``prtbake study visibility``: storage and bake cost of the visibility maps against the sun-shadow error.

For each mesh (the demo scene, ``scenes/sphere.toml``, and the bunny of the
shared data when present) and each map resolution N the study

* times the bake with ``visibility=N`` against the default shadowed bake,
  interleaved in pairs in the same run (:func:`prtbake.bench.interleaved`),
  in wall time and in this process's CPU time (all its threads): where other
  work shares the cores, the wall ratio moves with that work's load from one
  pair to the next while the CPU ratio measures the bakes' own work, so the
  pick uses the median CPU ratio of the pairs;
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
import time
from typing import NamedTuple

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


class Row(NamedTuple):
    """One mesh, resolution and light radius of the study (a row of visibility.csv)."""

    mesh: str
    vertices: int
    res: int
    bytes_per_vertex: int
    bake_cpu_ratio: float  # median over the pairs of CPU(maps) / CPU(default bake)
    bake_wall_ratio: float  # the same in wall time
    base_seconds: float  # median wall seconds of the default bake
    maps_seconds: float  # and of the bake with maps
    light_radius_deg: float
    rel_error: float  # ‖cos·(V_map − V_true)‖ / ‖cos·V_true‖ over the subset and the light directions
    gross_fraction: float  # lit vertices whose V is off by more than ½
    coarse_step: int  # the pass's coarse lattice spacing (1: every cell traced)
    rays_per_vertex: float  # rays the map pass traced per baked vertex
    full_rel_error: float  # rel_error of the same maps with every cell traced (step 1)
    cells_differing: float  # fraction of the baked vertices' cells whose bit differs from the full trace
    vertices_differing: float  # fraction of baked vertices with at least one such cell


def add_arguments(p):
    p.add_argument("--res", default=None,
                   help="comma-separated map resolutions (default 16,24,32,40,48,64,90; quick 8,48)")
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
        self.inverse = inverse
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

    def full_maps(self, res: int):
        """(maps of every mesh vertex, (u, bytes) bits of the baked vertices) with every cell traced (step 1)."""
        import dataclasses

        from ..bake.vismap import vismap_chunk
        from ..visibility import VisibilityMaps, map_bytes

        plan = dataclasses.replace(self.plan, st=dataclasses.replace(self.plan.st, visibility=res))
        bits = np.zeros((len(self.plan.order), map_bytes(res)), dtype=np.uint8)
        for k in range(plan.n_chunks):
            r = vismap_chunk(plan, k, step=1)
            bits[r.ids] = r.bits
        return VisibilityMaps(np.ascontiguousarray(bits[np.maximum(self.inverse, 0)]), res), bits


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
        return [8, 48] if quick else [16, 24, 32, 40, 48, 64, 90]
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


def measure(sm, resolutions, n_vertices: int, repeats: int, n_suns: int, log=print) -> list:
    """The :class:`Row` s of one mesh: each resolution, each light radius."""
    from ..bake import bake
    from ..bake.vismap import coarse_step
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
        cpu = {"base": [], "maps": []}

        def timed(key, **kw):
            c0 = time.process_time()
            tf = bake(mesh, seed=0, **kw)
            cpu[key].append(time.process_time() - c0)
            return tf

        def with_maps(res=res):
            held["tf"] = timed("maps", visibility=res)

        t_base, t_maps = interleaved(lambda: timed("base"), with_maps, repeats, alternate=True)
        # the first call of each is interleaved's untimed warm-up
        cpu_ratio = float(np.median(np.array(cpu["maps"][1:]) / np.array(cpu["base"][1:])))
        wall_ratio = float(np.median(t_maps / t_base))
        maps = held["tf"].visibility
        step = coarse_step(res)
        n_baked = len(truth.plan.order)
        rays = held["tf"].meta["visibility"]["rays"] / n_baked
        full, full_bits = truth.full_maps(res) if step > 1 else (maps, None)
        if full_bits is None:
            cells = verts = 0.0
        else:  # the baked vertices' own rows (each unique vertex once)
            rep_rows = np.flatnonzero(truth.inverse >= 0)[np.unique(truth.inverse[truth.inverse >= 0],
                                                                     return_index=True)[1]]
            diff = np.unpackbits(maps.bits[rep_rows] ^ full_bits[truth.inverse[rep_rows]], axis=1,
                                 count=res * res)
            cells, verts = float(diff.mean()), float(diff.any(axis=1).mean())
        for radius in RADII:
            err, gross = shadow_errors(maps, truth, suns, radius, P)
            full_err = err if full is maps else shadow_errors(full, truth, suns, radius, P)[0]
            rows.append(Row(sm.name, mesh.n_vertices, res, map_bytes(res), cpu_ratio, wall_ratio,
                            float(np.median(t_base)), float(np.median(t_maps)), math.degrees(radius), err, gross,
                            step, rays, full_err, cells, verts))
        log(f"  {sm.name} N={res} (step {step}, {rays:.0f} rays/vertex): {map_bytes(res)} B/vertex, bake "
            f"x{cpu_ratio:.2f} CPU (x{wall_ratio:.2f} wall), sun error {rows[-2].rel_error:.3f} (full trace "
            f"{rows[-2].full_rel_error:.3f}), 3-degree light error {rows[-1].rel_error:.3f}; cells differing from "
            f"the full trace {cells:.2e}, vertices {verts:.3f}")
    return rows


def _is_sun(r: Row) -> bool:
    return abs(r.light_radius_deg - math.degrees(RADII[0])) < 1e-9


def pick(rows) -> int | None:
    """The resolution with the lowest sun error (worst over the meshes) within both targets on every mesh."""
    by_res: dict = {}
    for r in rows:
        by_res.setdefault(r.res, []).append(r)
    ok = {res: max(r.rel_error for r in rr if _is_sun(r)) for res, rr in by_res.items()
          if all(r.bytes_per_vertex <= TARGET_BYTES and r.bake_cpu_ratio <= TARGET_BAKE_RATIO for r in rr)}
    return min(ok, key=lambda k: (ok[k], k)) if ok else None


def chart(rows, path, chosen):
    plt = kit.pyplot(NAME)
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    meshes = sorted({r.mesh for r in rows})
    for mi, name in enumerate(meshes):
        for ri, radius in enumerate(RADII):
            rr = sorted((r for r in rows if r.mesh == name and abs(r.light_radius_deg - math.degrees(radius)) < 1e-9),
                        key=lambda r: r.res)
            if not rr:
                continue
            style = dict(ls="-" if ri == 0 else "--", marker="os"[mi % 2],
                         label=f"{name}, {math.degrees(radius):.3g}° light")
            for ax, x in ((axes[0], [r.bytes_per_vertex for r in rr]), (axes[1], [r.bake_cpu_ratio for r in rr])):
                ax.plot(x, [r.rel_error for r in rr], **style)
                if ri == 0:
                    for xi, r in zip(x, rr):
                        ax.annotate(str(r.res), (xi, r.rel_error), fontsize=7, xytext=(3, 3),
                                    textcoords="offset points")
    axes[0].axvline(TARGET_BYTES, color="grey", lw=0.8, ls=":")
    axes[0].set_xscale("log")
    axes[0].set_xlabel("storage per vertex (bytes; labels: N)")
    axes[1].axvline(TARGET_BAKE_RATIO, color="grey", lw=0.8, ls=":")
    axes[1].set_xlabel("bake CPU time / default shadowed bake (median of pairs)")
    for ax in axes:
        ax.set_yscale("log")
        ax.set_ylabel("relative L2 error of max(0, n.s) V")
        ax.grid(alpha=0.3, which="both")
    axes[0].legend(fontsize=7)
    kit.finish_figure(fig, path, f"visibility maps: shadow error against storage and bake cost (targets dotted; "
                                 f"auto = {chosen})")


def run(args) -> int:
    kit.pyplot(NAME)  # a missing matplotlib costs nothing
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
    kit.write_csv(out / "visibility.csv", list(Row._fields), rows)
    chart(rows, out / "visibility.png", chosen)
    lines = ["# Visibility maps: storage and bake cost against the shadow error", "",
             f"Meshes: {'; '.join(sm.source for sm in meshes)}. {n_suns} light directions (elevations 8-75°), "
             f"error on {n_vertices} vertices per mesh against {TRUTH_RAYS} traced rays per vertex over the "
             f"light's disk; bake costs are medians of {repeats} interleaved pairs with the default shadowed bake "
             "(256 samples, 4 bands) on this machine's shared cores, in this process's CPU time and in wall "
             "time: quote the ratios only.", "",
             "| mesh | N | step | rays/vertex | bytes/vertex | bake ratio (CPU) | (wall) | light radius (°) | "
             "rel. error | (full trace) | gross | cells ≠ full | vertices ≠ full |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    lines += [f"| {r.mesh} | {r.res} | {r.coarse_step} | {r.rays_per_vertex:.0f} | {r.bytes_per_vertex} | "
              f"{kit.fmt(r.bake_cpu_ratio)} | {kit.fmt(r.bake_wall_ratio)} | {kit.fmt(r.light_radius_deg)} | "
              f"{kit.fmt(r.rel_error)} | {kit.fmt(r.full_rel_error)} | {kit.fmt(r.gross_fraction)} | "
              f"{kit.fmt(r.cells_differing)} | {kit.fmt(r.vertices_differing)} |" for r in rows]
    lines += ["", f"Picked for `--visibility auto`: N = {chosen} (lowest sun error within {TARGET_BYTES} bytes per "
                  f"vertex and {TARGET_BAKE_RATIO:g}x the default bake's CPU time on every mesh); the baker's "
                  f"AUTO_VISIBILITY_RES is {AUTO_VISIBILITY_RES}."]
    kit.write_text(out / "visibility.md", "\n".join(lines) + "\n")
    print(lines[-1])
    print(f"wrote visibility.csv, visibility.png and visibility.md in {out}")
    return 0
