"""``obstacle-wide``: a pillar field in open space, 2 m pillars 4.5 m apart: pedestrians walk towards each other through it.

The third round's obstacle field (kept so that results made with it stay reproducible, the
same streams for the same seed; ``obstacle`` is the paper's layout and crowd): eight octagonal pillars, each 2 m across, in rows of 3, 2 and
3 across the walking direction, standing in open space without walls; half
the pedestrians start on the left and head for a spot on the right, half the
other way, and turn back when they arrive. Moved by ORCA (RVO2), with the same
route guidance and impatience as ``obstacle-walled`` (whose dynamics this
reuses), so nobody stalls in front of a pillar. The map covers the walking
area with a margin; beyond it is free space.
"""
from __future__ import annotations

from functools import cache

import numpy as np

from scl_framework.environments.obstacle_walled import GOAL, HEIGHT, ORCA_RADIUS, WIDTH, ObstacleWalled
from scl_framework.sources.simulation.geometry import rasterise, regular_polygon
from scl_framework.sources.simulation.navigation import NavigationField

ACROSS = 2.0  # m: every pillar's width
PILLARS = (  # (x, y) of the rows of 3, 2 and 3
    (8.0, 3.0), (8.0, 7.5), (8.0, 12.0),
    (12.0, 5.25), (12.0, 9.75),
    (16.0, 3.0), (16.0, 7.5), (16.0, 12.0),
)
GOAL_Y = (4.5, 6.0, 7.5, 9.0, 10.5)  # goal spots on each side, level with the field's gaps: routes lead through it
START_Y = (3.0, 12.0)  # pedestrians start across the field's height, not beside it
COMFORT = 0.5  # routes pay less extra near pillars than obstacle-walled's (2.0): the gaps, not the way round, are the short way
MARGIN = 5.0  # m of open space the map shows round the walking area
EXTENT = (-MARGIN, WIDTH + MARGIN, -MARGIN, HEIGHT + MARGIN)


@cache
def polygons() -> list[np.ndarray]:
    """The eight pillars, counter-clockwise."""
    return [regular_polygon((x, y), ACROSS) for x, y in PILLARS]


@cache
def occupancy():
    return rasterise(polygons(), EXTENT)


@cache
def routes() -> NavigationField:
    """Routes to every goal spot: goals 0..K-1 on the left side, K..2K-1 on the right."""
    spots = [np.array((x, y)) for x in (GOAL / 2, WIDTH - GOAL / 2) for y in GOAL_Y]
    goals = [lambda p, s=s: np.hypot(*(p - s).T) < 1.0 for s in spots]
    return NavigationField(occupancy(), goals, ORCA_RADIUS + 0.2, comfort=COMFORT)


class ObstacleWide(ObstacleWalled):
    """A pillar field in open space, crossed both ways (ORCA with shortest-route guidance)."""

    name = "obstacle-wide"
    start_y = START_Y
    goal_spots = len(GOAL_Y)

    def __init__(self, agents: int | None = None, seed: int = 0, **options: float):
        super().__init__(agents, seed, **options)
        self.polygons = polygons()
        self.occupancy = occupancy()

    def routes(self) -> NavigationField:
        return routes()
