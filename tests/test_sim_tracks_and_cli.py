"""tracks.csv round trips and its errors; ``scl simulate`` writes files that read back, and rejects bad input."""
from __future__ import annotations

import re

import numpy as np
import pytest

from scl_framework.core import registry
from scl_framework.cli.main import main
from scl_framework.core.errors import DataError
from scl_framework.core.frame import Frame
from scl_framework.core.maps import load_ros_map
from scl_framework.sources.track_csv import read_tracks_csv, write_tracks_csv


def test_tracks_round_trip(tmp_path):
    frames = list(registry.get("environments", "hall")(agents=6, seed=2).frames(30.0))
    rows = write_tracks_csv(frames, tmp_path / "t.csv")
    assert rows == sum(len(f) for f in frames)
    back = read_tracks_csv(tmp_path / "t.csv")
    kept = [f for f in frames if len(f)]
    assert len(back) == len(kept)
    for a, b in zip(kept, back):
        assert b.time == pytest.approx(a.time) and np.array_equal(a.ids, b.ids)
        assert np.allclose(a.positions, b.positions, atol=1e-6) and np.allclose(a.velocities, b.velocities, atol=1e-6)


def test_empty_frames_write_no_rows(tmp_path):
    frames = [Frame.empty(0.0), Frame(0.2, [3], [[1.0, 2.0]], [[0.5, 0.0]])]
    assert write_tracks_csv(frames, tmp_path / "t.csv") == 1
    (back,) = read_tracks_csv(tmp_path / "t.csv")
    assert back.time == pytest.approx(0.2) and back.ids.tolist() == [3]


@pytest.mark.parametrize("body,row,reason", [
    ("time,id,x,y\n", 1, "header"),
    ("time,id,x,y,vx,vy\n0.0,1,0,0,0\n", 2, "expected 6 values"),
    ("time,id,x,y,vx,vy\n0.0,1,0,0,0,0\n0.0,one,0,0,0,0\n", 3, "invalid literal"),
    ("time,id,x,y,vx,vy\n0.2,1,0,0,0,0\n0.0,1,0,0,0,0\n", 3, "backwards"),
    ("time,id,x,y,vx,vy\n0.0,1,0,0,0,0\n0.0,1,1,1,0,0\n", 3, "appears twice"),
    ("time,id,x,y,vx,vy\n0.0,1,nan,0,0,0\n", 2, "non-finite"),
])
def test_malformed_rows_name_file_and_row(tmp_path, body, row, reason):
    path = tmp_path / "bad.csv"
    path.write_text(body)
    with pytest.raises(DataError, match=rf"bad\.csv: row {row}: .*{reason}"):
        read_tracks_csv(path)


def test_simulate_writes_tracks_map_and_plot_that_read_back(tmp_path, capsys):
    out = tmp_path / "sim"
    assert main(["simulate", "--env", "obstacle", "--agents", "4", "--duration", "10", "--seed", "5",
                 "--out", str(out), "--plot"]) == 0
    environment = registry.get("environments", "obstacle")(agents=4, seed=5)
    expected = list(environment.frames(10.0))
    back = read_tracks_csv(out / "tracks.csv")
    assert len(back) == len(expected) == 50
    assert all(np.allclose(a.positions, b.positions, atol=1e-6) for a, b in zip(expected, back))
    occupancy = load_ros_map(out / "map.yaml")
    assert np.array_equal(occupancy.occupied, environment.occupancy.occupied)
    assert occupancy.origin == pytest.approx(environment.occupancy.origin)
    assert (out / "trajectories.png").stat().st_size > 1000
    assert "obstacle" in capsys.readouterr().out


@pytest.mark.parametrize("argv,message", [
    (["--env", "nowhere"], "unknown environment 'nowhere'; known: .*square"),
    (["--env", "square", "--agents", "0"], "--agents must be at least 1"),
    (["--env", "square", "--duration", "0"], "--duration must be a positive"),
    (["--env", "hall", "--agents", "3000"], "cannot place 3000 pedestrians"),
    (["--env", "square", "--loss-rate", "-1"], "loss_rate must be a number >= 0"),
])
def test_simulate_bad_input_is_one_line_and_exit_2(tmp_path, capsys, argv, message):
    assert main(["simulate", *argv, "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert re.search(message, err), err


def test_simulate_sensor_flags_match_the_environment_options_and_work_on_plugins(tmp_path):
    flags = ["--position-noise", "0.05", "--loss-rate", "0.2"]
    assert main(["simulate", "--env", "square", "--duration", "20", "--seed", "3", "--out", str(tmp_path / "a"), *flags]) == 0
    options = registry.get("environments", "square")(seed=3, position_noise=0.05, loss_rate=0.2)
    expected = [f for f in options.frames(20.0) if len(f)]
    back = read_tracks_csv(tmp_path / "a" / "tracks.csv")
    assert len(back) == len(expected)
    assert all(np.array_equal(a.ids, b.ids) and np.allclose(a.positions, b.positions, atol=1e-6)
               for a, b in zip(expected, back))
    # an environment that knows nothing of sensors still gets one
    assert main(["simulate", "--env", "synthetic", "--duration", "20", "--out", str(tmp_path / "b"), *flags]) == 0
    ids = {i for f in read_tracks_csv(tmp_path / "b" / "tracks.csv") for i in f.ids.tolist()}
    assert len(ids) > 6
