"""Chart 4: cost scaling — bake time against vertices, samples and triangles; relight time against vertices.

Each sweep varies one thing and holds the others:

* **vertices** — one mesh (the procedural rock, :func:`prtbake.procedural.rock`,
  at ``--mesh-subdivisions``: 40962 vertices, 81920 triangles), of which
  the first V vertices are baked (the coarser icosphere levels come first,
  so every subset is spread evenly over the surface); the others are marked
  orphans, which the baker skips (as ``prtbake bench bake --max-vertices``
  does), so the triangles the rays see stay fixed.  Shadowed, ``--samples``.
  A second series bakes whole rocks of increasing subdivision in the
  interreflected mode (one bounce): there V and triangles grow together
  (a closed mesh has F ≈ 2V), and a subset would be wrong for bounces.
* **samples** — the rock at 4 subdivisions (2562 vertices), all baked,
  shadowed, S from 16 to 8192.
* **triangles** — the same first ``--fixed-vertices`` vertices baked on
  rocks of increasing subdivision (same shape, finer tessellation: 1280 …
  327680 triangles).  Wall time includes everything the bake does per mesh
  (scene build, duplicate search over all vertices); the time inside
  Embree (``meta.timing.ray_seconds``, summed over threads) isolates the
  per-ray cost.
* **relight** — :func:`prtbake.relight.relight` of random transfer (4 bands,
  grey (v, 16) and coloured (v, 3, 16), float32) under one light, V from 10³
  to 10⁶.

Times are medians of ``--repeats`` runs (the machine is shared).  The
exponents are least-squares slopes of log time on log size over the range
named in ``scaling_fits.csv`` (small sizes, where fixed per-call costs
dominate, are left out of the fit and shown).

Writes ``scaling.csv``, ``scaling_fits.csv``, ``scaling.png`` and ``scaling.md``.
"""

from __future__ import annotations

import time

import numpy as np

from . import kit
from ..validate import check_flag

NAME = "scaling"
HELP = "bake time against vertices, samples and triangles; relight time against vertices; fitted exponents"


def add_arguments(p):
    p.add_argument("--repeats", type=int, default=3, help="runs per point; medians are reported (default 3)")
    p.add_argument("--samples", type=int, default=256, help="samples of the vertex and triangle sweeps (default 256)")
    p.add_argument("--mesh-subdivisions", type=int, default=6,
                   help="rock subdivisions of the vertex sweep's mesh (default 6: 40962 vertices)")
    p.add_argument("--fixed-vertices", type=int, default=2562,
                   help="vertices baked in the triangle sweep (default 2562)")


def _plan(args):
    if args.quick:
        return dict(repeats=2, samples=128, v_mesh=4, v_subsets=[162, 642, 2562], ir_subdivs=[], s_mesh=3,
                    s_counts=[16, 64, 256, 1024], f_subdivs=[2, 3, 4, 5], f_fixed=162,
                    relight_sizes=[10 ** 3, 10 ** 4, 10 ** 5], fit_v_min=642, fit_s_min=64, fit_r_min=10 ** 3)
    check_flag(args.repeats, "--repeats")
    check_flag(args.samples, "--samples")
    if not 2 <= args.mesh_subdivisions <= 7:
        raise ValueError(f"--mesh-subdivisions must be between 2 and 7, got {args.mesh_subdivisions}")
    nv = 10 * 4 ** args.mesh_subdivisions + 2
    subsets = [10 * 4 ** k + 2 for k in range(2, args.mesh_subdivisions + 1)]
    if not 1 <= args.fixed_vertices <= 2562:
        raise ValueError(f"--fixed-vertices must be between 1 and 2562, got {args.fixed_vertices}")
    return dict(repeats=args.repeats, samples=args.samples, v_mesh=args.mesh_subdivisions,
                v_subsets=[s for s in subsets if s <= nv], ir_subdivs=[2, 3, 4, 5], s_mesh=4,
                s_counts=[16, 64, 256, 1024, 4096, 8192], f_subdivs=[4, 5, 6, 7], f_fixed=args.fixed_vertices,
                relight_sizes=[10 ** 3, 10 ** 4, 10 ** 5, 10 ** 6], fit_v_min=642, fit_s_min=256,
                fit_r_min=10 ** 4)


def _rock(k):
    from ..mesh import Mesh
    from ..procedural import rock

    d = rock(k)
    return Mesh.from_arrays(d["vertices"], d["faces"], d["normals"], d["albedo"], source=f"procedural rock({k})")


def _subset(mesh, n):
    """The mesh with only its first n vertices baked (the rest orphans: skipped by the baker)."""
    import copy

    m = copy.copy(mesh)
    orphan = np.ones(mesh.n_vertices, dtype=bool)
    orphan[:n] = False
    m.orphan = np.asarray(mesh.orphan) | orphan
    return m


def _bake_point(mesh, repeats, **kw):
    times, ray_s, rays = [], [], 0
    for r in range(repeats):
        t, tf = kit.timed_bake(mesh, seed=r, **kw)
        times.append(t)
        ray_s.append(tf.meta["timing"]["ray_seconds"])
        rays = tf.meta["rays"]
    return times, ray_s, rays


def _time_call(f, repeats, min_time=0.02):
    """Median over ``repeats`` of the per-call time of f, each measured over enough calls to last min_time."""
    f()
    n = 1
    while True:
        t0 = time.perf_counter()
        for _ in range(n):
            f()
        dt = time.perf_counter() - t0
        if dt >= min_time or n >= 1 << 16:
            break
        n *= 2
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(n):
            f()
        out.append((time.perf_counter() - t0) / n)
    return out


def measure(plan, log=print):
    from ..bake import DEFAULT_BANDS
    from ..relight import relight

    rows = []
    R = plan["repeats"]

    def add(sweep, series, mesh, V, S, times, ray_s, rays):
        rows.append(dict(sweep=sweep, series=series, baked_vertices=V, triangles=int(len(mesh.faces)),
                         mesh_vertices=int(mesh.n_vertices), samples=S, repeats=len(times),
                         time_median_s=kit.median(times), time_min_s=min(times), time_max_s=max(times),
                         ray_seconds_median=kit.median(ray_s) if ray_s else float("nan"), rays=rays,
                         ns_per_ray=1e9 * kit.median(ray_s) / rays if rays else float("nan")))

    # vertices: one mesh, growing baked subset
    big = _rock(plan["v_mesh"])
    kit.warm_up(_rock(2))
    for V in plan["v_subsets"]:
        m = _subset(big, V)
        times, ray_s, rays = _bake_point(m, R, n_bands=DEFAULT_BANDS, samples=plan["samples"])
        add("vertices", "shadowed, fixed mesh", m, V, plan["samples"], times, ray_s, rays)
    log(f"[scaling] vertex sweep done ({len(plan['v_subsets'])} points)")
    for k in plan["ir_subdivs"]:
        m = _rock(k)
        times, ray_s, rays = _bake_point(m, R, n_bands=DEFAULT_BANDS, samples=plan["samples"],
                                         mode="interreflected", bounces=1)
        add("vertices", "interreflected (1 bounce), whole mesh", m, m.n_vertices, plan["samples"], times, ray_s,
            rays)
    # samples
    ms = _rock(plan["s_mesh"])
    for S in plan["s_counts"]:
        reps = R if S <= 1024 else max(1, R - 1)
        times, ray_s, rays = _bake_point(ms, reps, n_bands=DEFAULT_BANDS, samples=S)
        add("samples", "shadowed", ms, ms.n_vertices, S, times, ray_s, rays)
    log("[scaling] sample sweep done")
    # triangles: fixed baked vertices, finer tessellations of the same rock
    for k in plan["f_subdivs"]:
        m = _subset(_rock(k), plan["f_fixed"])
        times, ray_s, rays = _bake_point(m, R, n_bands=DEFAULT_BANDS, samples=plan["samples"])
        add("triangles", "shadowed, fixed baked vertices", m, plan["f_fixed"], plan["samples"], times, ray_s, rays)
    log("[scaling] triangle sweep done")
    # relight
    rng = np.random.default_rng(3)
    c = DEFAULT_BANDS ** 2
    L = rng.normal(size=(c, 3))
    for V in plan["relight_sizes"]:
        for series, shape in (("grey (v, 16)", (V, c)), ("coloured (v, 3, 16)", (V, 3, c))):
            T = rng.normal(size=shape).astype(np.float32)
            ts = _time_call(lambda T=T: relight(T, L), max(3, R))
            rows.append(dict(sweep="relight", series=series, baked_vertices=V, triangles=0, mesh_vertices=V,
                             samples=0, repeats=len(ts), time_median_s=kit.median(ts), time_min_s=min(ts),
                             time_max_s=max(ts), ray_seconds_median=float("nan"), rays=0,
                             ns_per_ray=float("nan")))
    log("[scaling] relight sweep done")
    return rows


def fits(rows, plan):
    """One fitted exponent per (sweep, series, what) over its stated range."""
    out = []

    def fit(sweep, series, xkey, ykey, xmin, quantity):
        pts = [r for r in rows if r["sweep"] == sweep and r["series"] == series and r[xkey] >= xmin]
        if len(pts) < 2:
            return
        x = [r[xkey] for r in pts]
        y = [r[ykey] for r in pts]
        slope, se, icpt = kit.loglog_fit(x, y)
        out.append(dict(quantity=quantity, sweep=sweep, series=series, x=xkey, y=ykey, exponent=slope, stderr=se,
                        intercept=icpt, x_min=min(x), x_max=max(x), n_points=len(pts)))

    def marginal(sweep, series, xkey, quantity):
        """Slope of t − t₀ (t₀: the time of the series' smallest point, its fixed cost) where t > 1.5 t₀."""
        pts = sorted([r for r in rows if r["sweep"] == sweep and r["series"] == series], key=lambda r: r[xkey])
        if len(pts) < 3:
            return
        t0 = pts[0]["time_median_s"]
        use = [r for r in pts[1:] if r["time_median_s"] > 1.5 * t0]
        if len(use) < 2:
            return
        x = [r[xkey] for r in use]
        slope, se, icpt = kit.loglog_fit(x, [r["time_median_s"] - t0 for r in use])
        out.append(dict(quantity=quantity, sweep=sweep, series=series, x=xkey, y="time_above_smallest_s",
                        exponent=slope, stderr=se, intercept=icpt, x_min=min(x), x_max=max(x), n_points=len(use)))

    fit("vertices", "shadowed, fixed mesh", "baked_vertices", "time_median_s", plan["fit_v_min"],
        "bake time vs baked vertices (fixed mesh)")
    marginal("vertices", "shadowed, fixed mesh", "baked_vertices",
             "bake time above the fixed cost vs baked vertices (fixed mesh)")
    fit("vertices", "interreflected (1 bounce), whole mesh", "baked_vertices", "time_median_s", plan["fit_v_min"],
        "interreflected bake time vs vertices (whole meshes)")
    fit("samples", "shadowed", "samples", "time_median_s", plan["fit_s_min"], "bake time vs samples")
    marginal("samples", "shadowed", "samples", "bake time above the fixed cost vs samples")
    fit("triangles", "shadowed, fixed baked vertices", "triangles", "time_median_s", 0,
        "bake wall time vs triangles (fixed baked vertices)")
    fit("triangles", "shadowed, fixed baked vertices", "triangles", "ns_per_ray", 0,
        "time per ray inside Embree vs triangles")
    for series in ("grey (v, 16)", "coloured (v, 3, 16)"):
        fit("relight", series, "baked_vertices", "time_median_s", plan["fit_r_min"],
            f"relight time vs vertices, {series}")
    return out


def chart(out, rows, fit_rows):
    plt = kit.pyplot(NAME)
    from matplotlib.ticker import NullFormatter

    fig, axes = plt.subplots(2, 2, figsize=(8.6, 6.4))
    panels = [
        (axes[0][0], "vertices", "baked_vertices", "time_median_s", "baked vertices", "bake wall time [s]",
         "bake time vs vertices"),
        (axes[0][1], "samples", "samples", "time_median_s", "samples per vertex", "bake wall time [s]",
         "bake time vs samples (2562 vertices)"),
        (axes[1][0], "triangles", "triangles", "time_median_s", "triangles", "time [s]",
         "bake time vs triangles (fixed baked vertices)"),
        (axes[1][1], "relight", "baked_vertices", "time_median_s", "vertices", "relight time [s]",
         "relight time vs vertices (4 bands)"),
    ]
    for ax, sweep, xk, yk, xl, yl, title in panels:
        series = list(dict.fromkeys(r["series"] for r in rows if r["sweep"] == sweep))
        for i, s in enumerate(series):
            pts = sorted([r for r in rows if r["sweep"] == sweep and r["series"] == s], key=lambda r: r[xk])
            x = np.array([r[xk] for r in pts], dtype=float)
            y = np.array([r[yk] for r in pts])
            lo = np.array([r["time_min_s"] for r in pts])
            hi = np.array([r["time_max_s"] for r in pts])
            f = next((q for q in fit_rows if q["sweep"] == sweep and q["series"] == s and q["y"] == yk), None)
            fm = next((q for q in fit_rows if q["sweep"] == sweep and q["series"] == s
                       and q["y"] == "time_above_smallest_s"), None)
            lab = s + (f" (slope {f['exponent']:.2f}" if f else "") + \
                (f"; above fixed cost {fm['exponent']:.2f})" if fm else ")" if f else "")
            ax.errorbar(x, y, yerr=[y - lo, hi - y], marker="os^v"[i % 4], ms=4, lw=1, capsize=2, label=lab,
                        color=f"C{i}")
            if f:
                xx = np.array([f["x_min"], f["x_max"]], dtype=float)
                ax.plot(xx, np.exp(f["intercept"]) * xx ** f["exponent"], color=f"C{i}", ls="--", lw=0.8)
        if sweep == "triangles":
            pts = sorted([r for r in rows if r["sweep"] == sweep], key=lambda r: r[xk])
            x = np.array([r[xk] for r in pts], dtype=float)
            y = np.array([r["ray_seconds_median"] for r in pts])
            f = next((q for q in fit_rows if q["sweep"] == sweep and q["y"] == "ns_per_ray"), None)
            ax.plot(x, y, marker="s", ms=4, lw=1, color="C3",
                    label="time inside Embree (thread-seconds)" + (f" (per ray: slope {f['exponent']:.2f})"
                                                                   if f else ""))
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.set_xlabel(xl, fontsize=8)
        ax.set_ylabel(yl, fontsize=8)
        ax.set_title(title, fontsize=9)
        ax.tick_params(labelsize=7)
        ax.grid(True, which="both", alpha=0.2)
        ax.legend(fontsize=6.5, loc="upper left")
    return kit.finish_figure(fig, out / "scaling.png",
                             "Cost scaling (medians; bars: min-max of the repeats; dashed: fitted power law)")


COLUMNS = ["sweep", "series", "baked_vertices", "triangles", "mesh_vertices", "samples", "repeats", "time_median_s",
           "time_min_s", "time_max_s", "ray_seconds_median", "rays", "ns_per_ray"]
FIT_COLUMNS = ["quantity", "sweep", "series", "x", "y", "exponent", "stderr", "intercept", "x_min", "x_max",
               "n_points"]


def summary(rows, fit_rows, plan, seconds, png):
    f = kit.fmt
    lines = ["# Cost scaling (Chart 4)", "",
             f"Medians of {plan['repeats']} runs per point (fewer at the largest sample counts; see `repeats`); "
             "this 2-core machine was shared with other jobs, so the min–max bars are part of the result. "
             f"Bakes: n_bands 4, default sampler, all cores, {plan['samples']} samples unless the sweep varies them. "
             f"Study wall time: {seconds:.0f} s.", "",
             "| quantity | exponent (log-log slope) | ± s.e. | fitted over | points |", "|---|---|---|---|---|"]
    for q in fit_rows:
        lines.append(f"| {q['quantity']} | {q['exponent']:.3f} | {f(q['stderr'], 2)} | "
                     f"{q['x']} {f(q['x_min'])}–{f(q['x_max'])} | {q['n_points']} |")
    lines += ["",
              "'above the fixed cost' fits t − t₀, t₀ being the time of the sweep's smallest point (what a bake "
              "costs "
              "before its rays: thread start-up, scene build, the per-mesh duplicate search), over the points "
              "where t > 1.5 t₀. "
              "Reading: bake time is linear in the rays (vertices × samples) once they dominate the fixed cost of a "
              "call (thread start-up, scene build, the per-mesh duplicate search); at fixed baked vertices the "
              "wall time grows with the mesh only through that per-mesh work and the BVH depth, and the time per "
              "ray inside Embree grows far slower than the triangle count (a BVH: about log F). Relighting is one "
              "BLAS product, linear in vertices once past the per-call overhead.", ""]
    lines.append(f"![scaling]({png.name})")
    return "\n".join(lines) + "\n"


def run(args) -> int:
    t0 = time.perf_counter()
    plan = _plan(args)
    kit.pyplot(NAME)  # fail before the work when matplotlib is missing
    out = kit.out_dir(args)
    rows = measure(plan)
    fit_rows = fits(rows, plan)
    kit.write_csv(out / "scaling.csv", COLUMNS, [[r[c] for c in COLUMNS] for r in rows])
    kit.write_csv(out / "scaling_fits.csv", FIT_COLUMNS, [[q[c] for c in FIT_COLUMNS] for q in fit_rows])
    png = chart(out, rows, fit_rows)
    text = summary(rows, fit_rows, plan, time.perf_counter() - t0, png)
    kit.write_text(out / "scaling.md", text)
    print(text)
    return 0
