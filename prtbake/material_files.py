"""What a mesh file's materials say beyond one albedo: glTF texture bindings, and the parts the baker cannot model.

The baker models a Lambertian surface with a base colour (per vertex, or a
texture per point: :mod:`prtbake.texture`).  A file can say more:

* glTF ``baseColorTexture`` names its UV set (``texCoord``, default 0) and
  may carry ``KHR_texture_transform`` (offset, rotation, scale and its own
  ``texCoord``, which overrides); its texture names a sampler with wrap
  modes.  trimesh reads only ``TEXCOORD_0`` and ignores the rest, so
  :func:`gltf_texture_bindings` reads the JSON and the accessors itself.
* Anything else the material sets that changes how the surface looks —
  emission, transmission, clearcoat, sheen, volume, other ``KHR_materials_*``
  extensions, alpha blending or masking, normal and occlusion maps; for MTL
  ``Ke``, ``d`` < 1 or ``Tr`` > 0, bump maps — is not modelled.
  :func:`gltf_material_notes` and :func:`mtl_material_notes` give one line
  per material naming each such property, so it is never silently dropped.
  (metallic and roughness are the glossy transfer's business, not noted here.)
"""

from __future__ import annotations

import base64
import struct
from pathlib import Path

import numpy as np

from .texture import REPEAT, WRAP_MODES, texture_transform_matrix

__all__ = ["gltf_triangle_primitives", "gltf_texture_bindings", "gltf_accessor", "gltf_material_notes",
           "mtl_material_notes"]

_GL_TRIANGLES, _GL_STRIP = 4, 5
#: numpy dtype and normalisation divisor of each glTF accessor componentType
_COMPONENTS = {5120: (np.int8, 127.0), 5121: (np.uint8, 255.0), 5122: (np.int16, 32767.0),
               5123: (np.uint16, 65535.0), 5125: (np.uint32, None), 5126: (np.float32, None)}
_SIZES = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}
#: the glTF material extensions whose effect on appearance the diffuse baker leaves out
_UNMODELLED = {
    "KHR_materials_emissive_strength": "emission strength",
    "KHR_materials_transmission": "transmission",
    "KHR_materials_clearcoat": "clearcoat",
    "KHR_materials_sheen": "sheen",
    "KHR_materials_volume": "volume",
    "KHR_materials_ior": "index of refraction",
    "KHR_materials_specular": "specular",
    "KHR_materials_iridescence": "iridescence",
    "KHR_materials_anisotropy": "anisotropy",
    "KHR_materials_dispersion": "dispersion",
    "KHR_materials_diffuse_transmission": "diffuse transmission",
    "KHR_materials_unlit": "unlit shading",
    "KHR_materials_pbrSpecularGlossiness": "specular-glossiness workflow",
}


def gltf_triangle_primitives(tree: dict) -> list:
    """(mesh index, primitive index, primitive dict) of every triangle primitive, in file order —
    the order in which trimesh makes one geometry per primitive."""
    out = []
    for mi, m in enumerate(tree.get("meshes", []) or []):
        for pi, p in enumerate(m.get("primitives", []) or []):
            if p.get("mode", _GL_TRIANGLES) in (_GL_TRIANGLES, _GL_STRIP):
                out.append((mi, pi, p))
    return out


def _buffer_bytes(tree: dict, path: Path, index: int, cache: dict) -> bytes:
    if index in cache:
        return cache[index]
    buf = tree["buffers"][index]
    uri = buf.get("uri")
    if uri is None:  # the GLB's BIN chunk
        data = path.read_bytes()
        json_len = struct.unpack_from("<I", data, 12)[0]
        off = 20 + json_len
        bin_len, kind = struct.unpack_from("<II", data, off)
        if kind != 0x004E4942:  # "BIN\0"
            raise ValueError("GLB has no BIN chunk")
        raw = data[off + 8: off + 8 + bin_len]
    elif uri.startswith("data:"):
        raw = base64.b64decode(uri.split(",", 1)[1])
    else:
        raw = (path.parent / uri).read_bytes()
    cache[index] = raw
    return raw


def gltf_accessor(tree: dict, path: Path, index: int, cache: dict | None = None) -> np.ndarray:
    """(count, k) float64 values of accessor ``index`` (normalised integers scaled to [0, 1] / [−1, 1]).

    Sparse accessors are not read (ValueError).
    """
    cache = {} if cache is None else cache
    acc = tree["accessors"][index]
    if "sparse" in acc:
        raise ValueError(f"accessor {index} is sparse")
    dtype, div = _COMPONENTS[acc["componentType"]]
    k = _SIZES[acc["type"]]
    n = int(acc["count"])
    if "bufferView" not in acc:
        return np.zeros((n, k))
    view = tree["bufferViews"][acc["bufferView"]]
    raw = _buffer_bytes(tree, path, int(view["buffer"]), cache)
    start = int(view.get("byteOffset", 0)) + int(acc.get("byteOffset", 0))
    item = np.dtype(dtype).itemsize
    stride = int(view.get("byteStride", 0)) or item * k
    arr = np.ndarray((n, k), dtype=np.dtype(dtype).newbyteorder("<"), buffer=raw, offset=start,
                     strides=(stride, item)).astype(np.float64)
    if acc.get("normalized") and div is not None:
        arr = np.maximum(arr / div, -1.0)
    return arr


def gltf_texture_bindings(tree: dict) -> list:
    """Per material: None without a ``baseColorTexture``, else a dict with ``texture`` (index),
    ``texcoord`` (the UV set, after ``KHR_texture_transform``'s override), ``matrix`` ((3, 3)
    transform or None) and ``wrap`` ((s, t) glTF enums)."""
    out = []
    textures = tree.get("textures", []) or []
    samplers = tree.get("samplers", []) or []
    for m in tree.get("materials", []) or []:
        info = (m.get("pbrMetallicRoughness") or {}).get("baseColorTexture")
        if not isinstance(info, dict) or "index" not in info:
            out.append(None)
            continue
        texcoord = int(info.get("texCoord", 0))
        matrix = None
        tt = (info.get("extensions") or {}).get("KHR_texture_transform")
        if isinstance(tt, dict):
            matrix = texture_transform_matrix(tt.get("offset", (0.0, 0.0)), tt.get("rotation", 0.0),
                                              tt.get("scale", (1.0, 1.0)))
            texcoord = int(tt.get("texCoord", texcoord))
        wrap = (REPEAT, REPEAT)
        ti = int(info["index"])
        if 0 <= ti < len(textures) and "sampler" in textures[ti]:
            si = int(textures[ti]["sampler"])
            if 0 <= si < len(samplers):
                s = samplers[si]
                wrap = (int(s.get("wrapS", REPEAT)), int(s.get("wrapT", REPEAT)))
                wrap = tuple(w if w in WRAP_MODES else REPEAT for w in wrap)
        out.append({"texture": ti, "texcoord": texcoord, "matrix": matrix, "wrap": wrap})
    return out


def _name(m: dict, i: int) -> str:
    return repr(m["name"]) if m.get("name") else f"#{i}"


#: file-level glTF extensions that change only how geometry or images are stored (trimesh decodes
#: them or fails loudly), or that the loaders here read
_STORAGE_EXTENSIONS = {"KHR_texture_transform", "KHR_mesh_quantization", "KHR_draco_mesh_compression",
                       "EXT_meshopt_compression", "KHR_texture_basisu", "EXT_texture_webp", "EXT_texture_avif"}


def gltf_material_notes(tree: dict) -> list:
    """One line per glTF material that sets something the baker does not model (module docstring),
    and one per other file-level extension the bake ignores (e.g. ``KHR_lights_punctual``)."""
    notes = []
    for ext in sorted(tree.get("extensionsUsed", []) or []):
        if ext not in _STORAGE_EXTENSIONS and ext not in _UNMODELLED:
            notes.append(f"glTF extension {ext!r} is ignored by the bake")
    for i, m in enumerate(tree.get("materials", []) or []):
        what = []
        emissive = m.get("emissiveFactor")
        if m.get("emissiveTexture") is not None or (emissive is not None and any(float(x) > 0 for x in emissive)):
            what.append("emission")
        for ext in sorted((m.get("extensions") or {}).keys()):
            what.append(_UNMODELLED.get(ext, ext))
        if m.get("alphaMode", "OPAQUE") != "OPAQUE":
            what.append(f"alphaMode {m['alphaMode']}")
        if m.get("normalTexture") is not None:
            what.append("normal map")
        if m.get("occlusionTexture") is not None:
            what.append("occlusion map")
        if what:
            notes.append(f"material {_name(m, i)}: {', '.join(what)} not modelled (the bake is diffuse, "
                         f"base colour only)")
    return notes


def _nonzero(values) -> bool:
    try:
        return any(float(x) != 0 for x in np.ravel(values))
    except (TypeError, ValueError):
        return False


def mtl_material_notes(name: str, kwargs: dict) -> list:
    """One line for an MTL material (trimesh's ``SimpleMaterial.kwargs``, lower-case keys) that sets
    something the baker does not model; empty otherwise."""
    what = []
    if _nonzero(kwargs.get("ke", 0)) or kwargs.get("map_ke") is not None:
        what.append("emission (Ke)")
    for key, label in (("d", "dissolve (d)"), ("tr", "transparency (Tr)")):
        val = kwargs.get(key)
        if val is None:
            continue
        try:
            x = float(np.ravel(val)[0])
        except (TypeError, ValueError, IndexError):
            continue
        if (key == "d" and x < 1) or (key == "tr" and x > 0):
            what.append(label)
    for key in ("bump", "map_bump", "norm", "map_d"):
        if kwargs.get(key) is not None:
            what.append(key)
    if not what:
        return []
    return [f"material {name!r}: {', '.join(what)} not modelled (the bake is diffuse, base colour only)"]
