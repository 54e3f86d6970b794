"""Relighting and rendering a glossy transfer: per vertex the diffuse radiance and L_in, per pixel the lobe.

Per light (and rotation R of it, the SH rotation D(R) of the coefficients):

* per vertex, the diffuse radiance T · (D L) (:func:`prtbake.relight.relight`;
  the transfer carries the diffuse albedo) and the incident radiance
  L_in = M (D L), (v, c, 3) (:func:`prtbake.glossy.incident_radiance`, or
  :meth:`prtbake.compress.CompressedTransfer.relight` of a compressed file);
* per pixel, both interpolated barycentrically at the primary hit, the
  shading normal n likewise (normalised), the reflection r of the direction
  to the eye about n, and the specular F0 Σ ĝ_l y_lm(r) L_in,lm
  (:func:`prtbake.glossy.specular_radiance`), so the highlight follows the
  camera.  The model is :mod:`prtbake.glossy`'s.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .frames import sh_frame_matrix
from .glossy import check_lobe, incident_radiance, lobe_gains, material_of, matrix_light, reflect, \
    specular_colour, specular_radiance

__all__ = ["GlossyRelit", "relight_glossy", "render_glossy", "PIXEL_BLOCK"]

#: pixels shaded at once (a block's interpolated L_in is PIXEL_BLOCK × c × 3 float64: 12 MB at 4 bands)
PIXEL_BLOCK = 32768


class GlossyRelit(NamedTuple):
    """One light's per-vertex terms of a glossy transfer (:func:`relight_glossy`)."""

    diffuse: np.ndarray  # (v, 3) diffuse exit radiance
    incident: np.ndarray  # (v, c, 3) L_in = M (D L), SH frame


def relight_glossy(tf, light_coeffs, rotation=None, *, on_sharp: str = "warn") -> GlossyRelit:
    """The per-vertex terms of a glossy :class:`~prtbake.transfer.TransferFile` under a (rotated) SH light.

    ``light_coeffs`` (c', 3) SH frame, c' ≥ the transfer's c; ``rotation``
    (3, 3) turns the lighting as :func:`prtbake.relight.relight` does.
    Warns (:class:`~prtbake.glossy.LobeBandLimitWarning`) when the material's
    lobe is sharper than the bands (``on_sharp``: "warn", "raise", "ignore").
    """
    from .relight import relight

    if tf.matrix is None:
        raise ValueError("not a glossy transfer (no transfer_matrix): bake it with --mode glossy")
    mat = material_of(tf.meta)
    n = tf.n_bands
    c = n * n
    L = matrix_light(light_coeffs, c, rotation)
    if on_sharp != "ignore":
        check_lobe(n, mat.roughness, on_sharp=on_sharp)
    if hasattr(tf.matrix, "project_light"):
        # a compressed file (prtbake.compress): both terms from the compressed form, K·(P + 1) products of
        # the light per term and P multiply-adds per vertex, no matrix decompressed
        return GlossyRelit(diffuse=tf.transfer.relight(L, on_mismatch="ignore"), incident=tf.matrix.relight(L))
    return GlossyRelit(diffuse=relight(tf.transfer, L), incident=incident_radiance(tf.matrix, L))


def render_glossy(scene, tf, relit: GlossyRelit, camera, background=None, *, env=None,
                  route: str | None = None) -> np.ndarray:
    """(H, W, 3) float32 image of a glossy transfer's relit terms through ``camera`` (see the module docstring).

    ``scene`` the mesh's :class:`~prtbake.raycast.RayScene`; ``background``
    as :func:`prtbake.render.render`.  ``env`` a
    :class:`~prtbake.glossyenv.GlossyEnvironment` of the same light and turn
    as ``relit``: the specular then comes from the prefiltered probe with
    occlusion by ``route`` "ratio" (the default with ``env``) or
    "difference" (:mod:`prtbake.glossyenv`); ``route="sh"`` (the default
    without ``env``) is the SH-only zonal convolution of L_in.
    """
    from .glossyenv import ROUTES, specular_environment, unshadowed_incident
    from .pixeltruth import surface_at_hits

    route = route if route is not None else ("sh" if env is None else "ratio")
    if route not in ROUTES:
        raise ValueError(f"route must be one of {ROUTES}, got {route!r}")
    if route != "sh" and env is None:
        raise ValueError(f"route {route!r} needs the probe's GlossyEnvironment (env=)")

    mat = material_of(tf.meta)
    n = tf.n_bands
    gains = lobe_gains(n, mat.roughness)
    P = sh_frame_matrix(tf.up)
    F = np.asarray(tf.faces, dtype=np.int64)
    V = np.asarray(tf.vertices, dtype=np.float64)
    f0_v = specular_colour(tf.albedo, mat.metallic)
    o, d = camera.rays()
    hits = scene.intersect(o, d)
    out = np.zeros((len(d), 3))
    h = np.flatnonzero(hits.hit)
    B = np.asarray(relit.diffuse, dtype=np.float64)
    Li = relit.incident
    N_sh = np.asarray(tf.normals, dtype=np.float64) @ P.T
    N_sh /= np.maximum(np.linalg.norm(N_sh, axis=1, keepdims=True), 1e-300)  # a .glb's normals are float32
    UL = unshadowed_incident(N_sh, env.light, n) if route != "sh" else None
    for s in range(0, len(h), PIXEL_BLOCK):
        rows = h[s:s + PIXEL_BLOCK]
        sub = type(hits)(hit=hits.hit[rows], prim=hits.prim[rows], u=hits.u[rows], v=hits.v[rows], t=hits.t[rows],
                         front=hits.front[rows])
        _, nrm, f0, _ = surface_at_hits(sub, V, F, tf.normals, f0_v, scene.face_normals)
        f = F[sub.prim]
        u = np.asarray(sub.u, dtype=np.float64)[:, None]
        w = np.asarray(sub.v, dtype=np.float64)[:, None]
        w0 = 1.0 - u - w
        diff = w0 * B[f[:, 0]] + u * B[f[:, 1]] + w * B[f[:, 2]]
        L_px = (w0[:, :, None] * Li[f[:, 0]] + u[:, :, None] * Li[f[:, 1]] + w[:, :, None] * Li[f[:, 2]])
        r = reflect(-d[rows], nrm)
        r /= np.linalg.norm(r, axis=1, keepdims=True)
        if route == "sh":
            out[rows] = diff + specular_radiance(L_px, r @ P.T, f0, gains)
            continue
        U_px = (w0[:, :, None] * UL[f[:, 0]] + u[:, :, None] * UL[f[:, 1]] + w[:, :, None] * UL[f[:, 2]])
        out[rows] = diff + specular_environment(env, L_px, U_px, r @ P.T, nrm @ P.T, f0, n, route)
    if background is not None and len(h) < len(d):
        miss = np.flatnonzero(~hits.hit)
        out[miss] = background(d[miss])
    return out.reshape(camera.height, camera.width, 3).astype(np.float32)
