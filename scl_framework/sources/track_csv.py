"""The canonical track file: ``time,id,x,y,vx,vy``, one row per pedestrian per frame.

What ``scl simulate`` writes and the simplest thing ``scl stream`` reads
(seconds, integer track ids, metres, m/s; rows grouped by time in increasing
order). A frame without pedestrians has no rows, so it does not come back on
reading. Readers for other trackers' column layouts build on this one.
"""
from __future__ import annotations

import csv
import io
from pathlib import Path
from typing import Iterable

import numpy as np

from scl_framework.core.atomic import write_atomic
from scl_framework.core.errors import DataError
from scl_framework.core.frame import Frame
from scl_framework.core.maps import OccupancyMap

HEADER = ("time", "id", "x", "y", "vx", "vy")


def write_tracks_csv(frames: Iterable[Frame], path: str | Path) -> int:
    """Write ``frames`` to ``path`` (streaming, so a live source works); returns the number of rows."""
    rows = 0

    def write(stream) -> None:
        nonlocal rows
        out = io.TextIOWrapper(stream, newline="")
        out.write(",".join(HEADER) + "\n")
        for frame in frames:
            if len(frame):
                out.writelines(
                    f"{frame.time:.3f},{i},{x:.6f},{y:.6f},{vx:.6f},{vy:.6f}\n"
                    for i, (x, y), (vx, vy) in zip(frame.ids.tolist(), frame.positions.tolist(),
                                                    frame.velocities.tolist())
                )
                rows += len(frame)
        out.flush()
        out.detach()  # the stream stays open for write_atomic to sync

    write_atomic(path, write)
    return rows


def read_tracks_csv(path: str | Path, occupancy: OccupancyMap | None = None) -> list[Frame]:
    """Read a canonical track file into frames (one per distinct time), each carrying ``occupancy``."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: track file not found")
    frames: list[Frame] = []
    rows: list[tuple[float, int, float, float, float, float]] = []
    ids: set[int] = set()  # of the frame being read

    def flush() -> None:
        if rows:
            values = np.array(rows)
            frames.append(Frame(values[0, 0], values[:, 1].astype(np.int64), values[:, 2:4], values[:, 4:6], occupancy))
            rows.clear()
            ids.clear()

    with path.open(newline="") as handle:
        reader = csv.reader(handle)
        header = next(reader, None)
        if header is None or tuple(h.strip() for h in header) != HEADER:
            raise DataError(f"{path}: row 1: expected the header {','.join(HEADER)}, got {','.join(header or [])!r}")
        for number, fields in enumerate(reader, start=2):
            if not fields:
                continue
            try:
                if len(fields) != len(HEADER):
                    raise ValueError(f"expected {len(HEADER)} values, got {len(fields)}")
                time, track, *numbers = float(fields[0]), int(fields[1]), *map(float, fields[2:])
                if not np.isfinite([time, *numbers]).all():
                    raise ValueError("non-finite value")
            except ValueError as exc:
                raise DataError(f"{path}: row {number}: {exc}") from None
            if rows and time != rows[-1][0]:
                if time < rows[-1][0]:
                    raise DataError(f"{path}: row {number}: time {time} goes backwards (after {rows[-1][0]})")
                flush()
            if track in ids:
                raise DataError(f"{path}: row {number}: id {track} appears twice at time {time}")
            ids.add(track)
            rows.append((time, track, *numbers))
    flush()
    return frames
