"""Non-negative least squares in two unknowns, in closed form.

``min ‖A x − b‖₂ subject to x ≥ 0`` for an (m, 2) matrix ``A`` is a convex
problem over the quadrant, so its minimiser is either the unconstrained
least-squares solution (when that is non-negative) or lies on one of the two
edges x₀ = 0 or x₁ = 0, where it is the one-column least-squares solution
clamped at 0.  Trying these three candidates and keeping the feasible one of
least residual is exact: no iteration, no tolerance, and no scipy.

Rank-deficient ``A`` is covered too: the unconstrained minimisers then form a
line (or the whole plane), which either contains a non-negative minimum-norm
solution or meets an edge of the quadrant, where the one-column solution
reaches the same residual; a zero column is given the coefficient 0.
"""

from __future__ import annotations

import numpy as np

__all__ = ["nnls2"]


def nnls2(A, b) -> tuple[np.ndarray, float]:
    """Solve ``argmin_{x ≥ 0} ‖A x − b‖₂`` for two unknowns (the result of ``scipy.optimize.nnls``).

    Parameters
    ----------
    A : (m, 2) float
    b : (m,) float

    Returns
    -------
    x : (2,) float64
        The non-negative minimiser.
    rnorm : float
        ``‖A x − b‖₂``.

    >>> x, r = nnls2([[1.0, 0.0], [0.0, 1.0]], [2.0, -3.0])
    >>> x.tolist(), r
    ([2.0, 0.0], 3.0)
    """
    A = np.asarray(A, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if A.ndim != 2 or A.shape[1] != 2:
        raise ValueError(f"A must be an (m, 2) array, got shape {A.shape}")
    if b.shape != (A.shape[0],):
        raise ValueError(f"b must be an ({A.shape[0]},) array to match A, got shape {b.shape}")
    if not (np.isfinite(A).all() and np.isfinite(b).all()):
        raise ValueError("A and b must be finite")
    x, *_ = np.linalg.lstsq(A, b, rcond=None)
    if (x >= 0).all():  # the unconstrained optimum is feasible, so it is the constrained one
        candidates = [x]
    else:
        candidates = []
        for j in range(2):
            col = A[:, j]
            nn = float(col @ col)
            edge = np.zeros(2)
            edge[j] = max(float(col @ b) / nn, 0.0) if nn > 0 else 0.0
            candidates.append(edge)
    residuals = [float(np.linalg.norm(A @ c - b)) for c in candidates]
    k = int(np.argmin(residuals))
    return candidates[k], residuals[k]
