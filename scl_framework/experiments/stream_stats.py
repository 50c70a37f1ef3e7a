"""What a pedestrian stream looks like, in the figures used to match the paper's environments.

For each tracks file (read like ``scl stream --tracks``: the same ``--columns`` and
``--time-unit``, resampled to 5 Hz), one row of:

- ``speed_mean``, ``speed_std``: the reported speed over every sample (m/s);
- ``heading_change_median``, ``heading_change_p90``: the turn rate between consecutive samples
  of a track, both faster than 0.2 m/s (rad/s; slow samples have no meaningful heading);
- ``concurrent``: the mean number of pedestrians per frame;
- ``track_length_median``: a track's span from its first to its last sample (s);
- ``cv_ade``, ``cv_fde``: the constant-velocity prediction's errors at 3 s, with the reported
  velocity, from a window start every second of each track segment without gaps (m);
- ``grid_occupied_share``, ``grid_wall_share``: the map as the learner sees it, over every
  sample: the mean share of occupied cells in the 8 m ego patch (``GridPatches``' defaults), and
  the share of patches with any occupied cell. The map is ``map.yaml`` beside the tracks file
  (as ``scl simulate`` writes it) or ``--maps``; without one both are 0.

::

    python -m scl_framework.experiments.stream_stats run/tracks.csv other.csv --json stats.json
    python -m scl_framework.experiments.stream_stats run.csv --maps run_map.yaml
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Sequence

import numpy as np

from scl_framework.core.errors import USER_ERRORS, UserError
from scl_framework.core.frame import DT
from scl_framework.core.json_io import write_json
from scl_framework.core.maps import load_ros_map
from scl_framework.features.grid import GridPatches
from scl_framework.sources.recorded import parse_columns, read_tracks

KEYS = ("speed_mean", "speed_std", "heading_change_median", "heading_change_p90", "concurrent",
        "track_length_median", "cv_ade", "cv_fde", "grid_occupied_share", "grid_wall_share")
HORIZON = 15  # steps: 3 s at 5 Hz
WINDOW_STRIDE = 5  # steps: a window start every second
MOVING = 0.2  # m/s: slower samples have no heading


def _segments(frames) -> dict[int, list[tuple[np.ndarray, np.ndarray, np.ndarray]]]:
    """Per track id, its gap-free runs as (grid steps [m], positions [m, 2], velocities [m, 2])."""
    per_id: dict[int, list[tuple[int, np.ndarray, np.ndarray]]] = {}
    for frame in frames:
        k = round(frame.time / DT)
        for track, pos, vel in zip(frame.ids.tolist(), frame.positions, frame.velocities):
            per_id.setdefault(track, []).append((k, pos, vel))
    runs: dict[int, list[tuple[np.ndarray, np.ndarray, np.ndarray]]] = {}
    for track, samples in per_id.items():
        steps = np.array([s[0] for s in samples])
        pos, vel = np.array([s[1] for s in samples]), np.array([s[2] for s in samples])
        cuts = np.flatnonzero(np.diff(steps) != 1) + 1
        runs[track] = [(s, p, v) for s, p, v in zip(np.split(steps, cuts), np.split(pos, cuts), np.split(vel, cuts))]
    return runs


def grid_shares(frames, patches: GridPatches | None = None) -> tuple[float, float]:
    """(mean occupied share of the ego patch, share of patches with an occupied cell) over every sample."""
    patches = patches or GridPatches()
    occupied, walled, samples = 0.0, 0, 0
    for frame in frames:
        if len(frame):
            grid = patches.patches(frame)
            occupied += float(grid.mean(axis=(1, 2)).sum())
            walled += int(grid.any(axis=(1, 2)).sum())
            samples += len(frame)
    return (occupied / samples, walled / samples) if samples else (float("nan"), float("nan"))


def stream_stats(frames) -> dict[str, float]:
    """The figures of the module docstring for one stream of 0.2 s frames (NaN where undefined)."""
    frames = list(frames)
    counts = [len(f) for f in frames]
    occupied_share, wall_share = grid_shares(frames)
    runs = _segments(frames)
    speeds, turns, lengths, ade, fde = [], [], [], [], []
    for track_runs in runs.values():
        lengths.append((track_runs[-1][0][-1] - track_runs[0][0][0]) * DT)
        for _, pos, vel in track_runs:
            speed = np.hypot(vel[:, 0], vel[:, 1])
            speeds.append(speed)
            moving = (speed[1:] > MOVING) & (speed[:-1] > MOVING)
            angle = np.arctan2(vel[:, 1], vel[:, 0])
            change = np.abs(np.angle(np.exp(1j * np.diff(angle)))) / DT
            turns.append(change[moving])
            starts = np.arange(0, len(pos) - HORIZON, WINDOW_STRIDE)
            if len(starts):
                ahead = np.arange(1, HORIZON + 1)
                future = pos[starts[:, None] + ahead]  # [w, H, 2]
                guess = pos[starts, None] + vel[starts, None] * (ahead[:, None] * DT)
                error = np.hypot(*(future - guess).transpose(2, 0, 1))  # [w, H]
                ade.append(error.mean(axis=1))
                fde.append(error[:, -1])

    def pooled(parts: list[np.ndarray]) -> np.ndarray:
        return np.concatenate(parts) if parts else np.zeros(0)

    speed, turn, ade_all, fde_all = pooled(speeds), pooled(turns), pooled(ade), pooled(fde)
    nan = float("nan")
    return {
        "speed_mean": float(speed.mean()) if speed.size else nan,
        "speed_std": float(speed.std()) if speed.size else nan,
        "heading_change_median": float(np.median(turn)) if turn.size else nan,
        "heading_change_p90": float(np.percentile(turn, 90)) if turn.size else nan,
        "concurrent": float(np.mean(counts)) if counts else nan,
        "track_length_median": float(np.median(lengths)) if lengths else nan,
        "cv_ade": float(ade_all.mean()) if ade_all.size else nan,
        "cv_fde": float(fde_all.mean()) if fde_all.size else nan,
        "grid_occupied_share": occupied_share,
        "grid_wall_share": wall_share,
    }


def table(rows: dict[str, dict[str, float]]) -> str:
    """One aligned line per file."""
    head = ["file", "speed", "±", "turn med", "turn p90", "at once", "track s", "CV ADE", "CV FDE", "occupied",
            "walled"]
    lines = [[name] + [f"{row[k]:.2f}" for k in KEYS] for name, row in rows.items()]
    widths = [max(len(r[i]) for r in [head, *lines]) for i in range(len(head))]
    return "\n".join("  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths)))
                     for r in [head, *lines]) + "\n"


def _maps(files: Sequence[str], maps: str | None) -> list[Path | None]:
    """Each file's map: from ``--maps`` (one per file), else ``map.yaml`` beside it, else none."""
    if maps is None:
        return [beside if (beside := Path(name).parent / "map.yaml").is_file() else None for name in files]
    given = [Path(m) for m in maps.split(",")]
    if len(given) != len(files):
        raise UserError(f"--maps names {len(given)} map(s) for {len(files)} tracks file(s); give one per file")
    return given


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m scl_framework.experiments.stream_stats",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("files", nargs="+", metavar="FILE", help="tracks CSV files (e.g. scl simulate's tracks.csv)")
    parser.add_argument("--columns", help="column mapping time=COL,id=COL,x=COL,y=COL[,vx=COL,vy=COL]")
    parser.add_argument("--time-unit", default="s", choices=["s", "ms"], help="unit of the time column")
    parser.add_argument("--maps", help="comma-separated ROS map YAMLs, one per file (default: map.yaml beside each "
                                       "file, if there is one)")
    parser.add_argument("--json", metavar="OUT", help="also write the figures per file here")
    args = parser.parse_args(argv)
    try:
        columns = parse_columns(args.columns)
        maps = _maps(args.files, args.maps)
        rows = {}
        for name, map_file in zip(args.files, maps):
            occupancy = load_ros_map(map_file) if map_file else None
            recording = read_tracks(name, columns, args.time_unit, occupancy=occupancy)
            if not any(len(f) for f in recording.frames):
                raise UserError(f"{name}: no track samples")
            rows[name] = stream_stats(recording.frames)
    except USER_ERRORS as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(table(rows), end="")
    write_json(args.json, rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
