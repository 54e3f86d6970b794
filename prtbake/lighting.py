"""Light probes (HDR environment maps) and analytic lights, as SH coefficients.

Everything here returns lighting in the **SH frame** of
``docs/conventions.md``: coefficient arrays ``(c, 3)`` (c = n_bands², linear
RGB radiance) with the real, Condon–Shortley-free basis of :mod:`prtbake.sh`.

Internal probe layouts (pinned by ``docs/probe-mapping.png`` and ``docs/probes.md``)
--------------------------------------------------------------------------------------
Every probe is turned into one of two layouts when it is read (an exact pixel
permutation, see "Conventions" below), so everything downstream — projection,
the render background, the viewer, the ground truth — has one code path.

``"latlong"`` (2:1)
    Row 0 is the top edge.  Pixel (r, c) of an H × W image is centred on
    θ = π(r+½)/H, φ = 2π(c+½)/W, direction (sinθ cosφ, sinθ sinφ, cosθ) in the
    SH frame (appendix B.2; pbrt-v2's layout).  Row r covers the exact solid
    angle (2π/W)(cos θ_r − cos θ_{r+1}), θ_r = πr/H.
``"angular"`` (square; Debevec's angular map / "light probe" layout)
    With u = 2(c+½)/W − 1 (right +), v = 1 − 2(r+½)/H (up +), ρ = √(u²+v²)
    and α = πρ, the pixel looks along d = (−u sinα/ρ, v sinα/ρ, −cosα) in the
    probe's own frame (x, y = up, z): the centre looks forward (−z), the rim
    backward (+z).  That is Debevec's "rotate (0,0,−1) by φ = πρ about y (up),
    then by θ = atan2(v, u) about −z (forward)".  A pixel covers
    ``(2/W)(2/H) · π sin(πρ)/ρ`` steradians (the Jacobian of the map at the
    pixel centre; 0 outside the disc ρ < 1).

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
    The angular layout above (square images).

Whatever the convention, the image's top is the up axis, so **the SH-frame
directions, and so the coefficients, do not depend on ``up``**; ``up`` only
says which *world* axis that is (``frame="world"`` in :func:`probe_directions`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import sh
from .errors import PrtbakeError
from .frames import P_Y_UP, UP_AXES, from_sh_frame, to_sh_frame
from .frames import check_up as _check_up
from .io import atomic_output

__all__ = [
    "LAYOUTS",
    "CONVENTIONS",
    "DEFAULT_CONVENTION",
    "ProbeImage",
    "convention_layout",
    "convention_up",
    "to_internal_layout",
    "from_internal_layout",
    "read_probe",
    "UP_AXES",
    "P_Y_UP",
    "to_sh_frame",
    "from_sh_frame",
    "check_convention",
    "load_probe",
    "write_probe",
    "check_probe_size",
    "probe_directions",
    "project_probe",
    "reconstruct_probe",
    "constant_light",
    "directional_light",
    "directional_normalisation",
    "cone_light",
    "cap_zonal",
    "sun_and_sky",
    "procedural_sky",
    "studio_light",
    "procedural_studio",
    "DEFAULT_SUN",
    "STUDIO_SOFTBOXES",
]

LAYOUTS = ("latlong", "angular")

#: Named pixel ↔ direction conventions (see the module docstring).
CONVENTIONS = ("openexr", "pbrt-v2", "debevec-latlong", "angular")
#: The convention of a 2:1 image that does not declare one (OpenEXR envmap, Mitsuba, Blender, Poly Haven).
DEFAULT_CONVENTION = "openexr"
_CONVENTION_UP = {"openexr": "y", "pbrt-v2": "z", "debevec-latlong": "y", "angular": "y"}


#: Largest finite half-float value (OpenEXR HALF): writing more overflows to Inf.
HALF_MAX = 65504.0

_EXR_MAGIC = b"\x76\x2f\x31\x01"
_RADIANCE_MAGIC = b"#?"


# ----------------------------------------------------------------------------
# validation helpers
# ----------------------------------------------------------------------------
def _check_layout(layout) -> str:
    if layout not in LAYOUTS:
        raise ValueError(f"layout must be one of {LAYOUTS}, got {layout!r}")
    return layout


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


def _column_permutation(W: int, convention: str):
    """Index array p with internal[:, c] = image[:, p[c]], or None for the identity.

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
    p = _column_permutation(a.shape[1], convention)
    return a if p is None else a[:, p]


def from_internal_layout(image, convention: str) -> np.ndarray:
    """The inverse of :func:`to_internal_layout`: an internal-layout image in ``convention``'s mapping.

    >>> img = np.arange(8.0).reshape(2, 4)
    >>> bool((from_internal_layout(to_internal_layout(img, "openexr"), "openexr") == img).all())
    True
    """
    return to_internal_layout(image, convention)  # every permutation is its own inverse


def _check_bands(n_bands) -> int:
    sh.n_coeffs(n_bands)  # TypeError / ValueError naming n_bands
    return int(n_bands)


def check_probe_size(H, W, layout):
    """Validate an H × W probe size for ``layout`` (lat-long 2:1, angular square); returns (H, W).

    >>> check_probe_size(256, 512, "latlong")
    (256, 512)
    """
    for name, v in (("H", H), ("W", W)):
        if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)):
            raise TypeError(f"{name} must be an integer, got {type(v).__name__}")
        if v < 1:
            raise ValueError(f"{name} must be >= 1, got {v}")
    H, W = int(H), int(W)
    if layout == "latlong" and W != 2 * H:
        raise ValueError(
            f"a lat-long probe must be 2:1 (width = 2 x height), got {W}x{H}; "
            "a square image is probably an angular map (layout 'angular')"
        )
    if layout == "angular" and W != H:
        raise ValueError(
            f"an angular-map probe must be square, got {W}x{H}; "
            "a 2:1 image is probably lat-long (layout 'latlong')"
        )
    return H, W


def _check_image(image, name="image") -> np.ndarray:
    """(H, W) or (H, W, C) finite float array, returned as float64."""
    a = _check_probe_array(image, name)
    bad = ~np.isfinite(a)
    if bad.any():
        r, c = np.argwhere(bad)[0][:2]
        raise ValueError(f"{name} has {int(bad.sum())} NaN or Inf values (first at row {r}, column {c})")
    return a.astype(np.float64, copy=False)


def _check_probe_array(image, name="image") -> np.ndarray:
    """(H, W) or (H, W, C) float array, validated without copying (finiteness is the caller's)."""
    a = np.asarray(image)
    if a.dtype.kind != "f":
        raise TypeError(f"{name} must be a float array (half, float32 or float64), got dtype {a.dtype}")
    if a.ndim not in (2, 3) or a.shape[0] < 1 or a.shape[1] < 1 or (a.ndim == 3 and a.shape[2] < 1):
        raise ValueError(f"{name} must have shape (H, W) or (H, W, C), got {a.shape}")
    return a


def _rgb(rgb, name="rgb") -> np.ndarray:
    """Scalar (grey) or (3,) finite non-negative linear RGB, as (3,) float64."""
    a = np.asarray(rgb, dtype=np.float64)
    if a.ndim == 0:
        a = np.full(3, float(a))
    if a.shape != (3,):
        raise ValueError(f"{name} must be a scalar or 3 values (linear RGB), got shape {a.shape}")
    if not np.isfinite(a).all() or (a < 0).any():
        raise ValueError(f"{name} must be finite and >= 0, got {a.tolist()}")
    return a


def _direction(d, name="direction") -> np.ndarray:
    """(3,) finite non-zero vector, normalised (it need not be unit on input)."""
    a = np.asarray(d, dtype=np.float64)
    if a.shape != (3,):
        raise ValueError(f"{name} must be a 3-vector, got shape {a.shape}")
    n = float(np.linalg.norm(a))
    if not np.isfinite(a).all() or n == 0.0:
        raise ValueError(f"{name} must be a finite non-zero vector, got {a.tolist()}")
    return a / n


def _angle(x, name, hi=math.pi) -> float:
    v = float(x)
    if not (0.0 < v <= hi):
        raise ValueError(f"{name} must be in (0, {hi:.6g}] radians, got {x}")
    return v


# ----------------------------------------------------------------------------
# frames
# ----------------------------------------------------------------------------
# ----------------------------------------------------------------------------
# reading and writing probe files
# ----------------------------------------------------------------------------
@dataclass(frozen=True)
class ProbeImage:
    """A probe file read into the internal layout (:func:`read_probe`).

    Attributes
    ----------
    image : (H, W, 3) float32
        Linear radiance in the internal layout of ``layout``.
    convention : str
        The convention the file was read in (one of :data:`CONVENTIONS`).
    layout : {"latlong", "angular"}
    how : str
        Why that convention: ``"--probe-convention"`` (asked for),
        ``"EXR envmap header"`` (declared by the file), ``"default"`` (2:1,
        nothing declared) or ``"square image"`` (angular, nothing declared).
    declared : str or None
        The convention the file's header declares, if any (even when
        overridden).
    """

    image: np.ndarray
    convention: str
    layout: str
    how: str
    declared: str | None = None

    def summary(self) -> str:
        """One phrase for logs: the convention and why it was used."""
        text = f"convention {self.convention} ({self.how})"
        if self.declared is not None and self.declared != self.convention:
            text += f"; the file declares {self.declared}"
        return text


def read_probe(path, *, convention: str | None = None, flip: bool = False,
               negative: str = "error") -> ProbeImage:
    """Read an HDR light probe into the internal layout, in its (declared or given) convention.

    Parameters
    ----------
    path : str or Path
        An OpenEXR file (half or float; scanline or tiled, of a tiled
        mip-/rip-mapped file the full-resolution level 0; channels R, G, B
        [A ignored] or a single luminance channel Y, replicated to grey), or a
        Radiance ``.hdr`` (RGBE) file (:mod:`prtbake.radiance`).  The format is
        told by the file's magic bytes, not its name.  Of a multi-part EXR the
        first part with colour channels is read; the data window is the image.
    convention : str, optional
        One of :data:`CONVENTIONS`.  None (default): an EXR's ``envmap``
        attribute if it has one (``latlong`` is ``"openexr"``; a cube map is
        refused), else ``"angular"`` for a square image and
        :data:`DEFAULT_CONVENTION` for any other.
    flip : bool
        Mirror the internal layout's columns (left–right) after the
        conversion: for a probe mirrored by the tool that made it.
    negative : {"error", "clamp"}
        Negative radiance is not physical: ``"error"`` (default) raises
        ValueError naming how many pixels and the minimum; ``"clamp"`` sets
        them to 0.

    Raises
    ------
    FileNotFoundError
        No such file.
    PrtbakeError
        Not a readable EXR / Radiance file, an unsupported channel set (no
        R, G, B or Y; sub-sampled or UINT channels), a cube-map EXR.
    ValueError
        NaN or Inf values (always an error), negative values with
        ``negative="error"``, an unknown convention, an image whose shape does
        not fit the convention (lat-long 2:1, angular square).
    """
    if negative not in ("error", "clamp"):
        raise ValueError(f"negative must be 'error' or 'clamp', got {negative!r}")
    if convention is not None:
        check_convention(convention)
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"probe file not found: {p}")
    with open(p, "rb") as fh:
        magic = fh.read(4)
    declared = None
    if magic == _EXR_MAGIC:
        img, declared = _read_exr(p)
    elif magic[:2] == _RADIANCE_MAGIC:
        img = _read_radiance(p)
    else:
        raise PrtbakeError(f"{p}: not an OpenEXR or Radiance .hdr file (unrecognised magic bytes {magic!r})")
    n_bad, n_neg, first_bad = _scan_pixels(img)
    if n_bad:
        r, c = first_bad
        raise ValueError(f"{p}: {n_bad} pixels are NaN or Inf (first at row {r}, column {c})")
    if n_neg:
        if negative == "error":
            raise ValueError(
                f"{p}: {n_neg} pixels have negative values (min {float(img.min()):.6g}); "
                "use negative='clamp' (CLI --clamp-negative) to set them to 0"
            )
        np.maximum(img, 0.0, out=img)
    if convention is not None:
        how = "--probe-convention"
    elif declared is not None:
        convention, how = declared, "EXR envmap header"
    elif img.shape[0] == img.shape[1]:
        convention, how = "angular", "square image"
    else:
        convention, how = DEFAULT_CONVENTION, "default"
    try:
        out = to_internal_layout(img, convention)
    except ValueError as exc:
        raise ValueError(f"{p}: {exc} (convention {convention}, {how})") from None
    if flip:
        out = out[:, ::-1]
    return ProbeImage(np.ascontiguousarray(out, dtype=np.float32), convention, convention_layout(convention),
                      how, declared)


def load_probe(path, flip: bool = False, *, convention: str | None = None, negative: str = "error") -> np.ndarray:
    """Read an HDR light probe as a linear RGB ``(H, W, 3) float32`` image in the internal layout.

    :func:`read_probe`'s ``.image``: the file is read in ``convention`` (None:
    the one its header declares, else ``"angular"`` for a square image and
    ``"openexr"`` for any other) and permuted into the internal layout, so
    :func:`project_probe` (with its default ``convention=None``) and every
    other consumer take it as it is.  See :func:`read_probe` for the formats,
    ``flip``, ``negative`` and the errors.
    """
    return read_probe(path, convention=convention, flip=flip, negative=negative).image


def _scan_pixels(img: np.ndarray, rows_per_block: int = 256):
    """(pixels with NaN/Inf, pixels with a negative value, (row, col) of the first bad one).

    Row blocks, so the boolean temporaries stay a small fraction of the image.
    """
    n_bad = n_neg = 0
    first = None
    for r0 in range(0, img.shape[0], rows_per_block):
        b = img[r0:r0 + rows_per_block]
        bad = ~np.isfinite(b).all(axis=-1)
        if bad.any():
            if first is None:
                r, c = np.argwhere(bad)[0]
                first = (int(r) + r0, int(c))
            n_bad += int(bad.sum())
        n_neg += int((b < 0).any(axis=-1).sum())
    return n_bad, n_neg, first


def _read_exr(p: Path):
    """((H, W, 3) float32, declared convention or None) of an OpenEXR file."""
    import OpenEXR

    try:
        try:
            f = OpenEXR.File(str(p), separate_channels=True)
        except TypeError:  # an OpenEXR 3.x binding without separate_channels
            f = OpenEXR.File(str(p))
        parts = list(f.parts)
    except RuntimeError as exc:
        raise PrtbakeError(f"{p}: cannot read OpenEXR file ({str(exc).splitlines()[0]})") from exc
    if not parts:
        raise PrtbakeError(f"{p}: the OpenEXR file has no image parts")
    errors = []
    for part in parts:
        try:
            img = _rgb_from_channels(part.channels)
        except PrtbakeError as exc:
            errors.append(str(exc))
            continue
        return img, _declared_convention(part.header, p)
    raise PrtbakeError(f"{p}: {errors[0]}")


def _declared_convention(header, p):
    """The convention an EXR header's ``envmap`` attribute declares (None if it has none)."""
    import OpenEXR

    env = header.get("envmap") if hasattr(header, "get") else None
    if env is None:
        return None
    if env == OpenEXR.ENVMAP_LATLONG:
        return "openexr"
    if env == OpenEXR.ENVMAP_CUBE:
        raise PrtbakeError(f"{p}: the EXR is a cube-map environment (envmap = cube); only lat-long and "
                           "angular probes are supported (convert it to lat-long first)")
    raise PrtbakeError(f"{p}: unknown EXR envmap attribute {env!r}")


def _rgb_from_channels(channels) -> np.ndarray:
    """(H, W, 3) float32 from an OpenEXR channel dict (name → Channel or array).

    Accepts the separate-channel form (``R``, ``G``, ``B`` [, ``A``] or ``Y``)
    and the combined form the OpenEXR 3.x binding returns by default
    (``RGB`` (H, W, 3) or ``RGBA`` (H, W, 4)).
    """
    arrays, sampling = {}, {}
    for name, ch in channels.items():
        px = getattr(ch, "pixels", ch)
        arrays[name] = np.asarray(px)
        sampling[name] = (getattr(ch, "xSampling", 1), getattr(ch, "ySampling", 1))
    names = sorted(arrays)

    def check(name):
        a = arrays[name]
        if a.dtype.kind != "f":
            raise PrtbakeError(f"channel {name} has pixel type {a.dtype} (UINT); a probe needs HALF or FLOAT")
        if sampling[name] != (1, 1):
            raise PrtbakeError(f"channel {name} is sub-sampled {sampling[name]}; luminance/chroma "
                               "images are not supported (convert to RGB)")
        return a.astype(np.float32)

    for combo in ("RGB", "RGBA"):
        if combo in arrays and arrays[combo].ndim == 3 and arrays[combo].shape[2] == len(combo):
            return check(combo)[..., :3]
    if {"R", "G", "B"} <= set(arrays):
        shapes = {arrays[c].shape for c in "RGB"}
        if len(shapes) != 1 or len(next(iter(shapes))) != 2:
            raise PrtbakeError(f"channels R, G, B have different or non-2-D shapes {sorted(shapes)}")
        return np.stack([check(c) for c in "RGB"], axis=-1)
    if "Y" in arrays and not ({"RY", "BY"} & set(arrays)) and arrays["Y"].ndim == 2:
        y = check("Y")
        return np.stack([y, y, y], axis=-1)
    if {"RY", "BY"} & set(arrays):
        raise PrtbakeError("luminance/chroma (Y, RY, BY) images are not supported; convert the probe to RGB")
    missing = [c for c in "RGB" if c not in arrays]
    raise PrtbakeError(f"missing colour channel(s) {', '.join(missing)}: the file has channels "
                       f"{', '.join(names) or '(none)'}; a probe needs R, G, B (or Y) at the top level")


def _read_radiance(p: Path) -> np.ndarray:
    from .radiance import read_hdr

    return read_hdr(p)


def write_probe(path, image, *, dtype: str = "half", convention: str | None = None) -> None:
    """Write a linear RGB probe ``(H, W, 3)`` in the internal layout as a scanline, ZIP-compressed OpenEXR.

    Parameters
    ----------
    path : str or Path
        Destination; written atomically (:func:`prtbake.io.atomic_output`):
        on any failure the destination is left as it was.
    image : (H, W, 3) float
        Finite values in the internal layout (negative values are allowed:
        band-limited reconstructions ring below zero).
    dtype : {"half", "float"}
        Pixel type.  ``"half"`` raises ValueError if a value exceeds the half
        range (|x| > 65504) instead of writing Inf.
    convention : str, optional
        The mapping the file is written in (:func:`from_internal_layout`).
        None: ``"openexr"`` for a 2:1 image, ``"angular"`` for a square one.
        An ``"openexr"`` file carries the ``envmap = latlong`` header
        attribute, so :func:`load_probe` (and any OpenEXR-aware tool) reads it
        back as the same lighting; ``"pbrt-v2"`` writes the pixels as given,
        with no attribute.
    """
    import OpenEXR

    a = _check_image(image)
    if a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"image must have shape (H, W, 3), got {a.shape}")
    if convention is None:
        H, W = a.shape[:2]
        if W not in (H, 2 * H):
            raise ValueError(f"a probe image is 2:1 (lat-long) or square (angular), got {W}x{H}; "
                             "pass convention='pbrt-v2' to write other shapes as they are")
        convention = "angular" if W == H else "openexr"
    check_convention(convention)
    if convention != "pbrt-v2":
        a = from_internal_layout(a, convention)
    if dtype == "half":
        big = float(np.abs(a).max())
        if big > HALF_MAX:
            raise ValueError(f"image has values up to {big:.6g}, beyond the half-float range "
                             f"({HALF_MAX:g}); use dtype='float'")
        np_dtype = np.float16
    elif dtype == "float":
        np_dtype = np.float32
    else:
        raise ValueError(f"dtype must be 'half' or 'float', got {dtype!r}")
    channels = {c: np.ascontiguousarray(a[..., k].astype(np_dtype)) for k, c in enumerate("RGB")}
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    if convention == "openexr":
        header["envmap"] = OpenEXR.ENVMAP_LATLONG
    with atomic_output(path) as tmp:
        try:
            OpenEXR.File(header, channels).write(str(tmp))
        except RuntimeError as exc:
            raise PrtbakeError(f"{path}: cannot write OpenEXR file ({str(exc).splitlines()[0]})") from exc


# ----------------------------------------------------------------------------
# pixel ↔ direction mapping
# ----------------------------------------------------------------------------
def _latlong_theta_edges(H: int) -> np.ndarray:
    return np.pi * np.arange(H + 1) / H


def _latlong_row_weights(H: int, W: int) -> np.ndarray:
    """(H,) exact solid angle of one pixel in each row: (2π/W)(cos θ_r − cos θ_{r+1})."""
    t = _latlong_theta_edges(H)
    # cos a − cos b = 2 sin((a+b)/2) sin((b−a)/2): no cancellation near the poles.
    return (2 * np.pi / W) * 2 * np.sin(0.5 * (t[:-1] + t[1:])) * np.sin(0.5 * (t[1:] - t[:-1]))


def _resolve_layout(layout, convention):
    """(layout, convention or None) from the two optional arguments, checked against each other."""
    if convention is None:
        return _check_layout("latlong" if layout is None else layout), None
    implied = convention_layout(convention)
    if layout is not None and _check_layout(layout) != implied:
        raise ValueError(f"layout {layout!r} does not fit convention {convention!r} (a {implied} convention)")
    return implied, convention


def _angular_rows(r0: int, r1: int, H: int, W: int):
    """Directions (SH frame) and solid angles of rows r0..r1 of an H × W angular map."""
    u = 2 * (np.arange(W) + 0.5) / W - 1
    v = 1 - 2 * (np.arange(r0, r1) + 0.5) / H
    u, v = np.meshgrid(u, v)
    rho = np.hypot(u, v)
    inside = rho < 1.0
    alpha = np.pi * np.minimum(rho, 1.0)
    s = np.where(rho > 0, np.sin(alpha) / np.where(rho > 0, rho, 1.0), 0.0)
    probe = np.stack([-u * s, v * s, -np.cos(alpha)], axis=-1)
    probe /= np.linalg.norm(probe, axis=-1, keepdims=True)
    # the probe frame (y up) to the SH frame, d_sh = P d_probe, so its up axis is the SH pole
    dirs = probe @ P_Y_UP.T
    # dΩ = sin α dα dθ = π sin(πρ)/ρ du dv  (ρ dρ dθ = du dv); np.sinc(x) = sin(πx)/(πx).
    w = np.where(inside, np.pi**2 * np.sinc(rho), 0.0) * (2.0 / W) * (2.0 / H)
    return dirs, w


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
    layout, convention = _resolve_layout(layout, convention)
    up = _check_up(up)
    if frame not in ("sh", "world"):
        raise ValueError(f"frame must be 'sh' or 'world', got {frame!r}")
    H, W = check_probe_size(H, W, layout)
    if layout == "latlong":
        theta = np.pi * (np.arange(H) + 0.5) / H
        phi = 2 * np.pi * (np.arange(W) + 0.5) / W
        st, ct = np.sin(theta)[:, None], np.cos(theta)[:, None]
        dirs = np.stack(np.broadcast_arrays(st * np.cos(phi), st * np.sin(phi), ct), axis=-1)
        w = np.repeat(_latlong_row_weights(H, W)[:, None], W, axis=1)
        perm = _column_permutation(W, convention) if convention is not None else None
        if perm is not None:  # the file's column k is internal column perm[k] (an involution)
            dirs = dirs[:, perm]
    else:
        dirs, w = _angular_rows(0, H, H, W)
    if frame == "world":
        dirs = from_sh_frame(dirs, up)
    return dirs, w


# ----------------------------------------------------------------------------
# projection and reconstruction
# ----------------------------------------------------------------------------
def _theta_part(theta: np.ndarray, n: int) -> np.ndarray:
    """(len(theta), n²): y_l^m at (θ, φ = 0) with |m|, i.e. the θ factor of y_l^m.

    y_l^m(θ, φ) = Θ_l^{|m|}(θ) · {cos mφ (m > 0), 1 (m = 0), sin |m|φ (m < 0)}  (B.3).
    """
    d = np.stack([np.sin(theta), np.zeros_like(theta), np.cos(theta)], axis=-1)
    y0 = sh.eval_sh(d, n)
    l = sh.band_of_each(n)
    m = np.arange(n * n) - l * (l + 1)
    return y0[:, l * (l + 1) + np.abs(m)]


def _phi_part(W: int, n: int):
    """(W, 2n−1) trig factors for m = −(n−1)…n−1, and each coefficient's column."""
    phi = 2 * np.pi * (np.arange(W) + 0.5) / W
    ms = np.arange(-(n - 1), n)
    T = np.where(ms > 0, np.cos(ms * phi[:, None]), np.where(ms < 0, np.sin(-ms * phi[:, None]), 1.0))
    l = sh.band_of_each(n)
    col = (np.arange(n * n) - l * (l + 1)) + (n - 1)
    return T, col


#: Values of a probe converted to float64 at a time by :func:`project_probe`
#: (whole rows, at least one): 2²⁰ values, 8 MiB, so the working set is a
#: fixed few MiB instead of a full-size float64 copy of a large probe.
_BLOCK_VALUES = 1 << 20


def _float64_block(a: np.ndarray, r0: int, r1: int, name="image") -> np.ndarray:
    """Rows r0..r1 of ``a`` as float64 (H', W, C), raising on NaN/Inf with the first bad pixel."""
    b = np.asarray(a[r0:r1], dtype=np.float64)
    if not np.isfinite(b).all():
        bad = ~np.isfinite(b)
        r, c = np.argwhere(bad)[0][:2]
        raise ValueError(f"{name} has NaN or Inf values (first at row {r + r0}, column {c})")
    return b


def project_probe(image, n_bands: int, layout: str | None = None, up: str = "y", window=None, *,
                  convention: str | None = None, window_width: float | None = None,
                  window_alpha: float = 0.0) -> np.ndarray:
    """SH coefficients of a probe image, with exact per-pixel solid angles (B.10).

    Parameters
    ----------
    image : (H, W, C) or (H, W) float
        Linear radiance, finite (negative values are allowed here).
    n_bands : int
    layout : {"latlong", "angular"}, optional
        The internal layout of ``image`` (default ``"latlong"``), checked
        against the aspect ratio (2:1 or square).  :func:`load_probe` returns
        images in the internal layout, so they need neither this nor
        ``convention``.
    up : {"y", "z"}
        Does not change the result (see :func:`probe_directions`); validated.
    window : None or str
        A per-band window from :func:`prtbake.sh.window` applied after the
        projection (``"hanning"``, ``"lanczos"``, ``"gaussian"``,
        ``"nonnegative"``; None or ``"none"`` for none), with
        ``window_width`` / ``window_alpha`` passed on.
    convention : str, optional
        ``image`` is in this convention's own mapping (one of
        :data:`CONVENTIONS`), not the internal layout: e.g. an array read by
        another library from a Poly Haven file is ``"openexr"``.  The
        convention's column permutation is applied to the Fourier factors,
        not to the image (no copy).

    Returns
    -------
    (n_bands², C) or (n_bands²,) float64, in the SH frame.

    Notes
    -----
    Lat-long images are projected separably: a Fourier sum over each row
    (exact for any band on the uniform φ grid) times the θ factor of y_l^m per
    row, weighted by the row's exact solid angle — O(H W n) instead of the
    O(H W n²) of evaluating every basis function at every pixel.  The pixel
    grid is not an exact quadrature in θ (a midpoint rule in cos θ with exact
    cell measures): a band-limited image sampled at pixel centres comes back
    with an O(1/H²) error (≤ 1e-3 relative at 512 × 256 for smooth lights).
    Angular maps are projected directly (:func:`prtbake.sh.project`) over the
    pixels inside the disc.  Both stream blocks of rows (about 2²⁰ values at
    a time converted to float64), so a large float32 probe is never copied
    whole.
    """
    a = _check_probe_array(image)
    n = _check_bands(n_bands)
    layout, convention = _resolve_layout(layout, convention)
    _check_up(up)
    H, W = check_probe_size(a.shape[0], a.shape[1], layout)
    grey = a.ndim == 2
    if grey:
        a = a[..., None]
    C = a.shape[2]
    rows = max(1, _BLOCK_VALUES // (W * C))
    coeffs = np.zeros((n * n, C))
    if layout == "latlong":
        theta = np.pi * (np.arange(H) + 0.5) / H
        wt = _theta_part(theta, n) * _latlong_row_weights(H, W)[:, None]  # (H, c)
        T, col = _phi_part(W, n)
        perm = _column_permutation(W, convention) if convention is not None else None
        if perm is not None:  # image column k is internal column perm[k]
            T = T[perm]
        for r0 in range(0, H, rows):
            b = _float64_block(a, r0, r0 + rows)
            F = np.matmul(b.transpose(0, 2, 1), T)  # (h, C, 2n−1): row Fourier sums
            coeffs += np.einsum("hi,hki->ik", wt[r0:r0 + rows], F[:, :, col])
    else:
        for r0 in range(0, H, rows):
            r1 = min(H, r0 + rows)
            b = _float64_block(a, r0, r1)
            dirs, w = _angular_rows(r0, r1, H, W)
            inside = w > 0
            if inside.any():
                coeffs += sh.project(dirs[inside], b[inside], w[inside], n)
    if window is not None and window != "none":
        coeffs = sh.window(coeffs, window, width=window_width, alpha=window_alpha)
    return coeffs[:, 0] if grey else coeffs


def reconstruct_probe(coeffs, H, W, layout: str = "latlong", up: str = "y") -> np.ndarray:
    """Band-limited probe image: the expansion evaluated at every pixel centre.

    Parameters
    ----------
    coeffs : (c,) or (c, C) float, SH frame.
    H, W : int  (lat-long: W = 2H; angular: W = H)
    layout : {"latlong", "angular"}
    up : {"y", "z"}
        Does not change the image (see :func:`probe_directions`); validated.

    Returns
    -------
    (H, W) or (H, W, C) float64.  Angular-map pixels outside the disc are 0.
    Lat-long images are evaluated separably (per-row θ factor × per-column
    Fourier factor).
    """
    f = np.asarray(coeffs, dtype=np.float64)
    if f.ndim not in (1, 2):
        raise ValueError(f"coeffs must have shape (c,) or (c, C), got {f.shape}")
    if not np.isfinite(f).all():
        raise ValueError("coeffs must be finite")
    n = sh.n_bands_of(f.shape[0])
    layout = _check_layout(layout)
    _check_up(up)
    H, W = check_probe_size(H, W, layout)
    grey = f.ndim == 1
    if grey:
        f = f[:, None]
    if layout == "latlong":
        theta = np.pi * (np.arange(H) + 0.5) / H
        Th = _theta_part(theta, n)  # (H, c)
        T, col = _phi_part(W, n)
        B = np.zeros((H, f.shape[1], 2 * n - 1))
        for j in range(2 * n - 1):  # coefficients sharing one azimuthal factor
            sel = col == j
            B[:, :, j] = Th[:, sel] @ f[sel]
        img = np.ascontiguousarray(np.matmul(B, T.T).transpose(0, 2, 1))  # (H, C, W) → (H, W, C)
    else:
        dirs, w = probe_directions(H, W, "angular")
        img = np.zeros((H, W, f.shape[1]))
        inside = w > 0
        img[inside] = sh.reconstruct(f, dirs[inside])
    return img[..., 0] if grey else img


# ----------------------------------------------------------------------------
# analytic lights (closed form, SH frame)
# ----------------------------------------------------------------------------
def constant_light(rgb, n_bands: int) -> np.ndarray:
    """(c, 3) coefficients of a uniform environment of radiance ``rgb``.

    Only f_0 = rgb · √(4π) is non-zero.  A white diffuse surface with nothing
    in its way has exit radiance ``rgb`` under it (at any n_bands).

    >>> float(constant_light(1.0, 2)[0, 0]) == float(np.sqrt(4 * np.pi))
    True
    """
    c = _rgb(rgb)
    out = np.zeros((_check_bands(n_bands) ** 2, 3))
    out[0] = c * np.sqrt(4 * np.pi)
    return out


def directional_normalisation(n_bands: int) -> float:
    """s_n = (1/4π) Σ_{l<n} (2l+1) A_l: the band-limited clamped cosine at its pole.

    A_l = √(4π/(2l+1)) z_l are the clamped-cosine convolution factors
    (:func:`prtbake.sh.clamped_cosine_zonal`; A_0 = π, A_1 = 2π/3, A_2 = π/4).
    s_1 = 1/4, s_2 = 3/4, s_3 = s_4 = 17/16, → 1 as n grows.

    >>> [round(directional_normalisation(n), 12) for n in (1, 2, 3)]
    [0.25, 0.75, 1.0625]
    """
    n = _check_bands(n_bands)
    A = sh.clamped_cosine_zonal(n) * sh.convolution_factors(n)
    return float(np.sum((2 * np.arange(n) + 1) * A) / (4 * np.pi))


def directional_light(direction, rgb, n_bands: int) -> np.ndarray:
    """(c, 3) coefficients of a distant light from ``direction`` (SH frame).

    A delta light band-limited to ``n_bands`` and scaled so that a white
    diffuse surface facing it — transfer T = (1/π) · clamped-cosine lobe at
    its normal, exit radiance T · L — has exit radiance exactly ``rgb`` at
    this n_bands::

        L_i = π · rgb · y_i(d) / s_n,   s_n = (1/4π) Σ_{l<n} (2l+1) A_l

    (:func:`directional_normalisation`).  With unlimited bands s_n → 1 and
    this is the delta light of irradiance π · rgb.  ``direction`` need not be
    unit (it is normalised).
    """
    d = _direction(direction)
    c = _rgb(rgb)
    n = _check_bands(n_bands)
    y = sh.eval_sh(d, n)
    return (np.pi / directional_normalisation(n)) * y[:, None] * c[None, :]


def _legendre(x: float, n: int) -> np.ndarray:
    """(n,) P_l(x), l < n, by the three-term recurrence."""
    P = np.zeros(max(n, 1))
    P[0] = 1.0
    if n > 1:
        P[1] = x
    for l in range(1, n - 1):
        P[l + 1] = ((2 * l + 1) * x * P[l] - l * P[l - 1]) / (l + 1)
    return P[:n]


def _int_legendre(x: float, n: int) -> np.ndarray:
    """(n,) ∫_x^1 P_l(t) dt: 1 − x for l = 0, (P_{l−1}(x) − P_{l+1}(x))/(2l+1) for l ≥ 1."""
    P = _legendre(x, n + 1)
    out = np.zeros(n)
    out[0] = 1.0 - x
    l = np.arange(1, n)
    out[1:] = (P[l - 1] - P[l + 1]) / (2 * l + 1)
    return out


def _int_t_legendre(x: float, n: int) -> np.ndarray:
    """(n,) ∫_x^1 t P_l(t) dt via t P_l = ((l+1) P_{l+1} + l P_{l−1})/(2l+1)."""
    F = _int_legendre(x, n + 1)
    out = np.zeros(n)
    for l in range(n):
        out[l] = ((l + 1) * F[l + 1] + (l * F[l - 1] if l > 0 else 0.0)) / (2 * l + 1)
    return out


def _zonal_norm(n: int) -> np.ndarray:
    """(n,) 2π K_l = 2π √((2l+1)/4π): ∫ g(cos θ) y_l^0 dΩ = 2π K_l ∫ g(t) P_l(t) dt."""
    return 2 * np.pi * np.sqrt((2 * np.arange(n) + 1) / (4 * np.pi))


def cap_zonal(half_angle: float, n_bands: int) -> np.ndarray:
    """(n_bands,) zonal coefficients of the indicator of a cap θ ≤ ``half_angle`` about +z.

    z_l = 2π K_l ∫_{cos α}^1 P_l(t) dt, with ∫_x^1 P_l = (P_{l−1}(x) − P_{l+1}(x))/(2l+1)
    (l ≥ 1; 1 − x for l = 0): closed form, no quadrature.

    >>> z = cap_zonal(np.pi, 3)  # the whole sphere
    >>> bool(np.allclose(z, [np.sqrt(4 * np.pi), 0, 0]))
    True
    """
    a = _angle(half_angle, "half_angle")
    n = _check_bands(n_bands)
    return _zonal_norm(n) * _int_legendre(math.cos(a), n)


def cone_light(direction, half_angle: float, rgb, n_bands: int) -> np.ndarray:
    """(c, 3) coefficients of uniform radiance ``rgb`` inside a cone, 0 outside.

    The cone has its axis along ``direction`` (SH frame, normalised) and
    half-angle ``half_angle`` radians in (0, π].  Closed form: the cap's zonal
    coefficients (:func:`cap_zonal`) turned to ``direction`` with
    :func:`prtbake.sh.rotate_zonal` (B.37).  A white diffuse surface facing a
    cone of half-angle α ≤ π/2 has exit radiance rgb · sin²α (before band
    limiting).
    """
    d = _direction(direction)
    c = _rgb(rgb)
    z = cap_zonal(half_angle, n_bands)
    return sh.rotate_zonal(z, d)[:, None] * c[None, :]


# ----------------------------------------------------------------------------
# sun and sky; studio (analytic coefficients + matching procedural images)
# ----------------------------------------------------------------------------
#: Default sun direction (SH frame): 35° above the horizon, azimuth φ = 225°
#: (left of the lat-long image centre, which looks along φ = 180°).
DEFAULT_SUN = (
    math.cos(math.radians(35)) * math.cos(math.radians(225)),
    math.cos(math.radians(35)) * math.sin(math.radians(225)),
    math.sin(math.radians(35)),
)
_SKY_DEFAULTS = dict(
    sun_rgb=(3.0, 2.8, 2.5),
    sun_half_angle=math.radians(0.2665),  # the real sun's angular radius
    zenith_rgb=(0.25, 0.45, 0.9),
    horizon_rgb=(0.8, 0.85, 0.95),
    ground_rgb=(0.25, 0.23, 0.2),
)


def _sky_zonal(n, zenith, horizon, ground) -> np.ndarray:
    """(n, 3) zonal coefficients about +z_sh of the sky/ground model."""
    F0 = _int_legendre(0.0, n)          # ∫_0^1 P_l
    G0 = _int_t_legendre(0.0, n)        # ∫_0^1 t P_l
    Fm = -F0.copy()                     # ∫_{-1}^0 P_l = ∫_{-1}^1 P_l − ∫_0^1 P_l
    Fm[0] += 2.0
    k = _zonal_norm(n)[:, None]
    return k * (horizon[None, :] * F0[:, None] + (zenith - horizon)[None, :] * G0[:, None]
                + ground[None, :] * Fm[:, None])


def _irradiance_radiance(rgb, half_angle, name):
    """Radiance L of a cap whose light gives a white surface facing it exit radiance rgb: L = rgb / sin²α."""
    a = _angle(half_angle, name, hi=math.pi / 2)
    return _rgb(rgb, name.replace("half_angle", "rgb")) / math.sin(a) ** 2, a


def _sky_params(kw):
    unknown = set(kw) - set(_SKY_DEFAULTS)
    if unknown:
        raise TypeError(f"unknown sky parameter(s): {', '.join(sorted(unknown))}")
    p = {**_SKY_DEFAULTS, **kw}
    L_sun, a = _irradiance_radiance(p["sun_rgb"], p["sun_half_angle"], "sun_half_angle")
    return (L_sun, a, _rgb(p["zenith_rgb"], "zenith_rgb"), _rgb(p["horizon_rgb"], "horizon_rgb"),
            _rgb(p["ground_rgb"], "ground_rgb"))


def sun_and_sky(sun_direction, n_bands: int, **params) -> np.ndarray:
    """(c, 3) coefficients of a simple sky: a sky/ground gradient plus a sun disk.

    The model (SH frame, z = cos θ is the height above the horizon):

    * sky, z ≥ 0: L = horizon_rgb + (zenith_rgb − horizon_rgb) · z (linear in z);
    * ground, z < 0: L = ground_rgb;
    * plus a sun disk (added on top, wherever it is): a cone of half-angle
      ``sun_half_angle`` (default 0.2665°, the real sun) about
      ``sun_direction`` with radiance sun_rgb / sin²(sun_half_angle), so that
      the sun alone gives a white diffuse surface facing it exit radiance
      ``sun_rgb`` (before band limiting).

    Every part is zonal, so the coefficients are closed form (integrals of
    Legendre polynomials, :func:`cap_zonal`), no quadrature or sampling.
    Defaults: sun_rgb (3.0, 2.8, 2.5), zenith_rgb (0.25, 0.45, 0.9),
    horizon_rgb (0.8, 0.85, 0.95), ground_rgb (0.25, 0.23, 0.2), all linear.
    :func:`procedural_sky` draws the same model as a lat-long image.
    """
    n = _check_bands(n_bands)
    d = _direction(sun_direction, "sun_direction")
    L_sun, a, zen, hor, gnd = _sky_params(params)
    out = np.zeros((n * n, 3))
    l = np.arange(n)
    out[l * (l + 1)] = _sky_zonal(n, zen, hor, gnd)  # zonal about the pole +z: only m = 0
    out += sh.rotate_zonal(cap_zonal(a, n), d)[:, None] * L_sun[None, :]
    return out


#: Default soft boxes of :func:`procedural_studio` / :func:`studio_light`:
#: (direction in the SH frame as (azimuth φ°, elevation°), half-angle°, rgb),
#: rgb being the exit radiance the box alone gives a white diffuse surface
#: facing it (the box radiance is rgb / sin²(half-angle)).  Key light up and
#: left of the lat-long image centre (φ = 180°), a larger dim fill on the
#: other side, a small bright rim light behind and above.
STUDIO_SOFTBOXES = (
    ((215.0, 30.0), 15.0, (2.0, 1.9, 1.75)),
    ((120.0, 10.0), 25.0, (0.5, 0.55, 0.6)),
    ((10.0, 55.0), 8.0, (1.2, 1.2, 1.2)),
)
_STUDIO_BACKGROUND = (0.03, 0.03, 0.03)


def _softboxes(softboxes):
    boxes = STUDIO_SOFTBOXES if softboxes is None else softboxes
    out = []
    for k, box in enumerate(boxes):
        try:
            (az, el), half_deg, rgb = box
        except (TypeError, ValueError) as exc:
            raise ValueError(f"softboxes[{k}] must be ((azimuth_deg, elevation_deg), half_angle_deg, rgb)") from exc
        az, el = math.radians(float(az)), math.radians(float(el))
        d = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
        L, a = _irradiance_radiance(rgb, math.radians(float(half_deg)), f"softboxes[{k}] half_angle")
        out.append((d, a, L))
    return out


def studio_light(n_bands: int, softboxes=None, background_rgb=_STUDIO_BACKGROUND) -> np.ndarray:
    """(c, 3) coefficients of the studio of :func:`procedural_studio`, closed form.

    A uniform ``background_rgb`` (a constant light) plus round soft boxes
    (uniform caps, :func:`cone_light`); ``softboxes`` as
    :data:`STUDIO_SOFTBOXES`.
    """
    n = _check_bands(n_bands)
    out = constant_light(background_rgb, n)
    for d, a, L in _softboxes(softboxes):
        out += cone_light(d, a, L, n)
    return out


def _cap_coverage(H, W, d, a):
    """(H, W) fraction of each lat-long pixel's solid angle inside the cap (d, a).

    Pixels whose centre is more than δ = π/(2H) + π/W (a bound on the angle
    from a pixel's centre to its corners) inside/outside the cap edge are 1/0;
    the rest are sub-sampled s × s uniformly in (cos θ, φ), i.e. uniformly in
    solid angle, with s ≥ 16 and fine enough for 32 sub-samples across the
    cap's radius (at most 256).
    """
    dirs, _ = probe_directions(H, W, "latlong")
    cosb = np.clip(dirs @ d, -1.0, 1.0)
    beta = np.arccos(cosb)
    delta = np.pi / (2 * H) + np.pi / W
    cov = (beta <= a - delta).astype(np.float64)
    edge = np.argwhere(np.abs(beta - a) < delta)
    if len(edge):
        pix = max(np.pi / H, 2 * np.pi / W)
        s = int(min(256, max(16, math.ceil(pix / (a / 32)))))
        t = (np.arange(s) + 0.5) / s
        te = _latlong_theta_edges(H)
        r, c = edge[:, 0], edge[:, 1]
        z0, z1 = np.cos(te[r]), np.cos(te[r + 1])
        zs = z0[:, None] + (z1 - z0)[:, None] * t[None, :]                # (k, s)
        ps = 2 * np.pi * (c[:, None] + t[None, :]) / W                    # (k, s)
        rs = np.sqrt(np.maximum(0.0, 1 - zs * zs))
        # dot of sub-sample (rs cos ps, rs sin ps, zs) with d, over the s × s grid
        dot = rs[:, :, None] * (d[0] * np.cos(ps)[:, None, :] + d[1] * np.sin(ps)[:, None, :]) \
            + d[2] * zs[:, :, None]
        cov[r, c] = (dot >= math.cos(a)).mean(axis=(1, 2))
    return cov


def _sky_rows(H, zen, hor, gnd):
    """(H, 3) exact average of the sky/ground gradient over each lat-long row (dΩ ∝ dz)."""
    te = _latlong_theta_edges(H)
    ztop, zbot = np.cos(te[:-1]), np.cos(te[1:])
    a, b = np.maximum(zbot, 0.0), np.maximum(ztop, 0.0)  # sky part [a, b] ⊂ [0, 1]
    sky = hor[None, :] * (b - a)[:, None] + (zen - hor)[None, :] * (0.5 * (b * b - a * a))[:, None]
    ground = gnd[None, :] * (np.minimum(ztop, 0.0) - np.minimum(zbot, 0.0))[:, None]
    return (sky + ground) / (ztop - zbot)[:, None]


def procedural_sky(H: int, W: int, sun_direction=DEFAULT_SUN, **params) -> np.ndarray:
    """(H, W, 3) float32 lat-long image of the :func:`sun_and_sky` model.

    Each pixel holds the model's average over the pixel (the gradient exactly,
    the sun disk by its covered fraction), so projecting the image with
    :func:`project_probe` reproduces :func:`sun_and_sky` up to the pixel
    grid's quadrature error.  Deterministic; nothing is read or downloaded.
    """
    H, W = check_probe_size(H, W, "latlong")
    d = _direction(sun_direction, "sun_direction")
    L_sun, a, zen, hor, gnd = _sky_params(params)
    img = np.repeat(_sky_rows(H, zen, hor, gnd)[:, None, :], W, axis=1)
    img += _cap_coverage(H, W, d, a)[..., None] * L_sun[None, None, :]
    return img.astype(np.float32)


def procedural_studio(H: int, W: int, softboxes=None, background_rgb=_STUDIO_BACKGROUND) -> np.ndarray:
    """(H, W, 3) float32 lat-long image of a studio: dim background + round soft boxes.

    The image of :func:`studio_light` (same parameters), each pixel the
    average over its solid angle.  Deterministic; nothing is downloaded.
    """
    H, W = check_probe_size(H, W, "latlong")
    img = np.zeros((H, W, 3)) + _rgb(background_rgb, "background_rgb")[None, None, :]
    for d, a, L in _softboxes(softboxes):
        img += _cap_coverage(H, W, d, a)[..., None] * L[None, None, :]
    return img.astype(np.float32)
