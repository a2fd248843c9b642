"""Figures drawn by worker processes, started before the filter runs.

Drawing a run's figures costs about as much as importing matplotlib plus ~0.1-0.4 s of CPU per
figure (docs/benchmarks.md, "Fixed cost of a run"); done in the run's own process after the
filter, all of it is added to the run's wall time. A :class:`FigurePool` forks its processes
when it is created — the command line creates it before the filter starts — and each imports
matplotlib at once, while the filter runs; at the end the figures are drawn by the processes in
parallel while the caller writes the other files.

The jobs are module-level drawing functions of :mod:`sigmaslam.pipeline.figures` with picklable
arguments (:class:`~sigmaslam.pipeline.figures.RunFigureData`, arrays), so a job's result is the
same PNG file as drawing it in the caller. The processes ignore Ctrl-C (the caller handles it and
shuts the pool down) and exit on their own when the caller dies.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import threading
from collections.abc import Callable
from concurrent.futures import Future, ProcessPoolExecutor
from pathlib import Path

from .stream import _watch_parent, usable_cpus

__all__ = ["FigurePool"]


def _warm(parent: int) -> None:
    """Worker initializer: ignore Ctrl-C, exit with the parent, import matplotlib now."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True).start()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.figure  # the import is the point: done while the filter runs
    from matplotlib.backends import backend_agg  # noqa: F401


def _started() -> int:
    return os.getpid()


def draw(function: Callable, args: tuple, path: str | os.PathLike[str]) -> str:
    """Draw ``function(*args)`` (a Figure) and save it to ``path``; runs in a pool process."""
    from ..eval.plots import save_figure

    save_figure(function(*args), path)
    return os.fspath(path)


class FigurePool:
    """Processes that draw figures (see the module docstring). Use it as a context manager.

    Args:
        processes: worker processes (default: up to two, one per usable CPU).
    """

    def __init__(self, processes: int | None = None):
        self.processes = max(1, min(2, usable_cpus()) if processes is None else processes)
        methods = multiprocessing.get_all_start_methods()
        context = multiprocessing.get_context("fork" if "fork" in methods else None)
        self._pool = ProcessPoolExecutor(max_workers=self.processes, mp_context=context,
                                         initializer=_warm, initargs=(os.getpid(),))
        for _ in range(self.processes):  # start them now, so their imports overlap the filter
            self._pool.submit(_started)

    def submit(self, function: Callable, args: tuple, path: str | os.PathLike[str]) -> Future:
        """Draw ``function(*args)`` into ``path`` in a pool process; the future gives the path."""
        return self._pool.submit(draw, function, args, Path(path))

    def close(self) -> None:
        """Wait for the submitted figures and stop the processes."""
        self._pool.shutdown(wait=True, cancel_futures=False)

    def __enter__(self) -> FigurePool:
        return self

    def __exit__(self, *exc) -> None:
        if exc[0] is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
        else:
            self.close()
