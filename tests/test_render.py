"""Camera, probe lookups, barycentric rendering, images, and the ground-truth renderer."""

import numpy as np
import pytest

from prtbake import lighting
from prtbake.errors import PrtbakeError
from prtbake.groundtruth import ProbeSampler, ground_truth_radiance
from prtbake.image import contact_sheet, read_exr, srgb_encode, tonemap, to_display, write_exr, write_image, write_png
from prtbake.raycast import RayScene
from prtbake.relight import rotation_matrix
from prtbake.render import (Camera, constant_background, frame_mesh, latlong_lookup, latlong_pixel,
                            probe_background, render, sh_background, world_to_sh)

#: float64 trigonometry round trips (arccos/atan2 of a unit vector): ~1e-12 in
#: pixel units even for 512-wide images.
PIXEL_TOL = 1e-9
#: Embree barycentrics are float32 ratios (test_raycast.UV_TOL = 1e-4): a linear
#: function of position interpolated from them is good to ~1e-5 of its range.
INTERP_TOL = 1e-4
#: Monte-Carlo checks: |estimate − exact| ≤ MC_SIGMAS × the estimate's own
#: standard error (seeded, so the test is deterministic; 5σ never trips by
#: chance and still catches a factor-of-π or a missing cosine at once).
MC_SIGMAS = 5.0


def _quad(z=0.0, size=2.0):
    """Two triangles of the square [-1, 1]² at height z, facing +z."""
    h = size / 2
    v = np.array([[-h, -h, z], [h, -h, z], [h, h, z], [-h, h, z]], dtype=np.float64)
    f = np.array([[0, 1, 2], [0, 2, 3]])
    return v, f


# ----------------------------------------------------------------------------
# frames and lat-long lookups
# ----------------------------------------------------------------------------
def test_world_to_sh_is_the_conventions_permutation():
    P = world_to_sh("y")
    assert np.array_equal(P @ [0, 1, 0], [0, 0, 1])  # +Y world is the SH pole
    assert np.array_equal(P @ [0, 0, 1], [1, 0, 0])  # +Z world is +x_sh
    assert np.linalg.det(P) == pytest.approx(1.0)
    d = np.random.default_rng(0).normal(size=(5, 3))
    assert np.allclose(d @ P.T, lighting.to_sh_frame(d, "y"))
    assert np.array_equal(world_to_sh("z"), np.eye(3))
    with pytest.raises(ValueError, match="up"):
        world_to_sh("x")


@pytest.mark.parametrize("H", [4, 17, 256])
def test_latlong_pixel_inverts_the_pixel_centres(H):
    dirs, _ = lighting.probe_directions(H, 2 * H, "latlong")
    r, c = latlong_pixel(dirs, H, 2 * H)
    rr, cc = np.meshgrid(np.arange(H), np.arange(2 * H), indexing="ij")
    assert np.abs(r - rr).max() < PIXEL_TOL
    assert np.abs(c - cc).max() < PIXEL_TOL


def test_latlong_lookup_returns_the_pixel_at_its_centre():
    img = np.random.default_rng(1).random((8, 16, 3)).astype(np.float32)
    dirs, _ = lighting.probe_directions(8, 16, "latlong")
    assert np.array_equal(latlong_lookup(img, dirs, interpolation="nearest"), img)
    assert np.allclose(latlong_lookup(img, dirs), img, atol=1e-6)
    # bilinear wraps in azimuth: halfway between the last and first column
    d = np.array([[np.sin(np.pi * 4.5 / 8), 0.0, np.cos(np.pi * 4.5 / 8)]])  # φ = 0 on row 4
    assert np.allclose(latlong_lookup(img, d)[0], 0.5 * (img[4, 0] + img[4, 15]), atol=1e-6)


def test_probe_background_turns_the_light_by_R():
    """A light that came from d comes from R d: background(P⁻¹ R d) = L(d)."""
    img = np.random.default_rng(2).random((8, 16, 3)).astype(np.float32)
    dirs, _ = lighting.probe_directions(8, 16, "latlong")
    d = dirs.reshape(-1, 3)
    R = rotation_matrix(37.0, -20.0, 11.0)
    for up in ("y", "z"):
        P = world_to_sh(up)
        bg = probe_background(img, up=up, rotation=R, interpolation="nearest")
        world = (R @ d.T).T @ P  # P⁻¹ = Pᵀ, rows
        assert np.array_equal(bg(world), img.reshape(-1, 3).astype(np.float64))


def test_sh_background_agrees_with_the_band_limited_image():
    # a band-3 light that stays positive (so the background's clamp at 0 never acts)
    L = lighting.sun_and_sky(lighting.DEFAULT_SUN, 3) + lighting.constant_light(3.0, 3)
    img = lighting.reconstruct_probe(L, 64, 128).astype(np.float32)
    assert img.min() > 0
    R = rotation_matrix(60.0, 10.0, 0.0)
    d = np.random.default_rng(3).normal(size=(200, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    a = sh_background(L, up="y", rotation=R)(d)
    b = probe_background(img, up="y", rotation=R)(d)
    # bilinear interpolation of a band-3 image on a 64-row grid: O((π/64)²) of its curvature in the
    # interior (~1e-3 here), O(π/128) of its slope in the half-rows at the poles where it clamps
    assert np.median(np.abs(a - b)) < 1e-3 * np.abs(a).max()
    assert np.abs(a - b).max() < 1e-2 * np.abs(a).max()


# ----------------------------------------------------------------------------
# camera
# ----------------------------------------------------------------------------
def test_camera_rays_span_the_field_of_view():
    cam = Camera(eye=(0, 0, 5), target=(0, 0, 0), up=(0, 1, 0), fov=40.0, width=8, height=6)
    o, d = cam.rays()
    assert o.shape == d.shape == (48, 3)
    assert np.allclose(np.linalg.norm(d, axis=1), 1)
    d = d.reshape(6, 8, 3)
    assert (d[0, :, 1] > 0).all() and (d[-1, :, 1] < 0).all()  # row 0 is the top
    assert (d[:, 0, 0] < 0).all() and (d[:, -1, 0] > 0).all()  # column 0 is the left
    # pixel centres sit half a pixel inside the edges of the vertical fov
    # image-plane coordinates (d·u, d·r)/(d·f) of pixel centres: half a pixel inside the fov's edges
    t = np.tan(np.radians(20.0))
    assert np.allclose(d[0, :, 1] / -d[0, :, 2], t * (1 - 1 / 6), rtol=1e-12)
    assert np.allclose(d[:, -1, 0] / -d[:, -1, 2], t * 8 / 6 * (1 - 1 / 8), rtol=1e-12)


def test_camera_rejects_bad_input():
    with pytest.raises(ValueError, match="fov"):
        Camera(eye=(0, 0, 1), target=(0, 0, 0), fov=180)
    with pytest.raises(ValueError, match="differ"):
        Camera(eye=(0, 0, 0), target=(0, 0, 0))
    with pytest.raises(ValueError, match="parallel"):
        Camera(eye=(0, 5, 0), target=(0, 0, 0), up=(0, 1, 0))
    with pytest.raises(ValueError, match="width"):
        Camera(eye=(0, 0, 1), target=(0, 0, 0), width=0)


@pytest.mark.parametrize("up", ["y", "z"])
def test_frame_mesh_keeps_every_vertex_in_view(up):
    v = np.random.default_rng(4).normal(size=(500, 3)) * [3.0, 1.0, 0.5] + [10, -2, 4]
    cam = frame_mesh(v, up=up, width=160, height=120)
    f, r, u = cam.basis()
    rel = v - np.asarray(cam.eye)
    depth = rel @ f
    assert (depth > 0).all()
    t = np.tan(np.radians(cam.fov) / 2)
    x, y = (rel @ r) / depth / (t * 160 / 120), (rel @ u) / depth / t
    assert np.abs(x).max() < 1 and np.abs(y).max() < 1
    assert max(np.abs(x).max(), np.abs(y).max()) > 0.5  # and it is not tiny


# ----------------------------------------------------------------------------
# rendering
# ----------------------------------------------------------------------------
def test_render_interpolates_vertex_radiance_barycentrically():
    v, f = _quad()
    scene = RayScene(v, f)
    lin = np.array([0.3, -0.2, 0.0])  # a linear function of position is interpolated exactly
    B = np.stack([1 + v @ lin, 2 + 0.5 * v[:, 0], 0.5 + 0 * v[:, 0]], axis=1)
    cam = Camera(eye=(0.1, -0.2, 3.0), target=(0, 0, 0), up=(0, 1, 0), fov=30, width=40, height=30)
    img = render(scene, f, B, cam, constant_background((7, 8, 9)))
    o, d = cam.rays()
    t = -o[:, 2] / d[:, 2]
    p = o + t[:, None] * d
    inside = (np.abs(p[:, 0]) < 1) & (np.abs(p[:, 1]) < 1)
    expect = np.where(inside[:, None], np.stack([1 + p @ lin, 2 + 0.5 * p[:, 0], 0.5 + 0 * p[:, 0]], axis=1),
                      [7, 8, 9]).reshape(30, 40, 3)
    edge = np.abs(np.abs(p[:, :2]).max(axis=1) - 1).reshape(30, 40) < 0.02  # silhouette pixels
    assert inside.mean() > 0.3
    assert img.dtype == np.float32 and img.shape == (30, 40, 3)
    assert np.abs(img - expect)[~edge].max() < INTERP_TOL


def test_render_checks_its_arguments():
    v, f = _quad()
    scene = RayScene(v, f)
    cam = Camera(eye=(0, 0, 3), target=(0, 0, 0))
    with pytest.raises(ValueError, match="vertex_radiance"):
        render(scene, f, np.zeros((4, 2)), cam)
    with pytest.raises(ValueError, match="vertex_radiance has 3 rows"):
        render(scene, f, np.zeros((3, 3)), cam)


# ----------------------------------------------------------------------------
# images
# ----------------------------------------------------------------------------
def test_tonemap_and_srgb():
    x = np.array([0.0, 0.5, 1.0, 4.0, np.inf, np.nan]).reshape(1, 2, 3)
    assert np.allclose(tonemap(x, method="clip").ravel(), [0, 0.5, 1, 1, 1, 0])
    assert np.allclose(tonemap(x, method="reinhard").ravel(), [0, 1 / 3, 0.5, 0.8, 1, 0])
    assert np.allclose(tonemap(x, 1.0, method="clip").ravel(), [0, 1, 1, 1, 1, 0])  # one stop up
    a = tonemap(x, method="aces").ravel()
    assert a[0] == pytest.approx(0.0, abs=1e-6) and np.all(np.diff(a[:5]) >= 0) and a[4] == 1.0
    # IEC 61966-2-1 pinned values: 0.5 linear → 0.7353569831, the linear toe below 0.0031308
    assert srgb_encode(np.array([0.5]))[0] == pytest.approx(0.7353569831, abs=1e-9)
    assert srgb_encode(np.array([0.002]))[0] == pytest.approx(12.92 * 0.002)
    with pytest.raises(ValueError, match="method"):
        tonemap(x, method="filmic")


def test_exr_and_png_round_trip(tmp_path):
    from PIL import Image

    img = np.random.default_rng(5).random((12, 20, 3)).astype(np.float32) * 10
    write_exr(tmp_path / "a.exr", img)
    assert np.array_equal(read_exr(tmp_path / "a.exr"), img)
    write_exr(tmp_path / "h.exr", img, half=True)
    assert np.allclose(read_exr(tmp_path / "h.exr"), img, rtol=1e-3)
    write_png(tmp_path / "a.png", img, exposure=-2)
    px = np.asarray(Image.open(tmp_path / "a.png"))
    assert px.shape == (12, 20, 3) and np.array_equal(px, to_display(img, -2))
    with pytest.raises(ValueError, match=".exr or .png"):
        write_image(tmp_path / "a.jpg", img)


def test_failed_writes_leave_the_old_file(tmp_path):
    target = tmp_path / "keep.exr"
    target.write_bytes(b"old")
    bad = np.full((2, 2, 3), np.nan, np.float32)
    with pytest.raises(ValueError, match="finite"):
        write_exr(target, bad)
    with pytest.raises(ValueError, match="float16"):
        write_exr(target, np.full((2, 2, 3), 1e6, np.float32), half=True)
    assert target.read_bytes() == b"old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.exr"]
    with pytest.raises(PrtbakeError, match="cannot read OpenEXR file"):
        read_exr(target)


def test_contact_sheet_layout():
    imgs = [np.full((10, 16, 3), k, np.float32) for k in (0.0, 0.25, 1.0)]
    sheet = contact_sheet(imgs, ["a", "b", "c"], columns=2, pad=2, label_height=8)
    assert sheet.shape == (2 * (10 + 8 + 2) + 2, 2 * (16 + 2) + 2, 3)
    assert np.array_equal(sheet[2 + 5, 2 + 5], to_display(imgs[0])[0, 0])
    assert np.array_equal(sheet[2 + 5, 2 + 18 + 5], to_display(imgs[1])[0, 0])
    with pytest.raises(ValueError, match="shape"):
        contact_sheet([imgs[0], np.zeros((4, 4, 3))])


# ----------------------------------------------------------------------------
# ground truth
# ----------------------------------------------------------------------------
def _exact_direct(img, normal_sh, R=np.eye(3), visible=None, sub=24):
    """∫ L'(ω) max(0, n·ω) dω over the piecewise-constant probe, by sub-pixel quadrature.

    Each pixel is split ``sub`` × ``sub`` uniformly in (cos θ, φ) (equal solid
    angle); the lighting turned by R puts pixel direction ω at R ω.  ``visible``
    (optional) masks SH-frame directions.  Exact up to the sub-grid's
    resolution of the cosine (a smooth function): O(1/sub²).
    """
    H, W = img.shape[:2]
    k = (np.arange(sub) + 0.5) / sub
    c0, c1 = np.cos(np.pi * np.arange(H) / H), np.cos(np.pi * (np.arange(H) + 1) / H)
    z = (c0[:, None] + (c1 - c0)[:, None] * k)  # (H, sub)
    ph = 2 * np.pi * (np.arange(W)[:, None] + k) / W  # (W, sub)
    zz = np.broadcast_to(z[:, None, :, None], (H, W, sub, sub))
    pp = np.broadcast_to(ph[None, :, None, :], (H, W, sub, sub))
    s = np.sqrt(1 - zz * zz)
    d = np.stack([s * np.cos(pp), s * np.sin(pp), zz], axis=-1) @ R.T
    dw = ((2 * np.pi / W) * (c0 - c1) / sub**2)[:, None, None, None]
    cos = np.maximum(d @ normal_sh, 0.0)
    if visible is not None:
        cos = cos * visible(d)
    return np.einsum("hwc,hw->c", img.astype(np.float64), (cos * dw).sum(axis=(2, 3)))


def _mc_check(est, exact, samples_per_vertex_estimates):
    """|mean − exact| within MC_SIGMAS standard errors of the per-vertex estimates."""
    e = np.asarray(samples_per_vertex_estimates)
    se = e.std(axis=0, ddof=1) / np.sqrt(len(e))
    assert np.all(np.abs(est - exact) <= MC_SIGMAS * se + 1e-12), (est, exact, se)


def test_probe_sampler_pdf_integrates_to_one_and_matches_its_samples():
    img = lighting.procedural_sky(16, 32)
    s = ProbeSampler(img)
    _, w = lighting.probe_directions(16, 32)
    k = np.arange(16 * 32)
    assert np.sum(s.pdf_of_pixel(k) * w.ravel()) == pytest.approx(1.0, rel=1e-12)
    d, pdf, kk = s.sample(np.random.default_rng(6).random((1000, 3)))
    assert np.array_equal(s.pixel_of(d), kk)
    assert np.allclose(pdf, s.pdf_of_pixel(kk))


@pytest.mark.parametrize("up", ["y", "z"])
def test_ground_truth_of_an_open_floor_is_the_exact_probe_integral(up):
    """Unoccluded upward floor vertices: B = (ρ/π) ∫ L max(0, n·ω) dω of the pixel image."""
    img = lighting.procedural_sky(16, 32)  # a sun of 0.27° inside one pixel: importance sampling matters
    v, f = _quad()
    if up == "y":
        v = v[:, [0, 2, 1]] * [1, 1, -1]  # the floor y = 0, faces now facing +Y
    n_world = np.tile([0, 1, 0] if up == "y" else [0, 0, 1], (4, 1)).astype(float)
    scene = RayScene(v, f)
    R = rotation_matrix(0.0, 25.0, 0.0)
    rho = np.array([0.8, 0.5, 0.2])
    runs = [ground_truth_radiance(scene, v[:1], n_world[:1], rho[None], img, up=up, rotation=R, samples=512,
                                  rng=s) for s in range(16)]
    est = np.mean(runs, axis=0)[0]
    exact = rho / np.pi * _exact_direct(img, np.array([0, 0, 1.0]), R)
    _mc_check(est, exact, [r[0] for r in runs])
    assert np.abs(est - exact).max() < 0.02 * exact.max()


def test_ground_truth_sees_the_shadow_of_a_wall():
    """A huge wall at x = 0.01 hides every direction with x > 0 from a floor point at the origin."""
    img = lighting.procedural_studio(16, 32)
    floor = np.array([[-1, -1, 0], [0.005, -1, 0], [0.005, 1, 0], [-1, 1, 0]], float)
    wall = np.array([[0.01, -1e3, 0], [0.01, 1e3, 0], [0.01, 1e3, 1e3], [0.01, -1e3, 1e3]], float)
    v = np.concatenate([floor, wall])
    f = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]])
    scene = RayScene(v, f)
    p, n = np.array([[0.0, 0.0, 0.0]]), np.array([[0.0, 0.0, 1.0]])
    runs = [ground_truth_radiance(scene, p, n, np.ones((1, 3)), img, up="z", samples=512, rng=s)[0]
            for s in range(16)]
    est = np.mean(runs, axis=0)
    exact = _exact_direct(img, np.array([0, 0, 1.0]), visible=lambda d: d[..., 0] < 0) / np.pi
    _mc_check(est, exact, runs)
    open_ = _exact_direct(img, np.array([0, 0, 1.0])) / np.pi
    assert np.all(exact < 0.9 * open_)  # the wall really does block a good part


def test_ground_truth_is_seeded_and_independent_of_workers():
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=2)
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    n = v / np.linalg.norm(v, axis=1, keepdims=True)
    v2 = np.concatenate([v, v + [2.1, 0, 0]])
    f2 = np.concatenate([f, f + len(v)])
    n2 = np.concatenate([n, n])
    scene = RayScene(v2, f2)
    img = lighting.procedural_sky(16, 32)
    kw = dict(up="y", samples=64, rng=11)
    a = ground_truth_radiance(scene, v2, n2, np.full_like(v2, 0.5), img, workers=1, **kw)
    b = ground_truth_radiance(scene, v2, n2, np.full_like(v2, 0.5), img, workers=2, **kw)
    c = ground_truth_radiance(scene, v2, n2, np.full_like(v2, 0.5), img, up="y", samples=64, rng=12, workers=2)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)
    assert np.isfinite(a).all() and (a >= 0).all()


def test_ground_truth_of_a_black_probe_is_black_and_bad_input_fails():
    v, f = _quad()
    scene = RayScene(v, f)
    p, n = v[:2], np.tile([0, 0, 1.0], (2, 1))
    assert not ground_truth_radiance(scene, p, n, np.ones((2, 3)), np.zeros((8, 16, 3)), samples=8, rng=0).any()
    with pytest.raises(ValueError, match="samples"):
        ground_truth_radiance(scene, p, n, np.ones((2, 3)), np.ones((8, 16, 3)), samples=1)
    with pytest.raises(ValueError, match="non-negative"):
        ground_truth_radiance(scene, p, n, np.ones((2, 3)), -np.ones((8, 16, 3)), samples=8)
    with pytest.raises(ValueError, match="albedo"):
        ground_truth_radiance(scene, p, n, np.ones((3, 3)), np.ones((8, 16, 3)), samples=8)


def test_ground_truth_starts_rays_where_the_baker_does():
    """On a split floor–wall crease the ground truth must not see through the wall.

    A floor vertex at the foot of a wall with its own vertices lies in the
    wall's plane; with origins p + ε n, float32 rounding picks the side.  The
    probe is lit only behind the wall (outside the room), so a vertex that
    starts on the right side gets no light at all, and one that sees through
    the wall gets a large share.
    """
    from prtbake.bake import ray_origin_dirs
    from prtbake.frames import from_sh_frame
    from prtbake.groundtruth import ground_truth_radiance
    from prtbake.lighting import probe_directions
    from prtbake.mesh import Mesh
    from prtbake.raycast import RayScene

    def quad_grid(origin, u, v, normal, n):
        o, u, v = (np.asarray(a, dtype=np.float64) for a in (origin, u, v))
        i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
        pts = (o + i[..., None] / n * u + j[..., None] / n * v).reshape(-1, 3)
        idx = i * (n + 1) + j
        a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
        faces = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
        if np.cross(pts[faces[0, 1]] - pts[faces[0, 0]], pts[faces[0, 2]] - pts[faces[0, 0]]) @ normal < 0:
            faces = faces[:, ::-1]
        return pts, faces, np.tile(np.asarray(normal, dtype=np.float64), (len(pts), 1))

    R = np.linalg.qr(np.random.default_rng(3).normal(size=(3, 3)))[0]
    R *= np.sign(np.linalg.det(R))  # a generic proper rotation, so rounding is not kind
    fv, ff, fn = quad_grid([0, 0, 2], [4, 0, 0], [0, 0, -4], [0, 1, 0], 8)  # floor y = 0, x in [0, 4]
    wv, wf, wn = quad_grid([0, 0, 2], [0, 0, -4], [0, 4, 0], [1, 0, 0], 8)  # wall x = 0, facing +x
    v = np.vstack([fv, wv]) @ R.T
    f = np.vstack([ff, wf + len(fv)])
    n = np.vstack([fn, wn]) @ R.T
    mesh = Mesh.from_arrays(v, f, normals=n, albedo=1.0)
    crease = np.flatnonzero((np.abs(fv[:, 0]) < 1e-12) & (np.abs(fv[:, 2]) < 1.5))  # floor side, off the ends
    dirs, _ = probe_directions(64, 128, "latlong", "y")
    behind_wall = (from_sh_frame(dirs, "y") @ R)[..., 0] < 0  # local x < 0: outside the room
    img = np.repeat(behind_wall[..., None], 3, axis=2).astype(np.float32)
    scene = RayScene(v, f)
    kw = dict(up="y", samples=1024, rng=0)
    args = (scene, v[crease], n[crease], np.ones((len(crease), 3)), img)
    right = ground_truth_radiance(*args, origin_dirs=ray_origin_dirs(mesh)[crease], **kw)[:, 0]
    naive = ground_truth_radiance(*args, **kw)[:, 0]
    # Exact: 0 (the wall blocks everything lit).  Seeing through the wall gives
    # the lit quarter space, ≈ 0.5; 0.05 is far above the exact-zero's noise.
    assert right.max() <= 0.05
    assert naive.max() > 0.2  # the failure this guards against is real here
