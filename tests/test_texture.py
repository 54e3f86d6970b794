"""Textured albedo per point: sampling, texture bindings, the texture bake, its files, render and truth."""

from __future__ import annotations

import base64
import io
import json
import os
from pathlib import Path

import numpy as np
import pytest

from prtbake.bake import bake
from prtbake.material_files import gltf_material_notes, mtl_material_notes
from prtbake.mesh import Mesh, load_mesh
from prtbake.texture import (CLAMP_TO_EDGE, MIRRORED_REPEAT, REPEAT, Texture, Texturing, apply_texture_transform,
                             srgb8_to_linear, texture_transform_matrix)
from prtbake.transfer import load_transfer, save_transfer

DATA = Path(os.environ.get("PRTBAKE_DATA", Path(__file__).resolve().parents[1].parent / "shared" / "data"))
MESHES = DATA / "meshes"
needs_data = pytest.mark.skipif(not MESHES.is_dir(), reason="../shared/data/meshes is absent")

#: float32 storage rounds each value to within 2**-24 relative; a product and its float32 rounding
#: against the float32 rounding of each factor differ by at most ~3 such roundings
F32_REL = 3 * 2.0**-24


# ----------------------------------------------------------------------------
# sampling against hand-computed values
# ----------------------------------------------------------------------------
def _strip(wrap_s=REPEAT, wrap_t=REPEAT):
    """A 2×1 image: texel 0 black, texel 1 white (sRGB 0 and 255 decode to exactly 0 and 1)."""
    return Texture(np.array([[[0, 0, 0], [255, 255, 255]]], np.uint8), wrap_s, wrap_t)


@pytest.mark.parametrize("mode, s, expected", [
    # s = 0: x = s·w − ½ = −½, between texel −1 and 0 at weight ½ each
    (REPEAT, 0.0, 0.5),          # texel −1 wraps to texel 1 (white)
    (CLAMP_TO_EDGE, 0.0, 0.0),   # texel −1 clamps to texel 0 (black)
    (MIRRORED_REPEAT, 0.0, 0.0),  # texel −1 mirrors to texel 0
    # s = 1.25: x = 2, exactly texel 2
    (REPEAT, 1.25, 0.0),         # texel 2 → 0
    (CLAMP_TO_EDGE, 1.25, 1.0),  # → the last texel
    (MIRRORED_REPEAT, 1.25, 1.0),  # 2 in a period of 4 mirrors to texel 1
    # s = 0.375: x = 0.25, a quarter of the way from black to white
    (REPEAT, 0.375, 0.25),
])
def test_wrap_modes_match_hand_computed_texels(mode, s, expected):
    got = _strip(wrap_s=mode).sample([[s, 0.5]])
    # the weights (½, ¼) and texels (0, 1) are exact in binary: only exact arithmetic is involved
    assert got[0].tolist() == [expected] * 3


def test_wrap_applies_per_axis():
    img = np.array([[[0, 0, 0]], [[255, 255, 255]]], np.uint8)  # 1 wide, 2 tall: black on top
    t = Texture(img, REPEAT, CLAMP_TO_EDGE)
    assert t.sample([[0.3, 0.0]])[0, 0] == 0.0  # t = 0 clamps to the top (black) row
    assert Texture(img, CLAMP_TO_EDGE, REPEAT).sample([[0.3, 0.0]])[0, 0] == 0.5  # repeats: half the bottom row


def test_srgb_decoding_before_filtering():
    mid = np.array([[[128, 128, 128]]], np.uint8)
    c = 128 / 255
    expected = ((c + 0.055) / 1.055) ** 2.4  # IEC 61966-2-1, above the linear toe
    assert srgb8_to_linear(mid)[0, 0, 0] == pytest.approx(expected, rel=1e-15)
    # a filtered midpoint is the mean of the decoded texels, not the decoded mean of the codes
    t = Texture(np.array([[[0, 0, 0], [255, 255, 255]]], np.uint8), CLAMP_TO_EDGE, CLAMP_TO_EDGE)
    assert t.sample([[0.5, 0.5]])[0, 0] == 0.5


def test_texture_transform_matches_the_extension_formula():
    M = texture_transform_matrix((0.5, 0.25), np.pi / 2, (2.0, 3.0))
    # by hand: scale (0.1, 0.2) → (0.2, 0.6); rotate by π/2 with [[c, −s], [s, c]] → (−0.6, 0.2);
    # offset → (−0.1, 0.45).  cos(π/2) is 6e-17 in floating point, hence the absolute tolerance.
    np.testing.assert_allclose(apply_texture_transform([[0.1, 0.2]], M), [[-0.1, 0.45]], rtol=0, atol=1e-15)
    np.testing.assert_array_equal(texture_transform_matrix(), np.eye(3))


# ----------------------------------------------------------------------------
# a hand-written glTF: second UV set, transform, sampler, unmodelled materials
# ----------------------------------------------------------------------------
def _png(img: np.ndarray) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(img, "RGB").save(buf, format="PNG")
    return buf.getvalue()


def _uri(data: bytes, mime: str) -> str:
    return f"data:{mime};base64," + base64.b64encode(data).decode()


def _quad_gltf(path: Path, image: np.ndarray, *, texcoord=1, transform=None, sampler=None, material_extra=None,
               extensions_used=()):
    """A unit quad in z = 0 facing +z, TEXCOORD_0 = (x, y) and TEXCOORD_1 = (y, x)/2, written as .gltf."""
    pos = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], np.float32)
    uv0 = pos[:, :2].copy()
    uv1 = (pos[:, [1, 0]] / 2).astype(np.float32)
    idx = np.array([0, 1, 2, 0, 2, 3], np.uint16)
    blob = pos.tobytes() + uv0.tobytes() + uv1.tobytes() + idx.tobytes()
    views = [{"buffer": 0, "byteOffset": 0, "byteLength": 48}, {"buffer": 0, "byteOffset": 48, "byteLength": 32},
             {"buffer": 0, "byteOffset": 80, "byteLength": 32}, {"buffer": 0, "byteOffset": 112, "byteLength": 12}]
    acc = [{"bufferView": 0, "componentType": 5126, "count": 4, "type": "VEC3", "min": [0, 0, 0], "max": [1, 1, 0]},
           {"bufferView": 1, "componentType": 5126, "count": 4, "type": "VEC2"},
           {"bufferView": 2, "componentType": 5126, "count": 4, "type": "VEC2"},
           {"bufferView": 3, "componentType": 5123, "count": 6, "type": "SCALAR"}]
    info = {"index": 0, "texCoord": texcoord}
    if transform is not None:
        info["extensions"] = {"KHR_texture_transform": transform}
    mat = {"name": "quad", "pbrMetallicRoughness": {"baseColorTexture": info, "baseColorFactor": [1, 1, 1, 1]}}
    mat.update(material_extra or {})
    tex = {"source": 0}
    tree = {"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}], "nodes": [{"mesh": 0}],
            "meshes": [{"name": "quad", "primitives": [{"attributes": {"POSITION": 0, "TEXCOORD_0": 1,
                                                                        "TEXCOORD_1": 2},
                                                         "indices": 3, "material": 0}]}],
            "materials": [mat], "images": [{"uri": _uri(_png(image), "image/png")}],
            "buffers": [{"byteLength": len(blob), "uri": _uri(blob, "application/octet-stream")}],
            "bufferViews": views, "accessors": acc}
    if sampler is not None:
        tree["samplers"] = [sampler]
        tex["sampler"] = 0
    tree["textures"] = [tex]
    used = sorted({"KHR_texture_transform"} if transform else set()) + list(extensions_used)
    if used:
        tree["extensionsUsed"] = used
    path.write_text(json.dumps(tree))
    return path


def _ramp(w=8, h=4):
    """An image whose red encodes the column and green the row (distinct, sRGB-coded)."""
    img = np.zeros((h, w, 3), np.uint8)
    img[..., 0] = (np.arange(w) * 255 // (w - 1))[None, :]
    img[..., 1] = (np.arange(h) * 255 // (h - 1))[:, None]
    return img


def test_gltf_second_uv_set_transform_and_sampler(tmp_path):
    img = _ramp()
    tt = {"offset": [0.25, 0.0], "rotation": 0.0, "scale": [1.0, 2.0]}
    p = _quad_gltf(tmp_path / "q.gltf", img, texcoord=1, transform=tt,
                   sampler={"wrapS": CLAMP_TO_EDGE, "wrapT": MIRRORED_REPEAT})
    m = load_mesh(p)
    tx = m.texturing
    assert tx is not None and len(tx.textures) == 1
    t = tx.textures[0]
    assert (t.wrap_s, t.wrap_t) == (CLAMP_TO_EDGE, MIRRORED_REPEAT)
    np.testing.assert_array_equal(t.image, img)
    # TEXCOORD_1 = (y, x)/2, then s' = s + 0.25, t' = 2 t (the file's values; float32 halves are exact)
    pos = m.vertices[:, :2]
    expected_st = np.stack([pos[:, 1] / 2 + 0.25, pos[:, 0]], axis=1)
    np.testing.assert_array_equal(tx.st, expected_st)
    # the vertex albedo is the texture at that st, decoded: vertex (1, 0) → st (0.25, 1.0):
    # x = 0.25·8 − ½ = 1.5 (between columns 1 and 2), y = 1·4 − ½ = 3.5 → rows 3 and 4, row 4 mirrors to 3
    k = int(np.flatnonzero((pos[:, 0] == 1) & (pos[:, 1] == 0))[0])
    lin = srgb8_to_linear(img)
    expected = 0.5 * (lin[3, 1] + lin[3, 2])
    np.testing.assert_allclose(m.albedo[k], expected, rtol=1e-15, atol=0)


def test_gltf_texcoord_zero_is_trimesh_uv(tmp_path):
    img = _ramp()
    m = load_mesh(_quad_gltf(tmp_path / "q.gltf", img, texcoord=0))
    np.testing.assert_array_equal(m.texturing.st, m.vertices[:, :2])  # TEXCOORD_0 = (x, y), t down as stored
    assert (m.texturing.textures[0].wrap_s, m.texturing.textures[0].wrap_t) == (REPEAT, REPEAT)
    assert m.notes == []


def test_unmodelled_gltf_material_gets_a_note_naming_it(tmp_path):
    extra = {"emissiveFactor": [1.0, 0.5, 0.0], "alphaMode": "BLEND",
             "extensions": {"KHR_materials_transmission": {"transmissionFactor": 1.0},
                            "KHR_materials_clearcoat": {"clearcoatFactor": 1.0}}}
    p = _quad_gltf(tmp_path / "q.gltf", _ramp(), texcoord=0, material_extra=extra,
                   extensions_used=("KHR_materials_transmission", "KHR_materials_clearcoat", "KHR_lights_punctual"))
    notes = load_mesh(p).notes
    assert len(notes) == 2
    assert "KHR_lights_punctual" in notes[0]
    for word in ("'quad'", "emission", "transmission", "clearcoat", "alphaMode BLEND"):
        assert word in notes[1]
    assert gltf_material_notes({"materials": [{"name": "plain", "pbrMetallicRoughness": {}}]}) == []


def test_unmodelled_mtl_material_gets_a_note():
    assert "emission (Ke)" in mtl_material_notes("light", {"kd": [1, 1, 1], "ke": ["17", "12", "4"]})[0]
    assert "dissolve (d)" in mtl_material_notes("glass", {"d": ["0.5"]})[0]
    assert mtl_material_notes("wall", {"kd": [1, 1, 1], "ke": ["0", "0", "0"], "d": ["1"]}) == []


def test_cli_bake_prints_material_notes_and_records_them(tmp_path, capsys):
    from prtbake.cli import main

    extra = {"extensions": {"KHR_materials_transmission": {"transmissionFactor": 1.0}}}
    p = _quad_gltf(tmp_path / "q.gltf", _ramp(), texcoord=0, material_extra=extra)
    out = tmp_path / "q.npz"
    assert main(["bake", str(p), "-o", str(out), "--bands", "2", "--samples", "16", "--albedo", "texture"]) == 0
    err = capsys.readouterr().err
    assert "prtbake: note: material 'quad': transmission not modelled" in err
    tf = load_transfer(out)
    assert tf.meta["albedo"] == "texture" and "transmission" in tf.meta["material_notes"][0]


def test_cli_glossy_bake_names_an_unmodelled_material_once(tmp_path, capsys):
    from prtbake.cli import main

    extra = {"extensions": {"KHR_materials_transmission": {"transmissionFactor": 1.0}}}
    p = _quad_gltf(tmp_path / "q.gltf", _ramp(), texcoord=0, material_extra=extra)
    out = tmp_path / "q.npz"
    assert main(["bake", str(p), "-o", str(out), "--bands", "2", "--samples", "16", "--mode", "glossy",
                 "--roughness", "0.5"]) == 0
    err = capsys.readouterr().err
    assert err.count("transmission") == 1, err


def test_cli_texture_bake_of_an_untextured_mesh_is_refused(tmp_path, capsys):
    from prtbake.cli import main

    src = tmp_path / "tri.obj"
    src.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    out = tmp_path / "tri.npz"
    assert main(["bake", str(src), "-o", str(out), "--albedo", "texture", "--samples", "8"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("prtbake: error: ") and "--albedo vertex" in err[0]
    assert not out.exists()


# ----------------------------------------------------------------------------
# a procedural textured scene: a floor with a box on it, two textures and an untextured part
# ----------------------------------------------------------------------------
def _scene(rng_seed=5):
    """(Mesh, Texturing): a 2×2 floor (texture 0, repeat), a box (texture 1, clamp) whose top is
    untextured (its own albedo), every part with its own vertices."""
    rng = np.random.default_rng(rng_seed)
    verts, faces, st, tex, base = [], [], [], [], []

    def quad(corners, normal_hint, k, b):
        o = sum(len(x) for x in verts)
        c = np.asarray(corners, float)
        verts.append(c)
        f = np.array([[0, 1, 2], [0, 2, 3]]) + o
        n = np.cross(c[1] - c[0], c[2] - c[0])
        if np.dot(n, normal_hint) < 0:
            f = f[:, ::-1]
        faces.append(f)
        st.append(rng.uniform(-0.5, 1.5, (4, 2)))
        tex.append(np.full(4, k))
        base.append(np.tile(b, (4, 1)))

    quad([[-1, 0, -1], [1, 0, -1], [1, 0, 1], [-1, 0, 1]], [0, 1, 0], 0, [0.9, 0.9, 0.9])
    lo, hi = -0.3, 0.3
    for axis in range(3):
        for sgn in (-1, 1):
            c = []
            for a, b2 in ((lo, lo), (hi, lo), (hi, hi), (lo, hi)):
                p = [0.0, 0.0, 0.0]
                others = [i for i in range(3) if i != axis]
                p[axis] = sgn * 0.3
                p[others[0]], p[others[1]] = a, b2
                p[1] += 0.3
                c.append(p)
            hint = np.zeros(3)
            hint[axis] = sgn
            top = axis == 1 and sgn == 1
            quad(c, hint, -1 if top else 1, [0.4, 0.6, 0.8] if top else [1.0, 0.8, 0.6])
    img0 = rng.integers(0, 256, (8, 8, 3), dtype=np.uint8)
    img1 = rng.integers(0, 256, (4, 16, 3), dtype=np.uint8)
    tx = Texturing(np.concatenate(st), np.concatenate(tex), np.concatenate(base),
                   [Texture(img0, REPEAT, REPEAT), Texture(img1, CLAMP_TO_EDGE, MIRRORED_REPEAT)])
    mesh = Mesh.from_arrays(np.concatenate(verts), np.concatenate(faces), texturing=tx, source="textured box")
    return mesh, tx


def _strip_texture(mesh):
    return Mesh.from_arrays(mesh.vertices, mesh.faces, mesh.normals, mesh.albedo, source=mesh.source)


@pytest.mark.parametrize("mode, bounces", [("shadowed", None), ("interreflected", 2)])
def test_vertex_route_is_bit_identical_with_or_without_a_texture(mode, bounces):
    mesh, _ = _scene()
    kw = dict(n_bands=3, mode=mode, bounces=bounces, samples=64, seed=3, workers=1)
    a = bake(mesh, **kw)
    b = bake(_strip_texture(mesh), **kw)
    np.testing.assert_array_equal(a.transfer, b.transfer)
    assert a.meta["albedo"] == b.meta["albedo"] == "coloured" and a.texturing is None


@pytest.mark.parametrize("mode, bounces", [("shadowed", None), ("interreflected", 2), ("unshadowed", None)])
def test_texture_bake_is_the_vertex_bake_without_the_receiver_albedo(mode, bounces):
    """radiance = ρ(x) · (T · L): at the vertices, ρ times the texture bake is the vertex bake (same rays)."""
    mesh, _ = _scene()
    kw = dict(n_bands=3, mode=mode, bounces=bounces, samples=64, seed=3, workers=1)
    vb = bake(mesh, **kw)
    tb = bake(mesh, albedo="texture", **kw)
    assert tb.meta["albedo"] == "texture" and tb.texturing is mesh.texturing
    rho = mesh.albedo.astype(np.float64)
    T = tb.transfer.astype(np.float64)
    if T.ndim == 2:
        assert bounces is None  # without bounces the texture bake is the unit-albedo transfer (v, c)
        T = T[:, None, :]
    scaled = T * rho[:, :, None]
    # each side is a float32 rounding of (nearly) the same float64 product or sum
    tol = F32_REL * (np.abs(vb.transfer) + np.abs(scaled)) + 1e-12 * np.abs(vb.transfer).max()
    assert np.all(np.abs(vb.transfer - scaled) <= tol)
    # the bounces carry the albedo of the surfaces they left: interreflected differs from shadowed
    if bounces:
        sh = bake(mesh, albedo="texture", **{**kw, "mode": "shadowed", "bounces": None})
        assert np.abs(T[:, 0, :] - sh.transfer).max() > 1e-3


def test_render_of_a_constant_texture_equals_the_vertex_route():
    from prtbake.raycast import RayScene
    from prtbake.relight import relight
    from prtbake.render import frame_mesh, render

    mesh, tx = _scene()
    grey = np.array([[[200, 150, 100]]], np.uint8)
    flat = Texturing(tx.st, np.where(tx.tex >= 0, 0, -1), tx.base, [Texture(grey)])
    mesh = Mesh.from_arrays(mesh.vertices, mesh.faces, mesh.normals, texturing=flat)
    kw = dict(n_bands=3, samples=64, seed=1, workers=1)
    vb, tb = bake(mesh, **kw), bake(mesh, albedo="texture", **kw)
    L = np.random.default_rng(2).normal(size=(9, 3)) * 0.3
    L[0] = 3.0
    cam = frame_mesh(mesh.vertices, width=40, height=30)
    rs = RayScene(mesh.vertices, mesh.faces)
    a = render(rs, mesh.faces, relight(vb.transfer, L), cam)
    b = render(rs, mesh.faces, relight(tb.transfer, L), cam, texturing=tb.texturing)
    # the per-pixel albedo of a one-texel texture is constant and equals the vertex albedo up to the
    # barycentric interpolation's rounding; the rest is float32 storage of the transfers and the image
    scale = np.abs(a).max()
    np.testing.assert_allclose(b, a, rtol=1e-5, atol=1e-6 * scale)
    assert np.count_nonzero(a.any(axis=2)) > 100  # 173 mesh pixels of 1200 compared


def test_render_samples_the_texture_per_pixel():
    """Inside one face, the render follows the texture, not the interpolated vertex albedo."""
    from prtbake.raycast import RayScene
    from prtbake.render import Camera, render

    # one quad facing the camera; unit radiance everywhere: the image is the albedo
    v = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float)
    f = np.array([[0, 1, 2], [0, 2, 3]])
    st = np.array([[0, 1], [1, 1], [1, 0], [0, 0]], float)  # image frame: t down, so (x, y) = (s, 1 − t)
    img = _ramp(8, 8)
    tx = Texturing(st, np.zeros(4, np.int64), np.ones((4, 3)), [Texture(img, CLAMP_TO_EDGE, CLAMP_TO_EDGE)])
    cam = Camera(eye=(0, 0, 3), target=(0, 0, 0), fov=30, width=24, height=24)
    out = render(RayScene(v, f), f, np.ones((4, 3)), cam, texturing=tx)
    rows, cols = np.nonzero(out.any(axis=2))
    # red (the column ramp) rises left to right and green (the row ramp) top to bottom, as in the image
    r_mid = out[rows.min() + 2, cols.min():cols.max() + 1, 0]
    g_mid = out[rows.min():rows.max() + 1, cols.min() + 2, 1]
    assert np.all(np.diff(r_mid) >= 0) and r_mid[-1] - r_mid[0] > 0.5
    assert np.all(np.diff(g_mid) >= 0) and g_mid[-1] - g_mid[0] > 0.5
    # an interior pixel: the hit's st bilinearly sampled, decoded (hand formula via Texture.sample)
    o, d = cam.rays()
    hits = RayScene(v, f).intersect(o, d)
    k = int(np.flatnonzero(hits.hit)[len(np.flatnonzero(hits.hit)) // 2])
    p = o[k] + hits.t[k] * d[k]
    expected = tx.textures[0].sample([[(p[0] + 1) / 2, 1 - (p[1] + 1) / 2]])[0]
    # float32 image; the st interpolation from Embree's float32 barycentrics moves st by ~1e-7, which
    # the 8-texel ramp (slope ≤ 8 per unit st) turns into ≤ 1e-6 of albedo
    np.testing.assert_allclose(out.reshape(-1, 3)[k], expected, atol=2e-5)


def test_pixel_truth_uses_the_texture_at_each_hit():
    from prtbake.pixeltruth import pixel_ground_truth
    from prtbake.raycast import RayScene
    from prtbake.render import frame_mesh

    mesh, tx = _scene()
    grey = np.array([[[200, 150, 100]]], np.uint8)
    flat = Texturing(tx.st, np.zeros(len(tx.st), np.int64), np.ones((len(tx.st), 3)), [Texture(grey)])
    probe = np.ones((16, 32, 3))
    cam = frame_mesh(mesh.vertices, width=24, height=18)
    rs = RayScene(mesh.vertices, mesh.faces)
    rho = srgb8_to_linear(grey)[0, 0]
    kw = dict(samples=8, bounces=1, seed=4, workers=1)
    a = pixel_ground_truth(rs, mesh.vertices, mesh.faces, mesh.normals, np.tile(rho, (mesh.n_vertices, 1)),
                           probe, cam, **kw)
    b = pixel_ground_truth(rs, mesh.vertices, mesh.faces, mesh.normals, mesh.albedo, probe, cam, texturing=flat,
                           **kw)
    # the same rays and seeds; the albedo differs only by the interpolation's rounding (a few ulp)
    np.testing.assert_allclose(b.image, a.image, rtol=1e-6, atol=1e-7)
    c = pixel_ground_truth(rs, mesh.vertices, mesh.faces, mesh.normals, mesh.albedo, probe, cam, **kw)
    assert np.abs(c.image - a.image).max() > 0.05  # the vertex albedo is another surface


# ----------------------------------------------------------------------------
# transfer files keep the texture
# ----------------------------------------------------------------------------
@pytest.mark.parametrize("suffix", [".npz", ".glb"])
def test_transfer_file_round_trip_keeps_the_texture(tmp_path, suffix):
    mesh, tx = _scene()
    tb = bake(mesh, albedo="texture", n_bands=2, samples=16, seed=0, workers=1)
    path = save_transfer(tmp_path / f"t{suffix}", tb)
    back = load_transfer(path)
    assert back.textured and back.texturing is not None
    bt = back.texturing
    assert len(bt.textures) == 2
    for t0, t1 in zip(tx.textures, bt.textures):
        np.testing.assert_array_equal(t1.image, t0.image)
        assert (t1.wrap_s, t1.wrap_t) == (t0.wrap_s, t0.wrap_t)
    np.testing.assert_array_equal(bt.tex, tx.tex)
    np.testing.assert_array_equal(back.faces, mesh.faces)
    np.testing.assert_array_equal(back.transfer, tb.transfer)
    # the .glb stores st (as glTF UVs, 1 − t) and the multiplier in float32: two roundings of values ≤ 1.5
    atol = 0.0 if suffix == ".npz" else 2 * 1.5 * 2.0**-24
    np.testing.assert_allclose(bt.st[tx.tex >= 0], tx.st[tx.tex >= 0], rtol=0, atol=atol)
    np.testing.assert_allclose(bt.base, tx.base, rtol=2.0**-24 if atol else 0, atol=0)
    # albedo at the points, from the file, as from the mesh
    rng = np.random.default_rng(0)
    prim = rng.integers(0, len(mesh.faces), 50)
    u, v = rng.uniform(0, 0.5, 50), rng.uniform(0, 0.5, 50)
    np.testing.assert_allclose(bt.albedo_at(back.faces, prim, u, v), tx.albedo_at(mesh.faces, prim, u, v),
                               atol=1e-5)


def test_glb_keeps_materials_uvs_and_samplers_for_other_readers(tmp_path):
    import struct

    import trimesh

    mesh, tx = _scene()
    tb = bake(mesh, albedo="texture", n_bands=2, samples=16, seed=0, workers=1)
    path = save_transfer(tmp_path / "t.glb", tb)
    data = path.read_bytes()
    n = struct.unpack_from("<I", data, 12)[0]
    tree = json.loads(data[20:20 + n])
    wraps = sorted((s["wrapS"], s["wrapT"]) for s in tree["samplers"])
    assert wraps == sorted([(REPEAT, REPEAT), (CLAMP_TO_EDGE, MIRRORED_REPEAT)])
    textured = [p for m in tree["meshes"] for p in m["primitives"] if "TEXCOORD_0" in p["attributes"]]
    assert len(textured) == 2
    for p in textured:
        assert "baseColorTexture" in tree["materials"][p["material"]]["pbrMetallicRoughness"]
    scene = trimesh.load(path, process=False, force="scene")
    assert sum(1 for g in scene.geometry.values() if getattr(g.visual, "uv", None) is not None) == 2


def test_an_untextured_bake_writes_the_same_files_as_before(tmp_path):
    mesh, _ = _scene()
    plain = _strip_texture(mesh)
    a = bake(plain, n_bands=2, samples=16, seed=0, workers=1)
    for suffix in (".npz", ".glb"):
        back = load_transfer(save_transfer(tmp_path / f"p{suffix}", a))
        assert back.texturing is None and not back.textured
        with np.load(tmp_path / "p.npz") as z:
            assert not any(k.startswith("texture_") for k in z.files)


# ----------------------------------------------------------------------------
# the data set's textured meshes
# ----------------------------------------------------------------------------
@pytest.mark.data
@needs_data
@pytest.mark.parametrize("name", ["gltf/CesiumMilkTruck.glb", "gltf/Duck.glb"])
def test_gltf_assets_keep_their_texture_and_vertex_albedo(name):
    m = load_mesh(MESHES / name)
    assert m.texturing is not None and len(m.texturing.textures) == 1  # the truck's two materials share one image
    # the vertex route's albedo is the texture at the vertices (the same arithmetic, clamped)
    np.testing.assert_array_equal(np.clip(m.texturing.albedo_at_vertices(), 0, 1), m.albedo)


@pytest.mark.data
@needs_data
def test_spot_takes_its_texture_from_the_command_line():
    obj = MESHES / "spot" / "spot_triangulated.obj"
    assert load_mesh(obj).texturing is None  # no MTL: the file names no texture
    m = load_mesh(obj, texture=MESHES / "spot" / "spot_texture.png")
    assert m.texturing.textures[0].image.shape == (1024, 1024, 3)
    assert not m.grey


@pytest.mark.data
@needs_data
def test_cornell_box_light_is_noted():
    m = load_mesh(MESHES / "cornell_box_mcguire" / "CornellBox-Original.obj")
    assert any("'light'" in n and "emission" in n for n in m.notes)


def test_vertex_albedo_folded_in_is_the_vertex_bake_and_the_viewer_keeps_the_texture_bake():
    from prtbake.viewer.server import load_modes

    mesh, _ = _scene()
    kw = dict(n_bands=2, samples=16, seed=0, workers=1)
    vb, tb = bake(mesh, **kw), bake(mesh, albedo="texture", **kw)
    (_, kept), = load_modes(tb)  # the page samples the texture per fragment: the bake goes as baked
    assert kept is tb
    folded = tb.with_vertex_albedo()
    assert not folded.textured and folded.transfer.shape == vb.transfer.shape
    tol = F32_REL * (np.abs(vb.transfer) + np.abs(folded.transfer)) + 1e-12 * np.abs(vb.transfer).max()
    assert np.all(np.abs(folded.transfer - vb.transfer) <= tol)


def test_compress_keeps_a_texture_bake_in_npz_and_refuses_glb(tmp_path, capsys):
    from prtbake.cli import main

    mesh, _ = _scene()
    src = save_transfer(tmp_path / "t.npz", bake(mesh, albedo="texture", n_bands=2, samples=16, workers=1))
    out = tmp_path / "c.glb"
    assert main(["compress", str(src), "-o", str(out), "--clusters", "2", "--pca", "2"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("prtbake: error: ") and "texture bake" in err[0]
    assert not out.exists()
    assert main(["compress", str(src), "-o", str(tmp_path / "c.npz"), "--clusters", "2", "--pca", "2"]) == 0
    back = load_transfer(tmp_path / "c.npz")
    assert back.textured and np.array_equal(back.texturing.tex, load_transfer(src).texturing.tex)


def test_a_scene_with_a_texture_bake_renders_and_truths_per_pixel(tmp_path):
    """bake.albedo = "texture" in a scene file reaches demo and regress's pipeline: the render and
    the per-pixel truth sample the texture, and the vertices' radiance keeps the vertex route's meaning."""
    from prtbake.pipeline import pixel_truth, render_scene
    from prtbake.pixeltruth import relative_rmse
    from prtbake.scenes import load_scene

    img = np.zeros((8, 8, 3), np.uint8)
    img[:, :4] = 230  # a sharp edge inside the quad's two triangles
    img[:, 4:] = 30
    _quad_gltf(tmp_path / "q.gltf", img, texcoord=0)
    toml = ('mesh = "q.gltf"\nup = "z"\n[bake]\nbands = 3\nsamples = 64\nalbedo = "texture"\n'
            '[probe]\nanalytic = "constant"\n[camera]\nsize = [32, 24]\ndirection = [0.0, -0.3, 1.0]\n')
    (tmp_path / "q.toml").write_text(toml)
    sc = load_scene(tmp_path / "q.toml")
    assert sc.bake["albedo"] == "texture"
    sr = render_scene(sc, workers=1, background=False)
    assert sr.transfer.textured
    # the vertices' radiance is ρ_v (T · L): the vertex route's meaning
    vb = bake(sr.mesh, n_bands=3, samples=64, seed=0, workers=1)
    from prtbake.relight import relight

    np.testing.assert_allclose(sr.radiance[0], relight(vb.transfer, sr.lighting.coeffs), rtol=1e-5, atol=1e-7)
    # the image shows the edge between the vertices: both halves of the texture are in the render
    lum = sr.images[0][sr.images[0].sum(axis=2) > 0].mean(axis=1)
    assert lum.max() > 4 * lum.min()
    with pytest.raises(ValueError, match="probe image"):
        pixel_truth(sr, samples=8)
    # a constant light on an open quad: the SH relight is exact at any band count, so what is left is
    # the truth's own noise (6.5 % relative at 64 samples a pixel, taken out: measured 0.016 left over);
    # the vertex radiance rendered without the texture (the halves blended across each triangle): 0.66
    truth = _truth_of(sr)
    assert relative_rmse(sr.images[0], truth) < 0.05
    from prtbake.render import render

    blended = render(sr.ray_scene, sr.mesh.faces, sr.radiance[0], sr.camera)
    assert relative_rmse(blended, truth) > 0.3


def _truth_of(sr):
    """The per-pixel truth of a scene render under a constant probe image (its analytic light has none)."""
    from prtbake.pixeltruth import pixel_ground_truth

    probe = np.full((16, 32, 3), float(sr.lighting.coeffs[0, 0]) * 0.5 / np.sqrt(np.pi))  # L = c00 · y00
    m = sr.mesh
    return pixel_ground_truth(sr.ray_scene, m.vertices, m.faces, m.normals, m.albedo, probe, sr.camera, up=m.up,
                              samples=64, seed=0, texturing=sr.transfer.texturing, workers=1)


def test_glb_gives_other_readers_the_factors_and_the_untextured_colours(tmp_path):
    import struct

    mesh, tx = _scene()
    tb = bake(mesh, albedo="texture", n_bands=2, samples=16, seed=0, workers=1)
    data = save_transfer(tmp_path / "t.glb", tb).read_bytes()
    n = struct.unpack_from("<I", data, 12)[0]
    tree = json.loads(data[20:20 + n])
    prims = [p for m in tree["meshes"] for p in m["primitives"]]
    plain = [p for p in prims if "TEXCOORD_0" not in p["attributes"]]
    assert len(plain) == 1 and "COLOR_0" in plain[0]["attributes"]
    # texture 1's faces have the one multiplier (1.0, 0.8, 0.6): the material's factor, to 8 bits
    k1 = next(tree["materials"][p["material"]] for p in prims if "material" in p
              and tree["materials"][p["material"]].get("name") == "texture1")
    np.testing.assert_allclose(k1["pbrMetallicRoughness"]["baseColorFactor"], [1.0, 0.8, 0.6, 1.0], atol=0.5 / 255)
    # and prtbake reads the exact multiplier back, not the 8-bit factor
    np.testing.assert_allclose(load_transfer(tmp_path / "t.glb").texturing.base, tx.base, rtol=2.0**-24, atol=0)


def test_texture_bake_refuses_visibility_maps():
    from prtbake.errors import PrtbakeError

    mesh, _ = _scene()
    with pytest.raises(PrtbakeError, match="--visibility"):
        bake(mesh, albedo="texture", visibility="auto", n_bands=2, samples=16, workers=1)


def test_texture_image_for_a_mesh_without_uvs_is_refused(tmp_path):
    from prtbake.errors import PrtbakeError

    src = tmp_path / "tri.obj"
    src.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    png = tmp_path / "t.png"
    png.write_bytes(_png(_ramp()))
    with pytest.raises(PrtbakeError, match="texture coordinates"):
        load_mesh(src, texture=png)


def test_texture_bake_refuses_glossy():
    from prtbake.errors import PrtbakeError
    from prtbake.glossy import Material

    mesh, _ = _scene()
    with pytest.raises(PrtbakeError, match="glossy"):
        bake(mesh, albedo="texture", mode="glossy", material=Material(0.5, 0.0), n_bands=2, samples=16, workers=1)
