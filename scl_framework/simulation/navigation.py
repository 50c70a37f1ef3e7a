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

import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from scl_framework.simulation.geometry import clearance


class NavigationField:
    """Steering targets towards the goal region ``goal(points) -> bool`` among ``polygons``."""

    def __init__(self, polygons: list[np.ndarray], extent: tuple[float, float, float, float],
                 goal, inflation: float, resolution: float = 0.2, lookahead: float = 1.5,
                 comfort: float = 2.0, comfort_distance: float = 1.5):
        x_min, x_max, y_min, y_max = extent
        self.origin = np.array([x_min, y_min])
        self.resolution = resolution
        self.shape = (round((y_max - y_min) / resolution), round((x_max - x_min) / resolution))
        rows, cols = np.indices(self.shape)
        self.centres = self.origin + (np.stack([cols, rows], -1).reshape(-1, 2) + 0.5) * resolution
        room = clearance(self.centres, polygons)
        free = room > inflation
        penalty = 1.0 + comfort * np.clip(1.0 - room / comfort_distance, 0.0, 1.0)

        # 8-connected graph over free cells, edge length = centre distance
        index = np.arange(free.size).reshape(self.shape)
        free_grid = free.reshape(self.shape)
        sources, targets, lengths = [], [], []
        rows_n, cols_n = self.shape
        for dr, dc in ((0, 1), (1, 0), (1, 1), (1, -1)):
            a = index[:rows_n - dr, max(0, -dc):cols_n - max(0, dc)]
            b = index[dr:, max(0, dc):cols_n + min(0, dc)]
            a, b = a.ravel(), b.ravel()
            keep = free[a] & free[b]
            sources.append(a[keep]), targets.append(b[keep])
            lengths.append(np.hypot(dr, dc) * resolution * 0.5 * (penalty[a[keep]] + penalty[b[keep]]))
        graph = coo_matrix((np.concatenate(lengths), (np.concatenate(sources), np.concatenate(targets))),
                           shape=(free.size, free.size)).tocsr()
        goal_cells = np.flatnonzero(free & goal(self.centres))
        distance, toward, _ = dijkstra(graph, directed=False, indices=goal_cells,
                                       min_only=True, return_predecessors=True)
        reachable = np.isfinite(distance)
        step = np.where(toward >= 0, toward, index.ravel())  # goal cells point at themselves

        target = index.ravel()
        for _ in range(max(1, round(lookahead / resolution))):
            target = step[target]
        # cells off the roadmap (inside the inflation, or cut off) steer like their nearest reachable cell
        _, nearest = ndimage.distance_transform_edt(~reachable.reshape(self.shape), return_indices=True)
        nearest = index[nearest[0], nearest[1]].ravel()
        self.target = self.centres[target[nearest]]

    def cells(self, points: np.ndarray) -> np.ndarray:
        """Flat grid index of each [n, 2] point (clamped to the grid)."""
        col_row = np.floor((points - self.origin) / self.resolution).astype(np.int64)
        col = np.clip(col_row[:, 0], 0, self.shape[1] - 1)
        row = np.clip(col_row[:, 1], 0, self.shape[0] - 1)
        return row * self.shape[1] + col

    def targets(self, points: np.ndarray) -> np.ndarray:
        """The steering target [n, 2] of each point: a spot about ``lookahead`` ahead on its shortest path."""
        return self.target[self.cells(points)]
