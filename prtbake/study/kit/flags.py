"""Parsing and checking of the studies' and benchmarks' command-line flags.

Each raises ValueError with a one-line message naming the flag, which the
command line prints as ``prtbake: error: …``.
"""

from __future__ import annotations

__all__ = ["int_list", "positive_float_list"]


def int_list(text, flag: str) -> list[int]:
    """A comma-separated list of integers ≥ 1, such as ``--counts 16,64,256``.

    >>> int_list("16, 64,", "--counts")
    [16, 64]
    """
    try:
        vals = [int(x) for x in str(text).split(",") if x.strip()]
    except ValueError:
        raise ValueError(f"{flag} must be comma-separated integers, got {text!r}") from None
    if not vals or min(vals) < 1:
        raise ValueError(f"{flag} must list integers >= 1, got {text!r}")
    return vals


def positive_float_list(text, flag: str) -> list[float]:
    """A comma-separated list of positive numbers, such as ``--tols 0.02,0.01``.

    >>> positive_float_list("0.02,1e-3", "--tols")
    [0.02, 0.001]
    """
    try:
        vals = [float(x) for x in str(text).split(",") if x.strip()]
    except ValueError:
        raise ValueError(f"{flag} must be comma-separated numbers, got {text!r}") from None
    if not vals or min(vals) <= 0:
        raise ValueError(f"{flag} must list positive numbers, got {text!r}")
    return vals
