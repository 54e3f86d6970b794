"""What the studies run on: the data folder, bundled scenes, the real mesh and probes.

The real meshes and probes live in ``../shared/data`` beside the repository
(or ``$PRTBAKE_DATA``); every study falls back to bundled or procedural
inputs when that folder is absent, and says which it used.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["REAL_MESH", "SUN_PROBE", "SMOOTH_PROBE", "data_dir", "repo_scenes_dir", "StudyMesh", "scene_mesh",
           "check_scenes", "decimated", "decimate", "real_mesh", "probe_image"]

#: the real mesh of the studies (Stanford bunny, res2: 8171 vertices) and its decimated size
REAL_MESH = "bun_zipper_res2.ply"
#: real probes: a sun-lit outdoor one (EXR: no extra dependency) and a low-frequency one
SUN_PROBE = "KernerEnvLatLong.exr"
SMOOTH_PROBE = "probulator_pisa_256x128.hdr"


def data_dir() -> Path:
    """``$PRTBAKE_DATA`` or ``../shared/data`` beside the repository (may not exist)."""
    env = os.environ.get("PRTBAKE_DATA")
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[3].parent / "shared" / "data"


def repo_scenes_dir() -> Path:
    """The bundled scenes' folder (:func:`prtbake.scenes.scenes_dir`)."""
    from ...scenes import scenes_dir

    return scenes_dir()


# ----------------------------------------------------------------------------
# meshes and probes
# ----------------------------------------------------------------------------
@dataclass
class StudyMesh:
    """A mesh of a study: its name, the loaded :class:`prtbake.mesh.Mesh` and where it came from."""

    name: str
    mesh: object
    source: str
    scene: object = None  # prtbake.scenes.Scene when it came from scenes/

    @property
    def n_vertices(self) -> int:
        return int(self.mesh.n_vertices)

    @property
    def n_faces(self) -> int:
        return int(len(self.mesh.faces))


def scene_mesh(name: str) -> StudyMesh:
    """The mesh of ``scenes/<name>.toml`` (its albedo override applied), as the scene bakes it."""
    from ...mesh import Mesh, load_mesh
    from ...scenes import load_scene

    path = repo_scenes_dir() / f"{name}.toml"
    if not path.is_file():
        raise FileNotFoundError(f"no scene file {path}")
    sc = load_scene(path)
    mesh = load_mesh(sc.mesh, up=sc.up)
    if sc.albedo is not None:
        mesh = Mesh.from_arrays(mesh.vertices, mesh.faces, mesh.normals, np.asarray(sc.albedo), up=sc.up,
                                source=mesh.source)
    return StudyMesh(name, mesh, f"scenes/{name}.toml ({Path(sc.mesh).name})", sc)


def check_scenes(names, flag: str = "--scenes") -> list:
    """The scene names, each checked to have a ``scenes/<name>.toml`` (ValueError naming the flag)."""
    names = list(names)
    if not names:
        raise ValueError(f"{flag} must name at least one scene")
    for n in names:
        if not (repo_scenes_dir() / f"{n}.toml").is_file():
            raise ValueError(f"{flag}: no scene {n!r} in {repo_scenes_dir()}")
    return names


def decimated(sm: StudyMesh, max_vertices: int | None) -> StudyMesh:
    """``sm`` with its mesh decimated to at most ``max_vertices`` (unchanged when None or already small)."""
    if max_vertices is None or sm.n_vertices <= max_vertices:
        return sm
    m = decimate(sm.mesh, max_vertices)
    return StudyMesh(sm.name, m, f"{sm.source}, vertex-clustered to {m.n_vertices} vertices", sm.scene)


def decimate(mesh, max_vertices: int):
    """Vertex-clustering decimation to at most ``max_vertices`` (a grid of cubic cells; cluster means).

    Faces that collapse are dropped, duplicates removed, unused vertices
    dropped; normals are recomputed (area-weighted) by
    :meth:`prtbake.mesh.Mesh.from_arrays`.  Coarse but deterministic: a
    benchmark occluder and receiver of the same shape, not a model for display.
    """
    from ...mesh import Mesh

    v = mesh.vertices
    if mesh.n_vertices <= max_vertices:
        return mesh
    lo = v.min(axis=0)
    h = float(np.ptp(v, axis=0).max()) / max(4.0, 2.0 * max_vertices ** (1 / 2))
    for _ in range(200):
        q = np.floor((v - lo) / h).astype(np.int64)
        _, inv = np.unique(q, axis=0, return_inverse=True)
        inv = inv.ravel()
        if inv.max() + 1 <= max_vertices:
            break
        h *= 1.05
    counts = np.bincount(inv)
    nv = np.zeros((len(counts), 3))
    np.add.at(nv, inv, v)
    nv /= counts[:, None]
    f = inv[mesh.faces]
    ok = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])
    f = f[ok]
    _, first = np.unique(np.sort(f, axis=1), axis=0, return_index=True)
    f = f[np.sort(first)]
    used = np.unique(f)
    remap = np.full(len(nv), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    alb = np.zeros((len(counts), 3))
    np.add.at(alb, inv, mesh.albedo)
    alb /= counts[:, None]
    return Mesh.from_arrays(nv[used], remap[f], albedo=alb[used], up=mesh.up,
                            source=f"{mesh.source} (vertex-clustered to {len(used)} vertices)")


def real_mesh(max_vertices: int, filename: str = REAL_MESH) -> StudyMesh | None:
    """The real mesh of ../shared/data/meshes, decimated to ≤ ``max_vertices``; None when absent."""
    from ...mesh import load_mesh

    path = data_dir() / "meshes" / filename
    if not path.is_file():
        return None
    m = load_mesh(path)
    full = m.n_vertices
    m = decimate(m, max_vertices)
    label = Path(filename).stem.replace("bun_zipper_res2", "bunny")
    return StudyMesh(label, m, f"shared/data/meshes/{filename} ({full} → {m.n_vertices} vertices)")


def probe_image(kind: str, height: int = 128):
    """(image (H, W, 3) float32 in the SH frame, label) for ``kind`` in {"sun", "smooth"}.

    "sun": :data:`SUN_PROBE` (a real outdoor probe with the sun) when
    ../shared/data is present, else the procedural sun-and-sky probe.
    "smooth": :data:`SMOOTH_PROBE` (real, low dynamic range) when present
    and readable (.hdr needs the ``hdr`` extra), else the procedural sky
    without its sun.
    """
    from ...lighting import load_probe, procedural_sky

    name = {"sun": SUN_PROBE, "smooth": SMOOTH_PROBE}[kind]
    path = data_dir() / "probes" / name
    if path.is_file():
        try:
            return np.asarray(load_probe(path), dtype=np.float32), f"shared/data/probes/{name}"
        except (ImportError, OSError, ValueError):
            pass
    if kind == "sun":
        return procedural_sky(height, 2 * height), "procedural sun-and-sky (prtbake.lighting.procedural_sky)"
    return (procedural_sky(height, 2 * height, sun_rgb=(0.0, 0.0, 0.0)),
            "procedural sky without sun (prtbake.lighting.procedural_sky, sun_rgb = 0)")
