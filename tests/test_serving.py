"""The served model: the best of the adapted, pre-trained and constant-velocity models, with hysteresis."""
from __future__ import annotations

import json

import numpy as np
import pytest

from scl_framework.cli.main import main
from scl_framework.core import schema
from scl_framework.core.config import RunConfig
from scl_framework.core.frame import DT, Frame
from scl_framework.core.maps import OccupancyMap, save_ros_map
from scl_framework.drivers.model_choice import CANDIDATES, ModelChoice
from scl_framework.drivers.online_learner import OnlineLearner
from scl_framework.learning.hookspecs import hookimpl
from scl_framework.learning.trainer import TrainConfig
from scl_framework.predictors.cv import ConstantVelocity
from scl_framework.sources.environment import build_environment


def feed(choice: ModelChoice, seconds: float, start: float, errors) -> None:
    """``errors(k) -> {candidate: error}`` for frame k; 5 predictions per frame, all with that error."""
    for k in range(round(seconds / DT)):
        choice.update(start + k * DT, {name: np.full(5, e) for name, e in errors(k).items()})


def test_hysteresis_keeps_the_incumbent_through_noise_and_switches_on_a_lasting_lead():
    # cv beats adapted by 20 % for 0.4 s, then loses by 20 % for 0.4 s, over and over
    noisy = lambda k: {"adapted": 0.3, "pretrained": 0.5, "cv": 0.24 if k // 2 % 2 else 0.36}
    steady = ModelChoice("best", window_s=2.0, margin=0.1, hold_s=1.0)
    feed(steady, 20.0, 0.0, noisy)
    assert steady.switches == [{"time": 0.0, "model": "adapted"}]
    jumpy = ModelChoice("best", window_s=DT, margin=0.0, hold_s=0.0)  # no hysteresis: the same noise flaps
    feed(jumpy, 20.0, 0.0, noisy)
    assert len(jumpy.switches) > 20
    feed(steady, 5.0, 20.0, lambda k: {"adapted": 0.3, "pretrained": 0.5, "cv": 0.2})  # a lasting lead
    assert [s["model"] for s in steady.switches] == ["adapted", "cv"]
    assert 21.0 <= steady.switches[1]["time"] <= 23.0  # once the window shows it (1 s), held 1 s
    assert steady.served == "cv" and steady.means == {"adapted": 0.3, "pretrained": 0.5, "cv": 0.2}
    fixed = ModelChoice("adapted")  # the paper's protocol: errors kept, never a switch
    feed(fixed, 5.0, 0.0, lambda k: {"adapted": 0.9, "cv": 0.1})
    assert fixed.switches == [{"time": 0.0, "model": "adapted"}] and fixed.means["cv"] == pytest.approx(0.1)


class ScaledVelocity(ConstantVelocity):
    """Constant velocity times ``gain``: constant velocity itself at 1; worse, and finite, above."""

    def __init__(self, gain: float = 1.0) -> None:
        super().__init__()
        self.gain = gain

    def forward(self, td):
        super().forward(td)
        td.set(schema.PRED_VEL, td.get(schema.PRED_VEL) * self.gain)
        return td


class Overshoot:
    """Makes every adaptation leave the model predicting 20 % too fast: the adapted model turns worse
    than constant velocity by about the margin the simulated moves show (13-55 %, docs/serving.md)."""

    @hookimpl
    def scl_after_task(self, model) -> None:
        model.gain = 1.2


def test_after_the_adapted_model_turns_worse_than_cv_the_served_one_is_within_10_percent_of_the_best():
    config = RunConfig(predictor="cv", task_length=10.0, train=TrainConfig(steps=0, eval_every=0), plugins=[])
    with OnlineLearner(config, predictor=ScaledVelocity(), plugins=[Overshoot()], serve="best") as learner:
        for frame in build_environment("synthetic", seed=0, agents=6).frames(45.0):
            learner.observe(frame)
            learner.wait()  # the adaptation at 10 s ends before the next frame: a deterministic move
            if learner.status()["serving"] != "adapted":  # constant velocity, or the pre-trained model: the same
                cv = frame.positions[:, None] + frame.velocities[:, None] * DT * np.arange(1, 16)[None, :, None]
                assert np.allclose(np.stack([learner.predict()[i] for i in frame.ids.tolist()]), cv, atol=1e-4)
        after = [(n, e) for t, n, e in learner.live_scores if 10.0 <= t < 40.0]
        means = {name: np.average([e[name] for _, e in after], weights=[n for n, _ in after])
                 for name in (*CANDIDATES, "served")}
        assert means["adapted"] > 1.2 * means["cv"]  # the adapted model is now clearly worse than CV
        assert means["served"] <= 1.1 * min(means[name] for name in CANDIDATES)
        assert [s["model"] for s in learner.serving][:1] == ["adapted"] and len(learner.serving) == 2
        status = learner.status()
        assert status["serving"] == learner.serving[-1]["model"] != "adapted"
        assert set(status["errors"]) == set(CANDIDATES) and status["errors"]["adapted"] > status["errors"]["cv"]
        assert status["task"] == 4 and status["last_boundary"] == pytest.approx(40.0)


def test_a_new_map_is_a_new_place_where_the_pretrained_model_serves_until_evidence_picks_another():
    square, hall = (build_environment(name, seed=0).occupancy for name in ("square", "hall"))
    frames = list(build_environment("synthetic", seed=0, agents=3).frames(14.0))
    config = RunConfig(predictor="cv", task_length=1000.0, train=TrainConfig(steps=0, eval_every=0), plugins=[])
    for serve, expected in (("best", [{"time": 0.0, "model": "adapted"}, {"time": 10.0, "model": "pretrained"}]),
                            ("adapted", [{"time": 0.0, "model": "adapted"}])):
        with OnlineLearner(config, predictor=ScaledVelocity(), serve=serve) as learner:  # all three alike
            for frame in frames:
                learner.observe(Frame(frame.time, frame.ids, frame.positions, frame.velocities,
                                      square if frame.time < 10.0 - 1e-6 else hall))
                if abs(frame.time - 10.0) < 1e-6:  # the old place's evidence is dropped: only this frame's is left
                    assert learner.status()["errors"]["adapted"] == pytest.approx(learner.live_scores[-1][2]["adapted"])
            assert learner.serving == expected


def test_scl_stream_serve_best_writes_every_switch_and_logs_it(write_stream, tmp_path, tiny_config, one_thread):
    write_stream(tmp_path / "a.csv", "straight", 30.0)
    write_stream(tmp_path / "b.csv", "circles", 30.0)
    for name, rows in (("a", slice(10, 20)), ("b", slice(60, 90))):  # two places: no obstacle in common
        grid = np.zeros((100, 100), bool)
        grid[rows, 10:50] = True
        save_ros_map(OccupancyMap(grid, 0.2, (-5.0, -5.0)), tmp_path / f"{name}.yaml")
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    flags = ["stream", "--tracks", f"{tmp_path / 'a.csv'},{tmp_path / 'b.csv'}", "--predictor", "lstm", "--config",
             str(tiny_config), "--boundaries", "fixed", "--task-length", "24", "--checkpoint-dir", str(tmp_path / "ck"),
             "--maps", f"{tmp_path / 'a.yaml'},{tmp_path / 'b.yaml'}", "--tracking-uri", uri]
    assert main([*flags, "--serve", "best", "--json", str(tmp_path / "best.json")]) == 0
    assert main([*flags, "--json", str(tmp_path / "adapted.json")]) == 0
    best, adapted = (json.loads((tmp_path / f"{name}.json").read_text()) for name in ("best", "adapted"))
    assert "serving" not in adapted
    assert {k: v for k, v in best.items() if k not in ("serving", "timing", "mlflow_run_id")} == \
           {k: v for k, v in adapted.items() if k not in ("timing", "mlflow_run_id")}
    assert best["serving"][0] == {"time": 0.0, "model": "adapted"}
    assert all(set(s) == {"time", "model"} and s["model"] in CANDIDATES for s in best["serving"])
    assert best["serving"][1]["model"] == "cv"  # a random tiny LSTM loses to constant velocity on straight walks
    assert {"time": best["true_boundaries"][0], "model": "pretrained"} in best["serving"]  # the new place's map
    from mlflow.tracking import MlflowClient

    logged = MlflowClient(uri).get_metric_history(best["mlflow_run_id"], "serving/model")
    assert [CANDIDATES[int(m.value)] for m in sorted(logged, key=lambda m: m.step)] == \
           [s["model"] for s in best["serving"]]


def test_served_predictions_are_handed_out_before_the_other_candidates_predict():
    """``observe(..., served=)`` gets what ``predict()`` returns, while only the served model has
    predicted for the frame (what ``scl live`` publishes before the rest of the frame's work)."""
    config = RunConfig(predictor="cv", task_length=1000.0, train=TrainConfig(steps=0, eval_every=0), plugins=[])
    with OnlineLearner(config, predictor=ScaledVelocity(), serve="best") as learner:
        seen = []

        def served(futures):
            seen.append((futures, set(learner._candidates)))

        stream = list(build_environment("synthetic", seed=0, agents=3).frames(3.0))
        for frame in stream:
            learner.observe(frame, served=served)
        assert len(seen) == len(stream)
        futures, made = seen[-1]
        assert made == {"adapted"} and set(learner._candidates) == set(CANDIDATES)
        assert futures.keys() == learner.predict().keys()
        assert all(np.array_equal(futures[i], learner.predict()[i]) for i in futures)
        learner.observe(Frame(frame.time + 0.1 * DT, frame.ids, frame.positions, frame.velocities), served=served)
        assert len(seen) == len(stream)  # a skipped frame serves nothing
