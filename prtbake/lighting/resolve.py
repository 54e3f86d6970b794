"""The light-spec resolver: a ``--probe`` argument (probe file, ``procedural:NAME`` or analytic spec) → :class:`Lighting`.

This is where the command line, the scene files and the viewer turn what
the user named into SH-frame coefficients plus, for a probe image, the
lat-long image the background and the ground truth look up.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..frames import to_sh_frame
from .analytic import cone_light, constant_light, directional_light
from .backgrounds import probe_background, sh_background
from .files import read_probe
from .geometry import angular_to_latlong
from .projection import project_probe
from .sky import DEFAULT_SUN, studio_light, sun_and_sky

__all__ = ["ANALYTIC_LIGHTS", "Lighting", "parse_light_spec", "analytic_light", "resolve_probe"]


#: Analytic lights of ``--probe`` / ``probe.analytic`` and their keys (see :func:`parse_light_spec`).
ANALYTIC_LIGHTS = {
    "constant": ("rgb",),
    "directional": ("dir", "elev", "az", "rgb"),
    "cone": ("dir", "elev", "az", "angle", "rgb"),
    "sun-sky": ("dir", "elev", "az", "sun_rgb", "sun_angle", "zenith_rgb", "horizon_rgb", "ground_rgb"),
    "studio": (),
}


@dataclass
class Lighting:
    """Lighting in the SH frame: coefficients, and the probe image when there is one.

    Attributes
    ----------
    coeffs : (c, 3) float64
        SH-frame light coefficients.
    image : (H, W, 3) float32 or None
        The lat-long probe image (SH frame) the coefficients were projected
        from; None for an analytic light.
    up : {"y", "z"}
        The world up axis the lighting was made for.
    label : str
        What it is (a file name or the spec).
    convention : str or None
        The convention a probe file was read in (:data:`prtbake.lighting.CONVENTIONS`);
        ``"internal"`` for a procedural probe (drawn in the internal layout), None for an
        analytic light.
    convention_note : str
        Why that convention (:meth:`prtbake.lighting.ProbeImage.summary`); empty when none.
    compact : prtbake.lighting.compact.Candidates or None
        The compact lights found in it (suns, soft boxes), filled in by
        :func:`prtbake.lighting.compact.find_compact_lights` on first use.
    """

    coeffs: object
    image: object
    up: str
    label: str
    convention: str | None = None
    convention_note: str = ""
    compact: object = None

    def background(self, rotation=None):
        """World dirs (n, 3) → radiance (n, 3) of this lighting turned by ``rotation``."""
        if self.image is not None:
            return probe_background(self.image, up=self.up, rotation=rotation)
        return sh_background(self.coeffs, up=self.up, rotation=rotation)


def _spec_vector(name, key, text, n=3):
    try:
        v = [float(x) for x in text.split(",")]
    except ValueError:
        v = []
    if len(v) == 1 and n == 3 and key.endswith("rgb"):
        v = v * 3
    if len(v) != n or not all(math.isfinite(x) for x in v):
        raise ValueError(f"analytic light {name!r}: {key} must be {n} comma-separated numbers, got {text!r}")
    return v


def parse_light_spec(spec: str) -> tuple[str, dict]:
    """Split ``NAME[:key=value]...`` into the light's name and its keys.

    Grammar: fields separated by ``:``; a vector value is comma-separated
    (``dir=0,1,0``; a single number for an ``*rgb`` key is grey).  Keys:

    ============  =====================================================
    ``constant``  ``rgb`` (default 1)
    ``directional`` ``dir`` (world frame, default the up axis) or ``elev``/``az``
                  (degrees in the SH frame: elevation above the horizon,
                  azimuth φ as the lat-long columns), ``rgb`` (default 1)
    ``cone``      as directional, plus ``angle`` (half-angle, degrees, default 30)
    ``sun-sky``   ``dir`` or ``elev``/``az`` of the sun (default
                  :data:`prtbake.lighting.DEFAULT_SUN`), ``sun_angle`` (degrees),
                  ``sun_rgb``, ``zenith_rgb``, ``horizon_rgb``, ``ground_rgb``
    ``studio``    no keys (:data:`prtbake.lighting.STUDIO_SOFTBOXES`)
    ============  =====================================================

    >>> parse_light_spec("directional:dir=0,1,0:rgb=2")
    ('directional', {'dir': [0.0, 1.0, 0.0], 'rgb': [2.0, 2.0, 2.0]})
    """
    parts = str(spec).split(":")
    name = parts[0].strip().lower()
    if name not in ANALYTIC_LIGHTS:
        raise ValueError(f"unknown analytic light {name!r} (known: {', '.join(ANALYTIC_LIGHTS)})")
    keys = {}
    for field_ in parts[1:]:
        if "=" not in field_:
            raise ValueError(f"analytic light {name!r}: expected key=value, got {field_!r}")
        k, v = (x.strip() for x in field_.split("=", 1))
        if k not in ANALYTIC_LIGHTS[name]:
            allowed = ", ".join(ANALYTIC_LIGHTS[name]) or "none"
            raise ValueError(f"analytic light {name!r}: unknown key {k!r} (keys: {allowed})")
        if k in keys:
            raise ValueError(f"analytic light {name!r}: key {k!r} given twice")
        keys[k] = _spec_vector(name, k, v, 3 if k in ("dir",) or k.endswith("rgb") else 1)
        if len(keys[k]) == 1:
            keys[k] = keys[k][0]
    if "dir" in keys and ("elev" in keys or "az" in keys):
        raise ValueError(f"analytic light {name!r}: give either dir or elev/az, not both")
    return name, keys


def analytic_light(spec: str, n_bands: int, up: str = "y"):
    """(c, 3) SH-frame coefficients of an analytic light spec (:func:`parse_light_spec`)."""
    name, k = parse_light_spec(spec)

    def direction(default_sh):
        if "dir" in k:
            d = np.asarray(k["dir"], dtype=np.float64)
            if not np.linalg.norm(d) > 0:
                raise ValueError(f"analytic light {name!r}: dir must be non-zero")
            return to_sh_frame(d / np.linalg.norm(d), up)
        if "elev" in k or "az" in k:
            e, a = np.radians(k.get("elev", 90.0)), np.radians(k.get("az", 0.0))
            return np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
        return np.asarray(default_sh, dtype=np.float64)

    rgb = k.get("rgb", [1.0, 1.0, 1.0])
    if name == "constant":
        return constant_light(rgb, n_bands)
    if name == "directional":
        return directional_light(direction([0, 0, 1]), rgb, n_bands)
    if name == "cone":
        return cone_light(direction([0, 0, 1]), np.radians(k.get("angle", 30.0)), rgb, n_bands)
    if name == "sun-sky":
        params = {p: k[p] for p in ("sun_rgb", "zenith_rgb", "horizon_rgb", "ground_rgb") if p in k}
        if "sun_angle" in k:
            params["sun_half_angle"] = np.radians(k["sun_angle"])
        return sun_and_sky(direction(DEFAULT_SUN), n_bands, **params)
    return studio_light(n_bands)


def resolve_probe(spec, *, n_bands: int, up: str = "y", flip: bool = False, window: str = "none",
                  height: int = 128, clamp_negative: bool = False, convention: str | None = None) -> Lighting:
    """Lighting from a ``--probe`` argument: a probe file, ``procedural:NAME`` or an analytic spec.

    A string that names an existing file is a probe (lat-long or angular,
    read in ``convention``, default the one the file declares, else ``"angular"`` for a
    square image and ``"openexr"`` for a 2:1 one: :func:`prtbake.lighting.read_probe`);
    ``procedural:sky`` / ``procedural:studio`` is a procedural probe image of
    :mod:`prtbake.procedural` (``height`` rows); anything else is parsed as an
    analytic light (:func:`parse_light_spec`).
    """
    text = str(spec)
    p = Path(text)
    if p.is_file():
        probe = read_probe(p, convention=convention, flip=flip,
                              negative="clamp" if clamp_negative else "error")
        img = probe.image
        coeffs = project_probe(img, n_bands, layout=probe.layout, up=up, window=window)
        if probe.layout == "angular":
            img = angular_to_latlong(img)
        return Lighting(coeffs, img, up, p.name, probe.convention, probe.summary())
    if text.startswith("procedural:"):
        from ..procedural import PROBES

        name = text.split(":", 1)[1]
        if name not in PROBES:
            raise ValueError(f"--probe procedural:NAME: unknown NAME {name!r} (known: {', '.join(PROBES)})")
        img = PROBES[name](height)
        if convention is not None:
            raise ValueError(f"--probe-convention applies to probe files, not to {text}")
        if flip:
            img = np.ascontiguousarray(img[:, ::-1])
        return Lighting(project_probe(img, n_bands, up=up, window=window), img, up, text, "internal",
                        "convention internal (procedural image)")
    looks_like_path = any(s in text for s in ("/", "\\")) or text.lower().endswith((".exr", ".hdr"))
    if looks_like_path:
        raise FileNotFoundError(f"probe file not found: {text}")
    if convention is not None:
        raise ValueError(f"--probe-convention applies to probe files, not to the analytic light {text!r}")
    try:
        coeffs = analytic_light(text, n_bands, up)
    except ValueError as exc:
        if text.split(":")[0].lower() not in ANALYTIC_LIGHTS:
            raise ValueError(f"--probe {text!r} is neither an existing file nor an analytic light "
                             f"({', '.join(ANALYTIC_LIGHTS)}) nor procedural:NAME") from None
        raise exc
    if window not in (None, "none"):
        from ..sh import window as sh_window

        coeffs = sh_window(coeffs, window)
    return Lighting(coeffs, None, up, text)
