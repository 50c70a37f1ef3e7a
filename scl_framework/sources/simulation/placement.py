"""Initial placement of pedestrians without overlap, with a bounded number of tries."""
from __future__ import annotations

from typing import Callable

import numpy as np

from scl_framework.core.errors import UserError


def place(count: int, sample: Callable[[int], np.ndarray], min_distance: float, what: str,
          patience: int = 500, batch: int = 256) -> np.ndarray:
    """``count`` points [count, 2] from ``sample(k) -> [k, 2]``, pairwise at least ``min_distance`` apart.

    Random sequential placement that gives up with a :class:`UserError` after
    ``patience`` rejected candidates in a row (so at most ``count * patience``
    tries) instead of looping forever. ``sample`` returns only points that are
    valid apart from overlap.
    """
    placed = np.empty((count, 2))
    done, rejected = 0, 0
    while done < count and rejected < patience:
        for candidate in sample(batch):
            if done and np.min(np.sum((placed[:done] - candidate) ** 2, axis=1)) < min_distance**2:
                rejected += 1
                if rejected == patience:
                    break
            else:
                placed[done], done, rejected = candidate, done + 1, 0
                if done == count:
                    break
    if done < count:
        raise UserError(f"cannot place {count} pedestrians without overlap in {what}: only {done} fit "
                        f"({patience} tries in a row failed); use fewer agents")
    return placed
