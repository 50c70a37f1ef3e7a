"""``hall``: the paper's hall: two spawn points 18 m apart send a pedestrian towards each other every 5 s.

As in the paper's data: a hallway 9 m wide with a spawn point near each end,
18 m apart on its axis. Every ``interval`` seconds one pedestrian appears at
each of them at once (5 s with the default five pedestrians; ``agents`` scales
the rate, by Little's law) and walks towards the other spawn point, leaving the
scene ``LEAVE`` metres before reaching it. Spawns scatter a little across the
axis, so the two flows share a band about 2.5 m wide and pedestrians swerve to
pass each other (social force with cooperative evasion: both veer to their
right). The run starts with ``agents`` pedestrians already on their way.
"""
from __future__ import annotations

from typing import Iterator

import numpy as np

from scl_framework.core.frame import DT
from scl_framework.environments.hall_lanes import LENGTH, WIDTH, geometry, occupancy  # the same hallway
from scl_framework.sources.simulation.base import SimulatedEnvironment
from scl_framework.sources.simulation.placement import place
from scl_framework.sources.simulation.social_force import SocialForce, SocialForceParameters

AXIS = WIDTH / 2
SPAWN_X = (2.0, 20.0)  # the two spawn points on the axis, 18 m apart
SPAWN_SPREAD = 0.6  # m: a spawn lands uniformly within this distance of the axis
LEAVE = 3.0  # m: a pedestrian leaves this far before the other spawn point
RADIUS = 0.25
SPEED, SPEED_STD, SPEED_RANGE = 1.37, 0.28, (0.6, 2.1)  # preferred speeds: a clipped normal
INTERVAL = 5.0  # s between spawns at each point with the default five pedestrians
ENTRY_CLEARANCE = 0.7  # m: a spawn waits until its spot is this far from everybody
START_SPEED = 0.4  # a newcomer's speed as a fraction of its preferred one: it appears still speeding up
# gentle, early evasion and slow relaxation: long smooth swerves rather than late sharp ones
PARAMETERS = SocialForceParameters(relaxation_time=1.2, pedestrian_strength=0.5, pedestrian_range=1.0, cooperation=0.5)


class Hall(SimulatedEnvironment):
    """The paper's hall: paired spawns at both ends walking towards each other (social force, cooperative)."""

    name = "hall"
    default_agents = 5

    def __init__(self, agents: int | None = None, seed: int = 0, **options: float):
        super().__init__(agents, seed, **options)
        self.polygons = geometry()[0]
        self.occupancy = occupancy()

    def _simulate(self, steps: int, rng: np.random.Generator) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        n = self.agents

        def speeds(k: int) -> np.ndarray:
            return np.clip(rng.normal(SPEED, SPEED_STD, k), *SPEED_RANGE)

        def desired(pos: np.ndarray, goal_x: np.ndarray, speed: np.ndarray) -> np.ndarray:
            offset = np.stack([goal_x - pos[:, 0], AXIS - pos[:, 1]], axis=1)
            return speed[:, None] * offset / np.hypot(offset[:, 0], offset[:, 1])[:, None]

        def sample(k: int) -> np.ndarray:
            """Already on their way, each on its right of the axis (so nobody starts head-on)."""
            y = AXIS + rng.uniform(-SPAWN_SPREAD, SPAWN_SPREAD, k)
            x = np.where(y < AXIS, rng.uniform(SPAWN_X[0], SPAWN_X[1] - LEAVE, k), rng.uniform(SPAWN_X[0] + LEAVE, SPAWN_X[1], k))
            return np.stack([x, y], axis=1)

        pos = place(n, sample, ENTRY_CLEARANCE, "the hall")
        goal_x = np.where(pos[:, 1] < AXIS, SPAWN_X[1], SPAWN_X[0])
        speed = speeds(n)
        ids = np.arange(n)
        vel = desired(pos, goal_x, speed)
        next_id = n
        interval = INTERVAL * self.default_agents / n
        due = [rng.uniform(0.0, interval)] * 2  # the next spawn at each point: both at once
        engine = SocialForce(geometry()[1], PARAMETERS)
        for step in range(steps):
            yield ids, pos, vel
            pos, vel = engine.step(pos, vel, desired(pos, goal_x, speed), np.full(len(ids), RADIUS), DT)
            stay = np.abs(goal_x - pos[:, 0]) > LEAVE
            if not stay.all():
                ids, pos, vel, goal_x, speed = (a[stay] for a in (ids, pos, vel, goal_x, speed))
            now = (step + 1) * DT
            for end in (0, 1):
                if now < due[end]:
                    continue
                spot = np.array([SPAWN_X[end], AXIS + rng.uniform(-SPAWN_SPREAD, SPAWN_SPREAD)])
                if len(pos) and np.min(np.hypot(*(pos - spot).T)) < ENTRY_CLEARANCE:
                    continue  # somebody is on the spot: spawn next frame
                new_speed = speeds(1)
                ids = np.append(ids, next_id)
                pos = np.vstack([pos, spot])
                goal_x = np.append(goal_x, SPAWN_X[1 - end])
                vel = np.vstack([vel, START_SPEED * desired(spot[None], goal_x[-1:], new_speed)])
                speed = np.append(speed, new_speed)
                next_id += 1
                due[end] += interval
