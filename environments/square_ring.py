"""``square-ring``: a ring corridor about 4 m wide around a square block; half the crowd walks each way round.

The project's first square (kept so that results made with it stay reproducible;
``square`` is the paper's): a block 11.7 m across inside an outer wall 20 m across, three
pedestrians clockwise and three anticlockwise by default, lap after lap, at
preferred speeds of 1.3-1.8 m/s, moved by the social force model. Each
pedestrian keeps its own lane (a distance from the block) and walks along the
block's tangent, rounding the corners.
"""
from __future__ import annotations

from functools import cache
from typing import Iterator

import numpy as np

from scl_framework.core.frame import DT
from scl_framework.sources.simulation.base import SimulatedEnvironment
from scl_framework.sources.simulation.geometry import clearance, exposed_edges, rasterise, rectangle
from scl_framework.sources.simulation.placement import place
from scl_framework.sources.simulation.social_force import SocialForce

BLOCK = 5.85  # half-width of the central block (11.7 m across)
OUTER = 10.0  # half-width inside the outer wall (20 m across)
WALL = 0.5  # wall thickness
RADIUS = 0.25  # body radius
LANE_GAIN = 0.6  # 1/m: how strongly a pedestrian steers back to its lane


@cache
def geometry() -> tuple[list[np.ndarray], np.ndarray]:
    """The solid polygons (block and four outer walls) and their edges."""
    o, w = OUTER, OUTER + WALL
    polygons = [rectangle(-BLOCK, -BLOCK, BLOCK, BLOCK),
                rectangle(-w, -w, w, -o), rectangle(-w, o, w, w),
                rectangle(-w, -o, -o, o), rectangle(o, -o, w, o)]
    return polygons, exposed_edges(polygons, (-OUTER - WALL, OUTER + WALL, -OUTER - WALL, OUTER + WALL))


@cache
def occupancy():
    w = OUTER + WALL
    return rasterise(geometry()[0], (-w, w, -w, w))



class SquareRing(SimulatedEnvironment):
    """The square ring corridor (social force)."""

    name = "square-ring"
    default_agents = 6

    def __init__(self, agents: int | None = None, seed: int = 0, **options: float):
        super().__init__(agents, seed, **options)
        self.polygons = geometry()[0]
        self.occupancy = occupancy()

    @staticmethod
    def desired_directions(pos: np.ndarray, turn: np.ndarray, lane: np.ndarray) -> np.ndarray:
        """Unit directions: along the block's tangent (``turn`` +1 anticlockwise, -1 clockwise), back to ``lane``."""
        outward = pos - np.minimum(np.maximum(pos, -BLOCK), BLOCK)
        distance = np.sqrt((outward**2).sum(axis=1, keepdims=True))
        outward /= distance + 1e-9
        tangent = turn[:, None] * outward[:, ::-1] * (-1.0, 1.0)
        direction = tangent + np.minimum(np.maximum(LANE_GAIN * (lane[:, None] - distance), -1.0), 1.0) * outward
        return direction / np.sqrt((direction**2).sum(axis=1, keepdims=True))

    def _simulate(self, steps: int, rng: np.random.Generator) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        polygons, segments = geometry()
        n = self.agents

        def sample(k: int) -> np.ndarray:
            points = rng.uniform(-OUTER, OUTER, (k, 2))
            return points[clearance(points, polygons) > RADIUS + 0.1]

        pos = place(n, sample, 2 * RADIUS + 0.2, "the square corridor")
        turn = np.where(np.arange(n) % 2 == 0, -1.0, 1.0)  # alternate clockwise / anticlockwise
        lane = rng.uniform(0.7, OUTER - BLOCK - 0.7, n)
        speed = rng.uniform(1.3, 1.8, n)
        radius = np.full(n, RADIUS)
        ids = np.arange(n)
        engine = SocialForce(segments)
        vel = speed[:, None] * self.desired_directions(pos, turn, lane)
        for _ in range(steps):
            yield ids, pos, vel
            desired = speed[:, None] * self.desired_directions(pos, turn, lane)
            pos, vel = engine.step(pos, vel, desired, radius, DT)
