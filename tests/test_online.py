"""The live API: predictions at any time, background adaptation, atomic swap, divergence guard, maps."""
from __future__ import annotations

import threading

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from scl_framework.core import checkpoint_io
from scl_framework.core.frame import DT, Frame
from scl_framework.learning.hookspecs import hookimpl
from scl_framework.core.maps import OccupancyMap
from scl_framework.drivers.online_learner import OnlineLearner
from scl_framework.learning.trainer import all_finite as finite_parameters
from scl_framework.sources.environment import build_environment
from scl_framework.predictors.lstm import VelocityLSTM
from scl_framework.core.config import RunConfig
from scl_framework.learning.trainer import TrainConfig

TINY = dict(predictor="lstm", predictor_options={"hidden": 8}, train=TrainConfig(steps=5, eval_every=0), plugins=[])


def tiny(**overrides) -> RunConfig:
    """A small live learner's configuration, no installed plugins (each test adds what it checks)."""
    return RunConfig(**{**TINY, **overrides})


def frames(seconds: float, agents: int = 4, seed: int = 0):
    return list(build_environment("synthetic", seed=seed, agents=agents).frames(seconds))


def params(model):
    return [p.detach().clone() for p in model.parameters()]


def test_predictions_for_the_pedestrians_of_the_last_frame():
    with OnlineLearner(tiny(task_length=1000)) as learner:
        assert learner.predict() == {}
        for frame in frames(2, agents=3):
            learner.observe(frame)
        predicted = learner.predict()
        assert sorted(predicted) == [0, 1, 2]
        assert all(p.shape == (15, 2) and np.isfinite(p).all() for p in predicted.values())
        learner.observe(Frame(frame.time + DT, [1], frame.positions[1:2], frame.velocities[1:2]))
        assert sorted(learner.predict()) == [1]


def test_velocities_derived_when_the_tracker_gives_positions_only():
    with OnlineLearner(tiny(task_length=1000)) as learner:
        stream = frames(8, agents=2)
        for frame in stream:
            learner.observe(frame.time, frame.ids, frame.positions)
        learner.end_task()
        learner.wait(60)
        # the first sighting of each track has no velocity: left out, counted, never a made-up zero
        assert learner.stats["non_finite"] == 2
        assert learner.tasks_learned == 1


class Gate:
    """Holds an adaptation at its start until released: a deterministic 'adaptation is running'."""

    def __init__(self) -> None:
        self.entered, self.release = threading.Event(), threading.Event()

    @hookimpl
    def scl_before_task(self) -> None:
        self.entered.set()
        assert self.release.wait(60)


def test_predictions_keep_coming_from_the_current_model_during_adaptation_then_swap():
    gate = Gate()
    stream = frames(24)
    with OnlineLearner(tiny(task_length=10), plugins=[gate]) as learner:
        before = learner.model
        weights = params(before)
        for frame in stream[:51]:  # 10 s of stream: the task ends, adaptation starts
            learner.observe(frame)
        assert gate.entered.wait(30) and learner.adapting
        for frame in stream[51:60]:
            learner.observe(frame)
            assert len(learner.predict()) == 4
            assert learner.model is before
        gate.release.set()
        assert learner.wait(60)
        assert learner.model is not before and learner.tasks_learned == 1
        assert any(not torch.equal(a, b) for a, b in zip(weights, params(learner.model)))
        assert all(torch.equal(a, b) for a, b in zip(weights, params(before)))  # the old one was never trained
        assert not any(p.requires_grad for p in learner.model.parameters())


class PoisonAfterStep:
    """Injects a NaN into a parameter after optimiser step ``at``."""

    def __init__(self, at: int) -> None:
        self.at = at

    @hookimpl
    def scl_after_step(self, model, step) -> None:
        if step == self.at:
            with torch.no_grad():
                next(model.parameters()).view(-1)[0] = float("nan")


class PoisonAtTaskEnd:
    @hookimpl
    def scl_after_task(self, model) -> None:
        with torch.no_grad():
            next(model.parameters()).fill_(float("inf"))


def test_nan_parameter_mid_task_is_rolled_back_and_learning_goes_on():
    with OnlineLearner(tiny(task_length=10), plugins=[PoisonAfterStep(at=3)]) as learner:
        for frame in frames(11):
            learner.observe(frame)
        assert learner.wait(60)
        assert learner.stats["guard_rollbacks"] == 1 and learner.tasks_learned == 1
        assert finite_parameters(learner.model.parameters()) and finite_parameters(learner._trainer.model.parameters())
        assert all(np.isfinite(p).all() for p in learner.predict().values())


def test_broken_model_after_adaptation_is_never_served():
    with OnlineLearner(tiny(task_length=10), plugins=[PoisonAtTaskEnd()]) as learner:
        served = learner.model
        for frame in frames(21):
            learner.observe(frame)
        assert learner.wait(60)
        assert learner.stats["rollbacks"] == 2 and learner.model is served
        assert finite_parameters(learner._trainer.model.parameters())  # rolled back to the serving model, ready for the next task
        assert all(np.isfinite(p).all() for p in learner.predict().values())


def test_non_finite_loss_step_is_skipped():
    from scl_framework.pipeline.examples import aggregate_task
    from scl_framework.learning.trainer import Trainer
    from scl_framework.learning.factories import plugin_manager
    from scl_framework.learning.metrics import prediction_loss
    from scl_framework.core.types import TaskInfo

    calls = []

    def sometimes_nan(model, batch):
        calls.append(1)
        loss = prediction_loss(model, batch)
        return loss * float("nan") if len(calls) == 2 else loss

    model = VelocityLSTM(hidden=8)
    data, _ = aggregate_task(frames(10), (), 0, 15, 15, 1)
    trainer = Trainer(model, plugin_manager([]).hook, TrainConfig(steps=4, eval_every=0), loss_fn=sometimes_nan)
    trainer.adapt(TaskInfo(0, "t", 1, 4), data)
    assert trainer.skipped_steps == 1 and trainer.rollbacks == 0 and finite_parameters(model.parameters())


def test_non_finite_parameter_after_the_last_step_is_rolled_back_at_task_end():
    from scl_framework.learning.factories import plugin_manager
    from scl_framework.core.types import TaskInfo
    from scl_framework.pipeline.examples import aggregate_task
    from scl_framework.learning.trainer import Trainer

    model = VelocityLSTM(hidden=8)
    data, _ = aggregate_task(frames(10), (), 0, 15, 15, 1)
    trainer = Trainer(model, plugin_manager([PoisonAfterStep(at=4)]).hook, TrainConfig(steps=4, eval_every=0))
    trainer.adapt(TaskInfo(0, "t", 1, 4), data)
    assert trainer.rollbacks == 1 and trainer.skipped_steps == 0 and finite_parameters(model.parameters())


class MapSpy:
    out_keys = ()

    def __init__(self) -> None:
        self.seen = []

    def __call__(self, frame):
        self.seen.append(frame.occupancy)
        return TensorDict({}, batch_size=[len(frame)])


def test_map_given_once_then_updated():
    spy = MapSpy()

    class SpyLSTM(VelocityLSTM):
        def feature_extractors(self):
            return (spy,)

    first, second = OccupancyMap.empty(30, 30), OccupancyMap.empty(40, 40)
    stream = [Frame(f.time, f.ids, f.positions, f.velocities) for f in frames(2)]
    with OnlineLearner(tiny(task_length=1000), predictor=SpyLSTM(hidden=8), occupancy=first) as learner:
        learner.observe(stream[0])
        learner.set_map(second)
        learner.observe(stream[1])
    assert spy.seen[0] is first and spy.seen[-1] is second


def test_checkpoint_at_task_boundary_restores_the_learner(tmp_path):
    path = tmp_path / "online.pt"
    with OnlineLearner(tiny(task_length=10), checkpoint=path) as learner:
        for frame in frames(11):
            learner.observe(frame)
        assert learner.wait(60)
        weights = params(learner.model)
    with OnlineLearner(tiny(task_length=10), checkpoint=path) as restored:
        assert restored.tasks_learned == 1
        assert all(torch.equal(a, b) for a, b in zip(weights, params(restored.model)))


def test_malformed_frames_never_raise():
    with OnlineLearner(tiny(task_length=1000)) as learner:
        learner.observe(0.0, [1, 2], [[0.0, 0.0]], [[1.0, 0.0]])  # lengths disagree
        learner.observe(0.2, [1], [[np.nan, 0.0]], [[1.0, 0.0]])
        learner.observe(float("nan"), [1], [[0.0, 0.0]], [[1.0, 0.0]])
        learner.observe(0.4, [], np.zeros((0, 2)), np.zeros((0, 2)))
        assert learner.stats["malformed_frames"] == 1 and learner.stats["skipped_frames"] == 1
        assert learner.predict() == {}


@pytest.mark.parametrize("strategy", ["vanilla"])
def test_end_task_without_examples_starts_nothing(strategy):
    with OnlineLearner(tiny(strategy=strategy, task_length=1000)) as learner:
        for frame in frames(1):
            learner.observe(frame)
        assert learner.end_task() is None and not learner.adapting


@pytest.mark.slow
def test_latency_bench_measures_while_an_adaptation_runs():
    from scl_framework.experiments.bench_latency import predict_latency_ms

    figures = predict_latency_ms(pedestrians=5, frames=20, predictor="lstm", predictor_options={"hidden": 8})
    assert set(figures) == {"p50", "p99", "n"} and figures["n"] > 0 and 0 < figures["p50"] <= figures["p99"]


def test_serving_reuses_the_aggregated_grid_features_and_predicts_exactly_as_alone():
    """Serving shares the aggregator's extractors (the grid is embedded once a frame): same predictions."""
    import copy
    from collections import Counter

    from scl_framework.pipeline.aggregation import clean_frame
    from scl_framework.drivers.serving import StreamingPredictor

    env = build_environment("hall", agents=6, seed=1)
    small = {"checkpoint": None, "ego": 4, "grid": 4, "social": 4, "joint": 8, "head": 8, "residual": False}
    with OnlineLearner(tiny(predictor="lstm_grid", predictor_options=small, task_length=1000,
                                train=TrainConfig(steps=1, eval_every=0)), occupancy=env.occupancy) as learner:
        shared = learner.model.feature_extractors()
        assert all(a is b for a, b in zip(shared, learner._trainer.model.feature_extractors()))
        alone = StreamingPredictor(copy.deepcopy(learner.model))  # its own extractors
        assert all(a is not b for a, b in zip(shared, alone.predictor.feature_extractors()))
        for frame in env.frames(6.0):
            learner.observe(frame)
            frame = clean_frame(Frame(frame.time, frame.ids, frame.positions, frame.velocities, env.occupancy),
                                Counter())
            velocity = alone(frame).double().numpy()
            expected = frame.positions[:, None, :] + np.cumsum(velocity, axis=1) * DT
            predicted = learner.predict()
            assert all(np.array_equal(predicted[i], expected[row]) for row, i in enumerate(frame.ids.tolist()))


def test_the_adaptation_thread_runs_niced_on_linux():
    import os
    import sys

    if not sys.platform.startswith("linux"):
        pytest.skip("per-thread nice values are a Linux feature")
    def nice():
        return os.getpriority(os.PRIO_PROCESS, threading.get_native_id())

    with OnlineLearner(tiny(task_length=1000), training_nice=3) as learner:
        assert learner._worker.submit(nice).result() == min(nice() + 3, 19)


def test_simulator_as_live_source_with_the_grid_predictor_and_its_map(learns_one_task_live):
    env = build_environment("square", agents=4, seed=3)
    small = {"checkpoint": None, "ego": 4, "grid": 4, "social": 4, "joint": 8, "head": 8}
    config = tiny(predictor="lstm_grid", strategy="ewc+coreset", predictor_options=small, task_length=8.0,
                  strategy_options={"ewc": {"mode": "online"}, "coreset": {"size": 20, "update": 5}},
                  train=TrainConfig(steps=2, eval_every=0))
    learns_one_task_live(config, env)


def test_tasks_closing_faster_than_adaptation_merge_instead_of_queueing():
    gate = Gate()
    with OnlineLearner(tiny(task_length=6), plugins=[gate]) as learner:
        for frame in frames(6 * 4 + 1):  # closes tasks at 6, 12, 18 and 24 s
            learner.observe(frame)
        assert gate.entered.wait(30)
        gate.release.set()
        assert learner.wait(60)
        # task 0 was running; tasks 1, 2 and 3 waited and were learned as one
        assert learner.stats["merged_tasks"] == 2 and learner.tasks_learned == 2


def test_tracking_plugins_log_the_live_run(tmp_path):
    import mlflow
    from scl_framework.plugins.mlflow_tracking import MlflowTracking

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    learner = OnlineLearner(tiny(task_length=10), plugins=[MlflowTracking()], plugin_options={"tracking_uri": uri})
    with learner:
        for frame in frames(11):
            learner.observe(frame)
    run = mlflow.MlflowClient(uri).get_run(learner.run_info["mlflow_run_id"])
    assert run.info.status == "FINISHED" and run.data.params["mode"] == "online"
    assert len(mlflow.MlflowClient(uri).get_metric_history(run.info.run_id, "loss/task")) == 5


class CountingDetector:
    """Ends a task every ``every`` windows; counts the windows it saw over its whole life (state
    that a reset keeps, so that a restored learner must carry it)."""

    def __init__(self, every: int = 50) -> None:
        self.every, self.seen, self.since_reset = every, 0, 0

    def observe(self, observation) -> bool:
        self.seen += 1
        self.since_reset += 1
        return self.since_reset >= self.every

    def reset(self) -> None:
        self.since_reset = 0

    def state_dict(self):
        return {"seen": self.seen, "since_reset": self.since_reset}

    def load_state_dict(self, state) -> None:
        self.seen, self.since_reset = state["seen"], state["since_reset"]


def test_a_checkpoint_restores_the_detector_state(tmp_path):
    path = tmp_path / "online.pt"
    with OnlineLearner(tiny(task_length=1000), checkpoint=path, boundaries=CountingDetector()) as learner:
        for frame in frames(12):
            learner.observe(frame)
        assert learner.wait(60) and learner.tasks_learned == 1
        assert learner.detector.detector.seen > 50  # it went on observing the next task
    at_boundary = checkpoint_io.load(path)["parts"]["detector"]["detector"]
    assert at_boundary == {"seen": 50, "since_reset": 0}  # as it was at the task's end
    fresh = CountingDetector()
    with OnlineLearner(tiny(task_length=1000), checkpoint=path, boundaries=fresh) as restored:
        assert restored.tasks_learned == 1 and fresh.state_dict() == at_boundary


class Consolidations:
    def __init__(self) -> None:
        self.calls: list[tuple[str, int, int]] = []

    @hookimpl
    def scl_before_task(self, task, task_data) -> None:
        self.calls.append(("before_task", task.index, len(task_data)))

    @hookimpl
    def scl_interim_adaptation(self, task, task_data) -> None:
        self.calls.append(("interim", task.index, len(task_data)))

    @hookimpl
    def scl_after_task(self, task, task_data) -> None:
        self.calls.append(("after_task", task.index, len(task_data)))


def test_between_boundaries_the_learner_adapts_without_consolidating(tmp_path):
    seen = Consolidations()
    config = tiny(task_length=1000, strategy="ewc")
    stream = frames(16)
    with OnlineLearner(config, plugins=[seen], boundaries=CountingDetector(every=75), adapt_every=4.0) as learner:
        served = learner.model
        for frame in stream[:70]:  # 14 s: the first examples are complete at 6 s; no boundary yet
            learner.observe(frame)
            learner.wait(60)  # one adaptation at a time, so that none is replaced in the queue
        interim = learner.stats["interim_adaptations"]
        assert interim >= 2 and learner.tasks_learned == 0
        assert learner.model is not served  # the serving model follows the task
        assert learner.session.strategies[0].state_dict()["entries"] == []  # EWC consolidated nothing
        for frame in stream[70:]:  # the boundary at the 75th window
            learner.observe(frame)
            learner.wait(60)
        assert learner.tasks_learned == 1
    kinds = [kind for kind, _, _ in seen.calls]
    assert kinds[:interim + 2] == ["before_task", *["interim"] * interim, "after_task"]  # before_task once
    assert {index for _, index, _ in seen.calls[:interim + 2]} == {0}
    sizes = [n for _, _, n in seen.calls[1:interim + 2]]
    assert sizes == sorted(sizes) and sizes[0] < sizes[-1]  # each adaptation learns the task's examples so far
    assert len(learner.session.strategies[0].state_dict()["entries"]) == 1  # consolidated at the boundary, once
