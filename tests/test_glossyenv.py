"""The prefiltered-environment glossy specular: the table, the horizon cut, the open-hemisphere matrix, the render."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from prtbake.bake import bake
from prtbake.bake.glossy import hemisphere_gram
from prtbake.glossy import Material, reflection_lobe
from prtbake.glossyenv import (PrefilteredProbe, cut_rows, glossy_environment, horizon_cut, specular_environment,
                               table_height, unshadowed_incident)
from prtbake.glossyrender import relight_glossy, render_glossy
from prtbake.glossytruth import glossy_pixel_truth
from prtbake.lighting.geometry import latlong_directions, latlong_row_solid_angle
from prtbake.mesh import Mesh
from prtbake.pixeltruth import relative_rmse
from prtbake.procedural import icosphere
from prtbake.raycast import RayScene
from prtbake.relight import rotation_matrix
from prtbake.render import frame_mesh
from prtbake.scenes import resolve_probe, scenes_dir


def _constant_env(roughness, value=0.7, rows=64):
    img = np.full((rows, 2 * rows, 3), value)
    coeffs = np.zeros((25, 3))
    coeffs[0] = value * np.sqrt(4 * np.pi)  # the constant's only coefficient: value / y_0^0
    return glossy_environment(img, roughness, coeffs)


@pytest.mark.parametrize("roughness", [0.3, 1.0])
def test_prefiltered_constant_probe_is_the_constant(roughness):
    """Each table row's kernel is divided by its own sum over the sphere, so a constant comes back as itself;
    the only error is the rounding of the FFT's sums of 2·10⁴ terms (≲ 1e-13 relative)."""
    pf = PrefilteredProbe(np.full((128, 256, 3), 0.7), roughness)
    np.testing.assert_allclose(pf.table, 0.7, rtol=1e-11)


def test_prefiltered_table_is_the_direct_sum_at_its_pixel_centres():
    """The FFT convolution against the direct sum of kernel × radiance × solid angle over the same pixels."""
    rng = np.random.default_rng(5)
    img = rng.random((32, 64, 3))
    pf = PrefilteredProbe(img, 0.8)  # 32 rows: no block averaging at this roughness
    assert pf.table.shape == img.shape
    D = latlong_directions(32, 64).reshape(-1, 3)
    w = np.repeat(latlong_row_solid_angle(32, 64), 64)
    pick = rng.integers(0, len(D), 12)
    K = reflection_lobe(D[pick] @ D.T, Material(0.8).alpha) * w
    want = (K @ img.reshape(-1, 3)) / K.sum(axis=1, keepdims=True)
    # the table's lookup at a pixel centre is that pixel; sums of 2048 terms of size ≤ 1 round at ~1e-13
    np.testing.assert_allclose(pf.lookup(D[pick]), want, rtol=1e-10)


@pytest.mark.parametrize("roughness", [0.4, 0.6, 1.0])
def test_white_furnace_open_point_seen_along_its_normal(roughness):
    """Under a constant probe an open point seen along n reflects F0 · E, E = 1/(1 + α²) the lobe's share above
    the plane.  The table is exact for a constant; the below-plane part, α²/(1 + α²) of the lobe (2.5 % at
    roughness 0.4, 50 % at 1), is a midpoint sum over 32-64 rows whose ramp is exact here (the plane lies on a
    row edge).  Measured: 1e-5 of E at 0.4, 1.6e-4 at 0.6, 3e-6 at 1; 1.5e-3 leaves ten times that, and a cut
    lost or doubled (≥ 2.5 % of E) fails."""
    env = _constant_env(roughness)
    a2 = Material(roughness).alpha ** 2
    n = np.array([[0.0, 0.0, 1.0], [0.6, 0.0, 0.8]])
    UL = unshadowed_incident(n, env.light, 5)
    f0 = np.ones((2, 3))
    for route in ("difference", "ratio"):
        spec = specular_environment(env, UL, UL, n, n, f0, 5, route)
        np.testing.assert_allclose(spec, 0.7 / (1 + a2), rtol=1.5e-3)


def test_horizon_cut_against_a_fine_direct_sum():
    """The coarse (32-row) cut against the hard step summed over the probe's own 128 rows, for tilted normals and
    reflections.  The gap is the coarse pixels' midpoint and ramp error, deterministic (measured: at most 0.85 %
    of the whole lobe's light over these views); float32 rounding moves it by ~1e-6 on any machine, so 1.5 %
    fails only a cut that is wrong (the wrong side of the plane, a lost ramp), not a machine."""
    rng = np.random.default_rng(3)
    img = np.asarray(resolve_probe(str(scenes_dir() / "probes" / "studio.exr"), n_bands=1).image)
    rows = img.shape[0]
    n = rng.normal(size=(20, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    v = rng.normal(size=(20, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    v *= np.sign(np.einsum("ij,ij->i", n, v))[:, None]
    r = 2 * np.einsum("ij,ij->i", n, v)[:, None] * n - v
    alpha = Material(0.7).alpha
    env = glossy_environment(img, 0.7, np.zeros((1, 3)))
    D = latlong_directions(rows, 2 * rows).reshape(-1, 3)
    K = reflection_lobe(r @ D.T, alpha) * np.repeat(latlong_row_solid_angle(rows, 2 * rows), 2 * rows)
    full = K @ img.reshape(-1, 3)
    fine = (K * ((n @ D.T) < 0)) @ img.reshape(-1, 3)
    got = horizon_cut(env.cut_probe, r, n, alpha)
    assert env.cut_probe.shape[0] == cut_rows(alpha, rows) == 32 and rows == 128
    gap = np.max(np.abs(got - fine) / full)
    assert gap < 0.015, gap


def test_unshadowed_incident_is_the_hemisphere_gram():
    """U(n) L from the Gaunt coefficients against the bake's exact hemisphere quadrature at n = +z, and turned."""
    rng = np.random.default_rng(1)
    L = rng.normal(size=(16, 3))
    got = unshadowed_incident(np.array([[0.0, 0.0, 1.0]]), L, 4)[0]
    # both are exact quadratures of degree-6 polynomials: they agree to the rounding of ~10³ products of O(1)
    np.testing.assert_allclose(got, hemisphere_gram(4) @ L, atol=1e-12 * np.abs(L).sum())
    # an open vertex's baked matrix is U exactly (the control variate): L_in − U L vanishes on an open sphere
    v, f = icosphere(1)
    k = len(v)
    mesh = Mesh(vertices=v, faces=f, normals=v.copy(), albedo=np.ones((k, 3)), vertex_node=np.zeros(k, np.int64),
                vertex_index=np.arange(k), node_names=["s"])
    tf = bake(mesh, n_bands=4, mode="glossy", samples=16, material=Material(0.5, 1.0))
    from prtbake.frames import sh_frame_matrix

    N = np.asarray(tf.normals, dtype=np.float64) @ sh_frame_matrix(tf.up).T
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        Li = relight_glossy(tf, L).incident
    # float32 matrices: 16 products of |M| ≤ 2π and |L| ~ 3, rounded at 6e-8 relative
    np.testing.assert_allclose(Li, unshadowed_incident(N, L, 4), atol=16 * 2 * np.pi * 3 * 6e-8 * 4)


def _open_sphere():
    v, f = icosphere(4)
    k = len(v)
    return Mesh(vertices=v, faces=f, normals=v.copy(), albedo=np.ones((k, 3)), vertex_node=np.zeros(k, np.int64),
                vertex_index=np.arange(k), node_names=["s"])


@pytest.mark.parametrize("roughness,turned", [(0.2, False), (0.4, True), (0.7, False), (1.0, False)])
def test_open_sphere_matches_the_truth_within_its_noise(roughness, turned):
    """An unoccluded sphere (metallic 1) under the studio probe: the prefiltered route is within the truth's own
    noise at each roughness tested, 0.2 to 1 (measured 0.000-0.025 against noise 0.06-0.09: the table's
    interpolation and the facets' self-shadowing in the truth), while the SH-only route, at 5 bands, is 5-13x
    the noise where the lobe is sharp (0.2, 0.4)."""
    mesh = _open_sphere()
    rs = RayScene(mesh.vertices, mesh.faces)
    cam = frame_mesh(mesh.vertices, up=mesh.up, width=40, height=30)
    lit = resolve_probe(str(scenes_dir() / "probes" / "studio.exr"), n_bands=5, up=mesh.up)
    R = rotation_matrix(40.0, 20.0, 0.0) if turned else None
    mat = Material(roughness, 1.0)
    tf = bake(mesh, n_bands=5, mode="glossy", samples=16, material=mat)
    gt = glossy_pixel_truth(rs, mesh.vertices, mesh.faces, mesh.normals, mesh.albedo, lit.image, cam, mat,
                            up=mesh.up, rotation=R, samples=256, seed=2)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        relit = relight_glossy(tf, lit.coeffs, R)
    env = glossy_environment(lit.image, roughness, lit.coeffs, R)
    noise = gt.relative_noise
    for route in ("ratio", "difference"):
        err = relative_rmse(render_glossy(rs, tf, relit, cam, env=env, route=route), gt)
        assert err < noise, (route, err, noise)
    sh_err = relative_rmse(render_glossy(rs, tf, relit, cam), gt)
    if roughness <= 0.4:
        assert sh_err > 2 * noise, (sh_err, noise)


def test_cli_render_glossy_routes(tmp_path, capsys):
    """render --glossy-route: the prefiltered routes by default, the SH-only one on request, and the SH-only one
    (with a note) for an analytic light, which has no image to prefilter; a bad route is a one-line error."""
    import trimesh

    from prtbake.cli import main
    from prtbake.io.exr import read_exr

    mesh = trimesh.creation.icosphere(subdivisions=2)
    obj = tmp_path / "s.obj"
    mesh.export(obj)
    tf = tmp_path / "g.npz"
    assert main(["bake", str(obj), "-o", str(tf), "--mode", "glossy", "--roughness", "0.4", "--metallic", "1",
                 "--bands", "4", "--samples", "16", "--quiet"]) == 0
    probe = str(scenes_dir() / "probes" / "studio.exr")
    imgs = {}
    for route in ("ratio", "difference", "sh"):
        out = tmp_path / f"{route}.exr"
        assert main(["render", str(tf), "--probe", probe, "-o", str(out), "--size", "24x18", "--background", "black",
                     "--glossy-route", route]) == 0
        imgs[route] = read_exr(out).rgb
    capsys.readouterr()
    # an open sphere: the two prefiltered forms agree (M = U at every vertex, up to float32 M: ~1e-6 of S, far
    # inside 1e-3), and the SH-only route, at 4 bands with a 0.4 lobe, does not
    np.testing.assert_allclose(imgs["ratio"], imgs["difference"], rtol=1e-3, atol=1e-4)
    assert np.abs(imgs["ratio"] - imgs["sh"]).max() > 0.05 * np.abs(imgs["sh"]).max()
    out = tmp_path / "sky.exr"
    assert main(["render", str(tf), "--probe", "sun-sky", "-o", str(out), "--size", "24x18"]) == 0
    assert "no probe image to prefilter" in capsys.readouterr().err
    bad = tmp_path / "bad.exr"
    with pytest.raises(SystemExit):
        main(["render", str(tf), "--probe", probe, "-o", str(bad), "--glossy-route", "nope"])
    assert not bad.exists()


def test_table_heights_fit_any_probe():
    """Whole blocks of the probe's rows, never coarser than asked: 512 rows at α = 0.16 give 128, 500 rows give
    250 (blocks of 2: 125 would be coarser), a prime 509 rows stay 509, and a small probe is used whole."""
    assert table_height(0.16, 512) == 128 and table_height(0.16, 500) == 250 and table_height(0.16, 509) == 509
    assert table_height(0.16, 64) == 64 and cut_rows(0.16, 512) == 64 and cut_rows(1.0, 512) == 32
    assert cut_rows(1.0, 96) == 32 and cut_rows(1.0, 16) == 16
    pf = PrefilteredProbe(np.full((50, 100, 3), 0.25), 1.0)  # 32 rows wanted, 25 too coarse: all 50
    assert pf.table.shape == (50, 100, 3)
    np.testing.assert_allclose(pf.table, 0.25, rtol=1e-11)
