"""Probe conventions: each against its source's own formula, and a bright patch in each.

The source formulas below are written from each source, not from
prtbake.lighting: Mitsuba 3 ``src/emitters/envmap.cpp`` (``uv_to_direction``,
``direction_to_uv``), OpenEXR ``src/lib/OpenEXR/ImfEnvmap.cpp``
(``LatLongMap::latLong``, ``direction``), pbrt-v2 ``InfiniteAreaLight::Le``
(``SphericalPhi``/``SphericalTheta``), Probulator's
``cartesianToLatLongTexcoord`` (quoting USC ICT's high-resolution probes
page), and Debevec's angular-map recipe ("rotate (0,0,−1) by φ = πρ about y,
then by θ = atan2(v, u) about −z").
"""

from __future__ import annotations

import http.client
import json
import math
import os
from pathlib import Path

import numpy as np
import OpenEXR
import pytest

from prtbake import lighting as L
from prtbake import sh
from prtbake.cli import main
from prtbake.errors import PrtbakeError
from prtbake.radiance import write_hdr
from prtbake.scenes import resolve_probe

DATA = Path(os.environ.get("PRTBAKE_DATA", Path(__file__).resolve().parents[1].parent / "shared" / "data"))
PROBES = DATA / "probes"

#: Pixel directions from two float64 evaluations of the same closed form
#: (sin/cos of the same angles, in another order): rounding only.
SAME_FORMULA = 1e-12
#: The bright patch must light the sphere's side facing it within this angle
#: (the issue's bound).  The error budget: the patch's pixel-grid centroid
#: (under 0.3° at 1.4° pixels) and the grid of sphere normals searched
#: (Fibonacci, 0.6° spacing at 10⁵ points).
PATCH_DEG = 2.0


# --- the sources' own formulas -----------------------------------------------------
def mitsuba_uv_to_direction(u, v):
    """Mitsuba 3 envmap: θ = π v, φ = 2π u, d = (sinφ sinθ, cosθ, −cosφ sinθ), y up."""
    th, ph = np.pi * v, 2 * np.pi * u
    return np.stack([np.sin(ph) * np.sin(th), np.cos(th), -np.cos(ph) * np.sin(th)], axis=-1)


def mitsuba_direction_to_uv(d):
    return np.mod(np.arctan2(d[..., 0], -d[..., 2]) / (2 * np.pi), 1.0), np.arccos(np.clip(d[..., 1], -1, 1)) / np.pi


def imf_direction(H, W, x, y):
    """OpenEXR LatLongMap::direction for data window (0, 0)-(W−1, H−1) at pixel position (x, y)."""
    lat = -np.pi * (y / (H - 1) - 0.5)
    lon = -2 * np.pi * (x / (W - 1) - 0.5)
    return np.stack([np.sin(lon) * np.cos(lat), np.sin(lat), np.cos(lon) * np.cos(lat)], axis=-1)


def pbrt_v2_direction(s, t):
    """pbrt-v2: s = φ/2π, t = θ/π, d = (sinθ cosφ, sinθ sinφ, cosθ), z up."""
    th, ph = np.pi * t, 2 * np.pi * s
    return np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], axis=-1)


def pbrt_v2_st(d):
    s = np.mod(np.arctan2(d[..., 1], d[..., 0]), 2 * np.pi) / (2 * np.pi)
    return s, np.arccos(np.clip(d[..., 2], -1, 1)) / np.pi


def debevec_direction_to_uv(d):
    """Probulator / USC ICT: u = (1 + atan2(x, −z)/π)/2, v = acos(y)/π, y up."""
    u = np.mod((1 + np.arctan2(d[..., 0], -d[..., 2]) / np.pi) / 2, 1.0)
    return u, np.arccos(np.clip(d[..., 1], -1, 1)) / np.pi


def debevec_uv_to_direction(u, v):
    """The inverse of :func:`debevec_direction_to_uv`: atan2(x, −z) = π(2u − 1), cos θ = y."""
    th, ph = np.pi * v, np.pi * (2 * u - 1)
    return np.stack([np.sin(th) * np.sin(ph), np.cos(th), -np.sin(th) * np.cos(ph)], axis=-1)


def debevec_angular_direction(u, v):
    """Rotate (0, 0, −1) by a = πρ about +y, then by θ = atan2(v, u) about −z (right-handed)."""
    rho = np.hypot(u, v)
    a, th = np.pi * rho, np.arctan2(v, u)
    d0 = np.stack([-np.sin(a), np.zeros_like(a), -np.cos(a)], axis=-1)   # Ry(a) (0, 0, −1)
    c, s = np.cos(th), np.sin(th)                                         # Rz(−θ): about −z by θ
    return np.stack([d0[..., 0] * c + d0[..., 1] * s, -d0[..., 0] * s + d0[..., 1] * c, d0[..., 2]], axis=-1)


def native_to_world(d, native_up, up):
    """The documented carry of a convention's own frame to the world: up to up, cyclically."""
    d = np.asarray(d, float)
    if native_up == up:
        return d
    if native_up == "y":  # (x, y, z) → (Y, Z, X)_world: X = z, Y = x, Z = y
        return np.stack([d[..., 2], d[..., 0], d[..., 1]], axis=-1)
    return np.stack([d[..., 1], d[..., 2], d[..., 0]], axis=-1)  # z up → y up: X = y, Y = z, Z = x


def world_to_native(d, native_up, up):
    d = np.asarray(d, float)
    if native_up == up:
        return d
    if native_up == "y":
        return np.stack([d[..., 1], d[..., 2], d[..., 0]], axis=-1)
    return np.stack([d[..., 2], d[..., 0], d[..., 1]], axis=-1)


def _centres(H, W):
    u = (np.arange(W) + 0.5) / W
    v = (np.arange(H) + 0.5) / H
    return np.meshgrid(u, v)


def _angle_deg(a, b):
    a = np.asarray(a, float) / np.linalg.norm(a, axis=-1, keepdims=True)
    b = np.asarray(b, float) / np.linalg.norm(b, axis=-1, keepdims=True)
    return np.degrees(np.arccos(np.clip(np.sum(a * b, axis=-1), -1, 1)))


# --- each convention against its source -------------------------------------------
@pytest.mark.parametrize("up", ["y", "z"])
def test_openexr_is_mitsuba_uv_to_direction(up):
    H, W = 16, 32
    ours, _ = L.probe_directions(H, W, up=up, frame="world", convention="openexr")
    u, v = _centres(H, W)
    np.testing.assert_allclose(ours, native_to_world(mitsuba_uv_to_direction(u, v), "y", up), atol=SAME_FORMULA)


def test_openexr_is_within_a_pixel_of_imfenvmap():
    """ImfEnvmap spaces pixel centres 2π/(W−1) with the first and last on the seam: at most half a
    pixel from the (c+½)/W centres in longitude and half a row in latitude."""
    H, W = 32, 64
    ours, _ = L.probe_directions(H, W, up="y", frame="world", convention="openexr")
    x, y = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
    ang = np.radians(_angle_deg(ours, imf_direction(H, W, x, y)))
    bound = np.pi / W + np.pi / (2 * H)  # half a pixel each way, as angles
    assert ang.max() <= bound * (1 + 1e-9)
    assert ang.max() > 0.9 * np.pi / (2 * H)  # they do differ: the top row sits on the pole in ImfEnvmap


@pytest.mark.parametrize("up", ["y", "z"])
def test_pbrt_v2_is_its_infinite_light_lookup(up):
    H, W = 16, 32
    ours, _ = L.probe_directions(H, W, up=up, frame="world", convention="pbrt-v2")
    s, t = pbrt_v2_st(world_to_native(ours, "z", up))
    u, v = _centres(H, W)
    np.testing.assert_allclose(s, u, atol=SAME_FORMULA)
    np.testing.assert_allclose(t, v, atol=SAME_FORMULA)


@pytest.mark.parametrize("up", ["y", "z"])
def test_debevec_latlong_is_probulators_lookup(up):
    H, W = 16, 32
    ours, _ = L.probe_directions(H, W, up=up, frame="world", convention="debevec-latlong")
    uu, vv = debevec_direction_to_uv(world_to_native(ours, "y", up))
    u, v = _centres(H, W)
    np.testing.assert_allclose(uu, u, atol=SAME_FORMULA)
    np.testing.assert_allclose(vv, v, atol=SAME_FORMULA)
    # and it is openexr turned 180° about up: the same pixel column half a width away
    exr, _ = L.probe_directions(H, W, up=up, frame="world", convention="openexr")
    np.testing.assert_allclose(ours, np.roll(exr, W // 2, axis=1), atol=SAME_FORMULA)


@pytest.mark.parametrize("up", ["y", "z"])
def test_angular_is_debevecs_rotation_recipe(up):
    N = 32
    ours, w = L.probe_directions(N, N, up=up, frame="world", convention="angular")
    u = 2 * (np.arange(N) + 0.5) / N - 1
    uu, vv = np.meshgrid(u, -u)
    inside = w > 0
    ref = native_to_world(debevec_angular_direction(uu, vv), "y", up)
    np.testing.assert_allclose(ours[inside], ref[inside], atol=SAME_FORMULA)


@pytest.mark.parametrize("convention", ["openexr", "pbrt-v2", "debevec-latlong"])
def test_to_internal_layout_puts_each_pixel_where_it_looks(convention):
    """Internal pixel (r, c) holds the file pixel that looks where internal (r, c) does."""
    H, W = 8, 16
    idx = np.tile(np.arange(W, dtype=np.float64), (H, 1))
    moved = L.to_internal_layout(idx, convention).astype(int)
    file_dirs, _ = L.probe_directions(H, W, convention=convention)
    internal, _ = L.probe_directions(H, W)
    rows = np.arange(H)[:, None]
    np.testing.assert_allclose(file_dirs[rows, moved], internal, atol=SAME_FORMULA)
    np.testing.assert_array_equal(L.from_internal_layout(L.to_internal_layout(idx, convention), convention), idx)


def test_convention_arguments_are_checked():
    with pytest.raises(ValueError, match="convention must be one of"):
        L.project_probe(np.ones((4, 8, 3)), 2, convention="blender")
    with pytest.raises(ValueError, match="does not fit convention"):
        L.project_probe(np.ones((4, 4, 3)), 2, layout="latlong", convention="angular")
    with pytest.raises(ValueError, match="2:1"):
        L.to_internal_layout(np.ones((4, 6, 3)), "openexr")
    # an image in a convention projects like its internal-layout permutation
    img = np.random.default_rng(5).uniform(size=(8, 16, 3))
    for conv in ("openexr", "debevec-latlong", "pbrt-v2"):
        np.testing.assert_allclose(L.project_probe(img, 4, convention=conv),
                                   L.project_probe(L.to_internal_layout(img, conv), 4), atol=1e-13)


# --- a bright patch in each convention lights the sphere's side facing it ------------
def _patch_image(convention, d_native, H, radius_deg=4.0, value=100.0):
    """A black probe but for a cap about d_native, painted with the source's own pixel → direction map."""
    if convention == "angular":
        u = 2 * (np.arange(H) + 0.5) / H - 1
        uu, vv = np.meshgrid(u, -u)
        dirs = debevec_angular_direction(uu, vv)
        outside = np.hypot(uu, vv) >= 1
    else:
        u, v = _centres(H, 2 * H)
        dirs = {"openexr": mitsuba_uv_to_direction, "pbrt-v2": pbrt_v2_direction,
                "debevec-latlong": debevec_uv_to_direction}[convention](u, v)
        outside = np.zeros(u.shape, bool)
    img = np.zeros(dirs.shape[:2] + (3,), np.float32)
    img[(_angle_deg(dirs, d_native) < radius_deg) & ~outside] = value
    return img


def _write_patch_file(tmp_path, convention, img):
    """openexr and angular as an EXR with no attribute (the defaults apply); the others as .hdr."""
    if convention in ("openexr", "angular"):
        p = tmp_path / f"{convention}.exr"
        OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
                     {c: np.ascontiguousarray(img[..., k]) for k, c in enumerate("RGB")}).write(str(p))
        return p, None
    p = tmp_path / f"{convention}.hdr"
    write_hdr(p, img)
    return p, convention


def _fibonacci(n):
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    r = np.sqrt(1 - z * z)
    ph = np.pi * (1 + 5**0.5) * i
    return np.stack([r * np.cos(ph), r * np.sin(ph), z], axis=-1)


def _brightest_normal(coeffs, up, n=100_000):
    """The world normal of a white unshadowed sphere that the light makes brightest.

    A convex sphere's diffuse transfer is the clamped-cosine lobe at each
    normal, (1/π) A_l y_lm(n) (B.37), so its exit radiance is that lobe dotted
    with the light.
    """
    nb = math.isqrt(coeffs.shape[0])
    normals = _fibonacci(n)
    T = sh.rotate_zonal(sh.clamped_cosine_zonal(nb), L.to_sh_frame(normals, up)) / np.pi
    B = T @ coeffs[:, 1]
    return normals[np.argmax(B)], B


_PATCH_DIRS = {"front-left, above": (0.55, 0.35, 0.76), "behind-right, below": (-0.7, -0.3, -0.65)}


@pytest.mark.parametrize("up", ["y", "z"])
@pytest.mark.parametrize("where", list(_PATCH_DIRS))
@pytest.mark.parametrize("convention", list(L.CONVENTIONS))
def test_bright_patch_lights_the_side_of_a_sphere_facing_it(tmp_path, convention, where, up):
    d_native = np.asarray(_PATCH_DIRS[where]) / np.linalg.norm(_PATCH_DIRS[where])
    H = 256 if convention == "angular" else 128
    p, flag = _write_patch_file(tmp_path, convention, _patch_image(convention, d_native, H))
    lit = resolve_probe(str(p), n_bands=3, up=up, convention=flag)
    assert lit.convention == convention
    expect = native_to_world(d_native, L.convention_up(convention), up)
    best, B = _brightest_normal(lit.coeffs, up)
    assert _angle_deg(best, expect) < PATCH_DEG
    # the background the renderer and the viewer show is bright there too, black opposite
    bg = lit.background()
    assert bg(expect[None])[0, 1] > 50 and bg(-expect[None])[0, 1] == 0
    # and the mirror-image reading would light the wrong side: the test can fail
    if convention != "angular":
        wrong = {"openexr": "pbrt-v2", "pbrt-v2": "openexr", "debevec-latlong": "pbrt-v2"}[convention]
        mis = resolve_probe(str(p), n_bands=3, up=up, convention=wrong)
        assert _angle_deg(_brightest_normal(mis.coeffs, up)[0], expect) > 20


# --- declared conventions ------------------------------------------------------------
def _exr(path, img, envmap=None):
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    if envmap is not None:
        header["envmap"] = envmap
    OpenEXR.File(header, {c: np.ascontiguousarray(img[..., k]) for k, c in enumerate("RGB")}).write(str(path))
    return path


def test_envmap_header_is_read_and_the_flag_overrides_it(tmp_path):
    img = np.random.default_rng(7).uniform(size=(8, 16, 3)).astype(np.float32)
    p = _exr(tmp_path / "env.exr", img, OpenEXR.ENVMAP_LATLONG)
    got = L.read_probe(p)
    assert (got.convention, got.how, got.declared) == ("openexr", "EXR envmap header", "openexr")
    np.testing.assert_array_equal(got.image, L.to_internal_layout(img, "openexr"))
    over = L.read_probe(p, convention="pbrt-v2")
    np.testing.assert_array_equal(over.image, img)
    assert over.summary() == "convention pbrt-v2 (--probe-convention); the file declares openexr"
    plain = L.read_probe(_exr(tmp_path / "plain.exr", img))
    assert (plain.convention, plain.how) == ("openexr", "default")
    sq = L.read_probe(_exr(tmp_path / "sq.exr", np.ones((8, 8, 3), np.float32)))
    assert (sq.convention, sq.how, sq.layout) == ("angular", "square image", "angular")
    cube = _exr(tmp_path / "cube.exr", np.ones((48, 8, 3), np.float32), OpenEXR.ENVMAP_CUBE)
    with pytest.raises(PrtbakeError, match="cube-map"):
        L.read_probe(cube)
    with pytest.raises(ValueError, match="must be 2:1"):
        L.read_probe(_exr(tmp_path / "wide.exr", np.ones((8, 24, 3), np.float32)))


def test_write_probe_writes_openexr_with_its_attribute(tmp_path):
    img = np.random.default_rng(8).uniform(size=(8, 16, 3))
    p = tmp_path / "w.exr"
    L.write_probe(p, img, dtype="float")
    f = OpenEXR.File(str(p))
    assert f.header()["envmap"] == OpenEXR.ENVMAP_LATLONG
    np.testing.assert_array_equal(f.channels()["RGB"].pixels, L.from_internal_layout(img, "openexr").astype(np.float32))
    np.testing.assert_array_equal(L.load_probe(p), img.astype(np.float32))
    L.write_probe(p, img, dtype="float", convention="pbrt-v2")
    assert "envmap" not in OpenEXR.File(str(p)).header()
    with pytest.raises(ValueError, match="2:1 .* or square"):
        L.write_probe(p, np.ones((4, 6, 3)))


# --- the real files --------------------------------------------------------------------
def _need(name):
    p = PROBES / name
    if not p.is_file():
        pytest.skip(f"{p} not present (../shared/data is absent)")
    return p


#: OrientationLatLong.exr's axis labels, by the file's own layout: the label
#: at u across (v = ½ is the horizon), and the world axis each lands on.
ORIENTATION_LABELS = {
    "+X": (0.25, {"y": (1, 0, 0), "z": (0, 1, 0)}),
    "+Z": (0.5, {"y": (0, 0, 1), "z": (1, 0, 0)}),
    "-X": (0.75, {"y": (-1, 0, 0), "z": (0, -1, 0)}),
    "-Z": (0.0, {"y": (0, 0, -1), "z": (-1, 0, 0)}),
}


def _view(bg, forward, up_axis, half_deg=12.0, n=48):
    """(n, n, 3) what a camera at the centre looking along ``forward`` sees of ``bg``."""
    f = np.asarray(forward, float)
    right = np.cross(f, up_axis)
    right /= np.linalg.norm(right)
    top = np.cross(right, f)
    t = np.tan(np.radians(half_deg)) * np.linspace(-1, 1, n)
    x, y = np.meshgrid(t, -t)
    d = f + x[..., None] * right + y[..., None] * top
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    return bg(d.reshape(-1, 3)).reshape(n, n, 3), d


@pytest.mark.data
@pytest.mark.parametrize("up", ["y", "z"])
def test_orientation_probe_shows_its_axes_where_the_docs_say(up):
    """With no flags, a camera looking along each world axis sees that axis's label, unmirrored:
    the same pixels Mitsuba's direction_to_uv picks from the file."""
    from prtbake.render import latlong_lookup

    p = _need("OrientationLatLong.exr")
    lit = resolve_probe(str(p), n_bands=2, up=up)
    assert lit.convention == "openexr" and "envmap header" in lit.convention_note
    raw = L.load_probe(p, convention="pbrt-v2")  # the file's own pixel order
    H, W = raw.shape[:2]
    wrong = resolve_probe(str(p), n_bands=2, up=up, convention="pbrt-v2")
    up_axis = (0, 1, 0) if up == "y" else (0, 0, 1)
    for label, (u0, lands) in ORIENTATION_LABELS.items():
        axis = np.asarray(lands[up], float)
        ours, d = _view(lambda q: latlong_lookup(lit.image, L.to_sh_frame(q, up), interpolation="nearest"),
                        axis, up_axis)
        u, v = mitsuba_direction_to_uv(world_to_native(d, "y", up))
        assert np.abs(np.mod(u[24, 24] - u0 + 0.5, 1) - 0.5) < 0.01, label  # the label's column
        mits = raw[np.minimum((v * H).astype(int), H - 1), np.minimum((u * W).astype(int), W - 1)]
        same = np.all(np.abs(ours - mits) <= 1e-6, axis=-1).mean()
        assert same > 0.98, (label, same)  # nearest-pixel ties on the pixel edges aside
        dark = ours.mean(axis=-1) < 0.2
        assert dark.mean() > 0.01, label  # the black label is in view
        bad, _ = _view(lambda q: latlong_lookup(wrong.image, L.to_sh_frame(q, up), interpolation="nearest"),
                       axis, up_axis)
        assert np.all(np.abs(bad - mits) <= 1e-6, axis=-1).mean() < 0.9, label


@pytest.mark.data
@pytest.mark.parametrize("name", ["venice_sunset_1k.hdr", "forest_slope_1k.hdr", "StageEnvLatLong.exr"])
def test_real_probes_project_as_mitsuba_reads_them(name):
    """No flags: the coefficients equal a direct projection of the file's pixels along Mitsuba's
    directions, with prtbake's exact per-row solid angles (an independent route to the same sums)."""
    p = _need(name)
    probe = L.read_probe(p)
    assert probe.convention == "openexr"
    ours = L.project_probe(probe.image, 4)
    raw = L.load_probe(p, convention="pbrt-v2")
    H, W = raw.shape[:2]
    u, v = _centres(H, W)
    dirs = L.to_sh_frame(mitsuba_uv_to_direction(u, v), "y")
    _, w = L.probe_directions(H, W)
    ref = sh.project(dirs.reshape(-1, 3), raw.reshape(-1, 3).astype(np.float64), w.ravel(), 4)
    # the same float64 products summed in another order over 5e5 pixels
    np.testing.assert_allclose(ours, ref, atol=1e-10 * np.abs(ref).max())


# --- the commands ------------------------------------------------------------------------
def test_probe_command_says_which_convention(tmp_path, capsys):
    img = np.random.default_rng(9).uniform(size=(16, 32, 3)).astype(np.float32)
    plain = _exr(tmp_path / "plain.exr", img)
    declared = _exr(tmp_path / "env.exr", img, OpenEXR.ENVMAP_LATLONG)
    assert main(["probe", str(plain), "--bands", "2"]) == 0
    assert "convention openexr (default)" in capsys.readouterr().out
    assert main(["probe", str(declared), "--bands", "2"]) == 0
    assert "convention openexr (EXR envmap header)" in capsys.readouterr().out
    assert main(["probe", str(declared), "--bands", "2", "--probe-convention", "pbrt-v2"]) == 0
    assert "convention pbrt-v2 (--probe-convention); the file declares openexr" in capsys.readouterr().out
    assert main(["probe", str(plain), "--bands", "2", "--probe-convention", "angular"]) == 2
    assert "angular-map probe must be square" in capsys.readouterr().err


def _sphere_transfer(tmp_path, up):
    """A white unshadowed icosphere's exact diffuse transfer (3 bands) as a transfer file."""
    import trimesh

    from prtbake import __version__
    from prtbake.transfer import SH_CONVENTION, TransferFile, mesh_hash, save_transfer

    m = trimesh.creation.icosphere(subdivisions=4)
    v = np.asarray(m.vertices, dtype=np.float64)
    f = np.asarray(m.faces, dtype=np.int64)
    n = v / np.linalg.norm(v, axis=1, keepdims=True)
    T = sh.rotate_zonal(sh.clamped_cosine_zonal(3), L.to_sh_frame(n, up)) / np.pi
    meta = {"format": "prtbake-transfer", "format_version": 1, "n_bands": 3, "mode": "unshadowed",
            "bounces": 0, "samples": 0, "sampler": "exact", "seed": 0, "up": up, "sh_convention": SH_CONVENTION,
            "prtbake_version": __version__, "mesh_hash": mesh_hash(v, f), "source": "test sphere"}
    tf = TransferFile(transfer=T.astype(np.float32), vertices=v, faces=f, normals=n,
                      albedo=np.ones((len(v), 3), np.float32), vertex_node=np.zeros(len(v), np.int64),
                      vertex_index=np.arange(len(v)), meta=meta)
    path = tmp_path / f"sphere-{up}.npz"
    save_transfer(path, tf)
    return path, n


@pytest.mark.parametrize("up", ["y", "z"])
def test_relight_command_lights_the_side_facing_a_poly_haven_style_sun(tmp_path, capsys, up):
    """A .hdr in the common convention, no flags: relight lights the side facing its bright patch,
    and the output records the convention."""
    d_native = np.asarray(_PATCH_DIRS["front-left, above"]) / np.linalg.norm(_PATCH_DIRS["front-left, above"])
    p = tmp_path / "sun.hdr"
    write_hdr(p, _patch_image("openexr", d_native, 128))
    path, normals = _sphere_transfer(tmp_path, up)
    out = tmp_path / "rad.npz"
    assert main(["relight", str(path), "--probe", str(p), "-o", str(out)]) == 0
    assert "convention openexr (default)" in capsys.readouterr().out
    with np.load(out, allow_pickle=False) as z:
        rad, meta = z["radiance"], json.loads(str(z["meta"]))
    assert meta["probe_convention"] == "openexr"
    g = rad[:, 1].astype(np.float64)
    top = g > g.max() - 0.02 * (g.max() - g.min())  # the lit cap's tip: symmetric about the patch
    centroid = (normals[top] * (g[top] - g[top].min())[:, None]).sum(axis=0)
    assert _angle_deg(centroid, native_to_world(d_native, "y", up)) < PATCH_DEG


@pytest.mark.parametrize("up", ["y", "z"])
def test_viewer_sends_the_probe_in_the_internal_layout(tmp_path, up):
    """The page maps /api/probe.bin with the internal lat-long formula only, so the server must send
    a probe file already turned into it: the patch's brightest pixel is where it looks."""
    from prtbake.render import world_to_sh
    from prtbake.viewer.server import ViewerServer

    d_native = np.asarray(_PATCH_DIRS["front-left, above"]) / np.linalg.norm(_PATCH_DIRS["front-left, above"])
    p = tmp_path / "sun.hdr"
    write_hdr(p, _patch_image("openexr", d_native, 128))
    path, _ = _sphere_transfer(tmp_path, up)
    def get(server, path):  # straight to the loopback port, whatever proxy the environment names
        conn = http.client.HTTPConnection("127.0.0.1", server.port, timeout=30)
        try:
            conn.request("GET", path)
            return conn.getresponse().read()
        finally:
            conn.close()

    with ViewerServer([path], str(p)) as server:
        scene = json.loads(get(server, "/api/scene.json"))
        body = get(server, "/api/probe.bin")
    assert scene["probe"]["convention"] == "openexr"
    H, W = scene["probe"]["height"], scene["probe"]["width"]
    img = np.frombuffer(body, "<f4").reshape(H, W, 3)
    dirs_sh, _ = L.probe_directions(H, W)
    brightest = dirs_sh.reshape(-1, 3)[np.argmax(img[..., 1])]
    expect_sh = np.asarray(scene["P"]).reshape(3, 3) @ native_to_world(d_native, "y", up)
    assert np.allclose(np.asarray(scene["P"]).reshape(3, 3), world_to_sh(up))
    assert _angle_deg(brightest, expect_sh) < 4.0  # the patch's 4° radius: any of its pixels


def test_bake_records_the_convention_of_its_probe(tmp_path, capsys):
    import trimesh

    from prtbake.transfer import load_transfer

    trimesh.creation.icosphere(subdivisions=1).export(tmp_path / "s.ply")
    write_hdr(tmp_path / "p.hdr", np.ones((16, 32, 3)))
    out = tmp_path / "t.npz"
    assert main(["bake", str(tmp_path / "s.ply"), "-o", str(out), "--bands", "auto", "--samples", "16",
                 "--probe", str(tmp_path / "p.hdr"), "--probe-convention", "debevec-latlong", "--quiet"]) == 0
    assert load_transfer(out).meta["probe"] == {"label": "p.hdr", "convention": "debevec-latlong", "flip": False}


def test_convention_flag_on_a_light_that_is_no_file_is_a_one_line_error(tmp_path, capsys):
    path, _ = _sphere_transfer(tmp_path, "y")
    for probe in ("procedural:sky", "sun-sky"):
        assert main(["relight", str(path), "--probe", probe, "--probe-convention", "openexr",
                     "-o", str(tmp_path / "r.npz")]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("prtbake: error: --probe-convention applies to probe files") and "\n" not in err
    assert not (tmp_path / "r.npz").exists()


def test_scene_files_name_a_convention(tmp_path):
    from prtbake.scenes import load_lighting, load_scene, scenes_dir

    write_hdr(tmp_path / "p.hdr", _patch_image("pbrt-v2", np.array([0.0, 0.6, 0.8]), 32))
    mesh = (scenes_dir() / "meshes" / "sphere_on_plane.ply").as_posix()
    scene = tmp_path / "s.toml"
    scene.write_text(f'mesh = "{mesh}"\n[probe]\nfile = "p.hdr"\nconvention = "pbrt-v2"\n')
    lit = load_lighting(load_scene(scene), 2)
    assert lit.convention == "pbrt-v2" and "--probe-convention" in lit.convention_note
    scene.write_text(f'mesh = "{mesh}"\n[probe]\nfile = "p.hdr"\nconvention = "blender"\n')
    with pytest.raises(PrtbakeError, match="probe.convention"):
        load_scene(scene)
    scene.write_text(f'mesh = "{mesh}"\n[probe]\nprocedural = "sky"\nconvention = "openexr"\n')
    with pytest.raises(PrtbakeError, match="probe.convention.*probe.file only"):
        load_scene(scene)


@pytest.mark.parametrize("up", ["y", "z"])
def test_render_background_shows_the_patch_where_it_is(tmp_path, capsys, up):
    """`prtbake render --background probe`, no flags: a camera beside the sphere looking along the
    patch's direction sees it in the middle of the frame; looking the other way, black."""
    from prtbake.image import read_exr

    d_native = np.asarray(_PATCH_DIRS["behind-right, below"]) / np.linalg.norm(_PATCH_DIRS["behind-right, below"])
    p = tmp_path / "sun.hdr"
    write_hdr(p, _patch_image("openexr", d_native, 128))
    path, _ = _sphere_transfer(tmp_path, up)
    d = native_to_world(d_native, "y", up)
    side = np.cross(d, [0.0, 0.0, 1.0] if up == "y" else [1.0, 0.0, 0.0])
    eye = 3 * side / np.linalg.norm(side)  # rays along ±d from here pass the unit sphere by
    centre = {}
    for sign in (1, -1):
        out = tmp_path / f"view{sign}.exr"
        target = eye + sign * d
        assert main(["render", str(path), "--probe", str(p), "--size", "9x9", "--fov", "4",
                     "--eye", ",".join(f"{x:.6f}" for x in eye), "--target", ",".join(f"{x:.6f}" for x in target),
                     "-o", str(out)]) == 0
        centre[sign] = read_exr(out)[4, 4, 1]
    assert "convention openexr (default)" in capsys.readouterr().out
    assert centre[1] > 50 and centre[-1] == 0
