"""A bake's settings: the defaults and limits of every argument, their checks, and the checked :class:`Settings`.

Every other module of the baker reads a :class:`Settings` (made once by
:func:`make_settings` from the arguments of :func:`prtbake.bake.bake`) and
the constants here; none of them validates an argument again.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np

from ..frames import UP_AXES
from ..sampling import SAMPLERS

__all__ = [
    "MODES", "SAMPLERS", "DEFAULT_SAMPLER", "DEFAULT_SAMPLES", "DEFAULT_BANDS", "DEFAULT_BOUNCES", "DEFAULT_TOL",
    "MAX_BANDS", "MAX_SAMPLES", "IID_SAMPLERS", "CHUNK_VERTICES", "AUTO_BATCH", "AUTO_MIN_SAMPLES",
    "AUTO_MAX_SAMPLES", "AUTO_MAX_BANDS", "OPEN_NORM", "int_arg", "Settings", "make_settings",
    "replicate_halves", "uses_bands_probe", "with_energy", "DEFAULT_VISIBILITY", "AUTO_VISIBILITY_RES",
    "visibility_arg",
]

MODES = ("unshadowed", "shadowed", "interreflected", "glossy")
#: chosen by measurement (see docs/baking.md): Owen-scrambled Sobol has the
#: lowest transfer error per ray on the shadowed oracle and real meshes
DEFAULT_SAMPLER = "sobol"
DEFAULT_SAMPLES = 256
DEFAULT_BANDS = 4
#: indirect bounces for ``mode="interreflected"`` when none are given
DEFAULT_BOUNCES = 2
#: ``tol`` default for ``samples="auto"`` / ``n_bands="auto"`` (fraction of OPEN_NORM)
DEFAULT_TOL = 0.05
#: the largest n_bands accepted: (n²)² per-vertex rotation work grows as n⁴
MAX_BANDS = 16
#: the largest sample count accepted (per vertex, per pass)
MAX_SAMPLES = 1 << 16
#: samplers whose directions are independent draws: their control variate leaves each ray out
#: (:func:`prtbake.bake.directions.estimate`)
IID_SAMPLERS = ("uniform", "cosine")
#: fixed chunk of vertices (never derived from the worker count: determinism)
CHUNK_VERTICES = 512
#: adaptive sampling: batch size, and the range of samples per vertex
AUTO_BATCH = 16
AUTO_MIN_SAMPLES = 32
AUTO_MAX_SAMPLES = 4096
#: ``visibility`` when none is given: no maps (the bake is unchanged, bit for bit)
DEFAULT_VISIBILITY = "off"
#: the map resolution ``visibility="auto"`` bakes: chosen from the chart of docs/visibility.md (shadow
#: error against storage and bake cost on the demo scene and the bunny) as the lowest one whose split
#: error on the demo scene is at most a quarter of SH's, traced coarse to fine (prtbake.bake.vismap)
AUTO_VISIBILITY_RES = 64
#: ``n_bands="auto"`` bakes this many bands and truncates
AUTO_MAX_BANDS = 12
#: L2 norm of the full (all bands) transfer of an open vertex with ρ = 1:
#: ‖(1/π) max(0, cos θ)‖₂ = √(∫ cos²θ dω) / π = √(2π/3) / π = √(2/(3π)).
OPEN_NORM = math.sqrt(2.0 / (3.0 * math.pi))


def int_arg(value, name, lo, hi=None):
    """``value`` as an int in [lo, hi] (``hi`` None: no upper limit); TypeError or ValueError naming ``name``.

    >>> int_arg(3, "n", 1, 4)
    3
    """
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"{name} must be an integer, got {value!r}")
    if value < lo or (hi is not None and value > hi):
        rng = f"between {lo} and {hi}" if hi is not None else f">= {lo}"
        raise ValueError(f"{name} must be {rng}, got {value}")
    return int(value)


@dataclass
class Settings:
    """The checked settings of one bake (:func:`make_settings`); "auto" is resolved to the most it may use."""

    n_bands: int  # bands baked (AUTO_MAX_BANDS when auto)
    bands_auto: bool
    mode: str
    bounces: int
    samples: int  # per vertex (max when auto)
    samples_auto: bool
    sampler: str
    seed: int
    tol: float
    workers: int
    up: str
    bands_probe: bool = False  # the settings of bands_probe's own bake (never a user's)
    control_variate: bool = True  # subtract the direction set's known error on an open vertex (open_errors)
    visibility: int = 0  # visibility-map cells per side (prtbake.bake.vismap); 0: none


def visibility_arg(value) -> int:
    """``visibility`` ("off", "auto" or a resolution) as cells per side, 0 for off; TypeError / ValueError.

    >>> visibility_arg("auto") == AUTO_VISIBILITY_RES, visibility_arg("off"), visibility_arg(16)
    (True, 0, 16)
    """
    from ..visibility import MAX_RES, MIN_RES

    if value is None or value == "off":
        return 0
    if value == "auto":
        return AUTO_VISIBILITY_RES
    if isinstance(value, str):
        raise ValueError(f"visibility (--visibility) must be 'auto', 'off' or a resolution, got {value!r}")
    return int_arg(value, "visibility (--visibility)", MIN_RES, MAX_RES)


def make_settings(n_bands, mode, bounces, samples, sampler, seed, tol, workers, up,
                  control_variate: bool = True, visibility=DEFAULT_VISIBILITY) -> Settings:
    """Check :func:`prtbake.bake.bake`'s arguments (TypeError / ValueError naming the flag) into a :class:`Settings`."""
    if mode not in MODES:
        raise ValueError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
    bands_auto = n_bands == "auto"
    nb = AUTO_MAX_BANDS if bands_auto else int_arg(n_bands, "n_bands (--bands)", 1, MAX_BANDS)
    if bounces is None:
        bounces = DEFAULT_BOUNCES if mode == "interreflected" else 0
    bounces = int_arg(bounces, "bounces (--bounces)", 0, 64)
    if bounces and mode != "interreflected":
        raise ValueError(f"bounces (--bounces) needs mode interreflected, got mode {mode} with bounces {bounces}")
    samples_auto = samples == "auto"
    if samples_auto:
        s = AUTO_MAX_SAMPLES
    else:
        s = int_arg(samples, "samples (--samples)", 1, MAX_SAMPLES)
    if sampler not in SAMPLERS:
        raise ValueError(f"sampler (--sampler) must be one of {', '.join(SAMPLERS)}, got {sampler!r}")
    seed = int_arg(seed, "seed (--seed)", 0, 2**63 - 1)
    if isinstance(tol, bool) or not isinstance(tol, (int, float, np.floating)) or not math.isfinite(tol) \
            or not tol > 0:
        raise ValueError(f"tol (--tol) must be a positive number, got {tol!r}")
    workers = (os.cpu_count() or 1) if workers is None else int_arg(workers, "workers (--workers)", 1, 1024)
    if up not in UP_AXES:
        raise ValueError(f"up (--up) must be 'y' or 'z', got {up!r}")
    if mode == "glossy" and (bands_auto or samples_auto):
        raise ValueError("mode glossy bakes a fixed count of bands and samples: give --bands N and --samples S, "
                         "not 'auto'")
    if not isinstance(control_variate, (bool, np.bool_)):
        raise ValueError(f"control_variate must be True or False, got {control_variate!r}")
    vis = visibility_arg(visibility)
    if vis and mode == "unshadowed":
        raise ValueError("visibility (--visibility) needs a traced mode (shadowed or interreflected), "
                         "got mode unshadowed")
    return Settings(nb, bands_auto, mode, bounces, s, samples_auto, sampler, seed, float(tol), int(workers), up,
                    control_variate=bool(control_variate), visibility=vis)


def replicate_halves(st: Settings) -> bool:
    """n_bands="auto" at a fixed, even count ≥ 4: the direction set is two independent halves.

    (Not for the shadowed mode, which decides on
    :func:`prtbake.bake.auto_bands.bands_probe`'s own bake.)
    """
    return (st.bands_auto and not st.samples_auto and st.samples >= 4 and st.samples % 2 == 0
            and (st.mode != "shadowed" or st.bands_probe))


def uses_bands_probe(st: Settings) -> bool:
    """n_bands="auto" on the shadowed mode at a fixed count: the band choice traces a probe of its own."""
    return st.bands_auto and not st.samples_auto and st.mode == "shadowed"


def with_energy(st: Settings) -> bool:
    """n_bands="auto" on the shadowed transfer at a fixed count: also estimate each vertex's total energy.

    The unit-albedo transfer function f(ω) = V(ω) max(0, cos θ)/π has
    ‖f‖² = ∫ V cos²θ / π² dω = Σ_l ‖T_l‖² over *all* bands, and the same rays
    estimate it: with the sampling weight w = cos/(pdf π), (1/N) Σ V w cos/π.
    One more column of the projection (nothing else is traced) gives the
    energy beyond the baked bands as ‖f‖² − Σ_{l < n_max} ‖T_l‖², measured
    rather than extrapolated (:func:`prtbake.bake.auto_bands.band_errors`).
    """
    return st.bands_probe and replicate_halves(st)
