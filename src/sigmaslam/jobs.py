"""Independent jobs run in this process, on a local process pool or on a Dask cluster.

The studies (``sigmaslam sim2d``'s chunks, the world × seed jobs of the planar benchmarks) hand a
function and its argument tuples to :func:`run_jobs` and get each result back as it finishes, so
they can write it (a checkpoint, a result folder) before the next one ends. Dask is the optional
``dask`` extra, imported only when asked for.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed

from .errors import ParameterError, require

__all__ = ["run_jobs"]


def run_jobs(func: Callable, args: Sequence[tuple], finished: Callable[[int, object], None],
             workers: int = 1, dask: str | None = None, keys: Sequence[str] | None = None,
             purpose: str = "running the jobs on Dask") -> None:
    """Call ``func(*args[i])`` for every i and ``finished(i, result)`` as each returns (in the order
    they finish).

    ``dask``: ``None``; ``"local"`` (a LocalCluster of ``workers`` processes on the loopback
    interface); or the address of a running ``dask.distributed`` scheduler; ``keys`` name the Dask
    tasks. Without Dask the jobs run in this process when ``workers`` ≤ 1 or there is one job, else
    on a pool of ``min(workers, len(args))`` processes; on an interruption or error the queued jobs
    are cancelled and the workers stopped at once (what finished is already handed over).
    """
    if not args:
        return
    if dask is not None:
        _run_dask(func, args, finished, dask, workers, keys, purpose)
    elif workers <= 1 or len(args) == 1:
        for i, a in enumerate(args):
            finished(i, func(*a))
    else:
        _run_pool(func, args, finished, min(workers, len(args)))


def _exit_with_parent() -> None:
    """Pool worker initializer: end the worker once the parent process is gone (say SIGKILLed);
    otherwise it would wait for work forever."""
    parent = os.getppid()

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, name="sigmaslam-parent-watch", daemon=True).start()


def _run_pool(func: Callable, args: Sequence[tuple], finished, workers: int) -> None:
    pool = ProcessPoolExecutor(max_workers=workers, initializer=_exit_with_parent)
    try:
        futures = {pool.submit(func, *a): i for i, a in enumerate(args)}
        for fut in as_completed(futures):
            finished(futures[fut], fut.result())
    except BaseException:
        processes = list(getattr(pool, "_processes", {}).values())  # not public: stop running jobs
        pool.shutdown(wait=False, cancel_futures=True)
        for proc in processes:
            proc.terminate()
        raise
    pool.shutdown()


def _run_dask(func: Callable, args: Sequence[tuple], finished, address: str, workers: int,
              keys: Sequence[str] | None, purpose: str) -> None:
    distributed = require("dask.distributed", "dask", purpose)
    cluster = None
    if address == "local":
        cluster = distributed.LocalCluster(n_workers=max(1, workers), threads_per_worker=1, processes=True,
                                           host="127.0.0.1", dashboard_address="127.0.0.1:0")
        client = distributed.Client(cluster)
    else:
        try:
            client = distributed.Client(address, timeout="10s")
        except (OSError, TimeoutError) as exc:
            raise ParameterError(f"cannot reach the Dask scheduler at {address}: {exc}") from None
    try:
        futures = {}
        for i, a in enumerate(args):
            named = {} if keys is None else {"key": keys[i]}
            futures[client.submit(func, *a, pure=False, **named)] = i
        for fut in distributed.as_completed(futures):
            result = fut.result()
            fut.release()  # else a worker lost later makes the cluster recompute this finished job
            finished(futures[fut], result)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
