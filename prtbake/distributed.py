"""The baker's chunks on a Dask cluster (``bake(..., scheduler=...)``, ``prtbake bake --scheduler``).

The only module that imports dask / distributed, and only when a bake is
given a scheduler (the optional ``distributed`` extra:
``pip install 'prtbake[distributed]'``).  It is a runner for
:mod:`prtbake.bake` (a :class:`prtbake.bake.runners.Runner`): the workers run
the same chunk task as the threads, :func:`prtbake.bake.task.worker_chunk`,
so the result is bit-identical to the threaded bake whatever the number of
workers or the order in which chunks finish.  The baker imports this module
only when a bake is given a scheduler.

What travels
------------
* **Once per bake, to every worker** (``Client.scatter(broadcast=True)``):
  the plan inputs, :class:`prtbake.bake.task.PlanInputs` — the mesh (positions,
  faces, normals, albedo, vertex map), the settings and the unique-vertex
  map.  A worker builds its Embree scene and direction set from them on its
  first chunk and keeps them with the scattered object for the rest of the
  bake (no rebuild per chunk); a restarted worker fetches the inputs from a
  peer and builds again.
* **Per chunk, to the worker**: the pass kind and chunk index (and, for pass 2
  of ``samples="auto"``, the chunk's pilot sums and its per-vertex batch
  counts).
* **Per bounce, to every worker**: the previous bounce's (v, C·c) float32
  transfer and the per-vertex batch counts, scattered once for the pass.
* **Per chunk, back**: only the chunk's rows — vertex ids, the (K, c) or
  (K, C·c) transfer rows, samples per vertex and timings.

Lost workers cost only their chunks: the scheduler re-runs them elsewhere
(a Nanny restarts the process).  Each chunk's randomness comes from the
seed and the chunk index alone, so a re-run gives the same bytes.
"""

from __future__ import annotations

import asyncio
import os
import uuid
from concurrent.futures import CancelledError

from .bake.task import worker_chunk
from .errors import PrtbakeError

__all__ = ["CONNECT_TIMEOUT", "DaskRunner"]

#: seconds to wait for a scheduler to answer, and for it to have a worker
CONNECT_TIMEOUT = 10.0


def _import():
    try:
        from dask import distributed
    except ImportError as e:  # pragma: no cover - the test extra installs it
        raise PrtbakeError(f"--scheduler needs dask.distributed ({e}): pip install 'prtbake[distributed]'") from None
    return distributed


def _probe(address: str, timeout: float) -> None:
    """Open and close one comm to ``address`` (on a private event loop in a thread); raise what failed."""
    import asyncio
    import threading

    from distributed.comm import connect

    async def go():
        comm = await connect(address, timeout=timeout)
        await comm.close()

    box = {}

    def run():
        try:
            asyncio.run(go())
        except BaseException as e:  # noqa: BLE001 - handed to the caller
            box["e"] = e

    t = threading.Thread(target=run, name="prtbake-dask-probe", daemon=True)
    t.start()
    t.join(timeout + 5.0)
    if t.is_alive():
        raise TimeoutError(f"no answer in {timeout:g} s")
    if "e" in box:
        raise box["e"]


def _environment() -> dict:
    """What a chunk's bytes depend on beyond its inputs: prtbake's code and the numeric libraries.

    The code is every prtbake module the bake's chunk work can import
    (:func:`prtbake.codehash.code_digests`), each by its SHA-256.
    """
    from importlib import metadata

    from . import __version__
    from .codehash import code_digests

    libs = {}
    for name in ("numpy", "embreex"):
        try:
            libs[name] = metadata.version(name)
        except metadata.PackageNotFoundError:  # pragma: no cover - both are dependencies
            libs[name] = None
    return {"prtbake": __version__, "code": code_digests("prtbake.bake"), **libs}


def _check_workers(client, log) -> None:
    """Refuse workers that run other prtbake code; note other numpy / embreex versions."""
    from .codehash import first_difference

    here = _environment()
    try:
        there = client.run(_environment)
    except Exception as e:  # noqa: BLE001 - a worker without prtbake fails to unpickle the function
        raise PrtbakeError(f"the Dask workers cannot run prtbake ({type(e).__name__}: "
                           f"{str(e).splitlines()[0] if str(e) else 'no detail'}): install the same prtbake "
                           f"on every worker") from None
    for addr, env in sorted(there.items()):
        diff = first_difference(here["code"], env.get("code") or {})
        what = (f"prtbake {env.get('prtbake')} there, {here['prtbake']} here" if env.get("prtbake") != here["prtbake"]
                else None if diff is None
                else f"{diff[0]} sha256 {(diff[1] or 'absent')[:16]} there, {(diff[2] or 'absent')[:16]} here")
        if what:
            raise PrtbakeError(f"Dask worker {addr} runs other prtbake code ({what}): its chunks would not match; "
                               f"install the same prtbake")
        diff = [f"{k} {env.get(k)} there, {here[k]} here" for k in ("numpy", "embreex") if env.get(k) != here[k]]
        if diff and log is not None:
            log(f"note: Dask worker {addr} has {', '.join(diff)}: the bytes may differ from a bake here")


class DaskRunner:
    """Runs a bake's chunk passes on a Dask cluster; a context manager (closes what it started).

    Parameters
    ----------
    scheduler : str or distributed.Client
        ``"tcp://HOST:PORT"`` (any address ``distributed.Client`` takes),
        ``"local"`` (a LocalCluster of ``n_workers`` single-threaded worker
        processes on 127.0.0.1, closed on exit), or a connected Client
        (left open).
    inputs : prtbake.bake.task.PlanInputs
        Scattered to every worker once.
    n_workers : int, optional
        Processes for ``"local"`` (default: all cores).
    log : callable, optional
        Receives one-line notes.
    """

    route = "dask"

    def __init__(self, scheduler, inputs, n_workers=None, log=None):
        dd = _import()
        self._dd = dd
        self._cluster = None
        self._own_client = False
        self._futures = set()
        self._token = uuid.uuid4().hex[:12]
        if isinstance(scheduler, dd.Client):
            self.client = scheduler
            where = f"the Dask scheduler at {scheduler.scheduler.address}"
        elif scheduler == "local":
            n = n_workers or (os.cpu_count() or 1)
            try:
                self._cluster = dd.LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                                                dashboard_address=":0")
                self.client = dd.Client(self._cluster, set_as_default=False)
            except BaseException:
                self._close()
                raise
            self._own_client = True
            where = f"a local Dask cluster of {n} worker processes"
        elif isinstance(scheduler, str):
            if not scheduler.strip():
                raise PrtbakeError("--scheduler must be 'local' or a Dask scheduler address (tcp://HOST:PORT), got ''")
            try:
                # a failed Client() lingers and spends 2 x its timeout closing itself: probe first
                _probe(scheduler, CONNECT_TIMEOUT)
                self.client = dd.Client(scheduler, timeout=CONNECT_TIMEOUT, set_as_default=False)
            except Exception as e:  # noqa: BLE001 - anything from the far end: one line naming the address
                detail = str(e).strip().splitlines()[0][:120] if str(e).strip() else "no detail"
                raise PrtbakeError(f"--scheduler {scheduler}: cannot reach a Dask scheduler there "
                                   f"({type(e).__name__}: {detail})") from None
            self._own_client = True
            where = f"the Dask scheduler at {scheduler}"
        else:
            raise TypeError(f"scheduler (--scheduler) must be an address string, 'local' or a distributed.Client, "
                            f"got {type(scheduler).__name__}")
        try:
            try:
                self.client.wait_for_workers(1, timeout=CONNECT_TIMEOUT)
            except (TimeoutError, OSError) as e:
                raise PrtbakeError(f"{where} has no workers (waited {CONNECT_TIMEOUT:g} s: "
                                   f"{type(e).__name__})") from None
            _check_workers(self.client, log)
            self.threads = int(sum(self.client.nthreads().values()))
            self._inputs = self.client.scatter([inputs.for_workers()], broadcast=True, hash=False)[0]
        except BaseException:
            self._close()
            raise
        if log is not None:
            log(f"baking on {where} ({self.threads} worker threads)")

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self._close()
        return False

    def _close(self):
        client = getattr(self, "client", None)
        if client is not None and self._futures:
            try:
                client.cancel(list(self._futures))
            except Exception:  # noqa: BLE001 - closing: the cluster may already be gone
                pass
        self._futures.clear()
        inputs = getattr(self, "_inputs", None)
        if inputs is not None:
            inputs.release()
            self._inputs = None
        if client is not None and self._own_client:
            client.close()
            self._own_client = False
        if self._cluster is not None:
            self._cluster.close()
            self._cluster = None

    def _scatter(self, a):
        return self.client.scatter([a], broadcast=True, hash=False)[0]

    def map(self, name: str, kind: str, ks, per_chunk=None, shared=()):
        """Yield (k, result) for the chunks ``ks`` of the pass ``name`` as they finish on the cluster.

        ``shared`` arrays are scattered to every worker once for the pass.
        """
        dd = self._dd
        ks = list(ks)
        if not ks:
            return
        shared_f = [self._scatter(a) for a in shared]
        by_key = {}
        try:
            for k in ks:
                f = self.client.submit(worker_chunk, self._inputs, kind, k,
                                       None if per_chunk is None else per_chunk[k], *shared_f,
                                       key=f"prtbake-{name}-{k}-{self._token}", pure=False)
                by_key[f.key] = k
                self._futures.add(f)
            for f in dd.as_completed(list(self._futures), loop=self.client.loop):
                k = by_key[f.key]
                try:
                    r = f.result()
                except dd.KilledWorker as e:
                    raise PrtbakeError(f"chunk {k} of the {name} pass killed the Dask workers that ran it "
                                       f"({e}); see the workers' logs") from None
                except (CancelledError, asyncio.CancelledError, OSError) as e:  # the cluster went away
                    raise PrtbakeError(f"lost the Dask cluster during the {name} pass (chunk {k}: "
                                       f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else 'no detail'})"
                                       ) from None
                self._futures.discard(f)
                f.release()
                yield k, r
        finally:
            try:
                if self._futures:
                    self.client.cancel(list(self._futures))
                for f in shared_f:
                    f.release()
            except Exception:  # noqa: BLE001 - cleaning up after a failure: keep the failure's message
                pass
            self._futures.clear()
