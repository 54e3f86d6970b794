"""Adaptive refinement of a baked mesh: split the surface where interpolated transfer misses the truth.

A per-vertex bake is interpolated across each triangle.  Where the
transfer between two vertices is not linear (a contact shadow under a box
on a floor of two triangles, the occlusion under a truck), the
interpolation misses it and no sample count or band count can repair it.
:func:`refine_bake` bakes the mesh, then repeats:

1. **Candidates.**  The midpoint of every edge not yet tested, at
   0.5·(p_a + p_b), with the normalised mean of the two normals and the
   mean albedo (the point and normal the split would create).
2. **Their true transfer.**  They are baked by :func:`prtbake.bake.bake` on
   the current mesh with *every* candidate edge split (red-green, below):
   the split triangles cover exactly the same surface, so the occluders do
   not change, and the candidates sit in real faces, so the baker's ray
   origins get their usual pull towards their own faces (the floor–wall
   crease rule of :func:`prtbake.bake.origin_pull`).  The vertices already
   baked are marked ``orphan`` on that mesh, which the baker skips (zero
   transfer): only the candidates are traced.  (A mesh with the candidates
   as extra vertices in zero-area faces would bake them without that pull:
   on a split floor–wall crease the origin would stay in the wall's plane.)
   ``interreflected`` transfer needs every vertex's value for its bounces,
   so there the whole split mesh is baked.  Each candidate is baked twice,
   from two independent halves of a quarter of the bake's samples
   (:data:`DETECT_DIVISOR`; different seeds): their mean is its transfer,
   their difference its noise.
3. **The miss** of an edge is the difference between a midpoint's baked
   transfer and the mean of its two vertices' transfer: without a light
   its L2 norm over coefficients (RMS over colour channels) as a fraction
   of :data:`prtbake.bake.OPEN_NORM`, as ``samples="auto"`` measures; with
   ``light`` the luminance of the relit radiance difference as a fraction
   of the RMS relit luminance over the mesh's vertices, the per-pixel
   error's yardstick (:func:`prtbake.pixeltruth.relative_rmse`).  The
   noise is taken out as the per-pixel error takes the truth's out:
   miss² − 1.5 σ̂², with σ̂² the candidates' squared half-difference
   averaged over their faces (:data:`NOISE_FACTOR`), so that a tolerance
   below the bake's noise does not refine noise.
4. **Split** every edge whose miss (with ``weight="area"``, times
   √(A_e / Ā), :data:`REFINE_WEIGHTS`) exceeds ``tol`` (the largest misses
   first when ``max_vertices`` would be exceeded); a new vertex keeps its
   candidate transfer while the passes go on (it is an end of the next
   pass's edges, as noisy as their midpoints, which :data:`NOISE_FACTOR`
   assumes).  Stop when no edge misses by more than ``tol``, when the
   budget allows no further split, or after :data:`MAX_PASSES` passes.
5. **Bake the added vertices** with the full sample count, once, on the
   refined mesh (the only live vertices there), with everything else
   unchanged: one bake for all passes, not one a pass, since on a small
   mesh a bake's fixed cost (its scene, frames and chunks) outweighs its rays.

Conformity
----------
Edges are keyed by *position*: every copy of a geometric edge (the
vertices duplicated along a crease or a UV seam, each with its own normal)
is split together, each copy getting its own midpoint vertex with its own
attributes but bit-identical coordinates (0.5·(p_a + p_b) of identical
coordinates, and floating-point addition is commutative).  A triangle
with 1, 2 or 3 split edges becomes 2, 3 or 4 triangles (red-green: the
quad left by two splits is cut along its shorter diagonal), so the
refined mesh has no T-junction; boundary edges are split into boundary
halves and no other boundary appears.

Attributes of a new vertex: normal, the normalised mean of its edge's two
normals (the first's if they cancel); albedo, the mean; ``vertex_node``,
its edge's node (an edge lies within one face, and a face within one
node); ``vertex_index`` −1 (no record in the source file); orphan if its
edge lies only in zero-area faces; with a texture, the mean texture
coordinates and multiplier and the edge's texture (:func:`_midpoint_texturing`).

Visibility maps and the sun
---------------------------
A bake with visibility maps (``bake_kwargs["visibility"]``) keeps one per
vertex: the candidates' first half bakes them too (maps hold no noise),
a kept midpoint keeps its map through the passes, and the final bake of the
added vertices bakes theirs.  With ``lighting`` whose compact light the split
of the input's bake keeps, the miss is that split relighting's
(:class:`SplitMetric`), which sees a sun's shadow edge that the SH residual
does not hold.

Determinism: every step is a fixed function of the mesh and the bakes,
which are bit-identical for any worker count, so the refined mesh and
its transfer are too.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import os
import time
from dataclasses import dataclass

import numpy as np

from .errors import PrtbakeError
from .mesh import Mesh
from .transfer import TransferFile, mesh_hash

__all__ = ["MAX_PASSES", "REFINE_MODES", "REFINE_WEIGHTS", "SplitMetric", "EdgeSet", "edges", "split_edges",
           "subdivide", "transfer_miss",
           "detail_vertices", "refine_bake"]

#: ``refine`` settings the baker's command line accepts
REFINE_MODES = ("off", "auto")
#: How an edge's miss meets the tolerance (``--refine-weight``).  "edge": as it is, the largest error
#: between two vertices.  "area": scaled by the square root of the area it spreads over (the faces the
#: edge lies in) relative to the input's mean, because the per-pixel error is an area integral of the
#: squared miss: an edge across a hard shadow, whose miss keeps its size at any length, weighs less after
#: each split (half as much where its faces were quartered), and a small miss spread over large smooth
#: faces counts for its area (docs/baking.md measures both).
REFINE_WEIGHTS = ("edge", "area")
#: Passes at most: each halves the edges it splits, so 4 passes shrink an edge 16-fold, as fine as uniform
#: subdivision x256.  An edge across a shadow's hard boundary keeps its miss at any length, so each further
#: pass doubles the vertices along that boundary for a sliver of surface that an image hardly shows
#: (docs/baking.md measures 8 passes against 4).
MAX_PASSES = 4
#: The miss's noise variance in units of a candidate's own: its midpoint (1) and the mean of its two
#: vertices (2 × 1/4), each about as noisy as the candidate (baked with as many samples).
NOISE_FACTOR = 1.5
#: Candidates are tested with 1/DETECT_DIVISOR of the bake's samples (their miss's noise is taken out, see
#: NOISE_FACTOR), and only the midpoints that are kept are baked again with all of them: testing every edge
#: of a mesh (about 3 per vertex) at the full count would cost three bakes of the input.
DETECT_DIVISOR = 4
#: A normal whose two parents cancel (a fold) is shorter than this before normalising.
_NORMAL_MIN = 1e-12


def _row_ids(a: np.ndarray) -> np.ndarray:
    """(n,) id of each row of a float64/int64 (n, k) array among the distinct rows (exact bytes)."""
    a = np.ascontiguousarray(a)
    view = a.view(f"V{a.dtype.itemsize * a.shape[1]}").ravel()
    return np.unique(view, return_inverse=True)[1].ravel().astype(np.int64)


@dataclass(frozen=True)
class EdgeSet:
    """The edges of a mesh, by vertex ids and by position.

    Attributes
    ----------
    ve : (e, 2) int64
        Distinct vertex edges (a < b): one per pair of vertex ids a face uses.
    face_ve : (f, 3) int64
        Face f's edge k (corners k → k+1) as a row of ``ve``.
    ve_geo : (e,) int64
        The geometric edge (the pair of *positions*) of each vertex edge;
        copies along a crease or seam share it.
    n_geo : int
        Number of geometric edges.
    ve_live : (e,) bool
        The vertex edge lies in at least one face of non-zero area.
    """

    ve: np.ndarray
    face_ve: np.ndarray
    ve_geo: np.ndarray
    n_geo: int
    ve_live: np.ndarray


def edges(mesh: Mesh) -> EdgeSet:
    """The :class:`EdgeSet` of ``mesh``."""
    F = np.asarray(mesh.faces, dtype=np.int64)
    V = np.asarray(mesh.vertices, dtype=np.float64)
    a = F.ravel()
    b = F[:, [1, 2, 0]].ravel()
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    ve, inv = np.unique(np.stack([lo, hi], axis=1), axis=0, return_inverse=True)
    inv = inv.ravel()
    pid = _row_ids(V + 0.0)  # + 0.0 turns −0.0 into 0.0: one position, one key
    plo, phi = np.minimum(pid[ve[:, 0]], pid[ve[:, 1]]), np.maximum(pid[ve[:, 0]], pid[ve[:, 1]])
    geo = _row_ids(np.stack([plo, phi], axis=1)) if len(ve) else np.zeros(0, np.int64)
    area2 = np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
    live = np.zeros(len(ve), dtype=bool)
    live[inv[np.repeat(area2 > 0, 3)]] = True
    return EdgeSet(ve=ve, face_ve=inv.reshape(-1, 3), ve_geo=geo, n_geo=int(geo.max(initial=-1)) + 1,
                   ve_live=live)


def _midpoint_attributes(mesh: Mesh, ve: np.ndarray):
    """(positions, normals, albedo, node) of the midpoints of vertex edges ``ve`` (see the module docstring)."""
    a, b = ve[:, 0], ve[:, 1]
    p = 0.5 * (mesh.vertices[a] + mesh.vertices[b])
    n = mesh.normals[a] + mesh.normals[b]
    ln = np.linalg.norm(n, axis=1)
    ok = ln > _NORMAL_MIN
    n = np.where(ok[:, None], n / np.where(ok, ln, 1.0)[:, None], mesh.normals[a])
    alb = 0.5 * (mesh.albedo[a] + mesh.albedo[b])
    return p, n, alb, mesh.vertex_node[a]


def split_edges(mesh: Mesh, split_geo: np.ndarray, es: EdgeSet | None = None):
    """Split the geometric edges ``split_geo`` of ``mesh``, red-green, into a conforming mesh.

    Parameters
    ----------
    mesh : Mesh
    split_geo : (g,) bool
        Which geometric edges (:attr:`EdgeSet.ve_geo` ids) to split.
    es : EdgeSet, optional
        ``edges(mesh)``, when already computed.

    Returns
    -------
    (Mesh, (e',) int64, (f',) int64)
        The refined mesh (the input's vertices first, in order, then one new
        vertex per split vertex edge), the vertex edge (row of ``es.ve``)
        each new vertex splits, and each new face's parent face.
    """
    es = edges(mesh) if es is None else es
    split_geo = np.asarray(split_geo, dtype=bool)
    if split_geo.shape != (es.n_geo,):
        raise ValueError(f"split_geo must have shape ({es.n_geo},), got {split_geo.shape}")
    nv = mesh.n_vertices
    sv = np.flatnonzero(split_geo[es.ve_geo])  # vertex edges that get a midpoint
    mid = np.full(len(es.ve), -1, dtype=np.int64)
    mid[sv] = nv + np.arange(len(sv))
    p, n, alb, node = _midpoint_attributes(mesh, es.ve[sv])
    F = np.asarray(mesh.faces, dtype=np.int64)
    M = mid[es.face_ve]  # (f, 3) midpoint of edge k (corners k → k+1), −1 if unsplit
    s = M >= 0
    cnt = s.sum(axis=1)
    tris, parent, sub = [], [], []

    def emit(rows, t, k):
        tris.append(np.stack(t, axis=1).reshape(-1, 3))
        parent.append(rows)
        sub.append(np.full(len(rows), k))

    r0 = np.flatnonzero(cnt == 0)
    emit(r0, [F[r0, 0], F[r0, 1], F[r0, 2]], 0)
    r3 = np.flatnonzero(cnt == 3)
    c0, c1, c2 = F[r3, 0], F[r3, 1], F[r3, 2]
    m0, m1, m2 = M[r3, 0], M[r3, 1], M[r3, 2]
    for j, t in enumerate(((c0, m0, m2), (m0, c1, m1), (m2, m1, c2), (m0, m1, m2))):
        emit(r3, list(t), j)
    pm = np.concatenate([mesh.vertices, p])
    for k in range(3):
        k1, k2 = (k + 1) % 3, (k + 2) % 3
        # one split edge, k: two triangles through the opposite corner
        r = np.flatnonzero((cnt == 1) & s[:, k])
        ck, ck1, ck2, mk = F[r, k], F[r, k1], F[r, k2], M[r, k]
        emit(r, [ck, mk, ck2], 0)
        emit(r, [mk, ck1, ck2], 1)
        # two split edges, k and k+1 (edge k+2 unsplit): the corner at c_{k+1}, then the quad cut
        r = np.flatnonzero((cnt == 2) & s[:, k] & s[:, k1])
        ck, ck1, ck2, mk, mk1 = F[r, k], F[r, k1], F[r, k2], M[r, k], M[r, k1]
        d_a = np.linalg.norm(pm[ck] - pm[mk1], axis=1)  # diagonal c_k – m_{k+1}
        d_b = np.linalg.norm(pm[mk] - pm[ck2], axis=1)  # diagonal m_k – c_{k+2}
        use_a = d_a <= d_b
        emit(r, [mk, ck1, mk1], 0)
        emit(r, [ck, mk, np.where(use_a, mk1, ck2)], 1)
        emit(r, [np.where(use_a, ck, mk), mk1, ck2], 2)
    tri = np.concatenate(tris)
    par = np.concatenate(parent)
    order = np.lexsort((np.concatenate(sub), par))
    tri, par = tri[order], par[order]
    orphan = np.concatenate([mesh.orphan, ~es.ve_live[sv]])
    vidx = np.concatenate([mesh.vertex_index, np.full(len(sv), -1, dtype=np.int64)])
    out = Mesh(vertices=np.concatenate([mesh.vertices, p]), faces=tri, normals=np.concatenate([mesh.normals, n]),
               albedo=np.concatenate([mesh.albedo, alb]), vertex_node=np.concatenate([mesh.vertex_node, node]),
               vertex_index=vidx, node_names=list(mesh.node_names), up=mesh.up, orphan=orphan,
               source=mesh.source, repairs=dict(mesh.repairs), normals_source=mesh.normals_source,
               texturing=_midpoint_texturing(mesh.texturing, es.ve[sv]), notes=list(mesh.notes))
    return out, sv, par


def _midpoint_texturing(tx, ve: np.ndarray):
    """``tx`` (a :class:`prtbake.texture.Texturing` or None) with one row more per vertex edge ``ve`` (e', 2).

    A midpoint's texture coordinates and multiplier are its edge's means and its texture the edge's
    (an edge lies within one face, and a face samples one texture): the texture, sampled there, is what
    the face showed at that point before the split.  Each copy of an edge along a UV seam gets its own
    coordinates, so a seam stays a seam.
    """
    if tx is None:
        return None
    from .texture import Texturing

    a, b = ve[:, 0], ve[:, 1]
    return Texturing(st=np.concatenate([tx.st, 0.5 * (tx.st[a] + tx.st[b])]), tex=np.concatenate([tx.tex, tx.tex[a]]),
                     base=np.concatenate([tx.base, 0.5 * (tx.base[a] + tx.base[b])]), textures=list(tx.textures))


def subdivide(mesh: Mesh, levels: int = 1) -> Mesh:
    """Uniform midpoint subdivision: every edge split, ×4 triangles per level (the study's peer).

    >>> m = Mesh.from_arrays([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
    >>> s = subdivide(m, 2)
    >>> s.n_vertices, len(s.faces)
    (15, 16)
    """
    if isinstance(levels, bool) or not isinstance(levels, (int, np.integer)) or levels < 0:
        raise ValueError(f"levels must be an integer >= 0, got {levels!r}")
    for _ in range(int(levels)):
        es = edges(mesh)
        mesh = split_edges(mesh, np.ones(es.n_geo, dtype=bool), es)[0]
    return mesh


def _radiance_lum(transfer: np.ndarray, light: np.ndarray) -> np.ndarray:
    """(v,) luminance of transfer · light (float64; bands truncated to the smaller count)."""
    from .groundtruth import LUMINANCE
    from .relight import relight

    return relight(np.asarray(transfer, dtype=np.float64), light, on_mismatch="ignore") @ LUMINANCE


def transfer_miss(diff: np.ndarray, light=None, scale: float | None = None) -> np.ndarray:
    """(n,) the size of transfer differences ``diff`` (n, c) or (n, 3, c) in the refinement's metric.

    Without ``light``: the L2 norm over coefficients (RMS over colour
    channels) over :data:`prtbake.bake.OPEN_NORM`.  With ``light`` (c', 3):
    |luminance of diff · light| over ``scale`` (the RMS relit luminance of
    the mesh).
    """
    from .bake import OPEN_NORM

    d = np.asarray(diff, dtype=np.float64)
    if light is None:
        sq = (d ** 2).sum(axis=-1)
        if d.ndim == 3:
            sq = sq.mean(axis=1)
        return np.sqrt(sq) / OPEN_NORM
    if not scale or not math.isfinite(scale) or scale <= 0:
        raise PrtbakeError("the light leaves the whole mesh dark: no relative radiance error to refine against")
    return np.abs(_radiance_lum(d, light)) / scale


def _scale(transfer, light, live) -> float | None:
    if light is None:
        return None
    y = _radiance_lum(transfer[live], light)
    return float(np.sqrt(np.mean(y ** 2))) if len(y) else 0.0


class SplitMetric:
    """Relit luminance of vertices under a light split: the SH residual plus compact lights seen through maps.

    What ``relight``/``render`` show for a transfer with visibility maps and a
    probe with a compact light (:func:`prtbake.sunlight.relighter_for_transfer`):
    T · L_res plus each light's (ρ/π) E C(n·s) V(s) with V looked up in the
    vertex's own map.  Interpolating that between two vertices misses a
    shadow edge that the SH metric cannot see (the sun is not in L_res).

    Parameters
    ----------
    split : prtbake.lighting.compact.LightSplit
        With at least one light.
    up : {"y", "z"}
    mode : str
        The bake's mode (interreflected transfer gets its bounce part).
    res : int
        The maps' cells per side.
    """

    def __init__(self, split, up: str, mode: str, res: int):
        from .lighting.compact import compact_light_coeffs

        self.split, self.up, self.mode, self.res = split, up, mode, int(res)
        n = math.isqrt(np.shape(split.residual)[0])
        # the light whose SH product carries a bake's noise: the residual, and for interreflected transfer
        # also the compact lights' own SH form, which relights its bounce part (T − T_direct)
        self.noise_light = np.asarray(split.residual, dtype=np.float64)
        if mode == "interreflected":
            self.noise_light = self.noise_light + sum(compact_light_coeffs(li, n) for li in split.lights)

    def lum(self, transfer, normals, albedo, bits) -> np.ndarray:
        """(k,) luminance of the split relighting of k vertices (transfer, world normals, albedo, map bits)."""
        from types import SimpleNamespace

        from .groundtruth import LUMINANCE
        from .sunlight import relighter_for_transfer
        from .visibility import VisibilityMaps

        if len(transfer) == 0:
            return np.zeros(0)
        tf = SimpleNamespace(transfer=np.asarray(transfer, dtype=np.float64), normals=normals, albedo=albedo,
                             up=self.up, meta={"mode": self.mode})
        maps = VisibilityMaps(np.ascontiguousarray(bits, dtype=np.uint8), self.res)
        return np.asarray(relighter_for_transfer(tf, self.split, maps)(None), dtype=np.float64) @ LUMINANCE


def detail_vertices(mesh: Mesh, transfer: np.ndarray, tol: float, light=None) -> int:
    """How many live vertices differ from the mean of their edge neighbours by more than ``tol``.

    A vertex within ``tol`` of what its neighbours interpolate carries no
    detail the tolerance can see: a mesh far denser than its signal has
    few vertices above it.  Neighbours are by vertex edge (a seam's copies
    are not each other's neighbours); the metric is :func:`transfer_miss`'s.
    """
    es = edges(mesh)
    ve = es.ve[es.ve_live]
    nv = mesh.n_vertices
    T = np.asarray(transfer, dtype=np.float64).reshape(nv, -1)
    acc = np.zeros_like(T)
    np.add.at(acc, ve[:, 0], T[ve[:, 1]])
    np.add.at(acc, ve[:, 1], T[ve[:, 0]])
    deg = np.bincount(ve.ravel(), minlength=nv)
    has = (deg > 0) & ~mesh.orphan
    diff = (T[has] - acc[has] / deg[has, None]).reshape((-1,) + transfer.shape[1:])
    miss = transfer_miss(diff, light, _scale(transfer, light, ~mesh.orphan))
    return int((miss > tol).sum())


def _candidate_mesh(mesh: Mesh, es: EdgeSet, cand: np.ndarray, whole: bool):
    """The mesh with every geometric edge of candidate vertex edges split, and the new id of each candidate.

    Unless ``whole``, every vertex but the candidates' midpoints is marked
    orphan, so the baker traces only the candidates.
    """
    geo = np.zeros(es.n_geo, dtype=bool)
    geo[es.ve_geo[cand]] = True
    cm, sv, _ = split_edges(mesh, geo, es)
    new_id = np.full(len(es.ve), -1, dtype=np.int64)
    new_id[sv] = mesh.n_vertices + np.arange(len(sv))
    if not whole:
        keep = np.zeros(cm.n_vertices, dtype=bool)
        keep[new_id[cand]] = True
        cm.orphan = cm.orphan | ~keep
    return cm, new_id[cand]


def _edge_areas(mesh: Mesh, es: EdgeSet) -> np.ndarray:
    """(e,) the area of the faces each vertex edge lies in (the surface its midpoint's miss spreads over)."""
    F = np.asarray(mesh.faces, dtype=np.int64)
    V = mesh.vertices
    area = 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
    out = np.zeros(len(es.ve))
    for k in range(3):
        np.add.at(out, es.face_ve[:, k], area)
    return out


def _halves(kw: dict, meta: dict, detect: int | None) -> list:
    """The bake settings of the candidates: two independent halves of ``detect`` samples (different seeds),
    whose mean is the candidates' transfer and whose difference their noise; one bake for the noise-free
    unshadowed mode or a single sample."""
    s = meta["samples"]
    if meta["mode"] == "unshadowed" or s == 1:
        return [kw]
    seed = int(meta["seed"])
    other = (seed + 1) % (2 ** 63)
    if s == "auto":
        return [kw, dict(kw, seed=other)]
    d = max(2, min(int(s), int(detect) if detect else int(s) // DETECT_DIVISOR))
    return [dict(kw, samples=d // 2), dict(kw, samples=d - d // 2, seed=other)]


def _local_mean(es: EdgeSet, cand: np.ndarray, x: np.ndarray) -> np.ndarray:
    """(k,) each candidate's ``x`` averaged with the other candidates of the faces it lies in.

    One difference of two halves is a noisy estimate of a single point's
    variance (one degree of freedom for the luminance metric); the noise
    level changes slowly over the surface, so its local mean is a steadier one.
    """
    val = np.full(len(es.ve), np.nan)
    val[cand] = x
    fv = val[es.face_ve]  # (f, 3)
    ok = np.isfinite(fv)
    face_mean = np.where(ok, fv, 0.0).sum(axis=1) / np.maximum(ok.sum(axis=1), 1)
    has = ok.any(axis=1)
    acc = np.zeros(len(es.ve))
    cnt = np.zeros(len(es.ve))
    for k in range(3):
        np.add.at(acc, es.face_ve[has, k], face_mean[has])
        np.add.at(cnt, es.face_ve[has, k], 1.0)
    return (acc / np.maximum(cnt, 1.0))[cand]


def refine_bake(mesh: Mesh, *, tol: float, max_vertices: int | None = None, light=None, bake_kwargs=None,
                log=None, max_passes: int = MAX_PASSES, detect_samples: int | None = None,
                lighting=None, weight: str = "edge") -> TransferFile:
    """Bake ``mesh`` and refine it adaptively (see the module docstring).

    Parameters
    ----------
    mesh : Mesh
    tol : float > 0
        The largest miss an edge may keep (:func:`transfer_miss`'s metric).
    max_vertices : int, optional
        The refined mesh's vertex budget (default: no budget); at least the
        input's vertex count.
    light : (c', 3) float, optional
        SH light (SH frame): measure the miss in relit luminance, relative.
    bake_kwargs : dict, optional
        Passed to every :func:`prtbake.bake.bake` (bands, mode, samples,
        seed, workers, scheduler, ...).  ``n_bands="auto"`` is decided by
        the first bake and kept for the rest.
    log : callable, optional
        Receives one-line notes (each pass, and a budget note).
    max_passes : int >= 1
    detect_samples : int, optional
        Samples per candidate for testing the edges (two halves; default a
        quarter of the bake's, :data:`DETECT_DIVISOR`); kept midpoints are
        baked again with the full count, once, at the end.  Ignored for ``samples="auto"``.
    lighting : prtbake.lighting.Lighting, optional
        The probe itself (``light`` defaults to its coefficients).  When the
        bake has visibility maps (``bake_kwargs["visibility"]``) and the
        probe has a compact light the split keeps
        (:func:`prtbake.sunlight.split_for_transfer` of the input's bake),
        the miss is measured in that split relighting (:class:`SplitMetric`),
        and every new vertex gets its own map.
    weight : {"edge", "area"}
        ``"edge"``: each edge's miss is compared with ``tol`` as it is.
        ``"area"``: it is first scaled by √(A_e / Ā), A_e the area of the
        faces the edge lies in and Ā the input mesh's mean of it (see
        :data:`REFINE_WEIGHTS`).

    Returns
    -------
    TransferFile
        The refined mesh's transfer; ``meta["refine"]`` records the input
        and output vertex counts, passes, why it stopped and the error
        reached.
    """

    if isinstance(tol, bool) or not isinstance(tol, (int, float)) or not (0 < tol < math.inf):
        raise ValueError(f"tol must be a positive finite number, got {tol!r}")
    if max_vertices is not None and (isinstance(max_vertices, bool) or not isinstance(max_vertices, (int, np.integer))
                                     or max_vertices < mesh.n_vertices):
        raise PrtbakeError(f"--max-vertices must be an integer of at least the input's {mesh.n_vertices} vertices, "
                           f"got {max_vertices!r}")
    if weight not in REFINE_WEIGHTS:
        raise PrtbakeError(f"--refine-weight must be {' or '.join(repr(w) for w in REFINE_WEIGHTS)}, got {weight!r}")
    if isinstance(max_passes, bool) or not isinstance(max_passes, int) or max_passes < 1:
        raise ValueError(f"max_passes must be an integer >= 1, got {max_passes!r}")
    log = log or (lambda msg: None)
    area = weight == "area"
    kw = dict(bake_kwargs or {})
    for key in ("checkpoint", "resume"):
        if kw.get(key):
            raise PrtbakeError("refinement bakes several meshes: it cannot checkpoint or --resume")
        kw.pop(key, None)
    if light is None and lighting is not None:
        light = lighting.coeffs
    if light is not None:
        light = np.asarray(light, dtype=np.float64)
    if kw.get("scheduler") == "local":
        # one local cluster for every bake of the refinement, not one per bake
        try:
            from dask import distributed as dd
        except ImportError as exc:
            raise PrtbakeError(f"--scheduler needs dask.distributed ({exc}): pip install 'prtbake[distributed]'") from None
        n = kw.pop("dask_workers", None) or (os.cpu_count() or 1)
        with dd.LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                             dashboard_address=":0") as cluster, dd.Client(cluster, set_as_default=False) as client:
            kw["scheduler"] = client
            return _refine(mesh, tol, max_vertices, light, kw, log, max_passes, detect_samples, lighting, area)
    return _refine(mesh, tol, max_vertices, light, kw, log, max_passes, detect_samples, lighting, area)


def _refine(mesh, tol, max_vertices, light, kw, log, max_passes, detect_samples, lighting,
            area_weighted) -> TransferFile:
    from .bake import bake

    t0 = time.perf_counter()
    tf0 = bake(mesh, **kw)
    whole = tf0.meta["mode"] == "interreflected"
    halves = _halves(kw, tf0.meta, detect_samples)
    full = tf0.meta["samples"]
    rebake = not whole and isinstance(full, int) and sum(k.get("samples", full) for k in halves) < full
    n_bands = tf0.n_bands
    kw["n_bands"] = n_bands
    T = np.asarray(tf0.transfer)
    live0 = ~mesh.orphan
    # visibility maps: every vertex the refinement keeps carries one (B, (v, bytes) uint8), and with a compact
    # light in the probe the miss is the split relighting's, which sees the light's shadow through the maps
    maps = tf0.visibility
    B = None if maps is None else maps.bits
    metric = None
    if maps is not None and lighting is not None:
        from .sunlight import split_for_transfer

        sp = split_for_transfer(tf0, lighting)
        if sp.lights:
            metric = SplitMetric(sp, tf0.up, tf0.meta["mode"], maps.res)
    if metric is not None:
        lum0 = metric.lum(T[live0], mesh.normals[live0], mesh.albedo[live0], B[live0])
        scale = float(np.sqrt(np.mean(lum0 ** 2))) if len(lum0) else 0.0
    else:
        scale = _scale(T, light, live0)
    noise_light = metric.noise_light if metric is not None else light
    # the candidates need maps for the metric, or to keep as the new vertices' own when nothing bakes those again
    cand_maps = maps is not None and (metric is not None or not (rebake or whole))
    if maps is not None:
        halves = [dict(h, visibility=maps.res if (j == 0 and cand_maps) else "off") for j, h in enumerate(halves)]
    vis_rays = int(tf0.meta["visibility"]["rays"]) if maps is not None else 0
    detail = detail_vertices(mesh, T, tol, light)
    miss_of = {}  # (a, b) vertex edge → its miss, for edges already tested
    keep_T = {}  # (a, b) → midpoint transfer, for edges that may be split
    keep_B = {}  # (a, b) → midpoint visibility map, likewise
    rays, baked, cand_total = int(tf0.meta["rays"]), int(tf0.meta["vertices_baked"]), 0
    bake_seconds = [float(tf0.meta["timing"]["wall_seconds"])]
    stopped, passes, added = "pass limit", 0, 0
    last = None
    area_ref = None
    for _ in range(max_passes):
        es = edges(mesh)
        keys = [tuple(e) for e in es.ve.tolist()]
        todo = np.array([es.ve_live[i] and keys[i] not in miss_of for i in range(len(keys))], dtype=bool)
        cand = np.flatnonzero(todo)
        if len(cand):
            cm, ids = _candidate_mesh(mesh, es, cand, whole)
            tfs = [bake(cm, **k) for k in halves]
            for t in tfs:
                rays += int(t.meta["rays"])
                baked += int(t.meta["vertices_baked"])
                bake_seconds.append(float(t.meta["timing"]["wall_seconds"]))
                vis_rays += int(t.meta["visibility"]["rays"]) if t.visibility is not None else 0
            cand_total += len(cand)
            rows = np.concatenate([ids, np.arange(mesh.n_vertices)]) if whole else ids
            parts = [np.asarray(t.transfer, dtype=np.float64)[rows][..., : n_bands * n_bands] for t in tfs]
            Tm = sum(parts) / len(parts)
            Bm = tfs[0].visibility.bits[rows] if cand_maps else None
            if whole:
                T = Tm[len(ids):].astype(np.float32)
                Tm = Tm[: len(ids)]
                if cand_maps:
                    B, Bm = Bm[len(ids):], Bm[: len(ids)]
            if metric is not None:
                live = ~mesh.orphan
                lum_v = np.zeros(mesh.n_vertices)
                lum_v[live] = metric.lum(T[live], mesh.normals[live], mesh.albedo[live], B[live])
                if whole:
                    scale = float(np.sqrt(np.mean(lum_v[live] ** 2))) if live.any() else 0.0
                if not scale or not math.isfinite(scale) or scale <= 0:
                    raise PrtbakeError("the light leaves the whole mesh dark: no relative radiance error to refine "
                                       "against")
                lum_c = metric.lum(Tm, cm.normals[ids], cm.albedo[ids], Bm)
                m = np.abs(lum_c - 0.5 * (lum_v[es.ve[cand, 0]] + lum_v[es.ve[cand, 1]])) / scale
            else:
                if whole:
                    scale = _scale(T, light, ~mesh.orphan)
                ends = 0.5 * (T[es.ve[cand, 0]].astype(np.float64) + T[es.ve[cand, 1]])
                m = transfer_miss(Tm - ends, light, scale)
            if len(parts) == 2:
                noise2 = transfer_miss(0.5 * (parts[0] - parts[1])[: len(ids)], noise_light, scale) ** 2
                m = np.sqrt(np.maximum(0.0, m ** 2 - NOISE_FACTOR * _local_mean(es, cand, noise2)))
            for j, (i, e, mi) in enumerate(zip(cand.tolist(), Tm.astype(np.float32), m.tolist())):
                miss_of[keys[i]] = mi
                keep_T[keys[i]] = e
                if cand_maps:
                    keep_B[keys[i]] = Bm[j]
        miss = np.array([miss_of.get(k, 0.0) for k in keys])
        if area_weighted:
            a_e = _edge_areas(mesh, es)
            if area_ref is None:
                area_ref = float(np.mean(a_e[es.ve_live])) if es.ve_live.any() else 1.0
            miss = miss * np.sqrt(a_e / area_ref)
        geo_miss = np.zeros(es.n_geo)
        np.maximum.at(geo_miss, es.ve_geo, miss)
        over = np.flatnonzero(geo_miss > tol)
        last = (float(geo_miss.max(initial=0.0)), float(np.sqrt(np.mean(miss[es.ve_live] ** 2)))
                if es.ve_live.any() else 0.0, len(over))
        if not len(over):
            stopped = "tolerance met"
            break
        copies = np.bincount(es.ve_geo, minlength=es.n_geo)
        if max_vertices is not None:
            order = over[np.lexsort((over, -geo_miss[over]))]
            fits = np.cumsum(copies[order]) <= max_vertices - mesh.n_vertices
            take = order[fits] if fits.all() else order[: int(np.argmin(fits))]
        else:
            take = over
        if not len(take):
            stopped = "budget reached"
            break
        split = np.zeros(es.n_geo, dtype=bool)
        split[take] = True
        new_mesh, sv, _ = split_edges(mesh, split, es)
        # the kept midpoints keep their candidate transfer until the end (the ends of the next pass's edges,
        # as noisy as its candidates, which NOISE_FACTOR assumes); with ``rebake`` they are baked again at
        # the full count once, on the final mesh, rather than once a pass
        rows = np.zeros((len(sv),) + T.shape[1:], dtype=np.float32)
        brows = None if B is None else np.zeros((len(sv), B.shape[1]), dtype=np.uint8)
        for j, i in enumerate(sv.tolist()):
            if es.ve_live[i]:
                rows[j] = keep_T[keys[i]]
                if cand_maps:
                    brows[j] = keep_B[keys[i]]
        T = np.concatenate([T.astype(np.float32), rows])
        if B is not None:
            B = np.concatenate([B, brows])
        for i in sv.tolist():
            miss_of.pop(keys[i], None)
            keep_T.pop(keys[i], None)
            keep_B.pop(keys[i], None)
        passes += 1
        added += len(sv)
        mesh = new_mesh
        log(f"refine pass {passes}: {len(take)} edges split ({last[2]} missed by more than {tol:g}, worst "
            f"{last[0]:.3g}) -> {mesh.n_vertices} vertices")
        if len(take) < len(over):
            stopped = "budget reached"
            break
    # what the refined mesh is left with: its tested, unsplit edges' misses, and the edges the last split made
    es = edges(mesh)
    known = np.array([miss_of.get(tuple(e), np.nan) for e in es.ve.tolist()])
    tested = np.isfinite(known) & es.ve_live
    remaining = (float(known[tested].max(initial=0.0)), int((known[tested] > tol).sum()),
                 int((~np.isfinite(known) & es.ve_live).sum()))
    result = tf0
    if rebake and added:  # every added vertex with the bake's full sample count, on the refined mesh
        n_in = tf0.vertices.shape[0]
        nb = dataclasses.replace(mesh, orphan=mesh.orphan | (np.arange(mesh.n_vertices) < n_in))
        tfr = bake(nb, **kw)
        rays += int(tfr.meta["rays"])
        baked += int(tfr.meta["vertices_baked"])
        bake_seconds.append(float(tfr.meta["timing"]["wall_seconds"]))
        T = np.concatenate([T[:n_in], np.asarray(tfr.transfer)[n_in:][..., : n_bands * n_bands]])
        if B is not None:
            vis_rays += int(tfr.meta["visibility"]["rays"])
            B = np.concatenate([B[:n_in], tfr.visibility.bits[n_in:]])
    if whole:
        result = bake(mesh, **kw)
        rays += int(result.meta["rays"])
        baked += int(result.meta["vertices_baked"])
        bake_seconds.append(float(result.meta["timing"]["wall_seconds"]))
        T = np.asarray(result.transfer)
        if B is not None:
            vis_rays += int(result.meta["visibility"]["rays"])
            B = result.visibility.bits
    meta = copy.deepcopy(result.meta)
    meta["mesh_hash"] = mesh_hash(mesh.vertices, mesh.faces)
    meta["rays"] = rays
    meta["vertices_baked"] = baked
    meta["orphans"] = int(mesh.orphan.sum())
    meta["timing"]["wall_seconds"] = time.perf_counter() - t0
    meta["timing"]["bake_seconds"] = bake_seconds
    if B is not None:
        meta["visibility"]["rays"] = vis_rays
    meta["refine"] = {
        "mode": "auto",
        "tol": float(tol),
        "weight": "area" if area_weighted else "edge",
        "metric": ("split relit luminance miss (SH residual + compact lights through the visibility maps) / RMS "
                   "split relit luminance of the vertices" if metric is not None
                   else "relit luminance miss / RMS relit luminance of the vertices" if light is not None
                   else "transfer L2 miss / OPEN_NORM"),
        "max_vertices": None if max_vertices is None else int(max_vertices),
        "input_vertices": int(tf0.vertices.shape[0]),
        "input_faces": int(tf0.faces.shape[0]),
        "vertices": int(mesh.n_vertices),
        "faces": int(len(mesh.faces)),
        "added": int(added),
        "passes": int(passes),
        "candidates_baked": int(cand_total),
        "stopped": stopped,
        "worst_miss": remaining[0],
        "edges_over_tol": remaining[1],
        "untested_edges": remaining[2],
        "last_pass": {"worst_miss": last[0], "rms_miss": last[1], "edges_over_tol": int(last[2])},
        "input_detail_vertices": int(detail),
        "estimate": ("candidate edge midpoints baked (two seeded halves of the detection samples) on the mesh with "
                     "those edges split, the baked vertices skipped as orphans; every kept midpoint baked again at "
                     "the full count once, on the refined mesh" if rebake
                     else "candidate edge midpoints baked on the mesh with those edges split"
                     + (" (the whole split mesh: interreflected), then the refined mesh baked" if whole else "")),
        "detect_samples": sum(int(k.get("samples", 0) or 0) for k in halves) if rebake else None,
        "new_vertex_index": -1,
    }
    if stopped == "budget reached":
        log(f"note: --max-vertices {max_vertices} reached before --tol {tol:g}: {remaining[1]} edges still miss by "
            f"more (worst {remaining[0]:.3g}) with {mesh.n_vertices} vertices, {remaining[2]} new edges untested")
    elif stopped == "pass limit":
        log(f"note: stopped after {max_passes} passes, {mesh.n_vertices} vertices; the last pass split "
            f"{last[2]} edges over --tol {tol:g} (worst {last[0]:.3g}), whose {remaining[2]} new edges are "
            "untested (a shadow's hard edge keeps its miss at any size)")
    elif added == 0:
        log(f"note: no edge of the input misses by more than --tol {tol:g} (worst {last[0]:.3g}): "
            "the input mesh already meets it, 0 vertices added")
    vis = None
    if B is not None:
        from .visibility import VisibilityMaps

        vis = VisibilityMaps(np.ascontiguousarray(B, dtype=np.uint8), maps.res)
    return TransferFile(transfer=np.ascontiguousarray(T, dtype=np.float32), vertices=mesh.vertices,
                        faces=mesh.faces, normals=mesh.normals, albedo=mesh.albedo.astype(np.float32),
                        vertex_node=mesh.vertex_node, vertex_index=mesh.vertex_index, meta=meta, visibility=vis,
                        texturing=mesh.texturing if tf0.texturing is not None else None)
