"""ORCA (optimal reciprocal collision avoidance) through pyrvo, RVO2's C++ core.

A thin array interface over ``pyrvo.RVOSimulator``: agents are added once,
given preferred velocities each frame, and read back as arrays.
"""
from __future__ import annotations

import numpy as np
import pyrvo


class OrcaCrowd:
    """An RVO2 simulator with solid polygon obstacles (counter-clockwise vertices)."""

    def __init__(self, polygons: list[np.ndarray], radius: float, max_speed: float, time_step: float,
                 neighbor_distance: float = 5.0, max_neighbors: int = 10,
                 time_horizon: float = 3.0, time_horizon_obstacles: float = 1.0):
        self.sim = pyrvo.RVOSimulator()
        self.sim.set_time_step(time_step)
        self.sim.set_agent_defaults(neighbor_distance, max_neighbors, time_horizon,
                                    time_horizon_obstacles, radius, max_speed)
        for polygon in polygons:
            self.sim.add_obstacle([tuple(v) for v in polygon])
        self.sim.process_obstacles()

    def add(self, positions: np.ndarray, max_speeds: np.ndarray) -> None:
        """Add agents at ``positions`` [n, 2] with their own speed limits [n]."""
        for position, speed in zip(positions, max_speeds):
            agent = self.sim.add_agent(tuple(map(float, position)))
            self.sim.set_agent_max_speed(agent, float(speed))

    def step(self, preferred: np.ndarray, steps: int = 1) -> None:
        """``steps`` ORCA steps with preferred velocities [n, 2]."""
        for agent, velocity in enumerate(preferred.tolist()):
            self.sim.set_agent_pref_velocity(agent, velocity)
        for _ in range(steps):
            self.sim.do_step()

    def move(self, agent: int, position: np.ndarray, velocity: np.ndarray) -> None:
        """Put ``agent`` at ``position`` [2] with ``velocity`` [2] (someone leaves, a newcomer enters)."""
        self.sim.set_agent_position(agent, tuple(map(float, position)))
        self.sim.set_agent_velocity(agent, tuple(map(float, velocity)))

    def positions(self) -> np.ndarray:
        """Agent positions [n, 2]."""
        return np.array([self.sim.get_agent_position(a).to_tuple() for a in range(self.sim.get_num_agents())])
