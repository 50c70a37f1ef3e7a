"""``square-open``: pedestrians walk round a 16 m square in open space, waypoint to waypoint, both ways.

The third round's square (kept so that results made with it stay reproducible, the same
streams for the same seed; ``square`` is the paper's ring corridor, with these dynamics): six pedestrians by default, three clockwise and three
anticlockwise, walk from corner to corner of a 16 m x 16 m square in open
space, lap after lap, moved by the social force model with cooperative evasion
(two approaching pedestrians both veer to their right). A pedestrian heads
straight for its next corner and switches to the one after when it comes
within ``SWITCH`` of it, so the edges are straight and the corners are cut on
a diagonal. Preferred speeds are stratified over their range, so that even a
small crowd has the intended mean speed.
"""
from __future__ import annotations

from functools import cache
from typing import Iterator

import numpy as np

from scl_framework.core.frame import DT
from scl_framework.sources.simulation.base import SimulatedEnvironment
from scl_framework.sources.simulation.geometry import rasterise
from scl_framework.sources.simulation.placement import place
from scl_framework.sources.simulation.social_force import SocialForce, SocialForceParameters

HALF = 8.0  # m: the corners are at (+-HALF, +-HALF)
CORNERS = np.array([(HALF, -HALF), (HALF, HALF), (-HALF, HALF), (-HALF, -HALF)])  # anticlockwise order
EXTENT = (-HALF - 3.0, HALF + 3.0, -HALF - 3.0, HALF + 3.0)
RADIUS = 0.25  # body radius
SPEEDS = (1.2, 1.9)  # preferred speeds (m/s), stratified
SWITCH = 1.0  # m: a corner this close counts as reached
LANE = 1.0  # m: anticlockwise walkers aim this far outside the corners, clockwise ones this far inside (both keep right)
LANE_JITTER = 0.3  # m: each pedestrian's own offset on top, uniform +-
WOBBLE = 0.04  # rad: the std of the slow sway of a pedestrian's heading
WOBBLE_TIME = 2.0  # s: its correlation time
START_BAND = 1.0  # m: pedestrians start within this distance of the square's edges
PARAMETERS = SocialForceParameters(relaxation_time=0.6, cooperation=1.0)


@cache
def occupancy():
    return rasterise([], EXTENT)


def stratified(rng: np.random.Generator, low: float, high: float, n: int) -> np.ndarray:
    """``n`` values, one uniform in each of ``n`` equal slices of [low, high], in random order."""
    return rng.permutation(low + (high - low) * (np.arange(n) + rng.uniform(0.0, 1.0, n)) / n)


class SquareOpen(SimulatedEnvironment):
    """A square walked corner to corner both ways in open space (social force, cooperative)."""

    name = "square-open"
    default_agents = 6
    half = HALF  # m: the corners the lanes are offset from
    lane = LANE  # m: the lanes' offsets from the corners, outward for anticlockwise walkers
    parameters = PARAMETERS
    wobble = WOBBLE  # rad: the std of the slow sway of a pedestrian's heading
    switch = SWITCH  # m: a corner this close counts as reached

    def __init__(self, agents: int | None = None, seed: int = 0, **options: float):
        super().__init__(agents, seed, **options)
        self.polygons = []
        self.occupancy = occupancy()

    def walls(self) -> np.ndarray:
        """The wall segments [m, 2, 2] the social force model avoids (none in open space)."""
        return np.zeros((0, 2, 2))

    def _simulate(self, steps: int, rng: np.random.Generator) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        n, half = self.agents, self.half
        corners = CORNERS * half / HALF

        def sample(k: int) -> np.ndarray:
            side = rng.integers(0, 4, k)
            start, end = corners[side], corners[(side + 1) % 4]
            along = rng.uniform(0.0, 1.0, (k, 1))
            normal = (end - start)[:, ::-1] * (1.0, -1.0) / (2 * half)  # outward
            return start + along * (end - start) + rng.uniform(-START_BAND, START_BAND, (k, 1)) * normal

        pos = place(n, sample, 2 * RADIUS + 0.2, "the square")
        turn = np.where(np.arange(n) % 2 == 0, -1, 1)  # alternate clockwise / anticlockwise
        # the next corner: the first one past the pedestrian's bearing, in its direction of travel
        bearing = np.arctan2(pos[:, 1], pos[:, 0])
        corner_bearing = np.arctan2(corners[:, 1], corners[:, 0])
        ahead = np.mod(turn[:, None] * (corner_bearing[None] - bearing[:, None]), 2 * np.pi)
        target = np.argmin(ahead, axis=1)
        speed = stratified(rng, *SPEEDS, n)
        radius = np.full(n, RADIUS)
        ids = np.arange(n)
        engine = SocialForce(self.walls(), self.parameters)
        scale = (half + turn * self.lane + rng.uniform(-LANE_JITTER, LANE_JITTER, n)) / half  # own corners
        sway = rng.normal(0.0, self.wobble, n)
        decay = np.exp(-DT / WOBBLE_TIME)

        def desired(pos: np.ndarray) -> np.ndarray:
            offset = (corners[target] * scale[:, None] - pos).view(np.complex128)[:, 0] * np.exp(1j * sway)
            return (speed * offset / (np.abs(offset) + 1e-9)).view(np.float64).reshape(-1, 2)

        vel = desired(pos)
        for _ in range(steps):
            yield ids, pos, vel
            pos, vel = engine.step(pos, vel, desired(pos), radius, DT)
            reached = np.hypot(*(corners[target] * scale[:, None] - pos).T) < self.switch
            target = np.where(reached, (target + turn) % 4, target)
            sway = sway * decay + rng.normal(0.0, self.wobble * np.sqrt(1.0 - decay**2), n)
