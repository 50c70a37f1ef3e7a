"""The closed-form quadratic penalty gives the value and gradient autograd gives the plain one (to
rounding); EWC's folded pairs give the sum of its pairs' penalties."""
from __future__ import annotations

import pytest
import torch

from scl_framework.learning import quadratic_penalty
from scl_framework.learning.per_example import weighted_squared_distance
from scl_framework.learning.quadratic_penalty import QuadraticPenalty
from scl_framework.strategies.ewc import EWC


def _model(seed: int = 0) -> torch.nn.Module:
    torch.manual_seed(seed)
    return torch.nn.Sequential(torch.nn.Linear(7, 5), torch.nn.Tanh(), torch.nn.Linear(5, 3))


def _pair(model: torch.nn.Module, seed: int) -> tuple[dict, dict]:
    g = torch.Generator().manual_seed(seed)
    named = dict(model.named_parameters())
    return ({n: torch.rand(p.shape, generator=g) for n, p in named.items()},
            {n: p.detach() + 0.1 * torch.randn(p.shape, generator=g) for n, p in named.items()})


def _value_and_grads(model, make):
    """A term's value and the gradients it leaves: backpropagated, or added in closed form."""
    model.zero_grad(set_to_none=True)
    value = make()
    if value.requires_grad:
        value.backward()
    return value.detach().clone(), [p.grad.clone() for p in model.parameters()]


@pytest.mark.parametrize("piece", [7, 1 << 18])  # many pieces per parameter, and one
def test_the_closed_form_gives_the_value_and_gradient_of_the_plain_penalty(monkeypatch, piece):
    monkeypatch.setattr(quadratic_penalty, "PIECE", piece)
    model = _model()
    importance, anchor = _pair(model, 1)
    importance = {n: w - 0.3 for n, w in importance.items()}  # signed, as SI's can be
    importance["2.bias"] = importance["2.bias"].abs()
    penalty = QuadraticPenalty()
    for step in range(3):  # the piece's buffer is reused
        with torch.no_grad():
            for p in model.parameters():
                p.add_(0.05 * (step + 1))
        model.zero_grad(set_to_none=True)
        value = penalty.add_gradient(list(model.parameters()), list(importance.values()), list(anchor.values()),
                                     scale=0.7)
        assert not value.requires_grad  # the gradient is in .grad already
        closed = value, [p.grad.clone() for p in model.parameters()]
        plain = _value_and_grads(model, lambda: 0.7 * weighted_squared_distance(model, importance, anchor))
        assert torch.allclose(closed[0], plain[0], rtol=1e-5)
        assert all(torch.allclose(a, b, rtol=1e-5, atol=1e-7) for a, b in zip(closed[1], plain[1]))


def test_the_closed_form_adds_to_existing_gradients_and_serves_non_contiguous_parameters(monkeypatch):
    monkeypatch.setattr(quadratic_penalty, "PIECE", 4)
    params = [torch.randn(5, 6).t().requires_grad_(), torch.randn(9, requires_grad=True)]  # one column-major
    assert not params[0].is_contiguous()
    weights = [torch.rand(6, 5), torch.rand(9)]
    anchors = [torch.randn(6, 5), torch.randn(9)]
    params[1].grad = torch.ones(9)
    value = QuadraticPenalty().add_gradient(params, weights, anchors, scale=2.0)
    expected = [2 * 2 * w * (p.detach() - a) for p, w, a in zip(params, weights, anchors)]
    assert torch.allclose(params[0].grad, expected[0], atol=1e-6)
    assert torch.allclose(params[1].grad, 1 + expected[1], atol=1e-6)
    total = sum(float((w * (p.detach() - a) ** 2).sum()) for p, w, a in zip(params, weights, anchors))
    assert float(value) == pytest.approx(2 * total, rel=1e-5)


def test_pieces_change_no_bit_of_the_gradient(monkeypatch):
    """Each value's gradient comes from the same operations however the parameters are cut."""
    model = _model()
    importance, anchor = _pair(model, 2)
    importance["0.weight"] = importance["0.weight"] - 0.5  # signed
    grads = []
    for piece in (3, 1 << 18):
        monkeypatch.setattr(quadratic_penalty, "PIECE", piece)
        for p in model.parameters():
            p.grad = torch.full_like(p, 0.25)
        QuadraticPenalty().add_gradient(list(model.parameters()), list(importance.values()), list(anchor.values()),
                                        scale=0.5e6)
        grads.append([p.grad.clone() for p in model.parameters()])
    assert all(torch.equal(a, b) for a, b in zip(*grads))


def test_at_the_anchor_the_gradient_is_below_the_parameters_resolution():
    model = _model()
    importance, _ = _pair(model, 1)
    anchor = {n: p.detach().clone() for n, p in model.named_parameters()}
    value, grads = _value_and_grads(model, lambda: QuadraticPenalty().add_gradient(
        list(model.parameters()), list(importance.values()), list(anchor.values())))
    for (name, p), g in zip(model.named_parameters(), grads):
        displacement = g.abs() / (2 * importance[name]).clamp_min(1e-12)  # the move that gives this gradient
        assert (displacement <= torch.finfo(p.dtype).eps * p.detach().abs() + 1e-12).all()
    assert float(value) < 1e-10


def test_new_or_changed_weights_and_anchors_are_seen():
    """s and c are derived once; a weight replaced, or an anchor changed in place, must change the penalty."""
    model = _model()
    importance, anchor = _pair(model, 1)
    penalty = QuadraticPenalty()
    params = list(model.parameters())

    def both():
        closed = _value_and_grads(model, lambda: penalty.add_gradient(params, list(importance.values()),
                                                                      list(anchor.values())))
        plain = _value_and_grads(model, lambda: weighted_squared_distance(model, importance, anchor))
        return closed, plain

    first, _ = both()
    importance["0.weight"] = 3 * importance["0.weight"]  # another tensor
    with torch.no_grad():
        anchor["2.bias"].add_(1.0)  # the same tensor, changed in place
    closed, plain = both()
    assert not torch.allclose(closed[0], first[0])
    assert torch.allclose(closed[0], plain[0], rtol=1e-5)
    assert all(torch.allclose(a, b, rtol=1e-5, atol=1e-7) for a, b in zip(closed[1], plain[1]))


def test_ewc_folds_its_pairs_into_one_quadratic_with_the_same_value_and_gradient():
    model = _model()
    ewc = EWC(lam=3.0)
    pairs = [_pair(model, seed) for seed in (3, 4, 5)]
    ewc.entries = [{"importance": f, "anchor": a} for f, a in pairs]
    pairs[1][0]["0.bias"].zero_()  # a parameter no pair finds important in one task
    folded = _value_and_grads(model, lambda: ewc.scl_loss_penalty(model))
    summed = _value_and_grads(model, lambda: 0.5 * 3.0 * sum(weighted_squared_distance(model, f, a) for f, a in pairs))
    assert torch.allclose(folded[0], summed[0], rtol=1e-5)
    assert all(torch.allclose(a, b, rtol=1e-4, atol=1e-6) for a, b in zip(folded[1], summed[1]))


def test_ewc_can_skip_the_importances_after_a_sequences_last_task():
    from scl_framework.core.types import TaskInfo

    model = _model()
    data = None  # never read when skipped

    def loss(m, batch):
        raise AssertionError("importances computed after the last task")

    ewc = EWC(last_task=False)
    ewc.scl_before_task(task=TaskInfo(2, "hall", 3))
    ewc.scl_after_task(model=model, task_data=data, loss_fn=loss)
    assert ewc.entries == []
