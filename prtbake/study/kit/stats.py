"""Small statistics of the studies: medians and spreads, log-log fits, crossings, Pareto fronts."""

from __future__ import annotations

import math
import statistics

import numpy as np

__all__ = ["median", "spread", "loglog_fit", "loglog_interp", "crossing", "pareto_mask", "front_error"]


def median(xs) -> float:
    """The median of repeated measurements, as a float."""
    return float(statistics.median(xs))


def spread(xs) -> float:
    """(max − min) / median of repeated measurements (0 for one)."""
    xs = list(xs)
    if len(xs) < 2:
        return 0.0
    m = statistics.median(xs)
    return float((max(xs) - min(xs)) / m) if m else 0.0


def loglog_fit(x, y) -> tuple[float, float, float]:
    """Least-squares slope of log y on log x: (slope, its standard error, intercept).

    >>> round(loglog_fit([1, 10, 100], [2, 20, 200])[0], 12)
    1.0
    """
    lx = np.log(np.asarray(x, dtype=np.float64))
    ly = np.log(np.asarray(y, dtype=np.float64))
    if len(lx) < 2:
        raise ValueError("loglog_fit needs at least two points")
    A = np.stack([lx, np.ones_like(lx)], axis=1)
    coef = np.linalg.lstsq(A, ly, rcond=None)[0]
    n = len(lx)
    if n > 2:
        resid = ly - A @ coef
        s2 = float(resid @ resid) / (n - 2)
        se = math.sqrt(s2 / float(np.sum((lx - lx.mean()) ** 2)))
    else:
        se = float("nan")
    return float(coef[0]), se, float(coef[1])


def loglog_interp(x, xs, ys) -> float:
    """y at x by linear interpolation of log y against log x along (xs, ys) sorted by xs; NaN outside."""
    xs = np.asarray(xs, dtype=np.float64)
    ys = np.asarray(ys, dtype=np.float64)
    order = np.argsort(xs)
    xs, ys = xs[order], ys[order]
    if not xs[0] <= x <= xs[-1]:
        return float("nan")
    return float(np.exp(np.interp(math.log(x), np.log(xs), np.log(ys))))


def crossing(level: float, xs, ys) -> float:
    """Smallest x at which the piecewise log-log curve (xs ascending, ys) first falls to ``level``.

    NaN when it never does; xs[0] when ys[0] is already at or below it.

    >>> round(crossing(0.25, [16, 64, 256], [1.0, 0.5, 0.125]), 6)
    128.0
    """
    xs = np.asarray(xs, dtype=np.float64)
    ys = np.asarray(ys, dtype=np.float64)
    if ys[0] <= level:
        return float(xs[0])
    for i in range(1, len(xs)):
        if ys[i] <= level:
            l0, l1 = math.log(ys[i - 1]), math.log(ys[i])
            t = (math.log(level) - l0) / (l1 - l0)
            return float(math.exp(math.log(xs[i - 1]) + t * (math.log(xs[i]) - math.log(xs[i - 1]))))
    return float("nan")


def pareto_mask(times, errors) -> np.ndarray:
    """(n,) bool: the points no other point beats in both time and error (ties kept).

    >>> pareto_mask([1, 2, 3, 2], [3, 1, 0.5, 2]).tolist()
    [True, True, True, False]
    """
    t = np.asarray(times, dtype=np.float64)
    e = np.asarray(errors, dtype=np.float64)
    keep = np.ones(len(t), dtype=bool)
    for i in range(len(t)):
        better = (t <= t[i]) & (e <= e[i]) & ((t < t[i]) | (e < e[i]))
        keep[i] = not better.any()
    return keep


def front_error(t: float, times, errors) -> float:
    """Lowest error among points no slower than ``t`` (the step front at t); NaN when none."""
    times = np.asarray(times, dtype=np.float64)
    errors = np.asarray(errors, dtype=np.float64)
    ok = times <= t
    return float(errors[ok].min()) if ok.any() else float("nan")
