"""`scl stream --boundaries ...`: one stream of back-to-back files, tasks ended by a detector."""
from __future__ import annotations

import json

import numpy as np
import pytest

from scl_framework.cli.main import main
from scl_framework.core.maps import OccupancyMap, save_ros_map

COMPARED = ("tasks", "ade", "fde", "ade_std", "before_ade", "before_fde", "forgotten_ade", "forgotten_fde",
            "seq_end_ade", "seq_end_fde", "n_train", "n_val", "bwt", "fwt")


class Recording:
    """A detector that keeps every observation and ends a task at ``at`` seconds of stream time (None: never)."""

    def __init__(self, at: float | None = None) -> None:
        self.at, self.seen = at, []

    def observe(self, observation):
        self.seen.append(observation)
        return self.at is not None and abs(observation.time - self.at) < 1e-6

    def reset(self):
        pass

    def state_dict(self):
        return {}

    def load_state_dict(self, state):
        pass


def stream(tmp_path, *flags, out="r.json"):
    code = main(["stream", *flags, "--json", out, "--tracking-uri", f"sqlite:///{tmp_path / 'mlflow.db'}"])
    assert code == 0
    return json.loads((tmp_path / out).read_text())


@pytest.mark.slow
def test_fixed_boundaries_at_the_files_ends_give_exactly_the_files_result(write_stream, tmp_path, tiny_config, one_thread):
    write_stream(tmp_path / "a.csv", "straight", 40.0)
    write_stream(tmp_path / "b.csv", "circles", 40.0)
    common = ["--tracks", "a.csv,b.csv", "--predictor", "lstm", "--strategy", "ewc+coreset", "--config", str(tiny_config)]
    files = stream(tmp_path, *common, out="files.json")
    fixed = stream(tmp_path, *common, "--boundaries", "fixed", "--task-length", "32", "--min-task-length", "0",
                   "--adapt-every", "0", out="fixed.json")
    for key in COMPARED:
        assert fixed[key] == files[key], key
    assert fixed["boundaries"] == [32.0] and fixed["true_boundaries"] == [32.0]
    assert fixed["boundary_scores"]["delays_s"] == [0.0] and fixed["boundary_scores"]["false_alarms"] == 0
    assert "boundaries" not in files  # --boundaries files (the default) writes what it wrote before


@pytest.mark.slow
def test_error_drift_finds_the_boundary_where_the_error_rises_and_logs_its_signal(write_stream, tmp_path):
    write_stream(tmp_path / "easy.csv", "straight", 40.0)
    write_stream(tmp_path / "hard.csv", "circles", 40.0)
    result = stream(tmp_path, "--tracks", "easy.csv,hard.csv", "--boundaries", "error-drift", "--predictor", "cv",
                    "--strategy", "vanilla", "--plot", "signal.png")
    assert result["true_boundaries"] == [32.0]
    # 5.8 s until the first error of the new file is known, then at least 4 capped 1 s blocks (docs/boundaries.md)
    assert len(result["boundaries"]) == 1 and 32.0 + 5.8 + 3.0 <= result["boundaries"][0] <= 32.0 + 16.0
    assert result["boundary_scores"]["missed"] == 0 and result["boundary_scores"]["false_alarms"] == 0
    assert result["tasks"] == ["easy", "hard"] and len(result["ade"]) == 2
    assert (tmp_path / "signal.png").stat().st_size > 0
    from mlflow.tracking import MlflowClient

    client = MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}")
    detected = client.get_metric_history(result["mlflow_run_id"], "boundary/detected")
    errors = client.get_metric_history(result["mlflow_run_id"], "boundary/error")
    assert len(detected) == round(result["stream_s"] / 0.2) and sum(m.value for m in detected) == 1
    assert errors and max(m.value for m in errors) > 0.5


class Onset(Recording):
    """``Recording`` that says the change it reports began at ``began`` seconds (None: it cannot tell)."""

    def __init__(self, at: float, began: float | None) -> None:
        super().__init__(at)
        self.began = began

    def onset(self):
        return self.began


def test_a_boundary_found_late_ends_the_old_task_at_the_onset_the_detector_gives(write_stream, tmp_path):
    from scl_framework.core.config import RunConfig
    from scl_framework.drivers.task_free import TaskFreeSpec, run_task_free
    from scl_framework.sources.recorded import recorded_tasks

    write_stream(tmp_path / "a.csv", "straight", 40.0)
    write_stream(tmp_path / "b.csv", "circles", 40.0)
    segments, _ = recorded_tasks([tmp_path / "a.csv", tmp_path / "b.csv"], None)
    config = RunConfig.resolve(predictor="cv", strategy="vanilla", tasks=["a", "b"], plugins=[])
    results = {began: run_task_free(config, segments, Onset(44.0, began), TaskFreeSpec("onset", adapt_every=0)).result
               for began in (None, 32.0)}
    late, onset = results[None], results[32.0]
    assert late["true_boundaries"] == onset["true_boundaries"] == [32.0]
    assert late["boundaries"] == onset["boundaries"] == [44.0] and late["boundary_onsets"] == [44.0]
    assert onset["boundary_onsets"] == [32.0]
    n_first = onset["n_train"][0]  # every example of the first file is known by its end
    assert onset["learned_tasks"][0] == {"start": 0.0, "end": 32.0, "examples": n_first}
    assert onset["learned_tasks"][1]["start"] == 32.0
    assert late["learned_tasks"][0]["examples"] > n_first  # at the detection: some of the second file too
    assert sum(t["examples"] for t in late["learned_tasks"]) == sum(t["examples"] for t in onset["learned_tasks"])


@pytest.mark.slow
def test_map_change_ends_the_task_exactly_where_the_map_changes(write_stream, tmp_path):
    first = np.zeros((100, 100), bool)
    first[10:20, 10:20] = True
    second = np.zeros((100, 100), bool)
    second[60:90, 40:50] = True
    save_ros_map(OccupancyMap(first, 0.2, (-5.0, -5.0)), tmp_path / "a.yaml")
    save_ros_map(OccupancyMap(second, 0.2, (-5.0, -5.0)), tmp_path / "b.yaml")
    write_stream(tmp_path / "a.csv", "straight", 30.0)
    write_stream(tmp_path / "b.csv", "straight", 30.0)
    result = stream(tmp_path, "--tracks", "a.csv,b.csv", "--maps", "a.yaml,b.yaml", "--boundaries",
                    "map-change|error-drift", "--predictor", "cv", "--strategy", "vanilla")
    assert result["boundaries"] == [24.0] == result["true_boundaries"]


def test_online_learner_ends_tasks_where_its_detector_says_and_scores_predictions_in_hindsight(walk):
    from scl_framework.core.config import RunConfig
    from scl_framework.drivers.online_learner import OnlineLearner

    detector = Recording(at=7.0)
    with OnlineLearner(RunConfig(predictor="cv", strategy="vanilla", task_length=1000.0, plugins=[]),
                       boundaries=detector) as learner:
        for frame in walk(60):
            learner.observe(frame)
        assert list(learner.boundaries) == [pytest.approx(7.0)]
        assert learner.wait(60) and learner.tasks_learned == 1
    errors = [error for _, error in learner.live_errors]
    assert errors and max(errors) < 1e-6  # constant velocity predicts a straight walk exactly
    assert detector.seen[-1].n_errors == 1 and detector.seen[0].task_time == pytest.approx(0.2)
    assert all(o.baseline_errors is None for o in detector.seen)  # constant velocity does not learn: no baseline


def test_online_learner_hands_a_learning_model_the_constant_velocity_errors_of_the_same_predictions(walk):
    from scl_framework.core.config import RunConfig
    from scl_framework.drivers.online_learner import OnlineLearner

    detector = Recording()
    with OnlineLearner(RunConfig(predictor="lstm", strategy="vanilla", task_length=1000.0, plugins=[]),
                       boundaries=detector) as learner:
        for frame in walk(40):
            learner.observe(frame)
    scored = [o for o in detector.seen if o.n_errors]
    assert scored and all(len(o.baseline_errors) == o.n_errors == len(o.errors) for o in scored)
    assert max(float(o.baseline_errors.max()) for o in scored) < 1e-6  # a straight walk: constant velocity is exact
    assert max(float(o.errors.max()) for o in scored) > 1e-3  # the untrained LSTM is not


def test_online_learner_hands_the_examples_known_after_the_onset_to_the_next_task(walk):
    from scl_framework.core.config import RunConfig
    from scl_framework.drivers.online_learner import OnlineLearner
    from scl_framework.pipeline.aggregation import label_known

    config = RunConfig(predictor="cv", strategy="vanilla", task_length=1000.0, plugins=[])
    for began in (None, 20.0):
        detector = Onset(30.0, began)
        with OnlineLearner(config, boundaries=detector) as learner:
            for frame in walk(152):  # through 30.2 s; the boundary is said at 30.0 s
                learner.observe(frame)
            examples = learner.task_examples()  # the next task's aggregator has no complete window yet
            if began is None:
                assert len(examples) == 0
            else:  # the labels known at 20.0, 20.2, ..., 29.8 s (the boundary's frame opens the next task)
                known = label_known(examples, config.t_tbptt, config.t_pred)
                assert len(examples) == 50 and float(known.min()) == pytest.approx(20.0)
                assert float(known.max()) == pytest.approx(29.8)
            assert learner.wait(60) and learner.tasks_learned == 1
        assert detector.seen[-1].task_time == pytest.approx(30.2 - (began or 30.0))  # the task began at the onset


def test_online_learner_default_fixed_detector_keeps_the_task_length(walk):
    from scl_framework.core.config import RunConfig
    from scl_framework.drivers.online_learner import OnlineLearner

    with OnlineLearner(RunConfig(predictor="cv", strategy="vanilla", task_length=4.0, plugins=[])) as learner:
        for frame in walk(60):  # 11.8 s: tasks end at 4.0 and 8.0
            learner.observe(frame)
        assert list(learner.boundaries) == [pytest.approx(4.0), pytest.approx(8.0)]


def test_online_learner_uses_error_drift_by_name_on_its_live_errors():
    from scl_framework.core.config import RunConfig
    from scl_framework.core.frame import DT, Frame
    from scl_framework.drivers.online_learner import OnlineLearner

    def frame(k: int) -> Frame:
        t = k * DT
        if t < 40.0:  # straight walks: constant velocity is exact
            pos = np.array([[1.2 * t, 3.0 * a] for a in range(3)])
            vel = np.tile([1.2, 0.0], (3, 1))
        else:  # circles: constant velocity is metres off
            phase = 0.6 * t + np.arange(3)
            pos = np.stack([8.0 * np.arange(3) + 2 * np.cos(phase), 2 * np.sin(phase)], 1)
            vel = np.stack([-1.2 * np.sin(phase), 1.2 * np.cos(phase)], 1)
        return Frame(t, np.arange(3), pos, vel)

    def boundaries(detector) -> list[float]:
        with OnlineLearner(RunConfig(predictor="cv", strategy="vanilla", plugins=[]), boundaries=detector,
                           min_task_length=20.0) as learner:
            for k in range(round(80.0 / DT)):
                learner.observe(frame(k))
            return list(learner.boundaries)

    found = boundaries("error-drift")  # constant velocity does not learn: its error alone, no baseline
    assert len(found) == 1 and 40.0 <= found[0] <= 50.0
