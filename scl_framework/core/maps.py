"""Occupancy maps of the static environment, and their ROS map_server files.

Internal convention: ``occupied[row, col]`` is a boolean grid whose row 0 is the
*lowest* y (the world's y axis grows with the row index), cell (0, 0) has its
lower-left corner at ``origin`` and cells are ``resolution`` metres square.

ROS map_server files (a YAML beside a PNG or PGM image) store row 0 at the top
of the image, i.e. the largest y; :func:`load_ros_map` and :func:`save_ros_map`
flip accordingly. Black pixels are occupied (``negate: 0``).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from scl_framework.core.atomic import write_atomic


class MapError(ValueError):
    """A map file that cannot be read; the message names the file and the reason."""


@dataclass(frozen=True)
class OccupancyMap:
    """A boolean occupancy grid in world coordinates (see module docstring)."""

    occupied: np.ndarray
    resolution: float
    origin: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        occ = np.asarray(self.occupied, dtype=bool)
        if occ.ndim != 2:
            raise ValueError(f"occupancy grid must be 2-D, got shape {occ.shape}")
        if not self.resolution > 0:
            raise ValueError(f"map resolution must be positive, got {self.resolution}")
        object.__setattr__(self, "occupied", occ)
        object.__setattr__(self, "origin", (float(self.origin[0]), float(self.origin[1])))

    @staticmethod
    def empty(width_m: float = 1.0, height_m: float = 1.0, resolution: float = 0.1,
              origin: tuple[float, float] = (0.0, 0.0)) -> "OccupancyMap":
        """A map with nothing occupied (used when a stream comes without a map)."""
        shape = (max(1, round(height_m / resolution)), max(1, round(width_m / resolution)))
        return OccupancyMap(np.zeros(shape, bool), resolution, origin)

    @property
    def shape(self) -> tuple[int, int]:
        return self.occupied.shape

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) in metres."""
        rows, cols = self.occupied.shape
        x0, y0 = self.origin
        return x0, x0 + cols * self.resolution, y0, y0 + rows * self.resolution

    def world_to_cell(self, points: np.ndarray) -> np.ndarray:
        """[..., 2] world points -> [..., 2] integer (row, col); may lie outside the grid."""
        pts = np.asarray(points, dtype=np.float64)
        row, col = self._cell_floor(pts[..., 0], pts[..., 1])
        return np.stack([row, col], axis=-1).astype(np.int64)

    def is_occupied(self, points: np.ndarray, outside: bool = False) -> np.ndarray:
        """Occupancy at [..., 2] world points; points off the map get ``outside``."""
        pts = np.asarray(points, dtype=np.float64)
        return self.is_occupied_xy(pts[..., 0], pts[..., 1], outside)

    def is_occupied_xy(self, x: np.ndarray, y: np.ndarray, outside: bool = False) -> np.ndarray:
        """:meth:`is_occupied` at points given as two coordinate arrays of one shape.

        The grid-patch hot path (72 000 points a frame for 20 pedestrians): no [..., 2]
        stack, no integer cast before the bounds test, one flat gather instead of a
        masked fancy index.
        """
        row, col = self._cell_floor(x, y)
        rows, cols = self.occupied.shape
        inside = (row >= 0) & (row < rows) & (col >= 0) & (col < cols)
        flat = np.where(inside, row * cols + col, 0).astype(np.intp)  # exact: integers far below 2**53
        occupied = self._flat_occupied[flat]
        return occupied | ~inside if outside else occupied & inside

    def _cell_floor(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(row, col) of the cells holding world points, as floats (floor of the scaled offset)."""
        return (np.floor((np.asarray(y, np.float64) - self.origin[1]) / self.resolution),
                np.floor((np.asarray(x, np.float64) - self.origin[0]) / self.resolution))

    def any_occupied_near(self, points: np.ndarray, radius: float) -> np.ndarray:
        """[n] whether the square of half-side ``radius`` (plus one cell) around each of the
        [n, 2] ``points`` may hold an occupied cell (never False where one does).

        O(1) per point with a summed-area table, so that a pedestrian in free space skips
        the sampling of its patch altogether.
        """
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        finite = np.isfinite(pts).all(1)
        pts = np.where(finite[:, None], pts, 0.0)
        rows, cols = self.occupied.shape
        lo_row, lo_col = self._cell_floor(pts[:, 0] - radius, pts[:, 1] - radius)
        hi_row, hi_col = self._cell_floor(pts[:, 0] + radius, pts[:, 1] + radius)
        r0, c0 = (np.clip(v - 1, 0, n).astype(np.intp) for v, n in ((lo_row, rows), (lo_col, cols)))
        r1, c1 = (np.clip(v + 2, 0, n).astype(np.intp) for v, n in ((hi_row, rows), (hi_col, cols)))
        table = self._summed_area
        count = table[r1, c1] - table[r0, c1] - table[r1, c0] + table[r0, c0]
        return (count > 0) | ~finite  # a non-finite point: unknown, so maybe

    @cached_property
    def _summed_area(self) -> np.ndarray:
        """[rows + 1, cols + 1] occupied-cell counts of every [0, r) x [0, c) block (once per map)."""
        table = np.zeros((self.occupied.shape[0] + 1, self.occupied.shape[1] + 1), np.int64)
        table[1:, 1:] = self.occupied.cumsum(0, dtype=np.int64).cumsum(1)
        return table

    @cached_property
    def _flat_occupied(self) -> np.ndarray:
        """The grid as one contiguous row-major vector (computed once per map)."""
        return np.ascontiguousarray(self.occupied).reshape(-1)


def _parse_simple_yaml(path: Path) -> dict:
    """Read a map_server YAML file as a mapping."""
    import yaml  # mlflow depends on PyYAML, so it is always installed

    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise MapError(f"{path}: not valid YAML ({str(exc).splitlines()[0]})") from None
    if not isinstance(data, dict):
        raise MapError(f"{path}: expected a mapping of map_server keys")
    return data


def load_ros_map(yaml_path: str | Path) -> OccupancyMap:
    """Read a ROS map_server map (YAML + PNG/PGM image)."""
    from PIL import Image

    path = Path(yaml_path)
    if not path.is_file():
        raise MapError(f"{path}: map file not found")
    meta = _parse_simple_yaml(path)
    for key in ("image", "resolution", "origin"):
        if key not in meta:
            raise MapError(f"{path}: missing key '{key}'")
    image_path = (path.parent / str(meta["image"])).resolve()
    if not image_path.is_file():
        raise MapError(f"{path}: image '{meta['image']}' not found at {image_path}")
    try:
        resolution = float(meta["resolution"])
        origin = [float(v) for v in meta["origin"]][:2]
        negate = int(meta.get("negate", 0))
        occupied_thresh = float(meta.get("occupied_thresh", 0.65))
    except (TypeError, ValueError) as exc:
        raise MapError(f"{path}: bad value ({exc})") from None
    if resolution <= 0:
        raise MapError(f"{path}: resolution must be positive, got {resolution}")
    try:
        pixels = np.asarray(Image.open(image_path).convert("L"), dtype=np.float64) / 255.0
    except OSError as exc:
        raise MapError(f"{image_path}: cannot read image ({exc})") from None
    occupancy_probability = pixels if negate else 1.0 - pixels
    occupied = occupancy_probability > occupied_thresh
    return OccupancyMap(occupied[::-1].copy(), resolution, (origin[0], origin[1]))


def save_ros_map(occupancy: OccupancyMap, yaml_path: str | Path) -> Path:
    """Write ``occupancy`` as ``<name>.yaml`` + ``<name>.png`` (map_server format)."""
    from PIL import Image

    path = Path(yaml_path)
    path.parent.mkdir(parents=True, exist_ok=True)
    image_path = path.with_suffix(".png")
    pixels = np.where(occupancy.occupied[::-1], 0, 254).astype(np.uint8)
    write_atomic(image_path, lambda stream: Image.fromarray(pixels, mode="L").save(stream, format="PNG"))
    x0, y0 = occupancy.origin
    write_atomic(path, f"image: {image_path.name}\n"
                       f"resolution: {occupancy.resolution}\n"
                       f"origin: [{x0}, {y0}, 0.0]\n"
                       "negate: 0\n"
                       "occupied_thresh: 0.65\n"
                       "free_thresh: 0.196\n")
    return path
