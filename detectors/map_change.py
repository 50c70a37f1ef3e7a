"""``map-change``: a boundary when the occupancy map differs from the task's first map beyond a threshold.

Cheap and exact when maps are given: the driver compares the map in force with
the one at the task's start (:func:`scl_framework.core.map_change.map_change`,
the Jaccard distance of the occupied cells) and the detector only thresholds it.
"""
from __future__ import annotations

from typing import Any

from scl_framework.learning.boundary import Observation


class MapChange:
    """A task ends at the first window whose map differs from the task's first by more than ``threshold``.

    ``threshold`` is a Jaccard distance of occupied cells (0: the same obstacles, 1: none shared):
    0.1 lets a map be re-drawn with a little noise (a door, a parked trolley) without a boundary.
    """

    def __init__(self, threshold: float = 0.1) -> None:
        if not 0 <= threshold < 1:
            raise ValueError(f"threshold must be in [0, 1), got {threshold}")
        self.threshold = float(threshold)

    def observe(self, observation: Observation) -> bool:
        return observation.map_change > self.threshold

    def reset(self) -> None:
        """Nothing to forget: the driver compares with the new task's first map."""

    def state_dict(self) -> dict[str, Any]:
        return {}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        pass
