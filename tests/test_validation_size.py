"""Validation you can size: recorded streams yield a window every second of each held-out track,
the run result counts windows and tracks per task, and `scl stream` warns on a small set."""
from __future__ import annotations

import json

import pytest

from scl_framework.cli.commands._common import validation_lines
from scl_framework.pipeline.examples import validation_set, validation_size
from scl_framework.sources.recorded import parse_columns, recorded_tasks



def test_held_out_windows_start_every_second_of_each_track(tracker, tmp_path):
    path = tmp_path / "robot.csv"
    tracker.write(path, seconds=90, agents=3)  # last 20 %: 18 s per track
    tasks, _ = recorded_tasks([path], columns=parse_columns(tracker.columns), time_unit="ms")
    assert tasks[0].val_stride == 5
    examples, _ = validation_set(tasks[0].val_frames(), [], 0, t_tbptt=15, t_pred=15, size=10, seed=0,
                                 stride=tasks[0].val_stride)
    n, tracks, small = validation_size(examples)
    # a 6 s window fits 18 s from its start at 0 ... 12 s after the cut: 13 per track (no draw down to `size`)
    assert tracks == 3 and n == pytest.approx(3 * 13, abs=3) and small
    old, _ = recorded_tasks([path], columns=parse_columns(tracker.columns), time_unit="ms", val_stride=None)
    sparse, _ = validation_set(old[0].val_frames(), [], 0, t_tbptt=15, t_pred=15, size=100, seed=0,
                               stride=old[0].val_stride)
    assert len(sparse) <= 3 * 3 < n  # non-overlapping windows: what a 90 s recording gave before


def test_the_warning_names_recorded_sets_and_simulated_ones_short_of_100_windows_not_the_default_crowd():
    result = {"tasks": ["square", "hall", "lab", "short"], "n_val": [100, 100, 100, 60],
              "n_val_tracks": [14, 20, 3, 9], "small_validation": [True, True, True, True],
              "environments": {"square": {"env": "square", "agents": None}, "hall": {"env": "hall"},
                               "lab": {"tracks": ["/rec/lab.csv"], "map": None}, "short": {"env": "square"}}}
    sizes, warning = validation_lines(result)
    assert sizes == ("validation: square 100 windows / 14 tracks, hall 100 windows / 20 tracks, "
                     "lab 100 windows / 3 tracks, short 60 windows / 9 tracks")
    assert warning.startswith("warning: small validation set for lab, short (")
    default = {**result, "tasks": ["square", "hall"], "n_val": [100, 100], "small_validation": [True, True]}
    assert validation_lines(default) == [validation_lines(default)[0]]  # a default `scl run`: no warning
    unknown = {**result, "environments": None}  # a source that does not say: warned as before
    assert "square, hall, lab, short" in validation_lines(unknown)[1]


@pytest.mark.slow
def test_scl_stream_on_a_90_s_recording_warns_and_reports_windows_and_tracks(tracker, tmp_path):
    tracker.write(tmp_path / "a.csv", seconds=90)
    tracker.write(tmp_path / "b.csv", seconds=90, agents=2)
    (tmp_path / "tiny.toml").write_text(tracker.config)
    out = tracker.scl("stream", "--tracks", "a.csv,b.csv", "--columns", tracker.columns, "--time-unit", "ms",
              "--predictor", "lstm", "--strategy", "vanilla", "--config", "tiny.toml", "--json", "r.json",
              "--tracking-uri", f"sqlite:///{tmp_path / 'mlflow.db'}", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    result = json.loads((tmp_path / "r.json").read_text())
    assert result["n_val_tracks"] == [3, 2] and result["small_validation"] == [True, True]
    assert min(result["n_val"]) > 20  # a window a second, not 5-9 non-overlapping ones
    lines = out.stdout.splitlines()
    sizes = next(line for line in lines if line.startswith("validation:"))
    assert f"a {result['n_val'][0]} windows / 3 tracks" in sizes and f"b {result['n_val'][1]} windows / 2 tracks" in sizes
    warning = [line for line in lines if line.startswith("warning: small validation set")]
    assert len(warning) == 1 and "a, b" in warning[0]
