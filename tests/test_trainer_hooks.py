"""The trainer's hooks: call order at task boundaries, penalties, task-loss-only gradients, replacement gradients."""
from __future__ import annotations

import torch
from tensordict import TensorDict
from torch import nn

from scl_framework.core import schema
from scl_framework.learning.hookspecs import hookimpl
from scl_framework.learning.metrics import prediction_loss
from scl_framework.learning.factories import plugin_manager
from scl_framework.learning.predictor import Predictor
from scl_framework.core.types import TaskInfo
from scl_framework.learning.trainer import TrainConfig, Trainer


class Recorder:
    def __init__(self) -> None:
        self.calls: list[str] = []

    def _log(name):
        def impl(self, task):
            self.calls.append(f"{name}:{task.index}")
        impl.__name__ = name
        return hookimpl(impl)

    scl_before_task = _log("scl_before_task")
    scl_before_epoch = _log("scl_before_epoch")
    scl_after_epoch = _log("scl_after_epoch")
    scl_before_batch = _log("scl_before_batch")
    scl_after_backward = _log("scl_after_backward")
    scl_loss_penalty = _log("scl_loss_penalty")
    scl_before_step = _log("scl_before_step")
    scl_after_step = _log("scl_after_step")
    scl_after_batch = _log("scl_after_batch")
    scl_after_task = _log("scl_after_task")
    scl_evaluation = _log("scl_evaluation")
    scl_task_end = _log("scl_task_end")

    @hookimpl
    def scl_train_data(self, task):
        self.calls.append(f"scl_train_data:{task.index}")


def test_hook_order_at_task_boundaries(linear):
    recorder = Recorder()
    model = linear.Predictor()
    trainer = Trainer(model, plugin_manager([recorder]).hook, TrainConfig(steps=3, batch_size=12, eval_every=0))
    for index in range(2):
        trainer.adapt(TaskInfo(index, f"t{index}", 2, steps=3), linear.dataset(), {"val": linear.dataset(4)})
    step = ["scl_before_batch", "scl_after_backward", "scl_loss_penalty", "scl_before_step", "scl_after_step",
            "scl_after_batch"]
    expected = []
    for i in range(2):
        expected += [f"scl_before_task:{i}", f"scl_train_data:{i}"]
        for epoch in range(3):  # 12 examples, batch 12: one batch per epoch
            expected += [f"scl_before_epoch:{i}"] + [f"{s}:{i}" for s in step] + [f"scl_after_epoch:{i}"]
        expected += [f"scl_after_task:{i}", f"scl_evaluation:{i}", f"scl_task_end:{i}"]
    assert recorder.calls == expected
    assert trainer.step == 6


class L2Penalty:
    def __init__(self, weight: float) -> None:
        self.weight = weight
        self.grads_seen: list[torch.Tensor] = []

    @hookimpl
    def scl_loss_penalty(self, model):
        return self.weight * model.linear.weight.pow(2).sum()

    @hookimpl
    def scl_after_backward(self, model):
        self.grads_seen.append(model.linear.weight.grad.clone())


def test_penalties_are_summed_into_the_loss_and_after_backward_sees_the_task_loss_only(linear):
    torch.manual_seed(0)
    data = linear.dataset(n=8)
    model = linear.Predictor()
    start = model.linear.weight.detach().clone()
    penalties = [L2Penalty(0.3), L2Penalty(0.2)]
    config = TrainConfig(steps=1, batch_size=8, lr=0.1, weight_decay=0.0, grad_clip=0.0)
    trainer = Trainer(model, plugin_manager(penalties).hook, config)
    trainer.adapt(TaskInfo(0, "t", 1, steps=1), data)

    reference = linear.Predictor()
    reference.linear.weight.data.copy_(start)
    task_loss = prediction_loss(reference, data.clone()).mean()
    task_grad, = torch.autograd.grad(task_loss, reference.linear.weight)
    for p in penalties:  # grads in after_backward: the task loss alone
        torch.testing.assert_close(p.grads_seen[0], task_grad)
    total_grad = task_grad + 2 * (0.3 + 0.2) * start  # d/dW of sum_i w_i ||W||^2
    # Adam's first step moves each weight by lr * sign(gradient)
    torch.testing.assert_close(model.linear.weight.detach(), start - 0.1 * torch.sign(total_grad), atol=1e-6, rtol=0)


class Rehearsal:
    def __init__(self, extra: TensorDict) -> None:
        self.extra = extra

    @hookimpl
    def scl_train_data(self):
        return self.extra


def test_rehearsal_data_joins_the_training_set(linear):
    model = linear.Predictor()
    extra_a, extra_b = linear.dataset(n=3, seed=1), linear.dataset(n=5, seed=2)
    trainer = Trainer(model, plugin_manager([Rehearsal(extra_a), Rehearsal(extra_b)]).hook)
    joined = trainer.training_set(TaskInfo(0, "t"), linear.dataset(n=4))
    assert len(joined) == 12
    assert any(torch.equal(row, extra_b[schema.OBS_VEL][0]) for row in joined[schema.OBS_VEL])


def test_fixed_predictors_are_not_trained_but_still_hit_the_boundary_hooks(linear):
    recorder = Recorder()
    from scl_framework.predictors.cv import ConstantVelocity

    Trainer(ConstantVelocity(horizon=2), plugin_manager([recorder]).hook).adapt(TaskInfo(0, "t", steps=0), linear.dataset())
    assert recorder.calls == ["scl_before_task:0", "scl_train_data:0", "scl_after_task:0", "scl_task_end:0"]
