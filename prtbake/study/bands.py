"""Chart 2: what the band limit costs in relit radiance, and the ringing it brings.

For each probe (a smooth sky, studios, sun-lit skies, an interior; the real
probes of ``../shared/data/probes`` when present, else prtbake's procedural
ones) and n_bands = 1 … 12, the relit exit radiance B_n = T_n · L_n is
compared with the exact direct lighting of the probe on two surfaces whose
transfer is known in closed form, so that the band limit is the *only*
error (no Monte-Carlo noise from a bake):

``sphere``
    a convex sphere, unshadowed (1024 Fibonacci normals): T = (1/π) A_l
    y_l^m(n) (:func:`prtbake.sh.clamped_cosine_zonal`), the irradiance case
    of Ramamoorthi & Hanrahan (2001).
``floor``
    the floor beside a unit sphere resting on it (the ``sphere`` scene's
    contact shadow; 41 × 41 points over 6 × 6): the visible set of a floor
    point is the upper hemisphere minus the sphere's cap (which touches the
    horizon), so T = (1/π)[∫_hemisphere − ∫_cap] cos y_i.  The cap integral
    is a product Gauss rule in the cap's own frame — exact: after the
    azimuthal integral the integrand is a polynomial of degree ≤ n in the
    cosine of the polar angle.

The reference is the exact direct lighting of the probe's pixels,
B(p) = (1/π) Σ_pixels L Ω V(ω) max(0, n·ω) with V at pixel centres: the
limit to which :func:`prtbake.lighting.project_probe` (the same pixel-centre
quadrature with exact solid angles) converges as n grows, so the error is
exactly Σ L Ω (K_n − K), the truncation error of the transfer kernel where
the light is.  It is also what the ground-truth renderer
:mod:`prtbake.groundtruth` converges to; the study runs that renderer on a
subset of the points (two seeds) and reports its agreement and its own
Monte-Carlo noise (``bands_groundtruth.csv``).

Ringing: the fraction of the sphere of directions where the band-limited
*probe* is negative (any channel), and the fraction of floor/sphere points
whose relit radiance is negative, with no window and with each window of
:func:`prtbake.sh.window` (hanning, lanczos, nonnegative); the windows' cost
in accuracy is the error column with that window.

Knee: the band after which adding bands buys little, found as the
breakpoint of the best two-line least-squares fit of log10 error against n
(segmented regression; :func:`knee`).

Writes ``bands.csv``, ``bands_groundtruth.csv``, ``bands.png``,
``ringing.png`` and ``bands.md`` into ``--out``.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from .. import lighting as lt
from .. import sh
from .kit import data_dir, pyplot, save_figure, write_csv, write_text

NAME = "bands"
HELP = "SH truncation error of relit radiance vs n_bands 1-12 per probe (the knee), and ringing per window"

#: windows compared (``none`` is prtbake's default)
WINDOWS = ("none", "hanning", "lanczos", "nonnegative")
#: real probes used when ../shared/data/probes has them: (file, label, kind)
REAL_PROBES = (
    ("forest_slope_1k.hdr", "forest (overcast)", "smooth"),
    ("studio_small_03_1k.hdr", "studio_small_03", "studio"),
    ("venice_sunset_1k.hdr", "venice_sunset", "sun"),
    ("KernerEnvLatLong.exr", "kerner (sun)", "sun"),
    ("grace_latlong.exr", "grace (interior)", "interior"),
)
#: a value below −NEG_REL × (RMS of the reference) counts as negative
#: (ignores rounding at the contact point, where the exact radiance is 0)
NEG_REL = 1e-6
#: the error a user might accept, for the "bands for 1 %" column
TOL_1PCT = 0.01


def add_arguments(p):
    p.add_argument("--max-bands", type=int, default=12, help="highest n_bands (default 12)")
    p.add_argument("--probe-height", type=int, default=256,
                   help="probes are box-filtered to this many rows (default 256: 512 x 256)")
    p.add_argument("--gt-samples", type=int, default=4096,
                   help="ground-truth renderer samples per point for the cross-check, 0 for none (default 4096)")
    p.add_argument("--seed", type=int, default=11, help="seed of the ground-truth cross-check")


# ----------------------------------------------------------------------------
# probes
# ----------------------------------------------------------------------------
def box_downsample(img: np.ndarray, height: int) -> np.ndarray:
    """Lat-long image averaged down to ``height`` rows, weighting pixels by solid angle.

    Keeps the image as it is when it has ``height`` rows or fewer, or when
    its height is not a multiple of ``height``.
    """
    H, W = img.shape[:2]
    if H <= height or H % height:
        return np.ascontiguousarray(img, dtype=np.float32)
    k = H // height
    _, w = lt.probe_directions(H, W)
    num = (img * w[..., None]).reshape(H // k, k, W // k, k, 3).sum(axis=(1, 3))
    den = w.reshape(H // k, k, W // k, k).sum(axis=(1, 3))
    return (num / den[..., None]).astype(np.float32)


def study_probes(quick: bool, height: int):
    """[(label, kind, source, image (h, 2h, 3) float32)] — procedural always, real ones when present."""
    out = [("sky (gradient)", "smooth", "procedural_sky, no sun",
            lt.procedural_sky(height, 2 * height, sun_rgb=(0.0, 0.0, 0.0))),
           ("studio (procedural)", "studio", "procedural_studio", lt.procedural_studio(height, 2 * height)),
           ("sun+sky (procedural)", "sun", "procedural_sky", lt.procedural_sky(height, 2 * height))]
    notes = []
    if quick:
        return out, notes
    folder = data_dir() / "probes"
    for fname, label, kind in REAL_PROBES:
        path = folder / fname
        if not path.is_file():
            notes.append(f"{fname}: not found in {folder}, skipped")
            continue
        try:
            img = lt.load_probe(path)
        except Exception as exc:  # a .hdr without the 'hdr' extra, a damaged file
            notes.append(f"{fname}: not readable here ({exc}), skipped")
            continue
        out.append((label, kind, fname, box_downsample(img, height)))
    return out, notes


# ----------------------------------------------------------------------------
# closed-form transfer and the exact reference
# ----------------------------------------------------------------------------
def floor_grid(n_side: int, half: float = 3.0) -> np.ndarray:
    """(n_side², 3) points of the floor z = 0 (SH frame) on a square grid over [−half, half]²."""
    g = np.linspace(-half, half, n_side)
    X, Y = np.meshgrid(g, g)
    return np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], axis=1)


def sphere_transfer(normals, n_bands: int) -> np.ndarray:
    """(v, n²) unshadowed transfer of a white convex surface, (1/π) A_l y_l^m(n) (B.37)."""
    return sh.rotate_zonal(sh.clamped_cosine_zonal(n_bands) / np.pi, normals)


def sphere_cap(points):
    """(directions (v, 3), cos half-angle (v,)) of the unit sphere centred at (0, 0, 1) seen from ``points``."""
    c = np.array([0.0, 0.0, 1.0]) - np.asarray(points, dtype=np.float64)
    dist = np.linalg.norm(c, axis=1)
    return c / dist[:, None], np.sqrt(np.maximum(0.0, 1.0 - 1.0 / dist**2))


def floor_transfer(points, n_bands: int, *, n_polar: int = 16, n_azimuth: int = 32,
                   block: int = 256) -> np.ndarray:
    """(v, n²) shadowed transfer of white floor points (normal +z) beside the unit sphere on the floor.

    T = (1/π)[∫_{z>0} z y_i − ∫_cap z y_i] with the cap integral by a
    Gauss–Legendre rule in the cosine of the angle from the cap axis
    (``n_polar`` nodes) times the trapezoid rule in azimuth (``n_azimuth``):
    exact for n_bands ≤ min(2·n_polar − 1, n_azimuth − 1) because, after the
    azimuthal integral, z · y_i is a polynomial in that cosine of degree ≤ n.
    """
    n = int(n_bands)
    if n > min(2 * n_polar - 1, n_azimuth - 1):
        raise ValueError(f"n_bands {n} needs more quadrature nodes (n_polar {n_polar}, n_azimuth {n_azimuth})")
    hemi = sphere_transfer(np.array([[0.0, 0.0, 1.0]]), n)[0]
    axis, cos_a = sphere_cap(points)
    x, wx = np.polynomial.legendre.leggauss(n_polar)
    phi = 2.0 * np.pi * np.arange(n_azimuth) / n_azimuth
    out = np.zeros((len(axis), n * n))
    for s in range(0, len(axis), block):
        a, ca = axis[s:s + block], cos_a[s:s + block]
        helper = np.where(np.abs(a[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
        e1 = np.cross(a, helper)
        e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
        e2 = np.cross(a, e1)
        u = 0.5 * (1.0 - ca)[:, None] * x[None, :] + 0.5 * (1.0 + ca)[:, None]  # (k, p)
        wu = 0.5 * (1.0 - ca)[:, None] * wx[None, :]
        r = np.sqrt(np.maximum(0.0, 1.0 - u * u))
        d = (u[:, :, None, None] * a[:, None, None, :]
             + r[:, :, None, None] * (np.cos(phi)[None, None, :, None] * e1[:, None, None, :]
                                      + np.sin(phi)[None, None, :, None] * e2[:, None, None, :]))
        w = wu[:, :, None] * (2.0 * np.pi / n_azimuth)  # (k, p, 1) broadcast over azimuth
        d = d.reshape(len(a), -1, 3)
        w = np.broadcast_to(w, (len(a), n_polar, n_azimuth)).reshape(len(a), -1)
        y = sh.eval_sh(d.reshape(-1, 3), n).reshape(len(a), -1, n * n)
        out[s:s + block] = hemi - np.einsum("kq,kqc->kc", w * np.maximum(d[:, :, 2], 0.0) / np.pi, y)
    return out


def reference_radiance(image, normals=None, floor_points=None, chunk: int = 8192):
    """Exact direct lighting of the probe's pixels: (sphere (v, 3) or None, floor (v', 3) or None).

    sphere: (1/π) Σ L Ω max(0, n·ω) for convex unshadowed points of the
    given normals; floor: (1/π) Σ L Ω z [ω ∉ cap] for floor points beside the
    unit sphere (pixel centres; see the module docstring).
    """
    H, W = image.shape[:2]
    dirs, w = lt.probe_directions(H, W)
    dirs = dirs.reshape(-1, 3)
    Lw = image.reshape(-1, 3).astype(np.float64) * w.reshape(-1, 1)
    Bs = None if normals is None else np.zeros((len(normals), 3))
    Bf = None if floor_points is None else np.zeros((len(floor_points), 3))
    if floor_points is not None:
        axis, cos_a = sphere_cap(floor_points)
    for s in range(0, len(dirs), chunk):
        d, lw = dirs[s:s + chunk], Lw[s:s + chunk]
        if Bs is not None:
            Bs += np.maximum(normals @ d.T, 0.0) @ lw
        if Bf is not None:
            up = d[:, 2] > 0
            if up.any():
                du = d[up]
                vis = (axis @ du.T) < cos_a[:, None]
                Bf += (vis * du[:, 2][None, :]) @ lw[up]
    return (None if Bs is None else Bs / np.pi), (None if Bf is None else Bf / np.pi)


# ----------------------------------------------------------------------------
# measures
# ----------------------------------------------------------------------------
def rel_rms(a, ref) -> float:
    """√(Σ (a − ref)²) / √(Σ ref²) over every point and channel."""
    return float(np.sqrt(np.sum((a - ref) ** 2) / np.sum(ref**2)))


def negative_fraction(values, scale: float) -> float:
    """Fraction of rows (points) with any channel below −NEG_REL · scale."""
    return float(np.mean((values < -NEG_REL * scale).any(axis=-1)))


def probe_negative_fraction(coeffs, H: int, W: int, scale: float):
    """(solid-angle fraction of the sphere where the band-limited probe is negative in any channel,
    its most negative value over ``scale``), on the probe's pixel centres."""
    rec = lt.reconstruct_probe(coeffs, H, W)
    _, w = lt.probe_directions(H, W)
    frac = float(np.sum((rec < -NEG_REL * scale).any(axis=-1) * w) / (4.0 * np.pi))
    return frac, float(rec.min() / scale)


def knee(ns, errors) -> int:
    """The knee of an error curve: the breakpoint of the best two-line fit of log10 error against n.

    For each interior n_k, one least-squares line is fitted to the points
    n ≤ n_k and one to n ≥ n_k; the knee is the n_k with the smallest total
    squared residual (segmented regression).  Robust to the plateaus of the
    unshadowed case, where every odd band above 1 adds nothing.
    """
    x = np.asarray(ns, dtype=np.float64)
    y = np.log10(np.maximum(np.asarray(errors, dtype=np.float64), 1e-300))
    if len(x) < 3:
        return int(x[0])
    best, best_k = math.inf, int(x[1])
    for k in range(1, len(x) - 1):
        res = 0.0
        for xs, ys in ((x[:k + 1], y[:k + 1]), (x[k:], y[k:])):
            coef = np.polyfit(xs, ys, 1)
            res += float(np.sum((np.polyval(coef, xs) - ys) ** 2))
        if res < best:
            best, best_k = res, int(x[k])
    return best_k


def decay_rates(ns, errors, k: int):
    """Mean decades of error lost per band before and after the knee ``k``."""
    ns = list(ns)
    y = np.log10(np.maximum(np.asarray(errors, dtype=np.float64), 1e-300))
    i = ns.index(k)
    before = (y[0] - y[i]) / max(ns[i] - ns[0], 1)
    after = (y[i] - y[-1]) / max(ns[-1] - ns[i], 1)
    return float(before), float(after)


def bands_for(ns, errors, tol: float):
    for n, e in zip(ns, errors):
        if e <= tol:
            return int(n)
    return None


# ----------------------------------------------------------------------------
# the ground-truth renderer on a subset
# ----------------------------------------------------------------------------
def _gt_scenes():
    """(sphere-alone RayScene, sphere-on-floor RayScene) in the world frame (+Y up)."""
    from ..procedural import icosphere, sphere_on_plane
    from ..raycast import RayScene

    v, f = icosphere(5)
    alone = RayScene(v, f)
    m = sphere_on_plane(subdivisions=5, floor_cells=4, floor_size=12.0)
    return alone, RayScene(m["vertices"], m["faces"])


def groundtruth_check(image, normals, floor_points, samples: int, seed: int, scenes):
    """Ground-truth renderer (two seeds) on sphere and floor points; world = Pᵀ · SH frame."""
    from ..groundtruth import ground_truth_radiance

    P = lt.P_Y_UP
    alone, on_floor = scenes
    out = {}
    for surface, scene, pts, nrm in (
            ("sphere", alone, normals, normals),
            ("floor", on_floor, floor_points, np.tile([0.0, 0.0, 1.0], (len(floor_points), 1)))):
        pw, nw = pts @ P, nrm @ P  # rows: d_world = Pᵀ d_sh
        alb = np.ones_like(pw)
        runs = [ground_truth_radiance(scene, pw, nw, alb, image, up="y", samples=samples, rng=seed + k)
                for k in range(2)]
        out[surface] = runs
    return out


# ----------------------------------------------------------------------------
# the study
# ----------------------------------------------------------------------------
def measure(probes, n_max: int, n_sphere: int, floor_side: int, gt_samples: int, gt_points, seed: int,
            log=print):
    normals = sh.fibonacci_sphere(n_sphere)
    floor = floor_grid(floor_side)
    Ts = sphere_transfer(normals, n_max)
    Tf = floor_transfer(floor, n_max)
    rows, gt_rows = [], []
    scenes = _gt_scenes() if gt_samples else None
    sub_s = np.linspace(0, n_sphere - 1, min(gt_points[0], n_sphere)).astype(int)
    sub_f = np.linspace(0, len(floor) - 1, min(gt_points[1], len(floor))).astype(int)
    for label, kind, source, img in probes:
        t0 = time.perf_counter()
        H, W = img.shape[:2]
        Bs, Bf = reference_radiance(img, normals, floor)
        refs = {"sphere": (Ts, Bs), "floor": (Tf, Bf)}
        scale = float(np.mean(img))
        coeffs = {}
        for win in WINDOWS:
            for n in range(1, n_max + 1):
                L = lt.project_probe(img, n, window=None if win == "none" else win)
                coeffs[win, n] = L
                neg_probe, depth = probe_negative_fraction(L, H, W, scale)
                c = n * n
                for surface, (T, B) in refs.items():
                    relit = T[:, :c] @ L
                    rms = float(np.sqrt(np.mean(B**2)))
                    rows.append((label, kind, surface, win, n, rel_rms(relit, B), negative_fraction(relit, rms),
                                 neg_probe, depth))
        if gt_samples:
            gt = groundtruth_check(img, normals[sub_s], floor[sub_f], gt_samples, seed, scenes)
            L = coeffs["none", n_max]
            for surface, idx, (T, B) in (("sphere", sub_s, refs["sphere"]), ("floor", sub_f, refs["floor"])):
                g1, g2 = gt[surface]
                gmean = 0.5 * (g1 + g2)
                noise = rel_rms(g1, g2) / math.sqrt(2.0) / math.sqrt(2.0)  # one run's noise, then the mean's
                relit = T[idx, :n_max * n_max] @ L
                gt_rows.append((label, surface, len(idx), gt_samples, rel_rms(gmean, B[idx]), noise,
                                rel_rms(relit, gmean), rel_rms(relit, B[idx])))
        log(f"  {label}: {time.perf_counter() - t0:.1f} s")
    return rows, gt_rows


HEADER = ["probe", "kind", "surface", "window", "n_bands", "rel_rms_error", "negative_relit_fraction",
          "negative_probe_fraction", "probe_min_over_mean"]
GT_HEADER = ["probe", "surface", "points", "samples", "groundtruth_vs_reference", "groundtruth_noise",
             "relit_nmax_vs_groundtruth", "relit_nmax_vs_reference"]


def _series(rows, label, surface, window, col):
    sel = sorted((r for r in rows if r[0] == label and r[2] == surface and r[3] == window), key=lambda r: r[4])
    return [r[4] for r in sel], [r[col] for r in sel]


def summarise(rows, gt_rows, probes, n_max, notes, quick, seconds):
    labels = [p[0] for p in probes]
    show = [n for n in (1, 2, 3, 4, 6, 8, 12) if n <= n_max]
    lines = ["# SH truncation error and ringing against n_bands", "",
             f"{'Quick' if quick else 'Full'} run, {seconds:.0f} s. Relit radiance T_n · L_n against the exact "
             "direct lighting of the probe's pixels on surfaces with closed-form transfer "
             "(see `prtbake/study/bands.py`): the band limit is the only error. "
             "Error = relative RMS over points and RGB. Knee = breakpoint of the best two-line fit of "
             "log10 error against n_bands.", ""]
    for surface, title in (("sphere", "Convex sphere, unshadowed (irradiance)"),
                           ("floor", "Floor beside a sphere resting on it (shadowed)")):
        lines += [f"## {title}", "",
                  "| probe | " + " | ".join(f"n={n}" for n in show) + " | knee | bands for 1 % |",
                  "|---|" + "---|" * len(show) + "---|---|"]
        for lab in labels:
            ns, es = _series(rows, lab, surface, "none", 5)
            k = knee(ns, es)
            b1 = bands_for(ns, es, TOL_1PCT)
            lines.append(f"| {lab} | " + " | ".join(f"{es[ns.index(n)]:.1e}" for n in show)
                         + f" | {k} | {b1 if b1 else f'> {n_max}'} |")
        lines.append("")
    lines += ["## Ringing: negative radiance with and without each window", "",
              "Fraction of the sphere of directions where the band-limited probe is negative (any channel), "
              f"and of floor points whose relit radiance is negative, at n = 4 / 8 / {n_max}; 'depth' is the "
              "probe's most negative value over its mean radiance (worst over the bands); "
              f"'error' is the floor's relit error at n = {n_max} with that window (the windows' price).", "",
              "| probe | window | probe < 0 | depth | floor relit < 0 | error |", "|---|---|---|---|---|---|"]
    for lab in labels:
        for win in WINDOWS:
            ns, negp = _series(rows, lab, "floor", win, 7)
            _, negf = _series(rows, lab, "floor", win, 6)
            _, es = _series(rows, lab, "floor", win, 5)
            _, depth = _series(rows, lab, "floor", win, 8)
            pick = [n for n in (4, 8, n_max) if n in ns]
            lines.append(f"| {lab} | {win} | " + " / ".join(f"{negp[ns.index(n)]:.3f}" for n in pick)
                         + f" | {min(0.0, min(depth)):.1e} | " + " / ".join(f"{negf[ns.index(n)]:.3f}" for n in pick)
                         + f" | {es[-1]:.1e} |")
    if gt_rows:
        lines += ["", "## Cross-check with the ground-truth renderer (`prtbake.groundtruth`)", "",
                  "Mean of two seeds on a subset of the points; 'noise' is that mean's own Monte-Carlo error "
                  "(from the seeds' difference).", "",
                  f"| probe | surface | points | samples | GT vs reference | GT noise | relit n={n_max} vs GT |",
                  "|---|---|---|---|---|---|---|"]
        for r in gt_rows:
            lines.append(f"| {r[0]} | {r[1]} | {r[2]} | {r[3]} | {r[4]:.1e} | {r[5]:.1e} | {r[6]:.1e} |")
    if notes:
        lines += ["", "Notes: " + "; ".join(notes)]
    lines += ["", "![error against bands](bands.png)", "", "![ringing](ringing.png)"]
    return "\n".join(lines) + "\n"


_MARKERS = "osD^v<>pP*"


def plot(rows, probes, n_max, out: Path):
    plt = pyplot(NAME)
    labels = [p[0] for p in probes]
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for ax, surface, title in ((axes[0], "sphere", "convex sphere, unshadowed"),
                               (axes[1], "floor", "floor beside a sphere (shadowed)")):
        for i, lab in enumerate(labels):
            ns, es = _series(rows, lab, surface, "none", 5)
            col = colors[i % len(colors)]
            ax.semilogy(ns, es, "-", marker=_MARKERS[i % len(_MARKERS)], ms=4, color=col, label=lab)
            k = knee(ns, es)
            ax.plot([k], [es[ns.index(k)]], "o", ms=11, mfc="none", mec=col, mew=1.5)
        ax.axhline(TOL_1PCT, color="0.5", ls=":", lw=1)
        ax.set_xlabel("n_bands")
        ax.set_ylabel("relative RMS error of relit radiance")
        ax.set_title(f"{title} (circles: knee)", fontsize=10)
        ax.set_xticks(range(1, n_max + 1))
        ax.grid(alpha=0.3, which="both")
    handles, names = axes[0].get_legend_handles_labels()
    fig.legend(handles, names, loc="lower center", ncol=min(4, len(names)), fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.06 * math.ceil(len(names) / 4), 1, 1))
    save_figure(fig, out / "bands.png")
    plt.close(fig)

    # ringing: one sun-like and one studio probe (the real one when present), each window
    pick = {}
    for i, (lab, kind, *_rest) in enumerate(probes):
        if kind in ("sun", "studio"):
            pick[kind] = (i, lab)
    styles = {"none": "-", "hanning": "--", "lanczos": "-.", "nonnegative": ":"}
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.4))
    for kind, col in (("sun", "tab:red"), ("studio", "tab:blue")):
        if kind not in pick:
            continue
        i, lab = pick[kind]
        for win in WINDOWS:
            ns, negp = _series(rows, lab, "floor", win, 7)
            _, negf = _series(rows, lab, "floor", win, 6)
            _, es = _series(rows, lab, "floor", win, 5)
            kw = dict(color=col, ls=styles[win], marker=_MARKERS[i % len(_MARKERS)], ms=3)
            axes[0].plot(ns, negp, label=f"{lab}, window {win}", **kw)
            axes[1].plot(ns, negf, **kw)
            axes[2].semilogy(ns, es, **kw)
    axes[0].set_ylabel("fraction of directions where the probe < 0")
    axes[1].set_ylabel("fraction of floor points with relit radiance < 0")
    axes[2].set_ylabel("relative RMS error (floor)")
    axes[0].set_title("ringing of the band-limited probe", fontsize=10)
    axes[1].set_title("ringing in relit radiance (contact shadow)", fontsize=10)
    axes[2].set_title("what each window costs in accuracy", fontsize=10)
    for ax in axes:
        ax.set_xlabel("n_bands")
        ax.set_xticks(range(1, n_max + 1))
        ax.grid(alpha=0.3, which="both")
    handles, names = axes[0].get_legend_handles_labels()
    fig.legend(handles, names, loc="lower center", ncol=4, fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.06 * math.ceil(len(names) / 4), 1, 1))
    save_figure(fig, out / "ringing.png")
    plt.close(fig)


def run(args) -> int:
    n_max = int(args.max_bands)
    if not 3 <= n_max <= 16:
        raise ValueError(f"--max-bands must be between 3 and 16, got {n_max}")
    height = 64 if args.quick else int(args.probe_height)
    if height < 16 or height > 1024:
        raise ValueError(f"--probe-height must be between 16 and 1024, got {height}")
    gt_samples = 256 if args.quick else int(args.gt_samples)
    if gt_samples != 0 and gt_samples < 2:
        raise ValueError(f"--gt-samples must be 0 (no cross-check) or >= 2, got {gt_samples}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    pyplot(NAME)  # fail before the work when matplotlib is missing
    t0 = time.perf_counter()
    probes, notes = study_probes(args.quick, height)
    print(f"study bands: {len(probes)} probes at {2 * height} x {height}, n_bands 1..{n_max}")
    rows, gt_rows = measure(probes, n_max, n_sphere=256 if args.quick else 1024,
                            floor_side=21 if args.quick else 41, gt_samples=gt_samples,
                            gt_points=(32, 48) if args.quick else (64, 96), seed=int(args.seed))
    write_csv(out / "bands.csv", HEADER, rows, line_end="\n")
    write_csv(out / "bands_groundtruth.csv", GT_HEADER, gt_rows, line_end="\n")
    plot(rows, probes, n_max, out)
    text = summarise(rows, gt_rows, probes, n_max, notes, args.quick, time.perf_counter() - t0)
    write_text(out / "bands.md", text)
    print(text)
    print(f"wrote bands.csv, bands_groundtruth.csv, bands.png, ringing.png and bands.md in {out}")
    return 0
