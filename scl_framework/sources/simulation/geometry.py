"""Static geometry of a simulated environment: solid polygons, their edges, and their occupancy map.

Every obstacle and wall is a solid polygon given as a ``[k, 2]`` array of
vertices in counter-clockwise order (as ORCA expects). The social force model
uses the polygons' edges; the occupancy map is rasterised from the same
polygons, so what pedestrians avoid and what the map shows cannot drift apart.
"""
from __future__ import annotations

import numpy as np

from scl_framework.core.maps import OccupancyMap


def rectangle(x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    """The axis-aligned rectangle [x0, x1] x [y0, y1], counter-clockwise."""
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=np.float64)


def regular_polygon(center: tuple[float, float], across: float, sides: int = 8) -> np.ndarray:
    """A regular polygon measuring ``across`` metres between opposite flat sides, counter-clockwise."""
    circumradius = across / 2 / np.cos(np.pi / sides)
    angles = np.pi / sides + 2 * np.pi * np.arange(sides) / sides  # flat sides face the axes
    return np.asarray(center, dtype=np.float64) + circumradius * np.stack([np.cos(angles), np.sin(angles)], -1)


def edges(polygons: list[np.ndarray]) -> np.ndarray:
    """All polygon edges as segments, shape [m, 2 (start, end), 2 (x, y)] (m = 0 for open space)."""
    if not polygons:
        return np.zeros((0, 2, 2))
    return np.concatenate([np.stack([p, np.roll(p, -1, axis=0)], axis=1) for p in polygons])


def offsets_to_segments(points: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """Vectors from the closest point of each segment to each point, shape [n, m, 2]."""
    start, direction = segments[:, 0], segments[:, 1] - segments[:, 0]
    rel = points[:, None, :] - start[None]
    along = np.clip((rel * direction).sum(-1) / (direction**2).sum(-1), 0.0, 1.0)
    return rel - along[..., None] * direction


def inside(points: np.ndarray, polygons: list[np.ndarray]) -> np.ndarray:
    """Whether each [n, 2] point lies inside any of the polygons (even-odd rule per polygon)."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    result = np.zeros(len(points), dtype=bool)
    x, y = points[:, 0:1], points[:, 1:2]
    for polygon in polygons:
        a, b = polygon, np.roll(polygon, -1, axis=0)
        straddles = (a[:, 1] > y) != (b[:, 1] > y)
        with np.errstate(divide="ignore", invalid="ignore"):
            crossing_x = a[:, 0] + (y - a[:, 1]) * (b[:, 0] - a[:, 0]) / (b[:, 1] - a[:, 1])
        result |= (straddles & (x < crossing_x)).sum(axis=1) % 2 == 1
    return result


def clearance(points: np.ndarray, polygons: list[np.ndarray]) -> np.ndarray:
    """Signed distance of each point to the nearest polygon: negative inside an obstacle, inf without any."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    if not polygons:
        return np.full(len(points), np.inf)
    distance = np.linalg.norm(offsets_to_segments(points, edges(polygons)), axis=-1).min(axis=1)
    return np.where(inside(points, polygons), -distance, distance)


def rasterise(polygons: list[np.ndarray], extent: tuple[float, float, float, float],
              resolution: float = 0.1) -> OccupancyMap:
    """The occupancy map of ``extent`` (x_min, x_max, y_min, y_max) with every cell that a polygon touches occupied.

    Conservative on purpose, so that a point in a free cell is never inside an
    obstacle: a cell is occupied when its centre is inside a polygon or a
    polygon edge passes through it (edges sampled every quarter cell).
    """
    x_min, x_max, y_min, y_max = extent
    cols, rows = round((x_max - x_min) / resolution), round((y_max - y_min) / resolution)
    occupied = np.zeros((rows, cols), dtype=bool)
    for polygon in polygons:  # centres inside, tested only within the polygon's bounding box
        (c0, r0), (c1, r1) = np.floor((polygon.min(0) - (x_min, y_min)) / resolution).astype(int), \
            np.ceil((polygon.max(0) - (x_min, y_min)) / resolution).astype(int)
        c0, r0, c1, r1 = max(c0, 0), max(r0, 0), min(c1, cols), min(r1, rows)
        cc, rr = np.meshgrid(np.arange(c0, c1), np.arange(r0, r1))
        centres = np.stack([x_min + (cc.ravel() + 0.5) * resolution, y_min + (rr.ravel() + 0.5) * resolution], 1)
        occupied[rr.ravel()[inside(centres, [polygon])], cc.ravel()[inside(centres, [polygon])]] = True
    for start, end in edges(polygons):  # cells crossed by an edge
        samples = max(2, int(np.ceil(4 * np.linalg.norm(end - start) / resolution)) + 1)
        points = start + np.linspace(0.0, 1.0, samples)[:, None] * (end - start)
        cell = np.floor((points - (x_min, y_min)) / resolution).astype(int)
        keep = (cell[:, 0] >= 0) & (cell[:, 0] < cols) & (cell[:, 1] >= 0) & (cell[:, 1] < rows)
        occupied[cell[keep, 1], cell[keep, 0]] = True
    return OccupancyMap(occupied, resolution, (x_min, y_min))


def exposed_edges(polygons: list[np.ndarray], extent: tuple[float, float, float, float]) -> np.ndarray:
    """The edges [m, 2, 2] that face free space inside ``extent``: the walls a pedestrian can touch.

    Edges buried in another polygon or facing out of the map only cost time in the force computation.
    """
    segments = edges(polygons)
    direction = segments[:, 1] - segments[:, 0]
    outward = np.stack([direction[:, 1], -direction[:, 0]], -1) / np.linalg.norm(direction, axis=1, keepdims=True)
    probe = segments.mean(axis=1) + 1e-3 * outward
    x_min, x_max, y_min, y_max = extent
    within = (probe[:, 0] > x_min) & (probe[:, 0] < x_max) & (probe[:, 1] > y_min) & (probe[:, 1] < y_max)
    return segments[within & ~inside(probe, polygons)]
