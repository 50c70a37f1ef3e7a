"""What every simulated environment shares: arguments, options, timing and the frames it emits.

A subclass describes its world (``polygons``, ``occupancy``, ``default_agents``) and its
dynamics (``_simulate``, which yields ids, positions and engine velocities each
``DT``); this base turns them into :class:`Frame` s whose velocities are the
backward differences of the reported positions (the frames.py convention), and
applies the optional :class:`Sensor`. A pedestrian's first frame has no earlier
position, so it carries the engine's velocity.
"""
from __future__ import annotations

from dataclasses import fields
from numbers import Real
from typing import Iterator

import numpy as np

from scl_framework.core.errors import UserError
from scl_framework.core.frame import DT, Frame
from scl_framework.core.maps import OccupancyMap
from scl_framework.sources.simulation.sensor import Sensor

SENSOR_OPTIONS = tuple(f.name for f in fields(Sensor))


class SimulatedEnvironment:
    """Base of the simulated environments: ``Cls(agents=None, seed=0, **options)``."""

    name: str
    default_agents: int
    polygons: list[np.ndarray]  # the solid obstacles and walls, counter-clockwise [k, 2] vertices
    occupancy: OccupancyMap  # rasterised from ``polygons``

    def __init__(self, agents: int | None = None, seed: int = 0, **options: float):
        unknown = sorted(set(options) - set(SENSOR_OPTIONS))
        if unknown:
            raise UserError(f"unknown option(s) {', '.join(unknown)} for environment '{self.name}'; "
                            f"known: {', '.join(SENSOR_OPTIONS)}")
        agents = self.default_agents if agents is None else agents
        if isinstance(agents, bool) or not isinstance(agents, (int, np.integer)) or agents < 1:
            raise UserError(f"agents must be an integer >= 1, got {agents!r}")
        self.agents = int(agents)
        self.seed = int(seed)
        self.sensor = Sensor(**options)

    def _simulate(self, steps: int, rng: np.random.Generator) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """Yield ``steps`` states (ids [n], positions [n, 2], engine velocities [n, 2]), one per DT."""
        raise NotImplementedError

    def frames(self, duration: float) -> Iterator[Frame]:
        """One frame every DT for ``duration`` seconds, starting at t = 0; the same seed, the same stream."""
        if isinstance(duration, bool) or not (isinstance(duration, Real) and np.isfinite(duration) and duration > 0):
            raise UserError(f"duration must be a positive number of seconds, got {duration!r}")
        steps = max(1, round(duration / DT))
        rng = np.random.default_rng(self.seed)
        truth = self._frames(self._simulate(steps, rng))
        return truth if self.sensor.perfect else self.sensor.observe(truth, self.seed)

    def _frames(self, states: Iterator[tuple[np.ndarray, np.ndarray, np.ndarray]]) -> Iterator[Frame]:
        previous_ids, previous_positions = np.zeros(0, np.int64), np.zeros((0, 2))
        for step, (ids, positions, engine_velocities) in enumerate(states):
            if np.array_equal(ids, previous_ids):  # the usual case: the same pedestrians as before
                velocities = (positions - previous_positions) / DT
            else:
                order = np.argsort(previous_ids)
                slot = np.searchsorted(previous_ids, ids, sorter=order).clip(max=max(len(order) - 1, 0))
                known = previous_ids[order][slot] == ids if len(order) else np.zeros(len(ids), bool)
                previous = previous_positions[order][slot] if len(order) else positions
                velocities = np.where(known[:, None], (positions - previous) / DT, engine_velocities)
            yield Frame(round(step * DT, 6), ids, positions, velocities, self.occupancy)
            previous_ids, previous_positions = ids, positions
