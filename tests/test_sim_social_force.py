"""The social force engine on its own: walls hold, and cooperative pedestrians pass each other head-on."""
from __future__ import annotations

import numpy as np

from scl_framework.core.frame import DT
from scl_framework.sources.simulation.geometry import edges, rectangle
from scl_framework.sources.simulation.social_force import SocialForce, SocialForceParameters

RADIUS = np.full(2, 0.25)


def run(engine: SocialForce, pos, vel, desired, steps: int):
    path = [pos]
    for _ in range(steps):
        pos, vel = engine.step(pos, vel, desired, RADIUS, DT)
        path.append(pos)
    return np.stack(path), vel


def test_a_pedestrian_pushing_into_a_wall_stays_outside_it():
    wall = edges([rectangle(2.0, -5.0, 3.0, 5.0)])  # its face at x = 2
    start = np.array([[0.0, 0.0], [0.0, 2.0]])
    desired = np.array([[1.8, 0.0], [1.8, 0.0]])  # both keep walking at the wall
    path, vel = run(SocialForce(wall), start, desired.copy(), desired, 100)
    x = path[:, :, 0]
    assert x.max() < 2.0 - 0.1  # walking into it at 1.8 m/s, the body sinks in by at most 0.15 m
    assert np.all(x[-1] < 2.0 - 0.25) and np.abs(vel[:, 0]).max() < 0.05  # then rests with its body outside


def test_cooperative_pedestrians_pass_each_other_head_on():
    start = np.array([[0.0, 0.0], [10.0, 0.0]])
    desired = np.array([[1.3, 0.0], [-1.3, 0.0]])
    engine = SocialForce(np.zeros((0, 2, 2)), SocialForceParameters(cooperation=1.0))
    path, _ = run(engine, start, desired.copy(), desired, 60)
    gap = np.linalg.norm(path[:, 0] - path[:, 1], axis=1)
    assert gap.min() >= 0.4
    assert path[-1, 0, 0] > 9.0 and path[-1, 1, 0] < 1.0  # both got past
    assert path[:, 0, 1].min() < -0.2 and path[:, 1, 1].max() > 0.2  # each stepped to its own right
