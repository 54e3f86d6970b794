"""Chart 1: what each second of baking buys — bake error against wall time, per sampler.

For each mesh (scenes from ``scenes/`` and a real mesh of ../shared/data,
decimated to stay in budget) and each mode (shadowed, interreflected with
one bounce), every sampler of :data:`prtbake.sampling.SAMPLERS` bakes at
sample counts 16 … 4096, and the adaptive sampler (``samples="auto"``, the
default sampler in batches) at a range of tolerances.  Each setting is baked
with several seeds: the wall time is the **median** over those runs (this
machine is shared, see the markdown), the error the **root mean square** over seeds (each seed draws one
direction set shared by every vertex, turned per vertex about its normal, so
one bake's errors are correlated across vertices and a single seed is a
noisy measurement of the expected error).

Two errors per bake:

(a) transfer-vector relative L2, ‖T − T_ref‖ / ‖T_ref‖ over all vertices,
    against a converged reference: the mean of two independent bakes with
    the default sampler at ``--ref-samples`` directions.  Its own error is
    estimated from the two replicates' spread (:class:`prtbake.study.kit.Reference`); it is
    reported, drawn as a floor, and subtracted in quadrature in the
    ``*_corrected`` column (test bake and reference are independent).
(b) relit radiance under a real probe: for shadowed bakes the relative
    RMSE of luminance against the per-pixel ground truth
    (:func:`prtbake.study.kit.pixel_yardstick`: Monte Carlo at every pixel's
    own point of a ``--gt-size`` image, no SH and no interpolation between
    vertices, its own noise taken out) — this includes the band-limit error
    of ``n_bands`` and what the mesh's interpolation misses between its
    vertices, drawn as the floor the converged reference reaches; for
    interreflected bakes (the truth is direct light only) the relative L2
    against the relit converged reference.

The Pareto front (settings no other setting beats in both time and error)
is drawn per panel, and the default setting
(:data:`prtbake.bake.DEFAULT_SAMPLER` at :data:`prtbake.bake.DEFAULT_SAMPLES`)
is checked against it: "on the front within noise" means no other setting
is both faster by more than the timing noise and lower in error by more
than the error noise (both measured from the repeats, with floors of 10 %
in time and 5 % in error).

Writes ``pareto.csv`` (one row per setting), ``pareto_references.csv``,
``pareto_default.csv`` (the default check), ``pareto-transfer.png``,
``pareto-relit.png`` and ``pareto.md``.
"""

from __future__ import annotations

import math
import time

import numpy as np

from . import kit
from ..validate import check_flag, int_list, positive_float_list

NAME = "pareto"
HELP = "bake error against wall time per sampler and sample count; the Pareto front and the default"

MODES = ("shadowed", "interreflected")
#: colours/markers per sampler on the charts
_STYLE = {"uniform": ("C0", "o"), "cosine": ("C1", "s"), "stratified": ("C2", "^"), "sobol": ("C3", "v"),
          "adaptive": ("C4", "D")}
#: noise floors of the default check (relative)
TIME_NOISE_FLOOR = 0.10
ERROR_NOISE_FLOOR = 0.05


def add_arguments(p):
    p.add_argument("--scenes", default="sphere,rock", help="scene names from scenes/ (default sphere,rock)")
    p.add_argument("--real-mesh", default=kit.REAL_MESH,
                   help=f"mesh file of ../shared/data/meshes, or 'none' (default {kit.REAL_MESH})")
    p.add_argument("--real-vertices", type=int, default=1800,
                   help="decimate the real mesh to at most this many vertices (default 1800)")
    p.add_argument("--counts", default="16,64,256,1024,4096", help="fixed sample counts (default 16,64,256,1024,4096)")
    p.add_argument("--tols", default="0.05,0.02,0.01", help="tolerances of the adaptive sampler")
    p.add_argument("--repeats", type=int, default=4,
                   help="seeds per setting at <= 64 samples (one fewer at 256, half as many at 1024, one above, "
                        "one per adaptive tolerance; default 4)")
    p.add_argument("--ref-samples", type=int, default=8192,
                   help="samples of each of the two reference replicates, shadowed (default 8192)")
    p.add_argument("--ref-samples-ir", type=int, default=8192,
                   help="the same for interreflected (default 8192)")
    p.add_argument("--gt-size", default="96x72", help="per-pixel ground truth's image size (default 96x72)")
    p.add_argument("--gt-samples", type=int, default=512,
                   help="per-pixel ground truth's samples per pixel, both halves (default 512)")
    p.add_argument("--modes", default=",".join(MODES), help="modes (default shadowed,interreflected)")


def _rms(xs) -> float:
    """Root mean square over seeds: the estimate of √E[error²]."""
    return float(np.sqrt(np.mean(np.square(xs))))


def _reps(n, repeats):
    if n <= 64:
        return repeats
    if n <= 256:
        return max(1, repeats - 1)
    if n <= 1024:
        return max(1, (repeats + 1) // 2)
    return 1


def settings_from_args(args):
    """The study's plan (quick or full) as a dict."""
    if args.quick:
        return dict(scenes=["rock"], scene_vertices=900, real=None, real_vertices=600, counts=[16, 64, 256],
                    tols=[0.05, 0.02],
                    repeats=2, ref={"shadowed": 2048, "interreflected": 1024}, gt_size=(64, 48), gt_samples=256,
                    modes=list(MODES))
    modes = [m.strip() for m in args.modes.split(",") if m.strip()]
    for m in modes:
        if m not in MODES:
            raise ValueError(f"--modes: unknown mode {m!r} (known: {', '.join(MODES)})")
    check_flag(args.repeats, "--repeats")
    for flag, v in (("--ref-samples", args.ref_samples), ("--ref-samples-ir", args.ref_samples_ir),
                    ("--gt-samples", args.gt_samples),
                    ("--real-vertices", args.real_vertices)):
        check_flag(v, flag, 2)
    if args.gt_samples < 4 or args.gt_samples % 2:
        raise ValueError(f"--gt-samples must be even and at least 4 (two halves), got {args.gt_samples}")
    from ..commands.render import parse_size
    return dict(scenes=kit.check_scenes(s.strip() for s in args.scenes.split(",") if s.strip()), scene_vertices=None,
                real=None if args.real_mesh.lower() == "none" else args.real_mesh,
                real_vertices=args.real_vertices, counts=int_list(args.counts, "--counts"),
                tols=positive_float_list(args.tols, "--tols"), repeats=args.repeats,
                ref={"shadowed": args.ref_samples, "interreflected": args.ref_samples_ir},
                gt_size=parse_size(args.gt_size, "--gt-size"), gt_samples=args.gt_samples, modes=modes)


def _meshes(plan):
    meshes = [kit.decimated(kit.scene_mesh(s), plan["scene_vertices"]) for s in plan["scenes"]]
    if plan["real"]:
        rm = kit.real_mesh(plan["real_vertices"], plan["real"])
        if rm is not None:
            meshes.append(rm)
    return meshes


def measure(plan, log=print):
    """Run the sweep; returns (rows, references, defaults, meta)."""
    from ..bake import DEFAULT_BANDS, DEFAULT_SAMPLER, DEFAULT_SAMPLES
    from ..lighting import project_probe
    from ..sampling import SAMPLERS

    bands = DEFAULT_BANDS
    image, probe_label = kit.probe_image("sun")
    meshes = _meshes(plan)
    rows, refs = [], []
    for sm in meshes:
        mesh = sm.mesh
        kit.warm_up(mesh)
        L = project_probe(image, bands, up=mesh.up)
        gt = None
        for mode in plan["modes"]:
            bounces = 1 if mode == "interreflected" else None
            ref = kit.reference_bake(mesh, mode=mode, n_bands=bands, samples=plan["ref"][mode], bounces=bounces)
            B_ref = kit.relit(ref.transfer, L)
            floor_gt = gt_noise = float("nan")
            if mode == "shadowed":
                gt = kit.pixel_yardstick(mesh, image, size=plan["gt_size"], samples=plan["gt_samples"], seed=7,
                                         probe_label=probe_label)
                floor_gt = gt.error(B_ref)
                gt_noise = gt.noise
            refs.append(dict(mesh=sm.name, mode=mode, ref_samples=ref.samples, replicates=len(ref.replicates),
                             ref_seconds=ref.seconds, ref_rel_error=ref.own_rel_error,
                             gt_pixels=gt.pixels if mode == "shadowed" else 0,
                             gt_samples=gt.samples if mode == "shadowed" else 0,
                             gt_noise=gt_noise, relit_floor_vs_gt=floor_gt,
                             n_vertices=sm.n_vertices, n_faces=sm.n_faces, source=sm.source))
            log(f"[pareto] {sm.name} {mode}: reference {ref.samples}x{len(ref.replicates)} in {ref.seconds:.1f} s, "
                f"own error {ref.own_rel_error:.2e}" + (f"; ground truth noise {gt_noise:.2e}, "
                                                         f"band-limit floor {floor_gt:.3f}" if gt else ""))
            configs = [(s, n, None) for s in SAMPLERS for n in plan["counts"]]
            configs += [("adaptive", "auto", tol) for tol in plan["tols"]]
            for sampler, n, tol in configs:
                reps = _reps(n, plan["repeats"]) if n != "auto" else 1
                times, e_t, e_gt, e_rr, used = [], [], [], [], []
                for r in range(reps):
                    kw = dict(n_bands=bands, mode=mode, bounces=bounces, samples=n)
                    kw["sampler"] = DEFAULT_SAMPLER if sampler == "adaptive" else sampler
                    if tol is not None:
                        kw["tol"] = tol
                    t, tf = kit.timed_bake(mesh, seed=1 + r, **kw)
                    T = tf.transfer.astype(np.float64)
                    times.append(t)
                    e_t.append(kit.rel_l2(T, ref.transfer))
                    B = kit.relit(T, L)
                    e_rr.append(kit.rel_l2(B, B_ref))
                    if mode == "shadowed":
                        e_gt.append(gt.error(B))
                    sa = tf.meta.get("samples_auto")
                    used.append(sa["mean"] if sa else float(n))
                et = _rms(e_t)
                rows.append(dict(
                    mesh=sm.name, mode=mode, sampler=sampler, samples=n, tol=tol if tol is not None else "",
                    mean_samples=float(np.mean(used)), repeats=reps, time_median_s=kit.median(times),
                    time_min_s=min(times), time_max_s=max(times), time_spread=kit.spread(times),
                    transfer_rel_l2=et, transfer_rel_l2_spread=float(np.std(e_t) / et) if et else 0.0,
                    transfer_rel_l2_corrected=math.sqrt(max(et * et - ref.own_rel_error ** 2, 0.0)),
                    relit_vs_gt=_rms(e_gt) if e_gt else float("nan"),
                    relit_vs_gt_spread=float(np.std(e_gt) / np.mean(e_gt)) if e_gt else float("nan"),
                    relit_vs_ref=_rms(e_rr),
                    is_default=(sampler == DEFAULT_SAMPLER and n == DEFAULT_SAMPLES)))
            log(f"[pareto] {sm.name} {mode}: {len(configs)} settings done")
    defaults = check_defaults(rows, plan)
    meta = dict(bands=bands, probe=probe_label, default_sampler=DEFAULT_SAMPLER, default_samples=DEFAULT_SAMPLES,
                meshes=[(m.name, m.source, m.n_vertices, m.n_faces) for m in meshes])
    return rows, refs, defaults, meta


def _metrics(mode):
    """(column, label) of the error measures of a mode, transfer first."""
    relit = ("relit_vs_gt", "relit vs ground truth") if mode == "shadowed" else \
        ("relit_vs_ref", "relit vs converged reference")
    return [("transfer_rel_l2", "transfer vs reference"), relit]


def check_defaults(rows, plan):
    """Mark the Pareto front per (mesh, mode, metric) and check the default against it."""
    out = []
    keys = sorted({(r["mesh"], r["mode"]) for r in rows}, key=lambda k: (plan["modes"].index(k[1]), k[0]))
    for mesh, mode in keys:
        group = [r for r in rows if r["mesh"] == mesh and r["mode"] == mode]
        times = [r["time_median_s"] for r in group]
        for col, label in _metrics(mode):
            errs = [r[col] for r in group]
            mask = kit.pareto_mask(times, errs)
            for r, m in zip(group, mask):
                r[f"front_{col}"] = bool(m)
            d = next((r for r in group if r["is_default"]), None)
            if d is None:
                continue
            tau = max(TIME_NOISE_FLOOR, d["time_spread"])
            sp = d.get(f"{col}_spread", 0.0)
            sp = sp if isinstance(sp, float) and math.isfinite(sp) else 0.0
            eps = max(ERROR_NOISE_FLOOR, 2.0 * sp)
            dominators = [r for r in group if r is not d and r["time_median_s"] < d["time_median_s"] * (1 - tau)
                          and r[col] < d[col] * (1 - eps)]
            strict = [r for r in group if r is not d and r["time_median_s"] <= d["time_median_s"] and r[col] < d[col]]
            best = min(dominators, key=lambda r: r[col]) if dominators else None
            out.append(dict(mesh=mesh, mode=mode, metric=col, metric_label=label, default_time_s=d["time_median_s"],
                            default_error=d[col], front_error_at_default_time=kit.front_error(
                                d["time_median_s"], times, errs),
                            on_strict_front=bool(d[f"front_{col}"]), strict_dominators=len(strict),
                            time_noise=tau, error_noise=eps, on_front_within_noise=best is None,
                            best_dominator=(f"{best['sampler']} {best['samples']}" + (f" tol {best['tol']}" if best[
                                'tol'] != "" else "")) if best else "",
                            best_dominator_time_s=best["time_median_s"] if best else float("nan"),
                            best_dominator_error=best[col] if best else float("nan")))
    return out


# ----------------------------------------------------------------------------
# charts and summary
# ----------------------------------------------------------------------------
def _panel(ax, group, col, title, floor=None, floor_label=None):
    for sampler, (color, marker) in _STYLE.items():
        pts = sorted([r for r in group if r["sampler"] == sampler], key=lambda r: r["mean_samples"])
        if not pts:
            continue
        ax.loglog([r["time_median_s"] for r in pts], [r[col] for r in pts], marker=marker, color=color, ms=4,
                  lw=1, label=sampler if sampler != "adaptive" else "adaptive (sobol, tol)")
        for r in (pts[0], pts[-1]) if sampler != "adaptive" else ():
            ax.annotate(str(r["samples"]), (r["time_median_s"], r[col]), fontsize=6, color=color,
                        xytext=(2, 2), textcoords="offset points")
    front = sorted([r for r in group if r.get(f"front_{col}")], key=lambda r: r["time_median_s"])
    if front:
        ax.step([r["time_median_s"] for r in front], [r[col] for r in front], where="post", color="k", lw=1.2,
                ls="--", label="Pareto front", zorder=1)
    d = next((r for r in group if r["is_default"]), None)
    if d is not None:
        ax.loglog([d["time_median_s"]], [d[col]], marker="*", ms=14, mfc="none", mec="k", mew=1.3, ls="none",
                  label="default (sobol 256)")
    if floor is not None and math.isfinite(floor):
        ax.axhline(floor, color="grey", ls=":", lw=1, label=floor_label)
    ax.set_title(title, fontsize=8)
    ax.tick_params(labelsize=7)
    from matplotlib.ticker import NullFormatter

    ax.xaxis.set_minor_formatter(NullFormatter())
    ax.yaxis.set_minor_formatter(NullFormatter())
    ax.grid(True, which="both", alpha=0.2)


def charts(out, rows, refs, plan):
    plt = kit.pyplot(NAME)
    meshes = list(dict.fromkeys(r["mesh"] for r in rows))
    modes = [m for m in plan["modes"] if any(r["mode"] == m for r in rows)]
    paths = []
    for which in ("transfer", "relit"):
        fig, axes = plt.subplots(len(modes), len(meshes), figsize=(max(6.0, 3.3 * len(meshes)), 2.9 * len(modes) + 0.6),
                                 squeeze=False)
        for i, mode in enumerate(modes):
            for j, mesh in enumerate(meshes):
                ax = axes[i][j]
                group = [r for r in rows if r["mesh"] == mesh and r["mode"] == mode]
                ref = next(x for x in refs if x["mesh"] == mesh and x["mode"] == mode)
                col, label = _metrics(mode)[0 if which == "transfer" else 1]
                if which == "transfer":
                    floor, fl = ref["ref_rel_error"], "reference's own error"
                elif mode == "shadowed":
                    floor, fl = ref["relit_floor_vs_gt"], "converged ref. vs GT (band limit)"
                else:
                    floor, fl = ref["ref_rel_error"], "reference's own error (transfer)"
                _panel(ax, group, col, f"{mesh}, {mode}: {label}", floor, fl)
                if i == len(modes) - 1:
                    ax.set_xlabel("bake wall time [s] (median)", fontsize=7)
                if j == 0:
                    ax.set_ylabel("relative L2 error", fontsize=7)
        handles, labels = axes[0][0].get_legend_handles_labels()
        fig.legend(handles, labels, loc="lower center", ncol=4, fontsize=7, frameon=False)
        paths.append(kit.finish_figure(fig, out / f"pareto-{which}.png",
                                       f"Bake error against wall time ({which}); {plan['bands_label']}",
                                       rect=(0, 0.07 if len(meshes) > 1 else 0.12, 1, 1)))
    return paths


def summary(rows, refs, defaults, meta, plan, seconds, pngs):
    f = kit.fmt
    lines = [
        "# Bake error against wall time (Chart 1)",
        "",
        "Meshes: " + "; ".join(f"{n} — {s}, {v} vertices, {fc} triangles" for n, s, v, fc in meta["meshes"]) + ".",
        f"n_bands {meta['bands']} (the default), interreflected = 1 bounce; probe for relit errors: {meta['probe']}.",
        f"Sample counts {plan['counts']}, adaptive tolerances {plan['tols']}; seeds per setting: {plan['repeats']} "
        f"at ≤ 64 samples, fewer above (see `repeats` in the CSV). Wall time = median over those runs of the whole "
        "`bake()` call (mesh already loaded, all cores); error = root mean square over the seeds. This 2-core "
        "machine was shared with other jobs: `time_spread` in the CSV is (max − min)/median of the repeats.",
        f"Study wall time: {seconds:.0f} s.",
        "",
        "## References and floors",
        "",
        "| mesh | mode | reference | its own error (transfer rel. L2) | GT noise | band-limit floor (ref. vs GT) |",
        "|---|---|---|---|---|---|",
    ]
    for x in refs:
        lines.append(f"| {x['mesh']} | {x['mode']} | sobol {x['ref_samples']} × {x['replicates']} seeds "
                     f"({x['ref_seconds']:.0f} s) | {f(x['ref_rel_error'])} | {f(x['gt_noise'])} | "
                     f"{f(x['relit_floor_vs_gt'])} |")
    lines += [
        "",
        "The reference is the mean of two independent bakes; its own error is estimated from their spread "
        "(‖A − B‖/2 / ‖mean‖). It suffices where it lies well below the errors it judges: the "
        "`transfer_rel_l2_corrected` column subtracts it in quadrature (the test bake and the reference are "
        "independent), which changes only the most-sampled points. The ground truth (direct light only, no SH) is "
        f"per pixel: Monte Carlo at every mesh pixel's own point of a {plan['gt_size'][0]}x{plan['gt_size'][1]} "
        f"image, {plan['gt_samples']} samples a pixel, the mean of two independent halves; its noise is their "
        "half-difference, taken out of every relit error against it (relative RMSE of luminance over the mesh "
        "pixels). Relit errors against it include the band limit of n_bands = "
        f"{meta['bands']} and what interpolating between the vertices misses (the floor column), so beyond a few "
        "hundred samples more rays buy nothing there.",
        "",
        "## Is the default on the front?",
        "",
        f"Default: {meta['default_sampler']} at {meta['default_samples']} samples. 'Within noise': no setting is "
        f"faster by more than the timing noise (≥ {TIME_NOISE_FLOOR:.0%}) and lower in error by more than the "
        f"error noise (≥ {ERROR_NOISE_FLOOR:.0%}).",
        "",
        "| mesh | mode | error | default time [s] | default error | front error at that time | strict front | "
        "within noise | best dominating setting (time, error) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for d in defaults:
        dom = (f"{d['best_dominator']} ({f(d['best_dominator_time_s'])} s, {f(d['best_dominator_error'])})"
               if d["best_dominator"] else "none")
        lines.append(f"| {d['mesh']} | {d['mode']} | {d['metric_label']} | {f(d['default_time_s'])} | "
                     f"{f(d['default_error'])} | {f(d['front_error_at_default_time'])} | "
                     f"{'yes' if d['on_strict_front'] else 'no'} | {'yes' if d['on_front_within_noise'] else 'NO'} "
                     f"| {dom} |")
    n_ok = sum(d["on_front_within_noise"] for d in defaults)
    lines += ["", f"The default is on the front within noise in {n_ok} of {len(defaults)} panels."]
    # error ratios at the default count, per sampler
    lines += ["", "## Error at 256 samples, relative to sobol (transfer error, mean over meshes)", ""]
    for mode in plan["modes"]:
        at = {s: [r["transfer_rel_l2"] for r in rows if r["mode"] == mode and r["sampler"] == s and r["samples"] == 256]
              for s in ("uniform", "cosine", "stratified", "sobol")}
        if all(at.values()):
            base = np.array(at["sobol"])
            lines.append(f"- {mode}: " + ", ".join(f"{s} {np.mean(np.array(v) / base):.2f}×" for s, v in at.items()))
    if pngs:
        lines += [""] + [f"![{p.stem}]({p.name})" for p in pngs]
    return "\n".join(lines) + "\n"


COLUMNS = ["mesh", "mode", "sampler", "samples", "tol", "mean_samples", "repeats", "time_median_s", "time_min_s",
           "time_max_s", "time_spread", "transfer_rel_l2", "transfer_rel_l2_spread", "transfer_rel_l2_corrected",
           "relit_vs_gt", "relit_vs_gt_spread", "relit_vs_ref", "front_transfer_rel_l2", "front_relit_vs_gt",
           "front_relit_vs_ref", "is_default"]


def run(args) -> int:
    t0 = time.perf_counter()
    plan = settings_from_args(args)
    kit.pyplot(NAME)  # fail before the work when matplotlib is missing
    out = kit.out_dir(args)
    rows, refs, defaults, meta = measure(plan)
    plan["bands_label"] = f"n_bands {meta['bands']}, probe {meta['probe'].split('/')[-1]}"
    kit.write_csv(out / "pareto.csv", COLUMNS, [[r.get(c, "") for c in COLUMNS] for r in rows])
    rc = list(refs[0].keys())
    kit.write_csv(out / "pareto_references.csv", rc, [[x[c] for c in rc] for x in refs])
    dc = list(defaults[0].keys()) if defaults else ["mesh"]
    kit.write_csv(out / "pareto_default.csv", dc, [[x[c] for c in dc] for x in defaults])
    pngs = charts(out, rows, refs, plan)
    text = summary(rows, refs, defaults, meta, plan, time.perf_counter() - t0, pngs)
    kit.write_text(out / "pareto.md", text)
    print(text)
    return 0
