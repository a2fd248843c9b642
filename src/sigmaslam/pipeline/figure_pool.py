"""Figures drawn by worker processes, started before the filter runs.

Drawing a run's figures costs the import of matplotlib (about 0.65 s of CPU) plus 0.1-0.4 s of
CPU per figure (docs/benchmarks.md, "Fixed cost of a run"); done in the run's own process after
the filter, all of it adds to the run's wall time. A :class:`FigurePool` forks one process when it
is created — the command line creates it before the filter starts — which imports matplotlib at
once, while the filter runs. Each batch of figures (:meth:`FigurePool.start`) is then drawn by up
to ``processes`` children forked from that warm process (so matplotlib is imported once, not
once per process), in parallel, while the caller writes its other files; :meth:`Batch.wait`
returns when every file is written.

The jobs are module-level drawing functions of :mod:`sigmaslam.pipeline.figures` with picklable
arguments (:class:`~sigmaslam.pipeline.figures.RunFigureData`, arrays), so a job's file is the
same PNG as drawing it in the caller. The processes ignore Ctrl-C (the caller handles it) and end
when the caller dies. Where processes cannot be forked, :class:`FigurePool` is not available
(:func:`figure_pool_or_none` gives ``None`` and the caller draws in process).
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import threading
import traceback
from collections.abc import Callable, Sequence
from pathlib import Path

from .stream import _watch_parent, usable_cpus

__all__ = ["Batch", "FigurePool", "figure_pool_or_none"]

#: one figure job: drawing function, its arguments, the file to write
Job = tuple[Callable, tuple, Path]


def _draw_share(jobs: Sequence[Job]) -> None:
    from ..eval.plots import save_figure

    for function, args, path in jobs:
        save_figure(function(*args), path)


def balanced_shares(jobs: Sequence[Job], processes: int) -> list[list[Job]]:
    """``jobs`` split over up to ``processes`` children so that they finish together: longest first,
    each to the least loaded child, by the drawing function's ``relative_cost`` (default 1; set where
    a figure is known to cost more, e.g. Fig. 3's four panels). Each share keeps the jobs' order."""
    load = [0.0] * min(processes, len(jobs))
    out: list[list[int]] = [[] for _ in load]
    by_cost = sorted(range(len(jobs)), key=lambda i: -getattr(jobs[i][0], "relative_cost", 1.0))
    for i in by_cost:
        k = load.index(min(load))
        out[k].append(i)
        load[k] += getattr(jobs[i][0], "relative_cost", 1.0)
    return [[jobs[i] for i in sorted(share)] for share in out]


def _run_batch(jobs: list[Job], processes: int) -> list[str]:
    """Draw ``jobs`` in up to ``processes`` forked children; the error texts of failed children."""
    shares = balanced_shares(jobs, processes)
    children = []
    for share in shares:
        r, w = os.pipe()
        pid = os.fork()
        if pid == 0:  # the child: draw, report an error through the pipe, exit without cleanup
            os.close(r)
            code = 0
            try:
                _draw_share(share)
            except BaseException:
                os.write(w, traceback.format_exc().encode()[-4000:])
                code = 1
            os._exit(code)
        os.close(w)
        children.append((pid, r))
    errors = []
    for pid, r in children:
        with os.fdopen(r, "rb") as fh:
            text = fh.read().decode(errors="replace")
        _, status = os.waitpid(pid, 0)
        if status != 0:
            errors.append(text or f"figure process ended with status {status}")
    return errors


def _serve(conn, parent: int, processes: int) -> None:
    """The warm process: import matplotlib, then draw each batch received, reply with its errors."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True).start()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.figure  # the import is the point: done while the filter runs
    from matplotlib.backends import backend_agg  # noqa: F401

    from . import figures  # noqa: F401  (and the drawing code)

    while True:
        try:
            batch = conn.recv()
        except EOFError:
            return
        if batch is None:  # the caller's close, after its batches were answered: exit without
            os._exit(0)    # interpreter teardown (nothing here needs it; it costs ~0.1 s)
        try:
            conn.send(_run_batch(batch, processes))
        except BaseException:
            conn.send([traceback.format_exc()])


class Batch:
    """Figures being drawn by a :class:`FigurePool`; :meth:`wait` until their files exist."""

    def __init__(self, pool: FigurePool, number: int):
        self._pool, self.number = pool, number

    def wait(self) -> None:
        """Return when every figure of the batch is written; raise if one could not be drawn."""
        errors = self._pool._reply(self.number)
        if errors:
            raise RuntimeError("drawing a figure failed:\n" + errors[0])


class FigurePool:
    """The warm figure process and its drawing children (see the module docstring); use it as a
    context manager.

    Args:
        processes: children drawing one batch in parallel (default: up to two, one per CPU).
    """

    def __init__(self, processes: int | None = None):
        self.processes = max(1, min(2, usable_cpus()) if processes is None else processes)
        context = multiprocessing.get_context("fork")
        self._conn, child = context.Pipe()
        self._proc = context.Process(target=_serve, args=(child, os.getpid(), self.processes),
                                     name="sigmaslam-figures", daemon=True)
        self._proc.start()
        child.close()
        self._sent = 0
        self._replies: dict[int, list[str]] = {}
        self._received = 0

    def start(self, jobs: Sequence[tuple[Callable, tuple, str | os.PathLike[str]]]) -> Batch:
        """Start drawing ``(function, args, path)`` jobs; returns the batch to wait for."""
        self._conn.send([(fn, args, Path(path)) for fn, args, path in jobs])
        self._sent += 1
        return Batch(self, self._sent)

    def _reply(self, number: int) -> list[str]:
        while number not in self._replies:
            try:
                reply = self._conn.recv()
            except EOFError:
                raise RuntimeError("the figure process ended before drawing its figures") from None
            self._received += 1
            self._replies[self._received] = reply
        return self._replies.pop(number)

    def close(self) -> None:
        """Stop the warm process (after the batches sent so far are drawn)."""
        if self._proc.is_alive():
            try:
                self._conn.send(None)
            except OSError:
                pass
            self._proc.join(timeout=30)
        if self._proc.is_alive():
            self._proc.terminate()
        self._conn.close()

    def __enter__(self) -> FigurePool:
        return self

    def __exit__(self, *exc) -> None:
        if exc[0] is not None and self._proc.is_alive():
            self._proc.terminate()
        self.close()


def figure_pool_or_none(processes: int | None = None) -> FigurePool | None:
    """A :class:`FigurePool`, or ``None`` where processes cannot be forked (draw in process)."""
    if "fork" not in multiprocessing.get_all_start_methods():
        return None
    return FigurePool(processes)
