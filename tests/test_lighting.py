"""Probes and analytic lights (prtbake.lighting) against independent references.

References: the direct per-pixel projection of prtbake.sh, exact Gauss-Legendre
quadrature inside a cap, the mapping formulas quoted from each probe source
(shared/data/README.md), Ramamoorthi & Hanrahan's published Grace Cathedral
coefficients, and files written here with the OpenEXR binding or by hand.
"""

from __future__ import annotations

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
from prtbake.io.exr import rgb_from_channels

DATA = Path(os.environ.get("PRTBAKE_DATA", Path(__file__).resolve().parents[1].parent / "shared" / "data"))
PROBES = DATA / "probes"

# --- named tolerances -------------------------------------------------------
#: Band-limited probe in, coefficients out, lat-long 512x256: the pixel grid is
#: exact in φ (a uniform grid integrates trig polynomials of degree < W
#: exactly) but not in θ: each row is a midpoint rule in cos θ with the exact
#: row measure, O(l² / H²).  Measured max relative error 1.6e-4 at 16 bands.
BANDLIMITED_LATLONG = 1e-3
#: Separable (Legendre per row x Fourier per column) vs direct eval_sh on every
#: pixel: the same sums in another order, float64 rounding only.
SEPARABLE_VS_DIRECT = 1e-12
#: Angular-map solid angles (midpoint Jacobian, 0 outside the disc) sum to 4π:
#: measured 2.2e-6 relative at 64x64, 3e-7 at 256x256.
ANGULAR_SOLID_ANGLE = 1e-5
#: Same smooth analytic environment rasterised both ways (512x256 lat-long,
#: 512x512 angular), 6 bands: both grids' quadrature errors.  Measured 1.7e-5
#: of the largest coefficient, nearly all of it the lat-long grid's θ error
#: (a 2048x1024 lat-long differs from this one by 1.6e-5 too); 10x margin.
ANGULAR_VS_LATLONG = 2e-4
#: Closed forms against exact (Gauss-Legendre x uniform φ) quadrature.
CLOSED_FORM = 1e-11
#: procedural_sky / procedural_studio images projected vs their closed-form
#: coefficients at 512x256, 8 bands: the lat-long grid's O(1/H²) error plus
#: the cap edges' sub-sampling; measured ≤ 1.2e-4 (sky, 5° sun) and 1e-4
#: (studio) of the largest coefficient.
PROCEDURAL_VS_ANALYTIC = 1e-3
#: R&H 2001 print Grace Cathedral coefficients to 2 decimals; MEASURED.md:
#: grace_latlong.exr is 1/10 of their scale.  Each band norm must lie inside
#: the envelope the printed rounding (±0.005 per entry) allows, widened 1%.
RH_ENVELOPE_SLACK = 0.01

RNG_SEED = 20240611


# --- helpers ----------------------------------------------------------------
def _write_exr(path, channels, tiled=False, mipmap=False):
    header = {"compression": OpenEXR.ZIP_COMPRESSION,
              "type": OpenEXR.tiledimage if tiled else OpenEXR.scanlineimage}
    if tiled:
        t = OpenEXR.TileDescription()
        t.xSize, t.ySize = 4, 4
        t.mode = OpenEXR.MIPMAP_LEVELS if mipmap else OpenEXR.ONE_LEVEL
        t.roundingMode = OpenEXR.ROUND_DOWN
        header["tiles"] = t
    OpenEXR.File(header, channels).write(str(path))
    return path


def _rand_image(H=8, W=16, C=3, seed=RNG_SEED):
    return np.random.default_rng(seed).uniform(0.0, 4.0, size=(H, W, C))


def _angle(a, b):
    a = np.asarray(a, float) / np.linalg.norm(a)
    b = np.asarray(b, float) / np.linalg.norm(b)
    return float(np.arccos(np.clip(a @ b, -1, 1)))


# --- loading ----------------------------------------------------------------
@pytest.mark.parametrize("dtype", [np.float16, np.float32])
@pytest.mark.parametrize("alpha", [False, True])
@pytest.mark.parametrize("tiled", [False, True])
@pytest.mark.parametrize("combined", [False, True])
def test_exr_round_trip_half_float_rgb_rgba_scanline_tiled(tmp_path, dtype, alpha, tiled, combined):
    img = _rand_image(C=4 if alpha else 3).astype(dtype)
    names = "RGBA" if alpha else "RGB"
    channels = {names: img} if combined else {c: np.ascontiguousarray(img[..., k]) for k, c in enumerate(names)}
    p = _write_exr(tmp_path / "p.exr", channels, tiled=tiled)
    got = L.load_probe(p, convention="pbrt-v2")  # the identity: the file's own pixel order
    assert got.dtype == np.float32 and got.shape == (8, 16, 3)
    np.testing.assert_array_equal(got, img[..., :3].astype(np.float32))  # half → float32 is exact


def test_exr_mixed_pixel_types_and_luminance(tmp_path):
    img = _rand_image()
    p = _write_exr(tmp_path / "mixed.exr", {"R": img[..., 0].astype(np.float32),
                                            "G": img[..., 1].astype(np.float16),
                                            "B": img[..., 2].astype(np.float32)})
    got = L.load_probe(p, convention="pbrt-v2")
    np.testing.assert_array_equal(got[..., 1], img[..., 1].astype(np.float16).astype(np.float32))
    np.testing.assert_array_equal(got[..., 0], img[..., 0].astype(np.float32))
    y = img[..., 0].astype(np.float32)
    got = L.load_probe(_write_exr(tmp_path / "y.exr", {"Y": y}), convention="pbrt-v2")
    for k in range(3):
        np.testing.assert_array_equal(got[..., k], y)


def test_channel_dict_both_forms():
    """The parser takes the combined form (default read) and the separate one alike."""
    img = _rand_image(C=4).astype(np.float32)
    a = rgb_from_channels({"RGBA": img})
    b = rgb_from_channels({c: img[..., k] for k, c in enumerate("RGBA")})
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(a, img[..., :3])


def test_exr_mipmapped_tiled_real_file_reads_level_0():
    p = PROBES / "KernerEnvLatLong.exr"
    if not p.exists():
        pytest.skip("shared/data/probes not present")
    got = L.load_probe(p, convention="pbrt-v2")
    assert got.shape == (512, 1024, 3)
    ref = OpenEXR.File(str(p)).channels()["RGBA"].pixels[..., :3].astype(np.float32)
    np.testing.assert_array_equal(got, ref)
    stage = PROBES / "StageEnvLatLong.exr"
    img = L.load_probe(stage)
    assert img.shape == (500, 1000, 3)  # 1000x500, not a power of two, tiled ROUND_UP mip-map
    c = L.project_probe(img, 3)
    assert np.isfinite(c).all() and (c[0] > 0).all()


def test_flip_mirrors_columns(tmp_path):
    img = _rand_image()
    p = _write_exr(tmp_path / "f.exr", {"RGB": img.astype(np.float32)})
    np.testing.assert_array_equal(L.load_probe(p, flip=True, convention="pbrt-v2"), img[:, ::-1].astype(np.float32))


# --- bad probes ---------------------------------------------------------------
def test_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="probe file not found"):
        L.load_probe(tmp_path / "nope.exr")


def test_not_an_image(tmp_path):
    p = tmp_path / "x.exr"
    p.write_bytes(b"hello, not an image")
    with pytest.raises(PrtbakeError, match="not an OpenEXR or Radiance"):
        L.load_probe(p)
    p.write_bytes(b"\x76\x2f\x31\x01" + b"\x00" * 64)  # EXR magic, garbage after it
    with pytest.raises(PrtbakeError, match="cannot read OpenEXR"):
        L.load_probe(p)


def test_missing_colour_channels(tmp_path):
    img = _rand_image().astype(np.float32)
    p = _write_exr(tmp_path / "rg.exr", {"R": img[..., 0], "G": img[..., 1]})
    with pytest.raises(PrtbakeError, match="missing colour channel.*B.*channels G, R"):
        L.load_probe(p)
    p = _write_exr(tmp_path / "z.exr", {"Z": img[..., 0]})
    with pytest.raises(PrtbakeError, match="missing colour channel"):
        L.load_probe(p)
    p = _write_exr(tmp_path / "u.exr", {c: (img[..., k] * 10).astype(np.uint32) for k, c in enumerate("RGB")})
    with pytest.raises(PrtbakeError, match="UINT"):
        L.load_probe(p)


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_nan_inf_is_an_error(tmp_path, value):
    img = _rand_image().astype(np.float32)
    img[2, 5, 1] = value
    p = _write_exr(tmp_path / "n.exr", {"RGB": img})
    with pytest.raises(ValueError, match=r"1 pixels are NaN or Inf \(first at row 2, column 5\)"):
        L.load_probe(p)
    with pytest.raises(ValueError, match="NaN or Inf"):
        L.project_probe(img, 2)


def test_negative_values_error_or_documented_clamp(tmp_path):
    img = _rand_image().astype(np.float32)
    img[1, 1] = -0.5
    img[3, 2, 0] = -2.0
    p = _write_exr(tmp_path / "neg.exr", {"RGB": img})
    with pytest.raises(ValueError, match=r"2 pixels have negative values \(min -2\).*clamp"):
        L.load_probe(p)
    got = L.load_probe(p, negative="clamp", convention="pbrt-v2")
    np.testing.assert_array_equal(got, np.maximum(img, 0))
    with pytest.raises(ValueError, match="negative must be"):
        L.load_probe(p, negative="ignore")


def test_wrong_aspect_for_layout():
    with pytest.raises(ValueError, match="lat-long probe must be 2:1.*24x8"):
        L.project_probe(np.ones((8, 24, 3)), 2)
    with pytest.raises(ValueError, match="angular-map probe must be square"):
        L.project_probe(np.ones((8, 16, 3)), 2, layout="angular")
    with pytest.raises(ValueError, match="layout must be"):
        L.project_probe(np.ones((8, 16, 3)), 2, layout="cube")
    with pytest.raises(ValueError, match="up must be"):
        L.project_probe(np.ones((8, 16, 3)), 2, up="x")
    with pytest.raises(TypeError, match="float array"):
        L.project_probe(np.ones((8, 16, 3), dtype=np.int64), 2)
    with pytest.raises(ValueError, match="n_bands must be >= 1"):
        L.project_probe(np.ones((8, 16, 3)), 0)


# --- mapping ------------------------------------------------------------------
def test_latlong_directions_and_exact_solid_angles():
    H, W = 6, 12
    d, w = L.probe_directions(H, W)
    r, c = 2, 7
    th, ph = math.pi * (r + 0.5) / H, 2 * math.pi * (c + 0.5) / W
    np.testing.assert_allclose(d[r, c], [math.sin(th) * math.cos(ph), math.sin(th) * math.sin(ph), math.cos(th)],
                               atol=1e-15)
    row = 2 * math.pi / W * (math.cos(math.pi * r / H) - math.cos(math.pi * (r + 1) / H))
    assert abs(w[r, c] - row) < 1e-15
    assert abs(w.sum() - 4 * math.pi) < 1e-12


@pytest.mark.parametrize("N", [64, 256])
def test_angular_solid_angles_sum_to_4pi(N):
    d, w = L.probe_directions(N, N, "angular")
    assert abs(w.sum() / (4 * math.pi) - 1) < ANGULAR_SOLID_ANGLE
    np.testing.assert_allclose(np.linalg.norm(d, axis=-1), 1.0, atol=1e-14)
    u, v = np.meshgrid(2 * (np.arange(N) + 0.5) / N - 1, 1 - 2 * (np.arange(N) + 0.5) / N)
    assert (w[np.hypot(u, v) >= 1] == 0).all() and (w[np.hypot(u, v) < 1] > 0).all()


# documented world directions (docs/conventions.md, docs/probes.md), written out by hand
_LATLONG_LANDMARKS = {  # (row fraction, column fraction) -> world direction for up y / up z
    "top": ((0.0, 0.5), (0, 1, 0), (0, 0, 1)),
    "left edge": ((0.5, 0.0), (0, 0, 1), (1, 0, 0)),
    "first quarter": ((0.5, 0.25), (1, 0, 0), (0, 1, 0)),
    "centre": ((0.5, 0.5), (0, 0, -1), (-1, 0, 0)),
    "third quarter": ((0.5, 0.75), (-1, 0, 0), (0, -1, 0)),
}
_ANGULAR_LANDMARKS = {  # (v, u) in [-1, 1] (v up) -> world direction for up y / up z
    "centre": ((0.0, 0.0), (0, 0, -1), (-1, 0, 0)),
    "half radius up": ((0.5, 0.0), (0, 1, 0), (0, 0, 1)),
    "half radius right": ((0.0, 0.5), (-1, 0, 0), (0, -1, 0)),
    "half radius left": ((0.0, -0.5), (1, 0, 0), (0, 1, 0)),
    "near the rim": ((0.0, 0.99), (0, 0, 1), (1, 0, 0)),
}


@pytest.mark.parametrize("up", ["y", "z"])
def test_documented_world_directions(up):
    H, W = 64, 128
    d, _ = L.probe_directions(H, W, "latlong", up, frame="world")
    tol = 2 * math.pi / W
    for name, ((fr, fc), wy, wz) in _LATLONG_LANDMARKS.items():
        r, c = min(int(fr * H), H - 1), min(int(fc * W), W - 1)
        assert _angle(d[r, c], wy if up == "y" else wz) < tol, name
    N = 128
    d, _ = L.probe_directions(N, N, "angular", up, frame="world")
    for name, ((v, u), wy, wz) in _ANGULAR_LANDMARKS.items():
        r, c = min(int((1 - v) / 2 * N), N - 1), min(int((u + 1) / 2 * N), N - 1)
        assert _angle(d[r, c], wy if up == "y" else wz) < 0.05, name


@pytest.mark.parametrize("up", ["y", "z"])
@pytest.mark.parametrize("layout,pixel", [("latlong", (20, 37)), ("latlong", (40, 100)),
                                          ("angular", (20, 37)), ("angular", (45, 20))])
def test_one_bright_pixel_lands_on_its_direction(up, layout, pixel):
    """A probe black but for one pixel: the reconstruction peaks on that pixel, and the
    coefficients are those of a small light from the pixel's (documented) direction."""
    H, W = (64, 128) if layout == "latlong" else (64, 64)
    img = np.zeros((H, W, 3))
    img[pixel] = (100.0, 50.0, 25.0)
    n = 8
    c = L.project_probe(img, n, layout, up)
    rec = L.reconstruct_probe(c, H, W, layout, up)[..., 0]
    peak = np.unravel_index(np.argmax(rec), rec.shape)
    assert max(abs(peak[0] - pixel[0]), abs(peak[1] - pixel[1])) <= 1
    dirs_w, w = L.probe_directions(H, W, layout, up, frame="world")
    expect = w[pixel] * 100.0 * sh.eval_sh(L.to_sh_frame(dirs_w[pixel], up), n)
    np.testing.assert_allclose(c[:, 0], expect, atol=1e-12 * np.abs(expect).max())


def test_coefficients_do_not_depend_on_up():
    img = _rand_image(16, 32)
    np.testing.assert_array_equal(L.project_probe(img, 4, up="y"), L.project_probe(img, 4, up="z"))
    sq = _rand_image(16, 16)
    np.testing.assert_array_equal(L.project_probe(sq, 4, "angular", "y"), L.project_probe(sq, 4, "angular", "z"))


def test_flip_gives_usc_ict_latlong_exactly():
    """USC ICT / Debevec lat-long: u = [0,2], v = [0,1], θ = π(u−1), φ = πv,
    D = (sinφ sinθ, cosφ, −sinφ cosθ) (y up, centre −z).  With flip=True our
    pixel (r, W−1−c) must look where the file's (r, c) does, for --up y."""
    H, W = 32, 64
    ours, _ = L.probe_directions(H, W, up="y", frame="world")
    u = 2 * (np.arange(W) + 0.5) / W
    v = (np.arange(H) + 0.5) / H
    th, ph = np.meshgrid(np.pi * (u - 1), np.pi * v)
    usc = np.stack([np.sin(ph) * np.sin(th), np.cos(ph), -np.sin(ph) * np.cos(th)], axis=-1)
    np.testing.assert_allclose(ours[:, ::-1], usc, atol=1e-12)


def test_flip_then_yaw_180_gives_openexr_envmap():
    """OpenEXR envmap (ImfEnvmap.h): y up, first pixel longitude +π, last −π, lat-long
    (0, 0) → +z, (0, π/2) → +x.  ImfEnvmap puts the first and last pixel centres on
    the seam, so the match is to within one pixel, not exact."""
    H, W = 32, 64
    ours, _ = L.probe_directions(H, W, up="y", frame="world")
    yaw180 = np.diag([-1.0, 1.0, -1.0])  # Ry(180°)
    lat = np.pi / 2 - np.pi * np.arange(H) / (H - 1)
    lon = np.pi - 2 * np.pi * np.arange(W) / (W - 1)
    la, lo = np.meshgrid(lat, lon, indexing="ij")
    exr = np.stack([np.cos(la) * np.sin(lo), np.sin(la), np.cos(la) * np.cos(lo)], axis=-1)
    turned = ours[:, ::-1] @ yaw180.T
    ang = np.arccos(np.clip(np.einsum("hwk,hwk->hw", turned, exr), -1, 1))
    assert ang.max() < 2 * np.pi / W * 1.01 + np.pi / H


def test_pbrt_v2_latlong_is_up_z_unflipped():
    """pbrt-v2 infinite light: s = φ/2π, t = θ/π with θ = acos z, φ = atan2(y, x), z up."""
    H, W = 16, 32
    d, _ = L.probe_directions(H, W, up="z", frame="world")
    phi = np.mod(np.arctan2(d[..., 1], d[..., 0]), 2 * np.pi)
    np.testing.assert_allclose(phi / (2 * np.pi) * W - 0.5, np.arange(W)[None, :].repeat(H, 0), atol=1e-9)
    np.testing.assert_allclose(np.arccos(d[..., 2]) / np.pi * H - 0.5, np.arange(H)[:, None].repeat(W, 1),
                               atol=1e-9)


# --- projection -----------------------------------------------------------------
@pytest.mark.parametrize("n", [3, 8, 16])
def test_bandlimited_probe_exact_coefficients(n):
    f = np.random.default_rng(RNG_SEED + n).normal(size=(n * n, 3))
    img = L.reconstruct_probe(f, 256, 512)
    g = L.project_probe(img, n)
    assert np.abs(g - f).max() <= BANDLIMITED_LATLONG * np.abs(f).max()


def test_separable_matches_direct_projection_and_reconstruction():
    rng = np.random.default_rng(RNG_SEED)
    img = rng.uniform(0, 1, size=(24, 48, 3))
    n = 7
    d, w = L.probe_directions(24, 48)
    direct = sh.project(d.reshape(-1, 3), img.reshape(-1, 3), w.ravel(), n)
    np.testing.assert_allclose(L.project_probe(img, n), direct, atol=SEPARABLE_VS_DIRECT * np.abs(direct).max())
    f = rng.normal(size=(n * n, 3))
    np.testing.assert_allclose(L.reconstruct_probe(f, 24, 48), sh.reconstruct(f, d),
                               atol=SEPARABLE_VS_DIRECT * np.abs(f).sum())
    # grey (H, W) images give (c,) coefficients
    np.testing.assert_allclose(L.project_probe(img[..., 1], n), direct[:, 1], atol=1e-12)


def _smooth_env(d):
    """A smooth non-band-limited environment: two von Mises-Fisher lobes + a floor
    (one lobe near +x_sh, which the angular map's rim sees)."""
    a = np.array([0.3, -0.6, 0.74]) / np.linalg.norm([0.3, -0.6, 0.74])
    b = np.array([0.9, 0.3, -0.3]) / np.linalg.norm([0.9, 0.3, -0.3])
    f = 0.2 + 2.0 * np.exp(6.0 * (d @ a - 1)) + 1.0 * np.exp(4.0 * (d @ b - 1))
    return np.stack([f, 0.5 * f, f * f], axis=-1)


def test_angular_and_latlong_agree():
    n = 6
    dl, _ = L.probe_directions(256, 512)
    da, w = L.probe_directions(512, 512, "angular")
    cl = L.project_probe(_smooth_env(dl), n)
    img_a = _smooth_env(da) * (w > 0)[..., None]
    ca = L.project_probe(img_a, n, "angular")
    assert np.abs(ca - cl).max() <= ANGULAR_VS_LATLONG * np.abs(cl).max()


def test_window_is_applied():
    f = np.random.default_rng(RNG_SEED).normal(size=(16, 3))
    img = L.reconstruct_probe(f, 32, 64)
    plain = L.project_probe(img, 4)
    han = L.project_probe(img, 4, window="hanning")
    np.testing.assert_allclose(han, sh.window(plain, "hanning"), atol=1e-15)
    gau = L.project_probe(img, 4, window="gaussian", window_alpha=0.1)
    np.testing.assert_allclose(gau, sh.window(plain, "gaussian", alpha=0.1), atol=1e-15)


def test_write_probe_round_trip_and_atomicity(tmp_path):
    img = _rand_image(16, 32)
    p = tmp_path / "w.exr"
    L.write_probe(p, img, dtype="float")
    np.testing.assert_array_equal(L.load_probe(p), img.astype(np.float32))
    L.write_probe(p, img)  # half
    np.testing.assert_array_equal(L.load_probe(p), img.astype(np.float16).astype(np.float32))
    before = p.read_bytes()
    with pytest.raises(ValueError, match="half-float range"):
        L.write_probe(p, img * 1e5)
    with pytest.raises(ValueError, match="NaN or Inf"):
        L.write_probe(p, np.full((4, 8, 3), np.nan))
    assert p.read_bytes() == before  # a failed write leaves the old file
    assert sorted(x.name for x in tmp_path.iterdir()) == ["w.exr"]  # and no temporary files


def test_real_probe_grace_band_norms_match_ramamoorthi_hanrahan():
    p = PROBES / "grace_latlong.exr"
    if not p.exists():
        pytest.skip("shared/data/probes not present")
    # Ramamoorthi & Hanrahan 2001, Table (Grace Cathedral), rows L00, L1-1, L10, L11, L2-2 ... L22; RGB.
    rh = np.array([[.79, .44, .54], [.39, .35, .60], [-.34, -.18, -.27], [-.29, -.06, .01],
                   [-.11, -.05, -.12], [-.26, -.22, -.47], [-.16, -.09, -.15], [.56, .21, .14],
                   [.21, -.05, -.30]])
    ours = np.sqrt(sh.band_energy(10.0 * L.project_probe(L.load_probe(p), 3, up="z")))
    lo = np.sqrt(sh.band_energy(np.maximum(np.abs(rh) - 0.005, 0)))
    hi = np.sqrt(sh.band_energy(np.abs(rh) + 0.005))
    assert (ours >= lo * (1 - RH_ENVELOPE_SLACK)).all() and (ours <= hi * (1 + RH_ENVELOPE_SLACK)).all()


# --- analytic lights ------------------------------------------------------------
def _cap_quadrature(d, alpha, n):
    """Gauss-Legendre in cos θ over [cos α, 1] × uniform φ about +z, turned to d:
    exact for the band-limited part of a cap's indicator times y_i."""
    k, m = n + 2, 2 * n + 2
    x, wx = np.polynomial.legendre.leggauss(k)
    t = np.cos(alpha) + (1 - np.cos(alpha)) * (x + 1) / 2
    wt = wx * (1 - np.cos(alpha)) / 2
    ph = 2 * np.pi * (np.arange(m) + 0.5) / m
    s = np.sqrt(1 - t * t)
    pts = np.stack([np.outer(s, np.cos(ph)), np.outer(s, np.sin(ph)), np.outer(t, np.ones(m))], -1).reshape(-1, 3)
    w = np.repeat(wt, m) * 2 * np.pi / m
    z = np.array([0.0, 0.0, 1.0])
    v = np.cross(z, d)
    c = float(z @ d)
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    R = np.eye(3) + vx + vx @ vx / (1 + c)  # Rodrigues: R z = d (d ≠ −z)
    return pts @ R.T, w


@pytest.mark.parametrize("alpha", [0.01, 0.4, 1.2, 2.5])
def test_cone_light_against_quadrature(alpha):
    n = 10
    d = np.array([0.2, -0.7, 0.4]) / np.linalg.norm([0.2, -0.7, 0.4])
    pts, w = _cap_quadrature(d, alpha, n)
    ref = sh.project(pts, np.ones(len(w)), w, n)
    got = L.cone_light(d, alpha, (1.0, 2.0, 0.5), n)
    np.testing.assert_allclose(got[:, 0], ref, atol=CLOSED_FORM * max(1.0, np.abs(ref).max()))
    np.testing.assert_allclose(got[:, 1], 2 * ref, atol=2 * CLOSED_FORM * max(1.0, np.abs(ref).max()))


def test_cone_light_limits():
    n = 5
    np.testing.assert_allclose(L.cone_light((0, 0, 1), np.pi, 0.7, n), L.constant_light(0.7, n), atol=1e-14)
    with pytest.raises(ValueError, match="half_angle"):
        L.cone_light((0, 0, 1), 0.0, 1.0, n)
    with pytest.raises(ValueError, match="direction must be a finite non-zero"):
        L.cone_light((0, 0, 0), 0.1, 1.0, n)


@pytest.mark.parametrize("n", [1, 2, 3, 4, 9])
def test_directional_light_normalisation(n):
    """A white diffuse surface facing the light: exit radiance = T · L = rgb exactly,
    with T = (1/π) ∫ max(0, n·ω) y(ω) dω from an independent fine quadrature."""
    d = np.array([0.5, 0.5, -0.7]) / np.linalg.norm([0.5, 0.5, -0.7])
    rgb = np.array([1.0, 0.25, 3.0])
    Lc = L.directional_light(d * 3.0, rgb, n)  # need not be unit
    pts, w = _cap_quadrature(d, np.pi / 2, 40)  # hemisphere about d; the cosine is smooth there
    T = sh.project(pts, np.clip(pts @ d, 0, None) / np.pi, w, n)
    np.testing.assert_allclose(T @ Lc, rgb, rtol=1e-12)
    # s_n is the band-limited clamped cosine at its pole: π T(d) · y(d)
    assert abs(L.directional_normalisation(n) - np.pi * float(T @ sh.eval_sh(d, n))) < 1e-12


def test_constant_light_gives_white_surface_rgb():
    n = 4
    T = sh.rotate_zonal(sh.clamped_cosine_zonal(n), np.array([0.0, 1.0, 0.0])) / np.pi
    np.testing.assert_allclose(T @ L.constant_light((0.2, 0.4, 0.8), n), [0.2, 0.4, 0.8], rtol=1e-14)


def test_sun_and_sky_closed_form_against_quadrature():
    """The sky gradient is piecewise polynomial in z: Gauss-Legendre on each half is exact."""
    n = 8
    zen, hor, gnd = np.array([0.2, 0.4, 0.9]), np.array([0.8, 0.8, 0.9]), np.array([0.3, 0.2, 0.1])
    got = L.sun_and_sky(L.DEFAULT_SUN, n, sun_rgb=0.0, zenith_rgb=zen, horizon_rgb=hor, ground_rgb=gnd)
    x, wx = np.polynomial.legendre.leggauss(n + 2)
    m = 2 * n + 2
    ph = 2 * np.pi * (np.arange(m) + 0.5) / m
    pts, wts, vals = [], [], []
    for lo, hi in ((0.0, 1.0), (-1.0, 0.0)):
        z = lo + (hi - lo) * (x + 1) / 2
        s = np.sqrt(1 - z * z)
        pts.append(np.stack([np.outer(s, np.cos(ph)), np.outer(s, np.sin(ph)), np.outer(z, np.ones(m))],
                            -1).reshape(-1, 3))
        wts.append(np.repeat(wx * (hi - lo) / 2, m) * 2 * np.pi / m)
        zz = np.repeat(z, m)[:, None]
        vals.append(hor + (zen - hor) * zz if lo == 0.0 else np.repeat(gnd[None], len(zz), 0))
    ref = sh.project(np.concatenate(pts), np.concatenate(vals), np.concatenate(wts), n)
    np.testing.assert_allclose(got, ref, atol=CLOSED_FORM)
    # the sun disk is a cone of radiance sun_rgb / sin²α
    a = math.radians(2.0)
    sun = L.sun_and_sky((1, 0, 1), n, sun_half_angle=a, zenith_rgb=0, horizon_rgb=0, ground_rgb=0)
    np.testing.assert_allclose(sun, L.cone_light((1, 0, 1), a, np.array([3.0, 2.8, 2.5]) / math.sin(a) ** 2, n),
                               rtol=1e-13)


def test_procedural_images_project_to_their_closed_forms():
    n = 8
    img = L.procedural_sky(256, 512, sun_half_angle=math.radians(5))
    assert img.dtype == np.float32 and img.shape == (256, 512, 3) and (img >= 0).all()
    ref = L.sun_and_sky(L.DEFAULT_SUN, n, sun_half_angle=math.radians(5))
    assert np.abs(L.project_probe(img, n) - ref).max() <= PROCEDURAL_VS_ANALYTIC * np.abs(ref).max()
    img = L.procedural_studio(256, 512)
    ref = L.studio_light(n)
    assert np.abs(L.project_probe(img, n) - ref).max() <= PROCEDURAL_VS_ANALYTIC * np.abs(ref).max()
    np.testing.assert_array_equal(L.procedural_studio(256, 512), img)  # deterministic


def test_procedural_sun_energy_with_the_real_sun_size():
    """A 0.27° sun is smaller than a pixel: its coverage sub-sampling still keeps its energy."""
    img = L.procedural_sky(128, 256, zenith_rgb=0, horizon_rgb=0, ground_rgb=0)
    _, w = L.probe_directions(128, 256)
    a = L.SKY_DEFAULTS["sun_half_angle"]
    expect = np.array([3.0, 2.8, 2.5]) / math.sin(a) ** 2 * 2 * math.pi * (1 - math.cos(a))
    np.testing.assert_allclose((img * w[..., None]).sum(axis=(0, 1)), expect, rtol=5e-3)


def test_analytic_light_argument_errors():
    with pytest.raises(ValueError, match="rgb must be finite and >= 0"):
        L.constant_light((1, -1, 0), 2)
    with pytest.raises(ValueError, match="rgb must be a scalar or 3 values"):
        L.directional_light((0, 0, 1), (1, 1), 2)
    with pytest.raises(TypeError, match="unknown sky parameter"):
        L.sun_and_sky((0, 0, 1), 2, sun_color=1)
    with pytest.raises(ValueError, match="sun_half_angle"):
        L.sun_and_sky((0, 0, 1), 2, sun_half_angle=2.0)
    with pytest.raises(ValueError, match="2:1"):
        L.procedural_sky(10, 30)


# --- command line -----------------------------------------------------------------
def test_cli_probe_prints_coefficients_and_energy(tmp_path, capsys):
    f = np.zeros((4, 3))
    f[0] = (1.0, 2.0, 3.0)
    f[2] = (0.5, 0.0, -0.5)
    src = tmp_path / "in.exr"
    L.write_probe(src, L.reconstruct_probe(f, 64, 128) + 1.0, dtype="float")
    out = tmp_path / "bl.exr"
    assert main(["probe", str(src), "--bands", "2", "--write-exr", str(out), "--size", "32x16"]) == 0
    text = capsys.readouterr().out
    c = L.project_probe(L.load_probe(src), 2)
    assert f"{c[0, 1]:.6e}" in text and f"{c[2, 2]:.6e}" in text
    e = sh.band_energy(c)
    assert f"{e[1, 0]:.6e}" in text and "band energy" in text
    back = L.load_probe(out)
    assert back.shape == (16, 32, 3)
    np.testing.assert_allclose(back, L.reconstruct_probe(c, 16, 32), rtol=2e-3, atol=2e-3)  # half precision


@pytest.mark.parametrize("argv,msg", [
    (["--bands", "0"], "--bands must be >= 1"),
    (["--bands", "2", "--size", "32by16", "--write-exr", "o.exr"], "--size must look like WxH"),
    (["--bands", "2", "--size", "30x16", "--write-exr", "o.exr"], "2:1"),
    (["--bands", "2", "--layout", "angular"], "angular-map probe must be square"),
])
def test_cli_probe_one_line_errors(tmp_path, capsys, argv, msg):
    src = tmp_path / "in.exr"
    L.write_probe(src, np.ones((16, 32, 3)))
    argv = [a if a != "o.exr" else str(tmp_path / "o.exr") for a in argv]
    assert main(["probe", str(src)] + argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("prtbake: error:") and msg in err and "\n" not in err
    assert not (tmp_path / "o.exr").exists()


def test_cli_probe_missing_file(tmp_path, capsys):
    assert main(["probe", str(tmp_path / "none.exr"), "--bands", "2"]) == 2
    assert "probe file not found" in capsys.readouterr().err


# --- the mapping picture ----------------------------------------------------------
def test_mapping_study_draws_what_the_docs_say(tmp_path, capsys):
    pytest.importorskip("matplotlib")
    import csv

    assert main(["study", "mapping", "--quick", "-o", str(tmp_path)]) == 0
    png = tmp_path / "probe-mapping.png"
    assert png.stat().st_size < 200_000 and png.read_bytes()[:4] == b"\x89PNG"
    with open(tmp_path / "probe-mapping.csv") as f:
        rows = {(r["layout"], r["up"], r["world_axis"]): r for r in csv.DictReader(f)}
    H = 48
    # lat-long, --up y: +X in the first quarter, -Z in the centre, on the horizon
    r = rows[("latlong", "y", "+X")]
    assert abs(int(r["col"]) - H // 2) <= 1 and abs(int(r["row"]) - H // 2) <= 1
    r = rows[("latlong", "y", "-Z")]
    assert abs(int(r["col"]) - H) <= 1
    # angular, --up z: centre is -X, +Y left of it (seen from outside)
    r = rows[("angular", "z", "-X")]
    assert abs(int(r["col"]) - H // 2) <= 1 and abs(int(r["row"]) - H // 2) <= 1
    r = rows[("angular", "z", "+Y")]
    assert int(r["col"]) < H // 2 - 5 and abs(int(r["row"]) - H // 2) <= 1
    assert (ROOT_DOCS / "probe-mapping.png").stat().st_size < 200_000


ROOT_DOCS = Path(__file__).resolve().parents[1] / "docs"
