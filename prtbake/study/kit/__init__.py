"""The studies' shared helpers: one set, used by every study and benchmark.

``prtbake study`` lists only modules with a ``run``, so this package is not
a study.  Its modules, each one concept:

``inputs``
    the data folder (:func:`data_dir`), bundled scenes, the real mesh
    (decimated), the real or procedural probes;
``bakes``
    timed bakes, converged references with their own error estimate, ground
    truth on a vertex subset, the error measures;
``pixels``
    the per-pixel ground truth as the yardstick of relit radiance
    (:func:`pixel_yardstick`);
``stats``
    medians and spreads, log-log fits, crossings, Pareto fronts;
``geometry``
    the failure-regime studies' generic rotation, planar meshes, and the
    baker's ray pattern for studies that trace their own rays;
``output``
    CSV, markdown and PNG writers, all atomic, and :func:`pyplot`.

The studies' flags are checked by :mod:`prtbake.validate`.

Every name is importable from ``prtbake.study.kit`` itself.
"""

from __future__ import annotations

from .bakes import (GROSS_DEVIATION, GROSS_FRACTION, GroundTruth, Reference, albedo_rows, gross_disagreement,
                    ground_truth, reference_bake, rel_l2, relit, timed_bake, tol_error, tol_error_rows, transfer_energy,
                    warm_up)
from .geometry import GENERIC_ANGLE, GENERIC_AXIS, bake_ray_pattern, generic_rotation, merge_parts, quad_grid, weld
from .inputs import (REAL_MESH, SMOOTH_PROBE, SUN_PROBE, StudyMesh, check_scenes, data_dir, decimate, decimated,
                     probe_image, real_mesh, repo_scenes_dir, scene_mesh)
from .pixels import GT_SIZE, PixelYardstick, pixel_yardstick
from .output import finish_figure, fmt, out_dir, pyplot, read_csv, save_figure, save_png, write_csv, write_text
from .stats import crossing, front_error, loglog_fit, loglog_interp, median, pareto_mask, spread

__all__ = [
    # inputs
    "REAL_MESH", "SUN_PROBE", "SMOOTH_PROBE", "data_dir", "repo_scenes_dir", "StudyMesh", "scene_mesh",
    "check_scenes", "decimated", "decimate", "real_mesh", "probe_image",
    # bakes
    "warm_up", "timed_bake", "Reference", "reference_bake", "transfer_energy", "albedo_rows", "tol_error",
    "tol_error_rows", "rel_l2", "relit", "GroundTruth", "ground_truth", "GROSS_DEVIATION", "GROSS_FRACTION",
    "gross_disagreement",
    # pixels
    "GT_SIZE", "PixelYardstick", "pixel_yardstick",
    # stats
    "median", "spread", "loglog_fit", "loglog_interp", "crossing", "pareto_mask", "front_error",
    # geometry
    "GENERIC_AXIS", "GENERIC_ANGLE", "generic_rotation", "bake_ray_pattern", "quad_grid", "merge_parts", "weld",
    # output
    "out_dir", "write_csv", "read_csv", "write_text", "pyplot", "save_figure", "save_png", "finish_figure", "fmt",
]
