"""ETH/UCY scenes: the standard ``frame id x y`` files as streams of :class:`Frame` s.

Format (see ``scl_framework/data/eth_ucy/README.md``): one whitespace-separated
row per annotation, ``frame_id pedestrian_id x y``, metres, 10 frame ids =
0.4 s. Each pedestrian's track is resampled to the framework's 0.2 s step by
linear interpolation between consecutive annotations (the midpoints are new
rows; annotations further apart than one 0.4 s step are a gap: the track is
split there, not interpolated across). Velocities are backward differences
(:mod:`scl_framework.core.frame`); the first row of a track segment takes the
velocity of the second, which on a linear segment is the same. The scenes
have no maps, so frames carry no occupancy (an empty grid).

A frame is emitted at every 0.2 s step from the first to the last row, also
when nobody is visible, so that the aggregator sees no spurious time gaps.
"""
from __future__ import annotations

from pathlib import Path
from typing import Iterator

import numpy as np

import scl_framework
from scl_framework.core.errors import DataError
from scl_framework.core.frame import DT, Frame

FRAME_IDS_PER_STEP = 10
"""Frame ids between two annotations of a pedestrian (= 0.4 s)."""
ANNOTATION_DT = 0.4
DATA_DIR = Path(scl_framework.__file__).parent / "data" / "eth_ucy"
TRAIN_SCENES = ("biwi_hotel", "students001", "crowds_zara01", "crowds_zara02")
TEST_SCENES = ("biwi_eth", "students003", "crowds_zara03")
"""The seed paper's split (data README): train on HOTEL, UNIV-001, ZARA1, ZARA2; test on ETH, UNIV-003, ZARA3."""
PRETRAIN_SCENES = ("biwi_hotel", "students001", "crowds_zara01")
VALIDATION_SCENES = ("uni_examples", "crowds_zara02")
"""``scl pretrain``'s split: the paper's training scenes less ZARA2, which with the one file in
neither half of the paper's split validates every epoch (docs/pretraining.md)."""


def read_rows(path: str | Path) -> np.ndarray:
    """[N, 4] float64 rows (frame, id, x, y) of one file; malformed rows raise :class:`DataError`."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: scene file not found")
    rows = []
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        fields = line.split()
        if not fields:
            continue
        if len(fields) != 4:
            raise DataError(f"{path}: row {number}: expected 4 values (frame id x y), got {len(fields)}")
        try:
            values = [float(v) for v in fields]
        except ValueError:
            raise DataError(f"{path}: row {number}: not a number in {line.strip()!r}") from None
        if not all(np.isfinite(values)):
            raise DataError(f"{path}: row {number}: non-finite value in {line.strip()!r}")
        if values[0] != round(values[0]) or values[1] != round(values[1]):
            raise DataError(f"{path}: row {number}: frame and pedestrian ids must be integers")
        rows.append(values)
    if not rows:
        raise DataError(f"{path}: row 0: no data rows")
    return np.asarray(rows)


def resample(path: str | Path, rows: np.ndarray) -> np.ndarray:
    """Rows [N, 4] at 0.4 s -> [M, 6] rows (step index, id, x, y, vx, vy) at 0.2 s."""
    order = np.lexsort((rows[:, 0], rows[:, 1]))
    rows = rows[order]
    same_ped = rows[1:, 1] == rows[:-1, 1]
    frame_step = np.diff(rows[:, 0])
    if np.any(same_ped & (frame_step == 0)):
        bad = int(order[1:][same_ped & (frame_step == 0)][0]) + 1
        raise DataError(f"{path}: row {bad}: pedestrian {int(rows[bad - 1, 1])} annotated twice in one frame")
    joined = same_ped & (frame_step == FRAME_IDS_PER_STEP)  # consecutive annotations of one segment
    half = FRAME_IDS_PER_STEP // 2
    mids = (rows[:-1][joined] + rows[1:][joined]) / 2  # frame id lands on the half step
    samples = np.concatenate([rows, mids])
    samples = samples[np.lexsort((samples[:, 0], samples[:, 1]))]
    # segment starts: a new pedestrian or a gap before the sample
    step = np.round(samples[:, 0] / half).astype(np.int64)
    start = np.ones(len(samples), bool)
    start[1:] = (samples[1:, 1] != samples[:-1, 1]) | (step[1:] - step[:-1] != 1)
    segment = np.cumsum(start)
    lengths = np.bincount(segment)[segment]
    samples, step, start = samples[lengths > 1], step[lengths > 1], start[lengths > 1]
    velocity = np.zeros((len(samples), 2))
    velocity[1:] = np.diff(samples[:, 2:4], axis=0) / DT
    first = np.flatnonzero(start)
    velocity[first] = velocity[first + 1]
    return np.column_stack([step, samples[:, 1], samples[:, 2:4], velocity])


def frames_from_rows(samples: np.ndarray) -> Iterator[Frame]:
    """Resampled rows (step, id, x, y, vx, vy) -> one :class:`Frame` per 0.2 s step, in order."""
    if len(samples) == 0:
        return
    samples = samples[np.argsort(samples[:, 0], kind="stable")]
    steps = samples[:, 0].astype(np.int64)
    first, last = steps[0], steps[-1]
    bounds = np.searchsorted(steps, np.arange(first, last + 2))
    for k, (lo, hi) in enumerate(zip(bounds[:-1], bounds[1:])):
        chunk = samples[lo:hi]
        yield Frame((first + k) * DT, chunk[:, 1].astype(np.int64), chunk[:, 2:4], chunk[:, 4:6])


def load_scene(path: str | Path) -> list[Frame]:
    """All frames of one ETH/UCY file, resampled to 0.2 s (see module docstring)."""
    return list(frames_from_rows(resample(path, read_rows(path))))


def scene_path(data_dir: str | Path, scene: str) -> Path:
    """``DIR/<scene>.txt``; a missing scene names the file and the scenes that exist."""
    path = Path(data_dir) / f"{scene}.txt"
    if not path.is_file():
        known = ", ".join(sorted(p.stem for p in Path(data_dir).glob("*.txt"))) or "none"
        raise FileNotFoundError(f"{path}: scene '{scene}' not found; scenes in {data_dir}: {known}")
    return path
