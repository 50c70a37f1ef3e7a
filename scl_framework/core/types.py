"""Small immutable records passed to hooks."""
from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class TaskInfo:
    """Which task is being learned: its position in the sequence and its name."""

    index: int
    name: str
    n_tasks: int = 1
    steps: int = 0
    """Optimiser steps planned for this task (0: no training, e.g. a fixed predictor)."""


@dataclass(frozen=True)
class EvalResult:
    """Per-example displacement errors on one validation set (metres)."""

    ade: torch.Tensor
    fde: torch.Tensor

    @property
    def n(self) -> int:
        return int(self.ade.numel())

    def summary(self) -> dict[str, float]:
        return {
            "ade": float(self.ade.mean()), "fde": float(self.fde.mean()),
            "ade_std": float(self.ade.std(unbiased=False)), "fde_std": float(self.fde.std(unbiased=False)),
            "n": self.n,
        }
