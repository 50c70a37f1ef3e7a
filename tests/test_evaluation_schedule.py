"""The evaluation schedule (eval_every, eval_sets), batched evaluation in inference mode, its timing."""
from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict
from torch import nn

from scl_framework.core import schema
from scl_framework.core.config import RunConfig, TrainConfig
from scl_framework.core.errors import UserError
from scl_framework.core.types import TaskInfo
from scl_framework.learning.factories import plugin_manager
from scl_framework.learning.hookspecs import hookimpl
from scl_framework.learning.metrics import evaluate, evaluate_sets
from scl_framework.learning.predictor import Predictor
from scl_framework.learning.trainer import Trainer


class Linear(Predictor):
    def __init__(self) -> None:
        super().__init__()
        self.linear = nn.Linear(2, 4)

    def forward(self, td):
        td.set(schema.PRED_VEL, self.linear(td.get(schema.OBS_VEL)).unflatten(-1, (2, 2)))
        return td


def data(n: int, seed: int) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    return TensorDict({schema.OBS_VEL: torch.randn(n, 3, 2, generator=g),
                       schema.TARGET_VEL: torch.randn(n, 3, 2, 2, generator=g)}, batch_size=[n])


class Evaluations:
    def __init__(self) -> None:
        self.seen: list[tuple[int, int, list[str]]] = []

    @hookimpl
    def scl_evaluation(self, task, step, results) -> None:
        self.seen.append((task.index, step, sorted(results)))


VALIDATION = {"a": data(5, 1), "b": data(7, 2), "c": data(3, 3)}


def run_tasks(**train) -> list[tuple[int, int, list[str]]]:
    recorder = Evaluations()
    trainer = Trainer(Linear(), plugin_manager([recorder]).hook, TrainConfig(steps=6, batch_size=4, **train))
    for index, name in enumerate(VALIDATION):
        trainer.adapt(TaskInfo(index, name, 3, steps=6), data(16, 10 + index), VALIDATION)
    return recorder.seen


def test_eval_every_0_evaluates_only_after_each_task():
    assert run_tasks(eval_every=0) == [(i, 6 * (i + 1), ["a", "b", "c"]) for i in range(3)]


def test_eval_every_evaluates_during_the_task_and_after_it():
    seen = run_tasks(eval_every=2)
    assert [(t, s) for t, s, _ in seen] == [(0, 2), (0, 4), (0, 6), (1, 8), (1, 10), (1, 12),
                                            (2, 14), (2, 16), (2, 18)]
    assert all(sets == ["a", "b", "c"] for _, _, sets in seen)


@pytest.mark.parametrize("which, during", [("current", [["a"], ["b"], ["c"]]),
                                           ("seen", [["a"], ["a", "b"], ["a", "b", "c"]])])
def test_eval_sets_narrows_the_evaluations_during_a_task_never_after_it(which, during):
    seen = run_tasks(eval_every=3, eval_sets=which)
    assert [sets for _, _, sets in seen] == [during[0], ["a", "b", "c"], during[1], ["a", "b", "c"],
                                             during[2], ["a", "b", "c"]]


def test_bad_schedules_are_one_line_errors():
    with pytest.raises(UserError, match="unknown eval_sets 'some'; known: all, seen, current"):
        TrainConfig(eval_sets="some")
    with pytest.raises(UserError, match="eval_every must be >= 0"):
        TrainConfig(eval_every=-1)


def test_flags_are_merged_over_the_config_files_train_table(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text("[train]\nsteps = 7\neval_every = 3\n")
    config = RunConfig.resolve(path, train={"eval_every": 0, "eval_sets": None})
    assert (config.train.steps, config.train.eval_every, config.train.eval_sets) == (7, 0, "all")
    assert RunConfig.resolve(path).train.eval_every == 3


def test_joined_sets_give_each_sets_own_errors_in_inference_mode():
    model = Linear().train()
    joined = evaluate_sets(model, VALIDATION, batch_size=4)  # batches cross the sets' borders
    assert model.training  # the mode is restored
    for name, examples in VALIDATION.items():
        alone = evaluate(model, examples)
        assert joined[name].n == len(examples)
        torch.testing.assert_close(joined[name].ade, alone.ade)
        torch.testing.assert_close(joined[name].fde, alone.fde)
        assert not joined[name].ade.is_inference() and not joined[name].ade.requires_grad
    # the model trains right after an evaluation (no inference tensors kept anywhere)
    loss = model(VALIDATION["a"].clone()).get(schema.PRED_VEL).sum()
    loss.backward()
    assert model.linear.weight.grad is not None


def test_trainer_times_its_evaluations():
    trainer = Trainer(Linear(), plugin_manager([]).hook, TrainConfig(steps=4, batch_size=4, eval_every=2))
    assert trainer.eval_s == 0.0
    trainer.adapt(TaskInfo(0, "a", 1, steps=4), data(16, 0), VALIDATION)
    assert trainer.eval_s > 0.0


@pytest.mark.slow
def test_a_run_keeps_every_curve_point_and_reports_its_timing():
    from scl_framework.drivers.sequence import run_sequence

    config = RunConfig(predictor="lstm", predictor_options={"hidden": 8}, tasks=["synthetic", "synthetic"],
                       task_length=16.0, val_size=8, stride=5, plugins=[],
                       train=TrainConfig(steps=4, batch_size=8, eval_every=2, eval_sets="current"))
    outcome = run_sequence(config)
    curve, timing = outcome.result["curve"], outcome.result["timing"]
    assert curve["task"] == [-1, 0, 0, 1, 1]  # start, mid-task, after task, for each task
    for metric in ("ade", "fde"):
        first, second = curve[metric]["synthetic"], curve[metric]["synthetic-2"]
        assert len(first) == len(second) == len(curve["step"])
        assert math.isnan(first[3]) and not math.isnan(second[3])  # task 1 mid-task: its own set only
        assert not any(math.isnan(v) for v in first[:3] + first[4:])
    assert timing["eval_s"] > 0 and timing["train_s"] > 0
    assert timing["train_s"] < sum(timing["adapt_s"])  # the adaptations less their evaluations
