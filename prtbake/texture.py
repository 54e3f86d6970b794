"""Base-colour textures per point: the albedo ρ(x) of a textured surface, sampled where it is seen.

A :class:`Texturing` holds what a textured mesh needs to give the albedo at
any point of its surface, not only at its vertices:

* ``st`` (v, 2) float64: each vertex's texture coordinates in the image's
  own frame (glTF's convention: s to the right, t *down*, (0, 0) the
  image's top-left corner), after the material's ``KHR_texture_transform``.
  The transform is affine, so transforming at the vertices and then
  interpolating equals interpolating and then transforming.
* ``tex`` (v,) int64: the texture of the vertex's material (−1: none).  A
  face takes the texture of its first corner; every loader keeps one
  material per part, so all three corners agree.
* ``base`` (v, 3) float64: the linear multiplier of the texture
  (``baseColorFactor`` × ``COLOR_0`` for glTF, ``Kd`` for OBJ).
* ``textures``: :class:`Texture` images (8-bit, sRGB-encoded as glTF and
  MTL files store them) with their wrap modes.

Sampling (:meth:`Texture.sample`) is bilinear between texel centres (glTF's
``LINEAR`` magnification; mip-maps are not used: a bake and a render look
at a texture from far fewer pixels than it has only for small images), each
texel decoded sRGB → linear before it is filtered, and the wrap mode per
axis as glTF defines it: ``REPEAT`` (10497), ``CLAMP_TO_EDGE`` (33071),
``MIRRORED_REPEAT`` (33648).  An OBJ's ``map_Kd`` repeats.

The albedo at a point with texture coordinates st on a face of texture k is
``base · sample_k(st)``, clamped to [0, 1] as the vertex albedo is (an albedo
above 1 would create energy).
"""

from __future__ import annotations

import io
from dataclasses import dataclass, field

import numpy as np

__all__ = ["REPEAT", "CLAMP_TO_EDGE", "MIRRORED_REPEAT", "WRAP_MODES", "Texture", "Texturing",
           "texture_transform_matrix", "apply_texture_transform", "srgb8_to_linear"]

REPEAT = 10497
CLAMP_TO_EDGE = 33071
MIRRORED_REPEAT = 33648
#: glTF sampler wrap enums → names
WRAP_MODES = {REPEAT: "repeat", CLAMP_TO_EDGE: "clamp", MIRRORED_REPEAT: "mirror"}


def srgb8_to_linear(img) -> np.ndarray:
    """IEC 61966-2-1 decoding of 8-bit sRGB values, float64 (the same arithmetic as
    :func:`prtbake.mesh.srgb_to_linear` of ``img / 255``)."""
    c = np.asarray(img, dtype=np.float64) / 255.0
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def texture_transform_matrix(offset=(0.0, 0.0), rotation: float = 0.0, scale=(1.0, 1.0)) -> np.ndarray:
    """(3, 3) KHR_texture_transform matrix, translation · rotation · scale, acting on (s, t, 1).

    The extension's GLSL fills ``mat3`` column by column, so its rotation is
    [[cos r, −sin r], [sin r, cos r]] in row-major form; with (s, t) in the
    image frame (t down) a positive r turns the coordinates from s towards t.

    >>> texture_transform_matrix((0.5, 0.0), 0.0, (2.0, 1.0)) @ [0.25, 0.5, 1.0]
    array([1. , 0.5, 1. ])
    """
    ox, oy = (float(x) for x in offset)
    sx, sy = (float(x) for x in scale)
    c, s = np.cos(float(rotation)), np.sin(float(rotation))
    T = np.array([[1.0, 0.0, ox], [0.0, 1.0, oy], [0.0, 0.0, 1.0]])
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    S = np.diag([sx, sy, 1.0])
    return T @ R @ S


def apply_texture_transform(st, matrix) -> np.ndarray:
    """(n, 2) coordinates ``st`` mapped by the (3, 3) affine ``matrix``."""
    st = np.asarray(st, dtype=np.float64)
    M = np.asarray(matrix, dtype=np.float64)
    return st @ M[:2, :2].T + M[:2, 2]


def _wrap(i: np.ndarray, n: int, mode: int) -> np.ndarray:
    """Texel indices ``i`` (any integers) folded into [0, n) by the glTF wrap ``mode``."""
    if mode == CLAMP_TO_EDGE:
        return np.clip(i, 0, n - 1)
    if mode == MIRRORED_REPEAT:
        p = i % (2 * n)
        return np.where(p < n, p, 2 * n - 1 - p)
    return i % n


@dataclass(frozen=True, eq=False)
class Texture:
    """One base-colour image and how it is sampled.

    Attributes
    ----------
    image : (H, W, 3) uint8
        sRGB-encoded RGB, row 0 the top (alpha, when the file has it, is dropped:
        the baker models no transparency).
    wrap_s, wrap_t : int
        glTF wrap enums (:data:`WRAP_MODES`) along s (columns) and t (rows).
    name : str
        Where it came from (for messages).
    """

    image: np.ndarray
    wrap_s: int = REPEAT
    wrap_t: int = REPEAT
    name: str = ""

    def __post_init__(self):
        img = np.asarray(self.image)
        if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3 or img.shape[0] < 1 or img.shape[1] < 1:
            raise ValueError(f"texture image must be (H, W, 3) uint8, got {img.shape} {img.dtype}")
        for k in ("wrap_s", "wrap_t"):
            if getattr(self, k) not in WRAP_MODES:
                raise ValueError(f"texture {k} must be one of {sorted(WRAP_MODES)}, got {getattr(self, k)!r}")
        object.__setattr__(self, "image", np.ascontiguousarray(img))

    @classmethod
    def from_pil(cls, image, wrap_s: int = REPEAT, wrap_t: int = REPEAT, name: str = "") -> "Texture":
        """A texture from a PIL image (any mode; converted to RGB)."""
        return cls(np.asarray(image.convert("RGB")), wrap_s, wrap_t, name)

    def png_bytes(self) -> bytes:
        """The image as PNG (lossless), for files that embed it."""
        from PIL import Image

        buf = io.BytesIO()
        Image.fromarray(self.image, "RGB").save(buf, format="PNG")
        return buf.getvalue()

    def sample(self, st) -> np.ndarray:
        """(n, 3) float64 linear RGB at image-frame coordinates ``st`` (n, 2): bilinear between texel
        centres, wrapped per axis, every texel decoded from sRGB before it is filtered.

        >>> t = Texture(np.array([[[0, 0, 0], [255, 255, 255]]], np.uint8), wrap_s=CLAMP_TO_EDGE)
        >>> t.sample([[0.5, 0.5], [0.0, 0.5], [1.0, 0.5]])[:, 0].tolist()
        [0.5, 0.0, 1.0]
        """
        img = self.image
        h, w = img.shape[:2]
        st = np.asarray(st, dtype=np.float64).reshape(-1, 2)
        x = st[:, 0] * w - 0.5
        y = st[:, 1] * h - 0.5
        x0 = np.floor(x)
        y0 = np.floor(y)
        fx = (x - x0)[:, None]
        fy = (y - y0)[:, None]
        x0 = x0.astype(np.int64)
        y0 = y0.astype(np.int64)
        xs = (_wrap(x0, w, self.wrap_s), _wrap(x0 + 1, w, self.wrap_s))
        ys = (_wrap(y0, h, self.wrap_t), _wrap(y0 + 1, h, self.wrap_t))

        def texel(yy, xx):
            return srgb8_to_linear(img[yy, xx])

        top = texel(ys[0], xs[0]) * (1 - fx) + texel(ys[0], xs[1]) * fx
        bot = texel(ys[1], xs[0]) * (1 - fx) + texel(ys[1], xs[1]) * fx
        return top * (1 - fy) + bot * fy


@dataclass(eq=False)
class Texturing:
    """Per-vertex texture coordinates, texture choice and multiplier of a textured mesh (module docstring).

    Attributes
    ----------
    st : (v, 2) float64, image-frame coordinates after the texture transform
    tex : (v,) int64, index into ``textures`` or −1
    base : (v, 3) float64, linear multiplier
    textures : list of :class:`Texture`
    """

    st: np.ndarray
    tex: np.ndarray
    base: np.ndarray
    textures: list = field(default_factory=list)

    def __post_init__(self):
        self.st = np.asarray(self.st, dtype=np.float64)
        self.tex = np.asarray(self.tex, dtype=np.int64)
        self.base = np.asarray(self.base, dtype=np.float64)
        v = len(self.st)
        if self.st.shape != (v, 2) or self.tex.shape != (v,) or self.base.shape != (v, 3):
            raise ValueError(f"texturing st {self.st.shape}, tex {self.tex.shape} and base {self.base.shape} "
                             f"must be (v, 2), (v,) and (v, 3)")
        if v and (self.tex.min() < -1 or self.tex.max() >= len(self.textures)):
            raise ValueError(f"texturing tex indexes {len(self.textures)} textures, got {self.tex.min()}..{self.tex.max()}")

    @property
    def n_vertices(self) -> int:
        return int(len(self.st))

    def albedo_at_vertices(self) -> np.ndarray:
        """(v, 3) linear albedo at the vertices (unclamped): base × the texture at each vertex's st."""
        out = self.base.copy()
        for k, t in enumerate(self.textures):
            rows = np.flatnonzero(self.tex == k)
            if len(rows):
                out[rows] = out[rows] * t.sample(self.st[rows])
        return out

    def albedo_at(self, faces, prim, u, v) -> np.ndarray:
        """(n, 3) linear albedo in [0, 1] at points on faces ``faces[prim]`` with barycentrics (u, v):
        the interpolated ``base`` × the face's texture at the interpolated st."""
        f = np.asarray(faces, dtype=np.int64)[np.asarray(prim, dtype=np.int64)]
        u = np.asarray(u, dtype=np.float64)[:, None]
        v = np.asarray(v, dtype=np.float64)[:, None]
        w0 = 1.0 - u - v
        base = w0 * self.base[f[:, 0]] + u * self.base[f[:, 1]] + v * self.base[f[:, 2]]
        st = w0 * self.st[f[:, 0]] + u * self.st[f[:, 1]] + v * self.st[f[:, 2]]
        tex = self.tex[f[:, 0]]
        out = base
        for k, t in enumerate(self.textures):
            rows = np.flatnonzero(tex == k)
            if len(rows):
                out[rows] = out[rows] * t.sample(st[rows])
        return np.clip(out, 0.0, 1.0)

    @staticmethod
    def concatenate(parts: list, albedos: list) -> "Texturing | None":
        """One texturing for parts laid end to end; ``parts[i]`` None is an untextured part whose
        per-vertex albedo ``albedos[i]`` (n, 3) is its multiplier (texture −1).  Textures with the same
        image array and wrap modes are stored once.  None when no part is textured."""
        if all(p is None for p in parts):
            return None
        st, tex, base, textures = [], [], [], []
        index: dict = {}
        for p, alb in zip(parts, albedos):
            if p is None:
                n = len(alb)
                st.append(np.zeros((n, 2)))
                tex.append(np.full(n, -1, np.int64))
                base.append(np.asarray(alb, dtype=np.float64))
                continue
            remap = np.full(len(p.textures) + 1, -1, np.int64)
            for k, t in enumerate(p.textures):
                key = (id(t.image), t.wrap_s, t.wrap_t)
                if key not in index:
                    index[key] = len(textures)
                    textures.append(t)
                remap[k] = index[key]
            st.append(p.st)
            tex.append(remap[p.tex])  # remap[-1] is the trailing −1
            base.append(p.base)
        return Texturing(np.concatenate(st), np.concatenate(tex), np.concatenate(base), textures)

    # ------------------------------------------------------------------ storage
    def to_arrays(self, prefix: str = "texture_") -> dict:
        """Flat arrays for an ``.npz`` (:meth:`from_arrays` reads them back exactly)."""
        out = {f"{prefix}st": self.st, f"{prefix}tex": self.tex, f"{prefix}base": self.base,
               f"{prefix}wrap": np.array([[t.wrap_s, t.wrap_t] for t in self.textures], np.int64).reshape(-1, 2)}
        for k, t in enumerate(self.textures):
            out[f"{prefix}image{k}"] = t.image
        return out

    @classmethod
    def from_arrays(cls, arrays, prefix: str = "texture_") -> "Texturing | None":
        """The texturing stored by :meth:`to_arrays` in a mapping of arrays; None when it holds none."""
        keys = set(arrays.keys()) if hasattr(arrays, "keys") else set(arrays.files)
        if f"{prefix}st" not in keys:
            return None
        wrap = np.asarray(arrays[f"{prefix}wrap"]).reshape(-1, 2)
        textures = [Texture(np.asarray(arrays[f"{prefix}image{k}"]), int(wrap[k, 0]), int(wrap[k, 1]), f"texture {k}")
                    for k in range(len(wrap))]
        return cls(np.asarray(arrays[f"{prefix}st"]), np.asarray(arrays[f"{prefix}tex"]),
                   np.asarray(arrays[f"{prefix}base"]), textures)
