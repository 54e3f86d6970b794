"""Procedural meshes and light probes for the bundled scenes (deterministic).

Everything in ``scenes/`` that is not a TOML file is made here, so nothing
is downloaded and the folder stays small; ``python -m prtbake.procedural``
(or ``prtbake regress --regenerate``) writes it all again.

Meshes (world frame, +Y up, the glTF convention; lengths in scene units):

* :func:`sphere_on_plane` — a unit icosphere resting on a square floor grid;
  the contact shadow is the classic PRT picture.
* :func:`rock` — an icosphere displaced by seeded ridged noise: deep, narrow
  crevices that see little of the sky (strong self-shadowing).
* :func:`box_room` — a room with no ceiling and no front wall, red and green
  side walls, and a block inside: the interreflection scene.
* :func:`knot` — a (2, 3) torus-knot tube that shadows itself where it
  passes over itself.

Probes (lat-long, 2:1, in the SH frame): :func:`sky_probe` and
:func:`studio_probe` are the procedural images of :mod:`prtbake.lighting`
(``procedural_sky``, ``procedural_studio``), written as half-float EXR.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from .io import atomic_output

__all__ = [
    "icosphere",
    "sphere_on_plane",
    "rock",
    "box_room",
    "knot",
    "sky_probe",
    "studio_probe",
    "MESHES",
    "PROBES",
    "write_mesh_ply",
    "write_assets",
    "main",
]


# ----------------------------------------------------------------------------
# mesh helpers
# ----------------------------------------------------------------------------
def _grid(nu: int, nv: int):
    """Vertices (as (u, v) in [0,1]²) and CCW faces of an nu × nv cell grid."""
    u, v = np.meshgrid(np.linspace(0, 1, nu + 1), np.linspace(0, 1, nv + 1), indexing="xy")
    uv = np.stack([u.ravel(), v.ravel()], axis=1)
    i = np.arange(nv)[:, None] * (nu + 1) + np.arange(nu)[None, :]
    i = i.ravel()
    a, b, c, d = i, i + 1, i + nu + 2, i + nu + 1
    faces = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return uv, faces.astype(np.int64)


def _quad(origin, eu, ev, n: int):
    """A planar grid patch origin + u·eu + v·ev, faces wound so the normal is eu × ev."""
    uv, faces = _grid(n, n)
    o, eu, ev = (np.asarray(x, dtype=np.float64) for x in (origin, eu, ev))
    verts = o + uv[:, :1] * eu + uv[:, 1:] * ev
    normal = np.cross(eu, ev)
    normal = np.tile(normal / np.linalg.norm(normal), (len(verts), 1))
    return verts, faces, normal


def _merge(parts):
    """Concatenate (vertices, faces, normals, colours) parts into one mesh."""
    vs, fs, ns, cs, off = [], [], [], [], 0
    for v, f, n, c in parts:
        vs.append(v)
        fs.append(f + off)
        ns.append(n)
        cs.append(np.tile(np.asarray(c, dtype=np.float64), (len(v), 1)))
        off += len(v)
    return np.concatenate(vs), np.concatenate(fs), np.concatenate(ns), np.concatenate(cs)


def icosphere(subdivisions: int):
    """(vertices (v, 3) float64 on the unit sphere, faces (f, 3) int64) of trimesh's icosphere, projected exactly onto the sphere."""
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=1.0)
    v = np.asarray(m.vertices, dtype=np.float64)
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    return v, np.asarray(m.faces, dtype=np.int64)


def _vertex_normals(vertices, faces):
    """Area-weighted vertex normals (unit)."""
    tri = vertices[faces]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n = np.zeros_like(vertices)
    for k in range(3):
        np.add.at(n, faces[:, k], fn)
    return n / np.linalg.norm(n, axis=1, keepdims=True)


# ----------------------------------------------------------------------------
# meshes: each returns dict(vertices (V,3) f64, faces (F,3) i64, normals (V,3) f64 unit,
# albedo (V,3) f64 linear)
# ----------------------------------------------------------------------------
def sphere_on_plane(subdivisions: int = 3, floor_cells: int = 40, floor_size: float = 6.0) -> dict:
    """Unit sphere centred at (0, 1, 0) resting on the square floor y = 0.

    Parameters
    ----------
    subdivisions : int
        Icosphere subdivisions (3 → 642 sphere vertices).
    floor_cells : int
        Floor grid cells per side ((cells+1)² vertices).
    floor_size : float
        Floor side length, centred on the origin.

    Returns
    -------
    dict with ``vertices`` (v, 3) float, ``faces`` (f, 3) int, ``normals``
    (v, 3) float (exact: radial on the sphere, +Y on the floor) and
    ``albedo`` (v, 3) float linear (0.8 grey everywhere).

    >>> m = sphere_on_plane(1, 4)
    >>> m["vertices"].shape, m["faces"].shape
    ((67, 3), (112, 3))
    """
    sv, sf = icosphere(subdivisions)
    s = floor_size
    fv, ff, fnrm = _quad([-s / 2, 0.0, s / 2], [s, 0, 0], [0, 0, -s], floor_cells)
    v, f, n, c = _merge([(sv + [0.0, 1.0, 0.0], sf, sv.copy(), (0.8, 0.8, 0.8)),
                         (fv, ff, fnrm, (0.8, 0.8, 0.8))])
    return {"vertices": v, "faces": f, "normals": n, "albedo": c}


def _ridged_noise(p, rng, octaves: int = 4, waves: int = 12):
    """Sum of octaves of 1 − |Σ sin(f d·p + φ)| / waves (ridged noise), deterministic in ``rng``."""
    out = np.zeros(len(p))
    amp, freq = 1.0, 2.0
    for _ in range(octaves):
        d = rng.normal(size=(waves, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        ph = rng.uniform(0, 2 * np.pi, size=waves)
        s = np.sin(freq * (p @ d.T) + ph).sum(axis=1) / np.sqrt(waves)
        out += amp * (1.0 - np.abs(s))
        amp *= 0.5
        freq *= 2.1
    return out


def rock(subdivisions: int = 4, seed: int = 7, depth: float = 0.45) -> dict:
    """An icosphere displaced along its normals by ridged noise: deep crevices.

    The radius is 1 + depth · (n − mean n)/max|n − mean n| for the ridged noise n
    (:func:`_ridged_noise` with ``numpy.random.default_rng(seed)``); ridged
    noise has sharp valleys, so the crevices are narrow and see little sky.
    Normals are recomputed from the displaced faces (area-weighted).  Albedo
    0.6 grey.

    >>> m = rock(2, seed=1)
    >>> m["vertices"].shape
    (162, 3)
    """
    v, f = icosphere(subdivisions)
    rng = np.random.default_rng(seed)
    n = _ridged_noise(v, rng)
    n = n - n.mean()
    r = 1.0 + depth * n / np.abs(n).max()
    verts = v * r[:, None]
    verts[:, 1] -= verts[:, 1].min()  # rest on y = 0
    return {"vertices": verts, "faces": f, "normals": _vertex_normals(verts, f),
            "albedo": np.full_like(verts, 0.6)}


def box_room(cells: int = 16, size: float = 2.0) -> dict:
    """A room open at the top (+Y) and the front (+Z), with a block inside.

    Floor y = 0, side walls x = ±size/2, back wall z = −size/2, all facing
    inwards; the left wall (−X) is red, the right (+X) green, the rest a
    light grey, and an inner block (size/3 wide, 0.5 size tall) stands on
    the floor.  Linear albedos: red (0.63, 0.065, 0.05), green
    (0.14, 0.45, 0.091), grey (0.73, 0.73, 0.73), close to the classic
    Cornell-box reflectances.

    >>> m = box_room(4)
    >>> m["vertices"].shape[0]
    145
    """
    h = size / 2
    grey, red, green = (0.73, 0.73, 0.73), (0.63, 0.065, 0.05), (0.14, 0.45, 0.091)
    parts = [
        (*_quad([-h, 0, h], [size, 0, 0], [0, 0, -size], cells), grey),  # floor, +Y
        (*_quad([-h, 0, -h], [size, 0, 0], [0, size, 0], cells), grey),  # back, +Z
        (*_quad([-h, 0, h], [0, 0, -size], [0, size, 0], cells), red),  # left, +X
        (*_quad([h, 0, -h], [0, 0, size], [0, size, 0], cells), green),  # right, −X
    ]
    b, bh, nb = size / 6, size / 2, max(2, cells // 4)
    cx, cz = 0.15 * size, -0.1 * size
    lo = np.array([cx - b, 0.0, cz - b])
    parts += [
        (*_quad(lo + [0, bh, 2 * b], [2 * b, 0, 0], [0, 0, -2 * b], nb), grey),  # top
        (*_quad(lo + [0, 0, 2 * b], [2 * b, 0, 0], [0, bh, 0], nb), grey),  # front
        (*_quad(lo + [2 * b, 0, 0], [-2 * b, 0, 0], [0, bh, 0], nb), grey),  # back
        (*_quad(lo, [0, 0, 2 * b], [0, bh, 0], nb), grey),  # −X side
        (*_quad(lo + [2 * b, 0, 2 * b], [0, 0, -2 * b], [0, bh, 0], nb), grey),  # +X side
    ]
    v, f, n, c = _merge(parts)
    return {"vertices": v, "faces": f, "normals": n, "albedo": c}


def knot(p: int = 2, q: int = 3, segments: int = 240, sides: int = 16, tube: float = 0.22) -> dict:
    """A (p, q) torus-knot tube, centred near the origin, about 2.6 units across.

    The centre line is ((2 + cos qt) cos pt, sin qt, (2 + cos qt) sin pt) / 1.5
    (Y is the torus axis, so the knot lies flat), swept with a tube of radius
    ``tube`` along a parallel-transported frame (no twist).  Albedo
    (0.75, 0.6, 0.3) (a brass-like colour, so the transfer is per channel).

    >>> m = knot(segments=20, sides=6)
    >>> m["vertices"].shape, m["faces"].shape
    ((120, 3), (240, 3))
    """
    t = 2 * np.pi * np.arange(segments) / segments

    def centre(t):
        r = 2 + np.cos(q * t)
        return np.stack([r * np.cos(p * t), np.sin(q * t), r * np.sin(p * t)], axis=1) / 1.5

    c = centre(t)
    tang = centre(t + 1e-4) - centre(t - 1e-4)
    tang /= np.linalg.norm(tang, axis=1, keepdims=True)
    # parallel transport of a normal around the loop, then spread the closing twist evenly
    nrm = np.zeros_like(c)
    ref = np.cross(tang[0], [0.0, 1.0, 0.0])
    nrm[0] = ref / np.linalg.norm(ref)
    for k in range(1, segments):
        x = nrm[k - 1] - tang[k] * (nrm[k - 1] @ tang[k])
        nrm[k] = x / np.linalg.norm(x)
    x = nrm[-1] - tang[0] * (nrm[-1] @ tang[0])
    x /= np.linalg.norm(x)
    twist = np.arctan2(np.cross(x, nrm[0]) @ tang[0], x @ nrm[0])
    binrm = np.cross(tang, nrm)
    a = twist * np.arange(segments) / segments
    nrm, binrm = (np.cos(a)[:, None] * nrm + np.sin(a)[:, None] * binrm,
                  -np.sin(a)[:, None] * nrm + np.cos(a)[:, None] * binrm)
    s = 2 * np.pi * np.arange(sides) / sides
    ring = np.cos(s)[None, :, None] * nrm[:, None, :] + np.sin(s)[None, :, None] * binrm[:, None, :]
    verts = (c[:, None, :] + tube * ring).reshape(-1, 3)
    normals = ring.reshape(-1, 3)
    i = np.arange(segments)[:, None]
    j = np.arange(sides)[None, :]
    a0 = (i * sides + j).ravel()
    a1 = (i * sides + (j + 1) % sides).ravel()
    b0 = (((i + 1) % segments) * sides + j).ravel()
    b1 = (((i + 1) % segments) * sides + (j + 1) % sides).ravel()
    faces = np.concatenate([np.stack([a0, b0, b1], 1), np.stack([a0, b1, a1], 1)]).astype(np.int64)
    # wind outward: the face normal must agree with the ring normal
    tri = verts[faces]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    if np.sum(fn * normals[faces[:, 0]]) < 0:
        faces = faces[:, ::-1].copy()
    return {"vertices": verts, "faces": faces, "normals": normals,
            "albedo": np.tile([0.75, 0.6, 0.3], (len(verts), 1))}


#: name → (function, keyword arguments) of the bundled meshes.
MESHES = {
    "sphere_on_plane": (sphere_on_plane, {}),
    "rock": (rock, {}),
    "box_room": (box_room, {}),
    "knot": (knot, {}),
}


# ----------------------------------------------------------------------------
# probes: the procedural images of prtbake.lighting (the same models as its analytic lights)
# ----------------------------------------------------------------------------
def sky_probe(height: int = 128) -> np.ndarray:
    """(height, 2·height, 3) float32: :func:`prtbake.lighting.procedural_sky` with its defaults.

    The analytic light ``sun-sky`` (:func:`prtbake.lighting.sun_and_sky`) is the
    same model in closed form.
    """
    from .lighting import procedural_sky

    return procedural_sky(int(height), 2 * int(height))


def studio_probe(height: int = 128) -> np.ndarray:
    """(height, 2·height, 3) float32: :func:`prtbake.lighting.procedural_studio` with its defaults.

    The analytic light ``studio`` (:func:`prtbake.lighting.studio_light`) is the
    same model in closed form.
    """
    from .lighting import procedural_studio

    return procedural_studio(int(height), 2 * int(height))


#: name → function(height) of the bundled probes.
PROBES = {"sky": sky_probe, "studio": studio_probe}


# ----------------------------------------------------------------------------
# writing the assets
# ----------------------------------------------------------------------------
def write_mesh_ply(path, mesh: dict) -> Path:
    """Write a mesh dict as binary PLY with normals and 8-bit sRGB-encoded vertex colours.

    Vertex colours in PLY are display-encoded by custom; the albedo is written
    sRGB-encoded (rounded to 8 bits), so a loader that decodes sRGB recovers it
    to within 8-bit quantisation.  Scene files that need exact albedo state it.
    """
    import trimesh

    from .image import srgb_encode

    col = np.round(srgb_encode(mesh["albedo"]) * 255).astype(np.uint8)
    col = np.concatenate([col, np.full((len(col), 1), 255, np.uint8)], axis=1)
    m = trimesh.Trimesh(vertices=mesh["vertices"], faces=mesh["faces"], vertex_normals=mesh["normals"],
                        vertex_colors=col, process=False)
    data = m.export(file_type="ply", vertex_normal=True)
    path = Path(path)
    with atomic_output(path) as tmp:
        Path(tmp).write_bytes(data)
    return path


def write_assets(folder, *, quiet: bool = False) -> list[Path]:
    """Write every bundled mesh (``meshes/NAME.ply``) and probe (``probes/NAME.exr``) under ``folder``."""
    from .lighting import write_probe

    folder = Path(folder)
    (folder / "meshes").mkdir(parents=True, exist_ok=True)
    (folder / "probes").mkdir(parents=True, exist_ok=True)
    written = []
    for name, (fn, kw) in MESHES.items():
        written.append(write_mesh_ply(folder / "meshes" / f"{name}.ply", fn(**kw)))
    for name, fn in PROBES.items():
        path = folder / "probes" / f"{name}.exr"
        write_probe(path, fn(), dtype="half")
        written.append(path)
    if not quiet:
        for p in written:
            print(p)
    return written


def main(argv=None) -> int:
    """``python -m prtbake.procedural [FOLDER]``: regenerate the scene assets (default: a checkout's ``scenes/``)."""
    from .bundled import checkout_folder
    from .errors import PrtbakeError

    ap = argparse.ArgumentParser(prog="python -m prtbake.procedural", description=main.__doc__)
    ap.add_argument("folder", nargs="?", default=None)
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)
    try:
        folder = args.folder or checkout_folder("scenes", "python -m prtbake.procedural", "a FOLDER")
    except PrtbakeError as exc:
        ap.error(str(exc))
    write_assets(folder, quiet=args.quiet)
    return 0


if __name__ == "__main__":
    sys.exit(main())
