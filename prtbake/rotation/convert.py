"""Rotations in every accepted form, and the conversions between them.

Matrices (…, 3, 3), unit quaternions (w, x, y, z), (axis, angle) pairs and
ZYZ Euler angles (α, β, γ) with R = Rz(α) Ry(β) Rz(γ).  Internally a batch
of K rotations travels as (9, K) float64 "rows", T[3r + c] = R[r, c], the
layout the recurrences of :mod:`prtbake.rotation.ivanic` and
:mod:`prtbake.rotation.euler` read; :func:`rotation_rows` validates any
accepted form into it.  A matrix that is not orthogonal to within ``tol``
raises ValueError; reflections (det = −1) pass, and the converters that
need a proper rotation (quaternions, Euler angles) reject them.
"""

from __future__ import annotations

import numpy as np

from ..validate import check_finite, float_array

__all__ = [
    "ORTHO_TOL",
    "as_rotation_matrix",
    "quat_to_matrix",
    "matrix_to_quat",
    "axis_angle_to_matrix",
    "matrix_to_axis_angle",
    "euler_zyz_to_matrix",
    "matrix_to_euler_zyz",
    "yaw_pitch_roll_to_matrix",
    "rotation_rows",
    "rows_det",
    "rows_to_zyz",
    "rx_matrix",
    "ry_matrix",
    "rz_matrix",
]

#: max |R Rᵀ − I| allowed for an input matrix, per dtype.  A float64 rotation
#: built from trigonometric functions is orthogonal to ~1e-16; 1e-9 accepts
#: anything that went through a few float64 products and rejects any real
#: scale or shear.  float32 matrices carry ~1e-7 of rounding.  D inherits
#: the defect: ‖D Dᵀ − I‖ grows like l · max|R Rᵀ − I|.
ORTHO_TOL = {np.dtype(np.float32): 1e-5, np.dtype(np.float64): 1e-9}


# ----------------------------------------------------------------------------
# validation into the (9, K) row layout
# ----------------------------------------------------------------------------
def _orth_err(T: np.ndarray) -> np.ndarray:
    """(K,) max |R Rᵀ − I| of the rotations in (9, K) row layout."""
    err = np.zeros(T.shape[1])
    for i in range(3):
        for j in range(i, 3):
            g = T[3 * i] * T[3 * j] + T[3 * i + 1] * T[3 * j + 1] + T[3 * i + 2] * T[3 * j + 2]
            if i == j:
                g -= 1
            np.maximum(err, np.abs(g), out=err)
    return err


def rows_det(T: np.ndarray) -> np.ndarray:
    """(K,) determinants of the rotations in (9, K) row layout."""
    return (T[0] * (T[4] * T[8] - T[5] * T[7]) - T[1] * (T[3] * T[8] - T[5] * T[6])
            + T[2] * (T[3] * T[7] - T[4] * T[6]))


def _matrix_rows(R, tol) -> tuple[np.ndarray, bool]:
    """Validate (3, 3) / (K, 3, 3) matrices → ((9, K) float64 rows, batched)."""
    a = float_array(R, "R")
    if a.ndim not in (2, 3) or a.shape[-2:] != (3, 3):
        raise ValueError(f"R must have shape (3, 3) or (K, 3, 3), got {a.shape}")
    check_finite(a, "R")
    t = ORTHO_TOL[a.dtype] if tol is None else float(tol)
    T = np.ascontiguousarray(a.reshape(-1, 9).T, dtype=np.float64)
    if T.shape[1]:
        err = _orth_err(T)
        bad = ~(err <= t)
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            where = "" if a.ndim == 2 else f" (R[{k}])"
            raise ValueError(f"R is not orthogonal{where}: max|R R^T - I| = {err[k]:.3g} > tol {t:.3g}")
    return T, a.ndim == 3


def _rows_to_matrix(T: np.ndarray, batched: bool) -> np.ndarray:
    R = np.ascontiguousarray(T.T).reshape(-1, 3, 3)
    return R if batched else R[0]


# ----------------------------------------------------------------------------
# conversions (all vectorised; quaternions are (w, x, y, z))
# ----------------------------------------------------------------------------
def _quat_rows(q) -> tuple[np.ndarray, tuple]:
    """Validate (..., 4) unit quaternions → ((4, K) float64 rows, batch shape)."""
    a = float_array(q, "q")
    if a.ndim < 1 or a.shape[-1] != 4:
        raise ValueError(f"q must have shape (..., 4) as (w, x, y, z), got {a.shape}")
    check_finite(a, "q")
    Q = np.ascontiguousarray(a.reshape(-1, 4).T, dtype=np.float64)
    n2 = (Q * Q).sum(0)
    if Q.shape[1] and np.abs(n2 - 1).max() > 2e-6:
        k = int(np.argmax(np.abs(n2 - 1)))
        raise ValueError(f"q must be unit quaternions (w, x, y, z); |q|^2 = {n2[k]:.6g} at entry {k}")
    return Q / np.sqrt(n2), a.shape[:-1]


def _quat_to_rows(Q: np.ndarray) -> np.ndarray:
    w, x, y, z = Q
    return np.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ])


def _rows_to_quat(T: np.ndarray) -> np.ndarray:
    """(4, K) unit quaternions, w ≥ 0, of proper rotations in (9, K) layout.

    Shepperd's method: of the four ways to read q off the matrix it takes the
    one that divides by the largest of 4w², 4x², 4y², 4z², so every rotation
    is converted to rounding.
    """
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = T
    d = np.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22])
    cand = np.stack([
        np.stack([d[0], m21 - m12, m02 - m20, m10 - m01]),
        np.stack([m21 - m12, d[1], m01 + m10, m02 + m20]),
        np.stack([m02 - m20, m01 + m10, d[2], m12 + m21]),
        np.stack([m10 - m01, m02 + m20, m12 + m21, d[3]]),
    ])  # cand[p] = 4 q_p · q
    p = np.argmax(d, axis=0)
    q = np.take_along_axis(cand, p[None, None, :], 0)[0]
    q = q / np.sqrt((q * q).sum(0))
    return np.where(q[0] < 0, -q, q)


def as_rotation_matrix(R, form: str | None = None, *, tol: float | None = None) -> np.ndarray:
    """Validate a rotation (or a batch of K) in any accepted form; return matrices.

    Parameters
    ----------
    R : (3, 3) / (K, 3, 3) float matrices, (4,) / (K, 4) quaternions
        (w, x, y, z), an ``(axis, angle)`` pair, or ZYZ Euler angles as an
        ``(alpha, beta, gamma)`` tuple or a (K, 3) array.
    form : {"matrix", "quat", "axis_angle", "zyz"}, optional
        How to read ``R``.  Default: "matrix" for (..., 3, 3), "quat" for
        (..., 4); other shapes need ``form``.
    tol : float, optional
        Orthogonality tolerance on max|R Rᵀ − I| (default :data:`ORTHO_TOL`).

    Returns
    -------
    (3, 3) or (K, 3, 3) float64, orthogonal (det = ±1: reflections allowed).

    >>> as_rotation_matrix(np.eye(3)).shape
    (3, 3)
    >>> as_rotation_matrix([1.0, 0.0, 0.0, 0.0]).tolist() == np.eye(3).tolist()
    True
    """
    T, batched, _ = rotation_rows(R, form, tol)
    return _rows_to_matrix(T, batched)


def rotation_rows(R, form, tol):
    """Validate a rotation or a batch in any accepted form into the (9, K) row layout.

    R, form, tol : as for :func:`as_rotation_matrix`.  Returns ``(T, batched,
    angles)``: T (9, K) float64 with T[3r + c] = R[r, c]; ``batched`` False
    for a single rotation (K = 1); ``angles`` the ZYZ angles as three flat
    (K,) float64 arrays when ``form="zyz"`` gave them, else None.
    """
    if form is None:
        if isinstance(R, tuple) and len(R) in (2, 3):
            raise ValueError(f"R: a {len(R)}-tuple is ambiguous; pass form='axis_angle' or form='zyz'")
        shape = np.shape(R)
        if len(shape) >= 2 and shape[-2:] == (3, 3):
            form = "matrix"
        elif len(shape) >= 1 and shape[-1] == 4:
            form = "quat"
        else:
            raise ValueError(f"R must be (..., 3, 3) matrices or (..., 4) quaternions, got shape {shape}; "
                             "for axis-angle or Euler angles pass form='axis_angle' or form='zyz'")
    if form == "matrix":
        T, batched = _matrix_rows(R, tol)
        return T, batched, None
    if form == "quat":
        Q, lead = _quat_rows(R)
        if len(lead) > 1:
            raise ValueError(f"q must have shape (4,) or (K, 4), got {lead + (4,)}")
        return _quat_to_rows(Q), len(lead) == 1, None
    if form == "axis_angle":
        if not (isinstance(R, (tuple, list)) and len(R) == 2):
            raise ValueError("R with form='axis_angle' must be an (axis, angle) pair")
        q = _axis_angle_quat(*R)
        if q.ndim > 2:
            raise ValueError(f"axis and angle must give one rotation or a (K,) batch, got {q.shape[:-1]}")
        return _quat_to_rows(q.reshape(-1, 4).T), q.ndim == 2, None
    if form == "zyz":
        if isinstance(R, (tuple, list)) and len(R) == 3:
            ang = _angles(*R)
        else:
            a = np.asarray(R)
            if a.ndim not in (1, 2) or a.shape[-1] != 3:
                raise ValueError(f"R with form='zyz' must be (alpha, beta, gamma) or (K, 3) angles, got {a.shape}")
            ang = _angles(a[..., 0], a[..., 1], a[..., 2])
        if ang[0].ndim > 1:
            raise ValueError(f"Euler angles must be scalars or (K,) arrays, got shape {ang[0].shape}")
        flat = tuple(np.ascontiguousarray(x.reshape(-1)) for x in ang)
        T = np.ascontiguousarray((rz_matrix(flat[0]) @ ry_matrix(flat[1]) @ rz_matrix(flat[2])).reshape(-1, 9).T)
        return T, ang[0].ndim == 1, flat
    raise ValueError(f"form must be one of 'matrix', 'quat', 'axis_angle', 'zyz', got {form!r}")


def quat_to_matrix(q) -> np.ndarray:
    """Rotation matrices of unit quaternions (w, x, y, z).

    q : (..., 4) float, unit to within 1e-6 (renormalised exactly).
    Returns (..., 3, 3) float64; q and −q give the same matrix.

    >>> quat_to_matrix([np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)]).round(12).tolist()[0]
    [0.0, -1.0, 0.0]
    """
    Q, lead = _quat_rows(q)
    return np.ascontiguousarray(_quat_to_rows(Q).T).reshape(lead + (3, 3))


def matrix_to_quat(R) -> np.ndarray:
    """Unit quaternions (w, x, y, z) with w ≥ 0 of proper rotation matrices.

    R : (3, 3) or (K, 3, 3) → (4,) or (K, 4) float64 (Shepperd's method,
    accurate for every rotation).  A reflection raises ValueError.

    >>> matrix_to_quat(np.eye(3)).tolist()
    [1.0, 0.0, 0.0, 0.0]
    """
    T, batched = _matrix_rows(R, None)
    if np.any(rows_det(T) < 0):
        raise ValueError("R is a reflection (det = -1): it has no quaternion")
    q = np.ascontiguousarray(_rows_to_quat(T).T)
    return q if batched else q[0]


def _axis_angle_quat(axis, angle) -> np.ndarray:
    u = float_array(axis, "axis").astype(np.float64)
    t = float_array(angle, "angle").astype(np.float64)
    if u.ndim < 1 or u.shape[-1] != 3:
        raise ValueError(f"axis must have shape (..., 3), got {u.shape}")
    check_finite(u, "axis")
    check_finite(t, "angle")
    n = np.linalg.norm(u, axis=-1, keepdims=True)
    if np.any(n == 0):
        raise ValueError("axis must be non-zero")
    h = 0.5 * t
    lead = np.broadcast_shapes(h.shape, u.shape[:-1])
    w = np.broadcast_to(np.cos(h), lead)[..., None]
    v = np.broadcast_to(np.sin(h)[..., None] * (u / n), lead + (3,))
    return np.concatenate([w, v], axis=-1)


def axis_angle_to_matrix(axis, angle) -> np.ndarray:
    """Rotation by ``angle`` (radians, right-handed) about ``axis``.

    axis : (..., 3) float, non-zero (its length is ignored); angle : (...)
    float.  Shapes broadcast.  Returns (..., 3, 3) float64.

    >>> axis_angle_to_matrix([0, 0, 1], np.pi / 2).round(12).tolist()[0]
    [0.0, -1.0, 0.0]
    """
    return quat_to_matrix(_axis_angle_quat(axis, angle))


def matrix_to_axis_angle(R):
    """(axis, angle) of proper rotations: (3,)/(K, 3) unit axes, angles in [0, π].

    The axis is ẑ where the angle is 0.

    >>> ax, an = matrix_to_axis_angle(axis_angle_to_matrix([1, 0, 0], 0.5))
    >>> ax.round(12).tolist(), round(float(an), 12)
    ([1.0, 0.0, 0.0], 0.5)
    """
    q = matrix_to_quat(R)
    v = q[..., 1:]
    s = np.linalg.norm(v, axis=-1)
    angle = 2 * np.arctan2(s, q[..., 0])
    safe = np.where(s > 0, s, 1.0)[..., None]
    axis = np.where(s[..., None] > 0, v / safe, np.array([0.0, 0.0, 1.0]))
    return axis, angle


def rz_matrix(t):
    """(…, 3, 3) rotations by t (radians, array) about z."""
    c, s = np.cos(t), np.sin(t)
    o, z = np.ones_like(c), np.zeros_like(c)
    return np.stack([c, -s, z, s, c, z, z, z, o], -1).reshape(c.shape + (3, 3))


def ry_matrix(t):
    """(…, 3, 3) rotations by t (radians, array) about y."""
    c, s = np.cos(t), np.sin(t)
    o, z = np.ones_like(c), np.zeros_like(c)
    return np.stack([c, z, s, z, o, z, -s, z, c], -1).reshape(c.shape + (3, 3))


def rx_matrix(t):
    """(…, 3, 3) rotations by t (radians, array) about x."""
    c, s = np.cos(t), np.sin(t)
    o, z = np.ones_like(c), np.zeros_like(c)
    return np.stack([o, z, z, z, c, -s, z, s, c], -1).reshape(c.shape + (3, 3))


def _angles(*angles):
    out = []
    for name, a in zip(("first", "second", "third"), angles):
        a = float_array(a, f"{name} angle").astype(np.float64)
        check_finite(a, f"{name} angle")
        out.append(a)
    return np.broadcast_arrays(*out)


def euler_zyz_to_matrix(alpha, beta, gamma) -> np.ndarray:
    """R = Rz(α) Ry(β) Rz(γ) (radians; shapes broadcast) → (..., 3, 3) float64.

    >>> R = euler_zyz_to_matrix(0.1, 0.2, 0.3)
    >>> bool(np.allclose(R, euler_zyz_to_matrix(*matrix_to_euler_zyz(R))))
    True
    """
    a, b, g = _angles(alpha, beta, gamma)
    return rz_matrix(a) @ ry_matrix(b) @ rz_matrix(g)


def rows_to_zyz(T: np.ndarray):
    """ZYZ angles (α, β, γ), three (K,) arrays, of proper rotations in (9, K) row layout (see :func:`matrix_to_euler_zyz`)."""
    w, x, y, z = _rows_to_quat(T)
    sigma = np.arctan2(z, w)
    delta = np.arctan2(-x, y)
    beta = 2 * np.arctan2(np.hypot(x, y), np.hypot(w, z))
    return sigma + delta, beta, sigma - delta


def matrix_to_euler_zyz(R):
    """ZYZ angles (α, β, γ) with β ∈ [0, π] of proper rotations R (3, 3) / (K, 3, 3).

    Read from the quaternion q = (cos(β/2) cos σ, −sin(β/2) sin δ,
    sin(β/2) cos δ, cos(β/2) sin σ), σ = (α+γ)/2, δ = (α−γ)/2.  σ and β are
    well conditioned everywhere and δ matters only in proportion to
    sin(β/2), so the angles reproduce R to rounding even at gimbal lock
    (β = 0 gives δ = 0, i.e. α = γ).  A reflection raises ValueError.
    """
    T, batched = _matrix_rows(R, None)
    if np.any(rows_det(T) < 0):
        raise ValueError("R is a reflection (det = -1): it has no Euler angles")
    a, b, g = rows_to_zyz(T)
    return (a, b, g) if batched else (float(a[0]), float(b[0]), float(g[0]))


def yaw_pitch_roll_to_matrix(yaw, pitch, roll) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll) (radians, SH frame; shapes broadcast).

    >>> yaw_pitch_roll_to_matrix(np.pi / 2, 0, 0).round(12).tolist()[1]
    [1.0, 0.0, 0.0]
    """
    a, b, g = _angles(yaw, pitch, roll)
    return rz_matrix(a) @ ry_matrix(b) @ rx_matrix(g)


