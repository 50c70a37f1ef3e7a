"""Progress of adaptation that a person can follow, in a terminal and in a log.

Where stderr is a terminal, one tqdm bar per task (steps, running loss, elapsed and time left).
Where it is not (a log file, a pipe, CI), no bars: their carriage returns would clutter the log.
In both, when a task is over (``scl_task_end``, with its results), one line, flushed::

    task 2/3 obstacle done: 50 steps in 12.3 s, ADE on it 0.41 m; elapsed 25 s, ~12 s left

Elapsed time counts from the start of the run (``scl_run_start``, else the first task); the time
left is the elapsed time scaled by the work left over the work done, the work being optimiser
steps (tasks, where nothing is trained). tqdm is imported only when a bar is drawn.

A caller that draws its own progress (pre-training's epoch bar, a reproduction's grid) configures
the plugins with ``own_progress``: then this plugin stays quiet.
"""
from __future__ import annotations

import sys
import time
from typing import Any, Callable, Mapping, TextIO

from scl_framework.learning.hookspecs import hookimpl


def is_terminal(stream: Any) -> bool:
    """Whether ``stream`` is an interactive terminal (False for files, pipes and closed streams)."""
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError, OSError):
        return False


def duration(seconds: float, coarse: bool = False) -> str:
    """``25 s``, ``3 min 10 s``, ``1 h 02 min``; ``coarse`` (an estimate): whole minutes from 10 min on."""
    seconds = max(0.0, float(seconds))
    if seconds < 59.5:
        return f"{seconds:.0f} s"
    minutes, secs = divmod(round(seconds), 60)
    if minutes >= 60:
        hours, minutes = divmod(minutes, 60)
        return f"{hours} h {minutes:02d} min"
    if coarse and minutes >= 10:
        return f"{round(seconds / 60)} min"
    return f"{minutes} min {secs} s"


def time_left(elapsed: float, done: float, total: float) -> str:
    """``~12 s left``: ``elapsed`` scaled by the work left over the work done."""
    if done <= 0:
        return "time left unknown"
    return f"~{duration(elapsed * max(0.0, total - done) / done, coarse=True)} left"


class ProgressBars:
    """Bars in a terminal, one line per finished task everywhere (see module docstring).

    ``stream``: where they go (default: ``sys.stderr`` at the time of writing); ``bars``: draw bars
    (default: when ``stream`` is a terminal); ``clock``: seconds (for tests)."""

    def __init__(self, stream: TextIO | None = None, bars: bool | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.stream = stream
        self.bars = bars
        self.clock = clock
        self._bar = None
        self._run_started: float | None = None
        self._task_started: float | None = None
        self._steps = 0
        self._done = 0.0
        """Work of the tasks finished in this process (steps; 1 per task that trains nothing)."""
        self.quiet = False
        """The caller draws its own progress (option ``own_progress``): no bars, no lines."""

    def _stream(self) -> TextIO:
        return self.stream if self.stream is not None else sys.stderr

    def _use_bars(self) -> bool:
        return is_terminal(self._stream()) if self.bars is None else self.bars

    @hookimpl
    def scl_configure(self, options: Mapping[str, Any]) -> None:
        self.quiet = bool(options.get("own_progress"))

    @hookimpl
    def scl_run_start(self) -> None:
        self._run_started = self.clock()

    @hookimpl
    def scl_before_task(self, task) -> None:
        if self.quiet:
            return
        now = self.clock()
        if self._run_started is None:
            self._run_started = now
        self._task_started, self._steps = now, 0
        if task.steps and self._use_bars():
            from tqdm.auto import tqdm

            self._bar = tqdm(total=task.steps, desc=f"task {task.index + 1}/{task.n_tasks or '?'} {task.name}",
                             unit="step", leave=False, file=self._stream(), dynamic_ncols=True)

    @hookimpl
    def scl_after_batch(self, step: int, losses: Mapping[str, float]) -> None:
        self._steps += 1
        if self._bar is not None:
            self._bar.update(1)
            if step % 10 == 0:
                self._bar.set_postfix(loss=f"{losses['task']:.3f}", penalty=f"{losses['penalty']:.3g}")

    @hookimpl
    def scl_after_task(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    @hookimpl
    def scl_task_end(self, task, results: Mapping[str, Any]) -> None:
        if self.quiet:
            return
        self.write(self.task_line(task, results))

    def task_line(self, task, results: Mapping[str, Any]) -> str:
        """``task 2/3 obstacle done: 50 steps in 12.3 s, ADE on it 0.41 m; elapsed 25 s, ~12 s left``."""
        now = self.clock()
        started = self._task_started if self._task_started is not None else now
        run_started = self._run_started if self._run_started is not None else started
        took = now - started
        took_text = f"{took:.1f} s" if took < 59.5 else duration(took)
        work = float(task.steps) if task.steps else 1.0
        self._done += work
        total = self._done + work * max(0, task.n_tasks - task.index - 1)
        done_text = f"{self._steps} steps in {took_text}" if task.steps else f"no training, {took_text}"
        line = f"task {task.index + 1}/{task.n_tasks or '?'} {task.name} done: {done_text}"  # 0: not known (task-free)
        own = results.get(task.name) if results else None
        if own is not None:
            line += f", ADE on it {float(own.ade.mean()):.2f} m"
        elapsed = now - run_started
        self._task_started = None
        return f"{line}; elapsed {duration(elapsed)}, {time_left(elapsed, self._done, total)}"

    def write(self, line: str) -> None:
        """``line`` on the stream, flushed at once (above the bars, where there are bars)."""
        stream = self._stream()
        if self._use_bars():
            from tqdm.auto import tqdm

            tqdm.write(line, file=stream)
        else:
            stream.write(line + "\n")
        stream.flush()
