"""Shared plumbing of the bake studies (``pareto``, ``scaling``, ``auto``).

Scenes and meshes, timed bakes, converged references with their own error
estimate, ground truth on a vertex subset, error measures, log-log fits,
Pareto fronts and atomic CSV/PNG/markdown output.  A private module (its
name starts with ``_``), so ``prtbake study`` does not list it.

Error measures (all computed here, used by every study)
-------------------------------------------------------
* :func:`rel_l2` — ‖a − b‖₂ / ‖b‖₂ over every vertex, channel and
  coefficient: the "transfer-vector relative L2" of issue 6.
* :func:`tol_error` — √(mean over vertex rows of ‖(T − T_ref)/ρ‖²) /
  :data:`prtbake.bake.OPEN_NORM`: the unit of ``bake(..., tol=)``, which
  measures the unit-albedo transfer's error as a fraction of a fully open
  white vertex's transfer norm.
* relit errors are :func:`rel_l2` of (v, 3) linear radiance.

References are the mean of ``replicates`` independent bakes (different
seeds: independent Owen scrambles and per-vertex rotations).  The spread of
the replicates estimates the mean's own error without knowing the truth:
for R replicates, ‖mean − truth‖² ≈ Σ_r ‖T_r − mean‖² / (R (R − 1)).
"""

from __future__ import annotations

import csv
import math
import os
import statistics
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..io import atomic_output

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
    return Path(__file__).resolve().parents[2].parent / "shared" / "data"


def repo_scenes_dir() -> Path:
    from ..scenes import scenes_dir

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
    from ..mesh import Mesh, load_mesh
    from ..scenes import load_scene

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
    from ..mesh import Mesh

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
    from ..mesh import load_mesh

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
    from ..lighting import load_probe, procedural_sky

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


# ----------------------------------------------------------------------------
# bakes
# ----------------------------------------------------------------------------
def warm_up(mesh) -> None:
    """One tiny bake so imports, thread pools and BLAS start before anything is timed."""
    from ..bake import bake

    bake(mesh, samples=16)


def timed_bake(mesh, seed: int, **kw):
    """(wall seconds of the whole ``bake()`` call, TransferFile); the mesh is already loaded."""
    from ..bake import bake

    t0 = time.perf_counter()
    tf = bake(mesh, seed=seed, **kw)
    return time.perf_counter() - t0, tf


@dataclass
class Reference:
    """A converged bake: the mean of independent replicates and its own error estimate."""

    transfer: np.ndarray  # (v, c) or (v, 3, c) float64, the mean
    replicates: list  # the replicates' transfers (float64)
    samples: int
    seconds: float
    n_bands: int
    mode: str

    @property
    def own_rel_error(self) -> float:
        """Estimated ‖mean − truth‖ / ‖mean‖ from the replicates' spread."""
        R = len(self.replicates)
        ss = sum(float(np.sum((t - self.transfer) ** 2)) for t in self.replicates)
        return math.sqrt(ss / (R * (R - 1))) / float(np.linalg.norm(self.transfer))

    def own_tol_error(self, rho, n_bands: int | None = None) -> float:
        """The mean's estimated error in :func:`tol_error` units (over its first ``n_bands`` bands)."""
        R = len(self.replicates)
        c = (n_bands or self.n_bands) ** 2
        ss = sum(_row_sq((t - self.transfer)[..., :c], rho).mean() for t in self.replicates)
        return math.sqrt(ss / (R * (R - 1))) / _open_norm()

    def band_energy(self) -> tuple[np.ndarray, np.ndarray]:
        """(n_bands,) mean over vertex rows of Σ_m T_lm², raw and noise-corrected.

        The mean's noise adds its own energy to every band; its expected
        energy is estimated from the replicates' spread and subtracted
        (clipped at 0), which matters in the high bands of a visibility tail.
        """
        from .. import sh

        n = self.n_bands
        band = sh.band_of_each(n)
        flat = self.transfer.reshape(-1, n * n)
        R = len(self.replicates)
        noise = sum((t - self.transfer).reshape(-1, n * n) ** 2 for t in self.replicates) / (R * (R - 1))
        raw = np.array([np.sum(flat[:, band == l] ** 2, axis=1).mean() for l in range(n)])
        nse = np.array([np.sum(noise[:, band == l], axis=1).mean() for l in range(n)])
        return raw, np.maximum(raw - nse, 0.0)


def reference_bake(mesh, *, mode: str, n_bands: int, samples: int, replicates: int = 2, bounces=None,
                   seed0: int = 1000) -> Reference:
    """Mean of ``replicates`` bakes at ``samples`` with the default sampler (seeds seed0, seed0+1, …)."""
    from ..bake import bake

    t0 = time.perf_counter()
    reps = []
    for r in range(replicates):
        tf = bake(mesh, n_bands=n_bands, mode=mode, bounces=bounces, samples=samples, seed=seed0 + r)
        reps.append(tf.transfer.astype(np.float64))
    mean = sum(reps) / len(reps)
    return Reference(mean, reps, samples, time.perf_counter() - t0, n_bands, mode)


def _open_norm() -> float:
    from ..bake import OPEN_NORM

    return OPEN_NORM


def transfer_energy(mesh, *, samples: int = 4096, seed: int = 0, block: int = 256) -> np.ndarray:
    """(v,) ‖f‖² = ∫ (V(ω) max(0, cos θ)/π)² dω per vertex, unit albedo, over all bands.

    An estimate independent of the baker's projection: its own rays
    (through :class:`prtbake.raycast.RayScene` from the baker's origins,
    :func:`prtbake.bake.ray_origin_dirs`), a jittered ``samples``-point grid
    per vertex mapped to the cosine-weighted hemisphere (polar map), a fresh
    jitter and turn about the normal per vertex, estimator mean(V cos/π).
    With it the truncation error of keeping n bands is measured including
    every band beyond the reference's: ‖f‖² − Σ_{l<n} ‖T_l‖².
    """
    from ..bake import ray_origin_dirs, tangent_frames
    from ..raycast import RayScene
    from ..sampling import square_to_cosine_hemisphere, stratified_square

    scene = RayScene(mesh.vertices, mesh.faces)
    origins = scene.to_internal(scene.offset_origins(mesh.vertices, ray_origin_dirs(mesh)))
    frames = tangent_frames(mesh.normals)
    out = np.zeros(mesh.n_vertices)
    for b0 in range(0, mesh.n_vertices, block):
        ids = np.arange(b0, min(b0 + block, mesh.n_vertices))
        rng = np.random.default_rng([seed, b0])
        local = np.stack([square_to_cosine_hemisphere(stratified_square(samples, rng), mapping="polar")
                          for _ in ids])  # (m, S, 3)
        alpha = rng.random(len(ids)) * 2 * np.pi
        ca, sa = np.cos(alpha)[:, None], np.sin(alpha)[:, None]
        x, y = local[..., 0] * ca - local[..., 1] * sa, local[..., 0] * sa + local[..., 1] * ca
        local = np.stack([x, y, local[..., 2]], axis=-1)
        world = np.einsum("mij,msj->msi", frames[ids], local)
        o = np.repeat(origins[ids], samples, axis=0)
        occ = scene.occluded_internal(np.ascontiguousarray(o, dtype=np.float32),
                                      np.ascontiguousarray(world.reshape(-1, 3), dtype=np.float32))
        out[ids] = np.mean(np.where(occ.reshape(len(ids), samples), 0.0, local[..., 2] / np.pi), axis=1)
    return out


def albedo_rows(mesh, transfer_shape) -> np.ndarray:
    """ρ per row of a transfer reshaped to (rows, c): (v,) for (v, c), (3v,) for (v, 3, c)."""
    if len(transfer_shape) == 2:
        return np.asarray(mesh.albedo[:, 0], dtype=np.float64)
    return np.asarray(mesh.albedo, dtype=np.float64).reshape(-1)


def _row_sq(diff: np.ndarray, rho) -> np.ndarray:
    c = diff.shape[-1]
    d = diff.reshape(-1, c)
    r = np.asarray(rho, dtype=np.float64).reshape(-1)
    r = np.where(r > 0, r, 1.0)
    return np.sum(d * d, axis=1) / (r * r)


def tol_error(T, T_ref, rho) -> float:
    """√(mean over rows ‖(T − T_ref)/ρ‖²) / OPEN_NORM: the unit of ``bake(tol=...)``.

    Only the coefficients both arrays have are compared (the reference may
    have more bands).
    """
    c = T.shape[-1]
    return math.sqrt(_row_sq(np.asarray(T, np.float64) - np.asarray(T_ref, np.float64)[..., :c], rho).mean()) \
        / _open_norm()


def tol_error_rows(T, T_ref, rho) -> np.ndarray:
    """Per vertex row ‖(T − T_ref)/ρ‖ / OPEN_NORM (the per-vertex quantity ``tol`` bounds), (rows,)."""
    c = T.shape[-1]
    return np.sqrt(_row_sq(np.asarray(T, np.float64) - np.asarray(T_ref, np.float64)[..., :c], rho)) \
        / _open_norm()


def rel_l2(a, b) -> float:
    """‖a − b‖₂ / ‖b‖₂ over all elements (b truncated to a's last axis when it is longer)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)[..., : a.shape[-1]]
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def relit(transfer, light) -> np.ndarray:
    """(v, 3) exit radiance T · L with both truncated to the smaller band count (exact)."""
    from ..relight import relight

    T = np.asarray(transfer, dtype=np.float64)
    L = np.asarray(light, dtype=np.float64)
    c = min(T.shape[-1], L.shape[0])
    return relight(T[..., :c], L[:c], on_mismatch="ignore")


# ----------------------------------------------------------------------------
# ground truth on a subset of vertices
# ----------------------------------------------------------------------------
@dataclass
class GroundTruth:
    ids: np.ndarray  # (k,) vertex ids
    radiance: np.ndarray  # (k, 3) mean of two independent estimates
    noise: float  # estimated relative L2 error of ``radiance``
    samples: int  # per vertex per estimate
    seconds: float
    probe: str = ""
    extra: dict = field(default_factory=dict)


def ground_truth(mesh, image, *, n_vertices: int, samples: int, seed: int = 0, probe_label: str = "") \
        -> GroundTruth:
    """Direct radiance of ``n_vertices`` random vertices by :func:`prtbake.groundtruth.ground_truth_radiance`.

    Two independent estimates (seeds ``seed`` and ``seed + 1``) are averaged;
    their difference gives the average's own error: ‖(g₁ − g₂)/2‖ / ‖g‖.
    """
    from ..bake import ray_origin_dirs
    from ..groundtruth import ground_truth_radiance
    from ..raycast import RayScene

    live = np.flatnonzero(~np.asarray(mesh.orphan))
    rng = np.random.default_rng(seed)
    ids = np.sort(rng.choice(live, size=min(n_vertices, len(live)), replace=False))
    scene = RayScene(mesh.vertices, mesh.faces)
    t0 = time.perf_counter()
    args = (scene, mesh.vertices[ids], mesh.normals[ids], mesh.albedo[ids], image)
    od = ray_origin_dirs(mesh)[ids]  # rays start where the baker's do
    g1 = ground_truth_radiance(*args, up=mesh.up, samples=samples, rng=seed, origin_dirs=od)
    g2 = ground_truth_radiance(*args, up=mesh.up, samples=samples, rng=seed + 1, origin_dirs=od)
    g = 0.5 * (g1 + g2)
    noise = float(np.linalg.norm(g1 - g2) / 2.0 / np.linalg.norm(g))
    return GroundTruth(ids, g, noise, samples, time.perf_counter() - t0, probe_label)


#: a vertex where the converged bake and the ground truth differ by more than this (relative luminance) ...
GROSS_DEVIATION = 0.3
#: ... on more than this fraction of the ground-truth vertices means they do not model the same thing there
GROSS_FRACTION = 0.05


def gross_disagreement(radiance, gt: GroundTruth) -> float:
    """Fraction of the ground-truth vertices where ``radiance`` (v, 3) deviates by > GROSS_DEVIATION.

    Relative luminance deviation, the denominator floored at 5 % of the mean
    (dark vertices).  With a converged many-band bake this is well under 1 %
    on every study mesh whose geometry both renderers treat alike; a large
    value flags a modelling difference (e.g. ray origins at split creases),
    not a sampling or band-limit error.
    """
    from ..groundtruth import LUMINANCE

    b = np.asarray(radiance, dtype=np.float64)[gt.ids] @ LUMINANCE
    g = gt.radiance @ LUMINANCE
    den = np.maximum(g, 0.05 * float(g.mean()) + 1e-300)
    return float(np.mean(np.abs(b - g) / den > GROSS_DEVIATION))


# ----------------------------------------------------------------------------
# statistics, fits, fronts
# ----------------------------------------------------------------------------
def median(xs) -> float:
    return float(statistics.median(xs))


def spread(xs) -> float:
    """(max − min) / median of repeated measurements (0 for one)."""
    xs = list(xs)
    if len(xs) < 2:
        return 0.0
    m = statistics.median(xs)
    return float((max(xs) - min(xs)) / m) if m else 0.0


def loglog_fit(x, y) -> tuple[float, float, float]:
    """Least-squares slope of log y on log x: (slope, its standard error, intercept).

    >>> round(loglog_fit([1, 10, 100], [2, 20, 200])[0], 12)
    1.0
    """
    lx = np.log(np.asarray(x, dtype=np.float64))
    ly = np.log(np.asarray(y, dtype=np.float64))
    if len(lx) < 2:
        raise ValueError("loglog_fit needs at least two points")
    A = np.stack([lx, np.ones_like(lx)], axis=1)
    coef = np.linalg.lstsq(A, ly, rcond=None)[0]
    n = len(lx)
    if n > 2:
        resid = ly - A @ coef
        s2 = float(resid @ resid) / (n - 2)
        se = math.sqrt(s2 / float(np.sum((lx - lx.mean()) ** 2)))
    else:
        se = float("nan")
    return float(coef[0]), se, float(coef[1])


def loglog_interp(x, xs, ys) -> float:
    """y at x by linear interpolation of log y against log x along (xs, ys) sorted by xs; NaN outside."""
    xs = np.asarray(xs, dtype=np.float64)
    ys = np.asarray(ys, dtype=np.float64)
    order = np.argsort(xs)
    xs, ys = xs[order], ys[order]
    if not xs[0] <= x <= xs[-1]:
        return float("nan")
    return float(np.exp(np.interp(math.log(x), np.log(xs), np.log(ys))))


def crossing(level: float, xs, ys) -> float:
    """Smallest x at which the piecewise log-log curve (xs ascending, ys) first falls to ``level``.

    NaN when it never does; xs[0] when ys[0] is already at or below it.

    >>> round(crossing(0.25, [16, 64, 256], [1.0, 0.5, 0.125]), 6)
    128.0
    """
    xs = np.asarray(xs, dtype=np.float64)
    ys = np.asarray(ys, dtype=np.float64)
    if ys[0] <= level:
        return float(xs[0])
    for i in range(1, len(xs)):
        if ys[i] <= level:
            l0, l1 = math.log(ys[i - 1]), math.log(ys[i])
            t = (math.log(level) - l0) / (l1 - l0)
            return float(math.exp(math.log(xs[i - 1]) + t * (math.log(xs[i]) - math.log(xs[i - 1]))))
    return float("nan")


def pareto_mask(times, errors) -> np.ndarray:
    """(n,) bool: the points no other point beats in both time and error (ties kept).

    >>> pareto_mask([1, 2, 3, 2], [3, 1, 0.5, 2]).tolist()
    [True, True, True, False]
    """
    t = np.asarray(times, dtype=np.float64)
    e = np.asarray(errors, dtype=np.float64)
    keep = np.ones(len(t), dtype=bool)
    for i in range(len(t)):
        better = (t <= t[i]) & (e <= e[i]) & ((t < t[i]) | (e < e[i]))
        keep[i] = not better.any()
    return keep


def front_error(t: float, times, errors) -> float:
    """Lowest error among points no slower than ``t`` (the step front at t); NaN when none."""
    times = np.asarray(times, dtype=np.float64)
    errors = np.asarray(errors, dtype=np.float64)
    ok = times <= t
    return float(errors[ok].min()) if ok.any() else float("nan")


# ----------------------------------------------------------------------------
# output
# ----------------------------------------------------------------------------
def out_dir(args) -> Path:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    return out


def write_csv(path, header, rows) -> Path:
    """Write a CSV atomically (numbers as given; floats with repr precision)."""
    with atomic_output(path) as tmp:
        with open(tmp, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(header)
            for r in rows:
                w.writerow([_cell(x) for x in r])
    return Path(path)


def _cell(x):
    if isinstance(x, float):
        return f"{x:.6g}" if math.isfinite(x) else str(x)
    return x


def write_text(path, text: str) -> Path:
    with atomic_output(path) as tmp:
        Path(tmp).write_text(text)
    return Path(path)


def pyplot():
    """matplotlib.pyplot with the Agg backend, or None when matplotlib is absent (``study`` extra)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    return plt


def save_png(fig, path, dpi: int = 80) -> Path:
    """Save a figure as a 256-colour palette PNG, atomically (charts stay well under 150 KB)."""
    import io

    from PIL import Image

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, facecolor="white")
    buf.seek(0)
    img = Image.open(buf).convert("RGB").quantize(colors=256, method=Image.Quantize.MEDIANCUT)
    with atomic_output(path, suffix=".png") as tmp:
        img.save(tmp, format="PNG", optimize=True)
    return Path(path)


def finish_figure(fig, path, title: str, rect=None) -> Path:
    """Title, tight layout, save as a small PNG (:func:`save_png`) and close the figure."""
    import matplotlib.pyplot as plt

    fig.suptitle(title, fontsize=9)
    fig.tight_layout(rect=rect)
    save_png(fig, path)
    plt.close(fig)
    return Path(path)


NO_MPL = "(matplotlib not installed: no chart; `pip install prtbake[study]`)"


def fmt(x, digits: int = 3) -> str:
    """Compact number for the markdown."""
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "n/a"
    return f"{x:.{digits}g}"
