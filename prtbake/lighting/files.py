"""Probe files: reading an EXR or Radiance file into the internal layout, writing one back.

The file formats themselves are :mod:`prtbake.io.exr` (OpenEXR) and
:mod:`prtbake.radiance` (RGBE); this module adds what makes a file a light
probe: its convention (declared, asked for or guessed from the shape), the
permutation into the internal layout, and the checks on the radiance.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import PrtbakeError
from ..io import exr
from .checks import check_image
from .conventions import (DEFAULT_CONVENTION, check_convention, convention_layout, from_internal_layout,
                          to_internal_layout)

__all__ = ["HALF_MAX", "ProbeImage", "read_probe", "load_probe", "write_probe"]


#: Largest finite half-float value (OpenEXR HALF): writing more overflows to Inf.
HALF_MAX = 65504.0

_EXR_MAGIC = b"\x76\x2f\x31\x01"
_RADIANCE_MAGIC = b"#?"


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
        exr_image = exr.read_exr(p)
        img, declared = exr_image.rgb, _declared_convention(exr_image.header, p)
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


def _read_radiance(p: Path) -> np.ndarray:
    from ..radiance import read_hdr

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
    a = check_image(image)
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
    header = {}
    if convention == "openexr":
        import OpenEXR

        header["envmap"] = OpenEXR.ENVMAP_LATLONG
    exr.write_exr(path, a.astype(np_dtype), header=header)
