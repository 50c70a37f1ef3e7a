"""Progress of a reproduction: one overall bar over cells and one bar per running cell.

Cells run in other processes (or on other machines); they send
``(cell index, steps)`` messages through a queue that the backend drains
into :meth:`GridProgress.advance`. tqdm shows elapsed and remaining time;
bars go to stderr and switch themselves off when it is not a terminal.
"""
from __future__ import annotations

from typing import Sequence

from tqdm.auto import tqdm

from scl_framework.experiments.grid import Cell


class GridProgress:
    """Bars for ``cells``; ``steps[i]`` is the optimiser steps cell i will take (0: no training)."""

    def __init__(self, cells: Sequence[Cell], steps: Sequence[int], disable: bool | None = None) -> None:
        self.cells, self.steps, self.disable = list(cells), list(steps), disable
        self.overall = tqdm(total=len(self.cells), desc="reproduction", unit="cell", position=0,
                            disable=disable, dynamic_ncols=True)
        self._bars: dict[int, tqdm] = {}
        self._slots: dict[int, int] = {}

    def _bar(self, index: int) -> tqdm:
        if index not in self._bars:
            used = set(self._slots.values())
            slot = next(s for s in range(1, len(self.cells) + 2) if s not in used)
            self._slots[index] = slot
            self._bars[index] = tqdm(total=self.steps[index], desc=self.cells[index].name, unit="step",
                                     position=slot, leave=False, disable=self.disable, dynamic_ncols=True)
        return self._bars[index]

    def advance(self, index: int, steps: int) -> None:
        self._bar(index).update(steps)

    def finish(self, index: int) -> None:
        bar = self._bars.pop(index, None)
        self._slots.pop(index, None)
        if bar is not None:
            bar.close()
        self.overall.update(1)

    def close(self) -> None:
        for index in list(self._bars):
            self._bars.pop(index).close()
        self.overall.close()
