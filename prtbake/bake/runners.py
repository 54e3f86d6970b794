"""Runners: where a pass's chunks run, behind one small interface (:class:`Runner`).

:class:`ThreadRunner` runs them on this process's threads, sharing one
scene (the default); :class:`prtbake.distributed.DaskRunner` on a Dask
cluster's worker processes, each building its scene once from plan inputs
scattered to it once.  Both run :func:`prtbake.bake.task.chunk_work` and
nothing else, so the output is bit-identical whichever runs a bake.
:func:`make_runner` picks one (importing Dask only when a scheduler is
given); :func:`run_pass` runs one pass through a runner and a checkpoint.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Protocol

from .task import RESULT_TYPES, PlanInputs, chunk_work
from .threads import run_chunks

__all__ = ["Runner", "ThreadRunner", "make_runner", "run_pass"]


class Runner(Protocol):
    """Runs a pass's chunks somewhere; a context manager (closes what it started)."""

    #: "threads" or "dask" (``meta["timing"]["route"]``)
    route: str
    #: the worker threads it runs chunks on (``meta["timing"]["workers"]``)
    threads: int

    def __enter__(self) -> Runner: ...

    def __exit__(self, *exc) -> bool: ...

    def map(self, name: str, kind: str, ks, per_chunk=None, shared=()) -> Iterator[tuple[int, tuple]]:
        """Yield (k, :func:`~prtbake.bake.task.chunk_work` result) for the chunks ``ks`` of the pass ``name``,
        as they finish; ``per_chunk[k]`` goes to chunk k, ``shared`` to every chunk."""
        ...


class ThreadRunner:
    """Chunks on this process's threads, sharing one scene (the default route)."""

    route = "threads"

    def __init__(self, inputs: PlanInputs, workers: int):
        self.inputs, self.workers = inputs, workers

    @property
    def threads(self) -> int:
        """The worker threads."""
        return self.workers

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def map(self, name: str, kind: str, ks, per_chunk=None, shared=()):
        """Yield (k, result) for the chunks ``ks`` of the pass ``name``, as they finish."""
        fn = lambda k: chunk_work(self.inputs, kind, k, None if per_chunk is None else per_chunk[k],  # noqa: E731
                                  shared)
        return run_chunks(fn, ks, self.workers)


def run_pass(runner: Runner, store, prog, counts, name: str, kind: str, ks, ids_of, per_chunk=None, shared=()):
    """Yield (k, result) for every chunk of one pass: stored ones from the checkpoint, the rest from ``runner``.

    ``store``: a :class:`~prtbake.bake.checkpoint.Checkpoint` or None;
    ``prog``: a :class:`~prtbake.bake.progress.Progress`; ``counts``: a dict
    whose "run" and "resumed" counts are raised; ``ids_of(k)``: chunk k's
    vertex ids (a stored chunk must hold the same).

    Each new result is checkpointed before it is counted, so an interrupt
    (even from the progress callback) never loses a chunk it reported.
    """
    todo = []
    for k in ks:
        r = store.load(name, k, ids_of(k), RESULT_TYPES[kind]) if store is not None else None
        if r is None:
            todo.append(k)
            continue
        counts["resumed"] += 1
        prog.chunk_done(kind, len(r.ids))
        yield k, r
    with contextlib.closing(runner.map(name, kind, todo, per_chunk, shared)) as results:
        for k, r in results:
            if store is not None:
                store.save(name, k, r)
            counts["run"] += 1
            prog.chunk_done(kind, len(r.ids))
            yield k, r


def make_runner(scheduler, inputs: PlanInputs, workers: int, dask_workers=None, log=None) -> Runner:
    """A :class:`ThreadRunner` of ``workers`` threads (``scheduler`` None), or a Dask runner on ``scheduler``."""
    if scheduler is None:
        return ThreadRunner(inputs, workers)
    from ..distributed import DaskRunner  # only here: a threaded bake never imports Dask

    return DaskRunner(scheduler, inputs, n_workers=dask_workers, log=log)
