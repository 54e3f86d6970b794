"""The viewer's HTTP server: a fixed allow-list of static files and binary/JSON payloads.

:class:`ViewerServer` prepares every payload once, before it binds (so a bad
input fails before anything listens), then serves on ``127.0.0.1`` by
default with the standard library's :class:`http.server.ThreadingHTTPServer`.

Routes (GET only; any other method is 405, any other path 404; every reply
carries ``Cache-Control: no-store``):

=========================  =============================  ==================================================
path                       Content-Type                   body
=========================  =============================  ==================================================
``/`` (= ``/index.html``)  text/html                      the page (``static/index.html``)
``/NAME.js`` …             text/javascript, text/css, …   the regular files of ``static/`` (no symlinks),
                                                          listed when the server is made
``/api/scene.json``        application/json               counts, modes, camera, bounds, tone map (below)
``/api/light.json``        application/json               SH-frame light coefficients (n², 3), up, P
``/api/mesh.bin``          application/octet-stream       float32 positions (v, 3), then uint32 faces (f, 3)
``/api/transfer/K.bin``    application/octet-stream       mode K's transfer, float32, per vertex ``texels``
                                                          RGBA texels: grey (v, 4·⌈c/4⌉), coloured
                                                          (v, 3, 4·⌈c/4⌉) channel-major, zero-padded; a
                                                          compressed file's clusters, weights and bases
                                                          (:mod:`prtbake.viewer.cpca`)
``/api/glossy/K.bin``      application/octet-stream       a glossy mode K: float32 matrices (v, c, c) (a
                                                          compressed file: its clusters, weights and bases,
                                                          ``compressed`` in the record), then (v, 2, 4)
                                                          normal and F0 (docs/glossy.md)
``/api/probe.bin``         application/octet-stream       float32 lat-long probe (H, W, 3), row 0 the top
``/api/texturing.bin``     application/octet-stream       only for a texture bake: float32 (v, 8) per vertex
                                                          s, t (image frame, after KHR_texture_transform),
                                                          texture index (−1: none), 0, multiplier r, g, b, 0
``/api/texture/K.bin``     application/octet-stream       texture K of a texture bake: uint8 RGBA (H, W, 4),
                                                          sRGB as stored, alpha 255, row 0 the top
``/api/vismap.bin``        application/octet-stream       only with ``lights`` and visibility maps: float32
                                                          (v, 8) SH-frame normal, 0, albedo/π, 0; then
                                                          uint32 (v, 4T) the maps' bytes, T = ⌈bytes/16⌉
                                                          RGBA texels a vertex, zero-padded
=========================  =============================  ==================================================

``scene.json`` then carries ``visibility`` ({res, texels_per_vertex, url})
and ``lights``: the compact lights (at most :data:`MAX_COMPACT_LIGHTS`, each
``{"direction": SH-frame unit [x, y, z], "radius": rad, "irradiance":
[r, g, b]}``, the form of ``meta["lights"]``) that the page adds through the
maps (prtbake/viewer/static/vismap.js); the SH light (``light.json``) is
then the residual the caller gives, without those lights.

All binary payloads are little-endian.  The probe image is area-averaged to
at most :data:`MAX_PROBE_WIDTH` × W/2 (pixel centres keep their lat-long
angles); an analytic light has no image, so its band-limited expansion,
clamped at 0, is drawn into a :data:`ANALYTIC_PROBE_HEIGHT`-row lat-long
image for the background (what ``prtbake render``'s ``sh_background``
evaluates per ray, sampled on a grid).

A texture bake (``meta["albedo"] == "texture"``) is sent as baked: its
mode's transfer is the unit-albedo one, its record in ``scene.json`` says
``"textured": true``, and ``scene.json`` gains ``texturing`` ({url,
textures: [{url, width, height, wrap_s, wrap_t}]}, the wrap modes as glTF
and GL number them); the page multiplies the interpolated T · L by the
base colour sampled at each fragment (prtbake/viewer/static/texture.js), as
``prtbake render`` does at each pixel.  Neither key is written for other
bakes, whose payloads are as before.

When the server listens on a loopback address it also refuses (403) a
request whose ``Host`` header names another host, so a web page elsewhere
cannot read the bake through DNS rebinding.
"""

from __future__ import annotations

import http.server
import ipaddress
import json
import math
import re
import threading
from pathlib import Path

import numpy as np

from ..errors import PrtbakeError

__all__ = ["ViewerServer", "STATIC_DIR", "MAX_PROBE_WIDTH", "ANALYTIC_PROBE_HEIGHT", "TONEMAPS",
           "MAX_COMPACT_LIGHTS", "MAX_TEXTURES", "downsample_latlong", "load_modes", "is_loopback", "closed_surface",
           "check_lights"]

#: The page's files, shipped as package data.
STATIC_DIR = Path(__file__).resolve().parent / "static"
#: Widest probe image sent to the page (a 2:1 lat-long is area-averaged down to this).
MAX_PROBE_WIDTH = 1024
#: Rows of the lat-long image an analytic light's SH expansion is drawn into for the background.
ANALYTIC_PROBE_HEIGHT = 256
#: Tone-mapping operators the page implements (those of :mod:`prtbake.image`).
TONEMAPS = ("aces", "reinhard", "clip")
#: Compact lights the page's shader adds through the visibility maps (vismap.js MAX_LIGHTS).
MAX_COMPACT_LIGHTS = 4
#: Base-colour textures the page binds (texture.js MAX_TEXTURES: one texture unit each, beside the
#: ten the other passes use, within the sixteen a WebGL2 fragment shader is guaranteed).
MAX_TEXTURES = 4

_CONTENT_TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8",
                  ".css": "text/css; charset=utf-8", ".png": "image/png", ".svg": "image/svg+xml",
                  ".txt": "text/plain; charset=utf-8", ".json": "application/json"}
_STATIC_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*\Z")
_TRANSFER_PATH = re.compile(r"/api/transfer/(0|[1-9][0-9]{0,3})\.bin\Z")


# ----------------------------------------------------------------------------
# payloads
# ----------------------------------------------------------------------------
def downsample_latlong(image, max_width: int = MAX_PROBE_WIDTH) -> np.ndarray:
    """Area-average a lat-long image (H, W, 3) to at most ``max_width`` columns (W/2 rows).

    An integer factor k (when it divides both sides) averages k × k blocks;
    otherwise PIL's box filter resamples to (max_width/2, max_width).  Either
    way the new pixel centres sit at the lat-long angles of their own grid
    (θ = π(r+½)/H', φ = 2π(c+½)/W'), so the mapping is unchanged.

    >>> downsample_latlong(np.ones((4, 8, 3), np.float32), 4).shape
    (2, 4, 3)
    """
    img = np.asarray(image, dtype=np.float32)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"probe image must have shape (H, W, 3), got {img.shape}")
    if isinstance(max_width, bool) or int(max_width) != max_width or max_width < 2:
        raise ValueError(f"max_width must be an integer >= 2, got {max_width!r}")
    H, W = img.shape[:2]
    if W <= max_width:
        return np.ascontiguousarray(img)
    k = math.ceil(W / max_width)
    if H % k == 0 and W % k == 0:
        return np.ascontiguousarray(img.reshape(H // k, k, W // k, k, 3).mean(axis=(1, 3), dtype=np.float64),
                                    dtype=np.float32)
    from PIL import Image

    w2 = int(max_width)
    h2 = max(1, round(H * w2 / W))
    chans = [np.asarray(Image.fromarray(np.ascontiguousarray(img[..., ch])).resize((w2, h2), Image.Resampling.BOX))
             for ch in range(3)]
    return np.ascontiguousarray(np.stack(chans, axis=-1), dtype=np.float32)


def load_modes(transfers) -> list:
    """``[(name, TransferFile)]`` from one transfer (file or path) or several of the same mesh.

    Several bakes become the page's transfer modes (e.g. a shadowed and an
    interreflected bake): they must share the mesh hash and the up axis.
    Names are the bake modes (``shadowed``, …), made unique with the file
    name where two bakes share a mode.  A texture bake stays as baked (the
    unit-albedo transfer and its texturing): the page samples the texture.
    """
    from ..transfer import TransferFile, load_transfer

    items = [transfers] if isinstance(transfers, (TransferFile, str, Path)) else list(transfers)
    if not items:
        raise ValueError("transfer: give at least one transfer file")
    loaded = []
    for t in items:
        if isinstance(t, TransferFile):
            loaded.append((t.validate(), None))
        elif isinstance(t, (str, Path)):
            loaded.append((load_transfer(t), Path(t)))
        else:
            raise TypeError(f"transfer must be a TransferFile or a path, got {type(t).__name__}")
    first, first_path = loaded[0]
    for tf, p in loaded[1:]:
        if tf.meta.get("mesh_hash") != first.meta.get("mesh_hash"):
            raise PrtbakeError(f"{p or 'transfer'}: baked for a different mesh than {first_path or 'the first'} "
                               f"(mesh hash {str(tf.meta.get('mesh_hash'))[:12]}… vs "
                               f"{str(first.meta.get('mesh_hash'))[:12]}…): several files must be bakes of one mesh")
        if tf.up != first.up:
            raise PrtbakeError(f"{p or 'transfer'}: baked with up {tf.up!r}, the first with {first.up!r}")
    names = [tf.meta["mode"] for tf, _ in loaded]
    out = []
    for i, (tf, p) in enumerate(loaded):
        name = names[i]
        if names.count(name) > 1:
            name = f"{name} ({p.name if p is not None else i})"
        out.append((name, tf))
    if len({n for n, _ in out}) != len(out):
        raise PrtbakeError("two transfer files have the same mode and the same name: rename one")
    return out


def closed_surface(vertices, faces) -> bool:
    """True when the mesh bounds a volume with outward faces (watertight, consistently wound,
    positive volume): seen from outside it, no back face is ever visible, so the page may cull them.

    >>> import trimesh
    >>> b = trimesh.creation.box()
    >>> closed_surface(b.vertices, b.faces), closed_surface(b.vertices, b.faces[:, ::-1])
    (True, False)
    >>> closed_surface(b.vertices, b.faces[1:])  # a face missing: a hole
    False
    """
    import trimesh

    if len(faces) == 0:
        return False
    m = trimesh.Trimesh(np.asarray(vertices, dtype=np.float64), np.asarray(faces, dtype=np.int64), process=False,
                        validate=False)
    return bool(m.is_watertight and m.is_winding_consistent and m.volume > 0)


def check_lights(lights) -> list:
    """Compact lights (dicts as ``meta["lights"]``, or objects with ``as_meta()``) checked for the page.

    Returns ``[{"direction": unit [x, y, z], "radius": float, "irradiance": [r, g, b]}]``; a ValueError
    names what is wrong.

    >>> check_lights([{"direction": [0, 0, 2], "radius": 0.01, "irradiance": [1, 1, 1]}])[0]["direction"]
    [0.0, 0.0, 1.0]
    """
    out = []
    for k, li in enumerate(lights):
        d = li.as_meta() if hasattr(li, "as_meta") else li
        if not isinstance(d, dict) or not {"direction", "radius", "irradiance"} <= set(d):
            raise ValueError(f"light {k} must have direction, radius and irradiance, got {li!r}")
        s = np.asarray(d["direction"], dtype=np.float64).ravel()
        e = np.asarray(d["irradiance"], dtype=np.float64).ravel()
        r = float(d["radius"])
        if s.shape != (3,) or not np.isfinite(s).all() or not np.linalg.norm(s) > 0:
            raise ValueError(f"light {k}: direction must be a non-zero finite 3-vector, got {d['direction']!r}")
        if not (math.isfinite(r) and 0.0 <= r <= math.pi / 2):
            raise ValueError(f"light {k}: radius must be between 0 and pi/2 radians, got {d['radius']!r}")
        if e.shape != (3,) or not np.isfinite(e).all() or (e < 0).any():
            raise ValueError(f"light {k}: irradiance must be 3 finite values >= 0, got {d['irradiance']!r}")
        out.append({"direction": (s / np.linalg.norm(s)).tolist(), "radius": r, "irradiance": e.tolist()})
    if len(out) > MAX_COMPACT_LIGHTS:
        raise ValueError(f"the viewer draws at most {MAX_COMPACT_LIGHTS} compact lights, got {len(out)}")
    return out


def _vismap_bytes(tf, up: str) -> tuple[bytes, int]:
    """(/api/vismap.bin, texels per vertex) of a transfer with visibility maps."""
    from ..frames import to_sh_frame

    v = len(tf.vertices)
    head = np.zeros((v, 8), dtype="<f4")
    head[:, :3] = to_sh_frame(np.asarray(tf.normals, dtype=np.float64), up)
    head[:, 4:7] = np.asarray(tf.albedo, dtype=np.float64) / math.pi
    bits = tf.visibility.bits
    T = -(-bits.shape[1] // 16)
    padded = np.zeros((v, 16 * T), dtype=np.uint8)
    padded[:, :bits.shape[1]] = bits
    return head.tobytes() + padded.tobytes(), T  # bytes 4w..4w+3 are word w, little-endian


def _texels(c: int) -> int:
    return -(-int(c) // 4)


def _transfer_bytes(tf) -> bytes:
    t = np.asarray(tf.transfer, dtype=np.float32)
    v, c = t.shape[0], t.shape[-1]
    k = 4 * _texels(c)
    if t.ndim == 2:
        out = np.zeros((v, k), dtype="<f4")
        out[:, :c] = t
    else:
        out = np.zeros((v, 3, k), dtype="<f4")
        out[:, :, :c] = t
    return out.tobytes()


def _glossy_payload(tf, k: int):
    """(scene.json record, payload) of a glossy mode: float32 matrices (v, c, c), then normals and F0 as (v, 4)."""
    from ..glossy import lobe_gains, material_of, specular_colour

    mat = material_of(tf.meta)
    v = len(tf.vertices)
    vert = np.zeros((v, 2, 4), dtype="<f4")
    vert[:, 0, :3] = tf.normals
    vert[:, 1, :3] = specular_colour(tf.albedo, mat.metallic)
    rec = {"url": f"/api/glossy/{k}.bin", "n_bands": tf.n_bands, "roughness": mat.roughness,
           "metallic": mat.metallic, "gains": lobe_gains(tf.n_bands, mat.roughness).tolist()}
    if hasattr(tf.matrix, "project_light"):
        # a compressed file's matrices go as they are stored (viewer/cpca.py's sections, m = c²): the page
        # projects the light on each cluster's mean and basis matrices and sums the weights per vertex
        from .cpca import cpca_payload

        info, packed = cpca_payload(tf.matrix)
        rec["compressed"] = info
        rec["layout"] = "the compressed matrices (viewer/cpca.py sections), then (v, 2, 4): normal, F0"
        return rec, (packed + vert.tobytes(), "application/octet-stream")
    body = np.ascontiguousarray(tf.matrix, dtype="<f4").tobytes() + vert.tobytes()
    rec["layout"] = "float32 matrices (v, c, c), then (v, 2, 4): normal, F0"
    return rec, (body, "application/octet-stream")


def _texturing_payloads(modes) -> tuple:
    """(scene.json ``texturing`` record, {path: payload}) of the textured modes, or (None, {}).

    Bakes of one mesh share its texturing; two textured modes whose texturings differ are refused.
    """
    textured = [(name, tf) for name, tf in modes if tf.textured]
    if not textured:
        return None, {}
    name0, tx = textured[0][0], textured[0][1].texturing
    for name, tf in textured[1:]:
        o = tf.texturing
        same = (np.array_equal(o.st, tx.st) and np.array_equal(o.tex, tx.tex) and np.array_equal(o.base, tx.base)
                and len(o.textures) == len(tx.textures)
                and all(a.wrap_s == b.wrap_s and a.wrap_t == b.wrap_t and np.array_equal(a.image, b.image)
                        for a, b in zip(o.textures, tx.textures)))
        if not same:
            raise PrtbakeError(f"transfer {name!r} has other textures than {name0!r}: the page shows one texturing")
    if len(tx.textures) > MAX_TEXTURES:
        raise PrtbakeError(f"the texture bake has {len(tx.textures)} textures, the viewer binds at most "
                           f"{MAX_TEXTURES}")
    v = tx.n_vertices
    table = np.zeros((v, 8), dtype="<f4")
    table[:, :2] = tx.st
    table[:, 2] = tx.tex
    table[:, 4:7] = tx.base
    payloads = {"/api/texturing.bin": (table.tobytes(), "application/octet-stream")}
    recs = []
    for k, t in enumerate(tx.textures):
        h, w = t.image.shape[:2]
        rgba = np.full((h, w, 4), 255, dtype=np.uint8)
        rgba[..., :3] = t.image
        payloads[f"/api/texture/{k}.bin"] = (rgba.tobytes(), "application/octet-stream")
        recs.append({"url": f"/api/texture/{k}.bin", "width": int(w), "height": int(h), "wrap_s": int(t.wrap_s),
                     "wrap_t": int(t.wrap_t)})
    rec = {"url": "/api/texturing.bin", "textures": recs,
           "layout": "float32 (v, 8): s, t, texture (-1 none), 0, multiplier rgb, 0; textures uint8 RGBA (H, W, 4) "
                     "sRGB, row 0 the top"}
    return rec, payloads


def _resolve_lighting(probe, n_bands, up, **kw):
    from ..scenes import Lighting, resolve_probe

    if isinstance(probe, Lighting):
        if probe.up != up:
            raise PrtbakeError(f"probe: the lighting was made for up {probe.up!r}, the transfer has up {up!r}")
        return probe
    if isinstance(probe, (str, Path)):
        return resolve_probe(str(probe), n_bands=n_bands, up=up, **kw)
    raise TypeError(f"probe must be a prtbake.scenes.Lighting, a file path or a --probe spec, got "
                    f"{type(probe).__name__}")


def _angles(rotation):
    a = np.asarray(rotation, dtype=np.float64).ravel() if rotation is not None else np.zeros(3)
    if a.size < 1 or a.size > 3 or not np.isfinite(a).all():
        raise ValueError(f"rotation must be 1 to 3 finite angles (yaw, pitch, roll) in degrees, got {rotation!r}")
    return [float(x) for x in np.concatenate([a, np.zeros(3 - a.size)])]


# ----------------------------------------------------------------------------
# the server
# ----------------------------------------------------------------------------
def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class _Handler(http.server.BaseHTTPRequestHandler):
    server_version = "prtbake-viewer"
    sys_version = ""
    protocol_version = "HTTP/1.1"

    def log_message(self, format, *args):  # noqa: A002 (the base class's name): quiet, no per-request log
        pass

    def _send(self, status: int, body: bytes, ctype: str = "text/plain; charset=utf-8", extra=None, head=False):
        self.send_response(status)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.send_header("X-Content-Type-Options", "nosniff")
        for k, v in (extra or {}).items():
            self.send_header(k, v)
        self.end_headers()
        if not head:
            self.wfile.write(body)

    def _host_ok(self) -> bool:
        allowed = self.server.viewer._allowed_hosts
        return allowed is None or (self.headers.get("Host") or "").lower() in allowed

    def do_GET(self):  # noqa: N802 (http.server's naming)
        if not self._host_ok():
            self._send(403, b"forbidden host\n")
            return
        route = self.server.viewer._route(self.path)
        if route is None:
            self._send(404, b"not found\n")
            return
        body, ctype = route
        self._send(200, body, ctype)

    def _not_allowed(self):
        self._send(405, b"method not allowed\n", extra={"Allow": "GET"}, head=self.command == "HEAD")

    def __getattr__(self, name):  # every method but GET (http.server looks up do_<METHOD>) is 405
        if name.startswith("do_"):
            return self._not_allowed
        raise AttributeError(name)


class _HTTPServer(http.server.ThreadingHTTPServer):
    daemon_threads = True
    allow_reuse_address = True

    def handle_error(self, request, client_address):  # a client that hangs up mid-reply is not news
        pass


class ViewerServer:
    """Serve the viewer page for one bake (or several bakes of one mesh) under a probe.

    Parameters
    ----------
    transfer : TransferFile, path, or a sequence of them
        The bake(s) (:func:`prtbake.transfer.load_transfer`); several become
        the page's transfer modes and must share the mesh (hash) and up axis.
    probe : prtbake.scenes.Lighting, path or str
        The lighting: a :class:`~prtbake.scenes.Lighting`, or anything
        ``--probe`` accepts (an EXR/HDR file, ``procedural:NAME``, an
        analytic spec), projected here with :mod:`prtbake.lighting`.
    host : str
        Address to listen on (default loopback only).
    port : int
        0 picks a free port.
    n_bands : int, optional
        Bands of the lighting (default the largest transfer's); each mode
        uses min(its bands, these).
    rotation : (yaw, pitch, roll), degrees
        The page's initial lighting rotation (as ``--rotate``).
    exposure : float
        Initial exposure in stops.
    tonemap : {"aces", "reinhard", "clip"}
    camera : prtbake.render.Camera, optional
        Initial camera (its fov, eye, target, up; the size is the page's).
        Default: :func:`prtbake.render.frame_mesh` as ``prtbake render``
        frames it (fov 40°, 640 × 480).
    flip, window, clamp_negative, convention
        As ``--probe-flip``, ``--window``, ``--clamp-negative``,
        ``--probe-convention`` (only when ``probe`` is a path or spec).  The
        probe is sent to the page already in the internal lat-long layout
        (:func:`prtbake.lighting.read_probe` turns every convention into it),
        so the page's one mapping serves every convention.
    static_dir : path, optional
        Serve the page from this folder instead of the package's (tests).
    lights : sequence, optional
        Compact lights (:func:`check_lights`) the page adds with sharp shadows
        through the first transfer's visibility maps (it must have them).
    residual : (n², 3) array, optional
        The SH light to relight with instead of the probe's coefficients: the
        residual once ``lights`` are split out of it.  The background still
        shows the probe.

    Use as a context manager (``with ViewerServer(...) as s: s.url``), or
    :meth:`start` / :meth:`close`.  The socket is bound when the object is
    made, so :attr:`url` is known at once and a busy port fails here.
    """

    def __init__(self, transfer, probe, *, host: str = "127.0.0.1", port: int = 0, n_bands=None,
                 rotation=(0.0, 0.0, 0.0), exposure: float = 0.0, tonemap: str = "aces", camera=None,
                 flip: bool = False, window: str = "none", clamp_negative: bool = False, static_dir=None,
                 convention: str | None = None, lights=None, residual=None):
        if isinstance(port, bool) or not isinstance(port, (int, np.integer)):
            raise TypeError(f"port must be an integer, got {type(port).__name__}")
        if not 0 <= int(port) <= 65535:
            raise ValueError(f"--port must be in 0..65535 (0: any free port), got {port}")
        if not isinstance(host, str) or not host:
            raise ValueError(f"--host must be a host name or address, got {host!r}")
        if tonemap not in TONEMAPS:
            raise ValueError(f"--tonemap must be one of {', '.join(TONEMAPS)}, got {tonemap!r}")
        exposure = float(exposure)
        if not math.isfinite(exposure):
            raise ValueError(f"--exposure must be finite, got {exposure}")
        if n_bands is not None and (isinstance(n_bands, bool) or int(n_bands) != n_bands or n_bands < 1):
            raise ValueError(f"--bands must be an integer >= 1, got {n_bands!r}")
        self.modes = load_modes(transfer)
        tf0 = self.modes[0][1]
        up = tf0.up
        nl = int(n_bands) if n_bands is not None else max(tf.n_bands for _, tf in self.modes)
        self.lighting = _resolve_lighting(probe, nl, up, flip=flip, window=window, clamp_negative=clamp_negative,
                                          convention=convention)
        self.static_dir = Path(static_dir).resolve() if static_dir is not None else STATIC_DIR
        if not self.static_dir.is_dir():
            raise FileNotFoundError(f"viewer static folder not found: {self.static_dir}")
        self._static = self._static_files()
        if "/index.html" not in self._static:
            raise FileNotFoundError(f"viewer page not found: {self.static_dir / 'index.html'}")
        self.lights = check_lights(lights or [])
        if self.lights and tf0.visibility is None:
            raise PrtbakeError("compact lights need a transfer baked with visibility maps (bake --visibility)")
        self.residual = None
        if residual is not None:
            res_ = np.asarray(residual, dtype=np.float64)
            if res_.ndim != 2 or res_.shape[1] != 3 or math.isqrt(res_.shape[0]) ** 2 != res_.shape[0] \
                    or not np.isfinite(res_).all():
                raise ValueError(f"residual must be finite (n², 3) SH coefficients, got shape {res_.shape}")
            self.residual = res_
        self._payloads = self._build_payloads(tf0, up, camera, _angles(rotation), exposure, tonemap)

        self._httpd = _HTTPServer((host, int(port)), _Handler)
        self._httpd.viewer = self
        self.host = host
        self.port = int(self._httpd.server_address[1])
        self._allowed_hosts = None
        if is_loopback(host):
            self._allowed_hosts = {f"{h}:{self.port}" for h in ("127.0.0.1", "localhost", "[::1]", host)}
        self._thread = None
        self._closed = False

    # -- payloads --------------------------------------------------------------
    def _static_files(self) -> dict:
        files = {}
        for p in sorted(self.static_dir.iterdir()):
            if (_STATIC_NAME.match(p.name) and p.suffix in _CONTENT_TYPES and not p.is_symlink() and p.is_file()
                    and p.resolve().parent == self.static_dir):
                files["/" + p.name] = p
        if "/index.html" in files:
            files["/"] = files["/index.html"]
        return files

    def _build_payloads(self, tf0, up, camera, angles, exposure, tonemap) -> dict:
        from ..render import frame_mesh, world_to_sh

        light = np.asarray(self.lighting.coeffs if self.residual is None else self.residual, dtype=np.float64)
        nl = math.isqrt(light.shape[0])
        V = np.asarray(tf0.vertices, dtype=np.float64)
        F = np.asarray(tf0.faces, dtype=np.int64)
        if len(V) >= 2**32:
            raise PrtbakeError(f"the mesh has {len(V)} vertices, more than uint32 indices can address")
        if camera is None:
            camera = frame_mesh(V, up=up, fov=40.0, width=640, height=480)
        lo, hi = V.min(axis=0), V.max(axis=0)
        centre = (lo + hi) / 2
        radius = float(np.linalg.norm(V - centre, axis=1).max())
        if self.lighting.image is not None:
            img = downsample_latlong(self.lighting.image)
            source_size = list(np.shape(self.lighting.image)[:2])
            kind = "image"
        else:
            from ..lighting import reconstruct_probe

            h = ANALYTIC_PROBE_HEIGHT
            img = np.maximum(reconstruct_probe(np.asarray(self.lighting.coeffs, dtype=np.float64), h, 2 * h, up=up),
                             0.0).astype(np.float32)
            source_size = None
            kind = "sh-expansion"
        H, W = img.shape[:2]
        P = world_to_sh(up)
        modes = []
        payloads = {}
        for k, (name, tf) in enumerate(self.modes):
            c = tf.n_bands ** 2
            modes.append({"name": name, "mode": tf.meta["mode"], "n_bands": tf.n_bands,
                          "coloured": bool(tf.coloured), "texels_per_channel": _texels(c),
                          "bounces": tf.meta.get("bounces"), "samples": tf.meta.get("samples"),
                          "source": str(tf.meta.get("source")), "url": f"/api/transfer/{k}.bin"})
            if hasattr(tf, "compressed"):  # a clustered-PCA file: its own form, relit by the page's cpca.js
                from .cpca import cpca_payload

                modes[-1]["compressed"], body = cpca_payload(tf.compressed)
            else:
                body = _transfer_bytes(tf)
            payloads[f"/api/transfer/{k}.bin"] = (body, "application/octet-stream")
            modes[-1]["glossy"] = None
            if getattr(tf, "matrix", None) is not None:
                modes[-1]["glossy"], payloads[f"/api/glossy/{k}.bin"] = _glossy_payload(tf, k)
            if tf.textured:
                modes[-1]["textured"] = True
        texturing, texture_payloads = _texturing_payloads(self.modes)
        payloads.update(texture_payloads)
        scene = {
            "format": "prtbake-viewer", "version": 1,
            "n_vertices": int(len(V)), "n_faces": int(len(F)), "up": up, "P": P.ravel().tolist(),
            "modes": modes,
            "light": {"n_bands": nl, "label": self.lighting.label, "url": "/api/light.json"},
            "probe": {"width": int(W), "height": int(H), "kind": kind, "source_size": source_size,
                      "convention": getattr(self.lighting, "convention", None),
                      "layout": "internal lat-long (docs/probes.md)", "url": "/api/probe.bin"},
            "mesh": {"url": "/api/mesh.bin", "layout": "float32 positions (v, 3), then uint32 faces (f, 3)"},
            "camera": {"eye": list(camera.eye), "target": list(camera.target), "up": list(camera.up),
                       "fov": float(camera.fov)},
            "bounds": {"centre": centre.tolist(), "radius": radius, "lo": lo.tolist(), "hi": hi.tolist()},
            "closed": closed_surface(V, F),
            "rotation": angles, "exposure": exposure, "tonemap": tonemap,
            "visibility": None, "lights": self.lights,
        }
        if texturing is not None:
            scene["texturing"] = texturing
        if self.lights:
            body, T = _vismap_bytes(tf0, up)
            scene["visibility"] = {"res": tf0.visibility.res, "texels_per_vertex": T, "url": "/api/vismap.bin",
                                   "layout": "equal-area octahedral bitmask (prtbake.visibility)"}
            payloads["/api/vismap.bin"] = (body, "application/octet-stream")
        payloads["/api/scene.json"] = (json.dumps(scene).encode(), "application/json")
        payloads["/api/light.json"] = (json.dumps({
            "n_bands": nl, "coeffs": light.ravel().tolist(), "shape": [nl * nl, 3], "up": up,
            "P": P.ravel().tolist(), "frame": "SH frame (d_sh = P d_world), docs/conventions.md",
            "label": self.lighting.label}).encode(), "application/json")
        mesh = np.ascontiguousarray(V, dtype="<f4").tobytes() + np.ascontiguousarray(F, dtype="<u4").tobytes()
        payloads["/api/mesh.bin"] = (mesh, "application/octet-stream")
        payloads["/api/probe.bin"] = (np.ascontiguousarray(img, dtype="<f4").tobytes(), "application/octet-stream")
        return payloads

    def _route(self, raw_path: str):
        """(body, content type) for a request path, or None (→ 404).  Only exact allow-listed paths match."""
        path = raw_path.split("?", 1)[0].split("#", 1)[0]
        if path in self._payloads:
            return self._payloads[path]
        if path.startswith("/api/"):
            return None
        f = self._static.get(path)
        if f is None or f.is_symlink() or not f.is_file() or f.resolve().parent != self.static_dir:
            return None
        try:
            return f.read_bytes(), _CONTENT_TYPES[f.suffix]
        except OSError:
            return None

    # -- life cycle ------------------------------------------------------------
    @property
    def url(self) -> str:
        """The page's URL (``http://HOST:PORT/``)."""
        h = self.host
        if ":" in h:
            h = f"[{h}]"
        elif h in ("0.0.0.0", ""):
            h = "127.0.0.1"
        return f"http://{h}:{self.port}/"

    def start(self) -> "ViewerServer":
        """Serve in a background (daemon) thread; returns self."""
        if self._closed:
            raise PrtbakeError("the viewer server is closed")
        if self._thread is None:
            self._thread = threading.Thread(target=self._httpd.serve_forever, kwargs={"poll_interval": 0.1},
                                            name=f"prtbake-viewer-{self.port}", daemon=True)
            self._thread.start()
        return self

    def close(self) -> None:
        """Stop serving and release the port (idempotent)."""
        if self._closed:
            return
        self._closed = True
        if self._thread is not None:
            self._httpd.shutdown()
            self._thread.join(timeout=5)
        self._httpd.server_close()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.close()
        return False
