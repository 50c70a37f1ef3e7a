"""A tiny synthetic stream: pedestrians walking on circles in an empty square.

Not one of the paper's environments: a dependency-free source for smoke tests
and examples. Each pedestrian walks at a constant speed along a circle of its
own (random centre, radius and direction), so constant velocity is not exact
and a learned model has something to learn.
"""
from __future__ import annotations

from typing import Iterator

import numpy as np

from scl_framework.core.frame import DT, Frame
from scl_framework.core.maps import OccupancyMap


class SyntheticCrossing:
    """``agents`` pedestrians on circles of radius ``speed / turn_rate`` in a 30 m square."""

    name = "synthetic"

    def __init__(self, agents: int | None = None, seed: int = 0, speed: float = 1.3,
                 turn_rate: float = 0.3, size: float = 30.0) -> None:
        agents = 6 if agents is None else int(agents)
        if agents < 1:
            raise ValueError(f"agents must be at least 1, got {agents}")
        rng = np.random.default_rng(seed)
        self.agents = agents
        self.occupancy = OccupancyMap.empty(size, size, resolution=0.1)
        self._omega = rng.uniform(0.5, 1.5, agents) * turn_rate * rng.choice([-1.0, 1.0], agents)
        self._radius = rng.uniform(0.8, 1.2, agents) * speed / np.abs(self._omega)
        self._centre = rng.uniform(0.3 * size, 0.7 * size, (agents, 2))
        self._phase = rng.uniform(0, 2 * np.pi, agents)

    def _positions(self, t: float) -> np.ndarray:
        angle = self._phase + self._omega * t
        return self._centre + self._radius[:, None] * np.stack([np.cos(angle), np.sin(angle)], 1)

    def frames(self, duration: float) -> Iterator[Frame]:
        ids = np.arange(self.agents)
        previous = self._positions(-DT)
        for k in range(int(round(duration / DT))):
            positions = self._positions(k * DT)
            yield Frame(k * DT, ids, positions, (positions - previous) / DT, self.occupancy)
            previous = positions
