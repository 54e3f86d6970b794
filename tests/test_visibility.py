"""Visibility maps (prtbake.visibility): the equal-area octahedral map, the disk lookup, and storage."""

import math

import numpy as np
import pytest

from prtbake.errors import PrtbakeError
from prtbake.transfer import TransferFile, load_transfer, mesh_hash, save_transfer
from prtbake.visibility import (MAX_RES, VisibilityMaps, bilinear_weights, cell_directions, cell_spacing,
                                cell_weights, disk_points, map_bytes, octa_decode, octa_encode, pack_bits, wrap_cell)


def _sphere_dirs(n, seed):
    d = np.random.default_rng(seed).normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def test_encode_decode_round_trip():
    d = _sphere_dirs(20000, 1)
    uv = octa_encode(d)
    assert uv.min() >= 0.0 and uv.max() <= 1.0
    # both maps are a few float64 operations (sqrt, arctan, cos/sin) deep: 1e-12 is 10^4 ulps of margin
    np.testing.assert_allclose(octa_decode(uv), d, atol=1e-12)
    g = (np.arange(17) + 0.5) / 17
    uu, vv = np.meshgrid(g, g)
    uv = np.stack([uu.ravel(), vv.ravel()], axis=1)
    np.testing.assert_allclose(octa_encode(octa_decode(uv)), uv, atol=1e-12)
    # the poles and the axes land where the layout says
    np.testing.assert_allclose(octa_encode(np.array([[0, 0, 1.0], [1.0, 0, 0], [0, 1.0, 0]])),
                               [[0.5, 0.5], [1.0, 0.5], [0.5, 1.0]], atol=1e-15)


def test_cells_have_equal_solid_angle():
    """Every cell is 4π/res² of the sphere: the cell counts of uniform directions are multinomial-flat."""
    res = 16
    n = 256 * 400  # 400 expected per cell
    uv = octa_encode(_sphere_dirs(n, 2))
    ij = np.minimum((uv * res).astype(np.int64), res - 1)
    counts = np.bincount(ij[:, 1] * res + ij[:, 0], minlength=res * res)
    expected = n / res**2
    chi2 = float(((counts - expected) ** 2 / expected).sum())
    # 255 degrees of freedom: mean 255, sd √510 ≈ 22.6; 255 + 6 sd has a false-failure chance below 1e-8,
    # while an octahedral map that is not equal-area (cell areas differing by 2x) gives chi² in the 10^4s
    assert chi2 < 255 + 6 * math.sqrt(2 * 255)
    # the decoded cell centres are unit vectors, each inside its own cell
    c = cell_directions(res)
    np.testing.assert_allclose(np.linalg.norm(c, axis=1), 1.0, atol=1e-14)
    ij = np.minimum((octa_encode(c) * res).astype(np.int64), res - 1)
    assert np.array_equal(ij[:, 1] * res + ij[:, 0], np.arange(res * res))


def test_wrap_is_continuous_across_the_seams():
    """A cell folded across the square's edge is the cell on the other side of the seam on the sphere."""
    res = 8
    c = cell_directions(res)
    h = cell_spacing(res)
    for iu, iv in ((-1, 2), (res, 5), (3, -1), (6, res), (-1, -1), (res, res)):
        wu, wv = wrap_cell(np.array([iu]), np.array([iv]), res)
        # the folded neighbour's centre is as near its in-map neighbour as a neighbour is (about a spacing)
        near = (min(max(iu, 0), res - 1), min(max(iv, 0), res - 1))
        j, jn = int(wv[0]) * res + int(wu[0]), near[1] * res + near[0]
        assert 0 <= j < res * res
        assert math.acos(np.clip(c[j] @ c[jn], -1, 1)) < 2.0 * h


def _neighbour_reach(res):
    """The largest angle from a direction to the centres its bilinear interpolation reads (measured)."""
    d = _sphere_dirs(100000, 3)
    cells, _ = bilinear_weights(d, res)
    c = cell_directions(res)
    ang = np.arccos(np.clip(np.einsum("nkj,nj->nk", c[cells], d), -1.0, 1.0))
    return float(ang.max())


@pytest.mark.parametrize("res", [16, 32, 64])
def test_lookup_against_a_half_space(res):
    """A horizon (great circle) through the light's disk: the lookup is bracketed by the exact fraction.

    The map's bit of a cell is its centre's, so the bilinear value at a
    point whose distance to the horizon exceeds ``reach`` (the farthest any
    of its four cell centres can be) is exact; points nearer lie in [0, 1].
    Over the same disk points, the lookup must therefore lie between the
    fraction of points more than ``reach`` above the horizon and the
    fraction of points above −reach: a bracket that follows from the map's
    geometry alone, with no tuned constant.
    """
    reach = _neighbour_reach(res)
    h = cell_spacing(res)
    # the bilinear footprint is local: equal-area cells stretch to about twice their spacing along the
    # equator near the axes (measured reach 2.15-2.3 spacings at res 16-64), while a wrong fold across a
    # seam would reach across the sphere
    assert reach < 3.0 * h
    horizon_normals = _sphere_dirs(6, 4)
    c = cell_directions(res)
    for nh in horizon_normals:
        m = VisibilityMaps(pack_bits((c @ nh > 0)[None]), res)
        t = np.cross(nh, [0.3, 0.5, 0.8])
        t /= np.linalg.norm(t)
        for radius in (0.004, 0.1, 0.3):
            for delta in np.linspace(-1.2, 1.2, 9) * max(radius, 2 * h):
                s = math.cos(delta) * t + math.sin(delta) * nh  # the disk's centre, delta above the horizon
                got = float(m.lookup(s, radius)[0])
                pts = disk_points(s, radius, res)
                dist = np.arcsin(np.clip(pts @ nh, -1, 1))
                lo, hi = float(np.mean(dist > reach)), float(np.mean(dist > -reach))
                # float64 sums of at most 4 x 64 weights: 1e-12 of rounding
                assert lo - 1e-12 <= got <= hi + 1e-12, (radius, delta, lo, got, hi)
                if radius >= 2 * reach:  # the analytic (plane) segment fraction agrees within the bracket
                    x = min(max(delta / radius, -1.0), 1.0)
                    exact = 0.5 + (x * math.sqrt(1 - x * x) + math.asin(x)) / math.pi
                    # the disk's 64-point quadrature of a segment: the bracket's width plus 1/8 for the
                    # sunflower pattern's coverage of a chord (its points are ~1/8 of the disk apart)
                    assert abs(got - exact) <= (hi - lo) + 0.125, (radius, delta, got, exact)


def test_a_sun_smaller_than_a_cell_is_interpolated_not_a_staircase():
    res = 32
    c = cell_directions(res)
    nh = np.array([0.2, -0.4, 0.9])
    nh /= np.linalg.norm(nh)
    m = VisibilityMaps(pack_bits((c @ nh > 0)[None]), res)
    t = np.cross(nh, [1.0, 0, 0])
    t /= np.linalg.norm(t)
    h = cell_spacing(res)
    deltas = np.linspace(-2 * h, 2 * h, 81)
    vals = np.array([m.lookup(math.cos(dl) * t + math.sin(dl) * nh, 0.00465)[0] for dl in deltas])
    assert vals[0] == 0.0 and vals[-1] == 1.0
    inner = (vals > 0.02) & (vals < 0.98)
    assert inner.sum() >= 10  # a ramp a cell or so wide, sampled at h/20: at least 10 samples inside it
    assert np.all(np.diff(vals) >= -1e-12)  # monotone across the edge (weights sum to 1; 1e-12 rounding)


def test_weights_sum_to_one_and_lookup_is_their_product():
    res = 24
    rng = np.random.default_rng(5)
    vis = rng.random((7, res * res)) < 0.5
    m = VisibilityMaps(pack_bits(vis), res)
    assert m.bits.shape == (7, map_bytes(res))
    assert np.array_equal(m.unpack(), vis)
    for s, r in ((_sphere_dirs(1, 6)[0], 0.0), (_sphere_dirs(1, 7)[0], 0.2)):
        cells, w = cell_weights(res, s, r)
        # ≤ 4·64 non-negative float64 terms summed: 1e-12 relative
        assert w.min() > 0 and abs(w.sum() - 1.0) < 1e-12
        # the same terms summed in another order (per byte of the map): at most 256 terms in [0, 1],
        # so 256 ulps of 1 (6e-14) bound the difference
        np.testing.assert_allclose(m.lookup(s, r), vis[:, cells].astype(float) @ w, rtol=0, atol=6e-14)
        np.testing.assert_array_equal(m.lookup(s, r, index=[3, 1]), m.lookup(s, r)[[3, 1]])
    many = m.lookup_many(_sphere_dirs(3, 8), [0.0, 0.05, 0.3])
    assert many.shape == (7, 3) and many.min() >= 0 and many.max() <= 1
    np.testing.assert_array_equal(many[:, 1], m.lookup(_sphere_dirs(3, 8)[1], 0.05))


def test_bad_maps_and_arguments():
    with pytest.raises(ValueError, match="res must be between"):
        VisibilityMaps(np.zeros((1, 2), np.uint8), MAX_RES + 1)
    with pytest.raises(ValueError, match="expected"):
        VisibilityMaps(np.zeros((1, 3), np.uint8), 4)
    with pytest.raises(TypeError, match="uint8"):
        VisibilityMaps(np.zeros((1, 2), np.float32), 4)
    m = VisibilityMaps(np.zeros((1, 2), np.uint8), 4)
    with pytest.raises(ValueError, match="radius"):
        m.lookup([0, 0, 1], -0.1)
    with pytest.raises(ValueError, match="non-zero"):
        m.lookup([0, 0, 0], 0.1)


def _tf(vis=None):
    v = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    f = np.array([[0, 1, 2], [0, 2, 3]])
    meta = {"format": "prtbake-transfer", "format_version": 1, "n_bands": 2, "mode": "shadowed", "bounces": 0,
            "samples": 16, "sampler": "sobol", "seed": 0, "up": "y", "sh_convention": "real-noCS-l(l+1)+m",
            "prtbake_version": "test", "mesh_hash": mesh_hash(v, f), "source": "test"}
    if vis is not None:
        meta["visibility"] = vis.meta
    rng = np.random.default_rng(9)
    return TransferFile(transfer=rng.random((4, 4)).astype(np.float32), vertices=v, faces=f,
                        normals=np.tile([0.0, 0, 1], (4, 1)), albedo=np.full((4, 3), 0.5, np.float32),
                        vertex_node=np.zeros(4, np.int64), vertex_index=np.arange(4), meta=meta, visibility=vis)


@pytest.mark.parametrize("suffix", [".npz", ".glb"])
def test_transfer_file_round_trip(tmp_path, suffix):
    rng = np.random.default_rng(10)
    vis = VisibilityMaps(pack_bits(rng.random((4, 13 * 13)) < 0.3), 13)
    p = save_transfer(tmp_path / f"t{suffix}", _tf(vis))
    back = load_transfer(p)
    assert back.visibility is not None and back.visibility.res == 13
    assert np.array_equal(back.visibility.bits, vis.bits)
    assert back.meta["visibility"]["layout"] == "octahedral" and back.meta["visibility"]["res"] == 13
    plain = load_transfer(save_transfer(tmp_path / f"plain{suffix}", _tf()))
    assert plain.visibility is None and "visibility" not in plain.meta
    if suffix == ".npz":
        with np.load(tmp_path / "plain.npz") as z:
            assert "visibility" not in z.files


def test_inconsistent_visibility_in_a_file_is_refused(tmp_path):
    rng = np.random.default_rng(11)
    vis = VisibilityMaps(pack_bits(rng.random((4, 64)) < 0.5), 8)
    p = save_transfer(tmp_path / "t.npz", _tf(vis))
    with np.load(p) as z:
        d = {k: z[k] for k in z.files}
    d["visibility"] = d["visibility"][:, :5]
    np.savez(tmp_path / "bad.npz", **d)
    with pytest.raises(PrtbakeError, match=r"visibility has shape \(4, 5\), expected \(4, 8\)"):
        load_transfer(tmp_path / "bad.npz")
    del d["visibility"]
    np.savez(tmp_path / "gone.npz", **d)
    with pytest.raises(PrtbakeError, match="does not hold"):
        load_transfer(tmp_path / "gone.npz")
    bad = _tf(vis)
    bad.meta["visibility"] = {"layout": "cube", "res": 8}
    with pytest.raises(PrtbakeError, match="layout 'cube' is unknown"):
        save_transfer(tmp_path / "x.npz", bad)
    assert not (tmp_path / "x.npz").exists()
