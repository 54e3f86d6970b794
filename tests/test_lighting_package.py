"""The lighting package's one-home modules: the old import paths, the one EXR reader/writer, the shared geometry."""

from __future__ import annotations

import numpy as np
import pytest

import prtbake.io
import prtbake.lighting as L
from prtbake import image, render, scenes
from prtbake.errors import PrtbakeError
from prtbake.io import atomic, exr
from prtbake.lighting import backgrounds, geometry, resolve


def test_every_public_name_and_the_old_import_paths():
    for name in L.__all__:
        assert hasattr(L, name), name
    # the names that moved are the same objects where callers have always imported them
    assert scenes.resolve_probe is resolve.resolve_probe is L.resolve_probe
    assert scenes.Lighting is resolve.Lighting and scenes.parse_light_spec is resolve.parse_light_spec
    assert scenes.analytic_light is resolve.analytic_light and scenes.ANALYTIC_LIGHTS is resolve.ANALYTIC_LIGHTS
    assert scenes.default_camera_direction is render.default_camera_direction
    for name in ("probe_background", "sh_background", "constant_background"):
        assert getattr(render, name) is getattr(backgrounds, name)
    assert render.latlong_lookup is geometry.latlong_lookup and render.latlong_pixel is geometry.latlong_pixel
    assert prtbake.io.atomic_output is atomic.atomic_output
    assert prtbake.io.write_bytes_atomic is atomic.write_bytes_atomic


def test_images_and_probes_share_the_exr_reader_and_writer(tmp_path):
    img = np.random.default_rng(7).random((8, 16, 3)).astype(np.float32) * 5
    image.write_exr(tmp_path / "image.exr", img)
    L.write_probe(tmp_path / "probe.exr", img, dtype="float", convention="pbrt-v2")
    # the same pixels in, the same bytes out: one writer (pbrt-v2 writes the pixels as given, no attribute)
    assert (tmp_path / "image.exr").read_bytes() == (tmp_path / "probe.exr").read_bytes()
    for p in ("image.exr", "probe.exr"):
        np.testing.assert_array_equal(image.read_exr(tmp_path / p), img)
        np.testing.assert_array_equal(L.read_probe(tmp_path / p, convention="pbrt-v2").image, img)
    assert exr.read_exr(tmp_path / "probe.exr").header.get("envmap") is None
    bad = tmp_path / "bad.exr"
    bad.write_bytes(b"\x76\x2f\x31\x01 not an image")  # OpenEXR's magic, then garbage
    messages = []
    for read in (image.read_exr, L.read_probe):
        with pytest.raises(PrtbakeError, match="cannot read OpenEXR file") as info:
            read(bad)
        messages.append(str(info.value))
    assert messages[0] == messages[1]


def test_exr_writer_refuses_what_it_cannot_write_as_given(tmp_path):
    with pytest.raises(TypeError, match="float16 or float32"):
        exr.write_exr(tmp_path / "a.exr", np.zeros((2, 4, 3)))
    with pytest.raises(ValueError, match=r"\(H, W, 3\)"):
        exr.write_exr(tmp_path / "a.exr", np.zeros((2, 4), np.float32))
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("H", [1, 7, 64])
def test_latlong_row_and_cell_solid_angles_agree(H):
    W = 2 * H
    z = np.cos(geometry.latlong_theta_edges(H))
    cell = geometry.latlong_cell_solid_angle(z[:-1], z[1:], W)
    row = geometry.latlong_row_solid_angle(H, W)
    # the difference z_r − z_{r+1} loses up to 2 ulp(1) ≈ 4.4e-16 absolutely; the smallest row (at a pole,
    # 1 − cos(π/64) ≈ 1.2e-3 in z) makes that 4e-13 relative: 1e-12 leaves a margin on any machine
    np.testing.assert_allclose(cell, row, rtol=1e-12)
    assert abs(row.sum() * W - 4 * np.pi) < 1e-12


def test_latlong_pixel_centres_round_trip_to_their_pixel():
    H, W = 16, 32
    d = geometry.latlong_directions(H, W)
    r, c = geometry.latlong_nearest_pixel(d, H, W)
    rr, cc = np.meshgrid(np.arange(H), np.arange(W), indexing="ij")
    np.testing.assert_array_equal(r, rr)
    np.testing.assert_array_equal(c, cc)
    # the directions are probe_directions' (the same function underneath)
    np.testing.assert_array_equal(d, L.probe_directions(H, W)[0])
