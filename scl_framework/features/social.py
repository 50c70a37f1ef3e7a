"""The social feature: the n nearest other pedestrians, relative to the query pedestrian.

For pedestrian i and neighbour j the paper's vector is
``e_ij = [p_j - p_i, v_j - v_i]`` (4 values; the authors' code added distance
and bearing, which are functions of the first two and are left out here).
The neighbours are sorted by distance (a permutation-invariant ``sort``
attention); with fewer than n neighbours the nearest one is repeated, and a
pedestrian alone gets ``n`` copies of :data:`NEUTRAL`: a virtual neighbour
``NEUTRAL_DISTANCE`` metres straight behind, moving with the same velocity,
i.e. far away and not approaching (zeros would mean "someone exactly here").

Vectors are expressed in the query pedestrian's heading-aligned ego frame
(:mod:`scl_framework.features.ego_coordinates`), or in the world frame with ``frame="world"``.
All pedestrians of a frame are handled at once with [n, n] pairwise arrays, and
:meth:`SocialFeatures.many` handles many frames at once (frames of the same
pedestrian count stacked into [F, n, n] arrays): the offline aggregation of a
whole task.
"""
from __future__ import annotations

from collections import defaultdict
from typing import Sequence

import numpy as np
import torch
from tensordict import TensorDict

from scl_framework.core import schema
from scl_framework.features.ego_coordinates import heading, to_ego
from scl_framework.core.frame import Frame

SOCIAL = schema.OBS_SOCIAL
NEUTRAL_DISTANCE = 8.0
NEUTRAL = (-NEUTRAL_DISTANCE, 0.0, 0.0, 0.0)
FRAMES = ("ego", "world")


class SocialFeatures:
    """``frame -> ("obs", "social")`` [n, neighbours, 4]: (dx, dy, dvx, dvy) sorted by distance."""

    out_keys = [SOCIAL]

    def __init__(self, neighbours: int = 5, frame: str = "ego") -> None:
        if neighbours < 1:
            raise ValueError(f"neighbours must be at least 1, got {neighbours}")
        if frame not in FRAMES:
            raise ValueError(f"frame must be one of {FRAMES}, got {frame!r}")
        self.neighbours = int(neighbours)
        self.frame = frame

    chunk_frames = 256
    """Frames of one pedestrian count stacked together by :meth:`many` (bounds its memory)."""

    def vectors(self, positions: np.ndarray, velocities: np.ndarray) -> np.ndarray:
        """[..., n, 2] positions and velocities (one frame, or [F] frames of n pedestrians each)
        -> [..., n, neighbours, 4] social vectors (float64)."""
        positions, velocities = np.asarray(positions), np.asarray(velocities)
        n, k = positions.shape[-2], self.neighbours
        if n < 2:
            return np.broadcast_to(np.asarray(NEUTRAL), (*positions.shape[:-1], k, 4)).copy()
        dp = positions[..., None, :, :] - positions[..., :, None, :]  # [..., i, j, 2] = p_j - p_i
        dv = velocities[..., None, :, :] - velocities[..., :, None, :]
        distance = np.linalg.norm(dp, axis=-1)
        distance[..., np.arange(n), np.arange(n)] = np.inf
        order = np.argsort(distance, axis=-1, kind="stable")[..., : min(k, n - 1)]  # nearest first
        if order.shape[-1] < k:  # repeat the nearest to fill the n slots
            order = np.concatenate([order, np.repeat(order[..., :1], k - order.shape[-1], axis=-1)], axis=-1)
        rel_p = np.take_along_axis(dp, order[..., None], axis=-2)  # [..., n, k, 2]
        rel_v = np.take_along_axis(dv, order[..., None], axis=-2)
        if self.frame == "ego":
            angle = heading(velocities)
            rel_p, rel_v = to_ego(rel_p, angle), to_ego(rel_v, angle)
        return np.concatenate([rel_p, rel_v], axis=-1)

    def __call__(self, frame: Frame) -> TensorDict:
        social = self.vectors(frame.positions, frame.velocities).astype(np.float32)
        return TensorDict({SOCIAL: torch.from_numpy(social)}, batch_size=[len(frame)])

    def many(self, frames: Sequence[Frame]) -> TensorDict:
        """The rows of all ``frames`` in order, [sum of n]: the same values as
        ``torch.cat([self(f) for f in frames])``, frames of one pedestrian count at a time."""
        sizes = np.array([len(f) for f in frames], np.int64)
        starts = np.concatenate([[0], np.cumsum(sizes)])
        social = np.empty((int(starts[-1]), self.neighbours, 4), np.float32)
        by_size: dict[int, list[int]] = defaultdict(list)
        for index, size in enumerate(sizes.tolist()):
            if size:
                by_size[size].append(index)
        for n, indices in by_size.items():
            for first in range(0, len(indices), self.chunk_frames):
                chunk = indices[first:first + self.chunk_frames]
                positions = np.stack([frames[i].positions for i in chunk]).reshape(len(chunk), n, 2)
                velocities = np.stack([frames[i].velocities for i in chunk]).reshape(len(chunk), n, 2)
                rows = (starts[chunk][:, None] + np.arange(n)).reshape(-1)
                social[rows] = self.vectors(positions, velocities).reshape(-1, self.neighbours, 4)
        return TensorDict({SOCIAL: torch.from_numpy(social)}, batch_size=[len(social)])
