"""A compressed file keeps the bake's visibility maps and texture: a split relight and a textured render
work from it."""

from __future__ import annotations

import json

import numpy as np
import pytest

from prtbake.cli import main
from prtbake.compress import CompressedTransferFile, save_compressed, sort_vertices_by_cluster
from prtbake.procedural import sphere_on_plane, write_mesh_ply
from prtbake.transfer import load_transfer

#: float32 relighting sums m ≤ 48 products: ≤ 48 · 2⁻²⁴ ≈ 3e-6 of ‖T_v‖‖L‖ per route, and the split's
#: compact part is summed in float32 by one route and float64 by the other (≤ 1e-6 of it); 3e-5 of the
#: scale holds both.
RELIGHT_RTOL = 3e-5


@pytest.fixture(scope="module")
def mesh_path(tmp_path_factory):
    p = tmp_path_factory.mktemp("m") / "m.ply"
    write_mesh_ply(p, sphere_on_plane(1, 4))
    return p


def _bake(mesh_path, out, mode):
    extra = ["--bounces", "1"] if mode == "interreflected" else []
    assert main(["bake", str(mesh_path), "--bands", "4", "--samples", "64", "--mode", mode, "--visibility", "8",
                 "--quiet", "-o", str(out), *extra]) == 0
    return load_transfer(out)


def _relight(path, out, capsys, probe="sun-sky:elev=40:az=30"):
    assert main(["relight", str(path), "--probe", probe, "--rotate", "30", "-o", str(out)]) == 0
    return np.load(out)["radiance"], capsys.readouterr().err


@pytest.mark.parametrize("mode", ["shadowed", "interreflected"])
def test_split_relight_from_a_compressed_file_with_maps(mesh_path, tmp_path, capsys, mode):
    src = tmp_path / "t.npz"
    tf = _bake(mesh_path, src, mode)
    assert tf.visibility is not None
    # every basis vector kept in float32: the compressed transfer is the bake up to float32 rounding
    c = tmp_path / "c.npz"
    assert main(["compress", str(src), "-o", str(c), "--clusters", "3", "--pca", "16", "--weight-bits", "32"]) == 0
    ctf = load_transfer(c)
    assert isinstance(ctf, CompressedTransferFile)
    assert np.array_equal(ctf.visibility.bits, tf.visibility.bits) and ctf.meta["visibility"] == tf.meta["visibility"]
    want, err_plain = _relight(src, tmp_path / "a.npz", capsys)
    got, err = _relight(c, tmp_path / "b.npz", capsys)
    assert "light split: 1 compact light" in err and "light split: 1 compact light" in err_plain
    # the bound: the transfer's own difference through the light, plus each route's float32 rounding
    T = np.asarray(tf.transfer, np.float64).reshape(len(want), -1)
    dT = np.linalg.norm(ctf.compressed.decompress().reshape(len(want), -1) - T, axis=1)
    from prtbake.lighting.resolve import analytic_light

    Lnorm = np.linalg.norm(analytic_light("sun-sky:elev=40:az=30", 4, "y"))
    scale = np.linalg.norm(T, axis=1) * Lnorm + np.abs(want).max(axis=1)
    assert (np.abs(got - want).max(axis=1) <= dT * Lnorm + RELIGHT_RTOL * scale).all()
    assert np.abs(want).max() > 0


def test_maps_survive_glb_and_sorting(mesh_path, tmp_path):
    src = tmp_path / "t.npz"
    tf = _bake(mesh_path, src, "shadowed")
    assert main(["compress", str(src), "-o", str(tmp_path / "c.glb"), "--clusters", "4", "--pca", "3"]) == 0
    g = load_transfer(tmp_path / "c.glb")
    assert np.array_equal(g.visibility.bits, tf.visibility.bits)
    assert main(["compress", str(src), "-o", str(tmp_path / "s.npz"), "--clusters", "4", "--pca", "3",
                 "--sort-vertices"]) == 0
    s = load_transfer(tmp_path / "s.npz")
    order = np.argsort(g.compressed.cluster, kind="stable")
    assert np.array_equal(s.vertex_index, tf.vertex_index[order])
    assert np.array_equal(s.visibility.bits, tf.visibility.bits[order])
    save_compressed(tmp_path / "s.glb", s)
    assert np.array_equal(load_transfer(tmp_path / "s.glb").visibility.bits, s.visibility.bits)


@pytest.fixture
def texture_bake(tmp_path):
    from test_texture import _quad_gltf, _ramp

    p = _quad_gltf(tmp_path / "q.gltf", _ramp(), texcoord=0)
    out = tmp_path / "q.npz"
    assert main(["bake", str(p), "-o", str(out), "--bands", "2", "--samples", "16", "--albedo", "texture",
                 "--quiet"]) == 0
    return out


def test_texture_bake_compresses_and_renders_textured(texture_bake, tmp_path, capsys):
    c = tmp_path / "q.cpca.npz"
    assert main(["compress", str(texture_bake), "-o", str(c), "--clusters", "1", "--pca", "4",
                 "--weight-bits", "32"]) == 0
    tf, ctf = load_transfer(texture_bake), load_transfer(c)
    assert ctf.textured and ctf.texturing is not None and ctf.compressed.scale is None
    assert np.array_equal(ctf.texturing.st, tf.texturing.st) and len(ctf.texturing.textures) == 1
    for name, path in (("plain", texture_bake), ("cpca", c)):
        assert main(["render", str(path), "--probe", "sun-sky", "--size", "32x24", "-o",
                     str(tmp_path / f"{name}.exr")]) == 0
        assert main(["relight", str(path), "--probe", "sun-sky", "-o", str(tmp_path / f"{name}.npz")]) == 0
    capsys.readouterr()
    a, b = np.load(tmp_path / "plain.npz")["radiance"], np.load(tmp_path / "cpca.npz")["radiance"]
    # 4 vertices, one cluster, 4 basis vectors of 4 values: exact up to float32 (see RELIGHT_RTOL)
    assert np.allclose(a, b, rtol=RELIGHT_RTOL, atol=RELIGHT_RTOL * np.abs(a).max())
    from prtbake.image import read_exr as read_image

    ia, ib = read_image(tmp_path / "plain.exr"), read_image(tmp_path / "cpca.exr")
    assert np.allclose(ia, ib, rtol=RELIGHT_RTOL, atol=RELIGHT_RTOL * np.abs(ia).max()) and ia.max() > 0


def test_texture_bake_compressed_to_glb_is_refused(texture_bake, tmp_path, capsys):
    out = tmp_path / "q.cpca.glb"
    assert main(["compress", str(texture_bake), "-o", str(out), "--clusters", "1", "--pca", "2"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"prtbake: error: -o {out}: a compressed texture bake is written as .npz only"]
    assert not out.exists()


def test_corrupt_maps_in_a_compressed_file_are_refused(mesh_path, tmp_path, capsys):
    src = tmp_path / "t.npz"
    _bake(mesh_path, src, "shadowed")
    c = tmp_path / "c.npz"
    assert main(["compress", str(src), "-o", str(c), "--clusters", "2", "--pca", "2"]) == 0
    with np.load(c) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["visibility"] = arrays["visibility"][:, :-1]
    bad = tmp_path / "bad.npz"
    np.savez(bad, **arrays)
    assert main(["relight", str(bad), "--probe", "sun-sky", "-o", str(tmp_path / "r.npz")]) == 2
    assert "visibility has shape" in capsys.readouterr().err
    meta = json.loads(str(arrays["meta"]))
    del meta["visibility"]
    arrays["meta"] = np.array(json.dumps(meta))
    arrays["visibility"] = np.load(c)["visibility"]
    np.savez(bad, **arrays)
    assert main(["relight", str(bad), "--probe", "sun-sky", "-o", str(tmp_path / "r.npz")]) == 2
    assert "visibility maps but its meta has no visibility entry" in capsys.readouterr().err


def test_view_draws_a_compressed_file_with_maps_in_sh_alone(mesh_path, tmp_path, capsys):
    import argparse

    from prtbake.commands.view import _split

    src = tmp_path / "t.npz"
    _bake(mesh_path, src, "shadowed")
    c = tmp_path / "c.npz"
    assert main(["compress", str(src), "-o", str(c), "--clusters", "2", "--pca", "2"]) == 0
    capsys.readouterr()
    assert _split(argparse.Namespace(no_split=False, window="none"), load_transfer(c), None) == (None, None)
    assert "drawn with SH alone" in capsys.readouterr().err


def test_relight_of_a_compressed_file_with_maps_under_a_light_without_compact_lights(mesh_path, tmp_path, capsys):
    src = tmp_path / "t.npz"
    _bake(mesh_path, src, "shadowed")
    c = tmp_path / "c.npz"
    assert main(["compress", str(src), "-o", str(c), "--clusters", "3", "--pca", "16", "--weight-bits", "32"]) == 0
    # a constant light has no compact light to split out: the decision's band-error estimate, then SH alone
    want, err_plain = _relight(src, tmp_path / "a.npz", capsys, probe="constant")
    got, err = _relight(c, tmp_path / "b.npz", capsys, probe="constant")
    assert "light stays pure SH" in err and err == err_plain
    assert np.allclose(got, want, rtol=RELIGHT_RTOL, atol=RELIGHT_RTOL * np.abs(want).max())
