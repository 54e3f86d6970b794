"""Where B.4's factorial normalisation fails and the normalised recurrence does not.

The appendix evaluates y_l^m as K_l^m P_l^m with K_l^m from factorials
(B.4) and P_l^m from the unnormalised recurrence B.5–B.8.  In float64,
(l+|m|)! leaves the double range at l+|m| = 171, (2m−1)!! at m ≈ 150, and
long before that the ratio of two huge factorials loses digits and P_l^m's
growth cancels against K_l^m's decay.  This study measures, per band l, the
worst absolute error of that textbook route and of :func:`prtbake.sh.eval_sh`
against a reference, and where the textbook route returns Inf/NaN.

Reference: B.3–B.8 with exact factorials in 40-digit mpmath (mpmath is a
test/bench dependency), at the sampled (l, m, direction) triples.
"""

from __future__ import annotations

import math

import numpy as np

from .. import sh
from . import kit

NAME = "normalisation"
HELP = "B.4 factorial normalisation vs the stable normalised recurrence, as l grows"


def add_arguments(p):
    p.add_argument("--l-max", type=int, default=200, help="highest band l to test (default 200)")
    p.add_argument("--points", type=int, default=12, help="random directions (default 12)")
    p.add_argument("--seed", type=int, default=1)


def textbook_sh(l: int, m: int, dirs: np.ndarray) -> np.ndarray:
    """B.3 with B.4's factorials and B.5–B.8's unnormalised recurrence, in float64.

    Deliberately naive: this is the route the study shows failing.
    """
    x, y, z = dirs[:, 0], dirs[:, 1], dirs[:, 2]
    am = abs(m)
    with np.errstate(all="ignore"):
        try:
            k = math.sqrt((2 * l + 1) / (4 * math.pi) * float(math.factorial(l - am)) / float(math.factorial(l + am)))
        except OverflowError:
            k = math.inf if l - am > 170 else 0.0  # what float64 code computing factorials gets
        dfact = 1.0
        for j in range(1, 2 * am, 2):
            dfact *= j  # (2m−1)!! overflows to inf at m ≈ 150
        pmm = dfact * (1 - z * z) ** (am / 2)
        if l == am:
            p = pmm
        else:
            p0, p1 = pmm, z * (2 * am + 1) * pmm
            for ll in range(am + 2, l + 1):
                p0, p1 = p1, (z * (2 * ll - 1) * p1 - (ll + am - 1) * p0) / (ll - am)
            p = p1
        phi = np.arctan2(y, x)
        if m > 0:
            return math.sqrt(2) * k * np.cos(am * phi) * p
        if m < 0:
            return math.sqrt(2) * k * np.sin(am * phi) * p
        return k * p


def _mp_sh(l, m, d, mp):
    """B.3–B.8 with exact factorials in extended precision, at d/|d| (the reference)."""
    x, y, z = (mp.mpf(float(v)) for v in d)
    r = mp.sqrt(x * x + y * y + z * z)
    x, y, z = x / r, y / r, z / r
    am = abs(m)
    pmm = mp.fac2(2 * am - 1) * mp.sqrt(x * x + y * y) ** am if am else mp.mpf(1)
    if l == am:
        p = pmm
    else:
        p0, p1 = pmm, z * (2 * am + 1) * pmm
        for ll in range(am + 2, l + 1):
            p0, p1 = p1, (z * (2 * ll - 1) * p1 - (ll + am - 1) * p0) / (ll - am)
        p = p1
    k = mp.sqrt((2 * l + 1) / (4 * mp.pi) * mp.factorial(l - am) / mp.factorial(l + am))
    if m == 0:
        return k * p
    phi = mp.atan2(y, x)
    return mp.sqrt(2) * k * (mp.cos(am * phi) if m > 0 else mp.sin(am * phi)) * p


def _orders(l):
    """The m values sampled at band l: all for small l, else a spread incl. the extremes."""
    if l <= 8:
        return list(range(-l, l + 1))
    return sorted({-l, -l + 1, -(l // 2), -3, -1, 0, 1, 2, l // 3, l // 2, l - 1, l})


def measure(ls, n_points: int, seed: int, digits: int = 40):
    """Rows (l, textbook err, textbook non-finite fraction, float64 recurrence err, eval_sh err).

    Errors are max |value − reference| over the sampled (m, direction)
    pairs; the reference is mpmath at ``digits`` digits.
    """
    import mpmath as mp

    mp.mp.dps = digits
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n_points, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    n = max(ls) + 1
    ours = sh.eval_sh(d, n)
    f64 = sh.eval_plain_recurrence(d, n)  # the normalised recurrence in plain float64
    rows = []
    for l in ls:
        e_tb = e_64 = e_ours = 0.0
        nonfinite = count = 0
        for m in _orders(l):
            i = sh.sh_index(l, m)
            tb = textbook_sh(l, m, d)
            for k in range(n_points):
                ref = float(_mp_sh(l, m, d[k], mp))
                count += 1
                if np.isfinite(tb[k]):
                    e_tb = max(e_tb, abs(tb[k] - ref))
                else:
                    nonfinite += 1
                e_64 = max(e_64, abs(f64[k, i] - ref))
                e_ours = max(e_ours, abs(ours[k, i] - ref))
        rows.append((l, e_tb, nonfinite / count, e_64, e_ours))
    return rows


def run(args) -> int:
    plt = kit.pyplot(NAME)  # fail before the work when matplotlib is missing
    out = kit.out_dir(args)
    l_max = 180 if args.quick else args.l_max
    ls = ([0, 4, 20, 40, 60, 80, 84, 86, 100, 150, 180] if args.quick
          else sorted(set(range(0, l_max + 1, 5)) | {84, 85, 86, 87}))
    n_points = 4 if args.quick else args.points
    rows = measure(ls, n_points, args.seed)
    csv_path = out / "normalisation.csv"
    kit.write_csv(csv_path, ["l", "textbook_max_abs_error", "textbook_nonfinite_fraction",
                             "float64_recurrence_max_abs_error", "eval_sh_max_abs_error"], rows, digits=None)
    first_bad = next((r[0] for r in rows if r[2] > 0), None)
    first_1e6 = next((r[0] for r in rows if r[1] > 1e-6 or r[2] > 0), None)
    lines = [
        "# B.4 factorial normalisation vs the normalised recurrence",
        "",
        f"Random directions: {n_points}, seed {args.seed}; reference: B.3–B.8 with exact factorials "
        "in 40-digit mpmath. 'Textbook' = B.4's factorials and B.5–B.8 in float64 (as C or numpy code "
        "computes them).",
        "",
        f"- textbook route first returns Inf/NaN at l = {first_bad}",
        f"- textbook route first exceeds 1e-6 absolute error (or fails) at l = {first_1e6}",
        f"- the normalised recurrence in plain float64: worst {max(r[3] for r in rows):.2e} "
        f"(it drifts ~l ulp; why eval_sh switches to extended precision above "
        f"{sh.SCALED_ABOVE} bands)",
        f"- eval_sh's worst absolute error over l ≤ {l_max}: {max(r[4] for r in rows):.2e}",
    ]
    fig, ax = plt.subplots(figsize=(6.4, 3.6), dpi=110)
    tb = [r[1] if r[2] == 0 else np.nan for r in rows]
    ax.semilogy(ls, np.maximum(tb, 1e-17), "o-", ms=3, label="B.4 factorials + B.5–B.8 (float64)")
    ax.semilogy(ls, np.maximum([r[3] for r in rows], 1e-17), "^-", ms=3, label="normalised recurrence, float64")
    ax.semilogy(ls, np.maximum([r[4] for r in rows], 1e-17), "s-", ms=3, label="prtbake eval_sh")
    if first_bad is not None:
        ax.axvline(first_bad, color="r", ls=":", label=f"textbook Inf/NaN from l = {first_bad}")
    ax.set_xlabel("band l")
    ax.set_ylabel("max |error|")
    ax.set_title("Normalisation: factorials vs normalised recurrence")
    ax.legend(fontsize=8)
    fig.tight_layout()
    kit.save_figure(fig, out / "normalisation.png", dpi=110)
    plt.close(fig)
    lines.append("")
    lines.append("![normalisation](normalisation.png)")
    kit.write_text(out / "normalisation.md", "\n".join(lines) + "\n")
    print("\n".join(lines))
    print(f"wrote {csv_path}")
    return 0
