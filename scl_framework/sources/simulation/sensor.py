"""Sensor realism: what an imperfect tracker would report of a simulated crowd.

Applied to any stream of frames (one implementation for every environment,
and ``scl simulate`` applies it to plugin environments too):
Gaussian detection noise on positions and on velocities, and tracks that are
lost (the pedestrian misses one frame) and re-acquired under a new id, at
``loss_rate`` losses per track per second. Noisy velocities are the clean
backward differences plus their own noise, as a filtering tracker reports
them, so with noise on they are no longer the difference of the noisy positions.
"""
from __future__ import annotations

from dataclasses import dataclass
from numbers import Real
from typing import Iterable, Iterator

import numpy as np

from scl_framework.core.errors import UserError
from scl_framework.core.frame import DT, Frame


@dataclass(frozen=True)
class Sensor:
    """Noise standard deviations (m, m/s) and track losses per second; all zero = a perfect tracker."""

    position_noise: float = 0.0
    velocity_noise: float = 0.0
    loss_rate: float = 0.0

    def __post_init__(self) -> None:
        for name in ("position_noise", "velocity_noise", "loss_rate"):
            value = getattr(self, name)
            if isinstance(value, bool) or not (isinstance(value, Real) and np.isfinite(value) and value >= 0):
                raise UserError(f"{name} must be a number >= 0, got {value!r}")

    @property
    def perfect(self) -> bool:
        return self.position_noise == self.velocity_noise == self.loss_rate == 0

    def observe(self, frames: Iterable[Frame], seed: int) -> Iterator[Frame]:
        """The frames as this sensor reports them (ids renumbered from 0 in order of acquisition).

        The noise comes from its own generator, seeded by ``seed``, so that the same
        stream and seed give the same observations whichever source the frames come from.
        """
        rng = np.random.default_rng([seed, 1])
        loss_probability = 1.0 - np.exp(-self.loss_rate * DT)
        reported = np.full(0, -1, dtype=np.int64)  # true id -> reported id, -1 = not tracked now
        next_id = 0
        for frame in frames:
            ids = frame.ids
            if len(ids) and ids.max() >= len(reported):
                reported = np.concatenate([reported, np.full(ids.max() + 1 - len(reported), -1)])
            new = reported[ids] < 0
            reported[ids[new]] = next_id + np.arange(new.sum())
            next_id += int(new.sum())
            current = reported[ids]
            lost = rng.random(len(ids)) < loss_probability
            reported[ids[lost]] = -1  # re-acquired under a new id when seen again
            seen = ~lost
            yield Frame(
                frame.time,
                current[seen],
                frame.positions[seen] + rng.normal(0.0, self.position_noise, (seen.sum(), 2)),
                frame.velocities[seen] + rng.normal(0.0, self.velocity_noise, (seen.sum(), 2)),
                frame.occupancy,
            )
