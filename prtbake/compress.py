"""Clustered PCA of a transfer (Sloan, Hall, Hart & Snyder 2003), relit straight from the compressed form.

A transfer of v vertices with m values each (m = c for a grey (v, c)
transfer; m = 3c for a coloured (v, 3, c) one, flattened channel-major: R's
c coefficients, then G's, then B's) is stored as

* K clusters, each with a mean μ_k (m,) and P basis vectors b_{k,1..P}
  (m,): the first P principal directions of the cluster's centred transfer
  vectors (orthonormal in the metric's weighted coordinates, see 1.);
* per vertex, its cluster id k(v) and P weights w_{v,p},

so x_v ≈ μ_k + Σ_p w_{v,p} b_{k,p}, in float32.  The weights are stored
as 16-bit (or 8-bit) integer codes times a float32 step per cluster and
basis vector (``weight_bits``; 32 keeps them float32): they are most of the
bytes, and 16-bit codes cost no measurable relit error (docs/compression.md).
Relighting works on the decoded float32 weights, made once at load.  A coloured
transfer may first be divided by its per-vertex albedo (``albedo``): for a
diffuse bake its three channels then differ only through interreflection,
and the albedo is stored as a float16 factor that relighting multiplies
back.

Relighting is linear in the transfer, so the exit radiance of vertex v is

    B(v) = (μ_k · L) + Σ_p w_{v,p} (b_{k,p} · L):

the light is projected onto every cluster's mean and basis once (K·(P+1)
double products of m values, per rotation), and each vertex then costs P
multiply-adds per channel instead of m.  Those K·(P+1) projections are
:func:`prtbake.relight.relight` of the means and basis vectors seen as
transfer vectors, so band truncation, rotation and rotation batches behave
exactly as for an uncompressed transfer.

The algorithm (``docs/compression.md``):

1. A metric (``metric``, :func:`band_metric`): coefficients weighted by the
   square root of the lights' band power, so that PCA minimises the relit
   error expected under any rotation of those lights.
2. k-means++ seeding (``seed``) on a seeded subsample of at most
   :data:`INIT_SAMPLE` rows, then Lloyd iterations over every row, in
   blocks of :data:`BLOCK` rows, until no assignment changes (at most
   :data:`MAX_ITER`).  An empty cluster is re-seeded at the row farthest
   from its centre; clusters are dropped only when every row already sits on
   a centre (fewer distinct rows than K).
3. CPCA refinement (``refine``, Sloan et al.'s iterative CPCA): each row
   moves to the cluster whose mean and basis reconstruct it best, and the
   clusters are refitted, until no row moves.
4. Per cluster: the mean, the covariance of the centred rows (float64,
   accumulated block by block) and its eigenvectors, largest first, each
   signed so that its largest-magnitude entry is positive.  A direction
   whose variance is zero (at most :data:`ZERO_VARIANCE` of the cluster's
   total) is stored as a zero vector with zero weights: a cluster whose
   vertices are all identical is its mean alone.
5. Weights: projections of the centred rows onto the float32 basis.

Determinism: BLAS is held to one thread and every block has a fixed shape,
so the same input gives the same bytes on the same machine whatever the
thread count.  Across machines (AVX2 against AVX-512 BLAS kernels) only the
relit error is comparable, not the bytes.

Memory beyond the input: the v cluster ids, the v × P weights, a sort order
of v indices, one block of rows at a time, and for an albedo-divided
coloured transfer one float32 copy of it.

>>> rng = np.random.default_rng(0)
>>> t = rng.random((50, 9)).astype(np.float32)
>>> ct = compress(t, clusters=4, pca=2)
>>> ct.weights.shape, ct.means.shape, ct.basis.shape
((50, 2), (4, 9), (4, 2, 9))
>>> ct.relight(np.eye(9, 3)).shape
(50, 3)
"""

from __future__ import annotations

import json
import math
import threading
from dataclasses import dataclass, field, replace

import numpy as np

from .errors import PrtbakeError
from .transfer import TransferFile, mesh_hash, validate_meta

__all__ = [
    "BLOCK",
    "INIT_SAMPLE",
    "MAX_ITER",
    "REFINE",
    "band_metric",
    "matrix_metric",
    "albedo_scale",
    "ZERO_VARIANCE",
    "CompressedTransfer",
    "CompressedTransferFile",
    "SizeChoice",
    "compress",
    "compress_to_tolerance",
    "quantise_weights",
    "DEFAULT_WEIGHT_BITS",
    "WEIGHT_BITS",
    "cluster_grid",
    "stored_bytes",
    "default_lights",
    "turned",
    "compress_transfer_file",
    "relit_error",
    "save_compressed",
    "load_compressed",
    "compressed_from_arrays",
    "sort_vertices_by_cluster",
    "TransferMinus",
]

#: rows per block of the k-means distances, the covariance and the weights
#: (a float64 block of 48 values per row is 25 MB)
BLOCK = 65536
#: rows the k-means++ seeding draws from (a seeded subsample of larger transfers)
INIT_SAMPLE = 20000
#: Lloyd iterations at most (they usually stop earlier, when no row changes cluster)
MAX_ITER = 15
#: CPCA refinement iterations after k-means (they stop early when no vertex changes cluster)
REFINE = 8
#: --tol refines only the sizes whose k-means-only error is within this factor of the tolerance (the
#: refinement lowers the relit error by up to about 1.7×: docs/compression.md)
REFINE_REACH = 2.0
#: --tol's first pass measures the k-means-only errors on at most this many vertices (a seeded subsample)
SCREEN_ROWS = 8192
#: --tol's first pass stops growing P at a K once its k-means-only error is within this factor below the
#: tolerance: the refinement, measured over every vertex, then meets it with room for the subsample's error
SCREEN_MARGIN = 1.25
#: a principal direction carrying at most this fraction of its cluster's variance is noise: stored as zero
ZERO_VARIANCE = 1e-12
#: thread tasks of the per-cluster products, and rows per task of the gather into vertex order
_GROUPS = 16
_ROWS = 131072
#: meta["compression"]["method"] of a CPCA file
METHOD = "cpca"
#: bits per stored weight: integer codes with a step per cluster and basis vector, or float32
WEIGHT_BITS = (8, 16, 32)
#: the default: 16-bit codes halve the weights' bytes at a relit error far below any tolerance asked
DEFAULT_WEIGHT_BITS = 16


def _code_dtype(bits: int):
    return {8: np.int8, 16: np.int16}[bits]


def _id_dtype(K: int):
    return np.uint8 if K <= 2**8 else np.uint16 if K <= 2**16 else np.uint32


# ----------------------------------------------------------------------------
# the compressed form
# ----------------------------------------------------------------------------
@dataclass
class CompressedTransfer:
    """A CPCA-compressed transfer.

    Attributes
    ----------
    cluster : (v,) uint8, uint16 or uint32
        Each vertex's cluster (the narrowest type that holds K).
    weights : (v, P) float32
        Each vertex's weights on its cluster's basis.
    means : (K, m) float32
        Cluster means (m = c, or 3c channel-major for a coloured transfer).
    basis : (K, P, m) float32
        Orthonormal principal directions per cluster (zero rows where the
        cluster has no variance left).
    channels : int
        1 for a grey transfer (v, c), 3 for a coloured one (v, 3, c).
    weight_bits : {32, 16, 8}
        How the weights are stored: float32, or signed integer codes of this
        many bits times ``weight_step``.
    weight_step : (K, P) float32, optional
        With integer codes: the step of each cluster's basis vector.  Every
        weight is then exactly code × step (rounded to float32 once).
    scale : (v, 3) float16, optional
        Per-vertex, per-channel factor of a coloured transfer (its albedo):
        the clusters hold the transfer divided by it, and relighting
        multiplies it back (see :func:`compress`'s ``albedo``).
    matrix : bool
        The rows are glossy transfer matrices (c, c) flattened row-major
        (m = c², ``channels`` 1): relighting gives the incident radiance
        L_in = M L, (v, c, 3), instead of exit radiance (see
        :func:`compress`'s ``matrix``).
    """

    cluster: np.ndarray
    weights: np.ndarray
    means: np.ndarray
    basis: np.ndarray
    channels: int = 1
    scale: np.ndarray | None = None
    weight_bits: int = 32
    weight_step: np.ndarray | None = None
    matrix: bool = False
    _sorted: tuple | None = field(default=None, repr=False, compare=False)
    _scratch: np.ndarray | None = field(default=None, repr=False, compare=False)
    _scratch_lock: threading.Lock = field(default_factory=threading.Lock, repr=False, compare=False)
    _coded: tuple | None = field(default=None, repr=False, compare=False)

    @property
    def n_vertices(self) -> int:
        return int(self.weights.shape[0])

    @property
    def n_clusters(self) -> int:
        return int(self.means.shape[0])

    @property
    def n_pca(self) -> int:
        return int(self.weights.shape[1])

    @property
    def n_coeffs(self) -> int:
        """c, the SH coefficients per channel (of a matrix's rows and columns)."""
        m = int(self.means.shape[1])
        return math.isqrt(m) if self.matrix else m // self.channels

    @property
    def shape(self) -> tuple:
        """Shape of the transfer it stands for: (v, c), (v, 3, c), or (v, c, c) for a matrix."""
        v, c = self.n_vertices, self.n_coeffs
        if self.matrix:
            return (v, c, c)
        return (v, c) if self.channels == 1 else (v, 3, c)

    @property
    def ndim(self) -> int:
        return len(self.shape)

    @property
    def nbytes(self) -> int:
        """Bytes of the stored arrays (ids, weight codes and steps, means, basis, albedo factor)."""
        extra = 0 if self.scale is None else self.scale.nbytes
        if self.weight_step is not None:
            extra += self.weight_step.nbytes
        weights = self.weights.size * self.weight_bits // 8
        return int(self.cluster.nbytes + weights + self.means.nbytes + self.basis.nbytes + extra)

    def weight_codes(self) -> np.ndarray:
        """(v, P) the stored weights: int8/int16 codes (weight = code × step of its cluster), or float32."""
        if self.weight_bits == 32:
            return self.weights
        step = self.weight_step.astype(np.float64)[self.cluster]
        with np.errstate(invalid="ignore", divide="ignore"):
            q = np.where(step > 0, self.weights / np.where(step > 0, step, 1.0), 0.0)
        # each weight is float32(code × step): dividing back is within 2⁻²³ × 2¹⁵ of the code, far from ½
        return np.rint(q).astype(_code_dtype(self.weight_bits))

    def validate(self, name: str = "compressed transfer") -> "CompressedTransfer":
        """Check shapes, dtypes, cluster ids and finiteness; return self."""
        v = self.weights.shape[0] if self.weights.ndim == 2 else -1
        if self.channels not in (1, 3):
            raise PrtbakeError(f"{name}: channels must be 1 or 3, got {self.channels}")
        if self.matrix and (self.channels != 1 or self.scale is not None):
            raise PrtbakeError(f"{name}: a compressed matrix has one channel and no albedo factor")
        if self.weights.ndim != 2 or self.weights.dtype != np.float32:
            raise PrtbakeError(f"{name}: weights must be (v, P) float32, got {self.weights.dtype} "
                               f"{self.weights.shape}")
        K, P = self.means.shape[0], self.weights.shape[1]
        if self.means.ndim != 2 or self.means.dtype != np.float32 or K < 1:
            raise PrtbakeError(f"{name}: means must be (K, m) float32 with K >= 1, got {self.means.dtype} "
                               f"{self.means.shape}")
        m = self.means.shape[1]
        if m % self.channels or math.isqrt(m // self.channels) ** 2 != m // self.channels or m == 0:
            raise PrtbakeError(f"{name}: means have {m} values per cluster, not {self.channels} × n_bands²")
        if self.basis.shape != (K, P, m) or self.basis.dtype != np.float32:
            raise PrtbakeError(f"{name}: basis must be ({K}, {P}, {m}) float32, got {self.basis.dtype} "
                               f"{self.basis.shape}")
        if self.cluster.shape != (v,) or self.cluster.dtype.kind != "u":
            raise PrtbakeError(f"{name}: cluster ids must be ({v},) unsigned integers, got {self.cluster.dtype} "
                               f"{self.cluster.shape}")
        if v and int(self.cluster.max()) >= K:
            raise PrtbakeError(f"{name}: cluster id {int(self.cluster.max())} is out of range for {K} clusters")
        if self.weight_bits not in WEIGHT_BITS:
            raise PrtbakeError(f"{name}: weight_bits must be one of {WEIGHT_BITS}, got {self.weight_bits}")
        if self.weight_bits == 32 and self.weight_step is not None:
            raise PrtbakeError(f"{name}: float32 weights take no weight_step")
        if self.weight_bits < 32:
            st = self.weight_step
            if st is None or st.shape != (K, P) or st.dtype != np.float32:
                raise PrtbakeError(f"{name}: {self.weight_bits}-bit weights need a ({K}, {P}) float32 weight_step, "
                                   f"got {None if st is None else (st.dtype, st.shape)}")
            if not (np.isfinite(st).all() and (st >= 0).all()):
                raise PrtbakeError(f"{name}: weight_step must be finite and >= 0")
        if self.scale is not None:
            if self.channels != 3 or self.scale.shape != (v, 3) or self.scale.dtype != np.float16:
                raise PrtbakeError(f"{name}: scale must be ({v}, 3) float16 of a coloured transfer, got "
                                   f"{self.scale.dtype} {self.scale.shape}")
            if not (np.isfinite(self.scale).all() and (self.scale >= 0).all()):
                raise PrtbakeError(f"{name}: scale must be finite and >= 0")
        for label, a in (("weights", self.weights), ("means", self.means), ("basis", self.basis)):
            if not np.isfinite(a).all():
                raise PrtbakeError(f"{name}: {label} hold NaN or Inf")
        return self

    # -- relighting ---------------------------------------------------------
    def _order(self):
        """(inverse order or None, cluster groups, offsets, weights in cluster order, float32 scale): made once.

        Relighting works on the weights sorted by cluster, where each cluster
        is one contiguous (n_k, P + 1) @ (P + 1, 3) product, and then gathers
        the rows back into vertex order through the inverse permutation (a
        gather, which numpy does several times faster than the equivalent
        scatter through the order itself).
        """
        if self._sorted is None:
            inverse, groups, offsets = self._layout()
            order = np.argsort(self.cluster, kind="stable")
            # one (P + 1)-column block per vertex, the leading 1 picking up the mean's projection
            ws = np.ones((self.n_vertices, self.n_pca + 1), dtype=np.float32)
            ws[:, 1:] = self.weights[order]
            # the albedo factor widened once: converting float16 on every relight cost a pass of its own
            scale = None if self.scale is None else self.scale.astype(np.float32)
            self._sorted = (inverse, groups, offsets, ws, scale)
        return self._sorted

    def _layout(self):
        """(inverse order or None, cluster groups, offsets) of the vertices in cluster order.

        ``inverse`` is None when the vertices are already in cluster order (a
        file written with sort_vertices): the products then write the result
        in vertex order, with no gather.  The clusters are grouped into about
        _GROUPS runs of similar row counts, one thread task each.
        """
        order = np.argsort(self.cluster, kind="stable")
        inverse = np.zeros(self.n_vertices, dtype=np.intp)
        inverse[order] = np.arange(self.n_vertices)
        if self.n_vertices < 2 or bool((self.cluster[1:] >= self.cluster[:-1]).all()):
            inverse = None
        counts = np.bincount(self.cluster, minlength=self.n_clusters)
        offsets = np.concatenate([[0], np.cumsum(counts)])
        bounds = np.searchsorted(offsets, np.linspace(0, self.n_vertices, _GROUPS + 1)[1:-1])
        groups = [g for g in np.split(np.arange(self.n_clusters), bounds) if g.size]
        return inverse, groups, offsets

    def project_light(self, light_coeffs, rotation=None, *, on_mismatch: str = "warn") -> np.ndarray:
        """The light's double product with every cluster's mean and basis vectors.

        Returns
        -------
        (K, P + 1, 3) float32, or (R, K, P + 1, 3) for R rotations: index 0
        of the second-to-last axis is the mean's projection.
        """
        return self._project(light_coeffs, rotation, on_mismatch).astype(np.float32)

    def _project(self, light_coeffs, rotation, on_mismatch) -> np.ndarray:
        """:meth:`project_light` in float64 (the compiled relight folds the steps in before rounding)."""
        from .relight import relight

        K, P, m = self.basis.shape
        rows = np.concatenate([self.means[:, None, :], self.basis], axis=1).reshape(K * (P + 1), m)
        if self.matrix:
            return self._project_matrix(rows, light_coeffs, rotation)
        if self.channels == 3:
            rows = rows.reshape(K * (P + 1), 3, m // 3)
        G = relight(rows.astype(np.float64), light_coeffs, rotation, on_mismatch=on_mismatch)
        return G.reshape(G.shape[:-2] + (K, P + 1, 3))

    def _project_matrix(self, rows, light_coeffs, rotation) -> np.ndarray:
        """(K, P + 1, 3c) or (R, K, P + 1, 3c): each cluster's mean and basis matrices applied to the light.

        Entry [k, p, 3i + ch] is (B_kp L)_i of channel ch, so that a vertex's
        [1, w] @ G[k] is its L_in = M L laid out as (c, 3).  The light must
        have at least c coefficients: the first c are used, exact for the
        matrix (its columns stop at band n − 1).
        """
        from .glossy import matrix_light

        K, P1 = self.n_clusters, self.n_pca + 1
        c = self.n_coeffs
        L = matrix_light(light_coeffs, c, rotation, what="the matrix")  # (c, 3) or (R, c, 3)
        B = rows.astype(np.float64).reshape(K * P1 * c, c)
        if L.ndim == 3:
            G = np.einsum("xj,rjn->rxn", B, L).reshape(L.shape[0], K, P1, 3 * c)
        else:
            G = (B @ L).reshape(K, P1, 3 * c)
        return G

    def relight(self, light_coeffs, rotation=None, *, on_mismatch: str = "warn") -> np.ndarray:
        """Exit radiance per vertex from the compressed form, as :func:`prtbake.relight.relight`; for a
        matrix, the incident radiance L_in = M (D L) as :func:`prtbake.glossy.incident_radiance`.

        Returns
        -------
        (v, 3) float32, or (R, v, 3) for R rotations; a matrix's (v, c, 3), or (R, v, c, 3).
        """
        G = self._project(light_coeffs, rotation, on_mismatch)
        gs = G if G.ndim == 4 else G[None]
        from .kernels import cpca as kernel

        fast = kernel.compiled(self.n_vertices * gs.shape[0] * gs.shape[-1] * kernel.SAVES_NS_PER_VALUE * 1e-9)
        if fast is not None:
            outs = [self._expand_compiled(fast, g) for g in gs]
        else:
            outs = [self._scaled(self._expand(g.astype(np.float32))) for g in gs]
        out = np.stack(outs) if G.ndim == 4 else outs[0]
        return out.reshape(out.shape[:-1] + (self.n_coeffs, 3)) if self.matrix else out

    def _coded_order(self):
        """(inverse order or None, runs of clusters (k0, k1), offsets, codes (P, v) in cluster order, float32
        scale in cluster order or (0, 0)): what the compiled relight reads, made once.

        The codes are transposed so that one basis vector's codes of a run of
        vertices are contiguous (:func:`prtbake.kernels.cpca.expand_sorted`);
        float32 weights stand in as codes with a step of 1.
        """
        if self._coded is None:
            inverse, _, offsets = self._layout()
            codes = self.weight_codes()
            order = None if inverse is None else np.argsort(self.cluster, kind="stable")
            codes_t = np.ascontiguousarray((codes if order is None else codes[order]).T)
            if self.scale is None:
                scale = np.zeros((0, 0), dtype=np.float32)
            else:
                scale = (self.scale if order is None else self.scale[order]).astype(np.float32)
            # one run of clusters of similar row counts per core: each is one kernel call
            from .parallel import thread_count

            n = min(thread_count(), self.n_clusters)
            bounds = np.searchsorted(offsets, np.linspace(0, self.n_vertices, n + 1)[1:-1])
            runs = [(int(g[0]), int(g[-1]) + 1) for g in np.split(np.arange(self.n_clusters), bounds) if g.size]
            self._coded = (inverse, runs, offsets.astype(np.int64), codes_t, scale)
        return self._coded

    def _expand_compiled(self, fast, G: np.ndarray) -> np.ndarray:
        """[1, w] @ G[k(v)] per vertex (times the albedo factor) by the compiled kernel, from the codes.

        The steps are folded into G in float64 and rounded once: G'[k, p] =
        s_kp · G[k, p], so that code × G' is the decoded weight's product.
        """
        from .kernels.cpca import run_parts

        inverse, runs, offsets, codes_t, scale = self._coded_order()
        Gf = G.copy()
        if self.weight_step is not None:
            Gf[:, 1:, :] *= self.weight_step.astype(np.float64)[:, :, None]
        Gf = np.ascontiguousarray(Gf, dtype=np.float32)
        v, width = self.n_vertices, G.shape[-1]
        dst = np.zeros((v, width), dtype=np.float32)
        run_parts(lambda r: fast(offsets, codes_t, Gf, scale, dst, r[0], r[1]), runs)
        if inverse is None:
            return dst
        out = np.zeros((v, width), dtype=np.float32)
        step = -(-v // len(runs))

        def gather(a):
            np.take(dst, inverse[a:a + step], axis=0, out=out[a:a + step], mode="clip")

        run_parts(gather, range(0, v, step))
        return out

    # -- numpy's route ------------------------------------------------------
    def _scaled(self, out: np.ndarray) -> np.ndarray:
        if self.scale is not None:
            out *= self._order()[4]
        return out

    def _expand(self, G: np.ndarray) -> np.ndarray:
        """Per vertex: [1, w] @ G[k(v)], cluster by cluster over the cluster-sorted weights.

        Each output row is written by exactly one product, so the result does
        not depend on the thread count.
        """
        v, width = self.n_vertices, G.shape[-1]
        if self._order()[0] is None:  # in cluster order already: the products write the result itself
            out = np.zeros((v, width), dtype=np.float32)
            self._products_and_gather(G, out, None)
            return out
        # the cluster-order scratch is kept between relights: faulting in 12 bytes a vertex of fresh pages
        # doubled the time of a relight of 10⁶ vertices (``prtbake bench relight``); a concurrent relight of
        # the same object finds it taken and uses its own
        owned = self._scratch_lock.acquire(blocking=False)
        try:
            if owned and (self._scratch is None or self._scratch.shape[1] != width):
                self._scratch = np.zeros((v, width), dtype=np.float32)
            sorted_out = self._scratch if owned else np.zeros((v, width), dtype=np.float32)
            out = np.zeros((v, width), dtype=np.float32)
            self._products_and_gather(G, sorted_out, out)
        finally:
            if owned:
                self._scratch_lock.release()
        return out

    def _products_and_gather(self, G, sorted_out, out):
        from .parallel import one_blas_thread, thread_map

        inverse, groups, offsets, ws, _ = self._order()
        v = self.n_vertices

        def products(ks):
            for k in ks:
                a, b = offsets[k], offsets[k + 1]
                np.matmul(ws[a:b], G[k], out=sorted_out[a:b])

        def gather(a):
            np.take(sorted_out, inverse[a:a + _ROWS], axis=0, out=out[a:a + _ROWS], mode="clip")

        with one_blas_thread():
            for _ in thread_map(products, groups):
                pass
        if inverse is not None:
            for _ in thread_map(gather, range(0, v, _ROWS)):
                pass

    # -- the transfer it stands for ------------------------------------------
    def decompress(self, rows=None) -> np.ndarray:
        """The transfer it stands for, (v, c) or (v, 3, c) float32 (``rows``: only those vertices)."""
        idx = np.arange(self.n_vertices) if rows is None else np.asarray(rows)
        k = self.cluster[idx].astype(np.intp)
        x = self.means[k].astype(np.float64)
        x += np.einsum("vp,vpm->vm", self.weights[idx].astype(np.float64), self.basis[k].astype(np.float64))
        x = x.astype(np.float32)
        if self.matrix:
            return x.reshape(len(idx), self.n_coeffs, self.n_coeffs)
        if self.channels == 1:
            return x
        x = x.reshape(len(idx), 3, -1)
        return x if self.scale is None else (x * self.scale[idx].astype(np.float32)[:, :, None])

    def truncated(self, pca: int) -> "CompressedTransfer":
        """The same clusters with only the first ``pca`` basis vectors (PCA is nested: the same bytes
        as compressing with ``pca`` directly)."""
        if not 0 <= pca <= self.n_pca:
            raise ValueError(f"pca must be between 0 and {self.n_pca}, got {pca}")
        step = None if self.weight_step is None else np.ascontiguousarray(self.weight_step[:, :pca])
        return replace(self, weights=np.ascontiguousarray(self.weights[:, :pca]), weight_step=step,
                       basis=np.ascontiguousarray(self.basis[:, :pca]), _sorted=None, _coded=None, _scratch=None,
                       _scratch_lock=threading.Lock())


class TransferMinus:
    """A compressed transfer minus an uncompressed one of the same shape, relit as the difference of the two
    relights (the bounce part of an interreflected compressed bake: T − T_direct, with no decompression).

    >>> t = np.random.default_rng(0).random((20, 9)).astype(np.float32)
    >>> TransferMinus(compress(t, 2, 1), t).relight(np.eye(9, 3)).shape
    (20, 3)
    """

    def __init__(self, compressed: CompressedTransfer, minus):
        self.compressed = compressed
        self.minus = np.asarray(minus)
        if self.minus.shape != compressed.shape:
            raise ValueError(f"minus has shape {self.minus.shape}, the compressed transfer {compressed.shape}")

    @property
    def shape(self) -> tuple:
        return self.compressed.shape

    def relight(self, light_coeffs, rotation=None, *, on_mismatch: str = "warn") -> np.ndarray:
        from .relight import relight

        a = self.compressed.relight(light_coeffs, rotation, on_mismatch=on_mismatch)
        return a - relight(self.minus, light_coeffs, rotation, on_mismatch=on_mismatch)


def stored_bytes(v: int, K: int, P: int, m: int, weight_bits: int = 32) -> int:
    """Bytes of a CPCA form: ids + v·P weights (+ K·P float32 steps for integer codes) + K·(P+1)·m float32.

    >>> stored_bytes(1000, 16, 4, 16)
    22120
    >>> stored_bytes(1000, 16, 4, 16, weight_bits=16)
    14376
    """
    steps = 0 if weight_bits == 32 else 4 * K * P
    return int(v * np.dtype(_id_dtype(K)).itemsize + v * P * weight_bits // 8 + steps + 4 * K * (P + 1) * m)


def quantise_weights(ct: "CompressedTransfer", weight_bits: int) -> "CompressedTransfer":
    """``ct`` with its float32 weights rounded to ``weight_bits``-bit codes: a step per cluster and basis
    vector, max |weight| / (2^(bits-1) − 1), so each code uses the full range.

    Rounding to the nearest code moves each weight by at most half a step, in
    the metric's weighted space where the basis is orthonormal: a vertex's
    weighted transfer error grows by at most √(Σ_p step_p²) / 2.
    """
    if weight_bits not in WEIGHT_BITS:
        raise ValueError(f"weight_bits must be one of {WEIGHT_BITS}, got {weight_bits!r}")
    if ct.weight_bits != 32:
        raise ValueError("the weights are already quantised")
    if weight_bits == 32:
        return ct
    K, P = ct.n_clusters, ct.n_pca
    top = np.zeros((K, P), dtype=np.float64)
    if P:
        np.maximum.at(top, ct.cluster.astype(np.intp), np.abs(ct.weights.astype(np.float64)))
    step = (top / (2 ** (weight_bits - 1) - 1)).astype(np.float32)
    s = step.astype(np.float64)[ct.cluster]
    lim = 2 ** (weight_bits - 1) - 1
    with np.errstate(invalid="ignore", divide="ignore"):
        codes = np.clip(np.rint(np.where(s > 0, ct.weights / np.where(s > 0, s, 1.0), 0.0)), -lim, lim)
    weights = (codes * s).astype(np.float32)
    return replace(ct, weights=weights, weight_bits=weight_bits, weight_step=step, _sorted=None, _coded=None,
                   _scratch=None,
                   _scratch_lock=threading.Lock())


# ----------------------------------------------------------------------------
# input
# ----------------------------------------------------------------------------
def _flat(transfer) -> tuple[np.ndarray, int]:
    """(v, m) view of a (v, c) or (v, 3, c) transfer (no copy for float32) and its channel count."""
    t = np.asarray(transfer)
    if t.dtype.kind != "f":
        raise TypeError(f"transfer must be a float array, got dtype {t.dtype}")
    if t.ndim == 2:
        ch = 1
    elif t.ndim == 3 and t.shape[1] == 3:
        ch = 3
    else:
        raise ValueError(f"transfer must have shape (v, c) or (v, 3, c), got {t.shape}")
    c = t.shape[-1]
    if c < 1 or math.isqrt(c) ** 2 != c:
        raise ValueError(f"transfer: the coefficient axis has length {c}, not a square n_bands**2")
    if t.shape[0] < 1:
        raise PrtbakeError("transfer has no vertices: nothing to compress")
    X = t.reshape(t.shape[0], -1)
    bad = ~np.isfinite(X).all(axis=1)
    if bad.any():
        rows = np.flatnonzero(bad)
        more = f" (and {rows.size - 1} more)" if rows.size > 1 else ""
        raise PrtbakeError(f"transfer of vertex {int(rows[0])}{more} holds NaN or Inf: refusing to compress it")
    return X, ch


def _blocks(n: int):
    for s in range(0, n, BLOCK):
        yield s, min(n, s + BLOCK)


# ----------------------------------------------------------------------------
# k-means and the CPCA refinement, in the metric's weighted space
# ----------------------------------------------------------------------------
def _rows(X: np.ndarray, sel, w: np.ndarray) -> np.ndarray:
    """Rows ``sel`` of X in the weighted space, float64."""
    return X[sel].astype(np.float64) * w


def _kmeanspp(S: np.ndarray, K: int, rng) -> np.ndarray:
    """k-means++ centres (≤ K of them, fewer when S has fewer distinct rows) of the rows of S."""
    n = S.shape[0]
    first = int(rng.integers(n))
    centres = [S[first]]
    d2 = ((S - S[first]) ** 2).sum(axis=1)
    while len(centres) < K:
        total = float(d2.sum())
        if not total > 0:
            break  # every row sits on a centre: there are no more distinct rows
        cum = np.cumsum(d2)
        j = min(int(np.searchsorted(cum, rng.random() * cum[-1], side="right")), n - 1)
        while j > 0 and d2[j] == 0:  # never pick a row already on a centre (rounding at the cumsum's end)
            j -= 1
        centres.append(S[j])
        np.minimum(d2, ((S - S[j]) ** 2).sum(axis=1), out=d2)
    return np.array(centres, dtype=np.float64)


def _assign(X: np.ndarray, w: np.ndarray, C: np.ndarray):
    """Nearest centre of every row, and the squared distance to it, block by block (float64)."""
    v = X.shape[0]
    ids = np.zeros(v, dtype=np.int64)
    dist = np.zeros(v, dtype=np.float64)
    cc = (C * C).sum(axis=1)
    C2 = -2.0 * C.T
    for a, b in _blocks(v):
        x = _rows(X, slice(a, b), w)
        d = x @ C2  # |x - c|² less the row's own |x|², which does not change the nearest centre
        d += cc
        ids[a:b] = np.argmin(d, axis=1)  # ties go to the lowest index
        dist[a:b] = np.maximum(d[np.arange(b - a), ids[a:b]] + (x * x).sum(axis=1), 0.0)
    return ids, dist


def _means(X: np.ndarray, w: np.ndarray, ids: np.ndarray, K: int):
    """(K, m) float64 means and (K,) counts, summed block by block in a fixed order."""
    m = X.shape[1]
    sums = np.zeros((K, m), dtype=np.float64)
    counts = np.bincount(ids, minlength=K)
    for a, b in _blocks(X.shape[0]):
        i = ids[a:b]
        order = np.argsort(i, kind="stable")
        x = _rows(X, slice(a, b), w)[order]
        ends = np.cumsum(np.bincount(i, minlength=K))
        # each cluster's rows of the block, contiguous after the stable sort, summed in row order
        for k in np.flatnonzero(np.diff(ends, prepend=0)):
            sums[k] += x[ends[k - 1] if k else 0:ends[k]].sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return sums / counts[:, None], counts


def _dense(ids: np.ndarray) -> np.ndarray:
    """Renumber cluster ids to 0..K'-1, dropping empty clusters (order kept)."""
    used = np.flatnonzero(np.bincount(ids))
    remap = np.zeros(int(ids.max()) + 1, dtype=np.int64)
    remap[used] = np.arange(used.size)
    return remap[ids]


def _kmeans(X: np.ndarray, w: np.ndarray, K: int, rng) -> np.ndarray:
    """Cluster ids (v,) int64 in 0..K'-1, K' ≤ K (fewer only when X has fewer distinct rows)."""
    v = X.shape[0]
    sample = np.sort(rng.choice(v, INIT_SAMPLE, replace=False)) if v > INIT_SAMPLE else slice(None)
    C = _kmeanspp(_rows(X, sample, w), K, rng)
    ids, dist = _assign(X, w, C)
    for _ in range(MAX_ITER):
        C_new, counts = _means(X, w, ids, C.shape[0])
        for k in np.flatnonzero(counts == 0):  # re-seed at the row farthest from its centre
            j = int(np.argmax(dist))
            if not dist[j] > 0:
                break
            C_new[k] = _rows(X, j, w)
            dist[j] = 0.0
        C_new = C_new[np.isfinite(C_new).all(axis=1)]
        new_ids, dist = _assign(X, w, C_new)
        changed = C_new.shape[0] != C.shape[0] or not np.array_equal(new_ids, ids)
        ids, C = new_ids, C_new
        if not changed:
            break
    return _dense(ids)


def _fit(X: np.ndarray, w: np.ndarray, ids: np.ndarray, P: int):
    """Per-cluster weighted-space means (K, m) and orthonormal principal directions (K, P, m), float64."""
    K = int(ids.max()) + 1
    m = X.shape[1]
    mu, _ = _means(X, w, ids, K)
    order = np.argsort(ids, kind="stable")
    offsets = np.concatenate([[0], np.cumsum(np.bincount(ids, minlength=K))])
    basis = np.zeros((K, P, m), dtype=np.float64)
    if P:
        for k in range(K):
            members = order[offsets[k]:offsets[k + 1]]
            cov = np.zeros((m, m), dtype=np.float64)
            for a, b in _blocks(members.size):
                d = _rows(X, members[a:b], w) - mu[k]
                cov += d.T @ d
            basis[k] = _principal(cov, P)
    return mu, basis, order, offsets


def _reassign(X: np.ndarray, w: np.ndarray, mu: np.ndarray, basis: np.ndarray) -> np.ndarray:
    """Each row's cluster of least reconstruction error |x − μ_k|² − Σ_p ((x − μ_k)·b_kp)² (CPCA's distance)."""
    K, P, m = basis.shape
    v = X.shape[0]
    Bf = basis.reshape(K * P, m)
    muB = np.einsum("km,kpm->kp", mu, basis)
    mm = (mu * mu).sum(axis=1)
    rows = max(256, (1 << 22) // (K * (P + 1)))  # a block of n × K × P float64 stays at 32 MB
    ids = np.zeros(v, dtype=np.int64)
    for a in range(0, v, rows):
        b = min(v, a + rows)
        x = _rows(X, slice(a, b), w)
        e = x @ (-2.0 * mu.T)  # the row's own |x|² is left out: it does not change the best cluster
        e += mm
        if P:
            proj = x @ Bf.T
            proj -= muB.reshape(1, K * P)
            np.square(proj, out=proj)
            # the sum over each cluster's P projections as a matrix-vector product (numpy's reduction
            # over a short last axis is several times slower)
            e -= (proj.reshape(-1, P) @ np.ones(P)).reshape(b - a, K)
        ids[a:b] = np.argmin(e, axis=1)
    return ids


# ----------------------------------------------------------------------------
# compression
# ----------------------------------------------------------------------------
def band_metric(lights, channels: int = 1) -> np.ndarray:
    """(m,) weights of the coefficients: the square root of the lights' mean band power.

    For a light turned by a uniformly random rotation, the expected squared
    relit error of a transfer error ΔT is Σ_l A_l |ΔT_l|² (the rotation
    averages the light's band l to A_l = Σ_m L_lm² / (2l + 1)), so PCA in
    coordinates scaled by √A_l minimises the relit error expected under any
    rotation of the lights, where plain PCA minimises the transfer's own
    error.  A band with (next to) no power keeps a weight of 10⁻³ of the
    strongest, so every coefficient stays invertible.
    """
    from .sh import band_of_each

    Ls = [np.asarray(L, dtype=np.float64) for L in lights]
    c = Ls[0].shape[0]
    n = math.isqrt(c)
    band = band_of_each(n)
    A = np.zeros((n, 3))
    for L in Ls:
        L = np.repeat(L[:, None], 3, axis=1) if L.ndim == 1 else L
        for ch in range(3):
            A[:, ch] += np.bincount(band, weights=L[:c, ch] ** 2, minlength=n) / (2 * np.arange(n) + 1)
    A = A / len(Ls)
    if channels == 1:
        A = A.mean(axis=1, keepdims=True)
    r = np.sqrt(np.maximum(A, 1e-6 * A.max())) if A.max() > 0 else np.ones_like(A)
    return np.concatenate([r[band, k] for k in range(r.shape[1])]) / r.max()


def compress(transfer, clusters: int, pca: int, *, seed: int = 0, metric=None, refine: int = REFINE,
             albedo=None, weight_bits: int = 32, notes: list | None = None,
             matrix: bool = False) -> CompressedTransfer:
    """CPCA of a transfer: ``clusters`` clusters of ``pca`` principal directions each.

    Parameters
    ----------
    transfer : (v, c) or (v, 3, c) float
        The transfer (as baked; any float dtype, compressed in float64 blocks).
    clusters : int
        K ≥ 1.  More clusters than distinct transfer vectors is allowed: each
        distinct vector gets its own cluster (exact), and a note says so.
    pca : int
        P ≥ 0 basis vectors per cluster, at most m (c, or 3c coloured).
    seed : int
        The k-means++ seed.
    metric : (m,) float, optional
        Positive per-value weights of the distance (:func:`band_metric`);
        default all ones (plain PCA of the transfer).
    refine : int
        CPCA iterations after k-means: reassign each vertex to the cluster
        whose mean and basis reconstruct it best, refit (Sloan et al. 2003,
        iterative CPCA); they stop early when no vertex moves.
    albedo : (v, 3) float, optional
        A coloured transfer's per-vertex albedo (ρ/π is folded into diffuse
        transfer): the clusters then hold T_k / ρ_k, which for a diffuse
        bake differs between channels only through interreflection, and
        the (float16, at least 2⁻¹⁴) albedo is stored to multiply back.
    weight_bits : {32, 16, 8}
        Store the weights as float32 or as integer codes of this many bits
        (:func:`quantise_weights`).
    notes : list, optional
        Receives one-line notes about what was adjusted.
    matrix : bool
        ``transfer`` is a glossy transfer's (v, c, c) matrices: they are
        clustered as (v, c²) rows (row-major, so row i of M is values
        i·c .. i·c + c − 1), and the result relights to L_in = M L
        (:attr:`CompressedTransfer.matrix`).  Use :func:`matrix_metric`.

    Returns
    -------
    CompressedTransfer
        Its basis vectors are orthonormal in the metric's weighted space.

    Raises
    ------
    PrtbakeError
        For a transfer row holding NaN or Inf (naming the first such vertex).
    """
    from .parallel import one_blas_thread

    X, ch = _flat(_matrix_rows(transfer) if matrix else transfer)
    v, m = X.shape
    scale = None
    if matrix and albedo is not None:
        raise ValueError("albedo factors a coloured (v, 3, c) transfer, not a matrix")
    if albedo is not None:
        if ch != 3:
            raise ValueError("albedo factors a coloured (v, 3, c) transfer only")
        scale = albedo_scale(albedo, v)
        X = _divide_albedo(X.reshape(v, 3, -1), scale).reshape(v, m)
    if isinstance(clusters, bool) or not isinstance(clusters, (int, np.integer)) or clusters < 1:
        raise ValueError(f"clusters must be an integer >= 1, got {clusters!r}")
    if isinstance(pca, bool) or not isinstance(pca, (int, np.integer)) or not 0 <= pca <= m:
        raise ValueError(f"pca must be an integer between 0 and {m} (the values per vertex), got {pca!r}")
    if isinstance(refine, bool) or not isinstance(refine, (int, np.integer)) or refine < 0:
        raise ValueError(f"refine must be an integer >= 0, got {refine!r}")
    if weight_bits not in WEIGHT_BITS:
        raise ValueError(f"weight_bits must be one of {WEIGHT_BITS}, got {weight_bits!r}")
    w = np.ones(m) if metric is None else np.asarray(metric, dtype=np.float64)
    if w.shape != (m,) or not (np.isfinite(w).all() and (w > 0).all()):
        raise ValueError(f"metric must be ({m},) positive finite weights, got shape {w.shape}")
    K, P = int(clusters), int(pca)
    with one_blas_thread():
        ids = _kmeans(X, w, K, np.random.default_rng(seed))
        K_eff = int(ids.max()) + 1
        if K_eff < K and notes is not None:
            # k-means drops a cluster only when every row already sits on a centre
            notes.append(f"{K} clusters asked, but the {v} vertices have only {K_eff} distinct transfer "
                         f"vector{'s' if K_eff > 1 else ''}: using {K_eff} clusters, each exact")
        mu, basis, order, offsets = _fit(X, w, ids, P)
        for _ in range(refine if K_eff > 1 else 0):
            new = _dense(_reassign(X, w, mu, basis))
            if np.array_equal(new, ids):
                break
            ids = new
            mu, basis, order, offsets = _fit(X, w, ids, P)
        K_eff = int(ids.max()) + 1
        means = (mu / w).astype(np.float32)
        stored = (basis / w).astype(np.float32)
        weights = np.zeros((v, P), dtype=np.float32)
        if P:
            for k in range(K_eff):
                members = order[offsets[k]:offsets[k + 1]]
                Bw = stored[k].astype(np.float64) * w
                for a, b in _blocks(members.size):
                    rows = members[a:b]
                    d = (X[rows].astype(np.float64) - means[k]) * w
                    weights[rows] = (d @ Bw.T).astype(np.float32)
    ct = CompressedTransfer(cluster=ids.astype(_id_dtype(K_eff)), weights=weights, means=means, basis=stored,
                            channels=ch, scale=scale, matrix=bool(matrix))
    return quantise_weights(ct, weight_bits)


def _matrix_rows(matrix) -> np.ndarray:
    """(v, c²) row-major view of (v, c, c) glossy transfer matrices (no copy for a contiguous array)."""
    M = np.asarray(matrix)
    if M.ndim != 3 or M.shape[1] != M.shape[2]:
        raise ValueError(f"matrix must have shape (v, c, c), got {M.shape}")
    return M.reshape(M.shape[0], -1)


def matrix_metric(lights) -> np.ndarray:
    """(c²,) weights of a flattened matrix's values: value (i, j) gets column j's :func:`band_metric` weight.

    The error of L_in = M L under a uniformly random rotation of a light is
    Σ_i Σ_l A_l Σ_{j in band l} ΔM_ij² (the rotation makes the light's
    coefficients uncorrelated, each of band l with mean square A_l), so
    scaling column j by √A_band(j) is :func:`band_metric`'s argument again,
    with every row i of M counted alike, as L_in's RMSE counts them.
    """
    w = band_metric(lights, 1)
    return np.tile(w, w.shape[0])


#: an albedo below this (float16's smallest normal number) is stored as 0: the channel's transfer,
#: at most this fraction of a white one, is then reproduced as 0
MIN_SCALE = 2.0**-14


def albedo_scale(albedo, v: int) -> np.ndarray:
    """(v, 3) float16 factor from an albedo: the albedo rounded to float16, 0 below :data:`MIN_SCALE`."""
    a = np.asarray(albedo, dtype=np.float64)
    if a.shape != (v, 3) or not np.isfinite(a).all() or (a < 0).any():
        raise ValueError(f"albedo must be ({v}, 3) finite values >= 0, got shape {a.shape}")
    return np.where(a < MIN_SCALE, 0.0, a).astype(np.float16)


def _divide_albedo(T3: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """(v, 3, c) T_k / ρ_k; a channel of zero albedo takes the mean of the vertex's other channels, so
    that the row stays as simple as its neighbours' (whatever it holds is multiplied back by 0)."""
    s = scale.astype(np.float32)
    ok = s > 0
    X = np.where(ok[:, :, None], T3 / np.where(ok, s, 1.0)[:, :, None], 0.0).astype(np.float32)
    if not ok.all():
        fill = X.sum(axis=1) / np.maximum(ok.sum(axis=1), 1)[:, None]
        X = np.where(ok[:, :, None], X, fill[:, None, :])
    return X


def _principal(cov: np.ndarray, P: int) -> np.ndarray:
    """(P, m) leading eigenvectors of a covariance, signed (largest |entry| positive); zero-variance ones zeroed."""
    m = cov.shape[0]
    out = np.zeros((P, m), dtype=np.float64)
    evals, V = np.linalg.eigh(cov)
    evals, V = evals[::-1][:P], V[:, ::-1][:, :P].T  # largest first
    total = float(np.trace(cov))
    for p in range(V.shape[0]):
        if total > 0 and evals[p] > ZERO_VARIANCE * total:
            j = int(np.argmax(np.abs(V[p])))
            out[p] = V[p] if V[p, j] > 0 else -V[p]
    return out


# ----------------------------------------------------------------------------
# error against lights, and the size picked for a tolerance
# ----------------------------------------------------------------------------
def turned(light, count: int, seed: int = 0) -> list:
    """``light`` (c, 3) unturned and under ``count - 1`` seeded uniformly random rotations: ``count`` lights."""
    from .relight import rotate_light
    from .rotation import quat_to_matrix

    L = np.asarray(light, dtype=np.float64)
    out = [L]
    if count > 1:
        q = np.random.default_rng(seed).normal(size=(count - 1, 4))  # uniform rotations once normalised
        out.extend(rotate_light(L, quat_to_matrix(q / np.linalg.norm(q, axis=1, keepdims=True))))
    return out


#: rotations of each light that --tol and the metric are measured under (the light itself, then random turns)
TURNS = 4


def default_lights(n_bands: int, up: str = "y", *, count: int = TURNS, seed: int = 0) -> list:
    """The lights ``--tol`` is measured under when no probe is given: (c, 3) SH-frame coefficients.

    prtbake's analytic ``sun-sky`` and ``studio`` lights, each unturned and
    under ``count - 1`` seeded uniformly random rotations (2·count lights).
    """
    from .scenes import analytic_light

    return [L for spec in ("sun-sky", "studio") for L in turned(analytic_light(spec, n_bands, up), count, seed)]


def relit_error(reference, approx) -> float:
    """Relative RMSE of relit radiance over vertices: ‖approx − reference‖ / ‖reference‖ (Frobenius over
    vertices and channels, float64)."""
    ref = np.asarray(reference, dtype=np.float64)
    den = float(np.sqrt((ref * ref).sum()))
    num = float(np.sqrt(((np.asarray(approx, dtype=np.float64) - ref) ** 2).sum()))
    return num / den if den > 0 else (0.0 if num == 0 else math.inf)


def _errors_by_pca(ct: CompressedTransfer, refs: list, lights: list, *, rows=None, stop_at=None) -> np.ndarray:
    """(P_max + 1,) worst relit error over the lights for every P = 0..P_max of one clustering.

    ``rows``: measure on those vertices only (``refs`` are then the
    references of those rows).  ``stop_at``: stop once the worst error is at
    most this; the errors of the larger P are then NaN (not measured).
    """
    P = ct.n_pca
    worst = np.full(P + 1, np.nan)
    idx = slice(None) if rows is None else rows
    ids = ct.cluster[idx].astype(np.intp)
    W = ct.weights[idx].astype(np.float64)
    s = 1.0 if ct.scale is None else ct.scale[idx].astype(np.float64)
    Gs, Bs = [], []
    for L in lights:
        G = ct._project(L, None, "ignore")  # (K, P+1, W) float64
        Gs.append(G)
        Bs.append(G[ids, 0].copy())
    for p in range(P + 1):
        if p:
            for G, B in zip(Gs, Bs):
                B += W[:, p - 1:p] * G[ids, p]
        worst[p] = max(relit_error(ref, B * s) for ref, B in zip(refs, Bs))
        if stop_at is not None and worst[p] <= stop_at:
            break
    return worst


@dataclass(frozen=True)
class SizeChoice:
    """The (K, P) that :func:`compress_to_tolerance` picked, and the grid it measured.

    ``met`` is False when no candidate reached the tolerance; then the most
    accurate candidate is the choice and ``note`` says what was reached.
    ``grid`` holds (K asked, K kept, P, bytes, error, refined, weight bits)
    for every candidate.
    """

    compressed: CompressedTransfer
    clusters: int
    pca: int
    error: float
    bytes: int
    met: bool
    note: str | None
    grid: tuple


def cluster_grid(v: int, max_clusters: int = 256) -> list:
    """Cluster counts ``--tol`` tries: 1, 2, 4, … up to min(v, max_clusters).

    >>> cluster_grid(20)
    [1, 2, 4, 8, 16, 20]
    """
    top = max(1, min(v, max_clusters))
    ks = [1 << i for i in range(top.bit_length()) if (1 << i) <= top]
    return ks + ([top] if ks[-1] != top else [])


def compress_to_tolerance(transfer, tol: float, lights: list, *, seed: int = 0, metric=None,
                          refine: int = REFINE, albedo=None, clusters=None, max_clusters: int = 256,
                          weight_bits=32, matrix: bool = False) -> SizeChoice:
    """The smallest stored CPCA form whose worst relit error over ``lights`` is at most ``tol``.

    Two passes.  First every K of ``clusters`` (default :func:`cluster_grid`)
    is clustered by k-means alone, and the nested PCA gives the error of
    every P from that one clustering.  Then, from the smallest size up, the
    sizes whose k-means-only error is within :data:`REFINE_REACH` of ``tol``
    are compressed with the CPCA refinement (what :func:`compress` returns
    for that K and P) until one meets ``tol``; the first that does is the
    choice.  Candidates are the (K, P) whose bytes are below the
    uncompressed float32 transfer's; the error is :func:`relit_error`
    against the uncompressed relight, worst over the lights.

    Parameters
    ----------
    transfer : (v, c) or (v, 3, c) float
    tol : float
        Relative RMSE target, > 0.
    lights : list of (c', 3) or (c',) float
        SH-frame light coefficients (already rotated).
    metric, refine, seed, albedo
        As :func:`compress`.
    weight_bits : int or sequence of int
        The weight storage of :func:`compress`, or several to choose from:
        every (K, P) is then a candidate at each width, with its own bytes
        and error (the clustering is shared, only the weights' rounding
        differs).
    matrix : bool
        ``transfer`` is (v, c, c) glossy matrices (:func:`compress`'s
        ``matrix``): the error is then that of the incident radiance L_in
        (relative RMSE over vertices, coefficients and channels).
    """
    from .relight import relight

    X, ch = _flat(_matrix_rows(transfer) if matrix else transfer)
    v, m = X.shape
    if isinstance(tol, bool) or not isinstance(tol, (int, float)) or not (tol > 0 and math.isfinite(tol)):
        raise ValueError(f"tol must be a positive number, got {tol!r}")
    if not lights:
        raise ValueError("lights must hold at least one light")
    if matrix:
        from .glossy import incident_radiance

        T = X.reshape(v, math.isqrt(m), math.isqrt(m))
        refs = [incident_radiance(T, np.asarray(L, dtype=np.float64)).reshape(v, -1).astype(np.float64)
                for L in lights]
    else:
        T = X if ch == 1 else X.reshape(v, 3, m // 3)
        refs = [relight(T, L, on_mismatch="ignore").astype(np.float64) for L in lights]
    full = 4 * v * m
    ks = cluster_grid(v, max_clusters) if clusters is None else sorted({int(k) for k in clusters})
    # the first pass measures a seeded subsample of the vertices: it only ranks the sizes to refine, each
    # choice is measured again over every vertex
    rows = None
    if v > SCREEN_ROWS:
        rows = np.sort(np.random.default_rng(seed).choice(v, SCREEN_ROWS, replace=False))
    screen_refs = refs if rows is None else [r[rows] for r in refs]
    extra = 0 if albedo is None else 6 * v  # the float16 albedo factor
    widths = sorted({int(weight_bits)} if isinstance(weight_bits, (int, np.integer)) else {int(b) for b in weight_bits})
    if not widths or any(b not in WEIGHT_BITS for b in widths):
        raise ValueError(f"weight_bits must be among {WEIGHT_BITS}, got {weight_bits!r}")
    def first_pass(pruned: bool) -> list:
        """(K asked, K kept, P, bytes, error, refined, weight bits) of every k-means-only size measured.

        ``pruned``: per K and width, stop at the first P whose error is within
        :data:`SCREEN_MARGIN` of ``tol`` (a larger P at that K is a larger
        size), and skip the sizes at or above the smallest such one found so
        far (the K go up, so a K whose P = 0 is already that large ends the
        pass).
        """
        out = []
        bound = full
        for K in ks:
            P_max = 0  # the largest P whose size is still below the bound at the narrowest weights
            while P_max < m and stored_bytes(v, K, P_max + 1, m, widths[0]) + extra < bound:
                P_max += 1
            if stored_bytes(v, K, 0, m, widths[0]) + extra >= bound:
                if pruned:
                    break
                continue
            base = compress(T, K, P_max, seed=seed, metric=metric, refine=0, albedo=albedo, matrix=matrix)
            for bits in widths:
                # the steps are per basis vector, so the first P codes of P_max are those of compressing with P
                errs = _errors_by_pca(quantise_weights(base, bits), screen_refs, lights, rows=rows,
                                      stop_at=tol / SCREEN_MARGIN if pruned else None)
                for P in range(P_max + 1):
                    nb = stored_bytes(v, base.n_clusters, P, m, bits) + extra
                    if np.isnan(errs[P]) or stored_bytes(v, K, P, m, bits) + extra >= bound:
                        continue
                    out.append((K, base.n_clusters, P, nb, float(errs[P]), False, bits))
                    if pruned and errs[P] <= tol / SCREEN_MARGIN:
                        bound = min(bound, nb)
        return out

    grid = first_pass(pruned=True)
    if not grid:
        raise PrtbakeError(f"no clustered PCA of {v} vertices is smaller than the uncompressed transfer")
    refined = {}  # (K, P) -> the refined float32 compression, shared by every weight width

    def final(K, P, bits):
        if (K, P) not in refined:
            refined[(K, P)] = compress(T, K, P, seed=seed, metric=metric, refine=refine, albedo=albedo,
                                       matrix=matrix)
        ct = quantise_weights(refined[(K, P)], bits)
        e = max(relit_error(ref, ct.relight(L, on_mismatch="ignore").reshape(ref.shape))
                for ref, L in zip(refs, lights))
        grid.append((K, ct.n_clusters, P, ct.nbytes, e, True, bits))
        return ct, e

    choice = None
    for K, _, P, nb, e, _, bits in sorted(grid, key=lambda g: (g[3], g[4])):
        if e > REFINE_REACH * tol:
            continue
        ct, e_ref = final(K, P, bits)
        if e_ref <= tol:
            choice = SizeChoice(ct, K, P, e_ref, ct.nbytes, True, None, tuple(grid))
            break
    if choice is not None:
        return choice
    if pruned_out := [g for g in first_pass(pruned=False) if g not in grid]:
        # the pruned pass stopped short of what the tolerance needs (a screened error that promised more
        # than the refined size kept): measure every size, as an unpruned search does
        grid.extend(pruned_out)
        for K, _, P, nb, e, _, bits in sorted(pruned_out, key=lambda g: (g[3], g[4])):
            if e > REFINE_REACH * tol:
                continue
            ct, e_ref = final(K, P, bits)
            if e_ref <= tol:
                return SizeChoice(ct, K, P, e_ref, ct.nbytes, True, None, tuple(grid))
    K, _, P, nb, e, _, bits = min(grid, key=lambda g: (g[4], g[3]))
    ct, e_ref = final(K, P, bits)
    note = (f"no clusters × pca smaller than the uncompressed transfer reaches --tol {tol:g}: the most accurate "
            f"tried, {ct.n_clusters} clusters × {P} pca ({ct.nbytes / full:.1%} of the bytes), has relit error "
            f"{e_ref:.3g}")
    return SizeChoice(ct, K, P, e_ref, ct.nbytes, False, note, tuple(grid))


# ----------------------------------------------------------------------------
# files
# ----------------------------------------------------------------------------
_KEYS = ("cpca_cluster", "cpca_weights", "cpca_means", "cpca_basis")
_MATRIX_KEYS = ("cpcm_cluster", "cpcm_weights", "cpcm_means", "cpcm_basis")
_MESH_KEYS = ("vertices", "faces", "normals", "albedo", "vertex_node", "vertex_index")


@dataclass
class CompressedTransferFile(TransferFile):
    """A :class:`prtbake.transfer.TransferFile` whose ``transfer`` is a :class:`CompressedTransfer`.

    It carries the mesh arrays and meta of a transfer file (the meta adds
    ``compression``), validates the compressed arrays, and relights itself
    from the compressed form: :func:`prtbake.relight.relight_transfer` calls
    :meth:`relight`.  A glossy file's ``matrix`` is a :class:`CompressedTransfer`
    of its matrices (``matrix`` True), relit to L_in by
    :func:`prtbake.glossyrender.relight_glossy` from that form.
    """

    @property
    def compressed(self) -> CompressedTransfer:
        return self.transfer

    def validate(self, path=None) -> "CompressedTransferFile":
        validate_meta(self.meta, path)
        where = str(path) if path else "compressed transfer"
        self.transfer.validate(where)
        v = self.vertices.shape[0]
        c = self.n_bands ** 2
        if self.transfer.n_vertices != v or self.transfer.n_coeffs != c:
            raise PrtbakeError(f"{where}: the compressed transfer is {self.transfer.shape}, expected "
                               f"{v} vertices of {c} coefficients (n_bands {self.n_bands})")
        for name, shape in (("vertices", (v, 3)), ("normals", (v, 3)), ("albedo", (v, 3)),
                            ("vertex_node", (v,)), ("vertex_index", (v,))):
            if getattr(self, name).shape != shape:
                raise PrtbakeError(f"{where}: {name} has shape {getattr(self, name).shape}, expected {shape}")
        if self.faces.ndim != 2 or self.faces.shape[1] != 3:
            raise PrtbakeError(f"{where}: faces has shape {self.faces.shape}, expected (f, 3)")
        if self.faces.size and (self.faces.min() < 0 or self.faces.max() >= v):
            raise PrtbakeError(f"{where}: faces index vertices out of range")
        _check_maps_and_texturing(self, v, path, where)
        glossy = self.meta.get("mode") == "glossy"
        if glossy != (self.matrix is not None):
            raise PrtbakeError(f"{where}: a glossy transfer needs its compressed matrix, and only a glossy one has one")
        if glossy:
            mt = self.matrix
            if not isinstance(mt, CompressedTransfer) or not mt.matrix:
                raise PrtbakeError(f"{where}: a compressed glossy transfer's matrix must be a compressed matrix")
            mt.validate(f"{where} (matrix)")
            if mt.n_vertices != v or mt.n_coeffs != c:
                raise PrtbakeError(f"{where}: the compressed matrix is {mt.shape}, expected ({v}, {c}, {c})")
        return self

    def relight(self, light_coeffs, rotation=None, *, on_mismatch: str = "warn") -> np.ndarray:
        """Exit radiance from the compressed form (:meth:`CompressedTransfer.relight`)."""
        return self.transfer.relight(light_coeffs, rotation, on_mismatch=on_mismatch)


def _check_maps_and_texturing(ctf, v: int, path, where: str) -> None:
    """The bake's visibility maps and texturing, kept uncompressed beside the CPCA form, as a transfer file's."""
    from .visibility import from_meta

    vis = ctf.visibility
    if vis is not None:
        from_meta(vis.bits, ctf.meta.get("visibility"), v, path)
        if int(ctf.meta["visibility"]["res"]) != vis.res:
            raise PrtbakeError(f"{where}: meta visibility res {ctf.meta['visibility']['res']} is not the maps' "
                               f"{vis.res}")
    elif "visibility" in ctf.meta:
        raise PrtbakeError(f"{where}: meta describes visibility maps that the file does not hold")
    if ctf.textured and ctf.texturing is None:
        raise PrtbakeError(f"{where}: meta albedo is 'texture' but the file holds no texture")
    if ctf.texturing is not None and ctf.texturing.n_vertices != v:
        raise PrtbakeError(f"{where}: texturing has {ctf.texturing.n_vertices} vertices, the mesh {v}")


def compress_transfer_file(tf, *, clusters=None, pca=None, tol=None, lights=None, light_label=None,
                           seed: int = 0, refine: int = REFINE, factor_albedo: bool = True,
                           weight_bits=None, sort_vertices: bool = False, matrix_clusters=None, matrix_pca=None):
    """Compress a loaded :class:`prtbake.transfer.TransferFile`: explicit (clusters, pca) or the smallest
    size meeting ``tol``.

    ``lights`` (a list of (c, 3) SH-frame coefficients, default
    :func:`default_lights`) give the metric (:func:`band_metric`) and the
    relit error that is reported, and that ``tol`` must meet.  A coloured
    transfer is divided by the file's albedo before clustering
    (``factor_albedo``; :func:`compress`'s ``albedo``).  ``weight_bits``
    (default :data:`DEFAULT_WEIGHT_BITS` for an explicit size; with ``tol``,
    the smallest of 8 and 16 bits meeting it) is how the weights are stored.
    ``sort_vertices``: store the mesh in cluster order
    (:func:`sort_vertices_by_cluster`).

    A glossy file's matrices are compressed too, as (v, c²) rows under
    :func:`matrix_metric` (``matrix_clusters`` and ``matrix_pca``, default
    ``clusters`` and ``pca``; or the smallest size whose L_in error meets
    ``tol``); ``meta["compression"]["matrix"]`` describes them.

    Returns
    -------
    (CompressedTransferFile, notes): notes are one-line messages (a size
    adjusted, a tolerance not reached).
    """
    if isinstance(tf, CompressedTransferFile):
        raise PrtbakeError("the transfer is already compressed")
    if (tol is None) == (clusters is None or pca is None):
        raise PrtbakeError("give either --clusters K and --pca P, or --tol T")
    tf.validate()
    if lights is None:
        lights = default_lights(tf.n_bands, tf.up)
        light_label = light_label or f"sun-sky and studio, each unturned and under {TURNS - 1} seeded rotations"
    T = tf.transfer
    ch = 3 if T.ndim == 3 else 1
    metric = band_metric(lights, ch)
    # a texture bake's transfer holds no receiver albedo (it is applied where each point is seen): nothing to factor
    albedo = tf.albedo if ch == 3 and factor_albedo and not tf.textured else None
    notes: list = []
    ct, err, met = _compress_part(T, clusters, pca, tol, lights, metric, seed=seed, refine=refine, albedo=albedo,
                                  weight_bits=weight_bits, notes=notes)
    mt, minfo = None, None
    if tf.matrix is not None:
        mmetric = matrix_metric(lights)
        mnotes: list = []
        mt, merr, mmet = _compress_part(tf.matrix, clusters if matrix_clusters is None else matrix_clusters,
                                        pca if matrix_pca is None else matrix_pca, tol, lights, mmetric, seed=seed,
                                        refine=refine, albedo=None, weight_bits=weight_bits, notes=mnotes,
                                        matrix=True)
        notes.extend(f"glossy matrix: {n}" for n in mnotes)
        minfo = {"clusters": mt.n_clusters, "pca": mt.n_pca, "weight_bits": mt.weight_bits,
                 "stored_bytes": mt.nbytes, "uncompressed_bytes": 4 * int(np.prod(mt.shape)),
                 "layout": "rows of M (c, c) flattened row-major; relit to L_in = M L",
                 "metric": "matrix_metric: column j weighted by the band_metric of its band",
                 "error": "relative RMSE of L_in (v, c, 3) against the uncompressed matrix's, worst over the lights",
                 "relit_error": float(merr), "tol_met": mmet}
    meta = dict(tf.meta)
    meta["compression"] = {"method": METHOD, "clusters": ct.n_clusters, "pca": ct.n_pca, "channels": ct.channels,
                           "weight_bits": ct.weight_bits,
                           "albedo_factored": ct.scale is not None, "stored_bytes": ct.nbytes, "uncompressed_bytes": 4 * int(np.prod(ct.shape)),
                           "seed": int(seed), "refine": int(refine), "metric": [float(x) for x in metric],
                           "lights": light_label or f"{len(lights)} given lights", "relit_error": float(err),
                           "tol": None if tol is None else float(tol), "tol_met": met,
                           **({} if minfo is None else {"matrix": minfo})}
    ctf = CompressedTransferFile(transfer=ct, vertices=tf.vertices, faces=tf.faces, normals=tf.normals,
                                 albedo=tf.albedo, vertex_node=tf.vertex_node, vertex_index=tf.vertex_index,
                                 meta=meta, matrix=mt, visibility=tf.visibility, texturing=tf.texturing).validate()
    return (sort_vertices_by_cluster(ctf) if sort_vertices else ctf), notes


def _compress_part(T, clusters, pca, tol, lights, metric, *, seed, refine, albedo, weight_bits, notes,
                   matrix: bool = False):
    """(compressed, worst error over the lights, tol met or None) of a transfer, or of glossy matrices."""
    if tol is None:
        ct = compress(T, clusters, pca, seed=seed, metric=metric, refine=refine, albedo=albedo,
                      weight_bits=DEFAULT_WEIGHT_BITS if weight_bits is None else weight_bits, notes=notes,
                      matrix=matrix)
        if matrix:
            from .glossy import incident_radiance

            err = max(relit_error(incident_radiance(T, L), ct.relight(L)) for L in lights)
        else:
            from .relight import relight

            err = max(relit_error(relight(T, L, on_mismatch="ignore"), ct.relight(L, on_mismatch="ignore"))
                      for L in lights)
        return ct, err, None
    choice = compress_to_tolerance(T, tol, lights, seed=seed, metric=metric, refine=refine, albedo=albedo,
                                   weight_bits=(8, 16) if weight_bits is None else weight_bits, matrix=matrix)
    if choice.note:
        notes.append(choice.note)
    return choice.compressed, choice.error, choice.met


def sort_vertices_by_cluster(ctf: CompressedTransferFile) -> CompressedTransferFile:
    """The same compressed file with its vertices in cluster order (stable: file order within a cluster).

    Every per-vertex array is permuted and the faces renumbered, so the mesh
    is the same surface with its vertices listed in another order;
    ``vertex_node`` and ``vertex_index`` still name each vertex's place in the
    source file.  Relighting then writes each cluster's product straight into
    its rows, with no gather back into vertex order (docs/compression.md).
    The meta's ``mesh_hash`` is that of the permuted mesh;
    ``compression.source_mesh_hash`` keeps the bake's, and
    ``compression.vertex_order`` is ``"cluster"``.  A consumer that pairs the
    relit radiance with the bake's own vertex order (another bake of the mesh,
    the source mesh) must map it through ``vertex_index``: the viewer refuses
    to show it beside a bake of the unsorted mesh (the hashes differ).
    """
    ct = ctf.compressed
    order = np.argsort(ct.cluster, kind="stable")
    inverse = np.zeros(order.size, dtype=np.int64)
    inverse[order] = np.arange(order.size)
    sct = CompressedTransfer(cluster=ct.cluster[order], weights=ct.weights[order], means=ct.means, basis=ct.basis,
                             channels=ct.channels, scale=None if ct.scale is None else ct.scale[order],
                             weight_bits=ct.weight_bits, weight_step=ct.weight_step)
    mt = ctf.matrix
    if mt is not None:  # the matrix's own clusters differ: its relight gathers back into (the new) vertex order
        mt = CompressedTransfer(cluster=mt.cluster[order], weights=mt.weights[order], means=mt.means,
                                basis=mt.basis, weight_bits=mt.weight_bits, weight_step=mt.weight_step, matrix=True)
    vis, tex = ctf.visibility, ctf.texturing
    if vis is not None:
        from .visibility import VisibilityMaps

        vis = VisibilityMaps(np.ascontiguousarray(vis.bits[order]), vis.res)
    if tex is not None:
        tex = replace(tex, st=tex.st[order], tex=tex.tex[order], base=tex.base[order])
    vertices, faces = np.asarray(ctf.vertices)[order], inverse[np.asarray(ctf.faces)]
    meta = dict(ctf.meta)
    meta["compression"] = {**meta["compression"], "vertex_order": "cluster",
                           "source_mesh_hash": meta.get("mesh_hash")}
    meta["mesh_hash"] = mesh_hash(vertices, faces)
    return CompressedTransferFile(transfer=sct, vertices=vertices, faces=faces,
                                  normals=np.asarray(ctf.normals)[order], albedo=np.asarray(ctf.albedo)[order],
                                  vertex_node=np.asarray(ctf.vertex_node)[order],
                                  vertex_index=np.asarray(ctf.vertex_index)[order], meta=meta, matrix=mt,
                                  visibility=vis, texturing=tex).validate()


def save_compressed(path, ctf) -> None:
    """Write a CompressedTransferFile to ``path`` (``.npz``, or ``.glb``: :mod:`prtbake.compress_glb`) atomically."""
    from pathlib import Path

    from .io import atomic_output

    path = Path(path)
    if path.suffix.lower() not in (".npz", ".glb"):
        raise PrtbakeError(f"a compressed transfer is written as .npz or .glb, got {path}")
    ctf.validate()
    if ctf.meta.get("mesh_hash") != mesh_hash(ctf.vertices, ctf.faces):
        raise PrtbakeError("meta mesh_hash does not match the vertices and faces")
    if path.suffix.lower() == ".glb" and ctf.texturing is not None:
        raise PrtbakeError(f"-o {path}: a compressed texture bake is written as .npz only")
    if path.suffix.lower() == ".glb":
        from .compress_glb import compressed_glb_bytes

        data = compressed_glb_bytes(ctf)
        with atomic_output(path) as tmp:
            Path(tmp).write_bytes(data)
        return
    ct = ctf.transfer
    meta = json.dumps(ctf.meta, sort_keys=True, allow_nan=False)
    arrays = {"cpca_cluster": ct.cluster, "cpca_weights": ct.weight_codes(), "cpca_means": ct.means,
              "cpca_basis": ct.basis,
              **({} if ct.weight_step is None else {"cpca_weight_step": ct.weight_step}),
              **({} if ct.scale is None else {"cpca_scale": ct.scale}),
              **({} if ctf.matrix is None else _matrix_arrays(ctf.matrix)),
              **({} if ctf.visibility is None else {"visibility": np.ascontiguousarray(ctf.visibility.bits)}),
              **({} if ctf.texturing is None else ctf.texturing.to_arrays()),
              "vertices": np.ascontiguousarray(ctf.vertices, dtype=np.float64),
              "faces": np.ascontiguousarray(ctf.faces, dtype=np.int64),
              "normals": np.ascontiguousarray(ctf.normals, dtype=np.float64),
              "albedo": np.ascontiguousarray(ctf.albedo, dtype=np.float32),
              "vertex_node": np.ascontiguousarray(ctf.vertex_node, dtype=np.int64),
              "vertex_index": np.ascontiguousarray(ctf.vertex_index, dtype=np.int64)}
    with atomic_output(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, meta=np.array(meta), **arrays)


def _matrix_arrays(mt: CompressedTransfer) -> dict:
    """The npz arrays of a compressed glossy matrix (keys ``cpcm_*``, as the ``cpca_*`` of the vector)."""
    return {"cpcm_cluster": mt.cluster, "cpcm_weights": mt.weight_codes(), "cpcm_means": mt.means,
            "cpcm_basis": mt.basis, **({} if mt.weight_step is None else {"cpcm_weight_step": mt.weight_step})}


def compressed_from_arrays(path, info: dict, *, cluster, codes, step, means, basis, scale) -> CompressedTransfer:
    """A :class:`CompressedTransfer` from its stored arrays (a file's; ``info`` its meta's ``compression``).

    The weight codes are decoded as :func:`quantise_weights` made them (the
    float64 product code × step, rounded once to float32), so a file gives
    back the same float32 weights it was written from.  The arrays are not
    yet validated (the caller's :meth:`CompressedTransferFile.validate` does).
    """
    bits = int(info.get("weight_bits", 32))
    if bits not in WEIGHT_BITS or codes.dtype != (np.float32 if bits == 32 else _code_dtype(bits)):
        raise PrtbakeError(f"{path}: the weights are {codes.dtype}, not the {bits}-bit weights the meta names")
    weights = codes
    if bits < 32:
        K = means.shape[0]
        if step is None or step.dtype != np.float32 or codes.ndim != 2 or step.shape != (K, codes.shape[1]) \
                or cluster.shape != codes.shape[:1] or cluster.dtype.kind != "u":
            raise PrtbakeError(f"{path}: {bits}-bit weights need a ({K}, P) float32 cpca_weight_step and "
                               "(v,) unsigned cluster ids")
        if cluster.size and int(cluster.max()) >= K:
            raise PrtbakeError(f"{path}: cluster id {int(cluster.max())} is out of range for {K} clusters")
        weights = (codes.astype(np.float64) * step.astype(np.float64)[cluster]).astype(np.float32)
    return CompressedTransfer(cluster=cluster, weights=weights, means=means, basis=basis,
                              channels=int(info.get("channels", 1)), scale=scale, weight_bits=bits,
                              weight_step=step if bits < 32 else None)


def load_compressed(path, z):
    """A CompressedTransferFile from an open ``.npz`` ``z`` (called by :func:`prtbake.transfer.load_transfer`)."""
    missing = [k for k in (*_KEYS, *_MESH_KEYS, "meta") if k not in z.files]
    if missing:
        raise PrtbakeError(f"{path}: not a compressed prtbake transfer (no {', '.join(missing)})")
    meta = validate_meta(str(z["meta"]), path)
    info = meta.get("compression")
    if not isinstance(info, dict) or info.get("method") != METHOD:
        raise PrtbakeError(f"{path}: meta compression is not {METHOD!r}")
    ct = compressed_from_arrays(path, info, cluster=z["cpca_cluster"], codes=z["cpca_weights"],
                                step=z["cpca_weight_step"] if "cpca_weight_step" in z.files else None,
                                means=z["cpca_means"], basis=z["cpca_basis"],
                                scale=z["cpca_scale"] if "cpca_scale" in z.files else None)
    mt = None
    if meta.get("mode") == "glossy":
        minfo = info.get("matrix")
        lacking = [k for k in _MATRIX_KEYS if k not in z.files]
        if not isinstance(minfo, dict) or lacking:
            raise PrtbakeError(f"{path}: a compressed glossy transfer without its compressed matrix "
                               f"(no {', '.join(lacking) or 'meta compression.matrix'})")
        mt = compressed_from_arrays(path, {**minfo, "channels": 1}, cluster=z["cpcm_cluster"],
                                    codes=z["cpcm_weights"],
                                    step=z["cpcm_weight_step"] if "cpcm_weight_step" in z.files else None,
                                    means=z["cpcm_means"], basis=z["cpcm_basis"], scale=None)
        mt.matrix = True
    from .texture import Texturing
    from .visibility import from_meta

    vis = None
    if "visibility" in z.files:
        if not isinstance(meta.get("visibility"), dict):
            raise PrtbakeError(f"{path}: the file holds visibility maps but its meta has no visibility entry")
        vis = from_meta(z["visibility"], meta["visibility"], z["vertices"].shape[0], path)
    ctf = CompressedTransferFile(transfer=ct, meta=meta, matrix=mt, visibility=vis, texturing=Texturing.from_arrays(z),
                                 **{k: z[k] for k in _MESH_KEYS}).validate(path)
    if mesh_hash(ctf.vertices, ctf.faces) != meta["mesh_hash"]:
        raise PrtbakeError(f"{path}: stored vertices/faces do not match the meta's mesh_hash (the file is corrupt)")
    return ctf
