"""Global route guidance: a navigation field that points every pedestrian along its shortest path to a goal.

ORCA and the social force model only avoid what is close, so a pedestrian
heading straight for its goal can stall in front of a pillar. The field is a
dense roadmap: an 8-connected Dijkstra over the free cells of a grid (obstacles
inflated by the body radius plus a margin) gives every cell the next cell
towards the goal; a pedestrian steers at the cell ``lookahead`` metres further
along that shortest path, which takes it round obstacles on the shorter side.
Edges near obstacles cost extra (up to ``1 + comfort`` times their length
within ``comfort_distance``), so routes run through the middle of gaps rather
than hugging walls, where two pedestrians meeting head-on would deadlock.
"""
from __future__ import annotations

from typing import Callable

import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from scl_framework.core.maps import OccupancyMap


class NavigationField:
    """Steering targets on ``occupancy`` towards each goal region ``goals[g](points) -> bool``."""

    def __init__(self, occupancy: OccupancyMap, goals: list[Callable[[np.ndarray], np.ndarray]],
                 inflation: float, resolution: float = 0.2, lookahead: float = 1.5,
                 comfort: float = 2.0, comfort_distance: float = 1.5):
        x_min, x_max, y_min, y_max = occupancy.extent
        self.origin = np.array([x_min, y_min])
        self.resolution = resolution
        self.shape = rows_n, cols_n = round((y_max - y_min) / resolution), round((x_max - x_min) / resolution)
        rows, cols = np.indices(self.shape)
        centres = self.origin + (np.stack([cols, rows], -1).reshape(-1, 2) + 0.5) * resolution
        # clearance from the map's distance transform (to within a map cell)
        room_map = ndimage.distance_transform_edt(~occupancy.occupied) * occupancy.resolution
        room = room_map[tuple(np.clip(occupancy.world_to_cell(centres), 0, np.array(occupancy.shape) - 1).T)]
        free = room > inflation
        penalty = 1.0 + comfort * np.clip(1.0 - room / comfort_distance, 0.0, 1.0)

        # 8-connected graph over free cells, edge cost = centre distance times the mean penalty
        index = np.arange(free.size).reshape(self.shape)
        sources, targets, costs = [], [], []
        for dr, dc in ((0, 1), (1, 0), (1, 1), (1, -1)):
            a = index[:rows_n - dr, max(0, -dc):cols_n - max(0, dc)].ravel()
            b = index[dr:, max(0, dc):cols_n + min(0, dc)].ravel()
            keep = free[a] & free[b]
            sources.append(a[keep]), targets.append(b[keep])
            costs.append(np.hypot(dr, dc) * resolution * 0.5 * (penalty[a[keep]] + penalty[b[keep]]))
        graph = coo_matrix((np.concatenate(costs), (np.concatenate(sources), np.concatenate(targets))),
                           shape=(free.size, free.size)).tocsr()
        hops = max(1, round(lookahead / resolution))
        self.target = np.stack([self._route(graph, index, free & goal(centres), hops, centres) for goal in goals])

    def _route(self, graph, index: np.ndarray, goal: np.ndarray, hops: int, centres: np.ndarray) -> np.ndarray:
        """[cells, 2] steering target of every cell towards one goal region."""
        distance, toward, _ = dijkstra(graph, directed=False, indices=np.flatnonzero(goal),
                                       min_only=True, return_predecessors=True)
        cells = index.ravel()
        step = np.where(toward >= 0, toward, cells)  # goal cells (and cut-off ones) point at themselves
        target = cells
        for _ in range(hops):
            target = step[target]
        # cells off the roadmap (inside the inflation, or cut off) steer like their nearest reachable cell
        _, nearest = ndimage.distance_transform_edt(~np.isfinite(distance).reshape(self.shape), return_indices=True)
        return centres[target[index[nearest[0], nearest[1]].ravel()]]

    def cells(self, points: np.ndarray) -> np.ndarray:
        """Flat grid index of each [n, 2] point (clamped to the grid)."""
        col_row = np.floor((points - self.origin) / self.resolution).astype(np.int64)
        col = np.minimum(np.maximum(col_row[:, 0], 0), self.shape[1] - 1)  # np.clip is slow on small arrays
        row = np.minimum(np.maximum(col_row[:, 1], 0), self.shape[0] - 1)
        return row * self.shape[1] + col

    def targets(self, points: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """The steering target [n, 2] of each point towards its goal index: about ``lookahead`` ahead on its route."""
        return self.target[goal, self.cells(points)]
