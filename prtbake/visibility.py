"""Per-vertex visibility maps: a bitmask over the whole sphere, looked up for compact lights at relight time.

A vertex's map is ``res × res`` cells of the **equal-area octahedral**
parameterisation of the sphere (Clarberg, "Fast Equal-Area Mapping of the
(Hemi)Sphere using SIMD", JGT 2008; the form pbrt-v4 uses for its
environment maps, ``EqualAreaSquareToSphere`` / ``EqualAreaSphereToSquare``),
in the transfer's own SH frame (docs/conventions.md): a light whose
direction the relight rotation R turns to R s is looked up as R s, the
same rotation the SH coefficients get.  Every cell has the solid angle
4π / res², so a cell's bit is a sample of the same weight everywhere; the
square's edges fold onto each other (:func:`wrap_cell`).

Bits are packed per vertex with :func:`numpy.packbits` (big-endian within
a byte): cell j = i_v · res + i_u is bit ``7 − j % 8`` of byte ``j // 8``;
1 = the ray from the vertex towards the cell's centre escapes.

**Filtering** (:meth:`VisibilityMaps.lookup`).  The visible fraction of a
light's disk (a cone of half-angle r about s) is the mean over
:func:`disk_points` — a sunflower (Vogel) pattern of K directions covering
the disk evenly, K growing with the disk's area in cells up to
:data:`MAX_DISK_POINTS` — of the map's bilinear interpolation at each point
(the four nearest cell centres, folded across the seams by
:func:`wrap_cell`, as pbrt-v4 filters its equal-area maps).  A light wider
than a cell gets a penumbra as wide as itself; one narrower than a cell is a
single point, interpolated across the cell rather than a 0/1 staircase.
The weights depend only on the light, never on the vertex, so a lookup is
one product of the cells' bits with at most 4K weights
(:func:`cell_weights`).  The browser viewer's shader
(prtbake/viewer/static/vismap.js) evaluates the same sum.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from .errors import PrtbakeError

__all__ = ["LAYOUT", "MIN_RES", "MAX_RES", "MAX_DISK_POINTS", "octa_encode", "octa_decode", "cell_directions",
           "cell_spacing", "wrap_cell", "disk_points", "sunflower", "bilinear_weights", "map_bytes", "pack_bits",
           "cell_weights", "VisibilityMaps", "from_meta"]

#: ``meta["visibility"]["layout"]``: the equal-area octahedral map (the only layout)
LAYOUT = "octahedral"
#: map resolutions accepted: 4 cells is the smallest that has a cell per octant; 90² bits = 1013 bytes
#: is the largest map within 1 KB per vertex
MIN_RES = 4
MAX_RES = 90
#: the most points a light's disk is sampled with (:func:`disk_points`): a softbox of 0.3 rad on the
#: finest map covers 182 cells, and 64 points then sit 1.7 cell spacings apart, each reading the four
#: cells around it
MAX_DISK_POINTS = 64


def octa_encode(dirs) -> np.ndarray:
    """(n, 2) float64 map coordinates (u, v) in [0, 1]² of unit directions (n, 3) (SH frame).

    pbrt-v4's ``EqualAreaSphereToSquare`` with the exact arctangent.

    >>> octa_encode([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]]).tolist()
    [[0.5, 0.5], [1.0, 1.0]]
    """
    d = np.asarray(dirs, dtype=np.float64)
    if d.ndim != 2 or d.shape[1] != 3:
        raise ValueError(f"dirs must be an (n, 3) array, got shape {d.shape}")
    x, y, z = np.abs(d[:, 0]), np.abs(d[:, 1]), np.abs(d[:, 2])
    r = np.sqrt(np.maximum(1.0 - z, 0.0))
    a = np.maximum(x, y)
    b = np.minimum(x, y)
    b = np.divide(b, a, out=np.zeros_like(b), where=a > 0)
    phi = np.arctan(b) * (2.0 / np.pi)
    phi = np.where(x < y, 1.0 - phi, phi)
    v = phi * r
    u = r - v
    south = d[:, 2] < 0
    u, v = np.where(south, 1.0 - v, u), np.where(south, 1.0 - u, v)
    u = np.copysign(u, d[:, 0])
    v = np.copysign(v, d[:, 1])
    return np.stack([(u + 1.0) * 0.5, (v + 1.0) * 0.5], axis=1)


def octa_decode(uv) -> np.ndarray:
    """(n, 3) float64 unit directions (SH frame) of map coordinates (n, 2) in [0, 1]².

    pbrt-v4's ``EqualAreaSquareToSphere``; the inverse of :func:`octa_encode`.

    >>> octa_decode([[0.5, 0.5]]).tolist()
    [[0.0, 0.0, 1.0]]
    """
    p = np.asarray(uv, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"uv must be an (n, 2) array, got shape {p.shape}")
    u, v = 2.0 * p[:, 0] - 1.0, 2.0 * p[:, 1] - 1.0
    up, vp = np.abs(u), np.abs(v)
    signed = 1.0 - (up + vp)
    r = 1.0 - np.abs(signed)
    phi = np.where(r == 0, 1.0, np.divide(vp - up, r, out=np.zeros_like(r), where=r != 0) + 1.0) * (np.pi / 4)
    z = np.copysign(1.0 - r * r, signed)
    s = r * np.sqrt(np.maximum(2.0 - r * r, 0.0))
    return np.stack([np.copysign(np.cos(phi), u) * s, np.copysign(np.sin(phi), v) * s, z], axis=1)


@functools.lru_cache(maxsize=8)
def _cells(res: int) -> np.ndarray:
    i = (np.arange(res) + 0.5) / res
    uu, vv = np.meshgrid(i, i)  # row = v index, column = u index: cell j = iv * res + iu
    d = octa_decode(np.stack([uu.ravel(), vv.ravel()], axis=1))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d.setflags(write=False)
    return d


def cell_directions(res: int) -> np.ndarray:
    """(res², 3) float64 unit directions (SH frame) of the cells' centres; cell j = i_v · res + i_u.

    >>> cell_directions(4).shape
    (16, 3)
    """
    return _cells(_check_res(res)).copy()


def cell_spacing(res: int) -> float:
    """The angular spacing of cells (rad): the side of a square of one cell's solid angle, √(4π) / res."""
    return math.sqrt(4.0 * math.pi) / res



def wrap_cell(iu, iv, res: int):
    """Cell indices outside [0, res) folded back across the square's edges (the octahedral seams).

    Crossing an edge of the square mirrors the other coordinate (pbrt-v4's
    ``WrapEqualAreaSquare``); indices at most ``res`` outside are handled.

    >>> wrap_cell(np.array([-1]), np.array([0]), 4)
    (array([0]), array([3]))
    """
    iu, iv = np.asarray(iu).copy(), np.asarray(iv).copy()
    lo, hi = iu < 0, iu >= res
    iu = np.where(lo, -1 - iu, np.where(hi, 2 * res - 1 - iu, iu))
    iv = np.where(lo | hi, res - 1 - iv, iv)
    lo, hi = iv < 0, iv >= res
    iv = np.where(lo, -1 - iv, np.where(hi, 2 * res - 1 - iv, iv))
    iu = np.where(lo | hi, res - 1 - iu, iu)
    return iu, iv



def map_bytes(res: int) -> int:
    """Bytes per vertex of a map of ``res × res`` bits: ⌈res² / 8⌉.

    >>> map_bytes(32), map_bytes(90)
    (128, 1013)
    """
    return -(-_check_res(res) ** 2 // 8)


def pack_bits(visible) -> np.ndarray:
    """(v, ⌈n/8⌉) uint8 of a (v, n) bool array of cell visibilities (big-endian bits, as stored)."""
    return np.packbits(np.asarray(visible, dtype=bool), axis=1)


def _check_res(res) -> int:
    if isinstance(res, (bool, np.bool_)) or not isinstance(res, (int, np.integer)):
        raise TypeError(f"res must be an integer, got {res!r}")
    if not MIN_RES <= res <= MAX_RES:
        raise ValueError(f"res must be between {MIN_RES} and {MAX_RES}, got {res}")
    return int(res)


def _unit(direction, name="direction") -> np.ndarray:
    s = np.asarray(direction, dtype=np.float64).reshape(-1)
    if s.shape != (3,) or not np.isfinite(s).all():
        raise ValueError(f"{name} must be a finite 3-vector, got {direction!r}")
    n = float(np.linalg.norm(s))
    if not n > 0:
        raise ValueError(f"{name} must be non-zero")
    return s / n


def _check_radius(radius) -> float:
    r = float(radius)
    if not (math.isfinite(r) and 0.0 <= r <= math.pi / 2):
        raise ValueError(f"radius must be between 0 and pi/2 radians, got {radius!r}")
    return r


def disk_points(direction, radius: float, res: int) -> np.ndarray:
    """(K, 3) unit directions covering the disk of half-angle ``radius`` about ``direction`` evenly.

    K = ⌈π (2 radius / spacing)²⌉ clipped to [1, :data:`MAX_DISK_POINTS`]
    (spacing: :func:`cell_spacing`), so neighbouring points are at most about
    half a cell apart until the cap (:func:`sunflower`).

    >>> disk_points([0.0, 0.0, 1.0], 0.0, 32).tolist()
    [[0.0, 0.0, 1.0]]
    """
    r = _check_radius(radius)
    k = int(min(MAX_DISK_POINTS, max(1, math.ceil(math.pi * (2.0 * r / cell_spacing(_check_res(res))) ** 2))))
    return sunflower(direction, r, k)


def sunflower(direction, radius: float, k: int) -> np.ndarray:
    """(k, 3) unit directions evenly over the disk of half-angle ``radius`` about ``direction``.

    Point i sits at the angle radius·√((i + ½)/k) from the centre, turned by
    i times the golden angle (Vogel's sunflower); k = 1 is the centre.

    >>> sunflower([0.0, 0.0, 1.0], 0.1, 5).shape
    (5, 3)
    """
    s = _unit(direction)
    if k == 1:
        return s[None].copy()
    a = np.array([1.0, 0.0, 0.0]) if abs(s[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    t = np.cross(s, a)
    t /= np.linalg.norm(t)
    b = np.cross(s, t)
    i = np.arange(k)
    rho = float(radius) * np.sqrt((i + 0.5) / k)
    th = i * (math.pi * (3.0 - math.sqrt(5.0)))
    return (np.cos(rho)[:, None] * s
            + np.sin(rho)[:, None] * (np.cos(th)[:, None] * t + np.sin(th)[:, None] * b))


def bilinear_weights(dirs, res: int):
    """(cells (n, 4) int64, weights (n, 4) float64): the bilinear interpolation of the map at each direction.

    Texel centres sit at ((i + ½)/res); neighbours beyond the square's edge
    are folded back by :func:`wrap_cell`.  Each row's weights sum to 1.
    """
    res = _check_res(res)
    x = octa_encode(dirs) * res - 0.5
    i0 = np.floor(x).astype(np.int64)
    f = x - i0
    cells, w = [], []
    for du in (0, 1):
        for dv in (0, 1):
            iu, iv = wrap_cell(i0[:, 0] + du, i0[:, 1] + dv, res)
            cells.append(iv * res + iu)
            w.append((f[:, 0] if du else 1.0 - f[:, 0]) * (f[:, 1] if dv else 1.0 - f[:, 1]))
    return np.stack(cells, axis=1), np.stack(w, axis=1)


def cell_weights(res: int, direction, radius: float):
    """(cells (m,) int64, weights (m,) float64 summing to 1): the filter of :meth:`VisibilityMaps.lookup`.

    The mean of :func:`bilinear_weights` over :func:`disk_points`, with each
    cell once.
    """
    cells, w = bilinear_weights(disk_points(direction, radius, res), res)
    u, inv = np.unique(cells.ravel(), return_inverse=True)
    wsum = np.bincount(inv, weights=w.ravel(), minlength=len(u)) / len(cells)
    keep = wsum > 0
    return u[keep], wsum[keep]


_BYTE_VALUES = np.arange(256, dtype=np.int64)


@dataclass
class VisibilityMaps:
    """Per-vertex visibility over the sphere, as equal-area octahedral bitmasks in the SH frame.

    Attributes
    ----------
    bits : (v, ⌈res²/8⌉) uint8
        Packed cell bits, 1 = unoccluded (see the module docstring for the bit order).
    res : int
        Cells per side of the map.
    """

    bits: np.ndarray
    res: int

    def __post_init__(self):
        self.res = _check_res(self.res)
        b = self.bits
        if not isinstance(b, np.ndarray) or b.dtype != np.uint8:
            raise TypeError(f"visibility bits must be a uint8 array, got {getattr(b, 'dtype', type(b).__name__)}")
        if b.ndim != 2 or b.shape[1] != map_bytes(self.res):
            raise ValueError(f"visibility bits have shape {b.shape}, expected (v, {map_bytes(self.res)}) for "
                             f"res {self.res}")

    @property
    def n_vertices(self) -> int:
        return int(self.bits.shape[0])

    @property
    def meta(self) -> dict:
        """``meta["visibility"]`` of a transfer file holding these maps."""
        return {"layout": LAYOUT, "res": self.res, "mapping": "equal-area octahedral (Clarberg 2008)",
                "bit_order": "cell iv*res+iu, numpy.packbits big-endian", "bytes_per_vertex": map_bytes(self.res)}

    def cells(self, cells: np.ndarray, index=None) -> np.ndarray:
        """(v, m) bool: the bits of the cells ``cells`` (m,) of every vertex (or of the vertices ``index``)."""
        cells = np.asarray(cells, dtype=np.int64)
        rows = self.bits if index is None else self.bits[np.asarray(index)]
        byte = rows[:, cells >> 3]
        return ((byte >> (7 - (cells & 7)).astype(np.uint8)) & 1).astype(bool)

    def unpack(self, index=None) -> np.ndarray:
        """(v, res²) bool: every cell of every vertex (or of the vertices ``index``)."""
        rows = self.bits if index is None else self.bits[np.asarray(index)]
        return np.unpackbits(rows, axis=1, count=self.res * self.res).astype(bool)

    def lookup(self, direction, radius: float, index=None) -> np.ndarray:
        """(v,) float64 in [0, 1]: the visible fraction of the disk of half-angle ``radius`` (rad) about
        ``direction`` (SH frame), filtered as the module docstring says; ``index`` picks vertices.

        >>> m = VisibilityMaps(np.full((2, 2), 255, np.uint8), 4)
        >>> m.lookup([0.0, 0.0, 1.0], 0.01).tolist()
        [1.0, 1.0]
        """
        cells, w = cell_weights(self.res, direction, radius)
        rows = self.bits if index is None else self.bits[np.asarray(index)]
        # per byte of the map that the light's cells fall in, a 256-entry table of the weighted sum of
        # its bits: one gather a byte instead of a float array of every cell of every vertex
        byte, shift = cells >> 3, 7 - (cells & 7)
        out = np.zeros(rows.shape[0])
        for b in np.unique(byte):
            sel = byte == b
            table = ((_BYTE_VALUES[:, None] >> shift[sel][None, :]) & 1) @ w[sel]  # (256,)
            out += table[rows[:, b]]
        return out

    def lookup_many(self, directions, radii, index=None) -> np.ndarray:
        """(v, k) float64: :meth:`lookup` for k lights, ``directions`` (k, 3) and ``radii`` (k,) rad."""
        d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
        r = np.broadcast_to(np.asarray(radii, dtype=np.float64), (len(d),))
        n = self.n_vertices if index is None else len(np.asarray(index))
        out = np.zeros((n, len(d)))
        for k in range(len(d)):
            out[:, k] = self.lookup(d[k], float(r[k]), index)
        return out

    def subset(self, index) -> VisibilityMaps:
        """The maps of the vertices ``index`` only."""
        return VisibilityMaps(np.ascontiguousarray(self.bits[np.asarray(index)]), self.res)


def from_meta(bits, meta_vis, n_vertices: int, path=None) -> VisibilityMaps:
    """The :class:`VisibilityMaps` a transfer file stores (``bits`` and its ``meta["visibility"]``), checked.

    Raises :class:`PrtbakeError` (one line, naming ``path``) for an unknown
    layout, a bad resolution, or bits of the wrong dtype or shape.
    """
    where = f"{path}: " if path else ""
    if not isinstance(meta_vis, dict):
        raise PrtbakeError(f"{where}meta visibility must be an object, got {type(meta_vis).__name__}")
    if meta_vis.get("layout") != LAYOUT:
        raise PrtbakeError(f"{where}visibility layout {meta_vis.get('layout')!r} is unknown (expected {LAYOUT!r})")
    res = meta_vis.get("res")
    if isinstance(res, bool) or not isinstance(res, int) or not MIN_RES <= res <= MAX_RES:
        raise PrtbakeError(f"{where}visibility res must be an integer between {MIN_RES} and {MAX_RES}, got {res!r}")
    b = np.asarray(bits)
    if b.dtype != np.uint8:
        raise PrtbakeError(f"{where}visibility must be uint8, got {b.dtype}")
    if b.shape != (n_vertices, map_bytes(res)):
        raise PrtbakeError(f"{where}visibility has shape {b.shape}, expected ({n_vertices}, {map_bytes(res)}) for "
                           f"{n_vertices} vertices at res {res}")
    return VisibilityMaps(np.ascontiguousarray(b), res)
