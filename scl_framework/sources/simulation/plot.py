"""A picture of a stream for a person: the occupancy map with every track drawn on it."""
from __future__ import annotations

from pathlib import Path
from typing import Iterable

import numpy as np

from scl_framework.core.atomic import save_figure
from scl_framework.core.frame import Frame
from scl_framework.core.maps import OccupancyMap


def plot_trajectories(frames: Iterable[Frame], occupancy: OccupancyMap, path: str | Path,
                      title: str = "", size_inches: float = 6.0, dpi: int = 100) -> Path:
    """Write a PNG of the map (grey = occupied) with one line per track id and a dot at its start."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tracks: dict[int, list[np.ndarray]] = {}
    for frame in frames:
        for track_id, position in zip(frame.ids.tolist(), frame.positions):
            tracks.setdefault(track_id, []).append(position)
    x_min, x_max, y_min, y_max = occupancy.extent
    aspect = (y_max - y_min) / (x_max - x_min)
    fig, ax = plt.subplots(figsize=(size_inches, size_inches * aspect + 0.4))
    ax.imshow(occupancy.occupied, origin="lower", extent=occupancy.extent, cmap="Greys", vmin=0, vmax=1.6,
              interpolation="nearest")
    colours = plt.get_cmap("tab20")
    for k, points in enumerate(tracks.values()):
        xy = np.asarray(points)
        ax.plot(xy[:, 0], xy[:, 1], lw=0.7, color=colours(k % 20), alpha=0.8)
        ax.plot(xy[0, 0], xy[0, 1], "o", ms=2.5, color=colours(k % 20))
    ax.set_xlim(x_min, x_max), ax.set_ylim(y_min, y_max), ax.set_aspect("equal")
    ax.set_xlabel("x [m]"), ax.set_ylabel("y [m]")
    if title:
        ax.set_title(title, fontsize=10)
    fig.tight_layout()
    path = save_figure(fig, path, dpi=dpi)
    plt.close(fig)
    return path
