"""``obstacle``: the paper's pillar field: pedestrians walk towards each other through three rows of pillars.

As in the paper's map: octagonal pillars in three rows across the walking
direction (y), in open space; the outer rows' pillars are 2.05 m across, the
middle row's 2.55 m. The layout depends on the crowd, as in the authors'
recordings (coordinates in metres from the field's centre):

- 4 pedestrians (the default): rows at y = +7 (x = -3, 0, +3), y = +2 (x = -2, +2), y = -4 (x = -3, 0, +3);
- 10: outer rows of five (x = -6, -3, 0, 3, 6), a middle row of four (x = -6, -2, 2, 6);
- 20: the same outer rows, a middle row of four at x = -8, -3, 3, 8.

(fewer than 10 pedestrians get the first layout, 10-19 the second, 20 or more the third).
Half the pedestrians start below the field and head for a spot beyond its far
side, half the other way; one who arrives leaves, and a newcomer enters there,
bound the other way (a U-turn in open space, where the learner's 8 m patch
shows nothing, could not be foreseen). Moved by ORCA (RVO2)
with shortest-route guidance (:class:`NavigationField`), as smoothly as people
walk: the preferred velocity keeps the walker's momentum (it relaxes towards
the route over ``RELAXATION`` seconds) and sways slowly, so that a walker
turns where it avoids a pillar or someone else, not at every step.
"""
from __future__ import annotations

from functools import cache
from typing import Iterator

import numpy as np

from scl_framework.core.frame import DT
from scl_framework.sources.simulation.base import SimulatedEnvironment
from scl_framework.sources.simulation.geometry import clearance, rasterise, regular_polygon
from scl_framework.sources.simulation.navigation import NavigationField
from scl_framework.sources.simulation.orca import OrcaCrowd
from scl_framework.sources.simulation.placement import place

OUTER_ACROSS, MIDDLE_ACROSS = 2.05, 2.55  # m: the pillars' widths
ROWS_Y = (7.0, 2.0, -4.0)  # the outer, middle and outer row
LAYOUTS = {  # pedestrians -> the x of the outer rows' pillars, of the middle row's
    4: ((-3.0, 0.0, 3.0), (-2.0, 2.0)),
    10: ((-6.0, -3.0, 0.0, 3.0, 6.0), (-6.0, -2.0, 2.0, 6.0)),
    20: ((-6.0, -3.0, 0.0, 3.0, 6.0), (-8.0, -3.0, 3.0, 8.0)),
}
BEYOND = 6.0  # m: the walkers leave this far beyond the outer rows
START = 3.0  # m: ... and start within this distance of that line
SPOTS = 5  # goal spots on each side, spread across the field's width ...
PAST = 1.5  # m: ... this far past the leaving line, so that a walker leaves before it nears its spot
MARGIN = 5.0  # m of open space the map shows round the walking area
ORCA_RADIUS = 0.3  # what ORCA keeps clear: the body plus a small comfort margin
SPEEDS = (1.1, 1.6)  # preferred speeds (m/s)
RELAXATION = 0.8  # s: the preferred velocity follows the route with this lag
KEEP_RIGHT = 0.15  # rad: preferred velocities turn this much to the right of the route
SWAY, SWAY_TIME = 0.04, 2.0  # rad, s: the slow sway of a walker's heading
COMFORT = 0.5  # the extra cost of route edges near pillars
ROUTE_MARGIN = 0.1  # m: routes keep this much more than ORCA's radius from a pillar, so the 0.95 m gaps stay open
PATIENCE = 3.0  # s: a pedestrian who got less than IMPATIENT_DISTANCE in this time ...
IMPATIENT_DISTANCE = 0.75  # m: ... picks another goal spot, i.e. usually another gap


def layout(agents: int) -> int:
    """The key of the layout for a crowd of ``agents``: 4, 10 or 20."""
    return 20 if agents >= 20 else 10 if agents >= 10 else 4


@cache
def pillars(key: int) -> tuple[tuple[float, float, float], ...]:
    """(x, y, across) of every pillar of a layout."""
    outer, middle = LAYOUTS[key]
    return tuple((x, y, MIDDLE_ACROSS if y == ROWS_Y[1] else OUTER_ACROSS)
                 for y in ROWS_Y for x in (middle if y == ROWS_Y[1] else outer))


@cache
def extent(key: int) -> tuple[float, float, float, float]:
    """(x_min, x_max, y_min, y_max) of a layout's map: the walking area and ``MARGIN`` round it."""
    half_width = max(abs(x) + across / 2 for x, _, across in pillars(key)) + 1.0
    return (-half_width - MARGIN, half_width + MARGIN,
            min(ROWS_Y) - BEYOND - START - MARGIN, max(ROWS_Y) + BEYOND + START + MARGIN)


@cache
def polygons(key: int) -> list[np.ndarray]:
    """A layout's pillars, counter-clockwise."""
    return [regular_polygon((x, y), across) for x, y, across in pillars(key)]


@cache
def occupancy(key: int):
    return rasterise(polygons(key), extent(key))


def spots_x(key: int) -> np.ndarray:
    """The goal spots' x on each side, spread over the field's width."""
    half_width = extent(key)[1] - MARGIN - 1.0
    return np.linspace(-half_width, half_width, SPOTS)


@cache
def routes(key: int) -> NavigationField:
    """Routes to every goal spot: goals 0..K-1 below the field, K..2K-1 above it."""
    low, high = min(ROWS_Y) - BEYOND - PAST, max(ROWS_Y) + BEYOND + PAST
    spots = [np.array((x, y)) for y in (low, high) for x in spots_x(key)]
    goals = [lambda p, s=s: np.hypot(*(p - s).T) < 1.0 for s in spots]
    return NavigationField(occupancy(key), goals, ORCA_RADIUS + ROUTE_MARGIN, comfort=COMFORT)


class Obstacle(SimulatedEnvironment):
    """The paper's pillar field, crossed both ways (ORCA with shortest-route guidance and momentum)."""

    name = "obstacle"
    default_agents = 4

    def __init__(self, agents: int | None = None, seed: int = 0, **options: float):
        super().__init__(agents, seed, **options)
        self.layout = layout(self.agents)
        self.polygons = polygons(self.layout)
        self.occupancy = occupancy(self.layout)

    @staticmethod
    def _entry(rng: np.random.Generator, pos: np.ndarray, i: int, line: float, half_width: float) -> np.ndarray:
        """Where a newcomer enters beyond the leaving ``line``, clear of everyone else (else where ``i`` left)."""
        outward = np.sign(line)
        others = np.delete(pos, i, axis=0)
        for _ in range(20):
            point = np.array([rng.uniform(-half_width, half_width), line + outward * rng.uniform(0.0, START)])
            if not len(others) or np.min(np.sum((others - point) ** 2, axis=1)) >= (2 * ORCA_RADIUS + 0.1) ** 2:
                return point
        return pos[i]

    def _simulate(self, steps: int, rng: np.random.Generator) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        n, key = self.agents, self.layout
        low, high = min(ROWS_Y) - BEYOND, max(ROWS_Y) + BEYOND  # the leaving lines
        half_width = spots_x(key)[-1]
        upward = np.arange(n) % 2 == 0

        def sample(k: int) -> np.ndarray:
            points = np.stack([rng.uniform(-half_width, half_width, k), rng.uniform(low - START, low + START, k)], 1)
            return points[clearance(points, self.polygons) > ORCA_RADIUS + 0.1]

        pos = np.empty((n, 2))  # the two groups start on opposite sides, so they cannot overlap
        pos[upward] = place(int(upward.sum()), sample, 2 * ORCA_RADIUS + 0.1, "the obstacle field's lower side")
        if (~upward).any():
            mirrored = place(int((~upward).sum()), sample, 2 * ORCA_RADIUS + 0.1, "the obstacle field's upper side")
            pos[~upward] = np.stack([mirrored[:, 0], low + high - mirrored[:, 1]], axis=1)
        speed = rng.uniform(*SPEEDS, n)
        field = routes(key)
        goal = rng.integers(0, SPOTS, n) + np.where(upward, SPOTS, 0)
        crowd = OrcaCrowd(self.polygons, ORCA_RADIUS, float(SPEEDS[1]), DT, time_horizon=2.0)
        crowd.add(pos, speed * 1.2)
        ids, next_id = np.arange(n), n
        sway = rng.normal(0.0, SWAY, n)
        decay = np.exp(-DT / SWAY_TIME)
        follow = 1.0 - np.exp(-DT / RELAXATION)

        def desired(pos: np.ndarray) -> np.ndarray:
            """The velocity (complex) each pedestrian would like: along its route, a little to the right."""
            offset = (field.targets(pos, goal) - pos).view(np.complex128)[:, 0]
            return speed * np.exp(1j * (sway - KEEP_RIGHT)) * offset / (np.abs(offset) + 1e-9)

        vel = desired(pos).view(np.float64).reshape(n, 2).copy()
        memory = round(PATIENCE / DT)
        past = np.repeat(pos[None], memory, axis=0)  # ring buffer of the last PATIENCE seconds
        waited = np.zeros(n, np.int64)  # steps since the last new goal
        for step in range(steps):
            yield ids, pos, vel
            current = vel.view(np.complex128)[:, 0]  # momentum: what it walks now, turned towards its route
            crowd.step((current + follow * (desired(pos) - current)).view(np.float64).reshape(n, 2))
            new = crowd.positions()
            vel, pos = (new - pos) / DT, new
            sway = sway * decay + rng.normal(0.0, SWAY * np.sqrt(1.0 - decay**2), n)
            slot, waited = step % memory, waited + 1
            blocked = (np.sum((pos - past[slot]) ** 2, axis=1) < IMPATIENT_DISTANCE**2) & (waited >= memory)
            if blocked.any():  # judged again only PATIENCE after its last new goal
                goal = np.where(blocked, (goal + rng.integers(1, SPOTS, n)) % SPOTS + np.where(upward, SPOTS, 0), goal)
                waited[blocked] = 0
            past[slot] = pos
            arrived = np.where(upward, pos[:, 1] >= high, pos[:, 1] <= low)
            if arrived.any():
                ids = ids.copy()  # the frame just yielded keeps its ids
            for i in np.flatnonzero(arrived):  # it leaves; a newcomer enters there, bound the other way
                upward[i] = not upward[i]
                goal[i] = rng.integers(0, SPOTS) + (SPOTS if upward[i] else 0)
                pos[i] = self._entry(rng, pos, i, low if upward[i] else high, half_width)
                vel[i] = desired(pos)[i:i + 1].view(np.float64)
                crowd.move(i, pos[i], vel[i])
                ids[i], waited[i], past[:, i] = next_id, 0, pos[i]
                next_id += 1
