"""A small vectorised Helbing-Molnar social force model with body radii.

Each pedestrian relaxes towards its desired velocity and is pushed away from
other pedestrians and from walls (polygon edges) by exponential repulsions,
plus a stiff body force when bodies touch (Helbing, Farkas & Vicsek 2000).
Interactions are weighted by an anisotropy factor (what is ahead matters more)
and, for cooperative crowds, pedestrians on a collision course each veer to
their right. The published parameters (B = 0.08 m) need millisecond steps;
these are softer and longer-ranged so that a few sub-steps per 0.2 s frame are
stable, while still keeping bodies apart.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np



@dataclass(frozen=True)
class SocialForceParameters:
    """Per-unit-mass parameters (accelerations in m/s^2, lengths in m, times in s)."""

    relaxation_time: float = 0.5
    pedestrian_strength: float = 3.0
    pedestrian_range: float = 0.35
    wall_strength: float = 5.0
    wall_range: float = 0.2
    body_stiffness: float = 60.0
    anisotropy: float = 0.3
    cooperation: float = 0.0
    max_speed_factor: float = 1.3
    max_speed: float = 2.4
    substeps: int = 2


class SocialForce:
    """Advances positions and velocities of a crowd among static wall segments.

    Internally points are complex numbers (x + iy): numpy then handles the
    [n, n] pair terms with half the array operations of an [n, n, 2] layout.
    """

    def __init__(self, segments: np.ndarray, parameters: SocialForceParameters = SocialForceParameters()):
        segments = np.asarray(segments, dtype=np.float64)
        self.wall_start = segments[:, 0, 0] + 1j * segments[:, 0, 1]
        self.wall_vector = (segments[:, 1, 0] - segments[:, 0, 0]) + 1j * (segments[:, 1, 1] - segments[:, 0, 1])
        self.p = parameters

    def accelerations(self, z: np.ndarray, v: np.ndarray, desired: np.ndarray, radius: np.ndarray) -> np.ndarray:
        """Total acceleration of every pedestrian (complex [n]) at positions ``z`` with velocities ``v``."""
        p = self.p
        acc = (desired - v) / p.relaxation_time

        # pedestrian-pedestrian: normal[i, j] points from j to i
        diff = z[:, None] - z[None, :]
        dist = np.abs(diff)
        np.fill_diagonal(dist, np.inf)
        normal = diff / dist
        reach = radius[:, None] + radius[None, :] - dist
        speed = np.abs(v)
        heading = np.where(speed > 1e-9, v / np.maximum(speed, 1e-9), 0)
        cos_phi = -(heading.conj()[:, None] * normal).real  # 1 when j is straight ahead of i
        near = np.exp(reach / p.pedestrian_range)
        magnitude = p.pedestrian_strength * near * (p.anisotropy + (1 - p.anisotropy) * 0.5 * (1 + cos_phi))
        magnitude += p.body_stiffness * np.maximum(reach, 0.0)
        push = magnitude * normal
        if p.cooperation:
            # approaching pairs: each veers to the right of its own heading
            approaching = np.maximum(((v[None, :] - v[:, None]) * normal.conj()).real, 0.0)
            push += (p.cooperation * approaching * near) * (-1j * heading)[:, None]
        acc += push.sum(axis=1)

        # pedestrian-wall: offset from the closest point of each segment
        rel = z[:, None] - self.wall_start
        along = np.clip((rel * self.wall_vector.conj()).real / np.abs(self.wall_vector) ** 2, 0.0, 1.0)
        away = rel - along * self.wall_vector
        wall_dist = np.abs(away)
        wall_reach = radius[:, None] - wall_dist
        wall_magnitude = p.wall_strength * np.exp(wall_reach / p.wall_range) + p.body_stiffness * np.maximum(wall_reach, 0.0)
        acc += (wall_magnitude / np.maximum(wall_dist, 1e-9) * away).sum(axis=1)
        return acc

    def step(self, pos: np.ndarray, vel: np.ndarray, desired: np.ndarray, radius: np.ndarray,
             dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Positions and velocities [n, 2] after ``dt`` seconds (semi-implicit Euler sub-steps, capped speeds)."""
        h = dt / self.p.substeps
        z, v, w = pos[:, 0] + 1j * pos[:, 1], vel[:, 0] + 1j * vel[:, 1], desired[:, 0] + 1j * desired[:, 1]
        cap = np.minimum(self.p.max_speed_factor * np.abs(w), self.p.max_speed)
        for _ in range(self.p.substeps):
            v = v + h * self.accelerations(z, v, w, radius)
            v = v * np.minimum(1.0, cap / np.maximum(np.abs(v), 1e-9))
            z = z + h * v
        return np.stack([z.real, z.imag], -1), np.stack([v.real, v.imag], -1)
