"""A ``nav_msgs/OccupancyGrid`` message -> the project's :class:`~scl_framework.core.maps.OccupancyMap`.

Cells are read as map_server reads an image: a value p in 0-100 is occupied
where p / 100 > ``occupied_thresh`` (0.65), and -1 (unknown) is not occupied,
exactly as an unknown grey pixel of a map_server image (the project's maps are
boolean). Row 0 of the grid is at the origin, as in the project's convention; the float32
resolution is read as its shortest decimal (0.05, as a map_server YAML gives it).
The origin's yaw is honoured: a rotated grid is resampled (nearest cell) onto an
axis-aligned grid of the same resolution covering it, in the map's frame.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from scl_framework.core.maps import OccupancyMap
from scl_framework.sources.tf_lookup import quaternion_yaw

OCCUPIED_THRESH = 0.65
"""map_server's default ``occupied_thresh``."""


def grid_to_map(msg: Any, occupied_thresh: float = OCCUPIED_THRESH) -> OccupancyMap:
    """The occupancy of one OccupancyGrid message (see module docstring)."""
    info = msg.info
    # the field is float32: its shortest decimal (0.05, not 0.0500000007) is the resolution meant
    width, height, resolution = int(info.width), int(info.height), float(str(np.float32(info.resolution)))
    data = np.asarray(msg.data, dtype=np.int16).reshape(height, width)
    occupied = (data >= 0) & (data / 100.0 > occupied_thresh)
    o = info.origin
    yaw = quaternion_yaw(o.orientation.x, o.orientation.y, o.orientation.z, o.orientation.w)
    return rotated_map(occupied, resolution, float(o.position.x), float(o.position.y), yaw)


def rotated_map(occupied: np.ndarray, resolution: float, x0: float, y0: float, yaw: float) -> OccupancyMap:
    """A grid whose cell (0, 0) has its corner at (x0, y0) and whose rows run along the direction
    ``yaw + 90 deg`` -> an axis-aligned map (the same one when ``yaw`` is 0)."""
    if abs(yaw) < 1e-12:
        return OccupancyMap(occupied, resolution, (x0, y0))
    rows, cols = occupied.shape
    c, s = np.cos(yaw), np.sin(yaw)
    corners = np.array([[0, 0], [cols, 0], [0, rows], [cols, rows]], np.float64) * resolution
    world = corners @ np.array([[c, s], [-s, c]]) + (x0, y0)
    low, high = world.min(0), world.max(0)
    shape = np.ceil((high - low) / resolution - 1e-9).astype(int)[::-1].clip(min=1)
    yy, xx = np.mgrid[0:shape[0], 0:shape[1]]
    wx = low[0] + (xx + 0.5) * resolution - x0
    wy = low[1] + (yy + 0.5) * resolution - y0
    gc = np.floor((c * wx + s * wy) / resolution).astype(int)  # back into the grid's own axes
    gr = np.floor((-s * wx + c * wy) / resolution).astype(int)
    inside = (gr >= 0) & (gr < rows) & (gc >= 0) & (gc < cols)
    out = np.zeros(shape, bool)
    out[inside] = occupied[gr[inside], gc[inside]]
    return OccupancyMap(out, resolution, (float(low[0]), float(low[1])))
