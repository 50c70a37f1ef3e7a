"""stream_stats on a hand-made stream whose figures are known in closed form."""
from __future__ import annotations

import json

import numpy as np
import pytest

from scl_framework.experiments.stream_stats import main

DT = 0.2
STEPS = 101  # 20 s


def _write(path, time_scale: float = 1.0, header: str = "time,id,x,y,vx,vy") -> None:
    """Pedestrian 0 walks straight at 1 m/s; 1 walks a circle at 2 m/s turning 0.5 rad/s;
    2 shuffles at 0.1 m/s with a new heading every frame, for the first 10 s only."""
    rng = np.random.default_rng(0)
    rows = []
    for k in range(STEPS):
        t = k * DT
        rows.append((t, 0, t, 0.0, 1.0, 0.0))
        angle = 0.5 * t
        rows.append((t, 1, 4.0 * np.sin(angle), 4.0 * (1 - np.cos(angle)), 2.0 * np.cos(angle), 2.0 * np.sin(angle)))
        if t <= 10.0 + 1e-9:
            heading = rng.uniform(0, 2 * np.pi)
            rows.append((t, 2, 10.0, 10.0, 0.1 * np.cos(heading), 0.1 * np.sin(heading)))
    lines = [header] + [f"{t * time_scale:.3f},{i},{x:.9f},{y:.9f},{vx:.9f},{vy:.9f}" for t, i, x, y, vx, vy in rows]
    path.write_text("\n".join(lines) + "\n")


def _circle_cv_errors() -> tuple[float, float]:
    tau = DT * np.arange(1, 16)
    error = 4.0 * np.hypot(0.5 * tau - np.sin(0.5 * tau), 1 - np.cos(0.5 * tau))
    return error.mean(), error[-1]


def _expected() -> dict[str, float]:
    slow = 51
    speeds = np.concatenate([np.full(STEPS, 1.0), np.full(STEPS, 2.0), np.full(slow, 0.1)])
    ade, fde = _circle_cv_errors()
    windows = len(range(0, STEPS - 15, 5))
    slow_windows = len(range(0, slow - 15, 5))
    # the shuffler's CV windows: it stays put, CV walks 0.1 m/s * tau away from it
    shuffle = 0.1 * DT * np.arange(1, 16)
    return {
        "speed_mean": speeds.mean(), "speed_std": speeds.std(),
        "heading_change_median": 0.25, "heading_change_p90": 0.5,  # half the moving samples turn 0, half 0.5
        "concurrent": (2 * STEPS + slow) / STEPS, "track_length_median": 20.0,
        "cv_ade": (windows * ade + slow_windows * shuffle.mean()) / (2 * windows + slow_windows),
        "cv_fde": (windows * fde + slow_windows * shuffle[-1]) / (2 * windows + slow_windows),
    }


def test_figures_of_a_hand_made_stream(tmp_path, capsys):
    _write(tmp_path / "tracks.csv")
    assert main([str(tmp_path / "tracks.csv"), "--json", str(tmp_path / "stats.json")]) == 0
    got = json.loads((tmp_path / "stats.json").read_text())[str(tmp_path / "tracks.csv")]
    for key, value in _expected().items():
        assert got[key] == pytest.approx(value, rel=1e-6, abs=1e-6), key
    assert "tracks.csv" in capsys.readouterr().out


def test_columns_and_milliseconds_read_like_scl_stream(tmp_path):
    _write(tmp_path / "ms.csv", time_scale=1000.0, header="stamp,track,px,py,vx,vy")
    _write(tmp_path / "s.csv")
    assert main([str(tmp_path / "ms.csv"), "--columns", "time=stamp,id=track,x=px,y=py", "--time-unit", "ms",
                 "--json", str(tmp_path / "ms.json")]) == 0
    assert main([str(tmp_path / "s.csv"), "--json", str(tmp_path / "s.json")]) == 0
    ms = next(iter(json.loads((tmp_path / "ms.json").read_text()).values()))
    s = next(iter(json.loads((tmp_path / "s.json").read_text()).values()))
    assert ms == pytest.approx(s)


def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys):
    (tmp_path / "bad.csv").write_text("time,id,x,y,vx,vy\n0.0,1,oops,0,0,0\n")
    assert main([str(tmp_path / "bad.csv"), "--json", str(tmp_path / "out.json")]) == 2
    err = capsys.readouterr().err.strip()
    assert "bad.csv" in err and "row 2" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "out.json").exists()
    assert main([str(tmp_path / "missing.csv")]) == 2


def test_the_grid_shares_see_the_map_beside_the_file_or_the_given_one(tmp_path, capsys):
    from scl_framework.core.maps import OccupancyMap, save_ros_map

    _write(tmp_path / "tracks.csv")
    assert main([str(tmp_path / "tracks.csv"), "--json", str(tmp_path / "none.json")]) == 0
    got = json.loads((tmp_path / "none.json").read_text())[str(tmp_path / "tracks.csv")]
    assert got["grid_occupied_share"] == 0.0 and got["grid_wall_share"] == 0.0  # no map: an empty grid
    solid = OccupancyMap(np.ones((400, 400), bool), 0.1, (-10.0, -10.0))  # covers every patch of the stream
    save_ros_map(solid, tmp_path / "map.yaml")  # beside the file: used by default
    assert main([str(tmp_path / "tracks.csv"), "--json", str(tmp_path / "solid.json")]) == 0
    got = json.loads((tmp_path / "solid.json").read_text())[str(tmp_path / "tracks.csv")]
    assert got["grid_occupied_share"] == 1.0 and got["grid_wall_share"] == 1.0
    far = OccupancyMap(np.ones((10, 10), bool), 0.1, (500.0, 500.0))  # no patch reaches it
    save_ros_map(far, tmp_path / "far.yaml")
    assert main([str(tmp_path / "tracks.csv"), "--maps", str(tmp_path / "far.yaml"), "--json",
                 str(tmp_path / "far.json")]) == 0
    assert json.loads((tmp_path / "far.json").read_text())[str(tmp_path / "tracks.csv")]["grid_wall_share"] == 0.0
    assert main([str(tmp_path / "tracks.csv"), "--maps", f"{tmp_path / 'far.yaml'},{tmp_path / 'map.yaml'}"]) == 2
    assert "one per file" in capsys.readouterr().err
