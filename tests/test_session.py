"""One session for both drivers: one checkpoint format, read where it makes sense, refused where not."""
from __future__ import annotations

import pytest
import torch

from scl_framework.core import checkpoint_io
from scl_framework.core.config import RunConfig
from scl_framework.core.errors import UserError
from scl_framework.drivers.online_learner import OnlineLearner
from scl_framework.drivers.sequence import run_sequence
from scl_framework.learning.hookspecs import hookimpl
from scl_framework.learning.trainer import TrainConfig
from scl_framework.sources.environment import build_environment


def config(**overrides) -> RunConfig:
    base = dict(predictor="lstm", strategy="ewc", tasks=["synthetic", "synthetic"], task_length=16.0, val_size=8,
                stride=5, predictor_options={"hidden": 8}, plugins=[],
                train=TrainConfig(steps=3, batch_size=8, eval_every=0))
    return RunConfig(**{**base, **overrides})


def weights(model: torch.nn.Module) -> list[torch.Tensor]:
    return [p.detach().clone() for p in model.parameters()]


def test_the_live_learner_continues_from_a_sequence_checkpoint(tmp_path):
    path = tmp_path / "stream.pt"
    outcome = run_sequence(config(), checkpoint=path)
    saved = checkpoint_io.load(path)
    assert (saved["format"], saved["version"], saved["driver"], saved["tasks_learned"]) == ("scl-session", 3,
                                                                                           "sequence", 2)
    with OnlineLearner(config(), checkpoint=path) as learner:
        assert learner.tasks_learned == 2
        assert all(torch.equal(a, b) for a, b in zip(weights(outcome.predictor), weights(learner.model)))
        assert len(learner.session.strategies[0].state_dict()["entries"]) == 2  # EWC's importances came along


def test_a_checkpoint_of_another_strategy_is_refused_by_the_live_learner(tmp_path):
    path = tmp_path / "stream.pt"
    run_sequence(config(), checkpoint=path)
    with pytest.raises(UserError, match="another predictor or strategy"):
        OnlineLearner(config(strategy="si"), checkpoint=path)


def test_a_live_checkpoint_is_refused_by_a_resumed_sequence(tmp_path):
    path = tmp_path / "online.pt"
    with OnlineLearner(config(task_length=10), checkpoint=path) as learner:
        for frame in build_environment("synthetic", agents=4, seed=0).frames(11):
            learner.observe(frame)
        assert learner.wait(60)
    assert checkpoint_io.load(path)["driver"] == "online"
    with pytest.raises(UserError, match=r"live learner \(OnlineLearner\) has no task sequence") as error:
        run_sequence(config(), checkpoint=path, resume=True)
    assert "\n" not in str(error.value)


def test_a_checkpoint_of_the_old_format_is_refused_with_its_version(tmp_path):
    path = tmp_path / "old.pt"
    checkpoint_io.save_atomic({"version": 1, "fingerprint": "x", "next_task": 1}, path)
    with pytest.raises(UserError, match="format unknown 1"):
        run_sequence(config(), checkpoint=path, resume=True)


class Recorder:
    def __init__(self) -> None:
        self.calls: list[str] = []

    @hookimpl
    def scl_run_start(self) -> None:
        self.calls.append("start")

    @hookimpl
    def scl_run_end(self) -> None:
        self.calls.append("end")

    @hookimpl
    def scl_run_failed(self, error: BaseException) -> None:
        self.calls.append(f"failed: {error}")


def test_the_live_learner_reports_a_failure_of_its_caller_to_the_plugins():
    recorder = Recorder()
    with pytest.raises(RuntimeError):
        with OnlineLearner(config(), plugins=[recorder]):
            raise RuntimeError("robot fell over")
    assert recorder.calls == ["start", "failed: robot fell over"]
    clean = Recorder()
    with OnlineLearner(config(), plugins=[clean]):
        pass
    assert clean.calls == ["start", "end"]
