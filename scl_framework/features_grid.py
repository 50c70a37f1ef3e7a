"""The occupancy-grid feature: a patch of the static map around each pedestrian, encoded.

:class:`GridPatches` cuts an ``extent`` x ``extent`` metre patch (default 8 m,
``cells`` x ``cells`` = 60 x 60, ~0.13 m) centred on each pedestrian and, in
the ego frame, aligned with its heading (columns run along the heading, rows to
its left). Each cell takes the map's value at the cell centre (nearest-cell
resampling). **Outside the map is free** by default (``outside_occupied=False``):
streams without a map and ETH/UCY (no maps at all) then see the same empty grid
the model was pre-trained on; simulated environments draw their walls inside
the map. A frame without a map gives all-free patches.

:class:`GridFeatures` encodes the patches with the frozen
:class:`~scl_framework.grid_encoder.GridEncoder` at aggregation time, so
examples store the 64-d embedding ``("obs", "grid")`` and training never runs
the encoder. All-free patches (most of them in open spaces) share one cached
embedding instead of going through the encoder.
"""
from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDict

from scl_framework.ego_frame import heading
from scl_framework.features_social import FRAMES
from scl_framework.frames import Frame
from scl_framework.grid_encoder import GridEncoder

GRID = ("obs", "grid")


class GridPatches:
    """``patches(frame) -> [n, cells, cells]`` bool occupancy around each pedestrian."""

    def __init__(self, extent: float = 8.0, cells: int = 60, frame: str = "ego",
                 outside_occupied: bool = False) -> None:
        if frame not in FRAMES:
            raise ValueError(f"frame must be one of {FRAMES}, got {frame!r}")
        self.extent, self.cells, self.frame = float(extent), int(cells), frame
        self.outside_occupied = bool(outside_occupied)
        centres = (np.arange(self.cells) + 0.5) * (self.extent / self.cells) - self.extent / 2
        # local[row, col] = (ahead, left): columns along the heading, rows to the left
        self._local = np.stack(np.meshgrid(centres, centres, indexing="xy"), axis=-1)  # [cells, cells, 2]

    def patches(self, frame: Frame) -> np.ndarray:
        n = len(frame)
        if frame.occupancy is None or n == 0:
            return np.zeros((n, self.cells, self.cells), bool)
        angle = heading(frame.velocities) if self.frame == "ego" else np.zeros(n)
        c, s = np.cos(angle)[:, None, None], np.sin(angle)[:, None, None]
        u, v = self._local[..., 0], self._local[..., 1]
        world = np.stack([c * u - s * v, s * u + c * v], axis=-1) + frame.positions[:, None, None, :]
        return frame.occupancy.is_occupied(world, outside=self.outside_occupied)


class GridFeatures:
    """``frame -> ("obs", "grid")`` [n, 64]: encoded occupancy patches (see module docstring)."""

    out_keys = [GRID]

    def __init__(self, encoder: GridEncoder, patcher: GridPatches | None = None) -> None:
        self.encoder = encoder.eval().requires_grad_(False)
        self.patcher = patcher or GridPatches()
        with torch.no_grad():
            self._empty = self.encoder(torch.zeros(1, self.patcher.cells, self.patcher.cells))[0]

    def __call__(self, frame: Frame) -> TensorDict:
        patches = self.patcher.patches(frame)
        grid = self._empty.expand(len(frame), -1).clone()
        busy = patches.reshape(len(frame), -1).any(1)
        if busy.any():
            with torch.no_grad():
                grid[torch.from_numpy(busy)] = self.encoder(torch.from_numpy(patches[busy].astype(np.float32)))
        return TensorDict({GRID: grid}, batch_size=[len(frame)])
