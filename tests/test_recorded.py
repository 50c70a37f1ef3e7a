"""Recorded tracker files: column mapping, time units, resampling to 0.2 s, maps, defects, `scl stream`."""
from __future__ import annotations

import csv
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from scl_framework.core.errors import DataError
from scl_framework.core.frame import DT
from scl_framework.core.maps import load_ros_map
from scl_framework.sources.recorded import parse_columns, read_tracks, recorded_tasks

def write_pgm_map(directory, ascii_pgm: bool = False):
    """A 40 x 40 map at 0.5 m whose left column is a wall; P5 (binary) or P2 (ASCII) PGM."""
    pixels = np.full((40, 40), 254, np.uint8)
    pixels[:, 0] = 0
    pixels[0, :] = 0  # top row = largest y
    image = directory / ("map_ascii.pgm" if ascii_pgm else "map.pgm")
    if ascii_pgm:
        image.write_text("P2\n40 40\n255\n" + "\n".join(" ".join(map(str, row)) for row in pixels) + "\n")
    else:
        from PIL import Image
        Image.fromarray(pixels, mode="L").save(image)
    yaml = directory / f"{image.stem}.yaml"
    yaml.write_text(f"image: {image.name}\nresolution: 0.5\norigin: [-1.0, -2.0, 0.0]\nnegate: 0\n"
                    "occupied_thresh: 0.65\nfree_thresh: 0.196\n")
    return yaml


def test_20hz_ms_resampled_to_grid_with_derived_velocities(tracker, tmp_path):
    path = tmp_path / "robot.csv"
    tracker.write(path)
    recording = read_tracks(path, parse_columns(tracker.columns), "ms")
    times = np.array([f.time for f in recording.frames])
    np.testing.assert_allclose(np.diff(times), DT, atol=1e-9)
    assert times[0] == pytest.approx(DT)  # t=0 has no predecessor for the backward difference
    frame = recording.frames[10]
    truth = np.stack([tracker.circle(np.array(frame.time), a) for a in frame.ids])
    before = np.stack([tracker.circle(np.array(frame.time - DT), a) for a in frame.ids])
    np.testing.assert_allclose(frame.positions, truth, atol=1e-5)
    np.testing.assert_allclose(frame.velocities, (truth - before) / DT, atol=1e-4)


def test_irregular_rate_interpolated_and_long_gaps_not_bridged(tracker, tmp_path):
    rng = np.random.default_rng(0)
    t = np.cumsum(rng.uniform(0.05, 0.3, 200))
    t = t[(t < 10) | (t > 13)]  # a 3 s hole in the track
    path = tmp_path / "irregular.csv"
    with path.open("w") as out:
        out.write("time,id,x,y\n")
        for time in t:
            x, y = tracker.circle(np.array(time), 0)
            out.write(f"{time:.6f},7,{x:.6f},{y:.6f}\n")
    recording = read_tracks(path)
    present = {round(f.time / DT) for f in recording.frames if len(f)}
    assert not any(10.2 / DT < k < 13 / DT for k in present)  # never across the hole
    for frame in recording.frames:
        if len(frame):
            np.testing.assert_allclose(frame.positions[0], tracker.circle(np.array(frame.time), 0), atol=0.02)


def test_ros_map_pgm_binary_and_ascii(tmp_path):
    for ascii_pgm in (False, True):
        occupancy = load_ros_map(write_pgm_map(tmp_path, ascii_pgm))
        assert occupancy.shape == (40, 40)
        assert occupancy.occupied[:, 0].all() and occupancy.occupied[-1, :].all()  # top row -> largest y
        assert not occupancy.occupied[0, 1:].any()
        assert occupancy.is_occupied(np.array([-0.9, 5.0])) and not occupancy.is_occupied(np.array([5.0, 5.0]))


def test_ros_map_negate(tmp_path):
    yaml = write_pgm_map(tmp_path)
    yaml.write_text(yaml.read_text().replace("negate: 0", "negate: 1"))
    occupancy = load_ros_map(yaml)
    assert not occupancy.occupied[:, 0].any() and occupancy.occupied[1:-1, 1:].all()


def test_missing_required_column_names_file_and_column(tracker, tmp_path):
    path = tmp_path / "robot.csv"
    tracker.write(path)
    with pytest.raises(DataError, match=r"robot\.csv: missing column 'track' \(the id field\)"):
        read_tracks(path, parse_columns("time=stamp_ms,id=track,x=pos_x,y=pos_y"), "ms")


def test_malformed_row_names_file_and_row(tmp_path):
    path = tmp_path / "bad.csv"
    path.write_text("time,id,x,y\n0.0,1,0,0\n0.2,1,zero,0\n")
    with pytest.raises(DataError, match=r"bad\.csv: row 3: "):
        read_tracks(path)
    path.write_text("time,id,x,y\n0.0,1,0,0\n0.2,1,0\n")
    with pytest.raises(DataError, match=r"bad\.csv: row 3: 3 fields"):
        read_tracks(path)


def test_bad_values_are_dropped_and_counted(tmp_path):
    path = tmp_path / "noisy.csv"
    lines = ["time,id,x,y"] + [f"{k * 0.2:.1f},1,{k * 0.2:.2f},0" for k in range(20)]
    lines[6:6] = ["1.0,2,nan,0"]
    lines[12:12] = ["2.0,3,0,0", "2.0,3,1,0"]
    lines[16:16] = ["0.4,2,0,0"]  # after t = 2.6: time went backwards
    path.write_text("\n".join(lines) + "\n")
    recording = read_tracks(path)
    assert recording.stats["non_finite"] == 1 and recording.stats["time_backwards"] == 1
    assert recording.stats["duplicate_id"] == 2
    for frame in recording.frames:
        assert np.isfinite(frame.positions).all() and len(set(frame.ids.tolist())) == len(frame)
        assert 3 not in frame.ids


def test_task_length_cuts_a_file_and_holds_out_the_end_of_each_task(tracker, tmp_path):
    path = tmp_path / "robot.csv"
    tracker.write(path, seconds=60)
    tasks, stats = recorded_tasks([path], columns=parse_columns(tracker.columns), time_unit="ms", task_length=20)
    assert [t.name for t in tasks] == ["robot-t0", "robot-t1", "robot-t2"]
    for task in tasks:
        train, val = [f.time for f in task.train_frames()], [f.time for f in task.val_frames()]
        assert max(train) < min(val) and len(val) == pytest.approx(len(train) / 4, abs=1)
    assert stats["robot"]["rows"] == 1200 * 3


@pytest.mark.slow
def test_scl_stream_on_hand_made_20hz_ms_csv_with_pgm_map(tracker, tmp_path):
    tracker.write(tmp_path / "a.csv", seconds=40)
    tracker.write(tmp_path / "b.csv", seconds=40, agents=2)
    yaml = write_pgm_map(tmp_path)
    (tmp_path / "tiny.toml").write_text(tracker.config)
    out = tracker.scl("stream", "--tracks", "a.csv,b.csv", "--maps", yaml.name, "--columns", tracker.columns, "--time-unit", "ms",
              "--predictor", "lstm", "--strategy", "vanilla", "--config", "tiny.toml", "--json", "r.json",
              "--tracking-uri", f"sqlite:///{tmp_path / 'mlflow.db'}", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    result = json.loads((tmp_path / "r.json").read_text())
    assert result["tasks"] == ["a", "b"] and result["predictor"] == "lstm"
    assert len(result["ade"]) == 2 and all(v is not None for row in result["ade"] for v in row)
    assert min(result["n_train"]) > 0 and min(result["n_val"]) > 0 and result["mlflow_run_id"]
    assert len(result["timing"]["adapt_s"]) == 2


@pytest.mark.slow
def test_scl_stream_missing_column_is_one_line_error(tracker, tmp_path):
    tracker.write(tmp_path / "a.csv", seconds=10)
    out = tracker.scl("stream", "--tracks", "a.csv", "--predictor", "lstm", "--strategy", "vanilla", cwd=tmp_path)
    assert out.returncode == 2
    assert out.stderr.strip().count("\n") == 0 and "a.csv: missing column 'time'" in out.stderr


@pytest.mark.slow
def test_scl_stream_on_files_written_by_scl_simulate(tracker, tmp_path):
    for env, seed in (("square", 1), ("hall", 2)):
        out = tracker.scl("simulate", "--env", env, "--agents", "3", "--duration", "40", "--seed", str(seed),
                  "--out", env, cwd=tmp_path)
        assert out.returncode == 0, out.stderr
    (tmp_path / "tiny.toml").write_text(tracker.config)
    out = tracker.scl("stream", "--tracks", "square/tracks.csv,hall/tracks.csv", "--maps", "square/map.yaml,hall/map.yaml",
              "--predictor", "lstm", "--strategy", "vanilla", "--config", "tiny.toml", "--json", "r.json",
              "--tracking-uri", f"sqlite:///{tmp_path / 'mlflow.db'}", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    result = json.loads((tmp_path / "r.json").read_text())
    assert result["tasks"] == ["square", "hall"] and min(result["n_val"]) > 0
