"""Means over a data set of a function of per-example gradients (EWC's Fisher, MAS's importances).

``mean_gradient_statistic(model, examples, fn, transform)`` returns, for every
trainable parameter, ``mean_i transform(d fn(model, example_i) / d theta)`` --
with ``transform=torch.square`` the diagonal empirical Fisher. Three ways to
get the per-example gradients, all exact:

- ``"activations"``: for models whose trainable parameters all sit in linear
  maps ``z = a @ W.T + b`` (``nn.Linear`` layers and modules that record
  themselves as such, :class:`RecordsLinearMaps`: the ``LoopLSTM`` twin of
  ``nn.LSTM``). One *batched* forward over a chunk records every map's inputs
  ``a[n, p, in]`` (p: the positions it is applied at, e.g. time steps) and its
  outputs; one backward of the summed objective to those outputs gives
  ``g = d fn / d z``, and example n's weight gradient is ``g[n]^T a[n]`` (bias:
  ``sum_p g[n]``), a batched matrix product computed, transformed and summed
  over examples one cache-sized block at a time. No vmap, no second forward:
  the forward and the backward to the activations, plus the products (as many
  multiply-adds as a step's weight gradients, at an inner dimension of T) and
  the squares of every example's gradients (its cost against vmap's:
  docs/performance.md). Needs
  ``fn(model, batch)[n]`` to depend on example n only (true of a loss or an
  output norm of a model in eval mode) and the parameters to enter ``fn`` only
  through the recorded maps (a trainable parameter that no recorded map
  applies makes it refuse, with ``ValueError``);
- ``"vmap"``: ``torch.func.vmap(torch.func.grad(...))`` with ``functional_call``
  over ``model.vmappable()`` (the predictor's twin with the same parameter
  names whose forward vectorises; ``nn.LSTM`` does not in torch 2.13), in
  chunks whose per-example gradients fit a fixed memory budget: any model
  whose forward runs under vmap;
- ``"loop"``: one backward per example on the model itself.

``"auto"`` uses the activations path when the model (its ``vmappable()`` twin
if it has one) is made of linear maps, else vmap, and falls back to the loop,
with a logged warning, for a model whose forward does not run under vmap.
"""
from __future__ import annotations

import logging
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Callable, Iterator, Literal

import torch
from tensordict import TensorDict, TensorDictBase

from scl_framework.core.errors import UserError

ExampleFn = Callable[[torch.nn.Module, TensorDictBase], torch.Tensor]
"""``fn(model, batch) -> [B]``: one scalar per example, of that example alone (a loss, an output norm)."""
Method = Literal["auto", "activations", "vmap", "loop"]
Transform = Callable[[torch.Tensor], torch.Tensor]

MEMORY_BUDGET = 2 ** 28
"""Bytes of per-example gradients held at once by the vmap path (256 MiB)."""

ACTIVATION_CHUNK = 128
"""Examples per batched forward of the activations path. Its memory is that of a
training batch of that size; per-example gradients are held one cache block at a time.
Larger chunks make the forward's matrix products more efficient, with little gain beyond
about a hundred examples (docs/performance.md)."""

CACHE_BLOCK = 2 ** 22
"""Bytes of per-example weight gradients the activations path computes, transforms and sums
at once (4 MiB): they stay in cache between the three steps, several times faster than a
chunk's per-example gradients in memory (docs/performance.md)."""

MIN_ROWS = 16
"""Fewest output rows of a block where it can (thinner blocks make the batched product slow)."""

IN_PLACE: dict[Transform, Callable[[torch.Tensor], torch.Tensor]] = {
    torch.square: torch.Tensor.square_, torch.abs: torch.Tensor.abs_}
"""In-place forms of the usual transforms, applied to the activations path's scratch blocks."""

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class LinearMap:
    """One use of ``outputs = inputs @ W.T + sum(biases)`` in a batched forward.

    ``inputs`` [n, ..., in] (values, detached) and ``outputs`` [n, ..., out] (in
    the autograd graph) have the example dimension first; ``weights`` pairs each
    weight [out, k] with the columns of ``inputs`` it multiplies (several weights
    side by side make one map, as an LSTM's input and recurrent weights do).
    """

    inputs: torch.Tensor
    outputs: torch.Tensor
    weights: tuple[tuple[torch.Tensor, slice], ...]
    biases: tuple[torch.Tensor, ...] = ()

    @property
    def parameters(self) -> tuple[torch.Tensor, ...]:
        """The weights and biases of the map."""
        return tuple(w for w, _ in self.weights) + self.biases


class RecordsLinearMaps:
    """Mixin of modules that, while ``tape`` is a list, append every linear map they apply
    to it as a :class:`LinearMap` (their parameters used in no other way)."""

    tape: list[LinearMap] | None = None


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
    """sum over parameters of importance * (theta - anchor)^2: the quadratic penalty of EWC, SI and MAS.

    Differentiable in the parameters, through :class:`_WeightedSquaredDistance`."""
    params = trainable_parameters(model)
    names = list(params)
    return _WeightedSquaredDistance.apply([importance[n] for n in names], [anchor[n] for n in names],
                                          *params.values())


class _WeightedSquaredDistance(torch.autograd.Function):
    """sum_i w_i (theta_i - a_i)^2 over lists of tensors, with the gradient 2 w (theta - a) kept from
    the forward pass: a few fused passes over the parameters (``torch._foreach_*``) instead of
    autograd's chain of elementwise ops per parameter. It runs once per optimiser step (its measured
    gain over plain autograd: docs/performance.md)."""

    @staticmethod
    def forward(ctx, weights: list[torch.Tensor], anchors: list[torch.Tensor], *params: torch.Tensor
                ) -> torch.Tensor:
        differences = torch._foreach_sub(params, anchors)
        weighted = torch._foreach_mul(differences, weights)
        ctx.save_for_backward(*weighted)
        return torch.stack([torch.dot(w.reshape(-1), d.reshape(-1)) for w, d in zip(weighted, differences)]).sum()

    @staticmethod
    def backward(ctx, grad_output: torch.Tensor):
        return (None, None, *torch._foreach_mul(ctx.saved_tensors, 2 * grad_output))


def chunk_size(model: torch.nn.Module, budget: int = MEMORY_BUDGET) -> int:
    """Examples per vmap chunk so that their gradients take at most ``budget`` bytes."""
    values = sum(p.numel() * p.element_size() for p in trainable_parameters(model).values())
    return max(1, min(1024, budget // max(1, values)))


def _twin(model: torch.nn.Module) -> torch.nn.Module:
    """The module whose forward the vmap and activations paths run: the predictor's twin if it has one."""
    return (model.vmappable() if hasattr(model, "vmappable") else model).eval()


def _linear_modules(model: torch.nn.Module) -> list[torch.nn.Module]:
    """The modules of ``model`` that the activations path records: plain ``nn.Linear`` and recorders."""
    return [m for m in model.modules() if type(m) is torch.nn.Linear or isinstance(m, RecordsLinearMaps)]


def made_of_linear_maps(model: torch.nn.Module) -> bool:
    """Whether every trainable parameter of ``model`` belongs to a module the activations path records."""
    recorded = {id(p) for m in _linear_modules(model) for p in m.parameters(recurse=False)}
    return all(id(p) in recorded for p in trainable_parameters(model).values())


@contextmanager
def _recording(model: torch.nn.Module) -> Iterator[list[LinearMap]]:
    """A tape that collects the linear maps ``model``'s forward applies while the context is open."""
    tape: list[LinearMap] = []

    def record(module: torch.nn.Linear, inputs: tuple[torch.Tensor, ...], output: torch.Tensor) -> None:
        bias = (module.bias,) if module.bias is not None else ()
        tape.append(LinearMap(inputs[0].detach(), output, ((module.weight, slice(None)),), bias))

    modules = _linear_modules(model)
    handles = [m.register_forward_hook(record) for m in modules if type(m) is torch.nn.Linear]
    recorders = [m for m in modules if isinstance(m, RecordsLinearMaps)]
    for m in recorders:
        m.tape = tape
    try:
        yield tape
    finally:
        for handle in handles:
            handle.remove()
        for m in recorders:
            m.tape = None


def _transformed_sum(per_example: torch.Tensor, transform: Transform, out: torch.Tensor | None = None
                     ) -> torch.Tensor:
    """sum over examples (dim 0) of ``transform(per_example)``, in place on ``per_example`` where possible."""
    in_place = IN_PLACE.get(transform)
    return torch.sum(in_place(per_example) if in_place else transform(per_example), 0, out=out)


def _sum_of_transformed_products(inputs: torch.Tensor, output_grads: torch.Tensor, transform: Transform
                                 ) -> torch.Tensor:
    """sum over n of ``transform(output_grads[n]^T inputs[n])`` [out, in]: a chunk's per-example weight gradients.

    Computed by blocks of examples x output rows whose per-example values take
    at most ``CACHE_BLOCK`` bytes, each transformed and summed while still in
    cache, with at least ``MIN_ROWS`` rows where it can.
    """
    n, width = len(inputs), inputs.shape[-1]
    grads_t = output_grads.transpose(1, 2).contiguous()  # [n, out, P]
    out, row_bytes = grads_t.shape[1], width * inputs.element_size()
    examples = max(1, min(n, CACHE_BLOCK // (MIN_ROWS * row_bytes)))
    rows = max(1, min(out, CACHE_BLOCK // (examples * row_bytes)))
    scratch, partial = inputs.new_empty(examples * rows * width), inputs.new_empty(rows, width)
    result = inputs.new_zeros(out, width)
    for first in range(0, n, examples):
        block_inputs = inputs[first:first + examples]
        for row in range(0, out, rows):
            block_grads = grads_t[first:first + examples, row:row + rows]
            block = scratch[:block_grads.shape[:2].numel() * width].view(*block_grads.shape[:2], width)
            torch.bmm(block_grads, block_inputs, out=block)
            result[row:row + rows] += _transformed_sum(block, transform, out=partial[:block.shape[1]])
    return result


def _grouped(tape: list[LinearMap], grads: tuple[torch.Tensor | None, ...], n: int
             ) -> Iterator[tuple[LinearMap, torch.Tensor, torch.Tensor]]:
    """(map, inputs [n, P, in], output gradients [n, P, out]) per weight set, its uses joined along P.

    A map used several times (a layer applied twice) gets the sum of its uses'
    gradients per example: the transform applies to that sum, not to each use.
    """
    groups: dict[tuple[int, ...], list[tuple[LinearMap, torch.Tensor]]] = {}
    for use, grad in zip(tape, grads):
        if grad is not None:
            groups.setdefault(tuple(id(w) for w, _ in use.weights), []).append((use, grad))
    weights = [w for key in groups for w in key]
    if len(weights) != len(set(weights)):
        raise ValueError("activations path: a weight is shared by different linear maps")
    for uses in groups.values():
        for use, _ in uses:
            if use.inputs.dim() < 2 or len(use.inputs) != n or len(use.outputs) != n:
                raise ValueError("activations path: a linear map is applied to a tensor without the batch "
                                 "dimension first")
        inputs = torch.cat([u.inputs.reshape(n, -1, u.inputs.shape[-1]) for u, _ in uses], dim=1)
        output_grads = torch.cat([g.reshape(n, -1, g.shape[-1]) for _, g in uses], dim=1)
        yield uses[0][0], inputs, output_grads


def _chunk_sums(twin: torch.nn.Module, part: TensorDictBase, fn: ExampleFn, transform: Transform,
                trainable: set[int]) -> dict[int, torch.Tensor]:
    """{id(parameter): sum over ``part``'s examples of transform(per-example gradient)}, from one
    batched forward and one backward to the recorded maps' outputs."""
    with _recording(twin) as tape, torch.enable_grad():
        total = fn(twin, part).sum()
    tape = [use for use in tape if any(id(p) in trainable for p in use.parameters)]
    grads = torch.autograd.grad(total, [use.outputs for use in tape], allow_unused=True)
    sums: dict[int, torch.Tensor] = {}
    for use, inputs, output_grads in _grouped(tape, grads, len(part)):
        weight_values = _sum_of_transformed_products(inputs, output_grads, transform)
        sums.update({id(w): weight_values[:, columns] for w, columns in use.weights})
        bias_values = _transformed_sum(output_grads.sum(1), transform)  # a bias's gradient: sum over P
        sums.update({id(b): bias_values for b in use.biases})
    return {key: value for key, value in sums.items() if key in trainable}


def _activation_sums(twin: torch.nn.Module, examples: TensorDictBase, fn: ExampleFn,
                     transform: Transform, chunk: int) -> dict[str, torch.Tensor]:
    """Per-parameter sums over ``examples`` of transformed per-example gradients, from activations."""
    if not made_of_linear_maps(twin):
        raise ValueError("activations path: some trainable parameters are not in nn.Linear or LoopLSTM modules")
    params = trainable_parameters(twin)
    names = {id(p): name for name, p in params.items()}
    sums = {name: torch.zeros_like(p) for name, p in params.items()}
    for start in range(0, len(examples), chunk):
        part_sums = _chunk_sums(twin, examples[start:start + chunk], fn, transform, set(names))
        if len(part_sums) < len(params):  # a parameter used outside the recorded maps, or not at all
            raise ValueError("activations path: the forward did not apply every trainable parameter "
                             "in a recorded linear map")
        for key, value in part_sums.items():
            sums[names[key]] += value
    return sums


def _vmap_sums(twin: torch.nn.Module, examples: TensorDictBase, fn: ExampleFn,
               transform: Transform, chunk: int) -> dict[str, torch.Tensor]:
    """Per-parameter sums over ``examples`` of transformed per-example gradients, by vmap."""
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
               transform: Transform) -> dict[str, torch.Tensor]:
    """Per-parameter sums over ``examples`` of transformed per-example gradients, one backward each."""
    params = trainable_parameters(model)
    sums = {name: torch.zeros_like(p) for name, p in params.items()}
    for i in range(len(examples)):
        grads = torch.autograd.grad(fn(model, examples[i:i + 1]).sum(), list(params.values()), allow_unused=True)
        for name, g in zip(params, grads):
            if g is not None:
                sums[name] += transform(g)
    return sums


def _fast_sums(model: torch.nn.Module, examples: TensorDictBase, fn: ExampleFn, transform: Transform,
               method: Method, chunk: int | None) -> dict[str, torch.Tensor] | None:
    """The activations or vmap path as ``method`` asks; None where "auto" finds neither runs."""
    twin = _twin(model)
    if method == "activations" or (method == "auto" and made_of_linear_maps(twin)):
        try:
            return _activation_sums(twin, examples, fn, transform, chunk or ACTIVATION_CHUNK)
        except (RuntimeError, ValueError) as exc:
            if method == "activations":
                raise
            log.warning("per-example gradients: the activations path failed (%s); using vmap", exc)
    if method in ("auto", "vmap"):
        try:
            return _vmap_sums(twin, examples, fn, transform, chunk or chunk_size(twin))
        except (RuntimeError, NotImplementedError, ValueError) as exc:
            if method == "vmap":
                raise
            log.warning("per-example gradients: vmap failed (%s); using a per-example loop", exc)
    return None


def mean_gradient_statistic(model: torch.nn.Module, examples: TensorDictBase, fn: ExampleFn,
                            transform: Transform = torch.square,
                            method: Method = "auto", chunk: int | None = None) -> dict[str, torch.Tensor]:
    """``{name: mean over examples of transform(per-example gradient of fn)}`` at the current parameters.

    The model is put in eval mode for the computation (deterministic, vmap-safe
    normalisation layers) and restored afterwards. Results are detached and on
    the parameters' devices. ``chunk``: examples per batched forward (default:
    256 MiB of per-example gradients).
    """
    if method not in ("auto", "activations", "vmap", "loop"):
        raise UserError(f"per-example gradient method must be 'auto', 'activations', 'vmap' or 'loop', "
                        f"got {method!r}")
    if len(examples) == 0:
        return {name: torch.zeros_like(p) for name, p in trainable_parameters(model).items()}
    was_training = model.training
    model.eval()
    try:
        sums = None if method == "loop" else _fast_sums(model, examples, fn, transform, method, chunk)
        if sums is None:
            sums = _loop_sums(model, examples, fn, transform)
    finally:
        model.train(was_training)
    return {name: (s / len(examples)).detach() for name, s in sums.items()}
