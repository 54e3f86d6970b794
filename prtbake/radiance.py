"""Radiance ``.hdr`` (RGBE) files: a small numpy reader and writer.

The format is Greg Ward's (Radiance ``src/common/color.c``, ``header.c``;
"The RADIANCE Picture File Format", Graphics Gems II):

* a text header: ``#?RADIANCE`` (or ``#?RGBE``), then ``NAME=value`` lines and
  ``#`` comments, ended by an empty line.  ``FORMAT`` must be
  ``32-bit_rle_rgbe`` (``32-bit_rle_xyze`` is refused); each ``EXPOSURE``
  multiplies the stored pixels by its value, so the radiance read back is the
  stored value divided by their product (Radiance's own definition);
  ``COLORCORR`` likewise per channel.  ``GAMMA``, ``PRIMARIES`` and the rest
  are ignored (they describe display, not the linear values);
* a resolution line ``-Y H +X W``: the standard orientation, scanlines from the
  top, pixels left to right.  The seven other orientations of the format
  (``+Y`` bottom-up, ``-X`` right to left, and the transposed ``±X n ±Y m``
  forms whose scanlines are columns) are turned to that one exactly;
* scanlines, each either *new-style run-length encoded* (bytes 2, 2 and the
  width, then the four byte planes R, G, B, E, each in packets: a count
  c > 128 repeats the next byte c − 128 times, c ≤ 128 copies c literal bytes),
  or *flat* (4 bytes per pixel), where a pixel (1, 1, 1, k) is the *old-style*
  run marker: repeat the previous pixel k << s times, s growing by 8 for each
  marker in a row.

A pixel (r, g, b, e) is (r, g, b) · 2^(e − 136) and 0 when e = 0: the
conversion of Ward's ``rgbe.c``, which OpenCV, stb_image and OpenImageIO use
too.  Radiance's own ``colr_color`` adds half a mantissa step ((r + ½) ·
2^(e − 136)), which moves a value by at most 1/(2r) of itself.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from .errors import PrtbakeError
from .io import atomic_output

__all__ = ["read_hdr", "write_hdr", "rgbe_to_float", "float_to_rgbe"]

_MAGICS = (b"#?RADIANCE", b"#?RGBE")
_RESOLUTION = re.compile(rb"^([-+])([XY]) +(\d+) +([-+])([XY]) +(\d+)$")
_MAX_HEADER = 1 << 16


def rgbe_to_float(rgbe: np.ndarray) -> np.ndarray:
    """(..., 4) uint8 RGBE pixels → (..., 3) float32 linear RGB (Ward's ``rgbe.c``).

    >>> rgbe_to_float(np.array([[128, 64, 0, 129], [9, 9, 9, 0]], np.uint8)).tolist()
    [[1.0, 0.5, 0.0], [0.0, 0.0, 0.0]]
    """
    e = rgbe[..., 3].astype(np.int32)
    scale = np.where(e > 0, np.ldexp(np.float32(1.0), e - 136), np.float32(0.0)).astype(np.float32)
    return rgbe[..., :3].astype(np.float32) * scale[..., None]


def float_to_rgbe(rgb) -> np.ndarray:
    """(..., 3) finite non-negative float → (..., 4) uint8 RGBE (Ward's ``float2rgbe``).

    The largest channel v sets e = exponent of v with v = m · 2^e, m in
    [½, 1); every channel is stored as floor(x · 256 / 2^e).  Values below
    1e-32 become the zero pixel.

    >>> float_to_rgbe(np.array([1.0, 0.5, 0.0])).tolist()
    [128, 64, 0, 129]
    """
    a = np.asarray(rgb, dtype=np.float64)
    if a.shape[-1:] != (3,):
        raise ValueError(f"rgb must have shape (..., 3), got {a.shape}")
    if not np.isfinite(a).all() or (a < 0).any():
        raise ValueError("rgb must be finite and >= 0 to be written as RGBE")
    v = a.max(axis=-1)
    m, e = np.frexp(v)
    keep = v >= 1e-32
    scale = np.where(keep, m * 256.0 / np.where(keep, v, 1.0), 0.0)
    out = np.zeros(a.shape[:-1] + (4,), np.uint8)
    out[..., :3] = np.floor(a * scale[..., None]).clip(0, 255).astype(np.uint8)
    out[..., 3] = np.where(keep, e + 128, 0).astype(np.uint8)
    return out


def _header(data: bytes, p) -> tuple[dict, tuple, int]:
    """Parse the header: (variables, resolution tokens, offset of the pixel data)."""
    if not data.startswith(_MAGICS):
        raise PrtbakeError(f"{p}: not a Radiance .hdr file (no #?RADIANCE line)")
    end = data.find(b"\n\n", 0, _MAX_HEADER)
    if end < 0:
        raise PrtbakeError(f"{p}: Radiance header has no end (no empty line in the first {_MAX_HEADER} bytes)")
    variables = {"EXPOSURE": 1.0, "COLORCORR": np.ones(3)}
    for line in data[:end].split(b"\n")[1:]:
        line = line.strip()
        if not line or line.startswith(b"#"):
            continue
        name, eq, value = line.partition(b"=")
        if not eq:
            continue
        name = name.strip().decode("ascii", "replace")
        value = value.strip().decode("ascii", "replace")
        try:
            if name == "FORMAT":
                variables["FORMAT"] = value
            elif name == "EXPOSURE":
                variables["EXPOSURE"] *= float(value)
            elif name == "COLORCORR":
                variables["COLORCORR"] = variables["COLORCORR"] * np.array([float(x) for x in value.split()[:3]])
        except ValueError:
            raise PrtbakeError(f"{p}: bad Radiance header line {line.decode('ascii', 'replace')!r}") from None
    fmt = variables.get("FORMAT", "32-bit_rle_rgbe")
    if fmt != "32-bit_rle_rgbe":
        raise PrtbakeError(f"{p}: Radiance FORMAT={fmt} is not supported (only 32-bit_rle_rgbe; "
                           "convert XYZE pictures to RGB first)")
    if not (variables["EXPOSURE"] > 0 and np.all(variables["COLORCORR"] > 0)):
        raise PrtbakeError(f"{p}: Radiance EXPOSURE/COLORCORR must be > 0")
    nl = data.find(b"\n", end + 2)
    if nl < 0:
        raise PrtbakeError(f"{p}: Radiance file ends before its resolution line")
    res = data[end + 2:nl].strip()
    m = _RESOLUTION.match(res)
    if not m or m.group(2) == m.group(5):
        raise PrtbakeError(f"{p}: bad Radiance resolution line {res.decode('ascii', 'replace')!r} "
                           "(expected e.g. '-Y 512 +X 1024')")
    n_slow, n_fast = int(m.group(3)), int(m.group(6))
    if n_slow < 1 or n_fast < 1:
        raise PrtbakeError(f"{p}: Radiance image is empty ({res.decode('ascii')})")
    slow, fast = (m.group(1) + m.group(2)).decode(), (m.group(4) + m.group(5)).decode()
    return variables, (slow, n_slow, fast, n_fast), nl + 1


def _decode(data: bytes, pos: int, n_lines: int, width: int, p) -> np.ndarray:
    """(n_lines, width, 4) uint8 RGBE scanlines starting at byte ``pos``."""
    buf = np.frombuffer(data, np.uint8)
    n = len(data)
    out = np.zeros((n_lines, width, 4), np.uint8)
    rle_ok = 8 <= width < 0x8000
    for y in range(n_lines):
        if pos + 4 > n:
            raise PrtbakeError(f"{p}: Radiance file is truncated (scanline {y} of {n_lines})")
        if rle_ok and data[pos] == 2 and data[pos + 1] == 2 and data[pos + 2] < 128:
            if (data[pos + 2] << 8 | data[pos + 3]) != width:
                raise PrtbakeError(f"{p}: Radiance scanline {y} has the wrong length")
            pos += 4
            for ch in range(4):
                # packets are decoded on bytes objects (one C-level copy each), then stored at once
                pieces, x = [], 0
                while x < width:
                    if pos >= n:
                        raise PrtbakeError(f"{p}: Radiance file is truncated (scanline {y} of {n_lines})")
                    c = data[pos]
                    if c > 128:  # a run: c − 128 copies of the next byte
                        c -= 128
                        pieces.append(data[pos + 1:pos + 2] * c)
                        pos += 2
                    else:  # c literal bytes
                        if c == 0:
                            raise PrtbakeError(f"{p}: bad run length in Radiance scanline {y}")
                        pieces.append(data[pos + 1:pos + 1 + c])
                        pos += 1 + c
                    x += c
                plane = b"".join(pieces)
                if len(plane) != width:
                    raise PrtbakeError(f"{p}: Radiance scanline {y} overruns its width or is truncated")
                out[y, :, ch] = np.frombuffer(plane, np.uint8)
        else:
            pos = _flat_line(buf, pos, out[y], y, n_lines, p)
    return out


def _flat_line(buf, pos, row, y, n_lines, p) -> int:
    """One flat scanline (4 bytes a pixel) with old-style run markers; returns the new offset."""
    width = len(row)
    end = pos + 4 * width
    if end <= len(buf):
        px = buf[pos:end].reshape(width, 4)
        marker = (px[:, 0] == 1) & (px[:, 1] == 1) & (px[:, 2] == 1)
        if not marker.any():  # the common case: plain pixels
            row[:] = px
            return end
    x, shift = 0, 0
    while x < width:  # old-style RLE: (1, 1, 1, k) repeats the previous pixel k << shift times
        if pos + 4 > len(buf):
            raise PrtbakeError(f"{p}: Radiance file is truncated (scanline {y} of {n_lines})")
        px = buf[pos:pos + 4]
        pos += 4
        if px[0] == 1 and px[1] == 1 and px[2] == 1:
            if x == 0:
                raise PrtbakeError(f"{p}: Radiance scanline {y} starts with a run marker")
            k = int(px[3]) << shift
            if x + k > width:
                raise PrtbakeError(f"{p}: Radiance scanline {y} overruns its width")
            row[x:x + k] = row[x - 1]
            x += k
            shift += 8
        else:
            row[x] = px
            x += 1
            shift = 0
    return pos


def read_hdr(path) -> np.ndarray:
    """Read a Radiance ``.hdr`` file as ``(H, W, 3) float32`` linear RGB, row 0 at the top.

    Raises
    ------
    PrtbakeError
        Not a Radiance file, a FORMAT other than ``32-bit_rle_rgbe``, a bad
        resolution line, truncated or malformed scanlines.
    """
    p = Path(path)
    data = p.read_bytes()
    variables, (slow, n_slow, fast, n_fast), pos = _header(data, p)
    rgbe = _decode(data, pos, n_slow, n_fast, p)
    if slow[1] == "X":  # scanlines are columns: (x, y) → (y, x)
        rgbe = rgbe.transpose(1, 0, 2)
        ysign, xsign = fast[0], slow[0]
    else:
        ysign, xsign = slow[0], fast[0]
    if ysign == "+":  # +Y: the first scanline is the bottom row
        rgbe = rgbe[::-1]
    if xsign == "-":
        rgbe = rgbe[:, ::-1]
    img = rgbe_to_float(rgbe)
    scale = (1.0 / (variables["EXPOSURE"] * variables["COLORCORR"])).astype(np.float32)
    if np.any(scale != 1):
        img *= scale
    return np.ascontiguousarray(img)


def write_hdr(path, image, *, rle: bool = True) -> None:
    """Write ``(H, W, 3)`` linear RGB as a Radiance ``.hdr`` (``-Y H +X W``), atomically.

    ``rle=True`` writes new-style run-length encoded scanlines (runs of 4 or
    more equal bytes as runs, the rest literal), ``rle=False`` flat ones.
    """
    a = np.asarray(image)
    if a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"image must have shape (H, W, 3), got {a.shape}")
    H, W = a.shape[:2]
    rgbe = float_to_rgbe(a)
    parts = [b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n", f"-Y {H} +X {W}\n".encode()]
    for y in range(H):
        if rle and 8 <= W < 0x8000:
            parts.append(bytes([2, 2, W >> 8, W & 255]))
            for ch in range(4):
                parts.append(_rle_plane(rgbe[y, :, ch]))
        else:
            parts.append(rgbe[y].tobytes())
    with atomic_output(path) as tmp:
        Path(tmp).write_bytes(b"".join(parts))


def _rle_plane(b: np.ndarray) -> bytes:
    """One byte plane of a scanline in new-style RLE packets."""
    out = bytearray()
    n, x = len(b), 0
    while x < n:
        r = x + 1  # the run of equal bytes starting at x
        while r < n and r - x < 127 and b[r] == b[x]:
            r += 1
        if r - x >= 4:
            out += bytes([128 + r - x, int(b[x])])
            x = r
            continue
        lit = x  # literal bytes up to the next run of 4 (or 128 bytes)
        while lit < n and lit - x < 128:
            if lit + 3 < n and b[lit] == b[lit + 1] == b[lit + 2] == b[lit + 3]:
                break
            lit += 1
        out += bytes([lit - x]) + b[x:lit].tobytes()
        x = lit
    return bytes(out)
