"""How much an occupancy map changed: the Jaccard distance of two maps' occupied cells, in world space.

Two maps of different size, resolution or origin are compared on one grid that
covers both (the finer resolution); outside its own extent a map counts as free.
0.0: the same obstacles; 1.0: no occupied cell in common (or one map empty and
the other not). Two empty maps do not differ (0.0).
"""
from __future__ import annotations

import numpy as np

from scl_framework.core.maps import OccupancyMap


def map_change(before: OccupancyMap | None, after: OccupancyMap | None) -> float:
    """Jaccard distance of the occupied cells of ``before`` and ``after`` (see module docstring)."""
    if before is after or before is None or after is None:
        return 0.0
    if (before.shape == after.shape and before.resolution == after.resolution
            and before.origin == after.origin):
        a, b = before.occupied, after.occupied
    else:
        resolution = min(before.resolution, after.resolution)
        x0 = min(before.extent[0], after.extent[0])
        x1 = max(before.extent[1], after.extent[1])
        y0 = min(before.extent[2], after.extent[2])
        y1 = max(before.extent[3], after.extent[3])
        xs = x0 + (np.arange(max(1, round((x1 - x0) / resolution))) + 0.5) * resolution
        ys = y0 + (np.arange(max(1, round((y1 - y0) / resolution))) + 0.5) * resolution
        gx, gy = np.meshgrid(xs, ys)
        a = before.is_occupied_xy(gx, gy, outside=False)
        b = after.is_occupied_xy(gx, gy, outside=False)
    union = np.logical_or(a, b).sum()
    if union == 0:
        return 0.0
    return float(1.0 - np.logical_and(a, b).sum() / union)
