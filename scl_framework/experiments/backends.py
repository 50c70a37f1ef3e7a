"""Where the cells run: ``local`` (a process pool on this machine) or ``ray`` (Ray tasks).

Both call :func:`~scl_framework.experiments.cell.run_cell` with the same cell
and spec, and each cell sets its own torch thread count, seeds and data, so
the backends give identical results. ``local`` with one worker runs the cells
in this process (no pool start-up). A pool uses ``spawn`` (forking a process
that already ran torch can deadlock in OpenMP); with 2 cores, 2 workers of 1
thread each keep both cores busy without oversubscription. (A script that calls
the pool needs the usual ``if __name__ == "__main__":`` guard of ``spawn``.)

Every worker process flushes subnormal floats to zero for good
(:func:`~scl_framework.core.numerics.flush_subnormals`): a pool worker when it
starts, a Ray worker before each cell. Cells run inline (one worker) share the
caller's process, which only the cell's own computation flushes (``run_sequence``).
"""
from __future__ import annotations

import queue as queue_module
from typing import Any, Callable, Sequence

from scl_framework.core.errors import UserError
from scl_framework.core.numerics import flush_subnormals
from scl_framework.experiments import BACKENDS
from scl_framework.experiments.cell import CellResult, CellSpec, run_cell
from scl_framework.experiments.grid import Cell
from scl_framework.experiments.progress import GridProgress

OnResult = Callable[[CellResult], None]


def run_cells(cells: Sequence[Cell], spec: CellSpec, progress: GridProgress, backend: str = "local",
              workers: int = 1, address: str | None = None, on_result: OnResult | None = None
              ) -> list[CellResult]:
    """Every cell's result, in the order of ``cells``; ``on_result`` sees each as soon as it finishes."""
    on_result = on_result or (lambda result: None)
    if backend == "local":
        return _run_local(cells, spec, progress, workers, on_result)
    if backend == "ray":
        return _run_ray(cells, spec, progress, workers, address, on_result)
    raise UserError(f"unknown backend '{backend}'; known: {', '.join(BACKENDS)}")


def _drain(queue: Any, progress: GridProgress) -> None:
    while True:
        try:
            index, steps = queue.get_nowait()
        except queue_module.Empty:
            return
        progress.advance(index, steps)


def _run_local(cells: Sequence[Cell], spec: CellSpec, progress: GridProgress, workers: int,
               on_result: OnResult) -> list[CellResult]:
    if workers <= 1:
        inline = _InlineQueue(progress)
        results = []
        for index, cell in enumerate(cells):
            results.append(run_cell(cell, spec, index, inline))
            on_result(results[-1])
            progress.finish(index)
        return results

    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    context = multiprocessing.get_context("spawn")
    results: list[CellResult | None] = [None] * len(cells)
    with context.Manager() as manager, ProcessPoolExecutor(workers, mp_context=context,
                                                                       initializer=flush_subnormals) as pool:
        queue = manager.Queue()
        futures = {pool.submit(run_cell, cell, spec, index, queue): index for index, cell in enumerate(cells)}
        pending = set(futures)
        while pending:
            done, pending = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
            _drain(queue, progress)
            for future in done:
                results[futures[future]] = future.result()
                on_result(future.result())
                progress.finish(futures[future])
    return results  # type: ignore[return-value]


def _run_ray(cells: Sequence[Cell], spec: CellSpec, progress: GridProgress, workers: int,
             address: str | None, on_result: OnResult) -> list[CellResult]:
    try:
        import ray
        from ray.util.queue import Queue
    except ImportError:
        raise UserError("the ray backend needs Ray: pip install 'scl-framework[ray]'") from None
    started_here = not ray.is_initialized()
    if started_here:
        ray.init(address=address, **({} if address else {"num_cpus": max(1, workers) * spec.threads}),
                 log_to_driver=False, include_dashboard=False)
    try:
        queue = Queue()
        remote = ray.remote(num_cpus=spec.threads)(_flushed_cell)
        refs = {remote.remote(cell, spec, index, queue): index for index, cell in enumerate(cells)}
        results: list[CellResult | None] = [None] * len(cells)
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=1, timeout=0.5)
            _drain(queue, progress)
            for ref in done:
                results[refs[ref]] = ray.get(ref)
                on_result(results[refs[ref]])
                progress.finish(refs[ref])
        queue.shutdown()
        return results  # type: ignore[return-value]
    finally:
        if started_here:
            ray.shutdown()


def _flushed_cell(cell: Cell, spec: CellSpec, index: int, queue: Any) -> CellResult:
    """:func:`run_cell` in a Ray worker process, which computes nothing else: subnormals flushed for good."""
    flush_subnormals()
    return run_cell(cell, spec, index, queue)


class _InlineQueue:
    """The queue interface, for cells run in this process: messages go straight to the bars."""

    def __init__(self, progress: GridProgress) -> None:
        self.put: Callable[[tuple[int, int]], None] = lambda message: progress.advance(*message)
