"""``square``: the paper's square: a ring corridor 4.2 m wide round a solid block, walked both ways.

As in the paper's map: the outer walls form a 20.2 m square and a solid block
11.8 m across stands at its centre, so the corridor is 4.2 m wide all round;
everything outside the outer walls is occupied as far as an 8 m patch round a
pedestrian reaches. Six pedestrians by default, three clockwise and three
anticlockwise, walk lap after lap nearer the inner wall (the paper's walkers
keep a median 7.2 m from the centre clockwise and 7.8 m anticlockwise, the
larger of |dx| and |dy|), with the dynamics of ``square-open``: corner to
corner, cutting the corners on a diagonal, social force with cooperative
evasion, the walls' edges repelling. Ours aim at corners 7.5 +- 0.5 m from the
centre (+-0.3 m each) and keep a median 7.0 m clockwise and 8.0 m anticlockwise.
"""
from __future__ import annotations

import dataclasses
from functools import cache

import numpy as np

from scl_framework.environments.square_open import PARAMETERS, SquareOpen
from scl_framework.sources.simulation.geometry import exposed_edges, rasterise, rectangle
from scl_framework.sources.simulation.social_force import SocialForceParameters

BLOCK = 5.9  # m: half the inner block's width (11.8 m across)
OUTER = 10.1  # m: half the outer walls' inner width (20.2 m across)
DENSE = 10  # pedestrians: a dense crowd (the paper's dense variants have 10 and 20)
REACH = 15.0  # m: the map, and the solid beyond the outer walls, reach this far from the centre


@cache
def polygons() -> list[np.ndarray]:
    """The inner block and the solid round the outer walls (four slabs), counter-clockwise."""
    o, r = OUTER, REACH
    return [rectangle(-BLOCK, -BLOCK, BLOCK, BLOCK),
            rectangle(-r, -r, r, -o), rectangle(-r, o, r, r), rectangle(-r, -o, -o, o), rectangle(o, -o, r, o)]


@cache
def walls() -> np.ndarray:
    """The edges facing the corridor: what the social force model avoids."""
    return exposed_edges(polygons(), (-OUTER, OUTER, -OUTER, OUTER))


@cache
def occupancy():
    return rasterise(polygons(), (-REACH, REACH, -REACH, REACH))


class Square(SquareOpen):
    """The paper's ring corridor walked corner to corner both ways (social force, cooperative)."""

    name = "square"
    half = 7.5  # m: the walkers' corners, in the corridor nearer the block
    lane = 0.5  # m: anticlockwise walkers aim this much farther out, clockwise ones this much farther in
    wobble = 0.03  # rad: a steadier heading than in open space
    switch = 0.6  # m: a corner this close counts as reached: the inner lane's cut clears the block's corner
    parameters: SocialForceParameters = dataclasses.replace(PARAMETERS, pedestrian_strength=2.0, pedestrian_range=0.35)
    """The two lanes lie 1 m apart (2 m in open space): a softer, shorter-range repulsion lets them pass."""
    dense_parameters: SocialForceParameters = dataclasses.replace(parameters, substeps=2)
    """From ``DENSE`` pedestrians on, two 0.1 s sub-steps a frame keep the bodies apart."""

    def __init__(self, agents: int | None = None, seed: int = 0, **options: float):
        super().__init__(agents, seed, **options)
        self.polygons = polygons()
        self.occupancy = occupancy()
        if self.agents >= DENSE:
            self.parameters = self.dense_parameters

    def walls(self) -> np.ndarray:
        return walls()
