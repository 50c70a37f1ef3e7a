"""The live learner's held-out record gives ``scl stream --task-length``'s run result on the same frames:
the same tasks, examples and validation sets, and errors to the last digit (no DDS here; the
node's test, tests/test_live_ros2.py, adds the middleware)."""
from __future__ import annotations

import pytest

from scl_framework.core.config import RunConfig
from scl_framework.core.maps import load_ros_map
from scl_framework.drivers.online_learner import OnlineLearner
from scl_framework.drivers.sequence import run_sequence
from scl_framework.learning.trainer import TrainConfig
from scl_framework.sources.recorded import read_tracks, recorded_tasks


def _config() -> RunConfig:
    return RunConfig(predictor="lstm", predictor_options={"hidden": 8}, strategy="ewc", task_length=40.0,
                     train=TrainConfig(steps=5, eval_every=0), plugins=[])


@pytest.mark.slow
def test_holding_out_each_tasks_tail_live_gives_scl_streams_result(tmp_path):
    from scl_framework.cli.main import main

    assert main(["simulate", "--env", "hall", "--agents", "6", "--duration", "80", "--seed", "0",
                 "--out", str(tmp_path)]) == 0
    tracks, map_file = tmp_path / "tracks.csv", tmp_path / "map.yaml"
    offline = run_sequence(_config(), recorded_tasks([tracks], [map_file], task_length=40.0)[0]).result
    occupancy = load_ros_map(map_file)
    with OnlineLearner(_config(), occupancy=occupancy, val_fraction=0.2) as learner:
        for frame in read_tracks(tracks, occupancy=occupancy).frames:
            learner.observe(frame.time, frame.ids, frame.positions, frame.velocities)
        learner.end_task()
        assert learner.wait(120)
        live = learner.close()
    assert live["tasks"] == ["task-0", "task-1"] and live["tasks_learned"] == 2
    assert [[t["start"], t["end"]] for t in live["learned_tasks"]] == [[0.0, 40.0], [40.0, 80.0]]
    for key in ("n_train", "n_val", "n_val_tracks", "before_ade", "before_fde"):
        assert live[key] == offline[key], key
    for key in ("ade", "fde"):
        assert [live[key][i][j] for i in range(2) for j in range(i + 1)] == \
            [offline[key][i][j] for i in range(2) for j in range(i + 1)]
        assert live[key][0][1] != live[key][0][1]  # NaN: not seen yet when task 0 ended
    assert live["seq_end_ade"] == offline["seq_end_ade"] and live["forgotten_ade"] == offline["forgotten_ade"]
    assert live["boundaries"] == [40.0] and live["boundary_onsets"] == [40.0]
