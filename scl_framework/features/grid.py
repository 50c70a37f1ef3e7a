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
:class:`~scl_framework.features.grid_encoder.GridEncoder` at aggregation time, so
examples store the 64-d embedding ``("obs", "grid")`` and training never runs
the encoder. All-free patches (most of them in open spaces) share one cached
embedding instead of going through the encoder, and a pedestrian with no
occupied cell within the patch's reach (a summed-area-table test on the map)
is not even sampled. A pedestrian seen again with the same map, position and
velocity reuses the previous call's embedding: the live API embeds each
pedestrian once per frame, for aggregation and serving together.
"""
from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDict

from scl_framework.features.ego_coordinates import heading
from scl_framework.features.social import FRAMES
from scl_framework.core.frame import Frame
from scl_framework.features.grid_encoder import GridEncoder
from scl_framework.core.maps import OccupancyMap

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
        self._reach = self.extent / 2 * np.sqrt(2.0)
        """Half the patch's diagonal: no cell centre is farther from the pedestrian."""

    def patches(self, frame: Frame) -> np.ndarray:
        n = len(frame)
        patches = np.zeros((n, self.cells, self.cells), bool)
        if frame.occupancy is None or n == 0:
            return patches
        if self.outside_occupied:
            sampled = np.ones(n, bool)
        else:  # a patch without an occupied cell within its reach stays all-free: no sampling
            sampled = frame.occupancy.any_occupied_near(frame.positions, self._reach)
        if sampled.any():
            patches[sampled] = self._sample(frame.positions[sampled], frame.velocities[sampled], frame.occupancy)
        return patches

    def _sample(self, positions: np.ndarray, velocities: np.ndarray, occupancy: OccupancyMap) -> np.ndarray:
        """[n, cells, cells] occupancy at the rotated cell centres of each pedestrian's patch."""
        angle = heading(velocities) if self.frame == "ego" else np.zeros(len(positions))
        c, s = np.cos(angle)[:, None, None], np.sin(angle)[:, None, None]
        u, v = self._local[..., 0], self._local[..., 1]
        x = c * u - s * v + positions[:, 0, None, None]
        y = s * u + c * v + positions[:, 1, None, None]
        return occupancy.is_occupied_xy(x, y, outside=self.outside_occupied)


class GridFeatures:
    """``frame -> ("obs", "grid")`` [n, 64]: encoded occupancy patches (see module docstring)."""

    out_keys = [GRID]

    def __init__(self, encoder: GridEncoder, patcher: GridPatches | None = None) -> None:
        self.encoder = encoder.eval().requires_grad_(False)
        self.patcher = patcher or GridPatches()
        with torch.no_grad():
            self._empty = self.encoder(torch.zeros(1, self.patcher.cells, self.patcher.cells))[0]
        self._last: tuple[OccupancyMap | None, dict[bytes, torch.Tensor]] = (None, {})
        """The map and the embeddings by row key of the previous call (see :meth:`embed`)."""

    def __call__(self, frame: Frame) -> TensorDict:
        return TensorDict({GRID: self.embed(frame)}, batch_size=[len(frame)])

    def embed(self, frame: Frame) -> torch.Tensor:
        """[n, 64] embeddings; rows already embedded by the previous call are reused.

        An embedding is a function of the map, the position and the velocity alone, so a
        row of the previous call with the same map and the same (bit-identical) position
        and velocity has it already: the live API embeds every pedestrian once per frame,
        for the aggregated examples, and serving reuses it.
        """
        keys = _row_keys(frame)
        occupancy, previous = self._last
        known = previous if occupancy is frame.occupancy else {}
        missing = np.array([k not in known for k in keys], bool)
        if missing.all():
            grid = self._encode(frame)
        else:
            grid = torch.stack([known[k] if k in known else self._empty for k in keys])
            if missing.any():
                grid[torch.from_numpy(missing)] = self._encode(_rows(frame, missing))
        self._last = (frame.occupancy, dict(zip(keys, grid.clone())))  # one assignment; a copy the caller cannot edit
        return grid

    def _encode(self, frame: Frame) -> torch.Tensor:
        """[n, 64]: the encoder on the occupied patches, the cached embedding for all-free ones."""
        patches = self.patcher.patches(frame)
        grid = self._empty.expand(len(frame), -1).clone()
        busy = patches.reshape(len(frame), -1).any(1)
        if busy.any():
            with torch.no_grad():
                grid[torch.from_numpy(busy)] = self.encoder(torch.from_numpy(patches[busy].astype(np.float32)))
        return grid


def _row_keys(frame: Frame) -> list[bytes]:
    """One hashable key per row: its position and velocity, bit for bit."""
    return [row.tobytes() for row in np.concatenate([frame.positions, frame.velocities], axis=1)]


def _rows(frame: Frame, mask: np.ndarray) -> Frame:
    """The rows of ``frame`` where ``mask`` is true (same time and map)."""
    return Frame(frame.time, frame.ids[mask], frame.positions[mask], frame.velocities[mask], frame.occupancy)
