"""Progress of a reproduction, in a terminal and in a log.

Cells run in other processes (or on other machines); they send
``(cell index, steps)`` messages through a queue that the backend drains
into :meth:`GridProgress.advance`, and the backend calls
:meth:`GridProgress.finish` when a cell is done.

Where stderr is a terminal: one overall bar over the cells and one bar per
running cell (tqdm shows elapsed and remaining time). Where it is not (a log
file, a pipe, CI): no bars. In both, one line per finished cell, flushed::

    cell 5/64 done (scl s0 square-obstacle-hall, 41 s); elapsed 3 min 10 s, ~38 min left

The time left is the elapsed time scaled by the work left over the work done,
the work being the cells' optimiser steps (cells, where none trains, or
only cells that train nothing are left).
``disable=True`` shows nothing; ``disable=False`` draws bars even off a
terminal. tqdm is imported only when bars are drawn.
"""
from __future__ import annotations

import sys
import time
from typing import Callable, Sequence, TextIO

from scl_framework.experiments.grid import Cell
from scl_framework.plugins.progress import duration, is_terminal, time_left


class GridProgress:
    """Progress of ``cells``; ``steps[i]`` is the optimiser steps cell i will take (0: no training).

    ``disable``: None: bars on a terminal, else none; True: nothing at all; False: bars anywhere
    (and the lines in every case but True). ``stream``: where it all goes (default: ``sys.stderr``
    at the time of writing); ``clock``: seconds (for tests)."""

    def __init__(self, cells: Sequence[Cell], steps: Sequence[int], disable: bool | None = None,
                 stream: TextIO | None = None, clock: Callable[[], float] = time.monotonic) -> None:
        self.cells, self.steps, self.disable = list(cells), list(steps), disable
        self.stream = stream
        self.clock = clock
        self.bars = is_terminal(self._stream()) if disable is None else not disable
        self.lines = disable is not True
        self.started = self.clock()
        self.finished = 0
        self._advanced = [0] * len(self.cells)
        self._done = [False] * len(self.cells)
        self._last_finish = self.started
        self._cell_started: dict[int, float] = {}
        self._bars: dict = {}
        self._slots: dict[int, int] = {}
        self.overall = None
        if self.bars:
            from tqdm.auto import tqdm

            self.overall = tqdm(total=len(self.cells), desc="reproduction", unit="cell", position=0,
                                file=self._stream(), dynamic_ncols=True)

    def _stream(self) -> TextIO:
        return self.stream if self.stream is not None else sys.stderr

    def _bar(self, index: int):
        if index not in self._bars:
            from tqdm.auto import tqdm

            used = set(self._slots.values())
            slot = next(s for s in range(1, len(self.cells) + 2) if s not in used)
            self._slots[index] = slot
            self._bars[index] = tqdm(total=self.steps[index], desc=self.cells[index].name, unit="step",
                                     position=slot, leave=False, file=self._stream(), dynamic_ncols=True)
        return self._bars[index]

    def advance(self, index: int, steps: int) -> None:
        # a cell started after the last cell that finished before its first message
        self._cell_started.setdefault(index, self._last_finish)
        self._advanced[index] += steps
        if self.bars:
            self._bar(index).update(steps)

    def finish(self, index: int, wall_s: float | None = None) -> None:
        """Cell ``index`` is done (``wall_s``: its own time, if the backend knows it)."""
        now = self.clock()
        bar = self._bars.pop(index, None)
        self._slots.pop(index, None)
        if bar is not None:
            bar.close()
        if self.overall is not None:
            self.overall.update(1)
        self.finished += 1
        self._done[index] = True
        if wall_s is None:
            wall_s = now - self._cell_started.get(index, self._last_finish)
        self._last_finish = now
        if self.lines:
            self.write(self.cell_line(index, wall_s, now))

    def cell_line(self, index: int, wall_s: float, now: float | None = None) -> str:
        """``cell 5/64 done (scl s0 square-obstacle-hall, 41 s); elapsed 3 min 10 s, ~38 min left``."""
        now = self.clock() if now is None else now
        total = float(sum(self.steps))
        done = float(sum(s if finished else min(a, s) for s, a, finished in zip(self.steps, self._advanced,
                                                                                 self._done)))
        if not 0 < done < total:  # nothing trains, or only cells that train nothing are left
            done, total = float(self.finished), float(len(self.cells))
        elapsed = now - self.started
        took = f"{wall_s:.1f} s" if wall_s < 9.95 else duration(wall_s)
        return (f"cell {self.finished}/{len(self.cells)} done ({self.cells[index].run_name}, "
                f"{took}); elapsed {duration(elapsed)}, {time_left(elapsed, done, total)}")

    def write(self, line: str) -> None:
        """``line`` on the stream, flushed at once (above the bars, where there are bars)."""
        stream = self._stream()
        if self.bars:
            from tqdm.auto import tqdm

            tqdm.write(line, file=stream)
        else:
            stream.write(line + "\n")
        stream.flush()

    def close(self) -> None:
        for index in list(self._bars):
            self._bars.pop(index).close()
        if self.overall is not None:
            self.overall.close()
