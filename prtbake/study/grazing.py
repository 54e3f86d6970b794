"""Failure regime: grazing geometry — creases, thin walls, coplanar faces, double-sided sheets.

Each case is a small planar scene (world frame, +Y up) and a set of probe
vertices whose exact transfer is known: the visible set of directions is a
half-space or a quarter-space (a wedge about a crease line), so
T_i = (ρ/π) ∫_visible max(0, n·ω) y_i(ω) dω is a product Gauss rule in
(θ, φ) about the crease line — exact, the integrand being a trigonometric
polynomial (:func:`wedge_transfer`).  The cases:

``crease, welded``
    a floor meeting a wall at a right angle (a concave crease), the crease
    vertices shared, their normal the average (45°): they see the quarter
    space between floor and wall.
``crease, split: floor`` / ``crease, split: wall``
    the same crease with separate floor and wall vertices (flat shading,
    hard edges: room corners, the bundled ``room`` scene): a floor vertex on
    the crease lies *in the wall's plane*; its answer is the limit from the
    floor's side, the quarter space weighted by the floor normal.
``convex edge, welded``
    the top edge of a block: nothing above the edge's tangent plane, so the
    full open hemisphere about the averaged normal.
``thin slab wall``
    a closed slab 10⁻³ thick standing on a floor; floor vertices 10⁻³ from
    either face see the quarter space on their side (the slab's finite
    height and length hide ≲ 2·10⁻³ of the cosine-weighted sky more).
``sheet wall``
    the same wall as a single zero-thickness face: one side sees its front,
    the other its back, which the back-face policy must also count as
    blocking.
``floor under a sheet wall``
    a continuous floor whose vertices lie on the line under that sheet: the
    vertex belongs to both sides, so the natural answer is the average of the
    two quarter spaces (half the open transfer, visible fraction ½).
``coplanar duplicates``
    a floor whose faces are listed twice plus a coplanar, overlapping decal:
    the open hemisphere.
``double-sided sheet``
    a sheet as two coincident faces of opposite winding with their own
    vertices (normals ±y): each side sees its open hemisphere.

The scenes are turned by a generic rotation (so no coordinate is exact in
float32).  Variants: prtbake's bake at its defaults (``default``), with
Embree's robust traversal (``robust``), and — tracing the baker's ray
pattern directly — with no origin offset (``zero ε``) and with the origin
also pulled by ε towards the vertex's own faces (``inward``,
:func:`prtbake.bake.origin_pull`), the fix this study
proposes for split creases.  Measures: the visible
fraction T₀₀ / (ρ y₀₀) against the analytic one, and the transfer error
RMS over vertices of ‖T − T_exact‖ / OPEN_NORM (the unit of the bake's
``tol``).

Writes ``grazing.csv``, ``grazing.png`` and ``grazing.md`` into ``--out``.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from .. import sh
from .kit import bake_ray_pattern, generic_rotation, merge_parts, pyplot, quad_grid, save_figure, weld, write_csv, write_text

NAME = "grazing"
HELP = "grazing geometry: creases, thin walls, coplanar faces, double-sided sheets vs the analytic transfer"

VARIANTS = ("default", "robust", "zero ε", "inward")
#: a vertex is *wrong* when ‖T − T_exact‖ / OPEN_NORM exceeds this: 3× the worst per-vertex
#: Monte-Carlo error measured on the unambiguous cases at the bake's default 256 rays (≈ 0.03)
VERTEX_TOL = 0.1
#: thickness of the slab wall and the floor vertices' distance from it (scene units; the scenes are ~2 across)
THIN = 1e-3
_Y00 = 0.5 / math.sqrt(math.pi)
_HALF_PI = 0.5 * math.pi


def add_arguments(p):
    p.add_argument("--samples", type=int, default=None,
                   help="rays per vertex (default: the bake's default, 256)")
    p.add_argument("--seed", type=int, default=3)


# ----------------------------------------------------------------------------
# exact transfer of half- and quarter-spaces
# ----------------------------------------------------------------------------
def wedge_transfer(normal, n_bands: int, phi0: float, phi1: float, rotation=None, up: str = "y",
                   nodes: int = 48) -> np.ndarray:
    """(c,) (1/π) ∫ max(0, n·ω) y_i(P R ω) dω over the wedge φ ∈ [phi0, phi1] about +Z, turned by R.

    ω = (sin θ cos φ, sin θ sin φ, cos θ) in the case's own frame (θ from +Z,
    the crease line), so φ ∈ [0, π/2] is the quarter space x > 0, y > 0 and
    φ ∈ [0, π] the half space y > 0; the scene is turned into the world by
    ``rotation`` R (default none) and P maps the world to the SH frame.
    Gauss–Legendre in θ ∈ [0, π] and in φ; where n·ω ≥ 0 on the whole wedge
    (every case here) the integrand is a trigonometric polynomial and
    ``nodes`` = 48 is exact to rounding.
    """
    from ..bake import sh_frame_matrix

    n = np.asarray(normal, dtype=np.float64)
    R = np.eye(3) if rotation is None else np.asarray(rotation, dtype=np.float64)
    x, wx = np.polynomial.legendre.leggauss(nodes)
    th = 0.5 * math.pi * (x + 1.0)
    wth = 0.5 * math.pi * wx * np.sin(th)
    ph = phi0 + 0.5 * (phi1 - phi0) * (x + 1.0)
    wph = 0.5 * (phi1 - phi0) * wx
    st = np.sin(th)[:, None]
    d = np.stack(np.broadcast_arrays(st * np.cos(ph)[None], st * np.sin(ph)[None], np.cos(th)[:, None]), axis=-1)
    d = d.reshape(-1, 3)
    w = (wth[:, None] * wph[None, :]).ravel() * np.maximum(d @ n, 0.0) / math.pi
    return w @ sh.eval_sh(d @ (sh_frame_matrix(up) @ R).T, n_bands)


def open_transfer(normal, n_bands: int, rotation=None, up: str = "y") -> np.ndarray:
    """(c,) (1/π) A_l y_l^m(P R n): the open hemisphere (B.37) of normal n turned by R."""
    from ..bake import sh_frame_matrix

    R = np.eye(3) if rotation is None else np.asarray(rotation, dtype=np.float64)
    return sh.rotate_zonal(sh.clamped_cosine_zonal(n_bands) / math.pi, sh_frame_matrix(up) @ R @ np.asarray(normal))


# ----------------------------------------------------------------------------
# the cases: (label, vertices, faces, normals, probe ids, exact (k, c) transfer)
# ----------------------------------------------------------------------------
def _on(v, x=None, y=None, zmax=0.5):
    m = np.abs(v[:, 2]) <= zmax + 1e-12
    if x is not None:
        m &= np.abs(v[:, 0] - x) < 1e-12
    if y is not None:
        m &= np.abs(v[:, 1] - y) < 1e-12
    return m


def _l_crease(cells):
    floor = quad_grid([0, 0, 1], [1, 0, 0], [0, 0, -2], cells, 2 * cells)  # x ∈ [0, 1], normal +y
    wall = quad_grid([0, 0, -1], [0, 1, 0], [0, 0, 2], cells, 2 * cells)  # x = 0, normal +x
    return merge_parts([floor, wall])


def cases(n_bands: int, cells: int = 8, rotation=None):
    """The cases in their own frame (vertices, normals untilted); exact transfers for the scene turned by R."""
    R = rotation
    ey, ex = np.array([0.0, 1.0, 0.0]), np.array([1.0, 0.0, 0.0])
    n45 = np.array([1.0, 1.0, 0.0]) / math.sqrt(2.0)
    out = []

    v, f, n = weld(*_l_crease(cells))
    ids = np.flatnonzero(_on(v, x=0.0, y=0.0))
    out.append(("crease, welded", v, f, n, ids, np.tile(wedge_transfer(n45, n_bands, 0, _HALF_PI, R), (len(ids), 1))))

    v, f, n = _l_crease(cells)
    on = _on(v, x=0.0, y=0.0)
    ids = np.flatnonzero(on & (n[:, 1] > 0.5))
    out.append(("crease, split: floor", v, f, n, ids,
                np.tile(wedge_transfer(ey, n_bands, 0, _HALF_PI, R), (len(ids), 1))))
    ids = np.flatnonzero(on & (n[:, 0] > 0.5))
    out.append(("crease, split: wall", v, f, n, ids,
                np.tile(wedge_transfer(ex, n_bands, 0, _HALF_PI, R), (len(ids), 1))))

    top = quad_grid([-1, 0, -1], [0, 0, 2], [1, 0, 0], 2 * cells, cells)  # y = 0, x ∈ [−1, 0], normal +y
    side = quad_grid([0, -1, -1], [0, 1, 0], [0, 0, 2], cells, 2 * cells)  # x = 0, y ∈ [−1, 0], normal +x
    v, f, n = weld(*merge_parts([top, side]))
    ids = np.flatnonzero(_on(v, x=0.0, y=0.0))
    out.append(("convex edge, welded", v, f, n, ids, np.tile(open_transfer(n45, n_bands, R), (len(ids), 1))))

    # a wall at x = 0 (thickness THIN as a closed slab, or a single face), floors on both sides at distance THIN
    h = THIN / 2
    right = quad_grid([h + THIN, 0, 1], [1, 0, 0], [0, 0, -2], cells, 2 * cells)
    left = quad_grid([-1 - h - THIN, 0, 1], [1, 0, 0], [0, 0, -2], cells, 2 * cells)
    q_right = wedge_transfer(ey, n_bands, 0, _HALF_PI, R)
    q_left = wedge_transfer(ey, n_bands, _HALF_PI, math.pi, R)
    slab = [quad_grid([h, 0, -1], [0, 1, 0], [0, 0, 2], 4, 8),  # +x face
            quad_grid([-h, 0, 1], [0, 1, 0], [0, 0, -2], 4, 8),  # −x face
            quad_grid([-h, 1, -1], [0, 0, 2], [2 * h, 0, 0], 8, 1),  # top, +y
            quad_grid([-h, 0, 1], [2 * h, 0, 0], [0, 1, 0], 1, 4),  # +z end
            quad_grid([h, 0, -1], [-2 * h, 0, 0], [0, 1, 0], 1, 4)]  # −z end
    for label, wall in (("thin slab wall", slab), ("sheet wall", [quad_grid([0, 0, -1], [0, 1, 0], [0, 0, 2], 4, 8)])):
        v, f, n = merge_parts([right, left] + wall)
        r = np.flatnonzero(_on(v, x=h + THIN, y=0.0))
        lft = np.flatnonzero(_on(v, x=-h - THIN, y=0.0))
        out.append((label, v, f, n, np.concatenate([r, lft]),
                    np.concatenate([np.tile(q_right, (len(r), 1)), np.tile(q_left, (len(lft), 1))])))

    floor = quad_grid([-1, 0, 1], [2, 0, 0], [0, 0, -2], 2 * cells, 2 * cells)  # has vertices on x = 0
    v, f, n = merge_parts([floor, quad_grid([0, 0, -1], [0, 1, 0], [0, 0, 2], 4, 8)])
    ids = np.flatnonzero(_on(v, x=0.0, y=0.0) & (n[:, 1] > 0.5))
    out.append(("floor under a sheet wall", v, f, n, ids,
                np.tile(0.5 * open_transfer(ey, n_bands, R), (len(ids), 1))))

    fv, ff, fn = quad_grid([-1, 0, 1], [2, 0, 0], [0, 0, -2], 2 * cells, 2 * cells)
    decal = quad_grid([-0.3, 0, 0.3], [0.6, 0, 0], [0, 0, -0.6], 4, 4)
    v, f, n = merge_parts([(fv, np.concatenate([ff, ff]), fn), decal])
    inner = (np.abs(v[:, 0]) < 0.75) & (np.abs(v[:, 2]) < 0.75)
    ids = np.flatnonzero(inner)
    out.append(("coplanar duplicates", v, f, n, ids, np.tile(open_transfer(ey, n_bands, R), (len(ids), 1))))

    sv, sf, sn = quad_grid([-1, 0.5, 1], [2, 0, 0], [0, 0, -2], 2 * cells, 2 * cells)
    v, f, n = merge_parts([(sv, sf, sn), (sv.copy(), sf[:, ::-1].copy(), -sn)])
    inner = np.flatnonzero((np.abs(v[:, 0]) < 0.75) & (np.abs(v[:, 2]) < 0.75))
    up, down = open_transfer(ey, n_bands, R), open_transfer(-ey, n_bands, R)
    ref = np.where((n[inner, 1] > 0)[:, None], up[None], down[None])
    out.append(("double-sided sheet", v, f, n, inner, ref))
    return out


# ----------------------------------------------------------------------------
# the variants
# ----------------------------------------------------------------------------
def traced_transfer(v, f, n, ids, n_bands, samples, rng, variant: str) -> np.ndarray:
    """(k, c) unit-albedo transfer by the baker's ray pattern, origin offset by the variant's rule.

    ``zero ε``: from the vertex itself; ``inward``: p + ε n + ε · pull with
    pull = :func:`prtbake.bake.origin_pull`; ``scale-aware``: p + ε n (the bake's rule).
    """
    from ..bake import origin_pull, sh_frame_matrix
    from ..mesh import Mesh
    from ..raycast import RayScene

    scene = RayScene(v, f)
    d = bake_ray_pattern(n[ids], samples, rng)
    S = d.shape[1]
    if variant == "zero ε":
        o = v[ids]
    elif variant == "inward":
        every = np.arange(len(v))
        pull = origin_pull(Mesh.from_arrays(v, f, normals=n, albedo=1.0), every, every)
        o = v[ids] + scene.eps * (n[ids] + pull[ids])
    elif variant == "scale-aware":
        o = v[ids] + scene.eps * n[ids]
    else:
        raise ValueError(f"unknown variant {variant!r}")
    occ = scene.occluded(np.repeat(o, S, axis=0), d.reshape(-1, 3)).reshape(len(ids), S)
    Y = sh.eval_sh(d.reshape(-1, 3) @ sh_frame_matrix("y").T, n_bands).reshape(len(ids), S, -1)
    return np.einsum("ks,ksc->kc", (~occ).astype(np.float64), Y) / S


def measure(samples, seed, cells=8):
    from ..bake import DEFAULT_BANDS, OPEN_NORM, bake
    from ..mesh import Mesh

    nb = DEFAULT_BANDS
    rng = np.random.default_rng(seed)
    R = generic_rotation()
    rows = []
    for label, v, f, n, ids, ref in cases(nb, cells, R):
        v, n = v @ R.T, n @ R.T
        vis_ref = ref[:, 0] / _Y00
        for variant in VARIANTS:
            if variant in ("default", "robust"):
                kw = {} if samples is None else {"samples": samples}
                tf = bake(Mesh.from_arrays(v, f, normals=n, albedo=1.0), robust=variant == "robust", **kw)
                T = tf.transfer.astype(np.float64)[ids]
            else:
                T = traced_transfer(v, f, n, ids, nb, samples or 256, rng, variant)
            vis = T[:, 0] / _Y00
            e = np.sqrt(np.sum((T - ref) ** 2, axis=1)) / OPEN_NORM
            rows.append((label, variant, len(ids), float(vis.mean()), float(vis_ref.mean()),
                         float(np.max(np.abs(vis - vis_ref))), float(np.sqrt(np.mean(e**2))), float(e.max()),
                         float(np.mean(e > VERTEX_TOL))))
    return rows


HEADER = ["case", "variant", "vertices", "visible_fraction", "visible_fraction_exact", "max_abs_visible_error",
          "rms_transfer_error", "max_transfer_error", "wrong_vertex_fraction"]


def plot(rows, out: Path):
    plt = pyplot(NAME)
    labels = list(dict.fromkeys(r[0] for r in rows))
    colors = {"default": "tab:green", "robust": "tab:blue", "zero ε": "0.5", "inward": "tab:purple"}
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.6))
    x = np.arange(len(labels))
    wbar = 0.2
    for j, variant in enumerate(VARIANTS):
        sel = {r[0]: r for r in rows if r[1] == variant}
        off = (j - 1.5) * wbar
        axes[0].bar(x + off, [max(sel[lab][7], 1e-4) for lab in labels], wbar, color=colors[variant], label=variant)
        axes[1].bar(x + off, [sel[lab][8] for lab in labels], wbar, color=colors[variant], label=variant)
    axes[0].axhline(VERTEX_TOL, color="k", lw=0.8, ls=":")
    axes[0].set_yscale("log")
    axes[0].set_ylabel("worst vertex: ‖T − T_exact‖ / OPEN_NORM")
    axes[1].set_ylabel(f"fraction of vertices with error > {VERTEX_TOL:g}")
    axes[1].set_ylim(0, 1.05)
    for ax in axes:
        ax.set_xticks(x, labels, rotation=30, ha="right", fontsize=8)
        ax.grid(alpha=0.3, axis="y", which="both")
    axes[0].set_title(f"worst transfer error per case (dotted: {VERTEX_TOL:g}, 3x the Monte-Carlo noise)",
                      fontsize=10)
    axes[1].set_title("vertices the bake gets wrong", fontsize=10)
    handles, names = axes[0].get_legend_handles_labels()
    fig.legend(handles, names, loc="lower center", ncol=len(VARIANTS), fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    save_figure(fig, out / "grazing.png")
    plt.close(fig)


def summarise(rows, quick, seconds, samples):
    lines = ["# Grazing geometry against the exact transfer", "",
             f"{'Quick' if quick else 'Full'} run, {seconds:.0f} s; bake defaults "
             f"({samples or 256} rays per vertex, n_bands 4). Visible fraction = T00 / (ρ y00), mean over the "
             "case's probe vertices; error = ‖T − T_exact‖ / OPEN_NORM per vertex (RMS over the vertices, "
             f"and the fraction of vertices above {VERTEX_TOL:g}). The scenes are turned by a generic rotation.", "",
             "| case | vertices | exact visible | " + " | ".join(f"{v}: visible / RMS error / wrong" for v in VARIANTS)
             + " |", "|---|---|---|" + "---|" * len(VARIANTS)]
    for lab in dict.fromkeys(r[0] for r in rows):
        sel = {r[1]: r for r in rows if r[0] == lab}
        first = sel[VARIANTS[0]]
        lines.append(f"| {lab} | {first[2]} | {first[4]:.3f} | "
                     + " | ".join(f"{sel[v][3]:.3f} / {sel[v][6]:.3f} / {sel[v][8]:.2f}" for v in VARIANTS) + " |")
    lines += ["", "![grazing](grazing.png)"]
    return "\n".join(lines) + "\n"


def run(args) -> int:
    samples = args.samples
    if samples is not None and not 8 <= samples <= 65536:
        raise ValueError(f"--samples must be between 8 and 65536, got {samples}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    pyplot(NAME)
    t0 = time.perf_counter()
    rows = measure(samples, int(args.seed), cells=4 if args.quick else 16)
    write_csv(out / "grazing.csv", HEADER, rows, line_end="\n")
    plot(rows, out)
    text = summarise(rows, args.quick, time.perf_counter() - t0, samples)
    write_text(out / "grazing.md", text)
    print(text)
    print(f"wrote grazing.csv, grazing.png and grazing.md in {out}")
    return 0
