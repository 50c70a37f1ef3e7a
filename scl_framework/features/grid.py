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

:meth:`GridFeatures.many` embeds the pedestrians of many frames at once (the
offline aggregation of a whole task), in chunks of rows: the same patches, and
the encoder evaluated through its lookup tables
(:class:`~scl_framework.features.grid_encoder.LookupGridEncoder`), equal to the
per-frame embeddings within float rounding.
"""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from typing import Callable, Iterator, Sequence

import numpy as np
import torch
from tensordict import TensorDict

from scl_framework.core import schema
from scl_framework.features.ego_coordinates import heading
from scl_framework.features.social import FRAMES
from scl_framework.core.frame import Frame
from scl_framework.features.grid_encoder import GridEncoder, LookupGridEncoder
from scl_framework.core.maps import OccupancyMap

GRID = schema.OBS_GRID


class GridPatches:
    """``patches(frame) -> [n, cells, cells]`` bool occupancy around each pedestrian.

    Only what can hold an occupied cell is sampled: a pedestrian whose patch has no
    occupied map cell within its reach gets an all-free patch at once, and in the
    other patches so does every block of ``block`` x ``block`` cells (about 1.3 m)
    without one within its own reach (the map's summed-area test,
    :meth:`~scl_framework.core.maps.OccupancyMap.any_occupied_near`). The sampled
    cells are looked up as :meth:`~scl_framework.core.maps.OccupancyMap.is_occupied_xy`
    does, with the same floating-point operations on each cell centre (so the same
    cells), in place and with a border of ``outside`` cells instead of a bounds test.
    """

    def __init__(self, extent: float = 8.0, cells: int = 60, frame: str = "ego",
                 outside_occupied: bool = False) -> None:
        if frame not in FRAMES:
            raise ValueError(f"frame must be one of {FRAMES}, got {frame!r}")
        self.extent, self.cells, self.frame = float(extent), int(cells), frame
        self.outside_occupied = bool(outside_occupied)
        size = self.extent / self.cells
        self._centres = (np.arange(self.cells) + 0.5) * size - self.extent / 2
        """Cell centres along either axis of the patch: local (ahead, left) = (centres[col], centres[row])."""
        self._reach = self.extent / 2 * np.sqrt(2.0)
        """Half the patch's diagonal: no cell centre is farther from the pedestrian."""
        self.block = _block_cells(self.cells)
        blocks = self.cells // self.block
        self._block_centres = (np.arange(blocks) + 0.5) * (self.block * size) - self.extent / 2
        self._block_reach = self.block * size / 2 * np.sqrt(2.0)
        self._bordered: tuple[OccupancyMap | None, np.ndarray] = (None, np.zeros(0, bool))
        """The last map's grid with a border of ``outside`` cells, flattened (see :meth:`_look_up`)."""

    def patches(self, frame: Frame) -> np.ndarray:
        return self.patches_at(frame.positions, frame.velocities, frame.occupancy)

    def patches_at(self, positions: np.ndarray, velocities: np.ndarray,
                   occupancy: OccupancyMap | None) -> np.ndarray:
        """:meth:`patches` for [n, 2] positions and velocities on one map (rows of any frames)."""
        positions = np.asarray(positions, np.float64).reshape(-1, 2)
        velocities = np.asarray(velocities, np.float64).reshape(-1, 2)
        n = len(positions)
        patches = np.zeros((n, self.cells, self.cells), bool)
        if occupancy is None or n == 0:
            return patches
        finite = np.isfinite(positions).all(1)
        if self.outside_occupied:
            sampled = finite
            patches[~finite] = True  # nowhere: every cell is off the map
        else:  # a patch without an occupied cell within its reach stays all-free: no sampling
            sampled = finite & occupancy.any_occupied_near(positions, self._reach)
        if sampled.any():
            patches[sampled] = self._sample(positions[sampled], velocities[sampled], occupancy)
        return patches

    def _sample(self, positions: np.ndarray, velocities: np.ndarray, occupancy: OccupancyMap) -> np.ndarray:
        """[n, cells, cells] occupancy at the rotated cell centres of each pedestrian's patch.

        Block by block (class docstring); the products with the cell centres are
        [m, 1, block] and [m, block, 1] (a centre depends on its column or on its row
        alone), so only the sums are full-size."""
        n, b = len(positions), self.block
        k = self.cells // b
        angle = heading(velocities) if self.frame == "ego" else np.zeros(n)
        cos, sin = np.cos(angle), np.sin(angle)
        if self.outside_occupied or k == 1:  # every block (off the map counts as occupied)
            patch, block_row, block_col = (index.reshape(-1) for index in np.indices((n, k, k)))
        else:
            c, s, centres = cos[:, None, None], sin[:, None, None], self._block_centres
            x = c * centres[None, None, :] - s * centres[None, :, None] + positions[:, 0, None, None]
            y = s * centres[None, None, :] + c * centres[None, :, None] + positions[:, 1, None, None]
            near = occupancy.any_occupied_near(np.stack([x, y], -1).reshape(-1, 2), self._block_reach)
            patch, block_row, block_col = np.nonzero(near.reshape(n, k, k))
        c, s = cos[patch, None, None], sin[patch, None, None]
        centres = self._centres.reshape(k, b)
        u, v = centres[block_col][:, None, :], centres[block_row][:, :, None]  # ahead by column, left by row
        x = c * u - s * v
        x += positions[patch, 0, None, None]
        y = s * u + c * v
        y += positions[patch, 1, None, None]
        blocks = np.zeros((n, k, k, b, b), bool)
        blocks[patch, block_row, block_col] = self._look_up(occupancy, x, y)
        return blocks.transpose(0, 1, 3, 2, 4).reshape(n, self.cells, self.cells)

    def _look_up(self, occupancy: OccupancyMap, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """``occupancy.is_occupied_xy(x, y, outside)`` for finite points, overwriting ``x`` and ``y``.

        The same cells (the same operations: ``floor((x - origin) / resolution)``), each
        clipped to one cell beyond the grid, where a border holds ``outside``."""
        rows, cols = occupancy.shape
        known, bordered = self._bordered
        if known is not occupancy:
            grid = np.full((rows + 2, cols + 2), self.outside_occupied)
            grid[1:-1, 1:-1] = occupancy.occupied
            bordered = grid.reshape(-1)
            self._bordered = (occupancy, bordered)
        for value, origin, size in ((x, occupancy.origin[0], cols), (y, occupancy.origin[1], rows)):
            np.subtract(value, origin, out=value)
            np.divide(value, occupancy.resolution, out=value)
            np.floor(value, out=value)
            np.clip(value, -1, size, out=value)
        y *= cols + 2
        y += x
        y += cols + 3  # cell (row, col) is at (row + 1) (cols + 2) + col + 1 of the bordered grid
        return bordered[y.astype(np.intp)]


def _block_cells(cells: int) -> int:
    """The side of the blocks a patch is sampled in: a divisor of ``cells`` near 10, else ``cells``."""
    for side in (10, 12, 8, 15, 6, 9, 11, 14, 7, 13, 5):
        if cells % side == 0 and side < cells:
            return side
    return cells


class GridFeatures:
    """``frame -> ("obs", "grid")`` [n, 64]: encoded occupancy patches (see module docstring)."""

    out_keys = [GRID]
    chunk_rows = 512
    """Rows embedded together by :meth:`many` (bounds its memory to ~50 MB)."""

    def __init__(self, encoder: GridEncoder, patcher: GridPatches | None = None) -> None:
        self.encoder = encoder.eval().requires_grad_(False)
        self.patcher = patcher or GridPatches()
        self._lookup: LookupGridEncoder | None = None
        """The encoder's lookup tables, built on the first :meth:`many` call (if it supports them)."""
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

    def many(self, frames: Sequence[Frame]) -> TensorDict:
        """The rows of all ``frames`` in order, [sum of n]: ``torch.cat([self(f) for f in frames])``
        within float rounding (module docstring). The previous call's embeddings that
        :meth:`embed` reuses are left as they are.

        Chunks of :attr:`chunk_rows` rows of one map are embedded by ``torch.get_num_threads()``
        worker threads of one intra-op thread each: the patches (numpy) and the tables (torch)
        both release the GIL, and independent chunks need no OpenMP barrier, which on a loaded
        machine waits for a descheduled partner thread at every one of the encoder's operations.
        """
        grid = torch.empty(sum(len(f) for f in frames), len(self._empty))
        chunks, start = [], 0
        for occupancy, positions, velocities in _rows_by_map(frames):
            for first in range(0, len(positions), self.chunk_rows):
                rows = slice(first, first + self.chunk_rows)
                chunks.append((start, positions[rows], velocities[rows], occupancy))
                start += len(positions[rows])
        if self._lookup is None and LookupGridEncoder.supports(self.encoder):
            self._lookup = LookupGridEncoder(self.encoder)
        encode = self._lookup or self.encoder

        def embed(chunk: tuple) -> tuple[int, torch.Tensor]:
            first, positions, velocities, occupancy = chunk
            return first, self._encode_rows(positions, velocities, occupancy, encode)

        threads = torch.get_num_threads()
        workers = min(threads, len(chunks))
        if workers <= 1:
            embedded = map(embed, chunks)
        else:
            pool = ThreadPoolExecutor(workers, thread_name_prefix="scl-grid",
                                      initializer=torch.set_num_threads, initargs=(1,))
            embedded = pool.map(embed, chunks)
        try:
            for first, chunk in embedded:
                grid[first:first + len(chunk)] = chunk
        finally:
            if workers > 1:
                pool.shutdown(wait=True, cancel_futures=True)
                torch.set_num_threads(threads)  # the count torch reports is process-wide: set it back
        return TensorDict({GRID: grid}, batch_size=[len(grid)])

    def _encode(self, frame: Frame) -> torch.Tensor:
        """[n, 64]: the encoder on the occupied patches, the cached embedding for all-free ones."""
        return self._encode_rows(frame.positions, frame.velocities, frame.occupancy, self.encoder)

    def _encode_rows(self, positions: np.ndarray, velocities: np.ndarray, occupancy: OccupancyMap | None,
                     encode: Callable[[torch.Tensor], torch.Tensor]) -> torch.Tensor:
        """[n, 64] for rows on one map: ``encode`` on the occupied patches, the cached embedding
        for all-free ones."""
        patches = self.patcher.patches_at(positions, velocities, occupancy)
        grid = self._empty.expand(len(positions), -1).clone()
        busy = patches.any(axis=(1, 2))
        if busy.any():
            with torch.no_grad():
                grid[torch.from_numpy(busy)] = encode(torch.from_numpy(patches[busy]).to(torch.float32))
        return grid


def _rows_by_map(frames: Sequence[Frame]) -> Iterator[tuple[OccupancyMap | None, np.ndarray, np.ndarray]]:
    """(map, [r, 2] positions, [r, 2] velocities) of each run of consecutive frames with one map."""
    start = 0
    while start < len(frames):
        end = start + 1
        while end < len(frames) and frames[end].occupancy is frames[start].occupancy:
            end += 1
        run = frames[start:end]
        yield (run[0].occupancy, np.concatenate([f.positions for f in run]).reshape(-1, 2),
               np.concatenate([f.velocities for f in run]).reshape(-1, 2))
        start = end


def _row_keys(frame: Frame) -> list[bytes]:
    """One hashable key per row: its position and velocity, bit for bit."""
    return [row.tobytes() for row in np.concatenate([frame.positions, frame.velocities], axis=1)]


def _rows(frame: Frame, mask: np.ndarray) -> Frame:
    """The rows of ``frame`` where ``mask`` is true (same time and map)."""
    return Frame(frame.time, frame.ids[mask], frame.positions[mask], frame.velocities[mask], frame.occupancy)
