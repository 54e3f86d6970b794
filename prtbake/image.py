"""Images: tone mapping, sRGB encoding, EXR and PNG files, contact sheets.

Every image in prtbake is a linear-RGB ``(H, W, 3)`` float array (radiance,
no display transform) until it is written.  EXR files keep it linear; PNG
files are exposed, tone-mapped and sRGB-encoded here and nowhere else
(``docs/conventions.md``, Radiometry).

Writers go through :func:`prtbake.io.atomic_output`: a failed write never
leaves a partial file or clobbers an existing one.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .io import atomic_output, exr

__all__ = [
    "TONEMAPS",
    "tonemap",
    "srgb_encode",
    "to_display",
    "write_exr",
    "read_exr",
    "write_png",
    "write_image",
    "contact_sheet",
]

#: Tone-mapping operators :func:`tonemap` knows.
TONEMAPS = ("clip", "reinhard", "aces")
_HUGE = 1e30


def _check_image(image, name="image") -> np.ndarray:
    a = np.asarray(image)
    if a.dtype.kind not in "fiu":
        raise TypeError(f"{name} must be a numeric array, got dtype {a.dtype}")
    if a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"{name} must have shape (H, W, 3), got {a.shape}")
    return a


def tonemap(image, exposure: float = 0.0, method: str = "aces") -> np.ndarray:
    """Expose and tone-map linear radiance into display-linear [0, 1].

    Parameters
    ----------
    image : (H, W, 3) float
        Linear RGB radiance.  NaN becomes 0; +Inf saturates to 1.
    exposure : float
        Exposure in stops: the image is multiplied by ``2**exposure`` first.
    method : {"clip", "reinhard", "aces"}
        ``clip``: min(x, 1).  ``reinhard``: x / (1 + x) per channel.
        ``aces``: Narkowicz's fit of the ACES filmic curve,
        x(2.51x + 0.03) / (x(2.43x + 0.59) + 0.14), clipped to [0, 1].

    Returns
    -------
    (H, W, 3) float32 in [0, 1], still linear (not sRGB-encoded).

    >>> tonemap(np.full((1, 1, 3), 1.0), method="reinhard")[0, 0, 0]
    np.float32(0.5)
    """
    a = _check_image(image).astype(np.float64)
    if method not in TONEMAPS:
        raise ValueError(f"method must be one of {TONEMAPS}, got {method!r}")
    exposure = float(exposure)
    if not np.isfinite(exposure):
        raise ValueError(f"exposure must be finite, got {exposure}")
    # NaN → 0, ±Inf → a huge finite value that every curve maps to 1 (or 0)
    x = np.nan_to_num(a, nan=0.0, posinf=_HUGE, neginf=0.0)
    with np.errstate(over="ignore"):
        x = np.clip(x * 2.0**exposure, 0.0, _HUGE)
    if method == "clip":
        y = np.minimum(x, 1.0)
    elif method == "reinhard":
        y = x / (1 + x)
    else:
        x = np.minimum(x, 1e6)  # the curve is 1 to 6 digits long before; avoids overflow in x²
        y = np.clip(x * (2.51 * x + 0.03) / (x * (2.43 * x + 0.59) + 0.14), 0.0, 1.0)
    return y.astype(np.float32)


def srgb_encode(linear) -> np.ndarray:
    """IEC 61966-2-1 sRGB transfer function of display-linear values in [0, 1].

    12.92 x below 0.0031308, else 1.055 x^(1/2.4) − 0.055.  Input is clipped
    to [0, 1].

    >>> srgb_encode(np.array([0.0, 0.001, 1.0])).round(6).tolist()
    [0.0, 0.01292, 1.0]
    """
    x = np.clip(np.asarray(linear, dtype=np.float64), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def to_display(image, exposure: float = 0.0, method: str = "aces") -> np.ndarray:
    """(H, W, 3) uint8 sRGB: :func:`tonemap` then :func:`srgb_encode`, rounded."""
    return np.round(srgb_encode(tonemap(image, exposure, method)) * 255).astype(np.uint8)


def write_exr(path, image, *, half: bool = False, header: dict | None = None) -> Path:
    """Write linear (H, W, 3) radiance as a scanline, ZIP-compressed RGB EXR.

    ``half=True`` stores float16 (values beyond ±65504 become ±Inf, so it
    refuses them); otherwise float32.  ``header`` adds string attributes.
    Atomic: on failure the destination is untouched.  The file is written by
    :func:`prtbake.io.exr.write_exr`.
    """
    a = _check_image(image)
    if not np.isfinite(a).all():
        raise ValueError("image must be finite to write an EXR (found NaN or Inf)")
    if half:
        if a.size and np.abs(a).max() > np.finfo(np.float16).max:
            raise ValueError("image exceeds the float16 range (65504): write it with half=False")
        data = np.ascontiguousarray(a, dtype=np.float16)
    else:
        data = np.ascontiguousarray(a, dtype=np.float32)
    return exr.write_exr(path, data, header={str(k): str(v) for k, v in (header or {}).items()})


def read_exr(path) -> np.ndarray:
    """Read an RGB(A) EXR written by :func:`write_exr` (or any RGB EXR) as (H, W, 3) float32.

    The alpha channel, if present, is dropped.  This is the image reader of
    the regression suite: the pixels of :func:`prtbake.io.exr.read_exr`
    (which light probes go through too, :func:`prtbake.lighting.read_probe`,
    adding their layouts).
    """
    return exr.read_exr(path).rgb


def write_png(path, image, *, exposure: float = 0.0, method: str = "aces") -> Path:
    """Tone-map linear (H, W, 3) radiance and write an 8-bit sRGB PNG (atomic).

    A ``uint8`` image is taken as already display-encoded and written as is.
    """
    from PIL import Image

    a = _check_image(image)
    px = a if a.dtype == np.uint8 else to_display(a, exposure, method)
    path = Path(path)
    with atomic_output(path) as tmp:
        Image.fromarray(np.ascontiguousarray(px)).save(str(tmp), format="PNG")
    return path


def write_image(path, image, *, exposure: float = 0.0, method: str = "aces") -> Path:
    """Write ``image`` as EXR (linear) or PNG (tone-mapped sRGB) by the suffix of ``path``."""
    suffix = Path(path).suffix.lower()
    if suffix == ".exr":
        return write_exr(path, image)
    if suffix == ".png":
        return write_png(path, image, exposure=exposure, method=method)
    raise ValueError(f"output image must end in .exr or .png, got {str(path)!r}")


def contact_sheet(images, labels=None, *, columns: int | None = None, exposure: float = 0.0,
                  method: str = "aces", pad: int = 4, label_height: int = 14) -> np.ndarray:
    """Lay linear images out in a grid, each with a caption: (H', W', 3) uint8 sRGB.

    Parameters
    ----------
    images : sequence of (H, W, 3) float
        Linear radiance, all the same shape.
    labels : sequence of str, optional
        One caption per image, drawn under it (PIL's default font).
    columns : int, optional
        Default ⌈√n⌉.
    """
    from PIL import Image, ImageDraw

    imgs = [_check_image(im, f"images[{i}]") for i, im in enumerate(images)]
    if not imgs:
        raise ValueError("images must not be empty")
    shape = imgs[0].shape
    for i, im in enumerate(imgs):
        if im.shape != shape:
            raise ValueError(f"images[{i}] has shape {im.shape}, expected {shape} like images[0]")
    if labels is not None and len(labels) != len(imgs):
        raise ValueError(f"labels has {len(labels)} entries for {len(imgs)} images")
    n = len(imgs)
    cols = int(columns) if columns else int(np.ceil(np.sqrt(n)))
    if cols < 1:
        raise ValueError(f"columns must be >= 1, got {columns}")
    rows = -(-n // cols)
    h, w = shape[:2]
    lh = label_height if labels is not None else 0
    sheet = Image.new("RGB", (cols * (w + pad) + pad, rows * (h + lh + pad) + pad), (24, 24, 24))
    draw = ImageDraw.Draw(sheet)
    for i, im in enumerate(imgs):
        r, c = divmod(i, cols)
        x0, y0 = pad + c * (w + pad), pad + r * (h + lh + pad)
        px = im if im.dtype == np.uint8 else to_display(im, exposure, method)
        sheet.paste(Image.fromarray(np.ascontiguousarray(px)), (x0, y0))
        if labels is not None:
            draw.text((x0 + 2, y0 + h + 1), str(labels[i]), fill=(230, 230, 230))
    return np.asarray(sheet)
