"""``hall-lanes``: two-way flow along a hall; pedestrians enter at both ends every few seconds and leave at the other.

The project's first hall (kept so that results made with it stay reproducible;
``hall`` is the paper's): a hall 9 m wide and 22 m long, open at both ends,
about five pedestrians inside at a time walking at ~1.2 m/s, moved by the
social force model with cooperative evasion (both of two approaching
pedestrians veer to their right). ``agents`` is the mean number inside: the
arrival rate per end is set from it (Little's law, ``agents * speed / (2 * length)``),
and the hall starts with that many. A pedestrian who walks out of an end
disappears; newcomers get new ids.
"""
from __future__ import annotations

from functools import cache
from typing import Iterator

import numpy as np

from scl_framework.core.frame import DT
from scl_framework.sources.simulation.base import SimulatedEnvironment
from scl_framework.sources.simulation.geometry import exposed_edges, rasterise, rectangle
from scl_framework.sources.simulation.placement import place
from scl_framework.sources.simulation.social_force import SocialForce, SocialForceParameters

LENGTH = 22.0
WIDTH = 9.0
WALL = 0.5
RADIUS = 0.25
SPEEDS = (1.0, 1.5)  # preferred speeds, uniform
LANE_GAIN = 0.3  # 1/m: how strongly a pedestrian drifts back to the lane it entered on
ENTRY_CLEARANCE = 0.9  # m: an entrance spot must be this far from everybody
PARAMETERS = SocialForceParameters(cooperation=1.0)


@cache
def geometry() -> tuple[list[np.ndarray], np.ndarray]:
    """The two side walls and the edges pedestrians can touch."""
    polygons = [rectangle(0.0, -WALL, LENGTH, 0.0), rectangle(0.0, WIDTH, LENGTH, WIDTH + WALL)]
    return polygons, exposed_edges(polygons, (0.0, LENGTH, -WALL, WIDTH + WALL))


@cache
def occupancy():
    return rasterise(geometry()[0], (0.0, LENGTH, -WALL, WIDTH + WALL))


class HallLanes(SimulatedEnvironment):
    """The hall with two-way flow (social force, cooperative)."""

    name = "hall-lanes"
    default_agents = 5

    def __init__(self, agents: int | None = None, seed: int = 0, **options: float):
        super().__init__(agents, seed, **options)
        self.polygons = geometry()[0]
        self.occupancy = occupancy()

    @staticmethod
    def desired_velocities(pos: np.ndarray, heading: np.ndarray, lane: np.ndarray, speed: np.ndarray) -> np.ndarray:
        """Along the hall (``heading`` +1 = +x), drifting back to ``lane``, at the preferred speed."""
        direction = heading + 1j * np.minimum(np.maximum(LANE_GAIN * (lane - pos[:, 1]), -0.5), 0.5)
        return (speed / np.abs(direction) * direction).view(np.float64).reshape(-1, 2)

    def _simulate(self, steps: int, rng: np.random.Generator) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        n = self.agents
        pos = place(n, lambda k: rng.uniform((1.0, 0.6), (LENGTH - 1.0, WIDTH - 0.6), (k, 2)),
                    ENTRY_CLEARANCE, "the hall")
        ids = np.arange(n)
        heading = np.where(np.arange(n) % 2 == 0, 1.0, -1.0)
        lane = pos[:, 1].copy()
        speed = rng.uniform(*SPEEDS, n)
        vel = self.desired_velocities(pos, heading, lane, speed)
        next_id = n
        interval = 2.0 * LENGTH / (n * np.mean(SPEEDS))  # per end, from Little's law
        arrival = rng.uniform(0.0, interval, 2)  # next arrival at the x = 0 end and at the x = LENGTH end
        engine = SocialForce(geometry()[1], PARAMETERS)
        for step in range(steps):
            yield ids, pos, vel
            pos, vel = engine.step(pos, vel, self.desired_velocities(pos, heading, lane, speed), np.full(len(ids), RADIUS), DT)
            inside = (pos[:, 0] >= 0.0) & (pos[:, 0] <= LENGTH)
            if not inside.all():
                ids, pos, vel, heading, lane, speed = (a[inside] for a in (ids, pos, vel, heading, lane, speed))
            now = (step + 1) * DT
            for end, (x, direction) in enumerate(((0.3, 1.0), (LENGTH - 0.3, -1.0))):
                if now < arrival[end]:
                    continue
                spots = np.stack([np.full(8, x), rng.uniform(0.6, WIDTH - 0.6, 8)], axis=1)
                clear = np.all(np.linalg.norm(spots[:, None] - pos[None], axis=-1) >= ENTRY_CLEARANCE, axis=1)
                if not clear.any():
                    continue  # the entrance is crowded: try again next frame
                spot = spots[np.argmax(clear)]
                new_speed = rng.uniform(*SPEEDS)
                ids = np.append(ids, next_id)
                pos = np.vstack([pos, spot])
                vel = np.vstack([vel, [direction * new_speed, 0.0]])
                heading, lane, speed = np.append(heading, direction), np.append(lane, spot[1]), np.append(speed, new_speed)
                next_id += 1
                arrival[end] += interval * rng.uniform(0.5, 1.5)
