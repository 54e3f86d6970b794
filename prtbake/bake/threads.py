"""Chunks on this process's threads: the pool that the threaded runner and this process's own passes share.

Threads share one :class:`~prtbake.raycast.RayScene` (embreex releases the
GIL: two threads on one scene trace nearly twice the rays of one, more than
two processes with scenes of their own, docs/baking.md), each taking whole
chunks.  The ``samples="auto"`` calibration and the ``n_bands="auto"``
probe run here whatever the bake's route.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor, as_completed

__all__ = ["run_chunks"]


def run_chunks(fn, ks, workers):
    """Run ``fn(k)`` for every chunk k of ``ks`` on ``workers`` threads, yielding (k, result) as they finish."""
    ks = list(ks)
    if workers <= 1 or len(ks) <= 1:
        for k in ks:
            yield k, fn(k)
        return
    with ThreadPoolExecutor(max_workers=min(workers, len(ks))) as pool:
        futures = {pool.submit(fn, k): k for k in ks}
        try:
            for f in as_completed(futures):
                yield futures[f], f.result()
        except BaseException:
            for f in futures:
                f.cancel()
            raise


