"""The viewer relights a clustered-PCA file from its compressed form (headless Chromium, software WebGL2).

The page is sent only the clusters, weight codes, albedo factors and bases (prtbake/viewer/cpca.py)
and projects the rotated light onto the bases in JavaScript (static/cpca.js); its per-vertex
radiance is checked against :meth:`prtbake.compress.CompressedTransfer.relight`.
"""

from __future__ import annotations

import numpy as np
import pytest

from prtbake import procedural
from prtbake.bake import bake
from prtbake.compress import compress_transfer_file, save_compressed
from prtbake.mesh import Mesh
from prtbake.relight import rotation_matrix
from prtbake.scenes import resolve_probe
from prtbake.transfer import load_transfer
from prtbake.viewer.server import ViewerServer

from test_view_browser import SKY, _await_ready, _snapshot
from tolerances import VIEWER_PATHS_8BIT

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def compressed(tmp_path_factory):
    """A sphere on a red floor (331 vertices), baked at 4 bands grey (shadowed) and coloured
    (interreflected), compressed to 6 clusters × 5 basis vectors: grey with 16-bit weights, coloured with 8-bit and float32."""
    d = tmp_path_factory.mktemp("view-cpca")
    m = procedural.sphere_on_plane(2, 12)
    albedo = m["albedo"].copy()
    albedo[m["vertices"][:, 1] < 1e-9] = (0.75, 0.3, 0.2)
    grey = Mesh.from_arrays(m["vertices"], m["faces"], m["normals"], m["albedo"])
    red = Mesh.from_arrays(m["vertices"], m["faces"], m["normals"], albedo)
    out = {}
    for name, mesh, mode in (("grey", grey, "shadowed"), ("coloured", red, "interreflected")):
        tf = bake(mesh, 4, mode, samples=32, seed=1, workers=2)
        for bits in ((16,) if name == "grey" else (8, 32)):
            ctf, _ = compress_transfer_file(tf, clusters=6, pca=5, weight_bits=bits)
            p = d / f"{name}{bits}.cpca.npz"
            save_compressed(p, ctf)
            out[(name, bits)] = p
    return out


def test_page_relights_the_compressed_form(compressed, browser):
    lighting = resolve_probe(str(SKY), n_bands=4, up="y")
    for (name, bits), path in compressed.items():
        ct = load_transfer(path).compressed
        with ViewerServer(path, lighting) as server:
            browser.get(server.url)
            r = _await_ready(browser)
            assert r["ok"], f"the page failed: {r.get('error')}; console: {browser.get_log('browser')}"
            assert browser.execute_script("return window.prtbakeView.transferPath()") == "cpca"
            for rot in ((0, 0, 0), (73.0, -41.0, 12.0)):
                browser.execute_script("window.prtbakeView.setProbeRotation(...arguments[0])", list(rot))
                got = np.reshape(browser.execute_script("return window.prtbakeView.vertexRadiance()"), (-1, 3))
                R = rotation_matrix(*rot)
                ref = ct.relight(lighting.coeffs, R).astype(np.float64)
                # both sum P + 1 float32 products per vertex and channel (in different orders, the page with
                # each weight's step folded into its cluster's projection): each term is rounded at most
                # 3 times (2⁻²⁴ each), so |GPU − numpy| ≤ (P + 1) · 3 · 2⁻²⁴ · Σ|terms| · scale; 4x that
                G = np.abs(ct.project_light(lighting.coeffs, R).astype(np.float64))  # (K, P + 1, 3)
                k = ct.cluster.astype(np.intp)
                terms = G[k, 0] + np.einsum("vp,vpc->vc", np.abs(ct.weights.astype(np.float64)), G[k, 1:])
                if ct.scale is not None:
                    terms *= ct.scale.astype(np.float64)
                bound = 4 * (ct.n_pca + 1) * 3 * 2.0**-24 * terms + 1e-30
                excess = float((np.abs(got - ref) / bound).max())
                print(f"{name} {bits}-bit, rotation {rot}: max |GPU - relight| / bound = {excess:.3f}")
                assert excess <= 1.0, (name, bits, rot, excess)


@pytest.mark.parametrize("which", ["compressed", "attributes"])
def test_still_camera_relights_only_the_vertices_it_sees(compressed, browser, tmp_path, which):
    """From a still camera the page relights only the vertices its hit buffer names (the subset, renumbered;
    ``?subset_min=0`` asks for it on this small mesh): the frame equals the forward path's, which relights
    every vertex, and turning the light keeps it so — for a compressed file and an uncompressed bake (the
    vertex-attribute path)."""
    from prtbake.transfer import save_transfer

    lighting = resolve_probe(str(SKY), n_bands=4, up="y")
    path = compressed[("coloured", 8)]
    if which == "attributes":
        m = procedural.sphere_on_plane(2, 12)
        mesh = Mesh.from_arrays(m["vertices"], m["faces"], m["normals"], m["albedo"])
        path = save_transfer(tmp_path / "plain.npz", bake(mesh, 4, "shadowed", samples=32, seed=1, workers=2))
    n = len(load_transfer(path).vertices)
    with ViewerServer(path, lighting) as server:
        browser.get(server.url + "?size=160x120&subset_min=0")
        r = _await_ready(browser)
        assert r["ok"], f"the page failed: {r.get('error')}"
        assert browser.execute_script("return window.prtbakeView.transferPath()") == (
            "cpca" if which == "compressed" else "attributes")
        cam0 = browser.execute_script("return window.prtbakeView.getCamera()")
        # look at the sphere from close by, so that part of the mesh is out of the frame
        browser.execute_script("window.prtbakeView.setCamera(arguments[0])",
                               {"eye": [0.0, 0.6, 1.2], "target": [0.0, 0.4, 0.0]})
        for rot in ((0, 0, 0), (73.0, -41.0, 12.0)):
            browser.execute_script("window.prtbakeView.setProbeRotation(...arguments[0])", list(rot))
            shots, subsets = {}, {}
            for p in ("deferred", "forward"):
                browser.execute_script("window.prtbakeView.setRenderPath(arguments[0])", p)
                shots[p] = _snapshot(browser)
                subset = subsets[p] = browser.execute_script("return window.prtbakeView.radianceSubset()")
                if p == "deferred":
                    assert subset is not None and 0 < subset < n, subset
                else:
                    assert subset is None
            print(f"rotation {rot}: subset of {subsets['deferred']} of {n} vertices; paths differ by at most "
                  f"{np.abs(shots['deferred'] - shots['forward']).max()}")
            assert np.abs(shots["deferred"] - shots["forward"]).max() <= VIEWER_PATHS_8BIT
            assert shots["deferred"].std() > 5  # a picture, not a blank frame
        # a dragged light draws from the half-resolution hit buffer (its own subset: fewer vertices, in
        # another order, from the whole scene's view); once it stops, the exact frame's subset is the
        # full-resolution one again (each target keeps its own)
        import time

        browser.execute_script("window.prtbakeView.setRenderPath(null); window.prtbakeView.setCamera(arguments[0])",
                               cam0)
        _snapshot(browser)  # the camera moved: drawn forward; the next frame from the hit buffer
        _snapshot(browser)
        full = browser.execute_script("return window.prtbakeView.radianceSubset()")
        browser.execute_script("window.prtbakeView.setSpin('light')")
        time.sleep(0.6)
        during = browser.execute_script("return [window.prtbakeView.renderPath(), window.prtbakeView.radianceSubset()]")
        browser.execute_script("window.prtbakeView.setSpin(false)")
        time.sleep(0.5)
        assert during[0] == "deferred-half" and 0 < during[1] < full, (during, full)
        exact = _snapshot(browser)
        assert browser.execute_script("return window.prtbakeView.renderPath()") == "deferred"
        assert browser.execute_script("return window.prtbakeView.radianceSubset()") == full
        browser.execute_script("window.prtbakeView.setRenderPath('forward')")
        assert np.abs(exact - _snapshot(browser)).max() <= VIEWER_PATHS_8BIT
        # the per-vertex radiance read through the hook is still every vertex's
        got = browser.execute_script("return window.prtbakeView.vertexRadiance()")
        assert len(got) == 3 * n
