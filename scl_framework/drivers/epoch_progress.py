"""Pre-training's progress: one bar over the epochs, with the last epoch's loss and validation error."""
from __future__ import annotations

import math
import sys

from tqdm.auto import tqdm

from scl_framework.learning.hookspecs import hookimpl


class EpochProgress:
    """One tqdm bar over the epochs of pre-training, with the last epoch's mean loss and
    validation ADE; :attr:`last_loss` is the mean task loss of the last finished epoch."""

    def __init__(self, epochs: int, done: int = 0) -> None:
        self.bar = tqdm(total=epochs, initial=done, desc="pretrain", unit="epoch", file=sys.stderr,
                        mininterval=0)
        self.last_loss = math.nan
        self._losses: list[float] = []

    @hookimpl
    def scl_after_batch(self, losses: dict[str, float]) -> None:
        self._losses.append(losses["task"])

    @hookimpl
    def scl_after_epoch(self) -> None:
        self.last_loss = sum(self._losses) / max(1, len(self._losses))
        self._losses.clear()

    @hookimpl
    def scl_evaluation(self, results) -> None:
        if "val" in results:
            self.bar.set_postfix(loss=f"{self.last_loss:.4f}", val_ade=f"{float(results['val'].ade.mean()):.3f}")

    @hookimpl
    def scl_task_end(self) -> None:  # one task = one epoch
        self.bar.update(1)

    def close(self) -> None:
        self.bar.close()
