"""Progress bars (tqdm) for adaptation: one bar per task, with the running loss.

Bars go to stderr and switch themselves off when stderr is not a terminal.
"""
from __future__ import annotations

from tqdm.auto import tqdm

from scl_framework.learning.hookspecs import hookimpl


class ProgressBars:
    def __init__(self) -> None:
        self._bar = None

    @hookimpl
    def scl_before_task(self, task) -> None:
        if task.steps:
            self._bar = tqdm(total=task.steps, desc=f"task {task.index + 1}/{task.n_tasks} {task.name}",
                             unit="step", leave=False, disable=None)

    @hookimpl
    def scl_after_batch(self, step: int, losses: dict[str, float]) -> None:
        if self._bar is not None:
            self._bar.update(1)
            if step % 10 == 0:
                self._bar.set_postfix(loss=f"{losses['task']:.3f}", penalty=f"{losses['penalty']:.3g}")

    @hookimpl
    def scl_after_task(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None
