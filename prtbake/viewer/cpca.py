"""The viewer's payload of a clustered-PCA transfer (:mod:`prtbake.compress`): only clusters, weights and bases.

The page (``static/cpca.js``) keeps the compressed form on the GPU as it is
stored: per vertex its cluster id, its P weight codes and (coloured, albedo
factored) its float16 albedo; per cluster its mean and P basis vectors and
the step of each weight.  On every light change it projects the rotated
light onto the K·(P+1) means and basis vectors in JavaScript (K·(P+1)·m
multiply-adds, m = c or 3c) and folds each step into its projection, so the
per-vertex pass is G_k0 + Σ_p code_p · G_kp, times the albedo.

One buffer per mode, little-endian, each section starting at a multiple of 4
bytes (``offsets`` in the mode's ``compressed`` entry of scene.json):

==========  =====================================================================
``ids``     (v,) uint8, uint16 or uint32 cluster ids (``id_type``)
``weights`` (v, P) int8, int16 codes or float32 weights (``weight_type``)
``scale``   (v, 3) float16 albedo factor, only when ``scaled``
``steps``   (K, P) float32: weight = code × step (1 for float32 weights)
``rows``    (K, P + 1, m) float32: each cluster's mean, then its basis vectors
==========  =====================================================================
"""

from __future__ import annotations

import numpy as np

__all__ = ["cpca_payload"]

_TYPE_NAMES = {np.dtype(np.uint8): "u8", np.dtype(np.uint16): "u16", np.dtype(np.uint32): "u32",
               np.dtype(np.int8): "i8", np.dtype(np.int16): "i16", np.dtype(np.float32): "f32"}


def cpca_payload(ct) -> tuple[dict, bytes]:
    """(the mode's ``compressed`` entry, the buffer) of a :class:`prtbake.compress.CompressedTransfer`.

    >>> from prtbake.compress import compress
    >>> info, buf = cpca_payload(compress(np.random.default_rng(0).random((10, 9), np.float32), 2, 1))
    >>> info["offsets"], len(buf)
    ({'ids': 0, 'weights': 12, 'scale': None, 'steps': 52, 'rows': 60}, 204)
    """
    ids = np.ascontiguousarray(ct.cluster)
    codes = np.ascontiguousarray(ct.weight_codes())
    K, P = ct.n_clusters, ct.n_pca
    steps = np.ones((K, P), dtype=np.float32) if ct.weight_step is None else ct.weight_step
    rows = np.concatenate([ct.means[:, None, :], ct.basis], axis=1)  # (K, P + 1, m)
    parts = [("ids", ids), ("weights", codes), ("scale", ct.scale), ("steps", steps), ("rows", rows)]
    offsets, chunks, at = {}, [], 0
    for name, a in parts:
        if a is None:
            offsets[name] = None
            continue
        offsets[name] = at
        b = np.ascontiguousarray(a, dtype=a.dtype.newbyteorder("<")).tobytes()
        b += bytes(-len(b) % 4)
        chunks.append(b)
        at += len(b)
    info = {"clusters": K, "pca": P, "channels": ct.channels, "values": int(ct.means.shape[1]),
            "id_type": _TYPE_NAMES[ids.dtype], "weight_type": _TYPE_NAMES[codes.dtype],
            "scaled": ct.scale is not None, "offsets": offsets}
    return info, b"".join(chunks)
