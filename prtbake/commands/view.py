"""``prtbake view BAKED... --probe FILE|SPEC``: relight a bake live in the browser.

Serves the viewer page (:mod:`prtbake.viewer`) on 127.0.0.1 and prints its
URL; the GPU computes the per-vertex double product and the page rotates the
SH lighting as you drag.  Several BAKED files (bakes of one mesh, e.g. a
shadowed and an interreflected one) become the page's transfer modes.
Ctrl-C stops the server (exit 0).  Every input is checked, and the port
bound, before anything is served.
"""

from __future__ import annotations

import os
import signal
import sys
import threading

import numpy as np

from ..errors import PrtbakeError
from ._lighting_args import add_probe_arguments, lighting_for


def register(sub):
    p = sub.add_parser("view", help="serve an interactive WebGL2 viewer: drag to turn the probe, see the shadows move",
                       description="Serve a page on 127.0.0.1 where the baked mesh is relit on the GPU as you drag "
                                   "to rotate the probe (drag: light; shift-drag: orbit; wheel: dolly), with the "
                                   "probe as the background.  Ctrl-C stops it.")
    p.add_argument("transfer", metavar="BAKED", nargs="+",
                   help="transfer file(s) from `prtbake bake` (.npz or .glb); several bakes of one mesh become "
                        "the page's transfer modes")
    add_probe_arguments(p, rotate_help="initial rotation of the lighting (and background): yaw about the up axis, "
                                       "pitch, roll in degrees, as relight/render --rotate")
    p.add_argument("--port", type=int, default=8765, help="port to listen on (default 8765; 0: any free port)")
    p.add_argument("--host", default="127.0.0.1",
                   help="address to listen on (default 127.0.0.1; anything else makes the page reachable from "
                        "the network)")
    p.add_argument("--exposure", type=float, default=0.0, help="initial exposure in stops (default 0)")
    p.add_argument("--tonemap", choices=("aces", "reinhard", "clip"), default="aces",
                   help="initial tone-mapping operator (default aces, as `prtbake render`)")
    p.add_argument("--eye", metavar="X,Y,Z", default=None, help="camera position (default: frames the mesh)")
    p.add_argument("--target", metavar="X,Y,Z", default=None, help="point looked at (default: the mesh's centre)")
    p.add_argument("--fov", type=float, default=40.0, help="vertical field of view in degrees (default 40)")
    p.add_argument("--no-browser", action="store_true",
                   help="do not open a browser (default: open one when a desktop session is found)")
    p.set_defaults(func=run)


def parse_angles(text, flag="--rotate"):
    """``"YAW[,PITCH[,ROLL]]"`` → [yaw, pitch, roll] degrees (validated as ``relight --rotate``)."""
    from ..relight import parse_rotation

    if text is None:
        return [0.0, 0.0, 0.0]
    parse_rotation(text, flag)  # the one validation, with its message
    vals = [float(p) for p in str(text).split(",")]
    return vals + [0.0] * (3 - len(vals))


def _has_desktop() -> bool:
    """A graphical session where ``webbrowser`` opens a window (not a console browser that takes the terminal)."""
    if sys.platform in ("darwin", "win32"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def _split(args, tf, lighting):
    """(compact lights, residual SH) the page draws: split when the transfer has visibility maps (not --no-split)."""
    if args.no_split or tf.visibility is None:
        return None, None
    if hasattr(tf, "compressed"):  # the page's compressed mode (cpca.js) relights with SH alone
        print("prtbake: note: a compressed transfer is drawn with SH alone: its visibility maps are not used by "
              "the viewer", file=sys.stderr)
        return None, None
    from ..sunlight import split_for_transfer
    from ..viewer.server import MAX_COMPACT_LIGHTS

    decision = split_for_transfer(tf, lighting, window=args.window, max_lights=MAX_COMPACT_LIGHTS)
    print(f"prtbake: note: {decision.message}", file=sys.stderr)
    if not decision.lights:
        return None, None
    return list(decision.lights), decision.residual


def run(args) -> int:
    from ..render import frame_mesh
    from ..viewer.server import ViewerServer, is_loopback, load_modes
    from .render import parse_vector

    if not 0 <= args.port <= 65535:
        raise PrtbakeError(f"--port must be in 0..65535 (0: any free port), got {args.port}")
    if args.bands is not None and args.bands < 1:
        raise PrtbakeError(f"--bands must be >= 1, got {args.bands}")
    if not 0 < args.fov < 179:
        raise PrtbakeError(f"--fov must be in (0, 179) degrees, got {args.fov}")
    if not np.isfinite(args.exposure):
        raise PrtbakeError(f"--exposure must be finite, got {args.exposure}")
    angles = parse_angles(args.rotate)
    eye = parse_vector(args.eye, "--eye") if args.eye else None
    target = parse_vector(args.target, "--target") if args.target else None
    modes = load_modes(args.transfer)
    tf = modes[0][1]
    up = args.up or tf.up
    tf.check_up(up)
    try:
        cam = frame_mesh(tf.vertices, up=up, fov=args.fov, width=640, height=480, eye=eye, target=target)
    except ValueError as exc:
        raise PrtbakeError(f"camera: {exc}") from None
    nl = args.bands or max(t.n_bands for _, t in modes)
    args.bands = nl
    lighting, _ = lighting_for(args, tf)
    lights, residual = _split(args, tf, lighting)
    try:
        server = ViewerServer([t for _, t in modes], lighting, host=args.host, port=args.port, rotation=angles,
                              exposure=args.exposure, tonemap=args.tonemap, camera=cam, lights=lights,
                              residual=residual)
    except OSError as exc:
        raise OSError(f"cannot listen on {args.host}:{args.port} ({exc.strerror or exc})") from None
    if not is_loopback(server.host):
        print(f"prtbake: warning: listening on {args.host}: the page and the bake are reachable from the network",
              file=sys.stderr)
    for name, t in modes:
        if t.n_bands != nl:
            print(f"prtbake: note: transfer {name!r} has {t.n_bands} bands and the lighting {nl}: the page uses "
                  f"the first {min(t.n_bands, nl)}", file=sys.stderr)
    stop = threading.Event()

    def on_signal(signum, frame):
        stop.set()

    main_thread = threading.current_thread() is threading.main_thread()
    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)} if main_thread else {}
    try:
        server.start()
        names = ", ".join(n for n, _ in modes)
        print(f"prtbake view: {tf.vertices.shape[0]} vertices, {names}, {lighting.label}"
              + (f" ({lighting.convention_note})" if lighting.convention_note else ""))
        print(f"serving {server.url}  (Ctrl-C to stop)", flush=True)
        if not args.no_browser and _has_desktop():
            import webbrowser

            webbrowser.open(server.url)
        while not stop.wait(0.2):
            pass
    finally:
        server.close()
        for s, h in old.items():
            signal.signal(s, h)
    print("stopped", flush=True)
    return 0
