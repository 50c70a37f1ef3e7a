"""The task-free evaluation's table and its oracle (the study itself runs for minutes: docs/boundaries.md)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from scl_framework.core.maps import OccupancyMap, load_ros_map, save_ros_map
from scl_framework.experiments.boundary_study import (StudySpec, TrueBoundaries, false_alarm_table, replay,
                                                      run_false_alarms, table, union_map)
from scl_framework.learning.boundary import Observation


def row(mode, strategy="scl", seed=0, delays=(5.0, None), false_alarms=1, forgotten=0.1):
    return {"seed": seed, "order": "square,obstacle,hall", "strategy": strategy, "mode": mode, "boundaries": [101.0],
            "delays_s": list(delays), "missed": sum(d is None for d in delays), "false_alarms": false_alarms,
            "false_alarms_per_hour": 12.5, "forgotten_ade": forgotten, "seq_end_ade": 0.4, "bwt": -forgotten,
            "fwt": 0.05}


def test_the_table_counts_detections_over_seeds_and_averages_errors_per_mode():
    text = table([row("detected"), row("detected", seed=1, delays=(10.0, 20.0), false_alarms=0),
                  row("true", forgotten=0.2)])
    assert "| square,obstacle,hall | every | 2 | 11.667 | 3/4 | 1 | 1 | 12.500 |" in text
    assert "| 1 | square,obstacle,hall | every | scl | 101.0 | 10.0, 20.0 | 0 | 0.100 | 0.400 |" in text
    assert "| scl | detected | every | 2 | 0.100 [0.100, 0.100] |" in text
    assert "| scl | true | every | 1 | 0.200 [0.200, 0.200] |" in text
    assert "| scl | detected - true | every | 1 | -0.100 [-0.100, -0.100] |" in text  # seed 1 has no true run to pair


def test_false_alarms_are_counted_per_environment_and_sensor_and_in_all():
    rows = [{"env": "hall", "sensor": s, "maps": "every", "alarms": a, "forced": 2, "stream_s": 1440.0}
            for s, a in (("clean", 0), ("noisy", 1))]
    text = false_alarm_table(rows)
    assert "| hall | noisy | every | 1 | 0.40 | 1 | 2.50 | 2 |" in text
    assert "| all | all | all | 2 | 0.80 | 1 | 1.25 | 4 |" in text


def test_the_union_map_holds_every_maps_obstacles(tmp_path):
    a, b = np.zeros((20, 20), bool), np.zeros((10, 30), bool)
    a[2:4, 2:4], b[5:7, 20:25] = True, True
    save_ros_map(OccupancyMap(a, 0.1, (0.0, 0.0)), tmp_path / "a.yaml")
    save_ros_map(OccupancyMap(b, 0.1, (1.0, 0.5)), tmp_path / "b.yaml")
    union = load_ros_map(union_map([tmp_path / "a.yaml", tmp_path / "b.yaml"], tmp_path / "u" / "map.yaml"))
    assert union.is_occupied(np.array([[0.25, 0.25], [3.25, 1.05]])).all()
    assert not union.is_occupied(np.array([[1.5, 1.5]])).any()


def test_the_oracle_fires_once_at_each_true_boundary():
    oracle = TrueBoundaries([2.0, 4.0])
    fired = [round(k * 0.2, 1) for k in range(40) if oracle.observe(Observation(k * 0.2, 0.0))]
    assert fired == [2.0, 4.0]


@pytest.mark.slow
def test_a_false_alarm_streams_saved_signal_replays_to_its_alarms(tmp_path):
    """With CV the error does not depend on what was learned, so replaying the saved signal with
    the same detector must give exactly the run's alarms (here made frequent by a low level)."""
    options = {"error-drift": {"threshold": 0.05, "delta": 0.0}}
    spec = StudySpec(tmp_path, [0], 90.0, None, "cv", ["vanilla"], detector="error-drift", detector_options=options)
    rows = run_false_alarms(spec, ["square"], ["clean"])
    signal = json.loads((tmp_path / "signals" / "s0-square-clean-every-vanilla.json").read_text())
    assert rows[0]["alarms"] >= 1 and replay(signal, "error-drift", options) == rows[0]["boundaries"]
