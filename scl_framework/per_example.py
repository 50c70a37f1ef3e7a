"""Means over a data set of a function of per-example gradients (EWC's Fisher, MAS's importances).

``mean_gradient_statistic(model, examples, fn, transform)`` returns, for every
trainable parameter, ``mean_i transform(d fn(model, example_i) / d theta)`` --
with ``transform=torch.square`` the diagonal empirical Fisher. Two ways to get
the per-example gradients:

- ``"vmap"``: ``torch.func.vmap(torch.func.grad(...))`` with ``functional_call``
  over ``model.vmappable()`` (the predictor's twin with the same parameter
  names whose forward vectorises; ``nn.LSTM`` does not in torch 2.13), in
  chunks whose per-example gradients fit a fixed memory budget;
- ``"loop"``: one backward per example on the model itself.

``"auto"`` uses vmap and falls back to the loop, with a logged warning, for a
model whose forward does not run under vmap.
"""
from __future__ import annotations

import logging
from typing import Callable, Literal

import torch
from tensordict import TensorDict, TensorDictBase

from scl_framework.errors import UserError

ExampleFn = Callable[[torch.nn.Module, TensorDictBase], torch.Tensor]
"""``fn(model, batch) -> [B]``: one scalar per example (a loss, an output norm)."""
Method = Literal["auto", "vmap", "loop"]

MEMORY_BUDGET = 2 ** 28
"""Bytes of per-example gradients held at once by the vmap path (256 MiB)."""

log = logging.getLogger(__name__)


class _Objective(torch.nn.Module):
    """``fn(model, batch)`` as a module, so that ``functional_call`` can swap its parameters."""

    def __init__(self, model: torch.nn.Module, fn: ExampleFn) -> None:
        super().__init__()
        self.model, self.fn = model, fn

    def forward(self, batch: TensorDictBase) -> torch.Tensor:
        return self.fn(self.model, batch)


def trainable_parameters(model: torch.nn.Module) -> dict[str, torch.nn.Parameter]:
    """The parameters a strategy consolidates: those with ``requires_grad``, by name."""
    return {name: p for name, p in model.named_parameters() if p.requires_grad}


def weighted_squared_distance(model: torch.nn.Module, importance: dict[str, torch.Tensor],
                              anchor: dict[str, torch.Tensor]) -> torch.Tensor:
    """sum over parameters of importance * (theta - anchor)^2: the quadratic penalty of EWC, SI and MAS."""
    return sum((importance[name] * (p - anchor[name]).pow(2)).sum()
               for name, p in trainable_parameters(model).items())


def chunk_size(model: torch.nn.Module, budget: int = MEMORY_BUDGET) -> int:
    """Examples per vmap chunk so that their gradients take at most ``budget`` bytes."""
    values = sum(p.numel() * p.element_size() for p in trainable_parameters(model).values())
    return max(1, min(1024, budget // max(1, values)))


def _vmap_sums(model: torch.nn.Module, examples: TensorDictBase, fn: ExampleFn,
               transform: Callable[[torch.Tensor], torch.Tensor], chunk: int) -> dict[str, torch.Tensor]:
    twin = (model.vmappable() if hasattr(model, "vmappable") else model).eval()
    objective = _Objective(twin, fn)
    params = {f"model.{name}": p.detach() for name, p in trainable_parameters(twin).items()}
    keys = list(examples.keys(True, True))

    def example_value(params: dict[str, torch.Tensor], *tensors: torch.Tensor) -> torch.Tensor:
        example = TensorDict({}, batch_size=[1], device=examples.device)
        for key, tensor in zip(keys, tensors):
            example.set(key, tensor.unsqueeze(0))
        return torch.func.functional_call(objective, params, (example,)).sum()

    per_example = torch.func.vmap(torch.func.grad(example_value), in_dims=(None,) + (0,) * len(keys))
    sums = {name: torch.zeros_like(p) for name, p in params.items()}
    for start in range(0, len(examples), chunk):
        part = examples[start:start + chunk]
        grads = per_example(params, *(part.get(key) for key in keys))
        for name, g in grads.items():
            sums[name] += transform(g).sum(0)
    return {name[len("model."):]: s for name, s in sums.items()}


def _loop_sums(model: torch.nn.Module, examples: TensorDictBase, fn: ExampleFn,
               transform: Callable[[torch.Tensor], torch.Tensor]) -> dict[str, torch.Tensor]:
    params = trainable_parameters(model)
    sums = {name: torch.zeros_like(p) for name, p in params.items()}
    for i in range(len(examples)):
        grads = torch.autograd.grad(fn(model, examples[i:i + 1]).sum(), list(params.values()), allow_unused=True)
        for name, g in zip(params, grads):
            if g is not None:
                sums[name] += transform(g)
    return sums


def mean_gradient_statistic(model: torch.nn.Module, examples: TensorDictBase, fn: ExampleFn,
                            transform: Callable[[torch.Tensor], torch.Tensor] = torch.square,
                            method: Method = "auto", chunk: int | None = None) -> dict[str, torch.Tensor]:
    """``{name: mean over examples of transform(per-example gradient of fn)}`` at the current parameters.

    The model is put in eval mode for the computation (deterministic, vmap-safe
    normalisation layers) and restored afterwards. Results are detached and on
    the parameters' devices.
    """
    if method not in ("auto", "vmap", "loop"):
        raise UserError(f"per-example gradient method must be 'auto', 'vmap' or 'loop', got {method!r}")
    if len(examples) == 0:
        return {name: torch.zeros_like(p) for name, p in trainable_parameters(model).items()}
    was_training = model.training
    model.eval()
    try:
        sums = None
        if method in ("auto", "vmap"):
            try:
                sums = _vmap_sums(model, examples, fn, transform, chunk or chunk_size(model))
            except (RuntimeError, NotImplementedError, ValueError) as exc:
                if method == "vmap":
                    raise
                log.warning("per-example gradients: vmap failed (%s); using a per-example loop", exc)
        if sums is None:
            sums = _loop_sums(model, examples, fn, transform)
    finally:
        model.train(was_training)
    return {name: (s / len(examples)).detach() for name, s in sums.items()}
