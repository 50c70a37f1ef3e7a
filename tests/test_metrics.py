"""ADE/FDE, the prediction loss and the sequence summary on hand-computed cases."""
from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from scl_framework.core import schema
from scl_framework.learning.metrics import displacement_errors, evaluate, prediction_loss, sequence_summary
from scl_framework.predictors.cv import ConstantVelocity
from scl_framework.core.types import EvalResult


def test_displacement_errors_integrate_velocities():
    # true: standing still; predicted: 1 m/s along x for 3 steps of 0.5 s -> errors 0.5, 1.0, 1.5 m
    pred = torch.tensor([[1.0, 0.0]] * 3)
    ade, fde = displacement_errors(pred, torch.zeros(3, 2), dt=0.5)
    assert float(ade) == pytest.approx(1.0) and float(fde) == pytest.approx(1.5)
    # an error that cancels: +1 then -1 m/s -> positions 0.2, 0.0 m off
    pred = torch.tensor([[0.0, 1.0], [0.0, -1.0]])
    ade, fde = displacement_errors(pred, torch.zeros(2, 2), dt=0.2)
    assert float(ade) == pytest.approx(0.1) and float(fde) == pytest.approx(0.0)


def test_prediction_loss_is_the_mean_squared_velocity_error_norm():
    vel = torch.tensor([[[1.0, 0.0], [0.0, 2.0]]])  # [B=1, T=2, 2]
    target = torch.zeros(1, 2, 3, 2)
    td = TensorDict({schema.OBS_VEL: vel, schema.TARGET_VEL: target}, batch_size=[1])
    loss = prediction_loss(ConstantVelocity(horizon=3), td)
    assert loss.shape == (1,) and float(loss) == pytest.approx((1.0 + 4.0) / 2)


def test_evaluate_uses_the_last_step_of_each_window():
    vel = torch.tensor([[[5.0, 5.0], [1.0, 0.0]]])
    target = torch.zeros(1, 2, 2, 2)
    td = TensorDict({schema.OBS_VEL: vel, schema.TARGET_VEL: target}, batch_size=[1])
    result = evaluate(ConstantVelocity(horizon=2), td)
    assert result.ade.tolist() == pytest.approx([(0.2 + 0.4) / 2]) and result.fde.tolist() == pytest.approx([0.4])


def r(*values):
    return EvalResult(torch.tensor(values), torch.tensor(values) * 2)


def test_sequence_summary_forgotten_and_seq_end():
    after = [
        [r(1.0, 3.0), r(5.0, 5.0)],   # after task 0: task 0 at 1,3
        [r(2.0, 6.0), r(1.0, 1.0)],   # after task 1: task 0 at 2,6 (forgot +1,+3), task 1 at 1,1
    ]
    s = sequence_summary(after)
    assert s["ade"] == [[2.0, 5.0], [4.0, 1.0]]
    assert s["forgotten_ade"] == pytest.approx(2.0) and s["forgotten_ade_std"] == pytest.approx(1.0)
    assert s["forgotten_fde"] == pytest.approx(4.0)
    assert s["seq_end_ade"] == pytest.approx(np.mean([2, 6, 1, 1]))
    assert s["seq_end_ade_std"] == pytest.approx(np.std([2, 6, 1, 1]))


def test_a_single_task_forgets_nothing():
    s = sequence_summary([[r(1.0, 2.0)]])
    assert s["forgotten_ade"] == 0.0 and s["seq_end_ade"] == pytest.approx(1.5)
