"""How fast a bag's tracker topic is read: ``bag_read_rows_per_s`` of ``scl bench``.

A ROS 2 bag with MCAP storage holds ``messages`` ``spencer_tracking_msgs/TrackedPersons``
messages of 5 tracks each (5 pedestrians walking, in the map frame, at 5 Hz),
written untimed to a temporary folder; each repeat times
:func:`~scl_framework.sources.bag.read_bag_rows` on it: opening the bag, choosing
the topic, decoding every message and collecting its rows in the map frame (the
resampling to the 0.2 s grid, which a CSV file goes through too, is not
included). ``python -m scl_framework.experiments.bench_bag`` prints the rates.
"""
from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

TRACKS_PER_MESSAGE = 5


def _frames(messages: int):
    from scl_framework.core.frame import DT, Frame

    ids = np.arange(TRACKS_PER_MESSAGE)
    velocity = np.stack([np.full(TRACKS_PER_MESSAGE, 1.2), np.linspace(-0.2, 0.2, TRACKS_PER_MESSAGE)], 1)
    for k in range(messages):
        yield Frame((k + 1) * DT, ids, velocity * (k + 1) * DT + ids[:, None], velocity)


def bag_read_rows_per_s(messages: int = 20_000, repeats: int = 3) -> list[float]:
    """Rows per second of each of ``repeats`` reads of a ``messages``-message MCAP bag (module docstring)."""
    from scl_framework.sources.bag import read_bag_rows
    from scl_framework.sources.bag_write import write_bag

    with tempfile.TemporaryDirectory(prefix="scl-bench-bag-") as folder:
        path = write_bag(Path(folder) / "tracks", _frames(messages), "mcap")
        rates = []
        for _ in range(repeats):
            started = time.perf_counter()
            rows = read_bag_rows(path)
            rates.append(len(rows.ids) / (time.perf_counter() - started))
    return rates


if __name__ == "__main__":
    print(", ".join(f"{r:,.0f}" for r in bag_read_rows_per_s()), "rows/s")
