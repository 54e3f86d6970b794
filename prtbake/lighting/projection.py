"""Projection of probe images onto SH coefficients (B.10), and the band-limited image back.

Both take an image in an internal layout (:mod:`prtbake.lighting.geometry`)
or, for the projection, in a named convention's own mapping
(:mod:`prtbake.lighting.conventions`), and return coefficients in the SH
frame of ``docs/conventions.md``.
"""

from __future__ import annotations

import numpy as np

from .. import sh
from ..frames import check_up
from ..validate import check_bands
from .checks import check_probe_array
from .conventions import column_permutation, probe_directions, resolve_layout
from .geometry import angular_rows, check_layout, check_probe_size, latlong_phi, latlong_row_solid_angle, latlong_theta

__all__ = ["project_probe", "reconstruct_probe"]


def _theta_part(theta: np.ndarray, n: int) -> np.ndarray:
    """(len(theta), n²): y_l^m at (θ, φ = 0) with |m|, i.e. the θ factor of y_l^m.

    y_l^m(θ, φ) = Θ_l^{|m|}(θ) · {cos mφ (m > 0), 1 (m = 0), sin |m|φ (m < 0)}  (B.3).
    """
    d = np.stack([np.sin(theta), np.zeros_like(theta), np.cos(theta)], axis=-1)
    y0 = sh.eval_sh(d, n)
    l = sh.band_of_each(n)
    m = np.arange(n * n) - l * (l + 1)
    return y0[:, l * (l + 1) + np.abs(m)]


def _phi_part(W: int, n: int):
    """(W, 2n−1) trig factors for m = −(n−1)…n−1, and each coefficient's column."""
    phi = latlong_phi(W)
    ms = np.arange(-(n - 1), n)
    T = np.where(ms > 0, np.cos(ms * phi[:, None]), np.where(ms < 0, np.sin(-ms * phi[:, None]), 1.0))
    l = sh.band_of_each(n)
    col = (np.arange(n * n) - l * (l + 1)) + (n - 1)
    return T, col


#: Values of a probe converted to float64 at a time by :func:`project_probe`
#: (whole rows, at least one): 2²⁰ values, 8 MiB, so the working set is a
#: fixed few MiB instead of a full-size float64 copy of a large probe.
_BLOCK_VALUES = 1 << 20


def _float64_block(a: np.ndarray, r0: int, r1: int, name="image") -> np.ndarray:
    """Rows r0..r1 of ``a`` as float64 (H', W, C), raising on NaN/Inf with the first bad pixel."""
    b = np.asarray(a[r0:r1], dtype=np.float64)
    if not np.isfinite(b).all():
        bad = ~np.isfinite(b)
        r, c = np.argwhere(bad)[0][:2]
        raise ValueError(f"{name} has NaN or Inf values (first at row {r + r0}, column {c})")
    return b


def project_probe(image, n_bands: int, layout: str | None = None, up: str = "y", window=None, *,
                  convention: str | None = None, window_width: float | None = None,
                  window_alpha: float = 0.0) -> np.ndarray:
    """SH coefficients of a probe image, with exact per-pixel solid angles (B.10).

    Parameters
    ----------
    image : (H, W, C) or (H, W) float
        Linear radiance, finite (negative values are allowed here).
    n_bands : int
    layout : {"latlong", "angular"}, optional
        The internal layout of ``image`` (default ``"latlong"``), checked
        against the aspect ratio (2:1 or square).  :func:`load_probe` returns
        images in the internal layout, so they need neither this nor
        ``convention``.
    up : {"y", "z"}
        Does not change the result (see :func:`probe_directions`); validated.
    window : None or str
        A per-band window from :func:`prtbake.sh.window` applied after the
        projection (``"hanning"``, ``"lanczos"``, ``"gaussian"``,
        ``"nonnegative"``; None or ``"none"`` for none), with
        ``window_width`` / ``window_alpha`` passed on.
    convention : str, optional
        ``image`` is in this convention's own mapping (one of
        :data:`CONVENTIONS`), not the internal layout: e.g. an array read by
        another library from a Poly Haven file is ``"openexr"``.  The
        convention's column permutation is applied to the Fourier factors,
        not to the image (no copy).

    Returns
    -------
    (n_bands², C) or (n_bands²,) float64, in the SH frame.

    Notes
    -----
    Lat-long images are projected separably: a Fourier sum over each row
    (exact for any band on the uniform φ grid) times the θ factor of y_l^m per
    row, weighted by the row's exact solid angle — O(H W n) instead of the
    O(H W n²) of evaluating every basis function at every pixel.  The pixel
    grid is not an exact quadrature in θ (a midpoint rule in cos θ with exact
    cell measures): a band-limited image sampled at pixel centres comes back
    with an O(1/H²) error (≤ 1e-3 relative at 512 × 256 for smooth lights).
    Angular maps are projected directly (:func:`prtbake.sh.project`) over the
    pixels inside the disc.  Both stream blocks of rows (about 2²⁰ values at
    a time converted to float64), so a large float32 probe is never copied
    whole.
    """
    a = check_probe_array(image)
    n = check_bands(n_bands)
    layout, convention = resolve_layout(layout, convention)
    check_up(up)
    H, W = check_probe_size(a.shape[0], a.shape[1], layout)
    grey = a.ndim == 2
    if grey:
        a = a[..., None]
    C = a.shape[2]
    rows = max(1, _BLOCK_VALUES // (W * C))
    coeffs = np.zeros((n * n, C))
    if layout == "latlong":
        wt = _theta_part(latlong_theta(H), n) * latlong_row_solid_angle(H, W)[:, None]  # (H, c)
        T, col = _phi_part(W, n)
        perm = column_permutation(W, convention) if convention is not None else None
        if perm is not None:  # image column k is internal column perm[k]
            T = T[perm]
        for r0 in range(0, H, rows):
            b = _float64_block(a, r0, r0 + rows)
            F = np.matmul(b.transpose(0, 2, 1), T)  # (h, C, 2n−1): row Fourier sums
            coeffs += np.einsum("hi,hki->ik", wt[r0:r0 + rows], F[:, :, col])
    else:
        for r0 in range(0, H, rows):
            r1 = min(H, r0 + rows)
            b = _float64_block(a, r0, r1)
            dirs, w = angular_rows(r0, r1, H, W)
            inside = w > 0
            if inside.any():
                coeffs += sh.project(dirs[inside], b[inside], w[inside], n)
    if window is not None and window != "none":
        coeffs = sh.window(coeffs, window, width=window_width, alpha=window_alpha)
    return coeffs[:, 0] if grey else coeffs


def reconstruct_probe(coeffs, H, W, layout: str = "latlong", up: str = "y") -> np.ndarray:
    """Band-limited probe image: the expansion evaluated at every pixel centre.

    Parameters
    ----------
    coeffs : (c,) or (c, C) float, SH frame.
    H, W : int  (lat-long: W = 2H; angular: W = H)
    layout : {"latlong", "angular"}
    up : {"y", "z"}
        Does not change the image (see :func:`probe_directions`); validated.

    Returns
    -------
    (H, W) or (H, W, C) float64.  Angular-map pixels outside the disc are 0.
    Lat-long images are evaluated separably (per-row θ factor × per-column
    Fourier factor).
    """
    f = np.asarray(coeffs, dtype=np.float64)
    if f.ndim not in (1, 2):
        raise ValueError(f"coeffs must have shape (c,) or (c, C), got {f.shape}")
    if not np.isfinite(f).all():
        raise ValueError("coeffs must be finite")
    n = sh.n_bands_of(f.shape[0])
    layout = check_layout(layout)
    check_up(up)
    H, W = check_probe_size(H, W, layout)
    grey = f.ndim == 1
    if grey:
        f = f[:, None]
    if layout == "latlong":
        Th = _theta_part(latlong_theta(H), n)  # (H, c)
        T, col = _phi_part(W, n)
        B = np.zeros((H, f.shape[1], 2 * n - 1))
        for j in range(2 * n - 1):  # coefficients sharing one azimuthal factor
            sel = col == j
            B[:, :, j] = Th[:, sel] @ f[sel]
        img = np.ascontiguousarray(np.matmul(B, T.T).transpose(0, 2, 1))  # (H, C, W) → (H, W, C)
    else:
        dirs, w = probe_directions(H, W, "angular")
        img = np.zeros((H, W, f.shape[1]))
        inside = w > 0
        img[inside] = sh.reconstruct(f, dirs[inside])
    return img[..., 0] if grey else img
