"""SI: importances on a quadratic loss by hand, and a real (non-zero) effect on CPU."""
from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torch import nn

from scl_framework.learning.factories import plugin_manager
from scl_framework.core.types import TaskInfo
from scl_framework.strategies.si import SI
from scl_framework.learning.trainer import TrainConfig, Trainer


class Point(nn.Module):
    def __init__(self, start) -> None:
        super().__init__()
        self.theta = nn.Parameter(torch.tensor(start, dtype=torch.float64))


def test_importances_on_a_quadratic_loss_match_a_hand_computation():
    # L = 0.5 * sum a_i theta_i^2, two plain gradient steps of lr 0.1 from theta = (1, 1)
    a, lr = torch.tensor([1.0, 4.0], dtype=torch.float64), 0.1
    model, si = Point([1.0, 1.0]), SI(c=1.0, xi=0.01)
    si.scl_before_task(model=model)
    for _ in range(2):
        model.theta.grad = a * model.theta.detach()
        si.scl_after_backward(model=model)
        with torch.no_grad():
            model.theta -= lr * model.theta.grad
        si.scl_after_step(model=model)
    si.scl_after_task(model=model)
    # step 1: g = (1, 4),     delta = (-0.1, -0.4),   -g*delta = (0.1, 1.6);   theta = (0.9, 0.6)
    # step 2: g = (0.9, 2.4), delta = (-0.09, -0.24), -g*delta = (0.081, 0.576); theta = (0.81, 0.36)
    # w = (0.181, 2.176); total move (-0.19, -0.64); omega = w / (move^2 + 0.01)
    expected = torch.tensor([0.181 / (0.0361 + 0.01), 2.176 / (0.4096 + 0.01)], dtype=torch.float64)
    torch.testing.assert_close(si.omega["theta"], expected)
    torch.testing.assert_close(si.anchor["theta"], torch.tensor([0.81, 0.36], dtype=torch.float64))
    assert si.path["theta"].abs().sum() == 0  # reset for the next task
    with torch.no_grad():
        model.theta.copy_(torch.tensor([1.81, 0.36]))
    assert si.scl_loss_penalty(model=model).item() == pytest.approx(expected[0].item())


def test_importances_accumulate_over_tasks():
    si, model = SI(xi=0.0), Point([2.0])
    for _ in range(2):
        si.scl_before_task(model=model)
        model.theta.grad = torch.ones(1, dtype=torch.float64)
        si.scl_after_backward(model=model)
        with torch.no_grad():
            model.theta -= 0.5
        si.scl_after_step(model=model)
        si.scl_after_task(model=model)
    # each task: w = 1 * 0.5, moved 0.5 -> omega 0.5 / 0.25 = 2
    assert si.omega["theta"].item() == pytest.approx(4.0)


def test_si_is_not_a_silent_no_op_on_cpu_when_driven_by_the_trainer():
    torch.manual_seed(0)
    model = nn.Linear(3, 1)
    g = torch.Generator().manual_seed(0)
    x = torch.randn(40, 3, generator=g)
    data = TensorDict({"x": x, "y": x @ torch.tensor([1.0, -2.0, 0.5])}, batch_size=[40])
    loss = lambda m, batch: (m(batch["x"]).squeeze(-1) - batch["y"]).pow(2)  # noqa: E731
    si = SI()
    trainer = Trainer(model, plugin_manager([si]).hook, TrainConfig(steps=20, batch_size=8, eval_every=0),
                      loss_fn=loss, generator=g)
    trainer.adapt(TaskInfo(0, "a", steps=20), data)
    assert next(model.parameters()).device.type == "cpu"
    assert all(omega.abs().sum() > 0 for omega in si.omega.values())
    assert si.scl_loss_penalty(model=model).item() == pytest.approx(0.0, abs=1e-12)  # at the anchor (to rounding)
    with torch.no_grad():
        model.weight.add_(0.1)
    assert si.scl_loss_penalty(model=model).item() > 0
