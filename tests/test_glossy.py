"""Glossy transfer: the lobe's zonal harmonics, the matrix bake, relighting, the glossy ground truth, the CLI."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from prtbake import sh
from prtbake.bake import bake, tangent_frames
from prtbake.bake.glossy import hemisphere_gram
from prtbake.frames import sh_frame_matrix
from prtbake.glossy import (LobeBandLimitWarning, Material, check_lobe, ggx_zonal, lobe_band_loss, lobe_gains,
                            reflection_lobe, specular_radiance)
from prtbake.glossyrender import relight_glossy
from prtbake.glossytruth import glossy_radiance, sample_lobe
from prtbake.mesh import Mesh
from prtbake.procedural import icosphere
from prtbake.raycast import RayScene
from prtbake.rotation import sh_rotation
from prtbake.transfer import load_transfer, save_transfer


def _mesh(v, f, n, albedo=0.8):
    k = len(v)
    return Mesh(vertices=v, faces=f, normals=n, albedo=np.full((k, 3), albedo), vertex_node=np.zeros(k, np.int64),
                vertex_index=np.arange(k), node_names=["m"])


def _sphere(sub=1):
    v, f = icosphere(sub)
    return _mesh(v, f, v.copy())


@pytest.mark.parametrize("roughness", [0.1, 0.4, 0.9])
def test_lobe_rule_integrates_ggx_closed_forms(roughness):
    """The θ_h rule: ∫ D cos θ_h dω = 1 (ĝ_0 = 1), and E[cos²θ_h] = 1/b + α² ln(α²)/b², b = 1 − α²
    (with u = tan²θ_h/(α² + tan²θ_h) uniform, cos²θ_h = (1 − u)/(1 − b u), integrated in closed form).

    Composite Gauss–Legendre of 24 nodes on segments of the lobe's own scale is exact to rounding on these
    smooth integrands (measured: 1e-15); 1e-12 holds on any machine.
    """
    from prtbake.glossy import _theta_h_rule

    a = roughness ** 2
    b = 1.0 - a * a
    th, w = _theta_h_rule(a)
    assert lobe_gains(1, roughness)[0] == pytest.approx(1.0, abs=1e-12)
    assert w @ np.cos(th) ** 2 == pytest.approx(1 / b + a * a * np.log(a * a) / b ** 2, abs=1e-12)
    assert lobe_band_loss(8, 1.0) == pytest.approx(0.0, abs=1e-6)


def test_lobe_zonal_matches_direct_quadrature_in_theta():
    """z_l by the θ_h rule equals 2π ∫ p_α(cos θ) y_l^0 sin θ dθ on a fine θ grid (a second route, rel 1e-6:
    16 000 midpoints resolve a lobe of width 2α = 0.72 rad to far better than that)."""
    r = 0.6
    a = r * r
    t = (np.arange(16000) + 0.5) * np.pi / 16000
    p = reflection_lobe(np.cos(t), a)
    l = np.arange(5)
    from prtbake.glossy import legendre_table

    dth = np.pi / 16000
    z = np.sqrt((2 * l + 1) / (4 * np.pi)) * (legendre_table(np.cos(t), 5) @ (p * np.sin(t))) * 2 * np.pi * dth
    np.testing.assert_allclose(ggx_zonal(5, r), z, rtol=1e-6, atol=1e-9)


def test_specular_is_funk_hecke_on_a_band_limited_light():
    """For L_in band-limited to n bands, Σ ĝ_l y_lm(r) L_lm equals E_{ω∼p_α(·r)}[L_in(ω)] exactly (Funk–Hecke):
    the θ_h rule × a trapezoid in φ with more than 2n points is exact for it, so only rounding remains (1e-10)."""
    rng = np.random.default_rng(5)
    n, r = 4, 0.5
    L = rng.normal(size=(n * n, 3))
    refl = np.array([[0.3, -0.5, 0.8]])
    refl /= np.linalg.norm(refl)
    from prtbake.glossy import _theta_h_rule

    th, w = _theta_h_rule(r ** 2)
    n_phi = 16
    phi = 2 * np.pi * np.arange(n_phi) / n_phi
    ct, st = np.cos(2 * th), np.sin(2 * th)
    local = np.stack([np.outer(st, np.cos(phi)), np.outer(st, np.sin(phi)), np.repeat(ct[:, None], n_phi, 1)], -1)
    d = local.reshape(-1, 3) @ tangent_frames(refl)[0].T
    expect = (np.repeat(w, n_phi) / n_phi) @ (sh.eval_sh(d, n) @ L)
    got = specular_radiance(L[None], refl, np.ones((1, 3)), lobe_gains(n, r))[0]
    np.testing.assert_allclose(got, expect, rtol=1e-10, atol=1e-12)


def test_lobe_sampler_matches_its_density():
    """Directions from sample_lobe have mean cos θ equal to the density's first moment ĝ_1 (seeded; 200 000
    draws: the standard error of a mean of values in [−1, 1] is below 2.3e-3, so 1e-2 is > 4 σ)."""
    rng = np.random.default_rng(3)
    r = np.array([[0.0, 0.0, 1.0]])
    d = sample_lobe(r, 0.5 ** 2, rng.random((1, 200_000, 2)))[0]
    assert d[:, 2].mean() == pytest.approx(lobe_gains(2, 0.5)[1], abs=1e-2)


def test_sharp_lobe_warns():
    with pytest.warns(LobeBandLimitWarning, match="sharper than 3 bands"):
        check_lobe(3, 0.2)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert check_lobe(8, 0.9) is None


def test_material_checks():
    with pytest.raises(ValueError, match="roughness"):
        Material(0.0)
    with pytest.raises(ValueError, match="metallic"):
        Material(0.5, 1.5)
    assert Material(0.5).alpha == 0.25


def test_glossy_bake_open_vertices_are_the_hemisphere_gram_and_workers_do_not_matter():
    """On a lone convex sphere every ray escapes, so the control variate makes M exactly D G Dᵀ (G the
    hemisphere Gram matrix turned to each normal): only float32 storage and the float64 rotations round
    (2e-6 on entries of size ≤ 1).  Threads give the same bits."""
    m = _sphere(1)
    mat = Material(0.5, 0.0)
    a = bake(m, n_bands=3, mode="glossy", samples=32, material=mat, workers=1)
    b = bake(m, n_bands=3, mode="glossy", samples=32, material=mat, workers=2)
    assert np.array_equal(a.matrix, b.matrix) and np.array_equal(a.transfer, b.transfer)
    D = sh_rotation(sh_frame_matrix("y") @ tangent_frames(m.normals), 3)
    expect = D @ hemisphere_gram(3) @ D.transpose(0, 2, 1)
    np.testing.assert_allclose(a.matrix, expect, atol=2e-6)
    assert a.meta["mode"] == "glossy" and a.meta["glossy"]["roughness"] == 0.5


def test_hemisphere_gram_closed_form():
    """∫_{z>0} y_0 y_0 = 1/2 and ∫_{z>0} y_0 y_1^0 = √3/4 (y_0 = 1/√4π, y_1^0 = √(3/4π) z; ∫ z dω = π)."""
    G = hemisphere_gram(2)
    assert G[0, 0] == pytest.approx(0.5, abs=1e-14)
    assert G[0, 2] == pytest.approx(np.sqrt(3) / 4, abs=1e-14)
    np.testing.assert_allclose(G, G.T, atol=1e-15)


def test_glossy_needs_its_material_and_fixed_counts():
    m = _sphere(0)
    with pytest.raises(ValueError, match="material"):
        bake(m, n_bands=2, mode="glossy", samples=8)
    with pytest.raises(ValueError, match="material"):
        bake(m, n_bands=2, mode="shadowed", samples=8, material=Material(0.5))
    with pytest.raises(ValueError, match="fixed count"):
        bake(m, n_bands="auto", mode="glossy", samples=8, material=Material(0.5))


def test_glossy_round_trip_and_relight_shapes(tmp_path):
    m = _sphere(1)
    tf = bake(m, n_bands=3, mode="glossy", samples=16, material=Material(0.7, 1.0), workers=1)
    p = save_transfer(tmp_path / "g.npz", tf)
    back = load_transfer(p)
    assert np.array_equal(back.matrix, tf.matrix) and back.meta["glossy"]["metallic"] == 1.0
    # .glb: the matrix as VEC4 float32 vertex attributes, back bit for bit with the rest of the bake
    glb = load_transfer(save_transfer(tmp_path / "g.glb", tf))
    assert glb.matrix.dtype == np.float32 and np.array_equal(glb.matrix, tf.matrix)
    assert np.array_equal(glb.transfer, back.transfer) and glb.meta["glossy"] == back.meta["glossy"]
    L = np.zeros((9, 3))
    L[0] = 1.0
    rel = relight_glossy(back, L)
    assert rel.diffuse.shape == (len(m.vertices), 3) and rel.incident.shape == (len(m.vertices), 9, 3)
    # metallic 1: no diffuse albedo at all
    assert np.abs(rel.diffuse).max() == 0.0


def _plane():
    """A large square y = 0 (two triangles), normals +y: nothing above it occludes."""
    v = np.array([[-50.0, 0, -50], [50, 0, -50], [50, 0, 50], [-50, 0, 50]])
    f = np.array([[0, 2, 1], [0, 3, 2]])
    return v, f


@pytest.mark.parametrize("roughness", [0.3, 0.6])
def test_glossy_truth_white_furnace_and_specular_lobe_closed_forms(roughness):
    """Under a constant environment L = 1, seen along the normal (r = n):

    * white furnace, ρ = 1, metallic 0: B = (1 − 0.04) · 1 + 0.04 / (1 + α²) ≤ 1 (energy conserved);
    * specular lobe, metallic 1, coloured ρ: B = ρ / (1 + α²) (the lobe's share above the horizon).

    The diffuse estimate against a constant probe has a per-sample spread ≤ 1, the specular MIS weight is
    in [0, 1/S_l] per lobe sample: with 8192 samples per point and 64 points averaged, 4 σ < 3e-3.
    """
    a = roughness ** 2
    v, f = _plane()
    scene = RayScene(v, f)
    pts = np.zeros((64, 3))
    pts[:, 0] = np.linspace(-1, 1, 64)
    n = np.tile([0.0, 1.0, 0.0], (64, 1))
    probe = np.ones((32, 64, 3))
    white = glossy_radiance(scene, pts, n, n, np.ones((64, 3)), probe, Material(roughness, 0.0), samples=8192, seed=1)
    assert white.mean(axis=0) == pytest.approx(np.full(3, 0.96 + 0.04 / (1 + a * a)), abs=3e-3)
    assert (white.mean(axis=0) <= 1.0 + 3e-3).all()
    rho = np.tile([0.9, 0.6, 0.3], (64, 1))
    metal = glossy_radiance(scene, pts, n, n, rho, probe, Material(roughness, 1.0), samples=8192, seed=2)
    np.testing.assert_allclose(metal.mean(axis=0), rho[0] / (1 + a * a), atol=3e-3)


def test_cli_glossy_bake_and_render(tmp_path, capsys):
    """bake --mode glossy writes the matrix; render draws it; bad inputs are one-line errors with no output file."""
    import trimesh

    from prtbake.cli import main

    mesh = trimesh.creation.icosphere(subdivisions=1)
    obj = tmp_path / "s.obj"
    mesh.export(obj)
    out = tmp_path / "g.npz"
    assert main(["bake", str(obj), "-o", str(out), "--mode", "glossy", "--roughness", "0.6", "--metallic", "0.5",
                 "--bands", "3", "--samples", "16", "--quiet"]) == 0
    assert load_transfer(out).matrix.shape[1:] == (9, 9)
    glb = tmp_path / "g.glb"
    assert main(["bake", str(obj), "-o", str(glb), "--mode", "glossy", "--roughness", "0.6", "--metallic", "0.5",
                 "--bands", "3", "--samples", "16", "--quiet"]) == 0
    assert np.array_equal(load_transfer(glb).matrix, load_transfer(out).matrix)  # the same seeded bake
    # rendered from the .glb (float32 normals) by the default, prefiltered route
    assert main(["render", str(glb), "--probe", "procedural:sky", "-o", str(tmp_path / "glb.exr"),
                 "--size", "24x18"]) == 0
    for argv, msg in ((["--mode", "glossy"], "needs --roughness"),
                      (["--roughness", "0.5"], "need --mode glossy"),
                      (["--mode", "glossy", "--roughness", "0"], "roughness"),
                      (["--mode", "glossy", "--roughness", "0.5", "--bands", "auto"], "fixed count")):
        bad = tmp_path / "bad.npz"
        assert main(["bake", str(obj), "-o", str(bad), "--quiet", *argv]) == 2
        assert msg in capsys.readouterr().err
        assert not bad.exists()
    img = tmp_path / "g.exr"
    assert main(["render", str(out), "--probe", "procedural:sky", "-o", str(img), "--size", "24x18"]) == 0
    assert img.exists()
