"""``obstacle``: pedestrians walking towards each other through a field of octagonal pillars.

As in the paper: eight octagonal pillars 2-2.5 m across in three columns of
3, 2 and 3, in a walled 24 m x 15 m area; half the pedestrians start on the
left and head for the right side, half the other way, and turn back when they
arrive. Moved by ORCA (RVO2), since social-force pedestrians can walk into
obstacles; a :class:`NavigationField` per side gives each its shortest route
round the pillars, so that nobody stalls in front of one.
"""
from __future__ import annotations

from functools import cache
from typing import Iterator

import numpy as np

from scl_framework.frames import DT
from scl_framework.simulation.base import SimulatedEnvironment
from scl_framework.simulation.geometry import clearance, rasterise, rectangle, regular_polygon
from scl_framework.simulation.navigation import NavigationField
from scl_framework.simulation.orca import OrcaCrowd
from scl_framework.simulation.placement import place

WIDTH, HEIGHT, WALL = 24.0, 15.0, 0.5
EXTENT = (-WALL, WIDTH + WALL, -WALL, HEIGHT + WALL)
PILLARS = (  # (x, y, across): gaps of about 2 m between pillars and to the walls
    (8.0, 3.0, 2.5), (8.0, 7.5, 2.0), (8.0, 12.0, 2.5),
    (12.0, 5.25, 2.25), (12.0, 9.75, 2.25),
    (16.0, 3.0, 2.5), (16.0, 7.5, 2.0), (16.0, 12.0, 2.5),
)
START = 3.5  # pedestrians start within this distance of their side
GOAL = 2.5  # ... and have arrived within this distance of the other side
GOAL_Y = (2.0, 5.0, 7.5, 10.0, 13.0)  # goal spots along each side, so that routes differ
RADIUS = 0.25  # body radius
ORCA_RADIUS = 0.3  # what ORCA keeps clear: the body plus a small comfort margin
SPEEDS = (1.1, 1.6)
SUBSTEPS = 2  # ORCA steps per frame (preferred velocities are set once per frame)


@cache
def polygons() -> list[np.ndarray]:
    """Pillars and the four walls, counter-clockwise."""
    walls = [rectangle(-WALL, -WALL, WIDTH + WALL, 0.0), rectangle(-WALL, HEIGHT, WIDTH + WALL, HEIGHT + WALL),
             rectangle(-WALL, 0.0, 0.0, HEIGHT), rectangle(WIDTH, 0.0, WIDTH + WALL, HEIGHT)]
    return [regular_polygon((x, y), across) for x, y, across in PILLARS] + walls


def geometry() -> tuple[list[np.ndarray], None]:
    """The solid polygons (same shape of answer as the other environments' ``geometry``)."""
    return polygons(), None


@cache
def occupancy():
    return rasterise(polygons(), EXTENT)


@cache
def fields() -> np.ndarray:
    """Steering targets towards every goal spot: [goal, cell, 2]; goals 0..K-1 on the left, K..2K-1 on the right."""
    spots = [(x, y) for x in (GOAL / 2, WIDTH - GOAL / 2) for y in GOAL_Y]
    routes = [NavigationField(polygons(), EXTENT, lambda p, s=s: np.hypot(*(p - s).T) < 1.0, ORCA_RADIUS + 0.2)
              for s in spots]
    return routes[0], np.stack([route.target for route in routes])


class Obstacle(SimulatedEnvironment):
    """Pillar field crossed in both directions (ORCA with shortest-route guidance)."""

    name = "obstacle"
    default_agents = 6

    def __init__(self, agents: int | None = None, seed: int = 0, **options: float):
        super().__init__(agents, seed, **options)
        self.occupancy = occupancy()

    def _simulate(self, steps: int, rng: np.random.Generator) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        n = self.agents
        rightward = np.arange(n) % 2 == 0

        def sample(k: int) -> np.ndarray:
            points = rng.uniform((0.0, 0.0), (START, HEIGHT), (k, 2))
            return points[clearance(points, polygons()) > ORCA_RADIUS + 0.1]

        # left starters and right starters are placed apart from each other, so together they cannot overlap
        pos = np.empty((n, 2))
        pos[rightward] = place(int(rightward.sum()), sample, 2 * ORCA_RADIUS + 0.1, "the obstacle field's left side")
        if (~rightward).any():
            mirrored = place(int((~rightward).sum()), sample, 2 * ORCA_RADIUS + 0.1, "the obstacle field's right side")
            pos[~rightward] = np.stack([WIDTH - mirrored[:, 0], mirrored[:, 1]], axis=1)
        speed = rng.uniform(*SPEEDS, n)
        grid, targets = fields()
        goals = len(GOAL_Y)
        goal = rng.integers(0, goals, n) + np.where(rightward, goals, 0)
        crowd = OrcaCrowd(polygons(), ORCA_RADIUS, float(SPEEDS[1]), DT / SUBSTEPS)
        crowd.add(pos, speed * 1.2)
        ids = np.arange(n)

        def preferred(pos: np.ndarray) -> np.ndarray:
            target = targets[goal, grid.cells(pos)]
            offset = target - pos
            direction = offset / (np.sqrt((offset**2).sum(axis=1, keepdims=True)) + 1e-9)
            # a tiny random turn breaks ORCA's symmetric deadlocks (as in the RVO2 examples)
            angle = rng.normal(0.0, 0.05, n)
            c, s = np.cos(angle), np.sin(angle)
            direction = np.stack([c * direction[:, 0] - s * direction[:, 1], s * direction[:, 0] + c * direction[:, 1]], 1)
            return speed[:, None] * direction

        vel = preferred(pos)
        for _ in range(steps):
            yield ids, pos, vel
            crowd.step(preferred(pos), SUBSTEPS)
            pos = crowd.positions()
            # arrived: turn round and head for a new spot on the other side
            arrived = np.where(rightward, pos[:, 0] >= WIDTH - GOAL, pos[:, 0] <= GOAL)
            if arrived.any():
                rightward = rightward ^ arrived
                goal = np.where(arrived, rng.integers(0, goals, n) + np.where(rightward, goals, 0), goal)
