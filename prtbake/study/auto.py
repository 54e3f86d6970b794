"""The least model a scene needs: ``--samples auto``, ``--bands auto``, and the naive baseline.

On each study scene (every ``scenes/*.toml`` and the real mesh of
../shared/data, decimated), all baked **shadowed** so that the adaptive
criterion and the measured error are the same quantity:

1. ``--samples auto --tol T`` (T = 0.05, the default, and tighter ones)
   against the measured curve of the default sampler at fixed counts
   16 … 4096: error = :func:`prtbake.study.kit.tol_error` (RMS over vertices of the
   unit-albedo transfer error, over ``OPEN_NORM`` — the unit of ``tol``),
   against a converged reference.  S* = the cheapest fixed count on the
   curve that meets T (log-log interpolation between measured counts).
   Pass: the auto bake meets T and costs (mean samples per vertex) at most
   1.1 × S*.
2. ``--bands auto --tol T`` (T from ``--band-tols``: the truncation error
   of a visibility-cut transfer falls slowly, so the band tolerances sit
   where the curves have their knees) against the measured truncation
   curve: the baker's measure, the RMS over vertices of the dropped bands'
   norm over ``OPEN_NORM``, measured as √(‖f‖² − Σ_{l<n} ‖T_l‖²) with
   ‖f‖² = ∫ (V cos⁺/π)² dω from independent rays
   (:func:`prtbake.study.kit.transfer_energy`, 4096 jittered samples per vertex)
   and the band energies of the 12-band converged reference (its noise
   energy subtracted), so that every band beyond the reference counts too.
   n* = the fewest bands ≤ 12 meeting T.  Pass: the choice meets T on that
   curve and its cost (n² coefficients) is at most 1.1 × n*² — or, where no
   n ≤ 12 meets T on the curve, the baker keeps 12 and says it did not
   meet T (counted apart: "unreachable, said so").
3. Light-aware band need: relit truncation error ‖T_n·L_n − T₁₂·L₁₂‖ /
   ‖T₁₂·L₁₂‖ under each scene's own light, and the same mesh under a
   low-frequency and a sun-lit real probe: does a low-frequency scene need
   (and get) fewer bands than a sun-lit one?
4. Targets against the naive baseline (uniform directions, fixed count,
   5 bands, the plain estimator (1/N) Σ V w y: ``control_variate=False``,
   what one writes first): at equal error the default bake (sobol, 256 samples, 4 bands)
   should be ≥ 4× faster, at equal time its error ≥ 2× lower.  Measured
   with two errors — transfer relative L2 against the reference (sampling
   only) and relit radiance against the per-pixel ground truth
   (:func:`prtbake.study.kit.pixel_yardstick`: what a viewer sees; includes
   the band limit and what interpolation misses between the vertices) — by interpolating the naive
   curve (extended to more samples until it reaches the default's error).

Writes ``auto_samples.csv``, ``auto_bands.csv``, ``auto_light_bands.csv``,
``auto_targets.csv``, ``auto_curves.csv``, ``auto.png`` and ``auto.md``.
"""

from __future__ import annotations

import math
import time

import numpy as np

from . import kit
from ..validate import positive_float_list

NAME = "auto"
HELP = "--samples auto / --bands auto against the measured curves; default vs naive baseline factors"

#: bands of the converged reference: beyond the baker's cap (AUTO_MAX_BANDS = 12), so that a choice of
#: 12 bands can be judged (the relit truncation error of keeping 12 is measured against 16)
REF_BANDS = 16
#: the most bands --bands auto keeps (prtbake.bake.AUTO_MAX_BANDS)
CAP = 12
NAIVE_BANDS = 5
#: the issue's targets
SPEED_TARGET = 4.0
ERROR_TARGET = 2.0
#: "within 10 %" of the cheapest setting on the measured curve
COST_SLACK = 1.10
#: the fixed-count curve --samples auto is held against: every power of two and 1.5 × each (a user's
#: `--samples 192` is a setting too; the first 1.5·2^k points of a scrambled Sobol sequence are no net,
#: and measured 5–17 % above the power law through the nets — as good as the mix of 2^k and 2^(k+1)
#: the adaptive bake makes), so the log-log interpolation between measured settings spans 1.33–1.5×,
#: not 2×, and does not credit the fixed curve with points between nets it cannot reach
FIXED_COUNTS = [16, 24, 32, 48, 64, 96, 128, 192, 256, 384, 512, 768, 1024, 1536, 2048, 3072, 4096]
#: relit truncation tolerance of the light-aware band need (relative radiance)
RELIT_TOL = 0.05


def add_arguments(p):
    p.add_argument("--scenes", default="all", help="scene names from scenes/, or 'all' (default)")
    p.add_argument("--real-mesh", default=kit.REAL_MESH, help="mesh of ../shared/data/meshes, or 'none'")
    p.add_argument("--real-vertices", type=int, default=1800, help="decimate the real mesh to this many vertices")
    p.add_argument("--tols", default="0.05,0.02,0.01", help="--samples auto tolerances (default 0.05,0.02,0.01)")
    p.add_argument("--band-tols", default="0.15,0.1,0.07,0.05",
                   help="--bands auto tolerances (default 0.15,0.1,0.07,0.05)")
    p.add_argument("--ref-samples", type=int, default=4096,
                   help="samples of each of two reference replicates (default 4096)")
    p.add_argument("--repeats", type=int, default=3, help="timing repeats of the default and naive bakes")
    p.add_argument("--auto-seeds", type=int, default=3, help="seeds of each --samples auto bake (default 3)")
    p.add_argument("--gt-size", default="96x72", help="per-pixel ground truth's image size (default 96x72)")
    p.add_argument("--gt-samples", type=int, default=512,
                   help="per-pixel ground truth's samples per pixel, both halves (default 512)")


def _plan(args):
    if args.quick:
        return dict(scenes=["sphere", "rock"], scene_vertices=900, real=None, real_vertices=600, tols=[0.05, 0.02],
                    band_tols=[0.1, 0.05], energy_samples=1024, ref=1024, auto_seeds=2, repeats=2,
                    counts=[16, 64, 256, 1024], naive_counts=[16, 64, 256, 1024], max_naive=4096, gt_size=(64, 48),
                    gt_samples=256)

    for flag, v in (("--ref-samples", args.ref_samples), ("--repeats", args.repeats),
                    ("--gt-samples", args.gt_samples),
                    ("--auto-seeds", args.auto_seeds)):
        if v < (2 if flag not in ("--repeats", "--auto-seeds") else 1):
            raise ValueError(f"{flag} is too small: {v}")
    if args.gt_samples < 4 or args.gt_samples % 2:
        raise ValueError(f"--gt-samples must be even and at least 4 (two halves), got {args.gt_samples}")
    from ..commands.render import parse_size
    if args.scenes == "all":
        from ..scenes import list_scenes

        scenes = [p.stem for p in list_scenes(kit.repo_scenes_dir())]
    else:
        scenes = kit.check_scenes(s.strip() for s in args.scenes.split(",") if s.strip())
    return dict(scenes=scenes, scene_vertices=None, real=None if args.real_mesh.lower() == "none" else args.real_mesh,
                real_vertices=args.real_vertices, tols=positive_float_list(args.tols, "--tols"),
                band_tols=positive_float_list(args.band_tols, "--band-tols"), energy_samples=4096, ref=args.ref_samples,
                auto_seeds=args.auto_seeds,
                repeats=args.repeats, counts=FIXED_COUNTS,
                naive_counts=[16, 32, 64, 128, 256, 512, 1024, 2048, 4096], max_naive=16384,
                gt_size=parse_size(args.gt_size, "--gt-size"), gt_samples=args.gt_samples)


def _scene_light(sc, n_bands):
    """The scene's light projected to n_bands with no window (SH frame, (c, 3))."""
    from ..scenes import resolve_probe

    p = sc.probe
    if p["file"] is not None:
        spec = str(p["file"])
    elif p["procedural"] is not None:
        spec = f"procedural:{p['procedural']}"
    else:
        spec = p["analytic"]
    lt = resolve_probe(spec, n_bands=n_bands, up=sc.up, flip=p["flip"], window="none", height=p["height"])
    return np.asarray(lt.coeffs, dtype=np.float64), lt.label


def _truncation_curve(ref, total):
    """The truncation error of keeping n = 1 … REF_BANDS bands, err[n − 1], over OPEN_NORM.

    ``total``: mean over the reference's rows of ‖f‖² (all bands); the bands
    are the reference's, noise energy subtracted.
    """
    from ..bake import OPEN_NORM

    _, energy = ref.band_energy()
    return np.sqrt(np.maximum(total - np.cumsum(energy), 0.0)) / OPEN_NORM


def _relit_truncation(T, L):
    """Relit truncation error against REF_BANDS bands, for n = 1 … REF_BANDS−1."""
    full = kit.relit(T, L)
    return np.array([kit.rel_l2(kit.relit(T[..., : n * n], L[: n * n]), full) for n in range(1, REF_BANDS)])


def _fewest(curve, tol):
    ok = np.flatnonzero(np.asarray(curve) <= tol)
    return int(ok[0]) + 1 if len(ok) else None


def _curve_bakes(mesh, sampler, counts, n_bands, repeats_small, ref, rho, gt=None, L_gt=None, control_variate=True):
    """Fixed-count bakes: per count (time median, tol error RMS, transfer rel L2 RMS, relit-vs-GT RMS)."""
    pts = []
    for n in counts:
        reps = repeats_small if n <= 256 else max(1, repeats_small // 2) if n <= 1024 else 1
        ts, et, e95, er, eg = [], [], [], [], []
        for r in range(reps):
            t, tf = kit.timed_bake(mesh, seed=1 + r, n_bands=n_bands, samples=n, sampler=sampler,
                                   control_variate=control_variate)
            T = tf.transfer.astype(np.float64)
            ts.append(t)
            et.append(kit.tol_error(T, ref.transfer, rho))
            e95.append(float(np.percentile(kit.tol_error_rows(T, ref.transfer, rho), 95)))
            er.append(kit.rel_l2(T, ref.transfer))
            if gt is not None:
                eg.append(gt.error(kit.relit(T, L_gt)))
        rms = lambda xs: float(np.sqrt(np.mean(np.square(xs)))) if xs else float("nan")  # noqa: E731
        pts.append(dict(samples=n, repeats=reps, time_median_s=kit.median(ts), tol_error=rms(et),
                        tol_error_p95=float(np.mean(e95)),
                        transfer_rel_l2=rms(er), relit_vs_gt=rms(eg)))
    return pts


def _monotone_time(pts):
    """Times along increasing counts made non-decreasing (timing noise at the cheap end)."""
    t = np.maximum.accumulate(np.array([p["time_median_s"] for p in pts]))
    return t


def measure(plan, log=print):
    from ..bake import DEFAULT_BANDS, DEFAULT_SAMPLER, DEFAULT_SAMPLES
    from ..lighting import project_probe

    meshes = [kit.decimated(kit.scene_mesh(s), plan["scene_vertices"]) for s in plan["scenes"]]
    if plan["real"]:
        rm = kit.real_mesh(plan["real_vertices"], plan["real"])
        if rm is not None:
            meshes.append(rm)
    sun_img, sun_label = kit.probe_image("sun")
    smooth_img, smooth_label = kit.probe_image("smooth")
    samples_rows, bands_rows, light_rows, target_rows, curve_rows = [], [], [], [], []
    for sm in meshes:
        mesh = sm.mesh
        kit.warm_up(mesh)
        ref = kit.reference_bake(mesh, mode="shadowed", n_bands=REF_BANDS, samples=plan["ref"])
        rho = kit.albedo_rows(mesh, ref.transfer.shape)
        log(f"[auto] {sm.name}: reference {plan['ref']}x2 at {REF_BANDS} bands in {ref.seconds:.1f} s "
            f"(own error at {DEFAULT_BANDS} bands {ref.own_tol_error(rho, DEFAULT_BANDS):.1e} in tol units)")

        # 1. --samples auto against the fixed-count curve of the default sampler
        curve = _curve_bakes(mesh, DEFAULT_SAMPLER, plan["counts"], DEFAULT_BANDS, plan["repeats"], ref, rho)
        # the reference's own error (its replicates' spread) is independent of the bakes' (other seeds):
        # taken out in quadrature, so that both curves are judged on their own error (1.5 % at tol 0.01)
        own = ref.own_tol_error(rho, DEFAULT_BANDS)
        true = lambda e: math.sqrt(max(e * e - own * own, 0.0))  # noqa: E731
        for p in curve:
            curve_rows.append(dict(mesh=sm.name, curve=f"{DEFAULT_SAMPLER} fixed, {DEFAULT_BANDS} bands",
                                   tol_error_own_removed=true(p["tol_error"]), **p))
        counts = [p["samples"] for p in curve]
        errs = [true(p["tol_error"]) for p in curve]
        times = _monotone_time(curve)
        for tol in plan["tols"]:
            # a bake's RMS error is one random draw (every vertex shares one direction set): like the fixed
            # curve's points (RMS over seeds 1 … repeats), the auto bake is measured over seeds 1 … auto_seeds
            runs = []
            for seed in range(1, plan["auto_seeds"] + 1):
                t, tf = kit.timed_bake(mesh, seed=seed, n_bands=DEFAULT_BANDS, samples="auto", tol=tol)
                Ta = tf.transfer.astype(np.float64)
                cal = tf.meta["samples_auto"]["calibration"]
                runs.append(dict(t=t, sa=tf.meta["samples_auto"], e=true(kit.tol_error(Ta, ref.transfer, rho)),
                                 e95=float(np.percentile(kit.tol_error_rows(Ta, ref.transfer, rho), 95)),
                                 cal_rays=(cal or {}).get("rays", 0) / mesh.n_vertices))
            sa = dict(runs[0]["sa"], mean=float(np.mean([r["sa"]["mean"] for r in runs])))
            t = kit.median([r["t"] for r in runs])
            e = float(np.sqrt(np.mean([r["e"] ** 2 for r in runs])))
            e_worst = max(r["e"] for r in runs)
            e95 = float(np.mean([r["e95"] for r in runs]))
            cal_rays = float(np.mean([r["cal_rays"] for r in runs]))
            s_star = kit.crossing(tol, counts, errs)
            s95 = kit.crossing(tol, counts, [p["tol_error_p95"] for p in curve])
            t_star = kit.loglog_interp(s_star, counts, times) if math.isfinite(s_star) else float("nan")
            ratio = sa["mean"] / s_star if math.isfinite(s_star) else float("nan")
            ok_tol = e <= tol
            ok_cost = math.isfinite(ratio) and ratio <= COST_SLACK
            samples_rows.append(dict(mesh=sm.name, tol=tol, auto_mean_samples=sa["mean"], auto_at_min=sa["at_min"],
                                     auto_at_max=sa["at_max"], auto_min=sa["min"], auto_time_s=t, auto_error=e,
                                     cheapest_fixed_samples=s_star, cheapest_fixed_time_s=t_star,
                                     cost_ratio=ratio, time_ratio=t / t_star if math.isfinite(t_star) else float("nan"),
                                     meets_tol=ok_tol, within_10pct=ok_cost, passed=ok_tol and ok_cost,
                                     auto_error_p95=e95, cheapest_fixed_samples_p95=s95,
                                     cost_ratio_p95=sa["mean"] / s95 if math.isfinite(s95) else float("nan"),
                                     meets_tol_p95=e95 <= tol, auto_seeds=len(runs), auto_error_worst_seed=e_worst,
                                     calibration_rays_per_vertex=cal_rays, reference_own_error=own,
                                     fixed_error_at_16=errs[0]))
        # 2. --bands auto against the measured truncation curve (every band counted: ‖f‖² from own rays)
        e_v = kit.transfer_energy(mesh, samples=plan["energy_samples"], seed=7)  # (v,) unit albedo
        total = float(np.mean(np.repeat(e_v, len(rho) // mesh.n_vertices) * rho ** 2))  # rows as the reference's
        trunc = _truncation_curve(ref, total)
        for tol in plan["band_tols"]:
            tf = kit.timed_bake(mesh, seed=1, n_bands="auto", samples=DEFAULT_SAMPLES, tol=tol)[1]
            ba = tf.meta["bands_auto"]
            chosen = int(ba["chosen"])
            n_star = _fewest(trunc[:CAP], tol)
            meets = trunc[chosen - 1] <= tol
            within = n_star is not None and chosen * chosen <= COST_SLACK * n_star * n_star
            refused = n_star is None and not ba["met_tol"] and chosen == CAP
            if meets and within:
                bound = ""
            elif refused:
                bound = f"unreachable within {CAP} bands on the measured curve; the baker keeps {CAP} and says so"
            elif not meets:
                bound = "the baker's estimate is below the measured error: it stops too early"
            else:
                bound = "the baker's estimate is above the measured error: it keeps too many"
            bands_rows.append(dict(mesh=sm.name, tol=tol, chosen=chosen, baker_met_tol=ba["met_tol"],
                                   baker_error_at_chosen=ba["error_by_bands"].get(str(chosen), float("nan")),
                                   measured_error_at_chosen=float(trunc[chosen - 1]),
                                   cheapest_measured=n_star if n_star else "",
                                   meets_tol=bool(meets), within_10pct=bool(within), passed=bool(meets and within),
                                   unreachable_said_so=bool(refused), bound=bound,
                                   **{f"measured_{n}": float(trunc[n - 1]) for n in range(1, CAP + 1)},
                                   **{f"baker_{n}": float(ba["error_by_bands"][str(n)])
                                      for n in range(1, CAP + 1)}))
        # 3. light-aware band need under the scene's own light and under the real pair
        lights = []
        if sm.scene is not None:
            L12, lab = _scene_light(sm.scene, REF_BANDS)
            lights.append(("scene's own", lab, L12))
        if sm.name == "sphere" or (sm.scene is None and not lights):
            lights.append(("low-frequency", smooth_label, project_probe(smooth_img, REF_BANDS, up=mesh.up)))
            lights.append(("sun-lit", sun_label, project_probe(sun_img, REF_BANDS, up=mesh.up)))
        bands_default = next(r["chosen"] for r in bands_rows if r["mesh"] == sm.name
                             and r["tol"] == plan["band_tols"][0])
        for kind, lab, L in lights:
            rt = _relit_truncation(ref.transfer, L)
            need = _fewest(rt, RELIT_TOL)
            # --bands auto given the light (bake(light=...), as `bake --probe` and scene files do)
            la = kit.timed_bake(mesh, seed=1, n_bands="auto", samples=DEFAULT_SAMPLES, tol=RELIT_TOL,
                                light=L)[1].meta["bands_auto"]
            ch = int(la["chosen"])
            beyond = need is None or need > CAP  # more than the baker's cap needed: it should keep 12 and say so
            light_rows.append(dict(mesh=sm.name, light=kind, probe=lab, relit_tol=RELIT_TOL,
                                   bands_needed=need or f">{REF_BANDS - 1}",
                                   bands_auto_choice=ch, bands_auto_met_tol=bool(la["met_tol"]),
                                   bands_auto_meets_tol=bool(rt[ch - 1] <= RELIT_TOL),
                                   bands_auto_within_10pct=bool(need is not None and ch * ch <= COST_SLACK * need * need),
                                   unreachable_said_so=bool(beyond and ch == CAP and not la["met_tol"]),
                                   bands_auto_transfer_only=bands_default,
                                   **{f"relit_trunc_{n}": float(rt[n - 1]) for n in range(1, REF_BANDS)}))
        # 4. targets against the naive baseline, under the sun-lit real probe
        gt = kit.pixel_yardstick(mesh, sun_img, size=plan["gt_size"], samples=plan["gt_samples"], seed=11,
                                 probe_label=sun_label)
        L_def = project_probe(sun_img, DEFAULT_BANDS, up=mesh.up)
        L_nv = project_probe(sun_img, NAIVE_BANDS, up=mesh.up)
        floor4 = gt.error(kit.relit(ref.transfer, L_def))
        floor5 = gt.error(kit.relit(ref.transfer, L_nv))
        gross = gt.gross_fraction(kit.relit(ref.transfer, project_probe(sun_img, REF_BANDS, up=mesh.up)))
        R = max(plan["repeats"], 3)
        default = _curve_bakes(mesh, DEFAULT_SAMPLER, [DEFAULT_SAMPLES], DEFAULT_BANDS, R, ref, rho, gt,
                               L_def)[0]
        same_bands = _curve_bakes(mesh, DEFAULT_SAMPLER, [DEFAULT_SAMPLES], NAIVE_BANDS, R, ref, rho, gt,
                                  L_nv)[0]
        naive = _curve_bakes(mesh, "uniform", plan["naive_counts"], NAIVE_BANDS, plan["repeats"], ref, rho, gt,
                             L_nv, control_variate=False)
        # extend the naive curve until it reaches both of the default's errors (or the sample limit)
        n = plan["naive_counts"][-1]
        while (min(p["transfer_rel_l2"] for p in naive) > default["transfer_rel_l2"]
               or min(p["relit_vs_gt"] for p in naive) > default["relit_vs_gt"]) and n * 2 <= plan["max_naive"]:
            n *= 2
            naive += _curve_bakes(mesh, "uniform", [n], NAIVE_BANDS, 1, ref, rho, gt, L_nv, control_variate=False)
        for p in naive:
            curve_rows.append(dict(mesh=sm.name, curve=f"naive: uniform fixed, {NAIVE_BANDS} bands, plain", **p))
        for label, d in (("default (sobol 256, 4 bands)", default), ("sobol 256 at 5 bands", same_bands)):
            curve_rows.append(dict(mesh=sm.name, curve=label, **d))
            for metric in ("transfer_rel_l2", "relit_vs_gt"):
                row = _factors(sm.name, label, metric, d, naive, floor4, floor5, gt.noise)
                if metric == "relit_vs_gt":
                    row["gt_gross_fraction"] = gross
                    row["gt_consistent"] = gross <= kit.GROSS_FRACTION
                target_rows.append(row)
        log(f"[auto] {sm.name}: done")
    meta = dict(sun=sun_label, smooth=smooth_label, default=(DEFAULT_SAMPLER, DEFAULT_SAMPLES, DEFAULT_BANDS),
                meshes=[(m.name, m.source, m.n_vertices) for m in meshes])
    return samples_rows, bands_rows, light_rows, target_rows, curve_rows, meta


def _factors(mesh, label, metric, d, naive, floor4, floor5, gt_noise):
    """Speed factor at equal error and error factor at equal time of setting ``d`` against the naive curve.

    When the naive curve never reaches the default's error, the speed factor
    is reported as a measured lower bound (naive time at its largest count over
    the default's time) and as an extrapolation along the naive curve's own
    fitted log-log rates (error and time against samples, last three points).
    """
    naive = sorted(naive, key=lambda p: p["samples"])
    counts = [p["samples"] for p in naive]
    times = _monotone_time(naive)
    errs = [p[metric] for p in naive]
    e_d, t_d = d[metric], d["time_median_s"]
    s_eq = kit.crossing(e_d, counts, errs)  # naive samples reaching the default's error
    t_eq = kit.loglog_interp(s_eq, counts, times) if math.isfinite(s_eq) else float("nan")
    e_at_t = kit.loglog_interp(t_d, times, errs) if times[0] <= t_d <= times[-1] else float("nan")
    if not math.isfinite(e_at_t) and t_d < times[0]:
        e_at_t = errs[0]  # the default is faster than the cheapest naive bake: compare with that (a lower bound)
    speed = t_eq / t_d if math.isfinite(t_eq) else float("nan")
    lower = extrap = float("nan")
    s_extrap = float("nan")
    if not math.isfinite(speed):
        lower = float(times[-1]) / t_d
        k = min(3, len(counts))
        a_e, _, b_e = kit.loglog_fit(counts[-k:], errs[-k:])
        a_t, _, b_t = kit.loglog_fit(counts[-k:], times[-k:])
        if a_e < 0:
            s_extrap = math.exp((math.log(e_d) - b_e) / a_e)
            extrap = math.exp(b_t + a_t * math.log(s_extrap)) / t_d
    err_f = e_at_t / e_d if math.isfinite(e_at_t) else float("nan")
    # equal rays (no timing in it): uniform directions trace only their upper half
    e_rays = kit.loglog_interp(2.0 * d["samples"], counts, errs)
    best_speed = speed if math.isfinite(speed) else lower
    return dict(mesh=mesh, setting=label, metric=metric, default_time_s=t_d, default_error=e_d,
                naive_samples_at_equal_error=s_eq, naive_time_at_equal_error_s=t_eq, speed_factor=speed,
                speed_factor_lower_bound=lower, naive_samples_extrapolated=s_extrap,
                speed_factor_extrapolated=extrap,
                naive_error_at_equal_time=e_at_t, error_factor=err_f,
                naive_error_at_equal_rays=e_rays, error_factor_equal_rays=e_rays / e_d,
                speed_target_met=bool(math.isfinite(best_speed) and best_speed >= SPEED_TARGET),
                error_target_met=bool(math.isfinite(err_f) and err_f >= ERROR_TARGET),
                naive_min_error=min(errs), naive_max_samples=counts[-1],
                band_floor_4=floor4 if metric == "relit_vs_gt" else float("nan"),
                band_floor_5=floor5 if metric == "relit_vs_gt" else float("nan"),
                gt_noise=gt_noise if metric == "relit_vs_gt" else float("nan"))


# ----------------------------------------------------------------------------
def chart(out, samples_rows, bands_rows, light_rows, target_rows, curve_rows, plan):
    plt = kit.pyplot(NAME)
    from matplotlib.ticker import NullFormatter

    meshes = list(dict.fromkeys(r["mesh"] for r in bands_rows))
    fig, axes = plt.subplots(2, 2, figsize=(9.0, 7.6))
    # (a) samples: fixed curve per mesh, tol lines, auto points
    ax = axes[0][0]
    for i, m in enumerate(meshes):
        pts = [r for r in curve_rows if r["mesh"] == m and r["curve"].startswith("sobol fixed")]
        ax.loglog([p["samples"] for p in pts], [p["tol_error_own_removed"] for p in pts], "-o", ms=3, lw=1,
                  color=f"C{i}", label=m)
        a = [r for r in samples_rows if r["mesh"] == m]
        ax.loglog([r["auto_mean_samples"] for r in a], [r["auto_error"] for r in a], "D", ms=6, mfc="none",
                  color=f"C{i}")
    for tol in plan["tols"]:
        ax.axhline(tol, color="grey", lw=0.7, ls=":")
    ax.set_xlabel("samples per vertex (auto: mean)", fontsize=8)
    ax.set_ylabel("transfer error / OPEN_NORM (tol units)", fontsize=8)
    ax.set_title("--samples auto (◇) vs fixed sobol (—); dotted: tolerances", fontsize=8)
    # (b) bands: measured truncation curves, chosen n
    ax = axes[0][1]
    for i, m in enumerate(meshes):
        r0 = next(r for r in bands_rows if r["mesh"] == m)
        ns = list(range(1, CAP + 1))
        ax.semilogy(ns, [max(r0[f"measured_{n}"], 1e-6) for n in ns], "-o", ms=3, lw=1, color=f"C{i}", label=m)
        ax.semilogy(ns, [max(r0[f"baker_{n}"], 1e-6) for n in ns], ":", lw=0.8, color=f"C{i}")
        for r in (r for r in bands_rows if r["mesh"] == m):
            ax.semilogy([r["chosen"]], [max(r[f"measured_{r['chosen']}"], 1e-6)], "*", ms=10, mfc="none",
                        color=f"C{i}")
    for tol in plan["band_tols"]:
        ax.axhline(tol, color="grey", lw=0.7, ls=":")
    ax.set_xlabel("n_bands kept", fontsize=8)
    ax.set_ylabel("truncation error / OPEN_NORM", fontsize=8)
    ax.set_title("--bands auto (☆): measured curve (—), baker's (⋯)", fontsize=8)
    # (c) light-aware truncation
    ax = axes[1][0]
    for i, r in enumerate(light_rows):
        ns = list(range(1, REF_BANDS))
        ax.semilogy(ns, [max(r[f"relit_trunc_{n}"], 1e-6) for n in ns], "-", marker="os^v<>ph"[i % 8], ms=3, lw=1,
                    label=f"{r['mesh']}: {r['light']} ({str(r['probe']).split('/')[-1]})")
    ax.axhline(RELIT_TOL, color="grey", lw=0.7, ls=":")
    ax.set_xlabel("n_bands", fontsize=8)
    ax.set_ylabel(f"relit truncation error vs {REF_BANDS} bands", fontsize=8)
    ax.set_title("band need depends on the light (dotted: 5 %)", fontsize=8)
    # (d) targets: naive vs default, relit vs GT
    ax = axes[1][1]
    for i, m in enumerate(meshes):
        nv = sorted([r for r in curve_rows if r["mesh"] == m and r["curve"].startswith("naive")],
                    key=lambda p: p["samples"])
        if not nv:
            continue
        ax.loglog([p["time_median_s"] for p in nv], [p["transfer_rel_l2"] for p in nv], "-o", ms=3, lw=1,
                  color=f"C{i}", label=f"{m}: naive")
        sb = sorted([r for r in curve_rows if r["mesh"] == m and r["curve"].startswith("sobol fixed")
                     and r["samples"] & (r["samples"] - 1) == 0],  # the nets (powers of two) only
                    key=lambda p: p["samples"])
        ax.loglog([p["time_median_s"] for p in sb], [p["transfer_rel_l2"] for p in sb], "--", lw=0.8,
                  color=f"C{i}")
        d = next(r for r in curve_rows if r["mesh"] == m and r["curve"].startswith("default"))
        ax.loglog([d["time_median_s"]], [d["transfer_rel_l2"]], "*", ms=12, color=f"C{i}", mec="k")
    ax.set_xlabel("bake wall time [s] (median)", fontsize=8)
    ax.set_ylabel("transfer relative L2 error", fontsize=8)
    ax.set_title("naive (—: uniform, 5 bands) vs sobol (--, 4 bands), default ★", fontsize=8)
    for a in axes.ravel():
        a.tick_params(labelsize=7)
        a.grid(True, which="both", alpha=0.2)
        a.xaxis.set_minor_formatter(NullFormatter())
        if a is axes[1][0]:
            a.legend(fontsize=5.5, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2, frameon=False)
        else:
            a.legend(fontsize=6)
    return kit.finish_figure(fig, out / "auto.png", "The least model a scene needs")


def summary(samples_rows, bands_rows, light_rows, target_rows, meta, plan, seconds, png):
    f = kit.fmt
    yn = lambda b: "yes" if b else "**NO**"  # noqa: E731
    L = ["# The least model a scene needs", "",
         "Meshes (all baked shadowed for these checks): " + "; ".join(f"{n} ({s}, {v} vertices)"
                                                                      for n, s, v in meta["meshes"]) + ".",
         f"References: mean of two default-sampler bakes at {plan['ref']} samples, {REF_BANDS} bands. "
         f"Timings are medians of repeats on a shared 2-core machine. Study wall time {seconds:.0f} s.", "",
         "## --samples auto", "",
         "Error in the unit of `--tol` (RMS over vertices of the unit-albedo transfer error / OPEN_NORM), RMS over "
         f"{plan['auto_seeds']} seeds of the auto bake (the fixed curve: over its repeats); cost = mean samples per "
         "vertex over the seeds. Cheapest fixed = the default sampler's fixed count at which the measured curve "
         f"(counts {', '.join(map(str, plan['counts']))}) reaches the tolerance (log-log between measured counts). "
         "The calibration's own rays ((`AUTO_CALIBRATION_VERTICES` + `AUTO_CALIBRATION_UNIFORM`) × 4096) are not in "
         "the cost; per vertex they are listed apart. Both curves' errors are judged with the reference's own "
         "error (from its two replicates) taken out in quadrature.", "",
         "The tolerance bounds each vertex's error, so a stricter reading is also given: the fixed count at which "
         "the 95th percentile over vertices reaches it (p95).", "",
         "| mesh | tol | auto mean samples (at min / at max) | calibration rays per vertex | auto error (p95; worst "
         "seed) | cheapest fixed count (p95) | cost ratio (p95) | meets tol | within 10 % |",
         "|---|---|---|---|---|---|---|---|---|"]
    for r in samples_rows:
        L.append(f"| {r['mesh']} | {r['tol']:g} | {r['auto_mean_samples']:.0f} ({r['auto_at_min']} / "
                 f"{r['auto_at_max']}) | {r['calibration_rays_per_vertex']:.0f} | {f(r['auto_error'])} "
                 f"({f(r['auto_error_p95'])}; {f(r['auto_error_worst_seed'])}) | "
                 f"{f(r['cheapest_fixed_samples'])} ({f(r['cheapest_fixed_samples_p95'])}) | "
                 f"{f(r['cost_ratio'])} ({f(r['cost_ratio_p95'])}) | {yn(r['meets_tol'])} | "
                 f"{yn(r['within_10pct'])} |")
    n_pass = sum(r["passed"] for r in samples_rows)
    n95 = sum(r["meets_tol_p95"] and math.isfinite(r["cost_ratio_p95"]) and r["cost_ratio_p95"] <= COST_SLACK
              for r in samples_rows)
    L += ["", f"Passed {n_pass} of {len(samples_rows)} (RMS reading), {n95} of {len(samples_rows)} (p95 reading)."]
    bad = [r for r in samples_rows if not r["within_10pct"]]
    if bad:
        worst = max(bad, key=lambda r: r["cost_ratio"] if math.isfinite(r["cost_ratio"]) else 0)
        L.append(f"Where it fails, it over-samples: worst {worst['mesh']} at tol {worst['tol']:g} uses "
                 f"{worst['auto_mean_samples']:.0f} samples where {f(worst['cheapest_fixed_samples'])} fixed ones "
                 f"meet the tolerance ({f(worst['cost_ratio'])}×), and its measured error {f(worst['auto_error'])} "
                 f"is {f(worst['tol'] / worst['auto_error'])}× below the tolerance.")
    L += ["", "## --bands auto", "",
          "Measured curve: √(‖f‖² − Σ_{l<n} ‖T_l‖²) / OPEN_NORM, RMS over vertices, with ‖f‖² (all bands) from "
          "independent rays (4096 jittered samples per vertex) and the band energies of the 12-band reference "
          "(noise energy subtracted). The baker decides on its own bake of 512 random vertices at 4096 samples "
          "(`AUTO_BANDS_PROBE_*`), with ‖f‖² from the same rays.", "",
          "| mesh | tol | chosen (baker says met) | baker's error at choice | measured error at choice | "
          "cheapest measured | meets tol | within 10 % | what bounds it |", "|---|---|---|---|---|---|---|---|---|"]
    for r in bands_rows:
        L.append(f"| {r['mesh']} | {r['tol']:g} | {r['chosen']} ({'yes' if r['baker_met_tol'] else 'no'}) | "
                 f"{f(r['baker_error_at_chosen'])} | {f(r['measured_error_at_chosen'])} | "
                 f"{r['cheapest_measured'] or f'none ≤ {CAP}'} | {yn(r['meets_tol'])} | "
                 f"{yn(r['within_10pct'])} | {r['bound']} |")
    n_un = sum(r["unreachable_said_so"] for r in bands_rows)
    L += ["", f"Passed {sum(r['passed'] for r in bands_rows)} of {len(bands_rows) - n_un} reachable tolerances; "
              f"{n_un} more unreachable within {CAP} bands, and the baker said so.", "",
          "## Does a low-frequency scene get fewer bands than a sun-lit one?", "",
          f"Relit truncation error (against {REF_BANDS} bands) ≤ {RELIT_TOL:.0%}: the bands each light needs on the "
          f"reference, what `--bands auto --tol {RELIT_TOL:g}` chose given that light (`bake(light=...)`, "
          f"`bake --probe`, scene files), and the transfer-only choice (no light, tol {plan['band_tols'][0]:g}).", "",
          "| mesh | light | probe | bands needed (relit) | --bands auto with the light (baker says met) | meets tol | "
          "within 10 % | transfer-only choice |", "|---|---|---|---|---|---|---|---|"]
    for r in light_rows:
        L.append(f"| {r['mesh']} | {r['light']} | {str(r['probe']).split('/')[-1]} | {r['bands_needed']} | "
                 f"{r['bands_auto_choice']} ({'yes' if r['bands_auto_met_tol'] else 'no'}) | "
                 f"{yn(r['bands_auto_meets_tol'])} | {yn(r['bands_auto_within_10pct'])} | "
                 f"{r['bands_auto_transfer_only']} |")
    n_lun = sum(r["unreachable_said_so"] for r in light_rows)
    n_lok = sum(r["bands_auto_meets_tol"] and r["bands_auto_within_10pct"] for r in light_rows)
    L += ["", f"Light-aware choice passed {n_lok} of {len(light_rows) - n_lun} lights whose need is within {CAP} "
              f"bands; {n_lun} more need more than {CAP}, and the baker kept {CAP} and said so."]
    for mesh in dict.fromkeys(r["mesh"] for r in light_rows):
        by = {r["light"]: r for r in light_rows if r["mesh"] == mesh}
        if "low-frequency" not in by or "sun-lit" not in by:
            continue
        lo, hi = by["low-frequency"], by["sun-lit"]
        need_ok = isinstance(lo["bands_needed"], int) and (not isinstance(hi["bands_needed"], int)
                                                           or lo["bands_needed"] < hi["bands_needed"])
        got_ok = lo["bands_auto_choice"] < hi["bands_auto_choice"]
        L += ["", f"Same mesh ({lo['mesh']}): the low-frequency probe needs {lo['bands_needed']} bands, the sun-lit "
                  f"one {hi['bands_needed']} ({'fewer: as it should' if need_ok else 'NOT fewer'}). "
                  f"`--bands auto` given the light picks {lo['bands_auto_choice']} against "
                  f"{hi['bands_auto_choice']} ({'fewer: met' if got_ok else '**NOT fewer**'}); without a light it "
                  f"gives both {lo['bands_auto_transfer_only']} (the transfer's own truncation, the worst case over "
                  "unit-norm lights)."]
    L += ["", "## Targets against the naive baseline", "",
          f"Naive: uniform directions, fixed count, {NAIVE_BANDS} bands, the plain estimator (1/N) Σ V w y "
          "(`--no-control-variate`). Default: sobol, 256 samples, 4 bands, with the control variate "
          f"(prtbake's defaults). Probe: {meta['sun']}. Equal error = the naive count (interpolated, log-log) "
          "reaching the default's error; equal time = the naive error at the default's wall time.", "",
          "| mesh | setting | error measure | default time [s] | default error | naive samples / time at equal "
          "error | speed factor (≥ 4) | naive error at equal time | error factor (≥ 2) |",
          "|---|---|---|---|---|---|---|---|---|"]
    for r in target_rows:
        if math.isfinite(r["speed_factor"]):
            eq = f"{f(r['naive_samples_at_equal_error'])} / {f(r['naive_time_at_equal_error_s'])} s"
            sp = f"{r['speed_factor']:.2f}"
        else:
            eq = (f"not reached by {r['naive_max_samples']} (min error {f(r['naive_min_error'])}); "
                  f"extrapolated {f(r['naive_samples_extrapolated'])}")
            sp = f"> {f(r['speed_factor_lower_bound'])} (extrap. {f(r['speed_factor_extrapolated'])})"
        metric = r["metric"] + ("" if r.get("gt_consistent", True) else " (ground truth inconsistent, see below)")
        L.append(f"| {r['mesh']} | {r['setting']} | {metric} | {f(r['default_time_s'])} | "
                 f"{f(r['default_error'])} | {eq} | {sp} {'✓' if r['speed_target_met'] else '✗'} | "
                 f"{f(r['naive_error_at_equal_time'])} | {r['error_factor']:.2f} "
                 f"{'✓' if r['error_target_met'] else '✗'} |")
    tr = [r for r in target_rows if r["setting"].startswith("default") and r["metric"] == "transfer_rel_l2"]
    rl_all = [r for r in target_rows if r["setting"].startswith("default") and r["metric"] == "relit_vs_gt"]
    rl = [r for r in rl_all if r["gt_consistent"]]
    bad_gt = sorted({r["mesh"] for r in rl_all if not r["gt_consistent"]})
    def rng_(rows, key):
        v = [r[key] for r in rows if math.isfinite(r[key])]
        return f"{f(min(v))}–{f(max(v))}" if v else "n/a"

    def speeds(rows):
        v = [r["speed_factor"] if math.isfinite(r["speed_factor"]) else r["speed_factor_lower_bound"] for r in rows]
        return f"{f(min(v))}–{f(max(v))}" if v else "n/a"

    if tr:
        L += ["", f"Transfer error (sampling only): speed factor at equal error {speeds(tr)} (a '>' bound where the "
                  f"naive curve never got there), error factor at equal time {rng_(tr, 'error_factor')} over the "
                  f"meshes; targets met in {sum(r['speed_target_met'] and r['error_target_met'] for r in tr)} of "
                  f"{len(tr)}."]
    if rl:
        L += [f"Relit error against ground truth (includes the band limit: floors {rng_(rl, 'band_floor_4')} at "
              f"4 bands, {rng_(rl, 'band_floor_5')} at 5): speed factor {speeds(rl)}, error factor "
              f"{rng_(rl, 'error_factor')}; targets met in "
              f"{sum(r['speed_target_met'] and r['error_target_met'] for r in rl)} of {len(rl)}. "
              "The band limit bounds this measure: once the default's sampling error is below its 4-band floor, "
              "more rays do not show, and a 5-band naive bake has the lower floor."]
    for m in bad_gt:
        g = next(r["gt_gross_fraction"] for r in rl_all if r["mesh"] == m)
        L += [f"**{m}: relit-vs-ground-truth rows left out of that summary** — even the converged {REF_BANDS}-band "
              f"reference differs from the ground truth by more than {kit.GROSS_DEVIATION:.0%} (and three of the "
              f"pixel's own standard errors) at {g:.0%} of its mesh pixels: the two renderers do not model the same "
              "thing there, which no sample count or band count changes (see docs/study-bake.md)."]
    L += ["", f"![auto]({png.name})"]
    return "\n".join(L) + "\n"


def _write(out, name, rows):
    if not rows:
        kit.write_csv(out / name, ["empty"], [])
        return
    cols = list(dict.fromkeys(k for r in rows for k in r))
    kit.write_csv(out / name, cols, [[r.get(c, "") for c in cols] for r in rows])


def run(args) -> int:
    t0 = time.perf_counter()
    plan = _plan(args)
    kit.pyplot(NAME)  # fail before the work when matplotlib is missing
    out = kit.out_dir(args)
    samples_rows, bands_rows, light_rows, target_rows, curve_rows, meta = measure(plan)
    for name, rows in (("auto_samples.csv", samples_rows), ("auto_bands.csv", bands_rows),
                       ("auto_light_bands.csv", light_rows), ("auto_targets.csv", target_rows),
                       ("auto_curves.csv", curve_rows)):
        _write(out, name, rows)
    png = chart(out, samples_rows, bands_rows, light_rows, target_rows, curve_rows, plan)
    text = summary(samples_rows, bands_rows, light_rows, target_rows, meta, plan, time.perf_counter() - t0, png)
    kit.write_text(out / "auto.md", text)
    print(text)
    return 0
