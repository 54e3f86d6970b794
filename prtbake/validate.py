"""Argument validators shared by the library's modules, studies and benchmarks.

Each raises the exception a Python caller expects (TypeError for a wrong
kind of value, ValueError for a wrong value) with a one-line message that
names the argument or the flag, so the command line can print it as
``prtbake: error: …`` unchanged.  The first group checks function
arguments; the second, command-line flags (values argparse has already
converted, and comma-separated lists).
"""

from __future__ import annotations

import numpy as np

__all__ = ["check_int", "check_bands", "float_array", "check_finite", "check_flag", "int_list",
           "positive_float_list"]


def check_int(value, name: str, *, at_least: int = 1) -> int:
    """``value`` as a Python int; it must be an integer (not a bool) ≥ ``at_least``.

    >>> check_int(np.int64(3), "n")
    3
    >>> check_int(0, "n")
    Traceback (most recent call last):
    ValueError: n must be >= 1, got 0
    """
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"{name} must be an integer, got {type(value).__name__}")
    if value < at_least:
        raise ValueError(f"{name} must be >= {at_least}, got {value}")
    return int(value)


def check_bands(n_bands, name: str = "n_bands") -> int:
    """A band count (bands l < n_bands, so ≥ 1) as a Python int.

    >>> check_bands(4)
    4
    >>> check_bands(2.0)
    Traceback (most recent call last):
    TypeError: n_bands must be an integer, got float
    """
    return check_int(n_bands, name, at_least=1)


def float_array(a, name: str) -> np.ndarray:
    """``a`` as a float32 or float64 array: integers become float64, float16 float32; other dtypes raise TypeError.

    >>> float_array([1, 2], "x").dtype
    dtype('float64')
    """
    a = np.asarray(a)
    if a.dtype.kind in "iu":
        return a.astype(np.float64)
    if a.dtype == np.float16:
        return a.astype(np.float32)
    if a.dtype not in (np.float32, np.float64):
        raise TypeError(f"{name} must be a float32 or float64 array, got dtype {a.dtype}")
    return a


def check_finite(a, name: str) -> None:
    """Raise ValueError when the array ``a`` holds a NaN or an infinity."""
    if not np.isfinite(a).all():
        raise ValueError(f"{name} contains NaN or Inf")


# ----------------------------------------------------------------------------
# command-line flags
# ----------------------------------------------------------------------------
def check_flag(value, flag: str, at_least: int = 1):
    """A flag's value (a number argparse has parsed) that must be ≥ ``at_least``; returned unchanged.

    >>> check_flag(3, "--repeats")
    3
    >>> check_flag(0, "--repeats")
    Traceback (most recent call last):
    ValueError: --repeats must be >= 1, got 0
    """
    if value < at_least:
        raise ValueError(f"{flag} must be >= {at_least}, got {value}")
    return value


def _comma_list(text, flag: str, kind, kind_name: str):
    try:
        return [kind(x) for x in str(text).split(",") if x.strip()]
    except ValueError:
        raise ValueError(f"{flag} must be comma-separated {kind_name}, got {text!r}") from None


def int_list(text, flag: str) -> list[int]:
    """A comma-separated list of integers ≥ 1, such as ``--counts 16,64,256``.

    >>> int_list("16, 64,", "--counts")
    [16, 64]
    """
    vals = _comma_list(text, flag, int, "integers")
    if not vals or min(vals) < 1:
        raise ValueError(f"{flag} must list integers >= 1, got {text!r}")
    return vals


def positive_float_list(text, flag: str) -> list[float]:
    """A comma-separated list of positive numbers, such as ``--tols 0.02,0.01``.

    >>> positive_float_list("0.02,1e-3", "--tols")
    [0.02, 0.001]
    """
    vals = _comma_list(text, flag, float, "numbers")
    if not vals or min(vals) <= 0:
        raise ValueError(f"{flag} must list positive numbers, got {text!r}")
    return vals
