"""Compact lights out of SH: finding them, the split decision, relighting them, and the failure regimes.

The relighting is checked against ground truths that share no code with
it: the per-vertex Monte Carlo of :mod:`prtbake.groundtruth` on the probe's
own pixels, and the next-event estimator :func:`prtbake.sunlight.compact_truth`
on the light's disk.  Visibility is ray traced (:class:`RayVisibility`) so
that the relighting is tested apart from any map resolution; the regime of
a sun smaller than one map cell uses maps traced here cell by cell.
"""

import json
import math

import numpy as np
import pytest

from prtbake import sh
from prtbake.bake import bake, ray_origin_dirs
from prtbake.cli import main
from prtbake.frames import to_sh_frame
from prtbake.groundtruth import ground_truth_radiance
from prtbake.lighting import (Lighting, analytic_light, procedural_sky, procedural_studio, project_probe,
                              sun_and_sky)
from prtbake.lighting.compact import (COMPACT_MAX_RADIUS, LightSplit, compact_light_coeffs, find_compact_lights,
                                      split_lighting)
from prtbake.mesh import Mesh
from prtbake.procedural import sphere_on_plane
from prtbake.raycast import RayScene
from prtbake.relight import relight, rotation_matrix
from prtbake.sunlight import (RayVisibility, SplitRelighter, compact_truth, cone_directions, direct_transfer,
                              disk_above_horizon, disk_cosine, relight_split, traced_maps)
from prtbake.transfer import load_transfer, save_transfer

#: The spiral quadrature of a function with a kink (max(0, cos) across the disk) converges about as
#: 1/n^(3/4); at 40 000 points that is ~4e-4 of the function's unit scale.
DISK_QUADRATURE_TOL = 1e-3
#: Lat-long pixels of a 128-row probe are 1.41° tall: a centroid is within one pixel of the light.
PIXEL_128 = math.pi / 128
#: A uniform cap is drawn into the lat-long image by sub-sampled coverage (at least 32 samples across
#: its radius, ``procedural_sky``): its flux is right to ~1/32² of the cap, 0.1 %; 0.5 % leaves room
#: for the ring of background the search subtracts.
FLUX_RTOL = 5e-3
#: The per-vertex ground truth's samples here: its relative noise is 2-3 % (measured with two seeds
#: in each test and taken out of the errors in quadrature).
TRUTH_SAMPLES = 1024
#: The issue's target: the split's error against the truth at most a quarter of SH's at the same bands.
QUARTER = 0.25


def _unit(v):
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


@pytest.fixture(scope="module")
def scene():
    """A unit sphere on a floor (451 vertices), shadowed, 6 bands; with its rays."""
    m = sphere_on_plane(2, 16)
    mesh = Mesh.from_arrays(m["vertices"], m["faces"], normals=m["normals"], albedo=0.8, up="y")
    tf = bake(mesh, n_bands=6, samples=256, seed=0, workers=1)
    rs = RayScene(tf.vertices, tf.faces)
    od = ray_origin_dirs(mesh)
    return tf, rs, od, RayVisibility(rs, tf.vertices, od, up="y")


def _lighting(img, n=6):
    return Lighting(project_probe(img, n, up="y"), img, "y", "test probe")


def _truth(scene, img, seed):
    tf, rs, od, _ = scene
    return ground_truth_radiance(rs, tf.vertices, tf.normals, tf.albedo.astype(np.float64), img, up="y",
                                 samples=TRUTH_SAMPLES, rng=seed, origin_dirs=od)


def _errors(scene, img):
    """(split error, SH error, split radiance, SH radiance, message), the truth's noise taken out."""
    tf, _, _, vis = scene
    lit = _lighting(img)
    rad, msg = relight_split(tf, lit, visibility=vis)
    shr = relight(tf.transfer, lit.coeffs)
    a, b = _truth(scene, img, 3), _truth(scene, img, 4)
    ms = float(np.mean(a ** 2))
    noise2 = float(np.mean((a - b) ** 2)) / 2  # the variance of one truth

    def err(x):
        return math.sqrt(max(float(np.mean((x - a) ** 2)) - noise2, 0.0) / ms)

    return err(rad), err(shr), rad, shr, msg


def _box(elev, az, half, rgb):
    return ((az, elev), half, rgb)


# ----------------------------------------------------------------------------
# the pieces
# ----------------------------------------------------------------------------
@pytest.mark.parametrize("radius", [0.05, 0.3, 0.6])
def test_disk_cosine_is_the_disk_irradiance_over_E(radius):
    d = cone_directions([0, 0, 1], radius, 40000)
    omega = 2 * math.pi * (1 - math.cos(radius))
    for beta in np.linspace(0, math.pi, 19):
        n = np.array([math.sin(beta), 0.0, math.cos(beta)])
        quad = np.maximum(d @ n, 0.0).mean() * omega / (math.pi * math.sin(radius) ** 2)
        assert disk_cosine(np.array([math.cos(beta)]), radius)[0] == pytest.approx(quad, abs=DISK_QUADRATURE_TOL)
        above = (d @ n > 0).mean()
        # the flat-disk chord is exact as the radius → 0; at 0.6 rad the cap's curvature moves it by ~1 %
        assert disk_above_horizon(np.array([math.cos(beta)]), radius)[0] == pytest.approx(above, abs=0.02)


def test_point_light_disk_cosine_is_the_clamped_cosine():
    c = np.linspace(-1, 1, 9)
    assert np.array_equal(disk_cosine(c, 0.0), np.maximum(c, 0.0))


def test_compact_light_coeffs_is_its_cap_projection():
    # the cone spec's direction is in the world frame; the light is in the SH frame
    s = to_sh_frame(_unit([0.3, 0.9, -0.2]), "z")
    li = find_compact_lights(Lighting(analytic_light("cone:dir=0.3,0.9,-0.2:angle=12:rgb=2", 4, "z"), None, "z",
                                      "cone:dir=0.3,0.9,-0.2:angle=12:rgb=2")).lights[0]
    assert np.allclose(li.direction, s)
    assert li.irradiance == pytest.approx(np.full(3, math.pi * 2 * math.sin(math.radians(12)) ** 2))
    got = compact_light_coeffs(li, 4)
    # cone_light is radiance rgb inside the cap: the same function, two closed forms
    assert np.allclose(got, analytic_light("cone:dir=0.3,0.9,-0.2:angle=12:rgb=2", 4, "z"), atol=1e-12)


def test_analytic_lights_map_onto_the_split_exactly():
    # sun-sky: the sun's exact direction, radius and E = π sun_rgb; the residual is the sky alone
    spec = "sun-sky:elev=40:az=30:sun_rgb=3,2,1"
    cand = find_compact_lights(Lighting(analytic_light(spec, 6, "y"), None, "y", spec))
    (sun,) = cand.lights
    e, a = math.radians(40), math.radians(30)
    assert np.allclose(sun.direction, [math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])
    assert sun.radius == pytest.approx(math.radians(0.2665))
    assert np.allclose(sun.irradiance, math.pi * np.array([3.0, 2.0, 1.0]))
    sky_only = sun_and_sky(sun.direction, 6, sun_rgb=(0.0, 0.0, 0.0))
    assert np.allclose(cand.full - cand.parts[0], sky_only, atol=1e-12)
    # directional: a point light, E = π rgb, its SH part the whole light
    d = find_compact_lights(Lighting(analytic_light("directional:elev=90:rgb=2", 4, "y"), None, "y",
                                     "directional:elev=90:rgb=2"))
    assert d.lights[0].radius == 0.0 and np.allclose(d.lights[0].irradiance, 2 * math.pi)
    assert np.allclose(d.full - d.parts[0], 0.0)


def test_image_sun_is_found_with_its_flux():
    sun = _unit([-0.4, 0.5, 0.6])
    img = procedural_sky(128, 256, sun_direction=sun)
    (li,) = find_compact_lights(_lighting(img)).lights
    assert math.acos(min(1.0, float(li.direction @ sun))) < PIXEL_128
    assert li.irradiance == pytest.approx(math.pi * np.array([3.0, 2.8, 2.5]), rel=FLUX_RTOL)
    # sub-pixel: the radius is the cap of its pixels, never more than two pixels
    assert li.radius < 2 * PIXEL_128


# ----------------------------------------------------------------------------
# the failure regimes
# ----------------------------------------------------------------------------
@pytest.mark.parametrize("name, sun", [("zenith", (0.0, 0.0, 1.0)), ("horizon", (1.0, 0.0, 0.03))])
def test_sun_at_zenith_and_horizon(scene, name, sun):
    img = procedural_sky(128, 256, sun_direction=sun)
    e_split, e_sh, rad, shr, msg = _errors(scene, img)
    assert msg.startswith("light split: 1 compact light")
    assert e_split <= QUARTER * e_sh
    assert (rad >= 0).all()


def test_sun_exactly_on_the_horizon_matches_next_event_truth(scene):
    # half the disk below the floor's horizon: the disk cosine and the upper-part visibility
    tf, rs, od, vis = scene
    spec = "sun-sky:elev=0:az=60:sun_angle=2"
    cand = find_compact_lights(Lighting(analytic_light(spec, 6, "y"), None, "y", spec))
    split = cand.split_all()
    got = SplitRelighter(tf.transfer, tf.normals, tf.albedo, split, vis, up="y").compact_radiance()
    a = compact_truth(rs, tf.vertices, tf.normals, tf.albedo, cand.lights, up="y", samples=256, rng=1,
                      origin_dirs=od)
    b = compact_truth(rs, tf.vertices, tf.normals, tf.albedo, cand.lights, up="y", samples=256, rng=2,
                      origin_dirs=od)
    noise = math.sqrt(float(np.mean((a - b) ** 2)) / 2)
    # the separable ⟨cos⁺⟩⟨V⟩ and the 64-ray spiral: a few % of the (grazing, small) radiance
    assert math.sqrt(float(np.mean((got - a) ** 2))) <= 3 * noise + 0.05 * math.sqrt(float(np.mean(a ** 2)))


def test_two_suns(scene):
    img = procedural_studio(128, 256, softboxes=[_box(40, 30, 0.5, (2, 2, 2)), _box(60, 200, 1.0, (1.5, 1.2, 1))],
                            background_rgb=(0.2, 0.2, 0.2))
    cand = find_compact_lights(_lighting(img))
    assert len(cand.lights) == 2
    e_split, e_sh, rad, shr, msg = _errors(scene, img)
    assert msg.startswith("light split: 2 compact light(s)")
    assert e_split <= QUARTER * e_sh
    assert (shr < 0).any() and (rad >= 0).all()  # SH rings, the split does not


def test_softbox_at_the_edge_of_compact(scene):
    inside = procedural_studio(128, 256, softboxes=[_box(45, 30, 18, (2, 2, 2))], background_rgb=(0.05,) * 3)
    outside = procedural_studio(128, 256, softboxes=[_box(45, 30, 23, (2, 2, 2))], background_rgb=(0.05,) * 3)
    (box,) = find_compact_lights(_lighting(inside)).lights
    # a resolved disk: its radius to about a pixel
    assert box.radius == pytest.approx(math.radians(18), abs=PIXEL_128)
    assert box.radius <= COMPACT_MAX_RADIUS
    cand = find_compact_lights(_lighting(outside))
    assert cand.lights == () and "not compact" in cand.notes[0]
    e_split, e_sh, rad, shr, msg = _errors(scene, inside)
    # kept in SH the 18° box rings: the split removes the negative radiance and does not add error
    assert (shr < 0).any() and (rad >= 0).all()
    assert e_split <= e_sh


def test_probe_without_compact_light_stays_pure_sh(scene):
    tf, _, _, vis = scene
    img = procedural_sky(128, 256, sun_rgb=(0.0, 0.0, 0.0))
    lit = _lighting(img)
    rad, msg = relight_split(tf, lit, visibility=vis)
    assert msg == "light stays pure SH: no compact light in it"
    assert np.array_equal(rad, np.asarray(relight(tf.transfer, lit.coeffs), dtype=np.float64))
    const = Lighting(analytic_light("constant:rgb=1", 6, "y"), None, "y", "constant:rgb=1")
    assert split_lighting(const, tf.transfer).lights == ()


def _traced_maps(scene, res):
    tf, rs, od, _ = scene
    return traced_maps(rs, tf.vertices, od, res, up="y")


def test_sun_smaller_than_one_map_cell(scene):
    tf, rs, od, vis = scene
    spec = "sun-sky:elev=40:az=30"
    cand = find_compact_lights(Lighting(analytic_light(spec, 6, "y"), None, "y", spec))
    split = cand.split_all()
    truth = compact_truth(rs, tf.vertices, tf.normals, tf.albedo, cand.lights, up="y", samples=64, rng=1,
                          origin_dirs=od)
    ms = math.sqrt(float(np.mean(truth ** 2)))
    errs = {}
    for res in (16, 64):
        maps = _traced_maps(scene, res)
        assert cand.lights[0].radius < 0.1 * math.sqrt(4 * math.pi) / res  # far below one cell
        got = SplitRelighter(tf.transfer, tf.normals, tf.albedo, split, maps, up="y").compact_radiance()
        top = np.argmax(tf.vertices[:, 1])  # the sphere's top sees the whole sky: V = 1 at any resolution
        # the truth's Monte Carlo over the disk: cos varies by ±α sin β ≈ 4e-3 across it, which 64
        # stratified samples average to well below 1e-3
        assert got[top] == pytest.approx(truth[top], rel=1e-3)
        # never more than the unshadowed disk
        sun = cand.lights[0]
        cos_sun = disk_cosine(to_sh_frame(tf.normals, "y") @ sun.direction, sun.radius)
        unshadowed = tf.albedo.astype(np.float64) / math.pi * cos_sun[:, None] * sun.irradiance
        # float32 transfer relights in float32: a few roundings of 2⁻²⁴ each, and n·s from float32
        # normals carries ~3·2⁻²⁴ absolute, times ρE/π ≤ 2.4: 1e-6 covers both
        assert (got <= unshadowed * (1 + 1e-6) + 1e-6).all()
        errs[res] = math.sqrt(float(np.mean((got - truth) ** 2))) / ms
    # the cell's bilinear filter blurs the shadow edge over a cell: finer maps, smaller error
    assert errs[64] < errs[16]
    ray = SplitRelighter(tf.transfer, tf.normals, tf.albedo, split, vis, up="y").compact_radiance()
    assert math.sqrt(float(np.mean((ray - truth) ** 2))) / ms < errs[64]


def test_rotation_turns_the_compact_light(scene):
    # relighting under R equals relighting the light placed at R s (and the residual turned)
    tf, _, _, vis = scene
    spec = "sun-sky:elev=40:az=30"
    cand = find_compact_lights(Lighting(analytic_light(spec, 6, "y"), None, "y", spec))
    split = cand.split_all()
    R = rotation_matrix(70, 10, 0)
    got = SplitRelighter(tf.transfer, tf.normals, tf.albedo, split, vis, up="y")(R)
    s = cand.lights[0]
    moved = type(s)(R @ s.direction, s.radius, s.irradiance)
    from prtbake.relight import rotate_light

    want = SplitRelighter(tf.transfer, tf.normals, tf.albedo,
                          LightSplit((moved,), rotate_light(split.residual, R), {}, ""), vis, up="y")()
    # the SH rotation of the residual is float64 (~1e-15); the compact part is the same arithmetic
    assert np.allclose(got, want, rtol=1e-9, atol=1e-12)


def test_direct_transfer_from_maps_matches_the_bake(scene):
    # the bounce part of interreflected transfer is T − direct_transfer: on shadowed transfer it must vanish
    tf = scene[0]
    Td = direct_transfer(_traced_maps(scene, 64), to_sh_frame(tf.normals, "y"), 6) * 0.8
    T = tf.transfer.astype(np.float64)
    # 4096 cells against 256 bake samples: the bake's own noise (~2 %) dominates; 4 % leaves room
    assert math.sqrt(float(np.mean((T - Td) ** 2)) / float(np.mean(T ** 2))) < 0.04


def test_open_vertex_direct_transfer_is_the_clamped_cosine():
    class Open:
        def lookup(self, direction, radius, samples=None):
            return np.ones(3)

    n = np.array([[0, 0, 1.0], _unit([1, 1, 0]), _unit([0.2, -0.5, 0.7])])
    got = direct_transfer(Open(), n, 4)
    want = sh.rotate_zonal(sh.clamped_cosine_zonal(4), n) / np.pi
    # the 1024-point spiral against the closed form: the kink at the horizon limits it to ~1e-3
    assert np.allclose(got, want, atol=3e-3)


# ----------------------------------------------------------------------------
# the commands
# ----------------------------------------------------------------------------
def test_relight_cli_splits_with_maps_and_not_without(scene, tmp_path, capsys):
    tf = scene[0]
    img_spec = "sun-sky:elev=40:az=30"
    with_maps = type(tf)(**{**tf.__dict__, "visibility": _traced_maps(scene, 32),
                            "meta": {**tf.meta, "visibility": _traced_maps(scene, 32).meta}})
    path = save_transfer(tmp_path / "t.npz", with_maps)
    assert load_transfer(path).visibility is not None
    out_split, out_sh = tmp_path / "split.npz", tmp_path / "sh.npz"
    assert main(["relight", str(path), "--probe", img_spec, "--rotate", "30", "-o", str(out_split)]) == 0
    err = capsys.readouterr().err
    assert "light split: 1 compact light" in err
    assert main(["relight", str(path), "--probe", img_spec, "--rotate", "30", "--no-split", "-o", str(out_sh)]) == 0
    a, b = np.load(out_split)["radiance"], np.load(out_sh)["radiance"]
    want = relight(tf.transfer, analytic_light(img_spec, 6, "y"), rotation_matrix(30))
    assert np.allclose(b, want, rtol=1e-5, atol=1e-6)  # float32 output of the SH product
    assert not np.allclose(a, b, atol=1e-2)  # the split relit something else: the crisp shadow
    assert json.loads(str(np.load(out_split)["meta"]))["notes"][0].startswith("light split")


def test_bake_with_probe_writes_the_lights(tmp_path):
    m = sphere_on_plane(1, 4)
    mesh_path = tmp_path / "m.ply"
    from prtbake.procedural import write_mesh_ply

    write_mesh_ply(mesh_path, m)
    out = tmp_path / "t.npz"
    assert main(["bake", str(mesh_path), "--bands", "4", "--samples", "64", "--probe",
                 "sun-sky:elev=50:az=10:sun_rgb=2", "--quiet", "-o", str(out)]) == 0
    meta = json.loads(str(np.load(out)["meta"]))
    (light,) = meta["lights"]
    assert sorted(light) == ["direction", "irradiance", "radius"]
    assert np.allclose(light["irradiance"], 2 * math.pi)
    assert light["radius"] == pytest.approx(math.radians(0.2665))
    assert meta["light_split"]["frame"] == "sh"


def test_viewer_gets_the_split_lights_and_residual(scene):
    import argparse

    from prtbake.commands.view import _split

    tf = scene[0]
    maps = _traced_maps(scene, 16)
    with_maps = type(tf)(**{**tf.__dict__, "visibility": maps, "meta": {**tf.meta, "visibility": maps.meta}})
    spec = "sun-sky:elev=40:az=30"
    lit = Lighting(analytic_light(spec, 6, "y"), None, "y", spec)
    lights, residual = _split(argparse.Namespace(no_split=False, window="none"), with_maps, lit)
    (sun,) = lights
    assert sun.radius == pytest.approx(math.radians(0.2665))
    assert np.allclose(residual, sun_and_sky(sun.direction, 6, sun_rgb=(0.0, 0.0, 0.0)), atol=1e-12)
    assert _split(argparse.Namespace(no_split=True, window="none"), with_maps, lit) == (None, None)
    assert _split(argparse.Namespace(no_split=False, window="none"), tf, lit) == (None, None)  # no maps


def test_regress_split_checks_the_split_against_the_truth(tmp_path, capsys):
    assert main(["regress", "--split", "--scene", "sphere", "--failures", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "sphere: light split: 1 compact light(s)" in out
    assert "ok   sphere__rot0: SH + sun vs per-pixel ground truth" in out
    assert main(["regress", "--split", "--update", "--scene", "sphere", "--golden", str(tmp_path)]) == 2
    assert "cannot --update" in capsys.readouterr().err
