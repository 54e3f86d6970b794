"""The viewer's glossy mode in a real browser (headless Chromium, software WebGL2) against the glossy render.

The page evaluates the specular lobe per fragment (prtbake/viewer/static/glossy.js); the reference
is :func:`prtbake.glossyrender.render_glossy` through the page's camera, then
:func:`prtbake.image.to_display`, compared as tests/test_view_browser.py compares the diffuse page
(8-bit sRGB, the silhouette and depth edges left out).  Orbiting the camera moves the highlight:
the mesh pixels change between two camera positions, in the page as in the reference.
"""

from __future__ import annotations

import numpy as np
import pytest

from prtbake import procedural
from prtbake.bake import bake
from prtbake.frames import sh_frame_matrix
from prtbake.glossy import Material, lobe_gains, reflect, specular_colour, specular_radiance
from prtbake.glossyrender import relight_glossy, render_glossy
from prtbake.image import to_display
from prtbake.mesh import Mesh
from prtbake.raycast import RayScene
from prtbake.relight import rotation_matrix
from prtbake.scenes import resolve_probe
from prtbake.viewer.server import ViewerServer

from test_view_browser import STUDIO, _camera, _edges, _snapshot, page  # noqa: F401 (page: the fixture)
from tolerances import VIEWER_GLOSSY_VERTEX_RTOL, VIEWER_MAX_8BIT, VIEWER_MEAN_8BIT, VIEWER_MOVED_8BIT, \
    VIEWER_P99_8BIT

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def glossy_tf():
    """A sphere on a floor (331 vertices), glossy at 4 bands, roughness 0.5, metallic 0.5 (a fraction of a second)."""
    m = procedural.sphere_on_plane(2, 12)
    mesh = Mesh.from_arrays(m["vertices"], m["faces"], m["normals"], m["albedo"])
    return bake(mesh, 4, "glossy", samples=64, seed=1, workers=2, material=Material(0.5, 0.5))


def _reference(tf, lighting, cam, rot, exposure):
    R = rotation_matrix(*rot)
    rs = RayScene(tf.vertices, tf.faces)
    img = render_glossy(rs, tf, relight_glossy(tf, lighting.coeffs, R, on_sharp="ignore"), cam, lighting.background(R))
    hits = rs.intersect(*cam.rays())
    return to_display(img, exposure, "aces").astype(np.int64), _edges(hits, cam), hits.hit.reshape(cam.height,
                                                                                                   cam.width)


def test_glossy_page_matches_render_glossy_and_the_highlight_follows_the_camera(glossy_tf, page):  # noqa: F811
    lighting = resolve_probe(str(STUDIO), n_bands=4, up="y")
    rot = (30.0, 0.0, 0.0)
    with ViewerServer(glossy_tf, lighting, exposure=-1.0, rotation=rot) as server:
        d = page(server)
        shots = []
        for k in range(2):
            if k:
                cam = _camera(d)
                eye = np.asarray(cam.eye) - np.asarray(cam.target)
                turn = rotation_matrix(40.0, 0.0, 0.0)
                d.execute_script("window.prtbakeView.setCamera(arguments[0])",
                                 {"eye": (np.asarray(cam.target) + turn @ eye).tolist()})
            cam = _camera(d)
            ref, edge, hit = _reference(glossy_tf, lighting, cam, rot, -1.0)
            got = _snapshot(d)
            assert d.execute_script("return window.prtbakeView.renderPath()") == "deferred"
            diff = np.abs(got - ref)[~edge]
            mean, p99, big = float(diff.mean()), float(np.percentile(diff, 99)), int(diff.max())
            print(f"glossy view {k}: mean {mean:.4f}, p99 {p99:.0f}, max {big} (8-bit sRGB)")
            assert mean <= VIEWER_MEAN_8BIT and p99 <= VIEWER_P99_8BIT and big <= VIEWER_MAX_8BIT
            shots.append((got, ref))
    # the same floor points seen from elsewhere: compare the reference's own change, not pixels
    (g0, r0), (g1, r1) = shots
    assert np.abs(r1 - r0).mean() > VIEWER_MOVED_8BIT / 5 and np.abs(g1 - g0).mean() > VIEWER_MOVED_8BIT / 5


def test_glossy_moving_camera_frames_use_the_per_vertex_lobe_and_the_exact_frame_follows(glossy_tf, page):  # noqa: F811
    """While the camera moves the page draws forward from a per-vertex lobe (diffuse + F0 x the lobe about
    each vertex's own reflected view direction): that radiance equals the float64 sum here; once the camera
    stops the exact per-pixel frame is drawn again."""
    lighting = resolve_probe(str(STUDIO), n_bands=4, up="y")
    rot = (30.0, 0.0, 0.0)
    with ViewerServer(glossy_tf, lighting, exposure=-1.0, rotation=rot) as server:
        d = page(server)
        cam = _camera(d)
        got = np.asarray(d.execute_script("return window.prtbakeView.glossyVertexRadiance()"),
                         dtype=np.float64).reshape(-1, 3)
        relit = relight_glossy(glossy_tf, lighting.coeffs, rotation_matrix(*rot), on_sharp="ignore")
        V = np.asarray(glossy_tf.vertices, dtype=np.float64)
        nrm = np.asarray(glossy_tf.normals, dtype=np.float64)
        nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
        to_eye = np.asarray(cam.eye, dtype=np.float64)[None, :] - V
        to_eye /= np.linalg.norm(to_eye, axis=1, keepdims=True)
        r = reflect(to_eye, nrm)
        r /= np.linalg.norm(r, axis=1, keepdims=True)
        mat = Material(0.5, 0.5)
        spec = specular_radiance(relit.incident, r @ sh_frame_matrix(glossy_tf.up).T,
                                 specular_colour(glossy_tf.albedo, mat.metallic), lobe_gains(4, mat.roughness))
        want = np.asarray(relit.diffuse, dtype=np.float64) + spec
        err = float(np.abs(got - want).max() / np.abs(want).max())
        print(f"glossy per-vertex lobe: max error {err:.2e} of max |radiance|")
        assert err <= VIEWER_GLOSSY_VERTEX_RTOL
        # the highlight depends on the eye: a vertex-independent sum would not follow it
        assert np.abs(spec).max() > 100 * VIEWER_GLOSSY_VERTEX_RTOL * np.abs(want).max()
        d.execute_script("window.prtbakeView.setSpin('camera')")
        import time
        time.sleep(0.5)
        moving = d.execute_script("return window.prtbakeView.renderPath()")
        d.execute_script("window.prtbakeView.setSpin(false)")
        assert moving.startswith("forward"), moving
        time.sleep(0.5)  # the exact frame follows 150 ms after the last move
        assert d.execute_script("return window.prtbakeView.renderPath()") == "deferred"


def test_compressed_glossy_page_relights_from_the_compressed_matrices(glossy_tf, page, tmp_path):  # noqa: F811
    """A compressed glossy file (matrices as clusters, weights and bases) is sent as it is stored, smaller than
    its matrices, and the page's frame matches render_glossy of the compressed form as the whole one does."""
    from prtbake.compress import compress_transfer_file, save_compressed
    from prtbake.transfer import load_transfer

    lighting = resolve_probe(str(STUDIO), n_bands=4, up="y")
    ctf, _ = compress_transfer_file(glossy_tf, clusters=4, pca=3, matrix_clusters=6, matrix_pca=8)
    path = tmp_path / "g.cpca.npz"
    save_compressed(path, ctf)
    back = load_transfer(path)
    rot = (30.0, 0.0, 0.0)
    with ViewerServer(back, lighting, exposure=-1.0, rotation=rot) as server:
        import json

        scene = json.loads(server._route("/api/scene.json")[0])
        rec = next(m for m in scene["modes"] if m.get("glossy"))["glossy"]
        assert rec["compressed"]["clusters"] == 6 and rec["compressed"]["pca"] == 8
        size = len(server._route(rec["url"])[0])
        whole = len(back.vertices) * (16 * 16 + 8) * 4
        assert size < whole / 2, (size, whole)
        d = page(server)
        cam = _camera(d)
        ref, edge, hit = _reference(back, lighting, cam, rot, -1.0)
        got = _snapshot(d)
        diff = np.abs(got - ref)[~edge]
        mean, p99, big = float(diff.mean()), float(np.percentile(diff, 99)), int(diff.max())
        print(f"compressed glossy: mean {mean:.4f}, p99 {p99:.0f}, max {big} (8-bit sRGB); payload {size} of {whole} bytes")
        assert mean <= VIEWER_MEAN_8BIT and p99 <= VIEWER_P99_8BIT and big <= VIEWER_MAX_8BIT
