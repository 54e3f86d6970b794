"""The viewer's JavaScript SH rotation (prtbake/viewer/static/shrot.js), run in headless Chromium.

Every check runs inside the browser (the ``browser`` fixture of conftest.py) and compares with the
Python it ports: :func:`prtbake.rotation.sh_rotation` (default method "ivanic"),
:func:`prtbake.relight.rotation_matrix`, :func:`prtbake.relight.rotate_light` /
:func:`prtbake.relight.relight`, :func:`prtbake.frames.sh_frame_matrix` and the background map of
:func:`prtbake.render.probe_background`, plus an independent route: ``eval_sh(R d) = D eval_sh(d)``
with :func:`prtbake.sh.eval_sh`.  The functions are reached two ways, each a ``page`` parameter:

* ``viewer``: the viewer page itself (:class:`prtbake.viewer.server.ViewerServer` on a tiny bake),
  through ``window.prtbakeView`` (which re-exports shrot.js), the page's public hook;
* ``module``: shrot.js alone on a bare page, through the ``globalThis.prtbakeSH`` it sets — so a
  fault in the port is told apart from one in the page.

Rotations: seeded uniform random ones (normalised Gaussian quaternions), identity and
near-identity, 180° turns, reflections (det −1), gimbal lock (pitch ±90°) and a float32-rounded
matrix, at 1–5 bands (and 9, 16 for the random ones).
"""

from __future__ import annotations

import shutil
import statistics
import timeit
from pathlib import Path

import numpy as np
import pytest

from prtbake import frames, lighting, relight, sh
from prtbake import rotation as rt

#: The viewer's bound on |D_js − D_python|: what a float32 shader needs (the rotated light goes to the
#: GPU as float32 uniforms, ~6e-8 relative), with margin.
ISSUE_TOL = 1e-5
#: The bound measured for it here.  Both sides run the same recurrence in float64 and differ only in
#: the order of the sums (numpy's matrix products against shrot.js's loops): measured max
#: |D_js − D_python| = 3.3e-16 at 1–5 bands and 1.5e-15 at 16 (the eval_sh route: 1.9e-14, eval_sh's own
#: rounding at 16 bands; rotation_matrix 1.1e-16; rotate_light 2.6e-16 of max|L|).  1e-12 leaves two
#: to three decades for rounding, yet a float32 step anywhere (>= 1e-8; checked by mutation: one
#: Math.fround in the band loop fails it) or a wrong term of the recurrence (O(0.1)) fails it.
FLOAT64_TOL = 1e-12
#: Float32Array coefficients in, Float32Array out, relative to max|L|: two float32 roundings (of L
#: going in, of the result coming out), 2^-24 ≈ 6e-8 of an entry each, an entry being at most its
#: band's norm, √(2l+1) ≤ 3 × max|L| at 5 bands: ≤ 3.6e-7; 1e-6.
FLOAT32_RTOL = 1e-6

STATIC_DIR = Path(__file__).resolve().parents[1] / "prtbake" / "viewer" / "static"
DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
SEED = 20261214

#: How each page exposes the functions.
API = {"viewer": "window.prtbakeView", "module": "globalThis.prtbakeSH"}


# ----------------------------------------------------------------------------
# pages
# ----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def page_urls(static_server, tmp_path_factory):
    """URLs of the viewer page (a ViewerServer on a tiny bake) and of a bare page importing shrot.js,
    and the light coefficients the viewer serves."""
    from prtbake import bake, procedural
    from prtbake.viewer.server import ViewerServer

    bare = tmp_path_factory.mktemp("shrot-page")
    shutil.copy(STATIC_DIR / "shrot.js", bare / "shrot.js")
    (bare / "index.html").write_text(
        '<!doctype html><meta charset="utf-8"><title>shrot.js</title>\n'
        '<script type="module">import * as m from "./shrot.js"; window.shrotModule = m;</script>\n')
    mesh = procedural.write_mesh_ply(tmp_path_factory.mktemp("shrot-mesh") / "sphere.ply",
                                     procedural.sphere_on_plane(1, 4))
    tf = bake.bake(mesh, n_bands=4, samples=16, workers=1)
    with ViewerServer(tf, "procedural:sky") as server:
        yield {"viewer": server.url, "module": static_server(bare), "light": np.asarray(server.lighting.coeffs)}


def _open(browser, url, expr):
    """Load ``url`` (unless it is the current page) and wait for ``expr`` and, on the viewer page,
    its first frame (``prtbakeView.ready``)."""
    if browser.current_url != url:
        browser.get(url)
    err = browser.execute_async_script(
        """
        const [expr, done] = [arguments[0], arguments[arguments.length - 1]];
        const t0 = performance.now();
        (function poll() {
          let api;
          try { api = eval(expr); } catch (e) { api = undefined; }
          if (api !== undefined && api.shRotation !== undefined) {
            Promise.resolve(api.ready).then(() => done(null), (e) => done("ready rejected: " + e));
          } else if (performance.now() - t0 > 30000) {
            done(expr + " did not appear within 30 s");
          } else {
            setTimeout(poll, 20);
          }
        })();
        """, expr)
    assert err is None, f"{url}: {err}; console: {browser.get_log('browser')}"


@pytest.fixture(scope="module", params=["viewer", "module"])
def page_name(request):
    """Module scope, so that pytest runs every test on one page before switching to the other."""
    return request.param


@pytest.fixture
def page(browser, page_urls, page_name):
    """(browser, JS expression of the API object) with that page loaded and ready."""
    _open(browser, page_urls[page_name], API[page_name])
    return browser, API[page_name]


@pytest.fixture
def viewer_page(browser, page_urls):
    """(browser, "window.prtbakeView") with the viewer page loaded and ready."""
    _open(browser, page_urls["viewer"], API["viewer"])
    return browser, API["viewer"]


def _call(page, body, *args):
    """Run ``body`` in the page; JS exceptions come back as RuntimeError.

    ``body`` sees ``api`` (the page's API object), ``sh`` (shrot.js's ``globalThis.prtbakeSH``, for
    the functions the viewer does not re-export) and ``args``.
    """
    browser, api = page
    out = browser.execute_script(
        f"const api = {api}; const sh = globalThis.prtbakeSH; const args = arguments;\n"
        "try { return {ok: (() => {" + body + "})()}; }\n"
        "catch (e) { return {error: [e.constructor.name, String(e.message)]}; }", *args)
    if "error" in out:
        raise RuntimeError(f"{out['error'][0]}: {out['error'][1]}")
    return out["ok"]


def _error(page, body, *args):
    """[constructor name, message] of the exception ``body`` throws (None if it throws none)."""
    browser, api = page
    return browser.execute_script(
        f"const api = {api}; const sh = globalThis.prtbakeSH; const args = arguments;\n"
        "try { (() => {" + body + "})(); return null; }\n"
        "catch (e) { return [e.constructor.name, String(e.message), e instanceof Error]; }", *args)


# ----------------------------------------------------------------------------
# the rotations
# ----------------------------------------------------------------------------
def _rotations():
    """[(label, R (3, 3) float64 or float32)]: 31 seeded cases covering the awkward ones."""
    rng = np.random.default_rng(SEED)
    q = rng.normal(size=(12, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)  # a normalised Gaussian 4-vector: uniform on SO(3)
    cases = [(f"random{i}", R) for i, R in enumerate(rt.quat_to_matrix(q))]
    axis = rng.normal(size=3)
    cases += [("identity", np.eye(3)),
              ("angle 1e-9", rt.axis_angle_to_matrix(axis, 1e-9)),
              ("angle 1e-4", rt.axis_angle_to_matrix(axis, 1e-4)),
              ("angle -1e-6 about z", rt.axis_angle_to_matrix([0, 0, 1], -1e-6))]
    u = axis / np.linalg.norm(axis)
    cases += [("180 about x", np.diag([1.0, -1.0, -1.0])), ("180 about y", np.diag([-1.0, 1.0, -1.0])),
              ("180 about z", np.diag([-1.0, -1.0, 1.0])), ("180 about u", 2 * np.outer(u, u) - np.eye(3)),
              ("angle pi-1e-7 about u", rt.axis_angle_to_matrix(u, np.pi - 1e-7))]
    cases += [("-random0", -cases[0][1]), ("-random1", -cases[1][1]),
              ("mirror z . random2", np.diag([1.0, 1.0, -1.0]) @ cases[2][1]),
              ("mirror x", np.diag([-1.0, 1.0, 1.0])), ("-identity", -np.eye(3))]
    cases += [("yaw 30 pitch 90 roll 45", relight.rotation_matrix(30, 90, 45)),
              ("yaw -70 pitch -90 roll 10", relight.rotation_matrix(-70, -90, 10)),
              ("pitch 90", relight.rotation_matrix(0, 90, 0)),
              ("yaw 180 pitch -90 roll 180", relight.rotation_matrix(180, -90, 180)),
              ("float32 random3", cases[3][1].astype(np.float32))]
    return cases


ROTATIONS = _rotations()


def _bands_for(label):
    return (1, 2, 3, 4, 5, 9, 16) if label.startswith("random") else (1, 2, 3, 4, 5)


_JS_ROTATIONS: dict = {}


def _js_rotations(page):
    """{(label, n): D_js (n², n²)} for every rotation and band count, in one call (kept per page)."""
    if page[1] in _JS_ROTATIONS:
        return _JS_ROTATIONS[page[1]]
    jobs = [(label, [float(x) for x in np.asarray(R).ravel()], n) for label, R in ROTATIONS for n in _bands_for(label)]
    out = _call(page, "return args[0].map(([R, n]) => Array.from(api.shRotation(R, n)));",
                [[R, n] for _, R, n in jobs])
    _JS_ROTATIONS[page[1]] = {(label, n): np.array(d).reshape(n * n, n * n) for (label, _, n), d in zip(jobs, out)}
    return _JS_ROTATIONS[page[1]]


def test_cases_cover_what_the_brief_asks():
    dets = [np.linalg.det(np.asarray(R, np.float64)) for _, R in ROTATIONS]
    assert len(ROTATIONS) >= 20
    assert sum(d < 0 for d in dets) == 5 and all(abs(abs(d) - 1) < 1e-6 for d in dets)
    assert sum(label.startswith("random") for label, _ in ROTATIONS) == 12


def test_sh_rotation_matches_python(page, record_property):
    """shRotation(R, n) = prtbake.rotation.sh_rotation(R, n) at 1–5 bands (9, 16 for random R)."""
    js = _js_rotations(page)
    errs = {key: float(np.abs(D - rt.sh_rotation(dict(ROTATIONS)[key[0]], key[1])).max()) for key, D in js.items()}
    worst = max(errs, key=errs.get)
    record_property("max_abs_error", errs[worst])
    low = max(e for (label, n), e in errs.items() if n <= 5)
    print(f"\nshRotation vs sh_rotation ({page[1]}): max |D_js - D_py| = {low:.2g} at 1-5 bands, "
          f"{errs[worst]:.2g} at {worst}; {len(errs)} matrices")
    assert errs[worst] <= ISSUE_TOL
    assert errs[worst] <= FLOAT64_TOL, worst


def test_sh_rotation_is_equivariant(page):
    """The independent route: eval_sh(R d) = D_js eval_sh(d) for random unit d (and det −1 R)."""
    js = _js_rotations(page)
    rng = np.random.default_rng(SEED + 1)
    d = rng.normal(size=(64, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    worst = 0.0
    for (label, n), D in js.items():
        R = np.asarray(dict(ROTATIONS)[label], dtype=np.float64)
        Rd = d @ R.T
        Rd /= np.linalg.norm(Rd, axis=1, keepdims=True)  # the float32 case is orthogonal to 1e-7 only
        tol = 1e-6 if label == "float32 random3" else FLOAT64_TOL
        err = float(np.abs(sh.eval_sh(Rd, n) - sh.eval_sh(d, n) @ D.T).max())
        assert err <= tol, (label, n, err)
        if label != "float32 random3":
            worst = max(worst, err)
    print(f"\neval_sh(R d) - D_js eval_sh(d) ({page[1]}): max {worst:.2g}")


def test_sh_rotation_output_layout(page):
    """Float64Array of length n⁴, block diagonal with exact zeros off the blocks, D(I) = I to rounding
    (not exactly: the recurrence's g(n)·f(m) products round, in Python too: 2.2e-16 at 5 bands)."""
    info = _call(page, """
        const D = api.shRotation(args[0], 4);
        const I = api.shRotation([1, 0, 0, 0, 1, 0, 0, 0, 1], 5);
        return [D.constructor.name, D.length, Array.from(I)];
        """, [float(x) for x in ROTATIONS[0][1].ravel()])
    assert info[:2] == ["Float64Array", 256]
    assert np.abs(np.array(info[2]).reshape(25, 25) - np.eye(25)).max() <= FLOAT64_TOL
    D = _js_rotations(page)[("random0", 5)]
    band = sh.band_of_each(5)
    assert (D[band[:, None] != band[None, :]] == 0).all()


def test_rotation_matrix_matches_python(page):
    """rotationMatrix(yaw, pitch, roll) (degrees) = prtbake.relight.rotation_matrix, defaults 0."""
    angles = [(0, 0, 0), (30, 0, 0), (0, 40, 0), (0, 0, -50), (30, 90, 45), (-70, -90, 10), (180, 180, 180),
              (720.5, -1000, 359.9), (1e-9, -1e-9, 1e-9)]
    rng = np.random.default_rng(SEED + 2)
    angles += [tuple(a) for a in rng.uniform(-360, 360, size=(8, 3)).tolist()]
    out = _call(page, "return args[0].map((a) => Array.from(api.rotationMatrix(...a)))", angles)
    err = max(float(np.abs(np.array(m).reshape(3, 3) - relight.rotation_matrix(*a)).max()) for a, m in zip(angles, out))
    print(f"\nrotationMatrix vs rotation_matrix ({page[1]}): max {err:.2g}")
    assert err <= FLOAT64_TOL
    assert _call(page, "return Array.from(api.rotationMatrix())") == np.eye(3).ravel().tolist()
    assert _call(page, "return Array.from(api.rotationMatrix(90))") == pytest.approx(
        relight.rotation_matrix(90).ravel().tolist(), abs=1e-16)


def _rotate_in_js(page, L, angles, f32=False):
    """L (c, 3) turned in the page by rotationMatrix(*angles) → shRotation → rotateCoeffs."""
    n = sh.n_bands_of(L.shape[0])
    arr = "Float32Array" if f32 else "Float64Array"
    out = _call(page, f"""
        const [L, n, a] = args;
        const D = api.shRotation(api.rotationMatrix(...a), n);
        const r = api.rotateCoeffs(D, {arr}.from(L), n);
        return [r.constructor.name, Array.from(r)];
        """, L.ravel().tolist(), n, list(angles))
    return out[0], np.array(out[1]).reshape(L.shape)


ANGLES = [(0, 0, 0), (37, -21, 64), (180, 90, 0), (-120, 45, 170)]


def test_rotate_coeffs_matches_rotate_light_analytic(page):
    """rotateCoeffs(shRotation(rotationMatrix(a)), L) = rotate_light(L, rotation_matrix(a)), sun and sky."""
    for n in (1, 2, 3, 4, 5):
        L = lighting.sun_and_sky((0.3, 0.8, 0.5), n)
        for a in ANGLES:
            kind, got = _rotate_in_js(page, L, a)
            assert kind == "Float64Array"
            want = relight.rotate_light(L, relight.rotation_matrix(*a))
            assert np.abs(got - want).max() <= FLOAT64_TOL * np.abs(L).max(), (n, a)
            kind, got32 = _rotate_in_js(page, L, a, f32=True)
            assert kind == "Float32Array"
            assert np.abs(got32 - want).max() <= FLOAT32_RTOL * np.abs(L).max(), (n, a)


@pytest.mark.data
def test_rotate_coeffs_matches_rotate_light_real_probe(page):
    """The same on a real probe's coefficients (Grace Cathedral, projected with prtbake.lighting)."""
    path = DATA / "probes" / "grace_latlong.exr"
    if not path.is_file():
        pytest.skip(f"real probe not found: {path} (../shared/data is absent)")
    L = lighting.project_probe(lighting.load_probe(path), 5)
    worst = 0.0
    for a in ANGLES:
        _, got = _rotate_in_js(page, L, a)
        want = relight.rotate_light(L, relight.rotation_matrix(*a))
        worst = max(worst, float(np.abs(got - want).max() / np.abs(L).max()))
    print(f"\nrotateCoeffs vs rotate_light, grace ({page[1]}): max {worst:.2g} of max|L|")
    assert worst <= FLOAT64_TOL


def test_relit_result_matches_relight(page):
    """The viewer's whole chain, the shader's dot product written out in JS: T · D(R) L = relight(T, L, R)."""
    rng = np.random.default_rng(SEED + 3)
    n = 4
    T = rng.normal(size=(40, n * n)) * 0.1
    L = lighting.sun_and_sky((-0.2, 0.9, 0.1), n)
    for a in ANGLES:
        B = np.array(_call(page, """
            const [T, L, n, a] = args;
            const c = n * n;
            const Lr = api.rotateCoeffs(api.shRotation(api.rotationMatrix(...a), n), Float64Array.from(L), n);
            return T.map((t) => [0, 1, 2].map((k) => t.reduce((s, ti, i) => s + ti * Lr[3 * i + k], 0)));
            """, T.tolist(), L.ravel().tolist(), n, list(a)))
        want = relight.relight(T, L, relight.rotation_matrix(*a))
        assert np.abs(B - want).max() <= FLOAT64_TOL * np.abs(want).max(), a


@pytest.mark.parametrize("up", ["y", "z"])
def test_frames_and_background_matrix(page, up):
    """shFrameMatrix(up) = frames.sh_frame_matrix(up); backgroundMatrix(R, up) = Rᵀ P (probe_background)."""
    P = frames.sh_frame_matrix(up)
    assert _call(page, "return Array.from(sh.shFrameMatrix(args[0]))", up) == P.ravel().tolist()
    for label, R in ROTATIONS[:3] + ROTATIONS[-2:-1]:
        M = np.array(_call(page, "return Array.from(sh.backgroundMatrix(args[0], args[1]))",
                           [float(x) for x in np.asarray(R).ravel()], up)).reshape(3, 3)
        assert np.abs(M - R.T @ P).max() <= FLOAT64_TOL, label


def test_viewer_reexports_shrot(viewer_page):
    """prtbakeView.shRotation / rotationMatrix / rotateCoeffs are shrot.js's own (one implementation)."""
    same = _call(viewer_page, "return ['shRotation', 'rotationMatrix', 'rotateCoeffs'].map((k) => api[k] === sh[k])")
    assert same == [True, True, True]


def test_viewer_light_follows_its_rotation_control(viewer_page, page_urls):
    """Through the page's own hook: setProbeRotation(a), then the page's rotated light coefficients
    (prtbakeView.lightCoefficients(), what it uploads to the GPU) = rotate_light(L, rotation_matrix(a))."""
    page = viewer_page
    L = page_urls["light"]
    try:
        for a in ANGLES + [(15, 90, -30)]:
            got = _call(page, "api.setProbeRotation(...args[0]); "
                              "return [api.getProbeRotation(), api.lightCoefficients()];", list(a))
            assert got[0] == list(a)
            want = relight.rotate_light(L, relight.rotation_matrix(*a))
            assert np.abs(np.array(got[1]).reshape(L.shape) - want).max() <= FLOAT64_TOL * np.abs(L).max(), a
    finally:
        _call(page, "api.setProbeRotation(0, 0, 0); return null;")


# ----------------------------------------------------------------------------
# input validation
# ----------------------------------------------------------------------------
I9 = "[1, 0, 0, 0, 1, 0, 0, 0, 1]"
BAD = [
    (f"api.shRotation([1, 0, 0], 2)", "RangeError", "shRotation: R must have 9 entries (row-major 3×3), got 3"),
    ("api.shRotation(null, 2)", "TypeError", "shRotation: R must be an array of 9 numbers (row-major 3×3), got null"),
    ("api.shRotation('abcdefghi', 2)", "TypeError", "R must be an array of 9 numbers (row-major 3×3), got the string"),
    ("api.shRotation(5, 2)", "TypeError", "R must be an array of 9 numbers (row-major 3×3), got 5"),
    ("api.shRotation([1, 0, 0, 0, 1, 0, 0, 0, NaN], 2)", "RangeError", "shRotation: R[8] must be finite, got NaN"),
    ("api.shRotation([1, 0, 0, 0, Infinity, 0, 0, 0, 1], 2)", "RangeError", "R[4] must be finite, got Infinity"),
    ("api.shRotation([1, 0, 0, 0, 1, 0, 0, 0, '1'], 2)", "TypeError", "shRotation: R[8] must be a number, got the string"),
    ("api.shRotation([1.01, 0, 0, 0, 1, 0, 0, 0, 1], 2)", "RangeError",
     "shRotation: R is not orthogonal: max|R Rᵀ − I| = 0.0201 > 0.000001"),
    ("api.shRotation([1, 1e-3, 0, 0, 1, 0, 0, 0, 1], 2)", "RangeError", "R is not orthogonal"),
    ("api.shRotation([0, 0, 0, 0, 0, 0, 0, 0, 0], 2)", "RangeError", "R is not orthogonal"),
    ("api.shRotation(Array(9).fill(1 + 6e-7).map((x, k) => k % 4 ? 0 : x), 2)", "RangeError", "R is not orthogonal"),
    (f"api.shRotation({I9}, 0)", "RangeError", "shRotation: nBands must be in 1..16, got 0"),
    (f"api.shRotation({I9}, 17)", "RangeError", "shRotation: nBands must be in 1..16, got 17"),
    (f"api.shRotation({I9}, -1)", "RangeError", "nBands must be in 1..16, got -1"),
    (f"api.shRotation({I9}, 2.5)", "TypeError", "shRotation: nBands must be an integer, got 2.5"),
    (f"api.shRotation({I9}, '3')", "TypeError", "nBands must be an integer, got the string \"3\""),
    (f"api.shRotation({I9}, true)", "TypeError", "nBands must be an integer, got boolean"),
    (f"api.shRotation({I9})", "TypeError", "nBands must be an integer, got undefined"),
    (f"api.shRotation({I9}, NaN)", "TypeError", "nBands must be an integer, got NaN"),
    (f"api.rotateCoeffs(api.shRotation({I9}, 2), new Float64Array(11), 2)", "RangeError",
     "rotateCoeffs: coeffs must have 12 entries for nBands = 2, got 11"),
    (f"api.rotateCoeffs(api.shRotation({I9}, 2), new Float64Array(12), 3)", "RangeError",
     "rotateCoeffs: D must have 81 entries for nBands = 3, got 16"),
    ("api.rotateCoeffs(new Float64Array(15), new Float64Array(12), 2)", "RangeError", "D must have 16 entries"),
    (f"api.rotateCoeffs(api.shRotation({I9}, 2), Float64Array.from({{length: 12}}, (_, k) => k === 5 ? NaN : 0), 2)",
     "RangeError", "rotateCoeffs: coeffs[5] must be finite, got NaN"),
    (f"api.rotateCoeffs(api.shRotation({I9}, 2), Array(12).fill('x'), 2)", "TypeError",
     "rotateCoeffs: coeffs[0] must be a number"),
    (f"api.rotateCoeffs(api.shRotation({I9}, 2), null, 2)", "TypeError", "coeffs must be an array of 12 numbers, got null"),
    (f"api.rotateCoeffs(api.shRotation({I9}, 2), new Float64Array(12), 0)", "RangeError",
     "rotateCoeffs: nBands must be in 1..16, got 0"),
    ("api.rotationMatrix(NaN)", "RangeError", "rotationMatrix: yawDeg must be finite, got NaN"),
    ("api.rotationMatrix(0, Infinity)", "RangeError", "rotationMatrix: pitchDeg must be finite, got Infinity"),
    ("api.rotationMatrix(0, 0, '45')", "TypeError", "rotationMatrix: rollDeg must be a number, got the string \"45\""),
    ("api.rotationMatrix(null)", "TypeError", "yawDeg must be a number, got null"),
    ("sh.shFrameMatrix('x')", "RangeError", "shFrameMatrix: up must be \"y\" or \"z\", got the string \"x\""),
    (f"sh.backgroundMatrix({I9}, 'Y')", "RangeError", "up must be \"y\" or \"z\", got the string \"Y\""),
    ("sh.backgroundMatrix([2, 0, 0, 0, 1, 0, 0, 0, 1], 'y')", "RangeError", "backgroundMatrix: R is not orthogonal"),
]


@pytest.mark.parametrize("expr, kind, message", BAD, ids=[b[0][4:60] for b in BAD])
def test_bad_input_throws(page, expr, kind, message):
    """Each bad input throws a TypeError/RangeError (an Error) whose message names the function and argument."""
    err = _error(page, f"return {expr};")
    assert err is not None, f"{expr} did not throw"
    assert err[0] == kind and err[2] is True, err
    assert message in err[1], err


def test_orthogonality_tolerance_and_float32(page):
    """Accepted: R with max|R Rᵀ − I| just under 1e-6, and a float32 rotation (Float32Array, ~1e-7 off)."""
    R32 = np.float32(ROTATIONS[3][1])
    out = _call(page, """
        const a = api.shRotation(Array(9).fill(1 + 4e-7).map((x, k) => k % 4 ? 0 : x), 2);
        const b = api.shRotation(Float32Array.from(args[0]), 3);
        return [a.length, Array.from(b)];
        """, R32.ravel().tolist())
    assert out[0] == 16
    assert np.abs(np.array(out[1]).reshape(9, 9) - rt.sh_rotation(R32, 3)).max() <= FLOAT64_TOL


# ----------------------------------------------------------------------------
# speed (reported, not asserted: timings on a shared 2-core machine are noise-bound)
# ----------------------------------------------------------------------------
def test_time_sh_rotation(page, record_property):
    """Median time of one shRotation in the browser at 4 and 9 bands (and one frame's rotation work:
    rotationMatrix + shRotation + rotateCoeffs at 4 bands), against prtbake's Python single call."""
    R = [float(x) for x in ROTATIONS[0][1].ravel()]
    lines = []
    for n, what in ((4, "shRotation"), (9, "shRotation"), (4, "frame")):
        body = ("const f = () => api.rotateCoeffs(api.shRotation(api.rotationMatrix(12, 34, 56), n), L, n);"
                if what == "frame" else "const f = () => api.shRotation(R, n);")
        res = _call(page, """
            const [R, n, reps, batches] = args;
            const L = new Float32Array(3 * n * n).fill(0.5);
            """ + body + """
            let last;
            for (let i = 0; i < reps; i++) last = f();            // warm-up (JIT)
            const t = [];
            for (let b = 0; b < batches; b++) {
              const t0 = performance.now();
              for (let i = 0; i < reps; i++) last = f();
              t.push((performance.now() - t0) / reps);
            }
            return [t, Array.from(last)];
            """, R, n, 200, 25)
        us = statistics.median(res[0]) * 1e3
        if what == "shRotation":
            D = np.array(res[1]).reshape(n * n, n * n)
            assert np.abs(D - rt.sh_rotation(ROTATIONS[0][1], n)).max() <= FLOAT64_TOL
            Rm = ROTATIONS[0][1]
            py = min(timeit.repeat(lambda: rt.sh_rotation(Rm, n), number=200, repeat=5)) / 200 * 1e6
            lines.append(f"shRotation n_bands={n}: {us:.2f} us median (25 x 200 calls); "
                         f"Python sh_rotation {py:.1f} us")
        else:
            lines.append(f"frame (rotationMatrix + shRotation + rotateCoeffs) n_bands={n}: {us:.2f} us median")
        record_property(f"{what}_{n}_us", us)
    print("\n" + "\n".join(f"[{page[1]}] {s}" for s in lines))
