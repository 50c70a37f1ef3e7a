"""Combinations compose (penalties add, rehearsal data join) and every strategy's state round-trips."""
from __future__ import annotations

import io

import pytest
import torch
from tensordict import TensorDict

from scl_framework.core import registry

from scl_framework.core import schema
from scl_framework.learning.hookspecs import hookimpl
from scl_framework.learning.metrics import prediction_loss
from scl_framework.learning.factories import build_strategies, plugin_manager, strategy_parts
from scl_framework.predictors.lstm import VelocityLSTM
from scl_framework.core.types import TaskInfo
from scl_framework.learning.trainer import TrainConfig, Trainer

CONFIG = TrainConfig(steps=6, batch_size=8, eval_every=0)


def examples(index: int, n: int = 24, T: int = 4, H: int = 3) -> TensorDict:
    g = torch.Generator().manual_seed(index)
    return TensorDict({schema.OBS_VEL: torch.randn(n, T, 2, generator=g) + index,
                       schema.TARGET_VEL: torch.randn(n, T, H, 2, generator=g) - index,
                       schema.META_TASK: torch.full((n,), index)}, batch_size=[n])


def learn(strategies: list, tasks: int, extra: tuple = (), seed: int = 0) -> VelocityLSTM:
    torch.manual_seed(seed)
    model = VelocityLSTM(hidden=8, horizon=3)
    trainer = Trainer(model, plugin_manager([*strategies, *extra]).hook, CONFIG,
                      generator=torch.Generator().manual_seed(seed))
    for k in range(tasks):
        trainer.adapt(TaskInfo(k, f"t{k}", tasks, CONFIG.steps), examples(k))
    return model


class PenaltyProbe:
    """Before every step, the sum of the parts' penalties; after it, the trainer's penalty."""

    def __init__(self, parts: list, model_ref: list) -> None:
        self.parts, self.model_ref = parts, model_ref
        self.parts_seen: list[list[float]] = []
        self.seen: list[float] = []

    @hookimpl
    def scl_before_batch(self, task: TaskInfo) -> None:
        if task.index == 1:
            model = self.model_ref[0]
            with torch.no_grad():
                self.parts_seen.append([float(p.scl_loss_penalty(model=model) or 0.0) for p in self.parts])

    @hookimpl
    def scl_after_batch(self, task: TaskInfo, losses: dict) -> None:
        if task.index == 1:
            self.seen.append(losses["penalty"])


def test_a_combination_penalty_is_the_sum_of_its_parts():
    parts = build_strategies("ewc+si+mas", {"ewc": {"lam": 10.0}, "si": {"c": 10.0}, "mas": {"lam": 10.0}})
    assert [type(p).__name__ for p in parts] == ["EWC", "SI", "MAS"]
    torch.manual_seed(0)
    model = VelocityLSTM(hidden=8, horizon=3)
    probe = PenaltyProbe(parts, [model])
    trainer = Trainer(model, plugin_manager([*parts, probe]).hook, CONFIG, generator=torch.Generator().manual_seed(0))
    for k in range(2):
        trainer.adapt(TaskInfo(k, f"t{k}", 2, CONFIG.steps), examples(k))
    assert len(probe.seen) == CONFIG.steps
    assert probe.seen == pytest.approx([sum(step) for step in probe.parts_seen], rel=1e-5)
    # every part contributes once the weights leave the anchors of task 0
    assert all(value > 0 for value in probe.parts_seen[-1])


def test_rehearsal_data_of_a_combination_join():
    parts = build_strategies("coreset+offline", {"coreset": {"size": 10, "update": 4}})
    hooks = plugin_manager(parts).hook
    trainer = Trainer(VelocityLSTM(hidden=8, horizon=3), hooks, CONFIG)
    for k in range(2):
        hooks.scl_after_task(task=TaskInfo(k, f"t{k}"), model=trainer.model, task_data=examples(k),
                                  loss_fn=prediction_loss)
    joined = trainer.training_set(TaskInfo(2, "t2"), examples(2))
    assert len(joined) == 24 + 10 + 48  # the task, the coreset, every earlier task in full
    # the coreset: filled by task 0, then 4 slots overwritten by task 1
    assert torch.bincount(joined.get(schema.META_TASK)).tolist() == [24 + 6, 24 + 4, 24]


def test_scl_is_ewc_plus_coreset_and_combinations_expand_aliases():
    assert strategy_parts("scl") == ["ewc", "coreset"]
    assert strategy_parts("scl+si") == ["ewc", "coreset", "si"]
    assert strategy_parts("coreset+scl") == ["coreset", "ewc"]


def flatten(state, prefix: str = ""):
    if isinstance(state, dict):
        for key, value in state.items():
            yield from flatten(value, f"{prefix}/{key}")
    elif isinstance(state, (list, tuple)):
        for i, value in enumerate(state):
            yield from flatten(value, f"{prefix}/{i}")
    else:
        yield prefix, state


def assert_same_state(a: dict, b: dict) -> None:
    fa, fb = dict(flatten(a)), dict(flatten(b))
    assert fa.keys() == fb.keys()
    for key in fa:
        if isinstance(fa[key], torch.Tensor):
            assert torch.equal(fa[key], fb[key]), key
        else:
            assert fa[key] == fb[key], key


BUILT_INS = [name for name in registry.names("strategies") if name != "scl"]


def test_every_built_in_is_tested_here():
    assert {"vanilla", "ewc", "coreset", "si", "offline", "mas"} <= set(BUILT_INS)


@pytest.mark.parametrize("name", BUILT_INS)
def test_state_dict_round_trips_through_weights_only_torch_load(name):
    options = {"coreset": {"size": 10, "update": 4}}
    options = {name: options[name]} if name in options else {}
    [strategy] = build_strategies(name, options, seed=1)
    model = learn([strategy], tasks=2)
    buffer = io.BytesIO()
    torch.save(strategy.state_dict(), buffer)
    buffer.seek(0)
    [restored] = build_strategies(name, options, seed=99)
    restored.load_state_dict(torch.load(buffer, weights_only=True))
    assert_same_state(strategy.state_dict(), restored.state_dict())
    # the restored strategy behaves the same: penalty, rehearsal data, the next task boundary
    with torch.no_grad():
        for p in model.parameters():
            p.add_(0.01)
    hooks = [plugin_manager([s]).hook for s in (strategy, restored)]
    penalties = [[float(p.detach()) for p in h.scl_loss_penalty(task=TaskInfo(2, "t2"), model=model) if p is not None]
                 for h in hooks]
    assert penalties[0] == penalties[1]
    data = [h.scl_train_data(task=TaskInfo(2, "t2"), task_data=examples(2)) for h in hooks]
    for a, b in zip(*data):
        assert (a == b).all()
    for h in hooks:
        h.scl_after_task(task=TaskInfo(2, "t2"), model=model, task_data=examples(2), loss_fn=prediction_loss)
    assert_same_state(strategy.state_dict(), restored.state_dict())
