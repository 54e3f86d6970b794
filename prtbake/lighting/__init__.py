"""Light probes (HDR environment maps) and analytic lights, as SH coefficients.

Everything here returns lighting in the **SH frame** of
``docs/conventions.md``: coefficient arrays ``(c, 3)`` (c = n_bands², linear
RGB radiance) with the real, Condon–Shortley-free basis of :mod:`prtbake.sh`.
Every probe is read into one of two internal layouts (lat-long 2:1 or
angular square, pinned by ``docs/probe-mapping.png`` and ``docs/probes.md``),
so everything downstream — projection, the render background, the viewer,
the ground truth — has one code path.

One module per concept, in the order the data flows (each imports only the
ones above it):

=================  ==========================================================
``checks``         argument checks (colours, directions, angles, images, bands)
``geometry``       the internal layouts: pixel ↔ direction, solid angles,
                   lat-long lookups, angular → lat-long resampling
``conventions``    named file conventions (openexr, pbrt-v2, debevec-latlong,
                   angular) and their permutations; :func:`probe_directions`
``files``          reading and writing probe files (:func:`read_probe`,
                   :func:`write_probe`; the formats are :mod:`prtbake.io.exr`
                   and :mod:`prtbake.radiance`)
``projection``     :func:`project_probe`, :func:`reconstruct_probe`
``analytic``       constant, directional and cone lights in closed form
``sky``            sun and sky, studio: coefficients and procedural images
``backgrounds``    what a missed camera ray sees (probe, SH light, a colour)
``resolve``        a ``--probe`` argument → :class:`Lighting`
=================  ==========================================================

Every public name of those modules used elsewhere is importable from
``prtbake.lighting`` itself, as it always was.
"""

from __future__ import annotations

from ..frames import P_Y_UP, UP_AXES, from_sh_frame, to_sh_frame
from .analytic import cap_zonal, cone_light, constant_light, directional_light, directional_normalisation
from .backgrounds import constant_background, probe_background, sh_background
from .conventions import (CONVENTIONS, DEFAULT_CONVENTION, check_convention, convention_layout, convention_up,
                          from_internal_layout, probe_directions, to_internal_layout)
from .files import HALF_MAX, ProbeImage, load_probe, read_probe, write_probe
from .geometry import LAYOUTS, angular_to_latlong, check_probe_size, latlong_lookup, latlong_pixel
from .projection import project_probe, reconstruct_probe
from .resolve import ANALYTIC_LIGHTS, Lighting, analytic_light, parse_light_spec, resolve_probe
from .sky import (DEFAULT_SUN, SKY_DEFAULTS, STUDIO_SOFTBOXES, procedural_sky, procedural_studio, studio_light,
                  sun_and_sky)

__all__ = [
    "LAYOUTS",
    "CONVENTIONS",
    "DEFAULT_CONVENTION",
    "ProbeImage",
    "convention_layout",
    "convention_up",
    "to_internal_layout",
    "from_internal_layout",
    "read_probe",
    "UP_AXES",
    "P_Y_UP",
    "to_sh_frame",
    "from_sh_frame",
    "check_convention",
    "load_probe",
    "write_probe",
    "HALF_MAX",
    "check_probe_size",
    "probe_directions",
    "project_probe",
    "reconstruct_probe",
    "constant_light",
    "directional_light",
    "directional_normalisation",
    "cone_light",
    "cap_zonal",
    "sun_and_sky",
    "procedural_sky",
    "studio_light",
    "procedural_studio",
    "DEFAULT_SUN",
    "SKY_DEFAULTS",
    "STUDIO_SOFTBOXES",
    "latlong_pixel",
    "latlong_lookup",
    "angular_to_latlong",
    "probe_background",
    "sh_background",
    "constant_background",
    "ANALYTIC_LIGHTS",
    "Lighting",
    "parse_light_spec",
    "analytic_light",
    "resolve_probe",
]
