"""The viewer's server and the ``prtbake view`` command, without a browser.

The page itself (WebGL2, the screenshot against ``prtbake render``) is tested in
``tests/test_view_browser.py``; the JavaScript SH rotation in ``tests/test_view_shrot.py``.
"""

from __future__ import annotations

import http.client
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from prtbake import procedural
from prtbake.bake import bake
from prtbake.cli import main
from prtbake.errors import PrtbakeError
from prtbake.lighting import reconstruct_probe
from prtbake.mesh import Mesh
from prtbake.render import frame_mesh
from prtbake.scenes import resolve_probe
from prtbake.transfer import save_transfer
from prtbake.viewer.server import (MAX_PROBE_WIDTH, STATIC_DIR, ViewerServer, downsample_latlong, is_loopback,
                                   load_modes)

ROOT = Path(__file__).resolve().parents[1]
SKY = ROOT / "scenes" / "probes" / "sky.exr"
#: seconds the `prtbake view` subprocess may take to import, bake nothing, bind and print its URL
#: (measured ~1.5 s on the shared 2-core machine; 60 s tolerates a loaded CI runner)
START_TIMEOUT = 60.0
#: seconds from SIGINT to exit: the serve loop polls every 0.2 s and close() joins one thread
STOP_TIMEOUT = 5.0


def _mesh(coloured=False, floor_cells=6):
    m = procedural.sphere_on_plane(1, floor_cells)
    albedo = m["albedo"].copy()
    if coloured:
        albedo[m["vertices"][:, 1] < 1e-9] = (0.7, 0.3, 0.2)  # a red floor: (v, 3, c) transfer
    return Mesh.from_arrays(m["vertices"], m["faces"], m["normals"], albedo)


@pytest.fixture(scope="module")
def bakes(tmp_path_factory):
    """Small bakes of one mesh (117 vertices): shadowed .npz at 3 bands, interreflected .glb at 2 bands,
    a coloured bake of the same geometry, and a bake of another mesh."""
    d = tmp_path_factory.mktemp("view-bakes")
    mesh = _mesh()
    out = {"mesh": mesh}
    out["shadowed"] = save_transfer(d / "shadowed.npz", bake(mesh, 3, "shadowed", samples=32, seed=0, workers=1))
    out["inter"] = save_transfer(d / "inter.glb", bake(mesh, 2, "interreflected", samples=32, seed=0, workers=1))
    out["coloured"] = save_transfer(d / "coloured.npz", bake(_mesh(True), 3, "shadowed", samples=32, seed=0,
                                                             workers=1))
    out["other"] = save_transfer(d / "other.npz", bake(_mesh(floor_cells=4), 2, "shadowed", samples=16, seed=0,
                                                       workers=1))
    return out


def _get(server, path, method="GET", host=None, body=None):
    """(status, headers, body) of one raw request: the path goes on the wire exactly as written."""
    conn = http.client.HTTPConnection("127.0.0.1", server.port, timeout=10)
    try:
        conn.putrequest(method, path, skip_host=True, skip_accept_encoding=True)
        conn.putheader("Host", host or f"127.0.0.1:{server.port}")
        if body is not None:
            conn.putheader("Content-Length", str(len(body)))
        conn.endheaders(body)
        r = conn.getresponse()
        return r.status, {k.lower(): v for k, v in r.getheaders()}, r.read()
    finally:
        conn.close()


@pytest.fixture(scope="module")
def server(bakes):
    with ViewerServer([bakes["shadowed"], bakes["inter"]], str(SKY), rotation=(10, 20, 0), exposure=-1.5) as s:
        yield s


# ----------------------------------------------------------------------------
# binding and payloads
# ----------------------------------------------------------------------------
def test_binds_loopback_on_a_free_port_by_default(server):
    assert server.host == "127.0.0.1"
    assert server._httpd.server_address[0] == "127.0.0.1"
    assert server.port > 0
    assert server.url == f"http://127.0.0.1:{server.port}/"


def test_page_and_static_files(server):
    status, h, body = _get(server, "/")
    assert status == 200 and h["content-type"].startswith("text/html")
    assert body == (STATIC_DIR / "index.html").read_bytes()
    assert b'src="viewer.js"' in body and b'type="module"' in body
    for name, ctype in (("viewer.js", "text/javascript"), ("viewer.css", "text/css"), ("index.html", "text/html")):
        status, h, body = _get(server, "/" + name)
        assert status == 200 and h["content-type"].startswith(ctype), name
        assert body == (STATIC_DIR / name).read_bytes()
        assert h["cache-control"] == "no-store" and h["x-content-type-options"] == "nosniff"
    # a query string is ignored, the path must still match exactly
    assert _get(server, "/viewer.js?v=1")[0] == 200


def test_every_module_the_page_imports_is_served_as_javascript(server):
    """The page's ES modules, followed from viewer.js through their static and dynamic imports: each
    is a file directly in static/ (what the package data `viewer/static/*` ships), served as
    text/javascript (a module with another type is refused by the browser), and no .js file there
    is left unimported."""
    spec = re.compile(r"""(?:\bfrom\s*|\bimport\s*\(\s*)["']\./([A-Za-z0-9_.-]+\.js)["']""")
    seen, todo = set(), ["viewer.js"]
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        path = STATIC_DIR / name
        assert path.is_file() and path.parent == STATIC_DIR, name
        status, h, body = _get(server, "/" + name)
        assert status == 200 and h["content-type"].startswith("text/javascript"), name
        assert body == path.read_bytes()
        todo += spec.findall(body.decode())
    assert {"shaders.js", "gl.js", "lod.js", "camera.js", "renderer.js", "controls.js", "api.js", "shrot.js"} < seen
    assert seen == {p.name for p in STATIC_DIR.glob("*.js")}


def test_scene_json(server, bakes):
    status, h, body = _get(server, "/api/scene.json")
    assert status == 200 and h["content-type"] == "application/json" and h["cache-control"] == "no-store"
    s = json.loads(body)
    mesh = bakes["mesh"]
    assert s["n_vertices"] == mesh.n_vertices and s["n_faces"] == len(mesh.faces)
    assert [m["name"] for m in s["modes"]] == ["shadowed", "interreflected"]
    assert [m["n_bands"] for m in s["modes"]] == [3, 2]
    assert [m["texels_per_channel"] for m in s["modes"]] == [3, 1]  # ceil(9 / 4), ceil(4 / 4)
    assert s["light"]["n_bands"] == 3  # the largest transfer's bands by default
    assert s["rotation"] == [10.0, 20.0, 0.0] and s["exposure"] == -1.5 and s["tonemap"] == "aces"
    # the camera `prtbake render` frames by default (fov 40, 640x480)
    cam = frame_mesh(mesh.vertices, up="y", fov=40.0, width=640, height=480)
    assert np.allclose(s["camera"]["eye"], cam.eye) and np.allclose(s["camera"]["target"], cam.target)
    assert s["camera"]["up"] == list(cam.up) and s["camera"]["fov"] == 40.0
    assert np.allclose(np.reshape(s["P"], (3, 3)), [[0, 0, 1], [1, 0, 0], [0, 1, 0]])
    assert s["closed"] is False  # the floor has a boundary: the page never culls it by itself
    assert s["probe"] == {"width": 256, "height": 128, "kind": "image", "source_size": [128, 256],
                          "convention": s["probe"]["convention"], "layout": "internal lat-long (docs/probes.md)",
                          "url": "/api/probe.bin"}


def test_binary_payloads_decode_to_the_bake(server, bakes):
    from prtbake.transfer import load_transfer

    tf = load_transfer(bakes["shadowed"])
    v, f = tf.vertices.shape[0], tf.faces.shape[0]
    status, h, body = _get(server, "/api/mesh.bin")
    assert status == 200 and h["content-type"] == "application/octet-stream"
    assert len(body) == 12 * v + 12 * f
    pos = np.frombuffer(body, "<f4", 3 * v).reshape(v, 3)
    faces = np.frombuffer(body, "<u4", 3 * f, offset=12 * v).reshape(f, 3)
    assert np.array_equal(pos, tf.vertices.astype(np.float32))
    assert np.array_equal(faces, tf.faces)
    _, _, body = _get(server, "/api/transfer/0.bin")
    t = np.frombuffer(body, "<f4").reshape(v, 12)  # 9 coefficients padded to 3 texels of 4
    assert np.array_equal(t[:, :9], tf.transfer) and not t[:, 9:].any()
    tg = load_transfer(bakes["inter"])
    _, _, body = _get(server, "/api/transfer/1.bin")
    assert np.array_equal(np.frombuffer(body, "<f4").reshape(v, 4), tg.transfer)
    _, h, body = _get(server, "/api/light.json")
    light = json.loads(body)
    ref = resolve_probe(str(SKY), n_bands=3, up="y")
    assert light["n_bands"] == 3 and light["shape"] == [9, 3] and light["up"] == "y"
    assert np.array_equal(np.reshape(light["coeffs"], (9, 3)), ref.coeffs)  # JSON floats round-trip exactly
    _, h, body = _get(server, "/api/probe.bin")
    assert np.array_equal(np.frombuffer(body, "<f4").reshape(128, 256, 3), ref.image)


def test_coloured_transfer_is_channel_major(bakes):
    from prtbake.transfer import load_transfer

    tf = load_transfer(bakes["coloured"])
    assert tf.coloured
    with ViewerServer(tf, str(SKY)) as s:
        _, _, body = _get(s, "/api/transfer/0.bin")
        meta = json.loads(_get(s, "/api/scene.json")[2])
    t = np.frombuffer(body, "<f4").reshape(-1, 3, 12)
    assert np.array_equal(t[:, :, :9], tf.transfer) and not t[:, :, 9:].any()
    assert meta["modes"][0]["coloured"] is True


def test_analytic_light_background_is_its_clamped_expansion(bakes):
    with ViewerServer(bakes["shadowed"], "sun-sky") as s:
        meta = json.loads(_get(s, "/api/scene.json")[2])
        light = np.reshape(json.loads(_get(s, "/api/light.json")[2])["coeffs"], (9, 3))
        img = np.frombuffer(_get(s, "/api/probe.bin")[2], "<f4").reshape(meta["probe"]["height"], -1, 3)
    assert meta["probe"]["kind"] == "sh-expansion" and meta["probe"]["source_size"] is None
    H = meta["probe"]["height"]
    expect = np.maximum(reconstruct_probe(light, H, 2 * H), 0).astype(np.float32)
    assert np.array_equal(img, expect)


def test_light_bands_option_and_initial_rotation_validation(bakes):
    with ViewerServer(bakes["shadowed"], str(SKY), n_bands=5) as s:
        assert json.loads(_get(s, "/api/light.json")[2])["n_bands"] == 5
    with pytest.raises(ValueError, match="rotation"):
        ViewerServer(bakes["shadowed"], str(SKY), rotation=(0, float("nan"), 0))
    with pytest.raises(ValueError, match="--bands"):
        ViewerServer(bakes["shadowed"], str(SKY), n_bands=0)
    with pytest.raises(ValueError, match="--tonemap"):
        ViewerServer(bakes["shadowed"], str(SKY), tonemap="filmic")
    with pytest.raises(ValueError, match="--port"):
        ViewerServer(bakes["shadowed"], str(SKY), port=70000)
    with pytest.raises(TypeError, match="probe"):
        ViewerServer(bakes["shadowed"], 3.0)


def test_several_bakes_must_share_the_mesh(bakes, tmp_path):
    with pytest.raises(PrtbakeError, match="different mesh"):
        load_modes([bakes["shadowed"], bakes["other"]])
    # two bakes with the same mode are told apart by file name
    shutil.copy(bakes["shadowed"], tmp_path / "again.npz")
    names = [n for n, _ in load_modes([bakes["shadowed"], tmp_path / "again.npz"])]
    assert names == ["shadowed (shadowed.npz)", "shadowed (again.npz)"]
    with pytest.raises(ValueError, match="at least one"):
        load_modes([])


def test_downsample_keeps_the_latlong_mapping():
    rng = np.random.default_rng(3)
    big = rng.random((1024, 2048, 3)).astype(np.float32)
    small = downsample_latlong(big)
    assert small.shape == (512, MAX_PROBE_WIDTH, 3)
    # 2 x 2 box means: pixel (r, c) of the small image is centred where its 4 source pixels are
    assert np.allclose(small, big.reshape(512, 2, 1024, 2, 3).mean(axis=(1, 3)), atol=1e-6)
    assert downsample_latlong(big[:700, :1400]).shape == (350, 700, 3)  # k = 2 divides both sides
    # a factor that divides no side: PIL's box filter, still area-preserving (the mean survives)
    odd = rng.random((1100, 2200, 3)).astype(np.float32)  # k = 3 does not divide 1100
    s2 = downsample_latlong(odd)
    assert s2.shape == (512, 1024, 3)
    assert abs(float(s2.mean()) - float(odd.mean())) < 1e-4
    const = np.full((1100, 2200, 3), 2.5, np.float32)
    assert np.allclose(downsample_latlong(const), 2.5, atol=1e-5)
    small_img = np.ones((8, 16, 3), np.float32)
    assert np.array_equal(downsample_latlong(small_img), small_img)  # small enough: as it is
    with pytest.raises(ValueError, match="shape"):
        downsample_latlong(np.ones((8, 16)))


# ----------------------------------------------------------------------------
# only its own files
# ----------------------------------------------------------------------------
TRAVERSALS = [
    "/../pyproject.toml", "/../../pyproject.toml", "/static/../../x", "/static/viewer.js",
    "/%2e%2e%2fpyproject.toml", "/%2e%2e/%2e%2e/pyproject.toml", "/..%2f..%2fpyproject.toml",
    "/%2E%2E%2F%2E%2E%2Fpyproject.toml", "//etc/passwd", "/etc/passwd", "/viewer.js/../../server.py",
    "/./viewer.js", "/api/../server.py", "/server.py", "/__init__.py", "/api/", "/api/transfer/2.bin",
    "/api/transfer/00.bin", "/api/transfer/-1.bin", "/api/scene.json/", "/index.html%00", "/viewer.js%00.png",
    "/C:/Windows/win.ini", "/%5c..%5c..%5cpyproject.toml", "http://127.0.0.1/../pyproject.toml", "/favicon.ico",
]


@pytest.mark.parametrize("path", TRAVERSALS)
def test_traversal_attempts_are_404(server, path):
    status, h, body = _get(server, path)
    assert status == 404
    assert h["cache-control"] == "no-store"
    assert body == b"not found\n"


def test_symlinks_in_the_static_folder_are_not_served(tmp_path, bakes):
    static = tmp_path / "static"
    static.mkdir()
    shutil.copy(STATIC_DIR / "index.html", static / "index.html")
    secret = tmp_path / "secret.txt"
    secret.write_text("top secret\n")
    (static / "leak.txt").symlink_to(secret)
    (static / "leak.js").symlink_to("/etc/passwd")
    with ViewerServer(bakes["shadowed"], str(SKY), static_dir=static) as s:
        assert _get(s, "/")[0] == 200
        for p in ("/leak.txt", "/leak.js"):
            status, _, body = _get(s, p)
            assert status == 404 and b"secret" not in body and b"root:" not in body
        # a symlink made after the server started is not served either
        (static / "late.css").symlink_to(secret)
        assert _get(s, "/late.css")[0] == 404
        # a listed file replaced by a symlink is refused at request time
        (static / "index.html").unlink()
        (static / "index.html").symlink_to(secret)
        status, _, body = _get(s, "/index.html")
        assert status == 404 and b"secret" not in body


@pytest.mark.parametrize("method", ["POST", "PUT", "DELETE", "PATCH", "HEAD", "OPTIONS", "TRACE", "PROPFIND"])
def test_other_methods_are_405(server, method):
    status, h, _ = _get(server, "/api/scene.json", method=method, body=b"x" if method in ("POST", "PUT") else None)
    assert status == 405
    assert h["allow"] == "GET"


def test_foreign_host_header_is_refused(server):
    """DNS rebinding: a page served as evil.example that resolves to 127.0.0.1 must not read the bake."""
    assert _get(server, "/api/scene.json", host=f"evil.example:{server.port}")[0] == 403
    assert _get(server, "/api/scene.json", host=f"localhost:{server.port}")[0] == 200


def test_is_loopback():
    assert is_loopback("127.0.0.1") and is_loopback("127.0.0.2") and is_loopback("::1") and is_loopback("localhost")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.5") and not is_loopback("example.org")


def test_close_frees_the_port_and_is_idempotent(bakes):
    s = ViewerServer(bakes["shadowed"], str(SKY)).start()
    port = s.port
    assert _get(s, "/")[0] == 200
    s.close()
    s.close()
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", port))
    with pytest.raises(PrtbakeError, match="closed"):
        s.start()


# ----------------------------------------------------------------------------
# the command
# ----------------------------------------------------------------------------
def _serve_and_interrupt(argv):
    """Run ``cli.py *argv`` (a `view` command), wait for its URL, GET the scene, SIGINT it.

    Returns (scene JSON, stdout, stderr); asserts exit 0 within STOP_TIMEOUT, "stopped", the port free.
    """
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    env.pop("DISPLAY", None)
    env.pop("WAYLAND_DISPLAY", None)
    proc = subprocess.Popen([sys.executable, str(ROOT / "cli.py"), *argv],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=ROOT)
    try:
        deadline = time.monotonic() + START_TIMEOUT
        url = None
        lines = []
        while url is None and time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line:
                break
            lines.append(line)
            m = re.search(r"serving (http://127\.0\.0\.1:(\d+)/)", line)
            if m:
                url, port = m.group(1), int(m.group(2))
        assert url is not None, f"no URL printed: {lines!r} {proc.stderr.read() if proc.poll() is not None else ''}"
        conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
        conn.request("GET", "/api/scene.json")
        scene = json.loads(conn.getresponse().read())
        conn.close()
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=STOP_TIMEOUT)
        assert time.monotonic() - t0 < STOP_TIMEOUT
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    assert out.strip().splitlines()[-1] == "stopped"
    assert "Traceback" not in err
    with socket.socket() as sock:  # the port is free again
        sock.bind(("127.0.0.1", port))
    return scene, out, err


def test_view_serves_and_stops_cleanly_on_ctrl_c(bakes):
    scene, out, err = _serve_and_interrupt(["view", str(bakes["shadowed"]), str(bakes["inter"]), "--probe", str(SKY),
                                            "--port", "0", "--rotate", "30,10", "--no-browser"])
    assert scene["rotation"] == [30.0, 10.0, 0.0] and len(scene["modes"]) == 2
    assert "note: transfer 'interreflected' has 2 bands" in err
    assert "warning" not in err


@pytest.mark.parametrize("argv, message", [
    (["{missing}", "--probe", "{sky}"], "transfer file not found"),
    (["{shadowed}", "--probe", "{missing_exr}"], "probe file not found"),
    (["{shadowed}", "--probe", "bogus:light"], "neither an existing file"),
    (["{shadowed}", "--probe", "{shadowed}"], "not an OpenEXR"),
    (["{shadowed}", "--probe", "{sky}", "--port", "-1"], "--port must be in 0..65535"),
    (["{shadowed}", "--probe", "{sky}", "--port", "70000"], "--port must be in 0..65535"),
    (["{shadowed}", "--probe", "{sky}", "--rotate", "a,b"], "--rotate must be YAW"),
    (["{shadowed}", "--probe", "{sky}", "--bands", "0"], "--bands must be >= 1"),
    (["{shadowed}", "--probe", "{sky}", "--fov", "0"], "--fov must be in"),
    (["{shadowed}", "--probe", "{sky}", "--exposure", "nan"], "--exposure must be finite"),
    (["{shadowed}", "--probe", "{sky}", "--eye", "1,2"], "--eye must be three numbers"),
    (["{shadowed}", "--probe", "{sky}", "--up", "z"], "baked with --up y"),
    (["{shadowed}", "{other}", "--probe", "{sky}"], "different mesh"),
])
def test_view_errors_are_one_line_exit_2(bakes, tmp_path, capsys, argv, message):
    subs = {"missing": str(tmp_path / "nope.npz"), "missing_exr": str(tmp_path / "nope.exr"), "sky": str(SKY),
            "shadowed": str(bakes["shadowed"]), "other": str(bakes["other"])}
    rc = main(["view"] + [a.format(**subs) for a in argv] + ["--no-browser"])
    out, err = capsys.readouterr()
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("prtbake: error: "), err
    assert message in lines[0]
    assert "serving" not in out


def test_view_warns_off_loopback_and_stops_on_sigint(bakes, capsys, monkeypatch):
    """`--host` that is not loopback warns that the page is reachable from the network.  (The server
    is bound to 127.0.0.1 here all the same, so the test opens nothing to the network.)"""
    import prtbake.viewer.server as vs

    class LoopbackOnly(vs.ViewerServer):
        def __init__(self, *a, host, **kw):
            super().__init__(*a, host="127.0.0.1", **kw)
            self.host = host

        def start(self):
            super().start()
            os.kill(os.getpid(), signal.SIGINT)  # what Ctrl-C sends; run()'s handler stops the loop
            return self

    monkeypatch.setattr(vs, "ViewerServer", LoopbackOnly)
    rc = main(["view", str(bakes["shadowed"]), "--probe", str(SKY), "--host", "0.0.0.0", "--port", "0",
               "--no-browser"])
    out, err = capsys.readouterr()
    assert rc == 0 and out.strip().splitlines()[-1] == "stopped"
    assert "warning: listening on 0.0.0.0: the page and the bake are reachable from the network" in err
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # run() put the handler back


def test_view_busy_port_is_an_error(bakes, capsys):
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        sock.listen(1)
        port = sock.getsockname()[1]
        rc = main(["view", str(bakes["shadowed"]), "--probe", str(SKY), "--port", str(port), "--no-browser"])
    out, err = capsys.readouterr()
    assert rc == 2 and err.count("\n") == 1
    assert f"cannot listen on 127.0.0.1:{port}" in err


def test_the_demo_prints_a_view_command_that_serves(tmp_path, capsys):
    """`prtbake demo`, then the `view` line it prints (with a free port, no browser): the newcomer's path."""
    import shlex

    from prtbake.cli import command_prefix

    assert main(["demo", "-o", str(tmp_path / "demo"), "--frames", "1", "--size", "16x12", "--gt-samples", "0",
                 "--quiet"]) == 0
    out = capsys.readouterr().out
    # called in-process, the demo names this interpreter: `python -m prtbake view ...` (tests/test_demo.py runs
    # each printed line as started from a shell)
    prefix = command_prefix()
    assert prefix[1:] == ["-m", "prtbake"]
    lines = [ln for ln in out.splitlines() if ln.strip().startswith(shlex.join(prefix + ["view"]))]
    assert len(lines) == 1, out
    argv = shlex.split(lines[0], comments=True)
    assert argv[3:5] == ["view", str(tmp_path / "demo" / "transfer.npz")]
    _serve_and_interrupt(argv[3:] + ["--port", "0", "--no-browser"])


def test_compact_lights_payload_and_checks(bakes):
    """``lights=`` needs visibility maps; with them scene.json lists the lights and /api/vismap.bin holds
    the normals, albedo and the maps' bytes as the page reads them."""
    from prtbake.frames import to_sh_frame

    lights = [{"direction": [0.0, 0.0, 2.0], "radius": 0.01, "irradiance": [1.0, 2.0, 3.0]}]
    with pytest.raises(PrtbakeError, match="bake --visibility"):
        ViewerServer(bakes["shadowed"], str(SKY), lights=lights)
    tf = bake(bakes["mesh"], 3, "shadowed", samples=16, seed=0, workers=1, visibility=10)
    for bad, msg in (([{"direction": [0, 0, 0], "radius": 0.1, "irradiance": [1, 1, 1]}], "direction"),
                     ([{"direction": [0, 0, 1], "radius": 2.0, "irradiance": [1, 1, 1]}], "radius"),
                     ([{"direction": [0, 0, 1], "radius": 0.1, "irradiance": [1, -1, 1]}], "irradiance"),
                     (lights * 5, "at most 4")):
        with pytest.raises(ValueError, match=msg):
            ViewerServer(tf, str(SKY), lights=bad)
    residual = np.full((9, 3), 0.25)
    with ViewerServer(tf, str(SKY), lights=lights, residual=residual) as server:
        scene = json.loads(_get(server, "/api/scene.json")[2])
        assert scene["lights"] == [{"direction": [0.0, 0.0, 1.0], "radius": 0.01, "irradiance": [1.0, 2.0, 3.0]}]
        assert scene["visibility"]["res"] == 10 and scene["visibility"]["texels_per_vertex"] == 1  # 13 bytes
        light = json.loads(_get(server, "/api/light.json")[2])
        assert np.array_equal(np.reshape(light["coeffs"], (9, 3)), residual)
        status, _, body = _get(server, "/api/vismap.bin")
        v = len(tf.vertices)
        assert status == 200 and len(body) == v * 32 + v * 16
        head = np.frombuffer(body[:v * 32], dtype="<f4").reshape(v, 8)
        np.testing.assert_array_equal(head[:, :3], to_sh_frame(tf.normals, "y").astype(np.float32))
        np.testing.assert_array_equal(head[:, 4:7], (tf.albedo / np.pi).astype(np.float32))
        maps = np.frombuffer(body[v * 32:], dtype=np.uint8).reshape(v, 16)
        assert np.array_equal(maps[:, :13], tf.visibility.bits) and not maps[:, 13:].any()
    with ViewerServer(tf, str(SKY)) as server:  # no lights: no payload, the viewer as before
        assert json.loads(_get(server, "/api/scene.json")[2])["lights"] == []
        assert _get(server, "/api/vismap.bin")[0] == 404


# ----------------------------------------------------------------------------
# a texture bake: the unit-albedo transfer as baked, the texturing beside it
# ----------------------------------------------------------------------------
def test_texture_bake_payloads(tmp_path, server):
    import dataclasses

    from test_texture import _scene

    from prtbake.texture import Texturing
    from prtbake.transfer import load_transfer

    mesh, tx = _scene()
    tb = load_transfer(save_transfer(tmp_path / "tex.npz", bake(mesh, 2, "shadowed", albedo="texture", samples=16,
                                                                 seed=0, workers=1)))
    vb = bake(mesh, 2, "shadowed", samples=16, seed=0, workers=1)
    v = len(tb.vertices)
    with ViewerServer([tb, vb], str(SKY)) as s:
        scene = json.loads(_get(s, "/api/scene.json")[2])
        t0 = np.frombuffer(_get(s, "/api/transfer/0.bin")[2], "<f4").reshape(v, 4)
        t1 = np.frombuffer(_get(s, "/api/transfer/1.bin")[2], "<f4").reshape(v, 3, 4)
        status, h, table = _get(s, "/api/texturing.bin")
        images = [_get(s, t["url"])[2] for t in scene["texturing"]["textures"]]
        assert _get(s, f"/api/texture/{len(images)}.bin")[0] == 404
    # the texture bake's mode is its unit-albedo transfer (v, c), no albedo folded in; the vertex bake's as before
    assert np.array_equal(t0, tb.transfer) and np.array_equal(t1, vb.transfer)
    assert scene["modes"][0]["textured"] is True and "textured" not in scene["modes"][1]
    assert status == 200 and h["content-type"] == "application/octet-stream"
    table = np.frombuffer(table, "<f4").reshape(v, 8)
    assert np.array_equal(table[:, :2], tx.st.astype(np.float32))  # after KHR_texture_transform, as loaded
    assert np.array_equal(table[:, 2], tx.tex) and set(np.unique(tx.tex)) == {-1, 0, 1}
    assert np.array_equal(table[:, 4:7], tx.base.astype(np.float32)) and not table[:, [3, 7]].any()
    recs = scene["texturing"]["textures"]
    assert [(r["wrap_s"], r["wrap_t"]) for r in recs] == [(10497, 10497), (33071, 33648)]  # glTF = GL enums
    for r, body, t in zip(recs, images, tx.textures, strict=True):
        rgba = np.frombuffer(body, np.uint8).reshape(r["height"], r["width"], 4)
        assert np.array_equal(rgba[..., :3], t.image) and (rgba[..., 3] == 255).all()
    # a bake without a texture: no texturing key, no payload
    assert "texturing" not in json.loads(_get(server, "/api/scene.json")[2])
    assert _get(server, "/api/texturing.bin")[0] == 404
    # more textures than the page binds, or two textured modes with other textures: one-line refusals
    many = dataclasses.replace(tb, texturing=Texturing(tx.st, tx.tex, tx.base, tx.textures * 3))
    with pytest.raises(PrtbakeError, match="at most 4"):
        ViewerServer(many, str(SKY))
    moved = dataclasses.replace(tb, texturing=Texturing(tx.st + 0.5, tx.tex, tx.base, tx.textures))
    with pytest.raises(PrtbakeError, match="other textures"):
        ViewerServer([tb, moved], str(SKY))
