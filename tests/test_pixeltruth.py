"""The per-pixel ground truth against closed forms: an integrating sphere lit through its opening."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from prtbake.cli import main
from prtbake.groundtruth import LUMINANCE
from prtbake.pixeltruth import pixel_ground_truth, relative_rmse
from prtbake.raycast import RayScene
from prtbake.render import Camera

#: the integrating-sphere identities hold on a polyhedral sphere (icosphere 3) to ~0.3 % of the mean
#: (tests/test_bake.py measures the same on the bake); 1 % leaves room for it
POLY_RTOL = 0.01


def _sphere(rho, cap_deg=50.0, subdiv=3):
    """A unit sphere, faces turned inward, its polar cap (face centroid z > cos cap) removed; open fraction f."""
    s = trimesh.creation.icosphere(subdivisions=subdiv)
    v, f = s.vertices, s.faces
    keep = v[f].mean(1)[:, 2] < np.cos(np.radians(cap_deg))
    inner = f[keep][:, ::-1]

    def area(ff):
        return 0.5 * np.linalg.norm(np.cross(v[ff[:, 1]] - v[ff[:, 0]], v[ff[:, 2]] - v[ff[:, 0]]), axis=1)

    used = np.unique(inner)
    normals = -v / np.linalg.norm(v, axis=1, keepdims=True)
    return v, inner, normals, np.full((len(v), 3), rho), 1.0 - area(inner).sum() / area(f).sum(), used


def _truth(rho, bounces, samples=64, seed=1, workers=None, size=24):
    v, f, n, a, open_frac, _ = _sphere(rho)
    # looking down into the sphere through its opening (radius sin 50° at z = cos 50°): every ray gets in
    cam = Camera(eye=(0.0, 0.0, 3.0), target=(0.0, 0.0, 0.0), up=(0.0, 1.0, 0.0), fov=20.0, width=size, height=size)
    probe = np.ones((16, 32, 3))  # constant radiance 1: the opening is a cap of radiance 1
    pt = pixel_ground_truth(RayScene(v, f), v, f, n, a, probe, cam, up="z", samples=samples, bounces=bounces,
                            seed=seed, workers=workers)
    return pt, open_frac


def _mean_and_se(pt):
    y = pt.image[pt.mask].astype(np.float64) @ LUMINANCE
    d = pt.half_difference[pt.mask].astype(np.float64) @ LUMINANCE
    return float(y.mean()), float(np.sqrt(np.mean(d**2) / len(d)))


@pytest.mark.parametrize("bounces", [0, 1, 3])
def test_integrating_sphere_per_pixel(bounces):
    """From any point inside a sphere the form factor to a region is its area over 4πR², so light entering
    through an opening of fraction f gives every point the direct radiance ρ f L, and each bounce multiplies
    the mean by q = ρ(1 − f): B = ρ f L (1 + q + … + q^K) at every pixel.  A π or 4 slip in either the
    direct estimator or the path weights fails it; so does a path that counts the sky twice."""
    rho = 0.6
    pt, f = _truth(rho, bounces)
    assert pt.mask.all() and pt.bounces == bounces and (pt.paths > 0) == (bounces > 0)
    q = rho * (1.0 - f)
    expect = rho * f * sum(q**k for k in range(bounces + 1))
    mean, se = _mean_and_se(pt)
    # the mean over pixels: the truth's own standard error (4 of it) plus the polyhedral sphere's
    assert abs(mean - expect) <= 4 * se + POLY_RTOL * expect, (mean, expect, se)
    # the per-pixel noise estimate is honest: the spread about the closed form is what it says
    y = pt.image[pt.mask].astype(np.float64) @ LUMINANCE
    d = pt.half_difference[pt.mask].astype(np.float64) @ LUMINANCE
    ratio = np.sqrt(np.mean((y - expect) ** 2)) / np.sqrt(np.mean(d**2))
    assert 0.7 < ratio < 1.5, ratio


def test_deterministic_for_any_worker_count_and_seeded():
    a, _ = _truth(0.5, 2, samples=16, workers=1)
    b, _ = _truth(0.5, 2, samples=16, workers=2)
    c, _ = _truth(0.5, 2, samples=16, seed=2)
    assert np.array_equal(a.image, b.image) and np.array_equal(a.half_difference, b.half_difference)
    assert not np.array_equal(a.image, c.image)


def test_relative_rmse_takes_the_truths_noise_out():
    """Against a second independent truth, the denoised error of a noisy estimate is near 0."""
    pt, f = _truth(0.6, 0, samples=16)
    other, _ = _truth(0.6, 0, samples=16, seed=7)
    raw = relative_rmse(other.image, pt, denoise=False)
    den = relative_rmse(other.image, pt)
    assert den < raw
    # the other image's own noise remains (one half of it, as the truth's is removed): about raw/√2
    assert den == pytest.approx(raw / np.sqrt(2), rel=0.35)
    with pytest.raises(ValueError, match="shape"):
        relative_rmse(other.image[:2], pt)


@pytest.mark.parametrize("kw, match", [
    (dict(samples=3), "samples must be an integer >= 4"),
    (dict(samples=10, paths=3), "paths must be an even integer"),
    (dict(samples=9), "even"),
    (dict(bounces=-1), "bounces must be an integer >= 0"),
    (dict(seed=-1), "seed must be an integer >= 0"),
])
def test_bad_arguments(kw, match):
    v, f, n, a, _, _ = _sphere(0.5, subdiv=1)
    cam = Camera(eye=(0.0, 0.0, 3.0), target=(0.0, 0.0, 0.0), up=(0.0, 1.0, 0.0), width=4, height=4)
    args = dict(samples=8, bounces=1)
    args.update(kw)
    with pytest.raises(ValueError, match=match):
        pixel_ground_truth(RayScene(v, f), v, f, n, a, np.ones((4, 8, 3)), cam, up="z", **args)


def test_render_ground_truth_cli(tmp_path, capsys):
    from prtbake.image import read_exr

    mesh = tmp_path / "m.ply"
    tm = trimesh.creation.icosphere(subdivisions=2)
    tm.export(mesh)
    tf = tmp_path / "t.npz"
    assert main(["bake", str(mesh), "-o", str(tf), "--samples", "16", "--quiet"]) == 0
    out, noise = tmp_path / "gt.exr", tmp_path / "noise.exr"
    assert main(["render", str(tf), "--probe", "constant:rgb=1", "-o", str(out), "--ground-truth"]) == 2
    assert "analytic light" in capsys.readouterr().err and not out.exists()
    probe = tmp_path / "white.exr"
    from prtbake.image import write_exr

    write_exr(probe, np.ones((16, 32, 3), np.float32))
    args = ["render", str(tf), "--probe", str(probe), "--size", "32x24", "--background", "black"]
    assert main([*args, "-o", str(out), "--gt-samples", "8"]) == 2
    assert "--gt-samples needs --ground-truth" in capsys.readouterr().err
    assert main([*args, "-o", str(out), "--ground-truth", "--gt-samples", "7"]) == 2
    assert main([*args, "-o", str(out), "--ground-truth", "--gt-samples", "16", "--gt-noise", str(noise)]) == 0
    img, nz = read_exr(out), read_exr(noise)
    assert "ground truth: 16 samples, 0 bounces" in capsys.readouterr().out
    hit = img[..., 1] > 0
    # an open convex white sphere under radiance 1 reflects its albedo (0.8 by default) exactly: ρ L
    assert hit.sum() > 50
    assert img[hit].mean() == pytest.approx(0.8, abs=4 * float(np.sqrt(np.mean(nz[hit] ** 2) / hit.sum())) + 0.01)
