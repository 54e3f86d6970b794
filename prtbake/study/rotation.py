"""Where each SH rotation method is exact, where it drifts, where it breaks.

Writes into ``args.out``:

``rotation_accuracy.csv``
    method, angle ("generic" ≈ 2.2 rad / "small" = 1e-3 rad), l,
    equivariance_error = max over random d of |y_l(R d) − D_l y_l(d)| divided
    by the band's scale √((2l+1)/4π) (the oracle is ``prtbake.sh.eval_sh``,
    accurate to l = 2000), orthogonality_error = max|D_l D_lᵀ − I|.
``rotation_krivanek.csv``
    n_bands 3–8, y-angle, measured ‖D̃ − D‖₂ against the exact rotation, and
    the closed form :func:`prtbake.rotation.krivanek_error`.
``rotation_timing.csv``
    method, n_bands, mode ("single": one call rotating one coefficient
    vector; "batch": per rotation inside one batched ``sh_rotation`` call),
    seconds per rotation (median of repeats), and for the peer, pyshtools'
    ``SHRotateRealCoef``, its agreement with ``rotate`` on the same rotation.
``rotation_drift.csv``
    10⁴ composed small rotations per method: max deviation of the product
    from the exact rotation by the total angle, and its loss of
    orthogonality.
``rotation.png`` (the four panels) and ``rotation.md`` (the numbers).

pyshtools' conventions, checked here on every timed case: its real
coefficients are 4π-normalised without the Condon–Shortley phase, so
``cilm[0, l, m] = f[l(l+1)+m] / √(4π)``, ``cilm[1, l, m] = f[l(l+1)−m] /
√(4π)``; its Euler angles rotate the coordinate system, so our body rotation
R = Rz(α) Ry(β) Rz(γ) is its ``x = (−γ, −β, −α)``.
"""

from __future__ import annotations

import math
import time

import numpy as np

from .. import rotation as rt
from .. import sh
from ..parallel import one_blas_thread
from ..validate import check_flag
from ..io import atomic_output
from . import kit

NAME = "rotation"
HELP = "SH rotation: accuracy vs band, Krivanek error vs angle, speed vs pyshtools, drift"

GENERIC_AXIS = np.array([0.48, -0.36, 0.80])
GENERIC_ANGLE = 2.2
SMALL_ANGLE = 1e-3
DRIFT_STEPS = 10_000
DRIFT_BANDS = 8


def add_arguments(p):
    p.add_argument("--max-band", type=int, default=120, help="highest band l of the accuracy sweep (default 120)")
    p.add_argument("--seed", type=int, default=7, help="seed of the random directions and coefficients")


def median_time(f, min_time=0.02, repeats=5):
    """Median over ``repeats`` of the per-call time, each repeat ≥ ``min_time``."""
    f()
    t0 = time.perf_counter()
    f()
    one = max(time.perf_counter() - t0, 1e-7)
    reps = max(1, int(min_time / one))
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(reps):
            f()
        ts.append((time.perf_counter() - t0) / reps)
    return float(np.median(ts))


def _band_errors(blocks, R, dirs, n):
    """Per-band (equivariance, orthogonality) errors of blocks D_l against eval_sh."""
    y = sh.eval_sh(dirs, n)
    yr = sh.eval_sh(dirs @ R.T, n)
    rows = []
    for l, b in enumerate(blocks):
        i, j = l * l, (l + 1) ** 2
        scale = math.sqrt((2 * l + 1) / (4 * math.pi))
        eq = np.abs(yr[:, i:j] - y[:, i:j] @ b.T).max() / scale
        orth = np.abs(b @ b.T - np.eye(2 * l + 1)).max()
        rows.append((l, float(eq), float(orth)))
    return rows


def accuracy(n, rng, n_dirs):
    dirs = rng.normal(size=(n_dirs, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    out = []
    for label, angle in (("generic", GENERIC_ANGLE), ("small", SMALL_ANGLE)):
        R = rt.axis_angle_to_matrix(GENERIC_AXIS, angle)
        for method in ("ivanic", "zyz"):
            for l, eq, orth in _band_errors(rt.sh_rotation_blocks(R, n, method), R, dirs, n):
                out.append((method, label, l, eq, orth))
        Rz = rt.axis_angle_to_matrix([0, 0, 1], angle)
        for l, eq, orth in _band_errors(rt.sh_rotation_blocks(Rz, n, "z"), Rz, dirs, n):
            out.append(("z", label, l, eq, orth))
        if label == "small":
            blocks = rt.sh_rotation_blocks(R, n, "krivanek", krivanek_tol=np.inf)
            for l, eq, orth in _band_errors(blocks, R, dirs, n):
                out.append(("krivanek", label, l, eq, orth))
        # zonal: B.37 of the zonal function with f_l0 = 1 in every band; the
        # turned function at R d must equal the original at d, band by band
        f = np.zeros(n * n)
        f[[l * (l + 1) for l in range(n)]] = 1.0
        g = rt.rotate(f, R, method="zonal")
        y, yr = sh.eval_sh(dirs, n), sh.eval_sh(dirs @ R.T, n)
        for l in range(n):
            i, j = l * l, (l + 1) ** 2
            scale = math.sqrt((2 * l + 1) / (4 * math.pi))
            eq = np.abs(yr[:, i:j] @ g[i:j] - y[:, l * (l + 1)]).max() / scale
            out.append(("zonal", label, l, float(eq), float("nan")))
    return out


def krivanek_sweep(angles):
    out = []
    for n in range(3, 9):
        for b in angles:
            R = rt.euler_zyz_to_matrix(0.7, b, -1.9)
            approx = rt.sh_rotation(R, n, "krivanek", krivanek_tol=np.inf)
            exact = rt.sh_rotation(R, n)
            out.append((n, float(b), float(np.linalg.norm(approx - exact, 2)), float(rt.krivanek_error(b, n))))
    return out


def _tol_angle(n, tol=rt.KRIVANEK_TOL):
    """Largest y-angle whose krivanek_error at n bands is ≤ tol (bisection)."""
    lo, hi = 0.0, 4.0
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if rt.krivanek_error(mid, n) <= tol else (lo, mid)
    return lo


def to_cilm(f, n):
    """Our (n²,) coefficients → pyshtools' (2, n, n) 4π-normalised, no-Condon–Shortley cilm."""
    c = np.zeros((2, n, n))
    s = 1 / math.sqrt(4 * math.pi)
    for l in range(n):
        i = l * (l + 1)
        c[0, l, :l + 1] = f[i: i + l + 1] * s  # cos terms, m = 0 … l
        c[1, l, 1:l + 1] = f[i - l: i][::-1] * s  # sin terms, m = 1 … l ↔ index i − m
    return c


def from_cilm(c, n):
    """Inverse of :func:`to_cilm`."""
    f = np.zeros(n * n)
    s = math.sqrt(4 * math.pi)
    for l in range(n):
        i = l * (l + 1)
        f[i: i + l + 1] = c[0, l, :l + 1] * s
        f[i - l: i] = c[1, l, l:0:-1] * s
    return f


def timing(bands, rng, batch, min_time=0.02, repeats=5):
    try:
        from pyshtools.rotate import SHRotateRealCoef, djpi2
    except ImportError:  # the peer is optional: the study still times prtbake
        SHRotateRealCoef = djpi2 = None
    alpha, beta, gamma = 0.7, 1.1, -0.4
    R = rt.euler_zyz_to_matrix(alpha, beta, gamma)
    Rs = rt.euler_zyz_to_matrix(alpha, 2e-3, gamma)  # krivanek's regime
    Rz = rt.euler_zyz_to_matrix(alpha, 0.0, 0.0)
    q = rng.normal(size=(batch, 4))
    RK_all = rt.quat_to_matrix(q / np.linalg.norm(q, axis=1, keepdims=True))
    RKs_all = rt.euler_zyz_to_matrix(rng.uniform(-3, 3, batch), rng.uniform(0, 2e-3, batch),
                                     rng.uniform(-3, 3, batch))
    RKz_all = rt.euler_zyz_to_matrix(rng.uniform(-3, 3, batch), 0.0, 0.0)
    rows = []
    for n in bands:
        # batch sizes: ~0.1 s of work per call; the full (K, n², n²) matrices
        # of "ivanic-matrix" also kept under ~200 MB
        kb = int(min(batch, max(16, 4e7 // n ** 4)))
        km = int(min(kb, max(8, 2e8 // (8 * n ** 4))))
        RK, RKs, RKz = RK_all[:kb], RKs_all[:kb], RKz_all[:kb]
        f = rng.normal(size=n * n)
        fz = np.zeros(n * n)
        fz[[l * (l + 1) for l in range(n)]] = f[[l * (l + 1) for l in range(n)]]
        kt = {"krivanek_tol": np.inf}
        cases = {  # (one rotation, a batch of kb) of the same coefficients
            "ivanic": (lambda: rt.rotate(f, R), lambda: rt.rotate(f, RK, n_threads=1)),
            "zyz": (lambda: rt.rotate(f, R, method="zyz"), lambda: rt.rotate(f, RK, method="zyz", n_threads=1)),
            "z": (lambda: rt.rotate(f, Rz, method="z"), lambda: rt.rotate(f, RKz, method="z", n_threads=1)),
            "krivanek": (lambda: rt.rotate(f, Rs, method="krivanek", **kt),
                         lambda: rt.rotate(f, RKs, method="krivanek", n_threads=1, **kt)),
            "zonal": (lambda: rt.rotate(fz, R, method="zonal"), lambda: rt.rotate(fz, RK, method="zonal")),
        }
        for method, (single, batched) in cases.items():
            rows.append((method, n, "single", median_time(single, min_time, repeats), ""))
            rows.append((method, n, "batch", median_time(batched, 2 * min_time, max(3, repeats // 2)) / kb, ""))
        rows.append(("ivanic-matrix", n, "single", median_time(lambda: rt.sh_rotation(R, n), min_time, repeats), ""))
        rows.append(("ivanic-matrix", n, "batch",
                     median_time(lambda: rt.sh_rotation(RK[:km], n, n_threads=1), 2 * min_time,
                                  max(3, repeats // 2)) / km, ""))
        if SHRotateRealCoef is not None:
            dj = djpi2(n - 1)
            cilm = to_cilm(f, n)
            x = np.array([-gamma, -beta, -alpha])
            agree = float(np.abs(from_cilm(SHRotateRealCoef(cilm, x, dj), n) - rt.rotate(f, R)).max())
            rows.append(("pyshtools", n, "single", median_time(lambda: SHRotateRealCoef(cilm, x, dj), min_time, repeats),
                         agree))
            rows.append(("pyshtools-djpi2", n, "setup", median_time(lambda: djpi2(n - 1), min_time, repeats), ""))
    return rows


def drift(steps=DRIFT_STEPS, n=DRIFT_BANDS, step=SMALL_ANGLE):
    """Compose ``steps`` rotations by ``step`` rad; compare with one rotation by the total."""
    w = 2 * n - 1
    out = []
    for method, axis in (("ivanic", GENERIC_AXIS), ("zyz", GENERIC_AXIS), ("z", [0, 0, 1]),
                         ("krivanek", GENERIC_AXIS)):
        opts = {"krivanek_tol": np.inf} if method == "krivanek" else {}
        blocks = rt.sh_rotation_blocks(rt.axis_angle_to_matrix(axis, step), n, method, **opts)
        pad = np.zeros((n, w, w))
        acc = np.zeros((n, w, w))
        for l, b in enumerate(blocks):
            pad[l, :2 * l + 1, :2 * l + 1] = b
            acc[l, :2 * l + 1, :2 * l + 1] = np.eye(2 * l + 1)
        for _ in range(steps):
            acc = pad @ acc
        exact = rt.sh_rotation_blocks(rt.axis_angle_to_matrix(axis, step * steps), n, "zyz")
        dev = max(float(np.abs(acc[l, :2 * l + 1, :2 * l + 1] - exact[l]).max()) for l in range(n))
        orth = max(float(np.abs(acc[l, :2 * l + 1, :2 * l + 1] @ acc[l, :2 * l + 1, :2 * l + 1].T
                                - np.eye(2 * l + 1)).max()) for l in range(n))
        out.append((method, n, steps, step, dev, orth))
    return out


def _plot(path, acc, kr, tim, dr, tol_angles):
    plt = kit.pyplot(NAME)
    fig, ax = plt.subplots(2, 2, figsize=(13, 9.5))
    a = ax[0, 0]
    styles = {"ivanic": "C0", "zyz": "C1", "z": "C2", "zonal": "C3", "krivanek": "C4"}
    for method, colour in styles.items():
        for label, ls in (("generic", "-"), ("small", ":")):
            pts = [(l, max(e, 1e-18)) for m, lab, l, e, _ in acc if m == method and lab == label]
            if pts:
                ls_, es = zip(*pts)
                a.semilogy(ls_, es, ls, color=colour, label=f"{method} ({label})")
    a.axhline(1e-12, color="grey", lw=0.8, ls="--")
    a.set_xlabel("band l")
    a.set_ylabel("equivariance error / band scale")
    a.set_title(f"exactness vs band (generic {GENERIC_ANGLE} rad, small {SMALL_ANGLE:g} rad)")
    a.legend(fontsize=7, ncol=2)
    a = ax[0, 1]
    for n in range(3, 9):
        pts = sorted((b, m, p) for nn, b, m, p in kr if nn == n)
        b, m, p = zip(*pts)
        line, = a.loglog(b, m, "o", ms=3, label=f"n_bands={n}")
        a.loglog(b, p, "-", color=line.get_color(), lw=0.8)
        a.axvline(tol_angles[n], color=line.get_color(), lw=0.5, ls=":")
    a.axhline(rt.KRIVANEK_TOL, color="grey", lw=0.8, ls="--")
    a.set_xlabel("y-angle β (rad)")
    a.set_ylabel("‖D̃ − D‖₂")
    a.set_title("Křivánek: measured (dots), closed form (lines); dotted: β at 1e-3")
    a.legend(fontsize=7)
    a = ax[1, 0]
    for i, method in enumerate(("ivanic", "zyz", "z", "krivanek", "zonal", "ivanic-matrix", "pyshtools")):
        for mode, ls in (("single", "-o"), ("batch", "--s")):
            pts = sorted((n, t) for m, n, md, t, _ in tim if m == method and md == mode)
            if pts:
                ns, ts = zip(*pts)
                a.semilogy(ns, np.array(ts) * 1e6, ls, ms=3, color=f"C{i}", label=f"{method} ({mode})")
    a.set_xlabel("n_bands")
    a.set_ylabel("µs per rotation")
    a.set_title("time per rotation of one coefficient vector (single call; inside a batch, 1 thread)")
    a.legend(fontsize=7, ncol=2)
    a = ax[1, 1]
    names = [r[0] for r in dr]
    a.bar(np.arange(len(dr)) - 0.2, [max(r[4], 1e-18) for r in dr], 0.4, label="deviation from exact")
    a.bar(np.arange(len(dr)) + 0.2, [max(r[5], 1e-18) for r in dr], 0.4, label="loss of orthogonality")
    a.set_yscale("log")
    a.set_xticks(range(len(dr)), names)
    a.set_title(f"{dr[0][2]} composed rotations by {dr[0][3]:g} rad, n_bands={dr[0][1]}")
    a.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _first_above(acc, method, label, tol):
    for m, lab, l, e, _ in sorted(acc, key=lambda r: r[2]):
        if m == method and lab == label and e > tol:
            return l
    return None


def _summary(acc, kr, tim, dr, tol_angles, n_max, quick):
    def err_at(method, label, l):
        return next(e for m, lab, ll, e, _ in acc if m == method and lab == label and ll == l)

    def t(method, n, mode="single"):
        v = [x for m, nn, md, x, _ in tim if m == method and nn == n and md == mode]
        return v[0] if v else float("nan")

    L = [l for l in (10, 20, 40, 60, 80, 100, 120) if l <= n_max]
    lines = ["# SH rotation study", "",
             f"{'Quick run' if quick else 'Full run'}; machine: 2 shared cores (timings are medians of repeats, "
             "other work was running).", "",
             "## Exactness against eval_sh (equivariance error / band scale)", "",
             "| method | angle | " + " | ".join(f"l={l}" for l in L) + " | first l above 1e-12 |",
             "|---|---|" + "---|" * len(L) + "---|"]
    for method in ("ivanic", "zyz", "z", "zonal", "krivanek"):
        for label in ("generic", "small"):
            if not any(m == method and lab == label for m, lab, *_ in acc):
                continue
            first = _first_above(acc, method, label, 1e-12)
            lines.append(f"| {method} | {label} | " + " | ".join(f"{err_at(method, label, l):.1e}" for l in L)
                         + f" | {first if first is not None else f'none ≤ {n_max}'} |")
    lines += ["", "## Křivánek (Taylor-2 y-rotation) error", "",
              "| n_bands | " + " | ".join(f"β={b:g}" for b in (1e-3, 1e-2, 0.1)) + " | β at error 1e-3 |",
              "|---|---|---|---|---|"]
    for n in range(3, 9):
        vals = []
        for b in (1e-3, 1e-2, 0.1):
            vals.append(f"{float(rt.krivanek_error(b, n)):.1e}")
        lines.append(f"| {n} | " + " | ".join(vals) + f" | {tol_angles[n]:.3g} rad ({math.degrees(tol_angles[n]):.2f}°) |")
    worst = max(abs(m - p) / p for _, _, m, p in kr if p > 0)
    lines += ["", f"Measured spectral-norm error vs closed form: worst relative difference {worst:.1e}.", "",
              "## Time per rotation (µs)", "",
              "| n_bands | ivanic | zyz | z | krivanek | zonal | ivanic matrix | pyshtools | ivanic batch | zyz batch |"
              " krivanek batch | ivanic/pyshtools |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for n in sorted({nn for _, nn, *_ in tim}):
        ps = t("pyshtools", n)
        lines.append(f"| {n} | " + " | ".join(f"{t(m, n) * 1e6:.1f}" for m in
                                             ("ivanic", "zyz", "z", "krivanek", "zonal", "ivanic-matrix", "pyshtools"))
                     + " | " + " | ".join(f"{t(m, n, 'batch') * 1e6:.2f}" for m in ("ivanic", "zyz", "krivanek"))
                     + f" | {ps / t('ivanic', n):.2f} |")
    agree = [float(a) for m, *_, a in tim if m == "pyshtools" and a != ""]
    if agree:
        lines += ["", f"pyshtools agrees with rotate() on the same rotation to {max(agree):.1e} (max abs)."]
    lines += ["", f"## Drift: {dr[0][2]} composed rotations by {dr[0][3]:g} rad at n_bands={dr[0][1]}", "",
              "| method | deviation from exact | loss of orthogonality |", "|---|---|---|"]
    lines += [f"| {m} | {d:.1e} | {o:.1e} |" for m, _, _, _, d, o in dr]
    return "\n".join(lines) + "\n"


def run(args) -> int:
    kit.pyplot(NAME)  # fail before the work when matplotlib is missing
    n_max = 100 if args.quick else int(getattr(args, "max_band", 120))
    check_flag(n_max, "--max-band")
    out = kit.out_dir(args)
    rng = np.random.default_rng(int(getattr(args, "seed", 7)))
    with one_blas_thread():  # many small products: BLAS threads would only spin
        acc = accuracy(n_max + 1, rng, 12 if args.quick else 48)
    angles = np.logspace(-4, 0, 9 if args.quick else 25)
    kr = krivanek_sweep(angles)
    tol_angles = {n: _tol_angle(n) for n in range(3, 9)}
    bands = [2, 4, 9] if args.quick else [2, 3, 4, 5, 6, 7, 8, 9, 12, 16, 24]
    tim = timing(bands, rng, 500, 0.003, 3) if args.quick else timing(bands, rng, 10_000)
    dr = drift()
    kit.write_csv(out / "rotation_accuracy.csv", ["method", "angle", "l", "equivariance_error", "orthogonality_error"],
                  acc, digits=None)
    kit.write_csv(out / "rotation_krivanek.csv", ["n_bands", "angle_rad", "measured_error", "predicted_error"], kr,
                  digits=None)
    kit.write_csv(out / "rotation_timing.csv", ["method", "n_bands", "mode", "seconds_per_rotation", "peer_agreement"],
                  tim, digits=None)
    kit.write_csv(out / "rotation_drift.csv", ["method", "n_bands", "steps", "step_rad", "drift_error",
                                               "orthogonality_error"], dr, digits=None)
    with atomic_output(out / "rotation.png") as tmp:
        _plot(tmp, acc, kr, tim, dr, tol_angles)
    text = _summary(acc, kr, tim, dr, tol_angles, n_max, args.quick)
    kit.write_text(out / "rotation.md", text)
    print(text)
    print(f"wrote rotation_*.csv, rotation.png and rotation.md in {out}")
    return 0
