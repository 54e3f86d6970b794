"""Failure regime: self-intersection — a fixed ray epsilon against prtbake's scale-aware one.

A visibility ray leaves a vertex from ``p + ε n`` (Embree's tnear is 0).
Too small an ε and the ray hits the surface it leaves (*acne*: spurious
self-occlusion); too large and the origin jumps past a thin occluder (*light
leaks*).  prtbake sets ε = ``EPS_REL`` × the scene's bounding-box diagonal
and traces in a recentred, unit-diagonal float32 frame
(:class:`prtbake.raycast.RayScene`), so both failure modes should be absent
at any scale.  This study scales two scenes by 10⁻³ … 10⁴ and counts wrong
rays for each ε policy, on the baker's ray pattern (the default sampler's
cosine-weighted directions, one per-vertex turn about the normal), against
a per-ray analytic answer:

``dome`` (acne)
    the open upper half of an icosphere of radius 1 with radial normals.  The
    polyhedron is inscribed in the sphere, so it lies entirely below the
    tangent plane at each of its vertices: *no* ray with n·ω > 0 from a vertex
    can hit it.  Every occluded ray is acne.
``sheet`` (light leaks)
    a 1 × 1 floor grid with a single-sided 1.2 × 1.2 sheet a gap of
    ``GAP_REL`` = 10⁻³ (of the floor's size) above it — a rug lying a hair
    above the floor.  A ray from a floor point is blocked exactly when it
    meets the sheet's rectangle at height g (a ray–plane test in float64);
    every blocked ray that escapes is a leak, every free one that is
    occluded is acne.

Both scenes are turned by a generic rotation, so no coordinate is exact in
float32.  The policies: prtbake's scale-aware ε, fixed ε = 10⁻³ and 10⁻⁴
world units (common hard-coded values), and ε = 0.  The study also bakes
both scenes at every scale with :func:`prtbake.bake.bake` at its defaults
and reports the visible fraction (T₀₀ / (ρ y₀₀)) against the analytic one
(1 on the dome; 1 − the view factor to the sheet's rectangle under it) and
how much the transfer changes with the scale.

Writes ``epsilon.csv``, ``epsilon_bake.csv``, ``epsilon.png`` and
``epsilon.md`` into ``--out``.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from .kit import (bake_ray_pattern, generic_rotation, merge_parts, pyplot, quad_grid, save_figure, write_csv,
                  write_text)

NAME = "epsilon"
HELP = "self-intersection: fixed ray epsilons vs prtbake's scale-aware one for scenes scaled 1e-3 .. 1e4 (acne, leaks)"

SCALES = (1e-3, 1e-2, 1e-1, 1.0, 1e1, 1e2, 1e3, 1e4)
QUICK_SCALES = (1e-3, 1.0, 1e4)
#: (label, ε in world units or None for prtbake's scale-aware RayScene.eps)
POLICIES = (("prtbake scale-aware", None), ("fixed 1e-3", 1e-3), ("fixed 1e-4", 1e-4), ("zero", 0.0))
#: gap between the floor and the sheet above it, as a fraction of the floor's side
GAP_REL = 1e-3
#: half-side of the sheet (the floor's half-side is 0.5)
SHEET_HALF = 0.6
#: translation of the dome (scaled with it), so its centre is not the origin
DOME_OFFSET = np.array([0.31, 0.17, -0.23])
_Y00 = 0.5 / math.sqrt(math.pi)


def add_arguments(p):
    p.add_argument("--samples", type=int, default=256, help="rays per vertex (default 256, the bake's default)")
    p.add_argument("--seed", type=int, default=5)


# ----------------------------------------------------------------------------
# scenes, in their own (untilted) frame; the study turns them by R
# ----------------------------------------------------------------------------
def dome(subdivisions: int):
    """Open upper half (z ≥ 0) of a unit icosphere: (vertices, faces, radial normals)."""
    from ..procedural import icosphere

    v, f = icosphere(subdivisions)
    f = f[(v[f][:, :, 2] >= -1e-12).all(axis=1)]
    used = np.unique(f)
    remap = np.full(len(v), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    v = v[used]
    return v, remap[f], v.copy()


def sheet_scene(cells: int):
    """Floor [−½, ½]² at y = 0 facing +y (cells × cells) and a sheet at y = GAP_REL facing −y.

    Returns (vertices, faces, normals, number of floor vertices — they come first).
    """
    floor = quad_grid([-0.5, 0.0, 0.5], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0], cells, cells)
    a = SHEET_HALF
    sheet = quad_grid([-a, GAP_REL, -a], [2 * a, 0.0, 0.0], [0.0, 0.0, 2 * a], 1, 1)
    v, f, n = merge_parts([floor, sheet])
    return v, f, n, len(floor[0])


def sheet_blocked(points, dirs) -> np.ndarray:
    """(v, S) bool: the ray from floor point p (y = 0) along d meets the sheet's rectangle (float64)."""
    t = GAP_REL / dirs[..., 1]
    hit = points[:, None, :] + t[..., None] * dirs
    return (np.abs(hit[..., 0]) <= SHEET_HALF) & (np.abs(hit[..., 2]) <= SHEET_HALF)


def corner_view_factor(a, b, c):
    """View factor from a differential area to a parallel a × b rectangle at height c, normal through a corner."""
    X, Y = a / c, b / c
    sx, sy = np.sqrt(1 + X * X), np.sqrt(1 + Y * Y)
    return (X / sx * np.arctan(Y / sx) + Y / sy * np.arctan(X / sy)) / (2.0 * np.pi)


def sheet_visible_fraction(points) -> np.ndarray:
    """(v,) exact cosine-weighted visible fraction of floor points under the sheet: 1 − view factor."""
    x, z = points[:, 0], points[:, 2]
    a = SHEET_HALF
    F = sum(corner_view_factor(sx, sz, GAP_REL) for sx in (a - x, a + x) for sz in (a - z, a + z))
    return 1.0 - F


# ----------------------------------------------------------------------------
# the measurement
# ----------------------------------------------------------------------------
def count_wrong(scene, points, normals, dirs, blocked, eps):
    """(wrong occluded, wrong escaped) ray counts of a RayScene for origins points + eps · normals."""
    S = dirs.shape[1]
    o = np.repeat(points + eps * normals, S, axis=0)
    occ = scene.occluded(o, dirs.reshape(-1, 3)).reshape(blocked.shape)
    return int(np.sum(occ & ~blocked)), int(np.sum(~occ & blocked))


def measure(scales, subdivisions: int, cells: int, samples: int, seed: int):
    from ..bake import bake
    from ..mesh import Mesh
    from ..raycast import RayScene

    R = generic_rotation()
    rng = np.random.default_rng(seed)
    dv, df, dn = dome(subdivisions)
    sv, sf, sn, n_floor = sheet_scene(cells)
    cases = {
        "dome": dict(v=dv, f=df, n=dn, probe=np.arange(len(dv)), offset=DOME_OFFSET),
        "sheet": dict(v=sv, f=sf, n=sn, probe=np.arange(n_floor), offset=np.zeros(3)),
    }
    rows, bake_rows = [], []
    for name, c in cases.items():
        idx = c["probe"]
        local_dirs = bake_ray_pattern(c["n"][idx], samples, rng)  # untilted frame
        blocked = (np.zeros(local_dirs.shape[:2], bool) if name == "dome"
                   else sheet_blocked(c["v"][idx], local_dirs))
        vt, nt, dt = c["v"] @ R.T, c["n"] @ R.T, local_dirs @ R.T
        analytic = (np.ones(len(idx)) if name == "dome" else sheet_visible_fraction(c["v"][idx]))
        for s in scales:
            vs = (vt + c["offset"]) * s
            scene = RayScene(vs, c["f"])
            for label, eps in POLICIES:
                e = scene.eps if eps is None else eps
                wo, we = count_wrong(scene, vs[idx], nt[idx], dt, blocked, e)
                rows.append((name, s, label, e, e / scene.diagonal, blocked.size, int(blocked.sum()), wo, we,
                             (wo + we) / blocked.size))
            tf = bake(Mesh.from_arrays(vs, c["f"], normals=nt, albedo=1.0))
            T = tf.transfer.astype(np.float64)
            vis = T[idx, 0] / _Y00
            bake_rows.append((name, s, tf.meta["eps"], float(vis.mean()), float(analytic.mean()),
                              float(np.max(np.abs(vis - analytic))), T))
    # transfer change against the unit-scale bake, per scene
    out_bake = []
    for name in cases:
        ref = next(r[6] for r in bake_rows if r[0] == name and r[1] == 1.0) if 1.0 in scales else None
        for r in bake_rows:
            if r[0] != name:
                continue
            d = float(np.max(np.abs(r[6] - ref)) / np.max(np.abs(ref))) if ref is not None else float("nan")
            out_bake.append(r[:6] + (d,))
    return rows, out_bake


HEADER = ["scene", "scale", "policy", "eps_world", "eps_over_diagonal", "rays", "rays_truly_blocked",
          "wrong_occluded", "wrong_escaped", "wrong_fraction"]
BAKE_HEADER = ["scene", "scale", "bake_eps_world", "visible_fraction_bake", "visible_fraction_analytic",
               "max_abs_visible_error", "max_rel_transfer_change_vs_scale_1"]


def plot(rows, out: Path):
    plt = pyplot(NAME)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.0))
    styles = {"prtbake scale-aware": ("tab:green", "o", "-"), "fixed 1e-3": ("tab:orange", "s", "--"),
              "fixed 1e-4": ("tab:red", "^", "--"), "zero": ("0.4", "x", ":")}
    for ax, scene, col, title in ((axes[0], "dome", 7, "acne: open convex dome (every occluded ray is wrong)"),
                                  (axes[1], "sheet", 8, f"leaks: floor under a sheet {GAP_REL:g} × size above it")):
        for label, _ in POLICIES:
            sel = sorted((r for r in rows if r[0] == scene and r[2] == label), key=lambda r: r[1])
            c, m, ls = styles[label]
            y = [r[col] / (r[5] if scene == "dome" else max(r[6], 1)) for r in sel]
            ax.semilogx([r[1] for r in sel], y, ls=ls, marker=m, color=c, label=label)
        ax.set_xlabel("scene scale (world units per model unit)")
        ax.set_ylabel("fraction of rays wrongly occluded" if scene == "dome"
                      else "fraction of blocked rays that escape")
        ax.set_ylim(-0.03, 1.03)
        ax.set_title(title, fontsize=10)
        ax.grid(alpha=0.3, which="both")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, out / "epsilon.png")
    plt.close(fig)


def summarise(rows, bake_rows, scales, quick, seconds, samples):
    lines = ["# Self-intersection: fixed ray epsilon vs prtbake's scale-aware one", "",
             f"{'Quick' if quick else 'Full'} run, {seconds:.0f} s; {samples} rays per vertex on the bake's pattern. "
             "Acne = rays wrongly occluded on the open convex dome (which no outgoing ray can hit); "
             f"leak = blocked rays that escape from a floor with a sheet {GAP_REL:g} of its size above it.", "",
             "| policy | scene | " + " | ".join(f"{s:g}" for s in scales) + " |",
             "|---|---|" + "---|" * len(scales)]
    for label, _ in POLICIES:
        for scene, col, den in (("dome", 7, 5), ("sheet", 8, 6)):
            vals = []
            for s in scales:
                r = next(r for r in rows if r[0] == scene and r[2] == label and r[1] == s)
                vals.append(f"{r[col] / max(r[den], 1):.3f}")
            lines.append(f"| {label} | {scene} {'acne' if scene == 'dome' else 'leak'} | " + " | ".join(vals) + " |")
    lines += ["", "## prtbake's default bake at every scale", "",
              "| scene | scale | ε (world) | visible fraction (bake) | analytic | max abs error | "
              "max rel. transfer change vs scale 1 |", "|---|---|---|---|---|---|---|"]
    for r in bake_rows:
        lines.append(f"| {r[0]} | {r[1]:g} | {r[2]:.2e} | {r[3]:.5f} | {r[4]:.5f} | {r[5]:.2e} | {r[6]:.1e} |")
    lines += ["", "![epsilon](epsilon.png)"]
    return "\n".join(lines) + "\n"


def run(args) -> int:
    samples = int(args.samples)
    if not 8 <= samples <= 4096:
        raise ValueError(f"--samples must be between 8 and 4096, got {samples}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    pyplot(NAME)
    t0 = time.perf_counter()
    scales = QUICK_SCALES if args.quick else SCALES
    if args.quick:
        samples = min(samples, 64)
    rows, bake_rows = measure(scales, 3 if args.quick else 4, 8 if args.quick else 16, samples, int(args.seed))
    write_csv(out / "epsilon.csv", HEADER, rows, line_end="\n")
    write_csv(out / "epsilon_bake.csv", BAKE_HEADER, bake_rows, line_end="\n")
    plot(rows, out)
    text = summarise(rows, bake_rows, scales, args.quick, time.perf_counter() - t0, samples)
    write_text(out / "epsilon.md", text)
    print(text)
    print(f"wrote epsilon.csv, epsilon_bake.csv, epsilon.png and epsilon.md in {out}")
    return 0
