"""The baker: per-vertex SH transfer vectors by Monte-Carlo visibility (Sloan, Kautz & Snyder 2002).

For a vertex p with normal n and albedo ρ the transfer in the SH frame is

    T_i(p) = (ρ/π) ∫ V(p, ω) max(0, n·ω) y_i(ω) dω        (shadowed; V = 1: unshadowed)

plus, for ``mode="interreflected"``, Sloan et al.'s bounces
(:mod:`prtbake.bake.bounces`).  Exit radiance under a distant light L is
then T · L (B.19).  A coloured albedo gives one transfer per channel, shape
(v, 3, c); a grey one (R = G = B) (v, c).  ``mode="unshadowed"`` is the
closed form (ρ/π) A_l y_l^m(n) (B.37): no rays, no noise.

This package is the baker's public face: :func:`bake` and the names below.
Each concept has a module of its own, in the order a bake runs them:

==================  =====================================================================
``settings``        defaults, limits and checks of every argument (:class:`Settings`)
``geometry``        tangent frames, Morton order, unique vertices, the ray origins' pull
``directions``      the fixed direction set and its control variate (the estimator)
``plan``            scene, directions, origins and fixed chunks of a bake; the chunks' turns
``trace``           a chunk's direct pass: rays, projection, running sums
``hits``            the direct pass's front hits kept for the bounces (or traced again)
``bounces``         interreflection: gathering the previous bounce at those hits
``auto_samples``    ``samples="auto"``: pilot, calibration, allocation
``auto_bands``      ``n_bands="auto"``: the band probe and the truncation choice
``task``            one chunk's work, picklable: what every runner runs
``threads``         the thread pool of this process
``runners``         the :class:`~prtbake.bake.runners.Runner` protocol, threads, the choice
``vismap``          ``visibility``: per-vertex visibility maps over the sphere, one ray a cell
``checkpoint``      finished chunks in a folder, for ``resume``
``progress``        the tqdm bar or the callback
``metadata``        the transfer file's meta
``baker``           :func:`bake`: the passes in order
==================  =====================================================================

Identical vertices (same position, normal and albedo: UV seams) are baked
once and copied, so a seam never shows noise that differs on its two sides;
orphan vertices (no face) get zero transfer.  Any number of workers,
threads or Dask processes (:mod:`prtbake.distributed`), gives bit-identical
output.  docs/baking.md has the method, its measurements and this layout.
"""

from ..frames import sh_frame_matrix
from .auto_bands import AUTO_BANDS_MARGIN, AUTO_BANDS_PROBE_SAMPLES, AUTO_BANDS_PROBE_VERTICES
from .auto_samples import (AUTO_ALLOC_RATE, AUTO_CALIBRATION_BATCHES, AUTO_CALIBRATION_REF_FACTOR,
                           AUTO_CALIBRATION_UNIFORM, AUTO_CALIBRATION_VERTICES, AUTO_SAFETY, AUTO_UNIFORM_CAP)
from .baker import bake
from .checkpoint import CHECKPOINT_SUFFIX, checkpoint_folder, remove_checkpoint
from .directions import AUTO_QMC_RATE
from .geometry import origin_pull, ray_origin_dirs, tangent_frames
from .settings import (AUTO_BATCH, AUTO_MAX_BANDS, AUTO_MAX_SAMPLES, AUTO_MIN_SAMPLES, CHUNK_VERTICES,
                       DEFAULT_BANDS, DEFAULT_BOUNCES, DEFAULT_SAMPLER, DEFAULT_SAMPLES, DEFAULT_TOL, IID_SAMPLERS,
                       MAX_BANDS, MAX_SAMPLES, MODES, OPEN_NORM, SAMPLERS)
from .settings import AUTO_VISIBILITY_RES, DEFAULT_VISIBILITY
from .task import CHUNK_KINDS

__all__ = [
    "MODES",
    "SAMPLERS",
    "DEFAULT_SAMPLER",
    "DEFAULT_SAMPLES",
    "DEFAULT_BANDS",
    "DEFAULT_BOUNCES",
    "DEFAULT_TOL",
    "MAX_BANDS",
    "MAX_SAMPLES",
    "CHUNK_VERTICES",
    "OPEN_NORM",
    "sh_frame_matrix",
    "tangent_frames",
    "origin_pull",
    "ray_origin_dirs",
    "bake",
    "checkpoint_folder",
    "remove_checkpoint",
    # the adaptive modes' constants, the chunk kinds and the checkpoint suffix (read by the CLI, scenes, studies)
    "IID_SAMPLERS",
    "AUTO_BATCH",
    "AUTO_MIN_SAMPLES",
    "AUTO_MAX_SAMPLES",
    "AUTO_MAX_BANDS",
    "AUTO_QMC_RATE",
    "AUTO_ALLOC_RATE",
    "AUTO_SAFETY",
    "AUTO_UNIFORM_CAP",
    "AUTO_CALIBRATION_VERTICES",
    "AUTO_CALIBRATION_BATCHES",
    "AUTO_CALIBRATION_REF_FACTOR",
    "AUTO_CALIBRATION_UNIFORM",
    "AUTO_BANDS_MARGIN",
    "AUTO_BANDS_PROBE_VERTICES",
    "AUTO_BANDS_PROBE_SAMPLES",
    "CHUNK_KINDS",
    "CHECKPOINT_SUFFIX",
    "DEFAULT_VISIBILITY",
    "AUTO_VISIBILITY_RES",
]
