"""A clustered-PCA transfer (:mod:`prtbake.compress`) as ``.glb``: per-vertex attributes plus a per-cluster buffer.

The mesh is stored as a transfer ``.glb`` stores it (:mod:`prtbake.transfer`:
float32 positions, normals, ``_ALBEDO``, ``_VERTEX_NODE``/``_VERTEX_INDEX``),
and the compressed form as

* ``_CPCA_CLUSTER`` — SCALAR float32 cluster id (exact below 2²⁴);
* ``_CPCA_WEIGHTS0``, ``_CPCA_WEIGHTS1``, … — VEC4 weight codes, 4 per
  attribute, the last zero-padded: BYTE for 8-bit codes, SHORT for 16-bit,
  FLOAT for float32 weights;
* ``_CPCA_SCALE`` — VEC3 float32 albedo factor (the float16 values,
  exactly), only when the albedo was factored out;
* ``_VISIBILITY0``, … — the bake's visibility maps, when it has them, as a
  transfer ``.glb`` stores them (VEC4 uint8, the map's bytes, zero-padded);
* a glossy bake's compressed matrices as a second set, ``_CPCM_CLUSTER``
  and ``_CPCM_WEIGHTS0``, … (the same encodings), their per-cluster buffer in
  ``extras["prtbake_cpcm"]`` (``meta["glb_layout"]["cpcm"]``);
* the per-cluster buffer in the scene's ``extras["prtbake_cpca"]``: the
  (K, P) float32 weight steps and the (K, P + 1, m) float32 means and basis
  vectors, each base64 of its little-endian bytes with its shape.

``meta["glb_layout"]`` names the attributes.  Loading decodes the codes as
the ``.npz`` does (:func:`prtbake.compress.compressed_from_arrays`): the
same float32 weights, the same relight.
"""

from __future__ import annotations

import base64
from pathlib import Path

import numpy as np

from .errors import PrtbakeError

__all__ = ["compressed_glb_bytes", "load_compressed_glb"]

#: float32 holds every integer below this exactly (the cluster ids and the vertex map)
_F32_EXACT_INT = 2**24


def _b64(a: np.ndarray) -> dict:
    a = np.ascontiguousarray(a, dtype="<f4")
    return {"shape": list(a.shape), "dtype": "<f4", "base64": base64.b64encode(a.tobytes()).decode("ascii")}


def _unb64(d, name: str, path) -> np.ndarray:
    try:
        a = np.frombuffer(base64.b64decode(d["base64"], validate=True), dtype="<f4")
        return a.reshape([int(n) for n in d["shape"]]).astype(np.float32)
    except (KeyError, TypeError, ValueError) as exc:
        raise PrtbakeError(f"{path}: the per-cluster buffer's {name} cannot be read ({exc})") from None


def _part(ct, prefix: str):
    """(vertex attributes, glb_layout entry, per-cluster buffer) of one CompressedTransfer."""
    v, K, P = ct.n_vertices, ct.n_clusters, ct.n_pca
    if v >= _F32_EXACT_INT or K >= _F32_EXACT_INT:
        raise PrtbakeError(f"{v} vertices / {K} clusters are too many for the .glb's float32 ids: write .npz")
    codes = ct.weight_codes()
    n = -(-P // 4)
    padded = np.zeros((v, 4 * n), dtype=codes.dtype)
    padded[:, :P] = codes
    attrs = {f"{prefix}_CLUSTER": ct.cluster.astype(np.float32)}
    names = [f"{prefix}_WEIGHTS{i}" for i in range(n)]
    for i, name in enumerate(names):
        attrs[name] = np.ascontiguousarray(padded[:, 4 * i:4 * i + 4])
    buffer = {"rows": _b64(np.concatenate([ct.means[:, None, :], ct.basis], axis=1))}
    if ct.weight_step is not None:
        buffer["steps"] = _b64(ct.weight_step)
    return attrs, {"cluster": f"{prefix}_CLUSTER", "weights": names, "pca": P, "weight_type": str(codes.dtype)}, buffer


def compressed_glb_bytes(ctf) -> bytes:
    """The ``.glb`` bytes of a validated :class:`prtbake.compress.CompressedTransferFile`."""
    import trimesh

    ct = ctf.compressed
    attrs, part, buffer = _part(ct, "_CPCA")
    if ct.scale is not None:
        attrs["_CPCA_SCALE"] = ct.scale.astype(np.float32)
        part["scale"] = "_CPCA_SCALE"
    matrix = None
    if ctf.matrix is not None:  # a glossy transfer's compressed matrices: their own ids, codes and buffer
        mattrs, matrix, mbuffer = _part(ctf.matrix, "_CPCM")
        attrs.update(mattrs)
    attrs["_ALBEDO"] = np.asarray(ctf.albedo, dtype=np.float32)
    if int(np.max(ctf.vertex_index, initial=0)) < _F32_EXACT_INT:
        attrs["_VERTEX_NODE"] = np.asarray(ctf.vertex_node).astype(np.float32)
        attrs["_VERTEX_INDEX"] = np.asarray(ctf.vertex_index).astype(np.float32)
    vis_names = []
    if ctf.visibility is not None:  # the maps' bytes, 4 per attribute, zero-padded: as a transfer .glb stores them
        bits = ctf.visibility.bits
        nb = -(-bits.shape[1] // 4)
        vpad = np.zeros((bits.shape[0], 4 * nb), dtype=np.uint8)
        vpad[:, :bits.shape[1]] = bits
        vis_names = [f"_VISIBILITY{i}" for i in range(nb)]
        for i, name in enumerate(vis_names):
            attrs[name] = np.ascontiguousarray(vpad[:, 4 * i:4 * i + 4])
    meta = dict(ctf.meta)
    meta["glb_layout"] = {"cpca": {**part, "scale": part.get("scale"),
                                   "cluster_buffer": "extras.prtbake_cpca (base64 little-endian)"}}
    if matrix is not None:
        meta["glb_layout"]["cpcm"] = {**matrix, "cluster_buffer": "extras.prtbake_cpcm (base64 little-endian)"}
    if vis_names:
        meta["glb_layout"]["visibility_attributes"] = vis_names
    mesh = trimesh.Trimesh(vertices=np.asarray(ctf.vertices, dtype=np.float64), faces=ctf.faces,
                           vertex_normals=ctf.normals, vertex_attributes=attrs, process=False, validate=False)
    scene = trimesh.Scene(mesh)
    scene.metadata["prtbake"] = meta  # exported as scenes[0].extras, with the buffer beside it
    scene.metadata["prtbake_cpca"] = buffer
    if matrix is not None:
        scene.metadata["prtbake_cpcm"] = mbuffer
    return trimesh.exchange.gltf.export_glb(scene, include_normals=True)


def _read_part(path, info: dict, layout: dict, buffer: dict, attrs, v: int, scale):
    """One CompressedTransfer from its attributes, glb_layout entry and per-cluster buffer."""
    from .compress import compressed_from_arrays

    names = [layout.get("cluster"), *layout.get("weights", [])]
    missing = [n for n in names if n not in attrs]
    if missing:
        raise PrtbakeError(f"{path}: missing compressed attributes {missing}")
    P = int(layout.get("pca", -1))
    dtype = np.dtype(layout.get("weight_type", "float32"))
    codes = np.concatenate([np.asarray(attrs[n]).reshape(v, -1) for n in layout["weights"]], axis=1) \
        if layout["weights"] else np.zeros((v, 0), dtype=dtype)
    if not 0 <= P <= codes.shape[1] or codes.dtype != dtype:
        raise PrtbakeError(f"{path}: the weight attributes are {codes.dtype} {codes.shape}, not {P} of {dtype}")
    ids = np.asarray(attrs[layout["cluster"]], dtype=np.float64).reshape(-1)
    if ids.shape != (v,) or not (np.isfinite(ids).all() and (ids >= 0).all() and (ids == np.rint(ids)).all()):
        raise PrtbakeError(f"{path}: {layout['cluster']} must be one non-negative integer a vertex")
    rows = _unb64(buffer.get("rows", {}), "rows", path)
    if rows.ndim != 3 or rows.shape[1] != P + 1:
        raise PrtbakeError(f"{path}: the per-cluster rows have shape {rows.shape}, expected (K, {P + 1}, m)")
    K = rows.shape[0]
    step = _unb64(buffer["steps"], "steps", path) if "steps" in buffer else None
    id_type = np.min_scalar_type(max(K, int(ids.max(initial=0)) + 1) - 1)
    return compressed_from_arrays(path, info, cluster=ids.astype(id_type),
                                  codes=np.ascontiguousarray(codes[:, :P]), step=step,
                                  means=np.ascontiguousarray(rows[:, 0]), basis=np.ascontiguousarray(rows[:, 1:]),
                                  scale=scale)


def load_compressed_glb(path: Path, scene, meta: dict):
    """A :class:`prtbake.compress.CompressedTransferFile` from a loaded trimesh scene whose meta has
    ``compression`` (called by :func:`prtbake.transfer.load_transfer`)."""
    from .compress import CompressedTransferFile

    info = meta["compression"]
    layout = (meta.get("glb_layout") or {}).get("cpca")
    buffer = (scene.metadata or {}).get("prtbake_cpca")
    if not isinstance(layout, dict) or not isinstance(buffer, dict):
        raise PrtbakeError(f"{path}: a compressed .glb needs meta glb_layout.cpca and extras.prtbake_cpca")
    geoms = list(scene.geometry.values())
    if len(geoms) != 1:
        raise PrtbakeError(f"{path}: expected one mesh, found {len(geoms)}")
    m = geoms[0]
    attrs = m.vertex_attributes
    v = len(m.vertices)
    if layout.get("scale") and layout["scale"] not in attrs:
        raise PrtbakeError(f"{path}: missing compressed attributes {[layout['scale']]}")
    scale = np.asarray(attrs[layout["scale"]], dtype=np.float32).reshape(v, 3).astype(np.float16) \
        if layout.get("scale") else None
    ct = _read_part(path, info, layout, buffer, attrs, v, scale)
    mt = None
    if meta.get("mode") == "glossy":
        mlayout = (meta.get("glb_layout") or {}).get("cpcm")
        mbuffer = (scene.metadata or {}).get("prtbake_cpcm")
        if not isinstance(mlayout, dict) or not isinstance(mbuffer, dict) or not isinstance(info.get("matrix"), dict):
            raise PrtbakeError(f"{path}: a compressed glossy .glb needs meta glb_layout.cpcm, "
                               "compression.matrix and extras.prtbake_cpcm")
        mt = _read_part(path, {**info["matrix"], "channels": 1}, mlayout, mbuffer, attrs, v, None)
        mt.matrix = True
    node, index = attrs.get("_VERTEX_NODE"), attrs.get("_VERTEX_INDEX")
    vis = None
    vis_names = (meta.get("glb_layout") or {}).get("visibility_attributes")
    if vis_names is not None or "visibility" in meta:
        from .visibility import from_meta, map_bytes

        if not vis_names or any(n not in attrs for n in vis_names):
            raise PrtbakeError(f"{path}: missing visibility attributes {vis_names}")
        flat = np.concatenate([np.asarray(attrs[n]).reshape(v, -1) for n in vis_names], axis=1)
        res = (meta.get("visibility") or {}).get("res") if isinstance(meta.get("visibility"), dict) else None
        nbytes = map_bytes(res) if isinstance(res, int) and not isinstance(res, bool) and res > 0 else flat.shape[1]
        vis = from_meta(np.ascontiguousarray(flat[:, :nbytes]), meta.get("visibility"), v, path)
    ctf = CompressedTransferFile(
        transfer=ct, meta=meta,
        vertices=np.asarray(m.vertices, dtype=np.float64), faces=np.asarray(m.faces, dtype=np.int64),
        normals=np.asarray(m.vertex_normals, dtype=np.float64),
        albedo=np.asarray(attrs.get("_ALBEDO", np.full((v, 3), np.nan)), dtype=np.float32).reshape(v, 3),
        vertex_node=np.zeros(v, np.int64) if node is None else np.rint(np.ravel(node)).astype(np.int64),
        vertex_index=np.arange(v, dtype=np.int64) if index is None else np.rint(np.ravel(index)).astype(np.int64),
        visibility=vis, matrix=mt)
    return ctf.validate(path)
