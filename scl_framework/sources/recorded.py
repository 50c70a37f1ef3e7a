"""Recorded tracker output (CSV) -> frames on the framework's 0.2 s grid, and tasks.

A tracker file has one row per tracked pedestrian per sample. Its columns are
named by a mapping ``time=COL,id=COL,x=COL,y=COL[,vx=COL,vy=COL]`` (default:
the canonical ``time,id,x,y,vx,vy``); other columns are ignored. Times are in
seconds or milliseconds (``time_unit``), positions in metres.

Resampling: every track is brought to the grid ``t = k * DT`` (any rate that
is a multiple of 5 Hz hits the grid exactly; an irregular one is linearly
interpolated between the two samples around each grid time). Samples more
than ``max_gap`` seconds apart are never bridged: the track breaks there.
Without velocity columns, velocities are the backward difference of the
resampled positions (the :mod:`scl_framework.core.frame` convention), so a
segment's first grid point, which has no predecessor, is dropped.

Defects, each with a defined outcome counted in :attr:`Recording.stats`:
a row that is not numbers (wrong field count, text) -> :class:`DataError`
naming file, row and reason; a missing column -> :class:`DataError` naming
file and column; NaN/inf values -> row dropped (``non_finite``); one id twice
at one time -> all those rows dropped (``duplicate_id``); a row earlier than
an earlier row of the file -> dropped (``time_backwards``). Implausible jumps
are left to :class:`~scl_framework.pipeline.aggregation.TaskAggregator`, which drops
them when the examples are made.

Tasks: each file is one task, or ``task_length`` cuts a file into
``round(span / task_length)`` consecutive tasks of that many seconds (the last
one takes the rest, so no short remainder is left over). Within a task, the last ``val_fraction`` of its
time span is held out as the validation stream (split by time: validation
examples never overlap training windows). The held-out segment yields a window
starting every ``val_stride`` seconds of each track (default 1 s), all of them
kept: recorded data is finite, and non-overlapping windows alone left a 90 s
recording with 5-9 validation windows per task.
"""
from __future__ import annotations

import csv
import math
import re
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Iterator, Mapping, Sequence

import numpy as np

from scl_framework.core.errors import DataError, UserError
from scl_framework.core.frame import DT, Frame
from scl_framework.core.maps import OccupancyMap, load_ros_map
from scl_framework.sources.tasks import TaskSpec

REQUIRED = ("time", "id", "x", "y")
OPTIONAL = ("vx", "vy")
TIME_UNITS = {"s": 1.0, "ms": 1e-3}
_EPS = 1e-6


def parse_columns(text: str | None) -> dict[str, str]:
    """``"time=t,id=track,x=px,y=py"`` -> the full mapping.

    Unnamed fields keep their own name; velocity columns not named explicitly
    are optional (velocities are derived when the file has none).
    """
    mapping = {key: key for key in (*REQUIRED, *OPTIONAL)}
    if not text:
        return mapping
    given: dict[str, str] = {}
    for part in (p.strip() for p in text.split(",") if p.strip()):
        key, sep, column = part.partition("=")
        key, column = key.strip(), column.strip()
        if not sep or not column:
            raise UserError(f"--columns: expected FIELD=COLUMN, got '{part}'")
        if key not in mapping:
            raise UserError(f"--columns: unknown field '{key}'; known: {', '.join(mapping)}")
        given[key] = column
    if ("vx" in given) != ("vy" in given):
        raise UserError("--columns: give both vx and vy, or neither")
    mapping.update(given)
    return mapping


@dataclass
class Recording:
    """One tracker file on the 0.2 s grid: ``frames[k]`` is at time ``(k0 + k) * DT``."""

    path: Path
    frames: list[Frame]
    stats: Counter = field(default_factory=Counter)

    @property
    def start(self) -> float:
        return self.frames[0].time if self.frames else 0.0

    @property
    def end(self) -> float:
        return self.frames[-1].time if self.frames else 0.0

    def between(self, start: float, stop: float) -> Iterator[Frame]:
        """The frames with ``start <= time < stop``."""
        return (f for f in self.frames if start - _EPS <= f.time < stop - _EPS)


def read_tracks(path: str | Path, columns: Mapping[str, str] | None = None, time_unit: str = "s",
                occupancy: OccupancyMap | None = None, max_gap: float = 0.5, dt: float = DT) -> Recording:
    """Read one tracker CSV and resample it to ``dt`` (see module docstring)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: tracks file not found")
    if time_unit not in TIME_UNITS:
        raise UserError(f"unknown time unit '{time_unit}'; known: {', '.join(TIME_UNITS)}")
    mapping = dict(parse_columns(None) if columns is None else columns)
    stats: Counter = Counter()
    times, ids, values = _read_rows(path, mapping, stats)
    return recording_from_rows(path, times * TIME_UNITS[time_unit], ids, values, stats, occupancy, max_gap, dt)


def recording_from_rows(path: Path, times: np.ndarray, ids: np.ndarray, values: np.ndarray, stats: Counter,
                        occupancy: OccupancyMap | None = None, max_gap: float = 0.5, dt: float = DT) -> Recording:
    """Rows of any tracker source (``times`` [N] s, integer ``ids`` [N], ``values`` [N, 2] positions or
    [N, 4] positions and velocities) -> a :class:`Recording` on the ``dt`` grid, exactly as
    :func:`read_tracks` makes one from a CSV file (defects dropped and counted in ``stats``)."""
    keep = _drop_bad_rows(times, ids, values, stats)
    times, ids, values = times[keep], ids[keep], values[keep]
    has_vel = values.shape[1] == 4
    grid: dict[int, list[tuple[int, np.ndarray, np.ndarray]]] = {}
    for track in np.unique(ids):
        rows = np.flatnonzero(ids == track)
        rows = rows[np.argsort(times[rows], kind="stable")]
        for k, pos, vel in _resample(times[rows], values[rows], has_vel, dt, max_gap):
            grid.setdefault(k, []).append((int(track), pos, vel))
    if occupancy is None:
        occupancy = _empty_map(values[:, :2])
    frames = []
    if grid:
        for k in range(min(grid), max(grid) + 1):
            entries = grid.get(k, [])
            if entries:
                frames.append(Frame(k * dt, np.array([e[0] for e in entries]), np.array([e[1] for e in entries]),
                                    np.array([e[2] for e in entries]), occupancy))
            else:
                frames.append(Frame.empty(k * dt, occupancy))
    stats["frames"] = len(frames)
    return Recording(path, frames, stats)


def _read_rows(path: Path, mapping: Mapping[str, str], stats: Counter
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    with path.open(newline="") as handle:
        reader = csv.reader(handle)
        header = next(reader, None)
        if header is None:
            raise DataError(f"{path}: empty file (expected a header row)")
        header = [h.strip() for h in header]
        wanted = [f for f in (*REQUIRED, *OPTIONAL) if f in mapping]
        index = {}
        for name in wanted:
            if mapping[name] not in header:
                if name in OPTIONAL and mapping[name] == name and mapping.get("vx") == "vx":
                    continue  # default velocity columns are optional: derive velocities
                raise DataError(f"{path}: missing column '{mapping[name]}' (the {name} field); "
                                f"header has: {', '.join(header)}")
            index[name] = header.index(mapping[name])
        if ("vx" in index) != ("vy" in index):
            raise DataError(f"{path}: column '{mapping['vy' if 'vx' in index else 'vx']}' missing "
                            "(velocities need both vx and vy)")
        fields = ["time", "x", "y"] + (["vx", "vy"] if "vx" in index else [])
        labels: dict[str, int] = {}
        times, ids, values = [], [], []
        for row_number, row in enumerate(reader, start=2):
            if not row or all(not cell.strip() for cell in row):
                stats["blank_rows"] += 1
                continue
            if len(row) != len(header):
                raise DataError(f"{path}: row {row_number}: {len(row)} fields, the header has {len(header)}")
            try:
                numbers = [float(row[index[f]]) for f in fields]
            except ValueError as exc:
                raise DataError(f"{path}: row {row_number}: {exc}") from None
            ids.append(_track_id(row[index["id"]].strip(), labels))
            times.append(numbers[0])
            values.append(numbers[1:])
    stats["rows"] = len(times)
    width = len(fields) - 1
    return (np.array(times, np.float64), np.array(ids, np.int64),
            np.array(values, np.float64).reshape(-1, width))


def _track_id(text: str, labels: dict[str, int]) -> int:
    """Integer ids stay; any other label gets a number by order of first appearance."""
    try:
        value = float(text)
        if value.is_integer():
            return int(value)
    except ValueError:
        pass
    return labels.setdefault(text, -1 - len(labels))


def _drop_bad_rows(times: np.ndarray, ids: np.ndarray, values: np.ndarray, stats: Counter) -> np.ndarray:
    finite = np.isfinite(times) & np.isfinite(values).all(1)
    stats["non_finite"] += int((~finite).sum())
    running_max = np.maximum.accumulate(np.where(finite, times, -np.inf)) if len(times) else times
    backwards = finite & (times < running_max - _EPS)
    stats["time_backwards"] += int(backwards.sum())
    keep = finite & ~backwards
    pairs = np.stack([ids, np.round(np.where(keep, times, 0.0) / _EPS).astype(np.int64)], 1)[keep]
    _, inverse, counts = np.unique(pairs, axis=0, return_inverse=True, return_counts=True)
    duplicated = np.zeros(len(times), bool)
    duplicated[np.flatnonzero(keep)] = counts[inverse.reshape(-1)] > 1
    stats["duplicate_id"] += int(duplicated.sum())
    return keep & ~duplicated


def _resample(t: np.ndarray, values: np.ndarray, has_vel: bool, dt: float, max_gap: float
              ) -> Iterator[tuple[int, np.ndarray, np.ndarray]]:
    """One track's samples (sorted, unique times) -> (grid index, position, velocity)."""
    ks = np.arange(math.ceil(t[0] / dt - _EPS), math.floor(t[-1] / dt + _EPS) + 1)
    if len(ks) == 0:
        return
    g = ks * dt
    j = np.clip(np.searchsorted(t, g + _EPS, side="right") - 1, 0, len(t) - 1)
    exact = np.abs(t[j] - g) <= _EPS
    nxt = np.minimum(j + 1, len(t) - 1)
    bridged = ~exact & (nxt > j) & (t[nxt] - t[j] <= max_gap + _EPS)
    valid = exact | bridged
    w = np.where(bridged, (g - t[j]) / np.where(nxt > j, t[nxt] - t[j], 1.0), 0.0)[:, None]
    sampled = values[j] * (1 - w) + values[nxt] * w
    pos = sampled[:, :2]
    if has_vel:
        vel = sampled[:, 2:]
    else:
        vel = np.zeros_like(pos)
        vel[1:] = (pos[1:] - pos[:-1]) / dt
        valid = valid & np.concatenate([[False], valid[:-1]])  # needs the previous grid point
    for k, p, v, ok in zip(ks, pos, vel, valid):
        if ok:
            yield int(k), p, v


def _empty_map(positions: np.ndarray, margin: float = 5.0, resolution: float = 0.1,
               max_cells: int = 2000) -> OccupancyMap:
    """No map given: an empty grid covering the tracks (plus ``margin``), at most ``max_cells``
    a side (coarser cells for a huge extent: a stray 1e6 m coordinate must not allocate terabytes)."""
    finite = positions[np.isfinite(positions).all(1)] if len(positions) else positions
    if len(finite) == 0:
        return OccupancyMap.empty(resolution=resolution)
    low, high = finite.min(0) - margin, finite.max(0) + margin
    resolution = max(resolution, float((high - low).max()) / max_cells)
    return OccupancyMap.empty(high[0] - low[0], high[1] - low[1], resolution, (low[0], low[1]))


def _label(path: Path) -> str:
    """A task name from a file name (``square/tracks.csv``, as ``scl simulate`` writes: its folder),
    with only the characters MLflow metric keys allow."""
    stem = path.resolve().parent.name if path.stem == "tracks" else path.stem
    return re.sub(r"[^A-Za-z0-9_.-]", "_", stem) or "tracks"


def val_stride_steps(val_stride: float | None) -> int | None:
    """``val_stride`` seconds between validation window starts -> grid steps (None: non-overlapping)."""
    if val_stride is None:
        return None
    if not (math.isfinite(val_stride) and val_stride > 0):
        raise UserError(f"validation stride must be a positive number of seconds, got {val_stride}")
    return max(1, round(val_stride / DT))


def recorded_tasks(tracks: Sequence[str | Path], maps: Sequence[str | Path] | None = None,
                   columns: Mapping[str, str] | None = None, time_unit: str = "s",
                   task_length: float | None = None, val_fraction: float = 0.2, val_stride: float | None = 1.0
                   ) -> tuple[list[TaskSpec], dict[str, dict[str, int]]]:
    """Tasks from tracker files (see module docstring); also returns each file's ingestion counts.

    ``maps``: one ROS map per file, or one for all files, or none (an empty grid). ``val_stride``:
    seconds between the starts of a track's validation windows (default 1 s; None: non-overlapping
    windows, drawn down to ``RunConfig.val_size``).
    """
    stride = val_stride_steps(val_stride)
    if not tracks:
        raise UserError("--tracks: at least one file is needed")
    maps = list(maps or [])
    if maps and len(maps) not in (1, len(tracks)):
        raise UserError(f"--maps: give one map, or one per tracks file ({len(tracks)}), not {len(maps)}")
    if task_length is not None and not task_length > 0:
        raise UserError(f"--task-length must be positive, got {task_length}")
    if not 0 < val_fraction < 1:
        raise UserError(f"validation fraction must be in (0, 1), got {val_fraction}")
    tasks, stats = [], {}
    for index, path in enumerate(map(Path, tracks)):
        map_path = maps[index if len(maps) > 1 else 0] if maps else None
        occupancy = load_ros_map(map_path) if map_path else None
        recording = read_tracks(path, columns, time_unit, occupancy)
        if not recording.frames:
            raise DataError(f"{path}: no usable rows")
        stats[_label(path)] = dict(recording.stats)
        environment = {"tracks": [str(path.resolve())], "map": str(Path(map_path).resolve()) if map_path else None}
        tasks.extend(split_recording(recording, _label(path), task_length, val_fraction, stride, environment))
    return tasks, stats


def split_recording(recording: Recording, label: str, task_length: float | None, val_fraction: float,
                    stride: int | None, environment: dict | None = None) -> list[TaskSpec]:
    """One recording -> its tasks: the whole of it, or ``round(span / task_length)`` consecutive
    tasks (the last takes the rest), each with its last ``val_fraction`` held out. ``environment``
    describes where the recording came from (the run result's ``environments``); a task cut from a
    longer recording adds its ``span_s``."""
    span = recording.end + DT - recording.start
    length = span if task_length is None else task_length
    count = max(1, round(span / length))
    tasks = []
    for part in range(count):
        start = recording.start + part * length
        stop = recording.end + DT if part == count - 1 else start + length
        cut = start + (1 - val_fraction) * (stop - start)
        tasks.append(TaskSpec(
            name=label if count == 1 else f"{label}-t{part}",
            train_frames=lambda r=recording, a=start, b=cut: r.between(a, b),
            val_frames=lambda r=recording, a=cut, b=stop: r.between(a, b),
            val_stride=stride,
            environment=None if environment is None else
            {**environment, **({"span_s": [round(start, 6), round(stop, 6)]} if count > 1 else {})},
        ))
    return tasks


ID_OFFSET = 1 << 32
"""Added to the track ids of the k-th file of a multi-file stream, k times: two files' pedestrian 3
are two tracks."""


def back_to_back(parts: Sequence[Iterable[Frame]]) -> Iterator[Frame]:
    """Several recordings' frames as one stream: each part after the first shifted (by whole steps)
    to begin at least two steps after the previous one ended, so every track restarts between them
    (the aggregator's ``time_gap``), and its ids offset by ``ID_OFFSET`` per part."""
    end: float | None = None
    for index, frames in enumerate(parts):
        shift = None
        for frame in frames:
            if shift is None:
                shift = 0.0 if end is None or frame.time >= end + 2 * DT - _EPS else \
                    round((end + 2 * DT - frame.time) / DT) * DT
            if index or shift:
                frame = Frame(frame.time + shift, frame.ids + index * ID_OFFSET, frame.positions, frame.velocities,
                              frame.occupancy)
            end = frame.time
            yield frame


@dataclass(frozen=True)
class RecordedPlace:
    """Recordings of one place (a study's recorded environment): the tracker files, their map and
    format, and what validates them."""

    tracks: Sequence[str | Path]
    map: str | Path | None = None
    columns: Mapping[str, str] | None = None
    time_unit: str = "s"
    validation: Sequence[str | Path] = ()
    """Validation files (none: the last ``val_fraction`` of each file's span)."""
    val_fraction: float = 0.2
    val_stride: float | None = 1.0


def recording_task(name: str, place: RecordedPlace, key: str | None = None) -> TaskSpec:
    """One task made of the recordings of ``place``: training on every file (played back to
    back), validation on the validation files, or, without them, on the last ``val_fraction`` of
    each file's span. Files are read when the frames are asked for (a cached task is never read)."""
    tracks, map_path, columns, time_unit = place.tracks, place.map, place.columns, place.time_unit
    validation, val_fraction, val_stride = place.validation, place.val_fraction, place.val_stride
    if not 0 < val_fraction < 1:
        raise UserError(f"validation fraction must be in (0, 1), got {val_fraction}")
    stride = val_stride_steps(val_stride)

    def read(paths: Sequence[str | Path]) -> list[Recording]:
        occupancy = load_ros_map(map_path) if map_path else None
        recordings = [read_tracks(path, columns, time_unit, occupancy) for path in paths]
        for recording in recordings:
            if not recording.frames:
                raise DataError(f"{recording.path}: no usable rows")
        return recordings

    def cut(recording: Recording) -> float:
        return recording.start + (1 - val_fraction) * (recording.end + DT - recording.start)

    def train() -> Iterator[Frame]:
        recordings = read(tracks)
        if validation:
            return back_to_back([r.frames for r in recordings])
        return back_to_back([r.between(r.start, cut(r)) for r in recordings])

    def held_out() -> Iterator[Frame]:
        if validation:
            return back_to_back([r.frames for r in read(validation)])
        return back_to_back([r.between(cut(r), r.end + DT) for r in read(tracks)])

    environment = {"tracks": [str(Path(p).resolve()) for p in tracks],
                   "map": str(Path(map_path).resolve()) if map_path else None,
                   **({"validation": [str(Path(p).resolve()) for p in validation]} if validation else {})}
    return TaskSpec(name=name, train_frames=train, val_frames=held_out, key=key, val_stride=stride,
                    environment=environment)
