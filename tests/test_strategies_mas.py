"""MAS: importances = mean absolute per-example gradient of the squared output norm, in closed form."""
from __future__ import annotations

import torch
from tensordict import TensorDict
from torch import nn

from scl_framework.core import schema
from scl_framework.learning.predictor import Predictor
from scl_framework.strategies.mas import MAS


class LinearVelocity(Predictor):
    """pred[b, t, 0] = W vel[b, t] (horizon 1)."""

    def __init__(self) -> None:
        super().__init__()
        self.linear = nn.Linear(2, 2, bias=False).double()

    def forward(self, td):
        td.set(schema.PRED_VEL, self.linear(td.get(schema.OBS_VEL)).unsqueeze(-2))
        return td


def test_importances_and_penalty_of_a_linear_predictor():
    torch.manual_seed(0)
    model = LinearVelocity()
    v = torch.randn(30, 1, 2, dtype=torch.float64)
    data = TensorDict({schema.OBS_VEL: v, schema.TARGET_VEL: torch.zeros(30, 1, 1, 2)}, batch_size=[30])
    mas = MAS(lam=3.0)
    mas.scl_after_task(model=model, task_data=data)
    # d ||W v||^2 / dW = 2 (W v) v^T per example; MAS averages its absolute value
    w = model.linear.weight.detach()
    per_example = 2 * torch.einsum("bi,bj->bij", v[:, 0] @ w.T, v[:, 0])
    torch.testing.assert_close(mas.omega["linear.weight"], per_example.abs().mean(0))
    mas.scl_after_task(model=model, task_data=data)  # importances accumulate over tasks
    torch.testing.assert_close(mas.omega["linear.weight"], 2 * per_example.abs().mean(0))
    with torch.no_grad():
        model.linear.weight.add_(0.5)
    expected = 3.0 * (2 * per_example.abs().mean(0) * 0.25).sum()
    torch.testing.assert_close(mas.scl_loss_penalty(model=model), expected)
