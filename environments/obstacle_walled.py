"""``obstacle-walled``: pedestrians walking towards each other through a field of octagonal pillars.

The project's first obstacle field (kept so that results made with it stay reproducible;
``obstacle`` is the paper's, without walls): eight octagonal pillars 2-2.5 m across in three columns of
3, 2 and 3, in a walled 24 m x 15 m area; half the pedestrians start on the
left and head for the right side, half the other way, and turn back when they
arrive. Moved by ORCA (RVO2), since social-force pedestrians can walk into
obstacles; a :class:`NavigationField` gives each its shortest route round the
pillars to one of five spots on the far side, so that nobody stalls in front
of one, and a pedestrian blocked in a jam for a few seconds picks another spot
(and so usually another gap), as impatient people do.
"""
from __future__ import annotations

from functools import cache
from typing import Iterator

import numpy as np

from scl_framework.core.frame import DT
from scl_framework.sources.simulation.base import SimulatedEnvironment
from scl_framework.sources.simulation.geometry import clearance, rasterise, rectangle, regular_polygon
from scl_framework.sources.simulation.navigation import NavigationField
from scl_framework.sources.simulation.orca import OrcaCrowd
from scl_framework.sources.simulation.placement import place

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
SUBSTEPS = 1  # ORCA steps per frame; 2 halves the speed for a closest approach of ~0.5 m instead of ~0.4 m
MAX_TURN = 0.4  # rad per frame (2 rad/s): the fastest a pedestrian turns its preferred heading
KEEP_RIGHT = 0.3  # rad: preferred velocities turn this much to the right of the route
PATIENCE = 3.0  # s: a pedestrian who got less than IMPATIENT_DISTANCE in this time ...
IMPATIENT_DISTANCE = 0.75  # m: ... picks another goal spot, i.e. usually another gap


@cache
def polygons() -> list[np.ndarray]:
    """Pillars and the four walls, counter-clockwise."""
    walls = [rectangle(-WALL, -WALL, WIDTH + WALL, 0.0), rectangle(-WALL, HEIGHT, WIDTH + WALL, HEIGHT + WALL),
             rectangle(-WALL, 0.0, 0.0, HEIGHT), rectangle(WIDTH, 0.0, WIDTH + WALL, HEIGHT)]
    return [regular_polygon((x, y), across) for x, y, across in PILLARS] + walls


@cache
def occupancy():
    return rasterise(polygons(), EXTENT)


@cache
def routes() -> NavigationField:
    """Routes to every goal spot: goals 0..K-1 on the left side, K..2K-1 on the right."""
    spots = [np.array((x, y)) for x in (GOAL / 2, WIDTH - GOAL / 2) for y in GOAL_Y]
    goals = [lambda p, s=s: np.hypot(*(p - s).T) < 1.0 for s in spots]
    return NavigationField(occupancy(), goals, ORCA_RADIUS + 0.2)


class ObstacleWalled(SimulatedEnvironment):
    """Pillar field crossed in both directions (ORCA with shortest-route guidance)."""

    name = "obstacle-walled"
    default_agents = 6
    start_y = (0.0, HEIGHT)  # where across the field pedestrians start
    goal_spots = len(GOAL_Y)  # per side (the routes' goals)

    def __init__(self, agents: int | None = None, seed: int = 0, **options: float):
        super().__init__(agents, seed, **options)
        self.polygons = polygons()
        self.occupancy = occupancy()

    def routes(self) -> NavigationField:
        """The shortest routes to every goal spot (see :func:`routes`)."""
        return routes()

    def _simulate(self, steps: int, rng: np.random.Generator) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        n = self.agents
        rightward = np.arange(n) % 2 == 0

        def sample(k: int) -> np.ndarray:
            points = rng.uniform((0.0, self.start_y[0]), (START, self.start_y[1]), (k, 2))
            return points[clearance(points, self.polygons) > ORCA_RADIUS + 0.1]

        # left starters and right starters are placed apart from each other, so together they cannot overlap
        pos = np.empty((n, 2))
        pos[rightward] = place(int(rightward.sum()), sample, 2 * ORCA_RADIUS + 0.1, "the obstacle field's left side")
        if (~rightward).any():
            mirrored = place(int((~rightward).sum()), sample, 2 * ORCA_RADIUS + 0.1, "the obstacle field's right side")
            pos[~rightward] = np.stack([WIDTH - mirrored[:, 0], mirrored[:, 1]], axis=1)
        speed = rng.uniform(*SPEEDS, n)
        field = self.routes()
        goals = self.goal_spots
        goal = rng.integers(0, goals, n) + np.where(rightward, goals, 0)
        crowd = OrcaCrowd(self.polygons, ORCA_RADIUS, float(SPEEDS[1]), DT / SUBSTEPS, time_horizon=2.0)
        crowd.add(pos, speed * 1.2)
        ids = np.arange(n)

        def route(pos: np.ndarray) -> np.ndarray:
            """Unit direction (complex) each pedestrian would like to walk in."""
            offset = (field.targets(pos, goal) - pos).view(np.complex128)[:, 0]
            # keep right: everybody turns ~17 degrees to the right of its route, so opposing
            # flows form lanes instead of deadlocking in the gaps; the noise breaks exact symmetries
            turn = np.exp(-1j * (KEEP_RIGHT + rng.normal(0.0, 0.05, n)))
            return turn * offset / (np.abs(offset) + 1e-9)

        def as_xy(z: np.ndarray) -> np.ndarray:
            return z.view(np.float64).reshape(n, 2)

        heading = route(pos)
        vel = as_xy(speed * heading)
        memory = round(PATIENCE / DT)
        past = np.repeat(pos[None], memory, axis=0)  # ring buffer of the last PATIENCE seconds
        for step in range(steps):
            yield ids, pos, vel
            # people turn smoothly: the heading follows the route at a limited rate
            change = np.angle(route(pos) * heading.conj())
            heading = heading * np.exp(1j * np.minimum(np.maximum(change, -MAX_TURN), MAX_TURN))
            crowd.step(as_xy(speed * heading), SUBSTEPS)
            pos = crowd.positions()
            slot = step % memory
            blocked = np.sum((pos - past[slot]) ** 2, axis=1) < IMPATIENT_DISTANCE**2
            if step >= memory and blocked.any():
                goal = np.where(blocked, (goal + rng.integers(1, goals, n)) % goals + np.where(rightward, goals, 0), goal)
                past[:, blocked] = pos[blocked]
            past[slot] = pos
            # arrived: turn round and head for a new spot on the other side
            arrived = np.where(rightward, pos[:, 0] >= WIDTH - GOAL, pos[:, 0] <= GOAL)
            if arrived.any():
                rightward = rightward ^ arrived
                goal = np.where(arrived, rng.integers(0, goals, n) + np.where(rightward, goals, 0), goal)
