"""The one frame type: what a tracker (or a simulator) reports at one instant.

A :class:`Frame` is the input of the whole framework. Everything downstream
(aggregation, features, training) sees pedestrians only through frames.

Conventions (shared by simulators, recorded streams and the live API):

- time in seconds, positions in metres (world frame), velocities in m/s;
- the framework's time step is ``DT = 0.2`` s; sources resample to it;
- a velocity is the backward difference ``v_t = (p_t - p_{t-1}) / DT``, so
  positions are exactly the integral of velocities and ADE/FDE computed from
  integrated velocities are errors on real positions;
- ``ids`` are the tracker's integer track ids, unique within one frame;
- ``occupancy`` is the static map of the environment (shared, not copied).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from scl_framework.core.maps import OccupancyMap

DT = 0.2
"""The framework's time step in seconds (5 Hz), as in the paper."""


@dataclass(frozen=True)
class Frame:
    """Tracked pedestrians at one instant.

    Shapes: ``ids`` [n] int64, ``positions`` [n, 2] float64, ``velocities`` [n, 2] float64.
    """

    time: float
    ids: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    occupancy: OccupancyMap | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        ids = np.asarray(self.ids, dtype=np.int64).reshape(-1)
        pos = np.asarray(self.positions, dtype=np.float64).reshape(-1, 2)
        vel = np.asarray(self.velocities, dtype=np.float64).reshape(-1, 2)
        if not (len(ids) == len(pos) == len(vel)):
            raise ValueError(
                f"frame at t={self.time}: {len(ids)} ids, {len(pos)} positions, "
                f"{len(vel)} velocities; they must have the same length"
            )
        object.__setattr__(self, "ids", ids)
        object.__setattr__(self, "positions", pos)
        object.__setattr__(self, "velocities", vel)
        object.__setattr__(self, "time", float(self.time))

    def __len__(self) -> int:
        return len(self.ids)

    @staticmethod
    def empty(time: float, occupancy: OccupancyMap | None = None) -> "Frame":
        return Frame(time, np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros((0, 2)), occupancy)
