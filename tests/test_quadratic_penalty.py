"""The fused quadratic penalty gives what the plain one gives (to rounding); EWC's folded pairs
give the sum of its pairs' penalties."""
from __future__ import annotations

import torch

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
    model.zero_grad(set_to_none=True)
    value = make()
    value.backward()
    return value.detach().clone(), [p.grad.clone() for p in model.parameters()]


def test_same_value_and_gradient_as_the_plain_penalty_step_after_step():
    model = _model()
    importance, anchor = _pair(model, 1)
    penalty = QuadraticPenalty()
    for step in range(3):  # the buffer is reused: later steps must not see earlier ones
        with torch.no_grad():
            for p in model.parameters():
                p.add_(0.05 * (step + 1))
        fused = _value_and_grads(model, lambda: penalty(list(model.parameters()), list(importance.values()),
                                                        list(anchor.values())))
        plain = _value_and_grads(model, lambda: weighted_squared_distance(model, importance, anchor))
        assert torch.allclose(fused[0], plain[0], rtol=1e-5)
        assert all(torch.allclose(a, b, rtol=1e-5, atol=1e-7) for a, b in zip(fused[1], plain[1]))


def test_new_or_changed_weights_and_anchors_are_seen():
    """s and c are derived once; a weight replaced, or an anchor changed in place, must change the penalty."""
    model = _model()
    importance, anchor = _pair(model, 1)
    penalty = QuadraticPenalty()
    params = list(model.parameters())

    def both():
        fused = _value_and_grads(model, lambda: penalty(params, list(importance.values()), list(anchor.values())))
        plain = _value_and_grads(model, lambda: weighted_squared_distance(model, importance, anchor))
        return fused, plain

    first, _ = both()
    importance["0.weight"] = 3 * importance["0.weight"]  # another tensor
    with torch.no_grad():
        anchor["2.bias"].add_(1.0)  # the same tensor, changed in place
    fused, plain = both()
    assert not torch.allclose(fused[0], first[0])
    assert torch.allclose(fused[0], plain[0], rtol=1e-5)
    assert all(torch.allclose(a, b, rtol=1e-5, atol=1e-7) for a, b in zip(fused[1], plain[1]))


def test_negative_weights_count_with_their_sign():
    """SI's importances can be negative: the penalty is still sum w (theta - a)^2, sign included."""
    model = _model()
    importance, anchor = _pair(model, 3)
    importance = {n: w - 0.5 for n, w in importance.items()}  # about half negative
    importance["2.bias"] = importance["2.bias"].abs()  # and a tensor with none
    fused = _value_and_grads(model, lambda: QuadraticPenalty()(list(model.parameters()), list(importance.values()),
                                                               list(anchor.values())))
    plain = _value_and_grads(model, lambda: weighted_squared_distance(model, importance, anchor))
    assert torch.allclose(fused[0], plain[0], rtol=1e-5, atol=1e-7)
    assert all(torch.allclose(a, b, rtol=1e-5, atol=1e-7) for a, b in zip(fused[1], plain[1]))


def test_at_the_anchor_the_gradient_is_below_the_parameters_resolution():
    model = _model()
    importance, _ = _pair(model, 1)
    anchor = {n: p.detach().clone() for n, p in model.named_parameters()}
    value, grads = _value_and_grads(model, lambda: QuadraticPenalty()(
        list(model.parameters()), list(importance.values()), list(anchor.values())))
    for (name, p), g in zip(model.named_parameters(), grads):
        displacement = g.abs() / (2 * importance[name]).clamp_min(1e-12)  # the move that gives this gradient
        assert (displacement <= torch.finfo(p.dtype).eps * p.detach().abs() + 1e-12).all()
    assert float(value) < 1e-10


def test_the_gradient_adds_to_an_existing_gradient():
    model = _model()
    importance, anchor = _pair(model, 2)
    for p in model.parameters():
        p.grad = torch.ones_like(p)
    QuadraticPenalty()(list(model.parameters()), list(importance.values()), list(anchor.values())).backward()
    for (name, p) in model.named_parameters():
        assert torch.allclose(p.grad, 1 + 2 * importance[name] * (p.detach() - anchor[name]))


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
