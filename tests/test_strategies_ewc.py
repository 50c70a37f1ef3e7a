"""EWC: penalty and gradient, the empirical Fisher against closed forms, per-task and online state."""
from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torch import nn

from scl_framework.learning.metrics import prediction_loss
from scl_framework.learning.per_example import mean_gradient_statistic
from scl_framework.predictors.lstm import VelocityLSTM
from scl_framework.strategies.ewc import EWC


class Linear(nn.Module):
    """y = w . x + b, reading ``x`` from a TensorDict batch."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.fc = nn.Linear(dim, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc(x).squeeze(-1)


def squared_error(model: nn.Module, batch: TensorDict) -> torch.Tensor:
    return (model(batch["x"]) - batch["y"]).pow(2)


def linear_gaussian(n: int, w: torch.Tensor, b: float, sigma: float, seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(n, len(w), generator=g, dtype=torch.float64) * torch.arange(1, len(w) + 1)
    y = x @ w + b + sigma * torch.randn(n, generator=g, dtype=torch.float64)
    return TensorDict({"x": x, "y": y}, batch_size=[n])


def linear_model(w: torch.Tensor, b: float) -> Linear:
    model = Linear(len(w)).double()
    with torch.no_grad():
        model.fc.weight.copy_(w[None])
        model.fc.bias.fill_(b)
    return model


def test_penalty_and_its_gradient_on_a_tiny_linear_model():
    model = linear_model(torch.tensor([1.0, -1.0], dtype=torch.float64), 3.0)
    ewc = EWC(lam=2.0)
    ewc.load_state_dict({"mode": "per_task", "generator": torch.Generator().get_state(), "entries": [
        {"importance": {"fc.weight": torch.tensor([[1.0, 2.0]]), "fc.bias": torch.tensor([3.0])},
         "anchor": {"fc.weight": torch.tensor([[0.0, 0.0]]), "fc.bias": torch.tensor([1.0])}},
        {"importance": {"fc.weight": torch.tensor([[0.5, 0.0]]), "fc.bias": torch.tensor([0.0])},
         "anchor": {"fc.weight": torch.tensor([[2.0, 5.0]]), "fc.bias": torch.tensor([0.0])}},
    ]})
    penalty = ewc.scl_loss_penalty(model=model)
    # (lam/2) * [1*1^2 + 2*1^2 + 3*2^2  +  0.5*(1-2)^2]
    assert penalty.item() == pytest.approx(15.5)
    assert not penalty.requires_grad  # its gradient is added in closed form, with the value:
    # lam * F * (theta - anchor), summed over the entries
    assert model.fc.weight.grad[0].tolist() == pytest.approx([2 * (1 * 1 + 0.5 * -1), 2 * 2 * -1])
    assert model.fc.bias.grad.tolist() == pytest.approx([2 * 3 * 2])


def test_no_penalty_before_the_first_task():
    assert EWC().scl_loss_penalty(model=linear_model(torch.zeros(2), 0.0)) is None


@pytest.mark.parametrize("method, n", [("vmap", 20000), ("loop", 2000)])
def test_empirical_fisher_of_a_linear_gaussian_model(method, n):
    w, b, sigma = torch.tensor([0.5, -2.0, 1.0], dtype=torch.float64), 0.3, 0.7
    data = linear_gaussian(n, w, b, sigma)
    model = linear_model(w, b)
    fisher = mean_gradient_statistic(model, data, squared_error, torch.square, method)
    # per example: d/dw (w.x + b - y)^2 = 2 r x, d/db = 2 r  ->  F = mean(4 r^2 x^2), mean(4 r^2)
    r = data["x"] @ w + b - data["y"]
    exact_w = (4 * r[:, None] ** 2 * data["x"] ** 2).mean(0)
    torch.testing.assert_close(fisher["fc.weight"][0], exact_w, rtol=1e-10, atol=0)
    torch.testing.assert_close(fisher["fc.bias"], (4 * r ** 2).mean()[None], rtol=1e-10, atol=0)
    # and at the true weights, the population Fisher 4 sigma^2 E[x^2] (x_j ~ N(0, j^2), independent of noise)
    population = 4 * sigma ** 2 * torch.arange(1, 4, dtype=torch.float64) ** 2
    torch.testing.assert_close(fisher["fc.weight"][0], population, rtol=0.05 if n >= 20000 else 0.15, atol=0)
    # the mean of squared gradients, not the square of the mean gradient (which vanishes at the optimum)
    assert (2 * r).mean() ** 2 < 0.01 * fisher["fc.bias"]


def test_vmap_over_the_twin_equals_a_per_example_loop():
    torch.manual_seed(0)
    model = VelocityLSTM(hidden=8, horizon=3)
    g = torch.Generator().manual_seed(1)
    data = TensorDict({("obs", "vel"): torch.randn(10, 4, 2, generator=g),
                       ("target", "vel"): torch.randn(10, 4, 3, 2, generator=g)}, batch_size=[10])
    vmapped = mean_gradient_statistic(model, data, prediction_loss, torch.square, "vmap", chunk=3)
    looped = mean_gradient_statistic(model, data, prediction_loss, torch.square, "loop")
    assert vmapped.keys() == looped.keys() == dict(model.named_parameters()).keys()
    for name in looped:
        torch.testing.assert_close(vmapped[name], looped[name], rtol=1e-4, atol=1e-7)


class NotVmappable(Linear):
    """A forward vmap cannot run, with a parameter outside linear maps (no activations path either)."""

    def __init__(self, dim: int) -> None:
        super().__init__(dim)
        self.scale = nn.Parameter(torch.ones(()))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.sum().item() > 1e9:  # data-dependent control flow: vmap cannot run it
            return x
        return self.scale * super().forward(x)


def test_auto_falls_back_to_the_loop_for_a_forward_that_does_not_vmap():
    data = linear_gaussian(16, torch.tensor([1.0, 2.0], dtype=torch.float64), 0.0, 1.0)
    model = NotVmappable(2).double()
    with pytest.raises(RuntimeError):
        mean_gradient_statistic(model, data, squared_error, torch.square, "vmap")
    auto = mean_gradient_statistic(model, data, squared_error, torch.square, "auto")
    loop = mean_gradient_statistic(model, data, squared_error, torch.square, "loop")
    for name in loop:
        torch.testing.assert_close(auto[name], loop[name])


def test_per_task_mode_keeps_one_pair_per_task_and_online_mode_one_decayed_pair():
    w = torch.tensor([0.5, -1.0], dtype=torch.float64)
    data = linear_gaussian(50, w, 0.0, 1.0)
    model = linear_model(w, 0.0)
    per_task, online = EWC(), EWC(mode="online", decay=0.5)
    fisher = mean_gradient_statistic(model, data, squared_error)
    for k in range(1, 4):
        for ewc in (per_task, online):
            ewc.scl_after_task(model=model, task_data=data, loss_fn=squared_error)
        assert len(per_task.state_dict()["entries"]) == k
        assert len(online.state_dict()["entries"]) == 1
    # three identical tasks: F <- 0.5 F + F twice from F gives 1.75 F
    torch.testing.assert_close(online.entries[0]["importance"]["fc.weight"], 1.75 * fisher["fc.weight"])
    torch.testing.assert_close(per_task.entries[2]["importance"]["fc.weight"], fisher["fc.weight"])


def test_anchors_are_copies_of_the_weights_at_the_task_boundary():
    model = linear_model(torch.tensor([1.0, 1.0], dtype=torch.float64), 0.0)
    ewc = EWC()
    ewc.scl_after_task(model=model, task_data=linear_gaussian(8, torch.ones(2, dtype=torch.float64), 0, 1),
                       loss_fn=squared_error)
    with torch.no_grad():
        model.fc.weight.add_(1.0)
    assert ewc.entries[0]["anchor"]["fc.weight"].tolist() == [[1.0, 1.0]]


def test_fisher_on_a_random_subset_of_the_task():
    w = torch.tensor([1.0, -1.0], dtype=torch.float64)
    data = linear_gaussian(100, w, 0.0, 1.0)
    model = linear_model(w, 0.0)
    subset = EWC(fisher_examples=10, seed=5)
    subset.scl_after_task(model=model, task_data=data, loss_fn=squared_error)
    chosen = torch.randperm(100, generator=torch.Generator().manual_seed(5))[:10]
    expected = mean_gradient_statistic(model, data[chosen], squared_error)
    torch.testing.assert_close(subset.entries[0]["importance"]["fc.weight"], expected["fc.weight"])
    assert not torch.allclose(expected["fc.weight"], mean_gradient_statistic(model, data, squared_error)["fc.weight"])


def test_task_gradient_fisher_is_the_square_of_the_task_mean_gradient():
    """The authors' code's importance: (d mean loss / d theta)^2, not the mean of per-example squares."""
    w = torch.tensor([1.0, -1.0], dtype=torch.float64)
    data = linear_gaussian(50, w, 0.0, 1.0)
    model = linear_model(w + 0.3, 0.2)
    ewc = EWC(fisher="task-gradient")
    ewc.scl_after_task(model=model, task_data=data, loss_fn=squared_error)
    model.zero_grad()
    squared_error(model, data).mean().backward()
    importance = ewc.entries[0]["importance"]
    torch.testing.assert_close(importance["fc.weight"], model.fc.weight.grad.square())
    torch.testing.assert_close(importance["fc.bias"], model.fc.bias.grad.square())
    empirical = mean_gradient_statistic(model, data, squared_error)["fc.weight"]
    assert (importance["fc.weight"] < empirical).all()  # (mean g)^2 <= mean g^2, strictly here
    with pytest.raises(Exception, match="fisher must be"):
        EWC(fisher="diagonal")
