"""Benchmarks for ``prtbake bench NAME``: one module each, discovered.

Each module defines ``NAME``, ``HELP``, ``add_arguments(parser)`` and
``run(args) -> int``.  A benchmark runs prtbake and its peer (or ceiling) in
the same process, prints both and their ratio, and quotes medians.
"""

import time

__all__ = ["interleaved"]


def interleaved(first, second, repeats: int, *, alternate: bool = False):
    """Per-pair times (two (repeats,) float arrays, seconds) of ``first()`` and ``second()``, run in pairs.

    Both run once untimed first (page faults, thread pools, caches).  Pairing
    makes each ratio compare two runs that saw the same load from other
    processes on the machine (the cores are shared); ``alternate`` swaps the
    order every other pair, so neither always runs on the other's warm cache.
    """
    import numpy as np

    first(), second()
    t1, t2 = [], []
    for r in range(repeats):
        for which in ((0, 1) if not alternate or r % 2 == 0 else (1, 0)):
            fn, acc = (first, t1) if which == 0 else (second, t2)
            t = time.perf_counter()
            fn()
            acc.append(time.perf_counter() - t)
    return np.array(t1), np.array(t2)
