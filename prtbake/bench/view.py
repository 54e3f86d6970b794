"""``prtbake bench view``: frame rate of the browser viewer in headless Chromium (software WebGL2).

The viewer's target: the page stays interactive, >= 30 frames/s, for the Stanford bunny at 4 bands in
software WebGL (SwiftShader).  The benchmark bakes the mesh (``--bands 4 --samples 64`` by default:
the frame rate does not depend on the samples), serves it with
:class:`prtbake.viewer.server.ViewerServer`, loads the page in the system Chromium with the browser tests'
flags (``--headless --no-sandbox --disable-gpu --disable-background-networking --no-first-run``,
a fresh profile) at a fixed canvas size, and counts the frames the page draws in
``requestAnimationFrame`` over ``--seconds``:

* ``light turning``: the light rotates every frame (``prtbakeView.setSpin("light")``), so every
  frame rotates the SH light in JavaScript, runs the per-vertex PRT pass and the full-screen pass
  that interpolates it and looks up the background — what dragging the light costs, with the page's
  default while the light moves: the full-screen pass from a half-resolution hit buffer (the exact
  frame follows when it stops);
* ``light, full res``: the same with every frame exact (``setLod(false)``);
* ``camera orbiting``: the camera orbits every frame (``setSpin("camera")``): the light is still,
  so the PRT pass is skipped, but the triangles are rasterised again — what shift-dragging costs,
  with the page's defaults while the camera moves: half-resolution frames and, for a mesh of more
  than 24 000 triangles, the coarse proxy (the exact frame follows when it stops);
* ``orbit, half res``: half resolution, every triangle (``setLod({half: true, mesh: false})``);
* ``orbit, coarse``: the proxy at full resolution (``setLod({half: false, mesh: true})``);
* ``orbit, full res``: the exact mesh at full resolution every frame (``setLod(false)``);
* ``orbit full + cull``: that with back faces culled (``setCull(true)``), which the page does by
  itself only for a closed mesh seen from outside (exact there); on an open mesh such as the bunny
  it shows the background through the holes, so it is a what-if, not the default.

* ``light + sun turning``: the light turns every frame with a compact light (a sun of 0.267°)
  added through the bake's visibility maps (``--visibility``, default auto; bench view bakes them),
  the shader's map lookup for each vertex every frame — what dragging a sharp-shadowed sun costs; the
  other cases run with the compact light switched off (``setCompactLights(false)``), so ``light
  turning`` is its SH-only peer in the same run.  The sun is added on top of the probe's own SH (the
  split that takes it out of the probe is :mod:`prtbake.lighting.compact`'s), which changes the
  picture, not the work; ``light + sun, full res`` every frame exact.

Each case is measured for the transfer path the page takes by itself (vertex attributes up to 16
texels a vertex, i.e. up to 8 bands grey or 4 bands coloured; the float texture above that, such as
a coloured 8-band bake) and, when that is the attribute path, for the texture path too, forced with
``?transfer=texture``; interleaved, ``--repeats`` times; the median is printed with its ratio to
the 30 fps target.  The browser caps frames at the display's 60 Hz, so 2.0 is the largest ratio.
The cores are shared with other work: quote the median, and rerun at a quiet moment.

A texture bake (``bake --albedo texture``), whose page samples the base-colour texture per
fragment, is served with its vertex route beside it as a second mode of the same page (the vertex
albedo folded in, :meth:`prtbake.transfer.TransferFile.with_vertex_albedo`): ``light turning`` and
``camera orbiting`` are measured for that mode too, interleaved with the texture bake's, and the
median of the paired ratios is printed (what sampling the texture costs).

A compressed ``--transfer`` (``prtbake compress``) has one path, ``cpca``: the page holds the
clusters, weights and bases and projects the light per frame (``viewer/static/cpca.js``).

``--cases 'NAME;NAME'`` measures only those cases, ``--default-path-only`` only the path the page
takes by itself, ``--profile`` adds the page's per-stage profile of each case (each stage waited for
by a one-pixel read-back, so those frames are slower; ``prtbakeView.profile()``), and
``--peer-static DIR`` serves another copy of ``viewer/static`` (e.g. an earlier commit's, from
``git archive``) to a second browser and measures every case of the default path on it interleaved
with this page's, printing the medians of the paired ratios: the way to compare two pages on a
loaded machine.

``--screenshot FILE.png`` also saves the whole page (panel included) after the run, at
``--browser-size``, the light turned by ``--rotate``: that is how docs/figures/viewer.png is made
(docs/viewer.md gives the command).
"""

from __future__ import annotations

import os
import shutil
import statistics
import tempfile
import time
from pathlib import Path

NAME = "view"
HELP = "frame rate of the WebGL2 viewer in headless Chromium (software) for the bunny at 4 bands, vs 30 fps"

#: the viewer's frame-rate target
TARGET_FPS = 30.0
#: the compact light of the "light + sun turning" case: the sun's angular radius, 0.267° in radians
SUN_RADIUS = 0.00466
#: the browser tests' Chromium flags (and a few that keep a fresh profile quiet)
CHROMIUM_ARGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--no-first-run", "--disable-component-update", "--disable-sync")


def _default_mesh():
    from ..study.kit import data_dir

    return data_dir() / "meshes" / "stanford-bunny.obj"


def add_arguments(p):
    p.add_argument("--mesh", default=None, help="mesh to bake (default: the Stanford bunny of the shared data)")
    p.add_argument("--transfer", default=None, metavar="BAKED", help="an existing bake instead of baking --mesh")
    p.add_argument("--probe", default=None, help="probe (default scenes/probes/sky.exr)")
    p.add_argument("--bands", type=int, default=4, help="bands to bake (default 4)")
    p.add_argument("--samples", type=int, default=64, help="samples to bake (default 64)")
    p.add_argument("--size", default="640x480", metavar="WxH", help="canvas size (default 640x480)")
    p.add_argument("--browser-size", default="1000x700", metavar="WxH", help="browser window size (default 1000x700)")
    p.add_argument("--window", default="none", help="SH window of the light, as relight --window (default none)")
    p.add_argument("--seconds", type=float, default=2.0, help="measured seconds per case (default 2)")
    p.add_argument("--repeats", type=int, default=3, help="interleaved repeats; the median is printed (default 3)")
    p.add_argument("--exposure", type=float, default=0.0, help="the page's exposure in stops (default 0)")
    p.add_argument("--visibility", default="auto", metavar="auto|N|off",
                   help="visibility maps baked with the mesh for the 'light + sun turning' case (default auto; "
                        "off: no sun case)")
    p.add_argument("--cases", default=None, metavar="NAME;...",
                   help="measure only these cases, separated by ';' (e.g. 'light turning;light + sun turning'; default all)")
    p.add_argument("--default-path-only", action="store_true",
                   help="measure only the transfer path the page takes by itself (not the forced texture path)")
    p.add_argument("--peer-static", default=None, metavar="DIR",
                   help="also serve the page from another copy of viewer/static (e.g. an earlier commit's, "
                        "from git archive) in a second browser, and measure every case of the default path on "
                        "it interleaved with this one's: the ratios are this page's frame rate over the peer's")
    p.add_argument("--profile", action="store_true",
                   help="also profile each case once on the default path: mean ms a frame per stage, each stage "
                        "waiting for the GPU (so those frames are slower than the measured ones)")
    p.add_argument("--screenshot", default=None, metavar="FILE.png", help="also save a screenshot of the page")
    p.add_argument("--rotate", default="60,15,0", metavar="YAW,PITCH,ROLL",
                   help="light rotation for --screenshot (default 60,15,0)")


def start_chromium(window=(1000, 700)):
    """A selenium Chrome driver on the system Chromium with the browser tests' flags and a fresh profile.

    Returns (driver, profile folder); quit the driver and remove the folder when done.
    """
    from ..errors import PrtbakeError

    try:
        from selenium import webdriver
        from selenium.webdriver.chrome.service import Service
    except ImportError:
        raise PrtbakeError("bench view needs selenium, from the 'bench' extra: pip install 'prtbake[bench]'") from None

    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    driver_exe = shutil.which("chromedriver")
    if chromium is None or driver_exe is None:
        raise PrtbakeError("bench view needs the system chromium and chromedriver on PATH "
                           "(Debian: apt-get install chromium chromium-driver)")
    profile = tempfile.mkdtemp(prefix="prtbake-chromium-")
    opts = webdriver.ChromeOptions()
    opts.binary_location = chromium
    for a in CHROMIUM_ARGS:
        opts.add_argument(a)
    opts.add_argument(f"--window-size={window[0]},{window[1]}")
    opts.add_argument(f"--user-data-dir={profile}")
    driver = webdriver.Chrome(options=opts, service=Service(executable_path=driver_exe))
    driver.set_script_timeout(120)
    driver.set_page_load_timeout(120)
    return driver, profile


def load_page(driver, url):
    """Load the viewer page and wait for its first frame; raises PrtbakeError if the page fails."""
    from ..errors import PrtbakeError

    driver.get(url)
    r = driver.execute_async_script(
        "const done = arguments[arguments.length - 1];"
        "const t = setInterval(() => { if (window.prtbakeView) { clearInterval(t);"
        "  window.prtbakeView.ready.then(() => done('ok'), (e) => done(String(e))); }}, 10);")
    if r != "ok":
        raise PrtbakeError(f"the viewer page failed: {r}")


def _cpu_seconds(root_pid):
    """CPU time (user + system, seconds) of ``root_pid`` and all its descendants (from /proc; 0 elsewhere)."""
    proc = Path("/proc")
    if not proc.is_dir():
        return 0.0
    stats = {}
    for d in proc.iterdir():
        if d.name.isdigit():
            try:
                text = (d / "stat").read_text()
            except OSError:
                continue
            f = text[text.rindex(")") + 2:].split()
            stats[int(d.name)] = (int(f[1]), int(f[11]) + int(f[12]))  # ppid, utime + stime (ticks)
    children = {}
    for pid, (ppid, _) in stats.items():
        children.setdefault(ppid, []).append(pid)
    total, todo = 0, [root_pid]
    while todo:
        pid = todo.pop()
        total += stats.get(pid, (0, 0))[1]
        todo.extend(children.get(pid, []))
    return total / os.sysconf("SC_CLK_TCK")


def _measure(driver, seconds, spin):
    """(frames per second the page draws in requestAnimationFrame over ``seconds``, CPU ms per frame
    of the whole browser: what the frame costs, whatever else the machine runs).  ``spin``: "light"
    (the light turns every frame) or "camera" (the camera orbits every frame)."""
    driver.execute_script("window.prtbakeView.setSpin(arguments[0])", spin)
    time.sleep(min(0.5, seconds))  # settle (JIT, first uploads)
    pid = driver.service.process.pid
    a, ca = driver.execute_script("return window.prtbakeView.frameStats()"), _cpu_seconds(pid)
    time.sleep(seconds)
    b, cb = driver.execute_script("return window.prtbakeView.frameStats()"), _cpu_seconds(pid)
    driver.execute_script("const v = window.prtbakeView; v.setSpin(false); v.setContinuous(false);")
    frames = b["frames"] - a["frames"]
    return frames / ((b["now"] - a["now"]) / 1000), 1000 * (cb - ca) / max(frames, 1)


def _profile(driver, seconds, spin):
    """The page's per-stage profile (``prtbakeView.profile()``: mean ms a frame of each stage, every stage
    ended by a one-pixel read-back) over ``seconds`` of ``spin``."""
    driver.execute_script("window.prtbakeView.setSpin(arguments[0])", spin)
    time.sleep(min(0.5, seconds))
    driver.execute_script("window.prtbakeView.setProfile(true)")
    time.sleep(seconds)
    prof = driver.execute_script("return window.prtbakeView.profile()")
    driver.execute_script("const v = window.prtbakeView; v.setProfile(false); v.setSpin(false); v.setContinuous(false);")
    return prof


def run(args) -> int:
    from ..commands.render import parse_size
    from ..errors import PrtbakeError
    from ..transfer import load_transfer
    from ..viewer.server import ViewerServer

    if args.seconds <= 0 or args.repeats < 1:
        raise PrtbakeError("--seconds must be > 0 and --repeats >= 1")
    w, h = parse_size(args.size)
    window = parse_size(args.browser_size, "--browser-size")
    from ..commands.view import parse_angles

    shot_angles = parse_angles(args.rotate)
    probe = args.probe or str(Path(__file__).resolve().parents[2] / "scenes" / "probes" / "sky.exr")
    if args.transfer:
        tf = load_transfer(args.transfer)
        what = args.transfer
    else:
        from ..bake import bake

        mesh = Path(args.mesh) if args.mesh else _default_mesh()
        if not mesh.is_file():
            raise FileNotFoundError(f"mesh not found: {mesh} (give --mesh or --transfer)")
        t0 = time.perf_counter()
        from ..commands.bake import parse_visibility

        vis = parse_visibility(args.visibility, "shadowed")
        tf = bake(mesh, args.bands, "shadowed", samples=args.samples, seed=0, visibility=vis)
        what = f"{mesh.name} baked at {args.bands} bands, {args.samples} samples" + (
            f", {tf.visibility.res}² visibility maps" if tf.visibility is not None else "") + \
            f" in {time.perf_counter() - t0:.1f} s"
    driver, profile = start_chromium(window)
    peer_driver = peer_server = peer_profile = None
    try:
        lights = []
        if tf.visibility is not None and args.visibility != "off":
            import numpy as np

            from ..frames import to_sh_frame

            s = to_sh_frame(np.array([0.5, 0.8, 0.3]) / np.linalg.norm([0.5, 0.8, 0.3]), tf.up)
            lights = [{"direction": s.tolist(), "radius": SUN_RADIUS, "irradiance": [3.0, 2.9, 2.7]}]
        served = [tf, tf.with_vertex_albedo()] if tf.textured else tf  # the texture's peer: its vertex route
        if args.peer_static:
            if not Path(args.peer_static, "index.html").is_file():
                raise PrtbakeError(f"--peer-static {args.peer_static}: no index.html there")
            peer_server = ViewerServer(served, probe, exposure=args.exposure, window=args.window, lights=lights,
                                       static_dir=args.peer_static)
            peer_server.__enter__()
            peer_driver, peer_profile = start_chromium(window)
        with ViewerServer(served, probe, exposure=args.exposure, window=args.window, lights=lights) as server:
            base = f"{server.url}?size={w}x{h}"
            load_page(driver, base)
            info = driver.execute_script("return window.prtbakeView.glInfo()")
            print(f"view: {what}: {tf.vertices.shape[0]} vertices, {len(tf.faces)} triangles, {tf.n_bands} bands, "
                  f"canvas {w}x{h}")
            print(f"browser: {driver.capabilities.get('browserVersion')}, {info['version']}, {info['renderer']}")
            proxy = driver.execute_script("return window.prtbakeView.getLod().proxy")
            print("coarse proxy while the camera moves: " + (
                f"{proxy['triangles']} triangles ({proxy['clusters']} vertices, a {proxy['grid']}^3 grid, "
                f"built in {proxy['ms']:.0f} ms at load)" if proxy else "none (a small mesh)"))
            # the page's own choice first (attributes up to 16 texels a vertex, the texture above: a coloured
            # 8-band bake), then the texture path forced, when that is another path
            default = driver.execute_script("return window.prtbakeView.transferPath()")
            paths = [(default, base)] + ([("texture", base + "&transfer=texture")] if default != "texture" else [])
            print(f"transfer path the page takes: {default}")
            if default == "cpca" or args.default_path_only:  # a compressed file has one path
                paths = paths[:1]
            wanted = None if args.cases is None else {c.strip() for c in args.cases.split(";") if c.strip()}
            results, profiles = {}, {}
            for _ in range(args.repeats):
                for path, url in paths:
                    load_page(driver, url)
                    got = driver.execute_script("return window.prtbakeView.transferPath()")
                    if got != path:
                        raise PrtbakeError(f"the page used the {got} path, expected {path}")
                    cases = [("light turning", "light", None, True), ("light, full res", "light", None, False),
                             ("camera orbiting", "camera", None, True), ("orbit, full res", "camera", None, False)]
                    if path == default:
                        cases[3:3] = [("orbit, half res", "camera", None, {"half": True, "mesh": False}),
                                      ("orbit, coarse", "camera", None, {"half": False, "mesh": True})]
                        cases.append(("orbit full + cull", "camera", True, False))
                    if lights:
                        cases[1:1] = [("light + sun turning", "light", None, True),
                                      ("light + sun, full res", "light", None, False)]
                    if wanted is not None:
                        cases = [c for c in cases if c[0] in wanted]
                    peer = peer_driver is not None and path == default
                    if peer:
                        load_page(peer_driver, f"{peer_server.url}?size={w}x{h}")
                    for case, spin, cull, lod in cases:
                        for drv, key in ((driver, path), (peer_driver, "peer")) if peer else ((driver, path),):
                            drv.execute_script("window.prtbakeView.setCull(arguments[0]);"
                                               "window.prtbakeView.setLod(arguments[1])", cull, lod)
                            if lights:
                                drv.execute_script("window.prtbakeView.setCompactLights(arguments[0])",
                                                   case.startswith("light + sun"))
                            results.setdefault((case, key), []).append(_measure(drv, args.seconds, spin))
                    driver.execute_script("window.prtbakeView.setCull(null); window.prtbakeView.setLod(true)")
                    if tf.textured:
                        names = driver.execute_script("return window.prtbakeView.modes")
                        driver.execute_script("window.prtbakeView.setMode(arguments[0])", names[1])
                        for case, spin in (("light, vertex rho", "light"), ("orbit, vertex rho", "camera")):
                            results.setdefault((case, path), []).append(_measure(driver, args.seconds, spin))
                        driver.execute_script("window.prtbakeView.setMode(arguments[0])", names[0])
                    if args.profile and _ == args.repeats - 1 and path == default:
                        for case, spin, cull, lod in cases:
                            driver.execute_script("window.prtbakeView.setCull(arguments[0]);"
                                                  "window.prtbakeView.setLod(arguments[1])", cull, lod)
                            if lights:
                                driver.execute_script("window.prtbakeView.setCompactLights(arguments[0])",
                                                      case.startswith("light + sun"))
                            profiles[case] = _profile(driver, args.seconds, spin)
                        driver.execute_script("window.prtbakeView.setCull(null); window.prtbakeView.setLod(true)")
            print(f"{'case':21s} {'transfer path':14s} {'fps (median)':>12s} {'min':>6s} {'max':>6s} "
                  f"{'ratio to 30':>11s} {'CPU ms/frame':>12s}")
            for (case, path), v in results.items():
                if path == "peer":
                    continue
                fps = [x[0] for x in v]
                med = statistics.median(fps)
                cpu = statistics.median(x[1] for x in v)
                print(f"{case:21s} {path:14s} {med:12.1f} {min(fps):6.1f} {max(fps):6.1f} {med / TARGET_FPS:11.2f} "
                      f"{cpu:12.1f}")
            if peer_driver is not None:
                print(f"against the peer page ({args.peer_static}), the same cases interleaved in a second browser:")
                for (case, path), v in list(results.items()):
                    if path != "peer":
                        continue
                    ours = results[(case, default)]
                    ratios = [a[0] / b[0] for a, b in zip(ours, v, strict=True)]
                    print(f"  {case:21s} peer {statistics.median(x[0] for x in v):6.1f} fps, this page "
                          f"{statistics.median(x[0] for x in ours):6.1f}: {statistics.median(ratios):.2f} x the peer "
                          f"(median of paired repeats, {min(ratios):.2f}-{max(ratios):.2f})")
            if profiles:
                print(f"profile ({default} path, each stage waited for; ms a frame, mean over {args.seconds:g} s):")
                for case, prof in profiles.items():
                    stages = ", ".join(f"{k} {v:.1f}" for k, v in prof.items() if k != "frames")
                    print(f"  {case:21s} {prof['frames']:4d} frames: {stages}")
            load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
            print(f"CPU ms/frame: user + system time of every browser process per frame drawn "
                  f"({os.cpu_count()} cores, load average {load:.1f} at the end)")
            have = lambda case: (case, default) in results  # noqa: E731 (--cases may leave some out)
            if have("light turning"):
                worst = statistics.median(x[0] for x in results[("light turning", default)])
                print(f"default path, light turning every frame: {worst:.1f} fps = {worst / TARGET_FPS:.2f} x the "
                      f"{TARGET_FPS:.0f} fps target ({'meets' if worst >= TARGET_FPS else 'misses'} it; "
                      f"{args.repeats} repeats of {args.seconds:g} s; 60 fps is the browser's cap)")
            if lights and have("light + sun turning") and have("light turning"):
                sun = statistics.median(x[0] for x in results[("light + sun turning", default)])
                ratios = [a[0] / b[0] for a, b in zip(results[("light + sun turning", default)],
                                                      results[("light turning", default)], strict=True)]
                print(f"default path, light + sun turning every frame ({tf.visibility.res}² maps): {sun:.1f} fps = "
                      f"{sun / TARGET_FPS:.2f} x the {TARGET_FPS:.0f} fps target ("
                      f"{'meets' if sun >= TARGET_FPS else 'misses'} it); {statistics.median(ratios):.2f} x the "
                      f"SH-only frame rate (median of paired repeats)")
            if tf.textured and wanted is None:
                for case, peer in (("light turning", "light, vertex rho"), ("camera orbiting", "orbit, vertex rho")):
                    ratios = [a[0] / b[0] for a, b in zip(results[(case, default)], results[(peer, default)],
                                                          strict=True)]
                    print(f"texture bake, {case}: {statistics.median(ratios):.2f} x the frame rate of its vertex "
                          f"route in the same page (median of paired repeats, {min(ratios):.2f}-{max(ratios):.2f})")
            if have("camera orbiting"):
                orbit = statistics.median(x[0] for x in results[("camera orbiting", default)])
                print(f"default path, camera orbiting every frame: {orbit:.1f} fps = {orbit / TARGET_FPS:.2f} x the "
                      f"{TARGET_FPS:.0f} fps target ({'meets' if orbit >= TARGET_FPS else 'misses'} it)")
            if args.screenshot:
                from ..io import atomic_output

                load_page(driver, server.url)
                driver.execute_script("window.prtbakeView.setSpin(true)")  # so the readout shows a frame rate
                time.sleep(max(0.5, 2 * args.seconds))
                driver.execute_script("const v = window.prtbakeView; v.setSpin(false);"
                                      "v.setProbeRotation(...arguments[0]);", shot_angles)
                time.sleep(0.8)  # the readout refreshes every 0.5 s
                with atomic_output(args.screenshot) as tmp:
                    Path(tmp).write_bytes(driver.get_screenshot_as_png())
                print(f"wrote {args.screenshot}")
    finally:
        driver.quit()
        shutil.rmtree(profile, ignore_errors=True)
        if peer_driver is not None:
            peer_driver.quit()
            shutil.rmtree(peer_profile, ignore_errors=True)
        if peer_server is not None:
            peer_server.__exit__(None, None, None)
    return 0
