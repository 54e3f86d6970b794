"""Scene files (TOML): a mesh, its bake settings, a probe, rotations and a camera.

A scene file declares only what differs from :data:`DEFAULTS`; the smallest
scene is one line, ``mesh = "meshes/rock.ply"``.  Paths are relative to the
scene file.  The schema (every key, its default and its meaning) is
documented in ``docs/relighting.md``; an unknown key or a value of the wrong
type is an error naming the file and the key.

Example (``scenes/sphere.toml``)::

    description = "A sphere resting on a floor under a sun-and-sky probe"
    mesh = "meshes/sphere_on_plane.ply"
    rotations = [[0, 0, 0], [120, 0, 0]]

    [bake]
    bands = 6

    [probe]
    file = "probes/sky.exr"

The probe is exactly one of ``file`` (an EXR/HDR light probe),
``procedural`` (a probe of :mod:`prtbake.procedural`, made in memory) or
``analytic`` (an analytic light of :mod:`prtbake.lighting`, SH coefficients
only; the ground-truth renderer cannot use it).  A ``file`` is read in the
convention its header declares, else ``openexr`` (2:1) or ``angular``
(square); ``convention = "pbrt-v2"`` (or any of
:data:`prtbake.lighting.CONVENTIONS`) says otherwise.
"""

from __future__ import annotations

import copy
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import PrtbakeError
# The light-spec resolver lives in prtbake.lighting and the camera default in
# prtbake.render; both are re-exported here, where callers have found them.
from .lighting.resolve import ANALYTIC_LIGHTS, Lighting, analytic_light, parse_light_spec, resolve_probe
from .render import default_camera_direction

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

__all__ = ["DEFAULTS", "Scene", "load_scene", "list_scenes", "scenes_dir", "default_camera_direction",
           "ANALYTIC_LIGHTS", "Lighting", "parse_light_spec", "analytic_light", "resolve_probe", "probe_spec",
           "load_lighting", "scene_camera", "bake_scene"]

#: Every key a scene file may set, with its default.  ``None`` means "not set":
#: for ``albedo`` the mesh file's albedo is kept; for ``bake.sampler`` and
#: ``bake.bounces`` the baker's own defaults apply; for ``camera.eye`` and
#: ``camera.target`` the camera frames the mesh (:func:`prtbake.render.frame_mesh`).
DEFAULTS = {
    "description": "",
    "mesh": None,  # required
    "up": "y",
    "albedo": None,
    "bake": {"mode": "shadowed", "bands": 4, "samples": 256, "sampler": None, "bounces": None, "seed": 0,
             "roughness": None, "metallic": None, "albedo": "vertex"},
    "probe": {"file": None, "procedural": None, "analytic": None, "flip": False, "window": "none",
              "height": 128, "convention": None},
    "rotations": [[0.0, 0.0, 0.0]],
    "camera": {"eye": None, "target": None, "direction": None, "fov": 40.0, "size": [160, 120],
               "exposure": 0.0, "tonemap": "aces"},
    "regress": {"rel_rmse": 0.01, "pixel_tol": 0.05, "max_bad_fraction": 0.002, "gt_rel_rmse": None,
                "gt_samples": 256},
}

_MODES = ("unshadowed", "shadowed", "interreflected", "glossy")


@dataclass
class Scene:
    """A parsed scene file; every field holds a value (defaults filled in).

    Attributes mirror :data:`DEFAULTS`; ``path`` is the scene file, ``name``
    its stem, ``mesh`` and ``probe["file"]`` are absolute paths, and
    ``rotations`` is a list of (yaw, pitch, roll) in degrees.
    """

    path: Path
    name: str
    description: str
    mesh: Path
    up: str
    albedo: list | None
    bake: dict
    probe: dict
    rotations: list
    camera: dict
    regress: dict
    raw: dict = field(default_factory=dict)

    def view_names(self) -> list[str]:
        """One name per rotation, e.g. ``"yaw120"`` or ``"yaw30-pitch10"`` (``"rot0"`` for none)."""
        names = []
        for r in self.rotations:
            parts = [f"{k}{_fmt(v)}" for k, v in zip(("yaw", "pitch", "roll"), r) if v != 0]
            names.append("-".join(parts) if parts else "rot0")
        return names


def _fmt(v: float) -> str:
    return str(int(v)) if float(v).is_integer() else f"{v:g}".replace(".", "p")


def _err(path, key, msg):
    return PrtbakeError(f"scene {path}: {key}: {msg}")


def _number(path, key, v, *, integer=False, lo=None):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or (integer and not isinstance(v, int)):
        raise _err(path, key, f"must be {'an integer' if integer else 'a number'}, got {v!r}")
    if not math.isfinite(v):
        raise _err(path, key, f"must be finite, got {v!r}")
    if lo is not None and v < lo:
        raise _err(path, key, f"must be >= {lo}, got {v!r}")
    return v


def _vector(path, key, v, n=3, *, integer=False, lo=None):
    if not isinstance(v, list) or len(v) != n:
        raise _err(path, key, f"must be a list of {n} numbers, got {v!r}")
    return [_number(path, key, x, integer=integer, lo=lo) for x in v]


def _choice(path, key, v, choices):
    if v not in choices:
        raise _err(path, key, f"must be one of {', '.join(map(repr, choices))}, got {v!r}")
    return v


def _string(path, key, v):
    if not isinstance(v, str) or not v:
        raise _err(path, key, f"must be a non-empty string, got {v!r}")
    return v


def _merge(path, defaults: dict, given: dict, prefix=""):
    out = copy.deepcopy(defaults)
    for k, v in given.items():
        key = f"{prefix}{k}"
        if k not in defaults:
            raise _err(path, key, f"unknown key (known: {', '.join(sorted(defaults))})")
        if isinstance(defaults[k], dict):
            if not isinstance(v, dict):
                raise _err(path, key, f"must be a table [{key}], got {v!r}")
            out[k] = _merge(path, defaults[k], v, prefix=f"{key}.")
        else:
            out[k] = v
    return out


def load_scene(path) -> Scene:
    """Parse and validate a scene TOML file; fill every default in.

    Raises
    ------
    FileNotFoundError
        The scene, its mesh or its probe file does not exist.
    PrtbakeError
        Invalid TOML, an unknown key, or a value of the wrong type or range
        (the message names the file and the key).
    """
    path = Path(path).resolve()
    if not path.is_file():
        raise FileNotFoundError(f"no such scene file: {path}")
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise PrtbakeError(f"scene {path}: invalid TOML: {exc}") from None
    d = _merge(path, DEFAULTS, raw)
    base = path.parent

    desc = d["description"]
    if not isinstance(desc, str):
        raise _err(path, "description", f"must be a string, got {desc!r}")
    if d["mesh"] is None:
        raise _err(path, "mesh", "is required (a mesh file, relative to the scene file)")
    mesh = (base / _string(path, "mesh", d["mesh"])).resolve()
    if not mesh.is_file():
        raise FileNotFoundError(f"scene {path}: mesh file not found: {mesh}")
    up = _choice(path, "up", d["up"], ("y", "z"))
    albedo = d["albedo"]
    if albedo is not None:
        albedo = _vector(path, "albedo", albedo, lo=0)
        if max(albedo) > 1:
            raise _err(path, "albedo", f"must be in [0, 1] (linear reflectance), got {albedo}")

    b = d["bake"]
    _choice(path, "bake.mode", b["mode"], _MODES)
    _number(path, "bake.bands", b["bands"], integer=True, lo=1)
    _number(path, "bake.samples", b["samples"], integer=True, lo=1)
    _number(path, "bake.seed", b["seed"], integer=True, lo=0)
    _choice(path, "bake.albedo", b["albedo"], ("vertex", "texture"))
    if b["albedo"] == "texture" and d["albedo"] is not None:
        raise _err(path, "bake.albedo", "'texture' takes the albedo from the mesh's texture: drop the scene's albedo")
    if b["sampler"] is not None:
        _string(path, "bake.sampler", b["sampler"])
    if b["bounces"] is not None:
        _number(path, "bake.bounces", b["bounces"], integer=True, lo=0)
        if b["mode"] != "interreflected" and b["bounces"]:
            raise _err(path, "bake.bounces", f"needs mode = 'interreflected' (mode is {b['mode']!r})")
    for key in ("roughness", "metallic"):  # the glossy material (prtbake.glossy.Material checks the ranges)
        if b[key] is not None:
            if b["mode"] != "glossy":
                raise _err(path, f"bake.{key}", f"needs mode = 'glossy' (mode is {b['mode']!r})")
            _number(path, f"bake.{key}", b[key], lo=0)
    if b["mode"] == "glossy":
        if b["roughness"] is None:
            raise _err(path, "bake.roughness", "is required with mode = 'glossy'")
        from .glossy import Material

        try:
            Material(b["roughness"], 0.0 if b["metallic"] is None else b["metallic"])
        except ValueError as exc:
            raise _err(path, "bake", str(exc)) from None

    p = d["probe"]
    given = [k for k in ("file", "procedural", "analytic") if p[k] is not None]
    if len(given) != 1:
        raise _err(path, "probe", "set exactly one of probe.file, probe.procedural, probe.analytic"
                   + (f" (got {', '.join(given)})" if given else ""))
    if p["file"] is not None:
        p["file"] = (base / _string(path, "probe.file", p["file"])).resolve()
        if not p["file"].is_file():
            raise FileNotFoundError(f"scene {path}: probe file not found: {p['file']}")
    if p["procedural"] is not None:
        from .procedural import PROBES

        _choice(path, "probe.procedural", p["procedural"], tuple(PROBES))
    if p["analytic"] is not None:
        _string(path, "probe.analytic", p["analytic"])
    if not isinstance(p["flip"], bool):
        raise _err(path, "probe.flip", f"must be true or false, got {p['flip']!r}")
    if p["convention"] is not None:
        from .lighting import CONVENTIONS

        _choice(path, "probe.convention", p["convention"], CONVENTIONS)
        if p["file"] is None:
            raise _err(path, "probe.convention", "applies to probe.file only")
    _string(path, "probe.window", p["window"])
    _number(path, "probe.height", p["height"], integer=True, lo=2)

    rots = d["rotations"]
    if not isinstance(rots, list) or not rots:
        raise _err(path, "rotations", f"must be a non-empty list of [yaw, pitch, roll] in degrees, got {rots!r}")
    rots = [[float(x) for x in _vector(path, f"rotations[{i}]", r)] for i, r in enumerate(rots)]

    c = d["camera"]
    for k in ("eye", "target", "direction"):
        if c[k] is not None:
            c[k] = [float(x) for x in _vector(path, f"camera.{k}", c[k])]
    _number(path, "camera.fov", c["fov"], lo=1e-3)
    if not c["fov"] < 179:
        raise _err(path, "camera.fov", f"must be < 179 degrees, got {c['fov']}")
    c["size"] = _vector(path, "camera.size", c["size"], n=2, integer=True, lo=1)
    _number(path, "camera.exposure", c["exposure"])
    from .image import TONEMAPS

    _choice(path, "camera.tonemap", c["tonemap"], TONEMAPS)

    r = d["regress"]
    for k in ("rel_rmse", "pixel_tol", "max_bad_fraction"):
        _number(path, f"regress.{k}", r[k], lo=0)
    _number(path, "regress.gt_samples", r["gt_samples"], integer=True, lo=2)
    if r["gt_rel_rmse"] is not None:
        _number(path, "regress.gt_rel_rmse", r["gt_rel_rmse"], lo=0)
        if p["analytic"] is not None:
            raise _err(path, "regress.gt_rel_rmse", "the ground-truth check needs a probe image, not an analytic "
                                                    "light")

    return Scene(path=path, name=path.stem, description=desc, mesh=mesh, up=up, albedo=albedo, bake=b,
                 probe=p, rotations=rots, camera=c, regress=r, raw=raw)


def scenes_dir() -> Path:
    """The bundled scenes: the checkout's ``scenes/`` folder, or an installed wheel's copy (:mod:`prtbake.bundled`)."""
    from .bundled import scenes_dir as bundled_scenes

    return bundled_scenes()


def list_scenes(folder=None) -> list[Path]:
    """Sorted scene files (``*.toml``) in ``folder`` (default :func:`scenes_dir`)."""
    folder = Path(folder) if folder is not None else scenes_dir()
    if not folder.is_dir():
        raise FileNotFoundError(f"no scenes folder: {folder}")
    return sorted(folder.glob("*.toml"))


# ----------------------------------------------------------------------------
# the scene's lighting (the resolver itself is prtbake.lighting.resolve)
# ----------------------------------------------------------------------------
def probe_spec(scene: Scene) -> str:
    """The scene's probe as a ``--probe`` argument (a file path, ``procedural:NAME`` or an analytic spec)."""
    p = scene.probe
    if p["file"] is not None:
        return str(p["file"])
    if p["procedural"] is not None:
        return f"procedural:{p['procedural']}"
    return p["analytic"]


def load_lighting(scene: Scene, n_bands: int, *, window: str | None = None) -> Lighting:
    """The scene's lighting projected to ``n_bands`` (probe file, procedural probe or analytic light).

    ``window`` replaces the scene's ``probe.window`` (e.g. ``"none"`` for the
    raw projection).
    """
    p = scene.probe
    return resolve_probe(probe_spec(scene), n_bands=n_bands, up=scene.up, flip=p["flip"],
                         window=p["window"] if window is None else window, height=p["height"],
                         convention=p["convention"])


def scene_camera(scene: Scene, vertices):
    """The scene's :class:`prtbake.render.Camera` (framing the mesh where eye/target are unset)."""
    from .render import frame_mesh

    c = scene.camera
    w, h = c["size"]
    return frame_mesh(vertices, up=scene.up, direction=c["direction"], fov=c["fov"], width=w, height=h,
                      eye=c["eye"], target=c["target"])


def bake_scene(scene: Scene, *, workers: int | None = None, progress: bool = False, overrides: dict | None = None,
               visibility="off"):
    """Load the scene's mesh (albedo overridden when the scene sets one) and bake it.

    Parameters
    ----------
    workers : int, optional
        Bake workers (the baker's result does not depend on it).
    progress : bool
        Show the baker's progress bar.
    overrides : dict, optional
        Bake settings that replace the scene's (``mode``, ``bands``, …).
    visibility : "off", "auto" or int
        Also bake visibility maps (:mod:`prtbake.visibility`) for the split relighting.

    Returns
    -------
    (mesh, result): the :class:`prtbake.mesh.Mesh` and the
    :class:`prtbake.transfer.TransferFile` the baker made.
    """
    from .bake import bake
    from .mesh import Mesh, load_mesh

    mesh = load_mesh(scene.mesh, up=scene.up)
    if scene.albedo is not None:
        mesh = Mesh.from_arrays(mesh.vertices, mesh.faces, mesh.normals, np.asarray(scene.albedo), up=scene.up,
                                source=mesh.source)
    b = dict(scene.bake)
    for k, v in (overrides or {}).items():
        if k not in b:
            raise ValueError(f"unknown bake override {k!r} (known: {', '.join(b)})")
        b[k] = v
    kw = {"n_bands": b["bands"], "mode": b["mode"], "samples": b["samples"], "seed": b["seed"],
          "workers": workers, "progress": progress}
    if b["sampler"] is not None:
        kw["sampler"] = b["sampler"]
    if b.get("albedo", "vertex") != "vertex":  # the per-vertex route's call stays as it was
        kw["albedo"] = b["albedo"]
    if visibility != "off":
        kw["visibility"] = visibility
    if b["bounces"] is not None and b["mode"] == "interreflected":
        kw["bounces"] = b["bounces"]
    if b["mode"] == "glossy":
        from .glossy import Material

        kw["material"] = Material(b["roughness"], 0.0 if b["metallic"] is None else b["metallic"])
    if b["bands"] == "auto":  # light-aware: the fewest bands the scene's own light needs
        from .bake import AUTO_MAX_BANDS

        kw["light"] = load_lighting(scene, AUTO_MAX_BANDS, window="none").coeffs
    return mesh, bake(mesh, **kw)
