"""Named pixel ↔ direction conventions of probe files, and the permutations into the internal layouts.

Conventions (how files in the wild map pixels to directions)
------------------------------------------------------------
Each is defined in its source's own frame; the source's up axis is carried to
the world's up axis by a fixed cyclic change of axes (a proper rotation, never
a mirror): a y-up convention under ``--up z`` has (x, y, z) → (Y, Z, X)_world,
a z-up one under ``--up y`` has (x, y, z) → (Z, X, Y)_world.  With u = (c+½)/W
and v = (r+½)/H:

``"openexr"`` (default; y up)
    θ = πv, φ = 2πu, d = (sinφ sinθ, cosθ, −cosφ sinθ): Mitsuba 3's
    ``envmap`` ``uv_to_direction``; OpenEXR's ``LatLongMap::direction``
    (``ImfEnvmap.cpp``) is the same map with the first and last pixel centres
    on the seam (spacing 2π/(W−1)), within half a pixel of this one.  Centre +z,
    +x a quarter in, "seen from inside".  Internal column c holds the file's
    column (W/2 − 1 − c) mod W.
``"pbrt-v2"`` (z up)
    s = φ/2π, t = θ/π, d = (sinθ cosφ, sinθ sinφ, cosθ) (pbrt-v2's
    ``InfiniteAreaLight::Le``): the internal layout itself, "seen from outside".
``"debevec-latlong"`` (y up)
    u = (1 + atan2(x, −z)/π)/2, v = acos(y)/π (USC ICT's high-resolution
    probes page, as Probulator's ``cartesianToLatLongTexcoord`` quotes it):
    centre −z, "seen from inside"; ``openexr`` turned 180° about up.  Internal
    column c holds the file's column W − 1 − c (a mirror).
``"angular"``
    The angular layout (square images) of :mod:`prtbake.lighting.geometry`.

Whatever the convention, the image's top is the up axis, so **the SH-frame
directions, and so the coefficients, do not depend on ``up``**; ``up`` only
says which *world* axis that is (``frame="world"`` in :func:`probe_directions`).

The internal layouts themselves are :mod:`prtbake.lighting.geometry`'s.
"""

from __future__ import annotations

import numpy as np

from ..frames import check_up, from_sh_frame
from .geometry import angular_rows, check_layout, check_probe_size, latlong_directions, latlong_row_solid_angle

__all__ = ["CONVENTIONS", "DEFAULT_CONVENTION", "check_convention", "convention_layout", "convention_up",
           "column_permutation", "to_internal_layout", "from_internal_layout", "resolve_layout", "probe_directions"]

#: Named pixel ↔ direction conventions (see the module docstring).
CONVENTIONS = ("openexr", "pbrt-v2", "debevec-latlong", "angular")
#: The convention of a 2:1 image that does not declare one (OpenEXR envmap, Mitsuba, Blender, Poly Haven).
DEFAULT_CONVENTION = "openexr"
_CONVENTION_UP = {"openexr": "y", "pbrt-v2": "z", "debevec-latlong": "y", "angular": "y"}


def check_convention(convention) -> str:
    """Validate a convention name (one of :data:`CONVENTIONS`).

    >>> check_convention("openexr")
    'openexr'
    """
    if convention not in CONVENTIONS:
        raise ValueError(f"convention must be one of {', '.join(CONVENTIONS)}, got {convention!r}")
    return convention


def convention_layout(convention) -> str:
    """The internal layout a convention is read into: ``"angular"`` or ``"latlong"``.

    >>> convention_layout("openexr"), convention_layout("angular")
    ('latlong', 'angular')
    """
    return "angular" if check_convention(convention) == "angular" else "latlong"


def convention_up(convention) -> str:
    """The up axis of a convention's own frame (``"y"``, or ``"z"`` for pbrt-v2).

    >>> convention_up("pbrt-v2")
    'z'
    """
    return _CONVENTION_UP[check_convention(convention)]


def column_permutation(W: int, convention: str):
    """Index array p with internal[:, c] = image[:, p[c]] for a lat-long ``convention``, or None for the identity.

    Both permutations are involutions (p[p] = identity), so the same p also
    turns the internal layout back into the convention's.
    """
    c = np.arange(W)
    if convention == "openexr":
        # internal φ' = 2π(c+½)/W must equal π − φ of the file's column k: k = W/2 − 1 − c (mod W)
        return (W // 2 - 1 - c) % W
    if convention == "debevec-latlong":
        return W - 1 - c  # φ' = 2π − φ: a mirror
    return None


def to_internal_layout(image, convention: str) -> np.ndarray:
    """An image in ``convention``'s mapping, turned into the internal layout (an exact permutation).

    Lat-long conventions need a 2:1 image, ``"angular"`` a square one.  The
    result is a new array for the permuting conventions and ``image`` itself
    for ``"pbrt-v2"`` and ``"angular"``.

    >>> img = np.arange(8.0).reshape(2, 4)
    >>> to_internal_layout(img, "openexr")[0].tolist()
    [1.0, 0.0, 3.0, 2.0]
    """
    a = np.asarray(image)
    layout = convention_layout(convention)
    if a.ndim < 2:
        raise ValueError(f"image must have shape (H, W) or (H, W, C), got {a.shape}")
    check_probe_size(a.shape[0], a.shape[1], layout)
    p = column_permutation(a.shape[1], convention)
    return a if p is None else a[:, p]


def from_internal_layout(image, convention: str) -> np.ndarray:
    """The inverse of :func:`to_internal_layout`: an internal-layout image in ``convention``'s mapping.

    >>> img = np.arange(8.0).reshape(2, 4)
    >>> bool((from_internal_layout(to_internal_layout(img, "openexr"), "openexr") == img).all())
    True
    """
    return to_internal_layout(image, convention)  # every permutation is its own inverse


def resolve_layout(layout, convention):
    """(layout, convention or None) from the two optional arguments, checked against each other."""
    if convention is None:
        return check_layout("latlong" if layout is None else layout), None
    implied = convention_layout(convention)
    if layout is not None and check_layout(layout) != implied:
        raise ValueError(f"layout {layout!r} does not fit convention {convention!r} (a {implied} convention)")
    return implied, convention


def probe_directions(H, W, layout: str | None = None, up: str = "y", *, frame: str = "sh",
                     convention: str | None = None):
    """Direction and solid angle of every pixel of an H × W probe.

    Parameters
    ----------
    H, W : int
        Image height and width (lat-long: W = 2H; angular: W = H).
    layout : {"latlong", "angular"}, optional
        The internal layout (default ``"latlong"``, or the convention's).
    up : {"y", "z"}
        The world's up axis.  It does not change the SH-frame directions (the
        image's top is the up axis in every layout and convention, so the
        coefficients do not depend on it); it is used for ``frame="world"``.
    frame : {"sh", "world"}
        Return directions in the SH frame (default) or the world frame.
    convention : str, optional
        The pixels of an image in this convention's own mapping (one of
        :data:`CONVENTIONS`) instead of the internal layout's.

    Returns
    -------
    dirs : (H, W, 3) float64
        Unit direction each pixel centre looks along.  Angular-map pixels
        outside the disc get the direction of the rim (+z of the probe frame).
    solid_angle : (H, W) float64
        Steradians per pixel.  Lat-long: exact, sums to 4π to rounding.
        Angular: the Jacobian π sin(πρ)/ρ × pixel area at the pixel centre,
        0 outside the disc; sums to 4π within 2e-6 (relative) from 64 × 64 on
        (measured: 2.2e-6 at 64², 3.1e-7 at 256², 5e-9 at 1024²).

    >>> d, w = probe_directions(4, 8)
    >>> d.shape, w.shape, bool(abs(w.sum() - 4 * np.pi) < 1e-12)
    ((4, 8, 3), (4, 8), True)
    """
    layout, convention = resolve_layout(layout, convention)
    up = check_up(up)
    if frame not in ("sh", "world"):
        raise ValueError(f"frame must be 'sh' or 'world', got {frame!r}")
    H, W = check_probe_size(H, W, layout)
    if layout == "latlong":
        dirs = latlong_directions(H, W)
        w = np.repeat(latlong_row_solid_angle(H, W)[:, None], W, axis=1)
        perm = column_permutation(W, convention) if convention is not None else None
        if perm is not None:  # the file's column k is internal column perm[k] (an involution)
            dirs = dirs[:, perm]
    else:
        dirs, w = angular_rows(0, H, H, W)
    if frame == "world":
        dirs = from_sh_frame(dirs, up)
    return dirs, w
