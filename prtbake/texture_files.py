"""A texture bake's ``.glb``: one primitive per texture, as glTF readers expect, and back.

:func:`prtbake.transfer.save_transfer` writes a bake that holds a
:class:`prtbake.texture.Texturing` through :func:`textured_glb_bytes` and
:func:`prtbake.transfer.load_transfer` reads it back through
:func:`merge_texture_groups` (the layout: :mod:`prtbake.transfer`'s docstring).
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np

from .errors import PrtbakeError

__all__ = ["textured_glb_bytes", "merge_texture_groups"]


def _fail(path, msg):
    return PrtbakeError(f"{path}: {msg}" if path else msg)


def _texture_groups(faces: np.ndarray, tex) -> list:
    """(texture index or −1, face rows, vertex rows) per group of faces sharing a texture, in index order."""
    ftex = tex.tex[faces[:, 0]]
    out = []
    for k in np.unique(ftex):
        rows = np.flatnonzero(ftex == k)
        out.append((int(k), rows, np.unique(faces[rows].ravel())))
    return out


def textured_glb_bytes(a: dict, attrs: dict, meta: dict, tex) -> bytes:
    """A glTF with one primitive (mesh) per texture group, each with its material, UVs and the
    per-vertex attributes of its vertices; ``_ORDER`` maps them back (module docstring)."""
    import trimesh
    from PIL import Image

    faces = a["faces"]
    v = len(a["vertices"])
    groups = _texture_groups(faces, tex)
    covered = np.zeros(v, dtype=bool)
    for _, _, vrows in groups:
        covered[vrows] = True
    if not covered.all():  # vertices no face uses travel with the untextured group (or the first)
        groups = list(groups)
        k, frows, vrows = groups[0]
        groups[0] = (k, frows, np.union1d(vrows, np.flatnonzero(~covered)))
    if sum(len(g[2]) for g in groups) != v:
        raise PrtbakeError("a vertex is shared by faces of two textures; the .glb cannot keep that texturing "
                           "(save as .npz)")
    images = [Image.fromarray(t.image, "RGB") for t in tex.textures]
    scene = trimesh.Scene()
    for gi, (k, frows, vrows) in enumerate(groups):
        local = np.full(v, -1, np.int64)
        local[vrows] = np.arange(len(vrows))
        gattrs = {name: np.asarray(arr)[vrows] for name, arr in attrs.items()}
        gattrs["_ORDER"] = vrows.astype(np.float32)
        gattrs["_BASE"] = tex.base[vrows].astype(np.float32)
        kw = {}
        base = tex.base[vrows]
        if k >= 0:
            st = tex.st[vrows]
            uv = np.stack([st[:, 0], 1.0 - st[:, 1]], axis=1)  # trimesh's origin is bottom-left
            # for other glTF readers: a multiplier that is one colour over the group is the material's
            # factor (8-bit in trimesh's export; _BASE keeps it exactly for prtbake)
            uniform = len(base) and np.all(base == base[0])
            factor = [*np.clip(base[0], 0, 1), 1.0] if uniform else [1.0, 1.0, 1.0, 1.0]
            mat = trimesh.visual.material.PBRMaterial(name=f"texture{k}", baseColorTexture=images[k],
                                                      baseColorFactor=factor, metallicFactor=0.0,
                                                      roughnessFactor=1.0)
            kw["visual"] = trimesh.visual.TextureVisuals(uv=uv, material=mat)
        else:  # untextured faces: their vertex albedo as COLOR_0 (linear, 8-bit) for other readers
            kw["vertex_colors"] = np.round(np.clip(base, 0, 1) * 255).astype(np.uint8)
        m = trimesh.Trimesh(vertices=a["vertices"][vrows], faces=local[faces[frows]],
                            vertex_normals=a["normals"][vrows], vertex_attributes=gattrs, process=False,
                            validate=False, **kw)
        scene.add_geometry(m, geom_name=f"prtbake_group{gi}")
    meta["glb_layout"]["texture_groups"] = [k for k, _, _ in groups]
    # the faces' order in the baked mesh, as runs of (group, count): groups keep their faces in order
    ftex = tex.tex[faces[:, 0]]
    gid = np.searchsorted(np.array([k for k, _, _ in groups]), ftex)
    cut = np.flatnonzero(np.diff(gid)) + 1
    starts = np.concatenate([[0], cut])
    counts = np.diff(np.concatenate([starts, [len(gid)]]))
    meta["glb_layout"]["face_runs"] = [[int(gid[s]), int(c)] for s, c in zip(starts, counts)] if len(gid) else []
    meta["glb_layout"]["texture_wrap"] = [[t.wrap_s, t.wrap_t] for t in tex.textures]
    meta["glb_layout"]["texture_order"] = "_ORDER holds each vertex's row in the baked mesh; _BASE the " \
                                          "texture's linear multiplier"
    scene.metadata["prtbake"] = meta
    return _with_samplers(trimesh.exchange.gltf.export_glb(scene, include_normals=True), tex)


def _with_samplers(glb: bytes, tex) -> bytes:
    """The GLB with a sampler (the texture's wrap modes, linear filtering) on every exported texture,
    which trimesh's exporter leaves out (glTF's default would be REPEAT)."""
    json_len = struct.unpack_from("<I", glb, 12)[0]
    tree = json.loads(glb[20:20 + json_len].decode("utf-8"))
    rest = glb[20 + json_len:]
    by_name = {m.get("name"): m for m in tree.get("materials", [])}
    samplers = []
    for k, t in enumerate(tex.textures):
        m = by_name.get(f"texture{k}")
        info = ((m or {}).get("pbrMetallicRoughness") or {}).get("baseColorTexture")
        if info is None:
            continue
        samplers.append({"magFilter": 9729, "minFilter": 9729, "wrapS": int(t.wrap_s), "wrapT": int(t.wrap_t)})
        tree["textures"][info["index"]]["sampler"] = len(samplers) - 1
    if samplers:
        tree["samplers"] = samplers
    body = json.dumps(tree, separators=(",", ":")).encode("utf-8")
    body += b" " * (-len(body) % 4)
    total = 12 + 8 + len(body) + len(rest)
    return struct.pack("<III", 0x46546C67, 2, total) + struct.pack("<II", len(body), 0x4E4F534A) + body + rest




def merge_texture_groups(scene, layout: dict, path: Path):
    """(one trimesh mesh in the baked vertex order, its Texturing) from a textured .glb's groups."""
    import trimesh

    from .texture import Texture, Texturing

    kinds = [int(k) for k in layout["texture_groups"]]
    wraps = layout.get("texture_wrap", [])
    names = [f"prtbake_group{i}" for i in range(len(kinds))]
    if any(n not in scene.geometry for n in names):
        raise _fail(path, f"a textured prtbake .glb needs the meshes {names}")
    geoms = [scene.geometry[n] for n in names]
    order = np.concatenate([np.rint(np.ravel(g.vertex_attributes["_ORDER"])).astype(np.int64) for g in geoms])
    v = len(order)
    if not np.array_equal(np.sort(order), np.arange(v)):
        raise _fail(path, "_ORDER is not a permutation of the vertices")
    inv = np.zeros(v, np.int64)
    inv[order] = np.arange(v)
    offs = np.cumsum([0] + [len(g.vertices) for g in geoms])
    faces = np.concatenate([np.asarray(g.faces, np.int64) + o for g, o in zip(geoms, offs[:-1])])
    attrs = {}
    for key in geoms[0].vertex_attributes:
        attrs[key] = np.concatenate([np.asarray(g.vertex_attributes[key]).reshape(len(g.vertices), -1)
                                     for g in geoms])[inv]
    verts = np.concatenate([np.asarray(g.vertices, np.float64) for g in geoms])[inv]
    normals = np.concatenate([np.asarray(g.vertex_normals, np.float64) for g in geoms])[inv]
    st = np.zeros((v, 2))
    tex = np.full(v, -1, np.int64)
    textures: dict = {}
    for g, k, o in zip(geoms, kinds, offs[:-1]):
        rows = np.arange(o, o + len(g.vertices))
        if k < 0:
            continue
        uv = np.asarray(g.visual.uv, dtype=np.float64)
        st[rows] = np.stack([uv[:, 0], 1.0 - uv[:, 1]], axis=1)
        tex[rows] = k
        if k not in textures:
            ws, wt = wraps[k] if k < len(wraps) else (10497, 10497)
            textures[k] = Texture.from_pil(g.visual.material.baseColorTexture, int(ws), int(wt), f"{path.name} texture {k}")
    n_tex = max(textures) + 1 if textures else 0
    if sorted(textures) != list(range(n_tex)):
        raise _fail(path, "the textured .glb lacks one of its textures")
    texturing = Texturing(st[inv], tex[inv], np.asarray(attrs["_BASE"], np.float64)[:, :3],
                          [textures[k] for k in range(n_tex)])
    faces = order[faces]
    runs = layout.get("face_runs")
    if runs:  # back to the baked face order
        fstart = np.cumsum([0] + [len(g.faces) for g in geoms])
        taken = [0] * len(geoms)
        pick = []
        for gi, count in runs:
            pick.append(np.arange(fstart[gi] + taken[gi], fstart[gi] + taken[gi] + count))
            taken[gi] += count
        pick = np.concatenate(pick)
        if len(pick) != len(faces) or not np.array_equal(np.sort(pick), np.arange(len(faces))):
            raise _fail(path, "face_runs do not cover the faces")
        faces = faces[pick]
    m = trimesh.Trimesh(vertices=verts, faces=faces, vertex_normals=normals, process=False, validate=False)
    m.vertex_attributes.update(attrs)
    return m, texturing
