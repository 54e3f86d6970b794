"""The main job, written once: bake a scene, relight it under turns of its light, render each view.

``prtbake demo`` (a turn of the probe in yaw, written out as frames) and
``prtbake regress`` (the scene's own views, compared with golden images) are
both :func:`render_scene` of a :class:`prtbake.scenes.Scene`:

1. load the mesh and bake it with the scene's (seeded) settings
   (:func:`prtbake.scenes.bake_scene`);
2. project the scene's light to the bake's bands (:func:`prtbake.scenes.load_lighting`);
3. relight every rotation in one batched call (:func:`prtbake.relight.relight`);
4. render each view through the scene's camera, the probe as background
   (:func:`prtbake.render.render`).

:func:`pixel_truth` adds the reference without SH for one view, per pixel
(:func:`prtbake.pixeltruth.pixel_ground_truth`: Monte Carlo at every pixel's
own point, the transfer's bounces as a path tracer, with its noise);
:func:`ground_truth` is the per-vertex one (rays started where the baker
starts them), and :func:`render_view` draws any per-vertex radiance as a
view is drawn.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from dataclasses import dataclass, field

import numpy as np

__all__ = ["SceneRender", "render_scene", "render_view", "ground_truth", "pixel_truth"]


@dataclass
class SceneRender:
    """Everything :func:`render_scene` made: the bake, the lighting and one image per view."""

    scene: object  # prtbake.scenes.Scene as rendered (its rotations and camera size those used)
    mesh: object  # prtbake.mesh.Mesh as baked
    transfer: object  # the bake result (prtbake.bake) / transfer file contents
    lighting: object  # prtbake.scenes.Lighting
    views: list  # view names
    rotations: list  # (3, 3) SH-frame matrices
    radiance: np.ndarray  # (K, v, 3)
    images: list  # (H, W, 3) float32 each
    camera: object
    ray_scene: object = None  # prtbake.raycast.RayScene of the mesh (the renders' and the ground truth's rays)
    light_split: object = None  # prtbake.lighting.compact.LightSplit when rendered with split=True
    timings: dict = field(default_factory=dict)  # seconds: bake, lighting, relight (the batched call), render


def render_scene(scene, *, rotations=None, size=None, workers: int | None = None, progress: bool = False,
                 bake_overrides: dict | None = None, rotation_offset=None, background: bool = True,
                 split: bool = False) -> SceneRender:
    """Bake, relight and render a scene (:class:`prtbake.scenes.Scene`) under each of its rotations.

    Parameters
    ----------
    rotations : sequence of (3,) float, optional
        (yaw, pitch, roll) in degrees per view, replacing the scene's own
        (the demo turns the probe in yaw).
    size : (2,) int, optional
        (width, height) of the images, replacing the scene's camera size.
    workers : int, optional
        Bake workers (the result does not depend on it).
    progress : bool
        Show the baker's progress bar and one over the rendered views (stderr).
    bake_overrides : dict, optional
        Replace bake settings (tests use ``{"mode": "unshadowed"}``).
    rotation_offset : (3, 3) float, optional
        An extra lighting rotation applied before each view's (tests turn the
        probe by 10° with it).
    background : bool
        Show the probe where rays miss (default); False renders black there,
        so that only the relit mesh is compared (tests use it).
    split : bool
        Bake visibility maps too and relight with the compact lights split
        out of SH (:mod:`prtbake.sunlight`); the decision is ``light_split``.

    The scene passed in is not changed: ``rotations`` and ``size`` go into a
    copy, which the result holds as ``scene``.
    """
    from tqdm import tqdm

    from .raycast import RayScene
    from .relight import relight, rotation_matrix
    from .render import render
    from .scenes import bake_scene, load_lighting, scene_camera

    changes = {}
    if rotations is not None:
        changes["rotations"] = [[float(a) for a in r] for r in rotations]
    if size is not None:
        changes["camera"] = {**scene.camera, "size": [int(size[0]), int(size[1])]}
    scene = dataclasses.replace(scene, **changes) if changes else scene

    t0 = time.perf_counter()
    # a texture bake has no visibility maps yet: its scene relights in SH alone (light_split stays None)
    split = split and {**scene.bake, **(bake_overrides or {})}.get("albedo", "vertex") != "texture"
    mesh, result = bake_scene(scene, workers=workers, progress=progress, overrides=bake_overrides,
                              visibility="auto" if split else "off")
    t1 = time.perf_counter()
    lighting = load_lighting(scene, n_bands=result.n_bands)
    Rs = [rotation_matrix(*r) for r in scene.rotations]
    if rotation_offset is not None:
        Rs = [R @ np.asarray(rotation_offset, dtype=np.float64) for R in Rs]
    t2 = time.perf_counter()
    decision = None
    if split:
        from .sunlight import relighter_for_transfer, split_for_transfer

        decision = split_for_transfer(result, lighting, window=scene.probe["window"])
    if decision is not None and decision.lights:
        rad = relighter_for_transfer(result, decision).relight_many(np.stack(Rs))
    else:
        rad = relight(result.transfer, lighting.coeffs, np.stack(Rs))  # (K, v, 3): one batched call
    t3 = time.perf_counter()
    rs = RayScene(mesh.vertices, mesh.faces)
    cam = scene_camera(scene, mesh.vertices)
    views = tqdm(range(len(Rs)), desc="views", unit="view", disable=not progress, file=sys.stderr)
    tex = result.texturing if result.textured else None  # a texture bake: ρ(x) applied per pixel
    if result.matrix is not None:  # glossy: the lobe per pixel, from L_in of each rotation (prtbake.glossyrender)
        from .glossyrender import relight_glossy, render_glossy

        from .glossy import material_of
        from .glossyenv import PrefilteredProbe, glossy_environment

        # the specular from the probe prefiltered with the lobe (one table for every turn), occlusion by the
        # ratio form; an analytic light has no image to prefilter and keeps the SH-only convolution
        pf = None if lighting.image is None else PrefilteredProbe(lighting.image, material_of(result.meta).roughness)
        images = [render_glossy(rs, result, relight_glossy(result, lighting.coeffs, Rs[k]), cam,
                                lighting.background(Rs[k]) if background else None,
                                env=None if pf is None else glossy_environment(lighting.image, pf.roughness,
                                                                               lighting.coeffs, Rs[k], prefiltered=pf),
                                route="sh" if pf is None else "ratio") for k in views]
    else:
        images = [render(rs, mesh.faces, rad[k], cam, lighting.background(Rs[k]) if background else None, tex)
                  for k in views]
    if tex is not None:  # the vertices' exit radiance, as an untextured bake's relight gives it
        rad = rad * result.receiver_albedo()[None]
    t4 = time.perf_counter()
    return SceneRender(scene=scene, mesh=mesh, transfer=result, lighting=lighting, views=scene.view_names(),
                       rotations=Rs, radiance=rad, images=images, camera=cam, ray_scene=rs, light_split=decision,
                       timings={"bake": t1 - t0, "lighting": t2 - t1, "relight": t3 - t2, "render": t4 - t3})


def render_view(sr: SceneRender, radiance, view: int = 0, *, background: bool = True) -> np.ndarray:
    """(H, W, 3) float32 image of per-vertex ``radiance`` (v, 3) through the render's camera, as view ``view``.

    The view picks the turn of the probe drawn as background (``background=False``: black).
    """
    from .render import render

    bg = sr.lighting.background(sr.rotations[view]) if background else None
    return render(sr.ray_scene, sr.mesh.faces, radiance, sr.camera, bg)


def ground_truth(sr: SceneRender, *, samples: int, rng=0, view: int = 0, progress: bool = False) -> np.ndarray:
    """(v, 3) direct exit radiance of view ``view`` without SH (:func:`prtbake.groundtruth.ground_truth_radiance`).

    Needs a probe image (``sr.lighting.image``); ``rng`` seeds the Monte
    Carlo, ``progress`` shows a bar over the vertices (stderr).
    """
    from tqdm import tqdm

    from .bake import ray_origin_dirs
    from .groundtruth import ground_truth_radiance

    mesh = sr.mesh
    with tqdm(total=mesh.n_vertices, desc="ground truth", unit="vertex", disable=not progress,
              file=sys.stderr) as bar:
        return ground_truth_radiance(sr.ray_scene, mesh.vertices, mesh.normals, mesh.albedo, sr.lighting.image,
                                     up=sr.scene.up, rotation=sr.rotations[view], samples=samples, rng=rng,
                                     progress=bar.update, origin_dirs=ray_origin_dirs(mesh))


def pixel_truth(sr: SceneRender, *, samples: int, seed: int = 0, view: int = 0, bounces: int | None = None,
                progress: bool = False, background: bool = True):
    """The per-pixel ground truth of view ``view`` through the render's camera (:class:`prtbake.pixeltruth.PixelTruth`).

    ``bounces`` defaults to the bake's (0 unless interreflected).  Needs a
    probe image (``sr.lighting.image``); ``seed`` seeds the Monte Carlo,
    ``progress`` shows a bar over the mesh pixels (stderr).
    """
    from tqdm import tqdm

    from .pixeltruth import pixel_ground_truth

    mesh = sr.mesh
    if sr.lighting.image is None:
        raise ValueError(f"the ground truth needs a probe image; scene {sr.scene.name!r} is lit by an analytic light")
    if bounces is None:
        meta = sr.transfer.meta
        bounces = int(meta.get("bounces") or 0) if meta["mode"] == "interreflected" else 0
    bg = sr.lighting.background(sr.rotations[view]) if background else None
    if sr.transfer.matrix is not None:  # glossy: the same material model (prtbake.glossytruth)
        from .glossy import material_of
        from .glossytruth import glossy_pixel_truth

        with tqdm(desc="ground truth", unit="pixel", disable=not progress, file=sys.stderr) as bar:
            return glossy_pixel_truth(sr.ray_scene, mesh.vertices, mesh.faces, mesh.normals, mesh.albedo,
                                      sr.lighting.image, sr.camera, material_of(sr.transfer.meta), up=sr.scene.up,
                                      rotation=sr.rotations[view], samples=samples, seed=seed, background=bg,
                                      progress=bar.update)
    with tqdm(desc="ground truth", unit="pixel", disable=not progress, file=sys.stderr) as bar:
        tex = sr.transfer.texturing if sr.transfer.textured else None
        return pixel_ground_truth(sr.ray_scene, mesh.vertices, mesh.faces, mesh.normals, mesh.albedo,
                                  sr.lighting.image, sr.camera, up=sr.scene.up, rotation=sr.rotations[view],
                                  samples=samples, bounces=bounces, seed=seed, background=bg, progress=bar.update,
                                  texturing=tex)
