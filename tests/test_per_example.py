"""Per-example gradient statistics: the activations path equals the per-example loop, and falls back where it must."""
from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torch import nn

from scl_framework.learning import per_example
from scl_framework.learning.metrics import prediction_loss
from scl_framework.learning.per_example import made_of_linear_maps, mean_gradient_statistic
from scl_framework.predictors.lstm import VelocityLSTM
from scl_framework.predictors.lstm_grid import LSTMGrid
from scl_framework.strategies.mas import output_sq_norm

SMALL_GRID = dict(ego=4, grid=8, social=8, joint=16, head=16, neighbours=2, horizon=3)


def grid_examples(n: int, T: int = 4, neighbours: int = 2, horizon: int = 3) -> TensorDict:
    g = torch.Generator().manual_seed(1)
    return TensorDict({("obs", "vel"): torch.randn(n, T, 2, generator=g),
                       ("obs", "grid"): torch.randn(n, T, 64, generator=g),
                       ("obs", "social"): torch.randn(n, T, neighbours, 4, generator=g),
                       ("target", "vel"): torch.randn(n, T, horizon, 2, generator=g)}, batch_size=[n])


def velocity_examples(n: int, T: int = 4, horizon: int = 3) -> TensorDict:
    g = torch.Generator().manual_seed(2)
    return TensorDict({("obs", "vel"): torch.randn(n, T, 2, generator=g),
                       ("target", "vel"): torch.randn(n, T, horizon, 2, generator=g)}, batch_size=[n])


def perturbed(model: nn.Module) -> nn.Module:
    """Random non-zero weights everywhere (a fresh residual head is zero, which zeroes most gradients)."""
    with torch.no_grad():
        for p in model.parameters():
            p.add_(0.3 * torch.randn_like(p))
    return model


def test_activations_path_equals_the_loop_on_a_small_lstm_grid(same_statistic, one_thread):
    torch.manual_seed(0)
    model = perturbed(LSTMGrid(None, **SMALL_GRID))
    data = grid_examples(7)
    assert made_of_linear_maps(model.vmappable())  # so that "auto" takes this path
    fast = mean_gradient_statistic(model, data, prediction_loss, torch.square, "activations", chunk=3)
    looped = mean_gradient_statistic(model, data, prediction_loss, torch.square, "loop")
    assert fast.keys() == dict(model.named_parameters()).keys()
    same_statistic(fast, looped)


@pytest.mark.parametrize("transform, fn", [(torch.square, prediction_loss), (torch.abs, output_sq_norm),
                                           (lambda g: g ** 4, prediction_loss)])
@pytest.mark.parametrize("cache_block", [per_example.CACHE_BLOCK, 400])
def test_activations_path_equals_the_loop_on_the_small_lstm(same_statistic, transform, fn, cache_block, monkeypatch):
    # cache_block 400 bytes: blocks of one example x 10 of the 32 gate rows, the last one partial
    monkeypatch.setattr(per_example, "CACHE_BLOCK", cache_block)
    torch.manual_seed(0)
    model = perturbed(VelocityLSTM(hidden=8, horizon=3))
    data = velocity_examples(10)
    fast = mean_gradient_statistic(model, data, fn, transform, "activations", chunk=4)
    same_statistic(fast, mean_gradient_statistic(model, data, fn, transform, "loop"))


class TwiceApplied(nn.Module):
    """y = sum(fc(relu(fc(x)))) over positions [n, 3, 2, 4]: one layer used twice, extra position dims."""

    def __init__(self) -> None:
        super().__init__()
        self.fc = nn.Linear(4, 4).double()
        self.out = nn.Linear(4, 1, bias=False).double()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.out(self.fc(torch.relu(self.fc(x)))).sum(dim=(1, 2, 3))


def squared_error(model: nn.Module, batch: TensorDict) -> torch.Tensor:
    return (model(batch["x"]) - batch["y"]).pow(2)


def test_a_layer_used_twice_gets_the_transform_of_its_summed_per_example_gradient():
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(3)
    data = TensorDict({"x": torch.randn(6, 3, 2, 4, generator=g, dtype=torch.float64),
                       "y": torch.randn(6, generator=g, dtype=torch.float64)}, batch_size=[6])
    model = TwiceApplied()
    fast = mean_gradient_statistic(model, data, squared_error, torch.square, "activations")
    looped = mean_gradient_statistic(model, data, squared_error, torch.square, "loop")
    for name in looped:
        torch.testing.assert_close(fast[name], looped[name], rtol=1e-10, atol=0)


class UnbatchedUse(nn.Module):
    """A linear layer applied to a tensor without the example dimension: not for the activations path."""

    def __init__(self) -> None:
        super().__init__()
        self.fc = nn.Linear(2, 1).double()
        self.offset = nn.Linear(3, 1).double()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc(x).squeeze(-1) + self.offset(torch.ones(3, dtype=x.dtype))


def test_auto_falls_back_to_vmap_where_the_activations_path_does_not_apply(caplog):
    g = torch.Generator().manual_seed(4)
    data = TensorDict({"x": torch.randn(5, 2, generator=g, dtype=torch.float64),
                       "y": torch.randn(5, generator=g, dtype=torch.float64)}, batch_size=[5])
    model = UnbatchedUse()
    with pytest.raises(ValueError, match="batch dimension"):
        mean_gradient_statistic(model, data, squared_error, torch.square, "activations")
    auto = mean_gradient_statistic(model, data, squared_error, torch.square, "auto")
    assert "using vmap" in caplog.text
    looped = mean_gradient_statistic(model, data, squared_error, torch.square, "loop")
    for name in looped:
        torch.testing.assert_close(auto[name], looped[name], rtol=1e-10, atol=0)


def test_a_parameter_outside_linear_maps_rules_the_activations_path_out():
    model = VelocityLSTM(hidden=4, horizon=3)
    assert made_of_linear_maps(model.vmappable())
    assert not made_of_linear_maps(model)  # nn.LSTM is not recorded: only its LoopLSTM twin is
    model.scale = nn.Parameter(torch.ones(()))
    assert not made_of_linear_maps(model.vmappable())
    with pytest.raises(ValueError, match="not in nn.Linear"):
        mean_gradient_statistic(model, velocity_examples(3), prediction_loss, torch.square, "activations")
