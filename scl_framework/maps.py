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
from pathlib import Path

import numpy as np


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
        col = np.floor((pts[..., 0] - self.origin[0]) / self.resolution)
        row = np.floor((pts[..., 1] - self.origin[1]) / self.resolution)
        return np.stack([row, col], axis=-1).astype(np.int64)

    def is_occupied(self, points: np.ndarray, outside: bool = False) -> np.ndarray:
        """Occupancy at [..., 2] world points; points off the map get ``outside``."""
        cells = self.world_to_cell(points)
        rows, cols = self.occupied.shape
        inside = (cells[..., 0] >= 0) & (cells[..., 0] < rows) & (cells[..., 1] >= 0) & (cells[..., 1] < cols)
        result = np.full(cells.shape[:-1], outside, dtype=bool)
        result[inside] = self.occupied[cells[..., 0][inside], cells[..., 1][inside]]
        return result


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
    Image.fromarray(pixels, mode="L").save(image_path)
    x0, y0 = occupancy.origin
    path.write_text(
        f"image: {image_path.name}\n"
        f"resolution: {occupancy.resolution}\n"
        f"origin: [{x0}, {y0}, 0.0]\n"
        "negate: 0\n"
        "occupied_thresh: 0.65\n"
        "free_thresh: 0.196\n"
    )
    return path
