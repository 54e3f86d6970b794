"""The radius of a probe's compact light: the disk whose penumbra is as wide as the light's own.

Synthetic probes hold uniform disks of known radius drawn by sub-sampled
coverage (:func:`prtbake.lighting.procedural_sky`) at several resolutions;
the light's own penumbra width is measured by an independent route, random
directions drawn inside its pixels, against the estimator's grid of
sub-samples.
"""

import math

import numpy as np
import pytest

from prtbake.lighting import Lighting, procedural_sky, project_probe
from prtbake.lighting.compact import DISK_PENUMBRA_WIDTH, find_compact_lights
from prtbake.lighting.geometry import latlong_row_solid_angle

SUN = np.array([-0.4, 0.5, 0.6]) / np.linalg.norm([-0.4, 0.5, 0.6])
#: slack of the estimator's own quadrature (8 × 8 points a pixel for a small light, one for a large
#: one, and linear interpolation between the projected points' cumulative weights), in pixels
QUADRATURE_PX = 0.05


def _light(img):
    cand = find_compact_lights(Lighting(project_probe(img, 4, up="y"), img, "y", "synthetic"))
    assert len(cand.lights) == 1
    return cand


@pytest.mark.parametrize("H", [64, 128, 256, 512])
@pytest.mark.parametrize("degrees", [2.0, 5.0, 12.0])
def test_a_resolved_disk_gets_its_own_radius(H, degrees):
    """A disk of radius α at least ~0.7 pixel: the estimate is α, widened only by the pixels' blur.

    The probe holds the disk averaged over each pixel, and the truth samples
    each pixel uniformly: the disk's flux profile across an edge convolved
    with a pixel's (a box at most √2 pixels wide, variance ≤ px²/6).  To
    first order in that variance the profile's spread σ = α/2 grows by
    px²/(12 σ) = px²/(6 α), and the 10–90 % width scales with σ, so the
    radius grows by at most 2 · px²/(6 α) = px²/(3 α) — and never shrinks.
    """
    px = math.pi / H
    a = math.radians(degrees)
    li = _light(procedural_sky(H, 2 * H, sun_direction=SUN, sun_half_angle=a)).lights[0]
    assert -QUADRATURE_PX * px <= li.radius - a <= px * px / (3 * a) + QUADRATURE_PX * px


def _sampled_width(cand, n: int, rng) -> float:
    """The light's 10–90 % penumbra width averaged over edge directions, from n random directions in its pixels.

    Pixels are drawn in proportion to their excess luminance × solid angle,
    and a direction uniformly by solid angle inside the pixel (cos θ uniform,
    φ uniform): the light as the per-pixel truth samples it.
    """
    H, W = cand.shape
    idx, excess = cand.regions[0]
    lum = excess @ np.array([0.2126, 0.7152, 0.0722])
    r, c = np.divmod(idx, W)
    p = lum * latlong_row_solid_angle(H, W)[r]
    pick = rng.choice(len(idx), size=n, p=p / p.sum())
    z0, z1 = np.cos(np.pi * r[pick] / H), np.cos(np.pi * (r[pick] + 1) / H)
    z = z0 + (z1 - z0) * rng.random(n)
    phi = 2 * np.pi * (c[pick] + rng.random(n)) / W
    s_ = np.sqrt(1 - z * z)
    d = np.stack([s_ * np.cos(phi), s_ * np.sin(phi), z], axis=1)
    s = cand.lights[0].direction
    t = np.cross(s, [1.0, 0.0, 0.0])
    t /= np.linalg.norm(t)
    b = np.cross(s, t)
    ang = np.arccos(np.clip(d @ s, -1, 1))
    psi = np.arctan2(d @ b, d @ t)
    widths = []
    for al in np.pi * np.arange(16) / 16:
        proj = ang * np.cos(psi - al)
        q10, q90 = np.quantile(proj, [0.1, 0.9])
        widths.append(q90 - q10)
    return float(np.mean(widths))


@pytest.mark.parametrize("H", [64, 128, 256])
def test_a_sub_pixel_sun_gets_the_width_of_its_pixels(H):
    """The real sun (0.27°) is smaller than a pixel at these resolutions: its light is the pixels that hold it.

    The estimated disk's penumbra width must be the pixels' own, measured
    with 200 000 random directions (10 % and 90 % quantiles: their standard
    error is √(0.09 / n) / density ≈ 0.1 % of the width, averaged over 16
    directions); 2 % covers that and the estimator's grid of 8 × 8 points a
    pixel (a point's weight moves a quantile by at most 1/128 of a pixel).
    """
    img = procedural_sky(H, 2 * H, sun_direction=SUN)
    cand = _light(img)
    width = _sampled_width(cand, 200_000, np.random.default_rng(3))
    assert DISK_PENUMBRA_WIDTH * cand.lights[0].radius == pytest.approx(width, rel=0.02)
    assert cand.lights[0].radius < 2 * math.pi / H  # still a pixel's footprint, not a spread-out blob


def test_a_sun_on_a_pixel_boundary_keeps_its_width():
    """The demo's sky probe: its sun straddles two pixel columns (two pixels wide, about one high).

    The flux's second moment gave a disk narrower than that footprint's
    average penumbra (its 10–90 % width 0.80 of the truth's across the
    sphere's shadow); the estimate now matches the pixels' own, measured
    independently as above.
    """
    from prtbake.scenes import load_lighting, load_scene, scenes_dir

    scene = load_scene(scenes_dir() / "sphere.toml")
    cand = find_compact_lights(load_lighting(scene, 4, window="none"))
    width = _sampled_width(cand, 200_000, np.random.default_rng(4))
    assert DISK_PENUMBRA_WIDTH * cand.lights[0].radius == pytest.approx(width, rel=0.02)

