"""The numpy Radiance .hdr reader (prtbake.radiance) against files with known pixels and OpenCV.

Files are written three ways: by prtbake.radiance.write_hdr (flat and
new-style RLE), byte by byte here (old-style RLE markers, other orientations,
EXPOSURE, odd packets), and by OpenCV's encoder where it is installed (an
independent writer).  Real files from ../shared/data/probes are compared with
OpenCV's decoder, which uses the same RGBE → float conversion (Ward's rgbe.c),
so the two must agree bit for bit.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from prtbake import lighting as L
from prtbake.errors import PrtbakeError
from prtbake.radiance import float_to_rgbe, read_hdr, rgbe_to_float, write_hdr

DATA = Path(os.environ.get("PRTBAKE_DATA", Path(__file__).resolve().parents[1].parent / "shared" / "data"))
PROBES = DATA / "probes"
HEAD = b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n"


def _rgbe_pixels(H, W, seed=3):
    """(H, W, 4) uint8 RGBE pixels with runs (for the RLE paths) and random stretches."""
    rng = np.random.default_rng(seed)
    px = rng.integers(0, 256, size=(H, W, 4), dtype=np.uint8)
    px[..., 3] = rng.integers(120, 140, size=(H, W))
    px[:, W // 3:W // 3 + 9] = px[:, W // 3:W // 3 + 1]  # a run of 10 equal pixels on each row
    px[0, :, 3] = 0                                        # a zero row (e = 0 → black)
    px[..., :3][px[..., :3] == 1] = 2                      # no accidental old-style run markers
    return px


def test_rgbe_conversion_is_wards():
    rgbe = np.array([[128, 64, 0, 129], [255, 0, 1, 136], [7, 7, 7, 0]], np.uint8)
    got = rgbe_to_float(rgbe)
    np.testing.assert_array_equal(got, [[1.0, 0.5, 0.0], [255.0, 0.0, 1.0], [0.0, 0.0, 0.0]])
    x = np.array([[1.0, 0.5, 0.25], [3.0, 0.0, 1e-40], [0.7, 0.3, 1e-3]])
    back = rgbe_to_float(float_to_rgbe(x))
    # 8 mantissa bits of the largest channel: each channel within 2^(e−8) ≤ max/128 of its value
    assert np.all(np.abs(back - x) <= x.max(axis=-1, keepdims=True) / 128)
    assert float_to_rgbe(np.array([1e-40, 0.0, 0.0])).tolist() == [0, 0, 0, 0]  # below 1e-32: the zero pixel


@pytest.mark.parametrize("rle", [True, False])
def test_write_and_read_known_pixels(tmp_path, rle):
    H, W = 5, 40
    img = rgbe_to_float(_rgbe_pixels(H, W))
    p = tmp_path / "k.hdr"
    write_hdr(p, img, rle=rle)
    got = read_hdr(p)
    assert got.dtype == np.float32 and got.shape == (H, W, 3)
    np.testing.assert_array_equal(got, img)  # values that are exact RGBE pixels come back exactly
    if rle:
        assert p.stat().st_size < len(HEAD) + 20 + H * W * 4  # the run was encoded as a run


def test_rle_packets_written_by_hand(tmp_path):
    """New-style RLE: a run packet (count > 128) and literal packets, byte for byte."""
    W = 10
    planes = [bytes([128 + 6, 200, 4, 1, 2, 3, 4]),   # R: 6 × 200, then 1 2 3 4
              bytes([10]) + bytes(range(10)),          # G: 10 literal bytes
              bytes([128 + 10, 0]),                    # B: 10 × 0
              bytes([128 + 10, 129])]                  # E: 10 × 129 (scale 2^-7)
    data = HEAD + b"-Y 1 +X 10\n" + bytes([2, 2, 0, W]) + b"".join(planes)
    p = tmp_path / "h.hdr"
    p.write_bytes(data)
    got = read_hdr(p)[0]
    np.testing.assert_array_equal(got[:, 0], np.array([200] * 6 + [1, 2, 3, 4]) / 128)
    np.testing.assert_array_equal(got[:, 1], np.arange(10) / 128)
    np.testing.assert_array_equal(got[:, 2], 0)


def test_old_style_run_markers(tmp_path):
    """Flat scanline with (1, 1, 1, k) markers: repeat the previous pixel k << 8s times."""
    a, b = [10, 20, 30, 130], [40, 50, 60, 128]
    W = 2 + 3 + 1 + 256 + 2
    line = bytes(a) + bytes(b) + bytes([1, 1, 1, 3]) + bytes(a) + bytes([1, 1, 1, 0]) + bytes([1, 1, 1, 1]) \
        + bytes(b) + bytes(a)
    # a, b, b×3 (k=3), a, then (1,1,1,0) (1,1,1,1): 0 + (1 << 8) = 256 more a, then b, a
    p = tmp_path / "old.hdr"
    p.write_bytes(HEAD + f"-Y 1 +X {W}\n".encode() + line)
    got = read_hdr(p)[0]
    fa, fb = rgbe_to_float(np.array(a, np.uint8)), rgbe_to_float(np.array(b, np.uint8))
    want = [fa, fb, fb, fb, fb, fa] + [fa] * 256 + [fb, fa]
    np.testing.assert_array_equal(got, np.array(want))


@pytest.mark.parametrize("res,op", [
    ("-Y {H} +X {W}", lambda a: a),
    ("+Y {H} +X {W}", lambda a: a[::-1]),
    ("-Y {H} -X {W}", lambda a: a[:, ::-1]),
    ("+Y {H} -X {W}", lambda a: a[::-1, ::-1]),
    ("+X {W} -Y {H}", lambda a: a.transpose(1, 0, 2)),          # scanlines are columns, left to right
    ("-X {W} -Y {H}", lambda a: a[:, ::-1].transpose(1, 0, 2)),
    ("+X {W} +Y {H}", lambda a: a[::-1].transpose(1, 0, 2)),
    ("-X {W} +Y {H}", lambda a: a[::-1, ::-1].transpose(1, 0, 2)),
])
def test_every_orientation(tmp_path, res, op):
    """The file stores op(image) scanline by scanline; reading must give the image back, top row first."""
    H, W = 3, 5
    px = _rgbe_pixels(H, W, seed=11)
    stored = np.ascontiguousarray(op(px))
    p = tmp_path / "o.hdr"
    p.write_bytes(HEAD + res.format(H=H, W=W).encode() + b"\n" + stored.tobytes())
    np.testing.assert_array_equal(read_hdr(p), rgbe_to_float(px))


def test_exposure_and_colorcorr_divide(tmp_path):
    px = _rgbe_pixels(2, 8)
    head = (b"#?RADIANCE\n# a comment\nEXPOSURE=2\nEXPOSURE=0.5e1\nCOLORCORR=1 2 4\nGAMMA=2.2\n"
            b"FORMAT=32-bit_rle_rgbe\n\n")
    p = tmp_path / "e.hdr"
    p.write_bytes(head + b"-Y 2 +X 8\n" + px.tobytes())
    want = rgbe_to_float(px) / (10.0 * np.array([1, 2, 4], np.float32))
    np.testing.assert_allclose(read_hdr(p), want, rtol=1e-6)  # one float32 division


@pytest.mark.parametrize("data,msg", [
    (b"#?RADIANCE\nFORMAT=32-bit_rle_xyze\n\n-Y 1 +X 1\n\x00\x00\x00\x00", "32-bit_rle_xyze is not supported"),
    (HEAD + b"Y 1 X 1\n\x00\x00\x00\x00", "bad Radiance resolution line"),
    (HEAD + b"-Y 2 -Y 2\n", "bad Radiance resolution line"),
    (HEAD + b"-Y 2 +X 2\n\x00\x00\x00\x00", "truncated"),
    (HEAD + b"-Y 1 +X 8\n" + bytes([2, 2, 0, 9]), "wrong length"),
    (HEAD + b"-Y 1 +X 8\n" + bytes([2, 2, 0, 8, 128 + 9, 0]), "overruns its width"),
    (HEAD + b"-Y 1 +X 8\n" + bytes([2, 2, 0, 8, 0]), "bad run length"),
    (b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n", "no end"),
    (b"#?RADIANCE\nEXPOSURE=x\n\n-Y 1 +X 1\n\x00\x00\x00\x00", "bad Radiance header line"),
])
def test_bad_files_are_one_line_errors(tmp_path, data, msg):
    p = tmp_path / "bad.hdr"
    p.write_bytes(data)
    with pytest.raises(PrtbakeError, match=msg):
        read_hdr(p)
    with pytest.raises(PrtbakeError, match=msg):
        L.load_probe(p)


def test_load_probe_reads_hdr_without_any_extra(tmp_path):
    img = np.zeros((4, 8, 3))
    img[..., 0] = 1.0
    img[..., 1] = (np.arange(8) + 1)[None, :] / 16.0   # G grows to the right
    img[..., 2] = (np.arange(4) + 1)[:, None] / 8.0    # B grows downwards
    p = tmp_path / "t.hdr"
    write_hdr(p, img)
    got = L.load_probe(p, convention="pbrt-v2")  # the file's own pixel order
    # RGBE keeps 8 mantissa bits of the largest component (1.0 here): error ≤ 1/128.
    np.testing.assert_allclose(got, img, atol=1 / 128)


@pytest.mark.parametrize("rle", [True, False])
def test_files_written_by_opencv(tmp_path, rle):
    cv2 = pytest.importorskip("cv2", reason="OpenCV (the test extra) is the independent writer")
    img = rgbe_to_float(_rgbe_pixels(6, 48, seed=5))
    p = tmp_path / "cv.hdr"
    flags = [cv2.IMWRITE_HDR_COMPRESSION, cv2.IMWRITE_HDR_COMPRESSION_RLE if rle else cv2.IMWRITE_HDR_COMPRESSION_NONE]
    assert cv2.imwrite(str(p), np.ascontiguousarray(img[..., ::-1]), flags)
    ref = cv2.imread(str(p), cv2.IMREAD_ANYDEPTH | cv2.IMREAD_COLOR)[..., ::-1]
    np.testing.assert_array_equal(read_hdr(p), ref)


@pytest.mark.data
@pytest.mark.parametrize("name", ["probulator_pisa_256x128.hdr", "probulator_grace_256x128.hdr",
                                  "forest_slope_1k.hdr", "venice_sunset_1k.hdr", "studio_small_03_1k.hdr",
                                  "st_fagans_interior_1k.hdr"])
def test_real_files_match_opencv_bit_for_bit(name):
    p = PROBES / name
    if not p.is_file():
        pytest.skip(f"{p} not present (../shared/data is absent)")
    got = read_hdr(p)
    cv2 = pytest.importorskip("cv2", reason="OpenCV (the test extra) is the independent decoder")
    ref = cv2.imread(str(p), cv2.IMREAD_ANYDEPTH | cv2.IMREAD_COLOR)[..., ::-1]
    np.testing.assert_array_equal(got, ref)
    if name == "probulator_pisa_256x128.hdr":
        assert abs(float(got.max()) - 3.9375) < 1e-6  # the max the data README records
