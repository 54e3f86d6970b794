"""The one OpenEXR reader and writer of prtbake.

Images (:func:`prtbake.image.read_exr` / :func:`prtbake.image.write_exr`) and
light probes (:func:`prtbake.lighting.read_probe` /
:func:`prtbake.lighting.write_probe`) differ only in what they check and what
they do with the pixels; the file format is handled here, once.  What is
read: scanline or tiled files (of a tiled mip-/rip-mapped file the
full-resolution level 0), half or float channels R, G, B [A ignored] or a
single luminance channel Y (replicated to grey), the first part of a
multi-part file that has colour channels, its data window.  What is written:
a scanline, ZIP-compressed file with channels R, G, B, atomically
(:func:`prtbake.io.atomic_output`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import PrtbakeError
from .atomic import atomic_output

__all__ = ["ExrImage", "read_exr", "write_exr", "rgb_from_channels"]


@dataclass(frozen=True)
class ExrImage:
    """An OpenEXR file read by :func:`read_exr`.

    Attributes
    ----------
    rgb : (H, W, 3) float32
        The colour channels of the part that was read.
    header : dict
        That part's header attributes (``envmap`` among them, when the file
        declares one).
    """

    rgb: np.ndarray
    header: dict


def read_exr(path) -> ExrImage:
    """Read the colour channels and header of an OpenEXR file.

    Raises
    ------
    FileNotFoundError
        No such file.
    PrtbakeError
        Not a readable OpenEXR file, no image parts, or no part with a
        supported channel set (:func:`rgb_from_channels`); the message starts
        with the path.
    """
    import OpenEXR

    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"no such EXR file: {p}")
    try:
        try:
            f = OpenEXR.File(str(p), separate_channels=True)
        except TypeError:  # an OpenEXR 3.x binding without separate_channels
            f = OpenEXR.File(str(p))
        parts = list(f.parts)
    except Exception as exc:  # the binding raises RuntimeError on a file it cannot parse
        raise PrtbakeError(f"{p}: cannot read OpenEXR file ({str(exc).splitlines()[0]})") from exc
    if not parts:
        raise PrtbakeError(f"{p}: the OpenEXR file has no image parts")
    errors = []
    for part in parts:
        try:
            img = rgb_from_channels(part.channels)
        except PrtbakeError as exc:
            errors.append(str(exc))
            continue
        header = part.header
        return ExrImage(img, dict(header) if hasattr(header, "items") else {})
    raise PrtbakeError(f"{p}: {errors[0]}")


def rgb_from_channels(channels) -> np.ndarray:
    """(H, W, 3) float32 from an OpenEXR channel dict (name → Channel or array).

    Accepts the separate-channel form (``R``, ``G``, ``B`` [, ``A``] or ``Y``)
    and the combined form the OpenEXR 3.x binding returns by default
    (``RGB`` (H, W, 3) or ``RGBA`` (H, W, 4)).  Refuses UINT channels,
    sub-sampled channels and luminance/chroma (Y, RY, BY) images with a
    PrtbakeError naming the channel.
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


def write_exr(path, pixels, *, header: dict | None = None) -> Path:
    """Write (H, W, 3) float16 or float32 ``pixels`` as a scanline, ZIP-compressed R, G, B OpenEXR file.

    The pixels are written with the dtype they have (the callers choose half
    or float and check the range).  ``header`` adds attributes, as the
    OpenEXR binding takes them (strings, or e.g. ``OpenEXR.ENVMAP_LATLONG``
    for ``envmap``).  Atomic: on any failure the destination is left as it
    was; a failure of the binding is a PrtbakeError naming the path.
    """
    import OpenEXR

    a = np.asarray(pixels)
    if a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"pixels must have shape (H, W, 3), got {a.shape}")
    if a.dtype not in (np.float16, np.float32):
        raise TypeError(f"pixels must be float16 or float32, got dtype {a.dtype}")
    channels = {c: np.ascontiguousarray(a[..., k]) for k, c in enumerate("RGB")}
    hdr = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    hdr.update(header or {})
    path = Path(path)
    with atomic_output(path) as tmp:
        try:
            OpenEXR.File(hdr, channels).write(str(tmp))
        except RuntimeError as exc:
            raise PrtbakeError(f"{path}: cannot write OpenEXR file ({str(exc).splitlines()[0]})") from exc
    return path
