"""Regression images: every scene in ``scenes/`` re-rendered and compared with its goldens.

A scene is rendered end to end by :func:`prtbake.pipeline.render_scene` —
load the mesh, bake it with the scene's (seeded) settings, project the probe,
relight under each of the scene's rotations, render through the scene's
camera — and each image is compared
with ``tests/golden/<scene>__<view>.exr`` by two named metrics:

* **relative RMSE** ``sqrt(mean((I − G)²)) / sqrt(mean(G²))`` over every pixel
  and channel (linear radiance), against ``regress.rel_rmse``;
* **bad-pixel fraction**: the fraction of pixels where any channel differs by
  more than ``regress.pixel_tol`` × max(|G|, floor), with floor = 1 % of the
  image's mean |G| (so black pixels do not demand exact zeros), against
  ``regress.max_bad_fraction``.

Both must pass.  Scenes that set ``regress.gt_rel_rmse`` are also checked
against the per-pixel ground truth (:func:`ground_truth_check`), which does
not depend on the goldens.  The defaults (scenes.DEFAULTS["regress"]) are sized so that
what does not matter passes — a rerun or another worker count is
bit-identical by construction (seeded bakes), and other numpy/BLAS/CPU
builds change float32 rounding and flip a handful of silhouette pixels
(≪ 0.2 % of a 160 × 120 image) — while what matters fails: the probe turned
by 10° or the shadow term dropped moves the relative RMSE by several
percent and most pixels by more than 5 % (tests/test_regress.py shows it).

A failure writes ``<name>.image.exr``, ``.reference.exr``, ``.diff.exr``
(|I − G|) and their PNGs into the failure folder; ``update=True`` rewrites
the goldens instead and records how each was made in
``tests/golden/manifest.json``.
"""

from __future__ import annotations

import hashlib
import json
import platform
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .bundled import checkout_folder, checkout_root, scenes_dir
from .errors import PrtbakeError
from .io import write_bytes_atomic
from .pipeline import SceneRender, render_scene

__all__ = [
    "Comparison",
    "compare_images",
    "GroundTruthCheck",
    "ground_truth_check",
    "golden_dir",
    "SceneRender",
    "render_scene",
    "regress",
    "RegressResult",
]


def golden_dir() -> Path:
    """The golden images: the checkout's ``tests/golden``, or an installed wheel's copy (:mod:`prtbake.bundled`)."""
    from .bundled import golden_dir as bundled_golden

    return bundled_golden()


@dataclass
class Comparison:
    """Outcome of :func:`compare_images` (``passed`` and the metric values)."""

    name: str
    rel_rmse: float
    bad_fraction: float
    max_abs: float
    rel_rmse_tol: float
    pixel_tol: float
    max_bad_fraction: float

    @property
    def passed(self) -> bool:
        return self.rel_rmse <= self.rel_rmse_tol and self.bad_fraction <= self.max_bad_fraction

    def summary(self) -> str:
        flag = "ok  " if self.passed else "FAIL"
        return (f"{flag} {self.name}: relative RMSE {self.rel_rmse:.2e} (tol {self.rel_rmse_tol:.1e}), "
                f"pixels off by > {100 * self.pixel_tol:g}%: {100 * self.bad_fraction:.3f}% "
                f"(tol {100 * self.max_bad_fraction:g}%)")


def compare_images(image, reference, *, rel_rmse: float, pixel_tol: float, max_bad_fraction: float,
                   name: str = "image") -> Comparison:
    """Compare a linear image with its reference by relative RMSE and bad-pixel fraction.

    Parameters
    ----------
    image, reference : (H, W, 3) float
        Linear radiance; the same shape.
    rel_rmse : float
        Tolerance of ``sqrt(mean((I − G)²)) / sqrt(mean(G²))``.
    pixel_tol : float
        Relative per-pixel bound: a pixel is bad when any channel has
        |I − G| > pixel_tol · max(|G|, 0.01 · mean|G|).
    max_bad_fraction : float
        Tolerance of the fraction of bad pixels.

    >>> g = np.ones((4, 4, 3))
    >>> compare_images(g, g, rel_rmse=1e-3, pixel_tol=0.05, max_bad_fraction=0.0).passed
    True
    """
    a = np.asarray(image, dtype=np.float64)
    g = np.asarray(reference, dtype=np.float64)
    if a.shape != g.shape or a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"image {a.shape} and reference {g.shape} must both be (H, W, 3) of the same shape")
    if not (np.isfinite(a).all() and np.isfinite(g).all()):
        raise ValueError(f"{name}: image and reference must be finite")
    diff = np.abs(a - g)
    denom = np.sqrt(np.mean(g * g))
    rr = float(np.sqrt(np.mean(diff * diff)) / denom) if denom > 0 else (0.0 if not diff.any() else np.inf)
    floor = 0.01 * float(np.mean(np.abs(g)))
    bound = pixel_tol * np.maximum(np.abs(g), floor)
    bad = (diff > bound).any(axis=2)
    return Comparison(name=name, rel_rmse=rr, bad_fraction=float(bad.mean()), max_abs=float(diff.max(initial=0)),
                      rel_rmse_tol=float(rel_rmse), pixel_tol=float(pixel_tol),
                      max_bad_fraction=float(max_bad_fraction))


# ----------------------------------------------------------------------------
# the regression run
# ----------------------------------------------------------------------------
@dataclass
class GroundTruthCheck:
    """SH relighting of a scene's first view against the per-pixel ground truth (no SH, no interpolation)."""

    name: str
    rel_rmse: float
    bound: float
    samples: int
    noise: float = 0.0  # the truth's own relative noise (RMS standard error of its luminance), taken out of rel_rmse
    bounces: int = 0
    relit: str = "SH"  # what was compared: "SH", or "SH + sun" with the compact lights split out

    @property
    def passed(self) -> bool:
        return self.rel_rmse <= self.bound

    def summary(self) -> str:
        flag = "ok  " if self.passed else "FAIL"
        light = "direct light" if not self.bounces else f"{self.bounces} bounce{'s' * (self.bounces > 1)}"
        return (f"{flag} {self.name}: {self.relit} vs per-pixel ground truth ({self.samples} samples/pixel, {light}), "
                f"relative RMSE of luminance {self.rel_rmse:.3f} (bound {self.bound:g}; the truth's own noise "
                f"{self.noise:.3f}, taken out)")


def ground_truth_check(sr: SceneRender, *, rng: int = 0) -> GroundTruthCheck:
    """Compare the first view's image with the per-pixel ground truth (:func:`prtbake.pipeline.pixel_truth`).

    The bound ``regress.gt_rel_rmse`` of the scene is what the band limit and
    the surface between the vertices cost, measured when the scene was made
    (the truth's own noise taken out): it does not depend on the goldens, so
    it catches a baker that is wrong from the start (a lost shadow term, a
    wrong normalisation, a bounce too many) even right after ``--update``.
    """
    from .pipeline import pixel_truth
    from .pixeltruth import relative_rmse

    from .bake import DEFAULT_BOUNCES

    scene = sr.scene
    r = scene.regress
    b = scene.bake
    # the scene's own light transport, not the bake's: a bake that lost its bounces must fail
    bounces = (DEFAULT_BOUNCES if b["bounces"] is None else int(b["bounces"])) if b["mode"] == "interreflected" else 0
    pt = pixel_truth(sr, samples=r["gt_samples"], seed=rng, bounces=bounces)
    relit = "SH + sun" if sr.light_split is not None and sr.light_split.lights else "SH"
    return GroundTruthCheck(f"{scene.name}__{sr.views[0]}", relative_rmse(sr.images[0], pt), float(r["gt_rel_rmse"]),
                            int(r["gt_samples"]), pt.relative_noise, pt.bounces, relit)


@dataclass
class RegressResult:
    """All checks of a run; ``passed`` when every one passed and no golden was missing."""

    comparisons: list = field(default_factory=list)
    ground_truth: list = field(default_factory=list)
    missing: list = field(default_factory=list)
    updated: list = field(default_factory=list)
    failure_files: list = field(default_factory=list)

    @property
    def passed(self) -> bool:
        return (not self.missing and all(c.passed for c in self.comparisons)
                and all(g.passed for g in self.ground_truth))


def _sha256(path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _git_commit(root: Path) -> str | None:
    import subprocess

    try:
        out = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True,
                             timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None


def _write_failure(folder: Path, name: str, image, reference, exposure, method) -> list[Path]:
    from .image import write_exr, write_png

    folder.mkdir(parents=True, exist_ok=True)
    diff = np.abs(np.asarray(image, np.float64) - np.asarray(reference, np.float64)).astype(np.float32)
    files = [write_exr(folder / f"{name}.image.exr", image), write_exr(folder / f"{name}.reference.exr", reference),
             write_exr(folder / f"{name}.diff.exr", diff)]
    files += [write_png(folder / f"{name}.image.png", image, exposure=exposure, method=method),
              write_png(folder / f"{name}.reference.png", reference, exposure=exposure, method=method)]
    scale = float(np.percentile(diff.max(axis=2), 99.5)) or 1.0
    files.append(write_png(folder / f"{name}.diff.png", diff / scale, method="clip"))
    return files


def regress(scene_files, *, golden=None, update: bool = False, failures=None, workers: int | None = None,
            log=print, progress: bool = False, render_kwargs: dict | None = None, split: bool = False) -> RegressResult:
    """Render every scene of ``scene_files`` and compare (or, with ``update``, rewrite) its goldens.

    Parameters
    ----------
    scene_files : sequence of path
    golden : path, optional
        Golden folder (default :func:`golden_dir`).
    update : bool
        Write the renders as the new goldens and record them in ``manifest.json``
        (without ``golden``: the checkout's ``tests/golden``; an installed
        copy's goldens are not rewritten, so there ``golden`` is needed).
    failures : path, optional
        Where to write image/reference/difference files of failures (default
        ``regress-failures/`` in the working directory).
    render_kwargs : dict, optional
        Passed to :func:`prtbake.pipeline.render_scene` (tests perturb the render with it).
    split : bool
        Bake visibility maps and relight with the compact lights split out of
        SH (:mod:`prtbake.sunlight`): only the ground-truth check runs (the
        goldens hold SH images), against the scene's SH bound.
    """
    if split and update:
        raise PrtbakeError("regress --split checks against the ground truth only: it cannot --update the goldens")
    from .image import read_exr, write_exr
    from .scenes import load_scene

    if golden is not None:
        golden = Path(golden)
    else:
        golden = checkout_folder("golden", "regress --update", "--golden DIR") if update else golden_dir()
    failures = Path(failures) if failures is not None else Path("regress-failures")
    res = RegressResult()
    manifest_path = golden / "manifest.json"
    manifest = json.loads(manifest_path.read_text()) if manifest_path.is_file() else {"images": {}}
    if update:
        golden.mkdir(parents=True, exist_ok=True)
    for sf in scene_files:
        scene = load_scene(sf)
        sr = render_scene(scene, workers=workers, progress=progress, **{**(render_kwargs or {}), "split": split})
        tm = sr.timings
        log(f"{scene.name}: bake {tm['bake']:.2f} s, relight {(tm['lighting'] + tm['relight']) * 1e3:.1f} ms, "
            f"render {tm['render']:.2f} s")
        if split and sr.light_split is not None:
            log(f"{scene.name}: {sr.light_split.message}")
        for view, img in zip([] if split else sr.views, sr.images):
            name = f"{scene.name}__{view}"
            gpath = golden / f"{name}.exr"
            if update:
                write_exr(gpath, img, half=True, header={"prtbake": f"golden {name}"})
                res.updated.append(gpath)
                manifest["images"][name] = _record(scene, sr, view, gpath, img)
                log(f"wrote {gpath}")
                continue
            if not gpath.is_file():
                res.missing.append(gpath)
                log(f"FAIL {name}: no golden image {gpath} (run `prtbake regress --update` to create it)")
                continue
            ref = read_exr(gpath)
            r = scene.regress
            try:
                cmp_ = compare_images(img, ref, rel_rmse=r["rel_rmse"], pixel_tol=r["pixel_tol"],
                                      max_bad_fraction=r["max_bad_fraction"], name=name)
            except ValueError as exc:
                raise PrtbakeError(f"{name}: cannot compare with {gpath}: {exc}") from None
            res.comparisons.append(cmp_)
            log(cmp_.summary())
            if not cmp_.passed:
                files = _write_failure(failures, name, img, ref, scene.camera["exposure"], scene.camera["tonemap"])
                res.failure_files += files
                log(f"     wrote {failures}/{name}.{{image,reference,diff}}.{{exr,png}}")
        if scene.regress["gt_rel_rmse"] is not None and not update:
            g = ground_truth_check(sr)
            res.ground_truth.append(g)
            log(g.summary())
    if update:
        manifest["how"] = ("Each golden is the float16 EXR of `prtbake regress --update` on the scene named: "
                           "the scene's mesh baked with its seeded settings, its probe projected, relit under "
                           "the view's rotation and rendered through its camera (see prtbake/regress.py).")
        write_bytes_atomic(manifest_path, (json.dumps(manifest, indent=1, sort_keys=True) + "\n").encode())
    return res


def _record(scene, sr, view, gpath, img) -> dict:
    import numpy

    from . import __version__

    # bundled scenes as ``scenes/NAME.toml`` (the checkout's path, and the wheel's copy's below _bundled/)
    base = scenes_dir().parent
    rel = scene.path.relative_to(base) if scene.path.is_relative_to(base) else scene.path
    root = checkout_root()
    deps = {"numpy": numpy.__version__, "python": platform.python_version()}
    try:
        from importlib.metadata import version

        deps["embreex"] = version("embreex")
    except Exception:  # pragma: no cover - metadata missing
        pass
    return {
        "scene": str(rel),
        "scene_sha256": _sha256(scene.path),
        "mesh_sha256": _sha256(scene.mesh),
        "view": view,
        "rotation_deg": scene.rotations[sr.views.index(view)],
        "bake": {k: v for k, v in sr.transfer.meta.items() if k in
                 ("n_bands", "mode", "bounces", "samples", "sampler", "seed", "up")},
        "size": [int(img.shape[1]), int(img.shape[0])],
        "mean_radiance": [round(float(x), 6) for x in img.reshape(-1, 3).mean(axis=0)],
        "command": f"prtbake regress --update --scene {scene.name}",
        "prtbake_version": __version__,
        "git_commit": _git_commit(root) if root is not None else None,
        "made": time.strftime("%Y-%m-%d", time.gmtime()),
        "platform": f"{platform.system()} {platform.machine()}",
        "versions": deps,
    }
