"""Scene files, the probe/light specs they and the CLI share, and the procedural assets."""

import numpy as np
import pytest

from prtbake import lighting, procedural
from prtbake.errors import PrtbakeError
from prtbake.scenes import (DEFAULTS, analytic_light, list_scenes, load_lighting, load_scene, parse_light_spec,
                            resolve_probe, scene_camera, scenes_dir, tomllib)

SCENES = list_scenes()
#: ≤ 2 MB for everything in scenes/ (the issue asks for a small folder).
SCENES_MAX_BYTES = 2_000_000
#: PLY stores float32 positions and normals: ~1e-7 of the unit-sized meshes.
PLY_F32_TOL = 1e-6
#: vertex colours are 8-bit sRGB: a step is ≤ 1/255 in sRGB, ≤ 0.4 % in linear for mid greys.
PLY_COLOUR_TOL = 4e-3


def _write(tmp_path, text, name="s.toml", mesh=True):
    (tmp_path / "m.ply").write_bytes((scenes_dir() / "meshes" / "box_room.ply").read_bytes()) if mesh else None
    p = tmp_path / name
    p.write_text(text)
    return p


def test_bundled_scenes_load_and_are_small():
    assert {p.stem for p in SCENES} >= {"sphere", "rock", "room", "knot"}
    for p in SCENES:
        s = load_scene(p)
        assert s.mesh.is_file() and s.rotations and len(s.view_names()) == len(set(s.view_names()))
    total = sum(f.stat().st_size for f in scenes_dir().rglob("*") if f.is_file())
    assert total < SCENES_MAX_BYTES


def _flatten(d, prefix=""):
    for k, v in d.items():
        if isinstance(v, dict):
            yield from _flatten(v, f"{prefix}{k}.")
        else:
            yield f"{prefix}{k}", v


@pytest.mark.parametrize("path", SCENES, ids=[p.stem for p in SCENES])
def test_scene_files_declare_only_what_differs_from_the_defaults(path):
    raw = tomllib.loads(path.read_text())
    defaults = dict(_flatten(DEFAULTS))
    for key, value in _flatten(raw):
        assert key in defaults, key
        d = defaults[key]
        same = (value == d) or (isinstance(d, list) and isinstance(value, list)
                                and np.shape(value) == np.shape(d) and np.allclose(value, d))
        assert not same, f"{path.name}: {key} = {value!r} is the default"


def test_defaults_fill_in_and_paths_are_relative_to_the_file(tmp_path):
    s = load_scene(_write(tmp_path, 'mesh = "m.ply"\n[probe]\nanalytic = "constant"\n'))
    assert s.mesh == (tmp_path / "m.ply").resolve()
    assert s.bake == DEFAULTS["bake"] and s.camera["size"] == [160, 120] and s.up == "y"
    assert s.rotations == [[0.0, 0.0, 0.0]] and s.view_names() == ["rot0"]
    s = load_scene(_write(tmp_path, 'mesh = "m.ply"\nrotations = [[30, 0, 0], [0, -12.5, 0]]\n'
                                    '[probe]\nprocedural = "sky"\n'))
    assert s.view_names() == ["yaw30", "pitch-12p5"]


@pytest.mark.parametrize("text, match", [
    ('mesh = "m.ply"\ncolour = 1\n[probe]\nanalytic="constant"', "colour: unknown key"),
    ('mesh = "m.ply"\n[bake]\nbandz = 3\n[probe]\nanalytic="constant"', r"bake\.bandz: unknown key"),
    ('mesh = "m.ply"\n[bake]\nbands = 0\n[probe]\nanalytic="constant"', r"bake\.bands: must be >= 1"),
    ('mesh = "m.ply"\n[bake]\nbands = 2.5\n[probe]\nanalytic="constant"', r"bake\.bands: must be an integer"),
    ('mesh = "m.ply"\n[bake]\nmode = "mirror"\n[probe]\nanalytic="constant"', r"bake\.mode: must be one of"),
    ('mesh = "m.ply"\n[bake]\nmode = "glossy"\n[probe]\nanalytic="constant"', r"bake\.roughness: is required"),
    ('mesh = "m.ply"\n[bake]\nroughness = 0.5\n[probe]\nanalytic="constant"', r"bake\.roughness: needs mode"),
    ('mesh = "m.ply"\n[bake]\nbounces = 2\n[probe]\nanalytic="constant"', "needs mode = 'interreflected'"),
    ('mesh = "m.ply"\n[probe]\nanalytic="constant"\nprocedural="sky"', "exactly one of"),
    ('mesh = "m.ply"', "exactly one of"),
    ('[probe]\nanalytic="constant"', "mesh: is required"),
    ('mesh = "m.ply"\nup = "x"\n[probe]\nanalytic="constant"', "up: must be one of"),
    ('mesh = "m.ply"\nalbedo = [2, 0, 0]\n[probe]\nanalytic="constant"', "albedo: must be in"),
    ('mesh = "m.ply"\nrotations = [[1, 2]]\n[probe]\nanalytic="constant"', r"rotations\[0\]: must be a list of 3"),
    ('mesh = "m.ply"\n[camera]\nfov = 200\n[probe]\nanalytic="constant"', r"camera\.fov: must be < 179"),
    ('mesh = "m.ply"\n[camera]\nsize = [0, 10]\n[probe]\nanalytic="constant"', r"camera\.size: must be >= 1"),
    ('mesh = "m.ply"\nbake = 3\n[probe]\nanalytic="constant"', r"bake: must be a table"),
    ('mesh = "m.ply"\n[probe\n', "invalid TOML"),
])
def test_bad_scene_files_name_the_file_and_key(tmp_path, text, match):
    p = _write(tmp_path, text)
    with pytest.raises(PrtbakeError, match=match) as e:
        load_scene(p)
    assert str(p) in str(e.value)


def test_missing_files_are_reported(tmp_path):
    with pytest.raises(FileNotFoundError, match="no such scene"):
        load_scene(tmp_path / "none.toml")
    with pytest.raises(FileNotFoundError, match="mesh file not found"):
        load_scene(_write(tmp_path, 'mesh = "gone.ply"\n[probe]\nanalytic="constant"', mesh=False))
    with pytest.raises(FileNotFoundError, match="probe file not found"):
        load_scene(_write(tmp_path, 'mesh = "m.ply"\n[probe]\nfile="gone.exr"'))


# ----------------------------------------------------------------------------
# light specs
# ----------------------------------------------------------------------------
def test_light_spec_parsing():
    assert parse_light_spec("studio") == ("studio", {})
    assert parse_light_spec("cone:elev=30:az=90:angle=15:rgb=1,2,3") == (
        "cone", {"elev": 30.0, "az": 90.0, "angle": 15.0, "rgb": [1.0, 2.0, 3.0]})
    for bad, match in (("laser", "unknown analytic light"), ("studio:rgb=1", "unknown key"),
                       ("directional:dir=0,1", "3 comma-separated"), ("constant:rgb", "key=value"),
                       ("directional:dir=0,1,0:elev=3", "either dir or elev"),
                       ("constant:rgb=1:rgb=2", "given twice")):
        with pytest.raises(ValueError, match=match):
            parse_light_spec(bad)


def test_analytic_lights_are_prtbake_lighting_in_the_sh_frame():
    n = 4
    assert np.allclose(analytic_light("constant:rgb=2", n), lighting.constant_light(2.0, n))
    # dir is a world direction: world +Y is the SH pole for up = y, world +Z for up = z
    up_y = analytic_light("directional:dir=0,1,0", n, up="y")
    assert np.allclose(up_y, lighting.directional_light([0, 0, 1], 1.0, n))
    assert np.allclose(analytic_light("directional:dir=0,0,3", n, up="z"), up_y)
    # elev/az are SH-frame angles: elevation 0, azimuth 90° is +y_sh
    assert np.allclose(analytic_light("cone:elev=0:az=90:angle=20", n),
                       lighting.cone_light([0, 1, 0], np.radians(20), 1.0, n))
    assert np.allclose(analytic_light("sun-sky", n), lighting.sun_and_sky(lighting.DEFAULT_SUN, n))
    assert np.allclose(analytic_light("sun-sky:sun_angle=2:ground_rgb=0.1", n),
                       lighting.sun_and_sky(lighting.DEFAULT_SUN, n, sun_half_angle=np.radians(2),
                                            ground_rgb=(0.1, 0.1, 0.1)))
    assert np.allclose(analytic_light("studio", n), lighting.studio_light(n))


def test_resolve_probe_file_procedural_and_analytic(tmp_path):
    f = scenes_dir() / "probes" / "sky.exr"
    a = resolve_probe(str(f), n_bands=3)
    b = resolve_probe("procedural:sky", n_bands=3)
    # the bundled EXR is the procedural image in half precision (3 significant digits)
    assert np.allclose(a.coeffs, b.coeffs, rtol=2e-3, atol=2e-3 * np.abs(b.coeffs).max())
    assert np.allclose(b.coeffs, lighting.project_probe(procedural.sky_probe(128), 3))
    c = resolve_probe("sun-sky", n_bands=3)
    assert c.image is None and np.allclose(c.coeffs, lighting.sun_and_sky(lighting.DEFAULT_SUN, 3))
    with pytest.raises(FileNotFoundError, match="probe file not found"):
        resolve_probe(str(tmp_path / "none.exr"), n_bands=3)
    with pytest.raises(ValueError, match="neither an existing file nor an analytic light"):
        resolve_probe("moonlight", n_bands=3)
    with pytest.raises(ValueError, match="unknown NAME"):
        resolve_probe("procedural:beach", n_bands=3)


def test_angular_probe_resamples_to_the_same_lighting(tmp_path):
    """An angular map of a smooth sky gives the lat-long image's coefficients and background."""
    from prtbake.render import latlong_lookup

    dirs, _ = lighting.probe_directions(256, 256, "angular")
    lat = lighting.procedural_sky(128, 256, sun_rgb=(0.0, 0.0, 0.0))  # no sub-pixel sun: smooth
    ang = latlong_lookup(lat, dirs).astype(np.float32)
    lighting.write_probe(tmp_path / "ang.exr", ang, dtype="float")
    a = resolve_probe(str(tmp_path / "ang.exr"), n_bands=3)
    b = lighting.project_probe(lat, 3)
    assert a.image.shape == (256, 512, 3)
    # two resamplings of a gradient with a kink at the horizon: ~1e-3 of the coefficients
    assert np.abs(a.coeffs - b).max() < 5e-3 * np.abs(b).max()
    # the resampled lat-long image agrees with the original away from the angular map's rim (behind)
    d2, _ = lighting.probe_directions(256, 512, "latlong")
    front = d2[..., 0] < 0.5
    assert np.median(np.abs(a.image - latlong_lookup(lat, d2, interpolation="nearest"))[front]) < 1e-3


def test_scene_lighting_and_camera_for_every_scene():
    for p in SCENES:
        s = load_scene(p)
        L = load_lighting(s, 3)
        assert L.coeffs.shape == (9, 3) and np.isfinite(L.coeffs).all()
        assert (L.image is None) == (s.probe["analytic"] is not None)
        cam = scene_camera(s, np.array([[0, 0, 0], [1, 1, 1.0]]))
        assert (cam.width, cam.height) == tuple(s.camera["size"])


# ----------------------------------------------------------------------------
# procedural assets
# ----------------------------------------------------------------------------
def test_procedural_meshes_are_deterministic_and_well_formed():
    for name, (fn, kw) in procedural.MESHES.items():
        a, b = fn(**kw), fn(**kw)
        for k in a:
            assert np.array_equal(a[k], b[k]), (name, k)
        v, f, n = a["vertices"], a["faces"], a["normals"]
        assert np.allclose(np.linalg.norm(n, axis=1), 1)
        tri = v[f]
        fn_ = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        assert (np.linalg.norm(fn_, axis=1) > 0).all(), name  # no degenerate faces
        # counter-clockwise winding agrees with the vertex normals (front faces face out)
        assert (np.einsum("ij,ij->i", fn_, n[f].sum(axis=1)) > 0).all(), name
        assert ((a["albedo"] >= 0) & (a["albedo"] <= 1)).all()


def test_bundled_assets_are_what_the_code_makes(tmp_path):
    """scenes/ holds exactly what `python -m prtbake.procedural` writes (regenerated here)."""
    from prtbake.mesh import load_mesh

    assert procedural.main([str(tmp_path), "--quiet"]) == 0
    for name, (fn, kw) in procedural.MESHES.items():
        bundled = load_mesh(scenes_dir() / "meshes" / f"{name}.ply")
        fresh = load_mesh(tmp_path / "meshes" / f"{name}.ply")
        ref = fn(**kw)
        assert np.array_equal(bundled.faces, fresh.faces) and np.array_equal(bundled.faces, ref["faces"])
        assert np.abs(bundled.vertices - fresh.vertices).max() < PLY_F32_TOL
        assert np.abs(bundled.vertices - ref["vertices"]).max() < PLY_F32_TOL
        assert np.abs(bundled.normals - ref["normals"]).max() < PLY_F32_TOL
        assert np.abs(bundled.albedo - ref["albedo"]).max() < PLY_COLOUR_TOL
    for name, fn in procedural.PROBES.items():
        bundled = lighting.load_probe(scenes_dir() / "probes" / f"{name}.exr")
        assert np.array_equal(bundled, lighting.load_probe(tmp_path / "probes" / f"{name}.exr"))
        assert np.allclose(bundled, fn(128), rtol=1e-3, atol=1e-4)  # half precision
