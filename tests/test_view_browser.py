"""The viewer page in a real browser (headless Chromium, software WebGL2) against ``prtbake render``.

The page (prtbake/viewer/static) is loaded from :class:`prtbake.viewer.server.ViewerServer`, driven
through its documented hook ``window.prtbakeView`` and its own controls (mouse drags, the wheel, the
exposure slider), and its canvas is read back as PNG (``prtbakeView.snapshot()``: one frame drawn
and ``toDataURL`` in the same task).  The reference is what ``prtbake render`` writes to PNG for the
same mesh, camera, probe, rotation, exposure and tone map: :func:`prtbake.render.render` (Embree
primary rays, barycentric interpolation of per-vertex radiance, the rotated probe as background)
then :func:`prtbake.image.to_display`.

Metric: the absolute difference of the 8-bit sRGB values, per pixel and channel, over the pixels
*away from edges* — pixels whose 3 × 3 neighbourhood in the reference has both hits and misses
(the silhouette) or a depth jump (one surface in front of another) are left out: there the
rasteriser's coverage rule and a ray through the pixel centre may pick different surfaces by
design.  Bounds (tests/tolerances.py): the mean, the 99th percentile and the largest value.
"""

from __future__ import annotations

import base64
import io
import json
import time
from pathlib import Path

import numpy as np
import pytest

from prtbake import procedural
from prtbake.bake import bake
from prtbake.image import to_display
from prtbake.mesh import Mesh
from prtbake.raycast import RayScene
from prtbake.relight import relight, rotation_matrix
from prtbake.render import Camera, constant_background, render
from prtbake.scenes import resolve_probe
from prtbake.transfer import load_transfer, save_transfer
from prtbake.viewer.server import ViewerServer

from tolerances import (VIEWER_EDGE_DEPTH_REL, VIEWER_LOD_FOLD_PIXELS, VIEWER_LOD_MEAN_8BIT, VIEWER_MAX_8BIT,
                        VIEWER_MEAN_8BIT, VIEWER_MOVED_8BIT, VIEWER_P99_8BIT, VIEWER_PATHS_8BIT,
                        VIEWER_RADIANCE_RTOL)

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
SKY = ROOT / "scenes" / "probes" / "sky.exr"
STUDIO = ROOT / "scenes" / "probes" / "studio.exr"
W, H = 320, 240


# ----------------------------------------------------------------------------
# scene, page, reference, metric
# ----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def bakes(tmp_path_factory):
    """A sphere on a floor (331 vertices): a grey shadowed bake at 4 bands (.npz) and a coloured
    (red floor) interreflected bake at 3 bands (.glb) of the same mesh; well under a second each."""
    d = tmp_path_factory.mktemp("view-browser")
    m = procedural.sphere_on_plane(2, 12)
    grey = Mesh.from_arrays(m["vertices"], m["faces"], m["normals"], m["albedo"])
    albedo = m["albedo"].copy()
    albedo[m["vertices"][:, 1] < 1e-9] = (0.75, 0.3, 0.2)
    red = Mesh.from_arrays(m["vertices"], m["faces"], m["normals"], albedo)
    return {"shadowed": save_transfer(d / "shadowed.npz", bake(grey, 4, "shadowed", samples=64, seed=1, workers=2)),
            "coloured": save_transfer(d / "coloured.glb", bake(red, 3, "interreflected", samples=64, seed=1,
                                                                 workers=2)),
            # 9 bands: 21 texels a vertex, beyond the 16 vertex attributes: the page's texture path
            "nine": save_transfer(d / "nine.npz", bake(grey, 9, "shadowed", samples=64, seed=1, workers=2))}


def _await_ready(browser):
    return browser.execute_async_script(
        "const done = arguments[arguments.length - 1];"
        "const t = setInterval(() => { if (window.prtbakeView) { clearInterval(t);"
        "  window.prtbakeView.ready.then((s) => done({ok: true, stats: s}),"
        "                               (e) => done({ok: false, error: String(e)}));"
        "}}, 10);")


@pytest.fixture
def page(browser):
    """Load a ViewerServer's page: ``page(server, size=(W, H))`` → the driver, after the first frame."""
    def load(server, size=(W, H), query=""):
        browser.get(server.url + query)
        r = _await_ready(browser)
        assert r["ok"], f"the page failed: {r.get('error')}; console: {browser.get_log('browser')}"
        if size is not None:
            browser.execute_script("window.prtbakeView.setSize(arguments[0], arguments[1])", *size)
        return browser

    return load


def _snapshot(driver) -> np.ndarray:
    from PIL import Image

    url = driver.execute_script("return window.prtbakeView.snapshot()")
    assert url.startswith("data:image/png;base64,")
    return np.asarray(Image.open(io.BytesIO(base64.b64decode(url.split(",", 1)[1]))).convert("RGB")).astype(np.int64)


def _camera(driver, size=(W, H)) -> Camera:
    c = driver.execute_script("return window.prtbakeView.getCamera()")
    return Camera(tuple(c["eye"]), tuple(c["target"]), tuple(c["up"]), c["fov"], *size)


def _reference(tf, lighting, cam, rot, exposure, tonemap="aces", background=True):
    """(uint8 sRGB image, edge mask) as `prtbake render ... -o x.png` makes it."""
    R = rotation_matrix(*rot)
    rs = RayScene(tf.vertices, tf.faces)
    rad = relight(tf.transfer, lighting.coeffs, R, on_mismatch="ignore")
    bg = lighting.background(R) if background else constant_background()
    img = render(rs, tf.faces, rad, cam, bg)
    o, d = cam.rays()
    hits = rs.intersect(o, d)
    return to_display(img, exposure, tonemap).astype(np.int64), _edges(hits, cam)


def _edges(hits, cam) -> np.ndarray:
    """(H, W) bool: the pixel or one of its 8 neighbours differs in hit/miss, or in depth by more
    than VIEWER_EDGE_DEPTH_REL of its own depth (an occlusion edge)."""
    hit = np.asarray(hits.hit).reshape(cam.height, cam.width)
    t = np.where(hit, np.asarray(hits.t).reshape(hit.shape), 0.0)
    edge = np.zeros_like(hit)
    hp = np.pad(hit, 1, mode="edge")
    tp = np.pad(t, 1, mode="edge")
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            hn = hp[1 + dy:1 + dy + hit.shape[0], 1 + dx:1 + dx + hit.shape[1]]
            tn = tp[1 + dy:1 + dy + hit.shape[0], 1 + dx:1 + dx + hit.shape[1]]
            edge |= hn != hit
            edge |= hit & hn & (np.abs(tn - t) > VIEWER_EDGE_DEPTH_REL * t)
    return edge


def _metric(got, ref, edge):
    """(mean, p99, max) of |got − ref| (8-bit sRGB, every channel) over the pixels off the edges."""
    d = np.abs(got - ref)[~edge]
    return float(d.mean()), float(np.percentile(d, 99)), int(d.max())


def _check(got, ref, edge, what):
    mean, p99, big = _metric(got, ref, edge)
    print(f"{what}: mean {mean:.4f}, p99 {p99:.0f}, max {big} (8-bit sRGB; {int(edge.sum())} edge pixels left out)")
    assert mean <= VIEWER_MEAN_8BIT and p99 <= VIEWER_P99_8BIT and big <= VIEWER_MAX_8BIT, (what, mean, p99, big)
    return mean


# ----------------------------------------------------------------------------
# the image against prtbake render
# ----------------------------------------------------------------------------
def test_screenshot_matches_prtbake_render_at_two_rotations_and_the_shadow_moves(bakes, page):
    tf = load_transfer(bakes["shadowed"])
    lighting = resolve_probe(str(SKY), n_bands=4, up="y", window="lanczos")
    rots = [(0.0, 0.0, 0.0), (150.0, 25.0, -10.0)]
    with ViewerServer(tf, lighting, exposure=-1.5) as server:
        d = page(server)
        cam = _camera(d)
        shots = []
        for rot in rots:
            d.execute_script("window.prtbakeView.setProbeRotation(...arguments[0])", list(rot))
            assert d.execute_script("return window.prtbakeView.getProbeRotation()") == list(rot)
            ref, edge = _reference(tf, lighting, cam, rot, -1.5)
            both = {}
            for path in ("deferred", "forward"):  # camera still / camera moving: the same pixels
                d.execute_script("window.prtbakeView.setRenderPath(arguments[0])", path)
                both[path] = _snapshot(d)
                assert d.execute_script("return window.prtbakeView.renderPath()") == path
                _check(both[path], ref, edge, f"shadowed, sky, rotation {rot}, {path}")
            diff = np.abs(both["deferred"] - both["forward"])
            print(f"deferred vs forward: {int((diff > 0).any(axis=-1).sum())} pixels differ, max {int(diff.max())}")
            assert diff.max() <= VIEWER_PATHS_8BIT
            d.execute_script("window.prtbakeView.setRenderPath(null)")
            got = both["deferred"]
            shots.append((got, ref, edge))
    # turning the light moves the shadows: the floor and sphere change far beyond the match tolerance
    (g0, r0, e0), (g1, r1, e1) = shots
    mesh = ~(e0 | e1) & (np.asarray(RayScene(tf.vertices, tf.faces).intersect(*cam.rays()).hit).reshape(H, W))
    moved = np.abs(g1 - g0)[mesh].mean()
    print(f"rotating the light changed the mesh pixels by {moved:.1f} on average (8-bit)")
    assert moved > VIEWER_MOVED_8BIT
    assert np.abs(r1 - r0)[mesh].mean() > VIEWER_MOVED_8BIT  # and so does the reference


def test_coloured_interreflected_mode_camera_and_tonemap(bakes, page):
    """The second transfer mode (coloured (v, 3, c), 3 bands against a 4-band light), a camera set
    through the hook, the reinhard tone map and an exposure set through the hook."""
    grey, col = load_transfer(bakes["shadowed"]), load_transfer(bakes["coloured"])
    lighting = resolve_probe(str(STUDIO), n_bands=4, up="y")
    cam = Camera((2.5, 1.6, 3.5), (0.0, 0.8, 0.0), (0.0, 1.0, 0.0), 55.0, W, H)
    rot = (-60.0, 10.0, 5.0)
    with ViewerServer([grey, col], lighting) as server:
        d = page(server)
        assert d.execute_script("return window.prtbakeView.modes") == ["shadowed", "interreflected"]
        d.execute_script("const v = window.prtbakeView; v.setMode('interreflected'); v.setTonemap('reinhard');"
                         "v.setExposure(0.5); v.setProbeRotation(...arguments[0]);"
                         "v.setCamera({eye: arguments[1], target: arguments[2], up: arguments[3], fov: arguments[4]});",
                         list(rot), list(cam.eye), list(cam.target), list(cam.up), cam.fov)
        assert d.execute_script("return window.prtbakeView.getMode()") == "interreflected"
        got = _snapshot(d)
        ref, edge = _reference(col, lighting, cam, rot, 0.5, "reinhard")
        _check(got, ref, edge, "coloured interreflected, studio, reinhard")
        # the floor is red under the grey studio: the coloured transfer reached the GPU per channel
        floor = ref[~edge & (ref[..., 0] > ref[..., 2] + 30)]
        assert len(floor) > 1000
        with pytest.raises(Exception, match="no transfer mode"):
            d.execute_script("window.prtbakeView.setMode('nope')")


def test_analytic_light_without_background(bakes, page):
    """An analytic light (sun-sky, closed-form SH) with the background off: black, as --background black."""
    tf = load_transfer(bakes["shadowed"])
    lighting = resolve_probe("sun-sky", n_bands=4, up="y")
    with ViewerServer(tf, lighting, exposure=-1.0, tonemap="clip") as server:
        d = page(server)
        d.execute_script("window.prtbakeView.setBackground(false); window.prtbakeView.setProbeRotation(40, -15, 0)")
        got = _snapshot(d)
        ref, edge = _reference(tf, lighting, _camera(d), (40, -15, 0), -1.0, "clip", background=False)
        _check(got, ref, edge, "shadowed, sun-sky, clip, black background")


@pytest.mark.parametrize("force_texture", [False, True], ids=["default-path", "texture-path"])
def test_gpu_vertex_radiance_is_prtbake_relight(bakes, page, force_texture):
    """The PRT pass's per-vertex radiance (read back from its transform-feedback buffer) against
    :func:`prtbake.relight.relight` with :func:`prtbake.rotation.sh_rotation`, for every mode:
    grey 4 bands, coloured 3 bands under a 4-band light, grey 9 bands under a 9-band light."""
    tfs = {k: load_transfer(bakes[k]) for k in ("shadowed", "coloured", "nine")}
    for light_bands, names in ((4, ("shadowed", "coloured")), (9, ("nine",))):
        lighting = resolve_probe(str(SKY), n_bands=light_bands, up="y")
        with ViewerServer([bakes[k] for k in names], lighting) as server:
            d = page(server, size=(64, 48), query="?transfer=texture" if force_texture else "")
            for name, key in zip(d.execute_script("return window.prtbakeView.modes"), names, strict=True):
                tf = tfs[key]
                path = "texture" if force_texture or key == "nine" else "attributes"
                for rot in ((0, 0, 0), (73.0, -41.0, 12.0)):
                    d.execute_script("const v = window.prtbakeView; v.setMode(arguments[0]);"
                                     "v.setProbeRotation(...arguments[1]);", name, list(rot))
                    assert d.execute_script("return window.prtbakeView.transferPath()") == path
                    got = np.reshape(d.execute_script("return window.prtbakeView.vertexRadiance()"), (-1, 3))
                    ref = relight(tf.transfer.astype(np.float64), lighting.coeffs, rotation_matrix(*rot),
                                  on_mismatch="ignore")
                    err = float(np.abs(got - ref).max() / np.abs(ref).max())
                    print(f"{key} ({path}), rotation {rot}: max |GPU - relight| = {err:.2e} of max |B|")
                    assert err <= VIEWER_RADIANCE_RTOL, (key, path, rot, err)


def test_closed_mesh_culls_back_faces_without_changing_the_image(page, tmp_path):
    """A closed, outward-wound mesh (an icosphere) is culled while the eye is outside its box, and
    the image is still `prtbake render`'s; inside the box the page stops culling."""
    import trimesh

    ico = trimesh.creation.icosphere(subdivisions=2)
    mesh = Mesh.from_arrays(ico.vertices + [0.0, 1.0, 0.0], ico.faces, ico.vertex_normals,
                            np.full((len(ico.vertices), 3), 0.8))
    tf = bake(mesh, 3, "shadowed", samples=32, seed=0, workers=2)
    lighting = resolve_probe(str(SKY), n_bands=3, up="y")
    with ViewerServer(tf, lighting, exposure=-1.0) as server:
        d = page(server)
        assert d.execute_script("return window.prtbakeView.scene.closed") is True
        assert d.execute_script("return window.prtbakeView.getCull()") is True
        got = _snapshot(d)
        ref, edge = _reference(tf, lighting, _camera(d), (0, 0, 0), -1.0)
        _check(got, ref, edge, "closed icosphere, back faces culled")
        d.execute_script("window.prtbakeView.setCamera({eye: [0.1, 1.2, 0.3], target: [0, 1, -1]})")
        assert d.execute_script("return window.prtbakeView.getCull()") is False
        d.execute_script("window.prtbakeView.setCull(true)")  # forced
        assert d.execute_script("return window.prtbakeView.getCull()") is True


# ----------------------------------------------------------------------------
# controls and the readout
# ----------------------------------------------------------------------------
def test_mouse_and_slider_controls(bakes, page):
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.actions.wheel_input import ScrollOrigin
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys

    tf = load_transfer(bakes["shadowed"])
    with ViewerServer(tf, str(SKY)) as server:
        d = page(server, size=None)  # the canvas fills the window; the panel sits top left
        canvas = d.find_element(By.ID, "view")
        before = _snapshot(d)
        # drag right and down by (80, 40) px: yaw += 0.5 °/px, pitch += 0.5 °/px
        ActionChains(d).move_to_element_with_offset(canvas, 150, 50).click_and_hold().move_by_offset(40, 20) \
            .move_by_offset(40, 20).release().perform()
        assert d.execute_script("return window.prtbakeView.getProbeRotation()") == [40.0, 20.0, 0.0]
        assert np.abs(_snapshot(d) - before).mean() > 1.0
        cam0 = d.execute_script("return window.prtbakeView.getCamera()")
        # shift-drag orbits the camera about its target: same distance, another eye
        ActionChains(d).move_to_element_with_offset(canvas, 150, 50).key_down(Keys.SHIFT).click_and_hold() \
            .move_by_offset(60, 0).release().key_up(Keys.SHIFT).perform()
        cam1 = d.execute_script("return window.prtbakeView.getCamera()")
        assert d.execute_script("return window.prtbakeView.getProbeRotation()") == [40.0, 20.0, 0.0]
        r0 = np.subtract(cam0["eye"], cam0["target"])
        r1 = np.subtract(cam1["eye"], cam1["target"])
        assert np.linalg.norm(r1) == pytest.approx(np.linalg.norm(r0), rel=1e-9)
        turn = np.degrees(np.arctan2(r0[2], r0[0]) - np.arctan2(r1[2], r1[0])) % 360
        assert min(turn, 360 - turn) == pytest.approx(30.0, abs=1e-6)  # 60 px × 0.5 °/px about up (+y)
        assert r1[1] == pytest.approx(r0[1], rel=1e-9)  # a horizontal drag keeps the height
        # the wheel dollies towards the target
        ActionChains(d).scroll_from_origin(ScrollOrigin.from_element(canvas, 150, 50), 0, -200).perform()
        time.sleep(0.1)
        cam2 = d.execute_script("return window.prtbakeView.getCamera()")
        assert np.linalg.norm(np.subtract(cam2["eye"], cam2["target"])) < np.linalg.norm(r1)
        # the exposure slider (its own input event)
        slider = d.find_element(By.ID, "exposure")
        d.execute_script("arguments[0].value = '-2.5'; arguments[0].dispatchEvent(new Event('input'));", slider)
        assert d.execute_script("return window.prtbakeView.getExposure()") == -2.5
        assert d.find_element(By.ID, "exposure-value").text == "-2.5"
        assert not d.find_element(By.ID, "mode-row").is_displayed()  # one transfer: no selector
        # while the camera moves the frames may be half resolution; once it stops, the exact frame
        d.execute_script("window.prtbakeView.setSpin('camera')")
        time.sleep(0.4)
        assert d.execute_script("return window.prtbakeView.renderPath()") == "forward-half"
        d.execute_script("window.prtbakeView.setSpin(false)")
        time.sleep(0.5)
        assert d.execute_script("return window.prtbakeView.renderPath()") == "deferred"
        # reset puts the camera and the light back
        d.find_element(By.ID, "reset").click()
        assert d.execute_script("return window.prtbakeView.getCamera()") == cam0
        assert d.execute_script("return window.prtbakeView.getProbeRotation()") == [0.0, 0.0, 0.0]
        assert not d.find_element(By.ID, "spin").is_selected() and d.find_element(By.ID, "lod").is_selected()


def test_readout_and_frame_stats(bakes, page):
    from selenium.webdriver.common.by import By

    tf = load_transfer(bakes["shadowed"])
    with ViewerServer([tf, bakes["coloured"]], str(SKY)) as server:
        d = page(server, size=(640, 480))
        d.execute_script("window.prtbakeView.setContinuous(true)")
        time.sleep(1.5)
        s = d.execute_script("return window.prtbakeView.frameStats()")
        d.execute_script("window.prtbakeView.setContinuous(false)")
        print(f"frame stats (331 vertices, 640x480, software WebGL): {json.dumps(s)}")
        assert s["frames"] > 10 and s["fps"] > 5 and s["ms"] == pytest.approx(1000 / s["fps"])
        time.sleep(0.6)  # the readout refreshes every 0.5 s
        text = d.find_element(By.ID, "stats").text
        assert "shadowed: 4 bands (light 4)" in text and f"{tf.vertices.shape[0]} vertices" in text
        assert "ms/frame" in text and "fps" in text
        assert d.find_element(By.ID, "mode-row").is_displayed()
        info = d.execute_script("return window.prtbakeView.glInfo()")
        assert info["version"].startswith("WebGL 2.0")


@pytest.mark.parametrize("missing, named", [("shrot.js", ("shrot.js",)), ("controls.js", ("controls.js",)),
                                             ("lod.js", ("api.js", "renderer.js"))])
def test_a_broken_page_says_why(bakes, browser, tmp_path, missing, named):
    """Without one of its modules the page cannot run: `ready` rejects and the page shows the error,
    naming the module viewer.js failed to import (for lod.js, one of the two that import it: the
    browser reports whichever import failed first)."""
    import shutil

    from selenium.webdriver.common.by import By

    from prtbake.viewer.server import STATIC_DIR

    static = tmp_path / "static"
    static.mkdir()
    for f in STATIC_DIR.iterdir():
        if f.is_file() and f.name != missing:
            shutil.copy(f, static / f.name)
    with ViewerServer(bakes["shadowed"], str(SKY), static_dir=static) as server:
        browser.get(server.url)
        r = _await_ready(browser)
        assert not r["ok"] and any(n in r["error"] for n in named), r["error"]
        box = browser.find_element(By.ID, "error")
        assert box.is_displayed() and box.text.startswith("prtbake view: ") and any(n in box.text for n in named)


def test_bench_view_runs_and_prints_the_ratio(bakes, browser, capsys, tmp_path):
    """`prtbake bench view` on a small bake, briefly (its numbers are not checked: timed tests are not
    the place for a frame-rate target; the benchmark prints the ratio to 30 fps)."""
    from prtbake.cli import main

    shot = tmp_path / "page.png"
    rc = main(["bench", "view", "--transfer", str(bakes["shadowed"]), "--probe", str(SKY), "--repeats", "1",
               "--seconds", "0.3", "--size", "160x120", "--browser-size", "640x400", "--screenshot", str(shot)])
    out = capsys.readouterr().out
    assert rc == 0, out
    for case in ("light turning", "camera orbiting", "orbit, full res", "orbit full + cull"):
        assert case in out
    assert "x the 30 fps target" in out and "SwiftShader" in out
    from PIL import Image

    with Image.open(shot) as im:
        assert im.size[0] == 640 and im.getextrema() != ((0, 0),) * len(im.getbands())


def test_bench_view_measures_chosen_cases_against_a_peer_page_and_profiles_them(bakes, browser, capsys, tmp_path):
    """`bench view --cases` measures only those, `--peer-static` the same cases on another copy of the page
    (here the same one) interleaved in a second browser, `--profile` each case's stages; a folder with no
    page is one error line, exit 2 (the numbers are not checked)."""
    from prtbake.cli import main
    from prtbake.viewer.server import STATIC_DIR

    args = ["bench", "view", "--transfer", str(bakes["shadowed"]), "--probe", str(SKY), "--repeats", "1",
            "--seconds", "0.2", "--size", "96x72", "--default-path-only"]
    rc = main(args + ["--cases", "light turning;light, full res", "--peer-static", str(STATIC_DIR), "--profile"])
    out = capsys.readouterr().out
    assert rc == 0, out
    table = [line.split()[0:3] for line in out.splitlines() if line.startswith("light")]
    assert ["light", "turning", "attributes"] in table and ["light,", "full", "res"] in table
    assert "camera orbiting" not in out and "texture" not in out.split("transfer path the page takes")[1]
    assert out.count("x the peer (median of paired repeats") == 2
    assert "PRT pass" in out and "resolve" in out  # the profile's stages
    assert main(args + ["--peer-static", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("prtbake: error: --peer-static") and "index.html" in err[0]


def test_bench_view_takes_the_texture_path_of_a_wide_bake(bakes, browser, capsys):
    """A bake above 16 texels a vertex (9 bands grey: 21) has only the texture path: `bench view`
    measures that path as the default instead of refusing the bake for not taking the attribute path."""
    from prtbake.cli import main

    rc = main(["bench", "view", "--transfer", str(bakes["nine"]), "--probe", str(SKY), "--repeats", "1",
               "--seconds", "0.2", "--size", "96x72"])
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "transfer path the page takes: texture" in out
    for case in ("light turning", "camera orbiting", "orbit, half res", "orbit full + cull"):
        rows = [line[len(case):].split() for line in out.splitlines() if line.startswith(case)]
        assert len(rows) == 1 and rows[0][0] == "texture", (case, out)
    assert "attributes" not in out


# ----------------------------------------------------------------------------
# the coarse proxy drawn while the camera moves (level of detail)
# ----------------------------------------------------------------------------
def _cluster_reference(vertices32, faces, g):
    """The page's vertex clustering (lod.js ``clusterFaces``) in numpy: cells of a g³ grid over
    the bounding box, each cell's representative the vertex nearest the cell's mean (the first on a
    tie), faces remapped, collapsed and repeated (same three corners) faces dropped.  Returns the
    set of sorted corner triples."""
    p = vertices32.astype(np.float64)
    lo, hi = p.min(axis=0), p.max(axis=0)
    ext = float((hi - lo).max()) or 1.0
    cell = np.minimum(g - 1, np.floor((p - lo) * (g / ext))).astype(np.int64)
    _, cluster = np.unique(cell[:, 0] + g * (cell[:, 1] + g * cell[:, 2]), return_inverse=True)
    n = cluster.max() + 1
    mean = np.zeros((n, 3))
    np.add.at(mean, cluster, p)
    mean /= np.bincount(cluster, minlength=n)[:, None]
    d = ((p - mean[cluster]) ** 2).sum(axis=1)
    order = np.lexsort((np.arange(len(p)), d, cluster))  # by cluster, then distance, then index
    first = order[np.r_[True, cluster[order][1:] != cluster[order][:-1]]]
    rep = np.empty(n, dtype=np.int64)
    rep[cluster[first]] = first
    f = rep[cluster[faces]]
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])]
    return {tuple(t) for t in np.sort(f, axis=1).tolist()}


@pytest.fixture(scope="module")
def rock_bake():
    """An 81 920-triangle rock (ridged noise: crevices, self-shadowing), above the page's 24 000-triangle
    threshold for a proxy; 3 bands, 16 samples (well under a second)."""
    m = procedural.rock(6)
    return bake(Mesh.from_arrays(m["vertices"], m["faces"], m["normals"], m["albedo"]), 3, "shadowed",
                samples=16, seed=0, workers=2)


def test_coarse_proxy_while_the_camera_moves_and_the_exact_frame_after(rock_bake, page):
    """A large mesh gets a proxy (the page's clustering equals a numpy one); the proxy frame is
    `prtbake render` of the proxy mesh with the exact per-vertex radiance, and close to the exact
    frame; it is drawn only while the camera moves, and the exact frame follows."""
    from selenium.webdriver.common.by import By

    tf = rock_bake
    lighting = resolve_probe(str(SKY), n_bands=3, up="y")
    rot = (70.0, 20.0, 0.0)
    with ViewerServer(tf, lighting, exposure=-1.0) as server:
        d = page(server)
        lod = d.execute_script("return window.prtbakeView.getLod()")
        proxy = lod["proxy"]
        print(f"rock, {len(tf.faces)} triangles: proxy {proxy}")
        assert lod["half"] is True and lod["mesh"] is True and proxy is not None
        faces = np.reshape(d.execute_script("return window.prtbakeView.proxyFaces()"), (-1, 3))
        assert len(faces) == proxy["triangles"] and 2000 < len(faces) <= 12000
        assert faces.min() >= 0 and faces.max() < len(tf.vertices)
        key = np.sort(faces, axis=1)
        assert (key[:, 0] != key[:, 1]).all() and (key[:, 1] != key[:, 2]).all()
        assert len(np.unique(key, axis=0)) == len(faces)  # no repeated faces
        assert {tuple(t) for t in key.tolist()} == _cluster_reference(tf.vertices.astype(np.float32), tf.faces,
                                                                       proxy["grid"])
        # the next grid up would exceed the 12 000 target: the largest grid within it was taken
        assert len(_cluster_reference(tf.vertices.astype(np.float32), tf.faces, proxy["grid"] + 1)) > 12000
        # the proxy frame (forced) is prtbake render of the proxy mesh, culling off as render does
        d.execute_script("const v = window.prtbakeView; v.setCull(false); v.setProbeRotation(...arguments[0]);"
                         "v.setRenderPath('coarse')", list(rot))
        coarse = _snapshot(d)
        assert d.execute_script("return window.prtbakeView.renderPath()") == "forward-coarse"
        cam = _camera(d)
        ptf = type("ProxyTransfer", (), {"vertices": tf.vertices, "faces": faces, "transfer": tf.transfer})
        ref, edge = _reference(ptf, lighting, cam, rot, -1.0)
        mean, p99, big = _metric(coarse, ref, edge)
        far = int((np.abs(coarse - ref).max(axis=-1)[~edge] > VIEWER_MAX_8BIT).sum())
        print(f"the coarse proxy against prtbake render of the proxy mesh: mean {mean:.4f}, p99 {p99:.0f}, "
              f"max {big}, {far} pixels above {VIEWER_MAX_8BIT} levels ({int(edge.sum())} edge pixels left out)")
        assert mean <= VIEWER_MEAN_8BIT and p99 <= VIEWER_P99_8BIT and far <= VIEWER_LOD_FOLD_PIXELS
        # ... and close to the exact frame, over the pixels either mesh covers
        d.execute_script("window.prtbakeView.setRenderPath('deferred')")
        exact = _snapshot(d)
        o, dirs = cam.rays()
        on = (np.asarray(RayScene(tf.vertices, tf.faces).intersect(o, dirs).hit)
              | np.asarray(RayScene(tf.vertices, faces).intersect(o, dirs).hit)).reshape(H, W)
        gap = float(np.abs(coarse - exact)[on].mean())
        print(f"coarse vs exact frame: mean {gap:.2f} levels over {int(on.sum())} mesh pixels")
        assert 0 < gap <= VIEWER_LOD_MEAN_8BIT
        # while the camera moves: the proxy (at half resolution, the defaults); then the exact frame
        d.execute_script("const v = window.prtbakeView; v.setRenderPath(null); v.setCull(null); v.setSpin('camera')")
        time.sleep(0.4)
        assert d.execute_script("return window.prtbakeView.renderPath()") == "forward-coarse-half"
        for setting, path in (({"half": False}, "forward-coarse"), ({"half": True, "mesh": False}, "forward-half"),
                              (False, "forward")):
            d.execute_script("window.prtbakeView.setLod(arguments[0])", setting)
            time.sleep(0.3)
            assert d.execute_script("return window.prtbakeView.renderPath()") == path, setting
        d.execute_script("const v = window.prtbakeView; v.setLod(true); v.setSpin(false)")
        time.sleep(0.5)
        assert d.execute_script("return window.prtbakeView.renderPath()") == "deferred"
        # a camera set through the hook is drawn exactly: the whole mesh, full resolution
        d.execute_script("window.prtbakeView.setCamera({eye: [3, 2, 3]}); window.prtbakeView.render()")
        assert d.execute_script("return window.prtbakeView.renderPath()") == "forward"
        # the panel's box is the mesh setting
        box = d.find_element(By.ID, "lod-mesh")
        assert box.is_displayed() and box.is_selected()
        box.click()
        assert d.execute_script("return window.prtbakeView.getLod()")["mesh"] is False
        assert d.execute_script("return window.prtbakeView.getLod()")["half"] is True
        text = d.find_element(By.ID, "stats").text
        assert f"moving: {proxy['triangles']} triangles" in text


def test_a_small_mesh_gets_no_proxy(bakes, page):
    from selenium.webdriver.common.by import By

    with ViewerServer(bakes["shadowed"], str(SKY)) as server:
        d = page(server)
        assert d.execute_script("return window.prtbakeView.getLod()") == {"half": True, "mesh": True, "light": True,
                                                                            "proxy": None}
        assert d.execute_script("return window.prtbakeView.proxyFaces()") is None
        assert not d.find_element(By.ID, "lod-mesh-row").is_displayed()
        with pytest.raises(Exception, match="no coarse proxy"):
            d.execute_script("window.prtbakeView.setRenderPath('coarse')")
        d.execute_script("window.prtbakeView.setSpin('camera')")
        time.sleep(0.4)
        assert d.execute_script("return window.prtbakeView.renderPath()") == "forward-half"
        d.execute_script("window.prtbakeView.setSpin(false)")


@pytest.mark.parametrize("radius2, form", [(0.05, "unrolled"), (0.25, "loop")])
def test_compact_lights_through_the_visibility_maps(page, radius2, form):
    """Compact lights (scene.json "lights") are added per vertex through the visibility maps on the GPU.

    Both forms of the shader: the cells and weights as uniforms in unrolled code (a point light's 4
    cells and a 0.05 rad disk's 2 points x 4 fit the uniform slots), and read from the cell texture
    in loops (a 0.25 rad disk covers 36 points at 24², past the slots); the first in the PRT pass's own
    shader run, the second as a pass of its own after it.

    The reference is Python's: the SH residual relit (:func:`relight`) plus, per light,
    (ρ/π) E max(0, n·R s) V(R s, a) with V from :meth:`prtbake.visibility.VisibilityMaps.lookup`
    — compared where each light's disk is wholly above or below the tangent plane (there the
    disk's clamped cosine is n·R s and the horizon correction 1; both are closed forms the shader
    shares with prtbake.sunlight).  The GPU reads the maps' bits exactly and gets the weights as
    float32, so the sum carries the float32 error the SH part has: VIEWER_RADIANCE_RTOL.
    """
    from prtbake.frames import sh_frame_matrix

    m = procedural.sphere_on_plane(2, 12)
    grey = Mesh.from_arrays(m["vertices"], m["faces"], m["normals"], m["albedo"])
    tf = bake(grey, 4, "shadowed", samples=32, seed=1, workers=2, visibility=24)
    lighting = resolve_probe(str(SKY), n_bands=4, up="y")
    P = sh_frame_matrix("y")
    s1 = P @ (np.array([0.4, 1.0, 0.3]) / np.linalg.norm([0.4, 1.0, 0.3]))
    s2 = P @ (np.array([-0.7, 0.6, 0.2]) / np.linalg.norm([-0.7, 0.6, 0.2]))
    lights = [{"direction": s1.tolist(), "radius": 0.0, "irradiance": [2.0, 1.8, 1.5]},
              {"direction": s2.tolist(), "radius": radius2, "irradiance": [0.5, 0.6, 0.7]}]
    residual = np.asarray(lighting.coeffs) * 0.5
    n_sh = tf.normals @ P.T
    rho_pi = tf.albedo.astype(np.float64) / np.pi
    with ViewerServer(tf, lighting, lights=lights, residual=residual) as server:
        d = page(server, size=(64, 48))
        for rot in ((0, 0, 0), (73.0, -41.0, 12.0)):
            d.execute_script("window.prtbakeView.setProbeRotation(...arguments[0])", list(rot))
            got = np.reshape(d.execute_script("return window.prtbakeView.vertexRadiance()"), (-1, 3))
            R = rotation_matrix(*rot)
            ref = relight(tf.transfer.astype(np.float64), residual, R, on_mismatch="ignore")
            sh_only = ref.copy()
            keep = np.ones(len(ref), dtype=bool)
            sun_terms = []
            for li in lights:
                s = R @ np.asarray(li["direction"])
                c = n_sh @ s
                a = li["radius"]
                keep &= np.abs(c) >= np.sin(a)
                term = rho_pi * (np.maximum(c, 0.0) * tf.visibility.lookup(s, a))[:, None] * li["irradiance"]
                sun_terms.append(term)
                ref += term
            err = float(np.abs(got - ref)[keep].max() / np.abs(ref).max())
            print(f"rotation {rot}: max |GPU - reference| = {err:.2e} of max |B| on {keep.sum()} vertices")
            assert keep.sum() > (0.8 if radius2 < 0.1 else 0.5) * len(ref)
            assert err <= VIEWER_RADIANCE_RTOL, (rot, err)
            # the point light casts a shadow: lit vertices with and without it
            lit = n_sh @ (R @ s1) > 0.2
            v1 = tf.visibility.lookup(R @ s1, 0.0)[lit]
            assert (v1 == 0).any() and (v1 == 1).any()
        state = d.execute_script("return window.prtbakeView.compactLights()")
        assert state["on"] and state["res"] == 24 and state["lights"][0]["cells"] <= 4 and state["form"] == form
        # the unrolled form runs in the PRT pass's own shader (one pass), the loop form after it
        assert state["fused"] == (form == "unrolled")
        np.testing.assert_allclose(state["lights"][0]["now"], R @ s1, atol=1e-12)
        d.execute_script("window.prtbakeView.setCompactLights(false)")
        off = np.reshape(d.execute_script("return window.prtbakeView.vertexRadiance()"), (-1, 3))
        assert float(np.abs(off - sh_only).max() / np.abs(sh_only).max()) <= VIEWER_RADIANCE_RTOL


# ----------------------------------------------------------------------------
# a texture bake: the base colour per fragment
# ----------------------------------------------------------------------------
def test_texture_bake_samples_the_texture_per_fragment(page):
    """A texture bake of a procedural scene (a floor with random st under a repeating 8 × 8 noise
    texture, a box under a clamp/mirror 16 × 4 one, an untextured top) against `prtbake render` with
    ``texturing=``, on both render paths; the vertex bake of the same mesh, a second mode of the same
    page, still matches the plain render; and the per-vertex fold would be far off."""
    from test_texture import _scene

    mesh, tx = _scene()
    kw = dict(n_bands=4, mode="shadowed", samples=64, seed=2, workers=2)
    tb, vb = bake(mesh, albedo="texture", **kw), bake(mesh, **kw)
    lighting = resolve_probe(str(SKY), n_bands=4, up="y")
    rot = (30.0, 10.0, 0.0)
    cam = Camera((1.6, 1.3, 2.0), (0.0, 0.2, 0.0), (0.0, 1.0, 0.0), 45.0, W, H)
    R = rotation_matrix(*rot)
    rs = RayScene(tb.vertices, tb.faces)
    hits = rs.intersect(*cam.rays())
    # besides the silhouettes and occlusions: the seams between the quads, each with its own st (and
    # texture), where the albedo jumps with no depth jump and a rasterised pixel on the shared edge
    # may take the other face than the ray through its centre (measured: 4 such pixels, up to 213
    # levels, all on a seam)
    quad = np.where(np.asarray(hits.hit), np.asarray(hits.prim) // 2, -1).reshape(H, W)
    qp = np.pad(quad, 1, mode="edge")
    seam = np.zeros((H, W), dtype=bool)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            seam |= qp[1 + dy:1 + dy + H, 1 + dx:1 + dx + W] != quad
    edge = _edges(hits, cam) | seam
    bg = lighting.background(R)
    ref_tex = to_display(render(rs, tb.faces, relight(tb.transfer, lighting.coeffs, R, on_mismatch="ignore"), cam, bg,
                                texturing=tx), -1.0, "aces").astype(np.int64)
    ref_vert = to_display(render(rs, vb.faces, relight(vb.transfer, lighting.coeffs, R, on_mismatch="ignore"), cam,
                                 bg), -1.0, "aces").astype(np.int64)
    with ViewerServer([tb, vb], lighting, exposure=-1.0) as server:
        d = page(server)
        names = d.execute_script("return window.prtbakeView.modes")
        d.execute_script("const v = window.prtbakeView; v.setProbeRotation(...arguments[0]);"
                         "v.setCamera({eye: arguments[1], target: arguments[2], up: arguments[3], fov: arguments[4]});",
                         list(rot), list(cam.eye), list(cam.target), list(cam.up), cam.fov)
        # VIEWER_* bounds as for the untextured bakes: the 8-bit output quantisation (a value near a
        # rounding boundary lands one level away), now also of a product with the texture, which the
        # GPU decodes from sRGB and filters in its own precision (ES 3.0 asks for the decode before
        # the filter, as Texture.sample does; a filter weight rounded to 1/256 of a texel moves the
        # albedo by at most 1/512 of a neighbour difference, half a level at most before the tone
        # map compresses it).  Measured (SwiftShader): mean 0.019, p99 1, max 2; a texture sampled
        # at the vertices instead, or a wrong wrap, st or sRGB step, is tens of levels (below).
        shots = {}
        for path in ("deferred", "forward"):
            d.execute_script("window.prtbakeView.setRenderPath(arguments[0])", path)
            shots[path] = _snapshot(d)
            _check(shots[path], ref_tex, edge, f"texture bake, {path}")
        assert np.abs(shots["deferred"] - shots["forward"]).max() <= VIEWER_PATHS_8BIT
        d.execute_script("window.prtbakeView.setRenderPath(null); window.prtbakeView.setMode(arguments[0])", names[1])
        _check(_snapshot(d), ref_vert, edge, "vertex bake beside it")
    # the texture detail is what the per-vertex route loses: tens of levels on the mesh pixels
    mesh_px = ~edge & np.asarray(hits.hit).reshape(H, W)
    lost = np.abs(ref_tex - ref_vert)[mesh_px].mean()
    print(f"texture vs vertex route: {lost:.1f} levels on average over {int(mesh_px.sum())} mesh pixels")
    assert lost > VIEWER_MOVED_8BIT


def test_bench_view_of_a_texture_bake_measures_its_vertex_route_beside_it(browser, capsys, tmp_path):
    """`bench view` on a texture bake serves its vertex route as a second mode and prints the paired
    ratio (the numbers themselves are not checked: no timed tests)."""
    from test_texture import _scene

    from prtbake.cli import main

    mesh, _ = _scene()
    src = save_transfer(tmp_path / "tex.npz", bake(mesh, 2, "shadowed", albedo="texture", samples=16, seed=0,
                                                   workers=1))
    rc = main(["bench", "view", "--transfer", str(src), "--probe", str(SKY), "--repeats", "1", "--seconds", "0.2",
               "--size", "160x120", "--browser-size", "640x400"])
    out = capsys.readouterr().out
    assert rc == 0, out
    for case in ("light, vertex rho", "orbit, vertex rho", "texture bake, light turning: ",
                 "texture bake, camera orbiting: "):
        assert case in out, case
