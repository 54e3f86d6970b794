"""Loading triangle meshes for baking: positions, faces, normals, linear albedo.

:func:`load_mesh` reads OBJ (+MTL), glTF/GLB, PLY, STL and OFF through
trimesh with ``process=False`` and returns a :class:`Mesh`.

Vertices
    Kept in the order and number trimesh returns with ``process=False``: no
    welding, no reordering.  What trimesh itself does to a file (and so what
    the mesh holds): OBJ drops ``v`` records no face uses and splits a
    vertex at UV/normal seams; PLY, STL, OFF and glTF keep the file's vertex
    arrays.  A glTF scene is flattened with its node transforms (world =
    node's global matrix); an instanced mesh gets one copy per node.  Each
    vertex records where it came from: ``vertex_node`` indexes
    ``node_names`` (glTF node, OBJ material group, or the file for a single
    mesh) and ``vertex_index`` is its index within that node's geometry as
    the file stores it — the glTF primitive's accessor index, the PLY/OFF
    vertex record, or for OBJ the 0-based index of the ``v`` record at that
    position (the first such record when positions repeat).

OBJ quirks repaired before trimesh parses the text
    trimesh ignores ``v<TAB>x y z`` lines and resolves negative (relative)
    face indices against the *final* vertex count; both corrupt, e.g.,
    McGuire's ``CornellBox-Original.obj``.  When an OBJ has tabs or negative
    indices its text is rewritten (tabs → spaces; each negative index −k of
    a ``v``/``vt``/``vn`` reference → the absolute index of the k-th last
    record *read so far*, as the OBJ specification defines) and then parsed.

Normals
    The file's vertex normals when present, re-normalised (the Stanford
    dragon's are not unit length).  A file normal that is zero, NaN or Inf
    is replaced by the computed one (counted in ``repairs``).  Without file
    normals: area-weighted smooth normals (Σ over a vertex's faces of
    cross(e₁, e₂), i.e. 2·area × face normal); a vertex split at a seam
    (several vertices of one node at one position) also takes the faces of
    its twins across every edge smoother than :data:`CREASE_ANGLE_DEG`, so
    seams do not show while hard edges (a box's 90° corners) stay hard.  (glTF asks for flat normals when a
    primitive has none; a per-vertex baker needs smooth ones.)

Albedo (linear RGB, per vertex)
    * glTF: ``baseColorFactor`` (read exactly from the file's JSON; default
      1 as the specification says) × ``baseColorTexture`` sampled bilinearly
      at the vertex UV after decoding sRGB to linear (the UV set the
      material's ``texCoord`` names, its ``KHR_texture_transform``, its
      sampler's wrap modes: :mod:`prtbake.material_files`, :mod:`prtbake.texture`),
      × ``COLOR_0`` (linear) when present.
    * OBJ: the material's ``Kd`` (× ``map_Kd`` at the UV, decoded from sRGB,
      wrap = repeat); ``load_mesh(texture=...)`` supplies the image of an OBJ
      or PLY whose file names none (Spot's OBJ has UVs and no MTL).
    * PLY/OFF/OBJ vertex colours (8-bit, taken as sRGB-encoded display
      colours and decoded).
    * otherwise :data:`DEFAULT_ALBEDO` grey.
    Values outside [0, 1] are clamped (counted in ``repairs``): an albedo
    above 1 would make interreflection create energy.

Texture per point
    A mesh with a base-colour texture also keeps it as ``texturing``
    (:class:`prtbake.texture.Texturing`): per-vertex texture coordinates,
    texture and multiplier, so that the albedo can be sampled at any point
    (``bake(albedo="texture")``, the per-pixel render and truth).

Materials the baker cannot model
    Emission, transmission, clearcoat, other ``KHR_materials_*`` extensions,
    alpha modes, normal maps; MTL ``Ke``, ``d``/``Tr``, bump maps: one line
    each in ``notes`` (:mod:`prtbake.material_files`), which the bake prints and
    records.

Bad input
    Missing file (FileNotFoundError), unknown suffix, a file trimesh cannot
    parse, no triangles, NaN/Inf coordinates, faces indexing missing
    vertices: :class:`PrtbakeError` with a one-line message.  Degenerate
    (zero-area) faces are kept (they carry no area, Embree never hits them);
    vertices that no non-degenerate face uses are ``orphan``: their normal
    is set to the up axis and the baker gives them zero transfer.
"""

from __future__ import annotations

import io
import json
import re
import struct
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import PrtbakeError
from .io.obj import NOT_PLAIN, UNKNOWN, read_plain_obj
from .material_files import (gltf_accessor, gltf_material_notes, gltf_texture_bindings, gltf_triangle_primitives,
                        mtl_material_notes)
from .texture import REPEAT, Texture, Texturing, apply_texture_transform

__all__ = ["DEFAULT_ALBEDO", "CREASE_ANGLE_DEG", "MESH_SUFFIXES", "Mesh", "load_mesh", "srgb_to_linear",
           "fix_obj_text", "area_weighted_normals"]

#: Albedo of a surface whose file says nothing about colour: 0.8 grey, the
#: usual "white" diffuse of test scenes (a real white paint reflects ~0.8).
DEFAULT_ALBEDO = 0.8
#: Split vertices (one position, several vertices: UV seams) are smoothed
#: across an edge whose two faces' normals differ by less than this; a
#: sharper edge is a crease and stays hard.  60° keeps a box's 90° edges
#: hard while joining seams of any mesh tessellated finer than ~6 faces per
#: radian of curvature (an icosphere of 80 faces has 41.8° between neighbours).
CREASE_ANGLE_DEG = 60.0
#: A file normal shorter than this is "zero" (not re-normalisable).
NORMAL_MIN_NORM = 1e-12
#: Suffixes load_mesh accepts (trimesh's loaders).
MESH_SUFFIXES = (".obj", ".ply", ".glb", ".gltf", ".stl", ".off")
UP_AXES = {"y": np.array([0.0, 1.0, 0.0]), "z": np.array([0.0, 0.0, 1.0])}


@dataclass
class Mesh:
    """A triangle mesh ready to bake (world units, linear colour).

    Attributes
    ----------
    vertices : (v, 3) float64
    faces : (f, 3) int64, counter-clockwise = front
    normals : (v, 3) float64, unit
    albedo : (v, 3) float64, linear RGB in [0, 1]
    vertex_node : (v,) int64, index into ``node_names``
    vertex_index : (v,) int64, index within the node's geometry in the file
    node_names : list of str
    up : {"y", "z"}, the world axis that is the SH pole
    orphan : (v,) bool, vertices no non-degenerate face uses (zero transfer)
    source : str, where it came from
    repairs : dict, what was repaired (counts), see :func:`load_mesh`
    normals_source : str, "file", "computed" or "file+computed"
    texturing : prtbake.texture.Texturing or None, the base-colour texture per point
    notes : list of str, material properties the baker does not model (one line each)
    """

    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    albedo: np.ndarray
    vertex_node: np.ndarray
    vertex_index: np.ndarray
    node_names: list
    up: str = "y"
    orphan: np.ndarray | None = None
    source: str = ""
    repairs: dict = field(default_factory=dict)
    normals_source: str = "computed"
    texturing: Texturing | None = None
    notes: list = field(default_factory=list)

    def __post_init__(self):
        if self.orphan is None:
            self.orphan = np.zeros(len(self.vertices), dtype=bool)

    @property
    def n_vertices(self) -> int:
        return int(self.vertices.shape[0])

    @property
    def grey(self) -> bool:
        """Every vertex's albedo has R = G = B (the transfer is then (v, c))."""
        a = self.albedo
        return bool(np.all(a[:, 0] == a[:, 1]) and np.all(a[:, 1] == a[:, 2]))

    @classmethod
    def from_arrays(cls, vertices, faces, normals=None, albedo=None, *, up: str = "y",
                    source: str = "arrays", texturing: Texturing | None = None) -> "Mesh":
        """A mesh from arrays (validated like a loaded file).

        Parameters
        ----------
        vertices : (v, 3) float
        faces : (f, 3) int
        normals : (v, 3) float, optional
            Re-normalised; zero/NaN rows are replaced by area-weighted ones.
            Default: area-weighted smooth normals.
        albedo : float, (3,) or (v, 3) float in [0, 1], optional
            Linear RGB; default :data:`DEFAULT_ALBEDO`, or with ``texturing``
            its albedo at the vertices (clamped to [0, 1]).
        texturing : prtbake.texture.Texturing, optional
            A base-colour texture per point (v vertices).

        >>> m = Mesh.from_arrays([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
        >>> m.normals.tolist(), m.grey
        ([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [0.0, 0.0, 1.0]], True)
        """
        v = np.asarray(vertices)
        if v.dtype.kind not in "fiu":
            raise TypeError(f"vertices must be a float array, got dtype {v.dtype}")
        v = v.astype(np.float64)
        if v.ndim != 2 or v.shape[1] != 3:
            raise ValueError(f"vertices must have shape (v, 3), got {v.shape}")
        f = np.asarray(faces)
        if f.size == 0:
            f = f.reshape(0, 3).astype(np.int64)
        if f.dtype.kind not in "iu":
            raise TypeError(f"faces must be an integer array, got dtype {f.dtype}")
        if f.ndim != 2 or f.shape[1] != 3:
            raise ValueError(f"faces must have shape (f, 3), got {f.shape}")
        nv = v.shape[0]
        if texturing is not None and texturing.n_vertices != nv:
            raise ValueError(f"texturing has {texturing.n_vertices} vertices, the mesh {nv}")
        if albedo is None and texturing is not None:
            alb = np.clip(texturing.albedo_at_vertices(), 0.0, 1.0)
        elif albedo is None:
            alb = np.full((nv, 3), DEFAULT_ALBEDO)
        else:
            a = np.asarray(albedo, dtype=np.float64)
            if a.ndim == 0:
                alb = np.full((nv, 3), float(a))
            elif a.shape == (3,):
                alb = np.tile(a, (nv, 1))
            elif a.shape == (nv, 3):
                alb = a.copy()
            else:
                raise ValueError(f"albedo must be a scalar, (3,) or ({nv}, 3), got {a.shape}")
            if not np.isfinite(alb).all() or alb.min() < 0 or alb.max() > 1:
                raise ValueError("albedo must be finite and within [0, 1] (linear reflectance)")
        n = None
        if normals is not None:
            n = np.asarray(normals, dtype=np.float64)
            if n.shape != (nv, 3):
                raise ValueError(f"normals must have shape ({nv}, 3), got {n.shape}")
        part = _Part(vertices=v, faces=f.astype(np.int64), normals=n, albedo=alb,
                     vertex_index=np.arange(nv), name=str(source), texturing=texturing)
        return _assemble([part], up=up, source=str(source), repairs={})

    def hash(self) -> str:
        """:func:`prtbake.transfer.mesh_hash` of this mesh."""
        from .transfer import mesh_hash

        return mesh_hash(self.vertices, self.faces)


# ----------------------------------------------------------------------------
# colour
# ----------------------------------------------------------------------------
def srgb_to_linear(c):
    """IEC 61966-2-1 sRGB decoding of values in [0, 1] (array in, float64 out).

    >>> srgb_to_linear([0.0, 0.5, 1.0]).round(6).tolist()
    [0.0, 0.214041, 1.0]
    """
    c = np.asarray(c, dtype=np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


# ----------------------------------------------------------------------------
# normals
# ----------------------------------------------------------------------------
def area_weighted_normals(vertices, faces) -> np.ndarray:
    """(v, 3) un-normalised Σ cross(v1 − v0, v2 − v0) over each vertex's faces."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    acc = np.zeros_like(v)
    for k in range(3):
        for a in range(3):
            acc[:, a] += np.bincount(f[:, k], weights=fn[:, a], minlength=len(v))
    return acc


def _face_cross(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """(F, 3) float64 cross(v1 − v0, v2 − v0) of each face: ``np.cross``'s products and differences, bit for bit,
    a coordinate column at a time (a third of its time: it gathers no (F, 3) rows)."""
    x, y, z = np.ascontiguousarray(v.T)
    f0, f1, f2 = f[:, 0], f[:, 1], f[:, 2]
    x0, y0, z0 = x[f0], y[f0], z[f0]
    ax, ay, az = x[f1] - x0, y[f1] - y0, z[f1] - z0
    bx, by, bz = x[f2] - x0, y[f2] - y0, z[f2] - z0
    return np.stack([ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx], axis=1)


def _unit(a: np.ndarray):
    """Rows normalised; (unit rows, ok mask) with ok = finite and non-zero."""
    norm = np.linalg.norm(a, axis=1)
    ok = np.isfinite(norm) & (norm > NORMAL_MIN_NORM) & np.isfinite(a).all(axis=1)
    out = np.zeros_like(a)
    out[ok] = a[ok] / norm[ok, None]
    return out, ok


def _seam_aware_normals(v: np.ndarray, f: np.ndarray, node: np.ndarray, fn: np.ndarray | None = None,
                        w: np.ndarray | None = None) -> np.ndarray:
    """Area-weighted vertex normals in which split vertices (same position,
    same node: UV or normal seams) are joined across smooth edges.

    Around each welded position the faces fall into smoothing fans: two
    faces sharing an edge (by position) are in one fan when their normals
    differ by less than :data:`CREASE_ANGLE_DEG`.  A vertex's normal is the
    area-weighted sum over every fan that holds one of its own faces.  A
    vertex that is not split gets exactly the plain area-weighted normal
    (all its faces); a split one gets the faces across a smooth seam too,
    while a hard edge (a box's 90° corner) stays hard.  ``fn``: the faces'
    :func:`_face_cross`, and ``w``: :func:`_weld_ids` of ``(v, node)``, when the caller has them.
    """
    F = len(f)
    fn = _face_cross(v, f) if fn is None else fn
    fu, _ = _unit(fn)
    w = _weld_ids(v, node) if w is None else w
    wf = w[f]
    # one entry per (face, edge k→k+1), keyed by the welded edge
    ea, eb = wf.ravel(), wf[:, [1, 2, 0]].ravel()
    face = np.repeat(np.arange(F), 3)
    ca = face * 3 + np.tile([0, 1, 2], F)
    cb = face * 3 + np.tile([1, 2, 0], F)
    lo, hi = np.minimum(ea, eb), np.maximum(ea, eb)
    # one int64 key per welded edge in the order a stable sort gives (lexsort((hi, lo))'s): made distinct by
    # the entry's index, a plain sort of the keys is that order at half the time of a stable argsort
    key = lo * (int(w.max()) + 1) + hi
    n_e = len(key)
    if n_e and int(key.max()) < (2**63 - 1) // n_e - 1:
        order = np.sort(key * n_e + np.arange(n_e)) % n_e
    else:
        order = np.argsort(key, kind="stable")
    # (the dels hold the peak memory of a large mesh down: each of these is 24 bytes a face)
    del key, wf, eb
    lo_s, hi_s = lo[order], hi[order]
    del lo, hi
    same = (lo_s[1:] == lo_s[:-1]) & (hi_s[1:] == hi_s[:-1])
    del lo_s, hi_s
    i, j = order[:-1][same], order[1:][same]
    del order, same
    smooth = np.einsum("ij,ij->i", fu[face[i]], fu[face[j]]) >= np.cos(np.radians(CREASE_ANGLE_DEG))
    i, j = i[smooth], j[smooth]
    aligned = ea[i] == ea[j]
    join_a = np.concatenate([ca[i], cb[i]])
    join_b = np.concatenate([np.where(aligned, ca[j], cb[j]), np.where(aligned, cb[j], ca[j])])
    del ea, ca, cb, i, j, aligned, smooth
    # the fans: connected components of the joins, each labelled by its smallest corner.  Every label
    # points to a smaller corner of its own component (a forest); each round hooks the larger root of
    # every join still between two roots under the smaller one, then points every corner at its root
    label = np.arange(3 * F)
    while len(join_a):
        ra, rb = label[join_a], label[join_b]
        apart = ra != rb
        if not apart.any():
            break
        join_a, join_b, ra, rb = join_a[apart], join_b[apart], ra[apart], rb[apart]
        np.minimum.at(label, np.maximum(ra, rb), np.minimum(ra, rb))
        while True:
            root = label[label]
            if np.array_equal(root, label):
                break
            label = root
    del join_a, join_b
    # bincount adds in input order, as ufunc.at does: the same sums, bit for bit
    # one coordinate at a time: the same weights in the same order as whole (3F, 3) rows, a third of the memory
    comp = np.stack([np.bincount(label, weights=fn[:, a][face], minlength=3 * F) for a in range(3)], axis=1)
    del face
    # the distinct (vertex, fan) pairs, sorted by vertex then fan, as one int64 key each
    pair = _sorted_unique(f.ravel().astype(np.int64) * (3 * F) + label)
    del label
    pv, pl = pair // (3 * F), pair % (3 * F)
    return np.stack([np.bincount(pv, weights=comp[:, a][pl], minlength=len(v)) for a in range(3)], axis=1)


def _sorted_unique(a: np.ndarray) -> np.ndarray:
    """``np.unique(a)`` of a 1-d array by one sort: numpy 2's hashing route is several times slower on
    int64 keys, and its first call imports ``numpy.ma``."""
    s = np.sort(a)
    keep = np.ones(len(s), dtype=bool)
    keep[1:] = s[1:] != s[:-1]
    return s[keep]


def _weld_ids(v: np.ndarray, node: np.ndarray) -> np.ndarray:
    """(v,) int64 rank of each row (x, y, z, node) among the distinct rows in lexicographic order.

    What ``np.unique(rows, axis=0, return_inverse=True)`` gives, with one
    lexsort of the columns instead of its sort of structured rows (5× faster
    on a 35k-vertex mesh).  Float compare, so −0.0 and 0.0 weld, as there.
    """
    n = len(v)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    one_node = node.min() == node.max()  # then the node key changes nothing: the sort is stable
    order = np.lexsort((v[:, 2], v[:, 1], v[:, 0]) if one_node else (node, v[:, 2], v[:, 1], v[:, 0]))
    s, sn = v[order], node[order]
    new = np.ones(n, dtype=bool)
    new[1:] = (s[1:] != s[:-1]).any(axis=1)
    if not one_node:
        new[1:] |= sn[1:] != sn[:-1]
    w = np.zeros(n, dtype=np.int64)
    w[order] = np.cumsum(new) - 1
    return w


# ----------------------------------------------------------------------------
# OBJ text repair
# ----------------------------------------------------------------------------
_NEG_INDEX = re.compile(r"^[ \t]*[flp][ \t][^\n]*[ \t/]-\d", re.MULTILINE)


def fix_obj_text(text: str) -> str:
    """Rewrite OBJ text so trimesh reads it as the OBJ specification means.

    Tabs become spaces, and every negative (relative) index in ``f``, ``l``
    and ``p`` lines becomes the absolute index it denotes at that point of
    the file (−1 = the last ``v``/``vt``/``vn`` record read so far).

    >>> print(fix_obj_text("v\\t0 0 0\\nv 1 0 0\\nv 0 1 0\\nf -3 -2 -1\\nv 0 0 1\\nf -4/1 -2 -1"))
    v 0 0 0
    v 1 0 0
    v 0 1 0
    f 1 2 3
    v 0 0 1
    f 1/1 3 4
    """
    counts = {"v": 0, "vt": 0, "vn": 0}
    slots = ("v", "vt", "vn")
    out = []
    for raw in text.replace("\t", " ").splitlines():
        s = raw.lstrip()
        head = s.split(" ", 1)[0]
        if head in counts:
            counts[head] += 1
            out.append(raw)
            continue
        if head in ("f", "l", "p") and "-" in s:
            toks = s.split()
            fixed = [head]
            for tok in toks[1:]:
                parts = tok.split("/")
                for j, p in enumerate(parts[:3]):
                    if p.startswith("-"):
                        try:
                            parts[j] = str(counts[slots[j]] + int(p) + 1)
                        except ValueError:
                            raise PrtbakeError(f"OBJ face index {p!r} is not an integer") from None
                fixed.append("/".join(parts))
            out.append(" ".join(fixed))
            continue
        out.append(raw)
    return "\n".join(out)


_V_LINE = re.compile(r"^[ \t]*v[ \t]+(\S+)[ \t]+(\S+)[ \t]+(\S+)", re.MULTILINE)


def _obj_v_records(text: str) -> np.ndarray:
    """(n, 3) float64 positions of the OBJ's ``v`` records, in file order."""
    rows = _V_LINE.findall(text)
    if not rows:
        return np.zeros((0, 3))
    try:
        return np.array(rows, dtype=np.float64)
    except ValueError:
        raise PrtbakeError("OBJ has a v record that is not three numbers") from None


def _plain_obj(text: str, path: Path, data: bytes | None = None) -> _Part | None:
    """The one part of an OBJ that holds only ``v x y z`` and triangle ``f a b c`` records (and comments), or None.

    What trimesh makes of such a file with ``process=False`` (checked
    array for array on the bunny, armadillo, teapot and Cornell box), without
    importing it: the ``v`` records some face uses, in file order, the faces
    renumbered to them, no normals, the default albedo, named after the
    file.  Any other record (``vt``, ``vn``, ``usemtl``, ``g``, a polygon, a
    ``v`` with colours) returns None, and trimesh reads the file.
    ASCII text with ``\n`` line breaks is read by
    :func:`prtbake.io.obj.read_plain_obj` (the same arrays, a third of the
    time); other text line by line here.  ``data``: the file's bytes, when
    ``text`` is their decoding (saves an ASCII copy of a large file).
    """
    if text.isascii():
        found = read_plain_obj(data if data is not None else text.encode("ascii"))
    else:
        found = UNKNOWN
    if found is UNKNOWN:
        found = _plain_obj_lines(text)
    if found is NOT_PLAIN:
        return None
    records, f = found
    f = f - 1
    if f.min() < 0 or f.max() >= len(records):
        return None  # negative (relative) indices are rewritten first; trimesh words a face past the records
    used = np.zeros(len(records), dtype=bool)
    used[f.ravel()] = True
    keep = np.flatnonzero(used)
    renumber = np.cumsum(used) - 1
    v = records[keep]
    first, weld = _record_groups(records, used)
    return _Part(vertices=v, faces=renumber[f], normals=None, albedo=np.full((len(v), 3), DEFAULT_ALBEDO),
                 vertex_index=first[keep], name=path.stem, weld=weld)


def _plain_obj_lines(text: str):
    """:func:`prtbake.io.obj.read_plain_obj` of any text, line by line: (records, 1-based faces) or NOT_PLAIN."""
    v_lines, f_lines = [], []
    for line in text.splitlines():
        head = line[:2]
        if head == "v ":
            v_lines.append(line)
        elif head == "f ":
            f_lines.append(line)
        elif line.strip() and not line.lstrip().startswith("#"):
            return NOT_PLAIN
    if not f_lines:
        return NOT_PLAIN
    v_body = " ".join(line[2:] for line in v_lines)
    f_body = " ".join(line[2:] for line in f_lines)
    if "/" in f_body or len(v_body.split()) != 3 * len(v_lines) or len(f_body.split()) != 3 * len(f_lines):
        return NOT_PLAIN
    with warnings.catch_warnings():
        # numpy's C text parser; it warns and stops at a token that is not a number
        warnings.simplefilter("error")
        try:
            records = np.fromstring(v_body, dtype=np.float64, sep=" ").reshape(-1, 3)
            f = np.fromstring(f_body, dtype=np.int64, sep=" ").reshape(-1, 3)
        except (ValueError, DeprecationWarning):
            return NOT_PLAIN
    return records, f


def _first_equal(records: np.ndarray) -> np.ndarray:
    """(n,) int64: for each row of ``records`` (n, 3), the first row equal to it (float compare, as
    :func:`_index_by_position` does)."""
    return _record_groups(records, None)[0]


def _record_groups(records: np.ndarray, used: np.ndarray | None):
    """(:func:`_first_equal` of ``records``, :func:`_weld_ids` of ``records[used]`` with one node or None).

    One lexsort serves both: restricted to the used rows, the records' stable
    order is the order of ``records[used]``'s own stable sort.
    """
    n = len(records)
    if n == 0:
        return np.zeros(0, dtype=np.int64), (None if used is None else np.zeros(0, dtype=np.int64))
    order = np.lexsort((records[:, 2], records[:, 1], records[:, 0]))  # stable: equal rows stay in file order
    s = records[order]
    start = np.ones(n, dtype=bool)
    start[1:] = (s[1:] != s[:-1]).any(axis=1)
    group_first = order[np.flatnonzero(start)]
    out = np.zeros(n, dtype=np.int64)
    out[order] = group_first[np.cumsum(start) - 1]
    if used is None:
        return out, None
    kept = order[used[order]]  # the used records in sorted order
    renumber = np.cumsum(used) - 1
    sk = records[kept]
    new = np.ones(len(kept), dtype=bool)
    new[1:] = (sk[1:] != sk[:-1]).any(axis=1)
    weld = np.zeros(len(kept), dtype=np.int64)
    weld[renumber[kept]] = np.cumsum(new) - 1
    return out, weld


def _index_by_position(records: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """For each position, the first record index with exactly that position (−1 if none)."""
    if len(records) == 0:
        return np.full(len(positions), -1, np.int64)
    uniq, first = np.unique(records, axis=0, return_index=True)
    # np.unique's first index is the first occurrence
    keys = np.ascontiguousarray(uniq).view([("", uniq.dtype)] * 3).ravel()
    q = np.ascontiguousarray(positions, dtype=np.float64).view([("", np.float64)] * 3).ravel()
    pos = np.searchsorted(keys, q)
    pos = np.minimum(pos, len(keys) - 1)
    found = keys[pos] == q
    return np.where(found, first[pos], -1).astype(np.int64)


# ----------------------------------------------------------------------------
# glTF JSON (exact baseColorFactor)
# ----------------------------------------------------------------------------
def _gltf_json(path: Path) -> dict:
    try:
        data = path.read_bytes()
        if path.suffix.lower() == ".glb":
            if data[:4] != b"glTF" or len(data) < 20:
                return {}
            length, kind = struct.unpack_from("<II", data, 12)
            if kind != 0x4E4F534A:  # "JSON"
                return {}
            return json.loads(data[20:20 + length].decode("utf-8"))
        return json.loads(data.decode("utf-8"))
    except (OSError, ValueError, UnicodeDecodeError, struct.error):
        return {}


def _gltf_factors(tree: dict) -> dict:
    """material name → exact (4,) baseColorFactor, for uniquely named materials."""
    out, seen = {}, {}
    for m in tree.get("materials", []) or []:
        name = m.get("name")
        if name is None:
            continue
        seen[name] = seen.get(name, 0) + 1
        fac = (m.get("pbrMetallicRoughness") or {}).get("baseColorFactor", [1.0, 1.0, 1.0, 1.0])
        out[name] = np.asarray(fac, dtype=np.float64)
    return {k: v for k, v in out.items() if seen[k] == 1}


# ----------------------------------------------------------------------------
# assembling
# ----------------------------------------------------------------------------
@dataclass
class _Part:
    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray | None
    albedo: np.ndarray
    vertex_index: np.ndarray
    name: str
    texturing: Texturing | None = None
    weld: np.ndarray | None = None  # (v,) its vertices' _weld_ids, when the reader has them


class _Context:
    """What the albedo of every geometry of one file needs besides the geometry itself."""

    def __init__(self, kind: str, factors: dict, repairs: dict, texture=None, tree=None, path=None):
        self.kind, self.factors, self.repairs = kind, factors, repairs
        self.texture = texture  # a PIL image for OBJ/PLY parts whose file names none
        self.tree, self.path = tree, path
        self.bindings = gltf_texture_bindings(tree) if tree else []
        self.buffers: dict = {}
        self.images: dict = {}  # id(PIL image) → (H, W, 3) uint8, so parts sharing an image share it
        self.notes: list = []

    def image(self, pil) -> np.ndarray:
        key = id(pil)
        if key not in self.images:
            self.images[key] = (np.asarray(pil.convert("RGB")), pil)  # the PIL object kept alive with its id
        return self.images[key][0]

    def note(self, text: str) -> None:
        if text not in self.notes:
            self.notes.append(text)


def _trimesh_st(uv) -> np.ndarray:
    """trimesh UVs (origin bottom-left) → image-frame (s, t) (t down), as glTF and the sampler use."""
    uv = np.asarray(uv, dtype=np.float64)
    return np.stack([uv[:, 0], 1.0 - uv[:, 1]], axis=1)


def _gltf_st(ctx: _Context, prim, uv, nv: int, binding):
    """(v, 2) image-frame coordinates of a glTF primitive for its material's texture binding, or None."""
    texcoord = binding["texcoord"] if binding else 0
    st = None
    if texcoord == 0:
        if uv is not None and len(uv) == nv:
            st = _trimesh_st(uv)
    elif prim is not None:
        acc = (prim.get("attributes") or {}).get(f"TEXCOORD_{texcoord}")
        if acc is not None:
            try:
                st = gltf_accessor(ctx.tree, ctx.path, int(acc), ctx.buffers)[:, :2]
            except (ValueError, KeyError, IndexError, OSError, struct.error) as exc:
                ctx.note(f"TEXCOORD_{texcoord} could not be read ({exc}); the texture is left out there")
                st = None
        if st is not None and len(st) != nv:
            st = None
    if st is not None and binding and binding["matrix"] is not None:
        st = apply_texture_transform(st, binding["matrix"])
    return st


def _albedo(geom, ctx: _Context, prim=None):
    """(v, 3) linear albedo of one trimesh geometry (see the module docstring) and its
    :class:`Texturing` (None when untextured)."""
    kind, factors, repairs = ctx.kind, ctx.factors, ctx.repairs
    nv = len(geom.vertices)
    visual = geom.visual
    vk = getattr(visual, "kind", None)
    # glTF's COLOR_0 is linear; 8-bit colours of the other formats are sRGB-encoded
    decode = (lambda x: x) if kind == "gltf" else srgb_to_linear
    if vk == "vertex":
        return decode(np.asarray(visual.vertex_colors, dtype=np.float64)[:, :3] / 255.0), None
    if vk == "face":
        fc = decode(np.asarray(visual.face_colors, dtype=np.float64)[:, :3] / 255.0)
        acc = np.zeros((nv, 3))
        cnt = np.zeros(nv)
        for k in range(3):
            np.add.at(acc, geom.faces[:, k], fc)
            np.add.at(cnt, geom.faces[:, k], 1)
        return np.where(cnt[:, None] > 0, acc / np.maximum(cnt, 1)[:, None], DEFAULT_ALBEDO), None
    mat = getattr(visual, "material", None)
    uv = getattr(visual, "uv", None)
    if mat is None:
        return np.full((nv, 3), DEFAULT_ALBEDO), None
    name = type(mat).__name__
    if name == "PBRMaterial":
        fac = factors.get(getattr(mat, "name", None))
        if fac is None:
            fac = (np.asarray(mat.baseColorFactor, dtype=np.float64) / 255.0
                   if mat.baseColorFactor is not None else np.ones(4))
        out = np.tile(fac[:3], (nv, 1))
        tex = mat.baseColorTexture
        binding = None
        if prim is not None and prim.get("material") is not None and prim["material"] < len(ctx.bindings):
            binding = ctx.bindings[prim["material"]]
        st = _gltf_st(ctx, prim, uv, nv, binding) if tex is not None else None
        texture = None
        if st is not None:
            wrap = binding["wrap"] if binding else (REPEAT, REPEAT)
            texture = Texture(ctx.image(tex), wrap[0], wrap[1], f"{ctx.path.name if ctx.path else ''} base colour")
            out = out * texture.sample(st)
        elif tex is not None:
            repairs["texture_without_uv"] = repairs.get("texture_without_uv", 0) + 1
        base = np.tile(fac[:3], (nv, 1))
        va = getattr(visual, "vertex_attributes", {}) or {}
        if "color" in va and len(va["color"]) == nv:
            colour = np.asarray(va["color"], dtype=np.float64)[:, :3] / 255.0
            out = out * colour
            base = base * colour
        if texture is None:
            return out, None
        return out, Texturing(st, np.zeros(nv, np.int64), base, [texture])
    if name == "SimpleMaterial":
        # trimesh invents a SimpleMaterial with a 2×2 grey image for any mesh
        # with UVs; only what an MTL file said counts: its Kd, and a map_Kd
        # image (which trimesh tags with the file it came from).
        kw = getattr(mat, "kwargs", {}) or {}
        for n in mtl_material_notes(str(getattr(mat, "name", "") or "(unnamed)"), kw):
            ctx.note(n)
        img = getattr(mat, "image", None)
        if img is not None and not getattr(img, "info", {}).get("file_path"):
            img = None
        if ctx.texture is not None:
            img = ctx.texture
        kd = kw.get("kd")
        if kd is not None:
            try:
                base = np.asarray([float(x) for x in np.ravel(kd)], dtype=np.float64)
            except ValueError:
                raise PrtbakeError(f"material Kd {kd!r} is not numbers") from None
            base = np.resize(base, 3) if base.size else np.full(3, DEFAULT_ALBEDO)
        else:
            base = np.full(3, 1.0 if img is not None else DEFAULT_ALBEDO)
        out = np.tile(base, (nv, 1))
        if img is not None and uv is not None and len(uv) == nv:
            st = _trimesh_st(uv)
            texture = Texture(ctx.image(img), REPEAT, REPEAT, str(getattr(img, "info", {}).get("file_path", "map_Kd")))
            out = out * texture.sample(st)
            return out, Texturing(st, np.zeros(nv, np.int64), np.tile(base, (nv, 1)), [texture])
        return out, None
    return np.full((nv, 3), DEFAULT_ALBEDO), None


def _file_normals(geom):
    cache = getattr(geom, "_cache", None)
    if cache is not None and "vertex_normals" in cache:
        n = np.asarray(geom.vertex_normals, dtype=np.float64)
        if n.shape == geom.vertices.shape:
            return n
    return None


def _parts_from(loaded, path: Path, kind: str, v_records, repairs, texture=None, notes=None) -> list:
    import trimesh

    tree = _gltf_json(path) if kind == "gltf" else {}
    factors = _gltf_factors(tree) if kind == "gltf" else {}
    ctx = _Context(kind, factors, repairs, texture=texture, tree=tree, path=path)
    if tree:
        for n in gltf_material_notes(tree):
            ctx.note(n)
    # trimesh makes one geometry per triangle primitive, in file order; the counts check the pairing
    prims = {}
    if tree and isinstance(loaded, trimesh.Scene):
        tri = gltf_triangle_primitives(tree)
        names = list(loaded.geometry.keys())
        if len(tri) == len(names):
            prims = {g: p for g, (_, _, p) in zip(names, tri)}
    parts = []
    if isinstance(loaded, trimesh.Trimesh):
        items = [(path.stem, np.eye(4), loaded)]
    elif isinstance(loaded, trimesh.Scene):
        items = []
        for node in loaded.graph.nodes_geometry:
            T, gname = loaded.graph[node]
            geom = loaded.geometry[gname]
            if isinstance(geom, trimesh.Trimesh):
                label = str(node) if str(node) == str(gname) else f"{node}/{gname}"
                items.append((label, np.asarray(T, dtype=np.float64), geom, prims.get(gname)))
    else:
        items = []
    if isinstance(loaded, trimesh.Trimesh):
        items = [(lab, T, g, None) for lab, T, g in items]
    for label, T, geom, prim in items:
        v = np.asarray(geom.vertices, dtype=np.float64)
        f = np.asarray(geom.faces, dtype=np.int64).reshape(-1, 3)
        n = _file_normals(geom)
        alb, texturing = _albedo(geom, ctx, prim)
        if kind == "obj":
            vidx = _index_by_position(v_records, v)
        else:
            vidx = np.arange(len(v), dtype=np.int64)
        if not np.allclose(T, np.eye(4)):
            M = T[:3, :3]
            v = v @ M.T + T[:3, 3]
            if n is not None:
                with np.errstate(invalid="ignore", divide="ignore"):
                    n = n @ np.linalg.inv(M)  # (M⁻ᵀ n)ᵀ = nᵀ M⁻¹
            if np.linalg.det(M) < 0:
                f = f[:, ::-1].copy()  # a mirroring node flips the winding back
        parts.append(_Part(vertices=v, faces=f, normals=n, albedo=alb, vertex_index=vidx, name=label,
                           texturing=texturing))
    if notes is not None:
        notes.extend(ctx.notes)
    return parts


def _assemble(parts: list, *, up: str, source: str, repairs: dict, notes=None) -> Mesh:
    if up not in UP_AXES:
        raise ValueError(f"up must be 'y' or 'z', got {up!r}")
    parts = [p for p in parts if len(p.faces)]
    if not parts:
        raise PrtbakeError(f"{source}: mesh has no triangles")
    offs = np.cumsum([0] + [len(p.vertices) for p in parts])
    v = np.concatenate([p.vertices for p in parts])
    f = np.concatenate([p.faces + o for p, o in zip(parts, offs[:-1])])
    nv = len(v)
    bad = ~np.isfinite(v).all(axis=1)
    if bad.any():
        raise PrtbakeError(f"{source}: {int(bad.sum())} vertices have NaN or Inf coordinates "
                           f"(first: vertex {int(np.flatnonzero(bad)[0])})")
    if f.min() < 0 or f.max() >= nv:
        raise PrtbakeError(f"{source}: faces index vertices outside [0, {nv})")
    node = np.concatenate([np.full(len(p.vertices), i, np.int64) for i, p in enumerate(parts)])
    vidx = np.concatenate([p.vertex_index for p in parts]).astype(np.int64)
    alb = np.concatenate([p.albedo for p in parts]).astype(np.float64)
    if not np.isfinite(alb).all():
        raise PrtbakeError(f"{source}: albedo holds NaN")
    clamp = (alb < 0) | (alb > 1)
    if clamp.any():
        repairs["albedo_clamped"] = int(clamp.any(axis=1).sum())
        alb = np.clip(alb, 0.0, 1.0)

    fn = _face_cross(v, f)
    degenerate = ~(np.linalg.norm(fn, axis=1) > 0)
    if degenerate.any():
        repairs["degenerate_faces"] = int(degenerate.sum())
    good_f = f[~degenerate]
    if len(good_f) == 0:
        raise PrtbakeError(f"{source}: every face is degenerate (zero area)")
    used = np.zeros(nv, dtype=bool)
    used[good_f.ravel()] = True
    weld = parts[0].weld if len(parts) == 1 else None  # one part: one node
    computed = _seam_aware_normals(v, good_f, node, fn[~degenerate] if degenerate.any() else fn, weld)
    cu, cok = _unit(computed)

    have_file = [p.normals is not None for p in parts]
    normals = cu.copy()
    from_file = np.zeros(nv, dtype=bool)
    if any(have_file):
        fileN = np.concatenate([p.normals if p.normals is not None else np.full((len(p.vertices), 3), np.nan)
                                for p in parts])
        fu, fok = _unit(fileN)
        file_rows = np.concatenate([np.full(len(p.vertices), p.normals is not None) for p in parts])
        replaced = file_rows & ~fok & used
        if replaced.any():
            repairs["file_normals_replaced"] = int(replaced.sum())
        from_file = file_rows & fok
        normals[from_file] = fu[from_file]
    orphan = ~used | (~from_file & ~cok)
    if orphan.any():
        repairs["orphan_vertices"] = int(orphan.sum())
        normals[orphan & ~from_file] = UP_AXES[up]
    src = ("file" if from_file[used].all() else "file+computed") if from_file.any() else "computed"
    # an untextured part of a textured mesh keeps its vertex albedo, interpolated, at every point
    texturing = Texturing.concatenate([p.texturing for p in parts], [p.albedo for p in parts])
    return Mesh(vertices=v, faces=f, normals=normals, albedo=alb, vertex_node=node, vertex_index=vidx,
                node_names=[p.name for p in parts], up=up, orphan=orphan, source=source, repairs=repairs,
                normals_source=src, texturing=texturing, notes=list(notes or []))


def load_mesh(path, up: str = "y", texture=None) -> Mesh:
    """Load a triangle mesh file for baking (see the module docstring for every rule).

    Parameters
    ----------
    path : str or Path
        ``.obj`` (+ ``.mtl``), ``.glb``/``.gltf``, ``.ply``, ``.stl`` or ``.off``.
    up : {"y", "z"}
        The world axis that is the SH pole (recorded on the mesh; see
        docs/conventions.md).
    texture : str or Path, optional
        A base-colour image (PNG, JPEG, sRGB-encoded) for an OBJ or PLY
        with UVs, as if its material's ``map_Kd`` named it (replacing one
        that does); glTF files name their own textures.

    Returns
    -------
    Mesh

    Raises
    ------
    FileNotFoundError
        No such file.
    PrtbakeError
        Unknown format, unreadable file, no triangles, NaN/Inf coordinates.
    """
    if up not in UP_AXES:
        raise ValueError(f"up must be 'y' or 'z', got {up!r}")
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"mesh file not found: {path}")
    if path.is_dir():
        raise PrtbakeError(f"{path} is a folder, not a mesh file")
    suffix = path.suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise PrtbakeError(f"unknown mesh format {path.suffix or '(no suffix)'!r} for {path}: "
                           f"use one of {', '.join(MESH_SUFFIXES)}")
    kind = {".glb": "gltf", ".gltf": "gltf", ".obj": "obj"}.get(suffix, suffix[1:])
    image = None
    if texture is not None:
        image = _load_texture_image(texture, kind)
    repairs: dict = {}
    v_records = None
    try:
        if kind == "obj":
            data = path.read_bytes()
            text = data.decode("utf-8", errors="replace")
            # a plain OBJ needs no repair (one with negative indices is not plain: f.min() < 0)
            part = None if "\t" in text else _plain_obj(text, path, data)
            del data
            if part is not None:
                if image is not None:  # v and f records only: no texture coordinates
                    raise PrtbakeError(f"{path}: --texture needs a mesh with texture coordinates, and this one has "
                                       "none")
                return _assemble([part], up=up, source=str(path), repairs=repairs)
            if "\t" in text or _NEG_INDEX.search(text):
                text = fix_obj_text(text)
                repairs["obj_text_rewritten"] = 1
            v_records = _obj_v_records(text)
            import trimesh

            resolver = trimesh.resolvers.FilePathResolver(str(path))
            loaded = trimesh.load(io.BytesIO(text.encode("utf-8")), file_type="obj", resolver=resolver,
                                  process=False)
        else:
            import trimesh

            loaded = trimesh.load(str(path), process=False)
    except PrtbakeError:
        raise
    except Exception as exc:  # trimesh raises many exception types for a bad file
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise PrtbakeError(f"cannot read mesh {path}: {msg}") from None
    notes: list = []
    parts = _parts_from(loaded, path, kind, v_records, repairs, texture=image, notes=notes)
    if not parts:
        raise PrtbakeError(f"{path}: mesh has no triangles")
    if image is not None and not any(p.texturing is not None for p in parts):
        raise PrtbakeError(f"{path}: --texture needs a mesh with texture coordinates, and this one has none")
    return _assemble(parts, up=up, source=str(path), repairs=repairs, notes=notes)


def _load_texture_image(texture, kind: str):
    """The PIL image of ``load_mesh(texture=...)``, checked."""
    from PIL import Image, UnidentifiedImageError

    if kind == "gltf":
        raise PrtbakeError("--texture is for OBJ and PLY meshes; a glTF file names its own textures")
    tpath = Path(texture)
    if not tpath.is_file():
        raise FileNotFoundError(f"texture file not found: {tpath}")
    try:
        img = Image.open(tpath)
        img.load()
    except (UnidentifiedImageError, OSError) as exc:
        raise PrtbakeError(f"cannot read texture {tpath}: {str(exc).splitlines()[0] if str(exc) else 'unreadable'}") \
            from None
    img.info["file_path"] = str(tpath)
    return img
