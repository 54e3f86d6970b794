"""Rotation of real spherical-harmonic coefficients (appendix B.32–B.37).

Convention (the one of ``docs/conventions.md``)
-----------------------------------------------
``D = sh_rotation(R, n_bands)`` is the block-diagonal (n², n²) matrix with

    eval_sh(R @ d) = D @ eval_sh(d)        for every unit d,

and ``rotate(f, R) = D @ f`` are the coefficients of the function turned by
R, ω ↦ f(Rᵀω): a light that came from d now comes from R d.  The appendix's
B.32 writes g(ω) = f(Rω), the *inverse* rotation: its R̃ for R is our D for
Rᵀ (= Dᵀ).  D is orthogonal, D(R₁R₂) = D(R₁) D(R₂), D(Rᵀ) = D(R)ᵀ, and it
acts on each band separately (B.35); :func:`sh_rotation_blocks` returns the
per-band (2l+1, 2l+1) blocks, row/column index m + l.

The basis is that of :mod:`prtbake.sh` (real SH **without** the
Condon–Shortley phase, index l(l+1)+m), so band 1 is √(3/4π)·(y, z, x) and
its block is R itself with rows and columns permuted to (y, z, x).  For a
Condon–Shortley library conjugate by diag((−1)^m).

Rotations may be given as (…, 3, 3) matrices, (…, 4) unit quaternions
(w, x, y, z), (axis, angle) pairs or ZYZ Euler angles (α, β, γ) with
R = Rz(α) Ry(β) Rz(γ); the converters of :mod:`.convert` go between them.  A matrix
that is not orthogonal to within ``tol`` raises ValueError.  A reflection
(det = −1) is handled exactly: R = −Q with Q proper, and since
y_l(−d) = (−1)^l y_l(d), D_l(R) = (−1)^l D_l(Q).

Methods (``method=``)
---------------------
``"ivanic"`` (default)
    Ivanic & Ruedenberg's recurrence (J. Phys. Chem. 100, 6342, 1996, Tables
    1 and 2) with the corrections of their errata (J. Phys. Chem. A 102, 9099,
    1998), plus the one error the errata itself still carries: in Table 2,
    V for m < 0 must read P(1, m+1)(1 − δ_{m,−1}) + P(−1, −m−1)√(1 + δ_{m,−1})
    — the errata prints √(1 − δ_{m,−1}), which zeroes the second term at
    m = −1 and breaks equivariance from l = 2 on (google/spherical-harmonics
    documents the same fix in ``V()`` of its rotation code; so does
    PointsetRegistration.jl).  Band l is built from band 1 and band l−1 only,
    vectorised over the batch (a loop over l; each band is one broadcast
    product and one small matrix product over all K), so K rotations cost
    a few numpy calls per band and chunk.  Exact to rounding over the bands
    prtbake uses (≤ 1e-14 up to l ≈ 30), but its rounding error grows
    geometrically at generic angles (≈ ×1.23 per band): past 1e-12 near
    l = 54, ~3e-8 at l = 100 (``prtbake study rotation``); small rotations stay exact.  Use
    "zyz" for very high bands.
``"zyz"``
    Euler decomposition D = Z(α) X₋ Z(β) X₊ Z(γ), with closed-form z-rotations
    and the y-rotation Ry(β) = Rx(−90°) Rz(β) Rx(90°) built from the fixed
    ±90° x-rotation blocks X± = exp(±(π/2) G_x), computed once per band from
    the eigenvectors of the x-generator (stable at every band).
    Angles are taken from the quaternion, so the gimbal-lock ambiguity
    (β ≈ 0 or π) costs no accuracy.
``"z"``
    The closed form of a rotation about z by φ: row m holds cos(mφ) at column
    m and −sin(mφ) at column −m.  R must be a z-rotation (ValueError
    otherwise); :func:`z_rotation` takes φ directly.
``"zonal"``
    B.37: a zonal function (only m = 0 coefficients) rotated so that its pole
    points at R ẑ, g_l^m = √(4π/(2l+1)) f_l^0 y_l^m(R ẑ).  Only through
    :func:`rotate` (it is not a matrix).
``"krivanek"``
    Křivánek et al.'s fast approximate rotation (2005/2006): the ZYZ
    decomposition with exact z-rotations and the y-rotation replaced by its
    second-order Taylor expansion I + βG + (βG)²/2, G = dD(Ry(β))/dβ at 0.
    G is normal with eigenvalues i·m, |m| ≤ l, so the spectral-norm error of
    band l is exactly |e^{ix} − 1 − ix + x²/2| with x = lβ (≈ x³/6): see
    :func:`krivanek_error`.  β ≤ the rotation angle.  ``krivanek_tol``
    (default :data:`KRIVANEK_TOL`) bounds that error; beyond it the call
    raises ValueError, or warns with ``on_excess="warn"``.  In numpy it is
    not faster than "ivanic" (it needs the Euler angles and two z-rotations
    per band); it is here for its error model and as the paper's method.

Batches
-------
R of shape (K, 3, 3) (or (K, 4) quaternions, (K, 3) Euler angles) gives D
of shape (K, n², n²) with no Python loop over K: rotations are processed in
chunks (a few hundred, kept in cache) spread over threads.  One rotation
takes a shorter path (Python-float validation, 2-D blocks).  For large K at
higher bands prefer :func:`rotate` (never forms D) or
:func:`sh_rotation_blocks`.

References: Ivanic & Ruedenberg 1996/1998; Green, "Spherical Harmonic
Lighting: The Gritty Details" (2003); Křivánek, Konttinen, Pattanaik,
Bouatouch, Žára, "Fast approximation to spherical harmonic rotation"
(SIGGRAPH 2006 sketch / tech. report 2005).

Layout
------
``convert``
    The accepted forms of a rotation and the conversions between them
    (matrices, quaternions, axis-angle, ZYZ Euler angles, yaw-pitch-roll),
    and their validation into the (9, K) row layout the methods read.
``ivanic``
    The Ivanic & Ruedenberg recurrence: its tables, the batched band step,
    and the short path for one rotation.
``euler``
    The closed-form z-rotation, the exact ZYZ route and Křivánek's
    approximation, with the fixed ±90° x-rotation blocks and generators
    they share.
``batch``
    The entry points :func:`sh_rotation`, :func:`sh_rotation_blocks` and
    :func:`rotate`: method dispatch, reflections, chunks and threads.

Every name below is importable from ``prtbake.rotation`` itself; the
submodules' other public names are the building blocks of the methods.
"""

from __future__ import annotations

from .batch import CHUNK, METHODS, rotate, sh_rotation, sh_rotation_blocks
from .convert import (ORTHO_TOL, as_rotation_matrix, axis_angle_to_matrix, euler_zyz_to_matrix, matrix_to_axis_angle,
                      matrix_to_euler_zyz, matrix_to_quat, quat_to_matrix, yaw_pitch_roll_to_matrix)
from .euler import KRIVANEK_TOL, krivanek_error, y_generator, z_rotation

__all__ = [
    "METHODS",
    "CHUNK",
    "ORTHO_TOL",
    "KRIVANEK_TOL",
    "sh_rotation",
    "sh_rotation_blocks",
    "rotate",
    "z_rotation",
    "krivanek_error",
    "y_generator",
    "as_rotation_matrix",
    "quat_to_matrix",
    "matrix_to_quat",
    "axis_angle_to_matrix",
    "matrix_to_axis_angle",
    "euler_zyz_to_matrix",
    "matrix_to_euler_zyz",
    "yaw_pitch_roll_to_matrix",
]
