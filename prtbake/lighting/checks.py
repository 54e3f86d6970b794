"""Argument checks shared by the lighting modules: colours, directions, angles, images (band counts: :mod:`prtbake.validate`).

Each raises the TypeError or ValueError a Python caller expects, with a
one-line message naming the argument.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["check_image", "check_probe_array", "check_rgb", "check_direction", "check_angle"]


def check_image(image, name="image") -> np.ndarray:
    """(H, W) or (H, W, C) finite float array, returned as float64."""
    a = check_probe_array(image, name)
    bad = ~np.isfinite(a)
    if bad.any():
        r, c = np.argwhere(bad)[0][:2]
        raise ValueError(f"{name} has {int(bad.sum())} NaN or Inf values (first at row {r}, column {c})")
    return a.astype(np.float64, copy=False)


def check_probe_array(image, name="image") -> np.ndarray:
    """(H, W) or (H, W, C) float array, validated without copying (finiteness is the caller's)."""
    a = np.asarray(image)
    if a.dtype.kind != "f":
        raise TypeError(f"{name} must be a float array (half, float32 or float64), got dtype {a.dtype}")
    if a.ndim not in (2, 3) or a.shape[0] < 1 or a.shape[1] < 1 or (a.ndim == 3 and a.shape[2] < 1):
        raise ValueError(f"{name} must have shape (H, W) or (H, W, C), got {a.shape}")
    return a


def check_rgb(rgb, name="rgb") -> np.ndarray:
    """Scalar (grey) or (3,) finite non-negative linear RGB, as (3,) float64."""
    a = np.asarray(rgb, dtype=np.float64)
    if a.ndim == 0:
        a = np.full(3, float(a))
    if a.shape != (3,):
        raise ValueError(f"{name} must be a scalar or 3 values (linear RGB), got shape {a.shape}")
    if not np.isfinite(a).all() or (a < 0).any():
        raise ValueError(f"{name} must be finite and >= 0, got {a.tolist()}")
    return a


def check_direction(d, name="direction") -> np.ndarray:
    """(3,) finite non-zero vector, normalised (it need not be unit on input)."""
    a = np.asarray(d, dtype=np.float64)
    if a.shape != (3,):
        raise ValueError(f"{name} must be a 3-vector, got shape {a.shape}")
    n = float(np.linalg.norm(a))
    if not np.isfinite(a).all() or n == 0.0:
        raise ValueError(f"{name} must be a finite non-zero vector, got {a.tolist()}")
    return a / n


def check_angle(x, name, hi=math.pi) -> float:
    """``x`` as a float angle in (0, ``hi``] radians; ValueError naming ``name`` otherwise."""
    v = float(x)
    if not (0.0 < v <= hi):
        raise ValueError(f"{name} must be in (0, {hi:.6g}] radians, got {x}")
    return v
