"""Which probe pixel faces which world direction, for each layout and ``--up``.

Draws ``probe-mapping.png`` (the picture in ``docs/probes.md``): for the
lat-long and the angular-map layouts and for ``--up y`` / ``--up z``, every
pixel is coloured by the world axis nearest to the direction it looks along
(+X red, −X cyan, +Y green, −Y magenta, +Z blue, −Z yellow), and the six world axes ±X, ±Y, ±Z are marked where
:func:`prtbake.lighting.probe_directions` puts them — the figure is drawn
from the code, not by hand.  ``probe-mapping.csv`` lists, per layout / up /
axis, the pixel nearest that axis and the angle between them;
``probe-mapping.md`` is the same as a table.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from .. import lighting
from ..validate import check_flag
from . import kit

NAME = "mapping"
HELP = "picture of the probe pixel -> world direction mapping (docs/probe-mapping.png)"

_AXES = {"+X": (1, 0, 0), "-X": (-1, 0, 0), "+Y": (0, 1, 0), "-Y": (0, -1, 0), "+Z": (0, 0, 1), "-Z": (0, 0, -1)}
_COLOURS = {"+X": (1, 0, 0), "-X": (0, 1, 1), "+Y": (0, 0.8, 0), "-Y": (1, 0, 1), "+Z": (0, 0.3, 1), "-Z": (1, 0.9, 0)}


def add_arguments(p):
    p.add_argument("--height", type=int, default=128, help="lat-long height in pixels (default 128)")


def landmarks(layout: str, up: str, H: int, W: int):
    """Rows (layout, up, axis, row, col, angle_deg): the pixel looking closest to each world axis."""
    dirs, w = lighting.probe_directions(H, W, layout, up, frame="world")
    valid = w > 0
    rows = []
    for name, a in _AXES.items():
        cos = np.where(valid, dirs @ np.asarray(a, float), -2.0)
        r, c = np.unravel_index(np.argmax(cos), cos.shape)
        rows.append((layout, up, name, int(r), int(c), float(np.degrees(np.arccos(min(1.0, cos[r, c]))))))
    return rows


def _panel(ax, layout, up, H, W, marks):
    import matplotlib.patheffects as pe

    dirs, w = lighting.probe_directions(H, W, layout, up, frame="world")
    axes = np.array(list(_AXES.values()), float)
    colours = np.array([_COLOURS[k] for k in _AXES]) * 0.55 + 0.45  # pastel
    img = np.where((w > 0)[..., None], colours[np.argmax(dirs @ axes.T, axis=-1)], 1.0)
    ax.imshow(img, interpolation="nearest", extent=(0, W, H, 0))
    outline = [pe.withStroke(linewidth=3, foreground="white")]
    for _, _, name, r, c, _ in marks:
        if layout == "angular" and name == ("+Z" if up == "y" else "+X"):
            # the backward axis is the whole rim: say so instead of marking one pixel
            ax.text(W * 0.99, H * 0.01, f"rim = {name}\n(backward)", ha="right", va="top", fontsize=9,
                    path_effects=outline)
            continue
        spots = [(r, c)]
        if layout == "latlong" and r in (0, H - 1):
            spots = [(r, W // 2)]  # a pole: the whole top / bottom row
            name = f"{name} (whole {'top' if r == 0 else 'bottom'} row)"
        elif layout == "latlong" and c == 0:
            spots = [(r, 0), (r, W - 1)]  # the seam: both edges
        for rr, cc in spots:
            ax.plot(cc + 0.5, rr + 0.5, "o", ms=5, color="black", mec="white")
            va, dy = ("top", H * 0.04) if rr == 0 else ("bottom", -H * 0.035)
            ax.text(cc + 0.5, rr + 0.5 + dy, name, ha="center", va=va, fontsize=10, weight="bold",
                    path_effects=outline)
    if layout == "latlong":
        ax.axhline(H / 2, color="white", lw=0.8, ls="--")
        ax.set_xticks([0, W / 4, W / 2, 3 * W / 4, W], ["0", "π/2", "π", "3π/2", "2π"])
        ax.set_yticks([0, H / 2, H], ["0", "π/2", "π"])
        ax.set_xlabel("φ (grows to the right) →")
        ax.set_ylabel("θ from the up axis")
        ax.annotate("", xy=(W * 0.97, H * 0.68), xytext=(W * 0.72, H * 0.68),
                    arrowprops=dict(arrowstyle="->", lw=1.5))
        ax.text(W * 0.845, H * 0.66, "φ", ha="center", va="bottom", fontsize=10, path_effects=outline)
        up_axis = "+Y" if up == "y" else "+Z"
        ax.set_title(f"lat-long, --up {up}: top row = {up_axis}_world (seen from outside)", fontsize=9)
    else:
        t = np.linspace(0, 2 * np.pi, 200)
        ax.plot(W / 2 + W / 4 * np.cos(t), H / 2 + H / 4 * np.sin(t), color="white", lw=0.8, ls="--")
        ax.text(W * 0.5, H * 0.76, "90° from forward", ha="center", va="top", fontsize=8, path_effects=outline)
        ax.set_xticks([0, W / 2, W], ["u=−1", "0", "1"])
        ax.set_yticks([0, H / 2, H], ["v=1", "0", "−1"])
        fwd = "−Z" if up == "y" else "−X"
        ax.set_title(f"angular, --up {up}: centre = {fwd}_world (seen from outside)", fontsize=9)


def draw(path: Path, H: int):
    plt = kit.pyplot(NAME)
    from PIL import Image

    all_rows = []
    fig, axes = plt.subplots(2, 2, figsize=(11, 6.4), gridspec_kw={"width_ratios": [2, 1.15]})
    for i, up in enumerate(lighting.UP_AXES):
        for j, (layout, h, w) in enumerate((("latlong", H, 2 * H), ("angular", H, H))):
            marks = landmarks(layout, up, h, w)
            all_rows += marks
            _panel(axes[i, j], layout, up, h, w, marks)
    fig.suptitle("prtbake probe mapping: each pixel coloured by the nearest world axis "
                 "(+X red, -X cyan, +Y green, -Y magenta, +Z blue, -Z yellow)\n"
                 "SH frame, either --up: top = +z_sh, lat-long left edge = +x_sh, first quarter = +y_sh, "
                 "centre = -x_sh;  --up y: (x, y, z)_sh = (Z, X, Y)_world", fontsize=10)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, dpi=80, format="png")
    plt.close(fig)
    buf.seek(0)
    with Image.open(buf) as im:  # flat colours: a 64-colour palette loses nothing visible
        im.convert("RGB").quantize(colors=64).save(path, optimize=True)
    return all_rows


def run(args) -> int:
    H = 48 if args.quick else args.height
    check_flag(H, "--height", 8)
    kit.pyplot(NAME)  # fail before the work when matplotlib is missing
    out = kit.out_dir(args)
    from ..io import atomic_output

    png = out / "probe-mapping.png"
    with atomic_output(png) as tmp:
        rows = draw(tmp, H)
    kit.write_csv(out / "probe-mapping.csv", ["layout", "up", "world_axis", "row", "col", "angle_deg"], rows,
                  digits=None)
    lines = ["# Probe pixel → world direction", "",
             f"Lat-long {2 * H}×{H}, angular {H}×{H}. Pixel nearest each world axis "
             "(row 0 = top, column 0 = left) and its angle from the axis.", "",
             "| layout | up | axis | row | col | angle (°) |", "|---|---|---|---|---|---|"]
    lines += [f"| {a} | {u} | {n} | {r} | {c} | {d:.2f} |" for a, u, n, r, c, d in rows]
    kit.write_text(out / "probe-mapping.md", "\n".join(lines) + "\n")
    print(f"wrote {png} and probe-mapping.csv/.md in {out}")
    return 0
