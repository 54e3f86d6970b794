"""Transfer files: the baker's output, saved as ``.npz`` or ``.glb`` and loaded back.

``.npz`` (read with ``numpy.load(path, allow_pickle=False)``) holds

==================  ===========================  ======================================
key                 dtype, shape                 meaning
==================  ===========================  ======================================
``transfer``        float32 (v, c) or (v, 3, c)  SH transfer in the SH frame, ρ/π folded
                                                 in: (v, c) when every albedo is grey,
                                                 (v, 3, c) (R, G, B) otherwise
``vertices``        float64 (v, 3)               world positions, as loaded
``faces``           int64 (f, 3)                 triangles
``normals``         float64 (v, 3)               unit normals used by the bake (world)
``albedo``          float32 (v, 3)               linear RGB albedo used by the bake
``vertex_node``     int64 (v,)                   index into ``meta["node_names"]``
``vertex_index``    int64 (v,)                   index of the vertex within that node
                                                 in the source file (see
                                                 :mod:`prtbake.mesh`)
``meta``            JSON string                  see :data:`REQUIRED_META`
``visibility``      uint8 (v, ⌈N²/8⌉)            optional (``bake --visibility``): per-vertex
                                                 visibility bitmasks over the sphere,
                                                 ``meta["visibility"]`` = {"layout":
                                                 "octahedral", "res": N, ...}; see
                                                 :mod:`prtbake.visibility`
``transfer_matrix`` float32 (v, c, c)            ``mode="glossy"`` only: the transfer
                                                 matrix M_ij = ∫_{H+} V y_i y_j, SH
                                                 frame (:mod:`prtbake.bake.glossy`);
                                                 ``meta["glossy"]`` has the material
==================  ===========================  ======================================

A bake with ``meta["albedo"] == "texture"`` (exit radiance = ρ(x) · (T · L))
also holds its :class:`prtbake.texture.Texturing` as ``texture_st`` (v, 2),
``texture_tex`` (v,), ``texture_base`` (v, 3), ``texture_wrap`` (k, 2) and
``texture_image0`` … (H, W, 3) uint8 sRGB.  Its ``.glb`` keeps them as glTF
does: one primitive per texture (and one for the untextured faces) with
``TEXCOORD_0``, a ``baseColorTexture`` material with the sampler's wrap
modes and the embedded PNG (``baseColorFactor`` the multiplier where it is
one colour over the group), the untextured faces' albedo as ``COLOR_0``,
the exact multiplier as ``_BASE`` (VEC3 float32), and ``_ORDER``
(SCALAR float32) giving each vertex's row in the baked mesh, so that the
loader puts the vertices back in their order.

``.glb`` holds the mesh (positions, normals) with the transfer as custom
vertex attributes ``_TRANSFER0``, ``_TRANSFER1``, … (VEC4 float32: the c
coefficients, 4 per attribute, the last padded with zeros; a coloured
transfer is stored channel-major, all of R's coefficients, then G's, then
B's, so ``3c`` values), the albedo as ``_ALBEDO`` (VEC3 float32), the
vertex map as ``_VERTEX_NODE`` / ``_VERTEX_INDEX`` (SCALAR float32, exact
below 2²⁴), the visibility maps (when baked) as ``_VISIBILITY0``, … (VEC4
uint8: the map's bytes, 4 per attribute, zero-padded), and the meta dict in
the scene's ``extras["prtbake"]``.  ``meta["glb_layout"]`` records the
packing.

Every file is written through :func:`prtbake.io.atomic_output`: an
interrupted save never leaves a partial file and never clobbers an existing
one.  :func:`load_transfer` checks the format, version, SH convention,
shapes and the mesh hash, and :meth:`TransferFile.check_mesh` refuses a
mesh that is not the one baked.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import PrtbakeError
from .io import atomic_output, write_npz
from .visibility import VisibilityMaps, from_meta

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "SH_CONVENTION",
    "REQUIRED_META",
    "SUFFIXES",
    "TransferFile",
    "mesh_hash",
    "validate_meta",
    "save_transfer",
    "load_transfer",
]

FORMAT = "prtbake-transfer"
FORMAT_VERSION = 1
#: real SH without the Condon–Shortley phase, index l(l+1)+m (docs/conventions.md)
SH_CONVENTION = "real-noCS-l(l+1)+m"
#: keys every transfer file's meta carries
REQUIRED_META = ("format", "format_version", "n_bands", "mode", "bounces", "samples", "sampler", "seed",
                 "up", "sh_convention", "prtbake_version", "mesh_hash", "source")
#: output formats by file suffix
SUFFIXES = (".npz", ".glb")
#: float32 represents every integer below 2**24 exactly (the glb's vertex map)
_F32_EXACT_INT = 2**24


def mesh_hash(vertices, faces) -> str:
    """sha256 hex of ``vertices.astype('<f8').tobytes() + faces.astype('<i8').tobytes()``.

    >>> mesh_hash(np.zeros((3, 3)), np.array([[0, 1, 2]]))[:12]
    '78401a556ff6'
    """
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(vertices, dtype="<f8").tobytes())
    h.update(np.ascontiguousarray(faces, dtype="<i8").tobytes())
    return h.hexdigest()


def _fail(path, msg):
    return PrtbakeError(f"{path}: {msg}" if path else msg)


def validate_meta(meta, path=None) -> dict:
    """Check a transfer file's meta (dict or JSON string); return it as a dict.

    Raises :class:`PrtbakeError` naming what is wrong: not JSON, not a
    prtbake transfer, an unsupported ``format_version``, another SH
    convention, a missing key, or an invalid n_bands / up / mode.
    """
    if isinstance(meta, np.ndarray):
        meta = meta.item() if meta.shape == () else meta
    if isinstance(meta, (str, bytes)):
        try:
            meta = json.loads(meta)
        except json.JSONDecodeError as exc:
            raise _fail(path, f"meta is not valid JSON ({exc})") from None
    if not isinstance(meta, dict):
        raise _fail(path, f"meta must be a JSON object, got {type(meta).__name__}")
    if meta.get("format") != FORMAT:
        raise _fail(path, f"not a prtbake transfer file (meta format {meta.get('format')!r}, expected {FORMAT!r})")
    if meta.get("format_version") != FORMAT_VERSION:
        raise _fail(path, f"transfer format_version {meta.get('format_version')!r} is not supported "
                          f"(this prtbake reads {FORMAT_VERSION})")
    if meta.get("sh_convention") != SH_CONVENTION:
        raise _fail(path, f"SH convention {meta.get('sh_convention')!r} is not {SH_CONVENTION!r}")
    missing = [k for k in REQUIRED_META if k not in meta]
    if missing:
        raise _fail(path, f"meta lacks {', '.join(missing)}")
    nb = meta["n_bands"]
    if isinstance(nb, bool) or not isinstance(nb, int) or nb < 1:
        raise _fail(path, f"meta n_bands must be a positive integer, got {nb!r}")
    if meta["up"] not in ("y", "z"):
        raise _fail(path, f"meta up must be 'y' or 'z', got {meta['up']!r}")
    if meta["mode"] not in ("unshadowed", "shadowed", "interreflected", "glossy"):
        raise _fail(path, f"meta mode {meta['mode']!r} is unknown")
    return meta


@dataclass
class TransferFile:
    """A bake: per-vertex transfer plus the mesh it belongs to.

    Attributes
    ----------
    transfer : (v, c) or (v, 3, c) float32
        SH-frame transfer, ρ/π included (exit radiance = transfer · L).
    vertices : (v, 3) float64
    faces : (f, 3) int64
    normals : (v, 3) float64
    albedo : (v, 3) float32, linear RGB
    vertex_node, vertex_index : (v,) int64
    meta : dict (see :data:`REQUIRED_META`; ``node_names`` lists the nodes)
    texturing : prtbake.texture.Texturing or None
        The base-colour texture per point of an ``albedo="texture"`` bake.
    visibility : VisibilityMaps or None
        Per-vertex visibility maps (``bake --visibility``), described by
        ``meta["visibility"]``; None when not baked.
    """

    transfer: np.ndarray
    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    albedo: np.ndarray
    vertex_node: np.ndarray
    vertex_index: np.ndarray
    meta: dict = field(default_factory=dict)
    visibility: VisibilityMaps | None = None
    matrix: np.ndarray | None = None
    texturing: object = None

    @property
    def textured(self) -> bool:
        """Exit radiance is ρ(x) · (T · L): the receiving point's albedo is not in the transfer."""
        return self.meta.get("albedo") == "texture"

    def receiver_albedo(self) -> np.ndarray:
        """(v, 3) the factor that turns relit ``transfer · L`` into exit radiance at the vertices:
        the vertex albedo for a texture bake, ones otherwise."""
        v = self.vertices.shape[0]
        return np.asarray(self.albedo, dtype=np.float64) if self.textured else np.ones((v, 3))

    def with_vertex_albedo(self) -> "TransferFile":
        """This bake with each vertex's albedo folded back into its transfer (the vertex route's
        layout and meaning, exit radiance = transfer · L), for consumers that interpolate per-vertex
        radiance; self when it is not a texture bake."""
        if not self.textured:
            return self
        rho = np.asarray(self.albedo, dtype=np.float64)
        t = np.asarray(self.transfer, dtype=np.float64)
        grey = bool(np.all(rho[:, 0] == rho[:, 1]) and np.all(rho[:, 1] == rho[:, 2]))
        if t.ndim == 2:
            folded = t * rho[:, :1] if grey else t[:, None, :] * rho[:, :, None]
        else:
            folded = t * rho[:, :, None]
        meta = dict(self.meta)
        meta["albedo"] = "grey" if folded.ndim == 2 else "coloured"
        meta["albedo_folded_from"] = "texture"
        return TransferFile(transfer=folded.astype(np.float32), vertices=self.vertices, faces=self.faces,
                            normals=self.normals, albedo=self.albedo, vertex_node=self.vertex_node,
                            vertex_index=self.vertex_index, meta=meta)

    @property
    def n_bands(self) -> int:
        return int(self.meta["n_bands"])

    @property
    def up(self) -> str:
        return str(self.meta["up"])

    @property
    def coloured(self) -> bool:
        return self.transfer.ndim == 3

    def check_mesh(self, vertices, faces) -> None:
        """Raise :class:`PrtbakeError` unless (vertices, faces) is the mesh this transfer was baked for."""
        h = mesh_hash(vertices, faces)
        if h != self.meta.get("mesh_hash"):
            raise PrtbakeError(
                f"the transfer was baked for a different mesh (mesh hash {str(self.meta.get('mesh_hash'))[:12]}…, "
                f"this mesh {h[:12]}…; {np.shape(vertices)[0]} vertices vs {self.vertices.shape[0]}): "
                "bake this mesh first")

    def check_up(self, up: str) -> None:
        """Raise :class:`PrtbakeError` unless the transfer was baked with up axis ``up``."""
        if up != self.up:
            raise PrtbakeError(f"the transfer was baked with --up {self.up}, not --up {up}")

    def validate(self, path=None) -> "TransferFile":
        """Check shapes, dtypes, finiteness and meta consistency; return self."""
        validate_meta(self.meta, path)
        v = self.vertices.shape[0]
        c = self.n_bands ** 2
        t = self.transfer
        if t.ndim == 2:
            ok = t.shape == (v, c)
        else:
            ok = t.ndim == 3 and t.shape == (v, 3, c)
        if not ok:
            raise _fail(path, f"transfer has shape {t.shape}, expected ({v}, {c}) or ({v}, 3, {c}) "
                              f"for {v} vertices and n_bands {self.n_bands}")
        for name, arr, shape in (("vertices", self.vertices, (v, 3)), ("normals", self.normals, (v, 3)),
                                 ("albedo", self.albedo, (v, 3)), ("vertex_node", self.vertex_node, (v,)),
                                 ("vertex_index", self.vertex_index, (v,))):
            if arr.shape != shape:
                raise _fail(path, f"{name} has shape {arr.shape}, expected {shape}")
        if self.faces.ndim != 2 or self.faces.shape[1] != 3:
            raise _fail(path, f"faces has shape {self.faces.shape}, expected (f, 3)")
        if self.faces.size and (self.faces.min() < 0 or self.faces.max() >= v):
            raise _fail(path, "faces index vertices out of range")
        if self.textured and self.texturing is None:
            raise _fail(path, "meta albedo is 'texture' but the file holds no texture")
        if self.texturing is not None and self.texturing.n_vertices != v:
            raise _fail(path, f"texturing has {self.texturing.n_vertices} vertices, the mesh {v}")
        vis = self.visibility
        if vis is not None:
            from_meta(vis.bits, self.meta.get("visibility"), v, path)
            if int(self.meta["visibility"]["res"]) != vis.res:
                raise _fail(path, f"meta visibility res {self.meta['visibility']['res']} is not the maps' {vis.res}")
        elif "visibility" in self.meta:
            raise _fail(path, "meta describes visibility maps that the file does not hold")
        if (self.matrix is not None) != (self.meta.get("mode") == "glossy"):
            raise _fail(path, "a glossy transfer needs its transfer_matrix, and only a glossy one has one")
        if self.matrix is not None and (self.matrix.shape != (v, c, c) or not np.isfinite(self.matrix).all()):
            raise _fail(path, f"transfer_matrix has shape {self.matrix.shape} (or holds NaN or Inf), expected "
                              f"finite ({v}, {c}, {c})")
        if not np.isfinite(t).all():
            bad = np.flatnonzero(~np.isfinite(t.reshape(v, -1)).all(axis=1))
            raise _fail(path, f"transfer of vertex {int(bad[0])}" + (f" (and {bad.size - 1} more)" if bad.size > 1
                                                                     else "") + " holds NaN or Inf")
        return self


# ----------------------------------------------------------------------------
# saving
# ----------------------------------------------------------------------------
def _suffix(path) -> str:
    s = Path(path).suffix.lower()
    if s not in SUFFIXES:
        raise PrtbakeError(f"unknown output format {Path(path).suffix or '(no suffix)'!r} for {path}: "
                           f"use {' or '.join(SUFFIXES)}")
    return s


def _arrays(result: TransferFile) -> dict:
    meta = dict(result.meta)
    meta.setdefault("mesh_hash", mesh_hash(result.vertices, result.faces))
    return {
        "transfer": np.ascontiguousarray(result.transfer, dtype=np.float32),
        "vertices": np.ascontiguousarray(result.vertices, dtype=np.float64),
        "faces": np.ascontiguousarray(result.faces, dtype=np.int64),
        "normals": np.ascontiguousarray(result.normals, dtype=np.float64),
        "albedo": np.ascontiguousarray(result.albedo, dtype=np.float32),
        "vertex_node": np.ascontiguousarray(result.vertex_node, dtype=np.int64),
        "vertex_index": np.ascontiguousarray(result.vertex_index, dtype=np.int64),
        "meta": meta,
        "texturing": getattr(result, "texturing", None),
        "visibility": result.visibility,
        **({} if result.matrix is None else {"matrix": np.ascontiguousarray(result.matrix, dtype=np.float32)}),
    }


def save_transfer(path, result: TransferFile) -> Path:
    """Write ``result`` to ``path`` (``.npz`` or ``.glb``, by suffix) atomically; return the path.

    The result is validated first: nothing is written for an inconsistent
    result, and an existing file at ``path`` survives any failure.
    """
    path = Path(path)
    suffix = _suffix(path)
    a = _arrays(result)
    TransferFile(**a).validate()
    if a["meta"]["mesh_hash"] != mesh_hash(a["vertices"], a["faces"]):
        raise PrtbakeError("result meta mesh_hash does not match its vertices and faces")
    with atomic_output(path) as tmp:
        if suffix == ".npz":
            meta = json.dumps(a.pop("meta"), sort_keys=True, allow_nan=False)
            tex = a.pop("texturing")
            if tex is not None:
                a.update(tex.to_arrays())
            vis = a.pop("visibility")
            if vis is not None:  # a key only when baked: files without maps stay byte-identical
                a["visibility"] = np.ascontiguousarray(vis.bits, dtype=np.uint8)
            if "matrix" in a:
                a["transfer_matrix"] = a.pop("matrix")
            with open(tmp, "wb") as fh:
                write_npz(fh, {"meta": np.array(meta), **a})
        else:
            Path(tmp).write_bytes(_glb_bytes(a))
    return path


def _pack_vec4(flat: np.ndarray, dtype=np.float32) -> list:
    """(v, k) → list of (v, 4) ``dtype`` blocks, the last zero-padded."""
    v, k = flat.shape
    n = -(-k // 4)
    padded = np.zeros((v, 4 * n), dtype=dtype)
    padded[:, :k] = flat
    return [np.ascontiguousarray(padded[:, 4 * i: 4 * i + 4]) for i in range(n)]


def _glb_bytes(a: dict) -> bytes:
    import trimesh

    t = a["transfer"]
    v = t.shape[0]
    flat = t.reshape(v, -1)  # (v, c) or (v, 3c) channel-major
    blocks = _pack_vec4(flat)
    attrs = {f"_TRANSFER{i}": b for i, b in enumerate(blocks)}
    attrs["_ALBEDO"] = a["albedo"].astype(np.float32)
    if v < _F32_EXACT_INT and (a["vertex_index"].max(initial=0) < _F32_EXACT_INT):
        attrs["_VERTEX_NODE"] = a["vertex_node"].astype(np.float32)
        attrs["_VERTEX_INDEX"] = a["vertex_index"].astype(np.float32)
    vis = a.get("visibility")
    vis_names = []
    if vis is not None:
        vb = _pack_vec4(vis.bits, np.uint8)
        vis_names = [f"_VISIBILITY{i}" for i in range(len(vb))]
        attrs.update(zip(vis_names, vb))
    meta = dict(a["meta"])
    meta["glb_layout"] = {
        "attributes": [f"_TRANSFER{i}" for i in range(len(blocks))],
        "coefficients": int(flat.shape[1]),
        "channels": 3 if t.ndim == 3 else 1,
        "order": "channel-major (R coefficients, then G, then B)" if t.ndim == 3 else "coefficients",
        "padding": "zeros",
    }
    if vis_names:
        meta["glb_layout"]["visibility_attributes"] = vis_names
    if a.get("matrix") is not None:  # glossy: the (c, c) matrix row-major, c²/4 VEC4 float32 attributes
        mb = _pack_vec4(a["matrix"].reshape(v, -1))
        names = [f"_MATRIX{i}" for i in range(len(mb))]
        attrs.update(zip(names, mb))
        meta["glb_layout"]["matrix_attributes"] = names
    tex = a.get("texturing")
    if tex is not None:
        from .texture_files import textured_glb_bytes

        return textured_glb_bytes(a, attrs, meta, tex)
    mesh = trimesh.Trimesh(vertices=a["vertices"], faces=a["faces"], vertex_normals=a["normals"],
                           vertex_attributes=attrs, process=False, validate=False)
    scene = trimesh.Scene(mesh)
    scene.metadata["prtbake"] = meta  # exported as scenes[0].extras
    return trimesh.exchange.gltf.export_glb(scene, include_normals=True)


# ----------------------------------------------------------------------------
# loading
# ----------------------------------------------------------------------------
_NPZ_KEYS = ("transfer", "vertices", "faces", "normals", "albedo", "vertex_node", "vertex_index", "meta")


def load_transfer(path) -> TransferFile:
    """Load a transfer file written by :func:`save_transfer` (``.npz`` or ``.glb``).

    Raises :class:`PrtbakeError` for a missing key, a wrong meta (see
    :func:`validate_meta`), inconsistent shapes, or (``.npz``) stored
    vertices/faces whose hash is not the meta's ``mesh_hash``.  A ``.glb``
    stores positions in float32, so its ``vertices`` are the float32 values
    and only the meta's hash (of the baked float64 mesh) is kept.  A
    compressed ``.npz`` (:mod:`prtbake.compress`) loads as a
    :class:`prtbake.compress.CompressedTransferFile`, which relights itself.
    """
    path = Path(path)
    suffix = _suffix(path)
    if not path.is_file():
        raise FileNotFoundError(f"transfer file not found: {path}")
    if suffix == ".npz":
        try:
            with np.load(path, allow_pickle=False) as z:
                if "transfer" not in z.files and "cpca_weights" in z.files:
                    from .compress import load_compressed  # a CPCA file, relit from its compressed form

                    return load_compressed(path, z)
                missing = [k for k in _NPZ_KEYS if k not in z.files]
                if missing:
                    raise _fail(path, f"not a prtbake transfer file (no {', '.join(missing)})")
                d = {k: z[k] for k in _NPZ_KEYS}
                from .texture import Texturing

                d["texturing"] = Texturing.from_arrays(z)
                vis_bits = z["visibility"] if "visibility" in z.files else None
                if "transfer_matrix" in z.files:
                    d["matrix"] = z["transfer_matrix"]
        except (ValueError, OSError, EOFError) as exc:
            if isinstance(exc, PrtbakeError):
                raise
            raise _fail(path, f"cannot read as .npz ({exc})") from None
        meta = validate_meta(str(d.pop("meta")), path)
        vis = _visibility(vis_bits, meta, d["vertices"].shape[0], path)
        tf = TransferFile(meta=meta, visibility=vis, **d).validate(path)
        if mesh_hash(tf.vertices, tf.faces) != meta["mesh_hash"]:
            raise _fail(path, "stored vertices/faces do not match the meta's mesh_hash (the file is corrupt)")
        return tf
    return _load_glb(path)


def _visibility(bits, meta: dict, v: int, path) -> VisibilityMaps | None:
    """The maps a file holds (``bits`` None: none), checked against ``meta["visibility"]``."""
    if bits is None:
        if "visibility" in meta:
            raise _fail(path, "meta describes visibility maps that the file does not hold")
        return None
    if "visibility" not in meta:
        raise _fail(path, "the file holds visibility maps but its meta has no visibility entry")
    return from_meta(bits, meta["visibility"], v, path)


def _load_glb(path: Path) -> TransferFile:
    import trimesh

    try:
        scene = trimesh.load(path, process=False, force="scene")
    except Exception as exc:  # trimesh raises many types for a bad file
        raise _fail(path, f"cannot read as .glb ({exc})") from None
    meta = (scene.metadata or {}).get("prtbake")
    if meta is None:
        raise _fail(path, "not a prtbake transfer .glb (no extras.prtbake)")
    meta = validate_meta(meta, path)
    if "compression" in meta:  # a CPCA .glb (prtbake.compress_glb), relit from its compressed form
        from .compress_glb import load_compressed_glb

        return load_compressed_glb(path, scene, meta)
    layout = meta.get("glb_layout", {})
    texturing = None
    if "texture_groups" in layout:
        from .texture_files import merge_texture_groups

        m, texturing = merge_texture_groups(scene, layout, path)
    else:
        geoms = list(scene.geometry.values())
        if len(geoms) != 1:
            raise _fail(path, f"expected one mesh, found {len(geoms)}")
        m = geoms[0]
    attrs = m.vertex_attributes
    names = layout.get("attributes", [])
    if not names or any(n not in attrs for n in names):
        raise _fail(path, f"missing transfer attributes {names}")
    v = len(m.vertices)
    flat = np.concatenate([np.asarray(attrs[n], dtype=np.float32).reshape(v, -1) for n in names], axis=1)
    k = int(layout["coefficients"])
    t = flat[:, :k]
    if int(layout.get("channels", 1)) == 3:
        t = t.reshape(v, 3, k // 3)
    vis_bits = None
    vis_names = layout.get("visibility_attributes")
    if vis_names is not None or "visibility" in meta:
        if not vis_names or any(n not in attrs for n in vis_names):
            raise _fail(path, f"missing visibility attributes {vis_names}")
        res = meta.get("visibility", {}).get("res") if isinstance(meta.get("visibility"), dict) else None
        flat_v = np.concatenate([np.asarray(attrs[n]).reshape(v, -1) for n in vis_names], axis=1)
        if flat_v.dtype != np.uint8:
            raise _fail(path, f"visibility attributes must be uint8, got {flat_v.dtype}")
        nbytes = -(-res * res // 8) if isinstance(res, int) and not isinstance(res, bool) and res > 0 \
            else flat_v.shape[1]
        vis_bits = np.ascontiguousarray(flat_v[:, :nbytes])
    vis = _visibility(vis_bits, meta, v, path)
    matrix = None
    m_names = layout.get("matrix_attributes")
    if m_names is not None or meta.get("mode") == "glossy":
        if not m_names or any(n not in attrs for n in m_names):
            raise _fail(path, f"missing transfer matrix attributes {m_names}")
        c = int(meta["n_bands"]) ** 2
        flat_m = np.concatenate([np.asarray(attrs[n], dtype=np.float32).reshape(v, -1) for n in m_names], axis=1)
        if flat_m.shape[1] < c * c:
            raise _fail(path, f"transfer matrix attributes hold {flat_m.shape[1]} floats a vertex, expected {c * c}")
        matrix = np.ascontiguousarray(flat_m[:, :c * c]).reshape(v, c, c)
    node = attrs.get("_VERTEX_NODE")
    index = attrs.get("_VERTEX_INDEX")
    tf = TransferFile(
        transfer=np.ascontiguousarray(t, dtype=np.float32),
        vertices=np.asarray(m.vertices, dtype=np.float64),
        faces=np.asarray(m.faces, dtype=np.int64),
        normals=np.asarray(m.vertex_normals, dtype=np.float64),
        albedo=np.asarray(attrs.get("_ALBEDO", np.full((v, 3), np.nan)), dtype=np.float32).reshape(v, 3),
        vertex_node=np.zeros(v, np.int64) if node is None else np.rint(np.ravel(node)).astype(np.int64),
        vertex_index=np.arange(v, dtype=np.int64) if index is None else np.rint(np.ravel(index)).astype(np.int64),
        meta=meta,
        visibility=vis, texturing=texturing, matrix=matrix,
    )
    return tf.validate(path)
