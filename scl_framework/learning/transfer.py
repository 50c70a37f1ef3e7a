"""Backward and forward transfer (Lopez-Paz & Ranzato 2017, "Gradient Episodic Memory") on an error matrix.

The paper defines them on an accuracy matrix R (higher is better); on an error
matrix (lower is better) the signs are turned so that they keep their meaning:
positive = the other tasks helped, negative = they hurt. With ``E[i][j]`` the
error on task j after learning task i (T tasks) and ``b[j]`` the error on task
j of the model before any task of the sequence (the pre-trained model; the
paper's b is a random initialisation, which a pre-trained robot never has):

- ``bwt = 1/(T-1) * sum_{j<T} (E[j][j] - E[T][j])``: negative = forgetting (the error on
  earlier tasks rose after learning the later ones); it is minus the mean over earlier tasks of
  each task's mean forgotten error;
- ``fwt = 1/(T-1) * sum_{j>1} (b[j] - E[j-1][j])``: positive = learning the earlier tasks already
  lowered task j's error before task j was seen.

Both are in metres (on the ADE matrix) and 0.0 for a single task, as ``forgotten_*``.
"""
from __future__ import annotations

import math
from typing import Sequence


def backward_transfer(errors: Sequence[Sequence[float]]) -> float:
    """``bwt`` of a square error matrix (see module docstring)."""
    n = len(errors)
    if n < 2:
        return 0.0
    return sum(errors[j][j] - errors[n - 1][j] for j in range(n - 1)) / (n - 1)


def forward_transfer(errors: Sequence[Sequence[float]], before: Sequence[float]) -> float:
    """``fwt`` of a square error matrix and the starting model's errors (see module docstring)."""
    n = len(errors)
    if n < 2:
        return 0.0
    return sum(before[j] - errors[j - 1][j] for j in range(1, n)) / (n - 1)


def transfer(errors: Sequence[Sequence[float]], before: Sequence[float]) -> dict[str, float]:
    """``{"bwt": ..., "fwt": ...}`` for the run result (NaN entries give NaN)."""
    values = {"bwt": backward_transfer(errors), "fwt": forward_transfer(errors, before)}
    return {k: (v if math.isfinite(v) else float("nan")) for k, v in values.items()}
