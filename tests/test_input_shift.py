"""`input-shift`: a boundary where the inputs' distribution changes, also where the error does not."""
from __future__ import annotations

import json
import math
import pickle

import numpy as np
import pytest

from scl_framework.cli.main import main
from scl_framework.core.config import RunConfig
from scl_framework.core.frame import DT, Frame
from scl_framework.detectors.input_shift import InputShift
from scl_framework.drivers.online_learner import OnlineLearner
from scl_framework.learning.boundary import Observation
from scl_framework.learning.boundary_factory import build_detector


def straight_walkers(path, speeds, seconds: float, seed: int):
    """Pedestrians on straight lines at constant speed, each with its own speed and heading: a
    constant-velocity model is exact, so its error is the same (zero) whatever the speeds."""
    rng = np.random.default_rng(seed)
    agents = len(speeds)
    headings = rng.uniform(-np.pi, np.pi, agents)
    rows = ["time,id,x,y,vx,vy"]
    for k in range(round(seconds / DT)):
        t = k * DT
        for agent, (speed, heading) in enumerate(zip(speeds, headings)):
            vel = speed * np.array([np.cos(heading), np.sin(heading)])
            pos = np.array([0.0, 4.0 * agent]) + vel * t
            rows.append(f"{t:.1f},{agent},{pos[0]:.4f},{pos[1]:.4f},{vel[0]:.4f},{vel[1]:.4f}")
    path.write_text("\n".join(rows) + "\n")


def stream(tmp_path, boundaries: str, out: str):
    code = main(["stream", "--tracks", "slow.csv,fast.csv", "--boundaries", boundaries, "--predictor", "cv",
                 "--strategy", "vanilla", "--json", out, "--tracking-uri", f"sqlite:///{tmp_path / 'mlflow.db'}"])
    assert code == 0
    return json.loads((tmp_path / out).read_text())


@pytest.mark.slow
def test_input_shift_finds_a_move_that_leaves_the_error_unchanged_and_error_drift_does_not(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    rng = np.random.default_rng(0)
    straight_walkers(tmp_path / "slow.csv", rng.uniform(0.7, 1.0, 6), 90.0, seed=1)
    straight_walkers(tmp_path / "fast.csv", rng.uniform(1.5, 1.9, 6), 90.0, seed=2)
    drift = stream(tmp_path, "error-drift", "drift.json")
    shift = stream(tmp_path, "error-drift|input-shift", "shift.json")
    # the inputs differ, the constant-velocity error does not: exact in both environments
    assert max(drift["before_ade"]) < 1e-3 and max(max(row) for row in drift["ade"]) < 1e-3
    assert drift["true_boundaries"] == [72.0] and drift["boundaries"] == []
    assert drift["boundary_scores"]["missed"] == 1
    assert len(shift["boundaries"]) == 1 and 72.0 < shift["boundaries"][0] <= 72.0 + 30.0
    assert shift["boundary_scores"]["missed"] == 0 and shift["boundary_scores"]["false_alarms"] == 0
    from mlflow.tracking import MlflowClient

    statistic = MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}").get_metric_history(shift["mlflow_run_id"],
                                                                                       "boundary/input_shift")
    assert statistic and max(m.value for m in statistic) > 0.5  # the statistic is in the run's signal


def observations(columns: np.ndarray, seconds: float, per_window: int, shift_at: float | None, rng):
    """Rows of ``columns`` (a [d] mean) with unit noise, shifted by 3 in every column after ``shift_at``."""
    for k in range(round(seconds / DT)):
        t = round(k * DT, 6)
        rows = columns + rng.normal(size=(per_window, len(columns)))
        if shift_at is not None and t >= shift_at:
            rows = rows + 3.0
        yield Observation(time=t, task_time=t, inputs=rows)


def test_a_shift_in_every_column_is_found_and_a_stationary_stream_gives_none():
    rng = np.random.default_rng(0)
    detector = InputShift()
    alarm = next(obs.time for obs in observations(np.zeros(4), 200.0, 5, 100.0, rng) if detector.observe(obs))
    assert 100.0 < alarm < 100.0 + detector.recent_s
    assert detector.statistics()["input_shift"] > 0.5
    detector.reset()
    assert math.isnan(detector.statistics()["input_shift"])
    assert not any(detector.observe(obs) for obs in observations(np.zeros(4), 300.0, 5, None, rng))


def test_the_onset_is_the_best_split_of_the_rows_where_the_shift_began():
    rng = np.random.default_rng(5)
    detector = InputShift()
    alarm = next(obs.time for obs in observations(np.zeros(4), 200.0, 5, 100.0, rng) if detector.observe(obs))
    assert alarm > 105.0 and 100.0 <= detector.onset() <= 100.0 + DT + 1e-9
    detector.reset()
    assert detector.onset() is None


def test_constant_columns_never_count_and_no_inputs_never_alarm():
    rng = np.random.default_rng(1)
    detector = InputShift()
    constant = (Observation(time=o.time, task_time=o.task_time, inputs=np.ones_like(o.inputs))
                for o in observations(np.zeros(3), 200.0, 5, None, rng))
    assert not any(detector.observe(obs) for obs in constant)
    assert detector.statistics()["input_shift"] == 0.0
    detector.reset()
    assert not any(detector.observe(Observation(time=k * DT, task_time=k * DT)) for k in range(1000))


def test_state_dict_continues_exactly_and_state_stays_bounded():
    rng = np.random.default_rng(2)
    stream = list(observations(np.zeros(3), 300.0, 5, 200.0, rng))
    whole, first = InputShift(), InputShift()
    expected = [whole.observe(obs) for obs in stream]
    got = [first.observe(obs) for obs in stream[:1010]]
    second = InputShift()
    second.load_state_dict(pickle.loads(pickle.dumps(first.state_dict())))
    got += [second.observe(obs) for obs in stream[1010:]]
    assert got == expected and any(expected)
    kept = sum(len(t) for t in second.state_dict()["times"])
    assert kept <= (second.recent_s + second.reference_s + 1) / DT * 5  # older rows are forgotten


def test_input_shift_composes_and_respects_the_task_length_bounds():
    rng = np.random.default_rng(3)
    quick = {"input-shift": {"recent_s": 10.0, "min_reference_s": 10.0}}
    detector = build_detector("error-drift|input-shift", options=quick, min_task_s=45.0, max_task_s=None)
    times = [obs.time for obs in observations(np.zeros(3), 120.0, 5, 25.0, rng) if detector.observe(obs)]
    assert times and 45.0 <= times[0] < 50.0  # found at ~30 s, held back by the minimum task length
    assert "input_shift" in detector.statistics()
    capped = build_detector("input-shift", min_task_s=20.0, max_task_s=50.0)
    stationary = list(observations(np.zeros(3), 50.2, 5, None, rng))
    assert [obs.time for obs in stationary if capped.observe(obs)] == [50.0] and capped.forced == 1
    with pytest.raises(ValueError, match="threshold"):
        InputShift(threshold=0.0)


def test_the_ks_statistics_are_scipys_also_with_ties():
    from scipy import stats

    from scl_framework.detectors.input_shift import ks_statistics

    rng = np.random.default_rng(4)
    a, b = rng.normal(size=(300, 3)), rng.normal(0.3, 1.0, size=(40, 3))
    a[:, 2], b[:, 2] = np.round(a[:, 2]), np.round(b[:, 2])  # ties within and across the samples
    expected = stats.ks_2samp(a, b, axis=0).statistic
    assert np.allclose(ks_statistics(a, b), expected, atol=1e-12)


@pytest.mark.slow
def test_the_bench_figure_is_measured_per_window_on_a_stream_with_a_move():
    from scl_framework.experiments.bench_input_shift import input_shift_window_ms

    figure = input_shift_window_ms(quick=True)
    assert len(figure["ms"]) == 3 and all(ms > 0 for ms in figure["ms"])
    assert figure["windows"] == 600 and figure["detected"] >= 1  # the square -> hall move is found


def walker_frames(speeds, start: float, seconds: float, seed: int, first_id: int):
    """Frames of :func:`straight_walkers`' pedestrians (ids from ``first_id``), from ``start`` on."""
    rng = np.random.default_rng(seed)
    headings = rng.uniform(-np.pi, np.pi, len(speeds))
    vel = np.stack([np.asarray(speeds) * np.cos(headings), np.asarray(speeds) * np.sin(headings)], axis=1)
    origin = np.stack([np.zeros(len(speeds)), 4.0 * np.arange(len(speeds))], axis=1)
    ids = np.arange(first_id, first_id + len(speeds))
    return [Frame(start + k * DT, ids, origin + vel * k * DT, vel) for k in range(round(seconds / DT))]


@pytest.mark.slow
def test_the_live_learner_gives_its_detector_the_inputs():
    """`OnlineLearner` + `input-shift`: the same slow-then-fast move is found live (its inputs
    arrive with the examples' futures, t_pred later than in `scl stream`)."""
    rng = np.random.default_rng(0)
    stream = (walker_frames(rng.uniform(0.7, 1.0, 6), 0.0, 90.0, 1, 0)
              + walker_frames(rng.uniform(1.5, 1.9, 6), 90.0, 90.0, 2, 100))
    config = RunConfig(predictor="cv", strategy="vanilla", task_length=1000.0, plugins=[])
    with OnlineLearner(config, boundaries="input-shift") as learner:
        for frame in stream:
            learner.observe(frame)
        assert learner.wait(60)
        assert len(learner.boundaries) == 1 and 90.0 < learner.boundaries[0] <= 90.0 + 30.0 + config.t_pred * DT
        assert learner.live_errors and max(error for _, error in learner.live_errors) < 1e-3  # CV exact throughout
