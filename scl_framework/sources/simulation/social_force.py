"""A small vectorised Helbing-Molnar social force model with body radii.

Each pedestrian relaxes towards its desired velocity and is pushed away from
other pedestrians and from walls (polygon edges) by exponential repulsions,
plus a stiff body force when bodies touch (Helbing, Farkas & Vicsek 2000).
Interactions are weighted by an anisotropy factor (what is ahead matters more)
and, for cooperative crowds, a pedestrian with someone close ahead veers to
its right (so two approaching pedestrians pass each other on the same side). The published parameters (B = 0.08 m) need millisecond steps;
these are softer and longer-ranged, so that one semi-implicit Euler step per
0.2 s frame is stable (the stiffest term, body contact, has k * dt^2 = 2.4, below the limit
of 4) while bodies still keep apart.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np



@dataclass(frozen=True)
class SocialForceParameters:
    """Per-unit-mass parameters (accelerations in m/s^2, lengths in m, times in s)."""

    relaxation_time: float = 0.5
    pedestrian_strength: float = 4.0
    pedestrian_range: float = 0.5
    wall_strength: float = 5.0
    wall_range: float = 0.2
    body_stiffness: float = 60.0
    anisotropy: float = 0.3
    cooperation: float = 0.0
    max_speed_factor: float = 1.3
    max_speed: float = 2.4
    substeps: int = 1


class SocialForce:
    """Advances positions and velocities of a crowd among static wall segments.

    Internally points are complex numbers (x + iy): numpy then handles the
    [n, n] pair terms with half the array operations of an [n, n, 2] layout.
    """

    def __init__(self, segments: np.ndarray, parameters: SocialForceParameters = SocialForceParameters()):
        segments = np.asarray(segments, dtype=np.float64)
        self.wall_start = segments[:, 0, 0] + 1j * segments[:, 0, 1]
        self.wall_vector = (segments[:, 1, 0] - segments[:, 0, 0]) + 1j * (segments[:, 1, 1] - segments[:, 0, 1])
        self.wall_scale = 1.0 / np.abs(self.wall_vector) ** 2
        self.p = parameters

    def accelerations(self, z: np.ndarray, v: np.ndarray, desired: np.ndarray, contact: np.ndarray,
                      radius: np.ndarray) -> np.ndarray:
        """Total acceleration of every pedestrian (complex [n]) at positions ``z`` with velocities ``v``.

        ``contact`` [n, n] holds the sums of body radii, ``radius`` [n, 1] the radii.
        """
        p = self.p
        acc = (desired - v) * (1.0 / p.relaxation_time)

        # pedestrian-pedestrian: normal[i, j] is the unit vector from j to i
        diff = z[:, None] - z
        dist = np.abs(diff)
        np.fill_diagonal(dist, np.inf)
        normal = diff * (1.0 / dist)
        reach = contact - dist
        near = np.exp(reach * (1.0 / p.pedestrian_range))
        heading = v / (np.abs(v) + 1e-9)
        behind = (normal * heading.conj()[:, None]).real  # -1 when j is straight ahead of i
        # strength * (anisotropy + (1 - anisotropy) * (1 - behind) / 2), written as a - b * behind
        a = p.pedestrian_strength * 0.5 * (1.0 + p.anisotropy)
        b = p.pedestrian_strength * 0.5 * (1.0 - p.anisotropy)
        magnitude = near * (a - b * behind)
        magnitude += p.body_stiffness * np.maximum(reach, 0.0)
        acc += (magnitude * normal).sum(axis=1)
        if p.cooperation:
            # someone close ahead: veer to the right of one's own heading (two approaching pedestrians both do)
            ahead = near * np.maximum(-behind, 0.0)
            acc += (p.cooperation * ahead.sum(axis=1)) * (-1j * heading)

        # pedestrian-wall: away[i, k] is the offset from the closest point of segment k
        rel = z[:, None] - self.wall_start
        along = np.minimum(np.maximum((rel * self.wall_vector.conj()).real * self.wall_scale, 0.0), 1.0)
        away = rel - along * self.wall_vector
        wall_dist = np.abs(away)
        wall_reach = radius - wall_dist
        wall_magnitude = p.wall_strength * np.exp(wall_reach * (1.0 / p.wall_range))
        wall_magnitude += p.body_stiffness * np.maximum(wall_reach, 0.0)
        acc += (wall_magnitude / wall_dist * away).sum(axis=1)
        return acc

    def step(self, pos: np.ndarray, vel: np.ndarray, desired: np.ndarray, radius: np.ndarray,
             dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Positions and velocities [n, 2] after ``dt`` seconds (semi-implicit Euler sub-steps, capped speeds)."""
        h = dt / self.p.substeps
        z, v, w = (np.ascontiguousarray(a, dtype=np.float64).view(np.complex128)[:, 0] for a in (pos, vel, desired))
        cap = np.minimum(self.p.max_speed_factor * np.abs(w), self.p.max_speed)
        contact = radius[:, None] + radius
        for _ in range(self.p.substeps):
            v = v + h * self.accelerations(z, v, w, contact, radius[:, None])
            v *= np.minimum(1.0, cap / (np.abs(v) + 1e-9))
            z = z + h * v
        return z.view(np.float64).reshape(-1, 2), v.view(np.float64).reshape(-1, 2)
